"""Shared CLI plumbing: common flags, override resolution, logging, progress bars."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import inspect
import logging
import sys
import time
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

from tubeloc.config import load_toml, merge_overrides, parse_overrides

T = TypeVar("T")

#: Largest ``--dilate`` / ``--clean-dilate`` radius in px (beyond any image side; large radii
#: cost O(H W), see :func:`tubeloc.inpaint.mask_io.dilate`).
MAX_DILATE = 100_000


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


def number_in(
    low: float,
    high: float,
    *,
    integer: bool = False,
    open_low: bool = False,
    open_high: bool = False,
) -> Any:
    """An argparse ``type=`` for a number in ``[low, high]`` (``(`` / ``)`` with ``open_*``).

    NaN, infinities, non-numbers and values out of range are refused with a one-line
    :class:`~tubeloc.errors.ConfigError` (exit 2) naming the option and the valid range.
    """
    left, right = "(" if open_low else "[", ")" if open_high else "]"
    span = f"{left}{show_default(low)}, {show_default(high)}{right}"

    def convert(text: str) -> float | int:
        try:
            value: float | int = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind} in {span}") from None
        inside = (value > low if open_low else value >= low) and (
            value < high if open_high else value <= high
        )
        if not inside:  # NaN fails every comparison
            raise argparse.ArgumentTypeError(f"{text!r} is outside {span}")
        return value

    convert.__name__ = "integer" if integer else "number"
    return convert


def parse_size(text: str, what: str = "size", positive: bool = True) -> tuple[int, int]:
    """``"640x480"`` (or ``"640,480"``) → ``(640, 480)`` (width, height).

    Args:
        text: the flag's value.
        what: its name in the error message (``"size"``, ``"--size"`` ...).
        positive: reject sides < 1 here (``False`` leaves the check to the config it fills,
            whose message states the full rule).

    Raises:
        ConfigError: not two integers, or (``positive``) a side < 1.
    """
    from tubeloc.errors import ConfigError

    try:
        w, h = (int(v) for v in text.lower().replace(",", "x").split("x"))
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if positive and (w < 1 or h < 1):
        raise ConfigError(f"{what} {text!r} must be positive")
    return w, h


def parse_resize(text: str) -> tuple[int, int]:
    """``--resize WxH``: :func:`parse_size`, within ``TUBELOC_MAX_WORK_PIXELS`` (limits)."""
    from tubeloc.errors import ConfigError
    from tubeloc.limits import check_work_size

    try:
        w, h = parse_size(text, "--resize")
        check_work_size(w, h, "working size")
    except ConfigError as exc:  # argparse would replace the message by "invalid value"
        raise argparse.ArgumentTypeError(str(exc)) from None
    return w, h


def default_of(owner: Any, name: str) -> Any:
    """The default of field ``name`` of the config dataclass ``owner`` (or of the keyword
    parameter ``name`` of the function ``owner``), so that a flag and its help repeat nothing.

    Raises:
        KeyError: no such field/parameter, or it has no default (a programming error).
    """
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                break
        raise KeyError(f"{getattr(owner, '__name__', owner)}.{name} has no default")
    param = inspect.signature(owner).parameters.get(name)
    if param is None or param.default is inspect.Parameter.empty:
        raise KeyError(f"{owner.__qualname__}({name}=...) has no default")
    return param.default


def show_default(value: Any) -> str:
    """A default as a flag would be written: ``2,5`` for a sequence, ``10`` for ``10.0``."""
    if isinstance(value, bool) or value is None:
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (tuple, list)):
        return ",".join(show_default(v) for v in value)
    return str(value)


def with_default(text: str, owner: Any, name: str) -> str:
    """A flag's help with its default read by :func:`default_of` (shown by :func:`show_default`):
    ``text`` with ``{default}`` filled in, or ``"{text} (default VALUE)"`` without one."""
    value = show_default(default_of(owner, name))
    return text.format(default=value) if "{default}" in text else f"{text} (default {value})"


def library_default(owner: Any, name: str, help: str) -> dict[str, Any]:
    """``add_argument`` keywords ``default`` and ``help`` (with the default shown), both read
    from ``owner``: ``p.add_argument("--fps", type=float, **library_default(f, "fps", "rate"))``."""
    return {"default": default_of(owner, name), "help": with_default(help, owner, name)}


def add_source_options(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """Frame-source selection flags (``--start``, ``--stop``, ``--step``, ``--resize`` ...)."""
    from tubeloc.io.frames import SourceOptions

    g = p.add_argument_group(f"{prefix or 'frame'} source options")
    dash = f"--{prefix}-" if prefix else "--"
    g.add_argument(
        f"{dash}start", type=int, **library_default(SourceOptions, "start", "first frame index")
    )
    g.add_argument(f"{dash}stop", type=int, default=None, help="stop before this frame index")
    g.add_argument(
        f"{dash}step",
        type=int,
        default=default_of(SourceOptions, "step"),
        help="use every STEP-th frame",
    )
    g.add_argument(
        f"{dash}resize",
        type=parse_resize,
        default=None,
        metavar="WxH",
        help="resize frames to this working size (at most TUBELOC_MAX_WORK_PIXELS pixels)",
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


def add_fleet_option(p: argparse.ArgumentParser) -> None:
    """``--ray [ADDRESS]``: the command's work in Ray tasks (:mod:`tubeloc.fleet`)."""
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="split the work into Ray tasks (same results): without ADDRESS a local Ray started "
        "here, else the cluster whose head is ADDRESS (HOST:PORT); needs tubeloc[ray]; put it "
        "after the positional arguments or write --ray=ADDRESS",
    )


@contextlib.contextmanager
def fleet(args: argparse.Namespace) -> Iterator[Any]:
    """The executor ``--ray`` asks for, started (a ConfigError before any work when Ray is
    missing or ADDRESS unreachable), closed at the end; ``None`` without ``--ray``."""
    if getattr(args, "ray", None) is None:
        yield None
        return
    from tubeloc.fleet import create_executor, parse_ray_address

    executor = create_executor("ray", address=parse_ray_address(args.ray))
    try:
        executor.start()
        yield executor
    finally:
        executor.close()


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


def localization_namespaces() -> set[str]:
    """The ``--set`` namespaces of the localization commands: every matcher and descriptor,
    every route-map builder's settings (``fmpr_build``), ``synth``, ``eval`` and ``experiences``
    (how a map's experiences are combined)."""
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.match import MATCHERS
    from tubeloc.route.builders import build_namespaces

    return (
        set(MATCHERS.names())
        | set(DESCRIPTORS.names())
        | build_namespaces()
        | {"synth", "eval", "experiences"}
    )


def check_namespaces(
    overrides: Mapping[str, Any],
    allowed: Iterable[str] | None = None,
    *,
    command: str | None = None,
) -> None:
    """Every ``--set`` / ``--config`` namespace must be one the command reads.

    Args:
        overrides: ``{namespace: {key: value}}``.
        allowed: the namespaces the command reads; ``None``: :func:`localization_namespaces`.
            A set is listed sorted in the error, a sequence in its order.
        command: for a command that reads exactly one namespace, its name: the error then says
            ``"{command} takes --set NS.KEY=VALUE only, got OTHER.*"``.

    Raises:
        ConfigError: the first unknown namespace (sorted, with ``command``), with the valid ones.
    """
    from tubeloc.errors import ConfigError

    if allowed is None:
        allowed = localization_namespaces()
    valid = sorted(allowed) if isinstance(allowed, (set, frozenset)) else list(allowed)
    unknown = [ns for ns in overrides if ns not in valid]
    if not unknown:
        return
    if command is not None and len(valid) == 1:
        raise ConfigError(
            f"{command} takes --set {valid[0]}.KEY=VALUE only, got {sorted(unknown)[0]}.*"
        )
    raise ConfigError(f"unknown config namespace {unknown[0]!r} (valid: {', '.join(valid)})")


def checked_overrides(
    args: argparse.Namespace,
    allowed: Iterable[str] | None = None,
    *,
    command: str | None = None,
) -> dict[str, dict[str, Any]]:
    """:func:`resolve_overrides`, with every namespace checked (see :func:`check_namespaces`)."""
    overrides = resolve_overrides(args)
    check_namespaces(overrides, allowed, command=command)
    return overrides


def split_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def out_path(path: Path | None) -> Path | None:
    return None if path is None or str(path) == "-" else path
