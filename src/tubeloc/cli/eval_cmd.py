"""``tubeloc eval``: run several methods on one pairing with ground truth; metrics and report.

Interface (kept stable; other tools depend on it)::

    tubeloc eval --manifest FILE.toml --pair REF:QUERY
               | --reference DIR --query DIR --gt synchronized|FILE
               | --map ROUTE.tlmap --query DIR --gt synchronized|FILE [--reference DIR]
                 --methods nn,seqslam,ablem[,...] --tolerance 2,5,15 --out OUTDIR
                 [--set method.key=value ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tubeloc.cli.common import (
    add_fleet_option,
    add_source_options,
    default_of,
    show_default,
    split_list,
)
from tubeloc.match import RECOMMENDED


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    from tubeloc.eval.run import evaluate
    from tubeloc.io.groundtruth import FORMATS

    p = sub.add_parser(
        "eval",
        parents=[common],
        help="evaluate methods against ground truth",
        description="Run methods side by side on one (reference, query) pairing and write "
        "metrics.json, per-method matches, plots and a self-contained report.html.",
    )
    src = p.add_argument_group("data (a manifest pair, or two traversals and a ground truth)")
    src.add_argument("--manifest", type=Path, help="dataset manifest (TOML)")
    src.add_argument("--pair", help="REF:QUERY traversal names of the manifest")
    src.add_argument(
        "--data-root",
        type=Path,
        default=None,
        help="root for the manifest's relative paths (overrides its root)",
    )
    src.add_argument("--reference", help="reference traversal (folder or video)")
    src.add_argument(
        "--map",
        type=Path,
        default=None,
        help="evaluate against this prebuilt route map (all its experiences); the ground truth "
        "indexes its places; --reference defaults to the traversal it was built from",
    )
    src.add_argument("--query", help="query traversal (folder or video)")
    src.add_argument("--gt", help="synchronized | none | FILE (.csv, .json, .npy, .bmp)")
    src.add_argument("--gt-kind", default="auto", choices=("auto", *FORMATS))
    p.add_argument(
        "--methods",
        default=RECOMMENDED,
        help=f"comma-separated matchers (default {RECOMMENDED}, the recommended one; the peers: "
        "nn,seqslam,seqslam_peer,ablem,tubing)",
    )
    p.add_argument(
        "--tolerance",
        default=show_default(default_of(evaluate, "tolerances")),
        help="comma-separated frame tolerances",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--no-plots", action="store_true", help="metrics and matches only")
    p.add_argument(
        "--examples",
        type=int,
        default=default_of(evaluate, "n_examples"),
        help="example pairs in the report",
    )
    p.add_argument("--progress", action="store_true", help="progress bars even without a terminal")
    add_source_options(p, prefix="query")
    add_fleet_option(p)
    p.set_defaults(func=run)


def parse_tolerances(text: str) -> list[int]:
    """``--tolerance 2,5,15`` → ``[2, 5, 15]``, checked before any data is read.

    Raises:
        ConfigError: not comma-separated integers, none, or one below 0.
    """
    from tubeloc.errors import ConfigError

    try:
        tolerances = [int(t) for t in split_list(text)]
    except ValueError:
        raise ConfigError(f"--tolerance {text!r}: expected integers like 2,5,15") from None
    if not tolerances or min(tolerances) < 0:
        raise ConfigError(f"--tolerance {text!r}: expected integers >= 0 frames, like 2,5,15")
    return tolerances


def run(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import (
        checked_overrides,
        fleet,
        source_options,
        want_progress,
    )
    from tubeloc.errors import ConfigError
    from tubeloc.eval.run import evaluate, print_table
    from tubeloc.io.dataset import open_pair

    overrides = checked_overrides(args)
    methods = split_list(args.methods)
    tolerances = parse_tolerances(args.tolerance)
    route_map = None
    reference_path = args.reference
    if args.map is not None:
        from tubeloc.route.routemap import RouteMap

        if args.manifest is not None:
            raise ConfigError("--map takes --query and --gt, not --manifest/--pair")
        route_map = RouteMap.load(args.map)
        if reference_path is None:
            built_from = (route_map.meta.get("build_config") or {}).get("source")
            if not built_from or not Path(str(built_from)).exists():
                raise ConfigError(
                    f"--map {args.map}: the traversal it was built from ({built_from}) is not "
                    f"here; give it as --reference (the report shows its frames)"
                )
            reference_path = str(built_from)
    reference, query, gt, info = open_pair(
        manifest=args.manifest,
        pair=args.pair,
        data_root=args.data_root,
        reference=reference_path,
        query=args.query,
        gt=args.gt,
        gt_kind=args.gt_kind,
        query_options=source_options(args, prefix="query"),
    )

    show = want_progress(args)

    def progress(label: str, total: int | None) -> Any:
        from tubeloc.cli.common import Progress

        bar = Progress(total, label, show)
        count = [0]

        def tick() -> None:
            bar.update()
            count[0] += 1
            if total is not None and count[0] >= total:
                bar.close()

        return tick

    with fleet(args) as executor:
        run_ = evaluate(
            reference,
            query,
            gt,
            methods,
            overrides=overrides,
            tolerances=tolerances,
            out_dir=args.out,
            overwrite=args.overwrite,
            dataset=info,
            progress=progress,
            plots=not args.no_plots,
            n_examples=args.examples,
            seed=args.seed,
            command=["tubeloc", *sys.argv[1:]],
            route_map=route_map,
            executor=executor,
        )
    print_table(run_.metrics)
    skipped = sorted({i for i, _ in query.skipped})  # each method streams the query again
    if skipped:
        shown = ", ".join(map(str, skipped[:20])) + (" ..." if len(skipped) > 20 else "")
        print(
            f"tubeloc eval: {len(skipped)} unreadable query frame(s) skipped: {shown}",
            file=sys.stderr,
        )
    print(
        f"wrote {args.out}/metrics.json" + ("" if args.no_plots else f" and {args.out}/report.html")
    )
    return 0
