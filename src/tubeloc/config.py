"""Frozen config dataclasses <-> dicts/TOML, and ``--set key=value`` overrides.

Precedence everywhere: dataclass defaults < config file < ``--set``. Unknown keys are errors that
list the valid keys. Values given as strings (from the command line) are converted to the field's
annotated type: ``int``, ``float``, ``bool``, ``str``, ``Literal[...]``, tuples of those, and
``X | None``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

from tubeloc.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Convert ``value`` (possibly a command-line string) to ``annotation``."""
    origin = get_origin(annotation)
    args = get_args(annotation)
    if annotation is Any:
        return value
    if origin in (Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() in {"none", "null"}):
            if type(None) in args:
                return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{key}: cannot use {value!r}")
    if origin is Literal:
        for choice in args:
            if value == choice or (isinstance(value, str) and str(choice) == value):
                return choice
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(repr, args))}")
    if origin in (tuple, list):
        if isinstance(value, str):
            text = value.strip()
            if text.startswith(("[", "(")):
                text = text[1:-1]
            numeric = all(a in (int, float) for a in args if a is not Ellipsis)
            if numeric:  # sizes may be written 64x32
                text = text.replace("x", ",")
            parts = [p for p in text.split(",") if p.strip()] if text else []
            value = [p.strip() for p in parts]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key) for v in value)
        if origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
            return tuple(_coerce(v, a, key) for v, a in zip(value, args, strict=True))
        inner = args[0] if args else Any
        return [_coerce(v, inner, key) for v in value]
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in _TRUE | _FALSE:
            return value.lower() in _TRUE
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise ConfigError(f"{key}: expected true/false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        try:
            return int(str(value))
        except ValueError:
            raise ConfigError(f"{key}: expected an integer, got {value!r}") from None
    if annotation is float:
        if isinstance(value, bool):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        try:
            number = float(value)
        except (TypeError, ValueError, OverflowError):
            raise ConfigError(f"{key}: expected a number, got {value!r}") from None
        if not math.isfinite(number):  # nan compares false with every bound a config checks
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return number
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if dataclasses.is_dataclass(annotation) and isinstance(value, Mapping):
        return config_from_dict(annotation, value, where=key)  # type: ignore[arg-type]
    return value


def config_from_dict(cls: type, data: Mapping[str, Any], *, where: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from defaults plus ``data``.

    Raises:
        ConfigError: on an unknown key (the message lists the valid ones) or a bad value.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    hints = _field_types(cls)
    prefix = f"{where}." if where else ""
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ConfigError(
            f"unknown config key {prefix}{unknown[0]} (valid: {', '.join(sorted(names))})"
        )
    values = {k: _coerce(v, hints[k], prefix + k) for k, v in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from None


def replace_config(config: Any, overrides: Mapping[str, Any], *, where: str = "") -> Any:
    """A copy of ``config`` with ``overrides`` applied (validated like :func:`config_from_dict`)."""
    merged = config_to_dict(config)
    merged.update(overrides)
    return config_from_dict(type(config), merged, where=where)


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON/TOML-friendly dict of ``config`` (tuples become lists)."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return config_to_dict(v)
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    return {f.name: plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def parse_overrides(items: Iterable[str]) -> dict[str, dict[str, Any]]:
    """Parse ``--set`` items ``namespace.key=value`` into ``{namespace: {key: value}}``.

    The value stays a string here (converted later against the field's type), except that
    JSON lists/objects are decoded.

    Raises:
        ConfigError: when an item lacks ``=`` or the ``namespace.`` prefix.
    """
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected namespace.key=value")
        lhs, value = item.split("=", 1)
        if "." not in lhs:
            raise ConfigError(
                f"--set {item!r}: expected namespace.key=value (e.g. nn.descriptor=hog)"
            )
        namespace, key = lhs.strip().split(".", 1)
        val: Any = value.strip()
        if isinstance(val, str) and val[:1] in "[{":
            try:
                val = json.loads(val)
            except json.JSONDecodeError:
                pass
        out.setdefault(namespace, {})[key] = val
    return out


def merge_overrides(*layers: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Merge namespace dicts, later layers win key by key."""
    out: dict[str, dict[str, Any]] = {}
    for layer in layers:
        for ns, values in layer.items():
            if not isinstance(values, Mapping):
                raise ConfigError(f"config section {ns!r} must be a table of key = value")
            out.setdefault(ns, {}).update(values)
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; :class:`ConfigError` naming the file on a missing file or bad syntax.

    UTF-8, with or without a byte-order mark.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{p}:{line}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{p}: invalid TOML (nested too deeply)") from None


def require_at_least(config: object, **minimums: float) -> None:
    """``ValueError`` naming the first field of ``config`` below its minimum (None is allowed)."""
    for name, lowest in minimums.items():
        value = getattr(config, name)
        if value is not None and value < lowest:
            raise ValueError(f"{name} must be >= {lowest}, got {value}")
