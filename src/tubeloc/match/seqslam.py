"""SeqSLAM as a streaming matcher (``baselines.md`` steps 2–5).

Milford & Wyeth, "SeqSLAM: Visual route-based navigation for sunny summer days and stormy winter
nights", ICRA 2012; defaults of OpenSeqSLAM (Sünderhauf, Neubert & Protzel, 2013). Every step
adds one column of the difference matrix and answers from the last ``ds`` columns:

1. *Difference column* ``D[:, j]``: the descriptor distance of query ``j`` to every reference
   (any registered descriptor; SeqSLAM's own is ``sad``, mean absolute difference).
2. *Local contrast enhancement* along the reference axis: ``Z[i, j] = (D[i, j] − μ) / σ`` with
   μ and the population σ over references ``i − h .. i + h`` (``h = enhance_window // 2``, both
   ends included, so 11 rows for the default 10 — OpenSeqSLAM's convention), the window clipped
   at the ends of the reference set (fewer rows there). σ is floored at
   ``sigma_floor · std(D[:, j])`` (default 1: the window removes a local offset but never
   stretches the contrast beyond the column's own). Without the floor a window of near-equal
   distances — inside the matching basin, where neighbouring references look alike, in a flat
   stretch, at a stop — turns noise into strong scores; measured on GardensPoint and Corridor,
   causal SeqSLAM then fell below single NN on 2 of 4 pairings, with it it beats NN on all 4.
   ``sigma_floor = 0`` is OpenSeqSLAM (only a flat window, σ = 0, is guarded: Z = 0).
3. *Sequence search*: a line through the last ``L ≤ ds`` columns is a reference row ``i`` (where
   the line crosses the *anchor* column) and a velocity ``v`` (reference rows per query frame);
   at column ``c`` it visits row ``i + round(k_c · v)``, ``k_c`` = the column's query offset from
   the anchor, ``round`` = half away from zero (so the line is symmetric about the anchor). The
   velocities are ``linspace(v_min, v_max, n_velocities)`` (defaults 0.8, 0.9, ..., 1.2 —
   OpenSeqSLAM's ``vmin:vskip:vmax``); velocities that give the same rows are scored once. A
   line's score is the mean of ``Z`` along it; cells whose row falls outside the reference set
   count as 0 (the enhanced mean: no evidence either way). The best line score of each anchor
   row over the velocities ranks the references; the answer is the lowest.

   ``window = "causal"`` (default): the anchor is the newest column, ``k = −(L−1) .. 0``; the
   answer for query ``j`` is available at step ``j``. During the first ``ds − 1`` steps the line
   is shorter (``L = j + 1``, state ``"warmup"``).
   ``window = "centred"``: the anchor is ``lookahead = ds // 2`` columns before the newest
   (``k = −(ds − 1 − lookahead) .. lookahead``, i.e. for even ``ds`` one frame more ahead than
   behind); :meth:`step` returns the answer for query ``j − lookahead`` (``"pending"``
   placeholders for the first ``lookahead`` steps) and :meth:`flush` the last ``lookahead``
   answers, computed with the lines cut at the end of the stream (state ``"flushed"``).
4. *Uniqueness*: with line scores shifted to be non-negative (``s = mean Z + sqrt(2h)``; a
   z-score over ``2h + 1`` values never falls below ``−sqrt(2h)``, which is what OpenSeqSLAM's
   "minimum of DD = 0" shift reaches in practice), ``ratio = s_best / s_second`` where
   ``s_second`` is the best score outside ``|row − best| ≤ unique_window // 2``
   (OpenSeqSLAM's ``Rwindow``). Score = ``1 − ratio`` (higher = more confident). With
   ``threshold`` set (OpenSeqSLAM: 0.9), ``ratio > threshold`` → state ``"rejected"``,
   ``ref_index = −1``.

Cost per step: the distance column O(n_ref · dim), the enhancement O(n_ref) (prefix sums), the
line scores O(n_ref · L · n_v) slice additions over a ring buffer of the last ``ds`` enhanced
columns (``n_v`` distinct velocities), top-k O(n_ref). Memory O(ds · n_ref).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tubeloc.config import require_at_least
from tubeloc.describe.base import DescriptorBase
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase, top_k
from tubeloc.match.scores import uniqueness
from tubeloc.match.sequence import enhance_column, line_offsets, round_half_away
from tubeloc.route.routemap import DescriptorSet
from tubeloc.route.rows import as_rows, distances

#: ``--set`` overrides (namespace → settings) that reproduce the public C++ SeqSLAM peer of
#: issue 11 (run with its own code and defaults): 64 x 32 thumbnails (linear resize), CLAHE with
#: clip 20 and OpenCV's default 8 x 8 tiles applied to the thumbnail, no patch normalization,
#: enhancement window 10, centred 30-frame sequences, 15 velocities in [0.9, 1.6], no sigma floor,
#: and the port's boundary conventions (``port``). Within 0.02 of the peer's precision at
#: full recall on the three GardensPoint pairings at tolerance 2 (0.490 / 0.375 / 0.095;
#: ``benchmarks/seqslam_reference_check.py``, tests/match/test_seqslam.py).
REFERENCE_RUN: dict[str, dict[str, object]] = {
    "sad": {"clahe": True, "clahe_clip": 20.0, "clahe_tiles": (8, 8), "clahe_stage": "small",
            "interpolation": "linear", "patch_norm": "none"},
    "seqslam": {"window": "centred", "ds": 30, "n_velocities": 15, "v_min": 0.9, "v_max": 1.6,
                "sigma_floor": 0.0, "port": True},
}  # fmt: skip

#: The earlier reading of the same peer (one CLAHE tile on the full frame, our boundary
#: conventions), kept as a named setting: it scores far higher than the peer itself by day
#: (0.865 against 0.490 on GardensPoint day_left -> day_right) and lower by night.
REFERENCE_RUN_ONE_TILE: dict[str, dict[str, object]] = {
    "sad": {"clahe": True, "clahe_clip": 20.0, "clahe_tiles": (1, 1), "clahe_stage": "full",
            "patch_norm": "none"},
    "seqslam": {"window": "centred", "ds": 30, "n_velocities": 15, "v_min": 0.9, "v_max": 1.6,
                "sigma_floor": 0.0},
}  # fmt: skip


@dataclass(frozen=True)
class SeqSLAMConfig:
    """Settings of the ``seqslam`` matcher (defaults: OpenSeqSLAM unless noted).

    ``port = True`` reproduces the conventions of public C++ SeqSLAM ports (the peer run of
    issue 11): an even enhancement window (rows ``i - w/2 .. i + w/2 - 1``), centred windows one
    frame longer behind than ahead, velocities snapped to whole-row line starts
    (``v = k / (ds // 2)``), and only full windows and lines that stay inside the reference set
    scored (every other cell scores 0, so a query near either end of the stream answers the
    first reference row). Off: our conventions (module docstring), which score partial windows
    and lines.
    """

    # Descriptor it runs on; SeqSLAM's own patch-normalized thumbnail.
    descriptor: str = "sad"
    # Sequence length in query frames (OpenSeqSLAM ds = 10).
    ds: int = 10
    # Lowest velocity, reference frames per query frame (OpenSeqSLAM 0.8).
    v_min: float = 0.8
    # Highest velocity, reference frames per query frame (OpenSeqSLAM 1.2).
    v_max: float = 1.2
    # Velocities tried, linspace(v_min, v_max, n) (OpenSeqSLAM's vskip 0.1 gives 5).
    n_velocities: int = 5
    # "causal" (ours: answer now, online) or "centred" (OpenSeqSLAM, offline); module docstring.
    window: Literal["causal", "centred"] = "causal"
    # R_window: references in the contrast-enhancement window, i - w//2 .. i + w//2 (10).
    enhance_window: int = 10
    # Floor of the local sigma, share of the column's std; ours (0 = OpenSeqSLAM), results §8.6.
    sigma_floor: float = 1.0
    # R_recent: rows around the best excluded from the second-best search (OpenSeqSLAM 10).
    unique_window: int = 10
    # Reject when s_best / s_second > threshold (OpenSeqSLAM 0.9); None = report everything.
    threshold: float | None = None
    # Candidates returned for Recall@K.
    top_k: int = 10
    # The C++ ports' conventions (issue 11's peer; class docstring); off = ours, results §8.6.
    port: bool = False

    def __post_init__(self) -> None:
        require_at_least(
            self, ds=1, n_velocities=1, enhance_window=2, sigma_floor=0, unique_window=0, top_k=1
        )
        if not 0 < self.v_min <= self.v_max:
            raise ValueError(f"need 0 < v_min <= v_max, got {self.v_min}, {self.v_max}")
        if self.threshold is not None and not 0 < self.threshold <= 1:
            raise ValueError(f"threshold must be in (0, 1], got {self.threshold}")

    @property
    def velocities(self) -> np.ndarray:
        """``(n_velocities,) float64`` velocity grid (``port``: each snapped to the nearest
        velocity whose line starts on a whole row, duplicates removed)."""
        grid = np.linspace(self.v_min, self.v_max, self.n_velocities)
        half = self.ds // 2
        if not self.port or half == 0:
            return grid
        first = -half  # the oldest column's offset from the anchor
        lo, hi = round_half_away(np.array([first * self.v_min, first * self.v_max]))
        starts = np.arange(lo, hi - 1, -1)
        snapped = -starts / half
        return np.unique(snapped[np.abs(snapped[None, :] - grid[:, None]).argmin(axis=1)])


@MATCHERS.register("seqslam", config=SeqSLAMConfig)
class SeqSLAMMatcher(MatcherBase):
    """SeqSLAM: enhanced difference matrix + straight-line sequence search (streaming)."""

    def __init__(
        self, config: SeqSLAMConfig | None = None, descriptor: DescriptorBase | None = None
    ) -> None:
        super().__init__(config or SeqSLAMConfig(), descriptor)
        cfg = self.config
        if cfg.window == "causal":
            self.lookahead = 0
        else:  # centred: ours one frame more ahead than behind for even ds, the ports behind
            self.lookahead = cfg.ds - 1 - cfg.ds // 2 if cfg.port else cfg.ds // 2
        self._past = cfg.ds - 1 - self.lookahead  # columns before the anchor in a full window
        self._half = cfg.enhance_window // 2
        even = cfg.port and cfg.enhance_window % 2 == 0
        self._above = self._half - 1 if even else self._half  # window rows above i
        self._shift = math.sqrt(2 * self._half)  # makes every line score >= 0
        # The widest row offset any line can take, for the neutral padding of the buffer.
        self._pad = math.ceil(cfg.v_max * (cfg.ds - 1)) + 1
        self._offsets: dict[tuple[int, int], np.ndarray] = {}
        self._flushed = False

    # ---- streaming ----------------------------------------------------------------------
    def _prepare(self, references: DescriptorSet) -> None:
        n_ref = len(references)
        self._data = as_rows(references.data)  # a large map's rows stay on disk
        # Ring buffer of enhanced columns, padded on both sides with the neutral value 0.
        self._enhanced = np.zeros((self.config.ds, n_ref + 2 * self._pad), np.float32)
        self._raw = np.zeros((self.config.ds, n_ref), np.float32)
        self._flushed = False
        self._companions: list[tuple[Any, np.ndarray]] = []
        self._fuse = "min"

    def reset_experiences(self, route_map: Any, fuse: str = "mix") -> None:
        """:meth:`reset` on ``route_map``, with its later experiences fused into the difference
        matrix (``experiences.combine = "fuse"``, :func:`tubeloc.match.experiences.bind`): per
        query every experience's difference column becomes robust z-scores (its own median and
        MAD: a night experience's distances are not a day one's), is carried to the map's rows
        of the same places, the z-scores of a place are fused
        (:func:`tubeloc.match.experiences.fuse_z`; ``mix`` with temperature 1), and the fused
        column is enhanced along the map's rows and searched as usual. (Enhancing each
        experience along its own rows first was worse: an experience with a stop has many
        rows of one place, and the enhancement flattens them.) The answer's distance is the
        map's own.

        Raises:
            ConfigError: ``fuse`` is unknown, or an experience's descriptors differ.
        """
        from tubeloc.errors import ConfigError
        from tubeloc.match.experiences import experience_rows

        if fuse not in ("mix", "min", "mean"):
            raise ConfigError(f"experiences.fuse {fuse!r}: expected mix, min or mean")
        self.reset(route_map)
        frames = np.asarray(self.references.frame_index, np.int64)
        self._companions = [
            experience_rows(frames, exp, self.descriptor.key, self.name)
            for exp in route_map.experiences
        ]
        self._fuse = fuse

    def _match(self, query: np.ndarray, query_index: int, frame: Any = None) -> Match:
        refs = self.references  # raises before reset()
        if self._flushed:
            raise RuntimeError(f"{self.name}: flush() ended the stream; call reset() first")
        cfg = self.config
        n_ref = len(refs)
        slot = query_index % cfg.ds
        column = distances(self.descriptor, query, self._data)
        self._raw[slot] = column
        if self._companions:
            from tubeloc.match.experiences import fuse_z
            from tubeloc.match.fmpr.belief import robust_scale

            z = np.full((1 + len(self._companions), n_ref), np.nan)
            med, spread = robust_scale(column)
            z[0] = (column - med) / spread
            for e, (data, rows) in enumerate(self._companions, start=1):
                theirs = distances(self.descriptor, query, data)
                med, spread = robust_scale(theirs)
                have = rows >= 0
                z[e, have] = (theirs[rows[have]] - med) / spread
            fused = fuse_z(z, self._fuse, 1.0).astype(np.float32)
            enhanced = enhance_column(fused, self._half, cfg.sigma_floor, self._above)
        else:
            enhanced = enhance_column(column, self._half, cfg.sigma_floor, self._above)
        self._enhanced[slot, self._pad : self._pad + n_ref] = enhanced
        answered = query_index - self.lookahead
        if answered < 0:
            return Match(-1, math.nan, "pending", query_index=-1)
        return self._answer(answered, query_index + 1)

    def flush(self) -> list[Match]:
        """Answers still owed at the end of a centred stream (lines cut at the last query)."""
        if self._refs is None or self._flushed:
            return []
        self._flushed = True
        n_seen = self._query_count
        return [
            self._answer(q, n_seen, state="flushed")
            for q in range(max(0, n_seen - self.lookahead), n_seen)
        ]

    # ---- scoring ------------------------------------------------------------------------
    def line_scores(self, answered: int, n_seen: int) -> np.ndarray:
        """``(n_ref,) float32`` best mean enhanced difference of the lines anchored at each row.

        Args:
            answered: query index of the anchor column.
            n_seen: queries seen so far (the window ends at query ``n_seen − 1``).
        """
        cfg = self.config
        first = max(0, answered - self._past, n_seen - cfg.ds)
        n_cols = n_seen - first
        anchor = answered - first
        key = (n_cols, anchor)
        offsets = self._offsets.get(key)
        if offsets is None:
            offsets = self._offsets[key] = line_offsets(n_cols, anchor, cfg.velocities)
        n_ref = self._raw.shape[1]
        if cfg.port and n_cols < cfg.ds:
            return np.zeros(n_ref, np.float32)  # the ports score full windows only
        slots = [(first + c) % cfg.ds for c in range(n_cols)]
        best = np.full(n_ref, np.inf, np.float32)
        acc = np.empty(n_ref, np.float32)
        for line in offsets:
            acc.fill(0.0)
            for slot, off in zip(slots, line, strict=True):
                start = self._pad + int(off)
                acc += self._enhanced[slot, start : start + n_ref]
            np.minimum(best, acc, out=best)
        best /= np.float32(n_cols)
        if cfg.port:  # only rows whose fastest line stays inside the reference set
            widest = offsets[int(np.argmax(np.ptp(offsets, axis=1)))]
            lo, hi = int(-widest.min()), n_ref - int(widest.max())
            best[: max(lo, 0)] = 0.0
            best[max(hi, 0) :] = 0.0
        return best

    def _answer(self, answered: int, n_seen: int, state: str | None = None) -> Match:
        cfg = self.config
        scores = self.line_scores(answered, n_seen) + np.float32(self._shift)
        cand = top_k(scores, cfg.top_k)
        best = int(cand[0])
        confidence = uniqueness(scores, best, cfg.unique_window)
        frames = self.references.frame_index
        n_cols = n_seen - max(0, answered - self._past, n_seen - cfg.ds)
        if state is None:
            state = "matched" if n_cols == cfg.ds else "warmup"
        distance = float(self._raw[answered % cfg.ds, best])
        if cfg.threshold is not None and 1.0 - confidence > cfg.threshold:
            return Match(-1, math.nan, "rejected", answered, frames[cand], distance)
        return Match(int(frames[best]), confidence, state, answered, frames[cand], distance)


@dataclass(frozen=True)
class SeqSLAMPeerConfig(SeqSLAMConfig):
    """``seqslam_peer``: SeqSLAM with the settings and conventions of public C++ ports.

    The defaults are :data:`REFERENCE_RUN` (descriptor ``sad_peer``); centred windows, so each
    answer comes ``lookahead`` frames late (offline; not an online method).
    """

    descriptor: str = "sad_peer"
    ds: int = 30
    n_velocities: int = 15
    v_min: float = 0.9
    v_max: float = 1.6
    window: Literal["causal", "centred"] = "centred"
    sigma_floor: float = 0.0
    port: bool = True


@MATCHERS.register("seqslam_peer", config=SeqSLAMPeerConfig)
class SeqSLAMPeerMatcher(SeqSLAMMatcher):
    """SeqSLAM as public C++ ports run it (issue 11's peer; centred 30-frame sequences)."""

    def __init__(
        self, config: SeqSLAMPeerConfig | None = None, descriptor: DescriptorBase | None = None
    ) -> None:
        super().__init__(config or SeqSLAMPeerConfig(), descriptor)
