"""``tubeloc map build`` / ``add`` / ``remove-experience`` / ``info`` / ``show``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tubeloc.cli.common import (
    MAX_DILATE,
    add_fleet_option,
    add_source_options,
    number_in,
    split_list,
)
from tubeloc.match import RECOMMENDED

DEFAULT_METHODS = RECOMMENDED


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    from tubeloc.route.builders import BUILDERS

    p = sub.add_parser("map", help="build or inspect route maps", parents=[common])
    msub = p.add_subparsers(dest="map_command", metavar="SUBCOMMAND", parser_class=type(p))
    b = msub.add_parser(
        "build",
        parents=[common],
        help="learn a route map from a reference traversal",
        description="Describe every frame of a reference traversal and write one route-map file.",
    )
    b.add_argument("source", help="video file or image folder of the reference traversal")
    b.add_argument("-o", "--out", type=Path, required=True, help="route map to write (.tlmap)")
    b.add_argument(
        "--descriptor",
        default=None,
        help="comma-separated descriptors to store (default: those the --methods need)",
    )
    b.add_argument(
        "--methods",
        default=DEFAULT_METHODS,
        help=f"store the descriptors these matchers need (default {DEFAULT_METHODS})",
    )
    b.add_argument(
        "--method",
        choices=BUILDERS.names(),
        default=None,
        help="the route-map builder (default: the one the --methods need). descriptors: describe "
        "every frame (nn, seqslam, ablem, tubing); fmpr: FMPR's offline route learning (motion "
        "types, reference and key frames, HOG patches; settings: --set fmpr_build.KEY=VALUE)",
    )
    add_source_options(b)
    _add_clean_options(b)
    add_fleet_option(b)
    b.set_defaults(func=run_build)
    _register_experiences(msub, common)
    i = msub.add_parser("info", parents=[common], help="print what a route map holds (JSON)")
    i.add_argument("route", type=Path, help="route map file")
    i.set_defaults(func=run_info)
    s = msub.add_parser(
        "show",
        parents=[common],
        help="draw what an FMPR route map learned (key frames, motion types, θ, MCL)",
        description="Visual explanations of an FMPR map: key frames with effective blocks and "
        "patches, the motion APD curve with and without tube smoothing, θ_p with the k-means "
        "split; with --query, the MCL curves of a localization run.",
    )
    s.add_argument("route", type=Path, help="FMPR route map file")
    s.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    s.add_argument("--query", default=None, help="also localize this traversal and draw MCL")
    s.add_argument("--method", default="fmpr", help="FMPR-family matcher for --query")
    s.add_argument("--max-keyframes", type=int, default=12, help="key frames drawn (default 12)")
    s.set_defaults(func=run_show)
    p.set_defaults(func=lambda args: (p.print_help(sys.stderr), 2)[1])


def descriptors_for(
    methods: list[str], descriptor_names: list[str] | None, overrides: dict[str, dict[str, Any]]
) -> list[Any]:
    from tubeloc.describe import DESCRIPTORS
    from tubeloc.match import create_matcher
    from tubeloc.route.build import unique_descriptors

    if descriptor_names:
        return [DESCRIPTORS.create(n, **overrides.get(n, {})) for n in descriptor_names]
    descs = []
    for m in methods:
        descs.extend(create_matcher(m, overrides).descriptors)
    return unique_descriptors(descs)


def run_build(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import (
        Progress,
        checked_overrides,
        fleet,
        source_options,
        want_progress,
    )
    from tubeloc.config import config_to_dict
    from tubeloc.errors import ConfigError
    from tubeloc.fsutil import check_not_input, check_writable
    from tubeloc.io.frames import open_source
    from tubeloc.route.build import build_route_map

    overrides = checked_overrides(args)
    # the map must not replace a file it reads (a video source, the metadata); a map written
    # into a frames folder deletes nothing and stays allowed
    inputs = (args.source, getattr(args, "metadata", None))
    check_not_input(args.out, [p for p in inputs if p is not None and not Path(p).is_dir()])
    check_writable(args.out, args.overwrite)  # fail before the work, not after
    source = open_source(args.source, source_options(args))
    method = args.method or _builder_for(split_list(args.methods), overrides)
    source = _recording(source, args)
    bar = Progress(
        len(source), "learning" if method == "fmpr" else "describing", want_progress(args)
    )
    if method != "descriptors" and args.descriptor:
        raise ConfigError(
            f"--descriptor applies to the plain map only; the {method} map stores what its "
            f"--methods need (e.g. --set fmpr.descriptor=NAME)"
        )
    with fleet(args) as executor:
        if method != "descriptors":
            route, descs = _build_with(method, source, args, overrides, bar, executor)
        else:
            descs = descriptors_for(
                split_list(args.methods),
                split_list(args.descriptor) if args.descriptor else None,
                overrides,
            )
            route = build_route_map(
                source,
                descs,
                on_frame=lambda _f: bar.update(),
                build_config={
                    "descriptors": {d.name: config_to_dict(d.config) for d in descs},
                    "overrides": overrides,
                    "source": str(args.source),
                },
                executor=executor,
            )
    bar.close()
    extra = _store_and_clean(route, source, args)
    route.save(args.out, overwrite=args.overwrite)
    size = Path(args.out).stat().st_size
    print(
        json.dumps(
            {
                "route_map": str(args.out),
                "frames": route.n_frames,
                "descriptors": [d.name for d in descs],
                "method": method,
                "keyframes": len(route.keyframes),
                "bytes": size,
                "skipped_frames": len(source.skipped),
                **extra,
            }
        )
    )
    return 0


def _builder_for(methods: list[str], overrides: dict[str, Any]) -> str:
    """The one route-map builder the matchers need (a ConfigError when they need several)."""
    from tubeloc.errors import ConfigError
    from tubeloc.match import create_matcher
    from tubeloc.route.builders import builder_of

    need = {m: builder_of(create_matcher(m, overrides)) for m in methods}
    kinds = sorted(set(need.values()))
    if len(kinds) > 1:
        raise ConfigError(
            "--methods need different route maps ("
            + ", ".join(f"{m}: {b}" for m, b in need.items())
            + "); build one map per kind (--method NAME) or give --method"
        )
    return kinds[0] if kinds else "descriptors"


# ---- scene cleaning (issue 16): the map keeps its frames; --clean stores cleaned descriptors --


def _add_clean_options(b: argparse.ArgumentParser) -> None:
    from tubeloc.clean.frames import FrameStoreConfig

    g = b.add_argument_group("reference frames and cleaning")
    g.add_argument(
        "--keep-frames",
        choices=("source", "thumbs", "off"),
        default=FrameStoreConfig.mode,
        help="what the map keeps of its frames for scene cleaning: source (8-byte digests; "
        "frames re-read from SOURCE, default), thumbs (JPEG copies in the map, ~15 kB/frame), off",
    )
    g.add_argument(
        "--frame-width",
        type=int,
        default=FrameStoreConfig.width,
        help=f"thumbnail width for --keep-frames thumbs (default {FrameStoreConfig.width})",
    )
    g.add_argument(
        "--clean",
        default=None,
        metavar="masks:DIR|persons",
        help="also store descriptors of the cleaned reference (objects inpainted) beside the raw",
    )
    g.add_argument("--clean-model", default="telea", help="inpainting model for --clean")
    g.add_argument(
        "--clean-dilate",
        type=number_in(0, MAX_DILATE, integer=True),
        default=0,
        metavar="PX",
        help="grow --clean masks",
    )


def _recording(source: Any, args: argparse.Namespace) -> Any:
    from tubeloc.clean.frames import FrameStoreConfig, record_frames

    if args.clean:  # bad --clean / --clean-model fail before the work
        from tubeloc.clean.build import parse_clean_spec
        from tubeloc.inpaint.api import check_model

        parse_clean_spec(args.clean)
        check_model(args.clean_model, "--clean-model")
    if args.keep_frames == "off" and not args.clean:
        return source
    return record_frames(source, FrameStoreConfig(args.keep_frames, args.frame_width))


def _store_and_clean(route: Any, source: Any, args: argparse.Namespace) -> dict[str, Any]:
    from tubeloc.clean.frames import RecordingSource

    extra: dict[str, Any] = {}
    if isinstance(source, RecordingSource):
        extra["frame_store"] = source.store(route)
    if args.clean:
        from tubeloc.clean.build import add_clean_descriptors

        extra["clean"] = add_clean_descriptors(
            route, source, args.clean, model=args.clean_model, dilate=args.clean_dilate
        )
    return extra


def _build_with(
    builder_name: str,
    source: Any,
    args: argparse.Namespace,
    overrides: dict[str, Any],
    bar: Any,
    executor: Any = None,
) -> tuple[Any, list[Any]]:
    """The map of another registered builder, for the ``--methods`` that declare it."""
    from tubeloc.errors import ConfigError
    from tubeloc.match import create_matcher
    from tubeloc.route.build import unique_descriptors
    from tubeloc.route.builders import builder_of, create_builder

    matchers = {m: create_matcher(m, overrides) for m in split_list(args.methods)}
    matchers = {n: m for n, m in matchers.items() if builder_of(m) == builder_name}
    if not matchers:
        raise ConfigError(
            f"--method {builder_name}: none of --methods {args.methods} uses that route map"
        )
    fleet = {} if executor is None else {"executor": executor}
    maps = create_builder(builder_name, overrides).build(
        source, matchers, on_frame=lambda _f: bar.update(), **fleet
    )
    route = maps[next(iter(matchers))]
    route.meta.setdefault("build_config", {}).update(
        {"overrides": overrides, "source": str(args.source)}
    )
    return route, unique_descriptors(d for m in matchers.values() for d in m.descriptors)


def run_info(args: argparse.Namespace) -> int:
    from tubeloc.route.routemap import RouteMap

    route = RouteMap.load(args.route)
    print(json.dumps(route.summary(), indent=2, default=str))
    return 0


def run_show(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import checked_overrides
    from tubeloc.eval import fmpr_plots
    from tubeloc.fsutil import atomic_dir
    from tubeloc.io.frames import open_source
    from tubeloc.match import create_matcher
    from tubeloc.route.fmpr.model import FmprModel
    from tubeloc.route.routemap import RouteMap

    overrides = checked_overrides(args)
    route = RouteMap.load(args.route)
    model = FmprModel.from_route_map(route)
    size = model.params.get("working_size", [640, 480])
    row_of = route.frames.row_of()
    kf_rows = [row_of[kf.frame_index] for kf in model.keyframes if kf.frame_index in row_of]
    trace: list[Any] = []
    if args.query:
        matcher = create_matcher(
            args.method,
            {**overrides, args.method: {**overrides.get(args.method, {}), "trace": True}},
        )
        matcher.reset(route)
        for frame in open_source(args.query):
            matcher.step(frame.image)
        trace = list(matcher.trace)
    written = []
    with atomic_dir(args.out, overwrite=args.overwrite) as tmp:
        written.append(
            fmpr_plots.motion_curve(
                tmp / "motion.png", model, route.frames.motion, keyframe_frames=kf_rows
            )
        )
        written.append(fmpr_plots.theta_plot(tmp / "theta.png", model))
        for kf in model.keyframes[: args.max_keyframes]:
            written.append(fmpr_plots.keyframe_overlay(tmp / f"keyframe_{kf.id:03d}.png", kf, size))
        if trace:
            mcl = fmpr_plots.mcl_curves(tmp / "mcl.png", trace, max_keyframes=args.max_keyframes)
            if mcl is not None:
                written.append(mcl)
    print(
        json.dumps(
            {
                "out": str(args.out),
                "files": [p.name for p in written],
                "keyframes": len(model.keyframes),
            }
        )
    )
    return 0


# ---- experiences (issue 14): map add / map remove-experience --------------------------------


def _register_experiences(msub: Any, common: argparse.ArgumentParser) -> None:
    from tubeloc.io.groundtruth import FORMATS

    a = msub.add_parser(
        "add",
        parents=[common],
        help="append a traversal of the route as a new experience of its places",
        description="Build TRAVERSAL like the map (same builder and settings) and append it as "
        "a new experience; every matcher then uses all experiences of a place. With --gt its "
        "frames are placed by the ground truth; without, by localizing it against the map "
        "(frames below the confidence floor get no place, or new places with --new-places). "
        "The map file is rewritten atomically: it holds the old or the new experiences, never "
        "a mix.",
    )
    a.add_argument("route", type=Path, help="route map to extend (.tlmap)")
    a.add_argument("traversal", help="video file or image folder of the new traversal")
    a.add_argument(
        "--gt",
        default=None,
        help="synchronized | FILE: where the traversal's frames are (queries: its frames, "
        "references: the map's places); default: localize it",
    )
    a.add_argument("--gt-kind", default="auto", choices=("auto", *FORMATS))
    a.add_argument(
        "--align-method",
        default=None,
        help="matcher that localizes the traversal without --gt (default: fmpr on an FMPR map, "
        "tubing on a plain map)",
    )
    a.add_argument(
        "--min-confidence",
        type=float,
        default=None,
        help="frames localized below this score get no place (default: the aligning matcher's "
        "floor, 0.7 for fmpr; 0 for matchers whose score is not a probability)",
    )
    a.add_argument(
        "--new-places",
        action="store_true",
        help="store the frames localized below the floor as new places (never done silently)",
    )
    a.add_argument("--name", default=None, help="experience name (default: the traversal's name)")
    a.add_argument(
        "--condition",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a condition label of the experience, e.g. light=night (repeatable)",
    )
    a.add_argument(
        "-o", "--out", type=Path, default=None, help="write the result here instead of ROUTE"
    )
    add_source_options(a)
    add_fleet_option(a)
    a.set_defaults(func=run_add)
    r = msub.add_parser(
        "remove-experience",
        parents=[common],
        help="drop one later experience from a route map (atomically)",
    )
    r.add_argument("route", type=Path, help="route map file")
    r.add_argument("experience", type=int, help="experience id (map info lists them; not 0)")
    r.add_argument(
        "-o", "--out", type=Path, default=None, help="write the result here instead of ROUTE"
    )
    r.set_defaults(func=run_remove_experience)


def parse_conditions(items: list[str]) -> dict[str, str]:
    """``["light=night", ...]`` → ``{"light": "night"}``; ConfigError for an item without ``=``."""
    from tubeloc.errors import ConfigError

    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--condition {item!r}: expected KEY=VALUE, e.g. light=night")
        out[key.strip()] = value.strip()
    return out


def run_add(args: argparse.Namespace) -> int:
    from tubeloc.cli.common import (
        Progress,
        checked_overrides,
        fleet,
        source_options,
        want_progress,
    )
    from tubeloc.errors import ConfigError
    from tubeloc.io.frames import open_source
    from tubeloc.route.routemap import RouteMap

    overrides = checked_overrides(args)
    if args.min_confidence is not None and not 0.0 <= args.min_confidence <= 1.0:
        raise ConfigError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    conditions = parse_conditions(args.condition)
    route = RouteMap.load(args.route)
    source = open_source(args.traversal, source_options(args))
    bar = Progress(len(source), "describing", want_progress(args))
    from tubeloc.match.experiences import add_traversal

    with fleet(args) as executor:
        _exp, summary = add_traversal(
            route,
            source,
            gt=args.gt,
            gt_kind=args.gt_kind,
            align_method=args.align_method,
            min_confidence=args.min_confidence,
            new_places=args.new_places,
            name=args.name,
            conditions=conditions,
            overrides=overrides,
            on_frame=lambda _f: bar.update(),
            executor=executor,
        )
    bar.close()
    out = args.out or args.route
    route.save(out, overwrite=args.out is None or args.overwrite)
    print(json.dumps({"route_map": str(out), **summary, "experiences": route.n_experiences}))
    return 0


def run_remove_experience(args: argparse.Namespace) -> int:
    from tubeloc.route.routemap import RouteMap

    route = RouteMap.load(args.route)
    exp = route.remove_experience(args.experience)
    out = args.out or args.route
    route.save(out, overwrite=args.out is None or args.overwrite)
    print(
        json.dumps(
            {
                "route_map": str(out),
                "removed": exp.id,
                "name": exp.name,
                "experiences": route.n_experiences,
            }
        )
    )
    return 0
