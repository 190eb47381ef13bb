"""FMPR online: tube-of-frames tracking with two-stage key-frame recognition (``fmpr.md`` §7–§8).

One module per part: :mod:`.config` (the settings), :mod:`.motion` (§8.1), :mod:`.tube`
(§8.2–§8.4), :mod:`.keyframes` (§7), :mod:`.relocalize` (our lost-track test and sequence
search) and :mod:`.matcher` (:class:`FmprMatcher`, its route and journey state).

Source: the MPhil thesis behind ``fmpr.md`` and its IEEE T-ITS 2020 paper "Fast Monocular Visual
Place Recognition for Non-Uniform Vehicle Speed and Varying Lighting Environment". The route map
comes from FMPR's offline learning (:func:`tubeloc.route.fmpr.build_fmpr_map`; the contract is
:class:`tubeloc.route.fmpr.model.FmprModel`): reference frames of normal motion only (rows of the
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

* *Lost track and re-localization* (``relocalize``): the track counts as lost when, over the last
  ``lost_window`` matched frames, the query is on average hardly closer (by less than
  ``lost_margin`` APD) to the rows around ``I_est`` than to the rows around ``I_est ± lost_offset``:
  a tracked line that explains the query no better than displaced copies of itself (the best of 3
  rows on each side: the same selection bias, unlike the window's minimum over 2ζ + 1 rows, which
  looks good even when lost; six extra references per frame). Then a low-resolution *sequence*
  search over the whole map runs (:func:`tubeloc.match.sequence.sequence_scores`: the last
  ``reloc_length`` query descriptors pooled ``reloc_pool`` x ``reloc_pool``, distances to every
  pooled reference, SeqSLAM's local contrast enhancement per column, straight lines at a few
  velocities). The track jumps (state ``relocalized``) when the best line ends more than ``zeta``
  rows from the current position and beats the line through the current position by ``reloc_margin``
  (mean enhanced difference); otherwise tracking goes on. The search is O(n_ref) but runs only when
  lost (at most once per ``reloc_cooldown`` matched frames), so the normal cost per frame stays flat
  in the map size. ``start_index = None`` (unknown start) answers the first frames from this search
  (state ``lost``) and starts tracking from its line.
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

from tubeloc.match.fmpr.config import FmprConfig, FmprNoKfConfig
from tubeloc.match.fmpr.keyframes import (
    PeakDetector,
    keyframe_decision,
    patch_confidence,
    shift_weights,
    similarity_score,
    verify_keyframe,
)
from tubeloc.match.fmpr.matcher import FmprMatcher, FmprNoKfMatcher
from tubeloc.match.fmpr.tube import TubeFit, adaptive_zeta, apd_rows, combine, fit_tube
from tubeloc.match.sequence import sequence_scores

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
