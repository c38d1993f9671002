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
    path = folder / name if folder is not None else None
    if path is not None:
        text = _read_checked(path)
        if text is not None:
            return text
    text = build()
    if path is not None:
        _write_atomically(path, text)
    return text


def _read_checked(path: Path) -> str | None:
    """The cached text, or ``None`` if the file is missing, unreadable or not what was written."""
    try:
        header, _, text = path.read_text(encoding="utf-8").partition("\n")
    except (OSError, UnicodeDecodeError):
        return None
    expected = f"{_HEADER}{hashlib.sha256(text.encode('utf-8')).hexdigest()} -->"
    return text if header == expected else None


def _write_atomically(path: Path, text: str) -> None:
    """Write ``text`` under its checksum header; another process reads the old file or the whole new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(f"{_HEADER}{hashlib.sha256(text.encode('utf-8')).hexdigest()} -->\n{text}", encoding="utf-8")
        os.replace(tmp, path)
    except OSError:  # a read-only home or a full disk: the text is simply built again next time
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass


__all__ = ["CACHE_DIR_ENV", "cache_dir", "cached_xml"]
