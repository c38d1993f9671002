"""The documentation covers the code: every public name of ``sb3_tempo`` and of each subpackage
(their ``__all__``) is in the API reference, both in the pages ``docs/_ext/apiref.py`` writes
and in the objects inventory of a real Sphinx build."""

from __future__ import annotations

import importlib
import importlib.util
import os
import pkgutil
import re
import sys
from pathlib import Path
from typing import Any

import pytest

from helpers import REPO_ROOT

import sb3_tempo

DOCS = REPO_ROOT / "docs"


def load_apiref() -> Any:
    spec = importlib.util.spec_from_file_location("apiref", DOCS / "_ext" / "apiref.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["apiref"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def exported_names() -> list[tuple[str, str, Any]]:
    """(module, name, object) for every name in the ``__all__`` of ``sb3_tempo``, of each of its
    subpackages, and of each top-level module that declares one, found here independently of
    the docs extension."""
    modules = ["sb3_tempo"]
    for info in pkgutil.walk_packages(sb3_tempo.__path__, prefix="sb3_tempo."):
        if any(part.startswith("_") for part in info.name.split(".")):
            continue
        if info.ispkg or info.name.count(".") == 1:
            modules.append(info.name)
    out = []
    for name in modules:
        module = importlib.import_module(name)
        if "__all__" in vars(module):
            out += [(name, attr, getattr(module, attr)) for attr in module.__all__]
    return out


def test_every_subpackage_and_public_module_has_a_page():
    pages = {page.module for page in load_apiref().api_pages()}
    for info in pkgutil.walk_packages(sb3_tempo.__path__, prefix="sb3_tempo."):
        if not any(part.startswith("_") for part in info.name.split(".")) and (info.ispkg or info.name.count(".") == 1):
            assert info.name in pages, f"{info.name} has no page in the API reference"


def test_every_public_name_is_described_or_linked_in_the_generated_pages(tmp_path):
    apiref = load_apiref()
    apiref.write_api_pages(tmp_path)
    text = {path.stem: path.read_text() for path in tmp_path.glob("*.rst")}
    described = set()
    for page in text.values():
        described |= set(re.findall(r"^\.\. (?:autoclass|autofunction|py:data):: (\S+)$", page, flags=re.M))
    names = exported_names()
    assert len(names) > 150
    for module, name, _ in names:
        page = text[module]
        if f"{module}.{name}" in described and f":: {module}.{name}\n" in page:
            continue
        links = dict(re.findall(r":py:obj:`(\w+) <([\w.]+)>`", page))
        assert name in links, f"{module}.{name} is neither described nor linked on its page of the API reference"
        assert links[name] in described, f"{module}.{name} links to {links[name]}, which no page describes"
    assert "sb3_tempo" in text["index"] and all(module in text["index"] for module, _, _ in names)


def resolve(full_name: str) -> Any:
    """The object a dotted name in the inventory names."""
    parts = full_name.split(".")
    for split in range(len(parts) - 1, 0, -1):
        try:
            value = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for attr in parts[split:]:
            value = getattr(value, attr, LookupError)
        return value
    return LookupError


@pytest.mark.slow
def test_every_public_name_is_in_the_built_objects_inventory(tmp_path):
    sphinx_build = pytest.importorskip("sphinx.cmd.build")
    from sphinx.util.inventory import InventoryFile

    prebuilt = os.environ.get("SB3_TEMPO_DOCS_HTML")  # .ci/run builds the site first (warnings as errors) and passes it here
    if prebuilt and (Path(prebuilt) / "objects.inv").is_file():
        out = Path(prebuilt)
    else:
        out = tmp_path / "html"
        assert sphinx_build.build_main(["-W", "--keep-going", "-q", "-b", "html", "-d", str(tmp_path / "doctrees"), str(DOCS), str(out)]) == 0
    with open(out / "objects.inv", "rb") as stream:
        inventory = InventoryFile.load(stream, "", lambda base, uri: uri)
    documented = {name for kind, entries in inventory.items() if kind.startswith("py:") for name in entries}
    by_last = {}
    for name in documented:
        by_last.setdefault(name.rsplit(".", 1)[-1], []).append(name)
    for module, name, value in exported_names():
        if f"{module}.{name}" in documented:
            continue
        candidates = by_last.get(getattr(value, "__name__", name), []) + by_last.get(name, [])
        assert any(resolve(candidate) is value for candidate in candidates), f"{module}.{name} is not in the built API reference"
