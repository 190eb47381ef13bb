"""Generated bad inputs for every loader of tubeloc, shared by the CI suite and benchmarks/fuzz.py.

Each :class:`Loader` pairs a hypothesis strategy of inputs (file bytes, most of them mutations of a
valid file: bit flips, truncations, overwritten header fields, inserted and deleted bytes; or
structured values with extreme numbers, wrong types, NaN, BOMs, invalid UTF-8) with the call that
loads them. :func:`outcome` runs one input and classifies it:

* ``"valid"`` — the loader returned an object;
* ``"clean"`` — it raised tubeloc's own error (:class:`~tubeloc.errors.TubelocError`: a
  ``ConfigError`` or ``DataError`` with a one-line message);
* ``"other"`` — any other exception: a fault (the property is that this never happens);
* ``"unpickled"`` — something called the unpickler: a fault (a pickle is a program).

Not a test module itself (pytest collects ``test_*.py``): ``test_fuzz_loaders.py`` and
``benchmarks/fuzz.py`` import it by path (:func:`load`).
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import io
import json
import pickle
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import cv2
import numpy as np
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tubeloc.errors import TubelocError

N_QUERY, N_REF = 6, 8  # the traversal lengths every ground-truth input is read against

#: The CI profile: derandomized (a fixed seed, the same inputs on every run), a few seconds per
#: loader, no example database, no shrinking deadline.
settings.register_profile(
    "robustness-ci",
    max_examples=40,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=list(HealthCheck),
)
CI = settings.get_profile("robustness-ci")


def fuzz_settings(examples: int) -> settings:
    """The benchmark's settings: ``examples`` generated inputs, no shrinking or replay."""
    return settings(
        max_examples=examples,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )


def load() -> ModuleType:
    """This module, imported by path (for ``benchmarks/fuzz.py``)."""
    return sys.modules[__name__]


# ---- never unpickle -----------------------------------------------------------------------------


class Unpickled(BaseException):
    """Raised by the patched unpickler; a BaseException so no ``except Exception`` hides it."""


@contextlib.contextmanager
def forbid_unpickling() -> Iterator[None]:
    """Replace ``pickle.load`` / ``loads`` / ``Unpickler`` by tripwires for the block."""

    def trip(*_a: Any, **_k: Any) -> Any:
        raise Unpickled("the unpickler was called")

    saved = pickle.load, pickle.loads, pickle.Unpickler
    pickle.load, pickle.loads, pickle.Unpickler = trip, trip, trip  # type: ignore[assignment,misc]
    try:
        yield
    finally:
        pickle.load, pickle.loads, pickle.Unpickler = saved  # type: ignore[misc]


@dataclass(frozen=True)
class Loader:
    """One loader under test: its inputs and the call that loads one in ``work`` (a folder)."""

    name: str
    inputs: st.SearchStrategy[Any]
    run: Callable[[Path, Any], Any]


def outcome(loader: Loader, work: Path, value: Any) -> tuple[str, BaseException | None]:
    """Run one input: ``("valid" | "clean" | "other" | "unpickled", exception or None)``."""
    with forbid_unpickling():
        try:
            loader.run(work, value)
        except Unpickled as exc:
            return "unpickled", exc
        except TubelocError as exc:
            return "clean", exc
        except Exception as exc:  # the fault this suite looks for
            return "other", exc
    return "valid", None


# ---- byte mutations -----------------------------------------------------------------------------

_EXTREME = [0, 1, 2, 255, 0x7FFF, 0xFFFF, 0x10000, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF]


@st.composite
def mutated(draw: st.DrawFn, seeds: list[bytes], header_dims: bool = True) -> bytes:
    """One of ``seeds`` with 1-4 mutations (or, rarely, raw random bytes)."""
    if draw(st.integers(0, 19)) == 0:
        return draw(st.binary(max_size=64))
    data = bytearray(draw(st.sampled_from(seeds)))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.integers(0, 7 if header_dims else 6))
        n = len(data)
        pos = draw(st.integers(0, max(n - 1, 0)))
        if op == 0 and n:  # flip one bit
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == 1:  # truncate
            del data[pos:]
        elif op == 2 and n:  # overwrite a byte
            data[pos] = draw(st.integers(0, 255))
        elif op == 3:  # insert bytes
            data[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == 4:  # delete a slice
            del data[pos : pos + draw(st.integers(1, 16))]
        elif op == 5 and n >= 4:  # an extreme 32-bit field anywhere in the first bytes
            at = min(draw(st.integers(0, 40)), n - 4)
            order = draw(st.sampled_from("<>"))
            data[at : at + 4] = struct.pack(order + "I", draw(st.sampled_from(_EXTREME)))
        elif op == 6:  # duplicate a slice
            data[pos:pos] = data[pos : pos + draw(st.integers(1, 32))]
        elif op == 7:
            data = bytearray(_declare_size(bytes(data), draw(st.sampled_from(_EXTREME[1:]))))
    return bytes(data)


def _declare_size(data: bytes, side: int) -> bytes:
    """``data`` with the header's width and height both set to ``side`` (a decompression bomb)."""
    b = bytearray(data)
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24:
        b[16:24] = struct.pack(">II", side, side)
    elif data[:2] == b"BM" and len(b) >= 26:
        b[18:26] = struct.pack("<ii", min(side, 2**31 - 1), min(side, 2**31 - 1))
    elif data[:2] == b"\xff\xd8":
        at = data.find(b"\xff\xc0")
        if at > 0 and len(b) >= at + 9:
            b[at + 5 : at + 9] = struct.pack(">HH", min(side, 0xFFFF), min(side, 0xFFFF))
    return bytes(b)


# ---- tokens -------------------------------------------------------------------------------------

_WEIRD_NUMBERS = [
    "inf", "-inf", "nan", "NaN", "1e30", "1e309", "-1", "-0", "+3", "0x10", "1_000", "٣", "3.5",
    "10" * 20, "1" * 5000, "", " ", "abc", "None", "true", "\x00", "2e-5", "-2147483649",
]  # fmt: skip

number_text = st.one_of(
    st.integers(-3, 12).map(str),
    st.integers(-(2**70), 2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(_WEIRD_NUMBERS),
    st.text(max_size=6),
)

json_scalar = st.one_of(
    st.integers(-3, 12),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.none(),
    st.text(max_size=4),
)


def nested(scalars: st.SearchStrategy[Any], size: int) -> st.SearchStrategy[Any]:
    """Scalars, and lists and string-keyed tables of them, nested (at most ``size`` wide)."""
    return st.recursive(
        scalars,
        lambda inner: st.one_of(
            st.lists(inner, max_size=size),
            st.dictionaries(st.text(max_size=6), inner, max_size=size),
        ),
        max_leaves=2 * size + 2,
    )


json_value = nested(json_scalar, 5)


@st.composite
def text_file(draw: st.DrawFn, body: st.SearchStrategy[str]) -> bytes:
    """A text file's bytes: UTF-8 with an optional BOM, sometimes another encoding or junk."""
    text = draw(body)
    how = draw(st.integers(0, 9))
    if how == 0:
        return "\ufeff".encode() + text.encode("utf-8", "surrogatepass")
    if how == 1:
        return text.encode("utf-16")
    if how == 2:
        return text.encode("utf-8", "surrogatepass") + draw(st.binary(min_size=1, max_size=4))
    return text.encode("utf-8", "surrogatepass")


def _csv(rows: list[list[str]]) -> str:
    return "".join(",".join(r) + "\n" for r in rows)


# ---- seeds: valid files of every format ---------------------------------------------------------


def _image(h: int = 24, w: int = 32, channels: int = 3, dtype: Any = np.uint8) -> np.ndarray:
    rng = np.random.default_rng(7)
    top = 255 if dtype == np.uint8 else 65535
    shape = (h, w) if channels == 1 else (h, w, channels)
    return rng.integers(0, top, shape).astype(dtype)


def _encode(ext: str, image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(ext, image)
    assert ok, ext
    return buf.tobytes()


def image_seeds() -> list[bytes]:
    """Valid image files of every format the frame sources and image readers take."""
    color, gray = _image(), _image(channels=1)
    out = [_encode(e, color) for e in (".jpg", ".png", ".bmp", ".ppm", ".tif", ".webp")]
    out += [_encode(".pgm", gray), _encode(".png", _image(channels=4))]
    out.append(_encode(".png", _image(channels=1, dtype=np.uint16)))
    return out


def npy_bytes(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


class _Payload:
    """Would create a file if unpickled (the tripwire stops it first)."""

    def __reduce__(self) -> Any:
        return (open, ("/nonexistent/PWNED-by-tubeloc-fuzz", "w"))


def npy_seeds() -> list[bytes]:
    gt = np.zeros((N_REF, N_QUERY), bool)
    gt[np.arange(N_QUERY), np.arange(N_QUERY)] = True
    pairs = np.array([[q, q] for q in range(N_QUERY)], np.int64)
    obj = np.empty((2, 2), dtype=object)
    obj[0] = [0, _Payload()]
    obj[1] = [1, [0, 1]]
    return [
        npy_bytes(gt),
        npy_bytes(gt.T.astype(np.float32)),
        npy_bytes(pairs),
        npy_bytes(obj, allow_pickle=True),
        pickle.dumps(_Payload()),
        b"",
        b"not an array\n",
    ]


# ---- the loaders --------------------------------------------------------------------------------


def _write(work: Path, name: str, data: bytes) -> Path:
    p = work / name
    p.write_bytes(data)
    return p


# ground truth: CSV --------------------------------------------------------------------------------

gt_csv_inputs = st.one_of(
    text_file(
        st.lists(st.lists(number_text, min_size=1, max_size=4), max_size=8).map(
            lambda rows: ("query,reference,tolerance\n" if rows and rows[0] else "") + _csv(rows)
        )
    ),
    mutated([b"query,reference,tolerance\n0,0,1\n1,2\n2,,\n3,-1\n5,7,0\n", b"\xef\xbb\xbf0,1\n"]),
)


def _run_gt_csv(work: Path, data: bytes) -> Any:
    from tubeloc.io.groundtruth import read_ground_truth

    names = {f"{i:03d}.png": i for i in range(N_REF)}
    return read_ground_truth(
        _write(work, "gt.csv", data), N_QUERY, N_REF, query_names=names, reference_names=names
    )


# ground truth: VPR-Bench JSON ---------------------------------------------------------------------


_INDEX = st.one_of(st.integers(-2, N_QUERY + 1), json_scalar, st.just(10**30))
_REFS = st.one_of(st.lists(_INDEX, max_size=4), _INDEX, json_value)
_ITEM = st.one_of(
    st.tuples(_INDEX, _REFS).map(list),
    st.builds(
        lambda key, q, refs: {key: q, "refs": refs}, st.sampled_from(["query", "q"]), _INDEX, _REFS
    ),
)


@st.composite
def _vprbench_value(draw: st.DrawFn) -> Any:
    if draw(st.integers(0, 9)) == 0:
        return draw(json_value)
    if draw(st.booleans()):  # every query once, one item changed: the near-valid files
        items: list[Any] = [[q, [q]] for q in range(N_QUERY)]
        items[draw(st.integers(0, N_QUERY - 1))] = draw(_ITEM)
        return items
    return draw(st.lists(_ITEM, max_size=N_QUERY + 2))


_VALID_VPR = json.dumps([[q, [q, q + 1]] for q in range(N_QUERY)]).encode()

gt_vprbench_inputs = st.one_of(
    text_file(_vprbench_value().map(lambda v: json.dumps(v, allow_nan=True))),
    mutated([_VALID_VPR, b"[" * 100_000, b'[{"query": 0, "refs": [1e999]}]']),
)


def _run_gt_vprbench(work: Path, data: bytes) -> Any:
    from tubeloc.io.groundtruth import read_ground_truth

    return read_ground_truth(_write(work, "gt.json", data), N_QUERY, N_REF)


# ground truth: .npy (VPR-Bench lists and matrices) ------------------------------------------------

_DTYPES = st.sampled_from(
    [
        *(np.bool_, np.int8, np.uint8, np.int64, np.uint64, np.float32, np.float64, np.complex64),
        *(np.dtype("U3"), np.dtype("S2"), np.dtype([("a", "i4"), ("b", "f8")])),
    ]
)
_SHAPES = st.one_of(
    st.sampled_from([(N_REF, N_QUERY), (N_QUERY, N_REF), (N_QUERY, 2), (N_QUERY,)]),
    hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9),
)
npy_inputs = st.one_of(
    hnp.arrays(_DTYPES, _SHAPES).map(npy_bytes),
    mutated(npy_seeds()),
)


def _run_gt_npy(work: Path, data: bytes) -> Any:
    from tubeloc.io.groundtruth import read_ground_truth

    return read_ground_truth(_write(work, "gt.npy", data), N_QUERY, N_REF)


def _run_gt_matrix_npy(work: Path, data: bytes) -> Any:
    from tubeloc.io.groundtruth import read_matrix

    return read_matrix(_write(work, "gt.npy", data), N_QUERY, N_REF)


def _run_gt_vprbench_npy(work: Path, data: bytes) -> Any:
    from tubeloc.io.groundtruth import read_vprbench

    return read_vprbench(_write(work, "gt.npy", data), N_QUERY, N_REF)


# ground truth: BMP/PNG matrix ---------------------------------------------------------------------


@st.composite
def _matrix_image(draw: st.DrawFn) -> tuple[str, bytes]:
    ext = draw(st.sampled_from([".bmp", ".png", ".pgm", ".tif"]))
    shape = draw(st.sampled_from([(N_QUERY, N_REF), (N_REF, N_QUERY), (3, 4)]))
    dtype = np.uint16 if ext in (".png", ".tif") and draw(st.booleans()) else np.uint8
    top = 65535 if dtype == np.uint16 else 255
    values = draw(hnp.arrays(dtype, shape, elements=st.sampled_from([0, 1, top // 2, top])))
    data = _encode(ext, values)
    if draw(st.booleans()):
        data = draw(mutated([data]))
    return ext, data


def _run_gt_matrix_image(work: Path, value: tuple[str, bytes]) -> Any:
    from tubeloc.io.groundtruth import read_ground_truth

    ext, data = value
    return read_ground_truth(_write(work, "gt" + ext, data), N_QUERY, N_REF)


# metadata CSV -------------------------------------------------------------------------------------

_META_COLUMNS = st.sampled_from(["frame", "timestamp", "lat", "lon", "x", "y", " frame ", "", "q"])
metadata_inputs = st.one_of(
    text_file(
        st.tuples(
            st.lists(_META_COLUMNS, min_size=1, max_size=5),
            st.lists(st.lists(number_text, max_size=6), max_size=6),
        ).map(lambda t: _csv([t[0], *t[1]]))
    ),
    mutated(
        [
            b"frame,timestamp,lat,lon\n0,0.0,-27.47,153.02\n1,0.5,,\na.png,1.0,1,2\n",
            b"\xef\xbb\xbfframe,x,y\n0,1,2\n",
        ]
    ),
)


def _run_metadata(work: Path, data: bytes) -> Any:
    from tubeloc.io.metadata import read_metadata

    return read_metadata(_write(work, "meta.csv", data), {"a.png": 0})


# manifests (TOML) ---------------------------------------------------------------------------------


def toml_value(value: Any) -> str:
    """A value as TOML (inline tables and arrays only; enough for generated manifests)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value:
            return "nan"
        if value in (float("inf"), float("-inf")):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, (datetime.date, datetime.datetime, datetime.time)):
        return value.isoformat()
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value))


_toml_scalar = st.one_of(
    st.text(max_size=8),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.dates(),
    st.datetimes(),
)
_toml_any = nested(_toml_scalar, 3)


@st.composite
def _manifest(draw: st.DrawFn) -> str:
    def maybe(good: st.SearchStrategy[Any]) -> Any:
        return draw(good if draw(st.integers(0, 3)) else _toml_any)

    names = ["a", "b"]
    traversals = {
        n: {
            k: maybe(st.just(v))
            for k, v in {"path": f"vpr/{n}", "metadata": "m.csv", "condition": "day"}.items()
            if draw(st.integers(0, 4))
        }
        for n in names
    }
    pair = {
        "reference": maybe(st.sampled_from(names)),
        "query": maybe(st.sampled_from(names)),
        "gt": maybe(st.sampled_from(["synchronized", "none", "positions", "gt.csv"])),
        "gt_kind": maybe(st.sampled_from(["auto", "csv", "matrix", "vprbench", "bogus"])),
        "radius": maybe(st.floats(-1, 100)),
        "orientation": maybe(st.sampled_from(["auto", "ref_query", "query_ref", "x"])),
    }
    top: dict[str, Any] = {
        "name": maybe(st.just("route")),
        "version": maybe(st.sampled_from([1, 2, 0, "one", 1.0, True])),
        "root": maybe(st.just(".")),
        "traversals": maybe(st.just(traversals)),
        "pairs": maybe(st.just([pair])),
    }
    keep = {k: v for k, v in top.items() if draw(st.integers(0, 7))}
    if draw(st.integers(0, 9)) == 0:
        keep[draw(st.text(min_size=1, max_size=5))] = draw(_toml_any)
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in keep.items())


_VALID_MANIFEST = (
    b'name = "r"\nversion = 1\nroot = "."\n[traversals.a]\npath = "a"\n[traversals.b]\n'
    b'path = "b"\nmetadata = "m.csv"\n[[pairs]]\nreference = "a"\nquery = "b"\n'
    b'gt = "positions"\nradius = 10.0\n'
)
manifest_inputs = st.one_of(text_file(_manifest()), mutated([_VALID_MANIFEST]))


def _run_manifest(work: Path, data: bytes) -> Any:
    from tubeloc.io.dataset import load_manifest

    ds = load_manifest(_write(work, "manifest.toml", data))
    for pair in ds.pairs:
        ds.pair(pair.reference, pair.query)
    return ds


# frame sources and image files --------------------------------------------------------------------

_IMAGE_SEEDS = image_seeds()
_EXT_OF = {b"\xff\xd8": ".jpg", b"\x89P": ".png", b"BM": ".bmp", b"II": ".tif", b"RI": ".webp"}


@st.composite
def _image_file(draw: st.DrawFn) -> tuple[str, bytes]:
    data = draw(mutated(_IMAGE_SEEDS))
    ext = _EXT_OF.get(data[:2], ".pgm" if data[:2] == b"P5" else ".ppm")
    if draw(st.integers(0, 9)) == 0:
        ext = draw(st.sampled_from([".jpg", ".png", ".bmp", ".tif", ".webp", ".pgm"]))
    return ext, data


image_inputs = _image_file()


def _run_frames(work: Path, value: tuple[str, bytes]) -> Any:
    """A folder of one valid frame and one generated file, streamed in both error modes. In
    ``skip`` mode every selected frame is either yielded or reported as skipped."""
    from tubeloc.io.frames import open_source

    ext, data = value
    folder = work / "frames"
    folder.mkdir(exist_ok=True)
    for old in folder.iterdir():
        old.unlink()
    (folder / "000.png").write_bytes(_IMAGE_SEEDS[1])
    (folder / f"001{ext}").write_bytes(data)
    source = open_source(folder, on_error="skip")
    frames = list(source)
    reported = {i for i, _ in source.skipped}
    if sorted([f.index for f in frames] + sorted(reported)) != list(source.indices):
        raise AssertionError(f"frames neither yielded nor reported: {source.skipped}")
    return list(open_source(folder))


def _run_read_image(work: Path, value: tuple[str, bytes]) -> Any:
    from tubeloc.imageops import read_image

    ext, data = value
    p = _write(work, "image" + ext, data)
    return [read_image(p, mode) for mode in ("color", "gray", "unchanged")]


# masks --------------------------------------------------------------------------------------------

mask_inputs = st.tuples(
    _image_file(), st.booleans(), st.floats(allow_nan=True, allow_infinity=True)
)


def _run_mask(work: Path, value: tuple[tuple[str, bytes], bool, float]) -> Any:
    from tubeloc.inpaint.mask_io import read_mask

    (ext, data), invert, threshold = value
    try:
        return read_mask(_write(work, "mask" + ext, data), invert=invert, threshold=threshold)
    except ValueError:
        # read_mask's documented contract for a bad threshold (the CLI refuses it first);
        # anything else must have been a DataError
        if 0.0 <= threshold <= 1.0:
            raise
        return None


# command-line option values -----------------------------------------------------------------------

_SIZE_TEXT = st.one_of(
    st.tuples(st.integers(-3, 30000), st.integers(-3, 30000)).map(lambda t: f"{t[0]}x{t[1]}"),
    st.sampled_from(["20000x20000", "0x0", "x", "1x", "64,32", "1e3x2", "nanxnan", "64x32x2"]),
    number_text,
)
_OPTIONS = {
    "--threshold": (["inpaint", "run", "in.png", "--mask", "m.png", "-o", "o.png"], number_text),
    "--dilate": (["inpaint", "run", "in.png", "--mask", "m.png", "-o", "o.png"], number_text),
    "--person-threshold": (["clean", "f", "--persons", "-o", "o"], number_text),
    "--clean-dilate": (["map", "build", "f", "-o", "m.tlmap"], number_text),
    "--resize": (["map", "build", "f", "-o", "m.tlmap"], _SIZE_TEXT),
    "--query-resize": (["eval", "--out", "o"], _SIZE_TEXT),
    "--tolerance": (["eval", "--out", "o"], number_text),
}
cli_inputs = st.sampled_from(sorted(_OPTIONS)).flatmap(
    lambda opt: st.tuples(st.just(opt), _OPTIONS[opt][1])
)

_PARSER: list[Any] = []


def _run_cli(work: Path, value: tuple[str, str]) -> Any:
    """Parse one option value the way ``tubeloc`` does, with the command's up-front checks."""
    from tubeloc.cli import build_parser
    from tubeloc.cli.common import source_options
    from tubeloc.cli.eval_cmd import parse_tolerances

    if not _PARSER:
        _PARSER.append(build_parser())
    option, text = value
    argv = [*_OPTIONS[option][0], f"{option}={text}"]
    args = _PARSER[0].parse_args(argv)
    if option == "--tolerance":
        return parse_tolerances(args.tolerance)
    if option == "--query-resize":
        return source_options(args, prefix="query")
    return args


def _config_namespaces() -> list[tuple[str, Any]]:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.inpaint.classical import CLASSICAL
    from tubeloc.inpaint.generators import GENERATORS
    from tubeloc.inpaint.large import STRATEGIES
    from tubeloc.inpaint.masks import MASKS
    from tubeloc.match import MATCHERS

    out = []
    for registry in (MATCHERS, DESCRIPTORS, CLASSICAL, GENERATORS, STRATEGIES, MASKS):
        out.extend((name, registry) for name in registry.names())
    return out


@st.composite
def _set_item(draw: st.DrawFn) -> tuple[int, str, str]:
    spaces = _config_namespaces()
    k = draw(st.integers(0, len(spaces) - 1))
    name, registry = spaces[k]
    import dataclasses

    fields = [f.name for f in dataclasses.fields(registry.config_class(name))]
    key = draw(
        st.sampled_from(fields) if fields and draw(st.integers(0, 9)) else st.text(max_size=5)
    )
    value = draw(st.one_of(number_text, _SIZE_TEXT, st.sampled_from(["[1, 2]", "{}", "[", "none"])))
    return k, key, value


set_inputs = _set_item()


def _run_set(work: Path, value: tuple[int, str, str]) -> Any:
    """``--set NS.KEY=VALUE`` through the override parser into the namespace's config."""
    from tubeloc.config import parse_overrides

    k, key, text = value
    name, registry = _config_namespaces()[k]
    overrides = parse_overrides([f"{name}.{key}={text}"])
    return registry.make_config(name, overrides.get(name, {}))


# ONNX models --------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def onnx_seeds() -> tuple[bytes, bytes, bytes]:
    """(model with inline weights, model with external weights in ``w.bin``, ``w.bin``)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    weight = numpy_helper.from_array(np.ones((3, 4), np.float32), "W")
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 3])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, 4])
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "W"], ["y"])], "g", [x], [y])
    graph.initializer.append(weight)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    inline = model.SerializeToString()
    raw = numpy_helper.to_array(weight).tobytes()
    external = onnx.ModelProto()
    external.CopyFrom(model)
    tensor = external.graph.initializer[0]
    tensor.ClearField("raw_data")
    tensor.data_location = TensorProto.EXTERNAL
    for key, val in (("location", "w.bin"), ("offset", "0"), ("length", str(len(raw)))):
        entry = tensor.external_data.add()
        entry.key, entry.value = key, val
    return inline, external.SerializeToString(), raw


_INSIDE = ["w.bin", "sub/../w.bin"]
_OUTSIDE = ["../outside.bin", "/etc/hostname", "sub/../../outside.bin"]


@st.composite
def _onnx_input(draw: st.DrawFn) -> tuple[bytes, bool]:
    """(model bytes, whether loading it must be refused: external data outside its folder)."""
    import onnx

    inline, external, _ = onnx_seeds()
    location = draw(st.sampled_from(_INSIDE + _OUTSIDE))
    proto = onnx.ModelProto()
    proto.ParseFromString(external)
    proto.graph.initializer[0].external_data[0].value = location
    model = proto.SerializeToString()
    data = draw(st.sampled_from([inline, model]))
    if draw(st.integers(0, 2)) == 0:
        return draw(mutated([data], header_dims=False)), False
    return data, data == model and location in _OUTSIDE


onnx_inputs = _onnx_input()


def _run_onnx(work: Path, value: tuple[bytes, bool]) -> Any:
    """An ONNX model (maybe with external data) opened as tubeloc opens user models; one whose
    external data lies outside its folder must be refused."""
    from tubeloc.describe.calc import ort_session

    data, must_refuse = value
    folder = work / "model"
    (folder / "sub").mkdir(parents=True, exist_ok=True)
    raw = onnx_seeds()[2]
    (folder / "w.bin").write_bytes(raw)
    (work / "outside.bin").write_bytes(raw)
    session = ort_session(str(_write(folder, "model.onnx", data)), 1)
    if must_refuse:
        raise AssertionError("a model reading outside its folder was loaded")
    return session


# videos -------------------------------------------------------------------------------------------


def video_seed() -> bytes:
    """An 8-frame MJPG AVI (its index at the end, so a cut file still opens)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "seed.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
        for i in range(8):
            writer.write(np.full((24, 32, 3), i * 30, np.uint8))
        writer.release()
        return path.read_bytes()


@st.composite
def _video(draw: st.DrawFn, seed: bytes) -> bytes:
    if draw(st.booleans()):
        return seed[: draw(st.integers(0, len(seed)))]
    return draw(mutated([seed], header_dims=False))


def _run_video(work: Path, data: bytes) -> Any:
    """A generated video streamed with ``skip``: every frame the container declares is yielded
    or reported (the last one included)."""
    from tubeloc.io.frames import open_source

    source = open_source(_write(work, "video.avi", data), on_error="skip")
    frames = [f.index for f in source]
    reported = sorted(i for i, _ in source.skipped)
    if source.total is not None and sorted(frames + reported) != list(source.indices):
        raise AssertionError(f"{source.total} declared, yielded {frames}, reported {reported}")
    return frames


@functools.cache
def route_map_seed() -> bytes:
    """A valid two-experience route map (12 places, a lowres set), as file bytes."""
    import tempfile

    from tubeloc.route.routemap import DescriptorSet, FrameTable, RouteMap

    n = 12
    frames = FrameTable(np.arange(n), [f"{i}.png" for i in range(n)], np.zeros(n), np.zeros(n),
                        np.zeros(n), ["normal"] * n)  # fmt: skip
    rng = np.random.default_rng(0)
    route = RouteMap(frames, meta={"source": "x"})
    data = rng.integers(0, 255, (n, 8), dtype=np.uint8)
    route.add_descriptors(DescriptorSet("lowres:k", "lowres", {}, "l1", data, frames.frame_index))
    sub = RouteMap(frames, {"lowres:k": route.descriptor_sets["lowres:k"]})
    route.add_experience(sub, np.arange(n), "night")
    with tempfile.TemporaryDirectory() as tmp:
        return route.save(Path(tmp) / "seed.tlmap").read_bytes()


_MAP_CELLS = [
    ("frames", "frame_index"), ("frames", "motion"), ("frames", "name"), ("frames", "row"),
    ("frames", "experience"), ("descriptor_sets", "n"), ("descriptor_sets", "dim"),
    ("descriptor_sets", "metric"), ("descriptor_sets", "dtype"), ("descriptor_sets", "array"),
    ("descriptor_sets", "key"), ("descriptor_sets", "config"), ("arrays", "chunk"),
    ("arrays", "shape"), ("arrays", "dtype"), ("arrays", "data"), ("arrays", "name"),
    ("experiences", "id"), ("experiences", "meta"), ("experiences", "info"), ("meta", "value"),
    ("meta", "key"),
]  # fmt: skip
_MAP_VALUES = st.one_of(
    st.none(), st.integers(-(2**40), 2**40), st.floats(allow_nan=True), st.text(max_size=12),
    st.binary(max_size=12), json_scalar,
    st.sampled_from(["[]", "[-1]", "{}", "null", "<u1", "|O", "[3, 8]", "[1099511627776, 8]"]),
)  # fmt: skip
_MAP_SQL = st.sampled_from([
    "CREATE VIEW v AS SELECT * FROM meta",
    "CREATE TRIGGER t AFTER INSERT ON meta BEGIN DELETE FROM frames; END",
    "DELETE FROM frames", "DELETE FROM frames WHERE row >= 6", "DELETE FROM arrays",
    "DELETE FROM descriptor_sets", "DELETE FROM experiences WHERE id = 1", "DROP TABLE keyframes",
    "DELETE FROM meta WHERE key = 'schema_version'",
    "UPDATE meta SET value = '1' WHERE key = 'schema_version'",
    "UPDATE meta SET value = '99' WHERE key = 'schema_version'",
])  # fmt: skip
route_map_inputs = st.one_of(
    st.tuples(st.just("cell"), st.sampled_from(_MAP_CELLS), _MAP_VALUES, st.integers(0, 40)),
    st.tuples(st.just("sql"), st.lists(_MAP_SQL, min_size=1, max_size=3)),
    st.tuples(st.just("bytes"), mutated([route_map_seed()], header_dims=False)),
)


def _run_route_map(work: Path, value: tuple) -> Any:
    """A route map with inconsistent tables (a corrupted cell, hostile SQL, mutated file bytes):
    it loads whole (every descriptor set and experience readable) or is a ``DataError``."""
    import sqlite3

    from tubeloc.route.routemap import RouteMap

    path = _write(work, "map.tlmap", route_map_seed() if value[0] != "bytes" else value[1])
    if value[0] != "bytes":
        con = sqlite3.connect(path)
        try:
            with con:
                if value[0] == "cell":
                    (table, column), cell, which = value[1], value[2], value[3]
                    rowids = [r[0] for r in con.execute(f"SELECT rowid FROM {table}")]
                    if rowids:
                        con.execute(f"UPDATE {table} SET {column} = ? WHERE rowid = ?",
                                    (cell, rowids[which % len(rowids)]))  # fmt: skip
                else:
                    for q in value[1]:
                        con.execute(q)
        except (sqlite3.Error, OverflowError):
            return None  # SQLite refused the edit (or the value): nothing new to load
        finally:
            con.close()
    route = RouteMap.load(path)
    for key in route.descriptor_sets:
        np.asarray(route.descriptors(key).data).sum()
    for exp in route.experiences:
        exp.place_lookup()
        for key in exp.route.descriptor_sets:
            np.asarray(exp.route.descriptors(key).data).sum()
    return route


def loaders() -> list[Loader]:
    """Every loader under test."""
    return [
        Loader("ground truth CSV", gt_csv_inputs, _run_gt_csv),
        Loader("ground truth VPR-Bench JSON", gt_vprbench_inputs, _run_gt_vprbench),
        Loader("ground truth .npy (auto)", npy_inputs, _run_gt_npy),
        Loader("ground truth .npy matrix", npy_inputs, _run_gt_matrix_npy),
        Loader("ground truth .npy VPR-Bench", npy_inputs, _run_gt_vprbench_npy),
        Loader("ground truth BMP/PNG matrix", _matrix_image(), _run_gt_matrix_image),
        Loader("metadata CSV", metadata_inputs, _run_metadata),
        Loader("manifest TOML", manifest_inputs, _run_manifest),
        Loader("frame folder (mutated images)", image_inputs, _run_frames),
        Loader("image file (read_image)", image_inputs, _run_read_image),
        Loader("mask file (read_mask)", mask_inputs, _run_mask),
        Loader("video file (mutated, cut)", _video(video_seed()), _run_video),
        Loader("CLI option values", cli_inputs, _run_cli),
        Loader("--set NS.KEY=VALUE", set_inputs, _run_set),
        Loader("ONNX model (external data)", onnx_inputs, _run_onnx),
        Loader("route map (inconsistent tables)", route_map_inputs, _run_route_map),
    ]
