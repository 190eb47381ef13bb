"""Tile-by-tile inpainting of very large images (bounded memory): the hole is filled, every other
pixel is the input's, cells cover every hole pixel; ``inpaint run --tile-above`` uses it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tubeloc.cli import main
from tubeloc.inpaint.api import inpaint
from tubeloc.inpaint.tiled import TiledConfig, cells, inpaint_tiled


@settings(max_examples=50, deadline=None)
@given(
    hole=arrays(np.bool_, st.tuples(st.integers(1, 70), st.integers(1, 70))),
    tile=st.integers(16, 40),
    margin=st.integers(0, 20),
)
def test_only_the_hole_changes_and_all_of_it(hole: np.ndarray, tile: int, margin: int) -> None:
    image = np.full((*hole.shape, 3), 7, np.uint8)
    calls = []

    def fill(window: np.ndarray, window_hole: np.ndarray) -> np.ndarray:
        calls.append(window.shape)
        assert window.shape[:2] == window_hole.shape and window_hole.any()
        return np.where(window_hole[..., None], np.uint8(200), window)

    out = inpaint_tiled(image, hole, fill, TiledConfig(0, tile, margin))
    assert np.array_equal(out[~hole], image[~hole]) and (out[hole] == 200).all()
    assert len(calls) == len(cells(hole, tile))
    assert all(h <= tile + 2 * margin and w <= tile + 2 * margin for h, w, _ in calls)


def test_tiled_telea_is_close_to_whole_image(rng: np.random.Generator) -> None:
    base = cv2.GaussianBlur(rng.random((120, 160, 3)).astype(np.float32), (0, 0), 4)
    image = (cv2.normalize(base, None, 0, 1, cv2.NORM_MINMAX) * 255).astype(np.uint8)
    hole = np.zeros((120, 160), bool)
    hole[30:50, 20:140] = True  # crosses several cells
    whole = inpaint(image, hole)
    tiled = inpaint_tiled(image, hole, lambda im, m: inpaint(im, m), TiledConfig(0, 48, 32))
    assert np.array_equal(tiled[~hole], image[~hole])
    diff = np.abs(tiled.astype(int) - whole.astype(int))[hole]
    assert diff.mean() < 3


def test_bad_config() -> None:
    with pytest.raises(ValueError):
        TiledConfig(tile=4)


def test_inpaint_run_tiles_large_images(tmp_path: Path, rng: np.random.Generator) -> None:
    image = rng.integers(0, 256, (90, 130, 3), np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), image)
    mask = np.zeros((90, 130), np.uint8)
    mask[20:70, 10:120] = 255
    cv2.imwrite(str(tmp_path / "m.png"), mask)
    out = tmp_path / "out.png"
    args = ["inpaint", "run", str(tmp_path / "a.png"), "--mask", str(tmp_path / "m.png")]
    assert main([*args, "-o", str(out), "--tile-above", "1000", "--tile-size", "32"]) == 0
    got = cv2.imread(str(out))
    assert np.array_equal(got[mask == 0], image[mask == 0])
    assert main([*args, "-o", str(tmp_path / "x.png"), "--tile-size", "3"]) == 2
