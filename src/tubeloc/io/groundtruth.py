"""Ground truth: for every query frame, the reference frames that show the same place.

One representation for every kind: :class:`GroundTruth` holds, per query, the sorted *accepted*
reference frame indices (empty = the query has no true match). A reported reference ``r`` for
query ``q`` is correct at tolerance ``tol`` when some accepted ``a`` has ``|r - a| <= tol``
(``eval.md``): tolerance 0 accepts exactly the listed frames, and a tolerance widens every
accepted frame into a band. Indices are original frame indices of the traversals (the position in
the natural-sorted image folder, or the frame number in a video).

Readers (all validate sizes against the traversals and fail with a one-line :class:`DataError`):

* :func:`synchronized` — same index in both traversals (Nordland, GardensPoint).
* :func:`read_pairs_csv` — ``query,reference[,tolerance]`` rows (OpenSeqSLAM2 style); several rows
  per query accumulate, a row's tolerance widens its reference into ``[r - t, r + t]``, an empty or
  ``-1`` reference marks "no true match", queries without a row have no true match. Values may be
  file names when ``names`` maps them to indices (RTAB-Map's ``gt_pairs.csv``).
* :func:`read_vprbench` — VPR-Bench ``ground_truth.json``/``.npy``: per query a list of accepted
  references, as ``[query, [refs]]`` pairs or ``{"query": q, "refs": [...]}`` objects.
* :func:`read_matrix` — VPR_Tutorial-style GThard/GTsoft boolean ``.npy`` matrices (``(n_ref,
  n_query)``, transposed automatically when only the other orientation fits) or a binary image
  (``row = query``; RTAB-Map's ``samples_GT.bmp``).
* :func:`from_positions` — references within ``radius`` metres of the query position (lat/lon in
  degrees, or metric easting/northing).
* :func:`no_match` — a query traversal that the reference route does not cover.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.io.csvfile import csv_rows
from tubeloc.safeload import load_npy

log = logging.getLogger(__name__)


@dataclass
class GroundTruth:
    """Accepted reference frames per query (CSR layout: ``values[offsets[q]:offsets[q+1]]``).

    Attributes:
        offsets: ``(n_query + 1,) int64``.
        values: ``(nnz,) int64`` accepted reference frame indices, sorted within each query.
        n_reference: number of frames of the reference traversal.
        kind: reader that produced it (``"synchronized"``, ``"csv"``, ...).
        source: file it came from, if any.
    """

    offsets: np.ndarray
    values: np.ndarray
    n_reference: int
    kind: str = "custom"
    source: str = ""

    def __post_init__(self) -> None:
        self.offsets = np.asarray(self.offsets, np.int64)
        self.values = np.asarray(self.values, np.int64)
        if self.offsets.ndim != 1 or self.offsets.size < 1 or self.offsets[0] != 0:
            raise ValueError("offsets must start at 0")
        if self.offsets[-1] != self.values.size or np.any(np.diff(self.offsets) < 0):
            raise ValueError("offsets do not match values")

    # ---- construction ---------------------------------------------------------------------
    @classmethod
    def from_lists(
        cls,
        accepted: Sequence[Sequence[int] | np.ndarray],
        n_reference: int,
        kind: str = "custom",
        source: str = "",
    ) -> GroundTruth:
        """From one list of accepted reference indices per query (duplicates are removed)."""
        rows = [np.unique(np.asarray(a, np.int64)) for a in accepted]
        for q, r in enumerate(rows):
            if r.size and (r[0] < 0 or r[-1] >= n_reference):
                raise DataError(
                    f"ground truth{' ' + source if source else ''}: query {q} lists reference "
                    f"{int(r[0] if r[0] < 0 else r[-1])}, outside 0..{n_reference - 1}"
                )
        offsets = np.zeros(len(rows) + 1, np.int64)
        offsets[1:] = np.cumsum([r.size for r in rows])
        values = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        return cls(offsets, values, n_reference, kind, source)

    @classmethod
    def from_matrix(cls, matrix: np.ndarray, kind: str = "matrix", source: str = "") -> GroundTruth:
        """From a boolean ``(n_query, n_ref)`` matrix (True = same place)."""
        m = np.asarray(matrix).astype(bool)
        q, r = np.nonzero(m)  # row-major: sorted by query, then reference
        offsets = np.zeros(m.shape[0] + 1, np.int64)
        np.add.at(offsets, q + 1, 1)
        return cls(np.cumsum(offsets), r.astype(np.int64), m.shape[1], kind, source)

    # ---- queries --------------------------------------------------------------------------
    @property
    def n_query(self) -> int:
        return self.offsets.size - 1

    def __len__(self) -> int:
        return self.n_query

    def accepted(self, query: int) -> np.ndarray:
        return self.values[self.offsets[query] : self.offsets[query + 1]]

    @property
    def has_match(self) -> np.ndarray:
        """``(n_query,) bool``: the query has at least one true reference."""
        return np.diff(self.offsets) > 0

    def nearest(self, reported: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest accepted reference to each reported one, vectorized over queries.

        Args:
            reported: ``(n_query,) int`` reported reference per query (``-1`` = none).

        Returns:
            ``(nearest, deviation)``: ``(n_query,) int64`` nearest accepted reference (``-1`` when
            the query has none) and ``(n_query,) float64`` ``|reported - nearest|`` (``inf`` when
            the query has no true match or no answer).
        """
        rep = np.asarray(reported, np.int64).reshape(-1)
        if rep.size != self.n_query:
            raise ValueError(f"expected {self.n_query} reported references, got {rep.size}")
        return self._nearest_flat(np.arange(self.n_query), rep)

    def _nearest_flat(self, queries: np.ndarray, rep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nearest = np.full(rep.shape, -1, np.int64)
        dev = np.full(rep.shape, np.inf)
        counts = np.diff(self.offsets)
        ok = (counts[queries] > 0) & (rep >= 0)
        if not ok.any() or self.values.size == 0:
            return nearest, dev
        # Shift each query's values into its own band so one global searchsorted serves all.
        span = int(max(self.n_reference, int(rep.max()) + 1, int(self.values.max()) + 1)) * 4 + 4
        qid = np.repeat(np.arange(self.n_query, dtype=np.int64), counts)
        keyed = self.values + qid * span
        qs, rs = queries[ok], rep[ok]
        target = rs + qs * span
        pos = np.searchsorted(keyed, target)
        lo = np.maximum(pos - 1, self.offsets[qs])
        hi = np.minimum(pos, self.offsets[qs + 1] - 1)
        cand_lo, cand_hi = self.values[lo], self.values[hi]
        d_lo, d_hi = np.abs(rs - cand_lo), np.abs(rs - cand_hi)
        pick_hi = d_hi < d_lo
        nearest[ok] = np.where(pick_hi, cand_hi, cand_lo)
        dev[ok] = np.where(pick_hi, d_hi, d_lo)
        return nearest, dev

    def is_correct(self, reported: np.ndarray, tolerance: int) -> np.ndarray:
        """``(n_query,) bool``: the reported reference lies within ``tolerance`` of an accepted."""
        return self.nearest(reported)[1] <= tolerance

    def candidates_correct(self, candidates: np.ndarray, tolerance: int) -> np.ndarray:
        """``(n_query, K) bool`` for ranked candidates (``-1`` pads are never correct)."""
        c = np.asarray(candidates, np.int64)
        if c.ndim != 2 or c.shape[0] != self.n_query:
            raise ValueError(f"expected candidates of shape ({self.n_query}, K), got {c.shape}")
        k = c.shape[1]
        queries = np.repeat(np.arange(self.n_query), k)
        _, dev = self._nearest_flat(queries, c.reshape(-1))
        return (dev <= tolerance).reshape(c.shape)

    def representative(self) -> np.ndarray:
        """``(n_query,) int64`` one accepted reference per query (the middle one; ``-1`` if none),
        used to draw the ground-truth line of match plots."""
        counts = np.diff(self.offsets)
        out = np.full(self.n_query, -1, np.int64)
        has = counts > 0
        mid = self.offsets[:-1][has] + (counts[has] - 1) // 2
        out[has] = self.values[mid]
        return out

    def to_matrix(self) -> np.ndarray:
        """Dense ``(n_query, n_ref) bool`` (for small sets and plots)."""
        m = np.zeros((self.n_query, self.n_reference), bool)
        qid = np.repeat(np.arange(self.n_query), np.diff(self.offsets))
        m[qid, self.values] = True
        return m

    def select_queries(self, source_queries: np.ndarray) -> GroundTruth:
        """Ground truth of a new query sequence whose frame ``j`` is old query ``source_queries[j]``
        (the resampler drops and repeats frames)."""
        src = np.asarray(source_queries, np.int64)
        if src.size and (src.min() < 0 or src.max() >= self.n_query):
            raise ValueError("source query index out of range")
        return GroundTruth.from_lists(
            [self.accepted(int(q)) for q in src], self.n_reference, self.kind, self.source
        )

    def check_sizes(self, n_query: int, n_reference: int, what: str = "ground truth") -> None:
        """:class:`DataError` unless the ground truth covers exactly these traversal lengths."""
        name = f"{what} {self.source}".strip()
        if self.n_query != n_query:
            raise DataError(
                f"{name} has {self.n_query} queries but the query traversal has {n_query} frames"
            )
        if self.n_reference != n_reference:
            raise DataError(
                f"{name} is for {self.n_reference} references but the reference traversal has "
                f"{n_reference} frames"
            )
        if self.values.size and self.values.max() >= n_reference:
            raise DataError(f"{name} lists reference {int(self.values.max())} >= {n_reference}")

    def to_json(self) -> list[dict[str, Any]]:
        return [{"query": q, "refs": self.accepted(q).tolist()} for q in range(self.n_query)]


# ---- readers --------------------------------------------------------------------------------


def synchronized(n_query: int, n_reference: int, offset: int = 0) -> GroundTruth:
    """Query ``q`` is reference ``q + offset`` (no true match where that falls outside)."""
    q = np.arange(n_query, dtype=np.int64) + offset
    ok = (q >= 0) & (q < n_reference)
    offsets = np.zeros(n_query + 1, np.int64)
    offsets[1:] = np.cumsum(ok)
    return GroundTruth(offsets, q[ok], n_reference, "synchronized")


def no_match(n_query: int, n_reference: int) -> GroundTruth:
    """No query has a true match (a route the map does not cover)."""
    return GroundTruth(np.zeros(n_query + 1, np.int64), np.zeros(0, np.int64), n_reference, "none")


def _missing(path: Path) -> DataError:
    return DataError(f"ground truth file not found: {path}")


def _to_index(value: str, names: Mapping[str, int] | None, path: Path, line: int) -> int:
    text = value.strip()
    if text == "":
        return -1
    try:
        return int(text)
    except ValueError:
        pass
    if names is not None:
        key = Path(text).name
        if key in names:
            return names[key]
        raise DataError(f"{path}:{line}: frame {text!r} is not in the traversal")
    raise DataError(f"{path}:{line}: expected a frame index, got {text!r}")


def _tolerance(text: str, path: Path, line: int) -> int:
    try:
        value = float(text)
    except ValueError:
        raise DataError(f"{path}:{line}: tolerance {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise DataError(f"{path}:{line}: tolerance {text!r} must be a finite number >= 0 frames")
    return int(min(value, 2**62))


def read_pairs_csv(
    path: str | Path,
    n_query: int,
    n_reference: int,
    query_names: Mapping[str, int] | None = None,
    reference_names: Mapping[str, int] | None = None,
) -> GroundTruth:
    """Read ``query,reference[,tolerance]`` rows; see the module docstring for the rules.

    UTF-8 text, with or without a byte-order mark (as spreadsheet programs write it).
    """
    p = Path(path)
    if not p.is_file():
        raise _missing(p)
    accepted: list[list[tuple[int, int]]] = [[] for _ in range(n_query)]  # (lo, hi) per row
    for line, row in csv_rows(p):
        _pairs_row(row, line, p, accepted, n_query, n_reference, query_names, reference_names)
    return GroundTruth.from_lists([_union(a) for a in accepted], n_reference, "csv", str(p))


def _union(intervals: list[tuple[int, int]]) -> np.ndarray:
    """The frames of a query's ``[lo, hi]`` rows: overlapping rows are merged first, so memory
    follows the accepted frames, not rows x tolerance."""
    merged: list[list[int]] = []
    for lo, hi in sorted(intervals):
        if merged and lo <= merged[-1][1] + 1:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    if not merged:
        return np.zeros(0, np.int64)
    return np.concatenate([np.arange(lo, hi + 1, dtype=np.int64) for lo, hi in merged])


def _pairs_row(
    row: list[str],
    line: int,
    p: Path,
    accepted: list[list[tuple[int, int]]],
    n_query: int,
    n_reference: int,
    query_names: Mapping[str, int] | None,
    reference_names: Mapping[str, int] | None,
) -> None:
    if not row or row[0].strip().startswith("#"):
        return
    if line == 1 and row[0].strip().lower() in {"query", "query_file", "q", "query_index"}:
        return
    if len(row) < 2:
        raise DataError(f"{p}:{line}: expected query,reference[,tolerance]")
    q = _to_index(row[0], query_names, p, line)
    r = _to_index(row[1], reference_names, p, line)
    tol = _tolerance(row[2], p, line) if len(row) > 2 and row[2].strip() else 0
    if not 0 <= q < n_query:
        raise DataError(f"{p}:{line}: query {q} outside the query traversal (0..{n_query - 1})")
    if r < 0:
        return
    if r >= n_reference:
        raise DataError(
            f"{p}:{line}: reference {r} outside the reference traversal (0..{n_reference - 1})"
        )
    accepted[q].append((max(0, r - tol), min(n_reference - 1, r + tol)))


def _frame_number(value: Any, path: Path, where: str) -> int:
    """An integer frame number of a JSON/.npy list (an integral finite float is accepted)."""
    if isinstance(value, (bool, np.bool_)):
        raise DataError(f"{path}: {where}: expected a frame index, got {value!r}")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and value == int(value):
        return int(value)
    raise DataError(f"{path}: {where}: expected a frame index, got {value!r}"[:300])


def _parse_vprbench(obj: Any, path: Path) -> dict[int, list[int]]:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "iuf" or obj.ndim == 0:
            raise DataError(
                f"{path}: not a VPR-Bench ground truth ([query, [refs]] pairs): an array of "
                f"dtype {obj.dtype} and shape {obj.shape}"
            )
    elif not isinstance(obj, (list, tuple)):
        raise DataError(
            f"{path}: not a VPR-Bench ground truth ([query, [refs]] pairs): a JSON "
            f"{type(obj).__name__}"
        )
    out: dict[int, list[int]] = {}
    for i, item in enumerate(obj):
        where = f"item {i}"
        if isinstance(item, Mapping):
            if "query" not in item:
                raise DataError(f"{path}: {where}: no 'query' key")
            q, refs = item["query"], item.get("refs", item.get("references", []))
        elif isinstance(item, (list, tuple, np.ndarray)) and len(item) >= 2:
            q, refs = item[0], item[1]
        else:
            raise DataError(f'{path}: {where}: expected [query, [refs]] or {{"query": ...}}')
        query = _frame_number(q, path, f"{where}: query")
        if refs is None:
            refs = []
        if isinstance(refs, np.ndarray):
            refs = refs.reshape(-1).tolist() if refs.ndim <= 1 else refs
        if isinstance(refs, (list, tuple)):
            values = [_frame_number(r, path, f"{where} (query {query}): reference") for r in refs]
        else:
            values = [_frame_number(refs, path, f"{where} (query {query}): reference")]
        if query in out:
            raise DataError(f"{path}: {where}: query {query} is listed twice")
        out[query] = values
    return out


def read_vprbench(path: str | Path, n_query: int, n_reference: int) -> GroundTruth:
    """Read VPR-Bench ``ground_truth.json`` / ``.npy`` (query → list of accepted references).

    Every query of the traversal appears once (``0..n_query - 1``); accepted references outside
    the reference traversal are dropped with a warning (VPR-Bench's own lists run past the end).
    """
    p = Path(path)
    if not p.is_file():
        raise _missing(p)
    if p.suffix.lower() == ".npy":
        obj: Any = load_npy(p, "ground truth")
    else:
        try:
            obj = json.loads(p.read_text(encoding="utf-8-sig"))
        except UnicodeDecodeError as exc:
            raise DataError(f"{p}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
        except ValueError as exc:  # JSONDecodeError names line and column
            raise DataError(f"{p}: not valid JSON ({exc})") from None
        except RecursionError:
            raise DataError(f"{p}: JSON nested too deeply") from None
        except OSError as exc:
            raise DataError(f"{p}: cannot read ground truth ({exc.strerror})") from None
    table = _parse_vprbench(obj, p)
    outside = [q for q in table if not 0 <= q < n_query]
    if outside:
        raise DataError(f"{p}: query {outside[0]} outside the query traversal (0..{n_query - 1})")
    # VPR-Bench's own tolerance lists run past the last frame (GardensPoint lists reference 200
    # of 0..199): drop such entries with a warning instead of refusing the file.
    dropped = 0
    for q, refs in table.items():
        keep = [r for r in refs if 0 <= r < n_reference]
        dropped += len(refs) - len(keep)
        table[q] = keep
    if dropped:
        log.warning("%s: dropped %d accepted references outside 0..%d", p, dropped, n_reference - 1)
    if len(table) != n_query:
        raise DataError(
            f"ground truth {p} has {len(table)} queries but the query traversal has "
            f"{n_query} frames"
        )
    return GroundTruth.from_lists(
        [table.get(q, []) for q in range(n_query)], n_reference, "vprbench", str(p)
    )


def read_matrix(
    path: str | Path, n_query: int, n_reference: int, orientation: str = "auto"
) -> GroundTruth:
    """Read a boolean ground-truth matrix (``.npy`` GThard/GTsoft, or a binary image).

    Args:
        orientation: ``"ref_query"`` (VPR_Tutorial: ``(n_ref, n_query)``), ``"query_ref"``
            (rows = queries, like RTAB-Map's ``samples_GT.bmp``), or ``"auto"``: images are
            ``query_ref``; ``.npy`` files are ``ref_query`` unless only the transpose fits.
    """
    p = Path(path)
    if not p.is_file():
        raise _missing(p)
    fits = {(n_reference, n_query), (n_query, n_reference)}
    if p.suffix.lower() == ".npy":
        m = load_npy(p, "ground-truth matrix", mmap=True)  # the shape is checked before reading
        default = "ref_query"
        if m.dtype.kind not in "biuf":
            raise DataError(f"{p}: a ground-truth matrix must be boolean or numeric, not {m.dtype}")
        if m.ndim == 2 and m.shape in fits:
            m = np.array(m)
            if m.dtype.kind == "f" and not np.isfinite(m).all():
                raise DataError(
                    f"{p}: ground-truth matrix holds {int(np.isnan(m).sum())} NaN and "
                    f"{int(np.isinf(m).sum())} infinite values (expected 0/1 or booleans)"
                )
    else:
        import cv2

        from tubeloc import imagefile

        try:
            data = p.read_bytes()
            head = imagefile.header(data)
            if head is not None and (head.height, head.width) not in fits:
                raise DataError(
                    f"ground truth {p} is {head.height} x {head.width} but the traversals have "
                    f"{n_query} queries and {n_reference} references"
                )
            m = imagefile.decode(data, cv2.IMREAD_GRAYSCALE)
        except imagefile.ImageFault as exc:
            raise DataError(f"{p}: cannot read ground-truth image: {exc}") from None
        except OSError as exc:
            raise DataError(f"{p}: cannot read ground-truth image ({exc.strerror})") from None
        default = "query_ref"
    if m.ndim != 2:
        raise DataError(f"{p}: expected a 2-D matrix, got shape {m.shape}")
    if m.shape not in fits:
        raise DataError(
            f"ground truth {p} is {m.shape[0]} x {m.shape[1]} but the traversals have "
            f"{n_query} queries and {n_reference} references"
        )
    mat = m > (m.max() / 2 if m.dtype != bool and m.size and m.max() > 1 else 0)
    want_rq, want_qr = (n_reference, n_query), (n_query, n_reference)
    if orientation == "auto":
        orientation = default
        if mat.shape != (want_rq if default == "ref_query" else want_qr):
            if mat.shape == (want_qr if default == "ref_query" else want_rq):
                orientation = "query_ref" if default == "ref_query" else "ref_query"
    if orientation not in ("ref_query", "query_ref"):
        raise ConfigError(
            f"ground truth {p}: orientation must be ref_query, query_ref or auto, "
            f"got {orientation!r}"
        )
    if orientation == "ref_query":
        mat = mat.T
    if mat.shape != want_qr:
        raise DataError(
            f"ground truth {p} is {m.shape[0]} x {m.shape[1]} but the traversals have "
            f"{n_query} queries and {n_reference} references"
        )
    gt = GroundTruth.from_matrix(mat, "matrix", str(p))
    return gt


def _metric_xy(lat: np.ndarray, lon: np.ndarray, lat0: float) -> np.ndarray:
    """Local equirectangular projection in metres (good to <0.1 % over a few km)."""
    r_earth = 6_371_008.8
    x = np.radians(lon) * r_earth * np.cos(np.radians(lat0))
    y = np.radians(lat) * r_earth
    return np.stack([x, y], axis=1)


def from_positions(
    reference_xy: np.ndarray, query_xy: np.ndarray, radius: float, geographic: bool = True
) -> GroundTruth:
    """References within ``radius`` metres of each query.

    Args:
        reference_xy: ``(n_ref, 2)`` lat/lon degrees (``geographic``) or easting/northing metres.
        query_xy: ``(n_query, 2)`` same units; rows with NaN have no true match.
        radius: metres.
    """
    from scipy.spatial import cKDTree

    ref = np.asarray(reference_xy, np.float64)
    qry = np.asarray(query_xy, np.float64)
    if ref.ndim != 2 or ref.shape[1] != 2 or qry.ndim != 2 or qry.shape[1] != 2:
        raise ValueError("positions must be (n, 2) arrays")
    if radius <= 0:
        raise ValueError(f"radius must be > 0 metres, got {radius}")
    if geographic:
        finite = np.concatenate([ref[:, 0], qry[:, 0]])
        finite = finite[np.isfinite(finite)]
        lat0 = float(np.median(finite)) if finite.size else 0.0
        ref = _metric_xy(ref[:, 0], ref[:, 1], lat0)
        qry = _metric_xy(qry[:, 0], qry[:, 1], lat0)
    ref_ok = np.all(np.isfinite(ref), axis=1)
    ref_idx = np.nonzero(ref_ok)[0]
    tree = cKDTree(ref[ref_ok]) if ref_idx.size else None
    accepted: list[np.ndarray] = []
    for q in qry:
        if tree is None or not np.all(np.isfinite(q)):
            accepted.append(np.zeros(0, np.int64))
            continue
        accepted.append(ref_idx[np.asarray(tree.query_ball_point(q, radius), np.int64)])
    return GroundTruth.from_lists(accepted, len(ref), "positions")


@dataclass(frozen=True)
class GroundTruthFormat:
    """A ground-truth file format: its reader and how ``kind="auto"`` recognizes it."""

    kind: str  # the name of --gt-kind / a manifest's gt_kind
    read: Callable[..., GroundTruth]  # read(path, n_query, n_reference, **options)
    extensions: tuple[str, ...]  # file extensions it claims under "auto" (lower case)
    options: tuple[str, ...] = ()  # keyword options of ``read`` that callers may supply


# Every file format, in the order --gt-kind lists them. A new format: its reader above and one
# entry here (``.npy`` is claimed by content, below: a 2-D array is a matrix, else a list).
FORMATS: dict[str, GroundTruthFormat] = {
    f.kind: f
    for f in (
        GroundTruthFormat(
            "csv", read_pairs_csv, (".csv", ".txt"), ("query_names", "reference_names")
        ),
        GroundTruthFormat("vprbench", read_vprbench, (".json",)),
        GroundTruthFormat(
            "matrix", read_matrix, (".bmp", ".png", ".pgm", ".tif", ".tiff"), ("orientation",)
        ),
    )
}


def _auto_kind(p: Path) -> str:
    ext = p.suffix.lower()
    for f in FORMATS.values():
        if ext in f.extensions:
            return f.kind
    if ext == ".npy":
        try:
            arr = load_npy(p, "ground truth", mmap=True)
            return "matrix" if arr.ndim == 2 and arr.dtype != object else "vprbench"
        except DataError:
            return "vprbench"  # read_vprbench names the reason (object arrays are refused)
    raise DataError(f"{p}: cannot tell the ground-truth kind from the extension {ext!r}")


def read_ground_truth(
    path: str | Path, n_query: int, n_reference: int, kind: str = "auto", **options: Any
) -> GroundTruth:
    """Read a ground-truth file, choosing the reader by ``kind`` or by the file's extension.

    ``kind``: ``auto`` or a key of :data:`FORMATS` (``csv`` | ``vprbench`` | ``matrix``). For
    ``.npy`` under ``auto``, a 2-D boolean/numeric array is a matrix and anything else a
    VPR-Bench list. ``options`` are passed to the reader that takes them (``query_names`` /
    ``reference_names`` to ``csv``, ``orientation`` to ``matrix``) and ignored by the others.
    """
    p = Path(path)
    if not p.is_file():
        raise _missing(p)
    if kind != "auto" and kind not in FORMATS:
        raise ConfigError(f"unknown ground-truth kind {kind!r} (valid: auto, {', '.join(FORMATS)})")
    fmt = FORMATS[_auto_kind(p) if kind == "auto" else kind]
    taken = {k: v for k, v in options.items() if k in fmt.options}
    return fmt.read(p, n_query, n_reference, **taken)
