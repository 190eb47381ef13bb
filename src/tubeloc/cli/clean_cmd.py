"""``tubeloc clean``: remove objects from a frame sequence, frame by frame, by inpainting.

Interface::

    tubeloc clean FRAMES (--masks DIR | --persons) -o OUT [--model telea|ns|biharmonic|deepgin|mdfb
                  --strategy auto --weights PATH --dilate PX --invert --resize-mask --ext png]

``--model`` takes a classical method or any generator of ``GENERATORS``.

``FRAMES`` is a folder of images or a video file (its frames are numbered ``frame_000000``...).
With ``--masks DIR`` each frame's mask is ``DIR/<frame stem>.*`` (or ``<stem>_mask.*``); a frame
without a mask has nothing to remove and is copied unchanged (counted in the summary). With
``--persons`` the masks come from mediapipe's selfie segmentation (optional extra, see
:mod:`tubeloc.inpaint.persons`); ``--save-masks`` writes them next to the cleaned frames.
The cleaned folder is written atomically (complete or not at all).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tubeloc.cli.common import default_of, number_in
from tubeloc.cli.inpaint_cmd import (
    LOSSY_SUFFIXES,
    VIDEO_SUFFIXES,
    add_mask_options,
    add_model_options,
    check_model_options,
    encode_image,
    load_user_mask,
    masks_by_stem,
)

log = logging.getLogger(__name__)


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser(
        "clean",
        parents=[common],
        help="remove objects (masks or persons) from a frame sequence",
        description="Inpaint every frame of FRAMES under its mask (from --masks DIR, or "
        "automatic person masks with --persons) and write the cleaned frames to OUT.",
    )
    p.add_argument("frames", type=Path, metavar="FRAMES", help="image folder or video file")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--masks", type=Path, metavar="DIR", help="mask per frame, paired by stem")
    src.add_argument(
        "--persons", action="store_true", help="person masks from mediapipe (optional extra)"
    )
    src.add_argument(
        "--mapdiff",
        action="store_true",
        help="map-difference masks: what differs from the matched reference frame (--route)",
    )
    _add_route_options(p)
    from tubeloc.inpaint.persons import PersonConfig

    threshold, model = (default_of(PersonConfig, k) for k in ("threshold", "model_selection"))
    p.add_argument(
        "--person-threshold",
        type=number_in(0.0, 1.0, open_low=True, open_high=True),
        default=threshold,
        help="person probability threshold, in (0, 1)",
    )
    p.add_argument(
        "--person-model", type=int, default=model, choices=(0, 1), help="0 general, 1 landscape"
    )
    p.add_argument("--save-masks", action="store_true", help="also write the masks used")
    add_mask_options(p, required=False)
    add_model_options(p)
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument("--ext", default="png", help="output image format (default png, lossless)")
    p.add_argument("--progress", action="store_true", help="progress bar even without a terminal")
    p.set_defaults(func=run)


def iter_frames(source: Path) -> tuple[int, Iterator[tuple[str, Any, Any]]]:
    """``(count, iterator of (stem, uint8 RGB frame, stored))`` for a folder or a video file.

    ``stored`` is ``None`` for 8-bit RGB / gray frames; for a 16-bit or RGBA file it is the array
    as stored (:mod:`tubeloc.inpaint.stored`), the frame being its 8-bit RGB view.

    Raises:
        DataError: missing source, empty folder, unreadable video; while iterating, an
            unreadable (truncated, corrupt) image, or a video that ends before the frame count
            its container declares.
    """
    import cv2

    from tubeloc.errors import DataError
    from tubeloc.inpaint.data import list_images

    if source.is_dir():
        files = list_images(source, recursive=False)
        if not files:
            raise DataError(f"frame folder {source} holds no images")
        return len(files), (_folder_frame(p) for p in files)
    if not source.is_file():
        raise DataError(f"frames {source} not found")
    if source.suffix.lower() not in VIDEO_SUFFIXES:
        raise DataError(f"{source} is neither a folder nor a video ({', '.join(VIDEO_SUFFIXES)})")
    capture = cv2.VideoCapture(str(source))
    if not capture.isOpened():
        raise DataError(f"video {source} cannot be opened")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))

    def frames() -> Iterator[tuple[str, Any, Any]]:
        index = 0
        try:
            while True:
                ok, bgr = capture.read()
                if not ok:
                    break
                yield f"frame_{index:06d}", bgr[:, :, ::-1].copy(), None
                index += 1
        finally:
            capture.release()
        if count > 0 and index < count:  # a cut or corrupt file: never a silent partial output
            raise DataError(
                f"video {source}: stream ended at frame {index} of {count} declared "
                f"(truncated or corrupt file); nothing written"
            )

    return count, frames()


def _folder_frame(path: Path) -> tuple[str, Any, Any]:
    from tubeloc.inpaint.stored import read_for_inpainting

    return (path.stem, *read_for_inpainting(path))


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from tubeloc.cli.common import progress, want_progress
    from tubeloc.cli.inpaint_cmd import _check_out_dir
    from tubeloc.errors import ConfigError, DataError
    from tubeloc.fsutil import atomic_dir
    from tubeloc.inpaint.api import inpaint, make_inpainter
    from tubeloc.inpaint.mask_io import write_mask
    from tubeloc.inpaint.stored import check_format, compose

    _check_route_options(args)
    ext = "." + args.ext.lstrip(".")
    encode_image(Path("x" + ext), np.zeros((1, 1, 3), np.uint8))  # unknown format fails now
    if ext.lower() in LOSSY_SUFFIXES:
        log.warning("%s output is lossy: valid pixels will not stay exact on disk", ext)
    inputs = [args.frames, args.masks, args.route, args.weights, args.reference_source]
    _check_out_dir(args.out, args.overwrite, inputs)
    count, frames = iter_frames(args.frames)
    segmenter: Any = None
    masks: dict[str, Path] = {}
    if args.persons:
        from tubeloc.inpaint.persons import PersonConfig, PersonSegmenter, mediapipe_available

        if not mediapipe_available():
            raise DataError(
                "--persons needs mediapipe 0.10.14 (the 'persons' extra: "
                "pip install mediapipe==0.10.14), which is not installed"
            )
        try:
            segmenter = PersonSegmenter(
                PersonConfig(args.person_model, args.person_threshold, args.dilate)
            )
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    elif args.masks is not None:
        if not args.masks.is_dir():
            raise DataError(f"mask folder {args.masks} not found")
        masks = masks_by_stem(args.masks)
        if not masks:
            raise DataError(f"mask folder {args.masks} holds no images")
    cleaner = _scene_cleaner(args)
    model = (
        None if cleaner else make_inpainter(args.model, weights=args.weights, device=args.device)
    )
    cleaned = unchanged = 0
    hole_total = 0.0
    with atomic_dir(args.out, overwrite=args.overwrite, inputs=inputs) as tmp:
        for stem, rgb, stored in progress(frames, count or None, "clean", want_progress(args)):
            if stored is not None:
                check_format(stored, ext, f"frame {stem} of {args.frames}")
            mask: Any = None
            if segmenter is not None:
                mask = segmenter(rgb)
            elif stem in masks:
                mask = load_user_mask(masks[stem], rgb.shape, args)
            elif not args.mapdiff:
                mask = np.zeros(rgb.shape[:2], bool)
            if cleaner is not None:
                done = cleaner.step(np.ascontiguousarray(rgb[:, :, ::-1]), mask=mask)
                mask, result = done.mask, np.ascontiguousarray(done.image[:, :, ::-1])
                cleaned += bool(mask.any())
                unchanged += not mask.any()
                hole_total += float(mask.mean())
            elif mask.any():
                result = inpaint(rgb, mask, model=model, strategy=args.strategy)
                cleaned += 1
                hole_total += float(mask.mean())
            else:
                result = rgb
                unchanged += 1
            if stored is not None:  # 16-bit or alpha kept: the fill goes into the stored array
                result = compose(stored, result, mask)
            (tmp / (stem + ext)).write_bytes(encode_image(tmp / (stem + ext), result))
            if args.save_masks:
                (tmp / "masks").mkdir(exist_ok=True)
                write_mask(tmp / "masks" / f"{stem}.png", mask)
        if cleaned + unchanged == 0:
            raise DataError(f"no frames read from {args.frames}")
    if segmenter is not None:
        segmenter.close()
    mean_hole = 100 * hole_total / max(cleaned, 1)
    print(
        f"{cleaned} frame(s) cleaned (mean hole {mean_hole:.1f} %), {unchanged} without a hole "
        f"copied unchanged → {args.out}"
    )
    return 0


# ---- the route map's frames: map-difference masks, reference-guided completion (issue 16) --


def _add_route_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("route map (map-difference masks, --model reference)")
    g.add_argument(
        "--route",
        type=Path,
        default=None,
        help="route map whose reference frames are compared with / filled from",
    )
    g.add_argument(
        "--method", default="nn", help="matcher that localizes each frame in --route (default nn)"
    )
    g.add_argument(
        "--reference-source", default=None, help="where the map's reference frames are now"
    )
    add_mask_model_options(g, "--mask")
    from tubeloc.clean.fill import ReferenceFillConfig

    views, step, harmonize = (
        default_of(ReferenceFillConfig, k) for k in ("views", "view_step", "harmonize")
    )
    g.add_argument(
        "--fill-views",
        type=number_in(1, 99, integer=True),
        default=views,
        help=f"--model reference: map frames used as views (the matched one and its neighbours; "
        f"default {views})",
    )
    g.add_argument(
        "--fill-view-step",
        type=number_in(1, 99, integer=True),
        default=step,
        help=f"map frames between two views (default {step})",
    )
    g.add_argument(
        "--fill-harmonize",
        choices=("smooth", "colour", "select"),
        default=harmonize,
        help=f"illumination gain of the reference fill (default {harmonize})",
    )
    from tubeloc.clean.align import HOLE_FLOWS
    from tubeloc.clean.fill import fill_alignment

    alignment = fill_alignment()
    g.add_argument(
        "--fill-hole-flow",
        choices=HOLE_FLOWS,
        default=alignment.hole_flow,
        help="how the reference's alignment is carried into the hole: spread (mean of the "
        "surroundings), membrane (harmonic), edge (along the reference's edges; "
        f"default {alignment.hole_flow})",
    )
    g.add_argument(
        "--fill-hole-margin",
        type=number_in(0, 99, integer=True),
        default=alignment.hole_margin_px,
        help=f"px (at 320 px wide) around the hole whose flow is not trusted "
        f"(default {alignment.hole_margin_px})",
    )
    g.add_argument(
        "--fill-ecc",
        action=argparse.BooleanOptionalAction,
        default=alignment.ecc,
        help="refine the reference's homography by ECC "
        f"(default {'on' if alignment.ecc else 'off'})",
    )


def add_mask_model_options(g: Any, prefix: str) -> None:
    """``PREFIX-model {threshold,learned}`` and ``PREFIX-weights PATH``: how the map-difference
    differences become a mask (``MapDiffConfig.masker`` / ``mask_weights``)."""
    from tubeloc.clean.mapdiff import MASKERS, MapDiffConfig

    default = default_of(MapDiffConfig, "masker")
    g.add_argument(
        f"{prefix}-model",
        choices=MASKERS,
        default=default,
        help="map-difference masks: thresholds + morphology, or the learned U-Net (needs "
        f"torch; docs/results.md §16.6; default {default})",
    )
    g.add_argument(
        f"{prefix}-weights",
        default="",
        metavar="PATH",
        help="weights of the learned mask (default: the shipped mapdiff_mask.pt)",
    )


def mapdiff_config(model: str, weights: str) -> Any:
    """The :class:`MapDiffConfig` of the mask-model options (the learned weights are read
    here, so a bad file is a clean error before any frame)."""
    from tubeloc.clean.mapdiff import MapDiffConfig

    config = MapDiffConfig(masker=model, mask_weights=weights or "")  # type: ignore[arg-type]
    if model == "learned":
        from tubeloc.clean.learned import load_masker_net

        load_masker_net(config.mask_weights)
    return config


def _check_route_options(args: argparse.Namespace) -> None:
    from tubeloc.errors import ConfigError

    if args.model == "reference" or args.mapdiff:
        if args.route is None:
            what = "--mapdiff" if args.mapdiff else "--model reference"
            raise ConfigError(f"{what} needs --route ROUTE.tlmap")
        from tubeloc.inpaint.api import check_strategy

        check_strategy(args.strategy)
        if args.model != "reference":
            check_model_options(args)
    else:
        check_model_options(args)


def _scene_cleaner(args: argparse.Namespace) -> Any:
    """The streaming cleaner of ``--route`` (``None`` without one)."""
    if args.route is None:
        return None
    from tubeloc.clean.frames import ReferenceFrames
    from tubeloc.clean.stream import SceneCleaner
    from tubeloc.cli.common import checked_overrides
    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap

    route = RouteMap.load(args.route)
    frames = ReferenceFrames(route, source=args.reference_source)
    matcher = create_matcher(args.method, checked_overrides(args))
    matcher.reset(route)
    from dataclasses import replace

    from tubeloc.clean.fill import ReferenceFillConfig, fill_alignment

    alignment = replace(
        fill_alignment(),
        hole_flow=args.fill_hole_flow,
        hole_margin_px=args.fill_hole_margin,
        ecc=args.fill_ecc,
    )
    fill = ReferenceFillConfig(
        align=alignment,
        views=args.fill_views,
        view_step=args.fill_view_step,
        harmonize=args.fill_harmonize,
    )
    return SceneCleaner(
        frames,
        matcher,
        mapdiff=mapdiff_config(args.mask_model, args.mask_weights) if args.mapdiff else None,
        model=args.model,
        fill=fill,
    )
