"""Adaptive GACPP (gacpp.core.adapt) and the nominal models in use (GacppController.set_nominal)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gacpp.core.adapt import quality
from gacpp.core.controller import ControllerConfig, GacppController
from gacpp.core.identify import PhaseRLS
from gacpp.core.models import PhaseModel, discretize
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.plants import TABLE2, GaitPattern, KneePlant, scenario

TS = 1e-3


def wearer_sets(factor: float = 0.5) -> list[str]:
    """``--set`` strings for the walkon plant with every J and B of Table 2 times ``factor``."""
    out = []
    for ph in ("stance", "swing"):
        for q in ("J", "B"):
            mean, hi, lo = TABLE2[ph][q]
            out += [f"plant.{q}_{ph}={mean * factor!r}", f"plant.{q}_{ph}_max={hi * factor!r}",
                    f"plant.{q}_{ph}_min={lo * factor!r}"]
    return out


def walk(ctl, plant, n, *, events=None):
    """n steps of ``ctl`` on ``plant`` with the default gait; ``events``: {k: f(ctl)} before step k."""
    pattern = GaitPattern()
    taus = []
    for k in range(n):
        if events and k in events:
            events[k](ctl)
        ref, stance = pattern.reference(k * TS)
        tau = ctl.step(ref, plant.theta, stance, pattern.reference((k + 2) * TS)[0])
        taus.append(tau)
        plant.step(tau, stance, TS)
    return np.array(taus)


def test_quality_in_plain_floats_equals_the_estimators_numpy_figures():
    """On data of the exact ZOH model (J = 0.004, B = 3, a random torque, a little noise on the
    angle): adapt.quality's estimate is PhaseRLS.estimate, its standard errors those of
    PhaseRLS.standard_errors (numpy) to 1e-9, its excitation in (0, 1]."""
    rng = np.random.default_rng(4)
    m = discretize(PhaseModel(0.004, 3.0), TS)
    rls = PhaseRLS(TS, lam=0.9995, initial=(0.005, 4.9))
    theta, v, t_prev = 0.1, 0.0, 0.0
    for k in range(3000):
        tau = 5.0 * math.sin(0.01 * k) + float(rng.normal(0.0, 2.0))
        rls.update(theta + 1e-7 * float(rng.normal()), tau)
        v, t_prev = m.p * v + (m.b1 * tau + m.b0 * t_prev) / TS, tau
        theta += TS * v
    exc, J, B, se_J, se_B = quality(rls)
    ref_se = rls.standard_errors()
    assert (J, B) == pytest.approx(rls.estimate, rel=1e-12)
    assert se_J == pytest.approx(ref_se[0], rel=1e-9) and se_B == pytest.approx(ref_se[1], rel=1e-9)
    assert B == pytest.approx(3.0, rel=0.02) and J == pytest.approx(0.004, rel=0.05) and 0.0 < exc <= 1.0
    fresh = PhaseRLS(TS)
    assert quality(fresh)[0] == 0.0 and all(math.isnan(v) for v in quality(fresh)[3:])


def test_set_nominal_at_the_start_is_the_configured_model():
    plant = scenario("walkon", seed=2)
    a = walk(GacppController(J_swing=0.004, B_swing=3.1, J_stance=0.03, B_stance=60.0), KneePlant(plant), 3000)
    c = GacppController()
    c.set_nominal("swing", 0.004, 3.1)
    c.set_nominal("stance", 0.03, 60.0)
    assert c.nominal == {"stance": (0.03, 60.0), "swing": (0.004, 3.1)}
    assert np.array_equal(walk(c, KneePlant(plant), 3000), a)


def test_a_model_change_mid_phase_is_bumpless():
    """The swing model 20 % heavier mid-swing: the torque moves by 0.026 N m at the change and at
    most 0.04 N m in the next 50 samples (measured), within its usual sample-to-sample change;
    re-initialising the filters' memory instead would jump by 93 N m."""
    base = walk(GacppController(), KneePlant(scenario("ideal")), 2000)
    k0 = 1500
    events = {k0: lambda c: c.set_nominal("swing", 0.0049783 * 1.2, 4.91 * 1.2)}
    swapped = walk(GacppController(), KneePlant(scenario("ideal")), 2000, events=events)
    assert np.array_equal(swapped[:k0], base[:k0])
    d = np.abs(swapped - base)
    usual = np.abs(np.diff(base[k0 - 50:k0 + 50])).max()
    print(f"|dtau| at the change {d[k0]:.4f} N m, max over 50 samples {d[k0:k0 + 50].max():.4f} N m; "
          f"usual step {usual:.4f} N m")
    assert 0.0 < d[k0] < 0.05 and d[k0:k0 + 50].max() < 0.05 and abs(swapped[k0] - swapped[k0 - 1]) < 2 * usual


def test_set_nominal_refuses_with_the_tables_and_the_designs_texts():
    c = GacppController()
    before = c.get_state()
    with pytest.raises(ValueError, match=r"parameter 'J_swing' = -1.0 refused: must be > 0"):
        c.set_nominal("swing", -1.0, 4.9)
    with pytest.raises(ValueError, match=r"parameter 'B_stance' = 200000.0 refused: above the maximum 100000.0"):
        c.set_nominal("stance", 0.03, 2e5)
    with pytest.raises(ValueError, match=r"the swing model \(J=0.004, B=5e-324\) has no ZOH model"):
        c.set_nominal("swing", 0.004, 5e-324)
    with pytest.raises(ValueError, match="phase must be one of"):
        c.set_nominal("mean", 0.004, 4.0)
    assert c.get_state() == before


@pytest.mark.parametrize("mode", ["pd", "dob"])
def test_the_adaptation_applies_to_the_phase_switched_modes_only(mode):
    c = GacppController(mode=mode, adapt=True)
    assert c.adaptation is None
    walk(c, KneePlant(scenario("walkon", seed=1)), 2000)
    assert c.nominal == {"stance": (0.036548, 76.587), "swing": (0.0049783, 4.91)}
    c.set_nominal("swing", 0.004, 4.0)  # the dob mode's mean model follows
    assert c.J_swing_hat == 0.004


def test_state_reset_and_configuration_with_the_adaptation():
    """A JSON state taken mid-run restores bit for bit, into a controller whose tunable models
    differ too; reset() is a fresh controller; another fixed parameter is refused."""
    plant = scenario("walkon", seed=3, **{k: v * 0.5 for k, v in (("B_swing", 4.91), ("B_swing_min", 4.4496),
                                                                    ("B_swing_max", 5.7227))})
    cfg = ControllerConfig(adapt=True)
    a, p = GacppController(cfg), KneePlant(plant)
    walk(a, p, 3000)
    assert a.adaptation.updates["swing"] > 0 and a.B_swing_hat < 4.0
    state = json.loads(json.dumps(a.get_state()))
    ps = p.get_state()
    rest = walk(a, p, 2000)
    b = GacppController(cfg, B_swing=9.0)
    b.set_state(state)
    p.set_state(ps)
    assert np.array_equal(walk(b, p, 2000), rest)
    with pytest.raises(ValueError, match="different configuration"):
        GacppController(cfg, adapt_interval=100).set_state(state)
    a.reset()
    fresh = GacppController(cfg)
    assert a.get_state() == fresh.get_state()
    assert np.array_equal(walk(a, KneePlant(plant), 1500), walk(fresh, KneePlant(plant), 1500))


def test_the_estimate_needs_the_torque_aligned():
    """The ideal plant with one sample of torque delay, the dither on: aligned (adapt_delay = 1)
    the swing estimate is the plant's J and B within 1 %; misaligned (0), J comes out twice too
    large or more (measured 0.0107 for 0.0050 kg m^2) while B stays within 2 %."""
    plant = scenario("ideal", delay=True, delay_s=1e-3)
    out = {}
    for delay in (1, 0):
        c = GacppController(adapt=True, adapt_delay=delay, dither_amplitude=5.0, adapt_interval=10 ** 6)
        walk(c, KneePlant(plant), 6000)
        out[delay] = c.adaptation.rls["swing"].estimate
    print(f"swing (J, B) estimate: aligned {out[1]}, misaligned {out[0]} (plant {plant.J_swing}, {plant.B_swing})")
    assert out[1] == pytest.approx((plant.J_swing, plant.B_swing), rel=0.01)
    assert out[0][0] > 2.0 * plant.J_swing and out[0][1] == pytest.approx(plant.B_swing, rel=0.02)


def test_absurd_inputs_restart_the_estimator():
    c = GacppController(adapt=True)
    p = KneePlant(scenario("ideal"))
    pattern = GaitPattern()
    for k in range(1500):
        ref, stance = pattern.reference(k * TS)
        theta = 1e150 if 500 <= k < 505 else p.theta
        tau = c.step(ref, theta, stance)
        p.step(tau, stance, TS)
    assert c.adaptation.restarts["stance"] >= 1
    json.dumps(c.get_state(), allow_nan=False)


def _rms(sets, adapt, seed):
    s = make_setup("gacpp", "walkon", 10.0, sets + [f"plant.seed={seed}", f"controller.adapt={adapt}"])
    return simulate_inprocess(s).summary


@pytest.mark.slow
def test_a_half_wearer_needs_the_adaptation():
    """Every J and B of the walkon plant at half of Table 2: the fixed controller is unstable, the
    adaptive one tracks within 0.2 deg RMS (seeds 1-3; measured 0.107, 0.129, 0.121 deg)."""
    for seed in (1, 2, 3):
        fixed, adaptive = _rms(wearer_sets(), "false", seed), _rms(wearer_sets(), "true", seed)
        print(f"seed {seed}: fixed {fixed['rms_error_deg']:.4f} (stable {fixed['stable']}), "
              f"adaptive {adaptive['rms_error_deg']:.4f}")
        assert not fixed["stable"] and adaptive["stable"] and adaptive["rms_error_deg"] <= 0.2


@pytest.mark.slow
def test_the_adaptation_is_harmless_on_the_nominal_wearer():
    """Seeds 1-3 of the walkon plant (Table 2 variation): adaptive RMS within 1.1 x the fixed
    controller's (measured 0.91, 0.83, 0.92 x)."""
    for seed in (1, 2, 3):
        fixed, adaptive = _rms([], "false", seed), _rms([], "true", seed)
        print(f"seed {seed}: fixed {fixed['rms_error_deg']:.4f}, adaptive {adaptive['rms_error_deg']:.4f}")
        assert adaptive["stable"] and adaptive["rms_error_deg"] <= 1.1 * fixed["rms_error_deg"]


def test_the_inprocess_engine_runs_a_given_controller_and_records_the_models():
    setup = make_setup("gacpp", "walkon", 3.0, wearer_sets() + ["plant.seed=1"])
    ctl = GacppController(adapt=True)
    ctl.set_nominal("stance", 0.02, 40.0)
    r = simulate_inprocess(setup, controller=ctl)
    d = r.data
    assert r.config["controller"]["adapt"] is True and r.summary["controller_given"]
    assert d["J_stance_hat"][0] == 0.02 and d["B_stance_hat"][0] == 40.0
    assert d["B_swing_hat"][0] == 4.91 and d["B_swing_hat"][-1] < 3.5 and r.summary["adaptation"]["swing"]["updates"]
    assert r.units["B_swing_hat"] == "N.m.s/rad"
    with pytest.raises(ValueError, match="Ts"):
        simulate_inprocess(setup, controller=GacppController(Ts=5e-4, q_cutoff_hz=45.0))
