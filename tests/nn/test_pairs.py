"""Training pairs (deep.md §2): seeded, zoom-in-only warps, gamma range, cross-condition."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.nn.pairs import (
    PairConfig,
    PairSampler,
    apply_gamma,
    make_pair,
    random_gamma,
    random_quad,
    warp_quad,
)


def _image(rng: np.random.Generator, w: int = 320, h: int = 240) -> np.ndarray:
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w), dtype=np.uint8), (5, 5), 1.5)


def test_same_seed_same_pairs(rng: np.random.Generator) -> None:
    images = [_image(rng) for _ in range(4)]
    groups = [np.array([0, 1]), np.array([0, 1]), np.array([2]), np.array([3])]
    sampler = PairSampler(images, groups, PairConfig())
    a = sampler.batch(np.arange(4), np.random.default_rng(5))
    b = sampler.batch(np.arange(4), np.random.default_rng(5))
    c = sampler.batch(np.arange(4), np.random.default_rng(6))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[0].shape == (4, 120, 160) and a[0].dtype == np.uint8
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("size", [(320, 240), (960, 540)])
def test_warp_is_zoom_in_only(size: tuple[int, int]) -> None:
    """Every output pixel maps inside the source: corners inside the outer quarter, inwards."""
    w, h = size
    for seed in range(50):
        quad = random_quad(w, h, np.random.default_rng(seed), 0.25)
        x, y = quad[:, 0], quad[:, 1]
        assert x.min() >= 0 and y.min() >= 0 and x.max() <= w - 1 and y.max() <= h - 1
        assert x[0] <= 0.25 * w and x[3] <= 0.25 * w and x[1] >= 0.75 * (w - 1)
        assert y[0] <= 0.25 * h and y[1] <= 0.25 * h and y[2] >= 0.75 * (h - 1)
    # an image framed by a black border: a warp whose corners stay off that border never shows
    # it (the margin covers the interpolation footprint, incl. the area pre-shrink of big images)
    image = np.full((h, w), 200, np.uint8)
    image[:2] = image[-2:] = 0
    image[:, :2] = image[:, -2:] = 0
    margin = 4 * max(1, int(min(w / 160, h / 120)))
    for seed in range(20):
        rng = np.random.default_rng(seed)
        quad = random_quad(w, h, rng, 0.25)
        quad = np.clip(quad, margin, [w - 1 - margin, h - 1 - margin]).astype(np.float32)
        out = warp_quad(image, quad, (160, 120))
        assert out.shape == (120, 160)
        assert out.min() == 200


def test_warp_maps_quad_onto_output() -> None:
    rng = np.random.default_rng(1)
    image = np.zeros((240, 320), np.uint8)
    quad = random_quad(320, 240, rng)
    corner = tuple(np.rint(quad[0]).astype(int))
    cv2.circle(image, corner, 3, 255, -1)
    out = warp_quad(image, quad, (160, 120))
    assert out[:3, :3].max() > 100  # the source's top-left corner lands at the output's


def test_gamma_range_and_formula(rng: np.random.Generator) -> None:
    values = [random_gamma(rng) for _ in range(2000)]
    assert min(values) >= 0.1 and max(values) <= 2.5
    assert min(values) < 0.2 and max(values) > 2.4  # the whole range is used
    image = np.arange(256, dtype=np.uint8).reshape(16, 16)
    np.testing.assert_array_equal(apply_gamma(image, 1.0), image)
    want = np.rint(255 * (image / 255.0) ** 0.5).astype(np.uint8)
    np.testing.assert_array_equal(apply_gamma(image, 0.5), want)
    with pytest.raises(ValueError, match="gamma must be > 0"):
        apply_gamma(image, 0.0)


def test_cross_condition_partner_is_the_same_place(rng: np.random.Generator) -> None:
    images = [_image(rng, 64, 48) for _ in range(6)]
    groups = [np.array([0, 2, 4]), np.array([1]), np.array([0, 2, 4]), np.array([3])]
    groups += [np.array([0, 2, 4]), np.array([5])]
    full = PairSampler(images, groups, PairConfig("full"))
    seen = {full.partner_index(0, rng) for _ in range(200)}
    assert seen == {0, 2, 4}  # itself included
    assert {full.partner_index(1, rng) for _ in range(20)} == {1}
    warp = PairSampler(images, groups, PairConfig("warp"))
    assert {warp.partner_index(0, rng) for _ in range(50)} == {0}


def test_transform_choice_covers_both_images_and_all_transforms(rng: np.random.Generator) -> None:
    image = _image(rng)
    seen = set()
    for _ in range(200):
        _, _, what, which = make_pair(image, image, PairConfig("full"), rng)
        seen.add((what, which))
    assert seen == {(w, k) for w in ("warp", "gamma", "both") for k in (0, 1)}
    warp_only = {make_pair(image, image, PairConfig("warp"), rng)[2] for _ in range(30)}
    assert warp_only == {"warp"}


def test_bad_pair_config() -> None:
    with pytest.raises(ValueError, match="mode"):
        PairConfig("rotate")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_shift"):
        PairConfig(max_shift=0.6)
