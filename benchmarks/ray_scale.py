"""Fleets on Ray (issue 14 item 3): the speed-up of building with 1 and 2 local workers, and the
check that ``--ray`` gives the plain run's metrics.json on GardensPoint.

1. **Speed-up.** 8 synthetic traversals (preset ``small`` at 320 x 240 and ``--length`` metres,
   rendered once into ``--cache`` with seeds 0 and 1: reference, day_varying, dusk_stops and
   night_stops of each) are each built into route maps by the code ``map build`` runs
   (:func:`tubeloc.route.builders.build_maps`): the plain map of nn, seqslam, ablem and tubing
   and the FMPR map. Timed over all 8: in this process without Ray (the plain run), and on a
   local Ray started here with ``num_cpus`` 1 and 2 (1 or 2 worker processes describe chunks of
   64 frames; this process decodes the frames and, for FMPR, learns the model from the pass).
   ``--repeats`` rounds, each round the three settings in turn (a fresh Ray for each, started
   and warmed on one traversal outside the timing); medians over rounds and their ratios. Every
   Ray-built map is compared with the plain one (descriptors and arrays equal).
   ``--breakdown`` adds where the plain build's time goes (one more plain build of the 8,
   stages timed): the share that fleet tasks take (the plain map's describing; FMPR's motion,
   descriptors and HOG statistics) and the rest, which stays in this process (decoding the
   files, FMPR's key frames and patches, assembling the maps) and bounds any speed-up.
2. **Identity.** Every pairing ``datasets/gardens_point.toml`` declares (day_left -> day_right,
   day_right -> night_right, day_left -> night_right, synchronized; day_right -> day_left with
   VPR-Bench's tolerance list), every method of ``tubeloc.match.MATCHERS``, ``tubeloc eval`` at
   its defaults (``--no-plots``) once plainly and once with ``--ray`` (a local Ray the command
   starts): metrics.json equal up to the timing fields (``ms_per_frame``,
   ``reference_extract_ms``) and every ``matches/*.csv`` byte-equal.

Run (at nice 10 on a shared machine)::

    PYTHONPATH=src nice -n 10 python benchmarks/ray_scale.py [--repeats 3] [--length 150]
        [--data-root ../shared/data] [--cache benchmarks/.cache] [--skip-speed] [--skip-gp]
        [--breakdown]
        [--out out/ray_scale.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from _common import REPO, command_line, git_hash, machine

PLAIN_METHODS = ("nn", "seqslam", "ablem", "tubing")  # the plain map's matchers
TIMING = ("ms_per_frame", "reference_extract_ms")


def _traversals(cache: Path, length: float) -> list[Path]:
    """The 8 traversal folders (rendered on first use)."""
    from tubeloc.synth import apply_overrides, preset, write_dataset

    folders: list[Path] = []
    for seed in (0, 1):
        out = cache / f"ray_scale_small_{int(length)}m_seed{seed}"
        if not (out / "manifest.toml").is_file():
            write_dataset(apply_overrides(preset("small"), {"length": length}), out, seed=seed,
                          overwrite=True)  # fmt: skip
        names = [t.name for t in preset("small").traversals if t.end is None]
        folders += [out / n for n in names[:4]]
    return folders


def _same(a: Any, b: Any) -> bool:
    if set(a.descriptor_sets) != set(b.descriptor_sets) or set(a.arrays) != set(b.arrays):
        return False
    for key, d in a.descriptor_sets.items():
        if not np.array_equal(d.data, b.descriptors(key).data):
            return False
    return all(
        np.array_equal(v, b.arrays[k], equal_nan=v.dtype.kind == "f") for k, v in a.arrays.items()
    )


def _build_all(folders: list[Path], executor: Any) -> tuple[float, list[dict[str, Any]]]:
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import build_maps

    matchers = {n: create_matcher(n) for n in (*PLAIN_METHODS, "fmpr")}
    built = []
    t0 = time.perf_counter()
    for folder in folders:
        maps = build_maps(open_source(folder), matchers, executor=executor)
        built.append({"plain": maps["nn"], "fmpr": maps["fmpr"]})
    return time.perf_counter() - t0, built


def speed(folders: list[Path], repeats: int) -> dict[str, Any]:
    import ray

    from tubeloc.fleet import RayConfig, RayExecutor

    times: dict[str, list[float]] = {"plain": [], "ray_1": [], "ray_2": []}
    identical = True
    for r in range(repeats):
        seconds, reference = _build_all(folders, None)
        times["plain"].append(seconds)
        for workers in (1, 2):
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            try:
                with RayExecutor(RayConfig()) as ex:
                    _build_all(folders[:1], ex)  # workers started, tubeloc imported there
                    seconds, built = _build_all(folders, ex)
            finally:
                ray.shutdown()
            times[f"ray_{workers}"].append(seconds)
            identical &= all(
                _same(a[k], b[k]) for a, b in zip(reference, built, strict=True) for k in a
            )
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.1f} s" for k, v in times.items()),
              file=sys.stderr, flush=True)  # fmt: skip
    med = {k: statistics.median(v) for k, v in times.items()}
    frames = sum(len(list(f.glob("*.png"))) + len(list(f.glob("*.jpg"))) for f in folders)
    return {
        "traversals": len(folders),
        "frames": frames,
        "seconds": times,
        "median_s": med,
        "speedup_vs_plain": {k: med["plain"] / med[k] for k in ("ray_1", "ray_2")},
        "ray_2_over_ray_1": med["ray_1"] / med["ray_2"],
        "maps_identical": bool(identical),
    }


def breakdown(folders: list[Path]) -> dict[str, Any]:
    """Seconds of one plain build of ``folders`` by stage: what fleet tasks would take, the rest."""
    import logging
    import re

    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import build_maps

    stages: dict[str, float] = {}

    class _Stages(logging.Handler):  # FMPR logs its stage seconds at INFO after each learning
        def emit(self, record: logging.LogRecord) -> None:
            msg = record.getMessage()
            if msg.startswith("FMPR learning of"):
                for key, value in re.findall(r"(\w+) ([\d.]+) s", msg.split(":", 1)[1]):
                    stages[key] = stages.get(key, 0.0) + float(value)

    logger, handler = logging.getLogger("tubeloc.route.fmpr.build"), _Stages()
    level = logger.level
    logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    try:
        t0 = time.perf_counter()
        for folder in folders:
            sum(1 for _ in open_source(folder))
        decode = time.perf_counter() - t0
        plain = {n: create_matcher(n) for n in PLAIN_METHODS}
        timings: dict[str, list[float]] = {}
        t0 = time.perf_counter()
        for folder in folders:
            build_maps(open_source(folder), plain, timings=timings)
        plain_s = time.perf_counter() - t0
        fmpr = {"fmpr": create_matcher("fmpr")}
        t0 = time.perf_counter()
        for folder in folders:
            build_maps(open_source(folder), fmpr)
        fmpr_s = time.perf_counter() - t0
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    describe = sum(sum(v) for v in timings.values()) / 1e3
    # FMPR's "decode" (file, luma, resize) counted as this process's: the files are read here
    in_tasks = describe + sum(
        stages.get(k, 0.0) for k in ("motion", "descriptors", "hog_statistics")
    )
    total = plain_s + fmpr_s
    return {
        "decode_one_pass_s": decode,
        "plain_map_s": plain_s,
        "plain_map_describing_s": describe,
        "fmpr_map_s": fmpr_s,
        "fmpr_stages_s": stages,
        "total_s": total,
        "in_tasks_s": in_tasks,
        "in_tasks_share": in_tasks / total,
        "amdahl_bound_2_workers": 1.0 / ((1.0 - in_tasks / total) + in_tasks / total / 2.0),
    }


def _without_timing(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _without_timing(v) for k, v in x.items() if k not in TIMING}
    return x


def identity(data_root: Path) -> dict[str, Any]:
    from tubeloc.cli import main
    from tubeloc.io.dataset import load_manifest
    from tubeloc.match import MATCHERS

    every = sorted(MATCHERS.names())
    methods = ",".join(every)
    manifest = REPO / "datasets" / "gardens_point.toml"
    pairs = [f"{p.reference}:{p.query}" for p in load_manifest(manifest, data_root).pairs]
    out: dict[str, Any] = {"methods": methods, "pairings": {}}
    with tempfile.TemporaryDirectory(prefix="ray_scale_") as tmp:
        for pair in pairs:  # every pairing the manifest declares
            runs, seconds = {}, {}
            for fleet in ([], ["--ray"]):
                dest = Path(tmp) / f"{pair.replace(':', '_')}{'_ray' if fleet else ''}"
                t0 = time.perf_counter()
                rc = main(["eval", "--manifest", str(manifest), "--data-root", str(data_root),
                           "--pair", pair, "--methods", methods, "--out", str(dest),
                           "--no-plots", "-q", *fleet])  # fmt: skip
                seconds["ray" if fleet else "plain"] = time.perf_counter() - t0
                if rc != 0:
                    raise SystemExit(f"eval {pair} {' '.join(fleet)} exited {rc}")
                runs[bool(fleet)] = dest
            a, b = (json.loads((runs[f] / "metrics.json").read_text()) for f in (False, True))
            csvs = sorted(p.name for p in (runs[False] / "matches").glob("*.csv"))
            plain_dir, ray_dir = runs[False] / "matches", runs[True] / "matches"
            same_csv = all((plain_dir / n).read_bytes() == (ray_dir / n).read_bytes() for n in csvs)
            diff = [m for m in a["methods"] if _without_timing(a["methods"][m])
                    != _without_timing(b["methods"].get(m))]  # fmt: skip
            out["pairings"][pair] = {
                "metrics_identical": _without_timing(a) == _without_timing(b),
                "methods_differing": diff,
                "matches_identical": same_csv,
                "all_methods": sorted(a["methods"]) == sorted(b["methods"]) == every,
                "n_methods": len(a["methods"]),
                "n_query": a["n_query"],
                "p_at_full_recall_2": {
                    m: a["methods"][m]["precision_at_full_recall"]["2"] for m in a["methods"]
                },
                "seconds": seconds,
            }
            print(f"{pair}: {out['pairings'][pair]['metrics_identical']} "
                  f"({seconds['plain']:.0f} s / {seconds['ray']:.0f} s)", file=sys.stderr,
                  flush=True)  # fmt: skip
    out["all_identical"] = all(
        r["metrics_identical"] and r["matches_identical"] and r["all_methods"]
        for r in out["pairings"].values()
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--length", type=float, default=150.0, help="metres per synthetic traversal")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-gp", action="store_true")
    ap.add_argument("--breakdown", action="store_true", help="also time the plain build by stage")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    try:
        import ray  # noqa: F401
    except ImportError:
        print("ray_scale: needs Ray: pip install 'tubeloc[ray]'", file=sys.stderr)
        return 2
    result: dict[str, Any] = {
        "machine": machine(),
        "load_average": os.getloadavg(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": git_hash(),
        "command": command_line("ray_scale.py", argv),
    }
    if not args.skip_speed:
        args.cache.mkdir(parents=True, exist_ok=True)
        result["speed"] = speed(_traversals(args.cache, args.length), args.repeats)
    if args.breakdown:
        args.cache.mkdir(parents=True, exist_ok=True)
        result["breakdown"] = breakdown(_traversals(args.cache, args.length))
    if not args.skip_gp:
        if not (args.data_root / "vpr" / "gardens_point").is_dir():
            print(f"ray_scale: GardensPoint not found under {args.data_root}", file=sys.stderr)
            return 1
        result["identity"] = identity(args.data_root)
    result["load_average_end"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
