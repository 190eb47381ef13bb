"""The learned map-difference mask (tubeloc.clean.learned, tubeloc.nn.diffmask): fixed seeds,
tiny synthetic data."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from tubeloc.clean.learned import N_FEATURES, mask_features, pair_features
from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker, map_difference
from tubeloc.errors import DataError

torch = pytest.importorskip("torch")


@pytest.fixture
def weights(tmp_path):
    """Random (seed 0) weights of a narrow net in the shipped format."""
    from tubeloc.nn.diffmask import DiffMaskNet, save_mask_net

    torch.manual_seed(0)
    path = tmp_path / "mask.pt"
    save_mask_net(path, DiffMaskNet(4), {"threshold": 0.5, "input_size": [80, 60]})
    return path


def test_features_shape_and_range(pair):
    f = pair_features(pair["query"], pair["reference"], MapDiffConfig(), (80, 60))
    assert f.shape == (N_FEATURES, 60, 80) and f.dtype == np.float32
    assert np.isfinite(f).all() and f[7:9].min() >= 0 and f[7:9].max() <= 4
    gray = pair_features(
        pair["query"][..., 1], pair["reference"][..., 1], MapDiffConfig(), (80, 60)
    )
    assert gray.shape == f.shape
    with pytest.raises(ValueError):
        mask_features(pair["query"], pair["query"], np.ones((3, 3), bool), f[0], f[0], (8, 8))


def test_net_shapes_and_gradients():
    from tubeloc.nn.diffmask import C_IN, DiffMaskNet, mask_loss

    torch.manual_seed(0)
    net = DiffMaskNet(4)
    x = torch.randn(2, C_IN, 30, 41)  # not a multiple of 8: padded inside
    out = net(x)
    assert out.shape == (2, 1, 30, 41)
    mask_loss(out, torch.zeros_like(out)).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


def test_training_step_decreases_loss_on_a_tiny_batch():
    from tubeloc.nn.diffmask import C_IN, DiffMaskNet, train_step

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.random((4, C_IN, 24, 32), dtype=np.float32) * 0.2)
    y = torch.zeros(4, 1, 24, 32)
    for i in range(4):  # one box per sample, visible in the structure-difference channel
        r, c = 2 + 4 * i, 3 + 5 * i
        y[i, 0, r : r + 8, c : c + 10] = 1.0
    x[:, 7:8] += 2.0 * y
    net = DiffMaskNet(4)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = [train_step(net, opt, x, y) for _ in range(30)]
    assert losses[-1] < 0.75 * losses[0]


def test_learned_option_selects_the_network_path(pair, weights):
    threshold, _ = map_difference(pair["query"], pair["reference"], MapDiffConfig())
    cfg = MapDiffConfig(masker="learned", mask_weights=str(weights))
    learned, candidates = map_difference(pair["query"], pair["reference"], cfg)
    assert "network" in learned.ms and "network" not in threshold.ms
    assert learned.mask.shape == pair["query"].shape[:2] and learned.mask.dtype == bool
    assert candidates.dtype == np.uint8
    masker = MapDiffMasker(cfg)
    assert masker(pair["query"], pair["reference"]) is not None
    # the reference's known objects never enter the mask
    known = np.ones(pair["reference"].shape[:2], bool)
    result, _ = map_difference(pair["query"], pair["reference"], cfg, reference_mask=known)
    assert not result.mask.any()


def test_bad_weights_and_config_are_clear_errors(tmp_path, pair):
    from tubeloc.nn.diffmask import DiffMaskNet, load_mask_net, save_mask_net

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(DataError, match=r"junk\.pt"):
        load_mask_net(junk)
    other = tmp_path / "other.pt"
    torch.save({"format": "something else"}, other)
    with pytest.raises(DataError, match="not a map-difference mask"):
        load_mask_net(other)
    wrong = tmp_path / "wrong.pt"
    save_mask_net(wrong, DiffMaskNet(4), {"threshold": 0.5})
    payload = torch.load(wrong, weights_only=True)
    payload["meta"]["width"] = 8
    torch.save(payload, wrong)
    with pytest.raises(DataError, match="do not fit"):
        load_mask_net(wrong)
    with pytest.raises(DataError, match="not found"):
        map_difference(
            pair["query"],
            pair["reference"],
            MapDiffConfig(masker="learned", mask_weights=str(tmp_path / "none.pt")),
        )
    with pytest.raises(ValueError, match="masker"):
        MapDiffConfig(masker="magic")  # type: ignore[arg-type]


def test_missing_torch_names_the_extra(monkeypatch):
    from tubeloc.clean import learned

    monkeypatch.setitem(sys.modules, "torch", None)
    monkeypatch.setattr(learned, "_NETS", {})
    with pytest.raises(DataError, match=r"tubeloc\[inpaint\]"):
        learned.load_masker_net(None)


def test_shipped_weights_are_small_and_load():
    from tubeloc.nn.diffmask import load_mask_net, shipped_mask_weights

    path = shipped_mask_weights()
    if not path.is_file():
        pytest.skip("no shipped mapdiff_mask.pt")
    assert path.stat().st_size < 5 * 2**20
    _net, meta = load_mask_net(path)
    assert 0 < meta["threshold"] < 1 and len(meta["input_size"]) == 2
    assert meta["train_worlds"] and "world1000" not in meta["train_worlds"]


def test_cli_mask_model_option(tmp_path, weights, capsys):
    """``clean --mapdiff --mask-model learned`` runs with given weights; a bad weights file is
    a one-line runtime error (exit 1) before any frame; ``localize --clean-mask-model``
    takes the same."""
    from tubeloc.cli import main
    from tubeloc.synth.route import tiny_dataset

    data = tiny_dataset(tmp_path / "synth", size=(96, 72)).parent
    route = tmp_path / "m.tlmap"
    assert main(["map", "build", str(data / "reference"), "-o", str(route), "--methods", "nn"]) == 0
    query = data / "day_beyond"
    base = ["clean", str(query), "--route", str(route), "--mapdiff", "--mask-model", "learned"]
    out = tmp_path / "o"
    assert main([*base, "--mask-weights", str(weights), "-o", str(out), "--save-masks"]) == 0
    assert len(list((out / "masks").glob("*.png"))) == len(list(query.glob("*.png")))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"junk")
    capsys.readouterr()
    assert main([*base, "--mask-weights", str(junk), "-o", str(tmp_path / "o2")]) == 1
    assert "junk.pt" in capsys.readouterr().err
    lines = tmp_path / "loc.jsonl"
    loc = ["localize", str(route), str(query), "--method", "nn", "--clean", "mapdiff"]
    loc += ["--clean-mask-model", "learned", "--clean-mask-weights", str(weights)]
    assert main([*loc, "--out", str(lines)]) == 0
