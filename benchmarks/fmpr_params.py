"""FMPR parameter study: tube width N (the source's table 3.2) and the unpublished settings.

For every dataset the FMPR map is built once per *build* setting, the query frames and their
``lowres`` descriptions are computed once, and each *matcher* setting is run over them through
the streaming protocol (``step_described(desc, frame)``, exactly what ``tubeloc eval`` does).
Reported: precision at recall 1 (every query answered) at tolerances 2, 5 and 15 frames, per
dataset and averaged. Datasets: GardensPoint (as recorded, and resampled with the real Nordland
spring / winter speed logs so they contain stops and speed changes), the synthetic ``demo``
street (varying speed, stops, dusk, night, winter offset) and the synthetic ``nordland`` preset
(the street driven with real Nordland speed profiles). Run::

    .venv/bin/python benchmarks/fmpr_params.py [--study tube|all] [--quick] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from _common import REPO, command_line, emit, header, single_thread, table

TOLS = (2, 5, 15)


def datasets(data_root: Path, cache: Path, quick: bool) -> list[tuple[str, Path, str, str, Any]]:
    """``(label, manifest, reference, query, root)`` of every dataset of the study."""
    from tubeloc.io.dataset import load_manifest
    from tubeloc.synth import resample_traversal, write_dataset

    jobs: list[tuple[str, Path, str, str, Any]] = []
    gp = REPO / "datasets" / "gardens_point.toml"
    if (data_root / "vpr").is_dir():
        pairs = [
            ("day_left", "day_right"),
            ("day_right", "night_right"),
            ("day_left", "night_right"),
        ]
        for ref, q in pairs:
            jobs.append((f"GP {ref}->{q}", gp, ref, q, data_root))
        ds = load_manifest(gp, root=data_root)
        for season in ("spring",) if quick else ("spring", "winter"):
            for ref, q in pairs[:2]:
                out = cache / f"gp_{q}_on_{ref}_nordland_{season}"
                if not (out / "manifest.toml").is_file():
                    resample_traversal(
                        ds.traversal(q).path,
                        "synchronized",
                        ds.traversal(ref).path,
                        f"nordland:{season}",
                        out,
                        name="query",
                        overwrite=True,
                    )
                jobs.append(
                    (
                        f"GP {ref}->{q}, Nordland {season} speed",
                        out / "manifest.toml",
                        "reference",
                        "query",
                        None,
                    )
                )
    else:
        print(f"no real data at {data_root}: GardensPoint rows skipped", file=sys.stderr)
    demo = cache / "synth_demo"
    if not (demo / "manifest.toml").is_file():
        write_dataset("demo", demo, overwrite=True)
    for q in (
        ("day_varying", "dusk_stops")
        if quick
        else ("day_varying", "dusk_stops", "night_stops", "winter_offset")
    ):
        jobs.append((f"synth demo {q}", demo / "manifest.toml", "reference", q, None))
    if not quick and (data_root / "vpr" / "nordland_gps").is_dir():
        nord = cache / "synth_nordland"
        if not (nord / "manifest.toml").is_file():
            write_dataset("nordland", nord, overwrite=True)
        for q in ("nordland_spring", "nordland_winter"):
            jobs.append((f"synth {q} speed", nord / "manifest.toml", "reference", q, None))
    return jobs


class Prepared:
    """One dataset with its query frames, descriptions and ground truth in memory."""

    def __init__(self, label: str, manifest: Path, ref: str, query: str, root: Any) -> None:
        from tubeloc.describe import DESCRIPTORS
        from tubeloc.io.dataset import load_manifest

        ds = load_manifest(manifest, root=root)
        self.label = label
        self.reference = ds.open(ref)
        qsrc = ds.open(query)
        self.gt_full = ds.ground_truth(ds.pair(ref, query), self.reference, qsrc)
        self.lowres = DESCRIPTORS.create("lowres")
        frames = list(qsrc)
        self.frames = [f.image for f in frames]
        self.indices = np.array([f.index for f in frames])
        self.descs = [self.lowres.describe_query(f) for f in self.frames]
        self.gt = self.gt_full.select_queries(self.indices)
        self._maps: dict[str, Any] = {}

    def route(self, build: dict[str, Any]) -> Any:
        from tubeloc.route.builders import fmpr_build_config
        from tubeloc.route.fmpr import build_fmpr_map

        key = repr(sorted(build.items()))
        if key not in self._maps:
            cfg = fmpr_build_config({"fmpr_build": build})
            self._maps[key] = build_fmpr_map(self.reference, cfg, lowres=self.lowres)
        return self._maps[key]

    def run(self, build: dict[str, Any], match: dict[str, Any], method: str = "fmpr") -> dict:
        from tubeloc.eval.metrics import evaluate_method
        from tubeloc.match import create_matcher

        matcher = create_matcher(method, {method: match})
        matcher.reset(self.route(build))
        reported = np.full(len(self.frames), -1, np.int64)
        scores = np.full(len(self.frames), np.nan)
        t0 = time.perf_counter()
        for i, (d, f) in enumerate(zip(self.descs, self.frames, strict=True)):
            m = matcher.step_described(d, f)
            reported[i], scores[i] = m.ref_index, m.score
        ms = (time.perf_counter() - t0) * 1e3 / len(self.frames)
        res = evaluate_method(reported, scores, self.gt, list(TOLS))
        return {"p": {t: res["precision_at_full_recall"][str(t)] for t in TOLS}, "ms": ms}


def sweep(
    prepared: list[Prepared], variants: Iterable[tuple[str, dict, dict, str]], tol: int
) -> tuple[list[str], list[list[object]]]:
    rows = []
    for label, build, match, method in variants:
        vals = []
        for p in prepared:
            vals.append(p.run(build, match, method)["p"][tol])
            print(f"  {label} on {p.label}: {vals[-1]:.3f}", file=sys.stderr)
        rows.append([label, *vals, float(np.mean(vals))])
    head = ["setting", *[p.label for p in prepared], "average"]
    return head, rows


# A run where the track drifts: no lost-track re-localization and a narrow fixed search range,
# so only key-frame recognition can pull a wrong track back.
DRIFT = {"relocalize": False, "zeta": 3, "adaptive_zeta": False}


def keyframe_studies() -> list[tuple[str, list[tuple[str, dict, dict, str]], int]]:
    """Does key-frame recognition pay off: the source's recognition, our verification of a
    confirmed peak, per-key-frame SS bounds, the tube after a recognition; with the defaults and
    in the drift setting (:data:`DRIFT`)."""
    variants: list[tuple[str, dict, dict, str]] = [
        ("fmpr_nokf (tracking only)", {}, {}, "fmpr_nokf"),
        ("key frames as the source (no verification)",
         {}, {"keyframe_verify": False, "keyframe_reset": "keyframe"}, "fmpr"),
        ("key frames + verification (default)", {}, {}, "fmpr"),
        ("+ per-key-frame SS bounds", {}, {"ss_bounds": "keyframe"}, "fmpr"),
        ("+ verification over 5 frames", {}, {"verify_frames": 5}, "fmpr"),
        ("+ tube shifted, not restarted", {}, {"keyframe_tube": "shift"}, "fmpr"),
    ]  # fmt: skip
    drift = [(label, b, {**m, **DRIFT}, meth) for label, b, m, meth in variants[:4]]
    return [
        ("Key frames with the default settings (tolerance 5)", variants, 5),
        ("Key frames in the drift setting: relocalize off, zeta 3 fixed (tolerance 5)", drift, 5),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", choices=("tube", "keyframes", "all"), default="all")
    ap.add_argument("--quick", action="store_true", help="fewer datasets (a smoke run)")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    single_thread()
    args.cache.mkdir(parents=True, exist_ok=True)
    prepared = [Prepared(*job) for job in datasets(args.data_root, args.cache, args.quick)]
    cmd = command_line("fmpr_params.py", argv)
    text = header("FMPR parameter study (precision at recall 1)", cmd.strip()) + "\n"
    studies: list[tuple[str, list[tuple[str, dict, dict, str]], int]] = [
        (
            "Tube width N (source table 3.2; tolerance 15)",
            [(f"N = {n}", {}, {"tube_size": n}, "fmpr") for n in (4, 6, 8, 10, 20, 30, 40)],
            15,
        ),
        (
            "Tube width N (tolerance 5)",
            [(f"N = {n}", {}, {"tube_size": n}, "fmpr") for n in (4, 6, 8, 10, 20, 30, 40)],
            5,
        ),
    ]
    if args.study == "keyframes":
        studies = []
    if args.study in ("keyframes", "all"):
        studies += keyframe_studies()
    if args.study == "all":
        studies += [
            (
                "Search range zeta and its adaptive widening (tolerance 5)",
                [
                    (
                        f"zeta = {z}{', adaptive' if a else ''}",
                        {},
                        {"zeta": z, "adaptive_zeta": a, "zeta_max": max(z, 15)},
                        "fmpr",
                    )
                    for z in (3, 5, 10, 15)
                    for a in (False, True)
                ],
                5,
            ),
            (
                "Key frames, lost-track re-localization (tolerance 5)",
                [
                    ("fmpr (key frames + relocalize)", {}, {}, "fmpr"),
                    ("fmpr, relocalize off", {}, {"relocalize": False}, "fmpr"),
                    ("fmpr_nokf (tracking only)", {}, {}, "fmpr_nokf"),
                    ("fmpr_nokf, relocalize off", {}, {"relocalize": False}, "fmpr_nokf"),
                ],
                5,
            ),
            (
                "Stage-1 thresholds T_matched / T_unmatched and peak threshold (tolerance 5)",
                [
                    (
                        f"T_m {tm}, T_u {tu}, peak {pk}",
                        {},
                        {"t_matched": tm, "t_unmatched": tu, "peak_threshold": pk},
                        "fmpr",
                    )
                    for tm, tu, pk in (
                        (0.9, 0.5, 0.55),
                        (0.95, 0.6, 0.6),
                        (0.8, 0.4, 0.5),
                        (1.0, 0.5, 0.55),
                        (0.9, 0.3, 0.45),
                    )
                ],
                5,
            ),
            (
                "Query motion thresholds (factor on the map's T_stop, T_dead-slow; tolerance 5)",
                [
                    (
                        f"motion_scale {s}, rule {r}",
                        {},
                        {"motion_scale": s, "motion_rule": r},
                        "fmpr",
                    )
                    for s in (0.5, 1.0, 2.0)
                    for r in ("both", "tube")
                ],
                5,
            ),
        ]
    for title, variants, tol in studies:
        head, rows = sweep(prepared, variants, tol)
        text += f"\n#### {title}\n\n" + table(head, rows) + "\n"
        print(text.split("####")[-1], file=sys.stderr)
    return emit(text, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
