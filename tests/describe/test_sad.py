"""The ``sad`` descriptor (SeqSLAM thumbnail) and its patch normalization."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tubeloc.describe.sad  # noqa: F401  (registers "sad")
from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.sad import SadConfig, SadDescriptor, patch_normalize
from tubeloc.errors import ConfigError


@pytest.fixture
def frame(rng: np.random.Generator) -> np.ndarray:
    """A smooth random 120 x 160 luma frame (blurred noise, so resizing keeps structure)."""
    noise = rng.integers(0, 256, (120, 160), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 3)


def test_registered_with_contract(frame: np.ndarray) -> None:
    desc = DESCRIPTORS.create("sad")
    assert isinstance(desc, SadDescriptor)
    assert desc.metric == "l1" and desc.dim == 64 * 32 and desc.dtype == np.uint8
    vec = desc.describe(frame)
    assert vec.shape == (desc.dim,) and vec.dtype == np.uint8
    assert desc.describe_query(frame).shape == (1, desc.dim)
    assert desc.describe_batch([frame, frame]).shape == (2, desc.dim)


def test_size_option_changes_dim(frame: np.ndarray) -> None:
    desc = DESCRIPTORS.create("sad", size=(64, 48))
    assert desc.describe(frame).shape == (64 * 48,)


def test_bgr_frame_equals_its_luma(frame: np.ndarray) -> None:
    desc = DESCRIPTORS.create("sad")
    bgr = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    np.testing.assert_array_equal(desc.describe(bgr), desc.describe(frame))


@pytest.mark.parametrize(
    "bad", [np.zeros((10, 10), np.float32), np.zeros(10, np.uint8), np.zeros((4, 4, 2), np.uint8)]
)
def test_bad_frame_is_a_clear_error(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="expected"):
        DESCRIPTORS.create("sad").describe(bad)


def test_bad_config_lists_keys_or_says_why() -> None:
    with pytest.raises(ConfigError, match=r"valid: .*patch_norm"):
        DESCRIPTORS.create("sad", nope=1)
    with pytest.raises(ConfigError, match="multiple of patch"):
        DESCRIPTORS.create("sad", size=(60, 32))
    with pytest.raises(ConfigError, match="not one of"):
        DESCRIPTORS.create("sad", interpolation="magic")


def test_identical_frames_have_zero_distance(frame: np.ndarray) -> None:
    desc = DESCRIPTORS.create("sad")
    a = desc.describe(frame)
    assert desc.distances(desc.describe_query(frame), a[None])[0] == 0.0


def test_minmax_removes_an_affine_illumination_change(frame: np.ndarray) -> None:
    desc = DESCRIPTORS.create("sad", interpolation="area")
    darker = (frame.astype(np.float32) * 0.5 + 30).round().astype(np.uint8)
    noise = np.random.default_rng(1).integers(0, 256, frame.shape, dtype=np.uint8)
    d_same = desc.distances(desc.describe_query(darker), desc.describe(frame)[None])[0]
    d_other = desc.distances(desc.describe_query(noise), desc.describe(frame)[None])[0]
    assert d_same < 0.2 * d_other


def test_clahe_stages_run_and_differ(frame: np.ndarray) -> None:
    plain = DESCRIPTORS.create("sad", patch_norm="none").describe(frame)
    small = DESCRIPTORS.create("sad", patch_norm="none", clahe=True).describe(frame)
    full = DESCRIPTORS.create("sad", patch_norm="none", clahe=True, clahe_stage="full")
    assert not np.array_equal(plain, small)
    assert not np.array_equal(small, full.describe(frame))


def test_patch_normalize_known_answers() -> None:
    ramp = np.tile(np.arange(8, dtype=np.float32) * 10 + 5, (8, 1))  # 5 .. 75 along x
    img = np.concatenate([ramp, np.full((8, 8), 42.0, np.float32)], axis=1)  # ramp | flat
    mm = patch_normalize(img, 8, "minmax")
    np.testing.assert_array_equal(mm[0, :8], np.rint(np.arange(8) * 255 / 7).astype(np.uint8))
    assert (mm[:, 8:] == 0).all()  # a flat patch becomes 0
    two = np.where(np.arange(64).reshape(8, 8) % 2 == 0, 10.0, 30.0)  # two levels, std 10
    z = patch_normalize(np.concatenate([two, np.full((8, 8), 7.0)], axis=1), 8, "zscore", 32.0)
    assert set(np.unique(z[:, :8])) == {96, 160} and (z[:, 8:] == 128).all()
    assert patch_normalize(img, 8, "none").dtype == np.uint8


def test_patch_normalize_rejects_bad_sizes() -> None:
    with pytest.raises(ValueError, match="multiple of patch side"):
        patch_normalize(np.zeros((10, 16), np.uint8), 8)
    with pytest.raises(ValueError, match="unknown patch normalization"):
        patch_normalize(np.zeros((8, 8), np.uint8), 8, "bogus")  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 4), st.integers(1, 4))
def test_minmax_patches_span_full_range_unless_flat(seed: int, rows: int, cols: int) -> None:
    img = np.random.default_rng(seed).integers(0, 256, (8 * rows, 8 * cols)).astype(np.uint8)
    out = patch_normalize(img, 8, "minmax").reshape(rows, 8, cols, 8)
    src = img.reshape(rows, 8, cols, 8)
    flat = src.min(axis=(1, 3)) == src.max(axis=(1, 3))
    lo, hi = out.min(axis=(1, 3)), out.max(axis=(1, 3))
    assert (lo == 0).all()
    assert (hi[~flat] == 255).all() and (hi[flat] == 0).all()


def test_config_defaults_are_documented_baseline() -> None:
    cfg = SadConfig()
    assert cfg.size == (64, 32) and cfg.patch == 8 and not cfg.clahe
