"""Figures of a walking run (reference and angle, tracking error, torque, estimated disturbance,
and with the adaptation on the nominal models in use against the plant's true J and B)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Mapping

import numpy as np

from gacpp.core.paper import TAU_MAX
from gacpp.errors import GacppError
from gacpp.files import replacing

__all__ = ["plot_run", "save_figure", "PlotProcess", "PLOT_COLUMNS", "NOMINAL_COLUMNS", "adapting", "plot_columns"]

#: the columns plot_run draws
PLOT_COLUMNS = ("time", "theta_ref", "theta", "tau", "d_hat", "stance", "J", "B", "J_stance_hat", "B_stance_hat",
                "J_swing_hat", "B_swing_hat")

#: the nominal models in use (a controller's outputs, the in-process engine's columns)
NOMINAL_COLUMNS = ("J_stance_hat", "B_stance_hat", "J_swing_hat", "B_swing_hat")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Save a figure atomically (:func:`gacpp.files.replacing`, the umask's mode) and close it.
    A PNG is compressed at zlib level 1: a fifth of the drawing's time at level 6, for a file
    a third larger."""
    if not isinstance(path, (str, os.PathLike)):  # a binary stream: a PNG into it
        fig.savefig(path, dpi=dpi, format="png", pil_kwargs={"compress_level": 1})
        return path
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    extra = {"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}
    try:
        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt, **extra)
    finally:
        if "matplotlib.pyplot" in sys.modules:  # a figure of pyplot's; a plain Figure needs no closing
            sys.modules["matplotlib.pyplot"].close(fig)
    return path


def _envelope(t: np.ndarray, y: np.ndarray, columns: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` thinned to the minimum and maximum of each of ``columns`` slices: the drawn
    line looks the same at the figure's width (every spike kept), at a fraction of the points."""
    n = len(y)
    per = n // columns
    if per < 3:
        return t, y
    m = per * columns
    blocks = y[:m].reshape(columns, per)
    lo, hi = blocks.argmin(axis=1), blocks.argmax(axis=1)
    first = np.minimum(lo, hi) + np.arange(columns) * per
    second = np.maximum(lo, hi) + np.arange(columns) * per
    idx = np.concatenate([np.column_stack([first, second]).ravel(), np.arange(m, n)])
    return t[idx], y[idx]


def _phase_spans(t: np.ndarray, stance: np.ndarray) -> list[tuple[float, float]]:
    """The stance intervals ``(start, end)`` of a run."""
    edges = np.flatnonzero(np.diff(stance.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [len(t)]])
    return [(float(t[a]), float(t[min(b, len(t) - 1)])) for a, b in zip(bounds[:-1], bounds[1:]) if stance[a]]


def adapting(data: Mapping[str, np.ndarray]) -> bool:
    """The run has the nominal models in use (``J_stance_hat`` ...) and they changed during it."""
    cols = [np.asarray(data[k], dtype=float) for k in NOMINAL_COLUMNS if k in data]
    return len(cols) == len(NOMINAL_COLUMNS) and any(len(c) and np.any(c != c[0]) for c in cols)


def plot_columns(data: Mapping[str, np.ndarray]) -> list[str]:
    """The columns of ``data`` that :func:`plot_run` draws: those of :data:`PLOT_COLUMNS` it has,
    the models in use and the plant's J and B only when the models changed."""
    keep = set(PLOT_COLUMNS) if adapting(data) else set(PLOT_COLUMNS) - {"J", "B", *NOMINAL_COLUMNS}
    return [k for k in PLOT_COLUMNS if k in data and k in keep]


def _segments(t: np.ndarray, stance: np.ndarray, phase_is_stance: bool) -> list[tuple[int, int]]:
    """``(first row, last row)`` of each segment of one phase."""
    mask = stance if phase_is_stance else ~stance
    edges = np.flatnonzero(np.diff(mask.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [len(t)]])
    return [(int(a), int(b) - 1) for a, b in zip(bounds[:-1], bounds[1:]) if b > a and mask[a]]


def _staircase(ax, t: np.ndarray, y: np.ndarray, **kw) -> None:
    """A piecewise-constant column drawn from its change points only (a step line)."""
    idx = np.concatenate([[0], np.flatnonzero(np.diff(y)) + 1, [len(y) - 1]])
    ax.step(t[idx], y[idx], where="post", **kw)


def _model_panels(axes, t: np.ndarray, data: Mapping[str, np.ndarray], stance: np.ndarray) -> None:
    """J and B: the nominal model of each phase in use (lines) and, when the plant outputs them,
    its true values over each segment of the phase (dotted; the value of the segment's last row,
    since a plant reports a new segment's draw from its second row)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    for ax, q, unit in zip(axes, ("J", "B"), ("kg m^2", "N m s/rad")):
        for ph, color in (("stance", "C0"), ("swing", "C1")):
            _staircase(ax, t, np.asarray(data[f"{q}_{ph}_hat"], dtype=float), color=color, lw=1.0,
                       label=f"{ph}, in use")
            if q in data and len(t):
                true = np.asarray(data[q], dtype=float)
                segs = _segments(t, stance, ph == "stance")
                ax.hlines([true[b] for _, b in segs], [t[a] for a, _ in segs], [t[b] for _, b in segs],
                          colors=color, lw=1.6, linestyles=":", label=f"{ph}, plant")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_locator(NullLocator())  # a log axis's minor ticks cost a third of the drawing
        ax.set_ylabel(f"{q} [{unit}]")
    axes[0].legend(loc="center right", fontsize=7, ncol=2)  # the B panel's lines are the same


def plot_run(data: Mapping[str, np.ndarray], summary: Mapping, path: str | os.PathLike,
             tau_max: float | None = None) -> Path:
    """Panels like the paper's Figs. 9, 11 and 12: (a) reference and joint angle [deg], (b) the
    tracking error ``theta_ref - theta`` [deg] on an axis of its own (on the angle's axis the two
    lines overlap), (c) joint torque [N m] with the torque limits drawn, (d) the estimated
    disturbance [N m] on an axis of its own (a spike of it no longer squashes the torque); with
    the adaptation on (the models in use, ``J_stance_hat`` ..., change during the run) (e) J and
    (f) B of each phase in use against the plant's true values when it outputs them (``J``,
    ``B``); stance phases shaded. ``tau_max``: the limit lines (default: the summary's
    ``tau_max``, else the paper's 115 N m).

    Lean, since it is part of every ``gacpp simulate``: a plain matplotlib Figure (no pyplot),
    each line thinned to its envelope at the figure's width (the models, piecewise constant, to
    their change points), the stance phases as a few spans, a fixed layout."""
    from matplotlib.figure import Figure

    t = np.asarray(data["time"], dtype=float)
    has_dhat = "d_hat" in data
    models = adapting(data)
    kinds = ["angle", "error", "torque"] + (["dhat"] if has_dhat else []) + (["J", "B"] if models else [])
    heights = {"angle": 1.2, "error": 0.8, "torque": 1.0, "dhat": 0.8, "J": 0.8, "B": 0.8}
    rows = len(kinds)
    fig = Figure(figsize=(9, 1.3 + 1.9 * rows))
    axes = fig.subplots(rows, 1, sharex=True, gridspec_kw={"height_ratios": [heights[k] for k in kinds]})
    fig.subplots_adjust(left=0.1, right=0.98, top=1 - 0.35 / (1.3 + 1.9 * rows), bottom=0.5 / (1.3 + 1.9 * rows),
                        hspace=0.12)
    ax = dict(zip(kinds, axes))
    stance = np.asarray(data.get("stance", np.zeros_like(t))) > 0.5
    spans = _phase_spans(t, stance) if len(t) else []
    for a in axes:  # one collection per axis
        a.broken_barh([(lo, hi - lo) for lo, hi in spans], (0, 1), transform=a.get_xaxis_transform(),
                      color="0.92", lw=0)

    def line(a, y, *fmt, **kw):
        a.plot(*_envelope(t, np.asarray(y, dtype=float)), *fmt, **kw)

    line(ax["angle"], np.degrees(data["theta_ref"]), "k--", lw=1.2, label="reference")
    line(ax["angle"], np.degrees(data["theta"]), "C0", lw=1.0, label="joint angle")
    ax["angle"].set_ylabel("knee angle [deg]")
    ax["angle"].legend(loc="upper right")
    title = (f"{summary.get('mode', '')} / {summary.get('scenario', '')}: RMS error "
             f"{summary.get('rms_error_deg', float('nan')):.4f} deg")
    ax["angle"].set_title(title + ("" if summary.get("stable", True) else "  (unstable)"))
    error = np.degrees(np.asarray(data["theta_ref"], dtype=float) - np.asarray(data["theta"], dtype=float))
    line(ax["error"], error, "C4", lw=0.8, label="reference - angle")
    ax["error"].axhline(0.0, color="0.4", lw=0.6)
    ax["error"].set_ylabel("tracking error [deg]")
    ax["error"].legend(loc="upper right")
    limit = float(tau_max if tau_max is not None else summary.get("tau_max", TAU_MAX))
    line(ax["torque"], data["tau"], "C3", lw=0.8, label="joint torque")
    for sign in (1, -1):
        ax["torque"].axhline(sign * limit, color="0.4", lw=0.8, ls=":", label="torque limit" if sign > 0 else None)
    ax["torque"].set_ylim(-1.15 * limit, 1.15 * limit)
    ax["torque"].set_ylabel("torque [N m]")
    ax["torque"].legend(loc="upper right")
    if has_dhat:
        line(ax["dhat"], data["d_hat"], "C2", lw=0.8, label="estimated disturbance")
        ax["dhat"].set_ylabel("d_hat [N m]")
        ax["dhat"].legend(loc="upper right")
    if models:
        _model_panels((ax["J"], ax["B"]), t, data, stance)
    axes[-1].set_xlabel("time [s] (stance shaded)")
    if len(t):
        axes[-1].set_xlim(t[0], t[-1])
    return save_figure(fig, path)


class PlotProcess:
    """:func:`plot_run` in a child process (``gacpp.study.plot_worker``), started before a run
    so that matplotlib's import (about 0.4 s) and the drawing overlap, on another core, with the
    simulation and the writing of its result files: ``gacpp simulate`` is that much shorter.

        plot = PlotProcess()             # before the run
        plot.submit(data, summary, path) # after it
        path = plot.result()             # the plot written (GacppError with the child's reason)

    ``cancel()`` ends the child when there is nothing to plot. Without a child (it could not be
    started) ``result()`` plots in this process.
    """

    def __init__(self) -> None:
        self._args = None
        self._done = False
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "gacpp.study.plot_worker"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        except OSError:
            self._proc = None

    def submit(self, data: Mapping[str, np.ndarray], summary: Mapping, path: str | os.PathLike,
               tau_max: float | None = None) -> None:
        """Hand the run's columns to the child (it draws while the caller goes on)."""
        columns = {k: np.ascontiguousarray(data[k], dtype=float) for k in plot_columns(data)}
        self._args = (columns, summary, path, tau_max)
        if self._proc is None:
            return
        try:
            meta = {"summary": _plain(summary), "path": str(path), "tau_max": tau_max, "columns": list(columns)}
            buf = io.BytesIO()  # numpy writes .npy to a real file with tofile(), which a pipe refuses
            buf.write(json.dumps(meta).encode() + b"\n")
            for values in columns.values():
                np.lib.format.write_array(buf, values, allow_pickle=False)
            stream = self._proc.stdin
            stream.write(buf.getbuffer())
            stream.close()
        except (OSError, ValueError):  # the child is gone: result() draws here
            self._stop()

    def result(self) -> Path:
        """The plot's path once it is written."""
        if self._args is None:
            raise GacppError("PlotProcess.result() before submit()")
        if self._proc is not None:
            # the child's one line comes once the plot is written; its own exit (matplotlib's
            # teardown) need not be waited for
            line = self._proc.stdout.readline().decode("utf-8", "replace").strip()
            if line and not line.startswith("error: "):
                self._done = True
                return Path(line)
            self._stop()
            if line.startswith("error: "):
                raise GacppError(f"plot: {line[7:]}")
        columns, summary, path, tau_max = self._args  # no child: draw here
        return plot_run(columns, summary, path, tau_max)

    def cancel(self) -> None:
        """End the child (without a plot, when it has not drawn one)."""
        if self._done:  # it drew the plot and exits by itself
            proc, self._proc = self._proc, None
            if proc is not None:
                proc.stdout.close()
            return
        self._stop()

    def _stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            for stream in (proc.stdin, proc.stdout):
                try:
                    stream.close()
                except (OSError, ValueError):
                    pass
            try:
                proc.wait(timeout=30)
            except Exception:
                proc.kill()
                proc.wait()


def _plain(summary: Mapping) -> dict:
    """What plot_run reads of a summary, as JSON."""
    keep = ("mode", "scenario", "rms_error_deg", "stable", "tau_max")
    return {k: summary[k] for k in keep if isinstance(summary.get(k), (bool, int, float, str))}
