"""The online FMPR matcher: :class:`FmprMatcher` and :class:`FmprNoKfMatcher`.

The per-frame algorithm is described in the package docstring (:mod:`tubeloc.match.fmpr`); its
equations live in :mod:`.tube` (§8.2–§8.4), :mod:`.keyframes` (§7), :mod:`.motion` (§8.1) and
:mod:`.relocalize` (our lost-track test and sequence search). This module holds the state:
:class:`RouteState` (what :meth:`FmprMatcher.reset` reads from the map, fixed for the map) and
:class:`JourneyState` (what changes frame by frame, fresh for every journey).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase, similarity_from_distance
from tubeloc.describe.lowres import LowResDescriptor, check_luma, resize_to
from tubeloc.errors import ConfigError
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase
from tubeloc.match.experiences import experience_rows, fuse_z
from tubeloc.match.fmpr.belief import (
    SequenceBelief,
    lookalike_evidence,
    robust_scale,
    robust_z,
)
from tubeloc.match.fmpr.config import FmprConfig, FmprNoKfConfig
from tubeloc.match.fmpr.kernels import kernel_set
from tubeloc.match.fmpr.keyframes import (
    KeyFrameState,
    PeakDetector,
    keyframe_decision,
    patch_confidence,
    shift_weights,
    similarity_score,
    verify_keyframe,
)
from tubeloc.match.fmpr.motion import OnlineMotion
from tubeloc.match.fmpr.relocalize import lost_evidence, pool_rows, probe_rows
from tubeloc.match.fmpr.tube import adaptive_zeta, apd_rows, combine, fit_tube
from tubeloc.match.sequence import sequence_scores
from tubeloc.route.fmpr.model import (
    MOTION_DEAD_SLOW,
    MOTION_NORMAL,
    MOTION_STOP,
    MOTION_TUNNEL,
    FmprModel,
    patch_shifts,
    patch_vector,
)
from tubeloc.route.index import IndexConfig, index_for
from tubeloc.route.routemap import RouteMap
from tubeloc.route.rows import MappedRows, as_rows, is_lazy, materialize

__all__ = [
    "Companion",
    "FmprMatcher",
    "FmprNoKfMatcher",
    "JourneyState",
    "RouteState",
    "WorkingFrame",
]

log = logging.getLogger(__name__)

STATE_START = "start"
STATE_TRACKING = "tracking"
STATE_LOST = "lost"
STATE_RELOCALIZED = "relocalized"
_HOLD_STATES = {MOTION_STOP: "stopped", MOTION_DEAD_SLOW: "dead_slow", MOTION_TUNNEL: "tunnel"}


@dataclass(frozen=True)
class WorkingFrame:
    """A query frame already resized to the map's working size (what :meth:`FmprMatcher.step`
    passes on, so that :meth:`FmprMatcher._match` does not resize it again)."""

    image: np.ndarray


@dataclass(frozen=True)
class Companion:
    """A later experience of the map whose evidence is fused into the belief
    (:meth:`FmprMatcher.reset_experiences`).

    Attributes:
        id: the experience id; data: its reference descriptors (rows, tracking key);
        rows: ``(n_ref,) int64`` per row of the map (experience 0) the experience's row of the
            same place (the middle one of a stop), ``-1``: the experience has no frame there.
    """

    id: int
    data: Any
    rows: np.ndarray


@dataclass
class RouteState:
    """What :meth:`FmprMatcher.reset` reads from the route map (fixed for the map).

    Attributes:
        model: the FMPR model of the map.
        data: ``(n_ref, dim) uint8`` reference descriptors (rows); frames: their original
            frame indices ``(n_ref,) int64``.
        working_size: ``(width, height)`` of all geometry; reference_size: the reference
            traversal's frame size when the map records it.
        motion: the online motion classifier with the map's thresholds.
        shift_weights: ``w`` per offline patch shift (eq. 3.19).
        keyframes: the key frames by row; kf_rows: their rows ``(n_kf,) int64``.
        start_row: the row the journey starts at (``None``: unknown start).
        pooled: pooled reference descriptors of the sequence search (``None`` when unused).
    """

    model: FmprModel
    data: Any  # np.ndarray, or a RowSource (rows read on demand)
    frames: np.ndarray
    working_size: tuple[int, int]
    reference_size: tuple[int, int] | None
    motion: OnlineMotion
    shift_weights: np.ndarray
    keyframes: list[KeyFrameState]
    kf_rows: np.ndarray
    start_row: int | None
    pooled: Any  # np.ndarray | RowSource | None
    sample_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    # a large map (rows read on demand): the sample rows, read once (every frame compares them)
    sample_data: np.ndarray | None = None
    # later experiences fused into the belief's evidence (reset_experiences), and how
    companions: list[Companion] = field(default_factory=list)
    fuse: str = "mix"


@dataclass
class JourneyState:
    """What changes frame by frame (fresh for every journey, :meth:`FmprMatcher.reset`).

    Attributes:
        clock: matched frames so far (held frames do not count).
        tube: the last ``tube_size`` ``(clock, row)`` results; slope: the last fitted slope.
        last: the previous answer (repeated while the query is held).
        evidence: the lost-track test's last ``lost_window`` values.
        history: the last ``reloc_length`` zero-shift query descriptors (sequence search).
        next_search: the clock before which no sequence search runs (cool-down).
        lost: answering from the sequence search (unknown start), not tracking.
        detectors: the MCL peak detector of each key frame under test.
        finals: ``(clock, row)`` of the recent frames; recent: ``(clock, query shifts)`` of the
            last matched frames (sequence verification of a key frame).
        expected: index (in ``RouteState.keyframes``) of the next expected key frame.
        query_size: the journey's first frame size; size_warned: a size change was logged.
        belief: the sequence belief (``tracker = "belief"``; ``None`` for the source's tube);
        fresh: the belief was just seeded (the next matched frame updates it without a
            prediction step).
        held: held frames in a row (stops, dead slow, tunnel) so far.
    """

    tube: deque[tuple[int, int]]
    slope: float
    evidence: deque[float]
    history: deque[np.ndarray]
    recent: deque[tuple[int, np.ndarray]]
    lost: bool
    expected: int
    clock: int = 0
    last: Match | None = None
    next_search: int = 0
    detectors: dict[int, PeakDetector] = field(default_factory=dict)
    finals: deque[tuple[int, int]] = field(default_factory=lambda: deque(maxlen=64))
    query_size: tuple[int, int] | None = None
    size_warned: bool = False
    belief: SequenceBelief | None = None
    fresh: bool = True
    challenger: SequenceBelief | None = None
    challenge: list[tuple[float, float]] = field(default_factory=list)
    held: int = 0
    seq: deque[tuple[int, np.ndarray]] = field(default_factory=deque)
    hub_sum: np.ndarray | None = None  # per reference row: sum of its unrelated z-scores
    hub_n: np.ndarray | None = None  # per reference row: how many
    # the clock of the answer's last jump off the track (belief_jump_ramp); None: none yet
    jumped: int | None = None
    # experience fusion: the rows last compared and, per row, the best experience (0 = the map)
    fused_best: tuple[np.ndarray, np.ndarray] | None = None


def _rows(part: np.ndarray | slice) -> np.ndarray:
    """The reference rows of a part of :meth:`FmprMatcher._dist_parts` (a slice: a run)."""
    if isinstance(part, slice):
        return np.arange(part.start, part.stop)
    return part


def new_belief(cfg: FmprConfig, n_ref: int) -> SequenceBelief:
    """An empty :class:`SequenceBelief` over ``n_ref`` rows with the ``belief_*`` settings
    (the class of ``cfg.kernels``' set: numpy's, or its compiled subclass)."""
    return kernel_set(cfg.kernels).belief(
        n_ref, cfg.belief_velocities, cfg.belief_band, cfg.belief_drift, cfg.belief_mixing,
        cfg.belief_beta, cfg.belief_tail, cfg.belief_tail_drift, cfg.belief_off_enter,
        cfg.belief_off_leave, cfg.belief_reversion, cfg.belief_typical, cfg.belief_typical_prior,
        cfg.belief_end, cfg.belief_reversion_ramp, cfg.belief_cruise_drift,
        cfg.belief_cruise_switch, cfg.belief_exit_leave,
        cfg.belief_null_gate if cfg.belief_null_top > 0 else "off",
    )  # fmt: skip


@MATCHERS.register("fmpr", config=FmprConfig)
class FmprMatcher(MatcherBase):
    """FMPR: tube-of-frames tracking with two-stage key-frame recognition (fmpr.md §7–§8)."""

    uses_frame: ClassVar[bool] = True
    builder: ClassVar[str] = "fmpr"
    # several experiences: fused into one belief (chosen on synthetic routes, results §12.6)
    experiences_combine: ClassVar[str] = "fuse"

    def __init__(
        self, config: FmprConfig | None = None, descriptor: DescriptorBase | None = None
    ) -> None:
        super().__init__(config or self._default_config(), descriptor)
        cfg: FmprConfig = self.config
        self._kernels = kernel_set(cfg.kernels)
        self._slopes = cfg.slopes
        self._velocities = np.linspace(cfg.reloc_v_min, cfg.reloc_v_max, cfg.reloc_velocities)
        # (query size, reference size) pairs already warned about: once per matcher, not per
        # journey (an evaluation runs many journeys over the same traversals)
        self._sizes_warned: set[tuple[tuple[int, int], tuple[int, int]]] = set()
        # the tracker runs on any descriptor; FMPR's own lowres (fmpr.md §1) also learns the
        # motion types and key frames of the map (default settings when tracking on another)
        self.generic = not isinstance(self.descriptor, LowResDescriptor)
        if self.generic:
            self.lowres: LowResDescriptor = DESCRIPTORS.create("lowres")
            self._shift_rows: np.ndarray | None = None
            self._query_shifts: np.ndarray | None = None
            self._zero_shift = -1  # the middle row of describe_query's output
        else:
            self.lowres = self.descriptor  # type: ignore[assignment]
            shifts = self.lowres.shifts
            if cfg.search_shifts == "all":
                rows = np.arange(len(shifts))
            elif cfg.search_shifts == "horizontal":
                rows = np.flatnonzero(shifts[:, 0] == 0)
            else:
                rows = np.flatnonzero((shifts[:, 0] == 0) & (shifts[:, 1] == 0))
            self._shift_rows = rows
            self._query_shifts = np.ascontiguousarray(shifts[rows])
            self._zero_shift = int(np.flatnonzero((shifts[rows] == 0).all(axis=1))[0])
        self.trace: list[dict[str, Any]] = []
        self.timing.update(
            dict.fromkeys(("motion", "tracking", "kf_stage1", "kf_stage2", "relocalize"), 0.0)
        )
        self._route_state: RouteState | None = None
        self._journey_state: JourneyState | None = None

    @staticmethod
    def _default_config() -> FmprConfig:
        return FmprConfig()

    @property
    def _route(self) -> RouteState:
        if self._route_state is None:
            raise RuntimeError(f"{self.name}: call reset(route_map) before step()")
        return self._route_state

    @property
    def _journey(self) -> JourneyState:
        if self._journey_state is None:
            raise RuntimeError(f"{self.name}: call reset(route_map) before step()")
        return self._journey_state

    # ---- reset -----------------------------------------------------------------------------
    def reset(self, route_map: RouteMap) -> None:
        """Load the FMPR model and reference set of ``route_map``; start a new journey.

        Raises:
            DataError: the map was not built with FMPR (or its model is incomplete).
            ConfigError: the map's descriptor settings differ from this matcher's, or
                ``start_index`` lies outside the map.
        """
        cfg: FmprConfig = self.config
        model = FmprModel.from_route_map(route_map)
        key = model.params.get("descriptor_key")
        if key != self.lowres.key:
            raise ConfigError(
                f"{self.name}: the route map's FMPR model was built with descriptor {key!r}, "
                f"this matcher uses {self.lowres.key!r} (other lowres settings); rebuild the "
                f"map or pass the settings it was built with (--set lowres.KEY=VALUE)"
            )
        if self.generic and not route_map.has_descriptors(self.descriptor.key):
            raise ConfigError(
                f"{self.name}: the route map holds no {self.descriptor.name!r} descriptors to "
                f"track on; build it with the same settings (tubeloc map build --method fmpr "
                f"--set fmpr.descriptor={self.descriptor.name})"
            )
        super().reset(route_map)  # the reference set (the tracking key) and the query counter
        refs = self.references
        data = as_rows(refs.data)  # a large map's rows stay on disk
        # large maps (issue 14): the sequence search's candidate rows from a faiss index
        self._index = index_for(
            route_map, refs.key, self.descriptor.metric,
            IndexConfig(
                cfg.index, cfg.index_threshold, cfg.index_threshold_on_demand,
                shortlist=cfg.index_shortlist,
            ),
        )  # fmt: skip
        frames = refs.frame_index
        n_ref = len(refs)
        width, height = (int(v) for v in model.params.get("working_size", (640, 480)))
        working_size = (width, height)
        frame_size = model.params.get("frame_size")
        reference_size = (int(frame_size[0]), int(frame_size[1])) if frame_size else None
        if tuple(self.lowres.config.working_size) != working_size:
            raise ConfigError(
                f"{self.name}: the descriptor's working size "
                f"{tuple(self.lowres.config.working_size)} differs from the map's "
                f"{working_size}"
            )
        if self.generic and cfg.keyframes and model.keyframes:
            log.info(
                "%s: key-frame recognition needs the lowres descriptor (stage 1 is its APD); "
                "tracking on %s without key frames", self.name, self.descriptor.name,
            )  # fmt: skip
        shifts = route_map.arrays.get("fmpr/patch_shifts")
        shifts = patch_shifts() if shifts is None else np.asarray(shifts)
        keyframes = [KeyFrameState(kf, len(shifts)) for kf in model.keyframes]
        keyframes.sort(key=lambda k: k.row)
        start_row: int | None = None
        if cfg.start_index is not None:
            first, last = int(route_map.frames.frame_index.min()), int(frames.max())
            if not first <= cfg.start_index <= last:
                raise ConfigError(
                    f"{self.name}: start_index {cfg.start_index} is outside the route map "
                    f"(reference frames {first}..{last})"
                )
            row = int(np.searchsorted(frames, cfg.start_index))
            start_row = min(row, n_ref - 1)
        # Pooled references for the sequence search, built now (O(n_ref), ~0.1 s per 10k rows
        # here) rather than on the first lost frame, so that no frame of the journey pays it.
        pooled = self._pool_rows(data) if cfg.relocalize or cfg.start_index is None else None
        self._route_state = RouteState(
            model=model,
            data=data,
            frames=frames,
            working_size=working_size,
            reference_size=reference_size,
            motion=OnlineMotion(model.params, cfg, self._kernels),
            shift_weights=shift_weights(shifts),
            keyframes=keyframes,
            kf_rows=np.array([k.row for k in keyframes], np.int64),
            start_row=start_row,
            pooled=pooled,
            sample_rows=np.sort(
                np.random.default_rng(0).choice(n_ref, min(cfg.belief_sample, n_ref), False)
            ),
        )
        # the sample rows, read once (every frame compares them; a large map reads them off disk)
        self._route_state.sample_data = np.ascontiguousarray(data[self._route_state.sample_rows])
        self._restart()

    def _restart(self) -> None:
        cfg: FmprConfig = self.config
        route = self._route
        route.motion.reset()
        start = 0 if route.start_row is None else route.start_row
        self._journey_state = JourneyState(
            tube=deque(maxlen=cfg.tube_size),
            slope=cfg.slope_prior,
            evidence=deque(maxlen=cfg.lost_window),
            history=deque(maxlen=cfg.reloc_length),
            # (clock, query shifts) of the last matched frames, for the sequence verification
            recent=deque(maxlen=max(1, cfg.verify_frames + cfg.peak_lookahead)),
            lost=route.start_row is None,
            expected=int(np.searchsorted(route.kf_rows, start)),
        )
        if cfg.tracker == "belief":
            belief = new_belief(cfg, len(route.data))
            belief.typical = cfg.slope_prior
            belief.seed(start, cfg.slope_prior, cfg.belief_speed_sd, cfg.belief_row_sd)
            self._journey_state.belief = belief
        self.trace = []

    def reset_experiences(self, route_map: RouteMap, fuse: str = "mix") -> None:
        """:meth:`reset` on ``route_map``, with the evidence of its later experiences fused into
        the belief (``experiences.combine = "fuse"``, :func:`tubeloc.match.experiences.bind`).

        One track, on the map's own rows (experience 0: its motion model, key frames and
        sequence search); per frame the query is also compared with each later experience's
        frame of the same places (band and sample rows), each experience's distances become
        z-scores against its own sample rows, the z-scores of a place are fused
        (:func:`~tubeloc.match.experiences.fuse_z`, ``fuse``: ``mix`` / ``min`` / ``mean``) and
        mapped back to the map's distance scale, so the belief, its lost-track evidence and
        its read-outs run unchanged on the fused distances. The answer names the experience
        whose z-score at the answered row is lowest (``Match.extra["experience"]``). Needs the
        belief tracker (``tracker = "belief"``); a one-experience map is :meth:`reset`.

        Raises:
            ConfigError: the tracker is not the belief, or an experience's descriptors differ.
        """
        cfg: FmprConfig = self.config
        if route_map.n_experiences > 1 and cfg.tracker != "belief":
            raise ConfigError(
                f"{self.name}: experiences.combine=fuse needs fmpr.tracker=belief "
                f"(the tube tracker has no evidence to fuse); use experiences.combine=select"
            )
        if fuse not in ("mix", "min", "mean"):
            raise ConfigError(f"experiences.fuse {fuse!r}: expected mix, min or mean")
        self.reset(route_map)
        route = self._route
        companions = []
        for exp in route_map.experiences:
            data, rows = experience_rows(route.frames, exp, self.descriptor.key, self.name)
            companions.append(Companion(exp.id, data, rows))
        route.companions = companions
        route.fuse = fuse

    def _fused(
        self, query: np.ndarray, rows: np.ndarray, apd: np.ndarray, sample: slice
    ) -> np.ndarray:
        """``apd`` (the query's distances to the map's ``rows``) with the later experiences'
        evidence fused in (:meth:`reset_experiences`); ``sample``: where the sample rows are
        in ``rows`` (their robust scale makes each experience's z-scores). Records which
        experience was best per row (``JourneyState.fused_best``)."""
        route = self._route
        base = robust_scale(apd[sample])
        z = np.full((1 + len(route.companions), rows.size), np.nan)
        z[0] = (np.asarray(apd, np.float64) - base[0]) / base[1]
        n_sample = sample.stop - sample.start
        for e, comp in enumerate(route.companions, start=1):
            theirs = comp.rows[rows]
            have = np.flatnonzero(theirs >= 0)
            if have.size == 0:
                continue
            d = self._dist(query, comp.data[theirs[have]])
            in_sample = (have >= sample.start) & (have < sample.stop)
            if int(in_sample.sum()) < max(8, n_sample // 4):
                continue  # too few of its frames among the sample rows to scale them
            med, spread = robust_scale(d[in_sample])
            z[e, have] = (np.asarray(d, np.float64) - med) / spread
        cfg: FmprConfig = self.config
        fused = fuse_z(z, route.fuse, cfg.belief_beta)
        self._journey.fused_best = rows, np.argmin(np.where(np.isfinite(z), z, np.inf), axis=0)
        return (base[0] + base[1] * fused).astype(np.float32)

    def _fused_experience(self, row: int) -> dict[str, float] | None:
        """``{"experience": id}`` of the experience best at the answered ``row`` (fusion)."""
        route = self._route
        if not route.companions or self._journey.fused_best is None:
            return None
        rows, best = self._journey.fused_best
        at = np.flatnonzero(rows == row)
        e = int(best[at[0]]) if at.size else 0
        return {"experience": float(0 if e == 0 else route.companions[e - 1].id)}

    # ---- one frame ---------------------------------------------------------------------------
    def step(self, frame: np.ndarray) -> Match:
        """Localize one luma frame ``(h, w) uint8``: describes only the query shifts the search
        uses (``search_shifts``), then as :meth:`step_described`."""
        self._route  # noqa: B018 - raises before reset()
        t0 = time.perf_counter()
        work = self._working(frame)
        if self._query_shifts is None:  # another descriptor: its own query description
            query = np.atleast_2d(self.descriptor.describe_query(frame))
        else:
            query = self._kernels.region_descriptors(work, self.lowres.region, self._query_shifts)
        t1 = time.perf_counter()
        match = self._timed_match(query, WorkingFrame(work))
        self.timing["extract"] = (t1 - t0) * 1e3
        return match

    def _match(self, query: np.ndarray, query_index: int, frame: Any = None) -> Match:
        """One query: ``describe_query``'s rows (or only the shifts in use) and its frame (the
        luma frame, or the :class:`WorkingFrame` that :meth:`step` made)."""
        self._route  # noqa: B018 - raises before reset()
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        work = frame.image if isinstance(frame, WorkingFrame) else self._working(frame)
        if self._shift_rows is None:
            pass  # another descriptor: all of describe_query's rows
        elif len(query) == len(self.lowres.shifts) != len(self._shift_rows):
            query = query[self._shift_rows]  # describe_query's rows of the shifts used
        elif len(query) != len(self._shift_rows):
            raise ValueError(
                f"{self.name}: query has {len(query)} shifts, expected "
                f"{len(self.lowres.shifts)} (describe_query) or {len(self._shift_rows)}"
            )
        motion, d, d_tube = self._route.motion.step(work)
        t1 = time.perf_counter()
        timing = self.timing
        timing["motion"] = (t1 - t0) * 1e3
        for k in ("tracking", "kf_stage1", "kf_stage2", "relocalize"):
            timing[k] = 0.0
        rec: dict[str, Any] | None = None
        if cfg.trace:
            rec = {"query": query_index, "clock": self._journey.clock, "motion": motion,
                   "motion_d": d, "motion_d_tube": d_tube, "keyframes": {}}  # fmt: skip
        last = self._journey.last
        hold = motion != MOTION_NORMAL and (motion != MOTION_DEAD_SLOW or cfg.hold_dead_slow)
        if hold and last is not None:
            m = self._held(query, query_index, last, _HOLD_STATES[motion])
            if rec is not None:
                rec.update(state=m.state, ref_index=m.ref_index, final=self._journey.tube[-1][1]
                           if self._journey.tube else None, score=m.score)  # fmt: skip
                self.trace.append(rec)
            return m
        self._journey.held = 0
        query = np.ascontiguousarray(query, None if self.generic else np.uint8)
        zero = len(query) // 2 if self._zero_shift < 0 else self._zero_shift
        self._journey.history.append(query[zero].copy())
        if cfg.keyframes and cfg.keyframe_verify and cfg.verify_frames > 1:
            self._journey.recent.append((self._journey.clock, query.copy()))
        if self._journey.lost:
            m = self._search_start(query, query_index, rec)
        elif self._journey.belief is not None:
            m = self._track_belief(query, query_index, work, rec)
        else:
            m = self._track(query, query_index, work, rec)
        self._journey.last = m
        self._journey.clock += 1
        if rec is not None:
            rec.update(state=m.state, ref_index=m.ref_index, score=m.score)
            self.trace.append(rec)
        return m

    def _held(self, query: np.ndarray, query_index: int, last: Match, state: str) -> Match:
        """A held frame (stopped, dead slow, tunnel): the previous answer, or, with the belief
        tracker and ``belief_stop_weight > 0``, on a *stopped* frame the belief refined by the
        frame's evidence at speed 0 (the k-th held frame in a row weighs ``belief_stop_weight *
        belief_stop_decay ** k`` of a matched frame: a stop repeats one view, so its evidence
        counts about once): a vehicle that brakes while the track runs on at its speed, then
        stops, is placed where it stands for the whole stop instead of a few rows ahead.
        Dead-slow frames (the vehicle still moves) and tunnel frames (nothing to see) are held
        as they are: refining them too measured 0.868 against 0.873 on the choosing subset."""
        cfg: FmprConfig = self.config
        journey = self._journey
        belief = journey.belief
        k = journey.held
        journey.held += 1
        weight = cfg.belief_stop_weight * cfg.belief_stop_decay**k
        if state != _HOLD_STATES[MOTION_STOP]:
            weight = 0.0  # a dead-slow frame moves, a tunnel frame shows nothing: held as is
        if belief is None or journey.lost or journey.challenger is not None or weight < 1e-3:
            return Match(last.ref_index, last.score, state, query_index, last.candidates,
                         last.distance, last.extra)  # fmt: skip
        route = self._route
        query = np.ascontiguousarray(query, None if self.generic else np.uint8)
        apd = self._dist_parts(query, [belief.rows(), route.sample_rows])
        if route.companions:
            rows = np.concatenate([belief.rows(), route.sample_rows])
            apd = self._fused(query, rows, apd, slice(belief.width, len(rows)))
        window, sample = apd[: belief.width], apd[belief.width :]
        common = robust_scale(sample)
        offset = self._hub_offset(belief.rows(), window, None)
        belief.update(window, None if cfg.belief_scale == "band" else common, weight, offset)
        previous = journey.finals[-1][1] if journey.finals else None
        final = belief.answer(previous, cfg.belief_reach, cfg.belief_switch, cfg.score_tolerance)
        lo = belief.lo
        apd_final = float(window[final - lo])
        score = (
            belief.confidence(final, cfg.score_tolerance) * self._jump_factor(journey.clock)
            if cfg.score == "belief"
            else self._score(apd_final)
        )
        if journey.finals:
            journey.finals[-1] = (journey.finals[-1][0], final)
        if journey.tube:
            journey.tube[-1] = (journey.tube[-1][0], final)
        cands = self._answer_first(final, lo + np.argsort(window, kind="stable"))
        m = Match(int(route.frames[final]), score, state, query_index, cands, apd_final,
                  self._fused_experience(final))  # fmt: skip
        journey.last = m
        return m

    def _working(self, frame: np.ndarray | None) -> np.ndarray:
        """The frame at the route's working size; warns when the query's frame size differs
        from the reference traversal's (if the map records it; once per matcher and pair of
        sizes) or changes within the journey (once per journey)."""
        if frame is None:
            raise ValueError(f"{self.name} needs the frame: step(frame)")
        check_luma(frame)
        size = (frame.shape[1], frame.shape[0])
        if self._journey.query_size is None:
            self._journey.query_size = size
            ref_size = self._route.reference_size
            pair = (size, ref_size)
            if ref_size is not None and size != ref_size and pair not in self._sizes_warned:
                self._sizes_warned.add((size, ref_size))
                log.warning(
                    "%s: query frames are %dx%d, the reference frames were %dx%d; both are "
                    "resized to the working size %dx%d (a different aspect ratio or field of "
                    "view lowers precision)",
                    self.name, *size, *ref_size, *self._route.working_size,
                )  # fmt: skip
        elif size != self._journey.query_size and not self._journey.size_warned:
            self._journey.size_warned = True
            log.warning(
                "%s: frame size changed within the journey (%dx%d, then %dx%d); resizing to the "
                "working size %dx%d",
                self.name, *self._journey.query_size, *size, *self._route.working_size,
            )  # fmt: skip
        return resize_to(frame, self._route.working_size)

    # ---- tracking (§8.2–§8.5) ----------------------------------------------------------------
    def _predict(self, clock: int) -> tuple[int, int, float]:
        """``(I_est row, ζ, slope)`` from the tube."""
        cfg: FmprConfig = self.config
        n_ref = len(self._route.data)
        tube = self._journey.tube
        if not tube:
            est = float(self._route.start_row or 0)
            zeta = cfg.zeta
            slope = self._journey.slope
        elif len(tube) == 1:
            x0, y0 = tube[0]
            est = y0 + self._journey.slope * (clock - x0)
            zeta = cfg.zeta_max if cfg.adaptive_zeta else cfg.zeta
            slope = self._journey.slope
        else:
            pts = np.asarray(tube, np.float64)
            fit = fit_tube(pts[:, 0], pts[:, 1], self._slopes)
            est = fit.at(clock)
            slope = self._journey.slope = fit.slope  # kept as the prior for a later one-point tube
            zeta = (
                adaptive_zeta(fit, clock, cfg.zeta, cfg.zeta_max, cfg.zeta_kappa)
                if cfg.adaptive_zeta
                else cfg.zeta
            )
        row = min(max(math.floor(est + 0.5), 0), n_ref - 1)
        return row, zeta, slope

    def _track(
        self, query: np.ndarray, query_index: int, work: np.ndarray, rec: dict[str, Any] | None
    ) -> Match:
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        clock = self._journey.clock
        n_ref = len(self._route.data)
        i_est, zeta, slope = self._predict(clock)
        tested = self._tested_keyframes(i_est) if cfg.keyframes and not self.generic else []
        probes = probe_rows(i_est, cfg.lost_offset, len(self._route.data)) if cfg.relocalize else []
        extra = [k.row for k in tested] + probes
        i_calc, final, window, lo, apd_est, extra_apd = self._search(query, i_est, zeta, extra)
        t1 = time.perf_counter()
        self.timing["tracking"] = (t1 - t0) * 1e3
        state = STATE_START if clock == 0 and not self._journey.tube else STATE_TRACKING
        if rec is not None:
            rec.update(i_est=i_est, i_calc=i_calc, zeta=zeta, slope=slope, apd_est=apd_est,
                       apd_calc=float(window[i_calc - lo]))  # fmt: skip
        if tested:
            hit = self._keyframe_step(
                work, query, tested, extra_apd[: len(tested)], clock, query_index, final, rec
            )
            if hit is not None:
                kf, peak_clock, row, tracked = hit
                if cfg.keyframe_tube == "shift" and self._journey.tube:
                    delta = row - tracked
                    moved = [(c, min(max(r + delta, 0), n_ref - 1)) for c, r in self._journey.tube]
                    self._journey.tube.clear()
                    self._journey.tube.extend(moved)
                else:
                    self._journey.tube.clear()
                    self._journey.tube.append((peak_clock, row))
                i_est, zeta, _ = self._predict(clock)  # one point: the slope fitted before
                i_calc, final, window, lo, apd_est, _ = self._search(query, i_est, zeta, [])
                state = f"keyframe:{kf.id}"
                self._journey.expected = self._route.keyframes.index(kf) + 1
                self._journey.detectors = {}
                self._journey.evidence.clear()
                probes = []
                if rec is not None:
                    rec.update(i_est=i_est, i_calc=i_calc, zeta=zeta)
        self._journey.tube.append((clock, final))
        self._journey.finals.append((clock, final))
        self._skip_passed_keyframes(final)
        apd_final = float(window[final - lo])
        if probes:
            self._journey.evidence.append(
                lost_evidence(window, lo, i_est, extra_apd[len(tested) :])
            )
        if rec is not None:
            rec["final"] = final
        if cfg.relocalize and self._is_lost(clock):
            t2 = time.perf_counter()
            jumped = self._relocalize(final, clock, rec)
            self.timing["relocalize"] = (time.perf_counter() - t2) * 1e3
            if jumped is not None:
                final = jumped
                state = STATE_RELOCALIZED
                apd_final = float(self._dist(query, self._route.data[final : final + 1])[0])
                if rec is not None:
                    rec["final"] = final
        cands = self._answer_first(final, lo + np.argsort(window, kind="stable"))
        return Match(
            int(self._route.frames[final]),
            self._score(apd_final),
            state,
            query_index,
            cands,
            apd_final,
        )

    def _track_belief(
        self, query: np.ndarray, query_index: int, work: np.ndarray, rec: dict[str, Any] | None
    ) -> Match:
        """One matched frame with the sequence belief (``tracker = "belief"``).

        Predict; one :func:`apd_rows` call gives the APDs of the band rows, of a challenger's
        band (while one runs), of the route's fixed sample rows (the scale of the z-scores and
        the chance level of the evidence) and of the key frames tested; update. The evidence of
        the frame against chance (log predictive likelihood minus that of the sample rows)
        feeds the lost-track test; a lost track seeds a *challenger* belief where the whole-map
        sequence search ends, and the two run side by side for ``belief_challenge`` frames:
        the one that explained the frames better stays (state ``relocalized`` when the
        challenger wins)."""
        cfg: FmprConfig = self.config
        journey = self._journey
        route = self._route
        belief = journey.belief
        assert belief is not None
        t0 = time.perf_counter()
        clock = journey.clock
        n_ref = len(route.data)
        challenger = journey.challenger
        if not journey.fresh:
            belief.predict()
            if challenger is not None:
                challenger.predict()
        journey.fresh = False
        i_est = belief.map_row()
        tested = self._tested_keyframes(i_est) if cfg.keyframes and not self.generic else []
        width = belief.width
        # the bands as runs of rows (read in place), the sample rows, the key frames' rows
        parts: list[np.ndarray | slice] = [slice(belief.lo, belief.lo + width)]
        if challenger is not None:
            parts.append(slice(challenger.lo, challenger.lo + challenger.width))
        parts.append(route.sample_rows)
        if tested:
            parts.append(np.array([k.row for k in tested], np.int64))
        apd = self._dist_parts(query, parts)
        if route.companions:
            n_kf = len(tested)
            head = len(apd) - n_kf  # key frames keep the map's own distances
            ss = slice(head - len(route.sample_rows), head)
            rows = np.concatenate([_rows(p) for p in parts])[:head]
            apd[:head] = self._fused(query, rows, apd[:head], ss)
        window = apd[:width]
        at = width
        c_window = None
        if challenger is not None:
            c_window = apd[at : at + challenger.width]
            at += challenger.width
        sample = apd[at : at + len(route.sample_rows)]
        kf_apd = apd[at + len(route.sample_rows) :]
        band = cfg.belief_scale == "band"
        lo = belief.lo
        floor, factor = cfg.belief_moving_floor, cfg.belief_moving_factor
        # one scale for every belief (the sample's): comparable evidence. predictive minus
        # chance, update, the moving factor, the off-route and speed read-outs: one call
        offset = self._hub_offset(belief.rows(), window, i_est) if cfg.belief_hub > 0 else None
        evidence, common, null = belief.observe_sampled(window, sample, band, offset, floor,
                                                        factor)  # fmt: skip
        look = 0.0  # the confidence's chance level over the tracking's (belief_null_top)
        if cfg.belief_null_top > 0:
            look = lookalike_evidence(sample, common, cfg.belief_beta, cfg.belief_null_top) - null
            belief.observe_lookalike(evidence - look)
            if belief.p_away > cfg.belief_lost_p:
                belief.doubting = True  # gate "lost": doubt from here to the next seed
        journey.evidence.append(evidence)
        state = STATE_START if clock == 0 and not journey.tube else STATE_TRACKING
        if challenger is not None and c_window is not None:
            c_offset = self._hub_offset(challenger.rows(), c_window, None)
            c_evidence = challenger.observe_frame(c_window, common, null, band, c_offset, floor,
                                                  factor)  # fmt: skip
            if cfg.belief_null_top > 0:
                challenger.observe_lookalike(c_evidence - look)
            journey.challenge.append((evidence, c_evidence))
            if len(journey.challenge) >= cfg.belief_challenge:
                mine, other = (sum(v) for v in zip(*journey.challenge, strict=True))
                n = len(journey.challenge)
                if other > mine and other / n > cfg.belief_challenge_evidence:
                    # the challenger explained the frames better, and clearly better than
                    # chance (a query beyond the map explains nothing): it takes over
                    journey.belief = belief = challenger
                    window, lo = c_window, challenger.lo
                    journey.evidence.clear()
                    journey.detectors = {}
                    journey.finals.clear()
                    state = STATE_RELOCALIZED
                journey.challenger = None
                journey.challenge.clear()
        previous = journey.finals[-1][1] if journey.finals else None
        final = belief.answer(previous, cfg.belief_reach, cfg.belief_switch, cfg.score_tolerance)
        if cfg.belief_refine > 0:
            if state == STATE_RELOCALIZED:
                journey.seq.clear()
            journey.seq.append((lo, (window - common[0]) / common[1]))
            while len(journey.seq) > cfg.belief_refine:
                journey.seq.popleft()
            pace = belief.typical if cfg.belief_refine_speed == "typical" else belief.velocity()
            final = refine_answer(final, journey.seq, pace, cfg.belief_refine_reach, n_ref)
        if state == STATE_RELOCALIZED:
            journey.expected = int(np.searchsorted(route.kf_rows, final))
        i_calc = lo + int(np.argmin(window))
        slope = belief.velocity()
        self.timing["tracking"] = (time.perf_counter() - t0) * 1e3
        if rec is not None:
            rec.update(i_est=i_est, i_calc=i_calc, zeta=width // 2, slope=slope,
                       evidence=evidence,
                       apd_calc=float(window[i_calc - lo]))  # fmt: skip
        if tested and state != STATE_RELOCALIZED:
            hit = self._keyframe_step(work, query, tested, kf_apd, clock, query_index, final, rec)
            if hit is not None:
                kf, peak_clock, row, _tracked = hit
                # the key frame's row is where the vehicle was at the peak; now it is further
                now = row + belief.velocity() * (clock - peak_clock)
                final = min(max(math.floor(now + 0.5), 0), n_ref - 1)
                if cfg.keyframe_belief == "fuse":
                    if not belief.fuse_row(now, cfg.keyframe_fuse_sd, cfg.belief_row_sd):
                        final = belief.answer(
                            None, cfg.belief_reach, cfg.belief_switch, cfg.score_tolerance
                        )
                else:
                    belief.reseed_row(now, cfg.belief_row_sd)
                state = f"keyframe:{kf.id}"
                journey.expected = route.keyframes.index(kf) + 1
                journey.detectors = {}
        journey.tube.append((clock, final))
        journey.finals.append((clock, final))
        journey.slope = slope if math.isfinite(slope) else journey.slope
        self._skip_passed_keyframes(final)
        in_band = lo <= final <= lo + len(window) - 1
        apd_final = (
            float(window[final - lo])
            if in_band
            else float(self._dist(query, route.data[final : final + 1])[0])
        )
        if rec is not None:
            rec["final"] = final
        periodic = cfg.belief_search_every > 0 and clock % cfg.belief_search_every == 0
        if (
            cfg.relocalize
            and journey.challenger is None
            and clock >= journey.next_search
            and len(journey.history) == cfg.reloc_length
            and (belief.p_away > cfg.belief_lost_p or periodic)
        ):
            t2 = time.perf_counter()
            journey.next_search = clock + max(1, cfg.reloc_cooldown)
            scores, line, offsets = self._sequence_search(keep=final)
            best = int(np.argmin(scores))
            if abs(best - final) > cfg.belief_reach:
                off = offsets[line[best]]
                speed = float((off[-1] - off[0]) / (len(off) - 1)) if len(off) > 1 else 1.0
                challenger = new_belief(cfg, n_ref)
                challenger.typical = belief.typical
                challenger.seed(best, speed, cfg.belief_speed_sd, cfg.belief_row_sd)
                challenger.p_off = belief.p_off  # it has to earn its confidence
                challenger.p_exit, challenger.p_look = belief.p_exit, belief.p_look
                challenger.doubting = belief.doubting
                journey.challenger = challenger
                journey.challenge.clear()
            self.timing["relocalize"] = (time.perf_counter() - t2) * 1e3
            if rec is not None:
                rec["relocalization"] = {"best": best, "challenge": journey.challenger is not None}
        cands = self._answer_first(final, lo + np.argsort(window, kind="stable"))
        if previous is not None and not state.startswith("keyframe"):
            expected = previous + (slope if math.isfinite(slope) else 0.0)
            off = final - expected if cfg.belief_jump_side == "both" else min(final - expected, 0)
            if state == STATE_RELOCALIZED or abs(off) > cfg.belief_reach:
                journey.jumped = clock  # the answer left the track: it has to earn its confidence
        score = (
            belief.confidence(final, cfg.score_tolerance) * self._jump_factor(clock)
            if cfg.score == "belief"
            else self._score(apd_final)
        )
        return Match(int(route.frames[final]), score, state, query_index, cands, apd_final,
                     self._fused_experience(final))  # fmt: skip

    def _jump_factor(self, clock: int) -> float:
        """The factor on the belief's confidence after the answer jumped (``belief_jump_ramp``
        frames: 0 at the jump, rising linearly to 1; 1 without a jump or with the ramp 0)."""
        ramp = self.config.belief_jump_ramp
        jumped = self._journey.jumped
        if ramp <= 0 or jumped is None:
            return 1.0
        return min(1.0, (clock - jumped) / ramp)

    def _hub_offset(
        self, rows: np.ndarray, window: np.ndarray, centre: int | None
    ) -> np.ndarray | None:
        """The look-alike correction of the band rows' z-scores (``belief_hub`` > 0).

        Some reference frames resemble many places (a blank wall, a blurred frame): their
        APD is low against most queries, so a belief that passes them is pulled back onto
        them, and the answer lags by several rows until the evidence of the true rows wins
        (GardensPoint by day, results §9). Every row's z-score is recorded while the row is
        *unrelated* to the query — more than ``belief_hub_gap`` rows from the belief's answer
        (rows ahead are seen long before the vehicle reaches them: the band reaches 40 rows
        ahead) — and, once a row has ``belief_hub_min`` such frames, ``belief_hub`` times its
        mean unrelated z-score is subtracted from its z-score: a row is judged by how much it
        stands out against what it usually scores. Online, from the journey's own frames (no
        ground truth, nothing learnt from the map). ``belief_hub_side`` ``"lookalike"`` keeps
        only negative means (rows that usually look alike are pushed down; rows that usually
        look different are not lifted); ``belief_hub_rows`` ``"behind"`` records only rows
        behind the answer (rows ahead may be the true place when the query outruns the
        belief, so penalizing them would hold the lag; Nordland winter, results §9).
        ``centre`` ``None``: read the correction only (held frames, a challenger's band),
        record nothing."""
        cfg: FmprConfig = self.config
        if cfg.belief_hub <= 0:
            return None
        journey = self._journey
        if journey.hub_sum is None or journey.hub_n is None:
            n_ref = len(self._route.data)
            journey.hub_sum = np.zeros(n_ref, np.float32)
            journey.hub_n = np.zeros(n_ref, np.int32)
        total, count = journey.hub_sum[rows], journey.hub_n[rows]
        offset = np.where(count >= cfg.belief_hub_min, total / np.maximum(count, 1), 0.0)
        if cfg.belief_hub_side == "lookalike":
            offset = np.minimum(offset, 0.0)
        if centre is not None:
            gap = rows - centre
            far = gap < -cfg.belief_hub_gap
            if cfg.belief_hub_rows == "both":
                far |= gap > cfg.belief_hub_gap
            journey.hub_sum[rows[far]] += robust_z(window)[far]
            journey.hub_n[rows[far]] += 1
        return cfg.belief_hub * offset

    def _answer_first(self, answer: int, ranked: np.ndarray) -> np.ndarray:
        """``top_k`` candidates (original frame indices): the reported row first (so recall@1
        equals the answer's precision), then ``ranked`` (rows, best first) without it."""
        cfg: FmprConfig = self.config
        k = max(cfg.top_k - 1, 0)  # the answer is once at most among the first k + 1 ranked
        rest = [r for r in ranked[: k + 1].tolist() if r != answer][:k]
        return self._route.frames[np.array([answer, *rest], np.int64)]

    def _dist(self, query: np.ndarray, references: np.ndarray) -> np.ndarray:
        """``(m,) float32`` distances of the query (its rows: shifts) to ``references``:
        :func:`apd_rows` for lowres, the descriptor's own metric for another."""
        if not self.generic:
            return apd_rows(query, references)
        if references.shape[0] == 0:
            return np.zeros(0, np.float32)
        return np.asarray(self.descriptor.distances(query, references), np.float32)

    def _score(self, apd: float) -> float:
        cfg: FmprConfig = self.config
        if self.generic:
            return float(similarity_from_distance(apd, self.descriptor.metric))
        if cfg.score == "ss":
            return similarity_score(apd, cfg.ss_lower, cfg.ss_upper)
        return 1.0 - apd / 255.0

    def _search(
        self, query: np.ndarray, i_est: int, zeta: int, extra: list[int]
    ) -> tuple[int, int, np.ndarray, int, float, np.ndarray]:
        """Steps 3–4: ``(I_calc, I_final, window APDs, first window row, apd_est, APDs of the
        extra rows)``, all from one :func:`apd_rows` call."""
        n_ref = len(self._route.data)
        lo, hi = max(0, i_est - zeta), min(n_ref - 1, i_est + zeta)
        if extra:
            rows = np.concatenate([np.arange(lo, hi + 1), np.asarray(extra, np.int64)])
            apd = self._dist(query, self._route.data[rows])
        else:
            apd = self._dist(query, self._route.data[lo : hi + 1])
        window = apd[: hi - lo + 1]
        j = int(np.argmin(window))
        i_calc = lo + j
        apd_est = float(window[i_est - lo])
        final = combine(i_est, i_calc, apd_est, float(window[j]))
        return i_calc, final, window, lo, apd_est, apd[hi - lo + 1 :]

    # ---- key frames (§7) ---------------------------------------------------------------------
    def _tested_keyframes(self, position: int) -> list[KeyFrameState]:
        """The current and next expected key frames, within ``keyframe_radius`` of the track."""
        radius = self.config.keyframe_radius
        tested = self._route.keyframes[self._journey.expected : self._journey.expected + 2]
        if radius is not None:
            tested = [k for k in tested if abs(k.row - position) <= radius]
        return tested

    def _keyframe_step(
        self,
        work: np.ndarray,
        query: np.ndarray,
        tested: list[KeyFrameState],
        apds: np.ndarray,
        clock: int,
        query_index: int,
        final: int,
        rec: dict[str, Any] | None,
    ) -> tuple[KeyFrameState, int, int, int] | None:
        """Stages 1–2, peak detection and verification for the tested key frames: the
        recognized one as ``(key frame, clock of its peak, reset row, tracked row at the
        peak)``, or ``None``. ``final`` is this frame's tracked row (the peak may be now)."""
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        stage2 = 0.0
        best: tuple[float, KeyFrameState, int, int, int] | None = None
        ss_of: dict[int, float] = {}
        for kf, apd in zip(tested, apds.tolist(), strict=True):
            ss = similarity_score(apd, *self._ss_bounds(kf))
            ss_of[kf.id] = ss
            decision = keyframe_decision(ss, cfg.t_matched, cfg.t_unmatched)
            wcl = math.nan
            if decision == "matched":
                mcl = ss
            elif decision == "unmatched" or not kf.bboxes:
                mcl = 0.0
            else:
                t2 = time.perf_counter()
                vectors = [patch_vector(work, b) for b in kf.bboxes]
                wcl = patch_confidence(vectors, kf.shifted, self._route.shift_weights)[0]
                mcl = wcl * ss
                stage2 += time.perf_counter() - t2
            detector = self._journey.detectors.get(kf.id)
            if detector is None:
                detector = self._journey.detectors[kf.id] = PeakDetector(
                    cfg.peak_threshold, cfg.peak_lookahead
                )
            peak = detector.update(mcl, clock, query_index, -apd, query if cfg.keyframe_verify
                                   else None)  # fmt: skip
            if rec is not None:
                rec["keyframes"][kf.id] = {"ss": ss, "mcl": mcl, "wcl": wcl, "stage": decision}
            if peak is None:
                continue
            tracked = self._tracked_at(peak[1], clock, final)
            row = kf.row
            if cfg.keyframe_verify:
                ok, refined, gap = self._verify(kf, detector, clock, final)
                if rec is not None:
                    rec["keyframes"][kf.id].update(verified=ok, best_row=refined, gap=gap)
                if not ok:
                    del self._journey.detectors[kf.id]  # forget this peak; a later one may come
                    continue
                if cfg.keyframe_reset == "refined":
                    row = refined
            if best is None or peak[0] > best[0]:
                best = (peak[0], kf, peak[1], row, tracked)
        if rec is not None:
            ids = [
                k.id
                for k in self._route.keyframes[self._journey.expected : self._journey.expected + 2]
            ]
            rec["ss_current"] = ss_of.get(ids[0], math.nan) if ids else math.nan
            rec["ss_next"] = ss_of.get(ids[1], math.nan) if len(ids) > 1 else math.nan
        self.timing["kf_stage1"] = (time.perf_counter() - t0 - stage2) * 1e3
        self.timing["kf_stage2"] = stage2 * 1e3
        return None if best is None else best[1:]

    def _ss_bounds(self, kf: KeyFrameState) -> tuple[float, float]:
        cfg: FmprConfig = self.config
        if cfg.ss_bounds == "keyframe" and kf.scale is not None:
            return kf.scale
        return cfg.ss_lower, cfg.ss_upper

    def _tracked_at(self, peak_clock: int, clock: int, final: int) -> int:
        """The tracked row at ``peak_clock`` (this frame's ``final`` when it is now)."""
        if peak_clock >= clock:
            return final
        for c, r in reversed(self._journey.finals):
            if c <= peak_clock:
                return r
        return self._journey.finals[0][1] if self._journey.finals else final

    def _verify(
        self, kf: KeyFrameState, detector: PeakDetector, clock: int, final: int
    ) -> tuple[bool, int, float]:
        """:func:`verify_keyframe` of the peak's query frame (or of the ``verify_frames``
        matched frames around it, along the tube's slope) over the rows around the key frame
        and the track at the peak."""
        cfg: FmprConfig = self.config
        peak = detector.payload_clock
        tracked = self._tracked_at(peak, clock, final)
        radius = cfg.verify_radius
        n_ref = len(self._route.data)
        lo = max(0, min(kf.row, tracked) - radius)
        hi = min(n_ref - 1, max(kf.row, tracked) + radius)
        frames = [
            (c, q) for c, q in self._journey.recent if abs(c - peak) <= cfg.verify_frames // 2
        ]
        if len(frames) < 2:
            apd = self._dist(detector.payload, self._route.data[lo : hi + 1])
        else:
            # row of frame c on the line through candidate row r at the peak: r + slope (c - peak)
            apd = np.zeros(hi - lo + 1, np.float64)
            count = np.zeros(hi - lo + 1, np.float64)
            for c, q in frames:
                off = math.floor(self._journey.slope * (c - peak) + 0.5)
                a, b = max(0, lo + off), min(n_ref - 1, hi + off)
                if a > b:
                    continue
                apd[a - off - lo : b - off - lo + 1] += self._dist(q, self._route.data[a : b + 1])
                count[a - off - lo : b - off - lo + 1] += 1
            apd = np.where(count > 0, apd / np.maximum(count, 1), np.inf)
        return verify_keyframe(apd, lo, kf.row, cfg.verify_tolerance, cfg.verify_margin)

    def _skip_passed_keyframes(self, position: int) -> None:
        """The current key frame counts as missed once the track is ``keyframe_skip`` rows past
        it (the next one has been tested alongside it all along)."""
        skip = self.config.keyframe_skip
        kfs = self._route.keyframes
        while (
            self._journey.expected < len(kfs) and position > kfs[self._journey.expected].row + skip
        ):
            self._journey.detectors.pop(kfs[self._journey.expected].id, None)
            self._journey.expected += 1

    # ---- lost track and re-localization (our addition) ---------------------------------------
    def _is_lost(self, clock: int) -> bool:
        cfg: FmprConfig = self.config
        evidence = self._journey.evidence
        return (
            clock >= self._journey.next_search
            and len(evidence) == cfg.lost_window
            and sum(evidence) / len(evidence) < cfg.lost_margin
        )

    def _gather(self, parts: list[np.ndarray | slice]) -> np.ndarray:
        """``data[np.concatenate(parts)]`` (a slice: its rows); on a large map the same rows
        with the sample rows from memory (the band is one run of the file, the sample would
        be 64 reads)."""
        route = self._route
        rows = [_rows(p) for p in parts]
        if route.sample_data is None:
            return route.data[np.concatenate(rows)]
        return np.concatenate(
            [route.sample_data if p is route.sample_rows else route.data[p] for p in rows]
        )

    def _dist_parts(self, query: np.ndarray, parts: list[np.ndarray | slice]) -> np.ndarray:
        """``self._dist(query, self._gather(parts))`` (the same values), lowres in memory
        without the gathered copy: a run of consecutive rows (a band) is read in place, the
        sample rows from their copy (:func:`apd_blocks`)."""
        route = self._route
        if self.generic or is_lazy(route.data) or route.sample_data is None:
            return self._dist(query, self._gather(parts))
        blocks = []
        for p in parts:
            if isinstance(p, slice):
                blocks.append(route.data[p])
            elif p is route.sample_rows:
                blocks.append(route.sample_data)
            elif p.size > 1 and p[-1] - p[0] == p.size - 1 and bool((np.diff(p) == 1).all()):
                blocks.append(route.data[int(p[0]) : int(p[-1]) + 1])
            else:
                blocks.append(route.data[p])
        return self._kernels.apd_blocks(query, blocks)

    def _pooled_references(self) -> Any:
        if self._route.pooled is None:
            self._route.pooled = self._pool_rows(self._route.data)
        return self._route.pooled

    def _pool_rows(self, data: Any) -> Any:
        if self.generic:
            return data
        size, pool = self.lowres.config.out_size, self.config.reloc_pool
        if is_lazy(data):  # a large map: pooled rows on demand (windows of the indexed search)
            dim = pool_rows(data[:1], size, pool).shape[1]
            return MappedRows(data, lambda b: pool_rows(b, size, pool), dim, np.uint8)
        return pool_rows(data, size, pool)

    def _sequence_search(
        self, keep: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sequence scores per end row: over the whole map, or (with a candidate index, large
        maps) over windows around the index's shortlist of the history frames and ``keep``."""
        if self._index is not None:
            return self._sequence_search_indexed(keep)
        queries = self._pool_rows(np.stack(self._journey.history))
        distances = None
        if self.generic:
            desc = self.descriptor

            def distances(q: np.ndarray, refs: np.ndarray) -> np.ndarray:
                return np.stack([desc.distances(row[None], refs) for row in q])

        pooled = self._route.pooled = materialize(self._pooled_references())  # once, if lazy
        return sequence_scores(queries, pooled, self._velocities, distances=distances)

    def _sequence_search_indexed(
        self, keep: int | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_sequence_search` on windows of the map (issue 14): each shortlisted row of a
        history frame, and ``keep``, open a window wide enough for every line through it; the
        column enhancement is computed inside each window. Rows outside score ``inf``."""
        assert self._index is not None
        hist = np.stack(self._journey.history)
        n_ref = len(self._route.data)
        span = int(np.ceil(len(hist) * float(np.max(self._velocities)))) + 6
        rows = self._index.search(hist).reshape(-1)
        centres = np.unique(np.r_[rows[rows >= 0], [] if keep is None else [keep]]).astype(int)
        lo = np.maximum(centres - span, 0)
        hi = np.minimum(centres + span + 1, n_ref)
        scores = np.full(n_ref, np.inf, np.float32)
        line = np.zeros(n_ref, np.int64)
        offsets = np.zeros((0, len(hist)), np.int64)
        queries = self._pool_rows(hist)
        pooled = self._pooled_references()
        distances = None
        if self.generic:
            desc = self.descriptor

            def distances(q: np.ndarray, refs: np.ndarray) -> np.ndarray:
                return np.stack([desc.distances(row[None], refs) for row in q])

        start = 0
        while start < centres.size:  # merge overlapping windows
            a, b = int(lo[start]), int(hi[start])
            start += 1
            while start < centres.size and lo[start] <= b:
                b = max(b, int(hi[start]))
                start += 1
            s, ln, offsets = sequence_scores(
                queries, pooled[a:b], self._velocities, distances=distances
            )
            scores[a:b], line[a:b] = s, ln
        return scores, line, offsets

    def _relocalize(self, position: int, clock: int, rec: dict[str, Any] | None) -> int | None:
        """Run the sequence search; the new row when the track jumps, else ``None``."""
        cfg: FmprConfig = self.config
        self._journey.next_search = clock + max(1, cfg.reloc_cooldown)
        scores, line, offsets = self._sequence_search(keep=position)
        best = int(np.argmin(scores))
        gain = float(scores[position] - scores[best])
        far = abs(best - position) > cfg.zeta  # beyond what the window search reaches by itself
        jump = far and gain > cfg.reloc_margin
        if rec is not None:
            rec["relocalization"] = {"best": best, "gain": gain, "jump": jump}
        if not jump:
            return None
        self._jump(best, offsets[line[best]], clock)
        return best

    def _jump(self, row: int, offsets: np.ndarray, clock: int) -> None:
        """Restart the tube on the line found by the sequence search, ending at ``row``."""
        n_ref = len(self._route.data)
        k = len(offsets)
        self._journey.tube.clear()
        for i in range(max(0, k - self.config.tube_size), k):
            r = min(max(row + int(offsets[i]), 0), n_ref - 1)
            self._journey.tube.append((clock - (k - 1 - i), r))
        if k >= 2:
            self._journey.slope = float((offsets[-1] - offsets[0]) / (k - 1))
        self._journey.evidence.clear()
        self._journey.detectors = {}
        self._journey.expected = int(np.searchsorted(self._route.kf_rows, row))
        belief = self._journey.belief
        if belief is not None:
            cfg: FmprConfig = self.config
            belief.seed(row, self._journey.slope, cfg.belief_speed_sd, cfg.belief_row_sd)

    def _search_start(
        self, query: np.ndarray, query_index: int, rec: dict[str, Any] | None
    ) -> Match:
        """Unknown start: answer from the sequence search until ``reloc_length`` frames."""
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        scores, line, offsets = self._sequence_search()
        best = int(np.argmin(scores))
        self.timing["relocalize"] = (time.perf_counter() - t0) * 1e3
        apd = float(self._dist(query, self._route.data[best : best + 1])[0])
        state = STATE_LOST
        if len(self._journey.history) == cfg.reloc_length:
            self._journey.lost = False
            self._jump(best, offsets[line[best]], self._journey.clock)
            state = STATE_RELOCALIZED
        else:
            self._journey.tube.clear()
            self._journey.tube.append((self._journey.clock, best))
        if rec is not None:
            rec.update(final=best, relocalization={"best": best, "jump": not self._journey.lost})
        cands = self._answer_first(best, np.argsort(scores, kind="stable"))
        return Match(
            int(self._route.frames[best]), self._score(apd), state, query_index, cands, apd
        )


@MATCHERS.register("fmpr_nokf", config=FmprNoKfConfig)
class FmprNoKfMatcher(FmprMatcher):
    """FMPR without key-frame recognition: tube-of-frames tracking only (source table 3.3)."""

    @staticmethod
    def _default_config() -> FmprConfig:
        return FmprNoKfConfig()


_REFINE_SPEEDS = np.array([0.8, 0.9, 1.0, 1.1, 1.25])


def refine_answer(
    final: int, seq: deque[tuple[int, np.ndarray]], typical: float, reach: int, n_ref: int
) -> int:
    """The row within ``reach`` of ``final`` whose constant-pace sequence over the recent
    frames explains them best: mean z-score along ``row − k · v`` (``k`` frames ago) for
    ``v`` around the journey's typical speed, the recorded band windows of ``seq``."""
    n = len(seq)
    if n < 3:
        return final
    ds = np.arange(-reach, reach + 1)
    ks = np.arange(n)
    speeds = typical * _REFINE_SPEEDS
    rows = np.rint(final + ds[:, None, None] - ks[None, None, :] * speeds[None, :, None])
    rows = rows.astype(np.int64)
    total = np.zeros(rows.shape[:2])
    count = np.zeros(rows.shape[:2])
    for k in range(n):
        lo, z = seq[n - 1 - k]
        idx = rows[:, :, k] - lo
        ok = (idx >= 0) & (idx < len(z))
        total += np.where(ok, z[np.clip(idx, 0, len(z) - 1)], 0.0)
        count += ok
    score = np.where(count >= n // 2 + 1, total / np.maximum(count, 1), np.inf)
    if not np.isfinite(score).any():
        return final
    d = int(np.unravel_index(int(np.argmin(score)), score.shape)[0])
    return int(min(max(final + ds[d], 0), n_ref - 1))
