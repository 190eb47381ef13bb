"""FMPR key-frame analysis with HOG feature patches (fmpr.md §6, eq. 3.9-3.16)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.describe.base import cosine_distances
from tubeloc.describe.hog import fmpr_hog
from tubeloc.route.fmpr.model import patch_shifts, patch_vector
from tubeloc.route.fmpr.patches import (
    GlobalStatistic,
    bottom_weights,
    cell_blocks,
    cell_histograms,
    cut_effective,
    global_effectiveness,
    group_patches,
    local_effectiveness,
    mixed_effectiveness,
    roi_mask,
    search_positions,
    shifted_patch_vectors,
    tau_from_distances,
)

GRID = (15, 20)


def _texture(rng: np.random.Generator, shape=(480, 640), blur=3.0) -> np.ndarray:
    """A smooth random texture (rich gradients in every block), ``uint8``."""
    noise = rng.random(shape).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), blur)
    smooth = (smooth - smooth.min()) / (smooth.max() - smooth.min())
    return (255 * smooth).astype(np.uint8)


# ---- local effectiveness (eq. 3.9-3.10) -----------------------------------------------------


def test_local_effectiveness_one_bin_vs_uniform_votes() -> None:
    shares = np.full((1, 3, 9), 1.0 / 9.0)
    shares[0, 0] = np.eye(9)[4]  # all votes in one bin: Var(D) = ((8/9)^2 + 8/81) / 8 = 1/9
    shares[0, 2] = np.eye(9)[0]
    magnitude = np.array([[2.0, 2.0, 1.0]])
    roi = np.ones((1, 3), bool)
    e = local_effectiveness(magnitude, shares, np.ones((1, 3)), roi)
    # E_L = M * Var * w: [2/9, 0, 1/9], divided by the max
    assert e.dtype == np.float32
    assert e[0].tolist() == pytest.approx([1.0, 0.0, 0.5])
    # w_b scales it
    e = local_effectiveness(magnitude, shares, np.array([[1.0, 1.0, 4.0]]), roi)
    assert e[0].tolist() == pytest.approx([0.5, 0.0, 1.0])
    # outside the RoI: NaN; a frame without gradient: zeros, not NaN
    e = local_effectiveness(magnitude, shares, np.ones((1, 3)), np.array([[True, True, False]]))
    assert np.isnan(e[0, 2]) and e[0, :2].tolist() == pytest.approx([1.0, 0.0])
    e = local_effectiveness(np.zeros((1, 3)), shares, np.ones((1, 3)), roi)
    assert e.tolist() == [[0.0, 0.0, 0.0]]


def test_local_effectiveness_prefers_regular_texture_on_an_image(rng) -> None:
    image = np.full((480, 640), 128, np.uint8)
    stripes = ((np.arange(32) // 4) % 2 * 200 + 20).astype(np.uint8)
    image[64:96, 64:96] = stripes[None, :]  # block (2, 2): vertical stripes, one orientation
    image[64:96, 160:192] = rng.integers(0, 256, (32, 32))  # block (2, 5): all orientations
    hog = fmpr_hog(image)
    roi = roi_mask(GRID)
    e = local_effectiveness(hog.block_magnitude, hog.bin_shares, np.ones(GRID), roi)
    assert e[2, 2] == pytest.approx(1.0)
    assert 0 < e[2, 5] < 0.5
    assert e[7, 10] == 0.0  # flat


def test_bottom_weights_grow_towards_the_bottom() -> None:
    w = bottom_weights(GRID, 0.5, 1.0)
    assert w.shape == GRID
    assert w[1, 0] == pytest.approx(0.5) and w[13, 7] == pytest.approx(1.0)
    assert w[0, 3] == w[1, 3] and w[14, 3] == w[13, 3]
    assert np.all(np.diff(w[1:14, 0]) > 0)


def test_roi_is_234_of_300_blocks() -> None:
    assert roi_mask(GRID).sum() == 234
    with pytest.raises(ValueError):
        roi_mask((2, 2), 1)


# ---- the cell grid and our block construction -----------------------------------------------


def test_cell_histograms_equal_fmpr_hog_cells(rng) -> None:
    image = _texture(rng)
    cells = cell_histograms(image)
    assert cells.shape == (60, 80, 9) and cells.dtype == np.float32
    assert np.allclose(cells, fmpr_hog(image).cells, rtol=1e-5, atol=1e-2)


def test_cell_blocks_are_unit_vectors_of_16_cells(rng) -> None:
    cells = rng.random((6, 7, 9)).astype(np.float32)
    cells[2:6, 3:7] = 0.0  # the block at (2, 3) has no vote
    out = cell_blocks(cells, np.array([[0, 0], [1, 2], [2, 3]]))
    assert out.shape == (3, 144)
    assert np.linalg.norm(out[:2], axis=1) == pytest.approx([1.0, 1.0])
    assert not out[2].any()
    # one block by hand: cells row-major then bins, L2-Hys (eps 0.1 * 144, clip 0.2), unit
    v = cells[1:5, 2:6].reshape(-1).astype(np.float64)
    v = np.minimum(v / (np.linalg.norm(v) + 14.4), 0.2)
    assert out[1] == pytest.approx(v / np.linalg.norm(v), abs=1e-6)
    many = cell_blocks(np.stack([cells, 2 * cells]), np.array([[1, 2]]))
    assert many.shape == (1, 2, 144)


def test_cosine_distance_eq_3_11_in_the_global_statistic(rng) -> None:
    key = rng.random((1, 60, 80, 9)).astype(np.float32)
    frames = rng.random((3, 60, 80, 9)).astype(np.float32)
    stats = GlobalStatistic(key, GRID, search=0)
    c = stats.distances(frames)  # (1 key, 234 blocks, 3 frames)
    _, cells = search_positions(GRID, search=0)
    p = cell_blocks(key[0], cells[:, 0])
    q = cell_blocks(frames, cells[:, 0])  # (234, 3, 144)
    for i in range(3):
        expected = np.diag(cosine_distances(p, q[:, i]))  # C = 1 - p.q / (|p| |q|)
        assert c[0, :, i] == pytest.approx(expected, abs=1e-5)


def test_search_finds_a_block_displaced_by_one_cell(rng) -> None:
    key = rng.random((60, 80, 9)).astype(np.float32)
    moved = np.roll(key, (1, -1), axis=(0, 1))[None]  # content one cell down, one cell left
    c_search = GlobalStatistic(key[None], GRID, search=2).distances(moved)
    c_fixed = GlobalStatistic(key[None], GRID, search=0).distances(moved)
    assert c_search.max() < 1e-5  # every RoI block is found at (+1, -1) cells
    assert c_fixed.min() > 0.01
    assert search_positions(GRID)[1].shape == (234, 25, 2)
    with pytest.raises(ValueError, match="leaves the frame"):
        search_positions(GRID, margin=1, search=5)


def test_streamed_statistic_equals_the_full_matrix(rng) -> None:
    key = rng.random((2, 60, 80, 9)).astype(np.float32)
    frames = rng.random((7, 60, 80, 9)).astype(np.float32)
    use = np.ones((2, 7), bool)
    use[1, :3] = False  # key frame 1 leaves out its neighbourhood (frames 0-2)
    stats = GlobalStatistic(key, GRID)
    stats.add(frames[:4], use[:, :4])
    stats.add(frames[4:], use[:, 4:])
    c = GlobalStatistic(key, GRID).distances(frames)
    assert stats.count.tolist() == [7, 4]
    assert stats.tau()[0] == pytest.approx(tau_from_distances(c[0]), rel=1e-6)
    assert stats.tau()[1] == pytest.approx(tau_from_distances(c[1][:, 3:]), rel=1e-6)


def test_tau_and_global_effectiveness_eq_3_12_to_3_16() -> None:
    c = np.array(
        [
            [0.2, 0.4, 0.6],  # AVG 0.4, VAR 0.04 -> tau 0.1
            [0.5, 0.5, 0.8],  # AVG 0.6, VAR 0.03 -> tau 0.05
            [0.9, 0.9, 0.9],  # VAR 0 -> tau 0
        ]
    )
    tau = tau_from_distances(c)
    assert tau == pytest.approx([0.1, 0.05, 0.0])
    # E_G = min tau / tau: the block without a gradient in the key frame (valid False) gets 0
    # and is not the minimum; a valid block with tau 0 gets 1.
    assert global_effectiveness(tau[:2], np.array([True, True])) == pytest.approx([0.5, 1.0])
    e = global_effectiveness(tau, np.array([True, True, False]))
    assert e == pytest.approx([0.5, 1.0, 0.0])
    e = global_effectiveness(tau, np.array([True, True, True]))
    assert e == pytest.approx([0.5, 1.0, 1.0])
    assert global_effectiveness(np.array([np.nan, 0.2]), np.array([True, True])).tolist() == [
        0.0,
        1.0,
    ]


def test_mixed_effectiveness_is_normalized() -> None:
    e_l = np.array([[np.nan, 0.5, 1.0]])
    e_g = np.array([[np.nan, 1.0, 0.25]])
    e = mixed_effectiveness(e_l, e_g)
    assert np.isnan(e[0, 0]) and e[0, 1:].tolist() == pytest.approx([1.0, 0.5])


# ---- effective blocks and patches ------------------------------------------------------------


def test_cut_at_the_first_small_drop() -> None:
    e = np.full((3, 4), np.nan)
    values = [1.0, 0.5, 0.3, 0.2995, 0.1, 0.05]  # drops 0.5, 0.2, 0.0005 (< 0.001): cut after 0.3
    e.flat[[5, 1, 6, 2, 9, 10]] = values
    out = cut_effective(e, 0.001)
    assert sorted(np.flatnonzero(out).tolist()) == [1, 5, 6]
    # a larger cut-off stops earlier: drop 0.2 < 0.25 -> blocks 1.0 and 0.5
    assert sorted(np.flatnonzero(cut_effective(e, 0.25)).tolist()) == [1, 5]
    # first drop already small: only the best block
    e2 = np.array([[1.0, 0.9995, 0.2]])
    assert cut_effective(e2, 0.001).tolist() == [[True, False, False]]
    # blocks without any feature are never effective
    assert cut_effective(np.array([[1.0, 0.0, 0.0]]), 0.001).tolist() == [[True, False, False]]
    assert not cut_effective(np.full((2, 2), np.nan)).any()


def test_grouping_l_shape_is_one_patch_diagonal_is_two() -> None:
    mask = np.zeros(GRID, bool)
    mask[2, 2] = mask[3, 2] = mask[3, 3] = True  # L-shape
    mask[8, 8] = mask[9, 9] = True  # diagonal neighbours
    patches = group_patches(mask)
    assert len(patches) == 3
    (bbox, blocks), second, third = patches
    assert bbox == (2, 2, 4, 4) and blocks.tolist() == [[2, 2], [3, 2], [3, 3]]
    assert second[0] == (8, 8, 9, 9) and third[0] == (9, 9, 10, 10)
    assert group_patches(np.zeros(GRID, bool)) == []


def test_169_shifts_zero_version_equals_patch_vector(rng) -> None:
    frame = _texture(rng)
    bbox = (160, 192, 224, 256)  # blocks (5, 6)-(6, 7): a 2 x 2 patch
    versions = shifted_patch_vectors(frame, bbox)
    assert versions.shape == (169, 4 * 144) and versions.dtype == np.float32
    zero = int(np.flatnonzero((patch_shifts() == 0).all(axis=1))[0])
    assert zero == 84
    assert np.array_equal(versions[zero], patch_vector(frame, bbox))
    assert np.linalg.norm(versions, axis=1) == pytest.approx(np.ones(169), abs=1e-5)


@pytest.mark.parametrize("offset", [(8, 8), (0, -12), (-24, 4)])
def test_best_version_recovers_the_shift(rng, offset) -> None:
    frame = _texture(rng)
    bbox = (192, 256, 256, 320)
    versions = shifted_patch_vectors(frame, bbox)
    # The query shows at the patch's place what the key frame shows `offset` px further on
    # (the scene moved by -offset in the image).
    dy, dx = offset
    warp = np.array([[1, 0, -dx], [0, 1, -dy]], np.float32)
    query = cv2.warpAffine(frame, warp, (640, 480), borderMode=cv2.BORDER_REFLECT)
    best = int(np.argmax(versions @ patch_vector(query, bbox)))
    assert patch_shifts()[best].tolist() == [dy, dx]
