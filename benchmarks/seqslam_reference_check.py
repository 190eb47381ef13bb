"""SeqSLAM faithfulness check against a public C++ SeqSLAM run, plus the baseline table.

A public C++ SeqSLAM run with its own code and defaults (64 x 32, CLAHE clip 20 with OpenCV's
default 8 x 8 tiles on the thumbnail, enhancement window 10, centred 30-frame sequences, 15
velocities in [0.9, 1.6]) gives precision at full recall (argmin per query, tolerance 2) 0.490 on
GardensPoint day_left -> day_right, 0.375 on day_right -> night_right and 0.095 on
day_left -> night_right (issue 11; the 0.685 / 0.225 of issue 2 were a wrong measurement).
``tubeloc.match.seqslam.REFERENCE_RUN`` (= the ``seqslam_peer`` matcher) must reproduce them
within 0.02; the earlier one-tile reading is ``REFERENCE_RUN_ONE_TILE``. The default causal
settings must not be worse than single NN on the same descriptor.

This script prints, through the public evaluation harness (:func:`tubeloc.eval.run.evaluate` on
the dataset manifests in ``datasets/``):

1. precision at full recall of nn / SeqSLAM causal / centred / reference settings / ABLE-M on every
   GardensPoint pairing and Corridor at tolerances 0, 1, 2, 5 (and the PR AUC, convention B);
2. ``--emulate``: a small numpy emulation of the C++ reference pipeline as far as its published
   code shows it (resize, CLAHE, sum of absolute differences, enhancement over rows i-5..i+4 with
   the population std, velocities snapped to k/15, trajectory rows round(q v), only the interior
   cells scored and the rest left at 0 so that edge queries answer reference 0), to see which
   tolerance and which CLAHE tiling reproduce the reference numbers.

Run::

    .venv/bin/python benchmarks/seqslam_reference_check.py [--data-root DIR] [--emulate]
        [--out FILE.md]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from _common import REPO, command_line, header, table
from tubeloc.match.seqslam import REFERENCE_RUN, REFERENCE_RUN_ONE_TILE

PEER = REFERENCE_RUN  # the overrides that reproduce the C++ peer (see its docstring)
REFERENCE = REFERENCE_RUN_ONE_TILE  # the earlier one-tile reading (the rows derived from it)


def as_flags(overrides: dict[str, dict[str, object]]) -> str:
    """``--set ns.key=value`` flags for ``overrides`` (tuples written as 1x1)."""

    def text(v: object) -> str:
        if isinstance(v, tuple):
            return "x".join(map(str, v))
        return str(v).lower() if isinstance(v, bool) else str(v)

    return " ".join(
        f"--set {ns}.{k}={text(v)}" for ns, kv in overrides.items() for k, v in kv.items()
    )


PUBLISHED = {
    ("day_left", "day_right"): 0.490,
    ("day_right", "night_right"): 0.375,
    ("day_left", "night_right"): 0.095,
}

# (label, matcher, overrides)
RUNS = [
    ("nn (lowres, default)", "nn", {}),
    ("nn (sad)", "nn", {"nn": {"descriptor": "sad"}}),
    ("seqslam causal (default)", "seqslam", {}),
    ("seqslam centred ds=10", "seqslam", {"seqslam": {"window": "centred"}}),
    ("nn (peer sad)", "nn", {"nn": {"descriptor": "sad"}, "sad": PEER["sad"]}),
    ("seqslam causal (peer sad)", "seqslam", {"sad": PEER["sad"]}),
    ("seqslam peer settings (REFERENCE_RUN: 8x8 thumbnail CLAHE, port conventions)", "seqslam",
     PEER),
    ("seqslam one-tile reading (REFERENCE_RUN_ONE_TILE)", "seqslam", REFERENCE),
    ("seqslam one-tile reading + sigma_floor 1", "seqslam",
     {"sad": REFERENCE["sad"], "seqslam": {**REFERENCE["seqslam"], "sigma_floor": 1.0}}),
    ("seqslam issue settings, OpenCV 8x8 CLAHE tiles", "seqslam",
     {"sad": {"clahe": True, "clahe_clip": 20.0},
      "seqslam": {k: v for k, v in REFERENCE["seqslam"].items() if k != "sigma_floor"}}),
    ("seqslam issue settings, 8x8 tiles, sigma_floor 0", "seqslam",
     {"sad": {"clahe": True, "clahe_clip": 20.0}, "seqslam": REFERENCE["seqslam"]}),
    ("seqslam one full-frame tile + patch norm + floor 1", "seqslam",
     {"sad": {**REFERENCE["sad"], "patch_norm": "minmax"},
      "seqslam": {**REFERENCE["seqslam"], "sigma_floor": 1.0}}),
    ("ablem (ldb, default)", "ablem", {}),
]  # fmt: skip


def pairings(data_root: Path) -> list[tuple[str, object, str, str]]:
    from tubeloc.io.dataset import load_manifest

    out = []
    for manifest, n_pairs in (("gardens_point", 3), ("corridor", 1)):  # GP: the synchronized 3
        ds = load_manifest(REPO / "datasets" / f"{manifest}.toml", root=data_root)
        out += [(manifest, ds, p.reference, p.query) for p in ds.pairs[:n_pairs]]
    return out


def run_table(data_root: Path, tolerances: list[int]) -> tuple[list[list[object]], list[str]]:
    import tubeloc.describe.ldb
    import tubeloc.describe.lowres
    import tubeloc.describe.sad
    import tubeloc.match.ablem
    import tubeloc.match.nn
    import tubeloc.match.seqslam  # noqa: F401  (explicit registration)
    from tubeloc.eval.run import evaluate

    rows: list[list[object]] = []
    heads = ["pairing", "method", *[f"P tol {t}" for t in tolerances], "AUC(B) tol 2"]
    for manifest, ds, ref, qry in pairings(data_root):
        reference, query = ds.open(ref), ds.open(qry)
        gt = ds.ground_truth(ds.pair(ref, qry), reference, query)
        for label, method, overrides in RUNS:
            metrics = evaluate(
                reference,
                query,
                gt,
                [method],
                overrides=overrides,
                tolerances=sorted({*tolerances, 2}),
                plots=False,
            ).metrics
            m = metrics["methods"][method]
            p = [m["precision_at_full_recall"][str(t)] for t in tolerances]
            rows.append([f"{manifest}: {ref}->{qry}", label, *p, m["auc"]["2"]])
        print(f"done {ref}->{qry}", file=sys.stderr)
    return rows, heads


# ---- emulation of the C++ reference (numpy, our own code from its published behaviour) -------


def _round(x: np.ndarray) -> np.ndarray:
    return (np.sign(x) * np.floor(np.abs(x) + 0.5 + 1e-9)).astype(np.int64)


def emulate(ref: np.ndarray, qry: np.ndarray, tolerances: list[int]) -> list[float]:
    """Precision of argmin per query of the emulated C++ pipeline on thumbnails (n, 32, 64)."""
    r = ref.reshape(len(ref), -1).astype(np.float32)
    q = qry.reshape(len(qry), -1).astype(np.float32)
    d = np.abs(r[:, None, :] - q[None, :, :]).sum(-1)  # (n_ref, n_query) SAD
    n_ref, n_query = d.shape
    z = np.empty_like(d)
    for i in range(n_ref):  # window rows max(i-5, 0) .. i+4, population std
        w = d[max(i - 5, 0) : min(i + 5, n_ref)]
        z[i] = (d[i] - w.mean(0)) / np.maximum(w.std(0), np.finfo(np.float32).tiny)
    seq = 30
    offs_q = np.arange(seq) - seq // 2
    starts = np.arange(_round(np.array(offs_q[0] * 0.9)), _round(np.array(offs_q[0] * 1.6)) - 1, -1)
    unique_v = -starts / (seq // 2)
    grid = np.linspace(0.9, 1.6, 15)
    velocities = np.unique(unique_v[np.abs(unique_v[None, :] - grid[:, None]).argmin(1)])
    offs_r = np.stack([_round(offs_q * v) for v in velocities])
    score = np.zeros_like(d)  # cells the C++ code never scores stay 0
    rows = np.arange(-offs_r[-1].min(), n_ref - offs_r[-1].max())
    for j in range(-offs_q.min(), n_query - offs_q.max()):
        lines = z[rows[:, None, None] + offs_r[None], j + offs_q[None, None, :]].sum(-1)
        score[rows, j] = lines.min(1)
    dev = np.abs(score.argmin(0) - np.arange(n_query))
    return [float((dev <= t).mean()) for t in tolerances]


def _thumbnail(image: np.ndarray, clahe: object, stage: str, interpolation: int) -> np.ndarray:
    import cv2

    if stage == "full":
        return cv2.resize(clahe.apply(image), (64, 32), interpolation=interpolation)
    return clahe.apply(cv2.resize(image, (64, 32), interpolation=interpolation))


def emulation_table(data_root: Path, tolerances: list[int]) -> tuple[list[list[object]], list[str]]:
    import cv2

    root = data_root / "vpr" / "gardens_point"
    gray = {n: [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in sorted((root / n).glob("*.jpg"))]
            for n in ("day_left", "day_right", "night_right")}  # fmt: skip
    variants = [
        (
            "thumbnail CLAHE 8x8 tiles, linear (OpenCV default tiles)",
            (8, 8),
            "small",
            cv2.INTER_LINEAR,
        ),
        ("thumbnail CLAHE 1x1 tile, linear", (1, 1), "small", cv2.INTER_LINEAR),
        ("full-frame CLAHE 8x8 tiles, area", (8, 8), "full", cv2.INTER_AREA),
        ("full-frame CLAHE 1x1 tile, area", (1, 1), "full", cv2.INTER_AREA),
    ]
    rows: list[list[object]] = []
    for label, tiles, stage, interp in variants:
        clahe = cv2.createCLAHE(20, tiles)
        small = {n: np.stack([_thumbnail(im, clahe, stage, interp) for im in ims])
                 for n, ims in gray.items()}  # fmt: skip
        for (ref, qry), published in PUBLISHED.items():
            rows.append(
                [label, f"{ref}->{qry}", published, *emulate(small[ref], small[qry], tolerances)]
            )
    return rows, ["emulated C++ variant", "pairing", "published", *[f"tol {t}" for t in tolerances]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_root = os.environ.get("TUBELOC_DATA_ROOT", str(REPO.parent / "shared" / "data"))
    ap.add_argument("--data-root", type=Path, default=Path(default_root))
    ap.add_argument("--tolerances", default="0,1,2,5")
    ap.add_argument("--emulate", action="store_true", help="also emulate the C++ reference")
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    args = ap.parse_args(argv)
    if not (args.data_root / "vpr").is_dir():
        print(
            f"no data at {args.data_root} (set --data-root or TUBELOC_DATA_ROOT)", file=sys.stderr
        )
        return 2
    tols = [int(t) for t in args.tolerances.split(",")]
    t0 = time.perf_counter()
    parts = [
        header(
            "SeqSLAM reference check and baseline table",
            command_line("seqslam_reference_check.py", argv),
        )
    ]
    parts.append(f"Peer settings (REFERENCE_RUN, the `seqslam_peer` matcher): `{as_flags(PEER)}`\n")
    parts.append(f"One-tile reading (REFERENCE_RUN_ONE_TILE): `{as_flags(REFERENCE)}`\n")
    rows, heads = run_table(args.data_root, tols)
    parts.append("Precision at full recall (every query answered) and PR AUC (convention B):\n")
    parts.append(table(heads, rows) + "\n")
    if args.emulate:
        rows, heads = emulation_table(args.data_root, tols)
        parts.append("Emulation of the C++ reference (precision of argmin per query):\n")
        parts.append(table(heads, rows) + "\n")
    parts.append(f"Total {time.perf_counter() - t0:.0f} s.\n")
    text = "\n".join(parts)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
