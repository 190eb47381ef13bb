"""``tubeloc train pairs|descriptor|export`` through ``main()``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.cli import main


@pytest.fixture
def folder(tmp_path: Path, rng: np.random.Generator) -> Path:
    out = tmp_path / "imgs"
    out.mkdir()
    for k in range(10):
        noise = rng.integers(0, 256, (60, 80), dtype=np.uint8)
        cv2.imwrite(str(out / f"f{k:02d}.png"), cv2.resize(noise, (320, 240)))
    (out / "bad.png").write_bytes(b"not a png")
    return out


def test_pairs_writes_png_grids(folder: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "pairs"
    assert (
        main(
            [
                "train",
                "pairs",
                "--data",
                str(folder),
                "--show",
                "5",
                "--per-grid",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    grids = sorted(out.glob("pairs_*.png"))
    assert len(grids) == 2
    image = cv2.imread(str(grids[0]), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (3 * 120 + 2 * 4, 2 * 160 + 4)
    # the same seed draws the same pairs; existing files are not replaced without --overwrite
    assert (
        main(
            [
                "train",
                "pairs",
                "--data",
                str(folder),
                "--show",
                "5",
                "--per-grid",
                "3",
                "--out",
                str(out),
            ]
        )
        == 1
    )
    assert "exists" in capsys.readouterr().err


@pytest.mark.slow
def test_descriptor_then_resume_then_export(folder: Path, tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    args = [
        "train",
        "descriptor",
        "--data",
        str(folder),
        "--out",
        str(run),
        "--batch",
        "2",
        "--epochs",
        "2",
        "--max-steps",
        "2",
        "--val-fraction",
        "0.2",
        "-q",
    ]
    assert main(args) == 0
    assert "stopped (resume with --resume) after 2 steps" in capsys.readouterr().out
    info = json.loads((run / "config.json").read_text())
    assert info["skipped_images"] == 1 and info["config"]["max_steps"] == 2
    assert main(args) == 2  # a second fresh run into the same folder is refused
    assert "already holds a training run" in capsys.readouterr().err
    resumed = [
        a if a != "2" or i != args.index("--max-steps") + 1 else "5" for i, a in enumerate(args)
    ]
    assert main([*resumed, "--resume"]) == 0
    assert "after 5 steps" in capsys.readouterr().out  # 9 usable images: 7 train, 3 steps/epoch
    onnx_path = tmp_path / "enc.onnx"
    assert main(["train", "export", str(run / "encoder.pt"), "--out", str(onnx_path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["max_abs_diff"] < 1e-4 and onnx_path.is_file()
    int8_path = tmp_path / "enc_int8.onnx"
    export = ["train", "export", str(run / "encoder.pt"), "--out", str(int8_path)]
    assert main([*export, "--int8"]) == 2  # no calibration frames
    assert "--calibration" in capsys.readouterr().err
    assert main([*export, "--int8", "--calibration", str(folder)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["int8"] and report["calibration_frames"] == 10 and int8_path.is_file()
    assert report["min_cosine_vs_fp32"] > 0.95
    assert main([*export, "--int8", "--calibration", str(folder)]) == 1  # exists: not replaced
    pruned = tmp_path / "enc_pruned.onnx"
    export = ["train", "export", str(run / "encoder.pt"), "--out", str(pruned)]
    assert main([*export, "--prune-conv2", "32"]) == 2  # no calibration frames
    assert "--calibration" in capsys.readouterr().err
    assert main([*export, "--prune-conv2", "0", "--calibration", str(folder)]) == 2
    capsys.readouterr()
    assert main([*export, "--prune-conv2", "32", "--calibration", str(folder)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert len(report["conv2_channels"]) == 32 and pruned.is_file()
    assert "int8" not in report and 0.0 < report["min_cosine_vs_fp32"] <= 1.0 + 1e-6


def test_missing_data_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    code = main(
        ["train", "descriptor", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "run")]
    )
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such folder or manifest" in err[0]
    assert main(["train", "descriptor", "--data", "synth:nosuch", "--out", str(tmp_path)]) == 2


def test_lcn_run_carries_its_input_norm_to_the_weights_and_the_descriptor(
    folder: Path, tmp_path: Path, capsys
) -> None:
    import numpy as np
    import torch

    from tubeloc.describe import DESCRIPTORS
    from tubeloc.nn.weights import load_encoder

    run = tmp_path / "run"
    args = ["train", "descriptor", "--data", str(folder), "--out", str(run), "--batch", "2"]
    args += ["--max-steps", "1", "--val-fraction", "0.2", "--input-norm", "lcn", "-q"]
    assert main(args) == 0
    encoder, meta = load_encoder(run / "encoder.pt")
    assert encoder.input_norm == "lcn" and meta["config"]["input_norm"] == "lcn"
    assert load_encoder(run / "checkpoint.pt")[0].input_norm == "lcn"
    onnx_path = tmp_path / "lcn.onnx"
    assert main(["train", "export", str(run / "encoder.pt"), "--out", str(onnx_path)]) == 0
    capsys.readouterr()
    frame = (np.random.default_rng(0).random((120, 160)) * 255).astype(np.uint8)
    got = DESCRIPTORS.create("calc", weights=str(onnx_path)).describe(frame)
    with torch.inference_mode():
        want = encoder(torch.from_numpy(frame.astype(np.float32) / 255.0)[None, None])[0]
    want = want.numpy() / max(float(np.linalg.norm(want.numpy())), 1e-12)
    np.testing.assert_allclose(got, want, atol=1e-4)
    assert main([*args[:-3], "--resume", "-q"]) == 2  # resuming without --input-norm lcn
    assert "input_norm" in capsys.readouterr().err


def test_init_weights_flag_reaches_the_config_and_checks_the_input(
    folder: Path, tmp_path: Path, capsys
) -> None:
    args = ["train", "descriptor", "--data", str(folder), "--batch", "2", "--max-steps", "1"]
    args += ["--val-fraction", "0.2", "--objective", "metric", "--init-weights", "random", "-q"]
    assert main([*args, "--out", str(tmp_path / "plain")]) == 2  # calc_random has the LCN input
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "init_weights" in err[0]
    assert main([*args, "--input-norm", "lcn", "--out", str(tmp_path / "run")]) == 0
    info = json.loads((tmp_path / "run" / "config.json").read_text())
    assert info["config"]["init_weights"] == "random"
