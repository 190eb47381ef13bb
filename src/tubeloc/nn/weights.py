"""Encoder weight files: save, load (with an architecture check), shipped model names.

Format: ``torch.save`` of ``{"format": "tubeloc.calc-encoder", "version": 1, "state_dict":
{name: tensor}, "meta": {...}}`` (``meta``: JSON-able facts about the training), loaded with
``weights_only=True``. Shipped models live in ``tubeloc/weights/calc_<name>.pt`` (+ ``.onnx``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tubeloc.errors import ConfigError, DataError

__all__ = [
    "FORMAT",
    "SHIPPED",
    "flush_denormals",
    "load_encoder",
    "resolve_weights",
    "save_encoder",
    "weights_dir",
]

FORMAT = "tubeloc.calc-encoder"
# calc_ours: full §2 pairs; calc_warp: CALC-style warps only; calc_random: the untrained LCN
# network (seed 0, issue 13's baseline: docs/models/calc_random.md); calc_metric: the LCN
# network trained with the metric objective (docs/models/calc_metric.md)
SHIPPED = ("ours", "warp", "random", "metric")


def weights_dir() -> Path:
    """The package folder of shipped weights."""
    return Path(__file__).resolve().parent.parent / "weights"


def resolve_weights(name_or_path: str, suffix: str) -> Path:
    """A shipped model name (:data:`SHIPPED`) or a path → an existing file.

    Args:
        name_or_path: shipped name or a ``.pt`` / ``.onnx`` path.
        suffix: ``".pt"``, ``".onnx"`` or ``"_int8.onnx"``: which file of a shipped model.

    Raises:
        ConfigError: an empty name; DataError: the file does not exist.
    """
    if not name_or_path:
        raise ConfigError("calc.weights is empty: give a shipped model name or a .pt/.onnx path")
    if name_or_path in SHIPPED:
        path = weights_dir() / f"calc_{name_or_path}{suffix}"
        if not path.is_file():
            raise DataError(f"shipped calc model {name_or_path!r} is missing its file {path}")
        return path
    path = Path(name_or_path).expanduser()
    if not path.is_file():
        raise DataError(
            f"calc weights {name_or_path!r}: no such file (shipped names: {', '.join(SHIPPED)})"
        )
    return path


def flush_denormals(state: dict[str, Any]) -> dict[str, Any]:
    """The state dict with subnormal float values (``0 < |w| < FLT_MIN``) set to 0, in place.

    Why (measured): training with weight decay leaves a few thousand encoder weights subnormal,
    and a CPU computes with subnormals 20-30x slower: one such encoder took 210 ms per frame in
    ONNX Runtime and 7.7 ms with those weights zeroed (their contribution is below 1e-38).
    """
    import torch

    tiny = torch.finfo(torch.float32).tiny
    for value in state.values():
        if torch.is_tensor(value) and value.is_floating_point():
            value[value.abs() < tiny] = 0.0
    return state


def save_encoder(path: str | Path, encoder: Any, meta: dict[str, Any], overwrite: bool) -> Path:
    """Write an encoder's weights atomically (see module docstring); subnormals become 0."""
    import torch

    from tubeloc.fsutil import atomic_path

    state = {k: v.detach().cpu().clone().contiguous() for k, v in encoder.state_dict().items()}
    flush_denormals(state)
    payload = {"format": FORMAT, "version": 1, "state_dict": state, "meta": meta}
    with atomic_path(path, overwrite) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_encoder(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """Load a :class:`~tubeloc.nn.calc.CalcEncoder` from a weights file (or a checkpoint).

    Subnormal weights are set to 0 (:func:`flush_denormals`): same descriptors, full speed.

    Returns:
        ``(encoder in eval mode on the CPU, meta)``.

    Raises:
        DataError: unreadable file, another format, or the wrong architecture (naming the
            parameter, the expected and the found shape).
    """

    from tubeloc.nn.calc import INPUT_NORMS, CalcEncoder, check_encoder_state
    from tubeloc.safeload import torch_load

    p = Path(path)
    payload = torch_load(p, "torch weights file")
    meta: dict[str, Any] = {}
    trained_with: Any = None  # the training config the file carries, if any
    if isinstance(payload, dict) and payload.get("format") == FORMAT:
        state, meta = payload["state_dict"], dict(payload.get("meta", {}))
        trained_with = meta.get("config")
    elif isinstance(payload, dict) and "model" in payload and "optimizer" in payload:
        # a training checkpoint: take the encoder half of the autoencoder
        state = {
            k[len("encoder.") :]: v for k, v in payload["model"].items() if k.startswith("encoder.")
        }
        meta = {"from_checkpoint": str(p), "step": payload.get("step")}
        trained_with = payload.get("config")
    elif isinstance(payload, dict) and all(hasattr(v, "shape") for v in payload.values()):
        state = payload  # a bare state dict
    else:
        raise DataError(f"{p}: not a CALC encoder weights file (format {FORMAT!r} expected)")
    check_encoder_state(state, str(p))
    input_norm = str(dict(trained_with or {}).get("input_norm", "none"))
    if input_norm not in INPUT_NORMS:
        raise DataError(
            f"{p}: unknown input_norm {input_norm!r} in the file (expected one of {INPUT_NORMS})"
        )
    encoder = CalcEncoder(input_norm)
    encoder.load_state_dict(flush_denormals(dict(state)))
    encoder.eval()
    return encoder, meta
