"""Robustness sweeps: thousands of walking co-simulations on Dask, one machine or a cluster.

``gacpp sweep SPEC`` reads a TOML spec (the FMUs of the roles, fixed and varied parameters, the
sampling, the number of runs, the duration and the metrics), turns it into a deterministic list of
runs and runs them on ``dask.distributed``: a ``LocalCluster`` with one single-threaded worker
process per core by default, or the cluster behind ``--scheduler``.

How a run reaches a worker
    The FMU files are read once on the client and sent as bytes inside a worker plugin (so a
    worker that joins later gets them too, and no shared file system is needed); each worker
    writes them into its local directory.  Every worker thread keeps one opened
    :class:`~gacpp.cosim.master.CoSimulation` per FMU set and calls ``run()`` with the run's
    parameters (``fmi2Reset`` between runs), so the FMUs are extracted and instantiated once per
    worker, not once per run.  A run whose FMU call fails drops that instance; the worker's next
    run creates a new one.  The workers of the LocalCluster run with Dask's profiler off and its
    monitors slowed down, since their cores are busy simulating.

Results
    ``DIR/results.csv``: one row per run (``run_id``, ``index``, the varied and fixed inputs,
    the metrics, ``error``), appended and flushed as runs finish and sorted by ``index`` once the
    sweep is complete, so two sweeps of the same spec give the same bytes.  ``DIR/timing.csv``
    holds what differs from one execution to the next (worker, instance, wall times).
    ``DIR/sweep.json`` records the spec and the digests of spec and FMUs; ``--resume`` refuses
    a DIR started from another spec or other FMUs and skips the runs already in the table (run
    ids are derived from the spec).  ``error`` is empty for a good run, else the first failure
    reason: ``fmu: ...`` (an FMU call failed), ``diverged: ...`` (non-finite, or the tracking
    error reached ``failure.max_error_deg``), ``saturated: ...`` (the torque went from one limit
    to the other within one gait phase, or stayed at the limit longer than
    ``failure.max_saturation_fraction`` of the window), ``chatter: ...`` (high-frequency torque
    of a phase above ``failure.max_phase_chatter`` x tau_max), ``worker: ...`` (the worker process
    died).

Spec (TOML; every key but ``duration`` and ``sampling.runs`` optional)::

    name = "example"
    duration = 6.0                  # simulated seconds per run
    master = "gauss-seidel"         # or "jacobi"
    metrics = ["rms_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index", "stable"]

    fmus = "native"                 # the project's C FMUs (GacppControllerC, ExoKneePlantC,
                                    # GaitPatternC), or "python" (the default: the pythonfmu FMUs)
    # or a table, role = path (relative to the spec); the roles it leaves out: the python set
    # [fmus]
    # plant = "MyKnee.fmu"

    [fixed.plant]                   # or "plant.scenario" = "walkon" directly under [fixed]
    scenario = "walkon"
    variation = 0

    [vary.plant]
    J_stance = { table2 = true }                      # Table 2's min..max of that phase and quantity
    B_stance = { min = 65.541, max = 84.397 }
    m_stance = { rel = 0.2 }                          # +-20 % around the FMU's start value
    seed = { min = 1, max = 100000 }                  # Integer parameter: integers drawn
    [vary.controller]
    q_cutoff_hz = { min = 10, max = 150, scale = "log" }
    mode = { values = "all" }                         # every code the FMU documents; or a list

    [sampling]
    method = "lhs"                  # "grid", "lhs" (scipy.stats.qmc Latin hypercube), "montecarlo"
    seed = 1
    runs = 40                       # total runs
    levels = 5                      # grid: points per range (or per range: { ..., levels = 3 })

    [failure]                       # the thresholds of the error reasons (defaults shown)
    max_error_deg = 20.0
    max_saturation_fraction = 0.05
    max_phase_chatter = 0.1

    [report]                        # defaults of gacpp sweep-report
    x = "plant.J_stance"
    y = "plant.B_stance"
    by = "controller.mode"

The native set computes the same numbers as the python set (each C FMU equals its pythonfmu
FMU bit for bit: tests/test_native_plant.py, tests/test_c_controller.py) with about ten times
the runs per second on 10-s walks (``benchmarks/sweep.py`` measures both side by side).

Dask's own log messages (scheduler, nanny, workers) show with ``-v`` only; a sweep prints its
progress bar (on a terminal) and its result line, and with ``-q`` only errors.

Value lists are crossed with the samples: with ``lhs`` or ``montecarlo`` every sample runs once
for every combination of the lists (``runs`` = samples x combinations, so the modes of a sample
see the same plant); ``{ values = [...], draw = true }`` draws the value per sample instead.  A
grid is the product of all levels and lists.

Modules: :mod:`~gacpp.study.sweep.spec` (parsing, sampling, the plan), :mod:`~gacpp.study.sweep.bind`
(the spec checked against the FMUs), :mod:`~gacpp.study.sweep.worker` (the Dask worker side: FMU
sets, plugin, one run, its metrics and failure reason), :mod:`~gacpp.study.sweep.runner`
(:func:`run_sweep`, the local cluster, the scheduling loop), :mod:`~gacpp.study.sweep.results`
(results.csv, timing.csv, sweep.json) and :mod:`~gacpp.study.sweep.report` (``gacpp sweep-report``).
"""

from __future__ import annotations

from gacpp.study.sweep.bind import bind, load_spec
from gacpp.study.sweep.report import load_sweep, summarize_groups, write_report
from gacpp.study.sweep.results import META, RESULTS, TIMING, TIMING_COLUMNS, read_results
from gacpp.study.sweep.runner import SweepResult, run_sweep, start_local_cluster
from gacpp.study.sweep.spec import (
                                    DEFAULT_METRICS,
                                    FAILURE_DEFAULTS,
                                    FMU_SETS,
                                    METHODS,
                                    METRICS,
                                    Run,
                                    SweepSpec,
                                    Varied,
                                    parse_spec,
)
from gacpp.study.sweep.worker import classify

__all__ = [
    "METHODS", "FMU_SETS", "METRICS", "DEFAULT_METRICS", "FAILURE_DEFAULTS", "RESULTS", "TIMING", "META",
    "TIMING_COLUMNS",
    "Varied", "Run", "SweepSpec", "SweepResult",
    "parse_spec", "load_spec", "bind", "run_sweep", "start_local_cluster", "read_results", "classify",
    "write_report", "load_sweep", "summarize_groups",
]
