"""Dynamic tubing (``deep.md`` §3–§4): the equations on hand-made descriptor sequences, the
states, the literal options, and exact tracking of a query identical to the database."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tubeloc.match.tubing as tubing_mod
from tubeloc.config import config_to_dict
from tubeloc.describe import DESCRIPTORS, hamming_distances
from tubeloc.describe.base import DescriptorBase
from tubeloc.errors import ConfigError
from tubeloc.match import create_matcher
from tubeloc.match.tubing import (
    STATE_INITIALIZING,
    STATE_REINITIALIZING,
    STATE_TRACKING,
    TubingConfig,
    TubingMatcher,
    embed,
    ratio_value,
    window_argmax,
)
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap


@dataclass(frozen=True)
class VecConfig:
    dim: int = 0  # length of the hand-made vectors


class Vec(DescriptorBase):
    """Hand-made float vectors compared by cosine (never describes a frame)."""

    name = "vec"
    metric = "cosine"

    def __init__(self, dim: int) -> None:
        super().__init__(VecConfig(dim))
        self.dim = dim


def route_map(desc: DescriptorBase, data: np.ndarray, frames: np.ndarray | None = None):
    idx = np.arange(len(data)) if frames is None else frames
    rm = RouteMap(
        FrameTable(idx, [""] * len(idx), *[np.full(len(idx), np.nan)] * 3, ["normal"] * len(idx))
    )
    rm.add_descriptors(
        DescriptorSet(desc.key, desc.name, config_to_dict(desc.config), desc.metric, data, idx)
    )
    return rm


def tubing(data: np.ndarray, frames: np.ndarray | None = None, **cfg) -> TubingMatcher:
    desc = Vec(data.shape[1])
    m = TubingMatcher(TubingConfig(descriptor="vec", **cfg), desc)
    m.reset(route_map(desc, data.astype(np.float32), frames))
    return m


def run(m: TubingMatcher, queries: np.ndarray) -> list:
    return [m.step_described(q) for q in queries.astype(np.float32)]


def one_hot(n: int) -> np.ndarray:
    return np.eye(n, dtype=np.float32)


# ---- the pieces ---------------------------------------------------------------------------


def test_ratio_value_directions_and_window() -> None:
    values = np.array([1.0, 0.9, 0.5, 0.6])
    rows = np.array([10, 11, 20, 30])
    # W = 3: row 11 is inside the window of the best (|11 - 10| <= 1), so the second is 0.6
    assert ratio_value(values, rows, 0, 3) == pytest.approx((0.6, 0.6))
    # W = 0 excludes only the best's own row: the neighbour 0.9 competes
    assert ratio_value(values, rows, 0, 0)[0] == pytest.approx(0.9)
    literal, ours = ratio_value(values, rows, 0, 3, "literal")
    assert literal == pytest.approx(1 / 0.6) and ours == pytest.approx(0.6)
    assert ratio_value(values, np.array([10, 10, 11, 9]), 0, 3) == (0.0, 0.0)  # no competitor
    assert ratio_value(np.array([-0.1, -0.5]), np.array([0, 9]), 0, 3)[0] == math.inf
    # a negative second best is confident in our direction, and in the printed one too
    assert ratio_value(np.array([0.5, -0.5]), np.array([0, 9]), 0, 3, "literal")[0] < 0


def test_window_argmax_eq_3_28_clipped_to_the_database() -> None:
    sims = np.array([0.0, 5.0, 1.0, 2.0, 9.0, 3.0, 4.0, 8.0], np.float32)
    rows, vals = window_argmax(sims, np.array([0, 2, 7]), alpha=1, beta=2)
    # [−1, 2] -> rows 0..2: best 1; [1, 4]: best 4; [6, 9] -> 6..7: best 7
    assert rows.tolist() == [1, 4, 7] and vals.tolist() == [5.0, 9.0, 8.0]


def test_embed_metrics(rng: np.random.Generator) -> None:
    x = rng.standard_normal((5, 8)).astype(np.float32)
    e = embed(x, "cosine")
    assert np.allclose(np.linalg.norm(e, axis=1), 1) and np.allclose(e[0] @ e[1], _cos(x[0], x[1]))
    bits = rng.integers(0, 256, (4, 6), dtype=np.uint8)
    h = embed(bits, "hamming")
    assert h.shape == (4, 48)
    assert np.allclose(h @ h.T, 1 - 2 * hamming_distances(bits, bits), atol=1e-6)
    mean = x.mean(axis=0)
    assert np.allclose(embed(x, "l1", mean)[2], (x[2] - mean) / np.linalg.norm(x[2] - mean))
    assert not embed(np.zeros((1, 3)), "l1").any()  # a zero row stays zero


def _cos(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


LOWRES = {"tubing": {"descriptor": "lowres"}}  # independent of the default descriptor


def test_registry_defaults_and_bad_config() -> None:
    m = create_matcher("tubing", LOWRES)
    c = m.config
    assert (c.top_percent, c.alpha, c.beta, c.window, c.th_init, c.th_recg) == (
        10.0, 5, 10, 3, 0.8, 0.75,
    )  # fmt: skip
    assert (c.ratio, c.fade) == ("ours", "ours")
    assert TubingConfig().descriptor == "lowres"  # chosen by measurement (the source: calc)
    for bad in ({"top_percent": 0}, {"alpha": -1}, {"th_init": 0}, {"nope": 1}):
        with pytest.raises(ConfigError):
            create_matcher("tubing", {"tubing": bad})
    with pytest.raises(RuntimeError, match="reset"):
        create_matcher("tubing", LOWRES).step_described(np.zeros(3072, np.uint8))


def test_tiny_maps_and_bad_queries() -> None:
    (a,) = run(tubing(np.ones((1, 4))), np.ones((1, 4)))  # one reference: nothing competes
    assert (a.ref_index, a.state) == (0, STATE_TRACKING)
    answers = run(tubing(one_hot(3), center="none"), one_hot(3)[[0, 1, 2, 2, 1]])
    assert [a.ref_index for a in answers][:3] == [0, 1, 2]  # windows clipped at both ends
    with pytest.raises(ValueError, match="dimension mismatch: query 5 vs reference 4"):
        tubing(np.ones((3, 4))).step_described(np.ones(5, np.float32))


# ---- §3: initialization ------------------------------------------------------------------


def test_confident_single_frame_initialization() -> None:
    m = tubing(one_hot(20), frames=np.arange(100, 120), center="none")
    (a,) = run(m, one_hot(20)[[7]])
    # S_00 = 1, S_10 = 0: ratio 0 < th_init -> initialized with one frame, at frame index 107
    assert (a.ref_index, a.state, a.extra) == (107, STATE_TRACKING, {"tube": 1.0, "ratio": 0.0})
    assert a.score == 1.0 and a.query_index == 0


def test_multi_frame_initialization_through_an_ambiguous_start() -> None:
    db = one_hot(20)
    db[13] = db[3]  # places 3 and 13 look the same
    m = tubing(db, center="none")
    a0, a1 = run(m, one_hot(20)[[3, 4]])
    # first query: S_00 = S_10 = 1 -> ratio 1, not confident; K = ceil(10 % of 20) = 2
    assert a0.state == STATE_INITIALIZING and a0.extra == {"tube": 1.0, "ratio": 1.0}
    assert sorted(a0.candidates.tolist()) == [3, 13]
    # second query e_4: candidate 3's window [0, 13] holds row 4 (S = 1 * (1 - 0));
    # candidate 13's window [8, 19] has only zeros, WSS = 0 + 1 * C(q_1, q_0) = 0
    assert (a1.ref_index, a1.state, a1.extra) == (4, STATE_TRACKING, {"tube": 2.0, "ratio": 0.0})


def reference_wss(
    P: np.ndarray, Q: np.ndarray, K: int, alpha: int, beta: int, fade: str
) -> list[float]:
    """Eqs. 3.28–3.31 with plain loops: the best WSS of every frame of one attempt."""
    s0 = P @ Q[0]
    top = np.argsort(-s0, kind="stable")[:K]
    pos = [int(i) for i in top]
    hist = [[float(s0[i])] for i in top]
    held = [[int(i)] for i in top]
    out = [float(s0[top[0]])]
    for t in range(1, len(Q)):
        novelty = 1.0 - float(Q[t] @ Q[t - 1])
        wss = []
        for k in range(K):
            lo, hi = max(0, pos[k] - alpha), min(len(P) - 1, pos[k] + beta)
            j = lo + int(np.argmax(P[lo : hi + 1] @ Q[t]))
            s = float(P[j] @ Q[t]) * novelty
            past = 0.0
            for a in range(t):
                f = float(Q[t] @ Q[a]) if fade == "ours" else float(Q[t] @ P[held[k][a]])
                past += hist[k][a] * f
            wss.append(s + past)
            pos[k] = j
            hist[k].append(s)
            held[k].append(j)
        out.append(max(wss))
    return out


@pytest.mark.parametrize("fade", ["ours", "literal"])
def test_wss_matches_a_loop_implementation_of_eqs_3_28_to_3_31(fade: str) -> None:
    rng = np.random.default_rng(7)
    P = np.abs(rng.standard_normal((200, 16))).astype(np.float32)
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    Q = P[[50, 52, 53, 55, 55, 56, 58]] + 0.3 * np.abs(rng.standard_normal((7, 16)))
    Q = (Q / np.linalg.norm(Q, axis=1, keepdims=True)).astype(np.float32)
    # never confident (th_init tiny), all K = 20 candidates kept (merge off), plain cosine
    m = tubing(P, center="none", merge=False, th_init=1e-9, score="wss", fade=fade)
    got = [a.score for a in run(m, Q)]
    assert all(a.state == STATE_INITIALIZING for a in run(tubing(P, center="none",
               merge=False, th_init=1e-9, fade=fade), Q))  # fmt: skip
    assert np.allclose(got, reference_wss(P, Q, 20, 5, 10, fade), rtol=1e-5, atol=1e-6)


def test_fade_literal_differs_from_ours() -> None:
    rng = np.random.default_rng(3)
    P = np.abs(rng.standard_normal((100, 16))).astype(np.float32)
    Q = P[[10, 12, 14, 15, 17]] + np.abs(rng.standard_normal((5, 16))).astype(np.float32)
    a = [x.score for x in run(tubing(P, center="none", th_init=1e-9, score="wss"), Q)]
    b = [x.score for x in run(tubing(P, center="none", th_init=1e-9, score="wss",
                                     fade="literal"), Q)]  # fmt: skip
    assert a[0] == b[0] and not np.allclose(a[1:], b[1:])


def test_literal_ratio_never_confident_on_non_negative_similarities() -> None:
    rng = np.random.default_rng(5)
    P = np.abs(rng.standard_normal((200, 16))).astype(np.float32)  # every similarity > 0
    Q = P[[50, 51, 52, 53]]
    ours = run(tubing(P, center="none"), Q)
    literal = run(tubing(P, center="none", ratio="literal"), Q)
    assert [a.state for a in literal] == [STATE_INITIALIZING] * 4
    assert all(a.extra["ratio"] >= 1.0 for a in literal)  # best / second is never below 1
    # the printed direction decides differently from ours on the same values
    assert [a.extra["ratio"] for a in ours][:1] == pytest.approx([1 / literal[0].extra["ratio"]])
    assert [a.ref_index for a in literal][:1] == [50]  # still answers every frame


# ---- §4: recognition, the novelty factor, re-initialization --------------------------------


def test_novelty_factor_holds_a_stop() -> None:
    m = tubing(one_hot(30), center="none", score="wss")
    answers = run(m, one_hot(30)[[3, 4, 5, 5, 5, 5, 6]])
    assert [a.ref_index for a in answers] == [3, 4, 5, 5, 5, 5, 6]
    assert all(a.state == STATE_TRACKING for a in answers)
    # a repeated frame brings nothing new: S = C * (1 - C(q_t, q_t-1)) = 0 (eq. 3.29), and the
    # track keeps its WSS 1 = S of its first view of place 5 times C(q_t, q_a) = 1 (eq. 3.30)
    assert [a.score for a in answers[2:6]] == [1.0, 1.0, 1.0, 1.0]
    slot = (m._cursor - 2) % m.config.max_tube  # the tube slot of the last stop frame
    assert np.all(m._hist[:, slot] == 0)


def test_reinitialization_after_a_jump() -> None:
    db = one_hot(60)
    db[50] = db[30]  # the jump lands on an ambiguous place
    q = one_hot(60)[[2, 3, 4, 5, 30, 31, 32, 33]]
    answers = run(tubing(db, center="none"), q)
    states = [a.state for a in answers]
    assert states[:4] == [STATE_TRACKING] * 4
    # the jump: the local search finds nothing (WSS 0) -> ratio test fails -> re-init; the
    # full search is ambiguous (30 vs 50), the next frame settles it
    assert states[4] == STATE_REINITIALIZING and answers[4].extra["tube"] == 1.0
    assert answers[5].state == STATE_TRACKING and answers[5].ref_index == 31
    assert [a.ref_index for a in answers[5:]] == [31, 32, 33]


def test_unambiguous_jump_reinitializes_in_one_frame() -> None:
    q = one_hot(60)[[2, 3, 4, 40, 41]]
    answers = run(tubing(one_hot(60), center="none"), q)
    assert [a.ref_index for a in answers] == [2, 3, 4, 40, 41]
    assert answers[3].extra == {"tube": 1.0, "ratio": 0.0}  # tube reset by the re-init


def test_sparse_lookup_equals_dense(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    P = rng.standard_normal((300, 12)).astype(np.float32)
    Q = P[[100, 101, 103, 104, 104, 106, 200, 201]] + 0.2 * rng.standard_normal((8, 12))
    for fade in ("ours", "literal"):
        dense = run(tubing(P, fade=fade, top_percent=1), Q)
        monkeypatch.setattr(tubing_mod, "_DENSE_MAX", 0)
        sparse = run(tubing(P, fade=fade, top_percent=1), Q)
        monkeypatch.undo()
        assert [(a.ref_index, a.state) for a in dense] == [(a.ref_index, a.state) for a in sparse]
        assert np.allclose([a.score for a in dense], [a.score for a in sparse])


def test_runs_over_registered_descriptors(rng: np.random.Generator) -> None:
    """Any descriptor: lowres (l1, several query shifts) and ldb (hamming)."""
    frames = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(12)]
    for name in ("lowres", "ldb"):
        m = create_matcher("tubing", {"tubing": {"descriptor": name}})
        desc = DESCRIPTORS.create(name)
        data = np.stack([desc.describe(f) for f in frames])
        m.reset(route_map(desc, data))
        answers = [m.step(f) for f in frames[4:9]]
        assert [a.ref_index for a in answers] == [4, 5, 6, 7, 8], name
        assert set(m.timing) >= {"extract", "match", "full", "local"}


# ---- property: identical query from any start ---------------------------------------------


@settings(max_examples=25, deadline=None)
@given(start=st.integers(0, 79), seed=st.integers(0, 3))
def test_identical_query_from_any_start_is_initialized_then_tracked(start: int, seed: int):
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.standard_normal((80, 24)), axis=0)  # a smooth route
    P = (walk + 3 * rng.standard_normal((80, 24))).astype(np.float32)
    # center="mean": the identical drive then sees exactly the map's similarities ("domain"
    # centres a partial drive on its own mean, which differs from the map's by design)
    answers = run(tubing(P, center="mean"), P[start:])
    first = next(i for i, a in enumerate(answers) if a.state == STATE_TRACKING)
    assert first <= 3
    assert [a.ref_index for a in answers[first:]] == list(range(start + first, 80))
    assert all(a.state == STATE_TRACKING for a in answers[first:])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_domain_centering_removes_a_condition_offset(seed: int) -> None:
    """A drive whose every frame carries the same offset (another condition) is matched once
    its own running mean is subtracted; the map's mean alone does not remove it."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(60, 32)).astype(np.float32)
    offset = 4.0 * rng.normal(size=32).astype(np.float32)
    truth = np.arange(10, 50)
    Q = P[truth] + offset + 0.1 * rng.normal(size=(truth.size, 32)).astype(np.float32)

    def hits(answers: list) -> int:
        return int(sum(abs(a.ref_index - t) <= 1 for a, t in zip(answers, truth, strict=True)))

    plain = hits(run(tubing(P, center="mean"), Q))
    domain = hits(run(tubing(P, center="domain"), Q))
    assert domain >= 25 and domain >= 2 * plain + 5


def test_domain_running_mean_prior_window_and_reset(rng: np.random.Generator) -> None:
    P = rng.normal(size=(30, 8)).astype(np.float32)
    Q = rng.normal(size=(6, 8)).astype(np.float32) + 2.0
    m = tubing(P, center="domain", domain_prior=3)
    run(m, Q)
    expected = (3 * P.mean(0) + Q.sum(0)) / (3 + len(Q))
    np.testing.assert_allclose(m._qmean, expected, rtol=1e-5, atol=1e-6)
    m = tubing(P, center="domain", domain_prior=3, domain_window=4)
    run(m, Q)
    ema, w = P.mean(0).astype(np.float64), 3.0
    for q in Q:
        w = min(w + 1.0, 4.0)
        ema += (q - ema) / w
    np.testing.assert_allclose(m._qmean, ema, rtol=1e-5, atol=1e-5)
    m.reset(route_map(m.descriptor, P))
    np.testing.assert_allclose(m._qmean, P.mean(0), rtol=1e-6)
    with pytest.raises(ValueError, match="center"):
        TubingConfig(center="median")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="domain_prior"):
        TubingConfig(domain_prior=-1)
