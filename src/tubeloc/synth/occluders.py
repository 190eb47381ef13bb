"""Dynamic occluders: vehicles and pedestrians that differ between traversals.

Every traversal draws its own set from its own seed, so a query shows parked cars, oncoming
traffic, a car ahead and pedestrians that the reference traversal did not have — the objects the
source work wants removed by inpainting. Occluders are boxes in world coordinates (axes of
:mod:`tubeloc.synth.world`); :meth:`Occluders.at` gives their boxes at one time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubeloc.synth.render import Boxes
from tubeloc.synth.world import PATTERN_PEDESTRIAN, PATTERN_VEHICLE

# Common car colours (albedo): white, black, silver, grey, red, blue, dark green, beige.
_CAR_COLOURS = np.array(
    [
        [0.8, 0.8, 0.78],
        [0.04, 0.04, 0.05],
        [0.55, 0.56, 0.58],
        [0.3, 0.31, 0.33],
        [0.6, 0.06, 0.05],
        [0.08, 0.16, 0.45],
        [0.07, 0.22, 0.12],
        [0.6, 0.52, 0.38],
    ],
    np.float32,
)
# (length, width, height) of a car, a van and a bus/truck, and how common each is.
_VEHICLE_SIZES = np.array([[4.3, 1.8, 1.45], [5.2, 2.0, 2.2], [11.0, 2.5, 3.2]], np.float32)
_VEHICLE_SHARE = np.array([0.75, 0.18, 0.07])


@dataclass(frozen=True)
class OccluderConfig:
    """How many moving and parked objects a traversal has (chosen to look like a quiet street)."""

    parked_per_100m: float = 3.0  # cars parked half on the kerb, both sides
    oncoming_per_minute: float = 4.0  # vehicles in the opposite lane
    ahead: bool = False  # a vehicle driving ahead in our lane at a varying gap
    ahead_gap: tuple[float, float] = (12.0, 35.0)  # range of that gap (m)
    pedestrians_per_100m: float = 2.0  # walking along the sidewalks

    def __post_init__(self) -> None:
        for name in ("parked_per_100m", "oncoming_per_minute", "pedestrians_per_100m"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        lo, hi = self.ahead_gap
        if not 3.0 <= lo <= hi:
            raise ValueError(f"ahead_gap must be 3 <= low <= high, got {self.ahead_gap}")


class Occluders:
    """The occluders of one traversal.

    Args:
        config: counts and rates.
        z_range: ``(z0, z1)`` along-route extent of the traversal (m).
        duration: traversal duration (s).
        road_half_width: half the carriageway (lane centres at +-half/2).
        crossings: ``(c, 2)`` side-street extents (nothing is parked there).
        seed: the traversal's seed.
    """

    def __init__(
        self,
        config: OccluderConfig,
        z_range: tuple[float, float],
        duration: float,
        road_half_width: float,
        crossings: np.ndarray,
        seed: int,
    ) -> None:
        rng = np.random.default_rng([seed, 0x0CC1])
        z0, z1 = z_range
        span = max(z1 - z0, 1.0)
        rh = road_half_width
        lane = rh / 2
        items: list[tuple[float, float, float, float]] = []  # x, z at t = 0, vx, vz
        dims: list[np.ndarray] = []  # length (along z), width (x), height
        colours: list[np.ndarray] = []
        patterns: list[int] = []
        facing: list[int] = []

        def vehicle() -> tuple[np.ndarray, np.ndarray]:
            size = _VEHICLE_SIZES[rng.choice(3, p=_VEHICLE_SHARE)] * rng.uniform(0.95, 1.05, 3)
            colour = _CAR_COLOURS[rng.integers(len(_CAR_COLOURS))] * rng.uniform(0.85, 1.15)
            return size.astype(np.float32), colour.astype(np.float32)

        n_parked = rng.poisson(config.parked_per_100m * (span + 60) / 100)
        for _ in range(n_parked):
            zc = rng.uniform(z0 - 10, z1 + 50)
            if np.any((zc > crossings[:, 0] - 8) & (zc < crossings[:, 1] + 3)):
                continue
            side = rng.choice([-1.0, 1.0])
            size, colour = vehicle()
            size[0] = min(size[0], 5.5)  # no parked buses
            items.append((side * (rh + 0.55), zc, 0.0, 0.0))
            dims.append(size)
            colours.append(colour)
            patterns.append(PATTERN_VEHICLE)
            facing.append(1 if side > 0 else -1)
        n_oncoming = rng.poisson(config.oncoming_per_minute * duration / 60) if duration > 0 else 0
        for _ in range(n_oncoming):
            v = rng.uniform(7.0, 12.0)
            zc = rng.uniform(z0, z1 + v * duration)  # passes the traversal at some time
            size, colour = vehicle()
            items.append((-lane + rng.uniform(-0.2, 0.2), zc, 0.0, -v))
            dims.append(size)
            colours.append(colour)
            patterns.append(PATTERN_VEHICLE)
            facing.append(-1)
        n_walk = rng.poisson(config.pedestrians_per_100m * (span + 60) / 100)
        for _ in range(n_walk):
            side = rng.choice([-1.0, 1.0])
            direction = rng.choice([-1.0, 1.0])
            items.append(
                (
                    side * (rh + rng.uniform(0.9, 2.6)),
                    rng.uniform(z0 - 10, z1 + 50),
                    0.0,
                    direction * rng.uniform(0.8, 1.6),
                )
            )
            dims.append(np.array([0.35, 0.5, rng.uniform(1.55, 1.9)], np.float32))
            colours.append(np.zeros(3, np.float32))
            patterns.append(PATTERN_PEDESTRIAN)
            facing.append(0)
        arr = np.asarray(items, np.float64).reshape(-1, 4)
        self.x, self.z, self.vx, self.vz = (arr[:, i] for i in range(4))
        d = np.asarray(dims, np.float32).reshape(-1, 3)
        self.length, self.width, self.height = d[:, 0], d[:, 1], d[:, 2]
        self.colour = np.asarray(colours, np.float32).reshape(-1, 3)
        self.pattern = np.asarray(patterns, np.int8)
        self.facing = np.asarray(facing, np.int8)
        self.seed = rng.integers(0, 1 << 30, len(items)).astype(np.int32)
        self.ahead = None
        if config.ahead:
            size, colour = vehicle()
            lo, hi = config.ahead_gap
            self.ahead = (
                size,
                colour,
                lo,
                hi,
                rng.uniform(15, 40),
                rng.uniform(0, 2 * np.pi),
                int(rng.integers(1 << 30)),
            )
        self.lane = lane

    def __len__(self) -> int:
        return int(self.x.size) + (self.ahead is not None)

    def at(
        self, t: float, ego_z: float, ego_x: float | None = None, distance: float = 150.0
    ) -> Boxes:
        """Boxes of the occluders at time ``t`` within ``distance`` ahead of ``ego_z``."""
        z = self.z + self.vz * t
        keep = (z + self.length > ego_z - 2.0) & (z - self.length < ego_z + distance)
        # Keep the ego path clear: nothing overlaps the camera's own position.
        if ego_x is not None:
            near = (np.abs(z - ego_z) < self.length / 2 + 1.0) & (
                np.abs(self.x - ego_x) < self.width / 2 + 0.3
            )
            keep &= ~near
        idx = np.flatnonzero(keep)
        x, zc = self.x[idx], z[idx]
        half_l, half_w = self.length[idx] / 2, self.width[idx] / 2
        bounds = np.stack(
            [x - half_w, x + half_w, np.zeros_like(x), self.height[idx], zc - half_l, zc + half_l],
            axis=1,
        ).astype(np.float32)
        colour, pattern = self.colour[idx], self.pattern[idx]
        seed, facing = self.seed[idx], self.facing[idx]
        if self.ahead is not None:
            size, col, lo, hi, period, phase, s = self.ahead
            gap = lo + (hi - lo) * (0.5 + 0.5 * np.sin(2 * np.pi * t / period + phase))
            zc = ego_z + gap + size[0] / 2
            xc = self.lane if ego_x is None else ego_x
            extra = np.array(
                [
                    [
                        xc - size[1] / 2,
                        xc + size[1] / 2,
                        0.0,
                        size[2],
                        zc - size[0] / 2,
                        zc + size[0] / 2,
                    ]
                ],
                np.float32,
            )
            bounds = np.concatenate([bounds, extra])
            colour = np.concatenate([colour, col[None]])
            pattern = np.concatenate([pattern, np.array([PATTERN_VEHICLE], np.int8)])
            seed = np.concatenate([seed, np.array([s], np.int32)])
            facing = np.concatenate([facing, np.array([1], np.int8)])
        return Boxes(bounds, colour, pattern, seed, facing)
