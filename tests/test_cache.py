"""The per-machine cache: the CMU humanoid's MJCF is built by dm_control once and read back after."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import pytest

from sb3_tempo.cache import CACHE_DIR_ENV, cache_dir, cached_xml
from sb3_tempo.humanoid import build_cmu_humanoid_xml

#: A new process builds the model and says whether dm_control had to be imported for it.
PROBE = (
    "import hashlib, sys\n"
    "from sb3_tempo.humanoid import make_model\n"
    "from sb3_tempo.humanoid import cmu_humanoid_xml\n"
    "make_model()\n"
    "print('dm_control' in sys.modules, hashlib.sha256(cmu_humanoid_xml().encode()).hexdigest())\n"
)


def probe(cache: str) -> tuple[bool, str]:
    env = dict(os.environ, **{CACHE_DIR_ENV: cache})
    result = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    imported, digest = result.stdout.split()
    return imported == "True", digest


def test_a_second_process_reads_the_humanoid_from_the_cache_without_dm_control(tmp_path):
    built = hashlib.sha256(build_cmu_humanoid_xml().encode()).hexdigest()
    assert probe(str(tmp_path)) == (True, built)  # the first process builds it with dm_control ...
    (cached,) = tmp_path.iterdir()
    assert cached.name.startswith("cmu_humanoid-v1-dm_control-") and cached.suffix == ".xml"
    assert probe(str(tmp_path)) == (False, built)  # ... the next reads the same XML back
    cached.write_text(cached.read_text()[:-100])  # cut short (a full disk, an editor)
    assert probe(str(tmp_path)) == (True, built)  # refused by its checksum and rebuilt
    assert probe(str(tmp_path)) == (False, built)


def test_a_damaged_or_unwritable_cache_costs_a_rebuild_and_nothing_else(tmp_path, monkeypatch):
    builds = []

    def build() -> str:
        builds.append(1)
        return "<mujoco/>"

    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    assert cached_xml("a.xml", build) == cached_xml("a.xml", build) == "<mujoco/>" and len(builds) == 1
    (tmp_path / "cache" / "a.xml").write_text("<!-- sb3-tempo cache sha256=0 -->\n<mujoco/>")  # a wrong checksum
    assert cached_xml("a.xml", build) == "<mujoco/>" and len(builds) == 2
    assert cached_xml("a.xml", build) == "<mujoco/>" and len(builds) == 2  # rewritten whole
    (tmp_path / "file").write_text("")
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "file"))  # a file where the folder should be
    assert cached_xml("a.xml", build) == "<mujoco/>" and len(builds) == 3
    assert not any(path.name.endswith(".tmp") for path in tmp_path.rglob("*"))
    monkeypatch.setenv(CACHE_DIR_ENV, "")  # turned off: always built, nothing written
    assert cache_dir() is None
    assert cached_xml("b.xml", build) == "<mujoco/>" and len(builds) == 4
    assert not (tmp_path / "cache" / "b.xml").exists()


@pytest.mark.parametrize(
    ("environ", "expected"),
    [({CACHE_DIR_ENV: "/c"}, "/c"), ({"XDG_CACHE_HOME": "/x"}, "/x/sb3-tempo"), ({"HOME": "/h"}, "/h/.cache/sb3-tempo")],
)
def test_the_cache_folder_follows_the_environment(environ, expected, monkeypatch):
    for name in (CACHE_DIR_ENV, "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    for name, value in environ.items():
        monkeypatch.setenv(name, value)
    assert str(cache_dir()) == expected
