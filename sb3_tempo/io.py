"""Crash-safe file writes: write beside the target, fsync, then ``os.replace``.

A reader (or a run killed with ``kill -9`` half-way through a write) sees either the old file or the
complete new one under the final name, never a truncated one. Temporary files are named
``.<name>.<random>.tmp`` in the target's folder (same file system, so the rename is atomic) and are
removed when the write fails; :func:`remove_stale_temporaries` clears the ones a killed process left.

Use :func:`atomic_write` with a function that writes to a path, or :func:`atomic_open` as a context
manager that yields an open binary file::

    atomic_write("model.zip", model.save)
    with atomic_open("notes.json", "w") as f:
        json.dump(notes, f)
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["TMP_SUFFIX", "atomic_open", "atomic_write", "fsync_dir", "remove_stale_temporaries"]

TMP_SUFFIX = ".tmp"


def fsync_dir(folder: str | os.PathLike) -> None:
    """Flush a folder's entry table to disk so a rename in it survives a power loss (no-op where unsupported).

    :param folder: the folder.
    """
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: str | os.PathLike) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()


def _temporary_beside(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    try:
        os.fchmod(handle, 0o666 & ~_UMASK)  # mkstemp's 0600 would make every saved file private
    except (AttributeError, OSError):
        pass
    finally:
        os.close(handle)
    return Path(tmp)


def atomic_write(path: str | os.PathLike, write_fn: Callable[[Path], Any], fsync: bool = True) -> Path:
    """Call ``write_fn(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    ``write_fn`` must write to exactly the path it is given; that path ends in ``.tmp``, so SB3's
    ``model.save`` (which appends ``.zip`` only to names without a suffix) writes there as asked.

    :param path: the final file (its folder is created).
    :param write_fn: writes the content to the path it receives.
    :param fsync: flush the file and its folder to disk before and after the rename.
    :return: ``path`` as a ``Path``.
    """
    path = Path(path)
    tmp = _temporary_beside(path)
    try:
        write_fn(tmp)
        if fsync:
            _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if fsync:
        fsync_dir(path.parent)
    return path


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", fsync: bool = True, **kwargs: Any) -> Iterator[IO[Any]]:
    """Context manager: an open temporary file beside ``path``, renamed to ``path`` when the block ends cleanly.

    An exception inside the block removes the temporary file and leaves any old ``path`` untouched.

    :param path: the final file.
    :param mode: ``"wb"`` or ``"w"`` (text; ``kwargs`` such as ``encoding`` are passed to ``open``).
    :param fsync: flush to disk before the rename.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    tmp = _temporary_beside(path)
    try:
        with open(tmp, mode, **kwargs) as f:
            yield f
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if fsync:
        fsync_dir(path.parent)


def remove_stale_temporaries(folder: str | os.PathLike, prefix: str = "") -> list[Path]:
    """Delete the ``.<name>.*.tmp`` files a killed writer left in ``folder``; return them.

    Call only when no other process is writing such files into ``folder``.

    :param folder: the folder to clean.
    :param prefix: only temporaries of targets whose name starts with it (e.g. a checkpoint prefix).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for p in folder.iterdir():
        if p.name.startswith("." + prefix) and p.name.endswith(TMP_SUFFIX) and p.is_file():
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed
