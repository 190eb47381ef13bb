"""Descriptor rows read on demand (issue 14, large maps): the lazy path reads only the rows asked
for and gives the same bytes, the same saved file and the same answers as the eager one."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from tubeloc.io.frames import open_source
from tubeloc.match import MATCHERS, create_matcher
from tubeloc.match.base import match_all
from tubeloc.route import routemap as rm
from tubeloc.route import rows
from tubeloc.route.build import build_route_map
from tubeloc.route.builders import build_maps
from tubeloc.route.index import fingerprint
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap


def _route(data: np.ndarray, key: str = "lowres:x") -> RouteMap:
    n = len(data)
    frames = FrameTable(
        np.arange(n), [str(i) for i in range(n)], np.zeros(n), np.zeros(n), np.zeros(n),
        ["unknown"] * n,
    )  # fmt: skip
    route = RouteMap(frames)
    route.add_descriptors(DescriptorSet(key, "lowres", {}, "l1", data, frames.frame_index))
    return route


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of 1 000 bytes: rows of 48 bytes straddle chunk boundaries."""
    monkeypatch.setattr(rm, "CHUNK_BYTES", 1000)


def test_stored_rows_index_like_the_array(tmp_path, small_chunks) -> None:
    rng = np.random.default_rng(0)
    data = rng.integers(0, 256, (97, 48), dtype=np.uint8)
    path = _route(data).save(tmp_path / "m.tlmap")
    lazy = RouteMap.load(path, lazy=True).descriptors("lowres:x").data
    assert rows.is_lazy(lazy) and lazy.shape == data.shape and lazy.dtype == data.dtype
    assert len(lazy) == 97 and lazy.nbytes == data.nbytes and lazy.ndim == 2
    assert not rows.is_lazy(RouteMap.load(path).descriptors("lowres:x").data)  # small: eager
    idx = np.array([[5, 96], [20, 20]])
    keys = [0, -1, 50, slice(3, 40), slice(None, None, 7), slice(90, 200), [3, 1, 3, 95], idx,
            data[:, 0] > 128, (slice(2, 9), slice(4, 10)), np.zeros(0, np.int64)]  # fmt: skip
    for key in keys:
        assert np.array_equal(lazy[key], data[key]), key
    assert np.array_equal(np.asarray(lazy), data)
    assert np.array_equal(rows.materialize(lazy), data)
    with pytest.raises(IndexError):
        lazy[97]
    with pytest.raises(IndexError):
        lazy[np.array([0, 97])]
    assert np.array_equal(fingerprint(lazy), fingerprint(data))
    blocks = list(rows.blocks(lazy, 10))
    assert [lo for lo, _b in blocks] == list(range(0, 97, 10))
    assert np.array_equal(np.concatenate([b for _lo, b in blocks]), data)


def test_a_lazy_map_saves_the_same_file_and_reads_the_file_it_was_opened_from(
    tmp_path, small_chunks
) -> None:
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, (60, 48), dtype=np.uint8)
    path = _route(data).save(tmp_path / "m.tlmap")
    lazy = RouteMap.load(path, lazy=True)
    copy = lazy.save(tmp_path / "copy.tlmap")
    con = [sqlite3.connect(p) for p in (path, copy)]
    q = "SELECT name, chunk, dtype, shape, data FROM arrays ORDER BY name, chunk"
    assert con[0].execute(q).fetchall() == con[1].execute(q).fetchall()
    for c in con:
        c.close()
    # the map file is replaced (map add, --update-map): the open map keeps reading its own file
    _route(data[::-1].copy()).save(path, overwrite=True)
    assert np.array_equal(lazy.descriptors("lowres:x").data[10:20], data[10:20])
    assert np.array_equal(
        RouteMap.load(path, lazy=True).descriptors("lowres:x").data[10:20], data[::-1][10:20]
    )


def test_a_forked_reader_refuses_a_map_that_changed(tmp_path) -> None:
    data = np.arange(40 * 8, dtype=np.uint8).reshape(40, 8)
    path = _route(data).save(tmp_path / "m.tlmap")
    lazy = RouteMap.load(path, lazy=True).descriptors("lowres:x").data
    lazy.file.pid = -1  # as if this process were a fork of the one that opened it
    assert np.array_equal(lazy[3:5], data[3:5])  # same file: reopened
    _route(data + 1).save(path, overwrite=True)
    lazy.file.pid = -1
    with pytest.raises(rm.DataError, match="changed on disk"):
        lazy[0]


def test_row_spool_spills_and_builds_the_same_map(tmp_path, monkeypatch) -> None:
    rng = np.random.default_rng(2)
    data = rng.integers(0, 256, (50, 24), dtype=np.uint8)
    spool = rows.RowSpool(np.uint8, memory_bytes=100)
    spool.extend(data[:7])
    for r in data[7:]:
        spool.append(r)
    got = spool.result()
    assert rows.is_lazy(got) and len(spool) == 50
    assert np.array_equal(np.asarray(got), data)
    assert np.array_equal(got[[49, 0, 3]], data[[49, 0, 3]])
    small = rows.RowSpool(np.uint8)
    for r in data:
        small.append(r)
    assert isinstance(small.result(), np.ndarray)
    # build_route_map streams through the spool: the same file either way
    from tubeloc.synth import tiny_dataset

    ref = tiny_dataset(tmp_path / "street").parent / "reference"
    descs = create_matcher("seqslam").descriptors
    eager = build_route_map(open_source(ref), descs, build_config={"x": 1})
    monkeypatch.setattr(rows, "SPOOL_BYTES", 2000)
    spilled = build_route_map(open_source(ref), descs, build_config={"x": 1})
    key = descs[0].key
    assert rows.is_lazy(spilled.descriptors(key).data)
    assert np.array_equal(np.asarray(spilled.descriptors(key).data), eager.descriptors(key).data)
    a = RouteMap.load(eager.save(tmp_path / "a.tlmap")).descriptors(key).data
    b = RouteMap.load(spilled.save(tmp_path / "b.tlmap")).descriptors(key).data
    assert np.array_equal(a, b)


def test_column_mean_is_bit_identical(tmp_path, small_chunks, monkeypatch) -> None:
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, (70, 48), dtype=np.uint8)
    lazy = RouteMap.load(_route(data).save(tmp_path / "m.tlmap"), lazy=True)
    src = lazy.descriptors("lowres:x").data
    f = lambda b: b.astype(np.float32)  # noqa: E731
    monkeypatch.setattr(rows, "BLOCK_ROWS", 9)  # several blocks
    got = rows.column_mean(src, f)
    assert np.array_equal(got, f(data).mean(axis=0))


def test_nearby_reads_come_from_the_block_cache(tmp_path, monkeypatch) -> None:
    """Reads within a few neighbouring blocks (a tracking matcher's windows) are served from
    the cache, the same rows as the array, copies the caller may write; scattered reads and
    full passes read directly; the cache keeps to its budget; a mapped source applies its
    function once per cached block."""
    monkeypatch.setattr(rows, "CACHE_BLOCK_BYTES", 480)  # 10 rows of 48 bytes
    monkeypatch.setattr(rows, "CACHE_BYTES", 1440)  # 3 blocks
    rng = np.random.default_rng(6)
    data = rng.integers(0, 256, (500, 48), dtype=np.uint8)
    lazy = RouteMap.load(_route(data).save(tmp_path / "m.tlmap"), lazy=True)
    src = lazy.descriptors("lowres:x").data
    reads: list[tuple[int, int]] = []
    runs = src._runs

    def counted(starts, stops):
        reads.extend(zip(starts.tolist(), stops.tolist(), strict=True))
        return runs(starts, stops)

    monkeypatch.setattr(src, "_runs", counted)
    assert np.array_equal(src[np.arange(12, 25)], data[12:25])
    assert reads == [(10, 20), (20, 30)]
    got = src[13:24]
    assert np.array_equal(got, data[13:24]) and reads == [(10, 20), (20, 30)]
    got[:] = 0  # a copy: the cached block is untouched
    assert np.array_equal(src[[24, 12, 12, 19]], data[[24, 12, 12, 19]])
    assert np.array_equal(src[15], data[15]) and len(reads) == 2
    assert np.array_equal(src[[0, 200, 400]], data[[0, 200, 400]])  # scattered: direct
    assert reads[2:] == [(0, 1), (200, 201), (400, 401)] and len(src._cache) == 2
    for lo in (300, 310, 320, 330):
        assert np.array_equal(src[lo : lo + 5], data[lo : lo + 5])
    assert len(src._cache) == 3 and src._cached_bytes <= rows.CACHE_BYTES
    before = len(reads)
    assert np.array_equal(np.concatenate([b for _lo, b in rows.blocks(src, 100)]), data)
    assert reads[before:] == [(lo, lo + 100) for lo in range(0, 500, 100)]
    assert sorted(src._cache) == [31, 32, 33]  # a full pass does not touch the cache
    calls: list[int] = []

    def fn(b: np.ndarray) -> np.ndarray:
        calls.append(len(b))
        return b.astype(np.float32) * 2

    mapped = rows.MappedRows(src, fn, 48, np.float32)  # 2 rows of 192 bytes per block
    assert np.array_equal(mapped[np.arange(40, 44)], fn(data[40:44]))
    assert np.array_equal(mapped[41:43], fn(data[41:43]))
    assert calls == [2, 2, 4, 2]  # blocks 20 and 21 once each (and the two expected values)
    assert len(src._cache) == 3 and sorted(src._cache) == [31, 32, 33]  # not cached twice


def test_frames_table_and_long_mapped_reads_go_in_batches(tmp_path, monkeypatch) -> None:
    """The frames table is read a batch at a time and a long read of a mapped source applies
    its function in blocks: the same table and rows as in one go."""
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, (23, 48), dtype=np.uint8)
    route = _route(data)
    route.frames.lat[5] = 48.5
    path = route.save(tmp_path / "m.tlmap")
    whole = RouteMap.load(path).frames
    monkeypatch.setattr(rm, "_FRAME_BATCH", 4)
    got = RouteMap.load(path).frames
    for col in ("frame_index", "name", "timestamp", "lat", "lon", "motion"):
        assert np.array_equal(np.asarray(getattr(got, col)), np.asarray(getattr(whole, col)),
                              equal_nan=col in ("timestamp", "lat", "lon")), col  # fmt: skip
    monkeypatch.setattr(rows, "BLOCK_ROWS", 5)
    src = RouteMap.load(path, lazy=True).descriptors("lowres:x").data
    sizes: list[int] = []

    def fn(b: np.ndarray) -> np.ndarray:
        sizes.append(len(b))
        return b[:, ::2].astype(np.float32)

    mapped = rows.MappedRows(src, fn, 24, np.float32)
    assert np.array_equal(rows.materialize(mapped), fn(data))
    assert max(sizes[:-1]) == 5


@pytest.fixture(scope="module")
def street_maps(tmp_path_factory):
    """Every builder's map of the tiny street, saved; and its night query frames."""
    from tubeloc.synth import tiny_dataset

    root = tiny_dataset(tmp_path_factory.mktemp("street")).parent
    matchers = {n: create_matcher(n) for n in MATCHERS.names()}
    built = build_maps(open_source(root / "reference"), matchers)
    out = tmp_path_factory.mktemp("maps")
    paths = {n: built[n].save(out / f"{n}.tlmap", overwrite=True) for n in matchers}
    frames = [f.image for f in open_source(root / "night_stops")][:48]
    return paths, frames


_SETTINGS = {
    "fmpr": [{}, {"start_index": None, "index": "flat"}, {"start_index": None, "index": "off"}],
    "tubing": [{}, {"index": "flat"}],
    "nn": [{}, {"index": "flat"}],
}


@pytest.mark.parametrize("name", sorted(MATCHERS.names()))
def test_every_matcher_answers_the_same_on_the_lazy_map(street_maps, name, monkeypatch) -> None:
    """Rows read on demand give the same answers, scores and candidates as the loaded arrays,
    for every matcher and index: bit for bit in one block (every map below ``BLOCK_ROWS``); in
    blocks of 7 rows (chunks straddled) the same answers, and tubing's full-search scores to
    float32 rounding (BLAS sums a product of 7 rows in another order than one of the map)."""
    if any(s.get("index") == "flat" for s in _SETTINGS.get(name, [])):
        pytest.importorskip("faiss", reason="faiss-cpu is the 'maps' extra")
    paths, frames = street_maps
    eager, lazy = RouteMap.load(paths[name], lazy=False), RouteMap.load(paths[name], lazy=True)
    assert all(rows.is_lazy(d.data) for d in lazy.descriptor_sets.values())
    for block in (None, 7):
        if block:
            monkeypatch.setattr(rows, "BLOCK_ROWS", block)
        for settings in _SETTINGS.get(name, [{}]):
            a = match_all(create_matcher(name, {name: settings}), eager, frames)
            b = match_all(create_matcher(name, {name: settings}), lazy, frames)
            assert [m.ref_index for m in a] == [m.ref_index for m in b], (block, settings)
            assert [m.state for m in a] == [m.state for m in b], (block, settings)
            sa, sb = [m.score for m in a], [m.score for m in b]
            if block and name == "tubing":
                assert np.allclose(sa, sb, rtol=1e-6, atol=0, equal_nan=True)
            else:
                assert np.array_equal(sa, sb, equal_nan=True), (block, settings)
            for x, y in zip(a, b, strict=True):
                assert (x.candidates is None) == (y.candidates is None)
                if x.candidates is not None:
                    assert np.array_equal(x.candidates, y.candidates)


def test_tubing_index_is_fingerprinted_by_the_stored_rows(street_maps, caplog) -> None:
    """Tubing's index is fingerprinted by the stored descriptors and its centring mean (not by
    its float32 embedding, which a large map never holds whole): an index stored by an eager
    build is used as it is when the map is opened with its rows on demand."""
    pytest.importorskip("faiss", reason="faiss-cpu is the 'maps' extra")
    import logging

    paths, _frames = street_maps
    settings = {"tubing": {"index": "flat"}}
    eager = RouteMap.load(paths["tubing"], lazy=False)
    create_matcher("tubing", settings).reset(eager)
    stored = eager.save(paths["tubing"].with_name("tubing_indexed.tlmap"), overwrite=True)
    lazy = RouteMap.load(stored, lazy=True)
    with caplog.at_level(logging.INFO, logger="tubeloc.route.index"):
        m = create_matcher("tubing", settings)
        m.reset(lazy)
    assert not [r for r in caplog.records if "does not match" in r.getMessage()]
    names = [n for n in lazy.arrays if n.endswith("/fingerprint") and "tubing" in n]
    assert names and np.array_equal(lazy.arrays[names[0]], eager.arrays[names[0]])
    # another centring mean is another fingerprint: that index is not reused
    from tubeloc.match.tubing import _embedding_salt

    data = eager.descriptors(m.descriptor.key).data
    assert not np.array_equal(
        fingerprint(data, _embedding_salt("l1", np.zeros(data.shape[1], np.float32))),
        eager.arrays[names[0]],
    )


def test_index_trains_in_blocks_on_large_training_sets(tmp_path, monkeypatch) -> None:
    """Above _TRAIN_ONE_CALL training rows the proxy is transformed in blocks: the same index
    from the loaded array and from rows read on demand, and it still finds the rows."""
    pytest.importorskip("faiss", reason="faiss-cpu is the 'maps' extra")
    from tubeloc.route import index as ix

    monkeypatch.setattr(ix, "_TRAIN_ONE_CALL", 100)
    monkeypatch.setattr(ix, "_ADD_ROWS", 300)
    rng = np.random.default_rng(5)
    data = np.cumsum(rng.integers(-3, 4, (2000, 32)), axis=0).clip(0, 255).astype(np.uint8)
    lazy = RouteMap.load(_route(data).save(tmp_path / "m.tlmap"), lazy=True)
    cfg = ix.IndexConfig("ivfpq", reduce=16, shortlist=8)
    a = ix.CandidateIndex.build(data, "l1", cfg)
    b = ix.CandidateIndex.build(lazy.descriptors("lowres:x").data, "l1", cfg)
    import faiss

    assert bytes(faiss.serialize_index(a.index)) == bytes(faiss.serialize_index(b.index))
    hits = a.search(data[::100])
    assert np.mean([r in h for r, h in zip(range(0, 2000, 100), hits, strict=True)]) >= 0.9


def test_a_map_read_on_demand_fingerprints_from_its_stored_crc(tmp_path, small_chunks) -> None:
    """The rows' CRC-32 is written with them; a lazy map's fingerprint reads no row, equals the
    loaded map's, and a map without it (written before) still fingerprints by reading."""
    import contextlib
    import shutil

    from tubeloc.errors import DataError

    rng = np.random.default_rng(5)
    data = rng.integers(0, 256, (97, 48), np.uint8)
    path = _route(data).save(tmp_path / "m.tlmap")
    before, bad = tmp_path / "before.tlmap", tmp_path / "bad.tlmap"
    shutil.copy(path, before)
    shutil.copy(path, bad)
    eager = RouteMap.load(path, lazy=False).descriptors("lowres:x").data
    lazy = RouteMap.load(path, lazy=True).descriptors("lowres:x").data
    assert rows.is_lazy(lazy) and lazy.crc32 is not None
    calls: list[int] = []
    real = lazy.read_bytes
    lazy.read_bytes = lambda lo, hi: calls.append(hi - lo) or real(lo, hi)
    assert np.array_equal(fingerprint(lazy), fingerprint(eager)) and not calls
    assert np.array_equal(fingerprint(lazy, b"salt"), fingerprint(eager, b"salt"))
    with contextlib.closing(sqlite3.connect(before)) as conn:  # a map from before the CRC
        conn.execute("DELETE FROM arrays WHERE name LIKE '%/crc32'")
        conn.commit()
    old = RouteMap.load(before, lazy=True).descriptors("lowres:x").data
    assert old.crc32 is None and np.array_equal(fingerprint(old), fingerprint(eager))
    with contextlib.closing(sqlite3.connect(bad)) as conn:  # a CRC that is not one int64
        conn.execute(
            "UPDATE arrays SET dtype = '<i4', shape = '[2]', data = ? WHERE name LIKE '%/crc32'",
            (np.zeros(2, np.int32).tobytes(),),
        )
        conn.commit()
    with pytest.raises(DataError, match="crc32"):
        RouteMap.load(bad, lazy=True)
