"""FMPR offline route learning (``fmpr.md`` §2–§6), one module per part.

* :mod:`.config` — :class:`FmprBuildConfig`, the settings of ``map build --method fmpr``;
* :mod:`.build` — :func:`build_fmpr_map` / :func:`learn_route`: the single decoding pass and
  the read-back of the key frames;
* :mod:`.motion` — motion types (§2): ``d_i``, thresholds, labels, the motion region;
* :mod:`.keyframes` — potential key frames and their evaluation (§4–§5, ``θ_p``, k-means);
* :mod:`.patches` — HOG feature patches of the key frames (§6: local, global and mixed
  effectiveness, the cut, grouping, offline shifts);
* :mod:`.model` — :class:`FmprModel`: what the map stores and the online matcher
  (:mod:`tubeloc.match.fmpr`) reads back.
"""

from tubeloc.route.fmpr.build import STAGES, LearnedRoute, build_fmpr_map, learn_route
from tubeloc.route.fmpr.config import FmprBuildConfig
from tubeloc.route.fmpr.model import FmprModel, KeyFrameModel, Patch

__all__ = [
    "STAGES",
    "FmprBuildConfig",
    "FmprModel",
    "KeyFrameModel",
    "LearnedRoute",
    "Patch",
    "build_fmpr_map",
    "learn_route",
]
