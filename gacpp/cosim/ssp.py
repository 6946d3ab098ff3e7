"""Running an SSP of the walking loop in other tools: fmpy.ssp, OSP libcosim and Ecos.

:func:`read_ssp_experiment` reads an SSP's DefaultExperiment, its OSP step size and its inline
parameter bindings; :func:`run_ssp_fmpy` and :func:`run_ssp_libcosim` run it with them;
:func:`run_ssp_ecos` runs it with the Ecos engine's command line as a user would, with no option
but the step and stop time (no parameter set). How the tools differ from this project's master,
and why, is in :mod:`gacpp.fmu.packaging`, which writes the SSP.
"""

from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

__all__ = ["SSD_NAMESPACES", "LIBCOSIMPY_REQUIREMENT", "DEFAULT_STEP_SIZE", "read_ssp_experiment", "run_ssp_fmpy",
           "run_ssp_libcosim", "run_ssp_ecos", "ecos_binary"]

LIBCOSIMPY_REQUIREMENT = "libcosimpy>=0.0.6,<0.1"

#: the step size used when an SSP gives none [s] (the controller's Ts)
DEFAULT_STEP_SIZE = 1e-3

#: XML namespaces of SSP 1.0 and of the OSP annotations
SSD_NAMESPACES = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
_NS = SSD_NAMESPACES


def read_ssp_experiment(ssp: str | Path) -> dict:
    """``{"start_time", "stop_time", "step_size", "parameters"}`` of an SSP's SystemStructure.ssd:
    the DefaultExperiment, the OSP ``FixedStepAlgorithm baseStepSize`` (None when absent) and the
    inline parameter bindings of its components as ``{"role.name": (type, text)}``."""
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    out = {"start_time": 0.0, "stop_time": None, "step_size": None, "parameters": {}}
    de = root.find("ssd:DefaultExperiment", _NS)
    if de is not None:
        out["start_time"] = float(de.get("startTime", 0.0))
        out["stop_time"] = float(de.get("stopTime")) if de.get("stopTime") is not None else None
        alg = de.find(".//osp:FixedStepAlgorithm", _NS)
        if alg is not None and alg.get("baseStepSize") is not None:
            out["step_size"] = float(alg.get("baseStepSize"))
    for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", _NS):
        for p in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                              "ssv:ParameterSet/ssv:Parameters/ssv:Parameter", _NS):
            for typed in p:
                out["parameters"][f"{comp.get('name')}.{p.get('name')}"] = (typed.tag.split("}")[1], typed.get("value"))
    return out


def run_ssp_fmpy(ssp: str | Path, *, stop_time: float | None = None, step_size: float | None = None):
    """Run an SSP with ``fmpy.ssp.simulation.simulate_ssp`` and return its structured array.

    Its command line has no step-size option and ignores the DefaultExperiment (stop 1 s, step
    1 % of it): in Python ``simulate_ssp(path, stop_time=..., step_size=...)`` takes both; here
    they default to the SSD's.  It also ignores the SSD's parameter bindings; they are passed as
    its ``parameter_set`` (Booleans as numbers: it converts text with ``value != 0.0``).  It steps
    while ``t < stop_time`` with ``t`` accumulated; the stop time handed to it is half a step
    short so that it makes ``round(stop_time / step_size)`` steps.  Row k holds the connectors
    after step k (at ``t_{k+1}``), labelled ``t_k``; columns are ``role.connector``.
    """
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    exp = read_ssp_experiment(ssp)
    stop = float(stop_time if stop_time is not None else exp["stop_time"] or 1.0)
    h = float(step_size if step_size is not None else exp["step_size"] or DEFAULT_STEP_SIZE)
    pset = None
    if exp["parameters"]:
        pset = ParameterSet(name="gacpp")
        for name, (kind, text) in exp["parameters"].items():
            value = (1.0 if text.strip().lower() in ("1", "true") else 0.0) if kind == "Boolean" else text
            pset.parameters.append(Parameter(name=name, type=kind, value=value))
    n = int(round((stop - exp["start_time"]) / h))
    return simulate_ssp(str(ssp), start_time=exp["start_time"], stop_time=exp["start_time"] + (n - 0.5) * h,
                        step_size=h, parameter_set=pset)


def run_ssp_libcosim(ssp: str | Path, *, stop_time: float | None = None, step_size: float | None = None,
                     variables=None) -> dict:
    """Run an SSP with OSP libcosim (``libcosimpy``); returns ``{"time": t_1..t_n, "role.name": ...}``
    with the values after each step (``t_k`` from libcosim's nanosecond clock).

    ``variables``: ``["role.name", ...]`` to record; default every output of every component.
    Without ``step_size`` libcosim uses the SSD's OSP FixedStepAlgorithm.
    """
    try:
        from libcosimpy._internal import get_last_error_message
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:
        raise ImportError(f"run_ssp_libcosim needs {LIBCOSIMPY_REQUIREMENT!r}: {exc}") from None
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType


    exp = read_ssp_experiment(ssp)
    stop = float(stop_time if stop_time is not None else exp["stop_time"] or 1.0)
    h = step_size if step_size is not None else exp["step_size"]
    try:
        ex = (CosimExecution.from_ssp_file(str(ssp)) if step_size is None
              else CosimExecution.from_ssp_file(str(ssp), step_size=int(round(step_size * 1e9))))
    except AssertionError:
        raise RuntimeError(f"libcosim cannot load {ssp}: {get_last_error_message()}") from None
    if h is None:
        raise ValueError("give step_size: the SSP has no OSP FixedStepAlgorithm baseStepSize")
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    slaves = {s.name.decode(): s.index for s in ex.slave_infos()}
    table = {}
    for role, index in slaves.items():
        for v in ex.slave_variables(index):
            name = f"{role}.{v.name.decode()}"
            if (name in variables) if variables is not None else v.causality == CosimVariableCausality.OUTPUT.value:
                table[name] = (index, v.reference, CosimVariableType(v.type))
    if variables is not None and set(variables) - set(table):
        raise ValueError(f"no such variable(s) in the SSP: {sorted(set(variables) - set(table))}")
    getters = {CosimVariableType.REAL: observer.last_real_values,
               CosimVariableType.INTEGER: observer.last_integer_values,
               CosimVariableType.BOOLEAN: observer.last_boolean_values}
    groups: dict = {}  # one observer call per slave and type
    for name, (index, ref, kind) in table.items():
        names, refs = groups.setdefault((index, kind), ([], []))
        names.append(name)
        refs.append(ref)
    n = int(round((stop - exp["start_time"]) / h))
    rows = []
    times = []
    for k in range(n):
        if not ex.step():
            raise RuntimeError(f"libcosim step {k} failed: {get_last_error_message()}")
        times.append(ex.status().current_time / 1e9)
        rows.append([getters[kind](index, refs) for (index, kind), (_, refs) in groups.items()])
    data = {"time": np.array(times)}
    for j, (names, _) in enumerate(groups.values()):
        block = np.array([r[j] for r in rows]).reshape(n, len(names))
        data.update({name: block[:, i] for i, name in enumerate(names)})
    return data


def ecos_binary() -> Path | None:
    """The Ecos command-line engine of the installed ``ecospy`` (``ecospy/binaries/ecos``), or None."""
    spec = importlib.util.find_spec("ecospy")
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        binary = Path(location) / "binaries" / "ecos"
        if binary.is_file():
            return binary
    return None


def run_ssp_ecos(ssp: str | Path, *, stop_time: float | None = None, step_size: float | None = None,
                 timeout: float = 600) -> dict:
    """Run an SSP with the Ecos engine (``ecos simulate --path SSP --stopTime T --stepSize H``, the
    options a user must give; no ``--parameterSet``); returns ``{"time": ..., "role.name": ...}``
    from its CSV (values after each step, 6 decimals as Ecos writes them). RuntimeError with Ecos's
    last message when it fails."""
    binary = ecos_binary()
    if binary is None:
        raise ImportError("run_ssp_ecos needs the ecospy package (pip install ecospy; Debian's libtbb12)")
    exp = read_ssp_experiment(ssp)
    stop = float(stop_time if stop_time is not None else exp["stop_time"] or 1.0)
    h = float(step_size if step_size is not None else exp["step_size"] or DEFAULT_STEP_SIZE)
    if not os.access(binary, os.X_OK):
        binary.chmod(binary.stat().st_mode | 0o111)
    with tempfile.TemporaryDirectory(prefix="gacpp-ecos-") as tmp:
        cmd = [str(binary), "simulate", "--path", str(Path(ssp).resolve()), "--stopTime", repr(stop),
               "--stepSize", repr(h)]
        proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=timeout)
        found = sorted(Path(tmp).glob("*.csv"))
        if proc.returncode != 0 or not found:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            raise RuntimeError(f"ecos failed on {ssp} (exit {proc.returncode}): {' | '.join(tail)}")
        with open(found[0], newline="") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader)]
            rows = [[_ecos_value(x) for x in row] for row in reader if row]
    table = np.array(rows, dtype=float)
    data = {"time": table[:, header.index("time")]}
    for j, name in enumerate(header):
        if "::" in name:  # "role::variable[TYPE]"
            role, var = name.split("::", 1)
            data[f"{role}.{var.rsplit('[', 1)[0]}"] = table[:, j]
    return data


def _ecos_value(text: str) -> float:
    text = text.strip()
    if text in ("true", "false"):
        return 1.0 if text == "true" else 0.0
    return float(text) if text else float("nan")
