"""Route-map save/load time for a large map (the issue asks: well under a second per 100 MB).

Builds a synthetic map of N frames with the FMPR ``lowres`` layout (3 072 uint8 per frame) and an
LDB set, saves it, loads it back (median of repeats) and reports seconds per 100 MB. Run::

    .venv/bin/python benchmarks/routemap_io.py [--frames 100000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import header, table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    n = args.frames
    rng = np.random.default_rng(0)
    frames = FrameTable(
        np.arange(n),
        [f"frame_{i:06d}.png" for i in range(n)],
        np.arange(n) / 25,
        np.full(n, np.nan),
        np.full(n, np.nan),
        ["normal"] * n,
    )
    route = RouteMap(frames)
    route.add_descriptors(
        DescriptorSet(
            "lowres:x",
            "lowres",
            {},
            "l1",
            rng.integers(0, 256, (n, 3072), dtype=np.uint8),
            np.arange(n),
        )
    )
    route.add_descriptors(
        DescriptorSet(
            "ldb:x",
            "ldb",
            {},
            "hamming",
            rng.integers(0, 256, (n, 174), dtype=np.uint8),
            np.arange(n),
        )
    )
    mbytes = sum(d.data.nbytes for d in route.descriptor_sets.values()) / 1e6
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as tmp:
        path = Path(tmp) / "big.tlmap"
        t0 = time.perf_counter()
        route.save(path)
        save_s = time.perf_counter() - t0
        loads = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            back = RouteMap.load(path)
            loads.append(time.perf_counter() - t0)
            del back
        size = path.stat().st_size / 1e6
    load_s = float(np.median(loads))
    text = header("Route-map file I/O", f"python benchmarks/routemap_io.py --frames {n}") + "\n"
    text += (
        table(
            [
                "frames",
                "descriptor MB",
                "file MB",
                "save s",
                "load s (median)",
                "load s per 100 MB",
            ],
            [[n, mbytes, size, save_s, load_s, load_s / mbytes * 100]],
        )
        + "\n"
    )
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
