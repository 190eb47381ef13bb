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
