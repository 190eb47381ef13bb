"""Issue 14 acceptance: maps of two experiences against maps of one, every method.

* GardensPoint: night_right localized against day_left, day_right, day_left + day_right (the
  second experience placed by ``--gt synchronized``) and day_left + day_right self-aligned (placed
  by localizing it against the day_left map: fmpr on the FMPR map, tubing on the plain map; frames
  below the aligning matcher's floor get no place).
* Synthetic (preset ``small``): night_stops against the day reference, and against the day
  reference + the dusk_stops rendering of the same route (placed by its ground-truth file).

* ``--choose-seeds 1,2``: the choosing set of the fusion rule: synthetic routes of other seeds,
  four pairs of (experience added to the day reference, query) (``CHOOSING_PAIRS``).

Every method of ``tubeloc.match.MATCHERS`` (or ``--methods``) runs on the map of its builder, for
each combination of ``--select`` (the defaults; one track per experience chosen by recent or
frame score; fusion inside the matcher with a rule); the metrics are the eval harness's
(precision at full recall and Recall@1, tolerance ±2). Usage::

    PYTHONPATH=src python benchmarks/experiences.py [--data-root ../shared/data]
        [--cache benchmarks/.cache] [--skip-synthetic] [--skip-gardens] [--choose-seeds 1,2]
        [--methods fmpr,seqslam] [--select default,recent,frame,fuse:mix]
        [--out out/experiences.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from _common import REPO, git_hash, machine

# (experience added to the day reference, query) of the choosing set (--choose-seeds)
CHOOSING_PAIRS = [
    ("dusk_stops", "night_stops"),
    ("night_stops", "dusk_stops"),
    ("winter_offset", "day_varying"),
    ("day_varying", "winter_offset"),
]


def _maps_of(source: Any, matchers: dict[str, Any], cache: Path, tag: str) -> dict[str, Any]:
    """One map per builder ({builder: RouteMap}) of ``source`` (kept in ``cache``)."""
    from tubeloc.route.builders import build_maps, builder_of
    from tubeloc.route.routemap import RouteMap

    kinds = sorted({builder_of(m) for m in matchers.values()})
    files = {k: cache / f"{tag}_{k}.tlmap" for k in kinds}
    if all(f.is_file() for f in files.values()):
        cached = {k: RouteMap.load(f) for k, f in files.items()}
        if all(
            cached[builder_of(m)].has_descriptors(d.key)
            for m in matchers.values()
            for d in m.descriptors
        ):
            return cached  # (a map cached by a run of other methods may lack some)
    built = build_maps(source, matchers)
    out = {builder_of(m): built[n] for n, m in matchers.items()}
    for k, route in out.items():
        route.save(files[k], overwrite=True)
    return out


def _combined(base: Any, sub: Any, place: Any, name: str, info: dict[str, Any]) -> Any:
    from tubeloc.route.routemap import RouteMap

    multi = RouteMap(
        base.frames, dict(base.descriptor_sets), list(base.keyframes), dict(base.arrays),
        dict(base.meta),
    )  # fmt: skip
    multi.add_experience(sub, place, name, info=info)
    return multi


def _middle(gt: Any) -> Any:
    """The middle accepted reference frame of each query frame of ``gt`` (-1: none)."""
    import numpy as np

    o, v = gt.offsets, gt.values
    return np.array(
        [v[(o[q] + o[q + 1]) // 2] if o[q + 1] > o[q] else -1 for q in range(len(o) - 1)]
    )


def _self_aligned(
    base: Any, sub: Any, source: Any, builder: str, truth: Any = None
) -> tuple[Any, dict[str, Any]]:
    from tubeloc.match import create_matcher, default_min_confidence
    from tubeloc.match.experiences import localize_for_alignment, places_from_answers

    method = "fmpr" if builder == "fmpr" else "tubing"
    matcher = create_matcher(method)
    answers = localize_for_alignment(matcher, base, source)
    place, stats = places_from_answers(
        base, sub, answers, default_min_confidence(matcher.config), False
    )
    # how right the alignment is (GardensPoint is synchronized: place i is frame i)
    fi = sub.frames.frame_index
    want = fi if truth is None else truth[fi]
    ok = place >= 0
    right = abs(place[ok] - want[ok]) <= 2
    stats["correct_within_2"] = float(right.mean()) if ok.any() else 0.0
    stats["method"] = method
    return place, stats


def _evaluate(
    reference: Any, query: Any, gt: Any, route: Any, methods: list[str], select: str
) -> dict:
    from tubeloc.eval.run import evaluate

    ov: dict[str, dict[str, Any]]
    if select == "default":  # every matcher's default (experiences.combine=auto)
        ov = {}
    elif select.startswith("fuse"):  # fuse:RULE, one track on fused evidence (fmpr, seqslam)
        ov = {"experiences": {"combine": "fuse", "fuse": select.partition(":")[2] or "mix"}}
    else:  # one track per experience, chosen by select=recent|frame
        ov = {"experiences": {"combine": "select", "select": select}}
    run = evaluate(
        reference, query, gt, methods, overrides=ov, route_map=route, init_starts=0, plots=False
    )
    out = {}
    for name, m in run.metrics["methods"].items():
        out[name] = {
            "p_at_r1_2": m["precision_at_full_recall"]["2"],
            "r1_2": m["recall_at_k"]["1"],
            "auc_2": m["auc"]["2"],
            "ms": m["ms_per_frame"]["median"],
        }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--skip-gardens", action="store_true")
    ap.add_argument("--out", type=Path, default=REPO / "out" / "experiences.json")
    ap.add_argument(
        "--select",
        default="default,recent,frame,fuse:mix",
        help="combinations to run: default (experiences.combine=auto: each matcher's own), "
        "recent / frame (combine=select with that select) and fuse:RULE (combine=fuse, "
        "experiences.fuse=RULE; matchers without fusion select)",
    )
    ap.add_argument(
        "--choose-seeds",
        default="",
        help="also run the fusion rule's choosing set: synthetic routes of these seeds (e.g. 1,2)",
    )
    ap.add_argument(
        "--choose-self-aligned",
        action="store_true",
        help="the choosing set also adds each experience placed by localizing it (no ground truth)",
    )
    ap.add_argument("--methods", default="", help="comma-separated matchers (default: all)")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO / "src"))
    from tubeloc.io.frames import open_source
    from tubeloc.io.groundtruth import read_ground_truth, synchronized
    from tubeloc.match import MATCHERS, create_matcher
    from tubeloc.route.build import places_from_ground_truth, places_synchronized
    from tubeloc.route.builders import builder_of

    names = sorted(args.methods.split(",")) if args.methods else sorted(MATCHERS.names())
    matchers = {n: create_matcher(n) for n in names}
    # the maps are built for the self-aligned case's aligner too (tubing on a plain map)
    builds = {**matchers, "tubing": create_matcher("tubing")}
    by_builder: dict[str, list[str]] = {}
    for n, m in matchers.items():
        by_builder.setdefault(builder_of(m), []).append(n)
    results: dict[str, Any] = {
        "machine": machine(),
        "commit": git_hash(),
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
    }
    t_start = time.time()

    def run_cases(cases: dict[str, dict[str, Any]], query: Any, gt: Any) -> dict[str, Any]:
        table: dict[str, Any] = {}
        for label, case in cases.items():
            multi = any(m.n_experiences > 1 for m in case["maps"].values())
            for select in args.select.split(",") if multi else ["-"]:
                row = f"{label} [{select}]" if multi else label
                table[row] = {"info": case.get("info", {})}
                for builder, methods in by_builder.items():
                    table[row].update(
                        _evaluate(
                            case["reference"], query, gt, case["maps"][builder], methods,
                            "default" if select == "-" else select,
                        )
                    )  # fmt: skip
                print(row, json.dumps(table[row]), flush=True)
        return table

    if not args.skip_gardens:
        gp = args.data_root / "vpr" / "gardens_point"
        left, right = open_source(gp / "day_left"), open_source(gp / "day_right")
        night = open_source(gp / "night_right")
        gt = synchronized(len(night), len(left))
        cache = args.cache / "experiences"
        cache.mkdir(parents=True, exist_ok=True)
        m_left = _maps_of(left, builds, cache, "gp_day_left")
        m_right = _maps_of(right, builds, cache, "gp_day_right")
        sync = {b: places_synchronized(m_left[b], m_right[b]) for b in m_left}
        aligned = {b: _self_aligned(m_left[b], m_right[b], right, b) for b in m_left}
        cases = {
            "day_left": {"reference": left, "maps": m_left},
            "day_right": {"reference": right, "maps": m_right},
            "day_left + day_right (--gt synchronized)": {
                "reference": left,
                "maps": {
                    b: _combined(m_left[b], m_right[b], sync[b], "day_right", {}) for b in m_left
                },
            },
            "day_left + day_right (self-aligned)": {
                "reference": left,
                "maps": {
                    b: _combined(m_left[b], m_right[b], aligned[b][0], "day_right", aligned[b][1])
                    for b in m_left
                },
                "info": {b: aligned[b][1] for b in m_left},
            },
        }
        results["gardens_point_night_right"] = run_cases(cases, night, gt)
    if not args.skip_synthetic:
        from tubeloc.io.dataset import load_manifest
        from tubeloc.synth.route import preset, write_dataset

        folder = args.cache / "synth_small"
        if not (folder / "manifest.toml").is_file():
            write_dataset(preset("small"), folder, seed=0)
        ds = load_manifest(folder / "manifest.toml")
        ref, dusk, night = ds.open("reference"), ds.open("dusk_stops"), ds.open("night_stops")
        gt = ds.ground_truth(ds.pair("reference", "night_stops"), ref, night)
        dusk_gt = read_ground_truth(folder / "gt" / "dusk_stops.csv", len(dusk), len(ref))
        cache = args.cache / "experiences"
        cache.mkdir(parents=True, exist_ok=True)
        m_ref = _maps_of(ref, matchers, cache, "small_reference")
        m_dusk = _maps_of(dusk, matchers, cache, "small_dusk_stops")
        cases = {
            "day": {"reference": ref, "maps": m_ref},
            "day + dusk (gt file)": {
                "reference": ref,
                "maps": {
                    b: _combined(
                        m_ref[b],
                        m_dusk[b],
                        places_from_ground_truth(m_ref[b], m_dusk[b], dusk_gt),
                        "dusk_stops",
                        {},
                    )
                    for b in m_ref
                },
            },
        }
        results["synthetic_small_night_stops"] = run_cases(cases, night, gt)
    for seed in [int(v) for v in args.choose_seeds.split(",") if v]:
        # the choosing set of the fusion rule (results §12.4): other synthetic routes, other
        # pairs of experience and query; neither acceptance set
        from tubeloc.io.dataset import load_manifest
        from tubeloc.synth.route import preset, write_dataset

        folder = args.cache / f"synth_small_seed{seed}"
        if not (folder / "manifest.toml").is_file():
            write_dataset(preset("small"), folder, seed=seed)
        ds = load_manifest(folder / "manifest.toml")
        ref = ds.open("reference")
        cache = args.cache / "experiences"
        cache.mkdir(parents=True, exist_ok=True)
        m_ref = _maps_of(ref, matchers, cache, f"small{seed}_reference")
        for extra, query_name in CHOOSING_PAIRS:
            src, qsrc = ds.open(extra), ds.open(query_name)
            gt_extra = read_ground_truth(folder / "gt" / f"{extra}.csv", len(src), len(ref))
            gt_q = read_ground_truth(folder / "gt" / f"{query_name}.csv", len(qsrc), len(ref))
            m_extra = _maps_of(src, matchers, cache, f"small{seed}_{extra}")
            cases = {
                "day": {"reference": ref, "maps": m_ref},
                f"day + {extra} (gt file)": {
                    "reference": ref,
                    "maps": {
                        b: _combined(
                            m_ref[b], m_extra[b],
                            places_from_ground_truth(m_ref[b], m_extra[b], gt_extra), extra, {},
                        )
                        for b in m_ref
                    },
                },
            }  # fmt: skip
            if args.choose_self_aligned:
                truth = _middle(gt_extra)
                aligned = {b: _self_aligned(m_ref[b], m_extra[b], src, b, truth) for b in m_ref}
                cases[f"day + {extra} (self-aligned)"] = {
                    "reference": ref,
                    "maps": {
                        b: _combined(m_ref[b], m_extra[b], aligned[b][0], extra, aligned[b][1])
                        for b in m_ref
                    },
                    "info": {b: aligned[b][1] for b in m_ref},
                }
            key = f"choose_seed{seed}_{extra}_{query_name}"
            results[key] = run_cases(cases, qsrc, gt_q)
    results["seconds"] = round(time.time() - t_start, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
