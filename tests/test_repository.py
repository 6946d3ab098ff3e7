"""The repository keeps its promises to a newcomer: README's commands and CI agree."""

from pathlib import Path

from gacpp.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    return [line.strip() for line in text.splitlines() if line.startswith("    python3 -m venv")]


def test_readme_has_the_two_commands_first():
    cmds = _readme_commands()
    assert len(cmds) >= 2
    assert "gacpp simulate" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_exactly_the_readme_test_command():
    test_cmd = _readme_commands()[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in [line.strip() for line in ci]


def test_build_folder_is_ignored():
    ignored = (ROOT / ".gitignore").read_text().split()
    assert "build/" in ignored


# ------------------------------------------------------------------------------------------------
# a newcomer's first hour
# ------------------------------------------------------------------------------------------------
import os  # noqa: E402
import stat  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import pytest  # noqa: E402
import tomllib  # noqa: E402


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_python_m_gacpp_and_every_command_has_an_example():
    r = subprocess.run([sys.executable, "-m", "gacpp", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "examples:" in r.stdout.lower()
    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and "simulate" in a.choices)  # the subcommands
    for name, p in sub.choices.items():
        text = p.format_help()
        assert "example" in text.lower() and f"gacpp {name}" in text, f"gacpp {name} --help has no example"


@pytest.mark.parametrize("where", ["before", "after"])
def test_verbose_and_quiet_on_either_side_of_the_command(where):
    p = build_parser()
    for flag in ("-v", "-q"):
        args = p.parse_args([flag, "analyze"] if where == "before" else ["analyze", flag])
        assert getattr(args, "verbose" if flag == "-v" else "quiet") is True


def test_the_base_install_is_small_and_the_metadata_complete():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = " ".join(meta["dependencies"]).lower()
    for heavy in ("dask", "distributed", "canopen", "python-can", "msgpack", "bokeh", "pytest"):
        assert heavy not in base, f"{heavy} is in the base install"
    extras = meta["optional-dependencies"]
    assert {"sweep", "drive", "test"} <= set(extras)
    assert any(d.startswith("dask[distributed]") for d in extras["sweep"])
    # fmpy's private modules are used (fmpy.fmi2 internals, fmpy.ssp): an upper bound
    fmpy = next(d for d in meta["dependencies"] if d.startswith("fmpy"))
    assert "<" in fmpy
    assert meta["license"] == "MIT" and (ROOT / "LICENSE").read_text().startswith("MIT License")
    for key in ("authors", "keywords", "classifiers", "readme", "requires-python"):
        assert meta.get(key), key
    # one top-level import name in the wheel
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert all(name == "gacpp" or name.startswith("gacpp.") for name in setuptools["packages"])


@pytest.mark.integration
def test_outputs_and_fmus_have_the_umasks_mode(project_fmus, tmp_path):
    """Files are written with the mode the umask gives (0644 under 022), FMUs too."""
    out = tmp_path / "walk"
    r = subprocess.run([sys.executable, "-m", "gacpp", "simulate", "--duration", "0.3", "--out", str(out),
                        "--build-dir", str(project_fmus["dir"])], capture_output=True, text=True, timeout=300,
                       preexec_fn=lambda: os.umask(0o022))
    assert r.returncode == 0, r.stderr
    files = sorted(out.iterdir())
    assert {f.name for f in files} == {"result.csv", "summary.json", "plot.png"}
    assert {f.name: _mode(f) for f in files} == {f.name: 0o644 for f in files}
    umask = os.umask(0)
    os.umask(umask)
    for name in ("GacppController", "ExoKneePlant", "GaitPattern"):
        assert _mode(project_fmus[name]) == 0o666 & ~umask, name


@pytest.mark.integration
def test_every_built_fmu_runs_under_plain_fmpy_simulate(project_fmus, tmp_path):
    """`fmpy simulate FMU`, no options, for every FMU the build wrote (CanopenDrive on its
    emulated drive): each exits 0 and writes its default experiment."""
    fmus = sorted(Path(project_fmus["dir"]).glob("*.fmu"))
    assert len(fmus) >= 4
    fmpy = Path(sys.executable).parent / "fmpy"
    env = {**os.environ, "PATH": f"{fmpy.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    for fmu in fmus:
        r = subprocess.run([str(fmpy), "simulate", str(fmu), "--output-file", str(tmp_path / f"{fmu.stem}.csv")],
                           capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
        assert r.returncode == 0, f"{fmu.name}: {r.stderr[-2000:]}"
        rows = (tmp_path / f"{fmu.stem}.csv").read_text().splitlines()
        assert len(rows) > 10, fmu.name
