"""``tubeloc list``: registered matchers and descriptors with their config keys and defaults."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("list", parents=[common], help="list methods, descriptors and settings")
    p.add_argument("what", nargs="?", choices=("matchers", "descriptors", "all"), default="all")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.match import MATCHERS

    regs = []
    if args.what in ("matchers", "all"):
        regs.append(MATCHERS)
    if args.what in ("descriptors", "all"):
        regs.append(DESCRIPTORS)
    for reg in regs:
        print(f"{reg.kind}s:")
        for name in reg.names():
            entry = reg.entry(name)
            print(f"  {name}: {entry.summary}")
            for f in dataclasses.fields(entry.config_cls):
                default = f.default if f.default is not dataclasses.MISSING else "(required)"
                print(f"      {name}.{f.name} = {default!r}")
    return 0
