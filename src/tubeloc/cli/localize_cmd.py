"""``tubeloc localize ROUTE QUERY [--method M]``: one JSON line per query frame, as computed.

Without ``--method`` the recommended matcher runs (:data:`tubeloc.match.RECOMMENDED`). An
answer whose confidence is below ``--min-confidence`` (default: the matcher's own
``min_confidence``; FMPR's score is a calibrated probability) is reported as state
``unknown`` with reference ``null``: the frame is not placed on the map.
"""

from __future__ import annotations

import argparse
import array
import json
import math
import sys
import time
from pathlib import Path
from typing import IO, Any

from tubeloc.cli.common import add_source_options, with_default
from tubeloc.match import RECOMMENDED, default_min_confidence


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    from tubeloc.match import MATCHERS

    p = sub.add_parser(
        "localize",
        parents=[common],
        help="localize a query traversal against a route map",
        description="Stream a query traversal against a route map; one result line per frame "
        "(JSON lines, or CSV) as soon as it is computed.",
    )
    p.add_argument("route", type=Path, help="route map (.tlmap) from 'tubeloc map build'")
    p.add_argument("query", help="video file or image folder of the query traversal")
    p.add_argument(
        "--method",
        default=RECOMMENDED,
        help=f"matcher (see 'tubeloc list'; default {RECOMMENDED}, the recommended one)",
    )
    p.add_argument(
        "--min-confidence",
        type=float,
        default=None,
        metavar="P",
        help="report an answer whose confidence is below P as state 'unknown' (reference null); "
        "default: the method's own min_confidence setting (fmpr: 0.5 of its calibrated "
        "probability; methods whose score is not a probability: 0 = every answer kept)",
    )
    p.add_argument("--out", type=Path, default=None, help="write results here instead of stdout")
    p.add_argument("--format", choices=("jsonl", "csv"), default="jsonl", help="output format")
    p.add_argument(
        "--start-index",
        type=int,
        default=None,
        help=with_default(
            "reference frame where the journey starts (FMPR's known start; default {default})",
            MATCHERS.config_class("fmpr"),
            "start_index",
        ),
    )
    p.add_argument("--progress", action="store_true", help="progress bar even without a terminal")
    p.add_argument(
        "--update-map",
        action="store_true",
        help="when the drive ends, append it to ROUTE as a new experience (placed where it was "
        "localized; frames reported 'unknown' get no place); the map is rewritten atomically",
    )
    p.add_argument(
        "--new-places",
        action="store_true",
        help="with --update-map: store the frames reported 'unknown' as new places",
    )
    add_source_options(p)
    _add_clean_options(p)
    p.set_defaults(func=run)


_FIELDS = (
    "query",
    "name",
    "reference",
    "score",
    "state",
    "ms",
    "ref_timestamp",
    "ref_lat",
    "ref_lon",
    "tube",
    "ratio",
)


def _clean(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def run(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import (
        Progress,
        checked_overrides,
        source_options,
        want_progress,
    )
    from tubeloc.fsutil import atomic_open, check_not_input, check_writable
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.routemap import RouteMap

    overrides = checked_overrides(args)
    if args.start_index is not None:  # validated by the matcher's config (unknown key = error)
        overrides = {
            **overrides,
            args.method: {**overrides.get(args.method, {}), "start_index": args.start_index},
        }
    if args.out is not None:
        check_not_input(args.out, [args.route, args.query])
        check_writable(args.out, args.overwrite)
    matcher = create_matcher(args.method, overrides)
    floor = args.min_confidence
    if floor is None:
        floor = default_min_confidence(matcher.config)
    elif not (0.0 <= floor <= 1.0):  # also refuses NaN
        from tubeloc.errors import ConfigError

        raise ConfigError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    route = RouteMap.load(args.route)
    source = open_source(args.query, source_options(args))
    row_of = route.frames.row_of()
    cleaner = _clean_localizer(args, route, overrides) if args.clean else None
    if args.new_places and not args.update_map:
        from tubeloc.errors import ConfigError

        raise ConfigError("--new-places needs --update-map")
    if args.update_map and cleaner is not None:
        from tubeloc.errors import ConfigError

        raise ConfigError("--update-map does not combine with --clean")
    placed: dict[int, tuple[int, float]] = {}  # for --update-map: frame -> (place, score)

    def emit(stream: IO[str], m: Any, meta: tuple[int, str], ms: float) -> None:
        q_index, q_name = meta
        unknown = floor > 0 and m.ref_index >= 0 and not float(m.score) >= floor
        rec: dict[str, Any] = {
            "query": q_index,
            "name": q_name,
            "reference": None if unknown else m.ref_index,
            "score": _clean(float(m.score)),
            "state": "unknown" if unknown else m.state,
            "ms": round(ms, 3),
        }
        row = None if unknown else row_of.get(m.ref_index)
        if row is not None:
            rec["ref_timestamp"] = _clean(float(route.frames.timestamp[row]))
            rec["ref_lat"] = _clean(float(route.frames.lat[row]))
            rec["ref_lon"] = _clean(float(route.frames.lon[row]))
        # matcher-specific values (tubing: tube size, ratio-test value)
        extra = dict(getattr(m, "extra", None) or {})
        exp = extra.pop("experience", None)
        if exp is not None and route.n_experiences > 1 and not unknown and m.ref_index >= 0:
            # which experience matched (issue 14; an `unknown` answer matched none)
            rec["experience"] = route.experience_name(int(exp))
        rec.update({k: _clean(float(v)) for k, v in extra.items()})
        if args.update_map and not unknown and m.ref_index >= 0:
            placed[q_index] = (int(m.ref_index), float(m.score))
        if args.format == "jsonl":
            stream.write(json.dumps(rec) + "\n")
        else:
            stream.write(
                ",".join("" if rec.get(k) is None else str(rec.get(k)) for k in _FIELDS) + "\n"
            )
        stream.flush()

    def work(stream: IO[str]) -> dict[str, Any]:
        if args.format == "csv":
            stream.write(",".join(_FIELDS) + "\n")
        nonlocal matcher
        if cleaner is None:
            from tubeloc.match.experiences import bind, experience_config

            matcher = bind(matcher, route, experience_config(overrides))
        else:
            matcher.reset(route)
        if cleaner is not None:
            cleaner.reset()
        # the frames still owed an answer (popped when answered: RSS stays flat on long streams)
        seen: dict[int, tuple[int, str]] = {}
        n_frames = 0
        times = array.array("d")
        states: dict[str, int] = {}
        bar = Progress(
            len(source),
            "localizing",
            want_progress(args, stream_is_stdout=stream is sys.stdout and sys.stdout.isatty()),
        )
        for frame in source:
            seen[n_frames] = (frame.index, frame.name)
            n_frames += 1
            t0 = time.perf_counter()
            m = matcher.step(frame.image) if cleaner is None else cleaner.step(frame.image)
            ms = (time.perf_counter() - t0) * 1e3
            times.append(ms)
            if m.state != "pending":
                emit(stream, m, seen.pop(m.query_index), ms)
                states[m.state] = states.get(m.state, 0) + 1
            bar.update()
        for m in matcher.flush():
            emit(stream, m, seen.pop(m.query_index), 0.0)
            states[m.state] = states.get(m.state, 0) + 1
        bar.close()
        ordered = sorted(times)
        summary = {
            "frames": n_frames,
            "median_ms": ordered[len(ordered) // 2] if ordered else None,
            "states": states,
            "skipped_frames": len(source.skipped),
        }
        if cleaner is not None:
            summary["clean_ms"] = cleaner.cost_summary()
        return summary

    if args.out is None:
        summary = work(sys.stdout)
    else:
        with atomic_open(args.out, "w", overwrite=args.overwrite) as fh:
            summary = work(fh)
    if args.update_map:
        summary["update_map"] = _update_map(args, route, placed, overrides)
    if not args.quiet:
        print(f"tubeloc localize: {json.dumps(summary)}", file=sys.stderr)
    return 0


def _update_map(
    args: argparse.Namespace, route: Any, placed: dict[int, tuple[int, float]], overrides: Any
) -> dict[str, Any]:
    """``--update-map``: the drive just localized becomes the map's next experience."""
    from tubeloc.cli.common import source_options
    from tubeloc.io.frames import open_source
    from tubeloc.match.experiences import add_traversal

    source = open_source(args.query, source_options(args))
    _exp, summary = add_traversal(
        route,
        source,
        answers=placed,
        align_method=args.method,
        new_places=args.new_places,
        overrides=overrides,
    )
    route.save(args.route, overwrite=True)
    return summary


# ---- cleaning before localization (issue 16) ------------------------------------------------


def _add_clean_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("cleaning before localization")
    g.add_argument(
        "--clean",
        choices=("mapdiff",),
        default=None,
        help="per frame: match, map-difference mask against the matched reference frame, "
        "fill, re-describe and re-match (two matcher passes; cost split in the summary)",
    )
    g.add_argument(
        "--clean-fill",
        default="telea",
        help="how --clean fills the mask: an inpainting model (default telea) or reference",
    )
    g.add_argument(
        "--reference-source",
        default=None,
        help="where the map's reference frames are now (a moved folder or video)",
    )
    from tubeloc.cli.clean_cmd import add_mask_model_options

    add_mask_model_options(g, "--clean-mask")


def _clean_localizer(args: argparse.Namespace, route: Any, overrides: dict[str, Any]) -> Any:
    from tubeloc.clean.frames import ReferenceFrames
    from tubeloc.clean.stream import CleanLocalizer
    from tubeloc.inpaint.api import check_model
    from tubeloc.match import create_matcher

    if args.clean_fill != "reference":
        check_model(args.clean_fill, "--clean-fill model")
    from tubeloc.cli.clean_cmd import mapdiff_config

    mapdiff = mapdiff_config(args.clean_mask_model, args.clean_mask_weights)
    frames = ReferenceFrames(route, source=args.reference_source)
    return CleanLocalizer(
        route,
        lambda: create_matcher(args.method, overrides),
        reference_frames=frames,
        mapdiff=mapdiff,
        model=args.clean_fill,
    )
