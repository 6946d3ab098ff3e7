"""Microseconds per 1-ms doStep of a Model Exchange plant hosted by ModelExchangeFmu.

The plant is MeKnee (tests/third_party/README.md: two continuous states, one state event, a
time event every 12.5 ms). It walks a PD-controlled knee through a stance phase and half a
swing, so the numbers include its friction switches, samples and the phase switch. The host is
driven as the master drives a plant: ``dll.fmi2SetReal`` (tau, a new value every step),
``dll.fmi2SetBoolean`` (stance), ``dll.fmi2DoStep`` and ``dll.fmi2GetReal`` from Python. Only
those four calls are timed, not the PD law. Each call from Python adds the ctypes round trip
(Python to C to the host's Python), about 1 us, which the master's C loop does not pay.

Prints ``name: value`` lines per solver: the median and the fastest of ``--repeats`` runs
(us per step), and the mean derivative evaluations and events per step. MeKneeCS, the same
equations as a C co-simulation FMU (RK4 at 10 us) driven by fmpy's FMU2Slave, is the reference.
The machine's load changes the figures, often by a factor of two. Compare figures from one run.

    python benchmarks/model_exchange.py [--steps N] [--repeats R]
"""

from __future__ import annotations

import argparse
import ctypes
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fmpy import read_model_description

from gacpp.cosim.hosting import HostedFmu, extract_fmu
from gacpp.cosim.model_exchange import ModelExchangeFmu

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from third_party.build import build_plant  # noqa: E402  (the test FMUs' builder)

H = 1e-3
SOLVERS = {"cvode_rtol_1e-6": {}, "cvode_rtol_1e-8": {"rtol": 1e-8}, "rk4_1e-3": {"fixed_step": 1e-3},
           "rk4_1e-4": {"fixed_step": 1e-4}, "rk4_1e-5": {"fixed_step": 1e-5}}


def _pd(k: int, theta: float, omega: float) -> tuple[float, bool]:
    stance = math.fmod(k * H, 2.0) < 1.0
    ref = math.radians(10.0 + 20.0 * math.sin(2 * math.pi * k * H))
    mgl = 70.5 * 9.81 * 0.457 if stance else -(11.0 * 9.81 * 0.237)
    return 400.0 * (ref - theta) - 8.0 * omega - mgl * math.sin(theta), stance


def run(path: Path, steps: int, host: str, **kw) -> tuple[float, float, float]:
    """(us per step, derivative evaluations per step, events per step) of one run."""
    md = read_model_description(str(path))
    unzip = extract_fmu(path)
    h = HostedFmu(md, unzip, "bench") if host == "cs" else ModelExchangeFmu(md, unzip, "bench", **kw)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    dll, c = h.dll, h.c
    tau, st = (ctypes.c_uint * 1)(vr["tau"]), (ctypes.c_uint * 1)(vr["stance"])
    outs = (ctypes.c_uint * 2)(vr["theta"], vr["omega"])
    u, b, y = (ctypes.c_double * 1)(), (ctypes.c_int * 1)(), (ctypes.c_double * 2)()
    try:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.fmu.exitInitializationMode()
        dll.fmi2GetReal(c, outs, 2, y)
        spent, evaluations, events = 0.0, 0, 0
        for k in range(steps):
            u[0], stance = _pd(k, y[0], y[1])
            b[0] = int(stance)
            t0 = time.perf_counter()
            s1 = dll.fmi2SetReal(c, tau, 1, u)
            s2 = dll.fmi2SetBoolean(c, st, 1, b)
            s3 = dll.fmi2DoStep(c, ctypes.c_double(k * H), ctypes.c_double(H), 1)
            s4 = dll.fmi2GetReal(c, outs, 2, y)
            spent += time.perf_counter() - t0
            if max(s1, s2, s3, s4) > 1:
                raise RuntimeError(f"step {k}: {h.last_message()}")
            evaluations += getattr(h, "evaluations", 0)
            events += getattr(h, "events", 0)
        return spent / steps * 1e6, evaluations / steps, events / steps
    finally:
        h.free()
        shutil.rmtree(unzip, ignore_errors=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500, help="steps per run (default 1500: stance and half a swing)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per solver (default 5)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gacpp-me-bench-") as tmp:
        me, cs = build_plant("MeKnee", tmp), build_plant("MeKneeCS", tmp)
        cases = {"co_simulation_twin": (cs, "cs", {}), **{name: (me, "me", kw) for name, kw in SOLVERS.items()}}
        for name, (path, host, kw) in cases.items():
            results = [run(path, args.steps, host, **kw) for _ in range(args.repeats)]
            times = [r[0] for r in results]
            print(f"{name}_median_us: {statistics.median(times):.1f}")
            print(f"{name}_fastest_us: {min(times):.1f}")
            if host == "me":
                print(f"{name}_evaluations_per_step: {results[0][1]:.1f}")
                print(f"{name}_events_per_step: {results[0][2]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
