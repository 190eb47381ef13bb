"""SeqSLAM: enhancement, line search, causal/centred streaming, real-data faithfulness."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

# Explicit imports register the methods (the package inits are wired by the integrator).
import tubeloc.describe.sad
import tubeloc.match.nn  # the peer of the real-data test
import tubeloc.match.seqslam  # noqa: F401
from tubeloc.config import config_to_dict
from tubeloc.errors import ConfigError
from tubeloc.io.groundtruth import synchronized
from tubeloc.match import create_matcher
from tubeloc.match.seqslam import REFERENCE_RUN, SeqSLAMMatcher
from tubeloc.match.sequence import enhance_column, line_offsets, round_half_away
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

SMALL = {"sad": {"size": (8, 8)}}  # 64-value descriptors


def route_map(desc, data: np.ndarray) -> RouteMap:
    n, cfg = len(data), config_to_dict(desc.config)
    rm = RouteMap(FrameTable(np.arange(n), [""] * n, *[np.full(n, np.nan)] * 3, ["normal"] * n))
    rm.add_descriptors(DescriptorSet(desc.key, desc.name, cfg, desc.metric, data, np.arange(n)))
    return rm


def run(matcher, refs: np.ndarray, queries: np.ndarray) -> list:
    matcher.reset(route_map(matcher.descriptor, refs))
    out = [a for a in (matcher.step_described(q) for q in queries) if a.state != "pending"]
    return sorted(out + matcher.flush(), key=lambda a: a.query_index)


def seqslam(**settings) -> SeqSLAMMatcher:
    return create_matcher("seqslam", {**SMALL, "seqslam": settings})


@pytest.fixture
def refs(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0, 255, (120, 64)).astype(np.float32)


def noisy(refs: np.ndarray, alpha: float, seed: int = 7) -> np.ndarray:
    """Queries at velocity 1.0: reference j blended with noise (alpha = share of noise)."""
    noise = np.random.default_rng(seed).uniform(0, 255, refs.shape)
    return ((1 - alpha) * refs + alpha * noise).astype(np.float32)


# ---- building blocks ------------------------------------------------------------------------


def test_rounding_and_line_offsets() -> None:
    np.testing.assert_array_equal(
        round_half_away(np.array([-2.5, -1.5, 0.5, 1.5, 2.4])), [-3, -2, 1, 2, 2]
    )
    np.testing.assert_array_equal(line_offsets(3, 2, np.array([1.0])), [[-2, -1, 0]])
    lines = line_offsets(10, 9, np.linspace(0.8, 1.2, 5))
    assert lines.shape == (5, 10) and set(lines[:, 0]) == {-7, -8, -9, -10, -11}
    assert (lines[:, -1] == 0).all()  # causal: every line passes through the anchor row
    centred = line_offsets(5, 2, np.array([1.0, 1.04]))  # both round to the same line
    np.testing.assert_array_equal(centred, [[-2, -1, 0, 1, 2]])


def test_enhance_column_known_answers() -> None:
    assert (enhance_column(np.full(30, 7.0), 5, 0.0) == 0).all()  # flat: guarded, no NaN
    col = np.full(30, 10.0)
    col[12] = 0.0
    z = enhance_column(col, 5, 0.0)
    assert z.argmin() == 12 and z[12] == pytest.approx(-math.sqrt(10), rel=1e-5)  # the bound
    assert np.abs(z).max() <= math.sqrt(10) + 1e-5
    step = np.repeat([0.0, 100.0], 15)  # a small dip in a flat stretch of a high-contrast column
    step[5] = -1.0
    assert enhance_column(step, 5, 0.0)[5] == pytest.approx(-math.sqrt(10), rel=1e-5)
    floored = enhance_column(step, 5, 1.0)  # sigma >= the column's std: noise is not blown up
    assert floored[5] == pytest.approx((-1.0 + 1.0 / 11) / step.std(), rel=1e-5)


def brute_force_answers(
    refs: np.ndarray, queries: np.ndarray, matcher: SeqSLAMMatcher
) -> list[int]:
    """Naive causal SeqSLAM over the whole difference matrix (loops, no ring buffer)."""
    cfg = matcher.config
    d = matcher.descriptor.distance_matrix(queries, refs)
    z = np.stack([enhance_column(row, cfg.enhance_window // 2, cfg.sigma_floor) for row in d])
    n_ref, answers = len(refs), []
    for j in range(len(queries)):
        n_cols = min(cfg.ds, j + 1)
        best = np.full(n_ref, np.inf)
        for v in cfg.velocities:
            total = np.zeros(n_ref)
            for c in range(n_cols):
                rows = np.arange(n_ref) + round_half_away(np.array((c - n_cols + 1) * v))
                ok = (rows >= 0) & (rows < n_ref)
                total[ok] += z[j - n_cols + 1 + c, rows[ok]]
            best = np.minimum(best, total / n_cols)
        answers.append(int(best.argmin()))
    return answers


def test_streaming_equals_brute_force(refs: np.ndarray) -> None:
    queries = noisy(refs[:60], 0.8)
    m = seqslam(ds=6, n_velocities=3)
    assert [a.ref_index for a in run(m, refs, queries)] == brute_force_answers(refs, queries, m)


# ---- known answers --------------------------------------------------------------------------


@pytest.mark.parametrize("window", ["causal", "centred"])
def test_identical_sequence_gives_identity(refs: np.ndarray, window: str) -> None:
    m = seqslam(window=window)
    got = run(m, refs, refs)
    assert [a.query_index for a in got] == list(range(len(refs)))
    assert [a.ref_index for a in got] == list(range(len(refs)))
    assert all(0.0 < a.score <= 1.0 for a in got) and got[50].distance == 0.0


def test_planted_diagonal_found_where_nn_fails(refs: np.ndarray) -> None:
    queries = noisy(refs, 0.75)
    truth = np.arange(len(refs))
    nn = create_matcher("nn", {**SMALL, "nn": {"descriptor": "sad"}})
    nn_hits = np.array([a.ref_index for a in run(nn, refs, queries)]) == truth
    seq_hits = np.array([a.ref_index for a in run(seqslam(), refs, queries)]) == truth
    assert nn_hits[10:].mean() < 0.6
    assert seq_hits[10:].mean() > 0.95


def test_centred_and_causal_agree_at_constant_speed(refs: np.ndarray) -> None:
    queries = noisy(refs, 0.6)
    causal = [a.ref_index for a in run(seqslam(), refs, queries)]
    centred = [a.ref_index for a in run(seqslam(window="centred"), refs, queries)]
    assert causal[9:] == centred[9:] == list(range(9, len(refs)))


def test_faster_query_found_with_matching_velocity(refs: np.ndarray) -> None:
    queries = noisy(refs[::2], 0.6)  # the query moves 2 references per frame
    got = [a.ref_index for a in run(seqslam(v_min=1.8, v_max=2.2), refs, queries)]
    assert got[9:] == list(range(18, len(refs), 2))


def test_states_lookahead_and_flush(refs: np.ndarray) -> None:
    causal = seqslam(ds=5)
    states = [a.state for a in run(causal, refs[:20], refs[:20])]
    assert states == ["warmup"] * 4 + ["matched"] * 16
    centred = seqslam(ds=5, window="centred")
    assert centred.lookahead == 2
    centred.reset(route_map(centred.descriptor, refs[:20]))
    first = [centred.step_described(q) for q in refs[:20]]
    assert [a.state for a in first[:2]] == ["pending"] * 2 and first[2].query_index == 0
    assert [a.state for a in first[2:5]] == ["warmup", "warmup", "matched"]
    tail = centred.flush()
    assert [(a.query_index, a.state) for a in tail] == [(18, "flushed"), (19, "flushed")]
    assert [a.ref_index for a in tail] == [18, 19]
    assert centred.flush() == []
    with pytest.raises(RuntimeError, match="reset"):
        centred.step_described(refs[0])


def test_port_conventions(refs: np.ndarray) -> None:
    """The C++ ports' conventions: even enhancement window, one frame more behind, velocities
    on whole-row starts, and only full windows and in-set lines scored (others answer row 0)."""
    column = np.arange(10, dtype=np.float64) ** 2
    even = enhance_column(column, 2, 0.0, above=1)  # rows i-2 .. i+1
    w = column[3:7]
    assert even[5] == pytest.approx((column[5] - w.mean()) / w.std())
    port = seqslam(ds=10, window="centred", port=True, v_min=0.9, v_max=1.6, n_velocities=15)
    assert port.lookahead == 4  # k = -5 .. 4
    assert np.allclose(port.config.velocities * 5, np.round(port.config.velocities * 5))
    got = run(port, refs, noisy(refs, 0.5))
    answers = [a.ref_index for a in got]
    assert answers[:5] == [0] * 5 and answers[-4:] == [0] * 4  # no full window: nothing scored
    assert answers[12:-12] == list(range(12, len(refs) - 12))
    ours = [a.ref_index for a in run(seqslam(ds=10, window="centred"), refs, noisy(refs, 0.5))]
    assert ours[:5] == list(range(5))  # our conventions answer the ends too


def test_short_centred_stream_is_answered_by_flush(refs: np.ndarray) -> None:
    got = run(seqslam(ds=10, window="centred"), refs, refs[30:33])
    assert [(a.query_index, a.ref_index) for a in got] == [(0, 30), (1, 31), (2, 32)]


def test_threshold_rejects_ambiguous_answers(refs: np.ndarray, rng: np.random.Generator) -> None:
    strangers = rng.uniform(0, 255, (40, 64)).astype(np.float32)  # places not on the route
    rejected = [a for a in run(seqslam(threshold=0.9), refs, strangers) if a.state == "rejected"]
    assert len(rejected) > 20 and all(a.ref_index == -1 and math.isnan(a.score) for a in rejected)
    assert all(a.state != "rejected" for a in run(seqslam(threshold=0.9), refs, refs[:40]))


def test_candidates_rank_the_references(refs: np.ndarray) -> None:
    got = run(seqslam(top_k=4), refs, refs[:30])
    assert all(a.candidates.shape == (4,) and a.candidates[0] == a.ref_index for a in got)


def test_errors(refs: np.ndarray) -> None:
    m = seqslam()
    with pytest.raises(RuntimeError, match="reset"):
        m.step_described(refs[0])
    with pytest.raises(ConfigError, match="no 'sad' descriptors"):
        m.reset(RouteMap(FrameTable.empty()))
    with pytest.raises(ConfigError, match=r"valid: .*enhance_window"):
        create_matcher("seqslam", {"seqslam": {"R_window": 10}})
    with pytest.raises(ConfigError, match="not one of"):
        create_matcher("seqslam", {"seqslam": {"window": "future"}})
    with pytest.raises(ConfigError, match="v_min"):
        create_matcher("seqslam", {"seqslam": {"v_min": 1.5, "v_max": 1.0}})
    with pytest.raises(ConfigError, match="ds"):
        create_matcher("seqslam", {"seqslam": {"ds": 0}})


# ---- real data: faithfulness to the reference C++ SeqSLAM -----------------------------------


@pytest.fixture(scope="module")
def gardens(data_root: Path) -> dict[str, np.ndarray]:
    root = data_root / "vpr" / "gardens_point"
    out = {}
    for name in ("day_left", "day_right", "night_right"):
        files = sorted((root / name).glob("*.jpg"))
        out[name] = np.stack([cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files])
    return out


def precision_at_full_recall(
    method: str, overrides: dict, refs: np.ndarray, queries: np.ndarray, cache: dict
) -> float:
    m = create_matcher(method, overrides)
    for frames in (refs, queries):  # describing is most of the time: once per descriptor
        if (m.descriptor.key, id(frames)) not in cache:
            cache[m.descriptor.key, id(frames)] = m.descriptor.describe_batch(frames)
    got = run(m, cache[m.descriptor.key, id(refs)], cache[m.descriptor.key, id(queries)])
    reported = np.array([a.ref_index for a in got])
    return float(synchronized(len(queries), len(refs)).is_correct(reported, 2).mean())


@pytest.fixture(scope="module")
def described() -> dict:
    return {}


# The public C++ SeqSLAM peer of issue 11 run with its own code and defaults on GardensPoint
# (precision at full recall, tolerance 2); REFERENCE_RUN must reproduce it within 0.02.
PEER = [("day_left", "day_right", 0.490), ("day_right", "night_right", 0.375),
        ("day_left", "night_right", 0.095)]  # fmt: skip
PAIRS = [p[:2] for p in PEER[:2]]


@pytest.mark.realdata
@pytest.mark.parametrize(("ref", "query", "published"), PEER)
def test_reference_settings_reproduce_the_cpp_peer(
    gardens, described, ref, query, published
) -> None:
    p = precision_at_full_recall("seqslam", REFERENCE_RUN, gardens[ref], gardens[query], described)
    assert abs(p - published) <= 0.02


@pytest.mark.realdata
def test_seqslam_peer_matcher_is_the_reference_run(gardens, described) -> None:
    peer = precision_at_full_recall(
        "seqslam_peer", {}, gardens["day_left"], gardens["day_right"], described
    )
    ref = precision_at_full_recall(
        "seqslam", REFERENCE_RUN, gardens["day_left"], gardens["day_right"], described
    )
    assert peer == ref


@pytest.mark.realdata
@pytest.mark.parametrize(("ref", "query"), PAIRS)
def test_causal_default_not_worse_than_nn(gardens, described, ref, query) -> None:
    seq = precision_at_full_recall("seqslam", {}, gardens[ref], gardens[query], described)
    nn = precision_at_full_recall(
        "nn", {"nn": {"descriptor": "sad"}}, gardens[ref], gardens[query], described
    )
    assert seq >= nn
