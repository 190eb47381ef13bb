"""``tubeloc train ...``: training commands, one module per family.

Each module in :data:`TRAIN_COMMANDS` defines ``register(sub, common)`` and adds its own
``train`` sub-commands (``pairs``, ``descriptor`` for the deep descriptor; ``autoencoder``,
``inpaint`` for inpainting). Heavy imports (torch) happen inside their ``run`` functions.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

TRAIN_COMMANDS: list[str] = [
    "tubeloc.cli.train_deep",
    "tubeloc.cli.train_inpaint",
]


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("train", help="train the learned descriptor or the inpainting models")
    tsub = p.add_subparsers(dest="train_command", metavar="WHAT", parser_class=type(p))
    for module in TRAIN_COMMANDS:
        importlib.import_module(module).register(tsub, common)
