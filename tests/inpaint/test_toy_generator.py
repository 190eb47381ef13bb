"""A third generator touches one new file: ``toy_generator.py`` registers ``toy`` and this test
runs it through the registry listing, ``inpaint()`` with every large-image strategy, the
``inpaint run`` command, both training phases of ``tubeloc train inpaint`` and ONNX export —
with no change anywhere in tubeloc."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest
import torch

from tubeloc.cli import main
from tubeloc.inpaint.api import STRATEGY_NAMES, inpaint, make_inpainter, model_names
from tubeloc.inpaint.deep import build, checkpoint_dict, load_inpainter
from tubeloc.inpaint.export import export_onnx
from tubeloc.inpaint.generators import GENERATORS
from tubeloc.inpaint.large import choose_strategy
from tubeloc.inpaint.masks import generate

TOY = Path(__file__).with_name("toy_generator.py")


@pytest.fixture(scope="module")
def toy(plugin) -> Iterator[ModuleType]:
    """The toy module, imported (it registers ``toy``) for this module's tests only."""
    with plugin(TOY, GENERATORS, "toy") as module:
        yield module


@pytest.fixture(scope="module")
def weights(toy: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("toy") / "toy.pt"
    torch.save(checkpoint_dict("toy", build("toy"), {"train_size": 32}), path)
    return path


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), 3)
    return (cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX)).astype(np.uint8)


def test_the_registry_and_the_cli_list_it(toy: ModuleType, capsys) -> None:
    assert "toy" in GENERATORS.names() and model_names()[-1] == "toy"
    assert main(["list", "generators"]) == 0
    out = capsys.readouterr().out
    assert "toy: Toy generator for the tests" in out and "toy.width = 8" in out
    assert main(["train", "inpaint", "--model", "toy", "--print-params"]) == 0
    out = capsys.readouterr().out
    assert "toy generator: " in out and "toy discriminator: " in out


def test_inpaint_with_every_strategy(toy: ModuleType, weights: Path) -> None:
    rng = np.random.default_rng(1)
    image = _image(70, 90)
    mask = generate("rect", 70, 90, rng) | generate("freeform", 70, 90, rng)
    for strategy in STRATEGY_NAMES:
        out = inpaint(image, mask, model="toy", weights=weights, strategy=strategy)
        assert out.shape == image.shape and out.dtype == np.uint8, strategy
        assert np.array_equal(out[~mask], image[~mask]), strategy
        assert not np.array_equal(out[mask], image[mask]), strategy
    inpainter = make_inpainter("toy", weights=weights)
    assert inpainter.name == "toy" and inpainter.native_size == 32 and inpainter.multiple == 2
    # no auto_strategy in the recipe: the generic choice for a large image
    assert choose_strategy(inpainter, 200, 200, mask=np.ones((200, 200), bool)) == "resize"


def test_inpaint_run_command(toy: ModuleType, weights: Path, tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "im.png"), _image(40, 48))
    hole = np.zeros((40, 48), np.uint8)
    hole[10:25, 12:30] = 255
    cv2.imwrite(str(tmp_path / "m.png"), hole)
    out = tmp_path / "out.png"
    args = ["inpaint", "run", str(tmp_path / "im.png"), "--mask", str(tmp_path / "m.png")]
    assert main([*args, "-o", str(out), "--model", "toy", "--weights", str(weights)]) == 0
    result, source = cv2.imread(str(out)), cv2.imread(str(tmp_path / "im.png"))
    assert np.array_equal(result[hole == 0], source[hole == 0])


@pytest.mark.slow
def test_train_both_phases_then_export(toy: ModuleType, tmp_path: Path, capsys) -> None:
    data = tmp_path / "images"
    data.mkdir()
    for i in range(3):
        cv2.imwrite(str(data / f"{i}.png"), _image(48, 48, seed=i))
    run = tmp_path / "run"
    # the recipe's schedule: 1 warm-up epoch + 1 GAN epoch, one step each
    args = ["train", "inpaint", "--model", "toy", "--data", str(data), "--out", str(run)]
    args += ["--size", "32", "--batch", "1", "--steps-per-epoch", "1"]
    assert main([*args, "--set", "train.val_images=0", "--set", "loss.adv=0.1"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["step"] == 2 and summary["phase"] == "gan"
    assert {"d", "adv", "l1", "g"} <= set(summary)
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [e["phase"] for e in log] == ["warmup", "gan"] and "adv" not in log[0]
    resolved = json.loads((run / "config.json").read_text())
    assert resolved["train"]["lr_g"] == 1e-3 and resolved["model"] == {"width": 8}
    trained = load_inpainter("toy", run / "model.pt")
    assert trained.native_size == 32 and "toy width=8 32px step 2" in trained.description
    result = export_onnx("toy", run / "model.pt", tmp_path / "toy.onnx", size=32)
    assert result["max_abs_diff"] < 1e-4 and (tmp_path / "toy.onnx").is_file()
