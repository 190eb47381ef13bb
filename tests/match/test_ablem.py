"""ABLE-M: sequence codes compared by normalized Hamming distance along the diagonal."""

from __future__ import annotations

import math

import numpy as np
import pytest

# Explicit imports register the methods (the package inits are wired by the integrator).
import tubeloc.describe.ldb
import tubeloc.describe.sad
import tubeloc.match.ablem  # noqa: F401
from tubeloc.config import config_to_dict
from tubeloc.describe import hamming_distances
from tubeloc.errors import ConfigError
from tubeloc.match import create_matcher, match_all
from tubeloc.match.ablem import ABLEMMatcher
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap


def route_map(desc, data: np.ndarray) -> RouteMap:
    n, cfg = len(data), config_to_dict(desc.config)
    rm = RouteMap(FrameTable(np.arange(n), [""] * n, *[np.full(n, np.nan)] * 3, ["normal"] * n))
    rm.add_descriptors(DescriptorSet(desc.key, desc.name, cfg, desc.metric, data, np.arange(n)))
    return rm


def ablem(**settings) -> ABLEMMatcher:
    return create_matcher("ablem", {"ablem": settings})


@pytest.fixture
def codes(rng: np.random.Generator) -> np.ndarray:
    """Random LDB-sized codes (174 bytes) of a 60-frame route."""
    return rng.integers(0, 256, (60, 174), dtype=np.uint8)


def stream(m: ABLEMMatcher, refs: np.ndarray, queries: np.ndarray) -> list:
    m.reset(route_map(m.descriptor, refs))
    return [m.step_described(q) for q in queries]


def test_defaults_and_contract() -> None:
    m = ablem()
    assert m.descriptor.name == "ldb" and m.config.length == 20 and m.lookahead == 0


def test_identical_sequences_give_identity(codes: np.ndarray) -> None:
    got = stream(ablem(), codes, codes)
    assert [a.ref_index for a in got] == list(range(len(codes)))
    assert all(a.distance == 0.0 and a.score == 1.0 for a in got)
    assert [a.state for a in got] == ["warmup"] * 19 + ["matched"] * 41


def test_sequence_distance_is_the_hamming_distance_of_concatenated_codes(
    codes: np.ndarray, rng: np.random.Generator
) -> None:
    queries = codes.copy()
    queries[rng.random(codes.shape) < 0.3] ^= np.uint8(0b1011)  # corrupt ~30 % of the bytes
    length = 5
    m = ablem(length=length)
    m.reset(route_map(m.descriptor, codes))
    for j, q in enumerate(queries):
        column = m.descriptor.distances(q[None], codes).astype(np.float64)
        seq = m.sequence_distances(column, j)
        n = min(length, j + 1)  # warm-up: shorter codes
        for i in range(n - 1, len(codes)):
            query_code = queries[j - n + 1 : j + 1].reshape(1, -1)
            ref_code = codes[i - n + 1 : i + 1].reshape(1, -1)
            assert seq[i] == pytest.approx(hamming_distances(query_code, ref_code)[0, 0], rel=1e-5)
        for i in range(n - 1):  # route start: missing pairs count as the query's mean distance
            have = hamming_distances(
                queries[j - i : j + 1].reshape(1, -1), codes[: i + 1].reshape(1, -1)
            )
            neutral = sum(
                hamming_distances(queries[j - k][None], codes).mean() for k in range(i + 1, n)
            )
            assert seq[i] == pytest.approx((have[0, 0] * (i + 1) + neutral) / n, rel=1e-5)


def test_sequence_beats_single_frames_under_noise(
    codes: np.ndarray, rng: np.random.Generator
) -> None:
    queries = codes.copy()
    flips = rng.random((*codes.shape, 8)) < 0.48  # 48 % of the bits flipped: frames barely match
    queries ^= np.packbits(flips, axis=-1)[..., 0]
    single = [a.ref_index for a in stream(ablem(length=1), codes, queries)]
    seq = [a.ref_index for a in stream(ablem(length=20), codes, queries)]
    truth = list(range(len(codes)))
    assert np.mean(np.array(single) == truth) < 0.5
    assert seq[20:] == truth[20:]


def test_threshold_and_ratio_score(codes: np.ndarray, rng: np.random.Generator) -> None:
    strangers = rng.integers(0, 256, (30, 174), dtype=np.uint8)
    got = stream(ablem(threshold=0.35), codes, strangers)
    assert all(a.state == "rejected" and a.ref_index == -1 and math.isnan(a.score) for a in got)
    kept = stream(ablem(threshold=0.35, score="ratio"), codes, codes)
    assert all(a.state != "rejected" and 0.0 < a.score <= 1.0 for a in kept)


def test_works_with_an_l1_descriptor(rng: np.random.Generator) -> None:
    m = create_matcher("ablem", {"ablem": {"descriptor": "sad", "length": 4}})
    frames = rng.integers(0, 256, (12, 32, 64), dtype=np.uint8)
    got = match_all(m, route_map(m.descriptor, m.descriptor.describe_batch(frames)), frames)
    assert [a.ref_index for a in got] == list(range(12))


def test_errors(codes: np.ndarray) -> None:
    m = ablem()
    with pytest.raises(RuntimeError, match="reset"):
        m.step_described(codes[0])
    with pytest.raises(ConfigError, match="no 'ldb' descriptors"):
        m.reset(RouteMap(FrameTable.empty()))
    with pytest.raises(ConfigError, match=r"valid: .*length"):
        create_matcher("ablem", {"ablem": {"l": 20}})
    with pytest.raises(ConfigError, match="length"):
        create_matcher("ablem", {"ablem": {"length": 0}})
    m.reset(route_map(m.descriptor, codes))
    with pytest.raises(ValueError, match="uint8"):
        m.step_described(codes[0].astype(np.float32))
