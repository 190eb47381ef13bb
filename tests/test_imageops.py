"""General image helpers: luma, validation, resizing, reading files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.errors import DataError
from tubeloc.imageops import INTERPOLATION, as_luma, check_luma, read_image, resize_to, to_luma


@pytest.fixture
def bgr(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 256, (12, 20, 3), dtype=np.uint8)


def test_to_luma_shapes(bgr: np.ndarray) -> None:
    gray = to_luma(bgr)
    assert gray.shape == (12, 20) and gray.dtype == np.uint8
    np.testing.assert_array_equal(gray, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    bgra = np.dstack([bgr, np.full(bgr.shape[:2], 7, np.uint8)])
    np.testing.assert_array_equal(to_luma(bgra), gray)  # alpha ignored
    assert to_luma(gray) is gray
    np.testing.assert_array_equal(to_luma(gray[:, :, None]), gray)
    # known answer: pure blue, green, red pixels (BGR order) -> 0.114, 0.587, 0.299 of 255
    prim = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255]]], np.uint8)
    np.testing.assert_array_equal(to_luma(prim), [[29, 150, 76]])
    f16 = bgr.astype(np.uint16) * 257
    assert to_luma(f16).dtype == np.uint16  # dtype kept, nothing validated


def test_as_luma_validates(bgr: np.ndarray) -> None:
    gray = as_luma(bgr)
    np.testing.assert_array_equal(gray, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    assert as_luma(gray) is gray
    with pytest.raises(ValueError, match="expected a uint8 frame, got float32"):
        as_luma(bgr.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(h, w\) or \(h, w, 3\) frame, got shape \(12, 20, 4\)"):
        as_luma(np.zeros((12, 20, 4), np.uint8))
    with pytest.raises(ValueError, match="got shape"):
        as_luma(np.zeros((0, 5), np.uint8))


def test_check_luma(bgr: np.ndarray) -> None:
    gray = bgr[:, :, 0]
    assert check_luma(gray) is gray
    with pytest.raises(ValueError, match="image must be a 2-D luma image"):
        check_luma(bgr, "image")
    with pytest.raises(ValueError, match="frame must be uint8, got int64"):
        check_luma(gray.astype(np.int64))
    with pytest.raises(ValueError, match="numpy array, got list"):
        check_luma([[1, 2]])  # type: ignore[arg-type]


def test_resize_to_kernels(rng: np.random.Generator) -> None:
    img = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    assert resize_to(img, (64, 48)) is img  # no copy at the size
    np.testing.assert_array_equal(
        resize_to(img, (32, 24)), cv2.resize(img, (32, 24), interpolation=cv2.INTER_AREA)
    )
    np.testing.assert_array_equal(
        resize_to(img, (96, 72)), cv2.resize(img, (96, 72), interpolation=cv2.INTER_LINEAR)
    )
    np.testing.assert_array_equal(
        resize_to(img, (96, 72), enlarge="cubic"),
        cv2.resize(img, (96, 72), interpolation=cv2.INTER_CUBIC),
    )
    for name, flag in INTERPOLATION.items():
        np.testing.assert_array_equal(
            resize_to(img, (40, 20), name), cv2.resize(img, (40, 20), interpolation=flag)
        )
    # by pixel count: wider but much lower is a shrink (INTER_AREA)
    np.testing.assert_array_equal(
        resize_to(img, (80, 8)), cv2.resize(img, (80, 8), interpolation=cv2.INTER_AREA)
    )
    # a constant image stays constant under every kernel
    flat = np.full((10, 10, 3), 77, np.uint8)
    assert (resize_to(flat, (23, 17)) == 77).all()
    with pytest.raises(KeyError):
        resize_to(img, (10, 10), "bogus")  # type: ignore[arg-type]


def test_read_image_modes(tmp_path, bgr: np.ndarray) -> None:
    png = tmp_path / "a.png"
    cv2.imwrite(str(png), bgr)
    np.testing.assert_array_equal(read_image(png), bgr)
    rgb = read_image(png, rgb=True)
    np.testing.assert_array_equal(rgb, bgr[:, :, ::-1])
    assert rgb.flags.c_contiguous
    np.testing.assert_array_equal(read_image(png, "gray"), cv2.imread(str(png), 0))
    bgra = np.dstack([bgr, np.arange(240, dtype=np.uint8).reshape(12, 20)])
    cv2.imwrite(str(tmp_path / "b.png"), bgra)
    got = read_image(tmp_path / "b.png", "unchanged", rgb=True)
    np.testing.assert_array_equal(got, bgra[:, :, [2, 1, 0, 3]])
    gray16 = bgr[:, :, 0].astype(np.uint16) * 257
    cv2.imwrite(str(tmp_path / "c.png"), gray16)
    assert read_image(tmp_path / "c.png", "unchanged").dtype == np.uint16
    assert read_image(tmp_path / "c.png").shape == (12, 20, 3)  # gray file as colour


def test_read_image_errors(tmp_path) -> None:
    with pytest.raises(DataError, match=r"^mask .*nope\.png not found$"):
        read_image(tmp_path / "nope.png", what="mask")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(
        DataError, match=r"^image .*bad\.png is not a readable image: cannot decode image file$"
    ):
        read_image(bad)
