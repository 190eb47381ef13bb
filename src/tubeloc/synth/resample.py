"""Resampler: a real query traversal replayed at another speed, with stops.

Real traversals of public datasets are recorded at near-constant speed (GardensPoint is a walk),
so they never show what the source work is about: a vehicle that speeds up, slows down, crawls
and stops. The resampler turns such a query into one that does, from real imagery: output frame
``j`` shows source frame ``src[j]``, a monotone non-decreasing index driven by a speed profile
(:mod:`tubeloc.synth.profiles`) — repeats are stops and dead-slow motion, skips are faster
driving. The source frames are taken as equally spaced along the route, so the profile's unit of
distance is one source frame and its speed is *source frames per output frame* (``rate``).

The ground truth is rewritten to match (:meth:`~tubeloc.io.groundtruth.GroundTruth.select_queries`:
new frame ``j`` accepts what source frame ``src[j]`` accepted, so for a synchronized source its
accepted reference is ``src[j]``), and written with a manifest that points at the original
reference traversal.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.config import config_to_dict
from tubeloc.errors import ConfigError, DataError
from tubeloc.fsutil import atomic_dir
from tubeloc.io.groundtruth import GroundTruth, read_ground_truth, synchronized
from tubeloc.provenance import git_hash, package_version, write_run_record
from tubeloc.synth.profiles import ProfileConfig, make_motion, parse_profile_spec
from tubeloc.synth.route import (
    _write_csv,
    manifest_text,
    write_ground_truth_csv,
)

log = logging.getLogger(__name__)

# Profile defaults for resampling: speed = 1 source frame per output frame on average.
RESAMPLE_PROFILE = ProfileConfig(kind="stops", speed=1.0)


@dataclass(frozen=True)
class ResampleResult:
    """What :func:`resample_traversal` wrote.

    Attributes:
        manifest: the manifest path.
        folder: the new query image folder.
        source_index: ``(n_out,) int64`` source frame of each output frame.
        n_source: frames of the source query.
        ground_truth: the rewritten ground truth.
    """

    manifest: Path
    folder: Path
    source_index: np.ndarray
    n_source: int
    ground_truth: GroundTruth


def source_indices(
    n_source: int, profile: ProfileConfig, fps: float = 10.0, seed: int = 0
) -> np.ndarray:
    """Source frame of every output frame.

    Args:
        n_source: frames of the source traversal (>= 2).
        profile: the speed profile; ``profile.speed`` is the mean *rate* in source frames per
            output frame (1 = same number of frames; 1.5 = 1.5x faster; 0.5 = half speed).
        fps: output frame rate; the profile's seconds (stop and crawl durations) are in
            output seconds at this rate.
        seed: seeds the synthetic profiles.

    Returns:
        ``(n_out,) int64`` non-decreasing indices in ``0..n_source - 1``, starting at 0.
    """
    if n_source < 2:
        raise DataError(f"need at least 2 source frames to resample, got {n_source}")
    # Profile speeds are per second: rate (frames per output frame) x fps.
    per_second = dataclasses.replace(profile, speed=profile.speed * fps)
    motion = make_motion(per_second, float(n_source - 1), fps, seed)
    src = np.floor(motion.positions + 0.5).astype(np.int64)
    return np.clip(src, 0, n_source - 1)


def _frame_count(path: Path) -> int:
    from tubeloc.io.frames import open_source

    return open_source(path).require_total()


def resample_traversal(
    query: str | Path,
    ground_truth: str | Path | GroundTruth,
    reference: str | Path,
    profile: ProfileConfig | str,
    out: str | Path,
    *,
    name: str | None = None,
    fps: float = 10.0,
    seed: int = 0,
    overwrite: bool = False,
    relative_paths: bool = False,
) -> ResampleResult:
    """Write a resampled copy of the image folder ``query`` and its ground truth.

    Args:
        query: image folder of the source query traversal.
        ground_truth: ``"synchronized"``, a ground-truth file of any kind the project reads
            (``.csv``, VPR-Bench ``.json``/``.npy``, matrices), or a :class:`GroundTruth`.
        reference: the reference traversal (image folder or video) the ground truth refers to.
        profile: a :class:`ProfileConfig` (``speed`` = rate, see :func:`source_indices`) or a
            spec ``constant:1.5`` | ``varying[:RATE]`` | ``stops[:RATE]`` |
            ``nordland:SEASON[:START_S[:DURATION_S]]``.
        out: dataset folder to create (``manifest.toml``, ``<name>/``, ``gt/<name>.csv``).
        name: name of the new traversal (default ``<query folder>_<profile kind>``).
        fps: output frame rate (timestamps, and seconds in the profile).
        relative_paths: write the reference path relative to ``out`` instead of absolute.

    Raises:
        DataError: missing or empty folders, ground truth that does not fit the traversals.
        ConfigError: a bad profile spec or name. OutputExistsError: ``out`` exists.
    """
    from tubeloc.io.frames import FolderSource, SourceOptions

    query, reference, out = Path(query), Path(reference), Path(out)
    if isinstance(profile, str):
        profile = parse_profile_spec(profile, RESAMPLE_PROFILE)
    if not fps > 0:
        raise ConfigError(f"fps must be > 0, got {fps}")
    source = FolderSource(query, SourceOptions())  # DataError when missing or empty
    files = source.files
    n_source = len(files)
    if not reference.exists():
        raise DataError(f"reference traversal not found: {reference}")
    n_reference = _frame_count(reference)
    if isinstance(ground_truth, GroundTruth):
        gt = ground_truth
    elif str(ground_truth) == "synchronized":
        if n_source > n_reference:
            raise DataError(
                f"synchronized ground truth needs as many reference frames as query frames "
                f"({n_reference} < {n_source})"
            )
        gt = synchronized(n_source, n_reference)
    else:
        # frame names resolve in a pairs CSV (io.groundtruth.FORMATS: other readers ignore them)
        names: dict[str, Any] = {"query_names": source.name_to_index()}
        if reference.is_dir():
            names["reference_names"] = FolderSource(reference, SourceOptions()).name_to_index()
        gt = read_ground_truth(ground_truth, n_source, n_reference, **names)
    gt.check_sizes(n_source, n_reference)
    name = name or f"{query.name}_{profile.kind}"
    if not all(c.isalnum() or c in "_-" for c in name) or name in ("gt", "reference"):
        raise ConfigError(f"traversal name must be letters, digits, _ or - (not gt), got {name!r}")
    src = source_indices(n_source, profile, fps, seed)
    new_gt = gt.select_queries(src)
    ref_path = reference.resolve()
    gt_file = None if isinstance(ground_truth, GroundTruth) else Path(str(ground_truth))
    inputs = [query, reference, gt_file if gt_file is not None and gt_file.exists() else None]
    with atomic_dir(out, overwrite, inputs=inputs) as tmp:
        folder = tmp / name
        folder.mkdir()
        for j, s in enumerate(src.tolist()):
            f = files[s]
            shutil.copyfile(f, folder / f"frame_{j:06d}{f.suffix.lower()}")
        _write_csv(
            folder / "source_index.csv",
            ["frame", "source_frame"],
            [[j, int(s)] for j, s in enumerate(src)],
        )
        _write_csv(
            folder / "metadata.csv",
            ["frame", "timestamp", "source_frame"],
            [[j, f"{j / fps:.4f}", int(s)] for j, s in enumerate(src)],
        )
        (tmp / "gt").mkdir()
        write_ground_truth_csv(
            tmp / "gt" / f"{name}.csv", [new_gt.accepted(q) for q in range(new_gt.n_query)]
        )
        if relative_paths:
            import os

            ref_text = os.path.relpath(ref_path, out.resolve())
        else:
            ref_text = str(ref_path)
        ref_name = "reference"
        speed_text = profile.describe("source frames per frame")
        text = manifest_text(
            f"{query.name} resampled ({speed_text})",
            [
                {
                    "name": ref_name,
                    "path": ref_text,
                    "condition": f"original reference {reference.name}",
                },
                {
                    "name": name,
                    "path": name,
                    "metadata": f"{name}/metadata.csv",
                    "condition": f"{query.name} replayed: {speed_text} "
                    f"({len(src)} frames from {n_source})",
                },
            ],
            [{"reference": ref_name, "query": name, "gt": f"gt/{name}.csv"}],
        )
        (tmp / "manifest.toml").write_text(text, encoding="utf-8")
        info = {
            "tubeloc_version": package_version("tubeloc"),
            "git_hash": git_hash(short=False) or "",
            "seed": seed,
            "fps": fps,
            "query": str(query.resolve()),
            "reference": str(ref_path),
            "ground_truth": str(ground_truth)
            if not isinstance(ground_truth, GroundTruth)
            else f"GroundTruth({gt.kind})",
            "profile": config_to_dict(profile),
            "frames": len(src),
            "source_frames": n_source,
        }
        write_run_record(tmp / "resample_config.json", info)
    log.info("resampled %s: %d -> %d frames", query, n_source, len(src))
    return ResampleResult(out / "manifest.toml", out / name, src, n_source, new_gt)
