"""Training (spec inpaint.md §1-§3): a tiny run lowers L1, resume is exact, both phases run."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.deep import load_inpainter
from tubeloc.inpaint.train import (
    AutoencoderTrainConfig,
    TrainConfig,
    lr_factor,
    make_batch,
    resolve,
    train_autoencoder,
    train_inpaint,
)


@pytest.fixture(scope="module")
def image_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six smooth 64 × 64 colour images (gradients + a disc), fixed seed."""
    folder = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:64, 0:64] / 63.0
    for i in range(6):
        a, b, c = rng.random(3)
        image = np.stack([a * xx + 0.2, b * yy + 0.1, c * (1 - xx) + 0.3], axis=-1)
        cy, cx = rng.integers(16, 48, size=2)
        image[(yy * 63 - cy) ** 2 + (xx * 63 - cx) ** 2 < 100] = rng.random(3)
        cv2.imwrite(str(folder / f"{i}.png"), (np.clip(image, 0, 1) * 255).astype(np.uint8))
    return folder


@pytest.fixture(scope="module")
def tiny_autoencoder(image_folder: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ae") / "run"
    config = AutoencoderTrainConfig(width=0.0625, size=16, batch=2, steps=2, checkpoint_every=1)
    summary = train_autoencoder(config, image_folder, out)
    assert summary["step"] == 2
    return out / "model.pt"


def test_source_schedules() -> None:
    config = resolve(TrainConfig(model="deepgin"))
    assert (config.warmup_epochs, config.gan_epochs, config.lr_g, config.lr_d) == (
        10,
        100,
        1e-4,
        4e-4,
    )
    assert lr_factor("deepgin", 15.0, 10, 100) == 1.0  # constant for 10 GAN epochs
    assert lr_factor("deepgin", 65.0, 10, 100) == pytest.approx(0.5)  # linear decay to 0
    assert lr_factor("deepgin", 110.0, 10, 100) == 0.0
    assert lr_factor("mdfb", 19.9, 5, 95) == 1.0
    assert lr_factor("mdfb", 45.0, 5, 95) == 0.25  # halved at 20 and 40
    assert lr_factor("mdfb", 3.5, 0.25, 4.75) == 0.125  # scaled to a 5-epoch run: 1, 2, 3, 4


def test_batches_have_three_mask_kinds_and_subsample_phases() -> None:
    pool = np.arange(2 * 8 * 8 * 3, dtype=np.uint8).reshape(2, 8, 8, 3)
    config = TrainConfig(model="deepgin", size=4, batch_images=2)
    images, masks = make_batch(pool, np.random.default_rng(0), config, subsample=True)
    assert images.shape == (6, 4, 4, 3) and masks.shape == (6, 4, 4) and masks.dtype == bool
    assert np.array_equal(images[0], images[1]) and np.array_equal(images[1], images[2])
    # each image is one pixel-unshuffle phase (every second pixel) of a pooled image
    phases = [
        pool[i, dy::2, dx::2][:, ::flip].astype(np.float32) / 255
        for i in range(2)
        for dy in range(2)
        for dx in range(2)
        for flip in (1, -1)
    ]
    assert any(np.array_equal(images[0], p) for p in phases)


@pytest.mark.slow
def test_tiny_run_lowers_l1(image_folder: Path, tmp_path: Path) -> None:
    config = TrainConfig(
        model="deepgin", size=32, batch_images=2, warmup_epochs=1, gan_epochs=0,
        steps_per_epoch=30, lr_g=2e-3, val_images=0, checkpoint_every=100,
    )  # fmt: skip
    summary = train_inpaint(config, image_folder, tmp_path / "run", {"ngf": 8, "coarse_only": True})
    assert summary["step"] == 30
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    first = np.mean([e["l1"] for e in log[:5]])
    last = np.mean([e["l1"] for e in log[-5:]])
    assert last < 0.7 * first, (first, last)
    resolved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert resolved["model"]["ngf"] == 8 and resolved["train"]["seed"] == 0
    assert resolved["n_train_images"] == 6
    inpainter = load_inpainter("deepgin", tmp_path / "run" / "model.pt")
    assert inpainter.native_size == 32 and inpainter.network.config.coarse_only


# the GAN phase's terms of each generator's recipe, on top of L1
GAN_TERMS = {
    "deepgin": ("d", "adv", "perceptual", "style", "tv", "l1"),
    "mdfb": ("d", "adv", "pd_aux", "pd_main", "tv", "l1", "l1_aux"),
}
TINY = {"deepgin": {"ngf": 8}, "mdfb": {"width": 0.0625}}


@pytest.mark.slow
@pytest.mark.parametrize("model", ["deepgin", "mdfb"])
def test_resume_is_exact_through_the_gan_phase(
    model: str, image_folder: Path, tiny_autoencoder: Path, tmp_path: Path
) -> None:
    config = TrainConfig(
        model=model, size=32, batch_images=1, warmup_epochs=1, gan_epochs=1,
        steps_per_epoch=2, val_images=0, checkpoint_every=1,
        autoencoder=str(tiny_autoencoder), feature_weights=str(tiny_autoencoder),
    )  # fmt: skip
    straight = train_inpaint(config, image_folder, tmp_path / "a", TINY[model], steps=4)
    assert straight["phase"] == "gan"
    for key in GAN_TERMS[model]:
        assert key in straight and np.isfinite(straight[key]), key
    train_inpaint(config, image_folder, tmp_path / "b", TINY[model], steps=2)
    resumed = train_inpaint(config, image_folder, tmp_path / "b", TINY[model], steps=4, resume=True)
    assert resumed["step"] == 4 and resumed["g"] == straight["g"]
    a = torch.load(tmp_path / "a" / "model.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "b" / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_refusals(image_folder: Path, tmp_path: Path) -> None:
    config = TrainConfig(model="deepgin", size=32, batch_images=1, val_images=0)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("user file")
    with pytest.raises(DataError, match="not empty"):
        train_inpaint(config, image_folder, tmp_path / "full", {"ngf": 8})
    assert (tmp_path / "full" / "keep.txt").read_text() == "user file"
    with pytest.raises(DataError, match="nothing to resume"):
        train_inpaint(config, image_folder, tmp_path / "none", {"ngf": 8}, resume=True)
    with pytest.raises(ConfigError, match="multiple of 16"):
        train_inpaint(TrainConfig(size=40), image_folder, tmp_path / "s", {"ngf": 8})
    with pytest.raises(ConfigError, match="unknown deep inpainter 'lama'"):
        train_inpaint(TrainConfig(model="lama"), image_folder, tmp_path / "l")
    with pytest.raises(DataError, match="not found"):
        train_inpaint(config, tmp_path / "missing", tmp_path / "m", {"ngf": 8})


@pytest.mark.realdata
@pytest.mark.slow
def test_real_split_with_validation(data_root: Path, tmp_path: Path) -> None:
    from tubeloc.inpaint.data import test_files, train_files

    config = TrainConfig(
        model="deepgin", size=32, batch_images=1, warmup_epochs=1, gan_epochs=0,
        steps_per_epoch=1, val_images=3, val_every=1, max_images=4,
    )  # fmt: skip
    summary = train_inpaint(config, data_root / "inpaint", tmp_path / "run", {"ngf": 8})
    assert set(summary["val"]) == {"psnr", "ssim", "psnr_hole"}
    assert (tmp_path / "run" / "val" / "step0000001.png").is_file()
    assert not set(train_files(data_root / "inpaint")) & set(test_files(data_root / "inpaint"))
