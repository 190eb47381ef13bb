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
# (wired by the integrator)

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
