"""Frame descriptors (registry ``DESCRIPTORS``); see :mod:`.base` for the protocol and metrics."""

from __future__ import annotations

from typing import Any

from tubeloc.describe.base import (
    Descriptor,
    DescriptorBase,
    cosine_distances,
    hamming_distances,
    l1_distances,
    pairwise_distances,
    similarity_from_distance,
)
from tubeloc.registry import Registry

DESCRIPTORS: Registry[Any] = Registry("descriptor")

# Built-in descriptors register themselves on import (explicit list, no scanning).
from tubeloc.describe import calc as _calc  # noqa: E402,F401
from tubeloc.describe import hog as _hog  # noqa: E402,F401
from tubeloc.describe import ldb as _ldb  # noqa: E402,F401
from tubeloc.describe import lowres as _lowres  # noqa: E402,F401
from tubeloc.describe import onnx_model as _onnx_model  # noqa: E402,F401
from tubeloc.describe import sad as _sad  # noqa: E402,F401

__all__ = [
    "DESCRIPTORS",
    "Descriptor",
    "DescriptorBase",
    "cosine_distances",
    "hamming_distances",
    "l1_distances",
    "pairwise_distances",
    "similarity_from_distance",
]
