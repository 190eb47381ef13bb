"""Initialization precision (``eval.md``): the pieces, and ``init_precision`` / ``init_frames``
in ``metrics.json`` through the harness on the tiny synthetic street."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tubeloc.eval.metrics import (
    init_starts,
    initialization_metrics,
    is_initialized,
)
from tubeloc.io.groundtruth import GroundTruth, synchronized
from tubeloc.match import Match


def test_is_initialized_by_state() -> None:
    assert is_initialized(Match(3, 0.5, "matched"))
    assert is_initialized(Match(3, 0.5, "tracking"))
    for state in ("initializing", "reinitializing", "warmup", "lost", "pending", "rejected"):
        assert not is_initialized(Match(3, 0.5, state))
    assert not is_initialized(Match(-1, float("nan"), "matched"))


def test_init_starts_seeded_distinct_among_matched_queries() -> None:
    gt = GroundTruth.from_lists([[i] if i % 2 else [] for i in range(40)], 40)
    a, b = init_starts(gt, 10, seed=1), init_starts(gt, 10, seed=1)
    assert a.tolist() == b.tolist() and len(set(a.tolist())) == 10
    assert all(i % 2 == 1 for i in a.tolist())  # only queries that have a true match
    assert init_starts(gt, 10, seed=2).tolist() != a.tolist()
    assert len(init_starts(gt, 100, seed=0)) == 20  # capped by the pool
    assert init_starts(gt, 0, seed=0).size == 0
    with pytest.raises(ValueError):
        init_starts(gt, -1, seed=0)


def test_initialization_metrics_hand_case() -> None:
    gt = synchronized(50, 50)
    starts = np.array([0, 10, 20, 30])
    # run 0: initialized at query 2 on ref 2 (correct, 3 frames); run 1: at 14 on ref 21
    # (|21 - 14| = 7 > 5, wrong); run 2: at 20 on 25 (correct at tolerance 5, 1 frame);
    # run 3: never initialized
    out = initialization_metrics(
        starts,
        np.array([2, 14, 20, -1]),
        np.array([2, 21, 25, -1]),
        np.array([3, 5, 1, 0]),
        gt,
        tolerance=5,
    )
    assert out["init_precision"] == pytest.approx(0.5)
    assert out["init_frames"] == pytest.approx(3.0)  # mean over the 3 runs that initialized
    assert out["init"]["correct"] == [True, False, True, False]
    assert out["init"]["initialized"] == [True, True, True, False]
    strict = initialization_metrics(
        starts, np.array([2, 14, 20, -1]), np.array([2, 21, 25, -1]), np.array([3, 5, 1, 0]),
        gt, tolerance=4,
    )  # fmt: skip
    assert strict["init_precision"] == pytest.approx(0.25)
    none = initialization_metrics(starts, np.full(4, -1), np.full(4, -1), np.zeros(4, np.int64), gt)
    assert none["init_precision"] == 0.0 and none["init_frames"] is None


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    from tubeloc.synth import tiny_dataset

    return tiny_dataset(tmp_path_factory.mktemp("street"))


@pytest.mark.slow
def test_init_precision_in_metrics_json(street, tmp_path) -> None:
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest

    ds = load_manifest(street)
    r, q = ds.open("reference"), ds.open("day_beyond")
    gt = ds.ground_truth(ds.pair("reference", "day_beyond"), r, q)
    out = tmp_path / "ev"
    low = {"tubing": {"descriptor": "lowres"}}  # independent of the default descriptor
    methods = ["tubing", "nn", "seqslam"]
    run = evaluate(r, q, gt, methods, overrides=low, out_dir=out, plots=False, seed=3)
    m = json.loads((out / "metrics.json").read_text())["methods"]
    for name in ("tubing", "nn", "seqslam"):
        e = m[name]
        assert 0.0 <= e["init_precision"] <= 1.0 and e["init_frames"] >= 1.0
        assert len(e["init"]["starts"]) == 10 and e["init"]["tolerance"] == 5
        assert e["init_precision"] == run.metrics["methods"][name]["init_precision"]
        assert "f1_max" in e and "5" in e["f1_max"]  # max F1 at tolerance 5 is there
        assert set(e["ms_per_frame"]) >= {"extract", "match"}
    assert m["nn"]["init_frames"] == 1.0  # no initialization phase: the first answer
    assert m["seqslam"]["init_frames"] == 10.0  # its warm-up of ds = 10 frames
    assert m["tubing"]["init_precision"] == 1.0  # by day the street is easy
    assert m["tubing"]["states"].keys() <= {"initializing", "tracking", "reinitializing"}
    # the same seed gives the same starts; another seed other starts
    again = evaluate(r, q, gt, ["nn"], tolerances=(5,), seed=3)
    assert again.metrics["methods"]["nn"]["init"]["starts"] == m["nn"]["init"]["starts"]
    # init_starts = 0 keeps the old entry (backward compatible)
    off = evaluate(r, q, gt, ["nn"], tolerances=(5,), init_starts=0)
    assert "init_precision" not in off.metrics["methods"]["nn"]


@pytest.mark.slow
def test_fmpr_init_uses_its_unknown_start_mode(street) -> None:
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest

    ds = load_manifest(street)
    r, q = ds.open("reference"), ds.open("day_beyond")
    gt = ds.ground_truth(ds.pair("reference", "day_beyond"), r, q)
    run = evaluate(r, q, gt, ["fmpr"], tolerances=(5,), init_starts=3, init_max_frames=40)
    e = run.metrics["methods"]["fmpr"]
    assert len(e["init"]["starts"]) == 3 and e["init_precision"] is not None
    # the main pass keeps the known start (state "start" on the first frame)
    assert "start" in e["states"]
