"""OpenCV Telea / Navier–Stokes and scikit-image biharmonic behind the inpainter interface."""

from __future__ import annotations

import numpy as np
import pytest

from tubeloc.inpaint.classical import CLASSICAL, check_batch

METHODS = ("telea", "ns", "biharmonic")


def _gradient(h: int = 40, w: int = 48) -> np.ndarray:
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    return np.stack([rows / h, cols / w, 0.5 + 0 * rows], axis=2).astype(np.float32)


@pytest.mark.parametrize("name", METHODS)
def test_contract_and_smooth_fill(name: str) -> None:
    inpainter = CLASSICAL.create(name)
    assert inpainter.name == name and inpainter.native_size is None and inpainter.multiple == 1
    truth = np.stack([_gradient(), _gradient()[::-1].copy()])
    masks = np.zeros(truth.shape[:3], bool)
    masks[0, 10:20, 12:30] = True
    masks[1, 5:9, 5:40] = True
    given = np.where(masks[..., None], 0.0, truth).astype(np.float32)
    out = inpainter(given, masks)
    assert out.shape == truth.shape and out.dtype == np.float32
    assert np.array_equal(out[~masks], given[~masks])  # valid pixels exact
    err = np.abs(out - truth)[masks].mean()
    assert err < 0.06, err  # a linear ramp is easy for every method
    assert np.abs(given - truth)[masks].mean() > 0.3  # ... and the hole was really empty


@pytest.mark.parametrize("name", METHODS)
def test_empty_mask_is_identity(name: str) -> None:
    images = _gradient()[None]
    out = CLASSICAL.create(name)(images, np.zeros(images.shape[:3], bool))
    assert np.array_equal(out, images)


def test_biharmonic_beats_telea_on_a_quadratic() -> None:
    rows, cols = np.mgrid[0:48, 0:48].astype(np.float32) / 48
    field = (0.2 + 0.6 * (rows - 0.5) ** 2 + 0.5 * cols * rows).astype(np.float32)
    truth = np.repeat(field[None, :, :, None], 3, axis=3)
    masks = np.zeros((1, 48, 48), bool)
    masks[0, 16:32, 16:32] = True
    errors = {n: np.abs(CLASSICAL.create(n)(truth, masks) - truth)[masks].mean() for n in METHODS}
    assert errors["biharmonic"] < errors["telea"]


def test_options_and_bad_input() -> None:
    assert CLASSICAL.create("telea", radius=7).config.radius == 7
    with pytest.raises(ValueError, match="radius"):
        CLASSICAL.create("ns", radius=0)
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
        check_batch(np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match="float"):
        check_batch(np.zeros((1, 4, 4, 3), np.uint8), np.zeros((1, 4, 4), bool))
    with pytest.raises(ValueError, match="masks must be"):
        check_batch(np.zeros((1, 4, 4, 3), np.float32), np.zeros((1, 4, 5), bool))
    assert CLASSICAL.names() == sorted(METHODS + EXEMPLAR)
    with pytest.raises(ValueError, match="quality"):
        CLASSICAL.create("fsr", quality="perfect")


EXEMPLAR = ("shiftmap", "fsr")  # OpenCV contrib xphoto (the core OpenCV build)


@pytest.mark.parametrize("name", EXEMPLAR)
def test_exemplar_methods_contract(name: str) -> None:
    inpainter = CLASSICAL.create(name)
    assert inpainter.native_size is None and inpainter.multiple == 1
    rng = np.random.default_rng(0)
    # a repeating texture: what exemplar methods are for
    tile = rng.random((8, 8, 3)).astype(np.float32)
    truth = np.tile(tile, (6, 6, 1))[None]
    masks = np.zeros((1, 48, 48), bool)
    masks[0, 18:28, 18:30] = True
    given = np.where(masks[..., None], 0.0, truth).astype(np.float32)
    out = inpainter(given, masks)
    assert out.shape == truth.shape and out.dtype == np.float32
    assert np.array_equal(out[~masks], given[~masks])
    assert np.abs(out - truth)[masks].mean() < np.abs(given - truth)[masks].mean()
    assert np.array_equal(inpainter(truth, np.zeros_like(masks)), truth)
