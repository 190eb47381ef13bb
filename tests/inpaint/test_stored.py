"""16-bit and RGBA inputs to ``inpaint run`` / ``clean`` keep their depth and alpha; valid pixels
and the alpha stay bit-exact; formats that cannot hold them are refused (issue 12, item 3)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tubeloc.cli import main
from tubeloc.errors import ConfigError
from tubeloc.inpaint.api import inpaint
from tubeloc.inpaint.stored import check_format, compose, is_plain, working_view

SHAPES = st.sampled_from([(9, 7), (9, 7, 3), (9, 7, 4), (16, 5, 3)])


@settings(max_examples=60, deadline=None)
@given(
    data=st.data(),
    shape=SHAPES,
    dtype=st.sampled_from([np.uint8, np.uint16]),
)
def test_compose_keeps_valid_pixels_alpha_and_depth(data, shape, dtype) -> None:
    stored = data.draw(arrays(dtype, shape))
    hole = data.draw(arrays(np.bool_, shape[:2]))
    view = working_view(stored)
    assert view.dtype == np.uint8 and view.shape == (*shape[:2], 3)
    filled = data.draw(arrays(np.uint8, view.shape))
    out = compose(stored, filled, hole)
    assert out.dtype == stored.dtype and out.shape == stored.shape
    assert np.array_equal(out[~hole], stored[~hole])  # valid pixels bit-exact
    if len(shape) == 3 and shape[2] == 4:
        assert np.array_equal(out[..., 3], stored[..., 3])  # alpha everywhere
    scale = 257 if dtype == np.uint16 else 1
    if len(shape) == 3:
        assert np.array_equal(out[..., :3][hole], filled[hole].astype(dtype) * scale)
    if dtype == np.uint16:  # the 8-bit view rounds the 16-bit value
        assert np.abs(view[..., 0].astype(np.int64) * 257
                      - (stored if len(shape) == 2 else stored[..., 0])).max() <= 128  # fmt: skip


def test_plain_and_formats() -> None:
    assert is_plain(np.zeros((2, 2, 3), np.uint8)) and is_plain(np.zeros((2, 2), np.uint8))
    assert not is_plain(np.zeros((2, 2, 4), np.uint8))
    assert not is_plain(np.zeros((2, 2), np.uint16))
    check_format(np.zeros((2, 2), np.uint16), ".tif", "x")
    with pytest.raises(ConfigError, match="16-bit"):
        check_format(np.zeros((2, 2), np.uint16), ".jpg", "x")
    with pytest.raises(ConfigError, match="alpha"):
        check_format(np.zeros((2, 2, 4), np.uint8), ".jpg", "x")


def _image(tmp_path: Path, kind: str) -> tuple[Path, np.ndarray]:
    """A smooth 48 x 64 image (BGR(A) as OpenCV stores it) of the given kind."""
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.random((48, 64, 3)).astype(np.float32), (0, 0), 3)
    base = cv2.normalize(base, None, 0, 1, cv2.NORM_MINMAX)
    if kind == "rgb16":
        img = (base * 65535).astype(np.uint16)
    elif kind == "gray16":
        img = (base[..., 0] * 65535).astype(np.uint16)
    elif kind == "rgba8":
        img = np.dstack([(base * 255).astype(np.uint8), rng.integers(0, 256, (48, 64), np.uint8)])
    else:  # rgba16
        alpha = rng.integers(0, 65536, (48, 64)).astype(np.uint16)
        img = np.dstack([(base * 65535).astype(np.uint16), alpha])
    path = tmp_path / f"{kind}.png"
    cv2.imwrite(str(path), img)
    return path, img


def _mask(tmp_path: Path) -> Path:
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 20:40] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    return tmp_path / "mask.png"


@pytest.mark.parametrize("kind", ["rgb16", "gray16", "rgba8", "rgba16"])
def test_inpaint_run_keeps_depth_and_alpha(tmp_path: Path, kind: str) -> None:
    path, img = _image(tmp_path, kind)
    mask = _mask(tmp_path)
    out = tmp_path / "out.png"
    assert main(["inpaint", "run", str(path), "--mask", str(mask), "-o", str(out), "-q"]) == 0
    got = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert got.dtype == img.dtype and got.shape == img.shape
    hole = cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE) > 127
    assert np.array_equal(got[~hole], img[~hole])
    if img.ndim == 3 and img.shape[2] == 4:
        assert np.array_equal(got[..., 3], img[..., 3])
    # the fill is the 8-bit method's, scaled: smooth input, so close to the truth
    scale = 257.0 if img.dtype == np.uint16 else 1.0
    color = (got if got.ndim == 2 else got[..., :3]).astype(np.float64) / scale
    truth = (img if img.ndim == 2 else img[..., :3]).astype(np.float64) / scale
    assert np.abs(color[hole] - truth[hole]).mean() < 40
    assert main(["inpaint", "run", str(path), "--mask", str(mask), "-o",
                 str(tmp_path / "out.jpg"), "-q"]) == 2  # fmt: skip


def test_eight_bit_inputs_unchanged(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (48, 64, 3), np.uint8)
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), rgb[:, :, ::-1])
    mask = _mask(tmp_path)
    out = tmp_path / "out.png"
    assert main(["inpaint", "run", str(path), "--mask", str(mask), "-o", str(out), "-q"]) == 0
    hole = cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE) > 127
    expected = inpaint(rgb, hole)
    assert np.array_equal(cv2.imread(str(out))[:, :, ::-1], expected)


def test_clean_keeps_depth_and_alpha(tmp_path: Path) -> None:
    frames, masks = tmp_path / "frames", tmp_path / "masks"
    frames.mkdir()
    masks.mkdir()
    stored = {}
    for kind in ("rgb16", "rgba8"):
        path, img = _image(frames, kind)
        stored[path.stem] = img
    cv2.imwrite(str(masks / "rgb16.png"), cv2.imread(str(_mask(tmp_path))))
    out = tmp_path / "out"
    assert main(["clean", str(frames), "--masks", str(masks), "-o", str(out), "-q"]) == 0
    for stem, img in stored.items():
        got = cv2.imread(str(out / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        assert got.dtype == img.dtype and got.shape == img.shape
    assert np.array_equal(
        cv2.imread(str(out / "rgba8.png"), cv2.IMREAD_UNCHANGED), stored["rgba8"]
    )  # fmt: skip  no mask: copied bit for bit
    code = main(["clean", str(frames), "--masks", str(masks), "-o", str(tmp_path / "j"),
                 "--ext", "jpg", "-q"])  # fmt: skip
    assert code == 2 and not (tmp_path / "j").exists()


@pytest.mark.parametrize("kind", ["rgb8", "gray8", "rgb16", "gray16", "rgba8", "palette_trns"])
def test_header_probe_agrees_with_the_decoder(tmp_path: Path, kind: str) -> None:
    from tubeloc.inpaint.stored import _surely_plain, read_for_inpainting, read_stored

    rng = np.random.default_rng(1)
    path = tmp_path / f"{kind}.png"
    if kind == "palette_trns":
        pil = pytest.importorskip("PIL.Image")
        img = pil.fromarray(rng.integers(0, 4, (8, 8), np.uint8), mode="P")
        img.putpalette([0, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255])
        img.save(path, transparency=0)
    else:
        shape = (8, 8) if kind.startswith("gray") else (8, 8, 4 if "a" in kind[3:] else 3)
        dtype = np.uint16 if kind.endswith("16") else np.uint8
        cv2.imwrite(str(path), rng.integers(0, np.iinfo(dtype).max, shape).astype(dtype))
    plain = is_plain(read_stored(path))
    assert _surely_plain(path) <= plain  # the probe never calls a deep / alpha file plain
    assert _surely_plain(path) == (kind in ("rgb8", "gray8"))
    rgb, stored = read_for_inpainting(path)
    assert rgb.dtype == np.uint8 and rgb.shape == (8, 8, 3) and (stored is None) == plain
