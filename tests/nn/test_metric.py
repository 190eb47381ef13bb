"""The metric objective (deep.md §2b): negatives mask, InfoNCE, training and exact resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tubeloc.errors import ConfigError
from tubeloc.nn.train import TrainConfig, info_nce, negative_mask, train

TINY = {"batch": 4, "epochs": 3, "val_fraction": 0.25, "checkpoint_every": 2, "lr": 1e-3}


class Stop(Exception):
    pass


def test_negative_mask_excludes_the_route_neighbourhood_of_the_same_source() -> None:
    source = np.array([0, 0, 0, 1])
    position = np.array([0, 3, 20, 1])
    mask = negative_mask(source, position, radius=5)
    expected = np.array(
        [
            [False, False, True, True],  # 3 is within 5 of 0 on source 0; source 1 is not
            [False, False, True, True],
            [True, True, False, True],
            [True, True, True, False],
        ]
    )
    assert np.array_equal(mask, expected)
    assert not negative_mask(source, position, radius=0).diagonal().any()


def test_info_nce_prefers_aligned_pairs_and_ignores_masked_negatives() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.randn(6, 16, generator=g)
    all_neg = torch.from_numpy(~np.eye(6, dtype=bool))
    aligned = info_nce(a, a + 0.01 * torch.randn(6, 16, generator=g), all_neg, 0.1)
    shuffled = info_nce(a, a[torch.tensor([1, 2, 3, 4, 5, 0])], all_neg, 0.1)
    assert float(aligned) < 0.05 < float(shuffled)
    # a masked-out "negative" identical to the anchor does not count
    p = a.clone()
    p[1] = a[0]
    mask = all_neg.clone()
    mask[0, 1] = mask[1, 0] = False
    masked = info_nce(a, p, mask, 0.1)
    unmasked = info_nce(a, p, all_neg, 0.1)
    assert float(masked) < float(unmasked)
    # no usable negative at all: only the positive remains, loss 0
    none = torch.zeros(6, 6, dtype=torch.bool)
    assert float(info_nce(a, a[torch.tensor([1, 2, 3, 4, 5, 0])], none, 0.1)) == 0.0


def test_metric_config_values() -> None:
    with pytest.raises(ConfigError, match="objective"):
        TrainConfig(objective="triplet")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="hog_weight"):
        TrainConfig(objective="metric", hog_weight=-1.0)
    with pytest.raises(ConfigError, match="temperature"):
        TrainConfig(objective="metric", temperature=0.0)
    with pytest.raises(ConfigError, match="batch >= 2"):
        TrainConfig(objective="metric", batch=1)


@pytest.mark.slow
@pytest.mark.parametrize("hog_weight", [0.0, 0.1])
def test_metric_training_learns_and_resumes_bit_exactly(
    tiny_data, tmp_path: Path, hog_weight: float
) -> None:
    config = TrainConfig(
        **TINY, max_steps=8, objective="metric", hog_weight=hog_weight, input_norm="lcn"
    )
    losses: list[float] = []
    first = train(tiny_data, tmp_path / "a", config, callback=lambda s, v: losses.append(v))
    assert first.steps == 8 and all(np.isfinite(losses))
    assert "val_init" in first.history and first.history["val"]

    def interrupt(step: int, loss: float) -> None:
        if step == 5:
            raise Stop

    with pytest.raises(Stop):
        train(tiny_data, tmp_path / "b", config, callback=interrupt)
    train(tiny_data, tmp_path / "b", config, resume=True)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    for key in a:
        assert torch.equal(a[key], b[key]), key
    with pytest.raises(ConfigError, match="objective differ"):
        train(tiny_data, tmp_path / "b", TrainConfig(**TINY, max_steps=9), resume=True)


def test_conditions_preset_records_every_place_under_seven_conditions() -> None:
    from tubeloc.nn.data import TRAIN_PRESETS

    config = TRAIN_PRESETS["conditions"]()
    names = [t.name for t in config.traversals]
    assert names[0] == "reference" and len(names) == 7
    times = {t.condition.time for t in config.traversals}
    assert times == {"day", "dusk", "night"}
    assert any(t.condition.haze_distance < 50 for t in config.traversals)  # fog
    assert any(t.occluders.ahead for t in config.traversals)  # a busy street
    assert len({t.lateral_offset for t in config.traversals}) == 7


def test_hard_neighbours_lie_within_the_span_on_the_anchors_source() -> None:
    from tubeloc.nn.train import hard_neighbours

    # source 0: positions 0..29 seen twice; source 1: positions 0..29 once; source 2: one image
    source = np.array([0] * 60 + [1] * 30 + [2])
    position = np.concatenate([np.arange(30), np.arange(30), np.arange(30), [0]])
    anchors = np.array([0, 15, 29, 30 + 60 - 1, 65, 90])
    rng = np.random.default_rng(0)
    got = np.stack([hard_neighbours(source, position, anchors, (3, 10), rng) for _ in range(50)])
    for k, a in enumerate(anchors[:-1]):
        assert (source[got[:, k]] == source[a]).all()
        gap = np.abs(position[got[:, k]] - position[a])
        assert gap.min() >= 3 and gap.max() <= 10
    assert len(np.unique(position[got[:, 1]])) > 8  # both sides of 15 are drawn
    assert len(np.unique(got[:, 0])) > 8  # both recordings of a place are drawn
    # the lone image of source 2 has no neighbour: a random image instead, still a valid index
    assert ((got[:, -1] >= 0) & (got[:, -1] < len(source))).all()
    again = hard_neighbours(source, position, anchors, (3, 10), np.random.default_rng(0))
    assert np.array_equal(again, got[0])


def test_hard_negative_config_values() -> None:
    with pytest.raises(ConfigError, match="objective 'metric'"):
        TrainConfig(hard_negatives=2)
    with pytest.raises(ConfigError, match="batch/2"):
        TrainConfig(objective="metric", batch=8, hard_negatives=5)
    with pytest.raises(ConfigError, match="exceed exclude_radius"):
        TrainConfig(objective="metric", hard_negatives=4, hard_range=(3, 10))
    with pytest.raises(ConfigError, match="1 <= min <= max"):
        TrainConfig(objective="metric", hard_negatives=4, exclude_radius=0, hard_range=(5, 2))
    with pytest.raises(ConfigError, match="val_every"):
        TrainConfig(val_every=-1)
    ok = TrainConfig(objective="metric", batch=8, hard_negatives=3, exclude_radius=2)
    assert ok.fresh == 5


@pytest.mark.slow
def test_hard_negative_training_validates_every_few_steps_and_resumes_bit_exactly(
    tiny_data, tmp_path: Path
) -> None:
    settings = {**TINY, "batch": 6, "epochs": 4, "max_steps": 8}
    config = TrainConfig(
        **settings,
        objective="metric",
        input_norm="lcn",
        hard_negatives=2,
        exclude_radius=0,
        hard_range=(1, 3),
        val_every=4,
    )
    first = train(tiny_data, tmp_path / "a", config)
    # 24 training images, 4 fresh per step: 6 steps an epoch; validated at 4, 6 (epoch), 8
    assert [v["step"] for v in first.history["val"]] == [4, 6, 8]
    assert all(np.isfinite(v["recall_at_1"]) for v in first.history["val"])

    def interrupt(step: int, loss: float) -> None:
        if step == 5:
            raise Stop

    with pytest.raises(Stop):
        train(tiny_data, tmp_path / "b", config, callback=interrupt)
    second = train(tiny_data, tmp_path / "b", config, resume=True)
    recalls = [(v["step"], v["recall_at_1"]) for v in first.history["val"]]
    assert [(v["step"], v["recall_at_1"]) for v in second.history["val"]] == recalls
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    for key in a:
        assert torch.equal(a[key], b[key]), key
    # the hard negatives change what is learned (same seed, without them)
    plain = TrainConfig(**settings, objective="metric", input_norm="lcn", exclude_radius=0)
    c = train(tiny_data, tmp_path / "c", plain)
    cw = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=True)["model"]
    assert c.steps == 8 and not torch.equal(a["encoder.conv1.weight"], cw["encoder.conv1.weight"])


@pytest.mark.slow
def test_init_weights_start_the_encoder_from_a_file(tiny_data, tmp_path: Path) -> None:
    # calc_random is the seed-0 LCN network: a seed-1 run started from it validates at step 0
    # exactly as the fresh seed-0 run does
    settings = {**TINY, "max_steps": 1, "objective": "metric", "input_norm": "lcn"}
    fresh = train(tiny_data, tmp_path / "a", TrainConfig(**settings))
    tuned = train(
        tiny_data,
        tmp_path / "b",
        TrainConfig(**settings, seed=1, init_weights="random"),
    )
    assert tuned.history["val_init"] == fresh.history["val_init"]
    with pytest.raises(ConfigError, match="init_weights"):
        train(
            tiny_data,
            tmp_path / "d",
            TrainConfig(**{**settings, "input_norm": "none"}, init_weights="random"),
        )
