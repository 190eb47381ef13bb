"""Atomic outputs: write under a temp name next to the target, then rename onto it.

Nothing the user owns is replaced unless ``overwrite`` is true, and even then never what tubeloc
did not write:

* every folder :func:`atomic_dir` creates carries an ownership marker (:data:`OWNER_MARKER`)
  listing what tubeloc wrote into it; ``overwrite`` replaces a folder only when it is empty or
  carries that marker and holds nothing else; everything else is refused with a one-line error
  naming the folder and the foreign entry (:class:`OutputExistsError`, exit code 1);
* an output that is, contains or is inside an input of the same command is refused
  (:class:`ConfigError`, exit code 2): :func:`check_out_dir` / :func:`check_not_input`;
* a symbolic-link output folder is resolved and the rules apply to the folder it points to (that
  folder is replaced only when tubeloc owns it; the link stays).

Crash safety: a folder replaces the old one by one atomic exchange (Linux ``renameat2`` with
``RENAME_EXCHANGE``), so a kill at any moment leaves the old or the new complete folder at the
target. Where the exchange is unsupported two renames are used, and a kill between them leaves
the old folder as ``.old-<name>.<pid>.*``. Temp entries carry the pid of the process that made
them (``.tmp-<name>.<pid>.*``, ``.old-<name>.<pid>.*``): the next write of the same target
removes those of dead processes and restores a stranded ``.old-*`` folder
(:func:`recover_stale`, logged).

Test hooks (environment variables, read at the moment they matter): ``TUBELOC_CRASH_AT=PHASE``
makes the process SIGKILL itself at that phase (:data:`CRASH_PHASES`); ``TUBELOC_NO_EXCHANGE=1``
forces the two-rename fallback.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import logging
import os
import re
import shutil
import signal
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from tubeloc.errors import ConfigError, OutputExistsError

log = logging.getLogger(__name__)

OWNER_MARKER = ".tubeloc-output.json"  # written into every folder atomic_dir creates
CRASH_PHASES = (
    "dir-written",  # atomic_dir: the temp folder is complete, nothing renamed yet
    "dir-swapped",  # atomic_dir: between the renames (fallback) / after the exchange
    "file-written",  # atomic_path: the temp file is complete, not yet renamed
)
LEGACY_TEMP_AGE_S = 24 * 3600  # pid-less temp entries (older tubeloc) older than this are stale


def check_writable(path: str | Path, overwrite: bool) -> Path:
    """Raise :class:`OutputExistsError` if ``path`` exists and ``overwrite`` is false."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p} exists (use --overwrite to replace it)")
    return p


def check_not_input(path: str | Path, inputs: Iterable[str | Path | None]) -> None:
    """Refuse an output ``path`` that is, contains or is inside one of ``inputs``.

    Raises:
        ConfigError: naming the output and the input (exit code 2).
    """
    out = Path(path).resolve()
    for item in inputs:
        if item is None or str(item) == "":
            continue
        src = Path(item).resolve()
        if out == src:
            why = "is"
        elif src in out.parents:
            why = "is inside"
        elif out in src.parents:
            why = "contains"
        else:
            continue
        raise ConfigError(f"output {path} {why} the input {item} of this command: choose another")


def foreign_entry(folder: Path) -> str | None:
    """Why ``folder`` may not be replaced: ``None`` when it is empty or wholly tubeloc's output.

    A folder is tubeloc's when it carries :data:`OWNER_MARKER` and holds nothing the marker does
    not list (files, folders and links alike; links are never followed).
    """
    try:
        entries = _walk(folder)
    except OSError as exc:
        return f"cannot be listed ({exc.strerror})"
    if not entries:
        return None
    marker = folder / OWNER_MARKER
    if OWNER_MARKER not in entries or marker.is_symlink():
        return f"was not written by tubeloc (no {OWNER_MARKER} marker; it holds {entries[0]})"
    try:
        listed = json.loads(marker.read_text(encoding="utf-8"))["files"]
        owned = {str(f) for f in listed} | {OWNER_MARKER}
    except (OSError, ValueError, KeyError, TypeError):
        return f"has an unreadable {OWNER_MARKER} marker"
    extra = [e for e in entries if e not in owned]
    if extra:
        return f"holds {extra[0]}, which tubeloc did not write ({len(extra)} such entries)"
    return None


def check_out_dir(
    path: str | Path, overwrite: bool, inputs: Iterable[str | Path | None] = ()
) -> Path:
    """Check an output folder before any work; the real folder to write (links resolved).

    Raises:
        ConfigError: ``path`` is, contains or is inside one of ``inputs``.
        OutputExistsError: ``path`` is a file or a dangling link; it is a non-empty folder and
            ``overwrite`` is false; or it holds something tubeloc did not write.
    """
    given = Path(path)
    check_not_input(given, inputs)
    target = given
    if given.is_symlink():
        target = given.resolve()
        if not target.exists():
            raise OutputExistsError(f"{given} is a link to {target}, which does not exist")
    if target.exists() and not target.is_dir():
        raise OutputExistsError(f"{given} exists and is not a folder")
    if target.is_dir() and any(target.iterdir()):
        if not overwrite:
            raise OutputExistsError(
                f"{given} exists and is not empty (use --overwrite to replace it)"
            )
        why = foreign_entry(target)
        if why is not None:
            raise OutputExistsError(f"{given} is not replaced: it {why}")
    return target


@contextlib.contextmanager
def atomic_path(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temp path in ``path``'s folder; on success rename it onto ``path``.

    On an exception the temp file is removed and ``path`` is untouched; stale temp files of
    ``path`` left by killed processes are removed first (:func:`recover_stale`).
    """
    target = check_writable(path, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    recover_stale(target)
    fd, tmp_name = tempfile.mkstemp(prefix=_temp_prefix(".tmp-", target), dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.exists():  # mkstemp makes 0600 files; give outputs the usual umask permissions
            os.chmod(tmp, 0o666 & ~_umask())
        if target.exists() and not overwrite:  # appeared while we worked
            raise OutputExistsError(f"{target} exists (use --overwrite to replace it)")
        _crash_point("file-written")
        os.replace(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def atomic_open(
    path: str | Path, mode: str = "w", overwrite: bool = False, **kwargs: Any
) -> Iterator[IO[Any]]:
    """``open()`` a temp file that replaces ``path`` when the block exits without error."""
    if "b" not in mode:
        kwargs.setdefault("encoding", "utf-8")
    with atomic_path(path, overwrite) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh


def write_text(path: str | Path, text: str, overwrite: bool = False) -> Path:
    with atomic_open(path, "w", overwrite=overwrite) as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path: str | Path, data: bytes, overwrite: bool = False) -> Path:
    with atomic_open(path, "wb", overwrite=overwrite) as fh:
        fh.write(data)
    return Path(path)


@contextlib.contextmanager
def atomic_dir(
    path: str | Path, overwrite: bool = False, inputs: Iterable[str | Path | None] = ()
) -> Iterator[Path]:
    """Yield a temp folder next to ``path``; on success it becomes ``path``.

    The rules of :func:`check_out_dir` apply (checked before and again after the work). The new
    folder gets the ownership marker listing what was written; an old folder is exchanged with
    the new one atomically and deleted afterwards. On an exception the temp folder is removed
    and ``path`` is untouched.
    """
    inputs = list(inputs)
    given = Path(path)
    recover_stale(given.resolve() if given.is_symlink() else given)  # first: it may restore it
    target = check_out_dir(given, overwrite, inputs)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(".tmp-", target), dir=target.parent))
    try:
        yield tmp
        _write_marker(tmp)
        os.chmod(tmp, 0o777 & ~_umask())
        check_out_dir(path, overwrite, inputs)  # what appeared meanwhile
        _crash_point("dir-written")
        if not target.exists():
            os.replace(tmp, target)
        elif _exchange(tmp, target):  # tmp now holds the old folder
            _crash_point("dir-swapped")
        else:
            old = Path(tempfile.mkdtemp(prefix=_temp_prefix(".old-", target), dir=target.parent))
            old.rmdir()
            os.replace(target, old)
            _crash_point("dir-swapped")
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def recover_stale(target: str | Path) -> list[str]:
    """Clean the temp entries of ``target`` that dead processes left beside it.

    ``.tmp-<name>.<pid>.*`` entries (files or folders) are removed; a ``.old-<name>.<pid>.*``
    folder is renamed back to ``target`` when ``target`` is missing (a kill between the two
    renames of :func:`atomic_dir`), else removed. Entries of live processes are left alone;
    entries without a pid (older tubeloc versions) are removed when older than
    :data:`LEGACY_TEMP_AGE_S`. Each action is logged.

    Returns:
        One line per action taken.
    """
    target = Path(target)
    parent = target.parent
    try:
        names = os.listdir(parent)
    except OSError:
        return []
    done: list[str] = []
    for kind in (".old-", ".tmp-"):  # .old first: a restore must see the target missing
        prefix = f"{kind}{target.name}."
        for name in sorted(n for n in names if n.startswith(prefix)):
            entry = parent / name
            rest = name[len(prefix) :]
            ours = _OURS.match(rest)
            if ours:
                pid = int(ours.group(1))
                if _alive(pid):
                    continue
                why = f"its process {pid} is gone"
            elif not _LEGACY.match(rest):  # another target's entry (``a`` vs ``a.b``) or not ours
                continue
            else:
                try:
                    age = time.time() - entry.lstat().st_mtime
                except OSError:
                    continue
                if age < LEGACY_TEMP_AGE_S:
                    continue
                why = f"left by an older tubeloc {age / 3600:.0f} h ago"
            try:
                if kind == ".old-" and entry.is_dir() and not os.path.lexists(target):
                    os.replace(entry, target)
                    line = f"restored {target} from {name} (an interrupted replacement; {why})"
                else:
                    _remove(entry)
                    line = f"removed stale {entry} ({why})"
            except OSError as exc:
                log.warning("could not clean up %s: %s", entry, exc.strerror)
                continue
            log.warning("%s", line)
            done.append(line)
    return done


# ---- helpers ---------------------------------------------------------------------------------


_OURS = re.compile(r"(\d+)\.[a-z0-9_]+$")  # PID.RANDOM (mkstemp / mkdtemp suffix)
_LEGACY = re.compile(r"[a-z0-9_]{8}$")  # RANDOM only: written by tubeloc before the pid


def _temp_prefix(kind: str, target: Path) -> str:
    return f"{kind}{target.name}.{os.getpid()}."


def _walk(folder: Path) -> list[str]:
    """Every entry below ``folder`` as a sorted relative POSIX path (links not followed)."""
    out: list[str] = []
    for root, dirs, files in os.walk(folder, onerror=_raise):
        rel = Path(root).relative_to(folder)
        out.extend((rel / name).as_posix() for name in [*dirs, *files])
    return sorted(out)


def _raise(exc: OSError) -> None:
    raise exc


def _write_marker(folder: Path) -> None:
    from tubeloc import __version__

    marker = {  # no time stamp: the same output gives the same bytes (reproducible folders)
        "written_by": f"tubeloc {__version__}",
        "note": "tubeloc replaces this folder with --overwrite only while it holds just these",
        "files": [e for e in _walk(folder) if e != OWNER_MARKER],
    }
    (folder / OWNER_MARKER).write_text(json.dumps(marker, indent=0), encoding="utf-8")


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` in one atomic step; ``False`` where the system cannot."""
    if os.environ.get("TUBELOC_NO_EXCHANGE"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    result = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie counts as gone; unknown counts as alive)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    with contextlib.suppress(OSError, IndexError):
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    return True


def _remove(entry: Path) -> None:
    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry)
    else:
        entry.unlink()


def _crash_point(phase: str) -> None:
    if os.environ.get("TUBELOC_CRASH_AT") == phase:
        os.kill(os.getpid(), signal.SIGKILL)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
