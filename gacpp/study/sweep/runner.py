"""The client side of a sweep: :func:`run_sweep`, the local cluster, the progress bar and the
scheduling loop.

``distributed`` (the optional ``[sweep]`` extra) is imported when a sweep runs, not with this
module.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import itertools
import json
import logging
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from gacpp.cosim.roles import ROLES
from gacpp.study.sweep.results import (
    LOCK,
    META,
    RESULTS,
    TIMING,
    TIMING_COLUMNS,
    Tables,
    read_rows,
    result_cells,
    timing_cells,
    write_meta,
    write_rows,
)
from gacpp.study.sweep.spec import Run, SweepSpec
from gacpp.study.sweep.worker import make_plugin, pack_fmus, run_one

__all__ = ["SweepResult", "run_sweep", "start_local_cluster", "dask_logging", "DASK_LOGGERS"]


@dataclass
class SweepResult:
    out: Path
    total: int          # runs in the plan
    done: int           # rows in the table now
    new: int            # rows written by this call
    failed: int         # rows with an error (whole table)
    wall_s: float       # of this call, from the first submission
    workers: int
    complete: bool
    runs_per_s: float = 0.0


class _ProgressBar:
    """``done/total`` of the sweep, and an ETA of the runs this call plans (``goal``: --limit)."""

    def __init__(self, total: int, done: int, enabled: bool | None, goal: int | None = None):
        self.total, self.done0 = total, done
        self.goal = total if goal is None else goal
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self.last = 0.0

    def __call__(self, done: int, failed: int, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self.last < 0.2:
            return
        self.last = now
        frac = done / self.total if self.total else 1.0
        rate = (done - self.done0) / (now - self.t0) if now > self.t0 else 0.0
        eta = max(self.goal - done, 0) / rate if rate > 0 else math.inf
        eta_s = f"{int(eta // 60)}m{int(eta % 60):02d}s" if math.isfinite(eta) else "--"
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\rsweep [{bar:<30}] {done}/{self.total}  {failed} failed  {rate:.2f} runs/s  ETA {eta_s} ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


# =================================================================================================
# the cluster
# =================================================================================================
def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def start_local_cluster(workers: int | None = None, *, verbose: bool = False, dashboard: bool = False):
    """A LocalCluster of ``workers`` single-threaded worker processes (default: one per core) and
    its client: ``(cluster, client)``.

    Everything listens on 127.0.0.1 only: the scheduler and workers run code they are sent, so
    no other machine may reach them. ``dashboard``: Dask's dashboard (bokeh, in the [sweep]
    extra) on a free loopback port, its address in ``client.dashboard_link``. Dask's logs show
    with ``verbose`` only.
    """
    import dask
    from distributed import Client, LocalCluster

    n = workers or _default_workers()
    # Quieter housekeeping, since every worker's core runs simulations: no statistical profiler
    # (no dashboard to show it; it samples the task thread's stack every 10 ms), and the event-loop
    # tick, system and memory monitors and work stealing less often.  Idle, the scheduler and two
    # workers then take 2 % of a core instead of 10 %.
    quiet = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
             "distributed.admin.system-monitor.interval": "2s", "distributed.worker.memory.monitor-interval": "1s",
             "distributed.scheduler.work-stealing-interval": "500ms",
             "logging.distributed": "info" if verbose else "error"}
    with dask.config.set(quiet):
        # the scheduler's HTTP server (health routes, and the dashboard when asked) on a free
        # loopback port: no clash with another cluster on 8787
        address = "127.0.0.1:0"
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=address if dashboard else None,
                               # a run that kills its worker is not run again on the next
                               # worker by Dask: the sweep retries it alone (retry_alone)
                               scheduler_kwargs={"dashboard": dashboard, "dashboard_address": address,
                                                 "allowed_failures": 0},
                               silence_logs=logging.INFO if verbose else logging.ERROR)
    return cluster, Client(cluster)


def _close_quietly(thing) -> None:
    if thing is not None:
        try:
            thing.close()
        except Exception:
            pass


#: the loggers of Dask in this process: INFO with ``verbose``, else ERROR (restored afterwards)
DASK_LOGGERS = ("distributed", "dask")


@contextlib.contextmanager
def dask_logging(verbose: bool):
    """Dask's loggers in this process at INFO (``verbose``) or ERROR for the block.  The
    scheduler and nannies of a LocalCluster run in this process and log through its handlers
    (the command line's included); the workers' own handlers follow ``silence_logs`` of
    :func:`start_local_cluster`."""
    import distributed  # noqa: F401  (its import sets its loggers' levels: set them after it)

    level = logging.INFO if verbose else logging.ERROR
    loggers = [logging.getLogger(name) for name in DASK_LOGGERS]
    saved = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(level)
    try:
        yield
    finally:
        for lg, old in zip(loggers, saved):
            lg.setLevel(old)


@contextlib.contextmanager
def _connected(client, scheduler: str | None, workers: int | None, verbose: bool = False, dashboard: bool = False):
    """``client``; else a client of the scheduler at ``scheduler``; else of a LocalCluster of
    ``workers`` processes.  What is made here is closed when the block ends."""
    if client is not None:
        yield client
        return
    with dask_logging(verbose):
        with _own_client(scheduler, workers, verbose, dashboard) as made:
            yield made


@contextlib.contextmanager
def _own_client(scheduler: str | None, workers: int | None, verbose: bool, dashboard: bool):
    own_cluster = None
    if scheduler:
        from distributed import Client

        try:
            client = Client(scheduler, timeout="30s")  # TLS and its credentials: Dask's security config
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
    else:
        own_cluster, client = start_local_cluster(workers, verbose=verbose, dashboard=dashboard)
        if dashboard:
            print(f"sweep: Dask dashboard at {client.dashboard_link}", file=sys.stderr, flush=True)
    try:
        yield client
    finally:
        _close_quietly(client)
        _close_quietly(own_cluster)


# =================================================================================================
# the scheduling loop
# =================================================================================================
class _Loop:
    """The runs ``todo`` on ``client``: at most ``window`` submitted at a time, a row written to
    the tables (and passed to ``on_row``) as each finishes, ``result`` kept up to date."""

    def __init__(self, client, spec: SweepSpec, set_key: str, columns: list[str], result: SweepResult,
                 on_row: Callable[[dict], None] | None):
        self.client, self.spec, self.set_key, self.columns = client, spec, set_key, columns
        self.result, self.on_row = result, on_row
        self.nonce = uuid.uuid4().hex[:8]
        self.pending: dict = {}
        self.deaths: dict[str, str] = {}  # run id -> how its worker died
        self.tries = itertools.count()
        self.common = {"duration": spec.duration, "metrics": list(spec.metrics), "failure": dict(spec.failure)}

    def submit(self, run: Run):
        job = {"run_id": run.run_id, "index": run.index, "params": run.params, "tau_max": run.tau_max, **self.common}
        key = f"gacpp-sweep-{self.nonce}-{next(self.tries)}-{run.run_id}"
        fut = self.client.submit(run_one, self.set_key, job, key=key, pure=False)
        self.pending[fut.key] = (fut, run)
        return fut

    def outcome(self, fut, run: Run) -> dict | None:
        """The worker's row of a finished future; None when the worker died while it ran (the run
        is a suspect: :meth:`retry_alone`); RuntimeError when the cluster cancelled the run."""
        try:
            return fut.result()
        except Exception as exc:  # the worker died (KilledWorker), or the cluster went away
            if type(exc).__name__ in ("CancelledError", "FutureCancelledError"):
                raise RuntimeError(f"the cluster cancelled run {run.run_id} ({exc}); "
                                   f"{self.result.done} of {self.result.total} runs are in "
                                   f"{self.result.out / RESULTS}; continue with --resume") from None
            self.deaths[run.run_id] = f"{type(exc).__name__}: {exc}"
            return None

    def retry_alone(self, run: Run) -> dict:
        """A run whose worker died, run again with nothing else on the cluster: its row, or,
        when it kills its worker again, a row with the ``worker:`` error (it is the cause; the
        runs that only shared its worker get their real rows)."""
        fut = self.submit(run)
        try:
            row = fut.result()
        except Exception as exc:
            if type(exc).__name__ in ("CancelledError", "FutureCancelledError"):
                raise
            row = {"run_id": run.run_id, "index": run.index, "metrics": {},
                   "error": f"worker: the run killed its worker ({type(exc).__name__}: {exc})", "worker": "",
                   "pid": "", "instance": "", "new_instance": "", "started_unix": "", "run_wall_s": "",
                   "sim_wall_s": ""}
        finally:
            self.pending.pop(fut.key, None)
        return row

    def run(self, todo: list[Run], tables: Tables, bar: _ProgressBar) -> None:
        from distributed import as_completed

        result = self.result
        window = max(32, 4 * max(result.workers, 1))
        queue = iter(todo)
        t0 = time.perf_counter()
        ac = as_completed([self.submit(r) for r in itertools.islice(queue, window)])
        bar(result.done, result.failed, force=True)
        suspects = []
        for fut in ac:
            _fut, run = self.pending.pop(fut.key)
            row = self.outcome(fut, run)
            if row is None:
                suspects.append(run)
            else:
                self.record(run, row, tables)
            result.wall_s = time.perf_counter() - t0
            bar(result.done, result.failed)
            nxt = next(queue, None)
            if nxt is not None:
                ac.add(self.submit(nxt))
        for run in suspects:  # one at a time: only the run that kills its worker is a failure
            self.record(run, self.retry_alone(run), tables)
            bar(result.done, result.failed)
        result.wall_s = time.perf_counter() - t0
        result.runs_per_s = result.new / result.wall_s if result.wall_s > 0 else math.inf
        bar(result.done, result.failed, force=True)

    def record(self, run: Run, row: dict, tables: Tables) -> None:
        """Write a finished run's row (on disk when this returns) and count it."""
        result = self.result
        cells = result_cells(self.spec, run, row)
        tables.append(cells, timing_cells(run, row))
        result.done += 1
        result.new += 1
        result.failed += bool(row["error"])
        if self.on_row is not None:
            self.on_row(dict(zip(self.columns, cells)))

    def cancel(self) -> None:
        """Cancel the runs still submitted (after an interruption)."""
        for fut, _run in list(self.pending.values()):
            try:
                fut.cancel()
            except Exception:
                pass


def _execute(spec: SweepSpec, todo: list[Run], result: SweepResult, *, columns: list[str], fmu_set: tuple,
             client, scheduler: str | None, workers: int | None, progress: bool | None,
             on_row: Callable[[dict], None] | None, verbose: bool = False, dashboard: bool = False) -> SweepResult:
    """Run ``todo`` on the cluster (see :func:`run_sweep`), appending to the tables in ``result.out``."""
    set_key, blobs = fmu_set
    with _connected(client, scheduler, workers, verbose, dashboard) as client:
        loop = _Loop(client, spec, set_key, columns, result, on_row)
        bar = _ProgressBar(result.total, result.done, progress, goal=result.done + len(todo))
        try:
            client.register_plugin(make_plugin(set_key, blobs, spec.master, spec.step_size, spec.maps))
            result.workers = sum(client.nthreads().values())
            with Tables(result.out, columns) as tables:
                loop.run(todo, tables, bar)
        finally:
            bar.close()
            loop.cancel()
    return result


# =================================================================================================
# run_sweep
# =================================================================================================
def _new_meta(spec: SweepSpec, digest: str, normalized: dict, digests: dict, runs: int, columns: list[str]) -> dict:
    return {"format": 1, "name": spec.name, "description": spec.description, "source": spec.source,
            "digest": digest, "spec": normalized, "fmus": digests, "runs": runs, "columns": columns,
            "inputs": spec.input_columns(), "varied": [v.key for v in spec.varied],
            "metrics": list(spec.metrics), "report": spec.report, "sessions": []}


def _check_resumable(out: Path, meta: dict, digest: str, normalized: dict, digests: dict) -> None:
    """ValueError unless the sweep in ``out`` (its ``meta``) has this spec and these FMUs."""
    if meta.get("digest") != digest:
        old = meta.get("spec", {})
        diff = sorted(k for k in set(old) | set(normalized) if old.get(k) != normalized.get(k))
        raise ValueError(f"{out} holds a sweep of another spec (differs in: {', '.join(diff) or 'format'}); "
                         "use another --out, or --overwrite")
    changed = [r for r in ROLES if meta.get("fmus", {}).get(r, {}).get("sha256") != digests[r]["sha256"]]
    if changed:
        raise ValueError(f"{out} was started with other FMUs (role {', '.join(changed)}); "
                         "use another --out, or --overwrite")


def _prepare_folder(spec: SweepSpec, out: Path, plan: list[Run], columns: list[str], digests: dict, *,
                    resume: bool, overwrite: bool) -> None:
    """Check the sweep already in ``out`` (``resume``), or start a new one there."""
    normalized = spec.normalized()
    digest = hashlib.sha256(json.dumps(normalized, sort_keys=True).encode()).hexdigest()
    meta_path = out / META
    out.mkdir(parents=True, exist_ok=True)
    strays = [p.name for p in (out / RESULTS, out / TIMING) if p.exists()]
    if not meta_path.is_file() and strays and not overwrite:
        raise ValueError(f"{out} holds {', '.join(strays)} but no {META}: not a sweep folder this command wrote; "
                         "choose another --out, or pass --overwrite to replace those files")
    if meta_path.is_file() and not overwrite:
        if not resume:
            raise ValueError(f"{out} already holds a sweep ({META}); pass --resume to continue it, "
                             "--overwrite to start it again, or choose another --out")
        _check_resumable(out, json.loads(meta_path.read_text()), digest, normalized, digests)
        return
    for p in (out / RESULTS, out / TIMING, meta_path):
        if p.exists():
            p.unlink()
    write_meta(meta_path, _new_meta(spec, digest, normalized, digests, len(plan), columns))


def _finished_rows(out: Path, plan: list[Run], columns: list[str]) -> list[list[str]]:
    """The rows already in the table that belong to the plan, each run once (the table is
    rewritten when others are dropped)."""
    res_path = out / RESULTS
    ids = {r.run_id for r in plan}
    rows = read_rows(res_path, columns)
    done_ids = set()
    kept = []
    for r in rows:
        if r[0] in ids and r[0] not in done_ids:
            done_ids.add(r[0])
            kept.append(r)
    if len(kept) != len(rows):
        write_rows(res_path, columns, kept)
    read_rows(out / TIMING, list(TIMING_COLUMNS))  # drop a torn last line
    return kept


def _finish(out: Path, columns: list[str], result: SweepResult) -> None:
    """Sort a complete table by index; record this call in sweep.json."""
    res_path, meta_path = out / RESULTS, out / META
    if result.done == result.total:
        write_rows(res_path, columns, sorted(read_rows(res_path, columns), key=lambda r: int(r[1])))
        result.complete = True
    meta = json.loads(meta_path.read_text())
    meta.setdefault("sessions", []).append({"finished_unix": time.time(), "new_runs": result.new,
                                            "wall_s": result.wall_s, "workers": result.workers,
                                            "complete": result.complete})
    write_meta(meta_path, meta)


@contextlib.contextmanager
def _lock(out: Path):
    """Hold the folder's lock for the sweep (ValueError when another sweep holds it)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK, "a") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(f"{out} is in use by another sweep (its lock {LOCK} is held); wait for it to end, "
                             "or choose another --out") from None
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def run_sweep(spec: SweepSpec, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              client=None, resume: bool = False, overwrite: bool = False, limit: int | None = None,
              progress: bool | None = None, on_row: Callable[[dict], None] | None = None,
              verbose: bool = False, dashboard: bool = False) -> SweepResult:
    """Run the sweep of a bound spec into the folder ``out``.

    The cluster: ``client`` (a ``distributed.Client``), else the scheduler at ``scheduler``, else a
    LocalCluster of ``workers`` processes (default one per core) made for this call and closed
    after it.  ``resume`` continues the sweep in ``out``; ``overwrite`` starts it again;
    ``limit`` runs at most that many new runs (continue with ``resume``).  ``progress``: a bar on
    stderr (default: when stderr is a terminal).  ``on_row`` is called with each finished row.
    Ctrl-C stops the sweep (KeyboardInterrupt) leaving every finished row in the table. One
    sweep at a time per folder (a lock in it). A run during which its worker died is run again
    alone at the end: it is recorded as failed (``worker: the run killed its worker``) only if
    it kills a worker again; the runs that shared the dead worker get their real rows.
    ``verbose``: Dask's logs; ``dashboard``: Dask's dashboard on a loopback port (LocalCluster).
    """
    if not spec.bound:
        raise ValueError("the spec is not bound to FMUs; use load_spec()")
    if workers is not None and (workers < 1 or scheduler or client):
        raise ValueError("workers must be >= 1 and cannot be combined with a scheduler address or client")
    out = Path(out)
    plan = spec.plan()
    columns = spec.columns()
    set_key, blobs, digests = pack_fmus(spec)
    with _lock(out):
        _prepare_folder(spec, out, plan, columns, digests, resume=resume, overwrite=overwrite)
        kept = _finished_rows(out, plan, columns)
        done_ids = {r[0] for r in kept}
        failed = sum(1 for r in kept if r[-1])
        todo = [r for r in plan if r.run_id not in done_ids]
        if limit is not None:
            todo = todo[:max(0, limit)]
        result = SweepResult(out, len(plan), len(done_ids), 0, failed, 0.0, 0, False)
        if todo:
            result = _execute(spec, todo, result, columns=columns, fmu_set=(set_key, blobs), client=client,
                              scheduler=scheduler, workers=workers, progress=progress, on_row=on_row,
                              verbose=verbose, dashboard=dashboard)
        _finish(out, columns, result)
    return result
