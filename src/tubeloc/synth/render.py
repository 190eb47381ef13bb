"""Vectorized ray casting of the street for a forward pinhole camera.

The camera has no roll and no pitch, so every image column is one vertical plane of rays. Per
column, the horizontal ray meets the building blocks of one side of the street at known depths
(front faces and the side walls of blocks that stand further forward), and each block covers a
contiguous run of rows: the rows whose ray slope is below the block's top slope and above that of
every nearer block. Rows of a column are therefore assigned to blocks by a running maximum over the
few (W, N) block candidates and a cumulative count, with no loop over pixels. The road is the
plane ``height = 0`` (visible below the nearest facade's foot), the sky is what no block covers.
Street furniture, tree crowns and moving occluders are drawn afterwards, each inside its screen
bounding box, by a slab (boxes) or quadric (ellipsoids) test against the depth buffer.

Every pixel ends in a small G-buffer — albedo, depth, ambient/sun/lamp/headlight factors,
self-emission — that :meth:`Renderer.render` lights and returns as linear RGB. Post-processing
(exposure, noise, blur, tone curve, colour shift) lives in :mod:`tubeloc.synth.conditions`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tubeloc.synth.conditions import SKY_COLS, SKY_MAX_SLOPE, SKY_ROWS, Lighting
from tubeloc.synth.world import (
    LIGHT_STEP,
    PATTERN_BILLBOARD,
    PATTERN_LAMP,
    PATTERN_LIGHTS,
    PATTERN_PEDESTRIAN,
    PATTERN_SIGN,
    PATTERN_VEHICLE,
    World,
)

HEADLIGHT_HEIGHT = 0.7  # m: lamps of a car, for the incidence on the road
FAR = 1.0e6  # depth of "nothing hit" (finite, so no inf/nan arithmetic on the hot path)


@dataclass(frozen=True)
class Camera:
    """Pose of the camera for one frame (world axes of :mod:`tubeloc.synth.world`)."""

    x: float  # lateral position (m)
    z: float  # along-route position (m)
    height: float = 1.5  # above the road (m)
    yaw: float = 0.0  # heading relative to the street (radians, positive = towards +x)


@dataclass
class Boxes:
    """Axis-aligned boxes to draw (static street furniture or this frame's occluders).

    Attributes:
        bounds: ``(n, 6) float32`` ``x0, x1, y0, y1, z0, z1``.
        colour: ``(n, 3) float32`` albedo.
        pattern: ``(n,) int8`` texture pattern (``PATTERN_*`` of :mod:`.world`).
        seed: ``(n,) int32`` per-box variation of the pattern.
        facing: ``(n,) int8`` +1 = drives along +z (rear lights face the camera), -1 = oncoming.
    """

    bounds: np.ndarray
    colour: np.ndarray
    pattern: np.ndarray
    seed: np.ndarray
    facing: np.ndarray | None = None

    @staticmethod
    def empty() -> Boxes:
        return Boxes(
            np.zeros((0, 6), np.float32),
            np.zeros((0, 3), np.float32),
            np.zeros(0, np.int8),
            np.zeros(0, np.int32),
            np.zeros(0, np.int8),
        )


class Renderer:
    """Renders a :class:`~tubeloc.synth.world.World` at a fixed image size.

    Args:
        world: the street.
        width, height: image size in pixels.
        hfov_deg: horizontal field of view (65 degrees: a typical dash/forward camera).
        view_distance: facades beyond this depth (m) are not drawn (haze hides them); street
            objects are drawn up to ``min(view_distance, 120)`` m.
    """

    def __init__(
        self,
        world: World,
        width: int,
        height: int,
        hfov_deg: float = 65.0,
        view_distance: float = 250.0,
    ) -> None:
        if width < 8 or height < 8:
            raise ValueError(f"image size must be at least 8 x 8, got {width} x {height}")
        if not 10.0 <= hfov_deg <= 150.0:
            raise ValueError(f"hfov_deg must be in 10..150, got {hfov_deg}")
        self.world = world
        self.width, self.height = int(width), int(height)
        self.view_distance = float(view_distance)
        self.object_distance = min(self.view_distance, 120.0)
        self.f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        self.cx, self.cy = width / 2, height // 2
        self.a = ((np.arange(width) + 0.5 - self.cx) / self.f).astype(np.float32)
        self.m = ((self.cy - np.arange(height) - 0.5) / self.f).astype(np.float32)
        self.inv_m = (1.0 / self.m).astype(np.float32)  # never 0: rows sit between horizons
        self.half = self.cy  # rows >= half look down (m < 0)
        self._cols = np.arange(width, dtype=np.int32)
        # Headlight beam in image space: wide horizontally, concentrated just below the horizon
        # (so the road is lit far ahead, not only in front of the bumper), cut off above it.
        m2 = self.m[:, None]
        beam = np.exp(-((self.a[None, :] / 0.55) ** 2)) * np.where(
            m2 < 0.0,
            1.0 / (1.0 + (np.abs(m2) / 0.07) ** 2.2),
            np.exp(-((m2 / 0.04) ** 2)),
        )
        self.beam = beam.astype(np.float32)
        # All textures side by side in one 2-D texel array with a single row stride, so that
        # a pixel's texel index is ``row * stride + column`` for facades, ground and sky alike:
        # facade atlases (rows = height) near and 4x coarser (rows repeated, so the row index
        # is shared), the ground transposed (rows = across the road), and a slot for the sky.
        far = [np.repeat(sd.atlas_far, 4, axis=0) for sd in world.sides]
        blocks = [
            ("left", world.sides[0].atlas),
            ("left_far", far[0]),
            ("right", world.sides[1].atlas),
            ("right_far", far[1]),
            ("ground", world.ground.T),
            ("sky", np.zeros((SKY_ROWS, SKY_COLS), np.uint32)),
        ]
        n_rows = max(b.shape[0] for _, b in blocks)
        n_cols = sum(b.shape[1] for _, b in blocks)
        if n_rows * n_cols >= 2**31:
            raise ValueError("world too large for one texture array; use a shorter route")
        self._tex = np.zeros((n_rows, n_cols), np.uint32)
        self._base: dict[str, int] = {}
        col = 0
        for name, b in blocks:
            self._tex[: b.shape[0], col : col + b.shape[1]] = b
            self._base[name] = col
            col += b.shape[1]
        self._stride = n_cols
        self._flat = self._tex.reshape(-1)
        self._sky_id: int | None = None
        self._lamp_flat: np.ndarray | None = None
        srow = np.clip(
            (self.m[: self.half] / SKY_MAX_SLOPE * SKY_ROWS).astype(np.intp), 0, SKY_ROWS - 1
        )
        self._sky_rows = (self._base["sky"] + srow * n_cols).astype(np.intp)[:, None]

    # ---- public -------------------------------------------------------------------------------
    def render(
        self, camera: Camera, lighting: Lighting, occluders: Boxes | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render one frame.

        Returns:
            ``(rgb, depth)``: ``(3, h, w) float32`` linear radiance (planar R, G, B; about 0.5
            for a white wall in day light) and ``(h, w) float32`` camera depth in metres
            (``inf`` for sky).
        """
        if lighting.sky is not None and id(lighting.sky) != self._sky_id:
            sky = self._base["sky"]
            self._tex[:SKY_ROWS, sky : sky + SKY_COLS] = lighting.sky
            self._sky_id = id(lighting.sky)
        g = self._background(camera, lighting)
        self._objects(g, camera, lighting, occluders)
        rgb = self._shade(g, lighting)
        depth = g["depth"]
        depth[depth >= FAR / 2] = np.inf
        return rgb, depth

    # ---- background: facades, ground, sky -------------------------------------------------------
    def _rays(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(cam.yaw), math.sin(cam.yaw)
        rx = (self.a * c + s).astype(np.float32)
        rz = (c - self.a * s).astype(np.float32)
        return rx, rz

    def _segments(self, cam: Camera, rx: np.ndarray, rz: np.ndarray, lighting: Lighting):
        """Per candidate block (rows) and column: depth, top slope and shading tables.

        Row ``n`` is a sentinel (nothing hit: depth ``FAR``) that sky pixels point to.
        """
        world, texel = self.world, self.world.texel
        W = self.width
        tables = []
        for side in world.sides:
            lo = int(np.searchsorted(side.z1, cam.z, side="right"))
            hi = int(np.searchsorted(side.z0, cam.z + self.view_distance))
            tables.append((side, np.arange(lo, max(lo, hi))))
        n = max(1, max(len(j) for _, j in tables))
        right = rx > 0
        out: dict[str, Any] = {
            "t": np.full((n + 1, W), FAR, np.float32),
            "top": np.full((n + 1, W), -FAR, np.float32),
            "base": np.zeros((n + 1, W), np.intp),
            "amb": np.zeros((n + 1, W), np.float32),
            "sunf": np.zeros((n + 1, W), np.float32),
            "hc": np.zeros((n + 1, W), np.float32),
            "thr": np.full((n + 1, W), -FAR, np.float32),
            "n": n,
        }
        sun = lighting.sun_dir
        for side, js in tables:
            cols = right if side.sign > 0 else ~right
            if js.size == 0 or not cols.any():
                continue
            sx, szc = rx[cols][None, :], rz[cols][None, :]
            S = side.setback[js][:, None]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                t_front = (side.sign * S - cam.x) / sx
                t_side = (side.z0[js][:, None] - cam.z) / szc
                t_exit = (side.z1[js][:, None] - cam.z) / szc
            t_ent = np.maximum(t_front, t_side)
            valid = (t_ent < t_exit) & (t_ent > 0.05) & (t_ent < FAR / 2)
            t_ent = np.where(valid, t_ent, FAR).astype(np.float32)
            is_side = t_side > t_front
            top = np.where(valid, (side.height[js][:, None] - cam.height) / t_ent, -FAR)
            z_hit = np.clip(cam.z + t_ent * szc, world.z_start, world.z_end)
            x_hit = cam.x + t_ent * sx
            col0 = side.col0[js][:, None]
            ncols = side.ncols[js][:, None]
            front_col = np.clip(
                ((z_hit - world.z_start) / texel).astype(np.int32), col0, col0 + ncols - 1
            )
            off = np.minimum(np.abs(x_hit - side.sign * S) / texel, 1e6).astype(np.int32)
            col = np.where(is_side, col0 + off % ncols, front_col)
            # Near atlas while a texel covers >= ~0.7 px, the 4x coarser one beyond.
            far = t_ent > self.f * texel / 0.7
            name = "left" if side.sign < 0 else "right"
            sl = (slice(0, js.size), cols)
            out["t"][sl] = t_ent
            out["top"][sl] = top
            out["base"][sl] = np.where(
                far, self._base[name + "_far"] + col // 4, self._base[name] + col
            )
            # Facade normal: +x on the left side, -x on the right; side walls face -z.
            nx = np.where(is_side, 0.0, -float(side.sign))
            nz = np.where(is_side, -1.0, 0.0)
            out["sunf"][sl] = np.maximum(nx * sun[0] + nz * sun[2], 0.0) * valid
            out["amb"][sl] = np.where(is_side, 0.62, 0.75)  # share of the sky a wall sees
            out["hc"][sl] = np.abs(nx * sx + nz * szc) / np.sqrt(sx * sx + szc * szc)
            if lighting.shadows:
                out["thr"][sl] = self._facade_shadow(side.sign, x_hit, z_hit, sun)
        out["top"] = np.maximum.accumulate(out["top"], axis=0)
        return out

    def _facade_shadow(self, sign, x_hit, z_hit, sun) -> np.ndarray:
        """Height below which a facade point is shadowed by the buildings across the street."""
        sun_side = self.world.sides[1] if sun[0] > 0 else self.world.sides[0]
        if sun_side.sign == sign or abs(sun[0]) < 0.05:
            return np.full(x_hit.shape, -FAR, np.float32)  # self-shadowed, or no cross shadow
        return self._shadow_height(sun_side, x_hit, z_hit, sun)

    def _shadow_height(self, sun_side, x, z, sun) -> np.ndarray:
        """Height of the sun-side roofline seen from ``(x, z)`` along the sun ray."""
        world = self.world
        top = sun_side.height_lut.size - 1
        scale = np.float32(1.0 / world.lut_step)
        i = np.clip((z - world.z_start) * scale, 0, top).astype(np.int32)
        lam = (sun_side.sign * sun_side.setback_lut[i] - x) * np.float32(1.0 / sun[0])
        z2 = z + lam * np.float32(sun[2])
        i2 = np.clip((z2 - world.z_start) * scale, 0, top).astype(np.int32)
        return sun_side.height_lut[i2] - lam * np.float32(sun[1])

    def _lamp_texture(self) -> np.ndarray:
        """Street-lamp irradiance (unit lamp strength) for every texel of the texture array.

        Baked once, on first use (dusk and night), from the world's lamp maps: facade texels by
        their along-route column and height row, ground texels by their position; ``float16``
        to halve the memory.
        """
        if self._lamp_flat is None:
            world, texel = self.world, self.world.texel
            ground, left, right = world.lamp_maps()
            out = np.zeros(self._tex.shape, np.float16)
            rows = self._tex.shape[0]
            iy = np.minimum(
                ((np.arange(rows) + 0.5) * texel / LIGHT_STEP).astype(np.intp), left.shape[1] - 1
            )[:, None]
            for name, lamp_map, step in (
                ("left", left, 1),
                ("right", right, 1),
                ("left_far", left, 4),
                ("right_far", right, 4),
            ):
                side = world.sides[0 if name.startswith("left") else 1]
                n_cols = side.atlas.shape[1] if step == 1 else side.atlas_far.shape[1]
                z = (np.arange(n_cols) + 0.5) * texel * step
                iz = np.minimum((z / LIGHT_STEP).astype(np.intp), lamp_map.shape[0] - 1)
                base = self._base[name]
                out[:, base : base + n_cols] = lamp_map[iz[None, :], iy]
            nz, nx = world.ground.shape
            gz = np.minimum(
                ((np.arange(nz) + 0.5) * texel / LIGHT_STEP).astype(np.intp), ground.shape[0] - 1
            )
            gx = np.minimum(
                ((np.arange(nx) + 0.5) * texel / LIGHT_STEP).astype(np.intp), ground.shape[1] - 1
            )
            base = self._base["ground"]
            out[:nx, base : base + nz] = ground[gz[None, :], gx[:, None]]
            self._lamp_flat = out.reshape(-1)
        return self._lamp_flat

    def _background(self, cam: Camera, lighting: Lighting) -> dict[str, Any]:
        import cv2

        H, W, half = self.height, self.width, self.half
        world = self.world
        rx, rz = self._rays(cam)
        seg = self._segments(cam, rx, rz, lighting)
        n = seg["n"]
        # The block a pixel sees = the number of block tops below it in its column (blocks
        # hidden behind nearer ones share the top row of those and are never selected).
        bound = np.float32(self.cy - 0.5) - np.float32(self.f) * seg["top"][:n]
        c = np.clip(np.ceil(bound), 0, H).astype(np.int32)
        counts = np.bincount((c * W + self._cols).ravel(), minlength=(H + 1) * W)
        integral = cv2.integral(counts.reshape(H + 1, W)[:H].astype(np.uint8))
        below = integral[1:, 1:] - integral[1:, :-1]  # blocks whose top row is <= this row
        k = ((n - below) * W + self._cols).astype(np.intp)  # intp: no index conversions
        t = seg["t"].ravel()[k]
        y = t * self.m[:, None]
        y += np.float32(cam.height)
        up, down = slice(0, half), slice(half, H)
        sky_up = t[up] >= FAR / 2
        ground_dn = y[down] < 0
        yc = np.clip(y, 0.0, world.config.max_height - 0.01)
        idx = (yc * np.float32(1.0 / world.texel)).astype(np.intp)
        idx *= self._stride
        idx += seg["base"].ravel()[k]
        # Ground (lower half): where the ray meets height 0.
        tg = (-cam.height * self.inv_m[down])[:, None]
        xg = tg * rx[None, :]
        xg += np.float32(cam.x)
        zg = tg * rz[None, :]
        zg += np.float32(cam.z)
        inv_tex = np.float32(1.0 / world.texel)
        gz = np.clip((zg - np.float32(world.z_start)) * inv_tex, 0, world.ground.shape[0] - 1)
        gx = np.clip((xg + np.float32(world.ground_half)) * inv_tex, 0, world.ground.shape[1] - 1)
        gidx = gx.astype(np.intp) * self._stride
        gidx += gz.astype(np.intp)
        gidx += self._base["ground"]
        np.copyto(idx[down], gidx, where=ground_dn)
        # Sky (upper half): a panorama indexed by azimuth and slope.
        az = np.arctan2(rx, rz)
        scol = (((az / (2 * np.pi) + 0.5) * SKY_COLS).astype(np.int32) % SKY_COLS)[None, :]
        np.copyto(idx[up], self._sky_rows + scol, where=sky_up)
        tex = self._flat[idx]
        r8, g8, b8, alpha = cv2.split(tex.view(np.uint8).reshape(H, W, 4))
        albedo = np.empty((3, H, W), np.float32)
        albedo[0], albedo[1], albedo[2] = r8, g8, b8
        depth = t
        np.copyto(depth[down], np.broadcast_to(tg, ground_dn.shape), where=ground_dn)
        # Light planes: ambient, direct (sun + headlights), street lamps, self-emission.
        light = np.zeros((4, H, W), np.float32)
        amb = light[0]
        np.take(seg["amb"].ravel(), k, out=amb)
        np.copyto(amb[down], 1.0, where=ground_dn)
        direct = light[1]
        if lighting.sun_strength > 0:
            np.take(seg["sunf"].ravel(), k, out=direct)
            if lighting.shadows:
                direct *= y >= seg["thr"].ravel()[k]
            gsun = np.float32(max(float(lighting.sun_dir[1]), 0.0))
            if lighting.shadows and abs(lighting.sun_dir[0]) >= 0.05:
                sun_side = world.sides[1] if lighting.sun_dir[0] > 0 else world.sides[0]
                lit = self._shadow_height(sun_side, xg, zg, lighting.sun_dir) < 0
                np.copyto(direct[down], gsun, where=ground_dn & lit)
                np.copyto(direct[down], 0.0, where=ground_dn & ~lit)
            else:
                np.copyto(direct[down], gsun, where=ground_dn)
            direct *= np.float32(lighting.sun_strength)
        if lighting.headlight > 0:
            q = (rx * rx + rz * rz)[None, :]
            dist2 = depth * depth
            dist2 *= q + self.m[:, None] ** 2
            np.maximum(dist2, 0.5, out=dist2)
            cosf = seg["hc"].ravel()[k]
            # The road sees the lamps at a grazing angle; a floor stands in for its forward
            # scattering (wet or worn asphalt is brighter towards the car than Lambert says).
            road_cos = np.maximum(HEADLIGHT_HEIGHT / np.sqrt(dist2[down]), 0.1)
            np.copyto(cosf[down], road_cos, where=ground_dn)
            cosf *= self.beam
            cosf /= dist2
            cosf *= np.float32(lighting.headlight)
            direct += _soft_cap(cosf)
        if lighting.lamps > 0:
            light[2] = self._lamp_texture()[idx]
        glow = light[3]
        glow[up] = sky_up
        if lighting.window_fraction > 0:
            lit_lut, strength_lut = _window_luts(lighting)
            lit = cv2.LUT(alpha, lit_lut).view(bool)
            lit[down] &= ~ground_dn
            lit[up] &= ~sky_up
            strength = cv2.LUT(alpha, strength_lut).astype(np.float32)
            strength *= np.float32(1 / 255)
            np.copyto(glow, strength, where=lit)
            for ch in range(3):
                np.copyto(albedo[ch], np.float32(255 * lighting.window_colour[ch]), where=lit)
        if lighting.snow > 0 or lighting.leaves > 0:
            self._season_ground(albedo, alpha, ground_dn, xg, zg, lighting)
        return {
            "albedo": albedo,
            "depth": depth,
            "light": light,
            "rx": rx,
            "rz": rz,
            "irx": _safe_inverse(rx),
            "irz": _safe_inverse(rz),
        }

    def _season_ground(self, albedo, alpha, ground_dn, xg, zg, lighting) -> None:
        """Snow on sidewalks and road edges (winter), fallen leaves on sidewalks (autumn)."""
        down = slice(self.half, self.height)
        mat = alpha[down]
        # Coverage: a smooth field of the world position (stable across a traversal's frames).
        ph = np.float32(lighting.window_seed % 97)
        noise = 0.5 + 0.25 * (
            np.sin(xg * 2.3 + np.sin(zg * 0.9 + ph) * 2.0) + np.sin(zg * 1.7 + xg * 0.6 + ph)
        )
        noise = noise.astype(np.float32)
        edge = np.abs(xg) > self.world.config.road_half_width - 0.9
        walk = ground_dn & (mat >= 2)
        if lighting.snow > 0:
            cover = (walk | (ground_dn & edge)) & (noise < 0.35 + 0.6 * lighting.snow)
            wet = ground_dn & ~walk & ~edge
            snow = (150.0 + 70.0 * noise).astype(np.float32)
            for ch in range(3):
                a = albedo[ch, down]
                a[wet] *= 0.8
                np.copyto(a, snow, where=cover)
        if lighting.leaves > 0:
            leaf = walk & (noise < 0.25 * lighting.leaves)
            for ch in range(3):
                np.copyto(
                    albedo[ch, down], (140.0, 70.0, 20.0)[ch] * (0.7 + 0.6 * noise), where=leaf
                )

    # ---- objects ------------------------------------------------------------------------------
    def _objects(self, g, cam: Camera, lighting: Lighting, occluders: Boxes | None) -> None:
        world = self.world
        z_lo, z_hi = cam.z + 0.3, cam.z + self.object_distance
        i0 = int(np.searchsorted(world.boxes[:, 4], z_lo - 30.0))
        i1 = int(np.searchsorted(world.boxes[:, 4], z_hi))
        sel = np.arange(i0, i1)
        sel = sel[world.boxes[sel, 5] > z_lo]
        if world.crowns.size and lighting.crowns:
            cr = world.crowns
            ok = np.flatnonzero((cr[:, 2] + cr[:, 5] > z_lo) & (cr[:, 2] - cr[:, 5] < z_hi))
            if ok.size:
                self._ellipsoids(
                    g, cam, lighting, cr[ok], world.crown_colour[ok] * lighting.leaf_tint
                )
        parts = [
            Boxes(
                world.boxes[sel],
                world.box_colour[sel],
                world.box_pattern[sel],
                world.box_seed[sel],
                np.zeros(sel.size, np.int8),
            )
        ]
        if occluders is not None and len(occluders.bounds):
            facing = (
                occluders.facing
                if occluders.facing is not None
                else np.zeros(len(occluders.bounds), np.int8)
            )
            parts.append(
                Boxes(occluders.bounds, occluders.colour, occluders.pattern, occluders.seed, facing)
            )
        boxes = Boxes(
            *(
                np.concatenate([getattr(p, k) for p in parts])
                for k in ("bounds", "colour", "pattern", "seed", "facing")
            )
        )
        if len(boxes.bounds):
            self._boxes(g, cam, lighting, boxes)

    def _pairs(self, cam: Camera, bounds: np.ndarray):
        """Screen rectangles of world boxes ``(n, 6)`` and every (box, pixel) pair inside them.

        Returns ``(box, rows, cols)`` flat arrays (empty when nothing is on screen).
        """
        x0, x1, y0, y1, z0, z1 = bounds.astype(np.float64).T
        z0 = np.maximum(z0, cam.z + 0.3)  # the part behind the image plane is never seen
        c, s = math.cos(cam.yaw), math.sin(cam.yaw)
        xs = np.stack([x0, x1], 1)[:, :, None] - cam.x
        zs = np.stack([z0, z1], 1)[:, None, :] - cam.z
        Z = (xs * s + zs * c).reshape(-1, 4)
        X = (xs * c - zs * s).reshape(-1, 4)
        behind = (Z <= 0.05).any(axis=1)
        Zs = np.maximum(Z, 0.05)
        u = self.cx + self.f * X / Zs
        vt = self.cy - self.f * (y1 - cam.height)[:, None] / Zs
        vb = self.cy - self.f * (y0 - cam.height)[:, None] / Zs
        u0 = np.clip(np.floor(u.min(1)), 0, self.width).astype(np.int64)
        u1 = np.clip(np.ceil(u.max(1)) + 1, 0, self.width).astype(np.int64)
        v0 = np.clip(np.floor(np.minimum(vt, vb).min(1)), 0, self.height).astype(np.int64)
        v1 = np.clip(np.ceil(np.maximum(vt, vb).max(1)) + 1, 0, self.height).astype(np.int64)
        u0[behind], u1[behind], v0[behind], v1[behind] = 0, self.width, 0, self.height
        ok = (z1 > z0) & (u1 > u0) & (v1 > v0)
        width = np.where(ok, u1 - u0, 0)
        area = width * np.where(ok, v1 - v0, 0)
        total = int(area.sum())
        if total == 0:
            empty = np.zeros(0, np.int64)
            return empty, empty, empty
        box = np.repeat(np.arange(area.size), area)
        local = np.arange(total) - np.repeat(np.cumsum(area) - area, area)
        w = width[box]
        return box, v0[box] + local // w, u0[box] + local % w

    def _nearest(self, g, t, rows, cols):
        """Of candidate hits, the nearest per pixel that is in front of the depth buffer."""
        flat = rows * self.width + cols
        front = (t > 0.05) & (t < g["depth"].ravel()[flat])
        idx = np.flatnonzero(front)
        if idx.size == 0:
            return idx
        order = idx[np.argsort(t[idx], kind="stable")]
        _, first = np.unique(flat[order], return_index=True)
        return order[first]

    def _write(self, g, rows, cols, t, albedo, ambient, direct, lamp_scale, glow) -> None:
        """Write hit pixels ``(rows, cols)`` into the G-buffer (albedo in 0..255)."""
        g["depth"][rows, cols] = t
        for ch in range(3):
            g["albedo"][ch, rows, cols] = albedo[ch]
        light = g["light"]
        light[0, rows, cols] = ambient
        light[1, rows, cols] = direct
        light[2, rows, cols] *= lamp_scale
        light[3, rows, cols] = glow

    def _direct(self, lighting, nx, ny, nz, rx, m, rz, t, rows, cols):
        """Sun plus headlight irradiance on surfaces with normals ``n`` hit at depth ``t``."""
        sun = lighting.sun_dir
        out = np.zeros(t.shape, np.float32)
        if lighting.sun_strength > 0:
            out += np.maximum(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0) * lighting.sun_strength
        if lighting.headlight > 0:
            r2 = rx * rx + m * m + rz * rz
            cos = np.abs(nx * rx + ny * m + nz * rz) / np.sqrt(r2)
            out += _soft_cap(
                lighting.headlight * self.beam[rows, cols] * cos / np.maximum(t * t * r2, 0.5)
            )
        return out

    def _boxes(self, g, cam, lighting, boxes: Boxes) -> None:
        """All boxes in one pass over their (box, pixel) pairs: slab test, nearest hit, shading."""
        box, rows, cols = self._pairs(cam, boxes.bounds)
        if box.size == 0:
            return
        n = len(boxes.bounds)
        facing = boxes.facing if boxes.facing is not None else np.zeros(n, np.int8)
        b = boxes.bounds.astype(np.float32)[box]
        irx, irz, im = g["irx"][cols], g["irz"][cols], self.inv_m[rows]
        tx0, tx1 = (b[:, 0] - cam.x) * irx, (b[:, 1] - cam.x) * irx
        tz0, tz1 = (b[:, 4] - cam.z) * irz, (b[:, 5] - cam.z) * irz
        ty0, ty1 = (b[:, 2] - cam.height) * im, (b[:, 3] - cam.height) * im
        txn, tzn, tyn = np.minimum(tx0, tx1), np.minimum(tz0, tz1), np.minimum(ty0, ty1)
        t_near = np.maximum(np.maximum(txn, tzn), tyn)
        t_far = np.minimum(
            np.minimum(np.maximum(tx0, tx1), np.maximum(tz0, tz1)), np.maximum(ty0, ty1)
        )
        t_near[t_near > t_far] = -1.0
        win = self._nearest(g, t_near, rows, cols)
        if win.size == 0:
            return
        t, rows, cols, b, box = t_near[win], rows[win], cols[win], b[win], box[win]
        txn, tzn, tyn = txn[win], tzn[win], tyn[win]
        rx, rz, m = g["rx"][cols], g["rz"][cols], self.m[rows]
        face_y = tyn >= np.maximum(txn, tzn)
        face_x = (txn >= tzn) & ~face_y
        face_z = ~face_x & ~face_y
        nx = np.where(face_x, -np.sign(rx), 0.0).astype(np.float32)
        ny = np.where(face_y, -np.sign(m), 0.0).astype(np.float32)
        nz = np.where(face_z, -np.sign(rz), 0.0).astype(np.float32)
        sx = np.clip((cam.x + t * rx - b[:, 0]) / np.maximum(b[:, 1] - b[:, 0], 1e-3), 0, 1)
        sy = np.clip((cam.height + t * m - b[:, 2]) / np.maximum(b[:, 3] - b[:, 2], 1e-3), 0, 1)
        sz = np.clip((cam.z + t * rz - b[:, 4]) / np.maximum(b[:, 5] - b[:, 4], 1e-3), 0, 1)
        along = np.where(face_x, sz, sx)
        alb, glow = _box_patterns(
            boxes.pattern[box],
            boxes.seed[box].astype(np.int64),
            boxes.colour[box],
            along,
            sy,
            face_x,
            face_y,
            facing[box],
            nz,
            lighting,
        )
        direct = self._direct(lighting, nx, ny, nz, rx, m, rz, t, rows, cols)
        self._write(g, rows, cols, t, alb, 0.8, direct, 0.3, glow)

    def _ellipsoids(self, g, cam, lighting, e: np.ndarray, colour: np.ndarray) -> None:
        """Tree crowns: ray-ellipsoid intersection over all (crown, pixel) pairs."""
        c, r = e[:, :3].astype(np.float32), e[:, 3:].astype(np.float32)
        box, rows, cols = self._pairs(
            cam,
            np.stack(
                [
                    c[:, 0] - r[:, 0],
                    c[:, 0] + r[:, 0],
                    c[:, 1] - r[:, 1],
                    c[:, 1] + r[:, 1],
                    c[:, 2] - r[:, 2],
                    c[:, 2] + r[:, 2],
                ],
                axis=1,
            ),
        )
        if box.size == 0:
            return
        cb, rb = c[box], r[box]
        ox = (cam.x - cb[:, 0]) / rb[:, 0]
        oy = (cam.height - cb[:, 1]) / rb[:, 1]
        oz = (cam.z - cb[:, 2]) / rb[:, 2]
        dx, dy, dz = g["rx"][cols] / rb[:, 0], self.m[rows] / rb[:, 1], g["rz"][cols] / rb[:, 2]
        qa = dx * dx + dy * dy + dz * dz
        qb = 2 * (ox * dx + oy * dy + oz * dz)
        disc = qb * qb - 4 * qa * (ox * ox + oy * oy + oz * oz - 1.0)
        t = np.where(disc > 0, (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa), -1.0)
        px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz  # hit on the unit sphere
        # Leaf clumps: smooth blobs over the crown; gaps open between clumps near the rim.
        ph = cb[:, 2]
        blob = np.sin(px * 7.0 + ph) * np.sin(py * 6.0 + cb[:, 0]) * np.sin(pz * 8.0 + 1.7 * ph)
        clump = (0.5 + 0.5 * blob).astype(np.float32)
        t[(clump < 0.3) & (np.abs(pz) < 0.45)] = -1.0
        win = self._nearest(g, t, rows, cols)
        if win.size == 0:
            return
        t, rows, cols, clump, box = t[win], rows[win], cols[win], clump[win], box[win]
        shade = 0.55 + 0.45 * clump
        alb = [255.0 * colour[box, ch] * shade for ch in range(3)]
        direct = self._direct(
            lighting,
            px[win],
            py[win],
            pz[win],
            g["rx"][cols],
            self.m[rows],
            g["rz"][cols],
            t,
            rows,
            cols,
        ) * (0.5 + 0.5 * clump)
        self._write(g, rows, cols, t, alb, 0.7 * shade, direct, 0.5, 0.0)

    # ---- lighting -----------------------------------------------------------------------------
    def _shade(self, g, lighting: Lighting) -> np.ndarray:
        import cv2

        light, albedo = g["light"], g["albedo"]
        rgb = np.empty_like(albedo)
        lamp = np.asarray(lighting.lamp_colour, np.float32) * np.float32(lighting.lamps)
        for ch in range(3):
            # irradiance = ambient + direct + lamps + self-emission, each with its colour
            out = rgb[ch]
            np.multiply(light[0], np.float32(lighting.ambient[ch] / 255.0), out=out)
            if lighting.sun_strength > 0 or lighting.headlight > 0:
                cv2.scaleAdd(light[1], float(lighting.direct_colour[ch] / 255.0), out, dst=out)
            if lighting.lamps > 0:
                cv2.scaleAdd(light[2], float(lamp[ch] / 255.0), out, dst=out)
            cv2.scaleAdd(light[3], float(lighting.glow_gain / 255.0), out, dst=out)
            out *= albedo[ch]
        if lighting.haze_distance > 0:
            depth = g["depth"]
            haze = np.exp(depth * np.float32(-1.0 / lighting.haze_distance))
            haze[depth >= FAR / 2] = 1.0
            hc = np.asarray(lighting.haze_colour, np.float32)[:, None, None]
            rgb -= hc
            rgb *= haze
            rgb += hc
        return rgb


def _window_luts(lighting: Lighting) -> tuple[np.ndarray, np.ndarray]:
    """Per window id (alpha 1..255): lit or not this traversal, and its brightness (uint8 LUTs).
    Id 255 (shop windows) is always lit."""
    a = np.arange(256)
    hashed = (a * 131 + lighting.window_seed * 71) & 255
    lit = (a > 0) & ((hashed < lighting.window_fraction * 256) | (a == 255))
    strength = 255 * (0.55 + 0.45 * ((a * 37) & 15) / 16.0)
    return lit.astype(np.uint8), np.clip(strength, 0, 255).astype(np.uint8)


def _safe_inverse(v: np.ndarray) -> np.ndarray:
    out = np.where(np.abs(v) < 1e-9, np.float32(1e-9), v)
    return (1.0 / out).astype(np.float32)


def _soft_cap(irradiance: np.ndarray, knee: float = 2.5) -> np.ndarray:
    """Headlight irradiance compressed above ``knee`` (what a camera's exposure and the lamps'
    real vertical cut-off do to surfaces right in front of the car)."""
    return irradiance / (1.0 + irradiance * np.float32(1.0 / knee))


def _hash01(seed: np.ndarray, k: int | np.ndarray) -> np.ndarray:
    """Deterministic integer hash of ``(seed, k)`` mapped to [0, 1) (same on every machine)."""
    h = (
        np.asarray(seed, np.int64) * 0x9E3779B1 + np.asarray(k, np.int64) * 0x85EBCA77
    ) & 0xFFFFFFFF
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
    h ^= h >> 12
    return (h & 0xFFFF).astype(np.float32) / np.float32(65536.0)


def _box_patterns(pattern, seed, colour, s, t, face_x, face_y, facing, nz, lighting):
    """Albedo planes (0..255) and self-emission of box faces from their patterns, vectorized over
    hit pixels. ``s, t`` are coordinates on the visible face in 0..1."""
    alb = [colour[:, ch].astype(np.float32).copy() for ch in range(3)]
    glow = np.zeros(s.shape, np.float32)
    night = np.float32(lighting.night_lights)
    end_face = ~face_x & ~face_y

    def paint(mask, rgb):
        for ch in range(3):
            value = rgb[ch] if np.ndim(rgb[ch]) == 0 else rgb[ch][mask]
            alb[ch][mask] = value

    m = pattern == PATTERN_SIGN
    if m.any():
        kind = seed % 4
        border = (s < 0.08) | (s > 0.92) | (t < 0.08) | (t > 0.92)
        sym = np.select(
            [kind == 0, kind == 1, kind == 2],
            [
                (np.abs(t - 0.5) < 0.12) & (s > 0.2) & (s < 0.8),
                (np.abs(s - 0.5) < 0.12) & (t > 0.2) & (t < 0.8),
                (s - 0.5) ** 2 + (t - 0.5) ** 2 < 0.06,
            ],
            (np.abs(s - t) < 0.1) & (s > 0.15) & (s < 0.85),
        )
        paint(m & (border | sym) & end_face, (0.85, 0.85, 0.85))
        paint(m & ~end_face, (0.35, 0.35, 0.35))  # the back and edges are grey metal
    m = pattern == PATTERN_BILLBOARD
    if m.any():
        cell = np.minimum((s * 3).astype(np.int64), 2) + 3 * (t > 0.5)
        rgb = [0.05 + 0.85 * _hash01(seed, cell * 3 + ch) for ch in range(3)]
        paint(m & end_face, rgb)
        glow[m & end_face] = 0.6 * night
    m = pattern == PATTERN_LAMP
    if m.any():
        glow[m] = 4.0 * night
    m = pattern == PATTERN_LIGHTS
    if m.any():
        on = (seed >> 3) % 3
        front = m & end_face
        for k, (centre, rgb) in enumerate(
            ((0.8, (0.9, 0.1, 0.05)), (0.5, (0.95, 0.6, 0.05)), (0.2, (0.1, 0.9, 0.3)))
        ):
            dot = front & (np.abs(s - 0.5) < 0.3) & (np.abs(t - centre) < 0.1)
            lit = dot & (on == k)
            paint(dot & ~lit, tuple(0.25 * c for c in rgb))
            paint(lit, rgb)
            glow[lit] = 1.5 + 3.0 * night
    m = pattern == PATTERN_VEHICLE
    if m.any():
        glass = m & (t > 0.58) & (t < 0.9) & ~face_y & (s > 0.06) & (s < 0.94)
        wheels = m & face_x & (t < 0.22) & ((np.abs(s - 0.18) < 0.09) | (np.abs(s - 0.82) < 0.09))
        bumper = m & (t < 0.12) & ~face_x
        paint(glass, (0.06, 0.06, 0.07))
        paint(wheels | bumper, (0.04, 0.04, 0.04))
        # Rear lights (red) towards the camera on vehicles driving away; headlamps on oncoming.
        lamps = m & end_face & (t > 0.35) & (t < 0.5) & ((s < 0.16) | (s > 0.84)) & (facing != 0)
        toward = nz < 0
        rear = lamps & (facing > 0) & toward
        head = lamps & (facing < 0) & toward
        paint(rear, (0.9, 0.05, 0.03))
        paint(head, (1.0, 0.95, 0.85))
        glow[rear] = 3.0 * night
        glow[head] = 12.0 * night
    m = pattern == PATTERN_PEDESTRIAN
    if m.any():
        shirt = [0.05 + 0.75 * _hash01(seed, 10 + ch) for ch in range(3)]
        trousers = [0.03 + 0.32 * _hash01(seed, 20 + ch) for ch in range(3)]
        paint(m & (t > 0.86), (0.55, 0.4, 0.3))
        paint(m & (t <= 0.86) & (t >= 0.47), shirt)
        paint(m & (t < 0.47), trousers)
    return [a * np.float32(255.0) for a in alb], glow
