"""Training worlds for the learned map-difference mask (issue 16, docs/results.md §16.6).

Renders ``--worlds`` synthetic busy streets (the ``occluded`` preset's occluder density) with
**dataset seeds 1001, 1002, ...** — the evaluation data of ``benchmarks/clean_quality.py`` is the
``occluded`` preset with dataset seed 0 (its default), so no world, traversal or occluder draw
is shared — each with a day map and day, dusk and night queries whose traversal seeds, sun,
speed profile and lateral offset differ from the evaluation's (seeds 31-33 against 21-22).

Usage::

    python benchmarks/mapdiff_train_data.py --out out/mdtrain --worlds 4 --length 60
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

FIRST_SEED = 1001  # clean_quality.py renders dataset seed 0: disjoint worlds


def world_config(length: float, k: int):  # type: ignore[no-untyped-def]
    from tubeloc.synth.conditions import ConditionConfig
    from tubeloc.synth.route import ProfileConfig, TraversalConfig, preset

    base = preset("occluded")
    busy = base.traversals[0].occluders
    sun = (-70.0, -30.0, 40.0, 75.0)[k % 4]
    off = (0.35, -0.3, 0.15, -0.4)[k % 4]
    queries = (
        TraversalConfig(
            "day",
            ConditionConfig(
                time="day", sun_azimuth_deg=sun, sun_elevation_deg=25.0 + 5 * k, cloud_cover=0.4
            ),
            ProfileConfig("varying", speed=8.0 + 0.4 * k, variation=0.3),
            busy,
            lateral_offset=off,
            seed=31,
        ),
        TraversalConfig(
            "dusk",
            ConditionConfig(time="dusk"),
            ProfileConfig("stops", speed=7.0 + 0.3 * k, n_stops=1, n_dead_slow=1),
            busy,
            lateral_offset=-off,
            seed=32,
        ),
        TraversalConfig(
            "night",
            ConditionConfig(time="night"),
            ProfileConfig("varying", speed=8.0, variation=0.2),
            busy,
            lateral_offset=off / 2,
            seed=33,
        ),
    )
    return dataclasses.replace(base, length=length, traversals=(base.traversals[0], *queries))


def main(argv: list[str] | None = None) -> int:
    from tubeloc.synth.route import write_dataset

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--worlds", type=int, default=4)
    p.add_argument("--length", type=float, default=60.0)
    args = p.parse_args(argv)
    for k in range(args.worlds):
        seed = FIRST_SEED + k
        dest = args.out / f"world{seed}"
        if (dest / "manifest.toml").is_file():
            continue
        t0 = time.perf_counter()
        write_dataset(world_config(args.length, k), dest, seed=seed)
        print(f"world {seed}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
