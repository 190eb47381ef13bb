"""The ``calc`` descriptor plug-in: lazy loading, both backends, batch = streaming, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tubeloc.describe import DESCRIPTORS
from tubeloc.errors import ConfigError, DataError


@pytest.fixture
def encoder_file(tmp_path: Path) -> Path:
    from tubeloc.nn.calc import CalcEncoder
    from tubeloc.nn.weights import save_encoder

    torch.manual_seed(3)
    return save_encoder(tmp_path / "enc.pt", CalcEncoder(), {"test": True}, overwrite=False)


@pytest.fixture
def frames(rng: np.random.Generator) -> list[np.ndarray]:
    return [rng.integers(0, 256, (240, 320), dtype=np.uint8) for _ in range(5)]


def test_constructor_reads_nothing(tmp_path: Path) -> None:
    d = DESCRIPTORS.create("calc", weights=str(tmp_path / "missing.pt"))
    assert d.dim == 1064 and d.metric == "cosine"
    with pytest.raises(DataError, match="no such file"):
        d.describe(np.zeros((120, 160), np.uint8))


def test_backends_agree_and_batch_equals_streaming(encoder_file: Path, frames) -> None:
    ort_d = DESCRIPTORS.create("calc", weights=str(encoder_file), backend="onnxruntime", batch=2)
    torch_d = DESCRIPTORS.create("calc", weights=str(encoder_file), backend="torch")
    batch = ort_d.describe_batch(frames)
    assert batch.shape == (5, 1064) and batch.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, rtol=1e-5)
    stream = np.stack([ort_d.describe(f) for f in frames])
    np.testing.assert_allclose(batch, stream, atol=1e-5)
    np.testing.assert_allclose(torch_d.describe_batch(frames), batch, atol=1e-4)
    assert ort_d.describe_query(frames[0]).shape == (1, 1064)
    dist = ort_d.distances(ort_d.describe_query(frames[0]), batch)
    assert dist.shape == (5,) and int(np.argmin(dist)) == 0 and abs(float(dist[0])) < 1e-5


def test_onnx_weights_file(encoder_file: Path, frames, tmp_path: Path) -> None:
    from tubeloc.nn.export import export_onnx
    from tubeloc.nn.weights import load_encoder

    encoder, _ = load_encoder(encoder_file)
    onnx_path = export_onnx(encoder, tmp_path / "enc.onnx")
    a = DESCRIPTORS.create("calc", weights=str(onnx_path)).describe_batch(frames)
    b = DESCRIPTORS.create("calc", weights=str(encoder_file), backend="torch").describe_batch(
        frames
    )
    np.testing.assert_allclose(a, b, atol=1e-4)
    with pytest.raises(ConfigError, match=r"needs \.pt weights"):
        DESCRIPTORS.create("calc", weights=str(onnx_path), backend="torch").describe(frames[0])


def test_wrong_architecture_is_named(tmp_path: Path) -> None:
    from tubeloc.nn.calc import CalcEncoder

    state = {k: v.clone() for k, v in CalcEncoder().state_dict().items()}
    state["conv1.weight"] = torch.zeros(32, 1, 5, 5)
    path = tmp_path / "other.pt"
    torch.save(state, path)
    d = DESCRIPTORS.create("calc", weights=str(path), backend="torch")
    with pytest.raises(DataError, match=r"conv1\.weight has shape \(32, 1, 5, 5\), expected"):
        d.describe(np.zeros((120, 160), np.uint8))
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(DataError, match="unreadable torch weights file"):
        DESCRIPTORS.create("calc", weights=str(tmp_path / "junk.pt")).describe(
            np.zeros((120, 160), np.uint8)
        )


def test_bad_frames_and_config() -> None:
    d = DESCRIPTORS.create("calc")
    with pytest.raises(ValueError, match="uint8"):
        d.describe(np.zeros((120, 160), np.float32))
    with pytest.raises(ConfigError):
        DESCRIPTORS.create("calc", backend="tensorflow")
    with pytest.raises(ConfigError, match="valid"):
        DESCRIPTORS.create("calc", weight="ours")


@pytest.mark.parametrize("name", ["ours", "warp", "random", "metric"])
def test_shipped_models_load_and_separate_places(name: str, rng: np.random.Generator) -> None:
    from tubeloc.nn.weights import weights_dir

    if not (weights_dir() / f"calc_{name}.onnx").is_file():
        pytest.fail(f"shipped model calc_{name} is missing")
    d = DESCRIPTORS.create("calc", weights=name)
    import cv2

    base = [cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (9, 9), 3)]
    base.append(cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (9, 9), 3))
    refs = d.describe_batch(base)
    darker = (base[0] * 0.7).astype(np.uint8)
    dist = d.distances(d.describe_query(darker), refs)
    assert dist[0] < dist[1]  # the darker copy is nearer its own place


def test_calc_runs_in_the_nn_matcher(encoder_file: Path, frames) -> None:
    from tubeloc.match import create_matcher

    matcher = create_matcher("nn", {"nn": {"descriptor": "calc"}})
    assert matcher.descriptor.name == "calc"
    assert matcher.descriptor.config.weights == "ours"
    custom = create_matcher(
        "nn", {"nn": {"descriptor": "calc"}, "calc": {"weights": str(encoder_file)}}
    )
    refs = custom.descriptor.describe_batch(frames)
    query = custom.descriptor.describe_query(frames[2])
    assert int(np.argmin(custom.descriptor.distances(query, refs))) == 2


@pytest.mark.slow
def test_calc_in_the_eval_harness(encoder_file: Path, tmp_path: Path) -> None:
    """``evaluate`` with ``nn.descriptor=calc`` on a tiny synthetic route (day vs. night)."""
    from tubeloc.eval.run import evaluate
    from tubeloc.io.dataset import load_manifest
    from tubeloc.io.frames import SourceOptions
    from tubeloc.synth.route import tiny_dataset

    dataset = load_manifest(tiny_dataset(tmp_path / "synth", size=(160, 120)))
    ref = dataset.open("reference")
    query = dataset.open("night_stops", SourceOptions(stop=30))
    gt = dataset.ground_truth(dataset.pair("reference", "night_stops"), ref, query)
    result = evaluate(
        ref,
        query,
        gt,
        ["nn"],
        overrides={"nn": {"descriptor": "calc"}, "calc": {"weights": str(encoder_file)}},
        tolerances=(5,),
        plots=False,
    )
    entry = result.metrics["methods"]["nn"]
    assert 0.0 <= entry["f1_max"]["5"] <= 1.0


def test_equalize_option_changes_dark_frames_only_through_contrast(
    encoder_file: Path, rng: np.random.Generator
) -> None:
    import cv2

    plain = DESCRIPTORS.create("calc", weights=str(encoder_file))
    eq = DESCRIPTORS.create("calc", weights=str(encoder_file), equalize=True)
    frame = cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (7, 7), 2)
    dark = (frame * 0.2).astype(np.uint8)
    # equalized, a dark copy looks like the original: nearer to it than without equalizing
    d_eq = eq.distances(eq.describe_query(dark), eq.describe(frame)[None])[0]
    d_plain = plain.distances(plain.describe_query(dark), plain.describe(frame)[None])[0]
    assert d_eq < d_plain
    assert eq.key != plain.key


def test_int8_precision_is_for_shipped_models_only(encoder_file: Path) -> None:
    with pytest.raises(ConfigError, match="int8"):
        DESCRIPTORS.create("calc", weights=str(encoder_file), precision="int8").describe(
            np.zeros((120, 160), np.uint8)
        )
    with pytest.raises(ConfigError, match="int8"):
        DESCRIPTORS.create("calc", backend="torch", precision="int8").describe(
            np.zeros((120, 160), np.uint8)
        )
    with pytest.raises(ConfigError):
        DESCRIPTORS.create("calc", precision="fp16")


@pytest.mark.parametrize("name", ["ours", "warp", "random", "metric"])
def test_shipped_int8_models_agree_with_fp32(name: str, rng: np.random.Generator) -> None:
    import cv2

    frames = [
        cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (9, 9), 3)
        for _ in range(4)
    ]
    fp32 = DESCRIPTORS.create("calc", weights=name).describe_batch(frames)
    int8 = DESCRIPTORS.create("calc", weights=name, precision="int8").describe_batch(frames)
    cos = (fp32 * int8).sum(axis=1)
    assert cos.min() > 0.99, cos
    assert not np.array_equal(fp32, int8)  # really the other model


def test_calc_random_is_the_untrained_seed0_lcn_network_of_a_training_run(
    rng: np.random.Generator,
) -> None:
    import torch

    from tubeloc.nn.calc import CalcAutoencoder
    from tubeloc.nn.weights import load_encoder, weights_dir

    encoder, meta = load_encoder(weights_dir() / "calc_random.pt")
    assert meta["untrained"] is True and meta["seed"] == 0
    assert encoder.input_norm == "lcn"
    torch.manual_seed(0)  # what tubeloc.nn.train does before building the model (seed 0)
    fresh = CalcAutoencoder(input_norm="lcn").encoder.state_dict()
    shipped = encoder.state_dict()
    assert shipped.keys() == fresh.keys()
    for key in fresh:
        assert torch.equal(shipped[key], fresh[key]), key
    frames = [rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(3)]
    named = DESCRIPTORS.create("calc_random").describe_batch(frames)
    by_weights = DESCRIPTORS.create("calc", weights="random").describe_batch(frames)
    assert np.array_equal(named, by_weights)
    assert not np.allclose(named, DESCRIPTORS.create("calc").describe_batch(frames), atol=1e-3)
