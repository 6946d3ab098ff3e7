"""In-process closed loop, hybrid feedforward at switching instants (Fig. 10), outputs, CLI."""

import io
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from gacpp.core.controller import ControllerConfig
from gacpp.core.design import feedforward
from gacpp.core.filters import SwitchedFilter
from gacpp.core.models import phase_models
from gacpp.cosim import results
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.metrics import butter_highpass_sos, highpass_filtfilt
from gacpp.cosim.results import write_results
from gacpp.errors import GacppError
from gacpp.plants import GaitPattern
from gacpp.study.plotting import PlotProcess, plot_run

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


def test_result_csv_has_the_bytes_of_numpy_savetxt_across_blocks(tmp_path):
    """write_results formats rows a block at a time; the file must not depend on that."""

    rng = np.random.default_rng(3)
    n = 2 * results._CSV_BLOCK + 17  # two full blocks and a partial one
    data = {"time": np.arange(n) * TS, "x": rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n),
            "flag": (np.arange(n) % 3 == 0).astype(float)}
    data["x"][[0, 5, n - 1]] = [np.nan, -np.inf, -0.0]
    result = results.Result(data=data, units={"time": "s"}, summary={}, config={})
    text = write_results(result, tmp_path / "run")["csv"].read_text()
    expected = io.StringIO()
    np.savetxt(expected, np.column_stack(list(data.values())), delimiter=",", fmt="%.17g")
    header, body = text.split("\n", 1)
    assert header == "time [s],x [1],flag [1]"
    assert body == expected.getvalue()
    empty = results.Result(data={"time": np.zeros(0)}, units={}, summary={}, config={})
    assert write_results(empty, tmp_path / "empty")["csv"].read_text() == "time [1]\n"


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
         for name, mode, sets in (("dob", "dob", []), ("hybrid", "hybrid", []),
                                  ("paper", "gacpp", ["controller.allowance=paper"]),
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
        (["controller.Ts=-1"], "parameter 'Ts' = -1.0 refused: must be > 0"),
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


@pytest.mark.parametrize("fc, fs, n", [(100.0, 1000.0, 20000), (400.0, 1000.0, 500), (100.0, 2000.0, 64),
                                       (10.0, 100.0, 3000)])
def test_the_chatter_filter_is_scipys_butterworth_filtfilt(fc, fs, n):
    """metrics' own high-pass (written to keep scipy.signal's 0.7-1 s import off the run's path)
    against scipy.signal.butter(..., output="sos") and sosfiltfilt."""

    ref_sos = signal.butter(4, fc, btype="highpass", fs=fs, output="sos")
    np.testing.assert_allclose(np.array(butter_highpass_sos(fc, fs)), ref_sos, rtol=0, atol=1e-14)
    rng = np.random.default_rng(n)
    x = np.cumsum(rng.normal(size=n)) + 50 * np.sin(np.arange(n) * 2 * np.pi * 0.7 / fs) + 3 * np.sign(
        np.sin(np.arange(n) * 2 * np.pi * 0.35 * fs / fs))
    ref = signal.sosfiltfilt(ref_sos, x)
    np.testing.assert_allclose(highpass_filtfilt(x, fc, fs), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_the_run_path_does_not_import_scipy_signal():
    code = ("import sys; import gacpp.cosim.fmu_engine, gacpp.cosim.inprocess, gacpp.cosim.metrics, "
            "gacpp.cosim.results, gacpp.study.plotting; print('scipy.signal' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stdout + r.stderr


def test_the_default_configuration_is_stable_on_every_seed():
    """The main command's default (GACPP, DC-matched allowance filter, walkon plant) on twenty
    draws of the plant's variations and disturbances: stable, the error well under a degree."""
    for seed in range(20):
        s = simulate_inprocess(make_setup("gacpp", "walkon", 5.0, [f"plant.seed={seed}"])).summary
        assert s["stable"], (seed, s.get("unstable_reason"))
        assert s["rms_error_deg"] < 0.2 and s["saturation_fraction"] == 0.0, (seed, s)


def test_the_paper_preset_is_one_flag_away_and_an_unstable_run_says_what_to_try(tmp_path):
    """`--preset paper` (eq. 5 with alpha0 = -1, no preview) on the walkon plant ends unstable:
    the command says which phase failed and what to try, on one line, and keeps its files."""
    r = _cli("simulate", "--engine", "inprocess", "--preset", "paper", "--duration", "7", "--out", str(tmp_path / "p"))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("unstable:")]
    assert len(lines) == 1, r.stdout
    assert "swing phase from 5.000 s" in lines[0] and "try the recommended preset" in lines[0]
    summary = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert summary["stable"] is False and summary["preset"] == "paper"
    assert summary["setup"]["controller"]["allowance"] == "paper"
    assert summary["setup"]["controller"]["ff_preview"] is False
    ok = _cli("simulate", "--engine", "inprocess", "--duration", "5", "--out", str(tmp_path / "r"))
    assert ok.returncode == 0 and "unstable:" not in ok.stdout
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["stable"] is True


def test_the_plot_process_draws_reports_its_error_and_can_be_cancelled(tmp_path):
    t = np.arange(0, 2.0, 1e-3)
    data = {"time": t, "theta_ref": np.sin(t), "theta": np.sin(t), "tau": np.cos(t), "d_hat": 0 * t,
            "stance": (t < 1).astype(float), "omega": t}
    summary = {"mode": "gacpp", "scenario": "ideal", "rms_error_deg": float("nan"), "stable": False}
    ok = PlotProcess()
    ok.submit(data, summary, tmp_path / "p.png")
    assert ok.result() == tmp_path / "p.png" and (tmp_path / "p.png").stat().st_size > 10000
    (tmp_path / "a_file").write_text("")
    bad = PlotProcess()
    bad.submit(data, summary, tmp_path / "a_file" / "p.png")
    with pytest.raises(GacppError, match="plot: .*a_file"):
        bad.result()
    idle = PlotProcess()
    proc = idle._proc
    idle.cancel()
    assert proc.poll() == 0  # ended, without a plot


def test_cli_analyze_takes_plant_fields_and_prints_the_loop():
    r = _cli("analyze", "--json", "--set", "plant.resonance_hz=300", "--set", "controller.q_rel_degree=1")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["q_rel_degree"] == 1 and data["loop"]["q_rel_degree"] == 1
    assert data["loop"]["plant"]["resonance_hz"]["stance"] == pytest.approx(306.35, abs=0.1)
    assert {"pd", "hybrid", "gacpp-dc", "gacpp-paper"} <= set(data["loop"]["variants"])
    nominal = json.loads(_cli("analyze", "--json", "--plant", "nominal").stdout)
    assert nominal["loop"]["plant"]["compliance"] is False
    for bad, word in ((["--set", "plant.nope=1"], "nope"), (["--set", "pattern.x=1"], "pattern.x"),
                      (["--set", "plant.transmission_stiffness=-5"], "transmission_stiffness")):
        r = _cli("analyze", *bad)
        assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1 and word in r.stderr, r.stderr


def test_cli_identify_reads_a_result_csv_with_the_command_delay(tmp_path):
    out = tmp_path / "run"
    r = _cli("simulate", "--engine", "inprocess", "--duration", "6", "--out", str(out), "--no-plot")
    assert r.returncode == 0, r.stderr
    plain = _cli("identify", str(out / "result.csv"), "--json")
    delayed = _cli("identify", str(out / "result.csv"), "--json", "--tau-delay", "1")
    assert plain.returncode == 0 and delayed.returncode == 0, plain.stderr + delayed.stderr
    a, b = json.loads(plain.stdout), json.loads(delayed.stdout)
    assert a != b  # the delay changes what is regressed
    assert "torque delay 1" in _cli("identify", str(out / "result.csv"), "--tau-delay", "1").stdout
    r = _cli("identify", str(out / "result.csv"), "--tau-column", "nope")
    assert r.returncode != 0 and "nope" in r.stderr and len(r.stderr.strip().splitlines()) == 1
