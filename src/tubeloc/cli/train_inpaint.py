"""``tubeloc train inpaint|autoencoder|export-inpaint``: the inpainting networks (``inpaint.md``).

::

    tubeloc train inpaint --model deepgin|mdfb --data DIR|train --out DIR [--size S --batch B
                          --steps N --steps-per-epoch K --warmup-epochs E --gan-epochs E
                          --lr-g LR --lr-d LR --threads T --resume --print-params
                          --set model.ngf=16 --set train.val_every=100 --set loss.hole=5]
    tubeloc train autoencoder --data DIR|train --out DIR [--width W --size S --steps N ...]
    tubeloc train export-inpaint WEIGHTS.pt --model deepgin|mdfb --out MODEL.onnx

``--data train`` = ``$TUBELOC_DATA_ROOT/inpaint`` or ``../shared/data/inpaint``; a data root
trains on its held-out split's train files only; any other folder trains on all its images.
torch is imported only when a command runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from tubeloc.errors import ConfigError, DataError

NAMESPACES = ("train", "model", "loss")


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``inpaint``, ``autoencoder`` and ``export-inpaint`` under ``tubeloc train``."""
    p = sub.add_parser(
        "inpaint",
        parents=[common],
        help="train DeepGIN or the gated MDFB inpainting model",
        description="Train DeepGIN (inpaint.md §2) or the gated MDFB model (§3): three masks per "
        "image per step, L1 warm-up then the GAN phase, Adam β1 = 0.5 with the source's "
        "schedules, checkpoints with --resume, validation on held-out images. "
        "Settings: --set train.KEY=V (TrainConfig), model.KEY=V (network config), loss.KEY=V.",
    )
    p.add_argument("--model", choices=["deepgin", "mdfb"], required=True, help="network")
    p.add_argument("--data", default="train", help="data root, image folder, or 'train'")
    p.add_argument("--out", "-o", type=Path, help="run folder (required unless --print-params)")
    p.add_argument("--size", type=int, help="training size (default 256)")
    p.add_argument("--batch", type=int, help="images per step, × 3 masks (default 4)")
    p.add_argument("--steps", type=int, help="stop after this many steps in total")
    p.add_argument("--steps-per-epoch", type=int, help="steps per epoch of the schedule")
    p.add_argument("--warmup-epochs", type=float, help="L1-only epochs (DeepGIN 10, MDFB 5)")
    p.add_argument("--gan-epochs", type=float, help="epochs with D (DeepGIN 100, MDFB 95)")
    p.add_argument("--lr-g", type=float, help="generator lr (default 1e-4)")
    p.add_argument("--lr-d", type=float, help="discriminator lr (default 4e-4)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default 1)")
    p.add_argument("--device", help="torch device (default cpu)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--progress", action="store_true", help="progress bar even when not a tty")
    p.add_argument(
        "--print-params",
        action="store_true",
        help="print parameter counts of the generator(s) and discriminator and exit",
    )
    p.set_defaults(func=run_inpaint)

    a = sub.add_parser(
        "autoencoder",
        parents=[common],
        help="train the EN/DE autoencoder (aux-branch target and stand-in feature extractor)",
        description="Train the VGG16-like EN/DE autoencoder (inpaint.md §3-4) for L1 "
        "reconstruction. Settings: --set train.KEY=V (AutoencoderTrainConfig).",
    )
    a.add_argument("--data", default="train", help="data root, image folder, or 'train'")
    a.add_argument("--out", "-o", type=Path, required=True, help="run folder")
    a.add_argument("--width", type=float, help="channel multiplier (default 0.25)")
    a.add_argument("--size", type=int, help="training crop size (default 128)")
    a.add_argument("--steps", type=int, help="optimizer steps (default 2000)")
    a.add_argument("--threads", type=int, help="torch CPU threads (default 1)")
    a.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    a.add_argument("--progress", action="store_true", help="progress bar even when not a tty")
    a.set_defaults(func=run_autoencoder)

    e = sub.add_parser(
        "export-inpaint",
        parents=[common],
        help="export an inpainting generator to ONNX (test-time graph, parity-checked)",
        description="Export DeepGIN or MDFB (test-time graph: no auxiliary branch) to ONNX and "
        "check ONNX Runtime against torch on random inputs.",
    )
    e.add_argument("weights", nargs="?", help="checkpoint .pt (default: the shipped one)")
    e.add_argument("--model", choices=["deepgin", "mdfb"], required=True, help="network")
    e.add_argument("--out", "-o", type=Path, required=True, help="the .onnx file to write")
    e.add_argument("--size", type=int, default=256, help="example input size (default 256)")
    e.set_defaults(func=run_export)


def data_path(text: str) -> Path:
    """``train`` → the shared inpainting data root; anything else is a path."""
    if text != "train":
        return Path(text)
    candidates = []
    if os.environ.get("TUBELOC_DATA_ROOT"):
        candidates.append(Path(os.environ["TUBELOC_DATA_ROOT"]))
    candidates += [
        Path.cwd().parent / "shared" / "data",
        Path(__file__).resolve().parents[3].parent / "shared" / "data",
    ]
    for c in candidates:
        if (c / "inpaint" / "train").is_dir():
            return c / "inpaint"
    raise DataError(
        "--data train: no shared/data/inpaint found (set TUBELOC_DATA_ROOT or pass a folder)"
    )


def _overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    from tubeloc.cli.common import resolve_overrides

    overrides = resolve_overrides(args)
    for ns in overrides:
        if ns not in NAMESPACES:
            raise ConfigError(f"unknown config namespace {ns!r} (valid: {', '.join(NAMESPACES)})")
    return overrides


def parameter_report(model: str, model_config: dict[str, Any]) -> dict[str, Any]:
    """Parameter counts of ``model`` (generator parts and discriminator)."""
    import torch

    from tubeloc.inpaint.deep import build
    from tubeloc.inpaint.nets import count_parameters
    from tubeloc.inpaint.train import _build_discriminator

    with torch.device("meta"):
        net = build(model, model_config)
        disc = _build_discriminator(model, dataclasses.asdict(net.config))
    report: dict[str, Any] = {"generator": count_parameters(net)}
    if model == "deepgin":
        report["coarse (G1)"] = count_parameters(net.coarse)
        if net.refine is not None:
            report["refinement (G2)"] = count_parameters(net.refine)
        report["source"] = "42.9 M full (SPD-MSSA-BP), 8.2 M coarse-only at ngf 64"
    else:
        if net.aux_branch is not None:
            report["aux branch (training only)"] = count_parameters(net.aux_branch)
            report["test-time generator"] = report["generator"] - (
                0 if net.config.concat_aux else report["aux branch (training only)"]
            )
    report["discriminator"] = count_parameters(disc)
    return report


def run_inpaint(args: argparse.Namespace) -> int:
    from tubeloc.config import config_from_dict

    overrides = _overrides(args)
    model_config = dict(overrides.get("model", {}))
    if args.print_params:
        report = parameter_report(args.model, model_config)
        for key, value in report.items():
            shown = f"{value:,} ({value / 1e6:.2f} M)" if isinstance(value, int) else value
            print(f"{args.model} {key}: {shown}")
        return 0
    if args.out is None:
        raise ConfigError("train inpaint: --out is required")
    from tubeloc.inpaint.train import TrainConfig, train_inpaint

    values = dict(overrides.get("train", {}))
    values["model"] = args.model
    flag_map = {
        "size": "size",
        "batch": "batch_images",
        "steps_per_epoch": "steps_per_epoch",
        "warmup_epochs": "warmup_epochs",
        "gan_epochs": "gan_epochs",
        "lr_g": "lr_g",
        "lr_d": "lr_d",
        "threads": "threads",
        "device": "device",
    }
    for flag, key in flag_map.items():
        if getattr(args, flag) is not None:
            values[key] = getattr(args, flag)
    values.setdefault("seed", args.seed)
    if "loss" in overrides:
        values["loss_weights"] = {k: float(v) for k, v in overrides["loss"].items()}
    config = config_from_dict(TrainConfig, values, where="train")
    from tubeloc.cli.common import want_progress

    summary = train_inpaint(
        config,
        data_path(args.data),
        args.out,
        model_config=model_config,
        steps=args.steps,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=want_progress(args),
    )
    print(json.dumps(summary))
    return 0


def run_autoencoder(args: argparse.Namespace) -> int:
    from tubeloc.config import config_from_dict
    from tubeloc.inpaint.train import AutoencoderTrainConfig, train_autoencoder

    overrides = _overrides(args)
    values = dict(overrides.get("train", {}))
    for flag in ("width", "size", "steps", "threads"):
        if getattr(args, flag) is not None:
            values[flag] = getattr(args, flag)
    values.setdefault("seed", args.seed)
    config = config_from_dict(AutoencoderTrainConfig, values, where="train")
    from tubeloc.cli.common import want_progress

    summary = train_autoencoder(
        config,
        data_path(args.data),
        args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=want_progress(args),
    )
    print(json.dumps(summary))
    return 0


def run_export(args: argparse.Namespace) -> int:
    from tubeloc.inpaint.export import export_onnx

    result = export_onnx(
        args.model, args.weights, args.out, size=args.size, overwrite=args.overwrite
    )
    print(
        f"wrote {result['path']} (max |onnx - torch| = {result['max_abs_diff']:.2e} "
        f"on a {args.size}x{args.size} input)"
    )
    return 0
