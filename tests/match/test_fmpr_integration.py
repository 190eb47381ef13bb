"""FMPR online on maps of the real offline builder (``tubeloc.route.fmpr``), tiny synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

import tubeloc.match.fmpr  # noqa: F401  (registers fmpr, fmpr_nokf)
from tubeloc.io.dataset import load_manifest
from tubeloc.match import create_matcher
from tubeloc.route import fmpr as fmpr_build
from tubeloc.route.fmpr.model import FmprModel, tube_smooth


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from tubeloc.synth import tiny_dataset

    ds = load_manifest(tiny_dataset(tmp_path_factory.mktemp("tiny")))
    reference = ds.open("reference")
    return ds, reference, fmpr_build.build_fmpr_map(reference)


def test_online_motion_is_the_offline_motion(tiny) -> None:
    _ds, reference, route = tiny
    model = FmprModel.from_route_map(route)
    m = create_matcher("fmpr", {"fmpr": {"trace": True}})
    m.reset(route)
    for frame in reference:
        m.step(frame.image)
    online = np.array([t["motion_d"] for t in m.trace], np.float32)
    np.testing.assert_array_equal(online, model.motion_d)  # same machinery, same settings
    causal = tube_smooth(model.motion_d, int(model.params["motion_window"]), causal=True)
    tube = np.array([t["motion_d_tube"] for t in m.trace], np.float32)
    np.testing.assert_allclose(tube[1:], causal[1:], rtol=1e-6)


def test_reference_as_query_is_exact(tiny) -> None:
    _ds, reference, route = tiny
    frames = route.descriptors(next(iter(route.descriptor_sets))).frame_index
    for name in ("fmpr", "fmpr_nokf"):
        m = create_matcher(name)
        m.reset(route)
        out = np.array([m.step(f.image).ref_index for f in reference])
        normal = np.isin(np.arange(len(out)), frames)
        assert np.array_equal(out[normal], np.arange(len(out))[normal]), name


def test_journey_past_the_route_end(tiny) -> None:
    ds, reference, route = tiny
    query = ds.open("day_beyond")
    gt = ds.ground_truth(ds.pair("reference", "day_beyond"), reference, query)
    m = create_matcher("fmpr")
    m.reset(route)
    out = np.array([m.step(f.image).ref_index for f in query])
    last = int(route.descriptors(next(iter(route.descriptor_sets))).frame_index.max())
    assert out.max() <= last and (out >= 0).all()
    _, dev = gt.nearest(out)
    covered = gt.has_match
    assert np.mean(dev[covered] <= 5) >= 0.6


def test_in_the_evaluation_harness(tiny) -> None:
    from tubeloc.eval.run import evaluate

    ds, reference, _ = tiny
    query = ds.open("night_stops")
    gt = ds.ground_truth(ds.pair("reference", "night_stops"), reference, query)
    run = evaluate(reference, query, gt, ["fmpr", "fmpr_nokf", "nn"], tolerances=(2, 5))
    for name in ("fmpr", "fmpr_nokf"):
        entry = run.metrics["methods"][name]
        assert entry["n_answered"] == len(query)  # recall 1: every frame answered
        assert sum(entry["states"].values()) == len(query)
