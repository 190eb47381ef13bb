"""The evaluation harness: every method on the same data in one run.

:func:`evaluate` builds the reference map once (each distinct descriptor computed once), streams
the query traversal once (each query frame described once per descriptor, the description shared
by the matchers that use it), and feeds every matcher through the same streaming protocol users
get. Extraction is timed per descriptor and attributed in full to every method that uses it (what
the method would cost alone); matching is timed per matcher.

Outputs (in ``out_dir``, written to a temp folder and renamed into place):
``metrics.json`` (the stable interface of ``tubeloc eval``), ``matches/NAME.csv``, the plots as
PNG, ``report.html`` and ``run.json`` (resolved config, seed, versions, git hash, command).
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.config import config_to_dict
from tubeloc.errors import ConfigError, DataError
from tubeloc.fsutil import atomic_dir, check_out_dir
from tubeloc.io.frames import FrameSource
from tubeloc.io.groundtruth import GroundTruth
from tubeloc.match import MATCHERS, Match, create_matcher
from tubeloc.match.experiences import bind, experience_config

# ``git_hash`` as git_hash: kept importable from here for tubeloc.inpaint.train until that
# imports tubeloc.provenance itself (then it goes).
from tubeloc.provenance import git_hash as git_hash
from tubeloc.provenance import versions, write_run_record
from tubeloc.route.build import unique_descriptors
from tubeloc.route.builders import build_maps, builder_of
from tubeloc.route.rows import distances as row_distances

log = logging.getLogger(__name__)

SIMILARITY_MATRIX_MAX = 4000 * 4000  # beyond this the similarity-matrix plot is skipped

# progress(label, total) -> tick: a factory of progress-bar ticks
Ticker = Callable[[str, int | None], Callable[[], None]]


@dataclass
class MethodResult:
    """Everything one method produced on one query traversal."""

    name: str
    config: dict[str, Any]
    descriptor_keys: list[str]
    reported: np.ndarray  # (n_query,) int64 reference frame index, -1 = none
    scores: np.ndarray  # (n_query,) float64
    states: list[str]
    candidates: np.ndarray | None  # (n_query, K) int64 or None
    extract_ms: np.ndarray  # (n_query,)
    match_ms: np.ndarray  # (n_query,)

    def ms_per_frame(self) -> dict[str, float]:
        total = self.extract_ms + self.match_ms
        return {
            "median": _median(total),
            "extract": _median(self.extract_ms),
            "match": _median(self.match_ms),
        }


@dataclass
class EvalRun:
    """The result of :func:`evaluate` (also written to disk)."""

    metrics: dict[str, Any]
    results: dict[str, MethodResult]
    out_dir: Path | None
    files: dict[str, Path] = field(default_factory=dict)


def _median(a: np.ndarray) -> float:
    return float(np.median(a)) if len(a) else math.nan


def _collect(
    matches: list[Match], n_query: int, k: int
) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray | None]:
    reported = np.full(n_query, -1, np.int64)
    scores = np.full(n_query, np.nan)
    states = ["none"] * n_query
    cands = np.full((n_query, k), -1, np.int64) if k else None
    for m in matches:
        q = m.query_index
        if not 0 <= q < n_query:
            raise RuntimeError(f"matcher answered query {q} outside 0..{n_query - 1}")
        reported[q] = m.ref_index
        scores[q] = m.score
        states[q] = m.state
        if cands is not None and m.candidates is not None:
            c = np.asarray(m.candidates, np.int64)[:k]
            cands[q, : c.size] = c
    return reported, scores, states, cands


def evaluate(
    reference: FrameSource,
    query: FrameSource,
    gt: GroundTruth,
    methods: Sequence[str],
    *,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    tolerances: Sequence[int] = (2, 5),
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    dataset: Mapping[str, Any] | None = None,
    progress: Ticker | None = None,
    plots: bool = True,
    n_examples: int = 6,
    seed: int = 0,
    command: Sequence[str] | None = None,
    init_starts: int = 10,
    init_tolerance: int = 5,
    init_max_frames: int | None = None,
    route_map: Any = None,
    executor: Any = None,
) -> EvalRun:
    """Run ``methods`` on ``query`` against a map of ``reference``; metrics, plots, report.

    The steps, each a function of this module: check the arguments (:func:`_check_arguments`),
    build the reference maps (:func:`_build_reference`), stream the query once
    (:func:`_query_pass`), select the ground-truth rows of the frames run
    (:func:`_select_ground_truth`), score every method (:func:`_score_methods`), write the outputs
    (:func:`_write_outputs`).

    Args:
        reference, query: frame sources; ``gt`` covers their *whole* traversals (original
            indices); the selected query frames pick their rows.
        methods: registered matcher names (run in this order; duplicates are an error).
        overrides: ``{namespace: {key: value}}`` for matchers and descriptors.
        tolerances: frame tolerances for the metrics (``eval.md``).
        out_dir: where to write the outputs; ``None`` computes metrics only.
        progress: ``progress(label, total) -> tick`` factory for progress bars.
        init_starts: initialization precision (``eval.md``): this many seeded random start
            frames (``seed``) among the query frames that have a true match; each method runs
            again from each start with a fresh state (its unknown-start mode: a config field
            ``start_index`` is set to ``None``) until its first *initialized* answer
            (:func:`tubeloc.eval.metrics.is_initialized`), correct within ``init_tolerance``
            frames. Adds ``init_precision``, ``init_frames`` and ``init`` to each method's
            entry. 0 skips it.
        init_max_frames: at most this many frames per start (``None``: to the sequence's end).
        route_map: a prebuilt :class:`RouteMap` every method runs on (``tubeloc eval --map``;
            several experiences are used as :mod:`tubeloc.match.experiences` describes); the
            ground truth then indexes its places, ``reference`` is its experience 0 (frames
            for the report). ``None``: a map of ``reference`` is built per builder.
        executor: a :mod:`tubeloc.fleet` executor: the reference maps are described in its
            tasks (chunks of frames), and each method streams the query and runs its
            initialization starts in a task of its own (:func:`_method_task`); the metrics are
            those of the run in this process (timing fields aside). ``None``: all here.

    Raises:
        ConfigError: unknown method/key, empty method list, bad tolerances.
        DataError: ground truth that does not fit the traversals.
    """
    overrides = overrides or {}
    inputs = [getattr(s, "path", None) for s in (reference, query)] + [gt.source or None]
    tols = _check_arguments(methods, tolerances, out_dir, overwrite, inputs)
    matchers = {name: create_matcher(name, overrides) for name in methods}
    tick_factory = _tick_factory(progress)
    if route_map is None:
        maps, ref_timings = _build_reference(reference, matchers, overrides, tick_factory, executor)
    else:
        maps, ref_timings = {name: route_map for name in matchers}, {}
    exp_cfg = experience_config(overrides)
    matchers = {name: bind(m, maps[name], exp_cfg) for name, m in matchers.items()}
    matrix = _MatrixSource.pick(methods, matchers, maps)
    keep_matrix = (
        plots
        and out_dir is not None
        and matrix.refs is not None
        and len(query) * len(matrix.refs) <= SIMILARITY_MATRIX_MAX
    )
    init_entries: dict[str, dict[str, Any]] | None = None
    if executor is None:
        passed = _query_pass(
            query,
            matchers,
            maps,
            matrix,
            keep_matrix,
            init_starts > 0,
            tick_factory("query", len(query)),
        )
    else:
        init = (init_starts, init_tolerance, init_max_frames, seed)
        passed, init_entries = _fleet_pass(
            executor, query, gt, matchers, maps, overrides, matrix, keep_matrix, init
        )
    gt_sel = _select_ground_truth(gt, passed.q_indices)
    results, method_metrics = _score_methods(
        matchers,
        passed,
        gt_sel,
        tols,
        maps,
        overrides,
        query,
        seed,
        tick_factory,
        init_starts,
        init_tolerance,
        init_max_frames,
        init_entries,
    )
    metrics: dict[str, Any] = {
        "dataset": dict(dataset or {}),
        "n_query": len(passed.q_indices),
        "n_reference": len(matrix.route.frames),
        "n_reference_total": gt.n_reference,
        "n_query_with_match": int(gt_sel.has_match.sum()),
        "tolerances": tols,
        "reference_extract_ms": {k: _median(np.asarray(v)) for k, v in ref_timings.items()},
        "methods": method_metrics,
    }
    run = EvalRun(metrics, results, Path(out_dir) if out_dir is not None else None)
    if out_dir is None:
        return run
    run_info = {
        "command": list(command) if command else None,
        "methods": list(methods),
        "overrides": {k: dict(v) for k, v in overrides.items()},
        "tolerances": tols,
        "seed": seed,
        "versions": versions(),
        "reference": reference.describe(),
        "query": query.describe(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    sim = np.stack(passed.sim_rows) if keep_matrix and passed.sim_rows else None
    with atomic_dir(out_dir, overwrite=overwrite, inputs=inputs) as tmp:
        files = _write_outputs(
            tmp,
            run,
            gt_sel,
            passed.q_indices,
            passed.q_names,
            matrix.route,
            reference,
            query,
            sim,
            matrix.descriptor.name if matrix.descriptor is not None else "",
            run_info,
            plots,
            n_examples,
            seed,
        )
    run.files = {k: Path(out_dir) / v.relative_to(tmp) for k, v in files.items()}
    return run


# ---- the steps of evaluate ------------------------------------------------------------------


def _check_arguments(
    methods: Sequence[str],
    tolerances: Sequence[int],
    out_dir: str | Path | None,
    overwrite: bool,
    inputs: Sequence[Any] = (),
) -> list[int]:
    """Validate what :func:`evaluate` was given before any work; the sorted tolerances."""
    if not methods:
        raise ConfigError("no methods given")
    if len(set(methods)) != len(methods):
        raise ConfigError(f"method listed twice in {','.join(methods)}")
    tols = sorted({int(t) for t in tolerances})
    if not tols or tols[0] < 0:
        raise ConfigError(f"tolerances must be integers >= 0, got {list(tolerances)}")
    if out_dir is not None:
        check_out_dir(out_dir, overwrite, inputs)
    return tols


def _tick_factory(progress: Ticker | None) -> Ticker:
    """``progress`` itself, or a factory of no-op ticks."""

    def factory(label: str, total: int | None) -> Callable[[], None]:
        return progress(label, total) if progress else (lambda: None)

    return factory


def _build_reference(
    reference: FrameSource,
    matchers: Mapping[str, Any],
    overrides: Mapping[str, Mapping[str, Any]],
    tick_factory: Ticker,
    executor: Any = None,
) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """Step 1: the route map of every matcher (each kind built once), and ms per reference frame
    per descriptor key (the caller resets every matcher to its map: :func:`bind`)."""
    ref_timings: dict[str, list[float]] = {}
    tick = tick_factory("reference", len(reference))
    maps = build_maps(
        reference,
        matchers,
        overrides,
        on_frame=lambda _f: tick(),
        timings=ref_timings,
        executor=executor,
    )
    return maps, ref_timings


@dataclass
class _MatrixSource:
    """Where the distance-matrix plot reads its references: a map describing every reference
    frame, the first plain-map method's (FMPR maps hold the normal-motion frames only)."""

    route: Any  # the map the report's reference counts and frame lookups use
    descriptor: Any  # the first plain-map method's first descriptor, None without one
    refs: np.ndarray | None  # its reference descriptors

    @classmethod
    def pick(
        cls, methods: Sequence[str], matchers: Mapping[str, Any], maps: Mapping[str, Any]
    ) -> _MatrixSource:
        plain = [n for n in methods if builder_of(matchers[n]) == "descriptors"]
        route = maps[plain[0] if plain else methods[0]]
        desc = matchers[plain[0]].descriptors[0] if plain else None
        refs = route.descriptors(desc.key).data if desc is not None else None
        return cls(route, desc, refs)


@dataclass
class _QueryPass:
    """What one pass over the query traversal produced."""

    q_indices: list[int]  # original indices of the query frames, in order
    q_names: list[str]
    answers: dict[str, list[Match]]  # per method, in answer order
    extract_ms: dict[str, list[float]]  # per descriptor key, per query frame
    match_ms: dict[str, list[float]]  # per method, per query frame
    stored: dict[str, list[np.ndarray]]  # per descriptor key (kept for initialization runs)
    sim_rows: list[np.ndarray]  # distance rows for the matrix plot (when kept)


def _query_pass(
    query: FrameSource,
    matchers: Mapping[str, Any],
    maps: Mapping[str, Any],
    matrix: _MatrixSource,
    keep_matrix: bool,
    keep_descriptions: bool,
    tick: Callable[[], None],
) -> _QueryPass:
    """Step 2: stream the query once; each frame described once per distinct descriptor, the
    description shared by the matchers that use it; extraction and matching timed."""
    descs = unique_descriptors(d for m in matchers.values() for d in m.descriptors)
    out = _QueryPass(
        [],
        [],
        {name: [] for name in matchers},
        {d.key: [] for d in descs},
        {name: [] for name in matchers},
        {d.key: [] for d in descs},
        [],
    )
    sim_desc, sim_refs = matrix.descriptor, matrix.refs
    for frame in query:
        out.q_indices.append(frame.index)
        out.q_names.append(frame.name)
        described: dict[str, np.ndarray] = {}
        for d in descs:
            t0 = time.perf_counter()
            described[d.key] = d.describe_query(frame.image)
            out.extract_ms[d.key].append((time.perf_counter() - t0) * 1e3)
            if keep_descriptions:
                out.stored[d.key].append(described[d.key])
        for name, m in matchers.items():
            t0 = time.perf_counter()
            ans = (
                m.step_described(described[m.descriptors[0].key], frame.image)
                if len(m.descriptors) == 1
                else m.step(frame.image)
            )
            out.match_ms[name].append((time.perf_counter() - t0) * 1e3)
            if ans.state != "pending":
                out.answers[name].append(ans)
        if keep_matrix and sim_desc is not None and sim_refs is not None:
            out.sim_rows.append(row_distances(sim_desc, described[sim_desc.key], sim_refs))
        tick()
    if not out.q_indices:
        raise DataError(f"{query.name}: no query frames")
    for name, m in matchers.items():
        out.answers[name].extend(m.flush())
    return out


def _fleet_pass(
    executor: Any,
    query: FrameSource,
    gt: GroundTruth,
    matchers: Mapping[str, Any],
    maps: Mapping[str, Any],
    overrides: Mapping[str, Mapping[str, Any]],
    matrix: _MatrixSource,
    keep_matrix: bool,
    init: tuple[int, int, int | None, int],
) -> tuple[_QueryPass, dict[str, dict[str, Any]]]:
    """Step 2 (and the initialization runs of step 4) as one :func:`_method_task` per method on
    ``executor``, merged into what :func:`_query_pass` returns; each task reads the query itself."""
    shared_query, shared_gt = executor.share(query), executor.share(gt)
    shared_maps: dict[int, Any] = {}
    for route in maps.values():
        if id(route) not in shared_maps:
            shared_maps[id(route)] = executor.share(route)
    sim_key = matrix.descriptor.key if keep_matrix and matrix.descriptor is not None else None
    sim_owner = next((n for n, m in matchers.items() if sim_key in [d.key for d in m.descriptors]),
                     None)  # fmt: skip
    names = list(matchers)
    tasks = (
        (n, overrides, shared_maps[id(maps[n])], shared_query, shared_gt,
         sim_key if n == sim_owner else None, init)
        for n in names
    )  # fmt: skip
    parts = dict(zip(names, executor.map(_method_task, tasks), strict=True))
    first = parts[names[0]]
    out = _QueryPass(first["q_indices"], first["q_names"], {}, {}, {}, {}, [])
    for name in names:
        part = parts[name]
        out.answers[name] = part["answers"]
        out.match_ms[name] = part["match_ms"]
        for key, ms in part["extract_ms"].items():
            out.extract_ms.setdefault(key, ms)
    if not out.q_indices:
        raise DataError(f"{query.name}: no query frames")
    query.skipped.extend(first["skipped"])
    if sim_owner is not None and matrix.descriptor is not None and matrix.refs is not None:
        out.sim_rows = [
            matrix.descriptor.distances(q, matrix.refs) for q in parts[sim_owner]["sim"]
        ]
    return out, {name: parts[name]["init"] for name in names}


def _method_task(
    name: str,
    overrides: Mapping[str, Mapping[str, Any]],
    route_map: Any,
    query: FrameSource,
    gt: GroundTruth,
    sim_key: str | None,
    init: tuple[int, int, int | None, int],
) -> dict[str, Any]:
    """One method on the query, as :func:`_query_pass` runs it (its descriptors, its answers,
    timed), then its initialization starts (:func:`_initialization`); a fleet task."""
    init_starts, init_tolerance, init_max_frames, seed = init
    matcher = bind(create_matcher(name, overrides), route_map, experience_config(overrides))
    descs = unique_descriptors(matcher.descriptors)
    out: dict[str, Any] = {
        "q_indices": [], "q_names": [], "answers": [], "match_ms": [], "sim": [],
        "extract_ms": {d.key: [] for d in descs}, "init": {},
    }  # fmt: skip
    stored: dict[str, list[np.ndarray]] = {d.key: [] for d in descs}
    for frame in query:
        out["q_indices"].append(frame.index)
        out["q_names"].append(frame.name)
        described: dict[str, np.ndarray] = {}
        for d in descs:
            t0 = time.perf_counter()
            described[d.key] = d.describe_query(frame.image)
            out["extract_ms"][d.key].append((time.perf_counter() - t0) * 1e3)
            if init_starts > 0:
                stored[d.key].append(described[d.key])
        t0 = time.perf_counter()
        ans = (
            matcher.step_described(described[matcher.descriptors[0].key], frame.image)
            if len(matcher.descriptors) == 1
            else matcher.step(frame.image)
        )
        out["match_ms"].append((time.perf_counter() - t0) * 1e3)
        if ans.state != "pending":
            out["answers"].append(ans)
        if sim_key is not None:
            out["sim"].append(described[sim_key])
    out["answers"].extend(matcher.flush())
    out["skipped"] = list(query.skipped)
    if init_starts > 0 and out["q_indices"]:
        out["init"] = _initialization(
            name, overrides, route_map, stored, query, out["q_indices"],
            _select_ground_truth(gt, out["q_indices"]), init_starts, init_tolerance,
            init_max_frames, seed,
        )  # fmt: skip
    return out


def _select_ground_truth(gt: GroundTruth, q_indices: list[int]) -> GroundTruth:
    """Step 3: the ground-truth rows of the query frames that were run."""
    if max(q_indices) >= gt.n_query:
        raise DataError(
            f"ground truth has {gt.n_query} queries but the query traversal has frame "
            f"{max(q_indices)}"
        )
    return gt.select_queries(np.array(q_indices))


def _score_methods(
    matchers: Mapping[str, Any],
    passed: _QueryPass,
    gt_sel: GroundTruth,
    tols: list[int],
    maps: Mapping[str, Any],
    overrides: Mapping[str, Mapping[str, Any]],
    query: FrameSource,
    seed: int,
    tick_factory: Ticker,
    init_starts: int,
    init_tolerance: int,
    init_max_frames: int | None,
    init_entries: Mapping[str, dict[str, Any]] | None = None,
) -> tuple[dict[str, MethodResult], dict[str, Any]]:
    """Step 4: per method, its answers as arrays and its ``metrics.json`` entry (metrics,
    timing, config, states and, with ``init_starts``, the initialization precision; taken from
    ``init_entries`` when the fleet tasks computed it)."""
    from tubeloc.eval.metrics import evaluate_method

    n_query = len(passed.q_indices)
    results: dict[str, MethodResult] = {}
    method_metrics: dict[str, Any] = {}
    for name, m in matchers.items():
        answers = passed.answers[name]
        k = max([0] + [len(a.candidates) for a in answers if a.candidates is not None])
        reported, scores, states, cands = _collect(answers, n_query, k)
        keys = [d.key for d in m.descriptors]
        ex = np.sum([passed.extract_ms[kk] for kk in keys], axis=0)
        res = MethodResult(
            name,
            config_to_dict(m.config),
            keys,
            reported,
            scores,
            states,
            cands,
            ex,
            np.asarray(passed.match_ms[name]),
        )
        results[name] = res
        entry = evaluate_method(reported, scores, gt_sel, tols, candidates=cands)
        entry["ms_per_frame"] = res.ms_per_frame()
        entry["config"] = {
            "matcher": res.config,
            "descriptors": {d.name: config_to_dict(d.config) for d in m.descriptors},
        }
        entry["states"] = {s: states.count(s) for s in sorted(set(states))}
        if init_entries is not None:
            entry.update(init_entries.get(name, {}))
        elif init_starts > 0:
            entry.update(
                _initialization(
                    name,
                    overrides,
                    maps[name],
                    passed.stored,
                    query,
                    passed.q_indices,
                    gt_sel,
                    init_starts,
                    init_tolerance,
                    init_max_frames,
                    seed,
                    tick_factory,
                )
            )
        method_metrics[name] = entry
    return results, method_metrics


def _initialization(
    name: str,
    overrides: Mapping[str, Mapping[str, Any]],
    route_map: Any,
    stored: Mapping[str, list[np.ndarray]],
    query: FrameSource,
    q_indices: list[int],
    gt: GroundTruth,
    n_starts: int,
    tolerance: int,
    max_frames: int | None,
    seed: int,
    progress: Callable[[str, int | None], Callable[[], None]] | None = None,
) -> dict[str, Any]:
    """Initialization precision of one method (see :func:`evaluate`, ``init_starts``).

    Query descriptors come from the main pass (``stored``); methods that read the frame too
    (FMPR) or run on several descriptors re-read the frames from ``query``.
    """
    from tubeloc.eval.metrics import init_starts as pick_starts
    from tubeloc.eval.metrics import initialization_metrics, is_initialized

    entry = MATCHERS.entry(name)
    ov = {k: dict(v) for k, v in overrides.items()}
    if "start_index" in {f.name for f in fields(entry.config_cls)}:
        ov[name] = {**ov.get(name, {}), "start_index": None}
    matcher = create_matcher(name, ov)
    starts = pick_starts(gt, n_starts, seed)
    tick = progress(f"init {name}", len(starts)) if progress and len(starts) else (lambda: None)
    n_query = len(q_indices)
    keys = [d.key for d in matcher.descriptors]
    reads_frame = len(keys) != 1 or bool(getattr(matcher, "uses_frame", False))
    answered_q = np.full(starts.shape[0], -1, np.int64)
    answered_ref = np.full(starts.shape[0], -1, np.int64)
    frames_needed = np.zeros(starts.shape[0], np.int64)
    proto = matcher
    for i, start in enumerate(starts.tolist()):
        matcher = bind(proto, route_map, experience_config(overrides))
        stop = n_query if max_frames is None else min(n_query, start + max_frames)
        found: Match | None = None
        fed = 0
        for j in range(start, stop):
            if reads_frame:
                image = query.read(q_indices[j]).image
                ans = matcher.step(image)
            else:
                ans = matcher.step_described(stored[keys[0]][j])
            fed += 1
            if ans.state != "pending" and is_initialized(ans):
                found = ans
                break
        if found is None:
            found = next((a for a in matcher.flush() if is_initialized(a)), None)
        if found is not None:
            answered_q[i] = start + found.query_index
            answered_ref[i] = found.ref_index
            frames_needed[i] = fed
        tick()
    return initialization_metrics(starts, answered_q, answered_ref, frames_needed, gt, tolerance)


def _write_outputs(
    tmp: Path,
    run: EvalRun,
    gt: GroundTruth,
    q_indices: list[int],
    q_names: list[str],
    route: Any,
    reference: FrameSource,
    query: FrameSource,
    sim: np.ndarray | None,
    sim_name: str,
    run_info: dict[str, Any],
    plots: bool,
    n_examples: int,
    seed: int,
) -> dict[str, Path]:
    from tubeloc.fsutil import write_text

    files: dict[str, Path] = {}
    tols = run.metrics["tolerances"]
    (tmp / "matches").mkdir()
    nearest_cache = {}
    for name, res in run.results.items():
        nearest, dev = gt.nearest(res.reported)
        nearest_cache[name] = dev
        lines = [
            "query,query_name,reference,score,state,gt_nearest,deviation,"
            + ",".join(f"correct_tol{t}" for t in tols)
        ]
        for i in range(len(q_indices)):
            d = dev[i]
            lines.append(
                ",".join(
                    [
                        str(q_indices[i]),
                        _csv_text(q_names[i]),
                        str(int(res.reported[i])),
                        "" if not math.isfinite(res.scores[i]) else f"{res.scores[i]:.6g}",
                        res.states[i],
                        str(int(nearest[i])),
                        "" if not math.isfinite(d) else str(int(d)),
                        *("1" if math.isfinite(d) and d <= t else "0" for t in tols),
                    ]
                )
            )
        files[f"matches/{name}"] = write_text(
            tmp / "matches" / f"{name}.csv", "\n".join(lines) + "\n"
        )
    files["metrics"] = write_text(
        tmp / "metrics.json", json.dumps(_jsonable(run.metrics), indent=2) + "\n"
    )
    files["run"] = write_run_record(tmp / "run.json", _jsonable(run_info))
    images: dict[str, Path] = {}
    if plots:
        images = _write_plots(
            tmp, run, gt, q_indices, route, reference, query, sim, sim_name, n_examples, seed
        )
        files.update({f"plot:{k}": v for k, v in images.items()})
        from tubeloc.eval.report import write_report

        files["report"] = write_report(
            tmp / "report.html",
            title=f"tubeloc evaluation: {run.metrics['dataset'].get('name', 'dataset')}",
            metrics=_jsonable(run.metrics),
            images=images,
            config={
                "methods": {k: v["config"] for k, v in run.metrics["methods"].items()},
                **{k: v for k, v in run_info.items() if k != "versions"},
            },
            versions=run_info["versions"],
        )
    return files


def _write_plots(
    tmp: Path,
    run: EvalRun,
    gt: GroundTruth,
    q_indices: list[int],
    route: Any,
    reference: FrameSource,
    query: FrameSource,
    sim: np.ndarray | None,
    sim_name: str,
    n_examples: int,
    seed: int,
) -> dict[str, Path]:
    from tubeloc.eval import metrics as M
    from tubeloc.eval import plots as P

    tols = run.metrics["tolerances"]
    tol = tols[0]
    reported = {n: r.reported for n, r in run.results.items()}
    images: dict[str, Path] = {}
    images[f"Matches (tolerance {tol})"] = P.match_plot(tmp / "match_plot.png", reported, gt, tol)
    curves_b = {
        n: M.pr_curve(r.reported, r.scores, gt, tol, convention="B") for n, r in run.results.items()
    }
    images[f"Precision-recall, convention B (share answered), tolerance {tol}"] = P.pr_curves(
        tmp / "pr_curves.png", curves_b, "B"
    )
    curves_c = {
        n: M.pr_curve(r.reported, r.scores, gt, tol, convention="C") for n, r in run.results.items()
    }
    images[f"Precision-recall, convention C (retrieval), tolerance {tol}"] = P.pr_curves(
        tmp / "pr_curves_retrieval.png", curves_c, "C"
    )
    max_tol = max(20, max(tols))
    acc = {n: M.accuracy_vs_tolerance(r.reported, gt, max_tol) for n, r in run.results.items()}
    images["Precision at full recall vs. tolerance"] = P.tolerance_curves(
        tmp / "tolerance_precision.png", acc, metric="precision"
    )
    images["Deviation from ground truth"] = P.deviation_histogram(
        tmp / "deviation_histogram.png",
        {n: M.deviations(r.reported, gt) for n, r in run.results.items()},
    )
    if sim is not None:
        first = next(iter(run.results.values()))
        images[f"Distance matrix ({sim_name}) with ground truth and {first.name} matches"] = (
            P.similarity_matrix(
                tmp / "similarity_matrix.png", sim, gt=gt, reported=first.reported, tolerance=tol
            )
        )
    if n_examples > 0:
        first = next(iter(run.results.values()))
        pairs = _example_pairs(first, gt, q_indices, reference, query, tols[0], n_examples, seed)
        if pairs:
            images[f"Example matches of {first.name} (green correct, red wrong)"] = P.example_pairs(
                tmp / "example_pairs.png", pairs
            )
    return images


def _example_pairs(
    res: MethodResult,
    gt: GroundTruth,
    q_indices: list[int],
    reference: FrameSource,
    query: FrameSource,
    tol: int,
    n: int,
    seed: int,
) -> list[tuple[np.ndarray, np.ndarray, bool, str]]:
    """Evenly spread query frames, mixing correct and wrong answers when both exist."""
    correct = gt.is_correct(res.reported, tol)
    answered = np.nonzero(res.reported >= 0)[0]
    if answered.size == 0:
        return []
    wrong = answered[~correct[answered]]
    right = answered[correct[answered]]
    n_wrong = min(len(wrong), n // 2)
    picks = np.concatenate(
        [
            right[np.linspace(0, len(right) - 1, min(len(right), n - n_wrong)).astype(int)]
            if len(right)
            else [],
            wrong[np.linspace(0, len(wrong) - 1, n_wrong).astype(int)] if n_wrong else [],
        ]
    ).astype(int)
    pairs = []
    for i in sorted(set(picks.tolist())):
        try:
            qf = query.read(q_indices[i])
            rf = reference.read(int(res.reported[i]))
        except DataError as exc:
            log.warning("example pair skipped: %s", exc)
            continue
        caption = f"query {q_indices[i]} -> ref {int(res.reported[i])}"
        pairs.append((_thumb(qf.image), _thumb(rf.image), bool(correct[i]), caption))
    return pairs


def _thumb(image: np.ndarray, width: int = 320) -> np.ndarray:
    """Shrink large frames for the report (keeps the HTML small)."""
    import cv2

    if image.shape[1] <= width:
        return image
    height = max(1, round(image.shape[0] * width / image.shape[1]))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def _csv_text(s: str) -> str:
    return f'"{s}"' if ("," in s or '"' in s) else s


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def print_table(metrics: Mapping[str, Any], file: Any = None) -> None:
    """A plain-text metrics table (what ``tubeloc eval`` prints)."""
    file = file or sys.stdout
    tols = metrics["tolerances"]
    head = (
        ["method"]
        + [f"P@R=1 t{t}" for t in tols]
        + [f"F1max t{t}" for t in tols]
        + [f"R@100P t{tols[0]}", f"R@P.99 t{tols[0]}", "R@1", "ms/frame"]
    )
    rows = []
    for name, m in metrics["methods"].items():
        r1 = m.get("recall_at_k", {}).get("1")
        ms = m.get("ms_per_frame", {}).get("median")
        rows.append(
            [name]
            + [_cell(m, "precision_at_full_recall", t) for t in tols]
            + [_cell(m, "f1_max", t) for t in tols]
            + [_cell(m, "recall_at_100_precision", tols[0])]
            + [_cell(m, "recall_at_99_precision", tols[0])]
            + ["-" if r1 is None else f"{r1:.3f}", "-" if ms is None else f"{ms:.2f}"]
        )
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=False)]
    for row in [head, *rows]:
        print("  ".join(str(x).rjust(w) for x, w in zip(row, widths, strict=False)), file=file)


def _cell(entry: Mapping[str, Any], key: str, tol: Any) -> str:
    v = entry.get(key, {}).get(str(tol))
    return "-" if v is None else f"{v:.3f}"
