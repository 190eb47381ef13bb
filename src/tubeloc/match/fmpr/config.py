"""Settings of the online FMPR matcher (``fmpr.md`` §7–§9; our additions marked)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from tubeloc.config import require_at_least

__all__ = ["FmprConfig", "FmprNoKfConfig"]


@dataclass(frozen=True)
class FmprConfig:
    """Settings of the ``fmpr`` matcher (``fmpr.md`` §7–§8, §9; our additions marked).

    Fields prefixed ``belief_`` drive the default tracker (:mod:`.belief`, issue 11; their
    defaults: docs/results.md §9); the source's tube (``tracker = "tube"``) uses ``tube_size``,
    the slopes and ζ. Where every other default comes from: docs/results.md §8.9.

    ``kernels`` (:mod:`.kernels`) picks the code, not the method: numba's compiled kernels and
    numpy's give the same answers bit for bit (``benchmarks/fmpr_identity.py``, 22 journeys);
    the default ``auto`` takes numba where it imports because it measured 2–3x less time per
    frame in the same run (``benchmarks/fmpr_timing.py --kernels numpy,numba``, results §9.11).

    ``keyframe_belief = "fuse"`` (a recognition narrows the belief instead of re-seeding it;
    the source's reset is ``"reseed"``) was chosen on issue 11's choosing subset (mean
    precision at ±2 0.828 -> 0.873) and checked on the rest; ``belief_null_top = 8`` with
    ``belief_null_gate = "lost"`` (a lost track's confidence judged against its best look-alike
    sample rows; answers unchanged) on seven maps cut short that are not the acceptance's
    (`unknown` beyond them 0.62 -> 0.93), at the cost of recall at precision 0.99 on 2 of 10
    and 2 of 8 pairings (results §9.12).
    """

    # what the tracker runs on: FMPR's lowres (§1) or any registered descriptor (issue 11)
    descriptor: str = "lowres"
    # lowres query shifts of the search window (eq. 3.2-3.3); measured: results §8.9
    search_shifts: Literal["all", "horizontal", "zero"] = "horizontal"
    # reference frame where the journey starts (§7, known start); None = unknown (ours)
    start_index: int | None = 0
    # position tracking: "belief" (a Bayes filter, ours, results §9) or "tube" (§8.2-8.4)
    tracker: Literal["tube", "belief"] = "belief"
    # belief: rows kept either side of the band centre; chosen: results §9
    belief_band: int = 40
    # belief: slowest speed of the grid, rows per matched frame; ours
    belief_v_min: float = 0.1
    # belief: fastest speed of the grid (the synthetic Nordland log reaches 3.3); ours
    belief_v_max: float = 5.0
    # belief: speed grid step; ours
    belief_v_step: float = 0.1
    # belief: sd of the speed change per matched frame; chosen: results §9
    belief_drift: float = 0.1
    # belief: share of speed mass spread over the grid per frame; ours
    belief_mixing: float = 0.001
    # belief: share of the speed mass changing with the wider belief_tail_drift; results §9
    belief_tail: float = 0.05
    # belief: sd of that heavy-tail speed change; ours
    belief_tail_drift: float = 0.3
    # belief: sd of the speed change per frame in a second, cruising mode (0 = one mode); §9
    belief_cruise_drift: float = 0.0
    # belief: per-frame probability of switching between maneuvering and cruising; ours
    belief_cruise_switch: float = 0.05
    # belief: weight of the look-alike correction of reference rows (0 = off); results §9
    belief_hub: float = 0.0
    # belief: rows from the belief's answer beyond which a row's z-score counts as unrelated
    belief_hub_gap: int = 10
    # belief: unrelated frames a row needs before its correction applies; ours
    belief_hub_min: int = 5
    # belief: correct look-alikes only (a row's mean unrelated z below 0) or every row; §9
    belief_hub_side: str = "both"
    # belief: which unrelated rows are recorded: those behind the answer or both sides; §9
    belief_hub_rows: str = "both"
    # belief: pull of each speed towards the journey's typical one per frame; results §9
    belief_reversion: float = 0.05
    # belief: weight per frame of the typical speed's running average; ours
    belief_typical: float = 0.02
    # belief: frames slope_prior weighs in that average at the start; ours
    belief_typical_prior: float = 5.0
    # belief: speeds below this x the typical one are unlikely on a moving frame; §9
    belief_moving_floor: float = 0.3
    # belief: how unlikely (likelihood factor) those slow speeds are; results §9
    belief_moving_factor: float = 0.1
    # belief: frames over which the reversion grows from 0 (0 = at once); results §9
    belief_reversion_ramp: int = 0
    # belief: mass past the last row goes off-route ("off", ours) or stays ("wall")
    belief_end: Literal["off", "wall"] = "off"
    # belief: answer refined along a constant-pace line of this many frames (0 = off); §9.7
    belief_refine: int = 0
    # belief: rows either side of the belief's answer that the refinement may move it
    belief_refine_reach: int = 4
    # belief: the refinement's pace: the journey's "typical" speed or the belief's mean "belief"
    belief_refine_speed: Literal["typical", "belief"] = "typical"
    # belief: answer hysteresis reach, rows (with belief_switch); results §9
    belief_reach: int = 8
    # belief: mass ratio a far mode needs to take the answer (<= 1: off); results §9
    belief_switch: float = 1.0
    # belief: fixed random map rows giving the chance level of the evidence; ours
    belief_sample: int = 64
    # belief: z-scores against the band's rows or the sample's; chosen: results §9
    belief_scale: Literal["band", "sample"] = "band"
    # belief: matched frames a challenger runs beside the track; ours
    belief_challenge: int = 10
    # belief: frames over which confidence regrows after the answer jumps off the track; §9.10
    belief_jump_ramp: int = 0
    # belief: jumps that start the ramp: "both" directions or only "back" (vehicles go forward)
    belief_jump_side: Literal["both", "back"] = "both"
    # belief: mean evidence over chance a challenger needs to win; results §9
    belief_challenge_evidence: float = 0.5
    # belief: per-frame probability of leaving the route; ours
    belief_off_enter: float = 0.01
    # belief: per-frame probability of coming back; ours
    belief_off_leave: float = 0.1
    # belief: per-frame chance of leaving a past-the-end state (None: none, off-route); §9.12
    belief_exit_leave: float | None = None
    # belief: confidence's chance level = the best N sample rows (0: all, as tracking); §9.12
    belief_null_top: int = 8
    # belief: that level read always, or from a lost track to the next seed; §9.12
    belief_null_gate: Literal["always", "lost"] = "lost"
    # belief: off-route probability that starts the sequence search; ours
    belief_lost_p: float = 0.5
    # belief: also search every this many matched frames (0 = when lost); §9
    belief_search_every: int = 0
    # belief: weight of one frame's evidence, exp(-beta z); chosen: results §9
    belief_beta: float = 0.7
    # belief: a stopped frame's evidence at speed 0, times beta (0 = hold the answer); §9
    belief_stop_weight: float = 1.0
    # belief: the k-th held frame in a row weighs belief_stop_weight * this ** k; results §9
    belief_stop_decay: float = 0.5
    # belief: spread of a seed in rows; ours
    belief_row_sd: float = 2.0
    # belief: spread of the starting speed around slope_prior; chosen: results §9
    belief_speed_sd: float = 0.5
    # factor on the map's T_stop / T_dead-slow for this query (§8.1); results §8.9
    motion_scale: float = 1.0
    # hold on the smoothed d and the own d ("both", ours) or the smoothed ("tube", §8.1)
    motion_rule: Literal["both", "tube"] = "both"
    # dead-slow frames repeat the previous answer (§8.1); results §8.9
    hold_dead_slow: bool = True
    # tube: width N, results the line is fitted through (source 6, table 3.2)
    tube_size: int = 6
    # tube: slowest slope of the line fit (§8.2, not published); results §8.9
    slope_min: float = 0.3
    # tube: fastest slope of the line fit; results §8.9
    slope_max: float = 3.0
    # tube: slope grid step; results §8.9
    slope_step: float = 0.05
    # the speed before any fit (tube) and of the belief's seed: the reference's (ours)
    slope_prior: float = 1.0
    # tube: search range ζ, rows either side of I_est (§8.3, not published); results §8.9
    zeta: int = 5
    # tube: widen ζ by the fit's prediction interval (ours); results §8.9
    adaptive_zeta: bool = True
    # tube: widest ζ; results §8.9
    zeta_max: int = 12
    # tube: prediction sds added to ζ; results §8.9
    zeta_kappa: float = 2.0
    # key-frame recognition (§7) on/off (fmpr_nokf: off)
    keyframes: bool = True
    # SS bounds on the APD, eq. 3.21 (source 70 / 120); results §8.9
    ss_lower: float = 70.0
    # upper SS bound (source 120)
    ss_upper: float = 120.0
    # SS bounds fixed (source) or per key frame (ours); results §8.9
    ss_bounds: Literal["fixed", "keyframe"] = "fixed"
    # eq. 3.22: SS above = recognized by stage 1 (not published); results §8.9
    t_matched: float = 0.9
    # eq. 3.22: SS below = not this key frame (not published); results §8.9
    t_unmatched: float = 0.5
    # MCL peak threshold (§7, not published); results §8.9
    peak_threshold: float = 0.55
    # tested frames a peak must stay the highest (§7, not published); results §8.9
    peak_lookahead: int = 3
    # test a key frame only this near the track (ours; None = always); §8.9
    keyframe_radius: int | None = 30
    # a key frame counts as missed this far behind the track (ours)
    keyframe_skip: int = 30
    # verify a confirmed peak before it moves the track (ours); results §8.9
    keyframe_verify: bool = True
    # rows around the key frame and the track the verification compares (ours)
    verify_radius: int = 10
    # rows from the key frame that count as its place (ours)
    verify_tolerance: int = 2
    # APD by which the key frame's place must win (ours)
    verify_margin: float = 0.0
    # query frames the verification compares (ours; 1 = the peak's)
    verify_frames: int = 1
    # reset to the key frame's row (§7) or the verification's best row (ours)
    keyframe_reset: Literal["keyframe", "refined"] = "refined"
    # tube: restart on a recognition (§7) or shift every point (ours)
    keyframe_tube: Literal["restart", "shift"] = "restart"
    # belief on a recognition: re-seed at its row (§7) or fuse it with the belief (ours); §9.12
    keyframe_belief: Literal["reseed", "fuse"] = "fuse"
    # belief, fuse: rows (sd) of the key frame's evidence on the belief's positions; §9.12
    keyframe_fuse_sd: float = 6.0
    # lost-track detection + whole-map sequence search (ours); results §8.9
    relocalize: bool = True
    # tube: matched frames of the lost-track test (ours); results §8.9
    lost_window: int = 10
    # tube: rows to the displaced lines of that test (ours)
    lost_offset: int = 40
    # tube: APD the track must beat them by (ours)
    lost_margin: float = 2.0
    # sequence search: query frames of a line (ours); results §8.9
    reloc_length: int = 10
    # sequence search: pooling of the lowres images (ours)
    reloc_pool: int = 4
    # sequence search: slowest line velocity (ours)
    reloc_v_min: float = 0.5
    # sequence search: fastest line velocity (ours)
    reloc_v_max: float = 2.0
    # sequence search: velocities between them (ours)
    reloc_velocities: int = 7
    # tube: z-score gain a far line needs to make the track jump (ours)
    reloc_margin: float = 0.5
    # matched frames between two searches (ours)
    reloc_cooldown: int = 10
    # Match.score: "belief" (a probability, ours), "similarity" or "ss" (eq. 3.21)
    score: Literal["similarity", "ss", "belief"] = "belief"
    # rows either side of the answer whose posterior mass is the belief score
    score_tolerance: int = 2
    # answers below it are "unknown" (localize default; belief score only); §9
    min_confidence: float = 0.7
    # candidates returned for Recall@K
    top_k: int = 10
    # Index of the sequence search's candidates: off, auto (ivfpq from index_threshold), flat, hnsw.
    index: Literal["off", "auto", "flat", "hnsw", "ivfpq"] = "auto"
    # References from which index=auto shortlists the sequence search's end rows; ours (issue 14).
    index_threshold: int = 100_000
    # The same for rows read on demand: unchanged (its windows cost more below 10^5, §15.3).
    index_threshold_on_demand: int = 100_000
    # Rows the index shortlists per history frame (each opens a window of the search); ours.
    index_shortlist: int = 16
    # keep per-frame records in FmprMatcher.trace (tubeloc map show, plots)
    trace: bool = False
    # per-frame kernels: numba (the [fast] extra), numpy, or auto (numba if it imports); §9.11
    kernels: Literal["auto", "numpy", "numba"] = "auto"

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
            belief_jump_ramp=0,
            lost_offset=1,
            lost_margin=0,
            reloc_length=2,
            reloc_pool=1,
            reloc_v_min=1e-6,
            reloc_velocities=1,
            reloc_margin=0,
            reloc_cooldown=0,
            top_k=1,
            belief_band=1,
            belief_reach=0,
            belief_refine=0,
            belief_refine_reach=0,
            belief_sample=1,
            belief_challenge=1,
            belief_search_every=0,
            belief_reversion_ramp=0,
            belief_moving_floor=0,
            belief_moving_factor=0,
            belief_v_min=0,
            belief_v_step=1e-3,
            belief_drift=1e-6,
            belief_cruise_drift=0,
            belief_hub=0,
            belief_hub_gap=0,
            belief_hub_min=1,
            belief_cruise_switch=0,
            belief_mixing=0,
            belief_beta=0,
            belief_stop_weight=0,
            belief_stop_decay=0,
            belief_row_sd=1e-3,
            belief_speed_sd=1e-3,
            score_tolerance=0,
        )
        if self.kernels not in ("auto", "numpy", "numba"):
            raise ValueError(f"kernels must be auto, numpy or numba, got {self.kernels!r}")
        if self.belief_refine_speed not in ("typical", "belief"):
            raise ValueError(
                "belief_refine_speed must be 'typical' or 'belief', "
                f"got {self.belief_refine_speed!r}"
            )
        if self.belief_hub_side not in ("both", "lookalike"):
            raise ValueError(
                f"belief_hub_side must be 'both' or 'lookalike', got {self.belief_hub_side!r}"
            )
        if self.belief_hub_rows not in ("both", "behind"):
            raise ValueError(
                f"belief_hub_rows must be 'both' or 'behind', got {self.belief_hub_rows!r}"
            )
        if self.belief_cruise_switch > 1:
            raise ValueError(f"belief_cruise_switch must be <= 1, got {self.belief_cruise_switch}")
        if self.belief_exit_leave is not None and not 0.0 <= self.belief_exit_leave <= 1.0:
            raise ValueError(f"belief_exit_leave must be in [0, 1], got {self.belief_exit_leave}")
        if self.belief_null_top < 0:
            raise ValueError(f"belief_null_top must be >= 0, got {self.belief_null_top}")
        if not self.keyframe_fuse_sd > 0:
            raise ValueError(f"keyframe_fuse_sd must be > 0, got {self.keyframe_fuse_sd}")
        if self.belief_stop_decay > 1:
            raise ValueError(f"belief_stop_decay must be <= 1, got {self.belief_stop_decay}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(f"min_confidence must be in [0, 1], got {self.min_confidence}")
        if not self.belief_v_min < self.belief_v_max or self.belief_mixing > 1:
            raise ValueError("need belief_v_min < belief_v_max and belief_mixing <= 1")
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
    def belief_velocities(self) -> np.ndarray:
        """``(n,) float64`` the speed grid of the belief tracker."""
        n = math.floor((self.belief_v_max - self.belief_v_min) / self.belief_v_step + 1e-9) + 1
        return self.belief_v_min + self.belief_v_step * np.arange(n)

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
