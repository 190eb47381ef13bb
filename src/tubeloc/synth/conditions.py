"""Conditions of a traversal: time of day, season, weather, and the camera's sensor.

A :class:`ConditionConfig` becomes two things:

* a :class:`Lighting` that the renderer needs because lighting depends on geometry and depth
  (sun direction and shadows, sky panorama, ambient light, headlight cone with inverse-square
  fall-off, street lamps, lit windows, haze, snow and leaves on the ground, tree crowns);
* a :class:`Sensor` that develops the rendered linear radiance into an 8-bit frame (optical blur,
  exposure and white balance, vignetting, saturation, signal-dependent noise, tone curve and
  display gamma), applied after rendering.

Values are in linear radiance units where a white wall lit by the day sky reads about 0.5.
Defaults were chosen by eye against the look of real day/dusk/night street footage (no published
values exist for a synthetic street).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from tubeloc.synth.world import pack_rgba

TIMES = ("day", "dusk", "night")
SEASONS = ("summer", "spring", "autumn", "winter")
# The sky panorama (made here, sampled by the renderer): rows span the view slope
# 0..SKY_MAX_SLOPE (horizon to about 50 degrees up), columns 360 degrees of azimuth.
SKY_ROWS, SKY_COLS = 128, 1024
SKY_MAX_SLOPE = 1.2


@dataclass(frozen=True)
class ConditionConfig:
    """Appearance of one traversal (see the module docstring)."""

    time: Literal["day", "dusk", "night"] = "day"  # sets sun, sky, lamps, headlights, exposure
    season: Literal["summer", "spring", "autumn", "winter"] = "summer"  # foliage, snow, tint
    sun_azimuth_deg: float = 60.0  # sun bearing from the driving direction, clockwise (+x side)
    sun_elevation_deg: float | None = None  # None = by time of day: 38 (day), 5 (dusk)
    overcast: float = 0.0  # 0 clear (hard shadows) .. 1 overcast (no direct sun, grey sky)
    cloud_cover: float = 0.35  # clouds drawn in the sky (appearance only)
    exposure: float = 1.0  # multiplies the automatic exposure of the time of day
    gamma: float = 1.0  # extra display gamma: output = sqrt(tone) ** (1 / gamma)
    noise: float = 0.01  # sensor noise std at mid-grey (linear units); night adds more
    blur: float = 0.0  # Gaussian blur sigma in pixels at 640 px width (scaled with the width)
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # white-balance gains R, G, B
    saturation: float = 1.0  # colour saturation (1 = as rendered)
    vignetting: float = 0.25  # brightness lost in the image corners
    headlights: float | None = None  # headlight strength; None = on at dusk and night
    street_lamps: float | None = None  # lamp strength; None = on at dusk and night
    lit_windows: float | None = None  # fraction of lit windows; None = 0.2 dusk, 0.35 night
    haze_distance: float = 350.0  # metres over which haze veils distant objects (0 = none)

    def __post_init__(self) -> None:
        if self.time not in TIMES:
            raise ValueError(f"time must be one of {', '.join(TIMES)}, got {self.time!r}")
        if self.season not in SEASONS:
            raise ValueError(f"season must be one of {', '.join(SEASONS)}, got {self.season!r}")
        for name in ("overcast", "cloud_cover", "vignetting"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in 0..1, got {getattr(self, name)}")
        for name in ("exposure", "gamma", "saturation"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("noise", "blur", "haze_distance"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if len(self.tint) != 3 or min(self.tint) <= 0:
            raise ValueError(f"tint must be three gains > 0, got {self.tint}")

    def describe(self) -> str:
        """Short free text for the manifest's ``condition``."""
        parts: list[str] = [self.time]
        if self.season != "summer":
            parts.append(self.season)
        if self.overcast >= 0.5:
            parts.append("overcast")
        return " ".join(parts)


@dataclass
class Lighting:
    """What the renderer needs from the condition (built by :func:`make_lighting`)."""

    sun_dir: np.ndarray  # (3,) unit vector towards the sun (x, height, z)
    sun_strength: float  # direct-sun irradiance on a surface facing the sun
    direct_colour: np.ndarray  # (3,) colour of direct light (sun, headlights), max 1
    shadows: bool
    ambient: np.ndarray  # (3,) sky-light irradiance on a horizontal surface
    headlight: float  # headlight intensity (irradiance x m^2 on the beam axis)
    lamps: float
    lamp_colour: tuple[float, float, float]
    glow_gain: float  # radiance of self-lit albedo (sky, lamp heads) relative to its albedo
    night_lights: float  # 0..1: lamp heads, vehicle lights and billboards glow
    window_fraction: float
    window_seed: int
    window_colour: tuple[float, float, float]
    haze_distance: float
    haze_colour: tuple[float, float, float]
    snow: float
    leaves: float
    crowns: bool
    leaf_tint: np.ndarray
    sky: np.ndarray | None  # (SKY_ROWS, SKY_COLS) uint32 packed RGBA panorama
    exposure: float  # automatic exposure of the time of day
    noise_gain: float  # extra sensor noise of the time of day (high gain at night)


def make_lighting(config: ConditionConfig, seed: int) -> Lighting:
    """Build the :class:`Lighting` of ``config`` (the sky's clouds and lit windows vary with
    ``seed``, so two traversals under the same condition still differ)."""
    rng = np.random.default_rng([seed, 0xC0DE])
    time = config.time
    elevation = config.sun_elevation_deg
    if elevation is None:
        elevation = {"day": 38.0, "dusk": 5.0, "night": -20.0}[time]
    el, az = math.radians(elevation), math.radians(config.sun_azimuth_deg)
    sun_dir = np.array(
        [math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)], np.float32
    )
    clear = 1.0 - config.overcast
    if time == "day":
        sun = np.array([1.0, 0.96, 0.88], np.float32) * 2.0 * clear
        ambient = np.array([0.50, 0.56, 0.68], np.float32) * (1.0 + 0.5 * config.overcast)
        exposure, noise_gain, night = 0.9, 1.0, 0.0
        head, lamps, windows = 0.0, 0.0, 0.0
    elif time == "dusk":
        sun = np.array([1.0, 0.55, 0.28], np.float32) * 0.7 * clear
        ambient = np.array([0.22, 0.2, 0.28], np.float32) * (1.0 + 0.3 * config.overcast)
        exposure, noise_gain, night = 1.3, 1.5, 0.6
        head, lamps, windows = 0.5, 0.5, 0.2
    else:
        sun = np.zeros(3, np.float32)
        ambient = np.array([0.035, 0.037, 0.05], np.float32)  # city sky glow
        exposure, noise_gain, night = 1.0, 1.5, 1.0
        head, lamps, windows = 1.0, 1.0, 0.2
    if config.headlights is not None:
        head = config.headlights
    if config.street_lamps is not None:
        lamps = config.street_lamps
    if config.lit_windows is not None:
        windows = config.lit_windows
    season = config.season
    leaf_tint = {
        "summer": (1.0, 1.0, 1.0),
        "spring": (1.3, 1.3, 0.85),
        "autumn": (3.2, 1.7, 0.55),
        "winter": (1.0, 1.0, 1.0),
    }[season]
    haze_colour = _haze(time, config.overcast)
    return Lighting(
        sun_dir=sun_dir,
        sun_strength=float(sun.max()),
        direct_colour=(sun / sun.max())
        if sun.max() > 0
        else np.array([1.0, 0.97, 0.9], np.float32),
        shadows=bool(clear > 0.3 and elevation > 0),
        ambient=ambient,
        headlight=1500.0 * head,  # road irradiance ~0.5 at 3 m, ~0.25 at 10 m, ~0.1 at 30 m
        lamps=40.0 * lamps,  # ~1 irradiance under a lamp
        lamp_colour=(1.0, 0.72, 0.42),
        glow_gain=1.0,
        night_lights=night,
        window_fraction=float(windows),
        window_seed=int(rng.integers(0, 1 << 16)),
        window_colour=(0.55, 0.42, 0.25),
        haze_distance=float(config.haze_distance),
        haze_colour=haze_colour,
        snow=0.7 if season == "winter" else 0.0,
        leaves=0.6 if season == "autumn" else 0.0,
        crowns=season != "winter",
        leaf_tint=np.array(leaf_tint, np.float32),
        sky=pack_rgba(_sky(config, rng)),
        exposure=exposure,
        noise_gain=noise_gain,
    )


def _haze(time: str, overcast: float) -> tuple[float, float, float]:
    if time == "day":
        return (0.55 + 0.2 * overcast, 0.6 + 0.18 * overcast, 0.7 + 0.1 * overcast)
    if time == "dusk":
        return (0.3, 0.22, 0.22)
    return (0.015, 0.013, 0.015)


def _sky(config: ConditionConfig, rng: np.random.Generator) -> np.ndarray:
    """Sky panorama ``(SKY_ROWS, SKY_COLS, 3)`` float in 0..1 (albedo of a self-lit surface)."""
    import cv2

    slope = (np.arange(SKY_ROWS, dtype=np.float32) + 0.5) / SKY_ROWS * SKY_MAX_SLOPE
    el = np.arctan(slope)[:, None] / (math.pi / 2)  # 0 at the horizon .. 1 at the zenith
    if config.time == "day":
        horizon, zenith = np.array([0.75, 0.8, 0.88]), np.array([0.3, 0.45, 0.8])
    elif config.time == "dusk":
        horizon, zenith = np.array([0.95, 0.5, 0.25]), np.array([0.12, 0.12, 0.3])
    else:
        horizon, zenith = np.array([0.05, 0.035, 0.03]), np.array([0.004, 0.005, 0.01])
    grey = np.array([0.72, 0.73, 0.75]) if config.time == "day" else horizon * 0.6 + zenith * 0.4
    horizon = horizon * (1 - config.overcast) + grey * config.overcast
    zenith = zenith * (1 - config.overcast) + grey * 0.9 * config.overcast
    w = np.sqrt(el)[..., None]
    sky = (horizon * (1 - w) + zenith * w).astype(np.float32)
    sky = np.broadcast_to(sky, (SKY_ROWS, SKY_COLS, 3)).copy()
    # Clouds: a few octaves of smooth noise, thresholded by the cover.
    cover = config.cloud_cover * (1 - config.overcast)
    if cover > 0:
        noise = np.zeros((SKY_ROWS, SKY_COLS), np.float32)
        for octave, amp in ((4, 0.5), (8, 0.25), (16, 0.15), (32, 0.1)):
            small = rng.random((octave, octave * 8)).astype(np.float32)
            noise += amp * cv2.resize(small, (SKY_COLS, SKY_ROWS), interpolation=cv2.INTER_CUBIC)
        dens = np.clip((noise - (1.0 - cover) * 0.9) * 3.0, 0, 1)[..., None]
        cloud = np.array([0.92, 0.92, 0.93]) if config.time == "day" else horizon * 0.7
        sky = sky * (1 - dens) + cloud.astype(np.float32) * dens
    return np.clip(sky, 0, 1)


class Sensor:
    """Develops linear radiance into 8-bit BGR frames (see the module docstring).

    Args:
        width, height: frame size.
        config: the condition (exposure, noise, blur, tint, saturation, vignetting, gamma).
        lighting: its lighting (automatic exposure and noise gain of the time of day).
        seed: seeds the noise; frame ``i`` uses its own slice of a precomputed noise bank.
    """

    def __init__(
        self, width: int, height: int, config: ConditionConfig, lighting: Lighting, seed: int
    ) -> None:
        self.width, self.height, self.config = width, height, config
        rng = np.random.default_rng([seed, 0x5E50])
        self._pad = 24
        self._bank = rng.standard_normal((3, height + self._pad, width + self._pad), np.float32)
        self._seed = seed
        a = (np.arange(width) + 0.5 - width / 2) / (width / 2)
        b = (np.arange(height) + 0.5 - height / 2) / (width / 2)
        r2 = (a[None, :] ** 2 + b[:, None] ** 2) / (1 + (height / width) ** 2)
        vig = (1.0 - config.vignetting * r2).astype(np.float32)
        season_tint = {
            "summer": (1.0, 1.0, 1.0),
            "spring": (1.0, 1.02, 0.98),
            "autumn": (1.06, 1.0, 0.9),
            "winter": (0.94, 0.98, 1.06),
        }[config.season]
        gains = (
            np.asarray(config.tint, np.float32)
            * np.asarray(season_tint, np.float32)
            * np.float32(lighting.exposure * config.exposure)
        )
        self._gain = (vig[None, :, :] * gains[:, None, None]).astype(np.float32)
        self._saturation = config.saturation * (0.8 if config.season == "winter" else 1.0)
        self._noise = config.noise * lighting.noise_gain
        self._gamma = config.gamma
        self._blur = config.blur * width / 640.0

    def develop(self, rgb: np.ndarray, frame: int) -> np.ndarray:
        """``(3, h, w) float32`` linear radiance → ``(h, w, 3) uint8`` BGR (OpenCV order).

        The tone curve is ``1 - exp(-x)`` (soft highlights, as a camera's), the display curve a
        square root (gamma 2, close to sRGB) raised to ``1 / gamma``.
        """
        import cv2

        if rgb.shape != (3, self.height, self.width):
            raise ValueError(
                f"expected radiance of shape (3, {self.height}, {self.width}), got {rgb.shape}"
            )
        p = rgb * self._gain
        if self._blur > 0:
            for ch in range(3):
                cv2.GaussianBlur(p[ch], (0, 0), self._blur, dst=p[ch])
        if self._saturation != 1.0:
            lum = (p[0] + p[1] + p[2]) * np.float32(1 / 3)
            p -= lum
            p *= np.float32(self._saturation)
            p += lum
        np.maximum(p, 0.0, out=p)
        if self._noise > 0:
            h = (frame * 2654435761 + self._seed * 97) & 0xFFFFFFFF
            dy, dx = h % self._pad, (h // self._pad) % self._pad
            std = p + np.float32(0.004)  # shot noise grows with the signal; read-noise floor
            np.sqrt(std, out=std)
            std *= self._bank[:, dy : dy + self.height, dx : dx + self.width]
            std *= np.float32(self._noise / math.sqrt(0.2))
            p += std
        np.negative(p, out=p)
        np.exp(p, out=p)
        np.subtract(1.0, p, out=p)
        np.maximum(p, 0.0, out=p)
        np.sqrt(p, out=p)
        if self._gamma != 1.0:
            np.power(p, np.float32(1.0 / self._gamma), out=p)
        return cv2.merge([cv2.convertScaleAbs(p[ch], alpha=255.0) for ch in (2, 1, 0)])
