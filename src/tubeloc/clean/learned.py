"""The learned map-difference mask (``MapDiffConfig.masker = "learned"``; issue 16, §16.6).

The threshold masker (:mod:`tubeloc.clean.mapdiff`) turns the structure and intensity
differences of the aligned pair into a mask with fixed thresholds and morphology; its errors
(docs/results.md §16.2, §16.5) are parallax at depth edges, shadows that differ, the dusk sky
and uniform car bodies whose interiors do not differ. The learned masker keeps the same
alignment and the same two differences and lets a tiny U-Net (:mod:`tubeloc.nn.diffmask`,
trained on synthetic pairs of worlds that are not the benchmark's) decide from them *and* the
two images which differences are objects.

:func:`mask_features` (numpy, no torch) builds the network's input; :func:`learned_mask`
runs the network (torch, imported here lazily; a missing torch is a one-line error naming the
extra). The weights are read once per path (``weights_only``) and kept for the process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tubeloc.clean.align import local_normalize, to_gray
from tubeloc.errors import DataError

__all__ = ["N_FEATURES", "learned_mask", "load_masker_net", "mask_features", "pair_features"]

N_FEATURES = 11
_NETS: dict[str, tuple[Any, dict[str, Any]]] = {}


def _colour(image: np.ndarray) -> np.ndarray:
    x = image.astype(np.float32) / 255.0
    return np.repeat(x[..., None], 3, axis=2) if x.ndim == 2 else x[..., :3]


def mask_features(
    query: np.ndarray,
    warped: np.ndarray,
    covered: np.ndarray,
    structure: np.ndarray,
    intensity: np.ndarray,
    size: tuple[int, int],
    *,
    structure_scale: float = 0.7,
    intensity_scale: float = 0.12,
    normalize_sigma: float = 4.0,
) -> np.ndarray:
    """The network's input at ``size`` (``(width, height)``).

    Args:
        query: ``(h, w[, 3]) uint8`` query at the alignment's working resolution.
        warped: the reference warped onto it (same shape).
        covered: ``bool (h, w)`` where the reference covers the query.
        structure, intensity: ``float32 (h, w)`` differences of
            :func:`tubeloc.clean.mapdiff._differences` (before their thresholds).
        size: ``(width, height)`` of the output.
        structure_scale, intensity_scale: divide the differences (the threshold masker's
            thresholds: 1 = the threshold).

    Returns:
        ``float32 (N_FEATURES, height, width)``: query BGR, reference BGR (0 where uncovered),
        coverage, structure and intensity differences (clipped to [0, 4]), both normalized
        lumas (/ 3, clipped to [-1, 1]).
    """
    cov = covered.astype(np.float32)
    q, r = _colour(query), _colour(warped) * cov[..., None]
    nq = local_normalize(to_gray(query), normalize_sigma) / 3.0
    nr = local_normalize(to_gray(warped), normalize_sigma) / 3.0 * cov
    planes = np.concatenate(
        [
            q,
            r,
            cov[..., None],
            np.clip(structure / structure_scale, 0, 4)[..., None],
            np.clip(intensity / intensity_scale, 0, 4)[..., None],
            np.clip(nq, -1, 1)[..., None],
            np.clip(nr, -1, 1)[..., None],
        ],
        axis=2,
    ).astype(np.float32)
    if planes.shape[1::-1] != tuple(size):
        # OpenCV resizes at most 4 channels at a time on its general path
        planes = np.concatenate(
            [
                np.atleast_3d(
                    cv2.resize(planes[..., c : c + 4], tuple(size), interpolation=cv2.INTER_AREA)
                )
                for c in range(0, planes.shape[2], 4)
            ],
            axis=2,
        )
    return np.ascontiguousarray(planes.transpose(2, 0, 1), dtype=np.float32)


def load_masker_net(weights: str | Path | None) -> tuple[Any, dict[str, Any]]:
    """The network and meta of ``weights`` (``None`` / empty = the shipped model), cached.

    Raises:
        DataError: torch missing (names the extra), missing or bad weights file.
    """
    try:
        import torch  # noqa: F401
    except ModuleNotFoundError:
        raise DataError(
            "the learned map-difference mask needs torch: pip install 'tubeloc[inpaint]' "
            "(or use mapdiff masker 'threshold')"
        ) from None
    from tubeloc.nn.diffmask import load_mask_net, shipped_mask_weights

    path = Path(weights) if weights else shipped_mask_weights()
    key = str(path.resolve())
    if key not in _NETS:
        _NETS[key] = load_mask_net(path)
    return _NETS[key]


def learned_mask(features: np.ndarray, weights: str | Path | None) -> tuple[np.ndarray, float]:
    """Object probability of every pixel of ``features`` (:func:`mask_features`).

    Returns:
        ``(probability float32 (height, width) in [0, 1], threshold chosen on validation)``.
    """
    import torch

    net, meta = load_masker_net(weights)
    with torch.inference_mode():
        logits = net(torch.from_numpy(features)[None])
    prob = torch.sigmoid(logits)[0, 0].numpy()
    return prob.astype(np.float32), float(meta.get("threshold", 0.5))


def pair_features(
    query: np.ndarray, reference: np.ndarray, config: Any, size: tuple[int, int]
) -> np.ndarray:
    """:func:`mask_features` of one query frame against its reference frame, computed as
    :func:`tubeloc.clean.mapdiff.map_difference` computes them (alignment at the working width,
    no reference mask, no refinement): what training samples are made of.

    Args:
        query, reference: ``uint8`` frames (same channel count).
        config: a :class:`~tubeloc.clean.mapdiff.MapDiffConfig`.
        size: ``(width, height)`` of the features.
    """
    from tubeloc.clean.align import align
    from tubeloc.clean.mapdiff import _differences

    H, W = query.shape[:2]
    width = min(config.align.width, W)
    small_size = (width, max(8, round(H * width / W)))
    small = cv2.resize(query, small_size, interpolation=cv2.INTER_AREA) if width < W else query
    warped, covered = align(small, reference, config.align).warp(reference)
    structure, intensity = _differences(small, warped, covered, config)
    return config_features(small, warped, covered, structure, intensity, size, config)


def config_features(
    query: np.ndarray,
    warped: np.ndarray,
    covered: np.ndarray,
    structure: np.ndarray,
    intensity: np.ndarray,
    size: tuple[int, int],
    config: Any,
) -> np.ndarray:
    """:func:`mask_features` with the scales of a
    :class:`~tubeloc.clean.mapdiff.MapDiffConfig` (its thresholds, its alignment's
    normalization): the same input in training and in the masker."""
    return mask_features(
        query,
        warped,
        covered,
        structure,
        intensity,
        size,
        structure_scale=config.structure_threshold,
        intensity_scale=config.intensity_threshold,
        normalize_sigma=config.align.normalize_sigma,
    )
