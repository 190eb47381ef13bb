"""The sequence belief: FMPR's tube as a Bayes filter over (velocity, reference row).

The source's tube (``fmpr.md`` §8.2–§8.4) keeps the last ``N`` answers, fits a line and
searches ``±ζ`` rows around its prediction: one frame's APD decides, the line only says where to
look. That throws the sequence evidence away — every frame starts from scratch — and it is why a
tube is a few frames off and loses against sequence matchers at constant pace and across
seasons (issue 11). :class:`SequenceBelief` keeps the tube's two ideas (the vehicle moves along
the route at a speed that changes slowly; search only near the track) but carries the *whole*
evidence forward as a probability distribution:

* the state is ``(v, x)``: the speed ``v`` in reference rows per matched query frame (a grid of
  ``velocities``) and the reference row ``x``, kept on a *band* of ``2 · band + 1`` rows that
  follows the mass (so a frame costs O(band), not O(n_ref));
* *predict* (per matched frame — held frames, the motion types of §8.1, do not advance it):
  the speed drifts (a Gaussian of ``drift`` rows per frame per frame, plus a small ``mixing``
  share of any speed, so a sudden change is caught), then every row moves by its speed
  (fractional speeds split between the two rows they fall between);
* *update*: the APD ``d`` of the query to every band row becomes ``z = (d − median) / scale``
  over the band (median and MAD, so a night query, whose APDs all lie higher, is judged by how
  much a row stands out, not by its absolute level) and multiplies the belief by
  ``exp(−beta · z)``. ``beta`` < 1 tempers the evidence: consecutive frames are not independent
  (the same wrong place attracts several frames in a row), so trusting each fully makes the
  filter over-confident.

The answer is the row with the most mass (the MAP of the position marginal); its confidence is
the mass within a few rows of it (:meth:`mass_near`), a probability the filter computes itself
(no ground truth). The belief is re-seeded where FMPR's other parts know better: the known start,
a recognized key frame, or the sequence search of a lost track.

This is the forward pass of a hidden Markov model over route positions (the standard tool of
sequence-based place recognition, e.g. Hansen & Browning, ICRA 2014) with a speed state; the
band and the re-seeding are what keep it FMPR: flat cost in the map size, key frames, motion
types and the lost-track search unchanged.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SequenceBelief", "lookalike_evidence", "null_evidence", "robust_scale", "robust_z"]


def _median_sorted(values: np.ndarray) -> float:
    n = values.shape[0]
    half = n // 2
    return float(values[half]) if n % 2 else 0.5 * float(values[half - 1] + values[half])


def robust_scale(distances: np.ndarray) -> tuple[float, float]:
    """``(median, 1.4826 · MAD)`` of some distances (the spread falls back to the standard
    deviation, then to 1, when the MAD is 0). Sort-based: a few µs for the ~100 values of a
    band, where ``np.median`` costs more in call overhead than in work."""
    d = np.sort(np.asarray(distances, np.float64))
    med = _median_sorted(d)
    dev = d - med
    np.abs(dev, out=dev)
    dev.sort()
    mad = 1.4826 * _median_sorted(dev)
    if not mad > 1e-9:
        mad = float(d.std())
    if not mad > 1e-9:
        mad = 1.0
    return med, mad


def null_evidence(distances: np.ndarray, scale: tuple[float, float], beta: float) -> float:
    """``log mean exp(−beta · z)`` over ``distances`` (a random sample of map rows): what a
    belief spread over unrelated places would predict for this frame."""
    ll = np.subtract(distances, scale[0], dtype=np.float64)  # z, then −beta · z in place
    np.divide(ll, scale[1], out=ll)
    np.multiply(ll, -beta, out=ll)
    top = float(ll.max())
    np.subtract(ll, top, out=ll)
    np.exp(ll, out=ll)
    return math.log(float(ll.sum()) / ll.size) + top  # the mean, as np.mean computes it


def lookalike_evidence(
    distances: np.ndarray, scale: tuple[float, float], beta: float, n: int
) -> float:
    """:func:`null_evidence` over only the ``n`` best-matching of ``distances`` (the sample
    rows): what a belief on the best *look-alike* among them would predict. A query beyond
    the map is followed by a belief that settles on look-alikes, which the plain mean ranks
    above chance (results §9.12). The ``n`` smallest distances in ascending order, summed in
    Python: a few µs, the same bits whichever kernels run."""
    d = distances if n >= distances.size else np.partition(distances, n - 1)[:n]
    values = sorted(d.tolist())
    med, coef = float(scale[0]), -float(beta) / float(scale[1])
    top = coef * (values[0] - med)  # the largest exponent: the smallest distance
    total = 0.0
    for v in values:
        total += math.exp(coef * (v - med) - top)
    return math.log(total / len(values)) + top


def _off_route(p: float, ratio: float, enter: float, leave: float) -> float:
    """One frame of a two-state (on / off the route) filter: the off state is entered with
    ``enter`` and left with ``leave`` per frame; ``ratio`` = log likelihood of the frame on
    the route minus off it."""
    prior = p * (1.0 - leave) + (1.0 - p) * enter
    if prior <= 0.0 or prior >= 1.0 or not math.isfinite(ratio):
        return min(max(prior, 0.0), 1.0) if math.isfinite(ratio) else 1.0
    logit = math.log(prior / (1.0 - prior)) - ratio
    return 1.0 / (1.0 + math.exp(-max(min(logit, 50.0), -50.0)))


def robust_z(distances: np.ndarray) -> np.ndarray:
    """``(d − median) / (1.4826 · MAD)`` of one query's distances to the band rows
    (:func:`robust_scale`).

    Args:
        distances: ``(m,) float`` APDs (or any distances, lower = more similar).

    Returns:
        ``(m,) float64`` z-scores (negative = closer than the band's typical row).
    """
    med, spread = robust_scale(distances)
    return (np.asarray(distances, np.float64) - med) / spread


class SequenceBelief:
    """A Bayes filter over ``(speed, reference row)`` on a band of rows (module docstring).

    Args:
        n_ref: reference rows of the map.
        velocities: ``(n_v,)`` speed grid, rows per matched query frame, ascending, >= 0.
        band: rows kept either side of the centre (the band has ``2 · band + 1`` rows, fewer on
            a short map).
        drift: standard deviation of the speed change per matched frame (rows per frame).
        mixing: share of the speed mass spread evenly over the grid per frame (sudden changes).
        beta: observation temperature (weight of one frame's evidence).
    """

    def __init__(
        self,
        n_ref: int,
        velocities: np.ndarray,
        band: int,
        drift: float,
        mixing: float,
        beta: float,
        tail_weight: float = 0.0,
        tail_drift: float = 0.3,
        off_enter: float = 0.0,
        off_leave: float = 0.1,
        reversion: float = 0.0,
        typical_weight: float = 0.02,
        typical_prior: float = 0.0,
        end: str = "off",
        reversion_ramp: int = 0,
        cruise_drift: float = 0.0,
        cruise_switch: float = 0.05,
        exit_leave: float | None = None,
        doubt: str = "off",
    ) -> None:
        if n_ref < 1:
            raise ValueError("the map has no reference rows")
        v = np.asarray(velocities, np.float64)
        if v.ndim != 1 or v.size < 1 or (v < 0).any() or np.any(np.diff(v) <= 0):
            raise ValueError("velocities must be a non-empty ascending grid of speeds >= 0")
        if exit_leave is not None and not 0.0 <= exit_leave <= 1.0:
            raise ValueError(f"exit_leave must be in [0, 1], got {exit_leave}")
        if doubt not in ("off", "always", "lost"):
            raise ValueError(f"doubt must be 'off', 'always' or 'lost', got {doubt!r}")
        if not 0.0 <= cruise_switch <= 1.0:
            raise ValueError(f"cruise_switch must be in [0, 1], got {cruise_switch}")
        self.n_ref = int(n_ref)
        self.speeds = v  # the speed grid
        # a second, "cruise" mode (cruise_drift > 0): the state's first axis holds the grid
        # twice, maneuvering speeds first, then cruising ones (see _transition)
        self._cruise_drift, self._cruise_switch = float(cruise_drift), float(cruise_switch)
        self.modes = 2 if self._cruise_drift > 0 else 1
        v = np.tile(v, self.modes)
        self.velocities = v  # the speed of every row of the state (mode-major)
        self.width = min(2 * int(band) + 1, self.n_ref)
        self.beta = float(beta)
        self._drift, self._mixing = max(drift, 1e-6), float(mixing)
        self._tail_weight, self._tail_drift = float(tail_weight), max(tail_drift, 1e-6)
        self.reversion_full = float(reversion)
        self.reversion_ramp = int(reversion_ramp)
        self.reversion = 0.0 if self.reversion_ramp > 0 else self.reversion_full
        self.typical_weight = float(typical_weight)
        self.typical_prior = float(typical_prior)
        if end not in ("off", "wall"):
            raise ValueError(f"end must be 'off' or 'wall', got {end!r}")
        self.end = end
        self.typical = 1.0  # the journey's typical speed (reversion target), see observe_speed
        self._typical_n = 0  # matched frames averaged into it
        self._trans_t = self._transition(self.typical)
        # the shift of every speed row: new row r takes (1 - frac) of old row r - floor(v) and
        # frac of old row r - floor(v) - 1 (band coordinates: _base = column - floor(v))
        floor = np.floor(v).astype(np.int64)
        self._frac = (v - floor)[:, None]
        self._keep = 1.0 - self._frac  # the share staying on the lower row (the same floats)
        self._floor = floor
        self._pad = 2 * self.width + int(floor.max()) + 2
        self._padded = np.zeros((v.size, self.width + 2 * self._pad))
        rows = np.arange(v.size)[:, None] * (self.width + 2 * self._pad)
        self._gather = rows + self._pad + np.arange(self.width)[None, :] - floor[:, None]
        # per band shift: the gather indices of both rows (a band moves by a few rows)
        self._gather_at: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._columns = np.arange(self.width, dtype=np.float64)  # expected_row's weights
        self._upper = np.empty((v.size, self.width))  # predict's work array
        self._work = np.empty((v.size, self.width))  # predictive's
        self.off_enter = float(off_enter)
        self.off_leave = float(off_leave)
        self.p_off = 0.0  # probability that the vehicle is off the mapped route (or lost)
        # with exit_leave: the probability that it drove past the map's last row, a state of its
        # own that it leaves with exit_leave per frame (None: that mass joins p_off)
        self.exit_leave = exit_leave
        self.p_exit = 0.0
        # with doubt: the confidence's own off-route probability, whose chance level is a
        # look-alike (observe_lookalike); tracking keeps p_off. The confidence reads it
        # while ``doubting``: always, or ("lost") from the frame the track is judged lost
        # (the matcher sets it) to the next seed
        self.doubt = doubt != "off"
        self._doubt_always = doubt == "always"
        self.doubting = self._doubt_always
        self.p_look = 0.0
        self.lo = 0
        self.belief = np.zeros((v.size, self.width))

    def _transition(self, typical: float) -> np.ndarray:
        """``(n_v, n_v)`` transposed speed transition: each speed moves ``reversion`` of the
        way to ``typical``, then a Gaussian of ``drift`` (plus the tail and the mixing).

        With a cruise mode the state holds (mode, speed): a frame first switches mode with
        ``cruise_switch``, then moves its speed by the new mode's law — maneuvering as above,
        cruising by a Gaussian of ``cruise_drift`` (no tail, no mixing). A constant pace is then
        a hypothesis of its own that keeps its mass through a stretch of look-alike frames,
        instead of one that the maneuvering drift spreads a little every frame (an interacting
        multiple-model filter on the grid)."""
        self._trans_for = typical
        v = self.speeds
        target = v + self.reversion * (typical - v)
        diff = target[:, None] - v[None, :]

        def gauss(sd: float) -> np.ndarray:  # exp(−0.5 (diff / sd)²), rows normalized
            g = np.divide(diff, sd)
            np.square(g, out=g)
            np.multiply(g, -0.5, out=g)
            np.exp(g, out=g)
            norm = g.sum(axis=1, keepdims=True)
            np.maximum(norm, 1e-300, out=norm)
            return np.divide(g, norm, out=g)

        trans = gauss(self._drift)
        if self._tail_weight > 0:
            trans = (1.0 - self._tail_weight) * trans + self._tail_weight * gauss(self._tail_drift)
        trans = (1.0 - self._mixing) * trans + self._mixing / v.size
        if self.modes == 1:
            return trans.T.copy()
        cruise = gauss(self._cruise_drift)
        s = self._cruise_switch
        full = np.block([[(1.0 - s) * trans, s * cruise], [s * trans, (1.0 - s) * cruise]])
        return full.T.copy()

    def observe_moving(self, floor: float, factor: float) -> None:
        """A matched frame is a moving frame (the motion types hold stops): speeds below
        ``floor`` times the journey's typical speed are ``factor`` as likely. Without it a
        belief can 'stop' on places that look alike (a stretch of weak evidence, the map's
        end) while the vehicle drives on."""
        if floor <= 0 or factor >= 1:
            return
        limit = floor * self.typical
        if self.modes == 1 and limit == limit:  # an ascending grid: slow = its first rows
            n_slow = int(np.searchsorted(self.velocities, limit, side="left"))
            slow: slice | np.ndarray = slice(0, n_slow)
            some = n_slow > 0
        else:
            slow = self.velocities < limit
            some = bool(slow.any())
        if some:
            self.belief[slow] *= factor
            total = self.belief.sum()
            if total > 0:
                self.belief /= total

    def observe_speed(self) -> None:
        """Move the typical speed (the reversion target) towards the belief's mean speed: the
        mean over the journey's matched frames, the starting value weighing ``typical_prior``
        frames, then (once that weight falls below it) an exponential average with weight
        ``typical_weight`` per frame."""
        if self.reversion_full <= 0:
            return
        v = self.velocity()
        if math.isfinite(v) and self.p_off + self.p_exit < 0.5:  # off-route: says nothing
            self._typical_n += 1
            if self.reversion_ramp > 0:  # learn the journey's speed first, then hold it
                ramp = min(1.0, self._typical_n / self.reversion_ramp)
                if abs(ramp * self.reversion_full - self.reversion) > 1e-9:
                    self.reversion = ramp * self.reversion_full
                    self._trans_for = math.nan  # rebuild below
            weight = max(1.0 / (self.typical_prior + self._typical_n), self.typical_weight)
            self.typical += weight * (v - self.typical)
            stale = not abs(self.typical - self._trans_for) <= 0.005  # NaN: a forced rebuild
            if stale:  # rebuild only when the target moved
                self._trans_t = self._transition(self.typical)

    # ---- the band ----------------------------------------------------------------------------
    @property
    def hi(self) -> int:
        """Last row of the band (inclusive)."""
        return self.lo + self.width - 1

    def rows(self) -> np.ndarray:
        """``(width,) int64`` the band's reference rows."""
        return np.arange(self.lo, self.lo + self.width)

    def _place(self, centre: float) -> int:
        half = self.width // 2
        return int(min(max(math.floor(centre + 0.5) - half, 0), self.n_ref - self.width))

    # ---- seeding -----------------------------------------------------------------------------
    def seed(self, row: float, velocity: float, velocity_sd: float, row_sd: float = 1.0) -> None:
        """Start from ``row ± row_sd`` at speed ``velocity ± velocity_sd`` (Gaussians)."""
        self.lo = self._place(row)
        x = self.rows().astype(np.float64)
        px = np.exp(-0.5 * ((x - row) / max(row_sd, 1e-3)) ** 2)
        pv = np.exp(-0.5 * ((self.velocities - velocity) / max(velocity_sd, 1e-3)) ** 2)
        if self.modes > 1:  # a seed starts maneuvering: its pace has yet to be learnt
            pv[self.speeds.size :] *= self._cruise_switch
        if not px.sum() > 0:
            px[np.argmin(np.abs(x - row))] = 1.0
        if not pv.sum() > 0:
            pv[np.argmin(np.abs(self.velocities - velocity))] = 1.0
        self.belief = pv[:, None] * px[None, :]
        self.belief /= self.belief.sum()
        self.p_off = 0.0
        self.p_exit = 0.0
        self.p_look = 0.0
        self.doubting = self._doubt_always

    def reseed_row(self, row: float, row_sd: float = 1.0) -> None:
        """Move the position to ``row ± row_sd``, keeping the speed distribution."""
        pv = self.belief.sum(axis=1)
        mean = float(pv @ self.velocities) if pv.sum() > 0 else 1.0
        sd = math.sqrt(max(float(pv @ (self.velocities - mean) ** 2), 0.0)) if pv.sum() > 0 else 1
        self.lo = self._place(row)
        self.p_off = 0.0
        self.p_exit = 0.0
        self.p_look = 0.0
        self.doubting = self._doubt_always
        x = self.rows().astype(np.float64)
        px = np.exp(-0.5 * ((x - row) / max(row_sd, 1e-3)) ** 2)
        if pv.sum() > 0:
            self.belief = pv[:, None] * px[None, :]
        else:
            self.seed(row, mean, sd, row_sd)
            return
        self.belief /= self.belief.sum()

    def fuse_row(self, row: float, row_sd: float, seed_sd: float) -> bool:
        """A recognition says the vehicle is at ``row ± row_sd``: multiply the belief's
        positions by that Gaussian (the belief's own shape and its speed-position pairing
        survive where the two agree: a key frame that is a few rows off only narrows the
        belief). Where the belief holds (almost) no mass near ``row`` — it is lost, or the band
        is elsewhere — the product carries no information and the belief is re-seeded there
        (:meth:`reseed_row` with ``seed_sd``). Returns whether it was re-seeded."""
        x = self.rows().astype(np.float64)
        px = np.exp(-0.5 * ((x - row) / max(row_sd, 1e-3)) ** 2)
        post = self.belief * px[None, :]
        total = float(post.sum())
        prior = float(self.belief.sum())
        # the product is informative when the belief puts a share of its mass near the row
        if prior > 0 and total > 1e-6 * prior and math.isfinite(total):
            self.belief = post / total
            self.p_off = 0.0
            self.p_exit = 0.0
            self.p_look = 0.0
            self.doubting = self._doubt_always
            return False
        self.reseed_row(row, seed_sd)
        return True

    # ---- one frame ---------------------------------------------------------------------------
    def predict(self) -> None:
        """Speed drift, then every row moves by its speed; the band moves with the mass (it is
        centred on the predicted mean row, so what crosses its old edges is kept)."""
        mixed = self._trans_t @ self.belief
        pv = mixed.sum(axis=1)
        total = pv.sum()
        if not total > 0:
            return
        advance = float(pv @ self.velocities) / total
        new_lo = self._place(self.expected_row() + advance)
        shift = new_lo - self.lo
        width = self.width
        if abs(shift) >= 2 * width:  # a jump beyond the band: nothing of it is kept
            self.belief = np.zeros_like(mixed)
            self.lo = new_lo
            return
        # gather from a zero-padded copy (pad 2 * width + the largest step on both sides)
        pad = self._pad
        padded = self._padded
        padded[:, pad : pad + width] = mixed
        flat = padded.ravel()
        at = self._gather_at.get(shift)
        if at is None:
            at = (self._gather + shift, self._gather + (shift - 1))
            if abs(shift) <= 8:  # the usual steps; a re-seeded band's jump is not kept
                self._gather_at[shift] = at
        # (1 - frac) * g0 + frac * g1, the same operations without temporaries (moved is a
        # new array: it becomes the belief; upper is a private work array)
        moved = np.take(flat, at[0])
        upper = np.take(flat, at[1], out=self._upper)
        np.multiply(self._keep, moved, out=moved)
        np.multiply(self._frac, upper, out=upper)
        np.add(moved, upper, out=moved)
        if new_lo + self.width >= self.n_ref:
            # what moves past the route's last row has left the map: it becomes off-route
            # mass ("wall": it stays on the last row instead, the source's clipping)
            last = self.n_ref - 1
            dest = self.lo + np.arange(self.width)[None, :] + self._floor[:, None]
            over = (1.0 - self._frac) * (dest > last) + self._frac * (dest + 1 > last)
            beyond = (mixed * over).sum(axis=1)
            if self.end == "wall":
                moved[:, last - new_lo] += beyond
            else:
                self._past_end(float(beyond.sum()) / total)
        self.belief = moved
        self.lo = new_lo
        total = self.belief.sum()
        if total > 0:
            self.belief /= total

    def _past_end(self, share: float) -> None:
        """A ``share`` of the on-route mass moved past the map's last row (``end = "off"``):
        it becomes off-route (and, with ``doubt``, the confidence's off-route share too), or,
        with ``exit_leave``, the past-the-end state."""
        share = min(max(share, 0.0), 1.0)
        if self.exit_leave is None:
            self.p_off = self.p_off + (1.0 - self.p_off) * share
            if self.doubt:
                self.p_look = self.p_look + (1.0 - self.p_look) * share
        else:  # the on-route share that crossed the end has driven past it
            self.p_exit += (1.0 - self.p_off - self.p_exit) * share

    def predictive(self, distances: np.ndarray, scale: tuple[float, float]) -> float:
        """``log Σ prior · exp(−beta · z)``: how well the (predicted) belief explains a frame,
        its APDs to the band rows as z-scores against ``scale`` (no state changes). Minus
        :func:`null_evidence` of the same frame and scale, > 0 = better than chance."""
        ll = np.subtract(distances, scale[0], dtype=np.float64)  # z, −beta · z in place
        np.divide(ll, scale[1], out=ll)
        np.multiply(ll, -self.beta, out=ll)
        top = float(ll.max())
        np.subtract(ll, top, out=ll)
        np.exp(ll, out=ll)
        work = self._work if self._work.shape == self.belief.shape else None
        total = float(np.multiply(self.belief, ll[None, :], out=work).sum())
        return math.log(total) + top if total > 0 else -math.inf

    def update(
        self,
        distances: np.ndarray,
        scale: tuple[float, float] | None = None,
        weight: float = 1.0,
        offset: np.ndarray | None = None,
    ) -> None:
        """Multiply by the likelihood of the query's ``(width,)`` distances to the band rows.

        Args:
            distances: APDs of the query to the band rows.
            scale: ``(median, spread)`` the z-scores are taken against (e.g. of the query's
                distances to a fixed sample of map rows); ``None``: the band's own median and
                MAD (:func:`robust_z`).
            weight: factor on ``beta`` (a held frame's evidence counts less: it repeats the
                frame before).
            offset: ``(width,)`` subtracted from the z-scores (the look-alike correction of
                the band rows, ``FmprMatcher._hub_offset``); ``None``: none.
        """
        d = np.asarray(distances, np.float64)
        if d.shape != (self.width,):
            raise ValueError(f"expected {self.width} distances (the band), got {d.shape}")
        z = robust_z(d) if scale is None else (d - scale[0]) / scale[1]
        if offset is not None:
            z = z - offset
        loglik = np.multiply(z, -(self.beta * weight), out=z)  # z is ours: in place
        np.subtract(loglik, loglik.max(), out=loglik)
        np.exp(loglik, out=loglik)
        post = self.belief * loglik[None, :]
        total = float(post.sum())
        if total > 0 and math.isfinite(total):
            post /= total
            self.belief = post
        # else underflow: the evidence contradicts the belief everywhere; keep the prior

    def observe_frame(
        self,
        window: np.ndarray,
        common: tuple[float, float],
        null: float,
        band_scale: bool,
        offset: np.ndarray | None,
        floor: float,
        factor: float,
    ) -> float:
        """One matched frame's evidence: :meth:`predictive` against ``common`` minus ``null``
        (returned), :meth:`update` (z-scores against the band's own scale when
        ``band_scale``, else ``common``; minus ``offset``), :meth:`observe_moving`,
        :meth:`observe_route` and :meth:`observe_speed`, in that order (compiled in one call
        by :class:`tubeloc.match.fmpr.compiled.CompiledBelief`)."""
        evidence = self.predictive(window, common) - null
        self.update(window, None if band_scale else common, offset=offset)
        self.observe_moving(floor, factor)
        self.observe_route(evidence)
        self.observe_speed()
        return evidence

    def observe_sampled(
        self,
        window: np.ndarray,
        sample: np.ndarray,
        band_scale: bool,
        offset: np.ndarray | None,
        floor: float,
        factor: float,
    ) -> tuple[float, tuple[float, float], float]:
        """:meth:`observe_frame` with the common scale and the chance level taken from the
        distances to the sample rows (:func:`robust_scale`, :func:`null_evidence`): returns
        ``(evidence, common, null)`` (a challenger's band is judged against the same)."""
        common = robust_scale(sample)
        null = null_evidence(sample, common, self.beta)
        evidence = self.observe_frame(window, common, null, band_scale, offset, floor, factor)
        return evidence, common, null

    def observe_route(self, ratio: float) -> float:
        """Update the off-route probability with one frame's evidence ``ratio`` (predictive
        minus chance, :meth:`predictive`): the off-route state enters with ``off_enter`` and
        leaves with ``off_leave`` per frame, and its likelihood is chance. Returns it. With
        ``exit_leave`` the past-the-end state (:attr:`p_exit`, likelihood chance as well) is
        updated beside it: it is only entered across the map's end (:meth:`predict`) and
        left with ``exit_leave`` per frame."""
        if self.exit_leave is not None:
            return self._observe_route_exit(ratio)
        self.p_off = _off_route(self.p_off, ratio, self.off_enter, self.off_leave)
        return self.p_off

    def observe_lookalike(self, ratio: float) -> float:
        """The confidence's off-route probability (:attr:`p_look`, used with ``doubt``): as
        :meth:`observe_route`, with ``ratio`` = the frame's predictive likelihood against
        that of its best-matching sample rows (a look-alike, not an average place). Only the
        confidence reads it; the lost-track test and the challengers keep :attr:`p_off`."""
        self.p_look = _off_route(self.p_look, ratio, self.off_enter, self.off_leave)
        return self.p_look

    def _observe_route_exit(self, ratio: float) -> float:
        """:meth:`observe_route` with three states: on the route (likelihood ``exp(ratio)``
        against chance), off it, past its end (both chance)."""
        assert self.exit_leave is not None
        on = 1.0 - self.p_off - self.p_exit
        off = self.p_off * (1.0 - self.off_leave) + on * self.off_enter
        gone = self.p_exit * (1.0 - self.exit_leave)
        on = max(1.0 - off - gone, 0.0)
        if not math.isfinite(ratio):
            total = off + gone
            self.p_off, self.p_exit = (off / total, gone / total) if total > 0 else (1.0, 0.0)
            return self.p_off
        like = math.exp(min(ratio, 50.0))
        total = on * like + off + gone
        self.p_off, self.p_exit = off / total, gone / total
        return self.p_off

    @property
    def p_away(self) -> float:
        """Probability that the vehicle is not on the mapped route: off it, or past its end."""
        return self.p_off + self.p_exit

    # ---- read-outs ---------------------------------------------------------------------------
    def marginal(self) -> np.ndarray:
        """``(width,)`` probability of each band row."""
        return self.belief.sum(axis=0)

    def map_row(self) -> int:
        """The row with the most mass."""
        return self.lo + int(np.argmax(self.marginal()))

    def answer(self, previous: int | None, reach: int, switch: float, tolerance: int = 2) -> int:
        """The answer with hysteresis: the best row within ``reach`` rows of where the previous
        answer moves at the mean speed, unless the best row anywhere holds ``switch`` times
        more mass (within ``tolerance`` rows) than that one (``switch <= 1``: the plain MAP)."""
        best = self.map_row()
        if previous is None or switch <= 1.0:
            return best
        m = self.marginal()
        centre = previous + self.velocity() - self.lo
        a = max(math.floor(centre - reach), 0)
        b = min(math.ceil(centre + reach) + 1, self.width)
        if b <= a:
            return best
        local = self.lo + a + int(np.argmax(m[a:b]))
        if local == best:
            return best
        near_best = self.mass_near(best, tolerance)
        near_local = self.mass_near(local, tolerance)
        return best if near_best > switch * near_local else local

    def expected_row(self) -> float:
        m = self.marginal()
        total = m.sum()
        if not total > 0:
            return float(self.lo + self.width // 2)
        return float(self.lo + (m @ self._columns) / total)

    def confidence(self, row: int, tolerance: int) -> float:
        """Probability that the vehicle is on the route within ``tolerance`` rows of ``row``:
        ``(1 − p_off − p_exit) · mass_near(row, tolerance)`` (``p_look`` for ``p_off`` while
        :attr:`doubting`)."""
        away = self.p_look if self.doubting else self.p_off
        return (1.0 - away - self.p_exit) * self.mass_near(row, tolerance)

    def mass_near(self, row: int, tolerance: int) -> float:
        """Probability (on the route) that the vehicle is within ``tolerance`` rows of ``row``."""
        m = self.marginal()
        a = max(row - tolerance - self.lo, 0)
        b = min(row + tolerance - self.lo + 1, self.width)
        return float(m[a:b].sum()) if b > a else 0.0

    def velocity(self) -> float:
        """The mean speed (rows per matched frame)."""
        pv = self.belief.sum(axis=1)
        total = pv.sum()
        return float(pv @ self.velocities / total) if total > 0 else float("nan")
