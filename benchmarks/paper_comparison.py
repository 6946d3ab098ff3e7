"""Rebuild the paper's evidence (Sec. 4.3, Figs. 3 and 8-12) in simulation and go past it.

One command writes every file ``docs/reproduction.md`` quotes (``benchmarks/reproduction_doc.py``
then writes the document from them):

    python benchmarks/paper_comparison.py [--out docs] [--engine fmu|inprocess] [--quick]

* ``comparison.csv``: every controller variant on the ``ideal``, ``walkon`` and ``backlash``
  plants (the last with a first-order Q and with the default Q of relative degree 2), three
  seeds of the human disturbance and parameter variation (one for ``ideal``, which has none);
  the paper's variants run with the controller's ``paper`` preset;
* ``ablation.csv``: the walkon plant with one effect switched off at a time, main variants;
* ``sweep_q.csv``, ``sweep_ts.csv``: RMS error and stability against the Q cut-off (10-150 Hz)
  and the sampling period (0.25-2 ms), walkon, seed 1;
* ``alpha0.csv``: the paper's allowance filter with alpha0 from -1 to 0, walkon and backlash;
* ``damping.csv``: the backlash plant's contact damping from 0 to the walkon value;
* ``preview.csv``: the feedforward with the extrapolated and with the exact reference preview;
* ``identification.csv``: per-phase identification by encoder, excitation and transmission;
* ``reproduction.json``: the loop analysis, Fig. 3 and Fig. 10 numbers, chatter bursts, and
  everything above;
* figures: ``fig3_pole_zero``, ``fig8_adaptation``, ``fig9_dob``, ``fig10_switching``,
  ``fig11_hybrid``, ``fig12_gacpp``, ``fig12_gacpp_dc`` (walkon) and ``fig11_hybrid_backlash``,
  ``fig12_gacpp_backlash``, ``fig12_gacpp_dc_backlash`` (backlash, first-order Q),
  ``sweep_q``, ``sweep_ts``, ``comparison``.

The table uses the FMU engine by default (the same trajectories as the in-process engine to
1e-12 rad, a tested property); everything else uses the in-process engine for speed. Nothing
written depends on the machine or the time of the run, so a second run writes the same files.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import signal

from gacpp.core.analysis import analyze, loop_analysis, plant_model, stability_table
from gacpp.core.controller import ControllerConfig, GacppController
from gacpp.core.identify import identify
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.fmu.registry import ensure_built
from gacpp.plants import GaitPattern, KneePlant
from gacpp.plants.config import ARCMIN
from gacpp.study.compare import PAPER_PRESET, VARIANTS, format_table, run_comparison, write_comparison
from gacpp.study.figures import fig3_pole_zero, fig8_adaptation, fig10_switching, fig_sweep, sweep
from gacpp.study.plotting import plot_run

DOB_VARIANTS = ("dob-mean", "hybrid", "gacpp", "gacpp-dc")
ABLATION = ("actuator", "compliance", "quantization", "delay", "variation", "disturbance")
Q1 = ["controller.q_order=1", "controller.q_rel_degree=1"]
#: (scenario, extra sets, setting label) of the main table
TABLE = (
    ("ideal", [], ""),
    ("walkon", [], ""),
    ("backlash", Q1, "Q order 1, rel. degree 1"),
    ("backlash", [], "Q order 3, rel. degree 2"),
)
ALPHA0 = (-1.0, -0.75, -0.5, -0.25, 0.0)
DAMPING = (0.0, 0.05, 0.1, 0.2, 0.5)
#: identification cases: (name, plant sets, dither N m, torque column, tau_delay or "auto")
IDENT = (
    ("walkon, 14 bit, no dither", [], 0.0, "tau", 1),
    ("walkon, 14 bit, dither", [], 10.0, "tau", 1),
    ("walkon, 22 bit, dither", ["plant.encoder_counts=4194304"], 10.0, "tau", 1),
    ("rigid, no lag, 14 bit, dither", ["plant.compliance=false", "plant.actuator=false"], 10.0, "tau", 1),
    ("rigid, no lag, 22 bit, dither", ["plant.compliance=false", "plant.actuator=false",
                                       "plant.encoder_counts=4194304"], 10.0, "tau", 1),
    ("rigid, no lag, 22 bit, dither, no wearer", ["plant.compliance=false", "plant.actuator=false",
                                                  "plant.encoder_counts=4194304", "plant.disturbance=false"],
     10.0, "tau", 1),
    ("same, torque delay ignored", ["plant.compliance=false", "plant.actuator=false",
                                    "plant.encoder_counts=4194304", "plant.disturbance=false"], 10.0, "tau", 0),
    ("same, torque delay estimated", ["plant.compliance=false", "plant.actuator=false",
                                      "plant.encoder_counts=4194304", "plant.disturbance=false"], 10.0, "tau", "auto"),
    ("walkon, 14 bit, no dither, torque delay estimated", [], 0.0, "tau", "auto"),
)
IDENT_FIG8 = 5  # the case drawn as Fig. 8


def _plain(obj):
    """``obj`` as JSON data: numpy scalars as numbers, NaN and infinities as None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.generic,)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _inproc(mode, scenario, duration, sets):
    return simulate_inprocess(make_setup(mode, scenario, duration, sets)).summary


def _write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})


def _mean_over_seeds(mode, scenario, duration, sets, seeds):
    runs = [_inproc(mode, scenario, duration, [*sets, f"plant.seed={s}"]) for s in seeds]
    return {"rms_error_deg": float(np.mean([r["rms_error_deg"] for r in runs])),
            "chatter_index": float(np.mean([r["chatter_index"] for r in runs])),
            "max_phase_chatter": float(np.max([r["max_phase_chatter"] for r in runs])),
            "stable_runs": sum(bool(r["stable"]) for r in runs), "seeds": len(seeds)}


def _bursts(data: dict, Ts: float) -> dict:
    """The chatter of a run's torque per phase (after the first gait cycle): RMS and peak of its
    part above 100 Hz, and where its spectrum peaks."""
    sos = signal.butter(4, 100.0, btype="highpass", fs=1.0 / Ts, output="sos")
    hp = signal.sosfiltfilt(sos, np.asarray(data["tau"], float))
    after = np.asarray(data["time"]) >= 2.0
    stance = np.asarray(data["stance"]) > 0.5
    out = {}
    for ph, mask in (("stance", after & stance), ("swing", after & ~stance)):
        f, pxx = signal.welch(hp[mask], fs=1.0 / Ts, nperseg=512)
        out[ph] = {"rms_nm": float(np.sqrt(np.mean(hp[mask] ** 2))), "peak_nm": float(np.max(np.abs(hp[mask]))),
                   "spectrum_peak_hz": float(f[np.argmax(pxx)])}
    return out


def _time_in_play(variant: str, duration: float) -> float:
    """Fraction of the mid-stance samples (0.2-0.8 s into each stance after the first cycle) at
    which the backlash plant's transmission is inside its play (first-order Q, seed 1)."""
    mode, sets = VARIANTS[variant]
    setup = make_setup(mode, "backlash", duration, [*sets, *Q1, "plant.seed=1"])
    plant, ctrl, pattern = KneePlant(setup.plant), GacppController(setup.controller), GaitPattern(setup.gait)
    half = 0.5 * setup.plant.backlash_arcmin * ARCMIN
    inside = []
    for k in range(setup.n_steps):
        t = k * setup.Ts
        ref, stance = pattern.reference(t)
        plant.step(ctrl.step(ref, plant.theta, stance, pattern.reference(t + 2 * setup.Ts)[0]), stance, setup.Ts)
        if stance and t >= 2.0 and 0.2 <= t % 2.0 <= 0.8:
            inside.append(abs(plant.theta_motor - plant.theta_true) <= half)
    return float(np.mean(inside))


def _identification(duration: float) -> tuple[list[dict], object]:
    rows, fig8 = [], None
    for i, (name, sets, dither, column, delay) in enumerate(IDENT):
        d = simulate_inprocess(make_setup("pd", "walkon", duration, [
            *sets, f"controller.dither_amplitude={dither}", "plant.seed=1"])).data
        res = identify(d["time"], d["theta"], d[column], d["stance"] > 0.5, tau_delay=delay)
        used = res.options["tau_delay"]
        row = {"case": name, "dither_nm": dither, "tau_column": column,
               "tau_delay": f"{used} (estimated, {res.delay.confidence})" if delay == "auto" else used}
        for ph in ("stance", "swing"):
            pe = res.phase(ph)
            errs, errs_b = [], []
            for s in pe.steps:
                if s.valid:
                    inside = (d["time"] >= s.t_start) & (d["time"] <= s.t_end)
                    errs.append(s.J / d["J"][inside].mean() - 1.0)
                    errs_b.append(s.B / d["B"][inside].mean() - 1.0)
            row[f"{ph}_valid"] = pe.n_steps
            row[f"{ph}_identifiable"] = pe.identifiable
            row[f"{ph}_steps"] = len(pe.steps)
            row[f"{ph}_J_mean"] = pe.J_mean
            row[f"{ph}_J_err_pct"] = 100 * float(np.mean(errs)) if errs else math.nan
            row[f"{ph}_J_err_sd_pct"] = 100 * float(np.std(errs)) if errs else math.nan
            row[f"{ph}_B_mean"] = pe.B_mean
            row[f"{ph}_B_err_max_pct"] = 100 * float(np.max(np.abs(errs_b))) if errs_b else math.nan
            row[f"{ph}_cause"] = ("" if pe.identifiable else
                                  f"{pe.reason.split(':')[0]}: {pe.n_steps} of {len(pe.steps)}" if pe.n_steps else
                                  "quantum against motion" if "quantum against motion" in pe.reason else
                                  "model mismatch" if "model mismatch" in pe.reason else pe.reason.split(":")[0])
        rows.append(row)
        if i == IDENT_FIG8:
            fig8 = res
    return rows, fig8


def _loop(q_order: int, q_rel: int, **plant) -> dict:
    res = loop_analysis(ControllerConfig(q_order=q_order, q_rel_degree=q_rel), plant_model("walkon", **plant))
    return {name: {ph: {"near_nyquist": r["near_nyquist"], "slow": r["slow"], "max_modulus": r["max_modulus"],
                        "stable": r["stable"], "h2_noise_to_tau": r["h2_noise_to_tau"],
                        "tau_rms_quantization": r["tau_rms_quantization"], "hf_noise_gain": r["hf_noise_gain"],
                        "hf_noise_gain_hz": r["hf_noise_gain_hz"], "vector_margin": r["vector_margin"]}
                   for ph, r in rows.items()}
            for name, rows in res["variants"].items()} | {"plant": res["plant"]}


def _table(runner, seeds, duration: float, out: Path, figs: Path) -> list[dict]:
    """1. The table: every variant on every plant of TABLE (comparison.csv and its figure)."""
    rows = []
    for scen, extra, setting in TABLE:
        rows += run_comparison(scen, seeds=(1,) if scen == "ideal" else seeds, duration=duration,
                               runner=runner, extra_sets=extra, setting=setting)
    write_comparison(rows, figs, figure=True)
    (figs / "comparison.csv").replace(out / "comparison.csv")
    print(format_table(rows), flush=True)
    return rows


def _ablation(seeds, duration: float) -> list[dict]:
    """2. Ablation: walkon with one effect off at a time."""
    abl = []
    for effect in ("none",) + ABLATION:
        extra = [] if effect == "none" else [f"plant.{effect}=false"]
        for r in run_comparison("walkon", seeds=seeds, duration=duration, variants=list(DOB_VARIANTS),
                                extra_sets=extra, runner=_inproc):
            abl.append({"effect_off": effect, "variant": r["variant"], "rms_error_deg": r["rms_error_deg"],
                        "chatter_index": r["chatter_index"], "stable": r["stable"], "stable_runs": r["stable_runs"]})
    return abl


def _sweeps(quick: bool, duration: float, figs: Path) -> tuple[list[dict], list[dict]]:
    """3. Sweeps of the Q cut-off and of Ts (walkon, seed 1): their rows and figures."""
    q_values = [10, 30, 45, 70, 100, 150] if quick else [10, 20, 30, 45, 60, 80, 100, 120, 150]
    ts_values = [0.25e-3, 0.5e-3, 1e-3, 2e-3] if quick else [0.25e-3, 0.5e-3, 0.75e-3, 1e-3, 1.5e-3, 2e-3]
    columns = ("rms_error_deg", "stable", "chatter_index")
    sq, st = {}, {}
    sweep_rows_q, sweep_rows_ts = [], []
    for name in DOB_VARIANTS:
        mode, sets = VARIANTS[name]
        sq[name] = sweep(q_values, lambda q: _inproc(mode, "walkon", duration,
                                                     [*sets, f"controller.q_cutoff_hz={q}", "plant.seed=1"]))
        # the plant's computation/bus delay stays one sample of the controller's period
        st[name] = sweep(ts_values, lambda ts: _inproc(mode, "walkon", duration,
                                                       [*sets, f"controller.Ts={ts}", f"plant.delay_s={ts}",
                                                        "plant.seed=1"]))
        sweep_rows_q += [{"variant": name, "q_cutoff_hz": r["value"], **{k: r[k] for k in columns}} for r in sq[name]]
        sweep_rows_ts += [{"variant": name, "Ts_ms": r["value"] * 1e3, **{k: r[k] for k in columns}}
                          for r in st[name]]
    fig_sweep(figs / "sweep_q.png", sq, "Q cut-off [Hz]", "walkon plant, seed 1: RMS error against the Q cut-off")
    for rows_ in st.values():
        for r in rows_:
            r["value"] *= 1e3
    fig_sweep(figs / "sweep_ts.png", st, "sampling period Ts [ms]", "walkon plant, seed 1: RMS error against Ts")
    return sweep_rows_q, sweep_rows_ts


def _alpha0_ladder(seeds, duration: float) -> list[dict]:
    """4. The alpha0 ladder of the paper's allowance filter, and the hybrid DOB beside it."""
    ladder = []
    for scen, extra, setting in (("walkon", [], "Q order 3, rel. degree 2"),
                                 ("backlash", Q1, "Q order 1, rel. degree 1"),
                                 ("backlash", [], "Q order 3, rel. degree 2")):
        for a0 in ALPHA0:
            m = _mean_over_seeds("gacpp", scen, duration, [*PAPER_PRESET, *extra, f"controller.alpha0={a0}"], seeds)
            ladder.append({"scenario": scen, "setting": setting, "variant": "gacpp", "alpha0": a0, **m})
        m = _mean_over_seeds("hybrid", scen, duration, [*VARIANTS["hybrid"][1], *extra], seeds)
        ladder.append({"scenario": scen, "setting": setting, "variant": "hybrid", "alpha0": math.nan, **m})
    return ladder


def _damping(seeds, duration: float) -> tuple[list[dict], list[dict]]:
    """5. The contact damping of the backlash plant (the scenario's calibrated value is 0.05), and
    which of its two changes makes the chatter: the play, the light contact damping, or both."""
    damping = []
    for c in DAMPING:
        for name in DOB_VARIANTS:
            mode, sets = VARIANTS[name]
            m = _mean_over_seeds(mode, "backlash", duration, [*sets, *Q1, f"plant.transmission_damping={c}"], seeds)
            damping.append({"transmission_damping": c, "variant": name, **m})
    ingredients = []
    for label, scen, extra in (("no play, damping 0.5 (walkon)", "walkon", []),
                               ("no play, damping 0.05", "walkon", ["plant.transmission_damping=0.05"]),
                               ("3-arcmin play, damping 0.5", "backlash", ["plant.transmission_damping=0.5"]),
                               ("3-arcmin play, damping 0.05 (backlash)", "backlash", [])):
        for name in ("hybrid", "gacpp", "gacpp-dc"):
            mode, sets = VARIANTS[name]
            m = _mean_over_seeds(mode, scen, duration, [*sets, *Q1, *extra], seeds)
            ingredients.append({"plant": label, "variant": name, **m})
    return damping, ingredients


def _preview(seeds, duration: float) -> list[dict]:
    """6. The feedforward's reference preview: extrapolated (the paper preset) or exact."""
    preview = []
    for scen in ("ideal", "walkon"):
        for name in ("hybrid", "gacpp-dc"):
            mode, sets = VARIANTS[name]
            for exact in (False, True):
                s1 = _inproc(mode, scen, duration, [*sets, f"controller.ff_preview={exact}", "plant.seed=1"])
                m = _mean_over_seeds(mode, scen, duration, [*sets, f"controller.ff_preview={exact}"],
                                     (1,) if scen == "ideal" else seeds)
                preview.append({"variant": name, "scenario": scen, "exact_preview": exact,
                                "rms_error_deg_seed1": s1["rms_error_deg"], **m})
    return preview


#: 7. the figures of runs: (file stem, variant, scenario, extra sets)
RUN_FIGURES = (
    ("fig9_dob", "dob-mean", "walkon", []), ("fig11_hybrid", "hybrid", "walkon", []),
    ("fig12_gacpp", "gacpp", "walkon", []), ("fig12_gacpp_dc", "gacpp-dc", "walkon", []),
    ("fig11_hybrid_backlash", "hybrid", "backlash", Q1),
    ("fig12_gacpp_backlash", "gacpp", "backlash", Q1),
    ("fig12_gacpp_dc_backlash", "gacpp-dc", "backlash", Q1),
)


def _run_figures(duration: float, figs: Path) -> tuple[dict, dict]:
    """7. The figures of runs (seed 1, 5 s as in Fig. 12), and the chatter bursts of the backlash
    plant (``duration`` of seed 1); returns the runs by figure and the bursts by variant."""
    runs = {}
    bursts = {}
    for fname, variant, scen, extra in RUN_FIGURES:
        mode, sets = VARIANTS[variant]
        res = simulate_inprocess(make_setup(mode, scen, 5.0, [*sets, *extra, "plant.seed=1"]))
        plot_run(res.data, {**res.summary, "mode": f"{variant} ({scen}{', first-order Q' if extra else ''})"},
                 figs / f"{fname}.png")
        runs[fname] = res
    for variant in ("hybrid", "gacpp", "gacpp-dc"):
        mode, sets = VARIANTS[variant]
        res = simulate_inprocess(make_setup(mode, "backlash", duration, [*sets, *Q1, "plant.seed=1"]))
        bursts[variant] = _bursts(res.data, res.summary["Ts"])
    return runs, bursts


def _fmu_runner():
    """The table's runner on the FMU engine, the FMUs of these sources built first."""
    ensure_built("build")  # the FMUs of these sources, not those of an older build

    def runner(mode, scenario, duration, sets):
        return run_cosimulation(mode=mode, scenario=scenario, duration=duration, sets=sets).summary

    return runner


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

    runner = _fmu_runner() if args.engine == "fmu" else _inproc
    rows = _table(runner, seeds, args.duration, out, figs)
    abl = _ablation(seeds, args.duration)
    _write_csv(out / "ablation.csv", abl)
    sweep_rows_q, sweep_rows_ts = _sweeps(args.quick, args.duration, figs)
    _write_csv(out / "sweep_q.csv", sweep_rows_q)
    _write_csv(out / "sweep_ts.csv", sweep_rows_ts)
    ladder = _alpha0_ladder(seeds, args.duration)
    _write_csv(out / "alpha0.csv", ladder)
    damping, ingredients = _damping(seeds, args.duration)
    _write_csv(out / "damping.csv", damping)
    in_play = {name: _time_in_play(name, args.duration) for name in ("hybrid", "gacpp-dc")}
    preview = _preview(seeds, args.duration)
    _write_csv(out / "preview.csv", preview)
    runs, bursts = _run_figures(args.duration, figs)
    f10 = fig10_switching(figs / "fig10_switching.png", runs["fig11_hybrid"].data["theta_ref"],
                          runs["fig11_hybrid"].data["stance"])
    pz = fig3_pole_zero(figs / "fig3_pole_zero.png")

    # 8. identification by encoder, excitation and transmission; Fig. 8 of the case both phases pass
    ident_rows, fig8 = _identification(20.0 if args.quick else 40.0)
    _write_csv(out / "identification.csv", ident_rows)
    fig8_adaptation(figs / "fig8_adaptation.png", fig8, f"identified J and B per step: {IDENT[IDENT_FIG8][0]}")

    summary = {
        "table": rows, "ablation": abl, "sweep_q": sweep_rows_q, "sweep_ts": sweep_rows_ts, "alpha0": ladder,
        "damping": damping, "ingredients": ingredients, "in_play_mid_stance": in_play, "preview": preview,
        "identification": ident_rows, "ident_fig8_case": IDENT[IDENT_FIG8][0],
        "fig10": f10, "fig3": pz, "analysis": analyze(), "bursts_backlash_q1": bursts,
        "loop_q1": _loop(1, 1), "loop_q2": _loop(3, 2), "loop_q1_soft": _loop(1, 1, transmission_stiffness=1.5e4),
        "stability_delay1": [r.__dict__ | {"stable": r.stable} for r in stability_table(delay_samples=1)],
        "engine": args.engine, "seeds": list(seeds), "duration": args.duration,
    }
    (out / "reproduction.json").write_text(json.dumps(_plain(summary), indent=1) + "\n")
    print(f"wrote {out}/comparison.csv, ablation.csv, sweep_q.csv, sweep_ts.csv, alpha0.csv, damping.csv, preview.csv, "
          f"identification.csv, reproduction.json, figures/ in {time.perf_counter() - t0:.0f} s")
    return 0

if __name__ == "__main__":
    sys.exit(main())
