"""Building a route map from a reference traversal (descriptors of every frame).

This is the plain builder every matcher can use: each frame is described by each requested
descriptor and stored with its metadata (motion type ``unknown``). Method-specific offline
learning (FMPR's motion types, reference and key frames) builds on the same file format.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from tubeloc import __version__
from tubeloc.config import config_to_dict
from tubeloc.describe.base import DescriptorBase
from tubeloc.errors import DataError
from tubeloc.io.frames import Frame, FrameSource
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap
from tubeloc.route.rows import RowSpool

log = logging.getLogger(__name__)


def unique_descriptors(descriptors: Iterable[DescriptorBase]) -> list[DescriptorBase]:
    """Drop descriptors with the same key (same name and config), keeping the first."""
    seen: dict[str, DescriptorBase] = {}
    for d in descriptors:
        seen.setdefault(d.key, d)
    return list(seen.values())


def build_route_map(
    frames: FrameSource | Iterable[Frame],
    descriptors: Sequence[DescriptorBase],
    *,
    on_frame: Callable[[Frame], None] | None = None,
    build_config: dict[str, Any] | None = None,
    timings: dict[str, list[float]] | None = None,
    executor: Any = None,
) -> RouteMap:
    """Describe every frame of a reference traversal and return the in-memory route map.

    Args:
        frames: a frame source (or any iterable of :class:`Frame`).
        descriptors: descriptors to compute for every frame (deduplicated by key).
        on_frame: called after each frame (progress bars).
        build_config: stored in the map's metadata (with the descriptor configs).
        timings: if given, per-descriptor lists of ms per frame are appended here.
        executor: a :mod:`tubeloc.fleet` executor: frames are described in its tasks, in chunks
            of ``executor.chunk`` frames read here, with the same descriptors; ``None``: here.

    Raises:
        DataError: the source yields no frame.
    """
    descs = unique_descriptors(descriptors)
    if not descs:
        raise ValueError("build_route_map needs at least one descriptor")
    # each descriptor's rows: in memory up to rows.SPOOL_BYTES, then in an anonymous temp file
    # (10^6 frames never need 10^6 descriptors in RAM; RouteMap.save copies them in chunks)
    rows = {d.key: RowSpool(d.dtype) for d in descs}
    index: list[int] = []
    names: list[str] = []
    ts: list[float] = []
    lat: list[float] = []
    lon: list[float] = []
    if timings is not None:
        for d in descs:
            timings.setdefault(d.key, [])
    for frame, described, ms in _described(frames, descs, executor):
        for d in descs:
            rows[d.key].append(described[d.key])
            if timings is not None:
                timings[d.key].append(ms[d.key])
        index.append(frame.index)
        names.append(frame.name)
        ts.append(frame.timestamp)
        lat.append(frame.lat)
        lon.append(frame.lon)
        if on_frame is not None:
            on_frame(frame)
    if not index:
        raise DataError(f"{getattr(frames, 'name', 'source')}: no frames to build a route map from")
    table = FrameTable(
        np.array(index), names, np.array(ts), np.array(lat), np.array(lon), ["unknown"] * len(index)
    )
    meta: dict[str, Any] = {
        "build_config": dict(build_config or {}),
        "builder": "descriptors",
        "builder_version": __version__,
    }
    if isinstance(frames, FrameSource):
        meta["source"] = frames.describe()
        if frames.skipped:
            meta["skipped_frames"] = [[i, r] for i, r in frames.skipped]
    route = RouteMap(table, meta=meta)
    for d in descs:
        data = rows[d.key].result()
        route.add_descriptors(
            DescriptorSet(
                d.key, d.name, config_to_dict(d.config), d.metric, data, table.frame_index
            )
        )
    return route


def _described(
    frames: Iterable[Frame], descs: Sequence[DescriptorBase], executor: Any
) -> Iterator[tuple[Frame, dict[str, np.ndarray], dict[str, float]]]:
    """``(frame, {key: descriptor}, {key: ms})`` per frame, in order: described here, or in
    ``executor``'s tasks (:func:`describe_chunk`) when one is given."""
    if executor is None:
        for frame in frames:
            described, ms = {}, {}
            for d in descs:
                t0 = time.perf_counter()
                described[d.key] = d.describe(frame.image)
                ms[d.key] = (time.perf_counter() - t0) * 1e3
            yield frame, described, ms
        return
    from tubeloc.fleet import chunks

    shared = executor.share(descriptor_specs(descs))
    sent: deque[list[Frame]] = deque()

    def tasks() -> Iterator[tuple[Any, ...]]:
        for batch in chunks(frames, executor.chunk):
            sent.append(batch)
            yield shared, [f.image for f in batch]

    for stacked, ms_rows in executor.map(describe_chunk, tasks()):
        for j, frame in enumerate(sent.popleft()):
            yield (
                frame,
                {key: rows[j] for key, rows in stacked.items()},
                {key: ms[j] for key, ms in ms_rows.items()},
            )


def descriptor_specs(descs: Iterable[DescriptorBase]) -> tuple[tuple[str, Any], ...]:
    """``((name, config), ...)``: what a task rebuilds the descriptors from
    (:func:`from_specs`; descriptors hold OpenCV objects, which do not travel)."""
    return tuple((d.name, d.config) for d in descs)


def from_specs(specs: Iterable[tuple[str, Any]]) -> list[DescriptorBase]:
    """The descriptors of :func:`descriptor_specs`, made as ``DESCRIPTORS.create`` makes them."""
    from tubeloc.describe import DESCRIPTORS

    return [DESCRIPTORS.create(name, config) for name, config in specs]


def describe_chunk(
    specs: Sequence[tuple[str, Any]], images: Sequence[np.ndarray]
) -> tuple[dict[str, np.ndarray], dict[str, list[float]]]:
    """One describing task: ``({key: (n, dim) rows}, {key: ms per frame})`` of ``images`` by
    the descriptors of ``specs`` (:func:`descriptor_specs`)."""
    descs = from_specs(specs)
    rows: dict[str, list[np.ndarray]] = {d.key: [] for d in descs}
    ms: dict[str, list[float]] = {d.key: [] for d in descs}
    for image in images:
        for d in descs:
            t0 = time.perf_counter()
            rows[d.key].append(d.describe(image))
            ms[d.key].append((time.perf_counter() - t0) * 1e3)
    return {k: np.stack(v) for k, v in rows.items()}, ms


# ---- experiences (issue 14): a later traversal built like the map ---------------------------


def build_like(
    route: RouteMap,
    source: FrameSource,
    *,
    on_frame: Callable[[Frame], None] | None = None,
    executor: Any = None,
) -> RouteMap:
    """A map of ``source`` built by the builder and settings that built ``route`` (its
    ``meta["builder"]``): the same descriptor sets, for FMPR the same learning settings.

    Cleaned twins (``map build --clean``) and stored frames are not rebuilt. ``executor``
    (:mod:`tubeloc.fleet`) runs the describing in its tasks, with the same result.

    Raises:
        DataError: the map names a builder or descriptor this tubeloc does not have.
    """
    from tubeloc.config import config_from_dict
    from tubeloc.describe import DESCRIPTORS

    builder = str(route.meta.get("builder", "descriptors"))
    descs: list[DescriptorBase] = []
    for dset in route.descriptor_sets.values():
        if dset.name not in DESCRIPTORS.names():
            raise DataError(f"route map stores descriptor {dset.name!r}, not registered here")
        entry = DESCRIPTORS.entry(dset.name)
        desc = entry.cls(config_from_dict(entry.config_cls, dset.config, where=dset.name))
        if desc.key != dset.key:
            raise DataError(
                f"route map descriptor set {dset.key!r}: its stored settings rebuild as "
                f"{desc.key!r} (a different tubeloc version?)"
            )
        descs.append(desc)
    if builder == "descriptors":
        sub = build_route_map(
            source,
            descs,
            on_frame=on_frame,
            build_config=route.meta.get("build_config"),
            executor=executor,
        )
    elif builder == "fmpr":
        from tubeloc.route.fmpr.build import FmprBuildConfig, build_fmpr_map

        bc = route.meta.get("build_config") or {}
        config = config_from_dict(FmprBuildConfig, bc.get("fmpr", {}), where="fmpr_build")
        lowres_key = (route.meta.get("fmpr") or {}).get("descriptor_key")
        lowres = next((d for d in descs if d.key == lowres_key), None) or next(
            d for d in descs if d.name == "lowres"
        )
        sub = build_fmpr_map(
            source,
            config,
            lowres=lowres,  # type: ignore[arg-type]
            on_frame=on_frame,
            tracking=[d for d in descs if d.key != lowres.key],
            executor=executor,
        )
    else:
        raise DataError(f"route map was built by builder {builder!r}; 'map add' knows "
                        f"descriptors and fmpr")  # fmt: skip
    sub.meta.pop("experience", None)
    return sub


def places_synchronized(route: RouteMap, sub: RouteMap) -> np.ndarray:
    """Places of ``sub``'s frames when the traversals are frame-synchronized: frame ``i`` of the
    new traversal shows place ``i`` (``-1`` where the map has no place ``i``)."""
    fi = sub.frames.frame_index
    places = route.frames.frame_index
    return np.where(np.isin(fi, places), fi, -1).astype(np.int64)


def places_from_ground_truth(route: RouteMap, sub: RouteMap, gt: Any) -> np.ndarray:
    """Places of ``sub``'s frames from a ground truth (queries: the new traversal's original
    frames; references: the map's places); the middle accepted reference, ``-1`` without one."""
    rep = gt.representative()
    fi = sub.frames.frame_index
    if fi.size and int(fi.max()) >= rep.size:
        raise DataError(
            f"ground truth {gt.source or ''} has {rep.size} queries, the traversal has frame "
            f"{int(fi.max())}"
        )
    out = rep[fi] if fi.size else np.zeros(0, np.int64)
    return np.where(np.isin(out, route.frames.frame_index), out, -1).astype(np.int64)
