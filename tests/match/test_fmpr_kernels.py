"""FMPR's per-frame kernels rewritten for speed against the straightforward formulas.

Each rewrite (``benchmarks/fmpr_timing.py``, results §9.9) must give the same bits as the
formula it replaced; ``benchmarks/fmpr_identity.py`` checks whole journeys, these tests check
each kernel on fixed-seed data, including the edge cases a journey rarely reaches.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from tubeloc.describe.lowres import (
    RegionSpec,
    region_descriptors,
    region_descriptors_permuted,
    shift_grid,
)
from tubeloc.match.fmpr.belief import SequenceBelief, null_evidence, robust_scale, robust_z
from tubeloc.match.fmpr.tube import APD_CHUNK, apd_blocks, apd_rows
from tubeloc.route.fmpr.motion import MOTION_REGION


def straight_apd(query: np.ndarray, references: np.ndarray) -> np.ndarray:
    """eq. 3.1-3.3 written out: mean |q - r| per shift in float32, minimum over the shifts."""
    sums = np.abs(query.astype(np.int64)[:, None, :] - references.astype(np.int64)[None]).sum(-1)
    return (sums.astype(np.float32) / np.float32(query.shape[1])).min(axis=0)


@pytest.mark.parametrize("m", [1, 3, APD_CHUNK - 1, APD_CHUNK, APD_CHUNK + 1, 2 * APD_CHUNK + 17])
def test_apd_rows_equals_the_formula(rng, m) -> None:
    query = rng.integers(0, 256, (3, 3072), dtype=np.uint8)
    refs = rng.integers(0, 256, (m, 3072), dtype=np.uint8)
    got = apd_rows(query, refs)
    assert got.dtype == np.float32 and got.shape == (m,)
    assert np.array_equal(got, straight_apd(query, refs))


def test_apd_blocks_equals_apd_of_the_concatenation(rng) -> None:
    data = rng.integers(0, 256, (300, 1024), dtype=np.uint8)
    query = rng.integers(0, 256, (5, 1024), dtype=np.uint8)
    blocks = [data[10:91], data[[3, 250, 7]], data[:0], data[100 : 100 + APD_CHUNK + 5], data[299:]]
    got = apd_blocks(query, blocks)
    assert np.array_equal(got, straight_apd(query, np.concatenate(blocks)))
    # a later call with fewer shifts and rows reuses the work arrays: no stale rows leak in
    assert np.array_equal(apd_blocks(query[:1], [data[5:7]]), straight_apd(query[:1], data[5:7]))
    assert apd_blocks(query, []).shape == (0,)
    assert apd_blocks(query, [data[:0]]).shape == (0,)


def test_apd_blocks_saturated_values(rng) -> None:
    query = np.zeros((3, 3072), np.uint8)
    refs = np.full((70, 3072), 255, np.uint8)
    assert np.array_equal(apd_blocks(query, [refs]), np.full(70, 255.0, np.float32))


def straight_predict(b: SequenceBelief) -> tuple[np.ndarray, int, float]:
    """``SequenceBelief.predict`` as first written: transition, the band's move, the split of
    each speed between the two rows it falls between, renormalization."""
    mixed = b._trans_t @ b.belief
    pv = mixed.sum(axis=1)
    total = pv.sum()
    advance = float(pv @ b.velocities) / total
    m = b.belief.sum(axis=0)
    expected = float(b.lo + (m @ np.arange(b.width)) / m.sum())
    new_lo = b._place(expected + advance)
    shift = new_lo - b.lo
    padded = np.zeros_like(b._padded)
    padded[:, b._pad : b._pad + b.width] = mixed
    flat = padded.ravel()
    g0 = np.take(flat, b._gather + shift)
    g1 = np.take(flat, b._gather + (shift - 1))
    moved = (1.0 - b._frac) * g0 + b._frac * g1
    p_off = b.p_off
    if new_lo + b.width >= b.n_ref:
        last = b.n_ref - 1
        dest = b.lo + np.arange(b.width)[None, :] + b._floor[:, None]
        over = (1.0 - b._frac) * (dest > last) + b._frac * (dest + 1 > last)
        share = float((mixed * over).sum(axis=1).sum()) / total
        p_off = p_off + (1.0 - p_off) * min(max(share, 0.0), 1.0)
    return moved / moved.sum(), new_lo, p_off


@pytest.mark.parametrize("start", [50.0, 380.0], ids=["inside", "map end"])
def test_predict_equals_the_formula(rng, start) -> None:
    b = SequenceBelief(400, 0.1 + 0.1 * np.arange(50), 40, 0.1, 0.001, 0.7, 0.05, 0.3)
    b.seed(start, 1.3, 0.5, 2.0)
    for step in range(12):
        b.update(rng.normal(50.0, 5.0, b.width))
        want, lo, p_off = straight_predict(copy.deepcopy(b))
        b.predict()
        assert b.lo == lo, step
        assert np.array_equal(b.belief, want), step
        assert b.p_off == p_off, step


def make_belief(rng: np.random.Generator) -> SequenceBelief:
    b = SequenceBelief(400, 0.1 + 0.1 * np.arange(50), 40, 0.1, 0.001, 0.7, 0.05, 0.3,
                       reversion=0.05)  # fmt: skip
    b.seed(120.0, 1.3, 0.5, 2.0)
    b.update(rng.normal(50.0, 5.0, b.width))
    return b


def test_evidence_kernels_equal_the_formulas(rng) -> None:
    b = make_belief(rng)
    window = rng.normal(50.0, 5.0, b.width).astype(np.float32)
    sample = rng.normal(55.0, 8.0, 64).astype(np.float32)
    d = np.sort(sample.astype(np.float64))
    med = 0.5 * (d[31] + d[32])
    dev = np.sort(np.abs(d - med))
    scale = robust_scale(sample)
    assert scale == (med, 1.4826 * 0.5 * (dev[31] + dev[32]))
    ll = -0.7 * ((sample.astype(np.float64) - scale[0]) / scale[1])
    assert null_evidence(sample, scale, 0.7) == math.log(np.exp(ll - ll.max()).mean()) + ll.max()
    ll = -b.beta * ((window.astype(np.float64) - scale[0]) / scale[1])
    want = math.log(float((b.belief * np.exp(ll - ll.max())[None, :]).sum())) + float(ll.max())
    assert b.predictive(window, scale) == want
    prior = b.belief.copy()
    z = robust_z(window) - 0.25
    loglik = -(b.beta * 0.5) * z
    post = prior * np.exp(loglik - loglik.max())[None, :]
    b.update(window, None, 0.5, np.full(b.width, 0.25))
    assert np.array_equal(b.belief, post / post.sum())


@pytest.mark.parametrize("typical", [1.0, 2.0, 0.2])
def test_observe_moving_and_transition_equal_the_formulas(rng, typical) -> None:
    b = make_belief(rng)
    b.typical = typical
    want = b.belief.copy()
    slow = b.velocities < 0.3 * typical
    want[slow] *= 0.1
    want /= want.sum()
    b.observe_moving(0.3, 0.1)
    assert np.array_equal(b.belief, want)
    v = b.speeds
    diff = (v + b.reversion * (typical - v))[:, None] - v[None, :]

    def gauss(sd: float) -> np.ndarray:
        g = np.exp(-0.5 * (diff / sd) ** 2)
        return g / np.maximum(g.sum(axis=1, keepdims=True), 1e-300)

    trans = 0.95 * gauss(0.1) + 0.05 * gauss(0.3)
    trans = (1.0 - 0.001) * trans + 0.001 / v.size
    assert np.array_equal(b._transition(typical), trans.T)


@pytest.mark.parametrize("region", [MOTION_REGION, RegionSpec.whole_frame()], ids=["box", "int"])
def test_permuted_descriptors_give_the_same_apd(rng, region) -> None:
    """The online motion stage compares frames in one fixed pixel order (no reordering copy):
    every image is the row-major one permuted the same way, so the APD is the same."""
    shifts = shift_grid(4, 2)
    frames = [rng.integers(0, 256, (480, 640), dtype=np.uint8) for _ in range(3)]
    full = [region_descriptors(f, region, shifts) for f in frames]
    perm = [region_descriptors_permuted(f, region, shifts) for f in frames]
    for a, b in zip(full, perm, strict=True):
        assert b.shape == a.shape and b.dtype == np.uint8
        assert np.array_equal(np.sort(a, axis=1), np.sort(b, axis=1))
        assert not np.array_equal(a, b)  # it is a permutation, not the identity
    zero = len(shifts) // 2
    for i in (1, 2):
        want = apd_rows(full[i], full[i - 1][zero : zero + 1])
        assert np.array_equal(apd_rows(perm[i], perm[i - 1][zero : zero + 1]), want)
