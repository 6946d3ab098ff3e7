"""Every repository path the project names in its comments, docstrings and documents exists, and
nothing points at files outside the repository.

What counts as a named path (``PATH``): a word that starts with one of the repository's tracked
top-level folders and a slash (``gacpp/cosim/master.py``, ``fmu_src/native/README.md``,
``tests/``, ``docs/speed.md``), where the character before it is not part of a path (not a
letter, digit, ``_ . / - ~ $``: so ``resources/gacpp/...`` inside an FMU, ``~/.cache/gacpp`` and
URLs are not read as repository paths). It runs on over letters, digits, ``_ . - *`` and ``/``,
and over brace groups without spaces (``fmu_src/native/fmi{2,3}_layer.c``); trailing dots are punctuation. A ``<``
ends it, so ``fmu_src/native/<model>/`` names ``fmu_src/native/``. Files that are output
(``build/``, ``out/``) are not tracked, so not checked. The package's own folder names resolve
through ``[tool.setuptools.package-dir]`` of pyproject.toml (``gacpp/fmu_src/base/`` is
``fmu_src/base/``, as installed). ``*`` is a glob that must match something, ``{a,b}`` must exist
in every alternative. Markdown links ``[text](target)`` with a relative target are resolved from
the document's folder.

Where: the comments and docstrings (module, class, function) of every tracked Python file, the
comments of every tracked C file, and the whole text of every tracked Markdown file. Tracked
means ``git ls-files`` (tracked and new files not ignored); without git, the tree less the
ignored folders.
"""

from __future__ import annotations

import ast
import io
import itertools
import os
import re
import subprocess
import tokenize
from pathlib import Path

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
IGNORED = {".git", ".venv", "build", "out", "__pycache__", ".pytest_cache", ".ruff_cache"}
# written in pieces so that this file does not name them itself
FORBIDDEN = tuple("/".join(p) for p in (("shared", "design"), ("..", "shared"), ("shared", "paper")))


def repository_files(root: Path = ROOT) -> list[Path]:
    """The repository's files, relative to ``root``: tracked and untracked-but-not-ignored."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                             capture_output=True, check=True).stdout
        return sorted({Path(p) for p in out.decode().split("\0") if p and (root / p).is_file()})
    except (OSError, subprocess.CalledProcessError):
        files = []
        for folder, dirs, names in os.walk(root):
            dirs[:] = [d for d in dirs if d not in IGNORED and not d.endswith(".egg-info")]
            files += [Path(folder, n).relative_to(root) for n in names if not n.endswith(".pyc")]
        return sorted(files)


def _package_dirs(root: Path) -> dict[str, str]:
    """``{"gacpp/plants": "plants", ...}`` from pyproject.toml's package-dir."""
    table = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"].get("package-dir", {})
    return {name.replace(".", "/"): folder for name, folder in table.items() if folder}


def path_pattern(tops) -> re.Pattern:
    """The pattern of a named repository path, for the top-level folders ``tops``."""
    alternatives = "|".join(re.escape(t) for t in sorted(tops, key=len, reverse=True))
    return re.compile(r"(?<![\w./\-~$])(?P<path>(?:%s)/(?:[\w.\-*/]|\{[\w.,\-/]*\})*)" % alternatives)


_LINK = re.compile(r"\[[^\]\n]*\]\((?P<target>[^)\s]+)\)")


def _expand(path: str) -> list[str]:
    """``a/{b,c}.md`` -> ``a/b.md``, ``a/c.md``."""
    parts = re.split(r"\{([^}]*)\}", path)
    choices = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(parts)]
    return ["".join(c) for c in itertools.product(*choices)]


def exists(path: str, root: Path = ROOT, package_dirs: dict[str, str] | None = None) -> bool:
    """Whether the named repository path ``path`` (relative to ``root``) exists."""
    package_dirs = _package_dirs(root) if package_dirs is None else package_dirs
    for one in _expand(path):
        for prefix, folder in package_dirs.items():
            if one == prefix or one.startswith(prefix + "/"):
                one = folder + one[len(prefix):]
                break
        if "*" in one:
            if not list(root.glob(one.rstrip("/"))):
                return False
        elif one.endswith("/"):
            if not (root / one).is_dir():
                return False
        elif not (root / one).exists():
            return False
    return True


def python_text(source: str) -> list[tuple[int, str]]:
    """The comments and docstrings of a Python source, with their first line."""
    out = []
    try:
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.COMMENT:
                out.append((tok.start[0], tok.string))
    except (tokenize.TokenError, SyntaxError):
        pass
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    and isinstance(first.value.value, str)):
                out.append((first.lineno, first.value.value))
    return out


_C_TOKENS = re.compile(r'//[^\n]*|/\*.*?\*/|"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'', re.S)


def c_text(source: str) -> list[tuple[int, str]]:
    """The comments of a C source (string and character literals skipped), with their first line."""
    return [(source.count("\n", 0, m.start()) + 1, m.group()) for m in _C_TOKENS.finditer(source)
            if m.group().startswith("/")]


_NODE = re.compile(r"(?:(?<=[\s`])|^)(?P<node>(?:::\w+)+)")


def _defined(path: Path, cache: dict) -> set[str]:
    """The names of the classes and functions defined in a Python file."""
    if path not in cache:
        try:
            tree = ast.parse(path.read_text(encoding="utf-8"))
        except (OSError, SyntaxError, UnicodeDecodeError):
            cache[path] = set()
        else:
            cache[path] = {n.name for n in ast.walk(tree)
                           if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))}
    return cache[path]


def _pieces(rel: Path, source: str) -> list[tuple[int, str]]:
    """The parts of a file that are read: comments and docstrings, or a whole Markdown text."""
    if rel.suffix == ".py":
        return python_text(source)
    if rel.suffix in (".c", ".h"):
        return c_text(source)
    return [(1, source)] if rel.suffix == ".md" else []


class _Checker:
    """The named paths of one repository, checked text by text."""

    def __init__(self, root: Path, files: list[Path]):
        self.root = root
        self.pattern = path_pattern({f.parts[0] for f in files if len(f.parts) > 1} - IGNORED)
        self.package_dirs = _package_dirs(root)
        self.defined: dict = {}
        self.missing: list[tuple[str, int, str]] = []

    def text(self, rel: Path, first_line: int, text: str) -> None:
        events = [(m.start(), "path", m) for m in self.pattern.finditer(text)]
        events += [(m.start(), "node", m) for m in _NODE.finditer(text)]
        last_python = None
        for start, kind, m in sorted(events, key=lambda e: e[0]):
            line = first_line + text.count("\n", 0, start)
            if kind == "path":
                path = m["path"].rstrip(".")
                if not exists(path, self.root, self.package_dirs):
                    self.missing.append((str(rel), line, path))
                    continue
                if not path.endswith(".py"):
                    continue
                last_python = path
                after = re.match(r"(?:::\w+)+", text[m.end():]) if m["path"] == path else None
                self.nodes(rel, line, path, after.group() if after else "")
            elif last_python is None:
                self.missing.append((str(rel), line, f"{m['node']} (no Python file named before it)"))
            else:
                self.nodes(rel, line, last_python, m["node"])

    def nodes(self, rel: Path, line: int, path: str, node: str) -> None:
        for name in node.split("::")[1:]:
            if name not in _defined(self.root / path, self.defined):
                self.missing.append((str(rel), line, f"{path}::{name}"))

    def links(self, rel: Path, text: str) -> None:
        for m in _LINK.finditer(text):
            target = m["target"].split("#", 1)[0]
            if not target or re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("/"):
                continue
            if not (self.root / rel.parent / target).exists():
                self.missing.append((str(rel), 1 + text.count("\n", 0, m.start()), target))


def named_paths(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """Every ``(file, line, path)`` a comment, docstring or document names that does not exist.

    A Python file's path followed by a node id (as pytest writes them:
    ``tests/test_doc_paths.py::test_every_named_path_exists``) also names a class or function of
    that file; a node id alone (two colons and a name, after a space or a backtick) names one of
    the last Python file named before it in the same text."""
    files = repository_files(root)
    checker = _Checker(root, files)
    for rel in files:
        if rel.suffix not in (".py", ".c", ".h", ".md"):
            continue
        source = (root / rel).read_text(encoding="utf-8", errors="replace")
        for first_line, text in _pieces(rel, source):
            checker.text(rel, first_line, text)
        if rel.suffix == ".md":
            checker.links(rel, source)
    return list(dict.fromkeys(checker.missing))  # a Markdown link is also a named path: once


def outside_references(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """Every ``(file, line, text)`` of the repository that names one of FORBIDDEN."""
    found = []
    for rel in repository_files(root):
        try:
            text = (root / rel).read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        for number, line in enumerate(text.splitlines(), 1):
            for word in FORBIDDEN:
                if word in line:
                    found.append((str(rel), number, word))
    return found


def _listing(rows) -> str:
    return "\n".join(f"  {f}:{n}: {p}" for f, n, p in rows)


def test_every_named_path_exists():
    missing = named_paths()
    assert not missing, f"{len(missing)} named path(s) do not exist:\n{_listing(missing)}"


def test_nothing_points_outside_the_repository():
    found = outside_references()
    assert not found, f"{len(found)} reference(s) to files outside the repository:\n{_listing(found)}"


def test_the_pattern_reads_paths_and_only_paths(tmp_path):
    """The rules of the module docstring, on a planted tree: a missing path or test is found; an
    existing one, a glob, a brace group, a package-dir name and text that only looks like a path
    are not."""
    (tmp_path / "pyproject.toml").write_text('[tool.setuptools.package-dir]\n"pkg.sub" = "sub"\n')
    (tmp_path / "pkg").mkdir()
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "b.md").write_text("b\n")
    (tmp_path / "pkg" / "c.md").write_text("c\n")
    (tmp_path / "pkg" / "mod.py").write_text(
        '"""See pkg/b.md, pkg/{b,c}.md and pkg/*.md; pkg/sub/a.py is sub/a.py installed.\n\n'
        'An FMU holds resources/pkg/none.py; ~/pkg/none and https://x.org/pkg/none are not ours."""\n'
        "s = 'pkg/none.py in a string is code, not a comment'\n"
        "# pkg/gone.py is named here.\n")
    (tmp_path / "sub" / "c.c").write_text('/* pkg/b.md */ const char *s = "/* pkg/nope.md */"; // pkg/gone.c\n')
    (tmp_path / "pkg" / "t.py").write_text("def test_a():\n    pass\n\n\nclass K:\n    def test_b(self):\n"
                                           "        pass\n")
    (tmp_path / "doc.md").write_text("[a link](pkg/c.md), [another](pkg/nolink.md#x), `pkg/{b,d}.md`.\n"
                                     "pkg/<model>/x.md\n"
                                     "`pkg/t.py::test_a`, `::K::test_b`, `::test_c`; `pkg/t.py::K::nope`.\n")
    missing = sorted(named_paths(tmp_path))
    assert missing == [("doc.md", 1, "pkg/nolink.md"), ("doc.md", 1, "pkg/{b,d}.md"),
                       ("doc.md", 3, "pkg/t.py::nope"), ("doc.md", 3, "pkg/t.py::test_c"),
                       ("pkg/mod.py", 5, "pkg/gone.py"), ("sub/c.c", 1, "pkg/gone.c")], missing
