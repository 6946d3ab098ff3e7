"""The per-sample controller: modes, DOB estimates, state, validation."""

import json
import math
import pickle

import numpy as np
import pytest

from gacpp.core.analysis import actual_plant, freqresp, zu_zd
from gacpp.core.controller import MODES, ControllerConfig, ControllerError, GacppController
from gacpp.core.design import pd_filter
from gacpp.core.filters import Filter
from gacpp.core.models import phase_models

TS = 1e-3


def run_loop(ctrl, plant_tf, n, *, ref=lambda k: 0.1, stance=lambda k: True, dist=lambda k: 0.0, theta0=0.1):
    """Closed loop of the controller around a discrete plant theta = P (tau + d)."""
    num, den = plant_tf
    assert num[0] == 0.0  # strictly proper: drop the delay so that step() returns theta[k+1]
    p = Filter(num[1:], den)
    p.fill(0.0, theta0)  # at rest at theta0 (P has an integrator: theta0 is a steady state)
    theta = theta0
    log = []
    for k in range(n):
        tau = ctrl.step(ref(k), theta, stance(k))
        log.append((theta, tau, ctrl.d_hat, ctrl.r))
        theta = p.step(tau + dist(k))
    return np.array(log)


def nominal_tf(phase):
    m = phase_models(TS)[phase]
    return m.num, m.den


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_runs_and_tracks_on_the_nominal_plant(mode):
    c = GacppController(mode=mode, nominal="stance")
    log = run_loop(c, nominal_tf("stance"), 2000, ref=lambda k: 0.1 + 0.05 * math.sin(2 * math.pi * k * TS))
    assert np.all(np.isfinite(log))
    err = np.abs(log[1000:, 0] - (0.1 + 0.05 * np.sin(2 * np.pi * np.arange(1000, 2000) * TS)))
    # PD alone lags (bandwidth Kp / B of about 1.2 Hz in stance); the feedforward with preview
    # makes the nominal loop follow to within the extrapolation and G* gain error
    assert err.max() < (0.05 if mode == "pd" else 1e-5)


@pytest.mark.parametrize(
    "mode, allowance, factor",
    [("dob", "paper", "one"), ("hybrid", "paper", "one"), ("gacpp", "paper", "paper"), ("gacpp", "dc", "one")],
)
def test_dob_estimate_of_a_constant_disturbance(mode, allowance, factor):
    """At steady state d_hat = (Bo(1) / Ba(1)) d: d for the conventional and DC-matched forms,
    (1 + b0/b1) d for the paper's allowance filter (the analytic result of algorithm.md sec. 4)."""
    m = phase_models(TS)["stance"]
    d = 20.0
    c = GacppController(mode=mode, allowance=allowance, nominal="stance")
    log = run_loop(c, nominal_tf("stance"), 3000, dist=lambda k: d)
    expected = d if factor == "one" else d * (1 + m.b0 / m.b1)
    assert log[-1, 2] == pytest.approx(expected, rel=1e-6)
    # the output then sits where the residual Zd/G puts it: exactly on the reference for the
    # conventional and DC forms, off by the PD's reaction to -b0/b1 d for the paper's form
    offset = log[-1, 0] - 0.1
    if factor == "one":
        assert abs(offset) < 1e-9
    else:
        assert offset == pytest.approx(-d * m.b0 / m.b1 / 600.0, rel=1e-6)


def test_closed_loop_disturbance_response_matches_frequency_analysis():
    """A 10 Hz input disturbance on a mismatched plant: simulated amplitude equals
    |Zd / (1 + Zu Cfb)| from eqs. (7)-(8)."""
    models = phase_models(TS)
    actual = actual_plant(0.03, 60.0, TS)  # not the nominal stance model
    f = 10.0
    for mode, form in (("dob", None), ("gacpp", "paper"), ("gacpp", "dc")):
        c = GacppController(mode=mode, nominal="stance", allowance=form or "paper", feedforward=False)
        n = 4000
        log = run_loop(c, actual, n, ref=lambda k: 0.0, dist=lambda k: math.sin(2 * math.pi * f * k * TS), theta0=0.0)
        y = log[n // 2:, 0]
        k = np.arange(n // 2, n)
        # least-squares amplitude at f
        A = np.column_stack([np.sin(2 * np.pi * f * k * TS), np.cos(2 * np.pi * f * k * TS)])
        amp = np.hypot(*np.linalg.lstsq(A, y, rcond=None)[0])
        zu, zd = zu_zd(models["stance"], actual, [f], c.config, form)
        cfb = freqresp((pd_filter(600.0, 0.6, TS), (1.0,)), [f], TS)
        assert amp == pytest.approx(abs(zd[0] / (1 + zu[0] * cfb[0])), rel=1e-6)


def test_saturation():
    c = GacppController(mode="pd")
    assert c.step(1.0, 0.0, True) == 115.0 and c.saturated
    assert c.step(-1.0, 0.0, True) == -115.0
    c = GacppController(mode="gacpp", tau_max=10.0)
    log = run_loop(c, nominal_tf("stance"), 50, ref=lambda k: 0.5)
    assert np.max(np.abs(log[:, 1])) == 10.0


def test_pd_by_hand():
    c = GacppController(mode="pd")
    assert c.step(0.2, 0.1, True) == pytest.approx(600 * 0.1)  # no derivative kick at start
    assert c.step(0.2, 0.15, True) == pytest.approx(600 * 0.05 + 0.6 * (0.05 - 0.1) / TS)


def test_dob_mode_ignores_phase_and_hybrid_does_not():
    def ref(k):
        return 0.1 + 0.05 * math.sin(2 * math.pi * k * TS)

    def alt(k):
        return (k // 100) % 2 == 0

    for mode, same in (("dob", True), ("hybrid", False), ("gacpp", False)):
        a = run_loop(GacppController(mode=mode), nominal_tf("stance"), 400, ref=ref, stance=lambda k: True)
        b = run_loop(GacppController(mode=mode), nominal_tf("stance"), 400, ref=ref, stance=alt)
        assert np.array_equal(a, b) == same


def test_serial_and_parallel_agree_until_the_first_switch():
    def alt(k):
        return k < 150 or k >= 300

    def ramp(k):
        return 0.1 + 1e-4 * k

    a = run_loop(GacppController(mode="gacpp"), nominal_tf("stance"), 400, stance=alt, ref=ramp)
    b = run_loop(GacppController(mode="gacpp", switching="parallel"), nominal_tf("stance"), 400, stance=alt, ref=ramp)
    np.testing.assert_array_equal(a[:150], b[:150])
    assert np.max(np.abs(a[150:] - b[150:])) > 1e-9


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("switching", ["serial", "parallel"])
def test_state_roundtrip_is_bit_identical(mode, switching):
    rng = np.random.default_rng(7)
    refs = 0.1 + 0.01 * rng.normal(size=300)
    thetas = 0.1 + 0.01 * rng.normal(size=300)
    phases = [(k // 50) % 2 == 0 for k in range(300)]
    cfg = ControllerConfig(mode=mode, switching=switching)
    a = GacppController(cfg)
    full = [(a.step(r, t, s), a.d_hat, a.r, a.theta_hat) for r, t, s in zip(refs, thetas, phases)]
    b = GacppController(cfg)
    part = [(b.step(r, t, s), b.d_hat, b.r, b.theta_hat) for r, t, s in zip(refs[:123], thetas[:123], phases[:123])]
    state = pickle.loads(pickle.dumps(json.loads(json.dumps(b.get_state()))))
    c = GacppController(cfg)
    c.set_state(state)
    part += [(c.step(r, t, s), c.d_hat, c.r, c.theta_hat) for r, t, s in zip(refs[123:], thetas[123:], phases[123:])]
    assert part == full
    b.reset()
    again = [(b.step(r, t, s), b.d_hat, b.r, b.theta_hat) for r, t, s in zip(refs, thetas, phases)]
    assert again == full


def test_state_from_another_configuration_is_refused():
    s = GacppController(mode="gacpp").get_state()
    with pytest.raises(ValueError, match="different configuration"):
        GacppController(mode="hybrid").set_state(s)


def test_non_finite_inputs_leave_state_unchanged():
    c = GacppController()
    c.step(0.1, 0.1, True)
    before = c.get_state()
    for args, name in (((math.nan, 0.1, True), "theta_ref"), ((0.1, math.inf, True), "theta")):
        with pytest.raises(ValueError, match=name):
            c.step(*args)
    assert c.get_state() == before


def test_non_finite_torque_gives_zero_and_error():
    c = GacppController()
    c.step(0.1, 0.1, True)
    with pytest.raises(ControllerError, match="non-finite torque"):
        c.step(1e308, -1e308, True)
    assert c.tau == 0.0
    with pytest.raises(ControllerError):
        c.step(0.1, 0.1, True)
    c.reset()
    assert math.isfinite(c.step(0.1, 0.1, True))


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(mode="lqr"), r"parameter 'mode' = 'lqr' refused: must be one of \('pd', 'dob', 'hybrid', 'gacpp'\)"),
        (dict(Ts=0.0), "parameter 'Ts' = 0.0 refused: must be > 0"),
        (dict(Ts=0.2), r"parameter 'Ts' = 0.2 refused: above the maximum 0.1"),
        (dict(q_cutoff_hz=501.0), "Nyquist"),
        (dict(J_swing=-1.0), "parameter 'J_swing' = -1.0 refused: must be > 0"),
        (dict(switching="diagonal"), "parameter 'switching' = 'diagonal' refused: must be one of"),
        (dict(nominal="average"), "parameter 'nominal' = 'average' refused: must be one of"),
        (dict(Kp=-1.0), r"parameter 'Kp' = -1.0 refused: below the minimum 0.0"),
        (dict(Kp=2e6), r"parameter 'Kp' = 2000000.0 refused: above the maximum 1000000.0"),
        (dict(q_order=3.0), "parameter 'q_order' = 3.0 refused: expected an Integer"),
        (dict(feedforward=1), "parameter 'feedforward' = 1 refused: expected True or False"),
        (dict(Kd=float("nan")), "parameter 'Kd' = nan refused: the value is not finite"),
        (dict(allowance="paper", alpha0=-5.0), "alpha0=-5"),
        (dict(q_discretization="tustin"), "relative degree 0"),
        (dict(bogus=1), "unknown controller parameter"),
    ],
)
def test_bad_configuration_messages(kw, match):
    with pytest.raises(ValueError, match=match):
        GacppController(**kw)
