"""FMPR's answers, bit for bit: record them once, compare a later checkout against the record.

Speed work on FMPR's default path must not change a single answer. This script runs ``fmpr``
and ``fmpr_nokf`` (defaults; every frame through ``step(frame)``, so the query descriptor and
the motion stage are covered) over several traversals and writes every :class:`Match`
(``ref_index``, ``score``, ``state``, ``query_index``, ``candidates``, ``distance``,
``extra``) to one ``.npz``; ``--compare`` runs the same and reports the first difference per
run (floats compared by their bytes: ``-0.0``, NaN payloads and the last bit count).

Traversals: the synthetic ``demo`` preset's four queries, the ``tiny`` preset's two (one runs
past the map's end: off-route and sequence-search paths), the ``seasons`` 64 x 32 proxy and,
when ``../shared/data/vpr`` is present, the three GardensPoint pairings and Corridor.
Renderings go to ``benchmarks/.cache`` (made on first use). ``--kernels numpy|numba`` picks
FMPR's kernel set (``fmpr.kernels``; default ``auto``). Run::

    .venv/bin/python benchmarks/fmpr_identity.py --record out/fmpr_identity_main.npz
    .venv/bin/python benchmarks/fmpr_identity.py --compare out/fmpr_identity_main.npz
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from _common import REPO, single_thread  # noqa: E402

METHODS = ("fmpr", "fmpr_nokf")


def synth_manifest(cache: Path, preset: str) -> Path:
    manifest = cache / f"synth_{preset}" / "manifest.toml"
    if not manifest.is_file():
        from tubeloc.synth import write_dataset

        print(f"rendering the synthetic {preset} preset (once) ...", file=sys.stderr)
        write_dataset(preset, cache / f"synth_{preset}", overwrite=True)
    return manifest


def jobs(args: argparse.Namespace) -> list[tuple[str, Path, str, str, Path | None]]:
    out: list[tuple[str, Path, str, str, Path | None]] = []
    demo = synth_manifest(args.cache, "demo")
    for q in ("day_varying", "dusk_stops", "night_stops", "winter_offset"):
        out.append((f"demo {q}", demo, "reference", q, None))
    tiny = synth_manifest(args.cache, "tiny")
    for q in ("night_stops", "day_beyond"):
        out.append((f"tiny {q}", tiny, "reference", q, None))
    out.append(("seasons winter", synth_manifest(args.cache, "seasons"), "reference", "winter",
                None))  # fmt: skip
    if (args.data_root / "vpr").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"
        for ref, query in (("day_left", "day_right"), ("day_right", "night_right"),
                           ("day_left", "night_right")):  # fmt: skip
            out.append((f"GP {ref}->{query}", gp, ref, query, args.data_root))
        out.append(("Corridor", REPO / "datasets" / "corridor.toml", "ref", "query",
                    args.data_root))  # fmt: skip
    if args.only:
        out = [j for j in out if any(s in j[0] for s in args.only.split(","))]
    return out


def run_all(args: argparse.Namespace) -> dict[str, np.ndarray]:
    """Every run's matches as arrays (keys ``"<job>|<method>|<field>"``)."""
    from tubeloc.io.dataset import load_manifest
    from tubeloc.match import create_matcher
    from tubeloc.route.fmpr import build_fmpr_map

    arrays: dict[str, np.ndarray] = {}
    for label, manifest, ref, query, root in jobs(args):
        ds = load_manifest(manifest, root=root)
        route = build_fmpr_map(ds.open(ref))
        frames = [f.image for f in ds.open(query)]
        for method in METHODS:
            m = create_matcher(method, {method: {**args.fmpr_overrides, "kernels": args.kernels}})
            m.reset(route)
            out = [m.step(f) for f in frames]
            key = f"{label}|{method}|"
            arrays[key + "ref_index"] = np.array([a.ref_index for a in out], np.int64)
            arrays[key + "query_index"] = np.array([a.query_index for a in out], np.int64)
            arrays[key + "score"] = np.array([a.score for a in out], np.float64)
            arrays[key + "distance"] = np.array(
                [np.nan if a.distance is None else a.distance for a in out], np.float64
            )
            arrays[key + "state"] = np.array([a.state for a in out])
            arrays[key + "candidates"] = np.array(
                [json.dumps(np.asarray(a.candidates).tolist()) for a in out]
            )
            arrays[key + "extra"] = np.array(
                [json.dumps(a.extra, sort_keys=True) if a.extra else "" for a in out]
            )
            print(f"{label} {method}: {len(out)} frames", file=sys.stderr)
    return arrays


def same(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
        return False
    if a.dtype.kind == "f":
        return a.astype(np.float64).tobytes() == b.astype(np.float64).tobytes()
    return bool(np.array_equal(a, b))


def compare(new: dict[str, np.ndarray], old: dict[str, np.ndarray]) -> list[str]:
    problems = []
    for key in sorted(set(old) | set(new)):
        if key not in new or key not in old:
            problems.append(f"{key}: only in {'the record' if key in old else 'this run'}")
            continue
        a, b = new[key], old[key]
        if not same(a, b):
            if a.shape != b.shape:
                problems.append(f"{key}: shape {a.shape} vs recorded {b.shape}")
                continue
            if a.dtype.kind == "f":
                bad = np.flatnonzero(a.view(np.int64) != b.view(np.int64))
            else:
                bad = np.flatnonzero(a != b)
            i = int(bad[0])
            problems.append(
                f"{key}: {len(bad)} frames differ, first at {i}: {a[i]!r} vs recorded {b[i]!r}"
            )
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--record", type=Path, help="write the matches here (.npz)")
    group.add_argument("--compare", type=Path, help="compare with this record (.npz)")
    ap.add_argument("--cache", type=Path, default=REPO / "benchmarks" / ".cache")
    ap.add_argument("--data-root", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--only", default=None, help="comma-separated substrings of job labels")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    help="fmpr.KEY=VALUE, applied to both fmpr and fmpr_nokf (e.g. an option "
                    "whose 'off' must give the recorded answers)")  # fmt: skip
    ap.add_argument("--kernels", default="auto", choices=("auto", "numpy", "numba"),
                    help="fmpr.kernels of both methods (default: auto, the default)")  # fmt: skip
    args = ap.parse_args(argv)
    from tubeloc.config import parse_overrides

    args.fmpr_overrides = dict(parse_overrides(args.overrides).get("fmpr", {}))
    single_thread()
    logging.basicConfig(level=logging.ERROR)
    import tubeloc.match.fmpr  # noqa: F401  (registers fmpr, fmpr_nokf)

    arrays = run_all(args)
    if args.record is not None:
        args.record.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=args.record.parent, suffix=".npz",
                                         delete=False) as tmp:  # fmt: skip
            np.savez_compressed(tmp, **arrays)
        os.replace(tmp.name, args.record)
        n = sum(v.size for k, v in arrays.items() if k.endswith("|ref_index"))
        print(f"recorded {n} matches of {len(arrays) // 7} runs to {args.record}")
        return 0
    with np.load(args.compare, allow_pickle=False) as rec:
        old = {k: rec[k] for k in rec.files}
    if args.only:
        old = {k: v for k, v in old.items() if k.split("|")[0] in {j.split("|")[0] for j in arrays}}
    problems = compare(arrays, old)
    n = sum(v.size for k, v in arrays.items() if k.endswith("|ref_index"))
    if problems:
        print("\n".join(problems))
        print(f"DIFFERENT: {len(problems)} fields differ ({n} matches compared)")
        return 1
    print(f"identical: {n} matches of {len(arrays) // 7} runs, every field bit for bit")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
