"""Shared CLI plumbing: common flags, override resolution, logging, progress bars."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from tubeloc.config import load_toml, merge_overrides, parse_overrides

T = TypeVar("T")


def common_parser() -> argparse.ArgumentParser:
    """Parent parser with the flags every command accepts."""
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("common options")
    g.add_argument("--config", type=Path, help="TOML file of [namespace] key = value settings")
    g.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NS.KEY=VALUE",
        help="override one setting, e.g. --set nn.descriptor=hog (repeatable; wins over --config)",
    )
    g.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    g.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    g.add_argument("-v", "--verbose", action="count", default=0, help="more logging; tracebacks")
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bars or info logs")
    return p


def resolve_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """defaults < --config file < --set, as ``{namespace: {key: value}}``."""
    layers: list[dict[str, dict[str, Any]]] = []
    if getattr(args, "config", None):
        layers.append(load_toml(args.config))
    layers.append(parse_overrides(getattr(args, "overrides", []) or []))
    return merge_overrides(*layers)


def setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    if verbose == 0 and not quiet:
        level = logging.WARNING
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    if verbose:
        logging.getLogger("tubeloc").setLevel(logging.DEBUG if verbose > 1 else logging.INFO)


class Progress:
    """A small progress bar on stderr (only when stderr is a terminal or ``force`` is set)."""

    def __init__(self, total: int | None, label: str, enabled: bool = True) -> None:
        self.total = total
        self.label = label
        self.enabled = enabled
        self.count = 0
        self._t0 = time.perf_counter()
        self._last = 0.0

    def update(self, n: int = 1) -> None:
        self.count += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.2 and (self.total is None or self.count < self.total):
            return
        self._last = now
        rate = self.count / max(now - self._t0, 1e-9)
        if self.total:
            frac = min(1.0, self.count / self.total)
            bar = "#" * int(frac * 30)
            msg = f"\r{self.label} [{bar:<30}] {self.count}/{self.total} {rate:6.1f}/s"
        else:
            msg = f"\r{self.label} {self.count} {rate:6.1f}/s"
        sys.stderr.write(msg)
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.count:
            self._last = 0.0
            self.update(0)
            sys.stderr.write("\n")
            sys.stderr.flush()


def progress(
    items: Iterable[T], total: int | None, label: str, enabled: bool = True
) -> Iterator[T]:
    bar = Progress(total, label, enabled)
    try:
        for item in items:
            yield item
            bar.update()
    finally:
        bar.close()


def want_progress(args: argparse.Namespace, stream_is_stdout: bool = False) -> bool:
    """Progress bars go to stderr; off with -q, and off when results stream to a terminal."""
    if getattr(args, "quiet", False):
        return False
    if stream_is_stdout:
        return False
    return sys.stderr.isatty() or getattr(args, "progress", False)


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → ``(640, 480)`` (width, height)."""
    from tubeloc.errors import ConfigError

    try:
        w, h = (int(v) for v in text.lower().replace(",", "x").split("x"))
    except ValueError:
        raise ConfigError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if w < 1 or h < 1:
        raise ConfigError(f"size {text!r} must be positive")
    return w, h


def add_source_options(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """Frame-source selection flags (``--start``, ``--stop``, ``--step``, ``--resize`` ...)."""
    g = p.add_argument_group(f"{prefix or 'frame'} source options")
    dash = f"--{prefix}-" if prefix else "--"
    g.add_argument(f"{dash}start", type=int, default=0, help="first frame index (default 0)")
    g.add_argument(f"{dash}stop", type=int, default=None, help="stop before this frame index")
    g.add_argument(f"{dash}step", type=int, default=1, help="use every STEP-th frame")
    g.add_argument(
        f"{dash}resize",
        type=parse_size,
        default=None,
        metavar="WxH",
        help="resize frames to this working size",
    )
    g.add_argument(
        f"{dash}metadata",
        type=str,
        default=None,
        metavar="CSV",
        help="per-frame CSV frame,timestamp,lat,lon",
    )
    g.add_argument(
        f"{dash}skip-bad-frames",
        action="store_true",
        help="skip unreadable frames (reported) instead of failing",
    )


def source_options(args: argparse.Namespace, prefix: str = "") -> Any:
    from tubeloc.errors import ConfigError
    from tubeloc.io.frames import SourceOptions

    key = f"{prefix}_" if prefix else ""
    try:
        return SourceOptions(
            start=getattr(args, f"{key}start"),
            stop=getattr(args, f"{key}stop"),
            step=getattr(args, f"{key}step"),
            resize=getattr(args, f"{key}resize"),
            on_error="skip" if getattr(args, f"{key}skip_bad_frames") else "raise",
            metadata=getattr(args, f"{key}metadata"),
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def check_namespaces(overrides: dict[str, dict[str, Any]]) -> None:
    """Every ``--set`` namespace must be a matcher, descriptor or known section."""
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.errors import ConfigError
    from tubeloc.match import MATCHERS

    known = set(MATCHERS.names()) | set(DESCRIPTORS.names()) | {"synth", "eval", "fmpr_build"}
    for ns in overrides:
        if ns not in known:
            raise ConfigError(
                f"unknown config namespace {ns!r} (valid: {', '.join(sorted(known))})"
            )


def checked_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """:func:`resolve_overrides`, with every namespace checked (see :func:`check_namespaces`)."""
    overrides = resolve_overrides(args)
    check_namespaces(overrides)
    return overrides


def split_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def out_path(path: Path | None) -> Path | None:
    return None if path is None or str(path) == "-" else path
