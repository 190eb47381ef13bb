"""Route maps: the file format and offline route learning."""

from tubeloc.route.routemap import (
    MOTION_TYPES,
    SCHEMA_VERSION,
    DescriptorSet,
    FrameTable,
    KeyFrame,
    RouteMap,
)

__all__ = ["MOTION_TYPES", "SCHEMA_VERSION", "DescriptorSet", "FrameTable", "KeyFrame", "RouteMap"]
