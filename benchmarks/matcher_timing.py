"""Time per query frame of every matcher for maps of 1k, 10k and 100k references.

Synthetic reference descriptors of each matcher's descriptor (right dimension, dtype and metric),
one real query description; the matcher is stepped through its warm-up first, then timed over
repeated steps (median). Extraction (describing one 640x480 frame) is timed separately, once per
descriptor. Single-threaded (the target is one CPU core). Run::

    .venv/bin/python benchmarks/matcher_timing.py [--sizes 1000,10000,100000] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from _common import header, median_ms, single_thread, table


def synthetic_references(desc, n: int, rng: np.random.Generator) -> np.ndarray:
    if desc.metric == "hamming":
        return rng.integers(0, 256, (n, desc.dim), dtype=np.uint8)
    if np.dtype(desc.dtype) == np.uint8:
        return rng.integers(0, 256, (n, desc.dim), dtype=np.uint8)
    data = rng.standard_normal((n, desc.dim)).astype(desc.dtype)
    if desc.metric == "cosine":
        data /= np.linalg.norm(data, axis=1, keepdims=True)
    return data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--methods", default=None, help="comma-separated (default: all registered)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    args = ap.parse_args(argv)
    single_thread()
    from tubeloc.config import config_to_dict
    from tubeloc.match import MATCHERS, create_matcher
    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    sizes = [int(s) for s in args.sizes.split(",")]
    methods = args.methods.split(",") if args.methods else MATCHERS.names()
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (480, 640), dtype=np.uint8)
    rows = []
    extract_rows = {}
    for name in methods:
        matcher = create_matcher(name)
        desc = matcher.descriptors[0]
        if desc.name not in extract_rows:
            extract_rows[desc.name] = median_ms(lambda d=desc: d.describe_query(frame), 20)
        query = desc.describe_query(frame)
        times = []
        for n in sizes:
            data = synthetic_references(desc, n, rng)
            frames = FrameTable(
                np.arange(n),
                [""] * n,
                np.full(n, np.nan),
                np.full(n, np.nan),
                np.full(n, np.nan),
                ["unknown"] * n,
            )
            route = RouteMap(frames)
            route.add_descriptors(
                DescriptorSet(
                    desc.key,
                    desc.name,
                    config_to_dict(desc.config),
                    desc.metric,
                    data,
                    np.arange(n),
                )
            )
            matcher.reset(route)
            warm = 40 + getattr(matcher, "lookahead", 0)
            reps = args.repeats if n < 100_000 else max(5, args.repeats // 3)
            times.append(
                median_ms(lambda m=matcher, q=query: m.step_described(q), reps, warmup=warm)
            )
            print(f"{name} {n}: {times[-1]:.3f} ms", file=sys.stderr)
            del route, data
        rows.append([name, desc.name, *times, times[-1] / times[0]])
    head = [
        "matcher",
        "descriptor",
        *[f"{n // 1000}k refs (ms)" for n in sizes],
        f"ratio {sizes[-1] // 1000}k/{sizes[0] // 1000}k",
    ]
    text = (
        header(
            "Matcher time per query frame (search only) vs. map size",
            "python benchmarks/matcher_timing.py",
        )
        + "\n"
        + table(head, rows)
        + "\n\n"
    )
    text += "Descriptor extraction per 640x480 query frame (median ms, all query shifts):\n\n"
    text += table(["descriptor", "ms"], [[k, v] for k, v in extract_rows.items()]) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
