"""Per-frame metadata CSV: ``frame,timestamp,lat,lon`` (optionally ``x,y`` metric positions).

UTF-8, with or without a byte-order mark. ``frame`` is the original frame index or the frame's file
name. Every column but ``frame`` is
optional; empty cells are NaN. Extra numeric columns are kept (``Frame.extra``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tubeloc.errors import DataError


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
    line = 1
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:  # a BOM (spreadsheets) is fine
            reader = csv.DictReader(fh)
            if not reader.fieldnames or "frame" not in [f.strip() for f in reader.fieldnames]:
                raise DataError(
                    f"{p}: expected a header with a 'frame' column (frame,timestamp,lat,lon)"
                )
            for line, row in enumerate(reader, start=2):
                index, values = _row(row, line, p, names)
                out[index] = values
    except UnicodeDecodeError as exc:
        raise DataError(
            f"{p}: not UTF-8 text (byte {exc.start}, after line {line}: {exc.reason})"
        ) from None
    except csv.Error as exc:
        raise DataError(f"{p}:{line + 1}: not a CSV row ({exc})") from None
    return out


def _row(
    row: dict[str | Any, str | Any], line: int, p: Path, names: Mapping[str, int] | None
) -> tuple[int, dict[str, float]]:
    cells = {k.strip(): (v or "").strip() for k, v in row.items() if isinstance(k, str)}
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
