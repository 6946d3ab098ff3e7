"""Q filter, allowance filters, DOB filters and feedforward design."""

import math

import control
import numpy as np
import pytest

from gacpp.core.analysis import freqresp
from gacpp.core.design import (
    allowance_filter,
    allowance_numerator,
    dob_filters,
    extrapolation_coefficients,
    feedforward,
    pd_zero,
    q_filter,
    relative_degree,
)
from gacpp.core.models import phase_models

TS = 1e-3
MODELS = phase_models(TS)
F = np.array([0.1, 1.0, 10.0, 45.0, 120.0, 300.0, 490.0])


def test_q_filter_zoh_matches_python_control():
    tau = 1.0 / (2 * math.pi * 45.0)
    qc = control.tf([3 * tau, 1.0], [tau**3, 3 * tau**2, 3 * tau, 1.0])
    qd = control.sample_system(qc, TS, method="zoh")
    num, den = q_filter(45.0, TS, 3, 2)
    np.testing.assert_allclose(freqresp((num, den), F, TS), qd(np.exp(2j * np.pi * F * TS)), rtol=1e-9)
    assert sum(num) / sum(den) == pytest.approx(1.0, abs=1e-14)
    assert relative_degree(num, den) == 1 and num[0] == 0.0


def test_q_filter_refuses_improper_combinations():
    with pytest.raises(ValueError, match="relative degree 0"):
        q_filter(45.0, TS, 3, 2, method="tustin")
    with pytest.raises(ValueError, match="relative degree 0"):
        q_filter(45.0, TS, 2, 0)
    with pytest.raises(ValueError, match="Nyquist"):
        q_filter(600.0, TS)
    with pytest.raises(ValueError, match="q_order"):
        q_filter(45.0, TS, 0, 0)
    with pytest.raises(ValueError, match="q_rel_degree"):
        q_filter(45.0, TS, 2, 3)


def _z(f):
    return np.exp(2j * np.pi * f * TS)


@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_allowance_forms(phase):
    m = MODELS[phase]
    z = _z(F)
    Gn = (m.b1 * z + m.b0) / ((z - 1) * (z - m.p))
    # paper, alpha0 = -1: Gn + Psi = b1 z / Ao, zero at the origin
    Ga = Gn + freqresp(allowance_filter(m, "paper", -1.0), F, TS)
    np.testing.assert_allclose(Ga, m.b1 * z / ((z - 1) * (z - m.p)), rtol=1e-9)
    assert allowance_numerator(m, "paper", -1.0) == (m.b1, 0.0)
    # DC-matched: Gn + Psi = (b1 + b0) z / Ao; Psi = b0 / (z - p) has no integrator
    Gdc = Gn + freqresp(allowance_filter(m, "dc"), F, TS)
    np.testing.assert_allclose(Gdc, (m.b1 + m.b0) * z / ((z - 1) * (z - m.p)), rtol=1e-9)
    num, den = allowance_filter(m, "dc")
    assert np.all(np.abs(np.roots(den)) < 1)
    # other alpha0 move the zero to -(1 + alpha0) b0 / b1
    c1, c0 = allowance_numerator(m, "paper", -0.5)
    assert -c0 / c1 == pytest.approx(0.5 * m.sampling_zero)


def test_allowance_refuses_zero_outside_unit_circle():
    with pytest.raises(ValueError, match="alpha0=-4"):
        allowance_numerator(MODELS["stance"], "paper", -4.0)
    with pytest.raises(ValueError, match="allowance must be one of"):
        allowance_numerator(MODELS["stance"], "half")


@pytest.mark.parametrize("form", [None, "paper", "dc"])
@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_dob_filters_are_q_times_inverse(form, phase):
    m = MODELS[phase]
    q = q_filter(45.0, TS)
    (nth, dth), (nu, du) = dob_filters(m, q, form)
    z = _z(F)
    Q = freqresp(q, F, TS)
    Gn = (m.b1 * z + m.b0) / ((z - 1) * (z - m.p))
    Ga = Gn + freqresp(allowance_filter(m, form), F, TS)
    np.testing.assert_allclose(freqresp((nth, dth), F, TS), Q / Ga, rtol=1e-8)
    np.testing.assert_allclose(freqresp((nu, du), F, TS), Q * Gn / Ga, rtol=1e-8)
    assert nu[0] == 0.0  # u-path strictly proper: no algebraic loop
    assert np.all(np.abs(np.roots(dth)) < 1) and np.all(np.abs(np.roots(du)) < 1)
    # only the conventional inverse has its pole at the sampling zero
    has_pole_at_sampling_zero = np.any(np.isclose(np.roots(dth), m.sampling_zero, atol=1e-6))
    assert has_pole_at_sampling_zero == (form is None)


def test_extrapolation_exact_for_polynomials():
    for order in range(0, 5):
        c = extrapolation_coefficients(order)
        for deg in range(order + 1):
            def x(k, deg=deg):
                return 0.3 + 0.7 * k**deg
            assert sum(ci * x(-i) for i, ci in enumerate(c)) == pytest.approx(x(2), abs=1e-9)
    assert extrapolation_coefficients(-1) == (1.0,)


@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_feedforward_is_proper_stable_and_zero_phase(phase):
    m = MODELS[phase]
    num, den = feedforward(m, 600.0, 0.6, extrapolation=-1)  # no preview: acts on the reference two samples late
    poles = np.roots(den)
    assert np.all(np.abs(poles) < 1)
    assert np.min(np.abs(poles + 1)) > 1.0  # nothing near z = -1
    assert poles == pytest.approx([pd_zero(600.0, 0.6, TS)]) and pd_zero(600.0, 0.6, TS) == pytest.approx(0.5)
    z = _z(F)
    Gn = (m.b1 * z + m.b0) / ((z - 1) * (z - m.p))
    C = 600.0 + 0.6 * (1 - 1 / z) / TS
    Gclosed = Gn * C / (1 + Gn * C)
    g_star = Gclosed * freqresp((num, den), F, TS) * z**2  # preview undone
    np.testing.assert_allclose(g_star.imag, 0.0, atol=1e-9)  # zero phase error
    expected = np.abs(m.b1 + m.b0 / z) ** 2 / (m.b1 + m.b0) ** 2
    np.testing.assert_allclose(g_star.real, expected, rtol=1e-9)
    assert g_star.real[0] == pytest.approx(1.0, abs=1e-6)
