"""The deep variant's tables (source tables 3.5–3.7 in spirit; issue 4, item 6).

Runs ``tubeloc.eval.run.evaluate`` (the harness of ``tubeloc eval``) for these methods:

* ``ours*``: ``tubing`` over the learned descriptor (``--descriptor``, ``calc`` when registered);
* ``ours``: ``nn`` (single nearest neighbour) over the same descriptor;
* ``CALC-style``: ``nn`` over the warp-only model (``--warp-set``, e.g. ``calc.weights=warp``),
  and ``tubing`` over it (is the gain the tubing's or the pairs'?); skipped when the descriptor
  is not ``calc``;
* ``raw low-res``: ``nn`` over ``lowres`` (the source's "downsampled image"), and ``tubing`` over
  ``lowres`` (what the tubing adds to a hand-made descriptor);
* ``SeqSLAM`` (its defaults), ``ABLE-M`` with ``l = 1`` and the longest ``l`` that fits
  (``min(300, n_query // 2)``: the source's longest, or half the query sequence);
* the literal readings of the two ambiguous formulas (``tubing.ratio=literal``,
  ``tubing.fade=literal``), the plain cosine (``tubing.center=none``) and the centring on the
  map's mean alone (``tubing.center=mean``, the default before ``domain``).

Methods that share a registry name run in separate ``evaluate`` calls (each builds its own
reference map from the same frames). Data: GardensPoint test half (frames 100–199 of reference
and query; the shipped ``calc`` models saw frames 0–99 only) for the three pairings, the same
pairings in full, Corridor, and the synthetic ``demo`` street (day with varying speed, dusk and
night with stops). Metrics: max F1 at tolerance 5 under convention (B) (the source's tables),
initialization precision (10 seeded starts, tolerance 5) and mean frames needed, median ms per
frame split into extraction and search. Run::

    .venv/bin/python benchmarks/deep_quality.py [--descriptor calc] [--warp-set calc.weights=warp]
        [--data-root ../shared/data] [--cache benchmarks/.cache] [--skip-synthetic]
        [--only gp_test] [--out out/deep_quality.md]   # also writes the .json beside

``--descriptor lowres`` (or ``hog_calc``) runs the same tables without the learned model.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from _common import REPO, command_line, header, machine, single_thread, table

TOL = 5


def _variants(desc: str, warp_set: list[str], n_query: int) -> list[tuple[str, list[str], dict]]:
    """``(variant id, methods, overrides)`` of the evaluate calls for one dataset."""
    long_l = max(1, min(300, n_query // 2))
    out: list[tuple[str, list[str], dict]] = [
        (
            "main",
            ["tubing", "nn", "seqslam", "ablem"],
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
        ("ratio_literal", ["tubing"], {"tubing": {"descriptor": desc, "ratio": "literal"}}),
        ("fade_literal", ["tubing"], {"tubing": {"descriptor": desc, "fade": "literal"}}),
        ("center_none", ["tubing"], {"tubing": {"descriptor": desc, "center": "none"}}),
        ("center_mean", ["tubing"], {"tubing": {"descriptor": desc, "center": "mean"}}),
    ]
    if desc == "lowres":  # ours / ours* already run on lowres: only the long ABLE-M is new
        out[1] = ("lowres", ["ablem"], {"ablem": {"length": long_l}})
    if desc == "calc" and warp_set:
        from tubeloc.config import parse_overrides

        ov = {k: dict(v) for k, v in parse_overrides(warp_set).items()}
        if _usable("calc", **ov.get("calc", {})):
            ov["nn"] = {"descriptor": "calc"}
            ov["tubing"] = {"descriptor": "calc"}
            out.insert(1, ("warp", ["nn", "tubing"], ov))
    return out


def _label(variant: str, method: str, desc: str) -> str | None:
    labels = {
        ("main", "tubing"): f"ours* (tubing + {desc})",
        ("main", "nn"): f"ours (nn + {desc})",
        ("main", "seqslam"): "SeqSLAM",
        ("main", "ablem"): "ABLE-M l=1",
        ("warp", "nn"): "CALC-style (nn + calc warp-only)",
        ("warp", "tubing"): "tubing + CALC-style (calc warp-only)",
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
    extra = parse_overrides(args.overrides)
    results: dict[str, dict[str, Any]] = {}
    labels_order: list[str] = []
    t_start = time.time()
    for _gid, label, manifest, ref, query, root, kw in _jobs(args):
        ds = load_manifest(manifest, root=root)
        pair = ds.pair(ref, query)
        r, q = ds.open(ref, **kw), ds.open(query, **kw)
        gt = ds.ground_truth(pair, r, q)
        n_query = len(q)
        results[label] = {}
        for variant, methods, ov in _variants(args.descriptor, warp_set, n_query):
            merged = {k: dict(v) for k, v in ov.items()}
            for k, v in extra.items():
                merged[k] = {**merged.get(k, {}), **v}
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
                results[label][lab] = {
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
    text = _tables(results, data, labels_order, args, argv)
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


def _tables(
    results: dict[str, dict[str, Any]],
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

    head = ["method", *data, "mean"]
    rows = []
    for lab in labels:
        vals = [cell(d, lab, "f1_max") for d in data]
        rows.append([lab, *vals, _mean([v if v != "-" else None for v in vals])])
    text += "\n#### Max F1 (tolerance 5, convention B; source table 3.6)\n\n" + table(head, rows)
    rows = []
    for lab in labels:
        vals = []
        for d in data:
            p, f = cell(d, lab, "init_precision"), cell(d, lab, "init_frames")
            vals.append("-" if p == "-" else f"{p:.2f} / {f if f == '-' else f'{f:.1f}'}")
        ps = [results[d].get(lab, {}).get("init_precision") for d in data]
        fs = [results[d].get(lab, {}).get("init_frames") for d in data]
        mp, mf = _mean(ps), _mean(fs)
        mean = "-" if mp == "-" else f"{mp:.3f} / {mf if mf == '-' else f'{mf:.1f}'}"
        rows.append([lab, *vals, mean])
    text += (
        "\n\n#### Initialization precision / mean frames needed (tolerance 5; source table 3.5)"
        "\n\n" + table(head, rows)
    )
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
