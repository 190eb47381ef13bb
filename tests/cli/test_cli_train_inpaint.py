"""``tubeloc train inpaint|autoencoder|export-inpaint`` end to end on a tiny image folder."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.cli import main


@pytest.fixture
def images(tmp_path: Path) -> Path:
    folder = tmp_path / "images"
    folder.mkdir()
    rng = np.random.default_rng(3)
    for i in range(3):
        image = cv2.GaussianBlur(rng.integers(0, 256, (48, 48, 3)).astype(np.uint8), (0, 0), 3)
        cv2.imwrite(str(folder / f"{i}.png"), image)
    return folder


def test_print_params_matches_the_source(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "inpaint", "--model", "deepgin", "--print-params"]) == 0
    out = capsys.readouterr().out
    assert "generator: 42,567,850 (42.57 M)" in out and "coarse (G1): 8,167,843" in out
    assert (
        main(["train", "inpaint", "--model", "mdfb", "--print-params", "--set", "model.width=0.25"])
        == 0
    )
    assert "aux branch (training only)" in capsys.readouterr().out


@pytest.mark.slow
def test_train_resume_and_export(
    images: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    base = [
        "train", "inpaint", "--model", "deepgin", "--data", str(images), "--out", str(out),
        "--size", "32", "--batch", "1", "--warmup-epochs", "1", "--gan-epochs", "0",
        "--steps-per-epoch", "3", "--set", "model.ngf=8", "--set", "train.val_images=0",
    ]  # fmt: skip
    assert main([*base, "--steps", "2"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["step"] == 2
    assert main(base) == 1  # non-empty run folder without --resume
    assert "not empty" in capsys.readouterr().err
    assert main([*base, "--resume"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["step"] == 3
    onnx = tmp_path / "g.onnx"
    args = ["train", "export-inpaint", str(out / "model.pt"), "--model", "deepgin"]
    assert main([*args, "--out", str(onnx), "--size", "32"]) == 0
    assert onnx.is_file() and "max |onnx - torch|" in capsys.readouterr().out


def test_autoencoder_command(images: Path, tmp_path: Path) -> None:
    args = ["train", "autoencoder", "--data", str(images), "--out", str(tmp_path / "ae")]
    assert main([*args, "--width", "0.0625", "--size", "16", "--steps", "2"]) == 0
    assert (tmp_path / "ae" / "model.pt").is_file()


def test_usage_errors(images: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["train", "inpaint", "--model", "deepgin", "--data", str(images)]
    assert main([*base, "--out", str(tmp_path / "r"), "--set", "bogus.x=1"]) == 2
    assert "unknown config namespace 'bogus'" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "r"), "--set", "model.nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main([*base]) == 2  # no --out
    missing = tmp_path / "none"
    assert (
        main(
            [
                "train",
                "inpaint",
                "--model",
                "mdfb",
                "--data",
                str(missing),
                "-o",
                str(tmp_path / "o"),
            ]
        )
        == 1
    )
    assert "not found" in capsys.readouterr().err
