"""Which code runs FMPR's per-frame kernels: numpy (the reference) or numba (compiled).

``FmprConfig.kernels`` names a set: ``"numpy"`` (:mod:`.belief`, :mod:`.tube`,
:mod:`tubeloc.describe.lowres`: always there, the reference every compiled kernel is tested
against), ``"numba"`` (:mod:`.compiled`, the ``[fast]`` extra) or ``"auto"`` (numba where it
imports, else numpy). Both give the same answers bit for bit (``benchmarks/fmpr_identity.py``;
numpy's ``exp`` on AVX-512 CPUs is the one known exception, see :mod:`.compiled`); numba's
is 2–3x faster per frame (results §9.11). The set is resolved once per process; numba is only
imported when a matcher asks for it (nothing at import time).

numba compiles the kernels on their first use in an environment (results §9.11 gives the
time) and keeps the machine code in its cache: ``__pycache__`` beside
:mod:`.compiled`, or, where the package directory is read-only, numba's user-wide cache
(``~/.cache/numba``); ``NUMBA_CACHE_DIR`` overrides both. Where no cache directory is writable
``auto`` falls back to numpy (with a warning) and ``numba`` is a config error naming
``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from tubeloc.describe.lowres import RegionSpec, region_descriptors, region_descriptors_permuted
from tubeloc.errors import ConfigError
from tubeloc.match.fmpr.belief import SequenceBelief
from tubeloc.match.fmpr.tube import apd_blocks, apd_rows

__all__ = ["KERNEL_SETS", "KernelSet", "kernel_set", "numba_available"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class KernelSet:
    """One implementation of FMPR's per-frame kernels (every function: the same values).

    Attributes:
        name: ``"numpy"`` or ``"numba"``.
        belief: the :class:`SequenceBelief` class (numba: its compiled subclass).
        apd_blocks: ``(query (n_shift, dim) uint8, blocks [(m_i, dim) uint8]) -> (Σ m_i,)
            float32``, :func:`tubeloc.match.fmpr.tube.apd_blocks`.
        apd_rows: ``(query, references (m, dim) uint8) -> (m,) float32``.
        region_descriptors: ``(frame (h, w) uint8, region, shifts (n, 2)) -> (n, dim) uint8``
            row-major images, :func:`tubeloc.describe.lowres.region_descriptors`.
        motion_descriptors: the same values in an order fixed per region and shifts (for
            APDs only), :func:`tubeloc.describe.lowres.region_descriptors_permuted`.
        rough_mean: ``frame -> float``: ``cv2.mean`` of ``frame[::4, ::4]`` (the motion
            stage's tunnel test).
    """

    name: str
    belief: type[SequenceBelief]
    apd_blocks: Callable[[np.ndarray, Sequence[np.ndarray]], np.ndarray]
    apd_rows: Callable[[np.ndarray, np.ndarray], np.ndarray]
    region_descriptors: Callable[[np.ndarray, RegionSpec, np.ndarray], np.ndarray]
    motion_descriptors: Callable[[np.ndarray, RegionSpec, np.ndarray], np.ndarray]
    rough_mean: Callable[[np.ndarray], float]


def _rough_mean(frame: np.ndarray) -> float:
    return float(cv2.mean(np.ascontiguousarray(frame[::4, ::4]))[0])


def _numpy_set() -> KernelSet:
    return KernelSet(
        "numpy", SequenceBelief, apd_blocks, apd_rows, region_descriptors,
        region_descriptors_permuted, _rough_mean,
    )  # fmt: skip


def _numba_set() -> KernelSet:
    from tubeloc.match.fmpr import compiled

    return KernelSet(
        "numba", compiled.CompiledBelief, _compiled_apd_blocks, _compiled_apd_rows,
        _compiled_descriptors, _compiled_descriptors, _compiled_rough_mean,
    )  # fmt: skip


# module-level functions (not closures): a matcher holding its kernel set pickles
def _compiled_apd_blocks(query: np.ndarray, parts: Sequence[np.ndarray]) -> np.ndarray:
    from tubeloc.match.fmpr import compiled

    return compiled.apd_blocks(query, list(parts))


def _compiled_apd_rows(query: np.ndarray, references: np.ndarray) -> np.ndarray:
    from tubeloc.match.fmpr import compiled

    return compiled.apd_blocks(query, [references])


# the sets by name; "auto" is resolved by kernel_set
KERNEL_SETS: dict[str, Callable[[], KernelSet]] = {"numpy": _numpy_set, "numba": _numba_set}


@functools.cache
def numba_available() -> bool:
    """Whether numba (the ``[fast]`` extra) is installed (found, not imported)."""
    return importlib.util.find_spec("numba") is not None


_LOCK = threading.Lock()
_SETS: dict[str, KernelSet] = {}


def kernel_set(name: str) -> KernelSet:
    """The kernel set ``name`` (``"auto"``: numba where it imports, else numpy), made once.

    Raises:
        ConfigError: an unknown name, or ``"numba"`` where numba does not import.
    """
    if name not in ("auto", *KERNEL_SETS):
        raise ConfigError(f"fmpr.kernels {name!r}: expected auto, {', '.join(KERNEL_SETS)}")
    with _LOCK:
        if name in _SETS:
            return _SETS[name]
        chosen = name
        if name == "auto":
            chosen = "numba" if numba_available() else "numpy"
        try:
            made = KERNEL_SETS[chosen]()
        except ImportError as exc:
            if name != "auto":
                raise ConfigError(
                    f"fmpr.kernels=numba needs numba ({exc}); pip install 'tubeloc[fast]' or "
                    "set fmpr.kernels=numpy"
                ) from None
            log.info("numba does not import (%s): FMPR runs its numpy kernels", exc)
            made = _numpy_set()
        except RuntimeError as exc:  # numba found no cache directory it may write
            if name != "auto":
                raise ConfigError(
                    f"fmpr.kernels=numba: {exc}; set NUMBA_CACHE_DIR to a writable directory"
                ) from None
            log.warning("numba kernels unavailable (%s): FMPR runs its numpy kernels", exc)
            made = _numpy_set()
        _SETS[name] = made
        return made


# ---- the compiled lowres sampling (plans made here: they need only numpy) -------------------


@functools.lru_cache(maxsize=64)
def _area_plan(
    frame_shape: tuple[int, int], region: RegionSpec, shift_bytes: bytes
) -> tuple[Any, ...] | None:
    """The tables of :func:`tubeloc.match.fmpr.compiled.area_descriptors` for a frame size,
    region and shifts; ``None`` where lowres takes its float64 path (huge frames) or a strip
    could exceed float32's exact integers."""
    from fractions import Fraction

    from tubeloc.describe.lowres import _edges, _plan

    kind, _ = _plan(frame_shape, region, shift_bytes)  # also checks the shifts fit the frame
    if kind == "float":
        return None
    fw = frame_shape[1]
    shifts = np.frombuffer(shift_bytes, np.int64).reshape(-1, 2)
    row_shifts, row_pos = np.unique(shifts[:, 0], return_inverse=True)
    col_shifts, col_pos = np.unique(shifts[:, 1], return_inverse=True)
    # rows: per box the frame rows it touches and den_y x their coverage
    floor, num, dy = _edges(region.row, region.height, region.out_height)
    n_taps = int((floor[1:] - floor[:-1]).max()) + 1
    weights = np.zeros((region.out_height, n_taps), np.int32)
    for k in range(region.out_height):
        a, b = int(floor[k]), int(floor[k + 1])
        weights[k, : b - a] = dy
        weights[k, 0] -= num[k]
        weights[k, b - a] += num[k + 1]
    if 255 * int(weights.sum(axis=1).max()) >= 2**24:
        return None  # a strip would leave float32's exact integers
    row_start = floor[:-1][None, :] + row_shifts[:, None]
    row_w = np.broadcast_to(weights, (len(row_shifts), *weights.shape))
    # columns: box edges a, b (strip columns, from col_lo) and their numerators over den_x
    cfloor, cnum, dx = _edges(region.col, region.width, region.out_width)
    col_lo = int(cfloor[0] + col_shifts.min())
    col_a = cfloor[:-1][None, :] + col_shifts[:, None] - col_lo
    col_b = cfloor[1:][None, :] + col_shifts[:, None] - col_lo
    width = int(col_b.max()) + 2  # s[b] is read (weight 0 where b is past the frame)
    n_read = min(width, fw - col_lo)
    scale = float(
        Fraction(region.out_height * region.out_width, region.height * region.width * dy * dx)
    )
    c = np.ascontiguousarray
    return (
        c(row_start, np.int64), c(row_w, np.int32), col_lo, n_read, c(col_a, np.uint64),
        c(col_a + 1, np.uint64), c(col_b, np.uint64), c(col_b + 1, np.uint64),
        c(cnum[:-1], np.int64), c(cnum[1:], np.int64), int(dx),
        c(row_pos.ravel(), np.int64), c(col_pos.ravel(), np.int64), scale,
        (region.out_height, width),
    )  # fmt: skip


_WORK = threading.local()


def _compiled_descriptors(frame: np.ndarray, region: RegionSpec, shifts: np.ndarray) -> np.ndarray:
    """:func:`tubeloc.describe.lowres.region_descriptors` compiled (the same bytes)."""
    from tubeloc.match.fmpr import compiled

    # checked once per (frame size, region, shift array): the matcher's and the motion
    # stage's arrays are their own and fixed, the frame its working frame
    cache: dict[tuple[Any, ...], tuple[Any, ...]] | None = getattr(_WORK, "plans", None)
    if cache is None:
        cache = _WORK.plans = {}
    key = (frame.shape, id(region), id(shifts))
    entry = cache.get(key)
    if (
        entry is None
        or entry[0] is not region
        or entry[1] is not shifts
        or frame.dtype != np.uint8
        or not frame.flags.c_contiguous
    ):
        from tubeloc.describe.lowres import _checked_shifts

        checked = _checked_shifts(frame, shifts)
        plan = _area_plan(frame.shape, region, checked.tobytes())
        if plan is None:
            return region_descriptors(frame, region, checked)
        if frame.dtype != np.uint8 or not frame.flags.c_contiguous:
            frame = np.ascontiguousarray(frame, np.uint8)
            return _run_plan(compiled, frame, region, plan, *_work_arrays(plan))
        if len(cache) > 16:
            cache.clear()
        entry = cache[key] = (region, shifts, plan, *_work_arrays(plan))
    return _run_plan(compiled, frame, region, entry[2], entry[3], entry[4])


def _work_arrays(plan: tuple[Any, ...]) -> tuple[np.ndarray, np.ndarray]:
    oh, width = plan[-1]
    return np.empty((oh, width), np.float32), np.empty((oh, width + 1), np.int64)


def _run_plan(
    compiled: Any, frame: np.ndarray, region: RegionSpec, plan: tuple[Any, ...],
    strips: np.ndarray, prefix: np.ndarray,
) -> np.ndarray:  # fmt: skip
    out = np.empty((len(plan[11]), region.dim), np.uint8)
    compiled.area_descriptors(frame, *plan[:-1], region.patch, strips, prefix, out)
    return out


def _compiled_rough_mean(frame: np.ndarray) -> float:
    from tubeloc.match.fmpr import compiled

    h, w = frame.shape
    if w % 4 == 0 and frame.flags.c_contiguous and sys.byteorder == "little":
        total = compiled.strided_sum4(frame.view(np.uint32), h)
        count = -(-h // 4) * (w // 4)
    else:
        total, count = compiled.strided_sum(np.ascontiguousarray(frame), 4)
    return float(total) * (1.0 / count)  # as cv2.mean: the sum times the reciprocal count
