"""``gacpp sweep-report DIR``: the summary table and figures of a sweep, written into DIR.

* ``summary.csv`` and ``report.md``: per group (``controller.mode`` by default) the number of runs,
  how many failed and why (the part of ``error`` before the colon), the fraction the metrics call
  stable, and the distribution (mean, median, 95th percentile, max) of the RMS tracking error,
  largest torque and chatter over the good runs; the most frequent failure reasons; the Spearman
  rank correlation of the RMS error with every numeric input.
* ``sweep_stability.png``: stability map over two inputs (``--x``/``--y``; default the spec's
  ``[report]`` or the first two numeric varied inputs), one panel per group: good runs coloured
  by RMS error, failed runs marked by reason.
* ``sweep_rms.png``: distribution of the RMS error per group (histogram and box plot).
* ``sweep_sensitivity.png``: RMS error against every numeric varied input, per group.

matplotlib is imported when a report is written: the sweep's Dask workers import this package
and never draw.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from gacpp.files import atomic_write
from gacpp.study.plotting import save_figure
from gacpp.study.sweep.results import META, read_results

__all__ = ["write_report", "load_sweep", "summarize_groups"]

_REASONS = ("ok", "diverged", "saturated", "chatter", "fmu", "worker", "metrics")
_MARK = {"diverged": ("x", "tab:red"), "saturated": ("^", "tab:orange"), "chatter": ("s", "tab:purple"),
         "fmu": ("P", "black"), "worker": ("D", "tab:gray"), "metrics": ("v", "tab:brown")}


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _reason(error: str) -> str:
    if not error:
        return "ok"
    head = error.split(":", 1)[0].strip()
    return head if head in _REASONS else "other"


def load_sweep(folder: str | Path) -> tuple[dict, list[str], list[dict]]:
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"sweep folder not found: {folder}")
    meta_path = folder / META
    if not meta_path.is_file():
        raise FileNotFoundError(f"{folder} is not a sweep folder ({META} missing)")
    meta = json.loads(meta_path.read_text())
    cols, rows = read_results(folder)
    if not rows:
        raise ValueError(f"{folder / 'results.csv'} has no runs yet")
    return meta, cols, rows


def _numeric(rows, col) -> bool:
    vals = [r[col] for r in rows if r[col] != ""]
    return bool(vals) and all(math.isfinite(_float(v)) for v in vals) and len(set(vals)) > 1


def _stats(values) -> dict:
    a = np.asarray([v for v in values if math.isfinite(v)], float)
    if not len(a):
        return {"mean": math.nan, "median": math.nan, "p95": math.nan, "max": math.nan}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


def _spearman(good: list[dict], col: str) -> float:
    """Spearman's rho of the RMS error with ``col`` over the good runs (nan below 3 points or
    for a constant)."""
    x = np.array([_float(r[col]) for r in good])
    y = np.array([_float(r["rms_error_deg"]) for r in good])
    ok = np.isfinite(x) & np.isfinite(y)
    rho = spearmanr(x[ok], y[ok]).statistic if ok.sum() >= 3 and np.ptp(x[ok]) > 0 and np.ptp(y[ok]) > 0 \
        else math.nan
    return float(rho)


def _group_summary(name: str, rs: list[dict], numeric_inputs: list[str]) -> dict:
    reasons = Counter(_reason(r["error"]) for r in rs)
    good = [r for r in rs if not r["error"]]
    row = {"group": name, "runs": len(rs), "ok": reasons.get("ok", 0), "failed": len(rs) - reasons.get("ok", 0)}
    for k in _REASONS[1:]:
        row[f"failed_{k}"] = reasons.get(k, 0)
    if "stable" in rs[0]:
        row["stable_fraction"] = sum(r["stable"] == "true" for r in rs) / len(rs)
    for metric in ("rms_error_deg", "max_abs_tau_nm", "chatter_index", "saturation_fraction"):
        if metric in rs[0]:
            for stat, v in _stats([_float(r[metric]) for r in good]).items():
                row[f"{metric}_{stat}"] = v
    if "rms_error_deg" in rs[0]:
        for col in numeric_inputs:
            row[f"spearman_rms_vs_{col}"] = _spearman(good, col)
    return row


def summarize_groups(rows: list[dict], by: str | None, numeric_inputs: list[str]) -> list[dict]:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r[by] if by else "all", []).append(r)
    return [_group_summary(name, rs, numeric_inputs) for name, rs in groups.items()]


def _fmt(v) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-" if math.isnan(v) else str(v)
        return f"{v:.4g}"
    return str(v)


def _csv_cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def _pick_axes(meta, numeric, x, y):
    report = meta.get("report") or {}
    x = x or report.get("x")
    y = y or report.get("y")
    varied_numeric = [c for c in meta.get("varied", []) if c in numeric]
    if not x:
        x = varied_numeric[0] if varied_numeric else None
    if not y:
        rest = [c for c in varied_numeric if c != x]
        y = rest[0] if rest else ("rms_error_deg" if x else None)
    return x, y


def _pick_group(meta, cols, numeric, by):
    if by is None:
        by = (meta.get("report") or {}).get("by")
        if by not in cols:
            by = "controller.mode" if "controller.mode" in cols else next(
                (c for c in meta.get("varied", []) if c not in numeric), None)
    return by


# =================================================================================================
# the report's data
# =================================================================================================
@dataclass
class _Report:
    """What the figures and report.md of one sweep folder are drawn from."""

    folder: Path
    meta: dict
    cols: list
    rows: list
    by: str | None
    x: str | None
    y: str | None
    varied_numeric: list        # numeric varied inputs
    summary: list               # summarize_groups()
    keys: list                  # columns of summary.csv
    groups: list                # group names, in summary order
    by_group: dict              # group -> rows

    @property
    def name(self) -> str:
        return self.meta.get("name", "sweep")

    def good(self, group: str) -> list[dict]:
        return [r for r in self.by_group[group] if not r["error"]]


def _prepare(folder: Path, x, y, by) -> _Report:
    meta, cols, rows = load_sweep(folder)
    for name, col in (("--x", x), ("--y", y), ("--by", by)):
        if col is not None and col not in cols:
            raise ValueError(f"{name} {col!r}: no such column in {folder / 'results.csv'}; columns: {', '.join(cols)}")
    numeric = [c for c in meta.get("inputs", []) if _numeric(rows, c)]
    by = _pick_group(meta, cols, numeric, by)
    x, y = _pick_axes(meta, numeric, x, y)
    varied_numeric = [c for c in meta.get("varied", []) if c in numeric]
    summary = summarize_groups(rows, by, varied_numeric)
    keys = list(dict.fromkeys(k for s in summary for k in s))
    groups = [s["group"] for s in summary]
    by_group = {g: [r for r in rows if (r[by] if by else "all") == g] for g in groups}
    return _Report(folder, meta, cols, rows, by, x, y, varied_numeric, summary, keys, groups, by_group)


def _write_summary(rep: _Report) -> Path:
    def write(f):
        w = csv.writer(f, lineterminator="\n")
        w.writerow(rep.keys)
        for s in rep.summary:
            w.writerow([_csv_cell(s.get(k, "")) for k in rep.keys])

    return atomic_write(rep.folder / "summary.csv", write)


# =================================================================================================
# figures
# =================================================================================================
def _save(fig, path: Path) -> Path:
    return save_figure(fig, path, dpi=120)


def _rms_norm(rep: _Report):
    """The colour scale of the good runs' RMS error (log when it spans more than 3x)."""
    from matplotlib.colors import LogNorm, Normalize

    rms_all = [_float(r.get("rms_error_deg")) for r in rep.rows if not r["error"]]
    rms_all = [v for v in rms_all if math.isfinite(v) and v > 0]
    if not rms_all:
        return None
    lo, hi = min(rms_all), max(rms_all)
    return LogNorm(lo, hi) if hi > 3 * lo else Normalize(lo, hi)


def _stability_panel(ax, rep: _Report, g: str, norm):
    """One group's panel of the stability map; the scatter of its good runs (or None)."""
    x, y = rep.x, rep.y
    rs = rep.by_group[g]
    good = [r for r in rs if not r["error"]]
    sc = None
    if good:
        c = [_float(r.get("rms_error_deg", "nan")) for r in good]
        sc = ax.scatter([_float(r[x]) for r in good], [_float(r[y]) for r in good], c=c, cmap="viridis",
                        norm=norm, s=14, linewidths=0, label=f"ok ({len(good)})")
    for reason, (marker, color) in _MARK.items():
        bad = [r for r in rs if _reason(r["error"]) == reason]
        if bad:
            ax.scatter([_float(r[x]) for r in bad], [_float(r[y]) for r in bad], marker=marker, color=color,
                       s=26, label=f"{reason} ({len(bad)})")
    ax.set_title(f"{rep.by} = {g}" if rep.by else "all runs", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    return sc


def _plot_stability(rep: _Report) -> Path:
    import matplotlib.pyplot as plt

    n = len(rep.groups)
    ncol = math.ceil(math.sqrt(n))
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + 1.2, 3.9 * nrow), squeeze=False, sharex=True,
                             sharey=True, layout="constrained")
    norm = _rms_norm(rep)
    sc = None
    for ax, g in zip(axes.flat, rep.groups):
        panel = _stability_panel(ax, rep, g, norm)
        if panel is not None:
            sc = panel
    for ax in axes.flat[len(rep.groups):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(rep.x)
    for ax in axes[:, 0]:
        ax.set_ylabel(rep.y)
    if sc is not None:
        fig.colorbar(sc, ax=axes.ravel().tolist(), label="RMS tracking error [deg] (good runs)", shrink=0.9)
    fig.suptitle(f"{rep.name}: stability map ({len(rep.rows)} runs)", fontsize=11)
    return _save(fig, rep.folder / "sweep_stability.png")


def _plot_rms(rep: _Report) -> Path:
    import matplotlib.pyplot as plt

    groups = rep.groups
    data = {g: np.array([v for v in (_float(r["rms_error_deg"]) for r in rep.good(g)) if math.isfinite(v)])
            for g in groups}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    allv = np.concatenate([d for d in data.values() if len(d)]) if any(len(d) for d in data.values()) else np.array([])
    if len(allv):
        pos = allv[allv > 0]
        log = len(pos) and pos.max() > 10 * pos.min()
        bins = np.geomspace(pos.min(), pos.max(), 40) if log else np.linspace(allv.min(), allv.max() or 1, 40)
        for g in groups:
            if len(data[g]):
                ax1.hist(data[g], bins=bins, histtype="step", linewidth=1.5, label=f"{g} (n={len(data[g])})")
        if log:
            ax1.set_xscale("log")
        ax2.boxplot([data[g] for g in groups if len(data[g])], showfliers=True)
        ax2.set_xticks(range(1, 1 + sum(1 for g in groups if len(data[g]))), [g for g in groups if len(data[g])])
        if log:
            ax2.set_yscale("log")
    ax1.set_xlabel("RMS tracking error [deg]")
    ax1.set_ylabel("runs")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.set_ylabel("RMS tracking error [deg]")
    ax2.set_xlabel(rep.by or "")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"{rep.name}: RMS error of the good runs per {rep.by or 'sweep'}", fontsize=11)
    fig.tight_layout()
    return _save(fig, rep.folder / "sweep_rms.png")


def _plot_sensitivity(rep: _Report) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    k = len(rep.varied_numeric)
    ncol = min(k, 3)
    nrow = math.ceil(k / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol, 3.3 * nrow), squeeze=False)
    for ax, col in zip(axes.flat, rep.varied_numeric):
        for g in rep.groups:
            good = rep.good(g)
            ax.scatter([_float(r[col]) for r in good], [_float(r["rms_error_deg"]) for r in good], s=6,
                       alpha=0.6, label=g)
        ax.set_xlabel(col)
        ax.set_ylabel("RMS error [deg]")
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ys = [v for g in rep.groups for r in rep.good(g)
              for v in [_float(r["rms_error_deg"])] if math.isfinite(v) and v > 0]
        if ys and max(ys) > 10 * min(ys):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    for ax in axes.flat[k:]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7, markerscale=2)
    fig.suptitle(f"{rep.name}: RMS error against each varied input", fontsize=11)
    fig.tight_layout()
    return _save(fig, rep.folder / "sweep_sensitivity.png")


def _use_agg() -> None:
    import matplotlib

    matplotlib.use("Agg")


def _figures(rep: _Report) -> dict:
    """The figures that apply to the sweep: ``{name: path}``."""
    paths = {}
    if rep.x and rep.y:
        paths["stability map"] = _plot_stability(rep)
    if "rms_error_deg" in rep.cols:
        paths["rms distribution"] = _plot_rms(rep)
    if rep.varied_numeric and "rms_error_deg" in rep.cols:
        paths["sensitivity"] = _plot_sensitivity(rep)
    return paths


# =================================================================================================
# report.md
# =================================================================================================
def _header_lines(rep: _Report) -> list[str]:
    meta, spec = rep.meta, rep.meta.get("spec", {})
    lines = [f"# Sweep report: {rep.name}", ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    samp = spec.get("sampling", {})
    lines += [f"- runs in the table: {len(rep.rows)} of {meta.get('runs', '?')}",
              f"- sampling: {samp.get('method')} (seed {samp.get('seed')}), {spec.get('duration')} s per run, "
              f"master {spec.get('master')}",
              f"- varied: {', '.join(meta.get('varied', [])) or '-'}",
              f"- fixed: {', '.join(f'{k} = {v}' for k, v in spec.get('fixed', {}).items()) or '-'}",
              f"- failure thresholds: {', '.join(f'{k} = {v}' for k, v in spec.get('failure', {}).items())}", ""]
    return lines


def _summary_lines(rep: _Report) -> list[str]:
    table_keys = ["group", "runs", "ok", "failed", "stable_fraction", "rms_error_deg_mean", "rms_error_deg_median",
                  "rms_error_deg_p95", "rms_error_deg_max", "max_abs_tau_nm_max", "chatter_index_median"]
    table_keys = [k for k in table_keys if k in rep.keys]
    lines = ["## Summary (metrics over the runs without error)", "",
             "| " + " | ".join(table_keys) + " |", "|" + "---|" * len(table_keys)]
    for s in rep.summary:
        lines.append("| " + " | ".join(_fmt(s.get(k, "")) for k in table_keys) + " |")
    return lines


def _failure_lines(rep: _Report) -> list[str]:
    fail_keys = [f"failed_{k}" for k in _REASONS[1:] if any(s.get(f"failed_{k}") for s in rep.summary)]
    if not fail_keys:
        return []
    lines = ["", "Failures by reason:", "", "| group | " + " | ".join(k[7:] for k in fail_keys) + " |",
             "|---|" + "---|" * len(fail_keys)]
    for s in rep.summary:
        lines.append(f"| {s['group']} | " + " | ".join(str(s.get(k, 0)) for k in fail_keys) + " |")
    reasons = Counter(r["error"] for r in rep.rows if r["error"])
    lines += ["", "Most frequent failure messages:", ""]
    for text, count in reasons.most_common(5):
        lines.append(f"- {count} x `{text[:200]}`")
    return lines


def _quartile_lines(rep: _Report) -> list[str]:
    failing = [g for g in rep.groups if any(r["error"] for r in rep.by_group[g])]
    if not (failing and rep.varied_numeric):
        return []
    lines = ["", "## Failed fraction per quarter of each varied input's range", "",
             "(runs split by the input's quartiles over the whole sweep; Q1 lowest)", "",
             "| group | input | Q1 | Q2 | Q3 | Q4 |", "|---|---|---|---|---|---|"]
    for g in failing:
        for col in rep.varied_numeric:
            edges = np.quantile([_float(r[col]) for r in rep.rows], [0.25, 0.5, 0.75])
            counts = [[0, 0] for _ in range(4)]
            for r in rep.by_group[g]:
                q = int(np.searchsorted(edges, _float(r[col]), side="right"))
                counts[q][0] += bool(r["error"])
                counts[q][1] += 1
            cells = [f"{f / n:.1%} ({f}/{n})" if n else "-" for f, n in counts]
            lines.append(f"| {g} | {col} | " + " | ".join(cells) + " |")
    return lines


def _correlation_lines(rep: _Report) -> list[str]:
    corr = [k for k in rep.keys if k.startswith("spearman_rms_vs_")]
    if not corr:
        return []
    lines = ["", "## Spearman rank correlation of the RMS error with each varied input", "",
             "| group | " + " | ".join(k[len("spearman_rms_vs_"):] for k in corr) + " |", "|---|" + "---|" * len(corr)]
    for s in rep.summary:
        lines.append(f"| {s['group']} | " + " | ".join(_fmt(s.get(k, math.nan)) for k in corr) + " |")
    return lines


def _write_markdown(rep: _Report, paths: dict) -> Path:
    lines = [*_header_lines(rep), *_summary_lines(rep), *_failure_lines(rep), *_quartile_lines(rep),
             *_correlation_lines(rep), "", "## Figures", ""]
    for name, path in paths.items():
        if path.suffix == ".png":
            lines.append(f"![{name}]({path.name})")
    return atomic_write(rep.folder / "report.md", "\n".join(lines) + "\n")


def write_report(folder: str | Path, *, x: str | None = None, y: str | None = None, by: str | None = None) -> dict:
    """Write summary.csv, report.md and the figures into ``folder``; returns ``{name: path}``."""
    _use_agg()
    rep = _prepare(Path(folder), x, y, by)
    paths = {"summary": _write_summary(rep)}
    paths.update(_figures(rep))
    paths["report"] = _write_markdown(rep, paths)
    return paths
