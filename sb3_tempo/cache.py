"""A per-machine cache of files sb3-tempo can always rebuild (today: the CMU humanoid's MJCF).

Building the CMU humanoid with dm_control costs seconds in every new process (each
``SubprocVecEnv`` worker, Ray task and command line); its XML depends only on dm_control's
version, so it is built once per machine and read back after. The cache lives in
``$SB3_TEMPO_CACHE_DIR``, else ``$XDG_CACHE_HOME/sb3-tempo``, else ``~/.cache/sb3-tempo``;
``SB3_TEMPO_CACHE_DIR=""`` turns it off. A file that is missing, unreadable or fails its
checksum is rebuilt; a cache that cannot be written is skipped.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable

from sb3_tempo.io import atomic_write

CACHE_DIR_ENV = "SB3_TEMPO_CACHE_DIR"
_HEADER = "<!-- sb3-tempo cache sha256="


def cache_dir() -> Path | None:
    """Return the cache folder (not created here), or ``None`` where ``SB3_TEMPO_CACHE_DIR`` is set empty."""
    chosen = os.environ.get(CACHE_DIR_ENV)
    if chosen is not None:
        return Path(chosen).expanduser() if chosen.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sb3-tempo"


def cached_xml(name: str, build: Callable[[], str]) -> str:
    """Return the XML text cached as ``name``, building (and caching) it with ``build()`` where needed.

    :param name: the file name in the cache folder; it must name everything the text depends on
        (e.g. the version of the library that builds it).
    :param build: returns the text when the cache holds no valid copy.
    """
    folder = cache_dir()
    if folder is None:
        return build()
    text = _read_checked(folder / name)
    if text is None:
        text = build()
        _write_atomically(folder / name, text)
    return text


def _read_checked(path: Path) -> str | None:
    """The cached text, or ``None`` if the file is missing, unreadable or not what was written."""
    try:
        header, _, text = path.read_text(encoding="utf-8").partition("\n")
    except (OSError, UnicodeDecodeError):
        return None
    return text if header == _header(text) else None


def _write_atomically(path: Path, text: str) -> None:
    """Write ``text`` under its checksum header; another process reads the old file or the whole new one."""
    try:
        atomic_write(path, lambda tmp: tmp.write_text(f"{_header(text)}\n{text}", encoding="utf-8"), fsync=False)
    except OSError:  # a read-only home or a full disk: the text is simply built again next time
        pass


def _header(text: str) -> str:
    """The first line of a cached file: the sha256 of the text below it."""
    return f"{_HEADER}{hashlib.sha256(text.encode('utf-8')).hexdigest()} -->"


__all__ = ["CACHE_DIR_ENV", "cache_dir", "cached_xml"]
