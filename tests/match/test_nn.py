"""Single nearest neighbour (linear full search)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

# Explicit imports register the methods (the package inits are wired by the integrator).
import tubeloc.describe.lowres  # nn's default descriptor
import tubeloc.describe.sad
import tubeloc.match.nn  # noqa: F401
from tubeloc.config import config_to_dict
from tubeloc.describe import DESCRIPTORS, similarity_from_distance
from tubeloc.errors import ConfigError
from tubeloc.match import create_matcher, match_all
from tubeloc.match.nn import NNMatcher
from tubeloc.match.scores import uniqueness
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

SMALL = {"nn": {"descriptor": "sad"}, "sad": {"size": (8, 8)}}  # 64-value descriptors


def route_map(desc, data: np.ndarray, frames: np.ndarray | None = None) -> RouteMap:
    idx, cfg = np.arange(len(data)) if frames is None else frames, config_to_dict(desc.config)
    rm = RouteMap(
        FrameTable(idx, [""] * len(idx), *[np.full(len(idx), np.nan)] * 3, ["normal"] * len(idx))
    )
    rm.add_descriptors(DescriptorSet(desc.key, desc.name, cfg, desc.metric, data, idx))
    return rm


def test_default_and_registry() -> None:
    m = create_matcher("nn")
    assert isinstance(m, NNMatcher) and m.descriptor.name == "lowres" and m.lookahead == 0


def test_identity_with_frame_indices_and_candidates(rng: np.random.Generator) -> None:
    m = create_matcher("nn", SMALL)
    refs = rng.integers(0, 256, (40, 64), dtype=np.uint8)
    frames = 100 + 2 * np.arange(40)  # a map without its stop frames: rows != frame indices
    m.reset(route_map(m.descriptor, refs, frames))
    for i, q in enumerate(refs):
        ans = m.step_described(q)
        assert (ans.ref_index, ans.query_index, ans.state) == (frames[i], i, "matched")
        assert ans.distance == 0.0 and ans.score == 1.0
        assert ans.candidates.shape == (10,) and ans.candidates[0] == frames[i]


def test_step_describes_frames(rng: np.random.Generator) -> None:
    m = create_matcher("nn", {"nn": {"descriptor": "sad"}})
    frames = rng.integers(0, 256, (6, 48, 64), dtype=np.uint8)
    rm = route_map(m.descriptor, m.descriptor.describe_batch(frames))
    got = match_all(m, rm, frames)
    assert [a.ref_index for a in got] == list(range(6))
    assert m.timing["extract"] > 0.0


def test_similarity_score(rng: np.random.Generator) -> None:
    m = create_matcher("nn", {**SMALL, "nn": {"descriptor": "sad", "score": "similarity"}})
    refs = rng.integers(0, 256, (20, 64), dtype=np.uint8)
    m.reset(route_map(m.descriptor, refs))
    q = np.clip(refs[3].astype(int) + 10, 0, 255).astype(np.uint8)
    ans = m.step_described(q)
    assert ans.ref_index == 3
    assert ans.score == pytest.approx(float(similarity_from_distance(ans.distance, "l1")))


def test_uniqueness_known_answers() -> None:
    v = np.array([0.5, 0.1, 0.2, 5.0, 5.0, 0.4])
    assert uniqueness(v, 1, 2) == pytest.approx(1 - 0.1 / 0.4)  # rows 0..2 excluded
    assert uniqueness(v, 1, 0) == pytest.approx(1 - 0.1 / 0.2)  # only the best excluded
    assert uniqueness(v, 1, 100) == 1.0  # nothing outside the window
    assert uniqueness(np.zeros(5), 0, 0) == 0.0


def test_errors(rng: np.random.Generator) -> None:
    m = create_matcher("nn", SMALL)
    with pytest.raises(RuntimeError, match="reset"):
        m.step_described(np.zeros(64, np.uint8))
    other = DESCRIPTORS.create("sad")  # another config: another key
    with pytest.raises(ConfigError, match="other settings"):
        m.reset(route_map(other, rng.integers(0, 256, (5, other.dim), dtype=np.uint8)))
    with pytest.raises(ConfigError, match="no 'sad' descriptors"):
        m.reset(RouteMap(FrameTable.empty()))
    with pytest.raises(ConfigError, match=r"valid: .*ratio_window"):
        create_matcher("nn", {"nn": {"window": 3}})
    with pytest.raises(ConfigError, match="top_k"):
        create_matcher("nn", {"nn": {"top_k": 0}})
    m.reset(route_map(m.descriptor, rng.integers(0, 256, (5, 64), dtype=np.uint8)))
    with pytest.raises(ValueError, match="dimension mismatch"):
        m.step_described(np.zeros(63, np.uint8))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 30))
def test_distinct_references_give_identity_matches(seed: int, n: int) -> None:
    m = create_matcher("nn", SMALL)
    refs = np.random.default_rng(seed).permutation(256)[:n, None].repeat(64, 1).astype(np.uint8)
    m.reset(route_map(m.descriptor, refs))
    got = [m.step_described(q) for q in refs]
    assert [a.ref_index for a in got] == list(range(n))
    assert all(0.0 <= a.score <= 1.0 and not math.isnan(a.score) for a in got)
