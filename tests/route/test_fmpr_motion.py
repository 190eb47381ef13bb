"""FMPR offline motion types (fmpr.md §2): d_i, thresholds, stop offset, tunnels."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from tubeloc.describe.lowres import region_descriptors
from tubeloc.route.fmpr.motion import (
    MOTION_REGION,
    MotionMeter,
    extend_stops,
    label_motion,
    motion_region_descriptor,
    motion_step,
    motion_thresholds,
)


def _texture(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    noise = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 2.0)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    return (255 * noise).astype(np.uint8)


def test_thresholds_are_fractions_of_a_quantile() -> None:
    d = np.array([np.nan, 10.0, 20.0, 30.0, 40.0, 50.0])
    # median of the finite values: 30
    assert motion_thresholds(d, 0.2, 0.5) == pytest.approx((6.0, 15.0))
    # 0.75 quantile: 40
    assert motion_thresholds(d, 0.2, 0.5, quantile=0.75) == pytest.approx((8.0, 20.0))
    # floor, overrides, a dead-slow override below T_stop is raised to it
    assert motion_thresholds(np.zeros(5), 0.3, 0.6, floor=0.5) == (0.5, 0.5)
    assert motion_thresholds(d, 0.2, 0.5, t_stop=3.0) == pytest.approx((3.0, 15.0))
    assert motion_thresholds(d, 0.2, 0.5, t_stop=20.0, t_dead_slow=1.0) == (20.0, 20.0)
    assert motion_thresholds(np.array([np.nan]), 0.2, 0.5) == (0.0, 0.0)
    with pytest.raises(ValueError, match="stop_fraction"):
        motion_thresholds(d, 0.6, 0.5)
    with pytest.raises(ValueError, match="quantile"):
        motion_thresholds(d, 0.2, 0.5, quantile=2.0)


def test_label_motion_on_a_known_sequence() -> None:
    # moving (d 40), a stop (d 1), dead-slow crawl (d 15), moving again; median d = 40.
    d = np.array([np.nan] + [40.0] * 10 + [1.0] * 5 + [15.0] * 4 + [40.0] * 10)
    lab = label_motion(
        d, np.full(d.shape, 120.0), window=1, stop_fraction=0.3, dead_slow_fraction=0.5
    )
    assert (lab.t_stop, lab.t_dead_slow) == pytest.approx((12.0, 20.0))
    expected = ["normal"] * 11 + ["stop"] * 5 + ["dead_slow"] * 4 + ["normal"] * 10
    assert lab.motion == expected
    # a centred window of 3 spreads the edges by one frame and smooths single outliers
    d2 = d.copy()
    d2[5] = 1.0  # one frame that looks static while moving
    lab3 = label_motion(
        d2, np.full(d.shape, 120.0), window=3, stop_fraction=0.3, dead_slow_fraction=0.5
    )
    assert lab3.motion[5] == "normal"
    assert lab3.motion[12:15] == ["stop"] * 3
    assert lab3.d_tube[5] == pytest.approx(27.0)


def test_the_first_frame_takes_the_next_defined_value() -> None:
    d = np.array([np.nan, 1.0, 1.0, 40.0, 40.0, 40.0])
    lab = label_motion(d, np.full(6, 120.0), window=1, stop_fraction=0.3, dead_slow_fraction=0.5)
    assert lab.motion[:3] == ["stop"] * 3 and lab.d_tube[0] == 1.0
    lab = label_motion(np.full(3, np.nan), np.full(3, 120.0), window=1, stop_fraction=0.3,
                       dead_slow_fraction=0.5)  # fmt: skip
    assert lab.motion == ["normal"] * 3  # nothing known: nothing dropped


def test_tunnel_frames_by_mean_intensity() -> None:
    d = np.array([np.nan] + [40.0] * 9)
    mean = np.array([120.0] * 4 + [5.0, 9.0] + [120.0] * 4)
    lab = label_motion(d, mean, window=1, stop_fraction=0.3, dead_slow_fraction=0.5, t_tunnel=10.0)
    assert lab.motion == ["normal"] * 4 + ["tunnel"] * 2 + ["normal"] * 4
    off = label_motion(d, mean, window=1, stop_fraction=0.3, dead_slow_fraction=0.5)
    assert off.t_tunnel is None and "tunnel" not in off.motion


def test_tunnel_frames_do_not_shift_the_thresholds() -> None:
    # A long dark stretch with tiny d (no features) must not pull the quantile down.
    d = np.array([np.nan] + [40.0] * 5 + [2.0] * 20 + [40.0] * 5)
    mean = np.array([120.0] * 6 + [3.0] * 20 + [120.0] * 5)
    lab = label_motion(d, mean, window=1, stop_fraction=0.3, dead_slow_fraction=0.5, t_tunnel=10)
    assert lab.t_stop == pytest.approx(12.0)


def test_stop_offset_extends_every_stop() -> None:
    m = ["normal", "stop", "stop", "normal", "normal", "dead_slow", "stop", "tunnel", "normal"]
    assert extend_stops(m, 0) == m
    assert extend_stops(m, 2) == [
        "normal", "stop", "stop", "stop", "stop", "dead_slow", "stop", "tunnel", "stop",
    ]  # fmt: skip
    assert extend_stops(["stop", "normal"], 5) == ["stop", "stop"]
    with pytest.raises(ValueError):
        extend_stops(m, -1)


def test_motion_step_takes_the_best_shift(rng) -> None:
    frame = _texture(rng, (480, 640))
    moved = np.roll(frame, 2, axis=1)  # the camera shook by 2 px
    meter = MotionMeter(max_shift=2, shift_step=2)
    assert math.isnan(meter(frame))
    assert meter(moved) == 0.0  # the shift (0, +2) of the current frame undoes it
    fixed = MotionMeter(max_shift=0)
    fixed(frame)
    assert fixed(moved) > 5.0
    meter.reset()
    assert math.isnan(meter(frame))
    prev = region_descriptors(frame, MOTION_REGION, np.zeros((1, 2), np.int64))
    assert motion_step(prev, prev[0]) == 0.0
    assert math.isnan(motion_step(prev, None))


def test_motion_region(rng) -> None:
    frame = _texture(rng, (480, 640))
    region = MOTION_REGION
    assert (region.width, region.height, region.out_width, region.out_height) == (256, 64, 64, 16)
    assert 0 <= region.row and region.row + region.height <= 480
    assert motion_region_descriptor(frame).shape == (1, 1024)
    shifted = motion_region_descriptor(frame, max_shift=2, shift_step=1)
    assert shifted.shape == (25, 1024)
    assert np.array_equal(shifted[12], motion_region_descriptor(frame)[0])
    # a frame of another size is resized to the working size first
    assert motion_region_descriptor(cv2.resize(frame, (320, 240))).shape == (1, 1024)
