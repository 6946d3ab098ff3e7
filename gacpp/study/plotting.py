"""Figures of a walking run (reference and angle; torque and estimated disturbance)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np

from gacpp.files import replacing

__all__ = ["plot_run", "save_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Save a figure atomically (:func:`gacpp.files.replacing`, the umask's mode) and close it."""
    path = Path(path)
    try:
        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    finally:
        _pyplot().close(fig)
    return path


def plot_run(data: Mapping[str, np.ndarray], summary: Mapping, path: str | os.PathLike) -> Path:
    """Two panels like the paper's Figs. 9, 11 and 12: (a) reference and joint angle [deg],
    (b) joint torque and estimated disturbance [N m]; stance phases shaded."""
    plt = _pyplot()
    t = np.asarray(data["time"])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    stance = np.asarray(data.get("stance", np.zeros_like(t))) > 0.5
    for ax in (ax1, ax2):
        ax.fill_between(t, 0, 1, where=stance, transform=ax.get_xaxis_transform(), color="0.92", lw=0)
    ax1.plot(t, np.degrees(data["theta_ref"]), "k--", lw=1.2, label="reference")
    ax1.plot(t, np.degrees(data["theta"]), "C0", lw=1.0, label="joint angle")
    ax1.set_ylabel("knee angle [deg]")
    ax1.legend(loc="upper right")
    title = f"{summary.get('mode', '')} / {summary.get('scenario', '')}: RMS error {summary.get('rms_error_deg', float('nan')):.4f} deg"
    ax1.set_title(title + ("" if summary.get("stable", True) else "  (unstable)"))
    ax2.plot(t, data["tau"], "C3", lw=0.8, label="joint torque")
    if "d_hat" in data:
        ax2.plot(t, data["d_hat"], "C2", lw=0.8, alpha=0.8, label="estimated disturbance")
    ax2.set_ylabel("torque [N m]")
    ax2.set_xlabel("time [s] (stance shaded)")
    ax2.legend(loc="upper right")
    fig.tight_layout()
    return save_figure(fig, path)
