"""Online matchers (registry ``MATCHERS``) behind the streaming protocol of :mod:`.base`.

``create_matcher(name, overrides)`` builds a matcher and the descriptor it runs on: the matcher's
``descriptor`` key names a registered descriptor, whose own settings come from the ``overrides``
namespace of that descriptor's name (``--set seqslam.descriptor=hog --set hog.cell=8``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from tubeloc.describe import DESCRIPTORS
from tubeloc.match.base import Match, Matcher, MatcherBase, match_all, run_matcher, top_k
from tubeloc.registry import Registry

MATCHERS: Registry[Any] = Registry("matcher")

#: The recommended matcher: what ``tubeloc localize``, ``tubeloc eval`` and ``tubeloc map build``
#: use without ``--method(s)`` (the measurements behind it: README "Which method when",
#: docs/results.md §8).
RECOMMENDED = "fmpr"

# Built-in matchers register themselves on import (explicit list, no scanning).
from tubeloc.match import ablem as _ablem  # noqa: E402,F401
from tubeloc.match import fmpr as _fmpr  # noqa: E402,F401
from tubeloc.match import nn as _nn  # noqa: E402,F401
from tubeloc.match import seqslam as _seqslam  # noqa: E402,F401
from tubeloc.match import tubing as _tubing  # noqa: E402,F401


def default_min_confidence(config: Any) -> float:
    """The confidence below which a matcher's answer counts as "unknown" by default: its
    config's ``min_confidence`` when its score is a probability, else 0 (keep every answer)."""
    value = getattr(config, "min_confidence", None)
    probability = getattr(config, "score", "belief") == "belief"
    return float(value) if value is not None and probability else 0.0


def create_matcher(name: str, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Any:
    """Instantiate matcher ``name`` with ``overrides[name]`` and its descriptor's overrides.

    Raises:
        ConfigError: unknown matcher/descriptor name or config key (lists the valid ones).
    """
    overrides = overrides or {}
    config = MATCHERS.make_config(name, overrides.get(name, {}))
    entry = MATCHERS.entry(name)
    desc_name = getattr(config, "descriptor", None)
    if desc_name is None:
        return entry.cls(config)
    descriptor = DESCRIPTORS.create(desc_name, **dict(overrides.get(desc_name, {})))
    return entry.cls(config, descriptor)


__all__ = [
    "MATCHERS",
    "RECOMMENDED",
    "Match",
    "Matcher",
    "MatcherBase",
    "create_matcher",
    "default_min_confidence",
    "match_all",
    "run_matcher",
    "top_k",
]
