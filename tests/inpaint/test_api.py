"""The Python API ``inpaint()``: exact valid pixels for every model, strategy, dtype and size."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.api import STRATEGY_NAMES, inpaint, make_inpainter
from tubeloc.inpaint.masks import generate


@pytest.mark.parametrize("strategy", STRATEGY_NAMES)
@pytest.mark.parametrize("size", [(17, 23), (64, 64), (255, 129)])
@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
def test_fake_deep_every_strategy_exact(strategy, size, dtype, make_fake, rng) -> None:
    h, w = size
    image = rng.random((h, w, 3))
    image = (image * 255).astype(np.uint8) if dtype == np.uint8 else image.astype(dtype)
    mask = generate("freeform", h, w, rng) | generate("rect", h, w, rng)
    out = inpaint(image, mask, model=make_fake(native_size=64, multiple=8), strategy=strategy)
    assert out.dtype == image.dtype and out.shape == image.shape
    assert np.array_equal(out[~mask], image[~mask])


@pytest.mark.slow
@pytest.mark.parametrize("strategy", STRATEGY_NAMES)
def test_1024_every_strategy(strategy, make_fake, rng) -> None:
    image = (rng.random((1024, 1024, 3)) * 255).astype(np.uint8)
    mask = generate("ca", 1024, 1024, rng)
    for model in (make_fake("deepgin", 256, 8), make_fake("mdfb", 256, 4)):
        out = inpaint(image, mask, model=model, strategy=strategy)
        assert np.array_equal(out[~mask], image[~mask])
        assert (out[mask] != image[mask]).any()


@pytest.mark.parametrize("model", ["telea", "ns", "biharmonic"])
def test_classical_by_name(model: str, rng) -> None:
    image = (rng.random((33, 41, 3)) * 255).astype(np.uint8)
    mask = generate("rect", 33, 41, rng)
    out = inpaint(image, mask, model=model)
    assert np.array_equal(out[~mask], image[~mask])
    assert inpaint(image, mask, model=model, strategy="tile", tile=16).shape == image.shape


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    h=st.integers(2, 40),
    w=st.integers(2, 40),
    strategy=st.sampled_from(STRATEGY_NAMES),
)
def test_property_composite_exact(seed: int, h: int, w: int, strategy: str) -> None:
    rng = np.random.default_rng(seed)
    image = rng.random((h, w, 3)).astype(np.float32)
    mask = rng.random((h, w)) > 0.7
    out = inpaint(image, mask, model="telea", strategy=strategy)
    assert np.array_equal(out[~mask], image[~mask])


def test_gray_and_mask_images(rng) -> None:
    gray = (rng.random((20, 30)) * 255).astype(np.uint8)
    mask_u8 = np.zeros((20, 30), np.uint8)
    mask_u8[5:10, 5:12] = 255  # a mask image: white = hole
    out = inpaint(gray, mask_u8, model="ns")
    assert out.shape == gray.shape and out.dtype == np.uint8
    hole = mask_u8 > 0
    assert np.array_equal(out[~hole], gray[~hole])
    assert np.array_equal(inpaint(gray, np.zeros((20, 30), bool)), gray)


def test_errors(rng, tmp_path: Path) -> None:
    image = rng.random((16, 16, 3)).astype(np.float32)
    mask = np.zeros((16, 16), bool)
    mask[4:8, 4:8] = True
    with pytest.raises(ValueError, match="mask is 8×16 but the image is 16×16"):
        inpaint(image, mask[:, :8])
    with pytest.raises(ConfigError, match="unknown strategy"):
        inpaint(image, mask, strategy="zoom")
    with pytest.raises(ConfigError, match="unknown inpainting model"):
        inpaint(image, mask, model="lama")
    with pytest.raises(ConfigError, match="unknown config key"):
        inpaint(image, mask, model="telea", strategy="crop", radius=3, tile=4)
    with pytest.raises(ValueError, match="uint8 or float"):
        inpaint(image.astype(np.int16), mask)
    with pytest.raises(ValueError, match="RGB"):
        inpaint(np.zeros((16, 16, 4), np.uint8), mask)
    with pytest.raises(ConfigError, match="takes no weights"):
        make_inpainter("telea", weights="w.pt")
    with pytest.raises((DataError, ConfigError)):
        inpaint(image, mask, model="deepgin", weights=tmp_path / "missing.pt")


def test_a_strategy_registered_later_is_listed_and_used(make_fake, rng) -> None:
    """The valid strategies are read from the registry at call time (a plug-in needs no edit of
    a name list)."""
    from dataclasses import dataclass

    from tubeloc.inpaint.api import check_strategy, strategy_names
    from tubeloc.inpaint.large import STRATEGIES

    @dataclass(frozen=True)
    class KeepConfig:
        """No settings."""

    calls: list[tuple[int, int]] = []

    class Keep:
        """Returns the image unchanged (the test sees it was called)."""

        def __init__(self, config: KeepConfig) -> None:
            self.config = config

        def __call__(self, inpainter, image, hole):
            calls.append(hole.shape)
            return image

    STRATEGIES.register("keep_test", KeepConfig)(Keep)
    try:
        assert strategy_names()[-1] == "keep_test" and "keep_test" not in STRATEGY_NAMES
        check_strategy("keep_test")
        image = (rng.random((20, 30, 3)) * 255).astype(np.uint8)
        mask = generate("rect", 20, 30, rng)
        fake = make_fake(native_size=64, multiple=8)
        out = inpaint(image, mask, model=fake, strategy="keep_test")
        assert calls == [(20, 30)] and np.array_equal(out, image)
    finally:
        STRATEGIES._entries.pop("keep_test", None)  # the registry has no public unregister
    with pytest.raises(ConfigError, match="unknown strategy 'keep_test'"):
        check_strategy("keep_test")
