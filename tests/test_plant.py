"""Tests of the hybrid knee plant (plants.knee, plants.config, plants.integrators, plants.scenarios)."""

from __future__ import annotations

import copy
import json
import math
import pickle
import timeit

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gacpp.plants import (SCENARIOS, TABLE2, GaitPattern, KneePlant, KneePlantConfig, scenario)
from gacpp.plants.integrators import phi_functions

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
    p = KneePlant(scenario(name))
    p.step(0.0, stance, TS)
    for gc in ((MGL_ST if stance else -MGL_SW) * math.cos(0.2), 0.0):
        L, _, _ = p._linear_model(p.J, p.B, gc)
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
    ({"J_stance": -1.0}, r"J_stance = -1\.0: expected a value > 0"),
    ({"J_swing": float("nan")}, r"J_swing = nan: expected a finite number"),
    ({"B_swing": -0.1}, r"B_swing = -0\.1: expected a value >= 0"),
    ({"compliance": True, "motor_inertia": 0.005},
     r"motor_inertia = 0\.005: expected a value below .*J_swing = 0\.0049783"),
    ({"compliance": True, "variation": True, "motor_inertia": 0.004},
     r"motor_inertia = 0\.004: expected .*J_swing_min = 0\.0036194"),
    ({"encoder_counts": 0}, r"encoder_counts = 0: expected at least 1"),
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
    assert SCENARIOS == ("ideal", "walkon")
    ideal = scenario("ideal")
    assert ideal == KneePlantConfig()
    w = scenario("walkon")
    for switch in ("actuator", "compliance", "quantization", "delay", "variation",
                   "disturbance"):
        assert getattr(w, switch) is True
        assert getattr(ideal, switch) is False
    assert scenario("walkon", delay=False, seed=4).delay is False
    with pytest.raises(ValueError, match=r"'moon'.*'ideal', 'walkon'"):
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


# ---------------------------------------------------------------------------- speed
def test_ideal_step_is_fast():
    p = KneePlant()
    p.step(0.0, True, TS)
    per_step = min(timeit.repeat(lambda: p.step(1.0, True, TS), number=2000, repeat=5)) / 2000
    assert per_step < 20e-6


def test_table2_agrees_with_controller_models():
    models = pytest.importorskip("gacpp.core.models")
    for phase in ("stance", "swing"):
        for name in ("J", "B"):
            assert tuple(TABLE2[phase][name]) == tuple(models.TABLE2[phase][name])
