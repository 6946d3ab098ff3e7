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
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from gacpp.study.sweep import META, read_results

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


def summarize_groups(rows: list[dict], by: str | None, numeric_inputs: list[str]) -> list[dict]:
    from scipy.stats import spearmanr

    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r[by] if by else "all", []).append(r)
    out = []
    for name, rs in groups.items():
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
                x = np.array([_float(r[col]) for r in good])
                y = np.array([_float(r["rms_error_deg"]) for r in good])
                ok = np.isfinite(x) & np.isfinite(y)
                rho = spearmanr(x[ok], y[ok]).statistic if ok.sum() >= 3 and np.ptp(x[ok]) > 0 and np.ptp(y[ok]) > 0 \
                    else math.nan
                row[f"spearman_rms_vs_{col}"] = float(rho)
        out.append(row)
    return out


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


def _pick_axes(meta, rows, numeric, x, y):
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


def write_report(folder: str | Path, *, x: str | None = None, y: str | None = None, by: str | None = None) -> dict:
    """Write summary.csv, report.md and the figures into ``folder``; returns ``{name: path}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker # noqa: F401

    folder = Path(folder)
    meta, cols, rows = load_sweep(folder)
    for name, col in (("--x", x), ("--y", y), ("--by", by)):
        if col is not None and col not in cols:
            raise ValueError(f"{name} {col!r}: no such column in {folder / 'results.csv'}; columns: {', '.join(cols)}")
    inputs = meta.get("inputs", [])
    numeric = [c for c in inputs if _numeric(rows, c)]
    if by is None:
        by = (meta.get("report") or {}).get("by")
        if by not in cols:
            by = "controller.mode" if "controller.mode" in cols else next(
                (c for c in meta.get("varied", []) if c not in numeric), None)
    x, y = _pick_axes(meta, rows, numeric, x, y)
    summary = summarize_groups(rows, by, [c for c in meta.get("varied", []) if c in numeric])
    paths = {}

    # --- summary.csv ------------------------------------------------------------------------------
    keys = list(dict.fromkeys(k for s in summary for k in s))
    p = folder / "summary.csv"
    with open(p, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(keys)
        for s in summary:
            w.writerow([_csv_cell(s.get(k, "")) for k in keys])
    paths["summary"] = p

    groups = [s["group"] for s in summary]
    by_group = {g: [r for r in rows if (r[by] if by else "all") == g] for g in groups}

    # --- stability map ----------------------------------------------------------------------------
    if x and y:
        n = len(groups)
        ncol = math.ceil(math.sqrt(n))
        nrow = math.ceil(n / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + 1.2, 3.9 * nrow), squeeze=False, sharex=True,
                                 sharey=True, layout="constrained")
        rms_all = [_float(r.get("rms_error_deg")) for r in rows if not r["error"]]
        rms_all = [v for v in rms_all if math.isfinite(v) and v > 0]
        norm = None
        if rms_all:
            lo, hi = min(rms_all), max(rms_all)
            norm = matplotlib.colors.LogNorm(lo, hi) if hi > 3 * lo else matplotlib.colors.Normalize(lo, hi)
        sc = None
        for ax, g in zip(axes.flat, groups):
            rs = by_group[g]
            good = [r for r in rs if not r["error"]]
            if good:
                c = [_float(r.get("rms_error_deg", "nan")) for r in good]
                sc = ax.scatter([_float(r[x]) for r in good], [_float(r[y]) for r in good], c=c, cmap="viridis",
                                norm=norm, s=14, linewidths=0, label=f"ok ({len(good)})")
            for reason, (marker, color) in _MARK.items():
                bad = [r for r in rs if _reason(r["error"]) == reason]
                if bad:
                    ax.scatter([_float(r[x]) for r in bad], [_float(r[y]) for r in bad], marker=marker, color=color,
                               s=26, label=f"{reason} ({len(bad)})")
            ax.set_title(f"{by} = {g}" if by else "all runs", fontsize=10)
            ax.legend(fontsize=7, loc="best")
            ax.grid(alpha=0.3)
        for ax in axes.flat[len(groups):]:
            ax.set_visible(False)
        for ax in axes[-1]:
            ax.set_xlabel(x)
        for ax in axes[:, 0]:
            ax.set_ylabel(y)
        if sc is not None:
            fig.colorbar(sc, ax=axes.ravel().tolist(), label="RMS tracking error [deg] (good runs)", shrink=0.9)
        fig.suptitle(f"{meta.get('name', 'sweep')}: stability map ({len(rows)} runs)", fontsize=11)
        p = folder / "sweep_stability.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths["stability map"] = p

    # --- RMS distribution -------------------------------------------------------------------------
    if "rms_error_deg" in cols:
        data = {g: np.array([v for v in (_float(r["rms_error_deg"]) for r in by_group[g] if not r["error"])
                             if math.isfinite(v)]) for g in groups}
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
        ax2.set_xlabel(by or "")
        ax2.grid(alpha=0.3)
        fig.suptitle(f"{meta.get('name', 'sweep')}: RMS error of the good runs per {by or 'sweep'}", fontsize=11)
        fig.tight_layout()
        p = folder / "sweep_rms.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths["rms distribution"] = p

    # --- sensitivity ------------------------------------------------------------------------------
    varied_numeric = [c for c in meta.get("varied", []) if c in numeric]
    if varied_numeric and "rms_error_deg" in cols:
        k = len(varied_numeric)
        ncol = min(k, 3)
        nrow = math.ceil(k / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.3 * ncol, 3.3 * nrow), squeeze=False)
        for ax, col in zip(axes.flat, varied_numeric):
            for g in groups:
                good = [r for r in by_group[g] if not r["error"]]
                ax.scatter([_float(r[col]) for r in good], [_float(r["rms_error_deg"]) for r in good], s=6,
                           alpha=0.6, label=g)
            ax.set_xlabel(col)
            ax.set_ylabel("RMS error [deg]")
            ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(4))
            ys = [v for g in groups for r in by_group[g] if not r["error"]
                  for v in [_float(r["rms_error_deg"])] if math.isfinite(v) and v > 0]
            if ys and max(ys) > 10 * min(ys):
                ax.set_yscale("log")
            ax.grid(alpha=0.3)
        for ax in axes.flat[k:]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7, markerscale=2)
        fig.suptitle(f"{meta.get('name', 'sweep')}: RMS error against each varied input", fontsize=11)
        fig.tight_layout()
        p = folder / "sweep_sensitivity.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths["sensitivity"] = p

    # --- report.md ---------------------------------------------------------------------------------
    spec = meta.get("spec", {})
    lines = [f"# Sweep report: {meta.get('name', 'sweep')}", ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    samp = spec.get("sampling", {})
    lines += [f"- runs in the table: {len(rows)} of {meta.get('runs', '?')}",
              f"- sampling: {samp.get('method')} (seed {samp.get('seed')}), {spec.get('duration')} s per run, "
              f"master {spec.get('master')}",
              f"- varied: {', '.join(meta.get('varied', [])) or '-'}",
              f"- fixed: {', '.join(f'{k} = {v}' for k, v in spec.get('fixed', {}).items()) or '-'}",
              f"- failure thresholds: {', '.join(f'{k} = {v}' for k, v in spec.get('failure', {}).items())}", ""]
    table_keys = ["group", "runs", "ok", "failed", "stable_fraction", "rms_error_deg_mean", "rms_error_deg_median",
                  "rms_error_deg_p95", "rms_error_deg_max", "max_abs_tau_nm_max", "chatter_index_median"]
    table_keys = [k for k in table_keys if k in keys]
    lines += ["## Summary (metrics over the runs without error)", "",
              "| " + " | ".join(table_keys) + " |", "|" + "---|" * len(table_keys)]
    for s in summary:
        lines.append("| " + " | ".join(_fmt(s.get(k, "")) for k in table_keys) + " |")
    fail_keys = [f"failed_{k}" for k in _REASONS[1:] if any(s.get(f"failed_{k}") for s in summary)]
    if fail_keys:
        lines += ["", "Failures by reason:", "", "| group | " + " | ".join(k[7:] for k in fail_keys) + " |",
                  "|---|" + "---|" * len(fail_keys)]
        for s in summary:
            lines.append(f"| {s['group']} | " + " | ".join(str(s.get(k, 0)) for k in fail_keys) + " |")
        reasons = Counter(r["error"] for r in rows if r["error"])
        lines += ["", "Most frequent failure messages:", ""]
        for text, count in reasons.most_common(5):
            lines.append(f"- {count} x `{text[:200]}`")
    varied_numeric = [c for c in meta.get("varied", []) if c in numeric]
    failing = [g for g in groups if any(r["error"] for r in by_group[g])]
    if failing and varied_numeric:
        lines += ["", "## Failed fraction per quarter of each varied input's range", "",
                  "(runs split by the input's quartiles over the whole sweep; Q1 lowest)", "",
                  "| group | input | Q1 | Q2 | Q3 | Q4 |", "|---|---|---|---|---|---|"]
        for g in failing:
            for col in varied_numeric:
                edges = np.quantile([_float(r[col]) for r in rows], [0.25, 0.5, 0.75])
                counts = [[0, 0] for _ in range(4)]
                for r in by_group[g]:
                    q = int(np.searchsorted(edges, _float(r[col]), side="right"))
                    counts[q][0] += bool(r["error"])
                    counts[q][1] += 1
                cells = [f"{f / n:.1%} ({f}/{n})" if n else "-" for f, n in counts]
                lines.append(f"| {g} | {col} | " + " | ".join(cells) + " |")
    corr = [k for k in keys if k.startswith("spearman_rms_vs_")]
    if corr:
        lines += ["", "## Spearman rank correlation of the RMS error with each varied input", "",
                  "| group | " + " | ".join(k[len("spearman_rms_vs_"):] for k in corr) + " |", "|---|" + "---|" * len(corr)]
        for s in summary:
            lines.append(f"| {s['group']} | " + " | ".join(_fmt(s.get(k, math.nan)) for k in corr) + " |")
    lines += ["", "## Figures", ""]
    for name, path in paths.items():
        if path.suffix == ".png":
            lines.append(f"![{name}]({path.name})")
    p = folder / "report.md"
    p.write_text("\n".join(lines) + "\n")
    paths["report"] = p
    return paths
