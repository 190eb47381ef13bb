"""Synthetic routes: scenario presets, per-traversal plans, rendering, and dataset folders.

A :class:`SynthConfig` describes one street (:class:`~tubeloc.synth.world.WorldConfig`), the
camera and a list of :class:`TraversalConfig` — the first is the *reference*, the others are
*queries* of the same street under other conditions, speeds and occluders. :func:`generate_route`
builds the world and the per-frame camera poses (no rendering); :func:`write_dataset` renders every
traversal and writes a dataset folder::

    out/
      manifest.toml            # the project's dataset manifest (tubeloc.io.dataset)
      synth_config.json        # resolved config, seed, package version, git hash
      reference/frame_000000.jpg ... metadata.csv pose.csv
      night_stops/...
      gt/night_stops.csv       # query,reference: one row per query frame
      truth/night_stops/background/frame_000000.png   # with truth = true: the same frame
      truth/night_stops/masks/frame_000000.png        #   without occluders, its occluder mask,
      truth/night_stops/masks_reference/frame_000000.png  # and the reference's occluders

With ``truth`` every traversal is rendered twice, with its occluders and without (the exact
background, same lighting and sensor noise), and each frame's *occluder mask* (white = a vehicle
or pedestrian is the nearest surface) is written. Query frames also get ``masks_reference``: the
reference traversal's occluders (at the time of the ground-truth reference frame) rendered from
the query's camera, i.e. the part of the query's view that the matched reference frame hides
behind its own objects. Truth images are lossless PNG whatever ``image_format`` says.

Ground truth is exact: query frame ``q`` matches the reference frame whose along-route position is
nearest; a query frame more than half a reference frame spacing beyond the reference's first or
last position has no true match (empty reference). ``metadata.csv`` holds
``frame,timestamp,x,y,lat,lon``: ``x`` lateral and ``y`` along-route metric positions (east and
north: the street runs due north from :attr:`SynthConfig.origin`), and fake geotags made from them.
``pose.csv`` adds the speed, yaw, camera height and a ``stopped`` flag per frame.

Everything is deterministic in the seed: a traversal's seed mixes the dataset seed, its own
``seed`` and its name, so traversals differ from each other and from other datasets.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.config import config_from_dict, config_to_dict
from tubeloc.errors import ConfigError, DataError
from tubeloc.fsutil import atomic_dir, check_writable
from tubeloc.synth.conditions import ConditionConfig, Sensor, make_lighting
from tubeloc.synth.occluders import OccluderConfig, Occluders
from tubeloc.synth.profiles import Motion, ProfileConfig, make_motion
from tubeloc.synth.render import Camera, Renderer
from tubeloc.synth.world import World, WorldConfig, build_world

log = logging.getLogger(__name__)

EARTH_RADIUS = 6_371_008.8  # m, as in tubeloc.io.groundtruth
ProgressFn = Callable[[str, int, int], None]


@dataclass(frozen=True)
class TraversalConfig:
    """One drive along the street. The first traversal of a :class:`SynthConfig` is the
    reference; its defaults (day, constant speed, few occluders) suit a reference."""

    name: str = "reference"  # folder name and manifest key (letters, digits, _ and -)
    condition: ConditionConfig = field(default_factory=ConditionConfig)  # light and weather
    profile: ProfileConfig = field(default_factory=ProfileConfig)  # speed along the route
    occluders: OccluderConfig = field(default_factory=OccluderConfig)  # vehicles and pedestrians
    lateral_offset: float = 0.0  # m right of the lane centre (viewpoint change)
    lateral_wander: float = 0.08  # m, slow steering wobble around the offset (over ~60 m)
    yaw_jitter_deg: float = 0.3  # slow heading wobble (over ~20 m); no roll, no pitch
    height_jitter: float = 0.015  # m, road bumps (over ~8 m)
    start: float = 0.0  # along-route start (m)
    end: float | None = None  # along-route end (m); None = the route length
    seed: int = 0  # mixed with the dataset seed and the name
    description: str = ""  # manifest condition text; "" = made from condition and profile

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "_-" for c in self.name):
            raise ValueError(f"traversal name must be letters, digits, _ or -, got {self.name!r}")
        if self.lateral_wander < 0 or self.yaw_jitter_deg < 0 or self.height_jitter < 0:
            raise ValueError("lateral_wander, yaw_jitter_deg and height_jitter must be >= 0")
        if self.end is not None and not self.end > self.start:
            raise ValueError(f"end ({self.end}) must exceed start ({self.start})")

    def describe(self) -> str:
        if self.description:
            return self.description
        text = f"{self.condition.describe()}, {self.profile.describe()}"
        if self.lateral_offset:
            text += f", offset {self.lateral_offset:+.2f} m"
        return text


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic dataset: the street, the camera, the traversals."""

    name: str = "synthetic street"  # dataset name in the manifest
    length: float = 400.0  # m of street the reference covers (0..length)
    size: tuple[int, int] = (640, 480)  # frame width, height (FMPR's working size)
    fps: float = 10.0  # frame rate; 10 keeps datasets small (the source used 25: set it)
    hfov_deg: float = 65.0  # horizontal field of view of the forward camera
    camera_height: float = 1.5  # m above the road (a car's windscreen camera)
    lane_x: float = 1.75  # lateral position of the driving lane's centre (right-hand traffic)
    view_distance: float = 250.0  # m: facades beyond are not rendered (haze hides them)
    max_frames: int = 0  # cap on frames per traversal (0 = no cap)
    image_format: Literal["jpg", "png"] = "jpg"  # frames as JPEG (camera-like) or lossless PNG
    jpeg_quality: int = 92  # JPEG quality when image_format = jpg
    video: bool = False  # write one MP4 per traversal instead of an image folder
    geotags: bool = True  # add fake lat,lon columns to metadata.csv
    truth: bool = False  # also render each traversal without occluders + exact occluder masks
    origin: tuple[float, float] = (45.0, 7.0)  # lat, lon of route position (0, 0)
    seed: int = 0  # dataset seed (world and traversals)
    world: WorldConfig = field(default_factory=WorldConfig)  # the street (buildings, trees)
    traversals: tuple[TraversalConfig, ...] = (TraversalConfig(),)  # the first = the reference

    def __post_init__(self) -> None:
        if not self.length > 0:
            raise ValueError(f"length must be > 0, got {self.length}")
        w, h = self.size
        if w < 16 or h < 16 or w % 2 or h % 2:
            raise ValueError(f"size must be even and at least 16 x 16, got {w} x {h}")
        if not self.fps > 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if not self.traversals:
            raise ValueError("at least one traversal (the reference) is needed")
        names = [t.name for t in self.traversals]
        if len(set(names)) != len(names) or {"gt", "truth"} & set(names):
            raise ValueError(f"traversal names must be unique and not 'gt' or 'truth', got {names}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")

    @property
    def reference(self) -> TraversalConfig:
        return self.traversals[0]


# ---- presets --------------------------------------------------------------------------------

_QUIET = OccluderConfig(parked_per_100m=2.0, oncoming_per_minute=2.0, pedestrians_per_100m=1.0)


def _demo(length: float = 400.0, size: tuple[int, int] = (640, 480)) -> SynthConfig:
    return SynthConfig(
        name="synthetic street (demo)",
        length=length,
        size=size,
        traversals=(
            TraversalConfig(
                "reference", ConditionConfig(time="day"), ProfileConfig("constant"), _QUIET
            ),
            TraversalConfig(
                "day_varying",
                ConditionConfig(
                    time="day",
                    sun_azimuth_deg=-55.0,
                    sun_elevation_deg=28.0,
                    cloud_cover=0.6,
                    exposure=1.1,
                ),
                ProfileConfig("varying", speed=9.0, variation=0.35),
                lateral_offset=0.3,
                seed=1,
            ),
            TraversalConfig(
                "dusk_stops",
                ConditionConfig(time="dusk"),
                ProfileConfig("stops", speed=7.0, n_stops=2, n_dead_slow=1),
                lateral_offset=-0.25,
                seed=2,
            ),
            TraversalConfig(
                "night_stops",
                ConditionConfig(time="night"),
                ProfileConfig("stops", speed=8.0, n_stops=3, n_dead_slow=1),
                lateral_offset=0.2,
                seed=3,
            ),
            TraversalConfig(
                "winter_offset",
                ConditionConfig(time="day", season="winter", overcast=0.8),
                ProfileConfig("constant", speed=10.0),
                lateral_offset=0.9,
                end=length + 40.0,
                seed=4,
                description="day winter overcast, constant 10 m/s, offset +0.9 m, runs 40 m "
                "past the reference",
            ),
        ),
    )


def _tiny() -> SynthConfig:
    return SynthConfig(
        name="synthetic street (tiny)",
        length=60.0,
        size=(96, 72),
        view_distance=100.0,
        image_format="png",
        world=WorldConfig(texel=0.2, crossing_spacing=(40.0, 60.0)),
        traversals=(
            TraversalConfig(
                "reference",
                ConditionConfig(time="day", noise=0.005),
                ProfileConfig("constant"),
                _QUIET,
            ),
            TraversalConfig(
                "night_stops",
                ConditionConfig(time="night"),
                ProfileConfig(
                    "stops", n_stops=1, stop_s=2.0, n_dead_slow=0, dead_slow_s=1.0, accel=0.6
                ),
                lateral_offset=0.2,
                seed=3,
            ),
            TraversalConfig(
                "day_beyond",
                ConditionConfig(time="day", sun_azimuth_deg=-60.0),
                ProfileConfig("varying", speed=9.0),
                lateral_offset=0.4,
                end=75.0,
                seed=1,
                description="day, varying speed, runs 15 m past the reference",
            ),
        ),
    )


def _nordland() -> SynthConfig:
    demo = _demo()
    queries = tuple(
        TraversalConfig(
            f"nordland_{season}",
            cond,
            ProfileConfig("nordland", log=season),
            lateral_offset=off,
            seed=10 + i,
        )
        for i, (season, cond, off) in enumerate(
            [
                (
                    "spring",
                    ConditionConfig(time="day", season="spring", sun_azimuth_deg=-40.0),
                    0.2,
                ),
                ("winter", ConditionConfig(time="night", season="winter"), -0.2),
            ]
        )
    )
    return dataclasses.replace(
        demo,
        name="synthetic street (Nordland speed logs)",
        traversals=(demo.traversals[0], *queries),
    )


def _seasons() -> SynthConfig:
    """A long constant-speed drive by summer day and again in winter, for tiny frames.

    The proxy of the held-out rail route of issue 11 (Nordland-like: summer -> winter, constant
    speed, 64 x 32 frames): a repetitive street (two window styles and wall colours, low
    buildings, trees on most blocks, side streets far apart), rendered at 256 x 128 and meant to
    be read at 64 x 32 (``--resize 64x32``, area interpolation, as Nordland's thumbnails are
    made); the winter drive is overcast and hazy, with bare trees and snow.
    """
    return SynthConfig(
        name="synthetic street (seasons, constant speed)",
        length=2500.0,
        size=(256, 128),
        hfov_deg=80.0,
        world=WorldConfig(
            n_styles=1,
            n_colours=2,
            floors=(1, 2),
            crossing_spacing=(400.0, 900.0),
            tree_block_probability=1.0,
            billboard_probability=0.05,
            sign_spacing=(150.0, 400.0),
        ),
        traversals=(
            TraversalConfig(
                "reference",
                ConditionConfig(time="day", season="summer"),
                ProfileConfig("constant", speed=12.0),
                _QUIET,
            ),
            TraversalConfig(
                "winter",
                ConditionConfig(
                    time="day",
                    season="winter",
                    overcast=1.0,
                    sun_azimuth_deg=-30.0,
                    exposure=0.8,
                    haze_distance=60.0,
                    noise=0.05,
                ),
                ProfileConfig("constant", speed=12.0),
                lateral_offset=0.5,
                seed=7,
                description="day winter overcast and hazy, constant 12 m/s like the reference",
            ),
        ),
    )


_BUSY = OccluderConfig(
    parked_per_100m=14.0, oncoming_per_minute=10.0, pedestrians_per_100m=12.0, ahead=False
)


def _occluded(length: float = 250.0, size: tuple[int, int] = (640, 480)) -> SynthConfig:
    """A busy street for scene cleaning: many parked cars, oncoming traffic and pedestrians that
    differ per traversal (the reference has its own), rendered with ground truth (``truth``:
    backgrounds without occluders and exact occluder masks), lossless PNG frames."""
    return SynthConfig(
        name="synthetic busy street (occluders, cleaning truth)",
        length=length,
        size=size,
        image_format="png",
        truth=True,
        traversals=(
            TraversalConfig(
                "reference", ConditionConfig(time="day"), ProfileConfig("constant"), _BUSY
            ),
            TraversalConfig(
                "day",
                ConditionConfig(
                    time="day", sun_azimuth_deg=-50.0, sun_elevation_deg=30.0, cloud_cover=0.5
                ),
                ProfileConfig("varying", speed=8.5, variation=0.3),
                _BUSY,
                lateral_offset=0.25,
                seed=21,
            ),
            TraversalConfig(
                "dusk",
                ConditionConfig(time="dusk"),
                ProfileConfig("stops", speed=7.5, n_stops=1, n_dead_slow=1),
                _BUSY,
                lateral_offset=-0.2,
                seed=22,
            ),
        ),
    )


PRESETS: dict[str, Callable[[], SynthConfig]] = {
    "demo": _demo,  # 400 m at 640 x 480: reference + 4 queries (day, dusk, night, winter)
    "small": lambda: _demo(300.0, (320, 240)),  # the demo at 320 x 240 over 300 m (quick look)
    "tiny": _tiny,  # 60 m at 96 x 72, ~80-110 frames per traversal: test fixtures
    "nordland": _nordland,  # speed from the real Nordland GPS logs (needs ../shared/data)
    "seasons": _seasons,  # 2.5 km summer -> winter at constant speed, 256 x 128 (read at 64 x 32)
    "occluded": _occluded,  # 250 m busy street, day map + day/dusk queries, cleaning truth
    "occluded_small": lambda: _occluded(120.0, (320, 240)),  # the same, 120 m at 320 x 240
}


def preset(name: str) -> SynthConfig:
    """The preset ``name``; :class:`ConfigError` listing the valid names when unknown."""
    if name not in PRESETS:
        raise ConfigError(f"unknown synth preset {name!r} (valid: {', '.join(sorted(PRESETS))})")
    return PRESETS[name]()


def apply_overrides(config: SynthConfig, overrides: Mapping[str, Any]) -> SynthConfig:
    """``config`` with dotted-key overrides applied and validated.

    Keys are field names, nested with dots: ``length``, ``world.n_styles``,
    ``traversals.night_stops.condition.noise`` (a traversal is named by its ``name``). Values
    may be strings (converted to the field's type) or JSON-like values.

    Raises:
        ConfigError: unknown key or traversal, bad value.
    """
    data = config_to_dict(config)
    for key, value in overrides.items():
        parts = key.split(".")
        target: Any = data
        path = parts[:-1]
        if path[:1] == ["traversals"] and len(parts) > 2:
            names = [t["name"] for t in data["traversals"]]
            if parts[1] not in names:
                raise ConfigError(
                    f"synth.{key}: no traversal {parts[1]!r} (have: {', '.join(names)})"
                )
            target = data["traversals"][names.index(parts[1])]
            path = parts[2:-1]
        for p in path:
            if not isinstance(target, dict) or p not in target or not isinstance(target[p], dict):
                raise ConfigError(f"synth.{key}: {p!r} is not a section")
            target = target[p]
        target[parts[-1]] = value
    try:
        return config_from_dict(SynthConfig, data, where="synth")
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"synth: {exc}") from None


# ---- plans --------------------------------------------------------------------------------------


@dataclass
class TraversalPlan:
    """Per-frame camera poses of one traversal (all arrays ``(n_frames,)``)."""

    config: TraversalConfig
    seed: int
    motion: Motion
    x: np.ndarray  # lateral position (m)
    z: np.ndarray  # along-route position (m)
    yaw: np.ndarray  # radians
    height: np.ndarray  # camera height (m)

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def n_frames(self) -> int:
        return int(self.z.size)

    @property
    def timestamps(self) -> np.ndarray:
        return self.motion.timestamps


def traversal_seed(dataset_seed: int, traversal: TraversalConfig) -> int:
    """The seed of one traversal (dataset seed, its own seed and its name mixed)."""
    ss = np.random.SeedSequence([dataset_seed, traversal.seed, zlib.crc32(traversal.name.encode())])
    return int(ss.generate_state(1)[0])


def _wobble(rng: np.random.Generator, s: np.ndarray, period: float) -> np.ndarray:
    """Smooth noise in about [-1, 1] as a function of distance travelled (constant at stops)."""
    periods = period * rng.uniform(0.6, 1.6, 3)
    phases = rng.uniform(0, 2 * np.pi, 3)
    w = rng.uniform(0.5, 1.0, 3)
    return (np.sin(2 * np.pi * s[:, None] / periods + phases) @ (w / w.sum())).astype(np.float64)


def plan_traversal(config: SynthConfig, traversal: TraversalConfig) -> TraversalPlan:
    """Camera poses of ``traversal`` (deterministic in the dataset seed and the traversal)."""
    seed = traversal_seed(config.seed, traversal)
    end = config.length if traversal.end is None else traversal.end
    motion = make_motion(
        traversal.profile, end - traversal.start, config.fps, seed, config.max_frames
    )
    rng = np.random.default_rng([seed, 0x9055])
    s = motion.positions
    x = config.lane_x + traversal.lateral_offset + traversal.lateral_wander * _wobble(rng, s, 60.0)
    yaw = math.radians(traversal.yaw_jitter_deg) * _wobble(rng, s, 20.0)
    height = config.camera_height + traversal.height_jitter * _wobble(rng, s, 8.0)
    return TraversalPlan(traversal, seed, motion, x, traversal.start + s, yaw, height)


def nearest_reference(reference_z: np.ndarray, query_z: np.ndarray) -> np.ndarray:
    """Exact ground truth from along-route positions.

    Args:
        reference_z: ``(n_ref,)`` reference positions (any order; repeats allowed).
        query_z: ``(n_query,)`` query positions.

    Returns:
        ``(n_query,) int64``: the reference frame with the nearest position (the lowest index on
        ties), ``-1`` where the query lies more than half a reference spacing outside the
        reference's covered span.
    """
    ref = np.asarray(reference_z, np.float64)
    q = np.asarray(query_z, np.float64)
    if ref.ndim != 1 or ref.size == 0:
        raise ValueError(f"reference_z must be a non-empty 1-D array, got shape {ref.shape}")
    order = np.argsort(ref, kind="stable")
    r = ref[order]
    # Lowest original index among equal positions (stops in the reference).
    first = np.r_[True, np.diff(r) > 0]
    uniq = r[first]
    best = np.minimum.reduceat(order, np.flatnonzero(first))
    gaps = np.diff(uniq)
    spacing = float(np.median(gaps)) if gaps.size else 0.0
    pos = np.clip(np.searchsorted(uniq, q), 1, max(uniq.size - 1, 1))
    lo = np.maximum(pos - 1, 0)
    hi = np.minimum(pos, uniq.size - 1)
    pick = np.where(np.abs(uniq[hi] - q) < np.abs(q - uniq[lo]), hi, lo)
    out = best[pick].astype(np.int64)
    margin = spacing / 2 + 1e-9
    out[(q < uniq[0] - margin) | (q > uniq[-1] + margin)] = -1
    return out


@dataclass
class Route:
    """A generated street with the camera plans of all its traversals (not yet rendered)."""

    config: SynthConfig
    world: World
    plans: list[TraversalPlan]
    _renderer: Renderer | None = field(default=None, repr=False)

    def plan(self, name: str) -> TraversalPlan:
        for p in self.plans:
            if p.name == name:
                return p
        raise ConfigError(f"no traversal {name!r} (have: {', '.join(p.name for p in self.plans)})")

    @property
    def reference(self) -> TraversalPlan:
        return self.plans[0]

    def ground_truth(self, query: str) -> np.ndarray:
        """``(n_query,) int64`` reference frame per frame of ``query`` (``-1`` = no match)."""
        return nearest_reference(self.reference.z, self.plan(query).z)

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            w, h = self.config.size
            self._renderer = Renderer(
                self.world, w, h, self.config.hfov_deg, self.config.view_distance
            )
        return self._renderer

    def frames(self, name: str, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
        """Render frames ``start..stop`` of traversal ``name`` as ``(h, w, 3) uint8`` BGR."""
        for truth in self._render(name, start, stop, truth=False):
            yield truth.frame

    def frames_with_truth(
        self, name: str, start: int = 0, stop: int | None = None
    ) -> Iterator[TruthFrame]:
        """Frames of ``name`` with their cleaning truth (see :class:`TruthFrame`): each frame is
        rendered again without occluders (and, for a query, with the reference's occluders)."""
        yield from self._render(name, start, stop, truth=True)

    def occluders(self, name: str) -> Occluders:
        """The vehicles and pedestrians of traversal ``name`` (drawn from its seed)."""
        plan = self.plan(name)
        return Occluders(
            plan.config.occluders,
            (float(plan.z.min()), float(plan.z.max())),
            float(plan.timestamps[-1]) if plan.n_frames else 0.0,
            self.world.config.road_half_width,
            self.world.crossings,
            plan.seed,
        )

    def _render(
        self, name: str, start: int, stop: int | None, *, truth: bool
    ) -> Iterator[TruthFrame]:
        plan = self.plan(name)
        cfg = plan.config
        w, h = self.config.size
        lighting = make_lighting(cfg.condition, plan.seed)
        sensor = Sensor(w, h, cfg.condition, lighting, plan.seed)
        occluders = self.occluders(name)
        reference: tuple[Occluders, np.ndarray, np.ndarray] | None = None
        if truth and plan is not self.reference:
            reference = (
                self.occluders(self.reference.name),
                self.reference.timestamps,
                self.ground_truth(name),
            )
        renderer = self.renderer
        for j in range(start, plan.n_frames if stop is None else min(stop, plan.n_frames)):
            cam = Camera(
                float(plan.x[j]), float(plan.z[j]), float(plan.height[j]), float(plan.yaw[j])
            )
            boxes = occluders.at(float(plan.timestamps[j]), cam.z, cam.x)
            rgb, depth = renderer.render(cam, lighting, boxes)
            frame = sensor.develop(rgb, j)
            if not truth:
                yield TruthFrame(frame)
                continue
            rgb_bg, depth_bg = renderer.render(cam, lighting, None)
            # The sensor's noise is seeded per frame, so the background differs from the frame
            # only where an occluder is the nearest surface.
            background = sensor.develop(rgb_bg, j)
            mask = _nearer(depth, depth_bg)
            mask_reference = None
            if reference is not None:
                ref_occ, ref_times, gt = reference
                if gt[j] >= 0:
                    ref_boxes = ref_occ.at(float(ref_times[gt[j]]), cam.z, cam.x)
                    _, depth_ref = renderer.render(cam, lighting, ref_boxes)
                    mask_reference = _nearer(depth_ref, depth_bg)
                else:
                    mask_reference = np.zeros_like(mask)
            yield TruthFrame(frame, background, mask, mask_reference)


@dataclass
class TruthFrame:
    """One rendered frame and, when asked for, its cleaning truth.

    Attributes:
        frame: ``(h, w, 3) uint8`` BGR, with the traversal's occluders.
        background: the same view without any occluder (same lighting and sensor noise).
        mask: ``(h, w) bool``, True where an occluder of this traversal is the nearest surface.
        mask_reference: queries only: ``(h, w) bool``, True where the reference traversal's
            occluders (at the time of the ground-truth reference frame) would be the nearest
            surface in this view (all False without a true match).
    """

    frame: np.ndarray
    background: np.ndarray | None = None
    mask: np.ndarray | None = None
    mask_reference: np.ndarray | None = None


def _nearer(depth: np.ndarray, background_depth: np.ndarray) -> np.ndarray:
    """Pixels whose surface is nearer than the background's (sky has infinite depth)."""
    return np.asarray(depth < background_depth - 1e-3, bool)


def generate_route(config: SynthConfig, seed: int | None = None) -> Route:
    """Build the world and the camera plans of ``config`` (``seed`` overrides ``config.seed``).

    Raises:
        DataError: a Nordland speed log that cannot be found or read.
    """
    if seed is not None:
        config = dataclasses.replace(config, seed=int(seed))
    plans = [plan_traversal(config, t) for t in config.traversals]
    z0 = min(float(p.z.min()) for p in plans) - 25.0
    z1 = max(float(p.z.max()) for p in plans) + config.view_distance + 10.0
    world = build_world(config.world, z0, z1, config.seed)
    return Route(config, world, plans)


# ---- writing --------------------------------------------------------------------------------


def _toml_string(text: str) -> str:
    return json.dumps(str(text), ensure_ascii=False)  # a JSON string is a TOML basic string


def manifest_text(
    name: str, traversals: list[dict[str, str]], pairs: list[dict[str, str]], root: str = "."
) -> str:
    """The project's dataset manifest (version 1) as TOML text.

    Args:
        traversals: ``{"name", "path", "metadata" (optional), "condition"}`` per traversal.
        pairs: ``{"reference", "query", "gt"}`` per pairing.
    """
    lines = [
        "# tubeloc dataset manifest, version 1",
        f"name = {_toml_string(name)}",
        "version = 1",
        f"root = {_toml_string(root)}",
    ]
    for t in traversals:
        lines += ["", f"[traversals.{t['name']}]", f"path = {_toml_string(t['path'])}"]
        if t.get("metadata"):
            lines.append(f"metadata = {_toml_string(t['metadata'])}")
        if t.get("condition"):
            lines.append(f"condition = {_toml_string(t['condition'])}")
    for p in pairs:
        lines += [
            "",
            "[[pairs]]",
            f"reference = {_toml_string(p['reference'])}",
            f"query = {_toml_string(p['query'])}",
            f"gt = {_toml_string(p['gt'])}",
        ]
    return "\n".join(lines) + "\n"


def _write_csv(path: Path, header: list[str], rows: Iterator[list[Any]] | list[list[Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def _fmt(v: float, digits: int = 4) -> str:
    return f"{v:.{digits}f}"


def _write_traversal(
    route: Route, plan: TraversalPlan, folder: Path, progress: ProgressFn | None
) -> str:
    """Render and write one traversal; returns the manifest ``path`` (relative)."""
    import cv2

    cfg = route.config
    folder.mkdir(parents=True)
    w, h = cfg.size
    writer = None
    if cfg.video:
        video = folder / "video.mp4"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"mp4v"), cfg.fps, (w, h))
        if not writer.isOpened():
            raise DataError(f"{video}: OpenCV cannot write MP4 (mp4v) video here")
        rel = f"{plan.name}/video.mp4"
    else:
        rel = plan.name
    ext = ".jpg" if cfg.image_format == "jpg" else ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality] if ext == ".jpg" else []
    truth_dirs: list[Path] = []
    if cfg.truth:
        root = folder.parent / "truth" / plan.name
        truth_dirs = [root / "background", root / "masks"]
        if plan is not route.reference:
            truth_dirs.append(root / "masks_reference")
        for d in truth_dirs:
            d.mkdir(parents=True)
    frames = route._render(plan.name, 0, None, truth=cfg.truth)
    try:
        for j, item in enumerate(frames):
            frame = item.frame
            if writer is not None:
                writer.write(frame)
            elif not cv2.imwrite(str(folder / f"frame_{j:06d}{ext}"), frame, params):
                raise DataError(f"{folder}: cannot write frame {j}")
            if truth_dirs:
                stem = f"frame_{j:06d}.png"
                parts = [item.background, _mask_image(item.mask), _mask_image(item.mask_reference)]
                for d, image in zip(truth_dirs, parts, strict=False):
                    if image is not None and not cv2.imwrite(str(d / stem), image):
                        raise DataError(f"{d}: cannot write frame {j}")
            if progress is not None:
                progress(plan.name, j + 1, plan.n_frames)
    finally:
        if writer is not None:
            writer.release()
    lat0, lon0 = cfg.origin
    header = ["frame", "timestamp", "x", "y"] + (["lat", "lon"] if cfg.geotags else [])
    rows = []
    for j in range(plan.n_frames):
        row = [j, _fmt(plan.timestamps[j]), _fmt(plan.x[j]), _fmt(plan.z[j])]
        if cfg.geotags:
            lat = lat0 + math.degrees(plan.z[j] / EARTH_RADIUS)
            lon = lon0 + math.degrees(plan.x[j] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
            row += [f"{lat:.8f}", f"{lon:.8f}"]
        rows.append(row)
    _write_csv(folder / "metadata.csv", header, rows)
    stopped = plan.motion.stopped
    _write_csv(
        folder / "pose.csv",
        ["frame", "timestamp", "x", "y", "speed", "yaw_deg", "camera_height", "stopped"],
        [
            [
                j,
                _fmt(plan.timestamps[j]),
                _fmt(plan.x[j]),
                _fmt(plan.z[j]),
                _fmt(plan.motion.speeds[j]),
                _fmt(math.degrees(plan.yaw[j])),
                _fmt(plan.height[j]),
                int(stopped[j]),
            ]
            for j in range(plan.n_frames)
        ],
    )
    return rel


def _mask_image(mask: np.ndarray | None) -> np.ndarray | None:
    return None if mask is None else mask.astype(np.uint8) * 255


def write_ground_truth_csv(
    path: Path, reference: np.ndarray | Sequence[Sequence[int] | np.ndarray]
) -> None:
    """``query,reference`` rows: one per accepted reference (a query without one gets a row with
    an empty reference). ``reference`` is ``(n_query,)`` (-1 = none) or one list per query."""
    rows: list[list[Any]] = []
    for q, refs in enumerate(reference):
        refs_list = [int(r) for r in np.atleast_1d(refs) if int(r) >= 0]
        if not refs_list:
            rows.append([q, ""])
        rows.extend([q, r] for r in refs_list)
    _write_csv(path, ["query", "reference"], rows)


def write_dataset(
    config: SynthConfig | str,
    out: str | Path,
    *,
    overwrite: bool = False,
    seed: int | None = None,
    progress: ProgressFn | None = None,
) -> Path:
    """Render every traversal of ``config`` (a config or a preset name) into the folder ``out``.

    The folder is written under a temp name beside ``out`` and renamed when complete, so a crash
    never leaves a partial dataset under the real name.

    Returns:
        Path of the written ``manifest.toml``.

    Raises:
        OutputExistsError: ``out`` exists and ``overwrite`` is false (nothing is rendered).
        ConfigError: unknown preset. DataError: unwritable output, unreadable speed log.
    """
    from tubeloc.provenance import git_hash, package_version, write_run_record

    if isinstance(config, str):
        config = preset(config)
    out = Path(out)
    check_writable(out, overwrite)
    route = generate_route(config, seed)
    config = route.config
    with atomic_dir(out, overwrite) as tmp:
        entries, pairs = [], []
        ref_name = route.reference.name
        (tmp / "gt").mkdir()
        for plan in route.plans:
            path = _write_traversal(route, plan, tmp / plan.name, progress)
            entries.append(
                {
                    "name": plan.name,
                    "path": path,
                    "metadata": f"{plan.name}/metadata.csv",
                    "condition": plan.config.describe(),
                }
            )
            if plan.name != ref_name:
                write_ground_truth_csv(
                    tmp / "gt" / f"{plan.name}.csv", route.ground_truth(plan.name)
                )
                pairs.append(
                    {"reference": ref_name, "query": plan.name, "gt": f"gt/{plan.name}.csv"}
                )
        name = f"{config.name}, seed {config.seed}"
        (tmp / "manifest.toml").write_text(manifest_text(name, entries, pairs), encoding="utf-8")
        info = {
            "tubeloc_version": package_version("tubeloc"),
            "git_hash": git_hash(short=False) or "",
            "seed": config.seed,
            "config": config_to_dict(config),
            "frames": {p.name: p.n_frames for p in route.plans},
        }
        write_run_record(tmp / "synth_config.json", info)
    log.info("wrote %s (%s)", out, ", ".join(f"{p.name}: {p.n_frames}" for p in route.plans))
    return out / "manifest.toml"


def tiny_dataset(
    path: str | Path,
    seed: int = 0,
    *,
    size: tuple[int, int] | None = None,
    overwrite: bool = False,
    **overrides: Any,
) -> Path:
    """A tiny synthetic dataset for tests (preset ``tiny``: 60 m, 96 x 72, three traversals of
    ~75-110 frames: ``reference`` by day, ``night_stops`` with a stop, ``day_beyond`` that runs
    past the reference's end), built in about a second.

    Args:
        path: a folder to create (e.g. pytest's ``tmp_path / "synth"``); if it is an existing
            empty directory such as ``tmp_path`` itself, the dataset goes to ``path / "synth"``.
        seed: dataset seed.
        size: frame size override, e.g. ``(160, 120)``.
        overrides: dotted-key overrides as for :func:`apply_overrides`.

    Returns:
        Path of the manifest.
    """
    p = Path(path)
    if p.is_dir() and not any(p.iterdir()):
        p = p / "synth"
    cfg = preset("tiny")
    if size is not None:
        overrides = {"size": list(size), **overrides}
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    return write_dataset(cfg, p, overwrite=overwrite, seed=seed)
