"""`gacpp identify` on a log simulated with the project's own plant (J, B other than the paper's)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.results import write_results
from gacpp.plants import GaitPattern, KneePlant, scenario

TRUE = {"stance": (0.05, 50.0), "swing": (0.008, 3.0)}


def _log(path, n=8000, seed=0):
    rng = np.random.default_rng(seed)
    plant = KneePlant(scenario("ideal", J_stance=TRUE["stance"][0], B_stance=TRUE["stance"][1],
                               J_swing=TRUE["swing"][0], B_swing=TRUE["swing"][1]))
    pattern = GaitPattern()
    rows = []
    for k in range(n):
        t = k * 1e-3
        ref, st = pattern.reference(t)
        grav = -70.5 * 9.81 * 0.457 * math.sin(plant.theta) if st else 11.0 * 9.81 * 0.237 * math.sin(plant.theta)
        kd = 20.0 if st else 1.0  # velocity feedback that keeps the 1-kHz loop stable in both phases
        tau = 600.0 * (ref - plant.theta) - kd * plant.omega + grav + rng.uniform(-10, 10)
        rows.append((t, plant.theta, tau, int(st)))
        plant.step(tau, st, 1e-3)
    with open(path, "w") as fh:
        fh.write("time,theta,tau,stance\n")
        for r in rows:
            fh.write(f"{r[0]:.6f},{r[1]:.17g},{r[2]:.17g},{r[3]}\n")


def _run(*args):
    return subprocess.run([sys.executable, "-m", "gacpp.cli", "identify", *args], capture_output=True, text=True)


def test_identify_recovers_simulated_parameters(tmp_path):
    log = tmp_path / "log.csv"
    _log(log)
    r = _run(str(log), "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    for phase, (J, B) in TRUE.items():
        est = data[phase]
        assert est["identifiable"] and est["n_steps"] == 4
        assert est["J"]["mean"] == pytest.approx(J, rel=0.01)
        assert est["B"]["mean"] == pytest.approx(B, rel=0.01)
        assert est["J"]["min"] <= est["J"]["mean"] <= est["J"]["max"]
    text = _run(str(log))
    assert text.returncode == 0 and "stance" in text.stdout and "swing" in text.stdout


def _rows(n=30):
    return [[f"{k * 1e-3:.3f}", "0.1", "1.0", "1"] for k in range(n)]


def _bad_missing_column():
    return "time,theta,stance\n" + "".join(f"{r[0]},{r[1]},{r[3]}\n" for r in _rows())


def _bad_time():
    rows = _rows()
    rows[12][0], rows[13][0] = rows[13][0], rows[12][0]
    return "time,theta,tau,stance\n" + "".join(",".join(r) + "\n" for r in rows)


def _bad_nan():
    rows = _rows()
    rows[17][1] = "nan"
    return "time,theta,tau,stance\n" + "".join(",".join(r) + "\n" for r in rows)


@pytest.mark.parametrize("make, match", [(_bad_missing_column, "tau"), (_bad_time, "time"), (_bad_nan, "theta")])
def test_identify_bad_logs(tmp_path, make, match):
    log = tmp_path / "bad.csv"
    log.write_text(make())
    r = _run(str(log))
    assert r.returncode != 0
    assert match in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_identify_missing_file(tmp_path):
    r = _run(str(tmp_path / "nope.csv"))
    assert r.returncode != 0 and "not found" in r.stderr


def test_identify_reads_result_csv_and_says_once_why_stance_is_refused(tmp_path):
    """`gacpp identify out/walk/result.csv` on a 14-bit walkon log: the header's units are
    understood, and the refused stance is reported once (the table's note), with its cause."""
    write_results(simulate_inprocess(make_setup("pd", "walkon", 6.0, ["plant.seed=1"])), tmp_path)
    r = _run(str(tmp_path / "result.csv"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("stance not identifiable") == 1 and "not identifiable" not in r.stderr
    assert "quantum against motion" in r.stdout
