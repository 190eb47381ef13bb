"""The pairings of issue 11's acceptance set, opened the same way for every benchmark.

Each pairing is a name, a label and a function returning ``(reference, query, ground truth)``
(:class:`tubeloc.io.frames.FrameSource` x2 and :class:`tubeloc.io.groundtruth.GroundTruth`):

* GardensPoint day_left -> day_right, day_right -> night_right, day_left -> night_right;
* Corridor;
* the three GardensPoint pairings with the query resampled by the real Nordland spring and
  winter speed logs (``tubeloc synth resample``; stops and speed changes), six in all;
* the RTAB-Map indoor loop as two traversals: frames 1-40 (files ``1.jpg`` .. ``40.jpg``) as
  the reference, 41-84 as the query, with the loop's own ground-truth matrix;
* the synthetic ``demo`` preset's four queries and the ``nordland`` preset's two;
* the 64 x 32 seasonal proxy: the ``seasons`` preset (summer -> winter, constant speed)
  read at 64 x 32.

And the two "beyond the map" pairings of the confidence check (:func:`beyond_pairings`): the
``tiny`` preset's ``day_beyond`` query (runs 15 m past the reference's end) and GardensPoint
day_right -> night_right with the map cut to its first 150 frames; and, to choose settings
on, other maps cut short (:func:`beyond_choosing_pairings`).

Synthetic and resampled data are rendered into ``cache`` on first use.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from _common import REPO

Opener = Callable[[], tuple[object, object, object]]

GP_PAIRS = ("day_left:day_right", "day_right:night_right", "day_left:night_right")


@dataclass(frozen=True)
class Pairing:
    name: str  # short key (file names, table rows)
    label: str  # what the tables print
    real: bool  # real images (the "every real pairing" checks of the issue)
    open: Opener


def _manifest(manifest: Path, ref: str, query: str, root: Path | None, resize=None) -> Opener:
    def opener():
        from tubeloc.io.dataset import load_manifest

        ds = load_manifest(manifest, root=root)
        kwargs = {} if resize is None else {"resize": resize}
        r, q = ds.open(ref, **kwargs), ds.open(query, **kwargs)
        return r, q, ds.ground_truth(ds.pair(ref, query), r, q)

    return opener


def _resampled(data_root: Path, cache: Path, ref: str, query: str, season: str) -> Opener:
    folder = cache / f"gp_{query}_on_{ref}_nordland_{season}"

    def opener():
        if not (folder / "manifest.toml").is_file():
            from tubeloc.io.dataset import load_manifest
            from tubeloc.synth import resample_traversal

            ds = load_manifest(REPO / "datasets" / "gardens_point.toml", root=data_root)
            print(f"resampling {folder.name} (once) ...", file=sys.stderr)
            resample_traversal(
                ds.traversal(query).path, "synchronized", ds.traversal(ref).path,
                f"nordland:{season}", folder, name="query", overwrite=True,
            )  # fmt: skip
        return _manifest(folder / "manifest.toml", "reference", "query", None)()

    return opener


def _rtabmap(data_root: Path) -> Opener:
    def opener():
        import cv2

        from tubeloc.io.frames import SourceOptions, open_source
        from tubeloc.io.groundtruth import GroundTruth

        root = data_root / "vpr" / "rtabmap_loop"
        ref = open_source(root / "samples", SourceOptions(stop=40))
        query = open_source(root / "samples", SourceOptions(start=40))
        matrix = cv2.imread(str(root / "samples_GT.bmp"), cv2.IMREAD_GRAYSCALE) > 0
        gt = GroundTruth.from_matrix(matrix[:, :40], "matrix", str(root / "samples_GT.bmp"))
        return ref, query, gt

    return opener


def _synthetic(cache: Path, preset: str, query: str, resize=None) -> Opener:
    folder = cache / f"synth_{preset}"

    def opener():
        if not (folder / "manifest.toml").is_file():
            from tubeloc.synth import write_dataset

            print(f"rendering the synthetic {preset} street (once) ...", file=sys.stderr)
            write_dataset(preset, folder, overwrite=True)
        return _manifest(folder / "manifest.toml", "reference", query, None, resize)()

    return opener


def pairings(data_root: Path, cache: Path, synthetic: bool = True) -> list[Pairing]:
    """The acceptance set (real data only when ``data_root`` holds it)."""
    out: list[Pairing] = []
    if (data_root / "vpr").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"
        for p in GP_PAIRS:
            ref, q = p.split(":")
            out.append(Pairing(f"gp_{ref}_{q}", f"GardensPoint {ref}->{q}", True,
                               _manifest(gp, ref, q, data_root)))  # fmt: skip
        out.append(Pairing("corridor", "Corridor", True,
                           _manifest(REPO / "datasets" / "corridor.toml", "ref", "query",
                                     data_root)))  # fmt: skip
        for season in ("spring", "winter"):
            for p in GP_PAIRS:
                ref, q = p.split(":")
                out.append(Pairing(
                    f"gp_{ref}_{q}_{season}", f"GardensPoint {ref}->{q}, Nordland {season} speed",
                    True, _resampled(data_root, cache, ref, q, season)))  # fmt: skip
        out.append(Pairing("rtabmap", "RTAB-Map loop, frames 1-40 -> 41-84", True,
                           _rtabmap(data_root)))  # fmt: skip
    if synthetic:
        for q in ("day_varying", "dusk_stops", "night_stops", "winter_offset"):
            out.append(Pairing(f"demo_{q}", f"synthetic demo: reference->{q}", False,
                               _synthetic(cache, "demo", q)))  # fmt: skip
        if (data_root / "vpr" / "nordland_gps").is_dir():
            for q in ("nordland_spring", "nordland_winter"):
                out.append(Pairing(f"nord_{q}", f"synthetic street, {q} speed log", False,
                                   _synthetic(cache, "nordland", q)))  # fmt: skip
        out.append(Pairing("seasons", "synthetic seasons, summer->winter, 64x32", False,
                           _synthetic(cache, "seasons", "winter", (64, 32))))  # fmt: skip
    return out


def _cut(manifest: Path, ref: str, query: str, root: Path | None, keep: float) -> Opener:
    """A pairing whose map is the reference's first ``keep`` share of frames: the queries of
    the rest have no true match (they lie beyond the map's end)."""

    def opener():
        from tubeloc.io.dataset import load_manifest
        from tubeloc.io.groundtruth import GroundTruth

        ds = load_manifest(manifest, root=root)
        full, q = ds.open(ref), ds.open(query)
        gt = ds.ground_truth(ds.pair(ref, query), full, q)
        n = round(keep * full.require_total())
        accepted = [gt.values[gt.offsets[i] : gt.offsets[i + 1]] for i in range(gt.n_query)]
        return ds.open(ref, stop=n), q, GroundTruth.from_lists([a[a < n] for a in accepted], n)

    return opener


def beyond_choosing_pairings(data_root: Path, cache: Path) -> list[Pairing]:
    """Maps cut short that are *not* the acceptance's beyond pairings, to choose the
    confidence's settings on (results §9.12): GardensPoint day_left cut at 150 with day_right
    and night_right as queries, Corridor cut at 75 %, the synthetic ``demo`` reference cut at
    70 % with its four queries."""
    out = []
    folder = cache / "synth_demo"
    if not (folder / "manifest.toml").is_file():
        _synthetic(cache, "demo", "day_varying")()  # renders it once
    for q in ("day_varying", "dusk_stops", "night_stops", "winter_offset"):
        cut = _cut(folder / "manifest.toml", "reference", q, None, 0.7)
        label = f"synthetic demo: reference (first 70 %)->{q}"
        out.append(Pairing(f"demo_cut70_{q}", label, False, cut))
    if (data_root / "vpr").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"
        for q in ("day_right", "night_right"):
            out.append(Pairing(f"gp_cut150_day_left_{q}",
                               f"GardensPoint day_left (first 150) -> {q}", True,
                               _cut(gp, "day_left", q, data_root, 0.75)))  # fmt: skip
        out.append(Pairing("corridor_cut75", "Corridor (first 75 %)", True,
                           _cut(REPO / "datasets" / "corridor.toml", "ref", "query", data_root,
                                0.75)))  # fmt: skip
    return out


def beyond_pairings(data_root: Path, cache: Path) -> list[Pairing]:
    """Queries that run past the map's end (the 'unknown' check of issue 11, item 5)."""
    out = [Pairing("tiny_beyond", "synthetic tiny: reference->day_beyond", False,
                   _synthetic(cache, "tiny", "day_beyond"))]  # fmt: skip
    if (data_root / "vpr").is_dir():
        gp = REPO / "datasets" / "gardens_point.toml"

        def cut():
            from tubeloc.io.dataset import load_manifest
            from tubeloc.io.groundtruth import GroundTruth

            ds = load_manifest(gp, root=data_root)
            ref = ds.open("day_right", stop=150)
            query = ds.open("night_right")
            gt = GroundTruth.from_lists([[i] if i < 150 else [] for i in range(200)], 150)
            return ref, query, gt

        out.append(Pairing("gp_cut150", "GardensPoint day_right (first 150) -> night_right",
                           True, cut))  # fmt: skip
    return out
