"""Metrics: hand-computed cases for the three recall conventions, PR sweeps, AUC, Recall@K,
plus property tests (hypothesis) for the laws the metrics must obey."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeloc.eval import metrics as M
from tubeloc.io.groundtruth import GroundTruth, synchronized

NAN = np.nan


@pytest.fixture
def worked() -> tuple[np.ndarray, np.ndarray, GroundTruth]:
    """eval.md's worked example: 10 queries, all with a true match; 8 answered, 6 correct."""
    gt = synchronized(10, 10)
    reported = np.array([0, 1, 2, 3, 4, 5, 9, 0, -1, -1])
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, NAN, NAN])
    return reported, scores, gt


@pytest.fixture
def mixed() -> tuple[np.ndarray, np.ndarray, GroundTruth]:
    """5 queries, the last without a true match; the conventions differ at every threshold.

    By score: q0 correct (0.9), q1 wrong (0.8), q4 answered without a true match (0.7),
    q2 correct (0.6); q3 unanswered.
    """
    gt = GroundTruth.from_lists([[0], [1], [2], [3], []], 5)
    reported = np.array([0, 3, 2, -1, 4])
    scores = np.array([0.9, 0.8, 0.6, NAN, 0.7])
    return reported, scores, gt


# ---- the three conventions on hand-made cases -----------------------------------------------


def test_worked_example_full_recall(worked):
    reported, scores, gt = worked
    sw = M.sweep(reported, scores, gt, 0)
    assert sw.n_answered == 8 and sw.n_with_match == 10 and sw.n_query == 10
    assert sw.precision_at_full_recall == pytest.approx(0.75)
    assert sw.recall_at_full("A") == pytest.approx(0.75)
    assert sw.recall_at_full("B") == pytest.approx(0.80)
    assert sw.recall_at_full("C") == pytest.approx(0.60)
    f1 = {c: M.accuracy_vs_tolerance(reported, gt, 0, metric="f1", convention=c)[0] for c in "ABC"}
    assert f1["A"] == pytest.approx(0.75)
    assert f1["B"] == pytest.approx(2 * 0.75 * 0.8 / 1.55) and round(f1["B"], 3) == 0.774
    assert f1["C"] == pytest.approx(2 * 0.75 * 0.6 / 1.35) and round(f1["C"], 3) == 0.667


def test_worked_example_in_evaluate_method(worked):
    reported, scores, gt = worked
    out = M.evaluate_method(reported, scores, gt, [0])
    assert out["precision_at_full_recall"]["0"] == pytest.approx(0.75)
    assert out["recall_A_at_full"]["0"] == pytest.approx(0.75)
    assert out["recall_B_at_full"]["0"] == pytest.approx(0.80)
    assert out["recall_C_at_full"]["0"] == pytest.approx(0.60)
    # the six correct answers carry the six best scores
    assert out["recall_at_100_precision"]["0"] == pytest.approx(0.6)


def test_conventions_differ_along_the_sweep(mixed):
    reported, scores, gt = mixed
    sw = M.sweep(reported, scores, gt, 0)
    np.testing.assert_array_equal(sw.kept, [1, 2, 3, 4])
    np.testing.assert_array_equal(sw.tp, [1, 1, 1, 2])
    np.testing.assert_allclose(sw.precision, [1, 1 / 2, 1 / 3, 1 / 2])
    np.testing.assert_allclose(sw.recall("A"), [1 / 4, 1 / 3, 1 / 3, 2 / 3])
    np.testing.assert_allclose(sw.recall("B"), [0.2, 0.4, 0.6, 0.8])
    np.testing.assert_allclose(sw.recall("C"), [0.25, 0.25, 0.25, 0.5])
    c = sw.curve("C")
    assert c.auc == pytest.approx(0.25 * 1 + 0.25 * 0.5)
    assert c.f1_max == pytest.approx(0.5)
    assert c.recall_at_100_precision == pytest.approx(0.25)
    b = sw.curve("B")
    # 5 queries: levels 1-20 keep 1 pair, 21-40 two, 41-60 three, 61-80 four; 81-100 unreachable
    np.testing.assert_allclose(b.precision[:80], np.repeat([1, 1 / 2, 1 / 3, 1 / 2], 20))
    assert np.isnan(b.precision[80:]).all()
    assert b.auc == pytest.approx((20 + 10 + 20 / 3 + 10) / 100)
    assert b.f1_max == pytest.approx(2 * 0.5 * 0.8 / 1.3)
    assert b.recall_at_100_precision == pytest.approx(0.2)
    out = M.evaluate_method(reported, scores, gt, 0)
    assert out["auc"]["0"] == pytest.approx(b.auc)
    assert out["auc_retrieval"]["0"] == pytest.approx(c.auc)
    assert out["f1_max"]["0"] != pytest.approx(out["f1_max_retrieval"]["0"])


def test_precision_at_full_recall_is_the_same_under_every_convention(rng):
    n = 60
    gt = GroundTruth.from_lists([[q] if q % 7 else [] for q in range(n)], n)
    reported = np.where(rng.random(n) < 0.5, np.arange(n), rng.integers(0, n, n))
    reported[rng.random(n) < 0.2] = -1
    scores = rng.random(n)
    sw = M.sweep(reported, scores, gt, 1)
    expected = sw.precision_at_full_recall
    answered = reported >= 0
    assert expected == pytest.approx(gt.is_correct(reported, 1)[answered].mean())
    for conv in "AC":
        assert sw.curve(conv).precision[-1] == expected
    b = sw.curve("B").precision
    assert b[np.isfinite(b)][-1] == expected


def test_tie_group_is_one_step():
    gt = synchronized(4, 4)
    reported = np.array([0, 2, 2, 3])  # q1 wrong
    scores = np.array([0.9, 0.5, 0.5, 0.1])  # q1 (wrong) ties with q2 (correct)
    sw = M.sweep(reported, scores, gt, 0)
    np.testing.assert_array_equal(sw.kept, [1, 3, 4])
    np.testing.assert_array_equal(sw.tp, [1, 2, 3])
    swapped = M.sweep(
        reported[[0, 2, 1, 3]], scores[[0, 2, 1, 3]], gt.select_queries([0, 2, 1, 3]), 0
    )
    np.testing.assert_array_equal(swapped.kept, sw.kept)
    np.testing.assert_array_equal(swapped.tp, sw.tp)
    # a (B) level needing 2 pairs keeps the whole tie group (3 pairs)
    b = sw.curve("B")
    assert b.recall[25] == pytest.approx(0.75) and b.precision[25] == pytest.approx(2 / 3)


def test_all_scores_equal_gives_one_point(worked):
    reported, _, gt = worked
    c = M.pr_curve(reported, np.ones(10), gt, 0, "C")
    assert c.recall.size == 1 and c.precision[0] == pytest.approx(0.75)
    assert c.recall_at_100_precision == 0.0


def test_nan_score_on_an_answer_ranks_last():
    gt = synchronized(3, 3)
    reported = np.array([1, 1, 2])  # q0 wrong
    sw = M.sweep(reported, np.array([NAN, 0.2, 0.1]), gt, 0)
    np.testing.assert_array_equal(sw.tp, [1, 2, 2])
    assert sw.threshold[-1] == -np.inf


def test_recall_at_100_precision_top_two_correct():
    gt = synchronized(6, 6)
    reported = np.array([0, 1, 5, 3, 4, 0])  # third and sixth wrong
    scores = np.array([6.0, 5, 4, 3, 2, 1])
    assert M.pr_curve(reported, scores, gt, 0, "C").recall_at_100_precision == pytest.approx(2 / 6)
    worst_first = scores.copy()
    worst_first[2] = 10.0
    assert M.pr_curve(reported, worst_first, gt, 0, "C").recall_at_100_precision == 0.0


def test_recall_at_precision_99():
    gt = synchronized(200, 200)
    reported = np.arange(200)
    reported[150] = 0  # the 151st best answer is wrong; the 199th too
    reported[198] = 5
    scores = np.linspace(1, 0, 200)
    curve = M.pr_curve(reported, scores, gt, 0, "C")
    assert curve.recall_at_100_precision == pytest.approx(150 / 200)
    # 198 kept with one error: 197/198 = 0.995 >= 0.99; all 200 with two: 0.99 exactly
    assert curve.recall_at_precision(0.99) == pytest.approx(198 / 200)
    assert curve.recall_at_precision(0.999) == pytest.approx(150 / 200)
    assert M.evaluate_method(reported, scores, gt, [0])["recall_at_99_precision"]["0"] == (
        pytest.approx(198 / 200)
    )


def test_auc_of_a_perfect_method_is_one():
    gt = synchronized(37, 37)
    reported, scores = np.arange(37), np.linspace(1, 0, 37)
    for conv in "BC":
        assert M.pr_curve(reported, scores, gt, 0, conv).auc == pytest.approx(1.0)


def test_auc_perfect_ranking_with_wrong_answers_last():
    # 8 queries answered correctly, 2 without a true match answered (always wrong) last
    gt = GroundTruth.from_lists([[q] for q in range(8)] + [[], []], 10)
    reported = np.arange(10)
    scores = np.array([1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1])
    sw = M.sweep(reported, scores, gt, 0)
    assert sw.curve("C").auc == pytest.approx(1.0)  # C: the wrong tail adds no recall
    assert sw.curve("B").auc == pytest.approx((80 + 10 * 8 / 9 + 10 * 0.8) / 100)
    assert sw.curve("C").recall_at_100_precision == pytest.approx(1.0)


def test_auc_b_counts_unreachable_levels_as_zero():
    gt = synchronized(10, 10)
    reported = np.array([0, 1, 2, 3, 4, 5, 6, 7, -1, -1])
    scores = np.where(reported >= 0, 1.0 - np.arange(10) / 10, NAN)
    sw = M.sweep(reported, scores, gt, 0)
    assert sw.curve("B").auc == pytest.approx(0.8)
    assert sw.curve("C").auc == pytest.approx(0.8)


def test_nothing_answered_is_all_zero():
    gt = synchronized(5, 5)
    out = M.evaluate_method(np.full(5, -1), np.full(5, NAN), gt, [0, 3], np.full((5, 2), -1))
    for key in M.TOLERANCE_METRICS:
        assert out[key] == {"0": 0.0, "3": 0.0}, key
    assert out["recall_at_k"] == {"1": 0.0, "5": 0.0, "10": 0.0}
    assert out["n_answered"] == 0


# ---- evaluate_method schema -----------------------------------------------------------------


def test_evaluate_method_schema(mixed):
    reported, scores, gt = mixed
    cand = np.array([[0, 1], [3, 1], [2, 0], [-1, -1], [4, 3]])
    out = M.evaluate_method(reported, scores, gt, [2, 0], candidates=cand)
    per_tol = {
        "precision_at_full_recall",
        "f1_max",
        "auc",
        "recall_at_100_precision",
        "recall_at_99_precision",
        "f1_max_retrieval",
        "auc_retrieval",
        "recall_A_at_full",
        "recall_B_at_full",
        "recall_C_at_full",
    }
    assert set(out) == per_tol | {
        "recall_at_k",
        "recall_at_k_tolerance",
        "recall_at_k_by_tolerance",
        "n_query",
        "n_answered",
        "n_with_match",
    }
    assert set(M.TOLERANCE_METRICS) == per_tol
    for key in per_tol:
        assert list(out[key]) == ["0", "2"]
        assert all(isinstance(v, float) and 0.0 <= v <= 1.0 for v in out[key].values())
    assert out["recall_at_k_tolerance"] == 0
    assert out["recall_at_k"] == out["recall_at_k_by_tolerance"]["0"]
    assert out["recall_at_k"] == {"1": 0.5, "5": 0.75, "10": 0.75}
    assert out["recall_at_k_by_tolerance"]["2"]["1"] == 0.75  # q1's 3 is within 2 of 1
    assert (out["n_query"], out["n_answered"], out["n_with_match"]) == (5, 4, 4)
    json.dumps(out, allow_nan=False)
    none = M.evaluate_method(reported, scores, gt, 0)
    assert none["recall_at_k"] is None and none["recall_at_k_by_tolerance"] is None


# ---- Recall@K, deviations, tolerance curves -------------------------------------------------


def test_recall_at_k_known_answer():
    gt = GroundTruth.from_lists([[0], [1], [2], []], 4)
    cand = np.array([[0, 1, 2], [2, 3, 1], [3, 0, -1], [0, 1, 2]])
    r = M.recall_at_k(cand, gt, 0, ks=(1, 2, 3, 10))
    # denominator: the 3 queries with a true match; query 3 never counts
    assert r == {
        1: pytest.approx(1 / 3),
        2: pytest.approx(1 / 3),
        3: pytest.approx(2 / 3),
        10: pytest.approx(2 / 3),
    }
    assert M.recall_at_k(cand, gt, 1, ks=(1,))[1] == 1.0  # 2 and 3 are within 1 of 1 and 2


def test_deviations_encoding():
    gt = GroundTruth.from_lists([[3], [5, 9], [], [0]], 10)
    dev = M.deviations(np.array([5, 8, 4, -1]), gt)
    assert dev[0] == 2 and dev[1] == 1 and dev[2] == np.inf and np.isnan(dev[3])


def test_accuracy_vs_tolerance(worked):
    reported, scores, gt = worked
    acc = M.accuracy_vs_tolerance(reported, gt, 12)
    assert acc.shape == (13,)
    assert np.all(np.diff(acc) >= 0)
    # q6 answers 9 (3 frames off), q7 answers 0 (7 off)
    np.testing.assert_allclose(acc[[0, 2, 3, 6, 7]], [6 / 8, 6 / 8, 7 / 8, 7 / 8, 1.0])
    out = M.evaluate_method(reported, scores, gt, range(13))
    np.testing.assert_allclose(acc, [out["precision_at_full_recall"][str(t)] for t in range(13)])


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda gt: M.sweep(np.zeros(4, int), np.zeros(5), gt, 0), "reported of shape"),
        (lambda gt: M.sweep(np.zeros(5, int), np.zeros(4), gt, 0), "scores of shape"),
        (lambda gt: M.sweep(np.full(5, 7), np.zeros(5), gt, 0), "values in -1..4"),
        (lambda gt: M.sweep(np.full(5, -2), np.zeros(5), gt, 0), "values in -1..4"),
        (lambda gt: M.sweep(np.full(5, 0.5), np.zeros(5), gt, 0), "integer"),
        (lambda gt: M.sweep(np.zeros(5, int), np.zeros(5), gt, -1), "tolerance"),
        (lambda gt: M.sweep(np.zeros(5, int), np.zeros(5), gt, 1.5), "tolerance"),
        (lambda gt: M.evaluate_method(np.zeros(5, int), np.zeros(5), gt, []), "at least one"),
        (lambda gt: M.recall_at_k(np.zeros((4, 2), int), gt, 0), "candidates of shape"),
        (lambda gt: M.recall_at_k(np.zeros((5, 2), int), gt, 0, ks=(0,)), "K values"),
        (lambda gt: M.pr_curve(np.zeros(5, int), np.zeros(5), gt, 0, "D"), "convention"),
        (lambda gt: M.accuracy_vs_tolerance(np.zeros(5, int), gt, 3, metric="x"), "metric"),
    ],
)
def test_bad_input_raises_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call(synchronized(5, 5))


# ---- properties -----------------------------------------------------------------------------


@st.composite
def problems(draw, max_n: int = 24):
    """A random ground truth with matching reported/scores/candidates; scores from a small set
    so ties are common."""
    n_query = draw(st.integers(1, max_n))
    n_ref = draw(st.integers(1, max_n))
    ref = st.integers(0, n_ref - 1)
    accepted = draw(st.lists(st.lists(ref, max_size=3), min_size=n_query, max_size=n_query))
    reported = np.array(
        draw(st.lists(st.integers(-1, n_ref - 1), min_size=n_query, max_size=n_query)), np.int64
    )
    levels = draw(
        st.lists(st.sampled_from([0.0, 0.25, 0.5, 1.0, NAN]), min_size=n_query, max_size=n_query)
    )
    k = draw(st.integers(1, 6))
    cand = np.array(
        draw(
            st.lists(
                st.lists(st.integers(-1, n_ref - 1), min_size=k, max_size=k),
                min_size=n_query,
                max_size=n_query,
            )
        ),
        np.int64,
    )
    gt = GroundTruth.from_lists(accepted, n_ref)
    return reported, np.array(levels), gt, cand


@settings(max_examples=60, deadline=None)
@given(problems(), st.integers(0, 3))
def test_recall_at_k_is_bounded_and_monotone(problem, tol):
    _, _, gt, cand = problem
    r = M.recall_at_k(cand, gt, tol, ks=(1, 2, 3, 5, 10))
    values = [r[k] for k in sorted(r)]
    assert all(0.0 <= v <= 1.0 for v in values)
    assert all(a <= b for a, b in itertools.pairwise(values))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_identity_similarity_gives_identity_matches(n, seed):
    rng = np.random.default_rng(seed)
    similarity = rng.random((n, n)) * 0.5 + np.eye(n)  # the diagonal always wins
    order = np.argsort(-similarity, axis=1, kind="stable")
    reported = order[:, 0]
    scores = similarity[np.arange(n), reported]
    np.testing.assert_array_equal(reported, np.arange(n))
    out = M.evaluate_method(reported, scores, synchronized(n, n), [0, 1, 5], order[:, :10])
    for key in (
        "precision_at_full_recall",
        "auc",
        "auc_retrieval",
        "recall_at_100_precision",
        "f1_max",
        "f1_max_retrieval",
    ):
        assert out[key] == {"0": 1.0, "1": 1.0, "5": 1.0}, key
    assert out["recall_at_k"]["1"] == 1.0


@settings(max_examples=60, deadline=None)
@given(problems(), st.integers(0, 2**32 - 1))
def test_query_order_does_not_change_any_metric(problem, seed):
    reported, scores, gt, cand = problem
    perm = np.random.default_rng(seed).permutation(gt.n_query)
    before = M.evaluate_method(reported, scores, gt, [0, 2], cand)
    after = M.evaluate_method(
        reported[perm], scores[perm], gt.select_queries(perm), [0, 2], cand[perm]
    )
    assert before == after


def _relabel(problem, perm):
    reported, scores, gt, cand = problem
    lookup = np.append(perm, -1)  # index -1 -> -1
    gt2 = GroundTruth.from_lists([perm[gt.accepted(q)] for q in range(gt.n_query)], gt.n_reference)
    return lookup[reported], scores, gt2, lookup[cand]


@settings(max_examples=60, deadline=None)
@given(problems(), st.integers(0, 2**32 - 1))
def test_reference_labels_do_not_matter_at_tolerance_zero(problem, seed):
    perm = np.random.default_rng(seed).permutation(problem[2].n_reference)
    reported, scores, gt, cand = problem
    r2, s2, gt2, c2 = _relabel(problem, perm)
    assert M.evaluate_method(reported, scores, gt, 0, cand) == M.evaluate_method(r2, s2, gt2, 0, c2)


def test_reference_labels_matter_at_a_tolerance():
    # reported 1 is within 1 frame of the accepted 0; after swapping labels 1 <-> 2 it is not
    problem = (np.array([1]), np.array([1.0]), GroundTruth.from_lists([[0]], 3), np.array([[1]]))
    r2, s2, gt2, c2 = _relabel(problem, np.array([0, 2, 1]))
    before = M.evaluate_method(*problem[:3], 1, problem[3])
    after = M.evaluate_method(r2, s2, gt2, 1, c2)
    assert before["precision_at_full_recall"]["1"] == 1.0
    assert after["precision_at_full_recall"]["1"] == 0.0
