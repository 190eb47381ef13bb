"""Crash safety: ``kill -9`` folder- and map-writing commands, check what the target holds.

Each trial writes an *old* output with an uninterrupted run, starts a run that would replace it
with a *new* output and SIGKILLs it (at a random moment, or at a named save/rename phase through
``TUBELOC_CRASH_AT``, see :mod:`tubeloc.fsutil`), checks the target (the old or the new complete,
loadable output), then runs the old command again (the "next run") and checks that no ``.tmp-*``
/ ``.old-*`` entry survives it. Scenarios: ``map build`` (descriptors and FMPR) and
``inpaint masks`` (a folder), the latter also with the two-rename fallback
(``TUBELOC_NO_EXCHANGE=1``), where a kill between the renames strands the old folder until the
next run restores it.

Usage::

    python benchmarks/crash_safety.py --kills 120 [--seed 0] [--json out/crash_safety.json]

``tests/robustness/test_crash_safety.py`` runs a few trials of the same harness in CI.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Scenario:
    """A command pair (old, new) writing ``target`` and a checker of what ``target`` holds."""

    name: str
    target: Path
    old: list[str]  # CLI arguments of the run that writes the old output
    new: list[str]  # CLI arguments of the run that is killed
    check: Callable[[Path], str]  # "old" | "new" | "missing" | "broken: why"
    phases: tuple[str, ...]  # crash phases (TUBELOC_CRASH_AT) this command passes
    env: dict[str, str] = field(default_factory=dict)


def _check_map(old_frames: int, new_frames: int) -> Callable[[Path], str]:
    def check(path: Path) -> str:
        from tubeloc.route.routemap import RouteMap

        if not path.exists():
            return "missing"
        try:
            n = RouteMap.load(path).n_frames
        except Exception as exc:  # any failure to load is the finding
            return f"broken: {type(exc).__name__}: {exc}"
        return {old_frames: "old", new_frames: "new"}.get(n, f"broken: {n} frames")

    return check


def _check_masks(old_n: int, new_n: int) -> Callable[[Path], str]:
    def check(path: Path) -> str:
        from tubeloc.fsutil import OWNER_MARKER, foreign_entry

        if not path.exists():
            return "missing"
        try:
            index = json.loads((path / "index.json").read_text())
            pngs = sorted(p.name for p in path.glob("*.png"))
        except (OSError, ValueError) as exc:
            return f"broken: {exc}"
        if not (path / OWNER_MARKER).is_file() or foreign_entry(path) is not None:
            return "broken: marker missing or incomplete"
        if len(pngs) != index["n"]:
            return f"broken: {len(pngs)} masks for n={index['n']}"
        return {old_n: "old", new_n: "new"}.get(index["n"], f"broken: n={index['n']}")

    return check


def make_scenarios(root: Path) -> list[Scenario]:
    """The tiny synthetic street of :func:`tubeloc.synth.tiny_dataset` and the scenarios on it."""
    from tubeloc.synth import tiny_dataset

    ref = tiny_dataset(root / "data").parent / "reference"
    meta = str(ref / "metadata.csv")
    n_ref = sum(1 for p in ref.iterdir() if p.suffix == ".png")
    n_half = (n_ref + 1) // 2
    plain, fmpr, masks, fallback = (root / d for d in ("plain", "fmpr", "masks", "fallback"))
    for d in (plain, fmpr):
        d.mkdir()
    build = ["map", "build", str(ref), "-q", "--overwrite"]

    def map_args(out: Path, extra: list[str]) -> tuple[list[str], list[str]]:
        return [*build, "-o", str(out), "--step", "2", *extra], [*build, "-o", str(out), *extra]

    def mask_args(out: Path) -> tuple[list[str], list[str]]:
        base = ["inpaint", "masks", "--kind", "rect", "--size", "32", "--out", str(out), "-q"]
        return [*base, "--n", "8", "--overwrite"], [*base, "--n", "16", "--overwrite"]

    fmpr_extra = ["--method", "fmpr", "--metadata", meta]
    return [
        Scenario(
            "map build",
            plain / "route.tlmap",
            *map_args(plain / "route.tlmap", ["--methods", "nn"]),
            _check_map(n_half, n_ref),
            ("file-written",),
        ),
        Scenario(
            "map build fmpr",
            fmpr / "route.tlmap",
            *map_args(fmpr / "route.tlmap", fmpr_extra),
            _check_map(n_half, n_ref),
            ("file-written",),
        ),
        Scenario(
            "inpaint masks",
            masks,
            *mask_args(masks),
            _check_masks(8, 16),
            ("dir-written", "dir-swapped"),
        ),
        Scenario(
            "inpaint masks (two renames)",
            fallback,
            *mask_args(fallback),
            _check_masks(8, 16),
            ("dir-written", "dir-swapped"),
            {"TUBELOC_NO_EXCHANGE": "1"},
        ),
    ]


def _tubeloc(args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "tubeloc", *args],
        env={**os.environ, **(env or {})},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _run_ok(args: list[str], env: dict[str, str] | None = None) -> str:
    proc = _tubeloc(args, env)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"tubeloc {' '.join(args)} failed: {err.decode()[-500:]}")
    return err.decode()


def stale(s: Scenario) -> list[str]:
    """The ``.tmp-*`` / ``.old-*`` entries beside the scenario's target."""
    prefixes = (f".tmp-{s.target.name}.", f".old-{s.target.name}.")
    return sorted(n for n in os.listdir(s.target.parent) if n.startswith(prefixes))


def trial(s: Scenario, mode: str, delay: float) -> dict[str, object]:
    """One kill: ``mode`` is ``random`` (SIGKILL after ``delay`` s) or a crash phase name."""
    env = dict(s.env)
    if mode != "random":
        env["TUBELOC_CRASH_AT"] = mode
    proc = _tubeloc(s.new, env)
    if mode == "random":
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
    proc.communicate()
    killed = proc.returncode == -signal.SIGKILL
    state = s.check(s.target)
    left = stale(s)
    if state == "missing" and any(n.startswith(".old-") for n in left):
        state = "missing, old stranded"  # only the two-rename fallback may show this
    log = _run_ok(s.old, s.env)  # the next run: recovers, then writes the old output again
    after, left_after = s.check(s.target), stale(s)
    return {
        "scenario": s.name,
        "mode": mode,
        "killed": killed,
        "state": state,
        "stale_after_kill": len(left),
        "after_next_run": after,
        "stale_after_next_run": len(left_after),
        "recovered": log.count("restored ") + log.count("removed stale "),
    }


def run(root: Path, kills: int, seed: int) -> list[dict[str, object]]:
    """``kills`` trials spread over the scenarios, half at random moments, half at phases."""
    rng = np.random.default_rng(seed)
    scenarios = make_scenarios(root)
    durations = {}
    for s in scenarios:
        t0 = time.perf_counter()
        _run_ok(s.new, s.env)
        durations[s.name] = time.perf_counter() - t0
        _run_ok(s.old, s.env)
    results = []
    for i in range(kills):
        s = scenarios[i % len(scenarios)]
        phase_turn = (i // len(scenarios)) % 2 == 1
        mode = str(rng.choice(s.phases)) if phase_turn else "random"
        results.append(trial(s, mode, float(rng.uniform(0.05, 1.1 * durations[s.name]))))
    return results


def summarize(results: list[dict[str, object]]) -> dict[str, object]:
    ok_states = {"old", "new"}
    by: dict[str, Counter[str]] = {}
    for r in results:
        c = by.setdefault(str(r["scenario"]), Counter())
        c["trials"] += 1
        c["killed"] += bool(r["killed"])
        c[f"target {r['state']}"] += 1
        c["target complete after next run"] += r["after_next_run"] == "old"
        c["stale entries after kill"] += int(r["stale_after_kill"])  # type: ignore[call-overload]
        c["stale entries after next run"] += int(r["stale_after_next_run"])  # type: ignore[call-overload]
        c["recovery log lines"] += int(r["recovered"])  # type: ignore[call-overload]
    bad = [
        r
        for r in results
        if (r["state"] not in ok_states and r["state"] != "missing, old stranded")
        or r["after_next_run"] != "old"
        or r["stale_after_next_run"]
    ]
    return {"by_scenario": {k: dict(v) for k, v in by.items()}, "failures": bad}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="crash_safety.") as tmp:
        results = run(Path(tmp), args.kills, args.seed)
    summary = summarize(results)
    summary["seconds"] = round(time.perf_counter() - t0, 1)
    summary["kills"] = sum(bool(r["killed"]) for r in results)
    print(json.dumps(summary, indent=2))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "trials": results}, indent=1))
    return 1 if summary["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
