from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.errors import DataError
from tubeloc.io.frames import SourceOptions, natural_key, open_source


def _folder(tmp_path, n=12, size=(40, 30), names=None):
    d = tmp_path / "frames"
    d.mkdir()
    names = names or [f"img{i}.png" for i in range(n)]
    for i, name in enumerate(names):
        img = np.full((size[1], size[0], 3), i * 10 % 256, np.uint8)
        img[0, 0] = (i, 2 * i % 256, 3 * i % 256)
        cv2.imwrite(str(d / name), img)
    return d


def test_natural_sort() -> None:
    names = ["img10.png", "img2.png", "img1.png", "Img3.png"]
    assert sorted(names, key=natural_key) == ["img1.png", "img2.png", "Img3.png", "img10.png"]


def test_folder_order_selection_and_luma(tmp_path) -> None:
    d = _folder(tmp_path)
    src = open_source(d, start=2, stop=9, step=3)
    frames = list(src)
    assert [f.index for f in frames] == [2, 5, 8]
    assert [f.name for f in frames] == ["img2.png", "img5.png", "img8.png"]
    assert frames[0].image.shape == (30, 40) and frames[0].image.dtype == np.uint8
    assert len(src) == 3
    color = next(iter(open_source(d, luma=False, stop=1))).image
    assert color.shape == (30, 40, 3)
    # Luma = OpenCV's BT.601 gray conversion of the colour image.
    assert np.array_equal(
        next(iter(open_source(d, stop=1))).image, cv2.cvtColor(color, cv2.COLOR_BGR2GRAY)
    )


def test_streaming_is_lazy(tmp_path, monkeypatch) -> None:
    d = _folder(tmp_path, n=50)
    calls = []
    real = cv2.imdecode  # frames are read as bytes, checked, then decoded (tubeloc.imagefile)
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    it = iter(open_source(d))
    next(it)
    assert len(calls) == 1  # one frame decoded, not all 50


def test_resize_and_random_access(tmp_path) -> None:
    d = _folder(tmp_path)
    src = open_source(d, resize=(20, 10))
    assert next(iter(src)).image.shape == (10, 20)
    f = src.read(7)
    assert f.index == 7 and f.name == "img7.png"


def test_errors(tmp_path) -> None:
    with pytest.raises(DataError, match="no such file or folder"):
        open_source(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no images found"):
        open_source(empty)
    with pytest.raises(ValueError, match="step"):
        SourceOptions(step=0)


def test_mixed_sizes_refused(tmp_path) -> None:
    d = _folder(tmp_path, n=3)
    cv2.imwrite(str(d / "img3.png"), np.zeros((31, 40), np.uint8))
    with pytest.raises(DataError, match=r"img3.png\) is 40x31 but img0.png is 40x30"):
        list(open_source(d))


def test_corrupt_image_raise_or_skip(tmp_path) -> None:
    d = _folder(tmp_path, n=4)
    (d / "img2.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match=r"frame 2 \(img2.png\) unreadable"):
        list(open_source(d))
    src = open_source(d, on_error="skip")
    assert [f.index for f in src] == [0, 1, 3]
    assert src.skipped[0][0] == 2


def test_metadata_by_index_and_name(tmp_path) -> None:
    d = _folder(tmp_path, n=3)
    meta = tmp_path / "meta.csv"
    meta.write_text("frame,timestamp,lat,lon,x\n0,0.0,1.5,2.5,\nimg2.png,0.2,,,7\n")
    frames = list(open_source(d, metadata=str(meta)))
    assert frames[0].timestamp == 0.0 and frames[0].lat == 1.5 and frames[0].lon == 2.5
    assert np.isnan(frames[1].timestamp)
    assert frames[2].timestamp == 0.2 and frames[2].extra["x"] == 7.0
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,timestamp\nimg9.png,1\n")
    with pytest.raises(DataError, match=r"img9.png"):
        open_source(d, metadata=str(bad))
    nohead = tmp_path / "nohead.csv"
    nohead.write_text("0,1\n")
    with pytest.raises(DataError, match="'frame' column"):
        open_source(d, metadata=str(nohead))


def test_array_source() -> None:
    arr = np.arange(5 * 8 * 6, dtype=np.uint8).reshape(5, 8, 6)
    frames = list(open_source(arr, step=2))
    assert [f.index for f in frames] == [0, 2, 4]
    assert np.array_equal(frames[1].image, arr[2])
    with pytest.raises(ValueError, match="shape"):
        open_source(np.zeros((4, 4)))


def _write_video(path, n=15, size=(64, 48)):
    fourcc = cv2.VideoWriter_fourcc(*"MJPG")
    vw = cv2.VideoWriter(str(path), fourcc, 10.0, size)
    assert vw.isOpened()
    for i in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        cv2.putText(img, str(i), (5, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (255, 255, 255), 2)
        vw.write(img)
    vw.release()


def test_video_source(tmp_path) -> None:
    path = tmp_path / "clip.avi"
    _write_video(path)
    src = open_source(path)
    frames = list(src)
    assert [f.index for f in frames] == list(range(15))
    assert frames[0].image.shape == (48, 64)
    assert frames[3].timestamp == pytest.approx(0.3)
    sub = list(open_source(path, start=4, stop=10, step=2))
    assert [f.index for f in sub] == [4, 6, 8]
    # The selected frames are the right ones: compare with the full decode.
    assert np.abs(sub[1].image.astype(int) - frames[6].image.astype(int)).mean() < 2


def test_corrupt_video(tmp_path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 2048)
    with pytest.raises(DataError, match=r"bad.mp4"):
        open_source(bad)
    with pytest.raises(DataError, match="single image"):
        img = tmp_path / "one.png"
        cv2.imwrite(str(img), np.zeros((4, 4), np.uint8))
        open_source(img)


def test_total_ignores_the_selection(tmp_path) -> None:
    d = _folder(tmp_path)
    src = open_source(d, start=3, stop=8, step=2)
    assert len(src) == 3 and src.total == 12 and src.require_total() == 12
    arr = open_source(np.zeros((7, 4, 4), np.uint8), step=3)
    assert (len(arr), arr.total) == (3, 7)


def test_require_total_unknown_count(tmp_path, monkeypatch) -> None:
    from tubeloc.io.frames import FolderSource

    src = open_source(_folder(tmp_path, n=3))
    monkeypatch.setattr(FolderSource, "_available", lambda self: None)
    assert src.total is None
    with pytest.raises(DataError, match=r"frames: frame count unknown; cannot check the ground"):
        src.require_total()
    with pytest.raises(DataError, match="frame count unknown; no resampling"):
        src.require_total("no resampling")


def test_resize_kernels_and_bgra(tmp_path) -> None:
    # shrinking uses INTER_AREA, enlarging INTER_LINEAR (tubeloc.imageops.resize_to); BGRA
    # frames reduce to luma like BGR ones
    rng = np.random.default_rng(4)
    bgra = rng.integers(0, 256, (6, 30, 40, 4), dtype=np.uint8)
    gray = [cv2.cvtColor(f, cv2.COLOR_BGRA2GRAY) for f in bgra]
    small = next(iter(open_source(bgra, resize=(20, 15)))).image
    big = next(iter(open_source(bgra, resize=(80, 60)))).image
    assert np.array_equal(small, cv2.resize(gray[0], (20, 15), interpolation=cv2.INTER_AREA))
    assert np.array_equal(big, cv2.resize(gray[0], (80, 60), interpolation=cv2.INTER_LINEAR))
    assert np.array_equal(next(iter(open_source(bgra))).image, gray[0])
