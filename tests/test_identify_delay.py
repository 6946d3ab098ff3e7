"""The torque delay: one definition offline and online, and its estimate from logs with known delays.

Logs: the project's closed loop in-process (walkon plant: 14-bit encoder, two-mass transmission,
1-kHz torque lag, bus delay ``plant.delay_s``), and the default run itself (``gacpp simulate``
then ``gacpp identify`` without ``--tau-delay``).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from gacpp.core.identify import (
    PhaseRLS,
    TorqueDelayLine,
    acting_torque,
    align_torque,
    estimate_tau_delay,
    identify,
)
from gacpp.cosim.inprocess import make_setup, simulate_inprocess

DELAY_SETS = {0: ["plant.delay=false"], 1: [], 2: ["plant.delay_s=0.002"]}


# ---------------------------------------------------------------------------------------------
# the definition


def test_acting_torque_is_the_command_of_row_k_minus_d():
    tau = np.arange(10.0)
    np.testing.assert_array_equal(acting_torque(tau, 2)[2:], tau[:-2])
    assert np.all(np.isnan(acting_torque(tau, 2)[:2]))
    np.testing.assert_array_equal(acting_torque(tau, -1)[:-1], tau[1:])
    np.testing.assert_array_equal(acting_torque(tau, 0), tau)
    t, th, tq, st = align_torque(tau * 1e-3, tau + 100, tau, tau > 4, 3)
    np.testing.assert_array_equal(th - 100, tq + 3)            # row k's angle with command k - 3
    assert t[0] == pytest.approx(3e-3) and st.dtype == bool
    t, th, tq, _ = align_torque(tau * 1e-3, tau, tau, tau > 4, 1, first_row=4)
    assert th[0] == 4 and tq[0] == 3 and th.size == 6
    with pytest.raises(ValueError, match="first_row must be >= tau_delay = 2"):
        align_torque(tau, tau, tau, tau, 2, first_row=1)
    t, th, tq, _ = align_torque(tau, tau, tau, tau, -1, first_row=2, stop_row=8)
    np.testing.assert_array_equal(th, np.arange(2.0, 8.0))
    np.testing.assert_array_equal(tq, th + 1)
    with pytest.raises(ValueError, match="stop_row must be <= 9"):
        align_torque(tau, tau, tau, tau, -1, stop_row=10)
    with pytest.raises(ValueError, match=r"tau_delay must be an integer from -1000 to 1000 samples, got 1.5"):
        acting_torque(tau, 1.5)


@pytest.mark.parametrize("d", [0, 1, 3])
def test_the_online_delay_line_gives_the_arrays_torque(d):
    commands = np.random.default_rng(d).normal(size=50)
    line = TorqueDelayLine(d)
    out = [line.push(u) for u in commands]
    assert out[:d] == [None] * d and line.ready
    np.testing.assert_array_equal(out[d:], acting_torque(commands, d)[d:])
    # a state restored into another line continues identically
    line, other = TorqueDelayLine(d), TorqueDelayLine(d)
    for u in commands[:7]:
        line.push(u)
    other.set_state(json.loads(json.dumps(line.get_state())))
    assert [line.push(u) for u in commands[7:]] == [other.push(u) for u in commands[7:]]


def test_the_online_delay_line_refuses_bad_input():
    with pytest.raises(ValueError, match="delay must be an integer from 0 to 1000 samples, got -1"):
        TorqueDelayLine(-1)
    line = TorqueDelayLine(2)
    with pytest.raises(ValueError, match="command must be a finite torque in N m, got nan"):
        line.push(math.nan)
    with pytest.raises(ValueError, match="state delay=1 is incompatible with this line's delay=2"):
        line.set_state(TorqueDelayLine(1).get_state())
    with pytest.raises(ValueError, match="state misses entry 'head'"):
        line.set_state({"delay": 2, "buffer": [0.0] * 3, "count": 0})


@pytest.fixture(scope="module")
def walk_logs():
    """PD walking with the controller's dither, seed 1, bus delay 0, 1 and 2 samples."""
    return {d: simulate_inprocess(make_setup("pd", "walkon", 10.0, [
        *sets, "controller.dither_amplitude=10", "plant.seed=1"])).data for d, sets in DELAY_SETS.items()}


def test_an_online_estimator_fed_through_the_delay_line_is_the_batch_identification(walk_logs):
    """PhaseRLS fed sample by sample with TorqueDelayLine(1)'s torque over the first swing step
    gives identify(tau_delay=1)'s estimate of that step, bit for bit: one definition of the delay."""
    d = walk_logs[1]
    stance = d["stance"] > 0.5
    batch = identify(d["time"], d["theta"], d["tau"], stance, tau_delay=1)
    step = batch.swing.steps[0]
    first = int(np.flatnonzero(np.isclose(d["time"], step.t_start))[0])
    last = int(np.flatnonzero(np.isclose(d["time"], step.t_end))[0])
    rls = PhaseRLS(1e-3, gravity_gain=-11.0 * 9.81 * 0.237)
    line = TorqueDelayLine(1)
    for k in range(last + 1):
        acting = line.push(d["tau"][k])
        if first <= k < last:
            rls.update(d["theta"][k], acting)
    rls.update(d["theta"][last])
    assert rls.estimate == (step.J, step.B) and rls.n_rows == step.n_rows


def test_identify_with_a_delay_is_identify_of_the_aligned_rows(walk_logs):
    """identify(tau_delay=d) applies align_torque's definition, no other."""
    d = walk_logs[1]
    direct = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, tau_delay=1)
    aligned = identify(*align_torque(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, 1))
    assert direct.swing.J_mean == aligned.swing.J_mean and direct.swing.n_steps == aligned.swing.n_steps == 5


# ---------------------------------------------------------------------------------------------
# the estimate


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_the_delay_of_dithered_logs_is_found_and_sure(walk_logs, delay):
    """With the dither the chosen delay is the bus delay, sure, every swing step agreeing
    (measured: residual RMS about 2.8 times larger at the runner-up; paired t 11-13)."""
    d = walk_logs[delay]
    est = estimate_tau_delay(d["time"], d["theta"], d["tau"], d["stance"] > 0.5)
    assert est.delay == delay and est.confidence == "sure", est.summary()
    assert est.candidates == (0, 1, 2, 3, 4, 5) and est.score[est.candidates.index(delay)] == 0.0
    assert est.margin > 1.0 and est.agreeing >= 5
    result = identify(d["time"], d["theta"], d["tau"], d["stance"] > 0.5, tau_delay="auto")
    assert result.delay == est and result.options["tau_delay"] == delay and result.options["tau_delay_estimated"]


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_the_delay_of_the_ideal_plant_is_found(delay):
    """The ideal plant (exact encoder, rigid, no lag), default controller, no dither."""
    sets = ["plant.delay=true", f"plant.delay_s={delay * 1e-3}"] if delay else []
    d = simulate_inprocess(make_setup("gacpp", "ideal", 10.0, sets)).data
    est = estimate_tau_delay(d["time"], d["theta"], d["tau"], d["stance"] > 0.5)
    assert est.delay == delay and est.sure, est.summary()


def test_a_log_without_an_identifiable_phase_is_not_sure():
    """The default controller on the walkon plant without bus delay: no phase is identifiable at
    any delay (14 bits, no dither), so the estimate is reported as uncertain."""
    d = simulate_inprocess(make_setup("gacpp", "walkon", 10.0, ["plant.delay=false", "plant.seed=1"])).data
    est = estimate_tau_delay(d["time"], d["theta"], d["tau"], d["stance"] > 0.5)
    assert not est.informative and est.confidence == "uncertain"
    assert "no phase identifiable at any delay" in est.summary()


def _gacpp(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gacpp.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """``gacpp simulate`` with its defaults (GACPP, walkon, 10 s), in-process."""
    out = tmp_path_factory.mktemp("walk")
    r = _gacpp("simulate", "--engine", "inprocess", "--no-plot", "--out", str(out), cwd=out)
    assert r.returncode == 0, r.stderr
    return out / "result.csv"


def _plant_J(path, phase):
    """Mean of the plant's J over a phase's rows of result.csv (column 'J [kg.m2]')."""
    with open(path) as fh:
        rows = list(csv.reader(fh))
    names = [h.split(" [")[0] for h in rows[0]]
    data = np.array(rows[1:], dtype=float)
    stance = data[:, names.index("stance")] > 0.5
    return float(np.mean(data[stance if phase == "stance" else ~stance, names.index("J")]))


def test_the_default_run_is_identified_with_its_delay_estimated(default_run):
    """Without --tau-delay the command's delay (1 sample) is found; the swing J comes out within
    25 % of the plant's (measured 0.0042 against 0.0051: the compliant transmission's bias),
    not 3.5 times it as with the delay taken as 0."""
    r = _gacpp("identify", str(default_run), "--json", cwd=default_run.parent)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["options"]["tau_delay"] == 1 and data["options"]["tau_delay_estimated"]
    assert data["delay"]["delay"] == 1 and data["delay"]["confidence"] in ("sure", "likely")
    swing = data["swing"]
    assert swing["identifiable"] and swing["n_steps"] >= 3
    assert swing["J"]["mean"] == pytest.approx(_plant_J(default_run, "swing"), rel=0.25)
    text = _gacpp("identify", str(default_run), cwd=default_run.parent).stdout.splitlines()
    assert text[1].startswith("torque delay 1 sample(s), estimated over 0..5, ")


def test_a_wrong_given_delay_is_contradicted_and_refused(default_run):
    """--tau-delay 0 on the default run: the line says the data fit best at 1, and the swing phase,
    where one step of five passes by chance, is refused instead of reporting J = 3.5 x the plant's."""
    r = _gacpp("identify", str(default_run), "--tau-delay", "0", cwd=default_run.parent)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[1].startswith("torque delay 0 sample(s), given; the data fit best at 1 ")
    assert "note: swing not identifiable: too few valid steps" in r.stdout


def test_a_given_negative_delay_is_checked_among_the_candidates(default_run):
    """tau_applied is the torque at the end of the interval it acted over: --tau-delay -1, which the
    automatic search (0..5) does not try, is compared with the others and found best."""
    r = _gacpp("identify", str(default_run), "--tau-column", "tau_applied", "--tau-delay", "-1", "--json",
               cwd=default_run.parent)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["delay"]["candidates"] == [-1, 0, 1, 2, 3, 4, 5] and data["delay"]["delay"] == -1
    assert data["delay_line"].startswith("torque delay -1 sample(s), given; the data agree (of -1..5, ")
    assert data["swing"]["identifiable"] and not data["options"]["tau_delay_estimated"]
