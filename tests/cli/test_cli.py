"""End-to-end CLI tests on tiny synthetic folders (main(argv) is called directly)."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tubeloc.cli import main
from tubeloc.route.routemap import RouteMap


def _scene(n: int, seed: int, shift: int = 0, gain: float = 1.0) -> list[np.ndarray]:
    """A long random texture seen through a sliding window: frame i shows columns 8i.."""
    rng = np.random.default_rng(seed)
    world = cv2.GaussianBlur(rng.integers(0, 256, (60, 8 * n + 120)).astype(np.float32), (0, 0), 2)
    world = cv2.normalize(world, None, 0, 255, cv2.NORM_MINMAX)
    frames = []
    for i in range(n):
        f = world[:, 8 * i + shift : 8 * i + shift + 80] * gain
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    return frames


@pytest.fixture
def traversals(tmp_path):
    ref, qry = tmp_path / "ref", tmp_path / "qry"
    ref.mkdir()
    qry.mkdir()
    for i, f in enumerate(_scene(40, 1)):
        cv2.imwrite(str(ref / f"r{i:03d}.png"), f)
    rng = np.random.default_rng(2)
    for i, f in enumerate(_scene(40, 1, shift=2, gain=0.8)):
        noisy = np.clip(f + rng.normal(0, 4, f.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(qry / f"q{i:03d}.png"), noisy)
    return ref, qry


def test_version_and_help(capsys) -> None:
    assert main(["--version"]) == 0
    assert "tubeloc" in capsys.readouterr().out
    assert main([]) == 2


PLAIN = ["--methods", "nn,seqslam,ablem"]  # a plain map of the baselines' descriptors


def test_map_build_info_and_no_overwrite(traversals, tmp_path, capsys) -> None:
    ref, _ = traversals
    out = tmp_path / "route.tlmap"
    assert main(["map", "build", str(ref), "-o", str(out), "-q", *PLAIN]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["frames"] == 40 and built["method"] == "descriptors"
    route = RouteMap.load(out)
    assert {d.name for d in route.descriptor_sets.values()} >= {"ldb"}
    assert main(["map", "info", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["n_frames"] == 40
    before = out.read_bytes()
    assert main(["map", "build", str(ref), "-o", str(out), "-q"]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert out.read_bytes() == before
    # without --method(s): the map the recommended method (fmpr) needs
    default = tmp_path / "default.tlmap"
    assert main(["map", "build", str(ref), "-o", str(default), "-q"]) == 0
    assert json.loads(capsys.readouterr().out)["method"] == "fmpr"
    assert RouteMap.load(default).meta["builder"] == "fmpr"
    assert main(["map", "build", str(ref), "-o", str(tmp_path / "x.tlmap"),
                 "--methods", "fmpr,nn"]) == 2  # fmt: skip
    assert "need different route maps" in capsys.readouterr().err


def test_map_build_never_replaces_a_file_it_reads(traversals, tmp_path, capsys) -> None:
    ref, _ = traversals
    video = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for f in _scene(12, 3):
        writer.write(cv2.cvtColor(cv2.resize(f, (64, 48)), cv2.COLOR_GRAY2BGR))
    writer.release()
    before = video.read_bytes()
    code = main(["map", "build", str(video), "-o", str(video), "--overwrite", "-q", *PLAIN])
    assert code == 2 and "drive.avi" in capsys.readouterr().err
    assert video.read_bytes() == before
    meta = tmp_path / "metadata.csv"
    meta.write_text("frame,timestamp\n" + "".join(f"{i},{i}\n" for i in range(40)))
    code = main(["map", "build", str(ref), "-o", str(meta), "--metadata", str(meta),
                 "--overwrite", "-q", *PLAIN])  # fmt: skip
    assert code == 2 and meta.read_text().startswith("frame,timestamp")
    # a map written into the frames folder deletes nothing: allowed
    assert main(["map", "build", str(ref), "-o", str(ref / "route.tlmap"), "-q", *PLAIN]) == 0


@pytest.mark.parametrize("method", ["nn", "seqslam", "ablem", None])
def test_localize_streams_json_lines(traversals, tmp_path, capsys, method) -> None:
    ref, qry = traversals
    out = tmp_path / "route.tlmap"
    build = [] if method is None else PLAIN  # None: the defaults (the recommended fmpr)
    assert main(["map", "build", str(ref), "-o", str(out), "-q", *build]) == 0
    capsys.readouterr()
    chosen = [] if method is None else ["--method", method]
    assert main(["localize", str(out), str(qry), *chosen, "-q"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == 40
    assert set(lines[0]) >= {"query", "reference", "score", "state", "ms"}
    assert [x["query"] for x in lines] == list(range(40))
    correct = sum(abs(x["reference"] - x["query"]) <= 2 for x in lines)
    assert correct >= 30, f"{method}: only {correct}/40 within 2 frames"


def test_localize_out_file_and_csv(traversals, tmp_path, capsys) -> None:
    ref, qry = traversals
    route = tmp_path / "route.tlmap"
    main(["map", "build", str(ref), "-o", str(route), "-q", *PLAIN])
    res = tmp_path / "res.csv"
    nn = ["--method", "nn"]
    assert main(["localize", str(route), str(qry), *nn, "--format", "csv", "--out", str(res),
                 "-q"]) == 0  # fmt: skip
    rows = res.read_text().splitlines()
    assert rows[0].startswith("query,name,reference") and len(rows) == 41
    assert main(["localize", str(route), str(qry), *nn, "--out", str(res), "-q"]) == 1  # exists


def test_usage_errors_exit_2(traversals, tmp_path, capsys) -> None:
    ref, qry = traversals
    route = tmp_path / "route.tlmap"
    main(["map", "build", str(ref), "-o", str(route), "-q", *PLAIN])
    capsys.readouterr()
    assert main(["localize", str(route), str(qry), "--method", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown matcher 'nope'" in err and "seqslam" in err and "Traceback" not in err
    assert main(["localize", str(route), str(qry), "--method", "nn", "--set", "nn.bogus=1"]) == 2
    assert "unknown config key nn.bogus" in capsys.readouterr().err
    assert main(["localize", str(route), str(qry), "--set", "nosuch.key=1"]) == 2
    assert main(["eval", "--methods", "nn", "--out", str(tmp_path / "x")]) == 2
    assert main(["localize", str(route), str(qry), "--method", "nn",
                 "--min-confidence", "1.5"]) == 2  # fmt: skip


def test_runtime_errors_exit_1(tmp_path, capsys) -> None:
    assert main(["map", "build", str(tmp_path / "missing"), "-o", str(tmp_path / "m.tlmap")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["map", "build", str(empty), "-o", str(tmp_path / "m.tlmap")]) == 1
    assert "no images found" in capsys.readouterr().err
    bad = tmp_path / "bad.tlmap"
    bad.write_bytes(b"garbage" * 50)
    assert main(["map", "info", str(bad)]) == 1
    assert "not a tubeloc route map" in capsys.readouterr().err
    assert not (tmp_path / "m.tlmap").exists()


def test_eval_writes_metrics_and_report(traversals, tmp_path, capsys) -> None:
    ref, qry = traversals
    out = tmp_path / "ev"
    code = main(
        [
            "eval",
            "--reference",
            str(ref),
            "--query",
            str(qry),
            "--gt",
            "synchronized",
            "--methods",
            "nn,seqslam,ablem",
            "--tolerance",
            "2,5",
            "--out",
            str(out),
            "-q",
        ]
    )
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_query"] == 40 and m["n_reference"] == 40
    for name in ("nn", "seqslam", "ablem"):
        e = m["methods"][name]
        for key in (
            "precision_at_full_recall",
            "f1_max",
            "auc",
            "recall_at_100_precision",
            "recall_at_99_precision",
            "f1_max_retrieval",
            "auc_retrieval",
        ):
            assert set(e[key]) == {"2", "5"}, key
            assert all(0.0 <= v <= 1.0 for v in e[key].values())
        assert set(e["ms_per_frame"]) == {"median", "extract", "match"}
        assert "config" in e
        assert (out / "matches" / f"{name}.csv").is_file()
    assert set(m["methods"]["nn"]["recall_at_k"]) == {"1", "5", "10"}
    html = (out / "report.html").read_text()
    assert "<table" in html and "seqslam" in html
    run = json.loads((out / "run.json").read_text())
    assert run["versions"]["tubeloc"] and run["methods"] == ["nn", "seqslam", "ablem"]
    # Not overwritten without --overwrite.
    assert (
        main(
            [
                "eval",
                "--reference",
                str(ref),
                "--query",
                str(qry),
                "--gt",
                "synchronized",
                "--methods",
                "nn",
                "--out",
                str(out),
                "-q",
            ]
        )
        == 1
    )


def test_eval_gt_length_mismatch(traversals, tmp_path, capsys) -> None:
    ref, qry = traversals
    gt = tmp_path / "gt.json"
    gt.write_text(json.dumps([[i, [i]] for i in range(10)]))
    assert (
        main(
            [
                "eval",
                "--reference",
                str(ref),
                "--query",
                str(qry),
                "--gt",
                str(gt),
                "--methods",
                "nn",
                "--out",
                str(tmp_path / "o"),
                "-q",
            ]
        )
        == 1
    )
    assert "has 10 queries but the query traversal has 40" in capsys.readouterr().err


def test_localize_pipe_streams_before_end(traversals, tmp_path) -> None:
    """`tubeloc localize ... | head -3` gets its lines before the route is processed."""
    ref, qry = traversals
    route = tmp_path / "route.tlmap"
    main(["map", "build", str(ref), "-o", str(route), "-q", *PLAIN])
    proc = subprocess.Popen(
        [sys.executable, "-m", "tubeloc", "localize", str(route), str(qry), "--method", "nn"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    first = proc.stdout.readline()
    assert json.loads(first)["query"] == 0
    proc.stdout.close()  # like `head` exiting
    proc.wait(timeout=60)
    with proc.stderr:
        assert "Traceback" not in proc.stderr.read()


def test_any_matcher_on_any_descriptor(traversals, tmp_path, capsys) -> None:
    ref, qry = traversals
    out = tmp_path / "ev"
    code = main(
        [
            "eval",
            "--reference",
            str(ref),
            "--query",
            str(qry),
            "--gt",
            "synchronized",
            "--methods",
            "nn,seqslam,ablem",
            "--set",
            "nn.descriptor=hog",
            "--set",
            "seqslam.descriptor=ldb",
            "--set",
            "ablem.descriptor=sad",
            "--tolerance",
            "2",
            "--out",
            str(out),
            "--no-plots",
            "-q",
        ]
    )
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())["methods"]
    assert set(m["nn"]["config"]["descriptors"]) == {"hog"}
    assert set(m["seqslam"]["config"]["descriptors"]) == {"ldb"}
    assert set(m["ablem"]["config"]["descriptors"]) == {"sad"}
    for name in m:
        assert m[name]["precision_at_full_recall"]["2"] > 0.5, name
