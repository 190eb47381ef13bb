"""Quality of every method on issue 11's acceptance set, and the acceptance checks, in one run.

Runs :func:`tubeloc.eval.run.evaluate` (the harness of ``tubeloc eval``) with each method at its
defaults on every pairing of :func:`_pairings.pairings` — GardensPoint (three pairings, as
recorded and resampled with the Nordland spring and winter speed logs), Corridor, the RTAB-Map
loop as two traversals, the synthetic ``demo`` and ``nordland`` queries and the 64 x 32 seasonal
proxy — and prints:

1. per pairing and method: precision at full recall (every query answered) at each tolerance,
   max F1 (B), recall at precision 0.99 and at 1.00 (C), Recall@1, median ms per frame;
2. the acceptance table of issue 11: FMPR at ±2 against the best baseline (nn, seqslam,
   seqslam_peer, ablem, tubing), the ±2 / ±5 gap on real pairings, the GardensPoint floors;
3. the "unknown" check: on the query frames beyond the map's end (``tiny`` preset's
   ``day_beyond``; GardensPoint day_right -> night_right with a map of its first 150 frames),
   the share of answers whose confidence is below each method's default ``min_confidence``
   (FMPR's is a probability; the others' scores are not, so their default answers everything).

``--json DIR`` also writes each pairing's ``metrics.json``. Run::

    .venv/bin/python benchmarks/quality.py [--methods fmpr,nn,...] [--tolerance 2,5]
        [--data-root ../shared/data] [--cache benchmarks/.cache] [--skip-synthetic]
        [--only NAME,...] [--set NS.KEY=VALUE] [--out FILE.md] [--json DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from _common import REPO, command_line, emit, header, single_thread, table
from _pairings import beyond_choosing_pairings, beyond_pairings, pairings

BASELINES = ("nn", "seqslam", "seqslam_peer", "ablem", "tubing")


def _rows(label: str, metrics: dict, tols: list[int]) -> list[list[object]]:
    out = []
    for name, m in metrics["methods"].items():
        row: list[object] = [label, name]
        row += [m["precision_at_full_recall"][str(t)] for t in tols]
        row += [m["f1_max"][str(t)] for t in tols]
        r1 = m["recall_at_k"].get("1") if m["recall_at_k"] else None
        t0 = str(tols[0])
        row += [m["recall_at_99_precision"][t0], m["recall_at_100_precision"][t0]]
        row += ["-" if r1 is None else r1, m["ms_per_frame"]["median"]]
        out.append(row)
    return out


def _acceptance(results: dict[str, dict], labels: dict[str, str], real: dict[str, bool]):
    """Rows of issue 11's acceptance: FMPR vs the best baseline at ±2 on every pairing."""
    rows, above, holds = [], 0, 0
    for key, metrics in results.items():
        methods = metrics["methods"]
        if "fmpr" not in methods:
            continue
        p2 = {n: m["precision_at_full_recall"]["2"] for n, m in methods.items()}
        p5 = methods["fmpr"]["precision_at_full_recall"].get("5")
        base = {n: v for n, v in p2.items() if n in BASELINES}
        if not base:
            continue
        best_name = max(base, key=lambda n: base[n])
        best = base[best_name]
        f2 = p2["fmpr"]
        ok = f2 >= best - 0.02
        holds += ok
        above += f2 > best
        gap = "-" if p5 is None or not real[key] else f"{p5 - f2:.3f}"
        rows.append(
            [labels[key], f2, "-" if p5 is None else p5, gap, f"{best_name} {best:.3f}",
             f"{f2 - best:+.3f}", "yes" if ok else "NO"]
        )  # fmt: skip
    return rows, above, holds


def _unknown(beyond, methods, overrides, tols, args) -> list[list[object]]:
    from tubeloc.eval.run import evaluate
    from tubeloc.match import MATCHERS, default_min_confidence

    rows = []
    for p in beyond:
        ref, query, gt = p.open()
        run = evaluate(
            ref, query, gt, methods, overrides=overrides, tolerances=tols, out_dir=None,
            plots=False,
        )  # fmt: skip
        gt_sel = gt  # the beyond pairings run their whole query traversal
        for name in methods:
            res = run.results[name]
            floor = default_min_confidence(MATCHERS.make_config(name, overrides.get(name, {})))
            beyond_rows = ~gt_sel.has_match
            if not beyond_rows.any():
                continue
            sc = np.asarray(res.scores, np.float64)[beyond_rows]
            unknown = float(np.mean(~(sc >= floor))) if floor > 0 else 0.0
            within = gt_sel.has_match
            known = np.asarray(res.scores, np.float64)[within]
            kept = float(np.mean(known >= floor)) if floor > 0 else 1.0
            rows.append([p.label, name, int(beyond_rows.sum()), floor, unknown, kept])
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="fmpr,nn,seqslam,seqslam_peer,ablem,tubing")
    ap.add_argument("--tolerance", default="2,5")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--skip-beyond", action="store_true")
    ap.add_argument("--beyond", choices=("acceptance", "choosing"), default="acceptance",
                    help="the beyond-the-map pairings: the acceptance's two, or the maps cut "
                    "short to choose settings on")  # fmt: skip
    ap.add_argument("--only", default="", help="comma-separated pairing names")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    ap.add_argument("--json", type=Path, default=None, help="write each metrics.json here")
    args = ap.parse_args(argv)
    single_thread()
    from tubeloc.config import parse_overrides
    from tubeloc.eval.run import evaluate

    methods = args.methods.split(",")
    tols = [int(t) for t in args.tolerance.split(",")]
    overrides = parse_overrides(args.overrides)
    if not (args.data_root / "vpr").is_dir():
        print(f"real data not found at {args.data_root}; skipping it", file=sys.stderr)
    jobs = pairings(args.data_root, args.cache, synthetic=not args.skip_synthetic)
    if args.only:
        keep = set(args.only.split(","))
        jobs = [p for p in jobs if p.name in keep]
    rows: list[list[object]] = []
    results: dict[str, dict] = {}
    for p in jobs:
        ref, query, gt = p.open()
        run = evaluate(
            ref, query, gt, methods, overrides=overrides, tolerances=tols, out_dir=None,
            plots=False,
        )  # fmt: skip
        results[p.name] = run.metrics
        rows += _rows(p.label, run.metrics, tols)
        if args.json:
            args.json.mkdir(parents=True, exist_ok=True)
            (args.json / f"{p.name}.json").write_text(json.dumps(run.metrics, indent=1))
        print(f"done: {p.label}", file=sys.stderr)
    head = ["data", "method", *[f"P@R=1 t{t}" for t in tols], *[f"F1max(B) t{t}" for t in tols],
            f"R@P.99 t{tols[0]}", f"R@100P t{tols[0]}", f"R@1 t{tols[0]}", "ms/frame"]  # fmt: skip
    cmd = command_line("quality.py", argv)
    text = header("Quality of every method (precision at recall 1, F1, R@P0.99, R@1)", cmd)
    text += "\n" + table(head, rows) + "\n"
    if "fmpr" in methods and 2 in tols:
        labels = {p.name: p.label for p in jobs}
        real = {p.name: p.real for p in jobs}
        acc, above, holds = _acceptance(results, labels, real)
        heads = ["pairing", "fmpr t2", "fmpr t5", "t5 - t2 (real)", "best baseline t2",
                 "fmpr - best", ">= best - 0.02"]  # fmt: skip
        text += (
            "\n#### Issue 11 acceptance: FMPR at ±2 against the best baseline "
            f"({', '.join(b for b in BASELINES if b in methods)})\n\n"
            + table(heads, acc)
            + f"\n\nFMPR >= best - 0.02 on {holds} of {len(acc)} pairings; strictly above on "
            f"{above} of {len(acc)} (two thirds: {int(np.ceil(2 * len(acc) / 3))}).\n"
        )
    if not args.skip_beyond:
        which = beyond_pairings if args.beyond == "acceptance" else beyond_choosing_pairings
        urows = _unknown(which(args.data_root, args.cache), methods, overrides, tols, args)
        text += (
            "\n#### Answers beyond the map's end (queries with no true match)\n\n"
            "`unknown` = share of those answers whose confidence is below the method's default "
            "min_confidence (0 = answers everything); `kept` = share of the answers *with* a "
            "true match that stay above it.\n\n"
            + table(
                ["pairing", "method", "frames beyond", "min_confidence", "unknown", "kept"], urows
            )
            + "\n"
        )
    return emit(text, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
