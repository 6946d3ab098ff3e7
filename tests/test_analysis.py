"""Fig. 3 data, Zu/Zd, closed-loop stability and the analytic claim of algorithm.md section 4."""

import control
import numpy as np
import pytest

from gacpp.core.analysis import (
    GRAVITY,
    actual_plant,
    analyze,
    closed_loop_poles,
    freqresp,
    pole_zero_data,
    stability_table,
    zd_over_g,
)
from gacpp.core.controller import ControllerConfig
from gacpp.core.design import dob_filters, pd_filter, q_filter
from gacpp.core.models import phase_models

TS = 1e-3
MODELS = phase_models(TS)


def test_pole_zero_data_fig3():
    data = pole_zero_data(TS)
    for phase, zero in (("stance", -0.508), ("swing", -0.7215)):
        rows = data[phase]
        assert len(rows) == 9
        mean = next(r for r in rows if r["J_is"] == "mean" and r["B_is"] == "mean")
        assert mean["zero_G"] == pytest.approx(zero, abs=5e-4)
        assert all(r["zero_Ga_paper"] == 0.0 and r["zero_Ga_dc"] == 0.0 for r in rows)  # Fig. 3b
        assert all(-1 < r["zero_G"] < -0.4 for r in rows)
        assert all(r["poles"][0] == 1.0 and 0 < r["poles"][1] < 1 for r in rows)
    # more inertia and less damping push the sampling zero towards -1 (paper, Sec. 3.1)
    st = {(r["J_is"], r["B_is"]): r["zero_G"] for r in data["stance"]}
    assert st[("max", "min")] < st[("mean", "mean")] < st[("min", "max")]


@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_analytic_claim_section4(phase):
    """With the plant equal to the nominal model: |Zd/G| = b0/b1 at low frequency for the paper's
    allowance filter (exactly, at every frequency, when Q = 1); the DC-matched form and the
    conventional DOB reject slow disturbances almost fully."""
    m = MODELS[phase]
    b0_b1 = m.b0 / m.b1
    cfg = ControllerConfig()
    paper = zd_over_g(m, [0.1], cfg, "paper")[0]
    assert paper == pytest.approx(b0_b1, rel=1e-3)
    assert paper == pytest.approx({"stance": 0.508, "swing": 0.7215}[phase], abs=1e-3)
    assert zd_over_g(m, [0.1], cfg, None)[0] < 1e-3
    assert zd_over_g(m, [0.1], cfg, "dc")[0] < 1e-3
    # Q = 1 exactly: residual Zd/G = Psi / (Gn + Psi) = -b0 / (b1 z) for alpha0 = -1
    f = np.array([0.1, 10.0, 100.0, 400.0])
    z = np.exp(2j * np.pi * f * TS)
    Gn = (m.b1 * z + m.b0) / ((z - 1) * (z - m.p))
    Psi = -m.b0 / ((z - 1) * (z - m.p))
    np.testing.assert_allclose(np.abs(Psi / (Gn + Psi)), b0_b1, rtol=1e-12)


def test_claimed_conventional_figure():
    """algorithm.md quotes |Zd/G| about 0.0035 at 0.1 Hz for the conventional DOB; with the binomial
    ZOH Q at 45 Hz it is ten times smaller, about w Ts / 2 (the half-sample lag of the ZOH Q)."""
    v = zd_over_g(MODELS["stance"], [0.1], ControllerConfig(), None)[0]
    assert v == pytest.approx(2 * np.pi * 0.1 * TS / 2, rel=0.02)


def test_analyze_summary():
    a = analyze()
    st = a["phases"]["stance"]
    assert st["sampling_zero"] == pytest.approx(-0.508, abs=5e-4)
    assert st["zero_Ga"] == {"paper": 0.0, "dc": 0.0}
    assert st["zd_over_g"]["gacpp-paper"]["0.1Hz"] == pytest.approx(st["b0_over_b1"], rel=1e-3)
    assert set(st["zd_over_g"]) == {"dob-mean", "hybrid", "gacpp-paper", "gacpp-dc"}


@pytest.mark.parametrize("mode, form", [("dob", None), ("gacpp", "paper"), ("gacpp", "dc")])
def test_closed_loop_poles_match_python_control(mode, form):
    cfg = ControllerConfig(mode=mode, allowance=form or "paper", nominal="stance")
    actual = actual_plant(0.03, 60.0, TS, k=-GRAVITY["stance"])
    poles = closed_loop_poles(cfg, "stance", actual)
    q = q_filter(45.0, TS)
    (nth, dth), (nu, du) = dob_filters(MODELS["stance"], q, form)

    def tf(num, den):
        n = max(len(num), len(den))
        return control.tf(np.pad(num, (0, n - len(num))), np.pad(den, (0, n - len(den))), TS)

    G = tf(*actual)
    K = (tf(pd_filter(600, 0.6, TS), (1.0,)) + tf(nth, dth)) / (1 - tf(nu, du))
    ref = control.feedback(G, K).poles()
    assert np.max(np.abs(poles)) == pytest.approx(np.max(np.abs(ref)), rel=1e-6)


def test_stability_table_reproduces_the_papers_ranking():
    """The conventional DOB with one fixed model is unstable in the phase it does not model (paper,
    Fig. 9); the hybrid DOB and GACPP are stable in both phases for every Table-2 corner."""
    rows = stability_table(TS)
    by = {}
    for r in rows:
        by.setdefault(r.variant, []).append(r)
    for variant in ("hybrid", "gacpp-paper", "gacpp-dc", "pd"):
        assert all(r.stable for r in by[variant]), variant
    assert not all(r.stable for r in by["dob-stance"] if r.phase == "swing")
    assert not all(r.stable for r in by["dob-swing"] if r.phase == "stance")
    assert not all(r.stable for r in by["dob-mean"] if r.phase == "swing")
    assert all(r.stable for r in by["dob-stance"] if r.phase == "stance")


def test_freqresp_of_pure_delay():
    np.testing.assert_allclose(freqresp(((0.0, 1.0), (1.0,)), [100.0], TS), np.exp(-2j * np.pi * 0.1))
