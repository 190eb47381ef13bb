"""The sequence belief of FMPR's tracker (match/fmpr/belief.py): known answers on tiny cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tubeloc.errors import ConfigError
from tubeloc.match.fmpr.belief import (
    SequenceBelief,
    lookalike_evidence,
    null_evidence,
    robust_scale,
    robust_z,
)

SPEEDS = np.round(np.arange(0.1, 3.01, 0.1), 6)


def belief(n_ref: int = 200, band: int = 20, **kw) -> SequenceBelief:
    args = dict(drift=0.02, mixing=0.0, beta=1.0)
    args.update(kw)
    return SequenceBelief(n_ref, SPEEDS, band, **args)


def distances_at(rows: np.ndarray, true_row: float, depth: float = 30.0) -> np.ndarray:
    """APD-like distances: 50 everywhere, a dip of ``depth`` at ``true_row``."""
    return 50.0 - depth * np.exp(-0.5 * ((rows - true_row) / 1.0) ** 2)


def test_robust_scale_and_z() -> None:
    assert robust_scale(np.array([1.0, 2.0, 3.0, 4.0, 100.0])) == pytest.approx((3.0, 1.4826))
    flat = robust_scale(np.full(7, 5.0))
    assert flat == (5.0, 1.0)  # MAD and std 0: spread 1
    z = robust_z(np.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    assert z[2] == 0.0 and z[0] == pytest.approx(-2 / 1.4826)


def test_null_evidence_is_the_log_mean_likelihood() -> None:
    d = np.array([10.0, 20.0, 30.0])
    got = null_evidence(d, (20.0, 10.0), 1.0)
    assert got == pytest.approx(math.log(np.mean(np.exp([1.0, 0.0, -1.0]))))


def test_seed_predict_moves_the_mass_by_the_speed() -> None:
    b = belief(drift=1e-6, band=20)
    b.seed(50.0, 2.0, 1e-3, row_sd=1e-3)
    assert b.map_row() == 50 and b.velocity() == pytest.approx(2.0)
    for k in range(1, 6):
        b.predict()
        assert b.map_row() == 50 + 2 * k  # the band follows
        assert b.lo <= b.map_row() <= b.hi
    b.seed(50.0, 1.5, 1e-3, row_sd=1e-3)
    b.predict()  # 1.5 rows: half on 51, half on 52
    m = b.marginal()
    assert m[51 - b.lo] == pytest.approx(0.5) and m[52 - b.lo] == pytest.approx(0.5)


def test_tracks_a_query_at_an_unknown_constant_speed() -> None:
    b = belief(band=25)
    b.seed(10.0, 1.0, 0.7, row_sd=2.0)
    speed, errors = 1.7, []
    for t in range(60):
        if t:
            b.predict()
        truth = 10.0 + speed * t
        b.update(distances_at(b.rows(), truth))
        errors.append(abs(b.map_row() - truth))
    assert max(errors[15:]) <= 1.0
    assert b.velocity() == pytest.approx(speed, abs=0.15)


def test_evidence_updates_and_predictive() -> None:
    b = belief()
    b.seed(100.0, 1.0, 0.2, row_sd=5.0)
    rows = b.rows()
    d = distances_at(rows, 104.0)
    scale = robust_scale(d)
    on = b.predictive(d, scale)
    b.update(d, scale)
    assert b.map_row() == 104  # the evidence moves the answer within the prior's reach
    elsewhere = b.predictive(distances_at(rows, 150.0), scale)  # no dip inside the band
    assert on > elsewhere


def test_off_route_rises_without_evidence_and_past_the_end() -> None:
    b = belief(off_enter=0.01, off_leave=0.1)
    b.seed(100.0, 1.0, 0.1)
    for _ in range(5):
        b.observe_route(-2.0)  # frames explained worse than chance
    assert b.p_off > 0.9
    b.seed(100.0, 1.0, 0.1)
    assert b.p_off == 0.0
    assert b.confidence(b.map_row(), 2) == pytest.approx(b.mass_near(b.map_row(), 2))
    end = belief(n_ref=60, band=10, drift=1e-6, end="off")
    end.seed(57.0, 2.0, 1e-3, row_sd=0.5)
    end.predict()
    end.predict()  # 57 -> 61: past the last row (59)
    assert end.p_off > 0.5
    wall = belief(n_ref=60, band=10, drift=1e-6, end="wall")
    wall.seed(57.0, 2.0, 1e-3, row_sd=0.5)
    wall.predict()
    wall.predict()
    assert wall.p_off == 0.0 and wall.map_row() == 59  # the source's clipping


def test_speed_reversion_keeps_the_journeys_speed_under_flat_evidence() -> None:
    kw = dict(drift=0.1, band=30, typical_prior=5.0, typical_weight=0.05)
    free = belief(reversion=0.0, **kw)
    held = belief(reversion=0.2, **kw)
    for b in (free, held):
        b.seed(20.0, 1.0, 0.3, row_sd=1.0)
        b.typical = 1.0
        for t in range(25):  # a clear track at speed 1.0 first
            if t:
                b.predict()
            b.update(distances_at(b.rows(), 20.0 + t))
            b.observe_speed()
        for _ in range(30):  # then no evidence at all
            b.predict()
            b.update(np.full(b.width, 50.0))
            b.observe_speed()
    assert held.typical == pytest.approx(1.0, abs=0.1)
    spread = {
        name: float(b.belief.sum(axis=1) @ (SPEEDS - b.velocity()) ** 2)
        for name, b in (("free", free), ("held", held))
    }
    assert spread["held"] < spread["free"]


def test_answer_hysteresis() -> None:
    b = belief(band=30)
    b.seed(100.0, 1.0, 0.05, row_sd=1.0)
    rows = b.rows()
    # two dips: the track's (at 101) and a slightly deeper one 20 rows ahead
    d = np.minimum(distances_at(rows, 101.0, 25.0), distances_at(rows, 121.0, 30.0))
    b.belief[:] = 1.0 / b.belief.size  # a flat prior: only the evidence speaks
    b.update(d)
    assert b.answer(None, 5, 3.0) == 121  # the plain MAP
    assert b.answer(100, 5, 3.0) == 101  # near the previous answer unless 3x more mass
    assert b.answer(100, 5, 1.0) == 121


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="no reference rows"):
        SequenceBelief(0, SPEEDS, 5, 0.1, 0.0, 1.0)
    with pytest.raises(ValueError, match="ascending"):
        SequenceBelief(10, np.array([1.0, 0.5]), 5, 0.1, 0.0, 1.0)
    with pytest.raises(ValueError, match="end must be"):
        SequenceBelief(10, SPEEDS, 5, 0.1, 0.0, 1.0, end="bounce")
    b = belief()
    b.seed(10.0, 1.0, 0.1)
    with pytest.raises(ValueError, match="distances"):
        b.update(np.zeros(3))


def _windows(truth: np.ndarray, lo: int = 0, width: int = 60, noise: float = 0.0, seed: int = 0):
    """Band windows (lo, z-scores) of frames whose true rows are ``truth`` (oldest first)."""
    from collections import deque

    rng = np.random.default_rng(seed)
    rows = np.arange(lo, lo + width, dtype=np.float64)
    seq: deque = deque()
    for t in truth:
        z = (distances_at(rows, t, depth=3.0) - 50.0) + rng.normal(0.0, noise, width)
        seq.append((lo, z))
    return seq


def test_refine_answer_moves_a_lagging_answer_onto_the_constant_pace_line() -> None:
    from tubeloc.match.fmpr.matcher import refine_answer

    truth = 10.0 + 1.0 * np.arange(12)  # now at row 21, one row per frame
    # each frame alone is ambiguous (noise), the sequence is not
    seq = _windows(truth, noise=1.0, seed=3)
    assert refine_answer(18, seq, typical=1.0, reach=4, n_ref=200) == 21
    assert refine_answer(24, seq, typical=1.0, reach=4, n_ref=200) == 21
    # the reach bounds the move; reach 0 and too short a history keep the answer
    assert abs(refine_answer(15, seq, typical=1.0, reach=3, n_ref=200) - 15) <= 3
    assert refine_answer(18, seq, typical=1.0, reach=0, n_ref=200) == 18
    short = _windows(truth[-2:])
    assert refine_answer(18, short, typical=1.0, reach=4, n_ref=200) == 18
    # a pace that is not the typical one but within the searched speeds
    fast = 10.0 + 1.2 * np.arange(12)
    assert abs(refine_answer(20, _windows(fast), typical=1.0, reach=4, n_ref=200) - fast[-1]) <= 1
    # answers stay on the map
    end = _windows(188.0 + np.arange(12), lo=140)
    assert refine_answer(197, end, typical=1.0, reach=4, n_ref=200) == 199


def test_fmpr_refine_is_off_by_default_and_reaches_the_matcher() -> None:
    from tubeloc.match import create_matcher

    assert create_matcher("fmpr", {}).config.belief_refine == 0
    assert create_matcher("fmpr", {"fmpr": {"belief_refine": 15}}).config.belief_refine == 15
    for bad in ({"belief_refine": -1}, {"belief_refine_reach": -1}, {"belief_refine_speed": "x"}):
        with pytest.raises((ValueError, ConfigError)):
            create_matcher("fmpr", {"fmpr": bad})


def test_fmpr_refinement_runs_end_to_end(tmp_path) -> None:
    """The option end to end on a tiny rendered route: valid answers, and some of them move."""
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import open_pair
    from tubeloc.synth.route import write_dataset

    write_dataset("tiny", tmp_path / "route", overwrite=True)
    reference, query, gt, _ = open_pair(manifest=tmp_path / "route" / "manifest.toml",
                                        pair="reference:night_stops")  # fmt: skip
    reported = {}
    for refine in (0, 10):
        run = evaluate(reference, query, gt, ["fmpr"], tolerances=(2, 5), init_starts=0,
                       overrides={"fmpr": {"belief_refine": refine}})  # fmt: skip
        reported[refine] = run.results["fmpr"].reported
    n_ref = len(reference)
    for answers in reported.values():
        assert len(answers) == len(query) and ((answers >= 0) & (answers < n_ref)).all()
    moved = reported[10] != reported[0]
    assert moved.any()  # the option reaches the answers


def test_cruise_mode_doubles_the_state_and_keeps_one_mode_identical() -> None:
    one = belief()
    same = belief(cruise_drift=0.0, cruise_switch=0.3)  # off: the switch is unused
    assert one.modes == same.modes == 1 and one.velocities.shape == SPEEDS.shape
    two = belief(cruise_drift=0.005, cruise_switch=0.05)
    assert two.modes == 2 and two.velocities.shape == (2 * SPEEDS.size,)
    assert (two.speeds == SPEEDS).all() and (two.velocities[SPEEDS.size :] == SPEEDS).all()
    for b in (one, same, two):
        b.seed(20.0, 1.0, 0.3, row_sd=1.0)
        for _ in range(5):
            b.predict()
            b.update(distances_at(b.rows(), b.map_row() + 1.0))
        assert b.belief.sum() == pytest.approx(1.0)
    assert one.map_row() == same.map_row()
    assert np.allclose(one.belief, same.belief)
    # each row of the two-mode transition is a distribution: mass is kept
    t = two._transition(1.0)
    assert t.shape == (2 * SPEEDS.size, 2 * SPEEDS.size)
    assert np.allclose(t.sum(axis=0), 1.0)
    with pytest.raises(ValueError, match="cruise_switch"):
        belief(cruise_drift=0.01, cruise_switch=1.5)


def test_cruise_mode_holds_a_constant_pace_through_flat_evidence() -> None:
    """After a stretch at one pace, frames without evidence: the cruising mode keeps the pace
    sharper than the maneuvering one alone (the mass it holds spreads less)."""
    spread = {}
    for drift in (0.0, 0.005):
        b = belief(band=30, drift=0.05, cruise_drift=drift, cruise_switch=0.05)
        b.seed(10.0, 1.0, 0.5, row_sd=2.0)
        for t in range(40):
            if t:
                b.predict()
            b.update(distances_at(b.rows(), 10.0 + 1.3 * t, depth=10.0))
        for _ in range(20):
            b.predict()
            b.update(np.full(b.width, 50.0))
        v = b.velocities
        p = b.belief.sum(axis=1)
        mean = float((p * v).sum())
        spread[drift] = math.sqrt(float((p * (v - mean) ** 2).sum()))
        assert mean == pytest.approx(1.3, abs=0.2)
    assert spread[0.005] < spread[0.0]


def test_update_offset_shifts_the_z_scores() -> None:
    rows = np.arange(41, dtype=float)
    a, b = belief(band=20), belief(band=20)
    for x in (a, b):
        x.seed(20.0, 1.0, 0.3, row_sd=5.0)
    d = distances_at(a.rows(), 20.0, depth=3.0)
    a.update(d)
    b.update(d, offset=np.zeros(a.width))
    assert np.allclose(a.belief, b.belief)
    # a row whose correction says "it always scores this well" loses its pull
    offset = np.where(np.abs(b.rows() - 20) <= 1, -5.0, 0.0)
    c = belief(band=20)
    c.seed(20.0, 1.0, 0.3, row_sd=5.0)
    c.update(d, offset=offset)
    assert c.marginal()[20 - c.lo] < a.marginal()[20 - a.lo]
    with pytest.raises(ValueError):
        c.update(d[:-1])
    assert rows.size == a.width


def test_fmpr_hub_correction_records_unrelated_rows_only() -> None:
    """The look-alike correction: rows far from the answer accumulate their z-scores, rows
    near it do not, a read (centre None) records nothing, and off means no offset."""
    from types import SimpleNamespace

    from tubeloc.match import create_matcher

    m = create_matcher("fmpr", {"fmpr": {"belief_hub": 1.0, "belief_hub_gap": 3,
                                         "belief_hub_min": 2}})  # fmt: skip
    journey = SimpleNamespace(hub_sum=None, hub_n=None)  # the two fields reset() clears
    m._journey_state = journey
    m._route_state = SimpleNamespace(data=np.zeros((30, 4)))
    rows = np.arange(5, 16)
    window = np.linspace(10.0, 20.0, rows.size)
    assert m._hub_offset(rows, window, None) is not None
    assert journey.hub_n is not None and journey.hub_n.sum() == 0  # read only
    m._hub_offset(rows, window, 10)
    far = np.abs(rows - 10) > 3
    assert (journey.hub_n[rows[far]] == 1).all() and (journey.hub_n[rows[~far]] == 0).all()
    first = m._hub_offset(rows, window, 10)
    assert first is not None and (first == 0).all()  # one recorded frame < min 2
    off = m._hub_offset(rows, window, None)
    z = robust_z(window)
    assert off is not None and np.allclose(off[far], z[far]) and (off[~far] == 0).all()
    assert create_matcher("fmpr", {})._hub_offset(rows, window, 10) is None  # off by default


def test_fmpr_jump_ramp_lowers_the_confidence_after_a_jump_only(tmp_path) -> None:
    """belief_jump_ramp: same answers; every score at most the plain one, the factor 0 at the
    jump rising by 1/ramp per matched frame; frames long after a jump keep their score."""
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.match.fmpr.matcher import FmprMatcher
    from tubeloc.route.builders import build_maps
    from tubeloc.synth import tiny_dataset

    street = tiny_dataset(tmp_path).parent
    ref, query = open_source(street / "reference"), open_source(street / "night_stops")
    route = build_maps(ref, {"fmpr": create_matcher("fmpr")})["fmpr"]
    frames = [f.image for f in query]
    out = {}
    for ramp, side in ((0, "both"), (10, "both"), (-10, "back")):
        m = create_matcher(
            "fmpr", {"fmpr": {"belief_jump_ramp": abs(ramp), "belief_jump_side": side}}
        )
        assert isinstance(m, FmprMatcher)
        m.reset(route)
        answers, jumps = [], []
        for f in frames:
            answers.append(m.step(f))
            jumps.append((m._journey.jumped, m._journey.clock))
        out[ramp] = (answers, jumps)
    plain, ramped = out[0][0], out[10][0]
    assert [a.ref_index for a in plain] == [a.ref_index for a in ramped]
    for a, b, (jumped, clock) in zip(plain, ramped, out[10][1], strict=True):
        assert b.score <= a.score + 1e-12
        if jumped is None or clock - 1 - jumped >= 10:
            assert b.score == a.score
    assert any(j is not None for j, _ in out[10][1])  # the night drive has jumps
    assert any(b.score < a.score for a, b in zip(plain, ramped, strict=True))
    # only the backward jumps: a subset of the jumps, so never a lower confidence than both
    back = out[-10][0]
    assert [a.ref_index for a in back] == [a.ref_index for a in plain]
    assert all(c.score >= b.score - 1e-12 for b, c in zip(ramped, back, strict=True))
    with pytest.raises(ConfigError):
        create_matcher("fmpr", {"fmpr": {"belief_jump_ramp": -1}})


def test_fuse_row_narrows_an_agreeing_belief_and_reseeds_a_lost_one() -> None:
    """keyframe_belief = "fuse": a recognition a few rows off an agreeing belief only narrows
    it (the mode stays between the two, nearer the sharper); with no mass near the row the
    belief is re-seeded there, as reseed_row does."""
    b = belief(band=20)
    b.seed(100.0, 1.0, 0.2, row_sd=1.0)
    speed_before = b.velocity()
    assert b.fuse_row(103.0, 3.0, 2.0) is False  # agrees: fused
    assert 100 <= b.map_row() <= 101  # the sharp belief keeps its place
    assert b.velocity() == pytest.approx(speed_before, abs=1e-9)
    assert b.p_off == 0.0
    wide = belief(band=20)
    wide.seed(100.0, 1.0, 0.2, row_sd=6.0)
    wide.fuse_row(106.0, 1.0, 2.0)  # a sharp recognition moves a vague belief onto itself
    assert 105 <= wide.map_row() <= 106
    far = belief(band=20)
    far.seed(40.0, 1.0, 0.2, row_sd=1.0)
    reseeded = belief(band=20)
    reseeded.seed(40.0, 1.0, 0.2, row_sd=1.0)
    assert far.fuse_row(150.0, 3.0, 2.0) is True  # nothing near 150: re-seeded
    reseeded.reseed_row(150.0, 2.0)
    assert far.lo == reseeded.lo and np.array_equal(far.belief, reseeded.belief)


def test_fmpr_keyframe_fuse_option_reaches_the_answers(tmp_path) -> None:
    """The option (on by default) is validated, and it changes the answers from a recognition on."""
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import build_maps
    from tubeloc.synth import tiny_dataset

    assert create_matcher("fmpr").config.keyframe_belief == "fuse"
    for bad in ({"keyframe_belief": "x"}, {"keyframe_fuse_sd": 0}):
        with pytest.raises((ValueError, ConfigError)):
            create_matcher("fmpr", {"fmpr": bad})
    street = tiny_dataset(tmp_path).parent
    ref, query = open_source(street / "reference"), open_source(street / "day_beyond")
    route = build_maps(ref, {"fmpr": create_matcher("fmpr")})["fmpr"]
    frames = [f.image for f in query]
    states, answers = {}, {}
    for mode in ("reseed", "fuse"):
        m = create_matcher("fmpr", {"fmpr": {"keyframe_belief": mode}})
        m.reset(route)
        got = [m.step(f) for f in frames]
        states[mode] = [a.state for a in got]
        answers[mode] = [a.ref_index for a in got]
    kf = [i for i, s in enumerate(states["reseed"]) if s.startswith("keyframe:")]
    assert kf and [i for i, s in enumerate(states["fuse"]) if s.startswith("keyframe:")] == kf
    first = kf[0]
    assert answers["fuse"][:first] == answers["reseed"][:first]  # same until the first one
    assert answers["fuse"][first] != answers["reseed"][first]  # the fused answer moves
    # fused: the belief's own row, within the fusion's reach of the re-seeded one
    assert abs(answers["fuse"][first] - answers["reseed"][first]) <= 3


def test_exit_state_holds_what_drove_past_the_end() -> None:
    """belief_exit_leave: mass across the map's end becomes p_exit (not p_off); look-alike
    evidence afterwards lowers both, but p_exit is not also left by off_leave per frame, so
    the confidence stays lower; without the option p_exit stays 0."""
    runs = {}
    for leave in (None, 0.0, 0.5):
        b = belief(n_ref=60, band=10, drift=1e-6, off_enter=0.01, off_leave=0.1,
                   exit_leave=leave)  # fmt: skip
        b.seed(57.0, 2.0, 1e-3, row_sd=0.5)
        b.predict()
        b.predict()  # 57 -> 61: past the last row (59)
        after_end = (b.p_off, b.p_exit)
        for _ in range(10):
            b.observe_route(1.0)  # frames explained better than chance (a look-alike)
        runs[leave] = (after_end, b.p_off, b.p_exit, b.confidence(b.map_row(), 2))
    (off0, exit0), _, p_exit, _ = runs[None]
    assert off0 > 0.5 and exit0 == 0.0 and p_exit == 0.0
    (off1, exit1), p_off1, p_exit1, conf1 = runs[0.0]
    assert off1 == 0.0 and exit1 == pytest.approx(off0)  # the same mass, in its own state
    # no way back but the evidence (Bayes): it lowers p_exit, a leaving rate lowers it more
    assert runs[0.5][2] < p_exit1 < exit1 and p_off1 < 0.01
    assert conf1 < runs[None][3] and conf1 < runs[0.5][3]
    b = belief(exit_leave=0.0)
    b.seed(50.0, 1.0, 0.1)
    b.p_exit = 0.7
    b.reseed_row(80.0)  # a recognition: back on the route
    assert b.p_exit == 0.0 and b.p_off == 0.0
    with pytest.raises(ValueError):
        belief(exit_leave=1.5)


def test_lookalike_evidence_is_the_mean_likelihood_of_the_best_rows() -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(10.0, 40.0, 64)
    scale = (25.0, 10.0)
    z = np.sort((d - 25.0) / 10.0)
    for n in (1, 2, 8):
        want = math.log(np.mean(np.exp(-0.7 * z[:n])))
        assert lookalike_evidence(d, scale, 0.7, n) == pytest.approx(want, rel=1e-12)
    assert lookalike_evidence(d, scale, 0.7, 64) == pytest.approx(null_evidence(d, scale, 0.7))
    assert lookalike_evidence(d, scale, 0.7, 99) == pytest.approx(null_evidence(d, scale, 0.7))
    assert lookalike_evidence(d, scale, 0.7, 8) > null_evidence(d, scale, 0.7)
    shuffled = rng.permutation(d).astype(np.float32)  # the order of the rows does not matter
    assert lookalike_evidence(shuffled, scale, 0.7, 8) == lookalike_evidence(
        np.sort(shuffled), scale, 0.7, 8
    )


def test_fmpr_null_top_lowers_scores_only(tmp_path) -> None:
    """belief_null_top: the same answers (tracking keeps its chance level); the confidence's
    off-route share is judged against a look-alike, so no score rises and some fall; gated
    to lost tracks ("lost", the default) it lowers fewer than "always"."""
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import build_maps
    from tubeloc.synth import tiny_dataset

    cfg = create_matcher("fmpr").config
    assert (cfg.belief_null_top, cfg.belief_null_gate) == (8, "lost")
    street = tiny_dataset(tmp_path).parent
    ref, query = open_source(street / "reference"), open_source(street / "day_beyond")
    route = build_maps(ref, {"fmpr": create_matcher("fmpr")})["fmpr"]
    frames = [f.image for f in query]
    got = {}
    for name, top, gate in (("off", 0, "lost"), ("always", 8, "always"), ("lost", 8, "lost")):
        m = create_matcher("fmpr", {"fmpr": {"belief_null_top": top, "belief_null_gate": gate}})
        m.reset(route)
        got[name] = [m.step(f) for f in frames]
    plain = got["off"]
    for name in ("always", "lost"):
        assert [a.ref_index for a in plain] == [a.ref_index for a in got[name]]
        assert [a.state for a in plain] == [a.state for a in got[name]]
        assert all(b.score <= a.score + 1e-12 for a, b in zip(plain, got[name], strict=True))
    always, lost = got["always"], got["lost"]
    assert all(c.score >= b.score - 1e-12 for b, c in zip(always, lost, strict=True))
    assert any(b.score < a.score - 1e-3 for a, b in zip(plain, always, strict=True))
    assert any(c.score < a.score - 1e-3 for a, c in zip(plain, lost, strict=True))
    assert any(c.score > b.score + 1e-3 for b, c in zip(always, lost, strict=True))
    for bad in ({"belief_null_top": -1}, {"belief_null_gate": "x"}):
        with pytest.raises(ConfigError):
            create_matcher("fmpr", {"fmpr": bad})
