"""``tubeloc train pairs|descriptor|export``: the learned descriptor (``deep.md`` §1–2).

::

    tubeloc train pairs --data SPEC [--data SPEC ...] --show N --out DIR [--augment full|warp]
    tubeloc train descriptor --data SPEC [...] --out DIR [--epochs E --batch B --lr LR
                             --optimizer adam|sgd --augment full|warp --input-norm none|lcn
                             --objective hog|metric --hog-weight W --temperature T
                             --exclude-radius R --hard-negatives H --hard-range MIN MAX
                             --val-every S
                             --resume --threads T
                             --max-steps S --max-minutes M --device auto|cpu|cuda]
    tubeloc train export WEIGHTS.pt --out MODEL.onnx [--int8] [--prune-conv2 K]
                         [--calibration DATA]

``SPEC`` = an image folder, a dataset manifest (``.toml``), either with ``@START:STOP``, or
``synth:PRESET[@SEED]`` (see :mod:`tubeloc.nn.data`). torch is imported only when they run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tubeloc.errors import ConfigError


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``pairs``, ``descriptor`` and ``export`` under ``tubeloc train``."""
    data_help = (
        "training source: image folder, manifest .toml (optionally @START:STOP), or "
        "synth:PRESET[@SEED] (repeatable)"
    )

    p = sub.add_parser(
        "pairs",
        parents=[common],
        help="write example training pairs as PNG grids",
        description="Draw training pairs (deep.md §2) and save them as PNG grids "
        "(left: network input, right: the image whose HOG is the target).",
    )
    p.add_argument("--data", action="append", required=True, help=data_help)
    p.add_argument("--show", type=int, default=16, help="number of pairs (default 16)")
    p.add_argument("--per-grid", type=int, default=8, help="pairs per PNG (default 8)")
    p.add_argument("--augment", choices=["full", "warp"], default="full", help="pair recipe")
    p.add_argument("--out", "-o", type=Path, required=True, help="folder for the PNGs")
    p.set_defaults(func=run_pairs)

    d = sub.add_parser(
        "descriptor",
        parents=[common],
        help="train the CALC-style descriptor network",
        description="Self-supervised training of the CALC-style encoder (deep.md §1-2): "
        "against HOG (objective hog, the source's) or with InfoNCE on its own descriptor "
        "(objective metric, §2b); checkpoints with resume, validation recall@1 per epoch.",
    )
    d.add_argument("--data", action="append", required=True, help=data_help)
    d.add_argument("--out", "-o", type=Path, required=True, help="run folder")
    d.add_argument("--epochs", type=int, help="passes over the data (default 30)")
    d.add_argument("--batch", type=int, help="images per step (default 64)")
    d.add_argument("--lr", type=float, help="learning rate (default 3e-4 adam)")
    d.add_argument("--optimizer", choices=["adam", "sgd"], help="default adam")
    d.add_argument("--augment", choices=["full", "warp"], help="pairs: full (§2) or warp (CALC)")
    d.add_argument(
        "--max-shift", type=float, help="largest warp corner move, share of a side (default 0.25)"
    )
    d.add_argument(
        "--input-norm", choices=["none", "lcn"], help="network input: plain (default) or lcn"
    )
    d.add_argument(
        "--objective",
        choices=["hog", "metric"],
        help="loss: hog (deep.md §1, default) or metric (InfoNCE on the descriptor, §2b)",
    )
    d.add_argument("--hog-weight", type=float, help="metric: weight of the HOG term (default 0)")
    d.add_argument("--temperature", type=float, help="metric: InfoNCE temperature (default 0.07)")
    d.add_argument(
        "--exclude-radius",
        type=int,
        help="metric: batch places this close to the anchor are not negatives (default 10)",
    )
    d.add_argument(
        "--hard-negatives",
        type=int,
        help="metric: batch slots given to route neighbours of other batch images (default 0)",
    )
    d.add_argument(
        "--hard-range",
        type=int,
        nargs=2,
        metavar=("MIN", "MAX"),
        help="metric: positions between a hard negative and its anchor (default 3 10)",
    )
    d.add_argument(
        "--val-every", type=int, help="also validate every this many steps (default: epoch ends)"
    )
    d.add_argument(
        "--init-weights",
        help="start the encoder from these weights (shipped name or .pt): fine-tuning",
    )
    d.add_argument(
        "--prune-conv2",
        type=int,
        metavar="K",
        help="prune-aware training: keep only the K conv2 channels (of 128) that matter most "
        "to conv3 at the start, the rest held at 0 (export with --prune-conv2 K)",
    )
    d.add_argument("--threads", type=int, help="torch CPU threads (default 1)")
    d.add_argument("--device", choices=["auto", "cpu", "cuda"], help="default auto")
    d.add_argument("--max-steps", type=int, help="stop after this many steps in total")
    d.add_argument("--max-minutes", type=float, help="stop after this many minutes")
    d.add_argument("--val-fraction", type=float, help="places held out per source (default 0.1)")
    d.add_argument("--checkpoint-every", type=int, help="steps between checkpoints (default 50)")
    d.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    d.add_argument("--onnx", action="store_true", help="also export OUT/encoder.onnx at the end")
    d.add_argument("--progress", action="store_true", help="progress bar even when not a tty")
    d.set_defaults(func=run_descriptor)

    e = sub.add_parser(
        "export",
        parents=[common],
        help="export encoder weights to ONNX (with a parity check)",
        description="Export a CALC encoder (.pt weights or a training checkpoint) to ONNX and "
        "check it against torch.",
    )
    e.add_argument(
        "weights",
        help="encoder .pt, checkpoint.pt, or a shipped name (ours, warp, random, metric)",
    )
    e.add_argument("--out", "-o", type=Path, required=True, help="the .onnx file to write")
    e.add_argument(
        "--int8",
        action="store_true",
        help="write a static int8 model instead (needs --calibration; see calc.precision)",
    )
    e.add_argument(
        "--calibration",
        action="append",
        default=[],
        metavar="DATA",
        help="training-side frames for the int8 activation ranges (as --data; repeatable)",
    )
    e.add_argument("--calibration-frames", type=int, default=64, help="frames used (default 64)")
    e.add_argument(
        "--prune-conv2",
        type=int,
        metavar="K",
        help="keep only the K conv2 channels (of 128) that matter most to conv3 on the "
        "calibration frames: faster, approximate (needs --calibration; tubeloc.nn.prune); "
        "weights from prune-aware training keep the channels they were trained with",
    )
    e.set_defaults(func=run_export)


def run_pairs(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from tubeloc.fsutil import check_writable, write_bytes
    from tubeloc.nn.data import load_sources
    from tubeloc.nn.pairs import PairConfig, PairSampler

    if args.show < 1 or args.per_grid < 1:
        raise ConfigError("--show and --per-grid must be >= 1")
    data = load_sources(args.data)
    config = PairConfig(args.augment)
    sampler = PairSampler(list(data.images), data.groups(), config)
    rng = np.random.default_rng(args.seed)
    picks = rng.choice(len(data), size=args.show, replace=args.show > len(data))
    names = [
        args.out / f"pairs_{k:03d}.png"
        for k in range((args.show + args.per_grid - 1) // args.per_grid)
    ]
    for name in names:
        check_writable(name, args.overwrite)
    for k, name in enumerate(names):
        rows = []
        for i in picks[k * args.per_grid : (k + 1) * args.per_grid]:
            first, second = sampler.pair(int(i), rng)
            gap = np.full((first.shape[0], 4), 255, np.uint8)
            rows.append(np.hstack([first, gap, second]))
            rows.append(np.full((4, rows[-1].shape[1]), 255, np.uint8))
        ok, png = cv2.imencode(".png", np.vstack(rows[:-1]))
        if not ok:  # pragma: no cover - OpenCV failure
            raise ConfigError("could not encode PNG")
        write_bytes(name, png.tobytes(), overwrite=args.overwrite)
    print(f"wrote {args.show} pairs ({args.augment}) from {len(data)} images to {args.out}")
    for name in names:
        print(f"  {name}")
    return 0


def run_descriptor(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import want_progress
    from tubeloc.nn.train import TrainConfig, train

    fields = {
        "epochs": args.epochs,
        "batch": args.batch,
        "lr": args.lr,
        "optimizer": args.optimizer,
        "augment": args.augment,
        "input_norm": args.input_norm,
        "max_shift": args.max_shift,
        "threads": args.threads,
        "device": args.device,
        "max_steps": args.max_steps,
        "max_minutes": args.max_minutes,
        "val_fraction": args.val_fraction,
        "checkpoint_every": args.checkpoint_every,
        "objective": args.objective,
        "hog_weight": args.hog_weight,
        "temperature": args.temperature,
        "exclude_radius": args.exclude_radius,
        "hard_negatives": args.hard_negatives,
        "hard_range": tuple(args.hard_range) if args.hard_range else None,
        "val_every": args.val_every,
        "init_weights": args.init_weights,
        "prune_conv2": args.prune_conv2,
    }
    overrides: dict[str, Any] = {k: v for k, v in fields.items() if v is not None}
    if args.optimizer == "sgd" and args.lr is None:
        overrides["lr"] = 0.0009  # CALC's base learning rate (deep.md §1)
    try:
        config = TrainConfig(seed=args.seed, **overrides)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None
    bar = None
    if want_progress(args):
        from tqdm import tqdm

        bar = tqdm(total=None, desc="train", unit="step", file=sys.stderr, dynamic_ncols=True)

    def progress(step: int, total: int, loss: float) -> None:
        if bar is not None:
            bar.total = total
            bar.n = step
            bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
            bar.refresh()

    try:
        result = train(
            args.data,
            args.out,
            config,
            resume=args.resume,
            overwrite=args.overwrite,
            progress=progress,
        )
    finally:
        if bar is not None:
            bar.close()
    val = result.history.get("val", [])
    last = val[-1]["recall_at_1"] if val else float("nan")
    state = "finished" if result.finished else "stopped (resume with --resume)"
    print(f"{state} after {result.steps} steps; last validation recall@1 {last:.3f}")
    print(f"encoder: {result.encoder}")
    if result.best_encoder:
        print(f"best encoder: {result.best_encoder}")
    if args.onnx and result.encoder is not None:
        from tubeloc.nn.export import export_onnx, parity
        from tubeloc.nn.weights import load_encoder

        encoder, _ = load_encoder(result.encoder)
        onnx_path = export_onnx(encoder, args.out / "encoder.onnx", overwrite=True)
        print(f"onnx: {onnx_path} (max |torch - onnx| {parity(encoder, onnx_path):.2e})")
    return 0


def run_export(args: argparse.Namespace) -> int:
    import numpy as np

    from tubeloc.fsutil import check_writable, write_bytes
    from tubeloc.nn.export import export_onnx, parity
    from tubeloc.nn.weights import load_encoder, resolve_weights

    prune = args.prune_conv2 is not None
    path = resolve_weights(args.weights, ".pt")
    encoder, meta = load_encoder(path)
    trained_keep = meta.get("conv2_keep")  # prune-aware training chose these channels
    if trained_keep is not None and prune and args.prune_conv2 != len(trained_keep):
        raise ConfigError(
            f"{path} was trained with {len(trained_keep)} conv2 channels; "
            f"--prune-conv2 {args.prune_conv2} differs"
        )
    need_calibration = args.int8 or (prune and trained_keep is None)
    if bool(args.calibration) != need_calibration:
        raise ConfigError(
            "--calibration DATA goes with --int8 or --prune-conv2 K (both need it; not for "
            "weights from prune-aware training, which carry their channels)"
        )
    if not args.int8 and not prune:
        out = export_onnx(encoder, args.out, overwrite=args.overwrite)
        diff = parity(encoder, out)
        print(json.dumps({"onnx": str(out), "from": str(path), "max_abs_diff": diff}))
        return 0
    from tubeloc.nn.export import agreement, calibration_inputs, onnx_bytes, quantize_int8

    check_writable(args.out, args.overwrite)
    if prune:
        from tubeloc.nn.prune import CONV2_CHANNELS, keep_top

        if not 1 <= args.prune_conv2 <= CONV2_CHANNELS:
            raise ConfigError(f"--prune-conv2 must be in [1, {CONV2_CHANNELS}]")
    fp32 = onnx_bytes(encoder)
    model = fp32
    info: dict[str, Any] = {"from": str(path)}
    if args.calibration:
        inputs = calibration_inputs(args.calibration, args.calibration_frames)
        info["calibration_frames"] = len(inputs)
    else:  # weights from prune-aware training: the check runs on seeded inputs
        inputs = np.random.default_rng(0).random((4, 1, 120, 160), dtype=np.float32)
    if prune:
        from tubeloc.nn.prune import conv2_importance, prune_conv2

        if trained_keep is not None:
            keep = np.asarray(trained_keep, np.int64)
            info["conv2_from"] = "training"
        else:
            keep = keep_top(conv2_importance(encoder, inputs), args.prune_conv2)
        model = prune_conv2(fp32, keep)
        info["conv2_channels"] = keep.tolist()
    if args.int8:
        out = quantize_int8(model, inputs, args.out, overwrite=args.overwrite)
        info["int8"] = True
    else:
        out = write_bytes(args.out, model, overwrite=args.overwrite)
    cos = agreement(fp32, out, inputs)
    print(json.dumps({"onnx": str(out), **info, "min_cosine_vs_fp32": cos}))
    return 0
