from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.errors import ConfigError, DataError
from tubeloc.io.dataset import load_manifest


def _traversal(path, n):
    path.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(path / f"f{i:03d}.png"), np.full((8, 8), i, np.uint8))


def test_manifest_paths_gt_and_errors(tmp_path, monkeypatch) -> None:
    _traversal(tmp_path / "data" / "a", 5)
    _traversal(tmp_path / "data" / "b", 5)
    (tmp_path / "data" / "gt.csv").write_text("query,reference\n0,1\n")
    m = tmp_path / "m" / "set.toml"
    m.parent.mkdir()
    m.write_text(
        'name = "t"\nroot = "../data"\nroot_env = "T_ROOT"\n'
        '[traversals.a]\npath = "a"\n[traversals.b]\npath = "b"\n'
        '[[pairs]]\nreference = "a"\nquery = "b"\n'
        '[[pairs]]\nreference = "b"\nquery = "a"\ngt = "gt.csv"\n'
    )
    ds = load_manifest(m)
    assert ds.root == tmp_path / "data"
    a, b = ds.open("a"), ds.open("b")
    assert ds.ground_truth(ds.pair("a", "b"), a, b).kind == "synchronized"
    gt = ds.ground_truth(ds.pair("b", "a"), b, a)
    assert gt.accepted(0).tolist() == [1] and not gt.has_match[1]
    with pytest.raises(ConfigError, match="declares no pair a:a"):
        ds.pair("a", "a")
    with pytest.raises(ConfigError, match="no traversal 'c'"):
        ds.open("c")
    monkeypatch.setenv("T_ROOT", str(tmp_path / "elsewhere"))
    with pytest.raises(DataError, match="traversal 'a' not found"):
        load_manifest(m).open("a")
    assert load_manifest(m, root=tmp_path / "data").open("a") is not None


def test_manifest_validation(tmp_path) -> None:
    m = tmp_path / "m.toml"
    m.write_text('[traversals.a]\npath = "a"\n[[pairs]]\nreference = "a"\nquery = "x"\n')
    with pytest.raises(ConfigError, match="names query 'x', not a declared traversal"):
        load_manifest(m)
    m.write_text('bogus = 1\n[traversals.a]\npath = "a"\n')
    with pytest.raises(ConfigError, match="unknown key 'bogus'"):
        load_manifest(m)
    with pytest.raises(DataError, match="manifest not found"):
        load_manifest(tmp_path / "none.toml")


def test_gt_length_mismatch(tmp_path) -> None:
    _traversal(tmp_path / "a", 4)
    _traversal(tmp_path / "b", 3)
    (tmp_path / "gt.json").write_text("[[0, [0]], [1, [1]]]")
    m = tmp_path / "m.toml"
    m.write_text(
        '[traversals.a]\npath = "a"\n[traversals.b]\npath = "b"\n'
        '[[pairs]]\nreference = "a"\nquery = "b"\ngt = "gt.json"\n'
    )
    ds = load_manifest(m)
    with pytest.raises(DataError, match="has 2 queries but the query traversal has 3"):
        ds.ground_truth(ds.pair("a", "b"), ds.open("a"), ds.open("b"))


@pytest.mark.realdata
def test_shipped_manifests(repo_root, data_root) -> None:
    gp = load_manifest(repo_root / "datasets/gardens_point.toml", root=data_root)
    for ref, q in [
        ("day_left", "day_right"),
        ("day_right", "night_right"),
        ("day_left", "night_right"),
    ]:
        gt = gp.ground_truth(gp.pair(ref, q), gp.open(ref), gp.open(q))
        assert gt.n_query == 200 and gt.has_match.all()
    cor = load_manifest(repo_root / "datasets/corridor.toml", root=data_root)
    gt = cor.ground_truth(cor.pair("ref", "query"), cor.open("ref"), cor.open("query"))
    assert gt.n_query == 111


def _two_traversals(tmp_path):
    _traversal(tmp_path / "data" / "a", 6)
    _traversal(tmp_path / "data" / "b", 6)
    (tmp_path / "data" / "gt.csv").write_text("query,reference\n0,1\n1,2\n")
    m = tmp_path / "set.toml"
    m.write_text(
        'name = "t"\nroot = "data"\n[traversals.a]\npath = "a"\ncondition = "day"\n'
        '[traversals.b]\npath = "b"\n[[pairs]]\nreference = "a"\nquery = "b"\ngt = "gt.csv"\n'
    )
    return m


def test_open_pair_from_manifest(tmp_path) -> None:
    from tubeloc.io.dataset import open_pair
    from tubeloc.io.frames import SourceOptions

    m = _two_traversals(tmp_path)
    ref, query, gt, info = open_pair(
        manifest=m, pair="a:b", query_options=SourceOptions(start=2, step=2)
    )
    assert (len(ref), len(query), query.total) == (6, 2, 6)
    assert (gt.n_query, gt.n_reference) == (6, 6)  # the whole traversals, not the selection
    assert gt.accepted(1).tolist() == [2]
    assert info["pair"] == "a:b" and info["gt"] == "gt.csv" and info["name"] == "t"
    assert info["traversals"]["a"]["condition"] == "day"
    same = open_pair(manifest=m, pair=("a", "b"), data_root=tmp_path / "data")
    assert same.info["root"] == str(tmp_path / "data")
    with pytest.raises(ConfigError, match="declares no pair b:a"):
        open_pair(manifest=m, pair="b:a")
    with pytest.raises(ConfigError, match="needs --pair REF:QUERY"):
        open_pair(manifest=m, pair="ab")
    with pytest.raises(ConfigError, match="needs --pair REF:QUERY"):
        open_pair(manifest=m)
    with pytest.raises(ConfigError, match="not both"):
        open_pair(manifest=m, pair="a:b", gt="synchronized")


def test_open_pair_explicit(tmp_path) -> None:
    from tubeloc.io.dataset import open_pair

    _two_traversals(tmp_path)
    a, b = tmp_path / "data" / "a", tmp_path / "data" / "b"
    opened = open_pair(reference=a, query=b, gt="synchronized")
    assert opened.gt.kind == "synchronized" and opened.gt.n_query == 6
    assert opened.info == {"name": "b", "reference": str(a), "query": str(b), "gt": "synchronized"}
    csv = open_pair(reference=a, query=b, gt=str(tmp_path / "data" / "gt.csv"), gt_kind="csv")
    assert csv.gt.accepted(0).tolist() == [1]
    with pytest.raises(ConfigError, match="or --reference, --query and --gt"):
        open_pair(reference=a, query=b)
    with pytest.raises(DataError, match="no such file or folder"):
        open_pair(reference=a, query=tmp_path / "nope", gt="synchronized")
