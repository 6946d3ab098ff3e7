"""One table of the controller's parameters (gacpp.core.parameters): ControllerConfig, both
controller FMUs and the documentation derive from it, and all of them accept and refuse the same
values with the same texts."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import re
from pathlib import Path

import pytest
from fmpy import read_model_description

from gacpp.core import design, parameters
from gacpp.core.controller import ControllerConfig
from gacpp.core.parameters import BY_NAME, CHOICES, PARAMETERS, check_value, markdown_table
from gacpp.fmu import native

ROOT = Path(__file__).resolve().parents[1]
C_MODEL = ROOT / "fmu_src" / "native" / "GacppControllerC" / "gacpp_controller.c"
INT32 = (-(2 ** 31), 2 ** 31 - 1)


def test_config_fields_are_the_rows_in_order():
    f = dataclasses.fields(ControllerConfig)
    assert [x.name for x in f] == [p.name for p in PARAMETERS]
    assert [x.default for x in f] == [p.default for p in PARAMETERS]
    assert set(CHOICES) == {p.name for p in PARAMETERS if p.kind == "choice"}
    for p in PARAMETERS:
        assert f"{p.name} : " in ControllerConfig.__doc__


def test_a_bad_row_is_refused():
    with pytest.raises(ValueError, match="default"):
        parameters.Parameter("x", "Real", -1.0, "s", 0.0, 1.0)
    with pytest.raises(ValueError, match="open at 0"):
        parameters.Parameter("x", "Real", 2.0, "s", 1.0, 3.0, True)
    with pytest.raises(ValueError, match="unit"):
        parameters.Parameter("x", "Integer", 1, "s")


def _cases():
    """``(name, value, inside)`` just outside and just inside every bound (a choice: its codes)."""
    out = []
    for p in PARAMETERS:
        if p.kind == "Real":
            if p.min is not None:
                inside = math.nextafter(p.min, math.inf) if p.min_open else p.min
                out += [(p.name, math.nextafter(p.min, -math.inf), False), (p.name, inside, True)]
                if p.min_open:
                    out.append((p.name, p.min, False))
            if p.max is not None:
                out += [(p.name, math.nextafter(p.max, math.inf), False), (p.name, p.max, True)]
            out += [(p.name, math.nan, False), (p.name, math.inf, False)]
        elif p.kind == "Integer":
            out += [(p.name, p.min - 1, False), (p.name, p.min, True), (p.name, p.max + 1, False),
                    (p.name, p.max, True)]
        elif p.kind == "choice":
            lo, hi = p.code_bounds
            out += [(p.name, lo - 1, False), (p.name, lo, True), (p.name, hi + 1, False), (p.name, hi, True)]
    return out


CASES = _cases()


def _library_value(name, value):
    p = BY_NAME[name]
    return p.choices[value] if p.kind == "choice" and 0 <= value < len(p.choices) else value


def _library_outcome(name, value):
    """``(bound refusal or None, validate's message or None)`` of ControllerConfig."""
    try:
        check_value(name, _library_value(name, value))
    except ValueError as exc:
        return str(exc), None
    try:
        ControllerConfig(**{name: _library_value(name, value)}).validate()
    except ValueError as exc:
        return None, str(exc)
    return None, None


def test_every_bound_is_refused_by_the_library_with_the_fmus_text():
    """The library's side alone (the FMUs below): just outside refused naming the bound, just
    inside accepted by the bound check."""
    refused = 0
    for name, value, inside in CASES:
        if BY_NAME[name].kind == "choice":
            continue
        bound, _ = _library_outcome(name, value)
        assert (bound is None) == inside, (name, value, bound)
        if not inside:
            assert bound.startswith(f"parameter {name!r} = ") and " refused: " in bound
            refused += 1
    assert refused > 40


def _set(s, name, value):
    """Set ``name`` after fmi2Reset and fmi2SetupExperiment; ``(status, first error or None)``."""
    assert s.dll.fmi2Reset(s.c) == 0
    s.logs.clear()
    assert s.setup() == 0
    if s.var[name].type == "Real":
        st = s.set(name, value)
    else:
        fn = s.dll.fmi2SetInteger if s.var[name].type == "Integer" else s.dll.fmi2SetBoolean
        st = fn(s.c, s._vr([name]), 1, (ctypes.c_int * 1)(value))
    errors = s.errors()
    return st, errors[0] if errors else None


def _init(s):
    s.logs.clear()
    st = [s.dll.fmi2EnterInitializationMode(s.c), s.dll.fmi2ExitInitializationMode(s.c)]
    errors = s.errors()
    return st, errors[-1] if errors else None


@pytest.mark.integration
@pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")
def test_every_bound_is_the_same_in_the_library_and_both_fmus(make_slave):
    """Just outside a bound: ControllerConfig and both controller FMUs refuse, with the same text
    (``parameter 'Kp' = 1000000.0000000001 refused: above the maximum 1000000.0``; the FMUs prefix
    the call). Just inside: all three accept the value, and at initialisation both FMUs accept or
    refuse the configuration as ControllerConfig.validate does, with its text."""
    c, py = make_slave("GacppControllerC", "c"), make_slave("GacppController", "p")
    compared = 0
    for name, value, inside in CASES:
        if BY_NAME[name].kind != "Real" and not INT32[0] <= value <= INT32[1]:
            continue
        bound, validate = _library_outcome(name, value)
        kind = c.var[name].type
        for s in (c, py):
            st, err = _set(s, name, value)
            if inside:
                assert st == 0 and err is None, (s.md.modelName, name, value, err)
                st, err = _init(s)
                if validate is None:
                    assert st == [0, 0] and err is None, (s.md.modelName, name, value, err)
                else:
                    assert st[1] == 3 and err == ("fmi2ExitInitializationMode: parameters refused or setup "
                                                  f"failed: ValueError: {validate}"), (s.md.modelName, name, err)
            else:
                assert st == 3, (s.md.modelName, name, value)
                if BY_NAME[name].kind != "choice":
                    assert err == f"fmi2Set{kind}: {bound}", (s.md.modelName, err, bound)
                else:
                    assert re.fullmatch(rf"fmi2SetInteger: parameter '{name}' = -?\d+ refused: "
                                        r"(below the minimum|above the maximum) \d+", err), err
            compared += 1
    print(f"{compared} sets compared")
    assert compared > 150


def _c_messages() -> dict[str, str]:
    """``{KEY: format}`` of the C model's ``#define MSG_KEY "..." "..."``."""
    text = C_MODEL.read_text(encoding="utf-8").replace("\\\n", " ")
    out = {}
    for m in re.finditer(r'#define MSG_(\w+)\s+((?:"(?:[^"\\]|\\.)*"\s*)+)', text):
        out[m.group(1)] = "".join(re.findall(r'"((?:[^"\\]|\\.)*)"', m.group(2)))
    return out


def test_the_c_model_repeats_the_designs_refusals_word_for_word():
    assert _c_messages() == {k.upper(): v for k, v in design.MESSAGES.items()}
    assert parameters.MESSAGES is design.MESSAGES


def test_docs_table_is_the_table():
    text = (ROOT / "docs" / "controller.md").read_text(encoding="utf-8")
    begin, end = "<!-- parameter table: generated -->\n", "<!-- end of the parameter table -->"
    assert begin in text and end in text
    assert text.split(begin, 1)[1].split(end, 1)[0] == markdown_table(), \
        "docs/controller.md is stale: paste gacpp.core.parameters.markdown_table()"


@pytest.mark.integration
def test_the_fmus_variables_are_the_rows(session_fmus):
    for model in ("GacppController", "GacppControllerC"):
        md = read_model_description(str(session_fmus[model]))
        var = {v.name: v for v in md.modelVariables}
        for vr, p in enumerate(PARAMETERS):
            v = var[p.name]
            assert v.valueReference == vr and v.causality == "parameter"
            assert v.variability == ("tunable" if p.tunable else "fixed")
            assert v.type == p.fmi_type and v.unit == p.unit
            assert v.description.startswith(p.description)
            if p.kind == "choice":
                assert (int(v.min), int(v.max), int(v.start)) == (*p.code_bounds, p.choices.index(p.default))
            elif p.kind != "Boolean":
                assert (v.min is None) == (p.min is None or p.min_open) and (v.max is None) == (p.max is None)
