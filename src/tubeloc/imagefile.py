"""Image files checked before and after decoding: truncation, corruption, decompression bombs.

OpenCV alone is not enough on files from elsewhere: libjpeg decodes a JPEG cut to a third as
two-thirds flat grey and only prints "Premature end of JPEG file" on stderr, and every decoder
allocates whatever size a header declares. So every image tubeloc reads from disk goes through
:func:`read`, which

1. reads the header itself (PNG, JPEG, BMP, PGM/PPM, TIFF, WebP) and refuses a declared size
   beyond ``TUBELOC_MAX_IMAGE_PIXELS`` (:mod:`tubeloc.limits`) *before* anything is decoded;
2. walks the file's structure: a JPEG must reach its end-of-image marker through well-formed
   segments, a PNG must reach ``IEND`` with intact critical chunks (CRC), a BMP / binary PNM must
   hold the pixel bytes its header promises, a WebP its RIFF length;
3. decodes with OpenCV and checks that the decoded size is the declared one.

A problem is a one-line reason (``"truncated JPEG: no end-of-image marker"``); callers put the file
name in front. A flipped bit that still decodes to a well-formed file is not detectable and is not
claimed. Formats not listed above are decoded by OpenCV unchecked (its own size limit applies).
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from tubeloc import limits

__all__ = ["Header", "ImageFault", "decode", "header", "read"]


class ImageFault(Exception):
    """A structural problem of an image file; ``str()`` is the one-line reason."""


@dataclass(frozen=True)
class Header:
    """What an image file declares before decoding."""

    format: str  # "png" | "jpeg" | "bmp" | "pnm" | "tiff" | "webp"
    width: int
    height: int


# A marker in JPEG entropy-coded data: 0xFF followed by neither a stuffed 0x00, a restart
# marker (0xD0-0xD7) nor another fill 0xFF.
_JPEG_MARKER = re.compile(rb"\xff[^\x00\xd0-\xd7\xff]")
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg(data: bytes) -> Header:
    size: tuple[int, int] | None = None
    pos, n = 2, len(data)
    while True:
        if pos >= n:
            raise ImageFault("truncated JPEG: no end-of-image marker")
        if data[pos] != 0xFF:
            raise ImageFault(f"corrupt JPEG: no marker at byte {pos}")
        while pos < n and data[pos] == 0xFF:  # fill bytes
            pos += 1
        if pos >= n:
            raise ImageFault("truncated JPEG: no end-of-image marker")
        marker = data[pos]
        pos += 1
        if marker == 0xD9:  # EOI
            break
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # standalone markers
            continue
        if pos + 2 > n:
            raise ImageFault("truncated JPEG: no end-of-image marker")
        (length,) = struct.unpack_from(">H", data, pos)
        if length < 2:
            raise ImageFault(f"corrupt JPEG: segment length {length} at byte {pos}")
        end = pos + length
        if end > n:
            raise ImageFault("truncated JPEG: a segment runs past the end of the file")
        if marker in _SOF and size is None:
            if length < 7:
                raise ImageFault("corrupt JPEG: short frame header")
            height, width = struct.unpack_from(">HH", data, pos + 3)
            size = (width, height)
            _check_pixels(width, height, "JPEG")
        pos = end
        if marker == 0xDA:  # start of scan: entropy-coded data up to the next marker
            if size is None:
                raise ImageFault("corrupt JPEG: scan before the frame header")
            found = _JPEG_MARKER.search(data, pos)
            if found is None:
                raise ImageFault("truncated JPEG: no end-of-image marker")
            pos = found.start()
    if size is None:
        raise ImageFault("corrupt JPEG: no frame header")
    return Header("jpeg", *size)


def _png(data: bytes) -> Header:
    n = len(data)
    if n < 33 or data[12:16] != b"IHDR":
        raise ImageFault("truncated PNG: no IHDR header")
    width, height = struct.unpack_from(">II", data, 16)
    _check_pixels(width, height, "PNG")
    pos = 8
    while True:
        if pos + 8 > n:
            raise ImageFault("truncated PNG: no IEND chunk")
        length, kind = struct.unpack_from(">I4s", data, pos)
        end = pos + 12 + length
        if length > 2**31 - 1 or end > n:
            raise ImageFault(f"truncated PNG: chunk {kind!r} runs past the end of the file")
        if kind[:1].isupper():  # critical chunk: libpng refuses a bad CRC too; name it here
            (crc,) = struct.unpack_from(">I", data, end - 4)
            if zlib.crc32(data[pos + 4 : end - 4]) != crc:
                raise ImageFault(f"corrupt PNG: CRC error in chunk {kind.decode('latin-1')!r}")
        if kind == b"IEND":
            break
        pos = end
    return Header("png", width, height)


def _bmp(data: bytes) -> Header:
    n = len(data)
    if n < 26:
        raise ImageFault("truncated BMP: short header")
    offset, dib = struct.unpack_from("<II", data, 10)
    if dib == 12:
        width, height, _planes, bpp = struct.unpack_from("<HHHH", data, 18)
        compression = 0
    else:
        if n < 34:
            raise ImageFault("truncated BMP: short header")
        width, height, _planes, bpp, compression = struct.unpack_from("<iiHHI", data, 18)
        height = abs(height)
    if width <= 0 or height <= 0:
        raise ImageFault(f"corrupt BMP: declared size {width}x{height}")
    _check_pixels(width, height, "BMP")
    if compression in (0, 3, 6) and bpp in (1, 2, 4, 8, 16, 24, 32):
        stride = (width * bpp + 31) // 32 * 4
        if offset + stride * height > n:
            raise ImageFault(
                f"truncated BMP: {n} bytes, the header promises {offset + stride * height}"
            )
    return Header("bmp", width, height)


_PNM_TOKEN = re.compile(rb"(?:\s|#[^\n]*\n?)*(\S+)")


def _pnm(data: bytes) -> Header:
    kind = data[1:2]
    if kind == b"7":  # PAM: WIDTH / HEIGHT lines
        head = data[: data.find(b"ENDHDR")] if b"ENDHDR" in data else b""
        w = re.search(rb"WIDTH\s+(\d+)", head)
        h = re.search(rb"HEIGHT\s+(\d+)", head)
        if not (w and h):
            raise ImageFault("corrupt PAM: no WIDTH/HEIGHT header")
        width, height = int(w.group(1)), int(h.group(1))
        _check_pixels(width, height, "PAM")
        return Header("pnm", width, height)
    tokens: list[bytes] = []
    pos = 2
    want = 2 if kind in (b"1", b"4") else 3
    while len(tokens) < want:
        m = _PNM_TOKEN.match(data, pos)
        if m is None:
            raise ImageFault("truncated PNM: short header")
        tokens.append(m.group(1))
        pos = m.end()
    try:
        width, height = int(tokens[0]), int(tokens[1])
        maxval = int(tokens[2]) if want == 3 else 1
    except ValueError:
        raise ImageFault("corrupt PNM: non-numeric header") from None
    _check_pixels(width, height, "PNM")
    if kind in (b"4", b"5", b"6"):
        channels = 3 if kind == b"6" else 1
        depth = 2 if maxval > 255 else 1
        body = (width + 7) // 8 * height if kind == b"4" else width * height * channels * depth
        if pos + 1 + body > len(data):
            raise ImageFault(
                f"truncated PNM: {len(data)} bytes, the header promises {pos + 1 + body}"
            )
    return Header("pnm", width, height)


def _tiff(data: bytes) -> Header | None:
    order = "<" if data[:2] == b"II" else ">"
    if len(data) < 8:
        raise ImageFault("truncated TIFF: short header")
    (first,) = struct.unpack_from(order + "I", data, 4)
    if first + 2 > len(data):
        raise ImageFault("truncated TIFF: the first directory lies past the end of the file")
    (count,) = struct.unpack_from(order + "H", data, first)
    if first + 2 + 12 * count > len(data):
        raise ImageFault("truncated TIFF: the first directory runs past the end of the file")
    size: dict[int, int] = {}
    for k in range(count):
        tag, typ, _cnt = struct.unpack_from(order + "HHI", data, first + 2 + 12 * k)
        if tag in (256, 257):
            fmt = "H" if typ == 3 else "I"
            (size[tag],) = struct.unpack_from(order + fmt, data, first + 2 + 12 * k + 8)
    if 256 not in size or 257 not in size:
        return None  # unusual layout: left to OpenCV
    _check_pixels(size[256], size[257], "TIFF")
    return Header("tiff", size[256], size[257])


def _webp(data: bytes) -> Header | None:
    (riff,) = struct.unpack_from("<I", data, 4)
    if riff + 8 > len(data):
        raise ImageFault(f"truncated WebP: {len(data)} bytes, the header promises {riff + 8}")
    chunk = data[12:16]
    if chunk == b"VP8X" and len(data) >= 30:
        width = 1 + int.from_bytes(data[24:27], "little")
        height = 1 + int.from_bytes(data[27:30], "little")
    elif chunk == b"VP8L" and len(data) >= 25:
        (bits,) = struct.unpack_from("<I", data, 21)
        width, height = 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
    elif chunk == b"VP8 " and len(data) >= 30:
        w, h = struct.unpack_from("<HH", data, 26)
        width, height = w & 0x3FFF, h & 0x3FFF
    else:
        return None
    _check_pixels(width, height, "WebP")
    return Header("webp", width, height)


def _check_pixels(width: int, height: int, fmt: str) -> None:
    cap = limits.limit(limits.IMAGE_PIXELS)
    if width * height > cap:
        raise ImageFault(
            f"{fmt} header declares {width}x{height} = {width * height:,} pixels, more than the "
            f"limit {cap:,} (a decompression bomb? raise it with {limits.IMAGE_PIXELS[0]})"
        )


def header(data: bytes) -> Header | None:
    """The declared size of an image file's bytes, after checking its structure.

    Returns:
        The header, or ``None`` for a format not checked here (left to OpenCV).

    Raises:
        ImageFault: truncated or corrupt structure, or a declared size beyond the limit.
    """
    if data[:2] == b"\xff\xd8":
        return _jpeg(data)
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return _png(data)
    if data[:2] == b"BM":
        return _bmp(data)
    if data[:1] == b"P" and data[1:2] in (b"1", b"2", b"3", b"4", b"5", b"6", b"7"):
        return _pnm(data)
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff(data)
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return _webp(data)
    return None


def decode(data: bytes, flag: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """Check (:func:`header`) and decode an image file's bytes with OpenCV.

    Raises:
        ImageFault: a problem of :func:`header`, an empty file, a file OpenCV cannot decode, or
            a decoded size other than the declared one.
    """
    if not data:
        raise ImageFault("empty file")
    head = header(data)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    except cv2.error as exc:
        raise ImageFault(f"cannot decode ({str(exc).strip().splitlines()[-1][:120]})") from None
    if image is None:
        raise ImageFault("cannot decode image file")
    if head is not None and head.width and head.height:  # a JPEG may give its height later
        got = (image.shape[1], image.shape[0])
        if got not in ((head.width, head.height), (head.height, head.width)):  # EXIF rotation
            raise ImageFault(
                f"decoded {got[0]}x{got[1]} but the {head.format.upper()} header declares "
                f"{head.width}x{head.height}"
            )
    return image


def read(path: str | Path, flag: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """Read and :func:`decode` an image file.

    Raises:
        ImageFault: see :func:`decode`; an unreadable file (the OS's reason).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ImageFault(f"cannot read ({exc.strerror})") from None
    return decode(data, flag)
