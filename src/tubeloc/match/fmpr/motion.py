"""Online motion types of the query (``fmpr.md`` §8.1 with the §2 machinery, causal)."""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import cv2
import numpy as np

from tubeloc.describe.lowres import RegionSpec, shift_grid
from tubeloc.match.fmpr.config import FmprConfig
from tubeloc.match.fmpr.kernels import KernelSet, kernel_set
from tubeloc.route.fmpr.model import MOTION_DEAD_SLOW, MOTION_NORMAL, MOTION_STOP, MOTION_TUNNEL
from tubeloc.route.fmpr.motion import MOTION_REGION

__all__ = ["OnlineMotion"]


class OnlineMotion:
    """The online motion-type classifier (§8.1): the map's settings, causal smoothing."""

    def __init__(
        self, params: dict[str, Any], config: FmprConfig, kernels: KernelSet | None = None
    ) -> None:
        self.kernels = kernels or kernel_set(config.kernels)
        region = params.get("motion_region")
        self.region = RegionSpec(**region) if isinstance(region, dict) else MOTION_REGION
        self.shifts = shift_grid(
            int(params.get("motion_max_shift", 0)), int(params.get("motion_shift_step", 1))
        )
        self.zero = len(self.shifts) // 2
        self.window = max(1, int(params.get("motion_window", 1)))
        self.t_stop = float(params.get("t_stop", 0.0)) * config.motion_scale
        self.t_dead_slow = float(params.get("t_dead_slow", 0.0)) * config.motion_scale
        t_tunnel = params.get("t_tunnel")
        self.t_tunnel = None if t_tunnel is None else float(t_tunnel)
        self.both = config.motion_rule == "both"
        self.reset()

    def reset(self) -> None:
        self.previous: np.ndarray | None = None
        self.history: deque[float] = deque(maxlen=self.window)

    def step(self, work: np.ndarray) -> tuple[str, float, float]:
        """Motion type of one working-size frame against the previous one: ``(type, d,
        d_tube)``."""
        # the APD sums over the pixels: any fixed order of them gives the same d
        current = self.kernels.motion_descriptors(work, self.region, self.shifts)
        d = math.nan
        if self.previous is not None:
            d = float(self.kernels.apd_rows(current, self.previous)[0])
        self.previous = current[self.zero : self.zero + 1].copy()
        self.history.append(d)
        finite = [v for v in self.history if v == v]
        d_tube = sum(finite) / len(finite) if finite else math.nan
        if self.t_tunnel is not None and self._mean_intensity(work) < self.t_tunnel:
            return MOTION_TUNNEL, d, d_tube
        level = d_tube
        if self.both and d == d and d_tube == d_tube:
            level = max(d, d_tube)
        if level < self.t_stop:  # NaN compares False: the first frame is normal
            return MOTION_STOP, d, d_tube
        if level < self.t_dead_slow:
            return MOTION_DEAD_SLOW, d, d_tube
        return MOTION_NORMAL, d, d_tube

    def _mean_intensity(self, work: np.ndarray) -> float:
        """The frame's mean luma as the builder computes it (``cv2.mean``), where it matters:
        a mean of every 4th pixel decides when it is far from the tunnel threshold (both
        differ by a few grey levels at most on natural frames), the exact mean otherwise."""
        assert self.t_tunnel is not None
        rough = self.kernels.rough_mean(work)
        if abs(rough - self.t_tunnel) > 16.0:
            return rough
        return float(cv2.mean(work)[0])
