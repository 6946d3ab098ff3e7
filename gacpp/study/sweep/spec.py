"""The spec of a sweep: TOML parsing and checking (no FMU needed), sampling and the run plan.

:func:`parse_spec` turns a spec's text into a :class:`SweepSpec`; :meth:`SweepSpec.samples`
draws the run inputs; :meth:`SweepSpec.plan` (once :func:`gacpp.study.sweep.bind` has typed the
parameters against the FMUs) gives every :class:`Run` with its deterministic id.  The spec's
keys are described in :mod:`gacpp.study.sweep`.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from gacpp.core.paper import TABLE2, TAU_MAX
from gacpp.cosim.binding import parse_map
from gacpp.cosim.roles import FMU_SETS, ROLES

__all__ = ["METHODS", "FMU_SETS", "METRICS", "DEFAULT_METRICS", "FAILURE_DEFAULTS", "Varied", "Run", "SweepSpec",
           "parse_spec"]

METHODS = ("grid", "lhs", "montecarlo")
_METHOD_ALIASES = {"grid": "grid", "lhs": "lhs", "latin-hypercube": "lhs", "latin_hypercube": "lhs",
                   "montecarlo": "montecarlo", "monte-carlo": "montecarlo", "monte_carlo": "montecarlo",
                   "mc": "montecarlo"}
#: scalar metrics of :func:`gacpp.cosim.metrics.summarize` a spec may ask for
METRICS = ("rms_error_deg", "max_abs_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index",
           "max_phase_chatter", "stable")
DEFAULT_METRICS = METRICS
FAILURE_DEFAULTS = {"max_error_deg": 20.0, "max_saturation_fraction": 0.05, "max_phase_chatter": 0.1}

_TOP_KEYS = {"name", "description", "duration", "master", "step_size", "metrics", "fmus", "map", "fixed", "vary",
             "sampling", "failure", "report"}
_VARY_KEYS = {"min", "max", "scale", "levels", "integer", "rel", "nominal", "table2", "values", "draw"}


@dataclass
class Varied:
    """One varied parameter: a numeric range (``lo``..``hi``) or a list of ``values``."""

    key: str                        # "role.name"
    kind: str                       # "range" or "values"
    lo: float | None = None
    hi: float | None = None
    scale: str = "linear"           # or "log"
    integer: bool | None = None     # None: decided by the FMU variable's type
    levels: int | None = None
    values: tuple = ()              # as written in the spec (shown in the table)
    draw: bool = False
    rel: float | None = None        # lo/hi from the FMU start value +- rel (set when bound)
    nominal: float | None = None
    table2: bool = False
    codes: tuple = ()               # FMU values of ``values`` (set when bound)

    @property
    def role(self) -> str:
        return self.key.split(".", 1)[0]

    @property
    def name(self) -> str:
        return self.key.split(".", 1)[1]

    def crossed(self, method: str) -> bool:
        return self.kind == "values" and (method == "grid" or not self.draw)

    def value(self, u: float):
        """The range value at ``u`` in [0, 1)."""
        lo, hi = self.lo, self.hi
        if self.integer:
            lo_i, hi_i = math.ceil(lo - 1e-9), math.floor(hi + 1e-9)
            return int(min(hi_i, lo_i + math.floor(u * (hi_i - lo_i + 1))))
        if self.scale == "log":
            return float(lo * (hi / lo) ** u)
        return float(lo + u * (hi - lo))

    def grid(self, levels: int) -> list:
        import numpy as np

        if self.integer:
            lo_i, hi_i = math.ceil(self.lo - 1e-9), math.floor(self.hi + 1e-9)
            pts = np.linspace(lo_i, hi_i, min(levels, hi_i - lo_i + 1))
            return sorted({int(round(p)) for p in pts})
        pts = np.geomspace(self.lo, self.hi, levels) if self.scale == "log" else np.linspace(self.lo, self.hi, levels)
        return [float(p) for p in pts]

    def normalized(self) -> dict:
        if self.kind == "values":
            return {"key": self.key, "values": [v for v in self.values], "draw": self.draw}
        return {"key": self.key, "min": self.lo, "max": self.hi, "scale": self.scale, "integer": bool(self.integer),
                "levels": self.levels}


@dataclass(frozen=True)
class Run:
    index: int
    run_id: str
    inputs: dict        # column -> value shown in the table
    params: dict        # {role: {name: FMU value}}
    tau_max: float


@dataclass
class SweepSpec:
    """A parsed spec; :func:`~gacpp.study.sweep.load_spec` also binds it to FMUs (``fmus``,
    typed parameters)."""

    duration: float
    runs: int | None
    method: str = "montecarlo"
    seed: int = 0
    levels: int | None = None
    name: str = "sweep"
    description: str = ""
    master: str = "gauss-seidel"
    step_size: float | None = None
    metrics: tuple = DEFAULT_METRICS
    fmu_set: str = "python"                            # the project's FMUs of the roles not in fmu_paths
    fmu_paths: dict = field(default_factory=dict)      # role -> Path as given (resolved to the spec's folder)
    maps: dict = field(default_factory=dict)           # {role: {contract name: FMU variable}} ([map.ROLE])
    fixed: dict = field(default_factory=dict)          # "role.name" -> value as written
    varied: list = field(default_factory=list)
    failure: dict = field(default_factory=lambda: dict(FAILURE_DEFAULTS))
    report: dict = field(default_factory=dict)
    source: str = "<spec>"
    # set by bind()
    fmus: dict = field(default_factory=dict)           # role -> Path
    fixed_params: dict = field(default_factory=dict)   # {role: {name: FMU value}}
    tau_max_default: float = TAU_MAX
    bound: bool = False

    # ---------------------------------------------------------------------------------------------
    def normalized(self) -> dict:
        """Everything that decides the runs and the table (not the name or the report)."""
        return {"duration": self.duration, "master": self.master, "step_size": self.step_size,
                **({"map": {r: dict(m) for r, m in self.maps.items() if m}} if any(self.maps.values()) else {}),
                "metrics": list(self.metrics), "failure": dict(sorted(self.failure.items())),
                "fixed": dict(self.fixed),
                "vary": [v.normalized() for v in self.varied],
                "sampling": {"method": self.method, "seed": self.seed, "runs": self.runs, "levels": self.levels}}

    def input_columns(self) -> list[str]:
        return [v.key for v in self.varied] + [k for k in self.fixed if k not in {v.key for v in self.varied}]

    def columns(self) -> list[str]:
        return ["run_id", "index", *self.input_columns(), *self.metrics, "error"]

    # ---------------------------------------------------------------------------------------------
    def samples(self) -> list[dict]:
        """The run inputs ``[{key: value shown}]`` in run order, without FMUs (unbound: the
        ranges of ``rel``/``table2`` parameters must be known, and integer ranges follow the
        spec's ``integer``)."""
        for v in self.varied:
            if v.kind == "range" and (v.lo is None or v.hi is None):
                raise ValueError(f"{self.source}: vary.{v.key}: its range needs the FMU (bind the spec first)")
        if self.method == "grid":
            return self._grid_samples()
        return self._drawn_samples()

    def _grid_samples(self) -> list[dict]:
        """Every point of the product of the ranges' levels and the value lists."""
        axes = []
        for v in self.varied:
            if v.kind == "values":
                axes.append(list(range(len(v.values))))
            else:
                n = v.levels or self.levels
                if not n:
                    raise ValueError(f"{self.source}: sampling.levels (or vary.{v.key}.levels) is needed for a grid")
                axes.append(v.grid(n))
        points = list(itertools.product(*axes)) if axes else [()]
        if self.runs is not None and self.runs != len(points):
            raise ValueError(f"{self.source}: sampling.runs = {self.runs}, but the grid has {len(points)} points "
                             "(omit runs for a grid, or give that number)")
        out = []
        for pt in points:
            row = {}
            for v, x in zip(self.varied, pt):
                row[v.key] = v.values[x] if v.kind == "values" else x
            out.append(row)
        return out

    def _drawn_samples(self) -> list[dict]:
        """``runs / combinations`` samples (Latin hypercube or Monte Carlo), each crossed with
        every combination of the value lists that are not drawn."""
        crossed = [v for v in self.varied if v.crossed(self.method)]
        combos = list(itertools.product(*[range(len(v.values)) for v in crossed]))
        if self.runs is None:
            raise ValueError(f"{self.source}: sampling.runs is missing (the number of runs of a {self.method} sweep)")
        n_combo = len(combos)
        if self.runs % n_combo:
            raise ValueError(f"{self.source}: sampling.runs = {self.runs} is not a multiple of the {n_combo} "
                             f"combinations of the value lists ({', '.join(v.key for v in crossed)}); every sample "
                             "runs once per combination")
        n = self.runs // n_combo
        drawn = [v for v in self.varied if not v.crossed(self.method)]
        u = self._unit_samples(n, len(drawn))
        out = []
        for i in range(n):
            base = {}
            for j, v in enumerate(drawn):
                uj = float(u[i, j])
                base[v.key] = v.values[min(int(uj * len(v.values)), len(v.values) - 1)] if v.kind == "values" \
                    else v.value(uj)
            for combo in combos:
                row = dict(base)
                for v, x in zip(crossed, combo):
                    row[v.key] = v.values[x]
                out.append({v.key: row[v.key] for v in self.varied})
        return out

    def _unit_samples(self, n: int, d: int):
        """``n`` points in the unit cube of dimension ``d`` (array ``(n, d)``) by the method."""
        import numpy as np

        if d == 0:
            return np.zeros((n, 0))
        if self.method == "lhs":
            from scipy.stats import qmc

            try:
                lhs = qmc.LatinHypercube(d=d, rng=np.random.default_rng(self.seed))
            except TypeError:  # scipy < 1.15 calls it seed
                lhs = qmc.LatinHypercube(d=d, seed=np.random.default_rng(self.seed))
            return lhs.random(n)
        return np.random.default_rng(self.seed).random((n, d))

    def plan(self) -> list[Run]:
        """Every run of the sweep, in order, with its deterministic id (needs :func:`load_spec`)."""
        if not self.bound:
            raise ValueError("the spec is not bound to FMUs; use load_spec()")
        samples = self.samples()
        width = max(5, len(str(max(len(samples) - 1, 0))))
        codes = {v.key: dict(zip(v.values, v.codes)) for v in self.varied if v.kind == "values"}
        runs = []
        for i, row in enumerate(samples):
            params = {r: dict(p) for r, p in self.fixed_params.items()}
            for key, shown in row.items():
                role, name = key.split(".", 1)
                params.setdefault(role, {})[name] = codes[key][shown] if key in codes else shown
            tau_max = float(params.get("controller", {}).get("tau_max", self.tau_max_default))
            ident = json.dumps({"params": {r: dict(sorted(p.items())) for r, p in sorted(params.items())},
                                "duration": self.duration, "master": self.master, "step_size": self.step_size},
                               sort_keys=True)
            digest = hashlib.sha1(ident.encode()).hexdigest()[:8]
            runs.append(Run(i, f"{i:0{width}d}-{digest}", {**row, **self.fixed}, params, tau_max))
        return runs


# =================================================================================================
# parsing
# =================================================================================================
def _num(where: str, x, *, positive: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ValueError(f"{where}: expected a finite number, got {x!r}")
    if positive and not x > 0:
        raise ValueError(f"{where}: expected a number > 0, got {x!r}")
    return float(x)


def _flatten(section: dict, where: str, source: str) -> dict:
    """``{"plant": {"J": ...}, "controller.mode": ...}`` -> ``{"plant.J": ..., "controller.mode": ...}``."""
    if not isinstance(section, dict):
        raise ValueError(f"{source}: [{where}] must be a table")
    out = {}
    for key, value in section.items():
        if key in ROLES:
            if not isinstance(value, dict):
                raise ValueError(f"{source}: {where}.{key}: expected a table of parameters of the {key} role")
            for name, v in value.items():
                out[f"{key}.{name}"] = v
        elif "." in key:
            role = key.split(".", 1)[0]
            if role not in ROLES:
                raise ValueError(f"{source}: {where}.{key}: role {role!r} is not one of {ROLES}")
            out[key] = value
        else:
            raise ValueError(f"{source}: {where}.{key}: expected ROLE.NAME (role one of {ROLES}) or a "
                             f"[{where}.ROLE] table")
    return out


def _parse_varied(key: str, spec, source: str) -> Varied:
    where = f"{source}: vary.{key}"
    if isinstance(spec, list):
        spec = {"values": spec}
    if not isinstance(spec, dict):
        raise ValueError(f"{where}: expected a table such as {{ min = 1, max = 2 }}, {{ rel = 0.2 }}, "
                         f"{{ values = [...] }} or a list, got {spec!r}")
    unknown = set(spec) - _VARY_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(_VARY_KEYS)}")
    if "values" in spec:
        return _parse_values(key, spec, where)
    return _parse_range(key, spec, where)


def _parse_values(key: str, spec: dict, where: str) -> Varied:
    """A list of values: ``{ values = [...] | "all", draw = false }``."""
    extra = set(spec) - {"values", "draw"}
    if extra:
        raise ValueError(f"{where}: 'values' cannot be combined with {sorted(extra)}")
    values = spec["values"]
    if values == "all":
        values = ("all",)
    elif not isinstance(values, list) or not values:
        raise ValueError(f"{where}.values: expected a non-empty list or \"all\", got {values!r}")
    for x in values:
        if isinstance(x, (dict, list)):
            raise ValueError(f"{where}.values: expected numbers, strings or booleans, got {x!r}")
    if len(set(map(repr, values))) != len(values):
        raise ValueError(f"{where}.values: a value is listed twice")
    draw = spec.get("draw", False)
    if not isinstance(draw, bool):
        raise ValueError(f"{where}.draw: expected true or false")
    return Varied(key, "values", values=tuple(values), draw=draw)


def _parse_range(key: str, spec: dict, where: str) -> Varied:
    """A numeric range: ``min``/``max``, ``rel`` (with ``nominal``) or ``table2``, and its options."""
    v = Varied(key, "range")
    forms = [k for k in ("min", "rel", "table2") if k in spec]
    if "max" in spec and "min" not in spec:
        raise ValueError(f"{where}: 'max' without 'min'")
    if len(forms) != 1:
        raise ValueError(f"{where}: give exactly one of min/max, rel (with optional nominal) or table2 = true")
    if "min" in spec:
        _range_min_max(v, spec, where)
    elif "rel" in spec:
        _range_rel(v, spec, where)
    else:
        _range_table2(v, spec, where)
    if "nominal" in spec and "rel" not in spec:
        raise ValueError(f"{where}: 'nominal' needs 'rel'")
    scale = spec.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise ValueError(f"{where}.scale: expected \"linear\" or \"log\", got {scale!r}")
    v.scale = scale
    if "integer" in spec:
        if not isinstance(spec["integer"], bool):
            raise ValueError(f"{where}.integer: expected true or false")
        v.integer = spec["integer"]
    if "levels" in spec:
        lv = spec["levels"]
        if isinstance(lv, bool) or not isinstance(lv, int) or lv < 1:
            raise ValueError(f"{where}.levels: expected an integer >= 1, got {lv!r}")
        v.levels = lv
    if "draw" in spec:
        raise ValueError(f"{where}: 'draw' applies to value lists only")
    if v.scale == "log" and v.lo is not None and v.lo <= 0:
        raise ValueError(f"{where}: a log scale needs min > 0")
    return v


def _range_min_max(v: Varied, spec: dict, where: str) -> None:
    if "max" not in spec:
        raise ValueError(f"{where}: 'min' without 'max'")
    v.lo, v.hi = _num(f"{where}.min", spec["min"]), _num(f"{where}.max", spec["max"])
    if not v.lo < v.hi:
        raise ValueError(f"{where}: min ({spec['min']}) must be below max ({spec['max']})")


def _range_rel(v: Varied, spec: dict, where: str) -> None:
    v.rel = _num(f"{where}.rel", spec["rel"], positive=True)
    if v.rel >= 1:
        raise ValueError(f"{where}.rel: expected a fraction below 1 (0.2 is +-20 %), got {spec['rel']!r}")
    if "nominal" in spec:
        v.nominal = _num(f"{where}.nominal", spec["nominal"])
        v.lo, v.hi = sorted((v.nominal * (1 - v.rel), v.nominal * (1 + v.rel)))


def _range_table2(v: Varied, spec: dict, where: str) -> None:
    if spec["table2"] is not True:
        raise ValueError(f"{where}.table2: expected true")
    v.table2 = True
    m = re.fullmatch(r"([JB])_(stance|swing)", v.name)
    if not m:
        raise ValueError(f"{where}: table2 = true works for J_stance, B_stance, J_swing and B_swing only")
    _mean, hi, lo = TABLE2[m.group(2)][m.group(1)]
    v.lo, v.hi = float(lo), float(hi)


def _load_toml(text: str, source: str) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from None


def _parse_sampling(data: dict, source: str) -> tuple[dict, str]:
    """The ``[sampling]`` table, checked, and the method's canonical name."""
    samp = data.get("sampling", {})
    if not isinstance(samp, dict):
        raise ValueError(f"{source}: [sampling] must be a table")
    bad = set(samp) - {"method", "seed", "runs", "levels"}
    if bad:
        raise ValueError(f"{source}: sampling: unknown key(s) {sorted(bad)}; known: method, seed, runs, levels")
    method = _METHOD_ALIASES.get(str(samp.get("method", "montecarlo")).lower())
    if method is None:
        raise ValueError(f"{source}: sampling.method = {samp.get('method')!r}: expected one of {METHODS}")
    for k in ("seed", "runs", "levels"):
        x = samp.get(k)
        if x is not None and (isinstance(x, bool) or not isinstance(x, int) or x < (0 if k == "seed" else 1)):
            raise ValueError(f"{source}: sampling.{k}: expected an integer >= {0 if k == 'seed' else 1}, got {x!r}")
    return samp, method


def _parse_run_settings(data: dict, source: str) -> tuple[str, float | None, list]:
    """``master``, ``step_size`` and ``metrics``."""
    master = data.get("master", "gauss-seidel")
    if master not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"{source}: master = {master!r}: expected \"gauss-seidel\" or \"jacobi\"")
    step = data.get("step_size")
    if step is not None:
        step = _num(f"{source}: step_size", step, positive=True)
    metrics = data.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not metrics:
        raise ValueError(f"{source}: metrics: expected a non-empty list of names from {METRICS}")
    for m in metrics:
        if m not in METRICS:
            raise ValueError(f"{source}: metrics: unknown metric {m!r}; known: {', '.join(METRICS)}")
    if len(set(metrics)) != len(metrics):
        raise ValueError(f"{source}: metrics: a metric is listed twice")
    return master, step, metrics


def _parse_fmus(data: dict, source: str, base: Path) -> tuple[str, dict]:
    """``(set, {role: path})``: ``fmus = "native"`` or ``"python"`` names a set of the project's
    FMUs; a ``[fmus]`` table gives paths per role (the other roles: the python set)."""
    fmus_sec = data.get("fmus", {})
    if isinstance(fmus_sec, str):
        if fmus_sec not in FMU_SETS:
            raise ValueError(f"{source}: fmus = {fmus_sec!r}: expected one of {list(FMU_SETS)} (a set of the "
                             "project's FMUs) or a [fmus] table of role = path")
        return fmus_sec, {}
    if not isinstance(fmus_sec, dict):
        raise ValueError(f"{source}: fmus must be \"native\", \"python\" or a [fmus] table of role = path")
    fmu_paths = {}
    for role, p in fmus_sec.items():
        if role not in ROLES:
            raise ValueError(f"{source}: fmus.{role}: role is not one of {ROLES}")
        if not isinstance(p, str):
            raise ValueError(f"{source}: fmus.{role}: expected a path")
        fmu_paths[role] = (base / p) if not Path(p).is_absolute() else Path(p)
    return "python", fmu_paths


def _parse_parameters(data: dict, source: str) -> tuple[dict, list[Varied]]:
    """``[fixed]`` (``{"role.name": value}``) and ``[vary]`` (the :class:`Varied`)."""
    fixed = _flatten(data.get("fixed", {}), "fixed", source)
    for k, x in fixed.items():
        if isinstance(x, (dict, list)):
            raise ValueError(f"{source}: fixed.{k}: expected a number, string or boolean, got {x!r}")
    vary = _flatten(data.get("vary", {}), "vary", source)
    varied = [_parse_varied(k, x, source) for k, x in vary.items()]
    both = set(fixed) & set(vary)
    if both:
        raise ValueError(f"{source}: {sorted(both)[0]} is both fixed and varied")
    return fixed, varied


def _parse_failure(data: dict, source: str) -> dict:
    fail = data.get("failure", {})
    if not isinstance(fail, dict):
        raise ValueError(f"{source}: [failure] must be a table")
    failure = dict(FAILURE_DEFAULTS)
    for k, x in fail.items():
        if k not in FAILURE_DEFAULTS:
            raise ValueError(f"{source}: failure.{k}: unknown; known: {', '.join(FAILURE_DEFAULTS)}")
        failure[k] = _num(f"{source}: failure.{k}", x, positive=True)
    return failure


def parse_spec(text: str, *, source: str = "<spec>", base_dir: str | Path = ".") -> SweepSpec:
    """Parse and check a spec's TOML text (no FMU needed); ValueError naming the key."""
    data = _load_toml(text, source)
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    if "duration" not in data:
        raise ValueError(f"{source}: duration is missing (simulated seconds per run)")
    duration = _num(f"{source}: duration", data["duration"], positive=True)
    samp, method = _parse_sampling(data, source)
    master, step, metrics = _parse_run_settings(data, source)
    fmu_set, fmu_paths = _parse_fmus(data, source, Path(base_dir))
    try:  # [map.plant] theta = "inertia.phi": an FMU's own names for the contract's
        maps = {r: m for r, m in parse_map(data.get("map", {})).items() if m}
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
    fixed, varied = _parse_parameters(data, source)
    failure = _parse_failure(data, source)
    report = data.get("report", {})
    if not isinstance(report, dict) or set(report) - {"x", "y", "by"}:
        raise ValueError(f"{source}: [report] takes x, y and by (column names)")
    spec = SweepSpec(duration=duration, runs=samp.get("runs"), method=method, seed=samp.get("seed", 0),
                     levels=samp.get("levels"), name=str(data.get("name", "sweep")),
                     description=str(data.get("description", "")), master=master, step_size=step,
                     metrics=tuple(metrics), fmu_set=fmu_set, fmu_paths=fmu_paths, maps=maps, fixed=fixed,
                     varied=varied,
                     failure=failure,
                     report=dict(report), source=source)
    if method != "grid" and spec.runs is None:
        raise ValueError(f"{source}: sampling.runs is missing (the number of runs of a {method} sweep)")
    return spec
