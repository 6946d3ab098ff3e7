"""docs/speed.md and its generator, benchmarks/speed_doc.py: every figure a benchmark prints has a
description, every description is of a figure a benchmark prints, and the document names only such
figures. No timing is asserted.

A quick run of every benchmark takes minutes (the sweep starts Dask clusters, cosim.py runs the
command line), so the names are checked two ways: read from the print statements of each
benchmark (``printed_templates``: literal names, names built from a loop over literal values, and
the keys of a dict a function of the benchmark returns), and, for a benchmark that builds its
names at run time (``RUN_IN_TEST``, native.py), from a real quick run of the generator.
"""

from __future__ import annotations

import ast
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEED_MD = ROOT / "docs" / "speed.md"
RUN_IN_TEST = ("controller_step", "native")  # run by test_a_quick_run_documents_what_the_benchmarks_print


def _speed_doc():
    spec = importlib.util.spec_from_file_location("speed_doc", ROOT / "benchmarks" / "speed_doc.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("speed_doc", module)
    spec.loader.exec_module(module)
    return module


sd = _speed_doc()

# ------------------------------------------------------------------------------------------------
# the names in the print statements
# ------------------------------------------------------------------------------------------------
DYNAMIC = object()  # a name part that the source does not give


def _constants(node) -> list | None:
    """The values of a literal tuple or list of constants (or of tuples of constants)."""
    if isinstance(node, ast.Constant):
        return [node.value]
    if isinstance(node, (ast.Tuple, ast.List)):
        out = []
        for elt in node.elts:
            if isinstance(elt, ast.Constant):
                out.append(elt.value)
            elif isinstance(elt, ast.Tuple) and all(isinstance(e, ast.Constant) for e in elt.elts):
                out.append(tuple(e.value for e in elt.elts))
            else:
                return None
        return out
    return None


def _returned_keys(tree: ast.Module, name: str) -> list | None:
    """The string keys of the dict displays the module's function ``name`` returns."""
    for fn in tree.body:
        if isinstance(fn, ast.FunctionDef) and fn.name == name:
            keys = []
            for node in ast.walk(fn):
                if isinstance(node, ast.Return) and node.value is not None:
                    if not isinstance(node.value, ast.Dict):
                        return None
                    if not all(isinstance(k, ast.Constant) and isinstance(k.value, str) for k in node.value.keys):
                        return None
                    keys += [k.value for k in node.value.keys]
            return keys or None
    return None


def _loop_bindings(tree: ast.Module, loop: ast.For) -> dict[str, list]:
    """What the loop's target names take, where the source says it."""
    values, target = None, loop.target
    it = loop.iter
    if (isinstance(it, ast.Call) and isinstance(it.func, ast.Attribute) and it.func.attr == "items"
            and isinstance(it.func.value, ast.Call) and isinstance(it.func.value.func, ast.Name)):
        keys = _returned_keys(tree, it.func.value.func.id)
        if keys is not None and isinstance(target, ast.Tuple) and isinstance(target.elts[0], ast.Name):
            return {target.elts[0].id: keys}
        return {}
    values = _constants(it)
    if values is None:
        return {}
    if isinstance(target, ast.Name):
        return {target.id: values}
    if isinstance(target, ast.Tuple) and all(isinstance(e, ast.Name) for e in target.elts):
        if all(isinstance(v, tuple) and len(v) == len(target.elts) for v in values):
            return {e.id: [v[i] for v in values] for i, e in enumerate(target.elts)}
    return {}


def _name_parts(arg) -> list | None:
    """The parts of a printed line's name (before ``[`` or ``: ``): text, or a list of the
    placeholder's alternatives (DYNAMIC when unknown); None when the line is not ``name: value``."""
    pieces = [arg] if isinstance(arg, ast.Constant) else list(arg.values) if isinstance(arg, ast.JoinedStr) else []
    parts = []
    for piece in pieces:
        if isinstance(piece, ast.Constant):
            text = str(piece.value)
            cut = min((i for i in (text.find("["), text.find(": ")) if i >= 0), default=-1)
            if cut >= 0:
                return parts + [text[:cut]]
            parts.append(text)
        else:
            parts.append(piece)
    return None


def printed_templates(path: Path) -> list[str | re.Pattern]:
    """Every name a benchmark prints on stdout, as a name or as a pattern for names built at run time."""
    tree = ast.parse(path.read_text())
    out: list = []

    def visit(node, env):
        if isinstance(node, ast.For):
            env = {**env, **_loop_bindings(tree, node)}
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print"
                and node.args and not any(k.arg == "file" for k in node.keywords)):
            parts = _name_parts(node.args[0])
            if parts is not None:
                out.extend(_templates(parts, env))
        for child in ast.iter_child_nodes(node):
            visit(child, env)

    visit(tree, {})
    return out


def _templates(parts, env) -> list[str | re.Pattern]:
    """The names a print statement's name parts give: one per alternative, or a pattern."""
    names = [""]
    dynamic = False
    for part in parts:
        if isinstance(part, str):
            names = [n + part for n in names]
            continue
        value = part.value
        choices = env.get(value.id) if isinstance(value, ast.Name) else None
        if choices is None:
            dynamic = True
            names = [n + "\0" for n in names]
        else:
            names = [n + str(c) for n in names for c in choices]
    if not dynamic:
        return names
    return [re.compile(".+".join(re.escape(p) for p in n.split("\0"))) for n in names]


def _matches(template, name: str) -> bool:
    return template == name if isinstance(template, str) else template.fullmatch(name) is not None


def _everything(template) -> bool:
    """A name that is all placeholder: the source does not say what it is."""
    return isinstance(template, re.Pattern) and template.pattern == ".+"


@pytest.mark.parametrize("bench", list(sd.BENCHMARKS))
def test_descriptions_match_the_print_statements(bench):
    """Each name a print statement gives has a description, and each description is of a name a
    print statement gives; a benchmark whose names the source does not give must be run by the
    quick-run test below."""
    templates = printed_templates(ROOT / sd.script(bench))
    assert templates, f"{sd.script(bench)} prints no 'name: value' line"
    described = sd.DESCRIPTIONS[bench]
    if any(_everything(t) for t in templates):
        assert bench in RUN_IN_TEST, (f"{sd.script(bench)} prints names built at run time; add it to RUN_IN_TEST "
                                      "so that the quick run checks them")
        templates = [t for t in templates if not _everything(t)]
    else:
        stale = [n for n in described if not any(_matches(t, n) for t in templates)]
        assert not stale, f"described but not printed by {sd.script(bench)}: {stale}"
    for t in templates:
        assert any(_matches(t, n) for n in described), (
            f"{sd.script(bench)} prints {t if isinstance(t, str) else t.pattern!r} without a description")


def test_the_reader_of_print_statements(tmp_path):
    """Literal names, bracketed names, loops over literal values, keys of a returned dict; a name
    built from a value the source does not give is a pattern; stderr and other lines are not names."""
    src = tmp_path / "b.py"
    src.write_text(
        "import sys\n"
        "def parts():\n    return {'a_s': 1.0, 'b_s': 2.0}\n"
        "def main(x):\n"
        "    print(f'plain_us: {x:.2f}')\n"
        "    print('fixed: skipped')\n"
        "    for role in ('p', 'q'):\n        print(f'step_us[{role}]: {x}')\n"
        "    for key, label in (('w1', 'one'), ('w2', 'two')):\n        print(f'{label}_runs: {x}')\n"
        "    for name, v in parts().items():\n        print(f'{name}: {v}')\n"
        "    for name in x:\n        print(f'{name}_rtf: {x}')\n"
        "    print(f'wrote {x}')\n"
        "    print(f'note: {x}', file=sys.stderr)\n")
    got = [t if isinstance(t, str) else t.pattern for t in printed_templates(src)]
    assert got == ["plain_us", "fixed", "step_us", "one_runs", "two_runs", "a_s", "b_s", ".+_rtf"], got


# ------------------------------------------------------------------------------------------------
# the generator on a planted benchmark
# ------------------------------------------------------------------------------------------------
def test_parse_output():
    rows = sd.parse_output("a_us: 1.5\n\nb_us[x, y]: 2   (rounds: 1, 2)\nc: some words\n", "cmd")
    assert rows == [("a_us", None, "1.5"), ("b_us", "x, y", "2   (rounds: 1, 2)"), ("c", None, "some words")]
    with pytest.raises(ValueError, match="line 2 'total 3 us' is not a 'name: value' line"):
        sd.parse_output("a_us: 1\ntotal 3 us\n", "cmd")
    with pytest.raises(ValueError, match="prints 'a_us' a second time"):
        sd.parse_output("a_us: 1\na_us: 2\n", "cmd")


@pytest.fixture
def planted(tmp_path, monkeypatch):
    """A benchmark that prints a different value on each run (a counter file) and one name that
    has no description yet."""
    script = tmp_path / "planted.py"
    script.write_text(
        "from pathlib import Path\n"
        f"c = Path({str(tmp_path / 'count')!r})\n"
        "k = int(c.read_text()) if c.exists() else 0\n"
        "c.write_text(str(k + 1))\n"
        "print(f'step_us: {[3.5, 1.25, 2.0][k % 3]:.2f}')\n"
        "print(f'call_us[get, real]: {0.5:.2f}')\n"
        "print(f'loop: {\"c\" if k else \"python\"}')\n"
        "print(f'new_figure_us: {k}')\n"
        "print(f'over: {k} of 9 (period 1 ms)')\n"
        "print(f'rate: {k + 1:.2f}   (rounds: {k}, {k + 1})')\n")
    monkeypatch.setitem(sd.BENCHMARKS, "planted", sd.Benchmark(str(script), (), "A planted benchmark.",
                                                                takes_build_dir=False))
    monkeypatch.setitem(sd.DESCRIPTIONS, "planted", {"step_us": ("us", "one step"),
                                                     "call_us": ("us", "the call {label}"),
                                                     "loop": ("text", "which loop ran"),
                                                     "over": ("count", "cycles over one period"),
                                                     "rate": ("runs/s", "a rate")})
    return tmp_path


def test_an_undescribed_figure_stops_the_run_and_nothing_is_written(planted, capsys):
    out = planted / "speed.md"
    assert sd.main(["--only", "planted", "--repeat", "3", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "without a description: new_figure_us" in err and "DESCRIPTIONS['planted']" in err
    assert (planted / "count").read_text() == "1"  # it stopped after the first run
    assert not out.exists() and not list(planted.glob(".speed.md*"))


def test_the_document_gives_ranges_units_meanings_and_the_command(planted, monkeypatch):
    monkeypatch.setitem(sd.DESCRIPTIONS["planted"], "new_figure_us", ("us", "a new figure"))
    out = planted / "speed.md"
    assert sd.main(["--only", "planted", "--repeat", "3", "--out", str(out)]) == 0
    text = out.read_text()
    assert f"Printed by `python {planted / 'planted.py'}`:" in text
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:5]]
            for r in text.splitlines() if r.startswith("| `")}
    assert rows == {"`step_us`": ["1.25-3.50", "us", "one step"],
                    "`call_us[get, real]`": ["0.50", "us", "the call get, real"],
                    "`loop`": ["python / c", "", "which loop ran"],
                    "`new_figure_us`": ["0-2", "us", "a new figure"],
                    "`over`": ["0-2 of 9 (period 1 ms)", "count", "cycles over one period"],
                    "`rate`": ["1.00-3.00", "runs/s", "a rate"]}
    assert "3 runs of every benchmark, interleaved" in text and "load average (1 min)" in text
    assert "Quick run" not in text


# ------------------------------------------------------------------------------------------------
# the real benchmarks, and the committed document
# ------------------------------------------------------------------------------------------------
def _documented(text: str) -> dict[str, list[str]]:
    """``{benchmark: [figure names as printed]}`` of a speed document."""
    by_title = {sd.title(b): b for b in sd.BENCHMARKS}
    out: dict[str, list[str]] = {}
    bench = None
    for line in text.splitlines():
        if line.startswith("## "):
            bench = by_title.get(line[3:].strip())
            assert bench is not None, f"a section for an unknown benchmark: {line}"
            out[bench] = []
        elif line.startswith("| `") and bench is not None:
            out[bench].append(line.split("`")[1])
    return out


def _base(name: str) -> str:
    return name.split("[", 1)[0]


@pytest.mark.integration
def test_a_quick_run_documents_what_the_benchmarks_print(project_fmus, tmp_path):
    """The generator on tiny settings for the benchmarks in RUN_IN_TEST: it writes the document,
    every figure of it is described, and every description of those benchmarks is printed."""
    out = tmp_path / "speed.md"
    assert sd.main(["--quick", "--only", ",".join(RUN_IN_TEST), "--build-dir", str(project_fmus["dir"]),
                    "--out", str(out)]) == 0
    text = out.read_text()
    assert "**Quick run**" in text
    documented = _documented(text)
    assert set(documented) == set(RUN_IN_TEST)
    for bench, names in documented.items():
        bases = {_base(n) for n in names}
        assert bases == set(sd.DESCRIPTIONS[bench]), (bench, bases ^ set(sd.DESCRIPTIONS[bench]))


def test_the_committed_document_names_only_printed_figures():
    """docs/speed.md is a full run (not --quick) of every benchmark, and each figure it names is
    described and printed by its benchmark's source (or, for RUN_IN_TEST, described: the quick
    run holds those descriptions to the printed names)."""
    text = SPEED_MD.read_text()
    assert "**Quick run**" not in text, "docs/speed.md holds a --quick run: run python benchmarks/speed_doc.py"
    documented = _documented(text)
    assert set(documented) == set(sd.BENCHMARKS)
    for bench, names in documented.items():
        if not names:
            assert f"## {sd.title(bench)}\n\nNot run: " in text, bench
            continue
        templates = [t for t in printed_templates(ROOT / sd.script(bench)) if not _everything(t)]
        for name in names:
            assert _base(name) in sd.DESCRIPTIONS[bench], f"docs/speed.md: {name} of {bench} is not described"
            if bench not in RUN_IN_TEST:
                assert any(_matches(t, _base(name)) for t in templates), \
                    f"docs/speed.md: {name} is not printed by {sd.script(bench)}"
