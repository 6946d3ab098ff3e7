"""The worker side of a sweep: the FMU sets on the Dask workers, their plugin, one run, its metrics.

The FMU files are read once on the client (:func:`pack_fmus`) and sent as bytes inside a worker
plugin (:func:`make_plugin`), so a worker that joins later gets them too and no shared file
system is needed; each worker writes them into its local directory (:func:`install_fmus`).
Every worker thread keeps one opened :class:`~gacpp.cosim.master.CoSimulation` per FMU set and
calls ``run()`` with the run's parameters (:func:`run_one`).  A run whose FMU call fails drops
that instance; the worker's next run creates a new one.

The FMUs are extracted into the worker's own local directory, which Dask removes when the
worker closes. A worker that died leaves its extraction there: a nanny restarts the worker in
the same directory, and the new process removes it on its first install (:func:`install_fmus`);
a directory no nanny holds any more Dask purges when the next worker starts. So no extracted
FMU outlives its worker in ``$TMPDIR``, and they do not pile up as workers die.

This module imports :mod:`gacpp.cosim.master` and :mod:`gacpp.cosim.metrics` (numpy, scipy)
at its top: on a worker it is imported when the plugin is unpickled, in the worker's main
thread, so the compiled libraries are loaded there once.  It imports ``scipy.signal`` too, so
that the metrics' high-pass runs in scipy's compiled loop (the same numbers as the metrics' own
loop, checked at first use; ``gacpp.cosim.metrics._scipy_sosfilt``): with the native FMUs the
metrics would otherwise cost more than the walk.  ``distributed`` is imported on first use (it is
an optional extra).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
import threading
import time
from pathlib import Path

import scipy.signal  # noqa: F401  (the metrics' high-pass in scipy's loop, see above)

from gacpp.cosim.master import CoSimulation
from gacpp.cosim.metrics import bang_bang, summarize
from gacpp.cosim.roles import ROLES
from gacpp.files import atomic_write

__all__ = ["classify", "run_metrics", "run_one", "pack_fmus", "install_fmus", "make_plugin"]


class _WorkerSet:
    """One FMU set on one worker process: files in the worker's directory, one open
    CoSimulation per thread."""

    def __init__(self, paths, master, step_size, workdir, maps=None):
        self.paths = paths
        self.master = master
        self.step_size = step_size
        self.maps = maps or {}
        self.workdir = workdir  # the extracted FMUs, inside the worker's local directory
        self.lock = threading.Lock()
        self.cache: dict[int, tuple] = {}
        self.generation = 0

    def get(self):
        """``(cosim, generation, new)``: this thread's instance, opened when it has none."""
        tid = threading.get_ident()
        with self.lock:
            entry = self.cache.get(tid)
        if entry is not None:
            return entry[0], entry[1], False
        cosim = CoSimulation(self.paths, None, maps=self.maps, step_size=self.step_size, master=self.master,
                             workdir=self.workdir).open()
        with self.lock:
            self.generation += 1
            entry = self.cache[tid] = (cosim, self.generation)
        return entry[0], entry[1], True

    def drop(self):
        with self.lock:
            entry = self.cache.pop(threading.get_ident(), None)
        if entry is not None:
            try:
                entry[0].close()
            except Exception:  # an instance in an unknown state: its files go with the worker's folder
                pass

    def close_all(self):
        """Free the instances made by this thread; of the others only remove the extracted files:
        freeing a pythonfmu instance from another thread than the one that made it corrupts the
        heap (the process aborts at exit)."""
        me = threading.get_ident()
        with self.lock:
            entries, self.cache = list(self.cache.items()), {}
        for tid, (cosim, _gen) in entries:
            try:
                if tid == me:
                    cosim.close()
                else:
                    for rf in (getattr(cosim, "_open", None) or {}).values():
                        shutil.rmtree(rf.unzip, ignore_errors=True)
            except Exception:
                pass


_SETS: dict[str, _WorkerSet] = {}
_PLUGIN_CLASS = None


# =================================================================================================
# the FMU set: packed on the client, installed on every worker by a plugin
# =================================================================================================
def pack_fmus(spec) -> tuple[str, dict, dict]:
    """``(key, blobs, digests)`` of a bound spec's FMU set: ``blobs`` ``{role: (file name,
    sha256, bytes)}`` for the plugin, ``digests`` ``{role: {"file", "sha256"}}`` for sweep.json,
    ``key`` naming the set (the FMUs, the master, the step size and the maps)."""
    blobs, digests = {}, {}
    for role in ROLES:
        p = Path(spec.fmus[role])
        data = p.read_bytes()
        d = hashlib.sha256(data).hexdigest()
        blobs[role] = (p.name, d, data)
        digests[role] = {"file": str(p), "sha256": d}
    key_src = json.dumps({r: digests[r]["sha256"] for r in ROLES} | {"master": spec.master, "step": spec.step_size,
                                                                     "maps": getattr(spec, "maps", {})}, sort_keys=True)
    return hashlib.sha256(key_src.encode()).hexdigest()[:16], blobs, digests


def install_fmus(key: str, blobs: dict, master: str, step_size: float | None, directory: str,
                 maps: dict | None = None) -> None:
    """Write the FMU set ``key`` into ``directory`` (unless already there) and make it
    available to :func:`run_one` in this process."""
    folder = Path(directory) / "gacpp-sweep" / key
    paths = {}
    for role, (filename, digest, data) in blobs.items():
        target = folder / role / filename
        if not (target.is_file() and hashlib.sha256(target.read_bytes()).hexdigest() == digest):
            atomic_write(target, data)
        paths[role] = target
    # FMU messages reach the table through the error text; keep them off the worker's stderr
    for name in ("gacpp.fmu_src", "gacpp.cosim.master"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    if key not in _SETS:
        # first install of this set in this process: an extraction already there is a dead
        # predecessor's (a restarted worker keeps its directory); no live process uses it
        shutil.rmtree(folder / "extracted", ignore_errors=True)
        _SETS[key] = _WorkerSet(paths, master, step_size, folder / "extracted", maps)


def _plugin_class():
    """The worker plugin class, made on first use (importing distributed costs 0.6 s)."""
    global _PLUGIN_CLASS
    if _PLUGIN_CLASS is None:
        from distributed.diagnostics.plugin import WorkerPlugin

        class FmuSetPlugin(WorkerPlugin):
            """Carries an FMU set's bytes to every worker, also those that join later."""

            idempotent = True

            def __init__(self, key, blobs, master, step_size, maps=None):
                self.key, self.blobs, self.master, self.step_size = key, blobs, master, step_size
                self.maps = maps or {}
                self.name = f"gacpp-sweep-{key}"

            def __reduce__(self):
                return make_plugin, (self.key, self.blobs, self.master, self.step_size, self.maps)

            def setup(self, worker):
                install_fmus(self.key, self.blobs, self.master, self.step_size, worker.local_directory, self.maps)

            def teardown(self, worker):
                ws = _SETS.pop(self.key, None)
                if ws is not None:
                    ws.close_all()

        _PLUGIN_CLASS = FmuSetPlugin
    return _PLUGIN_CLASS


def make_plugin(key, blobs, master, step_size, maps=None):
    """The worker plugin that installs the FMU set ``key`` (see :func:`pack_fmus`)."""
    return _plugin_class()(key, blobs, master, step_size, maps)


# =================================================================================================
# one run
# =================================================================================================
def classify(metrics: dict, tau_max: float, failure: dict) -> str:
    """The failure reason of a finished run from its metrics ('' for a good run)."""
    if not all(math.isfinite(metrics.get(k, math.nan)) for k in ("rms_error_deg", "max_abs_tau_nm")):
        return "diverged: the angle or the torque became non-finite"
    if metrics["max_abs_error_deg"] >= failure["max_error_deg"]:
        return (f"diverged: |theta_ref - theta| reached {metrics['max_abs_error_deg']:.3g} deg "
                f"(limit {failure['max_error_deg']:g})")
    if metrics.get("_bang"):
        return "saturated: the torque went from +tau_max to -tau_max within one gait phase"
    if metrics["saturation_fraction"] > failure["max_saturation_fraction"]:
        return (f"saturated: torque at the limit in {100 * metrics['saturation_fraction']:.3g} % of the window "
                f"(limit {100 * failure['max_saturation_fraction']:g} %)")
    limit = failure["max_phase_chatter"] * tau_max
    if metrics["max_phase_chatter"] >= limit:
        return (f"chatter: high-frequency torque of a phase {metrics['max_phase_chatter']:.3g} N m RMS "
                f"(limit {limit:.3g})")
    return ""


def run_metrics(data, h: float, tau_max: float) -> dict:
    """:func:`~gacpp.cosim.metrics.summarize` of a run, and ``_bang`` (its bang-bang test,
    :func:`~gacpp.cosim.metrics.bang_bang`) for the failure reason."""
    m = summarize(data, h, tau_max)
    m["_bang"] = bang_bang(data, h, tau_max)
    return m


def _worker_address() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except Exception:
        return ""


def run_one(key: str, job: dict) -> dict:
    """Run one sweep run on this worker (never raises for a failing run)."""
    t0 = time.perf_counter()
    started = time.time()
    out = {"run_id": job["run_id"], "index": job["index"], "metrics": {}, "error": "", "sim_wall_s": math.nan,
           "pid": os.getpid(), "instance": 0, "new_instance": False, "started_unix": started}
    out["worker"] = _worker_address()
    ws = _SETS.get(key)
    if ws is None:
        out["error"] = "worker: this worker has not received the FMUs (plugin not set up)"
        out["run_wall_s"] = time.perf_counter() - t0
        return out
    data = None
    h = ws.step_size or 1e-3
    try:
        cosim, gen, new = ws.get()
        out["instance"], out["new_instance"] = gen, new
        h = cosim.h
        data, _units, info = cosim.run(job["duration"], parameters=job["params"])
        out["sim_wall_s"] = info["wall_s"]
        if info.get("error"):
            out["error"] = f"fmu: {info['error']}"
            ws.drop()
    except Exception as exc:  # FmuError, ContractError, ValueError of a refused parameter ...
        out["error"] = f"fmu: {exc}" if str(exc) else f"fmu: {type(exc).__name__}"
        ws.drop()
    if data is not None and len(data.get("time", ())):
        try:
            m = run_metrics(data, h, job["tau_max"])
            out["metrics"] = {k: m[k] for k in job["metrics"]}
            if not out["error"]:
                out["error"] = classify(m, job["tau_max"], job["failure"])
        except Exception as exc:
            out["error"] = out["error"] or f"metrics: {exc}"
    out["run_wall_s"] = time.perf_counter() - t0
    return out
