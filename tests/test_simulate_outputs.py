"""`gacpp simulate` into a folder that holds an earlier run's files: a run that fails leaves none
of them (they would pass for its result), and the folder's other files stay."""

import subprocess
import sys

from gacpp.cli.run import OUTPUTS


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "gacpp", *args], capture_output=True, text=True, timeout=300)


def _earlier_run(out):
    out.mkdir()
    for name in OUTPUTS:
        (out / name).write_text("an earlier run\n")
    (out / "notes.txt").write_text("mine\n")


def test_a_failed_run_leaves_no_earlier_result_behind(tmp_path):
    out = tmp_path / "out"
    _earlier_run(out)
    r = _cli("simulate", "--engine", "inprocess", "--set", "plant.J_swing=-1", "--duration", "0.1", "--out", str(out))
    assert r.returncode != 0 and "J_swing" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_run_replaces_the_earlier_result(tmp_path):
    out = tmp_path / "out"
    _earlier_run(out)
    r = _cli("simulate", "--engine", "inprocess", "--scenario", "ideal", "--duration", "0.1", "--no-plot",
             "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "result.csv", "summary.json"]
    assert (out / "result.csv").read_text().startswith("time [s]")
