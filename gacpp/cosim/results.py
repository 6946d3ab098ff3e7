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

__all__ = ["Result", "write_results", "jsonable"]


@dataclass
class Result:
    """Recorded signals (one row per communication point), their units, the summary and the
    configuration that produced them (plain data)."""

    data: dict[str, np.ndarray]
    units: dict[str, str]
    summary: dict
    config: dict


def write_results(result: Result, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``result.csv`` and ``summary.json`` into ``out_dir``; returns ``{"csv", "summary"}``."""
    out = Path(out_dir)
    names = list(result.data)
    cols = np.column_stack([result.data[k] for k in names]) if names else np.empty((0, 0))

    def write_csv(fh):
        fh.write(",".join(f"{k} [{result.units.get(k, '1')}]" for k in names) + "\n")
        np.savetxt(fh, cols, delimiter=",", fmt="%.17g")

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
