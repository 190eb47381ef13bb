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
  frames only).
* ``arrays(name, chunk, dtype, shape, data)``: named numpy arrays, stored in chunks of at most
  :data:`CHUNK_BYTES` (SQLite blobs are capped at 1 GB); used for descriptors and, by later
  builders, key-frame patches and shifted HOG vectors.
* ``keyframes(id INTEGER PRIMARY KEY, frame_index, ref_row, attrs)``: key frames (FMPR); their
  patch arrays live in ``arrays`` under ``keyframe/<id>/...``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc import __version__
from tubeloc.errors import ConfigError, DataError
from tubeloc.fsutil import atomic_path

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
CHUNK_BYTES = 64 << 20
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
        data: ``(n_ref, dim)`` array.
        frame_index: ``(n_ref,) int64`` original frame index of each row.
    """

    key: str
    name: str
    config: dict[str, Any]
    metric: str
    data: np.ndarray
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
                    f = self.frames
                    conn.executemany(
                        "INSERT INTO frames VALUES (?, ?, ?, ?, ?, ?, ?)",
                        [
                            (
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
                    for dset in self.descriptor_sets.values():
                        arr_name = f"descriptors/{dset.key}"
                        _write_array(conn, arr_name, dset.data)
                        _write_array(conn, arr_name + "/frame_index", dset.frame_index)
                        conn.execute(
                            "INSERT INTO descriptor_sets VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                            (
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
                    for kf in self.keyframes:
                        conn.execute(
                            "INSERT INTO keyframes VALUES (?, ?, ?, ?)",
                            (kf.id, kf.frame_index, kf.ref_row, json.dumps(kf.attrs)),
                        )
                    for name, arr in self.arrays.items():
                        _write_array(conn, name, arr)
            finally:
                conn.close()
        log.info(
            "wrote route map %s (%d frames, %d descriptor sets)",
            path,
            len(self.frames),
            len(self.descriptor_sets),
        )
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> RouteMap:
        """Read a map written by :meth:`save`.

        Raises:
            DataError: missing/unreadable file, not a route map, or another schema version.
        """
        p = Path(path)
        if not p.is_file():
            raise DataError(f"route map not found: {p}")
        try:
            conn = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
        except sqlite3.Error as exc:
            raise DataError(f"{p}: cannot open route map ({exc})") from None
        try:
            try:
                meta = {k: json.loads(v) for k, v in conn.execute("SELECT key, value FROM meta")}
            except sqlite3.DatabaseError:
                raise DataError(f"{p}: not a tubeloc route map (no readable meta table)") from None
            version = meta.get("schema_version")
            if version != SCHEMA_VERSION:
                raise DataError(
                    f"{p}: route map schema version {version} is not supported by tubeloc "
                    f"{__version__} (expects {SCHEMA_VERSION}); rebuild it with 'tubeloc map build'"
                )
            rows = conn.execute(
                "SELECT frame_index, name, timestamp, lat, lon, motion FROM frames ORDER BY row"
            ).fetchall()
            frames = FrameTable(
                np.array([r[0] for r in rows], np.int64),
                [r[1] for r in rows],
                np.array([_nan(r[2]) for r in rows], np.float64),
                np.array([_nan(r[3]) for r in rows], np.float64),
                np.array([_nan(r[4]) for r in rows], np.float64),
                [r[5] for r in rows],
            )
            arrays = _read_all_arrays(conn)
            dsets: dict[str, DescriptorSet] = {}
            for key, name, config, metric, _dtype, _n, _dim, arr_name in conn.execute(
                "SELECT key, name, config, metric, dtype, n, dim, array FROM descriptor_sets"
            ):
                dsets[key] = DescriptorSet(
                    key,
                    name,
                    json.loads(config),
                    metric,
                    arrays.pop(arr_name),
                    arrays.pop(arr_name + "/frame_index"),
                )
            keyframes = [
                KeyFrame(int(i), int(fi), int(rr), json.loads(attrs))
                for i, fi, rr, attrs in conn.execute(
                    "SELECT id, frame_index, ref_row, attrs FROM keyframes ORDER BY id"
                )
            ]
        except sqlite3.DatabaseError as exc:
            raise DataError(f"{p}: corrupt route map ({exc})") from None
        finally:
            conn.close()
        return cls(frames, dsets, keyframes, arrays, meta)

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
        }


def _num(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def _nan(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _create_schema(conn: sqlite3.Connection) -> None:
    conn.executescript(
        """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        CREATE TABLE frames (row INTEGER PRIMARY KEY, frame_index INTEGER NOT NULL,
                             name TEXT NOT NULL, timestamp REAL, lat REAL, lon REAL,
                             motion TEXT NOT NULL);
        CREATE TABLE descriptor_sets (key TEXT PRIMARY KEY, name TEXT NOT NULL,
                             config TEXT NOT NULL, metric TEXT NOT NULL, dtype TEXT NOT NULL,
                             n INTEGER NOT NULL, dim INTEGER NOT NULL, array TEXT NOT NULL);
        CREATE TABLE arrays (name TEXT NOT NULL, chunk INTEGER NOT NULL, dtype TEXT NOT NULL,
                             shape TEXT NOT NULL, data BLOB NOT NULL, PRIMARY KEY (name, chunk));
        CREATE TABLE keyframes (id INTEGER PRIMARY KEY, frame_index INTEGER NOT NULL,
                             ref_row INTEGER NOT NULL, attrs TEXT NOT NULL);
        """
    )


def _write_array(conn: sqlite3.Connection, name: str, arr: np.ndarray) -> None:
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
        part = flat[c * CHUNK_BYTES : (c + 1) * CHUNK_BYTES]
        conn.execute(
            "INSERT INTO arrays VALUES (?, ?, ?, ?, ?)", (name, c, dtype, shape, part.tobytes())
        )


def _plain_dtype(name: str, text: Any) -> np.dtype:
    """The stored dtype of array ``name``: numbers and booleans only (never objects/pickles)."""
    try:
        dtype = np.dtype(str(text))
    except (TypeError, ValueError):
        raise sqlite3.DatabaseError(f"array {name!r} has an unknown dtype {text!r}") from None
    if dtype.kind not in "biuf" or dtype.hasobject:
        raise sqlite3.DatabaseError(f"array {name!r} has a non-numeric dtype {text!r}")
    return dtype


def _read_all_arrays(conn: sqlite3.Connection) -> dict[str, np.ndarray]:
    parts: dict[str, list[bytes]] = {}
    info: dict[str, tuple[str, list[int]]] = {}
    for name, _chunk, dtype, shape, data in conn.execute(
        "SELECT name, chunk, dtype, shape, data FROM arrays ORDER BY name, chunk"
    ):
        parts.setdefault(name, []).append(data)
        info[name] = (dtype, json.loads(shape))
    out = {}
    for name, chunks in parts.items():
        dtype, shape = info[name]
        buf = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        arr = np.frombuffer(buf, dtype=_plain_dtype(name, dtype))
        expected = int(np.prod(shape)) if shape else 1
        if arr.size != expected:
            raise sqlite3.DatabaseError(f"array {name!r} has {arr.size} values, expected {shape}")
        out[name] = arr.reshape(shape)
    return out


def merge_meta(base: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
    out = dict(base)
    out.update(extra)
    return out
