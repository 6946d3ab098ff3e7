"""What the binding refuses, and how it says so: maps that give one FMU variable two contract
names or one contract name two variables, FMI 3.0 Model Exchange, host options that are not
what they must be; and which inputs outside the contract the loop feeds (docs/interface.md).

The model descriptions are made in code, as in tests/test_binding.py.
"""

import pytest
from test_binding import _controller, _md, _plant, _var

from gacpp.cosim.binding import bind_role, host_options, links_of, parse_map


def test_two_contract_names_mapped_to_one_variable_cannot_fill_the_role():
    """controller.theta=theta_ref would feed theta_ref's variable from both the pattern and the
    plant (one link silently lost): refused, naming the variable and the map."""
    b = bind_role(_controller(), "controller", {"theta": "theta_ref"})
    (p,) = b.problems
    assert p.variable == "theta" and "'theta_ref', bound to theta_ref and theta" in p.found
    assert "--map controller.theta=theta_ref" in p.found and "theta_ref by its own name" in p.found
    md = _controller()
    md.modelVariables.append(_var("angle", "input", unit="rad", vr=4))
    b = bind_role(md, "controller", {"theta_ref": "angle", "theta": "angle"})
    (p,) = b.problems
    assert p.variable == "theta" and "(--map controller.theta_ref=angle, --map controller.theta=angle)" in p.found


def test_a_contract_name_mapped_twice_is_refused_naming_both_maps():
    with pytest.raises(ValueError, match=r"^--map plant.theta=a and --map plant.theta=b: two variables for "
                                         r"plant.theta; give one$"):
        parse_map(["plant.theta=a", "plant.tau=t", "plant.theta=b"])
    assert parse_map(["plant.theta=a", "plant.theta = a"])["plant"] == {"theta": "a"}  # the same map twice


@pytest.mark.parametrize("cs, options, found", [(False, {}, "FMI 3.0, Model Exchange only"),
                                               (True, {"interface": "me"}, "FMI 3.0, interface=me")])
def test_fmi3_model_exchange_cannot_fill_the_role(cs, options, found):
    vs = [_var("tau", "input", "Float64", "N.m"), _var("theta", "output", "Float64", "rad", vr=1),
          _var("omega", "output", "Float64", "rad/s", vr=2)]
    b = bind_role(_md(vs, version="3.0", cs=cs, me=True), "plant", step_size=1e-3, options=options)
    (p,) = b.problems
    assert p.variable == "(model)" and p.found == found
    assert "FMI 2.0 Model Exchange FMUs only; an FMI 3.0 FMU needs a co-simulation interface" in p.expected
    assert bind_role(_md(vs, version="3.0", cs=True, me=True), "plant", step_size=1e-3).ok  # stepped as CS


@pytest.mark.parametrize("option, value, expected", [
    ("substeps", "abc", "expected an integer from 1 to 10000"),
    ("substeps", "2.5", "expected an integer from 1 to 10000"),
    ("substeps", 0, "expected an integer from 1 to 10000"),
    ("solver_step", "abc", "expected a number of seconds > 0"),
    ("solver_step", "-1e-5", "expected a number of seconds > 0"),
    ("solver_step", "nan", "expected a number of seconds > 0"),
    ("rtol", "abc", r"expected a relative tolerance in \(0, 0.1\]"),
    ("rtol", 0.5, r"expected a relative tolerance in \(0, 0.1\]"),
    ("solver", "euler", "expected one of cvode, rk4"),
    ("interface", "both", "expected one of cs, me"),
])
def test_a_host_option_error_names_the_option_the_value_and_what_is_expected(option, value, expected):
    with pytest.raises(ValueError, match=rf"^plant\.{option}={value!r}: {expected}$"):
        bind_role(_plant(cs=True, me=True), "plant", step_size=1e-3, options={option: value})


def test_host_options_given_as_text_are_typed():
    assert host_options("plant", {"substeps": "3", "solver": " RK4", "solver_step": "1e-5", "rtol": "1e-7",
                                  "interface": "ME"}) == {"substeps": 3, "solver": "rk4", "solver_step": 1e-5,
                                                          "rtol": 1e-7, "interface": "me"}
    with pytest.raises(ValueError, match=r"plant.solver='rk4' needs plant.solver_step"):
        host_options("plant", {"solver": "rk4"})
    b = bind_role(_plant(cs=False, me=True), "plant", step_size=1e-3, options={"solver_step": "1e-5"})
    assert b.ok and b.options == {"solver_step": 1e-5} and any("rk4, step 1e-05 s" in n for n in b.notes)


def test_an_input_outside_the_contract_is_fed_only_by_an_output_outside_the_contract():
    """A plant input named like the pattern's bound theta_ref output keeps its start value (a
    contract output feeds the contract's inputs only), and the note says so; one named like an
    output outside the contract (the controller's d_hat) is fed by it."""
    plant = _plant().modelVariables + [_var("theta_ref", "input", unit="rad", vr=4), _var("d_hat", "input", vr=5)]
    controller = _controller().modelVariables + [_var("d_hat", "output", unit="N.m", vr=4)]
    pattern = [_var("theta_ref", "output", unit="rad"), _var("stance", "output", "Boolean", vr=1)]
    b = {"pattern": bind_role(_md(pattern), "pattern"), "controller": bind_role(_md(controller, step=1e-3),
                                                                                "controller"),
         "plant": bind_role(_md(plant), "plant", step_size=1e-3)}
    links = links_of(b)
    assert ("controller", "d_hat", "plant", "d_hat") in links
    assert not [link for link in links if link[2:] == ("plant", "theta_ref")]
    (note,) = [n for n in b["plant"].notes if "'theta_ref'" in n]
    assert note == ("input 'theta_ref' is not part of the plant role: it keeps its start value, unless another role "
                    "has an output of the same name and type that is not part of its role")
