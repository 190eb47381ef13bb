"""Route maps from elsewhere (issue 12 items 2, 3 and 9): opened read-only, views and triggers
refused, reads bounded, and every inconsistent table a one-line DataError naming the file and the
field — never another exception, never a map that loads with a cut frames table."""

from __future__ import annotations

import os
import shutil
import sqlite3

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeloc.errors import DataError
from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    n = 12
    frames = FrameTable(
        np.arange(n), [f"{i}.png" for i in range(n)], np.zeros(n), np.zeros(n), np.zeros(n),
        ["normal"] * n,
    )  # fmt: skip
    route = RouteMap(frames, meta={"source": "x"})
    route.add_descriptors(
        DescriptorSet("lowres:k", "lowres", {}, "l1", np.ones((n, 8), np.uint8), frames.frame_index)
    )
    sub = RouteMap(frames, {"lowres:k": route.descriptor_sets["lowres:k"]})
    route.add_experience(sub, np.arange(n), "night")
    return route.save(tmp_path_factory.mktemp("good") / "good.tlmap")


def _edit(src, tmp_path, *sql):
    path = tmp_path / "bad.tlmap"
    shutil.copy(src, path)
    con = sqlite3.connect(path)
    with con:
        for q in sql:
            con.execute(q)
    con.close()
    return path


CASES = {
    "view": (["CREATE VIEW v AS SELECT * FROM meta"], "view 'v'"),
    "trigger": (
        ["CREATE TRIGGER t AFTER INSERT ON meta BEGIN DELETE FROM frames; END"],
        "trigger 't'",
    ),
    "garbage array dtype": (
        ["UPDATE arrays SET dtype = 'zz9' WHERE name = 'descriptors/lowres:k'"],
        "'descriptors/lowres:k' has an unknown dtype",
    ),
    "object array dtype": (
        ["UPDATE arrays SET dtype = '|O' WHERE name = 'descriptors/lowres:k'"],
        "non-numeric dtype",
    ),
    "garbage set dtype": (
        ["UPDATE descriptor_sets SET dtype = 'garbage' WHERE experience = 0"],
        "descriptor_sets.dtype/n/dim of 'lowres:k'",
    ),
    "descriptor array missing": (
        ["DELETE FROM arrays WHERE name = 'descriptors/lowres:k'"],
        "array 'descriptors/lowres:k' is missing",
    ),
    "frames emptied": (["DELETE FROM frames"], "frames table is empty"),
    "frames cut": (["DELETE FROM frames WHERE experience = 0 AND row >= 6"], "cut"),
    "experience frames cut": (["DELETE FROM frames WHERE experience = 1 AND row >= 6"], "cut"),
    "huge declared shape": (
        ["UPDATE arrays SET shape = '[1099511627776, 8]' WHERE name = 'descriptors/lowres:k'"],
        "declares 8796093022208 bytes",
    ),
    "short blob": (
        ["UPDATE arrays SET data = x'0102' WHERE name = 'descriptors/lowres:k'"],
        "stores 2 bytes",
    ),
    "text blob": (
        ["UPDATE arrays SET data = 'abc' WHERE name = 'descriptors/lowres:k'"],
        "inconsistent chunks",
    ),
    "bad meta json": (["UPDATE meta SET value = '{oops' WHERE key = 'source'"], "meta 'source'"),
    "bad shape json": (
        ["UPDATE arrays SET shape = '\"x\"' WHERE name = 'descriptors/lowres:k'"],
        "not a list of sizes",
    ),
    "bad config json": (
        ["UPDATE descriptor_sets SET config = '[' WHERE experience = 0"],
        "descriptor_sets.config of 'lowres:k'",
    ),
    "missing place": (["DELETE FROM arrays WHERE name = 'experience/1/place'"], "'place'"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_map_is_one_line_data_error(good, tmp_path, case) -> None:
    sql, needle = CASES[case]
    path = _edit(good, tmp_path, *sql)
    with pytest.raises(DataError) as info:
        RouteMap.load(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and needle in msg, msg


def test_open_is_read_only(good, tmp_path) -> None:
    path = tmp_path / "m.tlmap"
    shutil.copy(good, path)
    before = path.read_bytes()
    assert RouteMap.load(path).n_experiences == 2
    assert path.read_bytes() == before
    assert not any(p.name.startswith("m.tlmap-") for p in tmp_path.iterdir())  # no journal


TABLE_CELLS = [
    ("frames", "frame_index"), ("frames", "motion"), ("frames", "name"), ("frames", "row"),
    ("descriptor_sets", "n"), ("descriptor_sets", "dim"), ("descriptor_sets", "metric"),
    ("descriptor_sets", "array"), ("descriptor_sets", "key"), ("arrays", "chunk"),
    ("arrays", "shape"), ("arrays", "dtype"), ("arrays", "data"), ("arrays", "name"),
    ("experiences", "id"), ("experiences", "meta"), ("experiences", "info"), ("meta", "value"),
]  # fmt: skip

VALUES = st.one_of(
    st.none(), st.integers(-(2**40), 2**40), st.floats(allow_nan=True), st.text(max_size=12),
    st.binary(max_size=12), st.sampled_from(["[]", "[-1]", "{}", "null", "<u1", "[3, 8]"]),
)  # fmt: skip


@settings(
    max_examples=int(os.environ.get("TUBELOC_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(cell=st.sampled_from(TABLE_CELLS), value=VALUES, which=st.integers(0, 5))
def test_any_corrupted_cell_loads_or_is_a_data_error(good, tmp_path, cell, value, which) -> None:
    table, column = cell
    path = tmp_path / "fuzz.tlmap"
    shutil.copy(good, path)
    con = sqlite3.connect(path)
    try:
        with con:
            rowids = [r[0] for r in con.execute(f"SELECT rowid FROM {table}")]
            con.execute(
                f"UPDATE {table} SET {column} = ? WHERE rowid = ?",
                (value, rowids[which % len(rowids)]),
            )
    except sqlite3.Error:
        return  # a constraint refused the edit: nothing to load
    finally:
        con.close()
    try:
        route = RouteMap.load(path)
    except DataError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    assert route.n_frames == 12


def test_undecodable_schema_is_a_data_error(good, tmp_path) -> None:
    """SQLite's message about a corrupt schema can hold the schema's own bytes (not UTF-8)."""
    data = bytearray(good.read_bytes())
    at = data.find(b"sqlite_autoindex_frames_1")
    assert at > 0
    data[at + len("sqlite_autoindex_f")] = 0xF2  # "f\xf2ames": invalid UTF-8 in the schema
    path = tmp_path / "schema.tlmap"
    path.write_bytes(bytes(data))
    with pytest.raises(DataError) as info:
        RouteMap.load(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
