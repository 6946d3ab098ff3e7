"""Binding a spec to FMUs: its parameters checked against the model descriptions and typed.

:func:`load_spec` reads a spec file and binds it; :func:`bind` binds a parsed spec: every fixed
and varied parameter must be a parameter of its role's FMU, values are coerced by
:func:`gacpp.cosim.params.coerce_variable` (the project's one parameter coercion), ``"all"``
lists become the codes the FMU documents, and ``rel`` ranges get the FMU's start value.
"""

from __future__ import annotations

import math
from pathlib import Path

from gacpp.core.paper import TAU_MAX
from gacpp.cosim.binding import bind_role
from gacpp.cosim.hosting import load_model_description
from gacpp.cosim.params import choice_codes, coerce_variable
from gacpp.cosim.roles import ROLES, default_fmus
from gacpp.errors import ContractError, FmuError
from gacpp.study.sweep.spec import FMU_SETS, SweepSpec, Varied, parse_spec

__all__ = ["load_spec", "bind", "set_paths"]


def load_spec(path: str | Path, *, build_dir: str | Path = "build", fmus: dict | None = None) -> SweepSpec:
    """Read a spec file and bind it to the FMUs: ``fmus`` (role -> path) overrides the spec's
    ``[fmus]``; roles named by neither are the project's FMUs in ``build_dir`` of the spec's set
    (``fmus = "native"``: the C FMUs; else the pythonfmu FMUs; the command line builds them first).
    FileNotFoundError for a missing file, ValueError naming the key otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep spec not found: {path}")
    spec = parse_spec(path.read_text(encoding="utf-8"), source=str(path), base_dir=path.parent)
    return bind(spec, build_dir=build_dir, fmus=fmus)


class _Parameters:
    """The parameters of the roles' FMUs, for the messages of one spec."""

    def __init__(self, spec: SweepSpec, paths: dict):
        self.source, self.paths = spec.source, paths
        try:
            self.mds = {r: load_model_description(paths[r], r) for r in ROLES}
        except FmuError as exc:
            raise ValueError(f"{spec.source}: {exc}") from None
        self.variables = {r: {v.name: v for v in self.mds[r].modelVariables} for r in ROLES}

    def var(self, key: str, where: str):
        """The FMU variable of ``role.name``; ValueError unless it is a parameter."""
        role, name = key.split(".", 1)
        v = self.variables[role].get(name)
        if v is None or v.causality != "parameter":
            known = ", ".join(x.name for x in self.mds[role].modelVariables if x.causality == "parameter")
            what = "has no parameter" if v is None else f"has {name!r} as a variable of causality {v.causality}, not"
            raise ValueError(f"{self.source}: {where}.{key}: the {role} FMU {self.paths[role].name} {what} "
                             f"{'a parameter' if v is not None else repr(name)}; known: {known}")
        return v

    def resolve(self, key: str, value, where: str):
        """``value`` as the FMU value of ``role.name``."""
        try:
            return coerce_variable(self.var(key, where), value, key)
        except ValueError as exc:
            raise ValueError(f"{self.source}: {where}.{key}: {exc}") from None


def set_paths(name: str, build_dir: str | Path) -> dict[str, Path]:
    """``{role: build_dir/<model>.fmu}`` of the FMU set ``name`` (:data:`FMU_SETS`)."""
    if name not in FMU_SETS:
        raise ValueError(f"FMU set {name!r}: expected one of {list(FMU_SETS)}")
    return {role: Path(build_dir) / f"{model}.fmu" for role, model in FMU_SETS[name].items()}


def _fmu_paths(spec: SweepSpec, build_dir: str | Path, fmus: dict | None) -> dict:
    paths = {**spec.fmu_paths, **{r: Path(p) for r, p in (fmus or {}).items()}}
    defaults = set_paths(spec.fmu_set, build_dir) if spec.fmu_set != "python" else default_fmus(build_dir)
    for r, p in defaults.items():
        paths.setdefault(r, p)
    for r, p in paths.items():
        if not p.is_file():
            hint = (f" (fmus = {spec.fmu_set!r}: the project's C FMUs, which gacpp build makes when a C compiler is "
                    "present)" if spec.fmu_set == "native" and p == defaults.get(r) else "")
            raise FileNotFoundError(f"{spec.source}: the {r} FMU is not found: {p}{hint}")
    return paths


def _bind_values(v: Varied, fv, params: _Parameters, source: str) -> None:
    """A value list: ``"all"`` expanded to the FMU's codes; ``codes`` the FMU values."""
    if v.values == ("all",):
        codes = list(choice_codes(fv.description))
        if fv.type == "Boolean":
            codes = [False, True]
        if not codes:
            raise ValueError(f"{source}: vary.{v.key}: \"all\" needs a parameter whose description "
                             f"lists its codes (like mode), or a Boolean; give the values instead")
        v.values = tuple(codes)
    v.codes = tuple(params.resolve(v.key, x, "vary") for x in v.values)


def _bind_range(v: Varied, fv, source: str) -> None:
    """A range: integer or not by the FMU's type; a ``rel`` range around the FMU's start value."""
    if fv.type not in ("Real", "Integer"):
        raise ValueError(f"{source}: vary.{v.key}: a range needs a Real or Integer parameter; "
                         f"{v.key} is {fv.type}: give values = [...]")
    if v.integer is None:
        v.integer = fv.type == "Integer"
    elif fv.type == "Integer" and not v.integer:
        raise ValueError(f"{source}: vary.{v.key}: the parameter is an Integer; drop integer = false")
    if v.rel is not None and v.nominal is None:
        try:
            v.nominal = float(fv.start)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: vary.{v.key}: the FMU gives no numeric start value; "
                             "give nominal = ...") from None
        v.lo, v.hi = sorted((v.nominal * (1 - v.rel), v.nominal * (1 + v.rel)))
    if v.integer and math.floor(v.hi + 1e-9) < math.ceil(v.lo - 1e-9):
        raise ValueError(f"{source}: vary.{v.key}: no integer lies in [{v.lo}, {v.hi}]")


def bind(spec: SweepSpec, *, build_dir: str | Path = "build", fmus: dict | None = None) -> SweepSpec:
    """Check the spec's parameters against the FMUs' model descriptions and type them."""
    paths = _fmu_paths(spec, build_dir, fmus)
    params = _Parameters(spec, paths)
    for role in ROLES:  # the contract with the spec's maps, before any run (every run would fail alike)
        problems = bind_role(params.mds[role], role, spec.maps.get(role)).problems
        if problems:
            raise ContractError(f"{spec.source}: the {role} FMU {paths[role].name}", problems)
    fixed_params: dict = {r: {} for r in ROLES}
    for key, value in spec.fixed.items():
        params.var(key, "fixed")
        fixed_params[key.split(".", 1)[0]][key.split(".", 1)[1]] = params.resolve(key, value, "fixed")
    for v in spec.varied:
        fv = params.var(v.key, "vary")
        if v.kind == "values":
            _bind_values(v, fv, params, spec.source)
        else:
            _bind_range(v, fv, spec.source)
    tv = params.variables["controller"].get("tau_max")
    try:
        spec.tau_max_default = float(tv.start) if tv is not None and tv.start is not None else TAU_MAX
    except ValueError:
        spec.tau_max_default = TAU_MAX
    spec.fmus = {r: paths[r] for r in ROLES}
    spec.fixed_params = fixed_params
    spec.bound = True
    spec.samples()  # sampling errors (runs vs. combinations, grid levels) now, before anything runs
    return spec
