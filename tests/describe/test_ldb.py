"""The global LDB binary descriptor and the Hamming distance it is compared with."""

from __future__ import annotations

from itertools import combinations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tubeloc.describe.ldb  # noqa: F401  (registers "ldb")
from tubeloc.describe import DESCRIPTORS, hamming_distances
from tubeloc.describe.ldb import LdbDescriptor, ldb_bit_count
from tubeloc.errors import ConfigError


@pytest.fixture
def frame(rng: np.random.Generator) -> np.ndarray:
    return cv2.GaussianBlur(rng.integers(0, 256, (96, 128), dtype=np.uint8), (0, 0), 2)


def test_bit_count_is_documented() -> None:
    assert ldb_bit_count((2, 3, 4, 5)) == 3 * (6 + 36 + 120 + 300) == 1386
    desc = DESCRIPTORS.create("ldb")
    assert isinstance(desc, LdbDescriptor)
    assert desc.n_bits == 1386 and desc.dim == 174
    assert desc.metric == "hamming" and desc.dtype == np.uint8


def test_contract(frame: np.ndarray) -> None:
    desc = DESCRIPTORS.create("ldb")
    code = desc.describe(frame)
    assert code.shape == (174,) and code.dtype == np.uint8
    assert code[-1] & 0b111111 == 0  # the 6 padding bits of 1386 -> 1392 are zero
    assert desc.describe_query(frame).shape == (1, 174)


def test_half_bright_known_answer() -> None:
    img = np.zeros((64, 64), np.uint8)
    img[:, 32:] = 255  # left half dark, right half bright
    desc = DESCRIPTORS.create("ldb", grids=(2,))
    feats = desc.cell_features(img)  # cells TL, TR, BL, BR
    np.testing.assert_allclose(feats[:, 0], [0, 255, 0, 255])
    np.testing.assert_allclose(feats[:, 2], 0.0)  # no vertical gradient
    assert feats[0, 1] == feats[1, 1] > 0  # the edge is shared by both halves
    bits = np.unpackbits(desc.describe(img))[: desc.n_bits].reshape(6, 3)
    expected = np.zeros((6, 3), np.uint8)
    pairs = list(combinations(range(4), 2))
    expected[pairs.index((1, 2)), 0] = 1  # only TR (255) > BL (0) in intensity
    np.testing.assert_array_equal(bits, expected)
    inverted = np.unpackbits(desc.describe(255 - img))[: desc.n_bits].reshape(6, 3)
    assert inverted[pairs.index((0, 1)), 0] == 1 and inverted[pairs.index((0, 3)), 0] == 1


def test_invariant_to_an_added_brightness(rng: np.random.Generator) -> None:
    desc = DESCRIPTORS.create("ldb")
    frame = cv2.GaussianBlur(rng.integers(0, 256, (128, 128), dtype=np.uint8), (0, 0), 2)
    darker = frame // 2  # 128 -> 64 averages 2 x 2 blocks exactly: no rounding differences
    brighter = darker + np.uint8(60)
    assert hamming_distances(desc.describe(darker)[None], desc.describe(brighter)[None])[0, 0] == 0


def test_bit_subset_is_seeded(frame: np.ndarray) -> None:
    a = DESCRIPTORS.create("ldb", n_bits=256, seed=3)
    b = DESCRIPTORS.create("ldb", n_bits=256, seed=3)
    c = DESCRIPTORS.create("ldb", n_bits=256, seed=4)
    assert a.dim == 32
    np.testing.assert_array_equal(a.describe(frame), b.describe(frame))
    assert not np.array_equal(a.describe(frame), c.describe(frame))
    full = np.unpackbits(DESCRIPTORS.create("ldb").describe(frame))
    np.testing.assert_array_equal(np.unpackbits(a.describe(frame)), full[a._keep])


def test_bad_config_and_input() -> None:
    with pytest.raises(ConfigError, match="grids"):
        DESCRIPTORS.create("ldb", grids=(1, 2))
    with pytest.raises(ConfigError, match="n_bits"):
        DESCRIPTORS.create("ldb", n_bits=5000)
    with pytest.raises(ConfigError, match=r"valid: .*n_bits"):
        DESCRIPTORS.create("ldb", bits=3)
    with pytest.raises(ValueError, match="uint8"):
        DESCRIPTORS.create("ldb").describe(np.zeros((64, 64), np.float32))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 40), st.integers(1, 6))
def test_hamming_matches_a_naive_count(seed: int, n_bytes: int, n_ref: int) -> None:
    rng = np.random.default_rng(seed)
    q = rng.integers(0, 256, (2, n_bytes), dtype=np.uint8)
    r = rng.integers(0, 256, (n_ref, n_bytes), dtype=np.uint8)
    naive = np.array(
        [
            [sum(bin(int(x) ^ int(y)).count("1") for x, y in zip(a, b, strict=True)) for b in r]
            for a in q
        ]
    ) / (8 * n_bytes)
    np.testing.assert_allclose(hamming_distances(q, r), naive, rtol=1e-6)
