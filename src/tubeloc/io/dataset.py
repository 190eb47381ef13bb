"""Dataset manifests (TOML): the traversals of a dataset and the ground truth of its pairings.

Format (version 1)::

    name = "GardensPoint Walking"
    version = 1
    root = "../../shared/data"        # relative to this file's folder; paths below are under root
    root_env = "TUBELOC_DATA_ROOT"     # optional: this environment variable overrides root

    [traversals.day_left]
    path = "vpr/gardens_point/day_left"      # image folder or video file
    metadata = "..."                         # optional CSV frame,timestamp,lat,lon[,x,y]
    condition = "day, left side of the path" # free text

    [[pairs]]
    reference = "day_left"
    query = "day_right"
    gt = "synchronized"      # or "none", "positions" (with radius = metres), or a file:
                             # .csv query,reference[,tolerance] | .json/.npy VPR-Bench lists |
                             # .npy boolean matrix | .bmp/.png binary matrix
    gt_kind = "auto"         # optional: force csv | vprbench | matrix
    radius = 10.0            # positions only

The root precedence is: an explicit ``root`` argument (``--data-root``) > the ``root_env``
environment variable > the manifest's ``root`` (default: the manifest's folder).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tubeloc.config import load_toml
from tubeloc.errors import ConfigError, DataError
from tubeloc.io.frames import FolderSource, FrameSource, SourceOptions, open_source
from tubeloc.io.groundtruth import (
    FORMATS,
    GroundTruth,
    from_positions,
    no_match,
    read_ground_truth,
    synchronized,
)
from tubeloc.io.metadata import read_metadata

#: The manifest format this tubeloc reads (``version = 1``; absent = 1).
MANIFEST_VERSION = 1

_TRAVERSAL_KEYS = {"path", "metadata", "condition", "description"}
_PAIR_KEYS = {"reference", "query", "gt", "gt_kind", "radius", "orientation", "description"}
_TOP_KEYS = {
    "name",
    "version",
    "root",
    "root_env",
    "description",
    "traversals",
    "pairs",
    "license",
    "url",
    "citation",
}


@dataclass(frozen=True)
class Traversal:
    """One recorded traversal of the route."""

    name: str
    path: Path
    metadata: Path | None = None
    condition: str = ""


@dataclass(frozen=True)
class Pair:
    """A (reference, query) pairing with its ground-truth specification."""

    reference: str
    query: str
    gt: str = "synchronized"
    gt_kind: str = "auto"
    radius: float | None = None
    orientation: str = "auto"
    description: str = ""


@dataclass
class Dataset:
    """A loaded manifest with paths resolved against its root."""

    name: str
    root: Path
    manifest: Path | None
    traversals: dict[str, Traversal]
    pairs: list[Pair] = field(default_factory=list)
    description: str = ""

    def traversal(self, name: str) -> Traversal:
        if name not in self.traversals:
            raise ConfigError(
                f"dataset {self.name!r} has no traversal {name!r} "
                f"(has: {', '.join(self.traversals)})"
            )
        return self.traversals[name]

    def open(self, name: str, options: SourceOptions | None = None, **kwargs: Any) -> FrameSource:
        """Open traversal ``name`` as a frame source (its metadata attached)."""
        t = self.traversal(name)
        if not t.path.exists():
            raise DataError(
                f"dataset {self.name!r}: traversal {name!r} not found at {t.path} "
                f"(set --data-root or the manifest's root)"
            )
        if t.metadata is not None and "metadata" not in kwargs:
            if not t.metadata.is_file():
                raise DataError(
                    f"dataset {self.name!r}: metadata of {name!r} not found: {t.metadata}"
                )
            kwargs["metadata"] = str(t.metadata)
        return open_source(t.path, options, **kwargs)

    def pair(self, reference: str, query: str) -> Pair:
        """The declared pairing, or a synchronized one for traversals of a synchronized set."""
        self.traversal(reference)
        self.traversal(query)
        for p in self.pairs:
            if p.reference == reference and p.query == query:
                return p
        listed = ", ".join(f"{p.reference}:{p.query}" for p in self.pairs) or "none"
        raise ConfigError(
            f"dataset {self.name!r} declares no pair {reference}:{query} (declared: {listed})"
        )

    def ground_truth(self, pair: Pair, reference: FrameSource, query: FrameSource) -> GroundTruth:
        """Ground truth of ``pair`` over the *whole* traversals (original indices)."""
        n_ref = reference.require_total()
        n_query = query.require_total()
        return load_ground_truth(
            pair.gt,
            n_query,
            n_ref,
            base=self.root,
            kind=pair.gt_kind,
            radius=pair.radius,
            orientation=pair.orientation,
            reference=reference,
            query=query,
            reference_meta=self.traversals[pair.reference].metadata,
            query_meta=self.traversals[pair.query].metadata,
        )

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "manifest": str(self.manifest) if self.manifest else None,
            "root": str(self.root),
            "traversals": {
                k: {"path": str(v.path), "condition": v.condition}
                for k, v in self.traversals.items()
            },
        }


def load_ground_truth(
    spec: str,
    n_query: int,
    n_reference: int,
    *,
    base: Path | None = None,
    kind: str = "auto",
    radius: float | None = None,
    orientation: str = "auto",
    reference: FrameSource | None = None,
    query: FrameSource | None = None,
    reference_meta: Path | None = None,
    query_meta: Path | None = None,
) -> GroundTruth:
    """Resolve a ground-truth spec (``synchronized`` | ``none`` | ``positions`` | file)."""
    if spec == "synchronized":
        return synchronized(n_query, n_reference)
    if spec == "none":
        return no_match(n_query, n_reference)
    if spec == "positions":
        if radius is None:
            raise ConfigError("ground truth 'positions' needs radius = metres")
        ref_xy, geo = _positions(reference, reference_meta, n_reference, "reference")
        qry_xy, geo_q = _positions(query, query_meta, n_query, "query")
        if geo != geo_q:
            raise DataError(
                "reference and query positions use different coordinates (lat/lon vs x/y)"
            )
        return from_positions(ref_xy, qry_xy, float(radius), geographic=geo)
    path = Path(spec)
    if not path.is_absolute() and base is not None:
        path = base / path
    options: dict[str, Any] = {}  # each reader takes those it knows (io.groundtruth.FORMATS)
    if isinstance(query, FolderSource):
        options["query_names"] = query.name_to_index()
    if isinstance(reference, FolderSource):
        options["reference_names"] = reference.name_to_index()
    if orientation != "auto":
        options["orientation"] = orientation
    gt = read_ground_truth(path, n_query, n_reference, kind=kind, **options)
    gt.check_sizes(n_query, n_reference)
    return gt


def _positions(
    source: FrameSource | None, meta: Path | None, n: int, which: str
) -> tuple[np.ndarray, bool]:
    if meta is None:
        raise DataError(f"ground truth 'positions' needs metadata for the {which} traversal")
    names = source.name_to_index() if isinstance(source, FolderSource) else None
    table = read_metadata(meta, names)
    xy = np.full((n, 2), np.nan)
    geo = any("lat" in v for v in table.values())
    cols = ("lat", "lon") if geo else ("x", "y")
    if not geo and not any("x" in v for v in table.values()):
        raise DataError(f"{meta}: needs lat,lon or x,y columns for ground truth 'positions'")
    for i, v in table.items():
        if 0 <= i < n:
            xy[i] = (v.get(cols[0], np.nan), v.get(cols[1], np.nan))
    return xy, geo


def load_manifest(path: str | Path, root: str | Path | None = None) -> Dataset:
    """Read and validate a manifest; paths are resolved, existence is checked when opened.

    Raises:
        ConfigError: bad syntax, unknown keys, a pair naming an undeclared traversal.
        DataError: the manifest file does not exist.
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"manifest not found: {p}")
    data = load_toml(p)
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ConfigError(
            f"{p}: unknown key {unknown[0]!r} (valid: {', '.join(sorted(_TOP_KEYS))})"
        )
    version = data.get("version", MANIFEST_VERSION)
    if type(version) is not int or version != MANIFEST_VERSION:
        raise ConfigError(
            f"{p}: version = {version!r}: this tubeloc reads manifest version {MANIFEST_VERSION}"
        )
    for key in ("name", "root", "root_env", "description"):
        _text(data, key, p, "")
    if root is not None:
        base = Path(root)
    elif data.get("root_env") and os.environ.get(str(data["root_env"])):
        base = Path(os.environ[str(data["root_env"])])
    else:
        base = Path(str(data.get("root", ".")))
        if not base.is_absolute():
            base = p.parent / base
    base = Path(os.path.normpath(base))
    trav_data = data.get("traversals", {})
    if not isinstance(trav_data, dict) or not trav_data:
        raise ConfigError(f"{p}: no [traversals.NAME] tables")
    traversals: dict[str, Traversal] = {}
    for name, t in trav_data.items():
        if not isinstance(t, dict) or "path" not in t:
            raise ConfigError(f"{p}: traversal {name!r} needs a path")
        bad = sorted(set(t) - _TRAVERSAL_KEYS)
        if bad:
            raise ConfigError(
                f"{p}: traversal {name!r}: unknown key {bad[0]!r} "
                f"(valid: {', '.join(sorted(_TRAVERSAL_KEYS))})"
            )
        where = f"traversal {name!r}"
        for key in _TRAVERSAL_KEYS:
            _text(t, key, p, where)
        if not t["path"].strip():
            raise ConfigError(f"{p}: {where}: path is empty")
        tp = Path(t["path"])
        meta = Path(t["metadata"]) if t.get("metadata") else None
        traversals[name] = Traversal(
            name,
            tp if tp.is_absolute() else base / tp,
            None if meta is None else (meta if meta.is_absolute() else base / meta),
            str(t.get("condition", t.get("description", ""))),
        )
    pair_data = data.get("pairs", [])
    if not isinstance(pair_data, list):
        raise ConfigError(
            f"{p}: pairs must be [[pairs]] tables, got {type(pair_data).__name__} {pair_data!r}"
        )
    pairs: list[Pair] = []
    for i, pr in enumerate(pair_data):
        if not isinstance(pr, dict):
            raise ConfigError(f"{p}: pair {i} must be a [[pairs]] table, got {pr!r}")
        bad = sorted(set(pr) - _PAIR_KEYS)
        if bad:
            raise ConfigError(
                f"{p}: pair {i}: unknown key {bad[0]!r} (valid: {', '.join(sorted(_PAIR_KEYS))})"
            )
        for key in _PAIR_KEYS - {"radius"}:
            _text(pr, key, p, f"pair {i}")
        for side in ("reference", "query"):
            if pr.get(side) not in traversals:
                raise ConfigError(
                    f"{p}: pair {i} names {side} {pr.get(side)!r}, not a declared traversal "
                    f"(declared: {', '.join(traversals)})"
                )
        pairs.append(
            Pair(
                pr["reference"],
                pr["query"],
                str(pr.get("gt", "synchronized")),
                _choice(pr, "gt_kind", ("auto", *FORMATS), p, i),
                _radius(pr, p, i),
                _choice(pr, "orientation", ("auto", "ref_query", "query_ref"), p, i),
                str(pr.get("description", "")),
            )
        )
    return Dataset(
        str(data.get("name", p.stem)), base, p, traversals, pairs, str(data.get("description", ""))
    )


def _text(table: dict[str, Any], key: str, p: Path, where: str) -> None:
    """:class:`ConfigError` unless ``table[key]`` is absent or a string (TOML dates, numbers,
    arrays and tables are refused where a name or path belongs)."""
    if key in table and not isinstance(table[key], str):
        value = table[key]
        prefix = f"{where}: " if where else ""
        raise ConfigError(
            f"{p}: {prefix}{key} must be a string, got {type(value).__name__} {value!r}"[:300]
        )


def _choice(pr: dict[str, Any], key: str, valid: tuple[str, ...], p: Path, i: int) -> str:
    value = pr.get(key, "auto")
    if value not in valid:
        raise ConfigError(f"{p}: pair {i}: {key} = {value!r} (valid: {', '.join(valid)})")
    return str(value)


def _radius(pr: dict[str, Any], p: Path, i: int) -> float | None:
    value = pr.get("radius")
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{p}: pair {i}: radius = {value!r} must be a number of metres")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{p}: pair {i}: radius = {value!r} must be a finite number > 0 metres")
    return float(value)


class OpenedPair(NamedTuple):
    """A (reference, query) pairing opened for evaluation (see :func:`open_pair`)."""

    reference: FrameSource
    query: FrameSource
    gt: GroundTruth  # over the whole traversals (original indices)
    info: dict[str, Any]  # what the dataset is: ``metrics.json``'s ``dataset`` entry


def open_pair(
    *,
    manifest: str | Path | None = None,
    pair: str | tuple[str, str] | None = None,
    data_root: str | Path | None = None,
    reference: str | Path | None = None,
    query: str | Path | None = None,
    gt: str | None = None,
    gt_kind: str = "auto",
    query_options: SourceOptions | None = None,
) -> OpenedPair:
    """Open what an evaluation runs on: a manifest's pair, or two traversals and a ground truth.

    Give either ``manifest`` and ``pair`` (``"REF:QUERY"`` or ``(REF, QUERY)``, traversal names
    of the manifest; ``data_root`` overrides its root), or ``reference``, ``query`` (folders or
    videos) and ``gt`` (a spec of :func:`load_ground_truth`: ``synchronized`` | ``none`` | a
    file, read as ``gt_kind``). ``query_options`` select the query frames (the ground truth
    still covers the whole traversals).

    Returns:
        The two sources, the ground truth and the ``info`` dict: the manifest's description with
        ``pair`` and ``gt``, or ``name`` (the query folder's name), ``reference``, ``query``,
        ``gt``.

    Raises:
        ConfigError: both forms or neither, a missing ``pair``, an unknown traversal or pair,
            sources without a known frame count (explicit form).
        DataError: missing files, ground truth that does not fit the traversals.
    """
    if manifest is not None:
        if reference or query or gt:
            raise ConfigError("give either --manifest/--pair or --reference/--query/--gt, not both")
        if isinstance(pair, str):
            if ":" not in pair:
                raise ConfigError("--manifest needs --pair REF:QUERY (traversal names)")
            ref_name, query_name = pair.split(":", 1)
        elif pair:
            ref_name, query_name = pair
        else:
            raise ConfigError("--manifest needs --pair REF:QUERY (traversal names)")
        ds = load_manifest(manifest, root=data_root)
        declared = ds.pair(ref_name, query_name)
        ref_source = ds.open(ref_name)
        query_source = ds.open(query_name, query_options)
        truth = ds.ground_truth(declared, ref_source, query_source)
        info = {**ds.describe(), "pair": f"{ref_name}:{query_name}", "gt": declared.gt}
        return OpenedPair(ref_source, query_source, truth, info)
    if not (reference and query and gt):
        raise ConfigError("give --manifest FILE --pair REF:QUERY, or --reference, --query and --gt")
    ref_source = open_source(reference)
    query_source = open_source(query, query_options)
    n_ref, n_query = ref_source.total, query_source.total
    if n_ref is None or n_query is None:
        raise ConfigError("ground truth needs sources with a known frame count")
    truth = load_ground_truth(
        gt, n_query, n_ref, kind=gt_kind, reference=ref_source, query=query_source
    )
    info = {"name": Path(query).name, "reference": str(reference), "query": str(query), "gt": gt}
    return OpenedPair(ref_source, query_source, truth, info)
