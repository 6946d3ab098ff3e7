"""Sweeps on the native FMU set (``fmus = "native"``) and what a sweep prints.

The native set (GacppControllerC, ExoKneePlantC, GaitPatternC) gives the pythonfmu set's numbers,
so ``examples/sweep_montecarlo.toml`` runs on it: its first runs are checked here against the
same runs on the pythonfmu FMUs. ``gacpp sweep`` prints its result line and nothing else (no Dask
log line from the scheduler, the nannies or the workers) unless ``-v``; ``-q`` prints errors only.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gacpp.cosim import metrics
from gacpp.cosim.master import CoSimulation
from gacpp.study.sweep import FMU_SETS, RESULTS, load_spec, parse_spec, run_sweep, start_local_cluster
from gacpp.study.sweep.bind import set_paths
from gacpp.study.sweep.worker import run_metrics

ROOT = Path(__file__).resolve().parents[1]
CI_SPEC = ROOT / "examples" / "sweep_ci.toml"
MC_SPEC = ROOT / "examples" / "sweep_montecarlo.toml"
SMALL = """
duration = 0.3
{fmus}
[vary.controller]
mode = ["gacpp", "hybrid"]
[sampling]
runs = 2
"""


def _python(p):
    return {"controller": p["GacppController"], "plant": p["ExoKneePlant"], "pattern": p["GaitPattern"]}


def test_the_spec_names_a_set_or_paths(tmp_path):
    assert parse_spec(SMALL.format(fmus=""), source="s").fmu_set == "python"
    assert parse_spec(SMALL.format(fmus='fmus = "native"'), source="s").fmu_set == "native"
    spec = parse_spec(SMALL.format(fmus='[fmus]\nplant = "k.fmu"'), source="s", base_dir=tmp_path)
    assert (spec.fmu_set, spec.fmu_paths) == ("python", {"plant": tmp_path / "k.fmu"})
    for bad in ('fmus = "c"', "fmus = 3"):
        with pytest.raises(ValueError, match="fmus"):
            parse_spec(SMALL.format(fmus=bad), source="s")
    assert set_paths("native", tmp_path) == {r: tmp_path / f"{m}.fmu" for r, m in FMU_SETS["native"].items()}
    (tmp_path / "x.toml").write_text(SMALL.format(fmus='fmus = "native"'))
    with pytest.raises(FileNotFoundError, match="ExoKneePlantC.fmu|GacppControllerC.fmu|GaitPatternC.fmu"):
        load_spec(tmp_path / "x.toml", build_dir=tmp_path / "empty")


@pytest.mark.integration
def test_the_workers_high_pass_gives_the_metrics_own_numbers(project_fmus):
    """A sweep's workers import scipy.signal, and the metrics' high-pass then runs in scipy's
    sosfilt: every metric of walks (the chatter of the whole window and of each phase) and the
    high-pass of random signals equal those of the metrics' own loop, bit for bit."""

    assert "scipy.signal" in sys.modules and metrics._scipy_sosfilt() is not None
    spec = load_spec(MC_SPEC, build_dir=project_fmus["dir"])
    rng = np.random.default_rng(4)
    signals = [rng.standard_normal(n) * 10 ** rng.uniform(-3, 3) for n in (100, 999, 5000)]
    with CoSimulation(spec.fmus, None) as cs:
        runs = [cs.run(4.0, parameters=run.params)[0] for run in spec.plan()[:2]]

    def figures():
        return ([metrics.summarize(d, 1e-3, 115.0) for d in runs],
                [metrics.highpass_filtfilt(x, 100.0, 1e3) for x in signals])
    fast = figures()
    saved = list(metrics._SOSFILT)
    metrics._SOSFILT[:] = [None]  # the metrics' own loop
    try:
        slow = figures()
    finally:
        metrics._SOSFILT[:] = saved
    assert fast[0] == slow[0] and all(np.array_equal(a, b) for a, b in zip(fast[1], slow[1]))
    assert all(m["chatter_index"] > 0 for m in fast[0])


@pytest.mark.integration
def test_montecarlo_example_runs_on_the_native_set_with_the_python_numbers(project_fmus):
    """The example names the native set; its first six runs (three knees, GACPP and hybrid, 10 s
    each) give every metric equal to the same runs on the pythonfmu FMUs."""
    native = load_spec(MC_SPEC, build_dir=project_fmus["dir"])
    python = load_spec(MC_SPEC, build_dir=project_fmus["dir"], fmus=_python(project_fmus))
    assert native.fmu_set == "native" and {p.name for p in native.fmus.values()} == {
        f"{m}.fmu" for m in FMU_SETS["native"].values()}
    plan = native.plan()
    assert [r.run_id for r in plan] == [r.run_id for r in python.plan()]
    metrics = {}
    for name, spec in (("native", native), ("python", python)):
        with CoSimulation(spec.fmus, None, master=spec.master) as cs:
            metrics[name] = []
            for run in plan[:6]:
                data, _u, info = cs.run(spec.duration, parameters=run.params)
                assert not info["error"], info["error"]
                m = run_metrics(data, cs.h, run.tau_max)
                metrics[name].append({k: m[k] for k in spec.metrics})
    assert metrics["native"] == metrics["python"]
    assert len({r.params["controller"]["mode"] for r in plan[:6]}) == 2  # both modes


@pytest.mark.integration
def test_a_sweep_of_the_native_set_writes_the_python_sets_rows(project_fmus, tmp_path):
    """The same two-run spec swept on each set (one LocalCluster): identical result tables."""
    cluster, client = start_local_cluster(1)
    tables = {}
    try:
        for name, fmus in (("native", 'fmus = "native"'), ("python", "")):
            spec_file = tmp_path / f"{name}.toml"
            spec_file.write_text(SMALL.format(fmus=fmus))
            spec = load_spec(spec_file, build_dir=project_fmus["dir"], fmus=None if name == "native" else
                             _python(project_fmus))
            res = run_sweep(spec, tmp_path / name, client=client, progress=False)
            assert res.complete and res.failed == 0
            with open(tmp_path / name / RESULTS, newline="") as f:
                tables[name] = list(csv.reader(f))
    finally:
        client.close()
        cluster.close()
    assert tables["native"] == tables["python"] and len(tables["native"]) == 3


def _sweep(spec: Path, args: list[str], tmp_path: Path, build_dir: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gacpp.cli", "sweep", str(spec), "--workers", "2",
                           "--build-dir", str(build_dir), "--out", str(tmp_path / "o"), "--overwrite", *args],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.mark.integration
def test_a_sweep_prints_its_result_line_and_nothing_else(project_fmus, tmp_path):
    """``gacpp sweep examples/sweep_ci.toml --workers 2``: stdout is the result line, stderr is
    empty (no progress bar either: stderr is not a terminal); ``-v`` shows Dask's logs of this
    process (scheduler, nannies) and of the workers; ``-q`` prints nothing (not even that the
    sweep is incomplete)."""
    plain = _sweep(CI_SPEC, [], tmp_path, project_fmus["dir"])
    assert plain.returncode == 0, plain.stderr
    assert plain.stderr == "", plain.stderr
    assert plain.stdout.splitlines() == [plain.stdout.strip()] and "8 of 8 runs" in plain.stdout
    small = tmp_path / "small.toml"
    small.write_text(SMALL.format(fmus='fmus = "native"'))
    verbose = _sweep(small, ["-v"], tmp_path, project_fmus["dir"])
    assert verbose.returncode == 0 and "2 of 2 runs" in verbose.stdout
    assert "distributed.scheduler" in verbose.stderr and "distributed.nanny" in verbose.stderr
    assert "distributed.worker" in verbose.stderr  # the workers' own handlers
    quiet = _sweep(small, ["-q", "--limit", "1"], tmp_path, project_fmus["dir"])
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""
