"""Where FMPR's online time goes: cProfile of ``step(frame)`` over a query (one core).

The demo route's FMPR map and ``--query`` frames decoded as in ``fmpr_timing.py``; a warm-up
pass, then ``--repeats`` passes under cProfile, the top ``--top`` functions by own time. Run::

    .venv/bin/python benchmarks/fmpr_profile.py [--method fmpr] [--query day_varying]
        [--kernels auto|numpy|numba]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import logging  # noqa: E402
import pstats  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from _common import REPO, single_thread  # noqa: E402
from fmpr_timing import decode, demo_dataset  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--method", default="fmpr")
    ap.add_argument("--query", default="day_varying")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--sort", default="tottime")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--kernels", default="auto", choices=("auto", "numpy", "numba"))
    args = ap.parse_args(argv)
    single_thread()
    logging.basicConfig(level=logging.ERROR)
    from tubeloc.io.dataset import load_manifest
    from tubeloc.match import create_matcher
    from tubeloc.route.fmpr import build_fmpr_map

    ds = load_manifest(demo_dataset(args.cache))
    route = build_fmpr_map(ds.open("reference"))
    frames = decode(ds.open(args.query))
    m = create_matcher(args.method, {args.method: {"kernels": args.kernels}})
    m.reset(route)
    for f in frames:
        m.step(f)
    prof = cProfile.Profile()
    for _ in range(args.repeats):
        m.reset(route)
        prof.enable()
        for f in frames:
            m.step(f)
        prof.disable()
    n = args.repeats * len(frames)
    print(f"{args.method} on {args.query}: {n} frames profiled", file=sys.stderr)
    stats = pstats.Stats(prof, stream=sys.stdout)
    stats.sort_stats(args.sort).print_stats(args.top)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
