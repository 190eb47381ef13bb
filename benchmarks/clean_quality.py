"""Scene cleaning in the loop (issue 16): mask quality, fill quality, localization, cost.

One run measures, on the synthetic ``occluded`` preset (a busy street: many parked cars,
oncoming traffic and pedestrians that differ per traversal; day map, day and dusk queries;
exact truth — backgrounds without occluders and occluder masks) and on GardensPoint:

1. **masks**: pixel IoU / precision / recall of map-difference masks against the exact occluder
   masks (the query's objects ∪ the reference's objects seen from the query), with the
   ground-truth reference frame and with the frame ``nn`` localized; beside the person
   detector (mediapipe, when the ``persons`` extra is installed);
2. **fill**: PSNR / SSIM inside the true query masks (hole) and on the whole image, for
   reference-guided completion (with the reference's own object masks stored in the map, as
   ``map build --clean`` stores them, and without) against Telea, shift-map, FSR, MDFB and
   DeepGIN; a grid of examples;
3. **localization**: precision at full recall, tolerance 2, of ``nn`` and ``fmpr`` with and
   without ``--clean mapdiff`` (two matcher passes per frame), on the busy street and on
   GardensPoint day_left → day_right (people walking);
4. **cost**: per-frame time of mask + fill at 640 × 480 on one core, with the split.

Usage::

    python benchmarks/clean_quality.py --out out/clean_quality [--data out/occluded]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import first_matches as _gt
from _common import git_hash, machine, save_json, single_thread, table
from _common import read_image as _imread

GP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "vpr" / "gardens_point"


def _read(folder: Path, flags: int = cv2.IMREAD_COLOR) -> list[np.ndarray]:
    return [_imread(f, flags) for f in sorted(folder.glob("frame_*.png"))]


def render(data: Path, length: float) -> Path:
    from tubeloc.synth.route import apply_overrides, preset, write_dataset

    if (data / "manifest.toml").is_file():
        return data
    t0 = time.perf_counter()
    write_dataset(apply_overrides(preset("occluded"), {"length": length}), data)
    print(f"rendered {data} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return data


def build(reference: Path, method: str, masks: Path | None, out: Path) -> Any:
    """A route map of ``reference`` for ``method``, keeping its frames (source digests), with
    the reference's object masks stored when ``masks`` is given."""
    from tubeloc.clean.frames import FrameStoreConfig, record_frames, store_masks
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import build_maps
    from tubeloc.route.routemap import RouteMap

    path = out / f"{reference.name}_{method}.tlmap"
    if path.is_file():
        return RouteMap.load(path)
    source = record_frames(open_source(reference), FrameStoreConfig("source"))
    route = build_maps(source, {method: create_matcher(method, {})})[method]
    source.store(route)
    if masks is not None:
        store_masks(
            route,
            {
                i: _imread(masks / f"frame_{i:06d}.png", cv2.IMREAD_GRAYSCALE) > 127
                for i in route.frames.frame_index.tolist()
            },
        )
    route.save(path, overwrite=True)
    return RouteMap.load(path)


def localized(route: Any, method: str, frames: list[np.ndarray]) -> np.ndarray:
    from tubeloc.match import create_matcher

    m = create_matcher(method, {})
    m.reset(route)
    return np.array([m.step(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)).ref_index for f in frames])


# ---- 1. masks ---------------------------------------------------------------------------------


def _scores(counts: np.ndarray) -> dict[str, float]:
    tp, fp, fn = counts
    return {
        "iou": tp / max(tp + fp + fn, 1),
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(tp + fn, 1),
    }


def mask_quality(
    data: Path,
    route: Any,
    queries: list[str],
    maskers: tuple[str, ...] = ("threshold",),
    weights: str = "",
) -> dict[str, Any]:
    """Pooled pixel IoU of the map-difference masks of each masker (``MapDiffConfig.masker``)
    over every query frame, and over the first (``choose``) and second (``check``) half of the
    frames of each query (the halves of ``mapdiff_grid.py``; here from the one streaming run,
    without a history reset at the half)."""
    from tubeloc.clean.frames import ReferenceFrames
    from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker
    from tubeloc.inpaint.persons import PersonConfig, PersonSegmenter, mediapipe_available

    frames = ReferenceFrames(route)
    out: dict[str, Any] = {}
    for q in queries:
        images = _read(data / q)
        own = [m > 127 for m in _read(data / "truth" / q / "masks", cv2.IMREAD_GRAYSCALE)]
        other = [
            m > 127 for m in _read(data / "truth" / q / "masks_reference", cv2.IMREAD_GRAYSCALE)
        ]
        gt = _gt(data / "gt" / f"{q}.csv")
        by_nn = localized(route, "nn", images)
        rows: dict[str, Any] = {}
        cases = [
            (masker_name, label, refs, ref_masks)
            for masker_name in maskers
            for label, refs, ref_masks in (
                ("mapdiff, true reference frame", gt, False),
                ("mapdiff, nn-localized frame", by_nn, False),
                ("mapdiff, true frame, map stores reference masks", gt, True),
            )
        ]
        for masker_name, label, refs, ref_masks in cases:
            if masker_name != "threshold":
                label = f"{label} [{masker_name}]"
            masker = MapDiffMasker(MapDiffConfig(masker=masker_name, mask_weights=weights))  # type: ignore[arg-type]
            counts = np.zeros(3)  # tp, fp, fn
            halves = np.zeros((2, 3))
            ms: list[dict[str, float]] = []
            for j, image in enumerate(images):
                r = int(refs[j])
                truth = own[j] if ref_masks else own[j] | other[j]
                if r < 0:
                    masker.reset()
                    pred = np.zeros(truth.shape, bool)
                else:
                    ref = frames[r]
                    rm = frames.mask(r, ref.shape[:2]) if ref_masks else None
                    res = masker(image, ref, rm)
                    assert res is not None
                    pred = res.mask
                    ms.append(res.ms)
                c = [(pred & truth).sum(), (pred & ~truth).sum(), (~pred & truth).sum()]
                counts += c
                halves[int(j >= len(images) // 2)] += c
            rows[label] = {
                **_scores(counts),
                "iou_choose": _scores(halves[0])["iou"],
                "iou_check": _scores(halves[1])["iou"],
                "truth": "query objects" if ref_masks else "query ∪ reference objects",
                "ms": {k: statistics.median([m[k] for m in ms]) for k in ms[0]} if ms else {},
            }
        if mediapipe_available():
            seg = PersonSegmenter(PersonConfig())
            counts = np.zeros(3)
            for j, image in enumerate(images):
                pred = seg(np.ascontiguousarray(image[:, :, ::-1]))
                truth = own[j]
                counts += [(pred & truth).sum(), (pred & ~truth).sum(), (~pred & truth).sum()]
            seg.close()
            tp, fp, fn = counts
            rows["person detector (mediapipe)"] = {
                "iou": tp / max(tp + fp + fn, 1),
                "precision": tp / max(tp + fp, 1),
                "recall": tp / max(tp + fn, 1),
                "truth": "query objects",
            }
        else:
            rows["person detector (mediapipe)"] = {"note": "persons extra not installed"}
        out[q] = rows
    return out


# ---- 2. fill ----------------------------------------------------------------------------------

FILL_METHODS = (
    "reference",
    "reference, plain alignment (before §16.5)",
    "reference, 3 views 3 apart",
    "reference, 3 views 3 apart, smooth gain",
    "reference, no reference masks",
    "telea",
    "shiftmap",
    "fsr",
    "mdfb",
    "deepgin",
)
# the reference variants beside the default ReferenceFillConfig (overrides of its fields)
REFERENCE_VARIANTS: dict[str, dict[str, Any]] = {
    "reference": {},
    "reference, 3 views 3 apart": {"views": 3, "view_step": 3},
    "reference, 3 views 3 apart, smooth gain": {"views": 3, "view_step": 3, "harmonize": "smooth"},
    "reference, no reference masks": {},
    "reference, plain alignment (before §16.5)": {"align": {}},
    # tuning only (--fill-methods), not in the report's table
    "reference, smooth gain": {"harmonize": "smooth"},
    "reference, colour gain": {"harmonize": "colour"},
    "reference, 3 views 1 apart": {"views": 3, "view_step": 1},
    "reference, 3 views 6 apart": {"views": 3, "view_step": 6},
    "reference, 5 views 2 apart": {"views": 5, "view_step": 2},
    "reference, 5 views 3 apart": {"views": 5, "view_step": 3},
    "reference, membrane hole flow": {"align": {"hole_flow": "membrane"}},
    "reference, membrane hole flow, margin 6": {
        "align": {"hole_flow": "membrane", "hole_margin_px": 6}
    },
    "reference, ECC": {"align": {"ecc": True}},
    "reference, ECC, membrane hole flow, margin 6": {
        "align": {"ecc": True, "hole_flow": "membrane", "hole_margin_px": 6}
    },
    "reference, edge hole flow": {"align": {"hole_flow": "edge"}},
    "reference, ECC, margin 6": {"align": {"ecc": True, "hole_margin_px": 6}},
    "reference, ECC, edge hole flow, margin 10": {
        "align": {"ecc": True, "hole_flow": "edge", "hole_margin_px": 10}
    },
    "reference, ECC, edge hole flow, margin 6": {
        "align": {"ecc": True, "hole_flow": "edge", "hole_margin_px": 6}
    },
    "reference, alignment at 640 px, ECC, membrane, margin 12": {
        "align": {"width": 640, "ecc": True, "hole_flow": "membrane", "hole_margin_px": 12}
    },
    "reference, 3 views 3 apart, best band first": {
        "views": 3,
        "view_step": 3,
        "primary_first": False,
    },
}


def variant_config(base: Any, name: str) -> Any:
    """``base`` (a ``ReferenceFillConfig``) with the overrides of variant ``name``. A variant
    with the key ``align`` gets the *plain* ``AlignConfig()`` with those overrides (so the
    names stay true whatever the fill's default alignment is); the others keep ``base``'s."""
    from dataclasses import replace

    from tubeloc.clean.align import AlignConfig

    overrides = dict(REFERENCE_VARIANTS[name])
    if "align" in overrides:
        overrides["align"] = replace(AlignConfig(), **overrides["align"])
    return replace(base, **overrides)


def fill_quality(
    data: Path,
    route: Any,
    queries: list[str],
    per_query: int,
    grid: Path,
    methods: tuple[str, ...] = FILL_METHODS,
    part: str = "all",
) -> dict[str, Any]:
    """PSNR / SSIM of ``methods`` on ``per_query`` frames per query (evenly spread over the
    frames whose true mask covers 1–35 % of the image); ``part`` ``even`` / ``odd`` keeps every
    other of them (a tuning half and a check half), ``all`` all."""
    from tubeloc.clean.fill import ReferenceFill
    from tubeloc.clean.frames import ReferenceFrames
    from tubeloc.clean.stream import neighbour_views
    from tubeloc.inpaint.api import inpaint
    from tubeloc.inpaint.metrics import psnr, ssim

    frames = ReferenceFrames(route)
    base = ReferenceFill().config
    fillers = {
        m: ReferenceFill(variant_config(base, m)) for m in methods if m in REFERENCE_VARIANTS
    }
    scores: dict[str, dict[str, list[float]]] = {
        m: {"psnr_hole": [], "psnr": [], "ssim_hole": [], "ssim": []} for m in methods
    }
    seconds: dict[str, list[float]] = {m: [] for m in methods}
    examples: list[list[np.ndarray]] = []
    for q in queries:
        images = _read(data / q)
        own = [m > 127 for m in _read(data / "truth" / q / "masks", cv2.IMREAD_GRAYSCALE)]
        background = _read(data / "truth" / q / "background")
        gt = _gt(data / "gt" / f"{q}.csv")
        ratio = np.array([m.mean() for m in own])
        eligible = np.flatnonzero((ratio > 0.01) & (ratio < 0.35) & (gt >= 0))
        picks = eligible[np.linspace(0, len(eligible) - 1, per_query).round().astype(int)]
        if part != "all":
            picks = picks[(0 if part == "even" else 1) :: 2]
        for j in picks:
            hole = cv2.dilate(own[j].astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            image, truth = images[j], background[j]
            r = int(gt[j])
            row = [image]
            for m in methods:
                t0 = time.perf_counter()
                if m in fillers:
                    cfg = fillers[m].config
                    views, view_masks = neighbour_views(frames, r, cfg.views, cfg.view_step)
                    if m.endswith("no reference masks"):
                        view_masks = [None] * len(views)
                    out = fillers[m](image, hole, views, view_masks).image
                else:
                    out = inpaint(image[:, :, ::-1].copy(), hole, model=m)[:, :, ::-1]
                seconds[m].append(time.perf_counter() - t0)
                a, b = out[:, :, ::-1].astype(np.float32) / 255, truth[:, :, ::-1] / 255.0
                ys, xs = np.nonzero(hole)
                box = (
                    slice(max(ys.min() - 8, 0), ys.max() + 9),
                    slice(max(xs.min() - 8, 0), xs.max() + 9),
                )
                scores[m]["psnr_hole"].append(psnr(a, b.astype(np.float32), hole))
                scores[m]["psnr"].append(psnr(a, b.astype(np.float32)))
                scores[m]["ssim"].append(ssim(a, b.astype(np.float32)))
                scores[m]["ssim_hole"].append(
                    ssim(np.ascontiguousarray(a[box]), np.ascontiguousarray(b[box], np.float32))
                )
                if m in ("reference", "telea", "shiftmap", "mdfb", "deepgin"):
                    row.append(out)
            row.append(truth)
            if (len(examples) < 6 and j == picks[len(picks) // 2]) or len(examples) < 2:
                overlay = image.copy()
                overlay[hole] = (0.5 * overlay[hole] + [0, 0, 127]).astype(np.uint8)
                row[0] = overlay
                examples.append(
                    [cv2.resize(x, (320, 240), interpolation=cv2.INTER_AREA) for x in row]
                )
    if examples:
        cv2.imwrite(str(grid), np.concatenate([np.concatenate(r, 1) for r in examples], 0))
    summary = {
        m: {
            **{k: float(np.mean(v)) for k, v in s.items()},
            "s_per_frame": statistics.median(seconds[m]),
            "n": len(s["psnr"]),
        }
        for m, s in scores.items()
    }
    return summary


# ---- 3. localization --------------------------------------------------------------------------


def precision(reported: np.ndarray, scores: np.ndarray, gt: Any, tol: int = 2) -> float:
    from tubeloc.eval.metrics import sweep

    return sweep(reported, scores, gt, tol).precision_at_full_recall


def localization(
    route: Any,
    method: str,
    query: Path,
    gt: Any,
    maskers: tuple[str, ...] = ("threshold",),
    weights: str = "",
) -> dict[str, Any]:
    from tubeloc.clean.frames import ReferenceFrames
    from tubeloc.clean.mapdiff import MapDiffConfig
    from tubeloc.clean.stream import CleanLocalizer
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher

    frames = list(open_source(query))
    plain = create_matcher(method, {})
    plain.reset(route)
    t0 = time.perf_counter()
    raw = [plain.step(f.image) for f in frames]
    raw_ms = (time.perf_counter() - t0) * 1e3 / len(frames)
    runs: dict[str, list[Any]] = {"without": raw}
    out: dict[str, Any] = {}
    for masker in maskers:
        loc = CleanLocalizer(
            route,
            lambda: create_matcher(method, {}),
            reference_frames=ReferenceFrames(route),
            mapdiff=MapDiffConfig(masker=masker, mask_weights=weights),  # type: ignore[arg-type]
        )
        loc.reset()
        suffix = "" if masker == "threshold" else f" [{masker}]"
        runs[f"with --clean mapdiff{suffix}"] = [loc.step(f.image) for f in frames]
        out[f"clean_ms{suffix}"] = loc.cost_summary()
    for name, ms in runs.items():
        rep = np.array([m.ref_index for m in ms])
        sc = np.array([m.score for m in ms], np.float64)
        out[name] = precision(rep, sc, gt)
    out["ms_per_frame_without"] = raw_ms
    return out


# ---- 4. cost ----------------------------------------------------------------------------------


def cost(
    data: Path, route: Any, query: str, n: int, maskers: tuple[str, ...] = ("threshold",)
) -> dict[str, Any]:
    from tubeloc.clean.fill import ReferenceFill
    from tubeloc.clean.frames import ReferenceFrames
    from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker
    from tubeloc.clean.stream import neighbour_views
    from tubeloc.inpaint.api import inpaint

    single_thread()
    frames = ReferenceFrames(route)
    images = _read(data / query)
    gt = _gt(data / "gt" / f"{query}.csv")
    masker, filler = MapDiffMasker(), ReferenceFill()
    learned = None
    if "learned" in maskers:
        import torch

        torch.set_num_threads(1)
        learned = MapDiffMasker(MapDiffConfig(masker="learned"))
    split: dict[str, list[float]] = {}
    picks = np.flatnonzero(gt >= 0)[:n]
    for j in picks:
        ref = frames[int(gt[j])]
        t0 = time.perf_counter()
        res = masker(images[j], ref)
        t1 = time.perf_counter()
        assert res is not None
        hole = (
            res.mask
            if res.mask.any()
            else np.pad(np.ones((60, 80), bool), ((200, 220), (280, 280)))
        )
        views, view_masks = neighbour_views(
            frames, int(gt[j]), filler.config.views, filler.config.view_step
        )
        filled = filler(images[j], hole, views, view_masks)
        t2 = time.perf_counter()
        inpaint(images[j][:, :, ::-1].copy(), hole, model="telea")
        t3 = time.perf_counter()
        if learned is not None:
            lres = learned(images[j], ref)
            t4 = time.perf_counter()
            assert lres is not None
            for a, b in {**lres.ms, "total": (t4 - t3) * 1e3}.items():
                split.setdefault(f"mask (learned).{a}", []).append(b)
        for k, v in {
            **{f"mask.{a}": b for a, b in res.ms.items()},
            **{f"fill.{a}": b for a, b in filled.ms.items()},
            "mask": (t1 - t0) * 1e3,
            "fill (reference)": (t2 - t1) * 1e3,
            "fill (telea)": (t3 - t2) * 1e3,
            "mask + reference fill": (t2 - t0) * 1e3,
        }.items():
            split.setdefault(k, []).append(v)
    h, w = images[0].shape[:2]
    return {
        "size": f"{w}x{h}",
        "frames": len(picks),
        **{k: statistics.median(v) for k, v in split.items()},
    }


# ---- report -----------------------------------------------------------------------------------


def report(results: dict[str, Any]) -> str:
    lines = [
        "#### Scene cleaning in the loop (`benchmarks/clean_quality.py`)",
        "",
        f"Machine: {results['machine']}. Commit: {results['commit']}. "
        f"Date: {results['date']}. Data: {results['data']}. Wall time {results['seconds']:.0f} s.",
        "",
        "Mask quality (pixel IoU / precision / recall over every query frame):",
        "",
    ]
    rows = []
    for q, r in results["masks"].items():
        for label, v in r.items():
            if "iou" in v:
                rows.append(
                    [
                        q,
                        label,
                        v["truth"],
                        v["iou"],
                        v["precision"],
                        v["recall"],
                        v.get("iou_choose", ""),
                        v.get("iou_check", ""),
                    ]
                )
            else:
                rows.append([q, label, "", v["note"], "", "", "", ""])
    lines += [
        table(
            ["query", "masks", "truth", "IoU", "precision", "recall", "IoU choose", "IoU check"],
            rows,
        ),
        "",
    ]
    lines += ["Fill quality inside the true query masks (dilated 2 px) and on the whole image:", ""]
    rows = [
        [m, v["psnr_hole"], v["psnr"], v["ssim_hole"], v["ssim"], v["s_per_frame"], v["n"]]
        for m, v in results["fill"].items()
    ]
    lines += [
        table(
            [
                "method",
                "PSNR hole",
                "PSNR image",
                "SSIM hole box",
                "SSIM image",
                "s/frame",
                "frames",
            ],
            rows,
        ),
        "",
    ]
    lines += ["Localization, precision at full recall, tolerance 2:", ""]
    rows = []
    for data_name, per in results["localization"].items():
        for method, v in per.items():
            rows.append(
                [
                    data_name,
                    method,
                    v["without"],
                    v["with --clean mapdiff"],
                    v.get("with --clean mapdiff [learned]", ""),
                    v["ms_per_frame_without"],
                    v["clean_ms"].get("total", float("nan")),
                    v.get("clean_ms [learned]", {}).get("total", ""),
                ]
            )
    lines += [
        table(
            [
                "data",
                "method",
                "without",
                "with --clean mapdiff",
                "with, learned mask",
                "ms/frame without",
                "ms/frame with",
                "ms/frame with, learned",
            ],
            rows,
        ),
        "",
    ]
    c = results["cost"]
    lines += [
        f"Cost per frame at {c['size']} on one core (medians over {c['frames']} frames, ms):",
        "",
    ]
    lines += [
        table(["step", "ms"], [[k, v] for k, v in c.items() if k not in ("size", "frames")]),
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--data", type=Path, default=None, help="occluded dataset (rendered if missing)")
    p.add_argument("--length", type=float, default=150.0, help="street length when rendering")
    p.add_argument("--fill-frames", type=int, default=5, help="fill examples per query")
    p.add_argument("--cost-frames", type=int, default=10)
    p.add_argument(
        "--skip",
        default="",
        help="comma list of parts to skip (masks, fill, localization, gardens, cost)",
    )
    p.add_argument(
        "--fill-only",
        action="store_true",
        help="only the fill part (tuning): results in fill.json, nothing else measured",
    )
    p.add_argument(
        "--fill-part",
        choices=("all", "even", "odd"),
        default="all",
        help="every other fill frame (a tuning half and a check half; default all)",
    )
    p.add_argument(
        "--fill-methods", default=";".join(FILL_METHODS), help="fill methods, separated by ;"
    )
    p.add_argument(
        "--mask-models",
        default="threshold,learned",
        help="map-difference maskers to measure, comma list (threshold, learned)",
    )
    p.add_argument("--mask-weights", default="", help="learned masker weights (default shipped)")
    p.add_argument(
        "--masks-only", action="store_true", help="only the mask part: results in masks.json"
    )
    args = p.parse_args(argv)
    maskers = tuple(m.strip() for m in args.mask_models.split(",") if m.strip())
    methods = tuple(m.strip() for m in args.fill_methods.split(";") if m.strip())
    known = list(dict.fromkeys([*FILL_METHODS, *REFERENCE_VARIANTS]))
    unknown = [m for m in methods if m not in known]
    if unknown:
        p.error(f"--fill-methods: unknown {unknown}; choose from {known}")
    t_start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    data = render(args.data or args.out / "occluded", args.length)
    from tubeloc.io.groundtruth import read_ground_truth, synchronized

    queries = ["day", "dusk"]
    masks = data / "truth" / "reference" / "masks"
    route_nn = build(data / "reference", "nn", masks, args.out)
    results: dict[str, Any] = {
        "machine": machine(),
        "commit": git_hash(),
        "date": time.strftime("%Y-%m-%d"),
        "data": f"synth preset occluded, {args.length:g} m, 640x480",
    }
    if args.fill_only:
        fill = fill_quality(
            data,
            route_nn,
            queries,
            args.fill_frames,
            args.out / f"fill_grid_{args.fill_part}.png",
            methods,
            args.fill_part,
        )
        text = json.dumps({**results, "part": args.fill_part, "fill": fill}, indent=1)
        tmp = args.out / f"fill_{args.fill_part}.json.tmp"
        tmp.write_text(text)
        tmp.replace(args.out / f"fill_{args.fill_part}.json")
        print(text)
        return 0
    results["masks"] = (
        {}
        if "masks" in args.skip
        else mask_quality(data, route_nn, queries, maskers, args.mask_weights)
    )
    print(json.dumps(results["masks"], indent=1), file=sys.stderr)
    if args.masks_only:
        save_json(args.out, "masks.json", results, t_start)
        return 0
    results["fill"] = (
        {}
        if "fill" in args.skip
        else fill_quality(
            data, route_nn, queries, args.fill_frames, args.out / "fill_grid.png", methods
        )
    )
    print(json.dumps(results["fill"], indent=1), file=sys.stderr)
    loc: dict[str, Any] = {}
    for q in queries if "localization" not in args.skip else ():
        n_ref = len(list((data / "reference").glob("frame_*.png")))
        n_q = len(list((data / q).glob("frame_*.png")))
        gt = read_ground_truth(data / "gt" / f"{q}.csv", n_q, n_ref)
        per = {}
        for method in ("nn", "fmpr"):
            route = (
                route_nn if method == "nn" else build(data / "reference", "fmpr", masks, args.out)
            )
            per[method] = localization(route, method, data / q, gt, maskers, args.mask_weights)
        loc[f"busy street, {q} query"] = per
    if "gardens" not in args.skip and "localization" not in args.skip and GP.is_dir():
        per = {}
        for method in ("nn", "fmpr"):
            route = build(GP / "day_left", method, None, args.out)
            per[method] = localization(
                route, method, GP / "day_right", synchronized(200, 200), maskers, args.mask_weights
            )
        loc["GardensPoint day_left → day_right"] = per
    results["localization"] = loc
    print(json.dumps(loc, indent=1), file=sys.stderr)
    results["cost"] = (
        {"size": "-", "frames": 0}
        if "cost" in args.skip
        else cost(data, route_nn, "day", args.cost_frames, maskers)
    )
    results["seconds"] = time.perf_counter() - t_start
    (args.out / "results.json").write_text(json.dumps(results, indent=1, default=float))
    text = report(results)
    (args.out / "results.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
