"""The one-call Python API: :func:`inpaint` an image with any method and any size.

Example::

    from tubeloc.inpaint.api import inpaint
    clean = inpaint(frame, person_mask, model="telea")            # uint8 in → uint8 out
    clean = inpaint(frame, mask, model="deepgin", strategy="subsample")

Valid pixels (``mask == False``) of the result are bit-identical to the input for every model,
strategy and size; only the hole is replaced.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.classical import CLASSICAL
from tubeloc.inpaint.generators import GENERATORS
from tubeloc.inpaint.large import STRATEGIES, choose_strategy
from tubeloc.inpaint.mask_io import as_mask

__all__ = [
    "STRATEGY_NAMES",
    "check_model",
    "check_strategy",
    "inpaint",
    "make_inpainter",
    "model_names",
    "strategy_names",
]

log = logging.getLogger(__name__)

# CLASSICAL's names in the order of the docs' tables (the registry itself sorts them)
_CLASSICAL_ORDER = ("telea", "ns", "biharmonic")
# STRATEGIES' names in the order of the docs' tables; "auto" picks one of them per image
_STRATEGY_ORDER = ("direct", "resize", "crop", "tile", "subsample")

_DEEP_CACHE: dict[tuple[str, str, str], Any] = {}


def model_names() -> tuple[str, ...]:
    """Every inpainting model: the classical peers, then the registered deep generators."""
    others = [n for n in CLASSICAL.names() if n not in _CLASSICAL_ORDER]
    return (*_CLASSICAL_ORDER, *others, *GENERATORS.names())


def check_model(name: str, what: str = "inpainting model") -> None:
    """:class:`ConfigError` ``unknown <what> 'name' (valid: ...)`` unless ``name`` is a model."""
    valid = model_names()
    if name not in valid:
        raise ConfigError(f"unknown {what} {name!r} (valid: {', '.join(valid)})")


def strategy_names() -> tuple[str, ...]:
    """Every large-image strategy: ``auto``, the built-in ones, then any registered later (a
    plug-in), read from the ``STRATEGIES`` registry at call time."""
    registered = STRATEGIES.names()
    others = [n for n in registered if n not in _STRATEGY_ORDER]
    return ("auto", *(n for n in _STRATEGY_ORDER if n in registered), *others)


#: The strategies registered when this module was imported (see :func:`strategy_names`).
STRATEGY_NAMES = strategy_names()


def check_strategy(name: str) -> None:
    """:class:`ConfigError` naming the valid ones unless ``name`` is a large-image strategy."""
    valid = strategy_names()
    if name not in valid:
        raise ConfigError(f"unknown strategy {name!r} (valid: {', '.join(valid)})")


def make_inpainter(
    model: str,
    weights: str | Path | None = None,
    device: str = "cpu",
    **options: Any,
) -> Any:
    """A batch inpainter by name: classical (``telea``, ``ns``, ``biharmonic``) or a generator.

    Deep models come from ``tubeloc.inpaint.deep.load_inpainter`` (cached per name, weights and
    device, so batch runs load once).

    Raises:
        ConfigError: unknown model or option. DataError: a deep model that is not available
            (module missing, torch missing or no weights shipped / given).
    """
    if model in CLASSICAL:
        if weights is not None:
            raise ConfigError(f"{model} takes no weights")
        return CLASSICAL.create(model, **options)
    check_model(model)
    if options:
        raise ConfigError(f"{model}: unknown option {sorted(options)[0]!r}")
    key = (model, str(weights or ""), device)
    if key not in _DEEP_CACHE:
        try:
            from tubeloc.inpaint.deep import load_inpainter
        except ModuleNotFoundError as exc:
            raise DataError(f"{model}: not available (no module: {exc.name})") from None
        try:
            _DEEP_CACHE[key] = load_inpainter(model, weights=weights, device=device)
        except ModuleNotFoundError as exc:
            raise DataError(f"{model}: not available (no module: {exc.name})") from None
        except FileNotFoundError as exc:
            raise DataError(f"{model}: not available (no weights: {exc})") from None
        except DataError as exc:
            raise DataError(f"{model}: not available ({exc})") from None
    return _DEEP_CACHE[key]


def _split_options(strategy: str, options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split ``options`` into (strategy options, model options) by the strategies' config keys."""
    names = [strategy] if strategy != "auto" else list(STRATEGIES.names())
    keys = {f.name for n in names for f in dataclasses.fields(STRATEGIES.config_class(n))}
    strategy_options = {k: v for k, v in options.items() if k in keys}
    model_options = {k: v for k, v in options.items() if k not in keys}
    return strategy_options, model_options


def inpaint(
    image: np.ndarray,
    mask: np.ndarray,
    model: Any = "telea",
    strategy: str = "auto",
    weights: str | Path | None = None,
    device: str = "cpu",
    **options: Any,
) -> np.ndarray:
    """Fill the hole of ``image`` given by ``mask``.

    Args:
        image: ``uint8`` or float (``[0, 1]``) RGB ``(H, W, 3)`` or gray ``(H, W)``, any size.
        mask: ``(H, W)``; bool (``True`` = hole) or a mask image (white = hole, see
            :func:`tubeloc.inpaint.mask_io.as_mask`).
        model: ``"telea"``, ``"ns"``, ``"biharmonic"``, a generator (``"deepgin"``, ``"mdfb"``,
            any name in ``GENERATORS``) or an inpainter object (``native_size``, ``multiple``,
            batch ``__call__``).
        strategy: ``"auto"``, ``"direct"``, ``"resize"``, ``"crop"``, ``"tile"``, ``"subsample"``
            (:mod:`tubeloc.inpaint.large`).
        weights: weights file for a deep model (default: the shipped weights).
        device: torch device for a deep model.
        **options: strategy options (``margin``, ``long_side``, ``tile``, ``overlap``,
            ``factor``, ``batch_size``) and model options (``radius`` for Telea / NS).

    Returns:
        The completed image, same shape and dtype as ``image``; pixels outside the hole are the
        input's exactly.

    Raises:
        ValueError: bad shapes or dtypes (mask size ≠ image size). ConfigError: unknown model,
            strategy or option. DataError: a deep model that is not available.
    """
    check_strategy(strategy)
    original = np.asarray(image)
    if original.ndim == 2:
        rgb = np.repeat(original[:, :, None], 3, axis=2)
    elif original.ndim == 3 and original.shape[2] == 3:
        rgb = original
    else:
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) gray, got shape {original.shape}")
    if original.dtype == np.uint8:
        work = rgb.astype(np.float32) / 255.0
    elif np.issubdtype(original.dtype, np.floating):
        work = rgb.astype(np.float32)
    else:
        raise ValueError(f"image must be uint8 or float in [0, 1], got {original.dtype}")
    hole = as_mask(mask)
    if hole.shape != original.shape[:2]:
        raise ValueError(
            f"mask is {hole.shape[1]}×{hole.shape[0]} but the image is "
            f"{original.shape[1]}×{original.shape[0]}"
        )
    if not hole.any():
        return original.copy()

    strategy_options, model_options = _split_options(strategy, dict(options))
    if isinstance(model, str):
        inpainter = make_inpainter(model, weights=weights, device=device, **model_options)
    else:
        if model_options:
            raise ConfigError(f"unknown option {sorted(model_options)[0]!r}")
        inpainter = model
    name = strategy
    if strategy == "auto":
        name = choose_strategy(inpainter, hole.shape[0], hole.shape[1], mask=hole)
        keys = {f.name for f in dataclasses.fields(STRATEGIES.config_class(name))}
        strategy_options = {k: v for k, v in strategy_options.items() if k in keys}
    result = STRATEGIES.create(name, **strategy_options)(inpainter, work, hole)

    if original.ndim == 2:  # gray in: the methods ran on three equal channels
        result = result.mean(axis=2)
    if original.dtype == np.uint8:
        filled = np.clip(np.rint(result * 255.0), 0, 255).astype(np.uint8)
    else:
        filled = result.astype(original.dtype)
    return np.where(hole if original.ndim == 2 else hole[..., None], filled, original)
