"""The resampler: index mapping, rewritten ground truth, errors, real data."""

from __future__ import annotations

import csv
import sys

import cv2
import numpy as np
import pytest

from tubeloc.errors import ConfigError, DataError, OutputExistsError
from tubeloc.synth import ProfileConfig, resample_traversal, source_indices

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _folder(path, n, ext=".jpg"):
    path.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(path / f"Image{i:03d}{ext}"), np.full((8, 8), i, np.uint8))
    return path


def _rows(path):
    with path.open(newline="") as fh:
        return list(csv.reader(fh))[1:]


def test_source_indices_laws() -> None:
    for spec in (
        ProfileConfig(kind="constant", speed=1.5),
        ProfileConfig(kind="stops", speed=1.0),
        ProfileConfig(kind="varying", speed=0.7),
    ):
        src = source_indices(120, spec, fps=10.0, seed=2)
        assert src[0] == 0 and np.all(np.diff(src) >= 0) and src[-1] <= 119 and src[-1] >= 117
    np.testing.assert_array_equal(source_indices(7, ProfileConfig(speed=2.0)), [0, 2, 4, 6])
    stops = source_indices(200, ProfileConfig(kind="stops", speed=1.0, stop_s=3.0))
    assert (np.diff(stops) == 0).sum() >= 60  # two stops of 30 frames each, plus crawls


def test_synchronized_gt_becomes_source_index(tmp_path) -> None:
    q, r = _folder(tmp_path / "q", 50), _folder(tmp_path / "r", 50)
    res = resample_traversal(q, "synchronized", r, "stops", tmp_path / "out", seed=1)
    src = res.source_index
    assert res.n_source == 50 and len(src) > 50
    files = sorted(res.folder.glob("frame_*.jpg"))
    assert len(files) == len(src) and files[0].name == "frame_000000.jpg"
    j = int(np.flatnonzero(np.diff(src) == 0)[0]) + 1  # a repeated frame copies its source
    assert cv2.imread(str(files[j]), cv2.IMREAD_GRAYSCALE)[0, 0] == src[j]
    assert [[int(a), int(b)] for a, b in _rows(res.folder / "source_index.csv")] == [
        [i, int(s)] for i, s in enumerate(src)
    ]
    gt_rows = _rows(tmp_path / "out" / "gt" / f"{res.folder.name}.csv")
    assert [[int(a), int(b)] for a, b in gt_rows] == [[i, int(s)] for i, s in enumerate(src)]
    m = tomllib.loads(res.manifest.read_text())
    assert m["traversals"]["reference"]["path"] == str(r.resolve())
    from tubeloc.io.dataset import load_manifest

    ds = load_manifest(res.manifest)
    pair = ds.pairs[0]
    gt = ds.ground_truth(pair, ds.open(pair.reference), ds.open(pair.query))
    np.testing.assert_array_equal(gt.representative(), src)


def test_gt_lists_survive(tmp_path) -> None:
    q, r = _folder(tmp_path / "q", 6), _folder(tmp_path / "r", 10)
    (tmp_path / "gt.json").write_text("[[0,[0,1]],[1,[1,2]],[2,[]],[3,[5]],[4,[6,7,8]],[5,[9]]]")
    res = resample_traversal(q, tmp_path / "gt.json", r, ProfileConfig(speed=2.0), tmp_path / "out")
    np.testing.assert_array_equal(res.source_index, [0, 2, 4])
    rows = _rows(tmp_path / "out" / "gt" / f"{res.folder.name}.csv")
    assert rows == [["0", "0"], ["0", "1"], ["1", ""], ["2", "6"], ["2", "7"], ["2", "8"]]


def test_bad_inputs(tmp_path) -> None:
    q, r = _folder(tmp_path / "q", 10), _folder(tmp_path / "r", 10)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="image folder not found"):
        resample_traversal(tmp_path / "none", "synchronized", r, "stops", tmp_path / "o1")
    with pytest.raises(DataError, match="no images found"):
        resample_traversal(tmp_path / "empty", "synchronized", r, "stops", tmp_path / "o2")
    with pytest.raises(DataError, match="reference traversal not found"):
        resample_traversal(q, "synchronized", tmp_path / "none", "stops", tmp_path / "o3")
    (tmp_path / "short.json").write_text("[[0,[0]],[1,[1]]]")
    with pytest.raises(DataError, match="has 2 queries but the query traversal has 10"):
        resample_traversal(q, tmp_path / "short.json", r, "stops", tmp_path / "o4")
    with pytest.raises(ConfigError, match="unknown profile"):
        resample_traversal(q, "synchronized", r, "warp:2", tmp_path / "o5")
    resample_traversal(q, "synchronized", r, "constant:1", tmp_path / "o6")
    with pytest.raises(OutputExistsError):
        resample_traversal(q, "synchronized", r, "constant:1", tmp_path / "o6")
    assert not (tmp_path / "o4").exists()


@pytest.mark.realdata
def test_gardens_point_night_with_nordland_stops(data_root, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("TUBELOC_DATA_ROOT", str(data_root))
    gp = data_root / "vpr" / "gardens_point"
    res = resample_traversal(
        gp / "night_right",
        gp / "ground_truth" / "vprbench_tolerance_list.json",
        gp / "day_right",
        "nordland:spring",
        tmp_path / "out",
    )
    src = res.source_index
    assert res.n_source == 200 and (np.diff(src) == 0).sum() > 20 and src[-1] >= 195
    for j in (0, len(src) // 2, len(src) - 1):
        refs = res.ground_truth.accepted(j)
        assert refs.min() <= src[j] <= refs.max()  # VPR-Bench's +-2 list around the source
