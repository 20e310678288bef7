"""The import graph of ``domino``: no circle among its modules, and no function-level import of a domino module
outside the two light entry points (the CLI and the run-directory module it imports at startup), so that no lazy
import hides a circle; heavy optional libraries may be imported where they are used."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
LIGHT = {"domino.cli", "domino.runs"}  # imported by `domino --help`: their heavy imports stay inside functions
LAZY_LIBRARIES = {"matplotlib", "sklearn", "ray", "stable_baselines3", "rich", "mujoco", "torch.utils.tensorboard"}


def _modules() -> dict[str, Path]:
    mods = {}
    for path in SRC.rglob("*.py"):
        name = ".".join(path.relative_to(SRC).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = path
    return mods


MODULES = _modules()


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The domino modules an import statement loads: ``from pkg import sub`` is the submodule where one exists."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            parts = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
            base = ".".join(parts + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    out = []
    for name in names:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name and name != module:
            out.append(name)
    return out


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _imports(module: str) -> tuple[set[str], list[tuple[str, int, str]]]:
    """(domino modules imported at module level, [(function, line, imported name)] of function-level imports)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    top: set[str] = set()
    lazy: list[tuple[str, int, str]] = []

    def visit(node: ast.AST, function: str | None) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue  # annotations only
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                name = child.module if isinstance(child, ast.ImportFrom) else child.names[0].name
                if function is None:
                    top.update(_targets(child, module, path.name == "__init__.py"))
                else:
                    lazy.append((function, child.lineno, name or ""))
            visit(child, child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else function)

    visit(tree, None)
    return top, lazy


def test_no_import_circle_among_domino_modules() -> None:
    graph = {m: _imports(m)[0] for m in MODULES}
    assert len(graph) > 50 and graph["domino.training.loop"] >= {"domino.config", "domino.runs"}
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done

    def cycle_from(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n] if n in path else [m, n]
            if n not in state and (found := cycle_from(n, path + [n])):
                return found
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            assert (found := cycle_from(m, [m])) is None, " -> ".join(found)


def test_function_level_imports_are_the_light_entry_points_or_heavy_libraries() -> None:
    offenders = []
    for module in MODULES:
        for function, line, name in _imports(module)[1]:
            if module in LIGHT:
                continue
            if name.startswith("domino") or not any(name == lib or name.startswith(lib + ".") for lib in LAZY_LIBRARIES):
                offenders.append(f"{module}:{line} {function}: import {name}")
    assert not offenders, "hoist these to the module top (a circle they create is a design error):\n" + "\n".join(offenders)


def test_the_cli_starts_without_torch() -> None:
    code = "import sys, domino.cli; print(sorted(m for m in ('torch', 'gymnasium', 'mujoco') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
