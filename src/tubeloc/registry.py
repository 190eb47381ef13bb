"""One small registry per kind of plug-in (descriptors, matchers, masks, generators, ...).

A registry maps a name to a class and its frozen config dataclass. ``create(name, **overrides)``
validates the overrides against the config dataclass, so a wrong key fails with the list of valid
keys instead of deep inside the method. Registration happens through a decorator in the module
that defines the method; the kind's package imports those modules explicitly (no scanning).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from tubeloc.config import config_from_dict
from tubeloc.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class Entry(Generic[T]):
    """A registered plug-in: its name, class, config dataclass and one-line summary."""

    name: str
    cls: type[T]
    config_cls: type
    summary: str


class Registry(Generic[T]):
    """Name → (class, config dataclass) for one kind of plug-in.

    Args:
        kind: human-readable kind used in error messages, e.g. ``"descriptor"``.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry[T]] = {}

    def register(self, name: str, config: type) -> Callable[[type[T]], type[T]]:
        """Class decorator registering ``cls`` under ``name`` with config dataclass ``config``."""

        def decorator(cls: type[T]) -> type[T]:
            if name in self._entries:
                raise RuntimeError(f"{self.kind} {name!r} registered twice")
            doc = (cls.__doc__ or "").strip().splitlines()
            self._entries[name] = Entry(name, cls, config, doc[0] if doc else "")
            cls.name = name  # type: ignore[attr-defined]
            return cls

        return decorator

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def entry(self, name: str) -> Entry[T]:
        """The entry for ``name``; :class:`ConfigError` listing the valid names when unknown."""
        try:
            return self._entries[name]
        except KeyError:
            valid = ", ".join(self.names()) or "(none)"
            raise ConfigError(f"unknown {self.kind} {name!r} (valid: {valid})") from None

    def config_class(self, name: str) -> type:
        return self.entry(name).config_cls

    def make_config(self, name: str, overrides: Mapping[str, Any] | None = None) -> Any:
        """The default config of ``name`` with ``overrides`` applied and validated."""
        return config_from_dict(self.entry(name).config_cls, overrides or {}, where=name)

    def create(self, name: str, config: Any = None, **overrides: Any) -> T:
        """Instantiate ``name`` from ``config`` (or its defaults) plus keyword ``overrides``.

        Constructors never do I/O; they only store their config and precompute small tables.
        """
        entry = self.entry(name)
        if config is None:
            config = self.make_config(name, overrides)
        elif overrides:
            from tubeloc.config import replace_config

            config = replace_config(config, overrides, where=name)
        if not isinstance(config, entry.config_cls):
            raise ConfigError(
                f"{self.kind} {name!r} expects a {entry.config_cls.__name__}, "
                f"got {type(config).__name__}"
            )
        return entry.cls(config)  # type: ignore[call-arg]
