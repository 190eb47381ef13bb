"""FMPR online: tube-of-frames tracking with two-stage key-frame recognition (``fmpr.md`` §7–§8).

Source: the MPhil thesis behind ``fmpr.md`` and its IEEE T-ITS 2020 paper "Fast Monocular Visual
Place Recognition for Non-Uniform Vehicle Speed and Varying Lighting Environment". The route map
comes from FMPR's offline learning (:func:`tubeloc.route.fmpr.build_fmpr_map`; the contract is
:class:`tubeloc.route.fmpr_model.FmprModel`): reference frames of normal motion only (rows of the
``lowres`` descriptor set), key frames with feature patches, motion thresholds.

Per query frame (:meth:`FmprMatcher.step`; the frame is resized to the map's working size,
with a warning when its size differs from the reference traversal's, if the map records it, or
changes within the journey):

0. *Query descriptor* (§1): the ``lowres`` descriptor at the search-window shifts in use
   (``search_shifts``: by default the three horizontal ones, -5 / 0 / +5 px; "all" = the
   descriptor's 3 x 3 grid). :meth:`~FmprMatcher.step` describes only those;
   :meth:`~FmprMatcher.step_described` (the evaluation harness, which describes each frame
   once for all matchers) takes ``describe_query``'s output and uses the same rows.
1. *Motion type* (§8.1, §2): ``d`` = minimum APD of the query's motion region at every shift of
   the map's search window against the previous query's at zero shift; causal tube smoothing
   over the map's ``motion_window``; the map's ``T_stop`` / ``T_dead-slow`` (times
   ``motion_scale``) and tunnel threshold. Stop, tunnel (and dead-slow, ``hold_dead_slow``) →
   the previous answer again, no matching (states ``stopped`` / ``tunnel`` / ``dead_slow``).
   ``motion_rule = "both"`` (default) holds only when the frame's *own* ``d`` is below
   ``T_dead-slow`` too: an exactly repeated frame is held, a frame that clearly moved is matched
   even inside a smoothed slow phase (the spec's rule, ``"tube"``, holds every frame of a
   query driven at half the reference's speed with repeated frames, and never catches up).
2. *Tube* (§8.2): the last ``tube_size`` results ``(clock, row)``; the *clock* counts matched
   frames only (held frames do not advance it, so a stop leaves no gap in the line fit). The
   line with the smallest SSE among the slopes ``slope_min, slope_min + slope_step, ..,
   slope_max`` (:func:`fit_tube`) gives ``I_est`` at the current clock. One point: slope =
   the last fitted slope (``slope_prior`` at the start); no point (first frame): the start row.
3. ``I_calc`` = argmin APD over ``[I_est − ζ, I_est + ζ]`` (§8.3); ``ζ`` fixed (``zeta``) or
   adaptive (``adaptive_zeta``, :func:`adaptive_zeta`: widened by the prediction interval of
   the tube fit, up to ``zeta_max``).
4. ``I_final`` = round of the APD-weighted combination (eq. 3.23–3.24, :func:`combine`), pushed
   into the tube. The route's end is a wall: rows are clipped to ``0 .. n_ref − 1``.
5. *Key frames* (§7): the current and the next expected key frame are tested in parallel:
   stage 1 ``SS`` (eq. 3.21, :func:`similarity_score`), decision eq. 3.22
   (:func:`keyframe_decision`), stage 2 with the feature patches (eq. 3.17–3.20,
   :func:`patch_confidence`), ``MCL = WCL · SS``; :class:`PeakDetector` reports the global peak
   above ``peak_threshold`` once ``peak_lookahead`` frames passed without a higher value (equal
   values, e.g. a run of ``SS = 1``: the frame with the lowest APD to the key frame). A
   recognition resets the tube to ``(clock at the peak, key-frame row)``, re-runs steps 2–4 for
   the current frame from there (state ``keyframe:<id>``) and advances the expected key frame.
   A key frame is tested only while the tracked position is within ``keyframe_radius`` rows of
   it; once the track is ``keyframe_skip`` rows past it, it counts as missed.

Our additions (options, measured on and off in ``benchmarks/fmpr_timing.py`` and the module's
tests):

* *Lost track and re-localization* (``relocalize``): the track counts as lost when, over the
  last ``lost_window`` matched frames, the query is on average hardly closer (by less than
  ``lost_margin`` APD) to the rows around ``I_est`` than to the rows around ``I_est ±
  lost_offset``: a tracked line that explains the query no better than displaced copies of
  itself (the best of 3 rows on each side: the same selection bias, unlike the window's
  minimum over 2ζ + 1 rows, which looks good even when lost; six extra references per frame).
  Then a low-resolution *sequence* search over the whole map runs (:func:`sequence_scores`: the last
  ``reloc_length`` query descriptors pooled ``reloc_pool`` x ``reloc_pool``, distances to every
  pooled reference, SeqSLAM's local contrast enhancement per column, straight lines at a few
  velocities). The track jumps (state ``relocalized``) when the best line ends more than
  ``zeta`` rows from the current position and beats the line through the current position by
  ``reloc_margin`` (mean enhanced difference); otherwise tracking goes on. The search is
  O(n_ref) but runs only when lost (at most once per ``reloc_cooldown`` matched frames), so the
  normal cost per frame stays flat in the map size. ``start_index = None`` (unknown start)
  answers the first frames from this search (state ``lost``) and starts tracking from its line.
* *Adaptive search range* (``adaptive_zeta``).

Every frame is answered (recall 1). ``Match.score`` is the confidence (``score``):
``"similarity"`` = ``1 − apd_final / 255`` (default; ``SS`` ranks the same but is clipped to
0 or 1 outside its bounds, which ties many answers in a PR sweep), or ``"ss"``. ``Match.distance``
is the final APD, ``Match.candidates`` the reported row followed by the other ``top_k − 1`` rows
of the search window by APD (original frame indices).

With ``trace = True`` every step appends a dict to :attr:`FmprMatcher.trace`: ``query``,
``clock``, ``state``, ``motion`` (type), ``motion_d``, ``motion_d_tube``, ``i_est``, ``i_calc``,
``final`` (reference rows), ``ref_index``, ``zeta``, ``slope``, ``apd_est``, ``apd_calc``,
``score``, ``ss_current``, ``ss_next``, ``keyframes`` (``{kf_id: {"ss", "mcl", "wcl", "stage"}}``
for the key frames tested) and, when the search ran, ``relocalization``.

Timing (``self.timing``, ms of the last step): ``extract`` (the query descriptor), ``match``
(everything else), and inside it ``motion``, ``tracking``, ``kf_stage1``, ``kf_stage2``,
``relocalize``. ``benchmarks/fmpr_timing.py`` reports them, the flatness in the map size against
SeqSLAM, and (``--quality``) the variant table behind the defaults of :class:`FmprConfig`.

Measured defaults: :class:`FmprConfig` names, field by field, the mean precision at recall 1
(tolerance 2 / 5 frames) and PR AUC (B) of the variants tried, over 19 pairings: GardensPoint
(day_left->day_right, day_right->night_right, day_left->night_right, day_right->day_left,
night_right->day_right; and four query traversals resampled with ``tubeloc synth resample``:
Nordland spring, winter and summer speed logs, ``stops``, ``varying``), Corridor and the
synthetic ``demo`` and ``small`` streets (day with varying speed, dusk and night with stops,
winter with a lateral offset), each reference learned with :func:`build_fmpr_map` at its
defaults.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import cv2
import numpy as np

from tubeloc.describe.base import DescriptorBase
from tubeloc.describe.lowres import (
    MOTION_REGION,
    LowResDescriptor,
    RegionSpec,
    check_luma,
    region_descriptors,
    resize_to,
    shift_grid,
)
from tubeloc.errors import ConfigError
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase
from tubeloc.match.nn import require_at_least
from tubeloc.match.seqslam import enhance_column, line_offsets
from tubeloc.route.fmpr_model import (
    MOTION_DEAD_SLOW,
    MOTION_NORMAL,
    MOTION_STOP,
    MOTION_TUNNEL,
    FmprModel,
    patch_shifts,
    patch_vector,
)
from tubeloc.route.routemap import RouteMap

__all__ = [
    "FmprConfig",
    "FmprMatcher",
    "FmprNoKfConfig",
    "FmprNoKfMatcher",
    "PeakDetector",
    "TubeFit",
    "adaptive_zeta",
    "apd_rows",
    "combine",
    "fit_tube",
    "keyframe_decision",
    "patch_confidence",
    "sequence_scores",
    "shift_weights",
    "similarity_score",
    "verify_keyframe",
]

log = logging.getLogger(__name__)

STATE_START = "start"
STATE_TRACKING = "tracking"
STATE_LOST = "lost"
STATE_RELOCALIZED = "relocalized"
_HOLD_STATES = {MOTION_STOP: "stopped", MOTION_DEAD_SLOW: "dead_slow", MOTION_TUNNEL: "tunnel"}


@dataclass(frozen=True)
class FmprConfig:
    """Settings of the ``fmpr`` matcher (``fmpr.md`` §7–§8, §9; our additions marked).

    "Measured" below = the variant table of ``benchmarks/fmpr_timing.py --quality`` and its
    19-pairing extension in the module docstring (mean precision at recall 1, tolerance 2 / 5,
    and PR AUC (B)); a change is called noise when it moves the means by less than ~0.03
    (single pairings swing far more: a tracker that loses or keeps its track is bistable).
    """

    # Descriptor it runs on: FMPR's whole-frame low-resolution descriptor (§1). Its settings
    # must be those the map was built with (the map records the descriptor key).
    descriptor: str = "lowres"
    # Query shifts of the search window used (eq. 3.2-3.3): "all" of the descriptor's grid
    # (9 at ±5 px), "horizontal" (its row-shift-0 line: 3 shifts) or "zero" (no search).
    # step() describes only those (the same bytes as the rows picked from describe_query's
    # output, which step_described receives). Our speed option. "horizontal" measured within
    # noise of "all" (0.563 / 0.675 / 0.667 vs 0.572 / 0.696 / 0.673; with the other defaults
    # 0.600 / 0.698 / 0.710 vs 0.570 / 0.694 / 0.694) at 2/3 of the time per frame; "zero"
    # 0.548 / 0.672 / 0.650.
    search_shifts: Literal["all", "horizontal", "zero"] = "horizontal"
    # Original reference frame index where the journey starts (FMPR's known start, §7); a stop
    # frame maps to the next reference frame. None = unknown start: found by the sequence search
    # of the re-localization (our addition).
    start_index: int | None = 0
    # Factor on the map's T_stop and T_dead-slow for this query (§8.1 uses the offline values;
    # a query with another noise level, e.g. at night, may need others). Our option; 1.0 kept:
    # 1.3 (night noise raises d) measured 0.523 / 0.652 / 0.628, 0.8 0.582 / 0.668 / 0.683
    # (noise), against 0.563 / 0.675 / 0.667.
    motion_scale: float = 1.0
    # "both": hold a frame only when the tube-smoothed d AND its own d are below the threshold
    # (our rule, see the module docstring; needed for exact tracking of repeated frames);
    # "tube": the smoothed d alone (the spec's §8.1; measured 0.557 / 0.648 / 0.650).
    motion_rule: Literal["both", "tube"] = "both"
    # Dead-slow frames report the previous answer (§8.1: True; False measured the same).
    hold_dead_slow: bool = True
    # Tube width N: results the line is fitted through. Source: 6 (table 3.2, best average);
    # 4 and 10 measured within noise.
    tube_size: int = 6
    # Slope set of the line fit, reference rows per matched query frame (§8.2: phi_range and
    # phi_step, not published): 0.3 .. 3 in steps of 0.05. Matched frames are moving frames
    # (stops are held and do not advance the tube's clock), so a slope near 0 only ever fits a
    # track stuck on one place: slope_min 0.3 measured +0.04 over 0 (0.601 / 0.698 / 0.707),
    # 0.5 the same as 0.3; 3 covers queries up to three times the reference's speed; the fit
    # picks the grid slope nearest the least-squares one, so the step only bounds resolution.
    slope_min: float = 0.3
    slope_max: float = 3.0
    slope_step: float = 0.05
    # Slope used while the tube has one point, before any fit (our choice: the same speed as
    # the reference). After a key-frame reset the last fitted slope is used instead.
    slope_prior: float = 1.0
    # Search range zeta: rows either side of I_est searched for I_calc (§8.3, not published).
    # 5 measured: 3 the same, 8 worse (0.509: more distractors in the window).
    zeta: int = 5
    # Our addition: widen zeta by zeta_kappa times the prediction standard deviation of the
    # tube fit (adaptive_zeta), at most zeta_max; also zeta_max while the tube has < 3 points.
    # Off (fixed zeta 5) measured 0.517 / 0.614 / 0.617; zeta_max 10 / 12 / 15 / 25: 0.604 /
    # 0.600 / 0.563 / 0.587 (12 kept, with the other defaults); kappa 1 / 2 / 3 within noise.
    adaptive_zeta: bool = True
    zeta_max: int = 12
    zeta_kappa: float = 2.0
    # Key-frame recognition (§7) on/off (fmpr_nokf: off).
    keyframes: bool = True
    # SS bounds on the APD, eq. 3.21 (source: 70 / 120 for 8-bit images). On data whose APDs
    # lie lower (the synthetic streets: 45-60 for the same place) SS saturates at 1 on many
    # frames around a key frame; per-key-frame bounds from quantiles of its APD to the rest of
    # the route were tried and measured no better (0.529 against 0.520 on the 9 pairings of
    # benchmarks/fmpr_timing.py --quality), so the source's values stay (see ss_bounds).
    ss_lower: float = 70.0
    ss_upper: float = 120.0
    # Where the SS bounds come from: "fixed" = ss_lower / ss_upper for every key frame (the
    # source); "keyframe" = each key frame's own APD scale learned offline (lower = its
    # apd_near, upper = its apd_far, KeyFrameModel; maps without them fall back to fixed).
    # Measured (benchmarks/fmpr_params.py --study keyframes, 13 pairings, P@R=1 tol 5):
    # 0.764 against 0.762 fixed (GP day_left->day_right 0.870 against 0.835), but in the
    # drift setting 0.385 against 0.392 (fewer recognitions): "fixed" stays the default.
    ss_bounds: Literal["fixed", "keyframe"] = "fixed"
    # Decision thresholds of eq. 3.22 (not published): SS > t_matched = recognized by stage 1
    # alone (MCL = SS); SS < t_unmatched = not this key frame (MCL = 0); else stage 2.
    # t_matched 0.95 / 1.0 (stage 2 always) measured within noise of 0.9, t_unmatched 0.3 /
    # 0.7 the same as 0.5 (on our data recognitions come from stage 1: SS saturates, see above).
    t_matched: float = 0.9
    t_unmatched: float = 0.5
    # Peak detection (§7, not published): MCL above peak_threshold, confirmed when
    # peak_lookahead further tested frames stay below the peak (look-ahead 1 / 3 / 6 and
    # thresholds 0.45 / 0.55 / 0.7 within noise).
    peak_threshold: float = 0.55
    peak_lookahead: int = 3
    # Test a key frame only while |tracked row - key-frame row| <= keyframe_radius (our
    # gate; None = always, as the source: measured 0.475 / 0.580 / 0.618 against 0.563 /
    # 0.675 / 0.667 with 30, as false recognitions far away teleport the track; 5..15 within
    # noise); a key frame counts as missed once the track is keyframe_skip rows past it.
    keyframe_radius: int | None = 30
    keyframe_skip: int = 30
    # Our addition: verify a confirmed MCL peak before it moves the track. The query frame of
    # the peak is compared (APD with search window) with every reference row from
    # min(key-frame row, tracked row at the peak) - verify_radius to max(..) + verify_radius;
    # the recognition stands only when the best row lies within verify_tolerance rows of the
    # key frame and beats every row more than verify_tolerance rows from it by verify_margin
    # (APD units). A rejected peak is forgotten and the key frame stays expected. One
    # apd_rows call over ~2 * verify_radius + |drift| rows per confirmed peak. Measured
    # (fmpr_params.py --study keyframes, P@R=1 tol 5, mean of 13 pairings): the source's
    # recognition without it 0.751 (synthetic day_varying 0.902: false recognitions), with it
    # 0.762 (day_varying 1.000), tracking only 0.761; drift setting 0.312 / 0.392 / 0.383.
    keyframe_verify: bool = True
    verify_radius: int = 10
    verify_tolerance: int = 2
    verify_margin: float = 0.0
    # Query frames the verification compares (our addition): 1 = the peak's frame alone; k > 1
    # = up to k matched frames around the peak (the look-ahead frames after it included), each
    # against the row the tube's slope puts it at relative to the candidate row, APDs averaged
    # (a short sequence match: one frame that happens to resemble another place does not
    # decide).
    verify_frames: int = 1
    # Row the track is reset to on a recognition: "keyframe" = the key frame's row (§7);
    # "refined" = the best row of the verification (within verify_tolerance of the key frame;
    # needs keyframe_verify).
    keyframe_reset: Literal["keyframe", "refined"] = "refined"
    # What happens to the tube on a recognition: "restart" = one point (peak clock, reset
    # row), slope = the last fitted one (§7-§8.5); "shift" = every tube point moved by the
    # correction (reset row - tracked row at the peak), so the speed estimate is kept.
    keyframe_tube: Literal["restart", "shift"] = "restart"
    # Our addition: lost-track detection + global sequence re-localization (off measured
    # 0.513 / 0.607 / 0.632 against 0.563 / 0.675 / 0.667; with the other defaults 0.499 /
    # 0.585 / 0.628 against 0.585 / 0.684 / 0.700).
    relocalize: bool = True
    # Lost-track test: over the last lost_window matched frames, the best APD near the rows
    # I_est +- lost_offset (displaced copies of the tracked line) exceeds the best APD near
    # I_est by less than lost_margin on average (APD units): the track explains the query no
    # better than a line lost_offset rows away (FmprMatcher._lost_evidence). Margins 1 / 2 / 3,
    # offsets 20 / 40 / 80, windows 5 / 10 and cooldowns 5 / 10 / 20 within noise or worse.
    lost_window: int = 10
    lost_offset: int = 40
    lost_margin: float = 2.0
    # Sequence search: last reloc_length matched query frames, descriptors pooled
    # reloc_pool x reloc_pool (64x48 -> 16x12), velocities linspace(v_min, v_max, n).
    # Lengths 5 / 20, pool 2 and 3 velocities in [0.8, 1.25] measured worse or the same.
    reloc_length: int = 10
    reloc_pool: int = 4
    reloc_v_min: float = 0.5
    reloc_v_max: float = 2.0
    reloc_velocities: int = 7
    # Jump when the best line beats the line through the current position by this much
    # (mean enhanced difference, z-score units; 0.25 / 1.0 within noise).
    reloc_margin: float = 0.5
    # Matched frames between two searches.
    reloc_cooldown: int = 10
    # Confidence reported in Match.score: "similarity" (1 - apd/255) or "ss" (eq. 3.21; the
    # same ranking clipped at its bounds: PR AUC (B) 0.653 against 0.667).
    score: Literal["similarity", "ss"] = "similarity"
    # Candidates returned for Recall@K (rows of the search window by APD).
    top_k: int = 10
    # Keep per-frame records in FmprMatcher.trace (for tubeloc map show and plots).
    trace: bool = False

    def __post_init__(self) -> None:
        require_at_least(
            self,
            start_index=0,
            motion_scale=0,
            tube_size=1,
            slope_step=1e-6,
            zeta=0,
            zeta_kappa=0,
            peak_lookahead=0,
            keyframe_radius=0,
            keyframe_skip=0,
            verify_radius=0,
            verify_tolerance=0,
            verify_margin=0,
            verify_frames=1,
            lost_window=1,
            lost_offset=1,
            lost_margin=0,
            reloc_length=2,
            reloc_pool=1,
            reloc_v_min=1e-6,
            reloc_velocities=1,
            reloc_margin=0,
            reloc_cooldown=0,
            top_k=1,
        )
        if not self.slope_min <= self.slope_max:
            raise ValueError(f"need slope_min <= slope_max, got {self.slope_min}, {self.slope_max}")
        if self.zeta_max < self.zeta:
            raise ValueError(f"zeta_max ({self.zeta_max}) must be >= zeta ({self.zeta})")
        if not 0 <= self.ss_lower < self.ss_upper:
            raise ValueError(f"need 0 <= ss_lower < ss_upper, got {self.ss_lower}, {self.ss_upper}")
        if not 0 <= self.t_unmatched <= self.t_matched <= 1:
            raise ValueError(
                f"need 0 <= t_unmatched <= t_matched <= 1, got {self.t_unmatched}, {self.t_matched}"
            )
        if not 0 <= self.peak_threshold <= 1:
            raise ValueError(f"peak_threshold must be in [0, 1], got {self.peak_threshold}")
        if self.reloc_v_max < self.reloc_v_min:
            raise ValueError("need reloc_v_min <= reloc_v_max")

    @property
    def slopes(self) -> np.ndarray:
        """``(n_slopes,) float64`` the slope set of the line fit."""
        n = math.floor((self.slope_max - self.slope_min) / self.slope_step + 1e-9) + 1
        return self.slope_min + self.slope_step * np.arange(n)


@dataclass(frozen=True)
class FmprNoKfConfig(FmprConfig):
    """``fmpr_nokf``: the same tracker with key-frame recognition off (source table 3.3)."""

    # Key-frame recognition off: tracking only ("FMPR w/o key frames").
    keyframes: bool = False


# ---- the equations, as pure functions --------------------------------------------------------


def similarity_score(apd: float, lower: float = 70.0, upper: float = 120.0) -> float:
    """Stage-1 similarity ``SS`` of eq. 3.21: 1 up to ``lower``, linear to 0 at ``upper``.

    ``SS = 1`` if ``apd ≤ lower``; ``(upper − apd) / (upper − lower)`` if ``lower < apd ≤
    upper``; 0 above (the spec's reading: the source swaps the two names in its text).
    """
    if apd <= lower:
        return 1.0
    if apd > upper:
        return 0.0
    return (upper - apd) / (upper - lower)


def keyframe_decision(ss: float, t_matched: float, t_unmatched: float) -> str:
    """Eq. 3.22: ``"matched"`` (SS > T_matched), ``"unmatched"`` (SS < T_unmatched) or
    ``"patches"`` (in between: stage 2 decides)."""
    if ss > t_matched:
        return "matched"
    if ss < t_unmatched:
        return "unmatched"
    return "patches"


def shift_weights(shifts: np.ndarray) -> np.ndarray:
    """``w_k`` of eq. 3.19 for every offline shift: ``1 − d(Δu, Δv) / d_max``.

    Args:
        shifts: ``(n_shift, 2)`` offline patch shifts (px); ``d`` is the Euclidean length,
            ``d_max`` the longest one (the corner of the grid, ``24·√2`` for ±24 px).

    Returns:
        ``(n_shift,) float64`` in [0, 1]; 1 at the zero shift, 0 at the corners.
    """
    d = np.hypot(shifts[:, 0].astype(np.float64), shifts[:, 1].astype(np.float64))
    d_max = float(d.max()) if d.size else 0.0
    return 1.0 - d / d_max if d_max > 0 else np.ones(len(shifts))


def patch_confidence(
    query_vectors: list[np.ndarray], shifted: list[np.ndarray], weights: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Stage 2 of §7: ``WCL`` of one key frame (eq. 3.17–3.20).

    For patch ``k`` the query's unit HOG vector at the patch's place is compared with the
    ``n_shift`` stored shifted versions by cosine similarity (a dot product of unit vectors);
    the best version gives ``c_k`` and its shift's weight ``w_k`` (eq. 3.19);
    ``WCL = Σ_k c_k · w_k / K`` (eq. 3.20).

    Args:
        query_vectors: K ``(dim_k,) float32`` unit vectors (:func:`patch_vector` of the query).
        shifted: K ``(n_shift, dim_k) float32`` stored versions (``Patch.shifted``).
        weights: ``(n_shift,)`` ``w`` per shift (:func:`shift_weights`).

    Returns:
        ``(WCL, best (K,) int64 shift rows, c (K,) float64)``; WCL = 0 for K = 0.
    """
    k = len(query_vectors)
    best = np.zeros(k, np.int64)
    sims = np.zeros(k, np.float64)
    total = 0.0
    for i, (q, versions) in enumerate(zip(query_vectors, shifted, strict=True)):
        cos = versions @ q
        j = int(np.argmax(cos))
        best[i] = j
        sims[i] = float(cos[j])
        total += float(sims[i]) * float(weights[j])
    return (total / k if k else 0.0), best, sims


def combine(i_est: int, i_calc: int, apd_est: float, apd_calc: float) -> int:
    """``I_final`` of eq. 3.23–3.24, rounded (halves up) to a reference row.

    ``W_est = apd_calc / (apd_est + apd_calc)``, ``W_calc = apd_est / (apd_est + apd_calc)``:
    the one with the smaller APD weighs more; both 0 → the midpoint.
    """
    total = apd_est + apd_calc
    if total <= 0:
        value = 0.5 * (i_est + i_calc)
    else:
        value = (apd_calc * i_est + apd_est * i_calc) / total
    return math.floor(value + 0.5)


@dataclass(frozen=True)
class TubeFit:
    """The line of §8.2 through the tube's points: ``row = slope · clock + intercept``.

    Attributes:
        slope: from the slope set; intercept: least squares for that slope.
        sse: its sum of squared errors; n: points fitted.
        x_mean, sxx: mean clock and ``Σ (x − x̄)²`` of the points (prediction interval).
    """

    slope: float
    intercept: float
    sse: float
    n: int
    x_mean: float
    sxx: float

    def at(self, clock: float) -> float:
        return self.slope * clock + self.intercept


def fit_tube(x: np.ndarray, y: np.ndarray, slopes: np.ndarray) -> TubeFit:
    """The line with the smallest SSE among lines with a slope from ``slopes`` (§8.2).

    For a fixed slope ``φ`` the best intercept is ``ȳ − φ x̄`` and the SSE is the parabola
    ``S_yy − 2 φ S_xy + φ² S_xx`` (centred sums), minimal at the least-squares slope
    ``S_xy / S_xx``; so the best slope of the set is the one nearest it (ties: the smaller,
    as a scan of the set in order would keep). Exact, O(N), no scan needed.

    Args:
        x, y: ``(N,)`` clocks and rows of the tube (N >= 1; one point: the smallest slope of the
            set through it — callers use a prior slope instead).
        slopes: ``(n,)`` the slope set, ascending.

    Returns:
        :class:`TubeFit`.
    """
    xs = [float(v) for v in x]  # a tube holds a few points: plain floats beat numpy here
    ys = [float(v) for v in y]
    n = len(xs)
    xm, ym = sum(xs) / n, sum(ys) / n
    dx = [v - xm for v in xs]
    dy = [v - ym for v in ys]
    sxx = sum(a * a for a in dx)
    sxy = sum(a * b for a, b in zip(dx, dy, strict=True))
    syy = sum(b * b for b in dy)
    if sxx > 0:
        i = int(np.searchsorted(slopes, sxy / sxx))
        best_err = math.inf
        slope = float(slopes[0])
        for j in (i - 1, i):  # the grid slopes either side of the least-squares slope
            if 0 <= j < len(slopes):
                phi = float(slopes[j])
                err = syy - 2 * phi * sxy + phi * phi * sxx
                if err < best_err:  # strict: the smaller slope wins a tie
                    best_err, slope = err, phi
    else:
        slope = float(slopes[0])
    sse = max(syy - 2 * slope * sxy + slope * slope * sxx, 0.0)
    return TubeFit(slope, ym - slope * xm, sse, n, xm, sxx)


def adaptive_zeta(fit: TubeFit, clock: float, zeta: int, zeta_max: int, kappa: float) -> int:
    """Search range from the tube fit's uncertainty (our addition to §8.3).

    ``ζ = min(zeta_max, zeta + ceil(κ · σ_pred))`` with the prediction standard deviation of a
    straight-line fit, ``σ_pred = s · sqrt(1 + 1/N + (x − x̄)² / S_xx)``, ``s² = SSE / (N − 2)``.
    Fewer than 3 points (no residual estimate) → ``zeta_max``.
    """
    if fit.n < 3 or fit.sxx <= 0:
        return zeta_max
    s = math.sqrt(fit.sse / (fit.n - 2))
    sigma = s * math.sqrt(1.0 + 1.0 / fit.n + (clock - fit.x_mean) ** 2 / fit.sxx)
    return int(min(zeta_max, zeta + math.ceil(kappa * sigma - 1e-9)))


class PeakDetector:
    """Online global-peak detection of one key frame's MCL curve (§7).

    A value above ``threshold`` that beats the best so far becomes the peak; the peak is
    reported (:meth:`update` returns it) once ``lookahead`` further updates did not beat it, so
    a first local maximum followed by a higher one within the look-ahead is not reported.
    Equal MCL values (a plateau, e.g. ``MCL = SS = 1`` on many frames near the key frame, when
    stage 1 alone matches) are ranked by ``tiebreak`` (the matcher passes ``−apd``: the frame
    most similar to the key frame is where the vehicle passed it); a plateau with equal
    tie-breaks too is reported at its middle frame. ``lookahead = 0`` reports the first value
    above the threshold. The ``payload`` given with the value that became the peak (the
    matcher passes the query descriptor, for the verification) is kept in :attr:`payload`,
    its clock in :attr:`payload_clock`.
    """

    def __init__(self, threshold: float, lookahead: int) -> None:
        self.threshold = threshold
        self.lookahead = lookahead
        self.best = (-math.inf, -math.inf)  # (MCL, tie-break)
        self.first = (-1, -1)  # (clock, query) where the peak (plateau) starts
        self.last = (-1, -1)  # ... and ends
        self.since = 0
        self.payload: Any = None
        self.payload_clock = -1

    def update(
        self, mcl: float, clock: int, query: int, tiebreak: float = 0.0, payload: Any = None
    ) -> tuple[float, int, int] | None:
        """Feed one MCL value; ``(peak MCL, its clock, its query index)`` when confirmed."""
        eps = 1e-9
        value, key = self.best
        equal = abs(mcl - value) <= eps
        if mcl > self.threshold and (mcl > value + eps or (equal and tiebreak > key + eps)):
            self.best = (mcl, tiebreak)
            self.first = self.last = (clock, query)
            self.since = 0
            self.payload = payload.copy() if isinstance(payload, np.ndarray) else payload
            self.payload_clock = clock
        elif equal and abs(tiebreak - key) <= eps and self.since == 0:
            self.last = (clock, query)  # an exact plateau goes on
        elif value > -math.inf:
            self.since += 1
        if self.best[0] > -math.inf and self.since >= self.lookahead:
            clock_mid = (self.first[0] + self.last[0]) // 2
            query_mid = (self.first[1] + self.last[1]) // 2
            return self.best[0], clock_mid, query_mid
        return None


def verify_keyframe(
    apd: np.ndarray, first_row: int, keyframe_row: int, tolerance: int, margin: float
) -> tuple[bool, int, float]:
    """The verification of a recognized key frame (our addition to §7).

    Args:
        apd: ``(m,)`` APD of the query frame at the MCL peak to the reference rows
            ``first_row .. first_row + m − 1`` (a window around the key frame and the track).
        first_row: the window's first reference row.
        keyframe_row: the key frame's reference row (inside the window).
        tolerance: rows either side of the key frame that count as "the key frame's place".
        margin: how much lower (APD units) the best row must be than every row farther than
            ``tolerance`` from the key frame.

    Returns:
        ``(accepted, best row, gap)``: accepted when the window's best row lies within
        ``tolerance`` of the key frame and ``gap`` = (best APD farther away) − (best APD near
        the key frame) ``>= margin``; ``gap = inf`` when no row is farther away.
    """
    rows = first_row + np.arange(apd.shape[0])
    near = np.abs(rows - keyframe_row) <= tolerance
    if not near.any():
        raise ValueError(f"key-frame row {keyframe_row} is outside the window")
    j = int(np.argmin(apd))
    best_near = float(apd[near].min())
    gap = float(apd[~near].min()) - best_near if (~near).any() else math.inf
    accepted = bool(near[j]) and gap >= margin
    return accepted, int(first_row + j), gap


def apd_rows(query: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Whole-frame APD with search window (eq. 3.1–3.3) of one query to a few references.

    The same values as ``l1_distances(query, references).min(axis=0)`` (exact integer sums
    over ``dim``, float32), computed shift by shift with OpenCV's ``absdiff`` against the
    reference block (which stays in cache): for the ~20–40 references of a search window that
    is several times faster than the general blocked path, which builds large tiles.

    Args:
        query: ``(n_shift, dim) uint8``; references: ``(m, dim) uint8``, C-contiguous.

    Returns:
        ``(m,) float32`` the minimum over the shifts.
    """
    n_shift, dim = query.shape
    m = references.shape[0]
    if m == 0:
        return np.zeros(0, np.float32)
    references = np.ascontiguousarray(references)
    query = np.ascontiguousarray(query)
    sums = np.empty((n_shift, m), np.int32)
    if m >= n_shift:  # loop over the shifts, the reference block stays in cache
        left = np.empty((m, dim), np.uint8)
        for i in range(n_shift):
            left[:] = query[i]
            diff = cv2.absdiff(references, left)
            sums[i] = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[:, 0]
    else:  # few references (the motion region: 25 shifts, 1 reference): loop over those
        right = np.empty((n_shift, dim), np.uint8)
        for j in range(m):
            right[:] = references[j]
            diff = cv2.absdiff(query, right)
            sums[:, j] = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[:, 0]
    per_shift = sums.astype(np.float32) / np.float32(dim)
    return per_shift.min(axis=0)


def sequence_scores(
    query: np.ndarray,
    references: np.ndarray,
    velocities: np.ndarray,
    half_window: int = 5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Low-resolution sequence search over the whole map (our re-localization).

    ``D[k, i]`` = APD of query ``k`` (oldest first) to reference ``i``; every column is
    contrast-enhanced along the references (SeqSLAM's step 2,
    :func:`tubeloc.match.seqslam.enhance_column`, σ floored at the column's std); a line ending
    at row ``i`` on the newest query with velocity ``v`` visits ``i + round(v · (k − K + 1))``
    on query ``k`` (:func:`tubeloc.match.seqslam.line_offsets`); its score is the mean enhanced
    difference along it (cells before the route's start count 0). Lower = better.

    Args:
        query: ``(K, d) uint8`` pooled query descriptors, oldest first.
        references: ``(n_ref, d) uint8`` pooled reference descriptors.
        velocities: ``(n_v,)`` reference rows per matched query frame.
        half_window: half-width of the enhancement window (rows).

    Returns:
        ``scores (n_ref,) float32`` (best line per end row), ``line (n_ref,) int64`` (index of
        that line in ``offsets``), ``offsets (n_lines, K) int64`` (row offsets per query).
    """
    from tubeloc.describe.base import l1_distances

    n_q = query.shape[0]
    n_ref = references.shape[0]
    dist = l1_distances(query, references)
    offsets = line_offsets(n_q, n_q - 1, np.asarray(velocities, np.float64))
    pad = int(-offsets.min()) if offsets.size else 0
    enhanced = np.zeros((n_q, n_ref + pad), np.float32)
    for k in range(n_q):
        enhanced[k, pad:] = enhance_column(dist[k], half_window, 1.0)
    best = np.full(n_ref, np.inf, np.float32)
    line = np.zeros(n_ref, np.int64)
    acc = np.empty(n_ref, np.float32)
    for u, row in enumerate(offsets):
        acc.fill(0.0)
        for k, off in enumerate(row.tolist()):
            acc += enhanced[k, pad + off : pad + off + n_ref]
        better = acc < best
        best[better] = acc[better]
        line[better] = u
    return best / np.float32(n_q), line, offsets


# ---- the matcher -------------------------------------------------------------------------------


class _Motion:
    """The online motion-type classifier (§8.1): the map's settings, causal smoothing."""

    def __init__(self, params: dict[str, Any], config: FmprConfig) -> None:
        region = params.get("motion_region")
        self.region = RegionSpec(**region) if isinstance(region, dict) else MOTION_REGION
        self.shifts = shift_grid(
            int(params.get("motion_max_shift", 0)), int(params.get("motion_shift_step", 1))
        )
        self.zero = len(self.shifts) // 2
        self.window = max(1, int(params.get("motion_window", 1)))
        self.t_stop = float(params.get("t_stop", 0.0)) * config.motion_scale
        self.t_dead_slow = float(params.get("t_dead_slow", 0.0)) * config.motion_scale
        t_tunnel = params.get("t_tunnel")
        self.t_tunnel = None if t_tunnel is None else float(t_tunnel)
        self.both = config.motion_rule == "both"
        self.reset()

    def reset(self) -> None:
        self.previous: np.ndarray | None = None
        self.history: deque[float] = deque(maxlen=self.window)

    def step(self, work: np.ndarray) -> tuple[str, float, float]:
        """Motion type of one working-size frame against the previous one: ``(type, d,
        d_tube)``."""
        current = region_descriptors(work, self.region, self.shifts)
        d = math.nan
        if self.previous is not None:
            d = float(apd_rows(current, self.previous)[0])
        self.previous = current[self.zero : self.zero + 1].copy()
        self.history.append(d)
        finite = [v for v in self.history if v == v]
        d_tube = sum(finite) / len(finite) if finite else math.nan
        if self.t_tunnel is not None and self._mean_intensity(work) < self.t_tunnel:
            return MOTION_TUNNEL, d, d_tube
        level = d_tube
        if self.both and d == d and d_tube == d_tube:
            level = max(d, d_tube)
        if level < self.t_stop:  # NaN compares False: the first frame is normal
            return MOTION_STOP, d, d_tube
        if level < self.t_dead_slow:
            return MOTION_DEAD_SLOW, d, d_tube
        return MOTION_NORMAL, d, d_tube

    def _mean_intensity(self, work: np.ndarray) -> float:
        """The frame's mean luma as the builder computes it (``cv2.mean``), where it matters:
        a mean of every 4th pixel decides when it is far from the tunnel threshold (both
        differ by a few grey levels at most on natural frames), the exact mean otherwise."""
        assert self.t_tunnel is not None
        rough = float(cv2.mean(np.ascontiguousarray(work[::4, ::4]))[0])
        if abs(rough - self.t_tunnel) > 16.0:
            return rough
        return float(cv2.mean(work)[0])


class _KeyFrame:
    """What the matcher keeps of one key frame."""

    def __init__(self, kf: Any, n_shift: int) -> None:
        self.id = int(kf.id)
        self.row = int(kf.ref_row)
        self.bboxes = [p.bbox_px for p in kf.patches]
        self.shifted = [np.ascontiguousarray(p.shifted, np.float32) for p in kf.patches]
        near = float(getattr(kf, "apd_near", math.nan))
        far = float(getattr(kf, "apd_far", math.nan))
        known = math.isfinite(near) and math.isfinite(far) and near < far
        self.scale = (near, far) if known else None
        for p, s in zip(kf.patches, self.shifted, strict=True):
            if s.shape[0] != n_shift:
                raise ConfigError(
                    f"key frame {kf.id} patch {p.id} stores {s.shape[0]} shifted versions, the "
                    f"map's shift grid has {n_shift}"
                )


@MATCHERS.register("fmpr", config=FmprConfig)
class FmprMatcher(MatcherBase):
    """FMPR: tube-of-frames tracking with two-stage key-frame recognition (fmpr.md §7–§8)."""

    uses_frame: ClassVar[bool] = True
    builder: ClassVar[str] = "fmpr"

    def __init__(
        self, config: FmprConfig | None = None, descriptor: DescriptorBase | None = None
    ) -> None:
        super().__init__(config or self._default_config(), descriptor)
        if not isinstance(self.descriptor, LowResDescriptor):
            raise ConfigError(
                f"{self.name} runs on the lowres descriptor (fmpr.md §1), got "
                f"{self.descriptor.name!r}"
            )
        self.lowres: LowResDescriptor = self.descriptor
        cfg: FmprConfig = self.config
        self._slopes = cfg.slopes
        self._velocities = np.linspace(cfg.reloc_v_min, cfg.reloc_v_max, cfg.reloc_velocities)
        shifts = self.descriptor.shifts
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
        self._model: FmprModel | None = None
        self._work: np.ndarray | None = None  # the working-size frame step() already made

    @staticmethod
    def _default_config() -> FmprConfig:
        return FmprConfig()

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
        if key != self.descriptor.key:
            raise ConfigError(
                f"{self.name}: the route map's FMPR model was built with descriptor {key!r}, "
                f"this matcher uses {self.descriptor.key!r} (other lowres settings); rebuild the "
                f"map or pass the settings it was built with (--set lowres.KEY=VALUE)"
            )
        super().reset(route_map)  # the reference set (same key) and the query counter
        refs = self.references
        self._data = np.ascontiguousarray(refs.data)
        self._frames = refs.frame_index
        n_ref = len(refs)
        self._model = model
        self._working_size = tuple(int(v) for v in model.params.get("working_size", (640, 480)))
        frame_size = model.params.get("frame_size")
        self._reference_size = tuple(int(v) for v in frame_size) if frame_size else None
        self._query_size: tuple[int, int] | None = None
        self._size_warned = False
        if tuple(self.descriptor.config.working_size) != self._working_size:
            raise ConfigError(
                f"{self.name}: the descriptor's working size "
                f"{tuple(self.descriptor.config.working_size)} differs from the map's "
                f"{self._working_size}"
            )
        self._motion = _Motion(model.params, cfg)
        shifts = route_map.arrays.get("fmpr/patch_shifts")
        shifts = patch_shifts() if shifts is None else np.asarray(shifts)
        self._shift_weights = shift_weights(shifts)
        self._keyframes = [_KeyFrame(kf, len(shifts)) for kf in model.keyframes]
        self._keyframes.sort(key=lambda k: k.row)
        self._kf_rows = np.array([k.row for k in self._keyframes], np.int64)
        self._start_row: int | None = None
        if cfg.start_index is not None:
            first, last = int(route_map.frames.frame_index.min()), int(self._frames.max())
            if not first <= cfg.start_index <= last:
                raise ConfigError(
                    f"{self.name}: start_index {cfg.start_index} is outside the route map "
                    f"(reference frames {first}..{last})"
                )
            row = int(np.searchsorted(self._frames, cfg.start_index))
            self._start_row = min(row, n_ref - 1)
        # Pooled references for the sequence search, built now (O(n_ref), ~0.1 s per 10k rows
        # here) rather than on the first lost frame, so that no frame of the journey pays it.
        self._pooled: np.ndarray | None = None
        if cfg.relocalize or cfg.start_index is None:
            self._pooled = self._pool(self._data)
        self._restart()

    def _restart(self) -> None:
        cfg: FmprConfig = self.config
        self._motion.reset()
        self._clock = 0
        self._tube: deque[tuple[int, int]] = deque(maxlen=cfg.tube_size)
        self._slope = cfg.slope_prior
        self._last: Match | None = None
        self._evidence: deque[float] = deque(maxlen=cfg.lost_window)
        self._history: deque[np.ndarray] = deque(maxlen=cfg.reloc_length)
        self._next_search = 0
        self._lost = self._start_row is None
        self._detectors: dict[int, PeakDetector] = {}
        self._finals: deque[tuple[int, int]] = deque(maxlen=64)  # (clock, row) of recent frames
        # (clock, query shifts) of the last matched frames, for the sequence verification
        self._recent: deque[tuple[int, np.ndarray]] = deque(
            maxlen=max(1, cfg.verify_frames + cfg.peak_lookahead)
        )
        start = 0 if self._start_row is None else self._start_row
        self._expected = int(np.searchsorted(self._kf_rows, start))
        self.trace = []

    # ---- one frame ---------------------------------------------------------------------------
    def step(self, frame: np.ndarray) -> Match:
        """Localize one luma frame ``(h, w) uint8``: describes only the query shifts the search
        uses (``search_shifts``), then as :meth:`step_described`."""
        if self._model is None:
            raise RuntimeError(f"{self.name}: call reset(route_map) before step()")
        t0 = time.perf_counter()
        work = self._working(frame)
        query = region_descriptors(work, self.lowres.region, self._query_shifts)
        t1 = time.perf_counter()
        self._work = work
        try:
            match = self.step_described(query, frame)
        finally:
            self._work = None
        self.timing["extract"] = (t1 - t0) * 1e3
        return match

    def _match(self, query: np.ndarray, query_index: int) -> Match:
        if self._model is None:
            raise RuntimeError(f"{self.name}: call reset(route_map) before step()")
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        work = self._work if self._work is not None else self._working(self.frame)
        if len(query) == len(self.lowres.shifts) != len(self._shift_rows):
            query = query[self._shift_rows]  # describe_query's rows of the shifts used
        elif len(query) != len(self._shift_rows):
            raise ValueError(
                f"{self.name}: query has {len(query)} shifts, expected "
                f"{len(self.lowres.shifts)} (describe_query) or {len(self._shift_rows)}"
            )
        motion, d, d_tube = self._motion.step(work)
        t1 = time.perf_counter()
        timing = self.timing
        timing["motion"] = (t1 - t0) * 1e3
        for k in ("tracking", "kf_stage1", "kf_stage2", "relocalize"):
            timing[k] = 0.0
        rec: dict[str, Any] | None = None
        if cfg.trace:
            rec = {"query": query_index, "clock": self._clock, "motion": motion,
                   "motion_d": d, "motion_d_tube": d_tube, "keyframes": {}}  # fmt: skip
        last = self._last
        hold = motion != MOTION_NORMAL and (motion != MOTION_DEAD_SLOW or cfg.hold_dead_slow)
        if hold and last is not None:
            m = Match(last.ref_index, last.score, _HOLD_STATES[motion], query_index,
                      last.candidates, last.distance)  # fmt: skip
            if rec is not None:
                rec.update(state=m.state, ref_index=m.ref_index, final=self._tube[-1][1]
                           if self._tube else None, score=m.score)  # fmt: skip
                self.trace.append(rec)
            return m
        query = np.ascontiguousarray(query, np.uint8)
        self._history.append(query[self._zero_shift].copy())
        if cfg.keyframes and cfg.keyframe_verify and cfg.verify_frames > 1:
            self._recent.append((self._clock, query.copy()))
        if self._lost:
            m = self._search_start(query, query_index, rec)
        else:
            m = self._track(query, query_index, work, rec)
        self._last = m
        self._clock += 1
        if rec is not None:
            rec.update(state=m.state, ref_index=m.ref_index, score=m.score)
            self.trace.append(rec)
        return m

    def _working(self, frame: np.ndarray | None) -> np.ndarray:
        """The frame at the route's working size; warns (once per journey) when the query's
        frame size differs from the reference traversal's (if the map records it) or changes
        within the journey."""
        if frame is None:
            raise ValueError(f"{self.name} needs the frame: step(frame)")
        check_luma(frame)
        size = (frame.shape[1], frame.shape[0])
        if self._query_size is None:
            self._query_size = size
            if self._reference_size is not None and size != self._reference_size:
                log.warning(
                    "%s: query frames are %dx%d, the reference frames were %dx%d; both are "
                    "resized to the working size %dx%d (a different aspect ratio or field of "
                    "view lowers precision)",
                    self.name, *size, *self._reference_size, *self._working_size,
                )  # fmt: skip
        elif size != self._query_size and not self._size_warned:
            self._size_warned = True
            log.warning(
                "%s: frame size changed within the journey (%dx%d, then %dx%d); resizing to the "
                "working size %dx%d",
                self.name, *self._query_size, *size, *self._working_size,
            )  # fmt: skip
        return resize_to(frame, self._working_size)  # type: ignore[arg-type]

    # ---- tracking (§8.2–§8.5) ----------------------------------------------------------------
    def _predict(self, clock: int) -> tuple[int, int, float]:
        """``(I_est row, ζ, slope)`` from the tube."""
        cfg: FmprConfig = self.config
        n_ref = len(self._data)
        tube = self._tube
        if not tube:
            est = float(self._start_row or 0)
            zeta = cfg.zeta
            slope = self._slope
        elif len(tube) == 1:
            x0, y0 = tube[0]
            est = y0 + self._slope * (clock - x0)
            zeta = cfg.zeta_max if cfg.adaptive_zeta else cfg.zeta
            slope = self._slope
        else:
            pts = np.asarray(tube, np.float64)
            fit = fit_tube(pts[:, 0], pts[:, 1], self._slopes)
            est = fit.at(clock)
            slope = self._slope = fit.slope  # kept as the prior for a later one-point tube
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
        clock = self._clock
        n_ref = len(self._data)
        i_est, zeta, slope = self._predict(clock)
        tested = self._tested_keyframes(i_est) if cfg.keyframes else []
        probes = self._probe_rows(i_est) if cfg.relocalize else []
        extra = [k.row for k in tested] + probes
        i_calc, final, window, lo, apd_est, extra_apd = self._search(query, i_est, zeta, extra)
        t1 = time.perf_counter()
        self.timing["tracking"] = (t1 - t0) * 1e3
        state = STATE_START if clock == 0 and not self._tube else STATE_TRACKING
        if rec is not None:
            rec.update(i_est=i_est, i_calc=i_calc, zeta=zeta, slope=slope, apd_est=apd_est,
                       apd_calc=float(window[i_calc - lo]))  # fmt: skip
        if tested:
            hit = self._keyframe_step(
                work, query, tested, extra_apd[: len(tested)], clock, query_index, final, rec
            )
            if hit is not None:
                kf, peak_clock, row, tracked = hit
                if cfg.keyframe_tube == "shift" and self._tube:
                    delta = row - tracked
                    moved = [(c, min(max(r + delta, 0), n_ref - 1)) for c, r in self._tube]
                    self._tube.clear()
                    self._tube.extend(moved)
                else:
                    self._tube.clear()
                    self._tube.append((peak_clock, row))
                i_est, zeta, _ = self._predict(clock)  # one point: the slope fitted before
                i_calc, final, window, lo, apd_est, _ = self._search(query, i_est, zeta, [])
                state = f"keyframe:{kf.id}"
                self._expected = self._keyframes.index(kf) + 1
                self._detectors = {}
                self._evidence.clear()
                probes = []
                if rec is not None:
                    rec.update(i_est=i_est, i_calc=i_calc, zeta=zeta)
        self._tube.append((clock, final))
        self._finals.append((clock, final))
        self._skip_passed_keyframes(final)
        apd_final = float(window[final - lo])
        if probes:
            self._evidence.append(self._lost_evidence(window, lo, i_est, extra_apd[len(tested) :]))
        if rec is not None:
            rec["final"] = final
        if cfg.relocalize and self._is_lost(clock):
            t2 = time.perf_counter()
            jumped = self._relocalize(final, clock, rec)
            self.timing["relocalize"] = (time.perf_counter() - t2) * 1e3
            if jumped is not None:
                final = jumped
                state = STATE_RELOCALIZED
                apd_final = float(apd_rows(query, self._data[final : final + 1])[0])
                if rec is not None:
                    rec["final"] = final
        cands = self._answer_first(final, lo + np.argsort(window, kind="stable"))
        return Match(
            int(self._frames[final]), self._score(apd_final), state, query_index, cands, apd_final
        )

    def _answer_first(self, answer: int, ranked: np.ndarray) -> np.ndarray:
        """``top_k`` candidates (original frame indices): the reported row first (so recall@1
        equals the answer's precision), then ``ranked`` (rows, best first) without it."""
        cfg: FmprConfig = self.config
        rest = ranked[ranked != answer][: max(cfg.top_k - 1, 0)]
        return self._frames[np.concatenate([[answer], rest]).astype(np.int64)]

    def _score(self, apd: float) -> float:
        cfg: FmprConfig = self.config
        if cfg.score == "ss":
            return similarity_score(apd, cfg.ss_lower, cfg.ss_upper)
        return 1.0 - apd / 255.0

    def _probe_rows(self, i_est: int) -> list[int]:
        """Rows of the displaced lines of the lost-track test: ``I_est ± lost_offset`` and
        their two neighbours (sides that leave the map are dropped)."""
        off = self.config.lost_offset
        n_ref = len(self._data)
        rows = []
        for centre in (i_est - off, i_est + off):
            if 1 <= centre < n_ref - 1:
                rows += [centre - 1, centre, centre + 1]
        return rows

    def _lost_evidence(self, window: np.ndarray, lo: int, i_est: int, probes: np.ndarray) -> float:
        """How much better the tracked line explains the query than the displaced ones: the mean
        over the displaced sides of their best APD among 3 rows, minus the best APD among
        ``I_est − 1 .. I_est + 1`` (the same selection on both sides, so a lost track, whose
        rows are as unrelated as the displaced ones, scores about 0)."""
        j = i_est - lo
        here = float(window[max(0, j - 1) : j + 2].min())
        sides = probes.reshape(-1, 3).min(axis=1).tolist()
        return sum(sides) / len(sides) - here

    def _search(
        self, query: np.ndarray, i_est: int, zeta: int, extra: list[int]
    ) -> tuple[int, int, np.ndarray, int, float, np.ndarray]:
        """Steps 3–4: ``(I_calc, I_final, window APDs, first window row, apd_est, APDs of the
        extra rows)``, all from one :func:`apd_rows` call."""
        n_ref = len(self._data)
        lo, hi = max(0, i_est - zeta), min(n_ref - 1, i_est + zeta)
        if extra:
            rows = np.concatenate([np.arange(lo, hi + 1), np.asarray(extra, np.int64)])
            apd = apd_rows(query, self._data[rows])
        else:
            apd = apd_rows(query, self._data[lo : hi + 1])
        window = apd[: hi - lo + 1]
        j = int(np.argmin(window))
        i_calc = lo + j
        apd_est = float(window[i_est - lo])
        final = combine(i_est, i_calc, apd_est, float(window[j]))
        return i_calc, final, window, lo, apd_est, apd[hi - lo + 1 :]

    # ---- key frames (§7) ---------------------------------------------------------------------
    def _tested_keyframes(self, position: int) -> list[_KeyFrame]:
        """The current and next expected key frames, within ``keyframe_radius`` of the track."""
        radius = self.config.keyframe_radius
        tested = self._keyframes[self._expected : self._expected + 2]
        if radius is not None:
            tested = [k for k in tested if abs(k.row - position) <= radius]
        return tested

    def _keyframe_step(
        self,
        work: np.ndarray,
        query: np.ndarray,
        tested: list[_KeyFrame],
        apds: np.ndarray,
        clock: int,
        query_index: int,
        final: int,
        rec: dict[str, Any] | None,
    ) -> tuple[_KeyFrame, int, int, int] | None:
        """Stages 1–2, peak detection and verification for the tested key frames: the
        recognized one as ``(key frame, clock of its peak, reset row, tracked row at the
        peak)``, or ``None``. ``final`` is this frame's tracked row (the peak may be now)."""
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        stage2 = 0.0
        best: tuple[float, _KeyFrame, int, int, int] | None = None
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
                wcl = patch_confidence(vectors, kf.shifted, self._shift_weights)[0]
                mcl = wcl * ss
                stage2 += time.perf_counter() - t2
            detector = self._detectors.get(kf.id)
            if detector is None:
                detector = self._detectors[kf.id] = PeakDetector(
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
                    del self._detectors[kf.id]  # forget this peak; a later one may come
                    continue
                if cfg.keyframe_reset == "refined":
                    row = refined
            if best is None or peak[0] > best[0]:
                best = (peak[0], kf, peak[1], row, tracked)
        if rec is not None:
            ids = [k.id for k in self._keyframes[self._expected : self._expected + 2]]
            rec["ss_current"] = ss_of.get(ids[0], math.nan) if ids else math.nan
            rec["ss_next"] = ss_of.get(ids[1], math.nan) if len(ids) > 1 else math.nan
        self.timing["kf_stage1"] = (time.perf_counter() - t0 - stage2) * 1e3
        self.timing["kf_stage2"] = stage2 * 1e3
        return None if best is None else best[1:]

    def _ss_bounds(self, kf: _KeyFrame) -> tuple[float, float]:
        cfg: FmprConfig = self.config
        if cfg.ss_bounds == "keyframe" and kf.scale is not None:
            return kf.scale
        return cfg.ss_lower, cfg.ss_upper

    def _tracked_at(self, peak_clock: int, clock: int, final: int) -> int:
        """The tracked row at ``peak_clock`` (this frame's ``final`` when it is now)."""
        if peak_clock >= clock:
            return final
        for c, r in reversed(self._finals):
            if c <= peak_clock:
                return r
        return self._finals[0][1] if self._finals else final

    def _verify(
        self, kf: _KeyFrame, detector: PeakDetector, clock: int, final: int
    ) -> tuple[bool, int, float]:
        """:func:`verify_keyframe` of the peak's query frame (or of the ``verify_frames``
        matched frames around it, along the tube's slope) over the rows around the key frame
        and the track at the peak."""
        cfg: FmprConfig = self.config
        peak = detector.payload_clock
        tracked = self._tracked_at(peak, clock, final)
        radius = cfg.verify_radius
        n_ref = len(self._data)
        lo = max(0, min(kf.row, tracked) - radius)
        hi = min(n_ref - 1, max(kf.row, tracked) + radius)
        frames = [(c, q) for c, q in self._recent if abs(c - peak) <= cfg.verify_frames // 2]
        if len(frames) < 2:
            apd = apd_rows(detector.payload, self._data[lo : hi + 1])
        else:
            # row of frame c on the line through candidate row r at the peak: r + slope (c - peak)
            apd = np.zeros(hi - lo + 1, np.float64)
            count = np.zeros(hi - lo + 1, np.float64)
            for c, q in frames:
                off = math.floor(self._slope * (c - peak) + 0.5)
                a, b = max(0, lo + off), min(n_ref - 1, hi + off)
                if a > b:
                    continue
                apd[a - off - lo : b - off - lo + 1] += apd_rows(q, self._data[a : b + 1])
                count[a - off - lo : b - off - lo + 1] += 1
            apd = np.where(count > 0, apd / np.maximum(count, 1), np.inf)
        return verify_keyframe(apd, lo, kf.row, cfg.verify_tolerance, cfg.verify_margin)

    def _skip_passed_keyframes(self, position: int) -> None:
        """The current key frame counts as missed once the track is ``keyframe_skip`` rows past
        it (the next one has been tested alongside it all along)."""
        skip = self.config.keyframe_skip
        kfs = self._keyframes
        while self._expected < len(kfs) and position > kfs[self._expected].row + skip:
            self._detectors.pop(kfs[self._expected].id, None)
            self._expected += 1

    # ---- lost track and re-localization (our addition) ---------------------------------------
    def _is_lost(self, clock: int) -> bool:
        cfg: FmprConfig = self.config
        evidence = self._evidence
        return (
            clock >= self._next_search
            and len(evidence) == cfg.lost_window
            and sum(evidence) / len(evidence) < cfg.lost_margin
        )

    def _pooled_references(self) -> np.ndarray:
        if self._pooled is None:
            self._pooled = self._pool(self._data)
        return self._pooled

    def _pool(self, data: np.ndarray) -> np.ndarray:
        """``(n, dim) → (n, dim / pool²) uint8`` block means of the 2-D descriptor images."""
        w, h = self.descriptor.config.out_size
        p = self.config.reloc_pool
        if p == 1 or w % p or h % p:
            return np.ascontiguousarray(data)
        n = data.shape[0]
        tall = np.ascontiguousarray(data).reshape(n * h, w)
        small = cv2.resize(tall, (w // p, n * h // p), interpolation=cv2.INTER_AREA)
        return small.reshape(n, (w // p) * (h // p))

    def _sequence_search(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        queries = self._pool(np.stack(self._history))
        return sequence_scores(queries, self._pooled_references(), self._velocities)

    def _relocalize(self, position: int, clock: int, rec: dict[str, Any] | None) -> int | None:
        """Run the sequence search; the new row when the track jumps, else ``None``."""
        cfg: FmprConfig = self.config
        self._next_search = clock + max(1, cfg.reloc_cooldown)
        scores, line, offsets = self._sequence_search()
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
        n_ref = len(self._data)
        k = len(offsets)
        self._tube.clear()
        for i in range(max(0, k - self.config.tube_size), k):
            r = min(max(row + int(offsets[i]), 0), n_ref - 1)
            self._tube.append((clock - (k - 1 - i), r))
        if k >= 2:
            self._slope = float((offsets[-1] - offsets[0]) / (k - 1))
        self._evidence.clear()
        self._detectors = {}
        self._expected = int(np.searchsorted(self._kf_rows, row))

    def _search_start(
        self, query: np.ndarray, query_index: int, rec: dict[str, Any] | None
    ) -> Match:
        """Unknown start: answer from the sequence search until ``reloc_length`` frames."""
        cfg: FmprConfig = self.config
        t0 = time.perf_counter()
        scores, line, offsets = self._sequence_search()
        best = int(np.argmin(scores))
        self.timing["relocalize"] = (time.perf_counter() - t0) * 1e3
        apd = float(apd_rows(query, self._data[best : best + 1])[0])
        state = STATE_LOST
        if len(self._history) == cfg.reloc_length:
            self._lost = False
            self._jump(best, offsets[line[best]], self._clock)
            state = STATE_RELOCALIZED
        else:
            self._tube.clear()
            self._tube.append((self._clock, best))
        if rec is not None:
            rec.update(final=best, relocalization={"best": best, "jump": not self._lost})
        cands = self._answer_first(best, np.argsort(scores, kind="stable"))
        return Match(int(self._frames[best]), self._score(apd), state, query_index, cands, apd)


@MATCHERS.register("fmpr_nokf", config=FmprNoKfConfig)
class FmprNoKfMatcher(FmprMatcher):
    """FMPR without key-frame recognition: tube-of-frames tracking only (source table 3.3)."""

    @staticmethod
    def _default_config() -> FmprConfig:
        return FmprNoKfConfig()
