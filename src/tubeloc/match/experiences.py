"""Matching against a map of several experiences (issue 14, life-long maps).

:func:`bind` resets a matcher on a route map; when the map holds one experience it *is* that
matcher (nothing changes, answers bit-identical). With several, two designs
(``experiences.combine``; ``auto``, the default, takes each matcher's measured one):

* ``fuse`` — one track on the map's own rows whose evidence per place comes from every
  experience (matchers with ``reset_experiences``: FMPR's belief, SeqSLAM's difference matrix).
  Each experience's distances to the query become z-scores against its own sample (a night
  experience's distances are not a day one's), are carried to the map's rows of the same places
  (:func:`experience_rows`), and a place's z-scores are fused (:func:`fuse_z`: ``mix``, the
  likelihood of "the query looks like one of them", default; ``min``; ``mean``). FMPR's default
  (``experiences_combine = "fuse"``): chosen on synthetic routes of seeds 1 and 2, four pairs of
  added experience and query (mean ±2 precision: fuse mix 0.955, min 0.955, mean 0.952, one
  track per experience 0.935, day map alone 0.886), checked on GardensPoint day_left +
  day_right -> night_right (mix 0.755 against day_right alone 0.745; results §12.6).
* ``select`` — one track per experience: a copy of the matcher per experience, each reset on
  that experience's own map (built by the same builder, so FMPR has its motion model and key
  frames per experience, tubing its tube, SeqSLAM its sequence), all fed the same query
  frames. Per query the answer comes from one experience (:class:`ExperienceConfig`: by default
  the one of highest mean score over the last 10 frames among those that answered a place;
  ``select=frame``: the highest score of this frame; ties: the lower experience id), translated
  from the experience's frame index into the map's place index; its candidates come first, then
  the other experiences' (places, each once) up to the longest list. The scores compared
  across tracks are each matcher's own confidence (a probability for fmpr's belief, a
  uniqueness ratio for nn). The default of every matcher but FMPR (a pooled reference set was
  not used: the sequence matchers need a reference set that is one traversal in order).

Either way the answer names its experience (``Match.extra["experience"]``; with fusion the one
whose z-score at the answered place is lowest). Measured in docs/results.md §12.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.config import config_from_dict, require_at_least
from tubeloc.errors import ConfigError
from tubeloc.match.base import Match
from tubeloc.route.routemap import RouteMap

__all__ = [
    "ExperienceConfig",
    "ExperienceMatcher",
    "add_traversal",
    "bind",
    "experience_config",
    "experience_maps",
    "experience_rows",
    "fuse_z",
    "localize_for_alignment",
    "places_from_answers",
]


def experience_maps(route: RouteMap) -> list[tuple[int, RouteMap, np.ndarray | None]]:
    """``(id, map, place lookup)`` per experience; experience 0's lookup is ``None``
    (its frame indices are the places)."""
    out: list[tuple[int, RouteMap, np.ndarray | None]] = [(0, route, None)]
    out.extend((e.id, e.route, e.place_lookup()) for e in route.experiences)
    return out


def fuse_z(z: np.ndarray, rule: str, beta: float) -> np.ndarray:
    """One z-score per row from several experiences' ``(n_exp, m)`` z-scores (NaN: the
    experience has no frame of that place; row 0, the map itself, has every place).

    ``mix``: the likelihood of a mixture, ``−log mean_e exp(−beta · z_e) / beta`` (the query
    looks like *one* of the experiences of the place, which one unknown); ``min``: the best
    experience; ``mean``: the mean (independent evidence that every experience must share).
    """
    have = np.isfinite(z)
    if rule == "mean" or (rule == "mix" and not beta > 0):  # mix tends to the mean as beta -> 0
        return np.where(have, z, 0.0).sum(axis=0) / have.sum(axis=0)
    if rule == "min":
        return np.min(np.where(have, z, np.inf), axis=0)
    ll = np.where(have, -beta * z, -np.inf)
    top = ll.max(axis=0)
    mean = np.exp(ll - top[None, :]).sum(axis=0) / have.sum(axis=0)
    return -(np.log(mean) + top) / beta


def experience_rows(
    frames: np.ndarray, exp: Any, key: str, who: str = "matcher"
) -> tuple[Any, np.ndarray]:
    """An experience's reference rows by place, for a matcher that fuses experiences.

    Args:
        frames: ``(n_ref,)`` the original frame indices of the map's own rows (experience 0's
            frames are the places).
        exp: the :class:`~tubeloc.route.routemap.Experience`; key: the descriptor set.

    Returns:
        Its descriptor rows (on demand for a large map) and ``(n_ref,) int64``: per row of the
        map the experience's row of the same place (the middle one when it has several, a
        stop), ``-1`` where it has none.

    Raises:
        ConfigError: the experience holds no ``key`` descriptors.
    """
    from tubeloc.route.rows import as_rows

    if not exp.route.has_descriptors(key):
        raise ConfigError(
            f"{who}: experience {exp.id} ({exp.name}) holds no {key!r} descriptors (it was "
            f"built with other settings)"
        )
    dset = exp.route.descriptors(key)
    lut = exp.place_lookup()
    fi = np.asarray(dset.frame_index, np.int64)
    place = np.where(fi < lut.size, lut[np.minimum(fi, max(lut.size - 1, 0))], -1)
    at = np.searchsorted(frames, place)
    ok = (place >= 0) & (at < len(frames))
    ok[ok] = frames[at[ok]] == place[ok]
    rows = np.full(len(frames), -1, np.int64)
    own = np.flatnonzero(ok)
    if own.size:
        order = np.argsort(at[own], kind="stable")
        mine, target = own[order], at[own][order]
        first = np.flatnonzero(np.r_[True, np.diff(target) != 0])
        last = np.r_[first[1:], target.size]
        rows[target[first]] = mine[(first + last - 1) // 2]
    return as_rows(dset.data), rows


@dataclass(frozen=True)
class ExperienceConfig:
    """How the answers of a map's experiences are combined (``--set experiences.KEY=VALUE``)."""

    # recent: best mean score of the last `window` frames; frame: best this frame (results §12).
    select: Literal["recent", "frame"] = "recent"
    # Frames the mean of select=recent covers (a frame without a placed answer counts 0); ours.
    window: int = 10
    # auto: each matcher's measured default (fmpr fuse, others select; results §12.6).
    combine: Literal["auto", "select", "fuse"] = "auto"
    # How fuse merges a place's z-scores: mix (mixture likelihood), min, mean (results §12.6).
    fuse: Literal["mix", "min", "mean"] = "mix"

    def __post_init__(self) -> None:
        require_at_least(self, window=1)
        if self.select not in ("recent", "frame"):
            raise ConfigError(f"experiences.select {self.select!r}: expected recent or frame")
        if self.combine not in ("auto", "select", "fuse"):
            raise ConfigError(
                f"experiences.combine {self.combine!r}: expected auto, select or fuse"
            )
        if self.fuse not in ("mix", "min", "mean"):
            raise ConfigError(f"experiences.fuse {self.fuse!r}: expected mix, min or mean")


def experience_config(overrides: Mapping[str, Mapping[str, Any]] | None = None) -> ExperienceConfig:
    """The ``experiences`` namespace of ``overrides`` (validated, keys listed)."""
    values = dict((overrides or {}).get("experiences", {}))
    out: ExperienceConfig = config_from_dict(ExperienceConfig, values, where="experiences")
    return out


def bind(matcher: Any, route: RouteMap, config: ExperienceConfig | None = None) -> Any:
    """``matcher`` reset on ``route``: itself for a one-experience map; on several
    experiences itself with their evidence fused (``combine`` fuse, or auto and the matcher's
    ``experiences_combine`` is fuse) or else an :class:`ExperienceMatcher` over copies of it
    (``matcher`` must not have been stepped)."""
    if route.n_experiences == 1:
        matcher.reset(route)
        return matcher
    cfg = config or ExperienceConfig()
    combine = cfg.combine
    if combine == "auto":
        combine = getattr(matcher, "experiences_combine", "select")
    if combine == "fuse" and hasattr(matcher, "reset_experiences"):
        matcher.reset_experiences(route, cfg.fuse)
        return matcher
    wrapped = ExperienceMatcher(matcher, route, config)
    wrapped.reset(route)
    return wrapped


class ExperienceMatcher:
    """One track per experience of a map; answers in the map's place index (module docstring).

    Behaves as a matcher (``reset / step / step_described / flush``, ``name``, ``config``,
    ``descriptors``, ``lookahead``, ``timing``); other attributes come from experience 0's copy.
    """

    def __init__(
        self, matcher: Any, route: RouteMap, config: ExperienceConfig | None = None
    ) -> None:
        self._proto = matcher
        self._route = route
        self.experience_config = config or ExperienceConfig()
        self._recent: deque[np.ndarray] = deque()
        self._subs: list[tuple[int, Any, np.ndarray | None]] = []
        self.timing: dict[str, float] = {}

    # the protocol's attributes
    @property
    def name(self) -> str:
        return str(self._proto.name)

    @property
    def config(self) -> Any:
        return self._proto.config

    @property
    def descriptors(self) -> list[Any]:
        return list(self._proto.descriptors)

    @property
    def lookahead(self) -> int:
        return int(getattr(self._proto, "lookahead", 0))

    @property
    def uses_frame(self) -> bool:
        return bool(getattr(self._proto, "uses_frame", False))

    def __getattr__(self, item: str) -> Any:
        if item.startswith("_"):
            raise AttributeError(item)
        subs = self.__dict__.get("_subs")
        return getattr(subs[0][1] if subs else self._proto, item)

    def reset(self, route_map: RouteMap) -> None:
        self._route = route_map
        shared = {id(d): d for d in self._proto.descriptors}  # descriptors are stateless: share
        for d in getattr(self._proto, "all_descriptors", ()):
            shared[id(d)] = d
        self._subs = []
        self._recent = deque(maxlen=self.experience_config.window)
        for exp_id, sub_map, lut in experience_maps(route_map):
            m = copy.deepcopy(self._proto, dict(shared))
            m.reset(sub_map)
            self._subs.append((exp_id, m, lut))

    def _combine_timing(self) -> None:
        total: dict[str, float] = {}
        for _, m, _lut in self._subs:
            for k, v in getattr(m, "timing", {}).items():
                total[k] = total.get(k, 0.0) + float(v)
        self.timing = total

    def step(self, frame: np.ndarray) -> Match:
        out = self._combine([m.step(frame) for _, m, _ in self._subs])
        self._combine_timing()
        return out

    def step_described(self, query: np.ndarray, frame: np.ndarray | None = None) -> Match:
        out = self._combine([m.step_described(query, frame) for _, m, _ in self._subs])
        self._combine_timing()
        return out

    def flush(self) -> list[Match]:
        per: dict[int, list[Match | None]] = {}
        for i, (_, m, _lut) in enumerate(self._subs):
            for a in m.flush():
                per.setdefault(a.query_index, [None] * len(self._subs))[i] = a
        out = []
        for q in sorted(per):
            answers = per[q]
            filled = [a if a is not None else Match(-1, math.nan, "none", q) for a in answers]
            out.append(self._combine(filled))
        return out

    # ---- the combination -------------------------------------------------------------------
    def _place(self, lut: np.ndarray | None, ref: int) -> int:
        if ref < 0:
            return -1
        if lut is None:
            return int(ref)
        return int(lut[ref]) if ref < lut.size else -1

    def _places(self, lut: np.ndarray | None, cands: np.ndarray | None) -> np.ndarray:
        if cands is None:
            return np.zeros(0, np.int64)
        c = np.asarray(cands, np.int64)
        if lut is None:
            return c
        ok = (c >= 0) & (c < lut.size)
        out = np.full(c.shape, -1, np.int64)
        out[ok] = lut[c[ok]]
        return out[out >= 0]

    def _combine(self, answers: list[Match]) -> Match:
        if any(a.state == "pending" for a in answers):
            return Match(-1, math.nan, "pending", answers[0].query_index)
        placed = np.array(
            [
                self._place(lut, a.ref_index) >= 0
                for a, (_, _, lut) in zip(answers, self._subs, strict=True)
            ]
        )
        scores = np.array([float(a.score) for a in answers])
        scores = np.where(placed & np.isfinite(scores), scores, -np.inf)
        self._recent.append(np.where(np.isfinite(scores), scores, 0.0))
        if self.experience_config.select == "recent":
            rank = np.mean(np.stack(self._recent), axis=0)
        else:
            rank = scores
        rank = np.where(placed & np.isfinite(scores), rank, -np.inf)
        best = int(np.argmax(rank)) if np.isfinite(rank).any() else -1
        first = answers[0]
        k = max((len(a.candidates) for a in answers if a.candidates is not None), default=0)
        if best < 0:  # no experience answered a place: experience 0's state
            return Match(
                -1, math.nan, first.state, first.query_index, None, math.nan,
                _with_experience(first.extra, self._subs[0][0]),
            )  # fmt: skip
        win = answers[best]
        exp_id, _, lut = self._subs[best]
        cands = None
        if k:
            order = [best] + [i for i in range(len(answers)) if i != best]
            merged = [self._places(self._subs[i][2], answers[i].candidates) for i in order]
            flat = np.concatenate(merged) if merged else np.zeros(0, np.int64)
            _, first_at = np.unique(flat, return_index=True)
            cands = flat[np.sort(first_at)][:k]
        return Match(
            self._place(lut, win.ref_index),
            win.score,
            win.state,
            win.query_index,
            cands,
            win.distance,
            _with_experience(win.extra, exp_id),
        )


def _with_experience(extra: Mapping[str, float] | None, exp_id: int) -> dict[str, float]:
    return {**dict(extra or {}), "experience": float(exp_id)}


# ---- aligning a traversal without ground truth -------------------------------------------------


def places_from_answers(
    route: RouteMap,
    sub: RouteMap,
    answers: Mapping[int, tuple[int, float]],
    min_confidence: float,
    new_places: bool,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Places of ``sub``'s frames from a localization of its traversal against ``route``.

    ``answers``: original frame index → (place, score). A frame answered a place with score at
    least ``min_confidence`` gets that place; the others get no place (``-1``), or, with
    ``new_places``, a new place each (indices from :meth:`RouteMap.next_place` on, in frame
    order). Returns the places and counts (``aligned``, ``unaligned``, ``new_places``).
    """
    fi = sub.frames.frame_index
    place = np.full(fi.size, -1, np.int64)
    for row, f in enumerate(fi.tolist()):
        ref, score = answers.get(int(f), (-1, math.nan))
        if ref >= 0 and float(score) >= min_confidence:
            place[row] = ref
    low = np.flatnonzero(place < 0)
    n_new = 0
    if new_places and low.size:
        place[low] = route.next_place() + np.arange(low.size)
        n_new = int(low.size)
    stats = {
        "aligned": int(fi.size - low.size),
        "unaligned": 0 if new_places else int(low.size),
        "new_places": n_new,
    }
    return place, stats


def localize_for_alignment(
    matcher: Any, route: RouteMap, frames: Any, config: ExperienceConfig | None = None
) -> dict[int, tuple[int, float]]:
    """Localize the frames of ``frames`` (a :class:`FrameSource`) against ``route`` with every
    experience (:func:`bind`); original frame index → (place, score)."""
    bound = bind(matcher, route, config)
    seen: list[int] = []
    out: dict[int, tuple[int, float]] = {}
    for frame in frames:
        seen.append(int(frame.index))
        m = bound.step(frame.image)
        if m.state != "pending":
            out[seen[m.query_index]] = (int(m.ref_index), float(m.score))
    for m in bound.flush():
        out[seen[m.query_index]] = (int(m.ref_index), float(m.score))
    return out


# ---- appending a traversal as an experience ------------------------------------------------


def add_traversal(
    route: Any,
    source: Any,
    *,
    gt: str | None = None,
    gt_kind: str = "auto",
    align_method: str | None = None,
    min_confidence: float | None = None,
    new_places: bool = False,
    name: str | None = None,
    conditions: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    answers: dict[int, tuple[int, float]] | None = None,
    on_frame: Any = None,
    executor: Any = None,
) -> tuple[Any, dict[str, Any]]:
    """Build ``source`` like ``route`` and append it as an experience (in memory).

    The places come from ``gt`` (``synchronized`` or a file), else from ``answers`` (a
    localization already run: frame index → (place, score), what ``localize --update-map``
    has), else from localizing ``source`` with ``align_method``. Returns the experience and a
    JSON-friendly summary. ``executor`` (:mod:`tubeloc.fleet`) describes ``source`` in its
    tasks (same descriptors); the alignment runs here.
    """
    from tubeloc.errors import ConfigError
    from tubeloc.io.groundtruth import read_ground_truth
    from tubeloc.match import create_matcher, default_min_confidence
    from tubeloc.route.build import build_like, places_from_ground_truth, places_synchronized

    if gt is not None and new_places:
        raise ConfigError("--new-places applies to a traversal aligned by localizing (no --gt)")
    sub = build_like(route, source, on_frame=on_frame, executor=executor)
    info: dict[str, Any] = {"source": source.describe()}
    stats: dict[str, Any]
    if gt == "synchronized":
        place = places_synchronized(route, sub)
        info["alignment"] = "synchronized"
    elif gt is not None:
        n_ref = int(route.frames.frame_index.max()) + 1
        truth = read_ground_truth(gt, len(source), n_ref, gt_kind)
        place = places_from_ground_truth(route, sub, truth)
        info["alignment"] = f"gt:{gt}"
    else:
        if answers is None:
            method = align_method or ("fmpr" if route.meta.get("builder") == "fmpr" else "tubing")
            matcher = create_matcher(method, overrides or {})
            floor = default_min_confidence(matcher.config)
            answers = localize_for_alignment(matcher, route, source, experience_config(overrides))
            info["alignment"] = f"localized:{method}"
        else:
            floor = 0.0
            method = align_method or "localize"
            info["alignment"] = f"localized:{method}"
        if min_confidence is not None:
            floor = float(min_confidence)
        place, stats = places_from_answers(route, sub, answers, floor, new_places)
        info.update(stats, min_confidence=floor)
    if not (place >= 0).any():
        from tubeloc.errors import DataError

        raise DataError(f"{source.name}: no frame of the traversal was placed on the map")
    exp = route.add_experience(
        sub, place, name or Path(str(source.name)).name or "traversal", conditions, info
    )
    summary = {
        "experience": exp.id,
        "name": exp.name,
        "frames": sub.n_frames,
        "placed": int((place >= 0).sum()),
        **{k: v for k, v in info.items() if k != "source"},
    }
    return exp, summary
