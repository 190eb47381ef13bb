"""``tubeloc synth`` end to end through ``tubeloc.cli.main``."""

from __future__ import annotations

import numpy as np

from tubeloc import cli


def test_route_resample_presets_and_errors(tmp_path, capsys) -> None:
    out = tmp_path / "ds"
    argv = [
        "synth",
        "route",
        "--preset",
        "tiny",
        "--out",
        str(out),
        "--frames",
        "12",
        "--size",
        "64x48",
        "--set",
        "synth.length=40",
        "-q",
    ]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "manifest:" in text and "reference" in text and (out / "manifest.toml").is_file()
    assert len(list((out / "reference").glob("frame_*.png"))) == 12
    assert cli.main(argv) == 1  # exists, no --overwrite
    assert "exists" in capsys.readouterr().err
    assert cli.main([*argv, "--overwrite"]) == 0
    assert cli.main(["synth", "route", "--preset", "nope", "--out", str(tmp_path / "x")]) == 2
    assert (
        cli.main(
            ["synth", "route", "--preset", "tiny", "--out", str(tmp_path / "x"), "--size", "big"]
        )
        == 2
    )
    capsys.readouterr()
    res = tmp_path / "res"
    assert (
        cli.main(
            [
                "synth",
                "resample",
                str(out / "night_stops"),
                "--gt",
                "synchronized",
                "--reference",
                str(out / "reference"),
                "--profile",
                "constant:2",
                "--out",
                str(res),
            ]
        )
        == 0
    )
    assert "6 frames from 12" in capsys.readouterr().out
    assert len(list((res / "night_stops_constant").glob("frame_*.png"))) == 6
    assert (
        cli.main(
            [
                "synth",
                "resample",
                str(tmp_path / "none"),
                "--gt",
                "synchronized",
                "--reference",
                str(out / "reference"),
                "--out",
                str(tmp_path / "r2"),
            ]
        )
        == 1
    )
    assert cli.main(["synth", "presets"]) == 0
    assert "tiny" in capsys.readouterr().out
    assert cli.main(["synth"]) == 2


def test_check_reports_numbers(tiny_manifest, capsys) -> None:
    import json

    assert cli.main(["synth", "check", str(tiny_manifest)]) == 0
    report = json.loads(capsys.readouterr().out)
    entry = report["reference->night_stops"]
    assert 0 <= entry["single_nn_precision"] <= 1
    assert entry["consecutive_apd_stopped"] < entry["consecutive_apd_moving"]
    assert np.isfinite(report["reference->day_beyond"]["sequence_precision"])
