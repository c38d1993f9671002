"""Import structure: every sb3_tempo module imports, none depends on the command line, no import cycles."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path
from typing import Callable

import sb3_tempo

PACKAGE_DIR = Path(sb3_tempo.__file__).resolve().parent


def _module_names() -> list[str]:
    return sorted(info.name for info in pkgutil.walk_packages([str(PACKAGE_DIR)], prefix="sb3_tempo."))


def _imported_modules(path: Path, module: str) -> set[str]:
    """Every module an ``import`` statement in ``path`` names, lazy imports inside functions included."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level else node.module
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def test_every_module_imports() -> None:
    names = _module_names()
    assert {"sb3_tempo.cli", "sb3_tempo.motion.clip", "sb3_tempo.motion.retarget.pipeline"} <= set(names)
    for name in names:
        importlib.import_module(name)


def test_no_library_module_imports_the_command_line() -> None:
    offenders = {}
    for name in _module_names():
        if name == "sb3_tempo.cli":
            continue
        spec = importlib.util.find_spec(name)
        imported = _imported_modules(Path(spec.origin), name)
        if "sb3_tempo.cli" in imported:
            offenders[name] = spec.origin
    assert not offenders, f"library modules import sb3_tempo.cli (an import cycle): {offenders}"


def test_importing_the_library_leaves_the_command_line_unloaded() -> None:
    code = (
        "import importlib, pkgutil, sys, sb3_tempo\n"
        "names = [i.name for i in pkgutil.walk_packages(sb3_tempo.__path__, 'sb3_tempo.') if i.name != 'sb3_tempo.cli']\n"
        "for name in names: importlib.import_module(name)\n"
        "sys.exit(1 if 'sb3_tempo.cli' in sys.modules else 0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:] or "sb3_tempo.cli was imported by a library module"


def _import_graph(imported_by: Callable[[Path, str], set[str]]) -> dict[str, set[str]]:
    """sb3_tempo module -> the sb3_tempo modules it imports (a lazy public name of the package as its module)."""
    names = set(_module_names()) | {"sb3_tempo"}
    lazy = {f"sb3_tempo.{name}": module for name, module in sb3_tempo._LAZY.items()}
    graph = {}
    for name in names:
        imported = {lazy.get(target, target) for target in imported_by(Path(importlib.util.find_spec(name).origin), name)}
        graph[name] = (imported & names) - {name}
    return graph


def find_import_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (``[a, b, ..., a]``), or ``None``."""
    visiting: list[str] = []
    done: set[str] = set()

    def walk(name: str) -> list[str] | None:
        if name in done:
            return None
        if name in visiting:
            return visiting[visiting.index(name) :] + [name]
        visiting.append(name)
        for imported in sorted(graph[name]):
            cycle = walk(imported)
            if cycle:
                return cycle
        visiting.pop()
        done.add(name)
        return None

    for name in sorted(graph):
        cycle = walk(name)
        if cycle:
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert find_import_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_import_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_function_level_imports_included() -> None:
    """No two sb3_tempo modules depend on each other, however indirectly, through any import
    statement: top-level, inside functions, or of a lazy public name (``from sb3_tempo import save_run``)."""
    cycle = find_import_cycle(_import_graph(_imported_modules))
    assert cycle is None, f"import cycle: {' -> '.join(cycle)}"


def _top_level_imports(path: Path, module: str, known: set[str]) -> set[str]:
    """The sb3_tempo modules ``path`` imports when it is imported (not inside functions, not under TYPE_CHECKING)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()

    def visit(statements: list[ast.stmt]) -> None:
        for node in statements:
            if isinstance(node, ast.If) and "TYPE_CHECKING" not in ast.unparse(node.test):
                visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)
            elif isinstance(node, ast.Import):
                found.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level else node.module
                for alias in node.names:
                    full = f"{base}.{alias.name}"
                    found.add(full if full in known else base)

    visit(ast.parse(path.read_text(), filename=str(path)).body)
    return found & known


def test_no_import_cycle_between_library_modules() -> None:
    names = set(_module_names()) | {"sb3_tempo"}
    graph = {name: _top_level_imports(Path(importlib.util.find_spec(name).origin), name, names) for name in names}
    visiting: list[str] = []
    done: set[str] = set()

    def walk(name: str) -> None:
        if name in done:
            return
        assert name not in visiting, f"import cycle: {' -> '.join(visiting[visiting.index(name):] + [name])}"
        visiting.append(name)
        for imported in sorted(graph[name]):
            walk(imported)
        visiting.pop()
        done.add(name)

    for name in sorted(graph):
        walk(name)
