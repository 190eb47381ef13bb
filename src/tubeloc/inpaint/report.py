"""The ``inpaint eval`` report: PNG grids (masked input / mask / each method / truth) + HTML.

One grid per mask kind (``grid_<kind>.png``): a row per sample, columns masked input (hole shown
magenta), mask (white = hole), each method's completed image, ground truth; ``report.html`` shows
the grids under the metric tables. No plotting library needed (OpenCV text on the header row).
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tubeloc.inpaint.metrics import METRIC_NAMES

__all__ = ["make_grid", "write_report"]

_HEADER = 22  # px of the column title row
_GAP = 4  # px between cells


def _to_u8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)


def make_grid(samples: Sequence[dict[str, Any]], methods: Sequence[str]) -> np.ndarray:
    """``uint8 (rows, cols, 3)`` RGB grid of ``samples`` (dicts: input, mask, outputs, truth)."""
    titles = ["input", "mask", *methods, "truth"]
    h, w = samples[0]["mask"].shape
    cols = len(titles)
    grid = np.full((_HEADER + len(samples) * (h + _GAP), cols * (w + _GAP), 3), 255, np.uint8)
    for c, title in enumerate(titles):
        cv2.putText(
            grid, title[:18], (c * (w + _GAP) + 4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1
        )
    for r, s in enumerate(samples):
        shown = s["input"].copy()
        shown[s["mask"]] = (1.0, 0.0, 1.0)
        cells = [shown, np.repeat(s["mask"][..., None], 3, 2).astype(np.float32)]
        cells += [s["outputs"][m] for m in methods]
        cells.append(s["truth"])
        top = _HEADER + r * (h + _GAP)
        for c, cell in enumerate(cells):
            left = c * (w + _GAP)
            grid[top : top + h, left : left + w] = _to_u8(cell)
    return grid


def write_report(
    out_dir: Path,
    results: dict[str, Any],
    samples: dict[str, list[dict[str, Any]]],
    methods: Sequence[str],
) -> Path:
    """Write ``grid_<kind>.png`` files and ``report.html`` into ``out_dir``; return its path."""
    parts = [
        "<!doctype html><meta charset='utf-8'><title>tubeloc inpaint eval</title>",
        "<style>body{font-family:sans-serif}td,th{padding:2px 8px;text-align:right}</style>",
        "<h1>Inpainting evaluation</h1>",
        f"<p>{html.escape(str(results.get('config', {})))}</p>",
    ]
    kinds = list(next(iter(results["methods"].values())))
    for metric in METRIC_NAMES:
        parts.append(f"<h2>{metric}</h2><table><tr><th>method</th>")
        parts += [f"<th>{html.escape(k)}</th>" for k in kinds]
        parts.append("</tr>")
        for name, table in results["methods"].items():
            cells = "".join(
                f"<td>{'–' if table[k][metric] is None else f'{table[k][metric]:.4g}'}</td>"
                for k in kinds
            )
            parts.append(f"<tr><th>{html.escape(name)}</th>{cells}</tr>")
        parts.append("</table>")
    parts.append("<h2>seconds per image</h2><ul>")
    for name, t in results.get("timing", {}).items():
        parts.append(f"<li>{html.escape(name)}: {t['seconds_per_image']:.4f}</li>")
    parts.append("</ul>")
    for kind, rows in samples.items():
        name = f"grid_{kind}.png"
        grid = make_grid(rows, methods)
        cv2.imwrite(str(out_dir / name), grid[:, :, ::-1])
        parts.append(f"<h2>{html.escape(kind)}</h2><img src='{html.escape(name)}'>")
    for note in results.get("notes", []):
        parts.append(f"<p><i>{html.escape(note)}</i></p>")
    path = out_dir / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
