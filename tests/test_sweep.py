"""Robustness sweeps (gacpp.study.sweep): spec parsing and sampling without FMUs;
sweeps on a two-worker LocalCluster (same seed -> same table, failing runs become rows, an
interrupted sweep resumed gives the uninterrupted table), the report."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gacpp.cli import COMMANDS, build_parser
from gacpp.cosim.master import CoSimulation
from gacpp.cosim.metrics import summarize
from gacpp.errors import GacppError
from gacpp.fmu.builder import build_fmu
from gacpp.study.sweep import (
    FAILURE_DEFAULTS,
    RESULTS,
    TIMING,
    classify,
    load_spec,
    parse_spec,
    results,
    run_sweep,
    start_local_cluster,
    worker,
    write_report,
)
from gacpp.study.sweep.runner import _lock

ROOT = Path(__file__).resolve().parents[1]
CI_SPEC = ROOT / "examples" / "sweep_ci.toml"
MC_SPEC = ROOT / "examples" / "sweep_montecarlo.toml"

BASE = """
duration = 0.5
[vary.plant]
J_stance = { min = 0.035, max = 0.038 }
B_stance = { min = 60.0, max = 90.0, scale = "log" }
seed = { min = 1, max = 9, integer = true }
[vary.controller]
mode = ["gacpp", "hybrid"]
[sampling]
method = "lhs"
seed = 5
runs = 12
"""


def _roles(p):
    return {"controller": p["GacppController"], "plant": p["ExoKneePlant"], "pattern": p["GaitPattern"]}


# ------------------------------------------------------------------------------------------------
# spec and sampling (no FMU)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, words", [
    ("[sampling]\nruns = 2\n", ["duration"]),
    ("duration = 1\ncolour = 3\n[sampling]\nruns = 2\n", ["colour"]),
    ("duration = -1\n[sampling]\nruns = 2\n", ["duration"]),
    ("duration = 1\n[sampling]\nmethod = 'sobol'\nruns = 2\n", ["sampling.method", "sobol"]),
    ("duration = 1\n[sampling]\nmethod = 'lhs'\n", ["sampling.runs"]),
    ("duration = 1\n[vary.plant]\nJ_stance = { min = 2, max = 1 }\n[sampling]\nruns = 2\n",
     ["vary.plant.J_stance", "min"]),
    ("duration = 1\n[vary.plant]\nJ_stance = { min = 1 }\n[sampling]\nruns = 2\n", ["vary.plant.J_stance", "max"]),
    ("duration = 1\n[vary.plant]\nJ_stance = { mni = 1, max = 2 }\n[sampling]\nruns = 2\n",
     ["vary.plant.J_stance", "mni"]),
    ("duration = 1\n[vary.plant]\nm_stance = { rel = 1.5 }\n[sampling]\nruns = 2\n", ["vary.plant.m_stance.rel"]),
    ("duration = 1\n[vary.plant]\nm_stance = { table2 = true }\n[sampling]\nruns = 2\n",
     ["vary.plant.m_stance", "table2"]),
    ("duration = 1\n[vary]\n\"knee.J\" = [1, 2]\n[sampling]\nruns = 2\n", ["vary.knee.J", "role"]),
    ("duration = 1\nmetrics = ['rms', 'stable']\n[sampling]\nruns = 2\n", ["metrics", "rms"]),
    ("duration = 1\n[failure]\nmax_error = 3\n[sampling]\nruns = 2\n", ["failure.max_error"]),
    ("duration = 1\n[fixed.plant]\nseed = 1\n[vary.plant]\nseed = [1, 2]\n[sampling]\nruns = 2\n",
     ["plant.seed", "both"]),
    ("duration = 1\n[sampling\n", ["TOML"]),
])
def test_bad_spec_names_the_key(text, words):
    with pytest.raises(ValueError) as err:
        parse_spec(text, source="bad.toml")
    msg = str(err.value)
    assert msg.startswith("bad.toml")
    for w in words:
        assert w in msg


def test_runs_must_be_a_multiple_of_the_crossed_lists():
    spec = parse_spec(BASE.replace("runs = 12", "runs = 7"), source="s.toml")
    with pytest.raises(ValueError, match=r"sampling.runs = 7 .* multiple of the 2 combinations"):
        spec.samples()


def test_samples_are_deterministic_in_range_and_crossed():
    a = parse_spec(BASE).samples()
    assert a == parse_spec(BASE).samples()
    assert a != parse_spec(BASE.replace("seed = 5", "seed = 6")).samples()
    assert len(a) == 12
    for i in range(0, 12, 2):  # each sample runs once per mode, with the same plant
        assert [a[i]["controller.mode"], a[i + 1]["controller.mode"]] == ["gacpp", "hybrid"]
        assert {k: v for k, v in a[i].items() if k != "controller.mode"} == \
               {k: v for k, v in a[i + 1].items() if k != "controller.mode"}
    js = [r["plant.J_stance"] for r in a[::2]]
    bs = [r["plant.B_stance"] for r in a[::2]]
    seeds = [r["plant.seed"] for r in a[::2]]
    assert all(0.035 <= j <= 0.038 for j in js) and all(60 <= b <= 90 for b in bs)
    assert all(isinstance(s, int) and 1 <= s <= 9 for s in seeds)
    # Latin hypercube: one sample in each of the 6 strata of every dimension
    assert sorted(int((j - 0.035) / 0.003 * 6) for j in js) == list(range(6))
    assert sorted(int(math.log(b / 60) / math.log(90 / 60) * 6) for b in bs) == list(range(6))


def test_montecarlo_draw_and_grid():
    mc = parse_spec(BASE.replace('"lhs"', '"montecarlo"').replace('["gacpp", "hybrid"]',
                                                                    '{ values = ["gacpp", "hybrid"], draw = true }'))
    s = mc.samples()
    assert len(s) == 12 and {r["controller.mode"] for r in s} <= {"gacpp", "hybrid"}
    grid = parse_spec("duration = 1\n[vary.plant]\nJ_stance = { min = 1, max = 3, levels = 3 }\n"
                      "B_stance = { min = 10, max = 1000, scale = 'log' }\n[vary.controller]\nmode = ['pd', 'dob']\n"
                      "[sampling]\nmethod = 'grid'\nlevels = 3\n")
    g = grid.samples()
    assert len(g) == 18
    assert sorted({r["plant.J_stance"] for r in g}) == [1.0, 2.0, 3.0]
    assert sorted({round(r["plant.B_stance"], 9) for r in g}) == [10.0, 100.0, 1000.0]
    with pytest.raises(ValueError, match="grid has 18 points"):
        parse_spec("duration = 1\n[vary.plant]\nJ_stance = { min = 1, max = 3, levels = 3 }\n"
                   "B_stance = { min = 10, max = 1000, levels = 3 }\n[vary.controller]\nmode = ['pd', 'dob']\n"
                   "[sampling]\nmethod = 'grid'\nruns = 10\n").samples()


def test_table2_ranges():
    spec = parse_spec(MC_SPEC.read_text(), source=str(MC_SPEC))
    rng = {v.key: (v.lo, v.hi) for v in spec.varied if v.kind == "range"}
    assert rng["plant.J_stance"] == (0.035649, 0.037462)
    assert rng["plant.B_stance"] == (65.541, 84.397)
    assert rng["plant.J_swing"] == (0.0036194, 0.0069679)
    assert rng["plant.B_swing"] == (4.4496, 5.7227)
    assert spec.runs == 1000 and spec.method == "montecarlo"


def test_classify():
    ok = {"rms_error_deg": 1.0, "max_abs_error_deg": 3.0, "max_abs_tau_nm": 90.0, "saturation_fraction": 0.0,
          "max_phase_chatter": 1.0, "_bang": False}
    f = dict(FAILURE_DEFAULTS)
    assert classify(ok, 115.0, f) == ""
    assert classify({**ok, "rms_error_deg": math.inf}, 115.0, f).startswith("diverged")
    assert classify({**ok, "max_abs_error_deg": 25.0}, 115.0, f).startswith("diverged: |theta_ref - theta| reached 25")
    assert classify({**ok, "_bang": True}, 115.0, f).startswith("saturated")
    assert classify({**ok, "saturation_fraction": 0.2}, 115.0, f).startswith("saturated: torque at the limit in 20")
    assert classify({**ok, "max_phase_chatter": 20.0}, 115.0, f).startswith("chatter")


def test_torn_last_line_is_dropped(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("a,b\n1,2\n3,")
    assert results.read_rows(p, ["a", "b"]) == [["1", "2"]]
    assert p.read_text() == "a,b\n1,2\n"
    with pytest.raises(ValueError, match="columns differ"):
        results.read_rows(p, ["a", "c"])


def test_commands_are_added():
    """The sweep commands of the ``gacpp`` command line (gacpp.cli)."""
    p = build_parser()
    handlers = COMMANDS
    assert {"sweep", "sweep-report"} <= set(handlers)
    args = p.parse_args(["sweep", "spec.toml", "--workers", "2", "--out", "o", "--resume"])
    assert (args.spec, args.workers, args.out, args.resume, args.scheduler) == ("spec.toml", 2, "o", True, None)
    with pytest.raises(SystemExit):
        p.parse_args(["sweep", "spec.toml", "--workers", "2", "--scheduler", "tcp://x:1"])
    with pytest.raises(GacppError, match="nope.toml"):  # the command line's one-line error (exit code 2)
        handlers["sweep"](p.parse_args(["sweep", "nope.toml"]))
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        load_spec("nope.toml")
    assert p.parse_args(["sweep-report", "d", "--x", "a", "--y", "b"]).x == "a"


# ------------------------------------------------------------------------------------------------
# sweeps of FMUs on a two-worker LocalCluster
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    cluster, cl = start_local_cluster(2)
    yield cl
    cl.close()
    cluster.close()


@pytest.fixture(scope="module")
def ci_sweep(project_fmus, client, tmp_path_factory):
    """The CI example swept once, uninterrupted."""
    spec = load_spec(CI_SPEC, fmus=_roles(project_fmus))
    out = tmp_path_factory.mktemp("ci")
    res = run_sweep(spec, out, client=client, progress=False)
    return spec, out, res


def _table(out):
    with open(Path(out) / RESULTS, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.integration
def test_ci_sweep_on_two_workers(ci_sweep, client):
    spec, out, res = ci_sweep
    assert len(client.nthreads()) == 2
    assert (res.total, res.done, res.new, res.complete) == (8, 8, 8, True)
    rows = _table(out)
    assert [r["run_id"] for r in rows] == [r.run_id for r in spec.plan()]
    assert list(rows[0]) == spec.columns()
    assert {r["controller.mode"] for r in rows} == {"pd", "dob", "hybrid", "gacpp"}
    for r in rows:
        assert r["error"] == "" or r["error"].split(":")[0] in ("diverged", "saturated", "chatter")
        assert math.isfinite(float(r["rms_error_deg"])) and r["stable"] in ("true", "false")
    timing = list(csv.DictReader(open(out / TIMING)))
    assert len(timing) == 8
    # instances are reused: at most one opened per worker
    assert sum(t["new_instance"] == "true" for t in timing) <= 2
    assert all(float(t["sim_wall_s"]) > 0 for t in timing)


@pytest.mark.integration
def test_rows_equal_a_run_of_fresh_instances(ci_sweep):
    """A reset-and-reused worker instance gives what fresh instances give."""
    spec, out, _ = ci_sweep
    rows = _table(out)
    for run in (spec.plan()[3], spec.plan()[6]):
        data, _u, info = CoSimulation(spec.fmus, None).run(spec.duration, parameters=run.params)
        m = summarize(data, 1e-3, run.tau_max)
        assert float(rows[run.index]["rms_error_deg"]) == m["rms_error_deg"]
        assert float(rows[run.index]["chatter_index"]) == m["chatter_index"]


@pytest.mark.integration
def test_same_seed_same_table(ci_sweep, client, tmp_path):
    spec, out, _ = ci_sweep
    again = load_spec(CI_SPEC, fmus=spec.fmus)
    run_sweep(again, tmp_path / "again", client=client, progress=False)
    assert (tmp_path / "again" / RESULTS).read_bytes() == (out / RESULTS).read_bytes()


@pytest.mark.integration
def test_interrupted_sweep_resumed_gives_the_same_table(ci_sweep, client, tmp_path):
    spec, out, _ = ci_sweep
    full = (out / RESULTS).read_bytes()
    # 1) stopped by --limit, then a torn line as a kill during a write leaves it
    part = tmp_path / "limited"
    res = run_sweep(load_spec(CI_SPEC, fmus=spec.fmus), part, client=client, limit=3, progress=False)
    assert (res.done, res.complete) == (3, False)
    with open(part / RESULTS, "a") as f:
        f.write("00007-deadbeef,7,0.03")
    with pytest.raises(ValueError, match="--resume"):
        run_sweep(load_spec(CI_SPEC, fmus=spec.fmus), part, client=client, progress=False)
    res = run_sweep(load_spec(CI_SPEC, fmus=spec.fmus), part, client=client, resume=True, progress=False)
    assert (res.new, res.done, res.complete) == (5, 8, True)
    assert (part / RESULTS).read_bytes() == full
    # 2) Ctrl-C after two rows
    inter = tmp_path / "interrupted"
    seen = []

    def stop(row):
        seen.append(row)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_spec(CI_SPEC, fmus=spec.fmus), inter, client=client, on_row=stop, progress=False)
    assert len(_table(inter)) == 2
    res = run_sweep(load_spec(CI_SPEC, fmus=spec.fmus), inter, client=client, resume=True, progress=False)
    assert res.new == 6 and (inter / RESULTS).read_bytes() == full


@pytest.mark.integration
def test_resume_refuses_another_spec(ci_sweep, client, tmp_path):
    spec, out, _ = ci_sweep
    other = tmp_path / "other.toml"
    other.write_text(CI_SPEC.read_text().replace("seed = 11", "seed = 12"))
    with pytest.raises(ValueError, match="another spec .*sampling"):
        run_sweep(load_spec(other, fmus=spec.fmus), out, client=client, resume=True, progress=False)


FAILING = """
duration = 0.5
[fixed.plant]
scenario = "walkon"
[vary.controller]
q_cutoff_hz = [45, 600]              # 600 Hz is above the Nyquist frequency: the FMU refuses it
Kp = [600, 1e6]                      # a gain that keeps the torque at its limit
[sampling]
method = "grid"
"""


@pytest.mark.integration
def test_failing_runs_become_rows(project_fmus, client, tmp_path):
    path = tmp_path / "failing.toml"
    path.write_text(FAILING)
    spec = load_spec(path, fmus=_roles(project_fmus))
    res = run_sweep(spec, tmp_path / "out", client=client, progress=False)
    assert (res.done, res.failed, res.complete) == (4, 3, True)
    rows = {(r["controller.q_cutoff_hz"], r["controller.Kp"]): r for r in _table(tmp_path / "out")}
    assert rows[("45", "600")]["error"] == ""
    assert rows[("45", "1000000.0")]["error"].startswith("saturated")
    for kp in ("600", "1000000.0"):
        r = rows[("600", kp)]
        assert r["error"].startswith("fmu: ") and "Nyquist" in r["error"]
        assert r["rms_error_deg"] == ""


@pytest.mark.integration
def test_worker_recreates_a_failed_instance(project_fmus, tmp_path):
    """The worker side without Dask: a run whose FMU fails drops the instance; the next run
    opens a new one and succeeds."""
    path = tmp_path / "failing.toml"
    path.write_text(FAILING)
    spec = load_spec(path, fmus=_roles(project_fmus))
    key, blobs, _ = worker.pack_fmus(spec)
    key = "test-" + key
    worker.install_fmus(key, blobs, spec.master, spec.step_size, str(tmp_path / "worker"))
    try:
        plan = {(r.inputs["controller.q_cutoff_hz"], r.inputs["controller.Kp"]): r for r in spec.plan()}
        common = {"duration": spec.duration, "metrics": list(spec.metrics), "failure": dict(spec.failure)}

        def job(run):
            return {"run_id": run.run_id, "index": run.index, "params": run.params, "tau_max": run.tau_max, **common}

        good, bad = plan[(45, 600)], plan[(600, 600)]
        out = [worker.run_one(key, job(r)) for r in (good, good, bad, good)]
        assert [o["error"][:4] for o in out] == ["", "", "fmu:", ""]
        assert [(o["instance"], o["new_instance"]) for o in out] == [(1, True), (1, False), (1, False), (2, True)]
        assert out[0]["metrics"] == out[1]["metrics"] == out[3]["metrics"]
        assert Path(worker._SETS[key].paths["plant"]).is_relative_to(tmp_path / "worker")
    finally:
        worker._SETS.pop(key).close_all()


@pytest.mark.integration
def test_spec_checked_against_the_fmus(project_fmus, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = 1\n[vary.plant]\nJ_stanse = { min = 1, max = 2 }\n[sampling]\nruns = 2\n")
    with pytest.raises(ValueError, match=r"vary.plant.J_stanse: .*no parameter 'J_stanse'; known: .*J_stance"):
        load_spec(bad, fmus=_roles(project_fmus))
    bad.write_text("duration = 1\n[fixed.controller]\nmode = 'fast'\n[sampling]\nruns = 2\n")
    with pytest.raises(ValueError, match=r"fixed.controller.mode: .*fast"):
        load_spec(bad, fmus=_roles(project_fmus))
    spec = load_spec(CI_SPEC, fmus=_roles(project_fmus))
    mode = next(v for v in spec.varied if v.key == "controller.mode")
    assert mode.values == ("pd", "dob", "hybrid", "gacpp") and mode.codes == (0, 1, 2, 3)
    m = next(v for v in spec.varied if v.key == "plant.m_stance")
    assert (m.lo, m.hi) == pytest.approx((70.5 * 0.8, 70.5 * 1.2))


@pytest.mark.integration
def test_report(ci_sweep, tmp_path):
    spec, out, _ = ci_sweep
    paths = write_report(out)
    for name in ("summary.csv", "report.md", "sweep_stability.png", "sweep_rms.png", "sweep_sensitivity.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    assert set(paths) >= {"summary", "report", "stability map", "rms distribution"}
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert [s["group"] for s in summary] == ["pd", "dob", "hybrid", "gacpp"]
    assert sum(int(s["runs"]) for s in summary) == 8
    assert "| group |" in (out / "report.md").read_text()
    with pytest.raises(ValueError, match="--x 'plant.nope'"):
        write_report(out, x="plant.nope")


@pytest.mark.integration
def test_command_runs_a_sweep_of_its_own_cluster(project_fmus, tmp_path, capsys):
    """The command line's handlers end to end: its own one-worker LocalCluster, then the report."""
    spec = tmp_path / "two.toml"
    d = project_fmus
    spec.write_text(f"""
duration = 0.3
[fmus]
controller = "{d['GacppController']}"
plant = "{d['ExoKneePlant']}"
pattern = "{d['GaitPattern']}"
[vary.controller]
mode = ["gacpp", "hybrid"]
[sampling]
runs = 2
""")
    p = build_parser()
    handlers = COMMANDS
    out = tmp_path / "o"
    assert handlers["sweep"](p.parse_args(["sweep", str(spec), "--workers", "1", "--out", str(out),
                                           "--build-dir", str(d["dir"])])) == 0
    assert "2 of 2 runs" in capsys.readouterr().out
    assert len(_table(out)) == 2
    assert handlers["sweep-report"](p.parse_args(["sweep-report", str(out)])) == 0
    assert (out / "sweep_rms.png").is_file()


# ------------------------------------------------------------------------------------------------
# the folder: one sweep at a time, foreign files kept, any text in a cell
# ------------------------------------------------------------------------------------------------
@pytest.mark.integration
def test_a_second_sweep_into_a_folder_in_use_is_refused(project_fmus, client, tmp_path):
    out = tmp_path / "busy"
    spec = load_spec(CI_SPEC, fmus=_roles(project_fmus))
    with _lock(out):  # the lock another sweep holds (flock is per open file, so this process conflicts too)
        with pytest.raises(ValueError, match="in use by another sweep"):
            run_sweep(spec, out, client=client, limit=1, progress=False)
    assert not (out / RESULTS).exists()
    res = run_sweep(spec, out, client=client, limit=1, progress=False)  # released: it runs
    assert res.done == 1


@pytest.mark.integration
def test_tables_not_written_by_a_sweep_are_kept(project_fmus, client, tmp_path):
    out = tmp_path / "foreign"
    out.mkdir()
    (out / RESULTS).write_text("my own results\n")
    spec = load_spec(CI_SPEC, fmus=_roles(project_fmus))
    with pytest.raises(ValueError, match=f"holds {RESULTS} but no sweep.json"):
        run_sweep(spec, out, client=client, limit=1, progress=False)
    assert (out / RESULTS).read_text() == "my own results\n"
    res = run_sweep(spec, out, client=client, limit=1, overwrite=True, progress=False)
    assert res.done == 1 and _table(out)[0]["run_id"] == spec.plan()[0].run_id


def test_a_cell_may_hold_any_text(tmp_path):
    """Error messages end up in cells: line and paragraph separators, quotes and CR LF round-trip."""
    path = tmp_path / "t.csv"
    rows = [["a", 'x\u2028y\u2029z "q", \r\n end'], ["b", "\x0b\x0c\x1c\x1d\x1e\x85"]]
    results.write_rows(path, ["id", "error"], rows)
    assert results.read_rows(path, ["id", "error"]) == rows
    assert results.read_rows(path, ["id", "error"]) == rows  # and it did not rewrite it as torn


# ------------------------------------------------------------------------------------------------
# clusters: a run that kills its worker; a cluster of separate processes (dask scheduler/worker)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def crash_plant(tmp_path_factory):
    out = tmp_path_factory.mktemp("crash_plant")
    return build_fmu(Path(__file__).parent / "crash_plant" / "gacpp_crash_plant.py", out, include_base=False,
                     units={"tau": "N.m", "theta": "rad", "omega": "rad/s"})


@pytest.mark.integration
def test_a_run_that_kills_its_worker_fails_alone(project_fmus, crash_plant, tmp_path):
    spec_path = tmp_path / "crash.toml"
    spec_path.write_text("""
duration = 0.05
[vary.plant]
crash = [0, 1]
[vary.controller]
Kp = [500, 550, 600]
[sampling]
method = "grid"
""")
    spec = load_spec(spec_path, fmus={**_roles(project_fmus), "plant": crash_plant})
    cluster, cl = start_local_cluster(2)  # its own: the test kills workers
    try:
        res = run_sweep(spec, tmp_path / "out", client=cl, progress=False)
        # the dead workers' extractions are gone: per live worker one extracted FMU per role
        dirs = cl.run(lambda dask_worker: dask_worker.local_directory)
        for d in dirs.values():
            extracted = [p for p in Path(d).glob("gacpp-sweep/*/extracted/*") if p.is_dir()]
            assert len(extracted) <= 3, extracted
    finally:
        cl.close()
        cluster.close()
    rows = _table(tmp_path / "out")
    assert (res.done, res.failed, res.complete) == (6, 3, True)
    for r in rows:
        if r["plant.crash"] == "1":
            assert r["error"].startswith("worker: the run killed its worker") and r["rms_error_deg"] == ""
        else:  # run on the same cluster, some beside a dying worker: real rows
            assert r["error"] == "" and math.isfinite(float(r["rms_error_deg"]))


@pytest.mark.integration
def test_sweep_on_a_cluster_of_separate_processes(ci_sweep, project_fmus, tmp_path):
    """``dask scheduler`` and two ``dask worker`` processes on loopback, the sweep given by
    ``--scheduler``: the table equals the LocalCluster's."""
    _spec, out, _ = ci_sweep
    bindir = Path(sys.executable).parent
    sfile = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sfile)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while not sfile.is_file() or not sfile.read_text().strip():
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.2)
        address = json.loads(sfile.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", address, "--nthreads", "1",
                                           "--host", "127.0.0.1", "--no-dashboard"], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          start_new_session=True))
        from distributed import Client
        with Client(address) as c:
            c.wait_for_workers(2, timeout=60)
        there = tmp_path / "there"
        r = subprocess.run([sys.executable, "-m", "gacpp", "sweep", str(CI_SPEC), "--scheduler", address,
                            "--out", str(there), "--build-dir", str(project_fmus["dir"])],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert "8 of 8 runs" in r.stdout
        assert (there / RESULTS).read_bytes() == (out / RESULTS).read_bytes()
        workers = {t["worker"] for t in csv.DictReader(open(there / TIMING))}
        assert len(workers) == 2
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
