"""ONNX export of the inpainting generators' test-time graphs (spec ``inpaint.md`` §2-§3).

The exported graph takes ``image`` float32 (B, 3, H, W) in [0, 1] and ``mask`` float32
(B, 1, H, W) (1 = hole) and returns the completed image (B, 3, H, W): the generator's output,
clamped, composited with the valid pixels: the network's ``inpaint`` method, the same for every
generator of ``GENERATORS``. MDFB's auxiliary branch is not part of it (training only) unless the
model was built with ``concat_aux``. Batch, height and width are dynamic axes
(H, W multiples of the model's ``multiple``). Every export is checked against torch with ONNX
Runtime on a random input; a mismatch above ``tolerance`` is an error.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError, TubelocError

logger = logging.getLogger(__name__)

OPSET = 17  # ONNX opset; 17 covers every op used (replicate pad, bilinear resize, softmax)


def _wrapper(network: Any) -> Any:
    from torch import nn

    class TestTimeGraph(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.network = network

        def forward(self, image: Any, mask: Any) -> Any:
            return self.network.inpaint(image, mask)

    return TestTimeGraph().eval()


def export_onnx(
    model: str,
    weights: str | Path | None,
    out: str | Path,
    size: int = 256,
    overwrite: bool = False,
    tolerance: float = 1e-4,
    seed: int = 0,
) -> dict[str, Any]:
    """Export generator ``model`` (``deepgin``, ``mdfb``, ...) to ONNX at ``out``; check parity.

    Args:
        model: a ``GENERATORS`` name.
        weights: checkpoint (``None`` = shipped weights).
        out: the ``.onnx`` file (written atomically; refused if present without ``overwrite``).
        size: side of the random example / parity input (a multiple of the model's multiple).
        tolerance: largest allowed ``max |onnx − torch|``.
        seed: RNG seed of the parity input.

    Returns:
        ``{"path": str, "max_abs_diff": float, "size": int}``.

    Raises:
        ConfigError: bad size. DataError: bad weights. TubelocError: parity failure.
    """
    from tubeloc.fsutil import check_writable
    from tubeloc.inpaint.deep import load_network

    out = Path(out)
    check_writable(out, overwrite)
    net, _ = load_network(model, weights)
    return export_network(net, out, size, overwrite, tolerance, seed)


def export_network(
    net: Any,
    out: Path,
    size: int = 256,
    overwrite: bool = False,
    tolerance: float = 1e-4,
    seed: int = 0,
) -> dict[str, Any]:
    """Export an in-memory generator (see :func:`export_onnx`)."""
    import torch

    from tubeloc.fsutil import atomic_path

    multiple = int(net.multiple)
    if size < multiple or size % multiple:
        raise ConfigError(f"export size must be a positive multiple of {multiple}, got {size}")
    graph = _wrapper(net)
    rng = np.random.default_rng(seed)
    image = rng.random((1, 3, size, size), dtype=np.float32)
    mask = np.zeros((1, 1, size, size), dtype=np.float32)
    mask[..., size // 4 : size // 2, size // 3 : (3 * size) // 4] = 1.0
    example = (torch.from_numpy(image), torch.from_numpy(mask))
    with atomic_path(out, overwrite) as tmp, torch.inference_mode(), warnings.catch_warnings():
        # the TorchScript exporter is chosen on purpose (dynamo=True needs onnxscript)
        warnings.filterwarnings(
            "ignore", "You are using the legacy TorchScript", DeprecationWarning
        )
        torch.onnx.export(
            graph,
            example,
            str(tmp),
            input_names=["image", "mask"],
            output_names=["completed"],
            dynamic_axes={
                "image": {0: "batch", 2: "height", 3: "width"},
                "mask": {0: "batch", 2: "height", 3: "width"},
                "completed": {0: "batch", 2: "height", 3: "width"},
            },
            opset_version=OPSET,
            dynamo=False,
        )
        expected = graph(*example).numpy()
        got = run_onnx(tmp, image, mask)
        diff = float(np.abs(got - expected).max())
        if not diff <= tolerance:
            raise TubelocError(f"ONNX parity failed: max |onnx - torch| = {diff:.2e} > {tolerance}")
    logger.info("exported %s (parity %.2e)", out, diff)
    return {"path": str(out), "max_abs_diff": diff, "size": size}


def run_onnx(path: str | Path, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Run an exported generator with ONNX Runtime (CPU): (B,3,H,W), (B,1,H,W) → (B,3,H,W)."""
    try:
        import onnxruntime as ort
    except ImportError:  # pragma: no cover - optional dependency
        raise DataError("onnxruntime is not installed (pip install onnxruntime)") from None
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    result = session.run(
        ["completed"], {"image": image.astype(np.float32), "mask": mask.astype(np.float32)}
    )
    return np.asarray(result[0])
