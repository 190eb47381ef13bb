"""The generic ``onnx`` descriptor: declared input, normalization, layout, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from tubeloc.describe import DESCRIPTORS
from tubeloc.errors import ConfigError, DataError


def _flatten_model(path: Path, shape: list, batch: object = "n") -> Path:
    """A model that returns its input flattened (so the preprocessing is observable)."""
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [batch, *shape])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [batch, int(np.prod(shape))])
    node = helper.make_node("Flatten", ["x"], ["y"], axis=1)
    graph = helper.make_graph([node], "flat", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def _pool_model(path: Path, shape: list) -> Path:
    """Global average pool + flatten: one value per channel."""
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", *shape])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", shape[0]])
    nodes = [
        helper.make_node("GlobalAveragePool", ["x"], ["p"]),
        helper.make_node("Flatten", ["p"], ["y"], axis=1),
    ]
    graph = helper.make_graph(nodes, "pool", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_without_a_file_the_error_says_what_to_set() -> None:
    d = DESCRIPTORS.create("onnx")  # constructing reads nothing
    with pytest.raises(ConfigError, match=r"--set onnx.path=MODEL.onnx"):
        d.describe(np.zeros((48, 64), np.uint8))
    missing = DESCRIPTORS.create("onnx", path="/nonexistent/model.onnx")
    with pytest.raises(DataError, match="model file not found"):
        missing.describe(np.zeros((48, 64), np.uint8))


def test_unexpected_input_shape_names_both(tmp_path: Path) -> None:
    path = _flatten_model(tmp_path / "m.onnx", [3, 64, 64])
    d = DESCRIPTORS.create("onnx", path=str(path), input_size=(32, 32))
    with pytest.raises(
        DataError, match=r"input shape \['n', 3, 64, 64\], expected .*\(n, 3, 32, 32\)"
    ):
        d.describe(np.zeros((48, 64), np.uint8))
    gray = DESCRIPTORS.create(
        "onnx", path=str(path), input_size=(64, 64), channels="gray", mean=(0.5,), std=(0.25,)
    )
    with pytest.raises(DataError, match=r"\(n, 1, 64, 64\)"):
        gray.describe(np.zeros((48, 64), np.uint8))
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    with pytest.raises(DataError, match="not a loadable ONNX model"):
        DESCRIPTORS.create("onnx", path=str(tmp_path / "junk.onnx")).describe(
            np.zeros((8, 8), np.uint8)
        )


def test_normalization_and_rgb_replication(tmp_path: Path, rng: np.random.Generator) -> None:
    path = _flatten_model(tmp_path / "m.onnx", [3, 4, 6])
    mean, std = (0.1, 0.2, 0.3), (0.5, 0.25, 2.0)
    d = DESCRIPTORS.create(
        "onnx", path=str(path), input_size=(6, 4), mean=mean, std=std, normalize=False
    )
    frame = rng.integers(0, 256, (4, 6), dtype=np.uint8)
    got = d.describe(frame).reshape(3, 4, 6)
    for c in range(3):
        np.testing.assert_allclose(got[c], (frame / 255.0 - mean[c]) / std[c], rtol=1e-5)
    assert d.dim == 72


def test_gray_nhwc_and_l2_norm(tmp_path: Path, rng: np.random.Generator) -> None:
    path = _flatten_model(tmp_path / "m.onnx", [8, 8, 1])
    d = DESCRIPTORS.create(
        "onnx",
        path=str(path),
        input_size=(8, 8),
        channels="gray",
        layout="nhwc",
        mean=(0.0,),
        std=(1.0,),
    )
    frames = [rng.integers(0, 256, (16, 16), dtype=np.uint8) for _ in range(3)]
    batch = d.describe_batch(frames)
    assert batch.shape == (3, 64) and d.dim == 64
    np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(batch[1], d.describe(frames[1]), atol=1e-6)


def test_fixed_batch_model_runs_frame_by_frame(tmp_path: Path, rng: np.random.Generator) -> None:
    path = _pool_model(tmp_path / "p.onnx", [3, 16, 16])
    fixed = _flatten_model(tmp_path / "f.onnx", [3, 16, 16], batch=1)
    frames = [rng.integers(0, 256, (32, 32), dtype=np.uint8) for _ in range(3)]
    pooled = DESCRIPTORS.create("onnx", path=str(path), input_size=(16, 16))
    assert pooled.describe_batch(frames).shape == (3, 3)
    one = DESCRIPTORS.create("onnx", path=str(fixed), input_size=(16, 16), batch=8)
    out = one.describe_batch(frames)
    np.testing.assert_allclose(out[2], one.describe(frames[2]), atol=1e-6)


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match="mean needs 1 or 3"):
        DESCRIPTORS.create("onnx", mean=(0.1, 0.2))
    with pytest.raises(ConfigError, match="std must be non-zero"):
        DESCRIPTORS.create("onnx", std=(0.0,))
