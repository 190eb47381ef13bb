"""The evaluation library: mask kinds, summaries, tables, the report grid."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.classical import CLASSICAL
from tubeloc.inpaint.evaluate import (
    EvalConfig,
    evaluate,
    format_table,
    resolve_mask_kinds,
    summarize,
)
from tubeloc.inpaint.report import make_grid


def test_resolve_kinds(tmp_path: Path) -> None:
    nvidia = tmp_path / "nvidia_irregular"
    for g in range(2):
        (nvidia / f"group{g}").mkdir(parents=True)
        m = np.zeros((16, 16), np.uint8)
        m[: 4 * (g + 1)] = 255
        cv2.imwrite(str(nvidia / f"group{g}" / "0.png"), m)
    kinds = resolve_mask_kinds(["rect", "ca", str(nvidia)])
    assert [k.name for k in kinds] == ["rect", "ca", "nvidia_g0", "nvidia_g1"]
    assert [k.generated for k in kinds] == [True, True, False, False]
    g1 = kinds[3].make(3, 8, 0)
    assert len(g1) == 3 and all(m.mean() == 0.5 for m in g1)
    with pytest.raises(ConfigError, match="repeat"):
        resolve_mask_kinds(["rect", "rect"])
    with pytest.raises(ConfigError, match="unknown mask kind"):
        resolve_mask_kinds(["squares"])
    with pytest.raises(ConfigError, match="data folder"):
        resolve_mask_kinds(["objects_coco"])
    with pytest.raises(DataError, match="not found"):
        resolve_mask_kinds([str(tmp_path / "none/")])


def test_summarize_skips_nan() -> None:
    rows = [
        {
            "psnr": 20.0,
            "ssim": 0.5,
            "l1_percent": 2.0,
            "psnr_hole": float("nan"),
            "l1_percent_hole": 1.0,
            "hole_ratio": 0.0,
        },
        {
            "psnr": 30.0,
            "ssim": 0.7,
            "l1_percent": 4.0,
            "psnr_hole": 10.0,
            "l1_percent_hole": 3.0,
            "hole_ratio": 0.2,
        },
    ]
    s = summarize(rows)
    assert s["psnr"] == 25.0 and s["psnr_hole"] == 10.0 and s["n"] == 2 and s["hole_ratio"] == 0.1


def test_evaluate_library_and_table(tmp_path: Path) -> None:
    images = []
    for i in range(2):
        rng = np.random.default_rng(i)
        img = cv2.GaussianBlur((rng.random((40, 40, 3)) * 255).astype(np.uint8), (0, 0), 3)
        cv2.imwrite(str(tmp_path / f"{i}.png"), img)
        images.append(tmp_path / f"{i}.png")
    out = tmp_path / "out"
    out.mkdir()
    results = evaluate(
        images,
        resolve_mask_kinds(["rect", "freeform"]),
        {"telea": CLASSICAL.create("telea")},
        EvalConfig(n=3, size=32, methods=("telea",), report_rows=2),
        out,
    )
    assert results["methods"]["telea"]["mixture"]["n"] == 6
    assert len(results["images"]) == 3  # cycled over the 2 images
    table = format_table(results)
    assert table.splitlines()[0] == "| method | rect | freeform | mixture |"
    with pytest.raises(DataError):
        evaluate([], [], {}, EvalConfig(), out)


def test_make_grid() -> None:
    mask = np.zeros((8, 10), bool)
    mask[2:4, 2:5] = True
    sample = {
        "input": np.zeros((8, 10, 3), np.float32),
        "mask": mask,
        "outputs": {"a": np.ones((8, 10, 3), np.float32), "b": np.ones((8, 10, 3), np.float32)},
        "truth": np.ones((8, 10, 3), np.float32),
    }
    grid = make_grid([sample, sample], ["a", "b"])
    assert grid.dtype == np.uint8 and grid.shape[1] == 5 * (10 + 4)
    assert grid.shape[0] == 22 + 2 * (8 + 4)


def test_evaluate_uses_the_large_image_strategy(tmp_path: Path, make_fake) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), np.full((64, 64, 3), 90, np.uint8))
    fake = make_fake("deepgin", native_size=32, multiple=8)
    out = tmp_path / "out"
    out.mkdir()
    config = EvalConfig(n=1, size=64, methods=("deepgin",), report_rows=0)
    evaluate([tmp_path / "a.png"], resolve_mask_kinds(["rect"]), {"deepgin": fake}, config, out)
    assert fake.calls == [(4, 32, 32, 3)]  # auto → DeepGIN sub-sampling: 4 sub-images of 32
    with pytest.raises(ConfigError, match="unknown strategy"):
        evaluate([tmp_path / "a.png"], [], {}, EvalConfig(strategy="zoom"), out)
