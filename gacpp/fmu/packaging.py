"""The walking loop packaged for other tools: one container FMU, one SSP.

:func:`build_container` writes ``GacppWalkOn.fmu``, the three role FMUs combined by fmpy's
container support (``fmpy.container_fmu``, fmpy >= 0.3.28); :func:`build_ssp` writes
``GacppWalkOn.ssp``, an SSP 1.0 archive (``SystemStructure.ssd`` and the three FMUs under
``resources/``) that ``fmpy.ssp``, OSP libcosim (``libcosimpy``) and Ecos run;
:mod:`gacpp.cosim.ssp` runs it in those tools with the step size and stop time of its
DefaultExperiment.

Both packages hold the connections of the role contract (``docs/interface.md``)::

    pattern.theta_ref -> controller.theta_ref
    pattern.stance    -> controller.stance, plant.stance
    plant.theta       -> controller.theta
    controller.tau    -> plant.tau

Every tool here couples them with a **Jacobi** scheme: all components step from ``t_k`` on the
values exchanged at ``t_k``, then outputs are copied to inputs.  The plant therefore receives the
torque one sample later than under the contract's default (Gauss-Seidel) order, i.e. the Jacobi
master of :mod:`gacpp.cosim.master`.  With the ``walkon`` plant, whose ``delay`` effect is exactly one
sample (``delay_s`` = ``Ts``), Jacobi with ``plant.delay = 0`` gives the Gauss-Seidel trajectory
with the delay on, bit for bit; pass ``parameters={"plant": {"delay": 0}}`` to get it.

Measured differences between the tools (``tests/test_packaging.py`` reproduces each bit for bit):

* a unit conversion (a mapped port in deg or kN.m) is an ``ssc:LinearTransformation`` on the
  SSP's connection: libcosim and Ecos apply it (``tests/test_third_party.py`` runs the deg plant
  in both); fmpy.ssp (0.3.32) does not (its reader looks for the element in the ``ssd`` namespace,
  and its loop copies values unconverted), so it runs such a system with the values unconverted,
  and :func:`build_ssp` warns when it writes one.
* fmpy's container: identical to ``gacpp.cosim.master`` with ``master="jacobi"`` (every column).
* ``fmpy.ssp.simulate_ssp``: Jacobi, but every connector starts at 0 (``False``), not at the
  outputs after initialisation, so the first step sees ``theta_ref = theta = 0`` and swing;
  row k of its result holds the values at ``t_{k+1}`` under the label ``t_k``; it steps while
  ``t < stopTime`` with ``t`` accumulated (4001 steps for 4 s of 1 ms).
* libcosim: Jacobi with the outputs after initialisation (like ``gacpp.cosim.master``), on an integer
  nanosecond clock: it passes ``h_k = t_{k+1} - t_k`` with ``t_k = k 10^6 / 10^9``, which differs
  from 1 ms by up to 1.1e-16 s in 99 % of the steps; the plant and the pattern integrate these
  ulps, so the trajectory departs from the master's at the rounding level (theta_ref 2e-15 rad).

As ``gacpp build`` builds them (``PACKAGED_PARAMETERS`` of :mod:`gacpp.fmu.registry`: the plant's
delay off), the container and libcosim give ``gacpp simulate``'s walkon trajectory (0 and below
1e-9 rad), fmpy.ssp differs by its zero start (0.013 rad at most, the transient it starts); on the
``ideal`` plant, which has no delay to take out, every Jacobi tool is one sample behind the
Gauss-Seidel loop (0.006 rad). ``python benchmarks/packaged_systems.py`` prints these figures.

Over 600 lines: both formats are written from the same bindings, parameter values and units (the
shared helpers), and :func:`package_system` chooses between them; this docstring records how each
tool runs what they hold.
"""

from __future__ import annotations

import copy
import io
import logging
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from fmpy import platform as fmpy_platform
from fmpy import read_model_description
from fmpy.model_description import (
    BaseUnit,
    CoSimulation,
    DefaultExperiment,
    ModelDescription,
    ModelVariable,
    Unit,
    Unknown,
)

from gacpp.cosim.binding import bind_role, links_of
from gacpp.cosim.params import coerce_variable
from gacpp.cosim.roles import DEFAULT_MODELS, ROLES, ContractError, variable_unit
from gacpp.cosim.ssp import SSD_NAMESPACES as _NS
from gacpp.errors import PackagingError
from gacpp.files import replacing
from gacpp.fmu.bake import bake_start_values, can_bake

__all__ = [
    "CONTAINER_NAME",
    "SSP_NAME",
    "ROLE_MODELS",
    "CONTAINER_PARAMETERS",
    "STEP_SIZE",
    "STOP_TIME",
    "build_container",
    "build_ssp",
    "package_system",
    "FORMATS",
    "role_paths",
]

logger = logging.getLogger(__name__)

CONTAINER_NAME = "GacppWalkOn"
SSP_NAME = "GacppWalkOn"

#: role -> model name of the project FMU that fills it by default
ROLE_MODELS = DEFAULT_MODELS

#: component parameters the container always exposes as ``role.name`` (when the FMU has them);
#: any other parameter given to :func:`build_container` is exposed too
CONTAINER_PARAMETERS = (
    ("controller", "mode"),
    ("controller", "allowance"),
    ("plant", "scenario"),
    ("plant", "delay"),
    ("plant", "seed"),
)

#: communication step = the controller's Ts [s]
STEP_SIZE = 1e-3
#: default stop time [s]: two gait cycles of the default pattern (stance 1 s + swing 1 s)
STOP_TIME = 4.0

_BASE_UNIT = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


# ------------------------------------------------------------------------------------------------
# shared helpers
# ------------------------------------------------------------------------------------------------

def role_paths(fmus: dict) -> dict[str, Path]:
    """``{role: path}`` from a dict keyed by role or by model name (other keys, such as the
    ``dir`` of the test fixture, are ignored)."""
    out = {}
    for role, model in ROLE_MODELS.items():
        p = fmus.get(role, fmus.get(model))
        if p is not None:
            out[role] = Path(p)
    missing = [r for r in ROLES if r not in out]
    if missing:
        raise ValueError(f"no FMU given for role(s) {missing}; key the dict by role {list(ROLE_MODELS)} "
                         f"or by model name {list(ROLE_MODELS.values())}")
    for role, p in out.items():
        if not p.is_file():
            raise FileNotFoundError(f"{role} FMU not found: {p}")
    return out


def _read(paths: dict[str, Path]) -> dict:
    return {role: read_model_description(str(p), validate=False) for role, p in paths.items()}


def _variables(md) -> dict:
    return {v.name: v for v in md.modelVariables}


def _bindings(mds: dict, maps: dict | None, step_size: float, *, container: bool) -> dict:
    """The role bindings of the packaged system (:func:`gacpp.cosim.binding.bind_role`), or
    ContractError with every reason a role cannot be filled, or a format cannot hold it."""
    bindings, problems, refusals = {}, [], []
    for role in ROLES:
        b = bind_role(mds[role], role, (maps or {}).get(role), step_size=step_size)
        problems += [p for p in b.problems if p.variable != "(step)"]
        if b.interface == "me" and container:
            refusals.append(f"the {role} FMU is Model Exchange only, and fmpy's container steps co-simulation "
                            "FMUs; package it as SSP, or run it with gacpp simulate")
        if b.substeps > 1 or any(p.variable == "(step)" for p in b.problems):
            refusals.append(f"the {role} FMU cannot step at the system's {step_size:g} s "
                            f"({b.notes[-1] if b.notes else ''}); the packaged systems step every component once per "
                            "communication step: run it with gacpp simulate")
        bindings[role] = b
    if not container and not problems:
        refusals += _local_connectors(bindings)
    if problems:
        raise ContractError(f"{mds[problems[0].role].modelName}.fmu", problems)
    if refusals:
        raise PackagingError(f"{'the container' if container else 'the SSP'} cannot hold this system: "
                             + "; ".join(refusals))
    return bindings


def _local_connectors(bindings: dict) -> list[str]:
    """Why the SSP cannot connect a port bound to a variable that is neither an input nor an output
    (a connection names a component's connector, and SSP 1.0 declares an FMU's inputs and outputs
    as connectors, not its local variables): one reason per such port of the connections."""
    ports = {(role, p.variable.name): p for role, b in bindings.items() for p in b.ports.values()}
    out = []
    for src, svar, dst, dvar in links_of(bindings):
        for role, var in ((src, svar), (dst, dvar)):
            p = ports.get((role, var))
            if p is not None and p.variable.causality not in ("input", "output"):
                why = (f"{role}.{p.name} is bound to {var}, a variable of causality {p.variable.causality}: an SSP "
                       "connection joins connectors, which are an FMU's inputs and outputs; bind the port to an "
                       "output, or run it with gacpp simulate")
                if why not in out:
                    out.append(why)
    return out


def _contract_columns(bindings: dict) -> dict[tuple[str, str], str]:
    """``{(role, FMU output): exposed name}``: a port under its contract name."""
    return {(role, p.variable.name): p.name for role, b in bindings.items() for p in b.ports.values()
            if p.contract.causality == "output"}


def _prepare(fmus: dict, parameters, dest, maps, step_size: float, *, container: bool):
    """What the container and the SSP both start from: the role FMUs' paths, model descriptions
    and bindings (the contract applied: maps, units, interfaces), the parameter values, and
    ``dest`` created."""
    paths = role_paths(fmus)
    mds = _read(paths)
    bindings = _bindings(mds, maps, step_size, container=container)
    values = _parameter_values(parameters, mds)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    return paths, mds, bindings, values, dest


def _unit_definition(md, name: str):
    return next((u for u in md.unitDefinitions if u.name == name), None)


def _outputs(mds: dict, bindings: dict | None = None) -> list[tuple[str, object, str]]:
    """``(role, variable, exposed name)`` for every output of every component: a port under its
    contract name; any other output as ``role.name`` when its name is a port's contract name or is
    output by two components, else under its own name."""
    label = _contract_columns(bindings or {})
    claimed = set(label.values())
    names = [(role, v, label.get((role, v.name))) for role in ROLES for v in mds[role].modelVariables
             if v.causality == "output"]
    count: dict[str, int] = {}
    for _, v, port in names:
        if port is None:
            count[v.name] = count.get(v.name, 0) + 1
    return [(role, v, port if port is not None else
             (v.name if count[v.name] == 1 and v.name not in claimed else f"{role}.{v.name}"))
            for role, v, port in names]


def _parameter_values(parameters, mds: dict) -> dict[tuple[str, str], object]:
    """``{(role, name): value}`` from ``{role: {name: value}}`` or ``{"role.name": value}``,
    checked against the model descriptions; values converted to the variable's type."""
    flat: dict[tuple[str, str], object] = {}
    for key, value in (parameters or {}).items():
        if isinstance(value, dict):
            flat.update({(key, n): x for n, x in value.items()})
        else:
            role, _, name = str(key).partition(".")
            flat[(role, name)] = value
    out = {}
    for (role, name), value in flat.items():
        if role not in mds:
            raise ValueError(f"unknown role {role!r} in parameters (roles: {list(ROLES)})")
        v = _variables(mds[role]).get(name)
        if v is None or v.causality != "parameter":
            raise ValueError(f"the {role} FMU has no parameter {name!r}")
        out[(role, name)] = coerce_variable(v, value, f"{role}.{name}")
    return out


def _literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _guid(mds: dict, kind: str) -> str:
    key = kind + ":" + ";".join(f"{r}={mds[r].guid}" for r in ROLES)
    return str(uuid.uuid5(uuid.NAMESPACE_URL, "gacpp-packaging:" + key))


# ------------------------------------------------------------------------------------------------
# container FMU
# ------------------------------------------------------------------------------------------------

def build_container(fmus: dict, dest: str | Path, *, parameters: dict | None = None, maps: dict | None = None,
                    stop_time: float = STOP_TIME, step_size: float = STEP_SIZE, name: str = CONTAINER_NAME) -> Path:
    """Write ``dest/GacppWalkOn.fmu``: the three role FMUs in one FMI 2.0 co-simulation FMU.

    ``fmus`` maps roles (``pattern``, ``controller``, ``plant``) or model names to FMU files.
    Every component output is a container output (same name, type, unit and description); the
    parameters of :data:`CONTAINER_PARAMETERS` and those in ``parameters`` (``{role: {name:
    value}}`` or ``{"role.name": value}``, which also become their start values) are container
    parameters named ``role.name``.  The container steps its components with the fixed internal
    step ``step_size`` (the controller's ``Ts``) and accepts any communication step that is a
    whole multiple of it, so ``fmpy simulate`` with its defaults (stop ``stop_time``, output
    interval 1 ms doubled until at most 1000 steps: 4 ms for 4 s) runs the loop at 1 ms.
    """
    try:
        from fmpy.container_fmu.cli import create_container_fmu
        from fmpy.container_fmu.config import Component, Configuration, Connection
    except ImportError as exc:  # fmpy < 0.3.28 has fmpy.fmucontainer, another API
        raise ImportError(f"build_container needs fmpy >= 0.3.28 (fmpy.container_fmu): {exc}") from None
    system_name = name
    paths, mds, bindings, values, dest = _prepare(fmus, parameters, dest, maps, step_size, container=True)
    converted = [f"{r}.{p.name} ({p.conversion})" for r, b in bindings.items() for p in b.ports.values()
                 if p.conversion is not None]
    if converted:
        raise PackagingError(f"the container cannot hold this system: fmpy's container copies values between "
                             f"components unconverted, and {', '.join(converted)} need a unit conversion; package it "
                             "as SSP, which converts on its connections, or run it with gacpp simulate")
    platforms = _container_platforms(paths)
    components = {r: Component(name=r, filename=paths[r], modelDescription=mds[r]) for r in ROLES}

    # fmpy 0.3.32 bug: create_container_fmu numbers the container's variables by their index in
    # modelVariables, while the container binary reserves value reference 0 for the time and maps
    # reference i to the (i-1)-th variable mapping. So `time` goes first, and the mappings follow
    # the order of the other variables exactly (a dict keeps insertion order).
    variables = [ModelVariable(name="time", type="Real", causality="independent", variability="continuous",
                               description="simulation time", canHandleMultipleSetPerTimeInstant=False)]
    variables[0].unit = "s"
    mappings: dict = {}
    units = {"s": Unit(name="s", baseUnit=BaseUnit(s=1))}

    def expose(var, role, cv):
        # canHandleMultipleSetPerTimeInstant defaults to True in fmpy and would be written to the
        # XML although FMI 2.0 defines it for model-exchange inputs only
        var.canHandleMultipleSetPerTimeInstant = False
        var.unit = variable_unit(cv)
        if var.unit is not None and var.unit not in units:
            units[var.unit] = _unit_definition(mds[role], var.unit) or Unit(name=var.unit)
        variables.append(var)
        mappings[var] = [(components[role], cv)]

    exposed = list(CONTAINER_PARAMETERS) + [k for k in values if k not in CONTAINER_PARAMETERS]
    for role, name in exposed:
        cv = _variables(mds[role]).get(name)
        if cv is None or cv.causality != "parameter":
            continue
        var = ModelVariable(name=f"{role}.{name}", type=_FMI2_TYPES.get(cv.type, cv.type), causality="parameter",
                            variability=cv.variability, initial="exact",
                            description=f"{role}: {cv.description or name}")
        var.start = _literal(values[(role, name)]) if (role, name) in values else cv.start
        var.min, var.max = cv.min, cv.max
        expose(var, role, cv)
    outputs = []
    for role, cv, name in _outputs(mds, bindings):
        var = ModelVariable(name=name, type=_FMI2_TYPES.get(cv.type, cv.type), causality="output",
                            variability="continuous" if cv.type == "Real" else "discrete",
                            initial="calculated", description=f"{role}: {cv.description or cv.name}")
        expose(var, role, cv)
        outputs.append(var)

    connections = []
    for src, out, dst, inp in links_of(bindings):
        sv, dv = _variables(mds[src])[out], _variables(mds[dst])[inp]
        if sv.type == "Real":
            # fmpy 0.3.32 bug: write_configuration copies the connector's type ("Real") into
            # container.json, whose reader knows only "Float64": the container then fails to
            # instantiate ("Failed to parse configuration file"). Hand it retyped copies.
            sv, dv = copy.copy(sv), copy.copy(dv)
            sv.type = dv.type = "Float64"
        connections.append(Connection(components[src], [sv], components[dst], [dv]))

    md = ModelDescription(
        fmiVersion="2.0",
        modelName=system_name,
        instantiationToken=_guid(mds, "container"),
        description="GACPP knee-exoskeleton walking loop (gait pattern, controller, knee plant) "
                    "in one fmpy container: Jacobi coupling at a 1 ms internal step",
        author="gacpp project",
        generationTool="gacpp.fmu.packaging (fmpy.container_fmu)",
        variableNamingConvention="structured",
        defaultExperiment=DefaultExperiment(startTime="0.0", stopTime=repr(float(stop_time)),
                                            stepSize=repr(float(step_size))),
        coSimulation=CoSimulation(
            modelIdentifier="container_fmu",
            needsExecutionTool=any(m.coSimulation.needsExecutionTool for m in mds.values()),
            canHandleVariableCommunicationStepSize=False,
            fixedInternalStepSize=float(step_size),
        ),
        unitDefinitions=[units[k] for k in sorted(units)],
        modelVariables=variables,
        outputs=[Unknown(variable=v, dependencies=[]) for v in outputs],
        initialUnknowns=[Unknown(variable=v) for v in outputs],
    )
    config = Configuration(parallelDoStep=False, modelDescription=md, components=[components[r] for r in ROLES],
                           connections=connections, variableMappings=mappings)

    target = dest / f"{system_name}.fmu"
    with tempfile.TemporaryDirectory(prefix="gacpp-container-", dir=dest) as tmp:
        # create_container_fmu deletes `unzipdir`, and zips it with shutil.make_archive into a
        # file inside that same folder, so the FMU holds a truncated copy of itself
        # ("Container.zip", fmpy 0.3.32 bug): drop it when copying to the target.
        unzipdir = Path(tmp) / "container"
        unzipdir.mkdir()
        raw = Path(tmp) / "raw.fmu"
        create_container_fmu(config, unzipdir, raw)
        # the container binary comes for darwin64, linux64 and win64: keep the platforms for
        # which every component has a binary too
        with zipfile.ZipFile(raw) as z:
            drop = {n for n in z.namelist()
                    if n == "Container.zip" or (n.startswith("binaries/") and n.split("/")[1] not in platforms)}
        _copy_zip(raw, target, drop=drop)
    logger.info("wrote %s", target)
    return target


#: FMI 3.0 types -> the FMI 2.0 types of the container's variables
_FMI2_TYPES = {"Float64": "Real", "Int32": "Integer"}

#: FMI 3.0 platform tuples -> the FMI 2.0 platform names of fmpy's container binary
_FMI2_PLATFORMS = {"x86_64-linux": "linux64", "x86_64-windows": "win64", "x86_64-darwin": "darwin64",
                   "aarch64-darwin": "darwin64"}


def _container_platforms(paths: dict[str, Path]) -> set[str]:
    """The platforms (FMI 2.0 names) for which every component has a binary, or PackagingError
    naming each component without one for this platform (the container would hold no binary
    that runs here)."""
    have = {role: _platforms(paths[role]) for role in ROLES}
    lacking = [f"the {role} FMU {paths[role].name} has binaries for {sorted(have[role]) or 'no platform'}"
               for role in ROLES if fmpy_platform not in have[role]]
    if lacking:
        raise PackagingError(f"the container cannot hold this system: it runs on {fmpy_platform} only when every "
                             f"component has a binary for it, and {'; '.join(lacking)}")
    return set.intersection(*have.values())


def _platforms(fmu: Path) -> set[str]:
    """The platforms ``fmu`` has a binary for, by their FMI 2.0 names (an FMI 3.0 tuple mapped)."""
    with zipfile.ZipFile(fmu) as z:
        return {_FMI2_PLATFORMS.get(n.split("/")[1], n.split("/")[1]) for n in z.namelist()
                if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[1]}


def _copy_zip(src: Path, dst: Path, drop=()) -> None:
    with replacing(dst) as part, zipfile.ZipFile(src) as zin, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if not info.is_dir() and info.filename not in drop:
                zout.writestr(info.filename, zin.read(info))


# ------------------------------------------------------------------------------------------------
# SSP
# ------------------------------------------------------------------------------------------------

def _link_transformation(src, dst) -> tuple[float, float]:
    """``(factor, offset)`` taking the source FMU's value to the destination FMU's unit through
    the contract's: ``dst = factor * src + offset`` (1, 0 when neither end converts)."""
    factor, offset = 1.0, 0.0
    if src is not None and src.conversion is not None:
        factor, offset = src.conversion.factor, src.conversion.offset
    if dst is not None and dst.conversion is not None:
        factor, offset = factor / dst.conversion.factor, (offset - dst.conversion.offset) / dst.conversion.factor
    return factor, offset


def _q(prefix: str, tag: str) -> str:
    return f"{{{_NS[prefix]}}}{tag}"


#: FMI variable types -> the SSP 1.0 connector and parameter types that hold them (FMI 3.0's
#: Float64 and Int32 are FMI 2.0's Real and Integer); SSP 1.0 declares an Enumeration connector by
#: the name of an enumeration of the SSD, which this writer does not write
_SSP_TYPES = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer", "Boolean": "Boolean",
              "String": "String"}


def _typed(parent, v, prefix: str = "ssc", value=None, role: str = ""):
    tag = _SSP_TYPES.get(v.type)
    if tag is None:
        raise PackagingError(f"the SSP cannot hold this system: {role + '.' if role else ''}{v.name} is of type "
                             f"{v.type}, and an SSP 1.0 connector or parameter here is one of "
                             f"{sorted(set(_SSP_TYPES.values()))} (from the FMI types {sorted(_SSP_TYPES)})")
    el = ET.SubElement(parent, _q(prefix, tag))
    if value is not None:
        el.set("value", _literal(value))
    unit = variable_unit(v)
    if tag == "Real" and unit:
        el.set("unit", unit)
    return el


def build_ssp(fmus: dict, dest: str | Path, *, parameters: dict | None = None, maps: dict | None = None,
              stop_time: float = STOP_TIME, step_size: float = STEP_SIZE, system_outputs: bool = False,
              name: str = SSP_NAME) -> Path:
    """Write ``dest/GacppWalkOn.ssp``: an SSP 1.0 archive of the walking loop.

    ``SystemStructure.ssd`` holds one system with the three components (their FMUs under
    ``resources/``), every input and output of each component as a connector typed like the
    variable (``ssc:Real`` with its unit, ``ssc:Boolean``), the connections of :data:`CONNECTIONS`
    (each with ``startElement`` and ``endElement``), the units, ``parameters`` (``{role: {name:
    value}}`` or ``{"role.name": value}``) as inline parameter bindings, and a DefaultExperiment
    (``stopTime``; libcosim's fixed-step algorithm with ``baseStepSize = step_size`` as OSP
    annotation; SSP 1.0 has no step-size attribute).

    The system has no connectors of its own by default: SSP 1.0 connects a system output by a
    Connection without ``endElement``, which fmpy requires and libcosim refuses ("No such node
    (<xmlattr>.endElement)"); with the system's name as ``endElement`` libcosim refuses it too
    ("No component named") and fmpy fails (UnboundLocalError). Both tools record the component
    connectors, so nothing is lost. ``system_outputs=True`` adds a system output per component
    output, in the form fmpy accepts (the SSP then no longer loads in libcosim).
    """
    system_name = name
    paths, mds, bindings, values, dest = _prepare(fmus, parameters, dest, maps, step_size, container=False)
    for prefix, uri in _NS.items():
        ET.register_namespace(prefix, uri)

    root = ET.Element(_q("ssd", "SystemStructureDescription"), {
        "version": "1.0", "name": system_name, "author": "gacpp project", "generationTool": "gacpp.fmu.packaging",
        "description": "GACPP knee-exoskeleton walking loop: gait pattern, controller and knee plant"})
    system = ET.SubElement(root, _q("ssd", "System"), {
        "name": system_name, "description": "pattern, controller and plant connected by the role contract"})
    units: dict[str, object] = {}
    exposed = _outputs(mds, bindings) if system_outputs else []
    if exposed:
        sc = ET.SubElement(system, _q("ssd", "Connectors"))
        for role, v, name in exposed:
            c = ET.SubElement(sc, _q("ssd", "Connector"), {"name": name, "kind": "output",
                                                           "description": f"{role}.{v.name}"})
            _typed(c, v, role=role)
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    for role in ROLES:
        _ssd_component(elements, role, mds[role], paths[role], bindings[role],
                       {name: value for (r, name), value in values.items() if r == role}, units)
    converted = _ssd_connections(system, bindings, exposed)
    if converted:
        logger.warning("the SSP converts units on the connections %s (ssc:LinearTransformation): libcosim and Ecos "
                       "apply it, fmpy.ssp does not and runs them unconverted", ", ".join(converted))
    if units:
        _ssd_units(root, units)
    de = ET.SubElement(root, _q("ssd", "DefaultExperiment"), {"startTime": "0.0", "stopTime": repr(float(stop_time))})
    ann = ET.SubElement(ET.SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"),
                        {"type": "com.opensimulationplatform"})
    ET.SubElement(ET.SubElement(ann, _q("osp", "Algorithm")), _q("osp", "FixedStepAlgorithm"),
                  {"baseStepSize": repr(float(step_size))})
    ET.indent(root)

    buf = io.BytesIO()
    ET.ElementTree(root).write(buf, encoding="UTF-8", xml_declaration=True)
    target = dest / f"{system_name}.ssp"
    with replacing(target) as part, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", buf.getvalue())
        for role in ROLES:
            z.write(paths[role], f"resources/{paths[role].name}")
    logger.info("wrote %s", target)
    return target


def _ssd_component(elements, role: str, md, path: Path, binding, mine: dict, units: dict) -> None:
    """One component of the SSD: its FMU under ``resources/``, a connector per input and output
    (typed like the variable), ``mine`` (``{name: value}``) as an inline parameter binding; the
    units its connectors use are added to ``units``."""
    comp = ET.SubElement(elements, _q("ssd", "Component"), {
        "name": role, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{path.name}",
        "implementation": "ModelExchange" if binding.interface == "me" else "CoSimulation",
        "description": f"{role}: {md.modelName}" + (f" ({md.description})" if md.description else "")})
    conns = ET.SubElement(comp, _q("ssd", "Connectors"))
    for v in md.modelVariables:
        if v.causality not in ("input", "output"):
            continue
        c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": v.name, "kind": v.causality})
        if v.description:
            c.set("description", v.description)
        _typed(c, v, role=role)
        u = variable_unit(v)
        if u is not None and u not in units:
            units[u] = _unit_definition(md, u)
    if mine:
        binding_el = ET.SubElement(ET.SubElement(comp, _q("ssd", "ParameterBindings")), _q("ssd", "ParameterBinding"))
        pset = ET.SubElement(ET.SubElement(binding_el, _q("ssd", "ParameterValues")), _q("ssv", "ParameterSet"),
                             {"version": "1.0", "name": "gacpp"})
        plist = ET.SubElement(pset, _q("ssv", "Parameters"))
        for name, value in mine.items():
            v = _variables(md)[name]
            _typed(ET.SubElement(plist, _q("ssv", "Parameter"), {"name": name}), v, "ssv", value, role)


def _ssd_connections(system, bindings: dict, exposed: list) -> list[str]:
    """The SSD's connections: those of the contract (with the unit conversion of a mapped port as
    a LinearTransformation), then one per system output of ``exposed``; the converting ones as
    ``src.out -> dst.in``."""
    converted = []
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    ports = {(role, p.variable.name): p for role, b in bindings.items() for p in b.ports.values()}
    for src, out, dst, inp in links_of(bindings):
        link = ET.SubElement(connections, _q("ssd", "Connection"), {
            "startElement": src, "startConnector": out, "endElement": dst, "endConnector": inp})
        factor, offset = _link_transformation(ports.get((src, out)), ports.get((dst, inp)))
        if (factor, offset) != (1.0, 0.0):
            ET.SubElement(link, _q("ssc", "LinearTransformation"), {"factor": repr(factor), "offset": repr(offset)})
            converted.append(f"{src}.{out} -> {dst}.{inp}")
    for role, v, name in exposed:
        ET.SubElement(connections, _q("ssd", "Connection"), {
            "startElement": role, "startConnector": v.name, "endConnector": name})
    return converted


def _ssd_units(root, units: dict) -> None:
    """The SSD's ``Units``: each unit by name with its base-unit exponents, factor and offset."""
    ue = ET.SubElement(root, _q("ssd", "Units"))
    for name in sorted(units):
        bu = ET.SubElement(ET.SubElement(ue, _q("ssc", "Unit"), {"name": name}), _q("ssc", "BaseUnit"))
        base = getattr(units[name], "baseUnit", None)
        if base is not None:
            for a in _BASE_UNIT:
                if getattr(base, a, 0):
                    bu.set(a, str(getattr(base, a)))
            if getattr(base, "factor", 1.0) not in (None, 1.0):
                bu.set("factor", repr(float(base.factor)))
            if getattr(base, "offset", 0.0) not in (None, 0.0):
                bu.set("offset", repr(float(base.offset)))


# ------------------------------------------------------------------------------------------------
# gacpp package: both formats of one system
# ------------------------------------------------------------------------------------------------
#: the formats :func:`package_system` writes
FORMATS = ("container", "ssp")


def package_system(fmus: dict, dest: str | Path, *, maps: dict | None = None, parameters: dict | None = None,
                   name: str = CONTAINER_NAME, formats=FORMATS, stop_time: float = STOP_TIME,
                   step_size: float = STEP_SIZE) -> dict[str, Path | str]:
    """Write the system of ``fmus`` (``{role: FMU}``) as a container FMU and an SSP into ``dest``:
    ``{format: path}``, or ``{format: reason}`` for a format that cannot hold the system (a Model
    Exchange plant or a unit conversion in fmpy's container; ContractError from both when a role
    cannot be filled at all). What ``gacpp package`` and ``gacpp build`` write.

    ``parameters`` (``{role: {name: value}}``) are baked into copies of the project's FMUs
    (:mod:`gacpp.fmu.bake`), so that the packaged FMUs' own start values are the system's and no
    tool has to apply a parameter set; those of an FMU made elsewhere stay in the SSP's parameter
    set and the container's parameters. The tools run the system Jacobi-style, one sample later
    than the contract's order: :func:`_jacobi_sample` adds the parameter that takes it in."""
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"formats {unknown}: expected some of {FORMATS}")
    paths = role_paths(fmus)
    mds = _read(paths)
    parameters = _jacobi_sample(mds, paths, parameters)
    values = _parameter_values(parameters, mds)  # refuses a name that is not a parameter, before anything is written
    out: dict[str, Path | str] = {}
    builders = {"container": build_container, "ssp": build_ssp}
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    # every format is written into a staging folder inside dest and moved into place only when
    # none failed, so that an error leaves no package of this call behind
    with tempfile.TemporaryDirectory(prefix="gacpp-package-") as tmp, \
            tempfile.TemporaryDirectory(prefix=".gacpp-package-", dir=dest) as stage:
        baked, rest = _bake(paths, values, Path(tmp))
        for fmt in formats:
            try:
                out[fmt] = builders[fmt](baked, stage, parameters=rest, maps=maps, stop_time=stop_time,
                                         step_size=step_size, name=name)
            except PackagingError as exc:
                if len(formats) == 1:
                    raise
                out[fmt] = str(exc)
        for fmt, staged in out.items():
            if isinstance(staged, Path):
                out[fmt] = dest / staged.name
                staged.replace(out[fmt])
    return out


def _has_parameter(md, name: str) -> bool:
    return any(v.name == name and v.causality == "parameter" for v in md.modelVariables)


def _jacobi_sample(mds: dict, paths: dict[str, Path], parameters: dict | None) -> dict:
    """The parameters that take the Jacobi tools' sample of transport delay into the system:
    the project's plant turns its own one-sample delay effect off (the coupling is that delay,
    and the loop is then ``gacpp simulate``'s); with any other plant, the controller designs for
    one sample of delay (``loop_delay = 1``). A value the caller gives for either is kept."""
    out = {role: dict(values) for role, values in (parameters or {}).items()}
    plant, controller = out.setdefault("plant", {}), out.setdefault("controller", {})
    if "delay" in plant or "loop_delay" in controller:
        return out
    if _has_parameter(mds["plant"], "delay") and can_bake(paths["plant"]):
        plant["delay"] = 0
    elif _has_parameter(mds["controller"], "loop_delay"):
        controller["loop_delay"] = 1
    else:
        logger.warning("the packaged system has one more sample of delay than gacpp simulate: neither its plant nor "
                       "its controller has a parameter that takes it in")
    return out


def _bake(paths: dict[str, Path], values: dict, tmp: Path) -> tuple[dict[str, Path], dict]:
    """The role FMUs with the parameters baked where they can be (a copy under ``tmp``, same file
    name), and the parameters left for the SSP's parameter set: ``({role: path}, {role: {name: value}})``."""
    baked, rest = dict(paths), {}
    for role in ROLES:
        mine = {name: v for (r, name), v in values.items() if r == role}
        if not mine:
            continue
        if can_bake(paths[role]):
            baked[role] = bake_start_values(paths[role], mine, tmp / role / paths[role].name)
        else:
            logger.warning("%s FMU %s: its parameters %s go into the SSP's parameter set, which a tool may skip "
                           "(it holds its start values in its binary)", role, paths[role].name, sorted(mine))
            rest[role] = mine
    return baked, rest
