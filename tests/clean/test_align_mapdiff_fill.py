"""Alignment, map-difference masks and reference-guided completion on analytic scenes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.clean.align import (
    HOLE_FLOWS,
    AlignConfig,
    align,
    fill_field,
    local_normalize,
    membrane_fill,
)
from tubeloc.clean.fill import ReferenceFill, ReferenceFillConfig
from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker, map_difference
from tubeloc.inpaint.api import inpaint
from tubeloc.inpaint.metrics import psnr

from .conftest import scene


def test_fill_field_keeps_known_and_fills_unknown(rng):
    field = rng.random((30, 40)).astype(np.float32)
    known = np.ones((30, 40), bool)
    known[10:20, 10:20] = False
    out = fill_field(field, known)
    assert np.array_equal(out[known], field[known])
    assert np.isfinite(out).all() and out[~known].min() >= field.min()
    flat = fill_field(np.full((30, 40, 2), 3.0, np.float32), known)
    assert np.allclose(flat, 3.0)


def test_local_normalize_ignores_gain_and_offset(pair):
    gray = pair["reference"][:, :, 1]
    a = local_normalize(gray, 4.0)
    b = local_normalize(np.clip(gray * 0.6 + 20, 0, 255).astype(np.uint8), 4.0)
    assert np.abs(a - b).mean() < 0.15


def test_align_recovers_a_shift(pair):
    reference = pair["reference"]
    query = np.roll(reference, 3, axis=1)
    a = align(query, reference, AlignConfig(width=160))
    # query column c shows reference column c - 3
    cols = a.map_x[20:100, 20:140] - np.arange(20, 140)[None, :]
    assert abs(float(np.median(cols)) + 3.0) < 0.6
    warped, covered = a.warp(reference)
    assert covered[20:100, 20:140].all()
    assert np.abs(warped[20:100, 20:140].astype(int) - query[20:100, 20:140]).mean() < 12


def test_alignment_rejects_other_reference_sizes(pair):
    a = align(pair["query"], pair["reference"])
    with pytest.raises(ValueError, match="alignment was made for"):
        a.warp(pair["reference"][:50])


def test_map_difference_finds_the_object(pair):
    result, _ = map_difference(pair["query"], pair["reference"], MapDiffConfig(dilate_px=0))
    truth = pair["mask"]
    iou = (result.mask & truth).sum() / (result.mask | truth).sum()
    assert iou > 0.6, iou
    assert set(result.ms) >= {"align", "difference", "morphology"}


def test_map_difference_is_empty_without_an_object(pair):
    query = np.clip(np.roll(pair["reference"], 2, axis=1) * 0.8 + 10, 0, 255).astype(np.uint8)
    result, _ = map_difference(query, pair["reference"])
    assert result.mask.mean() < 0.02


def test_reference_objects_are_left_out(pair):
    # the object is in the reference this time; the map knows it
    reference, ref_mask = pair["query"], pair["mask"]
    query = pair["truth"]
    known, _ = map_difference(query, reference, reference_mask=ref_mask)
    unknown, _ = map_difference(query, reference)
    assert unknown.mask[ref_mask].mean() > 0.5
    assert known.mask[ref_mask].mean() < 0.1


def test_small_blobs_are_dropped_by_default(pair):
    """An object of 0.33 % of the frame is under the default ``min_area`` (0.6 %, chosen on the
    ``occluded`` preset) and dropped; the previous 0.15 % kept it."""
    query = pair["truth"].copy()
    query[50:58, 70:78] = (30, 30, 200)
    small = np.zeros(query.shape[:2], bool)
    small[50:58, 70:78] = True
    assert 0.0015 < small.mean() < 0.006
    dropped, _ = map_difference(query, pair["reference"], MapDiffConfig(dilate_px=0))
    assert not dropped.mask[small].any()
    kept, _ = map_difference(query, pair["reference"], MapDiffConfig(dilate_px=0, min_area=0.0015))
    assert kept.mask[small].mean() > 0.5


def test_temporal_test_drops_one_frame_blobs(pair):
    cfg = MapDiffConfig(strong=100.0, dilate_px=0)
    masker = MapDiffMasker(cfg)
    clean = np.clip(np.roll(pair["reference"], 2, axis=1) * 0.8 + 10, 0, 255).astype(np.uint8)
    assert masker(clean, pair["reference"]).mask.mean() < 0.02
    # an object appearing out of nothing has no support in the previous frame: dropped
    assert masker(pair["query"], pair["reference"]).mask.sum() == 0
    # ... and kept once it persists
    assert masker(pair["query"], pair["reference"]).mask.sum() > 0
    assert masker(pair["query"], None) is None


def test_map_difference_bad_input(pair):
    with pytest.raises(ValueError, match="uint8"):
        map_difference(pair["query"].astype(np.float32), pair["reference"])
    with pytest.raises(ValueError):
        MapDiffConfig(min_area=0.9, max_area=0.5)


def test_reference_fill_beats_telea_and_keeps_valid_pixels(pair):
    query, hole, truth = pair["query"], pair["mask"], pair["truth"]
    out = ReferenceFill()(query, hole, pair["reference"]).image
    assert np.array_equal(out[~hole], query[~hole])
    telea = inpaint(query[:, :, ::-1].copy(), hole, model="telea")[:, :, ::-1]
    ours = psnr(out / 255.0, truth / 255.0, hole)
    theirs = psnr(telea / 255.0, truth / 255.0, hole)
    assert ours > theirs + 3.0, (ours, theirs)


def test_reference_fill_falls_back_where_the_reference_is_masked(pair):
    query, hole = pair["query"], pair["mask"]
    everything = np.ones(pair["reference"].shape[:2], bool)
    res = ReferenceFill()(query, hole, pair["reference"], everything)
    assert res.covered == 0.0
    assert np.array_equal(res.image[~hole], query[~hole])
    assert not np.array_equal(res.image[hole], query[hole])


def test_reference_fill_gray_and_config_errors(pair):
    gray = pair["query"][:, :, 1]
    out = ReferenceFill()(gray, pair["mask"], pair["reference"]).image
    assert out.shape == gray.shape and out.dtype == np.uint8
    with pytest.raises(ValueError):
        ReferenceFillConfig(gain_sigma=0)
    from tubeloc.errors import ConfigError

    with pytest.raises(ConfigError, match="fallback model"):
        ReferenceFill(ReferenceFillConfig(fallback="nope"))


def _two_surfaces() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stripes of a dark blue and a light yellow surface; in the query the blue ones are in
    shade (gain 0.4), the yellow ones lit as in the reference; a hole across the stripes."""
    rng = np.random.default_rng(7)
    h, w = 120, 160
    blue = (rng.random((h, w, 1)) * 30 + [110, 40, 30]).astype(np.float32)
    yellow = (rng.random((h, w, 1)) * 30 + [60, 190, 200]).astype(np.float32)
    stripe = ((np.arange(w) // 12) % 2 == 0)[None, :, None]
    reference = np.where(stripe, blue, yellow)
    query = np.where(stripe, reference * 0.4, reference)
    hole = np.zeros((h, w), bool)
    hole[40:80, 50:110] = True
    shown = query.copy()
    shown[hole] = (0, 0, 255)
    return reference.astype(np.uint8), shown.astype(np.uint8), hole, query.astype(np.uint8)


def test_colour_guided_gain_follows_surfaces_and_select_picks_it():
    reference, query, hole, truth = _two_surfaces()
    align_off = ReferenceFillConfig().align.__class__(flow=False)
    scores = {}
    for mode in ("smooth", "colour", "select"):
        cfg = ReferenceFillConfig(align=align_off, harmonize=mode, refine="none")
        out = ReferenceFill(cfg)(query, hole, reference).image
        assert np.array_equal(out[~hole], query[~hole])
        scores[mode] = psnr(out / 255.0, truth / 255.0, hole)
    assert scores["colour"] > scores["smooth"] + 3.0, scores
    assert scores["select"] >= scores["colour"] - 0.5, scores


def test_harmonize_config_errors():
    with pytest.raises(ValueError, match="harmonize"):
        ReferenceFillConfig(harmonize="bilateral")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ReferenceFillConfig(colour_clusters=0)
    with pytest.raises(ValueError):
        ReferenceFillConfig(colour_sigma=0)


def test_second_view_fills_what_the_first_views_own_object_hides(pair):
    """The matched view has its own object over part of the hole; a neighbour view (another
    shift) sees the background there: two views beat one, and the matched view is used
    wherever it covers."""
    query, hole, truth = pair["query"], pair["mask"], pair["truth"]
    first = pair["reference"].copy()
    first[30:90, 40:80] = (200, 200, 30)
    own = np.zeros(first.shape[:2], bool)
    own[30:90, 40:80] = True
    second = np.roll(pair["reference"], -3, axis=1)
    one = ReferenceFill()(query, hole, first, own)
    two = ReferenceFill(ReferenceFillConfig(views=2))(query, hole, [first, second], [own, None])
    assert two.covered > one.covered + 0.3 and two.covered > 0.99
    assert (
        psnr(two.image / 255.0, truth / 255.0, hole)
        > psnr(one.image / 255.0, truth / 255.0, hole) + 3.0
    )
    assert np.array_equal(two.image[~hole], query[~hole])
    with pytest.raises(ValueError, match="masks"):
        ReferenceFill()(query, hole, [first, second], [own])
    with pytest.raises(ValueError):
        ReferenceFillConfig(views=0)


# ---- viewpoint-aware warping: ECC, hole flow (docs/results.md §16.5) --------------------------


def test_membrane_reproduces_a_ramp_that_the_spread_flattens():
    rows, cols = np.mgrid[0:60, 0:80].astype(np.float32)
    field = np.stack([0.1 * cols + 0.05 * rows, -0.2 * rows], axis=-1)
    known = np.ones((60, 80), bool)
    known[15:45, 20:60] = False
    membrane = membrane_fill(field, known)
    spread = fill_field(field, known)
    assert np.array_equal(membrane[known], field[known])
    err_membrane = np.abs(membrane - field)[~known].max()
    err_spread = np.abs(spread - field)[~known].max()
    assert err_membrane < 0.05 and err_spread > 0.5, (err_membrane, err_spread)
    assert np.allclose(membrane_fill(field[..., 0], known)[~known], membrane[..., 0][~known])


def test_ecc_recovers_a_known_shift_the_features_missed():
    """With the feature fit forced to fail (identity), ECC alone recovers the true shift."""
    reference = scene(5, (320, 240))
    shift = np.array([[1.0, 0.0, 3.0], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]])  # query -> reference
    query = cv2.warpPerspective(
        reference, shift, (320, 240), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    )
    blind = {"width": 320, "flow": False, "min_inliers": 10**6}
    without = align(query, reference, AlignConfig(**blind))
    with_ecc = align(query, reference, AlignConfig(**blind, ecc=True))
    assert np.allclose(without.homography, np.eye(3))
    assert np.abs(with_ecc.homography - shift).max() < 0.1, with_ecc.homography
    cols = with_ecc.map_x[40:200, 40:280] - np.arange(40, 280)[None, :]
    assert abs(float(np.median(cols)) - 3.0) < 0.1


def _trunk_pair(shift: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A near bar (a tree trunk) moves ``shift`` px against the background between reference
    and query (parallax); the query's object hides the trunk's lower part and the background
    around it. Returns query, hole, reference, truth."""
    background = scene(7, (320, 240))
    bar = (scene(8, (320, 240)) * 0.45).astype(np.uint8)[20:220, 140:164]
    reference = background.copy()
    reference[20:220, 140:164] = bar
    truth = background.copy()
    truth[20:220, 140 + shift : 164 + shift] = bar
    hole = np.zeros((240, 320), bool)
    hole[120:200, 110:210] = True
    query = truth.copy()
    query[hole] = (30, 30, 200)
    return query, hole, reference, truth


def test_edge_aware_hole_flow_keeps_the_parallax_of_a_half_hidden_trunk():
    query, hole, reference, truth = _trunk_pair()
    scores = {}
    for name, cfg in {
        "spread": AlignConfig(),
        "edge": AlignConfig(hole_flow="edge", hole_margin_px=6, ecc=True),
    }.items():
        fill = ReferenceFill(ReferenceFillConfig(align=cfg, harmonize="smooth"))
        out = fill(query, hole, reference).image
        assert np.array_equal(out[~hole], query[~hole])
        scores[name] = psnr(out / 255.0, truth / 255.0, hole)
    assert scores["edge"] > scores["spread"] + 1.0, scores


def test_hole_flow_config_errors():
    with pytest.raises(ValueError, match="hole_flow"):
        AlignConfig(hole_flow="plane")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="hole_margin_px"):
        AlignConfig(hole_margin_px=-1)
    assert set(HOLE_FLOWS) == {"spread", "membrane", "edge"}


def test_fill_default_alignment_is_viewpoint_aware_and_masks_keep_the_plain_one():
    from tubeloc.clean.fill import fill_alignment

    assert ReferenceFillConfig().align == fill_alignment()
    assert (fill_alignment().hole_flow, fill_alignment().ecc) == ("edge", True)
    assert MapDiffConfig().align == AlignConfig()


def test_edge_hole_flow_with_few_correspondences_is_finite():
    """A hole over nearly all of a small frame leaves fewer seeds than the interpolator's K
    (OpenCV reads K neighbours without checking: it must be capped, or it reads garbage)."""
    reference = scene(9, (64, 48))
    query = np.roll(reference, 2, axis=1)
    hole = np.zeros((48, 64), bool)
    hole[4:-4, 4:-4] = True
    for _ in range(3):
        a = align(query, reference, AlignConfig(hole_flow="edge"), query_mask=hole)
        assert np.isfinite(a.map_x).all() and np.isfinite(a.map_y).all()
        assert np.abs(a.map_x).max() < 1000
