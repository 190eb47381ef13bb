"""The generator registry ``GENERATORS`` and the recipe every inpainting generator registers.

A recipe is everything tubeloc needs to know about one deep inpainting model, in one class:

* its **config dataclass** (the ``model.*`` settings; the registry validates overrides);
* the **network** (:meth:`GeneratorRecipe.build`) and the **discriminator(s)**
  (:meth:`~GeneratorRecipe.build_discriminator`, :meth:`~GeneratorRecipe.discriminator_scores`);
* the **loss terms** (:meth:`~GeneratorRecipe.generator_loss`) and their **weights**
  (:attr:`~GeneratorRecipe.loss_weights`, the ``loss.*`` settings);
* the **schedule** (:attr:`~GeneratorRecipe.schedule`, :meth:`~GeneratorRecipe.lr_factor`) and
  how training images are fed (:attr:`~GeneratorRecipe.train_subsample`);
* the **native size**, the **default large-image strategy**
  (:meth:`~GeneratorRecipe.auto_strategy`), the **shipped weights** and the **model card**.

The network a recipe builds is a torch ``nn.Module`` with ``config`` (the recipe's config),
``multiple`` (H and W must be multiples of it), ``forward(image, mask) -> dict`` holding at least
``out`` (raw output) and ``completed`` (output with the valid pixels copied in), and
``inpaint(image, mask)`` — the test-time graph that :mod:`tubeloc.inpaint.deep` runs and
:mod:`tubeloc.inpaint.export` exports: ``image`` (B, 3, H, W) in [0, 1], ``mask`` (B, 1, H, W)
float with 1 = hole, returns (B, 3, H, W) clamped to [0, 1] with the valid pixels of ``image``.

Nothing here imports torch: recipes import their networks and losses inside their methods, so
listing and validating generator names stays light.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from tubeloc.registry import Registry

__all__ = ["GENERATORS", "GeneratorRecipe", "Outputs", "Schedule", "Scores"]

Outputs = Mapping[str, Any]  # a network's ``forward`` dict (``out``, ``completed``, ...)
Scores = list[Any]  # a discriminator's score maps, one tensor per discriminator


@dataclass(frozen=True)
class Schedule:
    """A generator's training schedule; the defaults of ``TrainConfig``'s ``None`` fields."""

    warmup_epochs: float  # epochs of the L1-only warm-up, before the discriminator joins
    gan_epochs: float  # epochs with the discriminator(s) and the full loss
    lr_g: float  # generator Adam learning rate at the start
    lr_d: float  # discriminator Adam learning rate at the start


class GeneratorRecipe(abc.ABC):
    """Everything tubeloc needs to run, train, ship and export one inpainting generator.

    A subclass registers with ``@GENERATORS.register(name, ConfigDataclass)``; it is created by
    ``GENERATORS.create(name, config)`` and holds :attr:`config` (constructors do no I/O).

    Class attributes to set: :attr:`loss_weights`, :attr:`schedule`; optionally
    :attr:`native_size`, :attr:`train_subsample`, :attr:`weights`, :attr:`card`,
    :attr:`summary_keys`.
    """

    name: str  # set by ``GENERATORS.register``
    #: Frozen dataclass of the loss λs (``--set loss.KEY=V`` overrides its fields).
    loss_weights: ClassVar[type]
    #: The source's schedule (warm-up / GAN epochs, learning rates).
    schedule: ClassVar[Schedule]
    #: Training size assumed when a checkpoint does not record its ``train_size``.
    native_size: ClassVar[int] = 256
    #: True: each step trains on one pixel-unshuffle phase of a ``2·size`` image (DeepGIN's
    #: sub-sample image); False: on the image resized to ``size``.
    train_subsample: ClassVar[bool] = False
    #: File name of the shipped checkpoint under ``tubeloc/weights`` (``None``: none shipped).
    weights: ClassVar[str | None] = None
    #: The shipped weights' model card, relative to the repository root.
    card: ClassVar[str | None] = None
    #: Config fields named in a checkpoint's one-line summary, in this order.
    summary_keys: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: Any) -> None:
        self.config = config

    @abc.abstractmethod
    def build(self) -> Any:
        """A freshly initialized network (torch ``nn.Module``) for :attr:`config`."""

    @abc.abstractmethod
    def build_discriminator(self) -> Any:
        """A freshly initialized discriminator (one module; it may hold several) for training."""

    def discriminator_scores(self, discriminator: Any, masked: Any, image: Any) -> Scores:
        """The discriminator's score maps of ``image`` (``masked`` = the network's input).

        Default: an unconditional discriminator on ``image`` alone.
        """
        return list(discriminator(image))

    @abc.abstractmethod
    def generator_loss(
        self, context: Any, outputs: Outputs, image: Any, mask: Any, fake_scores: Scores | None
    ) -> dict[str, Any]:
        """The generator's loss terms of one step, each already multiplied by its λ.

        Args:
            context: a :class:`tubeloc.inpaint.train.LossContext`: ``weights`` (an instance of
                :attr:`loss_weights`), ``config`` (the ``TrainConfig``), ``losses`` (the
                :mod:`tubeloc.inpaint.losses` module), ``extractor()`` and ``autoencoder()``
                (frozen feature networks, built on first use).
            outputs: the network's ``forward`` dict.
            image: ground truth (B, 3, H, W) in [0, 1]; mask: (B, 1, H, W), 1 = hole.
            fake_scores: the discriminator's scores of ``outputs["completed"]``; ``None`` during
                the warm-up (then only the reconstruction terms count).

        Returns:
            term name → scalar tensor; their sum is the generator loss, each is logged.
        """

    def lr_factor(self, epoch: float, warmup_epochs: float, gan_epochs: float) -> float:
        """Multiplier of the base learning rates at ``epoch`` (fractional). Default: constant."""
        return 1.0

    def auto_strategy(self, long_side: int, native: int) -> tuple[str, str] | None:
        """The large-image strategy ``"auto"`` picks and why, for an image longer than
        1.5 × ``native``; ``None`` = the generic choice (``crop`` or ``resize``)."""
        return None

    def parameter_parts(self, network: Any) -> dict[str, Any]:
        """Extra rows of ``tubeloc train inpaint --print-params`` (parts, source counts)."""
        return {}

    def summary(self, model_config: Mapping[str, Any]) -> str:
        """``key=value,...`` of :attr:`summary_keys` for a checkpoint's one-line summary."""
        return ",".join(f"{k}={model_config[k]}" for k in self.summary_keys if k in model_config)


#: Name → generator recipe. ``GENERATORS.create(name, config)`` gives the recipe of a network
#: configuration; the kind's error reads "unknown deep inpainter 'x' (valid: ...)".
GENERATORS: Registry[GeneratorRecipe] = Registry("deep inpainter")
