"""Memory: ``localize`` on a 10^5-frame stream keeps a flat RSS; ``inpaint run`` on a
10000 x 10000 image stays under its budget (issue 12, item 8).

* ``localize``: the tiny synthetic street (:func:`tubeloc.synth.tiny_dataset`) is mapped, and a
  video of ``--frames`` frames is written that drives along its reference traversal back and
  forth (so the answers stay meaningful); ``tubeloc localize`` streams it to a pipe while the
  process's RSS is sampled from ``/proc``. Reported per matcher: RSS at the first answer
  (``start``, imports and the map loaded), after ``--warm`` answers, the peak after that, the
  last sample (``end``), and the growth per 10^4 frames after the warm-up.
* ``inpaint run``: a smooth 10000 x 10000 RGB PNG with holes covering a few percent (rectangles
  and strokes), inpainted with Telea; peak RSS from ``wait4`` (``ru_maxrss``) and wall time;
  ``--baseline`` also runs it without tiles (``--tile-above`` beyond the image) for comparison.

Usage::

    python benchmarks/memory.py [--frames 100000] [--methods nn,fmpr] [--side 10000]
                                [--baseline] [--json out/memory.json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def stream_video(ref: Path, path: Path, frames: int) -> None:
    """``frames`` frames of ``ref``'s images, forward then backward, as an MJPG AVI."""
    files = sorted(ref.glob("frame_*.png"))
    images = [cv2.imread(str(f)) for f in files]
    order = list(range(len(images))) + list(range(len(images) - 2, 0, -1))
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
    if not writer.isOpened():
        raise RuntimeError("this OpenCV build cannot write MJPG AVI")
    for i in range(frames):
        writer.write(images[order[i % len(order)]])
    writer.release()


def localize_rss(route: Path, video: Path, method: str, warm: int) -> dict[str, float | int]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tubeloc",
            "localize",
            str(route),
            str(video),
            "--method",
            method,
            "-q",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    count = [0]
    marks: dict[str, float] = {}

    def reader() -> None:
        assert proc.stdout is not None
        for _ in proc.stdout:
            count[0] += 1

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    samples: list[tuple[int, float]] = []
    t0 = time.perf_counter()
    while proc.poll() is None:
        rss = _rss_mb(proc.pid)
        if rss is not None:
            samples.append((count[0], rss))
            if count[0] >= 1 and "start" not in marks:
                marks["start"] = rss
        time.sleep(0.1)
    thread.join()
    seconds = time.perf_counter() - t0
    after = [(n, r) for n, r in samples if n >= warm]
    if not after:
        raise RuntimeError(f"localize --method {method} gave {count[0]} answers")
    (n0, r0), (n1, r1) = after[0], after[-1]
    return {
        "answers": count[0],
        "start_mb": round(marks.get("start", samples[0][1]), 1),
        "warm_mb": round(r0, 1),
        "peak_mb": round(max(r for _, r in after), 1),
        "end_mb": round(r1, 1),
        "growth_mb_per_10k": round((r1 - r0) / max(n1 - n0, 1) * 1e4, 2),
        "seconds": round(seconds, 1),
    }


def big_image(folder: Path, side: int, seed: int = 0) -> tuple[Path, Path, float]:
    """A smooth ``side`` x ``side`` RGB PNG and its mask PNG; the hole fraction."""
    rng = np.random.default_rng(seed)
    small = cv2.GaussianBlur(rng.random((side // 50, side // 50, 3)).astype(np.float32), (0, 0), 2)
    small = cv2.normalize(small, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    image = cv2.resize(small, (side, side), interpolation=cv2.INTER_LINEAR)
    del small
    image_path = folder / "big.png"
    cv2.imwrite(str(image_path), image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    del image
    mask = np.zeros((side, side), np.uint8)
    for _ in range(40):  # rectangles
        top, left = rng.integers(0, side - side // 20, 2)
        mask[top : top + rng.integers(side // 100, side // 20),
             left : left + rng.integers(side // 100, side // 20)] = 255  # fmt: skip
    for _ in range(12):  # strokes
        pts = rng.integers(0, side, (4, 2)).astype(np.int32)
        width = int(rng.integers(max(1, side // 1000), max(2, side // 300)))
        cv2.polylines(mask, [pts], False, 255, thickness=width)
    mask_path = folder / "big_mask.png"
    cv2.imwrite(str(mask_path), mask)
    return image_path, mask_path, float((mask > 0).mean())


def inpaint_rss(image: Path, mask: Path, out: Path, extra: list[str]) -> dict[str, float]:
    errors = tempfile.TemporaryFile()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tubeloc",
            "inpaint",
            "run",
            str(image),
            "--mask",
            str(mask),
            "-o",
            str(out),
            "--overwrite",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=errors,
        text=True,
    )
    assert proc.stdout is not None
    text = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        errors.seek(0)
        raise RuntimeError(f"inpaint run failed: {errors.read().decode()[-400:]}")
    return {
        "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
        "wall_s": round(time.perf_counter() - t0, 1),
        "summary": text.strip(),  # type: ignore[dict-item]
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--warm", type=int, default=2_000, help="answers before the flatness window")
    ap.add_argument("--methods", default="nn,fmpr")
    ap.add_argument("--side", type=int, default=10_000, help="inpaint image side (0: skip)")
    ap.add_argument("--baseline", action="store_true", help="also inpaint without tiles")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    from tubeloc.cli import main as tubeloc
    from tubeloc.synth import tiny_dataset

    results: dict[str, object] = {"frames": args.frames}
    with tempfile.TemporaryDirectory(prefix="memory.") as tmp:
        root = Path(tmp)
        if args.frames:
            ref = tiny_dataset(root / "data").parent / "reference"
            video = root / "stream.avi"
            stream_video(ref, video, args.frames)
            loc: dict[str, object] = {}
            for method in args.methods.split(","):
                route = root / f"{method}.tlmap"
                with contextlib.redirect_stdout(io.StringIO()):
                    build = ["map", "build", str(ref), "-o", str(route), "--methods", method]
                    code = tubeloc([*build, "--metadata", str(ref / "metadata.csv"), "-q"])
                if code:
                    raise RuntimeError(f"map build for {method} failed")
                loc[method] = localize_rss(route, video, method, args.warm)
                print(method, loc[method], flush=True)
            results["localize"] = loc
        if args.side:
            image, mask, ratio = big_image(root, args.side)
            inp: dict[str, object] = {"side": args.side, "hole_fraction": round(ratio, 4)}
            inp["tiled"] = inpaint_rss(image, mask, root / "out.png", [])
            print("inpaint tiled", inp["tiled"], flush=True)
            if args.baseline:
                huge = str(args.side * args.side + 1)
                inp["whole"] = inpaint_rss(image, mask, root / "out2.png", ["--tile-above", huge])
                print("inpaint whole image", inp["whole"], flush=True)
            results["inpaint"] = inp
    print(json.dumps(results, indent=2))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
