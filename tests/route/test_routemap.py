from __future__ import annotations

import sqlite3

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeloc.errors import ConfigError, DataError, OutputExistsError
from tubeloc.route import routemap as rm
from tubeloc.route.routemap import DescriptorSet, FrameTable, KeyFrame, RouteMap


def _map(n=6, dim=5, rng=None):
    rng = rng or np.random.default_rng(0)
    frames = FrameTable(
        np.arange(n) * 2,
        [f"f{i}.png" for i in range(n)],
        np.arange(n) * 0.1,
        np.full(n, np.nan),
        np.linspace(1, 2, n),
        ["normal"] * (n - 1) + ["stop"],
    )
    route = RouteMap(frames, meta={"build_config": {"a": 1}})
    data = rng.integers(0, 255, (n - 1, dim)).astype(np.uint8)
    route.add_descriptors(
        DescriptorSet("lowres:abc", "lowres", {"size": [4, 2]}, "l1", data, frames.frame_index[:-1])
    )
    route.add_descriptors(
        DescriptorSet(
            "hog:def",
            "hog",
            {},
            "cosine",
            rng.random((n, 3)).astype(np.float32),
            frames.frame_index,
        )
    )
    route.keyframes.append(KeyFrame(0, 4, 2, {"theta": 0.5}))
    route.arrays["keyframe/0/patches"] = rng.random((2, 169, 144)).astype(np.float32)
    return route


def test_round_trip(tmp_path) -> None:
    route = _map()
    path = route.save(tmp_path / "r.tlmap")
    back = RouteMap.load(path)
    assert back.frames.frame_index.tolist() == route.frames.frame_index.tolist()
    assert back.frames.name == route.frames.name and back.frames.motion == route.frames.motion
    assert np.isnan(back.frames.lat).all() and np.allclose(back.frames.lon, route.frames.lon)
    for key, d in route.descriptor_sets.items():
        b = back.descriptors(key)
        assert b.data.dtype == d.data.dtype and np.array_equal(b.data, d.data)
        assert np.array_equal(b.frame_index, d.frame_index) and b.config == d.config
    assert back.keyframes == route.keyframes
    assert np.array_equal(back.arrays["keyframe/0/patches"], route.arrays["keyframe/0/patches"])
    assert back.meta["schema_version"] == rm.SCHEMA_VERSION and back.meta["build_config"] == {
        "a": 1
    }
    info = back.summary()
    assert info["n_frames"] == 6 and info["motion"] == {"normal": 5, "stop": 1}


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n=st.integers(1, 40),
    dim=st.integers(1, 17),
    dtype=st.sampled_from([np.uint8, np.float32, np.int64, np.float64]),
)
def test_round_trip_property(tmp_path, n, dim, dtype) -> None:
    rng = np.random.default_rng(n * 31 + dim)
    frames = FrameTable(
        np.arange(n),
        [str(i) for i in range(n)],
        np.zeros(n),
        np.zeros(n),
        np.zeros(n),
        ["unknown"] * n,
    )
    data = (rng.random((n, dim)) * 100).astype(dtype)
    route = RouteMap(frames)
    route.add_descriptors(DescriptorSet("x:1", "x", {}, "l1", data, np.arange(n)))
    path = route.save(tmp_path / "p.tlmap", overwrite=True)
    assert np.array_equal(RouteMap.load(path).descriptors("x:1").data, data)


def test_chunked_arrays(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(rm, "CHUNK_BYTES", 7)  # force many chunks
    route = _map(n=20, dim=9)
    back = RouteMap.load(route.save(tmp_path / "c.tlmap"))
    assert np.array_equal(back.descriptors("lowres:abc").data, route.descriptors("lowres:abc").data)


def test_missing_descriptor_errors() -> None:
    route = _map()
    with pytest.raises(ConfigError, match=r"no 'ldb' descriptors .*has: hog, lowres"):
        route.descriptors("ldb:123")
    with pytest.raises(ConfigError, match="'lowres' built with other settings"):
        route.descriptors("lowres:zzz")


def test_no_overwrite_and_bad_files(tmp_path) -> None:
    path = _map().save(tmp_path / "r.tlmap")
    with pytest.raises(OutputExistsError):
        _map().save(path)
    with pytest.raises(DataError, match="not found"):
        RouteMap.load(tmp_path / "missing.tlmap")
    junk = tmp_path / "junk.tlmap"
    junk.write_bytes(b"hello world, not sqlite" * 100)
    with pytest.raises(DataError, match="not a tubeloc route map"):
        RouteMap.load(junk)


def test_other_schema_version_refused(tmp_path) -> None:
    path = _map().save(tmp_path / "r.tlmap")
    conn = sqlite3.connect(path)
    with conn:
        conn.execute("UPDATE meta SET value = '999' WHERE key = 'schema_version'")
    conn.close()
    with pytest.raises(DataError, match="schema version 999 is not supported"):
        RouteMap.load(path)


def test_crash_mid_write_leaves_nothing(tmp_path, monkeypatch) -> None:
    route = _map()
    target = tmp_path / "r.tlmap"

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(rm, "_write_array", boom)
    with pytest.raises(RuntimeError):
        route.save(target)
    assert list(tmp_path.iterdir()) == []
    # An existing map survives a failed overwrite untouched.
    monkeypatch.undo()
    route.save(target)
    before = target.read_bytes()
    monkeypatch.setattr(rm, "_write_array", boom)
    with pytest.raises(RuntimeError):
        _map(n=3).save(target, overwrite=True)
    assert target.read_bytes() == before
