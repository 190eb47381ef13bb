"""Large route maps (issue 14): build, file, open and per-frame search cost by map size.

For each size (default 10^4 and 10^5 references; ``--sizes 10000,100000,1000000``) a map of
synthetic ``lowres``-shaped descriptors (uint8, 64 x 48 = 3 072 values, compared by L1) is drawn
as a smooth random walk (neighbouring references look alike, as on a real route; no frame is
rendered), in a fresh subprocess so that its peak RSS is its own. Measured, one thread:

* build (one process): drawing the descriptors, building the HNSW indexes (nn's, and tubing's
  over its embedded references), saving the map with them (s), its peak RSS, file size (MB);
* search (a second process): open time (s), the stored index's load time, and peak RSS;
* nn, global search, per frame (median over ``--frames`` queries, ms): the linear search
  (``index=off``) and the candidate index (``--kind``, default ivfpq: PCA-64 proxy, 64-row shortlist
  re-ranked by the exact L1);
* recall@10 of the indexed search against the exact one on ``--recall-queries`` queries (the
  share of the exact top 10 that the indexed top 10 holds);
* tubing per frame on the same map, without and with its index: the first query (a full
  search, or the index's shortlist), tracking, and the share of answers within ±2.

FMPR at scale (its model needs rendered frames) is not measured here. Run::

    PYTHONPATH=src python benchmarks/map_scale.py [--sizes 10000,100000] [--frames 200]
        [--recall-queries 1000] [--out out/map_scale.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DIM = 3072


def _walk(n: int, rng, block: int = 8192):  # type: ignore[no-untyped-def]
    """``(n, DIM) uint8``: a smooth random walk (one-off data generation, in blocks)."""
    import numpy as np

    out = np.empty((n, DIM), np.uint8)
    cur = np.full(DIM, 128.0, np.float32)
    for lo in range(0, n, block):
        m = min(block, n - lo)
        steps = rng.normal(0, 8.0, (m, DIM)).astype(np.float32)
        walk = cur + np.cumsum(steps, axis=0)
        walk = 128 + 60 * np.sin(walk / 60.0)  # bounded, still smooth
        out[lo : lo + m] = walk.astype(np.uint8)
        cur = cur + steps.sum(axis=0)
    return out


def _build(n: int, tmp: Path, tubing_max: int, kind: str) -> dict:
    import numpy as np

    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    rng = np.random.default_rng(n)
    out: dict = {"n": n}
    t0 = time.perf_counter()
    data = _walk(n, rng)
    idx = np.arange(n)
    table = FrameTable(
        idx, [str(i) for i in idx], np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan),
        ["unknown"] * n,
    )  # fmt: skip
    nn = create_matcher("nn", {"nn": {"index": "off"}})
    key = nn.descriptor.key
    route = RouteMap(table, meta={"builder": "descriptors"})
    route.add_descriptors(DescriptorSet(key, "lowres", {}, "l1", data, idx))
    out["draw_s"] = round(time.perf_counter() - t0, 2)
    t0 = time.perf_counter()
    hn = create_matcher("nn", {"nn": {"index": kind}})
    hn.reset(route)  # builds the index into route.arrays: saved with the map
    tub = create_matcher("tubing", {"tubing": {"descriptor": "lowres", "index": kind}})
    if n <= tubing_max:
        tub.reset(route)  # and tubing's index over its embedded references
    out["index_build_s"] = round(time.perf_counter() - t0, 2)
    del hn, tub
    t0 = time.perf_counter()
    path = route.save(tmp / f"scale_{n}.tlmap", overwrite=True)
    out["save_s"] = round(time.perf_counter() - t0, 2)
    out["file_mb"] = round(path.stat().st_size / 1e6, 1)
    out["descriptor_mb"] = round(data.nbytes / 1e6, 1)
    out["build_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3, 1)
    return out


def _search(
    n: int, frames: int, recall_queries: int, tmp: Path, tubing_max: int, kind: str
) -> dict:
    """Open the map ``_build`` wrote and time the searches (a fresh process: its own RSS)."""
    import numpy as np

    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap

    rng = np.random.default_rng(n + 1)
    out: dict = {}
    path = tmp / f"scale_{n}.tlmap"
    nn = create_matcher("nn", {"nn": {"index": "off"}})
    key = nn.descriptor.key
    t0 = time.perf_counter()
    route = RouteMap.load(path)
    out["open_s"] = round(time.perf_counter() - t0, 2)
    data = route.descriptors(key).data
    # queries: references along the route plus noise
    pos = rng.integers(0, n, max(frames, recall_queries))
    noise = rng.integers(-6, 7, (pos.size, DIM))
    queries = np.clip(data[pos].astype(np.int16) + noise, 0, 255).astype(np.uint8)

    def per_frame(m, qs):  # type: ignore[no-untyped-def]
        times, answers = [], []
        for q in qs:
            t = time.perf_counter()
            answers.append(m.step_described(q))
            times.append((time.perf_counter() - t) * 1e3)
        return statistics.median(times), answers

    nn.reset(route)
    out["nn_linear_ms"], exact = per_frame(nn, queries[:frames])
    t0 = time.perf_counter()
    hn = create_matcher("nn", {"nn": {"index": kind}})
    hn.reset(route)
    out["index_open_s"] = round(time.perf_counter() - t0, 3)
    out["nn_index_ms"], approx = per_frame(hn, queries[:frames])
    # recall@10 against the exact search
    if recall_queries > frames:
        _, more = per_frame(nn, queries[frames:recall_queries])
        exact = exact + more
        _, more = per_frame(hn, queries[frames:recall_queries])
        approx = approx + more
    k = 10
    rec = [
        len(set(a.candidates[:k].tolist()) & set(e.candidates[:k].tolist())) / k
        for a, e in zip(approx[:recall_queries], exact[:recall_queries], strict=True)
    ]
    out["recall_at_10"] = round(float(np.mean(rec)), 4)
    out["top1_agreement"] = round(
        float(np.mean([a.ref_index == e.ref_index for a, e in zip(approx, exact, strict=True)])), 4
    )
    out["search_peak_rss_mb_nn"] = round(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3, 1
    )
    if n > tubing_max:  # tubing embeds the map in float32 (4x the uint8 descriptors)
        return out
    # tubing: initialization (full search, or the index) and tracking along a journey
    start = int(rng.integers(0, max(1, n - 2 * frames)))
    journey = np.minimum(n - 1, start + np.arange(frames))
    jq = np.clip(data[journey].astype(np.int16) + noise[:frames], 0, 255).astype(np.uint8)
    for tk in ("off", kind):
        tub = create_matcher("tubing", {"tubing": {"descriptor": "lowres", "index": tk}})
        t0 = time.perf_counter()
        tub.reset(route)
        reset_s = time.perf_counter() - t0
        times, states, right = [], [], 0
        for q, f in zip(jq, journey, strict=True):
            t = time.perf_counter()
            m = tub.step_described(q)
            times.append((time.perf_counter() - t) * 1e3)
            states.append(m.state)
            right += abs(m.ref_index - int(f)) <= 2
        tracking = [t for t, s in zip(times, states, strict=True) if s == "tracking"]
        out[f"tubing_{'index' if tk == kind else tk}"] = {
            "reset_s": round(reset_s, 2),
            "first_ms": round(times[0], 2),
            "tracking_ms": round(statistics.median(tracking), 3) if tracking else None,
            "tracking_share": round(len(tracking) / len(times), 3),
            "within_2": round(right / len(times), 3),
        }
        del tub
    out["search_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3, 1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="10000,100000")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--recall-queries", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=Path("out/map_scale.json"))
    ap.add_argument("--tubing-max", type=int, default=200_000, help="skip tubing above this")
    ap.add_argument("--kind", default="ivfpq", help="approximate index: ivfpq or hnsw")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--search", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--tmp", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if args.one is not None:
        import faiss

        faiss.omp_set_num_threads(1)
        print(json.dumps(_build(args.one, args.tmp, args.tubing_max, args.kind)))
        return 0
    if args.search is not None:
        import faiss

        faiss.omp_set_num_threads(1)
        res = _search(
            args.search, args.frames, args.recall_queries, args.tmp, args.tubing_max, args.kind
        )
        print(json.dumps(res))
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import git_hash, machine

    rows = []
    if args.out.is_file():  # sizes run earlier (e.g. 10^6 on its own) are kept
        rows = [r for r in json.loads(args.out.read_text()).get("rows", [])
                if str(r["n"]) not in args.sizes.split(",")]  # fmt: skip
    with tempfile.TemporaryDirectory(
        dir=args.out.parent if args.out.parent.is_dir() else None
    ) as t:
        for n in (int(s) for s in args.sizes.split(",")):
            row: dict = {}
            for step in ("--one", "--search"):
                res = subprocess.run(
                    [sys.executable, __file__, step, str(n), "--frames", str(args.frames),
                     "--recall-queries", str(args.recall_queries), "--tmp", t,
                     "--tubing-max", str(args.tubing_max), "--kind", args.kind],
                    capture_output=True, text=True, check=True,
                )  # fmt: skip
                row.update(json.loads(res.stdout.strip().splitlines()[-1]))
            rows.append(row)
            print(json.dumps(rows[-1]), flush=True)
    report = {"machine": machine(), "commit": git_hash(), "kind": args.kind, "rows": rows}
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
