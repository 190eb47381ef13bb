"""World generation and rendering: determinism, contracts, content, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tubeloc.synth.conditions import ConditionConfig, Sensor, make_lighting
from tubeloc.synth.occluders import OccluderConfig, Occluders
from tubeloc.synth.render import Camera, Renderer
from tubeloc.synth.world import WorldConfig, build_world

SMALL = WorldConfig(texel=0.2)


def _frame(
    world, condition: ConditionConfig, z: float, seed: int = 1, size=(96, 72), occluders=None
) -> np.ndarray:
    renderer = Renderer(world, *size, view_distance=100.0)
    lighting = make_lighting(condition, seed)
    rgb, depth = renderer.render(Camera(1.75, z), lighting, occluders)
    assert rgb.shape == (3, size[1], size[0]) and rgb.dtype == np.float32
    assert depth.shape == (size[1], size[0]) and np.isfinite(rgb).all()
    return Sensor(size[0], size[1], condition, lighting, seed).develop(rgb, 0)


@pytest.fixture(scope="module")
def world():
    return build_world(SMALL, -20.0, 200.0, seed=5)


def test_same_seed_same_frame_other_seed_differs(world) -> None:
    day = ConditionConfig()
    a = _frame(world, day, 30.0)
    b = _frame(build_world(SMALL, -20.0, 200.0, seed=5), day, 30.0)
    assert a.dtype == np.uint8 and a.shape == (72, 96, 3)
    np.testing.assert_array_equal(a, b)
    c = _frame(build_world(SMALL, -20.0, 200.0, seed=6), day, 30.0)
    assert np.abs(a.astype(int) - c).mean() > 5


def test_frame_has_sky_road_and_facades(world) -> None:
    renderer = Renderer(world, 96, 72, view_distance=100.0)
    _, depth = renderer.render(Camera(1.75, 40.0), make_lighting(ConditionConfig(), 0))
    top, bottom = depth[:10], depth[-10:]
    assert np.isinf(top[:, 40:56]).any()  # sky above the street
    assert np.isfinite(bottom).all() and bottom.max() < 10  # road close below the camera
    assert np.isfinite(depth[36, :5]).all() and depth[36, :5].max() < 40  # a facade at the edge


def test_moving_changes_the_view_and_night_is_darker(world) -> None:
    day = ConditionConfig(noise=0.0)
    a, b = _frame(world, day, 30.0), _frame(world, day, 34.0)
    assert np.abs(a.astype(int) - b).mean() > 3
    night = _frame(world, ConditionConfig(time="night", noise=0.0), 30.0)
    assert night.mean() < a.mean()
    assert night[:8].mean() < 0.5 * a[:8].mean()  # the sky above the street


def test_occluders_differ_per_seed_and_appear(world) -> None:
    cfg = OccluderConfig(parked_per_100m=20.0, oncoming_per_minute=30.0, ahead=True)
    occ = [Occluders(cfg, (0.0, 100.0), 20.0, 3.5, world.crossings, s) for s in (1, 2)]
    boxes = [o.at(3.0, 30.0, 1.75) for o in occ]
    assert len(boxes[0].bounds) > 0
    assert not np.array_equal(boxes[0].bounds, boxes[1].bounds)
    plain = _frame(world, ConditionConfig(noise=0.0), 30.0)
    busy = _frame(world, ConditionConfig(noise=0.0), 30.0, occluders=boxes[0])
    assert np.abs(plain.astype(int) - busy).mean() > 1  # the car ahead at least


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="z_end"):
        build_world(SMALL, 10.0, 5.0, seed=0)
    with pytest.raises(ValueError, match="texel"):
        WorldConfig(texel=0.0)
    with pytest.raises(ValueError, match="time must be one of"):
        ConditionConfig(time="noon")  # type: ignore[arg-type]
    world = build_world(SMALL, 0.0, 50.0, seed=0)
    with pytest.raises(ValueError, match="at least 8 x 8"):
        Renderer(world, 4, 4)
    lighting = make_lighting(ConditionConfig(), 0)
    with pytest.raises(ValueError, match="expected radiance of shape"):
        Sensor(16, 16, ConditionConfig(), lighting, 0).develop(np.zeros((3, 8, 8), np.float32), 0)
