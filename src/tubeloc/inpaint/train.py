"""Training of the inpainting networks and the EN/DE autoencoder (spec ``inpaint.md`` §1-§3).

:func:`train_inpaint` trains DeepGIN or the MDFB model: each step draws ``batch_images`` training
images and gives each all three mask kinds (rect, free-form, CA; spec §1: batch 4 → 12 samples);
DeepGIN sees one pixel-unshuffle phase of a ``2·size`` resized image (spec §2 "sub-sample image"),
MDFB the image resized to ``size``. The first ``warmup_epochs`` train the generator with L1 only,
then the discriminator(s) join with the full loss. Adam (β1 = 0.5) with the source's learning
rates and schedules; epochs are mapped to steps by ``steps_per_epoch`` (default: one pass over the
training images), so small CPU runs keep the schedule's shape. Checkpoints (atomic, with optimizer
and RNG state) allow exact resume; every ``val_every`` steps the generator is scored on a few
fixed held-out images and masks (PSNR/SSIM) and a grid image is written. The run folder holds
``config.json`` (resolved config + seed + versions), ``log.jsonl``, ``checkpoint.pt``,
``model.pt`` (shipping checkpoint, see :mod:`tubeloc.inpaint.deep`) and ``val/``.

:func:`train_autoencoder` trains EN/DE for L1 reconstruction (not published: lr 2e-4, L1).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.safeload import torch_load

logger = logging.getLogger(__name__)

MASK_KINDS = ("rect", "freeform", "ca")  # spec §1: one of each per image per step


@dataclass(frozen=True)
class TrainConfig:
    """``tubeloc train inpaint`` settings (spec §2/§3 "Training"); ``None`` = model's default."""

    model: Literal["deepgin", "mdfb"] = "deepgin"  # network to train
    size: int = 256  # training crop size; spec "Training size 256 × 256"
    batch_images: int = 4  # images per step (× 3 masks); spec "batch 4 × 3 masks"
    warmup_epochs: float | None = None  # L1-only epochs; spec DeepGIN 10, MDFB 5
    gan_epochs: float | None = None  # epochs with D; spec DeepGIN 100, MDFB 95
    steps_per_epoch: int | None = None  # None = n_train_images // batch_images
    lr_g: float | None = None  # generator lr; spec 1e-4 (both models)
    lr_d: float | None = None  # discriminator lr; spec DeepGIN 4e-4, MDFB not published (4e-4)
    beta1: float = 0.5  # Adam β1; spec §2/§3
    beta2: float = 0.999  # Adam β2; not published, Adam default
    feature_extractor: str = "autoencoder"  # perceptual/style/PDL features: vgg16|vgg19|autoencoder
    feature_weights: str | None = None  # VGG state-dict file, or autoencoder checkpoint
    autoencoder: str | None = None  # frozen EN/DE for MDFB's aux branch; None = shipped
    pdl_form: Literal["cumulative", "sorted"] = "cumulative"  # spec §3 eq. 4.11-4.14 default
    pdl_normalize: bool = False  # divide PDL by C·HW; not published (see losses.py), off
    loss_weights: dict[str, float] = field(default_factory=dict)  # λ overrides (losses.py)
    val_images: int = 6  # held-out images scored every val_every steps; not published
    val_every: int = 200  # steps between validations
    checkpoint_every: int = 100  # steps between checkpoints
    threads: int = 1  # torch CPU threads (1 on the shared CPU)
    device: str = "cpu"  # torch device
    seed: int = 0  # RNG seed (data order, masks, initialization)
    max_images: int | None = None  # use only the first N training images (tests, quick runs)
    mask_area_max: float = 0.6  # masks with a larger hole ratio are redrawn; not published


SOURCE_DEFAULTS: dict[str, dict[str, Any]] = {
    # spec §2: warm-up 10 epochs, 100 with D, lr 1e-4 / 4e-4, constant 10 epochs then linear→0
    "deepgin": {"warmup_epochs": 10.0, "gan_epochs": 100.0, "lr_g": 1e-4, "lr_d": 4e-4},
    # spec §3: 5 warm-up epochs, 95 with D, lr 1e-4 halved at epochs 20, 40, 60, 80
    "mdfb": {"warmup_epochs": 5.0, "gan_epochs": 95.0, "lr_g": 1e-4, "lr_d": 4e-4},
}


def resolve(config: TrainConfig) -> TrainConfig:
    """Fill the ``None`` fields with the source's values for ``config.model``."""
    filled = {k: v for k, v in SOURCE_DEFAULTS[config.model].items() if getattr(config, k) is None}
    return dataclasses.replace(config, **filled)


def lr_factor(model: str, epoch: float, warmup_epochs: float, gan_epochs: float) -> float:
    """Multiplier of the base lr at ``epoch`` (fractional) for the source's schedules.

    DeepGIN (spec §2): constant through warm-up and the first 10 GAN epochs, then linear decay to
    0 at the end. MDFB (spec §3): halved at epochs 20, 40, 60, 80 of 100 (scaled to the run's
    total when it is not 100).
    """
    total = warmup_epochs + gan_epochs
    if model == "deepgin":
        start = warmup_epochs + min(10.0, gan_epochs)
        if epoch <= start or total <= start:
            return 1.0
        return max(0.0, 1.0 - (epoch - start) / (total - start))
    scale = total / 100.0 if total > 0 else 1.0
    halvings = sum(epoch >= m * scale for m in (20, 40, 60, 80))
    return 0.5**halvings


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


class _Losses:
    """Computes the generator and discriminator losses of one model (spec §2, §3)."""

    def __init__(self, model: str, config: TrainConfig, device: Any) -> None:
        from tubeloc.config import config_from_dict
        from tubeloc.inpaint import losses

        self.model = model
        self.config = config
        self.losses = losses
        weights_cls = losses.DeepGINLossWeights if model == "deepgin" else losses.MDFBLossWeights
        self.weights: Any = config_from_dict(weights_cls, config.loss_weights, where="loss")
        self.device = device
        self._extractor: Any = None
        self._autoencoder: Any = None

    def extractor(self) -> Any:
        if self._extractor is None:
            from tubeloc.inpaint.features import make_extractor

            self._extractor = make_extractor(
                self.config.feature_extractor, self.config.feature_weights
            ).to(self.device)
        return self._extractor

    def autoencoder(self) -> Any:
        if self._autoencoder is None:
            from tubeloc.inpaint.deep import load_autoencoder

            self._autoencoder, path = load_autoencoder(self.config.autoencoder)
            self._autoencoder.to(self.device)
            logger.info("MDFB aux branch: frozen autoencoder %s", path)
        return self._autoencoder

    def perceptual_layers(self) -> tuple[str, ...]:
        wanted = ("relu1_1", "relu2_1", "relu3_1", "relu4_1", "relu5_1")  # spec §2 (VGG-19)
        available = self.extractor().names
        return tuple(w for w in wanted if w in available)

    def generator(
        self, outputs: dict[str, Any], image: Any, mask: Any, fake_scores: list[Any] | None
    ) -> dict[str, Any]:
        """Generator loss terms; ``fake_scores`` None = warm-up (L1 only)."""
        import torch.nn.functional as F

        L, w = self.losses, self.weights
        terms: dict[str, Any] = {}
        if self.model == "deepgin":
            l1 = L.masked_l1(outputs["coarse"], image, mask, w.hole, w.valid)
            if outputs["coarse"] is not outputs["out"]:
                l1 = l1 + L.masked_l1(outputs["out"], image, mask, w.hole, w.valid)
            if outputs["lr"] is not None:
                l1 = l1 + L.masked_l1(outputs["lr"], F.avg_pool2d(image, 4), mask, w.hole, w.valid)
            terms["l1"] = l1
            if fake_scores is not None:
                layers = self.perceptual_layers()
                ext = self.extractor()
                f_gt = {k: v.detach() for k, v in ext(image, layers).items()}
                f_out = ext(outputs["out"], layers)
                f_comp = ext(outputs["completed"], layers)
                terms["adv"] = w.adv * L.hinge_g(fake_scores)
                terms["perceptual"] = w.perceptual * (
                    L.perceptual_loss(f_out, f_gt) + L.perceptual_loss(f_comp, f_gt)
                )
                terms["style"] = w.style * (L.style_loss(f_out, f_gt) + L.style_loss(f_comp, f_gt))
                terms["tv"] = w.tv * L.tv_loss(outputs["completed"])
        else:
            terms["l1"] = L.masked_l1(outputs["out"], image, mask, w.hole, w.valid)
            aux = outputs.get("aux")
            if aux is not None:
                ae = self.autoencoder()
                image_aux = ae.decoder(aux)
                terms["l1_aux"] = L.masked_l1(image_aux, image, mask, w.hole, w.valid)
                if fake_scores is not None:
                    with _no_grad():
                        target = ae.encoder(image)
                    terms["pd_aux"] = w.pd_aux * L.projected_distribution_loss(
                        aux, target, self.config.pdl_form, self.config.pdl_normalize
                    )
            if fake_scores is not None:
                ext = self.extractor()
                f_gt = ext(image, ("relu4_2",))["relu4_2"].detach()
                f_out = ext(outputs["completed"], ("relu4_2",))["relu4_2"]
                terms["pd_main"] = w.pd_main * L.projected_distribution_loss(
                    f_out, f_gt, self.config.pdl_form, self.config.pdl_normalize
                )
                terms["adv"] = w.adv * L.hinge_g(fake_scores)
                terms["tv"] = w.tv * L.tv_loss(outputs["completed"])
        return terms


def _no_grad() -> Any:
    import torch

    return torch.no_grad()


def _scores(model: str, discriminator: Any, masked: Any, image: Any) -> list[Any]:
    if model == "deepgin":
        return list(discriminator(masked, image))
    return list(discriminator(image))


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
    import torch

    import tubeloc
    from tubeloc.eval.run import git_hash

    return {
        "tubeloc": tubeloc.__version__,
        "git": git_hash() or "unknown",
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }


def run_dir_check(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to train into a non-empty folder unless resuming or overwriting."""
    if out.exists() and not out.is_dir():
        raise DataError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (resume or overwrite):
        raise DataError(f"{out} is not empty (use --resume to continue or --overwrite)")
    if resume and not (out / "checkpoint.pt").is_file():
        raise DataError(f"nothing to resume: {out / 'checkpoint.pt'} not found")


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
    """Train DeepGIN or MDFB; returns a summary (final step, last losses and validation).

    Args:
        config: training settings (``None`` fields = the source's values).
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
    """
    import torch

    from tubeloc.inpaint.deep import build, checkpoint_dict

    config = resolve(config)
    out = Path(out)
    run_dir_check(out, resume, overwrite)
    torch.set_num_threads(max(1, config.threads))
    device = torch.device(config.device)
    image_files, val_root = _training_files(data, files, val_root)
    if config.max_images:
        image_files = image_files[: config.max_images]
    subsample = config.model == "deepgin"
    loss_fn = _Losses(config.model, config, device)  # validates loss.* keys before any work
    if config.size % 16:
        raise ConfigError(f"size must be a multiple of 16, got {config.size}")

    if resume:
        state = torch_load(out / "checkpoint.pt", "checkpoint")
        saved = state["train_config"]
        config = dataclasses.replace(TrainConfig(**saved), threads=config.threads)
        model_config = state["model_config"]
    lr_g, lr_d = float(config.lr_g or 0.0), float(config.lr_d or 0.0)
    model_config = dict(model_config or {})
    torch.manual_seed(config.seed)
    generator = build(config.model, model_config).to(device)
    model_config = dataclasses.asdict(generator.config)
    discriminator = _build_discriminator(config.model, model_config).to(device)
    opt_g = torch.optim.Adam(generator.parameters(), lr=lr_g, betas=(config.beta1, config.beta2))
    opt_d = torch.optim.Adam(
        discriminator.parameters(), lr=lr_d, betas=(config.beta1, config.beta2)
    )
    rng = np.random.default_rng(config.seed)
    step = 0
    elapsed = 0.0
    if resume:
        generator.load_state_dict(state["generator"])
        discriminator.load_state_dict(state["discriminator"])
        opt_g.load_state_dict(state["opt_g"])
        opt_d.load_state_dict(state["opt_d"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        step = int(state["step"])
        elapsed = float(state.get("elapsed_s", 0.0))

    steps_per_epoch = config.steps_per_epoch or max(1, len(image_files) // config.batch_images)
    assert config.warmup_epochs is not None and config.gan_epochs is not None
    total_steps = round(steps_per_epoch * (config.warmup_epochs + config.gan_epochs))
    warmup_steps = round(steps_per_epoch * config.warmup_epochs)
    last_step = min(total_steps, steps) if steps is not None else total_steps

    out.mkdir(parents=True, exist_ok=True)
    resolved = {
        "train": dataclasses.asdict(config),
        "model": model_config,
        "n_train_images": len(image_files),
        "steps_per_epoch": steps_per_epoch,
        "total_steps": total_steps,
        "warmup_steps": warmup_steps,
        "data": str(data),
        "versions": _versions(),
    }
    from tubeloc.fsutil import write_text

    write_text(out / "config.json", json.dumps(resolved, indent=2) + "\n", overwrite=True)

    pool = _load_pool(image_files, config.size * (2 if subsample else 1), "loading", progress)
    val = None
    if val_root is not None and config.val_images > 0:
        val = validation_set(val_root, config.val_images, config.size, config.seed + 1)
    loss_fn = _Losses(config.model, config, device)  # the resumed config's weights
    log_path = out / "log.jsonl"
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=last_step, initial=step, desc=f"train {config.model}", unit="step")
    summary: dict[str, Any] = {"step": step}
    t_start = time.perf_counter() - elapsed

    def checkpoint() -> None:
        _save_torch(
            {
                "step": step,
                "generator": generator.state_dict(),
                "discriminator": discriminator.state_dict(),
                "opt_g": opt_g.state_dict(),
                "opt_d": opt_d.state_dict(),
                "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "train_config": dataclasses.asdict(config),
                "model_config": model_config,
                "elapsed_s": time.perf_counter() - t_start,
            },
            out / "checkpoint.pt",
        )
        meta = {
            "train_size": config.size,
            "step": step,
            "gan_phase": step > warmup_steps,
            "n_train_images": len(image_files),
            "wall_time_s": round(time.perf_counter() - t_start, 1),
            "summary": f"{config.model} {_short(model_config)} {config.size}px step {step}",
            "train_config": dataclasses.asdict(config),
        }
        _save_torch(checkpoint_dict(config.model, generator, meta), out / "model.pt")

    while step < last_step:
        epoch = step / steps_per_epoch
        factor = lr_factor(config.model, epoch, config.warmup_epochs, config.gan_epochs)
        for group in opt_g.param_groups:
            group["lr"] = lr_g * factor
        for group in opt_d.param_groups:
            group["lr"] = lr_d * factor
        gan = step >= warmup_steps
        images_np, masks_np = make_batch(pool, rng, config, subsample)
        image = torch.from_numpy(images_np.transpose(0, 3, 1, 2).copy()).to(device)
        mask = torch.from_numpy(masks_np[:, None].astype(np.float32)).to(device)
        masked = image * (1 - mask)
        generator.train()
        outputs = generator(image, mask)
        record: dict[str, float] = {}
        if gan:
            discriminator.requires_grad_(True)
            opt_d.zero_grad(set_to_none=True)
            fake = outputs["completed"].detach()
            d_loss = loss_fn.losses.hinge_d(
                _scores(config.model, discriminator, masked, image),
                _scores(config.model, discriminator, masked, fake),
            )
            d_loss.backward()
            opt_d.step()
            record["d"] = float(d_loss.detach())
            discriminator.requires_grad_(False)
            fake_scores = _scores(config.model, discriminator, masked, outputs["completed"])
        else:
            fake_scores = None
        terms = loss_fn.generator(outputs, image, mask, fake_scores)
        g_loss: Any = sum(terms.values())
        opt_g.zero_grad(set_to_none=True)
        g_loss.backward()
        opt_g.step()
        step += 1
        record.update({k: float(v.detach()) for k, v in terms.items()})
        record["g"] = float(g_loss.detach())
        if not all(math.isfinite(v) for v in record.values()):
            raise DataError(f"training diverged at step {step}: {record}")
        entry: dict[str, Any] = {
            "step": step,
            "lr_g": lr_g * factor,
            "phase": "gan" if gan else "warmup",
            "time_s": round(time.perf_counter() - t_start, 2),
            **{k: round(v, 6) for k, v in record.items()},
        }
        if val is not None and (step % config.val_every == 0 or step == last_step):
            entry["val"] = _validate(generator, val, out / "val" / f"step{step:07d}.png")
        _append(log_path, entry)
        summary = entry
        if bar is not None:
            bar.update(1)
            bar.set_postfix(l1=f"{record['l1']:.4f}")
        if step % config.checkpoint_every == 0 or step == last_step:
            checkpoint()
    if bar is not None:
        bar.close()
    if step == 0 or not (out / "model.pt").exists():
        checkpoint()
    summary["out"] = str(out)
    return summary


def _short(model_config: dict[str, Any]) -> str:
    keys = ("ngf", "width", "block", "attention", "back_projection", "coarse_only", "variant")
    return ",".join(f"{k}={model_config[k]}" for k in keys if k in model_config)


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


def _build_discriminator(model: str, model_config: dict[str, Any]) -> Any:
    from tubeloc.inpaint.nets import DeepGINDiscriminator, DiscriminatorConfig, SNPatchGAN

    # small generators get proportionally small discriminators (ndf = ngf; not published)
    if model == "deepgin":
        return DeepGINDiscriminator(DiscriminatorConfig(ndf=int(model_config["ngf"])))
    return SNPatchGAN(DiscriminatorConfig(ndf=max(8, round(64 * model_config["width"]))))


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


@dataclass(frozen=True)
class AutoencoderTrainConfig:
    """``tubeloc train autoencoder`` settings (reconstruction; none published by the source)."""

    width: float = 0.25  # EN/DE channel multiplier (1.0 = VGG-16 widths); must match MDFB width
    size: int = 128  # training image size (random crops of the size·1.25 resized image)
    batch: int = 8  # images per step; not published
    steps: int = 2000  # optimizer steps; not published
    lr: float = 2e-4  # Adam lr; not published
    threads: int = 1  # torch CPU threads
    seed: int = 0  # RNG seed
    max_images: int | None = None  # first N training images only
    checkpoint_every: int = 200  # steps between checkpoints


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
    from tubeloc.fsutil import write_text

    write_text(
        out / "config.json",
        json.dumps(
            {"train": dataclasses.asdict(config), "n_train_images": len(image_files),
             "data": str(data), "versions": _versions()},
            indent=2,
        ) + "\n",
        overwrite=True,
    )  # fmt: skip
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
