"""A large map read on demand: the time of a matcher's ``reset`` with the rows' stored CRC-32
(maps written since 2026-12-22) against the same file without it (the full pass over the rows
that fingerprinting the stored candidate index used to take on every reset).

The map is ``benchmarks/map_scale.py``'s walk map (synthetic ``lowres``-shaped rows, nn's and
tubing's IVF-PQ indexes stored); a copy of the file has its ``*/crc32`` arrays deleted (what a
map written before reads like). Each variant: ``RouteMap.load`` (lazy) then ``reset`` of nn and
of tubing (``lowres``, index on), in a fresh process per repeat (cold page cache is not forced:
the first repeat reads the file from disk, the later ones mostly from the OS cache); medians.

Run::

    PYTHONPATH=src nice -n 10 python benchmarks/map_reset.py [--n 100000] [--repeats 3]
        [--tmp DIR] [--out out/map_reset.json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import sqlite3  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent


def _child(path: str) -> None:
    """One repeat: open lazily, reset nn and tubing, print the seconds as JSON."""
    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap

    t0 = time.perf_counter()
    route = RouteMap.load(path, lazy=True)
    out = {"open_s": time.perf_counter() - t0}
    nn = create_matcher("nn", {"nn": {"index": "ivfpq"}})
    t0 = time.perf_counter()
    nn.reset(route)
    out["nn_reset_s"] = time.perf_counter() - t0
    tub = create_matcher("tubing", {"tubing": {"descriptor": "lowres", "index": "ivfpq"}})
    t0 = time.perf_counter()
    tub.reset(route)
    out["tubing_reset_s"] = time.perf_counter() - t0
    out["nn_index"] = nn._index is not None
    print(json.dumps(out))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tmp", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(args.child)
        return 0
    sys.path.insert(0, str(HERE))
    import map_scale  # the walk map of the large-map benchmark

    tmp = Path(tempfile.mkdtemp(prefix="map_reset_", dir=args.tmp))
    try:
        built = map_scale.build_walk(args.n, tmp)
        path = tmp / f"walk_{args.n}.tlmap"
        old = tmp / "before_crc.tlmap"
        shutil.copy(path, old)
        with contextlib.closing(sqlite3.connect(old)) as conn:
            conn.execute("DELETE FROM arrays WHERE name LIKE '%/crc32'")
            conn.commit()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
        runs: dict[str, list[dict]] = {"stored crc": [], "no stored crc (older map)": []}
        for _ in range(args.repeats):  # alternated, so the machine's load falls on both
            for label, p in (("stored crc", path), ("no stored crc (older map)", old)):
                res = subprocess.run(
                    [sys.executable, __file__, "--child", str(p)],
                    capture_output=True, text=True, env=env, check=True,
                )  # fmt: skip
                runs[label].append(json.loads(res.stdout.strip().splitlines()[-1]))
        report: dict = {"n": args.n, "build": built, "variants": {}}
        print(f"map of {args.n} rows, {built['descriptor_mb']} MB of descriptors, medians of "
              f"{args.repeats}:")  # fmt: skip
        print("| variant | open s | nn reset s | tubing reset s |")
        print("|---|---|---|---|")
        for label, rows in runs.items():
            med = {k: statistics.median(r[k] for r in rows)
                   for k in ("open_s", "nn_reset_s", "tubing_reset_s")}  # fmt: skip
            report["variants"][label] = {"median": med, "runs": rows}
            print(f"| {label} | {med['open_s']:.2f} | {med['nn_reset_s']:.2f} | "
                  f"{med['tubing_reset_s']:.2f} |")  # fmt: skip
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(report, indent=1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
