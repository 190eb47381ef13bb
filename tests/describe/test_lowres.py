from __future__ import annotations

import cv2
import numpy as np
import pytest

import tubeloc.describe.lowres as lowres
from tubeloc.describe import DESCRIPTORS, l1_distances
from tubeloc.errors import ConfigError


@pytest.fixture
def frame(rng) -> np.ndarray:
    """A smooth random 640 x 480 luma frame (texture at several scales, like a real scene)."""
    noise = rng.integers(0, 256, (480, 640)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 3) + 0.3 * cv2.GaussianBlur(noise, (0, 0), 12)
    smooth = (smooth - smooth.min()) / (smooth.max() - smooth.min()) * 255
    return smooth.astype(np.uint8)


# ---- patch_normalize -----------------------------------------------------------------------


def test_patch_normalize_ramp_and_flat_patch() -> None:
    ramp = np.arange(10, 74, dtype=np.uint8).reshape(8, 8)  # one patch, values 10..73
    image = np.concatenate([ramp, np.full((8, 8), 77, np.uint8)], axis=1)
    out = lowres.patch_normalize(image, 8)
    expected = np.rint(255.0 * (ramp.astype(np.float64) - 10) / 63).astype(np.uint8)
    assert out.dtype == np.uint8 and out.shape == (8, 16)
    assert np.array_equal(out[:, :8], expected)
    assert out[0, 0] == 0 and out[7, 7] == 255
    assert np.all(out[:, 8:] == 0)  # a flat patch becomes 0


def test_patch_normalize_removes_affine_illumination(rng) -> None:
    image = rng.integers(0, 100, (16, 24), dtype=np.uint8)
    brighter = image * 2 + 10  # per patch p' is invariant to a*p + b, a > 0
    assert np.array_equal(lowres.patch_normalize(image), lowres.patch_normalize(brighter))


def test_patch_normalize_batch_equals_single(rng) -> None:
    batch = rng.random((3, 16, 32)) * 255
    out = lowres.patch_normalize(batch, 4)
    assert out.shape == (3, 16, 32) and out.dtype == np.uint8
    for k in range(3):
        assert np.array_equal(out[k], lowres.patch_normalize(batch[k], 4))


@pytest.mark.parametrize(
    ("images", "match"),
    [
        (np.zeros(64, np.uint8), "must be"),
        (np.zeros((2, 2, 8, 8), np.uint8), "must be"),
        (np.zeros((12, 16), np.uint8), "multiples of the patch side"),
        (np.zeros((8, 8), np.complex64), "real dtype"),
    ],
)
def test_patch_normalize_bad_input(images, match) -> None:
    with pytest.raises(ValueError, match=match):
        lowres.patch_normalize(images, 8)


# ---- apd and shifts ------------------------------------------------------------------------


def test_apd_known_answers(rng) -> None:
    a = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    assert lowres.apd(a, a) == 0.0
    assert lowres.apd(np.zeros((4, 4), np.uint8), np.full((4, 4), 255, np.uint8)) == 255.0
    b = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    # eq. 3.1 by hand, and the vectorized distance gives the same number
    assert lowres.apd(a, b) == pytest.approx(np.abs(a.astype(int) - b).sum() / (48 * 64))
    assert l1_distances(a.ravel(), b.ravel())[0, 0] == pytest.approx(lowres.apd(a, b), rel=1e-6)
    with pytest.raises(ValueError, match="equal shapes"):
        lowres.apd(a, b[:, :32])


def test_shift_grid() -> None:
    grid = lowres.shift_grid(5, 5)
    assert grid.shape == (9, 2)
    assert set(grid[:, 0].tolist()) == {-5, 0, 5}
    assert grid[len(grid) // 2].tolist() == [0, 0]
    assert lowres.shift_grid(5, 1).shape == (121, 2)
    assert lowres.shift_grid(5, 2)[:, 1].max() == 4  # the grid never leaves [-s, s]
    assert lowres.shift_grid(0, 3).tolist() == [[0, 0]]
    with pytest.raises(ValueError, match="step"):
        lowres.shift_grid(5, 0)
    with pytest.raises(ValueError, match="max_shift"):
        lowres.shift_grid(-1, 1)


# ---- region cutting --------------------------------------------------------------------------


def test_region_descriptors_match_opencv_area_resize(frame) -> None:
    region = lowres.RegionSpec.whole_frame()
    shifts = lowres.shift_grid(5, 5)
    out = lowres.region_descriptors(frame, region, shifts)
    assert out.shape == (9, 3072) and out.dtype == np.uint8
    for row, (dr, dc) in zip(out, shifts, strict=True):
        cut = frame[5 + dr : 475 + dr, 5 + dc : 635 + dc].astype(np.float32)
        small = cv2.resize(cut, (64, 48), interpolation=cv2.INTER_AREA)
        expected = lowres.patch_normalize(small).ravel().astype(int)
        diff = np.abs(row.astype(int) - expected)
        assert diff.max() <= 1  # rounding ties only
        assert np.mean(diff > 0) < 0.01


def test_region_shift_must_stay_inside_frame(frame) -> None:
    region = lowres.RegionSpec.whole_frame()
    with pytest.raises(ValueError, match="leaves the 640x480 frame"):
        lowres.region_descriptors(frame, region, np.array([[6, 0]]))
    with pytest.raises(ValueError, match="integer array"):
        lowres.region_descriptors(frame, region, np.array([[0.5, 0.0]]))
    with pytest.raises(ValueError, match="multiple of the patch side"):
        lowres.RegionSpec(0, 0, 64, 256, 16, 60)


# ---- the registered descriptor -----------------------------------------------------------------


def test_lowres_contract(frame) -> None:
    d = DESCRIPTORS.create("lowres")
    assert (d.metric, d.dim, d.dtype) == ("l1", 3072, np.dtype(np.uint8))
    ref = d.describe(frame)
    query = d.describe_query(frame)
    assert ref.shape == (3072,) and ref.dtype == np.uint8
    assert query.shape == (9, 3072) and query.dtype == np.uint8
    assert np.array_equal(query[4], ref)  # the middle shift is the zero shift
    assert d.distances(query, ref[None])[0] == 0.0
    # other frame sizes are resized to 640 x 480 first
    assert d.describe(cv2.resize(frame, (960, 540))).shape == (3072,)


def test_shift_search_finds_a_known_shift(frame) -> None:
    d = DESCRIPTORS.create("lowres")  # shifts -5, 0, 5 px
    moved = np.roll(frame, 5, axis=1)  # the scene 5 px further right
    ref = d.describe(frame)
    query = d.describe_query(moved)
    per_shift = l1_distances(query, ref[None])[:, 0]
    assert per_shift.min() == 0.0
    assert d.shifts[int(np.argmin(per_shift))].tolist() == [0, 5]
    still = DESCRIPTORS.create("lowres", max_shift=0)
    assert still.describe_query(moved).shape == (1, 3072)
    assert still.distances(still.describe_query(moved), ref[None])[0] > 5.0


@pytest.mark.parametrize(
    "bad",
    [np.zeros((480, 640), np.float32), np.zeros((480, 640, 3), np.uint8), [[0, 1], [2, 3]]],
)
def test_lowres_bad_frame(bad) -> None:
    with pytest.raises(ValueError, match=r"uint8|2-D|numpy array"):
        DESCRIPTORS.create("lowres").describe(bad)


def test_lowres_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"valid: .*shift_step"):
        DESCRIPTORS.create("lowres", shift=3)
    with pytest.raises(ConfigError, match="border"):
        DESCRIPTORS.create("lowres", max_shift=6)
    with pytest.raises(ConfigError, match="patch"):
        DESCRIPTORS.create("lowres", out_size=(60, 48))
    assert DESCRIPTORS.create("lowres", shift_step="1").shifts.shape == (121, 2)


@pytest.mark.realdata
def test_gardens_point_same_place_is_closer(data_root) -> None:
    root = data_root / "vpr" / "gardens_point"
    paths = [root / "day_left" / "Image000.jpg", root / "day_right" / "Image000.jpg"]
    paths.append(root / "day_right" / "Image100.jpg")
    if not all(p.is_file() for p in paths):
        pytest.skip(f"GardensPoint frames not found under {root}")
    left, right_same, right_other = (cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths)
    d = DESCRIPTORS.create("lowres")
    ref = d.describe(left)
    same = d.distances(d.describe_query(right_same), ref[None])[0]
    other = d.distances(d.describe_query(right_other), ref[None])[0]
    assert same < other
