"""Throughput of ``gacpp sweep``: runs per second of the native FMU set against the pythonfmu set;
with 1 and with 2 LocalCluster workers, measured in the same run of this script, their ratio
(target >= 1.7 on a 2-core machine), and the per-run overhead beyond the simulation itself.

The sweep is a Monte Carlo over Table 2's ranges on the walkon plant, GACPP and hybrid modes
(the shape of ``examples/sweep_montecarlo.toml``), ``--runs`` runs of ``--duration`` s.  Both
clusters (1 and 2 workers) are started first and warmed up (one run per worker opens its FMU
instances; start and warm-up are printed apart).  Then, for ``--rounds`` rounds, each with its own
sampling seed, four measurements follow one another: the sweep on 1 worker, on 2 workers, the same
runs in one plain process and in two plain processes at once (``CoSimulation.run`` in a loop, no
Dask; each process timed from its first run to its last, after opening its instances).  A sweep
is timed from its first submission to its last row written.  The figures are
medians over the rounds, so that a change of the machine's load hits every measurement alike.

``plain_ratio_2_to_1`` is what the machine itself allows: on a virtual machine whose two vCPUs
share a physical core, its caches or a busy host, it is below 2, and the sweep's ratio cannot
exceed it by much; ``ratio_to_plain`` is the part of that ceiling the sweep gets.

Overheads, from the 1-worker sweeps:

* ``sim_ms_per_run``: the master loop of ``CoSimulation.run`` (``info["wall_s"]``): the simulation;
* ``worker_overhead_ms_per_run``: the rest of the run on the worker (reset, parameters,
  initialisation, result arrays, metrics);
* ``dispatch_overhead_ms_per_run``: beyond the worker (Dask scheduling and transfer, CSV writing);
* ``direct_overhead_ms_per_run``: the same runs in one plain process minus their loops, for
  comparison (the part of the overhead that is not Dask's).

Then the FMU sets side by side: the same sweep (``--set-runs`` runs of ``--set-duration`` s, the
duration of ``examples/sweep_montecarlo.toml``) on the 2-worker cluster with the native FMUs
(``fmus = "native"``: GacppControllerC, ExoKneePlantC, GaitPatternC) and with the pythonfmu FMUs,
interleaved over the rounds: ``native_runs_per_s``, ``pythonfmu_runs_per_s`` and their ratio
(target >= 10), and the per-run simulation time of each (``*_sim_ms_per_run``). The two sets give
the same numbers (tests/test_sweep_native.py).

    python benchmarks/sweep.py [--runs N] [--duration S] [--rounds R] [--set-runs N] [--set-duration S]
                               [--build-dir DIR] [--sets-only]
"""

from __future__ import annotations

import argparse
import csv
import logging
import multiprocessing
import statistics
import tempfile
import time
from pathlib import Path

from gacpp.cosim.master import CoSimulation
from gacpp.fmu.registry import ensure_built
from gacpp.study.sweep import bind, parse_spec, run_sweep, start_local_cluster
from gacpp.study.sweep.bind import set_paths
from gacpp.study.sweep.worker import run_metrics

SPEC = """
name = "benchmark"
duration = {duration}
[fixed.plant]
scenario = "walkon"
variation = 0
[vary.plant]
J_stance = {{ table2 = true }}
B_stance = {{ table2 = true }}
J_swing = {{ table2 = true }}
B_swing = {{ table2 = true }}
seed = {{ min = 1, max = 1000000 }}
[vary.controller]
mode = ["gacpp", "hybrid"]
[sampling]
method = "montecarlo"
seed = {seed}
runs = {runs}
"""


def _spec(fmus, runs, duration, seed):
    return bind(parse_spec(SPEC.format(runs=runs, duration=duration, seed=seed), source="benchmark"), fmus=fmus)


def _set_figures(client, sets: dict, runs: int, duration: float, rounds: int, folder: Path) -> None:
    """The native and the pythonfmu set swept alike on ``client``, interleaved; prints the figures."""
    for name, fmus in sets.items():  # warm-up: each worker opens its instances of the set
        run_sweep(_spec(fmus, 4, duration, seed=98), folder / f"warm-{name}", client=client, progress=False)
    res: dict[str, list] = {name: [] for name in sets}
    for k in range(rounds):
        for name, fmus in sets.items():
            res[name].append(_sweep_round(client, fmus, runs, duration, 100 + k, folder / f"{name}-{k}"))
    print(f"sets: {runs} x {duration:g} s per sweep on 2 workers (walkon, Table 2 Monte Carlo, gacpp + hybrid); "
          f"medians of {rounds} interleaved rounds")
    for name in sets:
        each = ", ".join(format(d["rps"], ".2f") for d in res[name])
        print(f"{name}_runs_per_s: {statistics.median(d['rps'] for d in res[name]):.3f}   (rounds: {each})")
        print(f"{name}_sim_ms_per_run: {1e3 * statistics.median(d['sim'] for d in res[name]):.1f}")
        print(f"{name}_run_ms_per_run: {1e3 * statistics.median(d['run'] for d in res[name]):.1f}")
        print(f"{name}_failed_runs: {sum(d['failed'] for d in res[name])}")
    ratios = [a["rps"] / b["rps"] for a, b in zip(res["native"], res["pythonfmu"])]
    print(f"runs_per_s_ratio_native_to_pythonfmu: {statistics.median(ratios):.1f}   "
          f"(rounds: {', '.join(f'{r:.1f}' for r in ratios)})")


def _timing(folder: Path) -> list[dict]:
    with open(folder / "timing.csv", newline="") as f:
        return list(csv.DictReader(f))


def _plain(args) -> tuple[float, float, int]:
    """In a plain process: (wall of the runs, sum of their loops, runs) without Dask; ``start``
    0 or 1 takes half of the runs (two processes share a sweep), None all of them."""
    fmus, runs, duration, seed, start = args
    spec = _spec(fmus, runs, duration, seed=seed)
    plan = spec.plan()
    if start is not None:  # every other sample, each with both modes: the halves cost alike
        plan = [r for r in plan if (r.index // 2) % 2 == start]
    with CoSimulation(spec.fmus, None, master=spec.master) as cs:
        cs.run(duration, parameters=plan[0].params)  # warm-up: instances, caches
        loops = 0.0
        t0 = time.perf_counter()
        for run in plan:
            data, _u, info = cs.run(duration, parameters=run.params)
            run_metrics(data, cs.h, run.tau_max)
            loops += info["wall_s"]
        return time.perf_counter() - t0, loops, len(plan)


def _sweep_round(client, fmus, runs, duration, seed, folder: Path) -> dict:
    r = run_sweep(_spec(fmus, runs, duration, seed), folder, client=client, progress=False)
    t = _timing(folder)
    return {"rps": r.new / r.wall_s, "wall": r.wall_s, "sim": statistics.mean(float(x["sim_wall_s"]) for x in t),
            "run": statistics.mean(float(x["run_wall_s"]) for x in t),
            "new_instances": sum(x["new_instance"] == "true" for x in t), "failed": r.failed}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=40, help="runs per sweep (even; default 40)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run (default 3)")
    ap.add_argument("--rounds", type=int, default=4, help="rounds of the four measurements (default 4)")
    ap.add_argument("--set-runs", type=int, default=40, help="runs per sweep of each FMU set (even; default 40)")
    ap.add_argument("--set-duration", type=float, default=10.0, help="simulated seconds per run of the sets "
                    "(default 10, as examples/sweep_montecarlo.toml)")
    ap.add_argument("--sets-only", action="store_true", help="only the native against the pythonfmu set")
    ap.add_argument("--build-dir", default="build")
    args = ap.parse_args()
    logging.getLogger("distributed").setLevel(logging.ERROR)
    fmus = {r: str(p) for r, p in ensure_built(args.build_dir).items()}
    native = {r: str(p) for r, p in set_paths("native", args.build_dir).items()}
    missing = [p for p in native.values() if not Path(p).is_file()]
    if missing:
        raise SystemExit(f"the native FMUs are not in {args.build_dir}: {missing} (gacpp build with a C compiler)")
    with tempfile.TemporaryDirectory() as tmp:
        cluster, client = start_local_cluster(2)
        try:
            _set_figures(client, {"native": native, "pythonfmu": fmus}, args.set_runs, args.set_duration,
                         args.rounds, Path(tmp))
        finally:
            client.close()
            cluster.close()
    if args.sets_only:
        return
    res = {"w1": [], "w2": [], "p1": [], "p2": []}
    setup = {}
    ctx = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp, ctx.Pool(2) as pool:
        tmp = Path(tmp)
        clusters = {}
        try:
            for n in (1, 2):
                t0 = time.perf_counter()
                clusters[n] = start_local_cluster(n)
                start_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                run_sweep(_spec(fmus, 2 * n, args.duration, seed=99), tmp / f"warm{n}", client=clusters[n][1],
                          progress=False)
                setup[n] = (start_s, time.perf_counter() - t0)
            pool.map(_plain, [(fmus, 4, args.duration, 99, 0), (fmus, 4, args.duration, 99, 1)])  # warm-up
            for k in range(args.rounds):
                seed = 1 + k
                for n in (1, 2):
                    res[f"w{n}"].append(_sweep_round(clusters[n][1], fmus, args.runs, args.duration, seed,
                                                     tmp / f"w{n}-{k}"))
                wall, loops, m = pool.apply(_plain, ((fmus, args.runs, args.duration, seed, None),))
                res["p1"].append({"rps": m / wall, "run": wall / m, "sim": loops / m})
                two = pool.map(_plain, [(fmus, args.runs, args.duration, seed, 0),
                                        (fmus, args.runs, args.duration, seed, 1)])
                res["p2"].append({"rps": sum(x[2] for x in two) / max(x[0] for x in two)})
        finally:
            for cluster, client in clusters.values():
                client.close()
                cluster.close()

    def med(key, field="rps"):
        return statistics.median(d[field] for d in res[key])

    ratios = [b["rps"] / a["rps"] for a, b in zip(res["w1"], res["w2"])]
    plain_ratios = [b["rps"] / a["rps"] for a, b in zip(res["p1"], res["p2"])]
    per_run = statistics.median(d["wall"] / args.runs for d in res["w1"])
    sim = med("w1", "sim")
    run = med("w1", "run")
    print(f"runs: {args.runs} x {args.duration:g} s per sweep (walkon, Table 2 Monte Carlo, gacpp + hybrid); "
          f"medians of {args.rounds} interleaved rounds")
    for key, label in (("w1", "workers_1"), ("w2", "workers_2"), ("p1", "plain_1_process"),
                       ("p2", "plain_2_processes")):
        each = ", ".join(format(d["rps"], ".2f") for d in res[key])
        print(f"{label}_runs_per_s: {med(key):.3f}   (rounds: {each})")
    print(f"ratio_2_to_1: {statistics.median(ratios):.2f}   (rounds: {', '.join(f'{r:.2f}' for r in ratios)})")
    print(f"plain_ratio_2_to_1: {statistics.median(plain_ratios):.2f}   "
          f"(rounds: {', '.join(f'{r:.2f}' for r in plain_ratios)})")
    print(f"ratio_to_plain: {statistics.median(ratios) / statistics.median(plain_ratios):.2f}")
    print(f"sim_ms_per_run: {1e3 * sim:.1f}")
    print(f"sweep_ms_per_run_1_worker: {1e3 * per_run:.1f}")
    print(f"overhead_ms_per_run: {1e3 * (per_run - sim):.1f}")
    print(f"worker_overhead_ms_per_run: {1e3 * (run - sim):.1f}")
    print(f"dispatch_overhead_ms_per_run: {1e3 * (per_run - run):.1f}")
    print(f"direct_ms_per_run: {1e3 * med('p1', 'run'):.1f}")
    print(f"direct_overhead_ms_per_run: {1e3 * (med('p1', 'run') - med('p1', 'sim')):.1f}")
    for n in (1, 2):
        print(f"workers_{n}_cluster_start_s: {setup[n][0]:.2f}")
        print(f"workers_{n}_warmup_s: {setup[n][1]:.2f}")
        print(f"workers_{n}_instances_opened_in_sweeps: {sum(d['new_instances'] for d in res[f'w{n}'])}")


if __name__ == "__main__":
    main()
