"""Plots: every function writes a readable PNG atomically, keeps global matplotlib state alone,
uses the method palette, and refuses bad input with a clear error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest

from tubeloc.errors import OutputExistsError
from tubeloc.eval import metrics as M
from tubeloc.eval import plots as P
from tubeloc.io.groundtruth import GroundTruth, synchronized

N = 60


@pytest.fixture
def runs(rng) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], GroundTruth]:
    gt = synchronized(N, N)
    reported, scores = {}, {}
    for name, wrong in (("fmpr", 0.1), ("seqslam", 0.3), ("nn", 0.5)):
        rep = np.clip(np.arange(N) + rng.integers(-2, 3, N), 0, N - 1)
        bad = rng.random(N) < wrong
        rep[bad] = rng.integers(0, N, bad.sum())
        rep[rng.random(N) < 0.05] = -1
        reported[name] = rep
        scores[name] = rng.random(N) + ~bad
    return reported, scores, gt


def _read(path: Path) -> np.ndarray:
    """The PNG as ``(h, w, 3)`` RGB uint8 (fails on anything that is not a decodable PNG)."""
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 200
    return img[:, :, ::-1]


def _has_color(img: np.ndarray, hex_color: str, min_pixels: int = 20, tol: int = 6) -> bool:
    rgb = np.array([int(hex_color[i : i + 2], 16) for i in (1, 3, 5)])
    close = np.all(np.abs(img.astype(int) - rgb) <= tol, axis=2)
    return int(close.sum()) >= min_pixels


def test_match_plot(tmp_path, runs):
    reported, _, gt = runs
    out = P.match_plot(tmp_path / "m.png", reported, gt, 2)
    assert out == tmp_path / "m.png"
    img = _read(out)
    for color in P.METHOD_COLORS[:3]:
        assert _has_color(img, color)
    assert not _has_color(img, P.METHOD_COLORS[3])  # only three methods drawn


def test_pr_curves_use_the_palette_in_method_order(tmp_path, runs):
    reported, scores, gt = runs
    curves = {n: M.pr_curve(reported[n], scores[n], gt, 2, "C") for n in reported}
    img = _read(P.pr_curves(tmp_path / "pr.png", curves, "C"))
    for color in P.METHOD_COLORS[:3]:
        assert _has_color(img, color)
    b = {n: M.pr_curve(reported[n], scores[n], gt, 2, "B") for n in reversed(list(reported))}
    _read(P.pr_curves(tmp_path / "prb.png", b, "B"))
    raw = {"x": (np.linspace(0, 1, 5), np.array([1, 1, 0.8, np.nan, 0.5]))}
    _read(P.pr_curves(tmp_path / "raw.png", raw, "my label"))
    assert P.method_colors(["b", "a"]) == {"b": P.METHOD_COLORS[0], "a": P.METHOD_COLORS[1]}


@pytest.mark.parametrize("metric", ["precision", "f1"])
def test_tolerance_curves(tmp_path, runs, metric):
    reported, _, gt = runs
    acc = {n: M.accuracy_vs_tolerance(r, gt, 15, metric=metric) for n, r in reported.items()}
    _read(P.tolerance_curves(tmp_path / "t.png", acc, metric=metric))


def test_similarity_matrix_with_overlays(tmp_path, rng):
    n_query, n_ref = 50, 40
    dist = np.abs(np.arange(n_query)[:, None] * 0.8 - np.arange(n_ref)[None, :]).astype(np.float32)
    dist += rng.random(dist.shape).astype(np.float32)
    gt = GroundTruth.from_lists([[min(round(q * 0.8), n_ref - 1)] for q in range(n_query)], n_ref)
    img = _read(P.similarity_matrix(tmp_path / "s.png", dist, gt, dist.argmin(axis=1)))
    assert _has_color(img, P.GT_OVERLAY_COLOR, min_pixels=5, tol=30)
    _read(
        P.similarity_matrix(tmp_path / "s2.png", -dist, kind="similarity", reported=dist.argmin(1))
    )


def test_similarity_matrix_downsamples_large_input(tmp_path, rng):
    big = rng.random((2100, 1700)).astype(np.float32)
    img = _read(P.similarity_matrix(tmp_path / "big.png", big, max_pixels=300))
    assert img.shape[0] < 1500


def test_block_mean_known_answer():
    mat = np.arange(5 * 4, dtype=np.float32).reshape(5, 4)
    out = P._block_mean(mat, 2)  # blocks of 3 x 2 rows/cols; the last row block has 2 rows
    expected = np.array(
        [[mat[:3, :2].mean(), mat[:3, 2:].mean()], [mat[3:, :2].mean(), mat[3:, 2:].mean()]]
    )
    np.testing.assert_allclose(out, expected)
    assert P._block_mean(mat, 10).shape == (5, 4)


def test_gt_layers_merge_and_stack():
    # query 0: refs 2,3 merge at tolerance 0 (adjacent); query 1: a revisit -> two layers
    gt = GroundTruth.from_lists([[2, 3], [1, 8], []], 10)
    layers = P._gt_layers(gt, 0)
    assert len(layers) == 2
    lo0, hi0 = layers[0]
    np.testing.assert_allclose([lo0[0], hi0[0], lo0[1], hi0[1]], [1.5, 3.5, 0.5, 1.5])
    assert np.isnan(lo0[2]) and np.isnan(layers[1][0][0])
    assert (layers[1][0][1], layers[1][1][1]) == (7.5, 8.5)
    assert len(P._gt_layers(gt, 3)) == 1  # 1±3 and 8±3 touch


def test_deviation_histogram(tmp_path, runs):
    reported, _, gt = runs
    devs = {n: M.deviations(r, gt) for n, r in reported.items()}
    devs["no-gt"] = np.array([0.0, 1.0, np.inf, np.nan, 40.0])
    _read(P.deviation_histogram(tmp_path / "d.png", devs, max_bin=10))
    with pytest.raises(ValueError, match=">= 0"):
        P.deviation_histogram(tmp_path / "bad.png", {"x": np.array([-1.0])})


def test_example_pairs_frames_green_and_red(tmp_path, rng):
    gray = rng.integers(0, 255, (48, 64), dtype=np.uint8)
    bgr = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    good = _read(P.example_pairs(tmp_path / "g.png", [(gray, bgr, True, "q 3 -> r 3")]))
    assert _has_color(good, P.CORRECT_COLOR, 500) and not _has_color(good, P.WRONG_COLOR, 500)
    pairs = [(gray, bgr, i % 2 == 0, f"q {i}") for i in range(3)]
    mixed = _read(P.example_pairs(tmp_path / "m.png", pairs, ncols=2))
    assert _has_color(mixed, P.CORRECT_COLOR, 500) and _has_color(mixed, P.WRONG_COLOR, 500)


def test_existing_output_needs_overwrite(tmp_path, runs):
    reported, _, gt = runs
    path = tmp_path / "m.png"
    P.match_plot(path, {"fmpr": reported["fmpr"]}, gt, 2)
    before = path.read_bytes()
    with pytest.raises(OutputExistsError):
        P.match_plot(path, {"fmpr": reported["fmpr"]}, gt, 2)
    assert path.read_bytes() == before
    P.match_plot(path, {"nn": reported["nn"]}, gt, 2, overwrite=True)
    assert path.read_bytes() != before
    assert not list(tmp_path.glob(".tmp-*"))


def test_global_matplotlib_state_is_left_alone(tmp_path, runs):
    reported, _, gt = runs
    before = dict(matplotlib.rcParams)
    P.match_plot(tmp_path / "m.png", {"nn": reported["nn"]}, gt, 2)
    assert dict(matplotlib.rcParams) == before
    code = (
        "import sys, numpy as np\n"
        "from tubeloc.eval import plots\n"
        "from tubeloc.io.groundtruth import synchronized\n"
        f"plots.tolerance_curves({str(tmp_path / 't.png')!r}, {{'a': np.linspace(0, 1, 5)}})\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda p, gt: P.match_plot(p, {}, gt, 0), "at least one"),
        (lambda p, gt: P.match_plot(p, {"a": np.zeros(3, int)}, gt, 0), "shape"),
        (lambda p, gt: P.pr_curves(p, {}), "at least one"),
        (lambda p, gt: P.tolerance_curves(p, {"a": np.ones(3)}, metric="recall"), "metric"),
        (lambda p, gt: P.similarity_matrix(p, np.zeros(5)), "matrix"),
        (lambda p, gt: P.similarity_matrix(p, np.zeros((4, 4)), gt), "ground truth"),
        (lambda p, gt: P.similarity_matrix(p, np.zeros((6, 6)), kind="x"), "kind"),
        (lambda p, gt: P.example_pairs(p, []), "at least one"),
        (
            lambda p, gt: P.example_pairs(p, [(np.zeros((4, 4)), np.zeros((4, 4)), True, "")]),
            "uint8",
        ),
        (
            lambda p, gt: P.example_pairs(
                p, [(np.zeros((4, 4, 2), np.uint8), np.zeros((4, 4), np.uint8), True, "")]
            ),
            "grayscale",
        ),
    ],
)
def test_bad_input_raises_value_error(tmp_path, call, match):
    with pytest.raises(ValueError, match=match):
        call(tmp_path / "x.png", synchronized(6, 6))
    assert not (tmp_path / "x.png").exists()
