"""Realism check of a dataset: do frame-matching methods behave on it as on real data?

Three numbers per query traversal, on 64 x 48 patch-normalized luma frames (patch side 8, the
descriptor of ``fmpr.md`` §1) compared by mean absolute difference (APD, eq. 3.1):

* consecutive-frame APD while moving and at stops (``pose.csv``'s ``stopped`` flag): stops should
  be near zero, motion clearly larger (what FMPR's motion classification relies on);
* single-nearest-neighbour precision at a frame tolerance: decent but imperfect day to day, worse
  day to night (perceptual aliasing and appearance change, as on real data);
* a naive sequence score (the sum of differences along a slope-1 diagonal of ``seq_len`` frames
  — the SeqSLAM idea with only its simplest refinement, each reference's column of the difference
  matrix standardized over the queries so that "hub" references that resemble everything do not
  attract every diagonal): should beat the single frame where the speed roughly matches, i.e. on
  the frames of normal motion (stops and crawls dropped, as a motion classifier does), and lose
  to it across stops, where a constant-speed diagonal is wrong — the problem of the source work.

This is a check of the data, not a method of the toolkit; the matchers live in ``tubeloc.match``.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np


def patch_normalized(
    frame: np.ndarray, size: tuple[int, int] = (64, 48), patch: int = 8
) -> np.ndarray:
    """``(h, w)`` or ``(h, w, 3)`` uint8 frame → ``(size[1], size[0]) float32`` with every
    ``patch x patch`` block stretched to 0..255 (a flat block becomes 0)."""
    from tubeloc.imageops import resize_to, to_luma

    small = resize_to(to_luma(frame), size, "area").astype(np.float32)
    h, w = small.shape
    blocks = small.reshape(h // patch, patch, w // patch, patch)
    lo = blocks.min(axis=(1, 3), keepdims=True)
    hi = blocks.max(axis=(1, 3), keepdims=True)
    span = hi - lo
    out = np.where(span > 0, 255.0 * (blocks - lo) / np.where(span > 0, span, 1.0), 0.0)
    return out.reshape(h, w).astype(np.float32)


def _descriptors(source) -> np.ndarray:
    return np.stack([patch_normalized(f.image).ravel() for f in source])


def apd_matrix(query: np.ndarray, reference: np.ndarray, chunk: int = 256) -> np.ndarray:
    """``(n_query, n_ref)`` mean absolute difference of descriptor rows."""
    out = np.empty((len(query), len(reference)), np.float32)
    for i in range(0, len(query), chunk):
        out[i : i + chunk] = np.abs(query[i : i + chunk, None, :] - reference[None, :, :]).mean(-1)
    return out


def standardize_columns(d: np.ndarray) -> np.ndarray:
    """Each column (reference) of ``d`` minus its mean over the rows, over its std."""
    return (d - d.mean(axis=0, keepdims=True)) / (d.std(axis=0, keepdims=True) + 1e-6)


def sequence_scores(d: np.ndarray, length: int) -> np.ndarray:
    """Mean of ``d`` along slope-1 diagonals ending at each ``(q, r)`` (shorter at the start)."""
    total = np.zeros_like(d)
    count = np.zeros_like(d)
    for k in range(length):
        total[k:, k:] += d[: d.shape[0] - k, : d.shape[1] - k]
        count[k:, k:] += 1
    return total / np.maximum(count, 1)


def _pose(meta: Path | None, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(stopped, speed)`` per frame from the traversal's ``pose.csv`` (synthetic data only)."""
    pose = meta.parent / "pose.csv" if meta is not None else None
    if pose is None or not pose.is_file():
        return None
    with pose.open(newline="", encoding="utf-8") as fh:
        rows = [(int(r["stopped"]), float(r["speed"])) for r in csv.DictReader(fh)]
    if len(rows) < n:
        return None
    arr = np.asarray(rows[:n], np.float64)
    return arr[:, 0].astype(bool), arr[:, 1]


def realism_report(manifest: str | Path, tolerance: int = 2, seq_len: int = 10) -> dict[str, Any]:
    """The numbers of the module docstring for every pair of the dataset's manifest."""
    from tubeloc.io.dataset import load_manifest

    ds = load_manifest(manifest)
    cache: dict[str, np.ndarray] = {}

    def desc(name: str) -> np.ndarray:
        if name not in cache:
            cache[name] = _descriptors(ds.open(name))
        return cache[name]

    report: dict[str, Any] = {}
    for pair in ds.pairs:
        ref, qry = desc(pair.reference), desc(pair.query)
        gt = ds.ground_truth(pair, ds.open(pair.reference), ds.open(pair.query))
        d = apd_matrix(qry, ref)
        has = gt.has_match
        single = d.argmin(axis=1)
        dn = standardize_columns(d)
        seq = sequence_scores(dn, seq_len).argmin(axis=1)
        consecutive = np.abs(np.diff(qry, axis=0)).mean(axis=1)
        pose = _pose(ds.traversals[pair.query].metadata, len(qry))
        entry: dict[str, Any] = {
            "frames": len(qry),
            "with_true_match": int(has.sum()),
            "single_nn_precision": float(gt.is_correct(single, tolerance)[has].mean()),
            "sequence_precision": float(gt.is_correct(seq, tolerance)[has].mean()),
        }
        if pose is not None:
            stopped, speed = pose
            moving = ~stopped[1:]
            entry["consecutive_apd_moving"] = (
                float(consecutive[moving].mean()) if moving.any() else None
            )
            entry["consecutive_apd_stopped"] = (
                float(consecutive[~moving].mean()) if (~moving).any() else None
            )
            # Sequences over the frames of normal motion only (stops and crawls dropped, as a
            # motion classifier would): the slope-1 diagonal assumes a roughly matched speed.
            keep = ~stopped & (speed >= 0.5 * np.median(speed[speed > 0])) & has
            if keep.sum() > seq_len:
                sub = gt.select_queries(np.flatnonzero(keep))
                entry["normal_motion_frames"] = int(keep.sum())
                entry["single_nn_precision_normal_motion"] = float(
                    sub.is_correct(d[keep].argmin(axis=1), tolerance).mean()
                )
                entry["single_nn_standardized_normal_motion"] = float(
                    sub.is_correct(dn[keep].argmin(axis=1), tolerance).mean()
                )
                entry["sequence_precision_normal_motion"] = float(
                    sub.is_correct(
                        sequence_scores(dn[keep], seq_len).argmin(axis=1), tolerance
                    ).mean()
                )
        report[f"{pair.reference}->{pair.query}"] = entry
    return report
