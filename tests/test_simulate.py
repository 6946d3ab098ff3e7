"""In-process closed loop, hybrid feedforward at switching instants (Fig. 10), outputs, CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from gacpp.core.controller import ControllerConfig
from gacpp.core.design import feedforward
from gacpp.core.filters import SwitchedFilter
from gacpp.core.models import phase_models
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.results import write_results
from gacpp.study.plotting import plot_run
from gacpp.plants import GaitPattern

TS = 1e-3


def test_feedforward_references_nearly_agree_at_switching_instants():
    """Fig. 10: the stance and swing feedforward blocks, fed the same reference, give nearly the
    same r at the switching instants (where the planned knee velocity is zero), although they
    differ by a lot in mid-phase."""
    models = phase_models(TS)
    cfg = ControllerConfig()
    tfs = [feedforward(models[p], cfg.Kp, cfg.Kd, cfg.ff_extrapolation) for p in ("stance", "swing")]
    both = SwitchedFilter([n for n, _ in tfs], [d for _, d in tfs], "parallel")
    pattern = GaitPattern()
    n = 6000
    refs = [pattern.reference(k * TS) for k in range(n)]
    both.fill(refs[0][0], refs[0][0])
    diff = []
    for theta_ref, _ in refs:
        both.step(theta_ref, 0)
        r_st, r_sw = both.yh[0][0], both.yh[1][0]
        diff.append(r_st - r_sw)
    diff = np.degrees(np.abs(diff))
    stance = np.array([s for _, s in refs])
    switches = np.flatnonzero(np.diff(stance.astype(int))) + 1
    assert len(switches) >= 5
    at_switch = diff[switches]
    assert np.max(at_switch) < 0.05  # deg
    assert np.max(at_switch) < 0.01 * np.max(diff)


def test_inprocess_run_summary_and_files(tmp_path):
    setup = make_setup("gacpp", "ideal", 3.0, ["controller.allowance=dc"])
    result = simulate_inprocess(setup)
    s = result.summary
    for key in ("rms_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index", "stable"):
        assert key in s
    assert s["stable"] and s["rms_error_deg"] < 0.2 and s["max_abs_tau_nm"] < 115
    assert s["window_s"][0] == pytest.approx(2.0)
    assert len(result.data["time"]) == 3000
    np.testing.assert_array_equal(result.data["time"], np.arange(3000) * TS)
    paths = write_results(result, tmp_path / "run")
    paths["plot"] = plot_run(result.data, result.summary, tmp_path / "run" / "plot.png")
    header = paths["csv"].read_text().splitlines()[0]
    assert header.startswith("time [s],theta_ref [rad],stance [1],theta [rad]")
    assert "tau [N.m]" in header
    loaded = np.loadtxt(paths["csv"], delimiter=",", skiprows=1)
    np.testing.assert_array_equal(loaded[:, 6], result.data["tau"])  # 17 significant digits
    summary = json.loads(paths["summary"].read_text())
    assert summary["setup"]["controller"]["allowance"] == "dc"
    assert paths["plot"].stat().st_size > 10_000
    assert not list((tmp_path / "run").glob(".*tmp*"))  # nothing half-written left behind


def test_runs_are_deterministic_and_seed_matters():
    a = simulate_inprocess(make_setup("hybrid", "walkon", 2.5)).data["theta"]
    b = simulate_inprocess(make_setup("hybrid", "walkon", 2.5)).data["theta"]
    c = simulate_inprocess(make_setup("hybrid", "walkon", 2.5, ["plant.seed=11"])).data["theta"]
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-6


def test_paper_ranking_on_the_ideal_plant():
    """Conventional DOB with the mean model: unstable (torque banging between the limits);
    hybrid DOB: stable; GACPP with the paper's allowance filter: stable, but left with the
    b0/b1 gravity residual; DC-matched allowance filter: the residual is gone."""
    s = {name: simulate_inprocess(make_setup(mode, "ideal", 4.0, sets)).summary
         for name, mode, sets in (("dob", "dob", []), ("hybrid", "hybrid", []), ("paper", "gacpp", ["controller.allowance=paper"]),
                                  ("dc", "gacpp", ["controller.allowance=dc"]))}
    assert not s["dob"]["stable"] and s["dob"]["saturation_fraction"] > 0.1
    assert s["hybrid"]["stable"] and s["paper"]["stable"] and s["dc"]["stable"]
    assert s["dc"]["rms_error_deg"] < 0.1 * s["paper"]["rms_error_deg"]


@pytest.mark.parametrize(
    "sets, match",
    [
        (["controller.q_cutoff_hz=abc"], "expected a number"),
        (["plant.no_such=1"], "plant has no parameter 'no_such'"),
        (["robot.Kp=1"], "role 'robot'"),
        (["controller.Kp"], "expected ROLE.NAME=VALUE"),
        (["plant.delay=maybe"], "expected a Boolean"),
        (["controller.Ts=-1"], "Ts must be"),
    ],
)
def test_bad_set_messages(sets, match):
    with pytest.raises(ValueError, match=match):
        make_setup("gacpp", "walkon", 1.0, sets)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "gacpp.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_simulate_and_errors(tmp_path):
    r = _cli("simulate", "--engine", "inprocess", "--controller", "hybrid", "--scenario", "ideal",
             "--duration", "2.5", "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert "rms_error_deg" in r.stdout
    assert (tmp_path / "o" / "summary.json").exists() and (tmp_path / "o" / "plot.png").exists()
    bad = _cli("simulate", "--set", "plant.J_swing=-1", "--out", str(tmp_path / "x"))
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1 and "J_swing" in bad.stderr
    assert not (tmp_path / "x").exists()
    assert _cli("simulate", "--duration", "0").returncode != 0
    v = _cli("--version")
    assert v.returncode == 0 and "gacpp" in v.stdout


def test_cli_analyze_json():
    r = _cli("analyze", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["phases"]["stance"]["sampling_zero"] == pytest.approx(-0.508, abs=5e-4)
    assert data["phases"]["swing"]["zd_over_g"]["gacpp-paper"]["0.1Hz"] == pytest.approx(0.7215, abs=1e-3)
