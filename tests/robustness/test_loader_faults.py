"""The fault classes of issue 12 (input side), each with generated bad inputs where it can be.

Tracebacks instead of one-line errors (item 2), silent wrong answers (item 3), valid input refused
(item 6), messages without a name (item 7), missing resource limits (item 8), ONNX external data
(item 9). The generic property over every loader is in ``test_fuzz_loaders.py``.
"""

from __future__ import annotations

import math
import struct
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))  # fuzzcases.py, shared with benchmarks/fuzz.py
import fuzzcases

from tubeloc.cli import main
from tubeloc.errors import ConfigError, DataError
from tubeloc.imageops import read_image
from tubeloc.io.dataset import load_manifest
from tubeloc.io.frames import open_source
from tubeloc.io.groundtruth import read_matrix, read_pairs_csv, read_vprbench
from tubeloc.io.metadata import read_metadata
from tubeloc.safeload import load_npy

FEW = settings(max_examples=25, derandomize=True, deadline=None, database=None)

# ---- ground truth -------------------------------------------------------------------------------


@FEW
@given(st.sampled_from(["inf", "-inf", "nan", "1e400", "-1", "-0.5", "-1e30"]))
def test_csv_tolerance_must_be_finite_and_non_negative(tmp_path_factory, tol: str) -> None:
    p = tmp_path_factory.mktemp("csv") / "gt.csv"
    p.write_text(f"0,1,{tol}\n", encoding="utf-8")
    with pytest.raises(DataError, match=r"gt\.csv:1: tolerance .* finite number >= 0"):
        read_pairs_csv(p, 3, 5)


def test_csv_rows_with_wide_tolerances_are_merged(tmp_path: Path) -> None:
    """Rows x tolerance no longer sets the memory: overlapping rows become one band."""
    p = tmp_path / "gt.csv"
    p.write_text("".join(f"{q % 3},{r},1e9\n" for q in range(3) for r in range(3000)), "utf-8")
    gt = read_pairs_csv(p, 3, 5000)
    assert [gt.accepted(q).size for q in range(3)] == [5000, 5000, 5000]
    p.write_text("0,10,2\n0,13,1\n0,30\n", "utf-8")
    assert read_pairs_csv(p, 1, 40).accepted(0).tolist() == [8, 9, 10, 11, 12, 13, 14, 30]


def test_csv_and_metadata_with_a_bom_are_read(tmp_path: Path) -> None:
    gt = tmp_path / "gt.csv"
    gt.write_bytes(b"\xef\xbb\xbfquery,reference\n0,1\n1,2\n")
    assert read_pairs_csv(gt, 2, 3).accepted(1).tolist() == [2]
    meta = tmp_path / "meta.csv"
    meta.write_bytes(b"\xef\xbb\xbfframe,lat,lon\n0,1.5,2.5\n")
    assert read_metadata(meta) == {0: {"lat": 1.5, "lon": 2.5}}


@pytest.mark.parametrize("reader", ["csv", "metadata", "json", "toml"])
def test_undecodable_text_names_the_file(tmp_path: Path, reader: str) -> None:
    p = tmp_path / f"bad.{reader}"
    p.write_bytes(b"frame,lat\n0,1\n\xff\xfe\x00bad\n")
    call = {
        "csv": lambda: read_pairs_csv(p, 2, 2),
        "metadata": lambda: read_metadata(p),
        "json": lambda: read_vprbench(p, 2, 2),
        "toml": lambda: load_manifest(p),
    }[reader]
    with pytest.raises((DataError, ConfigError), match=rf"bad\.{reader}.*not UTF-8"):
        call()


@FEW
@given(
    st.one_of(
        st.just(10**30),
        st.integers(2**63, 2**80),
        st.floats(allow_nan=True, allow_infinity=True).filter(lambda f: not f.is_integer()),
        st.text(max_size=3),
        st.booleans(),
        st.lists(st.lists(st.integers(0, 3), max_size=2), min_size=1, max_size=2),
    )
)
def test_vprbench_reference_values(tmp_path_factory, ref) -> None:
    import json

    p = tmp_path_factory.mktemp("vpr") / "gt.json"
    p.write_text(json.dumps([[0, [0]], [1, [ref]]], allow_nan=True), encoding="utf-8")
    if isinstance(ref, int) and not isinstance(ref, bool):  # a huge index: outside, dropped
        assert read_vprbench(p, 2, 3).accepted(1).size == 0
    else:
        with pytest.raises(DataError, match=r"gt\.json: item 1 \(query 1\): reference"):
            read_vprbench(p, 2, 3)


@FEW
@given(st.integers(-(2**40), -1) | st.integers(3, 2**70))
def test_vprbench_query_outside_the_traversal_is_refused(tmp_path_factory, q: int) -> None:
    import json

    p = tmp_path_factory.mktemp("vpr") / "gt.json"
    # q replaces query 0: before the fix query 0 silently lost its match when q == -1
    p.write_text(json.dumps([[q, [0]], [1, [1]], [2, [2]]]), encoding="utf-8")
    with pytest.raises(DataError, match=rf"gt\.json: query {q} outside the query traversal"):
        read_vprbench(p, 3, 3)


def test_vprbench_duplicate_query_and_bad_json_are_named(tmp_path: Path) -> None:
    p = tmp_path / "gt.json"
    p.write_text("[[0, [0]], [0, [1]]]", encoding="utf-8")
    with pytest.raises(DataError, match=r"gt\.json: item 1: query 0 is listed twice"):
        read_vprbench(p, 2, 2)
    p.write_text("[[0, [0]],", encoding="utf-8")
    with pytest.raises(DataError, match=r"gt\.json: not valid JSON \(.*line 1 column"):
        read_vprbench(p, 2, 2)
    p.write_text("[" * 100_000, encoding="utf-8")
    with pytest.raises(DataError, match=r"gt\.json: JSON nested too deeply"):
        read_vprbench(p, 2, 2)


@pytest.mark.parametrize("content", [b"", b"query,ref\n0,1\n", b"\x93NUMP", b"(lp0\nI1\na."])
def test_zero_byte_text_and_cut_npy(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "gt.npy"
    p.write_bytes(content)
    with pytest.raises(DataError, match=r"gt\.npy: not a (readable )?\.npy"):
        load_npy(p, "ground truth")


@FEW
@given(st.sampled_from([math.nan, math.inf, -math.inf]), st.integers(0, 47))
def test_non_finite_matrix_is_refused(tmp_path_factory, bad: float, at: int) -> None:
    m = np.eye(8, 6, dtype=np.float64)
    m.flat[at] = bad
    p = tmp_path_factory.mktemp("m") / "gt.npy"
    np.save(p, m)
    with pytest.raises(DataError, match=r"gt\.npy: ground-truth matrix holds .*(NaN|infinite)"):
        read_matrix(p, 6, 8)


def test_matrix_of_the_wrong_dtype_or_size(tmp_path: Path) -> None:
    p = tmp_path / "gt.npy"
    np.save(p, np.array([["a", "b"], ["c", "d"]]))
    with pytest.raises(DataError, match=r"must be boolean or numeric"):
        read_matrix(p, 2, 2)
    np.save(p, np.ones((3, 3), bool))
    with pytest.raises(DataError, match=r"is 3 x 3 but the traversals have 2 queries"):
        read_matrix(p, 2, 5)


def test_matrix_image_size_is_checked_before_decoding(tmp_path: Path, monkeypatch) -> None:
    p = tmp_path / "gt.png"
    cv2.imwrite(str(p), np.zeros((4, 5), np.uint8))
    monkeypatch.setattr(cv2, "imdecode", lambda *a: pytest.fail("decoded a misfit matrix"))
    with pytest.raises(DataError, match=r"gt\.png is 4 x 5 but the traversals have 6 queries"):
        read_matrix(p, 6, 8)


# ---- manifests ----------------------------------------------------------------------------------

_GOOD = 'version = 1\n[traversals.a]\npath = "a"\n[traversals.b]\npath = "b"\n'
_PAIR = '[[pairs]]\nreference = "a"\nquery = "b"\n'


@FEW
@given(
    st.sampled_from(["path", "metadata", "condition"]),
    st.sampled_from(["5", "1979-05-27", "1979-05-27T07:32:00", "[1, 2]", "{x = 1}", "true", "1.5"]),
)
def test_manifest_string_fields_refuse_other_types(tmp_path_factory, key: str, value: str) -> None:
    p = tmp_path_factory.mktemp("m") / "ds.toml"
    extra = f'path = "x"\n{key} = {value}\n' if key != "path" else f"path = {value}\n"
    p.write_text(f"version = 1\n[traversals.a]\n{extra}", encoding="utf-8")
    with pytest.raises(ConfigError, match=rf"ds\.toml: traversal 'a': {key} must be a string"):
        load_manifest(p)


_REST = _GOOD.replace("version = 1\n", "")  # a manifest without its version line


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("version = 2\n" + _REST, r"version = 2: this tubeloc reads manifest version 1"),
        ('version = "one"\n' + _REST, r"version = 'one'"),
        ("version = true\n" + _REST, r"version = True"),
        ("pairs = 5\n" + _REST, r"pairs must be \[\[pairs\]\] tables, got int 5"),
        ("name = 1979-05-27\n" + _REST, r"name must be a string, got date"),
        (_GOOD + _PAIR + 'radius = "abc"', r"pair 0: radius = 'abc' must be a number of metres"),
        (_GOOD + _PAIR + "radius = -3.0", r"pair 0: radius = -3.0 must be a finite number > 0"),
        (_GOOD + _PAIR + "radius = nan", r"pair 0: radius = nan must be a finite number > 0"),
        (_GOOD + _PAIR + 'gt_kind = "bogus"', r"pair 0: gt_kind = 'bogus' \(valid: auto, csv"),
        (_GOOD + _PAIR + 'orientation = "x"', r"pair 0: orientation = 'x'"),
        (_GOOD + _PAIR + "gt = 5", r"pair 0: gt must be a string, got int 5"),
    ],
)
def test_manifest_fields(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "ds.toml"
    p.write_text(text + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=rf"ds\.toml: {message}"):
        load_manifest(p)


def test_manifest_valid_forms_still_load(tmp_path: Path) -> None:
    p = tmp_path / "ds.toml"
    p.write_bytes(b"\xef\xbb\xbf" + (_GOOD + _PAIR + 'gt = "positions"\nradius = 10\n').encode())
    ds = load_manifest(p)
    assert ds.pairs[0].radius == 10.0 and ds.traversals["a"].path == tmp_path / "a"


# ---- image files and frame sources --------------------------------------------------------------


def _jpeg(h: int = 120, w: int = 160) -> bytes:
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([x % 256, y % 256, (x + y) % 256], -1).astype(np.uint8)
    return cv2.imencode(".jpg", img)[1].tobytes()


@FEW
@given(st.floats(0.05, 0.995))
def test_truncated_jpeg_is_detected(tmp_path_factory, keep: float) -> None:
    """libjpeg decodes a cut JPEG as grey with only a stderr warning; tubeloc refuses it."""
    data = _jpeg()
    p = tmp_path_factory.mktemp("j") / "cut.jpg"
    p.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(DataError, match=r"cut\.jpg is not a readable image: truncated JPEG"):
        read_image(p)


@FEW
@given(st.floats(0.05, 0.995), st.sampled_from([".png", ".bmp", ".ppm", ".pgm", ".webp"]))
def test_truncated_images_of_every_format(tmp_path_factory, keep: float, ext: str) -> None:
    img = np.random.default_rng(0).integers(0, 255, (40, 50, 3), dtype=np.uint8)
    data = cv2.imencode(ext, img if ext != ".pgm" else img[:, :, 0])[1].tobytes()
    p = tmp_path_factory.mktemp("t") / f"cut{ext}"
    p.write_bytes(data[: max(20, int(len(data) * keep))])
    with pytest.raises(DataError, match=r"is not a readable image: (truncated|cannot decode)"):
        read_image(p)


def _png_declaring(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk + b"\x00" * 64


@FEW
@given(st.integers(20_000, 2**31 - 1), st.integers(20_000, 2**31 - 1), st.sampled_from("pbj"))
def test_decompression_bombs_are_refused_before_decoding(
    tmp_path_factory, width: int, height: int, fmt: str
) -> None:
    if fmt == "p":
        data, name = _png_declaring(width, height), "bomb.png"
    elif fmt == "b":
        data = bytearray(cv2.imencode(".bmp", np.zeros((4, 4, 3), np.uint8))[1].tobytes())
        data[18:26] = struct.pack("<ii", width, height)
        data, name = bytes(data), "bomb.bmp"
    else:
        data = bytearray(_jpeg(16, 16))
        at = data.find(b"\xff\xc0")
        data[at + 5 : at + 9] = struct.pack(">HH", min(height, 0xFFFF), min(width, 0xFFFF))
        data, name = bytes(data), "bomb.jpg"
    p = tmp_path_factory.mktemp("b") / name
    p.write_bytes(data)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cv2, "imdecode", lambda *a, **k: pytest.fail("decoded a bomb"))
        with pytest.raises(DataError, match=r"header declares .* pixels, more than the limit"):
            read_image(p)


def test_image_limit_is_configurable(tmp_path: Path, monkeypatch) -> None:
    p = tmp_path / "a.png"
    cv2.imwrite(str(p), np.zeros((30, 40), np.uint8))
    monkeypatch.setenv("TUBELOC_MAX_IMAGE_PIXELS", "1000")
    with pytest.raises(DataError, match=r"40x30 = 1,200 pixels, more than the limit 1,000"):
        read_image(p)
    monkeypatch.setenv("TUBELOC_MAX_IMAGE_PIXELS", "1200")
    assert read_image(p).shape == (30, 40, 3)
    monkeypatch.setenv("TUBELOC_MAX_IMAGE_PIXELS", "lots")
    with pytest.raises(ConfigError, match=r"TUBELOC_MAX_IMAGE_PIXELS='lots'"):
        read_image(p)


def _folder(tmp_path: Path, n: int = 5) -> Path:
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(n):
        (d / f"{i:03d}.jpg").write_bytes(_jpeg(48, 64))
    return d


@pytest.mark.parametrize("bad", [0, 2, 4])  # the last frame too
def test_skip_bad_frames_skips_and_reports_truncated_jpegs(tmp_path: Path, bad: int) -> None:
    d = _folder(tmp_path)
    f = d / f"{bad:03d}.jpg"
    f.write_bytes(f.read_bytes()[:400])
    with pytest.raises(DataError, match=rf"frame {bad} \({bad:03d}\.jpg\) unreadable: truncated"):
        list(open_source(d))
    src = open_source(d, on_error="skip")
    assert [x.index for x in src] == [i for i in range(5) if i != bad]
    assert [i for i, _ in src.skipped] == [bad]


def _video(path: Path, n: int = 10) -> bytes:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(n):
        w.write(np.full((24, 32, 3), i * 20, np.uint8))
    w.release()
    return path.read_bytes()


@FEW
@given(st.floats(0.75, 0.999))
def test_cut_video_reports_every_missing_frame(tmp_path_factory, keep: float) -> None:
    """Every frame the container declares is yielded or reported (the last one was not)."""
    tmp = tmp_path_factory.mktemp("v")
    data = _video(tmp / "full.avi")
    cut = tmp / "cut.avi"
    cut.write_bytes(data[: int(len(data) * keep)])
    try:
        src = open_source(cut, on_error="skip")
    except DataError:
        return  # cut inside the header: refused
    got = [f.index for f in src]
    skipped = [i for i, _ in src.skipped]
    assert sorted(got + skipped) == list(range(src.require_total()))
    if skipped:
        with pytest.raises(DataError, match=r"cut\.avi: frame \d+ .*unreadable"):
            list(open_source(cut))


def test_clean_on_a_truncated_video_fails(tmp_path: Path, capsys) -> None:
    data = _video(tmp_path / "full.avi")
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.9)])
    (tmp_path / "masks").mkdir()
    cv2.imwrite(str(tmp_path / "masks" / "frame_000001.png"), np.zeros((24, 32), np.uint8))
    code = main(["clean", str(cut), "--masks", str(tmp_path / "masks"), "-o", str(tmp_path / "o")])
    assert code == 1
    assert "stream ended at frame" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert main(["clean", str(tmp_path / "full.avi"), "--masks", str(tmp_path / "masks"),
                 "-o", str(tmp_path / "ok")]) == 0  # fmt: skip
    assert len(list((tmp_path / "ok").glob("*.png"))) == 10


# ---- command-line option values -----------------------------------------------------------------


_RUN = ["inpaint", "run", "a.png", "--mask", "m.png", "-o", "o.png"]
_EVAL = ["eval", "--reference", "r", "--query", "q", "--gt", "none", "--out", "o"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([*_RUN, "--threshold=2"], "--threshold: '2' is outside [0, 1]"),
        ([*_RUN, "--threshold=-1"], "--threshold: '-1' is outside"),
        ([*_RUN, "--threshold=nan"], "--threshold: 'nan' is outside"),
        ([*_RUN, "--dilate=-3"], "--dilate: '-3' is outside"),
        (["map", "build", "f", "-o", "m.tlmap", "--resize=20000x20000"], "MAX_WORK_PIXELS"),
        (["inpaint", "masks", "--kind", "rect", "--size", "100000", "--out", "o"], "MAX_WORK"),
        ([*_EVAL, "--tolerance", "2,-1"], "expected integers >= 0"),
        ([*_EVAL, "--query-resize", "0x4"], "must be positive"),
    ],
)
def test_cli_refuses_bad_option_values(argv: list[str], message: str, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e999"])
def test_set_refuses_non_finite_numbers(value: str) -> None:
    from tubeloc.match import MATCHERS

    with pytest.raises(ConfigError, match=r"expected a (finite )?number"):
        MATCHERS.make_config("seqslam", {"v_min": value})


def test_large_dilation_is_cheap_and_exact(tmp_path: Path) -> None:
    from tubeloc.inpaint.mask_io import dilate

    mask = np.zeros((50, 60), bool)
    mask[10, 20] = True
    grown = dilate(mask, 100_000)  # a kernel this size would ask OpenCV for 40 GB
    assert grown.all()
    yy, xx = np.mgrid[0:50, 0:60]
    disk = (yy - 10) ** 2 + (xx - 20) ** 2 <= 70**2
    np.testing.assert_array_equal(dilate(mask, 70), disk)


def test_resize_limit_is_configurable(monkeypatch) -> None:
    from tubeloc.io.frames import SourceOptions

    with pytest.raises(ConfigError, match=r"resize: 5000x5000 .* TUBELOC_MAX_WORK_PIXELS"):
        SourceOptions(resize=(5000, 5000))
    monkeypatch.setenv("TUBELOC_MAX_WORK_PIXELS", "25_000_000")
    assert SourceOptions(resize=(5000, 5000)).resize == (5000, 5000)


# ---- ONNX external data -------------------------------------------------------------------------


@pytest.mark.parametrize("location", ["../outside.bin", "/etc/hostname", "sub/../../outside.bin"])
def test_onnx_external_data_outside_the_model_folder_is_refused(tmp_path: Path, location) -> None:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from tubeloc.describe.onnx_model import OnnxConfig, OnnxDescriptor

    weight = numpy_helper.from_array(np.ones((1, 1, 1, 1), np.float32), "W")
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 1, 8, 8])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, 1, 8, 8])
    graph = helper.make_graph([helper.make_node("Conv", ["x", "W"], ["y"])], "g", [x], [y])
    graph.initializer.append(weight)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    folder = tmp_path / "model"
    folder.mkdir()
    raw = np.ones(1, np.float32).tobytes()
    (folder / "w.bin").write_bytes(raw)
    (tmp_path / "outside.bin").write_bytes(raw)
    t = model.graph.initializer[0]
    t.ClearField("raw_data")
    t.data_location = TensorProto.EXTERNAL
    for key, val in (("location", "w.bin"), ("offset", "0"), ("length", "4")):
        e = t.external_data.add()
        e.key, e.value = key, val
    good = folder / "good.onnx"
    onnx.save(model, str(good))
    cfg = dict(input_size=(8, 8), channels="gray", mean=(0.0,), std=(1.0,))
    assert OnnxDescriptor(OnnxConfig(path=str(good), **cfg)).dim == 64
    t.external_data[0].value = location
    bad = folder / "bad.onnx"
    onnx.save(model, str(bad))
    with pytest.raises(DataError, match=r"bad\.onnx: tensor 'W' reads external data from"):
        _ = OnnxDescriptor(OnnxConfig(path=str(bad), **cfg)).dim


def test_eval_skip_bad_frames_reports_the_skipped_last_frame(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(0)
    for name in ("r", "q"):
        (tmp_path / name).mkdir()
    for i in range(8):
        img = cv2.imencode(".jpg", rng.integers(0, 255, (48, 64), dtype=np.uint8))[1].tobytes()
        (tmp_path / "r" / f"{i:03d}.jpg").write_bytes(img)
        (tmp_path / "q" / f"{i:03d}.jpg").write_bytes(img if i < 7 else img[: len(img) // 3])
    argv = ["eval", "--reference", str(tmp_path / "r"), "--query", str(tmp_path / "q"),
            "--gt", "synchronized", "--methods", "nn", "--no-plots"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "e1")]) == 1
    assert "frame 7 (007.jpg) unreadable: truncated JPEG" in capsys.readouterr().err
    assert main([*argv, "--out", str(tmp_path / "e2"), "--query-skip-bad-frames"]) == 0
    assert "1 unreadable query frame(s) skipped: 7" in capsys.readouterr().err


@FEW
@given(
    st.sampled_from([".jpg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".webp"]),
    st.sampled_from([cv2.IMREAD_COLOR, cv2.IMREAD_GRAYSCALE, cv2.IMREAD_UNCHANGED]),
    st.integers(1, 40),
    st.integers(1, 40),
)
def test_valid_images_decode_as_opencv_reads_them(tmp_path_factory, ext, flag, h, w) -> None:
    """The checks change nothing for a valid file: the same pixels as ``cv2.imread``."""
    from tubeloc import imagefile

    img = np.random.default_rng(h * 41 + w).integers(0, 255, (h, w, 3), dtype=np.uint8)
    p = tmp_path_factory.mktemp("ok") / f"a{ext}"
    assert cv2.imwrite(str(p), img[:, :, 0] if ext == ".pgm" else img)
    np.testing.assert_array_equal(imagefile.read(p, flag), cv2.imread(str(p), flag))


@pytest.mark.parametrize("name", [b"ab\x00de.bin", b"ab\xebde.bin"])  # found by benchmarks/fuzz.py
def test_onnx_location_with_a_nul_or_invalid_utf8_is_refused(tmp_path: Path, name: bytes) -> None:
    import onnx

    from tubeloc.describe.calc import ort_session

    _, external, raw = fuzzcases.onnx_seeds()
    proto = onnx.ModelProto()
    proto.ParseFromString(external)
    proto.graph.initializer[0].external_data[0].value = "abcde.bin"
    data = proto.SerializeToString().replace(b"abcde.bin", name)  # same length: still valid
    (tmp_path / "abcde.bin").write_bytes(raw)
    (tmp_path / "m.onnx").write_bytes(data)
    with pytest.raises(DataError, match=r"m\.onnx: tensor 'W' names an unusable external-data"):
        ort_session(str(tmp_path / "m.onnx"), 1)
