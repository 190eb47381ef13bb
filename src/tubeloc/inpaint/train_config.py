"""The settings of ``tubeloc train inpaint|autoencoder`` (light: the CLI reads their defaults).

:func:`tubeloc.inpaint.train.train_inpaint` and :func:`~tubeloc.inpaint.train.train_autoencoder`
take these; a ``None`` field of :class:`TrainConfig` is filled from the model's recipe
(:attr:`tubeloc.inpaint.generators.GeneratorRecipe.schedule`) by
:func:`tubeloc.inpaint.train.resolve`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

__all__ = ["AutoencoderTrainConfig", "TrainConfig"]


@dataclass(frozen=True)
class TrainConfig:
    """``tubeloc train inpaint`` settings (spec §2/§3 "Training"); ``None`` = model's default."""

    model: str = "deepgin"  # network to train: a GENERATORS name (deepgin | mdfb | ...)
    size: int = 256  # training crop size; spec "Training size 256 × 256"
    batch_images: int = 4  # images per step (× 3 masks); spec "batch 4 × 3 masks"
    warmup_epochs: float | None = None  # L1-only epochs; spec DeepGIN 10, MDFB 5
    gan_epochs: float | None = None  # epochs with D; spec DeepGIN 100, MDFB 95
    steps_per_epoch: int | None = None  # None = n_train_images // batch_images
    lr_g: float | None = None  # generator lr; spec 1e-4 (both models)
    lr_d: float | None = None  # discriminator lr; spec DeepGIN 4e-4, MDFB not published (4e-4)
    beta1: float = 0.5  # Adam β1; spec §2/§3
    beta2: float = 0.999  # Adam β2; not published, Adam default
    feature_extractor: str = "autoencoder"  # perceptual/style/PDL features: vgg16|vgg19|autoencoder
    feature_weights: str | None = None  # VGG state-dict file, or autoencoder checkpoint
    autoencoder: str | None = None  # frozen EN/DE for MDFB's aux branch; None = shipped
    pdl_form: Literal["cumulative", "sorted"] = "cumulative"  # spec §3 eq. 4.11-4.14 default
    pdl_normalize: bool = False  # divide PDL by C·HW; not published (see losses.py), off
    loss_weights: dict[str, float] = field(default_factory=dict)  # λ overrides (the recipe's)
    val_images: int = 6  # held-out images scored every val_every steps; not published
    val_every: int = 200  # steps between validations
    checkpoint_every: int = 100  # steps between checkpoints
    threads: int = 1  # torch CPU threads (1 on the shared CPU)
    device: str = "cpu"  # torch device
    seed: int = 0  # RNG seed (data order, masks, initialization)
    max_images: int | None = None  # use only the first N training images (tests, quick runs)
    mask_area_max: float = 0.6  # masks with a larger hole ratio are redrawn; not published


@dataclass(frozen=True)
class AutoencoderTrainConfig:
    """``tubeloc train autoencoder`` settings (reconstruction; none published by the source)."""

    width: float = 0.25  # EN/DE channel multiplier (1.0 = VGG-16 widths); must match MDFB width
    size: int = 128  # training image size (random crops of the size·1.25 resized image)
    batch: int = 8  # images per step; not published
    steps: int = 2000  # optimizer steps; not published
    lr: float = 2e-4  # Adam lr; not published
    threads: int = 1  # torch CPU threads
    seed: int = 0  # RNG seed
    max_images: int | None = None  # first N training images only
    checkpoint_every: int = 200  # steps between checkpoints
