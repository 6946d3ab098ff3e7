"""Rebuild the paper's evidence (Sec. 4.3, Figs. 3 and 8-12) in simulation and go past it.

One command writes everything ``docs/reproduction.md`` quotes, and the document itself:

    python benchmarks/paper_comparison.py [--out docs] [--engine fmu|inprocess] [--quick]

* ``comparison.csv``: every controller variant on the ``ideal`` and ``walkon`` plants, three seeds
  of the human disturbance and parameter variation (one for ``ideal``, which has no randomness);
* ``ablation.csv``: the walkon plant with one effect switched off at a time, for the main variants;
* ``sweep_q.csv``, ``sweep_ts.csv``: RMS error and stability against the Q cut-off (10-150 Hz) and
  the sampling period (0.25-2 ms) for each DOB variant;
* figures ``figures/fig3_pole_zero.png``, ``fig8_adaptation.png``, ``fig9_dob.png``,
  ``fig11_hybrid.png``, ``fig12_gacpp.png``, ``fig12_gacpp_dc.png``, ``fig10_switching.png``,
  ``sweep_q.png``, ``sweep_ts.png``, ``comparison.png``.

The table uses the FMU engine by default (the same trajectories as the in-process engine to
1e-12 rad, a tested property); the sweeps and the ablation use the in-process engine for speed.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

from gacpp.core.analysis import analyze, stability_table
from gacpp.study.compare import VARIANTS, format_table, run_comparison, write_comparison
from gacpp.study.figures import fig3_pole_zero, fig8_adaptation, fig10_switching, fig_sweep, sweep
from gacpp.core.identify import identify
from gacpp.study.plotting import plot_run
from gacpp.cosim.inprocess import make_setup, simulate_inprocess

DOB_VARIANTS = ("dob-mean", "hybrid", "gacpp", "gacpp-dc")
ABLATION = ("actuator", "compliance", "quantization", "delay", "variation", "disturbance")


def _inproc(mode, scenario, duration, sets):
    return simulate_inprocess(make_setup(mode, scenario, duration, sets)).summary


def _write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs")
    ap.add_argument("--engine", default="fmu", choices=("fmu", "inprocess"))
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="fewer sweep points and seeds (a smoke run)")
    args = ap.parse_args()
    out = Path(args.out)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    seeds = (1,) if args.quick else (1, 2, 3)
    t0 = time.perf_counter()

    runner = _inproc
    if args.engine == "fmu":
        from gacpp.cosim.fmu_engine import run_cosimulation

        def runner(mode, scenario, duration, sets):
            return run_cosimulation(mode=mode, scenario=scenario, duration=duration, sets=sets).summary

    # 1. the table
    rows = []
    for scen in ("ideal", "walkon"):
        rows += run_comparison(scen, seeds=(1,) if scen == "ideal" else seeds, duration=args.duration, runner=runner)
    write_comparison(rows, figs, figure=True)
    (figs / "comparison.csv").replace(out / "comparison.csv")
    print(format_table(rows))

    # 2. ablation: walkon with one effect off at a time
    abl = []
    for effect in ("none",) + ABLATION:
        extra = [] if effect == "none" else [f"plant.{effect}=false"]
        for r in run_comparison("walkon", seeds=seeds, duration=args.duration, variants=list(DOB_VARIANTS),
                                extra_sets=extra, runner=_inproc):
            abl.append({"effect_off": effect, "variant": r["variant"], "rms_error_deg": r["rms_error_deg"],
                        "chatter_index": r["chatter_index"], "stable": r["stable"], "stable_runs": r["stable_runs"]})
    _write_csv(out / "ablation.csv", abl)

    # 3. sweeps (walkon, seed 1)
    q_values = [10, 30, 45, 70, 100, 150] if args.quick else [10, 20, 30, 45, 60, 80, 100, 120, 150]
    ts_values = [0.25e-3, 0.5e-3, 1e-3, 2e-3] if args.quick else [0.25e-3, 0.5e-3, 0.75e-3, 1e-3, 1.5e-3, 2e-3]
    sq, st = {}, {}
    sweep_rows_q, sweep_rows_ts = [], []
    for name in DOB_VARIANTS:
        mode, sets = VARIANTS[name]
        sq[name] = sweep(q_values, lambda q: _inproc(mode, "walkon", args.duration, [*sets, f"controller.q_cutoff_hz={q}", "plant.seed=1"]))
        # the plant's computation/bus delay stays one sample of the controller's period
        st[name] = sweep(ts_values, lambda ts: _inproc(mode, "walkon", args.duration,
                                                      [*sets, f"controller.Ts={ts}", f"plant.delay_s={ts}", "plant.seed=1"]))
        sweep_rows_q += [{"variant": name, "q_cutoff_hz": r["value"], **{k: r[k] for k in ("rms_error_deg", "stable", "chatter_index")}} for r in sq[name]]
        sweep_rows_ts += [{"variant": name, "Ts_ms": r["value"] * 1e3, **{k: r[k] for k in ("rms_error_deg", "stable", "chatter_index")}} for r in st[name]]
    _write_csv(out / "sweep_q.csv", sweep_rows_q)
    _write_csv(out / "sweep_ts.csv", sweep_rows_ts)
    fig_sweep(figs / "sweep_q.png", sq, "Q cut-off [Hz]", "walkon plant, seed 1: RMS error against the Q cut-off")
    for rows_ in st.values():
        for r in rows_:
            r["value"] *= 1e3
    fig_sweep(figs / "sweep_ts.png", st, "sampling period Ts [ms]", "walkon plant, seed 1: RMS error against Ts")

    # 4. figures of runs (walkon, seed 1, 5 s as in Fig. 12)
    runs = {}
    for fname, variant in (("fig9_dob", "dob-mean"), ("fig11_hybrid", "hybrid"), ("fig12_gacpp", "gacpp"),
                           ("fig12_gacpp_dc", "gacpp-dc")):
        mode, sets = VARIANTS[variant]
        res = simulate_inprocess(make_setup(mode, "walkon", 5.0, [*sets, "plant.seed=1"]))
        plot_run(res.data, {**res.summary, "mode": variant}, figs / f"{fname}.png")
        runs[variant] = res
    f10 = fig10_switching(figs / "fig10_switching.png", runs["hybrid"].data["theta_ref"], runs["hybrid"].data["stance"])
    pz = fig3_pole_zero(figs / "fig3_pole_zero.png")

    # 5. Fig. 8: identification on a walkon log of 40 s (20 steps per phase) walked with PD alone,
    #    as the paper identified under feedback control before the DOB experiments
    log = simulate_inprocess(make_setup("pd", "walkon", 40.0, ["plant.seed=1"])).data
    ident = identify(log["time"], log["theta"], log["tau_applied"], log["stance"] > 0.5)
    fig8_adaptation(figs / "fig8_adaptation.png", ident)
    truth = {p: {"J": (float(np.mean(log["J"][(log["stance"] > 0.5) == (p == "stance")])),),
                 "B": (float(np.mean(log["B"][(log["stance"] > 0.5) == (p == "stance")])),)} for p in ("stance", "swing")}

    summary = {
        "table": rows, "ablation": abl, "sweep_q": sweep_rows_q, "sweep_ts": sweep_rows_ts,
        "fig10": f10, "fig3": pz, "analysis": analyze(),
        "identification": {p: {"J_mean": ident.phase(p).J_mean, "B_mean": ident.phase(p).B_mean,
                               "J_min": ident.phase(p).J_min, "J_max": ident.phase(p).J_max,
                               "B_min": ident.phase(p).B_min, "B_max": ident.phase(p).B_max,
                               "n_steps": ident.phase(p).n_steps, "true_J_mean": truth[p]["J"][0],
                               "true_B_mean": truth[p]["B"][0]} for p in ("stance", "swing")},
        "stability_delay1": [r.__dict__ | {"stable": r.stable} for r in stability_table(delay_samples=1)],
        "engine": args.engine, "seeds": list(seeds), "duration": args.duration, "wall_s": time.perf_counter() - t0,
    }
    (out / "reproduction.json").write_text(json.dumps(summary, indent=1, default=float))
    print(f"wrote {out}/comparison.csv, ablation.csv, sweep_q.csv, sweep_ts.csv, reproduction.json, figures/ "
          f"in {summary['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
