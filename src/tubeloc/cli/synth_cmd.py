"""``tubeloc synth``: synthetic street datasets and the speed resampler for real traversals.

Subcommands (give the common flags after the subcommand)::

    tubeloc synth route --preset demo --out DIR [--size 640x480] [--length M] [--fps F]
                        [--frames N] [--video] [--format jpg|png] [--seed S] [--overwrite]
                        [--set synth.key=value ...]
    tubeloc synth resample QUERY_DIR --gt synchronized|FILE --reference REF_DIR
                        --profile PROFILE --out DIR [--name NAME] [--fps F] [--relative]
        PROFILE = constant:RATE | varying[:RATE] | stops[:RATE]
                | nordland:SEASON|CSV[:START_S[:DURATION_S]]   (RATE = source frames per frame)
    tubeloc synth presets
    tubeloc synth check MANIFEST [--tolerance T] [--seq-len L]

Precedence for ``route``: preset < ``--config`` file's ``[synth]`` table < ``--set synth.*`` <
explicit flags (``--size``, ``--length``, ...). Keys nest with dots (``--set
synth.traversals.night_stops.condition.noise=0.02``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from tubeloc.cli.common import library_default, number_in


def register(subparsers: Any, common: argparse.ArgumentParser) -> None:
    """Add the ``synth`` command and its subcommands."""
    from tubeloc.synth.check import realism_report
    from tubeloc.synth.resample import resample_traversal

    p = subparsers.add_parser(
        "synth",
        parents=[common],
        help="make synthetic routes; resample real traversals",
        description="Synthetic street datasets with exact ground truth, and a resampler that "
        "replays a real query traversal at another speed (with stops).",
    )
    sub = p.add_subparsers(dest="synth_command", metavar="SUBCOMMAND", parser_class=type(p))

    r = sub.add_parser(
        "route",
        parents=[common],
        help="render a synthetic dataset",
        description="Render a synthetic street dataset (frames, metadata, exact "
        "ground truth, manifest.toml).",
    )
    r.add_argument("--preset", default="demo", help="scenario preset (see `tubeloc synth presets`)")
    r.add_argument("--out", "-o", type=Path, required=True, help="dataset folder to create")
    r.add_argument("--size", help="frame size WxH, e.g. 640x480")
    r.add_argument("--length", type=float, help="route length in metres")
    r.add_argument("--fps", type=float, help="frame rate")
    r.add_argument("--frames", type=int, help="at most N frames per traversal")
    r.add_argument("--video", action="store_true", help="write one MP4 per traversal")
    r.add_argument("--format", choices=["jpg", "png"], help="image format of the frames")
    r.set_defaults(func=run_route)

    s = sub.add_parser(
        "resample",
        parents=[common],
        help="replay a real traversal at another speed",
        description="Drop and repeat the frames of a real query traversal along a "
        "speed profile and rewrite its ground truth.",
    )
    s.add_argument("query", type=Path, help="image folder of the query traversal")
    s.add_argument("--gt", required=True, help="'synchronized' or a ground-truth file")
    s.add_argument("--reference", type=Path, required=True, help="the reference traversal")
    s.add_argument(
        "--profile",
        default="stops",
        help="constant:RATE | varying[:RATE] | stops[:RATE] | "
        "nordland:SEASON|CSV[:START_S[:DURATION_S]] (RATE = source frames per "
        "output frame, default 1)",
    )
    s.add_argument("--out", "-o", type=Path, required=True, help="dataset folder to create")
    s.add_argument("--name", help="name of the new traversal (default QUERY_PROFILE)")
    s.add_argument(
        "--fps", type=float, **library_default(resample_traversal, "fps", "output frame rate")
    )
    s.add_argument(
        "--relative",
        action="store_true",
        help="write the reference path relative to --out (default absolute)",
    )
    s.set_defaults(func=run_resample)

    pr = sub.add_parser("presets", parents=[common], help="list the scenario presets")
    pr.set_defaults(func=run_presets)

    c = sub.add_parser(
        "check",
        parents=[common],
        help="realism numbers of a dataset",
        description="Consecutive-frame APD, single-NN and naive sequence "
        "precision on 64x48 patch-normalized frames (JSON).",
    )
    c.add_argument("manifest", type=Path)
    c.add_argument(
        "--tolerance",
        type=number_in(0, math.inf, integer=True),
        **library_default(realism_report, "tolerance", "frame tolerance"),
    )
    c.add_argument(
        "--seq-len", type=int, **library_default(realism_report, "seq_len", "sequence length")
    )
    c.set_defaults(func=run_check)

    def _help(args: argparse.Namespace) -> int:
        p.print_help(sys.stderr)
        return 2

    p.set_defaults(func=_help)


def run_route(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import Progress, checked_overrides, parse_size, want_progress
    from tubeloc.synth.route import apply_overrides, preset, write_dataset

    config = preset(args.preset)
    resolved = checked_overrides(args, ("synth",), command="tubeloc synth")
    overrides: dict[str, Any] = dict(resolved.get("synth", {}))
    if args.size:
        overrides["size"] = list(parse_size(args.size, "--size", positive=False))
    for key, value in (
        ("length", args.length),
        ("fps", args.fps),
        ("max_frames", args.frames),
        ("image_format", args.format),
    ):
        if value is not None:
            overrides[key] = value
    if args.video:
        overrides["video"] = True
    if overrides:
        config = apply_overrides(config, overrides)
    bars: dict[str, Progress] = {}
    enabled = want_progress(args)

    def progress(name: str, done: int, total: int) -> None:
        if name not in bars:
            for bar in bars.values():
                bar.close()
            bars[name] = Progress(total, f"{name:>14}", enabled)
        bars[name].update()

    try:
        # --seed (default 0) overrides the config's seed only when non-zero, so that
        # --set synth.seed=S works too.
        manifest = write_dataset(
            config, args.out, overwrite=args.overwrite, seed=args.seed or None, progress=progress
        )
    finally:
        for bar in bars.values():
            bar.close()
    info = json.loads((manifest.parent / "synth_config.json").read_text(encoding="utf-8"))
    print(
        f"wrote {manifest.parent} (preset {args.preset}, seed {info['seed']}, "
        f"{config.size[0]}x{config.size[1]} at {config.fps:g} fps)"
    )
    for name, n in info["frames"].items():
        print(f"  {name:<16} {n:6d} frames")
    print(f"manifest: {manifest}")
    return 0


def run_resample(args: argparse.Namespace) -> int:
    from tubeloc.synth.resample import resample_traversal

    result = resample_traversal(
        args.query,
        args.gt,
        args.reference,
        args.profile,
        args.out,
        name=args.name,
        fps=args.fps,
        seed=args.seed,
        overwrite=args.overwrite,
        relative_paths=args.relative,
    )
    src = result.source_index
    repeats = int((src[1:] == src[:-1]).sum())
    print(
        f"wrote {result.folder}: {len(src)} frames from {result.n_source} source frames "
        f"({repeats} repeated, {result.n_source - len(set(src.tolist()))} skipped)"
    )
    print(f"manifest: {result.manifest}")
    return 0


def run_presets(args: argparse.Namespace) -> int:
    from tubeloc.synth.route import PRESETS

    for name in sorted(PRESETS):
        cfg = PRESETS[name]()
        names = ", ".join(t.name for t in cfg.traversals)
        print(f"{name:<10} {cfg.length:g} m, {cfg.size[0]}x{cfg.size[1]}: {names}")
    return 0


def run_check(args: argparse.Namespace) -> int:
    from tubeloc.synth.check import realism_report

    report = realism_report(args.manifest, args.tolerance, args.seq_len)
    print(json.dumps(report, indent=2))
    return 0
