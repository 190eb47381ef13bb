"""Place-recognition metrics: precision, the three recall conventions, PR curves, Recall@K.

Everything here follows ``spec/eval.md``. A *reported pair* is ``(query q, reported[q])`` with
``reported[q] >= 0``; ``-1`` means the matcher gave no answer (or rejected its own). A pair is
correct at tolerance ``tol`` when ``gt.is_correct`` says so (within ``tol`` frames of an accepted
reference). A query without a true match can never be answered correctly: answering it is an fp.

Three recall conventions are in use in the literature; every function names the one it uses.
With ``kept`` the answered pairs kept at a score threshold and ``tp`` the correct ones among them:

* **(A)** the source's worked example: ``R = tp / (tp + fn)``, ``fn`` = queries with a true match
  whose pair is not kept (unanswered, or below the threshold). A wrong answer is an fp only.
* **(B)** the source's PR sweep: ``R = kept / n_query`` (the share of queries answered).
* **(C)** retrieval (VPR_Tutorial, VPR-Bench): ``R = tp / n_with_match``.

Precision is ``tp / kept`` under all three, so at full recall (every answered pair kept) they
agree on precision: :attr:`Sweep.precision_at_full_recall`.

Definitions we chose (the spec leaves them open):

* **Ranking and ties.** Answered pairs are sorted by score, highest first; an answered pair with
  a NaN score ranks below every finite score. Pairs with *equal* scores form a tie group that is
  kept or dropped as a whole: a threshold can only fall between groups. The curves therefore do
  not depend on the order of the queries (no stable-sort accident decides a tie).
* **Curve (B).** For each recall level ``r = i / 100`` (``i = 1..100``) keep the smallest set of
  whole tie groups with at least ``ceil(r * n_query)`` pairs; its precision is the curve's value
  at ``r``, and its actual ``kept / n_query`` is the curve's recall. A level that needs more pairs
  than were answered is *unreachable*: precision NaN on the curve, 0 in the AUC.
* **AUC (B)** = the mean precision over the 100 levels (rectangle rule, unreachable = 0): a method
  that answers every query correctly gets exactly 1; one that answers 80 % of the queries, all
  correctly, gets 0.80. (B) cannot reach 1 when some queries have no true match.
* **Curve (C)** (and (A)) = one point per tie group. **AUC (C)** is the step-wise area
  ``sum_i (R_i - R_{i-1}) * P_i`` with ``R_0 = 0`` (non-interpolated average precision): exactly 1
  when every query with a true match is answered correctly and every wrong answer ranks below
  them.
* **F1 max** = the largest ``2PR / (P + R)`` over the curve's points (B: the 100 levels, with the
  actual recall of each kept set; C: every point). **R@100P (C)** = the largest recall of a point
  whose precision is exactly 1 (0 when the top group holds a wrong answer).
* A ratio with a zero denominator is 0 (no answers: precision 0; no true matches: recall 0).

Tolerances are whole frames; ``evaluate_method`` writes them as string keys (``"5"``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tubeloc.io.groundtruth import GroundTruth

log = logging.getLogger(__name__)

Convention = Literal["A", "B", "C"]
CONVENTIONS: tuple[str, ...] = ("A", "B", "C")
#: Recall levels of the (B) sweep, ``eval.md``: 0.01, 0.02, ..., 1.00.
N_LEVELS = 100
#: The entries of :func:`evaluate_method`'s dict that hold ``{str(tolerance): value}``.
TOLERANCE_METRICS: tuple[str, ...] = (
    "precision_at_full_recall",  # all conventions
    "f1_max",  # (B)
    "auc",  # (B)
    "recall_at_100_precision",  # (C)
    "recall_at_99_precision",  # (C): a deployed localizer's operating point (issue 11)
    "f1_max_retrieval",  # (C)
    "auc_retrieval",  # (C)
    "recall_A_at_full",  # extras for reports: recall with every answer kept
    "recall_B_at_full",
    "recall_C_at_full",
)


# ---- validation -----------------------------------------------------------------------------


def _check_reported(reported: np.ndarray, gt: GroundTruth, what: str = "reported") -> np.ndarray:
    rep = np.asarray(reported)
    if rep.ndim != 1 or rep.shape[0] != gt.n_query:
        raise ValueError(f"expected {what} of shape ({gt.n_query},), got {rep.shape}")
    if rep.size and not np.issubdtype(rep.dtype, np.integer):
        if not np.all(np.isfinite(rep)) or np.any(rep != np.round(rep)):
            raise ValueError(f"expected integer {what} reference indices, got dtype {rep.dtype}")
    rep = rep.astype(np.int64)
    if rep.size and (rep.min() < -1 or rep.max() >= gt.n_reference):
        bad = int(rep.min() if rep.min() < -1 else rep.max())
        raise ValueError(
            f"expected {what} values in -1..{gt.n_reference - 1} (-1 = no answer), got {bad}"
        )
    return rep


def _check_scores(scores: np.ndarray, n_query: int) -> np.ndarray:
    s = np.asarray(scores, np.float64)
    if s.shape != (n_query,):
        raise ValueError(f"expected scores of shape ({n_query},), got {s.shape}")
    return s


def _check_tolerance(tolerance: Any) -> int:
    try:
        value = float(tolerance)
    except (TypeError, ValueError):
        raise ValueError(f"expected a tolerance in whole frames, got {tolerance!r}") from None
    if not math.isfinite(value) or value < 0 or value != int(value):
        raise ValueError(f"expected a tolerance in whole frames >= 0, got {tolerance!r}")
    return int(value)


def _check_tolerances(tolerances: int | Iterable[int]) -> list[int]:
    items: list[Any] = (
        [tolerances] if isinstance(tolerances, (int, float, np.number)) else list(tolerances)
    )
    if not items:
        raise ValueError("expected at least one tolerance, got none")
    return sorted({_check_tolerance(t) for t in items})


def _check_ks(ks: Iterable[int]) -> list[int]:
    out = []
    for k in ks:
        if isinstance(k, bool) or int(k) != k or int(k) < 1:
            raise ValueError(f"expected K values >= 1, got {k!r}")
        out.append(int(k))
    if not out:
        raise ValueError("expected at least one K for Recall@K, got none")
    return sorted(set(out))


def _ratio(num: np.ndarray | float, den: np.ndarray | float) -> np.ndarray:
    """Elementwise ``num / den`` with 0 where ``den == 0``."""
    n = np.asarray(num, np.float64)
    d = np.asarray(den, np.float64)
    out = np.zeros(np.broadcast(n, d).shape)
    np.divide(n, d, out=out, where=d != 0)
    return out


def _f1(precision: np.ndarray, recall: np.ndarray) -> np.ndarray:
    return _ratio(2.0 * precision * recall, precision + recall)


# ---- the sweep ------------------------------------------------------------------------------


@dataclass(frozen=True)
class PRCurve:
    """A precision-recall curve under one recall convention.

    Attributes:
        convention: ``"A"``, ``"B"`` or ``"C"`` (see the module docstring).
        recall: ``(n_point,) float64`` in [0, 1]; for (B) the actual recall of each level's kept
            set (NaN where the level is unreachable).
        precision: ``(n_point,) float64`` in [0, 1] (NaN where unreachable, (B) only).
        threshold: ``(n_point,) float64`` score of the lowest kept pair (``-inf`` for NaN scores).
        level: ``(100,) float64`` the nominal recall levels 0.01..1.00 for (B), else ``None``.
        area: the AUC when the sweep computed it from integer counts (exact for a perfect
            ranking); ``None`` = compute it from ``recall`` and ``precision``.
    """

    convention: str
    recall: np.ndarray
    precision: np.ndarray
    threshold: np.ndarray
    level: np.ndarray | None = None
    area: float | None = None

    @property
    def auc(self) -> float:
        """Area under the curve: mean over the 100 levels for (B), step-wise for (A)/(C)."""
        if self.area is not None:
            return self.area
        if self.convention == "B":
            return math.fsum(np.nan_to_num(self.precision, nan=0.0)) / N_LEVELS
        delta = np.diff(self.recall, prepend=0.0)
        return math.fsum(delta * self.precision)

    @property
    def f1_max(self) -> float:
        """Largest F1 over the curve's points (0 for an empty curve)."""
        ok = np.isfinite(self.precision)
        if not ok.any():
            return 0.0
        return float(np.max(_f1(self.precision[ok], self.recall[ok])))

    @property
    def recall_at_100_precision(self) -> float:
        """Largest recall among points of precision exactly 1 (0 if there is none)."""
        perfect = self.precision == 1.0
        return float(np.max(self.recall[perfect])) if perfect.any() else 0.0

    def recall_at_precision(self, precision: float) -> float:
        """Largest recall among points of precision >= ``precision`` (0 if there is none)."""
        ok = np.isfinite(self.precision) & (self.precision >= precision - 1e-12)
        return float(np.max(self.recall[ok])) if ok.any() else 0.0


@dataclass(frozen=True)
class Sweep:
    """Counts at every score threshold (one entry per tie group, best first).

    Attributes:
        kept: ``(n_group,) int64`` answered pairs kept at each threshold (cumulative).
        tp: ``(n_group,) int64`` correct pairs among them.
        with_match_kept: ``(n_group,) int64`` kept pairs whose query has a true match.
        threshold: ``(n_group,) float64`` the group's score (``-inf`` for NaN scores).
        n_query: number of queries.
        n_with_match: queries with at least one true reference.
        n_answered: answered pairs (``kept[-1]``, or 0).
        tolerance: the tolerance in frames the correctness was judged at.
    """

    kept: np.ndarray
    tp: np.ndarray
    with_match_kept: np.ndarray
    threshold: np.ndarray
    n_query: int
    n_with_match: int
    n_answered: int
    tolerance: int

    @property
    def precision(self) -> np.ndarray:
        """``(n_group,) float64`` ``tp / kept`` (the same under every convention)."""
        return _ratio(self.tp, self.kept)

    def recall(self, convention: Convention) -> np.ndarray:
        """``(n_group,) float64`` recall at every threshold under ``convention``."""
        if convention == "A":
            fn = self.n_with_match - self.with_match_kept
            return _ratio(self.tp, self.tp + fn)
        if convention == "B":
            return _ratio(self.kept, self.n_query)
        if convention == "C":
            return _ratio(self.tp, self.n_with_match)
        raise ValueError(f"expected a recall convention in {CONVENTIONS}, got {convention!r}")

    @property
    def precision_at_full_recall(self) -> float:
        """Precision with every answered pair kept (0 when nothing was answered)."""
        return float(self.precision[-1]) if self.kept.size else 0.0

    def recall_at_full(self, convention: Convention) -> float:
        """Recall with every answered pair kept, under ``convention``."""
        return float(self.recall(convention)[-1]) if self.kept.size else 0.0

    def curve(self, convention: Convention = "C") -> PRCurve:
        """The PR curve under ``convention`` (B: the 100 levels; A, C: every tie group)."""
        if convention == "C":
            # sum_i (R_i - R_{i-1}) P_i with R = tp / n_with_match, from integer steps of tp
            step = np.diff(self.tp, prepend=0)
            area = (
                math.fsum(step * self.precision) / self.n_with_match if self.n_with_match else 0.0
            )
            return PRCurve("C", self.recall("C"), self.precision, self.threshold, area=area)
        if convention != "B":
            return PRCurve(convention, self.recall(convention), self.precision, self.threshold)
        level = np.arange(1, N_LEVELS + 1, dtype=np.float64) / N_LEVELS
        need = (np.arange(1, N_LEVELS + 1) * self.n_query + N_LEVELS - 1) // N_LEVELS
        group = np.searchsorted(self.kept, need, side="left")
        ok = group < self.kept.size
        g = group[ok]
        recall = np.full(N_LEVELS, np.nan)
        precision = np.full(N_LEVELS, np.nan)
        threshold = np.full(N_LEVELS, np.nan)
        recall[ok] = self.recall("B")[g]
        precision[ok] = self.precision[g]
        threshold[ok] = self.threshold[g]
        return PRCurve("B", recall, precision, threshold, level)


def sweep(reported: np.ndarray, scores: np.ndarray, gt: GroundTruth, tolerance: int) -> Sweep:
    """Rank the answered pairs by score and count tp at every threshold.

    Args:
        reported: ``(n_query,) int`` reported reference per query, ``-1`` = no answer.
        scores: ``(n_query,) float`` confidence, higher = more confident (ignored where
            unanswered; NaN on an answered pair ranks it last).
        gt: ground truth for the same queries.
        tolerance: frames; a pair is correct when within ``tolerance`` of an accepted reference.

    Returns:
        The :class:`Sweep`, one entry per tie group of equal scores.
    """
    rep = _check_reported(reported, gt)
    score = _check_scores(scores, gt.n_query)
    tol = _check_tolerance(tolerance)
    answered = rep >= 0
    correct = gt.is_correct(rep, tol)[answered]
    has_match = gt.has_match[answered]
    key = score[answered]
    key = np.where(np.isnan(key), -np.inf, key)
    order = np.argsort(-key, kind="stable")
    key = key[order]
    # A threshold can only fall between two different scores: one entry per tie group.
    ends = np.append(np.nonzero(key[1:] != key[:-1])[0] + 1, key.size) if key.size else key[:0]
    ends = ends.astype(np.int64)
    tp = np.cumsum(correct[order], dtype=np.int64)
    with_match = np.cumsum(has_match[order], dtype=np.int64)
    return Sweep(
        kept=ends,
        tp=tp[ends - 1],
        with_match_kept=with_match[ends - 1],
        threshold=key[ends - 1].astype(np.float64),
        n_query=gt.n_query,
        n_with_match=int(gt.has_match.sum()),
        n_answered=int(key.size),
        tolerance=tol,
    )


def pr_curve(
    reported: np.ndarray,
    scores: np.ndarray,
    gt: GroundTruth,
    tolerance: int,
    convention: Convention = "C",
) -> PRCurve:
    """PR curve of one method at one tolerance; see :func:`sweep` for the arguments."""
    if convention not in CONVENTIONS:
        raise ValueError(f"expected a recall convention in {CONVENTIONS}, got {convention!r}")
    return sweep(reported, scores, gt, tolerance).curve(convention)


# ---- Recall@K, deviations, tolerance curves -------------------------------------------------


def recall_at_k(
    candidates: np.ndarray, gt: GroundTruth, tolerance: int, ks: Sequence[int] = (1, 5, 10)
) -> dict[int, float]:
    """Recall@K, retrieval convention: share of queries *with a true match* whose top ``K``
    candidates hold a correct reference.

    Args:
        candidates: ``(n_query, K_max) int`` ranked reference indices, best first, ``-1``-padded.
            A ``K`` larger than ``K_max`` uses all ``K_max`` columns.
        gt: ground truth.
        tolerance: frames.
        ks: the ``K`` values (each >= 1).

    Returns:
        ``{K: recall}`` with values in [0, 1], non-decreasing in ``K`` (0 when no query has a
        true match).
    """
    ks_ = _check_ks(ks)
    tol = _check_tolerance(tolerance)
    cand = np.asarray(candidates)
    if cand.ndim != 2 or cand.shape[0] != gt.n_query:
        raise ValueError(f"expected candidates of shape ({gt.n_query}, K), got {cand.shape}")
    if cand.size and cand.min() < -1:
        raise ValueError(f"expected candidate indices >= -1 (-1 = padding), got {cand.min()}")
    n_match = int(gt.has_match.sum())
    if cand.shape[1] == 0:
        return dict.fromkeys(ks_, 0.0)
    hit = gt.candidates_correct(cand.astype(np.int64), tol)
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), np.iinfo(np.int64).max)
    return {k: float(_ratio(float(np.count_nonzero(first < k)), n_match)) for k in ks_}


def deviations(reported: np.ndarray, gt: GroundTruth) -> np.ndarray:
    """``(n_query,) float64`` ``|reported - nearest accepted reference|`` in frames.

    NaN where the query is unanswered; ``inf`` where it is answered but has no true match.
    """
    rep = _check_reported(reported, gt)
    dev = gt.nearest(rep)[1]
    dev[rep < 0] = np.nan
    return dev


def accuracy_vs_tolerance(
    reported: np.ndarray,
    gt: GroundTruth,
    max_tol: int,
    *,
    metric: Literal["precision", "f1"] = "precision",
    convention: Convention = "B",
) -> np.ndarray:
    """Precision (or F1) at full recall for tolerances ``0..max_tol`` ("acceptance of deviation").

    Args:
        reported: ``(n_query,) int``, ``-1`` = no answer.
        gt: ground truth.
        max_tol: largest tolerance in frames.
        metric: ``"precision"`` or ``"f1"``.
        convention: recall convention of the F1 (ignored for precision).

    Returns:
        ``(max_tol + 1,) float64``, entry ``t`` at tolerance ``t``, non-decreasing for precision.
    """
    top = _check_tolerance(max_tol)
    if metric not in ("precision", "f1"):
        raise ValueError(f"expected metric 'precision' or 'f1', got {metric!r}")
    if convention not in CONVENTIONS:
        raise ValueError(f"expected a recall convention in {CONVENTIONS}, got {convention!r}")
    dev = deviations(reported, gt)
    answered = ~np.isnan(dev)
    finite = dev[np.isfinite(dev)].astype(np.int64)
    tp = np.cumsum(np.bincount(np.minimum(finite, top + 1), minlength=top + 2)[: top + 1])
    n_answered = int(answered.sum())
    precision = _ratio(tp, n_answered)
    if metric == "precision":
        return precision
    n_match = int(gt.has_match.sum())
    if convention == "A":
        fn = n_match - int(np.count_nonzero(answered & gt.has_match))
        recall = _ratio(tp, tp + fn)
    elif convention == "B":
        recall = np.full(top + 1, float(_ratio(n_answered, gt.n_query)))
    else:
        recall = _ratio(tp, n_match)
    return _f1(precision, recall)


# ---- one method, every metric ---------------------------------------------------------------


def evaluate_method(
    reported: np.ndarray,
    scores: np.ndarray,
    gt: GroundTruth,
    tolerances: int | Sequence[int],
    candidates: np.ndarray | None = None,
    ks: Sequence[int] = (1, 5, 10),
) -> dict[str, Any]:
    """Every metric of one method, as the per-method entry of ``metrics.json``.

    Args:
        reported: ``(n_query,) int64`` reported reference per query, ``-1`` = no answer.
        scores: ``(n_query,) float`` confidence, higher = more confident (NaN where unanswered).
        gt: ground truth.
        tolerances: one or more tolerances in frames.
        candidates: optional ``(n_query, K) int64`` ranked candidates (``-1``-padded) for
            Recall@K.
        ks: the ``K`` of Recall@K.

    Returns:
        A JSON-ready dict; tolerance and ``K`` keys are strings::

            precision_at_full_recall {tol: x}   all conventions
            f1_max, auc              {tol: x}   convention (B)
            recall_at_100_precision, recall_at_99_precision, f1_max_retrieval,
            auc_retrieval            {tol: x}   (C)
            recall_A_at_full, recall_B_at_full, recall_C_at_full {tol: x}
            recall_at_k {K: x} at recall_at_k_tolerance (the smallest tolerance),
            recall_at_k_by_tolerance {tol: {K: x}}   (all three None without candidates)
            n_query, n_answered, n_with_match
    """
    tols = _check_tolerances(tolerances)
    out: dict[str, Any] = {k: {} for k in TOLERANCE_METRICS}
    n_answered = 0
    for tol in tols:
        sw = sweep(reported, scores, gt, tol)
        b, c = sw.curve("B"), sw.curve("C")
        t = str(tol)
        out["precision_at_full_recall"][t] = sw.precision_at_full_recall
        out["f1_max"][t] = b.f1_max
        out["auc"][t] = b.auc
        out["recall_at_100_precision"][t] = c.recall_at_100_precision
        out["recall_at_99_precision"][t] = c.recall_at_precision(0.99)
        out["f1_max_retrieval"][t] = c.f1_max
        out["auc_retrieval"][t] = c.auc
        for conv in CONVENTIONS:
            out[f"recall_{conv}_at_full"][t] = sw.recall_at_full(conv)  # type: ignore[arg-type]
        n_answered = sw.n_answered
    if candidates is None:
        out["recall_at_k"] = None
        out["recall_at_k_tolerance"] = None
        out["recall_at_k_by_tolerance"] = None
    else:
        by_tol = {
            str(tol): {str(k): v for k, v in recall_at_k(candidates, gt, tol, ks).items()}
            for tol in tols
        }
        out["recall_at_k"] = by_tol[str(tols[0])]
        out["recall_at_k_tolerance"] = tols[0]
        out["recall_at_k_by_tolerance"] = by_tol
    out["n_query"] = gt.n_query
    out["n_answered"] = n_answered
    out["n_with_match"] = int(gt.has_match.sum())
    return out


# ---- initialization precision (eval.md) ------------------------------------------------------

# States of an answer given before a matcher has localized itself (``tubing`` while
# initializing, FMPR's unknown-start "lost", sequence matchers' "warmup"); any other answered
# state counts as initialized.
UNINITIALIZED_STATES = frozenset(
    {"initializing", "reinitializing", "warmup", "lost", "pending", "rejected"}
)


def is_initialized(match: Any) -> bool:
    """Whether a :class:`~tubeloc.match.base.Match` is an initialized answer.

    Answered (``ref_index >= 0``) in a state not in :data:`UNINITIALIZED_STATES`. Matchers
    without an initialization phase (``nn``: state ``"matched"``) are initialized on their
    first answer.
    """
    return bool(match.ref_index >= 0 and match.state not in UNINITIALIZED_STATES)


def init_starts(gt: GroundTruth, n_starts: int, seed: int) -> np.ndarray:
    """Seeded random start rows (sorted, distinct) among the queries that have a true match.

    Returns ``(min(n_starts, n_with_match),) int64`` query rows (positions in ``gt``).
    """
    if n_starts < 0:
        raise ValueError(f"n_starts must be >= 0, got {n_starts}")
    pool = np.nonzero(gt.has_match)[0]
    if pool.size == 0 or n_starts == 0:
        return np.zeros(0, np.int64)
    rng = np.random.default_rng(seed)
    pick = rng.choice(pool.size, size=min(n_starts, pool.size), replace=False)
    return np.sort(pool[pick]).astype(np.int64)


def initialization_metrics(
    starts: np.ndarray,
    answered_query: np.ndarray,
    answered_ref: np.ndarray,
    frames_needed: np.ndarray,
    gt: GroundTruth,
    tolerance: int = 5,
) -> dict[str, Any]:
    """Initialization precision and mean tube size (``eval.md``, source table 3.5).

    Args:
        starts: ``(S,) int64`` start query rows.
        answered_query: ``(S,)`` query row of each run's first initialized answer, ``-1`` when
            the run never initialized.
        answered_ref: ``(S,)`` its reference frame index.
        frames_needed: ``(S,)`` query frames fed until that answer (the tube size).
        gt: ground truth over the query rows.
        tolerance: frames; the source uses 5.

    Returns:
        ``init_precision`` (correct runs / S; a run that never initialized is a failure; None
        without starts), ``init_frames`` (mean ``frames_needed`` over the runs that
        initialized; None if none did) and ``init`` (per-run details).
    """
    tol = _check_tolerance(tolerance)
    n = int(starts.shape[0])
    correct = np.zeros(n, bool)
    done = answered_query >= 0
    if done.any():
        rep = np.full(gt.n_query, -1, np.int64)
        for i in np.nonzero(done)[0]:
            rep[:] = -1
            rep[answered_query[i]] = answered_ref[i]
            ok = gt.is_correct(rep, tol)
            correct[i] = bool(ok[answered_query[i]])
    return {
        "init_precision": float(correct.mean()) if n else None,
        "init_frames": float(frames_needed[done].mean()) if done.any() else None,
        "init": {
            "tolerance": tol,
            "starts": starts.tolist(),
            "initialized": done.tolist(),
            "correct": correct.tolist(),
            "frames": frames_needed.tolist(),
            "answered_query": answered_query.tolist(),
            "answered_reference": answered_ref.tolist(),
        },
    }
