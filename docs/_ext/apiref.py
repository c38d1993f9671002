"""Write the API reference pages (``docs/api/*.rst``) from the package's public names.

Every public module of ``sb3_tempo`` and every subpackage gets a page. A package or module that
declares ``__all__`` is documented by exactly those names; one without ``__all__`` by the
classes, functions and module-level constants its own source defines. Each object is described
once, on the page of the module closest to where it is defined; the other pages that export it
link there. The pages are written when a build starts (``builder-inited``), so a new public name
appears in the reference without editing the docs; :func:`api_pages` is what the tests read.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

PACKAGE = "sb3_tempo"
#: Where the generated pages go, relative to the docs folder (git-ignored).
API_DIR = "api"
#: Longest constant ``repr`` shown in the reference; longer values are left out.
MAX_VALUE_REPR = 80


@dataclass
class Entry:
    """One public name of one module: its directive (if described here) or its link target."""

    name: str
    kind: str  # "class", "function", "data" or "link"
    target: str  # the full name of the described object


@dataclass
class Page:
    """One module's page: its name and its public names."""

    module: str
    entries: list[Entry] = field(default_factory=list)


def public_modules(package: str = PACKAGE) -> list[str]:
    """The package, its public modules and its public subpackages (recursively), in reference order.

    :param package: the top-level package name.
    """
    root = importlib.import_module(package)
    names = [package]
    for info in sorted(pkgutil.iter_modules(root.__path__), key=lambda i: (not i.ispkg, i.name)):
        if info.name.startswith("_"):
            continue
        full = f"{package}.{info.name}"
        names += public_modules(full) if info.ispkg else [full]
    return names if package == PACKAGE else [names[0], *[n for n in names[1:] if _is_package(n)]]


def _is_package(name: str) -> bool:
    return hasattr(importlib.import_module(name), "__path__")


def public_names(module: ModuleType) -> list[str]:
    """``module.__all__``, or the classes, functions and constants the module's own source defines.

    :param module: an imported module.
    """
    if "__all__" in vars(module):
        return list(module.__all__)
    tree = ast.parse(inspect.getsource(module))
    names: list[str] = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.append(node.name)
        elif isinstance(node, ast.Assign):
            names += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.append(node.target.id)
    return [n for n in dict.fromkeys(names) if not n.startswith("_") and n != "logger"]


def _is_function(value: Any) -> bool:
    return inspect.isfunction(value) or (callable(value) and inspect.isfunction(getattr(value, "__wrapped__", None)))


def _defined_in(value: Any) -> str | None:
    if inspect.isclass(value) or _is_function(value):
        return value.__module__
    return None


def api_pages(package: str = PACKAGE) -> list[Page]:
    """Every page of the reference, each name described once and linked from its other exporters.

    :param package: the top-level package name.
    """
    modules = {name: importlib.import_module(name) for name in public_modules(package)}
    exported = {name: [(n, getattr(m, n)) for n in public_names(m)] for name, m in modules.items()}
    homes: dict[int, str] = {}  # id of a class or function -> the page that describes it
    for name, items in exported.items():
        for attr, value in items:
            origin = _defined_in(value)
            if origin is None:
                continue
            best = homes.get(id(value))
            fits = origin == name or origin.startswith(name + ".")
            if fits and name != package and (best is None or len(name) > len(best)):
                homes[id(value)] = name
    data_homes: dict[str, str] = {}  # a top-level constant's name -> the page that describes it
    for name, items in exported.items():
        for attr, value in items:
            if name != package and _defined_in(value) is None and getattr(modules[package], attr, None) is value:
                data_homes.setdefault(attr, name)
    pages = []
    for name, items in exported.items():
        page = Page(name)
        for attr, value in items:
            origin = _defined_in(value)
            home = homes.get(id(value), name) if origin is not None else name
            if name == package and origin is None:
                home = data_homes.get(attr, name)
            if home != name:
                page.entries.append(Entry(attr, "link", f"{home}.{getattr(value, '__name__', attr) if origin else attr}"))
            elif inspect.isclass(value):
                page.entries.append(Entry(attr, "class", f"{name}.{attr}"))
            elif _is_function(value):
                page.entries.append(Entry(attr, "function", f"{name}.{attr}"))
            else:
                page.entries.append(Entry(attr, "data", f"{name}.{attr}"))
        pages.append(page)
    return pages


def _summary(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.split("\n\n")[0].replace("\n", " ").strip()


def render_page(page: Page) -> str:
    """The reStructuredText of one page.

    :param page: the page.
    """
    module = importlib.import_module(page.module)
    lines = [page.module, "=" * len(page.module), "", f".. automodule:: {page.module}", "   :no-members:", ""]
    lines += [".. py:currentmodule:: None", ""]  # the directives below name their objects in full
    links = [e for e in page.entries if e.kind == "link"]
    if links:
        lines += ["Also exported here:", ""]
        lines += [f"- :py:obj:`{e.name} <{e.target}>`" for e in links]
        lines.append("")
    for entry in page.entries:
        if entry.kind == "class":
            lines += [f".. autoclass:: {entry.target}", "   :members:", "   :show-inheritance:", ""]
        elif entry.kind == "function":
            lines += [f".. autofunction:: {entry.target}", ""]
        elif entry.kind == "data":
            value = getattr(module, entry.name)
            lines.append(f".. py:data:: {entry.target}")
            if len(repr(value)) <= MAX_VALUE_REPR and "\n" not in repr(value):
                lines.append(f"   :value: {value!r}")
            lines.append("")
            lines += [f"   {line}" if line else "" for line in data_doc(page.module, entry.name, value)]
            lines.append("")
    return "\n".join(lines)


def data_doc(module: str, name: str, value: Any) -> list[str]:
    """A constant's ``#:`` comment, from the module that lists it or the one whose source assigns it.

    :param module: the module that exports the constant.
    :param name: its name there.
    :param value: the constant (to find the modules that hold the same object).
    """
    from sphinx.pycode import ModuleAnalyzer

    holders = [module] + sorted(m for m, mod in list(sys.modules.items()) if m.startswith(PACKAGE) and getattr(mod, name, None) is value)
    for holder in dict.fromkeys(holders):
        try:
            docs = ModuleAnalyzer.for_module(holder).find_attr_docs()
        except Exception:  # a module without source
            continue
        if ("", name) in docs:
            return [line for line in docs[("", name)] if line is not None]
    return []


def render_index(pages: list[Page]) -> str:
    """The reference's index page: one toctree over the module pages.

    :param pages: the pages, in order.
    """
    lines = ["API reference", "=============", ""]
    lines += ["Generated from the code: each page documents its module's public names (``__all__``).", ""]
    lines += [".. toctree::", "   :maxdepth: 1", ""]
    lines += [f"   {page.module}" for page in pages]
    return "\n".join(lines) + "\n"


def write_api_pages(out: Path, package: str = PACKAGE) -> list[Path]:
    """Write ``index.rst`` and one ``<module>.rst`` per page into ``out``; unchanged files are kept.

    :param out: the folder (created if missing); stale ``.rst`` files in it are removed.
    :param package: the top-level package name.
    """
    out.mkdir(parents=True, exist_ok=True)
    pages = api_pages(package)
    texts = {out / "index.rst": render_index(pages)}
    texts.update({out / f"{page.module}.rst": render_page(page) for page in pages})
    for stale in set(out.glob("*.rst")) - set(texts):
        stale.unlink()
    for path, text in texts.items():
        if not path.is_file() or path.read_text() != text:
            path.write_text(text)
    return list(texts)


def _on_builder_inited(app: Any) -> None:
    write_api_pages(Path(app.srcdir) / API_DIR)


def setup(app: Any) -> dict[str, Any]:
    """The Sphinx extension: write the API pages when a build starts."""
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
