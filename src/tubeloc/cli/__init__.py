"""The ``tubeloc`` command line: argument wiring only, over library functions.

Exit codes: 0 success, 2 usage/config error, 1 runtime failure (one-line message on stderr; the
traceback only with ``-v``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from tubeloc import __version__
from tubeloc.errors import ConfigError, TubelocError

# (command, module): each module defines ``register(subparsers, common)``, which adds its parser
# and sets ``func`` to a ``run(args) -> int``. ``register`` may import the numpy/OpenCV library
# modules whose config dataclasses, registries and function defaults its flags and help repeat
# (``cli.common.default_of``); torch and other heavy imports happen inside ``run`` only
# (tests/cli/test_common.py checks that building the parser imports no torch).
COMMANDS: list[tuple[str, str]] = [
    ("synth", "tubeloc.cli.synth_cmd"),
    ("map", "tubeloc.cli.map_cmd"),
    ("localize", "tubeloc.cli.localize_cmd"),
    ("eval", "tubeloc.cli.eval_cmd"),
    ("list", "tubeloc.cli.list_cmd"),
    ("train", "tubeloc.cli.train_cmd"),
    ("inpaint", "tubeloc.cli.inpaint_cmd"),
    ("clean", "tubeloc.cli.clean_cmd"),
]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        raise ConfigError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    from tubeloc.cli.common import common_parser

    parser = _Parser(prog="tubeloc", description="Visual route localization and scene cleaning.")
    parser.add_argument("--version", action="version", version=f"tubeloc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    common = common_parser()
    for _name, module in COMMANDS:
        importlib.import_module(module).register(sub, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (tests call this directly)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    verbose = any(
        a in ("-v", "--verbose") or (a.startswith("-v") and set(a[1:]) == {"v"}) for a in args_list
    )
    try:
        parser = build_parser()
        args = parser.parse_args(args_list)
        if not getattr(args, "func", None):
            parser.print_help(sys.stderr)
            return 2
        from tubeloc.cli.common import setup_logging

        setup_logging(args.verbose, args.quiet)
        return int(args.func(args) or 0)
    except SystemExit as exc:  # --help / --version
        return int(exc.code or 0) if isinstance(exc.code, int) else 0
    except ConfigError as exc:
        if verbose:
            traceback.print_exc()
        print(f"tubeloc: error: {exc}", file=sys.stderr)
        return 2
    except TubelocError as exc:
        if verbose:
            traceback.print_exc()
        print(f"tubeloc: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # The reader went away (e.g. '| head -3'): stop quietly, like other Unix tools.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except KeyboardInterrupt:
        print("tubeloc: interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError, MemoryError) as exc:
        # Library code validates its inputs with ValueError; OS errors name the file.
        if verbose:
            traceback.print_exc()
        else:
            logging.getLogger("tubeloc").debug("", exc_info=True)
        print(f"tubeloc: error: {exc}", file=sys.stderr)
        return 1


def entry() -> None:
    sys.exit(main())
