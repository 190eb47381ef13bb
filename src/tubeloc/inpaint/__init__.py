"""Scene cleaning by inpainting: masks, data split, metrics, classical and deep inpainters.

Layout (``inpaint.md``; imports stay light — nothing here imports torch):

* :mod:`.masks` — the mask generators (registry ``MASKS``: ``rect``, ``freeform``, ``ca``,
  ``file``), all seeded with an ``np.random.Generator``; ``True`` = hole.
* :mod:`.mask_io` — reading user masks (polarity, alpha channel, grayscale/antialiased masks,
  size mismatch), dilation and feathering.
* :mod:`.data` — the train/test split over ``shared/data/inpaint`` used by training and evaluation,
  and :func:`~.data.load_image`.
* :mod:`.metrics` — PSNR, SSIM, mean L1 % on the whole image and on the hole.
* :mod:`.classical` — OpenCV Telea / Navier–Stokes, scikit-image biharmonic.
* :mod:`.large` — large-image strategies (DeepGIN sub-sampling, tiles, resize, crop, padding).
* :mod:`.api` — :func:`~.api.inpaint`, the one-call Python API.
* :mod:`.evaluate`, :mod:`.report`, :mod:`.objects` — ``tubeloc inpaint eval``, its report, and
  object-shaped evaluation masks.
* :mod:`.generators` — the registry ``GENERATORS``: one recipe per deep model (``deepgin``,
  ``mdfb``) with its config, network builder, losses, discriminator, schedule, native size,
  default large-image strategy, shipped weights and model card (torch-free).
* ``nets/``, ``losses``, ``train``, ``deep``, ``export`` — the networks (torch, imported lazily);
  ``train_config`` — the training settings (light, read by the CLI).

The image convention everywhere: ``float32 (H, W, 3)`` RGB in ``[0, 1]`` (or ``uint8``), masks
``bool (H, W)`` with ``True`` = missing / to remove.
"""

from __future__ import annotations

from typing import Any

__all__ = ["inpaint"]


def __getattr__(name: str) -> Any:
    # ``from tubeloc.inpaint import inpaint`` without importing OpenCV/scikit-image up front.
    if name == "inpaint":
        from tubeloc.inpaint.api import inpaint

        return inpaint
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
