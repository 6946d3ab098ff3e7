"""GacppControllerC's guards against states and parameters the design cannot run: each refused
as the Python controller refuses it, with the same reason."""

from __future__ import annotations

import math
import struct

import pytest
from c_controller_support import HATS, OUTPUTS, H
from test_c_controller_fmi import _deserialize, _resealed
from test_controller_guards import HEAVY, heavy_knee

from gacpp.core.controller import GacppController
from gacpp.core.design import MESSAGES
from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]


def _tail(payload: bytes) -> tuple[int, int, int, int]:
    """The memory's last four ints: the adaptation's phase and open flag, the dither's register,
    uses_preview (the memory ends the payload; its last 16 bytes are these)."""
    return struct.unpack_from("iiIi", payload, len(payload) - 16)


def _step(s, k, stance=True):
    for name, value in (("theta_ref", 0.1), ("theta", 0.1)):
        assert s.set(name, value) == 0
    assert s.set("stance", stance) == 0
    return s.do_step(k * H)


@pytest.mark.parametrize("walked", [False, True])
def test_an_open_segment_at_phase_minus_one_is_refused_at_deserialisation(make_slave, walked):
    """A crafted state (checksum recomputed) with the adaptation's phase -1 (no segment fed) and
    its open flag set would index the estimators at -1 at the next step: refused with the reason."""
    a = make_slave(name="a")
    assert a.init(adapt=True) == [0] * 4
    for k in range(20 if walked else 0):
        assert _step(a, k) == 0
    blob = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    payload = bytearray(blob[64:])
    assert _tail(payload) == ((0, 1, 1, 0) if walked else (-1, 0, 1, 0))
    struct.pack_into("ii", payload, len(payload) - 16, -1, 1)
    c = make_slave(name="c")
    assert c.init(adapt=True) == [0] * 4
    assert _deserialize(c, _resealed(blob, bytes(payload)))[0] == 3
    assert "the adaptation's segment is out of range" in c.errors()[-1], c.errors()
    assert c.dll.fmi2Reset(c.c) == 0
    assert _deserialize(c, _resealed(blob, blob[64:]))[0] == 0  # the state itself is restorable


def _drive(s, n, theta, stance=lambda k: True):
    """n steps with theta_ref = theta = theta(k); the outputs and nominal models of each."""
    rows = []
    for k in range(n):
        for name, value in (("theta_ref", theta(k)), ("theta", theta(k))):
            assert s.set(name, value) == 0
        assert s.set("stance", stance(k)) == 0
        assert s.do_step(k * H) == 0, s.errors()
        rows.append(tuple(s.get(*OUTPUTS, *HATS)[1]))
    return rows


def test_tiny_regressors_give_no_excitation_in_both_engines(make_slave):
    """Angles of 1e-160 rad: a product of two positive sums of squares underflows; both FMUs run
    on (no update: no excitation) with equal outputs."""
    rows = []
    for model in ("GacppControllerC", "GacppController"):
        s = make_slave(model, model)
        assert s.init(adapt=True) == [0] * 4
        rows.append(_drive(s, 1000, lambda k: 1e-160 * (1 + k)))
    assert rows[0] == rows[1]


def test_adapted_models_stay_within_the_parameter_table_in_both_engines(make_slave):
    """The heavy wearer of tests/test_controller_guards.py: the C controller's torques and models
    in use equal the Python controller's at every step, and stop at the table's maxima."""
    s = make_slave()
    assert s.init(**HEAVY) == [0] * (len(HEAVY) + 3)
    ctl, knee = GacppController(**HEAVY), heavy_knee()
    theta = omega = 0.0
    c_rows, p_rows = [], []
    for k in range(20000):
        ref = 0.3 * math.sin(2 * math.pi * k * H)
        for name, value in (("theta_ref", ref), ("theta", theta)):
            assert s.set(name, value) == 0
        assert s.set("stance", True) == 0
        assert s.do_step(k * H) == 0, s.errors()
        c_rows.append(tuple(s.get("tau", *HATS)[1]))
        p_rows.append((ctl.step(ref, theta, True), ctl.J_stance_hat, ctl.B_stance_hat, ctl.J_swing_hat,
                       ctl.B_swing_hat))
        theta, omega = knee(theta, omega, c_rows[-1][0])
    assert c_rows == p_rows
    assert max(r[1] for r in c_rows) == 100.0 and max(r[2] for r in c_rows) == 1e5


def test_a_model_that_needs_longer_filters_is_refused_by_both_fmus_alike(make_slave):
    """The dob mode on a swing model whose b0 is exactly 0, then the host sets a model whose b0 is
    not: both FMUs refuse the step with the design's text (the C one kept the initial lengths)."""
    reasons = []
    for model in ("GacppControllerC", "GacppController"):
        s = make_slave(model, model)
        assert s.init(mode="dob", nominal="swing", J_swing=100.0, B_swing=1.5878e-11) == [0] * 7
        assert _step(s, 0) == 0
        assert s.set("J_swing", 0.0085) == 0 and s.set("B_swing", 3.0) == 0
        assert _step(s, 1) != 0
        reasons.append(next(e for e in s.errors() if "needs a f_theta filter" in e))
    text = MESSAGES["model_fit"] % ("swing", "0.0085", "3.0", "f_theta", 5, 5, 5, 4)
    assert all(text in r for r in reasons), reasons


def test_an_infinite_pd_gain_is_refused_at_initialisation_like_the_python_fmu(make_slave):
    """mode pd, Ts = 1e-310 s, Kd = 1e4: both FMUs refuse fmi2ExitInitializationMode with the
    same text (tests/test_c_controller_fmi.py's comparison of refusals)."""
    c, p = make_slave("GacppControllerC", "c"), make_slave("GacppController", "p")
    for s in (c, p):
        assert s.init(mode="pd", Ts=1e-310, Kd=1e4)[-1] == 3, s.logs
    assert c.errors()[-1] == p.errors()[-1] and "gives the PD a gain Kd/Ts that is not finite" in c.errors()[-1]
