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
    # How the position is tracked (our addition, issue 11): "belief" = the tube as a Bayes filter
    # over (speed, row) on a band of rows (tubeloc.match.fmpr.belief: the evidence of every
    # matched frame carried forward); "tube" = the source's line fit + search window (§8.2-8.4).
    tracker: Literal["tube", "belief"] = "belief"
    # belief: rows kept either side of the band's centre (the band follows the mass).
    belief_band: int = 40
    # belief: the speed grid, reference rows per matched query frame (v_min .. v_max by v_step).
    belief_v_min: float = 0.1
    belief_v_max: float = 5.0
    belief_v_step: float = 0.1
    # belief: speed change per matched frame (Gaussian sd, rows/frame) and the share of the
    # speed mass spread over the whole grid each frame (sudden speed changes).
    belief_drift: float = 0.1
    belief_mixing: float = 0.001
    # belief: a heavy tail of the speed change: this share of the mass changes speed with sd
    # belief_tail_drift (occasional accelerations and braking).
    belief_tail: float = 0.05
    belief_tail_drift: float = 0.3
    # belief: share of the way each speed reverts per matched frame towards the journey's
    # typical speed (an exponential average of the mean speed with weight belief_typical per
    # frame, starting at slope_prior): under weak evidence the speed stays the journey's own
    # instead of wandering (0 = a plain random walk).
    belief_reversion: float = 0.05
    belief_typical: float = 0.02
    # belief: frames the starting typical speed (slope_prior) weighs in the running mean of
    # the speed (a few: the journey's own speed is learned in its first seconds).
    belief_typical_prior: float = 5.0
    # belief: the reversion grows from 0 to belief_reversion over this many matched frames
    # (the speed is learned freely at the start of a journey, then held).
    belief_reversion_ramp: int = 0
    # belief: mass that moves past the route's last row leaves the map ("off": it becomes
    # off-route probability, so a drive that goes on beyond the map is told "unknown") or stays
    # on the last row ("wall", as the source's tube clips rows).
    belief_end: Literal["off", "wall"] = "off"
    # belief: answer hysteresis — keep to the best row within belief_reach rows of the
    # previous answer moved at the mean speed unless the best row anywhere holds
    # belief_switch times more mass (<= 1: the plain most likely row).
    belief_reach: int = 8
    belief_switch: float = 1.0
    # belief: map rows (a fixed random sample) whose APDs give each frame's z-score scale and
    # the chance level of the evidence.
    belief_sample: int = 64
    # belief: the z-scores of a frame's APDs against the median and MAD of the band rows
    # ("band") or of the sample rows ("sample").
    belief_scale: Literal["band", "sample"] = "band"
    # belief: matched frames a challenger (seeded by the sequence search of a lost track) runs
    # beside the track before the better one stays.
    belief_challenge: int = 10
    # belief: the off-route state (beyond the map's ends, or lost): per matched frame the
    # probability to leave the route and to come back; its likelihood is the chance level.
    belief_off_enter: float = 0.01
    belief_off_leave: float = 0.1
    # belief: the track counts as lost (-> the sequence search seeds a challenger) when the
    # off-route probability exceeds this.
    belief_lost_p: float = 0.5
    # belief: also run the whole-map sequence search every this many matched frames (0 = only
    # when lost), so a confidently wrong track meets a challenger.
    belief_search_every: int = 0
    # belief: weight of one frame's evidence (temperature of exp(-beta z); < 1 because
    # consecutive frames are not independent).
    belief_beta: float = 0.7
    # belief: spread of the seeds (rows) and of the initial speed around slope_prior.
    belief_row_sd: float = 2.0
    belief_speed_sd: float = 0.5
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
    score: Literal["similarity", "ss", "belief"] = "belief"
    # belief score: rows either side of the answer whose posterior mass is the confidence.
    score_tolerance: int = 2
    # Answers below this confidence are reported "unknown" (tubeloc localize's default
    # --min-confidence; only with score = "belief", a probability).
    min_confidence: float = 0.5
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
            belief_band=1,
            belief_reach=0,
            belief_sample=1,
            belief_challenge=1,
            belief_search_every=0,
            belief_reversion_ramp=0,
            belief_v_min=0,
            belief_v_step=1e-3,
            belief_drift=1e-6,
            belief_mixing=0,
            belief_beta=0,
            belief_row_sd=1e-3,
            belief_speed_sd=1e-3,
            score_tolerance=0,
        )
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
