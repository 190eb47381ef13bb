"""``tubeloc inpaint eval``: every method on the same images and the same fixed masks.

Protocol (``eval.md`` "Inpainting"): ``n`` images are drawn (seeded) from the image list and
loaded at ``size × size`` (centre crop + resize, :func:`tubeloc.inpaint.data.load_image`); for every
mask kind, mask ``i`` comes from the kind's fixed, seeded set
(:func:`tubeloc.inpaint.masks.mask_set` or :func:`tubeloc.inpaint.objects.object_mask_set`) and is
applied to image ``i``. The hole
pixels are zeroed before a method sees the image (no method can peek at the truth). Every method
runs through :func:`tubeloc.inpaint.api.inpaint` with the run's large-image strategy (``auto``:
one pass at the native size; DeepGIN's sub-sampling / MDFB's tiles at 512 and 1024), returns the
completed image (valid pixels copied back) and is scored with
:func:`tubeloc.inpaint.metrics.image_metrics`. Per kind, metrics are averaged over its ``n`` pairs;
``"mixture"`` pools the pairs of the generated kinds ``rect``, ``freeform`` and ``ca`` (the source's
"mixture of three mask types"; of all kinds when none of those is evaluated).

Mask kinds: ``rect``, ``freeform``, ``ca``, the object kinds of :mod:`tubeloc.inpaint.objects`,
and folders, used as fixed sets (mask ``i`` = the folder's ``i``-th file in sorted order, cycled,
resized to the evaluation size; white = hole): the NVIDIA irregular-mask folder (holding
``group0..5``) gives kinds ``nvidia_g0..nvidia_g5``; any other folder gives one kind named after it
(``file_<name>``).
The masks used are saved under ``OUTDIR/masks/<kind>/`` (white = hole) so a run can be audited.

Outputs in ``OUTDIR``: ``results.json`` (schema below; keep stable, other tools read it),
``per_image.csv``, ``report.html`` with PNG grids (masked input / mask / each method / truth), and
``masks/``::

    {"methods": {NAME: {KIND: {"psnr", "ssim", "l1_percent", "psnr_hole", "n", ...}}},
     "timing": {NAME: {"seconds_per_image": x}}, "config": {...}, "images": [...], "notes": [...]}
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.masks import MASKS, hole_ratio, mask_set
from tubeloc.inpaint.metrics import METRIC_NAMES, image_metrics

__all__ = ["EvalConfig", "MaskKind", "evaluate", "resolve_mask_kinds", "summarize"]

log = logging.getLogger(__name__)

GENERATED_KINDS = ("rect", "freeform", "ca")


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run (``tubeloc inpaint eval``)."""

    n: int = 100  # image/mask pairs per mask kind (not published; the source used full test sets)
    seed: int = 0  # seed of the image draw and of every mask set
    size: int = 256  # evaluation size, px (the source's training/evaluation size, §1)
    methods: tuple[str, ...] = ("telea", "ns", "biharmonic")  # methods side by side
    report_rows: int = 4  # samples per kind shown in the report grids
    strategy: str = "auto"  # large-image strategy (tubeloc.inpaint.large); auto = direct at 256
    data_root: str = ""  # data folder for object kinds (shared/data/inpaint)


@dataclass(frozen=True)
class MaskKind:
    """A resolved mask kind: its name and how to build its fixed set."""

    name: str
    make: Callable[[int, int, int], list[np.ndarray]] = field(compare=False)  # (n, size, seed)
    generated: bool = False  # one of rect / freeform / ca (pooled into "mixture")


def _generated_set(kind: str, n: int, size: int, seed: int) -> list[np.ndarray]:
    return mask_set(kind, n, size, size, seed)


def _object_set(kind: str, root: str, n: int, size: int, seed: int) -> list[np.ndarray]:
    from tubeloc.inpaint.objects import object_mask_set

    return object_mask_set(kind, n, size, seed, root)


def resolve_mask_kinds(specs: Sequence[str], data_root: str | Path | None = None) -> list[MaskKind]:
    """Turn ``--masks`` items (kind names or folders) into :class:`MaskKind` s.

    Raises:
        ConfigError: unknown kind. DataError: a folder that does not exist or holds no masks.
    """
    from tubeloc.inpaint.mask_io import read_mask, resize_mask
    from tubeloc.inpaint.objects import OBJECT_KINDS

    kinds: list[MaskKind] = []

    def from_folder(name: str, folder: Path) -> MaskKind:
        files = MASKS.create("file", folder=str(folder)).files()  # fails now when empty

        def make(n: int, size: int, seed: int) -> list[np.ndarray]:
            # A folder is a fixed set: mask i is its i-th file in sorted order (cycled).
            return [resize_mask(read_mask(files[i % len(files)]), size, size) for i in range(n)]

        return MaskKind(name, make)

    for spec in specs:
        if spec in GENERATED_KINDS:
            kinds.append(MaskKind(spec, functools.partial(_generated_set, spec), generated=True))
        elif spec in OBJECT_KINDS:
            if not data_root:
                raise ConfigError(f"mask kind {spec} needs the data folder (--data-root)")
            kinds.append(MaskKind(spec, functools.partial(_object_set, spec, str(data_root))))
        elif "/" in spec or Path(spec).is_dir():
            folder = Path(spec)
            if not folder.is_dir():
                raise DataError(f"mask folder {folder} not found")
            groups = sorted(
                p for p in folder.iterdir() if p.is_dir() and p.name.startswith("group")
            )
            if groups and "nvidia" in folder.name.lower():
                kinds += [from_folder(f"nvidia_g{g.name[5:]}", g) for g in groups]
            else:
                kinds.append(from_folder(f"file_{folder.name}", folder))
        else:
            valid = ", ".join([*GENERATED_KINDS, *OBJECT_KINDS, "a folder"])
            raise ConfigError(f"unknown mask kind {spec!r} (valid: {valid})")
    names = [k.name for k in kinds]
    if len(set(names)) != len(names):
        raise ConfigError(f"mask kinds repeat: {', '.join(names)}")
    if not kinds:
        raise ConfigError("no mask kind given")
    return kinds


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean of every metric over ``rows`` plus ``n`` (NaN values — empty holes — are skipped)."""
    out: dict[str, Any] = {}
    for name in METRIC_NAMES:
        values = np.array([r[name] for r in rows], np.float64)
        values = values[np.isfinite(values)]
        out[name] = round(float(values.mean()), 4) if values.size else None
    out["hole_ratio"] = round(float(np.mean([r["hole_ratio"] for r in rows])), 4)
    out["n"] = len(rows)
    return out


def evaluate(
    images: Sequence[Path],
    kinds: Sequence[MaskKind],
    inpainters: dict[str, Any],
    config: EvalConfig,
    out_dir: Path,
    progress: Callable[[Any], Any] | None = None,
) -> dict[str, Any]:
    """Run every inpainter on every (image, mask) pair and write the outputs into ``out_dir``.

    Args:
        images: candidate image files; ``config.n`` are drawn with ``config.seed`` (cycled when
            fewer).
        kinds: resolved mask kinds.
        inpainters: method name → batch inpainter.
        config: the run's settings.
        out_dir: an existing empty folder (the CLI makes it atomically).
        progress: optional wrapper of an iterable (a progress bar).

    Returns:
        The ``results.json`` content.
    """
    from tubeloc.inpaint.api import check_strategy, inpaint
    from tubeloc.inpaint.data import load_image
    from tubeloc.inpaint.mask_io import write_mask
    from tubeloc.inpaint.report import write_report

    if not images:
        raise DataError("no images to evaluate")
    if config.n < 1:
        raise ConfigError(f"--n must be >= 1, got {config.n}")
    check_strategy(config.strategy)
    rng = np.random.default_rng(config.seed)
    order = rng.permutation(len(images))
    chosen = [images[int(order[i % len(images)])] for i in range(config.n)]
    size = config.size
    truth = np.stack([load_image(p, size) for p in chosen])

    per_image: list[dict[str, Any]] = []
    samples: dict[str, list[dict[str, Any]]] = {}
    seconds: dict[str, float] = {m: 0.0 for m in inpainters}
    calls: dict[str, int] = {m: 0 for m in inpainters}
    jobs = [(kind, i) for kind in kinds for i in range(config.n)]
    mask_sets = {kind.name: kind.make(config.n, size, config.seed) for kind in kinds}
    for kind in kinds:
        folder = out_dir / "masks" / kind.name
        folder.mkdir(parents=True, exist_ok=True)
        for i, mask in enumerate(mask_sets[kind.name]):
            write_mask(folder / f"{i:05d}.png", mask)

    iterator = progress(jobs) if progress else jobs
    for kind, i in iterator:
        mask = mask_sets[kind.name][i]
        gt = truth[i]
        masked = np.where(mask[..., None], 0.0, gt).astype(np.float32)
        outputs: dict[str, np.ndarray] = {}
        for name, inpainter in inpainters.items():
            start = time.perf_counter()
            done = inpaint(masked, mask, model=inpainter, strategy=config.strategy)
            seconds[name] += time.perf_counter() - start
            calls[name] += 1
            done = np.where(mask[..., None], done, gt)  # composite: valid pixels from the truth
            metrics = image_metrics(done, gt, mask)
            per_image.append(
                {
                    "image": str(chosen[i]),
                    "kind": kind.name,
                    "index": i,
                    "method": name,
                    "hole_ratio": hole_ratio(mask),
                    **metrics,
                }
            )
            outputs[name] = done
        if i < config.report_rows:
            samples.setdefault(kind.name, []).append(
                {"input": masked, "mask": mask, "outputs": outputs, "truth": gt, "image": chosen[i]}
            )

    results: dict[str, Any] = {"methods": {}}
    for name in inpainters:
        rows = [r for r in per_image if r["method"] == name]
        table = {
            kind.name: summarize([r for r in rows if r["kind"] == kind.name]) for kind in kinds
        }
        pooled = [k.name for k in kinds if k.generated] or [k.name for k in kinds]
        table["mixture"] = summarize([r for r in rows if r["kind"] in pooled])
        results["methods"][name] = table
    results["timing"] = {
        name: {"seconds_per_image": round(seconds[name] / max(calls[name], 1), 5)}
        for name in inpainters
    }
    results["config"] = {**asdict(config), "kinds": [k.name for k in kinds]}
    results["images"] = [str(p) for p in chosen]
    results["machine"] = f"{platform.machine()} {platform.processor() or ''}".strip()
    results["notes"] = [
        "metrics on the completed image (valid pixels copied back), data range 1",
        "mixture pools "
        + ", ".join([k.name for k in kinds if k.generated] or [k.name for k in kinds]),
        "LPIPS/FID not computed: no ImageNet backbone weights (never with stand-in weights)",
    ]
    with open(out_dir / "results.json", "w", encoding="utf-8") as fh:
        json.dump(results, fh, indent=2)
    with open(out_dir / "per_image.csv", "w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(per_image[0]))
        writer.writeheader()
        writer.writerows(per_image)
    write_report(out_dir, results, samples, list(inpainters))
    return results


def format_table(results: dict[str, Any], metric: str = "psnr") -> str:
    """A Markdown table of ``metric`` per method (rows) and kind (columns)."""
    methods = results["methods"]
    kinds = list(next(iter(methods.values())))
    lines = ["| method | " + " | ".join(kinds) + " |", "|---" * (len(kinds) + 1) + "|"]
    for name, table in methods.items():
        cells = [f"{table[k][metric]:.4g}" if table[k][metric] is not None else "–" for k in kinds]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
