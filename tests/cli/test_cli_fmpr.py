"""The FMPR commands end to end on a tiny synthetic street: map build --method fmpr, map show,
localize with a start index, eval with fmpr and fmpr_nokf beside the baselines."""

from __future__ import annotations

import json

import pytest

from tubeloc.cli import main
from tubeloc.route.fmpr.model import FmprModel
from tubeloc.route.routemap import RouteMap


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    from tubeloc.synth import tiny_dataset

    return tiny_dataset(tmp_path_factory.mktemp("street"))


def test_fmpr_map_build_show_localize(street, tmp_path, capsys) -> None:
    ref = street.parent / "reference"
    route = tmp_path / "route.tlmap"
    meta = str(ref / "metadata.csv")
    assert (
        main(
            [
                "map",
                "build",
                str(ref),
                "-o",
                str(route),
                "--method",
                "fmpr",
                "--metadata",
                meta,
                "-q",
            ]
        )
        == 0
    )
    built = json.loads(capsys.readouterr().out)
    assert built["method"] == "fmpr" and built["descriptors"] == ["lowres"]
    loaded = RouteMap.load(route)
    model = FmprModel.from_route_map(loaded)
    assert len(model.motion_d) == loaded.n_frames
    assert loaded.meta["builder"] == "fmpr"
    # map show: the motion and theta plots always, one PNG per key frame, MCL with --query
    out = tmp_path / "show"
    assert (
        main(
            [
                "map",
                "show",
                str(route),
                "--out",
                str(out),
                "--query",
                str(street.parent / "night_stops"),
                "-q",
            ]
        )
        == 0
    )
    shown = json.loads(capsys.readouterr().out)
    names = set(shown["files"])
    assert {"motion.png", "theta.png"} <= names
    assert sum(n.startswith("keyframe_") for n in names) == min(12, len(model.keyframes))
    for name in names:
        assert (out / name).stat().st_size > 1000
    # localize streams one line per frame with FMPR's states
    assert (
        main(["localize", str(route), str(street.parent / "night_stops"), "--method", "fmpr", "-q"])
        == 0
    )
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert lines[0]["state"] == "start" and lines[0]["reference"] == 0
    assert {x["state"] for x in lines} <= {
        "start",
        "tracking",
        "stopped",
        "dead_slow",
        "tunnel",
        "lost",
        "relocalized",
        "unknown",  # confidence below the default --min-confidence
    } | {f"keyframe:{k.id}" for k in model.keyframes}
    # a start index outside the map is a usage error naming the problem
    assert (
        main(
            [
                "localize",
                str(route),
                str(street.parent / "night_stops"),
                "--method",
                "fmpr",
                "--start-index",
                "99999",
                "-q",
            ]
        )
        == 2
    )
    assert "99999" in capsys.readouterr().err
    # a plain map is refused by fmpr with a clear message
    plain = tmp_path / "plain.tlmap"
    assert main(["map", "build", str(ref), "-o", str(plain), "-q", "--methods", "nn"]) == 0
    capsys.readouterr()
    assert (
        main(["localize", str(plain), str(street.parent / "night_stops"), "--method", "fmpr", "-q"])
        == 1
    )
    assert "not built with FMPR" in capsys.readouterr().err


def test_eval_with_fmpr_and_baselines(street, tmp_path, capsys) -> None:
    out = tmp_path / "ev"
    code = main(
        [
            "eval",
            "--manifest",
            str(street),
            "--pair",
            "reference:night_stops",
            "--methods",
            "fmpr,fmpr_nokf,nn,seqslam",
            "--tolerance",
            "2,5,15",
            "--out",
            str(out),
            "-q",
        ]
    )
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["methods"]) == {"fmpr", "fmpr_nokf", "nn", "seqslam"}
    for name in ("fmpr", "fmpr_nokf"):
        e = m["methods"][name]
        assert set(e["precision_at_full_recall"]) == {"2", "5", "15"}
        assert e["n_answered"] == m["n_query"]  # FMPR answers every frame (recall 1)
    assert (out / "report.html").is_file() and (out / "similarity_matrix.png").is_file()


def test_bad_fmpr_build_key(street, tmp_path, capsys) -> None:
    ref = street.parent / "reference"
    assert (
        main(
            [
                "map",
                "build",
                str(ref),
                "-o",
                str(tmp_path / "r.tlmap"),
                "--method",
                "fmpr",
                "--set",
                "fmpr_build.bogus=1",
            ]
        )
        == 2
    )
    assert "unknown config key fmpr_build.bogus" in capsys.readouterr().err
