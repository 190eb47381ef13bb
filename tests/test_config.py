from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pytest

from tubeloc.config import (
    config_from_dict,
    config_to_dict,
    load_toml,
    merge_overrides,
    parse_overrides,
    replace_config,
)
from tubeloc.errors import ConfigError
from tubeloc.registry import Registry


@dataclass(frozen=True)
class Demo:
    size: tuple[int, int] = (64, 32)
    ds: int = 10
    v_min: float = 0.8
    window: Literal["causal", "centred"] = "causal"
    clahe: bool = False
    name: str = "x"
    limit: float | None = None


def test_defaults_and_string_coercion() -> None:
    cfg = config_from_dict(
        Demo,
        {
            "size": "64x48",
            "ds": "30",
            "v_min": "0.9",
            "clahe": "true",
            "window": "centred",
            "limit": "none",
        },
    )
    assert cfg == Demo(size=(64, 48), ds=30, v_min=0.9, window="centred", clahe=True, limit=None)
    assert config_from_dict(Demo, {"limit": "2.5"}).limit == 2.5


def test_unknown_key_lists_valid_keys() -> None:
    with pytest.raises(ConfigError, match=r"unknown config key seqslam\.dss .*valid: clahe, ds"):
        config_from_dict(Demo, {"dss": 3}, where="seqslam")


@pytest.mark.parametrize(
    ("key", "value"),
    [("ds", "ten"), ("ds", "1.5"), ("window", "both"), ("clahe", "maybe"), ("size", "64x32x2")],
)
def test_bad_values(key: str, value: str) -> None:
    with pytest.raises(ConfigError, match=key):
        config_from_dict(Demo, {key: value})


def test_round_trip_and_replace() -> None:
    cfg = Demo(size=(10, 20))
    d = config_to_dict(cfg)
    assert d["size"] == [10, 20]
    assert config_from_dict(Demo, d) == cfg
    assert replace_config(cfg, {"ds": 3}).ds == 3


def test_parse_and_merge_overrides() -> None:
    o = parse_overrides(["nn.descriptor=hog", "seqslam.ds=30", "x.y=[1, 2]"])
    assert o == {"nn": {"descriptor": "hog"}, "seqslam": {"ds": "30"}, "x": {"y": [1, 2]}}
    merged = merge_overrides({"nn": {"descriptor": "sad", "top_k": 5}}, o)
    assert merged["nn"] == {"descriptor": "hog", "top_k": 5}
    for bad in ("nodot=1", "nn.descriptor"):
        with pytest.raises(ConfigError):
            parse_overrides([bad])


def test_load_toml_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[nn\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_toml(bad)


def test_registry_create_and_errors() -> None:
    reg: Registry[object] = Registry("widget")

    @reg.register("demo", config=Demo)
    class Widget:
        """A demo widget."""

        def __init__(self, config: Demo) -> None:
            self.config = config

    assert reg.names() == ["demo"]
    assert reg.create("demo", ds=4).config.ds == 4
    assert reg.entry("demo").summary == "A demo widget."
    with pytest.raises(ConfigError, match=r"unknown widget 'nope' \(valid: demo\)"):
        reg.create("nope")
    with pytest.raises(ConfigError, match="valid: clahe"):
        reg.create("demo", bogus=1)
    with pytest.raises(RuntimeError):
        reg.register("demo", config=Demo)(Widget)
