"""FMPR's compiled kernels (``fmpr.kernels = "numba"``) against the numpy kernels they replace.

Every compiled kernel must give the numpy kernel's bits (``benchmarks/fmpr_identity.py``
checks whole journeys; these tests check each kernel on fixed-seed data, with the edge cases a
journey rarely reaches). Skipped where numba (the ``[fast]`` extra) is not installed; the
option tests at the end run either way.
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tubeloc.describe.lowres import RegionSpec, region_descriptors, shift_grid
from tubeloc.errors import ConfigError
from tubeloc.match.fmpr import kernels
from tubeloc.match.fmpr.belief import SequenceBelief
from tubeloc.match.fmpr.config import FmprConfig
from tubeloc.match.fmpr.tube import apd_blocks
from tubeloc.route.fmpr.motion import MOTION_REGION

needs_numba = pytest.mark.skipif(
    not kernels.numba_available(), reason="numba (the [fast] extra) is not installed"
)


@pytest.fixture(scope="module")
def compiled():  # type: ignore[no-untyped-def]
    pytest.importorskip("numba", reason="numba (the [fast] extra) is not installed")
    from tubeloc.match.fmpr import compiled as module

    return module


def bits(a: object) -> bytes:
    return np.asarray(a, np.float64).tobytes()


# ---- sums, APD, descriptors ---------------------------------------------------------------------


@needs_numba
def test_pairwise_sum_is_numpys(compiled, rng) -> None:
    for n in [*range(1, 140), 255, 256, 257, 1000, 4050, 8100]:
        a = rng.random(n) * 10.0 ** rng.integers(-6, 6, n)
        assert bits(compiled.pairwise_sum(a)) == bits(a.sum()), n


@needs_numba
@pytest.mark.parametrize("dim", [3072, 1024, 100, 31, 33, 1])
def test_apd_equals_the_numpy_kernel(compiled, rng, dim) -> None:
    data = rng.integers(0, 256, (200, dim), dtype=np.uint8)
    query = rng.integers(0, 256, (3, dim), dtype=np.uint8)
    blocks = [data[10:91], data[[3, 150, 7]], data[:0], data[100:197], data[199:]]
    got = compiled.apd_blocks(query, blocks)
    assert got.dtype == np.float32
    assert got.tobytes() == apd_blocks(query, blocks).tobytes()
    # one reference against many shifts (the motion stage)
    many = rng.integers(0, 256, (25, dim), dtype=np.uint8)
    assert (
        compiled.apd_blocks(many, [data[5:6]]).tobytes() == apd_blocks(many, [data[5:6]]).tobytes()
    )


@needs_numba
def test_apd_saturated_values(compiled) -> None:
    query = np.zeros((3, 3072), np.uint8)
    refs = np.full((70, 3072), 255, np.uint8)
    assert np.array_equal(compiled.apd_blocks(query, [refs]), np.full(70, 255.0, np.float32))


REGIONS = {
    "whole frame": ((480, 640), RegionSpec.whole_frame(), shift_grid(5, 5)),
    "whole frame, horizontal": ((480, 640), RegionSpec.whole_frame(), shift_grid(5, 5)[3:6]),
    "motion (whole-pixel boxes)": ((480, 640), MOTION_REGION, shift_grid(4, 2)),
    "small frame": ((128, 160), RegionSpec.whole_frame((160, 128), 5, (32, 24)), shift_grid(5, 1)),
    "odd boxes": ((97, 131), RegionSpec(3, 4, 83, 117, 16, 24, 8), shift_grid(3, 3)[[4, 0, 8]]),
}


@needs_numba
@pytest.mark.parametrize("name", list(REGIONS))
def test_area_descriptors_equal_lowres(rng, name) -> None:
    shape, region, shifts = REGIONS[name]
    numba_set = kernels.kernel_set("numba")
    for kind in ("noise", "flat", "ramp"):
        if kind == "noise":
            frame = rng.integers(0, 256, shape, dtype=np.uint8)
        elif kind == "flat":  # flat patches: gain 0
            frame = np.full(shape, 77, np.uint8)
        else:
            frame = np.add.outer(np.arange(shape[0]), np.arange(shape[1])).astype(np.uint8)
        want = region_descriptors(frame, region, shifts)
        got = numba_set.region_descriptors(frame, region, shifts)
        assert got.dtype == np.uint8 and got.shape == want.shape
        assert np.array_equal(got, want), kind


@needs_numba
def test_area_descriptors_check_the_shifts(rng) -> None:
    frame = rng.integers(0, 256, (480, 640), dtype=np.uint8)
    with pytest.raises(ValueError, match="leaves the"):
        kernels.kernel_set("numba").region_descriptors(
            frame, RegionSpec.whole_frame(), np.array([[0, 6]])
        )


@needs_numba
def test_rough_mean_is_cv2s(rng) -> None:
    numba_set = kernels.kernel_set("numba")
    for shape in [(480, 640), (121, 163), (4, 4), (1, 9)]:
        frame = rng.integers(0, 256, shape, dtype=np.uint8)
        want = cv2.mean(np.ascontiguousarray(frame[::4, ::4]))[0]
        assert bits(numba_set.rough_mean(frame)) == bits(want), shape


# ---- the belief ---------------------------------------------------------------------------------


def twins(compiled, **settings):  # type: ignore[no-untyped-def]
    args = (400, 0.1 + 0.1 * np.arange(50), 40, 0.1, 0.001, 0.7)
    kw = {"tail_weight": 0.05, "tail_drift": 0.3, "reversion": 0.05, "off_enter": 0.01, **settings}
    return SequenceBelief(*args, **kw), compiled.CompiledBelief(*args, **kw)


def same_state(a: SequenceBelief, b: SequenceBelief, where: str) -> None:
    assert a.lo == b.lo, where
    assert a.belief.shape == b.belief.shape and bits(a.belief) == bits(b.belief), where
    assert bits([a.p_off, a.typical]) == bits([b.p_off, b.typical]), where
    assert bits(a._trans_t) == bits(b._trans_t), where
    assert a.map_row() == b.map_row(), where
    assert bits(a.marginal()) == bits(b.marginal()), where
    assert bits(a.velocity()) == bits(b.velocity()), where
    assert bits(a.expected_row()) == bits(b.expected_row()), where
    for row in (a.map_row(), a.lo, a.lo + 3):
        assert bits(a.confidence(row, 2)) == bits(b.confidence(row, 2)), where
    prev = a.map_row() - 3
    assert a.answer(prev, 8, 1.5) == b.answer(prev, 8, 1.5), where


@needs_numba
@pytest.mark.parametrize(
    "settings",
    [{}, {"end": "wall"}, {"cruise_drift": 0.02}, {"tail_weight": 0.0}, {"reversion_ramp": 5}],
    ids=["default", "wall", "cruise", "no tail", "ramp"],
)
@pytest.mark.parametrize("start", [60.0, 360.0], ids=["inside", "map end"])
def test_compiled_belief_is_the_numpy_belief(compiled, rng, settings, start) -> None:
    """A journey of every operation the matcher uses, both beliefs in lockstep."""
    a, b = twins(compiled, **settings)
    for x in (a, b):
        x.typical = 1.2
        x.seed(start, 1.2, 0.5, 2.0)
    same_state(a, b, "seed")
    for step in range(40):
        for x in (a, b):
            x.predict()
        same_state(a, b, f"predict {step}")
        window = rng.normal(50.0, 6.0, a.width).astype(np.float32)
        sample = rng.normal(56.0, 9.0, 64).astype(np.float32)
        offset = rng.normal(0.0, 0.3, a.width) if step % 3 == 0 else None
        band = step % 4 != 1
        got = [x.observe_sampled(window, sample, band, offset, 0.3, 0.1) for x in (a, b)]
        assert bits([got[0][0], *got[0][1], got[0][2]]) == bits([got[1][0], *got[1][1], got[1][2]])
        same_state(a, b, f"observe {step}")
        if step % 5 == 2:  # a held (stopped) frame: the update alone, weaker
            for x in (a, b):
                x.update(window, None if band else got[0][1], 0.5, offset)
            same_state(a, b, f"held {step}")
        if step % 7 == 3:  # a challenger's frame against the common scale
            ev = [
                x.observe_frame(window, got[0][1], got[0][2], band, None, 0.3, 0.1) for x in (a, b)
            ]
            assert bits(ev[0]) == bits(ev[1])
            same_state(a, b, f"challenger {step}")
        if step == 20:
            for x in (a, b):
                x.reseed_row(x.map_row() + 15.0, 2.0)
            same_state(a, b, "reseed")
        if step == 30:
            for x in (a, b):
                x.observe_moving(0.5, 0.2)
            same_state(a, b, "moving")


@needs_numba
def test_compiled_belief_edge_cases(compiled) -> None:
    a, b = twins(compiled)
    for x in (a, b):
        x.seed(100.0, 1.0, 0.5, 2.0)
    # evidence that underflows everywhere: the prior stays
    window = np.zeros(a.width, np.float32)
    window[::2] = 1e30
    for x in (a, b):
        x.update(window, (0.0, 1e-30))
    same_state(a, b, "underflow")
    # a flat band: the MAD is 0, the spread falls back to the standard deviation, then to 1
    flat = np.full(a.width, 40.0, np.float32)
    for values in (flat, np.r_[flat[:-1], np.float32(41.0)]):
        got = [x.observe_sampled(values, np.full(64, 40.0, np.float32), True, None, 0.3, 0.1)
               for x in (a, b)]  # fmt: skip
        assert bits(got[0][0]) == bits(got[1][0]) and got[0][1] == got[1][1]
        same_state(a, b, "flat")
    # a jump beyond the band: nothing of it is kept
    for x in (a, b):
        x.belief = np.zeros_like(x.belief)
        x.belief[-1, -1] = 1.0
        x.predict()
    assert a.lo == b.lo


# ---- the option ---------------------------------------------------------------------------------


def test_kernels_option_selects_the_set() -> None:
    numpy_set = kernels.kernel_set("numpy")
    assert numpy_set.name == "numpy" and numpy_set.belief is SequenceBelief
    auto = kernels.kernel_set("auto")
    assert auto.name == ("numba" if kernels.numba_available() else "numpy")
    assert FmprConfig().kernels == "auto"
    with pytest.raises(ValueError, match="kernels"):
        FmprConfig(kernels="fortran")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="expected auto"):
        kernels.kernel_set("fortran")


@needs_numba
def test_numba_kernels_option_makes_compiled_beliefs() -> None:
    from tubeloc.match import create_matcher

    m = create_matcher("fmpr", {"fmpr": {"kernels": "numba"}})
    assert m._kernels.name == "numba"
    assert create_matcher("fmpr", {"fmpr": {"kernels": "numpy"}})._kernels.name == "numpy"


def test_numpy_kernels_work_without_numba() -> None:
    """With numba unimportable: ``auto`` falls back to numpy, ``numpy`` runs a journey,
    ``numba`` is a one-line config error."""
    code = """
import sys
sys.modules["numba"] = None  # import numba -> ImportError
import numpy as np
from tubeloc.errors import ConfigError
from tubeloc.match.fmpr import kernels
kernels.numba_available.cache_clear()
kernels.numba_available = lambda: True  # found on disk, but it does not import
assert kernels.kernel_set("auto").name == "numpy"
try:
    kernels.kernel_set("numba")
except ConfigError as exc:
    assert "tubeloc[fast]" in str(exc), exc
else:
    raise AssertionError("no error")
from tubeloc.match import create_matcher
from tubeloc.synth import render_preset_frames
"""
    code = code.replace("from tubeloc.synth import render_preset_frames\n", _JOURNEY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "numba" not in out.stdout and out.stdout.strip().endswith("ok")


# a small FMPR journey through step(frame), numpy kernels, numba blocked
_JOURNEY = """
import cv2
from tubeloc.describe import DESCRIPTORS
from tubeloc.route.fmpr import build_fmpr_map
from tubeloc.io.frames import ArraySource, SourceOptions
rng = np.random.default_rng(3)
frames = []
for i in range(40):
    noise = rng.uniform(0, 255, (120, 160)).astype(np.float32)
    frames.append(cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 3.0), None, 0, 255,
                                cv2.NORM_MINMAX).astype(np.uint8))
route = build_fmpr_map(ArraySource(np.stack(frames), SourceOptions()))
m = create_matcher("fmpr", {"fmpr": {"kernels": "numpy"}})
m.reset(route)
out = [m.step(f) for f in frames[:20]]
assert type(m._journey.belief).__name__ == "SequenceBelief"
assert "numba" not in sys.modules or sys.modules["numba"] is None
print(len(out), "ok")
"""


def test_deepcopy_of_a_compiled_belief_keeps_its_readouts(compiled) -> None:
    _, b = twins(compiled)
    b.seed(100.0, 1.0, 0.5, 2.0)
    c = copy.deepcopy(b)
    c.predict()
    b.predict()
    assert c.map_row() == b.map_row() and math.isfinite(c.velocity())


@needs_numba
def test_a_matcher_with_compiled_kernels_pickles() -> None:
    import pickle

    from tubeloc.match import create_matcher

    m = create_matcher("fmpr", {"fmpr": {"kernels": "numba"}})
    again = pickle.loads(pickle.dumps(m))
    assert again._kernels.name == "numba" and again._kernels.apd_rows is m._kernels.apd_rows
