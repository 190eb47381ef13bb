"""The learned map-difference mask: a tiny U-Net over a query, its aligned reference and their
differences (issue 16, docs/results.md §16.6).

Input: the ``float32 (n, C_IN, h, w)`` feature stack of
:func:`tubeloc.clean.learned.mask_features` (query and aligned reference colours, coverage,
the structure and intensity differences of :mod:`tubeloc.clean.mapdiff`, both normalized
lumas), at ``h × w = 120 × 160`` for the shipped model. Output: one logit per pixel, ``> 0`` =
an object present in one of the two traversals (the synthetic truth's occluder masks of the
query ∪ the reference's objects seen from the query).

Architecture (not published; chosen for a few tens of ms per frame on one core): four levels
(widths ``width · (1, 2, 3, 4)``), each two 3 × 3 convolutions with batch norm and ReLU,
max-pool down, bilinear up with skip concatenation, a 1 × 1 head. Receptive field ≈ 140 px at
160 px wide: a car body's interior is inside the view of its edges.

Weight files: ``torch.save`` of ``{"format": FORMAT, "version": 1, "state_dict", "meta"}``
(``meta``: the architecture ``width``, the threshold chosen on validation, the training facts),
read with ``weights_only=True`` (:func:`tubeloc.safeload.torch_load`). The shipped model is
``tubeloc/weights/mapdiff_mask.pt`` (model card ``docs/models/mapdiff_mask.md``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from tubeloc.errors import DataError

__all__ = [
    "C_IN",
    "FORMAT",
    "DiffMaskNet",
    "load_mask_net",
    "mask_loss",
    "save_mask_net",
    "shipped_mask_weights",
    "train_step",
]

FORMAT = "tubeloc.mapdiff-mask"
C_IN = 11  # channels of tubeloc.clean.learned.mask_features


def shipped_mask_weights() -> Path:
    """Path of the shipped weights (``tubeloc/weights/mapdiff_mask.pt``)."""
    return Path(__file__).resolve().parent.parent / "weights" / "mapdiff_mask.pt"


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class DiffMaskNet(nn.Module):
    """Tiny U-Net: ``(n, C_IN, h, w) float32 -> (n, 1, h, w)`` logits (``h, w`` multiples of 8
    are exact; others are padded inside :meth:`forward`).

    Args:
        width: channels of the first level (levels: ``width · (1, 2, 3, 4)``).
        c_in: input channels.
    """

    def __init__(self, width: int = 16, c_in: int = C_IN) -> None:
        super().__init__()
        w = [width, 2 * width, 3 * width, 4 * width]
        self.width = width
        self.enc = nn.ModuleList(
            [_block(c_in, w[0]), _block(w[0], w[1]), _block(w[1], w[2]), _block(w[2], w[3])]
        )
        self.dec = nn.ModuleList(
            [_block(w[3] + w[2], w[2]), _block(w[2] + w[1], w[1]), _block(w[1] + w[0], w[0])]
        )
        self.head = nn.Conv2d(w[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        ph, pw = (-h) % 8, (-w) % 8
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        skips = []
        for i, block in enumerate(self.enc):
            x = block(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        for block, skip in zip(self.dec, reversed(skips[:-1]), strict=True):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], 1))
        out: torch.Tensor = self.head(x)
        return out[..., :h, :w]


def mask_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy plus a soft Jaccard term (the metric is pixel IoU).

    Args:
        logits: ``(n, 1, h, w)``.
        target: ``(n, 1, h, w)`` in [0, 1] (area-downsampled exact masks: soft at edges).
    """
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    inter = (p * target).sum()
    union = p.sum() + target.sum() - inter
    return bce + (1.0 - (inter + 1.0) / (union + 1.0))


def train_step(
    net: DiffMaskNet, optimizer: torch.optim.Optimizer, x: torch.Tensor, y: torch.Tensor
) -> float:
    """One optimizer step on a batch; returns the loss before the step."""
    net.train()
    optimizer.zero_grad(set_to_none=True)
    loss = mask_loss(net(x), y)
    loss.backward()
    optimizer.step()
    return float(loss.detach())


def save_mask_net(path: str | Path, net: DiffMaskNet, meta: dict[str, Any]) -> Path:
    """Write the weights (module docstring) atomically, overwriting."""
    from tubeloc.fsutil import atomic_path

    state = {k: v.detach().cpu().clone().contiguous() for k, v in net.state_dict().items()}
    payload = {
        "format": FORMAT,
        "version": 1,
        "state_dict": state,
        "meta": {**meta, "width": net.width},
    }
    with atomic_path(path, True) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_mask_net(path: str | Path) -> tuple[DiffMaskNet, dict[str, Any]]:
    """Load a :class:`DiffMaskNet` (eval mode, CPU) and its ``meta``.

    Raises:
        DataError: missing or unreadable file, another format, or weights that do not fit the
            architecture (naming the file).
    """
    from tubeloc.safeload import torch_load

    p = Path(path)
    payload = torch_load(p, "map-difference mask weights")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DataError(f"{p}: not a map-difference mask weights file (format {FORMAT!r})")
    meta = dict(payload.get("meta", {}))
    width = meta.get("width")
    if not isinstance(width, int) or width < 1:
        raise DataError(f"{p}: meta.width missing or bad ({width!r})")
    net = DiffMaskNet(width)
    try:
        net.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ""
        raise DataError(f"{p}: weights do not fit DiffMaskNet(width={width}) ({first})") from None
    threshold = meta.get("threshold", 0.5)
    if not isinstance(threshold, float) or not 0.0 < threshold < 1.0 or math.isnan(threshold):
        raise DataError(f"{p}: meta.threshold must be a float in (0, 1), got {threshold!r}")
    net.eval()
    return net, meta
