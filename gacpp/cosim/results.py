"""What a run leaves: its signals, units, summary and configuration, and the files they go to.

:class:`Result` is what both engines return. :func:`write_results` writes ``result.csv`` (one
row per communication point, header ``name [unit]``) and ``summary.json`` (the summary with the
configuration under ``setup``), each atomically and with the umask's mode; it does not plot (the
command line draws ``plot.png`` with :func:`gacpp.study.plotting.plot_run`).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gacpp.files import atomic_write

__all__ = ["Result", "write_results", "jsonable", "steps_of", "MAX_RECORD_BYTES"]

MAX_RECORD_BYTES = 2 << 30
"""The largest record of a run held in memory [bytes] (2 GiB: at 1 kHz and 20 columns, 3.7 h)."""


def steps_of(duration: float, step: float, columns: int) -> int:
    """The number of communication steps of a run of ``duration`` seconds; ValueError when it
    is not a finite duration of at least one step, or when its record would not fit in
    :data:`MAX_RECORD_BYTES` (refused before the run, not after hours of it)."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a finite number of seconds > 0, got {duration!r}")
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise ValueError(f"step must be a finite number of seconds > 0, got {step!r}")
    steps = duration / step  # a float: 1e308 / 1e-3 is infinite, and round() of it would raise
    longest = MAX_RECORD_BYTES // (max(columns, 1) * 8) * step
    if not steps * max(columns, 1) * 8 <= MAX_RECORD_BYTES:
        raise ValueError(f"duration {duration!r} s is {steps:.4g} steps of {step:g} s, whose record of {columns} "
                         f"columns would need {steps * max(columns, 1) * 8 / 2**30:.3g} GiB; the longest run "
                         f"recorded in memory is {longest:.6g} s")
    n = round(steps)
    if n < 1:
        raise ValueError(f"duration {duration!r} s is shorter than one step of {step:g} s")
    return int(n)


@dataclass
class Result:
    """Recorded signals (one row per communication point), their units, the summary and the
    configuration that produced them (plain data)."""

    data: dict[str, np.ndarray]
    units: dict[str, str]
    summary: dict
    config: dict


_CSV_BLOCK = 4096  # rows formatted at once (a few MB of text)


def write_results(result: Result, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``result.csv`` and ``summary.json`` into ``out_dir``; returns ``{"csv", "summary"}``."""
    out = Path(out_dir)
    names = list(result.data)
    cols = np.column_stack([result.data[k] for k in names]) if names else np.empty((0, 0))

    def write_csv(fh):
        fh.write(",".join(f"{k} [{result.units.get(k, '1')}]" for k in names) + "\n")
        # the bytes of np.savetxt(fmt="%.17g"), at about twice its speed: one %-format per block
        # of rows instead of one per row (a fifth of `gacpp simulate`'s fixed cost was here)
        if cols.size:
            row = ",".join(["%.17g"] * cols.shape[1]) + "\n"
            for start in range(0, len(cols), _CSV_BLOCK):
                block = cols[start:start + _CSV_BLOCK]
                fh.write((row * len(block)) % tuple(block.ravel().tolist()))

    paths = {"csv": out / "result.csv", "summary": out / "summary.json"}
    atomic_write(paths["csv"], write_csv)
    summary = {**result.summary, "setup": result.config}
    atomic_write(paths["summary"], json.dumps(jsonable(summary), indent=2))
    return paths


def jsonable(obj):
    """``obj`` with numpy scalars as Python numbers and non-finite floats as None / "inf"."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    return obj
