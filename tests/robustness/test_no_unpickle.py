"""Nothing tubeloc reads may run code: a pickle payload planted in every loadable format.

The payload's ``__reduce__`` opens (creates) a marker file: if any loader unpickled it, the
marker would exist. Every loader must refuse with :class:`~tubeloc.errors.DataError` instead.
A static check keeps pickling load paths out of the source tree.
"""

from __future__ import annotations

import json
import pickle
import re
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.cli import main
from tubeloc.errors import DataError
from tubeloc.io.groundtruth import read_ground_truth, read_matrix, read_vprbench
from tubeloc.route.routemap import RouteMap

SRC = Path(__file__).resolve().parents[2] / "src" / "tubeloc"


class Payload:
    """Creates ``marker`` when unpickled (the harmless stand-in for arbitrary code)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def marker(tmp_path: Path) -> Path:
    return tmp_path / "PWNED"


def _object_npy(path: Path, marker: Path) -> Path:
    arr = np.empty((2, 2), dtype=object)
    arr[0] = [0, Payload(marker)]
    arr[1] = [1, np.array([0, 1])]
    np.save(path, arr, allow_pickle=True)
    return path


@pytest.mark.parametrize("reader", ["auto", "vprbench", "matrix"])
def test_ground_truth_npy_payload_never_runs(tmp_path: Path, marker: Path, reader: str) -> None:
    f = _object_npy(tmp_path / "gt.npy", marker)
    fn = {
        "auto": lambda: read_ground_truth(f, 2, 2),
        "vprbench": lambda: read_vprbench(f, 2, 2),
        "matrix": lambda: read_matrix(f, 2, 2),
    }[reader]
    with pytest.raises(DataError, match=r"gt\.npy.*(never unpickles|object dtype)"):
        fn()
    assert not marker.exists()


def test_eval_cli_with_payload_ground_truth(tmp_path: Path, marker: Path, capsys) -> None:
    rng = np.random.default_rng(0)
    for name in ("ref", "query"):
        (tmp_path / name).mkdir()
        for i in range(6):
            image = rng.integers(0, 255, (48, 64), dtype=np.uint8)
            cv2.imwrite(str(tmp_path / name / f"{i:03d}.png"), image)
    gt = _object_npy(tmp_path / "gt.npy", marker)
    code = main(
        ["eval", "--reference", str(tmp_path / "ref"), "--query", str(tmp_path / "query"),
         "--gt", str(gt), "--methods", "nn", "--out", str(tmp_path / "ev")]
    )  # fmt: skip
    assert code == 1
    assert "never unpickles" in capsys.readouterr().err
    assert not marker.exists()


def test_route_map_object_array_refused(tmp_path: Path, marker: Path) -> None:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.io.frames import open_source
    from tubeloc.route.build import build_route_map

    frames = np.stack([np.full((48, 64), i * 20, np.uint8) for i in range(4)])
    route = build_route_map(open_source(frames), [DESCRIPTORS.create("lowres")])
    path = route.save(tmp_path / "r.tlmap")
    conn = sqlite3.connect(path)
    with conn:
        blob = pickle.dumps(np.array([Payload(marker)], dtype=object))
        conn.execute(
            "INSERT INTO arrays VALUES (?, ?, ?, ?, ?)", ("evil", 0, "|O", json.dumps([1]), blob)
        )
    conn.close()
    with pytest.raises(DataError, match="non-numeric dtype"):
        RouteMap.load(path)
    assert not marker.exists()


def _torch_payload(path: Path, marker: Path) -> Path:
    import torch
    torch.save({"format": "x", "state_dict": {"w": Payload(marker)}}, path)
    return path


def test_calc_weights_payload(tmp_path: Path, marker: Path) -> None:
    from tubeloc.nn.weights import load_encoder

    with pytest.raises(DataError, match="weights_only"):
        load_encoder(_torch_payload(tmp_path / "w.pt", marker))
    assert not marker.exists()


def test_calc_descriptor_setting_payload(tmp_path: Path, marker: Path) -> None:
    from tubeloc.describe import DESCRIPTORS

    weights = _torch_payload(tmp_path / "w.pt", marker)
    with pytest.raises(DataError):
        DESCRIPTORS.create("calc", weights=str(weights)).describe(np.zeros((120, 160), np.uint8))
    assert not marker.exists()


def test_inpainting_weights_payload(tmp_path: Path, marker: Path) -> None:
    from tubeloc.inpaint.deep import read_checkpoint

    with pytest.raises(DataError, match="weights_only"):
        read_checkpoint(_torch_payload(tmp_path / "m.pt", marker))
    assert not marker.exists()


def test_feature_extractor_weights_payload(tmp_path: Path, marker: Path) -> None:
    from tubeloc.inpaint.features import vgg

    with pytest.raises(DataError, match="weights_only"):
        vgg("vgg16", _torch_payload(tmp_path / "vgg.pth", marker))
    assert not marker.exists()


def test_descriptor_training_resume_payload(tmp_path: Path, marker: Path) -> None:
    from tubeloc.nn.data import TrainingData
    from tubeloc.nn.train import TrainConfig, train

    rng = np.random.default_rng(0)
    n = 8
    data = TrainingData(
        rng.integers(0, 255, (n, 240, 320), dtype=np.uint8),
        np.arange(n), np.zeros(n, np.int64), np.arange(n), np.zeros(n, np.int64),
        [{"spec": "x", "images": n}], 0,
    )  # fmt: skip
    out = tmp_path / "run"
    out.mkdir()
    _torch_payload(out / "checkpoint.pt", marker)
    with pytest.raises(DataError, match="weights_only"):
        train(data, out, TrainConfig(batch=4, epochs=1, val_fraction=0.25), resume=True)
    assert not marker.exists()


@pytest.mark.parametrize("which", ["inpaint", "autoencoder"])
def test_inpainting_training_resume_payload(tmp_path: Path, marker: Path, which: str) -> None:
    from tubeloc.inpaint import train as itrain

    images = tmp_path / "images"
    images.mkdir()
    for i in range(2):
        cv2.imwrite(str(images / f"{i}.png"), np.full((64, 64, 3), 100 + i, np.uint8))
    out = tmp_path / "run"
    out.mkdir()
    _torch_payload(out / "checkpoint.pt", marker)
    with pytest.raises(DataError, match="weights_only"):
        if which == "inpaint":
            itrain.train_inpaint(itrain.TrainConfig(model="mdfb"), images, out, resume=True)
        else:
            itrain.train_autoencoder(itrain.AutoencoderTrainConfig(), images, out, resume=True)
    assert not marker.exists()


# A load path that can unpickle, anywhere in the package, fails this test.
FORBIDDEN = [
    (re.compile(r"allow_pickle\s*=\s*True"), "np.load(..., allow_pickle=True)"),
    (re.compile(r"weights_only\s*=\s*False"), "torch.load(..., weights_only=False)"),
    (re.compile(r"^\s*(import pickle|from pickle import|import dill|import joblib)", re.M),
     "a pickle module"),
    (re.compile(r"pickle\.loads?\("), "pickle.load"),
    (re.compile(r"\bnp\.load\("), "np.load outside tubeloc.safeload"),
    (re.compile(r"\btorch\.load\("), "torch.load outside tubeloc.safeload"),
]  # fmt: skip


def test_no_pickling_load_path_in_the_source() -> None:
    found = []
    for path in sorted(SRC.rglob("*.py")):
        if path.name == "safeload.py":
            continue
        text = path.read_text(encoding="utf-8")
        for pattern, what in FORBIDDEN:
            for m in pattern.finditer(text):
                line = text.count("\n", 0, m.start()) + 1
                found.append(f"{path.relative_to(SRC)}:{line}: {what}")
    assert not found, "\n".join(found)
