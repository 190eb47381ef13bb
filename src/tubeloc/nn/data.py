"""Training sources for the descriptor network (``deep.md`` §2): folders, manifests, synthetic.

A source *spec* is one of

* ``PATH`` or ``PATH@START:STOP`` — a folder of images (searched recursively, natural order; the
  range selects by position in that order): every image is its own place;
* ``MANIFEST.toml`` or ``MANIFEST.toml@START:STOP`` — a dataset manifest
  (:func:`tubeloc.io.dataset.load_manifest`); traversals joined by a ``gt = "synchronized"`` pair
  are time-synchronized, so the same frame index is the same place in all of them and those
  frames form one place (the cross-condition partners of §2); the range selects frame indices;
* ``synth:PRESET`` or ``synth:PRESET@SEED`` — a synthetic street (:mod:`tubeloc.synth`) rendered
  in memory; a place is one reference frame plus, for every other traversal (other light,
  season, offset), its first frame whose exact ground truth is that reference frame. The default
  world seed (1000) differs from the synthetic datasets' defaults (0), so these streets are not
  the ones evaluated on. Besides the presets of :mod:`tubeloc.synth.route`, one training-only
  preset lives here: ``conditions`` (:func:`conditions_preset`: one street under day, dusk,
  night, winter, fog, a busy street and a winter night, each with its own lateral offset:
  seven recordings of every place, for the metric objective's cross-condition positives).

Every image is stored as ``uint8`` luma at ``store_size`` (320 × 240: room for the zoom-in warp
before the 160 × 120 network input). Unreadable images and images smaller than 32 × 32 are
skipped and counted (:attr:`TrainingData.skipped`); a source that yields nothing is an error.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.io.frames import IMAGE_EXTENSIONS, natural_key

log = logging.getLogger(__name__)

__all__ = ["TrainingData", "load_sources", "parse_spec"]

STORE_SIZE = (320, 240)  # (width, height) images are kept at (not published, chosen: 2x input)
MIN_SIDE = 32  # smaller images are skipped (too small to warp meaningfully)
SYNTH_SEED = 1000  # default world seed of synth: sources (disjoint from the test streets)


@dataclass
class TrainingData:
    """Images grouped by place.

    Attributes:
        images: ``(n, h, w) uint8`` luma at the store size.
        place: ``(n,) int64`` global place id (same id = same place).
        source: ``(n,) int64`` index of the spec the image came from.
        position: ``(n,) int64`` the place's position along its source (frame index).
        member: ``(n,) int64`` which recording of the place (0 = the first traversal).
        sources: one summary dict per spec (spec, images, places, skipped).
        skipped: images skipped as unreadable or too small, over all sources.
    """

    images: np.ndarray
    place: np.ndarray
    source: np.ndarray
    position: np.ndarray
    member: np.ndarray
    sources: list[dict[str, Any]] = field(default_factory=list)
    skipped: int = 0

    def __len__(self) -> int:
        return len(self.images)

    def groups(self) -> list[np.ndarray]:
        """For every image, the indices of all images of its place (itself included)."""
        order = np.argsort(self.place, kind="stable")
        ids, starts = np.unique(self.place[order], return_index=True)
        bounds = np.append(starts, len(order))
        members = {int(p): order[bounds[k] : bounds[k + 1]] for k, p in enumerate(ids)}
        return [members[int(p)] for p in self.place]

    def subset(self, index: np.ndarray) -> TrainingData:
        """The images at ``index`` (places and summaries kept)."""
        return TrainingData(
            self.images[index],
            self.place[index],
            self.source[index],
            self.position[index],
            self.member[index],
            self.sources,
            self.skipped,
        )

    def split(self, val_fraction: float) -> tuple[TrainingData, TrainingData]:
        """Hold out the last ``val_fraction`` of the places of every source (disjoint in place).

        Returns:
            ``(train, validation)``; validation is empty when ``val_fraction`` is 0.
        """
        if not 0.0 <= val_fraction < 1.0:
            raise ConfigError(f"val_fraction must be in [0, 1), got {val_fraction}")
        held = np.zeros(len(self), bool)
        if val_fraction > 0:
            for s in np.unique(self.source):
                in_source = self.source == s
                positions = np.unique(self.position[in_source])
                n_val = round(val_fraction * len(positions))
                if n_val == 0 or n_val == len(positions):
                    continue
                cut = positions[len(positions) - n_val]
                held |= in_source & (self.position >= cut)
        return self.subset(np.flatnonzero(~held)), self.subset(np.flatnonzero(held))


def parse_spec(spec: str) -> tuple[str, int | None, int | None]:
    """``"PATH@START:STOP"`` → ``(PATH, START, STOP)`` (``None`` where not given)."""
    match = re.fullmatch(r"(.+?)@(\d*):(\d*)", spec)
    if not match or spec.startswith("synth:"):
        return spec, None, None
    start = int(match.group(2)) if match.group(2) else None
    stop = int(match.group(3)) if match.group(3) else None
    if start is not None and stop is not None and stop <= start:
        raise ConfigError(f"data range in {spec!r}: stop must exceed start")
    return match.group(1), start, stop


def _store(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    shrink = image.shape[1] * image.shape[0] > size[0] * size[1]
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _read_gray(path: Path) -> np.ndarray | None:
    """The gray image, or ``None`` when missing, truncated, corrupt or too large (imagefile)."""
    from tubeloc import imagefile

    if not path.is_file():
        return None
    try:
        image = imagefile.read(path, cv2.IMREAD_GRAYSCALE)
    except imagefile.ImageFault:
        return None
    return image if image.ndim == 2 else None


@dataclass
class _Part:
    images: list[np.ndarray]
    position: list[int]
    member: list[int]
    skipped: int


def _folder(path: Path, start: int | None, stop: int | None, size: tuple[int, int]) -> _Part:
    files = sorted(
        (p for p in path.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()),
        key=lambda p: natural_key(str(p.relative_to(path))),
    )[start:stop]
    if not files:
        raise DataError(f"no images in {path} (looked for {', '.join(IMAGE_EXTENSIONS)})")
    part = _Part([], [], [], 0)
    for k, f in enumerate(files):
        image = _read_gray(f)
        if image is None or min(image.shape) < MIN_SIDE:
            why = (
                "unreadable" if image is None else f"too small ({image.shape[1]}x{image.shape[0]})"
            )
            log.warning("skipped %s: %s", f, why)
            part.skipped += 1
            continue
        part.images.append(_store(image, size))
        part.position.append(k + (start or 0))
        part.member.append(0)
    return part


def _synchronized_sets(dataset: Any) -> list[list[str]]:
    """Traversal names grouped by ``gt = "synchronized"`` pairs (union-find); others alone."""
    parent = {name: name for name in dataset.traversals}

    def root(name: str) -> str:
        while parent[name] != name:
            name = parent[name]
        return name

    for pair in dataset.pairs:
        if pair.gt == "synchronized":
            parent[root(pair.query)] = root(pair.reference)
    sets: dict[str, list[str]] = {}
    for name in dataset.traversals:
        sets.setdefault(root(name), []).append(name)
    return list(sets.values())


def _manifest(
    path: Path, start: int | None, stop: int | None, size: tuple[int, int]
) -> list[_Part]:
    from tubeloc.io.dataset import load_manifest
    from tubeloc.io.frames import SourceOptions

    dataset = load_manifest(path)
    parts = []
    for names in _synchronized_sets(dataset):
        part = _Part([], [], [], 0)
        for member, name in enumerate(names):
            source = dataset.open(
                name, SourceOptions(start=start or 0, stop=stop, resize=size, on_error="skip")
            )
            for frame in source:
                part.images.append(np.ascontiguousarray(frame.image))
                part.position.append(frame.index)
                part.member.append(member)
            part.skipped += len(source.skipped)
        parts.append(part)
    return parts


def conditions_preset(length: float = 240.0, size: tuple[int, int] = (320, 240)) -> Any:
    """The training-only synthetic preset ``conditions``: a ``SynthConfig`` (synth.route).

    One street, a day reference and six other recordings at constant speed (constant, so every
    rendered frame is a new place and none is wasted on stops): dusk, night, winter overcast,
    fog (haze over 25 m, overcast), a busy day street (many parked and oncoming cars, a car
    ahead, pedestrians) and a winter night; lateral offsets from -0.6 to +0.9 m.
    """
    from tubeloc.synth.conditions import ConditionConfig
    from tubeloc.synth.occluders import OccluderConfig
    from tubeloc.synth.profiles import ProfileConfig
    from tubeloc.synth.route import SynthConfig, TraversalConfig, preset

    busy = OccluderConfig(
        parked_per_100m=10.0, oncoming_per_minute=12.0, ahead=True, pedestrians_per_100m=8.0
    )

    def drive(name: str, cond: Any, offset: float, seed: int, occ: Any = None) -> Any:
        return TraversalConfig(
            name,
            cond,
            ProfileConfig("constant", speed=8.0),
            occ or OccluderConfig(),
            lateral_offset=offset,
            seed=seed,
        )

    return SynthConfig(
        name="synthetic street (training conditions)",
        length=length,
        size=size,
        traversals=(
            preset("demo").traversals[0],  # the demo street's reference: day, quiet street
            drive("dusk", ConditionConfig(time="dusk"), -0.3, 1),
            drive("night", ConditionConfig(time="night"), 0.3, 2),
            drive("winter", ConditionConfig(season="winter", overcast=0.8), 0.9, 3),
            drive("fog", ConditionConfig(overcast=1.0, haze_distance=25.0), -0.6, 4),
            drive("busy", ConditionConfig(sun_azimuth_deg=-50.0), 0.5, 5, busy),
            drive("winter_night", ConditionConfig(time="night", season="winter"), -0.4, 6),
        ),
    )


TRAIN_PRESETS = {"conditions": conditions_preset}  # training-only synthetic presets (above)


def _synth(name: str, seed: int, size: tuple[int, int]) -> _Part:
    from tubeloc.synth.route import apply_overrides, generate_route, preset

    base = TRAIN_PRESETS[name]() if name in TRAIN_PRESETS else preset(name)
    config = apply_overrides(base, {"size": [size[0], size[1]]})
    route = generate_route(config, seed=seed)
    part = _Part([], [], [], 0)
    n_ref = route.reference.n_frames
    for member, plan in enumerate(route.plans):
        if member == 0:
            wanted = np.arange(n_ref)
            ref_of = wanted
        else:
            gt = route.ground_truth(plan.name)
            valid = np.flatnonzero(gt >= 0)
            # the first frame of this traversal showing each reference frame
            refs, first = np.unique(gt[valid], return_index=True)
            wanted, ref_of = valid[first], refs
        lookup = dict(zip(wanted.tolist(), ref_of.tolist(), strict=True))
        for j, bgr in enumerate(route.frames(plan.name, 0, int(wanted.max()) + 1)):
            if j in lookup:
                gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
                part.images.append(_store(gray, size))
                part.position.append(lookup[j])
                part.member.append(member)
    return part


def load_sources(specs: list[str], store_size: tuple[int, int] = STORE_SIZE) -> TrainingData:
    """Load every source spec (module docstring) into one :class:`TrainingData`.

    Raises:
        ConfigError: an unknown synthetic preset or a bad range.
        DataError: a missing path, or a source that yields no usable image.
    """
    if not specs:
        raise ConfigError("no training data given (--data PATH|MANIFEST.toml|synth:PRESET)")
    images: list[np.ndarray] = []
    place: list[np.ndarray] = []
    source: list[np.ndarray] = []
    position: list[np.ndarray] = []
    member: list[np.ndarray] = []
    summaries: list[dict[str, Any]] = []
    skipped = 0
    next_place = 0
    for spec in specs:
        if spec.startswith("synth:"):
            name, _, seed_text = spec[len("synth:") :].partition("@")
            try:
                seed = int(seed_text) if seed_text else SYNTH_SEED
            except ValueError:
                raise ConfigError(f"{spec!r}: the seed after @ must be an integer") from None
            parts = [_synth(name, seed, store_size)]
        else:
            text, start, stop = parse_spec(spec)
            path = Path(text)
            if path.suffix.lower() == ".toml":
                parts = _manifest(path, start, stop, store_size)
            elif path.is_dir():
                parts = [_folder(path, start, stop, store_size)]
            else:
                raise DataError(f"training data {text!r}: no such folder or manifest")
        n_before = len(images)
        n_places = 0
        n_skipped = 0
        for part in parts:
            n_skipped += part.skipped
            if not part.images:
                continue
            pos = np.asarray(part.position, np.int64)
            ids, inverse = np.unique(pos, return_inverse=True)
            images.extend(part.images)
            place.append(next_place + inverse.astype(np.int64))
            next_place += len(ids)
            n_places += len(ids)
            source.append(np.full(len(pos), len(summaries), np.int64))
            position.append(pos)
            member.append(np.asarray(part.member, np.int64))
        skipped += n_skipped
        if len(images) == n_before:
            raise DataError(f"training data {spec!r}: no usable image ({n_skipped} skipped)")
        summaries.append(
            {
                "spec": spec,
                "images": len(images) - n_before,
                "places": n_places,
                "skipped": n_skipped,
            }
        )
        if n_skipped:
            log.warning("%s: skipped %d unreadable or too small images", spec, n_skipped)
    return TrainingData(
        np.stack(images),
        np.concatenate(place),
        np.concatenate(source),
        np.concatenate(position),
        np.concatenate(member),
        summaries,
        skipped,
    )
