"""``tubeloc inpaint masks|eval|run``: evaluation masks, the evaluation, and prediction.

Interfaces (``eval`` is kept stable; other tools call it)::

    tubeloc inpaint masks --kind rect|freeform|ca|objects_* --n N --seed S --size 256 --out DIR
    tubeloc inpaint eval --images DIR|test --masks rect,freeform,ca[,DIR] --n N --seed S
                         --size 256 --methods telea,ns,biharmonic,deepgin,mdfb --out OUTDIR
                         [--weights NAME=PATH ...] [--strategy auto|subsample|tile|...]
    tubeloc inpaint run IMAGE|DIR --mask FILE|DIR -o OUT [--model M --strategy S
                        --weights PATH --invert --dilate PX --resize-mask --overwrite]

``--set NS.KEY=VALUE`` sets options of a method (``telea.radius=5``), a strategy
(``crop.margin=64``) or a mask kind (``freeform.max_width=30``).
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from tubeloc.cli.common import (
    MAX_DILATE,
    checked_overrides,
    default_of,
    library_default,
    number_in,
    show_default,
    split_list,
)

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")
LOSSY_SUFFIXES = (".jpg", ".jpeg", ".webp")


def default_data_root() -> Path:
    """``$TUBELOC_DATA_ROOT`` or ``<repo>/../shared/data``."""
    env = os.environ.get("TUBELOC_DATA_ROOT")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3].parent / "shared" / "data"


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    from tubeloc.inpaint.api import make_inpainter
    from tubeloc.inpaint.evaluate import EvalConfig

    p = sub.add_parser(
        "inpaint",
        help="inpainting: evaluation masks, evaluation, prediction",
        description="Inpainting (scene cleaning): make fixed evaluation masks, evaluate methods "
        "side by side, or fill holes in images.",
    )
    isub = p.add_subparsers(dest="inpaint_command", metavar="SUBCOMMAND")

    m = isub.add_parser(
        "masks",
        parents=[common],
        help="write a fixed, seeded evaluation mask set",
        description="Write N masks (PNG, white = hole) and index.json with their hole ratios.",
    )
    m.add_argument("--kind", required=True, help="rect | freeform | ca | objects_coco | ...")
    m.add_argument("--n", type=int, default=100, help="number of masks (default 100)")
    m.add_argument("--size", type=int, default=256, help="mask side in px (default 256)")
    m.add_argument("--data-root", type=Path, default=None, help="data folder (object kinds)")
    m.add_argument("--out", type=Path, required=True, help="output folder")
    m.set_defaults(func=run_masks)

    e = isub.add_parser(
        "eval",
        parents=[common],
        help="evaluate inpainting methods side by side",
        description="Every method on the same images and fixed masks: results.json, "
        "per_image.csv, report.html with grids, the masks used.",
    )
    e.add_argument(
        "--images",
        required=True,
        help="image folder, or 'test' (the held-out split; 'test:faces' etc. for one group)",
    )
    e.add_argument("--masks", default="rect,freeform,ca", help="kinds and/or mask folders")
    e.add_argument("--n", type=int, **library_default(EvalConfig, "n", "image/mask pairs per kind"))
    e.add_argument(
        "--size", type=int, **library_default(EvalConfig, "size", "evaluation size in px")
    )
    methods = show_default(default_of(EvalConfig, "methods"))
    e.add_argument("--methods", default=methods, help="comma-separated methods")
    e.add_argument(
        "--weights",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="weights file of a deep method (repeatable; default: the shipped weights)",
    )
    e.add_argument(
        "--device", **library_default(make_inpainter, "device", "torch device of deep methods")
    )
    e.add_argument("--data-root", type=Path, default=None, help="data folder (default shared)")
    e.add_argument(
        "--report-rows",
        type=int,
        default=default_of(EvalConfig, "report_rows"),
        help="samples per kind in the report",
    )
    e.add_argument(
        "--strategy",
        default=default_of(EvalConfig, "strategy"),
        help="large-image strategy (auto | direct | subsample | ...)",
    )
    e.add_argument("--lpips-weights", default=None, help="LPIPS backbone weights (refused)")
    e.add_argument("--fid-weights", default=None, help="FID Inception weights (refused)")
    e.add_argument("--out", type=Path, required=True, help="output folder")
    e.add_argument("--progress", action="store_true", help="progress bar even without a terminal")
    e.set_defaults(func=run_eval)

    r = isub.add_parser(
        "run",
        parents=[common],
        help="fill the holes of an image or a folder of images",
        description="Inpaint IMAGE (or every image of DIR, masks paired by file stem); valid "
        "pixels are copied exactly; outputs are written atomically.",
    )
    r.add_argument("input", type=Path, metavar="IMAGE|DIR")
    add_mask_options(r, required=True)
    add_model_options(r)
    r.add_argument("-o", "--out", type=Path, required=True, help="output file or folder")
    r.add_argument("--ext", default="png", help="output format for folders (default png)")
    r.add_argument("--progress", action="store_true", help="progress bar even without a terminal")
    from tubeloc.inpaint.tiled import TiledConfig

    t = r.add_argument_group("very large images (bounded memory, tubeloc.inpaint.tiled)")
    t.add_argument(
        "--tile-above",
        type=int,
        **library_default(TiledConfig, "above_px", "images with more pixels go tile by tile"),
    )
    t.add_argument("--tile-size", type=int, **library_default(TiledConfig, "tile", "tile px"))
    t.add_argument(
        "--tile-margin", type=int, **library_default(TiledConfig, "margin", "context px")
    )
    r.set_defaults(func=run_run)


def add_mask_options(p: argparse.ArgumentParser, required: bool) -> None:
    """Mask reading flags shared by ``inpaint run`` and ``clean``."""
    from tubeloc.inpaint.mask_io import read_mask

    g = p.add_argument_group("mask options")
    if required:
        g.add_argument("--mask", type=Path, required=True, metavar="FILE|DIR", help="mask(s)")
    g.add_argument("--invert", action="store_true", help="black = hole (MAT-style masks)")
    g.add_argument(
        "--threshold",
        type=number_in(0.0, 1.0),
        default=default_of(read_mask, "threshold"),
        help="gray level (0..1) above which = white",
    )
    g.add_argument(
        "--dilate",
        type=number_in(0, MAX_DILATE, integer=True),
        default=0,
        metavar="PX",
        help=f"grow holes by PX (0..{MAX_DILATE})",
    )
    g.add_argument(
        "--resize-mask", action="store_true", help="resize masks to the image instead of failing"
    )


def add_model_options(p: argparse.ArgumentParser) -> None:
    """Model flags of ``inpaint run`` and ``clean`` (checked by :func:`check_model_options`)."""
    from tubeloc.inpaint.api import inpaint, model_names, strategy_names

    g = p.add_argument_group("model options")
    g.add_argument("--model", default=default_of(inpaint, "model"), help=" | ".join(model_names()))
    g.add_argument(
        "--strategy",
        default=default_of(inpaint, "strategy"),
        help=f"{' | '.join(strategy_names())} (large images)",
    )
    g.add_argument("--weights", type=Path, default=None, help="deep model weights file")
    g.add_argument("--device", **library_default(inpaint, "device", "torch device of deep models"))


def check_model_options(args: argparse.Namespace) -> None:
    """``--model`` and ``--strategy`` of :func:`add_model_options`, before any work.

    Raises:
        ConfigError: an unknown model or strategy, listing the valid ones.
    """
    from tubeloc.inpaint.api import check_model, check_strategy

    check_model(args.model, "model")
    check_strategy(args.strategy)


def _progress(args: argparse.Namespace, items: list[Any], label: str) -> Any:
    from tubeloc.cli.common import progress, want_progress

    return progress(items, len(items), label, want_progress(args))


def _check_out_dir(out: Path, overwrite: bool, inputs: list[Any] | tuple[Any, ...] = ()) -> None:
    """The rules of :func:`tubeloc.fsutil.check_out_dir` for ``out``, before any work."""
    from tubeloc.fsutil import check_out_dir

    check_out_dir(out, overwrite, inputs)


# ---- masks -----------------------------------------------------------------------------------


def run_masks(args: argparse.Namespace) -> int:
    from tubeloc.config import config_to_dict
    from tubeloc.errors import ConfigError
    from tubeloc.fsutil import atomic_dir
    from tubeloc.inpaint.mask_io import write_mask
    from tubeloc.inpaint.masks import MASKS, hole_ratio, mask_set
    from tubeloc.inpaint.objects import OBJECT_KINDS, object_mask_set
    from tubeloc.limits import check_work_size

    if args.n < 1 or args.size < 8:
        raise ConfigError(f"need --n >= 1 and --size >= 8, got {args.n}, {args.size}")
    check_work_size(args.size, args.size, "--size")
    overrides = checked_overrides(args, set(MASKS.names()))
    options = overrides.get(args.kind, {})
    inputs = [args.data_root or default_data_root()] if args.kind in OBJECT_KINDS else []
    _check_out_dir(args.out, args.overwrite, inputs)
    if args.kind in OBJECT_KINDS:
        root = args.data_root or default_data_root()
        masks = object_mask_set(args.kind, args.n, args.size, args.seed, root)
        config: dict[str, Any] = {"data_root": str(root)}
    elif args.kind in MASKS:
        masks = mask_set(args.kind, args.n, args.size, args.size, args.seed, **options)
        config = config_to_dict(MASKS.make_config(args.kind, options))
    else:
        valid = ", ".join([*MASKS.names(), *OBJECT_KINDS])
        raise ConfigError(f"unknown mask kind {args.kind!r} (valid: {valid})")
    ratios = [hole_ratio(m) for m in masks]
    index = {
        "kind": args.kind,
        "seed": args.seed,
        "size": args.size,
        "n": args.n,
        "polarity": "white = hole",
        "config": config,
        "mean_hole_ratio": round(sum(ratios) / len(ratios), 4),
        "masks": [
            {"file": f"{i:05d}.png", "hole_ratio": round(r, 5)} for i, r in enumerate(ratios)
        ],
    }
    with atomic_dir(args.out, overwrite=args.overwrite, inputs=inputs) as tmp:
        for i, mask in enumerate(masks):
            write_mask(tmp / f"{i:05d}.png", mask)
        (tmp / "index.json").write_text(json.dumps(index, indent=2), encoding="utf-8")
    print(
        f"{args.n} {args.kind} masks in {args.out} (mean hole ratio {index['mean_hole_ratio']:.3f})"
    )
    return 0


# ---- eval ------------------------------------------------------------------------------------


def _parse_weights(items: list[str]) -> dict[str, Path]:
    from tubeloc.errors import ConfigError

    out: dict[str, Path] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--weights {item!r}: expected NAME=PATH")
        name, path = item.split("=", 1)
        out[name.strip()] = Path(path)
    return out


def resolve_images(spec: str, data_root: Path) -> list[Path]:
    """``--images``: a folder, or ``test`` / ``test:GROUP[+GROUP]`` for the held-out split."""
    from tubeloc.errors import DataError
    from tubeloc.inpaint.data import DEFAULT_TEST_GROUPS, list_images, test_files

    if spec == "test" or spec.startswith("test:"):
        groups = spec.split(":", 1)[1].split("+") if ":" in spec else list(DEFAULT_TEST_GROUPS)
        return test_files(data_root, groups)
    folder = Path(spec)
    if not folder.is_dir():
        raise DataError(f"image folder {folder} not found")
    files = list_images(folder)
    if not files:
        raise DataError(f"image folder {folder} holds no images")
    return files


def run_eval(args: argparse.Namespace) -> int:
    from tubeloc.errors import ConfigError, DataError
    from tubeloc.fsutil import atomic_dir
    from tubeloc.inpaint.api import check_model, check_strategy, make_inpainter, model_names
    from tubeloc.inpaint.evaluate import EvalConfig, evaluate, format_table, resolve_mask_kinds
    from tubeloc.inpaint.metrics import refuse_backbone_metric

    if args.lpips_weights:
        refuse_backbone_metric("lpips", args.lpips_weights)
    if args.fid_weights:
        refuse_backbone_metric("fid", args.fid_weights)
    from tubeloc.limits import check_work_size

    if args.n < 1 or args.size < 16:
        raise ConfigError(f"need --n >= 1 and --size >= 16, got {args.n}, {args.size}")
    check_work_size(args.size, args.size, "--size")
    methods = split_list(args.methods)
    if not methods:
        raise ConfigError("--methods is empty")
    for name in methods:
        check_model(name, "method")
    if len(set(methods)) != len(methods):
        raise ConfigError(f"--methods repeats a method: {args.methods}")
    check_strategy(args.strategy)
    weights = _parse_weights(args.weights)
    for name in weights:
        if name not in methods:
            raise ConfigError(f"--weights {name}=...: {name} is not among --methods")
    overrides = checked_overrides(args, set(model_names()))
    data_root = args.data_root or default_data_root()
    inputs: list[Any] = [p for p in split_list(args.masks) if Path(p).exists()]
    inputs += [args.images if Path(args.images).exists() else data_root]
    inputs += list(weights.values())
    _check_out_dir(args.out, args.overwrite, inputs)
    images = resolve_images(args.images, data_root)
    kinds = resolve_mask_kinds(split_list(args.masks), data_root if data_root.is_dir() else None)
    inpainters: dict[str, Any] = {}
    for name in methods:  # fail before any work when a method is not available
        try:
            inpainters[name] = make_inpainter(
                name, weights=weights.get(name), device=args.device, **overrides.get(name, {})
            )
        except DataError as exc:
            raise DataError(str(exc)) from None
    config = EvalConfig(
        n=args.n,
        seed=args.seed,
        size=args.size,
        methods=tuple(methods),
        report_rows=args.report_rows,
        strategy=args.strategy,
        data_root=str(data_root),
    )
    jobs = len(kinds) * args.n
    with atomic_dir(args.out, overwrite=args.overwrite, inputs=inputs) as tmp:
        from tubeloc.cli.common import progress, want_progress

        results = evaluate(
            images,
            kinds,
            inpainters,
            config,
            tmp,
            progress=lambda items: progress(items, jobs, "inpaint eval", want_progress(args)),
        )
    print(format_table(results, "psnr"))
    print(f"results in {args.out / 'results.json'}")
    return 0


# ---- run -------------------------------------------------------------------------------------


def load_user_mask(path: Path, shape: tuple[int, ...], args: argparse.Namespace) -> Any:
    """Read a mask file with the user's polarity / threshold / dilation / resize flags."""
    from tubeloc.inpaint.mask_io import dilate, match_size, read_mask

    mask = read_mask(path, invert=args.invert, threshold=args.threshold)
    mask = match_size(mask, shape, resize=args.resize_mask, what=f"mask {path}")
    return dilate(mask, args.dilate) if args.dilate else mask


def masks_by_stem(folder: Path) -> dict[str, Path]:
    """The mask files of ``folder`` by the image stem they belong to: ``<stem>.*`` or
    ``<stem>_mask.*`` (the first in sorted order wins)."""
    from tubeloc.inpaint.data import list_images

    by_stem: dict[str, Path] = {}
    for p in list_images(folder, recursive=False):
        by_stem.setdefault(p.stem, p)
        if p.stem.endswith("_mask"):
            by_stem.setdefault(p.stem[: -len("_mask")], p)
    return by_stem


def pair_masks(images: list[Path], mask: Path) -> list[Path]:
    """The mask of each image: ``mask`` itself (a file) or ``mask/<stem>.*`` (``<stem>_mask.*``).

    Raises:
        DataError: naming the first image without a mask.
    """
    from tubeloc.errors import DataError

    if mask.is_file():
        return [mask] * len(images)
    if not mask.is_dir():
        raise DataError(f"mask {mask} not found")
    by_stem = masks_by_stem(mask)
    missing = [p for p in images if p.stem not in by_stem]
    if missing:
        raise DataError(f"no mask for {missing[0].name} in {mask} ({len(missing)} images lack one)")
    return [by_stem[p.stem] for p in images]


def encode_image(path: Path, rgb: Any) -> bytes:
    """``(H, W, 3)`` RGB, ``(H, W, 4)`` RGBA or ``(H, W)`` gray, uint8 or uint16 → encoded bytes
    in the format of ``path``'s suffix."""
    import cv2

    from tubeloc.errors import ConfigError

    suffix = path.suffix.lower() or ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if suffix in (".jpg", ".jpeg") else []
    order = {3: [2, 1, 0], 4: [2, 1, 0, 3]}
    bgr = rgb if rgb.ndim == 2 else rgb[:, :, order[rgb.shape[2]]]
    try:
        ok, buf = cv2.imencode(suffix, bgr, params)
    except cv2.error:
        ok = False
    if not ok:
        raise ConfigError(f"cannot write images as {suffix!r}")
    return bytes(buf.tobytes())


def _tile_progress(label: str, show: bool, items: Any, total: int) -> Any:
    from tubeloc.cli.common import progress

    return progress(items, total, label, show)


def run_run(args: argparse.Namespace) -> int:
    import numpy as np

    from tubeloc.cli.common import want_progress
    from tubeloc.errors import ConfigError, DataError, OutputExistsError
    from tubeloc.fsutil import check_not_input, write_bytes
    from tubeloc.inpaint.api import inpaint, make_inpainter, model_names
    from tubeloc.inpaint.data import IMAGE_SUFFIXES, list_images
    from tubeloc.inpaint.large import STRATEGIES
    from tubeloc.inpaint.stored import check_format, compose, read_for_inpainting
    from tubeloc.inpaint.tiled import TiledConfig, inpaint_tiled

    check_model_options(args)
    overrides = checked_overrides(args, set(model_names()) | set(STRATEGIES.names()))
    if args.input.is_dir():
        images = list_images(args.input, recursive=False)
        if not images:
            raise DataError(f"image folder {args.input} holds no images")
        if args.out.suffix.lower() in IMAGE_SUFFIXES and not args.out.is_dir():
            raise ConfigError(f"input {args.input} is a folder, so -o must be a folder")
        ext = "." + args.ext.lstrip(".")
        outputs = [args.out / (p.stem + ext) for p in images]
    elif args.input.is_file():
        images = [args.input]
        target = args.out
        if target.is_dir() or not target.suffix:
            target = target / (args.input.stem + ".png")
        outputs = [target]
    else:
        raise DataError(f"input {args.input} not found")
    masks = pair_masks(images, args.mask)
    sources = {p.resolve() for p in [*images, *masks]}
    clash = [o for o in outputs if o.resolve() in sources]
    if clash:
        raise ConfigError(f"output {clash[0]} would replace an input of this command: choose -o")
    if args.input.is_dir():
        check_not_input(args.out, [args.input, args.mask if args.mask.is_dir() else None])
    existing = [o for o in outputs if o.exists()]
    if existing and not args.overwrite:
        raise OutputExistsError(
            f"{existing[0]} exists ({len(existing)} outputs do; use --overwrite to replace them)"
        )
    if len(set(outputs)) != len(outputs):
        raise ConfigError("two inputs share a file stem, so their outputs would collide")
    for suffix in {o.suffix for o in outputs}:  # an unknown format fails before any work
        encode_image(Path("x" + suffix), np.zeros((1, 1, 3), np.uint8))
        if suffix.lower() in LOSSY_SUFFIXES:
            log.warning("%s output is lossy: valid pixels will not stay exact on disk", suffix)
    model = make_inpainter(
        args.model, weights=args.weights, device=args.device, **overrides.get(args.model, {})
    )
    options = overrides.get(args.strategy, {}) if args.strategy != "auto" else {}
    try:
        tiled = TiledConfig(args.tile_above, args.tile_size, args.tile_margin)
    except ValueError as exc:
        raise ConfigError(f"--tile-above/--tile-size/--tile-margin: {exc}") from None
    show = want_progress(args)
    done, seconds = 0, 0.0
    for image_path, mask_path, out_path in _progress(
        args, list(zip(images, masks, outputs, strict=True)), "inpaint"
    ):
        rgb, stored = read_for_inpainting(image_path)
        if stored is not None:  # 16-bit or alpha: the 8-bit view is inpainted, the fill put back
            check_format(stored, out_path.suffix, image_path)
        mask = load_user_mask(mask_path, rgb.shape, args)
        t0 = time.perf_counter()
        if rgb.shape[0] * rgb.shape[1] > tiled.above_px:  # bounded memory: tile by tile
            result = inpaint_tiled(
                rgb,
                mask,
                lambda im, m: inpaint(im, m, model=model, strategy=args.strategy, **options),
                tiled,
                progress=functools.partial(_tile_progress, f"tiles of {image_path.name}", show),
            )
        else:
            result = inpaint(rgb, mask, model=model, strategy=args.strategy, **options)
        seconds += time.perf_counter() - t0
        if stored is not None:
            result = compose(stored, result, mask)
            stored = None
        write_bytes(out_path, encode_image(out_path, result), overwrite=args.overwrite)
        log.info("%s: hole %.1f %% → %s", image_path.name, 100 * mask.mean(), out_path)
        done += 1
    print(f"{done} image(s) inpainted with {args.model} → {args.out} ({seconds:.1f} s inpainting)")
    return 0
