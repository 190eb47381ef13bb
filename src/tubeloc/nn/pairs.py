"""Self-supervised training pairs (``deep.md`` §2): perspective warp, gamma, cross-condition.

A pair is ``(input image, target image)``: the network sees the input and must predict the HOG of
the target (:mod:`tubeloc.nn.hog_target`). Both come out at the network size 160 × 120.

* *Perspective warp* (CALC): the four corners of the source image move inwards, each by a random
  amount in ``[0, max_shift · side]`` along both axes (``max_shift`` = 1/4: "corners inside the
  outer quarter of each side"), and the quadrilateral they enclose is mapped onto the whole output
  rectangle. Every output pixel therefore samples the inside of the source: a zoom-in only, no
  invented border.
* *Random gamma* (eq. 3.26): ``I_c = 255 · (I / 255)^γ``, ``γ ~ U[0.1, 2.5]``.
* *Cross-condition partner*: when the place was recorded several times (same index of
  time-synchronized traversals, or the same reference frame of a synthetic route), the target is
  drawn uniformly among the recordings of that place, the image itself included.
* One of the two images, chosen at random, gets the warp, the gamma or both (uniform choice among
  the transforms allowed by the mode); ``mode = "warp"`` is CALC's original recipe (target = the
  image itself, warp only).

Everything draws from a ``numpy.random.Generator``: the same seed gives the same pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

__all__ = [
    "PairConfig",
    "PairSampler",
    "apply_gamma",
    "make_pair",
    "random_gamma",
    "random_quad",
    "warp_quad",
]

AugmentMode = Literal["full", "warp"]
OUTPUT_SIZE = (160, 120)  # (width, height) of both images of a pair: the network input


@dataclass(frozen=True)
class PairConfig:
    """How training pairs are made (``deep.md`` §2)."""

    # "full": the source's pairs (partner, warp and/or gamma, §2); "warp": CALC's image + warp.
    mode: AugmentMode = "full"
    # largest inward corner move as a fraction of the side; source (CALC): the outer quarter.
    max_shift: float = 0.25
    # gamma range of eq. 3.26; source: [0.1, 2.5].
    gamma_range: tuple[float, float] = (0.1, 2.5)
    # (width, height) of the pair images; source: 160x120 (deep.md §1).
    output_size: tuple[int, int] = OUTPUT_SIZE

    def __post_init__(self) -> None:
        if self.mode not in ("full", "warp"):
            raise ValueError(f"pair mode must be 'full' or 'warp', got {self.mode!r}")
        if not 0.0 <= self.max_shift < 0.5:
            raise ValueError(f"max_shift must be in [0, 0.5), got {self.max_shift}")
        lo, hi = self.gamma_range
        if not 0 < lo <= hi:
            raise ValueError(f"gamma_range must be 0 < low <= high, got {self.gamma_range}")

    @property
    def transforms(self) -> tuple[str, ...]:
        """The transforms one image of a pair may get (chosen uniformly)."""
        return ("warp", "gamma", "both") if self.mode == "full" else ("warp",)


def random_quad(
    width: int, height: int, rng: np.random.Generator, max_shift: float = 0.25
) -> np.ndarray:
    """Four source corners moved inwards (zoom-in only) → ``(4, 2) float32`` ``(x, y)``.

    Order: top-left, top-right, bottom-right, bottom-left. Each corner moves by
    ``U[0, max_shift · width]`` horizontally and ``U[0, max_shift · height]`` vertically, towards
    the inside, so the quadrilateral lies inside the image.
    """
    dx = rng.uniform(0.0, max_shift * (width - 1), 4)
    dy = rng.uniform(0.0, max_shift * (height - 1), 4)
    x0, y0, x1, y1 = 0.0, 0.0, width - 1.0, height - 1.0
    quad = np.array(
        [
            [x0 + dx[0], y0 + dy[0]],
            [x1 - dx[1], y0 + dy[1]],
            [x1 - dx[2], y1 - dy[2]],
            [x0 + dx[3], y1 - dy[3]],
        ],
        np.float32,
    )
    return quad


def warp_quad(image: np.ndarray, quad: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Map the source quadrilateral ``quad`` onto the whole ``size = (w, h)`` output.

    Args:
        image: ``(h, w) uint8``.
        quad: ``(4, 2)`` corners (see :func:`random_quad`).
        size: output ``(width, height)``.

    Returns:
        ``(size[1], size[0]) uint8``; ``BORDER_REPLICATE`` only guards rounding at the very edge.
    """
    w, h = size
    target = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float32)
    homography = cv2.getPerspectiveTransform(quad.astype(np.float32), target)
    # A source much larger than the output is a shrink: area-average it first so the warp does
    # not alias (INTER_LINEAR reads only 4 source pixels per output pixel).
    scale = min(image.shape[1] / w, image.shape[0] / h)
    if scale >= 2.0:
        factor = int(scale)
        big_w, big_h = image.shape[1], image.shape[0]
        small_w, small_h = big_w // factor, big_h // factor
        image = cv2.resize(image, (small_w, small_h), interpolation=cv2.INTER_AREA)
        sx, sy = big_w / small_w, big_h / small_h
        # pixel centres: original x = (x_small + 0.5) · sx − 0.5
        to_big = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
        homography = homography @ to_big
    return cv2.warpPerspective(
        image, homography, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def random_gamma(rng: np.random.Generator, gamma_range: tuple[float, float] = (0.1, 2.5)) -> float:
    """``γ ~ U[low, high]`` (eq. 3.26)."""
    return float(rng.uniform(gamma_range[0], gamma_range[1]))


def apply_gamma(image: np.ndarray, gamma: float) -> np.ndarray:
    """``I_c = 255 · (I / 255)^γ`` (eq. 3.26), rounded, through a 256-entry table; ``uint8``."""
    if gamma <= 0:
        raise ValueError(f"gamma must be > 0, got {gamma}")
    table = np.rint(255.0 * (np.arange(256) / 255.0) ** gamma).astype(np.uint8)
    return cv2.LUT(image, table)


def _resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if image.shape[1] == size[0] and image.shape[0] == size[1]:
        return image
    shrink = image.shape[1] > size[0]
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _transform(
    image: np.ndarray, what: str, config: PairConfig, rng: np.random.Generator
) -> np.ndarray:
    if what in ("warp", "both"):
        quad = random_quad(image.shape[1], image.shape[0], rng, config.max_shift)
        out = warp_quad(image, quad, config.output_size)
    else:
        out = _resize(image, config.output_size)
    if what in ("gamma", "both"):
        out = apply_gamma(out, random_gamma(rng, config.gamma_range))
    return out


def make_pair(
    image: np.ndarray,
    partner: np.ndarray,
    config: PairConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, str, int]:
    """One training pair from an image and its (already drawn) partner (``deep.md`` §2, step 3).

    Args:
        image: ``(h, w) uint8`` the network input before transforms.
        partner: ``(h', w') uint8`` whose HOG is the target (``image`` itself in ``"warp"`` mode).
        config: the pair settings.
        rng: randomness (which image, which transform, the warp and the gamma).

    Returns:
        ``(input, target, transform, which)``: both ``(120, 160) uint8`` at the output size;
        the transform applied and to which image (0 = input, 1 = target).
    """
    which = int(rng.integers(2))
    names = config.transforms
    what = names[int(rng.integers(len(names)))]
    if which == 0:
        first = _transform(image, what, config, rng)
        second = _resize(partner, config.output_size)
    else:
        first = _resize(image, config.output_size)
        second = _transform(partner, what, config, rng)
    return first, second, what, which


class PairSampler:
    """Draws pairs from groups of images of the same place.

    Args:
        images: list of ``(h, w) uint8`` images (any sizes).
        groups: for every image, the indices of all images of the same place (itself included);
            ``None`` = every image is its own place.
        config: the pair settings.
    """

    def __init__(
        self,
        images: list[np.ndarray],
        groups: list[np.ndarray] | None,
        config: PairConfig,
    ) -> None:
        self.images = images
        self.groups = groups
        self.config = config

    def partner_index(self, index: int, rng: np.random.Generator) -> int:
        """A random recording of the same place, the image itself included (§2, step 1)."""
        if self.config.mode == "warp" or self.groups is None:
            return index
        members = self.groups[index]
        return int(members[int(rng.integers(len(members)))])

    def pair(self, index: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The pair of image ``index``: ``(input, target)``, both ``(120, 160) uint8``."""
        partner = self.partner_index(index, rng)
        first, second, _, _ = make_pair(self.images[index], self.images[partner], self.config, rng)
        return first, second

    def batch(self, indices: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Pairs of many images → ``(inputs, targets)``, each ``(n, 120, 160) uint8``."""
        w, h = self.config.output_size
        inputs = np.empty((len(indices), h, w), np.uint8)
        targets = np.empty((len(indices), h, w), np.uint8)
        for k, i in enumerate(indices):
            inputs[k], targets[k] = self.pair(int(i), rng)
        return inputs, targets
