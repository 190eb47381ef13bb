"""``tubeloc list``: registered matchers, descriptors and inpainting generators with their config
keys and defaults."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("list", parents=[common], help="list methods, descriptors and settings")
    p.add_argument(
        "what", nargs="?", choices=("matchers", "descriptors", "generators", "all"), default="all"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.inpaint.generators import GENERATORS
    from tubeloc.match import MATCHERS

    regs = []
    if args.what in ("matchers", "all"):
        regs.append(MATCHERS)
    if args.what in ("descriptors", "all"):
        regs.append(DESCRIPTORS)
    if args.what in ("generators", "all"):
        regs.append(GENERATORS)
    for reg in regs:
        print(f"{reg.kind}s:")
        for name in reg.names():
            entry = reg.entry(name)
            print(f"  {name}: {entry.summary}")
            for f in dataclasses.fields(entry.config_cls):
                default = f.default if f.default is not dataclasses.MISSING else "(required)"
                print(f"      {name}.{f.name} = {default!r}")
    return 0
