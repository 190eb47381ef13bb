"""Training of the inpainting generators and the EN/DE autoencoder (spec ``inpaint.md`` §1-§3).

:func:`train_inpaint` trains any generator of ``GENERATORS`` (DeepGIN, MDFB, ...) from its recipe
(:mod:`tubeloc.inpaint.generators`): each step draws ``batch_images`` training images and gives
each all three mask kinds (rect, free-form, CA; spec §1: batch 4 → 12 samples); a recipe with
``train_subsample`` (DeepGIN) sees one pixel-unshuffle phase of a ``2·size`` resized image
(spec §2 "sub-sample image"), the others the image resized to ``size``. The first
``warmup_epochs`` train the generator with its reconstruction terms only, then the
discriminator(s) join with the full loss. Adam (β1 = 0.5) with the recipe's learning rates and
schedule; epochs are mapped to steps by ``steps_per_epoch`` (default: one pass over the training
images), so small CPU runs keep the schedule's shape. Checkpoints (atomic, with optimizer and RNG
state) allow exact resume; every ``val_every`` steps the generator is scored on a few fixed
held-out images and masks (PSNR/SSIM) and a grid image is written. The run folder holds
``config.json`` (resolved config + seed + versions), ``log.jsonl``, ``checkpoint.pt``,
``model.pt`` (shipping checkpoint, see :mod:`tubeloc.inpaint.deep`) and ``val/``.

The run is four named steps: :func:`_start` (build or resume the run state), the data
(:func:`_load_pool`, :func:`validation_set`), :func:`_train_step` (one D + G update) and
:func:`_save_checkpoint` / :func:`_validate`; :func:`train_inpaint` strings them together.

:func:`train_autoencoder` trains EN/DE for L1 reconstruction (not published: lr 2e-4, L1).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.generators import GENERATORS, GeneratorRecipe
from tubeloc.inpaint.train_config import AutoencoderTrainConfig, TrainConfig
from tubeloc.safeload import torch_load

__all__ = [
    "MASK_KINDS",
    "AutoencoderTrainConfig",
    "LossContext",
    "TrainConfig",
    "draw_masks",
    "lr_factor",
    "make_batch",
    "resolve",
    "score",
    "train_autoencoder",
    "train_inpaint",
    "validation_set",
]

logger = logging.getLogger(__name__)

MASK_KINDS = ("rect", "freeform", "ca")  # spec §1: one of each per image per step


def resolve(config: TrainConfig) -> TrainConfig:
    """Fill the ``None`` fields with the schedule of ``config.model``'s recipe.

    Raises:
        ConfigError: ``config.model`` is not a registered generator.
    """
    schedule = dataclasses.asdict(GENERATORS.entry(config.model).cls.schedule)
    filled = {k: v for k, v in schedule.items() if getattr(config, k) is None}
    return dataclasses.replace(config, **filled)


def lr_factor(model: str, epoch: float, warmup_epochs: float, gan_epochs: float) -> float:
    """Multiplier of the base lr at ``epoch`` (fractional) in the schedule of ``model``'s recipe.

    DeepGIN (spec §2): constant through warm-up and the first 10 GAN epochs, then linear decay to
    0 at the end. MDFB (spec §3): halved at epochs 20, 40, 60, 80 of 100 (scaled to the run's
    total when it is not 100).
    """
    return GENERATORS.create(model).lr_factor(epoch, warmup_epochs, gan_epochs)


# --------------------------------------------------------------------------------------- data


def _load_pool(files: Sequence[Path], size: int, desc: str, progress: bool) -> np.ndarray:
    """All ``files`` resized (centre crop) to ``size`` as uint8 (N, size, size, 3)."""
    from tubeloc.inpaint.data import load_image

    out = np.empty((len(files), size, size, 3), dtype=np.uint8)
    iterator: Any = files
    if progress:
        from tqdm import tqdm

        iterator = tqdm(files, desc=desc, unit="img", leave=False)
    for i, path in enumerate(iterator):
        out[i] = np.clip(load_image(path, size) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return out


def draw_masks(
    kinds: Sequence[str], size: int, rng: np.random.Generator, area_max: float = 0.6
) -> np.ndarray:
    """One mask per kind, bool (len(kinds), size, size), hole ratio in (0, area_max]."""
    from tubeloc.inpaint.masks import generate

    masks = np.zeros((len(kinds), size, size), dtype=bool)
    for i, kind in enumerate(kinds):
        for _ in range(20):
            m = generate(kind, size, size, rng)
            if 0 < m.mean() <= area_max:
                break
        masks[i] = m
    return masks


def make_batch(
    pool: np.ndarray, rng: np.random.Generator, config: TrainConfig, subsample: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Images (B·3, size, size, 3) float32 and masks (B·3, size, size) bool for one step.

    With ``subsample`` each pooled ``2·size`` image contributes one pixel-unshuffle phase
    (every second pixel from a random offset; spec §2), and a random horizontal flip.
    """
    index = rng.integers(0, len(pool), size=config.batch_images)
    images = []
    for i in index:
        image = pool[i]
        if subsample:
            dy, dx = rng.integers(0, 2, size=2)
            image = image[dy::2, dx::2]
        if rng.random() < 0.5:
            image = image[:, ::-1]
        images.append(image)
    batch = np.stack(images).astype(np.float32) / 255.0
    images_rep = np.repeat(batch, len(MASK_KINDS), axis=0)
    masks = np.concatenate(
        [draw_masks(MASK_KINDS, config.size, rng, config.mask_area_max) for _ in index]
    )
    return images_rep, masks


# ------------------------------------------------------------------------------ loss wiring


class LossContext:
    """What a recipe's ``generator_loss`` works with (spec §2, §3): the λs, the run's settings,
    the :mod:`~tubeloc.inpaint.losses` module and the frozen feature networks (built on use).

    Constructing it validates ``config.loss_weights`` against the recipe's ``loss_weights``.
    """

    def __init__(self, recipe: GeneratorRecipe, config: TrainConfig, device: Any) -> None:
        from tubeloc.config import config_from_dict
        from tubeloc.inpaint import losses

        self.model = recipe.name
        self.config = config
        self.losses = losses
        self.weights: Any = config_from_dict(recipe.loss_weights, config.loss_weights, where="loss")
        self.device = device
        self._extractor: Any = None
        self._autoencoder: Any = None

    def extractor(self) -> Any:
        """The perceptual / style / PDL feature extractor (``config.feature_extractor``)."""
        if self._extractor is None:
            from tubeloc.inpaint.features import make_extractor

            self._extractor = make_extractor(
                self.config.feature_extractor, self.config.feature_weights
            ).to(self.device)
        return self._extractor

    def autoencoder(self) -> Any:
        """The frozen EN/DE autoencoder (``config.autoencoder``; the shipped one by default)."""
        if self._autoencoder is None:
            from tubeloc.inpaint.deep import load_autoencoder

            self._autoencoder, path = load_autoencoder(self.config.autoencoder)
            self._autoencoder.to(self.device)
            logger.info("%s aux branch: frozen autoencoder %s", self.model, path)
        return self._autoencoder


# ------------------------------------------------------------------------------ validation


def validation_set(
    root: str | Path, n: int, size: int, seed: int
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``n`` held-out test images at ``size`` (evenly spaced over :func:`test_files`), each with
    a fixed mask, kinds cycling rect/freeform/ca. Returns images, masks, kinds."""
    from tubeloc.inpaint.data import load_image, test_files
    from tubeloc.inpaint.masks import mask_set

    files = test_files(root)
    picks = np.linspace(0, len(files) - 1, n).round().astype(int)
    images = np.stack([load_image(files[i], size) for i in picks])
    kinds = [MASK_KINDS[i % 3] for i in range(n)]
    masks = np.stack([mask_set(kinds[i], i + 1, size, size, seed)[i] for i in range(n)])
    return images, masks, kinds


def score(pred: np.ndarray, target: np.ndarray, masks: np.ndarray) -> dict[str, float]:
    """Mean PSNR / SSIM / hole PSNR over a batch (metrics of :mod:`tubeloc.inpaint.metrics`)."""
    from tubeloc.inpaint.metrics import psnr, ssim

    return {
        "psnr": float(np.mean([psnr(p, t) for p, t in zip(pred, target, strict=True)])),
        "ssim": float(np.mean([ssim(p, t) for p, t in zip(pred, target, strict=True)])),
        "psnr_hole": float(
            np.mean([psnr(p, t, m) for p, t, m in zip(pred, target, masks, strict=True)])
        ),
    }


def _grid(images: np.ndarray, masks: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Rows of (input with gray hole | output | truth), uint8 RGB."""
    shown = np.where(masks[..., None], 0.5, images)
    rows = [np.concatenate([s, p, t], axis=1) for s, p, t in zip(shown, pred, images, strict=True)]
    return (np.clip(np.concatenate(rows, axis=0), 0, 1) * 255 + 0.5).astype(np.uint8)


def _write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    from tubeloc.fsutil import atomic_path

    with atomic_path(path, overwrite=True) as tmp:
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
        if not ok:
            raise DataError(f"could not encode {path}")
        tmp.write_bytes(buf.tobytes())


# ------------------------------------------------------------------------------ the loop


def _save_torch(obj: Any, path: Path) -> None:
    import torch

    from tubeloc.fsutil import atomic_path

    with atomic_path(path, overwrite=True) as tmp:
        torch.save(obj, tmp)


def _versions() -> dict[str, str]:
    """The run's provenance record (:func:`tubeloc.provenance.versions` with torch)."""
    from tubeloc.provenance import versions

    return versions(extra=("torch",))


def run_dir_check(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to train into a non-empty folder unless resuming or overwriting."""
    if out.exists() and not out.is_dir():
        raise DataError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (resume or overwrite):
        raise DataError(f"{out} is not empty (use --resume to continue or --overwrite)")
    if resume and not (out / "checkpoint.pt").is_file():
        raise DataError(f"nothing to resume: {out / 'checkpoint.pt'} not found")


@dataclass
class _Run:
    """The state of one training run: what :func:`_save_checkpoint` writes and a resume reads."""

    config: TrainConfig  # resolved (a resume: the run's saved settings)
    recipe: GeneratorRecipe  # the generator's recipe with its network config
    model_config: dict[str, Any]  # the network config as saved (``asdict(generator.config)``)
    generator: Any
    discriminator: Any
    opt_g: Any
    opt_d: Any
    rng: np.random.Generator  # data order and masks
    step: int = 0  # optimizer steps done
    elapsed: float = 0.0  # seconds of training before this process (a resume)


@dataclass(frozen=True)
class _Plan:
    """The schedule in steps."""

    steps_per_epoch: int
    warmup_epochs: float
    gan_epochs: float
    total_steps: int  # end of the schedule
    warmup_steps: int  # steps before the discriminator joins
    last_step: int  # where this call stops (``steps`` or the end of the schedule)


def _start(
    config: TrainConfig, out: Path, model_config: dict[str, Any] | None, resume: bool, device: Any
) -> _Run:
    """Step 1, setup / resume: the seeded generator, discriminator, optimizers and data RNG —
    restored from ``out/checkpoint.pt`` (settings, weights, optimizers, RNGs) when resuming."""
    import torch

    state: dict[str, Any] | None = None
    if resume:
        state = torch_load(out / "checkpoint.pt", "checkpoint")
        saved = state["train_config"]
        config = dataclasses.replace(TrainConfig(**saved), threads=config.threads)
        model_config = state["model_config"]
    recipe = GENERATORS.create(
        config.model, GENERATORS.make_config(config.model, dict(model_config or {}))
    )
    torch.manual_seed(config.seed)
    generator = recipe.build().to(device)
    discriminator = recipe.build_discriminator().to(device)
    betas = (config.beta1, config.beta2)
    run = _Run(
        config=config,
        recipe=recipe,
        model_config=dataclasses.asdict(generator.config),
        generator=generator,
        discriminator=discriminator,
        opt_g=torch.optim.Adam(generator.parameters(), lr=float(config.lr_g or 0.0), betas=betas),
        opt_d=torch.optim.Adam(
            discriminator.parameters(), lr=float(config.lr_d or 0.0), betas=betas
        ),
        rng=np.random.default_rng(config.seed),
    )
    if state is not None:
        run.generator.load_state_dict(state["generator"])
        run.discriminator.load_state_dict(state["discriminator"])
        run.opt_g.load_state_dict(state["opt_g"])
        run.opt_d.load_state_dict(state["opt_d"])
        run.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        run.step = int(state["step"])
        run.elapsed = float(state.get("elapsed_s", 0.0))
    return run


def _plan(config: TrainConfig, n_images: int, steps: int | None) -> _Plan:
    """The schedule of ``config`` (resolved) over ``n_images`` in steps; stop at ``steps``."""
    steps_per_epoch = config.steps_per_epoch or max(1, n_images // config.batch_images)
    assert config.warmup_epochs is not None and config.gan_epochs is not None
    total_steps = round(steps_per_epoch * (config.warmup_epochs + config.gan_epochs))
    return _Plan(
        steps_per_epoch=steps_per_epoch,
        warmup_epochs=config.warmup_epochs,
        gan_epochs=config.gan_epochs,
        total_steps=total_steps,
        warmup_steps=round(steps_per_epoch * config.warmup_epochs),
        last_step=min(total_steps, steps) if steps is not None else total_steps,
    )


def _write_run_config(out: Path, run: _Run, plan: _Plan, n_images: int, data: str | Path) -> None:
    """``out/config.json``: the resolved settings, network config, schedule and versions."""
    from tubeloc.provenance import write_run_record

    resolved = {
        "train": dataclasses.asdict(run.config),
        "model": run.model_config,
        "n_train_images": n_images,
        "steps_per_epoch": plan.steps_per_epoch,
        "total_steps": plan.total_steps,
        "warmup_steps": plan.warmup_steps,
        "data": str(data),
        "versions": _versions(),
    }
    write_run_record(out / "config.json", resolved, overwrite=True)


def _train_step(
    run: _Run, plan: _Plan, pool: np.ndarray, loss_fn: LossContext, device: Any
) -> tuple[dict[str, float], float, bool]:
    """Step 3, one update: the schedule's lr, a batch, then (GAN phase) one discriminator step
    and one generator step. Returns (the loss record, the generator's lr, GAN phase?).

    Raises:
        DataError: a loss is not finite.
    """
    import torch

    config, recipe = run.config, run.recipe
    lr_g, lr_d = float(config.lr_g or 0.0), float(config.lr_d or 0.0)
    epoch = run.step / plan.steps_per_epoch
    factor = recipe.lr_factor(epoch, plan.warmup_epochs, plan.gan_epochs)
    for group in run.opt_g.param_groups:
        group["lr"] = lr_g * factor
    for group in run.opt_d.param_groups:
        group["lr"] = lr_d * factor
    gan = run.step >= plan.warmup_steps
    images_np, masks_np = make_batch(pool, run.rng, config, recipe.train_subsample)
    image = torch.from_numpy(images_np.transpose(0, 3, 1, 2).copy()).to(device)
    mask = torch.from_numpy(masks_np[:, None].astype(np.float32)).to(device)
    masked = image * (1 - mask)
    generator, discriminator = run.generator, run.discriminator
    generator.train()
    outputs = generator(image, mask)
    record: dict[str, float] = {}
    fake_scores = None
    if gan:
        discriminator.requires_grad_(True)
        run.opt_d.zero_grad(set_to_none=True)
        fake = outputs["completed"].detach()
        d_loss = loss_fn.losses.hinge_d(
            recipe.discriminator_scores(discriminator, masked, image),
            recipe.discriminator_scores(discriminator, masked, fake),
        )
        d_loss.backward()
        run.opt_d.step()
        record["d"] = float(d_loss.detach())
        discriminator.requires_grad_(False)
        fake_scores = recipe.discriminator_scores(discriminator, masked, outputs["completed"])
    terms = recipe.generator_loss(loss_fn, outputs, image, mask, fake_scores)
    g_loss: Any = sum(terms.values())
    run.opt_g.zero_grad(set_to_none=True)
    g_loss.backward()
    run.opt_g.step()
    run.step += 1
    record.update({k: float(v.detach()) for k, v in terms.items()})
    record["g"] = float(g_loss.detach())
    if not all(math.isfinite(v) for v in record.values()):
        raise DataError(f"training diverged at step {run.step}: {record}")
    return record, lr_g * factor, gan


def _save_checkpoint(run: _Run, out: Path, plan: _Plan, n_images: int, t_start: float) -> None:
    """Step 4a: ``checkpoint.pt`` (everything an exact resume needs) and ``model.pt`` (the
    shipping checkpoint of the generator), both atomic."""
    import torch

    from tubeloc.inpaint.deep import checkpoint_dict

    config, step = run.config, run.step
    _save_torch(
        {
            "step": step,
            "generator": run.generator.state_dict(),
            "discriminator": run.discriminator.state_dict(),
            "opt_g": run.opt_g.state_dict(),
            "opt_d": run.opt_d.state_dict(),
            "rng": run.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "train_config": dataclasses.asdict(config),
            "model_config": run.model_config,
            "elapsed_s": time.perf_counter() - t_start,
        },
        out / "checkpoint.pt",
    )
    meta = {
        "train_size": config.size,
        "step": step,
        "gan_phase": step > plan.warmup_steps,
        "n_train_images": n_images,
        "wall_time_s": round(time.perf_counter() - t_start, 1),
        "summary": f"{config.model} {run.recipe.summary(run.model_config)} {config.size}px "
        f"step {step}",
        "train_config": dataclasses.asdict(config),
    }
    _save_torch(checkpoint_dict(config.model, run.generator, meta), out / "model.pt")


def train_inpaint(
    config: TrainConfig,
    data: str | Path,
    out: str | Path,
    model_config: dict[str, Any] | None = None,
    steps: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    files: Sequence[Path] | None = None,
    val_root: str | Path | None = None,
) -> dict[str, Any]:
    """Train a generator (``config.model``); returns a summary (final step, last losses and
    validation).

    Args:
        config: training settings (``None`` fields = the recipe's schedule).
        data: ``shared/data/inpaint`` root (its :func:`~tubeloc.inpaint.data.train_files` are
            used) or any folder of images (all used for training).
        out: run folder.
        model_config: overrides of the network's config dataclass (e.g. ``{"ngf": 16}``).
        steps: stop after this many total steps (default: the full schedule).
        resume: continue from ``out/checkpoint.pt`` (exactly: weights, optimizers, RNG).
        overwrite: allow a non-empty ``out`` without resuming.
        progress: tqdm progress bar on stderr.
        files: explicit training images (overrides ``data``'s listing).
        val_root: data root for the validation images (default ``data`` when it is the data
            root; none otherwise).

    Raises:
        ConfigError: unknown model, bad ``model_config`` / ``loss_weights`` key, bad size.
        DataError: missing data, a run folder in the way, nothing to resume, divergence.
    """
    import torch

    config = resolve(config)
    out = Path(out)
    run_dir_check(out, resume, overwrite)
    torch.set_num_threads(max(1, config.threads))
    device = torch.device(config.device)
    image_files, val_root = _training_files(data, files, val_root)
    if config.max_images:
        image_files = image_files[: config.max_images]
    LossContext(GENERATORS.create(config.model), config, device)  # loss.* keys, before any work
    if config.size % 16:
        raise ConfigError(f"size must be a multiple of 16, got {config.size}")

    run = _start(config, out, model_config, resume, device)
    config = run.config
    plan = _plan(config, len(image_files), steps)
    out.mkdir(parents=True, exist_ok=True)
    _write_run_config(out, run, plan, len(image_files), data)

    # step 2, data: the pooled training images and the fixed validation set
    size = config.size * (2 if run.recipe.train_subsample else 1)
    pool = _load_pool(image_files, size, "loading", progress)
    val = None
    if val_root is not None and config.val_images > 0:
        val = validation_set(val_root, config.val_images, config.size, config.seed + 1)

    loss_fn = LossContext(run.recipe, config, device)  # the resumed config's weights
    log_path = out / "log.jsonl"
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=plan.last_step, initial=run.step, desc=f"train {config.model}", unit="step"
        )
    summary: dict[str, Any] = {"step": run.step}
    t_start = time.perf_counter() - run.elapsed
    while run.step < plan.last_step:
        record, lr_g, gan = _train_step(run, plan, pool, loss_fn, device)
        step = run.step
        entry: dict[str, Any] = {
            "step": step,
            "lr_g": lr_g,
            "phase": "gan" if gan else "warmup",
            "time_s": round(time.perf_counter() - t_start, 2),
            **{k: round(v, 6) for k, v in record.items()},
        }
        if val is not None and (step % config.val_every == 0 or step == plan.last_step):
            entry["val"] = _validate(run.generator, val, out / "val" / f"step{step:07d}.png")
        _append(log_path, entry)
        summary = entry
        if bar is not None:
            bar.update(1)
            bar.set_postfix(l1=f"{record['l1']:.4f}")
        if step % config.checkpoint_every == 0 or step == plan.last_step:
            _save_checkpoint(run, out, plan, len(image_files), t_start)
    if bar is not None:
        bar.close()
    if run.step == 0 or not (out / "model.pt").exists():
        _save_checkpoint(run, out, plan, len(image_files), t_start)
    summary["out"] = str(out)
    return summary


def _validate(generator: Any, val: tuple[np.ndarray, np.ndarray, list[str]], png: Path) -> dict:
    import torch

    images, masks, _ = val
    generator.eval()
    with torch.inference_mode():
        x = torch.from_numpy(images.transpose(0, 3, 1, 2).copy())
        m = torch.from_numpy(masks[:, None].astype(np.float32))
        pred = generator.inpaint(x, m).numpy().transpose(0, 2, 3, 1)
    generator.train()
    _write_png(png, _grid(images, masks, pred))
    return {k: round(v, 4) for k, v in score(pred, images, masks).items()}


def _append(path: Path, entry: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(entry) + "\n")


def _training_files(
    data: str | Path, files: Sequence[Path] | None, val_root: str | Path | None
) -> tuple[list[Path], str | Path | None]:
    from tubeloc.inpaint.data import list_images, train_files

    if files is not None:
        chosen = list(files)
    else:
        root = Path(data)
        if not root.is_dir():
            raise DataError(f"training data folder {root} not found")
        try:
            chosen = train_files(root)
            val_root = val_root if val_root is not None else root
        except DataError:
            chosen = list_images(root)
    if not chosen:
        raise DataError(f"no training images in {data}")
    return chosen, val_root


# ------------------------------------------------------------------------------ autoencoder


def train_autoencoder(
    config: AutoencoderTrainConfig,
    data: str | Path,
    out: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    files: Sequence[Path] | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> dict[str, Any]:
    """Train EN/DE for L1 reconstruction; writes ``out/model.pt`` (+ checkpoint, log)."""
    import torch

    from tubeloc.inpaint.deep import build, checkpoint_dict

    out = Path(out)
    run_dir_check(out, resume, overwrite)
    torch.set_num_threads(max(1, config.threads))
    image_files, _ = _training_files(data, files, None)
    if config.max_images:
        image_files = image_files[: config.max_images]
    torch.manual_seed(config.seed)
    net = build("autoencoder", {"width": config.width})
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    rng = np.random.default_rng(config.seed)
    step = 0
    if resume:
        state = torch_load(out / "checkpoint.pt", "checkpoint")
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        rng.bit_generator.state = state["rng"]
        step = int(state["step"])
    out.mkdir(parents=True, exist_ok=True)
    from tubeloc.provenance import write_run_record

    record = {
        "train": dataclasses.asdict(config),
        "n_train_images": len(image_files),
        "data": str(data),
        "versions": _versions(),
    }
    write_run_record(out / "config.json", record, overwrite=True)
    big = round(config.size * 1.25 / 8) * 8
    pool = _load_pool(image_files, big, "loading", progress)
    t0 = time.perf_counter()
    loss_value = float("nan")
    while step < config.steps:
        index = rng.integers(0, len(pool), size=config.batch)
        crops = []
        for i in index:
            y, x = rng.integers(0, big - config.size + 1, size=2)
            crops.append(pool[i, y : y + config.size, x : x + config.size])
        batch = torch.from_numpy(np.stack(crops).transpose(0, 3, 1, 2).astype(np.float32) / 255)
        loss = (net(batch) - batch).abs().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        loss_value = float(loss.detach())
        _append(out / "log.jsonl", {"step": step, "l1": round(loss_value, 6),
                                    "time_s": round(time.perf_counter() - t0, 2)})  # fmt: skip
        if callback is not None:
            callback(step, loss_value)
        if step % config.checkpoint_every == 0 or step == config.steps:
            _save_torch(
                {"net": net.state_dict(), "opt": opt.state_dict(),
                 "rng": rng.bit_generator.state, "step": step},
                out / "checkpoint.pt",
            )  # fmt: skip
            meta = {
                "train_size": config.size,
                "step": step,
                "n_train_images": len(image_files),
                "wall_time_s": round(time.perf_counter() - t0, 1),
                "summary": f"autoencoder width {config.width} step {step} l1 {loss_value:.4f}",
            }
            _save_torch(checkpoint_dict("autoencoder", net, meta), out / "model.pt")
    return {"step": step, "l1": loss_value, "out": str(out)}
