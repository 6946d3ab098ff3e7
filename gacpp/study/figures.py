"""Figures that correspond to the paper's (Figs. 3, 8, 10; Figs. 9, 11, 12 are
gacpp.study.plotting.plot_run) and the two sweeps it does not show.

Every function writes one PNG and returns the numbers it plotted, so that a document can quote
them and a test can check them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.colors import TwoSlopeNorm
from matplotlib.patches import Rectangle
from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

from gacpp.core.analysis import pole_zero_data
from gacpp.core.controller import ControllerConfig
from gacpp.core.design import feedforward
from gacpp.core.filters import SwitchedFilter
from gacpp.core.models import phase_models
from gacpp.study.plotting import _pyplot, save_figure

__all__ = ["fig3_pole_zero", "fig8_adaptation", "fig10_switching", "sweep", "fig_sweep", "fig_robustness"]


def fig3_pole_zero(path: str | Path, Ts: float = 1e-3) -> dict:
    """Pole-zero maps of Gn (a) and of Ga = Gn + Psi (b), for Table 2's parameter spread."""
    plt = _pyplot()
    data = pole_zero_data(Ts)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
    th = np.linspace(0, 2 * np.pi, 400)
    for ax, title, key in ((axes[0], "(a) G = Bo/Ao", "zero_G"),
                           (axes[1], "(b) G + Psi (paper, alpha0 = -1)", "zero_Ga_paper")):
        ax.plot(np.cos(th), np.sin(th), "k:", lw=0.8)
        for phase, color in (("stance", "C0"), ("swing", "C1")):
            rows = data[phase]
            ax.plot([r[key] for r in rows], [0] * len(rows), "o", mfc="none", color=color, label=f"{phase} zeros")
            ax.plot([r["poles"][1] for r in rows] + [1.0], [0] * (len(rows) + 1), "x", color=color,
                    label=f"{phase} poles")
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlim(-1.2, 1.2)
        ax.set_ylim(-1.2, 1.2)
        ax.axhline(0, color="0.8", lw=0.5)
        ax.axvline(0, color="0.8", lw=0.5)
        ax.set_xlabel("Re z")
    axes[0].set_ylabel("Im z")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(f"ZOH models at Ts = {Ts * 1e3:g} ms, Table 2 mean/max/min of J and B")
    fig.tight_layout()
    save_figure(fig, path)
    return {p: {"zero_G": [r["zero_G"] for r in rows], "zero_Ga_paper": [r["zero_Ga_paper"] for r in rows]}
            for p, rows in data.items()}


def fig8_adaptation(path: str | Path, result, title: str | None = None) -> dict:
    """Parameter adaptation over steps (from :func:`gacpp.core.identify.identify`): J and B per step."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    out = {}
    for phase, color in (("stance", "C0"), ("swing", "C1")):
        est = result.phase(phase)
        steps = [s for s in est.steps if s.valid]
        idx = [s.index for s in steps]
        a.plot(idx, [s.J for s in steps], "o-", color=color, label=phase)
        b.plot(idx, [s.B for s in steps], "o-", color=color, label=phase)
        out[phase] = {"J": [s.J for s in steps], "B": [s.B for s in steps]}
    a.set_ylabel("load inertia J [kg m^2]")
    b.set_ylabel("damping B [N m s/rad]")
    b.set_xlabel("step of the phase")
    a.set_yscale("log")
    b.set_yscale("log")
    a.legend()
    a.set_title(title or "identified parameters per step (RLS/IV on the simulated walkon plant)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    return out


def fig10_switching(path: str | Path, theta_ref: np.ndarray, stance: np.ndarray, Ts: float = 1e-3) -> dict:
    """Reference and the two phases' filtered references r; their gap at the switching instants."""
    plt = _pyplot()
    cfg = ControllerConfig(Ts=Ts)
    models = phase_models(Ts)
    tfs = [feedforward(models[p], cfg.Kp, cfg.Kd, cfg.ff_extrapolation) for p in ("stance", "swing")]
    both = SwitchedFilter([n for n, _ in tfs], [d for _, d in tfs], "parallel")
    both.fill(theta_ref[0], theta_ref[0])
    r = np.empty((len(theta_ref), 2))
    for k, x in enumerate(theta_ref):
        both.step(float(x), 0)
        r[k] = both.yh[0][0], both.yh[1][0]
    t = np.arange(len(theta_ref)) * Ts
    switches = np.flatnonzero(np.diff(np.asarray(stance, int))) + 1
    gap = np.degrees(np.abs(r[switches, 0] - r[switches, 1]))
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, np.degrees(theta_ref), "k--", lw=1, label="reference")
    ax.plot(t, np.degrees(r[:, 0]), "C0", lw=0.8, label="r (stance Ff)")
    ax.plot(t, np.degrees(r[:, 1]), "C1", lw=0.8, label="r (swing Ff)")
    for s in switches:
        ax.axvline(t[s], color="0.7", lw=0.6)
    ax.set_xlabel("time [s] (switching instants marked)")
    ax.set_ylabel("angle [deg]")
    ax.legend()
    ax.set_title(f"hybrid feedforward: |r_stance - r_swing| at switches <= {gap.max():.4f} deg")
    fig.tight_layout()
    save_figure(fig, path)
    return {"max_gap_at_switch_deg": float(gap.max()),
            "max_gap_deg": float(np.degrees(np.max(np.abs(r[:, 0] - r[:, 1]))))}


def sweep(values, runner: Callable[[float], dict], keys=("rms_error_deg", "stable", "chatter_index")) -> list[dict]:
    """Run ``runner(value) -> summary`` for every value and keep ``keys``."""
    rows = []
    for v in values:
        s = runner(v)
        rows.append({"value": v, **{k: s.get(k) for k in keys}})
    return rows


def fig_sweep(path: str | Path, results: dict[str, list[dict]], xlabel: str, title: str, logx: bool = False) -> None:
    """RMS error against the swept value for each variant (unstable points hollow, red edge)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (name, rows) in enumerate(results.items()):
        x = [r["value"] for r in rows]
        y = [r["rms_error_deg"] if r["rms_error_deg"] is not None and math.isfinite(r["rms_error_deg"]) else np.nan
             for r in rows]
        ax.plot(x, y, "-", color=f"C{i}", lw=1, label=name)
        for xi, yi, r in zip(x, y, rows):
            ax.plot([xi], [yi], "o", color=f"C{i}", mfc=f"C{i}" if r["stable"] else "none",
                    mec=f"C{i}" if r["stable"] else "red")
    ax.set_yscale("log")
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("RMS error [deg] (hollow, red edge: unstable)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def fig_robustness(path: str | Path, result: dict) -> dict:
    """The robustness map of :func:`gacpp.core.analysis.robustness_map`: per phase the largest
    closed-loop pole modulus over nominal / true J (rows) and B (columns) ratios, the stability
    boundary (|z| = 1), the B ratio from which each J ratio is unstable, and the box the adaptive
    guards let the nominal reach (for a wearer equal to the initial model)."""
    plt = _pyplot()
    jr, br = np.asarray(result["j_ratios"]), np.asarray(result["b_ratios"])
    g = result["guards"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.4), sharey=True)
    fig.subplots_adjust(top=0.82, bottom=0.11, left=0.07, right=0.82, wspace=0.08)
    allm = np.array([result["phases"][ph]["max_modulus"] for ph in ("stance", "swing")], dtype=float)
    lo, hi = float(np.nanmin(allm)), float(np.nanmax(allm))
    norm = TwoSlopeNorm(vcenter=1.0, vmin=min(lo, 0.999), vmax=max(hi, 1.001))
    out = {}
    for ax, phase in zip(axes, ("stance", "swing")):
        p = result["phases"][phase]
        m = np.array(p["max_modulus"], dtype=float)
        mesh = ax.pcolormesh(br, jr, m, cmap="RdYlGn_r", norm=norm, shading="nearest")
        if np.nanmin(m) < 1.0 < np.nanmax(m):
            ax.contour(br, jr, m, levels=[1.0], colors="k", linewidths=1.2)
        edge = np.array([np.nan if v is None else v for v in p["unstable_from_b_ratio"]], dtype=float)
        ax.plot(edge, jr, "k.", ms=5, label="unstable from (per J ratio)")
        gr = p["guards"]
        ax.add_patch(Rectangle((g["factor_min"], g["factor_min"]), g["factor_max"] - g["factor_min"],
                               g["factor_max"] - g["factor_min"], fill=False, ls="--", lw=1.2, ec="C0",
                               label=f"guards x{g['factor_min']:g}..x{g['factor_max']:g}"))
        gm = np.array(gr["max_modulus"], dtype=float)
        gj, gb = np.meshgrid(gr["ratios"], gr["ratios"], indexing="ij")
        bad = gm >= 1.0
        ax.plot(gb[bad], gj[bad], "x", color="C0", ms=4, mew=1.0, label="guards' reach: unstable")
        ax.plot(gb[~bad], gj[~bad], "o", color="C0", ms=3, mfc="none", mew=0.8, label="guards' reach: stable")
        verdict = "all stable" if gr["all_stable"] else f"worst |z| {gr['worst']['modulus']:.3f}"
        rng = gr["stable_b_range"]
        keep = ("" if rng is None or gr["all_stable"]
                else f"\nstable for every J while B is x{rng[0]:.3g}..x{rng[1]:.3g}")
        ax.set_title(f"{phase}: guards' reach {verdict}{keep}", fontsize=10)
        ax.plot([1.0], [1.0], "w*", ms=10, mec="k")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(min(br[0], g["factor_min"]) / 1.08, max(br[-1], g["factor_max"]) * 1.08)
        ax.set_ylim(min(jr[0], g["factor_min"]) / 1.08, max(jr[-1], g["factor_max"]) * 1.08)
        ticks = [2.0 ** k for k in range(-6, 7) if ax.get_xlim()[0] <= 2.0 ** k <= ax.get_xlim()[1]]
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(FixedLocator(ticks))
            axis.set_major_formatter(FixedFormatter([f"{t:g}" for t in ticks]))
            axis.set_minor_locator(NullLocator())
        ax.set_xlabel("B ratio, nominal / true")
        out[phase] = {"max_modulus": m.tolist(), "unstable_from_b_ratio": p["unstable_from_b_ratio"]}
    axes[0].set_ylabel("J ratio, nominal / true")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.colorbar(mesh, ax=axes, label="largest closed-loop |z| (stable < 1)")
    allowance = f", {result['allowance']}" if result["allowance"] else ""
    fig.suptitle(f"{result['mode']}{allowance}: loop stability against the nominal model "
                 f"({'nominal' if result['vary'] == 'nominal' else 'plant'} scaled; {result['loops']} loops)",
                 fontsize=11, y=0.98)
    save_figure(fig, path)
    return out
