"""A user-supplied ONNX network as a descriptor: ``"onnx"`` (issue 4, item 4).

Runs any image-to-vector ONNX model (e.g. a user's NetVLAD or AlexNet-conv3 export, the source's
deep baselines) with a declared input size, channels and normalization:

``x = (resize(frame) · scale − mean) / std``, gray (one channel) or RGB (tubeloc frames are luma,
so an RGB model gets the luma image in all three channels), laid out NCHW or NHWC, batch first.
The first output (or the one named in ``output``) is flattened per frame and L2-normalized;
vectors are compared by cosine distance.

Nothing is read in the constructor. On first use: no ``path`` → a clear error; a model whose
input shape does not fit the declared size/channels → an error naming both shapes.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase, describe_in_chunks
from tubeloc.describe.lowres import check_luma, resize_to
from tubeloc.errors import ConfigError, DataError

__all__ = ["OnnxConfig", "OnnxDescriptor"]


@dataclass(frozen=True)
class OnnxConfig:
    """A user's ONNX descriptor network (no default model: ``path`` must be given)."""

    # the .onnx file (required; no weights are shipped or downloaded for third-party models).
    path: str = ""
    # (width, height) the frame is resized to; 224x224, the usual ImageNet input (set your model's).
    input_size: tuple[int, int] = (224, 224)
    # "gray" (1 channel) or "rgb" (3 channels, the luma image repeated).
    channels: Literal["gray", "rgb"] = "rgb"
    # pixel scale before mean/std: 1/255 maps uint8 to [0, 1].
    scale: float = 1.0 / 255.0
    # per-channel mean after scaling (one value = all channels); ImageNet's by default.
    mean: tuple[float, ...] = (0.485, 0.456, 0.406)
    # per-channel std after scaling (one value = all channels); ImageNet's by default.
    std: tuple[float, ...] = (0.229, 0.224, 0.225)
    # memory layout of the model input: "nchw" (PyTorch exports) or "nhwc" (TensorFlow).
    layout: Literal["nchw", "nhwc"] = "nchw"
    # output to use ("" = the first).
    output: str = ""
    # L2-normalize the flattened output (cosine distance needs unit vectors; keep True).
    normalize: bool = True
    # ONNX Runtime intra-op threads.
    threads: int = 1
    # frames per engine call in describe_batch (a model with a fixed batch of 1 is run per frame).
    batch: int = 16

    def __post_init__(self) -> None:
        if self.channels not in ("gray", "rgb"):
            raise ValueError(f"channels must be 'gray' or 'rgb', got {self.channels!r}")
        if self.layout not in ("nchw", "nhwc"):
            raise ValueError(f"layout must be 'nchw' or 'nhwc', got {self.layout!r}")
        n = 1 if self.channels == "gray" else 3
        for key, values in (("mean", self.mean), ("std", self.std)):
            if len(values) not in (1, n):
                raise ValueError(f"{key} needs 1 or {n} values for {self.channels}, got {values}")
        if any(v == 0 for v in self.std):
            raise ValueError(f"std must be non-zero, got {self.std}")
        if min(self.input_size) < 1 or self.threads < 1 or self.batch < 1:
            raise ValueError("input_size, threads and batch must be >= 1")


@DESCRIPTORS.register("onnx", OnnxConfig)
class OnnxDescriptor(DescriptorBase):
    """A user-supplied ONNX network (declared input size and normalization), cosine distance."""

    metric = "cosine"

    def __init__(self, config: OnnxConfig) -> None:
        super().__init__(config)
        self.dtype = np.dtype(np.float32)
        self._session: Any = None
        self._input = ""
        self._output: str | None = None
        self._fixed_batch = False
        self._dim = 0
        self._lock = threading.Lock()
        n = 1 if config.channels == "gray" else 3
        self._mean = np.broadcast_to(np.asarray(config.mean, np.float32), (n,)).copy()
        self._std = np.broadcast_to(np.asarray(config.std, np.float32), (n,)).copy()

    @property
    def dim(self) -> int:
        """Output length (known once the model is loaded: loading happens on first access)."""
        if self._session is None:
            self._load()
        return self._dim

    @dim.setter
    def dim(self, value: int) -> None:
        self._dim = value

    def _expected_shape(self) -> tuple[int, int, int]:
        w, h = self.config.input_size
        c = 1 if self.config.channels == "gray" else 3
        return (c, h, w) if self.config.layout == "nchw" else (h, w, c)

    def _load(self) -> None:
        with self._lock:
            if self._session is not None:
                return
            from tubeloc.describe.calc import ort_session

            cfg = self.config
            if not cfg.path:
                raise ConfigError(
                    "the onnx descriptor needs a model file: --set onnx.path=MODEL.onnx "
                    "(with onnx.input_size, onnx.channels, onnx.mean, onnx.std for your model)"
                )
            path = Path(cfg.path).expanduser()
            if not path.is_file():
                raise DataError(f"onnx descriptor: model file not found: {path}")
            session = ort_session(str(path), cfg.threads)
            inputs = session.get_inputs()
            expected = self._expected_shape()
            shape = list(inputs[0].shape) if len(inputs) == 1 else []
            fits = len(shape) == 4 and all(
                not isinstance(d, int) or d in (e, -1)
                for d, e in zip(shape[1:], expected, strict=True)
            )
            if not fits:
                what = f"{len(inputs)} inputs" if len(inputs) != 1 else f"input shape {shape}"
                raise DataError(
                    f"{path}: model {what}, expected one input of shape (n, "
                    f"{', '.join(map(str, expected))}) from onnx.input_size={cfg.input_size}, "
                    f"channels={cfg.channels}, layout={cfg.layout}"
                )
            outputs = [o.name for o in session.get_outputs()]
            if cfg.output and cfg.output not in outputs:
                raise ConfigError(
                    f"{path}: no output {cfg.output!r} (outputs: {', '.join(outputs)})"
                )
            self._input = str(inputs[0].name)
            self._output = cfg.output or None
            self._fixed_batch = isinstance(shape[0], int) and shape[0] == 1
            self._session = session
            probe = self._run_raw(np.zeros((1, *expected), np.float32))
            self._dim = int(probe.shape[1])

    def _run_raw(self, x: np.ndarray) -> np.ndarray:
        names = [self._output] if self._output else None
        if self._fixed_batch and len(x) > 1:
            parts = [
                self._session.run(names, {self._input: x[i : i + 1]})[0] for i in range(len(x))
            ]
            out = np.concatenate([np.asarray(p).reshape(1, -1) for p in parts])
        else:
            out = np.asarray(self._session.run(names, {self._input: x})[0])
        return out.reshape(len(x), -1).astype(np.float32, copy=False)

    def preprocess(self, frames: list[np.ndarray]) -> np.ndarray:
        """Luma frames → the model input ``(n, *shape) float32`` (module docstring)."""
        cfg = self.config
        c = 1 if cfg.channels == "gray" else 3
        w, h = cfg.input_size
        out = np.empty((len(frames), h, w, c), np.float32)
        for k, frame in enumerate(frames):
            small = resize_to(check_luma(frame), (w, h)).astype(np.float32) * np.float32(cfg.scale)
            out[k] = small[:, :, None]
        out -= self._mean
        out /= self._std
        return np.ascontiguousarray(out.transpose(0, 3, 1, 2)) if cfg.layout == "nchw" else out

    def _describe(self, frames: list[np.ndarray]) -> np.ndarray:
        x = self.preprocess(frames)  # validates the frames before anything is loaded
        if self._session is None:
            self._load()
        raw = self._run_raw(x)
        if self.config.normalize:
            raw = raw / np.maximum(np.linalg.norm(raw, axis=1, keepdims=True), np.float32(1e-12))
        return raw

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """Descriptor of one ``(h, w) uint8`` frame → ``(dim,) float32``."""
        return self._describe([frame])[0]

    def describe_batch(self, frames: Any) -> np.ndarray:
        """Descriptors of many frames → ``(n, dim) float32``."""
        return describe_in_chunks(frames, self.config.batch, self._describe, self.dim)
