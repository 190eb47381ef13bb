from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeloc.errors import ConfigError, DataError
from tubeloc.io.groundtruth import (
    GroundTruth,
    from_positions,
    no_match,
    read_ground_truth,
    read_matrix,
    read_pairs_csv,
    read_vprbench,
    synchronized,
)


def test_synchronized_and_tolerance() -> None:
    gt = synchronized(5, 4)
    assert gt.has_match.tolist() == [True, True, True, True, False]
    rep = np.array([0, 3, 2, -1, 3])
    assert gt.is_correct(rep, 0).tolist() == [True, False, True, False, False]
    assert gt.is_correct(rep, 2).tolist() == [True, True, True, False, False]
    near, dev = gt.nearest(rep)
    assert near.tolist() == [0, 1, 2, -1, -1]  # unanswered: no nearest
    assert dev[:3].tolist() == [0, 2, 0] and np.isinf(dev[3]) and np.isinf(dev[4])


def test_nearest_picks_closest_accepted() -> None:
    gt = GroundTruth.from_lists([[2, 10], [], [5]], 20)
    near, dev = gt.nearest(np.array([7, 3, 19]))
    assert near.tolist() == [10, -1, 5] and dev[0] == 3 and np.isinf(dev[1]) and dev[2] == 14
    cc = gt.candidates_correct(np.array([[9, 2], [1, -1], [6, -1]]), 1)
    assert cc.tolist() == [[True, True], [False, False], [True, False]]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.integers(0, 30), max_size=6), min_size=1, max_size=12), st.data())
def test_nearest_matches_brute_force(accepted, data) -> None:
    gt = GroundTruth.from_lists(accepted, 31)
    rep = np.array(
        data.draw(st.lists(st.integers(-1, 40), min_size=len(accepted), max_size=len(accepted)))
    )
    _, dev = gt.nearest(rep)
    for q, acc in enumerate(accepted):
        if not acc or rep[q] < 0:
            assert np.isinf(dev[q])
        else:
            assert dev[q] == min(abs(rep[q] - a) for a in acc)


def test_pairs_csv(tmp_path) -> None:
    f = tmp_path / "gt.csv"
    f.write_text("query,reference,tolerance\n0,3,1\n0,9\n1,\n2,-1\n")
    gt = read_pairs_csv(f, 3, 10)
    assert gt.accepted(0).tolist() == [2, 3, 4, 9]
    assert not gt.has_match[1] and not gt.has_match[2]
    f.write_text("0,12\n")
    with pytest.raises(DataError, match="reference 12 outside"):
        read_pairs_csv(f, 3, 10)
    f.write_text("5,1\n")
    with pytest.raises(DataError, match="query 5 outside"):
        read_pairs_csv(f, 3, 10)


def test_pairs_csv_with_names(tmp_path) -> None:
    f = tmp_path / "gt.csv"
    f.write_text("query_file,ref_file\nb.jpg,a.jpg\n")
    names = {"a.jpg": 0, "b.jpg": 1}
    assert read_pairs_csv(f, 2, 2, names, names).accepted(1).tolist() == [0]


def test_vprbench_json_and_npy(tmp_path) -> None:
    f = tmp_path / "ground_truth.json"
    f.write_text(json.dumps([[0, [0, 1]], [1, [1, 2]], [2, []]]))
    gt = read_vprbench(f, 3, 3)
    assert gt.accepted(1).tolist() == [1, 2] and not gt.has_match[2]
    f.write_text(json.dumps([{"query": 0, "refs": [0]}, {"query": 1, "refs": [5]}]))
    assert read_vprbench(f, 2, 3).accepted(1).size == 0  # out-of-range reference dropped
    with pytest.raises(DataError, match="has 2 queries but the query traversal has 3"):
        read_vprbench(f, 3, 3)
    npy = tmp_path / "gt.npy"
    arr = np.empty((2, 2), dtype=object)
    arr[0] = [0, np.array([1])]
    arr[1] = [1, np.array([0, 1])]
    np.save(npy, arr, allow_pickle=True)  # VPR-Bench's object-array .npy: a pickle
    with pytest.raises(DataError, match="never unpickles") as info:
        read_ground_truth(npy, 2, 2)
    # the message's one-liner converts a trusted file to JSON, which reads natively
    converted = tmp_path / "gt_converted.json"
    a = np.load(npy, allow_pickle=True)  # the user's own step, on a file they trust
    rows = [[int(q), np.atleast_1d(r).astype(int).tolist()] for q, r in a]
    converted.write_text(json.dumps(rows))
    assert "json.dumps" in str(info.value)
    assert read_ground_truth(converted, 2, 2).accepted(1).tolist() == [0, 1]
    numeric = tmp_path / "pairs.npy"
    np.save(numeric, np.array([[0, 1], [1, 0]]))  # a plain (query, reference) table
    assert read_vprbench(numeric, 2, 2).accepted(0).tolist() == [1]


def test_matrix_orientations(tmp_path) -> None:
    m = np.zeros((4, 3), bool)  # (n_ref, n_query), VPR_Tutorial layout
    m[1, 0] = m[3, 2] = True
    f = tmp_path / "GThard.npy"
    np.save(f, m)
    gt = read_matrix(f, 3, 4)
    assert gt.accepted(0).tolist() == [1] and gt.accepted(2).tolist() == [3]
    np.save(f, m.T)  # the other orientation is detected when only it fits
    assert read_matrix(f, 3, 4).accepted(2).tolist() == [3]
    with pytest.raises(DataError, match="4 x 3 but the traversals have 5 queries"):
        np.save(f, m)
        read_matrix(f, 5, 4)


def test_positions_radius() -> None:
    ref = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]])
    qry = np.array([[0.0, 9.0], [np.nan, np.nan], [0.0, 100.0]])
    gt = from_positions(ref, qry, 5.0, geographic=False)
    assert gt.accepted(0).tolist() == [1] and not gt.has_match[1] and not gt.has_match[2]
    geo = from_positions(
        np.array([[52.0, 13.0], [52.0001, 13.0]]), np.array([[52.00001, 13.0]]), 5.0
    )
    assert geo.accepted(0).tolist() == [0]  # 1.1 m vs 11 m away


def test_select_queries_and_sizes() -> None:
    gt = synchronized(4, 4)
    sel = gt.select_queries(np.array([0, 0, 2, 3]))
    assert sel.representative().tolist() == [0, 0, 2, 3]
    with pytest.raises(DataError, match="has 4 queries but the query traversal has 5"):
        gt.check_sizes(5, 4)
    assert no_match(3, 5).has_match.sum() == 0


def test_real_vprbench_files(data_root) -> None:
    gp = read_vprbench(
        data_root / "vpr/gardens_point/ground_truth/vprbench_tolerance_list.json", 200, 200
    )
    assert gp.accepted(100).tolist() == [98, 99, 100, 101, 102]
    cor = read_vprbench(data_root / "vpr/corridor/ground_truth.json", 111, 111)
    assert cor.has_match.all()
    loop = read_matrix(data_root / "vpr/rtabmap_loop/samples_GT.bmp", 84, 84)
    assert loop.has_match.sum() == 44


def test_formats_table_drives_the_reader(tmp_path, monkeypatch) -> None:
    """A new format is a reader and one FORMATS entry: found by kind and by extension."""
    from tubeloc.io.groundtruth import FORMATS, GroundTruthFormat

    def read_toy(path, n_query, n_reference, shift=0):
        lines = Path(path).read_text().split()
        return GroundTruth.from_lists(
            [[int(v) + shift] for v in lines] + [[]] * (n_query - len(lines)), n_reference, "toy"
        )

    monkeypatch.setitem(FORMATS, "toy", GroundTruthFormat("toy", read_toy, (".toy",), ("shift",)))
    f = tmp_path / "a.toy"
    f.write_text("2 0")
    gt = read_ground_truth(f, 3, 4, shift=1, orientation="query_ref")  # others' options ignored
    assert gt.accepted(0).tolist() == [3] and gt.accepted(1).tolist() == [1]
    assert not gt.has_match[2]
    assert read_ground_truth(f, 3, 4, kind="toy").accepted(0).tolist() == [2]
    with pytest.raises(ConfigError, match=r"\(valid: auto, csv, vprbench, matrix, toy\)"):
        read_ground_truth(f, 3, 4, kind="nope")
    assert no_match(2, 2).kind == "none"


def test_csv_names_only_reach_the_csv_reader(tmp_path) -> None:
    csv_file = tmp_path / "gt.csv"
    csv_file.write_text("query,reference\nq1.png,r0.png\n")
    names_q, names_r = {"q0.png": 0, "q1.png": 1}, {"r0.png": 0, "r1.png": 1}
    gt = read_ground_truth(csv_file, 2, 2, query_names=names_q, reference_names=names_r)
    assert gt.accepted(1).tolist() == [0]
    m = tmp_path / "gt.npy"
    np.save(m, np.eye(2, dtype=bool))
    assert read_ground_truth(m, 2, 2, query_names=names_q).accepted(1).tolist() == [1]
