"""Tests of the hybrid knee plant's drivetrain effects: backlash and Coulomb friction against an
event-located reference, and the backlash scenario through the built FMUs (plants.drivetrain)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from plant_support import TS, pd_torque, run
from scipy.integrate import solve_ivp
from test_fmus import fmu_closed_loop

from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.plants import SCENARIOS, KneePlant, KneePlantConfig, scenario
from gacpp.plants import knee as knee_module
from gacpp.plants.config import ARCMIN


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
