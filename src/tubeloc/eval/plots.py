"""The plots of an evaluation (``spec/eval.md`` "plots people expect"), one PNG each.

Every function draws on its own :class:`matplotlib.figure.Figure` with an Agg canvas (never
``pyplot``, so no backend is selected and no global figure state is kept), styles it inside a
``matplotlib.rc_context`` (restored on return), writes the PNG atomically through
:mod:`tubeloc.fsutil` and returns its path. An existing file is replaced only with
``overwrite=True``.

Colours: the ``i``-th method of a ``{name: ...}`` dict gets ``METHOD_COLORS[i]`` (Okabe-Ito,
colour-blind safe), so passing the methods in the same order to every function keeps each
method's colour the same on every chart.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from tubeloc.eval.metrics import PRCurve, deviations
from tubeloc.fsutil import atomic_path, check_writable
from tubeloc.io.groundtruth import GroundTruth

log = logging.getLogger(__name__)

#: Method colours in method order (Okabe-Ito palette, then grey; cycles after eight methods).
METHOD_COLORS: tuple[str, ...] = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#CC79A7",
    "#56B4E9",
    "#D55E00",
    "#B8A200",
    "#7F7F7F",
)
CORRECT_COLOR = "#1A9850"  # frames and labels of correct example pairs
WRONG_COLOR = "#D73027"  # ... and of wrong ones
WRONG_MARKER_COLOR = "#222222"  # wrong matches on match plots: black crosses on any method colour
GT_COLOR = "#9E9E9E"
GT_OVERLAY_COLOR = "#E7298A"  # ground truth over the matrix image: visible on viridis

_STYLE: dict[str, Any] = {
    "font.size": 10.5,
    "axes.titlesize": 11.5,
    "axes.titleweight": "bold",
    "axes.labelsize": 10.5,
    "legend.fontsize": 9,
    "legend.framealpha": 0.9,
    "xtick.labelsize": 9.5,
    "ytick.labelsize": 9.5,
    "axes.grid": True,
    "grid.alpha": 0.25,
    "grid.linewidth": 0.6,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "figure.titlesize": 13,
    "figure.titleweight": "bold",
    "savefig.facecolor": "white",
    "figure.facecolor": "white",
}
_DPI = 110

_CONVENTION_LABELS = {
    "A": "(A) R = tp / (tp + unanswered with a true match)",
    "B": "(B) R = kept answers / queries",
    "C": "(C) retrieval: R = tp / queries with a true match",
}


def method_colors(names: Sequence[str]) -> dict[str, str]:
    """``{name: colour}`` in the given order (the palette cycles after eight methods)."""
    return {n: METHOD_COLORS[i % len(METHOD_COLORS)] for i, n in enumerate(names)}


@contextlib.contextmanager
def _figure(path: str | Path, figsize: tuple[float, float], overwrite: bool) -> Iterator[Figure]:
    """A styled figure with an Agg canvas, saved atomically as PNG when the block exits."""
    check_writable(path, overwrite)  # fail before drawing, not after
    with matplotlib.rc_context(_STYLE):  # type: ignore[arg-type]
        fig = Figure(figsize=figsize, dpi=_DPI, layout="constrained")
        FigureCanvasAgg(fig)
        yield fig
        with atomic_path(path, overwrite) as tmp:
            fig.savefig(tmp, format="png", dpi=_DPI)


def _check_methods(by_method: Mapping[str, Any], what: str) -> None:
    if not by_method:
        raise ValueError(f"expected at least one method's {what}, got none")


# ---- ground-truth band ----------------------------------------------------------------------


def _gt_layers(gt: GroundTruth, tolerance: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The accepted references widened by ``tolerance``, as ``(lo, hi)`` per query and layer.

    Accepted references whose bands touch merge into one interval; a query's ``j``-th interval
    goes to layer ``j`` (most ground truths have one layer, a route with a revisit two). Queries
    without a ``j``-th interval are NaN in that layer.
    """
    counts = np.diff(gt.offsets)
    qid = np.repeat(np.arange(gt.n_query), counts)
    vals = gt.values
    if vals.size == 0:
        return []
    new = np.ones(vals.size, bool)
    new[1:] = (qid[1:] != qid[:-1]) | (np.diff(vals) > 2 * tolerance + 1)
    start = np.nonzero(new)[0]
    end = np.append(start[1:], vals.size) - 1
    iq = qid[start]
    # rank of each interval within its query = its layer
    first_of_query = np.nonzero(np.append(True, iq[1:] != iq[:-1]))[0]
    layer = np.arange(start.size) - np.repeat(
        first_of_query, np.diff(np.append(first_of_query, start.size))
    )
    top = gt.n_reference - 0.5
    out = []
    for j in range(int(layer.max()) + 1):
        sel = layer == j
        lo = np.full(gt.n_query, np.nan)
        hi = np.full(gt.n_query, np.nan)
        lo[iq[sel]] = np.maximum(vals[start[sel]] - tolerance - 0.5, -0.5)
        hi[iq[sel]] = np.minimum(vals[end[sel]] + tolerance + 0.5, top)
        out.append((lo, hi))
    return out


def _draw_gt(ax: Any, gt: GroundTruth, tolerance: int, label: str, line_color: str) -> None:
    x = np.arange(gt.n_query)
    for j, (lo, hi) in enumerate(_gt_layers(gt, tolerance)):
        ax.fill_between(
            x,
            lo,
            hi,
            step="mid",
            color=GT_COLOR,
            alpha=0.35,
            linewidth=0,
            label=label if j == 0 else None,
        )
        # the band is sub-pixel on long routes at tolerance 0: a centre line keeps it visible
        ax.plot(x, (lo + hi) / 2, drawstyle="steps-mid", color=line_color, linewidth=0.8, alpha=0.9)


def _marker_size(n: int) -> float:
    return float(np.clip(3000.0 / max(n, 1), 1.5, 28.0))


# ---- plots ----------------------------------------------------------------------------------


def match_plot(
    path: str | Path,
    reported_by_method: Mapping[str, np.ndarray],
    gt: GroundTruth,
    tolerance: int,
    *,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Query index vs. matched reference index, one panel per method, over the ground truth.

    Args:
        path: PNG to write.
        reported_by_method: ``{method: (n_query,) int}`` reported reference, ``-1`` = none.
        gt: ground truth, drawn as a grey band of the accepted references ``± tolerance``.
        tolerance: frames; correct matches are dots in the method's colour, wrong ones black
            crosses; unanswered queries are not drawn (their count is in the panel title).
        title: figure title (default names the tolerance).
        overwrite: replace an existing file.

    Returns:
        ``path``.
    """
    _check_methods(reported_by_method, "reported references")
    devs = {name: deviations(rep, gt) for name, rep in reported_by_method.items()}
    colors = method_colors(list(reported_by_method))
    n = len(devs)
    ncols = 1 if n == 1 else (2 if n <= 4 else 3)
    nrows = math.ceil(n / ncols)
    size = _marker_size(gt.n_query)
    with _figure(path, (6.8 if n == 1 else 5.4 * ncols, 4.6 * nrows), overwrite) as fig:
        axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
        for ax, (name, dev) in zip(axes.flat, devs.items(), strict=False):
            rep = np.asarray(reported_by_method[name], np.int64)
            answered = ~np.isnan(dev)
            good = answered & (dev <= tolerance)
            bad = answered & ~good
            _draw_gt(ax, gt, tolerance, f"ground truth ± {tolerance}", GT_COLOR)
            q = np.arange(gt.n_query)
            ax.scatter(
                q[good],
                rep[good],
                s=size,
                color=colors[name],
                marker="o",
                linewidths=0,
                label=f"correct ({int(good.sum())})",
                zorder=3,
            )
            ax.scatter(
                q[bad],
                rep[bad],
                s=size * 1.3,
                color=WRONG_MARKER_COLOR,
                marker="x",
                linewidths=0.8,
                label=f"wrong ({int(bad.sum())})",
                zorder=4,
            )
            precision = good.sum() / answered.sum() if answered.any() else 0.0
            ax.set_title(
                f"{name}: precision {precision:.3f}, {int((~answered).sum())} unanswered",
                color=colors[name],
            )
            ax.set_xlim(-0.5, gt.n_query - 0.5)
            ax.set_ylim(-0.5, gt.n_reference - 0.5)
            ax.legend(loc="upper left", markerscale=max(1.0, 12.0 / size) ** 0.5)
        for ax in axes[-1]:
            ax.set_xlabel("query frame")
        for ax in axes[:, 0]:
            ax.set_ylabel("matched reference frame")
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.suptitle(title or f"Matches against ground truth (tolerance ± {tolerance} frames)")
    return Path(path)


def pr_curves(
    path: str | Path,
    curves_by_method: Mapping[str, PRCurve | tuple[np.ndarray, np.ndarray]],
    convention: str = "C",
    *,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Precision-recall curves of every method on one chart.

    Args:
        path: PNG to write.
        curves_by_method: ``{method: PRCurve}`` (its AUC goes into the legend) or
            ``{method: (recall, precision)}`` arrays; NaN points (unreachable levels) are skipped.
        convention: ``"A"``, ``"B"``, ``"C"`` (labelled with its definition) or any label.
        title: chart title.
        overwrite: replace an existing file.

    Returns:
        ``path``.
    """
    _check_methods(curves_by_method, "PR curve")
    label = _CONVENTION_LABELS.get(convention, convention)
    colors = method_colors(list(curves_by_method))
    with _figure(path, (6.4, 5.0), overwrite) as fig:
        ax = fig.subplots()
        for name, curve in curves_by_method.items():
            if isinstance(curve, PRCurve):
                recall, precision = curve.recall, curve.precision
                legend = f"{name} (AUC {curve.auc:.3f})"
                stepwise = curve.convention != "B"
            else:
                recall, precision = (np.asarray(a, np.float64) for a in curve)
                legend, stepwise = name, False
            ok = np.isfinite(recall) & np.isfinite(precision)
            recall, precision = recall[ok], precision[ok]
            if stepwise and recall.size:
                # precision P_i holds over (R_{i-1}, R_i]: the area drawn is the AUC
                recall = np.append(0.0, recall)
                precision = np.append(precision[0], precision)
            ax.plot(
                recall,
                precision,
                color=colors[name],
                linewidth=1.8,
                label=legend,
                drawstyle="steps-pre" if stepwise else "default",
            )
        ax.set_xlim(0.0, 1.01)
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.legend(loc="lower left")
        ax.set_title(f"recall convention {label}", fontsize=9.5, fontweight="normal")
        fig.suptitle(title or "Precision–recall")
    return Path(path)


def tolerance_curves(
    path: str | Path,
    acc_by_method: Mapping[str, np.ndarray],
    metric: str = "precision",
    *,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Precision or F1 at full recall against the tolerance ("acceptance of deviation").

    Args:
        path: PNG to write.
        acc_by_method: ``{method: (max_tol + 1,) float}``, entry ``t`` at tolerance ``t``
            (:func:`tubeloc.eval.metrics.accuracy_vs_tolerance`).
        metric: ``"precision"`` or ``"f1"`` (the y label).
        title: chart title.
        overwrite: replace an existing file.

    Returns:
        ``path``.
    """
    _check_methods(acc_by_method, "accuracy curve")
    if metric not in ("precision", "f1"):
        raise ValueError(f"expected metric 'precision' or 'f1', got {metric!r}")
    ylabel = "precision at full recall" if metric == "precision" else "F1 at full recall"
    colors = method_colors(list(acc_by_method))
    with _figure(path, (6.4, 4.6), overwrite) as fig:
        ax = fig.subplots()
        longest = 1
        for name, acc in acc_by_method.items():
            y = np.asarray(acc, np.float64).reshape(-1)
            longest = max(longest, y.size)
            ax.plot(
                np.arange(y.size),
                y,
                color=colors[name],
                linewidth=1.8,
                label=name,
                marker="o" if y.size <= 31 else None,
                markersize=3.5,
            )
        ax.set_xlim(-0.3, max(longest - 1, 1) + 0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel("tolerance (frames)")
        ax.set_ylabel(ylabel)
        ax.legend(loc="lower right")
        ax.set_title(title or f"{'Precision' if metric == 'precision' else 'F1'} vs. tolerance")
    return Path(path)


def _block_mean(matrix: np.ndarray, max_pixels: int) -> np.ndarray:
    """Mean over ``f x g`` blocks so neither side exceeds ``max_pixels`` (no full-size copy)."""
    rows, cols = matrix.shape
    f, g = max(1, math.ceil(rows / max_pixels)), max(1, math.ceil(cols / max_pixels))
    if f == 1 and g == 1:
        return np.asarray(matrix, np.float64)
    r0, c0 = np.arange(0, rows, f), np.arange(0, cols, g)
    total = np.add.reduceat(np.add.reduceat(matrix, r0, axis=0, dtype=np.float64), c0, axis=1)
    count = np.outer(np.diff(np.append(r0, rows)), np.diff(np.append(c0, cols)))
    return total / count


def similarity_matrix(
    path: str | Path,
    distances: np.ndarray,
    gt: GroundTruth | None = None,
    reported: np.ndarray | None = None,
    *,
    tolerance: int = 0,
    kind: str = "distance",
    max_pixels: int = 800,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """The query-reference distance (or similarity) matrix as an image.

    Query frames run along x and reference frames along y (as on the match plot); brighter means
    more similar in both kinds. Matrices larger than ``max_pixels`` on a side are shown as block
    means.

    Args:
        path: PNG to write.
        distances: ``(n_query, n_ref) float`` distances (``kind="distance"``, lower = more
            similar) or similarities (``kind="similarity"``).
        gt: optional ground truth, drawn as a dashed line through the accepted references.
        reported: optional ``(n_query,) int`` matches (``-1`` = none): white dots, or with ``gt``
            white dots when correct at ``tolerance`` and red crosses when wrong.
        tolerance: frames, for the correct/wrong marking.
        kind: ``"distance"`` or ``"similarity"``.
        max_pixels: largest image side before block averaging.
        title: chart title.
        overwrite: replace an existing file.

    Returns:
        ``path``.
    """
    mat = np.asarray(distances)
    if mat.ndim != 2 or mat.size == 0:
        raise ValueError(f"expected a non-empty (n_query, n_ref) matrix, got shape {mat.shape}")
    if kind not in ("distance", "similarity"):
        raise ValueError(f"expected kind 'distance' or 'similarity', got {kind!r}")
    n_query, n_ref = mat.shape
    if gt is not None and (gt.n_query, gt.n_reference) != (n_query, n_ref):
        raise ValueError(
            f"ground truth is for {gt.n_query} x {gt.n_reference} frames, matrix is {mat.shape}"
        )
    if reported is not None and np.asarray(reported).shape != (n_query,):
        raise ValueError(
            f"expected reported of shape ({n_query},), got {np.asarray(reported).shape}"
        )
    image = _block_mean(mat, max_pixels)
    aspect = float(np.clip(n_ref / n_query, 0.5, 1.6))
    with _figure(path, (6.6, 0.8 + 5.6 * aspect), overwrite) as fig:
        ax = fig.subplots()
        ax.grid(False)
        shown = ax.imshow(
            image.T,
            origin="lower",
            aspect="auto",
            interpolation="nearest",
            cmap="viridis_r" if kind == "distance" else "viridis",
            extent=(-0.5, n_query - 0.5, -0.5, n_ref - 0.5),
        )
        bar = fig.colorbar(shown, ax=ax, shrink=0.85)
        bar.set_label("distance (low = similar)" if kind == "distance" else "similarity")
        size = _marker_size(n_query)
        if gt is not None:
            for j, (lo, hi) in enumerate(_gt_layers(gt, 0)):
                ax.plot(
                    np.arange(n_query),
                    (lo + hi) / 2,
                    color=GT_OVERLAY_COLOR,
                    linewidth=1.1,
                    linestyle=(0, (4, 3)),
                    label="ground truth" if j == 0 else None,
                )
        if reported is not None:
            rep = np.asarray(reported, np.int64)
            q = np.arange(n_query)
            if gt is not None:
                dev = deviations(rep, gt)
                good = dev <= tolerance
                bad = ~np.isnan(dev) & ~good
                ax.scatter(
                    q[good],
                    rep[good],
                    s=size,
                    color="#FFFFFF",
                    edgecolors="#000000",
                    linewidths=0.3,
                    label=f"correct match (± {tolerance})",
                )
                ax.scatter(
                    q[bad],
                    rep[bad],
                    s=size * 1.3,
                    color=WRONG_COLOR,
                    marker="x",
                    linewidths=0.9,
                    label="wrong match",
                )
            else:
                ok = rep >= 0
                ax.scatter(
                    q[ok],
                    rep[ok],
                    s=size,
                    color="#FFFFFF",
                    edgecolors="#000000",
                    linewidths=0.3,
                    label="match",
                )
        if gt is not None or reported is not None:
            ax.legend(loc="upper left", facecolor="#F2F2F2")
        ax.set_xlim(-0.5, n_query - 0.5)
        ax.set_ylim(-0.5, n_ref - 0.5)
        ax.set_xlabel("query frame")
        ax.set_ylabel("reference frame")
        shape = f"{n_query} × {n_ref}"
        if image.shape != mat.shape:
            shape += f", shown as {image.shape[0]} × {image.shape[1]} block means"
        ax.set_title(title or f"{kind.capitalize()} matrix ({shape})")
    return Path(path)


def deviation_histogram(
    path: str | Path,
    deviations_by_method: Mapping[str, np.ndarray],
    *,
    max_bin: int = 20,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Counts of ``|reported - ground truth|`` per frame of deviation, log-scaled.

    Deviations ``0..max_bin`` get one bar each, larger ones share a far-off bar; answers to
    queries without a true match (``inf``) and unanswered queries (NaN), as
    :func:`tubeloc.eval.metrics.deviations` encodes them, get bars of their own.

    Args:
        path: PNG to write.
        deviations_by_method: ``{method: (n_query,) float}`` deviations in frames.
        max_bin: last deviation with a bar of its own.
        title: chart title.
        overwrite: replace an existing file.

    Returns:
        ``path``.
    """
    _check_methods(deviations_by_method, "deviations")
    if max_bin < 0 or int(max_bin) != max_bin:
        raise ValueError(f"expected max_bin a whole number >= 0, got {max_bin!r}")
    max_bin = int(max_bin)
    counts: dict[str, np.ndarray] = {}
    for name, dev in deviations_by_method.items():
        d = np.asarray(dev, np.float64).reshape(-1)
        finite = d[np.isfinite(d)]
        if np.any(finite < 0):
            raise ValueError(f"{name}: deviations must be >= 0 (NaN = unanswered)")
        near = np.bincount(
            np.minimum(np.rint(finite).astype(np.int64), max_bin + 1), minlength=max_bin + 2
        )
        counts[name] = np.append(near, [np.isinf(d).sum(), np.isnan(d).sum()])
    show_no_gt = any(c[-2] > 0 for c in counts.values())
    pos = np.append(
        np.arange(max_bin + 1, dtype=np.float64), [max_bin + 1.6, max_bin + 2.6, max_bin + 3.6]
    )
    labels = [str(i) for i in range(max_bin + 1)] + [
        f"> {max_bin}",
        "no true\nmatch",
        "un-\nanswered",
    ]
    keep = np.ones(pos.size, bool)
    if not show_no_gt:
        keep[-2] = False
        pos[-1] -= 1.0
    colors = method_colors(list(counts))
    n = len(counts)
    width = 0.84 / n
    figwidth = float(np.clip(2.0 + 0.16 * (max_bin + 5) * n**0.5, 6.4, 10.5))
    with _figure(path, (figwidth, 4.6), overwrite) as fig:
        ax = fig.subplots()
        for i, (name, c) in enumerate(counts.items()):
            x = pos[keep] + (i - (n - 1) / 2) * width
            h = c[keep].astype(np.float64)
            ax.bar(
                x[h > 0],
                h[h > 0],
                width=width,
                color=colors[name],
                label=name,
                edgecolor="white",
                linewidth=0.3,
            )
        ax.set_yscale("log")
        peak = max(float(c.max()) for c in counts.values())
        ax.set_ylim(0.7, max(peak, 1.0) * 8.0)  # headroom for the legend above the bars
        ax.axvline(max_bin + 1.1, color="#777777", linewidth=0.8, linestyle=":")
        step = max(1, math.ceil((max_bin + 1) / 25))
        ticks = [p for j, p in enumerate(pos[keep]) if j > max_bin or j % step == 0]
        tick_labels = [
            s for j, s in enumerate(np.array(labels, object)[keep]) if j > max_bin or j % step == 0
        ]
        ax.set_xticks(ticks, tick_labels)
        ax.grid(axis="x", visible=False)
        ax.set_xlabel("|reported − ground truth| (frames)")
        ax.set_ylabel("queries (log scale)")
        ax.legend(loc="upper center", ncols=min(n, 4))
        ax.set_title(title or "Deviation of the reported reference")
    return Path(path)


def _to_rgb(image: np.ndarray, what: str) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"{what}: expected a uint8 image, got dtype {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim == 3 and img.shape[2] == 3:
        return img[:, :, ::-1]  # BGR (OpenCV) -> RGB
    raise ValueError(f"{what}: expected (h, w) grayscale or (h, w, 3) BGR, got shape {img.shape}")


def _compose_pair(
    query: np.ndarray, reference: np.ndarray, correct: bool, height: int
) -> np.ndarray:
    """Query | reference side by side at ``height`` pixels, framed green or red."""
    import cv2  # lazy: only this plot needs OpenCV

    halves = []
    for img in (query, reference):
        h, w = img.shape[:2]
        width = max(1, round(w * height / h))
        halves.append(
            cv2.resize(np.ascontiguousarray(img), (width, height), interpolation=cv2.INTER_AREA)
        )
    gap = np.full((height, 6, 3), 255, np.uint8)
    body = np.concatenate([halves[0], gap, halves[1]], axis=1)
    border = 7
    color = np.array(
        [int((CORRECT_COLOR if correct else WRONG_COLOR)[i : i + 2], 16) for i in (1, 3, 5)],
        np.uint8,
    )
    framed = np.empty((height + 2 * border, body.shape[1] + 2 * border, 3), np.uint8)
    framed[:] = color
    framed[border:-border, border:-border] = body
    return framed


def example_pairs(
    path: str | Path,
    pairs: Sequence[tuple[np.ndarray, np.ndarray, bool, str]],
    *,
    ncols: int = 2,
    height: int = 160,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """A grid of query frames beside their matched reference, framed green (correct) or red.

    Args:
        path: PNG to write.
        pairs: ``(query_image, reference_image, correct, caption)`` each; images ``uint8``
            ``(h, w)`` grayscale or ``(h, w, 3)`` BGR, of any size (scaled to ``height``).
        ncols: pairs per row.
        height: pixel height each image is scaled to.
        title: figure title.
        overwrite: replace an existing file.

    Returns:
        ``path``.
    """
    if not pairs:
        raise ValueError("expected at least one (query, reference, correct, caption) pair")
    if ncols < 1:
        raise ValueError(f"expected ncols >= 1, got {ncols}")
    panels = []
    for i, pair in enumerate(pairs):
        if len(pair) != 4:
            raise ValueError(f"pair {i}: expected (query, reference, correct, caption)")
        query, reference, correct, caption = pair
        q, r = _to_rgb(query, f"pair {i} query"), _to_rgb(reference, f"pair {i} reference")
        panels.append((_compose_pair(q, r, bool(correct), height), bool(correct), str(caption)))
    ncols = min(ncols, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    ratio = max(p[0].shape[1] / p[0].shape[0] for p in panels)
    with _figure(path, (ncols * 2.2 * ratio + 0.4, nrows * 2.75 + 0.5), overwrite) as fig:
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax in axes.flat:
            ax.set_axis_off()
        for ax, (img, correct, caption) in zip(axes.flat, panels, strict=False):
            ax.imshow(img, interpolation="antialiased")
            half = (img.shape[1] - 6) / 2
            for x, text in ((half / 2, "query"), (half * 1.5 + 6, "reference")):
                ax.text(
                    x,
                    3,
                    text,
                    ha="center",
                    va="top",
                    fontsize=8.5,
                    color="white",
                    bbox={
                        "boxstyle": "round,pad=0.2",
                        "facecolor": "#000000A0",
                        "edgecolor": "none",
                    },
                )
            verdict = "correct" if correct else "wrong"
            ax.set_title(
                f"{verdict}: {caption}" if caption else verdict,
                fontsize=9.5,
                color=CORRECT_COLOR if correct else WRONG_COLOR,
            )
        fig.suptitle(title or "Example matches (query | matched reference)")
    return Path(path)
