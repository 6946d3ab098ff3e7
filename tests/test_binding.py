"""Binding a role to an FMU (gacpp.cosim.binding): maps, units, optional inputs, sub-steps.

The model descriptions here are made in code, as fmpy reads them, so each rule is tested on its
own; tests/test_third_party.py runs real FMUs exported in each style.
"""

import math

import pytest
from fmpy.model_description import BaseUnit, CoSimulation, DefaultExperiment, ModelDescription, ModelVariable, Unit

from gacpp.cosim.binding import Conversion, bind_role, candidates, conversion_between, links_of, parse_map
from gacpp.cosim.roles import ROLE_CONTRACT

DEG = math.pi / 180


def _var(name, causality, type_="Real", unit=None, vr=0):
    v = ModelVariable(name=name, causality=causality, type=type_, variability="continuous" if type_ == "Real"
                      else "discrete", valueReference=vr)
    v.unit = unit
    return v


def _md(variables, *, units=(), step=None, variable_step=True, cs=True, me=False, version="2.0"):
    md = ModelDescription(fmiVersion=version, modelName="M")
    md.modelVariables = list(variables)
    md.unitDefinitions = list(units)
    if cs:
        md.coSimulation = CoSimulation(modelIdentifier="M", canHandleVariableCommunicationStepSize=variable_step)
    if me:
        from fmpy.model_description import ModelExchange

        md.modelExchange = ModelExchange(modelIdentifier="M")
    if step is not None:
        md.defaultExperiment = DefaultExperiment(stepSize=str(step))
    return md


def _unit(name, factor=1.0, offset=0.0, **dims):
    return Unit(name=name, baseUnit=BaseUnit(factor=factor, offset=offset, **dims))


def _plant(names=("tau", "stance", "theta", "omega"), var_units=("N.m", None, "rad", "rad/s"), **kw):
    causes = ("input", "input", "output", "output")
    types = ("Real", "Boolean", "Real", "Real")
    vs = [_var(n, c, t, u, i) for i, (n, c, t, u) in enumerate(zip(names, causes, types, var_units))]
    return _md(vs, **kw)


def test_the_contract_plant_binds_with_no_map_and_no_note():
    b = bind_role(_plant(), "plant", step_size=1e-3)
    assert b.ok and b.notes == [] and b.substeps == 1 and b.interface == "cs"
    assert {n: p.variable.name for n, p in b.ports.items()} == {"tau": "tau", "theta": "theta", "omega": "omega",
                                                                  "stance": "stance"}
    assert all(p.conversion is None for p in b.ports.values())


def test_component_names_are_refused_with_candidates_and_bound_with_a_map():
    md = _plant(names=("torque.tau", "phase.stance", "inertia.phi", "inertia.w"))
    b = bind_role(md, "plant", step_size=1e-3)
    text = "; ".join(map(str, b.problems))
    assert "variable 'theta'" in text and "candidates: inertia.phi (output, rad)" in text
    assert "--map plant.theta=inertia.phi" in text
    # the unmapped optional stance is a note naming its candidate, never silent
    assert any("no stance input" in n and "phase.stance" in n for n in b.notes)
    mapping = {"tau": "torque.tau", "stance": "phase.stance", "theta": "inertia.phi", "omega": "inertia.w"}
    b = bind_role(md, "plant", mapping, step_size=1e-3)
    assert b.ok, b.problems
    assert b.variable_of("theta") == "inertia.phi" and b.contract_name_of("inertia.w") == "omega"


def test_a_map_to_a_missing_variable_names_it_and_a_map_to_no_contract_name_is_an_error():
    b = bind_role(_plant(), "plant", {"theta": "inertia.phi"}, step_size=1e-3)
    assert any("mapped to 'inertia.phi': no such variable" in str(p) for p in b.problems)
    with pytest.raises(ValueError, match="'angle' is not a contract variable of the plant role"):
        bind_role(_plant(), "plant", {"angle": "theta"})


def test_units_convert_by_their_definitions_in_both_directions():
    units = [_unit("deg", DEG, rad=1), _unit("deg/s", DEG, rad=1, s=-1), _unit("kN.m", 1000.0, kg=1, m=2, s=-2)]
    b = bind_role(_plant(var_units=("kN.m", None, "deg", "deg/s"), units=units), "plant", step_size=1e-3)
    assert b.ok, b.problems
    theta, tau = b.ports["theta"].conversion, b.ports["tau"].conversion
    assert theta == Conversion("deg", DEG, 0.0) and tau == Conversion("kN.m", 1000.0, 0.0)
    assert theta.to_contract(180.0) == pytest.approx(math.pi, rel=1e-15)
    assert tau.to_fmu(115.0) == pytest.approx(0.115, rel=1e-15)
    assert sum("converted from" in n for n in b.notes) == 3


def test_a_unit_of_another_base_unit_is_refused_naming_both():
    units = [_unit("m", 1.0, m=1)]
    b = bind_role(_plant(var_units=("N.m", None, "m", "rad/s"), units=units), "plant", step_size=1e-3)
    (p,) = b.problems
    assert p.variable == "theta" and "unit m (base m)" in p.found and "to rad (base rad)" in p.found
    assert candidates(_md([], units=units), ROLE_CONTRACT["plant"][1]) == []


def test_an_undefined_unit_is_refused_and_a_missing_unit_is_a_note():
    b = bind_role(_plant(var_units=("N.m", None, "deg", "rad/s")), "plant", step_size=1e-3)
    assert [p.variable for p in b.problems] == ["theta"]
    assert "no entry in the FMU's UnitDefinitions" in b.problems[0].found
    b = bind_role(_plant(var_units=("N.m", None, None, "rad/s")), "plant", step_size=1e-3)
    assert b.ok and any("theta: declares no unit: taken to be in rad" in n for n in b.notes)


def test_an_angle_unit_that_leaves_out_the_radian_is_the_same_base():
    conv, note = conversion_between(_md([], units=[_unit("deg", DEG)]), "deg", "rad")
    assert conv == Conversion("deg", DEG, 0.0) and note is None


def test_the_plant_stance_is_optional():
    md = _md([_var("tau", "input", unit="N.m"), _var("theta", "output", unit="rad", vr=1),
              _var("omega", "output", unit="rad/s", vr=2)])
    b = bind_role(md, "plant", step_size=1e-3)
    assert b.ok and "stance" not in b.ports
    assert any("the plant decides its phase itself" in n for n in b.notes)
    pattern = bind_role(_md([_var("theta_ref", "output", unit="rad"), _var("stance", "output", "Boolean", vr=1)]),
                        "pattern")
    links = links_of({"pattern": pattern, "plant": b, "controller": bind_role(_controller(), "controller")})
    assert ("pattern", "stance", "plant", "stance") not in links
    assert ("pattern", "stance", "controller", "stance") in links


def _controller():
    return _md([_var("theta_ref", "input", unit="rad"), _var("theta", "input", unit="rad", vr=1),
                _var("stance", "input", "Boolean", vr=2), _var("tau", "output", unit="N.m", vr=3)], step=1e-3)


@pytest.mark.parametrize("own, loop, k", [(0.0005, 1e-3, 2), (0.00025, 1e-3, 4), (1e-3, 1e-3, 1), (0.0001, 2e-3, 20)])
def test_a_fixed_step_plant_is_stepped_a_whole_number_of_times(own, loop, k):
    b = bind_role(_plant(step=own, variable_step=False), "plant", step_size=loop)
    assert b.ok and b.substeps == k
    assert (k == 1) == (not any("stepped" in n for n in b.notes))


def test_no_whole_number_of_steps_is_refused_naming_both_steps():
    b = bind_role(_plant(step=0.0003, variable_step=False), "plant", step_size=1e-3)
    (p,) = b.problems
    assert p.variable == "(step)" and "0.0003 s" in p.found and "0.001 s" in p.found


def test_substeps_given_as_a_host_option():
    b = bind_role(_plant(), "plant", step_size=1e-3, options={"substeps": 5})
    assert b.substeps == 5 and b.ok
    with pytest.raises(ValueError, match="plant.substeps=0"):
        bind_role(_plant(), "plant", step_size=1e-3, options={"substeps": 0})


def test_model_exchange_plants_are_hosted_and_other_roles_are_not():
    b = bind_role(_plant(cs=False, me=True), "plant", step_size=1e-3)
    assert b.ok and b.interface == "me" and any("Model Exchange" in n for n in b.notes)
    both = _plant(cs=True, me=True)
    assert bind_role(both, "plant").interface == "cs"
    assert bind_role(both, "plant", options={"interface": "me"}).interface == "me"
    c = _controller()
    c.coSimulation = None
    from fmpy.model_description import ModelExchange

    c.modelExchange = ModelExchange(modelIdentifier="M")
    assert any(p.variable == "(model)" for p in bind_role(c, "controller").problems)


def test_fmi3_types_stand_for_the_contract_types():
    vs = [_var("tau", "input", "Float64", "N.m"), _var("stance", "input", "Boolean", vr=1),
          _var("theta", "output", "Float64", "rad", vr=2), _var("omega", "output", "Float64", "rad/s", vr=3)]
    b = bind_role(_md(vs, version="3.0"), "plant", step_size=1e-3)
    assert b.ok and b.fmi == 3
    vs[2] = _var("theta", "output", "Float32", "rad", vr=2)
    assert [p.variable for p in bind_role(_md(vs, version="3.0"), "plant").problems] == ["theta"]


def test_parse_map_takes_the_option_and_a_table():
    assert parse_map(["plant.theta=inertia.phi", "plant.tau = torque.tau"])["plant"] == {
        "theta": "inertia.phi", "tau": "torque.tau"}
    assert parse_map({"plant": {"theta": "inertia.phi"}})["plant"] == {"theta": "inertia.phi"}
    for bad, match in (("theta=inertia.phi", "expected ROLE.CONTRACT_NAME"), ("knee.theta=x", "role 'knee'"),
                       ("plant.angle=x", "'angle' is not a contract variable"), ("plant.theta=", "name of a variable")):
        with pytest.raises(ValueError, match=match):
            parse_map([bad])
