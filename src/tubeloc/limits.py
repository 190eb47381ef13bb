"""Size limits on what tubeloc reads and makes: refused up front, raised by environment variable.

A file from elsewhere can declare any size in a few bytes (a "decompression bomb": a 50-byte PNG
header saying 100000 x 100000), and a typo in a size option can ask for gigabytes. Each limit is
checked *before* the memory is asked for and names the variable that raises it:

=============================  ===============  =================================================
variable                       default          what it bounds
=============================  ===============  =================================================
``TUBELOC_MAX_IMAGE_PIXELS``   200 000 000      width x height an image file may declare (read
                                                from its header before decoding; 10000 x 10000
                                                fits)
``TUBELOC_MAX_WORK_PIXELS``    16 777 216       width x height of a size tubeloc makes itself:
                                                ``--resize WxH`` of the frame sources, ``--size``
                                                of ``inpaint masks`` / ``inpaint eval``
                                                (4096 x 4096)
=============================  ===============  =================================================

The value is read when it is checked (tests and long-lived processes can change it); an unusable
value (not a positive integer) is a :class:`~tubeloc.errors.ConfigError` naming the variable.
"""

from __future__ import annotations

import os

from tubeloc.errors import ConfigError

__all__ = ["IMAGE_PIXELS", "WORK_PIXELS", "check_work_size", "limit"]

#: (environment variable, default) of each limit.
IMAGE_PIXELS = ("TUBELOC_MAX_IMAGE_PIXELS", 200_000_000)
WORK_PIXELS = ("TUBELOC_MAX_WORK_PIXELS", 4096 * 4096)


def limit(which: tuple[str, int]) -> int:
    """The current value of a limit (:data:`IMAGE_PIXELS` or :data:`WORK_PIXELS`).

    Raises:
        ConfigError: the environment variable is set but not a positive integer.
    """
    name, default = which
    text = os.environ.get(name, "").strip().replace("_", "")
    if not text:
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(f"{name}={os.environ[name]!r}: expected a positive number of pixels")
    return value


def check_work_size(width: int, height: int, what: str) -> None:
    """:class:`ConfigError` when ``width x height`` exceeds ``TUBELOC_MAX_WORK_PIXELS``.

    Args:
        what: the option, for the message (``"--resize 20000x20000"``).
    """
    cap = limit(WORK_PIXELS)
    if width * height > cap:
        raise ConfigError(
            f"{what}: {width}x{height} = {width * height:,} pixels is more than the limit "
            f"{cap:,} (raise it with {WORK_PIXELS[0]})"
        )
