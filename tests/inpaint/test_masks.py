"""Mask generators, mask I/O utilities and the data split."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint import data
from tubeloc.inpaint.mask_io import as_mask, dilate, feather, match_size, read_mask
from tubeloc.inpaint.masks import MASKS, ca_step, generate, hole_ratio, mask_set

GENERATED = ("rect", "freeform", "ca")
# Hole-ratio bounds per kind: rect from 30–70 % sides (0.3² .. 0.7², ± rounding), CA from its
# config's rejection bounds, free-form: non-empty and never nearly the whole image.
BOUNDS = {"rect": (0.085, 0.495), "ca": (0.10, 0.70), "freeform": (1e-4, 0.8)}


@pytest.mark.parametrize("kind", GENERATED)
def test_shape_dtype_and_ratio_bounds(kind: str) -> None:
    masks = mask_set(kind, 40, 96, 128, seed=3)
    lo, hi = BOUNDS[kind]
    for m in masks:
        assert m.shape == (96, 128) and m.dtype == bool
        assert lo <= hole_ratio(m) <= hi
    assert len({m.tobytes() for m in masks}) > 30  # not all alike


@pytest.mark.parametrize("kind", GENERATED)
def test_reproducible_from_seed(kind: str) -> None:
    a = generate(kind, 64, 80, np.random.default_rng(7))
    b = generate(kind, 64, 80, np.random.default_rng(7))
    c = generate(kind, 64, 80, np.random.default_rng(8))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # a set's first masks do not depend on its length
    first = mask_set(kind, 3, 32, 32, seed=1)
    longer = mask_set(kind, 6, 32, 32, seed=1)
    assert all(np.array_equal(x, y) for x, y in zip(first, longer[:3], strict=True))


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(GENERATED),
    seed=st.integers(0, 2**31),
    height=st.integers(9, 70),
    width=st.integers(9, 70),
)
def test_property_reproducible_any_size(kind: str, seed: int, height: int, width: int) -> None:
    a = generate(kind, height, width, np.random.default_rng(seed))
    b = generate(kind, height, width, np.random.default_rng(seed))
    assert a.shape == (height, width) and np.array_equal(a, b)


def test_rect_is_one_rectangle_with_sides_in_range() -> None:
    for m in mask_set("rect", 30, 100, 200, seed=0):
        rows, cols = np.nonzero(m)
        h, w = np.ptp(rows) + 1, np.ptp(cols) + 1
        assert m.sum() == h * w  # filled box
        assert 30 <= h <= 70 and 60 <= w <= 140


def test_ca_step_majority_rule() -> None:
    state = np.zeros((5, 5), bool)
    state[1:4, 1:4] = True
    out = ca_step(state, threshold=5)
    assert out[2, 2] and out[1, 2] and not out[0, 0]
    assert not ca_step(np.eye(5, dtype=bool), threshold=5).any()


def test_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="unknown mask kind 'box'"):
        generate("box", 10, 10, rng)
    with pytest.raises(ConfigError, match="unknown config key"):
        generate("rect", 10, 10, rng, side=0.5)
    with pytest.raises(ConfigError):
        generate("rect", 10, 10, rng, min_side=0.8, max_side=0.2)
    with pytest.raises(ValueError, match="Generator"):
        generate("rect", 10, 10, 42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="positive"):
        generate("rect", 0, 10, rng)
    assert set(GENERATED) | {"file"} <= set(MASKS.names())


def _write(path: Path, array: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), array)
    return path


def test_file_masks(tmp_path: Path) -> None:
    folder = tmp_path / "masks"
    folder.mkdir()
    for i in range(3):
        m = np.zeros((40, 40), np.uint8)
        m[: 10 * (i + 1)] = 255
        _write(folder / f"{i}.png", m)
    rng = np.random.default_rng(0)
    masks = [generate("file", 20, 30, rng, folder=str(folder)) for _ in range(10)]
    assert all(m.shape == (20, 30) for m in masks)
    assert {round(hole_ratio(m), 2) for m in masks} <= {0.25, 0.5, 0.75}
    inverted = generate("file", 40, 40, np.random.default_rng(0), folder=str(folder), invert=True)
    plain = generate("file", 40, 40, np.random.default_rng(0), folder=str(folder))
    assert np.array_equal(inverted, ~plain)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="holds no images"):
        generate("file", 8, 8, rng, folder=str(tmp_path / "empty"))
    with pytest.raises(DataError, match="not found"):
        generate("file", 8, 8, rng, folder=str(tmp_path / "nope"))
    with pytest.raises(ConfigError, match="folder"):
        generate("file", 8, 8, rng)


# ---- mask I/O ----------------------------------------------------------------------------------


def test_polarity_threshold_and_dtypes() -> None:
    gray = np.array([[0, 100, 130, 255]], np.uint8)
    assert as_mask(gray).tolist() == [[False, False, True, True]]
    assert as_mask(gray, invert=True).tolist() == [[True, True, False, False]]
    assert as_mask(gray, threshold=0.2).tolist() == [[False, True, True, True]]
    assert as_mask(np.array([[0.0, 0.9]], np.float32)).tolist() == [[False, True]]
    assert as_mask(np.array([[0, 40000]], np.uint16)).tolist() == [[False, True]]
    assert as_mask(np.array([[0, 1]], np.int64)).tolist() == [[False, True]]
    rgb = np.zeros((1, 2, 3), np.uint8)
    rgb[0, 1] = 255
    assert as_mask(rgb).tolist() == [[False, True]]
    with pytest.raises(ValueError, match="mask must be"):
        as_mask(np.zeros((2, 2, 2, 2)))


def test_alpha_channel_masks(tmp_path: Path) -> None:
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., 3] = 255
    rgba[:2, :, 3] = 0  # transparent top half = the hole
    path = _write(tmp_path / "cut.png", rgba)  # BGRA on disk
    assert read_mask(path).sum() == 8 and read_mask(path)[:2].all()
    # an RGBA mask with varying colour uses the colour, not the alpha
    rgba2 = np.zeros((4, 4, 4), np.uint8)
    rgba2[..., 3] = 255
    rgba2[:, :1, :3] = 255
    assert as_mask(rgba2).sum() == 4


def test_antialiased_jpeg_mask(tmp_path: Path) -> None:
    m = np.zeros((64, 64), np.uint8)
    cv2.circle(m, (32, 32), 15, 255, -1, lineType=cv2.LINE_AA)
    path = tmp_path / "m.jpg"
    cv2.imwrite(str(path), m, [cv2.IMWRITE_JPEG_QUALITY, 60])
    read = read_mask(path)
    assert abs(read.sum() - np.pi * 15**2) < 60  # compression noise does not add stray holes
    assert not read[:10].any()


def test_read_mask_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not found"):
        read_mask(tmp_path / "missing.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(DataError, match="not a readable image"):
        read_mask(bad)


def test_size_mismatch_dilate_feather() -> None:
    m = np.zeros((10, 20), bool)
    m[4:6, 8:12] = True
    with pytest.raises(DataError, match=r"20×10 but the image is 40×20.*--resize-mask"):
        match_size(m, (20, 40, 3))
    big = match_size(m, (20, 40, 3), resize=True)
    assert big.shape == (20, 40) and big.sum() == 4 * m.sum()
    grown = dilate(m, 2)
    assert grown.sum() > m.sum() and grown[m].all()
    assert np.array_equal(dilate(m, 0), m)
    w = feather(m, 3)
    assert w.dtype == np.float32 and (w[m] == 1).all()
    assert 0 < w[4, 6] < 1 and w[0, 0] == 0
    assert np.array_equal(feather(m, 0), m.astype(np.float32))
    with pytest.raises(ValueError):
        dilate(m, -1)


# ---- data split --------------------------------------------------------------------------------


def _fake_tree(root: Path) -> None:
    img = np.full((8, 8, 3), 100, np.uint8)

    def put(rel: str, value: int = 100) -> None:
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), np.full_like(img, value))

    for i in range(3):
        put(f"train/camvid/train/t{i}.png", i)
        put(f"train/camvid/val/v{i}.png", 10 + i)
    for i in range(12):
        put(f"train/davis2016/JPEGImages/seq/{i:05d}.jpg", 20)
    for i in range(20):
        put(f"train/intel_scenes/street/{i:03d}.jpg", 30 + i)
    put("train/road_videos/lanes/a.jpg", 60)
    (root / "train/road_videos/v.mp4").write_bytes(b"")
    put("images/gmcnn/places2_256x256/001.png", 70)
    put("images/migan/places2_512_object/images/001.png", 70)  # byte-identical duplicate
    put("images/ade20k_aim2020/gin/ade20k/train/a/x.jpg", 80)
    put("images/ade20k_aim2020/gin/ade20k/train/a/x_seg.png", 81)
    put("images/ffhq/00001.png", 90)


def test_split_on_a_fake_tree(tmp_path: Path) -> None:
    _fake_tree(tmp_path)
    train = data.train_files(tmp_path)
    groups = data.test_groups(tmp_path)
    names = [p.name for p in train]
    assert names.count("00000.jpg") == 1 and "00005.jpg" in names and "00001.jpg" not in names
    intel_train = [p for p in train if "intel" in str(p)]
    assert len(intel_train) == 18 and len(groups["intel_test"]) == 2
    assert len(groups["camvid_val"]) == 3
    assert len(groups["scenes_ood"]) == 2  # duplicate and *_seg dropped
    assert len(groups["faces"]) == 1
    assert not set(train) & {p for g in groups.values() for p in g}
    assert not any(p.suffix == ".mp4" for p in train)
    assert len(data.test_files(tmp_path)) == 7
    assert data.test_files(tmp_path, ["faces"])[0].name == "00001.png"
    assert data.train_files(tmp_path.parent / tmp_path.name) == train
    with pytest.raises(DataError, match="unknown test group"):
        data.test_files(tmp_path, ["nope"])
    with pytest.raises(DataError, match="not the inpainting data folder"):
        data.train_files(tmp_path / "images" / "ffhq")


def test_load_image(tmp_path: Path) -> None:
    bgr = np.zeros((20, 40, 3), np.uint8)
    bgr[:, :, 2] = 255  # red in BGR
    bgr[:, :10] = 0
    path = _write(tmp_path / "a.png", bgr)
    rgb = data.load_image(path)
    assert rgb.dtype == np.float32 and rgb.shape == (20, 40, 3) and rgb[0, 20, 0] == 1.0
    square = data.load_image(path, 16)
    assert square.shape == (16, 16, 3) and square[:, :, 0].min() == 1.0  # centre crop
    assert data.load_image(path, (10, 30), fit="resize").shape == (10, 30, 3)
    with pytest.raises(ValueError, match="fit"):
        data.load_image(path, 8, fit="pad")
    with pytest.raises(DataError, match="not found"):
        data.load_image(tmp_path / "none.png")


@pytest.mark.realdata
def test_real_split_is_disjoint(data_root: Path) -> None:
    train = set(data.train_files(data_root))
    groups = data.test_groups(data_root)
    test = {p for g in groups.values() for p in g}
    assert not train & test
    assert len(groups["camvid_val"]) == 101 and len(groups["intel_test"]) > 100
    assert len(groups["scenes_ood"]) > 50
    assert not any("edgeconnect" in str(p) for p in test)  # holes painted into those
