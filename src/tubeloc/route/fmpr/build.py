"""FMPR offline route learning (``fmpr.md`` §2–§6): :func:`build_fmpr_map` (settings:
:class:`~tubeloc.route.fmpr.config.FmprBuildConfig`).

From one reference traversal, in a single decoding pass plus a read-back of the few key frames:

1. *Motion types* (§2, :mod:`tubeloc.route.fmpr.motion`): ``d_i`` = minimum APD between frame
   ``i``'s motion region at every shift of a small search window and frame ``i − 1``'s; tube
   smoothing (centred offline); stop / dead-slow / normal by thresholds derived from the
   sequence's own ``d``; tunnel frames by mean intensity; the optional stop frame offset.
2. *Reference frames* (§3): the normal frames, stored as the ``lowres`` whole-frame descriptor;
   the descriptor set's ``frame_index`` and the frames table map rows back to original frames,
   timestamps and geotags.
3. *Potential key frames* (§4, :mod:`tubeloc.route.fmpr.keyframes`): ``d_r > ceil(AVG d_ref)``,
   by ``d_r`` descending, greedily spaced ``L_key = L_expected · f · AVG d_ref`` apart in
   accumulated APD.
4. *Key-frame evaluation* (§5): ``θ_p = VAR d_p / AVG d_p`` of each candidate's APD to every
   reference frame outside its neighbourhood; k-means (k = 2) on ``θ_p``; the low cluster are the
   official key frames.
5. *Key-frame analysis* (§6, :mod:`tubeloc.route.fmpr.patches`): local, global and mixed
   effectiveness of the 234 RoI HOG blocks, the ``T_cut-off`` cut, 4-connected feature patches,
   169 offline-shifted HOG vectors per patch.

What the single pass keeps per frame: ``d_i`` and the mean intensity (two floats), the ``lowres``
descriptor (3 072 bytes; only the normal frames' rows end up in the map) and, on every
``global_stride``-th frame, the HOG cell grid for the global effectiveness (86 KB in float16; in
memory up to ``cell_memory_mb``, beyond that in memory-mapped files in a temporary folder).
Candidates and key frames are read back with ``source.read(index)``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tubeloc import __version__
from tubeloc.config import config_to_dict
from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase
from tubeloc.describe.lowres import LowResDescriptor
from tubeloc.errors import DataError
from tubeloc.hogmath import fmpr_hog
from tubeloc.imageops import resize_to, to_luma
from tubeloc.io.frames import Frame, FrameSource
from tubeloc.route.builders import BUILDERS
from tubeloc.route.fmpr.config import FmprBuildConfig
from tubeloc.route.fmpr.keyframes import (
    apd_scales,
    average_d_ref,
    candidate_distances,
    keyframe_spacing,
    kmeans_two,
    neighbourhood_mask,
    potential_keyframes,
    theta,
)
from tubeloc.route.fmpr.model import (
    BLOCK,
    MOTION_NORMAL,
    FmprModel,
    KeyFrameModel,
    Patch,
    patch_shifts,
)
from tubeloc.route.fmpr.motion import MotionMeter, label_motion
from tubeloc.route.fmpr.patches import (
    CellHistogrammer,
    GlobalStatistic,
    bottom_weights,
    cell_histograms,
    cut_effective,
    global_effectiveness,
    group_patches,
    local_effectiveness,
    mixed_effectiveness,
    roi_mask,
    shifted_patch_vectors,
)
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

__all__ = ["STAGES", "FmprMapBuilder", "LearnedRoute", "build_fmpr_map", "learn_route"]

log = logging.getLogger(__name__)

#: Timing stages reported through ``timings`` (seconds): ``decode`` (reading, luma, resizing to
#: the working size), ``motion`` (``d_i``, mean intensity, labelling), ``descriptors`` (``lowres``
#: of every frame), ``keyframe_eval`` (candidate read-back, query shifts, ``d_{p,i}``, ``θ_p``,
#: k-means), ``hog_statistics`` (cell grids in the pass, local and global effectiveness, the
#: cut), ``patches`` (grouping, 169 shifted HOG vectors per patch, thumbnails).
STAGES = ("decode", "motion", "descriptors", "keyframe_eval", "hog_statistics", "patches")


@dataclass
class LearnedRoute:
    """What :func:`learn_route` returns (``build_fmpr_map`` packs it into a :class:`RouteMap`).

    Attributes:
        model: the FMPR model (thresholds, curves, key frames with patches).
        frames: every frame looked at, with its motion type.
        reference_rows: ``(n_ref,) int64`` positions of the reference frames in ``frames``.
        reference_descriptors: ``(n_ref, dim) uint8`` their ``lowres`` descriptors.
        candidate_distances: ``(n_cand, n_ref) float32`` ``d_{p,i}`` of the potential key frames
            (rows in ``model.candidates`` order).
        fps: the frame rate used for eq. 3.5.
        timings: seconds per stage (:data:`STAGES`).
        tracking: per other descriptor key, ``(descriptor, (n_ref, dim) reference rows)``.
    """

    model: FmprModel
    frames: FrameTable
    reference_rows: np.ndarray
    reference_descriptors: np.ndarray
    candidate_distances: np.ndarray
    fps: float
    timings: dict[str, float] = field(default_factory=dict)
    tracking: dict[str, tuple[DescriptorBase, np.ndarray]] = field(default_factory=dict)


class _Timer:
    def __init__(self) -> None:
        self.seconds = dict.fromkeys(STAGES, 0.0)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - t0


class _CellStore:
    """Append-only store of ``(rows, cols, 9) float16`` cell grids, chunked; chunks beyond the
    memory budget are memory-mapped files in a temporary folder (removed by :meth:`close`)."""

    CHUNK = 256

    def __init__(self, shape: tuple[int, int, int], memory_mb: int) -> None:
        self.shape = shape
        self.frame_bytes = int(np.prod(shape)) * 2
        self.memory_chunks = max(0, (memory_mb << 20) // (self.frame_bytes * self.CHUNK))
        self.chunks: list[np.ndarray] = []
        self.n = 0
        self._tmp: tempfile.TemporaryDirectory[str] | None = None

    def append(self, cells: np.ndarray) -> None:
        if self.n == len(self.chunks) * self.CHUNK:
            self.chunks.append(self._new_chunk())
        self.chunks[-1][self.n % self.CHUNK] = cells
        self.n += 1

    def _new_chunk(self) -> np.ndarray:
        shape = (self.CHUNK, *self.shape)
        if len(self.chunks) < self.memory_chunks:
            return np.empty(shape, np.float16)
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="tubeloc-fmpr-")
            log.info("HOG cell grids exceed the memory budget; spilling to %s", self._tmp.name)
        path = Path(self._tmp.name) / f"cells_{len(self.chunks)}.f16"
        return np.lib.format.open_memmap(path, mode="w+", dtype=np.float16, shape=shape)

    def take(self, positions: np.ndarray) -> np.ndarray:
        """``(len(positions), rows, cols, 9) float32`` for store positions (any order)."""
        out = np.empty((len(positions), *self.shape), np.float32)
        for j, p in enumerate(np.asarray(positions, np.int64).tolist()):
            out[j] = self.chunks[p // self.CHUNK][p % self.CHUNK]
        return out

    def close(self) -> None:
        self.chunks = []
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


@dataclass
class _Pass:
    """Everything the single decoding pass keeps."""

    index: list[int] = field(default_factory=list)
    name: list[str] = field(default_factory=list)
    timestamp: list[float] = field(default_factory=list)
    lat: list[float] = field(default_factory=list)
    lon: list[float] = field(default_factory=list)
    d: list[float] = field(default_factory=list)
    mean_intensity: list[float] = field(default_factory=list)
    lowres: list[np.ndarray] = field(default_factory=list)
    cell_rows: list[int] = field(default_factory=list)  # pass positions with stored cell grids
    extra: dict[str, list[np.ndarray]] = field(default_factory=dict)  # tracking descriptors
    frame_size: tuple[int, int] | None = None  # (width, height) of the frames as decoded


def _luma(image: np.ndarray) -> np.ndarray:
    image = to_luma(image)
    if image.dtype != np.uint8:
        raise DataError(f"frames must be 8-bit, got {image.dtype}")
    return image


def _working(frame: Frame, size: tuple[int, int]) -> np.ndarray:
    return resize_to(_luma(frame.image), size)


def _same_size(lowres: LowResDescriptor, config: FmprBuildConfig) -> bool:
    return tuple(lowres.config.working_size) == tuple(config.working_size)


class _PerFrame:
    """The per-frame work of the pass: ``d_i`` and the mean intensity (§2), the ``lowres`` and
    tracking descriptors, the cell grid on every ``global_stride``-th position. One instance per
    run of consecutive frames (the motion meter keeps the previous frame)."""

    def __init__(
        self, config: FmprBuildConfig, lowres: LowResDescriptor, tracking: Sequence[DescriptorBase]
    ) -> None:
        self.config = config
        self.lowres = lowres
        self.tracking = tracking
        self.meter = MotionMeter(
            config.motion_region, config.motion_max_shift, config.motion_shift_step
        )
        self.same_size = _same_size(lowres, config)
        self.histogrammer = CellHistogrammer()

    def __call__(
        self, image: np.ndarray, work: np.ndarray, position: int, timer: _Timer
    ) -> tuple[float, float, np.ndarray, dict[str, np.ndarray], np.ndarray | None]:
        """``(d_i, mean intensity, lowres row, {key: tracking row}, cell grid or None)``."""
        with timer.stage("motion"):
            d = self.meter(work)
            mean = float(cv2.mean(work)[0])
        with timer.stage("descriptors"):
            row = self.lowres.describe(work if self.same_size else _luma(image))
            extra = {t.key: t.describe(_luma(image)) for t in self.tracking}
        cells = None
        if position % self.config.global_stride == 0:
            with timer.stage("hog_statistics"):
                cells = self.histogrammer(work)
        return d, mean, row, extra, cells


def _keep(
    out: _Pass,
    store: _CellStore,
    frame: Frame,
    result: tuple[float, float, np.ndarray, dict[str, np.ndarray], np.ndarray | None],
) -> None:
    """Append one frame's :class:`_PerFrame` result (and its metadata) to the pass."""
    d, mean, row, extra, cells = result
    position = len(out.index)
    out.d.append(d)
    out.mean_intensity.append(mean)
    out.lowres.append(row)
    for key, value in extra.items():
        out.extra[key].append(value)
    if cells is not None:
        store.append(cells)
        out.cell_rows.append(position)
    if out.frame_size is None:
        out.frame_size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
    out.index.append(int(frame.index))
    out.name.append(frame.name)
    out.timestamp.append(float(frame.timestamp))
    out.lat.append(float(frame.lat))
    out.lon.append(float(frame.lon))


def _single_pass(
    source: FrameSource,
    config: FmprBuildConfig,
    lowres: LowResDescriptor,
    store: _CellStore,
    timer: _Timer,
    on_frame: Callable[[Frame], None] | None,
    tracking: Sequence[DescriptorBase] = (),
    executor: Any = None,
) -> _Pass:
    if executor is not None:
        return _chunked_pass(source, config, lowres, store, timer, on_frame, tracking, executor)
    per_frame = _PerFrame(config, lowres, tracking)
    out = _Pass()
    out.extra = {d.key: [] for d in tracking}
    frames = iter(source)
    while True:
        with timer.stage("decode"):
            frame = next(frames, None)
            if frame is None:
                break
            work = _working(frame, config.working_size)
        _keep(out, store, frame, per_frame(frame.image, work, len(out.index), timer))
        if on_frame is not None:
            on_frame(frame)
    return out


def _pass_chunk(
    shared: tuple[FmprBuildConfig, tuple[tuple[str, Any], ...]],
    previous: np.ndarray | None,
    images: list[np.ndarray],
    first_position: int,
) -> tuple[list[Any], dict[str, float]]:
    """One task of the chunked pass: :class:`_PerFrame` over ``images`` (pass positions from
    ``first_position``), its motion meter first shown ``previous`` (the frame before the chunk),
    so every ``d_i`` is the one of the single pass; with the seconds per stage. ``shared``:
    the config and the specs of ``lowres`` and the tracking descriptors."""
    from tubeloc.route.build import from_specs

    config, specs = shared
    lowres, *tracking = from_specs(specs)
    assert isinstance(lowres, LowResDescriptor)
    timer = _Timer()
    per_frame = _PerFrame(config, lowres, tracking)
    if previous is not None:
        per_frame.meter(resize_to(_luma(previous), config.working_size))
    results = []
    for j, image in enumerate(images):
        with timer.stage("decode"):
            work = resize_to(_luma(image), config.working_size)
        results.append(per_frame(image, work, first_position + j, timer))
    return results, timer.seconds


def _chunked_pass(
    source: FrameSource,
    config: FmprBuildConfig,
    lowres: LowResDescriptor,
    store: _CellStore,
    timer: _Timer,
    on_frame: Callable[[Frame], None] | None,
    tracking: Sequence[DescriptorBase],
    executor: Any,
) -> _Pass:
    """The pass with the per-frame work in tasks of ``executor.chunk`` frames
    (:mod:`tubeloc.fleet`); frames are decoded here, results merged in order."""
    from tubeloc.fleet import chunks
    from tubeloc.route.build import descriptor_specs

    out = _Pass()
    out.extra = {d.key: [] for d in tracking}
    shared = executor.share((config, descriptor_specs([lowres, *tracking])))
    sent: deque[list[Frame]] = deque()

    def tasks() -> Iterator[tuple[Any, ...]]:
        previous, position = None, 0
        for batch in chunks(_timed(iter(source), timer), executor.chunk):
            sent.append(batch)
            yield shared, previous, [f.image for f in batch], position
            previous, position = batch[-1].image, position + len(batch)

    for results, seconds in executor.map(_pass_chunk, tasks()):
        for stage, value in seconds.items():
            timer.seconds[stage] += value
        for frame, result in zip(sent.popleft(), results, strict=True):
            _keep(out, store, frame, result)
            if on_frame is not None:
                on_frame(frame)
    return out


def _timed(frames: Iterator[Frame], timer: _Timer) -> Iterator[Frame]:
    """``frames`` with the time of reading each one added to the ``decode`` stage."""
    while True:
        with timer.stage("decode"):
            frame = next(frames, None)
        if frame is None:
            return
        yield frame


def _frame_rate(timestamps: np.ndarray, config: FmprBuildConfig, source: FrameSource) -> float:
    """Frames per second of the processed sequence: from timestamps when known, else config."""
    ts = timestamps[np.isfinite(timestamps)]
    if ts.size >= 2:
        step = float(np.median(np.diff(ts)))
        if step > 0:
            return 1.0 / step
    step = max(1, int(getattr(source.opts, "step", 1)))
    log.info(
        "no frame timestamps (give --metadata CSV for an image folder): assuming %g fps "
        "(fmpr_build.fps), %g fps after --step %d, for the key-frame spacing (eq. 3.5)",
        config.fps, config.fps / step, step,
    )  # fmt: skip
    return config.fps / step


def learn_route(
    source: FrameSource,
    config: FmprBuildConfig | None = None,
    *,
    lowres: LowResDescriptor | None = None,
    on_frame: Callable[[Frame], None] | None = None,
    tracking: Sequence[DescriptorBase] = (),
    executor: Any = None,
) -> LearnedRoute:
    """FMPR offline learning (§2–§6) of one reference traversal; see the module docstring.

    Args:
        source: the reference traversal; must support ``read(index)`` (folders, videos, arrays).
        config: build settings (defaults: :class:`FmprBuildConfig`).
        lowres: the whole-frame descriptor (default ``DESCRIPTORS.create("lowres")``).
        on_frame: called after each frame of the decoding pass (progress bars).
        tracking: other descriptors the online tracker may run on (issue 11: FMPR's tracker
            over any descriptor); each describes every frame in the same pass and is kept for
            the reference rows (``LearnedRoute.tracking``).
        executor: a :mod:`tubeloc.fleet` executor: the per-frame work of the pass runs in its
            tasks (chunks of frames), with the same result; ``None``: in this process.

    Returns:
        :class:`LearnedRoute`.

    Raises:
        DataError: no frames; no frame of normal motion (an all-static or all-dark sequence).
        ValueError: ``source`` is not a :class:`FrameSource`.
    """
    config = config or FmprBuildConfig()
    if not isinstance(source, FrameSource):
        raise ValueError(
            f"source must be a FrameSource (open one with tubeloc.io.frames.open_source), got "
            f"{type(source).__name__}"
        )
    if lowres is None:
        lowres = DESCRIPTORS.create("lowres")
    if not isinstance(lowres, LowResDescriptor):
        raise ValueError(f"lowres must be a LowResDescriptor, got {type(lowres).__name__}")
    timer = _Timer()
    w, h = config.working_size
    store = _CellStore((h // 8, w // 8, 9), config.cell_memory_mb)
    try:
        seen = _single_pass(source, config, lowres, store, timer, on_frame, tracking, executor)
        learned = _learn(source, config, lowres, seen, store, timer)
        learned.tracking = {
            d.key: (d, np.stack([seen.extra[d.key][i] for i in learned.reference_rows.tolist()]))
            for d in tracking
        }
    finally:
        store.close()
    learned.timings = dict(timer.seconds)
    log.info(
        "FMPR learning of %s: %s",
        source.name,
        ", ".join(f"{k} {v:.2f} s" for k, v in timer.seconds.items()),
    )
    return learned


def _learn(
    source: FrameSource,
    config: FmprBuildConfig,
    lowres: LowResDescriptor,
    seen: _Pass,
    store: _CellStore,
    timer: _Timer,
) -> LearnedRoute:
    n = len(seen.index)
    if n == 0:
        raise DataError(f"{source.name}: no frames to learn a route from")
    with timer.stage("motion"):
        d = np.asarray(seen.d, np.float32)
        mean_intensity = np.asarray(seen.mean_intensity, np.float32)
        labels = label_motion(
            d,
            mean_intensity,
            window=config.motion_window,
            stop_fraction=config.stop_fraction,
            dead_slow_fraction=config.dead_slow_fraction,
            quantile=config.threshold_quantile,
            floor=config.min_threshold,
            t_stop=config.t_stop,
            t_dead_slow=config.t_dead_slow,
            t_tunnel=config.t_tunnel,
            stop_offset=config.stop_offset,
        )
    motion = labels.motion
    frames = FrameTable(
        np.asarray(seen.index, np.int64),
        seen.name,
        np.asarray(seen.timestamp),
        np.asarray(seen.lat),
        np.asarray(seen.lon),
        motion,
    )
    ref_rows = np.flatnonzero(np.asarray(motion) == MOTION_NORMAL)
    if ref_rows.size == 0:
        counts = {m: motion.count(m) for m in sorted(set(motion))}
        raise DataError(
            f"{source.name}: no frame of normal motion among {n} frames "
            f"({', '.join(f'{v} {k}' for k, v in counts.items())}; T_stop {labels.t_stop:.2f}, "
            f"T_dead-slow {labels.t_dead_slow:.2f}, T_tunnel {labels.t_tunnel}): an all-static "
            f"or all-dark sequence cannot be learned (set t_stop / t_dead_slow / t_tunnel "
            f"explicitly if this is wrong)"
        )
    refs = np.stack([seen.lowres[i] for i in ref_rows.tolist()])
    seen.lowres = []  # the other rows are not needed any more (the tracking ones: learn_route)
    fps = _frame_rate(frames.timestamp, config, source)
    d_ref = d[ref_rows]
    accumulated = np.cumsum(np.nan_to_num(d_ref.astype(np.float64), nan=0.0))
    avg = average_d_ref(d_ref)
    l_key = keyframe_spacing(config.l_expected, fps, avg) if math.isfinite(avg) else math.nan
    candidates = potential_keyframes(d_ref, accumulated, avg, l_key)

    reader = _FrameReader(source, frames.frame_index, config.working_size)
    with timer.stage("keyframe_eval"):
        queries = np.zeros((0, len(lowres.shifts), lowres.dim), np.uint8)
        if candidates.size:
            read = reader.luma if _same_size(lowres, config) else reader.decoded
            queries = np.stack([lowres.describe_query(read(int(ref_rows[c]))) for c in candidates])
        dist = candidate_distances(queries, refs)
        mask = neighbourhood_mask(candidates, len(refs), config.neighbourhood_radius)
        thetas = theta(dist, mask)
        finite = np.isfinite(thetas)
        centres = [math.nan, math.nan]
        official = np.zeros(0, np.int64)
        if finite.any():
            low, cents = kmeans_two(thetas[finite])
            centres = [float(cents[0]), float(cents[1])]
            official = np.sort(candidates[np.flatnonzero(finite)[low]])
    if official.size == 0:
        log.warning(
            "%s: no key frames found, the route is too short (or too uniform) for them (%d "
            "reference frames, %d potential key frames, %d with a defined θ); the map has no "
            "key frames and the matcher will track only",
            source.name,
            len(refs),
            candidates.size,
            int(finite.sum()),
        )

    keyframes = _analyse_keyframes(
        official, candidates, thetas, d_ref, ref_rows, seen, store, reader, config, timer
    )
    if keyframes:
        position = {c: i for i, c in enumerate(candidates.tolist())}
        near, far = apd_scales(
            dist[[position[k.ref_row] for k in keyframes]],
            np.array([k.ref_row for k in keyframes]),
            config.ss_near_radius,
            config.neighbourhood_radius,
        )
        for kf, lo, hi in zip(keyframes, near.tolist(), far.tolist(), strict=True):
            kf.apd_near, kf.apd_far = lo, hi
    params: dict[str, Any] = {
        "t_stop": labels.t_stop,
        "t_dead_slow": labels.t_dead_slow,
        "t_tunnel": labels.t_tunnel,
        # None where undefined (a route whose only reference frame is its first frame; no
        # candidate with a defined θ), so the JSON stays standard.
        "avg_d_ref": avg if math.isfinite(avg) else None,
        "l_key": l_key if math.isfinite(l_key) else None,
        "fps": fps,
        "kmeans_centres": centres if all(map(math.isfinite, centres)) else None,
        "working_size": list(config.working_size),
        "frame_size": list(seen.frame_size) if seen.frame_size else None,
        "descriptor_key": lowres.key,
        "motion_max_shift": config.motion_max_shift,
        "motion_shift_step": config.motion_shift_step,
        "motion_window": config.motion_window,
        "motion_region": config_to_dict(config.motion_region),
        "patch_max_shift": config.patch_max_shift,
        "patch_shift_step": config.patch_shift_step,
        "neighbourhood_radius": config.neighbourhood_radius,
        "build_config": config_to_dict(config),
    }
    model = FmprModel(
        params=params,
        motion_d=d,
        motion_d_tube=np.asarray(labels.d_tube, np.float32),
        mean_intensity=mean_intensity,
        d_ref=d_ref.astype(np.float32),
        accumulated_apd=accumulated.astype(np.float32),
        candidates=candidates.astype(np.int64),
        candidate_theta=thetas.astype(np.float32),
        keyframes=keyframes,
    )
    return LearnedRoute(model, frames, ref_rows.astype(np.int64), refs, dist, fps)


class _FrameReader:
    """Reads frames back by pass position (``source.read``), keeping luma copies (as decoded and
    at working size) of the few frames asked for: candidates, then key frames among them."""

    def __init__(self, source: FrameSource, index: np.ndarray, size: tuple[int, int]) -> None:
        self.source, self.index, self.size = source, index, size
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _get(self, position: int) -> tuple[np.ndarray, np.ndarray]:
        position = int(position)
        if position not in self._cache:
            image = _luma(self.source.read(int(self.index[position])).image)
            self._cache[position] = (image, resize_to(image, self.size))
        return self._cache[position]

    def luma(self, position: int) -> np.ndarray:
        """The frame at working size."""
        return self._get(position)[1]

    def decoded(self, position: int) -> np.ndarray:
        """The frame as the source gives it (what the pass described when sizes differ)."""
        return self._get(position)[0]


def _analyse_keyframes(
    official: np.ndarray,
    candidates: np.ndarray,
    thetas: np.ndarray,
    d_ref: np.ndarray,
    ref_rows: np.ndarray,
    seen: _Pass,
    store: _CellStore,
    reader: _FrameReader,
    config: FmprBuildConfig,
    timer: _Timer,
) -> list[KeyFrameModel]:
    """§6 for every official key frame (reference rows ``official``, route order)."""
    if official.size == 0:
        return []
    w, h = config.working_size
    grid = (h // BLOCK, w // BLOCK)
    roi = roi_mask(grid, config.roi_margin)
    weights = bottom_weights(grid, *config.bottom_weight, margin=config.roi_margin)
    theta_of = dict(zip(candidates.tolist(), thetas.tolist(), strict=True))
    with timer.stage("hog_statistics"):
        images = [reader.luma(ref_rows[r]) for r in official.tolist()]
        stats = GlobalStatistic(
            np.stack([cell_histograms(img) for img in images]),
            grid,
            config.roi_margin,
            config.global_search,
        )
        # Frames compared: reference frames with a stored cell grid, outside each key frame's
        # neighbourhood (in reference rows).
        ref_of_position = np.full(len(seen.index), -1, np.int64)
        ref_of_position[ref_rows] = np.arange(len(ref_rows))
        cell_ref = ref_of_position[np.asarray(seen.cell_rows, np.int64)]
        usable = np.flatnonzero(cell_ref >= 0)
        use_all = neighbourhood_mask(official, len(ref_rows), config.neighbourhood_radius)
        for start in range(0, usable.size, config.global_batch):
            batch = usable[start : start + config.global_batch]
            stats.add(store.take(batch), use_all[:, cell_ref[batch]])
        taus = stats.tau()
        if stats.count.min(initial=np.inf) < 2:
            log.warning(
                "global effectiveness: fewer than 2 frames to compare with for some key frames "
                "(route too short); their E_G is 0 and they get no patches"
            )
    shifts = patch_shifts(config.patch_max_shift, config.patch_shift_step)
    out = []
    for k, (row, image) in enumerate(zip(official.tolist(), images, strict=True)):
        with timer.stage("hog_statistics"):
            hog = fmpr_hog(image)
            e_local = local_effectiveness(hog.block_magnitude, hog.bin_shares, weights, roi)
            e_global = np.full(grid, np.nan, np.float32)
            e_global[roi] = global_effectiveness(taus[k], stats.key_valid[k])
            e_mixed = mixed_effectiveness(e_local, e_global)
            effective = cut_effective(e_mixed, config.t_cutoff)
        with timer.stage("patches"):
            patches: list[Patch] = []
            for bbox, blocks in group_patches(effective):
                mean_e = float(e_mixed[blocks[:, 0], blocks[:, 1]].mean())
                bbox_px = tuple(BLOCK * v for v in bbox)
                vectors = shifted_patch_vectors(image, bbox_px, shifts)  # type: ignore[arg-type]
                patches.append(Patch(len(patches), bbox, blocks, mean_e, vectors))
            patches.sort(key=lambda p: -p.effectiveness)
            for i, p in enumerate(patches):
                p.id = i
            thumb = (
                cv2.resize(image, config.thumbnail_size, interpolation=cv2.INTER_AREA)
                if min(config.thumbnail_size) > 0
                else np.zeros((0, 0), np.uint8)
            )
        out.append(
            KeyFrameModel(
                id=k,
                ref_row=int(row),
                frame_index=int(seen.index[ref_rows[row]]),
                d_r=float(d_ref[row]),
                theta=float(theta_of[row]),
                patches=patches,
                e_local=e_local,
                e_global=e_global,
                e_mixed=e_mixed,
                effective=effective,
                thumbnail=thumb,
            )
        )
    return out


def build_fmpr_map(
    source: FrameSource,
    config: FmprBuildConfig | None = None,
    *,
    lowres: LowResDescriptor | None = None,
    on_frame: Callable[[Frame], None] | None = None,
    timings: dict[str, float] | None = None,
    tracking: Sequence[DescriptorBase] = (),
    executor: Any = None,
) -> RouteMap:
    """Learn a route with FMPR (§2–§6) and return the in-memory route map (the caller saves it).

    The map holds the frames table with motion types, the ``lowres`` descriptor set of the
    reference frames only (``frame_index`` = their original indices), the :class:`FmprModel`
    (:meth:`FmprModel.save_into`: thresholds, curves, key frames, patches) and
    ``meta["builder"] = "fmpr"``.

    Args:
        source: the reference traversal (a :class:`FrameSource` with random access).
        config: build settings (defaults: :class:`FmprBuildConfig`).
        lowres: the whole-frame descriptor (default ``DESCRIPTORS.create("lowres")``).
        on_frame: called after each frame of the decoding pass (progress bars).
        timings: if given, filled with seconds per stage (:data:`STAGES`).
        tracking: other descriptors to store for the reference rows (the tracker over another
            descriptor, ``fmpr.descriptor``); the key frames and motion types stay ``lowres``'s.
        executor: a :mod:`tubeloc.fleet` executor for the decoding pass (see :func:`learn_route`).

    Raises:
        DataError: no frames, or no frame of normal motion (all static or all dark).

    A route too short for key frames gives a map with zero key frames and a logged warning.
    """
    config = config or FmprBuildConfig()
    if lowres is None:
        lowres = DESCRIPTORS.create("lowres")
    tracking = [d for d in tracking if d.key != lowres.key]
    learned = learn_route(
        source, config, lowres=lowres, on_frame=on_frame, tracking=tracking, executor=executor
    )
    if timings is not None:
        timings.update(learned.timings)
    ref_index = learned.frames.frame_index[learned.reference_rows]
    meta: dict[str, Any] = {
        "builder": "fmpr",
        "builder_version": __version__,
        "build_config": {"fmpr": config_to_dict(config), "lowres": config_to_dict(lowres.config)},
        "source": source.describe(),
    }
    if source.skipped:
        meta["skipped_frames"] = [[i, r] for i, r in source.skipped]
    route = RouteMap(learned.frames, meta=meta)
    route.add_descriptors(
        DescriptorSet(
            lowres.key,
            lowres.name,
            config_to_dict(lowres.config),
            lowres.metric,
            learned.reference_descriptors,
            ref_index,
        )
    )
    for desc, data in learned.tracking.values():
        route.add_descriptors(
            DescriptorSet(
                desc.key, desc.name, config_to_dict(desc.config), desc.metric, data, ref_index
            )
        )
        meta["build_config"][desc.name] = config_to_dict(desc.config)
    learned.model.save_into(route)
    # save_into stores the default shift grid; store the one the patches were cut at.
    route.arrays["fmpr/patch_shifts"] = patch_shifts(
        config.patch_max_shift, config.patch_shift_step
    )
    return route


@BUILDERS.register("fmpr", config=FmprBuildConfig)
class FmprMapBuilder:
    """FMPR's offline route learning: one map per whole-frame descriptor (``fmpr.md`` §2–§6)."""

    namespace: str | None = "fmpr_build"

    def __init__(self, config: FmprBuildConfig | None = None) -> None:
        self.config = config or FmprBuildConfig()

    def build(
        self,
        reference: FrameSource,
        matchers: Mapping[str, Any],
        *,
        on_frame: Callable[[Frame], None] | None = None,
        timings: dict[str, list[float]] | None = None,
        executor: Any = None,
    ) -> dict[str, RouteMap]:
        # one map per whole-frame lowres descriptor; it also stores every other descriptor the
        # matchers sharing it track on (FMPR's tracker over any descriptor)
        groups: dict[str, list[str]] = {}
        lowres_of: dict[str, LowResDescriptor] = {}
        for n, m in matchers.items():
            lowres = getattr(m, "lowres", None) or m.descriptors[0]
            groups.setdefault(lowres.key, []).append(n)
            lowres_of[lowres.key] = lowres
        out: dict[str, RouteMap] = {}
        for key, names in groups.items():
            tracking = [d for n in names for d in matchers[n].descriptors if d.key != key]
            route = build_fmpr_map(
                reference, self.config, lowres=lowres_of[key], on_frame=on_frame,
                tracking=list({d.key: d for d in tracking}.values()), executor=executor,
            )  # fmt: skip
            out.update({n: route for n in names})
            on_frame = None
        return out
