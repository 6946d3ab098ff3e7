"""Tests of the hybrid knee plant's configuration: errors, scenarios, and every parameter's
bounds (plants.config, plants.scenarios, the plant FMU's declared bounds)."""

from __future__ import annotations

import dataclasses
import math
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from plant_support import TS
from support import within

from gacpp.core import models, paper
from gacpp.fmu_src.gacpp_plant_fmu import ExoKneePlantSlave
from gacpp.plants import BOUNDS, SCENARIOS, TABLE2, GaitPattern, KneePlant, KneePlantConfig, scenario
from gacpp.plants.integrators import phi_functions


# ---------------------------------------------------------------------------- errors
@pytest.mark.parametrize("override,pattern", [
    ({"J_stance": -1.0}, r"J_stance = -1\.0: expected a value >= 0\.0001 kg m\^2, the minimum"),
    ({"J_swing": float("nan")}, r"J_swing = nan: expected a finite number"),
    ({"B_swing": -0.1}, r"B_swing = -0\.1: expected a value >= 0"),
    ({"compliance": True, "motor_inertia": 0.005},
     r"motor_inertia = 0\.005: expected a value below .*J_swing = 0\.0049783"),
    ({"compliance": True, "variation": True, "motor_inertia": 0.004},
     r"motor_inertia = 0\.004: expected .*J_swing_min = 0\.0036194"),
    ({"encoder_counts": 0}, r"encoder_counts = 0: expected a value >= 4 counts/rev"),
    ({"encoder_counts": 12.5}, r"encoder_counts = 12\.5: expected an integer"),
    ({"delay_s": -1e-3}, r"delay_s = -0\.001: expected a value >= 0"),
    ({"J_stance_min": 0.05}, r"J_stance_max = 0\.037462: expected a value >= J_stance_min"),
    ({"actuator": 1}, r"actuator = 1: expected a bool"),
    ({"tau_max": float("inf")}, r"tau_max = inf: expected a finite number"),
    ({"seed": -1}, r"seed = -1: expected a value >= 0"),
])
def test_validate_messages(override, pattern):
    cfg = KneePlantConfig(**override)
    with pytest.raises(ValueError, match=pattern):
        cfg.validate()
    with pytest.raises(ValueError, match=pattern):
        KneePlant(cfg)


def test_step_rejects_bad_arguments_without_touching_state():
    p = KneePlant()
    p.step(1.0, True, TS)
    before = p.get_state()
    with pytest.raises(ValueError, match=r"tau = nan: expected a finite torque"):
        p.step(float("nan"), True, TS)
    with pytest.raises(ValueError, match=r"tau = inf"):
        p.step(float("inf"), True, TS)
    with pytest.raises(ValueError, match=r"h = 0\.0: expected a finite step > 0"):
        p.step(1.0, True, 0.0)
    with pytest.raises(ValueError, match=r"h = -0\.001"):
        p.step(1.0, True, -1e-3)
    with pytest.raises(ValueError, match=r"h = nan"):
        p.step(1.0, True, float("nan"))
    assert p.get_state() == before


# ---------------------------------------------------------------------------- scenarios
def test_scenarios():
    assert SCENARIOS == ("ideal", "walkon", "backlash")
    ideal = scenario("ideal")
    assert ideal == KneePlantConfig()
    w = scenario("walkon")
    for switch in ("actuator", "compliance", "quantization", "delay", "variation",
                   "disturbance"):
        assert getattr(w, switch) is True
        assert getattr(ideal, switch) is False
    assert w.backlash is False and w.friction is False          # walkon is unchanged by them
    b = scenario("backlash")
    assert b.backlash is True and b.friction is False and b.backlash_arcmin == 3.0
    assert dataclasses.replace(b, backlash=False, transmission_damping=w.transmission_damping) == w
    assert b.transmission_stiffness == 2.0e4 and b.encoder_counts == 16384
    assert scenario("walkon", delay=False, seed=4).delay is False
    with pytest.raises(ValueError, match=r"'moon'.*'ideal', 'walkon', 'backlash'"):
        scenario("moon")
    with pytest.raises(ValueError, match=r"unknown override.*'dealy'"):
        scenario("walkon", dealy=True)
    with pytest.raises(ValueError, match=r"delay_s = -1"):
        scenario("walkon", delay_s=-1)


def test_default_initial_angle_is_gait_initial_reference():
    assert KneePlantConfig().theta0 == GaitPattern().initial_angle
    assert KneePlant().theta == GaitPattern().initial_angle


def test_config_is_copied():
    cfg = KneePlantConfig()
    p = KneePlant(cfg)
    cfg.J_stance = 1.0
    assert p.config.J_stance == TABLE2["stance"]["J"][0]


def test_table2_has_one_home():
    """The plant's Table 2 is the paper module's (one copy, so the plant and the controller's
    nominal models cannot drift apart), and the plant's defaults are its mean values."""
    assert TABLE2 is paper.TABLE2 and models.TABLE2 is paper.TABLE2
    cfg = KneePlantConfig()
    for phase in ("stance", "swing"):
        assert (getattr(cfg, f"J_{phase}"), getattr(cfg, f"B_{phase}")) == (
            paper.TABLE2[phase]["J"][0], paper.TABLE2[phase]["B"][0])


# ---------------------------------------------------------------------------- bounds


HANGS = [  # each made ExoKneePlant's doStep never return (the loop of _balance with c = r = inf,
           # a division by a subnormal inertia, 2^31 crutch impacts per stance)
    ("m_stance", 1e308), ("l_stance", 1e308), ("g", 1e308), ("transmission_stiffness", 1e308),
    ("transmission_damping", 1e308), ("motor_inertia", 5e-324), ("motor_inertia", 1e-310),
    ("crutch_count_max", 2 ** 31 - 1),
]


@pytest.mark.parametrize("name, value", HANGS)
def test_values_that_hung_a_step_are_refused_naming_the_bound(name, value):
    with within(5):
        with pytest.raises(ValueError, match=rf"{name} = .*: expected a value [<>]= .*the (maximum|minimum)"):
            scenario("walkon", **{name: value})


@pytest.mark.parametrize("name", sorted(BOUNDS))
def test_every_parameter_at_its_bounds_steps_in_bounded_time(name):
    """Each numeric parameter at its minimum and at its maximum (the others at walkon values,
    backlash and friction on): construction and 20 steps end within 5 s, or the configuration
    is refused with a message (a combination such as motor_inertia above J)."""
    lo, hi, _ = BOUNDS[name]
    for value in (lo, hi):
        with within(5):
            try:
                cfg = scenario("backlash", friction=True, **{name: value})
            except ValueError as exc:
                assert "expected" in str(exc)
                continue
            p = KneePlant(cfg)
            for k in range(20):
                p.step(115.0 if k % 2 else -115.0, k < 10, TS)


def test_plant_fmu_declares_and_enforces_the_bounds():
    s = ExoKneePlantSlave(instance_name="p")
    s.mirror_to_python_logging = False
    svs = {sv.get("name"): sv for sv in s.to_xml().find("ModelVariables")}
    for name, (lo, hi, _) in BOUNDS.items():
        if name == "t0":
            continue                         # the FMU's start time, not a parameter
        el = svs[name][0]
        assert float(el.get("min")) == lo and float(el.get("max")) == hi, name
    assert svs["scenario"][0].get("max") == str(len(SCENARIOS) - 1)
    assert "2 = backlash" in svs["scenario"].get("description")
    for switch in ("backlash", "friction"):
        assert switch in svs
    vr = s.value_reference("g")
    with within(5):
        s.set_real([vr], [1e308])
    msg = [m.msg for m in s.log_queue if m.status >= 2][-1]
    assert "'g' = 1e+308 refused: above the maximum 30.0" in msg, msg
    assert ET.tostring(s.to_xml())  # still describable


def test_matrix_exponential_refuses_an_infinite_model_instead_of_looping():
    """The balancing loop ran forever on infinite row sums (c = r = inf)."""
    L = np.array([[0.0, 1.0], [-math.inf, -1.0]])
    with within(5), pytest.raises(ValueError, match="not finite"):
        phi_functions(L, TS)
    big = np.array([[0.0, 1.0], [-1e308, -1e308]])
    with within(5):  # finite but absurd: about a thousand squarings, then overflow, no loop
        phi_functions(big, TS)


def test_plant_fmu_takes_the_scenarios_values_for_parameters_it_was_not_given():
    """The backlash scenario's contact damping (0.05) must not be overwritten by the FMU's start
    value (walkon's 0.5); a value the host sets wins."""
    def plant_of(**sets):
        s = ExoKneePlantSlave(instance_name="p")
        s.mirror_to_python_logging = False
        for name, value in sets.items():
            setter = s.set_integer if isinstance(value, int) else s.set_real
            setter([s.value_reference(name)], [value])
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert not [m.msg for m in s.log_queue if m.status >= 2]
        return s.plant.config

    assert plant_of(scenario=2) == scenario("backlash")
    assert plant_of(scenario=2, transmission_damping=0.5).transmission_damping == 0.5
    assert plant_of(scenario=1) == scenario("walkon")
