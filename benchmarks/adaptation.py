"""Adaptive GACPP against the fixed controller: every figure of docs/controller.md's tables.

The walkon plant (10 s, seeds 1-3 unless given), GACPP defaults, ``controller.adapt`` false and
true, on

* ``nominal``: the plant as it is (Table 2 means, step-to-step variation within Table 2);
* ``half``: every J and B of the plant (means and ranges) at half of Table 2;
* ``drift_up`` / ``drift_down``: the swing damping scaled from 1x to 2x (0.5x) over 30 s, 40 s
  of walking, in-process only: a subclass of the plant scales the B drawn at each swing onset by
  ``1 + (f - 1) min(t / 30 s, 1)`` (in steps of 0.1 %) at every step;

with the engines ``inprocess`` (the library), ``fmu`` (GacppController.fmu with the project's
plant and pattern FMUs) and ``fmu-c`` (GacppControllerC.fmu in the controller role). It prints
one line per case: RMS tracking error [deg] per seed (``U``: not stable), and for the adaptive
runs the ratio to the fixed controller on the nominal wearer. ``--oracle`` adds the fixed
controller given the half wearer's true means. ``--timing`` prints the cost of a controller step
(Python, adaptation off and on) and of a redesign of one phase.

    python benchmarks/adaptation.py [--engines inprocess,fmu,fmu-c] [--seeds 1,2,3] [--cases ...]
                                    [--set controller.NAME=VALUE ...] [--oracle] [--timing]
                                    [--build-dir build]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from gacpp.plants import TABLE2, KneePlant

from gacpp.core.controller import GacppController
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess

RAMP_S = 30.0


class DriftingPlant(KneePlant):
    """The plant with the damping of ``phase`` scaled by ``1 + (factor - 1) min(t / ramp_s, 1)``."""

    def __init__(self, config, factor: float, ramp_s: float = RAMP_S, phase: str = "swing"):
        super().__init__(config)
        self.factor, self.ramp_s, self.phase = factor, ramp_s, phase
        self._drawn = (None, None)  # (segment, B drawn at its onset)

    def step(self, tau, stance, h):
        same = self._stance is not None and bool(stance) == bool(self._stance)
        if same and bool(self._stance) == (self.phase == "stance"):
            if self._drawn[0] != self._segment:
                self._drawn = (self._segment, self._B)
            scale = round(1.0 + (self.factor - 1.0) * min(self.t / self.ramp_s, 1.0), 3)
            B = self._drawn[1] * scale
            if B != self._B:
                self._B = B
                self._coef_h = None
        super().step(tau, stance, h)


def wearer(factor: float) -> list[str]:
    """``--set`` strings: every J and B of the plant (means, ranges) times ``factor``."""
    out = []
    for ph in ("stance", "swing"):
        for q in ("J", "B"):
            mean, hi, lo = TABLE2[ph][q]
            out += [f"plant.{q}_{ph}={mean * factor!r}", f"plant.{q}_{ph}_max={hi * factor!r}",
                    f"plant.{q}_{ph}_min={lo * factor!r}"]
    return out


CASES = {"nominal": ([], None, 10.0), "half": (wearer(0.5), None, 10.0), "drift_up": ([], 2.0, 40.0),
         "drift_down": ([], 0.5, 40.0)}


def run(engine: str, case: str, adapt: bool, seed: int, sets: list[str], build: Path) -> dict:
    plant_sets, drift, duration = CASES[case]
    all_sets = plant_sets + [f"plant.seed={seed}", f"controller.adapt={str(adapt).lower()}", *sets]
    if engine == "inprocess":
        setup = make_setup("gacpp", "walkon", duration, all_sets)
        plant = DriftingPlant(setup.plant, drift) if drift else None
        return simulate_inprocess(setup, plant=plant).summary
    fmus = {"controller": build / "GacppControllerC.fmu"} if engine == "fmu-c" else None
    return run_cosimulation(mode="gacpp", scenario="walkon", duration=duration, sets=all_sets, fmus=fmus,
                            build_dir=build).summary


def _cell(summary: dict) -> str:
    return f"{summary['rms_error_deg']:.4f}{'' if summary['stable'] else 'U'}"


def timing(n: int = 20000) -> None:
    for adapt in (False, True):
        c = GacppController(adapt=adapt)
        t = time.perf_counter()
        for k in range(n):
            c.step(0.1 + 0.05 * math.sin(0.01 * k), 0.1 + 0.049 * math.sin(0.01 * k - 0.02), (k // 1000) % 2 == 0,
                   0.1)
        print(f"Python controller step, adapt={adapt}: {(time.perf_counter() - t) / n * 1e6:.1f} us")
    c = GacppController(adapt=True)
    t = time.perf_counter()
    for i in range(1000):
        c.set_nominal("swing", 0.005 + 1e-7 * i, 4.9)
    print(f"Python redesign of one phase (set_nominal): {(time.perf_counter() - t) / 1000 * 1e6:.0f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--engines", default="inprocess,fmu,fmu-c")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--cases", default="nominal,half,drift_up,drift_down")
    ap.add_argument("--set", action="append", default=[], help="controller.NAME=VALUE for both runs")
    ap.add_argument("--oracle", action="store_true")
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--build-dir", default="build")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    build = Path(args.build_dir)
    if args.timing:
        timing()
    for engine in args.engines.split(","):
        fixed_nominal = None
        for case in args.cases.split(","):
            if engine != "inprocess" and CASES[case][1] is not None:
                continue  # the drifting plant is an in-process emulation
            fixed = [run(engine, case, False, s, args.set, build) for s in seeds]
            adaptive = [run(engine, case, True, s, args.set, build) for s in seeds]
            if case == "nominal":
                fixed_nominal = fixed
            line = (f"{engine:9s} {case:10s} fixed {' '.join(map(_cell, fixed))} | "
                    f"adaptive {' '.join(map(_cell, adaptive))}")
            if case == "nominal":
                line += " | ratio " + " ".join(f"{a['rms_error_deg'] / f['rms_error_deg']:.2f}"
                                              for a, f in zip(adaptive, fixed_nominal))
            print(line, flush=True)
            if case == "half" and args.oracle:
                true = [f"controller.{q}_{ph}={TABLE2[ph][q][0] * 0.5!r}" for ph in ("stance", "swing") for q in "JB"]
                oracle = [run(engine, case, False, s, args.set + true, build) for s in seeds]
                print(f"{engine:9s} {case:10s} oracle (the true means, fixed) {' '.join(map(_cell, oracle))}")


if __name__ == "__main__":
    main()
