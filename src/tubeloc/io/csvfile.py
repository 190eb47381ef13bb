"""CSV files from elsewhere: UTF-8 (a byte-order mark allowed), errors naming file and line."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

from tubeloc.errors import DataError


def csv_rows(path: Path) -> Iterator[tuple[int, list[str]]]:
    """``(line, cells)`` for every record of a CSV file, numbered from 1.

    A UTF-8 byte-order mark (as spreadsheet programs write it) is skipped.

    Raises:
        DataError: the file is not UTF-8 text or not CSV, naming the file and the line.
    """
    line = 0
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            for line, row in enumerate(csv.reader(fh), start=1):
                yield line, row
    except UnicodeDecodeError as exc:
        raise DataError(
            f"{path}: not UTF-8 text (byte {exc.start}, after line {line}: {exc.reason})"
        ) from None
    except csv.Error as exc:
        raise DataError(f"{path}:{line + 1}: not a CSV row ({exc})") from None
