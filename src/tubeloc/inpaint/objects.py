"""Object-shaped evaluation masks: real person / car silhouettes placed on other frames.

Object removal is what users run, but a removed object's background is unknown, so it cannot be
scored. Instead, real object silhouettes are cut from one image and used as holes on *another*
image whose truth is known (``inpaint.md`` issue item 9). Kinds (usable in
``tubeloc inpaint eval --masks``):

* ``objects_coco`` — COCO128 instance polygons (YOLO polygon labels, ``objects/coco128``) of class
  0 (person) and 2 (car).
* ``objects_camvid`` — connected components of the CamVid SegNet labels 8 (car), 9 (pedestrian)
  and 10 (bicyclist) from ``train/camvid/trainannot``.
* ``objects_davis`` — the DAVIS 2016 foreground masks (``train/davis2016/Annotations``).

A silhouette keeps the position and scale it had in its source frame (the source label is
centre-cropped and resized like the images, :func:`tubeloc.inpaint.data.load_image`), is flipped
left-right at random, optionally dilated, and redrawn when its hole ratio is outside
``[min_ratio, max_ratio]``. Mask ``i`` of a set uses ``default_rng([seed, i])``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tubeloc.errors import DataError
from tubeloc.imageops import read_image
from tubeloc.inpaint.data import _center_crop, inpaint_root, list_images
from tubeloc.inpaint.mask_io import dilate

__all__ = ["OBJECT_KINDS", "ObjectMaskConfig", "object_mask_set", "object_sources"]

OBJECT_KINDS = ("objects_coco", "objects_camvid", "objects_davis")
COCO_CLASSES = (0, 2)  # person, car (COCO class ids of the YOLO labels)
CAMVID_CLASSES = (8, 9, 10)  # car, pedestrian, bicyclist (SegNet CamVid 11-class labels)


@dataclass(frozen=True)
class ObjectMaskConfig:
    """Object-silhouette masks."""

    min_ratio: float = 0.01  # redraw silhouettes smaller than this share (not published, chosen)
    max_ratio: float = 0.6  # redraw silhouettes larger than this share (not published, chosen)
    dilation: int = 0  # grow each silhouette by this many px at the target size (0 = exact)
    tries: int = 100  # redraws before giving up on the ratio bounds


@dataclass(frozen=True)
class _Source:
    """One silhouette: a label file and how to select the object in it."""

    path: Path
    image: Path | None  # the image (COCO: for its size)
    selector: tuple[float, ...]  # COCO: the polygon; CamVid: (component label,); DAVIS: ()


def _coco_sources(root: Path) -> list[_Source]:
    base = root / "objects" / "coco128"
    out: list[_Source] = []
    for label in sorted((base / "labels").rglob("*.txt")):
        rel = label.relative_to(base / "labels").with_suffix("")
        images = [p for p in (base / "images" / rel.parent).glob(rel.name + ".*")]
        if not images:
            continue
        for line in label.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 7 and int(parts[0]) in COCO_CLASSES:
                out.append(_Source(label, images[0], tuple(float(v) for v in parts[1:])))
    return out


def _camvid_sources(root: Path) -> list[_Source]:
    out: list[_Source] = []
    for label in list_images(root / "train" / "camvid" / "trainannot", recursive=False):
        out.append(_Source(label, None, ()))
    return out


def _davis_sources(root: Path) -> list[_Source]:
    out: list[_Source] = []
    folder = root / "train" / "davis2016" / "Annotations"
    if folder.is_dir():
        for seq in sorted(p for p in folder.iterdir() if p.is_dir()):
            out += [_Source(p, None, ()) for p in list_images(seq, recursive=False)[::5]]
    return out


@functools.lru_cache(maxsize=8)
def object_sources(kind: str, root: str) -> tuple[_Source, ...]:
    """The silhouette sources of ``kind`` under the data ``root`` (cached).

    Raises:
        DataError: unknown kind or no source found.
    """
    r = inpaint_root(root)
    finders = {
        "objects_coco": _coco_sources,
        "objects_camvid": _camvid_sources,
        "objects_davis": _davis_sources,
    }
    if kind not in finders:
        raise DataError(f"unknown object mask kind {kind!r} (valid: {', '.join(OBJECT_KINDS)})")
    sources = tuple(finders[kind](r))
    if not sources:
        raise DataError(f"no {kind} silhouettes found under {r}")
    return sources


def _fit(label: np.ndarray, size: int) -> np.ndarray:
    crop = _center_crop(label, 1.0)
    return cv2.resize(crop.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0


def _silhouette(kind: str, source: _Source, size: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "objects_coco":
        assert source.image is not None
        # only the image's size is needed (the polygon is in its relative coordinates); read
        # through the checked reader, so a cut or corrupt file is a DataError naming it
        h, w = read_image(source.image, "gray", what="image").shape[:2]
        points = np.asarray(source.selector, np.float64).reshape(-1, 2) * [w, h]
        full = np.zeros((h, w), np.uint8)
        cv2.fillPoly(full, [np.rint(points).astype(np.int32)], 1)
        return _fit(full, size)
    label = read_image(source.path, "gray", what="label")
    if kind == "objects_davis":
        return _fit(label > 127, size)
    objects = np.isin(label, CAMVID_CLASSES).astype(np.uint8)
    n, components, stats, _ = cv2.connectedComponentsWithStats(objects, connectivity=8)
    if n <= 1:
        return np.zeros((size, size), bool)
    # Pick one object, larger ones more likely (tiny far-away cars are not what users remove).
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    pick = 1 + int(rng.choice(n - 1, p=areas / areas.sum()))
    return _fit(components == pick, size)


def object_mask_set(
    kind: str,
    n: int,
    size: int,
    seed: int,
    root: str | Path,
    config: ObjectMaskConfig | None = None,
) -> list[np.ndarray]:
    """``n`` object-silhouette masks ``bool (size, size)`` of ``kind``; reproducible from ``seed``.

    Raises:
        DataError: no silhouette of the kind fits the ratio bounds.
    """
    c = config or ObjectMaskConfig()
    sources = object_sources(kind, str(root))
    masks: list[np.ndarray] = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        for _ in range(c.tries):
            source = sources[int(rng.integers(len(sources)))]
            mask = _silhouette(kind, source, size, rng)
            if c.dilation:
                mask = dilate(mask, c.dilation)
            if rng.random() > 0.5:
                mask = np.ascontiguousarray(mask[:, ::-1])
            if c.min_ratio <= mask.mean() <= c.max_ratio:
                break
        else:
            raise DataError(
                f"no {kind} silhouette with a hole ratio in [{c.min_ratio}, {c.max_ratio}]"
            )
        masks.append(mask)
    return masks
