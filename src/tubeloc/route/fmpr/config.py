"""Settings of FMPR's offline route learning (``fmpr.md`` §2–§6, §9): :class:`FmprBuildConfig`."""

from __future__ import annotations

from dataclasses import dataclass

from tubeloc.describe.lowres import RegionSpec
from tubeloc.route.fmpr.model import BLOCK
from tubeloc.route.fmpr.motion import MOTION_REGION
from tubeloc.route.fmpr.patches import roi_mask

__all__ = ["FmprBuildConfig"]


@dataclass(frozen=True)
class FmprBuildConfig:
    """Settings of FMPR's offline route learning (``fmpr.md`` §2–§6, §9).

    The whole-frame descriptor's settings (size, border, patch, shift search) are those of the
    ``LowResDescriptor`` passed to :func:`build_fmpr_map`, not fields here. All geometry (motion
    region, HOG blocks, patches) is at ``working_size``. The measurements behind the defaults
    that are not the source's: docs/results.md §8.8.
    """

    # (width, height) every frame is resized to, multiples of 32 (HOG blocks); source: 640x480.
    working_size: tuple[int, int] = (640, 480)
    # Motion-type region (§2): source 256x64 -> 64x16, patch 8; its place is ours (MOTION_REGION).
    motion_region: RegionSpec = MOTION_REGION
    # Shift search of d_i (eq. 3.2-3.3), ± px at working size; measured: results §8.8.
    motion_max_shift: int = 4
    # Step of that shift search, px; not published, measured: results §8.8.
    motion_shift_step: int = 2
    # Tube-smoothing window of d, frames (centred offline, causal online); measured: results §8.8.
    motion_window: int = 1
    # T_stop as a fraction of a quantile of the sequence's own d (§2); measured: results §8.8.
    stop_fraction: float = 0.4
    # T_dead-slow as a fraction of that quantile (§2); measured: results §8.8.
    dead_slow_fraction: float = 0.45
    # The quantile of d those fractions refer to; measured: results §8.8.
    threshold_quantile: float = 0.75
    # Lowest value (APD, 0..255) either threshold may take (d = 0 is a stop); ours, results §8.8.
    min_threshold: float = 0.5
    # Absolute T_stop (APD units); None = derived as above.
    t_stop: float | None = None
    # Absolute T_dead-slow (APD units); None = derived as above.
    t_dead_slow: float | None = None
    # Tunnel (§2 b, a stop): mean luma below this, 0..255, None = off; ours, results §8.8.
    t_tunnel: float | None = 15.0
    # Frames after each stop relabelled stop (§2 a; motion.extend_stops); ours, results §8.8.
    stop_offset: int = 0
    # f of eq. 3.5 without timestamps (÷ the source's step; else their spacing); source: 25 (§9).
    fps: float = 25.0
    # L_expected of eq. 3.5: expected key-frame interval, s; not published, results §8.8.
    l_expected: float = 4.0
    # Rows ± a candidate left out of θ_p (§5) and of E_G (§6) (same place); ours, results §8.8.
    neighbourhood_radius: int = 10
    # Rows ± a key frame giving its "same place" APD (apd_near, eq. 3.21); ours, results §8.8.
    ss_near_radius: int = 2
    # w_b of eq. 3.10, linear from the first to the last RoI block row; not published, ours.
    bottom_weight: tuple[float, float] = (0.5, 1.0)
    # Rings of blocks outside the region of interest. Source: 1 (234 of 300 blocks, §6).
    roi_margin: int = 1
    # Global-effectiveness search window, cells (±2 in steps of 1 = 25 positions, §6).
    global_search: int = 2
    # T_cut-off of the effective-block cut (§6). Source: 0.001.
    t_cutoff: float = 0.001
    # Offline patch shifts, ± px; source: 24 (in steps of 4 = 169 versions, §6).
    patch_max_shift: int = 24
    # Step of the offline patch shifts, px; source: 4 (§6).
    patch_shift_step: int = 4
    # (width, height) of each key frame's stored thumbnail (tubeloc map show); (0, 0) = none.
    thumbnail_size: tuple[int, int] = (160, 120)
    # Speed knob: E_G compares key frames with every global_stride-th frame only; results §8.8.
    global_stride: int = 2
    # Frames per batch of the global statistic (~3.5 MB of blocks each); measured: results §8.8.
    global_batch: int = 8
    # Cell grids beyond this many MB go to memory-mapped files in a temporary folder.
    cell_memory_mb: int = 1024

    def __post_init__(self) -> None:
        w, h = self.working_size
        if w % BLOCK or h % BLOCK or w < 3 * BLOCK or h < 3 * BLOCK:
            raise ValueError(
                f"working_size {w}x{h} must be multiples of {BLOCK} px, at least 3 blocks each way"
            )
        if self.ss_near_radius < 1:
            raise ValueError(f"ss_near_radius must be >= 1, got {self.ss_near_radius}")
        if min(self.motion_max_shift, self.stop_offset, self.neighbourhood_radius) < 0:
            raise ValueError("motion_max_shift, stop_offset, neighbourhood_radius must be >= 0")
        if min(self.motion_shift_step, self.motion_window, self.global_stride) < 1:
            raise ValueError("motion_shift_step, motion_window, global_stride must be >= 1")
        if self.global_batch < 1 or self.cell_memory_mb < 0:
            raise ValueError("global_batch must be >= 1 and cell_memory_mb >= 0")
        if not 0 <= self.stop_fraction <= self.dead_slow_fraction:
            raise ValueError(
                f"need 0 <= stop_fraction <= dead_slow_fraction, got {self.stop_fraction}, "
                f"{self.dead_slow_fraction}"
            )
        if not 0 <= self.threshold_quantile <= 1:
            raise ValueError(f"threshold_quantile must be in [0, 1], got {self.threshold_quantile}")
        if self.t_stop is not None and self.t_dead_slow is not None:
            if self.t_stop > self.t_dead_slow:
                raise ValueError(f"t_stop {self.t_stop} exceeds t_dead_slow {self.t_dead_slow}")
        if not self.fps > 0 or self.l_expected < 0:
            raise ValueError(f"need fps > 0 and l_expected >= 0, got {self.fps}, {self.l_expected}")
        if self.global_search < 0 or 4 * self.roi_margin < self.global_search:
            raise ValueError(
                f"global_search {self.global_search} cells must be in 0..{4 * self.roi_margin} "
                f"(the RoI margin leaves that much room)"
            )
        if self.patch_max_shift < 0 or self.patch_shift_step < 1:
            raise ValueError("need patch_max_shift >= 0 and patch_shift_step >= 1")
        if min(self.thumbnail_size) < 0:
            raise ValueError(f"thumbnail_size must be >= 0, got {self.thumbnail_size}")
        r = self.motion_region
        s = self.motion_max_shift - self.motion_max_shift % self.motion_shift_step
        if r.row - s < 0 or r.col - s < 0 or r.row + r.height + s > h or r.col + r.width + s > w:
            raise ValueError(
                f"motion region {r} shifted by ±{s} px leaves the {w}x{h} working frame"
            )
        # The block grid must keep a RoI.
        roi_mask((h // BLOCK, w // BLOCK), self.roi_margin)
