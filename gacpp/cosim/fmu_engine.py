"""The FMU engine of ``gacpp simulate``: the walking loop of three FMUs under :mod:`gacpp.cosim.master`.

By default the roles are filled by the project's FMUs in ``build/``
(:func:`gacpp.cosim.roles.default_fmus`; this engine never builds them, the command line does);
any role can be given another FMU that meets the role contract. ``--controller MODE`` and
``--scenario NAME`` set the project FMUs' ``mode`` and ``scenario`` parameters (an FMU without
such a parameter is left as it is); ``--set ROLE.NAME=VALUE`` sets any FMU parameter, converted
once by :func:`gacpp.cosim.params.coerce_variable` (Integer parameters whose description lists
codes, ``0 = paper, 1 = dc``, also accept the names).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from gacpp.core.paper import TAU_MAX
from gacpp.cosim.binding import HOST_OPTIONS
from gacpp.cosim.hosting import load_model_description
from gacpp.cosim.master import CoSimulation
from gacpp.cosim.metrics import summarize
from gacpp.cosim.params import coerce_variable, parse_assignment
from gacpp.cosim.results import Result
from gacpp.cosim.roles import ROLES, default_fmus
from gacpp.errors import FmuError

__all__ = ["DEFAULT_BUILD", "run_cosimulation", "resolve_parameters", "FmuError"]

logger = logging.getLogger(__name__)

DEFAULT_BUILD = Path("build")


def resolve_parameters(fmus: dict[str, Path], sets, *, mode: str | None = None, scenario: str | None = None) -> dict:
    """``{role: {name: value}}`` from --controller/--scenario and ``ROLE.NAME=VALUE`` strings,
    checked against the FMUs' model descriptions (ValueError naming the role and parameter)."""
    mds = {role: load_model_description(path, role) for role, path in fmus.items()}
    params: dict[str, dict] = {r: {} for r in ROLES}
    implicit = []
    if mode is not None:
        implicit.append(("controller", "mode", mode))
    if scenario is not None:
        implicit.append(("plant", "scenario", scenario))
    for role, name, text in implicit:
        var = next((v for v in mds[role].modelVariables if v.name == name and v.causality == "parameter"), None)
        if var is not None:
            params[role][name] = coerce_variable(var, text, f"{role}.{name}")
    for text in sets:
        role, name, value = parse_assignment(text)
        var = next((v for v in mds[role].modelVariables if v.name == name), None)
        if var is None and name in HOST_OPTIONS:  # the host's (gacpp.cosim.binding), typed by the master
            params[role][name] = value
            continue
        if var is None:
            known = ", ".join(v.name for v in mds[role].modelVariables if v.causality == "parameter")
            raise ValueError(f"the {role} FMU {fmus[role].name} has no parameter {name!r}; known: {known} "
                             f"(host options: {', '.join(HOST_OPTIONS)})")
        if var.causality != "parameter":
            raise ValueError(f"{role}.{name} has causality {var.causality}; only parameters can be set")
        params[role][name] = coerce_variable(var, value, f"{role}.{name}")
    _preview_follows_ts(params, mds)
    return params


def _preview_follows_ts(params: dict, mds: dict) -> None:
    """The pattern's ``theta_ref_preview`` looks two controller samples ahead (``preview_s`` =
    2 Ts, as the in-process engine's): a ``controller.Ts`` set without ``pattern.preview_s``
    sets it too, or with Ts = 2 ms the preview would be one sample ahead."""
    ts = params["controller"].get("Ts")
    has_preview = any(v.name == "preview_s" and v.causality == "parameter" for v in mds["pattern"].modelVariables)
    if ts is not None and has_preview and "preview_s" not in params["pattern"]:
        params["pattern"]["preview_s"] = 2.0 * float(ts)


def run_cosimulation(
    *,
    mode: str | None = "gacpp",
    scenario: str | None = "walkon",
    duration: float = 10.0,
    sets=(),
    fmus: dict[str, str | Path] | None = None,
    maps: dict[str, dict[str, str]] | None = None,
    build_dir: str | Path = DEFAULT_BUILD,
    master: str = "gauss-seidel",
    step_size: float | None = None,
    progress=None,
) -> Result:
    """Run the walking loop of FMUs and summarise it like the in-process engine.

    ``maps``: ``{role: {contract name: FMU variable}}`` for FMUs whose variables have other names
    (``{"plant": {"theta": "inertia.phi"}}``); result columns keep the contract's names."""
    paths = default_fmus(build_dir)
    paths.update({r: Path(p) for r, p in (fmus or {}).items()})
    params = resolve_parameters(paths, sets, mode=mode, scenario=scenario)
    cosim = CoSimulation(paths, params, maps=maps, step_size=step_size, master=master)
    data, units, info = cosim.run(duration, progress=progress)
    tau_max = float(params["controller"].get("tau_max", _start(cosim, "controller", "tau_max", TAU_MAX)))
    summary = summarize(data, cosim.h, tau_max) if len(data["time"]) else {"stable": False}
    if info["error"]:
        summary["stable"] = False
        summary["error"] = info["error"]
    wall = info["wall_s"]
    summary.update({
        "engine": "fmu",
        "master": master,
        "mode": mode,
        "scenario": scenario,
        "duration_s": duration,
        "Ts": cosim.h,
        "tau_max": tau_max,
        "wall_s": wall,
        "realtime_factor": (len(data["time"]) * cosim.h / wall) if wall > 0 else math.inf,
        "master_loop": info["loop"],  # "c" (gacpp/cosim/csrc/cosim_steps.c) or "python" (no C compiler)
    })
    config = {"engine": "fmu", "master": master, "step_size": cosim.h, "duration": duration,
              "fmus": {r: str(p) for r, p in paths.items()}, "parameters": params,
              "maps": {r: m for r, m in cosim.maps.items() if m},
              "notes": {r: b.notes for r, b in cosim.bindings.items() if b.notes}}
    return Result(data=data, units=units, summary=summary, config=config)


def _start(cosim: CoSimulation, role: str, name: str, default: float) -> float:
    v = next((v for v in cosim.mds[role].modelVariables if v.name == name), None)
    try:
        return float(v.start) if v is not None and v.start is not None else default
    except ValueError:
        return default

