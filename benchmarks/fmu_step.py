"""Microseconds per communication step: the loop of three FMUs against the in-process loop.

Same configuration (GACPP controller, walkon plant, default gait), measured side by side in one
run, alternating the two engines so that machine noise hits both; prints ``name: value`` lines:
the medians and their ratio (target on the reference machine: <= 2.5), and the ratio of the
fastest runs of each engine (the least disturbed pair on a noisy machine). ``master_loop`` says
whether the master's C loop ran (gacpp/cloop.py) or its Python fallback.

Then where a step of the FMU loop goes, from inside: the slaves run in this interpreter (fmpy
loads pythonfmu FMUs in-process), so the time inside each slave's ``do_step`` during the loop
(``inside_do_step_us``) and of its ``step()`` alone, the computation, on the same objects
afterwards (``slave_step_us``); their difference is what the slave base adds per doStep.

Last, the cost of each of the nine FMI calls of a Gauss-Seidel step, each timed from Python
through ctypes (so each includes about 1 us of ctypes call; the C loop does not pay it). With
the shim's value mirror, a get or set in step mode is that ctypes call alone.

    python benchmarks/fmu_step.py [--duration S] [--repeats R] [--build-dir DIR]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import statistics
import sys
import time

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.fmu.registry import ensure_built
from gacpp.cosim.master import CoSimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess


def per_call_us(roles: dict, n: int) -> dict[str, float]:
    """Mean wall time of each FMI call of the Gauss-Seidel step, timed call by call [us]."""
    cs = CoSimulation(roles, {"controller": {"mode": 3}, "plant": {"scenario": 1}})
    with cs:
        f = cs._open
        for rf in f.values():
            d, c = rf._dll, rf._c
            d.fmi2SetupExperiment(c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0, ctypes.c_double(0.0))
            d.fmi2EnterInitializationMode(c)
            d.fmi2ExitInitializationMode(c)

        def arr(role, names):
            return (ctypes.c_uint * len(names))(*[f[role].vars[x].valueReference for x in names])

        plant_out = [v.name for v in f["plant"].md.modelVariables if v.causality == "output" and v.type == "Real"]
        ctl_out = [v.name for v in f["controller"].md.modelVariables if v.causality == "output" and v.type == "Real"]
        calls = {
            "pattern_getReal": (f["pattern"], "fmi2GetReal", arr("pattern", ["theta_ref"]), (ctypes.c_double * 1)()),
            "pattern_getBoolean": (f["pattern"], "fmi2GetBoolean", arr("pattern", ["stance"]), (ctypes.c_int * 1)()),
            "plant_getReal": (f["plant"], "fmi2GetReal", arr("plant", plant_out), (ctypes.c_double * len(plant_out))()),
            "controller_setReal": (f["controller"], "fmi2SetReal", arr("controller", ["theta_ref", "theta"]),
                                   (ctypes.c_double * 2)(0.1, 0.1)),
            "controller_doStep": (f["controller"], None, None, None),
            "controller_getReal": (f["controller"], "fmi2GetReal", arr("controller", ctl_out),
                                   (ctypes.c_double * len(ctl_out))()),
            "plant_setReal": (f["plant"], "fmi2SetReal", arr("plant", ["tau"]), (ctypes.c_double * 1)(-20.0)),
            "plant_doStep": (f["plant"], None, None, None),
            "pattern_doStep": (f["pattern"], None, None, None),
        }
        total = dict.fromkeys(calls, 0.0)
        clock, dbl = time.perf_counter, ctypes.c_double
        for k in range(n):
            for name, (rf, fn, vr, buf) in calls.items():
                t0 = clock()
                if fn is None:
                    rf._dll.fmi2DoStep(rf._c, dbl(k * 1e-3), dbl(1e-3), 1)
                else:
                    getattr(rf._dll, fn)(rf._c, vr, len(vr), buf)
                total[name] += clock() - t0
    return {name: v / n * 1e6 for name, v in total.items()}


_SLAVES = {"controller": "GacppControllerSlave", "plant": "ExoKneePlantSlave", "pattern": "GaitPatternSlave"}


def inside_figures(roles: dict, duration: float) -> dict[str, dict[str, float]]:
    """Per role: microseconds per step inside the slave's do_step during the loop, and in its
    step() alone (called afterwards on the same slave object)."""
    cs = CoSimulation(roles, {"controller": {"mode": 3}, "plant": {"scenario": 1}})
    clock = time.perf_counter
    with cs:
        cs.run(0.01)  # loads the slave modules
        base_module = sys.modules.get("gacpp.fmu_src.base.slave")
        if base_module is None:
            return {}
        base = base_module.FmuSlaveBase
        plain = base.do_step
        spent: dict[str, float] = {}

        def timed(self, t, h):
            t0 = clock()
            ok = plain(self, t, h)
            name = type(self).__name__
            spent[name] = spent.get(name, 0.0) + clock() - t0
            return ok

        base.do_step = timed  # the instances of the next run (after fmi2Reset) use it
        try:
            _, _, info = cs.run(duration)
        finally:
            base.do_step = plain
        n = info["steps"]
        out = {}
        # the instances of that run: the earlier ones (before fmi2Reset) may linger in cycles
        slaves = {type(o).__name__: o for o in gc.get_objects()
                  if type(o).__name__ in spent and o.step_count == n}
        for role, cls in _SLAVES.items():
            slave = slaves.get(cls)
            if slave is None or cls not in spent:
                continue
            t0 = clock()
            for k in range(n):
                slave.step(duration + k * 1e-3, 1e-3)
            out[role] = {"inside": spent[cls] / n * 1e6, "step": (clock() - t0) / n * 1e6}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--build-dir", default="build")
    ap.add_argument("--scenario", default="walkon")
    args = ap.parse_args()
    fmus = ensure_built(args.build_dir)
    roles = {"controller": fmus["controller"], "plant": fmus["plant"], "pattern": fmus["pattern"]}
    n = round(args.duration / 1e-3)
    fmu_us, inproc_us = [], []
    loop = None
    for _ in range(args.repeats):
        r = run_cosimulation(mode="gacpp", scenario=args.scenario, duration=args.duration, fmus=roles)
        fmu_us.append(r.summary["wall_s"] / n * 1e6)
        loop = r.summary.get("master_loop")
        s = simulate_inprocess(make_setup("gacpp", args.scenario, args.duration))
        inproc_us.append(s.summary["wall_s"] / n * 1e6)
    f, i = statistics.median(fmu_us), statistics.median(inproc_us)
    print(f"steps_per_run: {n}")
    print(f"fmu_loop_us_per_step: {f:.2f}")
    print(f"inprocess_us_per_step: {i:.2f}")
    print(f"ratio_fmu_to_inprocess: {f / i:.2f}")
    print(f"ratio_fastest_runs: {min(fmu_us) / min(inproc_us):.2f}")
    print(f"master_loop: {loop}")
    for role, fig in inside_figures(roles, min(args.duration, 5.0)).items():
        print(f"inside_do_step_us[{role}]: {fig['inside']:.2f}")
        print(f"slave_step_us[{role}]: {fig['step']:.2f}")
        print(f"base_overhead_us[{role}]: {fig['inside'] - fig['step']:.2f}")
    calls = per_call_us(roles, min(n, 3000))
    for name, us in calls.items():
        print(f"call_us[{name}]: {us:.2f}")
    print(f"calls_us_total: {sum(calls.values()):.2f}")


if __name__ == "__main__":
    main()
