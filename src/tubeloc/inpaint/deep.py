"""Deep inpainters behind one call: :func:`load_inpainter` (any name in ``GENERATORS``).

The contract with the rest of :mod:`tubeloc.inpaint` (evaluation, large-image strategies, the
``inpaint``/``clean`` commands): an object with ``name``, ``native_size`` (training size),
``multiple`` (H and W must be multiples of it) and ``__call__(images, masks)`` taking
``float32 (B, H, W, 3)`` RGB in [0, 1] and ``bool (B, H, W)`` (True = hole) and returning
``float32 (B, H, W, 3)``: the generator's output composited with the valid pixels, which are
returned bit-identical. Networks run under ``torch.inference_mode``.

Checkpoints (``*.pt``, loaded with ``weights_only=True``) store the architecture config with the
weights, so a model is rebuilt exactly: ``{"format": FORMAT, "model": name, "config": {...},
"state_dict": {...}, "meta": {...}}``. ``weights=None`` uses the shipped file its recipe names
(``tubeloc/weights/<name>_small.pt``). What is known about each model — config, network, shipped
file, native size — comes from its recipe in :mod:`tubeloc.inpaint.generators`; the EN/DE
``autoencoder`` (a frozen training aid, not an inpainter) is the one other network stored here.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.generators import GENERATORS

logger = logging.getLogger(__name__)

FORMAT = "tubeloc-inpaint/1"
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
AUTOENCODER = "autoencoder"  # the EN/DE network (``tubeloc train autoencoder``)
AUTOENCODER_WEIGHTS = "autoencoder_small.pt"


def build(model: str, config: Any = None) -> Any:
    """A freshly initialized network for ``model`` with ``config`` (dataclass, dict or None).

    Raises:
        ConfigError: unknown model, or a bad config key / value.
    """
    from tubeloc.config import config_from_dict

    if model == AUTOENCODER:
        from tubeloc.inpaint.nets import Autoencoder, AutoencoderConfig

        if config is None or isinstance(config, dict):
            config = config_from_dict(AutoencoderConfig, config or {}, where=model)
        return Autoencoder(config)
    if isinstance(config, dict):
        config = GENERATORS.make_config(model, config)
    return GENERATORS.create(model, config).build()


def shipped_weights(model: str) -> Path:
    """Where the shipped checkpoint of ``model`` lives (the file may be absent).

    Raises:
        DataError: when the model's recipe ships none.
    """
    if model == AUTOENCODER:
        return WEIGHTS_DIR / AUTOENCODER_WEIGHTS
    name = GENERATORS.entry(model).cls.weights
    if name is None:
        raise DataError(f"no shipped {model} weights; pass a weights file")
    return WEIGHTS_DIR / name


def parameter_report(model: str, model_config: dict[str, Any]) -> dict[str, Any]:
    """Parameter counts of generator ``model`` (its parts, per its recipe) and discriminator.

    The networks are built on torch's ``meta`` device: no memory, no initialization cost.
    """
    import torch

    from tubeloc.inpaint.nets import count_parameters

    with torch.device("meta"):
        recipe = GENERATORS.create(model, GENERATORS.make_config(model, model_config))
        net = recipe.build()
        disc = recipe.build_discriminator()
    report: dict[str, Any] = {"generator": count_parameters(net)}
    report.update(recipe.parameter_parts(net))
    report["discriminator"] = count_parameters(disc)
    return report


def checkpoint_dict(model: str, net: Any, meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The shipping checkpoint of ``net`` (weights + architecture config + metadata)."""
    return {
        "format": FORMAT,
        "model": model,
        "config": dataclasses.asdict(net.config),
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "meta": meta or {},
    }


def resolve_weights(model: str, weights: str | Path | None) -> Path:
    """The checkpoint path for ``model``: ``weights`` or the shipped file.

    Raises:
        DataError: when the file does not exist.
    """
    if weights is None:
        path = shipped_weights(model)
        if not path.is_file():
            command = AUTOENCODER if model == AUTOENCODER else "inpaint"
            raise DataError(
                f"shipped {model} weights {path} not found; train one with "
                f"'tubeloc train {command}' and pass --weights"
            )
        return path
    path = Path(weights)
    if not path.is_file():
        raise DataError(f"{model} weights {path} not found")
    return path


def read_checkpoint(path: Path) -> dict[str, Any]:
    """Load a checkpoint dict (``weights_only``); :class:`DataError` when unusable."""
    from tubeloc.safeload import torch_load

    data = torch_load(path, "inpainting weights")
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise DataError(f"weights {path} is not a tubeloc inpainting checkpoint ({FORMAT})")
    return data


def load_network(model: str, weights: str | Path | None = None) -> tuple[Any, dict[str, Any]]:
    """Rebuild ``model`` from its checkpoint; returns ``(network in eval mode, checkpoint)``.

    Raises:
        DataError: missing file, a checkpoint of another model, or weights whose shapes do not
            match the stored architecture (message names the first expected vs found shape).
    """
    path = resolve_weights(model, weights)
    data = read_checkpoint(path)
    if data.get("model") != model:
        raise DataError(f"weights {path} hold a {data.get('model')!r} model, expected {model!r}")
    try:
        net = build(model, data["config"])
    except (ConfigError, ValueError, TypeError) as exc:
        raise DataError(f"weights {path}: bad architecture config: {exc}") from None
    state = data["state_dict"]
    own = net.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise DataError(
            f"weights {path} do not match the {model} architecture: "
            f"{len(missing)} missing keys (e.g. {missing[:1]}), "
            f"{len(unexpected)} unexpected (e.g. {unexpected[:1]})"
        )
    for key, value in own.items():
        if tuple(state[key].shape) != tuple(value.shape):
            raise DataError(
                f"weights {path} do not match the {model} architecture: {key} expected shape "
                f"{tuple(value.shape)}, found {tuple(state[key].shape)}"
            )
    net.load_state_dict(state)
    net.eval()
    net.requires_grad_(False)
    return net, data


def load_autoencoder(weights: str | Path | None = None) -> tuple[Any, Path]:
    """The EN/DE autoencoder from a checkpoint (shipped one by default), frozen."""
    path = resolve_weights(AUTOENCODER, weights)
    net, _ = load_network(AUTOENCODER, path)
    return net, path


class DeepInpainter:
    """A trained generator behind the numpy contract of :func:`load_inpainter`.

    Attributes:
        name: the generator's name in ``GENERATORS`` (``"deepgin"``, ``"mdfb"``, ...).
        native_size: training image size (pixels, square).
        multiple: H and W must be multiples of this.
        description: one line for logs and reports (weights file, config).
    """

    def __init__(self, name: str, network: Any, native_size: int, description: str) -> None:
        self.name = name
        self.network = network
        self.native_size = int(native_size)
        self.multiple = int(network.multiple)
        self.description = description

    def __repr__(self) -> str:
        return f"DeepInpainter({self.description})"

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """Complete ``images`` (B, H, W, 3) float32 [0, 1] where ``masks`` (B, H, W) is True.

        Returns:
            float32 (B, H, W, 3); pixels where the mask is False equal the input exactly.

        Raises:
            ValueError: wrong shapes/dtypes or H, W not multiples of :attr:`multiple`.
        """
        import torch

        images = np.asarray(images)
        masks = np.asarray(masks)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must be (B, H, W, 3), got {images.shape}")
        if masks.shape != images.shape[:3]:
            raise ValueError(f"masks must be (B, H, W) = {images.shape[:3]}, got {masks.shape}")
        if masks.dtype != np.bool_:
            raise ValueError(f"masks must be bool (True = hole), got {masks.dtype}")
        h, w = images.shape[1:3]
        if h % self.multiple or w % self.multiple:
            raise ValueError(
                f"{self.name}: H and W must be multiples of {self.multiple}, got {h} × {w}"
            )
        images = images.astype(np.float32, copy=False)
        x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))
        m = torch.from_numpy(masks[:, None].astype(np.float32))
        with torch.inference_mode():
            out = self.network.inpaint(x, m).numpy().transpose(0, 2, 3, 1)
        return np.where(masks[..., None], out, images).astype(np.float32, copy=False)


def load_inpainter(
    name: str, weights: str | Path | None = None, device: str = "cpu"
) -> DeepInpainter:
    """Load a trained generator (DeepGIN, MDFB, ...) as a numpy-in/numpy-out inpainter.

    Args:
        name: a ``GENERATORS`` name (``"deepgin"``, ``"mdfb"``, ...).
        weights: checkpoint path; ``None`` = the shipped file of the model's recipe.
        device: torch device string (``"cpu"``; ``"cuda"`` when available).

    Raises:
        ConfigError: unknown name. DataError: missing or wrong-architecture weights.
    """
    entry = GENERATORS.entry(name)  # ConfigError "unknown deep inpainter ..." listing them
    net, data = load_network(name, weights)
    if device != "cpu":
        import torch

        try:
            net = net.to(torch.device(device))
        except (RuntimeError, AssertionError) as exc:
            raise ConfigError(f"device {device!r} unusable: {exc}") from None
        _wrap_device(net, device)
    meta = data.get("meta", {})
    size = int(meta.get("train_size", entry.cls.native_size))
    path = resolve_weights(name, weights)
    description = f"{name} {path.name} ({meta.get('summary', 'no summary')})"
    logger.info("loaded %s", description)
    return DeepInpainter(name, net, size, description)


def _wrap_device(net: Any, device: str) -> None:
    """Make ``net.inpaint`` accept CPU tensors and return CPU tensors on another device."""
    inner = net.inpaint

    def inpaint(image: Any, mask: Any) -> Any:
        return inner(image.to(device), mask.to(device)).cpu()

    net.inpaint = inpaint
