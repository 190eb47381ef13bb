"""Per-frame metadata CSV: ``frame,timestamp,lat,lon`` (optionally ``x,y`` metric positions).

UTF-8, with or without a byte-order mark. ``frame`` is the original frame index or the frame's file
name. Every column but ``frame`` is
optional; empty cells are NaN. Extra numeric columns are kept (``Frame.extra``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from tubeloc.errors import DataError
from tubeloc.io.csvfile import csv_rows


def read_metadata(
    path: str | Path, names: Mapping[str, int] | None = None
) -> dict[int, dict[str, float]]:
    """Read a metadata CSV into ``{frame_index: {column: value}}``.

    Args:
        path: the CSV file (header row required).
        names: file name → frame index, to accept file names in the ``frame`` column.

    Raises:
        DataError: missing file, no ``frame`` column, unknown frame name, non-numeric value.
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"metadata file not found: {p}")
    out: dict[int, dict[str, float]] = {}
    rows = csv_rows(p)
    header = next((cells for _, cells in rows if cells), [])
    columns = [c.strip() for c in header]
    if "frame" not in columns:
        raise DataError(f"{p}: expected a header with a 'frame' column (frame,timestamp,lat,lon)")
    for line, cells in rows:
        if not cells:
            continue
        padded = cells + [""] * (len(columns) - len(cells))  # missing cells are empty (NaN)
        index, values = _row(dict(zip(columns, padded, strict=False)), line, p, names)
        out[index] = values
    return out


def _row(
    row: dict[str, str], line: int, p: Path, names: Mapping[str, int] | None
) -> tuple[int, dict[str, float]]:
    cells = {k: v.strip() for k, v in row.items()}
    key = cells.pop("frame")
    try:
        index = int(key)
    except ValueError:
        if names is None or Path(key).name not in names:
            raise DataError(f"{p}:{line}: frame {key!r} is not in the traversal") from None
        index = names[Path(key).name]
    values: dict[str, float] = {}
    for col, text in cells.items():
        if text == "":
            values[col] = math.nan
            continue
        try:
            values[col] = float(text)
        except ValueError:
            raise DataError(f"{p}:{line}: column {col!r} value {text!r} is not a number") from None
    return index, values
