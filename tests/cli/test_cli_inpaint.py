"""``tubeloc inpaint masks|eval|run`` end to end on tiny synthetic images."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubeloc.cli import main


def _texture(seed: int, h: int = 48, w: int = 64) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), 3)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX)
    return base.astype(np.uint8)


@pytest.fixture
def images(tmp_path: Path) -> Path:
    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"im{i}.png"), _texture(i))
    return folder


def _mask_file(path: Path, h: int = 48, w: int = 64) -> Path:
    m = np.zeros((h, w), np.uint8)
    m[10:25, 20:40] = 255
    cv2.imwrite(str(path), m)
    return path


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


# ---- masks -------------------------------------------------------------------------------------


def _masks(out: Path, *extra: str) -> int:
    """``tubeloc inpaint masks --out OUT EXTRA...``."""
    return main(["inpaint", "masks", "--out", str(out), *extra])


def test_masks_command(tmp_path: Path, capsys) -> None:
    out = tmp_path / "m"
    freeform = ["--kind", "freeform", "--n", "4", "--seed", "3", "--size", "32"]
    assert _masks(out, *freeform) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["n"] == 4 and index["kind"] == "freeform" and index["polarity"] == "white = hole"
    assert len(list(out.glob("*.png"))) == 4
    m = cv2.imread(str(out / "00000.png"), cv2.IMREAD_GRAYSCALE)
    assert m.shape == (32, 32) and set(np.unique(m)) <= {0, 255}
    assert index["masks"][0]["hole_ratio"] == pytest.approx((m > 0).mean(), abs=1e-4)
    before = _snapshot(out)
    assert _masks(out, "--kind", "rect", "--n", "2") == 1
    assert _snapshot(out) == before  # refused, nothing changed
    assert "exists" in capsys.readouterr().err
    assert _masks(tmp_path / "m2", *freeform) == 0
    assert _snapshot(tmp_path / "m2") == before  # reproducible
    assert _masks(tmp_path / "x", "--kind", "blobs") == 2
    assert _masks(tmp_path / "y", "--kind", "rect", "--set", "rect.min_side=0.5", "--n", "2") == 0


# ---- eval --------------------------------------------------------------------------------------


def test_eval_results_schema(images: Path, tmp_path: Path) -> None:
    masks_dir = tmp_path / "mymasks"
    masks_dir.mkdir()
    _mask_file(masks_dir / "a.png")
    out = tmp_path / "ev"
    args = ["inpaint", "eval", "--images", str(images), "--masks", f"rect,freeform,ca,{masks_dir}"]
    args += ["--n", "2", "--seed", "0", "--size", "32", "--methods", "telea,ns"]
    assert main([*args, "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["methods"]) == {"telea", "ns"}
    for table in results["methods"].values():
        assert set(table) == {"rect", "freeform", "ca", "file_mymasks", "mixture"}
        for kind, row in table.items():
            for key in ("psnr", "ssim", "l1_percent", "psnr_hole"):
                assert isinstance(row[key], float), (kind, key)
            assert row["n"] == (6 if kind == "mixture" else 2)
            assert 5 < row["psnr"] < 100 and 0 < row["ssim"] <= 1
            assert row["psnr_hole"] < row["psnr"]
    assert results["timing"]["telea"]["seconds_per_image"] > 0
    lines = (out / "per_image.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * 4 * 2  # header + methods × kinds × n
    assert (out / "report.html").is_file() and (out / "grid_rect.png").is_file()
    assert len(list((out / "masks" / "ca").glob("*.png"))) == 2
    saved = out / "masks" / "file_mymasks"  # a folder is a fixed set: file i → mask i (cycled)
    assert (saved / "00000.png").read_bytes() == (saved / "00001.png").read_bytes()


def test_eval_bad_inputs(images: Path, tmp_path: Path, capsys) -> None:
    base = ["inpaint", "eval", "--n", "1", "--size", "32"]
    out = str(tmp_path / "o")
    assert main([*base, "--images", str(images), "--methods", "telea,lama", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "unknown method 'lama'" in err and len(err.strip().splitlines()) == 1
    assert main([*base, "--images", str(tmp_path / "none"), "--out", out]) == 1
    (tmp_path / "empty").mkdir()
    assert main([*base, "--images", str(tmp_path / "empty"), "--out", out]) == 1
    assert "holds no images" in capsys.readouterr().err
    assert main([*base, "--images", str(images), "--masks", "rect,stars", "--out", out]) == 2
    assert "unknown mask kind 'stars'" in capsys.readouterr().err
    deepgin = ["--methods", "deepgin", "--weights", f"deepgin={tmp_path / 'missing.pt'}"]
    assert main([*base, "--images", str(images), *deepgin, "--out", out]) == 1
    err = capsys.readouterr().err
    assert "deepgin: not available" in err and len(err.strip().splitlines()) == 1
    assert main([*base, "--images", str(images), "--lpips-weights", "x.pt", "--out", out]) == 2
    assert "LPIPS" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written by failed runs
    existing = tmp_path / "full"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    assert main([*base, "--images", str(images), "--out", str(existing)]) == 1
    assert (existing / "keep.txt").read_text() == "mine"


@pytest.mark.realdata
@pytest.mark.slow
def test_eval_on_test_split_and_objects(data_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "ev"
    rc = main(
        [
            "inpaint",
            "eval",
            "--images",
            "test",
            "--data-root",
            str(data_root),
            "--masks",
            f"objects_coco,objects_camvid,objects_davis,{data_root}/inpaint/masks/nvidia_irregular",
            "--n",
            "1",
            "--size",
            "64",
            "--methods",
            "telea",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    table = json.loads((out / "results.json").read_text())["methods"]["telea"]
    assert {f"nvidia_g{g}" for g in range(6)} | {"objects_coco", "mixture"} <= set(table)
    # larger NVIDIA groups = larger holes = lower PSNR (on average; one image, so loosely)
    assert table["nvidia_g0"]["hole_ratio"] < table["nvidia_g5"]["hole_ratio"]


# ---- run ---------------------------------------------------------------------------------------


def _run(image: Path, mask: Path, out: Path, *extra: str) -> int:
    """``tubeloc inpaint run IMAGE --mask MASK -o OUT EXTRA...``."""
    return main(["inpaint", "run", str(image), "--mask", str(mask), "-o", str(out), *extra])


def test_run_single_image(images: Path, tmp_path: Path, capsys) -> None:
    mask = _mask_file(tmp_path / "mask.png")
    out = tmp_path / "out.png"
    assert _run(images / "im0.png", mask, out, "--model", "ns") == 0
    src = cv2.imread(str(images / "im0.png"))
    res = cv2.imread(str(out))
    hole = cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE) > 127
    assert np.array_equal(res[~hole], src[~hole]) and not np.array_equal(res[hole], src[hole])
    before = out.read_bytes()
    assert _run(images / "im0.png", mask, out, "--model", "telea") == 1
    assert out.read_bytes() == before and "--overwrite" in capsys.readouterr().err
    assert _run(images / "im0.png", mask, out, "--model", "telea", "--overwrite") == 0
    assert out.read_bytes() != before
    # the mask inverted (black = hole) with --invert gives the same result
    inv = tmp_path / "inv.png"
    cv2.imwrite(str(inv), 255 - cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE))
    out2 = tmp_path / "out2.png"
    assert _run(images / "im0.png", inv, out2, "--invert", "--model", "telea") == 0
    assert out2.read_bytes() == out.read_bytes()


def test_run_bad_inputs(images: Path, tmp_path: Path, capsys) -> None:
    mask = _mask_file(tmp_path / "mask.png")
    small = _mask_file(tmp_path / "small.png", 24, 32)
    out = tmp_path / "o.png"
    img = images / "im0.png"
    assert _run(tmp_path / "no.png", mask, out) == 1
    assert _run(img, tmp_path / "no.png", out) == 1
    assert _run(img, small, out) == 1
    err = capsys.readouterr().err
    assert "32×24 but the image is 64×48" in err.splitlines()[-1]
    assert _run(img, small, out, "--resize-mask") == 0
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"garbage")
    assert _run(bad, mask, tmp_path / "b.png") == 1
    assert "not a readable image" in capsys.readouterr().err
    assert _run(img, mask, tmp_path / "c.png", "--model", "lama") == 2
    assert _run(img, mask, tmp_path / "c.png", "--strategy", "zoom") == 2
    assert not (tmp_path / "c.png").exists() and not (tmp_path / "b.png").exists()


def test_run_folder_paired_by_stem(images: Path, tmp_path: Path, capsys) -> None:
    masks = tmp_path / "masks"
    masks.mkdir()
    for i in range(3):
        _mask_file(masks / f"im{i}_mask.png")
    out = tmp_path / "cleaned"
    assert _run(images, masks, out) == 0
    assert sorted(p.name for p in out.iterdir()) == ["im0.png", "im1.png", "im2.png"]
    (masks / "im2_mask.png").unlink()
    out2 = tmp_path / "cleaned2"
    assert _run(images, masks, out2) == 1
    assert "no mask for im2.png" in capsys.readouterr().err and not out2.exists()
    one = _mask_file(tmp_path / "one.png")
    assert _run(images, one, out) == 1
    assert (
        _run(images, one, out, "--overwrite", "--strategy", "crop", "--set", "crop.margin=4") == 0
    )


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["direct", "resize", "crop", "tile", "subsample"])
def test_run_1024_each_strategy(strategy: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    image = cv2.resize(_texture(5), (1024, 1024), interpolation=cv2.INTER_CUBIC)
    cv2.imwrite(str(tmp_path / "big.png"), image)
    mask = np.zeros((1024, 1024), np.uint8)
    for _ in range(5):
        r, c = rng.integers(0, 900, 2)
        mask[r : r + 60, c : c + 90] = 255
    cv2.imwrite(str(tmp_path / "m.png"), mask)
    out = tmp_path / "o.png"
    big, m = tmp_path / "big.png", tmp_path / "m.png"
    assert _run(big, m, out, "--model", "telea", "--strategy", strategy) == 0
    res = cv2.imread(str(out))
    assert np.array_equal(res[mask == 0], image[mask == 0])
