"""Visual explanations of an FMPR route map (``tubeloc map show``), one PNG each.

* :func:`keyframe_overlay` — a key frame with its effective blocks (shaded by mixed
  effectiveness) and grouped feature patches outlined, beside the local, global and mixed
  effectiveness maps (like the source's figures of its frame 44);
* :func:`motion_curve` — the motion-region APD ``d_i`` of the reference traversal with and
  without tube smoothing, the two thresholds, and the frames classified stop / dead-slow / tunnel;
* :func:`theta_plot` — ``θ_p`` of the potential key frames with the k-means split;
* :func:`mcl_curves` — during a localization run, the MCL (and stage-1 SS) of each key frame
  around the query frames where it was expected, with the recognitions marked.

All drawing goes through :func:`tubeloc.eval.plots._figure` (Agg canvas, atomic PNG write).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.patches import Rectangle

from tubeloc.eval.plots import _figure
from tubeloc.route.fmpr.model import BLOCK, GRID, FmprModel, KeyFrameModel

_MOTION_COLORS = {"stop": "#D55E00", "dead_slow": "#E69F00", "tunnel": "#555555"}


def keyframe_overlay(
    path: str | Path,
    kf: KeyFrameModel,
    working_size: Sequence[int] = (640, 480),
    *,
    overwrite: bool = False,
) -> Path:
    """The key frame with effective blocks and patches, and its three effectiveness maps."""
    w, h = int(working_size[0]), int(working_size[1])
    with _figure(path, (13.0, 6.2), overwrite) as fig:
        grid = fig.add_gridspec(3, 2, width_ratios=[2.4, 1.0])
        ax = fig.add_subplot(grid[:, 0])
        if kf.thumbnail.size:
            ax.imshow(kf.thumbnail, cmap="gray", extent=(0, w, h, 0), vmin=0, vmax=255)
        else:
            ax.set_facecolor("#DDDDDD")
            ax.text(w / 2, h / 2, "no thumbnail stored", ha="center", va="center")
        em = np.nan_to_num(kf.e_mixed, nan=0.0)
        peak = float(em.max()) if em.size and em.max() > 0 else 1.0
        for r, c in zip(*np.nonzero(kf.effective), strict=True):
            ax.add_patch(
                Rectangle(
                    (c * BLOCK, r * BLOCK),
                    BLOCK,
                    BLOCK,
                    facecolor="#E69F00",
                    alpha=0.15 + 0.45 * float(em[r, c]) / peak,
                    linewidth=0,
                )
            )
        for p in kf.patches:
            y0, x0, y1, x1 = p.bbox_px
            ax.add_patch(
                Rectangle(
                    (x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="#0072B2", linewidth=2.0
                )
            )
            ax.text(
                x0 + 3,
                y0 + 12,
                f"P{p.id}",
                color="white",
                fontsize=8,
                weight="bold",
                bbox={"facecolor": "#0072B2", "edgecolor": "none", "pad": 1.0},
            )
        # the RoI (inner 18 x 13 blocks)
        ax.add_patch(
            Rectangle(
                (BLOCK, BLOCK),
                w - 2 * BLOCK,
                h - 2 * BLOCK,
                fill=False,
                edgecolor="white",
                linestyle="--",
                linewidth=1.0,
            )
        )
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.grid(False)
        ax.set_title(
            f"key frame {kf.id}: reference frame {kf.frame_index}, θ = {kf.theta:.3f}, "
            f"{int(kf.effective.sum())} effective blocks, {len(kf.patches)} patches"
        )
        for i, (name, data) in enumerate(
            [
                ("local E_L (3.10)", kf.e_local),
                ("global E_G (3.16)", kf.e_global),
                ("mixed E_M", kf.e_mixed),
            ]
        ):
            sub = fig.add_subplot(grid[i, 1])
            image = sub.imshow(np.asarray(data, float).reshape(GRID), cmap="magma", vmin=0.0)
            sub.set_title(name, fontsize=10)
            sub.set_xticks([])
            sub.set_yticks([])
            sub.grid(False)
            fig.colorbar(image, ax=sub, fraction=0.046, pad=0.02)
    return Path(path)


def motion_curve(
    path: str | Path,
    model: FmprModel,
    motion: Sequence[str],
    *,
    overwrite: bool = False,
    keyframe_frames: Sequence[int] = (),
) -> Path:
    """``d_i`` raw and tube-smoothed over the reference traversal, thresholds, motion types.

    Args:
        motion: motion type per frame (the route map's frames table).
        keyframe_frames: positions (frame rows) of the key frames, marked on the curve.
    """
    d = np.asarray(model.motion_d, float)
    tube = np.asarray(model.motion_d_tube, float)
    x = np.arange(d.size)
    with _figure(path, (12.0, 4.2), overwrite) as fig:
        ax = fig.add_subplot()
        kinds = np.asarray(motion, dtype=object)
        for kind, colour in _MOTION_COLORS.items():
            sel = kinds == kind
            if sel.any():
                ax.fill_between(
                    x,
                    0,
                    1,
                    where=sel,
                    transform=ax.get_xaxis_transform(),
                    color=colour,
                    alpha=0.18,
                    linewidth=0,
                    label=f"{kind.replace('_', '-')} ({int(sel.sum())} frames)",
                )
        ax.plot(x, d, color="#7F7F7F", linewidth=0.7, alpha=0.8, label="d_i (raw)")
        ax.plot(x, tube, color="#0072B2", linewidth=1.5, label="d_i,tube (smoothed)")
        for key, style in (("t_stop", ":"), ("t_dead_slow", "--")):
            value = model.params.get(key)
            if value is not None:
                ax.axhline(
                    float(value),
                    color="#D55E00",
                    linestyle=style,
                    linewidth=1.0,
                    label=f"{key} = {float(value):.2f}",
                )
        if len(keyframe_frames):
            kx = np.asarray(keyframe_frames, int)
            ax.plot(kx, tube[kx], "v", color="#009E73", markersize=7, label="key frames")
        ax.set_xlabel("reference frame")
        ax.set_ylabel("motion-region APD")
        ax.set_title("Motion types of the reference traversal (fmpr.md §2)")
        ax.set_xlim(0, max(1, d.size - 1))
        ax.legend(loc="upper right", ncols=2)
    return Path(path)


def theta_plot(path: str | Path, model: FmprModel, *, overwrite: bool = False) -> Path:
    """``θ_p`` of every evaluated potential key frame, coloured by k-means cluster (§5)."""
    rows = np.asarray(model.candidates, int)
    theta = np.asarray(model.candidate_theta, float)
    centres = [float(c) for c in model.params.get("kmeans_centres", [])]
    official = {kf.ref_row for kf in model.keyframes}
    with _figure(path, (10.0, 4.0), overwrite) as fig:
        ax = fig.add_subplot()
        ok = np.isfinite(theta)
        chosen = np.array([r in official for r in rows], bool)
        ax.scatter(
            rows[ok & ~chosen],
            theta[ok & ~chosen],
            s=22,
            color="#BBBBBB",
            label="potential, not chosen",
        )
        ax.scatter(
            rows[ok & chosen],
            theta[ok & chosen],
            s=30,
            color="#009E73",
            label=f"official key frames ({int(chosen.sum())})",
        )
        for c, style in zip(centres, ("-", "--"), strict=False):
            ax.axhline(
                c, color="#0072B2", linestyle=style, linewidth=1.0, label=f"k-means centre {c:.3f}"
            )
        if len(centres) == 2:
            ax.axhline(sum(centres) / 2, color="#D55E00", linewidth=1.0, label="split")
        ax.set_xlabel("reference row (route position)")
        ax.set_ylabel("θ_p = VAR d_p / AVG d_p")
        ax.set_title("Key-frame evaluation (eq. 3.6–3.8, k-means k = 2)")
        ax.legend(loc="upper right")
    return Path(path)


def mcl_curves(
    path: str | Path,
    trace: Sequence[Mapping[str, Any]],
    *,
    overwrite: bool = False,
    max_keyframes: int = 12,
) -> Path | None:
    """MCL (and SS) of each key frame over the query frames where it was tested.

    Args:
        trace: the matcher's per-frame records (``FmprMatcher.trace``): each has ``query`` and a
            ``keyframes`` mapping ``{kf_id: {"ss": x, "mcl": y}}`` for the key frames tested on
            that frame, and ``state`` (``keyframe:<id>`` on a recognition).

    Returns:
        The path, or ``None`` when no key frame was ever tested.
    """
    series: dict[int, list[tuple[int, float, float]]] = {}
    hits: dict[int, int] = {}
    for rec in trace:
        q = int(rec["query"])
        for kf_id, vals in (rec.get("keyframes") or {}).items():
            series.setdefault(int(kf_id), []).append(
                (q, float(vals.get("ss", np.nan)), float(vals.get("mcl", np.nan)))
            )
        state = str(rec.get("state", ""))
        if state.startswith("keyframe:"):
            hits[int(state.split(":", 1)[1])] = q
    if not series:
        return None
    ids = sorted(series)[:max_keyframes]
    ncols = min(3, len(ids))
    nrows = -(-len(ids) // ncols)
    with _figure(path, (4.2 * ncols, 2.6 * nrows + 0.6), overwrite) as fig:
        axes = fig.subplots(nrows, ncols, squeeze=False)
        for ax, kf_id in zip(axes.ravel(), ids, strict=False):
            pts = np.array(series[kf_id], float)
            gaps = np.nonzero(np.diff(pts[:, 0]) > 1)[0] + 1  # break the lines between runs
            pts = np.insert(pts, gaps, np.nan, axis=0)
            ax.plot(pts[:, 0], pts[:, 1], color="#7F7F7F", linewidth=1.0, label="SS (stage 1)")
            ax.plot(pts[:, 0], pts[:, 2], color="#0072B2", linewidth=1.6, label="MCL")
            if kf_id in hits:
                ax.axvline(hits[kf_id], color="#009E73", linewidth=1.2, label="recognized")
            ax.set_ylim(-0.02, 1.02)
            ax.set_title(f"key frame {kf_id}", fontsize=10)
            ax.set_xlabel("query frame")
        for ax in axes.ravel()[len(ids) :]:
            ax.set_visible(False)
        axes[0, 0].legend(loc="upper left", fontsize=8)
        fig.suptitle("Key-frame recognition during localization (MCL = WCL · SS, eq. 3.20–3.22)")
    return Path(path)
