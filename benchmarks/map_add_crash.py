"""``tubeloc map add`` killed at random moments (issue 14): the map opens with the old or the new
experiences, never in between.

A plain map of the ``tiny`` synthetic preset's reference gets its ``night_stops`` traversal
appended (``--gt synchronized``) ``--kills`` times; each run is SIGKILLed after a random delay
(uniform up to a little more than one whole run, so some runs finish and some die in the save).
After each run the map is opened and its experiences counted. Run::

    PYTHONPATH=src python benchmarks/map_add_crash.py [--kills 30] [--out out/map_add_crash.json]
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
from pathlib import Path

from _common import REPO, git_hash, machine


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "map_add_crash.json")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO / "src"))
    import numpy as np

    from tubeloc.cli import main as cli
    from tubeloc.route.routemap import RouteMap
    from tubeloc.synth import tiny_dataset

    rng = np.random.default_rng(args.seed)
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    with tempfile.TemporaryDirectory() as tmp:
        street = tiny_dataset(Path(tmp) / "street").parent
        route = Path(tmp) / "r.tlmap"
        cli(["map", "build", str(street / "reference"), "-o", str(route), "--methods", "nn", "-q"])
        cmd = [sys.executable, "-m", "tubeloc", "map", "add", str(route),
               str(street / "night_stops"), "--gt", "synchronized", "-q"]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        whole = time.perf_counter() - t0
        counts = {"unchanged": 0, "added": 0, "other": 0, "unreadable": 0}
        for _ in range(args.kills):
            before = RouteMap.load(route).n_experiences
            proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)  # fmt: skip
            time.sleep(float(rng.uniform(0.3, whole * 1.1)))
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
            proc.wait()
            try:
                after = RouteMap.load(route).n_experiences
            except Exception:  # counted: must stay 0
                counts["unreadable"] += 1
                continue
            key = {0: "unchanged", 1: "added"}.get(after - before, "other")
            counts[key] += 1
        stale = sorted(p.name for p in Path(tmp).iterdir() if p.name.startswith(".tmp-"))
    report = {
        "machine": machine(), "commit": git_hash(), "kills": args.kills,
        "seconds_per_run": round(whole, 2), **counts, "stale_temp_files": len(stale),
    }  # fmt: skip
    print(json.dumps(report))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
