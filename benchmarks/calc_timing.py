"""Descriptor extraction time of the learned ``calc`` descriptor per 120 x 160 frame, one core.

ONNX Runtime (``intra_op_num_threads = 1``; float and the shipped static int8 export,
``calc.precision``) against torch (``torch.set_num_threads(1)``), for
streaming (one frame per call, what a vehicle does) and batch (``--batch`` frames per call, map
building), medians over repeats after a warm-up; the raw low-res descriptor (``lowres``) is timed
in the same run as the baseline, and the HOG training target (OpenCV vs. numpy) per image. Frames
are real GardensPoint images when ``../shared/data`` is present, else seeded random images (the
network's cost does not depend on the content). Run::

    .venv/bin/python benchmarks/calc_timing.py [--weights ours] [--repeats 50] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from _common import REPO, command_line, header, median_ms, single_thread, table


def frames(n: int) -> list[np.ndarray]:
    import cv2

    folder = REPO.parent / "shared" / "data" / "vpr" / "gardens_point" / "day_right"
    files = sorted(folder.glob("*.jpg"))[:n] if folder.is_dir() else []
    if len(files) == n:
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
        return [cv2.resize(im, (160, 120), interpolation=cv2.INTER_AREA) for im in images]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(n)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="ours", help="calc.weights (shipped name or path)")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    args = ap.parse_args(argv)
    single_thread()
    import torch

    torch.set_num_threads(1)
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.nn.hog_target import hog_targets

    images = frames(args.batch)
    rows = []
    results: dict[str, float] = {}
    variants = [("onnxruntime", "fp32"), ("onnxruntime", "int8"), ("torch", "fp32")]
    if args.weights not in ("ours", "warp"):  # int8 is shipped for the shipped models only
        variants.remove(("onnxruntime", "int8"))
    for backend, precision in variants:
        d = DESCRIPTORS.create(
            "calc", weights=args.weights, backend=backend, batch=args.batch, precision=precision
        )
        stream = median_ms(lambda d=d: d.describe(images[0]), args.repeats, warmup=5)
        batch = median_ms(lambda d=d: d.describe_batch(images), max(5, args.repeats // 5))
        name = backend if precision == "fp32" else f"{backend} {precision}"
        results[name] = stream
        rows.append([f"calc ({name})", stream, batch / len(images)])
    low = DESCRIPTORS.create("lowres")
    stream = median_ms(lambda: low.describe_query(images[0]), args.repeats)
    batch = median_ms(lambda: [low.describe(im) for im in images], max(5, args.repeats // 5))
    rows.append(["lowres (query, 9 shifts; reference batch)", stream, batch / len(images)])
    stack = np.stack(images)
    for backend in ("opencv", "numpy"):
        t = median_ms(lambda b=backend: hog_targets(stack, b), max(5, args.repeats // 5))  # type: ignore[misc]
        rows.append([f"HOG target ({backend}, training only)", float("nan"), t / len(images)])
    text = header(
        "calc descriptor extraction, one core (ms per 120 x 160 frame, median)",
        command_line("calc_timing.py", argv),
    )
    text += "\n" + table(
        ["descriptor", "streaming (1 frame / call)", f"batch ({args.batch} / call)"], rows
    )
    faster = min(results, key=results.__getitem__)
    ratios = ", ".join(f"{results[k] / results['onnxruntime']:.2f}x {k}" for k in results)
    text += (
        f"\n\nFastest on one thread (streaming): {faster}. Streaming time relative to "
        f"onnxruntime fp32: {ratios}. Target: <= 3 ms.\n"
    )
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
