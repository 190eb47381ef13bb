"""Large route maps (issue 14): build, file, open, per-frame search and localize RSS by map size.

For each size (default 10^4 and 10^5 references; ``--sizes 10000,100000,1000000``) two maps
are made, each step in a fresh subprocess so that its peak RSS is its own (one thread):

* the **walk map**: synthetic ``lowres``-shaped descriptors (uint8, 64 x 48 = 3 072 values,
  compared by L1), a smooth random walk (neighbouring references look alike, as on a real
  route; no frame is rendered), drawn block by block into a
  :class:`~tubeloc.route.rows.RowSpool` (the streaming build: above 256 MB the rows go to an
  anonymous temp file, never all in RAM); nn's and tubing's IVF-PQ candidate indexes are built
  on it and stored in the map;
* the **FMPR map**: the FMPR map of the ``tiny`` synthetic reference (76 rendered frames, one
  key frame) tiled to the size, its descriptors streamed the same way; every copy but the
  middle one is perturbed (uniform ±10 grey levels per value) so that the copies are not
  equal; key frames (with their patches) are kept on the 21 copies around the middle one only
  (a 10^6-row map with one key frame per 76 rows would hold ~13 000 key frames, ~18 GB of
  patches: that share is not realistic for a stored map, see docs/results.md §15). Its
  IVF-PQ index is built and stored.

Measured:

* build: time (drawing / indexes / save), peak RSS, file size, descriptor bytes;
* open (lazy by default above 256 MB of descriptors): ``RouteMap.load`` time;
* nn, global search, per frame (median, ms): linear (exact) and IVF-PQ (PCA-64 proxy, 64-row
  shortlist re-ranked by the exact L1); recall@10 of the indexed top 10 against the exact top
  10 (computed block-wise in one pass over the map) on ``--recall-queries`` queries (map rows
  plus uniform ±6 noise);
* tubing (``lowres``) without and with its index: reset, the first query (its initialization:
  the full search, or the index's shortlist) and tracking along a 200-frame journey; above
  ``--full-max`` references the linear variant is timed on its first query only (each full
  search embeds the whole map on the fly);
* FMPR with its index off and IVF-PQ: reset, tracking per frame (``step`` of the ``tiny``
  night_stops frames, the journey starting at the middle copy) and one forced
  re-localization (``_sequence_search`` with a full history, median of 3; once when linear at
  10^6);
* ``tubeloc localize`` peak RSS (the child's ``ru_maxrss``) for nn and tubing on the walk map
  and fmpr on the FMPR map, over the ``tiny`` night_stops frames, against the map's
  descriptor bytes;
* ``--flat SIZES``: the indexed per-frame times (nn, tubing's first query and tracking, FMPR's
  tracking and forced re-localization) of every size in one process, each query sent to every
  size in turn, so that a shared machine's changing load falls on all sizes alike (the
  tracking targets are ratios).

``--keep DIR`` keeps the maps between runs (a later run reuses them: e.g. 10^6 built once, then
``--sizes "" --flat 10000,100000,1000000``); ``--steps`` picks the measurements per size.

Run (the walk and FMPR maps of 10^6 need ~7 GB of disk under ``--tmp``, removed at the end)::

    PYTHONPATH=src nice -n 10 python benchmarks/map_scale.py [--sizes 10000,100000]
        [--frames 200] [--recall-queries 1000] [--out out/map_scale.json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

DIM = 3072
KIND = "ivfpq"
KF_COPIES = 10  # key frames on the middle copy and this many copies either side


def _peak_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3, 1)


def _walk(n: int, rng: Any, block: int = 8192) -> Any:
    """``(m, DIM) uint8`` blocks of a smooth random walk (one-off data generation)."""
    import numpy as np

    cur = np.full(DIM, 128.0, np.float32)
    for lo in range(0, n, block):
        m = min(block, n - lo)
        steps = rng.normal(0, 8.0, (m, DIM)).astype(np.float32)
        walk = cur + np.cumsum(steps, axis=0)
        yield (128 + 60 * np.sin(walk / 60.0)).astype(np.uint8)  # bounded, still smooth
        cur = cur + steps.sum(axis=0)


def _table(n: int) -> Any:
    import numpy as np

    from tubeloc.route.routemap import FrameTable

    idx = np.arange(n)
    nan = np.full(n, np.nan)
    return FrameTable(idx, [""] * n, nan, nan, nan, ["normal"] * n)


def _street(tmp: Path) -> Path:
    """The ``tiny`` synthetic dataset (rendered once per run)."""
    from tubeloc.synth import tiny_dataset

    root = tmp / "street"
    if not (root / "manifest.toml").is_file():
        tiny_dataset(root)
    return root


def _timed(fn: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


# ---- build ------------------------------------------------------------------------------------
def build_walk(n: int, tmp: Path) -> dict:
    import numpy as np

    from tubeloc.config import config_to_dict
    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import DescriptorSet, RouteMap
    from tubeloc.route.rows import RowSpool

    out: dict = {"n": n}
    t0 = time.perf_counter()
    spool = RowSpool(np.uint8)
    for block in _walk(n, np.random.default_rng(n)):
        spool.extend(block)
    data = spool.result()
    nn = create_matcher("nn", {"nn": {"index": KIND}})
    desc = nn.descriptor
    route = RouteMap(_table(n), meta={"builder": "descriptors"})
    route.add_descriptors(
        DescriptorSet(desc.key, "lowres", config_to_dict(desc.config), "l1", data, np.arange(n))
    )
    out["draw_s"] = round(time.perf_counter() - t0, 2)
    t0 = time.perf_counter()
    nn.reset(route)  # builds the index into route.arrays: saved with the map
    tub = create_matcher("tubing", {"tubing": {"descriptor": "lowres", "index": KIND}})
    tub.reset(route)  # and tubing's index over its embedded references
    out["index_build_s"] = round(time.perf_counter() - t0, 2)
    del nn, tub
    path, out["save_s"] = _timed(lambda: route.save(tmp / f"walk_{n}.tlmap", overwrite=True))
    out["save_s"] = round(out["save_s"], 2)
    out["file_mb"] = round(path.stat().st_size / 1e6, 1)
    out["descriptor_mb"] = round(data.nbytes / 1e6, 1)
    out["spooled"] = type(data).__name__ != "ndarray"
    out["build_peak_rss_mb"] = _peak_mb()
    return out


def build_fmpr(n: int, tmp: Path) -> dict:
    import numpy as np

    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import build_maps
    from tubeloc.route.fmpr.model import FmprModel
    from tubeloc.route.routemap import DescriptorSet, RouteMap
    from tubeloc.route.rows import RowSpool

    root = _street(tmp)
    out: dict = {"n": n}
    t0 = time.perf_counter()
    base = build_maps(open_source(root / "reference"), {"fmpr": create_matcher("fmpr")})["fmpr"]
    out["base_build_s"] = round(time.perf_counter() - t0, 2)
    model = FmprModel.from_route_map(base)
    (dset,) = base.descriptor_sets.values()
    src = np.asarray(dset.data)
    n0 = len(src)
    reps = -(-n // n0)
    mid = reps // 2
    t0 = time.perf_counter()
    rng = np.random.default_rng(n)
    spool = RowSpool(np.uint8)
    for c in range(reps):  # one copy at a time: streamed
        rows = src[: min(n0, n - c * n0)]
        if c != mid:
            noise = rng.integers(-10, 11, rows.shape, dtype=np.int16)
            rows = np.clip(rows.astype(np.int16) + noise, 0, 255).astype(np.uint8)
        spool.extend(rows)
    data = spool.result()
    keyframes: list = []
    for c in range(max(0, mid - KF_COPIES), min(reps, mid + KF_COPIES + 1)):
        for kf in model.keyframes:
            row = kf.ref_row + c * n0
            if row < n:
                keyframes.append(type(kf)(len(keyframes), row, row, kf.d_r, kf.theta, kf.patches,
                                          kf.e_local, kf.e_global, kf.e_mixed, kf.effective,
                                          kf.thumbnail, kf.apd_near, kf.apd_far))  # fmt: skip

    def tile(a: Any) -> Any:
        return np.resize(np.asarray(a), n)

    acc = np.asarray(model.accumulated_apd, np.float64)
    copy_of = np.arange(n) // n0
    big = FmprModel(
        dict(model.params), tile(model.motion_d[:n0]), tile(model.motion_d_tube[:n0]),
        tile(model.mean_intensity[:n0]), tile(model.d_ref),
        (tile(acc) + copy_of * acc[-1]).astype(np.float32),
        model.candidates[:0], model.candidate_theta[:0], keyframes,
    )  # fmt: skip
    route = RouteMap(_table(n), meta={"builder": "fmpr"})
    route.add_descriptors(
        DescriptorSet(dset.key, dset.name, dset.config, dset.metric, data, np.arange(n))
    )
    big.save_into(route)
    out["draw_s"] = round(time.perf_counter() - t0, 2)
    t0 = time.perf_counter()
    create_matcher("fmpr", {"fmpr": {"index": KIND}}).reset(route)  # its index, stored
    out["index_build_s"] = round(time.perf_counter() - t0, 2)
    path, save_s = _timed(lambda: route.save(tmp / f"fmpr_{n}.tlmap", overwrite=True))
    out["save_s"] = round(save_s, 2)
    out["file_mb"] = round(path.stat().st_size / 1e6, 1)
    out["descriptor_mb"] = round(data.nbytes / 1e6, 1)
    out["keyframes"] = len(keyframes)
    out["middle_start"] = int(mid * n0)
    out["build_peak_rss_mb"] = _peak_mb()
    return out


# ---- search -----------------------------------------------------------------------------------
def _exact_top(data: Any, queries: Any, k: int) -> Any:
    """``(m, k)`` rows of the exact L1 top ``k`` per query, one block-wise pass over ``data``
    (the block's own top ``k`` by partition, merged nearest first, ties by row)."""
    import numpy as np

    from tubeloc.describe.base import l1_distances
    from tubeloc.route.rows import blocks

    m = len(queries)
    best_d = np.zeros((m, 0), np.float32)
    best_r = np.zeros((m, 0), np.int64)
    for lo, block in blocks(data):
        d = l1_distances(queries, block)
        if d.shape[1] > k:
            part = np.argpartition(d, k - 1, axis=1)[:, :k]
            d = np.take_along_axis(d, part, 1)
            r = lo + part
        else:
            r = np.broadcast_to(lo + np.arange(d.shape[1]), d.shape)
        d = np.concatenate([best_d, d], axis=1)
        r = np.concatenate([best_r, r], axis=1)
        order = np.lexsort((r, d), axis=1)[:, :k]
        best_d = np.take_along_axis(d, order, 1)
        best_r = np.take_along_axis(r, order, 1)
    return best_r


def search_walk(n: int, args: argparse.Namespace) -> dict:
    import numpy as np

    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap
    from tubeloc.route.rows import is_lazy

    rng = np.random.default_rng(n + 1)
    out: dict = {}
    route, open_s = _timed(lambda: RouteMap.load(args.tmp / f"walk_{n}.tlmap"))
    out["open_s"] = round(open_s, 2)
    nn = create_matcher("nn", {"nn": {"index": "off"}})
    data = route.descriptors(nn.descriptor.key).data
    out["lazy"] = is_lazy(data)
    pos = rng.integers(0, n, max(args.frames, args.recall_queries))
    noise = rng.integers(-6, 7, (pos.size, DIM))
    queries = np.clip(data[pos].astype(np.int16) + noise, 0, 255).astype(np.uint8)

    def per_frame(m: Any, qs: Any) -> tuple[float, list]:
        times, answers = [], []
        for q in qs:
            t = time.perf_counter()
            answers.append(m.step_described(q))
            times.append((time.perf_counter() - t) * 1e3)
        return round(statistics.median(times), 3), answers

    nn.reset(route)
    lin_frames = args.frames if n <= args.full_max else min(args.frames, 10)
    out["nn_linear_frames"] = lin_frames
    out["nn_linear_ms"], exact = per_frame(nn, queries[:lin_frames])
    hn = create_matcher("nn", {"nn": {"index": KIND}})
    t0 = time.perf_counter()
    hn.reset(route)  # loads the stored index
    out["nn_reset_index_s"] = round(time.perf_counter() - t0, 2)
    out["nn_index_ms"], approx = per_frame(hn, queries[: args.frames])
    nq = args.recall_queries if n < 1_000_000 else min(args.recall_queries, args.recall_big)
    if len(approx) < nq:
        approx += per_frame(hn, queries[len(approx) : nq])[1]
    k = 10
    truth, exact_s = _timed(lambda: _exact_top(data, queries[:nq], k))
    out["recall_queries"] = nq
    out["exact_top10_s"] = round(exact_s, 1)
    rec = [len(set(a.candidates[:k].tolist()) & set(t.tolist())) / k
           for a, t in zip(approx[:nq], truth, strict=True)]  # fmt: skip
    out["recall_at_10"] = round(float(np.mean(rec)), 4)
    out["top1_agreement"] = round(
        float(np.mean([a.ref_index == int(t[0]) for a, t in zip(approx, truth, strict=True)])), 4
    )
    out["linear_agrees_with_exact"] = all(
        e.ref_index == int(t[0]) for e, t in zip(exact, truth, strict=False)
    )
    out["peak_rss_mb_nn"] = _peak_mb()
    del nn, hn
    # tubing: initialization (full search, or the index) and tracking along a journey
    start = int(rng.integers(0, max(1, n - 2 * args.frames)))
    journey = np.minimum(n - 1, start + np.arange(args.frames))
    jq = np.clip(data[journey].astype(np.int16) + noise[: args.frames], 0, 255).astype(np.uint8)
    for tk in ("off", KIND):
        tub = create_matcher("tubing", {"tubing": {"descriptor": "lowres", "index": tk}})
        _, reset_s = _timed(lambda tub=tub: tub.reset(route))
        frames = jq if tk != "off" or n <= args.full_max else jq[:1]
        times, states, right = [], [], 0
        for q, f in zip(frames, journey, strict=False):
            t = time.perf_counter()
            m = tub.step_described(q)
            times.append((time.perf_counter() - t) * 1e3)
            states.append(m.state)
            right += abs(m.ref_index - int(f)) <= 2
        tracking = [t for t, s in zip(times, states, strict=True) if s == "tracking"]
        out[f"tubing_{'index' if tk == KIND else tk}"] = {
            "reset_s": round(reset_s, 2),
            "frames": len(frames),
            "first_ms": round(times[0], 2),
            "tracking_ms": round(statistics.median(tracking), 3) if tracking else None,
            "tracking_share": round(len(tracking) / len(times), 3),
            "within_2": round(right / len(times), 3),
        }
        del tub
    out["peak_rss_mb"] = _peak_mb()
    return out


def search_fmpr(n: int, args: argparse.Namespace) -> dict:
    import numpy as np

    from tubeloc.describe.lowres import resize_to
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap

    built = json.loads((args.tmp / f"fmpr_{n}.json").read_text())
    start = int(built["middle_start"])
    route, open_s = _timed(lambda: RouteMap.load(args.tmp / f"fmpr_{n}.tlmap"))
    out: dict = {"open_s": round(open_s, 2)}
    source = open_source(_street(args.tmp) / "night_stops")
    frames = [resize_to(f.image, (640, 480)) for f in source]
    for kind in ("off", KIND):
        m = create_matcher("fmpr", {"fmpr": {"start_index": start, "index": kind}})
        _, reset_s = _timed(lambda m=m: m.reset(route))
        times, states, right = [], [], 0
        for f in frames:
            t = time.perf_counter()
            a = m.step(f)
            times.append((time.perf_counter() - t) * 1e3)
            states.append(a.state)
            right += a.ref_index is not None and start <= a.ref_index < start + 76
        tracked = [t for t, s in zip(times[5:], states[5:], strict=True) if s != "lost"]
        reps = 1 if (kind == "off" and n > args.full_max) else 3
        reloc = []
        for _ in range(reps):
            t = time.perf_counter()
            scores, _line, _off = m._sequence_search()
            reloc.append((time.perf_counter() - t) * 1e3)
        best = int(np.argmin(scores))
        out[f"fmpr_{'index' if kind == KIND else kind}"] = {
            "reset_s": round(reset_s, 2),
            "step_ms": round(statistics.median(tracked), 3) if tracked else None,
            "frames": len(frames),
            "in_middle_copy": round(right / len(frames), 3),
            "relocalization_ms": round(statistics.median(reloc), 2),
            "relocalization_in_middle_copy": start <= best < start + 76,
            "relocalization_row": best - start,  # relative to the middle copy's first row
            "relocalization_place": (best - start) % 76,  # the place within its copy
            "last_answer_row": None if a.ref_index is None else a.ref_index - start,
        }
        del m
    out["peak_rss_mb"] = _peak_mb()
    return out


def localize_rss(n: int, args: argparse.Namespace) -> dict:
    """Peak RSS of ``tubeloc localize`` (one child process per method)."""
    query = _street(args.tmp) / "night_stops"
    start = json.loads((args.tmp / f"fmpr_{n}.json").read_text())["middle_start"]
    runs = {
        "nn": ("walk", ["--method", "nn"]),
        "tubing": ("walk", ["--method", "tubing", "--set", "tubing.descriptor=lowres"]),
        "fmpr": ("fmpr", ["--method", "fmpr", "--start-index", str(start)]),
    }
    out: dict = {}
    for name, (which, extra) in runs.items():
        res_path = args.tmp / f"loc_{name}_{n}.jsonl"
        cmd = [sys.executable, "-m", "tubeloc", "localize", str(args.tmp / f"{which}_{n}.tlmap"),
               str(query), "--out", str(res_path), "--overwrite", "-q", *extra]  # fmt: skip
        wrapper = (
            "import resource, subprocess, sys, time; t = time.perf_counter(); "
            "r = subprocess.run(sys.argv[1:]); w = time.perf_counter() - t; "
            "print(r.returncode, w, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
        )
        got = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True,
                             text=True, check=True)  # fmt: skip
        rc, wall, rss = got.stdout.split()
        lines = res_path.read_text().splitlines() if res_path.is_file() else []
        out[name] = {"rc": int(rc), "wall_s": round(float(wall), 1),
                     "peak_rss_mb": round(int(rss) / 1e3, 1), "answers": len(lines)}  # fmt: skip
    return out


def flat(args: argparse.Namespace) -> dict:
    """Per-frame times of the indexed searches on every size of ``--flat``, interleaved frame by
    frame in one process (the machine's load is shared out evenly: the ratios are the result)."""
    import numpy as np

    from tubeloc.describe.lowres import resize_to
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap

    sizes = [int(v) for v in args.flat.split(",")]
    walk = {n: RouteMap.load(args.tmp / f"walk_{n}.tlmap") for n in sizes}
    fm = {n: RouteMap.load(args.tmp / f"fmpr_{n}.tlmap") for n in sizes}
    starts = {n: json.loads((args.tmp / f"fmpr_{n}.json").read_text())["middle_start"]
              for n in sizes}  # fmt: skip
    out: dict = {n: {} for n in sizes}

    def interleave(
        name: str, matchers: dict, inputs: dict, skip: int = 0, ok: tuple = ("tracking",)
    ) -> None:
        times: dict = {n: [] for n in sizes}
        states: dict = {n: [] for n in sizes}
        for i in range(len(next(iter(inputs.values())))):
            for n in sizes:
                t = time.perf_counter()
                a = matchers[n](inputs[n][i])
                times[n].append((time.perf_counter() - t) * 1e3)
                states[n].append(getattr(a, "state", ""))
        for n in sizes:
            keep = [t for t, s in zip(times[n][skip:], states[n][skip:], strict=True)
                    if not ok or s in ok]  # fmt: skip
            out[n][name] = round(statistics.median(keep), 3) if keep else None
            out[n][name + "_frames"] = len(keep)

    rng = np.random.default_rng(7)
    key = create_matcher("nn").descriptor.key
    nn_q, tub_q, tub_m, nn_m = {}, {}, {}, {}
    for n in sizes:
        data = walk[n].descriptors(key).data
        pos = rng.integers(0, n, args.frames)
        noise = rng.integers(-6, 7, (args.frames, DIM))
        nn_q[n] = np.clip(data[pos].astype(np.int16) + noise, 0, 255).astype(np.uint8)
        start = int(rng.integers(0, n - 2 * args.frames))
        journey = start + np.arange(args.frames)
        tub_q[n] = np.clip(data[journey].astype(np.int16) + noise, 0, 255).astype(np.uint8)
        hn = create_matcher("nn", {"nn": {"index": KIND}})
        hn.reset(walk[n])
        nn_m[n] = hn.step_described
        tub = create_matcher("tubing", {"tubing": {"descriptor": "lowres", "index": KIND}})
        tub.reset(walk[n])
        tub_m[n] = tub.step_described
    interleave("nn_index_ms", nn_m, nn_q, ok=())
    first = {n: [tub_q[n][0]] for n in sizes}
    interleave("tubing_index_first_ms", tub_m, first, ok=())  # its initialization
    interleave("tubing_index_tracking_ms", tub_m, {n: tub_q[n][1:] for n in sizes}, skip=5)
    source = open_source(_street(args.tmp) / "night_stops")
    frames = [resize_to(f.image, (640, 480)) for f in source]
    fmpr_m, fmpr_obj = {}, {}
    for n in sizes:
        m = create_matcher("fmpr", {"fmpr": {"start_index": starts[n], "index": KIND}})
        m.reset(fm[n])
        fmpr_m[n], fmpr_obj[n] = m.step, m
    fmpr_states = ("tracking", "keyframe", "stopped", "dead_slow")  # every frame not lost
    interleave("fmpr_index_step_ms", fmpr_m, {n: frames for n in sizes}, skip=5, ok=fmpr_states)
    reloc: dict[int, list[float]] = {n: [] for n in sizes}
    for _ in range(5):
        for n in sizes:
            t = time.perf_counter()
            fmpr_obj[n]._sequence_search()
            reloc[n].append((time.perf_counter() - t) * 1e3)
    for n in sizes:
        out[n]["fmpr_index_relocalization_ms"] = round(statistics.median(reloc[n]), 2)
    base = out[sizes[0]]
    for n in sizes:
        for k in [k for k in list(out[n]) if k.endswith("_ms") and base.get(k)]:
            out[n][k + "_ratio"] = round(out[n][k] / base[k], 3)
    out["peak_rss_mb"] = _peak_mb()
    return {str(k): v for k, v in out.items()}


STEPS = {"build-walk": build_walk, "build-fmpr": build_fmpr}
SEARCHES = {"search-walk": search_walk, "search-fmpr": search_fmpr, "localize": localize_rss}


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--sizes", default="10000,100000")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--recall-queries", type=int, default=1000)
    ap.add_argument(
        "--recall-big",
        type=int,
        default=1000,
        help="recall queries at 10^6 and above (each exact one reads the whole map)",
    )
    ap.add_argument(
        "--full-max",
        type=int,
        default=200_000,
        help="above this, linear searches are timed on a few frames only",
    )
    ap.add_argument("--out", type=Path, default=Path("out/map_scale.json"))
    ap.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: beside --out)")
    ap.add_argument(
        "--keep",
        type=Path,
        default=None,
        help="scratch folder kept between runs (maps already there are reused)",
    )
    ap.add_argument(
        "--steps",
        default="search-walk,search-fmpr,localize",
        help="measurements per size (after the builds)",
    )
    ap.add_argument(
        "--flat",
        default=None,
        help="sizes whose indexed per-frame times are interleaved in one process",
    )
    ap.add_argument("--step", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.step is not None:
        import cv2
        import faiss

        cv2.setNumThreads(1)
        faiss.omp_set_num_threads(1)
        if args.step == "flat":
            res = flat(args)
        elif args.step in STEPS:
            res = STEPS[args.step](args.n, args.tmp)
            kind = args.step.split("-")[1]
            (args.tmp / f"{kind}_{args.n}.json").write_text(json.dumps(res))
        else:
            res = SEARCHES[args.step](args.n, args)
        print(json.dumps(res))
        return 0
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import git_hash, machine

    sizes = [int(v) for v in args.sizes.split(",") if v]
    flat_sizes = [int(v) for v in args.flat.split(",")] if args.flat else []
    report: dict = {}
    if args.out.is_file():  # sizes run earlier (e.g. 10^6 on its own) are kept
        report = json.loads(args.out.read_text())
    rows = {r["n"]: r for r in report.get("rows", [])}
    report.setdefault("argv", []).append(sys.argv[1:])  # every run into this report
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        scratch = args.keep
    else:
        scratch = Path(tempfile.mkdtemp(prefix="map_scale-", dir=args.tmp or args.out.parent))

    def run(step: str, n: int) -> dict:
        cmd = [sys.executable, __file__, "--step", step, "--n", str(n), "--tmp", str(scratch),
               "--frames", str(args.frames), "--recall-queries", str(args.recall_queries),
               "--recall-big", str(args.recall_big), "--full-max", str(args.full_max)]  # fmt: skip
        if args.flat:
            cmd += ["--flat", args.flat]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode:
            print(res.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"{step} {n} failed (exit {res.returncode})")
        got = json.loads(res.stdout.strip().splitlines()[-1])
        got["step_wall_s"] = round(time.perf_counter() - t0, 1)
        print(step, n, json.dumps(got), flush=True)
        return got

    def write() -> None:
        report.update(machine=machine(), commit=git_hash(), kind=KIND)
        report["rows"] = [rows[n] for n in sorted(rows)]
        tmp_out = args.out.with_suffix(".json.tmp")
        tmp_out.write_text(json.dumps(report, indent=2))
        tmp_out.replace(args.out)

    def built(n: int) -> None:
        for kind in ("walk", "fmpr"):
            meta = scratch / f"{kind}_{n}.json"
            if not ((scratch / f"{kind}_{n}.tlmap").is_file() and meta.is_file()):
                got = run(f"build-{kind}", n)
                rows.setdefault(n, {"n": n})[f"build-{kind}"] = got
            else:  # built by an earlier run into --keep
                rows.setdefault(n, {"n": n}).setdefault(f"build-{kind}",
                                                        json.loads(meta.read_text()))  # fmt: skip

    try:
        for n in sizes:
            rows[n] = {"n": n}
            built(n)
            for step in args.steps.split(","):
                rows[n][step] = run(step, n)
            if not args.keep:  # disk: one size at a time
                for p in scratch.glob(f"*_{n}.tlmap"):
                    p.unlink()
            write()
        if flat_sizes:
            for n in flat_sizes:
                built(n)
            report["flat"] = run("flat", 0)
            write()
    finally:
        if not args.keep:
            shutil.rmtree(scratch, ignore_errors=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
