"""Microseconds per controller step (every mode) and per plant step (both scenarios).

Prints ``name: value`` lines; each figure is the median over repeats of a timed batch, with the
cost of an empty Python call measured in the same run for scale.  Targets on the reference
machine: GACPP step <= 5 us, ideal plant step <= 20 us.

    python benchmarks/controller_step.py [--steps N] [--repeats R]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from gacpp.core.controller import MODES, GacppController
from gacpp.plants import GaitPattern, KneePlant, scenario


def _per_call_us(make, n: int, repeats: int) -> float:
    """``make()`` returns a function running ``n`` steps on a fresh object (built untimed)."""
    times = []
    for _ in range(repeats):
        run = make()
        t0 = time.perf_counter()
        run(n)
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    n, reps = args.steps, args.repeats
    pattern = GaitPattern()
    refs = [pattern.reference(k * 1e-3) for k in range(n)]
    thetas = [r + 1e-3 * math.sin(0.01 * k) for k, (r, _) in enumerate(refs)]
    taus = [10.0 * math.sin(0.003 * k) for k in range(n)]

    def empty():
        pass

    def run_empty(m):
        for _ in range(m):
            empty()

    print(f"empty_python_call_us: {_per_call_us(lambda: run_empty, n, reps):.3f}")
    variants = [(m, {}) for m in MODES] + [("gacpp", {"switching": "parallel"}), ("gacpp", {"allowance": "dc"})]
    for mode, extra in variants:
        name = mode + "".join(f"_{v}" for v in extra.values())

        def make_ctrl(mode=mode, extra=extra):
            step = GacppController(mode=mode, **extra).step

            def run(m):
                for k in range(m):
                    r, st = refs[k]
                    step(r, thetas[k], st)

            return run

        print(f"controller_step_us[{name}]: {_per_call_us(make_ctrl, n, reps):.3f}")
    for scen in ("ideal", "walkon"):
        def make_plant(scen=scen):
            step = KneePlant(scenario(scen)).step

            def run(m):
                for k in range(m):
                    step(taus[k], refs[k][1], 1e-3)

            return run

        print(f"plant_step_us[{scen}]: {_per_call_us(make_plant, n, reps):.3f}")


if __name__ == "__main__":
    main()
