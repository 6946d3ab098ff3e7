"""Microseconds per communication step: the loop of three FMUs against the in-process loop.

Same configuration (GACPP controller, walkon plant, default gait), measured side by side in one
run, alternating the two engines so that machine noise hits both; prints ``name: value`` lines:
the medians and their ratio (target: <= 1.3), and the ratio of the
fastest runs of each engine (the least disturbed pair on a noisy machine). ``master_loop`` says
whether the master's C loop ran (gacpp/cosim/cloop.py) or its Python fallback.

Then what a doStep costs beyond the slave's own ``step()`` (the slaves run in this interpreter:
fmpy loads pythonfmu FMUs in-process): ``base_overhead_us`` (target: <= 1.5) is the FMI shim's
fast doStep, which calls ``step()`` from C; ``python_path_overhead_us`` the path through
pythonfmu and the slave base's ``do_step`` that it replaces (:func:`overhead_figures`);
``slave_step_us`` the computation itself.

Last, the cost of each of the nine FMI calls of a Gauss-Seidel step, each timed from Python
through ctypes (so each includes about 1 us of ctypes call; the C loop does not pay it). With
the shim's value mirror, a get or set in step mode is that ctypes call alone.

    python benchmarks/fmu_step.py [--duration S] [--repeats R] [--build-dir DIR]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import statistics
import sys
import time

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.master import CoSimulation
from gacpp.fmu.registry import ensure_built


def _to_step_mode(opened: dict) -> None:
    """The opened FMUs of a CoSimulation through setupExperiment and initialisation, directly."""
    for rf in opened.values():
        d, c = rf._dll, rf._c
        d.fmi2SetupExperiment(c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0, ctypes.c_double(0.0))
        d.fmi2EnterInitializationMode(c)
        d.fmi2ExitInitializationMode(c)


def per_call_us(roles: dict, n: int) -> dict[str, float]:
    """Mean wall time of each FMI call of the Gauss-Seidel step, timed call by call [us]."""
    cs = CoSimulation(roles, {"controller": {"mode": 3}, "plant": {"scenario": 1}})
    with cs:
        f = cs._open
        _to_step_mode(f)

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


def _per_call_us(fn, args, n: int, blocks: int = 7) -> float:
    """Median over ``blocks`` of the mean time of ``fn(*args)`` in a Python loop of ``n`` [us]."""
    clock = time.perf_counter
    out = []
    for _ in range(blocks):
        t0 = clock()
        for _ in range(n):
            fn(*args)
        out.append((clock() - t0) / n * 1e6)
    return statistics.median(out)


def overhead_figures(roles: dict, n: int = 5000) -> dict[str, dict[str, float]]:
    """Per role: what one doStep costs beyond the slave's own ``step()``.

    Each FMU in step mode; the slave's ``step`` swapped for a function that does nothing; its
    doStep called in a loop through ctypes with the GIL held (``ctypes.PyDLL`` on the FMU's
    binary, as the master's C loop holds it), minus the same loop around a call that returns at
    once (``fmi2GetReal`` of one output, which the shim serves from its mirror: the ctypes call
    and the loop) and minus the call of
    the empty function itself. That is the shim's fast doStep (``base_overhead_us``), and with it
    disarmed, pythonfmu and the slave base's do_step (``python_path_overhead_us``). Then the
    slave's real ``step()`` alone (``slave_step_us``, in a tight loop, so with warm caches)."""
    cs = CoSimulation(roles, {"controller": {"mode": 3}, "plant": {"scenario": 1}})
    out: dict[str, dict[str, float]] = {}
    with cs:
        opened = cs._open
        _to_step_mode(opened)
        mode_step = sys.modules["gacpp.fmu_src.base.declarations"].Mode.STEP

        def nothing(self, t, h):
            pass

        empty = _per_call_us(nothing, (None, 0.0, 1e-3), n)
        for role, rf in opened.items():
            cls_name = _SLAVES.get(role)
            slaves = [o for o in gc.get_objects() if type(o).__name__ == cls_name and o._mode is mode_step]
            if len(slaves) != 1:
                continue
            slave = slaves[0]
            cls, mirror = type(slave), slave._mirror
            lib = ctypes.PyDLL(rf._dll._name, mode=os.RTLD_NOLOAD)
            do_step, get_real = lib.fmi2DoStep, lib.fmi2GetReal
            do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
            get_real.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
            comp, h = rf._c, 1e-3
            clock = [0.0]

            def one_step():
                t = clock[0]
                do_step(comp, t, h, 1)
                clock[0] = t + h

            # a get the shim serves from its mirror: a ctypes call that stays in C
            first = mirror.out_real[0]
            vr, buf = (ctypes.c_uint * 1)(first), (ctypes.c_double * 1)()
            floor = _per_call_us(get_real, (comp, vr, 1, buf), n)
            real_step = cls.step
            cls.step = nothing
            try:
                one_step()  # the first step goes through Python and arms the shim's path
                mirror.arm(slave)  # the shim calls the class's step as it is now
                one_step()
                fast = _per_call_us(one_step, (), n)
                mirror.armed = False  # every doStep through pythonfmu and the base's do_step
                mirror.header.fast = 0
                python = _per_call_us(one_step, (), n)
            finally:
                cls.step = real_step
            t = clock[0]
            step = _per_call_us(real_step, (slave, t, h), n) - empty
            out[role] = {"fast": fast - floor - empty, "python": python - floor - empty, "step": step}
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
    for role, fig in overhead_figures(roles).items():
        print(f"slave_step_us[{role}]: {fig['step']:.2f}")
        print(f"base_overhead_us[{role}]: {fig['fast']:.2f}")
        print(f"python_path_overhead_us[{role}]: {fig['python']:.2f}")
    calls = per_call_us(roles, min(n, 3000))
    for name, us in calls.items():
        print(f"call_us[{name}]: {us:.2f}")
    print(f"calls_us_total: {sum(calls.values()):.2f}")


if __name__ == "__main__":
    main()
