"""Trained vs. untrained encoders at night and across viewpoint (issues 4 and 13).

For each encoder (shipped names ``ours``, ``warp``, ``random`` (= the ``calc_random``
descriptor), ``.pt`` files, or ``untrained`` / ``untrained-lcn``: a seeded He-initialized
encoder with the plain or the locally contrast-normalized input, ``tubeloc.nn.calc.InputLCN``),
on GardensPoint ``--pair`` (default day_right → night_right), map = frames ``--range`` (default
100–199, the test half):

* ``nn`` and ``tubing`` (each ``--centers`` value; ``domain`` is the default centring), for the
  query sequence starting at the range's first frame (the acceptance run) and as the mean over
  ``--starts`` query starts lo, lo+2, …: max F1 at tolerance 5 (convention B) and precision at
  full recall at tolerance 2, each with its bootstrap 95 % interval over queries
  (``benchmarks/_bootstrap.py``: the query frames resampled, the same draws for every encoder
  and start, so differences are paired);
* SeqSLAM (defaults) and ``seqslam_peer`` (the C++ peer's settings) on the same queries;
* with ``--fmpr``, FMPR's tracker (its defaults: belief tracker, a *known start* = the
  reference frame of the first query, which the other methods are not given) over each encoder
  and, among the sequence baselines, over its own ``lowres`` (issue 13's "or FMPR's tracker";
  as ``deep_quality.py``'s ``fmpr`` rows);
* with ``--baseline NAME`` (one of the encoders), the paired difference encoder − baseline of
  every figure with its interval (the acceptance's "beats its untrained network");
* three properties of the centred, normalized descriptors (reference mean subtracted):
  ``C(q_t, q_t−1)`` (consecutive queries: the tube's novelty factor is one minus it), the
  *separation* ``(C(q, p_true) − mean C(q, p_other)) / sd C(q, p_other)`` (others = more than
  10 frames away), and the share of zero values.

Run::

    .venv/bin/python benchmarks/night_check.py [--weights random,ours,X.pt] [--baseline random]
        [--pair day_left:night_right] [--data-root ../shared/data] [--out out/bench/nc.md]
        [--cache out/cache/night_check | --no-cache] [--fmpr]   # .json beside --out

Each encoder's results are cached by its weights' hash and the settings, so a later run that
adds one encoder computes only that one (and the paired differences stay paired: the bootstrap
draws depend on the settings only).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import _bootstrap as bs
from _common import REPO, command_line, header, machine, single_thread, table

TOL = 5  # max F1 tolerance (the source's tables)
TOL_PFR = 2  # precision-at-full-recall tolerance (VPR-Bench's GardensPoint +-2)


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


def _state_hash(weights: str) -> str:
    """SHA-1 of an encoder's weights (shipped name or file): the cache key of its results."""
    from tubeloc.nn.weights import load_encoder, resolve_weights

    encoder, _ = load_encoder(resolve_weights(weights, ".pt"))
    h = hashlib.sha1(encoder.input_norm.encode())
    for k, v in sorted(encoder.state_dict().items()):
        h.update(k.encode())
        h.update(v.numpy().tobytes())
    return h.hexdigest()


def _write_cache(path: Path, runs: dict[str, list[dict[str, np.ndarray]]], props: Any) -> None:
    """Per-start draws of every method (plain arrays, no pickle) for a later run to reuse."""
    arrays = {}
    for label, per_start in runs.items():
        for key in ("f1", "pfr"):
            arrays[f"{label}|{key}"] = np.stack([r[key] for r in per_start])
    if props is not None:
        arrays["|props"] = np.asarray(props, np.float64)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _read_cache(path: Path) -> tuple[dict[str, list[dict[str, np.ndarray]]], Any]:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    props = tuple(float(x) for x in data.pop("|props")) if "|props" in data else None
    runs: dict[str, list[dict[str, np.ndarray]]] = {}
    for k in sorted(data):
        label, key = k.rsplit("|", 1)
        for i, row in enumerate(data[k]):
            if len(runs.setdefault(label, [])) <= i:
                runs[label].append({})
            runs[label][i][key] = row
    return runs, props


Figure = dict[str, Any]  # {"f1": value, "f1_boot": draws, "pfr": value, "pfr_boot": draws}


def _figures(per_start: list[dict[str, np.ndarray]]) -> dict[str, Figure]:
    """The acceptance run (first start) and the mean over starts, values and draws."""
    out = {}
    for what, runs in (("first", per_start[:1]), ("mean", per_start)):
        out[what] = {
            "f1": float(np.mean([r["f1"][0] for r in runs])),
            "f1_boot": np.mean([r["f1"][1:] for r in runs], axis=0),
            "pfr": float(np.mean([r["pfr"][0] for r in runs])),
            "pfr_boot": np.mean([r["pfr"][1:] for r in runs], axis=0),
        }
    return out


def _cell(fig: Figure, key: str) -> str:
    return bs.fmt(fig[key], fig[f"{key}_boot"])


def _diff_cell(a: Figure, b: Figure, key: str) -> str:
    return bs.fmt(a[key] - b[key], a[f"{key}_boot"] - b[f"{key}_boot"])


def main(argv: list[str] | None = None) -> int:
    single_thread()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="ours,warp,untrained,untrained-lcn")
    ap.add_argument("--baseline", default="", help="an encoder of --weights to diff against")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--range", default="100:200", help="frames START:STOP of map and queries")
    ap.add_argument("--pair", default="day_right:night_right", help="REFERENCE:QUERY traversals")
    ap.add_argument("--starts", type=int, default=10, help="query starts START, START+2, ...")
    ap.add_argument("--centers", default="domain", help="tubing centrings (comma list)")
    ap.add_argument("--boot", type=int, default=bs.N_BOOT, help="bootstrap draws")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--cache",
        type=Path,
        default=REPO / "out" / "cache" / "night_check",
        help="per-encoder results by weights hash and settings (reused when they match)",
    )
    ap.add_argument("--no-cache", dest="cache", action="store_const", const=None)
    ap.add_argument(
        "--fmpr", action="store_true", help="also FMPR's tracker (known start) per encoder"
    )
    args = ap.parse_args(argv)
    lo, hi = (int(x) for x in args.range.split(":"))
    ref_name, query_name = args.pair.split(":")
    starts = tuple(range(lo, lo + 2 * args.starts, 2))
    centers = [c for c in args.centers.split(",") if c]
    names = [w for w in args.weights.split(",") if w]
    if args.baseline and args.baseline not in names:
        print(f"--baseline {args.baseline} is not one of --weights", file=sys.stderr)
        return 2
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest

    if not (args.data_root / "vpr" / "gardens_point").is_dir():
        print(f"GardensPoint not found under {args.data_root}", file=sys.stderr)
        return 1
    ds = load_manifest(REPO / "datasets" / "gardens_point.toml", root=args.data_root)
    pair = ds.pair(ref_name, query_name)
    ref = ds.open(ref_name, start=lo, stop=hi)
    ref_frames = [f.image for f in ref]
    counts = bs.draws(hi - lo, args.boot, args.seed)
    ones = np.ones((1, hi - lo), np.int64)
    weights_all = np.concatenate([ones, counts])  # row 0 = the run itself

    def score(res: Any, gt: Any, start: int) -> dict[str, np.ndarray]:
        w = weights_all[:, start - lo :]
        gt = gt.select_queries(np.arange(start, hi))  # evaluate's rows: the frames run
        f1 = bs.weighted_metrics(res.reported, res.scores, gt, TOL, w)["f1_max"]
        pfr = bs.weighted_metrics(res.reported, res.scores, gt, TOL_PFR, w)
        return {"f1": f1, "pfr": pfr["precision_at_full_recall"]}

    figures: dict[str, dict[str, dict[str, Figure]]] = {}  # encoder -> method -> first/mean
    props: dict[str, tuple[float, float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ["(sequence baselines)", *names]:
            weights = _untrained(name, Path(tmp)) if name.startswith("untrained") else name
            runs: dict[str, list[dict[str, np.ndarray]]] = {}
            cache = None
            if args.cache is not None:
                key = {
                    "encoder": "" if name == "(sequence baselines)" else _state_hash(weights),
                    "pair": args.pair, "range": args.range, "starts": list(starts),
                    "boot": args.boot, "seed": args.seed, "centers": centers, "v": 1,
                }  # fmt: skip
                if args.fmpr:  # only then: the caches of runs without it stay valid
                    key["fmpr"] = True
                digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()
                cache = args.cache / f"{digest[:16]}.npz"
                if cache.is_file():
                    runs, cached_props = _read_cache(cache)
                    figures[name] = {label: _figures(r) for label, r in runs.items()}
                    if cached_props is not None:
                        props[name] = cached_props
                    print(f"cached: {name} ({cache})", file=sys.stderr)
                    continue
            for start in starts:
                q = ds.open(query_name, start=start, stop=hi)
                gt = ds.ground_truth(pair, ref, q)
                calls: list[tuple[str, list[str], dict]] = []
                known = {"fmpr": {"start_index": start}}  # GardensPoint: frame i <-> frame i
                if name == "(sequence baselines)":
                    calls.append(("", ["seqslam", "seqslam_peer"], {}))
                    if args.fmpr:
                        calls.append(("", ["fmpr"], known))
                else:
                    for k, center in enumerate(centers):
                        ov = {
                            "calc": {"weights": weights},
                            "nn": {"descriptor": "calc"},
                            "tubing": {"descriptor": "calc", "center": center},
                        }
                        calls.append((center, ["tubing"] + (["nn"] if k == 0 else []), ov))
                    if args.fmpr:
                        ov = {"calc": {"weights": weights}}
                        calls.append(
                            ("", ["fmpr"], {**ov, "fmpr": {**known["fmpr"], "descriptor": "calc"}})
                        )
                for center, methods, ov in calls:
                    run = evaluate(
                        ref, q, gt, methods, overrides=ov, tolerances=(TOL_PFR, TOL),
                        out_dir=None, init_starts=0,
                    )  # fmt: skip
                    for method, res in run.results.items():
                        label = f"tubing, center={center}" if method == "tubing" else method
                        if method == "fmpr":
                            label = "fmpr tracker (known start)"
                            if name == "(sequence baselines)":
                                label += ", lowres"
                        runs.setdefault(label, []).append(score(res, gt, start))
            figures[name] = {label: _figures(r) for label, r in runs.items()}
            if name != "(sequence baselines)":
                q_all = ds.open(query_name, start=lo, stop=hi)
                props[name] = _properties(weights, ref_frames, [f.image for f in q_all])
            if cache is not None:
                _write_cache(cache, runs, props.get(name))
            print(f"done: {name}", file=sys.stderr)

    text = header(
        "Night check: trained vs. untrained encoders", command_line("night_check.py", argv)
    )
    text += (
        f"\nGardensPoint {ref_name} → {query_name}, map = frames {lo}–{hi - 1}. Max F1 at "
        f"tolerance {TOL} (convention B) and precision at full recall (P@R=1) at tolerance "
        f"{TOL_PFR}, each with its bootstrap 95 % interval over queries ({args.boot} draws, "
        f"seed {args.seed}, shared by all rows: differences are paired). 'run' = the queries "
        f"from frame {lo} (the acceptance run); 'mean' = the mean over the query starts "
        f"{', '.join(map(str, starts[:2]))}, …, {starts[-1]}.\n\n"
    )
    head = ["encoder", "method", "max F1 ±5, run", "max F1 ±5, mean", "P@R=1 ±2, run",
            "P@R=1 ±2, mean"]  # fmt: skip
    rows = []
    for name, by_method in figures.items():
        for method, fig in by_method.items():
            rows.append(
                [name, method, _cell(fig["first"], "f1"), _cell(fig["mean"], "f1"),
                 _cell(fig["first"], "pfr"), _cell(fig["mean"], "pfr")]
            )  # fmt: skip
    text += table(head, rows)
    if args.baseline:
        base = figures[args.baseline]
        rows = []
        for name in names:
            if name == args.baseline:
                continue
            for method, fig in figures[name].items():
                if method not in base:
                    continue
                b = base[method]
                rows.append(
                    [name, method, _diff_cell(fig["first"], b["first"], "f1"),
                     _diff_cell(fig["mean"], b["mean"], "f1"),
                     _diff_cell(fig["first"], b["first"], "pfr"),
                     _diff_cell(fig["mean"], b["mean"], "pfr")]
                )  # fmt: skip
        text += (
            f"\n\nPaired differences encoder − {args.baseline} (same method; an interval above "
            "0 = better than the baseline at 95 %):\n\n" + table(head, rows)
        )
    text += "\n\nDescriptor properties (queries from frame {lo}):\n\n".replace("{lo}", str(lo))
    text += table(
        ["encoder", "C(q_t, q_t−1)", "separation", "zero share"],
        [[name, *p] for name, p in props.items()],
    )
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
        payload = {
            "machine": machine(),
            "pair": args.pair,
            "range": args.range,
            "starts": list(starts),
            "boot": args.boot,
            "seed": args.seed,
            "figures": {
                name: {
                    method: {
                        what: {
                            "f1_max_5": f["f1"],
                            "f1_max_5_ci": bs.interval(f["f1_boot"]),
                            "pfr_2": f["pfr"],
                            "pfr_2_ci": bs.interval(f["pfr_boot"]),
                        }
                        for what, f in fig.items()
                    }
                    for method, fig in by_method.items()
                }
                for name, by_method in figures.items()
            },
            "properties": props,
        }
        args.out.with_suffix(".json").write_text(json.dumps(payload, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
