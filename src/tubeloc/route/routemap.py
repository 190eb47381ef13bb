"""The route-map file: one SQLite database per learned route.

Why SQLite: one portable file, transactional (the map is written to a temp file in one
transaction and renamed, so a crash never leaves a half map under the real name), readable without
tubeloc (plain tables, JSON metadata, little-endian arrays), and random access to metadata without
loading descriptors.

Schema (version :data:`SCHEMA_VERSION`):

* ``meta(key TEXT PRIMARY KEY, value TEXT)``: JSON values: ``schema_version``, ``package_version``,
  ``created_utc``, ``build_config``, ``source``, anything else the builder adds.
* ``frames(row INTEGER PRIMARY KEY, frame_index, name, timestamp, lat, lon, motion)``: every
  frame of the reference traversal that the builder looked at (``motion`` = ``normal`` / ``stop`` /
  ``dead_slow`` / ``tunnel`` / ``unknown``).
* ``descriptor_sets(key PRIMARY KEY, name, config, metric, dtype, n, dim, array)``: one per
  descriptor kind/config; ``array`` names the row-aligned data in ``arrays``; the set's own
  ``frame_index`` array says which original frame each row describes (FMPR stores normal-motion
  frames only), and ``<array>/crc32`` the CRC-32 of the rows' bytes (maps written since
  2026-12-22; a map read on demand checks its stored candidate index against it).
* ``arrays(name, chunk, dtype, shape, data)``: named numpy arrays, stored in chunks of at most
  :data:`CHUNK_BYTES` (SQLite blobs are capped at 1 GB); used for descriptors and, by later
  builders, key-frame patches and shifted HOG vectors.
* ``keyframes(id INTEGER PRIMARY KEY, frame_index, ref_row, attrs)``: key frames (FMPR); their
  patch arrays live in ``arrays`` under ``keyframe/<id>/...``.
* ``experiences(id INTEGER PRIMARY KEY, name, conditions, meta, info)`` (version 2): the
  traversals of the route's places (issue 14, life-long maps). Experience 0 is the traversal the
  map was built from: its rows are the tables above with ``experience = 0`` and its frames *are*
  the map's places (a place's index is experience 0's original frame index; places added by
  ``map add --new-places`` get indices after the last one). Each later experience ``k`` is a whole
  map of its own (frames, descriptor sets, key frames, ``meta``) in the same tables with
  ``experience = k``, its arrays under ``experience/<k>/arrays/``, and
  ``experience/<k>/place``: the place of each of its frames (``-1``: not a place).

Version 1 (no experiences table, no ``experience`` columns) is migrated on open: it reads as a
map of one experience, and the next save writes version 2.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import sqlite3
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc import __version__
from tubeloc.errors import ConfigError, DataError
from tubeloc.fsutil import atomic_path
from tubeloc.route.rows import MapFile, StoredRows, is_lazy, iter_bytes

log = logging.getLogger(__name__)

SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)  # 1 is migrated on open
CHUNK_BYTES = 64 << 20
#: The array beside a descriptor set's rows holding their CRC-32 (int64, one value).
CRC_SUFFIX = "/crc32"
# Bounds on what reading one field of a map file may allocate (a map may come from elsewhere).
MAX_ARRAY_BYTES = 64 << 30  # one stored array (a 10^6-frame map's descriptors are ~1-4 GB)
MAX_TEXT_BYTES = 64 << 20  # one JSON text field
# Descriptor bytes above which RouteMap.load reads the rows on demand (issue 14: a 10^6-frame
# lowres map holds 3 GB; below this the eager arrays are faster to search linearly).
LAZY_BYTES = 256 << 20
MOTION_TYPES = ("normal", "stop", "dead_slow", "tunnel", "unknown")


@dataclass
class FrameTable:
    """Per-frame metadata of the reference traversal, column-wise.

    Attributes:
        frame_index: ``(n,) int64`` original index of each frame in its source.
        name: source names (file name, or ``"<video>#<index>"``).
        timestamp: ``(n,) float64`` seconds, NaN when unknown.
        lat, lon: ``(n,) float64`` degrees, NaN when unknown.
        motion: motion type per frame (one of :data:`MOTION_TYPES`).
    """

    frame_index: np.ndarray
    name: list[str]
    timestamp: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    motion: list[str]

    def __post_init__(self) -> None:
        n = len(self.frame_index)
        self.frame_index = np.asarray(self.frame_index, np.int64)
        self.timestamp = np.asarray(self.timestamp, np.float64)
        self.lat = np.asarray(self.lat, np.float64)
        self.lon = np.asarray(self.lon, np.float64)
        for col in ("name", "timestamp", "lat", "lon", "motion"):
            if len(getattr(self, col)) != n:
                raise ValueError(
                    f"frame table column {col!r} has {len(getattr(self, col))} rows, expected {n}"
                )
        bad = sorted(set(self.motion) - set(MOTION_TYPES))
        if bad:
            raise ValueError(f"unknown motion type {bad[0]!r} (valid: {', '.join(MOTION_TYPES)})")

    def __len__(self) -> int:
        return len(self.frame_index)

    @classmethod
    def empty(cls) -> FrameTable:
        return cls(np.zeros(0, np.int64), [], np.zeros(0), np.zeros(0), np.zeros(0), [])

    def row_of(self) -> dict[int, int]:
        """Original frame index → row."""
        return {int(f): i for i, f in enumerate(self.frame_index)}


@dataclass
class DescriptorSet:
    """Descriptors of one kind for (a subset of) the route's frames.

    Attributes:
        key: ``name:confighash`` (see :meth:`tubeloc.describe.base.DescriptorBase.key`).
        name: registered descriptor name.
        config: the descriptor's config as a dict (rebuilds the same descriptor).
        metric: ``"l1"``, ``"cosine"`` or ``"hamming"``.
        data: ``(n_ref, dim)`` array, or for a large map a
            :class:`~tubeloc.route.rows.RowSource` whose rows are read on demand (indexing it
            gives arrays; :mod:`tubeloc.route.rows` has the block-wise helpers).
        frame_index: ``(n_ref,) int64`` original frame index of each row.
    """

    key: str
    name: str
    config: dict[str, Any]
    metric: str
    data: Any  # np.ndarray | RowSource
    frame_index: np.ndarray

    def __post_init__(self) -> None:
        self.frame_index = np.asarray(self.frame_index, np.int64)
        if self.data.ndim != 2 or len(self.data) != len(self.frame_index):
            raise ValueError(
                f"descriptor set {self.key}: data {self.data.shape} does not match "
                f"{len(self.frame_index)} frame indices"
            )

    def __len__(self) -> int:
        return len(self.frame_index)


@dataclass
class KeyFrame:
    """A key frame: original frame index, its row in the reference descriptors, attributes."""

    id: int
    frame_index: int
    ref_row: int
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class Experience:
    """One later traversal of the map's places (experience 0 is the map itself).

    Attributes:
        id: ``>= 1``, unique in the map (ids of removed experiences are not reused while a later
            one exists).
        name: what the user called it (default: the traversal's folder name).
        conditions: free-form labels, e.g. ``{"light": "night"}`` (``map add --condition``).
        route: the experience's own map (frames, descriptor sets, key frames, arrays, meta), built
            by the same builder and settings as the map.
        place: ``(route.n_frames,) int64`` the place of each of its frames, ``-1``: not a place.
        info: how it was added: ``alignment`` (``synchronized`` / ``gt`` / ``localized``),
            ``added_utc``, ``source``, ``new_places`` ...
    """

    id: int
    name: str
    conditions: dict[str, Any]
    route: RouteMap
    place: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.place = np.asarray(self.place, np.int64)
        if self.place.shape != (self.route.n_frames,):
            raise ValueError(
                f"experience {self.id}: {self.place.shape[0] if self.place.ndim else 0} places "
                f"for {self.route.n_frames} frames"
            )

    def place_lookup(self) -> np.ndarray:
        """``lut[frame_index] = place`` over the experience's original frame indices (-1 none)."""
        fi = self.route.frames.frame_index
        lut = np.full(int(fi.max()) + 1 if fi.size else 0, -1, np.int64)
        lut[fi] = self.place
        return lut


@dataclass
class RouteMap:
    """A learned route: frame metadata, descriptor sets, key frames, extra arrays, metadata.

    Construct directly (e.g. by :func:`tubeloc.route.build.build_route_map`), then :meth:`save`;
    or :meth:`load` a file.
    """

    frames: FrameTable
    descriptor_sets: dict[str, DescriptorSet] = field(default_factory=dict)
    keyframes: list[KeyFrame] = field(default_factory=list)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    experiences: list[Experience] = field(default_factory=list)  # the later ones (id >= 1)

    # ---- experiences (issue 14) ------------------------------------------------------------
    @property
    def n_experiences(self) -> int:
        return 1 + len(self.experiences)

    def base_experience(self) -> dict[str, Any]:
        """Name and conditions of experience 0 (the traversal the map was built from)."""
        info = dict(self.meta.get("experience") or {})
        info.setdefault("name", _source_name(self.meta.get("source")) or "reference")
        info.setdefault("conditions", {})
        return info

    def experience_name(self, exp_id: int) -> str:
        if exp_id == 0:
            return str(self.base_experience()["name"])
        return self.experience(exp_id).name

    def experience(self, exp_id: int) -> Experience:
        """Experience ``exp_id`` (``>= 1``); a ConfigError listing the ids when it is absent."""
        for e in self.experiences:
            if e.id == exp_id:
                return e
        have = ", ".join(str(e.id) for e in self.experiences) or "none but 0"
        raise ConfigError(f"route map has no experience {exp_id} (later experiences: {have})")

    def next_place(self) -> int:
        """The index a new place gets: after every place of every experience."""
        top = int(self.frames.frame_index.max()) if self.n_frames else -1
        for e in self.experiences:
            if e.place.size:
                top = max(top, int(e.place.max()))
        return top + 1

    def add_experience(
        self,
        route: RouteMap,
        place: np.ndarray,
        name: str,
        conditions: Mapping[str, Any] | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> Experience:
        """Append ``route`` (a map of one traversal) as the next experience; returns it."""
        if route.experiences:
            raise ValueError("an experience is a map of one traversal (it has experiences)")
        used = [e.id for e in self.experiences] + [int(self.meta.get("last_experience_id", 0))]
        exp = Experience(
            max(used) + 1,
            name,
            dict(conditions or {}),
            route,
            place,
            {
                "added_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                **dict(info or {}),
            },
        )
        self.experiences.append(exp)
        self.meta["last_experience_id"] = exp.id
        return exp

    def remove_experience(self, exp_id: int) -> Experience:
        """Drop experience ``exp_id`` (``>= 1``; experience 0 holds the places and stays)."""
        if exp_id == 0:
            raise ConfigError(
                "experience 0 is the traversal the map's places come from; it cannot be removed"
            )
        exp = self.experience(exp_id)
        self.experiences.remove(exp)
        return exp

    def experience_list(self) -> list[dict[str, Any]]:
        """What ``map info`` prints about each experience."""
        base = self.base_experience()
        out = [
            {
                "id": 0,
                "name": base["name"],
                "conditions": base["conditions"],
                "frames": self.n_frames,
                "places": self.n_frames,
                "alignment": "reference",
                "source": self.meta.get("source"),
            }
        ]
        for e in self.experiences:
            out.append(
                {
                    "id": e.id,
                    "name": e.name,
                    "conditions": e.conditions,
                    "frames": e.route.n_frames,
                    "places": int(np.unique(e.place[e.place >= 0]).size),
                    **e.info,
                }
            )
        return out

    # ---- access --------------------------------------------------------------------------
    def add_descriptors(self, dset: DescriptorSet) -> None:
        self.descriptor_sets[dset.key] = dset

    def descriptors(self, key: str) -> DescriptorSet:
        """The descriptor set ``key``; a clear error when the map was built without it."""
        if key in self.descriptor_sets:
            return self.descriptor_sets[key]
        name = key.split(":", 1)[0]
        same_name = [d for d in self.descriptor_sets.values() if d.name == name]
        have = ", ".join(sorted(d.name for d in self.descriptor_sets.values())) or "none"
        if same_name:
            raise ConfigError(
                f"route map has descriptor {name!r} built with other settings "
                f"({json.dumps(same_name[0].config, sort_keys=True)}); rebuild the map with the "
                f"settings you ask for"
            )
        raise ConfigError(
            f"route map has no {name!r} descriptors (has: {have}); rebuild it with "
            f"--descriptor {name}"
        )

    def has_descriptors(self, key: str) -> bool:
        return key in self.descriptor_sets

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    # ---- file I/O ------------------------------------------------------------------------
    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write the map to ``path`` atomically (temp file + rename, one transaction)."""
        meta = dict(self.meta)
        meta.setdefault(
            "created_utc", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        )
        meta["schema_version"] = SCHEMA_VERSION
        meta["package_version"] = __version__
        meta["n_frames"] = self.n_frames  # a cut frames table is told from a short map
        with atomic_path(path, overwrite) as tmp:
            tmp.unlink()  # sqlite creates it
            conn = sqlite3.connect(tmp)
            try:
                conn.execute("PRAGMA journal_mode=OFF")  # temp file: the rename is the commit
                conn.execute("PRAGMA synchronous=OFF")
                with conn:
                    _create_schema(conn)
                    conn.executemany(
                        "INSERT INTO meta(key, value) VALUES (?, ?)",
                        [(k, json.dumps(v)) for k, v in meta.items()],
                    )
                    _write_route(conn, self, 0, "")
                    base = self.base_experience()
                    conn.execute(
                        "INSERT INTO experiences VALUES (0, ?, ?, ?, ?)",
                        (base["name"], json.dumps(base["conditions"]), "{}", "{}"),
                    )
                    for exp in self.experiences:
                        prefix = f"experience/{exp.id}/"
                        _write_route(conn, exp.route, exp.id, prefix + "arrays/")
                        _write_array(conn, prefix + "place", exp.place)
                        conn.execute(
                            "INSERT INTO experiences VALUES (?, ?, ?, ?, ?)",
                            (
                                exp.id,
                                exp.name,
                                json.dumps(exp.conditions),
                                json.dumps({**exp.route.meta, "n_frames": exp.route.n_frames}),
                                json.dumps(exp.info),
                            ),
                        )
            finally:
                conn.close()
            _fsync(tmp)  # the data is on disk before the rename makes it the map
        log.info(
            "wrote route map %s (%d frames, %d descriptor sets)",
            path,
            len(self.frames),
            len(self.descriptor_sets),
        )
        return Path(path)

    @classmethod
    def load(cls, path: str | Path, lazy: bool | None = None) -> RouteMap:
        """Read a map written by :meth:`save` (a version-1 map is migrated in memory).

        Args:
            lazy: read the descriptor sets' rows on demand (:mod:`tubeloc.route.rows`) instead
                of loading them: ``None`` (default) does so when they hold more than
                :data:`LAZY_BYTES`; the answers are the same either way.

        Raises:
            DataError: missing/unreadable file, not a route map, or another schema version.
        """
        p = Path(path)
        if not p.is_file():
            raise DataError(f"route map not found: {p}")
        try:
            conn = sqlite3.connect(f"file:{p}?mode=ro", uri=True, check_same_thread=False)
        except sqlite3.Error as exc:
            raise DataError(f"{p}: cannot open route map ({exc})") from None
        keep_open = False
        try:
            try:
                conn.execute("PRAGMA query_only = ON")
                _refuse_code(conn, p)
                meta_rows = conn.execute("SELECT key, value FROM meta").fetchall()
            except (sqlite3.DatabaseError, UnicodeDecodeError):
                # SQLite's own message can hold undecodable bytes of a corrupt schema
                raise DataError(f"{p}: not a tubeloc route map (no readable meta table)") from None
            meta = {str(k): _json(v, f"meta {k!r}") for k, v in meta_rows}
            version = meta.get("schema_version")
            if version not in READABLE_VERSIONS:
                raise DataError(
                    f"{p}: route map schema version {version} is not supported by tubeloc "
                    f"{__version__} (expects {SCHEMA_VERSION}); rebuild it with 'tubeloc map build'"
                )
            arrays = _read_arrays(conn, p, version, lazy)
            keep_open = any(is_lazy(a) for a in arrays.values())
            if version == 1:  # migration: the whole file is experience 0
                route = _read_route(conn, None, arrays, meta)
                route.meta["migrated_from_schema"] = 1
                route.meta["schema_version"] = SCHEMA_VERSION
                return route
            base_arrays = {n: a for n, a in arrays.items() if not n.startswith("experience/")}
            route = _read_route(conn, 0, base_arrays, meta)
            rows = conn.execute(
                "SELECT id, name, conditions, meta, info FROM experiences ORDER BY id"
            ).fetchall()
            for exp_id, name, conditions, sub_meta, info in rows:
                if exp_id == 0:
                    route.meta["experience"] = {
                        "name": str(name),
                        "conditions": _json(conditions, "experiences.conditions of 0", dict),
                    }
                    continue
                prefix = f"experience/{exp_id}/"
                sub_arrays = {
                    n[len(prefix) + len("arrays/") :]: a
                    for n, a in arrays.items()
                    if n.startswith(prefix + "arrays/")
                }
                if prefix + "place" not in arrays:
                    raise sqlite3.DatabaseError(f"experience {exp_id} has no 'place' array")
                sub_meta = _json(sub_meta, f"experiences.meta of {exp_id}", dict)
                sub = _read_route(conn, int(exp_id), sub_arrays, sub_meta)
                try:
                    exp = Experience(
                        int(exp_id),
                        str(name),
                        _json(conditions, f"experiences.conditions of {exp_id}", dict),
                        sub,
                        arrays[prefix + "place"],
                        _json(info, f"experiences.info of {exp_id}", dict),
                    )
                except ValueError as exc:
                    raise sqlite3.DatabaseError(str(exc)) from None
                route.experiences.append(exp)
        except sqlite3.DatabaseError as exc:
            raise DataError(f"{p}: corrupt route map ({exc})") from None
        except UnicodeDecodeError:  # SQLite's message about a corrupt schema, undecodable
            raise DataError(f"{p}: corrupt route map (malformed database schema)") from None
        finally:
            if not keep_open:  # else the rows read on demand hold it (closed with them)
                conn.close()
        return route

    def summary(self) -> dict[str, Any]:
        """A JSON-friendly description (what ``tubeloc map info`` prints)."""
        motion = {m: self.frames.motion.count(m) for m in MOTION_TYPES if m in self.frames.motion}
        return {
            "schema_version": self.meta.get("schema_version", SCHEMA_VERSION),
            "package_version": self.meta.get("package_version", __version__),
            "created_utc": self.meta.get("created_utc"),
            "source": self.meta.get("source"),
            "n_frames": len(self.frames),
            "motion": motion,
            "has_timestamps": bool(np.isfinite(self.frames.timestamp).any()),
            "has_positions": bool(np.isfinite(self.frames.lat).any()),
            "descriptors": {
                d.name: {
                    "key": d.key,
                    "n": len(d),
                    "dim": int(d.data.shape[1]),
                    "dtype": str(d.data.dtype),
                    "metric": d.metric,
                    "mbytes": round(d.data.nbytes / 1e6, 3),
                    "config": d.config,
                }
                for d in self.descriptor_sets.values()
            },
            "keyframes": len(self.keyframes),
            "arrays": len(self.arrays),
            "build_config": self.meta.get("build_config"),
            **(
                {"migrated_from_schema": self.meta["migrated_from_schema"]}
                if "migrated_from_schema" in self.meta
                else {}
            ),
            "experiences": self.experience_list(),
        }


def _source_name(source: Any) -> str | None:
    """A short name for a traversal from its source description (the folder or file name)."""
    if isinstance(source, Mapping):
        source = source.get("path") or source.get("name")
    if not source:
        return None
    return Path(str(source)).name or str(source)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_route(conn: sqlite3.Connection, route: RouteMap, exp: int, prefix: str) -> None:
    """The frames, descriptor sets, key frames and arrays of one experience's map."""
    f = route.frames
    conn.executemany(
        "INSERT INTO frames VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
        [
            (
                exp,
                i,
                int(f.frame_index[i]),
                f.name[i],
                _num(f.timestamp[i]),
                _num(f.lat[i]),
                _num(f.lon[i]),
                f.motion[i],
            )
            for i in range(len(f))
        ],
    )
    for dset in route.descriptor_sets.values():
        arr_name = f"descriptors/{dset.key}"
        crc = _write_array(conn, prefix + arr_name, dset.data)
        _write_array(conn, prefix + arr_name + "/frame_index", dset.frame_index)
        # the rows' CRC-32, written with them: a map read on demand fingerprints its stored
        # candidate index against it instead of reading every row (12-31 s at 10^6, §15)
        _write_array(conn, prefix + arr_name + CRC_SUFFIX, np.array([crc], np.int64))
        conn.execute(
            "INSERT INTO descriptor_sets VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                exp,
                dset.key,
                dset.name,
                json.dumps(dset.config, sort_keys=True),
                dset.metric,
                dset.data.dtype.str,
                dset.data.shape[0],
                dset.data.shape[1],
                arr_name,
            ),
        )
    for kf in route.keyframes:
        conn.execute(
            "INSERT INTO keyframes VALUES (?, ?, ?, ?, ?)",
            (exp, kf.id, kf.frame_index, kf.ref_row, json.dumps(kf.attrs)),
        )
    for name, arr in route.arrays.items():
        if name.startswith("experience/"):
            raise ValueError(f"array {name!r}: the prefix 'experience/' is reserved")
        _write_array(conn, prefix + name, arr)


def _read_route(
    conn: sqlite3.Connection, exp: int | None, arrays: dict[str, np.ndarray], meta: dict[str, Any]
) -> RouteMap:
    """One experience's map from the tables (``exp=None``: a version-1 file, no column).

    ``arrays`` are the experience's arrays (names without its prefix); its descriptor arrays are
    taken out of it, the rest become the map's ``arrays``.
    """
    where, args = ("", ()) if exp is None else (" WHERE experience = ?", (exp,))
    bad = conn.execute(
        "SELECT row FROM frames"
        + (where + " AND " if where else " WHERE ")
        + "(typeof(frame_index) != 'integer' OR frame_index < 0 OR frame_index > (1 << 62)"
        " OR typeof(name) != 'text' OR typeof(motion) != 'text'"
        " OR typeof(timestamp) NOT IN ('real', 'integer', 'null')"
        " OR typeof(lat) NOT IN ('real', 'integer', 'null')"
        " OR typeof(lon) NOT IN ('real', 'integer', 'null')) LIMIT 1",
        args,
    ).fetchone()
    if bad is not None:
        raise sqlite3.DatabaseError(f"frames row {bad[0]!r}: a field of the wrong type or range")
    cursor = conn.execute(
        "SELECT frame_index, name, timestamp, lat, lon, motion FROM frames"
        + where
        + " ORDER BY row",
        args,
    )
    # column by column, _FRAME_BATCH rows at a time (10^6 rows fetched at once were ~300 MB of
    # tuples); the few motion values are shared objects
    index: list[np.ndarray] = []
    names: list[str] = []
    floats: list[np.ndarray] = []
    motion: list[str] = []
    same: dict[str, str] = {}
    try:
        while batch := cursor.fetchmany(_FRAME_BATCH):
            index.append(np.array([r[0] for r in batch], np.int64))
            names.extend(r[1] for r in batch)
            floats.append(
                np.array([[_nan(r[2]), _nan(r[3]), _nan(r[4])] for r in batch], np.float64)
            )
            motion.extend(same.setdefault(r[5], r[5]) for r in batch)
    except (ValueError, TypeError, OverflowError) as exc:
        raise sqlite3.DatabaseError(f"frames table: {exc}") from None
    n_rows = len(names)
    n_declared = meta.get("n_frames")
    if exp is not None and n_declared is None:
        raise sqlite3.DatabaseError("meta 'n_frames' is missing")
    if not n_rows:
        raise sqlite3.DatabaseError("the frames table is empty")
    if n_declared is not None and n_declared != n_rows:
        raise sqlite3.DatabaseError(
            f"the frames table has {n_rows} rows, the map was saved with {n_declared} (cut?)"
        )
    try:
        cols = np.concatenate(floats)
        frames = FrameTable(
            np.concatenate(index), names, cols[:, 0].copy(), cols[:, 1].copy(),
            cols[:, 2].copy(), motion,
        )  # fmt: skip
    except (ValueError, TypeError) as exc:
        raise sqlite3.DatabaseError(f"frames table: {exc}") from None
    dsets: dict[str, DescriptorSet] = {}
    for key, name, config, metric, dtype, n, dim, arr_name in conn.execute(
        "SELECT key, name, config, metric, dtype, n, dim, array FROM descriptor_sets" + where,
        args,
    ):
        if not all(
            isinstance(v, str) for v in (key, name, config, metric, dtype, arr_name)
        ) or not (all(isinstance(v, int) for v in (n, dim))):
            raise sqlite3.DatabaseError(f"descriptor_sets row {key!r}: a field of the wrong type")
        for a in (arr_name, arr_name + "/frame_index"):
            if a not in arrays:
                raise sqlite3.DatabaseError(f"descriptor set {key!r}: array {a!r} is missing")
        try:
            dsets[key] = DescriptorSet(
                key,
                name,
                _json(config, f"descriptor_sets.config of {key!r}", dict),
                metric,
                arrays.pop(arr_name),
                arrays.pop(arr_name + "/frame_index"),
            )
        except ValueError as exc:
            raise sqlite3.DatabaseError(str(exc)) from None
        data = dsets[key].data
        stored_crc = arrays.pop(arr_name + CRC_SUFFIX, None)  # absent in maps before it
        if stored_crc is not None:
            if stored_crc.shape != (1,) or stored_crc.dtype != np.int64:
                raise sqlite3.DatabaseError(
                    f"descriptor set {key!r}: array {arr_name + CRC_SUFFIX!r} is not one int64"
                )
            if is_lazy(data):
                data.crc32 = int(stored_crc[0])
        if str(dtype) != data.dtype.str or (n, dim) != data.shape:
            raise sqlite3.DatabaseError(
                f"descriptor_sets.dtype/n/dim of {key!r} ({dtype!r}, {n}, {dim}) do not match "
                f"its array ({data.dtype.str!r}, {data.shape[0]}, {data.shape[1]})"
            )
        if not np.isin(dsets[key].frame_index, frames.frame_index).all():
            raise sqlite3.DatabaseError(
                f"descriptor set {key!r} describes frames the frames table lacks (cut?)"
            )
    keyframes = [
        KeyFrame(int(i), int(fi), int(rr), _json(attrs, f"keyframes.attrs of {i}", dict))
        for i, fi, rr, attrs in conn.execute(
            "SELECT id, frame_index, ref_row, attrs FROM keyframes" + where + " ORDER BY id", args
        )
    ]
    return RouteMap(frames, dsets, keyframes, arrays, meta)


def _num(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


#: Rows of the frames table fetched at a time when a map is read.
_FRAME_BATCH = 65536


def _nan(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _create_schema(conn: sqlite3.Connection) -> None:
    conn.executescript(
        """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        CREATE TABLE frames (experience INTEGER NOT NULL, row INTEGER NOT NULL,
                             frame_index INTEGER NOT NULL, name TEXT NOT NULL, timestamp REAL,
                             lat REAL, lon REAL, motion TEXT NOT NULL,
                             PRIMARY KEY (experience, row));
        CREATE TABLE descriptor_sets (experience INTEGER NOT NULL, key TEXT NOT NULL,
                             name TEXT NOT NULL, config TEXT NOT NULL, metric TEXT NOT NULL,
                             dtype TEXT NOT NULL, n INTEGER NOT NULL, dim INTEGER NOT NULL,
                             array TEXT NOT NULL, PRIMARY KEY (experience, key));
        CREATE TABLE arrays (name TEXT NOT NULL, chunk INTEGER NOT NULL, dtype TEXT NOT NULL,
                             shape TEXT NOT NULL, data BLOB NOT NULL, PRIMARY KEY (name, chunk));
        CREATE TABLE keyframes (experience INTEGER NOT NULL, id INTEGER NOT NULL,
                             frame_index INTEGER NOT NULL, ref_row INTEGER NOT NULL,
                             attrs TEXT NOT NULL, PRIMARY KEY (experience, id));
        CREATE TABLE experiences (id INTEGER PRIMARY KEY, name TEXT NOT NULL,
                             conditions TEXT NOT NULL, meta TEXT NOT NULL, info TEXT NOT NULL);
        """
    )


def _write_array(conn: sqlite3.Connection, name: str, arr: Any) -> int:
    """Store ``arr`` under ``name`` in chunks; returns the CRC-32 of the bytes written."""
    crc = 0
    if is_lazy(arr):  # rows read on demand: copied chunk by chunk, never whole
        shape = json.dumps(list(arr.shape))
        for c, part in enumerate(iter_bytes(arr, CHUNK_BYTES)):
            data = part.tobytes()
            crc = zlib.crc32(data, crc)
            conn.execute(
                "INSERT INTO arrays VALUES (?, ?, ?, ?, ?)", (name, c, arr.dtype.str, shape, data)
            )
        if arr.nbytes == 0:
            conn.execute("INSERT INTO arrays VALUES (?, 0, ?, ?, ?)",
                         (name, arr.dtype.str, shape, b""))  # fmt: skip
        return crc
    a = np.ascontiguousarray(arr)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    if a.dtype == object:
        raise ValueError(f"array {name!r}: object arrays cannot be stored")
    flat = a.reshape(-1).view(np.uint8) if a.size else np.zeros(0, np.uint8)
    shape = json.dumps(list(a.shape))
    dtype = a.dtype.str
    n_chunks = max(1, -(-flat.size // CHUNK_BYTES))
    for c in range(n_chunks):
        data = flat[c * CHUNK_BYTES : (c + 1) * CHUNK_BYTES].tobytes()
        crc = zlib.crc32(data, crc)
        conn.execute("INSERT INTO arrays VALUES (?, ?, ?, ?, ?)", (name, c, dtype, shape, data))
    return crc


def _plain_dtype(name: str, text: Any) -> np.dtype:
    """The stored dtype of array ``name``: numbers and booleans only (never objects/pickles)."""
    try:
        dtype = np.dtype(str(text))
    except (TypeError, ValueError):
        raise sqlite3.DatabaseError(f"array {name!r} has an unknown dtype {text!r}") from None
    if dtype.kind not in "biuf" or dtype.hasobject:
        raise sqlite3.DatabaseError(f"array {name!r} has a non-numeric dtype {text!r}")
    return dtype


def _refuse_code(conn: sqlite3.Connection, path: Path) -> None:
    """A map is plain tables: a view or trigger (SQL that runs when read) is refused."""
    rows = conn.execute(
        "SELECT type, name FROM sqlite_master WHERE type IN ('view', 'trigger')"
    ).fetchall()
    if rows:
        raise DataError(
            f"{path}: holds a {rows[0][0]} {rows[0][1]!r}; a tubeloc route map has plain "
            f"tables only (refused: SQL in a map file could run when it is read)"
        )


def _json(text: Any, field: str, expect: type | None = None) -> Any:
    """A JSON column's value (of type ``expect`` when given); a corrupt-map error naming the
    field."""
    if not isinstance(text, str):
        raise sqlite3.DatabaseError(f"{field}: expected JSON text, got {type(text).__name__}")
    if len(text) > MAX_TEXT_BYTES:
        raise sqlite3.DatabaseError(f"{field}: {len(text)} characters (limit {MAX_TEXT_BYTES})")
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise sqlite3.DatabaseError(f"{field}: not valid JSON ({exc})") from None
    if expect is not None and not isinstance(value, expect):
        raise sqlite3.DatabaseError(f"{field}: expected a JSON {expect.__name__}")
    return value


def _shape(name: str, text: Any) -> list[int]:
    shape = _json(text, f"arrays.shape of {name!r}")
    if not isinstance(shape, list) or not all(
        isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 1 << 48 for v in shape
    ):
        raise sqlite3.DatabaseError(f"array {name!r}: shape {text!r} is not a list of sizes")
    return shape


def _check_array_sizes(conn: sqlite3.Connection) -> dict[str, tuple[np.dtype, list[int], int]]:
    """Before any blob is read: every array's chunks are 0..k-1 blobs whose bytes add up to its
    declared dtype x shape, and no array declares more than :data:`MAX_ARRAY_BYTES`. Returns
    ``{name: (dtype, shape, bytes)}``."""
    out = {}
    for name, n, first, last, total, kinds, dtype, shape, n_meta in conn.execute(
        "SELECT name, count(*), min(chunk), max(chunk), sum(length(data)), "
        "sum(typeof(data) != 'blob'), min(dtype), min(shape), count(DISTINCT dtype || shape) "
        "FROM arrays GROUP BY name"
    ):
        if not isinstance(name, str):
            raise sqlite3.DatabaseError(f"arrays.name {name!r} is not text")
        if kinds or first != 0 or last != n - 1 or n_meta != 1:
            raise sqlite3.DatabaseError(f"array {name!r}: inconsistent chunks")
        dt = _plain_dtype(name, dtype)
        dims = _shape(name, shape)
        size = int(np.prod(dims, dtype=object)) * dt.itemsize
        if size > MAX_ARRAY_BYTES:
            raise sqlite3.DatabaseError(
                f"array {name!r} declares {size} bytes (limit {MAX_ARRAY_BYTES}; "
                f"tubeloc.route.routemap.MAX_ARRAY_BYTES)"
            )
        if size != int(total or 0):
            raise sqlite3.DatabaseError(
                f"array {name!r} stores {int(total or 0)} bytes, its dtype and shape say {size}"
            )
        out[name] = (dt, dims, size)
    return out


def _descriptor_arrays(conn: sqlite3.Connection, version: Any) -> list[str]:
    """Names (in ``arrays``) of the descriptor sets' row-aligned data."""
    if version == 1:
        return [str(r[0]) for r in conn.execute("SELECT array FROM descriptor_sets")]
    return [
        (f"experience/{e}/arrays/" if e else "") + str(a)
        for e, a in conn.execute("SELECT experience, array FROM descriptor_sets")
    ]


def _read_arrays(
    conn: sqlite3.Connection, path: Path, version: Any, lazy: bool | None
) -> dict[str, Any]:
    """Every stored array; the descriptor sets' data as :class:`~tubeloc.route.rows.StoredRows`
    when ``lazy`` (``None``: when they hold more than :data:`LAZY_BYTES`)."""
    info = _check_array_sizes(conn)
    names = [n for n in _descriptor_arrays(conn, version) if n in info and len(info[n][1]) == 2]
    if lazy is None:
        lazy = sum(info[n][2] for n in names) > LAZY_BYTES
    out: dict[str, Any] = {}
    if lazy and names:
        file = MapFile(conn, path)
        for n in names:
            dt, dims, _size = info.pop(n)
            out[n] = StoredRows(file, n, dt, dims)
    out.update(_read_all_arrays(conn, info))
    return out


def _read_all_arrays(
    conn: sqlite3.Connection, info: dict[str, tuple[np.dtype, list[int], int]]
) -> dict[str, np.ndarray]:
    """The arrays ``info`` names; each chunk is copied into its array's buffer as it is fetched
    (the peak is the arrays plus one chunk, not twice the arrays)."""
    bufs = {name: np.empty(size, np.uint8) for name, (_dt, _shape, size) in info.items()}
    filled = dict.fromkeys(info, 0)
    for name, data in conn.execute("SELECT name, data FROM arrays ORDER BY name, chunk"):
        if name not in bufs:  # read on demand
            continue
        at = filled[name]
        if at + len(data) > bufs[name].size:
            raise sqlite3.DatabaseError(f"array {name!r} changed while it was read")
        bufs[name][at : at + len(data)] = np.frombuffer(data, np.uint8)
        filled[name] = at + len(data)
    out = {}
    for name, (dt, dims, _size) in info.items():
        out[name] = bufs[name].view(dt).reshape(dims)
    return out


def merge_meta(base: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
    out = dict(base)
    out.update(extra)
    return out
