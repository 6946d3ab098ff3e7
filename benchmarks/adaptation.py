"""Adaptive GACPP against fixed nominal models, on wearers unlike Table 2 (beyond the paper).

One run is a model of the wearer, a wearer, a plant and a seed (GACPP defaults otherwise):

* models: ``fixed`` (the Table 2 means, ``controller.adapt = false``), ``adaptive``
  (``controller.adapt = true``), ``true-mean`` (the fixed controller given the wearer's true
  means: Table 2's means times the wearer's factors averaged over the run), ``oracle`` (the
  fixed controller given the plant's true J and B at every instant: :class:`OracleController`
  sets them from the plant's current segment before each step, from the segment's second
  sample on, so one sample per segment keeps the value of the phase's previous segment) and
  ``oracle-margin`` (the same with B at ``adapt_b_margin`` = 0.9 of the true one, the adaptive
  controller's target);
* wearers (:data:`WEARERS`): the plant's own wearer parameters (``plants/README.md``, "The
  wearer"): ``1x`` (Table 2), ``2x`` and ``0.5x`` (every J and B factor at 2 and 0.5, 10 s),
  ``swing-B-up`` and ``swing-B-down`` (the swing B factor drifting from 1 to 2 and to 0.5 over
  30 s, 40 s of walking);
* plants ``walkon``, ``backlash`` (and ``ideal``); seeds 1, 2, 3 unless given.

Engines: ``c`` (the C FMUs GacppControllerC, ExoKneePlantC, GaitPatternC under the project's
master), ``python`` (the pythonfmu FMUs) and ``inprocess`` (the libraries, no FMU); the oracles
need the in-process engine (the plant's J and B reach the controller between steps). The three
give the same figures (``--check-engines`` compares every run of the C engine with the in-process
one). One line per case: RMS tracking error [deg] per seed (``U``: not stable), the saturated
fraction of the samples, and for adaptive runs the nominal / true B of each phase over the last
5 s (mean), and of J.

    python benchmarks/adaptation.py [--plants walkon,backlash] [--wearers 1x,2x,0.5x,swing-B-up,swing-B-down]
                                    [--models fixed,adaptive,true-mean,oracle] [--seeds 1,2,3]
                                    [--engine c|python|inprocess] [--set ROLE.NAME=VALUE ...]
                                    [--check-engines] [--timing] [--build-dir build]

``--set controller.adapt_b_margin=0.8`` and the like run the study's cases with another
parameter (the reasons of docs/controller.md's adaptation table); ``--timing`` prints the cost of
a Python controller step (adaptation off and on) and of a redesign of one phase.
``benchmarks/adaptation_doc.py`` writes docs/adaptation.md from these runs.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gacpp.core.controller import GacppController
from gacpp.core.paper import TABLE2
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.plants import KneePlant

__all__ = ["Wearer", "WEARERS", "MODELS", "PLANTS", "ENGINES", "C_FMUS", "OracleController", "wearer_sets",
           "true_mean_sets", "run", "run_record", "differences", "timing", "SAME", "B_WINDOW_S"]

PHASES = ("stance", "swing")

#: The C FMUs of the study's ``c`` engine: ``{role: FMU file name}`` in the build folder.
C_FMUS = {"controller": "GacppControllerC.fmu", "plant": "ExoKneePlantC.fmu", "pattern": "GaitPatternC.fmu"}

ENGINES = ("c", "python", "inprocess")
MODELS = ("fixed", "adaptive", "true-mean", "oracle", "oracle-margin")
PLANTS = ("walkon", "backlash", "ideal")

#: Length of the end of a run over which the nominal / true B of an adaptive run is averaged [s].
B_WINDOW_S = 5.0


@dataclass(frozen=True)
class Wearer:
    """A wearer: factors on Table 2's J and B per phase (``{"J_swing": 0.5, ...}``, 1 when left
    out), their drift over ``drift_duration`` from t = 0 (the plant's ``*_drift``), and the run's
    length [s]."""

    name: str
    label: str
    duration: float
    factors: tuple[tuple[str, float], ...] = ()
    drift: tuple[tuple[str, float], ...] = ()
    drift_duration: float = 30.0

    def factor(self, quantity: str) -> float:
        return dict(self.factors).get(quantity, 1.0)

    def mean_factor(self, quantity: str) -> float:
        """The factor averaged over the run (a linear ramp from 0 to ``drift_duration``, then held)."""
        d = dict(self.drift).get(quantity, 0.0)
        ramp = min(self.drift_duration, self.duration)
        mean_r = (0.5 * ramp * ramp / self.drift_duration + (self.duration - ramp)) / self.duration
        return self.factor(quantity) + d * mean_r


_ALL = ("J_stance", "B_stance", "J_swing", "B_swing")

#: The study's wearers, by name.
WEARERS = {w.name: w for w in (
    Wearer("1x", "Table 2 (the identified wearer)", 10.0),
    Wearer("2x", "every J and B at 2x Table 2", 10.0, tuple((q, 2.0) for q in _ALL)),
    Wearer("0.5x", "every J and B at 0.5x Table 2", 10.0, tuple((q, 0.5) for q in _ALL)),
    Wearer("swing-B-up", "swing B drifting 1x to 2x over 30 s", 40.0, drift=(("B_swing", 1.0),)),
    Wearer("swing-B-down", "swing B drifting 1x to 0.5x over 30 s", 40.0, drift=(("B_swing", -0.5),)),
)}


def wearer_sets(w: Wearer) -> list[str]:
    """``--set`` strings of the wearer for the plant (empty for Table 2's)."""
    out = [f"plant.{q}_factor={f!r}" for q, f in w.factors]
    out += [f"plant.{q}_drift={d!r}" for q, d in w.drift]
    if w.drift:
        out.append(f"plant.drift_duration={w.drift_duration!r}")
    return out


def true_mean_sets(w: Wearer) -> list[str]:
    """``controller.J_stance=...`` ...: Table 2's means times the wearer's factors averaged over the run."""
    out = []
    for q in _ALL:
        name, phase = q.split("_")
        out.append(f"controller.{q}={TABLE2[phase][name][0] * w.mean_factor(q)!r}")
    return out


class OracleController(GacppController):
    """The fixed controller given the plant's true J and B at every instant.

    Before each step, when the phase is the one of the plant's current segment, that segment's J
    and ``margin`` x B become the phase's nominal model (:meth:`set_nominal`, the filters keeping
    their memory). The plant draws a segment's values when it starts, inside its step: at the
    first sample of a segment the phase keeps the nominal of its previous segment."""

    def __init__(self, config, plant: KneePlant, margin: float = 1.0) -> None:
        super().__init__(config)
        self.plant, self.margin = plant, float(margin)

    def step(self, theta_ref, theta, stance, theta_ref_preview=None):
        plant = self.plant
        if plant.stance is not None and bool(stance) == plant.stance:
            phase = "stance" if stance else "swing"
            model = (plant.J, self.margin * plant.B)
            if model != self.nominal[phase]:
                self.set_nominal(phase, *model)
        return super().step(theta_ref, theta, stance, theta_ref_preview)


def _sets(model: str, w: Wearer, plant: str, seed: int, extra: list[str]) -> list[str]:
    adapt = "true" if model == "adaptive" else "false"
    sets = [*wearer_sets(w), f"plant.seed={seed}", f"controller.adapt={adapt}"]
    if model in ("true-mean", "oracle", "oracle-margin"):
        sets += true_mean_sets(w)  # the oracle's nominal before the plant's first segment
    return sets + list(extra)


def run(model: str, wearer: str, plant: str, seed: int, *, engine: str = "c", extra: list[str] = (),
        build: Path = Path("build")):
    """One run: the :class:`gacpp.cosim.results.Result` (its ``summary``, the columns in ``data``)."""
    if model not in MODELS:
        raise ValueError(f"model = {model!r}: expected one of {MODELS}")
    if engine not in ENGINES:
        raise ValueError(f"engine = {engine!r}: expected one of {ENGINES}")
    w = WEARERS[wearer]
    sets = _sets(model, w, plant, seed, list(extra))
    if model.startswith("oracle") or engine == "inprocess":
        setup = make_setup("gacpp", plant, w.duration, sets)
        if not model.startswith("oracle"):
            return simulate_inprocess(setup)
        knee = KneePlant(setup.plant)
        margin = setup.controller.adapt_b_margin if model == "oracle-margin" else 1.0
        return simulate_inprocess(setup, controller=OracleController(setup.controller, knee, margin), plant=knee)
    fmus = {role: build / name for role, name in C_FMUS.items()} if engine == "c" else None
    return run_cosimulation(mode="gacpp", scenario=plant, duration=w.duration, sets=sets, fmus=fmus, build_dir=build)


def _in_use(data: dict, name: str, engine: str) -> np.ndarray:
    """The column ``name`` (``B_swing_hat`` ...) as the model in use for each row's torque: the
    in-process engine records that; a controller FMU outputs the model after its step (the one of
    the next row), so its column is shifted by one row."""
    col = np.asarray(data[name], float)
    return col if engine == "inprocess" else np.concatenate([col[:1], col[:-1]])


def _ratio(data: dict, q: str, phase: str, window_s: float, engine: str) -> float:
    """Mean nominal / true ``q`` (J or B) of ``phase`` over the last ``window_s`` of a run (NaN
    without the columns)."""
    if not {q, f"{q}_{phase}_hat", "stance"} <= set(data):
        return math.nan
    t = np.asarray(data["time"], float)
    stance = np.asarray(data["stance"], float) > 0.5
    sel = (t >= t[-1] - window_s) & (stance if phase == "stance" else ~stance)
    sel[1:] &= sel[:-1]  # the first row of a segment reports the plant's previous segment
    if not sel.any():
        return math.nan
    return float(np.mean(_in_use(data, f"{q}_{phase}_hat", engine)[sel] / np.asarray(data[q], float)[sel]))


def _updates(data: dict, phase: str) -> int:
    """How often the nominal model of ``phase`` changed during the run."""
    changes = 0
    for q in ("J", "B"):
        col = data.get(f"{q}_{phase}_hat")
        if col is not None and len(col) > 1:
            changes = max(changes, int(np.count_nonzero(np.diff(np.asarray(col, float)))))
    return changes


def run_record(model: str, wearer: str, plant: str, seed: int, *, engine: str = "c", extra: list[str] = (),
               build: Path = Path("build")) -> dict:
    """One run as a flat row: its case, the metrics, and (adaptive runs) the nominal / true B of each
    phase over the run's last :data:`B_WINDOW_S` (and of J) and the number of updates of each phase's model."""
    t0 = time.perf_counter()
    result = run(model, wearer, plant, seed, engine=engine, extra=extra, build=build)
    wall = time.perf_counter() - t0
    s = result.summary
    engine_used = "inprocess" if model.startswith("oracle") else engine
    row = {"plant": plant, "wearer": wearer, "model": model, "seed": seed, "engine": engine_used,
           "duration_s": WEARERS[wearer].duration}
    for key in ("rms_error_deg", "max_abs_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index"):
        row[key] = float(s.get(key, math.nan))
    row["stable"] = bool(s.get("stable", False))
    for ph in PHASES:
        adaptive = model == "adaptive"
        for q in ("J", "B"):
            ratio = _ratio(result.data, q, ph, B_WINDOW_S, engine_used) if adaptive else math.nan
            row[f"{q.lower()}_ratio_{ph}"] = ratio
        row[f"updates_{ph}"] = _updates(result.data, ph) if adaptive else 0
    row["wall_s"] = wall
    return row


def _cell(row: dict) -> str:
    return f"{row['rms_error_deg']:.4f}{'' if row['stable'] else 'U'}"


def timing(n: int = 20000) -> dict:
    """The cost of a Python controller step [us], adaptation off and on, and of a redesign of one
    phase (:meth:`GacppController.set_nominal`) [us]."""
    out = {}
    for adapt in (False, True):
        c = GacppController(adapt=adapt)
        t = time.perf_counter()
        for k in range(n):
            c.step(0.1 + 0.05 * math.sin(0.01 * k), 0.1 + 0.049 * math.sin(0.01 * k - 0.02), (k // 1000) % 2 == 0,
                   0.1)
        out[f"step_adapt_{str(adapt).lower()}_us"] = (time.perf_counter() - t) / n * 1e6
    c = GacppController(adapt=True)
    t = time.perf_counter()
    for i in range(1000):
        c.set_nominal("swing", 0.005 + 1e-7 * i, 4.9)
    out["redesign_us"] = (time.perf_counter() - t) / 1000 * 1e6
    return out


#: The figures of a row that two engines must give alike.
SAME = ("rms_error_deg", "max_abs_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index",
        "j_ratio_stance", "j_ratio_swing", "b_ratio_stance", "b_ratio_swing", "updates_stance", "updates_swing",
        "stable")


def differences(a: dict, b: dict, rel: float = 1e-9) -> list[str]:
    """The figures of two rows of the same case that differ by more than ``rel`` (relative)."""
    out = []
    for key in SAME:
        x, y = a[key], b[key]
        if isinstance(x, float) and (math.isnan(x) and math.isnan(y)):
            continue
        if isinstance(x, bool) or isinstance(x, int):
            if x != y:
                out.append(f"{key}: {x} != {y}")
        elif not math.isclose(x, y, rel_tol=rel, abs_tol=1e-12):
            out.append(f"{key}: {x!r} != {y!r}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plants", default="walkon,backlash")
    ap.add_argument("--wearers", default=",".join(WEARERS))
    ap.add_argument("--models", default="fixed,adaptive,true-mean,oracle")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--engine", default="c", choices=ENGINES)
    ap.add_argument("--set", action="append", default=[], help="ROLE.NAME=VALUE for every run")
    ap.add_argument("--check-engines", action="store_true", help="repeat every FMU run in-process and compare")
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--build-dir", default="build")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    build = Path(args.build_dir)
    if args.timing:
        t = timing()
        print(f"Python controller step, adapt=False: {t['step_adapt_false_us']:.1f} us")
        print(f"Python controller step, adapt=True: {t['step_adapt_true_us']:.1f} us")
        print(f"Python redesign of one phase (set_nominal): {t['redesign_us']:.0f} us")
    for plant in args.plants.split(","):
        for wearer in args.wearers.split(","):
            for model in args.models.split(","):
                rows = [run_record(model, wearer, plant, s, engine=args.engine, extra=args.set, build=build)
                        for s in seeds]
                line = (f"{plant:9s} {wearer:13s} {model:13s} {' '.join(map(_cell, rows))} | sat "
                        f"{max(r['saturation_fraction'] for r in rows):.3f}")
                if model == "adaptive":
                    line += " | nominal/true " + ", ".join(
                        f"{ph} J {np.mean([r[f'j_ratio_{ph}'] for r in rows]):.3f} B "
                        f"{np.mean([r[f'b_ratio_{ph}'] for r in rows]):.3f}" for ph in PHASES)
                if args.check_engines and not model.startswith("oracle") and args.engine != "inprocess":
                    for s, r in zip(seeds, rows):
                        diff = differences(r, run_record(model, wearer, plant, s, engine="inprocess", extra=args.set))
                        line += f" | seed {s}: " + ("= in-process" if not diff else "; ".join(diff))
                print(line, flush=True)


if __name__ == "__main__":
    main()
