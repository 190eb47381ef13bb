"""CPU time and peak memory per image of the inpainting methods and the large-image strategies.

Measured: every classical method (Telea, Navier–Stokes, biharmonic) at 256 and 512 (direct);
every large-image strategy at 512 and 1024 with Telea; each deep model at 256 and with every
strategy at 512 (``load_inpainter``; without shipped weights a freshly initialized
full-size generator is timed instead, said in the notes). Reported: median wall time and median
CPU time (``process_time``) over repeats after a warm-up, the peak of Python/numpy allocations
during one call (``tracemalloc``; OpenCV's and torch's native buffers are not seen by it) and the
process's peak RSS at the end (``resource``). Single-threaded (the target is one CPU core). The
mask is a fixed seeded union of a rectangle and free-form strokes (about 30 % hole) on a real
CamVid test frame (a synthetic texture when the data are absent). Run::

    .venv/bin/python benchmarks/inpaint_timing.py [--repeats 5] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from _common import REPO, command_line, header, single_thread, table

CLASSICAL = ("telea", "ns", "biharmonic")
STRATEGIES = ("direct", "resize", "crop", "tile", "subsample")


def test_image(size: int) -> np.ndarray:
    from tubeloc.inpaint.data import load_image, test_files

    root = REPO.parent / "shared" / "data"
    try:
        return load_image(test_files(root, ["camvid_val"])[0], size)
    except Exception:  # data absent: a smooth random texture
        import cv2

        rng = np.random.default_rng(0)
        noise = rng.random((size, size, 3)).astype(np.float32)
        return np.clip(cv2.GaussianBlur(noise, (0, 0), size / 64) * 2 - 0.5, 0, 1)


def test_mask(size: int) -> np.ndarray:
    from tubeloc.inpaint.masks import generate

    rng = np.random.default_rng(size)
    return generate("rect", size, size, rng) | generate("freeform", size, size, rng)


def measure(fn: Callable[[], object], repeats: int) -> tuple[float, float, float]:
    """(median wall ms, median CPU ms, tracemalloc peak MiB); the first call is the warm-up and
    is the one traced for memory (tracing slows it, so it is not timed)."""
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append((time.perf_counter() - w0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
    return statistics.median(walls), statistics.median(cpus), peak / 2**20


def deep_models(notes: list[str]) -> dict[str, Any]:
    from tubeloc.errors import TubelocError
    from tubeloc.inpaint.api import make_inpainter
    from tubeloc.inpaint.generators import GENERATORS

    found: dict[str, Any] = {}
    for name in GENERATORS.names():
        try:
            found[name] = make_inpainter(name)
            continue
        except TubelocError as exc:
            reason = str(exc)
        try:  # timing does not depend on the weights: time a fresh full-size network
            from tubeloc.inpaint import deep

            net = deep.build(name)
            net.eval()
            found[name] = deep.DeepInpainter(name, net, 256, f"{name} fresh init (timing only)")
            notes.append(
                f"{name}: {reason}; timed with a freshly initialized full-size generator "
                "(default config; time, memory and parameters only — outputs meaningless)"
            )
        except Exception as exc:  # module or torch missing
            notes.append(f"{name} skipped: {reason}; no network either ({exc})")
    return found


def n_parameters(model: Any) -> str:
    net = getattr(model, "network", None)
    if net is None or not hasattr(net, "parameters"):
        return "–"
    return f"{sum(p.numel() for p in net.parameters()) / 1e6:.2f} M"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--deep-repeats", type=int, default=1, help="repeats of deep-model timings")
    p.add_argument("--no-deep", action="store_true", help="classical methods only")
    p.add_argument("--out", type=Path, default=None, help="Markdown output (default stdout)")
    args = p.parse_args(argv)
    single_thread()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from tubeloc.inpaint.api import inpaint, make_inpainter

    notes: list[str] = []
    rows: list[list[object]] = []

    def add(method: str, strategy: str, size: int, model: Any, repeats: int) -> None:
        image, mask = test_image(size), test_mask(size)
        wall, cpu, peak = measure(
            lambda: inpaint(image, mask, model=model, strategy=strategy), repeats
        )
        rows.append([method, strategy, size, f"{mask.mean():.2f}", wall, cpu, peak])
        print(f"{method} {strategy} {size}: {wall:.1f} ms", file=sys.stderr)

    for name in CLASSICAL:
        model = make_inpainter(name)
        for size in (256, 512):
            add(name, "direct", size, model, args.repeats if name != "biharmonic" else 3)
    telea = make_inpainter("telea")
    for size in (512, 1024):
        for strategy in STRATEGIES:
            add("telea", strategy, size, telea, args.repeats)
    params: list[list[object]] = []
    if not args.no_deep:
        for name, model in deep_models(notes).items():
            params.append([name, n_parameters(model), getattr(model, "native_size", "–")])
            add(name, "direct", 256, model, args.deep_repeats)
            for strategy in STRATEGIES:  # 512: one pass, or 4 sub-images / tiles of 256
                add(name, strategy, 512, model, args.deep_repeats)
    else:
        notes.append("deep models not measured (--no-deep)")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    text = header(
        "Inpainting time per image (CPU, single thread)", command_line("inpaint_timing.py", argv)
    )
    text += "\n" + table(
        ["method", "strategy", "size", "hole", "wall ms", "CPU ms", "py peak MiB"], rows
    )
    if params:
        text += "\n\n" + table(["model", "parameters", "native size"], params)
    text += f"\n\nProcess peak RSS: {rss:.0f} MiB.\n"
    for note in notes:
        text += f"\n* {note}"
    text += "\n"
    if args.out:
        args.out.write_text(text, encoding="utf-8")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
