"""The native FMUs against the pythonfmu FMUs, side by side in one run.

1. doStep of the controller, GacppControllerC.fmu against GacppController.fmu, both through
   fmpy's FMU2Slave in this process: the ``FMU2Slave.doStep`` method (fmpy's Python wrapper:
   status check, optional call logging) and the raw ctypes binding ``slave.dll.fmi2DoStep``
   (what fmpy's wrapper calls). The inputs change every step (set before the timed call, not
   timed), GACPP defaults, the walking reference. Medians of ``--repeats`` blocks of
   ``--steps`` steps, alternating the two FMUs so machine noise hits both. Each timed call
   includes the timer's own overhead and the ctypes call, printed too (``timer_overhead_us``,
   ``ctypes_call_floor_us``: fmi2DoStep on a NULL component, which returns at once). The same
   steps driven from C (a small timing loop compiled here calls the FMU's fmi2SetReal and
   fmi2DoStep through their function pointers, no Python between calls) give the FMU's own
   cost, ``GacppControllerC_doStep_from_C_us``: what remains of the fmpy figure is ctypes and
   fmpy's wrapper.
2. The walking loop (GACPP, ideal plant, default gait, ``--duration`` s) under the project's
   master with its C stepping loop: the all-native loop (GacppControllerC, ExoKneeIdealC,
   GaitPatternC) against the pythonfmu loop (GacppController, ExoKneePlant with the ideal
   scenario, GaitPattern); ``realtime_factor`` is the simulated time over the loop's wall time
   (``gacpp.cosim.fmu_engine.run_cosimulation``), ``master_loop`` which stepping loop ran. The
   pythonfmu loop once more with the master's Python stepping loop (``GACPP_MASTER_LOOP=python``,
   what runs without a C compiler): ``realtime_factor_ratio_c_master_over_python_master``.

3. The walkon loop (GACPP, the hardware-like plant, ``--duration`` s) under the master's C
   stepping loop: the all-native loop (GacppControllerC, ExoKneePlantC, GaitPatternC) against the
   pythonfmu loop (GacppController, ExoKneePlant, GaitPattern), ``walkon_*_realtime_factor``;
   the two loops give the same numbers bit for bit (tests/test_native_plant.py).
4. The C plant's own doStep, ExoKneePlantC driven from C (a timing loop compiled here: fmi2GetReal
   of theta and omega, a PD with gravity compensation on the default gait, fmi2SetReal and
   fmi2SetBoolean, not timed; fmi2DoStep timed) in each scenario, walking on from one block to
   the next, so the coefficient sets the plant builds as it meets new J, B and linearisation
   cells are in the figure: ``ExoKneePlantC_<scenario>_doStep_from_C_us``.

Targets: C controller doStep <= 1 us through fmpy, all-native real-time factor >= 500 (ideal plant)
and >= 400 (walkon).

    python benchmarks/native.py [--steps N] [--repeats R] [--duration S] [--build-dir DIR] [--no-rebuild]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import math
import os
import statistics
import tempfile
import time
import zipfile
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.fmu.native import build_native, native_spec
from gacpp.fmu.registry import ensure_built
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

H = 1e-3


class Controller:
    """One controller FMU through FMU2Slave, initialised with its defaults."""

    def __init__(self, fmu: Path, unzip: Path):
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(unzip)
        md = read_model_description(str(unzip))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.f = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
                           instanceName=md.modelName)
        self.f.instantiate()
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()
        self.k = 0
        self.in_vr = (ctypes.c_uint * 3)(*[self.vr[n] for n in ("theta_ref", "theta_ref_preview", "theta")])
        self.values = (ctypes.c_double * 3)()

    def block(self, n: int, raw: bool) -> float:
        """Mean wall time of n doSteps [us]; the inputs are set before each (not timed)."""
        f, dll, c = self.f, self.f.dll, self.f.component
        set_real, do_step, vr, values = dll.fmi2SetReal, dll.fmi2DoStep, self.in_vr, self.values
        total = 0.0
        clock = time.perf_counter
        for _ in range(n):
            k = self.k
            values[0] = 0.1 + 0.5 * math.sin(1e-3 * k) ** 2
            values[1] = 0.1 + 0.5 * math.sin(1e-3 * (k + 2)) ** 2
            values[2] = values[0] - 1e-3
            set_real(c, vr, 3, values)
            t = k * H
            if raw:
                t0 = clock()
                do_step(c, t, H, 1)
                total += clock() - t0
            else:
                t0 = clock()
                f.doStep(t, H)
                total += clock() - t0
            self.k = k + 1
        return total / n * 1e6

    def close(self) -> None:
        self.f.terminate()
        self.f.freeInstance()


def floor_figures(dll, n: int) -> dict[str, float]:
    """What every timed call above pays besides the FMU: the two perf_counter calls, and the ctypes
    call itself (fmi2DoStep on a NULL component returns at once) [us]."""
    clock = time.perf_counter
    timer = ctype = 0.0
    for _ in range(n):
        t0 = clock()
        timer += clock() - t0
    do_step = dll.fmi2DoStep
    for k in range(n):
        t0 = clock()
        do_step(None, k * H, H, 1)
        ctype += clock() - t0
    return {"timer_overhead_us": timer / n * 1e6, "ctypes_call_floor_us": ctype / n * 1e6}


# The controller's steps driven from C: the same inputs as Controller.block, set before each
# doStep (not timed), each doStep timed with CLOCK_MONOTONIC; returns the mean in microseconds,
# or -1 when a call does not return fmi2OK.
_C_TIMER = rb"""
#include <math.h>
#include <time.h>
#include "fmi2Functions.h"

double time_steps(fmi2DoStepTYPE *do_step, fmi2SetRealTYPE *set_real, fmi2Component c,
                  const fmi2ValueReference *vr, long k0, long n, double h)
{
    double total = 0.0;
    for (long k = k0; k < k0 + n; k++) {
        fmi2Real v[3];
        struct timespec a, b;
        v[0] = 0.1 + 0.5 * pow(sin(1e-3 * k), 2);
        v[1] = 0.1 + 0.5 * pow(sin(1e-3 * (k + 2)), 2);
        v[2] = v[0] - 1e-3;
        if (set_real(c, vr, 3, v) != fmi2OK) return -1.0;
        clock_gettime(CLOCK_MONOTONIC, &a);
        if (do_step(c, k * h, h, fmi2True) != fmi2OK) return -1.0;
        clock_gettime(CLOCK_MONOTONIC, &b);
        total += (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
    }
    return total / n * 1e-3;
}
"""


# The plant's steps driven from C: PD (Kp 600, Kd 0.6) with gravity compensation on the default
# gait (5 deg base, 7 deg stance and 55 deg swing bumps, 1 s phases), the inputs set before each
# doStep (not timed), each doStep timed; the mean in microseconds, or -1 when a call fails.
_C_PLANT_TIMER = rb"""
#include <math.h>
#include <time.h>
#include "fmi2Functions.h"

double time_plant(fmi2DoStepTYPE *do_step, fmi2SetRealTYPE *set_real, fmi2SetBooleanTYPE *set_bool,
                  fmi2GetRealTYPE *get_real, fmi2Component c, const fmi2ValueReference *vr, long k0, long n, double h)
{
    const double pi = 3.141592653589793, base = 5.0 * pi / 180.0;
    double total = 0.0;
    for (long k = k0; k < k0 + n; k++) {
        double t = k * h, y[2], s, ref, tau, sn;
        int stance = fmod(t, 2.0) < 1.0 - 1e-9;
        fmi2Boolean st = stance ? fmi2True : fmi2False;
        struct timespec a, b;
        if (get_real(c, vr + 2, 2, y) != fmi2OK) return -1.0;
        s = fmod(t, 1.0);
        sn = sin(pi * s);
        ref = base + (stance ? 7.0 : 55.0) * pi / 180.0 * sn * sn;
        tau = 600.0 * (ref - y[0]) - 0.6 * y[1] + (stance ? -70.5 * 9.81 * 0.457 : 11.0 * 9.81 * 0.237) * sin(y[0]);
        if (set_real(c, vr, 1, &tau) != fmi2OK || set_bool(c, vr + 1, 1, &st) != fmi2OK) return -1.0;
        clock_gettime(CLOCK_MONOTONIC, &a);
        if (do_step(c, t, h, fmi2True) != fmi2OK) return -1.0;
        clock_gettime(CLOCK_MONOTONIC, &b);
        total += (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
    }
    return total / n * 1e-3;
}
"""


def _compile_timer(tmp: Path, name: str, source: bytes):
    compiler, headers = find_c_compiler(), fmi2_header_dir()
    if compiler is None or headers is None:
        return None
    lib = tmp / f"{name}.so"
    lib.write_bytes(compile_shared_library(compiler, headers, f"{name}.c", source,
                                           ["-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-Werror"], ["-lm"],
                                           what=f"the C timing loop {name}"))
    fn = getattr(ctypes.CDLL(str(lib)), name)
    fn.restype = ctypes.c_double
    return fn


def c_timer(tmp: Path):
    """The C timing loop above as a ctypes function, or None without a C compiler."""
    fn = _compile_timer(tmp, "time_steps", _C_TIMER)
    if fn is not None:
        fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_long, ctypes.c_long, ctypes.c_double]
    return fn


def plant_figures(fmu: Path, steps: int, repeats: int) -> dict[str, float]:
    """ExoKneePlantC's doStep driven from C [us]: median of ``repeats`` blocks of ``steps`` steps
    per scenario, walking on from block to block (the first block starts a fresh instance)."""
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="gacpp-bench-plant-") as tmp:
        timer = _compile_timer(Path(tmp), "time_plant", _C_PLANT_TIMER)
        if timer is None:
            return out
        timer.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_long, ctypes.c_long, ctypes.c_double]
        unzip = Path(tmp) / "plant"
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(unzip)
        md = read_model_description(str(unzip))
        vr_of = {v.name: v.valueReference for v in md.modelVariables}
        vr = (ctypes.c_uint * 4)(*[vr_of[n] for n in ("tau", "stance", "theta", "omega")])
        for code, scenario in enumerate(("ideal", "walkon", "backlash")):
            f = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier="ExoKneePlantC",
                          instanceName=scenario)
            f.instantiate()
            f.setupExperiment(startTime=0.0)
            f.setInteger([vr_of["scenario"], vr_of["seed"]], [code, 1])
            f.enterInitializationMode()
            f.exitInitializationMode()
            dll = f.dll
            ptrs = [ctypes.cast(getattr(dll, name), ctypes.c_void_p) for name in
                    ("fmi2DoStep", "fmi2SetReal", "fmi2SetBoolean", "fmi2GetReal")]
            blocks = []
            for r in range(repeats):
                us = timer(*ptrs, f.component, ctypes.cast(vr, ctypes.c_void_p), r * steps, steps, H)
                if us < 0:
                    raise RuntimeError(f"ExoKneePlantC ({scenario}) refused a step driven from C")
                blocks.append(us)
            f.terminate()
            f.freeInstance()
            out[f"ExoKneePlantC_{scenario}_doStep_from_C_us"] = statistics.median(blocks)
            out[f"ExoKneePlantC_{scenario}_doStep_from_C_first_block_us"] = blocks[0]
    return out


def block_from_c(timer, ctl: "Controller", n: int) -> float:
    """Mean wall time of n doSteps of ``ctl`` driven from C [us]."""
    dll = ctl.f.dll
    us = timer(ctypes.cast(dll.fmi2DoStep, ctypes.c_void_p), ctypes.cast(dll.fmi2SetReal, ctypes.c_void_p),
               ctl.f.component, ctypes.cast(ctl.in_vr, ctypes.c_void_p), ctl.k, n, H)
    if us < 0:
        raise RuntimeError("the controller refused a step driven from C")
    ctl.k += n
    return us


def do_step_figures(fmus: dict, steps: int, repeats: int) -> dict[str, float]:
    out = {}
    with tempfile.TemporaryDirectory(prefix="gacpp-bench-") as tmp:
        ctls = {name: Controller(fmus[name], Path(tmp) / name) for name in ("GacppControllerC", "GacppController")}
        try:
            times = {(name, raw): [] for name in ctls for raw in (False, True)}
            gc.disable()
            try:
                for name, c in ctls.items():  # warm up
                    c.block(500, False)
                for _ in range(repeats):
                    for raw in (False, True):
                        for name, c in ctls.items():
                            times[(name, raw)].append(c.block(steps, raw))
                floors = [floor_figures(ctls["GacppControllerC"].f.dll, steps) for _ in range(repeats)]
                timer = c_timer(Path(tmp))
                from_c = [] if timer is None else [block_from_c(timer, ctls["GacppControllerC"], steps)
                                                   for _ in range(repeats)]
            finally:
                gc.enable()
        finally:
            for c in ctls.values():
                c.close()
    for (name, raw), values in times.items():
        key = f"{name}_doStep_{'raw_fmi2DoStep' if raw else 'FMU2Slave'}_us"
        out[key] = statistics.median(values)
        out[key.replace("_us", "_min_us")] = min(values)
    for key in floors[0]:
        out[key] = statistics.median(f[key] for f in floors)
    if from_c:
        out["GacppControllerC_doStep_from_C_us"] = statistics.median(from_c)
    return out


def loop_figures(fmus: dict, duration: float, repeats: int) -> dict[str, float | str]:
    native = {"controller": fmus["GacppControllerC"], "plant": fmus["ExoKneeIdealC"], "pattern": fmus["GaitPatternC"]}
    python = {"controller": fmus["GacppController"], "plant": fmus["ExoKneePlant"], "pattern": fmus["GaitPattern"]}
    walkon = {"controller": fmus["GacppControllerC"], "plant": fmus["ExoKneePlantC"], "pattern": fmus["GaitPatternC"]}
    kinds = (("native", native, "auto", "ideal"), ("pythonfmu", python, "auto", "ideal"),
             ("pythonfmu_python_master", python, "python", "ideal"),
             ("walkon_native", walkon, "auto", "walkon"), ("walkon_pythonfmu", python, "auto", "walkon"))
    rtf: dict[str, list] = {name: [] for name, _, _, _ in kinds}
    loops = {}
    before = os.environ.get("GACPP_MASTER_LOOP")
    try:
        for _ in range(repeats):
            for name, roles, loop, scenario in kinds:
                os.environ["GACPP_MASTER_LOOP"] = loop  # read at each run (gacpp.cosim.cloop)
                res = run_cosimulation(mode="gacpp", scenario=scenario, duration=duration, fmus=roles)
                if res.summary.get("error"):
                    raise RuntimeError(f"the {name} loop failed: {res.summary['error']}")
                rtf[name].append(res.summary["realtime_factor"])
                loops[name] = res.summary["master_loop"]
    finally:
        if before is None:
            os.environ.pop("GACPP_MASTER_LOOP", None)
        else:
            os.environ["GACPP_MASTER_LOOP"] = before
    out: dict[str, float | str] = {}
    for name, values in rtf.items():
        out[f"{name}_loop_realtime_factor"] = statistics.median(values)
        out[f"{name}_loop_realtime_factor_max"] = max(values)
        out[f"{name}_loop_us_per_step"] = 1e6 * H / statistics.median(values)
        out[f"{name}_master_loop"] = loops[name]
    out["realtime_factor_ratio_native_over_pythonfmu"] = (out["native_loop_realtime_factor"]
                                                          / out["pythonfmu_loop_realtime_factor"])
    out["realtime_factor_ratio_c_master_over_python_master"] = (out["pythonfmu_loop_realtime_factor"]
                                                                / out["pythonfmu_python_master_loop_realtime_factor"])
    out["walkon_realtime_factor_ratio_native_over_pythonfmu"] = (out["walkon_native_loop_realtime_factor"]
                                                                 / out["walkon_pythonfmu_loop_realtime_factor"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="doSteps per timed block")
    ap.add_argument("--repeats", type=int, default=7, help="blocks per FMU (and loop runs per kind, at most 3)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of each walking loop")
    ap.add_argument("--build-dir", default="build")
    ap.add_argument("--no-rebuild", action="store_true", help="use the pythonfmu FMUs in --build-dir as they are")
    args = ap.parse_args()
    if not args.no_rebuild:
        ensure_built(args.build_dir)  # the pythonfmu FMUs, built once outside the timing
    fmus = {"GacppController": Path(args.build_dir) / "GacppController.fmu",
            "ExoKneePlant": Path(args.build_dir) / "ExoKneePlant.fmu",
            "GaitPattern": Path(args.build_dir) / "GaitPattern.fmu"}
    with tempfile.TemporaryDirectory(prefix="gacpp-native-") as tmp:
        for model, mirrored in (("GacppControllerC", fmus["GacppController"]), ("ExoKneeIdealC", None),
                                ("GaitPatternC", fmus["GaitPattern"]), ("ExoKneePlantC", fmus["ExoKneePlant"])):
            path = build_native(native_spec(model), tmp, mirrored=mirrored)
            if path is None:
                raise SystemExit(f"{model}.fmu cannot be built here (no C compiler?)")
            fmus[model] = path
        for key, value in do_step_figures(fmus, args.steps, args.repeats).items():
            print(f"{key}: {value:.3f}")
        for key, value in plant_figures(fmus["ExoKneePlantC"], args.steps, args.repeats).items():
            print(f"{key}: {value:.3f}")
        for key, value in loop_figures(fmus, args.duration, min(args.repeats, 3)).items():
            print(f"{key}: {value:.1f}" if isinstance(value, float) else f"{key}: {value}")


if __name__ == "__main__":
    main()
