"""Fleets (issue 14 item 3): ``--ray`` on map build / map add / eval gives the single-process
results (same descriptors and arrays, same metrics.json up to timing fields), the in-process
executor likewise, and the errors of a missing Ray or an unreachable head are one line, exit 2.

The Ray tests share one local Ray (2 CPUs) started once for this module; they are skipped, with
Ray's reason, only when Ray is not installed or cannot start here.
"""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tubeloc.cli import main
from tubeloc.errors import ConfigError
from tubeloc.eval.run import evaluate
from tubeloc.fleet import (
    LocalExecutor,
    RayConfig,
    RayExecutor,
    chunks,
    create_executor,
    parse_ray_address,
)
from tubeloc.io.dataset import load_manifest
from tubeloc.io.frames import open_source
from tubeloc.match import create_matcher
from tubeloc.route.build import build_route_map, describe_chunk
from tubeloc.route.builders import build_maps
from tubeloc.route.routemap import RouteMap

TIMING = ("ms_per_frame", "reference_extract_ms")  # the metrics.json fields that are timings


@pytest.fixture(scope="module")
def street(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny synthetic dataset's manifest (its traversals beside it)."""
    from tubeloc.synth import tiny_dataset

    return tiny_dataset(tmp_path_factory.mktemp("street"))


@pytest.fixture(scope="module")
def local_ray() -> Any:
    """One local Ray for the module (2 CPUs, no dashboard); skipped when it cannot start."""
    try:
        import ray
    except ImportError:
        pytest.skip("Ray is not installed (pip install 'tubeloc[ray]')")
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    except Exception as exc:  # whatever stops Ray here (no /dev/shm, ports, ...)
        pytest.skip(f"a local Ray cannot start here: {type(exc).__name__}: {exc}")
    yield ray
    ray.shutdown()


def _without_timing(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _without_timing(v) for k, v in x.items() if k not in TIMING}
    return x


def _same_maps(a: RouteMap, b: RouteMap) -> None:
    assert set(a.descriptor_sets) == set(b.descriptor_sets)
    for key, d in a.descriptor_sets.items():
        other = b.descriptors(key)
        assert np.array_equal(d.data, other.data) and np.array_equal(
            d.frame_index, other.frame_index
        ), key
    assert set(a.arrays) == set(b.arrays)
    for name, arr in a.arrays.items():
        assert np.array_equal(arr, b.arrays[name], equal_nan=arr.dtype.kind == "f"), name
    assert [(k.id, k.frame_index, k.ref_row) for k in a.keyframes] == [
        (k.id, k.frame_index, k.ref_row) for k in b.keyframes
    ]
    assert list(a.frames.frame_index) == list(b.frames.frame_index)
    assert list(a.frames.motion) == list(b.frames.motion)
    assert a.n_experiences == b.n_experiences
    for ea, eb in zip(a.experiences, b.experiences, strict=True):
        assert np.array_equal(ea.place, eb.place)
        _same_maps(ea.route, eb.route)


# ---- without Ray ------------------------------------------------------------------------------


def test_parse_ray_address() -> None:
    assert parse_ray_address(None) is None and parse_ray_address(" ") is None
    assert parse_ray_address("auto") == "auto"
    assert parse_ray_address("10.0.0.1:6379") == "10.0.0.1:6379"
    assert parse_ray_address("ray://head:10001") == "ray://head:10001"
    for bad in ("data/reference", "head", "head:", ":6379", "head:99999", "head:x"):
        with pytest.raises(ConfigError, match="HOST:PORT"):
            parse_ray_address(bad)


def test_chunks() -> None:
    assert list(chunks(range(7), 3)) == [[0, 1, 2], [3, 4, 5], [6]]
    assert list(chunks([], 2)) == []
    with pytest.raises(ValueError):
        list(chunks([1], 0))
    with pytest.raises(ConfigError, match="chunk"):
        create_executor("local", chunk="x")


def test_in_process_executor_builds_the_same_maps(street: Path) -> None:
    """Chunks of 7 frames (borders inside FMPR's global stride and the motion meter's pairs)."""
    ref = open_source(street.parent / "reference")
    matchers = {n: create_matcher(n) for n in ("nn", "ablem", "fmpr")}
    plain = build_maps(ref, matchers)
    with create_executor("local", chunk=7) as ex:
        fleet = build_maps(ref, matchers, executor=ex)
    for name in matchers:
        _same_maps(plain[name], fleet[name])


def test_ray_missing_is_one_line_exit_2(street: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "r.tlmap"
    rc = main(["map", "build", str(street.parent / "reference"), "-o", str(out), "--ray"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists()
    assert len(err.splitlines()) == 1 and "tubeloc[ray]" in err


def test_unreachable_head_is_one_line_exit_2(street: Path, tmp_path: Path, capsys) -> None:
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = main(["eval", "--manifest", str(street), "--pair", "reference:night_stops", "--methods",
               "nn", "--out", str(tmp_path / "e"), "--ray", f"127.0.0.1:{port}"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not (tmp_path / "e").exists()
    assert len(err.splitlines()) == 1 and f"127.0.0.1:{port}" in err and "ray start" in err
    assert main(["map", "build", str(street.parent / "reference"), "-o", str(tmp_path / "x"),
                 "--ray", "not-an-address"]) == 2  # fmt: skip
    assert "HOST:PORT" in capsys.readouterr().err


# ---- against a local Ray ----------------------------------------------------------------------


def test_a_task_error_is_raised_as_itself(local_ray: Any) -> None:
    with RayExecutor(RayConfig()) as ex:
        image = np.zeros((8, 8), np.uint8)
        with pytest.raises(ConfigError, match="no_such_descriptor"):
            list(ex.map(describe_chunk, [((("no_such_descriptor", None),), [image])]))
    assert local_ray.is_initialized()  # a Ray this process already ran stays up


def test_ray_builds_and_adds_the_same_maps(local_ray: Any, street: Path, tmp_path: Path) -> None:
    ref, night = street.parent / "reference", street.parent / "night_stops"
    gt = street.parent / "gt" / "night_stops.csv"
    for methods in ("nn,ablem,tubing", "fmpr"):
        maps = {}
        for fleet in ([], ["--ray"]):
            out = tmp_path / f"{methods.replace(',', '_')}{len(fleet)}.tlmap"
            assert main(["map", "build", str(ref), "-o", str(out), "--methods", methods, "-q",
                         *fleet]) == 0  # fmt: skip
            assert main(["map", "add", str(out), str(night), "--gt", str(gt), "-q", *fleet]) == 0
            maps[bool(fleet)] = RouteMap.load(out)
        _same_maps(maps[False], maps[True])
        assert maps[True].n_experiences == 2
    # eval --map (two experiences) with --ray: the plain run's metrics
    metrics = []
    for fleet in ([], ["--ray"]):
        dest = tmp_path / f"eval{len(fleet)}"
        two = tmp_path / "nn_ablem_tubing0.tlmap"
        assert main(["eval", "--map", str(two), "--query", str(night), "--gt", str(gt),
                     "--methods", "nn", "--out", str(dest), "--no-plots", "-q",
                     *fleet]) == 0  # fmt: skip
        metrics.append(_without_timing(json.loads((dest / "metrics.json").read_text())))
    assert metrics[0] == metrics[1]
    # a chunk of 5 frames: many tasks, borders everywhere
    with RayExecutor(RayConfig(chunk=5)) as ex:
        descs = create_matcher("nn").descriptors
        plain = build_route_map(open_source(ref), descs)
        _same_maps(plain, build_route_map(open_source(ref), descs, executor=ex))


def test_ray_eval_gives_the_same_metrics(local_ray: Any, street: Path, tmp_path: Path) -> None:
    ds = load_manifest(street)
    methods = ["nn", "seqslam", "tubing", "fmpr"]
    for fleet in (False, True):
        reference, query = ds.open("reference"), ds.open("night_stops")
        gt = ds.ground_truth(ds.pair("reference", "night_stops"), reference, query)
        with RayExecutor(RayConfig()) if fleet else LocalExecutor() as ex:
            evaluate(
                reference, query, gt, methods, out_dir=tmp_path / "FT"[fleet], plots=False,
                init_starts=3, executor=ex if fleet else None,
            )  # fmt: skip
    plain, ray_run = (json.loads((tmp_path / f / "metrics.json").read_text()) for f in "FT")
    assert _without_timing(plain) == _without_timing(ray_run)
    assert plain["methods"]["fmpr"]["init"]["starts"]  # the initialization runs ran in the tasks
    for name in methods:
        a = (tmp_path / "F" / "matches" / f"{name}.csv").read_bytes()
        assert a == (tmp_path / "T" / "matches" / f"{name}.csv").read_bytes(), name
