"""Frame sources: video files, ordered image folders, in-memory arrays.

Every source yields :class:`Frame` records one at a time (never all decoded up front), with the
frame's *original index* in its source (position in the natural-sorted folder, or frame number of
the video), so results and ground truth always speak of the same frame whatever ``start``,
``stop`` and ``step`` select. Options (:class:`SourceOptions`):

* ``start``/``stop``/``step`` — select original indices ``range(start, stop, step)``;
* ``luma`` — convert to the Y channel (``uint8 (h, w)``; BT.601 weights, OpenCV's BGR→GRAY);
* ``resize`` — ``(width, height)`` working size (``INTER_AREA`` when shrinking);
* ``on_error`` — ``"raise"`` (default: a :class:`DataError` naming file and frame) or ``"skip"``
  (the frame is left out and recorded in ``source.skipped``);
* ``metadata`` — a CSV ``frame,timestamp,lat,lon[,x,y]`` attached to the frames (see
  :mod:`tubeloc.io.metadata`).

Frames of one folder must all have the same size (a mixed folder is refused, naming both sizes).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tubeloc.errors import DataError

log = logging.getLogger(__name__)

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")


@dataclass(frozen=True)
class Frame:
    """One frame of a source.

    Attributes:
        index: original index in the source.
        image: ``(h, w) uint8`` luma, or ``(h, w, 3) uint8`` BGR when ``luma=False``.
        name: file name (folders), ``"<video>#<index>"`` (videos) or ``"frame <index>"`` (arrays).
        timestamp: seconds (from metadata, or the video's clock), NaN when unknown.
        lat, lon: degrees, NaN when unknown.
        extra: other metadata columns (e.g. metric ``x``, ``y``).
    """

    index: int
    image: np.ndarray
    name: str
    timestamp: float = math.nan
    lat: float = math.nan
    lon: float = math.nan
    extra: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SourceOptions:
    """Options shared by all sources (see module docstring)."""

    start: int = 0  # first original index to yield
    stop: int | None = None  # one past the last original index (None = to the end)
    step: int = 1  # yield every step-th frame
    luma: bool = True  # Y channel only (all tubeloc methods work on luma, fmpr.md)
    resize: tuple[int, int] | None = None  # (width, height) working size; None = as recorded
    on_error: Literal["raise", "skip"] = "raise"  # unreadable frame: fail, or skip and report
    metadata: str | None = None  # CSV frame,timestamp,lat,lon[,x,y]

    def __post_init__(self) -> None:
        if self.start < 0:
            raise ValueError(f"start must be >= 0, got {self.start}")
        if self.stop is not None and self.stop < self.start:
            raise ValueError(f"stop ({self.stop}) is before start ({self.start})")
        if self.step < 1:
            raise ValueError(f"step must be >= 1, got {self.step}")
        if self.resize is not None:
            if len(self.resize) != 2 or min(self.resize) < 1:
                raise ValueError(f"resize must be (width, height) > 0, got {self.resize}")
            from tubeloc.limits import check_work_size

            check_work_size(*self.resize, "resize")  # TUBELOC_MAX_WORK_PIXELS
        if self.on_error not in ("raise", "skip"):
            raise ValueError(f"on_error must be 'raise' or 'skip', got {self.on_error!r}")


def natural_key(name: str) -> tuple[Any, ...]:
    """Sort key so that ``img2.png`` < ``img10.png``."""
    parts = re.split(r"(\d+)", name)
    key = tuple((0, int(p), "") if p.isdigit() else (1, 0, p.lower()) for p in parts)
    return (key, name)  # case-insensitive first; the exact name breaks ties


def _convert(image: np.ndarray, opts: SourceOptions) -> np.ndarray:
    import cv2

    from tubeloc.imageops import resize_to, to_luma

    img = image
    if opts.luma and img.ndim == 3:
        img = to_luma(img)
    elif not opts.luma and img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        elif np.issubdtype(img.dtype, np.floating):
            img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
        else:
            img = np.clip(img, 0, 255).astype(np.uint8)
    if opts.resize is not None:
        img = resize_to(img, opts.resize)
    return np.ascontiguousarray(img)


class FrameSource:
    """Base of all sources: iteration, selection, metadata, skip reporting."""

    kind = "source"

    def __init__(self, name: str, opts: SourceOptions) -> None:
        self.name = name
        self.opts = opts
        self.skipped: list[tuple[int, str]] = []
        self._meta: dict[int, dict[str, float]] = {}

    # ---- to implement ---------------------------------------------------------------------
    def _available(self) -> int | None:
        """Number of frames in the whole source (None if unknown); read it as :attr:`total`."""
        raise NotImplementedError

    def _iter_raw(self, indices: range) -> Iterator[tuple[int, np.ndarray | None, str, str]]:
        """Yield ``(index, image or None, name, error message)`` for the selected indices."""
        raise NotImplementedError

    def frame_name(self, index: int) -> str:
        return f"frame {index}"

    # ---- public ---------------------------------------------------------------------------
    @property
    def total(self) -> int | None:
        """Frames in the *whole* source, ignoring ``start``/``stop``/``step``; ``None`` when the
        container does not say (some video files). Ground truth covers this many frames."""
        return self._available()

    def require_total(self, purpose: str = "cannot check the ground truth size") -> int:
        """:attr:`total`, or a :class:`DataError` ``"NAME: frame count unknown; {purpose}"``."""
        n = self.total
        if n is None:
            raise DataError(f"{self.name}: frame count unknown; {purpose}")
        return n

    @property
    def indices(self) -> range:
        """Original indices this source will yield (before skips)."""
        total = self.total
        stop = self.opts.stop if self.opts.stop is not None else total
        if stop is None:
            stop = 2**62
        if total is not None:
            stop = min(stop, total)
        return range(self.opts.start, max(self.opts.start, stop), self.opts.step)

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self) -> Iterator[Frame]:
        first_shape: tuple[int, ...] | None = None
        first_name = ""
        for index, image, name, error in self._iter_raw(self.indices):
            if image is None:
                msg = f"{self.name}: frame {index} ({name}) unreadable: {error}"
                if self.opts.on_error == "skip":
                    log.warning("%s (skipped)", msg)
                    self.skipped.append((index, error))
                    continue
                raise DataError(msg)
            if first_shape is None:
                first_shape, first_name = image.shape[:2], name
            elif image.shape[:2] != first_shape:
                msg = (
                    f"{self.name}: frame {index} ({name}) is {image.shape[1]}x{image.shape[0]} "
                    f"but {first_name} is {first_shape[1]}x{first_shape[0]}; all frames of a "
                    f"traversal must have one size"
                )
                if self.opts.on_error == "skip":
                    log.warning("%s (skipped)", msg)
                    self.skipped.append((index, "size differs"))
                    continue
                raise DataError(msg)
            yield self._frame(index, _convert(image, self.opts), name)

    def read(self, index: int) -> Frame:
        """Random access to one original index (for example pairs in reports)."""
        for i, image, name, error in self._iter_raw(range(index, index + 1)):
            if image is None:
                raise DataError(f"{self.name}: frame {i} ({name}) unreadable: {error}")
            return self._frame(i, _convert(image, self.opts), name)
        raise DataError(f"{self.name}: no frame {index}")

    def names(self) -> list[str]:
        return [self.frame_name(i) for i in self.indices]

    def attach_metadata(self, table: dict[int, dict[str, float]]) -> None:
        self._meta = table

    def _frame(self, index: int, image: np.ndarray, name: str) -> Frame:
        meta = self._meta.get(index, {})
        extra = {k: v for k, v in meta.items() if k not in ("timestamp", "lat", "lon")}
        ts = meta.get("timestamp", self._native_timestamp(index))
        return Frame(
            index, image, name, ts, meta.get("lat", math.nan), meta.get("lon", math.nan), extra
        )

    def _native_timestamp(self, index: int) -> float:
        return math.nan

    def describe(self) -> dict[str, Any]:
        """JSON-friendly description for reports and route maps."""
        return {
            "kind": self.kind,
            "name": self.name,
            "frames": len(self),
            "start": self.opts.start,
            "stop": self.opts.stop,
            "step": self.opts.step,
            "resize": list(self.opts.resize) if self.opts.resize else None,
        }


class FolderSource(FrameSource):
    """An image folder in natural sort order (``img2`` before ``img10``)."""

    kind = "folder"

    def __init__(self, path: Path, opts: SourceOptions) -> None:
        super().__init__(str(path), opts)
        if not path.is_dir():
            raise DataError(f"image folder not found: {path}")
        try:
            files = [
                p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()
            ]
        except OSError as exc:
            raise DataError(f"{path}: cannot list folder ({exc.strerror})") from None
        if not files:
            raise DataError(f"{path}: no images found (looked for {', '.join(IMAGE_EXTENSIONS)})")
        self.files = sorted(files, key=lambda p: natural_key(p.name))
        self.path = path

    def _available(self) -> int:
        return len(self.files)

    def frame_name(self, index: int) -> str:
        return self.files[index].name

    def _iter_raw(self, indices: range) -> Iterator[tuple[int, np.ndarray | None, str, str]]:
        import cv2

        from tubeloc import imagefile

        flag = cv2.IMREAD_GRAYSCALE if self.opts.luma else cv2.IMREAD_COLOR
        for i in indices:
            if i >= len(self.files):
                return
            f = self.files[i]
            img: np.ndarray | None = None
            try:
                img, error = imagefile.read(f, flag), ""
            except imagefile.ImageFault as exc:  # truncated, corrupt, too large: see imagefile
                error = str(exc)
            yield i, img, f.name, error

    def name_to_index(self) -> dict[str, int]:
        return {f.name: i for i, f in enumerate(self.files)}


class VideoSource(FrameSource):
    """A video file decoded frame by frame through OpenCV (FFmpeg backend)."""

    kind = "video"

    def __init__(self, path: Path, opts: SourceOptions) -> None:
        super().__init__(str(path), opts)
        if not path.is_file():
            raise DataError(f"video file not found: {path}")
        self.path = path
        cap = self._open()
        try:
            self._count = int(cap.get(7)) if cap.get(7) > 0 else None  # CAP_PROP_FRAME_COUNT
            self.fps = float(cap.get(5)) or math.nan  # CAP_PROP_FPS
            ok, frame = cap.read()
        finally:
            cap.release()
        if not ok or frame is None:
            raise DataError(f"{path}: cannot decode video (no readable frame)")

    def _open(self) -> Any:
        import cv2

        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise DataError(f"{self.path}: cannot open video (corrupt file or unknown codec)")
        return cap

    def _available(self) -> int | None:
        return self._count

    def frame_name(self, index: int) -> str:
        return f"{self.path.name}#{index}"

    def _native_timestamp(self, index: int) -> float:
        return index / self.fps if self.fps and math.isfinite(self.fps) else math.nan

    def _iter_raw(self, indices: range) -> Iterator[tuple[int, np.ndarray | None, str, str]]:
        if len(indices) == 0:
            return
        cap = self._open()
        try:
            pos = 0
            if indices.start > 0:
                cap.set(1, indices.start)  # CAP_PROP_POS_FRAMES (seeks to the nearest key frame)
                pos = int(cap.get(1))
                if pos != indices.start:  # inexact seek: decode forward from the start
                    cap.set(1, 0)
                    pos = 0
            wanted = iter(indices)
            target = next(wanted)
            failures = 0
            while True:
                ok = cap.grab()
                if not ok:
                    # End of stream, or a corrupt frame: try a few more before deciding. The
                    # container declares _count frames: one it does not deliver (the last one
                    # included) is reported, never silently left out.
                    if self._count is None or pos >= self._count:
                        return
                    if failures < 5:
                        failures += 1
                        if pos == target:
                            yield pos, None, self.frame_name(pos), "decoder error"
                            try:
                                target = next(wanted)
                            except StopIteration:
                                return
                        pos += 1
                        continue
                    log.warning(
                        "%s: stream ended at frame %d of %d declared", self.path, pos, self._count
                    )
                    why = f"stream ended at frame {pos} of {self._count} declared (truncated?)"
                    while target < self._count:
                        yield target, None, self.frame_name(target), why
                        try:
                            target = next(wanted)
                        except StopIteration:
                            return
                    return
                failures = 0
                if pos == target:
                    ok, img = cap.retrieve()
                    yield (
                        pos,
                        img if ok else None,
                        self.frame_name(pos),
                        "" if ok else "decoder error",
                    )
                    try:
                        target = next(wanted)
                    except StopIteration:
                        return
                pos += 1
        finally:
            cap.release()


class ArraySource(FrameSource):
    """Frames held in memory: an array ``(n, h, w)`` / ``(n, h, w, 3)`` or a sequence of images."""

    kind = "array"

    def __init__(
        self, frames: np.ndarray | Sequence[np.ndarray], opts: SourceOptions, name: str = "array"
    ) -> None:
        super().__init__(name, opts)
        if isinstance(frames, np.ndarray):
            if frames.ndim not in (3, 4):
                raise ValueError(
                    f"expected (n, h, w) or (n, h, w, 3) frames, got shape {frames.shape}"
                )
        if len(frames) == 0:
            raise DataError(f"{name}: no frames")
        self.frames = frames

    def _available(self) -> int:
        return len(self.frames)

    def _iter_raw(self, indices: range) -> Iterator[tuple[int, np.ndarray | None, str, str]]:
        for i in indices:
            if i >= len(self.frames):
                return
            img = np.asarray(self.frames[i])
            if img.ndim not in (2, 3):
                yield i, None, f"frame {i}", f"expected a 2-D or 3-D image, got shape {img.shape}"
                continue
            yield i, img, f"frame {i}", ""


def open_source(
    spec: str | Path | np.ndarray | Sequence[np.ndarray],
    options: SourceOptions | None = None,
    **kwargs: Any,
) -> FrameSource:
    """Open a video file, an image folder or in-memory frames as a :class:`FrameSource`.

    Args:
        spec: path to a folder of images or a video file, or frames in memory.
        options: :class:`SourceOptions`; keyword arguments override its fields.

    Raises:
        DataError: missing path, empty folder, undecodable video, bad metadata.
    """
    import dataclasses

    opts = options or SourceOptions()
    if kwargs:
        opts = dataclasses.replace(opts, **kwargs)
    source: FrameSource
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        if path.is_dir():
            source = FolderSource(path, opts)
        elif path.is_file():
            if path.suffix.lower() in IMAGE_EXTENSIONS:
                raise DataError(f"{path} is a single image; give the folder that holds the frames")
            source = VideoSource(path, opts)
        else:
            raise DataError(f"no such file or folder: {path}")
    else:
        source = ArraySource(spec, opts)
    if opts.metadata:
        from tubeloc.io.metadata import read_metadata

        names = source.name_to_index() if isinstance(source, FolderSource) else None
        source.attach_metadata(read_metadata(opts.metadata, names))
    return source
