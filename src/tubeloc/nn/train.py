"""Self-supervised training of the CALC-style autoencoder (``deep.md`` §1–2).

Loop: every step draws a batch of pairs (:mod:`tubeloc.nn.pairs`). With ``objective="hog"``
(the source's) it computes the HOG targets of the partners (:mod:`tubeloc.nn.hog_target`) and
minimizes CALC's Euclidean loss ``1/(2n) Σ ‖decoder(encoder(x)) − hog(y)‖²`` (Caffe's
``EuclideanLoss``). With ``objective="metric"`` (ours, ``deep.md`` §2b) both images of every
pair go through the encoder and the loss is a symmetric InfoNCE (:func:`info_nce`) on the
L2-normalized descriptors: the partner is the positive, the other partners of the batch the
negatives, except those within ``exclude_radius`` positions of the anchor's place along the same
source (:func:`negative_mask`: neighbours on the route are not "other places"); ``hog_weight``
adds the HOG reconstruction as an auxiliary term. Each epoch ends with the validation recall@1
of the encoder on held-out places (:func:`validation_recall`).

Reproducibility: the weights start from ``torch.manual_seed(seed)`` (or, when ``init_weights``
names a file, its encoder: fine-tuning); the image order of epoch
``e`` comes from ``default_rng([seed, e])`` and the pairs of step ``s`` of it from
``default_rng([seed, e, s])``, so a resumed run draws exactly what the uninterrupted run would
have drawn, and on the CPU the resumed weights equal the uninterrupted ones bit for bit.
Checkpoints (``checkpoint.pt``: model, optimizer, position, history, config) are written
temp-then-rename every ``checkpoint_every`` steps and at every epoch end, so an interruption
never leaves a corrupt one.

Outputs in ``out``: ``config.json`` (resolved config, seed, data summary, versions),
``checkpoint.pt``, ``history.json`` (loss per step window, validation per epoch and of the
untrained encoder, ``val_init``),
``encoder.pt`` (last), ``encoder_best.pt`` (best validation recall@1).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.nn.data import STORE_SIZE, TrainingData, load_sources
from tubeloc.nn.pairs import PairConfig, PairSampler, make_pair

log = logging.getLogger(__name__)

__all__ = [
    "TrainConfig",
    "TrainResult",
    "encode",
    "hard_neighbours",
    "info_nce",
    "negative_mask",
    "train",
    "validation_recall",
]


@dataclass(frozen=True)
class TrainConfig:
    """Settings of ``tubeloc train descriptor``."""

    # passes over the training images (CALC: ~42 of Places365; ours: small data, more passes).
    epochs: int = 30
    # images per step; source (CALC): 256. Ours: 64 (a CPU step of 256 takes ~8 s here).
    batch: int = 64
    # "sgd" (CALC's) or "adam" (our choice: CALC's SGD barely moves in a CPU run's steps).
    optimizer: Literal["adam", "sgd"] = "adam"
    # learning rate; CALC's SGD: 0.0009. Adam: 3e-4 (our choice).
    lr: float = 3e-4
    # SGD momentum; source (CALC): 0.9.
    momentum: float = 0.9
    # L2 weight decay; source (CALC): 0.0005.
    weight_decay: float = 5e-4
    # training pairs: "full" (deep.md §2) or "warp" (CALC-style).
    augment: Literal["full", "warp"] = "full"
    # largest inward corner move of the warp (fraction of the side); source (CALC): 1/4.
    max_shift: float = 0.25
    # gamma range of eq. 3.26; source: [0.1, 2.5].
    gamma_range: tuple[float, float] = (0.1, 2.5)
    # share of the places of each source held out for validation (not published; our choice).
    val_fraction: float = 0.1
    # validation: a match is right within this many positions (VPR-Bench's GardensPoint +-2).
    val_tolerance: int = 2
    # steps between checkpoints (and an epoch end always writes one).
    checkpoint_every: int = 50
    # stop after this many steps in total (0 = run all epochs); a later --resume continues.
    max_steps: int = 0
    # stop after this many minutes of this run (0 = no limit); a later --resume continues.
    max_minutes: float = 0.0
    # torch CPU threads (1 keeps a shared machine usable).
    threads: int = 1
    # "auto" = CUDA when present, else CPU; or "cpu" / "cuda".
    device: str = "auto"
    # input: "none" = the plain image (deep.md §1), "lcn" = local contrast normalized (ours).
    input_norm: Literal["none", "lcn"] = "none"
    # HOG target backend: "opencv" (measured faster) or "numpy".
    hog_backend: Literal["opencv", "numpy"] = "opencv"
    # loss: "hog" = deep.md §1's HOG reconstruction (source); "metric" = InfoNCE on the descriptor.
    objective: Literal["hog", "metric"] = "hog"
    # weight of the HOG reconstruction term added to the metric loss (0 = metric loss alone).
    hog_weight: float = 0.0
    # InfoNCE temperature of the metric objective (cosine logits / temperature; our choice).
    temperature: float = 0.07
    # metric negatives exclude batch images this close (positions, same source) to the anchor.
    exclude_radius: int = 10
    # metric: batch slots given to hard negatives, route neighbours of other batch images (0 = off).
    hard_negatives: int = 0
    # (min, max) positions along the same source between a hard negative and its anchor.
    hard_range: tuple[int, int] = (3, 10)
    # also validate (and keep the best) every this many steps (0 = at epoch ends only).
    val_every: int = 0
    # encoder weights to fine-tune from (shipped name or .pt, same input_norm; "" = fresh); ours
    init_weights: str = ""
    # keep only this many conv2 channels (of 128; 0 = all): prune-aware training, tubeloc.nn.prune
    prune_conv2: int = 0
    # random seed of weights, order, pairs.
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch < 1:
            raise ConfigError(f"epochs and batch must be >= 1, got {self.epochs}, {self.batch}")
        if self.optimizer not in ("adam", "sgd"):
            raise ConfigError(f"optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if self.checkpoint_every < 1 or self.threads < 1:
            raise ConfigError("checkpoint_every and threads must be >= 1")
        if self.input_norm not in ("none", "lcn"):
            raise ConfigError(f"input_norm must be 'none' or 'lcn', got {self.input_norm!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ConfigError(f"device must be auto, cpu or cuda, got {self.device!r}")
        if self.objective not in ("hog", "metric"):
            raise ConfigError(f"objective must be 'hog' or 'metric', got {self.objective!r}")
        if not self.hog_weight >= 0:
            raise ConfigError(f"hog_weight must be >= 0, got {self.hog_weight}")
        if not self.temperature > 0:
            raise ConfigError(f"temperature must be > 0, got {self.temperature}")
        if self.exclude_radius < 0:
            raise ConfigError(f"exclude_radius must be >= 0, got {self.exclude_radius}")
        if self.objective == "metric" and self.batch < 2:
            raise ConfigError("the metric objective needs batch >= 2 (in-batch negatives)")
        self._check_hard_negatives()
        if self.val_every < 0:
            raise ConfigError(f"val_every must be >= 0, got {self.val_every}")
        if not 0 <= self.prune_conv2 <= 128:
            raise ConfigError(f"prune_conv2 must be in [0, 128] (0 = off), got {self.prune_conv2}")
        self.pairs  # noqa: B018  # builds (and so validates) the pair settings

    def _check_hard_negatives(self) -> None:
        if self.hard_negatives == 0:
            return
        if self.objective != "metric":
            raise ConfigError("hard_negatives needs objective 'metric'")
        if not 0 < self.hard_negatives <= self.batch // 2:
            raise ConfigError(
                f"hard_negatives must be in [0, batch/2 = {self.batch // 2}], "
                f"got {self.hard_negatives}"
            )
        lo, hi = self.hard_range
        if not 1 <= lo <= hi:
            raise ConfigError(f"hard_range must be 1 <= min <= max, got {self.hard_range}")
        if lo <= self.exclude_radius:
            raise ConfigError(
                f"hard_range min ({lo}) must exceed exclude_radius ({self.exclude_radius}), "
                "or the hard negatives are masked out"
            )

    @property
    def fresh(self) -> int:
        """Images of a batch drawn from the epoch's order (the rest are hard negatives)."""
        return self.batch - self.hard_negatives

    @property
    def pairs(self) -> PairConfig:
        return PairConfig(self.augment, self.max_shift, tuple(self.gamma_range))  # type: ignore[arg-type]


@dataclass
class TrainResult:
    """What a training run produced."""

    out: Path
    steps: int
    finished: bool  # all epochs done (False: stopped by max_steps / max_minutes)
    history: dict[str, Any]
    encoder: Path | None
    best_encoder: Path | None


def encode(encoder: Any, images: np.ndarray, device: str = "cpu", batch: int = 128) -> np.ndarray:
    """L2-normalized descriptors of ``(n, 120, 160) uint8`` images → ``(n, 1064) float32``."""
    import torch

    out = np.empty((len(images), 1064), np.float32)
    encoder.eval()
    with torch.inference_mode():
        for start in range(0, len(images), batch):
            x = torch.from_numpy(images[start : start + batch]).to(device).float().div_(255.0)
            out[start : start + batch] = encoder(x[:, None]).cpu().numpy()
    norm = np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    return out / norm


def _validation_set(val: TrainingData, config: TrainConfig) -> dict[str, np.ndarray]:
    """References (member 0 of each held-out place) and queries (its other recordings; for a
    place seen once, a fixed random §2 transform of it)."""
    import cv2

    size = config.pairs.output_size
    small = np.stack([cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in val.images])
    ref = np.flatnonzero(val.member == 0)
    multi = np.flatnonzero(val.member > 0)
    has_partner = np.isin(val.place[ref], val.place[multi])
    single = ref[~has_partner]
    rng = np.random.default_rng([config.seed, 7919])
    full = PairConfig("full", config.max_shift, tuple(config.gamma_range))  # type: ignore[arg-type]
    made = [make_pair(val.images[i], val.images[i], full, rng)[0] for i in single]
    queries = np.concatenate([small[multi], np.stack(made)]) if made else small[multi]
    q_index = np.concatenate([multi, single])
    return {
        "ref_images": small[ref],
        "ref_source": val.source[ref],
        "ref_position": val.position[ref],
        "query_images": queries,
        "query_source": val.source[q_index],
        "query_position": val.position[q_index],
    }


def validation_recall(
    encoder: Any, vset: dict[str, np.ndarray], tolerance: int, device: str = "cpu"
) -> tuple[float, float]:
    """Recall@1 of the encoder on a validation set (right = same source, |Δposition| ≤ tol).

    Returns:
        ``(recall@1, active)``: ``active`` = share of descriptor values > 0 (a dead encoder,
        all ReLUs at 0, shows as 0).
    """
    if len(vset["query_images"]) == 0 or len(vset["ref_images"]) == 0:
        return math.nan, math.nan
    ref = encode(encoder, vset["ref_images"], device)
    query = encode(encoder, vset["query_images"], device)
    best = np.argmax(query @ ref.T, axis=1)
    right = (vset["ref_source"][best] == vset["query_source"]) & (
        np.abs(vset["ref_position"][best] - vset["query_position"]) <= tolerance
    )
    return float(right.mean()), float((ref > 0).mean())


# config fields added after the first runs, with the value those runs had (resume compares them)
_ADDED_LATER: dict[str, Any] = {
    "input_norm": "none",
    "objective": "hog",
    "hog_weight": 0.0,
    "temperature": 0.07,
    "exclude_radius": 10,
    "hard_negatives": 0,
    "hard_range": (3, 10),
    "val_every": 0,
    "init_weights": "",
    "prune_conv2": 0,
}


def negative_mask(source: np.ndarray, position: np.ndarray, radius: int) -> np.ndarray:
    """Which in-batch pairs may serve as negatives: ``(n, n) bool``, ``[i, j]`` True when image
    ``j``'s place is not within ``radius`` positions of anchor ``i``'s along the same source (the
    anchor's route neighbourhood, its own place included, is never a negative; the diagonal,
    the positive, is False too)."""
    same = source[:, None] == source[None, :]
    near = np.abs(position[:, None] - position[None, :]) <= radius
    return ~(same & near)


def hard_neighbours(
    source: np.ndarray,
    position: np.ndarray,
    anchors: np.ndarray,
    span: tuple[int, int],
    rng: np.random.Generator,
) -> np.ndarray:
    """One hard negative per anchor: an image of the same source whose place lies ``span[0]``
    to ``span[1]`` positions away (either direction; drawn uniformly among the positions that
    exist, then among their recordings); an anchor with no such neighbour gets a random image.

    Args:
        source, position: ``(n,)`` of every training image.
        anchors: indices into them.
        span: ``(min, max)`` distance along the source.
        rng: randomness (draws a fixed amount per anchor, so a resumed run repeats it).

    Returns:
        ``(len(anchors),) int64`` image indices.
    """
    key = source.astype(np.int64) * (int(position.max()) + 2 * span[1] + 1) + position
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    offsets = np.arange(span[0], span[1] + 1)
    offsets = np.concatenate([-offsets[::-1], offsets])
    out = np.empty(len(anchors), np.int64)
    for k, a in enumerate(anchors):
        want = key[a] + offsets
        lo = np.searchsorted(sorted_key, want, side="left")
        hi = np.searchsorted(sorted_key, want, side="right")
        found = np.flatnonzero(hi > lo)  # the key spacing keeps every hit in a's source
        u, v = rng.random(), rng.random()
        if len(found) == 0:
            out[k] = int(u * len(source))
            continue
        j = found[int(u * len(found))]
        out[k] = order[lo[j] + int(v * (hi[j] - lo[j]))]
    return out


def info_nce(anchor: Any, positive: Any, negatives: Any, temperature: float) -> Any:
    """Symmetric InfoNCE over L2-normalized descriptors (the metric objective).

    Args:
        anchor: ``(n, d)`` descriptors of the network inputs (not yet normalized).
        positive: ``(n, d)`` descriptors of their partners; row ``i`` is anchor ``i``'s positive.
        negatives: ``(n, n) bool`` tensor, :func:`negative_mask` (True = usable negative).
        temperature: logits = cosine / temperature.

    Returns:
        the scalar loss: the mean over both directions (anchor → partners, partner → anchors)
        of the cross-entropy of the positive among the positive and the usable negatives.
    """
    import torch

    a = torch.nn.functional.normalize(anchor, dim=1, eps=1e-12)
    p = torch.nn.functional.normalize(positive, dim=1, eps=1e-12)
    logits = (a @ p.T) / temperature
    keep = negatives | torch.eye(len(a), dtype=torch.bool, device=a.device)
    logits = logits.masked_fill(~keep, float("-inf"))
    target = torch.arange(len(a), device=a.device)
    forward = torch.nn.functional.cross_entropy(logits, target)
    backward = torch.nn.functional.cross_entropy(logits.T, target)
    return 0.5 * (forward + backward)


def _versions() -> dict[str, str]:
    import torch

    from tubeloc import __version__

    return {"tubeloc": __version__, "torch": torch.__version__, "numpy": np.__version__}


def _save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    import torch

    from tubeloc.fsutil import atomic_path

    with atomic_path(path, overwrite=True) as tmp:
        torch.save(payload, tmp)


def train(
    data: list[str] | TrainingData,
    out: str | Path,
    config: TrainConfig | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: Callable[[int, int, float], None] | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """Train the autoencoder; see the module docstring for outputs and reproducibility.

    Args:
        data: source specs (:func:`tubeloc.nn.data.load_sources`) or loaded data.
        out: output folder.
        config: settings (defaults: :class:`TrainConfig`).
        resume: continue from ``out/checkpoint.pt`` (its config must match, except the stop
            limits ``epochs``, ``max_steps``, ``max_minutes``, ``threads``, ``device``, and
            ``lr``: a new learning rate applies from the resumed step on and is logged).
        overwrite: allow a fresh run into a folder that already holds a run.
        progress: ``progress(step, total_steps, loss)`` after every step (e.g. a tqdm bar).
        callback: ``callback(step, loss)`` after every step and its checkpoint (tests use it to
            interrupt a run).

    Raises:
        ConfigError: bad settings; resuming with another config; a fresh run over an existing
            one without ``overwrite``.
        DataError: no usable data, or a corrupt checkpoint.
    """
    import torch

    # subnormal floats as zero while training (weight decay drives weights subnormal, and the
    # CPU is then 20-30x slower: measured 26 s vs. 1.3 s for one validation batch of 128);
    # the thread's previous mode is restored after.
    before = _flush_denormal_on()
    torch.set_flush_denormal(True)
    try:
        return _train(data, out, config, resume, overwrite, progress, callback)
    finally:
        torch.set_flush_denormal(before)


def _flush_denormal_on() -> bool:
    """Whether this thread currently flushes subnormal floats to zero."""
    import torch

    return float((torch.tensor([1e-39]) * 1.0)[0]) == 0.0


def _train(
    data: list[str] | TrainingData,
    out: str | Path,
    config: TrainConfig | None,
    resume: bool,
    overwrite: bool,
    progress: Callable[[int, int, float], None] | None,
    callback: Callable[[int, float], None] | None,
) -> TrainResult:
    """The run, in named steps: check the output (:func:`_checkpoint_path`), pick the device
    (:func:`_device`), split the data (:func:`_prepare_data`), make the model and optimizer
    (:func:`_make_model`), restore a checkpoint (:func:`_restore`), write ``config.json``
    (:func:`_write_run_info`), then the loop (:func:`_loop`: one step is :func:`_batch_loss`, an
    epoch end is :func:`_end_epoch`)."""
    import torch

    config = config or TrainConfig()
    out = Path(out)
    ckpt_path = _checkpoint_path(out, resume, overwrite)
    torch.set_num_threads(config.threads)
    device = _device(config)
    data_ = _prepare_data(data, config)
    torch.manual_seed(config.seed)
    run = _make_model(config, device, data_)
    if resume:
        _restore(ckpt_path, out, config, run, len(data_.train))
    _write_run_info(out, config, device, data_)
    _loop(out, ckpt_path, config, device, data_, run, progress, callback)
    finished = run.step >= data_.steps_per_epoch * config.epochs
    if not (out / "encoder.pt").exists() or not finished:
        from tubeloc.nn.weights import save_encoder

        meta = {**_meta_base(config, device, data_, run), "step": run.step}
        save_encoder(out / "encoder.pt", run.model.encoder, meta, overwrite=True)
    return TrainResult(
        out,
        run.step,
        finished,
        run.history,
        out / "encoder.pt",
        out / "encoder_best.pt" if (out / "encoder_best.pt").exists() else None,
    )


# ---- the steps of _train --------------------------------------------------------------------

# what a resume may change: the stop limits, the hardware, and the learning rate (to continue a
# plateaued run with a lower one; the change is logged in history["lr_changes"])
_RESUME_MAY_CHANGE = frozenset({"epochs", "max_steps", "max_minutes", "threads", "device", "lr"})


@dataclass
class _Data:
    """The data of a run: loaded sources, the split, the pair sampler, the validation set."""

    loaded: TrainingData
    train: TrainingData
    val: TrainingData
    sampler: PairSampler
    vset: dict[str, np.ndarray] | None
    steps_per_epoch: int
    total_steps: int


@dataclass
class _Run:
    """The mutable state of a run: what a checkpoint holds."""

    model: Any
    optimizer: Any
    cfg_dict: dict[str, Any]
    history: dict[str, Any] = dataclasses.field(default_factory=lambda: {"loss": [], "val": []})
    step: int = 0
    best: float = -1.0
    # the conv2 channels kept by prune-aware training (None = all): re-applied after every step
    conv2_keep: np.ndarray | None = None


def _checkpoint_path(out: Path, resume: bool, overwrite: bool) -> Path:
    """``out/checkpoint.pt``, after checking that a fresh run or a resume may start there."""
    ckpt_path = out / "checkpoint.pt"
    if not resume and ckpt_path.exists() and not overwrite:
        raise ConfigError(f"{out} already holds a training run (use --resume or --overwrite)")
    if resume and not ckpt_path.is_file():
        raise ConfigError(f"nothing to resume: {ckpt_path} does not exist")
    return ckpt_path


def _device(config: TrainConfig) -> str:
    """``config.device`` resolved: ``"auto"`` = CUDA when torch sees one, else the CPU."""
    import torch

    device = "cuda" if config.device == "auto" and torch.cuda.is_available() else config.device
    if device == "auto":
        device = "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' asked for but torch sees no CUDA device")
    return device


def _prepare_data(data: list[str] | TrainingData, config: TrainConfig) -> _Data:
    """Load (unless given loaded), split by place, and size the run in steps."""
    loaded = data if isinstance(data, TrainingData) else load_sources(list(data), STORE_SIZE)
    train_set, val_set = loaded.split(config.val_fraction)
    if len(train_set) < config.batch:
        raise DataError(
            f"only {len(train_set)} training images after the validation split; need at least "
            f"one batch ({config.batch})"
        )
    sampler = PairSampler(list(train_set.images), train_set.groups(), config.pairs)
    vset = _validation_set(val_set, config) if len(val_set) else None
    steps_per_epoch = len(train_set) // config.fresh
    total_steps = steps_per_epoch * config.epochs
    if config.max_steps:
        total_steps = min(total_steps, config.max_steps)
    return _Data(loaded, train_set, val_set, sampler, vset, steps_per_epoch, total_steps)


def _make_model(config: TrainConfig, device: str, data: _Data) -> _Run:
    """The autoencoder (its decoder started at the mean HOG when HOG is a loss term) and the
    optimizer; call after ``torch.manual_seed``."""
    import torch

    from tubeloc.nn.calc import CalcAutoencoder
    from tubeloc.nn.hog_target import hog_targets

    # channels-last activations and the fused Adam kernel: same arithmetic, ~1.4x faster steps on
    # a CPU (measured with benchmarks/calc_train_step.py)
    model = CalcAutoencoder(input_norm=config.input_norm).to(device)
    if config.init_weights:
        _load_init(model, config)
    keep = _prune_at_start(model, config, data, device) if config.prune_conv2 else None
    model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    if config.optimizer == "adam":
        optimizer: torch.optim.Optimizer = torch.optim.Adam(
            model.parameters(), lr=config.lr, weight_decay=config.weight_decay, fused=True
        )
    else:
        optimizer = torch.optim.SGD(
            model.parameters(),
            lr=config.lr,
            momentum=config.momentum,
            weight_decay=config.weight_decay,
        )
    if config.objective == "hog" or config.hog_weight > 0:
        # the decoder starts at the mean HOG of a fixed sample of pairs (CalcDecoder.init_output)
        init_rng = np.random.default_rng([config.seed, 104729])
        n = len(data.train)
        sample = init_rng.choice(n, size=min(n, 256), replace=False)
        partners = data.sampler.batch(sample, init_rng)[1]
        mean_hog = hog_targets(partners, config.hog_backend).mean(axis=0)
        model.decoder.init_output(torch.from_numpy(mean_hog).to(device))
    run = _Run(model, optimizer, dataclasses.asdict(config), conv2_keep=keep)
    if keep is not None:
        run.history["conv2_keep"] = keep.tolist()
    return run


def _prune_at_start(model: Any, config: TrainConfig, data: _Data, device: str) -> np.ndarray:
    """Prune-aware training (issue 13; not in the source): choose the ``prune_conv2`` conv2
    channels that matter most to conv3 (:func:`tubeloc.nn.prune.conv2_importance`) on 64
    training images spread over the training set, from the starting weights, and zero the
    others (:func:`_apply_conv2_mask`, after every step too), so the network trains as the
    pruned network it will be exported as (``tubeloc train export --prune-conv2 K`` then reads
    the kept channels from the weights file). Returns the kept channels, sorted."""
    import cv2

    from tubeloc.nn.prune import conv2_importance, keep_top

    size = config.pairs.output_size
    n = len(data.train)
    pick = np.unique(np.linspace(0, n - 1, num=min(64, n)).round().astype(int))
    small = np.stack(
        [cv2.resize(data.train.images[i], size, interpolation=cv2.INTER_AREA) for i in pick]
    )
    inputs = (small.astype(np.float32) / 255.0)[:, None]
    encoder = model.encoder.cpu()
    keep = keep_top(conv2_importance(encoder, inputs), config.prune_conv2)
    model.to(device)
    _apply_conv2_mask(model.encoder, keep)
    log.info("prune-aware training: %d conv2 channels kept", len(keep))
    return keep


def _apply_conv2_mask(encoder: Any, keep: np.ndarray) -> None:
    """Zero conv2's weights and bias of every channel outside ``keep`` and conv3's weights that
    read them: the network is then exactly the pruned one (:func:`tubeloc.nn.prune.
    masked_forward`). Applied after every optimizer step, so neither Adam's moments nor weight
    decay revive a dropped channel."""
    import torch

    drop = np.setdiff1d(np.arange(encoder.conv2.out_channels), keep)
    if len(drop) == 0:
        return
    index = torch.from_numpy(drop).to(encoder.conv2.weight.device)
    with torch.no_grad():
        encoder.conv2.weight.index_fill_(0, index, 0.0)
        encoder.conv2.bias.index_fill_(0, index, 0.0)
        encoder.conv3.weight.index_fill_(1, index, 0.0)


def _load_init(model: Any, config: TrainConfig) -> None:
    """Copy the encoder weights of ``config.init_weights`` into ``model.encoder`` (fine-tuning,
    e.g. of ``calc_metric`` with hard negatives, issue 13; not in the source). The input norm
    must match; the decoder, the optimizer and the data order start fresh."""
    from tubeloc.nn.weights import load_encoder, resolve_weights

    encoder, _ = load_encoder(resolve_weights(config.init_weights, ".pt"))
    if (encoder.lcn is not None) != (config.input_norm == "lcn"):
        raise ConfigError(
            f"init_weights {config.init_weights!r}: its input differs from input_norm "
            f"{config.input_norm!r} (the encoder must be the same network)"
        )
    model.encoder.load_state_dict(encoder.state_dict())


def _restore(ckpt_path: Path, out: Path, config: TrainConfig, run: _Run, n_train: int) -> None:
    """Load the checkpoint into ``run`` after checking that its settings and data match."""
    from tubeloc.safeload import torch_load

    ckpt = torch_load(ckpt_path, "checkpoint")
    old = dict(ckpt["config"])
    for key, value in _ADDED_LATER.items():  # runs from before these options
        old.setdefault(key, value)
    cfg_dict = run.cfg_dict
    diff = sorted(
        k
        for k in cfg_dict
        if k not in _RESUME_MAY_CHANGE and json.dumps(old.get(k)) != json.dumps(cfg_dict[k])
    )
    if diff:
        raise ConfigError(
            f"cannot resume {out} with other settings: {', '.join(diff)} differ "
            f"(checkpoint {diff[0]}={old.get(diff[0])!r}, now {cfg_dict[diff[0]]!r})"
        )
    if int(ckpt["n_train"]) != n_train:
        raise ConfigError(
            f"cannot resume {out}: the data changed ({ckpt['n_train']} training images in "
            f"the checkpoint, {n_train} now)"
        )
    run.model.load_state_dict(ckpt["model"])
    run.optimizer.load_state_dict(ckpt["optimizer"])
    run.step = int(ckpt["step"])
    run.history = json.loads(ckpt["history"])
    run.best = float(ckpt["best"])
    if "conv2_keep" in run.history:  # the channels chosen when the run started
        run.conv2_keep = np.asarray(run.history["conv2_keep"], np.int64)
    old_lr = float(run.optimizer.param_groups[0]["lr"])
    if old_lr != config.lr:
        for group in run.optimizer.param_groups:
            group["lr"] = config.lr
        run.history.setdefault("lr_changes", []).append(
            {"step": run.step, "from": old_lr, "to": config.lr}
        )
        log.info("resuming at step %d with lr %g (was %g)", run.step, config.lr, old_lr)


def _write_run_info(out: Path, config: TrainConfig, device: str, data: _Data) -> None:
    """``out/config.json``: the resolved config, seed, device, data summary and versions."""
    from tubeloc.fsutil import write_text

    run_info = {
        "config": dataclasses.asdict(config),
        "seed": config.seed,
        "device": device,
        "data": data.loaded.sources,
        "skipped_images": data.loaded.skipped,
        "train_images": len(data.train),
        "train_places": len(np.unique(data.train.place)),
        "val_images": len(data.val),
        "steps_per_epoch": data.steps_per_epoch,
        "versions": _versions(),
    }
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "config.json", json.dumps(run_info, indent=2) + "\n", overwrite=True)


def _meta_base(
    config: TrainConfig, device: str, data: _Data, run: _Run | None = None
) -> dict[str, Any]:
    meta = {"data": data.loaded.sources, "config": dataclasses.asdict(config), "device": device}
    if run is not None and run.conv2_keep is not None:
        meta["conv2_keep"] = run.conv2_keep.tolist()  # read by export and the calc plug-in
    return meta


def _loop(
    out: Path,
    ckpt_path: Path,
    config: TrainConfig,
    device: str,
    data: _Data,
    run: _Run,
    progress: Callable[[int, int, float], None] | None,
    callback: Callable[[int, float], None] | None,
) -> None:
    """Steps until ``data.total_steps`` (or ``max_minutes``), with checkpoints, the validation
    of the untrained encoder (``val_init``) and of every epoch end; writes ``history.json``."""
    from tubeloc.fsutil import write_text

    wall_before = float(run.history.get("wall_s", 0.0))
    t_start = time.perf_counter()

    def checkpoint() -> None:
        run.history["wall_s"] = wall_before + time.perf_counter() - t_start
        if run.history["loss"]:
            last = run.history["loss"][-1]
            log.info(
                "step %d: loss %.4f (%.0f s), checkpoint",
                run.step,
                last["loss"],
                run.history["wall_s"],
            )
        _save_checkpoint(
            ckpt_path,
            {
                "model": run.model.state_dict(),
                "optimizer": run.optimizer.state_dict(),
                "step": run.step,
                "config": run.cfg_dict,
                "n_train": len(data.train),
                "history": json.dumps(run.history),
                "best": run.best,
            },
        )

    if run.step == 0 and data.vset and "val_init" not in run.history:
        # the untrained encoder's validation: a reference line (does training help at all?),
        # not a candidate for encoder_best
        recall, active = validation_recall(
            run.model.encoder, data.vset, config.val_tolerance, device
        )
        run.history["val_init"] = {"recall_at_1": recall, "active": active}
        log.info("before training: val recall@1 %.3f, active %.3f", recall, active)
    t_start = time.perf_counter()
    window: list[float] = []
    run.model.train()
    while run.step < data.total_steps:
        loss = _batch_loss(config, device, data, run)
        run.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        run.optimizer.step()
        if run.conv2_keep is not None:
            _apply_conv2_mask(run.model.encoder, run.conv2_keep)
        run.step += 1
        step = run.step
        value = float(loss.detach())
        window.append(value)
        if len(window) == 10 or step == data.total_steps:
            run.history["loss"].append({"step": step, "loss": float(np.mean(window))})
            window = []
        epoch_end = step % data.steps_per_epoch == 0
        validate = epoch_end or bool(config.val_every and step % config.val_every == 0)
        if validate:
            wall = wall_before + time.perf_counter() - t_start
            _end_epoch(out, config, device, data, run, value, wall)
        if validate or step % config.checkpoint_every == 0 or step == data.total_steps:
            checkpoint()
        if progress is not None:
            progress(step, data.total_steps, value)
        if callback is not None:
            callback(step, value)
        if config.max_minutes and (time.perf_counter() - t_start) > 60 * config.max_minutes:
            if step % config.checkpoint_every and not validate:
                checkpoint()
            break
    run.history["wall_s"] = wall_before + time.perf_counter() - t_start
    write_text(out / "history.json", json.dumps(run.history, indent=2) + "\n", overwrite=True)


def _batch_loss(config: TrainConfig, device: str, data: _Data, run: _Run) -> Any:
    """The loss of step ``run.step``: its batch of pairs drawn from its own seeded generator."""
    import torch

    from tubeloc.nn.hog_target import hog_targets

    model = run.model
    epoch, in_epoch = divmod(run.step, data.steps_per_epoch)
    order = np.random.default_rng([config.seed, epoch]).permutation(len(data.train))
    index = order[in_epoch * config.fresh : (in_epoch + 1) * config.fresh]
    rng = np.random.default_rng([config.seed, epoch, in_epoch])
    if config.hard_negatives:
        hard = hard_neighbours(
            data.train.source,
            data.train.position,
            index[: config.hard_negatives],
            config.hard_range,
            rng,
        )
        index = np.concatenate([index, hard])
    inputs, partners = data.sampler.batch(index, rng)
    x = torch.from_numpy(inputs).to(device).float().div_(255.0)[:, None]
    x = x.contiguous(memory_format=torch.channels_last)
    model.train()
    if config.objective == "hog":
        y = torch.from_numpy(hog_targets(partners, config.hog_backend)).to(device)
        return 0.5 * ((model(x) - y) ** 2).sum(dim=1).mean()
    xp = torch.from_numpy(partners).to(device).float().div_(255.0)[:, None]
    both = torch.cat([x, xp.contiguous(memory_format=torch.channels_last)])
    codes = model.encoder(both)
    mask = negative_mask(
        data.train.source[index], data.train.position[index], config.exclude_radius
    )
    loss = info_nce(
        codes[: len(index)],
        codes[len(index) :],
        torch.from_numpy(mask).to(device),
        config.temperature,
    )
    if config.hog_weight > 0:
        y = torch.from_numpy(hog_targets(partners, config.hog_backend)).to(device)
        rec = model.decoder(codes[: len(index)])
        loss = loss + config.hog_weight * 0.5 * ((rec - y) ** 2).sum(dim=1).mean()
    return loss


def _end_epoch(
    out: Path, config: TrainConfig, device: str, data: _Data, run: _Run, value: float, wall: float
) -> None:
    """Validate the encoder, log the epoch, save ``encoder.pt`` and, when it is the best so
    far on validation, ``encoder_best.pt``."""
    from tubeloc.nn.weights import save_encoder

    step = run.step
    recall, active = (
        validation_recall(run.model.encoder, data.vset, config.val_tolerance, device)
        if data.vset
        else (math.nan, math.nan)
    )
    epoch = step // data.steps_per_epoch
    run.history["val"].append(
        {"epoch": epoch, "step": step, "recall_at_1": recall, "active": active, "wall_s": wall}
    )
    log.info("epoch %d: loss %.4f, val recall@1 %.3f, active %.3f", epoch, value, recall, active)
    if active == 0:
        log.warning("the encoder is dead (every descriptor value is 0): lower the lr")
    meta = {**_meta_base(config, device, data, run), "step": step, "val_recall_at_1": recall}
    save_encoder(out / "encoder.pt", run.model.encoder, meta, overwrite=True)
    if not math.isnan(recall) and recall > run.best:
        run.best = recall
        save_encoder(out / "encoder_best.pt", run.model.encoder, meta, overwrite=True)
    run.model.train()
