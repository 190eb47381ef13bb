"""FMPR offline route learning (issue 3, item 1): timing, map size, and the measurements behind
the defaults of :class:`tubeloc.route.fmpr.FmprBuildConfig`.

Sections (all by default; pick with ``--only``):

* ``timing`` — ``build_fmpr_map`` on a 5 000-frame 640 × 480 synthetic route (25 fps, a city
  drive with stops; rendered once into ``benchmarks/.cache/fmpr_offline_5000``), split by stage
  (decode, motion, descriptors, key-frame evaluation, HOG statistics, patches), and the route-map
  size per frame split into reference descriptors and key frames.
* ``stops`` — stop detection precision / recall against exact ground truth: synthetic routes with
  stops (``pose.csv``: ``stopped`` flag; "slow" = stopped or below 10 % of the median speed) and
  GardensPoint traversals resampled with stops and with real Nordland speed logs
  (``source_index.csv``: a frame repeating the previous source frame is a stop; "slow" = also
  < 0.15 source frames per frame over 9 frames), each clean and with ±2 px camera shake (a random
  sub-pixel translation per frame, as engine vibration). Prints the defaults' P/R per sequence
  and the grid search behind ``motion_*``, ``stop_fraction``, ``dead_slow_fraction`` and
  ``threshold_quantile`` (score: mean over sequences of the F1 of "stop" and of "not normal").
* ``stride`` — effect of ``global_stride`` on the effective blocks (Jaccard index of each key
  frame's effective blocks against stride 1) and on the time of the HOG statistics.
* ``keyframes`` — key frames and patches on GardensPoint day_left / day_right and the synthetic
  demo reference; single-NN precision (tolerance 2) of GardensPoint day_right queries against the
  day_left map at its key frames, at its rejected candidates and at all frames.

Run::

    .venv/bin/python benchmarks/fmpr_offline.py [--only timing,stops,stride,keyframes]
        [--data-root ../shared/data] [--cache benchmarks/.cache] [--frames 5000]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import REPO, command_line, header, single_thread, table

SECTIONS = ("timing", "stops", "stride", "keyframes")
SHIFTS = ((0, 1), (2, 1), (4, 2), (4, 1))  # motion search (max_shift, step) candidates
SHAKE_PX = 2.0


# ---- data -----------------------------------------------------------------------------------


def benchmark_route(cache: Path, frames: int) -> Path:
    """The timing route: one 640 x 480 reference traversal at 25 fps with stops (rendered once)."""
    from tubeloc.synth import ProfileConfig, preset, write_dataset

    out = cache / ("fmpr_offline_5000" if frames == 5000 else f"fmpr_offline_{frames}")
    if not (out / "manifest.toml").is_file():
        cfg = preset("demo")
        profile = ProfileConfig("stops", speed=8.0, n_stops=4, stop_s=5.0, n_dead_slow=2)
        ref = dataclasses.replace(cfg.traversals[0], profile=profile)
        length = frames / 25.0 * 8.5  # a little more than the frames need at ~8 m/s
        cfg = dataclasses.replace(
            cfg,
            name="fmpr offline benchmark route",
            traversals=(ref,),
            length=length,
            fps=25.0,
            max_frames=frames,
        )
        print(f"rendering {frames} frames into {out} (once) ...", file=sys.stderr)
        write_dataset(cfg, out, overwrite=True)
    return out


def synthetic_demo(cache: Path) -> Path:
    from tubeloc.synth import write_dataset

    out = cache / "synth_demo"
    if not (out / "manifest.toml").is_file():
        write_dataset("demo", out, overwrite=True)
    return out


def resampled_gardens_point(cache: Path, data_root: Path) -> list[Path]:
    """GardensPoint traversals replayed with stops and real Nordland speed (cached)."""
    from tubeloc.synth import resample_traversal

    gp = data_root / "vpr" / "gardens_point"
    out = []
    for name, query, profile in (
        ("gp_day_left_stops", "day_left", "stops"),
        ("gp_day_right_nordland_spring", "day_right", "nordland:spring"),
        ("gp_day_left_nordland_fall", "day_left", "nordland:fall"),
        ("gp_night_right_nordland_spring", "night_right", "nordland:spring"),
    ):
        folder = cache / "fmpr_stops" / name
        if not (folder / "manifest.toml").is_file():
            resample_traversal(
                gp / query, "synchronized", gp / query, profile, folder, name="query"
            )
        out.append(folder / "query")
    return out


def stop_truth(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(stopped, slow)`` per frame from ``pose.csv`` or ``source_index.csv`` (module doc)."""
    pose = folder / "pose.csv"
    if pose.is_file():
        rows = list(csv.DictReader(pose.open()))
        speed = np.array([float(r["speed"]) for r in rows])
        stopped = np.array([int(r["stopped"]) for r in rows], bool)
        return stopped, stopped | (speed <= 0.1 * np.median(speed))
    rows = list(csv.DictReader((folder / "source_index.csv").open()))
    src = np.array([int(r["source_frame"]) for r in rows])
    repeat = np.r_[False, src[1:] == src[:-1]]
    padded = np.r_[np.full(4, src[0]), src, np.full(4, src[-1])]
    rate = (padded[8:] - padded[:-8]) / 8.0
    return repeat, repeat | (rate <= 0.15)


# ---- sections -------------------------------------------------------------------------------


def section_timing(args: argparse.Namespace) -> str:
    from tubeloc.io.frames import open_source
    from tubeloc.route.fmpr import STAGES, build_fmpr_map
    from tubeloc.route.routemap import RouteMap

    folder = benchmark_route(args.cache, args.frames) / "reference"
    source = open_source(folder, metadata=str(folder / "metadata.csv"))
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    route = build_fmpr_map(source, timings=timings)
    total = time.perf_counter() - t0
    n = route.n_frames
    with tempfile.TemporaryDirectory() as tmp:
        path = route.save(Path(tmp) / "route.tlmap")
        file_bytes = path.stat().st_size
        RouteMap.load(path)
    desc = sum(d.data.nbytes + d.frame_index.nbytes for d in route.descriptor_sets.values())
    key = sum(a.nbytes for k, a in route.arrays.items() if k.startswith("keyframe/"))
    other = sum(a.nbytes for k, a in route.arrays.items() if k.startswith("fmpr/"))
    patches = sum(len(k.attrs["patches"]) for k in route.keyframes)
    rows = [[s, timings[s], 1e3 * timings[s] / n] for s in STAGES]
    rows.append(["total (wall)", total, 1e3 * total / n])
    motion = route.summary()["motion"]
    out = [
        f"Route: {_shown(folder)} ({n} frames, 640 x 480, motion {motion}); "
        f"{len(route.keyframes)} key frames, {patches} patches; single thread.\n",
        table(["stage", "seconds", "ms / frame"], rows),
        "",
        table(
            ["route-map part", "bytes", "bytes / frame"],
            [
                ["reference descriptors (lowres, normal frames)", desc, desc / n],
                ["key frames (maps, patches x 169 shifts, thumbnails)", key, key / n],
                ["FMPR curves (fmpr/*)", other, other / n],
                ["file on disk (SQLite)", file_bytes, file_bytes / n],
            ],
        ),
    ]
    return "\n".join(out)


def _stream_d(folder: Path, shake: float, seed: int = 0) -> dict[tuple[int, int], np.ndarray]:
    """``d_i`` of one traversal for every motion search in :data:`SHIFTS`, decoded once."""
    import cv2

    from tubeloc.describe.lowres import resize_to
    from tubeloc.io.frames import open_source
    from tubeloc.route.fmpr.motion import MotionMeter

    rng = np.random.default_rng(seed)
    meters = {s: MotionMeter(max_shift=s[0], shift_step=s[1]) for s in SHIFTS}
    curves: dict[tuple[int, int], list[float]] = {s: [] for s in SHIFTS}
    for frame in open_source(folder):
        work = resize_to(frame.image, (640, 480))
        if shake > 0:
            dx, dy = rng.uniform(-shake, shake, 2)
            warp = np.array([[1, 0, dx], [0, 1, dy]], np.float32)
            work = cv2.warpAffine(work, warp, (640, 480), borderMode=cv2.BORDER_REFLECT)
        for s, meter in meters.items():
            curves[s].append(meter(work))
    return {s: np.asarray(v) for s, v in curves.items()}


def _prf(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    tp = float((pred & truth).sum())
    p = tp / max(float(pred.sum()), 1.0)
    r = tp / max(float(truth.sum()), 1.0)
    return p, r, (2 * p * r / (p + r) if p + r > 0 else 0.0)


def section_stops(args: argparse.Namespace) -> str:
    from tubeloc.route.fmpr import FmprBuildConfig
    from tubeloc.route.fmpr.motion import label_motion

    demo = synthetic_demo(args.cache)
    folders = [demo / "dusk_stops", demo / "night_stops"]
    folders.append(benchmark_route(args.cache, args.frames) / "reference")
    if (args.data_root / "vpr").is_dir():
        folders += resampled_gardens_point(args.cache, args.data_root)
    cache = args.cache / "fmpr_stops" / "d_curves.npz"
    stored = dict(np.load(cache)) if cache.is_file() else {}
    sequences = []
    for folder in folders:
        for shake in (0.0, SHAKE_PX):
            key = f"{folder.parent.name}/{folder.name}@{shake}"
            if not all(f"{key}/{s}" in stored for s in SHIFTS):
                print(f"motion curves of {key} ...", file=sys.stderr)
                for s, d in _stream_d(folder, shake).items():
                    stored[f"{key}/{s}"] = d
            sequences.append((key, stop_truth(folder)))
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **stored)

    def score(shift, window, quantile, sf, df, offset=0):
        rows, f1s = [], []
        for key, (stopped, slow) in sequences:
            d = stored[f"{key}/{shift}"]
            lab = label_motion(
                d, np.full(d.shape, 100.0), window=window, stop_fraction=sf,
                dead_slow_fraction=df, quantile=quantile, floor=0.5, stop_offset=offset,
            )  # fmt: skip
            m = np.asarray(lab.motion)
            ps, rs, fs = _prf(m == "stop", stopped)
            pn, rn, fn = _prf(m != "normal", slow)
            f1s += [fs, fn]
            lost = int(((m != "normal") & ~slow).sum())
            rows.append([key, len(d), int(stopped.sum()), ps, rs, pn, rn, lost])
        return float(np.mean(f1s)), float(np.min(f1s)), rows

    c = FmprBuildConfig()
    default = ((c.motion_max_shift, c.motion_shift_step), c.motion_window, c.threshold_quantile,
               c.stop_fraction, c.dead_slow_fraction)  # fmt: skip
    mean, worst, rows = score(*default)
    out = [
        f"Defaults: search ±{default[0][0]} px step {default[0][1]}, window {default[1]}, "
        f"quantile {default[2]}, fractions {default[3]} / {default[4]}: mean F1 {mean:.3f}, "
        f"worst {worst:.3f} (@2.0 = with ±{SHAKE_PX:g} px camera shake).\n",
        table(
            [
                "sequence",
                "frames",
                "stopped",
                "stop P",
                "stop R",
                "not-normal P",
                "not-normal R",
                "normal frames dropped",
            ],
            rows,
        ),
        "",
    ]
    offsets = [[k, *score(*default, offset=k)[:2]] for k in (0, 2, 5, 10)]
    out += [
        "Stop frame offset (refinement a) with the other defaults:\n",
        table(["stop_offset", "mean F1", "worst F1"], offsets),
        "",
    ]
    grid = []
    fractions = [round(x, 2) for x in np.arange(0.2, 0.71, 0.05)]
    for shift, window, quantile in itertools.product(SHIFTS, (1, 3, 5, 7), (0.5, 0.75, 0.9)):
        for sf in fractions:
            for df in [f for f in fractions if f > sf][:4]:  # T_stop < T_dead-slow (spec)
                m, w, _ = score(shift, window, quantile, sf, df)
                grid.append((m, w, shift, window, quantile, sf, df))
    grid.sort(key=lambda g: -g[0])

    def best_of(pred):
        return max((g for g in grid if pred(g)), key=lambda g: g[0])

    lines = []
    for label, pred in (
        *[(f"search ±{s[0]} step {s[1]}", lambda g, s=s: g[2] == s) for s in SHIFTS],
        *[(f"window {w}", lambda g, w=w: g[3] == w) for w in (1, 3, 5, 7)],
        *[(f"quantile {q}", lambda g, q=q: g[4] == q) for q in (0.5, 0.75, 0.9)],
        (f"default search, window and quantile ({default[0]}, {default[1]}, {default[2]})",
         lambda g: g[2] == default[0] and g[3] == default[1] and g[4] == default[2]),
    ):  # fmt: skip
        g = best_of(pred)
        lines.append([label, g[0], g[1], f"±{g[2][0]}/{g[2][1]}", g[3], g[4], g[5], g[6]])
    out.append("Best setting under each constraint (grid over the rest):\n")
    out.append(
        table(
            [
                "constraint",
                "mean F1",
                "worst F1",
                "search",
                "window",
                "quantile",
                "stop frac",
                "dead-slow frac",
            ],
            lines,
        )
    )
    return "\n".join(out)


def section_stride(args: argparse.Namespace) -> str:
    from scipy.stats import spearmanr

    from tubeloc.io.frames import open_source
    from tubeloc.route.fmpr import FmprBuildConfig, learn_route

    rows = []
    routes = [synthetic_demo(args.cache) / "reference"]
    routes.append(benchmark_route(args.cache, args.frames) / "reference")
    for folder in routes:
        base = None
        for stride in (1, 2, 4, 8):
            source = open_source(folder, metadata=str(folder / "metadata.csv"))
            t0 = time.perf_counter()
            learned = learn_route(source, FmprBuildConfig(global_stride=stride))
            total = time.perf_counter() - t0
            kfs = learned.model.keyframes
            if base is None:
                base = kfs
            rank, top, jac = [], [], []
            for a, b in zip(base, kfs, strict=True):
                roi = np.isfinite(a.e_global)
                rank.append(spearmanr(a.e_global[roi], b.e_global[roi]).statistic)
                top_a = set(np.argsort(-np.nan_to_num(a.e_mixed, nan=-1).ravel())[:10].tolist())
                top_b = set(np.argsort(-np.nan_to_num(b.e_mixed, nan=-1).ravel())[:10].tolist())
                top.append(len(top_a & top_b) / 10)
                jac.append(
                    (a.effective & b.effective).sum() / max((a.effective | b.effective).sum(), 1)
                )
            rows.append([
                f"{folder.parent.name}/{folder.name}", stride, len(kfs),
                float(np.mean([k.effective.sum() for k in kfs])) if kfs else 0.0,
                float(np.mean(rank)), float(np.min(rank)), float(np.mean(top)),
                float(np.mean(jac)), learned.timings["hog_statistics"], total,
            ])  # fmt: skip
    return table(
        ["route", "global_stride", "key frames", "effective blocks / kf",
         "E_G rank corr. vs stride 1 (mean)", "(min)", "top-10 E_M blocks shared",
         "effective-block Jaccard", "HOG statistics s", "learning s"],
        rows,
    )  # fmt: skip


def section_keyframes(args: argparse.Namespace) -> str:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.io.frames import open_source
    from tubeloc.route.fmpr import FmprBuildConfig, learn_route

    lowres = DESCRIPTORS.create("lowres")
    rows = []
    jobs = [("synthetic demo reference", synthetic_demo(args.cache) / "reference", None)]
    gp = args.data_root / "vpr" / "gardens_point"
    if gp.is_dir():
        jobs += [("GardensPoint day_left", gp / "day_left", gp / "day_right"),
                 ("GardensPoint day_right", gp / "day_right", None)]  # fmt: skip
    nn_rows: list[list[object]] = []
    for label, folder, query in jobs:
        meta = folder / "metadata.csv"
        for l_expected in (FmprBuildConfig().l_expected, 1.0):
            config = FmprBuildConfig(l_expected=l_expected)
            source = open_source(folder, metadata=str(meta) if meta.is_file() else None)
            learned = learn_route(source, config, lowres=lowres)
            model = learned.model
            kfs = model.keyframes
            sizes = [len(p.blocks) for k in kfs for p in k.patches]
            rows.append([
                label, l_expected, len(learned.frames), len(learned.reference_rows),
                f"{learned.fps:.1f}",
                len(model.candidates), len(kfs), len(sizes),
                float(np.mean(sizes)) if sizes else 0.0, max(sizes) if sizes else 0,
            ])  # fmt: skip
            if query is None:
                continue
            # Single NN of every day_right frame against the day_left reference descriptors.
            refs = learned.reference_descriptors
            ref_index = learned.frames.frame_index[learned.reference_rows]
            qsrc = open_source(query)
            hits = []
            for frame in qsrc:
                dist = lowres.distances(lowres.describe_query(frame.image), refs)
                hits.append(abs(int(ref_index[int(np.argmin(dist))]) - frame.index) <= 2)
            hit = np.asarray(hits)
            kf_index = np.array([k.frame_index for k in kfs], np.int64)
            cand_index = learned.frames.frame_index[learned.reference_rows[model.candidates]]
            rejected = np.setdiff1d(cand_index, kf_index)
            nn_rows.append([
                f"{label} -> day_right, L_expected {l_expected}",
                f"{hit[kf_index].mean():.3f} ({len(kf_index)})" if len(kf_index) else "-",
                f"{hit[rejected].mean():.3f} ({len(rejected)})" if len(rejected) else "-",
                f"{hit.mean():.3f} ({len(hit)})",
            ])  # fmt: skip
    out = [
        table(
            [
                "route",
                "L_expected s",
                "frames",
                "reference frames",
                "fps used",
                "potential key frames",
                "key frames",
                "patches",
                "blocks / patch (mean)",
                "(max)",
            ],
            rows,
        ),
        "",
    ]
    if nn_rows:
        out.append("Single-NN precision (lowres, tolerance 2) of the query frames at:\n")
        out.append(table(["pairing", "key frames", "rejected candidates", "all frames"], nn_rows))
    out += ["", _theta_check(args, lowres)]
    return "\n".join(out)


def _theta_check(args: argparse.Namespace, lowres) -> str:
    """Is θ_p (eq. 3.8) a distinctiveness measure? θ and the k-means split applied to *every*
    reference frame (not only the few spaced candidates); single-NN precision of the query
    frames whose true place is in each group."""
    from tubeloc.describe.lowres import resize_to
    from tubeloc.io.dataset import load_manifest
    from tubeloc.route.fmpr import FmprBuildConfig
    from tubeloc.route.fmpr.keyframes import (
        average_d_ref,
        candidate_distances,
        kmeans_two,
        neighbourhood_mask,
        theta,
    )
    from tubeloc.route.fmpr.motion import MotionMeter

    config = FmprBuildConfig()
    jobs = [(synthetic_demo(args.cache) / "manifest.toml", None, "reference", q)
            for q in ("day_varying", "night_stops")]  # fmt: skip
    if (args.data_root / "vpr").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"
        jobs += [(gp, args.data_root, "day_left", "day_right"),
                 (gp, args.data_root, "day_right", "night_right")]  # fmt: skip
    rows = []
    for manifest, root, ref_name, query_name in jobs:
        ds = load_manifest(manifest, root=root)
        ref_src, query_src = ds.open(ref_name), ds.open(query_name)
        gt = ds.ground_truth(ds.pair(ref_name, query_name), ref_src, query_src)
        meter = MotionMeter(config.motion_region, config.motion_max_shift, config.motion_shift_step)
        refs, queries, d = [], [], []
        for frame in ref_src:
            work = resize_to(frame.image, config.working_size)
            refs.append(lowres.describe(work))
            queries.append(lowres.describe_query(work))
            d.append(meter(work))
        refs_a, d_a = np.stack(refs), np.asarray(d)
        n = len(refs_a)
        th = theta(
            candidate_distances(np.stack(queries), refs_a),
            neighbourhood_mask(np.arange(n), n, config.neighbourhood_radius),
        )
        low, _ = kmeans_two(th[np.isfinite(th)])
        reported = np.array(
            [int(np.argmin(lowres.distances(lowres.describe_query(f.image), refs_a)))
             for f in query_src]
        )  # fmt: skip
        correct = gt.is_correct(reported, 2)
        place = gt.representative()  # true reference frame of each query (-1: none)
        ok = place >= 0
        groups = {
            "low-θ cluster (would be key frames)": np.flatnonzero(low),
            "high-θ cluster": np.flatnonzero(~low),
            "lowest-θ quarter": np.argsort(th)[: n // 4],
            "highest-θ quarter": np.argsort(th)[-(n // 4) :],
            "d_r > ceil(AVG d_ref)": np.flatnonzero(
                np.nan_to_num(d_a, nan=0.0) > np.ceil(average_d_ref(d_a))
            ),
            "all": np.arange(n),
        }
        row: list[object] = [f"{manifest.parent.name}: {ref_name} -> {query_name}"]
        for members in groups.values():
            sel = ok & np.isin(place, members)
            row.append(f"{correct[sel].mean():.3f} ({int(sel.sum())})" if sel.any() else "-")
        rows.append(row)
    return (
        "θ_p on every reference frame: single-NN precision (lowres, tolerance 2) of the query "
        "frames whose true place lies in each group (number of such queries):\n\n"
        + table(["pairing", *groups], rows)
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(SECTIONS))
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--frames", type=int, default=5000, help="frames of the timing route")
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    args = ap.parse_args(argv)
    single_thread()
    logging.basicConfig(level=logging.WARNING)
    sections = [s for s in args.only.split(",") if s]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        ap.error(f"unknown section {unknown[0]!r} (valid: {', '.join(SECTIONS)})")
    text = [header("FMPR offline route learning", command_line("fmpr_offline.py", argv))]
    funcs = {"timing": section_timing, "stops": section_stops, "stride": section_stride,
             "keyframes": section_keyframes}  # fmt: skip
    for name in sections:
        t0 = time.perf_counter()
        body = funcs[name](args)
        text.append(f"#### {name} ({time.perf_counter() - t0:.0f} s)\n\n{body}\n")
        print(text[-1], flush=True)
    if args.out:
        args.out.write_text("\n".join(text), encoding="utf-8")
    return 0


def _shown(path: Path) -> str:
    """``path`` relative to the repository when inside it (no machine-specific prefixes)."""
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)


if __name__ == "__main__":
    raise SystemExit(main())
