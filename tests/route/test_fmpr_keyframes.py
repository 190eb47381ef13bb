"""FMPR potential key frames and key-frame evaluation (fmpr.md §4-§5, eq. 3.4-3.8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tubeloc.describe.base import l1_distances
from tubeloc.route.fmpr.keyframes import (
    apd_scales,
    average_d_ref,
    candidate_distances,
    keyframe_spacing,
    kmeans_two,
    neighbourhood_mask,
    potential_keyframes,
    theta,
)


def test_average_d_ref_eq_3_4_ignores_the_undefined_first_frame() -> None:
    assert average_d_ref(np.array([np.nan, 10.0, 20.0, 30.0])) == pytest.approx(20.0)
    assert math.isnan(average_d_ref(np.array([np.nan])))


def test_keyframe_spacing_eq_3_5_is_not_rounded() -> None:
    # L_key = L_expected * f * AVG d_ref = 2 s * 25 fps * 10.4
    assert keyframe_spacing(2.0, 25.0, 10.4) == pytest.approx(520.0)


def test_candidates_use_the_ceiling_of_the_average() -> None:
    # AVG = 10.25 -> ceil 11: 11 itself does not qualify (strictly greater), 11.5 does.
    d = np.array([11.0, 11.5, 2.0, 16.5])
    assert average_d_ref(d) == pytest.approx(10.25)
    out = potential_keyframes(d, np.cumsum(d), average_d_ref(d), l_key=0.0)
    assert out.tolist() == [3, 1]  # sorted by d_r descending


def test_greedy_spacing_in_accumulated_apd() -> None:
    # A hand-made d sequence: peaks at rows 2 (d 50), 3 (d 40), 8 (d 45), 12 (d 30).
    d = np.array([5, 5, 50, 40, 5, 5, 5, 5, 45, 5, 5, 5, 30, 5], np.float64)
    acc = np.cumsum(d)  # 5 10 60 100 105 110 115 120 165 170 175 180 210 215
    avg = average_d_ref(d)  # 15.357 -> ceil 16: rows 2, 3, 8, 12 qualify
    assert potential_keyframes(d, acc, avg, 0.0).tolist() == [2, 8, 3, 12]
    # L_key = 50: row 8 (165) is 105 from row 2 (60): taken; row 3 (100) is 40 from row 2:
    # skipped; row 12 (210) is 45 from row 8: skipped.
    assert potential_keyframes(d, acc, avg, 50.0).tolist() == [2, 8]
    # L_key = 40: row 3 is exactly 40 away from row 2 (not closer): taken.
    assert potential_keyframes(d, acc, avg, 40.0).tolist() == [2, 8, 3, 12]
    assert potential_keyframes(d, acc, avg, 1e9).tolist() == [2]


def test_no_candidates_without_a_finite_average() -> None:
    assert potential_keyframes(np.array([np.nan]), np.zeros(1), math.nan, 1.0).size == 0


def test_theta_eq_3_6_to_3_8_on_known_distances() -> None:
    d = np.array([[2.0, 4.0, 6.0, 8.0], [5.0, 5.0, 5.0, 5.0]])
    # row 0: AVG 5, VAR (9 + 1 + 1 + 9) / 3 = 20/3, theta = 4/3; row 1: VAR 0, theta 0.
    assert theta(d) == pytest.approx([4.0 / 3.0, 0.0])
    mask = np.array([[True, True, True, False], [True, False, False, False]])
    # row 0 on [2, 4, 6]: AVG 4, VAR 4, theta 1; row 1 has F = 1: undefined.
    t = theta(d, mask)
    assert t[0] == pytest.approx(1.0) and math.isnan(t[1])
    assert math.isnan(theta(np.zeros((1, 3)))[0])  # AVG = 0


def test_neighbourhood_mask_excludes_the_same_place() -> None:
    mask = neighbourhood_mask(np.array([0, 5]), 8, radius=2)
    assert mask[0].tolist() == [False] * 3 + [True] * 5
    assert mask[1].tolist() == [True] * 3 + [False] * 5
    assert neighbourhood_mask(np.array([3]), 5, 0)[0].tolist() == [True] * 3 + [False, True]
    with pytest.raises(ValueError, match="radius"):
        neighbourhood_mask(np.array([0]), 3, -1)


def test_candidate_distances_take_the_minimum_over_shifts(rng) -> None:
    refs = rng.integers(0, 256, (6, 20), dtype=np.uint8)
    queries = rng.integers(0, 256, (2, 3, 20), dtype=np.uint8)
    queries[1, 2] = refs[4]  # one shift of candidate 1 is exactly reference 4
    out = candidate_distances(queries, refs)
    assert out.shape == (2, 6) and out.dtype == np.float32
    expected = np.stack([l1_distances(q, refs).min(axis=0) for q in queries])
    assert np.allclose(out, expected)
    assert out[1, 4] == 0.0
    assert candidate_distances(np.zeros((0, 3, 20), np.uint8), refs).shape == (0, 6)


def test_kmeans_two_splits_known_clusters() -> None:
    values = np.array([0.11, 0.9, 0.1, 0.95, 0.12, 1.0, 0.13])
    low, centres = kmeans_two(values)
    assert low.tolist() == [True, False, True, False, True, False, True]
    assert centres == pytest.approx([0.115, 0.95])


def test_kmeans_two_degenerate_inputs() -> None:
    low, centres = kmeans_two(np.array([0.3, 0.3, 0.3]))
    assert low.all() and centres == pytest.approx([0.3, 0.3])
    low, _ = kmeans_two(np.array([0.5]))
    assert low.tolist() == [True]
    low, centres = kmeans_two(np.array([0.0, 1.0]))
    assert low.tolist() == [True, False] and centres == pytest.approx([0.0, 1.0])
    with pytest.raises(ValueError):
        kmeans_two(np.array([]))
    with pytest.raises(ValueError):
        kmeans_two(np.array([0.1, np.nan]))


def test_kmeans_two_moves_centres_from_their_start() -> None:
    # Init at min/max (0 and 10); 4 and 6 go to the nearer centre, then centres move to the
    # cluster means (2 and 8): the split is [0, 4] vs [6, 10].
    low, centres = kmeans_two(np.array([0.0, 4.0, 6.0, 10.0]))
    assert low.tolist() == [True, True, False, False]
    assert centres == pytest.approx([2.0, 8.0])


def test_apd_scales_near_and_far_means() -> None:
    d = np.array([[0.0, 10.0, 20.0, 80.0, 90.0, 100.0], [30.0, 0.0, 12.0, 14.0, 70.0, 50.0]])
    near, far = apd_scales(d, np.array([0, 1]), near_radius=1, far_radius=2)
    assert near.tolist() == [10.0, 21.0]  # row 0: its neighbour 1; row 1: rows 0 and 2
    assert far.tolist() == [90.0, 60.0]  # |i - p| > 2: rows 3.. for row 0, rows 4.. for row 1
    near, far = apd_scales(d[:1, :2], np.array([0]), 1, 5)
    assert near.tolist() == [10.0] and math.isnan(far[0])  # nothing far enough: NaN
    with pytest.raises(ValueError):
        apd_scales(d, np.array([0]), 1, 2)
    with pytest.raises(ValueError):
        apd_scales(d, np.array([0, 1]), 0, 2)
