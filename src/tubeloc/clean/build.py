"""Cleaning the reference traversal while building a route map (``map build --clean``).

After the map is built from the raw frames, the reference is read once more: each frame of a
descriptor set gets its object mask (``masks:DIR`` — a mask file per frame, paired by file stem
like ``tubeloc clean --masks``; ``persons`` — the person segmenter of the ``persons`` extra),
the hole is inpainted, and the cleaned frame is described by the same descriptor. The cleaned
vectors are stored *beside* the raw ones (arrays ``clean/<key>`` and ``clean/<key>/frame_index``),
and the masks in the map's frame store (``frame_store/masks``), so a later reference-guided fill
never pastes the reference's own objects and map-difference masks leave them out.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError

__all__ = ["add_clean_descriptors", "parse_clean_spec"]

log = logging.getLogger(__name__)


def parse_clean_spec(spec: str) -> tuple[str, Path | None]:
    """``"masks:DIR"`` → ``("masks", DIR)``; ``"persons"`` → ``("persons", None)``.

    Raises:
        ConfigError: another value, or a mask folder that does not exist.
    """
    if spec == "persons":
        return "persons", None
    if spec.startswith("masks:"):
        folder = Path(spec.split(":", 1)[1])
        if not folder.is_dir():
            raise ConfigError(f"--clean {spec}: mask folder {folder} not found")
        return "masks", folder
    raise ConfigError(f"--clean {spec!r}: expected masks:DIR or persons")


def _mask_source(kind: str, folder: Path | None, dilate: int) -> Callable[[Any, str], Any]:
    from tubeloc.inpaint.mask_io import dilate as grow
    from tubeloc.inpaint.mask_io import match_size, read_mask

    if kind == "persons":
        from tubeloc.inpaint.persons import PersonConfig, PersonSegmenter

        segmenter = PersonSegmenter(PersonConfig(dilation=dilate))

        def persons(image: np.ndarray, stem: str) -> np.ndarray:
            return segmenter(np.ascontiguousarray(image[:, :, ::-1]))

        return persons
    from tubeloc.inpaint.data import list_images

    assert folder is not None
    files: dict[str, Path] = {}
    for p in list_images(folder, recursive=False):  # <stem>.* or <stem>_mask.*, as clean --masks
        files.setdefault(p.stem.removesuffix("_mask"), p)
    if not files:
        raise DataError(f"mask folder {folder} holds no images")

    def from_folder(image: np.ndarray, stem: str) -> np.ndarray | None:
        path = files.get(stem)
        if path is None:
            return None
        m = match_size(read_mask(path), image.shape, resize=True, what=f"mask {path}")
        return grow(m, dilate) if dilate else m

    return from_folder


def add_clean_descriptors(
    route: Any,
    source: Any,
    spec: str,
    *,
    model: str = "telea",
    dilate: int = 0,
    on_frame: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Describe the cleaned reference frames and store them beside the raw descriptors.

    Args:
        route: the built map (changed in place).
        source: the reference :class:`~tubeloc.io.frames.FrameSource` it was built from.
        spec: ``masks:DIR`` or ``persons``.
        model: inpainting model of the hole.
        dilate: grow every mask by this many px.
        on_frame: progress callback per frame read.

    Returns:
        ``{"clean": spec, "model", "frames", "cleaned", "mean_hole", "ms_per_frame"}``.
    """
    from tubeloc.clean.frames import store_masks
    from tubeloc.config import config_to_dict
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.imageops import to_luma
    from tubeloc.inpaint.api import check_model, inpaint
    from tubeloc.io.frames import open_source

    check_model(model, "--clean-model")
    kind, folder = parse_clean_spec(spec)
    masker = _mask_source(kind, folder, dilate)
    sets = list(route.descriptor_sets.values())
    descriptors = {d.key: DESCRIPTORS.create(d.name, **d.config) for d in sets}
    for d in sets:
        if config_to_dict(descriptors[d.key].config) != d.config:
            log.debug("descriptor %s: config normalized on rebuild", d.key)
    wanted = {int(i) for d in sets for i in d.frame_index}
    rows: dict[str, dict[int, np.ndarray]] = {d.key: {} for d in sets}
    masks: dict[int, np.ndarray] = {}
    colour = open_source(source.name, _colour_options(source))
    cleaned = 0
    hole = 0.0
    t0 = time.perf_counter()
    n = 0
    for frame in colour:
        if on_frame is not None:
            on_frame()
        if frame.index not in wanted:
            continue
        n += 1
        image = frame.image
        stem = Path(frame.name).stem if colour.kind == "folder" else f"frame_{frame.index:06d}"
        mask = masker(image, stem)
        if mask is not None and mask.any():
            masks[frame.index] = mask
            filled = inpaint(np.ascontiguousarray(image[:, :, ::-1]), mask, model=model)
            image = np.ascontiguousarray(filled[:, :, ::-1])
            cleaned += 1
            hole += float(mask.mean())
        luma = np.ascontiguousarray(to_luma(image))
        for d in sets:
            rows[d.key][frame.index] = descriptors[d.key].describe(luma)
    for d in sets:
        missing = [int(i) for i in d.frame_index if int(i) not in rows[d.key]]
        if missing:
            raise DataError(f"{source.name}: reference frame {missing[0]} not read for --clean")
        data = np.stack([rows[d.key][int(i)] for i in d.frame_index]).astype(d.data.dtype)
        route.arrays[f"clean/{d.key}"] = data
        route.arrays[f"clean/{d.key}/frame_index"] = np.asarray(d.frame_index, np.int64)
    store_masks(route, masks)
    info = {
        "clean": spec,
        "model": model,
        "dilate": dilate,
        "frames": n,
        "cleaned": cleaned,
        "mean_hole": round(hole / max(cleaned, 1), 4),
        "ms_per_frame": round((time.perf_counter() - t0) * 1e3 / max(n, 1), 2),
    }
    route.meta["clean"] = info
    return info


def _colour_options(source: Any) -> Any:
    from dataclasses import replace

    return replace(source.opts, luma=False)
