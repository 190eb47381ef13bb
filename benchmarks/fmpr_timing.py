"""FMPR online: time per frame and its split, flatness in map size against SeqSLAM; quality sweeps.

Timing (default). The route is the synthetic ``demo`` street (640 x 480, 503 reference frames,
key frames with patches; rendered into ``benchmarks/.cache/synth_demo`` on first use), learned
with :func:`tubeloc.route.fmpr.build_fmpr_map`. Query frames are decoded into memory first (the
target excludes decoding); every frame then goes through ``FmprMatcher.step`` (query
description included) and the matcher's own split is collected: ``extract`` (the lowres query
descriptor at 9 shifts), ``motion`` (motion region at the map's shifts, tube smoothing,
classification), ``tracking`` (tube fit, search window, eq. 3.23–3.24, the lost-track probes),
``kf_stage1`` (SS, decision, peaks), ``kf_stage2`` (patch HOG and the 169 dot products),
``relocalize`` (only when lost), the rest = bookkeeping. Warm-up pass first, then ``--repeats``
passes; medians over all frames of all passes.

Flatness: the same route tiled to ``--sizes`` reference frames (descriptors, frames table and key
frames repeated; the journey starts in the middle copy), FMPR against SeqSLAM (causal, ``sad``,
the same query frames) in the same run, search-only times and FMPR's full step.

Kernel sets (``--kernels numpy,numba``): ``fmpr.kernels`` of each run; the sets run in the same
process, alternating per run (the order flipped from one run to the next), with a table of
their medians and ratios; the map-size rows time every set. Last, the first two ``step(frame)``
calls of fresh processes: numba compiling into an empty ``NUMBA_CACHE_DIR``, loading that cache,
and numpy (``--no-compile-time`` skips them).

Single-threaded (the target is one CPU core): the thread variables are set before numpy loads.

Quality (``--quality``): the variant table behind the defaults of :class:`FmprConfig`:
precision at recall 1 (tolerance 2 / 5 frames) and PR AUC (B, tol 2) of FMPR variants on the
GardensPoint pairings, GardensPoint resampled with a Nordland speed log, Corridor and the
synthetic demo queries; ``nn`` and ``seqslam`` rows for reference. Run::

    .venv/bin/python benchmarks/fmpr_timing.py [--sizes 1000,10000,100000] [--repeats 3]
        [--kernels numpy,numba]
    .venv/bin/python benchmarks/fmpr_timing.py --quality [--variants "a:zeta=3;b:zeta=8"]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from _common import REPO, command_line, emit, header, single_thread, table  # noqa: E402

PARTS = ("extract", "motion", "tracking", "kf_stage1", "kf_stage2", "relocalize")


# ---- data -----------------------------------------------------------------------------------


def demo_dataset(cache: Path) -> Path:
    manifest = cache / "synth_demo" / "manifest.toml"
    if not manifest.is_file():
        from tubeloc.synth import write_dataset

        print("rendering the synthetic demo street (once) ...", file=sys.stderr)
        write_dataset("demo", cache / "synth_demo", overwrite=True)
    return manifest


def decode(source: Any, size: tuple[int, int] = (640, 480)) -> list[np.ndarray]:
    from tubeloc.describe.lowres import resize_to

    return [resize_to(f.image, size) for f in source]


def tiled_map(route: Any, n: int) -> Any:
    """``route`` (an FMPR map of normal frames) repeated to ``n`` reference rows."""
    from tubeloc.route.fmpr.model import FmprModel
    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    model = FmprModel.from_route_map(route)
    (dset,) = route.descriptor_sets.values()
    n0 = len(dset)
    reps = -(-n // n0)
    data = np.ascontiguousarray(np.tile(dset.data, (reps, 1))[:n])
    keyframes = []
    for c in range(reps):
        for kf in model.keyframes:
            row = kf.ref_row + c * n0
            if row < n:
                keyframes.append(type(kf)(len(keyframes), row, row, kf.d_r, kf.theta, kf.patches))
    tile = lambda a: np.resize(np.asarray(a), n)  # noqa: E731
    big = FmprModel(
        dict(model.params),
        tile(model.motion_d[:n0]),
        tile(model.motion_d_tube[:n0]),
        tile(model.mean_intensity[:n0]),
        tile(model.d_ref),
        tile(model.accumulated_apd),
        model.candidates[:0],
        model.candidate_theta[:0],
        keyframes,
    )
    table_ = FrameTable(
        np.arange(n), [""] * n, np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan),
        ["normal"] * n,
    )  # fmt: skip
    out = RouteMap(table_, meta={"builder": "fmpr"})
    out.add_descriptors(
        DescriptorSet(dset.key, dset.name, dset.config, dset.metric, data, np.arange(n))
    )
    big.save_into(out)
    if "fmpr/patch_shifts" in route.arrays:
        out.arrays["fmpr/patch_shifts"] = route.arrays["fmpr/patch_shifts"]
    return out


def tiled_plain(data: np.ndarray, desc: Any, n: int) -> Any:
    from tubeloc.config import config_to_dict
    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    big = np.ascontiguousarray(np.resize(data, (n, data.shape[1])))
    t = FrameTable(np.arange(n), [""] * n, *[np.full(n, np.nan)] * 3, ["normal"] * n)
    out = RouteMap(t)
    out.add_descriptors(
        DescriptorSet(desc.key, desc.name, config_to_dict(desc.config), desc.metric, big,
                      np.arange(n))
    )  # fmt: skip
    return out


# ---- timing -----------------------------------------------------------------------------------


def run_split(matcher: Any, route: Any, frames: list[np.ndarray], repeats: int) -> dict:
    """Per-frame totals and parts (ms) over ``repeats`` passes after one warm-up pass."""
    samples: dict[str, list[float]] = {k: [] for k in (*PARTS, "total", "match", "other")}
    states: dict[str, int] = {}
    for rep in range(repeats + 1):
        matcher.reset(route)
        for f in frames:
            t0 = time.perf_counter()
            m = matcher.step(f)
            total = (time.perf_counter() - t0) * 1e3
            if rep == 0:
                continue
            tm = matcher.timing
            samples["total"].append(total)
            samples["match"].append(tm["match"])
            for k in PARTS:
                samples[k].append(tm.get(k, 0.0))
            inner = sum(tm.get(k, 0.0) for k in PARTS if k != "extract")
            samples["other"].append(max(0.0, total - tm["extract"] - inner))
            key = m.state.split(":")[0]
            states[key] = states.get(key, 0) + 1
    out = {k: np.asarray(v) for k, v in samples.items()}
    out["states"] = states  # type: ignore[assignment]
    return out


def split_table(results: dict[str, dict]) -> str:
    head = ["run", "frames", "total median", "total p90", "total mean", *PARTS, "other",
            "stage 1: frames, ms when run", "stage 2: frames, ms when run",
            "re-localization: frames, ms"]  # fmt: skip
    rows = []
    for label, r in results.items():
        when = []
        for part in ("kf_stage1", "kf_stage2", "relocalize"):
            ran = r[part][r[part] > 0]
            share = f"{len(ran) / max(1, len(r[part])):.0%}"
            when.append(f"{share}, {np.median(ran):.3f}" if len(ran) else "0%")
        rows.append(
            [label, len(r["total"]), float(np.median(r["total"])),
             float(np.percentile(r["total"], 90)), float(r["total"].mean()),
             *[float(np.median(r[k])) for k in PARTS], float(np.median(r["other"])), *when]
        )  # fmt: skip
    return table(head, rows)


def timing(args: argparse.Namespace) -> str:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.describe.lowres import _float_descriptors
    from tubeloc.io.dataset import load_manifest
    from tubeloc.match import create_matcher
    from tubeloc.route.build import build_route_map
    from tubeloc.route.fmpr import build_fmpr_map

    ds = load_manifest(demo_dataset(args.cache))
    reference = ds.open("reference")
    t0 = time.perf_counter()
    route = build_fmpr_map(reference)
    print(f"FMPR map of the demo reference: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    (dset,) = route.descriptor_sets.values()
    queries = {q: decode(ds.open(q)) for q in ("day_varying", "dusk_stops")}
    text = ""
    kernel_sets = args.kernels

    def make(name: str, kernels: str, **settings: Any) -> Any:
        return create_matcher(name, {name: {"kernels": kernels, **settings}})

    def suffix(kernels: str) -> str:
        return "" if len(kernel_sets) == 1 and kernels == "auto" else f" [{kernels}]"

    # -- the split (kernel sets alternating, the order flipped from one run to the next) --------
    results = {}
    flip = False
    for q, frames in queries.items():
        for name in ("fmpr", "fmpr_nokf"):
            for k in kernel_sets[::-1] if flip else kernel_sets:
                label = f"{name} on {q}{suffix(k)}"
                results[label] = run_split(make(name, k), route, frames, args.repeats)
                print(f"split: {label}", file=sys.stderr)
            flip = not flip
    results = {k: results[k] for k in sorted(results, key=lambda x: (x.split(" [")[0],
                                                                    x))}  # fmt: skip
    n_kf = len(route.keyframes)
    n_patches = sum(len(k.attrs.get("patches", [])) for k in route.keyframes)
    text += (
        f"#### Time per frame and its split (ms; median over every frame of {args.repeats} "
        f"passes)\n\nRoute: synthetic demo reference, {len(dset)} reference frames, {n_kf} key "
        f"frames with {n_patches} patches; queries at 640 x 480 decoded beforehand. 'total' = "
        "one `step(frame)` call (query descriptor included); parts are medians of their own, so "
        "they need not add up to the total's median.\n\n" + split_table(results) + "\n\n"
    )
    states = {k: v["states"] for k, v in results.items()}
    text += "States per run: " + "; ".join(f"{k}: {v}" for k, v in states.items()) + "\n\n"
    if len(kernel_sets) > 1:
        text += ratio_table(results, kernel_sets) + "\n\n"
    # -- descriptor: the exact integer path against the float64 path it replaced ------------
    lowres = DESCRIPTORS.create("lowres")
    frames = queries["day_varying"][:100]
    new = _median_per_frame(lambda f: lowres.describe_query(f), frames)
    old = _median_per_frame(lambda f: _float_descriptors(f, lowres.region, lowres.shifts), frames)
    same = all(
        np.array_equal(lowres.describe_query(f), _float_descriptors(f, lowres.region,
                                                                    lowres.shifts))
        for f in frames
    )  # fmt: skip
    text += (
        "Query descriptor (lowres, 9 shifts, 640 x 480): exact integer area sampling "
        f"{new:.3f} ms vs. the float64 bilinear reads it replaced {old:.3f} ms "
        f"(same bytes on all {len(frames)} frames: {same}).\n\n"
    )
    # -- flatness in map size vs. SeqSLAM -------------------------------------------------------
    sad = DESCRIPTORS.create("sad")
    sad_refs = build_route_map(reference, [sad]).descriptors(sad.key).data
    frames = queries["day_varying"]
    sad_queries = [sad.describe_query(f) for f in frames]
    rows = []
    base: dict[str, float] = {}
    for n in args.sizes:
        big = tiled_map(route, n)
        start = (n // len(dset)) // 2 * len(dset)
        fm = {}
        for k in kernel_sets:
            for name in ("fmpr", "fmpr_nokf"):
                m = make(name, k, start_index=start)
                r = run_split(m, big, frames, max(1, args.repeats // 2))
                fm[name + suffix(k)] = (float(np.median(r["total"])), float(np.median(r["match"])))
        seq = create_matcher("seqslam")
        seq.reset(tiled_plain(sad_refs, sad, n))
        limit = len(frames) if n <= 10_000 else min(len(frames), 60)
        for q in sad_queries[:12]:
            seq.step_described(q)  # warm-up (fills the sequence window)
        times = []
        for q in sad_queries[12:limit]:
            t0 = time.perf_counter()
            seq.step_described(q)
            times.append((time.perf_counter() - t0) * 1e3)
        seq_ms = statistics.median(times)
        reloc_ms = _relocalization_ms(big, frames, start)
        cells: dict[str, float] = {}
        for k in kernel_sets:
            cells["fmpr" + suffix(k)] = fm["fmpr" + suffix(k)][0]
            cells["fmpr search" + suffix(k)] = fm["fmpr" + suffix(k)][1]
            cells["fmpr_nokf" + suffix(k)] = fm["fmpr_nokf" + suffix(k)][0]
        cells["seqslam search"] = seq_ms
        if not base:
            base = dict(cells)
        rows.append(
            [f"{n:,}", *[cells[k] for k in cells], *[cells[k] / base[k] for k in cells],
             reloc_ms]
        )  # fmt: skip
        print(f"size {n}: {cells}", file=sys.stderr)
        del big
    head = ["references", *cells, *[f"{c} ×" for c in cells], "one re-localization"]
    text += (
        "#### Time per frame vs. map size (ms, medians; × = ratio to the smallest map)\n\n"
        "The demo route tiled; the journey (day_varying) starts in the middle copy. 'fmpr total'"
        " = a whole `step(frame)` (query descriptor included), 'search' = everything after the "
        "descriptor (FMPR: motion, tracking, key frames; SeqSLAM: difference column, "
        "enhancement, line search on its 64 x 32 sad descriptor). 'one re-localization' = one "
        "lost-track sequence search over the whole map (only run when the track is lost).\n\n"
        + table(head, rows)
        + "\n"
    )
    return text


def ratio_table(results: dict[str, dict], kernel_sets: list[str]) -> str:
    """Medians of every kernel set per run and their ratio to the first set's."""
    runs = sorted({k.split(" [")[0] for k in results})
    parts = ("extract", "motion", "tracking")
    head = ["run", *[f"{k} median" for k in kernel_sets],
            *[f"{k} / {kernel_sets[0]}" for k in kernel_sets[1:]],
            *[f"{k}: {p}" for k in kernel_sets for p in parts]]  # fmt: skip
    rows = []
    for run in runs:
        med = [float(np.median(results[f"{run} [{k}]"]["total"])) for k in kernel_sets]
        split = [float(np.median(results[f"{run} [{k}]"][p])) for k in kernel_sets
                 for p in parts]  # fmt: skip
        rows.append([run, *med, *[m / med[0] for m in med[1:]], *split])
    return "#### Kernel sets in the same run (ms, medians; ratio to the first set)\n\n" + table(
        head, rows
    )


def compile_times() -> str:
    """First ``step(frame)`` of a fresh process: numba compiling (an empty NUMBA_CACHE_DIR),
    loading its cache (the same directory again), and numpy's, each in its own subprocess."""
    import subprocess
    import tempfile

    code = (
        "import time, numpy as np\n"
        "t0 = time.perf_counter()\n"
        "import tubeloc.match.fmpr\n"
        "from tubeloc.match import create_matcher\n"
        "from tubeloc.route.fmpr import build_fmpr_map\n"
        "from tubeloc.io.frames import ArraySource, SourceOptions\n"
        "rng = np.random.default_rng(0)\n"
        "frames = rng.integers(0, 256, (12, 480, 640), dtype=np.uint8)\n"
        "route = build_fmpr_map(ArraySource(frames, SourceOptions()))\n"
        "m = create_matcher('fmpr', {'fmpr': {'kernels': KERNELS}})\n"
        "m.reset(route)\n"
        "t1 = time.perf_counter()\n"
        "m.step(frames[0]); m.step(frames[1])\n"
        "t2 = time.perf_counter()\n"
        "print(f'{t2 - t1:.3f}')\n"
    )
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label, k in (("numba, empty cache (compiles)", "numba"),
                         ("numba, cache filled", "numba"), ("numpy", "numpy")):  # fmt: skip
            r = subprocess.run([sys.executable, "-c", code.replace("KERNELS", repr(k))],
                               env=env, capture_output=True, text=True, check=True)  # fmt: skip
            out.append(f"{label}: {float(r.stdout.strip().splitlines()[-1]):.2f} s")
    return "First two `step(frame)` calls of a fresh process: " + "; ".join(out) + ".\n\n"


def _median_per_frame(fn: Any, frames: list[np.ndarray], repeats: int = 5) -> float:
    for f in frames[:5]:
        fn(f)
    times = []
    for _ in range(repeats):
        for f in frames:
            t0 = time.perf_counter()
            fn(f)
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _relocalization_ms(route: Any, frames: list[np.ndarray], start: int) -> float:
    from tubeloc.match import create_matcher

    m = create_matcher("fmpr", {"fmpr": {"start_index": start}})
    m.reset(route)
    for f in frames[:12]:
        m.step(f)
    m._sequence_search()  # the pooled references are built on the first search
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        m._sequence_search()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


# ---- quality sweeps ---------------------------------------------------------------------------


def quality_jobs(args: argparse.Namespace) -> list[tuple[str, Path, str, str, Path | None]]:
    jobs: list[tuple[str, Path, str, str, Path | None]] = []
    gp = REPO / "datasets" / "gardens_point.toml"
    if (args.data_root / "vpr").is_dir():
        for ref, query in (("day_left", "day_right"), ("day_right", "night_right"),
                           ("day_left", "night_right")):  # fmt: skip
            jobs.append((f"GP {ref}->{query}", gp, ref, query, args.data_root))
        jobs.append(("Corridor", REPO / "datasets" / "corridor.toml", "ref", "query",
                     args.data_root))  # fmt: skip
        resampled = args.cache / "gp_night_nordland"
        if not (resampled / "manifest.toml").is_file():
            from tubeloc.io.dataset import load_manifest
            from tubeloc.synth import resample_traversal

            ds = load_manifest(gp, root=args.data_root)
            resample_traversal(ds.traversal("night_right").path, "synchronized",
                               ds.traversal("day_right").path, "nordland:spring", resampled,
                               name="query", overwrite=True)  # fmt: skip
        jobs.append(("GP night, Nordland speed", resampled / "manifest.toml", "reference",
                     "query", None))  # fmt: skip
    manifest = demo_dataset(args.cache)
    for q in ("day_varying", "dusk_stops", "night_stops", "winter_offset"):
        jobs.append((f"demo {q}", manifest, "reference", q, None))
    return jobs


def quality(args: argparse.Namespace) -> str:
    from tubeloc.config import parse_overrides
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.eval.metrics import evaluate_method
    from tubeloc.io.dataset import load_manifest
    from tubeloc.match import create_matcher
    from tubeloc.route.build import build_route_map
    from tubeloc.route.fmpr import build_fmpr_map

    lowres, sad = DESCRIPTORS.create("lowres"), DESCRIPTORS.create("sad")
    variants = [("fmpr", "fmpr", {}), ("fmpr_nokf", "fmpr_nokf", {})]
    for spec in filter(None, (args.variants or "").split(";")):
        label, _, settings = spec.partition(":")
        items = [s for s in settings.split(",") if s]
        method = "fmpr"
        if items and items[0].startswith("method="):
            method = items.pop(0).split("=", 1)[1]
        variants.append((label, method, parse_overrides([f"{method}.{s}" for s in items])))
    variants += [("nn", "nn", {}), ("seqslam", "seqslam", {})]
    jobs = quality_jobs(args)
    maps: dict[tuple[str, str], Any] = {}
    cells: dict[str, list[str]] = {v[0]: [] for v in variants}
    means: dict[str, list[float]] = {v[0]: [] for v in variants}
    for label, manifest, ref, query, root in jobs:
        ds = load_manifest(manifest, root=root)
        r, q = ds.open(ref), ds.open(query)
        gt = ds.ground_truth(ds.pair(ref, query), r, q)
        key = (str(manifest), ref)
        if key not in maps:
            maps[key] = (build_fmpr_map(r, lowres=lowres), build_route_map(r, [lowres, sad]))
        fmpr_map, plain = maps[key]
        frames, idx = [], []
        for f in q:
            frames.append(f.image)
            idx.append(f.index)
        gt_sel = gt.select_queries(np.array(idx))
        described = {d.key: [d.describe_query(f) for f in frames] for d in (lowres, sad)}
        for vlabel, method, overrides in variants:
            m = create_matcher(method, overrides)
            fm = method.startswith("fmpr")
            m.reset(fmpr_map if fm else plain)
            qd = described[m.descriptor.key]
            out = [m.step_described(d, f) for d, f in zip(qd, frames, strict=True)]
            rep = np.array([a.ref_index for a in out])
            sc = np.array([a.score for a in out], float)
            met = evaluate_method(rep, sc, gt_sel, [2, 5])
            p2, p5 = met["precision_at_full_recall"]["2"], met["precision_at_full_recall"]["5"]
            cells[vlabel].append(f"{p2:.3f} / {p5:.3f} / {met['auc']['2']:.2f}")
            means[vlabel].append(p2)
        print(f"quality: {label}", file=sys.stderr)
    head = ["variant", *[j[0] for j in jobs], "mean P t2"]
    rows = [[v, *cells[v], float(np.mean(means[v]))] for v in cells]
    return (
        "#### FMPR variants: precision at recall 1 (tol 2 / tol 5) / AUC (B, tol 2)\n\n"
        + table(head, rows)
        + "\n"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--quality", action="store_true", help="the variant table instead")
    ap.add_argument("--variants", default=None, help='"label:key=v,key=v;label2:..."')
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    ap.add_argument("--kernels", default="auto",
                    help="fmpr.kernels sets to time in the same run, alternating "
                         "(e.g. numpy,numba; default: auto)")  # fmt: skip
    ap.add_argument("--no-compile-time", action="store_true",
                    help="skip the first-call (numba compile) times")  # fmt: skip
    args = ap.parse_args(argv)
    args.sizes = [int(s) for s in args.sizes.split(",")]
    args.kernels = [k for k in args.kernels.split(",") if k]
    for k in args.kernels:
        if k not in ("auto", "numpy", "numba"):
            ap.error(f"--kernels: {k!r} is not auto, numpy or numba")
    single_thread()
    logging.basicConfig(level=logging.ERROR)
    import tubeloc.match.fmpr  # noqa: F401  (registers fmpr, fmpr_nokf)

    cmd = command_line("fmpr_timing.py", argv)
    title = "FMPR quality variants" if args.quality else "FMPR online timing"
    body = quality(args) if args.quality else timing(args)
    if not args.quality and not args.no_compile_time:
        body += compile_times()
    text = header(title, cmd.strip()) + "\n" + body
    return emit(text, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
