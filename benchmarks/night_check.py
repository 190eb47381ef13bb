"""What limits the learned descriptor at night (issue 4): trained vs. untrained encoders.

For each encoder (shipped names, ``.pt`` files, or ``untrained`` / ``untrained-lcn``: a seeded
He-initialized encoder with the plain or the locally contrast-normalized input,
``tubeloc.nn.calc.InputLCN``), on GardensPoint day_right → night_right, map = frames 100–199
(``--pair``, ``--range``: other pairings and frames, e.g. ``--range 50:100`` for a selection
on training-side places):

* max F1 at tolerance 5 (convention B) of ``nn`` and of ``tubing`` with ``center=mean`` and
  ``center=domain`` (the default), for the query sequence starting at frame 100 (the acceptance
  run) and as the mean over ten starts 100, 102, …, 118 (how much a single run can move);
  SeqSLAM on the same queries as the reference line;
* three properties of the centred, normalized descriptors (reference mean subtracted):
  ``C(q_t, q_t−1)`` (consecutive night queries: the tube's novelty factor is one minus it),
  the *separation* ``(C(q, p_true) − mean C(q, p_other)) / sd C(q, p_other)`` (others = more
  than 10 frames away), and the share of zero values.

Run::

    .venv/bin/python benchmarks/night_check.py [--weights ours,warp,untrained,untrained-lcn,X.pt]
        [--data-root ../shared/data] [--out out/bench/night_check.md]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from _common import REPO, command_line, header, single_thread, table

TOL = 5


def _untrained(kind: str, folder: Path) -> str:
    """A seeded, untrained encoder saved to ``folder``; returns its path."""
    import torch

    from tubeloc.nn.calc import CalcEncoder
    from tubeloc.nn.weights import save_encoder

    norm = "lcn" if kind == "untrained-lcn" else "none"
    torch.manual_seed(0)
    path = folder / f"{kind}.pt"
    save_encoder(path, CalcEncoder(norm), {"config": {"input_norm": norm}}, overwrite=True)
    return str(path)


def _properties(weights: str, ref_frames: list, query_frames: list) -> tuple[float, float, float]:
    from tubeloc.describe import DESCRIPTORS

    d = DESCRIPTORS.create("calc", weights=weights)
    P = np.asarray(d.describe_batch(ref_frames), np.float64)
    Q = np.asarray(d.describe_batch(query_frames), np.float64)
    zeros = float(np.mean(P == 0))
    m = P.mean(axis=0)

    def unit(x: np.ndarray) -> np.ndarray:
        y = x - m
        return y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)

    Pc, Qc = unit(P), unit(Q)
    consecutive = float((Qc[1:] * Qc[:-1]).sum(axis=1).mean())
    sims = Qc @ Pc.T
    n = min(len(Q), len(P))
    gap = np.abs(np.subtract.outer(np.arange(len(Q)), np.arange(len(P))))
    other = sims[gap > 10]
    separation = float((np.diag(sims[:n, :n]).mean() - other.mean()) / other.std())
    return consecutive, separation, zeros


def main(argv: list[str] | None = None) -> int:
    single_thread()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="ours,warp,untrained,untrained-lcn")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--range", default="100:200", help="frames START:STOP of map and queries")
    ap.add_argument("--pair", default="day_right:night_right", help="REFERENCE:QUERY traversals")
    ap.add_argument("--starts", type=int, default=10, help="query starts START, START+2, ...")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.range.split(":"))
    ref_name, query_name = args.pair.split(":")
    starts = tuple(range(lo, lo + 2 * args.starts, 2))
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest

    if not (args.data_root / "vpr" / "gardens_point").is_dir():
        print(f"GardensPoint not found under {args.data_root}", file=sys.stderr)
        return 1
    ds = load_manifest(REPO / "datasets" / "gardens_point.toml", root=args.data_root)
    pair = ds.pair(ref_name, query_name)
    ref = ds.open(ref_name, start=lo, stop=hi)
    ref_frames = [f.image for f in ref]
    rows = []
    seqslam: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in [w for w in args.weights.split(",") if w]:
            weights = _untrained(name, Path(tmp)) if name.startswith("untrained") else name
            runs: dict[str, list[float]] = {"nn": [], "mean": [], "domain": []}
            for start in starts:
                q = ds.open(query_name, start=start, stop=hi)
                gt = ds.ground_truth(pair, ref, q)
                for center in ("mean", "domain"):
                    methods = ["tubing"] + (["nn"] if center == "mean" else [])
                    if center == "mean" and not rows:
                        methods.append("seqslam")
                    run = evaluate(
                        ref,
                        q,
                        gt,
                        methods,
                        overrides={
                            "calc": {"weights": weights},
                            "nn": {"descriptor": "calc"},
                            "tubing": {"descriptor": "calc", "center": center},
                        },
                        tolerances=(TOL,),
                        out_dir=None,
                        init_starts=0,
                    )
                    got = run.metrics["methods"]
                    runs[center].append(got["tubing"]["f1_max"][str(TOL)])
                    if "nn" in got:
                        runs["nn"].append(got["nn"]["f1_max"][str(TOL)])
                    if "seqslam" in got:
                        seqslam.append(got["seqslam"]["f1_max"][str(TOL)])
            q_all = ds.open(query_name, start=lo, stop=hi)
            props = _properties(weights, ref_frames, [f.image for f in q_all])
            rows.append(
                [name]
                + [f"{runs[k][0]:.3f} / {np.mean(runs[k]):.3f}" for k in ("nn", "mean", "domain")]
                + list(props)
            )
            print(f"done: {name}", file=sys.stderr)
    text = header(
        "Night check: trained vs. untrained encoders", command_line("night_check.py", argv)
    )
    text += (
        f"\nGardensPoint {ref_name} → {query_name}, map = frames {lo}–{hi - 1}; max F1 at "
        f"tolerance 5 (convention B) for the queries from frame {lo} / mean over the query "
        f"starts {', '.join(map(str, starts[:2]))}, …, {starts[-1]}. SeqSLAM on the same queries: "
        f"{seqslam[0]:.3f} / {np.mean(seqslam):.3f}. Separation = (C(q, p_true) − mean "
        "C(q, p_other)) / sd C(q, p_other), others more than 10 frames away.\n\n"
    )
    text += table(
        [
            "encoder",
            "nn",
            "tubing, center=mean",
            "tubing, center=domain",
            "C(q_t, q_t−1)",
            "separation",
            "zero share",
        ],
        rows,
    )
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
