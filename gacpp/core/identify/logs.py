"""Logs in and results out: reading a CSV log, identifying it, tables and plain data.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import re
from typing import Any

import numpy as np

from gacpp.core.identify.arx import PHASE_NAMES
from gacpp.core.identify.estimate import IdentificationResult, identify
from gacpp.core.identify.steps import validate_series

__all__ = ["load_log", "identify_log", "format_table", "delay_line", "result_to_dict"]

logger = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# logs


_UNIT = re.compile(r"^(.*?)\s*\[[^\]]*\]$")


def _column_name(cell: str) -> str:
    """A header cell without quotes and unit: ``time [s]`` (the project's result.csv) and
    ``"time"`` (``fmpy simulate``) are both ``time``."""
    name = cell.strip().strip('"').strip()
    m = _UNIT.match(name)
    return m.group(1) if m else name


def load_log(
    path: str | os.PathLike,
    *,
    min_samples: int = 10,
    ts_rtol: float = 1e-2,
    tau_column: str = "tau",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read a log CSV with columns ``time, theta, tau, stance`` (extra columns ignored).

    The project's ``result.csv`` (header ``time [s],theta [rad],...``, torque columns ``tau``,
    the command, and ``tau_applied``) and the CSV files ``fmpy simulate`` writes (quoted names,
    ``True``/``False`` for a Boolean) are read as they are: a header cell's unit in brackets and
    its quotes are ignored.

    Parameters
    ----------
    path : str or path-like
        CSV file with a header row; ``time`` [s], ``theta`` [rad], ``tau`` [N m] (held from the
        row's time to the next row's), ``stance`` (1/0 or true/false).
    min_samples : int, optional
        Fewest data rows accepted (default 10).
    ts_rtol : float, optional
        Tolerated relative deviation of a sampling step from the mean step (default 0.01).
    tau_column : str, optional
        Column read as the torque (default ``"tau"``; e.g. ``"tau_applied"`` when the log has the
        torque after an actuator model, which is what the knee feels).

    Returns
    -------
    time, theta, tau : numpy.ndarray
        Float arrays [s], [rad], [N m].
    stance : numpy.ndarray
        Bool array, True in stance.

    Raises
    ------
    ValueError
        Naming the file and the problem: empty file, missing column, unreadable or non-finite
        value (column and line), time not strictly increasing (line), too few samples,
        non-uniform sampling.
    """
    name = os.fspath(path)
    try:
        fh = open(name, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise ValueError(f"{name}: cannot open log: {exc.strerror or exc}") from None
    with fh:
        reader = csv.reader(fh)
        header = None
        for header in reader:
            if any(cell.strip() for cell in header):
                break
        else:
            header = None
        wanted = {"time": "time", "theta": "theta", "tau": str(tau_column), "stance": "stance"}
        if header is None:
            raise ValueError(
                f"{name}: file is empty (expected a header with columns "
                f"{', '.join(wanted.values())})"
            )
        names = [_column_name(h) for h in header]
        cols = {}
        for role, col in wanted.items():
            if col not in names:
                raise ValueError(f"{name}: missing column {col!r} (header has: {', '.join(names)})")
            cols[role] = names.index(col)
        width = len(names)
        data = {role: [] for role in wanted}
        lines: list[int] = []
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue
            line = reader.line_num
            if len(row) != width:
                raise ValueError(
                    f"{name}: line {line} has {len(row)} fields, the header has {width}"
                )
            for role, j in cols.items():
                col = wanted[role]
                cell = row[j].strip()
                if role == "stance" and cell.lower() in ("true", "false"):
                    value = 1.0 if cell.lower() == "true" else 0.0
                else:
                    try:
                        value = float(cell)
                    except ValueError:
                        raise ValueError(
                            f"{name}: column {col!r} has non-numeric value {cell!r} at line {line}"
                        ) from None
                data[role].append(value)
            lines.append(line)
    if not lines:
        raise ValueError(f"{name}: file is empty (a header but no data rows)")

    def where(i: int) -> str:
        return f"line {lines[i]}"

    t, th, tq, st, _ = validate_series(
        data["time"], data["theta"], data["tau"], data["stance"], where=where, source=name,
        min_samples=min_samples, ts_rtol=ts_rtol, names=wanted,
    )
    return t, th, tq, st


def identify_log(path: str | os.PathLike, **kw: Any) -> IdentificationResult:
    """:func:`load_log` then :func:`identify`; keyword arguments go to :func:`identify`.

    Parameters
    ----------
    path : str or path-like
        Log CSV (see :func:`load_log`).
    **kw
        Options of :func:`identify` (``m_stance``, ``method``, ``restart``, ``tau_delay``, ...),
        and ``tau_column`` of :func:`load_log`. A hardware log holds the command torque, which
        acts ``tau_delay`` samples later: ``identify_log(log, tau_column="tau", tau_delay=1)``
        for the walkon plant's result.csv, or ``tau_delay="auto"`` to take the delay the data
        fit best.

    Returns
    -------
    IdentificationResult
    """
    name = os.fspath(path)
    load_kw = {k: kw[k] for k in ("ts_rtol",) if k in kw}
    if kw.get("tau_column") is not None:
        load_kw["tau_column"] = kw.pop("tau_column")
    kw.pop("tau_column", None)
    t, th, tq, st = load_log(name, **load_kw)
    kw.setdefault("source", name)
    return identify(t, th, tq, st, **kw)


# --------------------------------------------------------------------------------------------
# output


def _fmt(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.5g}"


def _fmt_se(x: float) -> str:
    return "" if not math.isfinite(x) else f"+- {x:.2g}"


def _se(pe, qty: str, stat: str) -> float:
    """Standard error of a phase's statistic: the mean's, or that of the step at max / min."""
    if stat == "mean":
        return getattr(pe, f"se_{qty}_mean")
    step = pe.step_at(qty, stat)
    return math.nan if step is None else getattr(step, f"se_{qty}")


def delay_line(result: IdentificationResult) -> str:
    """One line on the torque delay: estimated (with how sure), or given (and what the data say)."""
    d = result.options.get("tau_delay", 0)
    ev = result.delay
    if ev is None:
        return f"torque delay {d} sample(s), given"
    if result.options.get("tau_delay_estimated"):
        return ev.summary()
    agree = "the data agree" if ev.delay == d else f"the data fit best at {ev.delay}"
    return f"torque delay {d} sample(s), given; {agree} (of {ev.candidates[0]}..{ev.candidates[-1]}, {ev.evidence()})"


def format_table(result: IdentificationResult) -> str:
    """Table-2-style text: J and B mean / max / min per phase with standard errors, with units.

    Parameters
    ----------
    result : IdentificationResult

    Returns
    -------
    str
        Multi-line table; the first line after the title says which torque delay was used and
        why (:func:`delay_line`); the standard error of a mean is the mean's (see
        :class:`~gacpp.core.identify.PhaseEstimate`), that of a max / min its step's; phases
        that are not identifiable show "n/a" and a note.
    """
    st, sw = result.stance, result.swing
    head = ("Identified physical parameters "
            f"({result.source}, Ts = {result.Ts * 1e3:.6g} ms, "
            f"{st.n_steps} of {len(st.steps)} stance / {sw.n_steps} of {len(sw.steps)} swing steps valid, "
            f"method {result.options.get('method')}"
            f", torque delay {result.options.get('tau_delay', 0)} sample(s))")
    rows = [("Model parameter", "", "Units", "Stance", "SE", "Swing", "SE")]
    for qty, label, unit in (("J", "Load inertia J", "kg m^2"), ("B", "Damping B", "N m s/rad")):
        for i, stat in enumerate(("mean", "max", "min")):
            rows.append((label if i == 0 else "", stat.capitalize(), unit,
                         _fmt(getattr(st, f"{qty}_{stat}")), _fmt_se(_se(st, qty, stat)),
                         _fmt(getattr(sw, f"{qty}_{stat}")), _fmt_se(_se(sw, qty, stat))))
    widths = [max(len(r[c]) for r in rows) for c in range(7)]
    out = [head, delay_line(result)]
    for k, r in enumerate(rows):
        cells = [r[0].ljust(widths[0]), r[1].ljust(widths[1]), r[2].ljust(widths[2]),
                 r[3].rjust(widths[3]), r[4].ljust(widths[4]), r[5].rjust(widths[5]), r[6].ljust(widths[6])]
        out.append("  ".join(cells).rstrip())
        if k == 0:
            out.append("-" * len("  ".join(cells)))
    for pe in (st, sw):
        if not pe.identifiable:
            out.append(f"note: {pe.phase} not identifiable: {pe.reason}")
    return "\n".join(out)


def _clean(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def result_to_dict(result: IdentificationResult, *, include_trace: bool = False) -> dict[str, Any]:
    """JSON-ready dictionary of a result (NaN becomes None).

    Parameters
    ----------
    result : IdentificationResult
    include_trace : bool, optional
        Add the per-row adaptation traces (long; default False).

    Returns
    -------
    dict
        ``{"source", "Ts", "n_samples", "options", "delay", "delay_line", "units", "stance": {...},
        "swing": {...}}``; per phase ``J`` and ``B`` hold ``mean``, ``max``, ``min`` and their
        standard errors ``se_mean``, ``se_max``, ``se_min``; ``delay`` is the data's evidence on
        the torque delay (:meth:`~gacpp.core.identify.DelayEstimate.to_dict`) or None.
    """
    out: dict[str, Any] = {
        "source": result.source,
        "Ts": result.Ts,
        "n_samples": result.n_samples,
        "options": dict(result.options),
        "delay": None if result.delay is None else result.delay.to_dict(),
        "delay_line": delay_line(result),
        "units": {
            "J": "kg m^2", "B": "N m s/rad", "time": "s", "b1": "rad/(N m)", "b0": "rad/(N m)",
            "residual_std": "rad/s", "tau_delay": "samples",
        },
    }
    for ph in PHASE_NAMES:
        pe = result.phase(ph)
        d: dict[str, Any] = {
            "identifiable": pe.identifiable,
            "reason": pe.reason,
            "n_steps": pe.n_steps,
            "n_segments": pe.n_segments,
            "n_steps_total": len(pe.steps),
            **{qty: {**{stat: _clean(getattr(pe, f"{qty}_{stat}")) for stat in ("mean", "max", "min")},
                     **{f"se_{stat}": _clean(_se(pe, qty, stat)) for stat in ("mean", "max", "min")}}
               for qty in ("J", "B")},
            "steps": [
                {
                    "index": s.index, "t_start": s.t_start, "t_end": s.t_end, "n_rows": s.n_rows,
                    "J": _clean(s.J), "B": _clean(s.B),
                    "se_J": _clean(s.se_J), "se_B": _clean(s.se_B),
                    "p": _clean(s.p), "b1": _clean(s.b1), "b0": _clean(s.b0),
                    "excitation": _clean(s.excitation), "residual_std": _clean(s.residual_std),
                    "valid": s.valid, "reason": s.reason,
                }
                for s in pe.steps
            ],
        }
        if include_trace:
            d["trace"] = {
                "time": pe.trace_time.tolist(),
                "J": [_clean(x) for x in pe.trace_J],
                "B": [_clean(x) for x in pe.trace_B],
            }
        out[ph] = d
    return out
