"""Descriptor rows read on demand (issue 14, large maps): a map's descriptors need not fit in RAM.

A descriptor set's ``data`` is an ``(n, dim)`` numpy array for maps that fit in memory, or a
:class:`RowSource` for large ones: an object with the array's ``shape``, ``dtype``, ``ndim``,
``nbytes`` and ``len``, whose indexing (``data[i]``, ``data[lo:hi]``, ``data[rows]`` with an
integer or boolean array) reads only the rows asked for and returns a plain numpy array.

* :class:`StoredRows`: the rows of an array stored in a route-map file (its ``arrays`` table,
  chunks of at most 64 MiB), read through SQLite's incremental blob I/O on the connection the map
  was opened with (so they come from the file the map was read from, even when that file has been
  replaced since; a process forked after the load reopens the file and refuses one that changed).
* :class:`SpooledRows`: rows a builder appended to an anonymous temporary file (no name: nothing
  is left behind by a crash) once they passed :data:`SPOOL_BYTES` (:class:`RowSpool`), so map
  building streams and :meth:`tubeloc.route.routemap.RouteMap.save` copies them chunk by chunk.
* :class:`MappedRows`: rows of another source passed through a row-wise function on demand
  (tubing's float32 embedding, FMPR's pooled rows), never for the whole map at once.

Every row source keeps the last blocks of rows it read (:data:`CACHE_BYTES`, least recently
used dropped first) for reads that touch at most :data:`CACHE_SPAN` neighbouring blocks: a
tracking matcher reads rows next to the ones it read the frame before, so its per-frame reads
(and, for a :class:`MappedRows`, the function applied to them) come from memory, as on an array.
Scattered reads (a shortlist) and full passes (:meth:`RowSource.blocks`) read directly. The
cache is this process's: a fork starts with an empty one.

The helpers keep one code path for both kinds: :func:`as_rows` (a contiguous array, or the source
as it is), :func:`blocks` (row blocks), :func:`distances` (a descriptor's distance row computed
block by block), :func:`column_mean` (the same float32 sum order as ``mean(axis=0)``), and
:func:`materialize` (the whole array, for the few paths that need it).
"""

from __future__ import annotations

import os
import sqlite3
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import DataError

#: Rows per block of the block-wise helpers (a block of lowres rows is ~200 MB in float32).
BLOCK_ROWS = 16384
#: A :class:`RowSpool` keeps rows in memory up to this many bytes, then spills to a temp file.
SPOOL_BYTES = 256 << 20
#: Bytes of one cached block of rows (module docstring; at least one row).
CACHE_BLOCK_BYTES = 1 << 20
#: Bytes of cached blocks one row source keeps.
CACHE_BYTES = 32 << 20
#: A read goes through the cache when its first and last rows are at most this many blocks apart.
CACHE_SPAN = 4


class RowSource:
    """An ``(n, dim)`` array whose rows are read on demand (module docstring)."""

    ndim = 2

    def __init__(self, n: int, dim: int, dtype: np.dtype) -> None:
        self.shape = (int(n), int(dim))
        self.dtype = np.dtype(dtype)
        self.row_bytes = self.dtype.itemsize * self.shape[1]
        self.cache_bytes = CACHE_BYTES
        self._block = max(1, CACHE_BLOCK_BYTES // max(1, self.row_bytes))
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cached_bytes = 0
        self._cache_pid = os.getpid()
        self._cache_lock = threading.Lock()
        # CRC-32 of all the rows' bytes when known without reading them (a map file stores it
        # beside a descriptor set's rows); None: unknown
        self.crc32: int | None = None

    @property
    def nbytes(self) -> int:
        return self.shape[0] * self.row_bytes

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape={self.shape}, dtype={self.dtype})"

    # ---- what a subclass provides -----------------------------------------------------------
    def _runs(self, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
        """``(sum(stops - starts), dim)``: the row ranges ``[start, stop)`` one after another."""
        out = np.empty((int(np.sum(stops - starts)), self.shape[1]), self.dtype)
        flat = out.reshape(-1).view(np.uint8)
        at = 0
        for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
            m = (b - a) * self.row_bytes
            flat[at : at + m] = self.read_bytes(a * self.row_bytes, b * self.row_bytes)
            at += m
        return out

    def read_bytes(self, lo: int, hi: int) -> np.ndarray:
        """``(hi - lo,) uint8``: bytes ``lo .. hi`` of the array in C order."""
        raise NotImplementedError

    def _cache_owner(self) -> int:
        """The process whose reads the cache holds (:class:`StoredRows`: its connection's)."""
        return os.getpid()

    # ---- the block cache (module docstring) --------------------------------------------------
    def _cacheable(self, first: int, last: int) -> bool:
        return self.cache_bytes > 0 and last // self._block - first // self._block < CACHE_SPAN

    def _adopt(self, owner: int) -> None:
        """Empty the cache when its reads were another process's (a fork, a reopened file);
        called with ``_cache_lock`` held."""
        if owner != self._cache_pid:
            self._cache.clear()
            self._cached_bytes = 0
            self._cache_pid = owner

    def _cached_block(self, b: int) -> np.ndarray:
        owner = self._cache_owner()
        with self._cache_lock:
            self._adopt(owner)
            got = self._cache.get(b)
            if got is not None:
                self._cache.move_to_end(b)
                return got
        lo = b * self._block
        got = self._runs(np.array([lo]), np.array([min(self.shape[0], lo + self._block)]))
        got.setflags(write=False)
        owner = self._cache_owner()  # after the read (which may have reopened the file)
        with self._cache_lock:
            self._adopt(owner)
            if b not in self._cache:
                self._cache[b] = got
                self._cached_bytes += got.nbytes
            while self._cached_bytes > self.cache_bytes and len(self._cache) > 1:
                _b, old = self._cache.popitem(last=False)
                self._cached_bytes -= old.nbytes
        return got

    def _gather(self, uniq: np.ndarray) -> np.ndarray:
        """``(uniq.size, dim)``: the rows ``uniq`` (sorted, distinct, in range), through the
        cache when they lie in a few neighbouring blocks, else read as runs of rows."""
        first, last = int(uniq[0]), int(uniq[-1])
        if not self._cacheable(first, last):
            breaks = np.flatnonzero(np.diff(uniq) != 1) + 1
            starts = uniq[np.r_[0, breaks]]
            stops = uniq[np.r_[breaks - 1, uniq.size - 1]] + 1
            return self._runs(starts, stops)
        size = self._block
        b0, b1 = first // size, last // size
        if b0 == b1:  # the usual case of a tracking read: one block
            return self._cached_block(b0)[uniq - b0 * size]
        out = np.empty((uniq.size, self.shape[1]), self.dtype)
        cuts = np.searchsorted(uniq, np.arange(b0, b1 + 2) * size).tolist()
        for b, a, z in zip(range(b0, b1 + 1), cuts[:-1], cuts[1:], strict=True):
            if z > a:
                out[a:z] = self._cached_block(b)[uniq[a:z] - b * size]
        return out

    # ---- indexing ----------------------------------------------------------------------------
    def rows(self, lo: int, hi: int) -> np.ndarray:
        """``(hi - lo, dim)``: rows ``lo .. hi - 1`` (clipped to the array)."""
        lo, hi = max(0, int(lo)), min(self.shape[0], int(hi))
        if hi <= lo:
            return np.empty((0, self.shape[1]), self.dtype)
        if self._cacheable(lo, hi - 1):
            return self._gather(np.arange(lo, hi))
        return self._runs(np.array([lo]), np.array([hi]))

    def take(self, idx: Any) -> np.ndarray:
        """``(*idx.shape, dim)``: the rows ``idx`` (any integer array; negative from the end)."""
        idx = np.asarray(idx)
        if (  # sorted distinct rows in range (a window of a tracking matcher): no np.unique
            idx.ndim == 1
            and idx.dtype.kind in "iu"
            and idx.size
            and 0 <= idx[0]
            and idx[-1] < self.shape[0]
            and (idx.size == 1 or bool((idx[1:] > idx[:-1]).all()))
        ):
            return self._gather(idx.astype(np.int64, copy=False))
        if idx.dtype == bool:
            if idx.shape != (self.shape[0],):
                raise IndexError(f"boolean index of shape {idx.shape} for {self.shape[0]} rows")
            idx = np.flatnonzero(idx)
        if idx.dtype.kind not in "iu":
            raise IndexError(f"row index of dtype {idx.dtype} (expected integers)")
        flat = idx.reshape(-1).astype(np.int64)
        n = self.shape[0]
        if flat.size and (flat.min() < -n or flat.max() >= n):
            raise IndexError(f"row index out of range for {n} rows")
        flat = np.where(flat < 0, flat + n, flat)
        uniq, inverse = np.unique(flat, return_inverse=True)
        if uniq.size == 0:
            return np.empty((*idx.shape, self.shape[1]), self.dtype)
        got = self._gather(uniq)
        return got[inverse.reshape(-1)].reshape(*idx.shape, self.shape[1])

    def __getitem__(self, key: Any) -> np.ndarray:
        cols: Any = None
        if isinstance(key, tuple):
            if len(key) != 2:
                raise IndexError(f"{len(key)} indices for a 2-D array")
            key, cols = key
        if isinstance(key, (int, np.integer)):
            i = int(key) + (self.shape[0] if key < 0 else 0)
            if not 0 <= i < self.shape[0]:
                raise IndexError(f"row {int(key)} out of range for {self.shape[0]} rows")
            out = self.rows(i, i + 1)[0]
        elif isinstance(key, slice):
            lo, hi, step = key.indices(self.shape[0])
            out = self.rows(lo, hi) if step == 1 else self.take(np.arange(lo, hi, step))
        else:
            out = self.take(key)
        return out if cols is None else out[..., cols]

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self.rows(0, self.shape[0])
        return out if dtype is None else out.astype(dtype, copy=False)

    def blocks(self, rows: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """``(first row, block)`` pairs covering every row in order (:data:`BLOCK_ROWS`)."""
        rows = rows or BLOCK_ROWS
        for lo in range(0, self.shape[0], rows):
            hi = min(self.shape[0], lo + rows)
            yield lo, self._runs(np.array([lo]), np.array([hi]))  # a full pass: not cached


class MapFile:
    """The read-only SQLite connection a lazily loaded map reads its rows through."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self.conn = conn
        self.path = path
        st = os.stat(path)
        self.ident = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
        self.pid = os.getpid()
        self.lock = threading.Lock()
        self.blobs: dict[tuple[str, int], Any] = {}  # open blob handles by (array, chunk)

    def connection(self) -> sqlite3.Connection:
        if self.pid != os.getpid():  # a forked child must not share the parent's connection
            st = os.stat(self.path)
            if (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns) != self.ident:
                raise DataError(
                    f"{self.path}: the route map changed on disk since it was opened; open it again"
                )
            self.conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                        check_same_thread=False)  # fmt: skip
            self.conn.execute("PRAGMA query_only = ON")
            self.blobs = {}
            self.pid = os.getpid()
        return self.conn


class StoredRows(RowSource):
    """Rows of array ``name`` of a route-map file, read through incremental blob I/O."""

    def __init__(self, file: MapFile, name: str, dtype: np.dtype, shape: list[int]) -> None:
        if len(shape) != 2:
            raise ValueError(f"array {name!r}: {len(shape)}-D, rows need a 2-D array")
        super().__init__(shape[0], shape[1], dtype)
        self.file = file
        self.name = name
        got = file.conn.execute(
            "SELECT rowid, length(data) FROM arrays WHERE name = ? ORDER BY chunk", (name,)
        ).fetchall()
        self._rowid = np.array([r[0] for r in got], np.int64)
        self._end = np.cumsum([int(r[1]) for r in got]).astype(np.int64)  # chunk end offsets
        if (self._end[-1] if self._end.size else 0) != self.nbytes:
            raise sqlite3.DatabaseError(f"array {name!r}: its chunks do not add up to its shape")

    def _cache_owner(self) -> int:
        pid = self.file.pid  # a forked reader reopens the file (and checks it) before caching
        return pid if pid == os.getpid() else -1

    def read_bytes(self, lo: int, hi: int) -> np.ndarray:
        out = np.empty(hi - lo, np.uint8)
        c = int(np.searchsorted(self._end, lo, side="right"))
        at = lo
        with self.file.lock:
            conn = self.file.connection()
            while at < hi:
                start = int(self._end[c - 1]) if c else 0
                take = min(hi, int(self._end[c])) - at
                out[at - lo : at - lo + take] = np.frombuffer(
                    self._read(conn, c, at - start, take), np.uint8
                )
                at += take
                c += 1
        return out

    def _read(self, conn: sqlite3.Connection, chunk: int, offset: int, size: int) -> bytes:
        rowid = int(self._rowid[chunk])
        if not hasattr(conn, "blobopen"):  # Python 3.10: no incremental blob I/O
            row = conn.execute(
                "SELECT substr(data, ?, ?) FROM arrays WHERE rowid = ?", (offset + 1, size, rowid)
            ).fetchone()
            return bytes(row[0])
        blob = self.file.blobs.get((self.name, chunk))
        if blob is None:
            blob = conn.blobopen("arrays", "data", rowid, readonly=True)
            self.file.blobs[(self.name, chunk)] = blob
        blob.seek(offset)
        data = blob.read(size)
        if len(data) != size:
            raise DataError(f"{self.file.path}: array {self.name!r} is shorter than declared")
        return data

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("stored descriptor rows are read from their map file; not picklable")


class SpooledRows(RowSource):
    """Rows appended to an anonymous temporary file by a :class:`RowSpool`."""

    def __init__(self, fd: int, n: int, dim: int, dtype: np.dtype) -> None:
        super().__init__(n, dim, dtype)
        self.fd = fd

    def read_bytes(self, lo: int, hi: int) -> np.ndarray:
        out = np.empty(hi - lo, np.uint8)
        view = out.data
        at = 0
        while at < hi - lo:
            got = os.preadv(self.fd, [view[at:]], lo + at)
            if got <= 0:
                raise OSError(f"spooled rows: read {lo + at} of {hi} bytes")
            at += got
        return out

    def __del__(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class RowSpool:
    """Rows of one descriptor as a builder computes them: in memory up to ``memory_bytes``, then
    in an anonymous temp file (module docstring). :meth:`result` gives the array (the same
    ``np.stack`` as before when everything stayed in memory) or a :class:`SpooledRows`."""

    def __init__(self, dtype: Any, memory_bytes: int | None = None) -> None:
        self.dtype = np.dtype(dtype)
        self.memory_bytes = SPOOL_BYTES if memory_bytes is None else memory_bytes
        self._rows: list[np.ndarray] = []
        self._held = 0
        self._file: Any = None
        self._n = 0
        self._dim: int | None = None

    def append(self, row: np.ndarray) -> None:
        self.extend(np.asarray(row)[None])

    def extend(self, block: np.ndarray) -> None:
        """Append the rows of ``block (m, dim)``."""
        block = np.asarray(block)
        if self._dim is None:
            self._dim = int(block.shape[1])
        elif block.shape[1] != self._dim:
            raise ValueError(f"row spool: rows of {block.shape[1]} values after {self._dim}")
        self._n += block.shape[0]
        if self._file is None:
            self._rows.extend(block) if block.shape[0] == 1 else self._rows.append(block)
            self._held += block.nbytes
            if self._held > self.memory_bytes:
                self._spill()
            return
        self._write(block)

    def _spill(self) -> None:
        self._file = tempfile.TemporaryFile(prefix=".tubeloc-spool-")
        for r in self._rows:
            self._write(np.atleast_2d(r))
        self._rows = []

    def _write(self, block: np.ndarray) -> None:
        a = np.ascontiguousarray(block.astype(self.dtype, copy=False))
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        self._file.write(a.reshape(-1).view(np.uint8).data)

    def __len__(self) -> int:
        return self._n

    def result(self) -> np.ndarray | SpooledRows:
        if self._file is None:
            rows = [np.atleast_2d(r) for r in self._rows]
            if all(r.shape[0] == 1 for r in rows):
                return np.stack([r[0] for r in rows]).astype(self.dtype, copy=False)
            return np.concatenate(rows).astype(self.dtype, copy=False)
        self._file.flush()
        fd = os.dup(self._file.fileno())
        self._file.close()
        self._file = None
        assert self._dim is not None
        return SpooledRows(fd, self._n, self._dim, self.dtype.newbyteorder("<"))


class MappedRows(RowSource):
    """``fn(source[rows])`` on demand: a row-wise function (``(m, d) -> (m, dim)``) of another
    source, e.g. an embedding or a pooling of the stored descriptors."""

    def __init__(
        self, source: Any, fn: Callable[[np.ndarray], np.ndarray], dim: int, dtype: Any
    ) -> None:
        super().__init__(len(source), dim, dtype)
        self.source = source
        self.fn = fn
        # a cached block costs its rows of the source to fill: sized by the larger row
        src_bytes = int(np.dtype(source.dtype).itemsize * source.shape[1])
        self._block = max(1, CACHE_BLOCK_BYTES // max(1, self.row_bytes, src_bytes))

    def _apply(self, block: np.ndarray) -> np.ndarray:
        out = np.ascontiguousarray(self.fn(block), self.dtype)
        return out.reshape(block.shape[0], self.shape[1])

    def _runs(self, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
        total = int(np.sum(stops - starts))
        if total > BLOCK_ROWS:  # a long read (the whole map, materialized): BLOCK_ROWS at a time
            out = np.empty((total, self.shape[1]), self.dtype)
            at = 0
            for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
                for lo in range(a, b, BLOCK_ROWS):
                    hi = min(b, lo + BLOCK_ROWS)
                    out[at : at + hi - lo] = self._runs(np.array([lo]), np.array([hi]))
                    at += hi - lo
            return out
        src = self.source
        if is_lazy(src):  # straight from the source (its own cache would hold the rows twice)
            return self._apply(src._runs(starts, stops))
        idx = np.concatenate([np.arange(a, b) for a, b in zip(starts, stops, strict=True)])
        return self._apply(src[idx])

    def read_bytes(self, lo: int, hi: int) -> np.ndarray:
        a, b = lo // self.row_bytes, -(-hi // self.row_bytes)
        flat = self.rows(a, b).reshape(-1).view(np.uint8)
        return flat[lo - a * self.row_bytes : hi - a * self.row_bytes].copy()


# ---- one code path for arrays and row sources ------------------------------------------------
def is_lazy(data: Any) -> bool:
    """Whether ``data`` is a :class:`RowSource` (rows read on demand)."""
    return isinstance(data, RowSource)


def as_rows(data: Any) -> Any:
    """A C-contiguous array, or the row source as it is (never read whole)."""
    return data if is_lazy(data) else np.ascontiguousarray(data)


def materialize(data: Any) -> np.ndarray:
    """The whole array (reads every row of a row source)."""
    return np.asarray(data) if is_lazy(data) else np.ascontiguousarray(data)


def blocks(data: Any, rows: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """``(first row, block)`` pairs over an array or a row source (:data:`BLOCK_ROWS`)."""
    rows = rows or BLOCK_ROWS
    if is_lazy(data):
        yield from data.blocks(rows)
    else:
        for lo in range(0, len(data), rows):
            yield lo, data[lo : lo + rows]


def iter_bytes(data: Any, size: int) -> Iterator[np.ndarray]:
    """The array's bytes in C order, ``size`` at a time (a row source is never read whole)."""
    total = int(data.nbytes)
    if not is_lazy(data):
        flat = np.ascontiguousarray(data).reshape(-1).view(np.uint8) if data.size else None
        for lo in range(0, total, size):
            assert flat is not None
            yield flat[lo : lo + size]
        return
    for lo in range(0, total, size):
        yield data.read_bytes(lo, min(total, lo + size))


def distances(descriptor: Any, query: np.ndarray, data: Any) -> np.ndarray:
    """``descriptor.distances(query, data)``, block by block for a row source."""
    if not is_lazy(data):
        return descriptor.distances(query, data)
    parts = [descriptor.distances(query, block) for _lo, block in data.blocks()]
    return np.concatenate(parts) if parts else np.zeros(0)


def matmul_rows(data: Any, q: np.ndarray) -> np.ndarray:
    """``data @ q`` (``q`` a vector or ``(dim, k)``), block by block for a row source."""
    if not is_lazy(data):
        return data @ q
    return np.concatenate([block @ q for _lo, block in data.blocks()])


def column_mean(data: Any, convert: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``convert(data).mean(axis=0)`` in float32 with the same sum order (row after row), block
    by block for a row source: bit-identical to the eager mean."""
    if not is_lazy(data):
        return convert(data).mean(axis=0)
    acc: np.ndarray | None = None
    for _lo, block in data.blocks(max(1, BLOCK_ROWS // 8)):  # the float copy and its sum: small
        x = convert(block)
        acc = x.sum(axis=0) if acc is None else np.concatenate([acc[None], x]).sum(axis=0)
    assert acc is not None
    return np.true_divide(acc, np.intp(len(data)), out=acc, casting="unsafe")  # as numpy's mean
