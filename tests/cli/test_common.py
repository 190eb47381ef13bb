"""Shared CLI plumbing: namespace checks, size parsing, defaults read from the library."""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import dataclass, field

import pytest

from tubeloc.cli import main
from tubeloc.cli.common import (
    check_namespaces,
    checked_overrides,
    default_of,
    library_default,
    localization_namespaces,
    parse_size,
    show_default,
    with_default,
)
from tubeloc.errors import ConfigError


def test_localization_namespaces() -> None:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.match import MATCHERS

    known = localization_namespaces()
    assert set(MATCHERS.names()) <= known and set(DESCRIPTORS.names()) <= known
    assert {"fmpr_build", "synth", "eval"} <= known
    check_namespaces({"nn": {}, "fmpr_build": {}, "hog": {}})


def test_check_namespaces_messages() -> None:
    with pytest.raises(ConfigError, match=r"unknown config namespace 'bogus' \(valid: .*fmpr"):
        check_namespaces({"nn": {}, "bogus": {}})
    # a sequence is listed in its order, a set sorted; the first unknown one is named
    with pytest.raises(
        ConfigError, match=r"^unknown config namespace 'x' \(valid: train, model, loss\)$"
    ):
        check_namespaces({"train": {}, "x": {}, "y": {}}, ("train", "model", "loss"))
    with pytest.raises(ConfigError, match=r"\(valid: a, b\)$"):
        check_namespaces({"z": {}}, {"b", "a"})
    # a one-namespace command says so, naming the first unknown one in sorted order
    with pytest.raises(
        ConfigError, match=r"^tubeloc synth takes --set synth.KEY=VALUE only, got a\.\*$"
    ):
        check_namespaces({"synth": {}, "z": {}, "a": {}}, ("synth",), command="tubeloc synth")
    check_namespaces({"synth": {"fps": 5}}, ("synth",), command="tubeloc synth")


def test_checked_overrides_layers(tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[nn]\ndescriptor = 'hog'\n[seqslam]\nds = 3\n")
    args = argparse.Namespace(config=cfg, overrides=["seqslam.ds=7"])
    assert checked_overrides(args) == {"nn": {"descriptor": "hog"}, "seqslam": {"ds": "7"}}
    with pytest.raises(ConfigError, match="takes --set synth"):
        checked_overrides(args, ("synth",), command="tubeloc synth")


def test_parse_size() -> None:
    assert parse_size("640x480") == (640, 480)
    assert parse_size("64,48") == (64, 48)
    assert parse_size("8X4") == (8, 4)
    with pytest.raises(ConfigError, match=r"^size '64': expected WIDTHxHEIGHT, e.g. 640x480$"):
        parse_size("64")
    with pytest.raises(ConfigError, match=r"^--size 'ax4': expected WIDTHxHEIGHT"):
        parse_size("ax4", "--size")
    with pytest.raises(ConfigError, match=r"^size '0x4' must be positive$"):
        parse_size("0x4")
    assert parse_size("0x4", positive=False) == (0, 4)


@dataclass(frozen=True)
class _Toy:
    tolerance: int = 2
    sizes: tuple[int, ...] = (2, 5)
    rate: float = 10.0
    names: list[str] = field(default_factory=lambda: ["a", "b"])
    start: int | None = None
    required: int = field(default=0, init=False)


def _toy_function(path: str, seq_len: int = 10, *, flag: bool = False) -> None: ...


def test_default_of_dataclasses_and_functions() -> None:
    assert default_of(_Toy, "tolerance") == 2
    assert default_of(_Toy, "names") == ["a", "b"]
    assert default_of(_toy_function, "seq_len") == 10
    assert default_of(_toy_function, "flag") is False
    with pytest.raises(KeyError):
        default_of(_Toy, "nope")
    with pytest.raises(KeyError):
        default_of(_toy_function, "path")
    assert [show_default(default_of(_Toy, n)) for n in ("sizes", "rate", "names", "start")] == [
        "2,5",
        "10",
        "a,b",
        "none",
    ]
    assert with_default("frame tolerance", _Toy, "tolerance") == "frame tolerance (default 2)"
    assert with_default("x ({default} fps)", _Toy, "rate") == "x (10 fps)"
    assert library_default(_toy_function, "seq_len", "length") == {
        "default": 10,
        "help": "length (default 10)",
    }


def test_help_shows_the_library_defaults(capsys) -> None:
    from tubeloc.eval.run import evaluate
    from tubeloc.io.frames import SourceOptions
    from tubeloc.match import MATCHERS
    from tubeloc.synth.resample import resample_traversal

    assert main(["localize", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    start = MATCHERS.config_class("fmpr")().start_index
    assert f"(FMPR's known start; default {start})" in text
    assert f"first frame index (default {SourceOptions().start})" in text
    assert main(["synth", "resample", "--help"]) == 0
    fps = default_of(resample_traversal, "fps")
    assert f"output frame rate (default {fps:g})" in " ".join(capsys.readouterr().out.split())
    parser_defaults = _eval_defaults()
    assert parser_defaults["tolerance"] == ",".join(map(str, default_of(evaluate, "tolerances")))
    assert parser_defaults["examples"] == default_of(evaluate, "n_examples")


def _eval_defaults() -> dict[str, object]:
    from tubeloc.cli import build_parser

    args = build_parser().parse_args(["eval", "--out", "x"])
    return vars(args)


def test_parser_build_does_not_import_torch() -> None:
    code = (
        "import sys; from tubeloc.cli import build_parser; build_parser(); "
        "sys.exit('torch' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
