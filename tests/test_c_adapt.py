"""The adaptation and the tunable nominal models in the C controller (GacppControllerC): equal,
bit for bit, to the Python controller and to GacppController.fmu."""

from __future__ import annotations

import math

import numpy as np
import pytest
from c_controller_support import HATS, OUTPUTS, H, lockstep
from test_c_controller_fmi import _deserialize, _resealed

from gacpp.fmu import native
from gacpp.plants import TABLE2, GaitPattern, KneePlant, scenario

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]


def wearer(factor: float = 0.5, **overrides):
    """The walkon plant with every J and B of Table 2 (means and ranges) times ``factor``."""
    values = {}
    for ph in ("stance", "swing"):
        for q in ("J", "B"):
            mean, hi, lo = TABLE2[ph][q]
            values.update({f"{q}_{ph}": mean * factor, f"{q}_{ph}_max": hi * factor, f"{q}_{ph}_min": lo * factor})
    return scenario("walkon", **{**values, **overrides})


CASES = {
    "half wearer": (dict(adapt=True), wearer(seed=1)),
    "half wearer, parallel, paper form": (dict(adapt=True, switching="parallel", allowance="paper", ff_preview=False),
                                          wearer(seed=2)),
    "nominal wearer, dither, no J": (dict(adapt=True, dither_amplitude=3.0, adapt_J=False), scenario("walkon", seed=3)),
    "Jacobi-like delay, loop_delay 1": (dict(adapt=True, loop_delay=1, adapt_delay=2, mode="hybrid"),
                                        wearer(0.6, delay_s=0.002, seed=4)),
    "fast checks, tight rates": (dict(adapt=True, adapt_interval=20, adapt_min_rows=10, adapt_rate_up=1.01,
                                      adapt_rate_down=1.01, adapt_forgetting=0.99), wearer(seed=5)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_adaptive_loop_equals_the_python_controller(make_slave, case):
    """10 s of walking with the adaptation on: every output of the C controller, the nominal
    models in use included, equals the Python controller's, bit for bit; the models moved."""
    params, plant = CASES[case]
    c, p, ctl = lockstep(make_slave(), params, 10_000, plant)
    diff = np.abs(c - p).max(axis=0)
    assert np.array_equal(c, p), dict(zip(("theta",) + OUTPUTS + HATS, diff))
    hats = c[:, -4:]
    assert np.all(np.isfinite(c)) and np.ptp(hats[:, 1]) > 0 and np.ptp(hats[:, 3]) > 0
    a = ctl.adaptation
    assert a.updates["swing"] > 5 and a.updates["stance"] > 0 and sum(a.refused.values()) == 0


def test_nominal_models_set_between_steps(make_slave):
    """J and B are tunable: set between steps, they are used from the next step on, in the C FMU,
    the Python FMU and GacppController.set_nominal alike (with the adaptation on)."""
    sets = {3000: {"B_swing": 2.5}, 3500: {"J_swing": 0.004, "B_stance": 60.0}, 7200: {"J_stance": 0.03}}
    plant = scenario("walkon", seed=1)
    c, p, ctl = lockstep(make_slave("GacppControllerC", "c"), dict(adapt=True), 8000, plant, sets=sets)
    py, _, _ = lockstep(make_slave("GacppController", "p"), dict(adapt=True), 8000, plant, sets=sets)
    assert np.array_equal(c, p) and np.array_equal(c, py)
    assert c[3000, -1] == 2.5 and c[2999, -1] != 2.5 and c[3500, -2] == 0.004 and c[3500, -3] == 60.0
    assert ctl.adaptation.anchor["swing"] == (0.004, 2.5)


def test_a_set_model_the_design_refuses_fails_the_step_in_both(make_slave):
    """B = 5e-324 is within the bound (0, 1e5] but leaves no ZOH model: the next step fails
    (fmi2Discard) in both FMUs with the same text, tau 0."""
    texts = []
    for model in ("GacppControllerC", "GacppController"):
        s = make_slave(model, model)
        assert s.init() == [0, 0, 0] and s.do_step(0.0) == 0
        assert s.set("B_swing", 5e-324) == 0
        assert s.do_step(H) == 2 and s.get("tau") == (0, [0.0])
        texts.append(s.errors()[0].splitlines()[0])
    assert texts[0] == texts[1] and "ValueError: the swing model (J=0.0049783, B=5e-324)" in texts[0]


def _drive(s, k0, n, theta=lambda k: 0.1 + 0.05 * math.sin(0.01 * k)):
    rows = []
    for k in range(k0, k0 + n):
        for name, value in (("theta_ref", 0.1 + 0.05 * math.sin(0.01 * k)), ("theta", theta(k))):
            assert s.set(name, value) == 0
        assert s.set("stance", (k // 300) % 2 == 0) == 0
        assert s.do_step(k * H) == 0, s.errors()
        rows.append(tuple(s.get(*OUTPUTS, *HATS)[1]))
    return rows


def _walk(s, plant, pattern, k0, n):
    """Steps k0 .. k0 + n - 1 of ``s`` closing the loop on ``plant``; the outputs of each."""
    rows = []
    for k in range(k0, k0 + n):
        t = k * H
        theta_ref, stance = pattern.reference(t)
        for name, value in (("theta_ref", theta_ref), ("theta_ref_preview", pattern.reference(t + 2 * H)[0]),
                            ("theta", plant.theta)):
            assert s.set(name, value) == 0
        assert s.set("stance", stance) == 0
        assert s.do_step(t) == 0, s.errors()
        rows.append(tuple(s.get(*OUTPUTS, *HATS)[1]))
        plant.step(rows[-1][0], stance, H)
    return rows


def test_state_with_the_adaptation_round_trips(make_slave):
    """A serialized state taken mid-run (estimators, anchors, torque history, models in use)
    restores bit for bit into another instance, also after a host set the models."""
    plant, pattern = KneePlant(wearer(seed=1)), GaitPattern()
    a = make_slave(name="a")
    a.init(adapt=True)
    _walk(a, plant, pattern, 0, 2500)
    assert a.set("J_stance", 0.03) == 0
    _walk(a, plant, pattern, 2500, 100)
    blob = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
    saved = plant.get_state()
    first = _walk(a, plant, pattern, 2600, 2500)
    b = make_slave(name="b")
    state = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(state)
    b.fmu.freeFMUstate(state)
    plant.set_state(saved)
    assert _walk(b, plant, pattern, 2600, 2500) == first
    assert len({row[-1] for row in first}) > 1 and first[0][-4] == 0.03  # the swing model kept moving


def test_absurd_angles_restart_the_estimator_and_keep_the_state_finite(make_slave):
    """An angle of 1e150 rad overflows the estimator's sums: it starts again from the model in
    use; every output stays finite and the state serializes (both FMUs)."""
    for model in ("GacppControllerC", "GacppController"):
        s = make_slave(model, model)
        assert s.init(adapt=True) == [0, 0, 0, 0]
        rows = _drive(s, 0, 1000, theta=lambda k: 1e150 if 400 <= k < 405 else 0.1)
        assert np.all(np.isfinite(rows))
        blob = s.fmu.serializeFMUstate(s.fmu.getFMUstate())
        assert len(blob) > 0 and s.errors() == []


def test_the_c_memory_check_refuses_a_negative_model(make_slave):
    """A serialized state whose nominal model is negative (behind a valid checksum) is refused."""
    a = make_slave(name="a")
    a.init(adapt=True)
    _drive(a, 0, 10)
    blob = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    payload = bytearray(blob[64:])
    _, (J_swing, B_swing) = a.get("J_swing_hat", "B_swing_hat")
    pair = np.float64(J_swing).tobytes() + np.float64(B_swing).tobytes()
    found = [i for i in range(len(payload) - 15) if payload[i:i + 16] == pair]
    # the parameters, the outputs, then the memory's models in use, the values seen, the anchors
    assert len(found) == 5
    payload[found[2]:found[2] + 8] = np.float64(-J_swing).tobytes()
    c = make_slave(name="c")
    st, out = _deserialize(c, _resealed(blob, bytes(payload)))
    assert st == 3 and out.value is None and "not positive" in c.errors()[-1], c.errors()
