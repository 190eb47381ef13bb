"""Large-image strategies: sub-sampling, tiles, resize, crop, padding, auto."""

from __future__ import annotations

import itertools
import logging

import numpy as np
import pytest

from tubeloc.inpaint.large import (
    STRATEGIES,
    blob_boxes,
    choose_strategy,
    pixel_shuffle,
    pixel_unshuffle,
    tile_starts,
)

NAMES = ("direct", "subsample", "tile", "resize", "crop")


def _case(rng: np.random.Generator, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    image = rng.random((h, w, 3)).astype(np.float32)
    mask = np.zeros((h, w), bool)
    mask[h // 4 : h // 2, w // 3 : w // 3 + max(1, w // 5)] = True
    mask[-3:, -4:] = True  # a blob touching the corner
    return image, mask


def test_pixel_unshuffle_roundtrip_and_layout(rng: np.random.Generator) -> None:
    x = rng.random((12, 18, 3))
    subs = pixel_unshuffle(x, 3)
    assert subs.shape == (9, 4, 6, 3)
    assert np.array_equal(subs[1 * 3 + 2], x[1::3, 2::3])  # sub-image a·k + b = [a::k, b::k]
    assert np.array_equal(pixel_shuffle(subs, 3), x)
    m = rng.random((8, 8)) > 0.5
    assert np.array_equal(pixel_shuffle(pixel_unshuffle(m, 2), 2), m)
    with pytest.raises(ValueError, match="divisible"):
        pixel_unshuffle(x, 5)


def test_tile_starts_cover() -> None:
    assert tile_starts(1024, 512, 0) == [0, 512]  # MDFB: four 512 tiles for 1024
    assert tile_starts(300, 512, 0) == [0]
    starts = tile_starts(1000, 256, 32)
    assert starts[0] == 0 and starts[-1] == 1000 - 256
    assert all(b - a <= 256 - 32 for a, b in itertools.pairwise(starts))


def test_blob_boxes_disjoint_and_cover() -> None:
    mask = np.zeros((100, 100), bool)
    mask[10:15, 10:15] = True
    mask[18:22, 18:22] = True  # close: merged with the first
    mask[80:90, 80:90] = True
    boxes = blob_boxes(mask, margin=5)
    assert len(boxes) == 2
    covered = np.zeros_like(mask, int)
    for t, le, b, r in boxes:
        covered[t:b, le:r] += 1
    assert covered.max() == 1 and (covered[mask] == 1).all()


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("size", [(31, 47), (64, 64), (130, 97), (1024, 1024)])
def test_valid_pixels_exact(name: str, size: tuple[int, int], make_fake, rng) -> None:
    fake = make_fake(native_size=64, multiple=8)
    image, mask = _case(rng, *size)
    out = STRATEGIES.create(name)(fake, image, mask)
    assert out.shape == image.shape and out.dtype == np.float32
    assert np.array_equal(out[~mask], image[~mask])
    assert not np.array_equal(out[mask], image[mask])  # the hole was filled
    assert fake.calls, "the inpainter was never called"


def test_subsample_makes_k2_native_images(make_fake, rng) -> None:
    fake = make_fake(native_size=256, multiple=8)
    image, mask = _case(rng, 1024, 1024)
    STRATEGIES.create("subsample")(fake, image, mask)
    assert sum(c[0] for c in fake.calls) == 16 and {c[1:3] for c in fake.calls} == {(256, 256)}
    fake.calls.clear()
    STRATEGIES.create("subsample", factor=2)(fake, image, mask)
    assert sum(c[0] for c in fake.calls) == 4 and fake.calls[0][1:3] == (512, 512)


def test_tile_1024_is_four_512_tiles(make_fake, rng) -> None:
    fake = make_fake(native_size=512, multiple=8)
    image = rng.random((1024, 1024, 3)).astype(np.float32)
    mask = np.zeros((1024, 1024), bool)
    mask[500:530, 500:530] = True  # touches all four quadrants
    STRATEGIES.create("tile")(fake, image, mask)
    assert sum(c[0] for c in fake.calls) == 4 and fake.calls[0][1:3] == (512, 512)
    fake.calls.clear()
    mask[:] = False
    mask[10:20, 10:20] = True  # only one tile holds a hole
    STRATEGIES.create("tile")(fake, image, mask)
    assert sum(c[0] for c in fake.calls) == 1


def test_resize_and_crop_sizes(make_fake, rng) -> None:
    fake = make_fake(native_size=64, multiple=8)
    image, mask = _case(rng, 300, 200)
    STRATEGIES.create("resize")(fake, image, mask)
    assert fake.calls == [(1, 64, 48, 3)]  # long side 64 (43 padded to 48)
    fake.calls.clear()
    small = np.zeros((300, 200), bool)
    small[100:110, 50:60] = True
    STRATEGIES.create("crop", margin=8)(fake, image, small)
    assert fake.calls == [(1, 32, 32, 3)]  # 10 + 2·8 = 26, padded to 32


def test_empty_mask_and_bad_options(make_fake, rng) -> None:
    image, _ = _case(rng, 40, 40)
    for name in NAMES:
        out = STRATEGIES.create(name)(make_fake(), image, np.zeros((40, 40), bool))
        assert np.array_equal(out, image)
    with pytest.raises(ValueError, match="overlap"):
        STRATEGIES.create("tile", tile=64, overlap=64)
    with pytest.raises(ValueError):
        STRATEGIES.create("crop", margin=-1)


def test_choose_strategy(make_fake, caplog) -> None:
    from tubeloc.inpaint.classical import CLASSICAL

    caplog.set_level(logging.INFO, logger="tubeloc")
    assert choose_strategy(CLASSICAL.create("telea"), 2000, 2000) == "direct"
    assert choose_strategy(make_fake("deepgin", 256), 1024, 1024) == "subsample"
    assert choose_strategy(make_fake("deepgin", 256), 300, 300) == "direct"
    assert choose_strategy(make_fake("mdfb", 256), 512, 512) == "direct"
    assert choose_strategy(make_fake("mdfb", 256), 1024, 1024) == "tile"
    small = np.zeros((1000, 1000), bool)
    small[10:20, 10:20] = True
    assert choose_strategy(make_fake("other", 256), 1000, 1000, small) == "crop"
    assert (
        choose_strategy(make_fake("other", 256), 1000, 1000, np.ones((1000, 1000), bool))
        == "resize"
    )
    assert "strategy auto → tile" in caplog.text
