"""Choosing the map-difference mask settings (issue 16): a coordinate search on one subset of
the synthetic ``occluded`` frames, checked on the rest.

The alignment and the two raw differences (structure, intensity) of every query frame against
its true reference frame are computed once; the thresholds, the hysteresis, the morphology, the
minimum area and the final growth are then searched by coordinate descent (three rounds over
each setting's grid) for the pixel IoU against the exact occluder masks (query ∪ reference
objects, as ``clean_quality.py``'s first row) on the **first half of the day and dusk queries**
(streaming, with the temporal test), and the chosen settings are reported on the **second
halves**, beside the old defaults. (The intensity term's second gain pass uses the default
intensity threshold throughout: the search varies the threshold after it.)

With ``--align-variants JSON`` (``{"name": {AlignConfig field: value}}``) no search is run:
each alignment variant is compared with the default alignment under the default mask settings,
on the same halves (choose on the first, check on the second). With ``--mapdiff-variants
JSON`` (``{"name": {MapDiffConfig field: value, "align": {...}}}``) the full streaming masker
runs with each variant instead (settings the precomputed differences cannot show, such as
``refine``).

Usage::

    python benchmarks/mapdiff_grid.py --data out/cq/occluded --out out/mapdiff_grid
    python benchmarks/mapdiff_grid.py --data out/cq/occluded --out out/mapdiff_align \\
        --align-variants '{"ECC": {"ecc": true}}'
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import first_matches as _gt
from _common import frame_image as _img
from _common import save_json, table

GRID: dict[str, list[Any]] = {
    "structure_threshold": [0.5, 0.6, 0.7, 0.85, 1.0, 1.2],
    "intensity_threshold": [0.08, 0.1, 0.12, 0.15, 0.2, 0.25],
    "grow_threshold": [0.4, 0.55, 0.7, 0.85, 1.0],
    "open_px": [0, 1, 2, 3],
    "close_px": [2, 4, 6, 8],
    "min_area": [0.0005, 0.0015, 0.003, 0.006],
    "strong": [1.5, 2.0, 3.0],
    "dilate_px": [0, 2, 3, 5, 7],
}


def precompute(
    data: Path, query: str, align_overrides: dict[str, Any] | None = None
) -> list[dict[str, Any] | None]:
    """Per query frame: working-resolution differences and coverage, full-resolution truth
    (the default alignment, or the default with ``align_overrides``)."""
    from tubeloc.clean.align import align
    from tubeloc.clean.mapdiff import MapDiffConfig, _differences

    cfg = MapDiffConfig()
    if align_overrides:
        cfg = dataclasses.replace(cfg, align=dataclasses.replace(cfg.align, **align_overrides))
    gt = _gt(data / "gt" / f"{query}.csv")
    out: list[dict[str, Any] | None] = []
    for j, r in enumerate(gt.tolist()):
        if r < 0:
            out.append(None)
            continue
        image, ref = _img(data / query, j), _img(data / "reference", r)
        H, W = image.shape[:2]
        width = min(cfg.align.width, W)
        small = cv2.resize(image, (width, round(H * width / W)), interpolation=cv2.INTER_AREA)
        warped, covered = align(small, ref, cfg.align).warp(ref)
        structure, intensity = _differences(small, warped, covered, cfg)
        truth = _img(data / "truth" / query / "masks", j, cv2.IMREAD_GRAYSCALE) > 127
        truth |= _img(data / "truth" / query / "masks_reference", j, cv2.IMREAD_GRAYSCALE) > 127
        out.append({"s": structure, "i": intensity, "c": covered, "t": truth})
    return out


def evaluate(frames: list[dict[str, Any] | None], cfg: Any) -> float:
    """Pooled pixel IoU of the streaming masks over ``frames``."""
    from tubeloc.clean.mapdiff import _blobs, _combine, _disk, _keep, _seeded

    tp = fp = fn = 0
    previous = None
    for f in frames:
        if f is None:
            previous = None
            continue
        score = _combine(f["s"], f["i"], f["c"], cfg)
        candidates = _blobs(_seeded(score, cfg), cfg)
        kept = _keep(candidates, score, previous, cfg)
        previous = candidates
        if kept.mean() > cfg.max_area:
            kept[...] = False
        H, W = f["t"].shape
        up = cv2.resize(kept.astype(np.uint8) * 255, (W, H), interpolation=cv2.INTER_LINEAR)
        mask: np.ndarray = np.asarray(up >= 128)
        if cfg.dilate_px and mask.any():
            mask = np.asarray(cv2.dilate(mask.astype(np.uint8), _disk(cfg.dilate_px)) > 0)
        t = f["t"]
        tp += int((mask & t).sum())
        fp += int((mask & ~t).sum())
        fn += int((~mask & t).sum())
    return tp / max(tp + fp + fn, 1)


def stream_iou(data: Path, query: str, cfg: Any) -> dict[str, float]:
    """Pooled IoU of the full streaming ``MapDiffMasker(cfg)`` (true reference frames) on the
    first and the second half of ``query`` (history reset between the halves)."""
    from tubeloc.clean.mapdiff import MapDiffMasker

    gt = _gt(data / "gt" / f"{query}.csv")
    half = len(gt) // 2
    out: dict[str, float] = {}
    for part, frames in (("choose", range(half)), ("check", range(half, len(gt)))):
        masker = MapDiffMasker(cfg)
        tp = fp = fn = 0
        for j in frames:
            r = int(gt[j])
            if r < 0:
                masker.reset()
                continue
            res = masker(_img(data / query, j), _img(data / "reference", r))
            assert res is not None
            t = _img(data / "truth" / query / "masks", j, cv2.IMREAD_GRAYSCALE) > 127
            t |= _img(data / "truth" / query / "masks_reference", j, cv2.IMREAD_GRAYSCALE) > 127
            m = res.mask
            tp += int((m & t).sum())
            fp += int((m & ~t).sum())
            fn += int((~m & t).sum())
        out[f"{query} {part}"] = tp / max(tp + fp + fn, 1)
    return out


def compare_mask_settings(args: argparse.Namespace, variants: dict[str, Any], t0: float) -> int:
    """IoU of ``MapDiffConfig`` variants (key ``align``: ``AlignConfig`` overrides), full
    streaming pipeline, per query and half."""
    from tubeloc.clean.mapdiff import MapDiffConfig

    result: dict[str, Any] = {}
    rows = []
    for label, overrides in {"defaults": {}, **variants}.items():
        o = dict(overrides)
        base = MapDiffConfig()
        cfg = dataclasses.replace(
            base, align=dataclasses.replace(base.align, **o.pop("align", {})), **o
        )
        per = {k: v for q in ("day", "dusk") for k, v in stream_iou(args.data, q, cfg).items()}
        print(label, per, file=sys.stderr)
        result[label] = {"overrides": overrides, **per}
        rows.append([label, *per.values()])
    save_json(args.out, "masks.json", result, t0)
    print(table(["settings", *per], rows))
    return 0


def compare_alignments(args: argparse.Namespace, variants: dict[str, Any], t0: float) -> int:
    """IoU of the default mask settings with each alignment variant, per query and half."""
    from tubeloc.clean.mapdiff import MapDiffConfig

    cfg = MapDiffConfig()
    result: dict[str, Any] = {}
    rows = []
    for label, overrides in {"default alignment": {}, **variants}.items():
        per: dict[str, float] = {}
        for q in ("day", "dusk"):
            frames = precompute(args.data, q, overrides)
            half = len(frames) // 2
            per[f"{q} choose"] = evaluate(frames[:half], cfg)
            per[f"{q} check"] = evaluate(frames[half:], cfg)
        print(label, per, file=sys.stderr)
        result[label] = {"overrides": overrides, **per}
        rows.append([label, *per.values()])
    save_json(args.out, "align.json", result, t0)
    print(table(["alignment", *per], rows))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="rendered occluded dataset")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--align-variants", default=None, help="JSON: compare alignments, no search")
    p.add_argument(
        "--mapdiff-variants", default=None, help="JSON: compare MapDiffConfig overrides, no search"
    )
    args = p.parse_args(argv)
    from tubeloc.clean.mapdiff import MapDiffConfig

    t0 = time.perf_counter()
    if args.align_variants:
        return compare_alignments(args, json.loads(args.align_variants), t0)
    if args.mapdiff_variants:
        return compare_mask_settings(args, json.loads(args.mapdiff_variants), t0)
    halves: dict[str, dict[str, list[Any]]] = {}
    for q in ("day", "dusk"):
        frames = precompute(args.data, q)
        half = len(frames) // 2
        halves[q] = {"choose": frames[:half], "check": frames[half:]}
        print(f"{q}: {len(frames)} frames precomputed", file=sys.stderr)

    def score(cfg: Any, part: str) -> float:
        return float(np.mean([evaluate(halves[q][part], cfg) for q in halves]))

    old = MapDiffConfig()
    best = old
    best_iou = score(best, "choose")
    for rnd in range(args.rounds):
        changed = False
        for name, values in GRID.items():
            for v in values:
                try:
                    cand = dataclasses.replace(best, **{name: v})
                except ValueError:
                    continue
                iou = score(cand, "choose")
                if iou > best_iou + 1e-4:
                    best, best_iou, changed = cand, iou, True
            print(f"round {rnd} {name}: {getattr(best, name)} -> {best_iou:.4f}", file=sys.stderr)
        if not changed:
            break
    rows = []
    result: dict[str, Any] = {"chosen": {k: getattr(best, k) for k in GRID}}
    for label, cfg in (("old defaults", old), ("chosen", best)):
        per = {f"{q} {part}": evaluate(halves[q][part], cfg) for q in halves for part in halves[q]}
        result[label] = per
        rows.append([label, *per.values()])
    save_json(args.out, "grid.json", result, t0)
    print(json.dumps(result["chosen"]))
    print(table(["settings", *per], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
