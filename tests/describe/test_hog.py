from __future__ import annotations

import cv2
import numpy as np
import pytest

import tubeloc.describe.hog as hog
from tubeloc.describe import DESCRIPTORS
from tubeloc.errors import ConfigError

# OpenCV and the numpy path differ by float32 summation order only (observed <= 3e-7).
TOL = 2e-6


@pytest.fixture
def frame(rng) -> np.ndarray:
    """A textured random 640 x 480 luma frame."""
    noise = rng.integers(0, 256, (480, 640)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 2) * 0.7 + 0.3 * noise
    return np.clip(smooth, 0, 255).astype(np.uint8)


def _opencv(image: np.ndarray, layout: hog.HogLayout) -> np.ndarray:
    cv = cv2.HOGDescriptor(
        layout.win_size, layout.block_size, layout.block_stride, layout.cell_size, layout.nbins
    )
    return cv.compute(image, layout.stride, (0, 0)).ravel()


def _real_frame(data_root, traversal: str, index: int) -> np.ndarray:
    path = data_root / "vpr" / "gardens_point" / traversal / f"Image{index:03d}.jpg"
    if not path.is_file():
        pytest.skip(f"GardensPoint frame not found: {path}")
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


# ---- known answers on analytic images ------------------------------------------------------


@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_flat_image_gives_zero_hog(backend) -> None:
    flat = np.full((480, 640), 128, np.uint8)
    assert not hog.hog_compute(flat, hog.FMPR_LAYOUT, backend).any()
    assert not hog.block_grid(flat, step=(8, 8), backend=backend).any()
    stats = hog.fmpr_hog(flat, backend=backend)
    assert not stats.cells.any() and not stats.block_magnitude.any()
    assert np.allclose(stats.bin_shares, 1 / 9)  # no votes: uniform shares, Var(D_b) = 0


def test_vertical_step_edge_votes_horizontal_gradient_only() -> None:
    image = np.zeros((480, 640), np.uint8)
    image[:, 100:] = 255  # edge inside block column 3 (x 96..127)
    stats = hog.fmpr_hog(image)
    # Gradient angle 0 lies where OpenCV's bins 8 (170 deg) and 0 (10 deg) meet: half each.
    assert np.allclose(stats.bin_shares[:, 3], [0.5, 0, 0, 0, 0, 0, 0, 0, 0.5], atol=1e-6)
    # dx = 255 in the two columns next to the edge: M_b = 2 * 32 * 255 / 1024
    assert np.allclose(stats.block_magnitude[:, 3], 2 * 32 * 255 / 1024)
    assert not np.delete(stats.block_magnitude, 3, axis=1).any()
    votes, magnitude = hog.orientation_votes(image, 9)
    assert np.allclose(votes[[0, 8]].sum(axis=0), magnitude)
    assert not votes[1:8].any()


def test_horizontal_step_edge_votes_one_bin() -> None:
    image = np.zeros((480, 640), np.uint8)
    image[200:] = 255  # vertical gradient, 90 deg = the centre of bin 4
    stats = hog.fmpr_hog(image)
    row = 200 // 32
    assert np.allclose(stats.bin_shares[row, :, 4], 1.0)
    block = stats.blocks[row, 5].reshape(4, 4, 9)  # (cell col, cell row, bin)
    assert block[..., 4].sum() > 0 and not np.delete(block, 4, axis=-1).any()


# ---- agreement with OpenCV -------------------------------------------------------------------


@pytest.mark.parametrize(
    "layout",
    [
        hog.FMPR_LAYOUT,
        hog.CALC_LAYOUT,
        hog.HogLayout((64, 96), (16, 16), (8, 8), (8, 8), 9),
        hog.HogLayout((48, 40), (24, 16), (12, 8), (6, 8), 5, (6, 4)),
    ],
    ids=["fmpr", "calc", "dalal-triggs-like", "odd"],
)
def test_numpy_matches_opencv(frame, layout) -> None:
    image = frame if layout is hog.FMPR_LAYOUT else cv2.resize(frame, (160, 120))
    expected = _opencv(image, layout)
    ours = hog.hog_compute(image, layout, "numpy")
    assert ours.shape == expected.shape == (layout.descriptor_size(image.shape[::-1]),)
    assert ours.dtype == np.float32
    assert np.abs(ours - expected).max() < TOL
    assert np.array_equal(hog.hog_compute(image, layout, "opencv"), expected)


def test_layout_sizes_and_default_window_stride(frame) -> None:
    small = cv2.resize(frame, (160, 120))
    assert hog.FMPR_LAYOUT.descriptor_size((640, 480)) == 300 * 144
    # CALC: OpenCV's compute() without a stride steps windows by the cell size (8, 8)
    cv = cv2.HOGDescriptor((16, 32), (16, 16), (16, 16), (8, 8), 2)
    assert cv.compute(small).size == 3648 == hog.CALC_LAYOUT.descriptor_size((160, 120))
    assert hog.CALC_LAYOUT.stride == (8, 8)
    assert hog.calc_hog(frame).shape == (3648,)


@pytest.mark.parametrize("step", [(8, 8), (16, 8)])
def test_block_grid_backends_agree(frame, step) -> None:
    ours = hog.block_grid(frame, step=step, backend="numpy")
    theirs = hog.block_grid(frame, step=step, backend="opencv")
    assert ours.shape == theirs.shape == ((480 - 32) // step[1] + 1, (640 - 32) // step[0] + 1, 144)
    assert np.abs(ours - theirs).max() < TOL


def test_fmpr_hog_layout_and_cell_offsets(frame) -> None:
    stats = hog.fmpr_hog(frame)
    assert stats.blocks.shape == (15, 20, 144) and stats.blocks.dtype == np.float32
    assert stats.cells.shape == (60, 80, 9)
    assert stats.block_magnitude.shape == (15, 20) and stats.bin_shares.shape == (15, 20, 9)
    assert stats.roi().shape == (13, 18, 144)
    assert np.allclose(stats.bin_shares.sum(axis=-1), 1.0, atol=1e-5)
    expected = _opencv(frame, hog.FMPR_LAYOUT).reshape(20, 15, 144).transpose(1, 0, 2)
    assert np.abs(stats.blocks - expected).max() < TOL
    numpy_stats = hog.fmpr_hog(frame, backend="numpy")
    assert np.abs(numpy_stats.blocks - stats.blocks).max() < TOL
    # The tiling blocks are the cell-offset grid taken every 4 cells.
    grid = hog.block_grid(frame, step=(8, 8))
    assert grid.shape == (57, 77, 144)
    assert np.abs(grid[::4, ::4] - stats.blocks).max() < TOL
    # Cell votes add up to the gradient magnitude of each cell; block shares come from them.
    _, magnitude = hog.orientation_votes(frame, 9)
    per_cell = magnitude.reshape(60, 8, 80, 8).sum(axis=(1, 3))
    assert np.allclose(stats.cells.sum(axis=-1), per_cell, rtol=1e-5)
    assert np.allclose(stats.block_magnitude, magnitude.reshape(15, 32, 20, 32).mean((1, 3)))
    block_votes = stats.cells.reshape(15, 4, 20, 4, 9).sum(axis=(1, 3))
    shares = block_votes / block_votes.sum(axis=-1, keepdims=True)
    assert np.allclose(stats.bin_shares, shares, atol=1e-5)


# ---- registered descriptors ------------------------------------------------------------------


@pytest.mark.parametrize(("name", "dim"), [("hog", 234 * 144), ("hog_calc", 3648)])
@pytest.mark.parametrize("backend", ["numpy", "opencv"])
def test_registered_contract(frame, name, dim, backend) -> None:
    d = DESCRIPTORS.create(name, backend=backend)
    assert (d.metric, d.dim, d.dtype) == ("cosine", dim, np.dtype(np.float32))
    vec = d.describe(frame)
    assert vec.shape == (dim,) and vec.dtype == np.float32
    assert np.linalg.norm(vec) == pytest.approx(1.0, abs=1e-5)
    assert d.describe_query(frame).shape == (1, dim)
    other = DESCRIPTORS.create(name, backend="opencv" if backend == "numpy" else "numpy")
    assert np.abs(other.describe(frame) - vec).max() < TOL
    assert d.distances(d.describe_query(frame), vec[None])[0] == pytest.approx(0.0, abs=1e-5)
    assert d.describe(cv2.resize(frame, (960, 540))).shape == (dim,)  # any size is resized
    assert not d.describe(np.zeros((480, 640), np.uint8)).any()  # no gradient: zero vector


def test_hog_roi_is_the_inner_blocks(frame) -> None:
    vec = DESCRIPTORS.create("hog").describe(frame)
    roi = hog.fmpr_hog(frame).roi(1)
    expected = roi.ravel() / np.linalg.norm(roi.ravel())
    assert np.abs(vec - expected).max() < 1e-6
    assert DESCRIPTORS.create("hog", roi_margin=0).dim == 300 * 144


# ---- bad input --------------------------------------------------------------------------------


def test_bad_images() -> None:
    with pytest.raises(ValueError, match="uint8"):
        hog.hog_compute(np.zeros((480, 640), np.float32), hog.FMPR_LAYOUT)
    with pytest.raises(ValueError, match="2-D"):
        hog.fmpr_hog(np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(ValueError, match="smaller than the HOG window"):
        hog.hog_compute(np.zeros((100, 100), np.uint8), hog.FMPR_LAYOUT)
    with pytest.raises(ValueError, match="smaller than the HOG block"):
        hog.block_grid(np.zeros((20, 20), np.uint8))
    with pytest.raises(ValueError, match="backend"):
        hog.block_grid(np.zeros((64, 64), np.uint8), backend="cuda")
    with pytest.raises(ValueError, match="uint8"):
        DESCRIPTORS.create("hog").describe(np.zeros((480, 640), np.int16))


def test_bad_layouts_and_configs() -> None:
    with pytest.raises(ValueError, match="multiple of the cell"):
        hog.HogLayout((64, 64), (20, 20), (10, 10), (8, 8), 9)
    with pytest.raises(ValueError, match="block stride"):
        hog.HogLayout((64, 64), (16, 16), (10, 10), (8, 8), 9)
    with pytest.raises(ValueError, match="nbins"):
        hog.HogLayout((64, 64), (16, 16), (8, 8), (8, 8), 1)
    with pytest.raises(ConfigError, match=r"valid: .*backend"):
        DESCRIPTORS.create("hog", bins=9)
    with pytest.raises(ConfigError, match=r"valid: .*win_size"):
        DESCRIPTORS.create("hog_calc", window=(16, 32))
    with pytest.raises(ConfigError, match="backend"):
        DESCRIPTORS.create("hog", backend="gpu")
    with pytest.raises(ConfigError, match="roi_margin"):
        DESCRIPTORS.create("hog", roi_margin=8)


# ---- real data -------------------------------------------------------------------------------


@pytest.mark.realdata
def test_real_frames_match_opencv(data_root) -> None:
    left = _real_frame(data_root, "day_left", 0)
    work = cv2.resize(left, (640, 480), interpolation=cv2.INTER_AREA)
    expected = _opencv(work, hog.FMPR_LAYOUT)
    assert np.abs(hog.hog_compute(work, hog.FMPR_LAYOUT, "numpy") - expected).max() < TOL
    small = cv2.resize(left, (160, 120), interpolation=cv2.INTER_AREA)
    expected = _opencv(small, hog.CALC_LAYOUT)
    assert np.abs(hog.hog_compute(small, hog.CALC_LAYOUT, "numpy") - expected).max() < TOL


@pytest.mark.realdata
def test_real_same_places_are_closer_on_average(data_root) -> None:
    # Whole-frame HOG is weak under GardensPoint's left/right viewpoint change (single-NN
    # precision ~0.25), so compare averages over five places rather than one pair.
    places = [0, 40, 80, 120, 160]
    d = DESCRIPTORS.create("hog")
    refs = np.stack([d.describe(_real_frame(data_root, "day_left", i)) for i in places])
    queries = np.stack([d.describe(_real_frame(data_root, "day_right", i)) for i in places])
    dist = d.distance_matrix(queries, refs)
    same = np.eye(len(places), dtype=bool)
    assert dist[same].mean() < dist[~same].mean()
