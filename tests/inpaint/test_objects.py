"""Object-silhouette evaluation masks (COCO polygons, CamVid labels, DAVIS masks) and persons."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.errors import DataError
from tubeloc.inpaint.objects import OBJECT_KINDS, ObjectMaskConfig, object_mask_set


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    root = tmp_path / "inpaint"
    coco = root / "objects" / "coco128"
    (coco / "images" / "train2017").mkdir(parents=True)
    (coco / "labels" / "train2017").mkdir(parents=True)
    cv2.imwrite(str(coco / "images" / "train2017" / "a.jpg"), np.zeros((100, 200, 3), np.uint8))
    (coco / "labels" / "train2017" / "a.txt").write_text(
        "0 0.3 0.2 0.7 0.2 0.7 0.8 0.3 0.8\n"  # a person box: 80 × 60 px of 200 × 100
        "5 0.1 0.1 0.2 0.1 0.2 0.2\n"  # class 5 (bus): ignored
    )
    camvid = root / "train" / "camvid" / "trainannot"
    camvid.mkdir(parents=True)
    label = np.full((60, 80), 3, np.uint8)  # road
    label[20:40, 10:30] = 8  # one car
    label[5:10, 60:62] = 9  # one tiny pedestrian
    cv2.imwrite(str(camvid / "x.png"), label)
    davis = root / "train" / "davis2016" / "Annotations" / "seq"
    davis.mkdir(parents=True)
    m = np.zeros((60, 80), np.uint8)
    m[10:50, 20:60] = 255
    cv2.imwrite(str(davis / "00000.png"), m)
    return root


@pytest.mark.parametrize("kind", OBJECT_KINDS)
def test_kinds_on_a_fake_tree(kind: str, tree: Path) -> None:
    masks = object_mask_set(kind, 4, 32, seed=0, root=tree)
    again = object_mask_set(kind, 4, 32, seed=0, root=tree)
    assert all(m.shape == (32, 32) and m.dtype == bool for m in masks)
    assert all(np.array_equal(a, b) for a, b in zip(masks, again, strict=True))
    assert all(0.01 <= m.mean() <= 0.6 for m in masks)


def test_coco_polygon_position(tree: Path) -> None:
    mask = object_mask_set("objects_coco", 1, 100, seed=1, root=tree)[0]
    # centre crop 100 × 100 (cols 50..149) of the 200 × 100 image: the box is cols 10..89,
    # rows 20..79 of the crop
    assert mask.mean() == pytest.approx(0.48, abs=0.02)
    assert mask[50, 50] and not mask[5, 50] and not mask[50, 5] and not mask[50, 95]


def test_ratio_bounds_and_errors(tree: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="hole ratio"):
        object_mask_set("objects_davis", 1, 32, 0, tree, ObjectMaskConfig(min_ratio=0.9, tries=3))
    with pytest.raises(DataError, match="unknown object mask kind"):
        object_mask_set("objects_cats", 1, 32, 0, tree)
    empty = tmp_path / "empty" / "inpaint"
    (empty / "train").mkdir(parents=True)
    with pytest.raises(DataError, match="no objects_coco silhouettes"):
        object_mask_set("objects_coco", 1, 32, 0, empty)
    grown = object_mask_set("objects_davis", 1, 32, 0, tree, ObjectMaskConfig(dilation=1))[0]
    plain = object_mask_set("objects_davis", 1, 32, 0, tree)[0]
    assert grown.sum() > plain.sum()


@pytest.mark.realdata
def test_real_object_masks(data_root: Path) -> None:
    for kind in OBJECT_KINDS:
        masks = object_mask_set(kind, 5, 64, seed=0, root=data_root)
        assert all(0.01 <= m.mean() <= 0.6 for m in masks)


def test_person_segmenter_config_and_missing_mediapipe(monkeypatch) -> None:
    import tubeloc.inpaint.persons as persons

    with pytest.raises(ValueError, match="model_selection"):
        persons.PersonSegmenter(persons.PersonConfig(model_selection=2))
    with pytest.raises(ValueError, match="threshold"):
        persons.PersonSegmenter(persons.PersonConfig(threshold=1.0))
    segmenter = persons.PersonSegmenter(persons.PersonConfig())
    with pytest.raises(ValueError, match="uint8"):
        segmenter(np.zeros((4, 4, 3), np.float32))
    import builtins

    real_import = builtins.__import__

    def no_mediapipe(name, *args, **kwargs):
        if name.startswith("mediapipe"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mediapipe)
    with pytest.raises(DataError, match=r"mediapipe 0\.10\.14"):
        segmenter(np.zeros((4, 4, 3), np.uint8))


@pytest.mark.parametrize(
    ("kind", "rel"),
    [
        ("objects_coco", "objects/coco128/images/train2017/a.jpg"),
        ("objects_camvid", "train/camvid/trainannot/x.png"),
        ("objects_davis", "train/davis2016/Annotations/seq/00000.png"),
    ],
)
def test_a_cut_source_file_is_a_data_error_naming_it(kind: str, rel: str, tree: Path) -> None:
    path = tree / rel
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # cut in the middle: OpenCV may decode it grey
    with pytest.raises(DataError, match=r"a\.jpg|x\.png|00000\.png"):
        object_mask_set(kind, 1, 32, seed=0, root=tree, config=ObjectMaskConfig(tries=2))
