"""Speed profiles: how far the vehicle has come at every frame.

A profile turns a route length and a frame rate into per-frame positions (:class:`Motion`):
monotone non-decreasing, starting at 0, never beyond the length; a stop is a run of frames with
*exactly* the same position. Kinds:

* ``constant`` — the same speed throughout.
* ``varying`` — smooth random speed changes (a sum of slow sinusoids around the mean).
* ``stops`` — varying cruise plus full stops and dead-slow crawls, with bounded acceleration:
  cruise → brake → crawl → stop → crawl → accelerate, the way a car stops at a light.
* ``nordland`` — a segment of a real train's GPS log (the Nordland journeys), keeping its real
  stops and speed changes, stretched onto the route (see :func:`read_speed_log`).

Units are those of the caller: the route generator passes metres and m/s; the resampler passes
*source frames* and source frames per second, so the same profiles drive both.

Nordland log format (what we found by checking the files against their own positions): columns
``tid,lat,lon,speed,course,alt``. ``tid`` is the time of day as ``HHMMSScc`` (hours, minutes,
seconds, centiseconds; e.g. ``5380100`` = 05:38:01.00), one row per second, not per 0.1 s, with a
few gaps and duplicated or out-of-order rows; ``lat``/``lon`` are degrees x 1e5. ``speed`` is
*knots x 100*: over 30 s windows of movement it is 194.8 x the speed derived from the lat/lon
displacement in m/s (median over all four logs; knots x 100 predicts 194.4, km/h x 100 would give
360). The logs cover 725-768 km in 9.8-10.8 h, with 27-29 stops of 10 s or more each. A few rows
are corrupt (a truncated row in ``summer``, a speed of 51 212 kn in ``winter``, a position jump in
``fall``); the reader drops rows that do not parse or go back in time and replaces impossible
speeds (negative or above 45 m/s) by interpolation.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from tubeloc.errors import ConfigError, DataError

log = logging.getLogger(__name__)

KNOT = 0.514444  # m/s
NORDLAND_SEASONS = ("spring", "summer", "fall", "winter")
PROFILE_KINDS = ("constant", "varying", "stops", "nordland")


@dataclass(frozen=True)
class ProfileConfig:
    """A speed profile (see the module docstring). Speeds are in the caller's units per second;
    relative values are fractions of ``speed``. Defaults chosen to look like city driving."""

    # the profile's kind (module docstring); a constant speed unless a traversal asks otherwise
    kind: Literal["constant", "varying", "stops", "nordland"] = "constant"
    speed: float = 8.0  # mean cruising speed (8 m/s = 29 km/h, city traffic)
    variation: float = 0.3  # relative amplitude of smooth speed changes (varying, stops)
    period_s: float = 12.0  # typical period of those changes
    n_stops: int = 2  # full stops (stops)
    stop_s: float = 4.0  # duration of each stop
    n_dead_slow: int = 1  # crawls without stopping (stops)
    dead_slow_s: float = 3.0  # crawl before and after each stop, and length of a crawl
    dead_slow_speed: float = 0.08  # crawl speed, relative (0.08 x 8 m/s = 2.3 km/h)
    accel: float = 0.25  # max acceleration/braking, relative per second (8 m/s in 4 s)
    log: str = "spring"  # nordland: a season (spring, summer, fall, winter) or a CSV path
    start_s: float = -1.0  # nordland: segment start in log seconds; < 0 = around a stop
    duration_s: float = 240.0  # nordland: segment length in log seconds
    time_scale: float = 0.0  # nordland: log seconds per output second; 0 = mean speed = speed

    def __post_init__(self) -> None:
        if self.kind not in PROFILE_KINDS:
            raise ValueError(
                f"profile kind must be one of {', '.join(PROFILE_KINDS)}, got {self.kind!r}"
            )
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed}")
        if not 0 <= self.variation < 1:
            raise ValueError(f"variation must be in [0, 1), got {self.variation}")
        if self.n_stops < 0 or self.n_dead_slow < 0:
            raise ValueError("n_stops and n_dead_slow must be >= 0")
        for name in ("period_s", "accel", "duration_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("stop_s", "dead_slow_s", "time_scale"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.dead_slow_speed < 1:
            raise ValueError(f"dead_slow_speed must be in (0, 1), got {self.dead_slow_speed}")

    def describe(self, unit: str = "m/s") -> str:
        """Short free text, e.g. ``constant 8 m/s`` (``unit`` names what ``speed`` counts)."""
        if self.kind == "constant":
            return f"constant {self.speed:g} {unit}"
        if self.kind == "nordland":
            return f"speed of the Nordland {Path(self.log).stem} log"
        if self.kind == "stops":
            return f"{self.n_stops} stops, {self.n_dead_slow} crawls, mean {self.speed:g} {unit}"
        return f"varying speed, mean {self.speed:g} {unit}"


@dataclass(frozen=True)
class Motion:
    """Per-frame motion along the route.

    Attributes:
        timestamps: ``(n,) float64`` seconds from the first frame (``frame / fps``).
        positions: ``(n,) float64`` distance travelled, non-decreasing, ``positions[0] == 0``.
        speeds: ``(n,) float64`` speed at each frame (0 exactly at stops).
    """

    timestamps: np.ndarray
    positions: np.ndarray
    speeds: np.ndarray

    def __len__(self) -> int:
        return int(self.positions.size)

    @property
    def stopped(self) -> np.ndarray:
        """``(n,) bool``: the frame shows the same place as the previous one."""
        out = np.zeros(len(self), bool)
        out[1:] = np.diff(self.positions) == 0
        return out


def make_motion(
    config: ProfileConfig, length: float, fps: float, seed: int = 0, max_frames: int = 0
) -> Motion:
    """Frames at ``fps`` from position 0 until ``length`` is reached.

    Args:
        config: the profile.
        length: route length to cover (> 0).
        fps: frame rate (> 0).
        seed: seeds ``varying`` and ``stops`` (the same seed gives the same motion).
        max_frames: stop after this many frames (0 = until ``length``).

    Raises:
        ValueError: non-positive length or fps.
        DataError: a Nordland log that cannot be read or whose segment never moves.
    """
    if not length > 0:
        raise ValueError(f"length must be > 0, got {length}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    rng = np.random.default_rng([seed, 0x5BEED])
    if config.kind == "constant":
        step = config.speed / fps
        n = math.floor(length / step + 1e-9) + 1
        pos = np.arange(n) * step
        speeds = np.full(n, config.speed)
    elif config.kind == "nordland":
        pos, speeds = _nordland(config, length, fps)
    else:
        pos, speeds = _simulate(config, length, fps, rng)
    if max_frames > 0:
        pos, speeds = pos[:max_frames], speeds[:max_frames]
    pos = np.minimum(np.maximum.accumulate(pos), length)
    return Motion(np.arange(pos.size) / fps, pos, speeds)


def _smooth_noise(rng: np.random.Generator, period: float, n_waves: int = 3):
    """A smooth function of time with values in about [-1, 1]."""
    periods = period * rng.uniform(0.6, 1.6, n_waves)
    phases = rng.uniform(0, 2 * np.pi, n_waves)
    weights = rng.uniform(0.5, 1.0, n_waves)
    weights /= weights.sum()

    def f(t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, np.float64)[..., None]
        return np.sum(weights * np.sin(2 * np.pi * t / periods + phases), axis=-1)

    return f


def _simulate(config: ProfileConfig, length: float, fps: float, rng: np.random.Generator):
    """Time-stepped driving (4 steps per frame) with bounded acceleration and exact stops."""
    sub = 4
    dt = 1.0 / (fps * sub)
    v_cruise = config.speed
    wave = _smooth_noise(rng, config.period_s)
    accel = config.accel * v_cruise
    crawl = config.dead_slow_speed * v_cruise
    events: list[str] = []
    if config.kind == "stops":
        events = ["stop"] * config.n_stops + ["crawl"] * config.n_dead_slow
        rng.shuffle(events)
    # Event k starts once this share of the route is covered (spread, jittered).
    share: np.ndarray | list[float] = (
        np.sort(rng.dirichlet(np.full(len(events) + 1, 4.0)).cumsum()[:-1]) if events else []
    )
    phases: list[tuple[str, float]] = []  # pending (target kind, hold seconds) of the event
    pos, v, t = 0.0, v_cruise * (1 + config.variation * float(wave(0.0))), 0.0
    ev = 0
    hold = 0.0
    target_kind = "cruise"
    out_pos, out_v = [0.0], [v]
    step = 0
    limit = int(1e7)
    while pos < length and step < limit:
        if target_kind == "cruise" and ev < len(events) and pos >= share[ev] * length:
            if events[ev] == "stop":
                phases = [
                    ("crawl", config.dead_slow_s),
                    ("stop", config.stop_s),
                    ("crawl", config.dead_slow_s),
                ]
            else:
                phases = [("crawl", config.dead_slow_s)]
            ev += 1
            target_kind, hold = phases.pop(0)
        if target_kind == "cruise":
            target = v_cruise * (1 + config.variation * float(wave(t)))
        elif target_kind == "crawl":
            target = crawl
        else:
            target = 0.0
        dv = target - v
        v = v + min(max(dv, -accel * dt), accel * dt)
        if target == 0.0 and v <= accel * dt:
            v = 0.0
        reached = abs(target - v) <= accel * dt * 1.01
        if target_kind != "cruise" and reached:
            hold -= dt
            if hold <= 0:
                target_kind, hold = phases.pop(0) if phases else ("cruise", 0.0)
        pos += v * dt
        t += dt
        step += 1
        if step % sub == 0:
            out_pos.append(pos)
            out_v.append(v)
    p = np.asarray(out_pos)
    keep = p <= length + 1e-9
    return p[keep], np.asarray(out_v)[keep]


# ---- Nordland logs ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SpeedLog:
    """A cleaned GPS speed log.

    Attributes:
        time: ``(n,) float64`` seconds since the first row, strictly increasing.
        speed: ``(n,) float64`` m/s.
        lat, lon: ``(n,) float64`` degrees.
        source: the file it came from.
    """

    time: np.ndarray
    speed: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    source: str

    def stops(self, min_duration: float = 10.0, threshold: float = 0.3) -> np.ndarray:
        """``(k, 2)`` start and end times of stops (speed < ``threshold`` m/s) of at least
        ``min_duration`` seconds."""
        slow = np.r_[False, self.speed < threshold, False]
        edges = np.flatnonzero(np.diff(slow.astype(np.int8)))
        runs = edges.reshape(-1, 2)
        t = np.r_[self.time, self.time[-1]]
        spans = np.stack([t[runs[:, 0]], t[np.minimum(runs[:, 1], t.size - 1)]], axis=1)
        return spans[(spans[:, 1] - spans[:, 0]) >= min_duration]


def find_speed_log(name: str) -> Path:
    """Path of a Nordland log given a season name or a file path.

    Seasons are looked up under ``$TUBELOC_DATA_ROOT/vpr/nordland_gps/`` and under
    ``../shared/data/vpr/nordland_gps/`` relative to the working directory and to this package's
    repository.

    Raises:
        DataError: no such file.
    """
    p = Path(name)
    if p.suffix.lower() == ".csv" or p.exists():
        if not p.is_file():
            raise DataError(f"speed log not found: {p}")
        return p
    if name not in NORDLAND_SEASONS:
        raise ConfigError(
            f"nordland log {name!r}: give a season ({', '.join(NORDLAND_SEASONS)}) or a CSV path"
        )
    roots = []
    if os.environ.get("TUBELOC_DATA_ROOT"):
        roots.append(Path(os.environ["TUBELOC_DATA_ROOT"]))
    roots.append(Path.cwd().parent / "shared" / "data")
    roots.append(Path(__file__).resolve().parents[3].parent / "shared" / "data")
    for root in roots:
        f = root / "vpr" / "nordland_gps" / f"{name}.csv"
        if f.is_file():
            return f
    raise DataError(
        f"Nordland log {name!r} not found (looked for vpr/nordland_gps/{name}.csv under "
        f"{', '.join(str(r) for r in roots)}; set TUBELOC_DATA_ROOT)"
    )


def _tid_seconds(tid: int) -> float:
    return (
        (tid // 1_000_000) * 3600
        + (tid // 10_000 % 100) * 60
        + (tid // 100 % 100)
        + (tid % 100) / 100
    )


def read_speed_log(path: str | Path) -> SpeedLog:
    """Read a Nordland GPS log (format in the module docstring) into a :class:`SpeedLog`.

    Raises:
        DataError: missing file, no usable rows, or a header without ``tid`` and ``speed``.
    """
    p = find_speed_log(str(path))
    rows: list[tuple[float, float, float, float]] = []
    bad = 0
    with p.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if not reader.fieldnames or not {"tid", "speed"} <= {f.strip() for f in reader.fieldnames}:
            raise DataError(f"{p}: expected a header tid,lat,lon,speed,... (Nordland GPS log)")
        for row in reader:
            try:
                tid = int(row["tid"])
                rows.append(
                    (
                        _tid_seconds(tid),
                        float(row["speed"]),
                        float(row.get("lat") or "nan") / 1e5,
                        float(row.get("lon") or "nan") / 1e5,
                    )
                )
            except (TypeError, ValueError):
                bad += 1
    if len(rows) < 2:
        raise DataError(f"{p}: fewer than two usable rows")
    arr = np.asarray(rows, np.float64)
    t = arr[:, 0]
    # Midnight wrap, then keep rows that move forward in time.
    wrap = np.r_[0, np.cumsum(np.diff(t) < -43200)] * 86400.0
    t = t + wrap
    keep = np.r_[True, np.diff(np.maximum.accumulate(t)) > 0] & (t >= np.maximum.accumulate(t))
    arr, t = arr[keep], t[keep]
    speed = arr[:, 1] / 100.0 * KNOT
    impossible = (speed < 0) | (speed > 45.0) | ~np.isfinite(speed)  # line speed <= 36 m/s
    if impossible.any():
        ok = ~impossible
        speed[impossible] = np.interp(t[impossible], t[ok], speed[ok])
    dropped = bad + int((~keep).sum())
    if dropped or impossible.any():
        log.info("%s: dropped %d rows, repaired %d speeds", p, dropped, int(impossible.sum()))
    return SpeedLog(t - t[0], speed, arr[:, 2], arr[:, 3], str(p))


def auto_segment_start(speed_log: SpeedLog, duration: float) -> float:
    """A segment start that puts the first ordinary station stop (20-120 s, after the train
    has moved) at about 35 % of a segment of ``duration`` seconds."""
    moving = (
        speed_log.time[np.argmax(speed_log.speed > 5.0)] if (speed_log.speed > 5.0).any() else 0.0
    )
    for s0, s1 in speed_log.stops():
        if s0 > moving and 20.0 <= s1 - s0 <= 120.0:
            return float(max(0.0, s0 - 0.35 * duration))
    return 0.0


def _nordland(config: ProfileConfig, length: float, fps: float):
    speed_log = read_speed_log(config.log)
    start = (
        config.start_s if config.start_s >= 0 else auto_segment_start(speed_log, config.duration_s)
    )
    end = start + config.duration_s
    if start >= speed_log.time[-1]:
        raise ConfigError(
            f"nordland segment start {start:g} s is beyond the log ({speed_log.time[-1]:.0f} s)"
        )
    end = min(end, float(speed_log.time[-1]))
    # Distance along the log on a fine uniform grid (trapezoid over the linearly interpolated
    # speed); stops stay exactly flat.
    grid = np.arange(start, end + 1e-9, 0.1)
    v = np.interp(grid, speed_log.time, speed_log.speed)
    v[v < 0.05] = 0.0
    dist = np.r_[0.0, np.cumsum((v[1:] + v[:-1]) * 0.05)]
    total = dist[-1]
    if total <= 0:
        raise DataError(
            f"{speed_log.source}: the train does not move between {start:g} and {end:g} s"
        )
    duration = end - start
    scale = config.time_scale if config.time_scale > 0 else config.speed * duration / length
    n = math.floor(duration / scale * fps + 1e-9) + 1
    tau = start + np.arange(n) / fps * scale
    pos = length * np.interp(tau, grid, dist) / total
    speeds = np.interp(tau, grid, v) * (length / total) * scale
    return pos, speeds


def parse_profile_spec(spec: str, base: ProfileConfig | None = None) -> ProfileConfig:
    """Parse a command-line profile: ``constant[:SPEED]``, ``varying[:SPEED]``,
    ``stops[:SPEED]`` or ``nordland:SEASON|PATH[:START_S[:DURATION_S]]``.

    Raises:
        ConfigError: an unknown kind or a bad number.
    """
    import dataclasses

    base = base or ProfileConfig()
    kind, _, rest = spec.strip().partition(":")
    if kind not in PROFILE_KINDS:
        raise ConfigError(f"unknown profile {kind!r} (valid: {', '.join(PROFILE_KINDS)})")
    parts = [p for p in rest.split(":")] if rest else []

    def number(text: str, what: str) -> float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"profile {spec!r}: {what} {text!r} is not a number") from None

    changes: dict[str, object] = {"kind": kind}
    if kind == "nordland":
        if parts:
            changes["log"] = parts[0]
        if len(parts) > 1 and parts[1]:
            changes["start_s"] = number(parts[1], "start")
        if len(parts) > 2 and parts[2]:
            changes["duration_s"] = number(parts[2], "duration")
        if len(parts) > 3:
            raise ConfigError(f"profile {spec!r}: expected nordland:SEASON[:START_S[:DURATION_S]]")
    elif parts:
        if len(parts) > 1:
            raise ConfigError(f"profile {spec!r}: expected {kind}[:SPEED]")
        changes["speed"] = number(parts[0], "speed")
    try:
        return dataclasses.replace(base, **changes)  # type: ignore[arg-type]
    except ValueError as exc:
        raise ConfigError(f"profile {spec!r}: {exc}") from None
