"""Analysis of the design: pole-zero data (Fig. 3), Zu and Zd (eqs. 7-8), closed-loop stability.

Conventions: transfer functions are ``(num, den)`` in ascending powers of ``z^-1``.  The *actual*
plant of a phase is the ZOH equivalent of ``1 / (J s^2 + B s + k)``, where ``k`` linearises the
gravity term about an angle: ``k = -m g l cos(theta0)`` in stance (gravity flexes the knee further:
negative stiffness), ``+m g l cos(theta0)`` in swing (restoring), ``0`` when gravity is left out.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from gacpp.core import paper
from gacpp.core.controller import ControllerConfig
from gacpp.core.design import allowance_filter, allowance_numerator, dob_filters, pd_filter, polymul, q_filter
from gacpp.core.models import TABLE2, DiscreteModel, PhaseModel, discretize, phase_models

__all__ = [
    "freqresp",
    "actual_plant",
    "pole_zero_data",
    "zu_zd",
    "zd_over_g",
    "closed_loop_poles",
    "stability_table",
    "analyze",
    "GRAVITY",
]

#: ``m g l`` of each phase [N m] with the paper's human factors (Sec. 4.2).
GRAVITY = {phase: paper.gravity_torque(phase) for phase in ("stance", "swing")}

TF = tuple[tuple[float, ...], tuple[float, ...]]


def freqresp(tf: TF, f_hz, Ts: float) -> np.ndarray:
    """Frequency response of a ``z^-1`` transfer function at frequencies ``f_hz`` [Hz]."""
    num, den = tf
    w = np.exp(-2j * np.pi * np.asarray(f_hz, dtype=float) * Ts)
    return np.polyval(np.asarray(num)[::-1], w) / np.polyval(np.asarray(den)[::-1], w)


def _add(p, q):
    n = max(len(p), len(q))
    return tuple(np.pad(np.asarray(p, float), (0, n - len(p))) + np.pad(np.asarray(q, float), (0, n - len(q))))


def _sub(p, q):
    return _add(p, tuple(-v for v in q))


def actual_plant(J: float, B: float, Ts: float, *, k: float = 0.0, delay_samples: int = 0) -> TF:
    """ZOH equivalent of ``1 / (J s^2 + B s + k)`` with an input delay of ``delay_samples``."""
    num, den, _ = signal.cont2discrete(([1.0], [J, B, k]), Ts, method="zoh")
    num = np.atleast_1d(np.squeeze(num)).astype(float)
    den = np.atleast_1d(np.squeeze(den)).astype(float)
    num = np.concatenate([np.zeros(len(den) - len(num)), num])
    num[np.abs(num) < 1e-14 * np.max(np.abs(num))] = 0.0
    num = np.concatenate([np.zeros(delay_samples), num])
    den = np.concatenate([den, np.zeros(delay_samples)])
    return tuple(num / den[0]), tuple(den / den[0])


def _roots(poly) -> np.ndarray:
    p = np.trim_zeros(np.asarray(poly, dtype=float), "b")
    return np.roots(p) if len(p) > 1 else np.array([])


def pole_zero_data(Ts: float = 1e-3, alpha0: float = -1.0) -> dict:
    """Poles and zeros of ``Gn`` (Fig. 3a) and of ``Ga = Gn + Psi`` (Fig. 3b, and the DC form).

    For each phase, every combination of Table 2's mean/max/min J and B is listed, so the spread
    of the sampling zero with the parameter variation is visible.
    """
    out = {}
    for phase, tab in TABLE2.items():
        rows = []
        for (jn, J), (bn, B) in itertools.product(zip(("mean", "max", "min"), tab["J"]), zip(("mean", "max", "min"), tab["B"])):
            m = discretize(PhaseModel(J, B), Ts)
            row = {"J": J, "B": B, "J_is": jn, "B_is": bn, "poles": [1.0, m.p], "zero_G": m.sampling_zero}
            for form in ("paper", "dc"):
                c1, c0 = allowance_numerator(m, form, alpha0)
                row[f"zero_Ga_{form}"] = -c0 / c1 if c0 else 0.0
            rows.append(row)
        out[phase] = rows
    return out


def _dob(nominal: DiscreteModel, cfg: ControllerConfig, form):
    q = q_filter(cfg.q_cutoff_hz, nominal.Ts, cfg.q_order, cfg.q_rel_degree, cfg.q_discretization)
    return q, dob_filters(nominal, q, form, cfg.alpha0)


def zu_zd(nominal: DiscreteModel, actual: TF, f_hz, cfg: ControllerConfig | None = None, form=None):
    """``Zu`` and ``Zd`` of eqs. (7)-(8) (frozen phase): ``theta = Zu u_c + Zd d``.

    ``Zu = G Ga / ((1 - Q) Gn + Psi + Q G)``, ``Zd = G ((1 - Q) Gn + Psi) / (same)``, with ``G`` the
    actual plant, evaluated from the cancelled realisation of :mod:`gacpp.core.design`.
    """
    cfg = cfg or ControllerConfig()
    Ts = nominal.Ts
    q, _ = _dob(nominal, cfg, form)
    G = freqresp(actual, f_hz, Ts)
    Gn = freqresp((nominal.num, nominal.den), f_hz, Ts)
    Psi = freqresp(allowance_filter(nominal, form, cfg.alpha0), f_hz, Ts)
    Q = freqresp(q, f_hz, Ts)
    den = (1 - Q) * Gn + Psi + Q * G
    return G * (Gn + Psi) / den, G * ((1 - Q) * Gn + Psi) / den


def zd_over_g(nominal: DiscreteModel, f_hz, cfg: ControllerConfig | None = None, form=None, actual: TF | None = None):
    """``|Zd / G|``: the fraction of an input disturbance left at the output (1 = no rejection)."""
    actual = actual if actual is not None else (nominal.num, nominal.den)
    _, zd = zu_zd(nominal, actual, f_hz, cfg, form)
    return np.abs(zd / freqresp(actual, f_hz, nominal.Ts))


def closed_loop_poles(cfg: ControllerConfig, phase: str, actual: TF) -> np.ndarray:
    """Poles of the loop PD + DOB of ``cfg`` frozen in ``phase`` around the plant ``actual``.

    The characteristic polynomial is ``Ap Dth (Du - Nu) + Bp (Cfb Dth + Nth) Du`` with
    ``F_theta = Nth / Dth``, ``F_u = Nu / Du`` (every filter state is a real state of the runtime,
    so no factor is cancelled).  The feedforward is outside the loop and stable by design.
    """
    Bp, Ap = actual
    cfb = pd_filter(cfg.Kp, cfg.Kd, cfg.Ts)
    if cfg.mode == "pd":
        return _roots(_add(Ap, polymul(Bp, cfb)))
    models = phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing, B_swing=cfg.B_swing)
    nominal = models[cfg.nominal if cfg.mode == "dob" else phase]
    form = cfg.allowance if cfg.mode == "gacpp" else None
    _, ((nth, dth), (nu, du)) = _dob(nominal, cfg, form)
    char = _add(polymul(Ap, dth, _sub(du, nu)), polymul(Bp, _add(polymul(cfb, dth), nth), du))
    return _roots(char)


@dataclass
class StabilityRow:
    mode: str
    variant: str
    phase: str
    J: float
    B: float
    plant: str
    max_pole: float

    @property
    def stable(self) -> bool:
        return self.max_pole < 1.0


def _variants():
    yield "pd", ControllerConfig(mode="pd")
    for nominal in ("stance", "swing", "mean"):
        yield f"dob-{nominal}", ControllerConfig(mode="dob", nominal=nominal)
    yield "hybrid", ControllerConfig(mode="hybrid")
    yield "gacpp-paper", ControllerConfig(mode="gacpp", allowance="paper")
    yield "gacpp-dc", ControllerConfig(mode="gacpp", allowance="dc")


def stability_table(
    Ts: float = 1e-3, q_cutoff_hz: float = 45.0, *, gravity: bool = True, theta0: float = 0.0, delay_samples: int = 0
) -> list[StabilityRow]:
    """Largest closed-loop pole magnitude of every variant, per phase, for the nominal plant and
    the four Table-2 (J, B) corners; gravity linearised about ``theta0`` when ``gravity``."""
    rows = []
    for variant, cfg in _variants():
        cfg.Ts, cfg.q_cutoff_hz = Ts, q_cutoff_hz
        for phase, tab in TABLE2.items():
            sign = -1.0 if phase == "stance" else 1.0
            k = sign * GRAVITY[phase] * math.cos(theta0) if gravity else 0.0
            plants = [("nominal", tab["J"][0], tab["B"][0])]
            plants += [(f"J{jn}-B{bn}", J, B) for (jn, J), (bn, B) in itertools.product(zip(("max", "min"), tab["J"][1:]), zip(("max", "min"), tab["B"][1:]))]
            for name, J, B in plants:
                poles = closed_loop_poles(cfg, phase, actual_plant(J, B, Ts, k=k, delay_samples=delay_samples))
                rows.append(StabilityRow(cfg.mode, variant, phase, J, B, name, float(np.max(np.abs(poles)))))
    return rows


def analyze(cfg: ControllerConfig | None = None) -> dict:
    """Summary for ``gacpp analyze``: per phase the sampling zero, the zero of ``Ga`` for each
    allowance form and ``|Zd/G|`` at 0.1 Hz and 10 Hz for each DOB variant (actual = nominal of the
    phase; the conventional DOB on the mean model sees the phase's plant as a mismatch)."""
    cfg = cfg or ControllerConfig()
    models = phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing, B_swing=cfg.B_swing)
    freqs = (0.1, 10.0)
    out = {"Ts": cfg.Ts, "q_cutoff_hz": cfg.q_cutoff_hz, "q_order": cfg.q_order, "q_rel_degree": cfg.q_rel_degree,
           "alpha0": cfg.alpha0, "phases": {}}
    for phase in ("stance", "swing"):
        m = models[phase]
        actual = (m.num, m.den)
        zeros = {}
        for form in ("paper", "dc"):
            c1, c0 = allowance_numerator(m, form, cfg.alpha0)
            zeros[form] = -c0 / c1 if c0 else 0.0
        zd = {}
        for name, nominal, form in (
            ("dob-mean", models["mean"], None),
            ("hybrid", m, None),
            ("gacpp-paper", m, "paper"),
            ("gacpp-dc", m, "dc"),
        ):
            vals = zd_over_g(nominal, freqs, cfg, form, actual=actual)
            zd[name] = {f"{f:g}Hz": float(v) for f, v in zip(freqs, vals)}
        out["phases"][phase] = {
            "J": m.J, "B": m.B, "p": m.p, "b1": m.b1, "b0": m.b0,
            "sampling_zero": m.sampling_zero,
            "b0_over_b1": m.b0 / m.b1,
            "zero_Ga": zeros,
            "zd_over_g": zd,
        }
    return out
