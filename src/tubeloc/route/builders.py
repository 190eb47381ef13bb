"""Route-map builders: which map a matcher needs, and building the maps for a set of matchers.

A *builder* turns a reference traversal into the route maps of the matchers that declare it
(``matcher.builder``, default ``"descriptors"``). Builders live in the :data:`BUILDERS`
registry (``register / create / names``, like ``MATCHERS`` and ``DESCRIPTORS``); each one is a
class with a frozen config dataclass, a ``namespace`` for its settings (``--set NS.KEY=VALUE``;
``None`` when it has none) and one method::

    build(reference, matchers, *, on_frame=None, timings=None) -> {matcher name: RouteMap}

A builder may also take ``executor=`` (a :mod:`tubeloc.fleet` executor that runs its per-frame
work in tasks, with the same maps); :func:`build_maps` passes it only when one is given.

Built in:

* ``"descriptors"`` — the *plain* map: every frame described by the union of the matchers'
  descriptors (:func:`tubeloc.route.build.build_route_map`), one map shared by all of them;
* ``"fmpr"`` — FMPR's offline route learning (:func:`tubeloc.route.fmpr.build_fmpr_map`:
  reference frames of normal motion only, key frames, patches), one map per whole-frame
  descriptor, configured by the ``fmpr_build`` namespace.

A new builder is one module with a class registered by ``@BUILDERS.register(name, config=...)``
and an import line at the end of this module (explicit imports, no scanning); a matcher that
needs it sets ``builder = NAME``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from tubeloc.config import config_from_dict
from tubeloc.io.frames import Frame, FrameSource
from tubeloc.registry import Registry
from tubeloc.route.build import build_route_map, unique_descriptors
from tubeloc.route.routemap import RouteMap

__all__ = [
    "BUILDERS",
    "DescriptorsBuildConfig",
    "DescriptorsMapBuilder",
    "MapBuilder",
    "build_config",
    "build_maps",
    "build_namespaces",
    "builder_of",
    "create_builder",
    "fmpr_build_config",
]


class MapBuilder(Protocol):
    """What a registered route-map builder provides (constructed from its config, no I/O)."""

    name: str
    namespace: str | None  # the --set namespace of its config; None: no settings
    config: Any

    def build(
        self,
        reference: FrameSource,
        matchers: Mapping[str, Any],
        *,
        on_frame: Callable[[Frame], None] | None = None,
        timings: dict[str, list[float]] | None = None,
    ) -> dict[str, RouteMap]:
        """One map per name of ``matchers`` (those that declared this builder).

        ``on_frame`` is called after each reference frame (progress); ``timings``, where the
        builder measures it, collects ms per frame per descriptor key.
        """
        ...


BUILDERS: Registry[Any] = Registry("route-map builder")  # of MapBuilder classes


def builder_of(matcher: Any) -> str:
    """The route-map builder a matcher needs (``"descriptors"`` unless it declares another)."""
    return str(getattr(matcher, "builder", "descriptors"))


def build_namespaces() -> set[str]:
    """The ``--set`` namespaces of the builders' settings (e.g. ``fmpr_build``)."""
    return {
        ns for name in BUILDERS.names() if (ns := BUILDERS.entry(name).cls.namespace) is not None
    }


def build_config(name: str, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Any:
    """Builder ``name``'s config from its namespace of ``overrides`` (validated, keys listed).

    Raises:
        ConfigError: an unknown builder, key or value.
    """
    entry = BUILDERS.entry(name)
    ns = entry.cls.namespace
    values = dict((overrides or {}).get(ns, {})) if ns is not None else {}
    return config_from_dict(entry.config_cls, values, where=ns or name)


def create_builder(name: str, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Any:
    """Builder ``name`` configured from its namespace of ``overrides`` (:func:`build_config`)."""
    return BUILDERS.create(name, build_config(name, overrides))


def fmpr_build_config(overrides: Mapping[str, Mapping[str, Any]]) -> Any:
    """The FMPR builder config from the ``fmpr_build`` namespace (validated, keys listed)."""
    return build_config("fmpr", overrides)


def build_maps(
    reference: FrameSource,
    matchers: Mapping[str, Any],
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    on_frame: Callable[[Frame], None] | None = None,
    timings: dict[str, list[float]] | None = None,
    executor: Any = None,
) -> dict[str, RouteMap]:
    """One route map per matcher name, each kind built once from ``reference``.

    Matchers sharing a builder share its maps: all plain matchers one map holding the union of
    their descriptors; FMPR matchers with the same descriptor one FMPR map. Builders run in
    name order; ``on_frame`` goes to the first one that runs (one progress bar per pass over
    the reference), ``timings`` to every one, ``executor`` (:mod:`tubeloc.fleet`; ``None``: all
    in this process) to every one.

    Raises:
        ConfigError: a matcher declaring an unregistered builder, a bad builder setting.
    """
    groups: dict[str, dict[str, Any]] = {}
    for n, m in matchers.items():
        groups.setdefault(builder_of(m), {})[n] = m
    builders = {name: create_builder(name, overrides) for name in sorted(groups)}
    out: dict[str, RouteMap] = {}
    fleet = {} if executor is None else {"executor": executor}
    for name, builder in builders.items():
        out.update(
            builder.build(reference, groups[name], on_frame=on_frame, timings=timings, **fleet)
        )
        on_frame = None
    return {n: out[n] for n in matchers}


# ---- the plain map ---------------------------------------------------------------------------


@dataclass(frozen=True)
class DescriptorsBuildConfig:
    """Settings of the plain map: none (it stores what the matchers' descriptors compute)."""


@BUILDERS.register("descriptors", config=DescriptorsBuildConfig)
class DescriptorsMapBuilder:
    """Every reference frame described by the union of the matchers' descriptors."""

    namespace: str | None = None

    def __init__(self, config: DescriptorsBuildConfig | None = None) -> None:
        self.config = config or DescriptorsBuildConfig()

    def build(
        self,
        reference: FrameSource,
        matchers: Mapping[str, Any],
        *,
        on_frame: Callable[[Frame], None] | None = None,
        timings: dict[str, list[float]] | None = None,
        executor: Any = None,
    ) -> dict[str, RouteMap]:
        descs = unique_descriptors(d for m in matchers.values() for d in m.descriptors)
        route = build_route_map(
            reference, descs, on_frame=on_frame, timings=timings, executor=executor
        )
        return {n: route for n in matchers}


# ---- the builders of other modules (explicit imports, no scanning) ---------------------------

from tubeloc.route.fmpr import build as _fmpr_build  # noqa: E402,F401  (registers "fmpr")
