"""Images as stored: 16-bit depth and alpha kept through inpainting (``inpaint run``, ``clean``).

The inpainting methods work on 8-bit RGB. An image stored with 16 bits per channel or with an
alpha channel is inpainted on its 8-bit RGB view (:func:`working_view`: ``round(v / 257)``, alpha
set aside) and the filled hole is put back into the stored array (:func:`compose`): outside the
hole every value, the alpha everywhere and the depth are the input's, bit for bit; inside the
hole the colour channels are the 8-bit fill scaled to the stored depth (``v * 257``) and the
alpha is the input's. Output formats that cannot hold the depth or the alpha are refused before
any work (:func:`check_format`). 8-bit RGB and gray images take the plain path unchanged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tubeloc.errors import ConfigError, DataError

DEEP_FORMATS = (".png", ".tif", ".tiff")  # OpenCV writes 16-bit channels in these
ALPHA_FORMATS = (".png", ".tif", ".tiff", ".webp")  # and an alpha channel in these


def read_stored(path: str | Path) -> np.ndarray:
    """The image as stored: ``(H, W)`` gray, ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA, uint8 or
    uint16.

    Raises:
        DataError: unreadable file, or a depth other than 8 / 16 bits (named).
    """
    from tubeloc.imageops import read_image

    data = read_image(path, "unchanged", rgb=True)
    if data.dtype not in (np.uint8, np.uint16):
        raise DataError(f"image {path} has {data.dtype} pixels; tubeloc inpaints 8- and 16-bit")
    if data.ndim == 3 and data.shape[2] not in (1, 3, 4):
        raise DataError(f"image {path} has {data.shape[2]} channels (1, 3 or 4 expected)")
    if data.ndim == 3 and data.shape[2] == 1:
        data = data[:, :, 0]
    return data


def read_for_inpainting(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``(uint8 RGB working image, stored array or None)`` of an image file.

    ``None`` for 8-bit RGB / gray files, read exactly as before (OpenCV's colour read, EXIF
    orientation applied); a JPEG, or a PNG whose header says 8-bit without alpha or
    transparency, is decoded once, other files are probed with :func:`read_stored`.
    """
    from tubeloc.inpaint.data import read_image

    if _surely_plain(Path(path)):
        return read_image(path), None
    stored = read_stored(path)
    if is_plain(stored):
        del stored
        return read_image(path), None
    return working_view(stored), stored


def _surely_plain(path: Path) -> bool:
    """From the header only: a file that decodes as 8-bit without alpha (JPEG, such PNGs)."""
    suffix = path.suffix.lower()
    if suffix in (".jpg", ".jpeg"):
        return True
    if suffix != ".png":
        return False
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)
            if len(head) < 33 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
                return False
            if head[24] != 8 or head[25] in (4, 6):  # 16-bit, gray + alpha, RGBA
                return False
            for _ in range(64):  # the chunks before the image data: a tRNS means transparency
                chunk = fh.read(8)
                if len(chunk) < 8 or chunk[4:8] == b"IDAT":
                    return len(chunk) == 8
                if chunk[4:8] == b"tRNS":
                    return False
                fh.seek(int.from_bytes(chunk[:4], "big") + 4, 1)
    except OSError:
        return False
    return False


def is_plain(stored: np.ndarray) -> bool:
    """8-bit without alpha: inpainted and written as before (RGB)."""
    return stored.dtype == np.uint8 and (stored.ndim == 2 or stored.shape[2] == 3)


def working_view(stored: np.ndarray) -> np.ndarray:
    """``uint8 (H, W, 3)`` RGB for the inpainting methods (gray repeated, alpha dropped)."""
    color = stored if stored.ndim == 2 else stored[:, :, :3]
    if color.dtype == np.uint16:
        color = ((color.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if color.ndim == 2:
        color = np.repeat(color[:, :, None], 3, axis=2)
    return np.ascontiguousarray(color)


def compose(stored: np.ndarray, filled: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """``stored`` with the hole's colour channels taken from the 8-bit RGB ``filled``.

    Args:
        stored: the input as :func:`read_stored` returned it.
        filled: ``uint8 (H, W, 3)`` RGB, the inpainted working view.
        hole: ``(H, W) bool``, True = filled pixel.
    """
    hole = np.asarray(hole, bool)
    if stored.ndim == 2:  # the methods ran on three equal channels
        filled = np.rint(filled.astype(np.float32).mean(axis=2)).astype(np.uint8)
    fill = filled[hole].astype(stored.dtype)
    if stored.dtype == np.uint16:
        fill *= np.uint16(257)
    out = stored.copy()
    if stored.ndim == 2:
        out[hole] = fill
    else:
        out[..., :3][hole] = fill
    return out


def check_format(stored: np.ndarray, suffix: str, what: str | Path) -> None:
    """Refuse an output format that would lose the depth or the alpha of ``stored``.

    Raises:
        ConfigError: naming the input, what would be lost, and the formats that keep it.
    """
    suffix = suffix.lower()
    if stored.dtype == np.uint16 and suffix not in DEEP_FORMATS:
        raise ConfigError(
            f"{what} has 16-bit channels, which {suffix} cannot hold; write "
            f"{' or '.join(DEEP_FORMATS)} (--ext / -o) to keep them exact"
        )
    if stored.ndim == 3 and stored.shape[2] == 4 and suffix not in ALPHA_FORMATS:
        raise ConfigError(
            f"{what} has an alpha channel, which {suffix} cannot hold; write "
            f"{' or '.join(ALPHA_FORMATS)} (--ext / -o) to keep it"
        )
