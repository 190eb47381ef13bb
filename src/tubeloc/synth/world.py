"""The procedural street: building segments with facade textures, the ground map, street objects.

World axes (metres): ``x`` lateral (right of the direction of travel is positive), ``height`` up,
``z`` along the route. The street runs along ``z``; the road is centred on ``x = 0``. Each side of
the street is a sequence of *segments* ``[z0, z1)``: a building whose facade plane stands at
``|x| = setback`` and rises to ``height``, or a gap (side street, alley) whose far facade stands
tens of metres back. Facade appearance is stored in one texture *atlas* per side, indexed by
height row and along-route column (``texel`` metres per texel), so rendering is a gather.

Places are made distinctive by what varies along the street (building widths, heights, setbacks,
colours, shop signs, gaps, crossings, trees, road signs, billboards) and perceptually aliased by
what repeats (a few window styles and wall colours are shared by all buildings, lamps stand at a
fixed spacing, the road looks the same everywhere) — as on real streets.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

# Wall colours (linear-ish RGB albedo): plaster, brick, ochre, stone, pastel... (chosen by eye).
_WALL_COLOURS = np.array(
    [
        [0.62, 0.55, 0.44],
        [0.70, 0.68, 0.64],
        [0.50, 0.22, 0.16],
        [0.66, 0.48, 0.25],
        [0.78, 0.76, 0.70],
        [0.45, 0.52, 0.60],
        [0.48, 0.50, 0.42],
        [0.36, 0.27, 0.21],
        [0.72, 0.50, 0.42],
        [0.74, 0.68, 0.52],
        [0.40, 0.40, 0.42],
        [0.60, 0.35, 0.28],
    ],
    np.float32,
)
# Saturated colours of shop signs, road signs and billboards.
_SIGN_COLOURS = np.array(
    [
        [0.08, 0.22, 0.65],
        [0.72, 0.08, 0.08],
        [0.90, 0.72, 0.08],
        [0.08, 0.48, 0.22],
        [0.88, 0.88, 0.86],
        [0.55, 0.12, 0.55],
        [0.95, 0.45, 0.05],
        [0.05, 0.05, 0.06],
        [0.10, 0.60, 0.70],
    ],
    np.float32,
)

PATTERN_PLAIN, PATTERN_SIGN, PATTERN_LAMP, PATTERN_LIGHTS, PATTERN_BILLBOARD = 0, 1, 2, 3, 4
PATTERN_VEHICLE, PATTERN_PEDESTRIAN = 5, 6


@dataclass(frozen=True)
class WorldConfig:
    """How the street is generated (all lengths in metres; values chosen by eye so that the
    street looks plausible at 640 x 480 and place recognition is hard but possible)."""

    road_half_width: float = 3.5  # half the carriageway: two 3.5 m lanes (common urban width)
    sidewalk_width: float = 3.0  # kerb to the building line
    building_width: tuple[float, float] = (7.0, 24.0)  # range of one building's frontage
    floors: tuple[int, int] = (2, 7)  # range of storeys above the ground floor
    floor_height: tuple[float, float] = (2.9, 3.5)  # range of storey heights
    setbacks: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.8, 2.0, 4.0)  # extra setback, drawn
    n_styles: int = 6  # window styles shared by all buildings (the source of aliasing)
    n_colours: int = 8  # wall colours in use (of 12), shared by all buildings
    crossing_spacing: tuple[float, float] = (80.0, 190.0)  # distance between side streets
    crossing_width: tuple[float, float] = (9.0, 15.0)  # width of a side street
    alley_probability: float = 0.08  # chance that a building is followed by a narrow gap
    far_setback: float = 38.0  # facade line seen through gaps and side streets
    tree_block_probability: float = 0.35  # chance that a block between crossings has trees
    tree_spacing: float = 9.0  # between trees of a row (jittered)
    lamp_spacing: float = 30.0  # street lamps per side (fixed spacing: repeats like real ones)
    sign_spacing: tuple[float, float] = (30.0, 100.0)  # between road signs (random)
    billboard_probability: float = 0.3  # chance per block of a billboard
    texel: float = 0.1  # facade and ground texture resolution
    max_height: float = 30.0  # tallest facade the atlas can hold

    def __post_init__(self) -> None:
        if self.texel <= 0 or self.texel > 1:
            raise ValueError(f"texel must be in (0, 1] m, got {self.texel}")
        if not 1 <= self.n_styles <= 64:
            raise ValueError(f"n_styles must be in 1..64, got {self.n_styles}")
        if not 1 <= self.n_colours <= len(_WALL_COLOURS):
            raise ValueError(f"n_colours must be in 1..{len(_WALL_COLOURS)}, got {self.n_colours}")
        for name in (
            "building_width",
            "floors",
            "floor_height",
            "crossing_spacing",
            "crossing_width",
            "sign_spacing",
        ):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must be 0 < low <= high, got {(lo, hi)}")


@dataclass
class Side:
    """One side of the street (``sign`` = -1 left, +1 right).

    Attributes:
        z0, z1: ``(n,) float32`` segment extents along the route.
        setback: ``(n,) float32`` distance of the facade plane from the road centre line.
        height: ``(n,) float32`` facade height.
        col0, ncols: ``(n,) int32`` atlas column of ``z0`` and the segment's width in columns.
        atlas: ``(rows, cols) uint32`` packed RGBA texels (alpha = window id, 0 = wall).
        atlas_far: the same, 4x coarser (used for distant facades, against aliasing).
        height_lut, setback_lut: ``(n_lut,) float32`` height and setback every ``lut_step`` m.
    """

    sign: int
    z0: np.ndarray
    z1: np.ndarray
    setback: np.ndarray
    height: np.ndarray
    col0: np.ndarray
    ncols: np.ndarray
    atlas: np.ndarray
    atlas_far: np.ndarray
    height_lut: np.ndarray
    setback_lut: np.ndarray


@dataclass
class World:
    """A generated street (see the module docstring for axes).

    Attributes:
        config: the :class:`WorldConfig` it was built from.
        z_start, z_end: along-route extent of the generated content.
        sides: ``(left, right)``.
        ground: ``(nz, nx) uint32`` packed RGBA ground texture, rows along ``z`` from ``z_start``,
            columns across ``x`` from ``-ground_half`` (``texel`` m each); alpha = material
            (0 road, 1 marking, 2 kerb/sidewalk, 3 cross street).
        boxes: ``(n, 6) float32`` static boxes ``x0, x1, y0, y1, z0, z1`` (poles, signs, ...).
        box_colour: ``(n, 3) float32``; box_pattern: ``(n,) int8``; box_seed: ``(n,) int32``.
        crowns: ``(m, 6) float32`` tree crowns as ellipsoids ``cx, cy, cz, rx, ry, rz``.
        lamps: ``(k, 3) float32`` light positions ``x, y, z`` of the street lamps.
        crossings: ``(c, 2) float32`` side-street extents along ``z``.
    """

    config: WorldConfig
    seed: int
    z_start: float
    z_end: float
    sides: tuple[Side, Side]
    ground: np.ndarray
    ground_half: float
    boxes: np.ndarray
    box_colour: np.ndarray
    box_pattern: np.ndarray
    box_seed: np.ndarray
    crowns: np.ndarray
    crown_colour: np.ndarray
    lamps: np.ndarray
    crossings: np.ndarray
    lut_step: float = 0.25
    _light_cache: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def texel(self) -> float:
        return self.config.texel

    def lamp_maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Irradiance of all street lamps (unit intensity) on the ground and on both facades.

        Returns:
            ``(ground, left, right)`` float32 maps at :data:`LIGHT_STEP` m: ground ``(nz, nx)``
            over ``x`` in ``[-ground_half, ground_half]``; facades ``(nz, ny)`` over height.
            Computed once per world (night and dusk need them) and cached.
        """
        if "ground" not in self._light_cache:
            self._light_cache.update(_lamp_maps(self))
        c = self._light_cache
        return c["ground"], c["left"], c["right"]


LIGHT_STEP = 0.25  # resolution of the precomputed lamp light maps (m)


def pack_rgba(rgb: np.ndarray, alpha: np.ndarray | int = 0) -> np.ndarray:
    """``(..., 3) float`` in [0, 1] plus ``alpha`` (0..255) → ``(...) uint32`` RGBA (R lowest)."""
    q = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint32)
    a = np.asarray(alpha, np.uint32)
    return q[..., 0] | (q[..., 1] << 8) | (q[..., 2] << 16) | (a << 24)


def build_world(config: WorldConfig, z_start: float, z_end: float, seed: int) -> World:
    """Generate the street between ``z_start`` and ``z_end`` (deterministic in ``seed``).

    Raises:
        ValueError: ``z_end <= z_start``.
    """
    if not z_end > z_start:
        raise ValueError(f"z_end ({z_end}) must exceed z_start ({z_start})")
    rng = np.random.default_rng([seed, 0x57EE7])
    cfg = config
    colours = _WALL_COLOURS[rng.permutation(len(_WALL_COLOURS))[: cfg.n_colours]]
    styles = [_make_style(rng) for _ in range(cfg.n_styles)]
    crossings = _crossings(cfg, z_start, z_end, rng)
    left = _make_side(cfg, -1, z_start, z_end, crossings, colours, styles, rng)
    right = _make_side(cfg, 1, z_start, z_end, crossings, colours, styles, rng)
    sides = (left, right)
    ground, ground_half = _make_ground(cfg, z_start, z_end, crossings, rng)
    boxes, colour, pattern, bseed, crowns, crown_colour, lamps = _make_objects(
        cfg, z_start, z_end, crossings, rng
    )
    log.debug(
        "world %.0f..%.0f m: %d + %d segments, %d boxes, %d crowns",
        z_start,
        z_end,
        sides[0].z0.size,
        sides[1].z0.size,
        len(boxes),
        len(crowns),
    )
    return World(
        cfg,
        seed,
        float(z_start),
        float(z_end),
        sides,
        ground,
        ground_half,
        boxes,
        colour,
        pattern,
        bseed,
        crowns,
        crown_colour,
        lamps,
        crossings,
    )


# ---- layout -----------------------------------------------------------------------------------


def _crossings(cfg: WorldConfig, z_start: float, z_end: float, rng: np.random.Generator):
    out = []
    z = z_start + rng.uniform(0.3, 1.0) * cfg.crossing_spacing[0]
    while z < z_end:
        w = rng.uniform(*cfg.crossing_width)
        out.append((z, z + w))
        z += w + rng.uniform(*cfg.crossing_spacing)
    return np.array(out, np.float32).reshape(-1, 2)


@dataclass(frozen=True)
class _Style:
    bay: float  # window bay width
    win_w: float
    win_h: float
    sill: float
    frame: float  # frame width
    frame_colour: tuple[float, float, float]
    glass: tuple[float, float, float]
    balcony: bool
    shutters: bool
    cornice: float  # height of the band at each floor line (0 = none)


def _make_style(rng: np.random.Generator) -> _Style:
    bay = float(rng.uniform(1.8, 3.4))
    frame_colour = tuple(
        float(c)
        for c in rng.choice(
            [[0.85, 0.85, 0.82], [0.2, 0.18, 0.16], [0.45, 0.3, 0.2], [0.6, 0.62, 0.6]]
        )
    )
    glass = tuple(float(c) for c in np.array([0.16, 0.2, 0.25]) * rng.uniform(0.7, 1.3))
    return _Style(
        bay=bay,
        win_w=float(rng.uniform(0.45, 0.75) * bay),
        win_h=float(rng.uniform(1.1, 1.9)),
        sill=float(rng.uniform(0.6, 1.0)),
        frame=float(rng.choice([0.0, 0.1, 0.1, 0.2])),
        frame_colour=frame_colour,  # type: ignore[arg-type]
        glass=glass,  # type: ignore[arg-type]
        balcony=bool(rng.random() < 0.3),
        shutters=bool(rng.random() < 0.25),
        cornice=float(rng.choice([0.0, 0.2, 0.3])),
    )


def _make_side(cfg, sign, z_start, z_end, crossings, colours, styles, rng) -> Side:
    base = cfg.road_half_width + cfg.sidewalk_width
    segs: list[tuple[float, float, float, float, int]] = []  # z0, z1, setback, height, kind
    z = z_start
    ci = 0
    while z < z_end:
        if ci < len(crossings) and z >= crossings[ci, 0] - 1.0:
            z1 = float(crossings[ci, 1])
            segs.append((z, z1, cfg.far_setback, float(rng.uniform(8, 20)), 1))
            z = z1
            ci += 1
            continue
        width = float(rng.uniform(*cfg.building_width))
        limit = crossings[ci, 0] if ci < len(crossings) else np.inf
        if limit - (z + width) < cfg.building_width[0]:  # fill up to the crossing
            width = float(limit - z) if np.isfinite(limit) else width
        width = max(width, 1.0)
        n_floors = int(rng.integers(cfg.floors[0], cfg.floors[1] + 1))
        fh = float(rng.uniform(*cfg.floor_height))
        height = min(cfg.max_height - 0.5, 4.0 + n_floors * fh + 0.6)
        setback = base + float(rng.choice(cfg.setbacks))
        segs.append((z, z + width, setback, height, 0))
        z += width
        if rng.random() < cfg.alley_probability and z < limit - 6:
            w = float(rng.uniform(2.5, 5.0))
            segs.append((z, z + w, cfg.far_setback, float(rng.uniform(6, 16)), 1))
            z += w
    arr = np.array(segs, np.float64)
    seg_z0, seg_z1 = arr[:, 0], arr[:, 1]
    texel = cfg.texel
    col_edges = np.round((np.r_[seg_z0, seg_z1[-1]] - z_start) / texel).astype(np.int64)
    n_cols = int(col_edges[-1])
    n_rows = int(np.ceil(cfg.max_height / texel))
    rgb = np.zeros((n_rows, n_cols, 3), np.float32)
    alpha = np.zeros((n_rows, n_cols), np.uint8)
    for k, (_, _, _, height, kind) in enumerate(segs):
        c0, c1 = col_edges[k], col_edges[k + 1]
        if c1 <= c0:
            continue
        _draw_facade(rgb[:, c0:c1], alpha[:, c0:c1], height, kind == 1, colours, styles, rng, texel)
    atlas = pack_rgba(rgb, alpha)
    far = rgb[: n_rows // 4 * 4, : n_cols // 4 * 4]
    far = far.reshape(n_rows // 4, 4, n_cols // 4, 4, 3).mean(axis=(1, 3))
    atlas_far = pack_rgba(far, 0)
    lut_step = 0.25
    zl = z_start + (np.arange(int(np.ceil((z_end - z_start) / lut_step)) + 1) + 0.5) * lut_step
    idx = np.clip(np.searchsorted(seg_z1, zl, side="right"), 0, len(segs) - 1)
    return Side(
        sign=sign,
        z0=seg_z0.astype(np.float32),
        z1=seg_z1.astype(np.float32),
        setback=arr[:, 2].astype(np.float32),
        height=arr[:, 3].astype(np.float32),
        col0=col_edges[:-1].astype(np.int32),
        ncols=np.maximum(np.diff(col_edges), 1).astype(np.int32),
        atlas=atlas,
        atlas_far=atlas_far,
        height_lut=arr[idx, 3].astype(np.float32),
        setback_lut=arr[idx, 2].astype(np.float32),
    )


# ---- facade texture ---------------------------------------------------------------------------


def _rect(u, v, u0, u1, v0, v1):
    return (u >= u0) & (u < u1) & (v >= v0) & (v < v1)


def _draw_facade(rgb, alpha, height, far, colours, styles, rng, texel) -> None:
    """Paint one building facade into ``rgb`` ``(rows, cols, 3)`` (row 0 = ground)."""
    rows, cols = alpha.shape
    width = cols * texel
    u, v = np.meshgrid(
        (np.arange(cols, dtype=np.float32) + 0.5) * texel,
        (np.arange(rows, dtype=np.float32) + 0.5) * texel,
    )
    wall = colours[rng.integers(len(colours))] * np.float32(rng.uniform(0.85, 1.1))
    style = styles[rng.integers(len(styles))]
    inside = v < height
    # Plaster grain and weathering blotches (per building, so no two walls are identical).
    grain = rng.normal(1.0, 0.035, (rows, cols)).astype(np.float32)
    coarse = rng.normal(1.0, 0.06, (rows // 20 + 2, cols // 20 + 2)).astype(np.float32)
    import cv2

    blotch = cv2.resize(coarse, (cols, rows), interpolation=cv2.INTER_LINEAR)
    rgb[:] = wall * (grain * blotch)[..., None]
    if rng.random() < 0.3 and width > 10:  # two houses sharing one plot: vertical colour split
        split = float(rng.uniform(0.35, 0.65)) * width
        other = colours[rng.integers(len(colours))]
        rgb[:, u[0] >= split] = other * grain[:, u[0] >= split, None]
    ground_h = float(rng.uniform(3.4, 4.4))
    fh = float(rng.uniform(2.9, 3.5))
    n_bays = max(1, int((width - 0.8) // style.bay))
    off = (width - n_bays * style.bay) / 2
    bay_u = (u - off) / style.bay
    bay_i = np.floor(bay_u)
    in_bays = (bay_i >= 0) & (bay_i < n_bays)
    bu = (bay_u - bay_i) * style.bay  # position within the bay
    wx0 = (style.bay - style.win_w) / 2
    floor_i = np.floor((v - ground_h) / fh)
    fv = v - ground_h - floor_i * fh  # height within the storey
    upper = (v >= ground_h) & (v < height - 0.9)
    win = upper & in_bays & (bu >= wx0) & (bu < wx0 + style.win_w)
    win &= (fv >= style.sill) & (fv < style.sill + style.win_h)
    if style.frame > 0:
        fr = upper & in_bays & (bu >= wx0 - style.frame) & (bu < wx0 + style.win_w + style.frame)
        fr &= (fv >= style.sill - style.frame) & (fv < style.sill + style.win_h + style.frame)
        rgb[fr & ~win] = style.frame_colour
    if style.shutters:
        sh = upper & in_bays & (fv >= style.sill) & (fv < style.sill + style.win_h)
        sh &= ((bu >= wx0 - 0.45) & (bu < wx0)) | (
            (bu >= wx0 + style.win_w) & (bu < wx0 + style.win_w + 0.45)
        )
        rgb[sh] = _SIGN_COLOURS[rng.integers(len(_SIGN_COLOURS))] * 0.6
    if style.balcony:
        bal = upper & in_bays & (fv >= style.sill - 0.1) & (fv < style.sill + 0.35)
        bal &= (bu >= wx0 - 0.3) & (bu < wx0 + style.win_w + 0.3) & (floor_i % 2 == 0)
        rgb[bal] = np.float32(0.25) * wall + np.float32(0.1)
    # Glass: reflection gradient, and per window a random tint (curtains, blinds, open).
    wid = (floor_i * 37 + bay_i * 11 + rng.integers(0, 255)) % 251
    glass_tint = np.float32(1.0) + (0.6 * ((wid * 97) % 13 / 13.0 - 0.5)).astype(np.float32)
    grad = (0.8 + 0.5 * (fv - style.sill) / style.win_h).astype(np.float32)
    glass = np.asarray(style.glass, np.float32) * (glass_tint * grad)[..., None]
    rgb[win] = glass[win]
    alpha[win] = (1 + wid[win].astype(np.int64) % 254).astype(np.uint8)
    if style.cornice > 0:
        band = upper & (fv < style.cornice)
        rgb[band] *= 0.8
    # Ground floor: a shop (display windows, coloured sign band) or a house front with a door.
    gf = v < ground_h
    if not far and rng.random() < 0.5:
        sign_colour = _SIGN_COLOURS[rng.integers(len(_SIGN_COLOURS))]
        band = gf & (v >= ground_h - 0.9) & (v < ground_h - 0.15)
        rgb[band] = sign_colour
        # "Lettering": a few light blocks in the band, unique per shop.
        n_letters = int(rng.integers(3, 10))
        start = float(rng.uniform(0.3, max(0.4, width * 0.4)))
        for k in range(n_letters):
            lu = start + k * 0.45
            if lu + 0.3 > width:
                break
            rgb[_rect(u, v, lu, lu + 0.32, ground_h - 0.75, ground_h - 0.3) & band] = (
                _SIGN_COLOURS[4] if sign_colour.mean() < 0.5 else _SIGN_COLOURS[7]
            )
        disp = (
            gf
            & in_bays
            & (v >= 0.5)
            & (v < ground_h - 1.1)
            & (bu >= 0.15)
            & (bu < style.bay - 0.15)
        )
        shade = np.broadcast_to(
            (np.array([0.12, 0.13, 0.15], np.float32) * (0.8 + 0.5 * v / ground_h)[..., None]),
            rgb.shape,
        )
        rgb[disp] = shade[disp]
        alpha[disp] = 255  # shop windows: lit at night with the highest probability
    else:
        door_bay = int(rng.integers(n_bays))
        du = off + door_bay * style.bay + style.bay / 2
        door = _rect(u, v, du - 0.55, du + 0.55, 0.0, 2.3)
        rgb[door] = np.array([0.25, 0.15, 0.08], np.float32) * np.float32(rng.uniform(0.6, 1.4))
        gwin = gf & in_bays & (bu >= wx0) & (bu < wx0 + style.win_w) & (v >= 1.0) & (v < 2.4)
        gwin &= ~_rect(u, v, du - 1.0, du + 1.0, 0.0, 3.0)
        rgb[gwin] = style.glass
        alpha[gwin] = 128
    # Plinth and top cornice.
    rgb[v[:, 0] < 0.35] *= 0.7
    top = (v >= height - 0.5) & inside
    rgb[top[:, 0]] = wall * 0.75 + 0.08
    rgb[~inside[:, 0]] = 0.0
    alpha[~inside[:, 0]] = 0
    if far:  # seen through a gap, across a side street: less contrast, a little haze
        rgb[:] = rgb * 0.8 + 0.1


# ---- ground -----------------------------------------------------------------------------------


def _make_ground(cfg, z_start, z_end, crossings, rng):
    """Baked ground texture: asphalt with patches, lane markings, kerbs, sidewalks, crossings."""
    import cv2

    texel = cfg.texel
    half = cfg.road_half_width + cfg.sidewalk_width + max(cfg.setbacks) + 3.0
    nz = int(np.ceil((z_end - z_start) / texel))
    nx = int(np.ceil(2 * half / texel))
    z = (z_start + (np.arange(nz, dtype=np.float32) + 0.5) * texel)[:, None]
    x = (-half + (np.arange(nx, dtype=np.float32) + 0.5) * texel)[None, :]
    ax = np.abs(x)
    rh = cfg.road_half_width
    in_cross = np.zeros((nz, 1), bool)
    for c0, c1 in crossings:
        in_cross |= (z >= c0) & (z < c1)
    # Asphalt: grain, plus coarse patches and repairs that are unique along the route.
    grain = rng.normal(1.0, 0.08, (nz, nx)).astype(np.float32)
    patches = rng.normal(1.0, 0.12, (nz // 15 + 2, nx // 8 + 2)).astype(np.float32)
    patches = cv2.resize(patches, (nx, nz), interpolation=cv2.INTER_CUBIC)
    repair = (rng.random((nz // 40 + 2, nx // 25 + 2)) < 0.12).astype(np.float32)
    repair = cv2.resize(repair, (nx, nz), interpolation=cv2.INTER_NEAREST)
    asphalt = np.float32(0.16) * grain * patches * (1.0 - 0.3 * repair)
    rgb = np.repeat(asphalt[..., None], 3, axis=2)
    rgb *= np.array([1.0, 1.0, 1.04], np.float32)
    material = np.zeros((nz, nx), np.uint8)
    # Sidewalks (paving slabs) and kerbs, interrupted by side streets.
    walk = (ax >= rh) & ~in_cross
    slab = (np.mod(x, 0.6) < 0.04) | (np.mod(z, 0.6) < 0.04)
    paving = np.float32(0.42) * grain * np.where(slab, np.float32(0.75), np.float32(1.0))
    rgb[walk] = (paving[..., None] * np.array([1.0, 0.97, 0.92], np.float32))[walk]
    kerb = walk & (ax < rh + 0.18)
    rgb[kerb] = 0.6
    material[walk] = 2
    material[(ax >= rh) & in_cross] = 3
    # Lane markings: dashed centre line, continuous edge lines, zebra crossings, stop lines.
    marks = (ax < 0.07) & (np.mod(z, 9.0) < 3.0) & ~in_cross
    marks |= (np.abs(ax - (rh - 0.3)) < 0.07) & ~in_cross
    for c0 in crossings[:, 0]:
        zebra = (z >= c0 - 4.5) & (z < c0 - 1.5) & (ax < rh - 0.4) & (np.mod(x + 10.0, 1.0) < 0.5)
        stop = (z >= c0 - 6.0) & (z < c0 - 5.6) & (x > 0.1) & (x < rh - 0.3)
        marks |= zebra | stop
    wear = rng.uniform(0.75, 1.0, (nz, 1)).astype(np.float32)
    mk = np.float32(0.78) * wear * grain
    rgb[marks] = mk[marks][:, None]
    material[marks] = 1
    # Manholes: dark discs in the lanes.
    n_holes = int((z_end - z_start) / 35)
    for zc, xc in zip(
        rng.uniform(z_start, z_end, n_holes), rng.uniform(-rh + 0.8, rh - 0.8, n_holes), strict=True
    ):
        iz, ix = int((zc - z_start) / texel), int((xc + half) / texel)
        r = int(0.35 / texel)
        sl_z, sl_x = slice(max(iz - r, 0), iz + r + 1), slice(max(ix - r, 0), ix + r + 1)
        dz = z[sl_z] - zc
        dx = x[:, sl_x] - xc
        disc = dz * dz + dx * dx < 0.35**2
        rgb[sl_z, sl_x][disc] = 0.09
    return pack_rgba(rgb, material), float(half)


# ---- street objects ---------------------------------------------------------------------------


def _make_objects(cfg, z_start, z_end, crossings, rng):
    boxes: list[tuple[float, ...]] = []
    colour: list[tuple[float, ...]] = []
    pattern: list[int] = []
    seeds: list[int] = []
    crowns: list[tuple[float, ...]] = []
    crown_colour: list[tuple[float, ...]] = []
    lamps: list[tuple[float, float, float]] = []
    rh = cfg.road_half_width

    def add(b, c, p=PATTERN_PLAIN):
        boxes.append(tuple(float(v) for v in b))
        colour.append(tuple(float(v) for v in c))
        pattern.append(p)
        seeds.append(int(rng.integers(1 << 30)))

    def in_crossing(zc: float, margin: float = 1.0) -> bool:
        return bool(np.any((zc > crossings[:, 0] - margin) & (zc < crossings[:, 1] + margin)))

    pole = (0.33, 0.34, 0.35)
    # Street lamps: a pole, an arm over the road, a lamp head (emissive at night).
    for sign, phase in ((1, 0.0), (-1, 0.5)):
        zc = z_start + phase * cfg.lamp_spacing + 5.0
        while zc < z_end:
            if not in_crossing(zc, 2.0):
                px = sign * (rh + 0.5)
                add((px - 0.09, px + 0.09, 0.0, 6.8, zc - 0.09, zc + 0.09), pole)
                ax0, ax1 = sorted((px, sign * (rh - 1.2)))
                add((ax0, ax1, 6.6, 6.72, zc - 0.05, zc + 0.05), pole)
                hx = sign * (rh - 1.2)
                add(
                    (hx - 0.3, hx + 0.3, 6.45, 6.62, zc - 0.12, zc + 0.12),
                    (0.85, 0.85, 0.8),
                    PATTERN_LAMP,
                )
                lamps.append((hx, 6.4, zc))
            zc += cfg.lamp_spacing
    # Trees in some blocks; traffic lights and billboards at some crossings.
    edges = np.r_[z_start, crossings.reshape(-1), z_end].reshape(-1, 2)
    for b0, b1 in edges:
        if b1 - b0 < 15:
            continue
        for sign in (-1, 1):
            if rng.random() < cfg.tree_block_probability:
                zc = b0 + rng.uniform(3, 8)
                leaf = np.array([0.16, 0.32, 0.10]) * rng.uniform(0.8, 1.2, 3)
                while zc < b1 - 3:
                    tx = sign * (rh + 1.4) + rng.uniform(-0.15, 0.15)
                    add((tx - 0.15, tx + 0.15, 0.0, 2.9, zc - 0.15, zc + 0.15), (0.24, 0.18, 0.12))
                    r = rng.uniform(1.5, 2.4)
                    crowns.append(
                        (
                            tx,
                            2.6 + r,
                            zc,
                            r * rng.uniform(0.9, 1.1),
                            r * rng.uniform(0.8, 1.1),
                            r * rng.uniform(0.9, 1.1),
                        )
                    )
                    crown_colour.append(tuple(leaf * rng.uniform(0.85, 1.15)))
                    zc += cfg.tree_spacing * rng.uniform(0.8, 1.25)
        if rng.random() < cfg.billboard_probability:
            zc = rng.uniform(b0 + 5, max(b0 + 6, b1 - 5))
            sign = rng.choice([-1, 1])
            bx = sign * (rh + 1.0)
            w = rng.uniform(2.0, 3.2)
            x0, x1 = sorted((bx, bx + sign * w))
            add(
                (x0, x1, 2.2, 2.2 + rng.uniform(1.4, 2.2), zc, zc + 0.12),
                _SIGN_COLOURS[rng.integers(len(_SIGN_COLOURS))],
                PATTERN_BILLBOARD,
            )
            add((bx - 0.07, bx + 0.07, 0.0, 2.3, zc, zc + 0.12), pole)
    for c0, _c1 in crossings:
        if rng.random() < 0.6:
            tx = rh + 0.6
            zc = c0 - 2.0
            add((tx - 0.07, tx + 0.07, 0.0, 3.0, zc - 0.07, zc + 0.07), pole)
            add(
                (tx - 0.18, tx + 0.18, 2.9, 3.8, zc - 0.15, zc + 0.05),
                (0.06, 0.06, 0.06),
                PATTERN_LIGHTS,
            )
    # Road signs: coloured panels on poles, mostly on the right (facing the traffic, -z).
    zc = z_start + rng.uniform(*cfg.sign_spacing)
    while zc < z_end:
        if not in_crossing(zc):
            sign = 1 if rng.random() < 0.8 else -1
            sx = sign * (rh + 0.45)
            w = rng.uniform(0.55, 1.0)
            h = w * rng.uniform(0.8, 1.3)
            top = rng.uniform(2.6, 3.4)
            add((sx - 0.04, sx + 0.04, 0.0, top, zc, zc + 0.08), pole)
            add(
                (sx - w / 2, sx + w / 2, top - h, top, zc - 0.04, zc),
                _SIGN_COLOURS[rng.integers(len(_SIGN_COLOURS))],
                PATTERN_SIGN,
            )
            if rng.random() < 0.35:  # a second panel below
                h2 = rng.uniform(0.25, 0.45)
                add(
                    (sx - w / 2, sx + w / 2, top - h - h2 - 0.05, top - h - 0.05, zc - 0.04, zc),
                    _SIGN_COLOURS[rng.integers(len(_SIGN_COLOURS))],
                    PATTERN_SIGN,
                )
        zc += rng.uniform(*cfg.sign_spacing)
    b = np.array(boxes, np.float32).reshape(-1, 6)
    order = np.argsort(b[:, 4], kind="stable")
    return (
        b[order],
        np.array(colour, np.float32).reshape(-1, 3)[order],
        np.array(pattern, np.int8)[order],
        np.array(seeds, np.int32)[order],
        np.array(crowns, np.float32).reshape(-1, 6),
        np.array(crown_colour, np.float32).reshape(-1, 3),
        np.array(lamps, np.float32).reshape(-1, 3),
    )


def _lamp_maps(world: World) -> dict[str, np.ndarray]:
    """Sum of inverse-square lamp irradiance (with the cosine at the surface), vectorized per
    lamp over the map (lamps far from a texel contribute nothing visible, so only the lamps within
    40 m along the route are summed)."""
    step = LIGHT_STEP
    nz = int(np.ceil((world.z_end - world.z_start) / step))
    z = world.z_start + (np.arange(nz, dtype=np.float32) + 0.5) * step
    half = world.ground_half
    x = -half + (np.arange(int(np.ceil(2 * half / step)), dtype=np.float32) + 0.5) * step
    hgt = (np.arange(int(np.ceil(world.config.max_height / step)), dtype=np.float32) + 0.5) * step
    ground = np.zeros((nz, x.size), np.float32)
    facades = {
        "left": np.zeros((nz, hgt.size), np.float32),
        "right": np.zeros((nz, hgt.size), np.float32),
    }
    for lx, ly, lz in world.lamps:
        i0, i1 = np.searchsorted(z, [lz - 40, lz + 40])
        dz = (z[i0:i1] - lz)[:, None]
        d2 = dz * dz + (x[None, :] - lx) ** 2 + ly * ly
        ground[i0:i1] += ly / (d2 * np.sqrt(d2))
        for name, side in (("left", world.sides[0]), ("right", world.sides[1])):
            lut = side.setback_lut[
                np.clip(
                    ((z[i0:i1] - world.z_start) / world.lut_step).astype(int),
                    0,
                    side.setback_lut.size - 1,
                )
            ]
            dist_x = np.abs(side.sign * lut - lx)[:, None]
            d2f = dz * dz + dist_x * dist_x + (hgt[None, :] - ly) ** 2
            # Street lamps shine downwards: little light reaches facades above the lamp.
            down = np.clip((ly - hgt[None, :]) / np.sqrt(d2f) + 0.3, 0.0, 1.0)
            facades[name][i0:i1] += dist_x * down / (d2f * np.sqrt(d2f))
    return {"ground": ground, **facades}
