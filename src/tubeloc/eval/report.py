"""The evaluation report: one self-contained HTML file.

Images are embedded as base64 ``data:`` URIs and the CSS is inline, so the file opens anywhere
(mail attachment, CI artefact, offline browser) with no external resource and no JavaScript.
Every piece of text that comes from data (method names, captions, config values) is escaped.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from tubeloc.errors import DataError
from tubeloc.fsutil import check_writable, write_text

_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG = b"\xff\xd8\xff"
_MISSING = "–"

_CSS = """
:root { --ink: #1f2328; --muted: #57606a; --line: #d0d7de; --band: #f6f8fa; --accent: #0b5cad; }
* { box-sizing: border-box; }
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       color: var(--ink); margin: 0 auto; padding: 24px 32px 48px; max-width: 1400px; }
h1 { font-size: 26px; margin: 0 0 4px; }
h2 { font-size: 19px; margin: 32px 0 10px; padding-bottom: 4px;
     border-bottom: 1px solid var(--line); }
.subtitle { color: var(--muted); margin: 0 0 16px; }
dl.info { display: grid; grid-template-columns: max-content auto; gap: 2px 18px; margin: 0; }
dl.info dt { color: var(--muted); }
dl.info dd { margin: 0; }
.table-wrap { overflow-x: auto; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; font-size: 14px; }
th, td { border: 1px solid var(--line); padding: 4px 9px; text-align: right; white-space: nowrap; }
thead th { background: var(--band); text-align: center; font-weight: 600; }
tbody th { text-align: left; font-weight: 600; }
tbody tr:nth-child(even) { background: #fbfcfd; }
td.best { font-weight: 700; color: var(--accent); }
.legend { color: var(--muted); font-size: 13.5px; max-width: 1000px; }
.legend ul { margin: 4px 0; padding-left: 20px; }
figure { margin: 18px 0 26px; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); }
figcaption { color: var(--muted); font-size: 14px; margin-top: 4px; }
pre { background: var(--band); border: 1px solid var(--line); padding: 10px 12px; overflow-x: auto;
      font-size: 12.5px; line-height: 1.4; }
details summary { cursor: pointer; margin: 6px 0; }
"""

_LEGEND = """
<div class="legend">
<p>Precision is the correct share of the answers kept. The recall conventions differ in what
they divide by (see <code>spec/eval.md</code>):</p>
<ul>
<li><b>(A)</b> R = tp / (tp + fn), fn = queries with a true match left unanswered (a wrong
answer is an fp only).</li>
<li><b>(B)</b> R = kept answers / all queries (the source's PR sweep); F1max and AUC (B) are the
source's table numbers. AUC (B) = mean precision over the recall levels 0.01…1.00, a level the
method cannot reach counting 0.</li>
<li><b>(C)</b> retrieval: R = tp / queries with a true match (VPR-Bench, VPR_Tutorial); AUC (C) =
step-wise area (average precision); R@100P = largest recall at precision exactly 1.</li>
</ul>
<p>P@R=1 is the precision with every answer kept (the same under all three). R@K: share of
queries with a true match whose top K candidates hold a correct reference. ± = tolerance in
frames. The best value of each column is highlighted; – = not available.</p>
</div>
"""

# (metric key, header) of the per-tolerance columns, in table order; higher is better
_TOL_COLUMNS: tuple[tuple[str, str], ...] = (
    ("precision_at_full_recall", "P@R=1"),
    ("f1_max", "F1max (B)"),
    ("auc", "AUC (B)"),
    ("recall_at_100_precision", "R@100P (C)"),
    ("recall_at_99_precision", "R@P0.99 (C)"),
    ("f1_max_retrieval", "F1max (C)"),
    ("auc_retrieval", "AUC (C)"),
)
_TIMING_KEYS = ("median", "extract", "match")


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _numeric_order(key: str) -> tuple[int, float, str]:
    """Sort ``"5" < "15" < "other"``: numbers by value, then anything else by text."""
    try:
        return (0, float(key), key)
    except ValueError:
        return (1, 0.0, key)


def _tolerance_keys(methods: Mapping[str, Mapping[str, Any]]) -> list[str]:
    keys: set[str] = set()
    for m in methods.values():
        for key, _ in _TOL_COLUMNS:
            entry = m.get(key)
            if isinstance(entry, Mapping):
                keys.update(str(k) for k in entry)
    return sorted(keys, key=_numeric_order)


def _k_keys(methods: Mapping[str, Mapping[str, Any]]) -> list[str]:
    keys: set[str] = set()
    for m in methods.values():
        if isinstance(m.get("recall_at_k"), Mapping):
            keys.update(str(k) for k in m["recall_at_k"])
    return sorted(keys or {"1", "5", "10"}, key=_numeric_order)


def _get(m: Mapping[str, Any], key: str, sub: str) -> float | None:
    entry = m.get(key)
    return _number(entry.get(sub)) if isinstance(entry, Mapping) else None


def _best(values: list[float | None], higher: bool) -> float | None:
    present = [v for v in values if v is not None]
    if len(present) < 2 or min(present) == max(present):
        return None  # nothing to single out
    return max(present) if higher else min(present)


def _metrics_table(methods: Mapping[str, Mapping[str, Any]]) -> str:
    tols = _tolerance_keys(methods)
    ks = _k_keys(methods)
    rk_tols = {m.get("recall_at_k_tolerance") for m in methods.values()} - {None}
    rk_label = "R@K (C)" + (f", ± {_esc(next(iter(rk_tols)))}" if len(rk_tols) == 1 else "")
    # columns: (header group, sub header, getter, digits, higher is better)
    columns: list[tuple[str, str, Any, int, bool]] = []
    for key, header in _TOL_COLUMNS:
        for t in tols:
            columns.append((header, f"± {t}", lambda m, k=key, t=t: _get(m, k, t), 3, True))
    for k in ks:
        columns.append((rk_label, f"@{k}", lambda m, k=k: _get(m, "recall_at_k", k), 3, True))
    for k in _TIMING_KEYS:
        columns.append(("ms / frame", k, lambda m, k=k: _get(m, "ms_per_frame", k), 2, False))

    groups: list[tuple[str, int]] = []
    for group, *_ in columns:
        if groups and groups[-1][0] == group:
            groups[-1] = (group, groups[-1][1] + 1)
        else:
            groups.append((group, 1))
    values = {name: [col[2](m) for col in columns] for name, m in methods.items()}
    best = [_best([values[name][i] for name in methods], col[4]) for i, col in enumerate(columns)]

    out = ['<div class="table-wrap"><table id="metrics">', "<thead>", "<tr>"]
    out.append('<th rowspan="2" scope="col">method</th>')
    out += [f'<th colspan="{n}" scope="colgroup">{_esc(g)}</th>' for g, n in groups]
    out += ["</tr>", "<tr>"]
    out += [f'<th scope="col">{_esc(col[1])}</th>' for col in columns]
    out += ["</tr>", "</thead>", "<tbody>"]
    for name in methods:
        cells = [f'<tr><th scope="row">{_esc(name)}</th>']
        for i, (v, col) in enumerate(zip(values[name], columns, strict=True)):
            text = _MISSING if v is None else f"{v:.{col[3]}f}"
            cls = ' class="best"' if v is not None and v == best[i] else ""
            cells.append(f"<td{cls}>{text}</td>")
        out.append("".join(cells) + "</tr>")
    out += ["</tbody>", "</table></div>"]
    return "\n".join(out)


def _info_list(items: Iterable[tuple[str, Any]]) -> str:
    rows = []
    for key, value in items:
        if isinstance(value, (Mapping, list, tuple)):
            value = json.dumps(value, ensure_ascii=False, default=str)
        rows.append(f"<dt>{_esc(key)}</dt><dd>{_esc(value)}</dd>")
    return '<dl class="info">' + "".join(rows) + "</dl>" if rows else "<p>–</p>"


def _image_uri(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"report image {path} cannot be read ({exc.strerror or exc})") from None
    if data.startswith(_PNG):
        mime = "image/png"
    elif data.startswith(_JPEG):
        mime = "image/jpeg"
    else:
        raise DataError(f"report image {path} is neither PNG nor JPEG")
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _pre(obj: Any) -> str:
    text = json.dumps(obj, indent=2, ensure_ascii=False, default=str, sort_keys=False)
    return f"<pre>{_esc(text)}</pre>"


def render_report(
    *,
    title: str,
    metrics: Mapping[str, Any],
    images: Mapping[str, str | Path],
    config: Mapping[str, Any],
    versions: Mapping[str, Any],
) -> str:
    """The report as an HTML string; see :func:`write_report`."""
    methods = metrics.get("methods")
    if not isinstance(methods, Mapping):
        raise ValueError("expected metrics with a 'methods' mapping (the metrics.json content)")
    dataset = metrics.get("dataset") or {}
    if not isinstance(dataset, Mapping):
        raise ValueError(f"expected metrics['dataset'] to be a mapping, got {type(dataset)}")
    info = list(dataset.items())
    info += [(k, metrics[k]) for k in ("n_query", "n_reference", "tolerances") if k in metrics]

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_esc(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{_esc(title)}</h1>",
        f'<p class="subtitle">{len(methods)} method(s) · tubeloc '
        f"{_esc(versions.get('tubeloc', '?'))}</p>",
        '<section id="dataset"><h2>Dataset</h2>',
        _info_list(info),
        "</section>",
        '<section id="results"><h2>Metrics</h2>',
        _metrics_table(methods),
        _LEGEND,
        "</section>",
    ]
    if images:
        parts.append('<section id="plots"><h2>Plots</h2>')
        for caption, path in images.items():
            uri = _image_uri(Path(path))
            parts.append(
                f'<figure><img src="{uri}" alt="{_esc(caption)}">'
                f"<figcaption>{_esc(caption)}</figcaption></figure>"
            )
        parts.append("</section>")
    parts.append('<section id="config"><h2>Configuration</h2>')
    for name, m in methods.items():
        if isinstance(m, Mapping) and m.get("config"):
            parts.append(f"<details><summary>{_esc(name)}</summary>{_pre(m['config'])}</details>")
    parts += ["<p>Resolved configuration of the run:</p>", _pre(config), "</section>"]
    version_lines = "\n".join(f"{k}: {v}" for k, v in versions.items())
    parts += [
        '<section id="versions"><h2>Versions</h2>',
        f"<pre>{_esc(version_lines)}</pre>",
        "</section>",
        "</body>",
        "</html>",
    ]
    return "\n".join(parts) + "\n"


def write_report(
    path: str | Path,
    *,
    title: str,
    metrics: Mapping[str, Any],
    images: Mapping[str, str | Path],
    config: Mapping[str, Any],
    versions: Mapping[str, Any],
    overwrite: bool = False,
) -> Path:
    """Write the self-contained HTML report of one evaluation.

    Args:
        path: HTML file to write (atomically).
        title: page title and heading.
        metrics: the ``metrics.json`` content: ``{"dataset": {...}, "n_query", "n_reference",
            "methods": {name: {<evaluate_method keys>, "ms_per_frame": {"median", "extract",
            "match"}, "config": {...}}}}``. Missing values show as "–".
        images: ``{caption: PNG or JPEG path}`` in display order, embedded as data URIs.
        config: the resolved run configuration (shown as JSON).
        versions: ``{"tubeloc": ..., "python": ..., "numpy": ..., "opencv": ...}``.
        overwrite: replace an existing file.

    Returns:
        ``path``.

    Raises:
        OutputExistsError: ``path`` exists and ``overwrite`` is false.
        DataError: an image is missing or not PNG/JPEG.
    """
    check_writable(path, overwrite)
    text = render_report(
        title=title, metrics=metrics, images=images, config=config, versions=versions
    )
    return write_text(path, text, overwrite=overwrite)
