"""The exact integer area sampling FMPR's speed relies on (``describe/lowres.py``).

``region_descriptors`` computes box sums exactly in ``int32`` (rational box edges, integer
weights, modular arithmetic); it must give the same bytes as the float64 bilinear reads it
replaced, for every region shape, shift set and frame, and fall back to them where ``int32``
could overflow.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import tubeloc.describe.lowres as lowres
from tubeloc.describe import DESCRIPTORS
from tubeloc.route.fmpr.motion import MOTION_REGION


def scene(rng: np.random.Generator, h: int = 480, w: int = 640) -> np.ndarray:
    noise = rng.integers(0, 256, (h, w)).astype(np.float32)
    smooth = cv2.GaussianBlur(noise, (0, 0), 2) + 0.5 * cv2.GaussianBlur(noise, (0, 0), 9)
    return cv2.normalize(smooth, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


REGIONS = [
    lowres.RegionSpec.whole_frame(),  # 630 x 470 -> 64 x 48: fractional edges both ways
    MOTION_REGION,  # 256 x 64 -> 64 x 16: whole-pixel edges
    lowres.RegionSpec(13, 7, 101, 333, 16, 40),  # odd sizes, gcd 1 edges
]


@pytest.mark.parametrize("region", REGIONS, ids=["whole", "motion", "odd"])
@pytest.mark.parametrize(
    "shifts",
    [lowres.shift_grid(5, 5), lowres.shift_grid(4, 2), np.array([[3, -2], [0, 0], [-5, 5]])],
    ids=["grid9", "grid25", "list"],
)
def test_integer_path_gives_the_float_path_bytes(rng, region, shifts) -> None:
    for frame in (scene(rng), rng.integers(0, 256, (480, 640), dtype=np.uint8)):
        fast = lowres.region_descriptors(frame, region, shifts)
        slow = lowres._float_descriptors(frame, region, shifts)
        assert fast.dtype == np.uint8 and fast.shape == slow.shape
        assert np.array_equal(fast, slow)


def test_flat_and_saturated_frames(rng) -> None:
    region = lowres.RegionSpec.whole_frame()
    for value in (0, 255):
        frame = np.full((480, 640), value, np.uint8)
        out = lowres.region_descriptors(frame, region, lowres.shift_grid(5, 5))
        assert not out.any()  # flat patches become 0
    frame = scene(rng)
    frame[:, ::2] = 255  # large integral values, strong contrast
    a = lowres.region_descriptors(frame, region, lowres.shift_grid(5, 5))
    assert np.array_equal(a, lowres._float_descriptors(frame, region, lowres.shift_grid(5, 5)))


def test_fallback_when_int32_could_overflow(rng, monkeypatch) -> None:
    region = lowres.RegionSpec.whole_frame()
    assert lowres._integer_sampler((480, 640), region, (0,), (0,)) is not None
    monkeypatch.setattr(lowres, "_INT32_LIMIT", 1000)  # as if the frame were huge
    lowres._integer_sampler.cache_clear()
    try:
        assert lowres._integer_sampler((480, 640), region, (0,), (0,)) is None
        frame = scene(rng)
        out = lowres.region_descriptors(frame, region, lowres.shift_grid(5, 5))
        assert np.array_equal(
            out, lowres._float_descriptors(frame, region, lowres.shift_grid(5, 5))
        )
    finally:
        lowres._integer_sampler.cache_clear()


def test_descriptor_zero_shift_row_equals_describe(rng) -> None:
    d = DESCRIPTORS.create("lowres")
    frame = scene(rng)
    assert np.array_equal(d.describe_query(frame)[4], d.describe(frame))
