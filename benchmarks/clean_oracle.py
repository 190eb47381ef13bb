"""Where cleaning loses (issue 16): an oracle study that splits the loss into mask and fill.

On the synthetic ``occluded`` preset (exact truth: each traversal rendered without occluders,
the exact occluder masks of query and reference), for frames picked evenly along each query:

* **fill ladder**, inside the true query mask (grown 2 px, as ``clean_quality.py``):

  1. *ours* — :class:`~tubeloc.clean.fill.ReferenceFill` from the matched reference frame with
     the reference's own object masks (what ``map build --clean`` stores);
  2. *ours, multi-view* — the same with the map's neighbouring frames as further views
     (``ReferenceFillConfig.views``), each hole pixel taken from the cleanest view;
  3. *ours on the clean reference* — the reference rendered without its objects (no Telea
     where the reference's objects were): the loss that comes from the reference's objects;
  4. *clean reference, oracle light* — the same alignment, with the log-gain fitted *inside the
     hole against the truth* (smooth, σ = ``--oracle-sigma`` px): what is left is geometry
     (parallax, misalignment) and shadows finer than σ; beside it the same with the plain
     alignment (before the viewpoint-aware one, docs/results.md §16.5) and with the alignment
     computed on the truth itself, the hole not masked (*oracle geometry*: an upper bound of
     what a better alignment of the hole can give);
  5. best of 1 over the reference frames ``r − k … r + k`` chosen with the truth (an upper bound
     for choosing among views);

* **mask × fill** on the whole image (PSNR against the query's background): the hole from the
  true mask or from our map-difference mask (streaming, with the two previous frames as
  temporal history), filled by *ours* (1) or by the oracle fill (4); beside "no cleaning".

Usage::

    python benchmarks/clean_oracle.py --data out/cq/occluded --out out/oracle [--frames 8]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import first_matches as _gt
from _common import frame_image as _img
from _common import save_json, table


def _psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    from tubeloc.inpaint.metrics import psnr

    return float(psnr(a.astype(np.float32) / 255, b.astype(np.float32) / 255, mask))


def oracle_fill(
    query: np.ndarray,
    hole: np.ndarray,
    clean_ref: np.ndarray,
    truth: np.ndarray,
    sigma: float,
    alignment: Any = None,
    see_hole: bool = False,
) -> np.ndarray:
    """The clean reference aligned as ours is (or by ``alignment``, an ``AlignConfig``), lit by
    a smooth log-gain fitted inside the hole against the truth; Telea where the reference does
    not cover. ``see_hole``: the hole is not masked from the alignment (pass the truth as
    ``query``: the oracle geometry)."""
    from tubeloc.clean.align import align
    from tubeloc.clean.fill import ReferenceFillConfig
    from tubeloc.inpaint.api import inpaint

    how = alignment or ReferenceFillConfig().align
    grown = cv2.dilate(hole.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    mask = None if see_hole else grown
    warped, covered = align(query, clean_ref, how, query_mask=mask).warp(clean_ref)
    w = warped.astype(np.float32) + 2
    t = truth.astype(np.float32) + 2
    use = (hole & covered).astype(np.float32)[..., None]
    log_gain = np.log(t / w) * use
    num = cv2.GaussianBlur(log_gain, (0, 0), sigma)
    den = cv2.GaussianBlur(use, (0, 0), sigma)[..., None]
    gain = np.exp(num / np.maximum(den, 1e-6))
    out = query.copy()
    paste = hole & covered
    out[paste] = np.clip(w * gain - 2 + 0.5, 0, 255).astype(np.uint8)[paste]
    rest = hole & ~covered
    if rest.any():
        out = np.asarray(inpaint(out, rest, model="telea"))
    return np.where(hole[..., None], out, query)


def study(
    data: Path, frames: int, k: int, sigma: float, learned: str | None = None
) -> dict[str, Any]:
    """The oracle rows; with ``learned`` (a weights path, "" = shipped) also the whole-image
    rows under the learned map-difference mask (§16.6)."""
    from tubeloc.clean.align import AlignConfig
    from tubeloc.clean.fill import ReferenceFill, ReferenceFillConfig
    from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker

    single = ReferenceFill()
    plain = ReferenceFill(ReferenceFillConfig(align=AlignConfig()))  # before §16.5
    multi = ReferenceFill(ReferenceFillConfig(views=2 * k + 1))
    ref_dir, ref_bg_dir = data / "reference", data / "truth" / "reference" / "background"
    ref_mask_dir = data / "truth" / "reference" / "masks"
    n_ref = len(list(ref_dir.glob("frame_*.png")))
    out: dict[str, Any] = {}
    for q in ("day", "dusk"):
        gt = _gt(data / "gt" / f"{q}.csv")
        own_dir = data / "truth" / q / "masks"
        ratio = np.array(
            [(_img(own_dir, i, cv2.IMREAD_GRAYSCALE) > 127).mean() for i in range(len(gt))]
        )
        ok = (ratio > 0.01) & (ratio < 0.35) & (gt >= k) & (gt < n_ref - k)
        ok[:2] = False
        eligible = np.flatnonzero(ok)
        picks = eligible[np.linspace(0, len(eligible) - 1, frames).round().astype(int)]
        rows: dict[str, list[float]] = {}

        def add(name: str, value: float, rows: dict[str, list[float]] = rows) -> None:
            rows.setdefault(name, []).append(value)

        for j in picks:
            image = _img(data / q, int(j))
            truth = _img(data / "truth" / q / "background", int(j))
            own = _img(own_dir, int(j), cv2.IMREAD_GRAYSCALE) > 127
            hole = cv2.dilate(own.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            r = int(gt[j])
            refs = {
                d: (_img(ref_dir, r + d), _img(ref_mask_dir, r + d, cv2.IMREAD_GRAYSCALE) > 127)
                for d in range(-k, k + 1)
            }
            ref, rmask = refs[0]
            clean_ref = _img(ref_bg_dir, r)
            ours = single(image, hole, ref, rmask).image
            add("fill 1: ours", _psnr(ours, truth, hole))
            plain_out = plain(image, hole, ref, rmask).image
            add("fill 1b: ours, plain alignment (before 16.5)", _psnr(plain_out, truth, hole))
            views = [refs[d] for d in sorted(refs, key=abs)]
            mv = multi(image, hole, [v[0] for v in views], [v[1] for v in views]).image
            add("fill 2: ours, multi-view", _psnr(mv, truth, hole))
            add(
                "fill 3: ours on the clean reference",
                _psnr(single(image, hole, clean_ref, None).image, truth, hole),
            )
            orc = oracle_fill(image, hole, clean_ref, truth, sigma)
            add("fill 4: clean reference, oracle light", _psnr(orc, truth, hole))
            orc_plain = oracle_fill(image, hole, clean_ref, truth, sigma, AlignConfig())
            add("fill 4b: that, plain alignment", _psnr(orc_plain, truth, hole))
            geometry = oracle_fill(truth, hole, clean_ref, truth, sigma, AlignConfig(), True)
            add(
                "fill 4c: that, aligned on the truth (oracle geometry)",
                _psnr(geometry, truth, hole),
            )
            best = max(
                _psnr(single(image, hole, *refs[d]).image, truth, hole) if d else -1e9 for d in refs
            )
            add(
                f"fill 5: best single view of r±{k} (truth chooses)",
                max(best, rows["fill 1: ours"][-1]),
            )
            # mask x fill, whole image
            masker = MapDiffMasker()
            for d in (2, 1, 0):
                res = masker(_img(data / q, int(j) - d), _img(ref_dir, int(gt[j - d])))
            assert res is not None
            mine = res.mask
            add("image: no cleaning", _psnr(image, truth))
            add("image: true mask, our fill", _psnr(ours, truth))
            add("image: true mask, oracle fill", _psnr(orc, truth))
            if mine.any():
                ours_m = single(image, mine, ref, rmask).image
                orc_m = oracle_fill(image, mine, clean_ref, truth, sigma)
            else:
                ours_m = orc_m = image
            add("image: our mask, our fill", _psnr(ours_m, truth))
            add("image: our mask, oracle fill", _psnr(orc_m, truth))
            inter = (mine & own).sum() / max((mine | own).sum(), 1)
            add("our mask IoU vs query objects", float(inter))
            if learned is not None:
                lm = MapDiffMasker(MapDiffConfig(masker="learned", mask_weights=learned))
                lres = lm(image, ref)
                assert lres is not None
                if lres.mask.any():
                    ours_l = single(image, lres.mask, ref, rmask).image
                    orc_l = oracle_fill(image, lres.mask, clean_ref, truth, sigma)
                else:
                    ours_l = orc_l = image
                add("image: learned mask, our fill", _psnr(ours_l, truth))
                add("image: learned mask, oracle fill", _psnr(orc_l, truth))
                inter = (lres.mask & own).sum() / max((lres.mask | own).sum(), 1)
                add("learned mask IoU vs query objects", float(inter))
            print(q, j, {n: round(v[-1], 2) for n, v in rows.items()}, file=sys.stderr)
        out[q] = {n: float(np.mean(v)) for n, v in rows.items()} | {"frames": picks.tolist()}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="rendered occluded dataset")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=int, default=8, help="frames per query")
    p.add_argument("--views", type=int, default=2, help="k: reference frames r-k..r+k")
    p.add_argument("--oracle-sigma", type=float, default=12.0, help="px, oracle gain scale")
    p.add_argument(
        "--learned",
        nargs="?",
        const="",
        default=None,
        metavar="WEIGHTS",
        help="also the whole-image rows under the learned mask (weights; default shipped)",
    )
    args = p.parse_args(argv)
    if not (args.data / "truth").is_dir():
        print(f"error: {args.data} has no cleaning truth (render preset occluded)", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    res = study(args.data, args.frames, args.views, args.oracle_sigma, args.learned)
    meta = save_json(args.out, "oracle.json", res, t0)
    names = [n for n in res["day"] if n != "frames"]
    print(f"Machine: {meta['machine']}. Commit: {meta['commit']}. Date: {meta['date']}.")
    print(
        table(
            ["PSNR dB (mean over frames)", "day", "dusk"],
            [[n, res["day"][n], res["dusk"][n]] for n in names],
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
