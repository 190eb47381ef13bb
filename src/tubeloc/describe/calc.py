"""The learned CALC-style descriptor (``deep.md`` §1) as a registered plug-in: ``"calc"``.

A frame (``uint8`` luma, any size) is resized to 160 × 120 (``INTER_AREA`` when shrinking),
scaled to [0, 1] and run through the trained encoder (:class:`tubeloc.nn.calc.CalcEncoder`); the
1 064 outputs are L2-normalized and compared by cosine distance (``1 − q · p``, the matchers'
``"cosine"`` metric; ``deep.md`` §1's similarity is ``C(a, b) = a · b = 1 − distance``).

Weights: a shipped model name (``"ours"``: trained with the full pairs of ``deep.md`` §2;
``"warp"``: CALC-style perspective warps only; ``"random"``: the *untrained* network with the
LCN input, seed 0 — a strong, cheap baseline, also registered as the descriptor
``"calc_random"``; ``"metric"``: that network trained with the metric objective of
``deep.md`` §2b; see ``docs/models/calc_*.md``) or a path to a
``.pt`` encoder file (:func:`tubeloc.nn.weights.save_encoder`, or a training checkpoint) or an
``.onnx`` export. Nothing is loaded in the constructor: the model loads on first use.

Input normalization: a model trained with ``tubeloc train descriptor --input-norm lcn`` carries
its local contrast normalization (:class:`tubeloc.nn.calc.InputLCN`) inside the network and its
ONNX export, so the plug-in feeds every model the same plain [0, 1] image.

Backends: ``"onnxruntime"`` (default: measured faster on one thread, see
``benchmarks/calc_timing.py``) or ``"torch"``. ONNX Runtime with a ``.pt`` file exports the
encoder in memory first (needs torch); the torch backend needs a ``.pt`` file.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase, describe_in_chunks
from tubeloc.describe.lowres import check_luma, resize_to
from tubeloc.errors import ConfigError, DataError

log = logging.getLogger(__name__)

__all__ = [
    "CalcConfig",
    "CalcDescriptor",
    "CalcRandomConfig",
    "CalcRandomDescriptor",
    "check_onnx_input",
    "ort_session",
]

INPUT_SIZE = (160, 120)  # (width, height) of the encoder input (deep.md §1)
DIM = 1064  # 4 x 14 x 19 (deep.md §1)


@dataclass(frozen=True)
class CalcConfig:
    """The learned descriptor (``deep.md`` §1)."""

    # shipped model (ours, warp, random = untrained, metric; docs/models/calc_*.md) or a path.
    weights: str = "ours"
    # inference engine; default the faster one measured (benchmarks/calc_timing.py, results §7.1).
    backend: Literal["onnxruntime", "torch"] = "onnxruntime"
    # CPU threads of the engine (1 = the real-time budget of one core, the project's target).
    threads: int = 1
    # frames per engine call in describe_batch (not published; any value gives the same result).
    batch: int = 32
    # histogram-equalize the input luma; off as in the source (deep.md §1); see results §7.1.
    equalize: bool = False
    # "fp32" (the accuracy tables' precision) or the shipped "int8" export (ONNX Runtime; §7.1).
    precision: Literal["fp32", "int8"] = "fp32"
    # run the one-core rewritten graph (tubeloc.nn.streaming, checked on load; results §17)
    fast_graph: bool = True

    def __post_init__(self) -> None:
        if self.backend not in ("onnxruntime", "torch"):
            raise ValueError(f"backend must be 'onnxruntime' or 'torch', got {self.backend!r}")
        if self.precision not in ("fp32", "int8"):
            raise ValueError(f"precision must be 'fp32' or 'int8', got {self.precision!r}")
        if self.threads < 1 or self.batch < 1:
            raise ValueError(f"threads and batch must be >= 1, got {self.threads}, {self.batch}")


def ort_session(model: str | bytes, threads: int) -> Any:
    """An ONNX Runtime CPU session with ``threads`` intra-op threads (sequential execution)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    if not isinstance(model, bytes):
        from tubeloc.safeload import check_onnx_external_data

        check_onnx_external_data(model)  # never read files outside the model's folder
    try:
        return ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # ORT raises its own types on bad files
        what = "the model" if isinstance(model, bytes) else model
        raise DataError(f"{what}: not a loadable ONNX model ({str(exc).splitlines()[0]})") from None


def check_onnx_input(session: Any, expected: tuple[int, ...], where: str) -> str:
    """Check the session's single input against ``expected = (c, h, w)`` (NCHW, any batch).

    Returns:
        the input's name.

    Raises:
        DataError: naming the expected and the declared shape.
    """
    inputs = session.get_inputs()
    if len(inputs) != 1:
        raise DataError(f"{where}: model has {len(inputs)} inputs, expected 1 image input")
    shape = list(inputs[0].shape)
    ok = len(shape) == len(expected) + 1 and all(
        not isinstance(d, int) or d in (e, -1) for d, e in zip(shape[1:], expected, strict=True)
    )
    batch = shape[0] if shape else None
    if ok and isinstance(batch, int) and batch not in (1, -1):
        ok = False
    if not ok:
        want = ", ".join(str(e) for e in expected)
        raise DataError(
            f"{where}: model input {inputs[0].name!r} has shape {shape}, expected (n, {want})"
        )
    return str(inputs[0].name)


@DESCRIPTORS.register("calc", CalcConfig)
class CalcDescriptor(DescriptorBase):
    """Learned CALC-style descriptor: 1 064 L2-normalized values, cosine distance (deep.md §1)."""

    metric = "cosine"

    def __init__(self, config: CalcConfig) -> None:
        super().__init__(config)
        self.dim = DIM
        self.dtype = np.dtype(np.float32)
        self._run: Any = None
        self._lock = threading.Lock()
        self.source: str = ""  # the weights file in use, once loaded

    # --- loading (first use only) --------------------------------------------------------------
    def _load(self) -> Any:
        if self._run is not None:
            return self._run
        with self._lock:
            if self._run is None:
                self._run = self._make_runner()
        return self._run

    def _make_runner(self) -> Any:
        from tubeloc.nn.weights import SHIPPED, resolve_weights

        cfg = self.config
        name = cfg.weights
        is_onnx = name not in SHIPPED and Path(name).suffix.lower() == ".onnx"
        if cfg.precision == "int8" and (cfg.backend != "onnxruntime" or name not in SHIPPED):
            raise ConfigError(
                "calc.precision=int8 selects a shipped model's int8 export with the onnxruntime "
                f"backend (got weights={name!r}, backend={cfg.backend!r}); quantize your own "
                "with 'tubeloc train export W.pt --int8 --calibration DATA -o M.onnx' and pass "
                "calc.weights=M.onnx"
            )
        if cfg.backend == "torch":
            if is_onnx:
                raise ConfigError(
                    f"calc backend 'torch' needs .pt weights, got {name!r} "
                    "(use --set calc.backend=onnxruntime)"
                )
            return self._torch_runner(resolve_weights(name, ".pt"))
        model: str | bytes
        if is_onnx:
            path = resolve_weights(name, ".onnx")
            model = str(path)
        elif name in SHIPPED:
            path = resolve_weights(name, "_int8.onnx" if cfg.precision == "int8" else ".onnx")
            model = str(path)
        else:  # a user's .pt: export it in memory
            from tubeloc.nn.export import onnx_bytes
            from tubeloc.nn.weights import load_encoder

            path = resolve_weights(name, ".pt")
            encoder, meta = load_encoder(path)
            model = onnx_bytes(encoder)
            if meta.get("conv2_keep") is not None:
                # prune-aware training's weights: the dropped channels are 0, so the pruned
                # graph is the same function at K / 128 of conv2's cost (tubeloc.nn.prune)
                from tubeloc.nn.prune import prune_conv2

                model = prune_conv2(model, np.asarray(meta["conv2_keep"], np.int64))
        self.source = str(path)
        session = ort_session(model, cfg.threads)
        input_name = check_onnx_input(session, (1, INPUT_SIZE[1], INPUT_SIZE[0]), self.source)
        lcn_outside = False
        if cfg.fast_graph:
            session, lcn_outside = self._streaming_session(model, session, input_name)

        def run(x: np.ndarray) -> np.ndarray:
            if lcn_outside:
                from tubeloc.nn.streaming import lcn_images

                lcn_images(x)  # x is preprocess()'s own buffer
            return np.asarray(session.run(None, {input_name: x})[0])

        return run

    def _streaming_session(self, model: str | bytes, plain: Any, input_name: str) -> Any:
        """``(session, lcn_outside)`` of the rewritten graph (:mod:`tubeloc.nn.streaming`) when
        it gives the same descriptors as ``plain`` on seeded inputs (cosine ≥ 0.9999 for each;
        int8 rounding may flip a quantization step), else ``(plain, False)``."""
        from tubeloc.nn.streaming import lcn_images, streaming_model

        made = streaming_model(model)
        if made is None:
            return plain, False
        data, outside = made
        try:
            fast = ort_session(data, self.config.threads)
        except DataError:
            log.warning(
                "%s: the streaming graph does not load; using the file as it is", self.source
            )
            return plain, False
        x = np.random.default_rng(0).random((2, 1, INPUT_SIZE[1], INPUT_SIZE[0]), np.float32)
        want = np.asarray(plain.run(None, {input_name: x})[0]).reshape(len(x), -1)
        xf = lcn_images(x.copy()) if outside else x
        got = np.asarray(fast.run(None, {input_name: xf})[0]).reshape(len(x), -1)

        def unit(a: np.ndarray) -> np.ndarray:
            return a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)

        if got.shape != want.shape or (unit(got) * unit(want)).sum(axis=1).min() < 0.9999:
            log.warning("%s: the streaming graph disagrees; using the file as it is", self.source)
            return plain, False
        return fast, outside

    def _torch_runner(self, path: Path) -> Any:
        import torch

        from tubeloc.nn.weights import load_encoder

        encoder, _ = load_encoder(path)
        self.source = str(path)
        threads = self.config.threads

        def run(x: np.ndarray) -> np.ndarray:
            if torch.get_num_threads() != threads:
                torch.set_num_threads(threads)
            with torch.inference_mode():
                return np.asarray(encoder(torch.from_numpy(x)).numpy())

        return run

    # --- description ---------------------------------------------------------------------------
    def preprocess(self, frames: list[np.ndarray]) -> np.ndarray:
        """Luma frames → the encoder input ``(n, 1, 120, 160) float32`` in [0, 1]."""
        import cv2

        out = np.empty((len(frames), 1, INPUT_SIZE[1], INPUT_SIZE[0]), np.float32)
        for k, frame in enumerate(frames):
            small = resize_to(check_luma(frame), INPUT_SIZE)
            if self.config.equalize:
                small = cv2.equalizeHist(np.ascontiguousarray(small))
            np.multiply(small, np.float32(1.0 / 255.0), out=out[k, 0])
        return out

    def _describe(self, frames: list[np.ndarray]) -> np.ndarray:
        x = self.preprocess(frames)  # validates the frames before anything is loaded
        run = self._load()
        raw = np.asarray(run(x), np.float32).reshape(len(frames), -1)
        if raw.shape[1] != DIM:
            raise DataError(
                f"calc weights {self.source}: the model gives {raw.shape[1]} values, expected {DIM}"
            )
        norm = np.maximum(np.linalg.norm(raw, axis=1, keepdims=True), np.float32(1e-12))
        return raw / norm

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """Descriptor of one ``(h, w) uint8`` frame → ``(1064,) float32``, unit length."""
        return self._describe([frame])[0]

    def describe_batch(self, frames: Any) -> np.ndarray:
        """Descriptors of many frames → ``(n, 1064) float32`` (``config.batch`` per call)."""
        return describe_in_chunks(frames, self.config.batch, self._describe, DIM)


@dataclass(frozen=True)
class CalcRandomConfig(CalcConfig):
    """The untrained CALC network with the LCN input (issue 13's baseline)."""

    # the shipped untrained encoder (seed 0, LCN input; docs/models/calc_random.md) or a path.
    weights: str = "random"


@DESCRIPTORS.register("calc_random", CalcRandomConfig)
class CalcRandomDescriptor(CalcDescriptor):
    """Untrained CALC encoder, LCN input, seed 0: 1 064 L2-normalized values, cosine distance.

    The same network as ``calc`` with ``weights="random"``: He-normal initial weights of
    ``torch.manual_seed(0)`` (equal to a training run's ``val_init`` network with seed 0 and
    ``--input-norm lcn``), never trained. Shipped so that users can compare any trained model
    against its own untrained network (docs/results.md §7.4, §13).
    """
