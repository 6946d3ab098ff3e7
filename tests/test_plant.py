"""Tests of the hybrid knee plant (plants.knee, plants.config, plants.integrators, plants.scenarios):
accuracy of the integration, the actuator, saturation, delay and quantisation.

The plant's other topics: tests/test_plant_state.py (random effects, reset, state, time),
tests/test_plant_config.py (errors, scenarios, bounds), tests/test_plant_drivetrain.py (backlash,
friction)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from plant_support import MGL_ST, MGL_SW, TS, initial_vector, pd_torque, reference_rhs, state_vector
from scipy.integrate import solve_ivp

from gacpp.plants import KneePlant, KneePlantConfig, scenario
from gacpp.plants.drivetrain import layout, linear_model
from gacpp.plants.integrators import phi_functions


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
