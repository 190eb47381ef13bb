"""``tubeloc train inpaint|autoencoder|export-inpaint``: the inpainting networks (``inpaint.md``).

::

    tubeloc train inpaint --model MODEL --data DIR|train --out DIR [--size S --batch B
                          --steps N --steps-per-epoch K --warmup-epochs E --gan-epochs E
                          --lr-g LR --lr-d LR --threads T --resume --print-params
                          --set model.ngf=16 --set train.val_every=100 --set loss.hole=5]
    tubeloc train autoencoder --data DIR|train --out DIR [--width W --size S --steps N ...]
    tubeloc train export-inpaint WEIGHTS.pt --model MODEL --out MODEL.onnx

``MODEL`` is any generator of ``GENERATORS`` (``deepgin``, ``mdfb``; ``tubeloc list generators``).
``--data train`` = ``$TUBELOC_DATA_ROOT/inpaint`` or ``../shared/data/inpaint``; a data root
trains on its held-out split's train files only; any other folder trains on all its images.
The defaults in ``--help`` are read from the config dataclasses and the recipes' schedules.
torch is imported only when a command runs.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from tubeloc.cli.common import show_default, with_default
from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.generators import GENERATORS
from tubeloc.inpaint.train_config import AutoencoderTrainConfig, TrainConfig

NAMESPACES = ("train", "model", "loss")

# flag → TrainConfig field (the flags of ``train inpaint`` that set one)
FLAGS = {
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
AUTOENCODER_FLAGS = {"width": "width", "size": "size", "steps": "steps", "threads": "threads"}


def _per_model(text: str, key: str) -> str:
    """``text (default: deepgin 10, mdfb 5)``: field ``key`` of each generator's schedule."""
    values = [
        f"{n} {show_default(getattr(GENERATORS.entry(n).cls.schedule, key))}"
        for n in GENERATORS.names()
    ]
    return f"{text} (default: {', '.join(values)})"


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``inpaint``, ``autoencoder`` and ``export-inpaint`` under ``tubeloc train``."""
    models = GENERATORS.names()
    p = sub.add_parser(
        "inpaint",
        parents=[common],
        help=f"train an inpainting generator ({', '.join(models)})",
        description="Train an inpainting generator — DeepGIN (inpaint.md §2), the gated MDFB "
        "model (§3), any registered one — from its recipe: three masks per image per step, "
        "L1 warm-up then the GAN phase, Adam β1 = 0.5 with the source's schedules, "
        "checkpoints with --resume, validation on held-out images. "
        "Settings: --set train.KEY=V (TrainConfig), model.KEY=V (network config), loss.KEY=V.",
    )
    p.add_argument("--model", choices=models, required=True, help="network")
    p.add_argument("--data", default="train", help="data root, image folder, or 'train'")
    p.add_argument("--out", "-o", type=Path, help="run folder (required unless --print-params)")
    p.add_argument("--size", type=int, help=with_default("training size", TrainConfig, "size"))
    p.add_argument(
        "--batch",
        type=int,
        help=with_default("images per step, × 3 masks", TrainConfig, "batch_images"),
    )
    p.add_argument("--steps", type=int, help="stop after this many steps in total")
    p.add_argument("--steps-per-epoch", type=int, help="steps per epoch of the schedule")
    p.add_argument(
        "--warmup-epochs", type=float, help=_per_model("L1-only epochs", "warmup_epochs")
    )
    p.add_argument("--gan-epochs", type=float, help=_per_model("epochs with D", "gan_epochs"))
    p.add_argument("--lr-g", type=float, help=_per_model("generator lr", "lr_g"))
    p.add_argument("--lr-d", type=float, help=_per_model("discriminator lr", "lr_d"))
    p.add_argument(
        "--threads", type=int, help=with_default("torch CPU threads", TrainConfig, "threads")
    )
    p.add_argument("--device", help=with_default("torch device", TrainConfig, "device"))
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
    ae = AutoencoderTrainConfig
    a.add_argument("--width", type=float, help=with_default("channel multiplier", ae, "width"))
    a.add_argument("--size", type=int, help=with_default("training crop size", ae, "size"))
    a.add_argument("--steps", type=int, help=with_default("optimizer steps", ae, "steps"))
    a.add_argument("--threads", type=int, help=with_default("torch CPU threads", ae, "threads"))
    a.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    a.add_argument("--progress", action="store_true", help="progress bar even when not a tty")
    a.set_defaults(func=run_autoencoder)

    e = sub.add_parser(
        "export-inpaint",
        parents=[common],
        help="export an inpainting generator to ONNX (test-time graph, parity-checked)",
        description="Export a generator (DeepGIN, MDFB, ...; test-time graph: no training-only "
        "branch) to ONNX and check ONNX Runtime against torch on random inputs.",
    )
    e.add_argument("weights", nargs="?", help="checkpoint .pt (default: the shipped one)")
    e.add_argument("--model", choices=models, required=True, help="network")
    e.add_argument("--out", "-o", type=Path, required=True, help="the .onnx file to write")
    e.add_argument("--size", type=int, default=256, help="example input size (default %(default)s)")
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
    from tubeloc.cli.common import checked_overrides

    return checked_overrides(args, NAMESPACES)


def _train_config(
    args: argparse.Namespace,
    overrides: dict[str, dict[str, Any]],
    config_cls: type,
    flags: dict[str, str],
    **fixed: Any,
) -> Any:
    """``config_cls`` from ``--set train.*``, the ``flags`` given (flag → field) and ``fixed``;
    the seed from ``--seed`` unless ``--set train.seed`` gives one."""
    from tubeloc.config import config_from_dict

    values = {**overrides.get("train", {}), **fixed}
    for flag, key in flags.items():
        if getattr(args, flag) is not None:
            values[key] = getattr(args, flag)
    values.setdefault("seed", args.seed)
    return config_from_dict(config_cls, values, where="train")


def run_inpaint(args: argparse.Namespace) -> int:
    overrides = _overrides(args)
    model_config = dict(overrides.get("model", {}))
    if args.print_params:
        from tubeloc.inpaint.deep import parameter_report

        report = parameter_report(args.model, model_config)
        for key, value in report.items():
            shown = f"{value:,} ({value / 1e6:.2f} M)" if isinstance(value, int) else value
            print(f"{args.model} {key}: {shown}")
        return 0
    if args.out is None:
        raise ConfigError("train inpaint: --out is required")
    from tubeloc.inpaint.train import train_inpaint

    fixed: dict[str, Any] = {"model": args.model}
    if "loss" in overrides:
        fixed["loss_weights"] = {k: float(v) for k, v in overrides["loss"].items()}
    config = _train_config(args, overrides, TrainConfig, FLAGS, **fixed)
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
    from tubeloc.inpaint.train import train_autoencoder

    overrides = _overrides(args)
    config = _train_config(args, overrides, AutoencoderTrainConfig, AUTOENCODER_FLAGS)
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
