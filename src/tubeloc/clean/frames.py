"""Route maps that can show their frames: the reference frame behind a match.

A route map holds descriptors, not images. Scene cleaning needs the matched reference frame
itself (to compare with and to fill from), so :func:`record_frames` wraps the reference source
of ``tubeloc map build`` and keeps, per frame of the map, one of:

* ``mode = "source"`` (the default): a 64-bit BLAKE2b digest of the decoded colour frame
  (8 bytes per frame: 8 MB for 10^6 frames) and the source's description; the frames are
  re-read from the recorded source when needed, and a frame whose digest differs (the source
  was changed or replaced) is a :class:`~tubeloc.errors.DataError`, as is a source that is gone;
* ``mode = "thumbs"``: a JPEG copy at a working width (``width`` px, quality ``quality``) in the
  map itself (about 12–20 kB per frame at 320 × 240: 12–20 GB for 10^6 frames, hence off by
  default), so the map is self-contained;
* ``mode = "off"``: nothing (cleaning with ``--mapdiff`` / ``--model reference`` refuses the map).

Storage uses only the map's named arrays (``RouteMap.arrays``), so maps with frames load with
every reader of schema version 1, and a map without them is unchanged:

* ``frame_store/digest`` — ``(n, 8) uint8``, row-aligned with the frames table;
* ``frame_store/jpeg`` — ``(total,) uint8`` concatenated JPEG files, ``frame_store/offsets`` —
  ``(n + 1,) int64`` where frame row ``i`` is ``jpeg[offsets[i]:offsets[i + 1]]``;
* ``frame_store/masks`` (optional, from ``map build --clean``): ``(total,) uint8`` PNG masks of the
  reference's own objects and ``frame_store/mask_offsets`` (an empty entry = no object);
* ``meta["frame_store"]`` — ``{"mode", "digest": "blake2b-64 of the decoded BGR frame",
  "source": {path, kind, start, stop, step, resize}, "width", "quality"}``.
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from tubeloc import imagefile
from tubeloc.errors import ConfigError, DataError
from tubeloc.io.frames import Frame, FrameSource, SourceOptions

__all__ = [
    "FrameStoreConfig",
    "RecordingSource",
    "ReferenceFrames",
    "frame_digest",
    "record_frames",
    "store_masks",
]

log = logging.getLogger(__name__)

MODES = ("off", "source", "thumbs")


@dataclass(frozen=True)
class FrameStoreConfig:
    """What a route map keeps of its reference frames (module docstring)."""

    mode: Literal["off", "source", "thumbs"] = "source"  # digests only (8 B/frame) by default
    width: int = 320  # thumbnail width in px (height by aspect); mapdiff works at 320
    quality: int = 90  # thumbnail JPEG quality

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"frame store mode {self.mode!r} is not one of {', '.join(MODES)}")
        if self.width < 16:
            raise ConfigError(f"frame store width must be >= 16, got {self.width}")
        if not 1 <= self.quality <= 100:
            raise ConfigError(f"frame store quality must be in 1..100, got {self.quality}")


def frame_digest(image: np.ndarray) -> np.ndarray:
    """``(8,) uint8`` BLAKE2b-64 digest of a decoded frame (its shape is hashed too)."""
    h = hashlib.blake2b(digest_size=8)
    h.update(np.asarray(image.shape, np.int64).tobytes())
    h.update(np.ascontiguousarray(image).tobytes())
    return np.frombuffer(h.digest(), np.uint8).copy()


def _thumbnail(image: np.ndarray, width: int) -> np.ndarray:
    h, w = image.shape[:2]
    if w <= width:
        return image
    height = max(2, round(h * width / w))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


class RecordingSource(FrameSource):
    """A colour source read once for the map builder: frames go on as luma (what the builders
    use), their digests and thumbnails are kept for :meth:`store`.

    Args:
        inner: the reference source opened with ``luma=False``.
        config: what to keep.
        luma: the same source opened as luma, read in step with ``inner``: its frames are the
            ones passed on, so that a map built through the recording holds the descriptors of
            the luma frames every other path reads (an image folder decodes luma straight from
            the file, which differs by a grey level or two from converting the decoded colour
            frame; a query is read that way). ``None``: the colour frame converted.
    """

    def __init__(
        self, inner: FrameSource, config: FrameStoreConfig, luma: FrameSource | None = None
    ) -> None:
        super().__init__(inner.name, replace(inner.opts, luma=True))
        self.kind = inner.kind
        self.inner = inner
        self.luma = luma
        self.config = config
        self.skipped = inner.skipped
        self.digests: dict[int, np.ndarray] = {}
        self.jpegs: dict[int, bytes] = {}

    def _available(self) -> int | None:
        return self.inner.total

    def frame_name(self, index: int) -> str:
        return self.inner.frame_name(index)

    def __iter__(self) -> Iterator[Frame]:
        from tubeloc.imageops import to_luma

        lumas = iter(self.luma) if self.luma is not None else None
        for frame in self.inner:
            colour = frame.image
            if colour.ndim == 2:
                colour = cv2.cvtColor(colour, cv2.COLOR_GRAY2BGR)
            if self.config.mode != "off":
                self.digests[frame.index] = frame_digest(colour)
            if self.config.mode == "thumbs":
                ok, buf = cv2.imencode(
                    ".jpg",
                    _thumbnail(colour, self.config.width),
                    [cv2.IMWRITE_JPEG_QUALITY, self.config.quality],
                )
                if not ok:
                    raise DataError(f"{self.name}: cannot encode frame {frame.index} as JPEG")
                self.jpegs[frame.index] = bytes(buf.tobytes())
            if lumas is None:
                image = to_luma(colour)
            else:
                luma = next(lumas, None)
                if luma is None or luma.index != frame.index:
                    raise DataError(
                        f"{self.name}: frame {frame.index} reads in colour but not as luma"
                    )
                image = luma.image
            yield replace(frame, image=np.ascontiguousarray(image))

    def read(self, index: int) -> Frame:
        from tubeloc.imageops import to_luma

        if self.luma is not None:
            return self.luma.read(index)
        frame = self.inner.read(index)
        image = frame.image
        return replace(frame, image=to_luma(image) if image.ndim == 3 else image)

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def store(self, route: Any) -> dict[str, Any]:
        """Write what was recorded into ``route`` (a :class:`~tubeloc.route.routemap.RouteMap`)
        for the frames of its frames table; returns ``{"mode", "bytes_per_frame"}``.

        Raises:
            DataError: a frame of the map was not seen while recording.
        """
        cfg = self.config
        if cfg.mode == "off":
            route.meta["frame_store"] = {"mode": "off"}
            return {"mode": "off", "bytes_per_frame": 0.0}
        rows = route.frames.frame_index.tolist()
        missing = [i for i in rows if i not in self.digests]
        if missing:
            raise DataError(f"{self.name}: frame {missing[0]} of the map was not recorded")
        route.arrays["frame_store/digest"] = np.stack([self.digests[i] for i in rows])
        source = self.inner.describe()
        path = Path(self.inner.name)
        source["path"] = str(path.resolve()) if path.exists() else self.inner.name
        source["given"] = self.inner.name
        meta: dict[str, Any] = {
            "mode": cfg.mode,
            "digest": "blake2b-64 of the decoded BGR frame",
            "source": source,
        }
        n_bytes = 8 * len(rows)
        if cfg.mode == "thumbs":
            blobs = [self.jpegs[i] for i in rows]
            offsets = np.zeros(len(blobs) + 1, np.int64)
            offsets[1:] = np.cumsum([len(b) for b in blobs])
            route.arrays["frame_store/jpeg"] = np.frombuffer(b"".join(blobs), np.uint8).copy()
            route.arrays["frame_store/offsets"] = offsets
            meta.update(width=cfg.width, quality=cfg.quality)
            n_bytes += int(offsets[-1]) + 8 * len(offsets)
        route.meta["frame_store"] = meta
        per_frame = n_bytes / max(len(rows), 1)
        log.info("frame store %s: %.0f bytes per frame", cfg.mode, per_frame)
        return {"mode": cfg.mode, "bytes_per_frame": round(per_frame, 1)}


def record_frames(source: FrameSource, config: FrameStoreConfig | None = None) -> RecordingSource:
    """Re-open ``source``'s frames in colour and record them while a builder reads them.

    ``source`` must be a folder or video source (its path is re-opened); an in-memory source is
    wrapped as it is (its frames are kept only as thumbnails or digests).
    """
    from tubeloc.io.frames import ArraySource, open_source

    config = config or FrameStoreConfig()
    opts = replace(source.opts, luma=False)
    if isinstance(source, ArraySource):  # its luma frames are the colour ones converted
        inner: FrameSource = ArraySource(source.frames, opts, source.name)
        inner.attach_metadata(source._meta)
        return RecordingSource(inner, config)
    inner = open_source(source.name, opts)
    luma = source if source.opts.luma else open_source(source.name, replace(source.opts, luma=True))
    return RecordingSource(inner, config, luma)


def store_masks(route: Any, masks: dict[int, np.ndarray]) -> None:
    """Keep masks of the reference's own objects (``frame index -> bool (h, w)``) in ``route``
    as PNG files in ``frame_store/masks`` (frames without a mask get an empty entry)."""
    rows = route.frames.frame_index.tolist()
    blobs = []
    for i in rows:
        m = masks.get(int(i))
        if m is None or not m.any():
            blobs.append(b"")
            continue
        ok, buf = cv2.imencode(".png", m.astype(np.uint8) * 255)
        if not ok:
            raise DataError(f"cannot encode the mask of reference frame {i}")
        blobs.append(bytes(buf.tobytes()))
    offsets = np.zeros(len(blobs) + 1, np.int64)
    offsets[1:] = np.cumsum([len(b) for b in blobs])
    route.arrays["frame_store/masks"] = np.frombuffer(b"".join(blobs), np.uint8).copy()
    route.arrays["frame_store/mask_offsets"] = offsets


class ReferenceFrames:
    """The reference frames of a route map, by original frame index (BGR ``uint8``).

    ``frames[index]`` decodes a stored thumbnail or re-reads (and checks) the recorded source;
    :meth:`mask` gives the reference's own object mask where the map stores one. A few recently
    used frames are cached (a journey asks for neighbouring frames again and again).

    Args:
        route: the route map.
        source: where to re-read frames from instead of the recorded path (a moved folder).
        cache: frames kept decoded.

    Raises:
        DataError: the map keeps no frames, or its source is missing.
    """

    def __init__(self, route: Any, source: str | Path | None = None, cache: int = 16) -> None:
        self.route = route
        self.meta = dict(route.meta.get("frame_store") or {"mode": "off"})
        self.mode = self.meta.get("mode", "off")
        self._row = route.frames.row_of()
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._size = cache
        self._source: FrameSource | None = None
        self._source_path = source
        arrays = route.arrays
        if self.mode == "thumbs":
            self._jpeg = arrays.get("frame_store/jpeg")
            self._offsets = arrays.get("frame_store/offsets")
            if self._jpeg is None or self._offsets is None:
                raise DataError("route map says it stores thumbnails but holds none")
        elif self.mode == "source":
            self._digest = arrays.get("frame_store/digest")
            if self._digest is None or len(self._digest) != route.n_frames:
                raise DataError("route map says it re-reads its source but holds no digests")
        else:
            raise DataError(
                "route map keeps no reference frames (built with --keep-frames off or by an "
                "older tubeloc); rebuild it with 'tubeloc map build --keep-frames source' "
                "(or 'thumbs') to clean with it"
            )
        self._masks = arrays.get("frame_store/masks")
        self._mask_offsets = arrays.get("frame_store/mask_offsets")

    @property
    def has_masks(self) -> bool:
        return self._masks is not None

    def _open(self) -> FrameSource:
        if self._source is None:
            from tubeloc.io.frames import open_source

            info = self.meta.get("source") or {}
            candidates = (
                [Path(self._source_path)]
                if self._source_path is not None
                else [Path(info.get("path", "")), Path(info.get("given", ""))]
            )
            path = next((p for p in candidates if str(p) and p.exists()), None)
            if path is None:
                raise DataError(
                    f"the route map's reference source {candidates[0]} is gone; give its new "
                    f"place (--reference-source) or rebuild the map with --keep-frames thumbs"
                )
            resize = info.get("resize")
            opts = SourceOptions(luma=False, resize=tuple(resize) if resize else None)
            self._source = open_source(path, opts)
        return self._source

    def __contains__(self, index: int) -> bool:
        return int(index) in self._row

    def __getitem__(self, index: int) -> np.ndarray:
        index = int(index)
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        row = self._row.get(index)
        if row is None:
            raise DataError(f"reference frame {index} is not in the route map")
        if self.mode == "thumbs":
            a, b = int(self._offsets[row]), int(self._offsets[row + 1])
            try:  # checked decode: a cut or damaged stored JPEG is an error, never grey
                image = imagefile.decode(self._jpeg[a:b].tobytes(), cv2.IMREAD_COLOR)
            except imagefile.ImageFault as exc:
                raise DataError(
                    f"route map thumbnail of reference frame {index} is damaged ({exc})"
                ) from None
        else:
            frame = self._open().read(index)
            image = frame.image
            if image.ndim == 2:
                image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
            if not np.array_equal(frame_digest(image), self._digest[row]):
                raise DataError(
                    f"reference frame {index} of {self._open().name} is not the frame the map "
                    f"was built from (digest differs): the source was changed; rebuild the map"
                )
        self._cache[index] = image
        if len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return image

    def mask(self, index: int, shape: tuple[int, int] | None = None) -> np.ndarray | None:
        """The reference's own object mask of frame ``index`` (``bool``, at ``shape`` if given),
        or ``None`` when the map stores none for it."""
        if self._masks is None or self._mask_offsets is None:
            return None
        row = self._row.get(int(index))
        if row is None:
            return None
        a, b = int(self._mask_offsets[row]), int(self._mask_offsets[row + 1])
        if a == b:
            return None
        try:
            m = imagefile.decode(self._masks[a:b].tobytes(), cv2.IMREAD_GRAYSCALE)
        except imagefile.ImageFault as exc:
            raise DataError(
                f"route map mask of reference frame {index} is damaged ({exc})"
            ) from None
        if shape is not None and m.shape != shape:
            m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        return m > 127
