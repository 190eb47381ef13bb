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
    ``LowResDescriptor`` passed to :func:`build_fmpr_map`, not fields here.
    """

    # (width, height) every frame is resized to; all geometry (motion region, HOG blocks,
    # patches) is at this size. Source: 640x480 (§9). Both sides must be multiples of 32 (HOG
    # blocks tile the frame).
    working_size: tuple[int, int] = (640, 480)
    # Region of the motion-type classification (§1 table, §2): 256x64 in front of the vehicle,
    # reduced to 64x16, patch 8 (source); its place is not published (see MOTION_REGION).
    motion_region: RegionSpec = MOTION_REGION
    # Shift search of d_i, px at working size (eq. 3.2-3.3 applied to the motion region). Not
    # published ("small, a few px"). Chosen by measurement (benchmarks/fmpr_offline.py, section
    # stops: F1 of stop and of not-normal detection on 7 routes with exactly known stops, each
    # clean and with ±2 px camera shake): ±4 px step 2 (25 shifts) 0.873 mean F1 against 0.814
    # without a search; ±2 step 1 (25 shifts) 0.874, ±4 step 1 (81 shifts, 5x the cost) 0.875.
    motion_max_shift: int = 4
    motion_shift_step: int = 2
    # Tube-smoothing window of d, frames (centred offline, causal online). Not published;
    # chosen by the same measurement: 1 (no smoothing) beat 3, 5 and 7 on the mean (0.873 vs
    # 0.825-0.849) and on the worst sequence (our routes have no isolated static-looking frames
    # while moving, which is what smoothing would help against).
    motion_window: int = 1
    # T_stop and T_dead-slow as fractions of a quantile of the sequence's own d (§2: not
    # published; "e.g. fractions of its median"). Chosen by the same measurement: 0.40 / 0.45.
    stop_fraction: float = 0.4
    dead_slow_fraction: float = 0.45
    # The quantile of d those fractions refer to. Chosen by the same measurement: 0.75 (the
    # median, 0.835 mean F1, fails on routes that stand still half the time or more).
    threshold_quantile: float = 0.75
    # Lowest value (APD, 0..255) either threshold may take, so exactly repeated frames (d = 0)
    # are stops even in a sequence that never moves. Our choice: far below any real change.
    min_threshold: float = 0.5
    # Absolute overrides of T_stop / T_dead-slow (APD units); None = derived as above.
    t_stop: float | None = None
    t_dead_slow: float | None = None
    # Tunnel frames (§2 refinement b): mean luma below this (0..255) -> "tunnel" (no features,
    # treated like a stop). Not published; our choice: 15, far below any frame of our data sets
    # (mean luma >= 47 on GardensPoint day/night and the synthetic day/dusk/night routes).
    # None disables the test.
    t_tunnel: float | None = 15.0
    # Stop frame offset (§2 refinement a, not specified by the source; our reading in
    # motion.extend_stops): frames after every detected stop that are relabelled stop.
    # Default 0: our data has no queues behind other vehicles.
    stop_offset: int = 0
    # Frame rate f of eq. 3.5 when the source has no timestamps (frames per second of the
    # recording; divided by the source's step). From timestamps (median spacing) when known.
    # Source: 25 fps (§9).
    fps: float = 25.0
    # L_expected of eq. 3.5: expected key-frame interval, seconds. Not published; our choice:
    # 4 s gives a potential key frame every ~7 s of driving and an official one every ~8-15 s
    # on the synthetic routes (benchmarks/fmpr_offline.py, section keyframes).
    l_expected: float = 4.0
    # Reference rows within ±radius of a candidate / key frame are left out of θ_p (§5) and of
    # the global effectiveness (§6): they show the same place. Our choice (not in the source);
    # radius chosen by measurement: d_{p,i} reaches 92 % (synthetic demo, 10 fps) and 96 %
    # (GardensPoint) of its far-away level 10 rows from p, 54 % / 80 % at 1 row.
    neighbourhood_radius: int = 10
    # Rows either side of a key frame whose APD to it is "the same place" on this route (its
    # apd_near, keyframes.apd_scales), stored for per-key-frame SS bounds (eq. 3.21, the
    # matcher's ss_bounds = "keyframe"). Our addition; 2: d_{p,i} at 1 / 2 rows lies at
    # ~35-45 / ~47-60 on the synthetic demo street, where queries of the same place under other
    # light give 47-84.
    ss_near_radius: int = 2
    # w_b of eq. 3.10: linear from `top` (first RoI block row) to `bottom` (last RoI row). Not
    # published ("grows towards the bottom rows"); our choice.
    bottom_weight: tuple[float, float] = (0.5, 1.0)
    # Rings of blocks outside the region of interest. Source: 1 (234 of 300 blocks, §6).
    roi_margin: int = 1
    # Global-effectiveness search window, cells (±2 in steps of 1 = 25 positions, §6).
    global_search: int = 2
    # T_cut-off of the effective-block cut (§6). Source: 0.001.
    t_cutoff: float = 0.001
    # Offline patch shifts, px (±24 in steps of 4 = 169 versions, §6).
    patch_max_shift: int = 24
    patch_shift_step: int = 4
    # (width, height) of each key frame's stored thumbnail (tubeloc map show); (0, 0) = none.
    thumbnail_size: tuple[int, int] = (160, 120)
    # Speed knob: the global-effectiveness statistic compares key frames with every
    # global_stride-th frame only (cell grids are kept for those frames only). Chosen by
    # measurement (benchmarks/fmpr_offline.py, section stride; synthetic routes at 10 and 25
    # fps): against stride 1, stride 2 keeps E_G's block ranking (Spearman >= 0.997) and 95 % of
    # the top-10 E_M blocks at 0.55x the HOG time (total learning 30 s instead of 40 s for 5 000
    # frames); stride 4: >= 0.983, 88-94 %. Which blocks pass the T_cut-off cut changes more
    # (Jaccard 0.5-0.6 already at stride 2): the cut reacts to tiny changes of E_M.
    global_stride: int = 2
    # Frames per batch of the global statistic (~3.5 MB of blocks per frame). Chosen by
    # measurement: 8 frames ran at 2.6 ms per frame against 3.6 ms for 16 (cache-sized blocks).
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
