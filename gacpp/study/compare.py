"""Every controller variant on the same plant: one table (``comparison.csv``) and one figure.

The variants are the paper's three controllers (Sec. 4.3) with the choices it leaves open spelled
out, plus PD alone as the floor and the DC-matched allowance filter. The paper's variants (the
conventional and hybrid DOBs and GACPP, serial and parallel) run with the controller's ``paper``
preset (``gacpp.core.controller.PRESETS``: eq. 5 with alpha0 = -1, the feedforward's preview
extrapolated, as the paper's controller had it); the DC-matched variants with the recommended
defaults (exact preview):

=================  ==========================================================================
``pd``             PD alone
``dob-stance``     conventional DOB, fixed stance model      (paper: unstable, Fig. 9)
``dob-swing``      conventional DOB, fixed swing model
``dob-mean``       conventional DOB, fixed mean model
``hybrid``         hybrid DOB without allowance filter, serial switching (paper: RMS 1.6040)
``hybrid-par``     the same with parallel switching
``gacpp``          GACPP with the paper's allowance filter, serial (paper: RMS -80.74 %)
``gacpp-par``      the same with parallel switching
``gacpp-dc``       GACPP with the DC-matched allowance filter, serial
``gacpp-dc-par``   the same with parallel switching
=================  ==========================================================================

Each variant runs once per seed of the plant's random effects (parameter variation and human
disturbance); the table has one row per variant with the mean over seeds (and the worst seed
for ``stable``: a variant is stable only if it is stable for every seed).

On a wearer unlike the one the models were identified on (the plant's wearer factors or their
drift set: ``--set plant.B_swing_factor=0.5``; ``plants/README.md``, "The wearer") the table also
has the adaptive GACPP, beyond the paper (:data:`ADAPTIVE`):

=================  ==========================================================================
``gacpp-dc-adapt`` ``gacpp-dc`` with the nominal models adapted online (``controller.adapt``)
=================  ==========================================================================

and each row's ``setting`` names the wearer (``wearer B_swing_factor=0.5``).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Callable

import numpy as np

from gacpp.core.controller import PRESETS
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.params import parse_assignment
from gacpp.files import atomic_write
from gacpp.study.plotting import _pyplot, save_figure

__all__ = ["VARIANTS", "ADAPTIVE", "PAPER", "PAPER_PRESET", "WEARER_PARAMETERS", "run_comparison", "wearer_of",
           "write_comparison", "format_table", "METRICS"]

#: The controller's ``paper`` preset as ``controller.NAME=VALUE`` assignments.
PAPER_PRESET: list[str] = [f"controller.{name}={value}" for name, value in PRESETS["paper"].items()]

#: name -> (mode, ["controller.X=Y", ...])
VARIANTS: dict[str, tuple[str, list[str]]] = {
    "pd": ("pd", []),
    "dob-stance": ("dob", [*PAPER_PRESET, "controller.nominal=stance"]),
    "dob-swing": ("dob", [*PAPER_PRESET, "controller.nominal=swing"]),
    "dob-mean": ("dob", [*PAPER_PRESET, "controller.nominal=mean"]),
    "hybrid": ("hybrid", [*PAPER_PRESET]),
    "hybrid-par": ("hybrid", [*PAPER_PRESET, "controller.switching=parallel"]),
    "gacpp": ("gacpp", [*PAPER_PRESET]),
    "gacpp-par": ("gacpp", [*PAPER_PRESET, "controller.switching=parallel"]),
    "gacpp-dc": ("gacpp", ["controller.allowance=dc"]),
    "gacpp-dc-par": ("gacpp", ["controller.allowance=dc", "controller.switching=parallel"]),
}

#: The adaptive GACPP (beyond the paper), a row of the table on a wearer unlike Table 2's.
ADAPTIVE: dict[str, tuple[str, list[str]]] = {
    "gacpp-dc-adapt": ("gacpp", ["controller.allowance=dc", "controller.adapt=true"]),
}

#: The plant's wearer parameters and the value that leaves the wearer as Table 2's.
WEARER_PARAMETERS = {**{f"{q}_{ph}_factor": 1.0 for ph in ("stance", "swing") for q in ("J", "B")},
                     **{f"{q}_{ph}_drift": 0.0 for ph in ("stance", "swing") for q in ("J", "B")}}

#: What the paper reports for a variant (Sec. 4.3), as text for the table.
PAPER = {
    "dob-stance": "unstable, torque saturated (Fig. 9; nominal model not stated)",
    "dob-swing": "unstable, torque saturated (Fig. 9; nominal model not stated)",
    "dob-mean": "unstable, torque saturated (Fig. 9; nominal model not stated)",
    "hybrid": "stable, chattering, RMS error 1.6040 (Fig. 11)",
    "gacpp": "RMS error 80.74 % below hybrid, i.e. 0.3089 (Fig. 12)",
}

METRICS = ("rms_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index")

_NOTES = {"gacpp-dc-adapt": "beyond the paper: nominal models adapted online"}


def wearer_of(sets) -> dict[str, float]:
    """The wearer parameters ``sets`` (``ROLE.NAME=VALUE`` strings) give the plant other than
    Table 2's (``{"B_swing_factor": 0.5}``; empty for Table 2's wearer). ValueError names an
    assignment whose value is not a number."""
    out: dict[str, float] = {}
    for text in sets:
        role, name, value = parse_assignment(text)
        if role != "plant" or name not in WEARER_PARAMETERS:
            continue
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{text!r}: expected a number for plant.{name}") from None
        if v != WEARER_PARAMETERS[name]:
            out[name] = v
        else:
            out.pop(name, None)
    return out


def _inprocess(mode: str, scenario: str, duration: float, sets: list[str]) -> dict:
    return simulate_inprocess(make_setup(mode, scenario, duration, sets)).summary


def run_comparison(
    scenario: str = "walkon",
    *,
    seeds: tuple[int, ...] = (1, 2, 3),
    duration: float = 10.0,
    variants: list[str] | None = None,
    extra_sets: list[str] | tuple[str, ...] = (),
    runner: Callable[[str, str, float, list[str]], dict] | None = None,
    progress: Callable[[str], None] | None = None,
    setting: str = "",
    adaptive: bool | None = None,
) -> list[dict]:
    """Run every variant for every seed and return one row per variant.

    ``runner(mode, scenario, duration, sets) -> summary`` runs one simulation (default: the
    in-process engine); ``extra_sets`` are applied to every run (e.g. ``plant.delay=false``),
    before the variant's own parameters, which win; ``setting`` names them in the rows (the
    ``setting`` column, e.g. ``"Q order 1, rel. degree 1"``; default: the wearer, when
    ``extra_sets`` set one, :func:`wearer_of`). ``variants`` defaults to :data:`VARIANTS` and,
    with ``adaptive`` (default: when ``extra_sets`` set a wearer), :data:`ADAPTIVE`.
    """
    runner = runner or _inprocess
    known = {**VARIANTS, **ADAPTIVE}
    wearer = wearer_of(extra_sets)
    if adaptive is None:
        adaptive = bool(wearer)
    names = variants or list(VARIANTS) + (list(ADAPTIVE) if adaptive else [])
    unknown = [v for v in names if v not in known]
    if unknown:
        raise ValueError(f"unknown variant(s) {unknown}; known: {list(known)}")
    if not setting and wearer:
        setting = "wearer " + ", ".join(f"{k}={v:g}" for k, v in wearer.items())
    rows = []
    for name in names:
        mode, sets = known[name]
        runs = []
        for seed in seeds:
            if progress:
                progress(f"{name} seed {seed}")
            runs.append(runner(mode, scenario, duration, [*extra_sets, *sets, f"plant.seed={seed}"]))
        row = {"variant": name, "scenario": scenario, "setting": setting, "seeds": len(seeds)}
        for m in METRICS:
            vals = np.array([r.get(m, math.nan) for r in runs], dtype=float)
            row[m] = float(np.mean(vals))
            row[m + "_max"] = float(np.max(vals))
        row["stable"] = all(bool(r.get("stable")) for r in runs)
        row["stable_runs"] = sum(bool(r.get("stable")) for r in runs)
        row["paper"] = PAPER.get(name, _NOTES.get(name, ""))
        rows.append(row)
    return rows


COLUMNS = ["variant", "scenario", "setting", "seeds", "rms_error_deg", "rms_error_deg_max", "max_abs_tau_nm",
           "saturation_fraction", "chatter_index", "chatter_index_max", "stable", "stable_runs", "paper"]


def format_table(rows: list[dict]) -> str:
    """A fixed-width text table of the comparison."""
    head = (f"{'variant':<16}{'scenario':<10}{'rms_err_deg':>12}{'max|tau|':>10}{'sat_frac':>10}{'chatter':>9}  "
            f"{'stable':<8}paper")
    lines = [head, "-" * len(head)]
    for r in rows:
        stable = "yes" if r["stable"] else f"no {r['stable_runs']}/{r['seeds']}"
        lines.append(
            f"{r['variant']:<16}{r['scenario']:<10}{r['rms_error_deg']:>12.4f}{r['max_abs_tau_nm']:>10.1f}"
            f"{r['saturation_fraction']:>10.3f}{r['chatter_index']:>9.3f}  {stable:<8}{r['paper']}"
            + (f"  [{r['setting']}]" if r.get("setting") else "")
        )
    return "\n".join(lines)


def write_comparison(rows: list[dict], out_dir: str | os.PathLike, *, figure: bool = True) -> dict[str, Path]:
    """Write ``comparison.csv`` (and ``comparison.png``) atomically."""
    out = Path(out_dir)

    def write(fh):
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})

    paths = {"csv": out / "comparison.csv"}
    atomic_write(paths["csv"], write)
    if figure:
        paths["figure"] = _figure(rows, out / "comparison.png")
    return paths


def _figure(rows: list[dict], path: Path) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, max(4.2, 0.17 * len(rows) + 1.2)))
    many = len({(x["scenario"], x.get("setting", "")) for x in rows}) > 1
    names = [f"{r['variant']}\n{r['scenario']}{' ' + r['setting'] if r.get('setting') else ''}" if many
             else r["variant"] for r in rows]
    colors = ["C2" if r["stable"] else "C3" for r in rows]
    y = np.arange(len(rows))
    for ax, key, label in zip(axes, ("rms_error_deg", "chatter_index", "saturation_fraction"),
                              ("RMS error [deg] (log)", "chatter index [N m] (log)", "saturation fraction")):
        vals = [max(r[key], 1e-6) for r in rows]
        ax.barh(y, vals, color=colors)
        ax.set_yticks(y, names if ax is axes[0] else [""] * len(rows), fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel(label)
        if key != "saturation_fraction":
            ax.set_xscale("log")
    fig.suptitle("controller variants (green: stable for every seed, red: not)")
    fig.tight_layout()
    return save_figure(fig, path)
