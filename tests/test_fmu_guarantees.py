"""The behaviour interface.md promises, on the project's own FMUs (through fmpy's FMU2Slave:
tests/support.py, FmuHost)."""

import math

import pytest
from fmpy.fmi1 import FMICallException
from support import FmuHost

pytestmark = pytest.mark.integration

ERROR = 3


def _status(fn, *args):
    try:
        fn(*args)
    except FMICallException as exc:
        return exc.status
    return 0


@pytest.fixture
def ctl(project_fmus):
    s = FmuHost(project_fmus["GacppController"], "controller")
    yield s
    s.close()


@pytest.fixture
def plant(project_fmus):
    s = FmuHost(project_fmus["ExoKneePlant"], "plant")
    yield s
    s.close()


def _start(s, **params):
    s.init(**params)


def test_illegal_calls_return_error(ctl):
    tau = [ctl.vr["tau"]]
    assert _status(ctl.fmu.getReal, tau) == ERROR  # get of an output before initialisation
    ctl.fmu.reset()
    _start(ctl)
    assert _status(ctl.fmu.setReal, tau, [1.0]) == ERROR  # set on an output
    ctl.fmu.reset()
    _start(ctl)
    assert _status(ctl.fmu.doStep, 0.0, 0.0) == ERROR  # h <= 0
    ctl.fmu.reset()
    _start(ctl)
    assert _status(ctl.fmu.doStep, 0.0, 2e-3) == ERROR  # step size other than Ts
    ctl.fmu.reset()
    _start(ctl)
    ctl.fmu.doStep(0.0, 1e-3)
    assert _status(ctl.fmu.doStep, 5e-3, 1e-3) == ERROR  # gap in the communication points
    ctl.fmu.reset()
    _start(ctl)
    ctl.fmu.doStep(0.0, 1e-3)
    ctl.fmu.terminate()
    assert _status(ctl.fmu.doStep, 1e-3, 1e-3) == ERROR  # doStep after terminate


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_input_refused_and_tau_stays_finite(ctl, value):
    _start(ctl)
    ctl.set("theta_ref", 0.1)
    ctl.set("theta", 0.1)
    ctl.fmu.doStep(0.0, 1e-3)
    assert _status(ctl.fmu.setReal, [ctl.vr["theta"]], [value]) == ERROR
    assert math.isfinite(ctl.get("tau"))
    assert _status(ctl.fmu.doStep, 1e-3, 1e-3) == ERROR  # the refused input is not stepped on
    assert ctl.get("tau") == 0.0


@pytest.mark.parametrize(
    "name, value",
    [("Ts", 0.0), ("Ts", -1e-3), ("q_cutoff_hz", 600.0), ("J_stance", -0.01), ("mode", 7), ("Kp", math.nan)],
)
def test_bad_parameters_refused(ctl, name, value):
    ctl.fmu.setupExperiment(startTime=0.0)
    st = _status(ctl.set, name, value)
    if st == 0:  # accepted alone, refused as a combination at initialisation (e.g. above Nyquist)
        ctl.fmu.enterInitializationMode()
        st = _status(ctl.fmu.exitInitializationMode)
    assert st == ERROR


def test_bad_plant_parameters_refused(plant):
    plant.fmu.setupExperiment(startTime=0.0)
    plant.set("motor_inertia", 0.01)  # above the smallest swing inertia of the variation range
    plant.fmu.enterInitializationMode()
    assert _status(plant.fmu.exitInitializationMode) == ERROR


def test_exception_inside_the_controller_gives_error_and_zero_torque(ctl):
    _start(ctl)
    ctl.set("theta_ref", 0.1)
    ctl.set("theta", 0.1)
    ctl.fmu.doStep(0.0, 1e-3)
    ctl.set("theta_ref", 1e308)
    ctl.set("theta", -1e308)
    assert _status(ctl.fmu.doStep, 1e-3, 1e-3) >= 2  # the torque overflows: error, not a crash
    assert ctl.get("tau") == 0.0
    for _ in range(3):  # and again: the host does not crash
        assert _status(ctl.fmu.doStep, 2e-3, 1e-3) >= 2
    ctl.fmu.reset()
    _start(ctl)
    ctl.set("theta_ref", 0.1)
    ctl.set("theta", 0.1)
    ctl.fmu.doStep(0.0, 1e-3)
    assert math.isfinite(ctl.get("tau"))


def _run(s, inputs, n, t0=0.0):
    out = []
    for k in range(n):
        for name, f in inputs.items():
            s.set(name, f(t0 + k * 1e-3))
        s.fmu.doStep(t0 + k * 1e-3, 1e-3)
        out.append(s.get("theta") if "theta" in s.vars and s.vars["theta"].causality == "output" else s.get("tau"))
    return out


PLANT_IN = {"tau": lambda t: 20 * math.sin(7 * t) - 30.0, "stance": lambda t: (t % 0.4) < 0.2}
CTL_IN = {"theta_ref": lambda t: 0.1 + 0.05 * math.sin(5 * t), "theta": lambda t: 0.1 + 0.04 * math.sin(5 * t - 0.1),
          "stance": lambda t: (t % 0.4) < 0.2}


@pytest.mark.parametrize("which", ["plant", "ctl"])
def test_save_restore_and_serialize_continue_bit_for_bit(project_fmus, which):
    path, inputs = ((project_fmus["ExoKneePlant"], PLANT_IN) if which == "plant"
                    else (project_fmus["GacppController"], CTL_IN))
    s = FmuHost(path, which)
    try:
        s.init()
        _run(s, inputs, 300)
        state = s.fmu.getFMUState()
        blob = s.fmu.serializeFMUstate(state)
        first = _run(s, inputs, 400, 0.3)
        s.fmu.setFMUState(state)
        again = _run(s, inputs, 400, 0.3)
        assert again == first
        s.fmu.setFMUState(s.fmu.deSerializeFMUstate(blob))
        assert _run(s, inputs, 400, 0.3) == first
        s.fmu.freeFMUState(state)
    finally:
        s.close()


def test_reset_equals_fresh_and_instances_are_independent(project_fmus):
    a = FmuHost(project_fmus["ExoKneePlant"], "a")
    b = FmuHost(project_fmus["ExoKneePlant"], "b")
    try:
        a.init()
        b.init(seed=9)
        ra = _run(a, PLANT_IN, 500)
        rb = _run(b, PLANT_IN, 500)
        a.fmu.terminate()
        a.fmu.reset()
        a.init()
        assert _run(a, PLANT_IN, 500) == ra  # reset == fresh
        assert ra != rb  # the other instance (another seed) did not disturb it
    finally:
        a.close()
        b.close()


def test_a_state_with_the_preview_connected_continues_in_a_fresh_instance(project_fmus):
    """The preview decision of the first step travels with the state (it did not: the fresh
    instance then found no preview input set and failed its next doStep)."""
    ref = lambda t: 0.1 + 0.05 * math.sin(5 * t)  # noqa: E731
    inputs = {**CTL_IN, "theta_ref": ref, "theta_ref_preview": lambda t: ref(t + 2e-3)}
    a, b = FmuHost(project_fmus["GacppController"], "a"), FmuHost(project_fmus["GacppController"], "b")
    try:
        a.init()
        _run(a, inputs, 50)
        blob = a.fmu.serializeFMUstate(a.fmu.getFMUState())
        first = _run(a, inputs, 100, 0.05)
        b.init()
        b.fmu.setFMUState(b.fmu.deSerializeFMUstate(blob))
        assert _run(b, inputs, 100, 0.05) == first
    finally:
        a.close()
        b.close()
