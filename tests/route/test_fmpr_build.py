"""FMPR offline route learning end to end (fmpr.md §2-§6): build_fmpr_map on tiny routes."""

from __future__ import annotations

import csv
import dataclasses
import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tubeloc.config import config_from_dict, config_to_dict
from tubeloc.describe import DESCRIPTORS
from tubeloc.errors import ConfigError, DataError
from tubeloc.io.dataset import load_manifest
from tubeloc.io.frames import open_source
from tubeloc.route.fmpr import STAGES, FmprBuildConfig, build_fmpr_map, learn_route
from tubeloc.route.fmpr.model import FmprModel, patch_shifts
from tubeloc.route.routemap import RouteMap

# The tiny routes are 96 x 72 renders blown up to 640 x 480: their motion region is noise-bound
# (d ~ 31 standing vs ~ 48 moving, where 640 x 480 renders give ~ 13 vs ~ 45), so the default
# fractions of the d quantile (0.40 / 0.45) are too low for them and single-frame d too noisy
# (the default window is 1); these fit.
TINY_MOTION: dict[str, Any] = {
    "stop_fraction": 0.65,
    "dead_slow_fraction": 0.75,
    "motion_window": 5,
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tubeloc.synth import tiny_dataset

    return tiny_dataset(tmp_path_factory.mktemp("fmpr_tiny"))


@pytest.fixture(scope="module")
def reference_map(tiny: Path) -> tuple[RouteMap, dict[str, float]]:
    source = load_manifest(tiny).open("reference")
    timings: dict[str, float] = {}
    route = build_fmpr_map(source, FmprBuildConfig(**TINY_MOTION), timings=timings)
    return route, timings


def _moving(
    rng: np.random.Generator, n: int, step: int = 6, stop: range | None = None
) -> np.ndarray:
    """Frames ``(n, 120, 160)`` panning over a smooth random texture ``step`` px per frame,
    standing still (only sensor noise) over ``stop``."""
    world = cv2.GaussianBlur(rng.random((120, 160 + step * n)).astype(np.float32), (0, 0), 1.5)
    world = (255 * (world - world.min()) / (world.max() - world.min())).astype(np.float32)
    x = np.cumsum([0] + [0 if stop is not None and i in stop else step for i in range(1, n)])
    frames = np.stack([world[:, s : s + 160] for s in x])
    frames += rng.normal(0, 1.0, frames.shape).astype(np.float32)
    return np.clip(frames, 0, 255).astype(np.uint8)


def test_map_contents(reference_map) -> None:
    route, timings = reference_map
    model = FmprModel.from_route_map(route)
    assert route.meta["builder"] == "fmpr"
    n = route.n_frames
    assert n > 50 and route.frames.frame_index.tolist() == list(range(n))
    for key in ("t_stop", "t_dead_slow", "t_tunnel", "avg_d_ref", "l_key", "kmeans_centres",
                "working_size", "descriptor_key", "motion_max_shift", "motion_shift_step",
                "motion_window", "motion_region", "build_config"):  # fmt: skip
        assert key in model.params, key
    lowres = DESCRIPTORS.create("lowres")
    assert model.params["descriptor_key"] == lowres.key
    assert model.params["working_size"] == [640, 480]
    assert model.params["frame_size"] == [96, 72]  # the tiny renders as decoded
    assert model.params["motion_region"]["width"] == 256
    assert model.params["fps"] == pytest.approx(10.0)  # from metadata.csv timestamps
    assert model.params["l_key"] == pytest.approx(4.0 * 10.0 * model.params["avg_d_ref"])
    # reference frames = the normal frames, rows in route order
    dset = route.descriptors(lowres.key)
    normal = route.frames.frame_index[np.asarray(route.frames.motion) == "normal"]
    assert dset.frame_index.tolist() == normal.tolist()
    assert dset.data.shape == (len(normal), 3072) and dset.data.dtype == np.uint8
    assert model.d_ref.shape == (len(normal),) and model.motion_d.shape == (n,)
    assert np.isnan(model.motion_d[0]) and np.isfinite(model.motion_d[1:]).all()
    assert np.allclose(model.accumulated_apd, np.nancumsum(model.d_ref), rtol=1e-5)
    # key frames: official ones among the candidates, in route order, with their patches
    assert model.keyframes, "the tiny reference should have key frames"
    rows = [k.ref_row for k in model.keyframes]
    assert rows == sorted(rows) and set(rows) <= set(model.candidates.tolist())
    for k in model.keyframes:
        assert k.frame_index == dset.frame_index[k.ref_row]
        assert k.effective.shape == (15, 20) and not k.effective[0].any()
        assert np.isnan(k.e_mixed[0, 0]) and np.nanmax(k.e_mixed) == pytest.approx(1.0)
        assert k.thumbnail.shape == (120, 160)
        assert 0 < k.apd_near < k.apd_far  # the same place is nearer than another place
        covered = np.zeros((15, 20), bool)
        for p in k.patches:
            r0, c0, r1, c1 = p.bbox_blocks
            assert p.shifted.shape == (169, 144 * (r1 - r0) * (c1 - c0))
            covered[p.blocks[:, 0], p.blocks[:, 1]] = True
        assert np.array_equal(covered, k.effective)
    assert np.array_equal(route.arrays["fmpr/patch_shifts"], patch_shifts())
    assert set(timings) == set(STAGES) and all(v >= 0 for v in timings.values())


def test_round_trip_through_the_file(reference_map, tmp_path) -> None:
    route, _ = reference_map
    back = RouteMap.load(route.save(tmp_path / "fmpr.tlmap"))
    a, b = FmprModel.from_route_map(route), FmprModel.from_route_map(back)
    assert back.meta["builder"] == "fmpr" and back.frames.motion == route.frames.motion
    assert a.params == b.params
    for name in FmprModel._ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert len(a.keyframes) == len(b.keyframes)
    for ka, kb in zip(a.keyframes, b.keyframes, strict=True):
        assert (ka.id, ka.ref_row, ka.frame_index) == (kb.id, kb.ref_row, kb.frame_index)
        assert np.array_equal(ka.effective, kb.effective)
        assert (ka.apd_near, ka.apd_far) == (kb.apd_near, kb.apd_far)
        assert [p.bbox_blocks for p in ka.patches] == [p.bbox_blocks for p in kb.patches]
        for pa, pb in zip(ka.patches, kb.patches, strict=True):
            assert np.array_equal(pa.shifted, pb.shifted)
    key = a.params["descriptor_key"]
    assert np.array_equal(back.descriptors(key).data, route.descriptors(key).data)
    # the build config in the map rebuilds the same config
    cfg = config_from_dict(FmprBuildConfig, b.params["build_config"])
    assert cfg == FmprBuildConfig(**TINY_MOTION)


def test_stop_of_night_stops_is_found(tiny: Path) -> None:
    source = load_manifest(tiny).open("night_stops")
    learned = learn_route(source, FmprBuildConfig(**TINY_MOTION, global_stride=8))
    with (tiny.parent / "night_stops" / "pose.csv").open() as fh:
        pose = list(csv.DictReader(fh))
    stopped = np.array([int(r["stopped"]) for r in pose], bool)
    crawl = np.array([float(r["speed"]) for r in pose]) < 2.0  # a quarter of the cruise speed
    motion = np.asarray(learned.frames.motion)
    assert stopped.sum() >= 10
    pred_stop = motion == "stop"
    assert (pred_stop & stopped).sum() >= 0.9 * stopped.sum()  # recall
    assert (pred_stop & ~stopped).sum() <= 1  # precision
    not_normal = motion != "normal"
    assert not (not_normal & ~crawl).any()  # nothing dropped while driving
    # stop frames are not stored as reference frames
    assert not np.isin(learned.reference_rows, np.flatnonzero(stopped)).any()
    assert len(learned.reference_rows) == int((motion == "normal").sum())


def test_known_stop_and_tunnel_on_a_panning_sequence(rng) -> None:
    frames = _moving(rng, 40, stop=range(15, 25))
    frames[32:35] //= 40  # a short tunnel: mean luma ~3
    learned = learn_route(open_source(frames), FmprBuildConfig(global_stride=4))
    motion = learned.frames.motion
    assert motion[32:35] == ["tunnel"] * 3
    assert all(m == "stop" for m in motion[17:23])
    assert all(m == "normal" for m in motion[1:12] + motion[28:31])
    assert not set(learned.reference_rows.tolist()) & {17, 20, 22, 32, 33, 34}


def test_stop_offset_option(rng) -> None:
    frames = _moving(rng, 40, stop=range(15, 25))
    base = learn_route(open_source(frames), FmprBuildConfig(global_stride=8)).frames.motion
    shifted = learn_route(
        open_source(frames), FmprBuildConfig(global_stride=8, stop_offset=3)
    ).frames.motion
    last = max(i for i, m in enumerate(base) if m == "stop")
    assert shifted[last + 1 : last + 4] == ["stop"] * 3
    assert base[last + 1 : last + 4] != ["stop"] * 3


def test_all_static_sequence_is_a_clear_error(rng) -> None:
    frame = _moving(rng, 1)[0]
    with pytest.raises(DataError, match=r"no frame of normal motion.*all-static"):
        build_fmpr_map(open_source(np.repeat(frame[None], 20, axis=0)))


def test_all_dark_sequence_is_a_clear_error(rng) -> None:
    frames = _moving(rng, 20) // 40
    with pytest.raises(DataError, match=r"20 tunnel.*all-dark"):
        build_fmpr_map(open_source(frames))


def test_too_short_for_key_frames_warns_and_tracks_only(rng, caplog, tmp_path) -> None:
    frames = _moving(rng, 8)
    with caplog.at_level(logging.WARNING, logger="tubeloc.route.fmpr"):
        route = build_fmpr_map(open_source(frames))
    assert "no key frames found, the route is too short" in caplog.text
    assert route.keyframes == []
    model = FmprModel.from_route_map(RouteMap.load(route.save(tmp_path / "short.tlmap")))
    assert model.keyframes == [] and len(route.descriptor_sets) == 1


def test_other_lowres_settings_are_recorded(rng) -> None:
    lowres = DESCRIPTORS.create("lowres", max_shift=0, shift_step=1)
    route = build_fmpr_map(open_source(_moving(rng, 12)), lowres=lowres)
    model = FmprModel.from_route_map(route)
    assert model.params["descriptor_key"] == lowres.key
    assert route.has_descriptors(lowres.key)
    assert route.meta["build_config"]["lowres"] == config_to_dict(lowres.config)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="FrameSource"):
        build_fmpr_map([np.zeros((8, 8), np.uint8)])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="multiples of 32"):
        FmprBuildConfig(working_size=(650, 480))
    with pytest.raises(ValueError, match="stop_fraction"):
        FmprBuildConfig(stop_fraction=0.5, dead_slow_fraction=0.4)
    with pytest.raises(ValueError, match="global_search"):
        FmprBuildConfig(global_search=5)
    with pytest.raises(ValueError, match="motion region"):
        FmprBuildConfig(motion_max_shift=100, motion_shift_step=1)
    with pytest.raises(ConfigError, match="unknown config key"):
        config_from_dict(FmprBuildConfig, {"t_cut": 0.1})
    cfg = config_from_dict(FmprBuildConfig, {"t_stop": "3", "bottom_weight": "0.2,1"})
    assert cfg.t_stop == 3.0 and cfg.bottom_weight == (0.2, 1.0)
    assert dataclasses.replace(cfg, t_tunnel=None).t_tunnel is None


def test_cell_grids_spilled_to_disk_give_the_same_model(rng) -> None:
    frames = _moving(rng, 60, step=5)
    kwargs: dict[str, Any] = {"l_expected": 0.1, "neighbourhood_radius": 3}
    memory = learn_route(open_source(frames), FmprBuildConfig(**kwargs))
    disk = learn_route(open_source(frames), FmprBuildConfig(**kwargs, cell_memory_mb=0))
    assert memory.model.keyframes, "the panning route should have key frames"
    for a, b in zip(memory.model.keyframes, disk.model.keyframes, strict=True):
        assert np.array_equal(a.e_global, b.e_global, equal_nan=True)
        assert np.array_equal(a.effective, b.effective)


@pytest.mark.realdata
def test_gardens_point_walk(data_root: Path) -> None:
    source = open_source(data_root / "vpr" / "gardens_point" / "day_left")
    route = build_fmpr_map(source)
    model = FmprModel.from_route_map(route)
    motion = route.frames.motion
    # A walk without stops: (almost) every frame is a reference frame.
    assert route.n_frames == 200 and motion.count("normal") >= 190
    assert model.params["frame_size"] == [960, 540] and model.params["fps"] == 25.0
    assert len(model.keyframes) >= 1 and all(k.patches for k in model.keyframes)
