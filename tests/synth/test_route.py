"""Synthetic datasets: manifest, ground truth, presets, overrides, atomic writing."""

from __future__ import annotations

import csv
import sys

import numpy as np
import pytest

from tubeloc.errors import ConfigError, OutputExistsError
from tubeloc.synth import (
    SynthConfig,
    TraversalConfig,
    apply_overrides,
    generate_route,
    nearest_reference,
    preset,
    write_dataset,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _rows(path):
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_manifest_parses_and_names_existing_files(tiny_manifest) -> None:
    m = tomllib.loads(tiny_manifest.read_text())
    root = tiny_manifest.parent
    assert m["version"] == 1 and set(m["traversals"]) == {"reference", "night_stops", "day_beyond"}
    for t in m["traversals"].values():
        folder = root / t["path"]
        frames = sorted(folder.glob("frame_*.png"))
        assert frames and frames[0].name == "frame_000000.png"
        meta = _rows(root / t["metadata"])
        assert len(meta) == len(frames) and list(meta[0]) == [
            "frame",
            "timestamp",
            "x",
            "y",
            "lat",
            "lon",
        ]
    for pair in m["pairs"]:
        assert pair["reference"] == "reference" and (root / pair["gt"]).is_file()


def test_ground_truth_is_exact(tiny_manifest) -> None:
    from tubeloc.io.dataset import load_manifest

    ds = load_manifest(tiny_manifest)
    root = tiny_manifest.parent
    ref_y = np.array([float(r["y"]) for r in _rows(root / "reference/metadata.csv")])
    for pair in ds.pairs:
        gt = ds.ground_truth(pair, ds.open(pair.reference), ds.open(pair.query))
        pose = _rows(root / pair.query / "pose.csv")
        y = np.array([float(r["y"]) for r in pose])
        stopped = np.array([r["stopped"] == "1" for r in pose])
        assert np.all(np.diff(y) >= 0) and gt.n_query == len(y)
        rep = gt.representative()
        ok = rep >= 0
        # The accepted reference is the nearest one by position.
        assert np.all(np.abs(ref_y[rep[ok]] - y[ok]) <= 0.4 + 1e-6)
        # A stopped frame shows the same place as the one before it.
        assert np.all(rep[1:][stopped[1:]] == rep[:-1][stopped[1:]])
        if pair.query == "night_stops":
            assert stopped.sum() >= 15 and ok.all()
        if pair.query == "day_beyond":  # runs 15 m past the reference's end
            assert (~ok).sum() > 5 and np.all(y[~ok] > ref_y.max())


def test_nearest_reference_known_answers() -> None:
    ref = np.array([0.0, 1.0, 2.0, 2.0, 3.0])  # frames 2 and 3 are a stop
    q = np.array([-0.4, -0.6, 0.4, 0.6, 2.1, 3.4, 3.6])
    np.testing.assert_array_equal(nearest_reference(ref, q), [0, -1, 0, 1, 2, 4, -1])
    with pytest.raises(ValueError, match="non-empty"):
        nearest_reference(np.zeros(0), q)


def test_same_seed_same_frames_other_seed_differs() -> None:
    cfg = apply_overrides(preset("tiny"), {"max_frames": 3})
    a = list(generate_route(cfg, seed=4).frames("night_stops"))
    b = list(generate_route(cfg, seed=4).frames("night_stops"))
    c = list(generate_route(cfg, seed=5).frames("night_stops"))
    assert len(a) == 3 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert np.abs(a[2].astype(int) - c[2]).mean() > 5


def test_overrides_presets_and_config_errors() -> None:
    cfg = apply_overrides(
        preset("tiny"),
        {
            "length": "50",
            "world.n_styles": "3",
            "traversals.night_stops.condition.noise": "0.02",
            "size": "64x48",
        },
    )
    assert cfg.length == 50 and cfg.world.n_styles == 3 and cfg.size == (64, 48)
    assert cfg.traversals[1].condition.noise == 0.02
    with pytest.raises(ConfigError, match="unknown synth preset 'nope'"):
        preset("nope")
    with pytest.raises(ConfigError, match="unknown config key"):
        apply_overrides(cfg, {"lenght": "3"})
    with pytest.raises(ConfigError, match="no traversal 'dawn'"):
        apply_overrides(cfg, {"traversals.dawn.seed": "1"})
    with pytest.raises(ConfigError, match="size must be even"):
        apply_overrides(cfg, {"size": "63x48"})
    with pytest.raises(ValueError, match="unique"):
        SynthConfig(traversals=(TraversalConfig("a"), TraversalConfig("a")))
    for name in ("demo", "small", "nordland"):
        assert preset(name).traversals[0].name == "reference"


def test_no_overwrite_without_flag(tmp_path) -> None:
    cfg = apply_overrides(preset("tiny"), {"max_frames": 2, "traversals": [{"name": "reference"}]})
    out = tmp_path / "ds"
    manifest = write_dataset(cfg, out)
    before = manifest.read_text()
    with pytest.raises(OutputExistsError, match="exists"):
        write_dataset(cfg, out)
    assert manifest.read_text() == before
    write_dataset(cfg, out, overwrite=True, seed=9)
    assert "seed 9" in manifest.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no temp folders left behind


def test_video_output(tmp_path) -> None:
    import cv2

    cfg = apply_overrides(
        preset("tiny"), {"max_frames": 5, "video": True, "traversals": [{"name": "reference"}]}
    )
    manifest = write_dataset(cfg, tmp_path / "v")
    m = tomllib.loads(manifest.read_text())
    video = manifest.parent / m["traversals"]["reference"]["path"]
    cap = cv2.VideoCapture(str(video))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    cap.release()
