"""Grids of map-difference masks for the eye (issue 16, docs/results.md §16.6): threshold
masker beside the learned one.

* synthetic: frames of the ``occluded`` evaluation data (``clean_quality.py``'s), columns =
  query, threshold mask, learned mask, truth (query ∪ reference objects), masks in red;
* GardensPoint: ``day_right`` frames against ``day_left`` (the same index: the two walks are
  synchronized), columns = reference, query, threshold mask, learned mask (no truth).

Every frame is masked with a fresh masker (no temporal history). Usage::

    python benchmarks/mapdiff_examples.py --data out/cq/occluded --out docs/clean16_6
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import first_matches as _gt

GP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "vpr" / "gardens_point"


def _overlay(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = image.copy()
    out[mask] = (0.45 * out[mask] + [0, 0, 140]).astype(np.uint8)
    return out


def _small(image: np.ndarray) -> np.ndarray:
    return cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA)


def _masks(query: np.ndarray, reference: np.ndarray, weights: str) -> list[np.ndarray]:
    from tubeloc.clean.mapdiff import MapDiffConfig, map_difference

    out = []
    for masker in ("threshold", "learned"):
        cfg = MapDiffConfig(masker=masker, mask_weights=weights)  # type: ignore[arg-type]
        out.append(map_difference(query, reference, cfg)[0].mask)
    return out


def synthetic(data: Path, frames: list[tuple[str, int]], weights: str) -> np.ndarray:
    rows = []
    for q, j in frames:
        r = int(_gt(data / "gt" / f"{q}.csv")[j])
        image = cv2.imread(str(data / q / f"frame_{j:06d}.png"))
        ref = cv2.imread(str(data / "reference" / f"frame_{r:06d}.png"))
        truth = cv2.imread(str(data / "truth" / q / "masks" / f"frame_{j:06d}.png"), 0) > 127
        other = data / "truth" / q / "masks_reference" / f"frame_{j:06d}.png"
        truth |= cv2.imread(str(other), 0) > 127
        threshold, learned = _masks(image, ref, weights)
        row = [image, _overlay(image, threshold), _overlay(image, learned), _overlay(image, truth)]
        rows.append(np.concatenate([_small(x) for x in row], 1))
    return np.concatenate(rows, 0)


def gardens(indices: list[int], weights: str) -> np.ndarray:
    rows = []
    for i in indices:
        query = cv2.imread(str(GP / "day_right" / f"Image{i:03d}.jpg"))
        ref = cv2.imread(str(GP / "day_left" / f"Image{i:03d}.jpg"))
        threshold, learned = _masks(query, ref, weights)
        row = [ref, query, _overlay(query, threshold), _overlay(query, learned)]
        rows.append(np.concatenate([_small(x) for x in row], 1))
    return np.concatenate(rows, 0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="clean_quality's occluded data")
    p.add_argument("--out", type=Path, required=True, help="prefix of the two JPEG files")
    p.add_argument("--weights", default="", help="learned masker weights (default shipped)")
    p.add_argument("--frames", default="day:30,day:100,dusk:60,dusk:250", help="query:frame list")
    p.add_argument("--gardens", default="110,130,170,190", help="GardensPoint frame indices")
    args = p.parse_args(argv)
    frames = [(s.split(":")[0], int(s.split(":")[1])) for s in args.frames.split(",")]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 80]
    grid = synthetic(args.data, frames, args.weights)
    cv2.imwrite(f"{args.out}_synthetic.jpg", grid, params)
    if GP.is_dir():
        cv2.imwrite(
            f"{args.out}_gardens.jpg",
            gardens([int(i) for i in args.gardens.split(",")], args.weights),
            params,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
