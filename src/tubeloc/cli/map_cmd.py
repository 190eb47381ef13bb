"""``tubeloc map build`` / ``tubeloc map info``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tubeloc.cli.common import add_source_options, split_list

DEFAULT_METHODS = "nn,seqslam,ablem"


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("map", help="build or inspect route maps", parents=[common])
    msub = p.add_subparsers(dest="map_command", metavar="SUBCOMMAND", parser_class=type(p))
    b = msub.add_parser(
        "build",
        parents=[common],
        help="learn a route map from a reference traversal",
        description="Describe every frame of a reference traversal and write one route-map file.",
    )
    b.add_argument("source", help="video file or image folder of the reference traversal")
    b.add_argument("-o", "--out", type=Path, required=True, help="route map to write (.tlmap)")
    b.add_argument(
        "--descriptor",
        default=None,
        help="comma-separated descriptors to store (default: those the --methods need)",
    )
    b.add_argument(
        "--methods",
        default=DEFAULT_METHODS,
        help=f"store the descriptors these matchers need (default {DEFAULT_METHODS})",
    )
    add_source_options(b)
    b.set_defaults(func=run_build)
    i = msub.add_parser("info", parents=[common], help="print what a route map holds (JSON)")
    i.add_argument("route", type=Path, help="route map file")
    i.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: (p.print_help(sys.stderr), 2)[1])


def descriptors_for(
    methods: list[str], descriptor_names: list[str] | None, overrides: dict[str, dict[str, Any]]
) -> list[Any]:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.match import create_matcher
    from tubeloc.route.build import unique_descriptors

    if descriptor_names:
        return [DESCRIPTORS.create(n, **overrides.get(n, {})) for n in descriptor_names]
    descs = []
    for m in methods:
        descs.extend(create_matcher(m, overrides).descriptors)
    return unique_descriptors(descs)


def run_build(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import (
        Progress,
        checked_overrides,
        source_options,
        want_progress,
    )
    from tubeloc.config import config_to_dict
    from tubeloc.fsutil import check_writable
    from tubeloc.io.frames import open_source
    from tubeloc.route.build import build_route_map

    overrides = checked_overrides(args)
    check_writable(args.out, args.overwrite)  # fail before the work, not after
    descs = descriptors_for(
        split_list(args.methods),
        split_list(args.descriptor) if args.descriptor else None,
        overrides,
    )
    source = open_source(args.source, source_options(args))
    bar = Progress(len(source), "describing", want_progress(args))
    route = build_route_map(
        source,
        descs,
        on_frame=lambda _f: bar.update(),
        build_config={
            "descriptors": {d.name: config_to_dict(d.config) for d in descs},
            "overrides": overrides,
            "source": str(args.source),
        },
    )
    bar.close()
    route.save(args.out, overwrite=args.overwrite)
    size = Path(args.out).stat().st_size
    print(
        json.dumps(
            {
                "route_map": str(args.out),
                "frames": route.n_frames,
                "descriptors": [d.name for d in descs],
                "bytes": size,
                "skipped_frames": len(source.skipped),
            }
        )
    )
    return 0


def run_info(args: argparse.Namespace) -> int:
    from tubeloc.route.routemap import RouteMap

    route = RouteMap.load(args.route)
    print(json.dumps(route.summary(), indent=2, default=str))
    return 0
