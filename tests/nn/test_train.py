"""Training: the loss falls, checkpoints resume bit-exactly, bad data/resumes fail clearly."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tubeloc.errors import ConfigError, DataError
from tubeloc.nn.data import load_sources
from tubeloc.nn.train import TrainConfig, train
from tubeloc.nn.weights import load_encoder

from .conftest import smooth_images

TINY = {"batch": 4, "epochs": 3, "val_fraction": 0.25, "checkpoint_every": 2, "lr": 1e-3}


class Stop(Exception):
    pass


@pytest.mark.slow
def test_loss_decreases_and_outputs_are_written(tiny_data, tmp_path: Path) -> None:
    losses: list[float] = []
    result = train(
        tiny_data,
        tmp_path / "run",
        TrainConfig(**TINY, max_steps=10),
        callback=lambda step, loss: losses.append(loss),
    )
    assert result.steps == 10 and len(losses) == 10
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])
    info = json.loads((tmp_path / "run" / "config.json").read_text())
    assert info["seed"] == 0 and info["config"]["batch"] == 4
    assert info["train_images"] + info["val_images"] == len(tiny_data)
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    val = history["val"]
    assert val and all(0.0 <= v["recall_at_1"] <= 1.0 for v in val)
    assert 0.0 <= history["val_init"]["recall_at_1"] <= 1.0  # the untrained reference line
    encoder, meta = load_encoder(result.encoder)
    assert meta["step"] == 10 and encoder(torch.rand(1, 1, 120, 160)).shape == (1, 1064)


@pytest.mark.slow
def test_interrupted_run_resumes_bit_exactly(tiny_data, tmp_path: Path) -> None:
    config = TrainConfig(**TINY, max_steps=8, optimizer="adam")
    train(tiny_data, tmp_path / "a", config)

    def interrupt(step: int, loss: float) -> None:
        if step == 5:
            raise Stop

    with pytest.raises(Stop):
        train(tiny_data, tmp_path / "b", config, callback=interrupt)
    ckpt = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert ckpt["step"] == 4  # the last complete checkpoint, readable
    assert not list((tmp_path / "b").glob(".tmp-*"))
    result = train(tiny_data, tmp_path / "b", config, resume=True)
    assert result.steps == 8
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    for key in a:
        assert torch.equal(a[key], b[key]), key


@pytest.mark.slow
def test_resume_refuses_other_settings_and_fresh_run_refuses_overwrite(
    tiny_data, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    train(tiny_data, out, TrainConfig(**TINY, max_steps=2))
    with pytest.raises(ConfigError, match="already holds a training run"):
        train(tiny_data, out, TrainConfig(**TINY, max_steps=2))
    with pytest.raises(ConfigError, match="batch differ"):
        train(tiny_data, out, TrainConfig(**{**TINY, "batch": 2}, max_steps=3), resume=True)
    with pytest.raises(ConfigError, match="nothing to resume"):
        train(tiny_data, tmp_path / "none", TrainConfig(**TINY), resume=True)


def test_corrupt_checkpoint_is_a_data_error(tiny_data, tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="unreadable checkpoint"):
        train(tiny_data, out, TrainConfig(**TINY), resume=True)


def test_bad_config_values() -> None:
    with pytest.raises(ConfigError, match="optimizer"):
        TrainConfig(optimizer="rmsprop")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="lr"):
        TrainConfig(lr=0)


def test_folder_with_unreadable_and_tiny_images_skips_with_a_count(
    rng: np.random.Generator, tmp_path: Path
) -> None:
    folder = tmp_path / "imgs"
    (folder / "sub").mkdir(parents=True)
    for k, image in enumerate(smooth_images(rng, 3, (200, 150))):
        cv2.imwrite(str(folder / f"img{k}.png"), image)
    cv2.imwrite(str(folder / "sub" / "odd.png"), np.zeros((10, 12), np.uint8))  # too small
    (folder / "broken.jpg").write_bytes(b"\xff\xd8 truncated")  # unreadable
    data = load_sources([str(folder)])
    assert len(data) == 3 and data.skipped == 2
    assert data.sources[0]["skipped"] == 2
    assert data.images.shape == (3, 240, 320)
    only_bad = tmp_path / "bad"
    only_bad.mkdir()
    (only_bad / "x.png").write_bytes(b"nope")
    with pytest.raises(DataError, match="no usable image"):
        load_sources([str(only_bad)])
    with pytest.raises(DataError, match="no such folder"):
        load_sources([str(tmp_path / "missing")])


@pytest.mark.slow
def test_synchronized_manifest_makes_cross_condition_places(tmp_path: Path) -> None:
    from tubeloc.synth.route import tiny_dataset

    manifest = tiny_dataset(tmp_path / "synth")
    data = load_sources([f"{manifest}@0:20"])
    # the tiny preset pairs no traversal as synchronized: every traversal alone
    assert (data.member == 0).all()
    text = manifest.read_text()
    text += '\n[[pairs]]\nreference = "reference"\nquery = "night_stops"\ngt = "synchronized"\n'
    manifest.write_text(text)
    data = load_sources([f"{manifest}@0:20"])
    groups = data.groups()
    multi = [g for g in groups if len(g) == 2]
    assert len(multi) == 2 * 20  # 20 places x 2 recordings
    assert all(data.position[g[0]] == data.position[g[1]] for g in multi)


@pytest.mark.slow
def test_synthetic_source_aligns_traversals_by_ground_truth() -> None:
    data = load_sources(["synth:tiny@7"], store_size=(96, 72))
    assert data.sources[0]["places"] > 50
    assert data.member.max() >= 1  # other traversals give partners
    groups = data.groups()
    assert max(len(g) for g in groups) >= 2


def test_validation_split_is_disjoint_in_places(tiny_data) -> None:
    train_set, val_set = tiny_data.split(0.25)
    assert len(train_set) + len(val_set) == len(tiny_data)
    assert not set(train_set.place.tolist()) & set(val_set.place.tolist())
    assert set(val_set.source.tolist()) == {0, 1}  # every source gives validation places
    # the held-out places are the last ones along each source
    for s in (0, 1):
        assert (
            val_set.position[val_set.source == s].min()
            > train_set.position[train_set.source == s].max()
        )
    with pytest.raises(ConfigError, match="val_fraction"):
        tiny_data.split(1.0)


def test_cuda_without_a_gpu_is_a_config_error(tiny_data, tmp_path: Path) -> None:
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(ConfigError, match="no CUDA device"):
        train(tiny_data, tmp_path / "run", TrainConfig(**TINY, device="cuda"))


def test_training_restores_the_threads_subnormal_mode(tiny_data, tmp_path: Path) -> None:
    """Training flushes subnormals for speed but leaves the caller's float mode as it was."""
    tiny = np.array([1e-39], np.float32)
    assert (tiny * np.float32(1.0))[0] != 0  # IEEE mode before
    train(tiny_data, tmp_path / "run", TrainConfig(**TINY, max_steps=1))
    assert (tiny * np.float32(1.0))[0] != 0  # and after


def test_resume_may_lower_the_learning_rate(tiny_data, tmp_path: Path) -> None:
    """A plateaued run continues with a smaller lr; the change is in the history."""
    out = tmp_path / "run"
    train(tiny_data, out, TrainConfig(**TINY, max_steps=2))
    result = train(tiny_data, out, TrainConfig(**{**TINY, "lr": 1e-4}, max_steps=4), resume=True)
    assert result.steps == 4
    assert result.history["lr_changes"] == [{"step": 2, "from": 1e-3, "to": 1e-4}]
    import torch

    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["optimizer"]["param_groups"][0]["lr"] == 1e-4
