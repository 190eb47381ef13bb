"""The train/test split over ``shared/data/inpaint`` shared by training and evaluation.

Both the networks' training (``tubeloc train inpaint``) and ``tubeloc inpaint eval --images test``
use these lists, so no test image is ever trained on. ``root`` is the ``inpaint`` folder
(``shared/data/inpaint``); the ``shared/data`` folder above it is accepted too. Paths are sorted,
so every list is the same on every machine.

TRAIN (:func:`train_files`):

* ``train/camvid/train/*`` — CamVid driving frames, train split (367 images).
* ``train/davis2016/JPEGImages/<sequence>/*`` — DAVIS 2016 frames, every 5th frame of each
  sequence (index in the sorted sequence ``% 5 == 0``; neighbouring frames are near duplicates).
* ``train/intel_scenes/**`` — Intel street / building scenes whose index in the sorted list of all
  Intel scene images is ``% 10 != 0``.
* ``train/road_videos/**`` — the still images among the road videos (the Udacity lane-line test
  images); the ``.mp4`` videos are skipped (no frames extracted).

TEST (:func:`test_files`, held out, never trained on), in groups (:func:`test_groups`):

* ``camvid_val`` — ``train/camvid/val/*`` (101 driving frames; in domain).
* ``intel_test`` — the Intel scene images with sorted index ``% 10 == 0`` (in domain).
* ``scenes_ood`` — out-of-domain scene photos from public inpainting projects in ``images/``:
  Places2 (GMCNN, MAT, MI-GAN, Pluralistic), Paris StreetView (GMCNN, Pluralistic), GMCNN's
  ``image_256x256`` and the AIM 2020 ADE20K samples (ground-truth photos only: no ``*_seg``,
  ``*_mask``, ``*_with_holes`` files). EdgeConnect's example "images" are left out: their holes
  are painted into the pixels (white strokes), so they have no ground truth.
* ``faces`` — CelebA / CelebA-HQ / FFHQ faces; not in the default test set (a separate group: our
  training data holds no faces).

Byte-identical files that occur in several folders are kept once (the first in sorted order).
Photos without a ground truth (``object_removal_photos``, AOT-GAN logos/objects) are in no list.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from tubeloc import imageops
from tubeloc.errors import DataError

__all__ = [
    "DEFAULT_TEST_GROUPS",
    "IMAGE_SUFFIXES",
    "TEST_GROUPS",
    "inpaint_root",
    "list_images",
    "load_image",
    "read_image",
    "test_files",
    "test_groups",
    "train_files",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

TEST_GROUPS = ("camvid_val", "intel_test", "scenes_ood", "faces")
DEFAULT_TEST_GROUPS = ("camvid_val", "intel_test", "scenes_ood")

# Out-of-domain scene folders under images/ (ground-truth photos only).
_SCENE_FOLDERS = (
    "gmcnn/places2_256x256",
    "gmcnn/places2-512x680",
    "gmcnn/paris-streetview_256x256",
    "gmcnn/image_256x256",
    "mat/Places/images",
    "migan/places2_256_freeform/images",
    "migan/places2_512_freeform/images",
    "migan/places2_512_object/images",
    "pluralistic/place2",
    "pluralistic/paris",
    "ade20k_aim2020",
)
_FACE_FOLDERS = (
    "gmcnn/celeba_256x256",
    "gmcnn/celebahq_256x256",
    "gmcnn/celebahq_512x512",
    "mat/CelebA-HQ/images",
    "migan/ffhq_256_freeform/images",
    "ffhq",
    "pluralistic/celeba-hq",
    "aotgan/face/image",
)
_NOT_TRUTH = ("_seg", "_mask", "_with_holes")


def inpaint_root(root: str | Path) -> Path:
    """``root`` itself when it holds ``train/`` or ``images/``, else ``root/inpaint``.

    Raises:
        DataError: when neither exists.
    """
    r = Path(root)
    for candidate in (r, r / "inpaint"):
        if (candidate / "train").is_dir() or (candidate / "images").is_dir():
            return candidate
    raise DataError(f"{r} is not the inpainting data folder (no train/ or images/ in it)")


def list_images(folder: str | Path, recursive: bool = True) -> list[Path]:
    """Image files under ``folder`` (by suffix), sorted; ``[]`` when the folder is absent."""
    f = Path(folder)
    if not f.is_dir():
        return []
    pattern = f.rglob("*") if recursive else f.glob("*")
    return sorted(p for p in pattern if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def _intel(root: Path) -> list[Path]:
    return list_images(root / "train" / "intel_scenes")


def _dedupe(paths: Iterable[Path]) -> list[Path]:
    seen: set[str] = set()
    out: list[Path] = []
    for p in paths:
        digest = hashlib.sha1(p.read_bytes()).hexdigest()
        if digest not in seen:
            seen.add(digest)
            out.append(p)
    return out


def train_files(root: str | Path) -> list[Path]:
    """The training images (see the module docstring), sorted; never overlaps :func:`test_files`.

    Raises:
        DataError: when ``root`` is not the data folder or holds no training image.
    """
    r = inpaint_root(root)
    files = list_images(r / "train" / "camvid" / "train", recursive=False)
    davis = r / "train" / "davis2016" / "JPEGImages"
    if davis.is_dir():
        for seq in sorted(p for p in davis.iterdir() if p.is_dir()):
            files += list_images(seq, recursive=False)[::5]
    files += [p for i, p in enumerate(_intel(r)) if i % 10 != 0]
    files += list_images(r / "train" / "road_videos")
    if not files:
        raise DataError(f"no training images under {r / 'train'}")
    return files


def test_groups(root: str | Path) -> dict[str, list[Path]]:
    """The held-out test images by group: ``camvid_val``, ``intel_test``, ``scenes_ood``, ``faces``.

    Raises:
        DataError: when ``root`` is not the data folder.
    """
    r = inpaint_root(root)
    images = r / "images"

    def gather(folders: Sequence[str]) -> list[Path]:
        found: list[Path] = []
        for name in folders:
            found += [p for p in list_images(images / name) if not p.stem.endswith(_NOT_TRUTH)]
        return _dedupe(found)

    return {
        "camvid_val": list_images(r / "train" / "camvid" / "val", recursive=False),
        "intel_test": [p for i, p in enumerate(_intel(r)) if i % 10 == 0],
        "scenes_ood": gather(_SCENE_FOLDERS),
        "faces": gather(_FACE_FOLDERS),
    }


def test_files(root: str | Path, groups: Sequence[str] = DEFAULT_TEST_GROUPS) -> list[Path]:
    """The held-out test images of ``groups`` (default: all but faces), in group order.

    Raises:
        DataError: on an unknown group or when no test image is found.
    """
    unknown = [g for g in groups if g not in TEST_GROUPS]
    if unknown:
        raise DataError(f"unknown test group {unknown[0]!r} (valid: {', '.join(TEST_GROUPS)})")
    all_groups = test_groups(root)
    files = [p for g in groups for p in all_groups[g]]
    if not files:
        raise DataError(f"no test images found under {inpaint_root(root)}")
    return files


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as ``uint8 (H, W, 3)`` RGB (gray and alpha images are converted).

    Raises:
        DataError: when the file is missing or not a readable image.
    """
    return imageops.read_image(path, "color", rgb=True)


def load_image(
    path: str | Path, size: int | tuple[int, int] | None = None, fit: str = "crop"
) -> np.ndarray:
    """Read an image as ``float32 (H, W, 3)`` RGB in ``[0, 1]``, optionally at a fixed size.

    Args:
        path: image file.
        size: ``None`` (native size), ``s`` (``s × s``) or ``(height, width)``.
        fit: ``"crop"`` — centre-crop to the target aspect ratio, then resize (no distortion; the
            usual Places2 evaluation protocol); ``"resize"`` — resize directly (distorts).
            Shrinking uses ``INTER_AREA``, enlarging ``INTER_CUBIC``.

    Raises:
        DataError: unreadable file. ValueError: bad ``size`` or ``fit``.
    """
    rgb = read_image(path)
    if size is not None:
        height, width = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        if height < 1 or width < 1:
            raise ValueError(f"size must be positive, got {size}")
        if fit == "crop":
            rgb = _center_crop(rgb, height / width)
        elif fit != "resize":
            raise ValueError(f"fit must be 'crop' or 'resize', got {fit!r}")
        rgb = imageops.resize_to(rgb, (width, height), enlarge="cubic")
    return rgb.astype(np.float32) / 255.0


def _center_crop(rgb: np.ndarray, aspect: float) -> np.ndarray:
    """The largest centred crop of ``rgb`` with ``rows / cols == aspect``."""
    h, w = rgb.shape[:2]
    if h / w > aspect:
        new_h = max(1, round(w * aspect))
        top = (h - new_h) // 2
        return rgb[top : top + new_h]
    new_w = max(1, round(h / aspect))
    left = (w - new_w) // 2
    return rgb[:, left : left + new_w]
