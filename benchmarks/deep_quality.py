"""The deep variant's tables (source tables 3.5–3.7 in spirit; issue 4, item 6).

Runs ``tubeloc.eval.run.evaluate`` (the harness of ``tubeloc eval``) for these methods:

* ``ours*``: ``tubing`` over the learned descriptor (``--descriptor``, ``calc`` when registered);
* ``ours``: ``nn`` (single nearest neighbour) over the same descriptor;
* ``CALC-style``: ``nn`` over the warp-only model (``--warp-set``, e.g. ``calc.weights=warp``),
  and ``tubing`` over it (is the gain the tubing's or the pairs'?); skipped when the descriptor
  is not ``calc``;
* ``raw low-res``: ``nn`` over ``lowres`` (the source's "downsampled image"), and ``tubing`` over
  ``lowres`` (what the tubing adds to a hand-made descriptor);
* ``untrained``: ``nn`` and ``tubing`` over the untrained network of the learned descriptor
  (``--untrained-set``, default ``calc.weights=random``: the shipped ``calc_random``, the seed-0
  LCN network — issue 13's "beats its own untrained network"); skipped when not ``calc``;
* ``fmpr`` (its defaults: known start, the belief tracker) over the learned descriptor
  (``fmpr.descriptor``), over the untrained network, and over its own ``lowres`` (issue 13's
  "or FMPR's tracker, once it accepts other descriptors"; variants ``fmpr``,
  ``fmpr_untrained``, ``fmpr_lowres``);
* ``SeqSLAM`` (its defaults) and ``SeqSLAM (peer settings)`` (``seqslam_peer``, the C++ peer's
  settings), ``ABLE-M`` with ``l = 1`` and the longest ``l`` that fits
  (``min(300, n_query // 2)``: the source's longest, or half the query sequence);
* the literal readings of the two ambiguous formulas (``tubing.ratio=literal``,
  ``tubing.fade=literal``), the plain cosine (``tubing.center=none``) and the centring on the
  map's mean alone (``tubing.center=mean``, the default before ``domain``).

Methods that share a registry name run in separate ``evaluate`` calls (each builds its own
reference map from the same frames). Data: GardensPoint test half (frames 100–199 of reference
and query; the shipped ``calc`` models saw frames 0–99 only) for the three pairings, the same
pairings in full, Corridor, and the synthetic ``demo`` street (day with varying speed, dusk and
night with stops). Metrics: max F1 at tolerance 5 under convention (B) (the source's tables),
precision at full recall at tolerance 2, initialization precision (10 seeded starts, tolerance
5) and mean frames needed, median ms per frame split into extraction and search. Every figure
carries its bootstrap 95 % interval (``benchmarks/_bootstrap.py``): over queries for max F1 and
precision at full recall, over the starts for the initialization precision; a mean over data
sets is the mean of the sets' draws. ``--variants`` runs a subset of the rows (e.g.
``main,untrained``). Run::

    .venv/bin/python benchmarks/deep_quality.py [--descriptor calc] [--warp-set calc.weights=warp]
        [--data-root ../shared/data] [--cache benchmarks/.cache] [--skip-synthetic]
        [--only gp_test] [--variants main,untrained] [--untrained-set calc.weights=random]
        [--out out/deep_quality.md]   # also writes the .json beside

``--descriptor lowres`` (or ``hog_calc``) runs the same tables without the learned model.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import _bootstrap as bs
from _common import REPO, command_line, header, machine, single_thread, table

TOL = 5
TOL_PFR = 2  # precision at full recall: VPR-Bench's GardensPoint tolerance
# issue 13's initialization target: the mean over *all* the deep_quality sets (10 starts, +-5)
# at least 0.10 above the best mean of the time (0.67), with a mean of at most 30 frames
ALL_SETS = 10  # GardensPoint test half x 3, full x 3, Corridor, synthetic x 3
INIT_TARGET, INIT_FRAMES_TARGET = 0.77, 30.0


def _variants(
    desc: str, warp_set: list[str], n_query: int, untrained_set: list[str] | None = None
) -> list[tuple[str, list[str], dict]]:
    """``(variant id, methods, overrides)`` of the evaluate calls for one dataset."""
    long_l = max(1, min(300, n_query // 2))
    out: list[tuple[str, list[str], dict]] = [
        (
            "main",
            ["tubing", "nn", "seqslam", "seqslam_peer", "ablem"],
            {"tubing": {"descriptor": desc}, "nn": {"descriptor": desc}, "ablem": {"length": 1}},
        ),
        (
            "lowres",
            ["nn", "tubing", "ablem"],
            {
                "nn": {"descriptor": "lowres"},
                "tubing": {"descriptor": "lowres"},
                "ablem": {"length": long_l},
            },
        ),
        # FMPR's tracker (its default: known start, belief tracker) over the learned descriptor
        # and over its own lowres (the FMPR baseline); issue 13's "or FMPR's tracker"
        ("fmpr", ["fmpr"], {"fmpr": {"descriptor": desc}}),
        ("fmpr_lowres", ["fmpr"], {}),
        ("ratio_literal", ["tubing"], {"tubing": {"descriptor": desc, "ratio": "literal"}}),
        ("fade_literal", ["tubing"], {"tubing": {"descriptor": desc, "fade": "literal"}}),
        ("center_none", ["tubing"], {"tubing": {"descriptor": desc, "center": "none"}}),
        ("center_mean", ["tubing"], {"tubing": {"descriptor": desc, "center": "mean"}}),
    ]
    if desc == "lowres":  # ours / ours* already run on lowres: only the long ABLE-M is new
        out[1] = ("lowres", ["ablem"], {"ablem": {"length": long_l}})
        out = [v for v in out if v[0] != "fmpr"]  # = fmpr_lowres
    # other calc models (nn and tubing over each): the warp-only one, the untrained network
    for variant, sets in (("warp", warp_set), ("untrained", untrained_set or [])):
        if desc != "calc" or not sets:
            continue
        from tubeloc.config import parse_overrides

        ov = {k: dict(v) for k, v in parse_overrides(sets).items()}
        if _usable("calc", **ov.get("calc", {})):
            ov["nn"] = {"descriptor": "calc"}
            ov["tubing"] = {"descriptor": "calc"}
            out.insert(1, (variant, ["nn", "tubing"], ov))
            if variant == "untrained":  # FMPR's tracker over the untrained network too
                fm = {k: dict(v) for k, v in ov.items() if k not in ("nn", "tubing")}
                fm["fmpr"] = {"descriptor": "calc"}
                out.insert(2, ("fmpr_untrained", ["fmpr"], fm))
    return out


def _label(variant: str, method: str, desc: str) -> str | None:
    labels = {
        ("main", "tubing"): f"ours* (tubing + {desc})",
        ("main", "nn"): f"ours (nn + {desc})",
        ("main", "seqslam"): "SeqSLAM",
        ("main", "seqslam_peer"): "SeqSLAM (peer settings)",
        ("untrained", "nn"): "untrained (nn + calc untrained)",
        ("untrained", "tubing"): "tubing + untrained (calc untrained)",
        ("main", "ablem"): "ABLE-M l=1",
        ("warp", "nn"): "CALC-style (nn + calc warp-only)",
        ("warp", "tubing"): "tubing + CALC-style (calc warp-only)",
        ("fmpr", "fmpr"): f"FMPR tracker + {desc}",
        ("fmpr_untrained", "fmpr"): "FMPR tracker + calc untrained",
        ("fmpr_lowres", "fmpr"): "FMPR (defaults: lowres)",
        ("lowres", "nn"): "raw low-res (nn + lowres)",
        ("lowres", "tubing"): "tubing + lowres",
        ("lowres", "ablem"): "ABLE-M l=min(300, n/2)",
        ("ratio_literal", "tubing"): f"tubing + {desc}, ratio literal",
        ("fade_literal", "tubing"): f"tubing + {desc}, fade literal",
        ("center_none", "tubing"): f"tubing + {desc}, center none",
        ("center_mean", "tubing"): f"tubing + {desc}, center mean (the default before)",
    }
    return labels.get((variant, method))


def _jobs(args: argparse.Namespace) -> list[tuple[str, str, Path, str, str, Path | None, dict]]:
    """``(id, label, manifest, reference, query, data root, source kwargs)``."""
    jobs: list[tuple[str, str, Path, str, str, Path | None, dict]] = []
    pairs = ("day_left:day_right", "day_right:night_right", "day_left:night_right")
    if (args.data_root / "vpr" / "gardens_point").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"
        for pair in pairs:
            ref, q = pair.split(":")
            jobs.append(
                (
                    "gp_test",
                    f"GP {ref}->{q} test half",
                    gp,
                    ref,
                    q,
                    args.data_root,
                    {"start": 100, "stop": 200},
                )
            )
        for pair in pairs:
            ref, q = pair.split(":")
            jobs.append(("gp_full", f"GP {ref}->{q} full", gp, ref, q, args.data_root, {}))
    else:
        print(f"GardensPoint not found under {args.data_root}; skipped", file=sys.stderr)
    if (args.data_root / "vpr" / "corridor").is_dir():
        jobs.append(
            (
                "corridor",
                "Corridor",
                REPO / "datasets" / "corridor.toml",
                "ref",
                "query",
                args.data_root,
                {},
            )
        )
    if not args.skip_synthetic:
        synth = args.cache / "synth_demo"
        if not (synth / "manifest.toml").is_file():
            from tubeloc.synth import write_dataset

            write_dataset("demo", synth, overwrite=True)
        for q in ("day_varying", "dusk_stops", "night_stops"):
            jobs.append(
                ("synthetic", f"synth {q}", synth / "manifest.toml", "reference", q, None, {})
            )
    if args.only:
        keep = set(args.only.split(","))
        jobs = [j for j in jobs if j[0] in keep]
    return jobs


def _usable(name: str, **settings: Any) -> bool:
    """Whether descriptor ``name`` is registered and describes a frame (weights present)."""
    import numpy as np

    from tubeloc.describe import DESCRIPTORS
    from tubeloc.errors import TubelocError

    if name not in DESCRIPTORS:
        return False
    try:
        DESCRIPTORS.create(name, **settings).describe(np.zeros((120, 160), np.uint8))
    except TubelocError as exc:
        print(f"{name} {settings or ''} not usable ({exc})", file=sys.stderr)
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    single_thread()  # before numpy loads: one BLAS thread
    default_desc = "calc" if _usable("calc") else "lowres"
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--descriptor", default=default_desc, help=f"default {default_desc}")
    ap.add_argument(
        "--warp-set",
        action="append",
        default=None,
        help="overrides selecting the CALC-style model (default calc.weights=warp)",
    )
    ap.add_argument(
        "--untrained-set",
        action="append",
        default=None,
        help="overrides selecting the untrained network (default calc.weights=random)",
    )
    ap.add_argument("--variants", default="", help="only these rows: main,untrained,warp,...")
    ap.add_argument("--boot", type=int, default=bs.N_BOOT, help="bootstrap draws")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--only", default="", help="job groups: gp_test,gp_full,corridor,synthetic")
    ap.add_argument("--init-starts", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", type=Path, default=None, help="markdown here, JSON beside it")
    args = ap.parse_args(argv)
    from tubeloc.config import parse_overrides
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest

    warp_set = args.warp_set if args.warp_set is not None else ["calc.weights=warp"]
    untrained_set = (
        args.untrained_set if args.untrained_set is not None else ["calc.weights=random"]
    )
    only_variants = {v for v in args.variants.split(",") if v}
    extra = parse_overrides(args.overrides)
    results: dict[str, dict[str, Any]] = {}
    boots: dict[str, dict[str, dict[str, Any]]] = {}  # data set -> row -> metric -> draws
    labels_order: list[str] = []
    t_start = time.time()
    for _gid, label, manifest, ref, query, root, kw in _jobs(args):
        ds = load_manifest(manifest, root=root)
        pair = ds.pair(ref, query)
        r, q = ds.open(ref, **kw), ds.open(query, **kw)
        gt = ds.ground_truth(pair, r, q)
        n_query = len(q)
        first = int(kw.get("start", 0))
        gt_rows = gt.select_queries(np.arange(first, first + n_query))  # the frames run
        counts = np.concatenate(
            [np.ones((1, n_query), np.int64), bs.draws(n_query, args.boot, args.seed)]
        )
        start_counts = bs.start_draws(args.init_starts, args.boot, args.seed)
        results[label] = {}
        for variant, methods, ov in _variants(args.descriptor, warp_set, n_query, untrained_set):
            if only_variants and variant not in only_variants:
                continue
            # --set applies to every row, but a row's own settings (the warp-only and the
            # untrained model's weights, a literal reading) win over it
            merged = {k: dict(v) for k, v in extra.items()}
            for k, v in ov.items():
                merged[k] = {**merged.get(k, {}), **v}
            if "fmpr" in methods:  # FMPR's known start: the first reference frame of the range
                merged.setdefault("fmpr", {}).setdefault("start_index", first)
            run = evaluate(
                r,
                q,
                gt,
                methods,
                overrides=merged,
                tolerances=(2, TOL),
                out_dir=None,
                init_starts=args.init_starts,
                seed=args.seed,
            )
            for name, m in run.metrics["methods"].items():
                lab = _label(variant, name, args.descriptor)
                if lab is None:
                    continue
                if lab not in labels_order:
                    labels_order.append(lab)
                res = run.results[name]
                f1 = bs.weighted_metrics(res.reported, res.scores, gt_rows, TOL, counts)
                pfr = bs.weighted_metrics(res.reported, res.scores, gt_rows, TOL_PFR, counts)
                init_correct = (m.get("init") or {}).get("correct")
                boot = {
                    "f1_max": f1["f1_max"][1:],
                    "pfr_2": pfr["precision_at_full_recall"][1:],
                    "init_precision": None
                    if not init_correct
                    else bs.mean_over_runs(np.asarray(init_correct, float), start_counts),
                }
                boots.setdefault(label, {})[lab] = boot
                results[label][lab] = {
                    "pfr_2": float(pfr["precision_at_full_recall"][0]),
                    "ci": {k: None if v is None else bs.interval(v) for k, v in boot.items()},
                    "f1_max": m["f1_max"][str(TOL)],
                    "f1_max_retrieval": m["f1_max_retrieval"][str(TOL)],
                    "precision_at_full_recall": m["precision_at_full_recall"][str(TOL)],
                    "init_precision": m.get("init_precision"),
                    "init_frames": m.get("init_frames"),
                    "ms_per_frame": m["ms_per_frame"],
                    "states": m["states"],
                    "config": m["config"],
                    "n_query": run.metrics["n_query"],
                }
            print(f"done: {label} / {variant} ({time.time() - t_start:.0f} s)", file=sys.stderr)
    data = list(results)
    text = _tables(results, boots, data, labels_order, args, argv)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
        payload = {
            "machine": machine(),
            "descriptor": args.descriptor,
            "tolerance": TOL,
            "init_starts": args.init_starts,
            "seed": args.seed,
            "results": results,
        }
        args.out.with_suffix(".json").write_text(json.dumps(payload, indent=2) + "\n")
    return 0


def _mean(xs: list[float | None]) -> float | str:
    vals = [x for x in xs if x is not None]
    return sum(vals) / len(vals) if vals else "-"


def _with_ci(value: Any, draws: Any) -> str:
    """``value [lo, hi]`` (``-`` for a missing value)."""
    if value is None or value == "-":
        return "-"
    return bs.fmt(float(value), draws)


def _mean_ci(values: list[Any], draws: list[Any]) -> str:
    """The mean over data sets with the mean of their draws' interval."""
    ok = [(v, d) for v, d in zip(values, draws, strict=True) if v is not None and v != "-"]
    if not ok:
        return "-"
    mean = float(np.mean([v for v, _ in ok]))
    if any(d is None for _, d in ok):
        return f"{mean:.3f}"
    return bs.fmt(mean, np.mean([d for _, d in ok], axis=0))


def _init_acceptance(
    results: dict[str, dict[str, Any]],
    boots: dict[str, dict[str, dict[str, Any]]],
    data: list[str],
    labels: list[str],
) -> str:
    """Issue 13's initialization point as it is defined: per method, the mean initialization
    precision and frames over the data sets it ran on, with the count of sets; only a mean
    over all ten sets is the acceptance's figure."""
    rows = []
    for lab in labels:
        sets = [d for d in data if results[d].get(lab, {}).get("init_precision") is not None]
        if not sets:
            continue
        ps = [results[d][lab]["init_precision"] for d in sets]
        fs = [results[d][lab]["init_frames"] for d in sets]
        mean_p = _mean_ci(ps, [boots.get(d, {}).get(lab, {}).get("init_precision") for d in sets])
        mean_f = _mean(fs)
        full = len(sets) == ALL_SETS
        met = float(np.mean(ps)) >= INIT_TARGET and (
            isinstance(mean_f, float) and mean_f <= INIT_FRAMES_TARGET
        )
        verdict = ("yes" if met else "no") if full else f"n/a ({len(sets)} of {ALL_SETS} sets)"
        frames = mean_f if isinstance(mean_f, str) else f"{mean_f:.1f}"
        rows.append([lab, str(len(sets)), mean_p, frames, verdict])
    return (
        f"#### Initialization, issue 13's acceptance: mean over the data sets (target >= "
        f"{INIT_TARGET:.2f} with <= {INIT_FRAMES_TARGET:.0f} frames, over all {ALL_SETS} sets)"
        "\n\n"
        + table(["method", "sets", "mean init precision [95 %]", "mean frames", "target met"], rows)
    )


def _tables(
    results: dict[str, dict[str, Any]],
    boots: dict[str, dict[str, dict[str, Any]]],
    data: list[str],
    labels: list[str],
    args: argparse.Namespace,
    argv: list[str] | None,
) -> str:
    cmd = command_line("deep_quality.py", argv)
    text = header("Deep variant: max F1, initialization precision, time per frame", cmd)
    text += (
        f"\nDescriptor of ours / ours*: `{args.descriptor}`. Tolerance {TOL} frames; max F1 under "
        "convention (B) (the source's tables); initialization precision over "
        f"{args.init_starts} seeded starts (seed {args.seed}).\n"
    )

    def cell(d: str, lab: str, key: str) -> Any:
        v = results[d].get(lab, {}).get(key)
        return "-" if v is None else v

    def draws(d: str, lab: str, key: str) -> Any:
        return boots.get(d, {}).get(lab, {}).get(key)

    head = ["method", *data, "mean"]
    for key, title in (
        ("f1_max", f"Max F1 (tolerance {TOL}, convention B; source table 3.6)"),
        ("pfr_2", f"Precision at full recall (tolerance {TOL_PFR})"),
    ):
        rows = []
        for lab in labels:
            vals = [cell(d, lab, key) for d in data]
            ds = [draws(d, lab, key) for d in data]
            cells = [_with_ci(v, b) for v, b in zip(vals, ds, strict=True)]
            rows.append([lab, *cells, _mean_ci(vals, ds)])
        text += f"\n#### {title}, [95 % interval over queries]\n\n" + table(head, rows) + "\n"
    rows = []
    for lab in labels:
        vals = []
        for d in data:
            p, f = cell(d, lab, "init_precision"), cell(d, lab, "init_frames")
            pc = _with_ci(p, draws(d, lab, "init_precision"))
            vals.append("-" if p == "-" else f"{pc} / {f if f == '-' else f'{f:.1f}'}")
        ps = [results[d].get(lab, {}).get("init_precision") for d in data]
        fs = [results[d].get(lab, {}).get("init_frames") for d in data]
        mp, mf = _mean_ci(ps, [draws(d, lab, "init_precision") for d in data]), _mean(fs)
        mean = "-" if mp == "-" else f"{mp} / {mf if mf == '-' else f'{mf:.1f}'}"
        rows.append([lab, *vals, mean])
    text += (
        "\n\n#### Initialization precision [95 % interval over the starts] / mean frames needed "
        "(tolerance 5; source table 3.5)"
        "\n\n" + table(head, rows)
    )
    text += "\n\n" + _init_acceptance(results, boots, data, labels)
    rows = []
    for lab in labels:
        ex = [results[d][lab]["ms_per_frame"]["extract"] for d in data if lab in results[d]]
        se = [results[d][lab]["ms_per_frame"]["match"] for d in data if lab in results[d]]
        rows.append(
            [lab, _mean(ex), _mean(se), _mean([a + b for a, b in zip(ex, se, strict=True)])]
        )
    text += (
        "\n\n#### Time per frame (ms, medians per dataset, mean over datasets; source table 3.7)"
        "\n\n" + table(["method", "extraction", "search", "total"], rows) + "\n"
    )
    return text


if __name__ == "__main__":
    raise SystemExit(main())
