"""Scene cleaning in the loop: a route map's own frames remove what a query adds.

* :mod:`.frames` — route maps that show their frames (digests + re-read source, or JPEG
  thumbnails in the map) and the reference's own object masks;
* :mod:`.align` — aligning a matched reference frame to a query (homography + dense flow);
* :mod:`.mapdiff` — map-difference masks (what differs after alignment; temporal consistency);
* :mod:`.fill` — reference-guided completion (paste, harmonize, fall back, refine);
* :mod:`.stream` — the streaming cleaner, localization with cleaning before it, and the
  cleaned reference descriptors of a map;
* :mod:`.build` — cleaning the reference while building a map (``map build --clean``).

Layering: ``clean`` sits beside ``eval``: it uses ``match``, ``route``, ``describe``, ``io`` and
``inpaint``; nothing below imports it. Importing it reads no file.
"""

from tubeloc.clean.align import AlignConfig, align
from tubeloc.clean.fill import ReferenceFill, ReferenceFillConfig, fill_alignment, reference_fill
from tubeloc.clean.frames import FrameStoreConfig, ReferenceFrames, record_frames
from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker, map_difference
from tubeloc.clean.stream import SceneCleaner, localize_cleaned, use_clean_descriptors

__all__ = [
    "AlignConfig",
    "FrameStoreConfig",
    "MapDiffConfig",
    "MapDiffMasker",
    "ReferenceFill",
    "ReferenceFillConfig",
    "ReferenceFrames",
    "SceneCleaner",
    "align",
    "fill_alignment",
    "localize_cleaned",
    "map_difference",
    "record_frames",
    "reference_fill",
    "use_clean_descriptors",
]
