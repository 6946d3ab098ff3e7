"""Fig. 3 data, Zu/Zd, closed-loop stability and the analytic claim of algorithm.md section 4."""

import json
import math
import subprocess
import sys

import control
import numpy as np
import pytest
from scipy import signal

from gacpp.core.analysis import (
    GRAVITY,
    LOOP_VARIANTS,
    _controller_tf,
    _ctf,
    actual_plant,
    analyze,
    closed_loop_poles,
    format_analysis,
    format_loop_analysis,
    freqresp,
    loop_analysis,
    plant_model,
    pole_zero_data,
    report,
    stability_table,
    two_inertia_plant,
    zd_over_g,
)
from gacpp.core.controller import ControllerConfig, feedback_filters
from gacpp.core.design import dob_filters, pd_filter, q_filter
from gacpp.core.models import phase_models
from gacpp.core.parameters import BY_NAME
from gacpp.core.robustness import (
    ADAPTIVE_GUARDS,
    GUARD_PARAMETERS,
    analyze_report,
    format_robustness,
    robustness_map,
)

TS = 1e-3
MODELS = phase_models(TS)
TABLE2_MEANS = {p: (m.J, m.B) for p, m in MODELS.items()}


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



# ------------------------------------------------------------------------------------------------
# loop analysis around the two-inertia knee (gacpp analyze)

Q1 = ControllerConfig(q_order=1, q_rel_degree=1)
WALKON = plant_model("walkon")


@pytest.fixture(scope="module")
def loops():
    return {"q1": loop_analysis(Q1), "q2": loop_analysis(ControllerConfig())}


@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_rigid_plant_model_is_the_zoh_of_eq_1_2(phase):
    """Without compliance, lag and delay the analysis plant is actual_plant's 1/(J s^2 + B s + k)."""
    model = plant_model("walkon", compliance=False, actuator_bandwidth_hz=0.0, delay_samples=0)
    num, den = two_inertia_plant(model, phase, TS)
    J, B = TABLE2_MEANS[phase]
    k = (-1 if phase == "stance" else 1) * GRAVITY[phase] * math.cos(model.theta0)
    ref = actual_plant(J, B, TS, k=k)
    f = [0.1, 10.0, 100.0, 400.0]
    np.testing.assert_allclose(freqresp((num, den), f, TS), freqresp(ref, f, TS), rtol=1e-9)


def test_two_inertia_plant_rigid_at_low_frequency_resonant_near_its_resonance():
    num, den = two_inertia_plant(WALKON, "swing", TS)
    rigid = two_inertia_plant(plant_model("walkon", compliance=False), "swing", TS)
    assert abs(freqresp((num, den), [1.0], TS)[0] / freqresp(rigid, [1.0], TS)[0] - 1) < 1e-3
    poles = np.roots(np.trim_zeros(np.asarray(den), "b"))
    f_res = WALKON.resonance("swing")
    assert f_res == pytest.approx(math.sqrt(2e4 * 0.0049783 / (0.0015 * (0.0049783 - 0.0015))) / (2 * math.pi))
    # the transmission mode, aliased by the 1-kHz sampling to 1000 Hz - f (316 Hz: damped 684 Hz)
    aliased = [p for p in poles if abs(abs(np.angle(p)) / (2 * math.pi * TS) - (1000 - f_res)) < 20.0]
    assert aliased and 0.5 < abs(aliased[0]) < 1


def test_resonance_override_sets_the_stiffness():
    m = plant_model("walkon", resonance_hz=400.0)
    assert m.stiffness == pytest.approx(0.0015 * (2 * math.pi * 400.0) ** 2)
    with pytest.raises(ValueError, match="plant.transmission_stiffness"):
        plant_model("walkon", transmission_stiffness=-1.0)
    with pytest.raises(ValueError, match=r"no parameter\(s\) \['stiffnes'\]"):
        plant_model("walkon", stiffnes=1.0)


@pytest.mark.parametrize("variant", list(LOOP_VARIANTS))
@pytest.mark.parametrize("phase", ["stance", "swing"])
def test_loop_poles_of_python_control_agree_with_the_characteristic_polynomial(loops, variant, phase):
    cfg = ControllerConfig(**LOOP_VARIANTS[variant])
    poles = closed_loop_poles(cfg, phase, two_inertia_plant(WALKON, phase, TS))
    assert loops["q2"]["variants"][variant][phase]["max_modulus"] == pytest.approx(np.max(np.abs(poles)), rel=1e-6)


def test_chatter_mechanism_first_order_q(loops):
    """With a first-order Q the hybrid DOB's inverse-model pole (the swing sampling zero, -0.72)
    is pushed out by the unmodelled lag, delay and compliance to a real pole near -0.84: a
    lightly damped oscillation at exactly 500 Hz. The allowance filter removes it: its loops
    have no pole near Nyquist above 0.65 (measured 0.60 paper form, 0.61 DC-matched, both at
    317 Hz). The review's 0.93 / 0.62 / 0.52 are not reproduced on this plant."""
    v = loops["q1"]["variants"]
    nyq = v["hybrid"]["swing"]["near_nyquist"]
    assert nyq["frequency_hz"] == pytest.approx(500.0) and 0.8 < nyq["modulus"] < 0.87
    assert nyq["modulus"] > abs(MODELS["swing"].sampling_zero) + 0.08
    for form in ("gacpp-paper", "gacpp-dc"):
        other = v[form]["swing"]["near_nyquist"]
        assert other["modulus"] < 0.65 and other["frequency_hz"] < 400.0


def test_chatter_mechanism_in_stance_is_the_noise_gain_near_nyquist(loops):
    """In stance every variant has the transmission mode near 420 Hz at about the same modulus
    (0.83); what differs is how much the loop amplifies encoder noise (and backlash impacts)
    there: with a first-order Q the hybrid's gain from the measured angle to the torque near
    Nyquist is 2.7 times the DC-matched form's (measured 8.3e4 against 3.1e4 N m/rad), and the
    default Q divides it by nine."""
    v = loops["q1"]["variants"]
    moduli = [v[name]["stance"]["near_nyquist"]["modulus"] for name in ("hybrid", "gacpp-paper", "gacpp-dc")]
    assert max(moduli) - min(moduli) < 0.02
    assert v["hybrid"]["stance"]["hf_noise_gain"] > 2.5 * v["gacpp-dc"]["stance"]["hf_noise_gain"]
    assert v["hybrid"]["stance"]["hf_noise_gain"] > 1.5 * v["gacpp-paper"]["stance"]["hf_noise_gain"]
    assert 400 < v["hybrid"]["stance"]["hf_noise_gain_hz"] < 480
    q2 = loops["q2"]["variants"]["hybrid"]["stance"]["hf_noise_gain"]
    assert q2 < v["hybrid"]["stance"]["hf_noise_gain"] / 5


def test_default_q_keeps_the_nyquist_pole_at_the_sampling_zero_and_the_paper_form_rings_at_60_hz(loops):
    """With the default Q (order 3, relative degree 2) the hybrid's 500-Hz pole stays at the bare
    sampling zero (0.718 against 0.722); the least damped loop is then the paper form's in swing,
    a pole of modulus 0.96 near 58 Hz (damping ratio 0.12), with a vector margin of 0.10."""
    v = loops["q2"]["variants"]
    nyq = v["hybrid"]["swing"]["near_nyquist"]
    assert nyq["frequency_hz"] == pytest.approx(500.0)
    assert nyq["modulus"] == pytest.approx(abs(MODELS["swing"].sampling_zero), abs=0.01)
    slow = v["gacpp-paper"]["swing"]["slow"]
    assert 50.0 < slow["frequency_hz"] < 65.0 and slow["damping"] < 0.2
    oscillatory = [r[ph]["slow"] for name, r in v.items() for ph in r
                   if r[ph]["stable"] and r[ph]["slow"]["frequency_hz"] > 1.0 and name != "gacpp-paper"]
    assert all(o["damping"] > slow["damping"] for o in oscillatory)
    assert v["gacpp-paper"]["swing"]["vector_margin"] < min(
        v[name]["swing"]["vector_margin"] for name in ("hybrid", "gacpp-dc"))


def test_the_conventional_dob_is_unstable_in_swing_and_has_no_noise_gain(loops):
    for q in ("q1", "q2"):
        row = loops[q]["variants"]["dob-mean"]["swing"]
        assert not row["stable"] and row["max_modulus"] > 1 and row["h2_noise_to_tau"] is None


def test_h2_noise_gain_is_the_pulse_response_energy(loops):
    """The H2 gain from encoder noise to torque equals sqrt(sum h_k^2) of the closed loop's
    pulse response, computed independently with scipy; the first-order Q passes more noise."""
    cfg = ControllerConfig(mode="hybrid")
    G = _ctf(two_inertia_plant(WALKON, "stance", TS), TS)
    T = control.feedback(_controller_tf(cfg, "stance"), G)
    num, den = np.squeeze(T.num[0][0]), np.squeeze(T.den[0][0])
    _, (h,) = signal.dimpulse((num, den, TS), n=20000)
    h2 = loops["q2"]["variants"]["hybrid"]["stance"]["h2_noise_to_tau"]
    assert h2 == pytest.approx(math.sqrt(np.sum(h ** 2)), rel=1e-4)
    for phase in ("stance", "swing"):
        q1 = loops["q1"]["variants"]["hybrid"][phase]["h2_noise_to_tau"]
        assert q1 > loops["q2"]["variants"]["hybrid"][phase]["h2_noise_to_tau"]
    row = loops["q2"]["variants"]["hybrid"]["stance"]
    assert row["tau_rms_quantization"] == pytest.approx(h2 * 2 * math.pi / 16384 / math.sqrt(12))


def test_json_and_text_forms(loops):
    data = json.loads(report(Q1, as_json=True))
    assert data["phases"]["stance"]["sampling_zero"] == pytest.approx(-0.508, abs=5e-4)
    moduli = {v: data["loop"]["variants"][v]["swing"]["near_nyquist"]["modulus"] for v in LOOP_VARIANTS}
    assert moduli["hybrid"] == pytest.approx(loops["q1"]["variants"]["hybrid"]["swing"]["near_nyquist"]["modulus"])
    assert data["loop"]["q_order"] == 1 and data["loop"]["plant"]["stiffness"] == 2e4
    text = report(Q1)
    assert text.startswith(format_analysis(analyze(Q1)))
    assert format_loop_analysis(loops["q1"]) in text
    line = next(x for x in text.splitlines() if x.startswith("hybrid       swing"))
    assert "@   500 Hz" in line
    assert "unstable" in next(x for x in text.splitlines() if x.startswith("dob-mean     swing"))


# ------------------------------------------------------------------------------------------------
# robustness map over nominal / true J and B (gacpp analyze)

@pytest.fixture(scope="module")
def rmap():
    return robustness_map()


def _at(result, phase, rj, rb):
    i, k = result["j_ratios"].index(rj), result["b_ratios"].index(rb)
    return result["phases"][phase]["max_modulus"][i][k]


def test_analyze_report_is_the_report_and_the_map(rmap):
    text = analyze_report(robustness=rmap)
    assert text == report() + "\n\n" + format_robustness(rmap)
    data = json.loads(analyze_report(robustness=rmap, as_json=True))
    assert data["robustness"]["phases"].keys() == {"stance", "swing"} and "loop" in data


def test_the_map_is_the_loops_largest_pole_at_every_cell(rmap):
    """The batched evaluation equals closed_loop_poles of the controller with its nominal J, B
    scaled, around the walkon plant (to 1e-9), at cells on both sides of the boundary."""
    for phase in ("stance", "swing"):
        G = two_inertia_plant(WALKON, phase, TS)
        J, B = TABLE2_MEANS[phase]
        for rj, rb in ((1.0, 1.0), (0.25, 4.0), (4.0, 0.25), (2.0, 2.0)):
            cfg = ControllerConfig(**{f"J_{phase}": J * rj, f"B_{phase}": B * rb})
            ref = np.max(np.abs(closed_loop_poles(cfg, phase, G)))
            assert _at(rmap, phase, rj, rb) == pytest.approx(ref, rel=1e-9), (phase, rj, rb)
    loop = loop_analysis(ControllerConfig())["variants"]["gacpp-dc"]
    for phase in ("stance", "swing"):
        assert _at(rmap, phase, 1.0, 1.0) == pytest.approx(loop[phase]["max_modulus"], rel=1e-9)


def test_the_map_reproduces_the_study(rmap):
    """The study (nominal J, B of the default controller scaled by 1/4 .. 4, walkon plant) found the
    swing loop unstable from a B ratio of 2 (largest pole 1.017) and stance from 4, the J ratio
    barely mattering. On its grid of powers of two at J ratio 1 the map gives the same: swing
    1.017 (to 5e-4) at B ratio 2, stance stable at 2 (0.996) and unstable at 4. Between the grid
    points the boundary is at B ratio 1.83 in swing (within 10 % of 2) and at 2.13 in stance, not
    4: the study's grid had no point between 2 and 4. Over J ratios 1/4 .. 4 the boundary stays
    within 25 % of its J-ratio-1 value (measured: swing 1.56-2.05, stance 2.01-2.48)."""
    assert _at(rmap, "swing", 1.0, 2.0) == pytest.approx(1.017, abs=5e-4)
    assert _at(rmap, "swing", 1.0, 1.0) < 1.0
    assert _at(rmap, "stance", 1.0, 2.0) < 1.0 < _at(rmap, "stance", 1.0, 4.0)
    one = rmap["j_ratios"].index(1.0)
    edges = {ph: np.array(rmap["phases"][ph]["unstable_from_b_ratio"], dtype=float) for ph in ("stance", "swing")}
    assert edges["swing"][one] == pytest.approx(2.0, rel=0.10)
    assert 2.0 < edges["stance"][one] < 2.5
    for ph, e in edges.items():
        assert np.all(np.isfinite(e)) and np.all(np.abs(e / e[one] - 1.0) < 0.25), (ph, e)
        assert all(v is None for v in rmap["phases"][ph]["unstable_below_b_ratio"])  # stable down to 1/4
        # the B ratio moves the largest pole far more than the J ratio does
        m = np.array(rmap["phases"][ph]["max_modulus"], dtype=float)
        assert np.ptp(m[one, :]) > 3 * np.ptp(m[:, rmap["b_ratios"].index(1.0)])


def test_the_guards_are_the_controllers_adapt_parameters(rmap):
    """The map's guards are the parameter table's adapt_* rows (the defaults: bounds 0.2-5 x the
    initial model, x1.25 up and /2.5 down per update of 200 rows, nominal B = 0.9 x the estimate),
    or a configuration's own. They let the nominal B reach the unstable region: from B x1.42 in
    swing (at the lowest J factor), two updates at x1.25 (0.4 s), which takes a B estimate 1.58 x
    the true one; a right estimate (B x0.9) is stable for every reachable J in both phases. Bounds
    of 0.5-1.3 keep every reachable nominal stable."""
    assert dict(ADAPTIVE_GUARDS) == {key: BY_NAME[name].default for key, name in GUARD_PARAMETERS.items()}
    assert rmap["guards"] == {"factor_min": 0.2, "factor_max": 5.0, "rate_up": 1.25, "rate_down": 2.5,
                              "update_rows": 200, "b_margin": 0.9}
    for ph in ("stance", "swing"):
        g = rmap["phases"][ph]["guards"]
        assert not g["all_stable"] and g["worst"]["b_ratio"] == pytest.approx(5.0)
        assert g["ratios"][0] == pytest.approx(0.2) and g["ratios"][-1] == pytest.approx(5.0)
        assert 1.0 in g["ratios"] and 0.9 in g["ratios"]
        assert g["margin_stable"] and g["margin_max_modulus"] < 1.0
        assert g["estimate_over_true_to_unstable_up"] == pytest.approx(g["unstable_from_b_ratio"] / 0.9)
    sw = rmap["phases"]["swing"]["guards"]
    assert sw["unstable_from_b_ratio"] == pytest.approx(1.42, abs=0.01) and sw["stable_b_range"][1] == sw[
        "unstable_from_b_ratio"]
    assert sw["updates_to_unstable_up"] == 2 and sw["time_to_unstable_up_s"] == pytest.approx(0.4)
    assert rmap["phases"]["stance"]["guards"]["unstable_from_b_ratio"] == pytest.approx(2.0, abs=0.02)
    small = dict(j_ratios=(0.5, 1, 2), b_ratios=(0.5, 1, 2))
    narrow = robustness_map(guards={"factor_min": 0.5, "factor_max": 1.3}, **small)
    assert all(narrow["phases"][ph]["guards"]["all_stable"] for ph in ("stance", "swing"))
    own = robustness_map(ControllerConfig(adapt_max_factor=1.3, adapt_min_factor=0.5, adapt_interval=100,
                                          adapt_b_margin=0.8), **small)
    assert own["guards"] == {**narrow["guards"], "update_rows": 100, "b_margin": 0.8}
    assert own["phases"]["swing"]["guards"]["all_stable"] and 0.8 in own["phases"]["swing"]["guards"]["ratios"]
    frozen = robustness_map(guards={"rate_up": 1.0}, **small)["phases"]["swing"]["guards"]
    assert frozen["unstable_from_b_ratio"] is not None and frozen["updates_to_unstable_up"] is None
    assert "reached from x1 never (no rate)" in format_robustness(robustness_map(guards={"rate_up": 1.0}, **small))
    with pytest.raises(ValueError, match="guards factor_min: parameter 'adapt_min_factor' = 2.0 refused: above "
                                         "the maximum 1.0"):
        robustness_map(guards={"factor_min": 2.0})
    with pytest.raises(ValueError, match="guards update_rows: parameter 'adapt_interval' = 0 refused"):
        robustness_map(guards={"update_rows": 0})
    with pytest.raises(ValueError, match=r"guards has no entry \['factor'\]"):
        robustness_map(guards={"factor": 2.0})


def test_the_loops_are_the_controllers_own_with_its_loop_delay():
    """loop_analysis, closed_loop_poles and the robustness map close the loop the controller runs:
    with loop_delay = 1 the DOB's torque path is delayed (feedback_filters), and the loops differ
    from those of loop_delay = 0 (on the walkon plant, whose linear part has one sample of delay,
    the swing loop's largest pole is 0.875 against 0.8934 and its vector margin 0.47 against
    0.32); around the plant with the Jacobi master's extra sample, the design for it has the swing
    vector margin of tests/test_loop_delay.py's own loop, 0.24. `gacpp analyze --set
    controller.loop_delay=1` prints that design's loops and map."""
    plain, delayed = ControllerConfig(), ControllerConfig(loop_delay=1)
    a, b = loop_analysis(plain), loop_analysis(delayed)
    assert b["loop_delay"] == 1 and "designed for 1 sample(s) of loop delay" in format_loop_analysis(b)
    for phase in ("stance", "swing"):
        assert a["variants"]["gacpp-dc"][phase]["max_modulus"] != pytest.approx(
            b["variants"]["gacpp-dc"][phase]["max_modulus"], rel=1e-6)
        G = two_inertia_plant(WALKON, phase, TS)
        f_theta, f_u = feedback_filters(delayed, phase)
        K = (_ctf((pd_filter(delayed.Kp, delayed.Kd, TS), (1.0,)), TS) + _ctf(f_theta, TS)) / (1 - _ctf(f_u, TS))
        ref = float(np.max(np.abs(control.feedback(_ctf(G, TS), K).poles())))
        assert b["variants"]["gacpp-dc"][phase]["max_modulus"] == pytest.approx(ref, rel=1e-9)
        assert np.max(np.abs(closed_loop_poles(delayed, phase, G))) == pytest.approx(ref, rel=1e-9)
    jacobi = loop_analysis(delayed, plant_model("walkon", delay_samples=2))["variants"]["gacpp-dc"]["swing"]
    assert 0.2 < jacobi["vector_margin"] < 0.3 and jacobi["max_modulus"] < 0.95
    rob = robustness_map(delayed, j_ratios=(0.5, 1.0, 2.0), b_ratios=(0.5, 1.0, 2.0), guard_points=3)
    for phase in ("stance", "swing"):
        assert _at(rob, phase, 1.0, 1.0) == pytest.approx(b["variants"]["gacpp-dc"][phase]["max_modulus"], rel=1e-9)
    r = subprocess.run([sys.executable, "-m", "gacpp.cli", "analyze", "--json", "--set", "controller.loop_delay=1"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["loop"]["loop_delay"] == 1 and out["loop_delay"] == 1
    for phase in ("stance", "swing"):
        assert out["loop"]["variants"]["gacpp-dc"][phase]["max_modulus"] == pytest.approx(
            b["variants"]["gacpp-dc"][phase]["max_modulus"], rel=1e-12)
        assert out["robustness"]["phases"][phase]["max_modulus"][8][8] == pytest.approx(
            b["variants"]["gacpp-dc"][phase]["max_modulus"], rel=1e-9)


def test_scaling_the_plant_instead_is_not_the_same_loop():
    """The reverse (the plant's J, B divided by the ratio, the nominal at Table 2) is a different
    loop: the PD gains and the transmission are absolute. Measured at swing B ratio 2: 1.044
    against 1.017; the cells whose load J would fall below the motor side's (J ratio 4 in swing)
    have no plant."""
    rev = robustness_map(vary="plant", j_ratios=(0.5, 1.0, 4.0), b_ratios=(1.0, 2.0))
    assert _at(rev, "swing", 1.0, 2.0) == pytest.approx(1.044, abs=1e-3)
    assert _at(rev, "swing", 1.0, 1.0) == pytest.approx(
        loop_analysis(ControllerConfig())["variants"]["gacpp-dc"]["swing"]["max_modulus"], rel=1e-6)
    assert _at(rev, "swing", 4.0, 1.0) is None and rev["phases"]["swing"]["stable"][2][0] is None
    assert _at(rev, "stance", 4.0, 1.0) is not None


def test_analyze_prints_the_robustness_section_and_writes_the_figure(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gacpp.cli", "analyze", "--figure", str(tmp_path / "map.png")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "Robustness to the nominal model" in r.stdout and "Adaptive guards" in r.stdout
    assert "unstable from B ratio" in r.stdout and f"wrote robustness map: {tmp_path / 'map.png'}" in r.stdout
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    j = subprocess.run([sys.executable, "-m", "gacpp.cli", "analyze", "--json", "--guard", "factor_max=3"],
                       capture_output=True, text=True)
    assert j.returncode == 0, j.stderr
    rob = json.loads(j.stdout)["robustness"]
    assert rob["vary"] == "nominal" and rob["ratio"] == "nominal / true" and rob["guards"]["factor_max"] == 3.0
    assert rob["j_ratios"] == rob["b_ratios"] and len(rob["b_ratios"]) == 17 and rob["time_s"] > 0
    for ph in ("stance", "swing"):
        p = rob["phases"][ph]
        assert np.array(p["max_modulus"], dtype=float).shape == (17, 17)
        assert len(p["unstable_from_b_ratio"]) == 17 and set(p["guards"]) >= {"all_stable", "worst", "stable_b_range"}
        assert p["guards"]["ratios"][-1] == pytest.approx(3.0)
    bad = subprocess.run([sys.executable, "-m", "gacpp.cli", "analyze", "--guard", "factor_min=2"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "factor_min" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    nodir = subprocess.run([sys.executable, "-m", "gacpp.cli", "analyze", "--figure", str(tmp_path / "no" / "x.png")],
                           capture_output=True, text=True)
    assert nodir.returncode == 2 and "--figure" in nodir.stderr
