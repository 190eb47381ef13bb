"""Shared helpers for the benchmark scripts: machine description, timing, markdown tables."""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

REPO = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical cores, Python {platform.python_version()}"


def git_hash() -> str:
    """The short commit of the checkout (``tubeloc.provenance.git_hash``), or ``"unknown"``."""
    from tubeloc.provenance import git_hash as commit

    return commit() or "unknown"


def single_thread() -> None:
    """Pin math libraries and OpenCV to one thread: the target is one CPU core."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import cv2

    cv2.setNumThreads(1)


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def table(head: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    def fmt(x: object) -> str:
        if isinstance(x, float):
            return f"{x:.3f}" if abs(x) < 100 else f"{x:.1f}"
        return str(x)

    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(fmt(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def header(title: str, command: str) -> str:
    return (
        f"### {title}\n\nMachine: {machine()}. Date: {time.strftime('%Y-%m-%d')}. "
        f"Commit: {git_hash()}. Command: `{command}`.\n"
    )


def command_line(script: str, argv: Sequence[str] | None) -> str:
    """The command as the tables print it: ``python benchmarks/SCRIPT ARGS``."""
    args = list(argv) if argv is not None else sys.argv[1:]
    shown: list[str] = []
    skip = False
    for a in args:  # --out only says where a copy of the table went
        if skip:
            skip = False
        elif a == "--out":
            skip = True
        elif not a.startswith("--out="):
            shown.append(a)
    return " ".join(["python", f"benchmarks/{script}", *shown]).strip()


def emit(text: str, out: Path | None) -> int:
    """Print a benchmark's markdown and, with ``out``, also write it there; exit status 0."""
    print(text)
    if out:
        out.write_text(text, encoding="utf-8")
    return 0


def read_image(path: Path, flags: int | None = None) -> np.ndarray:
    """An image file as an array (OpenCV's flags; colour by default), or exit naming the file."""
    import cv2
    import numpy as np

    image = cv2.imread(str(path), cv2.IMREAD_COLOR if flags is None else flags)
    if image is None:
        raise SystemExit(f"{path}: not a readable image")
    return np.asarray(image)


def frame_image(folder: Path, i: int, flags: int | None = None) -> np.ndarray:
    """Frame ``i`` of a synthetic traversal folder (``frame_000123.png``)."""
    return read_image(folder / f"frame_{i:06d}.png", flags)


def first_matches(path: Path) -> np.ndarray:
    """``(n,) int64``: each query's first true reference row of a synthetic ``gt/*.csv``
    (``query,reference`` lines, an empty reference = no match = -1)."""
    import numpy as np

    rows: dict[int, int] = {}
    for line in path.read_text().splitlines()[1:]:
        q, r = line.split(",")
        rows.setdefault(int(q), int(r) if r else -1)
    return np.array([rows[q] for q in range(len(rows))], np.int64)


def save_json(out: Path, name: str, result: dict, t0: float) -> dict:
    """``result`` with the run's provenance (machine, commit, date, seconds since ``t0``),
    written atomically to ``out/name`` (the folder made); returns the provenance."""
    meta = {
        "machine": machine(),
        "commit": git_hash(),
        "date": time.strftime("%Y-%m-%d"),
        "seconds": time.perf_counter() - t0,
    }
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f"{name}.tmp"
    tmp.write_text(json.dumps({**result, **meta}, indent=1))
    tmp.replace(out / name)
    return meta
