"""Tests of the hybrid knee plant (plants.knee, plants.config, plants.integrators, plants.scenarios)."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from test_fmus import fmu_closed_loop

from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.fmu_src.gacpp_plant_fmu import ExoKneePlantSlave
from gacpp.plants import (BOUNDS, SCENARIOS, TABLE2, GaitPattern, KneePlant, KneePlantConfig, scenario)
from gacpp.plants import knee as knee_module
from gacpp.plants.config import ARCMIN
from gacpp.plants.drivetrain import layout, linear_model
from gacpp.plants.integrators import phi_functions
from support import within

TS = 1e-3
PAT = GaitPattern()
MGL_ST = 70.5 * 9.81 * 0.457
MGL_SW = 11.0 * 9.81 * 0.237


# ---------------------------------------------------------------------------- helpers
def pd_torque(theta: float, omega: float, t: float) -> tuple[float, bool]:
    """PD (Kp 600, Kd 0.6) plus gravity compensation: drives realistic command sequences."""
    ref, st = PAT.reference(t)
    tau = 600.0 * (ref - theta) - 0.6 * omega
    tau += -MGL_ST * math.sin(theta) if st else MGL_SW * math.sin(theta)
    return tau, st


def reference_rhs(cfg: KneePlantConfig, J: float, B: float, stance: bool, v: float, dist):
    """Right-hand side written directly from the equations (independent of the plant's L)."""
    grav = cfg.m_stance * cfg.g * cfg.l_stance if stance else -cfg.m_swing * cfg.g * cfg.l_swing
    wa = 2.0 * math.pi * cfg.actuator_bandwidth_hz

    def f(t, x):
        if cfg.compliance:
            thm, omm, th, om = x[0], x[1], x[2], x[3]
            drive = x[4] if cfg.actuator else v
            jm = cfg.motor_inertia
            spring = cfg.transmission_stiffness * (thm - th) + cfg.transmission_damping * (
                omm - om)
            out = [omm, (drive - spring) / jm, om,
                   (spring - B * om + grav * math.sin(th) + dist(t)) / (J - jm)]
        else:
            th, om = x[0], x[1]
            drive = x[2] if cfg.actuator else v
            out = [om, (drive - B * om + grav * math.sin(th) + dist(t)) / J]
        if cfg.actuator:
            out.append(wa * (v - x[-1]))
        return out
    return f


def initial_vector(cfg: KneePlantConfig) -> list[float]:
    x = [cfg.theta0, cfg.omega0, cfg.theta0, cfg.omega0] if cfg.compliance else [cfg.theta0,
                                                                                 cfg.omega0]
    if cfg.actuator:
        x.append(0.0)
    return x


def state_vector(p: KneePlant, cfg: KneePlantConfig) -> list[float]:
    x = ([p.theta_motor, p.omega_motor, p.theta_true, p.omega] if cfg.compliance
         else [p.theta_true, p.omega])
    if cfg.actuator:
        x.append(p.tau_applied)
    return x


def compare_with_solve_ivp(cfg: KneePlantConfig, duration: float) -> np.ndarray:
    """Closed-loop run of the plant; the same held commands replayed through DOP853
    (rtol 1e-12, atol 1e-14) step by step. Returns |error| per sample and state component."""
    p = KneePlant(cfg)
    x = np.array(initial_vector(cfg))
    errors = []
    for k in range(int(round(duration / TS))):
        t = k * TS
        tau, st = pd_torque(p.theta, p.omega, t)
        p.step(tau, st, TS)
        v = max(-cfg.tau_max, min(cfg.tau_max, tau))
        f = reference_rhs(cfg, p.J, p.B, st, v, p.human_torque)
        sol = solve_ivp(f, (t, t + TS), x, method="DOP853", rtol=1e-12, atol=1e-14)
        x = sol.y[:, -1]
        errors.append(np.abs(x - np.array(state_vector(p, cfg))))
    return np.array(errors)


def run(p: KneePlant, n: int, t0: float = 0.0, h: float = TS) -> list[tuple]:
    """Closed-loop steps; returns the trajectory of every output (exact floats)."""
    out = []
    for k in range(n):
        tau, st = pd_torque(p.theta, p.omega, t0 + k * h)
        p.step(tau, st, h)
        out.append((p.t, p.theta, p.omega, p.theta_true, p.tau_applied, p.d_human, p.J, p.B))
    return out


# ---------------------------------------------------------------------------- accuracy
def test_accuracy_ideal_against_solve_ivp():
    # 2.2 s: stance, switch to swing at 1 s, back to stance at 2 s.
    err = compare_with_solve_ivp(KneePlantConfig(), 2.2)
    # Measured: theta 4e-10 rad, omega 9e-9 rad/s over 3 s (the stance plant is open-loop
    # unstable, error growth e^(4.1 t)).
    assert err[:, 0].max() < 2e-9
    assert err[:, 1].max() < 3e-8


def test_accuracy_actuator_and_compliance_against_solve_ivp():
    cfg = KneePlantConfig(actuator=True, compliance=True)
    # 1.4 s with the stance-to-swing switch at 1 s (the 600-Hz transmission mode makes the
    # reference slow; measured over 3 s: 7e-10 rad, 3e-7 rad/s).
    err = compare_with_solve_ivp(cfg, 1.4)
    assert err[:, 0].max() < 2e-9          # motor angle (rad)
    assert err[:, 2].max() < 2e-9          # load angle (rad)
    assert err[:, 1].max() < 1e-6          # motor velocity (rad/s), 600-Hz mode
    assert err[:, 3].max() < 1e-6          # load velocity (rad/s)
    assert err[:, 4].max() < 1e-10         # actuator torque (N m)


def test_accuracy_with_disturbance_and_variation():
    # the first stance: slant ramp and crutch impacts, drawn J and B
    cfg = scenario("walkon", delay=False, quantization=False, seed=4)
    err = compare_with_solve_ivp(cfg, 1.0)
    assert cfg.disturbance and cfg.variation
    assert err[:, 2].max() < 2e-9
    assert err[:, 3].max() < 5e-6


def _scipy_phis(L: np.ndarray, h: float) -> list[np.ndarray]:
    """Reference phi-functions: scipy.linalg.expm of the augmented matrices, after LAPACK's
    own power-of-two balancing (an exact similarity) of L."""
    import scipy.linalg
    Lb, T = scipy.linalg.matrix_balance(L, permute=False)
    Ti = np.diag(1.0 / np.diag(T))
    n = L.shape[0]
    M = np.zeros((4 * n, 4 * n))
    M[:n, :n] = h * Lb
    for k in range(3):
        M[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = np.eye(n)
    X = scipy.linalg.expm(M)
    M2 = np.zeros((2 * n, 2 * n))
    M2[:n, :n] = 0.5 * h * Lb
    M2[:n, n:] = np.eye(n)
    X2 = scipy.linalg.expm(M2)
    blocks = [X[:n, k * n:(k + 1) * n] for k in range(4)] + [X2[:n, :n], X2[:n, n:]]
    return [T @ b @ Ti for b in blocks]


@pytest.mark.parametrize("name", ["ideal", "walkon"])
@pytest.mark.parametrize("stance", [True, False])
def test_phi_functions_match_scipy_expm(name, stance):
    cfg = scenario(name)
    p = KneePlant(cfg)
    p.step(0.0, stance, TS)
    for gc in ((MGL_ST if stance else -MGL_SW) * math.cos(0.2), 0.0):
        L, _, _, _ = linear_model(cfg, layout(cfg), p.J, p.B, gc)
        for h in (TS, 0.37e-3, 2e-3):
            got = phi_functions(L, h)
            expected = _scipy_phis(L, h)
            assert len(got) == 6
            for a, b in zip(got, expected):       # measured: 1.1e-14 at most
                assert np.max(np.abs(a - b)) <= 1e-13 * np.max(np.abs(b))


def test_linear_plant_is_integrated_exactly():
    # Without gravity the plant is linear with a held input: ETDRK4 reproduces the closed form.
    cfg = KneePlantConfig(m_stance=0.0, m_swing=0.0, theta0=0.1, omega0=-2.0)
    p = KneePlant(cfg)
    J, B, tau = cfg.J_stance, cfg.B_stance, 30.0
    for _ in range(250):
        p.step(tau, True, TS)
    t = p.t
    w_inf = tau / B
    decay = math.exp(-B / J * t)
    omega = w_inf + (cfg.omega0 - w_inf) * decay
    theta = cfg.theta0 + w_inf * t + (cfg.omega0 - w_inf) * J / B * (1.0 - decay)
    assert p.omega == pytest.approx(omega, rel=1e-12, abs=1e-13)
    assert p.theta == pytest.approx(theta, rel=1e-12, abs=1e-13)


def test_compliance_static_deflection():
    # Steady motion with constant torque and no gravity: the spring passes tau, deflection tau/k.
    cfg = KneePlantConfig(compliance=True, m_stance=0.0, m_swing=0.0)
    p = KneePlant(cfg)
    for _ in range(500):
        p.step(40.0, True, TS)
    assert p.theta_motor - p.theta_true == pytest.approx(40.0 / cfg.transmission_stiffness,
                                                         rel=1e-7)
    assert p.omega == pytest.approx(40.0 / cfg.B_stance, rel=1e-9)


def test_actuator_first_order_lag_exact():
    cfg = KneePlantConfig(actuator=True)
    p = KneePlant(cfg)
    wa = 2.0 * math.pi * cfg.actuator_bandwidth_hz
    for k in range(1, 6):
        p.step(50.0, True, TS)
        assert p.tau_applied == pytest.approx(50.0 * (1.0 - math.exp(-wa * k * TS)),
                                              rel=1e-12)


# ---------------------------------------------------------------------------- saturation
def test_saturation():
    a, b = KneePlant(), KneePlant()
    for _ in range(20):
        a.step(500.0, True, TS)
        b.step(115.0, True, TS)
        assert a.tau_applied == 115.0
        assert a.theta_true == b.theta_true and a.omega == b.omega
    a.step(-1e9, False, TS)
    assert a.tau_applied == -115.0
    assert a.tau_command == -115.0


# ---------------------------------------------------------------------------- delay
@pytest.mark.parametrize("steps", [1, 3])
def test_delay_integer_multiple_equals_shifted_commands(steps):
    delayed = KneePlant(KneePlantConfig(delay=True, delay_s=steps * TS))
    direct = KneePlant()
    rng = np.random.default_rng(1)
    commands = list(rng.uniform(-60.0, 60.0, 400))
    shifted = [0.0] * steps + commands
    for k in range(400):
        st = (k // 150) % 2 == 0
        delayed.step(commands[k], st, TS)
        direct.step(shifted[k], st, TS)
        assert delayed.theta_true == direct.theta_true      # bit for bit
        assert delayed.omega == direct.omega
        assert delayed.tau_applied == shifted[k]


def _delayed_reference(cfg, commands, stances, hs):
    """solve_ivp with the applied torque u(s) = command issued at the latest t_j <= s - D."""
    t_issue = np.concatenate([[0.0], np.cumsum(hs)])[:-1]
    D = cfg.delay_s
    x = np.array(initial_vector(cfg))
    out = []
    t = 0.0
    for k, h in enumerate(hs):
        t_end = t_issue[k] + h if k + 1 == len(hs) else t_issue[k + 1]
        # switching instants of the delayed signal inside this step
        cuts = sorted({t, t_end} | {tj + D for tj in t_issue if t < tj + D < t_end})
        for a, b in zip(cuts[:-1], cuts[1:]):
            active = [j for j, tj in enumerate(t_issue) if tj + D <= a + 1e-15]
            v = commands[active[-1]] if active else 0.0
            f = reference_rhs(cfg, cfg.J_stance if stances[k] else cfg.J_swing,
                              cfg.B_stance if stances[k] else cfg.B_swing, stances[k], v,
                              lambda s: 0.0)
            x = solve_ivp(f, (a, b), x, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
        out.append(x.copy())
        t = t_end
    return np.array(out)


@pytest.mark.parametrize("delay_s,variable_h", [(0.4e-3, False), (1.3e-3, False),
                                                (1.0e-3, True)])
def test_delay_fractional_against_explicit_reference(delay_s, variable_h):
    cfg = KneePlantConfig(delay=True, delay_s=delay_s, actuator=True)
    rng = np.random.default_rng(7)
    n = 300
    commands = list(rng.uniform(-40.0, 40.0, n))
    stances = [(k // 120) % 2 == 0 for k in range(n)]
    hs = list(rng.uniform(0.5e-3, 1.5e-3, n)) if variable_h else [TS] * n
    p = KneePlant(cfg)
    got = []
    for k in range(n):
        p.step(commands[k], stances[k], hs[k])
        got.append(state_vector(p, cfg))
    ref = _delayed_reference(cfg, commands, stances, hs)
    got = np.array(got)
    # Random +-40 N m commands every step are harsher than a controller's: measured
    # 1.9e-10 rad and 2.1e-8 rad/s (independent of the reference's tolerances).
    assert np.max(np.abs(got[:, 0] - ref[:, 0])) < 1e-9
    assert np.max(np.abs(got[:, 1] - ref[:, 1])) < 1e-7
    assert np.max(np.abs(got[:, 2] - ref[:, 2])) < 1e-9


def test_delay_zero_before_first_command():
    p = KneePlant(KneePlantConfig(delay=True, delay_s=2.5e-3))
    ideal = KneePlant()
    for _ in range(2):
        p.step(80.0, True, TS)
        ideal.step(0.0, True, TS)
        assert p.tau_applied == 0.0
        assert p.theta_true == ideal.theta_true
    p.step(80.0, True, TS)                   # the first command acts from 2.5 ms on
    assert p.tau_applied == 80.0
    assert p.theta_true != ideal.theta_true


# ---------------------------------------------------------------------------- quantisation
def test_quantization_exact_to_counts():
    counts = 16384
    q = 2.0 * math.pi / counts
    p = KneePlant(KneePlantConfig(quantization=True, encoder_counts=counts))
    for k in range(1500):
        tau, st = pd_torque(p.theta, p.omega, k * TS)
        p.step(tau, st, TS)
        c = p.theta / q
        assert c == pytest.approx(round(c), abs=1e-9)
        assert abs(p.theta - p.theta_true) <= 0.5 * q * (1.0 + 1e-12)
    assert KneePlant(KneePlantConfig(quantization=True, theta0=3.4 * q)).theta == \
        pytest.approx(3.0 * q, rel=1e-15)
    assert KneePlant(KneePlantConfig(quantization=True, theta0=-3.6 * q)).theta == \
        pytest.approx(-4.0 * q, rel=1e-15)
    assert KneePlant(KneePlantConfig(quantization=True, encoder_counts=4,
                                     theta0=1.0)).theta == pytest.approx(math.pi / 2, rel=1e-15)


# ---------------------------------------------------------------------------- variation
def test_variation_within_table_and_only_at_segment_starts():
    p = KneePlant(KneePlantConfig(variation=True, seed=11))
    seen = {True: [], False: []}
    prev = None
    for k in range(9000):                   # 4.5 gait cycles, with 0.5-s segments below
        st = (k // 500) % 2 == 0
        p.step(0.0, st, TS)
        if k % 500 == 0:
            seen[st].append((p.J, p.B))
            assert p.segment == k // 500 + 1
        else:
            assert (p.J, p.B) == prev       # constant inside a segment
        prev = (p.J, p.B)
    for st, name in ((True, "stance"), (False, "swing")):
        J = np.array([v[0] for v in seen[st]])
        B = np.array([v[1] for v in seen[st]])
        _, jmax, jmin = TABLE2[name]["J"]           # (mean, max, min), the paper's order
        _, bmax, bmin = TABLE2[name]["B"]
        assert np.all((J >= jmin) & (J <= jmax)) and np.all((B >= bmin) & (B <= bmax))
        assert len(set(J)) == len(J)         # a new draw at every segment
    off = KneePlant(KneePlantConfig())
    off.step(0.0, False, TS)
    assert (off.J, off.B) == (TABLE2["swing"]["J"][0], TABLE2["swing"]["B"][0])


# ---------------------------------------------------------------------------- disturbance
def _disturbance_trace(seed: int, n: int = 4000) -> np.ndarray:
    p = KneePlant(KneePlantConfig(disturbance=True, seed=seed))
    d = []
    for k in range(n):
        p.step(0.0, PAT.reference(k * TS)[1], TS)
        d.append(p.d_human)
    return np.array(d)


def test_disturbance_deterministic_and_seeded():
    a, b, c = _disturbance_trace(5), _disturbance_trace(5), _disturbance_trace(6)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    cfg = KneePlantConfig()
    bound = cfg.slant_torque_max + cfg.crutch_count_max * cfg.crutch_torque_max
    assert np.max(np.abs(a)) <= bound
    assert np.max(np.abs(a)) > 3.0           # something happens
    # zero in swing (samples 1000..1999 and 3000..3999 step in swing)
    assert np.all(a[1000:1999] == 0.0) and np.all(a[3000:3999] == 0.0)
    # smooth inside a stance: 1-ms increments far below the pulse amplitudes
    assert np.max(np.abs(np.diff(a[:999]))) < 3.0


def test_disturbance_events_within_configured_ranges():
    cfg = KneePlantConfig(disturbance=True, seed=2)
    p = KneePlant(cfg)
    for seg in range(20):
        p.step(0.0, seg % 2 == 0, TS)
        ev = p.disturbance_events
        if seg % 2:
            assert ev["slant"] is None and ev["impacts"] == []
            continue
        t_start, ramp, level = ev["slant"]
        assert t_start == p.segment_start
        assert cfg.slant_ramp_min <= ramp <= cfg.slant_ramp_max
        assert abs(level) <= cfg.slant_torque_max
        assert cfg.crutch_count_min <= len(ev["impacts"]) <= cfg.crutch_count_max
        for onset, dur, peak in ev["impacts"]:
            assert cfg.crutch_onset_min <= onset - t_start <= cfg.crutch_onset_max
            assert cfg.crutch_duration_min <= dur <= cfg.crutch_duration_max
            assert cfg.crutch_torque_min <= abs(peak) <= cfg.crutch_torque_max


def test_disturbance_stream_independent_of_variation():
    a = _disturbance_trace(9)
    p = KneePlant(KneePlantConfig(disturbance=True, variation=True, seed=9))
    d = []
    for k in range(4000):
        p.step(0.0, PAT.reference(k * TS)[1], TS)
        d.append(p.d_human)
    assert np.array_equal(a, np.array(d))


# ---------------------------------------------------------------------------- reset, state
def test_reset_equals_fresh_instance():
    cfg = scenario("walkon", seed=3, delay_s=1.4e-3)
    p = KneePlant(cfg)
    first = run(p, 2300)
    p.reset()
    assert run(p, 2300) == first
    assert run(KneePlant(cfg), 2300) == first


@pytest.mark.parametrize("transport", ["direct", "json", "pickle"])
def test_state_restore_continues_bit_for_bit(transport):
    cfg = scenario("walkon", seed=8, delay_s=1.4e-3)     # fractional delay: queue not empty
    p = KneePlant(cfg)
    run(p, 1234)                            # through the first stance into the swing
    run(p, 1000, t0=1.234)                  # 2nd stance: t = 2.234 s, inside a crutch impact
    assert any(on < p.t < on + dur for on, dur, _ in p.disturbance_events["impacts"])
    state = p.get_state()
    if transport == "json":
        state = json.loads(json.dumps(state))
    elif transport == "pickle":
        state = pickle.loads(pickle.dumps(state))
    else:
        state = copy.deepcopy(state)
    expected = run(p, 2000, t0=2.234)            # to 4.234 s: new draws at 3 s and 4 s
    other = KneePlant()                      # another configuration: restored from the state
    other.set_state(state)
    assert other.config == cfg
    assert run(other, 2000, t0=2.234) == expected
    p.set_state(state)
    assert run(p, 2000, t0=2.234) == expected


def test_state_is_plain_data():
    p = KneePlant(scenario("walkon"))
    run(p, 10)
    s = p.get_state()
    assert json.loads(json.dumps(s)) == s


def test_set_state_rejects_garbage():
    p = KneePlant()
    with pytest.raises(ValueError, match="version"):
        p.set_state({"x": [0.0, 0.0]})
    s = p.get_state()
    del s["pending"]
    with pytest.raises(ValueError, match="pending"):
        p.set_state(s)


def test_instances_do_not_share_state():
    a, b = KneePlant(scenario("walkon")), KneePlant(scenario("walkon"))
    run(a, 50)
    assert b.t == 0.0 and b.theta_true == KneePlantConfig().theta0


# ---------------------------------------------------------------------------- step sizes, time
def test_time_is_exact_and_varying_steps_work():
    p = KneePlant()
    for _ in range(1000):
        p.step(0.0, True, TS)
    assert p.t == 1.0
    for _ in range(3):
        p.step(0.0, True, 0.25e-3)
    assert p.t == pytest.approx(1.00075, abs=1e-15)
    for _ in range(4000):
        p.step(0.0, True, 0.25e-3)
    assert p.t == pytest.approx(2.00075, abs=1e-14)


def test_varying_steps_agree_with_fixed_steps():
    # Holding the same command over a 0.3-ms and a 0.7-ms step is the same held input as one
    # 1-ms step: both runs must agree to the integration accuracy.
    a, b = KneePlant(KneePlantConfig(actuator=True)), KneePlant(KneePlantConfig(actuator=True))
    for k in range(2500):
        tau, st = pd_torque(a.theta, a.omega, k * TS)
        a.step(tau, st, TS)
        b.step(tau, st, 0.3e-3)
        b.step(tau, st, 0.7e-3)
        assert a.t == pytest.approx(b.t, abs=1e-13)
        assert a.theta_true == pytest.approx(b.theta_true, abs=1e-9)
        assert a.omega == pytest.approx(b.omega, abs=1e-7)


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize("override,pattern", [
    ({"J_stance": -1.0}, r"J_stance = -1\.0: expected a value >= 0\.0001 kg m\^2, the minimum"),
    ({"J_swing": float("nan")}, r"J_swing = nan: expected a finite number"),
    ({"B_swing": -0.1}, r"B_swing = -0\.1: expected a value >= 0"),
    ({"compliance": True, "motor_inertia": 0.005},
     r"motor_inertia = 0\.005: expected a value below .*J_swing = 0\.0049783"),
    ({"compliance": True, "variation": True, "motor_inertia": 0.004},
     r"motor_inertia = 0\.004: expected .*J_swing_min = 0\.0036194"),
    ({"encoder_counts": 0}, r"encoder_counts = 0: expected a value >= 4 counts/rev"),
    ({"encoder_counts": 12.5}, r"encoder_counts = 12\.5: expected an integer"),
    ({"delay_s": -1e-3}, r"delay_s = -0\.001: expected a value >= 0"),
    ({"J_stance_min": 0.05}, r"J_stance_max = 0\.037462: expected a value >= J_stance_min"),
    ({"actuator": 1}, r"actuator = 1: expected a bool"),
    ({"tau_max": float("inf")}, r"tau_max = inf: expected a finite number"),
    ({"seed": -1}, r"seed = -1: expected a value >= 0"),
])
def test_validate_messages(override, pattern):
    cfg = KneePlantConfig(**override)
    with pytest.raises(ValueError, match=pattern):
        cfg.validate()
    with pytest.raises(ValueError, match=pattern):
        KneePlant(cfg)


def test_step_rejects_bad_arguments_without_touching_state():
    p = KneePlant()
    p.step(1.0, True, TS)
    before = p.get_state()
    with pytest.raises(ValueError, match=r"tau = nan: expected a finite torque"):
        p.step(float("nan"), True, TS)
    with pytest.raises(ValueError, match=r"tau = inf"):
        p.step(float("inf"), True, TS)
    with pytest.raises(ValueError, match=r"h = 0\.0: expected a finite step > 0"):
        p.step(1.0, True, 0.0)
    with pytest.raises(ValueError, match=r"h = -0\.001"):
        p.step(1.0, True, -1e-3)
    with pytest.raises(ValueError, match=r"h = nan"):
        p.step(1.0, True, float("nan"))
    assert p.get_state() == before


# ---------------------------------------------------------------------------- scenarios
def test_scenarios():
    assert SCENARIOS == ("ideal", "walkon", "backlash")
    ideal = scenario("ideal")
    assert ideal == KneePlantConfig()
    w = scenario("walkon")
    for switch in ("actuator", "compliance", "quantization", "delay", "variation",
                   "disturbance"):
        assert getattr(w, switch) is True
        assert getattr(ideal, switch) is False
    assert w.backlash is False and w.friction is False          # walkon is unchanged by them
    b = scenario("backlash")
    assert b.backlash is True and b.friction is False and b.backlash_arcmin == 3.0
    assert dataclasses.replace(b, backlash=False, transmission_damping=w.transmission_damping) == w
    assert b.transmission_stiffness == 2.0e4 and b.encoder_counts == 16384
    assert scenario("walkon", delay=False, seed=4).delay is False
    with pytest.raises(ValueError, match=r"'moon'.*'ideal', 'walkon', 'backlash'"):
        scenario("moon")
    with pytest.raises(ValueError, match=r"unknown override.*'dealy'"):
        scenario("walkon", dealy=True)
    with pytest.raises(ValueError, match=r"delay_s = -1"):
        scenario("walkon", delay_s=-1)


def test_default_initial_angle_is_gait_initial_reference():
    assert KneePlantConfig().theta0 == GaitPattern().initial_angle
    assert KneePlant().theta == GaitPattern().initial_angle


def test_config_is_copied():
    cfg = KneePlantConfig()
    p = KneePlant(cfg)
    cfg.J_stance = 1.0
    assert p.config.J_stance == TABLE2["stance"]["J"][0]


def test_table2_has_one_home():
    """The plant's Table 2 is the paper module's (one copy, so the plant and the controller's
    nominal models cannot drift apart), and the plant's defaults are its mean values."""
    from gacpp.core import models, paper

    assert TABLE2 is paper.TABLE2 and models.TABLE2 is paper.TABLE2
    cfg = KneePlantConfig()
    for phase in ("stance", "swing"):
        assert (getattr(cfg, f"J_{phase}"), getattr(cfg, f"B_{phase}")) == (
            paper.TABLE2[phase]["J"][0], paper.TABLE2[phase]["B"][0])


# ---------------------------------------------------------------------------- backlash, friction
def modal_reference_step(cfg, J, B, stance, v, x, t, h):
    """One step of the two-mass plant with backlash and friction written from the equations
    (dead zone of width backlash_arcmin, contact damper, regularised Coulomb friction on the
    motor side), integrated by DOP853 with the mode boundaries as terminal events."""
    grav = cfg.m_stance * cfg.g * cfg.l_stance if stance else -cfg.m_swing * cfg.g * cfg.l_swing
    half = 0.5 * cfg.backlash_arcmin * ARCMIN
    s, jm = cfg.friction_velocity, cfg.motor_inertia

    def mode(y):
        d = y[0] - y[2]
        b = (1 if d > half else -1 if d < -half else 0) if cfg.backlash else 0
        f = (1 if y[1] > s else -1 if y[1] < -s else 0) if cfg.friction else 0
        return b, f

    def rhs_of(b, f):
        def rhs(_t, y):
            thm, omm, th, om = y
            spring = 0.0
            if b or not cfg.backlash:
                spring = cfg.transmission_stiffness * (thm - th - b * half) + \
                    cfg.transmission_damping * (omm - om)
            fr = cfg.friction_torque * (f if f else omm / s) if cfg.friction else 0.0
            return [omm, (v - spring - fr) / jm, om, (spring - B * om + grav * math.sin(th)) / (J - jm)]
        return rhs

    def event(index, level):
        ev = (lambda _t, y: y[0] - y[2] - level) if index is None else (lambda _t, y: y[1] - level)
        ev.terminal = True
        return ev

    events = ([event(None, half), event(None, -half)] if cfg.backlash else []) + \
        ([event(1, s), event(1, -s)] if cfg.friction else [])
    y, end = list(x), t + h
    for _ in range(100):
        rhs = rhs_of(*mode(y))
        sol = solve_ivp(rhs, (t, end), y, method="DOP853", rtol=1e-12, atol=1e-14, events=events)
        y = list(sol.y[:, -1])
        if sol.status != 1 or sol.t[-1] >= end:
            break
        t = sol.t[-1]
        y = [a + 1e-12 * b for a, b in zip(y, rhs(t, y))]  # step off the boundary
    return np.array(y)


@pytest.mark.parametrize("effects, bound_motor, bound_load", [
    ({"backlash": True}, 2e-5, 5e-6),           # measured 7.6e-6 / 1.7e-6 rad
    ({"friction": True}, 6e-5, 2e-5),           # measured 2.1e-5 / 4.3e-6 rad
    ({"backlash": True, "friction": True}, 6e-5, 2e-5),
])
def test_backlash_and_friction_steps_against_event_located_reference(effects, bound_motor, bound_load):
    """Each step from the plant's own state against the equations integrated with the mode
    switches located exactly: the error is the mode switch's resolution (h / 64), and most steps
    (no switch) are exact to rounding. 1.5 s of PD walking, through a stance-swing switch."""
    cfg = scenario("ideal", compliance=True, **effects)
    p = KneePlant(cfg)
    errors = []
    for k in range(1500):
        x = [p.theta_motor, p.omega_motor, p.theta_true, p.omega]
        tau, st = pd_torque(p.theta, p.omega, k * TS)
        p.step(tau, st, TS)
        ref = modal_reference_step(cfg, p.J, p.B, st, max(-115.0, min(115.0, tau)), x, k * TS, TS)
        errors.append(np.abs(ref - [p.theta_motor, p.omega_motor, p.theta_true, p.omega]))
    errors = np.array(errors)
    assert errors[:, 0].max() <= bound_motor and errors[:, 2].max() <= bound_load
    assert np.median(errors[:, 0]) <= 1e-11


def test_backlash_plays_freely_inside_the_dead_zone():
    """Without gravity and with the load at rest, a small torque turns the motor side through
    the play while the load does not move at all; once the play is taken up the load follows."""
    cfg = scenario("ideal", compliance=True, backlash=True, m_stance=0.0, backlash_arcmin=10.0)
    p = KneePlant(cfg)
    half = 0.5 * 10.0 * ARCMIN
    moved = None
    for k in range(400):
        p.step(0.05, True, TS)
        d = p.theta_motor - p.theta_true
        if moved is None and d < half * (1 - 1e-9):
            assert p.theta_true == cfg.theta0 and p.omega == 0.0
        elif moved is None:
            moved = k
    assert moved is not None and p.theta_true > cfg.theta0
    # the motor side crossed the half play as a free inertia under 0.05 N m: t = sqrt(2 J_m d / tau)
    assert moved * TS == pytest.approx(math.sqrt(2 * cfg.motor_inertia * half / 0.05), abs=2e-3)


def test_coulomb_friction_sticks_below_and_slides_above_its_level():
    cfg = scenario("ideal", friction=True, friction_torque=2.0, m_stance=0.0)
    stuck, sliding = KneePlant(cfg), KneePlant(cfg)
    for _ in range(500):
        stuck.step(1.0, True, TS)
        sliding.step(3.0, True, TS)
    # below the level the joint creeps in the viscous band: (F_c / w_s + B) omega = tau
    assert stuck.omega == pytest.approx(1.0 / (2.0 / cfg.friction_velocity + cfg.B_stance), rel=1e-6)
    # above it the friction is constant: B omega = tau - F_c
    assert sliding.omega == pytest.approx((3.0 - 2.0) / cfg.B_stance, rel=1e-6)


def test_every_cached_coefficient_set_keeps_its_friction_row():
    """The coefficient cache and the friction rows (the rates leaves_mode reads) are emptied
    together: when the rows outgrew the cache and were dropped alone, a later cache hit had no
    row, and a long run with friction ended in a KeyError (at 69.6 s of walking)."""
    p = KneePlant(scenario("backlash", friction=True, delay=False))
    p.step(0.0, True, TS)
    p._cache_size = 2
    x = [p.theta_motor, p.omega_motor, p.theta_true, p.omega]
    for mode in [(b, f) for b in (-1, 0, 1) for f in (-1, 0, 1)]:
        p._coefficients(TS, mode)
        for key in p._cache:  # a cache hit on any of them may ask for its mode's rate
            assert math.isfinite(p._acceleration(key[-1], x, 0.0, TS)), key


def test_a_modal_step_has_bounded_work(monkeypatch):
    """Whatever the state, a step makes at most 2**(depth + 1) - 1 kernel calls."""
    calls = []
    real = knee_module.step_any
    monkeypatch.setattr(knee_module, "step_any", lambda *a, **k: calls.append(1) or real(*a, **k))
    cfg = scenario("backlash", friction=True, delay=False, transmission_stiffness=1e8,
                   motor_inertia=1e-6, friction_velocity=1e-4)
    p = KneePlant(cfg)
    rng = np.random.default_rng(5)
    worst = 0
    for k in range(200):
        calls.clear()
        p.step(float(rng.uniform(-115, 115)), k % 100 < 50, TS)
        worst = max(worst, len(calls))
    assert 1 < worst <= 2 ** (knee_module._MODE_DEPTH + 1) - 1


def test_backlash_state_restores_bit_for_bit():
    p = KneePlant(scenario("backlash", friction=True, seed=3))
    for k in range(700):
        tau, st = pd_torque(p.theta, p.omega, k * TS)
        p.step(tau, st, TS)
    saved = json.loads(json.dumps(p.get_state()))
    a = run(p, 400, 0.7)
    q = KneePlant(scenario("backlash", seed=9))
    q.set_state(saved)
    assert run(q, 400, 0.7) == a


def test_backlash_needs_compliance():
    with pytest.raises(ValueError, match=r"backlash = True: expected False without compliance"):
        KneePlantConfig(backlash=True).validate()


# ---------------------------------------------------------------------------- bounds


HANGS = [  # each made ExoKneePlant's doStep never return (the loop of _balance with c = r = inf,
           # a division by a subnormal inertia, 2^31 crutch impacts per stance)
    ("m_stance", 1e308), ("l_stance", 1e308), ("g", 1e308), ("transmission_stiffness", 1e308),
    ("transmission_damping", 1e308), ("motor_inertia", 5e-324), ("motor_inertia", 1e-310),
    ("crutch_count_max", 2 ** 31 - 1),
]


@pytest.mark.parametrize("name, value", HANGS)
def test_values_that_hung_a_step_are_refused_naming_the_bound(name, value):
    with within(5):
        with pytest.raises(ValueError, match=rf"{name} = .*: expected a value [<>]= .*the (maximum|minimum)"):
            scenario("walkon", **{name: value})


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_every_parameter_at_its_bounds_steps_in_bounded_time(name):
    """Each numeric parameter at its minimum and at its maximum (the others at walkon values,
    backlash and friction on): construction and 20 steps end within 5 s, or the configuration
    is refused with a message (a combination such as motor_inertia above J)."""
    lo, hi, _ = BOUNDS[name]
    for value in (lo, hi):
        with within(5):
            try:
                cfg = scenario("backlash", friction=True, **{name: value})
            except ValueError as exc:
                assert "expected" in str(exc)
                continue
            p = KneePlant(cfg)
            for k in range(20):
                p.step(115.0 if k % 2 else -115.0, k < 10, TS)


def test_plant_fmu_declares_and_enforces_the_bounds():
    from xml.etree import ElementTree as ET

    s = ExoKneePlantSlave(instance_name="p")
    s.mirror_to_python_logging = False
    svs = {sv.get("name"): sv for sv in s.to_xml().find("ModelVariables")}
    for name, (lo, hi, _) in BOUNDS.items():
        if name == "t0":
            continue                         # the FMU's start time, not a parameter
        el = svs[name][0]
        assert float(el.get("min")) == lo and float(el.get("max")) == hi, name
    assert svs["scenario"][0].get("max") == str(len(SCENARIOS) - 1)
    assert "2 = backlash" in svs["scenario"].get("description")
    for switch in ("backlash", "friction"):
        assert switch in svs
    vr = s.value_reference("g")
    with within(5):
        s.set_real([vr], [1e308])
    msg = [m.msg for m in s.log_queue if m.status >= 2][-1]
    assert "'g' = 1e+308 refused: above the maximum 30.0" in msg, msg
    assert ET.tostring(s.to_xml())  # still describable


def test_matrix_exponential_refuses_an_infinite_model_instead_of_looping():
    """The balancing loop ran forever on infinite row sums (c = r = inf)."""
    L = np.array([[0.0, 1.0], [-math.inf, -1.0]])
    with within(5), pytest.raises(ValueError, match="not finite"):
        phi_functions(L, TS)
    big = np.array([[0.0, 1.0], [-1e308, -1e308]])
    with within(5):  # finite but absurd: about a thousand squarings, then overflow, no loop
        phi_functions(big, TS)


def test_plant_fmu_takes_the_scenarios_values_for_parameters_it_was_not_given():
    """The backlash scenario's contact damping (0.05) must not be overwritten by the FMU's start
    value (walkon's 0.5); a value the host sets wins."""
    def plant_of(**sets):
        s = ExoKneePlantSlave(instance_name="p")
        s.mirror_to_python_logging = False
        for name, value in sets.items():
            setter = s.set_integer if isinstance(value, int) else s.set_real
            setter([s.value_reference(name)], [value])
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert not [m.msg for m in s.log_queue if m.status >= 2]
        return s.plant.config

    assert plant_of(scenario=2) == scenario("backlash")
    assert plant_of(scenario=2, transmission_damping=0.5).transmission_damping == 0.5
    assert plant_of(scenario=1) == scenario("walkon")


@pytest.mark.integration
def test_backlash_plant_fmu_equals_inprocess(project_fmus):
    """The backlash scenario through the built FMUs (hybrid DOB, first-order Q: the chattering
    case, every mode switch exercised) gives the in-process trajectory to 1e-12 rad."""
    n = 1500
    theta = fmu_closed_loop(project_fmus, n, controller_params={"mode": 2, "q_order": 1, "q_rel_degree": 1},
                            plant_params={"scenario": SCENARIOS.index("backlash")})
    ref = simulate_inprocess(make_setup("hybrid", "backlash", n * 1e-3, [
        "controller.q_order=1", "controller.q_rel_degree=1"])).data["theta"]
    assert np.max(np.abs(theta - ref)) <= 1e-12
