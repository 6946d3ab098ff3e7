"""Write docs/speed.md from the output of the speed benchmarks: the one home of every measured figure.

Runs each benchmark of ``BENCHMARKS`` (``--repeat N`` rounds, default 3; each round runs every
benchmark once, so a change of the machine's load spreads over all of them), reads the
``name: value`` lines each prints on stdout, and writes one table per benchmark: every figure
with its name as printed, its value (the range min-max over the rounds), its unit, its meaning
and the command that printed it, under a header with the machine. Other documents link to
docs/speed.md instead of copying a figure.

Every printed name must have a line in ``DESCRIPTIONS`` (name -> unit, meaning): a name without
one stops the run with the list of such names, before anything is written, so that a new figure
cannot go undocumented. The names are read from the output, not listed here; bracketed names
(``base_overhead_us[controller]``) are described once by the part before the bracket.

    python benchmarks/speed_doc.py [--repeat N] [--only NAME,...] [--out FILE] [--build-dir DIR] [--quick]

``--quick`` runs every benchmark once on tiny settings (a smoke test of the benchmarks and of
this script; its figures are not to be quoted) and writes ``out/speed-quick.md`` unless ``--out``
says otherwise. ``benchmarks/sweep.py`` runs only when the ``[sweep]`` extra (Dask distributed)
is installed.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import os
import platform
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from gacpp.files import atomic_write

__all__ = ["BENCHMARKS", "DESCRIPTIONS", "Benchmark", "Figure", "UndescribedFigures", "describe", "parse_output",
           "render", "script", "title", "main"]

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "speed.md"
QUICK_OUT = ROOT / "out" / "speed-quick.md"


@dataclass(frozen=True)
class Benchmark:
    """One benchmark script: its arguments in a full and in a quick run, the module it needs, and
    what it measures (plain text without figures: the figures are in its table)."""

    script: str
    quick_args: tuple[str, ...]
    about: str
    needs: str | None = None
    takes_build_dir: bool = True
    args: tuple[str, ...] = ()


BENCHMARKS: dict[str, Benchmark] = {
    "fmu_step": Benchmark(
        "fmu_step.py", ("--duration", "0.2", "--repeats", "1"),
        "The walking loop of the three pythonfmu FMUs (GACPP controller, walkon plant, default gait) under the "
        "master, against the same loop in-process, the two engines alternating. Then what a doStep costs beyond "
        "the slave's own `step()`: on the FMI shim's fast path (`base_overhead_us`), which calls `step()` from C, "
        "and through pythonfmu and the slave base's `do_step` (`python_path_overhead_us`), the path the fast one "
        "replaces (fmu_src/README.md, \"The fast doStep\"). Last, each FMI call of a Gauss-Seidel step timed from "
        "Python through ctypes: each includes the ctypes call itself (`ctypes_call_floor_us` of "
        "benchmarks/native.py), which the master's C loop does not pay."),
    "cosim": Benchmark(
        "cosim.py", ("--duration", "0.5", "--repeats", "1", "--plant-steps", "200"),
        "`gacpp simulate` over `duration_s` of walking, as a user runs it (process start, loading the FMUs, "
        "the loop, result.csv, summary.json and the plot) and its loop alone, against the in-process engine. "
        "The command's fixed cost beyond its loop is mostly the interpreter and its imports, loading the three "
        "FMUs (their slave code is compiled from the freshly extracted FMU), the files and the plot; the plot "
        "is drawn by a child process started before the run, so on two cores most of its time overlaps the "
        "loop and the writing. Then one plant step through fmpy's `FMU2Slave` (setReal, doStep, getReal), "
        "the C plant ExoKneeIdealC against the Python plant on its ideal scenario."),
    "native": Benchmark(
        "native.py", ("--steps", "200", "--repeats", "1", "--duration", "0.2"),
        "The C FMUs against the pythonfmu FMUs, side by side. The C controller's doStep through fmpy is the "
        "FMU's own work (`GacppControllerC_doStep_from_C_us`, the same steps driven from C) plus the importer: "
        "a ctypes call that returns at once (`ctypes_call_floor_us`; fmpy binds the FMI functions with ctypes, "
        "which converts each argument and prepares the call every time) and, for `FMU2Slave.doStep`, fmpy's "
        "Python wrapper (status check, call logging). A host that calls the FMI functions from C, as the "
        "project's master loop does, pays neither: see the all-native loop (`native_loop_us_per_step`). "
        "Without a C compiler the master's loop runs in Python (same results bit for bit): "
        "`realtime_factor_ratio_c_master_over_python_master`."),
    "controller_step": Benchmark(
        "controller_step.py", ("--steps", "200", "--repeats", "1"),
        "The library's controller (every mode) and plant (both scenarios) stepped from Python, without FMUs: "
        "the code the pythonfmu FMUs run in `step()`, with the cost of an empty Python call for scale.",
        takes_build_dir=False),
    "sweep": Benchmark(
        "sweep.py", ("--runs", "4", "--duration", "0.1", "--rounds", "1"),
        "Throughput of `gacpp sweep` (a Monte Carlo over Table 2's ranges on the walkon plant, GACPP and hybrid "
        "modes) on a LocalCluster of 1 and of 2 workers, against the same runs in one and in two plain "
        "processes without Dask: `plain_ratio_2_to_1` is what the machine itself allows (below 2 when its two "
        "vCPUs share a physical core, its caches or a busy host), `ratio_to_plain` the part of it the sweep "
        "gets. Then where a run's time goes beyond the simulation.",
        needs="distributed"),
    "drive_latency": Benchmark(
        "drive_latency.py", ("--cycles", "50", "--warmup", "10"),
        "The CANopen cycle of the walking loop (in-process GACPP controller and gait pattern) driving the "
        "emulated CiA 402 drive through the client, one cycle per 1-ms step, the emulator in this process on "
        "python-can's virtual bus. There is no hard real time in CPython: the GIL, the garbage collector and "
        "the OS scheduler delay a cycle now and then (drive/README.md, \"Real-time limits of a Python "
        "master\"); the maxima show the single stalls of the machine.",
        needs="canopen", takes_build_dir=False),
    "drive_latency_udp": Benchmark(
        "drive_latency.py", ("--cycles", "50", "--warmup", "10"),
        "The same over the loopback UDP transport (python-can's udp_multicast confined to loopback) to the "
        "emulator as a separate process (`python -m drive drive-emulator`).",
        needs="canopen", takes_build_dir=False, args=("--transport", "udp")),
    "packaged_systems": Benchmark(
        "packaged_systems.py", (),
        "The walking loop packaged as a container FMU and as SSP, as `gacpp build` builds them (the plant's "
        "one-sample command delay off: every tool exchanges values Jacobi-style, which is itself that sample "
        "of delay), run by each tool, against the project's own loop (`gacpp simulate`: the master, "
        "Gauss-Seidel) over 4 s at 1 ms; the master's Jacobi scheme for comparison. The container and the SSP "
        "under OSP libcosim exchange Jacobi-style: on the ideal plant, which has no delay to take out, one "
        "sample later than Gauss-Seidel (libcosim's nanosecond clock changes h by 1e-16 s, below the "
        "encoder's quantum). fmpy.ssp starts every connector at 0 (`False`) instead of the outputs after "
        "initialisation: the first step sees `theta_ref = theta = 0` and swing, a transient that decays "
        "within the first gait cycle (SSP 1.0 cannot give a connector a start value, and fmpy.ssp ignores "
        "parameter bindings). `tests/test_packaging.py` reproduces each tool's scheme bit for bit. These "
        "figures are deterministic: they do not depend on the machine."),
}

# (unit, meaning) of every figure, per benchmark, by its name as printed (the part before a bracket;
# "{label}" in a meaning stands for the text in the brackets).
# Units: us, ms, s (wall time unless said), "s/s" (a real-time factor: simulated seconds per wall-clock
# second), "ratio", rad, deg, "count", "runs/s", "text" (a word, not a measurement).
DESCRIPTIONS: dict[str, dict[str, tuple[str, str]]] = {
    "fmu_step": {
        "steps_per_run": ("count", "communication steps (1 ms each) in every timed run of the walking loop"),
        "fmu_loop_us_per_step": ("us", "wall time per communication step of the three-FMU walking loop under the "
                                       "master (median of the runs)"),
        "inprocess_us_per_step": ("us", "the same loop on the in-process engine (the library's objects, no FMU)"),
        "ratio_fmu_to_inprocess": ("ratio", "the FMU loop's median step over the in-process loop's"),
        "ratio_fastest_runs": ("ratio", "the same ratio from the fastest run of each engine (the least disturbed pair "
                                    "on a noisy machine)"),
        "master_loop": ("text", "which stepping loop the master ran: `c` (compiled, gacpp/cosim/cloop.py) or "
                                "`python` (the fallback without a C compiler)"),
        "slave_step_us": ("us", "the {label} slave's own `step()`, called alone in a tight loop (warm caches)"),
        "base_overhead_us": ("us", "what one doStep of the {label} FMU costs beyond its `step()` on the FMI shim's "
                                   "fast path (called through ctypes with the GIL held, the ctypes call taken "
                                   "out)"),
        "python_path_overhead_us": ("us", "the same for the {label} FMU through pythonfmu and the slave base's "
                                          "`do_step` (the shim's fast path disarmed)"),
        "call_us": ("us", "the FMI call `{label}` of one Gauss-Seidel step, timed from Python through ctypes (the "
                          "ctypes call included)"),
        "calls_us_total": ("us", "the nine calls of one Gauss-Seidel step, summed"),
    },
    "cosim": {
        "duration_s": ("s", "simulated time of every run (--duration)"),
        "fmu_command_wall_s": ("s", "wall time of the whole `gacpp simulate` (FMU engine) as a process, from "
                                    "start to exit (median)"),
        "fmu_command_realtime_factor": ("s/s", "simulated time over the whole command's wall time"),
        "fmu_loop_realtime_factor": ("s/s", "simulated time over the wall time of the command's loop alone "
                                          "(`wall_s` of summary.json)"),
        "inprocess_command_wall_s": ("s", "wall time of the whole `gacpp simulate --engine inprocess`"),
        "ratio_command_fmu_to_inprocess": ("ratio", "the FMU command's wall time over the in-process command's"),
        "ratio_loop_fmu_to_inprocess": ("ratio", "the FMU loop's wall time over the in-process loop's"),
        "fmu_command_fixed_s": ("s", "what the FMU command spends beyond its loop (median of command minus loop)"),
        "import_command_s": ("s", "importing the command's modules in a fresh interpreter"),
        "write_csv_and_summary_s": ("s", "writing result.csv and summary.json of one run"),
        "plot_with_matplotlib_import_s": ("s", "drawing the plot in a fresh interpreter, matplotlib's import "
                                               "included (the command draws it in a child process)"),
        "plant_step": ("text", "printed instead of the plant-step figures when they are skipped (no C compiler "
                               "for the C plant)"),
        "plant_step_steps": ("count", "closed-loop steps per timed repeat of the plant-step measurement"),
        "plant_step_us_c": ("us", "one step of the C plant ExoKneeIdealC through fmpy's FMU2Slave (setReal of "
                                  "tau, doStep, getReal of theta and omega)"),
        "plant_step_us_python": ("us", "the same for the Python plant ExoKneePlant on its ideal scenario"),
        "ratio_plant_step_python_to_c": ("ratio", "the Python plant's step over the C plant's"),
        "plant_dostep_only_us_c": ("us", "the doStep alone of the C plant's step"),
        "plant_dostep_only_us_python": ("us", "the doStep alone of the Python plant's step"),
        "plant_step_theta_difference_rad": ("rad", "difference of the final knee angles of the two plants (a "
                                                   "check that both ran the same loop)"),
    },
    "native": {
        "GacppControllerC_doStep_FMU2Slave_us": ("us", "one doStep of the C controller through fmpy's "
                                                       "`FMU2Slave.doStep` (median of the blocks)"),
        "GacppControllerC_doStep_FMU2Slave_min_us": ("us", "the same, the fastest block"),
        "GacppControllerC_doStep_raw_fmi2DoStep_us": ("us", "one doStep of the C controller through fmpy's raw "
                                                            "ctypes binding `slave.dll.fmi2DoStep`"),
        "GacppControllerC_doStep_raw_fmi2DoStep_min_us": ("us", "the same, the fastest block"),
        "GacppController_doStep_FMU2Slave_us": ("us", "one doStep of the pythonfmu controller through "
                                                      "`FMU2Slave.doStep`"),
        "GacppController_doStep_FMU2Slave_min_us": ("us", "the same, the fastest block"),
        "GacppController_doStep_raw_fmi2DoStep_us": ("us", "one doStep of the pythonfmu controller through the "
                                                           "raw binding"),
        "GacppController_doStep_raw_fmi2DoStep_min_us": ("us", "the same, the fastest block"),
        "timer_overhead_us": ("us", "the two `perf_counter` calls around every timed call"),
        "ctypes_call_floor_us": ("us", "a ctypes call that returns at once (fmi2DoStep on a NULL component): the "
                                       "floor of any doStep through fmpy"),
        "GacppControllerC_doStep_from_C_us": ("us", "one doStep of the C controller driven from C (no Python "
                                                    "between calls): the FMU's own cost"),
        "native_loop_realtime_factor": ("s/s", "the all-native walking loop (GacppControllerC, ExoKneeIdealC, "
                                             "GaitPatternC) under the master: simulated over loop wall time "
                                             "(median)"),
        "native_loop_realtime_factor_max": ("s/s", "the same, the fastest run"),
        "native_loop_us_per_step": ("us", "wall time per communication step of the all-native loop, three "
                                          "FMUs"),
        "native_master_loop": ("text", "which stepping loop the master ran for the all-native loop"),
        "pythonfmu_loop_realtime_factor": ("s/s", "the pythonfmu loop (GacppController, ExoKneePlant on the ideal "
                                                "scenario, GaitPattern) under the master's C loop"),
        "pythonfmu_loop_realtime_factor_max": ("s/s", "the same, the fastest run"),
        "pythonfmu_loop_us_per_step": ("us", "wall time per communication step of the pythonfmu loop"),
        "pythonfmu_master_loop": ("text", "which stepping loop the master ran for the pythonfmu loop"),
        "pythonfmu_python_master_loop_realtime_factor": ("s/s", "the pythonfmu loop under the master's Python "
                                                              "stepping loop (`GACPP_MASTER_LOOP=python`, what "
                                                              "runs without a C compiler)"),
        "pythonfmu_python_master_loop_realtime_factor_max": ("s/s", "the same, the fastest run"),
        "pythonfmu_python_master_loop_us_per_step": ("us", "wall time per communication step of that loop"),
        "pythonfmu_python_master_master_loop": ("text", "which stepping loop ran there (`python`)"),
        "realtime_factor_ratio_native_over_pythonfmu": ("ratio", "the all-native loop's real-time factor over the "
                                                             "pythonfmu loop's"),
        "realtime_factor_ratio_c_master_over_python_master": ("ratio", "the pythonfmu loop's real-time factor under "
                                                                   "the master's C loop over that under its Python "
                                                                   "loop"),
        **{f"ExoKneePlantC_{sc}_doStep_from_C_us": ("us", f"one doStep of ExoKneePlantC in the `{sc}` scenario, "
                                                          "driven from C (median of the blocks)")
           for sc in ("ideal", "walkon", "backlash")},
        **{f"ExoKneePlantC_{sc}_doStep_from_C_first_block_us": ("us", "the same, the first block (a fresh "
                                                                      "instance)")
           for sc in ("ideal", "walkon", "backlash")},
        "walkon_native_loop_realtime_factor": ("s/s", "the all-native loop on the hardware-like plant "
                                                    "(GacppControllerC, ExoKneePlantC walkon, GaitPatternC): "
                                                    "simulated over loop wall time (median)"),
        "walkon_native_loop_realtime_factor_max": ("s/s", "the same, the fastest run"),
        "walkon_native_loop_us_per_step": ("us", "wall time per communication step of that loop"),
        "walkon_native_master_loop": ("text", "which stepping loop the master ran for it"),
        "walkon_pythonfmu_loop_realtime_factor": ("s/s", "the pythonfmu loop on the walkon plant (GacppController, "
                                                       "ExoKneePlant, GaitPattern)"),
        "walkon_pythonfmu_loop_realtime_factor_max": ("s/s", "the same, the fastest run"),
        "walkon_pythonfmu_loop_us_per_step": ("us", "wall time per communication step of that loop"),
        "walkon_pythonfmu_master_loop": ("text", "which stepping loop the master ran for it"),
        "walkon_realtime_factor_ratio_native_over_pythonfmu": ("ratio", "the two walkon loops' real-time factors, "
                                                                    "native over pythonfmu"),
    },
    "controller_step": {
        "empty_python_call_us": ("us", "a call of an empty Python function, for scale"),
        "controller_step_us": ("us", "one step of the library's controller, variant `{label}` (the mode; "
                                     "`_parallel`: parallel switching, `_dc`: the DC-matched allowance filter)"),
        "plant_step_us": ("us", "one 1-ms step of the library's knee plant, scenario `{label}`"),
    },
    "sweep": {
        "sets": ("text", "what the FMU-set sweeps ran: runs per sweep, simulated seconds per run, rounds"),
        **{f"{fmu_set}_{name}": (unit, f"{text}, {what}") for fmu_set, what in (
            ("native", "the C FMUs (`fmus = \"native\"`)"), ("pythonfmu", "the pythonfmu FMUs"))
           for name, unit, text in (("runs_per_s", "runs/s", "the sweep on 2 workers (median of the rounds)"),
                                    ("sim_ms_per_run", "ms", "the master loop of one run"),
                                    ("run_ms_per_run", "ms", "one run on the worker, all included"),
                                    ("failed_runs", "count", "runs that ended with an error"))},
        "runs_per_s_ratio_native_to_pythonfmu": ("ratio", "the native set's runs per second over the pythonfmu "
                                                        "set's, measured in the same rounds"),
        "runs": ("text", "what every sweep ran: runs per sweep, simulated seconds per run, rounds"),
        "workers_1_runs_per_s": ("runs/s", "the sweep on a LocalCluster of 1 worker (median of the rounds)"),
        "workers_2_runs_per_s": ("runs/s", "the sweep on a LocalCluster of 2 workers"),
        "plain_1_process_runs_per_s": ("runs/s", "the same runs in one plain process (`CoSimulation.run` in a "
                                                 "loop, no Dask)"),
        "plain_2_processes_runs_per_s": ("runs/s", "the same runs split over two plain processes at once"),
        "ratio_2_to_1": ("ratio", "the 2-worker sweep's throughput over the 1-worker sweep's"),
        "plain_ratio_2_to_1": ("ratio", "two plain processes' throughput over one's: what the machine allows"),
        "ratio_to_plain": ("ratio", "`ratio_2_to_1` over `plain_ratio_2_to_1`: the part of the machine's ceiling the "
                                "sweep gets"),
        "sim_ms_per_run": ("ms", "the master loop of one run (its simulation), on the 1-worker sweep"),
        "sweep_ms_per_run_1_worker": ("ms", "the 1-worker sweep's wall time per run"),
        "overhead_ms_per_run": ("ms", "the 1-worker sweep's time per run beyond the simulation"),
        "worker_overhead_ms_per_run": ("ms", "the part of it on the worker (reset, parameters, initialisation, "
                                             "result arrays, metrics)"),
        "dispatch_overhead_ms_per_run": ("ms", "the part beyond the worker (Dask scheduling and transfer, CSV "
                                               "writing)"),
        "direct_ms_per_run": ("ms", "one run in a plain process, no Dask"),
        "direct_overhead_ms_per_run": ("ms", "that run beyond its loop: the part of the overhead that is not "
                                             "Dask's"),
        "workers_1_cluster_start_s": ("s", "starting the 1-worker LocalCluster"),
        "workers_1_warmup_s": ("s", "its warm-up sweep (one run per worker opens its FMU instances)"),
        "workers_1_instances_opened_in_sweeps": ("count", "FMU instance sets opened by the 1-worker cluster "
                                                          "during the timed sweeps (0: the warm-up opened them)"),
        "workers_2_cluster_start_s": ("s", "starting the 2-worker LocalCluster"),
        "workers_2_warmup_s": ("s", "its warm-up sweep"),
        "workers_2_instances_opened_in_sweeps": ("count", "FMU instance sets opened by the 2-worker cluster "
                                                          "during the timed sweeps"),
    },
    "drive_latency": {
        "transport": ("text", "the CANopen transport and where the emulated drive runs"),
        "pacing": ("text", "how the SYNCs are paced: `lockstep` (each SYNC once the step before it is done) or "
                           "`wallclock` (each at its instant of the wall clock)"),
        "cycles": ("count", "measured cycles, after the warm-up"),
        "missed_cycles": ("count", "cycles whose TPDOs did not arrive within the timeout"),
        "sync_to_tpdo_median_ms": ("ms", "from sending SYNC k until both TPDOs of that SYNC are in the master (the "
                                         "drive applies the RPDO, integrates the plant for one period and "
                                         "answers; the master's receive thread hands them over), median"),
        "sync_to_tpdo_p99_ms": ("ms", "the same, 99th percentile"),
        "sync_to_tpdo_max_ms": ("ms", "the same, largest"),
        "sync_to_rpdo_median_ms": ("ms", "from sending SYNC k until the RPDO of cycle k + 1 is sent (the above, the "
                                         "controller step and the master's own work): the time a real drive "
                                         "waits for its next set-point after a SYNC, which must stay below the "
                                         "period; median"),
        "sync_to_rpdo_p99_ms": ("ms", "the same, 99th percentile"),
        "sync_to_rpdo_max_ms": ("ms", "the same, largest"),
        "sync_to_rpdo_over_one_period": ("count", "cycles whose SYNC-to-RPDO time exceeded the cycle period, of the "
                                                  "measured cycles"),
    },
    "packaged_systems": {
        "max_abs_dtheta_rad": ("rad", "largest difference of the knee angle from the master's Gauss-Seidel loop "
                                      "(`gacpp simulate`), for the tool and plant scenario in the brackets"),
        "rms_error_deg": ("deg", "RMS tracking error (knee angle against its reference) of the tool and plant "
                                 "scenario in the brackets"),
    },
}

DESCRIPTIONS["drive_latency_udp"] = DESCRIPTIONS["drive_latency"]

_LINE = re.compile(r"^(?P<name>[A-Za-z_]\w*)(?:\[(?P<label>[^\]]*)\])?: (?P<value>.*)$")
_NUMBER = re.compile(r"^\s*(?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)(?P<rest>(?:\s.*)?)$")


class UndescribedFigures(ValueError):
    """Printed names that have no line in DESCRIPTIONS."""


@dataclass
class Figure:
    """One printed figure over the rounds: ``values`` holds its text as printed, one per round it
    appeared in."""

    name: str
    label: str | None
    values: list[str]

    @property
    def printed(self) -> str:
        return self.name if self.label is None else f"{self.name}[{self.label}]"


def parse_output(text: str, source: str) -> list[tuple[str, str | None, str]]:
    """The ``(name, label, value)`` of every ``name: value`` line of a benchmark's stdout, in order.

    Parameters
    ----------
    text : str
        The benchmark's standard output.
    source : str
        The command, for the messages.

    Raises
    ------
    ValueError
        A non-empty line that is not ``name: value`` or ``name[label]: value``, or a name printed twice.
    """
    out, seen = [], set()
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _LINE.match(line)
        if m is None:
            raise ValueError(f"{source}: line {number} {line!r} is not a 'name: value' line")
        key = (m["name"], m["label"])
        if key in seen:
            raise ValueError(f"{source}: line {number} prints {line.split(':')[0]!r} a second time")
        seen.add(key)
        out.append((m["name"], m["label"], m["value"].strip()))
    return out


def describe(bench: str, names) -> None:
    """Raise UndescribedFigures when a printed name of ``bench`` has no line in DESCRIPTIONS."""
    known = DESCRIPTIONS.get(bench, {})
    missing = sorted({n for n in names if n not in known})
    if missing:
        raise UndescribedFigures(
            f"{title(bench)} prints {len(missing)} figure(s) without a description: "
            f"{', '.join(missing)}; add each to DESCRIPTIONS[{bench!r}] in benchmarks/speed_doc.py "
            "(unit, one plain sentence)")


def script(bench: str) -> str:
    """The benchmark's script, relative to the repository's root (as the document names it)."""
    return str(Path("benchmarks") / BENCHMARKS[bench].script)


def title(bench: str) -> str:
    """The benchmark's heading in the document: its script and the arguments that make it this
    benchmark (not the quick ones)."""
    return shlex.join([script(bench), *BENCHMARKS[bench].args])


def command(bench: str, quick: bool, build_dir: str | None) -> list[str]:
    """The benchmark's command line, as it runs from the repository's root (``python`` first)."""
    b = BENCHMARKS[bench]
    args = ["python", script(bench), *b.args, *(b.quick_args if quick else ())]
    if build_dir is not None and b.takes_build_dir:
        args += ["--build-dir", build_dir]
    return args


def run(bench: str, quick: bool, build_dir: str | None) -> tuple[str, list[tuple[str, str | None, str]]]:
    """Run one benchmark; returns its command (as text) and its parsed figures.

    Raises
    ------
    RuntimeError
        The benchmark exits non-zero (its last lines of stderr are in the message).
    """
    args = command(bench, quick, build_dir)
    shown = shlex.join(args)
    proc = subprocess.run([sys.executable, *args[1:]], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-15:])
        raise RuntimeError(f"{shown} exited with status {proc.returncode}:\n{tail}")
    return shown, parse_output(proc.stdout, shown)


def _rest(match) -> str:
    """What follows a printed number: kept when it says what the number counts, dropped when it is
    a parenthesis of details (``1.47   (rounds: 1.41, 1.52)``)."""
    rest = match["rest"].strip()
    return "" if rest.startswith("(") and rest.endswith(")") else rest


def _value(values: list[str]) -> str:
    """The figure's text: one value, or the range min-max of numbers (each followed by the same
    words), or the distinct texts."""
    numbers = [_NUMBER.match(v) for v in values]
    if all(numbers) and len({_rest(m) for m in numbers}) == 1:
        pairs = sorted(((float(m["num"]), m["num"]) for m in numbers), key=lambda p: p[0])
        lo, hi = pairs[0], pairs[-1]
        text = lo[1] if lo[1] == hi[1] else f"{lo[1]}-{hi[1]}" if lo[0] >= 0 else f"{lo[1]} to {hi[1]}"
        rest = _rest(numbers[0])
        return (f"{text} {rest}" if rest else text).replace("|", "\\|")
    return " / ".join(dict.fromkeys(v.replace("|", "\\|") for v in values))


def _machine() -> list[tuple[str, str]]:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    rows = [("CPU", f"{model}, {os.cpu_count()} cores as the system reports them"),
            ("Python", f"{platform.python_version()} ({platform.system()} {platform.machine()})"),
            ("date", datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"))]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True)
        if head.returncode == 0:
            rows.append(("source", f"commit {head.stdout.strip()}"
                         + (" with local changes" if dirty.stdout.strip() else "")))
    except OSError:
        pass
    return rows


def render(results: dict[str, tuple[str, list[Figure]]], *, rounds: int, machine: list[tuple[str, str]],
           loads: list[float], quick: bool, skipped: dict[str, str]) -> str:
    """The text of docs/speed.md.

    Parameters
    ----------
    results : dict
        Per benchmark: the command that ran and its figures, in the order printed.
    rounds : int
        Runs of every benchmark.
    machine : list of (str, str)
        The machine's rows of the header.
    loads : list of float
        The 1-minute load average sampled before every benchmark run and at the end.
    quick : bool
        Whether the benchmarks ran on their tiny settings.
    skipped : dict
        Benchmarks not run, and why.
    """
    lines = ["# Speed", "",
             "Every measured figure of the project, as the benchmarks in `benchmarks/` print it. This file is "
             "generated: `python benchmarks/speed_doc.py` runs each benchmark, reads the `name: value` lines it "
             "prints and writes one table per benchmark; do not edit it by hand, and link to it rather than copy "
             "a figure. Each value is the range (min-max) over the runs; its meaning, and the command that "
             "printed it (from the repository's root), are beside it. The descriptions live in the generator "
             "(`DESCRIPTIONS` in benchmarks/speed_doc.py), which refuses a printed figure without one.", "",
             "Ratios are measured side by side in one run of a benchmark (the two sides alternate, so that "
             "machine noise hits both) and hold better from machine to machine than the absolute times, which "
             "depend on the machine and its load.", ""]
    if quick:
        lines += ["**Quick run** (`--quick`): tiny settings, one run each, a smoke test of the benchmarks; "
                  "these figures are not to be quoted.", ""]
    rounds_text = f"{rounds} run{'s' if rounds != 1 else ''} of every benchmark"
    if rounds > 1:
        rounds_text += ", interleaved (each round runs every benchmark once)"
    lo, hi = min(loads), max(loads)
    lines += ["| machine | |", "|---|---|", *(f"| {k} | {v} |" for k, v in machine),
              f"| load average (1 min) during the runs | {lo:.2f}-{hi:.2f} (other work on the machine shows "
              "here: figures taken under load are slower and noisier) |",
              f"| runs | {rounds_text} |", ""]
    for bench, (shown, figures) in results.items():
        b = BENCHMARKS[bench]
        lines += [f"## {title(bench)}", "", b.about, "", f"Printed by `{shown}`:", "",
                  "| figure | value | unit | meaning |", "|---|---|---|---|"]
        first = {}
        for f in figures:  # a bracketed family stays together, in the order of its first row
            first.setdefault(f.name, len(first))
        for f in sorted(figures, key=lambda f: first[f.name]):
            unit, meaning = DESCRIPTIONS[bench][f.name]
            meaning = meaning.replace("{label}", "" if f.label is None else f.label)
            value = _value(f.values)
            if len(f.values) < rounds:
                value += f" ({len(f.values)} of {rounds} runs)"
            lines.append(f"| `{f.printed}` | {value} | {'' if unit == 'text' else unit} | {meaning} |")
        lines.append("")
    for bench, why in skipped.items():
        lines += [f"## {title(bench)}", "", f"Not run: {why}.", ""]
    return "\n".join(lines)


def _selected(only: str | None) -> list[str]:
    if only is None:
        return list(BENCHMARKS)
    names = [n.strip().removesuffix(".py") for n in only.split(",") if n.strip()]
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"--only {only!r}: unknown benchmark(s) {', '.join(unknown)}; known: "
                         f"{', '.join(BENCHMARKS)}")
    return names


def collect(benches: list[str], rounds: int, quick: bool, build_dir: str | None,
            progress=None) -> tuple[dict[str, tuple[str, list[Figure]]], list[float]]:
    """Run ``benches`` for ``rounds`` rounds; the figures of each and the load averages seen.

    The names of a benchmark are checked against DESCRIPTIONS after its first run, so that an
    undescribed figure stops the run at once.
    """
    figures: dict[str, dict[tuple[str, str | None], Figure]] = {b: {} for b in benches}
    shown: dict[str, str] = {}
    loads = []
    for k in range(rounds):
        for bench in benches:
            loads.append(os.getloadavg()[0])
            if progress is not None:
                progress(f"round {k + 1} of {rounds}: {title(bench)}")
            shown[bench], parsed = run(bench, quick, build_dir)
            describe(bench, [name for name, _, _ in parsed])
            for name, label, value in parsed:
                figures[bench].setdefault((name, label), Figure(name, label, [])).values.append(value)
    loads.append(os.getloadavg()[0])
    return {b: (shown[b], list(figures[b].values())) for b in benches}, loads


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=None, help="runs of every benchmark (default 3; 1 with --quick)")
    ap.add_argument("--quick", action="store_true", help="tiny settings: a smoke test, figures not to be quoted")
    ap.add_argument("--only", help="comma-separated benchmarks to run (default: all), e.g. native,cosim")
    ap.add_argument("--out", help=f"the document to write (default {DEFAULT_OUT.relative_to(ROOT)}; with --quick "
                                  f"{QUICK_OUT.relative_to(ROOT)})")
    ap.add_argument("--build-dir", help="where the benchmarks find (and build) the FMUs (default: their own, build)")
    args = ap.parse_args(argv)
    rounds = args.repeat if args.repeat is not None else (1 if args.quick else 3)
    if rounds < 1:
        ap.error(f"--repeat {rounds}: must be at least 1")
    try:
        benches = _selected(args.only)
    except ValueError as exc:
        ap.error(str(exc))
    skipped = {}
    for bench in list(benches):
        needs = BENCHMARKS[bench].needs
        if needs is not None and importlib.util.find_spec(needs) is None:
            skipped[bench] = f"`{needs}` is not installed (`pip install -e '.[sweep]'`)"
            benches.remove(bench)
    out = Path(args.out) if args.out else (QUICK_OUT if args.quick else DEFAULT_OUT)

    def progress(text):
        print(text, file=sys.stderr, flush=True)

    machine = _machine()  # the date and the source the runs start from
    try:
        results, loads = collect(benches, rounds, args.quick, args.build_dir, progress)
    except (RuntimeError, ValueError) as exc:
        print(f"speed_doc: {exc}", file=sys.stderr)
        return 1
    atomic_write(out, render(results, rounds=rounds, machine=machine, loads=loads, quick=args.quick,
                             skipped=skipped))
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
