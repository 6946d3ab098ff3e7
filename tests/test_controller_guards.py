"""The Python controller's guards: states, models and parameters it refuses (with the reason)
instead of failing later, and the estimator's corner cases that must not raise."""

from __future__ import annotations

import math

import pytest

from gacpp.core.adapt import quality
from gacpp.core.controller import GacppController
from gacpp.core.identify.arx import PhaseRLS


def test_a_state_with_an_open_segment_at_phase_minus_one_is_refused():
    """Phase -1 (no segment fed yet) with a segment open is no state the adaptation reaches."""
    ctl = GacppController(adapt=True)
    state = ctl.get_state()
    state["adaptation"]["open"] = True
    with pytest.raises(ValueError, match="adaptation's segment is out of range"):
        GacppController(adapt=True).set_state(state)
    for key, value in (("phase", 2), ("skip", 3)):
        bad = ctl.get_state()
        bad["adaptation"][key] = value
        with pytest.raises(ValueError, match="out of range"):
            GacppController(adapt=True).set_state(bad)
    GacppController(adapt=True).set_state(ctl.get_state())


def test_regressors_whose_products_underflow_give_no_excitation_not_a_division_by_zero():
    """Angles of 1e-160 rad: each sum of squares of the regressors is positive but a product of
    two underflows to 0; the estimate has no excitation (no update), the step does not raise."""
    ctl = GacppController(adapt=True)
    for k in range(2000):
        ctl.step(1e-160 * (1 + k), 1e-160 * (1 + k), True)
    a = ctl.adaptation
    assert a.checks["stance"] > 5 and a.updates["stance"] == 0
    assert quality(a.rls["stance"])[0] == 0.0


def _estimator():
    """A stance estimator after 300 rows, its estimate put back to its physical initial guess."""
    r = PhaseRLS(1e-3, lam=0.9995, initial=(0.03, 1.5))
    guess = list(r._th_iv)
    r.start_segment()
    for k in range(300):
        r.update(0.1 * math.sin(0.01 * k) + 0.001 * math.sin(0.37 * k), 0.5 * math.sin(0.05 * k))
    r._th_iv = guess
    return r


def test_an_overflowed_residual_or_covariance_gives_infinite_standard_errors():
    """A residual sum that overflows (NaN or -inf) or a covariance that does is no bound on the
    spread: the standard errors are infinite, so the guard refuses the update (not 0, which
    would read as no uncertainty)."""
    r = _estimator()
    exc, J, B, se_J, se_B = quality(r)
    assert math.isfinite(J) and 0.0 < se_J < math.inf and 0.0 < se_B < math.inf
    r._Syy, r._Sxy = 1.5e308, [1e308, 1e308, 1e308]  # rss = Syy - 2 th Sxy overflows
    assert quality(r)[3:] == (math.inf, math.inf)
    r = _estimator()
    r._P_iv = [1e300] * 9  # the covariance Q Szz Q^T overflows
    assert quality(r)[3:] == (math.inf, math.inf)


#: A heavy wearer: stance J = 400 kg m^2, B = 3e5 N m s/rad, beyond the table's maxima of J_stance
#: (100) and B_stance (1e5); the initial models are a fifth of it, the adaptation's bounds 5 times them.
HEAVY = dict(mode="hybrid", adapt=True, adapt_delay=0, adapt_mgl_stance=0.0, adapt_mgl_swing=0.0, J_stance=80.0,
             B_stance=4e4, J_swing=80.0, B_swing=4e4, dither_amplitude=40.0, tau_max=100.0)


def heavy_knee(J: float = 400.0, B: float = 3e5, Ts: float = 1e-3):
    """The exact ZOH of ``J theta'' + B theta' = tau``: a function (theta, omega, tau) -> (theta, omega)."""
    a = B / J
    p = math.exp(-a * Ts)

    def step(theta, omega, tau):
        w = tau / B
        return theta + w * Ts + (omega - w) * (1.0 - p) / a, w + (omega - w) * p
    return step


def test_adapted_models_stay_within_the_parameter_table():
    """The adaptation of a wearer heavier than the table allows stops at the table's maxima of
    J_stance and B_stance (a host feeding the models in use back as parameters is not refused)."""
    ctl, knee = GacppController(**HEAVY), heavy_knee()
    theta = omega = 0.0
    most = [0.0, 0.0]
    for k in range(20000):
        tau = ctl.step(0.3 * math.sin(2 * math.pi * k * 1e-3), theta, True)
        theta, omega = knee(theta, omega, tau)
        most = [max(most[0], ctl.J_stance_hat), max(most[1], ctl.B_stance_hat)]
    assert most == [100.0, 1e5] and ctl.adaptation.updates["stance"] > 2
    ctl.set_nominal("stance", ctl.J_stance_hat, ctl.B_stance_hat)


def test_a_model_that_needs_longer_filters_is_refused_before_any_filter_changes():
    """The dob mode on a swing model whose b0 is exactly 0 (shorter filters), then a model whose
    b0 is not: refused naming the phase and the model, every filter and model unchanged."""
    ctl = GacppController(mode="dob", nominal="swing", J_swing=100.0, B_swing=1.5878e-11)
    assert ctl._design.f_theta[0][1][-1] != 0.0 and len(ctl._design.f_theta[0][1]) == 4
    before = [(f.b0, f.bt, f.at) for f in ctl._filters()], dict(ctl.nominal)
    with pytest.raises(ValueError, match=r"the swing model \(J=0.0085, B=3.0\) needs a f_theta filter of 5 and 5 "):
        ctl.set_nominal("swing", 0.0085, 3.0)
    assert ([(f.b0, f.bt, f.at) for f in ctl._filters()], ctl.nominal) == before


@pytest.mark.parametrize("mode", ["pd", "gacpp"])
def test_a_sampling_period_that_makes_the_pd_gain_infinite_is_refused_at_configuration(mode):
    """Ts = 1e-310 s (in its range) with Kd = 1e4: Kd/Ts overflows; refused naming Kd and Ts
    rather than accepted and every step then failing with a non-finite torque."""
    with pytest.raises(ValueError, match=r"^Kd=10000.0 over Ts=1e-310 s gives the PD a gain Kd/Ts that is not "
                                         r"finite \(k0=inf\)"):
        GacppController(mode=mode, Ts=1e-310, Kd=1e4)
    GacppController(mode="pd", Ts=1e-310, Kd=0.0, Kp=10.0).step(0.1, 0.0, True)  # no Kd: finite gains
