"""Real-time factor of `gacpp simulate` (FMU engine) over 20 s of walking, and the ratio of its
wall time to the in-process engine's, measured side by side (alternating, median of repeats).

Two figures each: the whole command as a user runs it (process start, FMU loading, simulation,
writing result.csv, summary.json and the plot) and the simulation loop alone; then what the
command spends beyond its loop (``fmu_command_fixed_s``) and three parts of it.
Target (issue 17): the whole command's real-time factor >= 15.

In the same run, the cost of one plant step through fmpy's FMU2Slave (``setReal`` of tau, then
``doStep``, then ``getReal`` of theta and omega) for the C plant ``ExoKneeIdealC.fmu``
(gacpp/fmu/native.py) and the Python plant ``ExoKneePlant.fmu`` with ``scenario`` = ideal. The two
are measured alternately, median of the repeats, on the same closed loop (PD with gravity
compensation, the phase switching every second; the final angles of the two plants are
printed as a check). ``--plant-only`` runs this measurement alone.

    python benchmarks/cosim.py [--duration S] [--repeats R] [--build-dir DIR]
                               [--plant-only] [--plant-steps N]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.results import write_results
from gacpp.fmu.native import build_native, native_spec
from gacpp.fmu.registry import ensure_built
from gacpp.plants import KneePlantConfig


def _run(engine: str, duration: float, build_dir: str, out: Path) -> tuple[float, float]:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gacpp.cli", "simulate", "--engine", engine, "--duration", str(duration),
                    "--build-dir", build_dir, "--out", str(out)], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    loop = json.loads((out / "summary.json").read_text())["wall_s"]
    return wall, loop


_CFG = KneePlantConfig()
_MGL_STANCE = _CFG.m_stance * _CFG.g * _CFG.l_stance
_MGL_SWING = _CFG.m_swing * _CFG.g * _CFG.l_swing


class _PlantStepper:
    """One plant FMU instance through fmpy's FMU2Slave (its Python API, as a user calls it)."""

    def __init__(self, fmu: Path, unzip_dir: Path, params: dict):
        md = read_model_description(str(fmu))
        unzip = extract(str(fmu), unzipdir=str(unzip_dir))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=md.modelName)
        self.fmu.instantiate(loggingOn=True)
        self.params = params
        self.first = True

    def run(self, n: int, h: float = 1e-3) -> tuple[float, float, float]:
        """n closed-loop steps; returns (seconds in setReal + doStep + getReal, seconds in doStep
        alone, final theta)."""
        f, vr = self.fmu, self.vr
        if not self.first:
            f.reset()
        self.first = False
        f.setupExperiment(startTime=0.0)
        for name, value in self.params.items():
            f.setInteger([vr[name]], [value])
        f.enterInitializationMode()
        f.exitInitializationMode()
        tau_vr, stance_vr, out_vr = [vr["tau"]], [vr["stance"]], [vr["theta"], vr["omega"]]
        theta, omega = f.getReal(out_vr)
        spent = stepping = 0.0
        clock = time.perf_counter
        gravity = 0.0
        for k in range(n):
            if k % 1000 == 0:  # phase switches are not timed
                stance = (k // 1000) % 2 == 0
                f.setBoolean(stance_vr, [stance])
                gravity = _MGL_STANCE if stance else -_MGL_SWING
            # PD with gravity compensation around a slow sine: the knee stays within 0.1-0.3 rad
            ref = 0.2 + 0.1 * math.sin(2.0 * math.pi * k * h)
            tau = 600.0 * (ref - theta) - 0.6 * omega - gravity * math.sin(theta)
            t0 = clock()
            f.setReal(tau_vr, [tau])
            t1 = clock()
            f.doStep(k * h, h)
            t2 = clock()
            theta, omega = f.getReal(out_vr)
            spent += clock() - t0
            stepping += t2 - t1
        f.terminate()
        return spent, stepping, theta

    def close(self) -> None:
        self.fmu.freeInstance()


def plant_step_figures(build_dir: str, steps: int, repeats: int) -> dict[str, float] | None:
    """Microseconds per plant step (setReal tau + doStep + getReal theta, omega through fmpy's
    FMU2Slave): the C plant against the Python plant (ideal scenario), alternating."""
    paths = ensure_built(build_dir)
    with tempfile.TemporaryDirectory(prefix="gacpp-bench-") as tmp:
        c_fmu = build_native(native_spec("ExoKneeIdealC"), tmp)
        if c_fmu is None:
            print("plant_step: skipped (no C compiler for the C plant)")
            return None
        plants = {"c": _PlantStepper(c_fmu, Path(tmp) / "c", {}),
                  "python": _PlantStepper(paths["plant"], Path(tmp) / "py", {"scenario": 0})}
        try:
            times: dict[str, list[float]] = {k: [] for k in plants}
            dosteps: dict[str, list[float]] = {k: [] for k in plants}
            finals: dict[str, float] = {}
            for name, p in plants.items():  # warm-up (imports, first coefficient sets)
                p.run(200)
            for _ in range(repeats):
                for name, p in plants.items():
                    spent, stepping, finals[name] = p.run(steps)
                    times[name].append(spent / steps * 1e6)
                    dosteps[name].append(stepping / steps * 1e6)
        finally:
            for p in plants.values():
                p.close()
    c, py = statistics.median(times["c"]), statistics.median(times["python"])
    return {"plant_step_steps": steps, "plant_step_us_c": c, "plant_step_us_python": py,
            "ratio_plant_step_python_to_c": py / c,
            "plant_dostep_only_us_c": statistics.median(dosteps["c"]),
            "plant_dostep_only_us_python": statistics.median(dosteps["python"]),
            "plant_step_theta_difference_rad": abs(finals["c"] - finals["python"])}


def fixed_cost_figures(build_dir: str, duration: float) -> dict[str, float]:
    """Parts of a command's time beyond its loop: its imports in a fresh interpreter, and, for
    one FMU run, writing result.csv and summary.json, and drawing the plot in this process
    (matplotlib's import included: a fresh interpreter does it). ``gacpp simulate`` draws in a
    child process started before the run (gacpp.study.plotting.PlotProcess), so on two cores
    most of the plot's time overlaps with the loop and the writing."""
    code = ("import time; t = time.perf_counter(); import gacpp.cli, gacpp.cosim.fmu_engine, gacpp.cosim.results; "
            "print(time.perf_counter() - t)")
    imports_s = float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout)
    code = ("import sys, time; import numpy as np; t0 = time.perf_counter(); from gacpp.study.plotting import "
            "plot_run; t = np.arange(0, %r, 1e-3); d = dict(time=t, theta_ref=np.sin(t), theta=np.sin(t), "
            "tau=np.cos(t), d_hat=0 * t, stance=(t %% 2 < 1) * 1.0); plot_run(d, {}, sys.argv[1]); "
            "print(time.perf_counter() - t0)"
            % duration)

    result = run_cosimulation(duration=duration, build_dir=build_dir)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_results(result, Path(tmp) / "a")
        t1 = time.perf_counter()
        plot_s = float(subprocess.run([sys.executable, "-c", code, str(Path(tmp) / "p.png")], check=True,
                                      capture_output=True, text=True).stdout)
    return {"import_command_s": imports_s, "write_csv_and_summary_s": t1 - t0,
            "plot_with_matplotlib_import_s": plot_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--build-dir", default="build")
    ap.add_argument("--plant-only", action="store_true", help="only the per-step cost of the C and Python plants")
    ap.add_argument("--plant-steps", type=int, default=5000, help="steps per repeat of the plant measurement")
    args = ap.parse_args()
    ensure_built(args.build_dir)  # build once, outside the timing
    if args.plant_only:
        _print_plant(plant_step_figures(args.build_dir, args.plant_steps, max(args.repeats, 3)))
        return
    res = {"fmu": [], "inprocess": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            for engine in ("fmu", "inprocess"):
                res[engine].append(_run(engine, args.duration, args.build_dir, Path(tmp) / f"{engine}{k}"))
    med = {e: (statistics.median(wall for wall, _ in v), statistics.median(loop for _, loop in v))
           for e, v in res.items()}
    d = args.duration
    print(f"duration_s: {d:g}")
    print(f"fmu_command_wall_s: {med['fmu'][0]:.3f}")
    print(f"fmu_command_realtime_factor: {d / med['fmu'][0]:.1f}")
    print(f"fmu_loop_realtime_factor: {d / med['fmu'][1]:.1f}")
    print(f"inprocess_command_wall_s: {med['inprocess'][0]:.3f}")
    print(f"ratio_command_fmu_to_inprocess: {med['fmu'][0] / med['inprocess'][0]:.2f}")
    print(f"ratio_loop_fmu_to_inprocess: {med['fmu'][1] / med['inprocess'][1]:.2f}")
    print(f"fmu_command_fixed_s: {statistics.median(wall - loop for wall, loop in res['fmu']):.3f}")
    for name, seconds in fixed_cost_figures(args.build_dir, d).items():
        print(f"{name}: {seconds:.3f}")
    _print_plant(plant_step_figures(args.build_dir, args.plant_steps, max(args.repeats, 3)))


def _print_plant(fig: dict | None) -> None:
    if fig is None:
        return
    print(f"plant_step_steps: {fig['plant_step_steps']}")
    print(f"plant_step_us_c: {fig['plant_step_us_c']:.2f}")
    print(f"plant_step_us_python: {fig['plant_step_us_python']:.2f}")
    print(f"ratio_plant_step_python_to_c: {fig['ratio_plant_step_python_to_c']:.2f}")
    print(f"plant_dostep_only_us_c: {fig['plant_dostep_only_us_c']:.2f}")
    print(f"plant_dostep_only_us_python: {fig['plant_dostep_only_us_python']:.2f}")
    print(f"plant_step_theta_difference_rad: {fig['plant_step_theta_difference_rad']:.1e}")


if __name__ == "__main__":
    main()
