"""The GENERATORS registry: every recipe is complete, consistent and cheap to import."""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tubeloc.errors import ConfigError
from tubeloc.inpaint.deep import WEIGHTS_DIR
from tubeloc.inpaint.generators import GENERATORS, GeneratorRecipe, Schedule
from tubeloc.inpaint.large import STRATEGIES

REPO = Path(__file__).resolve().parents[2]
NAMES = GENERATORS.names()


def test_the_shipped_generators() -> None:
    assert NAMES == ["deepgin", "mdfb"]
    with pytest.raises(ConfigError, match=r"deep inpainter 'lama' \(valid: deepgin, mdfb\)"):
        GENERATORS.create("lama")
    with pytest.raises(ConfigError, match=r"unknown config key deepgin\.nope"):
        GENERATORS.make_config("deepgin", {"nope": 1})


@pytest.mark.parametrize("name", NAMES)
def test_recipe_is_complete(name: str) -> None:
    entry = GENERATORS.entry(name)
    recipe = GENERATORS.create(name)  # from the config's defaults, no I/O
    assert isinstance(recipe, GeneratorRecipe) and recipe.name == name
    assert entry.summary and isinstance(recipe.config, entry.config_cls)
    fields = {f.name for f in dataclasses.fields(entry.config_cls)}
    assert set(recipe.summary_keys) <= fields and recipe.summary(dataclasses.asdict(recipe.config))
    weights = recipe.loss_weights()  # every λ has its default
    assert all(isinstance(v, float) for v in dataclasses.asdict(weights).values())
    assert isinstance(recipe.schedule, Schedule) and recipe.schedule.lr_g > 0
    assert recipe.native_size > 0
    if recipe.weights is not None:
        assert recipe.card is not None and (REPO / recipe.card).is_file()
        assert (WEIGHTS_DIR / recipe.weights).is_file()


@pytest.mark.parametrize("name", NAMES)
def test_networks_and_strategy(name: str) -> None:
    recipe = GENERATORS.create(name)
    with torch.device("meta"):  # full size, no memory
        net = recipe.build()
        disc = recipe.build_discriminator()
    assert net.config == recipe.config and int(net.multiple) >= 1
    assert callable(net.inpaint) and sum(p.numel() for p in disc.parameters()) > 0
    assert recipe.parameter_parts(net) is not None
    picked = recipe.auto_strategy(1024, 256)
    assert picked is None or (picked[0] in STRATEGIES and picked[1])


@pytest.mark.parametrize("name", NAMES)
def test_schedule_starts_at_one_and_never_rises(name: str) -> None:
    recipe = GENERATORS.create(name)
    warmup, gan = recipe.schedule.warmup_epochs, recipe.schedule.gan_epochs
    factors = [recipe.lr_factor(e, warmup, gan) for e in range(int(warmup + gan) + 1)]
    assert factors[0] == 1.0 and all(0.0 <= f <= 1.0 for f in factors)
    assert all(a >= b for a, b in itertools.pairwise(factors))


def test_listing_generators_imports_no_torch() -> None:
    code = (
        "import sys; from tubeloc.inpaint.generators import GENERATORS; "
        "from tubeloc.inpaint.api import model_names; model_names(); "
        "GENERATORS.create('mdfb'); assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
