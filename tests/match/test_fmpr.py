"""FMPR online matcher (fmpr.md §7–§8): every equation, the tracker's laws, bad input.

Route maps are made by hand here (an :class:`FmprModel` with key frames and patches cut with
``patch_vector`` / ``patch_shifts`` from synthetic frames), at a small working size so that the
whole file runs in seconds; ``test_fmpr_build.py``-style integration with the real offline
builder is in ``test_fmpr_integration.py``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import logging
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tubeloc.match.fmpr as fmpr
from tubeloc.config import config_to_dict
from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import l1_distances
from tubeloc.describe.lowres import RegionSpec, region_descriptors, shift_grid
from tubeloc.errors import ConfigError, DataError
from tubeloc.match import MATCHERS, create_matcher
from tubeloc.route.fmpr.model import (
    FmprModel,
    KeyFrameModel,
    Patch,
    patch_shifts,
    patch_vector,
    tube_smooth,
)
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

SIZE = (160, 128)  # working size of the hand-made maps (w, h): 5 x 4 HOG blocks
LOWRES = {"working_size": SIZE, "border": 5, "out_size": (32, 24)}
MOTION = RegionSpec(72, 32, 32, 96, 8, 24)  # 96 x 32 in front, reduced 4x
MOTION_SHIFT = (2, 2)  # ±2 px in steps of 2
WINDOW = 3  # motion tube window


# ---- hand-made FMPR maps -----------------------------------------------------------------------


def textures(n: int, seed: int) -> np.ndarray:
    """``(n, h, w) uint8`` independent smooth random frames (every frame a distinct place)."""
    rng = np.random.default_rng(seed)
    w, h = SIZE
    out = np.empty((n, h, w), np.uint8)
    for i in range(n):
        noise = rng.uniform(0, 255, (h, w)).astype(np.float32)
        smooth = cv2.GaussianBlur(noise, (0, 0), 2.0)
        out[i] = cv2.normalize(smooth, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return out


def motion_d(frames: np.ndarray) -> np.ndarray:
    """``d_i`` as the offline builder computes it (§2), for the hand-made params."""
    shifts = shift_grid(*MOTION_SHIFT)
    d = [math.nan]
    prev = region_descriptors(frames[0], MOTION, shifts)[len(shifts) // 2][None]
    for f in frames[1:]:
        cur = region_descriptors(f, MOTION, shifts)
        d.append(float(l1_distances(cur, prev).min()))
        prev = cur[len(shifts) // 2][None]
    return np.asarray(d, np.float32)


def keyframe(frames: np.ndarray, row: int, kf_id: int, boxes: list[tuple]) -> KeyFrameModel:
    """A key frame at ``row`` with patches of the given block rectangles (r0, c0, r1, c1)."""
    shifts = patch_shifts()
    patches = []
    for i, box in enumerate(boxes):
        bbox_px = tuple(32 * v for v in box)
        shifted = np.stack([patch_vector(frames[row], bbox_px, tuple(s)) for s in shifts])
        blocks = np.array([[r, c] for r in range(box[0], box[2]) for c in range(box[1], box[3])])
        patches.append(Patch(i, box, blocks, 1.0, shifted))
    return KeyFrameModel(kf_id, row, row, 50.0, 0.1, patches)


def make_map(
    frames: np.ndarray, keyframes: list[KeyFrameModel] | None = None, **params: object
) -> RouteMap:
    """A route map of reference frames ``frames`` (all of normal motion) with an FMPR model."""
    desc = DESCRIPTORS.create("lowres", **LOWRES)
    n = len(frames)
    data = desc.describe_batch(frames)
    d = motion_d(frames)
    median = float(np.nanmedian(d))
    all_params = {
        "t_stop": 0.3 * median,
        "t_dead_slow": 0.6 * median,
        "t_tunnel": 15.0,
        "working_size": list(SIZE),
        "frame_size": list(SIZE),  # the reference traversal's frames (optional)
        "descriptor_key": desc.key,
        "motion_max_shift": MOTION_SHIFT[0],
        "motion_shift_step": MOTION_SHIFT[1],
        "motion_window": WINDOW,
        "motion_region": config_to_dict(MOTION),
        **params,
    }
    model = FmprModel(
        params=all_params,
        motion_d=d,
        motion_d_tube=tube_smooth(d, WINDOW, causal=False),
        mean_intensity=frames.reshape(n, -1).mean(axis=1).astype(np.float32),
        d_ref=d,
        accumulated_apd=np.nancumsum(d).astype(np.float32),
        candidates=np.zeros(0, np.int64),
        candidate_theta=np.zeros(0, np.float32),
        keyframes=keyframes or [],
    )
    table = FrameTable(np.arange(n), [""] * n, *[np.full(n, np.nan)] * 3, ["normal"] * n)
    route = RouteMap(table)
    route.add_descriptors(
        DescriptorSet(desc.key, desc.name, config_to_dict(desc.config), "l1", data, np.arange(n))
    )
    model.save_into(route)
    return route


def matcher(name: str = "fmpr", **settings: object) -> fmpr.FmprMatcher:
    return create_matcher(name, {"lowres": LOWRES, name: settings})


def run(m: fmpr.FmprMatcher, route: RouteMap, frames: np.ndarray) -> list:
    m.reset(route)
    return [m.step(f) for f in frames]


def reported(matches: list) -> np.ndarray:
    return np.array([a.ref_index for a in matches])


@pytest.fixture(scope="module")
def refs() -> np.ndarray:
    return textures(60, seed=1)


@pytest.fixture(scope="module")
def route(refs: np.ndarray) -> RouteMap:
    return make_map(refs)


# ---- equations 3.19–3.24, SS, decision, line fit, peaks -----------------------------------------


def test_similarity_score_eq_3_21() -> None:
    ss = fmpr.similarity_score
    assert ss(0.0) == ss(70.0) == 1.0  # apd <= lower
    assert ss(95.0) == pytest.approx(0.5)  # linear in between
    assert ss(120.0) == 0.0 and ss(200.0) == 0.0  # at and above upper
    values = [ss(a) for a in np.linspace(0, 150, 61)]
    assert all(a >= b for a, b in itertools.pairwise(values))  # falls as apd grows
    assert ss(15.0, lower=10.0, upper=20.0) == pytest.approx(0.5)


def test_keyframe_decision_eq_3_22() -> None:
    decide = fmpr.keyframe_decision
    assert decide(0.95, 0.9, 0.5) == "matched"
    assert decide(0.9, 0.9, 0.5) == "patches"  # strict: SS must exceed T_matched
    assert decide(0.5, 0.9, 0.5) == "patches"
    assert decide(0.49, 0.9, 0.5) == "unmatched"


def test_shift_weights_eq_3_19() -> None:
    shifts = patch_shifts()  # ±24 px step 4: d_max = 24 √2 (the corner)
    w = fmpr.shift_weights(shifts)
    assert w.shape == (169,)
    assert w[84] == 1.0  # zero shift
    corners = np.all(np.abs(shifts) == 24, axis=1)
    assert np.allclose(w[corners], 0.0)
    straight = np.flatnonzero((shifts[:, 0] == 24) & (shifts[:, 1] == 0))[0]
    assert w[straight] == pytest.approx(1 - 1 / math.sqrt(2))


def test_patch_confidence_eq_3_17_to_3_20() -> None:
    shifts = np.array([[0, 0], [0, 4], [4, 4]])
    weights = fmpr.shift_weights(shifts)  # 1, 1 - 4/(4√2), 0
    e = np.eye(3, dtype=np.float32)
    versions_a = e  # version j is the unit vector e_j
    query_a = np.array([0.6, 0.8, 0.0], np.float32)  # best: version 1 (cos 0.8)
    versions_b = e
    query_b = np.array([1.0, 0.0, 0.0], np.float32)  # best: version 0 (cos 1)
    wcl, best, c = fmpr.patch_confidence([query_a, query_b], [versions_a, versions_b], weights)
    assert best.tolist() == [1, 0] and c.tolist() == pytest.approx([0.8, 1.0])
    assert wcl == pytest.approx((0.8 * (1 - 1 / math.sqrt(2)) + 1.0 * 1.0) / 2)
    assert fmpr.patch_confidence([], [], weights)[0] == 0.0


def test_combine_eq_3_23_3_24() -> None:
    # W_est = apd_calc / (sum) = 0.25, W_calc = 0.75: 0.25 * 10 + 0.75 * 14 = 13
    assert fmpr.combine(10, 14, 30.0, 10.0) == 13
    assert fmpr.combine(10, 14, 10.0, 30.0) == 11  # the closer one (I_est) weighs more
    assert fmpr.combine(10, 14, 20.0, 0.0) == 14  # an exact match wins outright
    assert fmpr.combine(10, 13, 0.0, 0.0) == 12  # both exact: midpoint 11.5, halves up
    assert fmpr.combine(7, 7, 5.0, 9.0) == 7


def test_fit_tube_known_lines() -> None:
    slopes = np.arange(0, 3.0001, 0.5)
    x = np.arange(6, dtype=float)
    fit = fmpr.fit_tube(x, 3 + 1.5 * x, slopes)
    assert (fit.slope, fit.intercept, fit.sse) == pytest.approx((1.5, 3.0, 0.0))
    assert fit.at(10) == pytest.approx(18.0)
    fit = fmpr.fit_tube(x, 1.3 * x, slopes)  # LS slope 1.3 -> nearest grid slope 1.5
    assert fit.slope == 1.5
    assert fmpr.fit_tube(x, 9.0 * x, slopes).slope == 3.0  # clipped to the set
    assert fmpr.fit_tube(np.array([4.0]), np.array([7.0]), slopes).intercept == 7.0


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-50, 50, allow_nan=False), min_size=2, max_size=12),
    st.floats(0.01, 1.0),
)
def test_fit_tube_equals_a_scan_of_the_slope_set(ys: list[float], step: float) -> None:
    x = np.arange(len(ys), dtype=float)
    y = np.asarray(ys)
    slopes = -1.0 + step * np.arange(int(4.0 / step) + 1)
    fit = fmpr.fit_tube(x, y, slopes)
    sse = [float(((y - s * x) - (y - s * x).mean()) @ ((y - s * x) - (y - s * x).mean()))
           for s in slopes]  # fmt: skip
    assert fit.sse == pytest.approx(min(sse), abs=1e-6, rel=1e-6)
    best = slopes[int(np.argmin(np.round(sse, 6)))]  # the first of (numerically) equal SSEs
    assert fit.slope == pytest.approx(best) or sse[list(slopes).index(fit.slope)] == (
        pytest.approx(min(sse), abs=1e-6)
    )


def test_adaptive_zeta() -> None:
    slopes = np.arange(0, 3.0001, 0.05)
    x = np.arange(6, dtype=float)
    exact = fmpr.fit_tube(x, 2 * x, slopes)
    assert fmpr.adaptive_zeta(exact, 6, 5, 15, 2.0) == 5  # no residual: the base range
    noisy = fmpr.fit_tube(x, 2 * x + np.array([0, 3, -3, 3, -3, 0]), slopes)
    wide = fmpr.adaptive_zeta(noisy, 6, 5, 50, 2.0)
    s = math.sqrt(noisy.sse / 4) * math.sqrt(1 + 1 / 6 + (6 - 2.5) ** 2 / noisy.sxx)
    assert wide == 5 + math.ceil(2.0 * s)
    assert fmpr.adaptive_zeta(noisy, 6, 5, 8, 2.0) == 8  # capped
    two = fmpr.fit_tube(x[:2], x[:2], slopes)
    assert fmpr.adaptive_zeta(two, 2, 5, 15, 2.0) == 15  # < 3 points: the widest


def feed(detector: fmpr.PeakDetector, values: list[float]) -> list[tuple[int, tuple]]:
    return [(i, p) for i, v in enumerate(values) if (p := detector.update(v, i, 100 + i))]


def test_peak_detector_reports_the_global_peak_after_the_lookahead() -> None:
    # a first local maximum (0.7 at 2) is superseded by 0.9 at 4 within the look-ahead
    hits = feed(fmpr.PeakDetector(0.5, 2), [0.2, 0.6, 0.7, 0.65, 0.9, 0.8, 0.5, 0.4])
    assert hits[0] == (6, (0.9, 4, 104))
    # below the threshold nothing is ever reported
    assert feed(fmpr.PeakDetector(0.95, 2), [0.2, 0.6, 0.9, 0.1, 0.1]) == []
    # look-ahead 0: the first value above the threshold
    assert feed(fmpr.PeakDetector(0.5, 0), [0.2, 0.6, 0.9])[0] == (1, (0.6, 1, 101))


def test_peak_detector_reports_the_middle_of_a_plateau() -> None:
    hits = feed(fmpr.PeakDetector(0.5, 2), [0.3, 1.0, 1.0, 1.0, 1.0, 0.4, 0.4, 0.4])
    assert hits[0] == (6, (1.0, 2, 102))  # plateau 1..4 -> 2 (halves down)


def test_peak_detector_breaks_ties_by_similarity() -> None:
    """On a plateau of MCL = SS = 1 the frame closest to the key frame (tie-break -APD) wins."""
    detector = fmpr.PeakDetector(0.5, 2)
    values = [(0.3, -90.0), (1.0, -50.0), (1.0, -40.0), (1.0, -20.0), (1.0, -45.0), (0.4, -80.0),
              (0.4, -80.0)]  # fmt: skip
    hits = [p for i, (v, t) in enumerate(values) if (p := detector.update(v, i, i, t))]
    assert hits[0] == (1.0, 3, 3)


def test_apd_rows_equals_descriptor_distances(rng) -> None:
    q = rng.integers(0, 256, (9, 300), dtype=np.uint8)
    r = rng.integers(0, 256, (17, 300), dtype=np.uint8)
    assert np.array_equal(fmpr.apd_rows(q, r), l1_distances(q, r).min(axis=0))
    assert np.array_equal(fmpr.apd_rows(q[:1], r), l1_distances(q[:1], r)[0])
    assert fmpr.apd_rows(q, r[:0]).shape == (0,)


def test_sequence_scores_find_the_sequence(rng) -> None:
    refs = rng.integers(0, 256, (80, 48), dtype=np.uint8)
    noise = rng.integers(-20, 21, (10, 48))
    queries = np.clip(refs[30:50:2].astype(int) + noise, 0, 255).astype(np.uint8)  # speed 2
    scores, line, offsets = fmpr.sequence_scores(queries, refs, np.array([1.0, 2.0]))
    best = int(np.argmin(scores))
    assert best == 48
    assert offsets[line[best]].tolist() == list(range(-18, 1, 2))  # the speed-2 line


# ---- the tracker -------------------------------------------------------------------------------


def test_registered_with_builder_and_frame_use() -> None:
    assert {"fmpr", "fmpr_nokf"} <= set(MATCHERS.names())
    m, nokf = matcher(), matcher("fmpr_nokf")
    assert m.config.keyframes and not nokf.config.keyframes
    assert isinstance(nokf.config, fmpr.FmprNoKfConfig)
    assert m.builder == nokf.builder == "fmpr" and m.uses_frame and nokf.uses_frame
    assert m.descriptor.key != DESCRIPTORS.create("lowres").key  # the test settings


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.floats(0.5, 2.0))
def test_identical_query_is_tracked_exactly_at_any_speed(
    refs: np.ndarray, route: RouteMap, speed: float
) -> None:
    truth = np.floor(np.arange(int(len(refs) / speed)) * speed).astype(int)
    truth = truth[truth < len(refs)]
    out = run(matcher(), route, refs[truth])
    assert np.array_equal(reported(out), truth)
    held = [a.state for a in out if a.state in ("stopped", "dead_slow")]
    repeats = int(np.sum(np.diff(truth) == 0))
    assert len(held) <= repeats  # only exact repeats may be held


def test_exact_repeats_are_held_as_stops(refs: np.ndarray, route: RouteMap) -> None:
    truth = np.r_[np.arange(20), np.full(15, 19), np.arange(20, 40)]
    out = run(matcher(), route, refs[truth])
    assert np.array_equal(reported(out), truth)
    states = [a.state for a in out]
    assert all(s in ("stopped", "dead_slow") for s in states[22:35])  # inside the stop
    assert states[0] == "start" and states[-1] == "tracking"
    held = out[25]
    last = next(a for a in reversed(out[:25]) if a.state not in ("stopped", "dead_slow"))
    assert held.ref_index == last.ref_index  # the place where it stands
    # without the stop evidence the held answer is the last one, score and all
    plain = run(matcher(belief_stop_weight=0.0), route, refs[truth])
    last = next(a for a in reversed(plain[:25]) if a.state not in ("stopped", "dead_slow"))
    assert (plain[25].ref_index, plain[25].score) == (last.ref_index, last.score)


def test_stop_evidence_places_a_vehicle_where_it_stands(refs: np.ndarray, route: RouteMap) -> None:
    """A belief that runs a few rows ahead when the vehicle stops (as after hard braking
    under weak evidence; simulated by moving the belief 4 rows ahead on the last moving
    frame): held as is, the answer stays ahead for the whole stop; with the stop's evidence
    (the default) it is the place where the vehicle stands, after the stop's first frames."""
    truth = np.r_[np.arange(0, 30), np.full(20, 29)]

    def journey(**settings: object) -> list:
        m = matcher(keyframes=False, **settings)
        m.reset(route)
        out, moved = [], False
        for f in refs[truth]:
            out.append(m.step(f))
            if out[-1].state == "stopped" and not moved:  # the stop has begun
                moved = True
                m._journey.belief.reseed_row(33.0, 1.0)  # 4 rows ahead of the truth
                m._journey.last = dataclasses.replace(m._journey.last, ref_index=33)
        first = next(i for i, a in enumerate(out) if a.state == "stopped")
        assert all(a.state == "stopped" for a in out[first:])
        return out[first + 1 :]

    held, refined = journey(belief_stop_weight=0.0), journey()
    stop = slice(2, None)
    assert all(a.ref_index == 33 for a in held[stop])  # the previous answer, repeated
    assert all(a.ref_index == 29 for a in refined[stop])
    with pytest.raises(ValueError, match="belief_stop_decay"):
        matcher(belief_stop_decay=1.5)


@pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba (the [fast] extra) is not installed"
)
@pytest.mark.parametrize("name", ["fmpr", "fmpr_nokf"])
def test_kernel_sets_give_the_same_matches(refs: np.ndarray, route: RouteMap, name: str) -> None:
    """fmpr.kernels numpy and numba: every field of every match the same, bit for bit, on a
    journey with varying speed, a stop, noise and frames past the map's end (off-route)."""
    rng = np.random.default_rng(5)
    order = np.r_[np.arange(0, 20), np.full(6, 19), np.arange(20, 59, 2)].astype(int)
    frames = [np.clip(refs[i] + rng.normal(0, 6, refs[i].shape), 0, 255).astype(np.uint8)
              for i in order] + list(textures(15, seed=9))  # fmt: skip
    runs = {k: run(matcher(name, kernels=k), route, frames) for k in ("numpy", "numba")}
    for a, b in zip(runs["numpy"], runs["numba"], strict=True):
        assert (a.ref_index, a.state, a.query_index) == (b.ref_index, b.state, b.query_index)
        assert np.array_equal(a.candidates, b.candidates) and a.extra == b.extra
        assert np.float64(a.score).tobytes() == np.float64(b.score).tobytes()
        assert np.float64(a.distance).tobytes() == np.float64(b.distance).tobytes()
    assert {m.state for m in runs["numba"]} >= {"tracking", "stopped"}


def test_spec_motion_rule_stalls_on_repeats_that_ours_holds(refs: np.ndarray) -> None:
    """Half speed with repeated frames: the smoothed d of every frame is ~half the normal d,
    dead-slow under the spec's rule, so nothing is ever matched again; ours matches the frames
    that moved."""
    route = make_map(refs, t_dead_slow=0.75 * float(np.nanmedian(motion_d(refs))))
    truth = np.repeat(np.arange(30), 2)
    ours = reported(run(matcher(), route, refs[truth]))
    spec = reported(run(matcher(motion_rule="tube"), route, refs[truth]))
    assert np.array_equal(ours, truth)
    assert np.mean(spec == truth) < 0.5


@pytest.mark.parametrize("shifts", ["all", "horizontal", "zero"])
def test_step_equals_step_described(refs: np.ndarray, route: RouteMap, shifts: str) -> None:
    """step() describes only the shifts it searches; the harness passes describe_query's
    output to step_described, whose rows of those shifts give the same answers."""
    frames = refs[np.r_[np.arange(0, 30), np.full(4, 29), np.arange(31, 50, 2)]]
    a, b = matcher(search_shifts=shifts), matcher(search_shifts=shifts)
    got_a = run(a, route, frames)
    b.reset(route)
    got_b = [b.step_described(b.descriptor.describe_query(f), f) for f in frames]
    assert [(m.ref_index, m.score, m.state) for m in got_a] == [
        (m.ref_index, m.score, m.state) for m in got_b
    ]
    with pytest.raises(ValueError, match="shifts"):
        b.step_described(b.descriptor.describe_query(frames[0])[:2], frames[0])


def test_dark_frames_are_tunnel_frames(refs: np.ndarray, route: RouteMap) -> None:
    frames = refs[np.arange(30)].copy()
    frames[12:18] = (frames[12:18] // 20).astype(np.uint8)  # mean luma < 15 (t_tunnel)
    out = run(matcher(), route, frames)
    assert [a.state for a in out[12:18]] == ["tunnel"] * 6
    assert all(a.ref_index == out[11].ref_index for a in out[12:18])  # held
    assert reported(out)[20:].tolist() == list(range(20, 30))


def test_route_end_is_a_wall(refs: np.ndarray, route: RouteMap) -> None:
    truth = np.r_[np.arange(45, 60), np.arange(20)]  # runs past the end, then elsewhere
    m = matcher(relocalize=False, start_index=45)
    out = reported(run(m, route, refs[truth]))
    assert out.max() == 59 and np.array_equal(out[:15], truth[:15])
    assert (out >= 0).all() and (out < 60).all()  # always an answer inside the map


def test_start_with_one_point_uses_the_slope_prior(refs: np.ndarray, route: RouteMap) -> None:
    m = matcher(trace=True, adaptive_zeta=False, zeta=1, slope_prior=2.0, relocalize=False)
    out = run(m, route, refs[[0, 2, 4, 6]])
    assert reported(out).tolist() == [0, 2, 4, 6]
    assert [t["i_est"] for t in m.trace] == [0, 2, 4, 6]  # prior 2, then fitted slope 2


def drift_query(refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames 10..24 mislead the tracker (the scene races ahead 3 rows a frame), then the
    journey goes on where it really is: a drift no search window of 3 rows can undo."""
    truth = np.r_[np.arange(10), np.arange(10, 25), np.arange(25, 60)]
    shown = truth.copy()
    shown[10:25] = np.minimum(10 + 3 * np.arange(15), 59)
    return truth, shown


def test_keyframe_recognition_resets_drift(refs: np.ndarray) -> None:
    kf = keyframe(refs, 35, 0, [(1, 1, 2, 3), (2, 2, 3, 4)])
    route = make_map(refs, [kf])
    truth, shown = drift_query(refs)
    common = dict(tracker="tube", adaptive_zeta=False, zeta=3, relocalize=False,
                  keyframe_radius=None, keyframe_skip=100, ss_lower=10.0, ss_upper=60.0,
                  peak_lookahead=1, trace=True)  # fmt: skip
    with_kf = matcher(**common)
    got = reported(run(with_kf, route, refs[shown]))
    without = reported(run(matcher("fmpr_nokf", **common), route, refs[shown]))
    after = slice(37, 60)
    assert np.array_equal(got[after], truth[after])
    # without key frames the track waits at the route's end until the journey catches up
    assert np.mean(without[37:50] == truth[37:50]) < 0.2
    states = [t["state"] for t in with_kf.trace]
    assert states[36] == "keyframe:0"  # peak at query 35, confirmed one frame later
    assert with_kf.trace[35]["keyframes"][0]["ss"] == 1.0


def test_keyframe_stage_two_uses_the_patches(refs: np.ndarray) -> None:
    kf = keyframe(refs, 30, 0, [(1, 1, 2, 3)])
    route = make_map(refs, [kf])
    # SS in the middle band everywhere: only stage 2 (MCL = WCL * SS) can recognize
    m = matcher(trace=True, ss_lower=0.0, ss_upper=255.0, t_matched=1.0, t_unmatched=0.0,
                peak_threshold=0.9, keyframe_radius=None, relocalize=False)  # fmt: skip
    run(m, route, refs[:45])
    records = {t["query"]: t["keyframes"].get(0) for t in m.trace}
    assert records[30]["stage"] == "patches" and records[30]["wcl"] == pytest.approx(1.0)
    mcl = [records[q]["mcl"] for q in range(20, 31)]
    assert int(np.argmax(mcl)) == 10  # the key frame itself has the highest MCL
    assert any(t["state"] == "keyframe:0" for t in m.trace)


def test_fixed_ss_bounds_saturate_below_their_scale(refs: np.ndarray) -> None:
    """A known limit (see FmprConfig.ss_lower): the textures' APDs lie below the source's 70,
    SS is 1 for unrelated frames and stage 1 alone 'recognizes' the key frame at once (the
    source, without our verification); the verification rejects that early peak; bounds on the
    data's scale recognize it where it is."""
    route = make_map(refs, [keyframe(refs, 20, 0, [(1, 1, 2, 2)])])
    source = matcher(tracker="tube", trace=True, relocalize=False, keyframe_verify=False,
                     keyframe_reset="keyframe")  # fmt: skip
    out = run(source, route, refs[:30])
    assert source.trace[0]["keyframes"][0]["ss"] == 1.0
    assert [t["state"] for t in source.trace].index("keyframe:0") < 10  # early: wrong
    assert not np.array_equal(reported(out), np.arange(30))  # and the track jumps to row 20
    verified = matcher(tracker="tube", trace=True, relocalize=False)
    out = run(verified, route, refs[:30])
    checked = [t["keyframes"][0] for t in verified.trace if "verified" in t["keyframes"].get(0, {})]
    assert checked and not checked[0]["verified"]
    assert "keyframe:0" not in [t["state"] for t in verified.trace[:20]]
    assert np.array_equal(reported(out), np.arange(30))
    scaled = matcher(tracker="tube", trace=True, relocalize=False, ss_lower=10.0, ss_upper=60.0)
    out = run(scaled, route, refs[:30])
    assert [t["state"] for t in scaled.trace].index("keyframe:0") == 23  # peak 20, +3 frames
    assert np.array_equal(reported(out), np.arange(30))


def test_keyframe_ss_bounds_come_from_the_route(refs: np.ndarray) -> None:
    """ss_bounds = "keyframe": each key frame's own apd_near / apd_far replace 70 / 120."""
    kf = keyframe(refs, 20, 0, [(1, 1, 2, 2)])
    kf.apd_near, kf.apd_far = 10.0, 60.0
    route = make_map(refs, [kf])
    m = matcher(trace=True, relocalize=False, ss_bounds="keyframe")
    run(m, route, refs[:30])
    assert [t["state"] for t in m.trace].index("keyframe:0") == 23  # as with 10 / 60 fixed
    apd = m.trace[0]["keyframes"][0]
    assert apd["ss"] < 1.0
    kf.apd_near = kf.apd_far = math.nan  # unknown: the fixed bounds again
    m = matcher(trace=True, relocalize=False, ss_bounds="keyframe")
    run(m, make_map(refs, [kf]), refs[:5])
    assert m.trace[0]["keyframes"][0]["ss"] == 1.0


def test_verify_keyframe_known_answers() -> None:
    apd = np.array([50.0, 40.0, 20.0, 25.0, 45.0, 30.0])  # rows 10..15
    ok, row, gap = fmpr.verify_keyframe(apd, 10, keyframe_row=12, tolerance=1, margin=0.0)
    assert (ok, row, gap) == (True, 12, 10.0)  # best 20 at 12; best outside 11..13: 30
    assert not fmpr.verify_keyframe(apd, 10, 12, 1, margin=15.0)[0]  # gap 10 < 15
    ok, row, _ = fmpr.verify_keyframe(apd, 10, keyframe_row=14, tolerance=0, margin=0.0)
    assert (ok, row) == (False, 12)  # the best row is 2 rows away from the key frame
    assert fmpr.verify_keyframe(apd[:3], 10, 11, 5, 0.0)[2] == math.inf
    with pytest.raises(ValueError, match="outside"):
        fmpr.verify_keyframe(apd, 10, 30, 1, 0.0)


@pytest.mark.parametrize("tube", ["restart", "shift"])
@pytest.mark.parametrize("frames", [1, 5])
def test_drift_reset_with_verification_variants(refs: np.ndarray, tube: str, frames: int) -> None:
    kf = keyframe(refs, 35, 0, [(1, 1, 2, 3), (2, 2, 3, 4)])
    truth, shown = drift_query(refs)
    m = matcher(adaptive_zeta=False, zeta=3, relocalize=False, keyframe_radius=None,
                keyframe_skip=100, ss_lower=10.0, ss_upper=60.0, peak_lookahead=1,
                keyframe_tube=tube, verify_frames=frames)  # fmt: skip
    got = reported(run(m, make_map(refs, [kf]), refs[shown]))
    assert np.array_equal(got[37:], truth[37:])


@pytest.mark.parametrize("tracker", ["tube", "belief"])
def test_relocalization_recovers_from_a_wrong_start(
    refs: np.ndarray, route: RouteMap, tracker: str
) -> None:
    """The tube: the lost-track test, then the sequence search jumps; the belief: the evidence
    falls below chance, the sequence search seeds a challenger and it wins."""
    truth = np.arange(40)  # the journey never comes near the (wrong) start row 50
    on = matcher(tracker=tracker, start_index=50, trace=True)
    got = reported(run(on, route, refs[truth]))
    off = reported(
        run(matcher(tracker=tracker, start_index=50, relocalize=False), route, refs[truth])
    )
    jump = next(t["query"] for t in on.trace if t["state"] == "relocalized")
    assert jump <= 20  # lost_window (10) matched frames to notice, then the search
    assert np.array_equal(got[jump:], truth[jump:])
    if tracker == "tube":  # without the search the tube random-walks (found it at ~31); the
        assert np.mean(off[jump:30] == truth[jump:30]) < 0.2  # belief's band reaches it


def test_unknown_start(refs: np.ndarray, route: RouteMap) -> None:
    truth = np.arange(20, 60)
    m = matcher(start_index=None)
    out = run(m, route, refs[truth])
    states = [a.state for a in out]
    assert states[:9] == ["lost"] * 9 and states[9] == "relocalized"
    assert np.array_equal(reported(out)[9:], truth[9:])


def test_trace_records_feed_the_mcl_plot(refs: np.ndarray, tmp_path) -> None:
    from tubeloc.eval.fmpr_plots import mcl_curves

    route = make_map(refs, [keyframe(refs, 20, 0, [(1, 1, 2, 2)])])
    m = matcher(trace=True, ss_lower=10.0, ss_upper=60.0)  # the textures' APD scale
    run(m, route, refs[:30])
    rec = m.trace[20]
    for key in ("query", "clock", "state", "i_est", "i_calc", "final", "ref_index", "zeta",
                "slope", "score", "ss_current", "ss_next", "keyframes", "motion_d"):  # fmt: skip
        assert key in rec
    assert set(rec["keyframes"][0]) == {"ss", "mcl", "wcl", "stage"}
    assert mcl_curves(tmp_path / "mcl.png", m.trace).is_file()
    assert not matcher().trace  # off by default


def test_timing_split_is_reported(refs: np.ndarray, route: RouteMap) -> None:
    m = matcher()
    run(m, route, refs[:5])
    for key in ("extract", "match", "motion", "tracking", "kf_stage1", "kf_stage2"):
        assert m.timing[key] >= 0.0
    assert m.timing["tracking"] > 0.0


# ---- bad input ---------------------------------------------------------------------------------


def test_map_without_fmpr_model(refs: np.ndarray, route: RouteMap) -> None:
    plain = RouteMap(route.frames, dict(route.descriptor_sets))
    with pytest.raises(DataError, match="not built with FMPR"):
        matcher().reset(plain)


def test_map_with_other_descriptor_settings(route: RouteMap) -> None:
    other = create_matcher("fmpr", {"lowres": {**LOWRES, "max_shift": 0}})
    with pytest.raises(ConfigError, match="descriptor"):
        other.reset(route)
    on_sad = create_matcher("fmpr", {"fmpr": {"descriptor": "sad"}})  # any descriptor tracks
    with pytest.raises(ConfigError, match="descriptor"):
        on_sad.reset(route)  # on the map built for it (default lowres + sad), not on this one


@pytest.mark.parametrize("start", [-1, 60, 1000])
def test_start_index_outside_the_map(route: RouteMap, start: int) -> None:
    if start < 0:
        with pytest.raises(ConfigError, match="start_index"):
            matcher(start_index=start)
        return
    with pytest.raises(ConfigError, match="outside the route map"):
        matcher(start_index=start).reset(route)


def test_step_before_reset_and_missing_frame(refs: np.ndarray, route: RouteMap) -> None:
    m = matcher()
    with pytest.raises(RuntimeError, match="reset"):
        m.step(refs[0])
    m.reset(route)
    with pytest.raises(ValueError, match="frame"):
        m.step_described(m.descriptor.describe_query(refs[0]))
    with pytest.raises(ValueError, match="uint8"):
        m.step(refs[0].astype(np.float32))


def test_other_frame_size_is_resized_with_a_warning(refs, route, caplog) -> None:
    big = np.stack([cv2.resize(f, (320, 256), interpolation=cv2.INTER_LINEAR) for f in refs[:20]])
    with caplog.at_level(logging.WARNING, logger="tubeloc.match.fmpr"):
        out = run(matcher(), route, big)
    assert sum("resized" in r.message for r in caplog.records) == 1  # once
    assert np.mean(reported(out) == np.arange(20)) >= 0.9
    # a second journey of the same matcher over frames of that size: no second warning (an
    # evaluation runs many journeys); frames of another size warn again
    caplog.clear()
    m = matcher()
    with caplog.at_level(logging.WARNING, logger="tubeloc.match.fmpr"):
        run(m, route, big[:5])
        run(m, route, big[:5])
        assert sum("resized" in r.message for r in caplog.records) == 1
        other = np.stack([cv2.resize(f, (300, 200)) for f in refs[:5]])
        run(m, route, other)
    assert sum("resized" in r.message for r in caplog.records) == 2


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="zeta_max"):
        matcher(zeta=10, zeta_max=5)
    with pytest.raises(ConfigError, match="t_unmatched"):
        matcher(t_matched=0.3, t_unmatched=0.6)
    with pytest.raises(ConfigError, match="valid: "):
        matcher(tube=3)
    assert fmpr.FmprConfig(slope_min=0.5, slope_max=1.0, slope_step=0.25).slopes.tolist() == [
        0.5,
        0.75,
        1.0,
    ]


def test_candidates_start_with_the_answer(refs: np.ndarray, route: RouteMap) -> None:
    _, shown = drift_query(refs)
    for m in (matcher(top_k=4), matcher(start_index=None, top_k=4)):
        out = run(m, route, refs[shown])
        for a in out:
            assert a.candidates[0] == a.ref_index and len(set(a.candidates.tolist())) == 4
