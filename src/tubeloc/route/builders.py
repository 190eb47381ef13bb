"""Which route map a matcher needs, and building the maps for a set of matchers.

Most matchers run on a *plain* map (every frame described by their descriptors,
:func:`tubeloc.route.build.build_route_map`). FMPR-family matchers declare ``builder = "fmpr"``
and need the map of FMPR's offline route learning (:func:`tubeloc.route.fmpr.build_fmpr_map`:
reference frames of normal motion only, key frames, patches), configured by the ``fmpr_build``
namespace of the overrides (``--set fmpr_build.KEY=VALUE``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from tubeloc.config import config_from_dict
from tubeloc.io.frames import Frame, FrameSource
from tubeloc.route.build import build_route_map, unique_descriptors
from tubeloc.route.routemap import RouteMap

BUILDERS = ("descriptors", "fmpr")
BUILD_NAMESPACE = {"fmpr": "fmpr_build"}


def builder_of(matcher: Any) -> str:
    """The route-map builder a matcher needs (``"descriptors"`` unless it declares another)."""
    return str(getattr(matcher, "builder", "descriptors"))


def fmpr_build_config(overrides: Mapping[str, Mapping[str, Any]]) -> Any:
    """The FMPR builder config from the ``fmpr_build`` namespace (validated, keys listed)."""
    from tubeloc.route.fmpr import FmprBuildConfig

    return config_from_dict(
        FmprBuildConfig, dict(overrides.get("fmpr_build", {})), where="fmpr_build"
    )


def build_maps(
    reference: FrameSource,
    matchers: Mapping[str, Any],
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    on_frame: Callable[[Frame], None] | None = None,
    timings: dict[str, list[float]] | None = None,
) -> dict[str, RouteMap]:
    """One route map per matcher name, each kind built once from ``reference``.

    Matchers sharing a builder share the map: all plain matchers one map holding the union of
    their descriptors; FMPR matchers with the same descriptor one FMPR map.
    """
    overrides = overrides or {}
    plain = [n for n, m in matchers.items() if builder_of(m) == "descriptors"]
    out: dict[str, RouteMap] = {}
    if plain:
        descs = unique_descriptors(d for n in plain for d in matchers[n].descriptors)
        route = build_route_map(reference, descs, on_frame=on_frame, timings=timings)
        out.update({n: route for n in plain})
    fmpr_names = [n for n, m in matchers.items() if builder_of(m) == "fmpr"]
    if fmpr_names:
        from tubeloc.route.fmpr import build_fmpr_map

        config = fmpr_build_config(overrides)
        by_key: dict[str, RouteMap] = {}
        for n in fmpr_names:
            desc = matchers[n].descriptors[0]
            if desc.key not in by_key:
                by_key[desc.key] = build_fmpr_map(
                    reference, config, lowres=desc, on_frame=on_frame if not plain else None
                )
            out[n] = by_key[desc.key]
    unknown = sorted({builder_of(m) for m in matchers.values()} - set(BUILDERS))
    if unknown:
        raise ValueError(f"unknown route-map builder {unknown[0]!r} (valid: {', '.join(BUILDERS)})")
    return out
