"""Write docs/adaptation.md, the study of the adaptive controller (beyond the paper), and its data.

The runs of benchmarks/adaptation.py (four nominal models of the wearer, five wearers, the walkon
and backlash plants, seeds 1-3), some of its parameters changed one at a time, the robustness
map's verdict on the adaptation's guards, ``gacpp compare`` and examples/sweep_wearer.toml on a
wearer unlike Table 2's. Every number of the document is read from docs/adaptation.csv (one row
per run) and docs/adaptation.json (the rest: the guards' reach, the comparison, the sweep's
summary, the engines' check and timings), so the document cannot drift from its runs:

    python benchmarks/adaptation_doc.py [--build-dir build] [--out docs] [--no-verify]

writes the three files (each atomically) and docs/figures/adaptation_drift.png. The study's FMU
runs use the C FMUs (GacppControllerC, ExoKneePlantC, GaitPatternC); unless ``--no-verify``,
each is repeated in-process and the document says whether the two gave the same figures.
``--check`` writes nothing: it runs everything afresh into a temporary folder and compares the
data (numbers to 1e-9 relative; timings left out) and the document rendered from them with the
committed ones, printing the differences (exit 1 when there are any). ``--check --no-run`` only
renders the committed data and compares the document with it. ``tests/test_docs.py`` does that
and reruns a few of the runs.

Over 600 lines: one document's runs, text and check, read top to bottom (the runs themselves are
benchmarks/adaptation.py's).
"""

from __future__ import annotations

import argparse
import csv
import difflib
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import adaptation as A  # noqa: E402  (the study's runs: benchmarks/adaptation.py)

from gacpp.core.analysis import plant_model  # noqa: E402
from gacpp.core.controller import ControllerConfig  # noqa: E402
from gacpp.core.robustness import GUARD_PARAMETERS, robustness_map  # noqa: E402
from gacpp.cosim.fmu_engine import run_cosimulation  # noqa: E402
from gacpp.cosim.master import CoSimulation  # noqa: E402
from gacpp.files import atomic_write  # noqa: E402
from gacpp.study.compare import run_comparison  # noqa: E402
from gacpp.study.plotting import plot_run  # noqa: E402
from gacpp.study.sweep import load_spec  # noqa: E402
from gacpp.study.sweep.worker import classify, run_metrics  # noqa: E402

__all__ = ["cases", "run_case", "verify", "guards_reach", "compare_rows", "sweep_summary", "generate", "read_rows",
           "render", "compare_csv", "check", "COLUMNS", "ABLATIONS"]

ROOT = HERE.parent
CSV_NAME, JSON_NAME, MD_NAME = "adaptation.csv", "adaptation.json", "adaptation.md"
FIGURE = Path("figures") / "adaptation_drift.png"
SWEEP_SPEC = ROOT / "examples" / "sweep_wearer.toml"
SEEDS = (1, 2, 3)
PLANTS = ("walkon", "backlash")
MODELS = ("fixed", "adaptive", "true-mean", "oracle", "oracle-margin")

#: ``(setting, controller sets)`` run with the adaptive model on the walkon plant, every wearer.
ABLATIONS = (
    ("adapt_b_margin=0.8", ["controller.adapt_b_margin=0.8"]),
    ("adapt_b_margin=1", ["controller.adapt_b_margin=1.0"]),
    ("adapt_J=false", ["controller.adapt_J=false"]),
    ("adapt_delay=0", ["controller.adapt_delay=0"]),
    ("adapt_max_factor=1.4", ["controller.adapt_max_factor=1.4"]),
)

#: The wearer of the ``gacpp compare`` example: every J and B at half of Table 2.
COMPARE_WEARER = A.wearer_sets(A.WEARERS["0.5x"])

COLUMNS = ["setting", "plant", "wearer", "model", "seed", "engine", "duration_s", "rms_error_deg", "max_abs_error_deg",
           "max_abs_tau_nm", "saturation_fraction", "chatter_index", "stable", "j_ratio_stance", "b_ratio_stance",
           "j_ratio_swing", "b_ratio_swing", "updates_stance", "updates_swing"]
_INTS = ("seed", "updates_stance", "updates_swing")


# ================================================================================================
# the runs
# ================================================================================================
def cases() -> list[tuple[str, str, str, str, int, list[str]]]:
    """Every run of the document: ``(setting, plant, wearer, model, seed, extra sets)``."""
    out = []
    for plant in PLANTS:
        for wearer in A.WEARERS:
            for model in MODELS:
                out += [("", plant, wearer, model, s, []) for s in SEEDS]
    out += [("", "ideal", "1x", m, 1, []) for m in ("fixed", "adaptive", "oracle", "oracle-margin")]
    out += [("adapt_delay=0", "ideal", "1x", "adaptive", 1, ["controller.adapt_delay=0"])]
    out += [("seeds 4-6", "walkon", "1x", m, s, []) for m in ("fixed", "adaptive") for s in (4, 5, 6)]
    for setting, sets in ABLATIONS:
        out += [(setting, "walkon", w, "adaptive", s, sets) for w in A.WEARERS for s in SEEDS]
    return out


def run_case(case, build: Path, engine: str = "c") -> dict:
    setting, plant, wearer, model, seed, sets = case
    row = A.run_record(model, wearer, plant, seed, engine=engine, extra=sets, build=build)
    return {"setting": setting, **row}


def _plain(row: dict) -> dict:
    """A row as the CSV holds it (floats as repr, booleans as True/False)."""
    return {k: (repr(float(v)) if isinstance(v, float) else str(v)) for k, v in row.items() if k in COLUMNS}


def verify(rows: list[dict], build: Path, progress) -> dict:
    """Every C FMU run of ``rows`` repeated in-process: how many, how many gave every figure of
    :data:`adaptation.SAME` alike (to 1e-9), the differences, and the wall time of both."""
    same, diffs, wall = 0, [], {"c": 0.0, "inprocess": 0.0}
    runs = [r for r in rows if r["engine"] == "c"]
    for r in runs:
        case = (r["setting"], r["plant"], r["wearer"], r["model"], r["seed"], _sets_of(r["setting"]))
        fresh = run_case(case, build, engine="inprocess")
        d = A.differences(r, fresh)
        same += not d
        if d:
            diffs.append(f"{r['plant']} {r['wearer']} {r['model']} seed {r['seed']} {r['setting']}: {'; '.join(d)}")
        wall["c"] += r["wall_s"]
        wall["inprocess"] += fresh["wall_s"]
        progress()
    return {"runs": len(runs), "equal": same, "differences": diffs[:20],
            "simulated_s": float(sum(r["duration_s"] for r in runs)), "wall_s": wall}


def _sets_of(setting: str) -> list[str]:
    if setting == "adapt_delay=0":
        return ["controller.adapt_delay=0"]
    return dict(ABLATIONS).get(setting, [])


def fmu_timing(build: Path, repeats: int = 3) -> dict:
    """Wall time [s] of one 10-s walk (walkon, adaptive GACPP, seed 1) on the C FMUs, the
    pythonfmu FMUs and in-process: the least of ``repeats``."""
    out = {}
    for engine in A.ENGINES:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            A.run("adaptive", "1x", "walkon", 1, engine=engine, build=build)
            times.append(time.perf_counter() - t0)
        out[engine] = min(times)
    return out


def guards_reach() -> dict:
    """The robustness map of the default controller around the walkon plant's linear part with the
    adaptation's own guards: per phase the B ratio limits and the guards' verdict."""
    cfg = ControllerConfig()
    rmap = robustness_map(cfg, plant_model("walkon"))
    out = {"guards": rmap["guards"], "parameters": dict(GUARD_PARAMETERS), "phases": {}}
    one = rmap["j_ratios"].index(1.0)
    for phase, p in rmap["phases"].items():
        g = p["guards"]
        out["phases"][phase] = {
            "unstable_from_b_ratio_at_j1": p["unstable_from_b_ratio"][one],
            "unstable_from_b_ratio_range": [min(v for v in p["unstable_from_b_ratio"] if v is not None),
                                            max(v for v in p["unstable_from_b_ratio"] if v is not None)],
            "stable_down_to_grid": all(v is None for v in p["unstable_below_b_ratio"]),
            "max_modulus_at_one": p["max_modulus"][one][rmap["b_ratios"].index(1.0)],
            **{k: g[k] for k in ("all_stable", "worst", "stable_b_range", "unstable_from_b_ratio",
                                 "unstable_below_b_ratio", "updates_to_unstable_up", "time_to_unstable_up_s",
                                 "margin_stable", "margin_max_modulus", "estimate_over_true_to_unstable_up")},
        }
    capped = robustness_map(cfg, plant_model("walkon"), guards={"factor_max": 1.4}, j_ratios=(0.5, 1.0, 2.0),
                            b_ratios=(0.5, 1.0, 2.0))
    out["max_factor_1_4_all_stable"] = {ph: p["guards"]["all_stable"] for ph, p in capped["phases"].items()}
    swing = rmap["phases"]["swing"]["max_modulus"][one]
    out["swing_fastest_b_ratio"] = rmap["b_ratios"][int(np.argmin(swing))]
    out["j_ratios"], out["b_ratios"] = rmap["j_ratios"], rmap["b_ratios"]
    return out


def compare_rows(build: Path, seeds=SEEDS) -> list[dict]:
    """``gacpp compare`` on the half wearer (walkon, 10 s, the seeds), its runs on the C FMUs."""
    fmus = {role: build / name for role, name in A.C_FMUS.items()}

    def runner(mode, scenario, duration, sets):
        return run_cosimulation(mode=mode, scenario=scenario, duration=duration, sets=sets, fmus=fmus,
                                build_dir=build).summary

    rows = run_comparison("walkon", seeds=tuple(seeds), duration=10.0, extra_sets=COMPARE_WEARER, runner=runner)
    keep = ("variant", "setting", "rms_error_deg", "rms_error_deg_max", "max_abs_tau_nm", "saturation_fraction",
            "chatter_index", "stable", "stable_runs", "seeds")
    return [{k: r[k] for k in keep} for r in rows]


def sweep_summary(build: Path, limit: int | None = None) -> dict:
    """The runs of examples/sweep_wearer.toml (the first ``limit``), one after the other on the
    native set without Dask (the sweep's own metrics and failure reasons), summarised per value of
    ``controller.adapt``."""
    spec = load_spec(SWEEP_SPEC, build_dir=build)
    plan = spec.plan()[:limit] if limit else spec.plan()
    runs = []
    with CoSimulation(spec.fmus, None, master=spec.master) as cs:
        for run in plan:
            data, _units, info = cs.run(spec.duration, parameters=run.params)
            m = run_metrics(data, cs.h, run.tau_max)
            reason = info["error"] and f"fmu: {info['error']}" or classify(m, run.tau_max, spec.failure)
            runs.append({"adapt": bool(run.params["controller"]["adapt"]), "error": reason,
                         "rms": m["rms_error_deg"], **{k: run.inputs[f"plant.{k}"] for k in
                                                       ("B_swing_factor", "B_stance_factor", "J_swing_factor",
                                                        "J_stance_factor")}})
    out = {"runs": len(runs), "duration_s": spec.duration, "by_adapt": {}}
    for adapt in (False, True):
        sel = [r for r in runs if r["adapt"] is adapt]
        good = [r for r in sel if not r["error"]]
        bad = [r for r in sel if r["error"]]
        out["by_adapt"][str(adapt).lower()] = {
            "runs": len(sel), "failed": len(bad),
            "reasons": sorted({r["error"].split(":")[0] for r in bad}),
            "median_rms_good": float(np.median([r["rms"] for r in good])) if good else None,
            "failed_b_swing_below_0_7": sum(r["B_swing_factor"] < 0.7 for r in bad),
            "runs_b_swing_below_0_7": sum(r["B_swing_factor"] < 0.7 for r in sel),
            "failed_b_stance_below_0_5": sum(r["B_stance_factor"] < 0.5 for r in bad),
            "failed_b_stance_above_2_3": sum(r["B_stance_factor"] > 2.3 for r in bad),
            "runs_b_stance_above_2_3": sum(r["B_stance_factor"] > 2.3 for r in sel),
            "failed_other": [{k: r[k] for k in ("B_swing_factor", "B_stance_factor", "J_swing_factor",
                                                 "J_stance_factor", "error")}
                             for r in bad if not (r["B_swing_factor"] < 0.7 or r["B_stance_factor"] < 0.5
                                                  or r["B_stance_factor"] > 2.3)],
        }
    return out


def figure(build: Path, path: Path) -> None:
    """The plot of ``gacpp simulate`` for the adaptive controller on the swing B drifting to 0.5x."""
    res = A.run("adaptive", "swing-B-down", "walkon", 1, engine="c", build=build)
    plot_run(res.data, {**res.summary, "mode": "gacpp, adapt = true", "scenario": "walkon, swing B 1x to 0.5x"},
             path)


def generate(out: Path, build: Path, *, verify_engines: bool = True, with_figure: bool = True) -> None:
    """Run everything and write the data, the document (and the figure) into ``out``."""
    todo = cases()
    rows = []
    t0 = time.perf_counter()
    for i, case in enumerate(todo, 1):
        rows.append(run_case(case, build))
        if i % 20 == 0:
            print(f"{i}/{len(todo)} runs, {time.perf_counter() - t0:.0f} s", flush=True)
    data = {"seeds": list(SEEDS), "engines": {"study": "c", "oracle": "inprocess"}}
    data["verify"] = verify(rows, build, lambda: None) if verify_engines else None
    data["timing"] = {"run_10s_s": fmu_timing(build), "python_controller": A.timing()}
    data["robustness"] = guards_reach()
    data["compare"] = {"sets": COMPARE_WEARER, "seeds": list(SEEDS), "rows": compare_rows(build)}
    data["sweep"] = sweep_summary(build)

    def write_csv(fh):
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(_plain(r))

    atomic_write(out / CSV_NAME, write_csv)
    atomic_write(out / JSON_NAME, json.dumps(data, indent=1, sort_keys=True) + "\n")
    if with_figure:
        figure(build, out / FIGURE)
    atomic_write(out / MD_NAME, render(out))


# ================================================================================================
# reading the data
# ================================================================================================
def read_rows(d: Path) -> list[dict]:
    """The rows of ``d``/adaptation.csv, typed."""
    out = []
    with open(d / CSV_NAME, newline="") as fh:
        for r in csv.DictReader(fh):
            row = {}
            for k, v in r.items():
                if k in _INTS:
                    row[k] = int(v)
                elif k == "stable":
                    row[k] = v == "True"
                elif k in ("setting", "plant", "wearer", "model", "engine"):
                    row[k] = v
                else:
                    row[k] = float(v)
            out.append(row)
    return out


class Rows:
    """The rows of a study, looked up by case."""

    def __init__(self, rows: list[dict]) -> None:
        self.rows = rows
        self.by = {}
        for r in rows:
            self.by.setdefault((r["setting"], r["plant"], r["wearer"], r["model"]), []).append(r)
        for v in self.by.values():
            v.sort(key=lambda r: r["seed"])

    def get(self, plant: str, wearer: str, model: str, setting: str = "") -> list[dict]:
        return self.by[(setting, plant, wearer, model)]

    def rms(self, *key, setting: str = "") -> list[float]:
        return [r["rms_error_deg"] for r in self.get(*key, setting=setting)]

    def mean(self, *key, setting: str = "") -> float:
        return float(np.mean(self.rms(*key, setting=setting)))

    def stable(self, *key, setting: str = "") -> int:
        return sum(r["stable"] for r in self.get(*key, setting=setting))


def _seeds(rows: list[dict]) -> str:
    return ", ".join(f"{r['rms_error_deg']:.4f}{'' if r['stable'] else ' U'}" for r in rows)


# ================================================================================================
# the document
# ================================================================================================
WEARER_LABEL = {"1x": "Table 2 (1x)", "2x": "2x", "0.5x": "0.5x", "swing-B-up": "swing B 1x to 2x",
                "swing-B-down": "swing B 1x to 0.5x"}


def render(d: Path) -> str:
    """The text of adaptation.md from the data files in ``d``."""
    R = Rows(read_rows(d))
    data = json.loads((d / JSON_NAME).read_text())
    parts = [_intro(R, data), _setup(R, data), _results(R, data), _estimates(R), _default(R, data),
             _ablations(R), _guards(R, data), _compare(data), _sweep(data), _plot()]
    return "\n".join(line for part in parts for line in part) + "\n"


def _intro(R: Rows, data: dict) -> list[str]:
    half = [R.stable("walkon", "0.5x", m) for m in ("fixed", "adaptive")]
    lo, hi = _one_x_spread(R)
    return [
        "# The adaptive controller on wearers unlike Table 2 (beyond the paper)", "",
        "**This study goes beyond the paper.** The paper identifies the knee's J and B offline, from one "
        "walk of one wearer (its Fig. 8 and Table 2), and runs GACPP on the fixed means of Table 2. "
        "`docs/reproduction.md` (claim 6, \"Fig. 8 / Table 2\") repeats that identification offline with the "
        "project's estimator (`gacpp identify`): the swing B comes out within 1 %, the stance J only with an "
        "encoder finer than the walkon plant's 14 bits, and a torque delay ignored makes the fit wrong by a "
        "factor of two to three; the same estimator online meets the same limits (below, \"What the "
        "adaptation converges to\"). "
        "The paper does not say what happens on another wearer, or on the same wearer when the knee changes. "
        "`controller.adapt = true` (`gacpp/core/adapt.py`, `docs/controller.md`) runs the same "
        "estimator online, one per phase, and moves the phase's nominal model towards its estimate with "
        "guards. This document measures what that buys and what it costs, against three other nominal "
        "models, on wearers of 1x, 2x and 0.5x Table 2 and on one whose swing damping drifts.", "",
        f"In one line: on the half wearer the fixed controller is stable on {half[0]} of {len(SEEDS)} seeds "
        f"of the walkon plant and the adaptive one on {half[1]}; on Table 2's wearer the adaptation "
        f"changes the tracking error of a seed by {100 * (lo - 1):+.0f} % to {100 * (hi - 1):+.0f} %, better on "
        "average on one plant and worse on the other; `adapt` stays off by default (below, \"The default\").", "",
        "Everything below comes from one command (minutes), which writes `docs/adaptation.csv` (one row "
        "per run), `docs/adaptation.json` (the rest) and this document from them:", "",
        "    python benchmarks/adaptation_doc.py", "",
        "`python benchmarks/adaptation_doc.py --check` runs it afresh into a temporary folder and fails on "
        "any difference from the committed files; `tests/test_docs.py` checks that this document is what "
        "the committed data render and reruns some of the runs (walkon, seed 1) against their rows. "
        "`python benchmarks/adaptation.py` runs any subset of the cases and prints them.", ""]


def _one_x_spread(R: Rows) -> tuple[float, float]:
    """The least and largest adaptive / fixed RMS of a seed on Table 2's wearer (both plants, every seed)."""
    ratios = [a / f for plant in PLANTS for a, f in zip(R.rms(plant, "1x", "adaptive"), R.rms(plant, "1x", "fixed"))]
    ratios += [a / f for a, f in zip(R.rms("walkon", "1x", "adaptive", setting="seeds 4-6"),
                                     R.rms("walkon", "1x", "fixed", setting="seeds 4-6"))]
    return min(ratios), max(ratios)


def _setup(R: Rows, data: dict) -> list[str]:
    v, t = data["verify"], data["timing"]["run_10s_s"]
    lines = [
        "## The runs", "",
        "GACPP with its defaults (DC-matched allowance filter, Q of order 3 at 45 Hz), 10 s of walking "
        "(40 s for the drifts), seeds 1, 2, 3 of the plant's random effects (Table 2's step-to-step "
        "variation of J and B, the wearer's crutch impacts and trunk lean). RMS tracking error in degrees "
        "after the first gait cycle; `U` marks a run that is not stable (`gacpp/cosim/metrics.py`: the torque "
        "went from one limit to the other within a gait phase, chattered, or the error reached 20 deg).", "",
        "The nominal models of the wearer:", "",
        "* `fixed`: Table 2's means (`adapt = false`), the paper's controller;",
        "* `adaptive`: `adapt = true` with the defaults of its parameters;",
        "* `true-mean`: the fixed controller given the wearer's true means: Table 2's means times the "
        "wearer's factors averaged over the run (for the drifts, the factor's mean over the 40 s: 1.625 and "
        "0.6875 on the swing B); on Table 2's wearer it is `fixed`;",
        "* `oracle`: the fixed controller given the plant's true J and B at every instant: before each step "
        "the J and B of the plant's current segment (its draw of the variation, times the wearer's factor) "
        "become the phase's nominal model (`GacppController.set_nominal`, the filters keeping their "
        "memory; `OracleController` in `benchmarks/adaptation.py`). The plant draws a segment's values when "
        "the segment starts, so at the first sample of each segment the phase keeps its previous segment's "
        "model;",
        "* `oracle-margin`: the oracle with B at `adapt_b_margin` = 0.9 of the true B, the value the "
        "adaptive controller aims at.", "",
        "The wearers are the plant's own parameters (`plants/README.md`, \"The wearer\"): factors on J and B "
        "per phase, and their drift along a ramp (evaluated at each segment's start):", "",
        "| wearer | plant parameters | length |", "|---|---|---|"]
    for name, w in A.WEARERS.items():
        sets = ", ".join(f"`{s.split('.', 1)[1]}`" for s in A.wearer_sets(w)) or "(none)"
        lines.append(f"| {WEARER_LABEL[name]} | {sets} | {w.duration:g} s |")
    lines += [
        "",
        "The plants: `walkon` (hardware-like: two-mass transmission, 1-kHz torque lag, 14-bit encoder, one "
        "1-ms bus cycle of delay, Table 2's variation, the wearer's disturbances) and `backlash` (walkon with "
        "a 3-arcmin play in the transmission); `ideal` (Table 2's means, nothing random) for the default's "
        "cost.", ""]
    engine = ("The runs with a fixed or adaptive model run on the C FMUs (GacppControllerC, ExoKneePlantC, "
              "GaitPatternC) under the project's master; the oracles need the plant's J and B between steps "
              "and run in-process (the libraries, no FMU).")
    if v is not None:
        same = "every figure alike" if v["equal"] == v["runs"] else f"{v['equal']} of them alike"
        engine += (f" Each of the {v['runs']} FMU runs was repeated in-process: {same} to 1e-9 (RMS, maxima, "
                   "saturation, chatter, the nominal/true ratios, the updates, stability)")
        engine += "." if v["equal"] == v["runs"] else ": " + "; ".join(v["differences"]) + "."
        rate_c, rate_i = v["simulated_s"] / v["wall_s"]["c"], v["simulated_s"] / v["wall_s"]["inprocess"]
        engine += (f" On the machine that wrote this (shared, timings are indicative) the C FMUs walked "
                   f"{rate_c:.0f} s per second of wall time, the in-process engine {rate_i:.0f}")
    engine += (f"; one 10-s walk took {t['c']:.2f} s on the C FMUs, {t['python']:.2f} s on the pythonfmu "
               f"FMUs and {t['inprocess']:.2f} s in-process (least of three).")
    return lines + [engine, ""]


def _results(R: Rows, data: dict) -> list[str]:
    lines = ["## Results", "",
             "RMS tracking error [deg] for seeds 1, 2, 3 (`U`: not stable):", ""]
    for plant in PLANTS:
        lines += [f"### {plant}", "", "| wearer | " + " | ".join(f"`{m}`" for m in MODELS) + " |",
                  "|---|" + "---|" * len(MODELS)]
        for w in A.WEARERS:
            lines.append(f"| {WEARER_LABEL[w]} | " + " | ".join(_seeds(R.get(plant, w, m)) for m in MODELS) + " |")
        lines.append("")
    lines += ["Torque at its limit (fraction of the samples, largest over the seeds):", "",
              "| plant | wearer | " + " | ".join(f"`{m}`" for m in MODELS) + " |", "|---|---|" + "---|" * len(MODELS)]
    for plant in PLANTS:
        for w in A.WEARERS:
            cells = [f"{max(r['saturation_fraction'] for r in R.get(plant, w, m)):.3f}" for m in MODELS]
            lines.append(f"| {plant} | {WEARER_LABEL[w]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += _reading(R)
    return lines


def _mean_cell(R: Rows, plant: str, w: str, m: str) -> str:
    s = R.stable(plant, w, m)
    return f"{R.mean(plant, w, m):.4f}" + ("" if s == len(SEEDS) else f" ({len(SEEDS) - s} of {len(SEEDS)} U)")


def _reading(R: Rows) -> list[str]:
    lines = ["What the table says (means over the seeds):", ""]
    for plant in PLANTS:
        def m(w, model):
            return _mean_cell(R, plant, w, model)
        told = min(R.mean(plant, "0.5x", k) for k in ("true-mean", "oracle"))
        gap = 100 * (R.mean(plant, "0.5x", "adaptive") / told - 1)
        per_seed = [x / f for k in ("adaptive", "oracle", "oracle-margin")
                    for x, f in zip(R.rms(plant, "1x", k), R.rms(plant, "1x", "fixed"))]
        lines += [
            f"* {plant}, the half wearer: fixed {m('0.5x', 'fixed')}; adaptive {m('0.5x', 'adaptive')}, "
            f"true-mean {m('0.5x', 'true-mean')}, oracle {m('0.5x', 'oracle')}. A wearer lighter than the "
            "models puts nominal / true B at 2, beyond the swing loop's limit (below, \"The guards\"): the "
            f"fixed controller bangs between the torque limits; the adaptive one comes within {gap:.0f} % of the "
            "better of the two that are told the truth.",
            f"* {plant}, swing B drifting to 0.5x: fixed {m('swing-B-down', 'fixed')}, true-mean "
            f"{m('swing-B-down', 'true-mean')}; adaptive {m('swing-B-down', 'adaptive')}, oracle "
            f"{m('swing-B-down', 'oracle')}. No fixed model serves a knee that changes: the mean over the "
            "run is too low at the start and too high at the end.",
            f"* {plant}, the heavy wearers (2x, swing B drifting to 2x): nominal models lighter than the knee are "
            f"on the stable side; the fixed controller stays stable ({m('2x', 'fixed')}, "
            f"{m('swing-B-up', 'fixed')}) and the adaptive one tracks better ({m('2x', 'adaptive')}, "
            f"{m('swing-B-up', 'adaptive')}). On the 2x wearer every model has the torque at its limit in "
            "about 2 % of the samples: the heavier knee needs more than 115 N m at the peaks.",
            f"* {plant}, Table 2's wearer: fixed {m('1x', 'fixed')}, adaptive {m('1x', 'adaptive')}, oracle "
            f"{m('1x', 'oracle')}, oracle-margin {m('1x', 'oracle-margin')}. Against the fixed controller's, a "
            f"seed's figure moves by {100 * (min(per_seed) - 1):+.0f} % to {100 * (max(per_seed) - 1):+.0f} % with "
            "any of the other models, the oracle's included: the error is dominated by the wearer's "
            "disturbances, and knowing the true J and B of every step does not reliably reduce it."]
    lines.append("")
    return lines


def _estimates(R: Rows) -> list[str]:
    lines = ["## What the adaptation converges to", "",
             "Nominal / true J and B of the adaptive runs over their last 5 s (mean over the rows of the phase "
             "and over the seeds; the model in use for each row's torque against the plant's value), and the "
             "updates of each phase's model per run (mean):", "",
             "| plant | wearer | stance J | stance B | swing J | swing B | updates stance, swing |",
             "|---|---|---|---|---|---|---|"]
    for plant in PLANTS:
        for w in A.WEARERS:
            rs = R.get(plant, w, "adaptive")
            cells = [f"{np.mean([r[f'{q}_ratio_{ph}'] for r in rs]):.3f}" for ph in ("stance", "swing")
                     for q in ("j", "b")]
            ups = ", ".join(f"{np.mean([r[f'updates_{ph}'] for r in rs]):.1f}" for ph in ("stance", "swing"))
            lines.append(f"| {plant} | {WEARER_LABEL[w]} | " + " | ".join(cells) + f" | {ups} |")
    sw, st = _b_ratios(R, "swing"), _b_ratios(R, "stance")
    heavy = np.mean([r["j_ratio_stance"] for r in R.get("walkon", "2x", "adaptive")])
    ups = {w: np.mean([r["updates_stance"] for r in R.get("walkon", w, "adaptive")]) for w in ("1x", "2x")}
    jsw = {w: np.mean([r["j_ratio_swing"] for r in R.get("walkon", w, "adaptive")]) for w in ("1x", "swing-B-up")}
    lines += ["",
              f"The swing model follows: its B ends at {min(sw):.2f} to {max(sw):.2f} of the true one over every "
              "run, near the 0.9 it aims at (`adapt_b_margin`), and it is updated at nearly every check (five "
              "per 1-s phase). Its J follows less well: nominal / true "
              f"{jsw['1x']:.2f} on Table 2's wearer but {jsw['swing-B-up']:.1f} once the swing B has doubled, a "
              "bias this study does not explain; the swing loop hardly depends on J (below). The stance model is "
              f"less sure: its B ends at {min(st):.2f} to {max(st):.2f} of the true one. In stance the knee moves "
              "little and the wearer's impacts and trunk lean act as torque the estimator does not model; on the "
              "2x wearer the estimate fails the standard-error test (`adapt_max_rel_se`) at nearly every check "
              f"({ups['2x']:.0f} update of the stance model per run against {ups['1x']:.0f} on Table 2's wearer), "
              f"and its stance J stays at the initial model (nominal / true {heavy:.2f}). The stance loop "
              "tolerates it: its B limit (2.0 to 2.5, below) is above every stance ratio reached.", ""]
    return lines


def _b_ratios(R: Rows, phase: str) -> list[float]:
    return [r[f"b_ratio_{phase}"] for p in PLANTS for w in A.WEARERS for r in R.get(p, w, "adaptive")]


def _default(R: Rows, data: dict) -> list[str]:
    t = data["timing"]["python_controller"]
    w1 = [a / f for a, f in zip(R.rms("walkon", "1x", "adaptive"), R.rms("walkon", "1x", "fixed"))]
    w1 += [a / f for a, f in zip(R.rms("walkon", "1x", "adaptive", setting="seeds 4-6"),
                                 R.rms("walkon", "1x", "fixed", setting="seeds 4-6"))]
    bl = R.get("backlash", "1x", "adaptive")
    blf = R.get("backlash", "1x", "fixed")
    ideal = {m: R.rms("ideal", "1x", m)[0] for m in ("fixed", "adaptive", "oracle", "oracle-margin")}
    ideal0 = R.rms("ideal", "1x", "adaptive", setting="adapt_delay=0")[0]
    return [
        "## The default: `adapt` off", "",
        "`controller.adapt` is false by default, for these reasons, each measured here:", "",
        f"* On the wearer the models were identified on it buys nothing sure. Walkon, seeds 1-6: adaptive / "
        f"fixed RMS {', '.join(f'{x:.2f}' for x in w1)} (mean {np.mean(w1):.2f}); backlash, seeds 1-3: "
        f"{_seeds(bl)} against {_seeds(blf)}; the ideal plant (nothing random, the models exact): "
        f"{ideal['adaptive']:.4f} against {ideal['fixed']:.4f} fixed ({ideal0:.4f} with `adapt_delay = 0`, "
        f"the ideal plant's own torque delay); there the oracle is the fixed controller ({ideal['oracle']:.4f}) "
        f"and the oracle with the 0.9 margin on B tracks at {ideal['oracle-margin']:.4f}: the margin is what "
        "costs where the models are right.",
        "* The estimator needs what a default cannot know: the plant's torque delay in samples "
        "(`adapt_delay`: 1 for the walkon plant's bus cycle, 0 for the ideal plant, one more under a Jacobi "
        "master) and the gravity terms of eq. 3 (`adapt_mgl_stance`, `adapt_mgl_swing`).",
        "* Every documented result, the paper's reproduction first, is the fixed controller's.",
        f"* The Python controller's step costs {t['step_adapt_true_us'] / t['step_adapt_false_us']:.1f} times "
        f"as much ({t['step_adapt_true_us']:.1f} against {t['step_adapt_false_us']:.1f} us here), a redesign "
        f"of one phase {t['redesign_us']:.0f} us (at most one per check); the C controller repeats the same "
        "operations (`docs/controller.md`).", "",
        "Turn it on for a wearer the models were not identified on, or one that changes, with `adapt_delay` "
        "set to the plant's torque delay in samples.", ""]


def _ablations(R: Rows) -> list[str]:
    lines = ["## The adaptation's parameters, one at a time", "",
             "Adaptive runs on the walkon plant with one parameter changed (RMS [deg], seeds 1, 2, 3; the first "
             "row is the defaults):", "",
             "| setting | " + " | ".join(WEARER_LABEL[w] for w in A.WEARERS) + " |",
             "|---|" + "---|" * len(A.WEARERS),
             "| defaults | " + " | ".join(_seeds(R.get("walkon", w, "adaptive")) for w in A.WEARERS) + " |"]
    for setting, _ in ABLATIONS:
        lines.append(f"| `{setting}` | " + " | ".join(_seeds(R.get("walkon", w, "adaptive", setting=setting))
                                                   for w in A.WEARERS) + " |")

    def mean(setting, w):
        return float(np.mean(R.rms("walkon", w, "adaptive", setting=setting)))

    def worst(setting, w):
        return max(R.rms("walkon", w, "adaptive", setting=setting))

    def ratio(setting, ph, q="b"):
        return float(np.mean([r[f"{q}_ratio_{ph}"] for r in R.get("walkon", "1x", "adaptive", setting=setting)]))

    lines += [
        "",
        f"* `adapt_b_margin` (0.9; means over the seeds): 0.8 costs tracking on Table 2's wearer "
        f"({mean('adapt_b_margin=0.8', '1x'):.4f} against {mean('', '1x'):.4f}); 1.0, the nominal on the side of "
        "the loop's limit with nothing for the estimate's noise or its lag behind a falling B, tracks worse on "
        f"Table 2's wearer ({mean('adapt_b_margin=1', '1x'):.4f}) and on the falling B (worst seed "
        f"{worst('adapt_b_margin=1', 'swing-B-down'):.4f} against {worst('', 'swing-B-down'):.4f}).",
        f"* `adapt_J` (true): without it the half wearer tracks better ({mean('adapt_J=false', '0.5x'):.4f} "
        f"against {mean('', '0.5x'):.4f}), and Table 2's wearer ({mean('adapt_J=false', '1x'):.4f}) and a "
        f"falling swing B ({mean('adapt_J=false', 'swing-B-down'):.4f} against {mean('', 'swing-B-down'):.4f}) "
        "worse.",
        f"* `adapt_delay` (1): 0 misaligns the walkon plant's torque by one sample: the swing J ends at "
        f"{ratio('adapt_delay=0', 'swing', 'j'):.2f} x the true one instead of {ratio('', 'swing', 'j'):.2f} "
        f"(B {ratio('adapt_delay=0', 'swing'):.2f} against {ratio('', 'swing'):.2f}; offline the misaligned fit "
        "is off by a factor of two to three, `docs/reproduction.md`, claim 6: online the rate limits and the "
        f"standard-error test hold it), and Table 2's wearer tracks at {mean('adapt_delay=0', '1x'):.4f}.",
        f"* `adapt_max_factor` (5): 1.4 keeps the swing nominal below the bound where the map finds it unstable "
        f"for a wearer equal to the initial model (below); it costs the heavy wearers: 2x "
        f"{mean('adapt_max_factor=1.4', '2x'):.4f} against {mean('', '2x'):.4f}, swing B to 2x "
        f"{mean('adapt_max_factor=1.4', 'swing-B-up'):.4f} against {mean('', 'swing-B-up'):.4f}.", ""]
    return lines


def _guards(R: Rows, data: dict) -> list[str]:
    rob = data["robustness"]
    g = rob["guards"]
    st, sw = rob["phases"]["stance"], rob["phases"]["swing"]
    sw_end = _b_ratios(R, "swing")
    capped = ", ".join(f"{ph}: {'yes' if ok else 'no'}" for ph, ok in rob["max_factor_1_4_all_stable"].items())
    lines = [
        "## The guards and the loop analysis", "",
        "The loop's stability depends almost only on nominal B / true B. The robustness map (`gacpp analyze`, "
        "`gacpp/core/robustness.py`: the default controller's loop, frozen in each phase, around the walkon "
        "plant's linear part, nominal J and B scaled by 1/4 to 4; the loops have the controller's own filters) "
        f"puts the swing loop's limit at a B ratio of {sw['unstable_from_b_ratio_at_j1']:.2f} at the true J "
        f"({sw['unstable_from_b_ratio_range'][0]:.2f} to {sw['unstable_from_b_ratio_range'][1]:.2f} over J "
        f"ratios 1/4 to 4) and the stance loop's at {st['unstable_from_b_ratio_at_j1']:.2f} "
        f"({st['unstable_from_b_ratio_range'][0]:.2f} to {st['unstable_from_b_ratio_range'][1]:.2f}); both "
        "are stable down to a B ratio of 1/4, and the swing loop's poles are fastest at a B ratio of "
        f"{rob['swing_fastest_b_ratio']:.2f}. A nominal model lighter than the knee is safe, a heavier one is "
        "not: hence a lighter wearer is the fixed controller's failure and a heavier one is not.", "",
        "The map takes the adaptation's own guards, the controller's `adapt_*` parameters "
        f"(`{g['factor_min']:g}` .. `{g['factor_max']:g}` x the initial model, at most x{g['rate_up']:g} up "
        f"and /{g['rate_down']:g} down per update, one update per {g['update_rows']} samples of a phase, "
        f"nominal B = {g['b_margin']:g} x the estimate), and says what they let the nominal reach for a wearer "
        "equal to the initial model:", "",
        "| phase | every reachable nominal stable | reachable B stable up to | updates to get there | "
        "B estimate / true B that takes it there | a right estimate (B x0.9) |", "|---|---|---|---|---|---|"]
    for phase, p in rob["phases"].items():
        edge = p["unstable_from_b_ratio"]
        lines.append(
            f"| {phase} | {'yes' if p['all_stable'] else 'no'} (worst pole {p['worst']['modulus']:.3f} at J "
            f"x{p['worst']['j_ratio']:.2g}, B x{p['worst']['b_ratio']:.2g}) | "
            f"x{edge:.2f} (the lowest J) | {p['updates_to_unstable_up']} ({p['time_to_unstable_up_s']:.2g} s) | "
            f"{p['estimate_over_true_to_unstable_up']:.2f} | "
            f"{'stable' if p['margin_stable'] else 'not stable'} (pole {p['margin_max_modulus']:.3f}) |")
    lines += [
        "",
        "So the guards do not make the adaptation safe by themselves, in either phase: bounds of 0.2 to 5 "
        "times the initial model reach nominal models that are unstable, from B "
        f"x{sw['unstable_from_b_ratio']:.2f} in swing and x{st['unstable_from_b_ratio']:.2f} in stance, in "
        f"{sw['updates_to_unstable_up']} and {st['updates_to_unstable_up']} updates. Bounds relative to the "
        "initial model cannot do it anyway: what matters is nominal / true, and on a lighter wearer the "
        "initial model itself is beyond the limit (the half wearer starts at B x2). What keeps the adaptive "
        "runs stable is the estimate: the nominal B is 0.9 x the estimate, which a right estimate puts on the "
        "stable side in both phases for every reachable J, and reaching the swing limit takes a B estimate "
        f"{sw['estimate_over_true_to_unstable_up']:.2f} x the true one (stance "
        f"{st['estimate_over_true_to_unstable_up']:.2f}), an error the standard-error test "
        "lets through only from a bias: the error is more than twice the largest relative standard error it "
        f"accepts (25 %). Every adaptive run above ended with the swing B at {min(sw_end):.2f} to "
        f"{max(sw_end):.2f} of the true one. The bounds do limit how fast a biased estimate can do harm: raising "
        "the nominal is the slow direction (x1.25 per update against /2.5 down), so the swing limit is "
        f"{sw['updates_to_unstable_up']} updates ({sw['time_to_unstable_up_s']:.2g} s of swing) away. An upper "
        f"bound of 1.4 (`adapt_max_factor`) keeps every reachable nominal stable ({capped}) for a wearer equal "
        "to the initial model, and so for any heavier one, at the cost measured above on heavy wearers; it "
        "does nothing for a lighter wearer. The default keeps 5: a bound that holds for some wearers only is "
        "not a guarantee, and the loss on heavy wearers is measured.", ""]
    return lines


def _compare(data: dict) -> list[str]:
    c = data["compare"]
    sets = " ".join(f"--set {s}" for s in c["sets"])
    lines = ["## `gacpp compare` on a wearer", "",
             "`gacpp compare` runs on any wearer through the plant's parameters; when they set a wearer other "
             "than Table 2's the table gains the adaptive GACPP (`gacpp-dc-adapt`, beyond the paper) and each "
             "row names the wearer. The half wearer on the walkon plant:", "",
             f"    gacpp compare {sets}", "",
             "(here on the C FMUs, seeds 1-3, 10 s; the command's default FMUs give the same numbers):", "",
             "| variant | RMS error [deg] (mean, worst seed) | max abs tau [N m] | saturation | chatter [N m] "
             "| stable |",
             "|---|---|---|---|---|---|"]
    for r in c["rows"]:
        stable = "yes" if r["stable"] else f"no ({r['stable_runs']} of {r['seeds']})"
        lines.append(f"| {r['variant']} | {r['rms_error_deg']:.4f}, {r['rms_error_deg_max']:.4f} | "
                     f"{r['max_abs_tau_nm']:.1f} | {r['saturation_fraction']:.3f} | {r['chatter_index']:.3f} | "
                     f"{stable} |")
    lost = [r["variant"] for r in c["rows"] if not r["stable"]]
    held = [r["variant"] for r in c["rows"] if r["stable"]]
    return lines + ["", f"Not stable on every seed: {', '.join(lost) or 'none'}; stable: {', '.join(held) or 'none'}.",
                    ""]


def _sweep(data: dict) -> list[str]:
    s = data["sweep"]
    f, a = s["by_adapt"]["false"], s["by_adapt"]["true"]
    return [
        "## A sweep over wearers", "",
        "`examples/sweep_wearer.toml` draws 100 knees (Latin hypercube: B factors 0.4 to 2.5, J factors 0.5 to "
        "2, log scale, per phase; the walkon plant with its variation and disturbances) and walks each with "
        f"`adapt` off and on ({s['runs']} runs of {s['duration_s']:g} s, on the C FMUs: `fmus = \"native\"`):", "",
        "    gacpp sweep examples/sweep_wearer.toml --out out/sweep-wearer && gacpp sweep-report out/sweep-wearer",
        "",
        "The same runs one after the other (the sweep's metrics and failure reasons, without Dask):", "",
        "| `adapt` | runs | failed | reasons | median RMS of the good runs [deg] | failed with swing B < 0.7x | "
        "failed with stance B < 0.5x | failed with stance B > 2.3x | other failures |",
        "|---|---|---|---|---|---|---|---|---|"] + [
        f"| {k} | {v['runs']} | {v['failed']} | {', '.join(v['reasons']) or '-'} | "
        f"{v['median_rms_good']:.4f} | {v['failed_b_swing_below_0_7']} of {v['runs_b_swing_below_0_7']} | "
        f"{v['failed_b_stance_below_0_5']} | {v['failed_b_stance_above_2_3']} of {v['runs_b_stance_above_2_3']} | "
        f"{len(v['failed_other'])} |" for k, v in (("false", f), ("true", a))] + [
        "",
        "With fixed models the failures are the light wearers, where nominal / true B passes the loop's limits "
        "(swing 1.4-1.8, stance about 2; Table 2's step-to-step variation on top), and the heaviest stance. "
        "With the adaptation what fails is the heaviest stance only, where the knee needs more torque than the "
        "115-N m limit gives for more than the sweep's 5 % of the window (`saturated`), with either controller."
        + (" The other failures of the fixed models are near those bounds: " + "; ".join(
            f"swing B x{o['B_swing_factor']:.2f}, stance B x{o['B_stance_factor']:.2f} (J x{o['J_swing_factor']:.2f}, "
            f"x{o['J_stance_factor']:.2f}): {o['error'].split(' (')[0]}" for o in f["failed_other"]) + "."
           if f["failed_other"] else ""), ""]


def _plot() -> list[str]:
    return [
        "## The plot", "",
        "`gacpp simulate` draws the tracking error on a panel of its own and, when the nominal models change "
        "during the run, the models in use against the plant's true J and B of each segment (the plant "
        "outputs them): the adaptive controller on the swing B drifting to 0.5x, seed 1,", "",
        "    gacpp simulate --set controller.adapt=true --set plant.B_swing_drift=-0.5 --duration 40 "
        "--set plant.seed=1", "",
        f"![the adaptive controller on a drifting swing B]({FIGURE.as_posix()})", ""]


# ================================================================================================
# the check
# ================================================================================================
def compare_csv(a: Path, b: Path, rel: float = 1e-9) -> list[str]:
    """The differences between the adaptation.csv files of folders ``a`` and ``b`` (numbers to ``rel``)."""
    ra, rb = read_rows(a), read_rows(b)
    if len(ra) != len(rb):
        return [f"{CSV_NAME}: {len(ra)} rows against {len(rb)}"]
    out = []
    for x, y in zip(ra, rb):
        case = f"{x['plant']} {x['wearer']} {x['model']} seed {x['seed']} {x['setting']}".rstrip()
        for k in COLUMNS:
            u, v = x[k], y[k]
            if isinstance(u, float):
                if not (math.isnan(u) and math.isnan(v)) and not math.isclose(u, v, rel_tol=rel, abs_tol=1e-12):
                    out.append(f"{case}: {k} {u!r} != {v!r}")
            elif u != v:
                out.append(f"{case}: {k} {u} != {v}")
    return out


def _deterministic(data: dict) -> dict:
    """The JSON data less what differs from one execution to the next (timings)."""
    out = {k: v for k, v in data.items() if k != "timing"}
    if out.get("verify"):
        out["verify"] = {k: v for k, v in out["verify"].items() if k != "wall_s"}
    return out


def check(build: Path, run: bool) -> int:
    committed = ROOT / "docs"
    problems = []
    if run:
        with tempfile.TemporaryDirectory() as tmp:
            fresh = Path(tmp)
            generate(fresh, build, with_figure=False)
            problems += compare_csv(committed, fresh)
            a = _deterministic(json.loads((committed / JSON_NAME).read_text()))
            b = _deterministic(json.loads((fresh / JSON_NAME).read_text()))
            if json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
                problems.append(f"{JSON_NAME}: the deterministic data differ")
    text = render(committed)
    old = (committed / MD_NAME).read_text()
    if text != old:
        problems += list(difflib.unified_diff(old.splitlines(), text.splitlines(), "committed", "rendered",
                                              lineterm=""))[:40]
    for p in problems:
        print(p)
    print("adaptation.md and its data: " + ("up to date" if not problems else f"{len(problems)} difference(s)"))
    return 1 if problems else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--build-dir", default="build", help="where the FMUs are (gacpp build)")
    ap.add_argument("--out", default=str(ROOT / "docs"), help="folder of the document and its data")
    ap.add_argument("--no-verify", action="store_true", help="do not repeat the FMU runs in-process")
    ap.add_argument("--check", action="store_true", help="compare a fresh run with the committed files")
    ap.add_argument("--no-run", action="store_true", help="with --check: only render the committed data")
    args = ap.parse_args()
    build = Path(args.build_dir)
    if args.check:
        return check(build, not args.no_run)
    generate(Path(args.out), build, verify_engines=not args.no_verify)
    print(f"wrote {Path(args.out) / MD_NAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
