"""Tubing search vs. full search per frame, by map size (issue 4, speed; ``deep.md`` §5).

For each map size (default 1k, 5k, 10k, 100k references) a synthetic route of unit float32
descriptors of dimension 1 064 (the ``calc`` descriptor's) is drawn: a smooth random walk, so
neighbouring references look alike as on a real route. A query journey of ``--frames`` frames
follows it from an unknown start at a varying speed (0.5–1.5 references per frame), each query
the reference at its position plus noise. Timed per frame, extraction excluded (descriptors are
precomputed), medians over the frames, in one run:

* *full search*: one matrix–vector product over all references (``P @ q``) and its argmax —
  what single nearest neighbour costs with this descriptor;
* *tubing*: :meth:`tubeloc.match.tubing.TubingMatcher.step_described` over the same map, median
  over all frames and over its ``tracking`` frames (the local search of §4), plus the share of
  frames in tracking.

Then extraction + search end to end for one map size (``--e2e-size``): the registered
``--descriptor`` (``calc`` when present, else ``hog_calc`` as a stand-in of similar cost) on
120 × 160 frames, plus the median search of each method on that map. Run::

    .venv/bin/python benchmarks/tubing_timing.py [--sizes 1000,5000,10000,100000]
        [--frames 300] [--out out/tubing_timing.md]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from _common import header, single_thread, table

DIM = 1064


def _route(n: int, rng, smooth: float = 0.9):  # type: ignore[no-untyped-def]
    """``(n, DIM) float32`` unit rows: an AR(1) random walk (consecutive cosine ~ ``smooth``)."""
    import numpy as np

    x = np.empty((n, DIM), np.float32)
    cur = rng.standard_normal(DIM).astype(np.float32)
    step = np.float32(np.sqrt(1.0 - smooth**2))
    for i in range(n):  # one-off data generation, not the measured code
        cur = np.float32(smooth) * cur + step * rng.standard_normal(DIM).astype(np.float32)
        x[i] = cur
    x = np.abs(x)  # non-negative like a ReLU output
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return x


def _queries(refs, n_frames: int, rng, noise: float = 0.5):  # type: ignore[no-untyped-def]
    import numpy as np

    n = refs.shape[0]
    start = int(rng.integers(0, max(1, n - 2 * n_frames)))
    speed = 1.0 + 0.5 * np.sin(np.linspace(0, 6 * np.pi, n_frames))
    pos = np.minimum(n - 1, start + np.cumsum(speed).astype(np.int64))
    q = refs[pos] + noise * np.abs(rng.standard_normal((n_frames, DIM))).astype(np.float32) / 30
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.astype(np.float32), pos


def _map(refs, desc):  # type: ignore[no-untyped-def]
    import numpy as np

    from tubeloc.config import config_to_dict
    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    n = refs.shape[0]
    idx = np.arange(n)
    table_ = FrameTable(
        idx, [str(i) for i in idx], idx.astype(float), np.full(n, np.nan), np.full(n, np.nan),
        ["unknown"] * n,
    )  # fmt: skip
    route = RouteMap(table_, meta={})
    route.add_descriptors(
        DescriptorSet(desc.key, desc.name, config_to_dict(desc.config), "cosine", refs, idx)
    )
    return route


def main(argv: list[str] | None = None) -> int:
    single_thread()  # before numpy loads: one BLAS thread
    import numpy as np

    from tubeloc.describe import DESCRIPTORS
    from tubeloc.describe.base import DescriptorBase
    from tubeloc.match.tubing import TubingConfig, TubingMatcher

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,5000,10000,100000")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--e2e-size", type=int, default=5000)
    default_desc = "calc" if "calc" in DESCRIPTORS else "hog_calc"
    ap.add_argument("--descriptor", default=default_desc)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    from tubeloc.config import parse_overrides

    overrides = parse_overrides(args.overrides).get("tubing", {})

    @dataclass(frozen=True)
    class _FixedConfig:
        dim: int = DIM  # length of the precomputed vectors

    class _Fixed(DescriptorBase):
        """Precomputed 1 064-d vectors (the benchmark never describes a frame)."""

        name = "fixed1064"
        metric = "cosine"

        def __init__(self) -> None:
            super().__init__(_FixedConfig())
            self.dim = DIM

    rng = np.random.default_rng(args.seed)
    rows = []
    e2e_search: dict[str, float] = {}
    for n in [int(s) for s in args.sizes.split(",")]:
        refs = _route(n, rng)
        queries, _truth = _queries(refs, args.frames, rng)
        desc = _Fixed()
        cfg = TubingConfig(descriptor=desc.name, **overrides)
        matcher = TubingMatcher(cfg, desc)
        matcher.reset(_map(refs, desc))
        t_tub, states = [], []
        for q in queries:
            t0 = time.perf_counter()
            m = matcher.step_described(q)
            t_tub.append((time.perf_counter() - t0) * 1e3)
            states.append(m.state)
        t_full = []
        for q in queries:
            t0 = time.perf_counter()
            int(np.argmax(refs @ q))
            t_full.append((time.perf_counter() - t0) * 1e3)
        tracking = [t for t, s in zip(t_tub, states, strict=True) if s == "tracking"]
        full = statistics.median(t_full)
        tub_all = statistics.median(t_tub)
        tub_trk = statistics.median(tracking) if tracking else float("nan")
        mean_all = statistics.fmean(t_tub)
        rows.append(
            [n, full, tub_all, tub_trk, mean_all, full / tub_all, full / mean_all,
             len(tracking) / len(states)]
        )  # fmt: skip
        if n == args.e2e_size:
            e2e_search = {"full": full, "tubing": tub_all}
        print(f"done: {n} references", file=sys.stderr)
    text = header(
        "Tubing search vs. full search per frame (dim 1064 float32, extraction excluded)",
        ("python benchmarks/tubing_timing.py " + " ".join(argv or sys.argv[1:])).strip(),
    )
    text += (
        f"\n{args.frames} query frames per map size, unknown start, speed 0.5-1.5 refs/frame; "
        "one thread.\n\n"
    )
    text += table(
        ["references", "full search ms (median)", "tubing ms (median, all)",
         "tubing ms (median, tracking)", "tubing ms (mean, all)", "speed-up (medians)",
         "speed-up (full median / tubing mean)", "frames tracking"],
        rows,
    )  # fmt: skip
    # ---- end to end: extraction + search ------------------------------------------------------
    from tubeloc.errors import TubelocError

    frame_rng = np.random.default_rng(args.seed + 1)
    frames = [frame_rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(40)]
    ext = DESCRIPTORS.create(args.descriptor)
    try:
        for f in frames[:3]:
            ext.describe_query(f)  # warm-up (loads a model on first use)
    except TubelocError as exc:  # e.g. calc registered but its weights not shipped yet
        print(f"{args.descriptor}: {exc}; extraction timed with hog_calc", file=sys.stderr)
        args.descriptor = "hog_calc"
        ext = DESCRIPTORS.create("hog_calc")
    t_ext = []
    for f in frames:
        t0 = time.perf_counter()
        ext.describe_query(f)
        t_ext.append((time.perf_counter() - t0) * 1e3)
    ex = statistics.median(t_ext)
    if e2e_search:
        text += (
            f"\n\nEnd to end at {args.e2e_size} references, extraction with `{args.descriptor}` "
            "(120 x 160 frames, streaming, one at a time):\n\n"
        )
        text += table(
            ["method", "extraction ms", "search ms", "total ms"],
            [
                ["full search", ex, e2e_search["full"], ex + e2e_search["full"]],
                ["tubing", ex, e2e_search["tubing"], ex + e2e_search["tubing"]],
            ],
        )
        text += (
            f"\n\nRatio total full / total tubing: "
            f"{(ex + e2e_search['full']) / (ex + e2e_search['tubing']):.2f}x.\n"
        )
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
