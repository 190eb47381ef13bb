"""The faiss candidate index of the global searches (issue 14): the proxies, exact re-ranking,
auto = linear search below the threshold, storage in the map with a fingerprint."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("faiss", reason="faiss-cpu is the 'maps' extra")

from tubeloc.match import create_matcher
from tubeloc.route.index import (
    CandidateIndex,
    IndexConfig,
    fingerprint,
    index_for,
    proxy,
)
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap


def _walk(n: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    steps = rng.normal(0, 6, (n, dim))
    x = 128 + np.cumsum(steps, axis=0) * 0.3
    return np.clip(x, 0, 255).astype(np.uint8)


def _route(data: np.ndarray, key: str) -> RouteMap:
    n = len(data)
    frames = FrameTable(
        np.arange(n), [str(i) for i in range(n)], np.zeros(n), np.zeros(n), np.zeros(n),
        ["unknown"] * n,
    )  # fmt: skip
    route = RouteMap(frames)
    route.add_descriptors(DescriptorSet(key, "lowres", {}, "l1", data, frames.frame_index))
    return route


def test_proxies() -> None:
    rng = np.random.default_rng(0)
    bits = rng.integers(0, 256, (5, 4), dtype=np.uint8)
    p = proxy(bits, "hamming")
    ham = np.unpackbits(bits[0] ^ bits[1]).sum()
    assert ((p[0] - p[1]) ** 2).sum() == ham
    c = proxy(rng.random((3, 7)).astype(np.float32), "cosine")
    assert np.allclose(np.linalg.norm(c, axis=1), 1.0)


def test_auto_is_the_linear_search_below_the_threshold() -> None:
    assert IndexConfig().resolved(99_999) == "off" and IndexConfig().resolved(100_000) == "ivfpq"
    nn = create_matcher("nn")
    route = _route(_walk(50, 16, np.random.default_rng(1)), nn.descriptor.key)
    nn.reset(route)
    assert nn._index is None and not any(k.startswith("index/") for k in route.arrays)


@pytest.mark.parametrize("kind", ["flat", "hnsw", "ivfpq"])
def test_index_answers_equal_the_linear_search(kind) -> None:
    """A shortlist as long as the map makes every kind exact: same answers, scores, candidates."""
    rng = np.random.default_rng(2)
    lin = create_matcher("nn")
    data = _walk(400, 3072, rng)
    route = _route(data, lin.descriptor.key)
    queries = [np.clip(data[i].astype(int) + rng.integers(-9, 9, 3072), 0, 255).astype(np.uint8)
               for i in range(0, 400, 7)]  # fmt: skip
    idx = create_matcher("nn", {"nn": {"index": kind, "index_shortlist": 400}})
    a = [lin.step_described(q) for q in (lin.reset(route) or queries)]
    b = [idx.step_described(q) for q in (idx.reset(route) or queries)]
    assert idx._index is not None and idx._index.kind == kind
    assert [m.ref_index for m in a] == [m.ref_index for m in b]
    assert np.allclose([m.score for m in a], [m.score for m in b])
    assert all(np.array_equal(x.candidates, y.candidates) for x, y in zip(a, b, strict=True))
    # a short list still finds the true nearest on a smooth route
    short = create_matcher("nn", {"nn": {"index": kind, "index_shortlist": 32}})
    short.reset(route)
    c = [short.step_described(q) for q in queries]
    hits = np.mean([x.ref_index == y.ref_index for x, y in zip(a, c, strict=True)])
    assert hits >= 0.9, hits


def test_index_is_stored_with_the_map_and_checked(tmp_path) -> None:
    rng = np.random.default_rng(3)
    nn = create_matcher("nn", {"nn": {"index": "hnsw"}})
    data = _walk(300, 128, rng)
    route = _route(data, nn.descriptor.key)
    nn.reset(route)
    stored = [k for k in route.arrays if k.startswith("index/")]
    assert sorted(stored) == [
        f"index/{nn.descriptor.key}/hnsw/{n}"
        for n in ("faiss", "fingerprint", "mean", "projection")
    ]
    back = RouteMap.load(route.save(tmp_path / "m.tlmap"))
    cfg = IndexConfig("hnsw")
    loaded = index_for(back, nn.descriptor.key, "l1", cfg)
    assert loaded is not None
    q = data[10:13].astype(np.float32)
    assert np.array_equal(loaded.search(q), nn._index.search(q))
    # descriptors changed behind the index's back: it is not used, a new one is built
    changed = back.descriptors(nn.descriptor.key).data.copy()
    changed[0] ^= 1
    fresh = _route(changed, nn.descriptor.key)
    fresh.arrays.update(back.arrays)
    assert not np.array_equal(
        fingerprint(fresh.descriptors(nn.descriptor.key).data),
        back.arrays[f"index/{nn.descriptor.key}/hnsw/fingerprint"],
    )
    rebuilt = index_for(fresh, nn.descriptor.key, "l1", cfg)
    assert rebuilt is not None and rebuilt is not loaded
    assert np.array_equal(
        fresh.arrays[f"index/{nn.descriptor.key}/hnsw/fingerprint"],
        fingerprint(fresh.descriptors(nn.descriptor.key).data),
    )


def test_build_refuses_the_linear_kind() -> None:
    with pytest.raises(ValueError, match="linear"):
        CandidateIndex.build(np.zeros((3, 4), np.uint8), "l1", IndexConfig("off"))


def test_tubing_with_a_full_shortlist_answers_as_the_full_search() -> None:
    """tubing's first query through the index (shortlist = the whole map) = its full search."""
    rng = np.random.default_rng(5)
    lin = create_matcher("tubing")
    data = _walk(300, 256, rng)
    route = _route(data, lin.descriptor.key)
    journey = np.r_[np.arange(40, 120), np.arange(200, 260)]  # a jump: re-initialization
    queries = [np.clip(data[i].astype(int) + rng.integers(-4, 5, 256), 0, 255).astype(np.uint8)
               for i in journey]  # fmt: skip
    idx = create_matcher("tubing", {"tubing": {"index": "flat", "index_shortlist": 300}})
    lin.reset(route)
    idx.reset(route)
    assert idx._index is not None and lin._index is None
    a = [lin.step_described(q) for q in queries]
    b = [idx.step_described(q) for q in queries]
    assert [m.ref_index for m in a] == [m.ref_index for m in b]
    assert [m.state for m in a] == [m.state for m in b]
    assert np.allclose([m.score for m in a], [m.score for m in b], atol=1e-5)
    assert np.mean([abs(m.ref_index - f) <= 2 for m, f in zip(a, journey, strict=True)]) > 0.75


def test_fmpr_sequence_search_through_the_index(tmp_path) -> None:
    """FMPR's lost-track / unknown-start sequence search on windows around the index's
    shortlist: a shortlist covering the map gives the whole-map search's answers."""
    from tubeloc.io.frames import open_source
    from tubeloc.match import match_all
    from tubeloc.route.builders import build_maps
    from tubeloc.synth import tiny_dataset

    street = tiny_dataset(tmp_path / "street").parent
    ov_off = {"fmpr": {"index": "off", "start_index": None}}
    ov_idx = {"fmpr": {"index": "flat", "index_shortlist": 4096, "start_index": None}}
    plain = create_matcher("fmpr", ov_off)
    route = build_maps(open_source(street / "reference"), {"fmpr": plain})["fmpr"]
    frames = [f.image for f in open_source(street / "night_stops")]
    a = match_all(plain, route, frames)
    indexed = create_matcher("fmpr", ov_idx)
    b = match_all(indexed, route, frames)
    assert indexed._index is not None and indexed._index.kind == "flat"
    assert [m.ref_index for m in a] == [m.ref_index for m in b]
    assert [m.state for m in a] == [m.state for m in b]
    assert any(m.state != "tracking" for m in a)  # the sequence search ran (unknown start)
    # a short list still finds the start
    short = create_matcher(
        "fmpr", {"fmpr": {"index": "flat", "index_shortlist": 4, "start_index": None}}
    )
    c = match_all(short, route, frames)
    agree = np.mean([abs(x.ref_index - y.ref_index) <= 2 for x, y in zip(a, c, strict=True)])
    assert agree > 0.9, agree


def test_auto_uses_the_index_earlier_on_rows_read_on_demand(tmp_path) -> None:
    """A map read on demand pays a file read per linear pass: auto switches at the lower
    on-demand threshold there, and never later than on a loaded map."""
    cfg = IndexConfig()
    assert cfg.resolved(9_999, True) == "off" and cfg.resolved(10_000, True) == "ivfpq"
    assert cfg.resolved(10_000) == "off"
    assert IndexConfig(threshold=500).resolved(600, True) == "ivfpq"  # min of the two
    assert IndexConfig(kind="off").resolved(10**6, True) == "off"
    nn = create_matcher("nn", {"nn": {"index_threshold_on_demand": 200}})
    data = _walk(300, 3072, np.random.default_rng(3))
    path = _route(data, nn.descriptor.key).save(tmp_path / "m.tlmap")
    nn.reset(RouteMap.load(path))  # loaded: 300 < 100 000, the linear search
    assert nn._index is None
    nn.reset(RouteMap.load(path, lazy=True))
    assert nn._index is not None and nn._index.kind == "ivfpq"
