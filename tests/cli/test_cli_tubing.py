"""``tubeloc localize --method tubing`` and ``tubeloc eval --methods tubing,nn`` on the tiny
synthetic street."""

from __future__ import annotations

import json

import pytest

from tubeloc.cli import main


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    from tubeloc.synth import tiny_dataset

    return tiny_dataset(tmp_path_factory.mktemp("street"))


@pytest.mark.slow
def test_localize_with_tubing(street, tmp_path, capsys) -> None:
    route = tmp_path / "route.tlmap"
    ref = street.parent / "reference"
    low = ["--set", "tubing.descriptor=lowres"]  # independent of the default descriptor
    build = ["map", "build", str(ref), "-o", str(route), "--methods", "tubing", *low, "-q"]
    assert main(build) == 0
    capsys.readouterr()
    query = str(street.parent / "day_beyond")
    assert main(["localize", str(route), query, "--method", "tubing", *low, "-q"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) > 50 and [x["query"] for x in lines] == list(range(len(lines)))
    states = {x["state"] for x in lines}
    assert states <= {"initializing", "tracking", "reinitializing"} and "tracking" in states
    assert all(0.0 <= x["score"] <= 1.0 for x in lines)
    assert all("tube" in x and "ratio" in x for x in lines), lines[:3]
    # the first frames of the street are localized within a few frames of the truth
    assert abs(lines[20]["reference"] - 20) <= 5
    # an unknown key is a one-line configuration error (exit 2)
    bad = ["localize", str(route), query, "--method", "tubing", "--set", "tubing.nope=1", "-q"]
    assert main(bad) == 2


@pytest.mark.slow
def test_eval_tubing_and_nn(street, tmp_path) -> None:
    out = tmp_path / "ev"
    code = main(
        [
            "eval",
            "--manifest",
            str(street),
            "--pair",
            "reference:night_stops",
            "--methods",
            "tubing,nn",
            "--tolerance",
            "2,5",
            "--set",
            "tubing.descriptor=lowres",
            "--no-plots",
            "--out",
            str(out),
            "-q",
        ]
    )
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["methods"]) == {"tubing", "nn"}
    for name in ("tubing", "nn"):
        e = m["methods"][name]
        assert 0.0 <= e["init_precision"] <= 1.0 and e["init_frames"] >= 1.0
        assert e["n_answered"] == m["n_query"]  # both answer every frame
        assert set(e["f1_max"]) == {"2", "5"}
    assert m["methods"]["tubing"]["config"]["matcher"]["th_init"] == 0.8
    rows = (out / "matches" / "tubing.csv").read_text().splitlines()
    assert len(rows) == m["n_query"] + 1


@pytest.mark.slow
def test_eval_selects_the_learned_descriptor(street, tmp_path) -> None:
    out = tmp_path / "ev"
    args = ["eval", "--manifest", str(street), "--pair", "reference:day_beyond"]
    args += ["--methods", "tubing,nn", "--set", "nn.descriptor=calc"]
    args += ["--set", "tubing.descriptor=calc", "--no-plots", "--out", str(out), "-q"]
    assert main(args) == 0
    m = json.loads((out / "metrics.json").read_text())["methods"]
    for name in ("tubing", "nn"):
        assert list(m[name]["config"]["descriptors"]) == ["calc"]
        assert m[name]["init_precision"] is not None
