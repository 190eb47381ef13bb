"""Synthetic street routes and the speed-profile resampler for real traversals.

* :func:`write_dataset` / :func:`generate_route` — a seeded street (:mod:`.world`) rendered by a
  vectorized ray caster (:mod:`.render`) along a speed profile (:mod:`.profiles`) under day, dusk
  or night conditions (:mod:`.conditions`) with traversal-specific vehicles and pedestrians
  (:mod:`.occluders`), written as a dataset folder with exact ground truth and a manifest.
* :func:`resample_traversal` — a real query traversal replayed at another speed (frames dropped
  and repeated along a profile, e.g. a real Nordland log with its stops), ground truth rewritten.
* :func:`tiny_dataset` — a tiny dataset for tests, built in about a second.

Importing this package renders nothing and reads no files.
"""

from tubeloc.synth.conditions import ConditionConfig
from tubeloc.synth.occluders import OccluderConfig
from tubeloc.synth.profiles import (
    Motion,
    ProfileConfig,
    SpeedLog,
    make_motion,
    parse_profile_spec,
    read_speed_log,
)
from tubeloc.synth.resample import ResampleResult, resample_traversal, source_indices
from tubeloc.synth.route import (
    PRESETS,
    Route,
    SynthConfig,
    TraversalConfig,
    apply_overrides,
    generate_route,
    nearest_reference,
    preset,
    tiny_dataset,
    write_dataset,
)
from tubeloc.synth.world import WorldConfig

__all__ = [
    "PRESETS",
    "ConditionConfig",
    "Motion",
    "OccluderConfig",
    "ProfileConfig",
    "ResampleResult",
    "Route",
    "SpeedLog",
    "SynthConfig",
    "TraversalConfig",
    "WorldConfig",
    "apply_overrides",
    "generate_route",
    "make_motion",
    "nearest_reference",
    "parse_profile_spec",
    "preset",
    "read_speed_log",
    "resample_traversal",
    "source_indices",
    "tiny_dataset",
    "write_dataset",
]
