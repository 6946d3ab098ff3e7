"""The loop's transport delay as a design parameter (``loop_delay``, gacpp.core.design)."""

from __future__ import annotations

import warnings

import control
import numpy as np
import pytest

from gacpp.core.analysis import freqresp, plant_model, two_inertia_plant
from gacpp.core.controller import ControllerConfig, controller_design, feedback_filters
from gacpp.core.design import dob_filters, feedforward, pd_filter, q_filter
from gacpp.core.models import phase_models
from gacpp.cosim.inprocess import make_setup, simulate_inprocess

TS = 1e-3
MODELS = phase_models(TS)
F = np.array([0.1, 1.0, 10.0, 45.0, 120.0, 300.0, 490.0])


def _z(f):
    return np.exp(2j * np.pi * f * TS)


@pytest.mark.parametrize("d", [1, 2, 5])
@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_feedforward_makes_the_delayed_closed_loop_zero_phase(d, phase):
    """Gclosed of z^-d Gn times Ff (fed 2 + d samples ahead) is the ZPETC target G*: real, and
    |Bo(z)|^2 / (b1 + b0)^2; the preview variant fed 2 samples ahead with d more extrapolated
    (order -1: none) is the same filter."""
    m = MODELS[phase]
    z = _z(F)
    gd = z ** -d * (m.b1 * z + m.b0) / ((z - 1) * (z - m.p))
    c = 600.0 + 0.6 * (1 - 1 / z) / TS
    closed = gd * c / (1 + gd * c)
    for preview, ahead in ((False, 2 + d), (True, 2)):
        ff = feedforward(m, 600.0, 0.6, -1, d, preview=preview)
        g_star = closed * freqresp(ff, F, TS) * z ** (ahead + (d if preview else 0))
        np.testing.assert_allclose(g_star.imag, 0.0, atol=1e-8)
        np.testing.assert_allclose(g_star.real, np.abs(m.b1 + m.b0 / z) ** 2 / (m.b1 + m.b0) ** 2, rtol=1e-8)


@pytest.mark.parametrize("form", [None, "paper", "dc"])
@pytest.mark.parametrize("d", [1, 3])
def test_the_dob_of_a_delayed_nominal_plant_ignores_the_torque(form, d):
    """On theta = Gn (z^-d u + dist): F_theta Gn z^-d = F_u, so d_hat does not depend on u."""
    m = MODELS["swing"]
    (fth, fu) = dob_filters(m, q_filter(45.0, TS), form, -1.0, d)
    z = _z(F)
    gn = (m.b1 * z + m.b0) / ((z - 1) * (z - m.p))
    np.testing.assert_allclose(freqresp(fth, F, TS) * gn * z ** -d, freqresp(fu, F, TS), rtol=1e-8)
    assert fu[0][: d + 1] == (0.0,) * (d + 1)


def test_zero_delay_is_the_undelayed_design():
    a = controller_design(ControllerConfig())
    b = controller_design(ControllerConfig(loop_delay=1))
    assert a.f_theta == b.f_theta and a.q == b.q
    assert b.f_u[0][0] == (0.0,) + a.f_u[0][0] and b.f_u[0][1] == a.f_u[0][1]


def _ctf(tf):
    num, den = (np.asarray(p, float) for p in tf)
    n = max(len(num), len(den))
    return control.tf(np.pad(num, (0, n - len(num))), np.pad(den, (0, n - len(den))), TS)


def _loop(cfg, plant, phase):
    """Largest closed-loop pole and vector margin of the loop frozen in ``phase`` (python-control)."""
    f_theta, f_u = feedback_filters(cfg, phase)
    K = (_ctf((pd_filter(cfg.Kp, cfg.Kd, cfg.Ts), (1.0,))) + _ctf(f_theta)) / (1 - _ctf(f_u))
    G = _ctf(two_inertia_plant(plant, phase, TS))
    poles = control.feedback(G, K).poles()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        sm = control.stability_margins(G * K, returnall=True)[2]
    return float(np.max(np.abs(poles))), float(np.min(sm))


def test_loop_analysis_of_the_walkon_plant_under_a_jacobi_master():
    """The walkon plant's linear part with its one sample of delay and one more (a Jacobi master):
    designed for no delay the swing loop keeps a vector margin below 0.05 (largest pole 0.989);
    designed for the extra sample it has 0.24, near the Gauss-Seidel loop's 0.32."""
    gs, jacobi = plant_model("walkon", delay_samples=1), plant_model("walkon", delay_samples=2)
    pole0, vm0 = _loop(ControllerConfig(), jacobi, "swing")
    pole1, vm1 = _loop(ControllerConfig(loop_delay=1), jacobi, "swing")
    _, vm_gs = _loop(ControllerConfig(), gs, "swing")
    print(f"swing: Jacobi d=0: |z| {pole0:.4f} VM {vm0:.3f}; d=1: |z| {pole1:.4f} VM {vm1:.3f}; "
          f"Gauss-Seidel d=0: VM {vm_gs:.3f}")
    assert pole0 > 0.98 and vm0 < 0.05
    assert pole1 < 0.95 and vm1 > 0.2 and vm1 > 0.6 * vm_gs
    for phase in ("stance", "swing"):
        assert _loop(ControllerConfig(loop_delay=1), jacobi, phase)[0] < 1.0


@pytest.mark.slow
def test_walking_with_one_sample_more_delay():
    """The walkon plant with 2 ms of torque delay instead of 1 ms (one sample more, as a Jacobi
    master adds): loop_delay=0 is not stable; loop_delay=1 is, and tracks within 1.5 x the RMS
    of the 1-ms loop with loop_delay=0."""
    def run(delay_s, d):
        s = make_setup("gacpp", "walkon", 10.0, [f"plant.delay_s={delay_s!r}", f"controller.loop_delay={d}",
                                                "plant.seed=1"])
        return simulate_inprocess(s).summary

    ref, bad, good = run(0.001, 0), run(0.002, 0), run(0.002, 1)
    print(f"RMS: 1 ms, d=0: {ref['rms_error_deg']:.4f}; 2 ms, d=0: {bad['rms_error_deg']:.4f} "
          f"(stable {bad['stable']}); 2 ms, d=1: {good['rms_error_deg']:.4f}")
    assert ref["stable"] and good["stable"] and not bad["stable"]
    assert good["rms_error_deg"] < 1.5 * ref["rms_error_deg"] < bad["rms_error_deg"]
