"""The contract every registry entry keeps (issue 15 item 5), one test per clause and entry.

Every ``Registry`` in tubeloc (found by importing every module; :data:`KINDS` must name them
all) and every name registered in it:

* **constructs from defaults without I/O** — ``create(name)`` reads, lists and writes no file
  (an audit hook watches Python's file and process events; OpenCV's and ONNX Runtime's readers
  are blocked too) and the object holds its config;
* **is documented** — the class has a docstring (the registry's summary line) and so has its
  config dataclass (not the one ``dataclasses`` writes);
* **has a described config** — every field of every config dataclass (``*Config``,
  ``*Weights``) carries a comment: ``# ...`` on the line(s) just above it, ``# ...`` at the end
  of its line, or a string literal just below it (an attribute docstring); a field a subclass
  redeclares may keep its base class's comment. The comment is *one* line: what the field is
  and where its default comes from (the measurements behind a default are in
  docs/results.md §8, "Where the defaults come from");
* **keeps the shape/dtype contract of its kind** on tiny synthetic inputs (one test per kind);
* **rejects bad input with the project's errors** — an unknown config key and a value of the
  wrong type are :class:`~tubeloc.errors.ConfigError` naming the key; a wrong shape or dtype is
  a ``ValueError`` saying what was expected (the house rule for array arguments;
  ``ConfigError`` is one too), a broken input file a :class:`~tubeloc.errors.DataError`.

Nothing here is skipped: every entry's dependencies are installed by ``make test``.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import importlib
import inspect
import io
import pkgutil
import sys
import textwrap
import tokenize
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import tubeloc
from tubeloc.describe import DESCRIPTORS
from tubeloc.errors import ConfigError, DataError
from tubeloc.fleet import EXECUTORS
from tubeloc.inpaint.api import inpaint
from tubeloc.inpaint.classical import CLASSICAL
from tubeloc.inpaint.generators import GENERATORS
from tubeloc.inpaint.large import STRATEGIES
from tubeloc.inpaint.masks import MASKS, generate
from tubeloc.io.frames import open_source
from tubeloc.match import MATCHERS, create_matcher, match_all
from tubeloc.registry import Registry
from tubeloc.route.builders import BUILDERS, build_config, builder_of, create_builder
from tubeloc.route.routemap import RouteMap

#: Every registry, by its kind (the registry's own ``kind`` string).
KINDS: dict[str, Registry[Any]] = {
    reg.kind: reg
    for reg in (
        MATCHERS,
        DESCRIPTORS,
        GENERATORS,
        MASKS,
        CLASSICAL,
        STRATEGIES,
        BUILDERS,
        EXECUTORS,
    )
}
ENTRIES = [
    pytest.param(kind, name, id=f"{kind}:{name}")
    for kind, reg in KINDS.items()
    for name in reg.names()
]


def _modules() -> list[Any]:
    """Every tubeloc module, imported (``__main__`` would run the CLI)."""
    names = [m.name for m in pkgutil.walk_packages(tubeloc.__path__, "tubeloc.")]
    return [importlib.import_module(n) for n in names if not n.endswith(".__main__")]


MODULES = _modules()  # importing everything up front also keeps imports out of the I/O watch


# ---- every registry is covered ------------------------------------------------------------------


def test_every_registry_is_covered() -> None:
    found = {
        id(v): f"{m.__name__}.{k}"
        for m in MODULES
        for k, v in vars(m).items()
        if isinstance(v, Registry)
    }
    covered = {id(reg) for reg in KINDS.values()}
    assert set(found) == covered, (
        f"registries not in KINDS: {sorted(found[i] for i in set(found) - covered)}"
    )
    assert all(reg.names() for reg in KINDS.values())


# ---- no I/O in constructors ---------------------------------------------------------------------

_IO_EVENTS = {
    "open",
    "os.listdir",
    "os.scandir",
    "os.mkdir",
    "os.remove",
    "os.rename",
    "os.rmdir",
    "shutil.copyfile",
    "shutil.rmtree",
    "glob.glob",
    "socket.connect",
    "subprocess.Popen",
    "os.system",
}
_IMPORT_MODULES = ("importlib._bootstrap", "importlib._bootstrap_external", "zipimport")
_seen: list[tuple[str, tuple[Any, ...]]] | None = None  # events recorded while armed


def _audit(event: str, args: tuple[Any, ...]) -> None:
    if _seen is None or event not in _IO_EVENTS:
        return
    frame = sys._getframe(1)
    while frame is not None:  # the import system reading modules is not the constructor's I/O
        if frame.f_globals.get("__name__") in _IMPORT_MODULES:
            return
        frame = frame.f_back
    _seen.append((event, args[:1]))


sys.addaudithook(_audit)  # audit hooks cannot be removed; unarmed it returns at once


@contextlib.contextmanager
def no_io(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Fail when the block reads, lists or writes files or starts a process."""
    global _seen

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError(f"I/O in a constructor: {args[:1]}")

    import onnxruntime

    with monkeypatch.context() as patch:
        for owner, attr in (
            (cv2, "imread"),
            (cv2, "VideoCapture"),
            (onnxruntime, "InferenceSession"),
        ):
            patch.setattr(owner, attr, refuse)
        _seen = []
        try:
            yield
            assert not _seen, f"I/O in a constructor: {_seen}"
        finally:
            _seen = None


def test_the_io_watch_sees_reads_writes_and_listings(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    np.save(tmp_path / "a.npy", np.zeros(3))
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((4, 4), np.uint8))
    for act in (
        lambda: (tmp_path / "a.npy").read_bytes(),
        lambda: (tmp_path / "b.txt").write_text("x"),
        lambda: list(tmp_path.iterdir()),
        lambda: np.load(tmp_path / "a.npy"),
        lambda: cv2.imread(str(tmp_path / "a.png")),
    ):
        with pytest.raises(AssertionError, match="I/O in a constructor"):
            with no_io(monkeypatch):
                act()
    with no_io(monkeypatch):  # pure computation and already-imported modules pass
        importlib.import_module("tubeloc.match.nn")
        np.zeros(3).sum()


# ---- documentation of classes and configs -------------------------------------------------------


@functools.cache
def _own_field_notes(cls: type) -> dict[str, list[str]]:
    """The comment lines of each field that ``cls``'s own body declares (see module docstring)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # pragma: no cover - a class without source
        return {}
    comments: dict[int, tuple[str, bool]] = {}  # line -> (text, whole line is a comment)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = (
                tok.string.lstrip("#: ").strip(),
                tok.line.lstrip().startswith("#"),
            )
    body = typing.cast(Any, ast.parse(source).body[0]).body
    notes: dict[str, list[str]] = {}
    for i, stmt in enumerate(body):
        if not isinstance(stmt, ast.AnnAssign) or not isinstance(stmt.target, ast.Name):
            continue
        above, line = [], stmt.lineno - 1
        while line in comments and comments[line][1]:
            above.insert(0, comments[line][0])
            line -= 1
        trailing = [
            comments[n][0]
            for n in range(stmt.lineno, stmt.end_lineno + 1)
            if n in comments and not comments[n][1]
        ]
        after: list[str] = []
        nxt = body[i + 1] if i + 1 < len(body) else None
        if isinstance(nxt, ast.Expr) and isinstance(getattr(nxt.value, "value", None), str):
            after = nxt.value.value.strip().splitlines()
        notes[stmt.target.id] = [n for n in above + trailing + after if n]
    return notes


def field_notes(config_cls: type) -> dict[str, list[str]]:
    """Field name → its comment lines (the first class in the MRO that comments it)."""
    out: dict[str, list[str]] = {}
    for f in dataclasses.fields(config_cls):
        out[f.name] = []
        for klass in config_cls.__mro__:
            if dataclasses.is_dataclass(klass) and (lines := _own_field_notes(klass).get(f.name)):
                out[f.name] = lines
                break
    return out


def _has_own_docstring(cls: type) -> bool:
    doc = (vars(cls).get("__doc__") or "").strip()
    return bool(doc) and not doc.startswith(f"{cls.__name__}(")  # dataclasses' generated one


def _config_classes() -> list[type]:
    """Every config dataclass: the registries' and each ``*Config`` / ``*Weights`` in tubeloc."""
    found: dict[str, type] = {}
    for reg in KINDS.values():
        for name in reg.names():
            cls = reg.config_class(name)
            found[f"{cls.__module__}.{cls.__qualname__}"] = cls
    for m in MODULES:
        for v in vars(m).values():
            if (
                isinstance(v, type)
                and dataclasses.is_dataclass(v)
                and v.__module__ == m.__name__
                and v.__name__.endswith(("Config", "Weights"))
            ):
                found[f"{v.__module__}.{v.__qualname__}"] = v
    return [found[k] for k in sorted(found)]


#: Config classes whose comments are not this module's to fix yet, each with why. Strict xfails:
#: when the reason goes away, the test passes and the mark must go too.
def _config_param(cls: type) -> Any:
    key = f"{cls.__module__}.{cls.__qualname__}"
    return pytest.param(cls, id=key.removeprefix("tubeloc."))


CONFIGS = [_config_param(c) for c in _config_classes()]


@pytest.mark.parametrize(("kind", "name"), ENTRIES)
def test_entry_is_documented(kind: str, name: str) -> None:
    entry = KINDS[kind].entry(name)
    assert entry.summary, f"{entry.cls.__name__} has no docstring"
    assert _has_own_docstring(entry.config_cls), f"{entry.config_cls.__name__} has no docstring"


@pytest.mark.parametrize("config_cls", CONFIGS)
def test_config_fields_are_described_in_one_line(config_cls: type) -> None:
    assert _has_own_docstring(config_cls), f"{config_cls.__name__} has no docstring"
    notes = field_notes(config_cls)
    missing = [f for f, lines in notes.items() if not lines]
    assert not missing, f"{config_cls.__name__}: fields without a comment: {missing}"
    long = {f: len(lines) for f, lines in notes.items() if len(lines) > 1}
    assert not long, f"{config_cls.__name__}: comments longer than one line: {long}"


def test_the_comment_reader() -> None:
    @dataclasses.dataclass(frozen=True)
    class Demo:
        """Demo."""

        # above
        a: int = 1
        b: int = 2  # trailing
        c: int = 3
        """Attribute docstring."""
        d: int = 4

    @dataclasses.dataclass(frozen=True)
    class Sub(Demo):
        """Sub."""

        a: int = 5

    assert field_notes(Sub) == {
        "a": ["above"],
        "b": ["trailing"],
        "c": ["Attribute docstring."],
        "d": [],
    }


# ---- construction and bad config, every entry ---------------------------------------------------


def _resources(kind: str, name: str, tmp: Path) -> dict[str, Any]:
    """Overrides an entry needs to run at all (a model file, a mask folder), made in ``tmp``."""
    if (kind, name) == ("descriptor", "onnx"):
        import onnx
        from onnx import TensorProto, helper

        x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3, 16, 16])
        y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", 3])
        nodes = [
            helper.make_node("GlobalAveragePool", ["x"], ["p"]),
            helper.make_node("Flatten", ["p"], ["y"]),
        ]
        model = helper.make_model(
            helper.make_graph(nodes, "pool", [x], [y]), opset_imports=[helper.make_opsetid("", 17)]
        )
        model.ir_version = 8
        onnx.save(model, str(tmp / "pool.onnx"))
        return {"path": str(tmp / "pool.onnx"), "input_size": (16, 16)}
    if (kind, name) == ("mask kind", "file"):
        for i in range(2):
            hole = np.zeros((20, 30), np.uint8)
            hole[5 + i : 12, 4 : 20 - i] = 255
            cv2.imwrite(str(tmp / f"m{i}.png"), hole)
        return {"folder": str(tmp)}
    return {}


@pytest.mark.parametrize(("kind", "name"), ENTRIES)
def test_constructs_from_defaults_without_io(
    kind: str, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    reg = KINDS[kind]
    with no_io(monkeypatch):
        obj = reg.create(name)
        again = reg.create(name, reg.make_config(name))
    assert isinstance(obj.config, reg.config_class(name)) and obj.config == again.config
    assert type(obj).name == name  # set by the registration


def _typed_field(config_cls: type) -> tuple[str, type] | None:
    """A field annotated plainly ``int``, ``float`` or ``bool`` (for a wrong-type value)."""
    hints = typing.get_type_hints(config_cls)
    for f in dataclasses.fields(config_cls):
        if hints[f.name] in (int, float, bool):
            return f.name, hints[f.name]
    return None


@pytest.mark.parametrize(("kind", "name"), ENTRIES)
def test_bad_config_is_a_config_error(kind: str, name: str) -> None:
    reg = KINDS[kind]
    with pytest.raises(ConfigError, match=rf"unknown config key {name}\.no_such_key \(valid: "):
        reg.create(name, no_such_key=1)
    typed = _typed_field(reg.config_class(name))
    if typed is not None:  # DirectConfig and DescriptorsBuildConfig have no fields at all
        with pytest.raises(ConfigError, match=rf"{name}\.{typed[0]}: expected"):
            reg.create(name, **{typed[0]: "not-a-value"})


# ---- matchers -----------------------------------------------------------------------------------

_BAD_FRAMES = {
    "float32": np.zeros((48, 64), np.float32),
    "1-D": np.zeros(64, np.uint8),
    "2 channels": np.zeros((48, 64, 2), np.uint8),
}


def _street(n: int, start: int = 0, step: int = 24, size: tuple[int, int] = (96, 72)) -> np.ndarray:
    """``(n, h, w) uint8`` views sliding along one smooth random panorama (a drive)."""
    rng = np.random.default_rng(7)
    panorama = cv2.GaussianBlur(rng.integers(0, 256, (size[1], 1200)).astype(np.float32), (0, 0), 3)
    panorama = cv2.normalize(panorama, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.stack([panorama[:, start + i * step : start + i * step + size[0]] for i in range(n)])


@pytest.fixture(scope="module")
def route_maps() -> dict[str, RouteMap]:
    """A 40-frame reference drive mapped once for every matcher (by the builder it declares)."""
    from tubeloc.route.builders import build_maps

    matchers = {name: create_matcher(name) for name in MATCHERS.names()}
    return build_maps(open_source(_street(40)), matchers)


@pytest.mark.parametrize("name", MATCHERS.names())
def test_matcher_streams_one_answer_per_query(name: str, route_maps: dict[str, RouteMap]) -> None:
    matcher = create_matcher(name)
    assert matcher.descriptors and matcher.lookahead >= 0
    queries = list(_street(12, start=12))
    answers = match_all(matcher, route_maps[name], queries)
    assert [m.query_index for m in answers] == list(range(len(queries)))
    reference = set(range(40)) | {-1}
    for m in answers:
        assert isinstance(m.ref_index, int) and m.ref_index in reference
        assert isinstance(m.score, float) and isinstance(m.state, str) and m.state
        assert np.isnan(m.score) if m.ref_index < 0 else np.isfinite(m.score)
        if m.candidates is not None:
            assert m.candidates.dtype == np.int64 and set(m.candidates.tolist()) <= reference
    # step_described is step without the description (the eval harness shares descriptors)
    again = create_matcher(name)
    again.reset(route_maps[name])
    described = [again.step_described(again.descriptor.describe_query(q), q) for q in queries]
    first = [m for m in described if m.state != "pending"] + again.flush()
    assert [(m.ref_index, m.query_index) for m in first] == [
        (m.ref_index, m.query_index) for m in answers
    ]


@pytest.mark.parametrize("name", MATCHERS.names())
def test_matcher_rejects_bad_frames(name: str, route_maps: dict[str, RouteMap]) -> None:
    matcher = create_matcher(name)
    with pytest.raises(RuntimeError, match="reset"):
        matcher.step(_street(1)[0])  # the protocol: reset(route_map) first
    matcher.reset(route_maps[name])
    for what, frame in _BAD_FRAMES.items():
        with pytest.raises(ValueError, match=r"expected|must be"):
            matcher.step(frame)
            pytest.fail(f"{name} accepted a {what} frame")
    with pytest.raises(ConfigError, match=rf"unknown config key {name}\.nope"):
        create_matcher(name, {name: {"nope": 1}})


# ---- descriptors --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", DESCRIPTORS.names())
def test_descriptor_shapes_and_dtypes(name: str, tmp_path: Path) -> None:
    desc = DESCRIPTORS.create(name, **_resources("descriptor", name, tmp_path))
    frames = _street(3, size=(160, 120))
    one = desc.describe(frames[0])
    assert one.shape == (desc.dim,) and one.dtype == desc.dtype and desc.dim > 0
    batch = desc.describe_batch(list(frames))
    assert batch.shape == (3, desc.dim) and batch.dtype == desc.dtype
    np.testing.assert_allclose(batch[0].astype(np.float64), one.astype(np.float64), atol=1e-5)
    query = desc.describe_query(frames[1])
    assert query.ndim == 2 and query.shape[1] == desc.dim and query.dtype == desc.dtype
    d = desc.distances(query, batch)
    assert d.shape == (3,) and d.dtype == np.float32 and np.all(d >= -1e-5)
    assert desc.metric in ("l1", "cosine", "hamming") and desc.key.startswith(f"{name}:")


@pytest.mark.parametrize("name", DESCRIPTORS.names())
def test_descriptor_rejects_bad_input(name: str, tmp_path: Path) -> None:
    desc = DESCRIPTORS.create(name, **_resources("descriptor", name, tmp_path))
    for what, frame in _BAD_FRAMES.items():
        with pytest.raises(ValueError, match=r"expected|must be"):
            desc.describe(frame)
            pytest.fail(f"{name} accepted a {what} frame")
    refs = desc.describe_batch(list(_street(2, size=(160, 120))))
    with pytest.raises(ValueError, match=r"dimension mismatch|uint8"):
        desc.distances(np.zeros((1, desc.dim + 1), refs.dtype), refs)


# ---- inpainting: generators, classical peers, large-image strategies ----------------------------

#: A cheap network per shipped generator for the shape test; a new one runs at its defaults.
_TINY = {"deepgin": {"ngf": 8}, "mdfb": {"width": 0.125}}


def _batch(b: int = 2, h: int = 32, w: int = 48) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    images = rng.random((b, h, w, 3), dtype=np.float32)
    masks = np.zeros((b, h, w), bool)
    masks[:, h // 4 : h // 2, w // 3 : (2 * w) // 3] = True
    return images, masks


def _deep_inpainter(name: str) -> Any:
    import torch

    from tubeloc.inpaint.deep import DeepInpainter

    torch.manual_seed(0)
    recipe = GENERATORS.create(name, **_TINY.get(name, {}))
    net = recipe.build().eval()
    return DeepInpainter(name, net, recipe.native_size, f"{name} (untrained)")


@pytest.mark.parametrize("name", GENERATORS.names())
def test_generator_network_keeps_the_batch_contract(name: str) -> None:
    inpainter = _deep_inpainter(name)
    h = w = inpainter.multiple * max(2, -(-32 // inpainter.multiple))  # >= 32 px
    images, masks = _batch(1, h, w)
    out = inpainter(images, masks)
    assert out.shape == images.shape and out.dtype == np.float32
    assert np.array_equal(out[~masks], images[~masks]) and 0.0 <= out.min() <= out.max() <= 1.0
    recipe = GENERATORS.create(name)
    assert recipe.native_size > 0 and recipe.schedule.lr_g > 0


@pytest.mark.parametrize("name", GENERATORS.names())
def test_generator_rejects_bad_input(name: str) -> None:
    inpainter = _deep_inpainter(name)
    h = w = inpainter.multiple * max(2, -(-32 // inpainter.multiple))  # >= 32 px
    images, masks = _batch(1, h, w)
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
        inpainter(images[..., 0], masks)
    with pytest.raises(ValueError, match="bool"):
        inpainter(images, masks.astype(np.uint8))
    if inpainter.multiple > 1:
        with pytest.raises(ValueError, match="multiples"):
            inpainter(images[:, 1:], masks[:, 1:])


@pytest.mark.parametrize("name", CLASSICAL.names())
def test_classical_keeps_the_batch_contract(name: str) -> None:
    method = CLASSICAL.create(name)
    images, masks = _batch()
    out = method(images, masks)
    assert out.shape == images.shape and out.dtype == np.float32
    assert np.array_equal(out[~masks], images[~masks]) and np.isfinite(out).all()
    assert method.native_size is None and method.multiple == 1
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
        method(images[..., 0], masks)
    with pytest.raises(ValueError, match="float"):
        method((images * 255).astype(np.uint8), masks)
    with pytest.raises(ValueError, match=r"masks must be"):
        method(images, masks[:, :-1])


class _MeanFill:
    """A toy batch inpainter: each hole filled with its image's mean valid colour."""

    name = "mean_fill"
    native_size = 16
    multiple = 4

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray:
        assert images.shape[1] % self.multiple == 0 and images.shape[2] % self.multiple == 0
        out = images.copy()
        for image, mask, o in zip(images, masks, out, strict=True):
            o[mask] = image[~mask].mean(axis=0) if (~mask).any() else 0.5
        return out


@pytest.mark.parametrize("name", STRATEGIES.names())
def test_strategy_keeps_the_image_contract(name: str) -> None:
    images, masks = _batch(1, 41, 58)  # larger than the native size, not a multiple of 4
    out = STRATEGIES.create(name)(_MeanFill(), images[0], masks[0])
    assert out.shape == images[0].shape and out.dtype == np.float32
    assert np.array_equal(out[~masks[0]], images[0][~masks[0]]) and np.isfinite(out).all()
    assert not np.array_equal(out[masks[0]], images[0][masks[0]])  # the hole was filled


@pytest.mark.parametrize("name", STRATEGIES.names())
def test_strategy_rejects_bad_input(name: str) -> None:
    images, masks = _batch(1, 41, 58)
    with pytest.raises(ValueError, match="mask is"):
        inpaint(images[0], masks[0, :-1], model=_MeanFill(), strategy=name)
    with pytest.raises(ValueError, match="image must be"):
        inpaint(images[0][..., :2], masks[0], model=_MeanFill(), strategy=name)
    with pytest.raises(ConfigError, match="unknown option 'no_such_option'"):
        inpaint(images[0], masks[0], model=_MeanFill(), strategy=name, no_such_option=1)


# ---- masks --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", MASKS.names())
def test_mask_shape_dtype_and_seed(name: str, tmp_path: Path) -> None:
    options = _resources("mask kind", name, tmp_path)
    draw = MASKS.create(name, **options)
    first = draw(24, 40, np.random.default_rng(3))
    assert first.shape == (24, 40) and first.dtype == np.bool_ and first.any()
    assert np.array_equal(first, draw(24, 40, np.random.default_rng(3)))  # reproducible
    assert np.array_equal(first, generate(name, 24, 40, np.random.default_rng(3), **options))


@pytest.mark.parametrize("name", MASKS.names())
def test_mask_rejects_bad_input(name: str, tmp_path: Path) -> None:
    options = _resources("mask kind", name, tmp_path)
    with pytest.raises(ValueError, match="positive integers"):
        generate(name, 0, 40, np.random.default_rng(0), **options)
    with pytest.raises(ValueError, match=r"numpy\.random\.Generator"):
        generate(name, 24, 40, 3, **options)  # type: ignore[arg-type]
    if name == "file":  # its input is a folder: an empty one is a data error
        empty = tmp_path / "empty"
        empty.mkdir()
        with pytest.raises(DataError, match="holds no images"):
            generate(name, 24, 40, np.random.default_rng(0), folder=str(empty))


# ---- route-map builders -------------------------------------------------------------------------


def _matchers_of(builder: str) -> dict[str, Any]:
    """The registered matchers that declare ``builder`` (each builder serves at least one)."""
    matchers = {n: create_matcher(n) for n in MATCHERS.names()}
    return {n: m for n, m in matchers.items() if builder_of(m) == builder}


@pytest.mark.parametrize("name", BUILDERS.names())
def test_builder_makes_one_map_per_matcher(name: str) -> None:
    matchers = _matchers_of(name)
    assert matchers, f"no registered matcher declares builder {name!r}"
    builder = create_builder(name)
    ticks: list[int] = []
    maps = builder.build(
        open_source(_street(30)), matchers, on_frame=lambda f: ticks.append(f.index)
    )
    assert set(maps) == set(matchers) and ticks == list(range(30))
    for matcher_name, route in maps.items():
        assert isinstance(route, RouteMap)
        for desc in matchers[matcher_name].descriptors:
            dset = route.descriptors(desc.key)
            assert 0 < len(dset) <= 30 and dset.data.shape == (len(dset), desc.dim)
            assert dset.data.dtype == desc.dtype and set(dset.frame_index.tolist()) <= set(
                range(30)
            )


@pytest.mark.parametrize("name", BUILDERS.names())
def test_builder_rejects_bad_input(name: str) -> None:
    namespace = BUILDERS.entry(name).cls.namespace
    if namespace is not None:
        with pytest.raises(ConfigError, match=rf"unknown config key {namespace}\.nope"):
            build_config(name, {namespace: {"nope": 1}})
    broken = open_source([np.zeros(64, np.uint8)] * 3)  # frames that are no images
    with pytest.raises(DataError, match="expected a 2-D or 3-D image"):
        create_builder(name).build(broken, _matchers_of(name))


# ---- executors: ordered map, config checks (Ray itself: tests/route/test_fleet.py) ---------------


def _square(x: int, y: int) -> int:
    return x * x + y


@pytest.mark.parametrize("name", [n for n in EXECUTORS.names() if n != "ray"])
def test_executor_maps_in_order(name: str) -> None:
    """The in-process executors here; Ray's is run against one local Ray in test_fleet.py (it
    starts a cluster, too slow for one test per entry)."""
    ex = EXECUTORS.create(name)
    ex.start()
    items = ((i, j) for i, j in zip(range(7), range(7, 0, -1), strict=True))  # lazy input
    assert list(ex.map(_square, items)) == [i * i + 7 - i for i in range(7)]
    assert ex.share("big") == "big" and isinstance(ex.chunk, int) and ex.chunk >= 1
    ex.close()


@pytest.mark.parametrize("name", EXECUTORS.names())
def test_executor_rejects_bad_input(name: str) -> None:
    with pytest.raises(ConfigError, match="chunk"):
        EXECUTORS.create(name, chunk="many")


def test_the_tables_name_registered_entries() -> None:
    """The per-entry tables of this module name only registered entries (a rename shows here)."""
    assert "onnx" in DESCRIPTORS and "file" in MASKS and set(_TINY) <= set(GENERATORS.names())
