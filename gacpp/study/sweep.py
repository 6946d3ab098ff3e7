"""Robustness sweeps: thousands of walking co-simulations on Dask, one machine or a cluster.

``gacpp sweep SPEC`` reads a TOML spec (the FMUs of the roles, fixed and varied parameters, the
sampling, the number of runs, the duration and the metrics), turns it into a deterministic list of
runs and runs them on ``dask.distributed``: a ``LocalCluster`` with one single-threaded worker
process per core by default, or the cluster behind ``--scheduler``.

How a run reaches a worker
    The FMU files are read once on the client and sent as bytes inside a worker plugin (so a
    worker that joins later gets them too, and no shared file system is needed); each worker
    writes them into its local directory.  Every worker thread keeps one opened
    :class:`~gacpp.master.CoSimulation` per FMU set and calls ``run()`` with the run's
    parameters (``fmi2Reset`` between runs), so the FMUs are extracted and instantiated once per
    worker, not once per run.  A run whose FMU call fails drops that instance; the worker's next
    run creates a new one.  The workers of the LocalCluster run with Dask's profiler off and its
    monitors slowed down, since their cores are busy simulating.  A worker that closed normally
    ends its process without the interpreter's finalisation (the pythonfmu exit crash, README).

Results
    ``DIR/results.csv``: one row per run (``run_id``, ``index``, the varied and fixed inputs,
    the metrics, ``error``), appended and flushed as runs finish and sorted by ``index`` once the
    sweep is complete, so two sweeps of the same spec give the same bytes.  ``DIR/timing.csv``
    holds what differs from one execution to the next (worker, instance, wall times).
    ``DIR/sweep.json`` records the spec and the digests of spec and FMUs; ``--resume`` refuses
    a DIR started from another spec or other FMUs and skips the runs already in the table (run
    ids are derived from the spec).  ``error`` is empty for a good run, else the first failure
    reason: ``fmu: ...`` (an FMU call failed), ``diverged: ...`` (non-finite, or the tracking
    error reached ``failure.max_error_deg``), ``saturated: ...`` (the torque went from one limit
    to the other within one gait phase, or stayed at the limit longer than
    ``failure.max_saturation_fraction`` of the window), ``chatter: ...`` (high-frequency torque
    of a phase above ``failure.max_phase_chatter`` x tau_max), ``worker: ...`` (the worker process
    died).

Spec (TOML; every key but ``duration`` and ``sampling.runs`` optional)::

    name = "example"
    duration = 6.0                  # simulated seconds per run
    master = "gauss-seidel"         # or "jacobi"
    metrics = ["rms_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index", "stable"]

    [fmus]                          # role = path (relative to the spec); default: the project's
    plant = "MyKnee.fmu"

    [fixed.plant]                   # or "plant.scenario" = "walkon" directly under [fixed]
    scenario = "walkon"
    variation = 0

    [vary.plant]
    J_stance = { table2 = true }                      # Table 2's min..max of that phase and quantity
    B_stance = { min = 65.541, max = 84.397 }
    m_stance = { rel = 0.2 }                          # +-20 % around the FMU's start value
    seed = { min = 1, max = 100000 }                  # Integer parameter: integers drawn
    [vary.controller]
    q_cutoff_hz = { min = 10, max = 150, scale = "log" }
    mode = { values = "all" }                         # every code the FMU documents; or a list

    [sampling]
    method = "lhs"                  # "grid", "lhs" (scipy.stats.qmc Latin hypercube), "montecarlo"
    seed = 1
    runs = 40                       # total runs
    levels = 5                      # grid: points per range (or per range: { ..., levels = 3 })

    [failure]                       # the thresholds of the error reasons (defaults shown)
    max_error_deg = 20.0
    max_saturation_fraction = 0.05
    max_phase_chatter = 0.1

    [report]                        # defaults of gacpp sweep-report
    x = "plant.J_stance"
    y = "plant.B_stance"
    by = "controller.mode"

Value lists are crossed with the samples: with ``lhs`` or ``montecarlo`` every sample runs once
for every combination of the lists (``runs`` = samples x combinations, so the modes of a sample
see the same plant); ``{ values = [...], draw = true }`` draws the value per sample instead.  A
grid is the product of all levels and lists.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import logging
import math
import os
import re
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from gacpp.core.paper import TABLE2, TAU_MAX
from gacpp.cosim.hosting import load_model_description
from gacpp.cosim.params import choice_codes, coerce_variable
from gacpp.cosim.roles import ROLES, default_fmus
from gacpp.errors import FmuError

__all__ = [
    "METHODS", "METRICS", "DEFAULT_METRICS", "FAILURE_DEFAULTS", "Varied", "Run", "SweepSpec", "SweepResult",
    "parse_spec", "load_spec", "bind", "run_sweep", "start_local_cluster", "read_results", "classify",
    "add_sweep_commands",
]

logger = logging.getLogger(__name__)

METHODS = ("grid", "lhs", "montecarlo")
_METHOD_ALIASES = {"grid": "grid", "lhs": "lhs", "latin-hypercube": "lhs", "latin_hypercube": "lhs",
                   "montecarlo": "montecarlo", "monte-carlo": "montecarlo", "monte_carlo": "montecarlo", "mc": "montecarlo"}
#: scalar metrics of :func:`gacpp.metrics.summarize` a spec may ask for
METRICS = ("rms_error_deg", "max_abs_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index",
           "max_phase_chatter", "stable")
DEFAULT_METRICS = METRICS
FAILURE_DEFAULTS = {"max_error_deg": 20.0, "max_saturation_fraction": 0.05, "max_phase_chatter": 0.1}

RESULTS = "results.csv"
TIMING = "timing.csv"
META = "sweep.json"
TIMING_COLUMNS = ("run_id", "index", "worker", "pid", "instance", "new_instance", "started_unix", "run_wall_s",
                  "sim_wall_s")
_TOP_KEYS = {"name", "description", "duration", "master", "step_size", "metrics", "fmus", "fixed", "vary",
             "sampling", "failure", "report"}
_VARY_KEYS = {"min", "max", "scale", "levels", "integer", "rel", "nominal", "table2", "values", "draw"}


# =================================================================================================
# spec
# =================================================================================================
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
    """A parsed spec; :func:`load_spec` also binds it to FMUs (``fmus``, typed parameters)."""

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
    fmu_paths: dict = field(default_factory=dict)      # role -> Path as given (resolved to the spec's folder)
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
        import numpy as np

        for v in self.varied:
            if v.kind == "range" and (v.lo is None or v.hi is None):
                raise ValueError(f"{self.source}: vary.{v.key}: its range needs the FMU (bind the spec first)")
        crossed = [v for v in self.varied if v.crossed(self.method)]
        combos = list(itertools.product(*[range(len(v.values)) for v in crossed]))
        if self.method == "grid":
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
        if self.runs is None:
            raise ValueError(f"{self.source}: sampling.runs is missing (the number of runs of a {self.method} sweep)")
        n_combo = len(combos)
        if self.runs % n_combo:
            raise ValueError(f"{self.source}: sampling.runs = {self.runs} is not a multiple of the {n_combo} "
                             f"combinations of the value lists ({', '.join(v.key for v in crossed)}); every sample "
                             "runs once per combination")
        n = self.runs // n_combo
        drawn = [v for v in self.varied if not v.crossed(self.method)]
        d = len(drawn)
        if d == 0:
            u = np.zeros((n, 0))
        elif self.method == "lhs":
            from scipy.stats import qmc

            try:
                lhs = qmc.LatinHypercube(d=d, rng=np.random.default_rng(self.seed))
            except TypeError:  # scipy < 1.15 calls it seed
                lhs = qmc.LatinHypercube(d=d, seed=np.random.default_rng(self.seed))
            u = lhs.random(n)
        else:
            u = np.random.default_rng(self.seed).random((n, d))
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
            raise ValueError(f"{source}: {where}.{key}: expected ROLE.NAME (role one of {ROLES}) or a [{where}.ROLE] table")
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
    v = Varied(key, "range")
    forms = [k for k in ("min", "rel", "table2") if k in spec]
    if "max" in spec and "min" not in spec:
        raise ValueError(f"{where}: 'max' without 'min'")
    if len(forms) != 1:
        raise ValueError(f"{where}: give exactly one of min/max, rel (with optional nominal) or table2 = true")
    if "min" in spec:
        if "max" not in spec:
            raise ValueError(f"{where}: 'min' without 'max'")
        v.lo, v.hi = _num(f"{where}.min", spec["min"]), _num(f"{where}.max", spec["max"])
        if not v.lo < v.hi:
            raise ValueError(f"{where}: min ({spec['min']}) must be below max ({spec['max']})")
    elif "rel" in spec:
        v.rel = _num(f"{where}.rel", spec["rel"], positive=True)
        if v.rel >= 1:
            raise ValueError(f"{where}.rel: expected a fraction below 1 (0.2 is +-20 %), got {spec['rel']!r}")
        if "nominal" in spec:
            v.nominal = _num(f"{where}.nominal", spec["nominal"])
            v.lo, v.hi = sorted((v.nominal * (1 - v.rel), v.nominal * (1 + v.rel)))
    else:
        if spec["table2"] is not True:
            raise ValueError(f"{where}.table2: expected true")
        v.table2 = True
        m = re.fullmatch(r"([JB])_(stance|swing)", v.name)
        if not m:
            raise ValueError(f"{where}: table2 = true works for J_stance, B_stance, J_swing and B_swing only")
        _mean, hi, lo = TABLE2[m.group(2)][m.group(1)]
        v.lo, v.hi = float(lo), float(hi)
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


def parse_spec(text: str, *, source: str = "<spec>", base_dir: str | Path = ".") -> SweepSpec:
    """Parse and check a spec's TOML text (no FMU needed); ValueError naming the key."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from None
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    if "duration" not in data:
        raise ValueError(f"{source}: duration is missing (simulated seconds per run)")
    duration = _num(f"{source}: duration", data["duration"], positive=True)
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
    base = Path(base_dir)
    fmus_sec = data.get("fmus", {})
    if not isinstance(fmus_sec, dict):
        raise ValueError(f"{source}: [fmus] must be a table of role = path")
    fmu_paths = {}
    for role, p in fmus_sec.items():
        if role not in ROLES:
            raise ValueError(f"{source}: fmus.{role}: role is not one of {ROLES}")
        if not isinstance(p, str):
            raise ValueError(f"{source}: fmus.{role}: expected a path")
        fmu_paths[role] = (base / p) if not Path(p).is_absolute() else Path(p)
    fixed = _flatten(data.get("fixed", {}), "fixed", source)
    for k, x in fixed.items():
        if isinstance(x, (dict, list)):
            raise ValueError(f"{source}: fixed.{k}: expected a number, string or boolean, got {x!r}")
    vary = _flatten(data.get("vary", {}), "vary", source)
    varied = [_parse_varied(k, x, source) for k, x in vary.items()]
    both = set(fixed) & set(vary)
    if both:
        raise ValueError(f"{source}: {sorted(both)[0]} is both fixed and varied")
    fail = data.get("failure", {})
    if not isinstance(fail, dict):
        raise ValueError(f"{source}: [failure] must be a table")
    failure = dict(FAILURE_DEFAULTS)
    for k, x in fail.items():
        if k not in FAILURE_DEFAULTS:
            raise ValueError(f"{source}: failure.{k}: unknown; known: {', '.join(FAILURE_DEFAULTS)}")
        failure[k] = _num(f"{source}: failure.{k}", x, positive=True)
    report = data.get("report", {})
    if not isinstance(report, dict) or set(report) - {"x", "y", "by"}:
        raise ValueError(f"{source}: [report] takes x, y and by (column names)")
    spec = SweepSpec(duration=duration, runs=samp.get("runs"), method=method, seed=samp.get("seed", 0),
                     levels=samp.get("levels"), name=str(data.get("name", "sweep")),
                     description=str(data.get("description", "")), master=master, step_size=step,
                     metrics=tuple(metrics), fmu_paths=fmu_paths, fixed=fixed, varied=varied, failure=failure,
                     report=dict(report), source=source)
    if method != "grid" and spec.runs is None:
        raise ValueError(f"{source}: sampling.runs is missing (the number of runs of a {method} sweep)")
    return spec


def load_spec(path: str | Path, *, build_dir: str | Path = "build", fmus: dict | None = None) -> SweepSpec:
    """Read a spec file and bind it to the FMUs: ``fmus`` (role -> path) overrides the spec's
    ``[fmus]``; roles named by neither are the project's FMUs in ``build_dir`` (the command line
    builds them first).  FileNotFoundError for a missing file, ValueError naming the key otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep spec not found: {path}")
    spec = parse_spec(path.read_text(encoding="utf-8"), source=str(path), base_dir=path.parent)
    return bind(spec, build_dir=build_dir, fmus=fmus)


def bind(spec: SweepSpec, *, build_dir: str | Path = "build", fmus: dict | None = None) -> SweepSpec:
    """Check the spec's parameters against the FMUs' model descriptions and type them."""
    paths = {**spec.fmu_paths, **{r: Path(p) for r, p in (fmus or {}).items()}}
    for r, p in default_fmus(build_dir).items():
        paths.setdefault(r, p)
    for r, p in paths.items():
        if not p.is_file():
            raise FileNotFoundError(f"{spec.source}: the {r} FMU is not found: {p}")
    try:
        mds = {r: load_model_description(paths[r], r) for r in ROLES}
    except FmuError as exc:
        raise ValueError(f"{spec.source}: {exc}") from None
    variables = {r: {v.name: v for v in mds[r].modelVariables} for r in ROLES}

    def var(key: str, where: str):
        role, name = key.split(".", 1)
        v = variables[role].get(name)
        if v is None or v.causality != "parameter":
            known = ", ".join(x.name for x in mds[role].modelVariables if x.causality == "parameter")
            what = "has no parameter" if v is None else f"has {name!r} as a variable of causality {v.causality}, not"
            raise ValueError(f"{spec.source}: {where}.{key}: the {role} FMU {paths[role].name} {what} "
                             f"{'a parameter' if v is not None else repr(name)}; known: {known}")
        return v

    def resolve(key: str, value, where: str):
        try:
            return coerce_variable(var(key, where), value, key)
        except ValueError as exc:
            raise ValueError(f"{spec.source}: {where}.{key}: {exc}") from None

    fixed_params: dict = {r: {} for r in ROLES}
    for key, value in spec.fixed.items():
        var(key, "fixed")
        fixed_params[key.split(".", 1)[0]][key.split(".", 1)[1]] = resolve(key, value, "fixed")
    for v in spec.varied:
        fv = var(v.key, "vary")
        if v.kind == "values":
            if v.values == ("all",):
                codes = list(choice_codes(fv.description))
                if fv.type == "Boolean":
                    codes = [False, True]
                if not codes:
                    raise ValueError(f"{spec.source}: vary.{v.key}: \"all\" needs a parameter whose description "
                                     f"lists its codes (like mode), or a Boolean; give the values instead")
                v.values = tuple(codes)
            v.codes = tuple(resolve(v.key, x, "vary") for x in v.values)
            continue
        if fv.type not in ("Real", "Integer"):
            raise ValueError(f"{spec.source}: vary.{v.key}: a range needs a Real or Integer parameter; "
                             f"{v.key} is {fv.type}: give values = [...]")
        if v.integer is None:
            v.integer = fv.type == "Integer"
        elif fv.type == "Integer" and not v.integer:
            raise ValueError(f"{spec.source}: vary.{v.key}: the parameter is an Integer; drop integer = false")
        if v.rel is not None and v.nominal is None:
            try:
                v.nominal = float(fv.start)
            except (TypeError, ValueError):
                raise ValueError(f"{spec.source}: vary.{v.key}: the FMU gives no numeric start value; "
                                 "give nominal = ...") from None
            v.lo, v.hi = sorted((v.nominal * (1 - v.rel), v.nominal * (1 + v.rel)))
        if v.integer and math.floor(v.hi + 1e-9) < math.ceil(v.lo - 1e-9):
            raise ValueError(f"{spec.source}: vary.{v.key}: no integer lies in [{v.lo}, {v.hi}]")
    tv = variables["controller"].get("tau_max")
    try:
        spec.tau_max_default = float(tv.start) if tv is not None and tv.start is not None else TAU_MAX
    except ValueError:
        spec.tau_max_default = TAU_MAX
    spec.fmus = {r: paths[r] for r in ROLES}
    spec.fixed_params = fixed_params
    spec.bound = True
    spec.samples()  # sampling errors (runs vs. combinations, grid levels) now, before anything runs
    return spec


# =================================================================================================
# worker side
# =================================================================================================
class _WorkerSet:
    """One FMU set on one worker process: files in the worker's directory, one open
    CoSimulation per thread."""

    def __init__(self, paths, master, step_size):
        self.paths = paths
        self.master = master
        self.step_size = step_size
        self.lock = threading.Lock()
        self.cache: dict[int, tuple] = {}
        self.generation = 0

    def get(self):
        tid = threading.get_ident()
        with self.lock:
            entry = self.cache.get(tid)
        if entry is not None:
            return entry[0], entry[1], False
        from gacpp.cosim.master import CoSimulation

        cosim = CoSimulation(self.paths, None, step_size=self.step_size, master=self.master).open()
        with self.lock:
            self.generation += 1
            entry = self.cache[tid] = (cosim, self.generation)
        return entry[0], entry[1], True

    def drop(self):
        with self.lock:
            entry = self.cache.pop(threading.get_ident(), None)
        if entry is not None:
            try:
                entry[0].close()
            except Exception:  # an instance in an unknown state: its files go with the worker's folder
                pass

    def close_all(self):
        """Free the instances made by this thread; of the others only remove the extracted files:
        freeing a pythonfmu instance from another thread than the one that made it corrupts the
        heap (the process aborts at exit)."""
        import shutil

        me = threading.get_ident()
        with self.lock:
            entries, self.cache = list(self.cache.items()), {}
        for tid, (cosim, _gen) in entries:
            try:
                if tid == me:
                    cosim.close()
                else:
                    for rf in (getattr(cosim, "_open", None) or {}).values():
                        shutil.rmtree(rf.unzip, ignore_errors=True)
            except Exception:
                pass


_SETS: dict[str, _WorkerSet] = {}
_PLUGIN_CLASS = None
def _install_set(key: str, blobs: dict, master: str, step_size: float | None, directory: str) -> None:
    # Load the compiled libraries here, in the worker's main thread, before a task thread does:
    # scipy's libgfortran first loaded from a task thread aborts the worker process at exit
    # ("free(): corrupted unsorted chunks" in libgfortran's close_units).
    import numpy # noqa: F401
    import scipy.linalg # noqa: F401
    import scipy.signal # noqa: F401

    from gacpp.cosim import master as _master, metrics as _metrics_module  # noqa: F401

    folder = Path(directory) / "gacpp-sweep" / key
    paths = {}
    for role, (filename, digest, data) in blobs.items():
        target = folder / role / filename
        if not (target.is_file() and hashlib.sha256(target.read_bytes()).hexdigest() == digest):
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_suffix(".part")
            tmp.write_bytes(data)
            os.replace(tmp, target)
        paths[role] = target
    # FMU messages reach the table through the error text; keep them off the worker's stderr
    for name in ("gacpp.fmu_src", "gacpp.cosim.master"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    _SETS.setdefault(key, _WorkerSet(paths, master, step_size))


def _plugin_class():
    """The worker plugin class, made on first use (importing distributed costs 0.6 s)."""
    global _PLUGIN_CLASS
    if _PLUGIN_CLASS is None:
        from distributed.diagnostics.plugin import WorkerPlugin

        class FmuSetPlugin(WorkerPlugin):
            """Carries an FMU set's bytes to every worker, also those that join later."""

            idempotent = True

            def __init__(self, key, blobs, master, step_size):
                self.key, self.blobs, self.master, self.step_size = key, blobs, master, step_size
                self.name = f"gacpp-sweep-{key}"

            def __reduce__(self):
                return _make_plugin, (self.key, self.blobs, self.master, self.step_size)

            def setup(self, worker):
                _install_set(self.key, self.blobs, self.master, self.step_size, worker.local_directory)

            def teardown(self, worker):
                ws = _SETS.pop(self.key, None)
                if ws is not None:
                    ws.close_all()

        _PLUGIN_CLASS = FmuSetPlugin
    return _PLUGIN_CLASS


def _make_plugin(key, blobs, master, step_size):
    return _plugin_class()(key, blobs, master, step_size)


def classify(metrics: dict, tau_max: float, failure: dict) -> str:
    """The failure reason of a finished run from its metrics ('' for a good run)."""
    if not all(math.isfinite(metrics.get(k, math.nan)) for k in ("rms_error_deg", "max_abs_tau_nm")):
        return "diverged: the angle or the torque became non-finite"
    if metrics["max_abs_error_deg"] >= failure["max_error_deg"]:
        return (f"diverged: |theta_ref - theta| reached {metrics['max_abs_error_deg']:.3g} deg "
                f"(limit {failure['max_error_deg']:g})")
    if metrics.get("_bang"):
        return "saturated: the torque went from +tau_max to -tau_max within one gait phase"
    if metrics["saturation_fraction"] > failure["max_saturation_fraction"]:
        return (f"saturated: torque at the limit in {100 * metrics['saturation_fraction']:.3g} % of the window "
                f"(limit {100 * failure['max_saturation_fraction']:g} %)")
    limit = failure["max_phase_chatter"] * tau_max
    if metrics["max_phase_chatter"] >= limit:
        return (f"chatter: high-frequency torque of a phase {metrics['max_phase_chatter']:.3g} N m RMS "
                f"(limit {limit:.3g})")
    return ""


def _metrics(data, h: float, tau_max: float) -> dict:
    import numpy as np

    from gacpp.cosim.metrics import first_cycle_end, summarize

    m = summarize(data, h, tau_max)
    # the bang-bang test of summarize(), kept apart for the failure reason
    t = np.asarray(data["time"], float)
    t0 = first_cycle_end(t, data["stance"]) if "stance" in data else 0.0
    w = t >= t0 - 1e-9 * h
    if not np.any(w):
        w = np.ones_like(t, dtype=bool)
    tau = np.asarray(data["tau"], float)[w]
    if np.all(np.isfinite(tau)):
        st = np.asarray(data.get("stance", np.zeros_like(t)), float)[w] > 0.5
        lim = tau_max * (1 - 1e-12)
        m["_bang"] = any(s.max() >= lim and s.min() <= -lim
                         for s in np.split(tau, np.flatnonzero(np.diff(st.astype(int))) + 1) if len(s))
    return m


def _run_one(key: str, job: dict) -> dict:
    """Run one sweep run on this worker (never raises for a failing run)."""
    t0 = time.perf_counter()
    started = time.time()
    out = {"run_id": job["run_id"], "index": job["index"], "metrics": {}, "error": "", "sim_wall_s": math.nan,
           "pid": os.getpid(), "instance": 0, "new_instance": False, "started_unix": started}
    try:
        from distributed import get_worker

        out["worker"] = get_worker().address
    except Exception:
        out["worker"] = ""
    ws = _SETS.get(key)
    if ws is None:
        out["error"] = "worker: this worker has not received the FMUs (plugin not set up)"
        out["run_wall_s"] = time.perf_counter() - t0
        return out
    data = None
    h = ws.step_size or 1e-3
    try:
        cosim, gen, new = ws.get()
        out["instance"], out["new_instance"] = gen, new
        h = cosim.h
        data, _units, info = cosim.run(job["duration"], parameters=job["params"])
        out["sim_wall_s"] = info["wall_s"]
        if info.get("error"):
            out["error"] = f"fmu: {info['error']}"
            ws.drop()
    except Exception as exc:  # FmuError, ContractError, ValueError of a refused parameter ...
        out["error"] = f"fmu: {exc}" if str(exc) else f"fmu: {type(exc).__name__}"
        ws.drop()
    if data is not None and len(data.get("time", ())):
        try:
            m = _metrics(data, h, job["tau_max"])
            out["metrics"] = {k: m[k] for k in job["metrics"]}
            if not out["error"]:
                out["error"] = classify(m, job["tau_max"], job["failure"])
        except Exception as exc:
            out["error"] = out["error"] or f"metrics: {exc}"
    out["run_wall_s"] = time.perf_counter() - t0
    return out


# =================================================================================================
# client side
# =================================================================================================
@dataclass
class SweepResult:
    out: Path
    total: int          # runs in the plan
    done: int           # rows in the table now
    new: int            # rows written by this call
    failed: int         # rows with an error (whole table)
    wall_s: float       # of this call, from the first submission
    workers: int
    complete: bool
    runs_per_s: float = 0.0


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _read_csv(path: Path, columns: list[str]) -> list[list[str]]:
    """Rows of a table this module wrote; a torn last line (a sweep killed while writing) is
    dropped and the file rewritten without it."""
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    torn = bool(text) and not text.endswith("\n")
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        return []
    if rows[0] != list(columns):
        raise ValueError(f"{path}: its columns differ from the spec's ({', '.join(columns)}); "
                         "use another --out or --overwrite")
    body = rows[1:]
    if torn and body:
        body = body[:-1]
    good = [r for r in body if len(r) == len(columns)]
    if torn or len(good) != len(body):
        _write_csv(path, columns, good)
    return good


def _write_csv(path: Path, columns, rows) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        w.writerows(rows)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_results(out: str | Path) -> tuple[list[str], list[dict]]:
    """``(columns, rows)`` of ``DIR/results.csv`` (values as text), sorted by ``index``."""
    path = Path(out) / RESULTS
    if not path.is_file():
        raise FileNotFoundError(f"no sweep results in {out} ({RESULTS} missing)")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path} is empty")
    cols = rows[0]
    body = [dict(zip(cols, r)) for r in rows[1:] if len(r) == len(cols)]
    body.sort(key=lambda r: int(r["index"]))
    return cols, body


def _fmu_blobs(spec: SweepSpec) -> tuple[str, dict, dict]:
    blobs, digests = {}, {}
    for role in ROLES:
        p = Path(spec.fmus[role])
        data = p.read_bytes()
        d = hashlib.sha256(data).hexdigest()
        blobs[role] = (p.name, d, data)
        digests[role] = {"file": str(p), "sha256": d}
    key_src = json.dumps({r: digests[r]["sha256"] for r in ROLES} | {"master": spec.master, "step": spec.step_size},
                         sort_keys=True)
    return hashlib.sha256(key_src.encode()).hexdigest()[:16], blobs, digests


class _ProgressBar:
    def __init__(self, total: int, done: int, enabled: bool | None):
        self.total, self.done0 = total, done
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self.last = 0.0

    def __call__(self, done: int, failed: int, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self.last < 0.2:
            return
        self.last = now
        frac = done / self.total if self.total else 1.0
        rate = (done - self.done0) / (now - self.t0) if now > self.t0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.inf
        eta_s = f"{int(eta // 60)}m{int(eta % 60):02d}s" if math.isfinite(eta) else "--"
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\rsweep [{bar:<30}] {done}/{self.total}  {failed} failed  {rate:.2f} runs/s  ETA {eta_s} ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def start_local_cluster(workers: int | None = None):
    """A LocalCluster of ``workers`` single-threaded worker processes (default: one per core) and
    its client: ``(cluster, client)``."""
    from distributed import Client, LocalCluster

    import dask

    n = workers or _default_workers()
    # Quieter housekeeping, since every worker's core runs simulations: no statistical profiler
    # (no dashboard to show it; it samples the task thread's stack every 10 ms), and the event-loop
    # tick, system and memory monitors and work stealing less often.  Idle, the scheduler and two
    # workers then take 2 % of a core instead of 10 %.
    quiet = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
             "distributed.admin.system-monitor.interval": "2s", "distributed.worker.memory.monitor-interval": "1s",
             "distributed.scheduler.work-stealing-interval": "500ms"}
    with dask.config.set(quiet):
        # scheduler's HTTP server (health routes) on a free port: no clash with another cluster on 8787
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"},
                               silence_logs=logging.ERROR)
    return cluster, Client(cluster)


def run_sweep(spec: SweepSpec, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              client=None, resume: bool = False, overwrite: bool = False, limit: int | None = None,
              progress: bool | None = None, on_row: Callable[[dict], None] | None = None) -> SweepResult:
    """Run the sweep of a bound spec into the folder ``out``.

    The cluster: ``client`` (a ``distributed.Client``), else the scheduler at ``scheduler``, else a
    LocalCluster of ``workers`` processes (default one per core) made for this call and closed
    after it.  ``resume`` continues the sweep in ``out``; ``overwrite`` starts it again;
    ``limit`` runs at most that many new runs (continue with ``resume``).  ``progress``: a bar on
    stderr (default: when stderr is a terminal).  ``on_row`` is called with each finished row.
    Ctrl-C stops the sweep (KeyboardInterrupt) leaving every finished row in the table.
    """
    if not spec.bound:
        raise ValueError("the spec is not bound to FMUs; use load_spec()")
    if workers is not None and (workers < 1 or scheduler or client):
        raise ValueError("workers must be >= 1 and cannot be combined with a scheduler address or client")
    out = Path(out)
    plan = spec.plan()
    columns = spec.columns()
    set_key, blobs, digests = _fmu_blobs(spec)
    normalized = spec.normalized()
    digest = hashlib.sha256(json.dumps(normalized, sort_keys=True).encode()).hexdigest()
    meta_path, res_path, tim_path = out / META, out / RESULTS, out / TIMING
    out.mkdir(parents=True, exist_ok=True)
    if meta_path.is_file() and not overwrite:
        if not resume:
            raise ValueError(f"{out} already holds a sweep ({META}); pass --resume to continue it, "
                             "--overwrite to start it again, or choose another --out")
        meta = json.loads(meta_path.read_text())
        if meta.get("digest") != digest:
            old = meta.get("spec", {})
            diff = sorted(k for k in set(old) | set(normalized) if old.get(k) != normalized.get(k))
            raise ValueError(f"{out} holds a sweep of another spec (differs in: {', '.join(diff) or 'format'}); "
                             "use another --out, or --overwrite")
        changed = [r for r in ROLES if meta.get("fmus", {}).get(r, {}).get("sha256") != digests[r]["sha256"]]
        if changed:
            raise ValueError(f"{out} was started with other FMUs (role {', '.join(changed)}); "
                             "use another --out, or --overwrite")
    else:
        for p in (res_path, tim_path, meta_path):
            if p.exists():
                p.unlink()
        meta = {"format": 1, "name": spec.name, "description": spec.description, "source": spec.source,
                "digest": digest, "spec": normalized, "fmus": digests, "runs": len(plan), "columns": columns,
                "inputs": spec.input_columns(), "varied": [v.key for v in spec.varied],
                "metrics": list(spec.metrics), "report": spec.report, "sessions": []}
        _write_json(meta_path, meta)
    ids = {r.run_id: r for r in plan}
    rows = _read_csv(res_path, columns)
    done_ids = set()
    kept = []
    for r in rows:
        if r[0] in ids and r[0] not in done_ids:
            done_ids.add(r[0])
            kept.append(r)
    if len(kept) != len(rows):
        _write_csv(res_path, columns, kept)
    _read_csv(tim_path, list(TIMING_COLUMNS))  # drop a torn last line
    failed = sum(1 for r in kept if r[-1])
    todo = [r for r in plan if r.run_id not in done_ids]
    if limit is not None:
        todo = todo[:max(0, limit)]
    result = SweepResult(out, len(plan), len(done_ids), 0, failed, 0.0, 0, False)
    if todo:
        result = _execute(spec, plan, todo, columns, out, set_key, blobs, client, scheduler, workers, progress,
                          on_row, result)
    if result.done == len(plan):
        _write_csv(res_path, columns, sorted(_read_csv(res_path, columns), key=lambda r: int(r[1])))
        result.complete = True
    meta = json.loads(meta_path.read_text())
    meta.setdefault("sessions", []).append({"finished_unix": time.time(), "new_runs": result.new,
                                            "wall_s": result.wall_s, "workers": result.workers,
                                            "complete": result.complete})
    _write_json(meta_path, meta)
    return result


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    os.replace(tmp, path)


def _execute(spec, plan, todo, columns, out, set_key, blobs, client, scheduler, workers, progress, on_row, result):
    own_cluster = own_client = None
    if client is None:
        if scheduler:
            from distributed import Client

            try:
                client = own_client = Client(scheduler, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise ValueError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        else:
            own_cluster, client = start_local_cluster(workers)
            own_client = client
    res_file = tim_file = None
    pending = {}
    bar = _ProgressBar(len(plan), result.done, progress)
    try:
        from distributed import as_completed

        client.register_plugin(_make_plugin(set_key, blobs, spec.master, spec.step_size))
        result.workers = sum(client.nthreads().values())
        res_file = open(out / RESULTS, "a", newline="", encoding="utf-8")
        tim_file = open(out / TIMING, "a", newline="", encoding="utf-8")
        res_w = csv.writer(res_file, lineterminator="\n")
        tim_w = csv.writer(tim_file, lineterminator="\n")
        if res_file.tell() == 0:
            res_w.writerow(columns)
        if tim_file.tell() == 0:
            tim_w.writerow(TIMING_COLUMNS)
        nonce = uuid.uuid4().hex[:8]
        window = max(32, 4 * max(result.workers, 1))
        queue = iter(todo)
        jobs_common = {"duration": spec.duration, "metrics": list(spec.metrics), "failure": dict(spec.failure)}

        def submit(run):
            job = {"run_id": run.run_id, "index": run.index, "params": run.params, "tau_max": run.tau_max,
                   **jobs_common}
            fut = client.submit(_run_one, set_key, job, key=f"gacpp-sweep-{nonce}-{run.run_id}", pure=False)
            pending[fut.key] = (fut, run)
            return fut

        t0 = time.perf_counter()
        ac = as_completed([submit(r) for r in itertools.islice(queue, window)])
        bar(result.done, result.failed, force=True)
        for fut in ac:
            _fut, run = pending.pop(fut.key)
            try:
                row = fut.result()
            except Exception as exc:  # the worker died (KilledWorker), or the cluster went away
                if type(exc).__name__ in ("CancelledError", "FutureCancelledError"):
                    raise RuntimeError(f"the cluster cancelled run {run.run_id} ({exc}); "
                                       f"{result.done} of {result.total} runs are in {out / RESULTS}; "
                                       "continue with --resume") from None
                row = {"run_id": run.run_id, "index": run.index, "metrics": {}, "error": f"worker: {type(exc).__name__}: {exc}",
                       "worker": "", "pid": "", "instance": "", "new_instance": "", "started_unix": "",
                       "run_wall_s": "", "sim_wall_s": ""}
            cells = [run.run_id, str(run.index), *(_cell(run.inputs.get(c)) for c in spec.input_columns()),
                     *(_cell(row["metrics"].get(m)) for m in spec.metrics), row["error"]]
            res_w.writerow(cells)
            res_file.flush()
            os.fsync(res_file.fileno())
            tim_w.writerow([_cell(row.get(c)) if c not in ("run_id", "index") else _cell(run.run_id if c == "run_id" else run.index)
                            for c in TIMING_COLUMNS])
            tim_file.flush()
            result.done += 1
            result.new += 1
            result.failed += bool(row["error"])
            result.wall_s = time.perf_counter() - t0
            bar(result.done, result.failed)
            if on_row is not None:
                on_row(dict(zip(columns, cells)))
            nxt = next(queue, None)
            if nxt is not None:
                ac.add(submit(nxt))
        result.wall_s = time.perf_counter() - t0
        result.runs_per_s = result.new / result.wall_s if result.wall_s > 0 else math.inf
        bar(result.done, result.failed, force=True)
    finally:
        bar.close()
        for fut, _run in list(pending.values()):
            try:
                fut.cancel()
            except Exception:
                pass
        for f in (res_file, tim_file):
            if f is not None:
                f.close()
        if own_client is not None:
            try:
                own_client.close()
            except Exception:
                pass
        if own_cluster is not None:
            try:
                own_cluster.close()
            except Exception:
                pass
    return result


# =================================================================================================
# command line
# =================================================================================================
SWEEP_EXAMPLES = """\
examples:
  gacpp sweep examples/sweep_ci.toml --out out/sweep-ci          a LocalCluster, one worker per core
  gacpp sweep examples/sweep_montecarlo.toml --workers 2 --out out/mc
  gacpp sweep examples/sweep_montecarlo.toml --out out/mc --resume   continue a stopped sweep
  gacpp sweep SPEC --scheduler tcp://10.0.0.5:8786 --out out/big     an existing Dask cluster
  gacpp sweep-report out/mc                                         summary and figures into out/mc
"""


def _positive_int(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def _cmd_sweep(args) -> int:
    spec = load_spec(args.spec, build_dir=args.build_dir)
    out = Path(args.out) if args.out else Path("out") / "sweep" / Path(args.spec).stem
    try:
        res = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                        overwrite=args.overwrite, limit=args.limit)
    except KeyboardInterrupt:
        done = len(_read_csv(out / RESULTS, spec.columns()))
        print(f"sweep interrupted: {done} runs in {out / RESULTS}; continue with --resume", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 1
    rate = f", {res.runs_per_s:.2f} runs/s on {res.workers} workers" if res.new else ""
    print(f"{spec.name}: {res.done} of {res.total} runs in {out / RESULTS} ({res.new} new{rate}); "
          f"{res.failed} with an error")
    if not res.complete:
        print(f"not complete: continue with gacpp sweep {args.spec} --out {out} --resume")
    return 0


def _cmd_report(args) -> int:
    from gacpp.study.sweep_report import write_report

    paths = write_report(args.dir, x=args.x, y=args.y, by=args.by)
    for name, path in paths.items():
        print(f"wrote {name}: {path}")
    return 0


def add_sweep_commands(subparsers) -> dict:
    """Add ``sweep`` and ``sweep-report`` to an argparse subparsers object; returns
    ``{command: handler(args) -> int}``.  Handlers raise ValueError/FileNotFoundError with one
    line for bad input."""
    import argparse

    s = subparsers.add_parser("sweep", help="robustness sweep of many co-simulations on Dask: results.csv",
                              description="Run the runs of a sweep SPEC (TOML) on a Dask cluster; one row per run "
                                          "in OUT/results.csv, written as runs finish.",
                              epilog=SWEEP_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("spec", metavar="SPEC", help="sweep spec (TOML); see examples/*.toml")
    where = s.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, metavar="N",
                       help="worker processes of a LocalCluster (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at ADDRESS (tcp://host:8786)")
    s.add_argument("--out", metavar="DIR", help="output folder (default out/sweep/<spec name>)")
    s.add_argument("--resume", action="store_true", help="continue the sweep in DIR, skipping finished runs")
    s.add_argument("--overwrite", action="store_true", help="discard the sweep in DIR and start again")
    s.add_argument("--limit", type=_positive_int, metavar="N", help="run at most N new runs now (continue with --resume)")
    s.add_argument("--build-dir", default="build", help="where the project FMUs are (built when missing)")

    r = subparsers.add_parser("sweep-report", help="summary table and figures of a sweep, written into its folder",
                              epilog=SWEEP_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("dir", metavar="DIR", help="folder of a sweep (results.csv, sweep.json)")
    r.add_argument("--x", metavar="COLUMN", help="x axis of the stability map (default: spec [report] or first varied)")
    r.add_argument("--y", metavar="COLUMN", help="y axis of the stability map")
    r.add_argument("--by", metavar="COLUMN", help="group column (default controller.mode when present)")
    return {"sweep": _cmd_sweep, "sweep-report": _cmd_report}
