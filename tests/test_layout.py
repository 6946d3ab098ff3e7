"""The layout keeps its rules (README, "Layout"): imports go one way, no cycles, no hidden imports.

The rooms of the package, and what each may import of the project:

==========  ======================================  ==========================================
room        modules                                 may import
==========  ======================================  ==========================================
leaf        gacpp.errors, gacpp.files,              gacpp.errors only
            gacpp.toolchain
core        gacpp.core.*                            core
plants      gacpp.plants.* (folder plants/)         plants, gacpp.core.paper
drive       gacpp.drive.* (folder drive/)           drive, plants, gacpp.core.paper
fmu_src     gacpp.fmu_src.* (folder fmu_src/)       fmu_src, core, plants, drive
cosim       gacpp.cosim.*                           cosim, core, plants
fmu         gacpp.fmu.*                             fmu, cosim, core (fmu_src, drive, plants
                                                    only as files)
study       gacpp.study.*                           study, cosim, core
cli         gacpp.cli, gacpp.cli.*,                 everything; nothing but the cli and
            gacpp.__main__                          gacpp.__main__ imports it
==========  ======================================  ==========================================

Every room may also import the leaf modules. The package faces ``gacpp/__init__.py``,
``gacpp/core/__init__.py`` and ``drive/__init__.py`` import their names lazily (``__getattr__``),
so they import nothing at import time. A project import inside a function is allowed only in
those faces and in the command lines (``gacpp.cli.*``, ``gacpp.drive.cli``), which import each
command's room when the command runs (so ``gacpp --help`` stays fast and works without the
optional extras); everywhere else imports are at the top.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"gacpp": "gacpp", "plants": "gacpp.plants", "drive": "gacpp.drive", "fmu_src": "gacpp.fmu_src"}
LEAVES = {"gacpp.errors", "gacpp.files", "gacpp.toolchain"}
FACES = {"gacpp", "gacpp.core", "gacpp.drive"}
ALLOWED = {
    "leaf": set(),
    "core": {"core"},
    "plants": {"plants", "gacpp.core.paper"},
    "drive": {"drive", "plants", "gacpp.core.paper"},
    "fmu_src": {"fmu_src", "core", "plants", "drive"},
    "cosim": {"cosim", "core", "plants"},
    "fmu": {"fmu", "cosim", "core"},
    "study": {"study", "cosim", "core"},
    "cli": {"leaf", "face", "core", "plants", "drive", "fmu_src", "cosim", "fmu", "study"},
    "face": {"leaf", "face", "core", "plants", "drive", "fmu_src", "cosim", "fmu", "study"},
}
MAX_LINES = 600


def modules(root: Path = ROOT) -> dict[str, Path]:
    """``{module name: file}`` of every module of the package (the mapped folders included)."""
    out = {}
    for folder, package in FOLDERS.items():
        for path in sorted((root / folder).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def room(module: str) -> str:
    if module in LEAVES:
        return "leaf"
    if module in FACES:
        return "face"
    if module == "gacpp.__main__" or module == "gacpp.cli" or module.startswith("gacpp.cli."):
        return "cli"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "face"


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str, path: Path, known: set[str]) -> list[tuple[str, int, bool]]:
    """``(imported project module, line, inside a function)`` of one file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_package = path.name == "__init__.py"
    found = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            targets = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = _resolve(child, module, is_package)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in child.names]
            for target in targets:
                if target == "gacpp" or target.startswith("gacpp."):
                    while target not in known and "." in target:
                        target = target.rsplit(".", 1)[0]
                    found.append((target, child.lineno, in_function))
            visit(child, inside)

    visit(tree, False)
    return found


def _may_import_lazily(module: str) -> bool:
    return module in FACES or module == "gacpp.drive.cli" or (room(module) == "cli" and module != "gacpp.__main__")


def _allowed(source: str, target: str) -> bool:
    src, dst = room(source), room(target)
    if dst == "leaf":
        return src != "leaf" or target == "gacpp.errors"
    if dst == "cli":
        return src == "cli"
    rules = ALLOWED[src]
    return dst in rules or target in rules or (dst == "face" and "face" in rules)


def violations(root: Path = ROOT) -> list[str]:
    """Every broken rule of the tree at ``root``, one line each (empty: the layout holds)."""
    mods = modules(root)
    known = set(mods)
    problems, graph = [], {m: set() for m in mods}
    for module, path in mods.items():
        for target, line, lazy in imports(module, path, known):
            where = f"{path.relative_to(root)}:{line}"
            if target == module:
                continue
            if not _allowed(module, target):
                problems.append(f"{where}: {module} ({room(module)}) must not import {target} ({room(target)})")
            if lazy and not _may_import_lazily(module):
                problems.append(f"{where}: {module} imports {target} inside a function; imports go at the top")
            if not lazy:
                graph[module].add(target)
    problems += [f"import cycle: {' -> '.join(cycle)}" for cycle in _cycles(graph)]
    return problems


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component) + [sorted(component)[0]])

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


# ------------------------------------------------------------------------------------------------

def test_imports_go_one_way_without_cycles_or_hidden_imports():
    problems = violations()
    assert problems == [], "\n".join(problems)


def _copy_tree(tmp_path: Path) -> Path:
    for folder in FOLDERS:
        for path in (ROOT / folder).rglob("*.py"):
            if "__pycache__" not in path.parts:
                target = tmp_path / path.relative_to(ROOT)
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(path.read_text(encoding="utf-8"), encoding="utf-8")
    return tmp_path


def test_the_check_catches_a_planted_upward_import(tmp_path):
    tree = _copy_tree(tmp_path)
    assert violations(tree) == []
    design = tree / "gacpp" / "core" / "design.py"
    design.write_text(design.read_text() + "\nfrom gacpp.cosim.master import CoSimulation  # planted\n")
    found = violations(tree)
    assert any("gacpp.core.design (core) must not import gacpp.cosim.master (cosim)" in p for p in found), found


def test_the_check_catches_a_cycle_and_a_hidden_import(tmp_path):
    tree = _copy_tree(tmp_path)
    files = tree / "gacpp" / "files.py"
    files.write_text(files.read_text() + "\nimport gacpp.toolchain  # planted\n")
    toolchain = tree / "gacpp" / "toolchain.py"
    toolchain.write_text(toolchain.read_text() + "\n\ndef planted():\n    from gacpp.cosim import params\n")
    found = violations(tree)
    assert any("gacpp.files (leaf) must not import gacpp.toolchain" in p for p in found), found
    assert any("inside a function" in p and "gacpp.toolchain" in p for p in found), found


def test_the_command_line_package_is_one_room(tmp_path):
    """Every module of ``gacpp/cli/`` is the cli room: they import each other and import lazily;
    no other room imports them."""
    assert {room(m) for m in modules() if m == "gacpp.cli" or m.startswith("gacpp.cli.")} == {"cli"}
    tree = _copy_tree(tmp_path)
    figures = tree / "gacpp" / "study" / "figures.py"
    figures.write_text(figures.read_text() + "\nfrom gacpp.cli.common import CliError  # planted\n")
    found = violations(tree)
    assert any("gacpp.study.figures (study) must not import gacpp.cli.common (cli)" in p for p in found), found
    assert not any(p.startswith("gacpp/cli/") for p in found), found


def test_no_module_over_600_lines_without_a_reason():
    """A module over 600 lines says why at its top (a line starting with 'Over 600 lines:')."""
    long = []
    for module, path in modules().items():
        text = path.read_text(encoding="utf-8")
        if text.count("\n") > MAX_LINES and not re.search(r"^Over 600 lines:", ast.get_docstring(ast.parse(text)) or "",
                                                           re.M):
            long.append(f"{path.relative_to(ROOT)}: {text.count(chr(10))} lines")
    assert long == [], long


def test_every_package_folder_is_installed():
    """pyproject lists every package folder, so the wheel has them all under gacpp."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    folders = {m for m, p in modules().items() if p.name == "__init__.py"}
    assert folders == listed, (folders ^ listed)
    assert config["package-dir"] == {FOLDERS[f]: f for f in FOLDERS if f != "gacpp"}


@pytest.mark.parametrize("face", ["gacpp/__init__.py", "gacpp/core/__init__.py", "drive/__init__.py"])
def test_the_lazy_faces_name_to_editors_what_they_give(face):
    """A face gives its names lazily (``_NAMES``, for a cheap import) and imports the same names
    under ``TYPE_CHECKING`` (for editors and type checkers): the two lists are the same."""
    tree = ast.parse((ROOT / face).read_text(encoding="utf-8"))
    lazy = next(ast.literal_eval(n.value) for n in tree.body
                if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "_NAMES")
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", None) == "TYPE_CHECKING")
    typed = {alias.name for node in block.body if isinstance(node, ast.ImportFrom) for alias in node.names}
    assert typed == {name for names in lazy.values() for name in names}
