"""Train the learned map-difference mask (issue 16, docs/results.md §16.6).

Data: the worlds of ``benchmarks/mapdiff_train_data.py`` (dataset seeds 1001, ...; the
evaluation data of ``clean_quality.py`` is dataset seed 0: disjoint). Every query frame
(day, dusk, night) with a ground-truth reference frame gives one sample: the features of
:func:`tubeloc.clean.learned.pair_features` against that reference frame (the threshold
masker's alignment and differences, at its working width, then 160 × 120) and the target, the
exact occluder masks (query objects ∪ the reference's objects seen from the query, as
``clean_quality.py``'s truth) area-downsampled to 160 × 120. Every third query frame also gives
a sample against a neighbour (±1-2) of its reference frame, with the same target: a
localizer's near miss, as ``clean_quality.py``'s nn-localized row meets.

Split: the last world (``--val-worlds``) is validation only; the rest train. Every
``--val-every`` steps the pooled pixel IoU on validation is measured for thresholds 0.3 … 0.7;
the weights and threshold of the best (step, threshold) are kept and written to ``--weights``
with the model card facts in ``meta`` (data, seeds, steps, wall time, validation curve).

Usage::

    python benchmarks/train_mapdiff_mask.py --data out/mdtrain --out out/mdtrain \\
        --weights src/tubeloc/weights/mapdiff_mask.pt --steps 1500
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import first_matches as _gt
from _common import git_hash, machine

SIZE = (160, 120)
QUERIES = ("day", "dusk", "night")
THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)


def world_samples(world: Path, cache: Path, max_frames: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(features float16 (n, C, 120, 160), targets float16 (n, 1, 120, 160))`` of one world
    (cached in ``cache``)."""
    from tubeloc.clean.learned import pair_features
    from tubeloc.clean.mapdiff import MapDiffConfig

    path = cache / f"samples_{world.name}.npz"
    if path.is_file():
        z = np.load(path)
        return z["x"], z["y"]
    cfg = MapDiffConfig()
    xs, ys = [], []
    refs: dict[int, np.ndarray] = {}
    for q in QUERIES:
        gt = _gt(world / "gt" / f"{q}.csv")
        for j, r in enumerate(gt.tolist()):
            if r < 0 or (max_frames and j >= max_frames):
                continue
            image = cv2.imread(str(world / q / f"frame_{j:06d}.png"), cv2.IMREAD_COLOR)
            truth = cv2.imread(str(world / "truth" / q / "masks" / f"frame_{j:06d}.png"), 0) > 127
            truth |= (
                cv2.imread(str(world / "truth" / q / "masks_reference" / f"frame_{j:06d}.png"), 0)
                > 127
            )
            y = cv2.resize(truth.astype(np.float32), SIZE, interpolation=cv2.INTER_AREA)
            pairs = [r]
            if j % 3 == 0:  # a localizer's near miss: a neighbour of the true reference frame
                near = r + int(np.random.default_rng([j, len(xs)]).choice([-2, -1, 1, 2]))
                if (world / "reference" / f"frame_{near:06d}.png").is_file() and near >= 0:
                    pairs.append(near)
            for ref_index in pairs:
                if ref_index not in refs:
                    name = f"frame_{ref_index:06d}.png"
                    refs[ref_index] = cv2.imread(str(world / "reference" / name))
                xs.append(pair_features(image, refs[ref_index], cfg, SIZE).astype(np.float16))
                ys.append(y[None].astype(np.float16))
        print(f"{world.name} {q}: {len(xs)} samples", file=sys.stderr, flush=True)
    x, y = np.stack(xs), np.stack(ys)
    np.savez(path, x=x, y=y)
    return x, y


def validate(net: Any, x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Pooled pixel IoU at 160 × 120 (targets > 0.5) per threshold."""
    import torch

    net.eval()
    tp = {t: 0.0 for t in THRESHOLDS}
    fp = dict(tp)
    fn = dict(tp)
    with torch.inference_mode():
        for i in range(0, len(x), 16):
            p = torch.sigmoid(net(torch.from_numpy(x[i : i + 16].astype(np.float32)))).numpy()
            t = y[i : i + 16] > 0.5
            for th in THRESHOLDS:
                m = p > th
                tp[th] += float((m & t).sum())
                fp[th] += float((m & ~t).sum())
                fn[th] += float((~m & t).sum())
    return {f"{th:.1f}": tp[th] / max(tp[th] + fp[th] + fn[th], 1.0) for th in THRESHOLDS}


def main(argv: list[str] | None = None) -> int:
    import torch

    from tubeloc.nn.diffmask import DiffMaskNet, save_mask_net, train_step

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="folder of world* datasets")
    p.add_argument("--out", type=Path, required=True, help="sample cache and history")
    p.add_argument("--weights", type=Path, required=True, help="where the best weights go")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--width", type=int, default=16)
    p.add_argument("--val-worlds", type=int, default=1)
    p.add_argument("--val-every", type=int, default=100)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--features-only", action="store_true")
    p.add_argument(
        "--crop", type=int, nargs=2, default=None, metavar=("H", "W"), help="random crop per batch"
    )
    p.add_argument("--max-frames", type=int, default=0, help="frames per query (0 = all; smoke)")
    args = p.parse_args(argv)
    t_start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    worlds = sorted(d for d in args.data.glob("world*") if (d / "manifest.toml").is_file())
    if len(worlds) <= args.val_worlds:
        p.error(f"need more than {args.val_worlds} worlds in {args.data}, found {len(worlds)}")
    samples = [world_samples(w, args.out, args.max_frames) for w in worlds]
    t_features = time.perf_counter() - t_start
    if args.features_only:
        return 0
    train_w, val_w = worlds[: -args.val_worlds], worlds[-args.val_worlds :]
    x_train = np.concatenate([s[0] for s in samples[: -args.val_worlds]])
    y_train = np.concatenate([s[1] for s in samples[: -args.val_worlds]])
    x_val = np.concatenate([s[0] for s in samples[-args.val_worlds :]])
    y_val = np.concatenate([s[1] for s in samples[-args.val_worlds :]])
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    net = DiffMaskNet(args.width)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, args.lr, total_steps=args.steps)
    rng = np.random.default_rng(args.seed)
    curve: list[dict[str, Any]] = []
    best: dict[str, Any] = {"iou": -1.0}
    losses: list[float] = []
    t_train = time.perf_counter()
    for step in range(1, args.steps + 1):
        idx = rng.choice(len(x_train), args.batch, replace=False)
        xb, yb = x_train[idx].astype(np.float32), y_train[idx].astype(np.float32)
        flip = rng.random(args.batch) < 0.5
        xb[flip], yb[flip] = xb[flip][..., ::-1], yb[flip][..., ::-1]
        if args.crop:  # one random crop of the batch (cheaper steps; the net is convolutional)
            ch, cw = args.crop
            r0 = int(rng.integers(0, xb.shape[2] - ch + 1))
            c0 = int(rng.integers(0, xb.shape[3] - cw + 1))
            xb = np.ascontiguousarray(xb[:, :, r0 : r0 + ch, c0 : c0 + cw])
            yb = np.ascontiguousarray(yb[:, :, r0 : r0 + ch, c0 : c0 + cw])
        losses.append(train_step(net, opt, torch.from_numpy(xb), torch.from_numpy(yb)))
        sched.step()
        if step % args.val_every == 0 or step == args.steps:
            ious = validate(net, x_val, y_val)
            th, iou = max(ious.items(), key=lambda kv: kv[1])
            row = {
                "step": step,
                "train_loss": float(np.mean(losses[-args.val_every :])),
                "val_iou": ious,
                "seconds": time.perf_counter() - t_train,
            }
            curve.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
            if iou > best["iou"]:
                state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                best = {"iou": iou, "threshold": float(th), "step": step, "state": state}
                # the best so far on disk too (an interrupted run keeps it)
                meta = _meta(args, best, curve, train_w, val_w, len(x_train), len(x_val), 0.0)
                meta["train_seconds"] = time.perf_counter() - t_train
                meta["feature_seconds"] = t_features
                save_mask_net(args.out / "mapdiff_mask_best_so_far.pt", net, meta)
    net.load_state_dict(best["state"])
    meta = _meta(args, best, curve, train_w, val_w, len(x_train), len(x_val), t_features)
    meta["train_seconds"] = time.perf_counter() - t_train
    save_mask_net(args.weights, net, meta)
    (args.out / "history.json").write_text(json.dumps(meta, indent=1))
    print(json.dumps({k: v for k, v in meta.items() if k != "curve"}, indent=1))
    return 0


def _meta(
    args: Any,
    best: dict[str, Any],
    curve: list[dict[str, Any]],
    train_w: list[Path],
    val_w: list[Path],
    n_train: int,
    n_val: int,
    t_features: float,
) -> dict[str, Any]:
    return {
        "input_size": list(SIZE),
        "threshold": best["threshold"],
        "best_step": best["step"],
        "best_val_iou_160x120": best["iou"],
        "steps": args.steps,
        "batch": args.batch,
        "crop": args.crop,
        "lr": args.lr,
        "seed": args.seed,
        "train_worlds": [w.name for w in train_w],
        "val_worlds": [w.name for w in val_w],
        "train_samples": n_train,
        "val_samples": n_val,
        "queries": list(QUERIES),
        "data": "benchmarks/mapdiff_train_data.py (synthetic occluded-preset worlds, dataset "
        "seeds 1001+; clean_quality.py evaluates dataset seed 0)",
        "feature_seconds": t_features,
        "threads": args.threads,
        "machine": machine(),
        "commit": git_hash(),
        "date": time.strftime("%Y-%m-%d"),
        "curve": curve,
    }


if __name__ == "__main__":
    raise SystemExit(main())
