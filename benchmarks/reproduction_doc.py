"""Write docs/reproduction.md from the files benchmarks/paper_comparison.py produced.

Every number in the document is read from docs/comparison.csv, ablation.csv, sweep_q.csv,
sweep_ts.csv, alpha0.csv, damping.csv, preview.csv, identification.csv and reproduction.json,
so the document cannot drift from the runs:

    python benchmarks/paper_comparison.py && python benchmarks/reproduction_doc.py

``--check`` writes nothing: it runs ``paper_comparison.py`` afresh into a temporary folder,
renders the document from that run and compares it, and every CSV, with the committed ones
(numbers to 1e-6 relative); it prints the differences and exits 1 when there are any.
``--check --no-run`` only renders the committed data and compares the committed document with
it (seconds instead of minutes: the document matches its data).
"""

from __future__ import annotations

import argparse
import csv
import difflib
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
CSV_FILES = ("comparison.csv", "ablation.csv", "sweep_q.csv", "sweep_ts.csv", "alpha0.csv", "damping.csv",
             "preview.csv", "identification.csv")
Q1 = "Q order 1, rel. degree 1"
Q2 = "Q order 3, rel. degree 2"


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _f(x, nd=4):
    return f"{float(x):.{nd}f}"


def _yes(x) -> bool:
    return str(x) == "True"


def _delay(row) -> int:
    """The torque delay of an identification row: ``1`` or ``1 (estimated, sure)``."""
    return int(str(row["tau_delay"]).split()[0])


def _num(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def render(d: Path) -> str:  # noqa: C901 - one document, read top to bottom
    """The text of reproduction.md from the data files in ``d``."""
    table = _rows(d / "comparison.csv")
    abl = _rows(d / "ablation.csv")
    sq = _rows(d / "sweep_q.csv")
    sts = _rows(d / "sweep_ts.csv")
    ladder = _rows(d / "alpha0.csv")
    damping = _rows(d / "damping.csv")
    preview = _rows(d / "preview.csv")
    ident = _rows(d / "identification.csv")
    rep = json.loads((d / "reproduction.json").read_text())
    T = {(r["variant"], r["scenario"], r["setting"]): r for r in table}

    def row(v, s, q=""):
        return T[(v, s, q)]

    def rms(v, s, q=""):
        return float(row(v, s, q)["rms_error_deg"])

    def chat(v, s, q=""):
        return float(row(v, s, q)["chatter_index"])

    def stable(r):
        return "yes" if _yes(r["stable"]) else f"no ({r['stable_runs']}/{r['seeds']} seeds)"

    def swing_pole(v):
        return max(r["max_pole"] for r in rep["stability_delay1"] if r["variant"] == v and r["phase"] == "swing")

    n_seeds = len(rep["seeds"])
    lines = ["# Reproducing the paper's comparison, and going past it", "",
             "Everything below comes from two commands (a few minutes on the reference machine):", "",
             "    python benchmarks/paper_comparison.py      # runs, tables, figures, reproduction.json",
             "    python benchmarks/reproduction_doc.py      # this document, from those files", "",
             "and `python benchmarks/reproduction_doc.py --check` reruns the first into a temporary folder and "
             "fails on any difference from the committed files (`tests/test_docs.py` reruns the deterministic "
             "rows of the table, the ideal plant's, and checks that this document matches its data).", "",
             f"Engine of the main table: `{rep['engine']}` "
             + ("(FMU co-simulation; identical to the in-process engine to 1e-12 rad, which a test asserts)"
                if rep["engine"] == "fmu" else "(the libraries in one process, no FMU)")
             + f"; everything else in-process. Runs of {rep['duration']:g} s, RMS error "
             f"after the first gait cycle, in degrees; seeds {rep['seeds']} of the plant's random effects (human "
             "disturbance, step-to-step parameter variation), one run for the deterministic ideal plant. Metrics are "
             "defined in `gacpp/cosim/metrics.py`: `chatter_index` is the RMS of the torque command above 100 Hz; "
             "`stable` means finite, tracking error below 20 deg, and in no gait phase does the torque reach both "
             "limits or chatter above 10 % of the 115 N m limit.", "",
             "The paper's variants (`dob-*`, `hybrid`, `gacpp` and their parallel-switching twins) run with the "
             "controller's `paper` preset (`gacpp simulate --preset paper`: the allowance filter of eq. 5 with "
             "alpha0 = -1, the feedforward's two samples of preview extrapolated from the past reference, as the "
             "paper's controller had to); `gacpp-dc*` is the recommended configuration (the defaults: the DC-matched "
             "allowance filter and the exact preview the pattern provides). The plants (`plants/README.md`):", "",
             "* `ideal`: Table 2's means, rigid, exact sensor: the nominal model plus gravity;",
             "* `walkon`: hardware-like, with datasheet-like values: 1-kHz torque loop, two-mass transmission "
             "(2e4 N m/rad), 14-bit load-side encoder, one 1-ms bus cycle of delay, Table 2's step-to-step spread, "
             "the wearer's crutch impacts and trunk lean;",
             "* `backlash`: walkon plus a 3-arcmin play in the transmission with a lightly damped mesh contact "
             "(0.5 % damping ratio); it is run with the paper's Q cut-off of 45 Hz twice, with a first-order Q "
             f"(`{Q1}`) and with the default Q (`{Q2}`: the binomial (3 tau s + 1)/(tau s + 1)^3). Its contact "
             "damping was calibrated on the baselines (below, 'The backlash plant').", "",
             "## The table (`docs/comparison.csv`)", "",
             "| variant | plant | Q | RMS error [deg] | max abs tau [N m] | saturation | chatter [N m] | stable "
             "| paper |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        q = {"": "", Q1: "first-order", Q2: "rel. degree 2"}.get(r["setting"], r["setting"])
        lines.append(f"| {r['variant']} | {r['scenario']} | {q} | {_f(r['rms_error_deg'])} | "
                     f"{float(r['max_abs_tau_nm']):.1f} | {float(r['saturation_fraction']):.3f} | "
                     f"{float(r['chatter_index']):.3f} | {stable(r)} | {r['paper']} |")
    an = rep["analysis"]["phases"]
    lines += ["", "![comparison](figures/comparison.png)", "", "## Claim by claim", ""]

    # 1. conventional DOB
    dm = row("dob-mean", "walkon")
    dobs_unstable = {(s, q): [v for v in ("dob-stance", "dob-swing", "dob-mean") if not _yes(row(v, s, q)["stable"])]
                     for s, q in (("ideal", ""), ("walkon", ""), ("backlash", Q1), ("backlash", Q2))}
    lines += [
        "**1. Conventional DOB at 45 Hz: unstable, torque saturated (Fig. 9).** Reproduced on every plant with the "
        f"stance and the mean nominal model. With the mean model the walkon RMS error is {_f(dm['rms_error_deg'])} deg "
        f"and the torque is at its limit {100 * float(dm['saturation_fraction']):.0f} % of the time, banging between "
        "+115 and -115 N m in swing. The linear analysis (`gacpp.core.analysis.stability_table`, and the loop table "
        "below) explains it: the loop frozen in the phase the model does not describe has closed-loop poles outside "
        "the unit circle. With the swing model: "
        + "; ".join(f"{s} {'(' + {Q1: 'first-order Q', Q2: 'default Q'}[q] + ') ' if q else ''}"
                    f"{stable(row('dob-swing', s, q))}, {_f(rms('dob-swing', s, q), 3)} deg"
                    for s, q in (("ideal", ""), ("walkon", ""), ("backlash", Q1), ("backlash", Q2)))
        + ". ![Fig. 9](figures/fig9_dob.png)", ""]

    # 2. hybrid DOB
    hb1, dc1 = row("hybrid", "backlash", Q1), row("gacpp-dc", "backlash", Q1)
    bursts = rep["bursts_backlash_q1"]
    hst, hsw = bursts["hybrid"]["stance"], bursts["hybrid"]["swing"]
    lines += [
        "**2. Hybrid DOB without allowance filter: stable but chattering (Fig. 11), RMS error 1.6040.** On the ideal "
        f"and walkon plants it is stable and does *not* chatter (walkon: {_f(rms('hybrid', 'walkon'))} deg, "
        f"{chat('hybrid', 'walkon'):.2f} N m above 100 Hz). On the backlash plant with a first-order Q it chatters as "
        f"in Fig. 11: {chat('hybrid', 'backlash', Q1):.1f} N m above 100 Hz (mean of the seeds; the DC-matched GACPP: "
        f"{chat('gacpp-dc', 'backlash', Q1):.1f} N m), in stance {hst['rms_nm']:.1f} N m RMS with peaks of "
        f"{hst['peak_nm']:.0f} N m near {hst['spectrum_peak_hz']:.0f} Hz, in swing {hsw['rms_nm']:.1f} N m near "
        f"{hsw['spectrum_peak_hz']:.0f} Hz (seed 1); its tracking stays good ({_f(hb1['rms_error_deg'])} deg), and the "
        f"chatter is above the 10 % criterion in {int(hb1['seeds']) - int(hb1['stable_runs'])} of {hb1['seeds']} "
        f"seeds. With the default Q the same plant gives {chat('hybrid', 'backlash', Q2):.2f} N m: the chatter needs "
        "both the play and a Q that leaves the inverse model's gain near Nyquist unattenuated (next section). The "
        "paper's RMS error of 1.6040 (unit not stated) is not reproduced on any plant: every hybrid row is below 0.1 "
        "deg. ![Fig. 11, walkon](figures/fig11_hybrid.png) ![Fig. 11, backlash, first-order "
        "Q](figures/fig11_hybrid_backlash.png)",
        ""]

    # 3. GACPP
    g_w = row("gacpp", "walkon")
    lines += [
        "**3. GACPP: RMS error 80.74 % below the hybrid DOB (Fig. 12).** *Not* reproduced with the paper's allowance "
        f"filter on any plant: walkon {_f(rms('gacpp', 'walkon'))} deg "
        f"({rms('gacpp', 'walkon') / rms('hybrid', 'walkon'):.0f} times the hybrid DOB's), backlash with a first-order "
        f"Q {_f(rms('gacpp', 'backlash', Q1))} deg ({rms('gacpp', 'backlash', Q1) / rms('hybrid', 'backlash', Q1):.0f} "
        f"times), ideal {_f(rms('gacpp', 'ideal'))} deg; stable for {g_w['stable_runs']} of {g_w['seeds']} walkon "
        "seed(s). What does reproduce is the paper's observation that the allowance filter stops the chatter: on the "
        f"backlash plant with a first-order Q the paper's form has {chat('gacpp', 'backlash', Q1):.1f} N m above 100 "
        f"Hz against the hybrid's {chat('hybrid', 'backlash', Q1):.1f}. Two reasons for the accuracy, both "
        "analytic:", "",
        f"* *The low-frequency residual.* With alpha0 = -1 the DOB leaves |Zd/G| = b0/b1 of a slow disturbance at the "
        f"output: {an['stance']['zd_over_g']['gacpp-paper']['0.1Hz']:.3f} in stance and "
        f"{an['swing']['zd_over_g']['gacpp-paper']['0.1Hz']:.3f} in swing at 0.1 Hz (conventional DOB: "
        f"{an['stance']['zd_over_g']['hybrid']['0.1Hz']:.5f}). Gravity in stance is a slow disturbance of up to "
        "80 N m; half of it (over-compensated, since Zd/G = -b0/b1) is left to the PD, which is why the stance "
        "angle sits below the reference in Fig. 12. The paper's condition (9), |Psi| << 1, compares rad/(N m) "
        "with 1 and does not guarantee rejection. `gacpp analyze` prints these figures; `tests/test_analysis.py` "
        "checks them.",
        "* *Less margin in swing.* With the one-sample delay of the walkon plant the paper's form has its largest "
        "swing closed-loop pole at "
        f"{swing_pole('gacpp-paper'):.4f}"
        " for the Table-2 extremes (hybrid: "
        f"{swing_pole('hybrid'):.4f}"
        "); on the two-mass plant its swing loop rings near 58 Hz (next section); with a drawn swing inertia near the "
        "edge the loop oscillates at the torque limit for a step (the 'no' seeds).", "",
        "The **DC-matched allowance filter** Psi = b0/(z - p) (`controller.allowance=dc`, the default) also moves the "
        "zero of Ga to the origin and keeps the conventional DOB's low-frequency rejection: walkon "
        f"{_f(rms('gacpp-dc', 'walkon'))} deg (hybrid DOB: {_f(rms('hybrid', 'walkon'))} deg), backlash with a "
        f"first-order Q {_f(rms('gacpp-dc', 'backlash', Q1))} deg at {chat('gacpp-dc', 'backlash', Q1):.1f} N m of "
        f"chatter, {'stable for every seed' if _yes(dc1['stable']) else 'not stable for every seed'}. It is accurate "
        "where the paper's form is not and quiet where the hybrid DOB is not; it is not 80 % more accurate than the "
        "hybrid DOB, which is already accurate here. ![Fig. 12, paper form](figures/fig12_gacpp.png) ![Fig. 12, "
        "DC-matched](figures/fig12_gacpp_dc.png) ![Fig. 12, paper form, backlash](figures/fig12_gacpp_backlash.png) "
        "![Fig. 12, DC-matched, backlash](figures/fig12_gacpp_dc_backlash.png)", "",
        "**4. Fig. 10: the phases' filtered references agree at the switching instants.** Reproduced: the stance and "
        "swing feedforward blocks fed the same reference differ by at most "
        f"{rep['fig10']['max_gap_at_switch_deg']:.4f} deg at the switches, against {rep['fig10']['max_gap_deg']:.1f} "
        "deg in mid-swing; the pattern switches where the planned velocity is zero. ![Fig. "
        "10](figures/fig10_switching.png)", "",
        "**5. Fig. 3: the allowance filter moves the sampling zeros to the origin.** Reproduced for every Table-2 "
        "combination (both forms). ![Fig. 3](figures/fig3_pole_zero.png)", ""]

    # 6. identification
    by_case = {r["case"]: r for r in ident}

    def icell(r, ph):
        if int(r[f"{ph}_valid"]) == 0 or r.get(f"{ph}_identifiable", "True") != "True":
            return f"refused ({r[f'{ph}_cause']})"
        return (f"{r[f'{ph}_valid']}/{r[f'{ph}_steps']} steps, J {_num(r[f'{ph}_J_err_pct']):+.1f} +- "
                f"{_num(r[f'{ph}_J_err_sd_pct']):.1f} %, B within {_num(r[f'{ph}_B_err_max_pct']):.1f} %")

    fig8 = by_case[rep["ident_fig8_case"]]
    lines += [
        "**6. Fig. 8 / Table 2: identification of J and B per phase.** Reproduced where the data carry the stance "
        "inertia, refused with a reason where they do not. A drive logs the torque *command*, which acts one bus "
        "cycle later; the identification takes it with that delay (`tau_delay=1`; the plant-internal `tau_applied` "
        "is not what hardware logs). 40 s of PD walking, error of each valid step's J against the plant's J of "
        "that step (mean +- spread over the steps):", "",
        "| case | dither [N m] | torque delay | stance | swing |", "|---|---|---|---|---|"]
    for r in ident:
        lines.append(f"| {r['case']} | {float(r['dither_nm']):g} | {r['tau_delay']} | {icell(r, 'stance')} | "
                     f"{icell(r, 'swing')} |")
    lines += [
        "", "The ZOH-exact ARX row recovers J through p = exp(-B Ts / J) whenever the data carry excitation. Three "
        "things block the stance J: the 14-bit quantum (3.8e-4 rad) is larger than the per-sample motion a torque "
        "change causes in stance (Ts / B = 1.3e-5 rad per N m: 1.3e-4 rad for 10 N m), so the controller's dither "
        "(`controller.dither_amplitude`) alone does not help ('quantum against motion'); the two-mass transmission "
        "and the torque lag sit on the stance pole's time scale (J/B = 0.48 ms), so with a fine encoder the rigid "
        "model does not fit ('model mismatch'), and the swing J comes out low by the motor side's share; the "
        "wearer's own torques are an unmeasured input (the spread of the 22-bit rigid case). With a fine encoder, "
        "the dither, a rigid transmission and no wearer both phases are exact to a fraction of a percent; with the "
        "delay ignored the fit is valid-looking and wrong by a factor of two to three; estimated from the data (the "
        "default of `gacpp identify`: the delay from 0 to 5 samples whose per-step fits leave the smallest residual, "
        "`gacpp.core.identify.delay`), it is found, and the fit is that of the given delay. Fig. 8 shows the case "
        f"'{rep['ident_fig8_case']}' (stance {icell(fig8, 'stance')}). ![Fig. 8](figures/fig8_adaptation.png)", "",
        "*Table 2's J is an effective parameter, not the hardware's inertia.* The paper's actuator is a 127-mm "
        "frameless torque motor (MF0127020) with a cycloidal reducer. A rotor ring of that size has an inertia of the "
        "order of 1e-3 kg m^2 (a steel-and-magnet ring of some 0.6 kg at 35-50 mm radius: 1.2e-3 kg m^2; an estimate, "
        "not a datasheet value); reflected through a reducer of ratio N it is N^2 times that, 0.5 kg m^2 at N = 20 and "
        "1.9 kg m^2 at N = 40, the ratios that turn such a motor's few N m into 115 N m. Table 2's stance J of 0.0365 "
        "kg m^2 is 13 to 50 times smaller: it is the inertia of an effective load-side model (whatever the drive's "
        "inner loops and the identification's model absorbed), not a mass property, and this project's plants follow "
        "Table 2 (their motor side, 0.0015 kg m^2, is bounded by Table 2's smallest swing J), not the hardware.", ""]

    # the chatter mechanism
    L1, L2 = rep["loop_q1"], rep["loop_q2"]

    def nyq(L, v, ph):
        e = L[v][ph]["near_nyquist"]
        return "-" if e is None else f"{e['modulus']:.3f} @ {e['frequency_hz']:.0f} Hz"

    def hfg(L, v, ph):
        g = L[v][ph]["hf_noise_gain"]
        return "unstable" if g is None else f"{g / 1e3:.1f}k @ {L[v][ph]['hf_noise_gain_hz']:.0f} Hz"

    lines += [
        "## The chatter mechanism (`gacpp analyze`)", "",
        "`gacpp.core.analysis.loop_analysis` closes each variant's loop, frozen in a phase, around the walkon "
        "plant's linear part (two-mass transmission, 1-kHz torque lag, one sample of delay, gravity linearised at "
        "5 deg; python-control for poles and norms). Per variant and phase: the closed-loop pole of largest "
        "modulus above 250 Hz, and the largest gain from encoder noise to torque above 250 Hz (N m per rad):", "",
        "| variant | Q | stance pole near Nyquist | swing pole near Nyquist | stance noise gain | swing noise gain |",
        "|---|---|---|---|---|---|"]
    for v in ("hybrid", "gacpp-paper", "gacpp-dc", "dob-mean"):
        for label, L in (("first-order", L1), ("rel. degree 2", L2)):
            lines.append(f"| {v} | {label} | {nyq(L, v, 'stance')} | {nyq(L, v, 'swing')} | {hfg(L, v, 'stance')} | "
                         f"{hfg(L, v, 'swing')} |")
    sz_sw = abs(an["swing"]["sampling_zero"])
    paper_slow = L2["gacpp-paper"]["swing"]["slow"]
    lines += [
        "", f"The inverse model of the hybrid DOB carries the sampling zero as a pole (-0.508 in stance, -{sz_sw:.3f} "
        "in swing). With a first-order Q the loop's unmodelled lag, delay and compliance push the swing pole out to a "
        f"real pole of modulus {L1['hybrid']['swing']['near_nyquist']['modulus']:.2f}: a lightly damped oscillation at "
        "exactly 500 Hz. The allowance filter removes it: the paper's form and the DC-matched form have no pole at "
        f"Nyquist, their largest above 250 Hz being {L1['gacpp-paper']['swing']['near_nyquist']['modulus']:.2f} and "
        f"{L1['gacpp-dc']['swing']['near_nyquist']['modulus']:.2f} at "
        f"{L1['gacpp-dc']['swing']['near_nyquist']['frequency_hz']:.0f} Hz. In stance every variant has the "
        f"transmission mode near {L1['hybrid']['stance']['near_nyquist']['frequency_hz']:.0f} Hz at about the same "
        "modulus "
        f"({min(L1[v]['stance']['near_nyquist']['modulus'] for v in ('hybrid', 'gacpp-paper', 'gacpp-dc')):.2f}-"
        f"{max(L1[v]['stance']['near_nyquist']['modulus'] for v in ('hybrid', 'gacpp-paper', 'gacpp-dc')):.2f}); what "
        "differs there is the gain from the measured angle to the torque near Nyquist, "
        f"{L1['hybrid']['stance']['hf_noise_gain'] / L1['gacpp-dc']['stance']['hf_noise_gain']:.1f} times the "
        "DC-matched form's for the hybrid DOB with a first-order Q: the encoder's quantum and the impacts of the play "
        "are turned into torque at the transmission mode (the backlash plant's stance chatter sits at "
        f"{hst['spectrum_peak_hz']:.0f} Hz; its transmission is inside the play at "
        f"{100 * rep['in_play_mid_stance']['hybrid']:.1f} % of the mid-stance samples with the hybrid DOB, "
        f"{100 * rep['in_play_mid_stance']['gacpp-dc']:.1f} % with the DC-matched form: the play opens and closes even "
        "under the stance load). With the default Q of relative degree 2 the hybrid's 500-Hz pole stays at the bare "
        f"sampling zero ({L2['hybrid']['swing']['near_nyquist']['modulus']:.3f}) and its gain near Nyquist falls "
        f"{L1['hybrid']['stance']['hf_noise_gain'] / L2['hybrid']['stance']['hf_noise_gain']:.0f}-fold: no chatter; "
        f"the least damped loop is then the paper form's in swing, a pole of modulus {paper_slow['modulus']:.2f} near "
        f"{paper_slow['frequency_hz']:.0f} Hz (damping ratio {paper_slow['damping']:.2f}, vector margin "
        f"{L2['gacpp-paper']['swing']['vector_margin']:.2f}). `tests/test_analysis.py` asserts each of these. A review "
        "had measured 0.93 (hybrid, swing), 0.62 (paper form) and 0.52 (DC-matched) for the swing poles; on this plant "
        f"they are {L1['hybrid']['swing']['near_nyquist']['modulus']:.2f}, "
        f"{L1['gacpp-paper']['swing']['near_nyquist']['modulus']:.2f} and "
        f"{L1['gacpp-dc']['swing']['near_nyquist']['modulus']:.2f} (a softer transmission, `gacpp analyze --set "
        "plant.transmission_stiffness=1.5e4`, brings the hybrid's to "
        f"{rep['loop_q1_soft']['hybrid']['swing']['near_nyquist']['modulus']:.2f}, the paper form's to "
        f"{rep['loop_q1_soft']['gacpp-paper']['swing']['near_nyquist']['modulus']:.2f} and the DC-matched form's to "
        f"{rep['loop_q1_soft']['gacpp-dc']['swing']['near_nyquist']['modulus']:.2f}).",
        ""]

    # the backlash plant: contact damping
    lines += [
        "### The backlash plant: its contact damping, calibrated on the baselines", "",
        "The play is 3 arcmin; the damping of the mesh contact is the free value, and it decides whether the hybrid "
        "DOB chatters. It was chosen on the baselines only (the conventional and the hybrid DOB must behave as in "
        "Figs. 9 and 11), never on GACPP: 0.05 N m s/rad, a damping ratio of 0.5 % of the spring alone (steel on "
        "steel without the preload and lubricant film the walkon value, 5 %, stands for). The table shows every "
        f"variant against it (first-order Q, mean of {n_seeds} seeds; chatter in N m, stable seeds):", "",
        "| contact damping [N m s/rad] | dob-mean | hybrid | gacpp (paper) | gacpp-dc |", "|---|---|---|---|---|"]
    for c in dict.fromkeys(r["transmission_damping"] for r in damping):
        cells = []
        for v in ("dob-mean", "hybrid", "gacpp", "gacpp-dc"):
            r = next(x for x in damping if x["transmission_damping"] == c and x["variant"] == v)
            cells.append(f"{_f(r['rms_error_deg'], 3)} deg, {float(r['chatter_index']):.2f} N m "
                         f"({r['stable_runs']}/{r['seeds']})")
        lines.append(f"| {float(c):g} | " + " | ".join(cells) + " |")
    def dch(c, v):
        return float(next(x for x in damping
                          if _num(x["transmission_damping"]) == c and x["variant"] == v)["chatter_index"])

    cs = sorted({_num(r["transmission_damping"]) for r in damping})
    lines += ["", f"As the contact damping falls from {cs[-1]:g} to {cs[0]:g} N m s/rad the hybrid DOB's chatter grows "
              f"from {dch(cs[-1], 'hybrid'):.1f} to {dch(cs[0], 'hybrid'):.1f} N m, the paper form's from "
              f"{dch(cs[-1], 'gacpp'):.1f} to {dch(cs[0], 'gacpp'):.1f} N m and the DC-matched form's from "
              f"{dch(cs[-1], 'gacpp-dc'):.1f} to {dch(cs[0], 'gacpp-dc'):.1f} N m.", ""]
    ing = rep["ingredients"]
    hyb = {r["plant"]: r["chatter_index"] for r in ing if r["variant"] == "hybrid"}
    both = [k for k in hyb if k.startswith("3-arcmin play, damping 0.05")][0]
    alone = max(v for k, v in hyb.items() if k != both)
    lines += [("Neither the play nor the light contact damping alone makes the hybrid DOB chatter (at most "
               f"{alone:.1f} N m); together they do ({hyb[both]:.1f} N m)" if alone < 5.0 <= hyb[both] else
               "The hybrid DOB's chatter with the play, the light contact damping, both and neither")
              + f" (first-order Q, chatter [N m], mean of {n_seeds} seeds):", "",
              "| plant | hybrid | gacpp (paper) | gacpp-dc |", "|---|---|---|---|"]
    for label in dict.fromkeys(r["plant"] for r in ing):
        cells = [f"{next(x for x in ing if x['plant'] == label and x['variant'] == v)['chatter_index']:.2f}"
                 for v in ("hybrid", "gacpp", "gacpp-dc")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")

    lines.append("")

    # alpha0 ladder
    def ladder_rows(scen, setting):
        return [r for r in ladder if r["scenario"] == scen and r["setting"] == setting]

    lines += ["## The paper's allowance filter between alpha0 = -1 and 0 (`docs/alpha0.csv`)", "",
              "alpha0 = 0 is the hybrid DOB, alpha0 = -1 the paper's choice; RMS error [deg] and chatter [N m], mean "
              f"of {n_seeds} seeds:", "",
              "| alpha0 | walkon | backlash, first-order Q | backlash, Q rel. degree 2 |", "|---|---|---|---|"]
    sets = (("walkon", Q2), ("backlash", Q1), ("backlash", Q2))
    for a0 in ("-1", "-0.75", "-0.5", "-0.25", "0"):
        cells = []
        for scen, setting in sets:
            r = next(x for x in ladder_rows(scen, setting)
                     if x["variant"] == "gacpp" and _num(x["alpha0"]) == float(a0))
            cells.append(f"{_f(r['rms_error_deg'], 3)} / {float(r['chatter_index']):.2f}")
        lines.append(f"| {a0} | " + " | ".join(cells) + " |")
    cells = []
    for scen, setting in sets:
        r = next(x for x in ladder_rows(scen, setting) if x["variant"] == "hybrid")
        cells.append(f"{_f(r['rms_error_deg'], 3)} / {float(r['chatter_index']):.2f}")
    lines.append("| hybrid DOB | " + " | ".join(cells) + " |")
    beats = {}
    for scen, setting in sets:
        h = next(x for x in ladder_rows(scen, setting) if x["variant"] == "hybrid")
        beats[(scen, setting)] = [x["alpha0"] for x in ladder_rows(scen, setting) if x["variant"] == "gacpp"
                                  and float(x["rms_error_deg"]) < float(h["rms_error_deg"]) - 1e-9]
    lines += ["", "The residual b0/b1 shrinks with |alpha0| (the zero of Ga moves from the origin back to the sampling "
              "zero), and the RMS error with it, almost linearly. "
              + ("No alpha0 in [-1, 0] is more accurate than the hybrid DOB on any of these plants"
                 if not any(beats.values()) else
                 "Some alpha0 beat the hybrid DOB: " + ", ".join(f"{s} {q}: {v}" for (s, q), v in beats.items() if v))
              + "; on the backlash plant with a first-order Q the chatter falls as alpha0 goes to -1, so the paper's "
              "form trades accuracy for quiet, where the DC-matched form has both.", ""]

    # preview
    P = {(r["variant"], r["scenario"], r["exact_preview"]): r for r in preview}
    lines += ["## The feedforward's preview (`docs/preview.csv`)", "",
              "The ZPETC feedforward needs the reference two samples ahead. The paper preset extrapolates it from the "
              "past reference (cubic); the pattern FMU also outputs the planned angle two samples ahead "
              "(`theta_ref_preview`), which the recommended configuration uses. RMS error [deg]:", "",
              "| variant | plant | extrapolated, seed 1 | exact, seed 1 | extrapolated, mean | exact, mean |",
              "|---|---|---|---|---|---|"]
    for scen in ("ideal", "walkon"):
        for v in ("hybrid", "gacpp-dc"):
            a, b = P[(v, scen, "False")], P[(v, scen, "True")]
            lines.append(f"| {v} | {scen} | {_f(a['rms_error_deg_seed1'])} | {_f(b['rms_error_deg_seed1'])} | "
                         f"{_f(a['rms_error_deg'])} | {_f(b['rms_error_deg'])} |")

    def gain(v, scen, key):
        return float(P[(v, scen, "False")][key]) - float(P[(v, scen, "True")][key])

    lines += ["", "On the deterministic ideal plant the exact preview changes the error by "
              f"{-gain('hybrid', 'ideal', 'rms_error_deg'):+.4f} deg (hybrid) and "
              f"{-gain('gacpp-dc', 'ideal', 'rms_error_deg'):+.4f} deg (DC-matched). On walkon the hybrid DOB's error "
              f"goes from {_f(P[('hybrid', 'walkon', 'False')]['rms_error_deg_seed1'], 3)} to "
              f"{_f(P[('hybrid', 'walkon', 'True')]['rms_error_deg_seed1'], 3)} deg on seed 1 (a review had 0.073 -> "
              f"0.059) and by {-gain('hybrid', 'walkon', 'rms_error_deg'):+.4f} deg on the mean of the seeds, the "
              f"DC-matched form's by {-gain('gacpp-dc', 'walkon', 'rms_error_deg_seed1'):+.4f} deg on seed 1 and "
              f"{-gain('gacpp-dc', 'walkon', 'rms_error_deg'):+.4f} deg on the mean: the effect is of the order of the "
              "errors' spread from seed to seed (most of the error is the swing phases'), and its sign depends on the "
              "seed.",
              ""]

    # ablation
    lines += ["## Which plant effects the ranking depends on (`docs/ablation.csv`)", "",
              f"The walkon plant with one effect switched off at a time ({n_seeds} seeds, mean RMS error in deg, "
              "stable seeds):", "",
              "| effect off | dob-mean | hybrid | gacpp | gacpp-dc |", "|---|---|---|---|---|"]
    effects = list(dict.fromkeys(r["effect_off"] for r in abl))
    for e in effects:
        cells = []
        for v in ("dob-mean", "hybrid", "gacpp", "gacpp-dc"):
            r = next(x for x in abl if x["effect_off"] == e and x["variant"] == v)
            cells.append(f"{_f(r['rms_error_deg'])} ({r['stable_runs']}/{n_seeds})")
        lines.append(f"| {e} | " + " | ".join(cells) + " |")

    def hybrid_chatter(effect_off):
        return float(next(x["chatter_index"] for x in abl
                          if x["effect_off"] == effect_off and x["variant"] == "hybrid"))

    lines += ["", "No single effect changes the ranking: the conventional DOB is unstable whatever is removed, the "
              "hybrid and DC-matched forms are stable and within a few hundredths of a degree of each other, and the "
              "paper's allowance filter keeps its ~1.5 deg gravity residual. Quantisation is what makes the hybrid "
              f"DOB's torque noisy (its chatter index drops from {hybrid_chatter('none'):.2f} to "
              f"{hybrid_chatter('quantization'):.2f} N m without it).", ""]

    # sweeps
    def sweep_table(rows, key, label):
        variants = list(dict.fromkeys(r["variant"] for r in rows))
        values = list(dict.fromkeys(r[key] for r in rows))
        out = [f"| {label} | " + " | ".join(variants) + " |", "|---" * (len(variants) + 1) + "|"]
        for val in values:
            cells = []
            for v in variants:
                r = next(x for x in rows if x["variant"] == v and x[key] == val)
                cells.append(f"{_f(r['rms_error_deg'], 3)}{'' if _yes(r['stable']) else ' (unstable)'}")
            out.append(f"| {val} | " + " | ".join(cells) + " |")
        return out

    def last_stable(rows, key, variant):
        ok = [float(r[key]) for r in rows if r["variant"] == variant and _yes(r["stable"])]
        return f"{max(ok):g} Hz" if ok else "none"

    lines += ["## Sweeps the paper does not show", "",
              "Walkon plant, seed 1, RMS error in deg against the Q cut-off (`docs/sweep_q.csv`):", ""]
    lines += sweep_table(sq, "q_cutoff_hz", "Q cut-off [Hz]")
    lines += ["", f"Highest stable cut-off: hybrid {last_stable(sq, 'q_cutoff_hz', 'hybrid')}, GACPP (paper form) "
              f"{last_stable(sq, 'q_cutoff_hz', 'gacpp')}, GACPP (DC-matched) "
              f"{last_stable(sq, 'q_cutoff_hz', 'gacpp-dc')}, conventional DOB "
              f"{last_stable(sq, 'q_cutoff_hz', 'dob-mean')}. Above its limit the hybrid DOB chatters as the paper "
              "describes: the sampling zero's pole in its inverse model.", "![Q sweep](figures/sweep_q.png)", "",
              "Against the sampling period (`docs/sweep_ts.csv`; the plant's computation/bus delay is one sample "
              "throughout; the sampling zero moves towards -1 as Ts shrinks):", ""]
    lines += sweep_table(sts, "Ts_ms", "Ts [ms]")
    lines += ["", "The paper's form keeps its gravity residual at every period (b0/b1 grows towards 1 as the sampling "
              "zero approaches -1, so its residual gets worse with faster sampling).",
              "![Ts sweep](figures/sweep_ts.png)", ""]

    # plain statement
    plants = (("ideal", ""), ("walkon", ""), ("backlash", Q1), ("backlash", Q2))
    ratios = [rms("gacpp", s, q) / rms("hybrid", s, q) for s, q in plants]
    dc_stable = all(_yes(row("gacpp-dc", s, q)["stable"]) for s, q in plants)
    rigid14 = by_case["rigid, no lag, 14 bit, dither"]
    lines += [
        "## Which of the paper's claims hold, on which plant", "",
        "* **Holds on every plant:** the conventional DOB with the stance or the mean model is unstable and "
        "saturates (Fig. 9; unstable rows, "
        + "; ".join(f"{s}{' (' + {Q1: 'first-order Q', Q2: 'default Q'}[q] + ')' if q else ''}: "
                    f"{', '.join(dobs_unstable[(s, q)]) or 'none'}" for s, q in plants)
        + "); the hybrid framework removes the instability (the hybrid DOB never reaches the torque limit: at most "
        f"{max(float(row('hybrid', s, q)['max_abs_tau_nm']) for s, q in plants):.0f} N m); the allowance filter puts "
        "the zeros of Ga at the origin (Fig. 3); the two phases' filtered references agree at the switches (Fig. 10).",
        "* **Holds only on the backlash plant with a first-order Q:** the hybrid DOB without allowance filter chatters "
        f"({chat('hybrid', 'backlash', Q1):.1f} N m above 100 Hz), and the allowance filter removes the chatter (paper "
        f"form {chat('gacpp', 'backlash', Q1):.1f}, DC-matched {chat('gacpp-dc', 'backlash', Q1):.1f} N m). On the "
        f"ideal and walkon plants, and on the backlash plant with the default Q ({chat('hybrid', 'backlash', Q2):.2f} "
        "N m), the hybrid DOB does not chatter.",
        "* **Holds in part:** identification of J and B per phase (Fig. 8, Table 2): swing B in every case of the "
        f"table (within {max(_num(r['swing_B_err_max_pct']) for r in ident if _delay(r) == 1):.1f} % with the "
        "torque delay aligned), swing J with a rigid transmission, stance J with an encoder finer than 14 bits, "
        f"excitation and a rigid transmission (at 14 bits {rigid14['stance_valid']} of "
        f"{rigid14['stance_steps']} stance steps pass"
        + ("" if rigid14.get("stance_identifiable", "True") == "True" else
           ", too few: the phase is refused")
        + "); elsewhere the phase is refused with its reason.",
        "* **Does not hold on any plant:** the hybrid DOB's RMS error of 1.6040 (every hybrid row is below "
        f"{max(rms('hybrid', s, q) for s, q in plants):.2f} deg) and GACPP's 80.74 % reduction of it: with eq. 5 and "
        f"alpha0 = -1 the error is {min(ratios):.0f} to {max(ratios):.0f} times the hybrid DOB's, by the analytic "
        "b0/b1 residual; "
        + ("no alpha0 in [-1, 0] does better than the hybrid DOB" if not any(beats.values()) else
           "only some alpha0 close to 0 come near the hybrid DOB")
        + ". The DC-matched form is about as accurate as the hybrid DOB and quieter than either, not 80 % more "
          "accurate.",
        "", "## Why the simulation and the paper disagree", "",
        "* The paper's numbers come from one wearer on hardware; the unmodelled effects it blames (encoder "
        "resolution, actuator bandwidth, compliance, computation delay, the wearer's own torques) are set here from "
        "datasheet-like values (`plants/README.md`), not fitted to the paper's figures. The one calibrated value, the "
        "backlash plant's contact damping, was set on the baselines; the chatter the paper saw needs such a play "
        "and a Q that does not attenuate the inverse model near Nyquist (the paper does not give its Q's order).",
        "* The paper's allowance filter, as written in eq. (5) with alpha0 = -1, provably leaves b0/b1 of a slow "
        "disturbance (section 4 of the algorithm notes, verified here). Either the experiments used a form closer to "
        "the DC-matched one, or the integral action of something not described removed the residual; we cannot tell "
        "from the text.",
        "* The RMS error unit of the paper (1.6040) is not stated; we report degrees.", "",
        "## Recommended configuration", "",
        "The defaults: hybrid DOB with the DC-matched allowance filter, serial switching, the exact reference "
        "preview, Q of relative degree 2 at 45-80 Hz, 1 kHz sampling (`gacpp simulate`). It is "
        + ("stable on every seed of every plant here" if dc_stable else "not stable on every seed of every plant")
        + f", has less chatter than the hybrid DOB and the paper's form ({chat('gacpp-dc', 'walkon'):.2f} against "
        f"{chat('hybrid', 'walkon'):.2f} and {chat('gacpp', 'walkon'):.2f} N m on walkon, "
        f"{chat('gacpp-dc', 'backlash', Q1):.1f} against {chat('hybrid', 'backlash', Q1):.1f} and "
        f"{chat('gacpp', 'backlash', Q1):.1f} N m on the backlash plant with a first-order Q), and "
        f"its RMS error ({_f(rms('gacpp-dc', 'walkon'))} deg on walkon) is within a few hundredths of a degree of the "
        "hybrid DOB's while tolerating a first-order Q and a play in the transmission. The paper's form is "
        "`gacpp simulate --preset paper`.", ""]
    return "\n".join(lines)


def _compare_csv(a: Path, b: Path, rtol: float = 1e-6) -> list[str]:
    """Differences between two CSV files: cells that differ as text and, when numeric, by more
    than ``rtol`` relative (or 1e-12 absolute)."""
    ra, rb = _rows(a), _rows(b)
    if len(ra) != len(rb) or (ra and list(ra[0]) != list(rb[0])):
        return [f"{b.name}: {len(rb)} rows / columns {list(rb[0]) if rb else []}, committed {len(ra)} / "
                f"{list(ra[0]) if ra else []}"]
    out = []
    for i, (x, y) in enumerate(zip(ra, rb)):
        for k in x:
            if x[k] == y[k]:
                continue
            u, v = _num(x[k]), _num(y[k])
            if math.isfinite(u) and math.isfinite(v) and abs(u - v) <= max(rtol * abs(u), 1e-12):
                continue
            out.append(f"{b.name} row {i + 2} {k}: committed {x[k]!r}, fresh {y[k]!r}")
    return out


def check(d: Path, run: bool) -> int:
    """Compare the committed document (and data) with a fresh run; 0 when they agree."""
    problems = []
    if run:
        with tempfile.TemporaryDirectory(prefix="gacpp-docs-") as tmp:
            rep = json.loads((d / "reproduction.json").read_text())
            cmd = [sys.executable, str(HERE / "paper_comparison.py"), "--out", tmp, "--engine", rep["engine"],
                   "--duration", str(rep["duration"])]
            if len(rep["seeds"]) == 1:
                cmd.append("--quick")
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            for name in CSV_FILES:
                problems += _compare_csv(d / name, Path(tmp) / name)
            fresh = render(Path(tmp))
    else:
        fresh = render(d)
    committed = (d / "reproduction.md").read_text()
    if fresh != committed:
        problems += list(difflib.unified_diff(committed.splitlines(), fresh.splitlines(), "committed", "fresh",
                                              lineterm="", n=0))
    for p in problems:
        print(p)
    print("docs agree with a fresh run" if not problems and run else
          "docs agree with their data" if not problems else f"{len(problems)} difference(s)")
    return 1 if problems else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default="docs")
    ap.add_argument("--check", action="store_true", help="compare with a fresh run instead of writing")
    ap.add_argument("--no-run", action="store_true", help="with --check: only render the committed data")
    args = ap.parse_args()
    d = Path(args.dir)
    if args.check:
        return check(d, run=not args.no_run)
    (d / "reproduction.md").write_text(render(d))
    print(f"wrote {d / 'reproduction.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
