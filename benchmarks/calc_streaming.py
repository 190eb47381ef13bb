"""Streaming extraction of the ``calc`` descriptor on one core: the file's graph vs. the
streaming graph (``calc.fast_graph``, :mod:`tubeloc.nn.streaming`), in the same run.

For each weights x precision: ``describe(frame)`` one frame per call (what a vehicle does), the
baseline (``fast_graph=False``) and the streaming graph timed *alternately* (one call each, in
turn, so a loaded machine slows both alike), medians and their ratio; frames at the network
size (160 x 120) and at the camera's size (GardensPoint 960 x 540, resized inside). Then where a
streamed frame's time goes: the stages (resize, [0, 1] scaling, OpenCV LCN, the ONNX Runtime
call, the L2 normalization) and ONNX Runtime's own per-node profile of both graphs (one
thread). Run::

    .venv/bin/python benchmarks/calc_streaming.py [--weights metric,random] [--repeats 200]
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

from _common import REPO, command_line, emit, header, median_ms, single_thread, table


def camera_frames(n: int) -> list[np.ndarray]:
    import cv2

    folder = REPO.parent / "shared" / "data" / "vpr" / "gardens_point" / "day_right"
    files = sorted(folder.glob("*.jpg"))[:n] if folder.is_dir() else []
    if len(files) == n:
        return [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (540, 960), dtype=np.uint8) for _ in range(n)]


def alternate(fns: list[Any], repeats: int, warmup: int = 5) -> list[tuple[float, float]]:
    """``(wall, cpu)`` median ms of each function, called in turn (round robin) ``repeats``
    times. ``cpu`` is this thread's CPU time (``time.thread_time``): with one ONNX Runtime
    thread the whole call runs on the calling thread, so on a shared machine it counts the
    cycles the frame costs and not the time spent waiting for the core (wall)."""
    for fn in fns:
        for _ in range(warmup):
            fn()
    wall: list[list[float]] = [[] for _ in fns]
    cpu: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            c0 = time.thread_time()
            t0 = time.perf_counter()
            fn()
            wall[k].append((time.perf_counter() - t0) * 1e3)
            cpu[k].append((time.thread_time() - c0) * 1e3)
    return [(statistics.median(w), statistics.median(c)) for w, c in zip(wall, cpu, strict=True)]


def node_profile(model: str | bytes, x: np.ndarray, runs: int) -> dict[str, float]:
    """Median kernel time (ms) per ONNX node over ``runs`` one-thread runs."""
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.enable_profiling = True
        options.profile_file_prefix = os.path.join(tmp, "p")
        session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        for _ in range(runs):
            session.run(None, {"image": x})
        events = json.loads(Path(session.end_profiling()).read_text())
    per: dict[str, list[float]] = {}
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            label = f"{e['args'].get('op_name', '?')} {e['name'][: -len('_kernel_time')]}"
            per.setdefault(label, []).append(e["dur"] / 1e3)
    return {k: statistics.median(v) for k, v in per.items()}


def grouped(profile: dict[str, float]) -> dict[str, float]:
    """Node times summed into the parts of the network."""
    out: dict[str, float] = {}
    for label, ms in profile.items():
        op, name = label.split(" ", 1)
        if "/lcn/" in name:
            part = "input LCN (in the graph)"
        elif "conv2" in name or name.startswith("/Relu_1"):
            part = "conv2 (+ReLU)"
        elif op == "Pow" or "__sqrt" in name or "__mul" in name:
            part = "LRN power (Pow, or Sqrt·Sqrt·Mul)"
        elif "conv1" in name or name.startswith("/Relu_output"):
            part = "conv1 (+ReLU)"
        else:
            part = "rest (LRN band conv, pools, conv3, reorders)"
        out[part] = out.get(part, 0.0) + ms
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--weights", default="metric,random", help="shipped calc weights or .onnx files, comma list"
    )
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--out", default=None, help="also write the markdown here")
    args = ap.parse_args(argv)
    single_thread()
    import cv2

    from tubeloc.describe import DESCRIPTORS
    from tubeloc.describe.lowres import resize_to
    from tubeloc.nn.streaming import lcn_images, streaming_model
    from tubeloc.nn.weights import resolve_weights

    big = camera_frames(8)
    small = [cv2.resize(f, (160, 120), interpolation=cv2.INTER_AREA) for f in big]
    rows = []
    for name in args.weights.split(","):
        # a path to an .onnx export runs as it is (an int8 one is its own file)
        for precision in ("fp32",) if name.endswith(".onnx") else ("fp32", "int8"):
            made = [
                DESCRIPTORS.create("calc", weights=name, precision=precision, fast_graph=fast)
                for fast in (False, True)
            ]
            for size, frames in (("160x120", small), (f"{big[0].shape[1]}x{big[0].shape[0]}", big)):
                it = iter(range(10**9))
                fns = [
                    lambda d=d, fr=frames, it=it: d.describe(fr[next(it) % len(fr)]) for d in made
                ]
                (base, base_cpu), (fast, fast_cpu) = alternate(fns, args.repeats)
                rows.append(
                    [
                        f"{name} {precision}",
                        size,
                        base,
                        fast,
                        base_cpu,
                        fast_cpu,
                        fast_cpu / base_cpu,
                    ]
                )
    text = header(
        "calc streaming extraction, one core: the file's graph vs. the streaming graph "
        "(ms per frame, medians, alternated calls; wall clock and this thread's CPU time)",
        command_line("calc_streaming.py", argv),
    )
    text += "\n" + table(
        [
            "weights",
            "frame",
            "baseline, wall",
            "streaming, wall",
            "baseline, CPU",
            "streaming, CPU",
            "ratio (CPU)",
        ],
        rows,
    )

    # where the time goes (first weights, float)
    name = args.weights.split(",")[0]
    path = resolve_weights(name, ".onnx")
    d = DESCRIPTORS.create("calc", weights=name)
    d.describe(small[0])
    session_fast = streaming_model(path)
    assert session_fast is not None
    from tubeloc.describe.calc import ort_session

    fast_session = ort_session(session_fast[0], 1)
    frame = big[0]
    buf = np.empty((1, 1, 120, 160), np.float32)
    tiny = resize_to(frame, (160, 120))
    norm_in = np.random.default_rng(0).random((1, 1064), dtype=np.float32)
    reps = max(20, args.repeats // 2)
    stages = [
        ("resize 960x540 -> 160x120 (INTER_AREA)", lambda: resize_to(frame, (160, 120))),
        ("scale to [0, 1]", lambda: np.multiply(tiny, np.float32(1 / 255), out=buf[0, 0])),
        ("input LCN, OpenCV (lcn_images)", lambda: lcn_images(buf.copy())),
        ("ONNX Runtime run, streaming graph", lambda: fast_session.run(None, {"image": buf})),
        (
            "L2 normalization",
            lambda: norm_in / np.maximum(np.linalg.norm(norm_in, axis=1, keepdims=True), 1e-12),
        ),
    ]
    srows = [[label, median_ms(fn, reps)] for label, fn in stages]
    text += "\n\nStages of one streamed frame (weights " + name + ", fp32):\n\n"
    text += table(["stage", "ms (median)"], srows)
    x = np.random.default_rng(0).random((1, 1, 120, 160), dtype=np.float32)
    plain_p = grouped(node_profile(str(path), x, reps))
    fast_p = grouped(node_profile(session_fast[0], lcn_images(x.copy()), reps))
    parts = sorted(set(plain_p) | set(fast_p), key=lambda p: -plain_p.get(p, 0.0))
    prows = [[p, plain_p.get(p, 0.0), fast_p.get(p, 0.0)] for p in parts]
    prows.append(["sum of node medians", sum(plain_p.values()), sum(fast_p.values())])
    text += "\n\nONNX Runtime per-node profile, one thread (ms, summed medians per part):\n\n"
    text += table(["part", "file's graph", "streaming graph"], prows)
    return emit(text + "\n", Path(args.out) if args.out else None)


if __name__ == "__main__":
    sys.exit(main())
