"""``tubeloc clean``: object removal in sequences with folder masks or person masks."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.cli import main

HAS_MEDIAPIPE = importlib.util.find_spec("mediapipe") is not None


def _frames(folder: Path, n: int = 4) -> list[np.ndarray]:
    folder.mkdir()
    rng = np.random.default_rng(0)
    world = cv2.GaussianBlur(rng.random((40, 120, 3)).astype(np.float32), (0, 0), 2)
    world = cv2.normalize(world, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    frames = []
    for i in range(n):
        f = world[:, 8 * i : 8 * i + 56].copy()
        cv2.imwrite(str(folder / f"f{i:03d}.png"), f)
        frames.append(f)
    return frames


def _masks(folder: Path, stems: list[str], shape: tuple[int, int] = (40, 56)) -> None:
    folder.mkdir()
    for s in stems:
        m = np.zeros(shape, np.uint8)
        m[10:22, 15:30] = 255  # a "pedestrian"
        cv2.imwrite(str(folder / f"{s}.png"), m)


def _clean(frames: Path, out: Path, *extra: str) -> int:
    """``tubeloc clean FRAMES -o OUT EXTRA...``."""
    return main(["clean", str(frames), "-o", str(out), *extra])


def test_clean_with_folder_masks(tmp_path: Path, capsys) -> None:
    frames = _frames(tmp_path / "frames")
    _masks(tmp_path / "masks", ["f000", "f001", "f003_mask"])  # f002 has nothing to remove
    out = tmp_path / "clean"
    extra = ["--model", "telea", "--dilate", "1", "--save-masks"]
    assert _clean(tmp_path / "frames", out, "--masks", str(tmp_path / "masks"), *extra) == 0
    assert "3 frame(s) cleaned" in capsys.readouterr().out
    assert sorted(p.name for p in out.glob("*.png")) == [f"f{i:03d}.png" for i in range(4)]
    assert len(list((out / "masks").glob("*.png"))) == 4
    for i, frame in enumerate(frames):
        res = cv2.imread(str(out / f"f{i:03d}.png"))
        hole = cv2.imread(str(out / "masks" / f"f{i:03d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        assert np.array_equal(res[~hole], frame[~hole])
        if i == 2:
            assert not hole.any() and np.array_equal(res, frame)
        else:
            assert hole.sum() > 12 * 15  # dilated
            assert not np.array_equal(res[hole], frame[hole])


def test_clean_refuses_and_bad_inputs(tmp_path: Path, capsys) -> None:
    frames, masks, o = tmp_path / "frames", str(tmp_path / "masks"), tmp_path / "o"
    _frames(frames)
    _masks(tmp_path / "masks", ["f000"])
    out = tmp_path / "clean"
    out.mkdir()
    (out / "mine.png").write_bytes(b"keep")
    assert _clean(frames, out, "--masks", masks) == 1
    assert (out / "mine.png").read_bytes() == b"keep" and len(list(out.iterdir())) == 1
    assert _clean(tmp_path / "nope", o, "--masks", masks) == 1
    assert _clean(frames, o, "--masks", str(tmp_path / "nomasks")) == 1
    assert _clean(frames, o) == 2  # no mask source
    assert _clean(frames, o, "--masks", masks, "--model", "lama") == 2
    _masks(tmp_path / "small", ["f000"], (20, 28))
    capsys.readouterr()
    assert _clean(frames, o, "--masks", str(tmp_path / "small")) == 1
    assert "28×20 but the image is 56×40" in capsys.readouterr().err
    assert not o.exists()  # atomic: nothing half-written
    assert _clean(frames, o, "--masks", str(tmp_path / "small"), "--resize-mask") == 0


def test_clean_video(tmp_path: Path) -> None:
    frames = [np.full((48, 64, 3), 60 + 20 * i, np.uint8) for i in range(3)]
    video = tmp_path / "v.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 5, (64, 48))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write mp4")
    for f in frames:
        writer.write(f)
    writer.release()
    _masks(tmp_path / "masks", ["frame_000001"], (48, 64))
    out = tmp_path / "clean"
    assert _clean(video, out, "--masks", str(tmp_path / "masks")) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [".tubeloc-output.json", *(f"frame_{i:06d}.png" for i in range(3))]


@pytest.mark.skipif(HAS_MEDIAPIPE, reason="mediapipe is installed")
def test_persons_without_mediapipe_is_a_clear_error(tmp_path: Path, capsys) -> None:
    _frames(tmp_path / "frames")
    assert _clean(tmp_path / "frames", tmp_path / "o", "--persons") == 1
    err = capsys.readouterr().err
    assert "mediapipe 0.10.14" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(not HAS_MEDIAPIPE, reason="mediapipe (the 'persons' extra) not installed")
def test_persons_with_mediapipe(tmp_path: Path) -> None:
    from tubeloc.inpaint.persons import PersonConfig, PersonSegmenter

    segmenter = PersonSegmenter(PersonConfig())
    blank = np.full((144, 256, 3), 200, np.uint8)
    mask = segmenter(blank)
    assert mask.shape == (144, 256) and mask.dtype == bool
    assert mask.mean() < 0.05  # nobody on a blank wall
    segmenter.close()


@pytest.mark.skipif(not HAS_MEDIAPIPE, reason="mediapipe (the 'persons' extra) not installed")
def test_clean_persons_end_to_end(tmp_path: Path) -> None:
    _frames(tmp_path / "frames", n=2)
    out = tmp_path / "clean"
    assert _clean(tmp_path / "frames", out, "--persons", "--dilate", "2", "--save-masks") == 0
    assert sorted(p.name for p in out.glob("*.png")) == ["f000.png", "f001.png"]
    assert len(list((out / "masks").glob("*.png"))) == 2
