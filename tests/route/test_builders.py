"""The route-map builder registry: lookup, settings, one map per builder, a new builder plugs in."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tubeloc.errors import ConfigError
from tubeloc.io.frames import open_source
from tubeloc.match import create_matcher
from tubeloc.route.builders import (
    BUILDERS,
    build_config,
    build_maps,
    build_namespaces,
    builder_of,
    create_builder,
    fmpr_build_config,
)
from tubeloc.route.fmpr import FmprBuildConfig
from tubeloc.route.routemap import FrameTable, RouteMap


def test_registry_entries() -> None:
    assert {"descriptors", "fmpr"} <= set(BUILDERS.names())
    assert "fmpr_build" in build_namespaces()
    for name in BUILDERS.names():
        entry = BUILDERS.entry(name)
        assert entry.summary  # a docstring
        builder = create_builder(name)  # from defaults, no I/O
        assert isinstance(builder.config, entry.config_cls)
    with pytest.raises(
        ConfigError, match=r"unknown route-map builder 'nope' \(valid: descriptors, fmpr"
    ):
        BUILDERS.entry("nope")


def test_build_config_from_its_namespace() -> None:
    cfg = build_config("fmpr", {"fmpr_build": {"fps": 5.0}, "nn": {"x": 1}})
    assert isinstance(cfg, FmprBuildConfig)
    assert fmpr_build_config({"fmpr_build": {"fps": 5.0}}) == cfg
    assert build_config("fmpr") == FmprBuildConfig()
    with pytest.raises(ConfigError, match="fmpr_build"):
        build_config("fmpr", {"fmpr_build": {"bogus": 1}})
    assert build_config("descriptors", {"descriptors": {"ignored": 1}}) is not None  # no settings


def test_builder_of() -> None:
    assert builder_of(create_matcher("nn")) == "descriptors"
    assert builder_of(create_matcher("fmpr")) == "fmpr"


def _frames(n: int = 12) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.integers(0, 256, (n, 48, 64), dtype=np.uint8)


def test_plain_map_shared_and_timed() -> None:
    matchers = {"nn": create_matcher("nn"), "seqslam": create_matcher("seqslam")}
    timings: dict[str, list[float]] = {}
    ticks: list[int] = []
    maps = build_maps(
        open_source(_frames()), matchers, on_frame=lambda f: ticks.append(f.index), timings=timings
    )
    assert maps["nn"] is maps["seqslam"]  # one map with the union of the descriptors
    assert ticks == list(range(12))
    keys = {d.key for m in matchers.values() for d in m.descriptors}
    assert set(timings) == keys and all(len(v) == 12 for v in timings.values())
    assert set(maps["nn"].descriptor_sets) == keys


@dataclass(frozen=True)
class _EveryOtherConfig:
    """Settings of the toy builder."""

    step: int = 2  # keep every step-th reference frame (toy)


class _EveryOther:
    """Every ``step``-th reference frame's index, no descriptors (a toy)."""

    namespace = "every_other_build"

    def __init__(self, config: _EveryOtherConfig | None = None) -> None:
        self.config = config or _EveryOtherConfig()

    def build(self, reference, matchers, *, on_frame=None, timings=None):
        frames = [f for f in reference if f.index % self.config.step == 0]
        for f in frames:
            if on_frame is not None:
                on_frame(f)
        n = len(frames)
        table = FrameTable(
            np.array([f.index for f in frames]),
            [f.name for f in frames],
            np.zeros(n),
            np.full(n, np.nan),
            np.full(n, np.nan),
            ["unknown"] * n,
        )
        route = RouteMap(table)
        return {name: route for name in matchers}


@pytest.fixture
def toy_builder(monkeypatch: pytest.MonkeyPatch) -> None:
    """A toy builder: one class with a config and one registration line (undone after)."""
    monkeypatch.setattr(BUILDERS, "_entries", dict(BUILDERS._entries))
    BUILDERS.register("every_other", config=_EveryOtherConfig)(_EveryOther)


def test_a_new_builder_plugs_in(toy_builder: None) -> None:
    class Toy:
        builder = "every_other"

    assert "every_other_build" in build_namespaces()
    ticks: list[int] = []
    maps = build_maps(
        open_source(_frames()),
        {"nn": create_matcher("nn"), "toy": Toy()},
        {"every_other_build": {"step": 3}},
        on_frame=lambda f: ticks.append(f.index),
    )
    assert maps["toy"].frames.frame_index.tolist() == [0, 3, 6, 9]
    assert maps["nn"].n_frames == 12
    assert ticks == list(range(12))  # the progress ticks of the first builder only

    class Broken:
        builder = "nosuch"

    with pytest.raises(ConfigError, match="unknown route-map builder 'nosuch'"):
        build_maps(open_source(_frames()), {"b": Broken()})


def test_map_build_with_a_new_builder(toy_builder: None, tmp_path, monkeypatch, capsys) -> None:
    import json

    import cv2

    from tubeloc.cli import main
    from tubeloc.match import MATCHERS
    from tubeloc.match.nn import NNConfig, NNMatcher

    monkeypatch.setattr(MATCHERS, "_entries", dict(MATCHERS._entries))

    @MATCHERS.register("toy_nn", config=NNConfig)
    class ToyNN(NNMatcher):
        """NN on the toy builder's map (a toy)."""

        builder = "every_other"

    folder = tmp_path / "ref"
    folder.mkdir()
    for i, f in enumerate(_frames(9)):
        cv2.imwrite(str(folder / f"f{i}.png"), f)
    out = tmp_path / "toy.tlmap"
    argv = ["map", "build", str(folder), "-o", str(out), "--method", "every_other", "-q"]
    assert main([*argv, "--methods", "toy_nn", "--set", "every_other_build.step=4"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["method"] == "every_other" and printed["frames"] == 3
    assert RouteMap.load(out).frames.frame_index.tolist() == [0, 4, 8]
    assert main([*argv, "--overwrite"]) == 2  # the default fmpr does not use that map
    assert "none of --methods fmpr uses that route map" in capsys.readouterr().err
