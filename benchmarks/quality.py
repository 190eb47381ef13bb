"""Quality of every method on the real data and on synthetic routes (issue 2, benchmark a).

Runs ``tubeloc.eval.run.evaluate`` (the same harness as ``tubeloc eval``) on:

* GardensPoint day_left->day_right, day_right->night_right, day_left->night_right, as recorded;
* GardensPoint day_right->night_right resampled with a real Nordland speed log (stops, speed
  changes) by ``tubeloc synth resample``;
* Corridor;
* the synthetic ``demo`` street: day with varying speed, dusk with stops, night with stops,
  winter with a lateral offset (rendered into a cache folder on first use).

Prints markdown tables (precision at full recall and max F1 under convention B at each tolerance,
R@100P and R@1 under the retrieval convention C, median ms per frame). Run::

    .venv/bin/python benchmarks/quality.py [--methods nn,seqslam,ablem] [--tolerance 2,5]
        [--data-root ../shared/data] [--cache benchmarks/.cache] [--skip-synthetic]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from _common import REPO, command_line, emit, header, single_thread, table


def _rows(label: str, metrics: dict, tols: list[int]) -> list[list[object]]:
    out = []
    for name, m in metrics["methods"].items():
        row: list[object] = [label, name]
        row += [m["precision_at_full_recall"][str(t)] for t in tols]
        row += [m["f1_max"][str(t)] for t in tols]
        r1 = m["recall_at_k"].get("1")
        row += [m["recall_at_100_precision"][str(tols[0])], "-" if r1 is None else r1]
        row += [m["ms_per_frame"]["median"]]
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="fmpr,fmpr_nokf,nn,seqslam,ablem")
    ap.add_argument("--tolerance", default="2,5,15")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    args = ap.parse_args(argv)
    single_thread()
    from tubeloc.config import parse_overrides
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest

    methods = args.methods.split(",")
    tols = [int(t) for t in args.tolerance.split(",")]
    overrides = parse_overrides(args.overrides)
    jobs: list[tuple[str, Path, str, str, Path | None]] = []
    if (args.data_root / "vpr").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"
        for pair in ("day_left:day_right", "day_right:night_right", "day_left:night_right"):
            jobs.append(
                (f"GardensPoint {pair.replace(':', '->')}", gp, *pair.split(":"), args.data_root)
            )
        jobs.append(
            ("Corridor", REPO / "datasets" / "corridor.toml", "ref", "query", args.data_root)
        )
        from tubeloc.io.dataset import load_manifest as _lm
        from tubeloc.synth import resample_traversal

        ds = _lm(gp, root=args.data_root)
        for pair in ("day_left:day_right", "day_right:night_right", "day_left:night_right"):
            ref, q = pair.split(":")
            resampled = args.cache / f"gp_{q}_on_{ref}_nordland_spring"
            if not (resampled / "manifest.toml").is_file():
                resample_traversal(
                    ds.traversal(q).path,
                    "synchronized",
                    ds.traversal(ref).path,
                    "nordland:spring",
                    resampled,
                    name="query",
                    overwrite=True,
                )
            jobs.append(
                (
                    f"GardensPoint {ref}->{q}, Nordland spring speed",
                    resampled / "manifest.toml",
                    "reference",
                    "query",
                    None,
                )
            )
    else:
        print(f"real data not found at {args.data_root}; skipping it", file=sys.stderr)
    if not args.skip_synthetic:
        synth = args.cache / "synth_demo"
        if not (synth / "manifest.toml").is_file():
            from tubeloc.synth import write_dataset

            write_dataset("demo", synth, overwrite=True)
        for q in ("day_varying", "dusk_stops", "night_stops", "winter_offset"):
            jobs.append(
                (f"synthetic demo: reference->{q}", synth / "manifest.toml", "reference", q, None)
            )
        if (args.data_root / "vpr" / "nordland_gps").is_dir():
            nord = args.cache / "synth_nordland"
            if not (nord / "manifest.toml").is_file():
                from tubeloc.synth import write_dataset

                write_dataset("nordland", nord, overwrite=True)
            for q in ("nordland_spring", "nordland_winter"):
                jobs.append(
                    (
                        f"synthetic street, {q} speed log: reference->{q}",
                        nord / "manifest.toml",
                        "reference",
                        q,
                        None,
                    )
                )
    rows: list[list[object]] = []
    for label, manifest, ref, query, root in jobs:
        ds = load_manifest(manifest, root=root)
        pair = ds.pair(ref, query)
        r, q = ds.open(ref), ds.open(query)
        gt = ds.ground_truth(pair, r, q)
        run = evaluate(r, q, gt, methods, overrides=overrides, tolerances=tols, out_dir=None)
        rows += _rows(label, run.metrics, tols)
        print(f"done: {label}", file=sys.stderr)
    head = [
        "data",
        "method",
        *[f"P@R=1 t{t}" for t in tols],
        *[f"F1max(B) t{t}" for t in tols],
        f"R@100P t{tols[0]}",
        f"R@1 t{tols[0]}",
        "ms/frame",
    ]
    cmd = command_line("quality.py", argv)
    text = header("Quality of every method (precision at recall 1, F1, R@100P, R@1)", cmd.strip())
    text += "\n" + table(head, rows) + "\n"
    return emit(text, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
