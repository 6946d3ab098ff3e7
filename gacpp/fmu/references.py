"""FMI cross-check reference results: ``<Model>_ref.csv``, ``<Model>_ref.opt``, ``<Model>_in.csv``.

:func:`write_reference_files` writes the files of one model in the format of the FMI
cross-check (time first, comma-separated, quoted header, names as in the XML).
:func:`reference_signals` computes the project FMUs' references from the in-process libraries
(not from the FMUs), for their default parameters: the inputs are those of a 2-second in-process
walking loop (GACPP on the ``walkon`` plant), and the outputs follow the timing of a
co-simulation run by ``fmpy simulate``: the row at ``t`` holds the outputs after the step that
ended at ``t`` (the start values at 0).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import numpy as np

from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.files import atomic_write

__all__ = ["REF_DURATION", "reference_signals", "write_reference_files"]

PathLike = Union[str, os.PathLike]

REF_DURATION = 2.0


def _columns(data: Any, what: str) -> dict[str, list]:
    names = getattr(getattr(data, "dtype", None), "names", None)
    if names:
        cols = {n: list(data[n]) for n in names}
    elif isinstance(data, Mapping):
        cols = {str(k): list(v) for k, v in data.items()}
    else:
        raise TypeError(f"{what}: expected a numpy structured array or a mapping of columns, "
                        f"got {type(data).__name__}")
    if "time" not in cols:
        raise ValueError(f"{what}: a 'time' column is required (got {list(cols)})")
    lengths = {k: len(v) for k, v in cols.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"{what}: columns differ in length: {lengths}")
    if lengths["time"] < 2:
        raise ValueError(f"{what}: at least two rows are required")
    time = [float(t) for t in cols["time"]]
    if not all(math.isfinite(t) for t in time) or any(b < a for a, b in zip(time, time[1:])):
        raise ValueError(f"{what}: time must be finite and non-decreasing")
    ordered = {"time": cols.pop("time")}
    ordered.update(cols)
    return ordered


def _literal(value: Any, name: str) -> str:
    kind = getattr(getattr(value, "dtype", None), "kind", None)  # numpy scalars
    if isinstance(value, bool) or kind == "b":
        return "1" if value else "0"
    if isinstance(value, int) or kind in ("i", "u"):
        return str(int(value))
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"column {name!r}: value {value!r} is not numeric") from None
    if not math.isfinite(v):
        raise ValueError(f"column {name!r}: value {v!r} is not finite")
    return repr(v)


def _csv_text(cols: Mapping[str, list]) -> str:
    header = ",".join('"' + n.replace('"', '""') + '"' for n in cols)
    rows = zip(*cols.values())
    names = list(cols)
    lines = [header] + [",".join(_literal(v, n) for v, n in zip(row, names)) for row in rows]
    return "\n".join(lines) + "\n"


def write_reference_files(
    dest_dir: PathLike,
    model_name: str,
    result: Any,
    *,
    step_size: float,
    rel_tol: float = 1e-6,
    start_time: Optional[float] = None,
    stop_time: Optional[float] = None,
    inputs: Any = None,
) -> dict[str, Path]:
    """Write the FMI cross-check files of one model.

    Parameters
    ----------
    dest_dir
        Directory to write to (created if missing).
    model_name
        ``<Model>`` in the file names (the FMU's model name).
    result
        Reference result: a numpy structured array (e.g. fmpy's simulate_fmu result) or a
        mapping ``{name: column}``; must contain ``time``, which is written first.
    step_size, rel_tol
        StepSize and RelTol of ``<Model>_ref.opt`` (step size in s).
    start_time, stop_time
        Default: first and last time of ``result``.
    inputs
        Optional input signals (same forms as ``result``) for ``<Model>_in.csv``.

    Returns
    -------
    ``{"ref": path, "opt": path[, "in": path]}``
    """
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    if not model_name or any(c in model_name for c in "/\\"):
        raise ValueError(f"model_name {model_name!r} must be a plain file-name stem")
    cols = _columns(result, "result")
    t0 = float(cols["time"][0]) if start_time is None else float(start_time)
    t1 = float(cols["time"][-1]) if stop_time is None else float(stop_time)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise ValueError(f"StartTime = {t0!r} and StopTime = {t1!r}: need StopTime > StartTime")
    if not (math.isfinite(step_size) and 0 < step_size <= t1 - t0):
        raise ValueError(f"step_size = {step_size!r} must be in (0, StopTime - StartTime]")
    if not (math.isfinite(rel_tol) and rel_tol > 0):
        raise ValueError(f"rel_tol = {rel_tol!r} must be > 0")
    out = {"ref": dest / f"{model_name}_ref.csv", "opt": dest / f"{model_name}_ref.opt"}
    texts = {
        "ref": _csv_text(cols),
        "opt": (f"StartTime, {t0!r}\nStopTime, {t1!r}\nStepSize, {float(step_size)!r}\n"
                f"RelTol, {float(rel_tol)!r}\n"),
    }
    if inputs is not None:
        out["in"] = dest / f"{model_name}_in.csv"
        texts["in"] = _csv_text(_columns(inputs, "inputs"))
    for key, path in out.items():
        atomic_write(path, texts[key])
    return out


def reference_signals(duration: float = REF_DURATION) -> dict[str, dict]:
    """Inputs and expected outputs of each FMU for its default parameters (see module docstring)."""
    setup = make_setup("gacpp", "walkon", duration)
    res = simulate_inprocess(setup)
    d = res.data
    n = len(d["time"])
    time = np.arange(n + 1) * setup.Ts

    def shifted(names, start):
        # the row at t_{k+1} holds the outputs computed in the step from t_k; row 0: start values
        return {name: np.concatenate([[start[name]], d[name]]) for name in names}

    pattern_out = {"time": time[:-1], "theta_ref": d["theta_ref"], "stance": d["stance"].astype(int),
                   "theta_ref_preview": d["theta_ref_preview"]}
    ctrl_inputs = {"time": time[:-1], "theta_ref": d["theta_ref"], "theta_ref_preview": d["theta_ref_preview"],
                   "theta": d["theta"], "stance": d["stance"].astype(int)}
    ctrl_outputs = ("tau", "d_hat", "r", "theta_hat", "u_c", "dither")
    ctrl_shifted = shifted(ctrl_outputs, dict.fromkeys(ctrl_outputs, 0.0))
    ctrl_out = {"time": time[:-1], **{k: v[:-1] for k, v in ctrl_shifted.items()}}
    plant_inputs = {"time": time[:-1], "tau": d["tau"], "stance": d["stance"].astype(int)}
    # plant outputs at t_k are the recorded plant signals at t_k (they are the state after step k-1)
    plant_out = {"time": time[:-1],
                 **{k: d[k] for k in ("theta", "omega", "theta_true", "tau_applied", "d_human", "J", "B")}}
    return {
        "GaitPattern": {"out": pattern_out, "in": None},
        "GacppController": {"out": ctrl_out, "in": ctrl_inputs},
        "ExoKneePlant": {"out": plant_out, "in": plant_inputs},
        "_meta": {"Ts": setup.Ts, "duration": duration},
    }
