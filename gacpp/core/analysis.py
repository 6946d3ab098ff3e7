"""Analysis of the design: pole-zero data (Fig. 3), Zu and Zd (eqs. 7-8), closed-loop stability,
and the loop of every controller variant around a linear two-inertia knee (:func:`loop_analysis`).

Conventions: transfer functions are ``(num, den)`` in ascending powers of ``z^-1``.  The *actual*
plant of a phase is the ZOH equivalent of ``1 / (J s^2 + B s + k)``, where ``k`` linearises the
gravity term about an angle: ``k = -m g l cos(theta0)`` in stance (gravity flexes the knee further:
negative stiffness), ``+m g l cos(theta0)`` in swing (restoring), ``0`` when gravity is left out.

Loop analysis (``gacpp analyze``)
--------------------------------
:class:`PlantModel` is the linear part of the simulated knee: the two-mass transmission (motor
side ``J_m``, spring ``k``, damper ``c``, load side ``J - J_m`` with ``B`` and the linearised
gravity), the first-order torque lag and an input delay of whole samples, ZOH-discretised; by
default the ``walkon`` plant's values (backlash, friction and quantisation are not linear: the
encoder's quantum enters as the noise of :func:`loop_analysis`'s H2 gain). Every variant's loop,
frozen in a phase, is closed with python-control (``control.feedback``) with the filters the
controller runs (:func:`gacpp.core.controller.feedback_filters`, ``loop_delay`` included); per
variant and phase it reports the closed-loop pole of largest modulus near the Nyquist frequency
(at least ``near_nyquist`` of it) and its frequency and damping, the largest pole below 100 Hz, the H2 gain
from encoder noise to torque (``control.norm``: the torque RMS per rad RMS of white noise on the
measured angle; times ``q / sqrt(12)`` the torque RMS a quantum ``q`` causes), the largest gain
of that transfer near Nyquist and where it is, and the loop's phase margin and vector margin
(``control.stability_margins``). Chatter needs both: a lightly damped pole near Nyquist rings,
and a high noise gain near Nyquist turns the encoder's quantum and the impacts of backlash into
torque at those frequencies. The same loops over a grid of nominal / true J and B ratios, and
what an adaptive nominal's guards reach, are :mod:`gacpp.core.robustness`.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import warnings
from dataclasses import dataclass

import control
import numpy as np
from scipy import linalg, signal

from gacpp.core import paper
from gacpp.core.controller import ControllerConfig, feedback_filters
from gacpp.core.design import allowance_filter, allowance_numerator, pd_filter, polymul, q_filter
from gacpp.core.models import TABLE2, DiscreteModel, PhaseModel, check_sampling_period, discretize, phase_models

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
    "PlantModel",
    "PLANT_MODELS",
    "plant_model",
    "two_inertia_plant",
    "LOOP_VARIANTS",
    "loop_analysis",
    "format_loop_analysis",
    "format_analysis",
    "two_inertia_plants",
    "report",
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
        stats = ("mean", "max", "min")
        for (jn, J), (bn, B) in itertools.product(zip(stats, tab["J"]), zip(stats, tab["B"])):
            m = discretize(PhaseModel(J, B), Ts)
            row = {"J": J, "B": B, "J_is": jn, "B_is": bn, "poles": [1.0, m.p], "zero_G": m.sampling_zero}
            for form in ("paper", "dc"):
                c1, c0 = allowance_numerator(m, form, alpha0)
                row[f"zero_Ga_{form}"] = -c0 / c1 if c0 else 0.0
            rows.append(row)
        out[phase] = rows
    return out


def zu_zd(nominal: DiscreteModel, actual: TF, f_hz, cfg: ControllerConfig | None = None, form=None):
    """``Zu`` and ``Zd`` of eqs. (7)-(8) (frozen phase): ``theta = Zu u_c + Zd d``.

    ``Zu = G Ga / ((1 - Q) Gn + Psi + Q G)``, ``Zd = G ((1 - Q) Gn + Psi) / (same)``, with ``G`` the
    actual plant, evaluated from the cancelled realisation of :mod:`gacpp.core.design`.
    """
    cfg = cfg or ControllerConfig()
    Ts = nominal.Ts
    q = q_filter(cfg.q_cutoff_hz, Ts, cfg.q_order, cfg.q_rel_degree, cfg.q_discretization)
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
    so no factor is cancelled), the controller's own (``feedback_filters``, with ``loop_delay``).
    The feedforward is outside the loop and stable by design.
    """
    Bp, Ap = actual
    cfb = pd_filter(cfg.Kp, cfg.Kd, cfg.Ts)
    if cfg.mode == "pd":
        return _roots(_add(Ap, polymul(Bp, cfb)))
    (nth, dth), (nu, du) = feedback_filters(cfg, phase)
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
            corners = itertools.product(zip(("max", "min"), tab["J"][1:]), zip(("max", "min"), tab["B"][1:]))
            plants += [(f"J{jn}-B{bn}", J, B) for (jn, J), (bn, B) in corners]
            for name, J, B in plants:
                poles = closed_loop_poles(cfg, phase, actual_plant(J, B, Ts, k=k, delay_samples=delay_samples))
                rows.append(StabilityRow(cfg.mode, variant, phase, J, B, name, float(np.max(np.abs(poles)))))
    return rows


def analyze(cfg: ControllerConfig | None = None) -> dict:
    """Summary for ``gacpp analyze``: per phase the sampling zero, the zero of ``Ga`` for each
    allowance form and ``|Zd/G|`` at 0.1 Hz and 10 Hz for each DOB variant (actual = nominal of the
    phase; the conventional DOB on the mean model sees the phase's plant as a mismatch): eqs. (7)-(8),
    the design without delay whatever ``loop_delay`` (:func:`loop_analysis` has the delay)."""
    cfg = cfg or ControllerConfig()
    models = phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing,
                          B_swing=cfg.B_swing)
    freqs = (0.1, 10.0)
    out = {"Ts": cfg.Ts, "q_cutoff_hz": cfg.q_cutoff_hz, "q_order": cfg.q_order, "q_rel_degree": cfg.q_rel_degree,
           "alpha0": cfg.alpha0, "loop_delay": cfg.loop_delay, "phases": {}}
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


# ------------------------------------------------------------------------------------------------
# loop analysis around a linear two-inertia knee

@dataclass
class PlantModel:
    """The linear part of the knee plant, per phase (SI units; ``plants/README.md`` has the
    values' reasons). ``resonance_hz``, when > 0, overrides the stiffness: ``k = J_m (2 pi f)^2``,
    the motor side's resonance against a locked load (581 Hz for the walkon values); the two-mass
    resonance of each phase is reported beside it."""

    J_stance: float = TABLE2["stance"]["J"][0]
    B_stance: float = TABLE2["stance"]["B"][0]
    J_swing: float = TABLE2["swing"]["J"][0]
    B_swing: float = TABLE2["swing"]["B"][0]
    gravity: bool = True
    theta0: float = math.radians(5.0)
    compliance: bool = True
    motor_inertia: float = 0.0015
    transmission_stiffness: float = 2.0e4
    transmission_damping: float = 0.5
    resonance_hz: float = 0.0
    actuator_bandwidth_hz: float = 1000.0      # 0: no torque lag
    delay_samples: int = 1
    encoder_counts: int = 16384

    def validate(self) -> None:
        """Raise ValueError naming a parameter outside its physical range."""
        for name in ("J_stance", "B_stance", "J_swing", "B_swing", "motor_inertia", "transmission_stiffness"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v < 1e8):
                raise ValueError(f"plant.{name} must be a finite number in (0, 1e8), got {v!r}")
        for name in ("transmission_damping", "resonance_hz", "actuator_bandwidth_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1e6):
                raise ValueError(f"plant.{name} must be a finite number in [0, 1e6], got {v!r}")
        if not (isinstance(self.theta0, (int, float)) and abs(self.theta0) <= math.pi):
            raise ValueError(f"plant.theta0 must be an angle in [-pi, pi] rad, got {self.theta0!r}")
        if not (isinstance(self.delay_samples, int) and 0 <= self.delay_samples <= 100):
            raise ValueError(f"plant.delay_samples must be an integer from 0 to 100, got {self.delay_samples!r}")
        if not (isinstance(self.encoder_counts, int) and 4 <= self.encoder_counts <= 2 ** 30):
            raise ValueError(f"plant.encoder_counts must be an integer from 4 to 2^30, got {self.encoder_counts!r}")
        if self.compliance and not self.motor_inertia < min(self.J_stance, self.J_swing):
            raise ValueError(f"plant.motor_inertia = {self.motor_inertia!r} must be below the smallest J "
                             f"({min(self.J_stance, self.J_swing)!r} kg m^2): the load side gets J - J_m")

    @property
    def stiffness(self) -> float:
        """The transmission stiffness in use [N m/rad]."""
        if self.resonance_hz > 0:
            return self.motor_inertia * (2.0 * math.pi * self.resonance_hz) ** 2
        return float(self.transmission_stiffness)

    def resonance(self, phase: str) -> float:
        """Undamped two-mass resonance of a phase [Hz] (0 for a rigid transmission)."""
        if not self.compliance:
            return 0.0
        J = getattr(self, f"J_{phase}")
        jm = self.motor_inertia
        return math.sqrt(self.stiffness * J / (jm * (J - jm))) / (2.0 * math.pi)


#: Named plant models: the nominal rigid model the controller assumes, and the walkon plant's
#: linear part (two-mass transmission, 1-kHz torque lag, one sample of delay, gravity at 5 deg).
PLANT_MODELS = {
    "nominal": dict(gravity=False, compliance=False, actuator_bandwidth_hz=0.0, delay_samples=0),
    "walkon": {},
}


def plant_model(name: str = "walkon", **overrides) -> PlantModel:
    """A named :class:`PlantModel` with field overrides (ValueError names an unknown one)."""
    if name not in PLANT_MODELS:
        raise ValueError(f"plant model must be one of {list(PLANT_MODELS)}, got {name!r}")
    known = {f.name for f in dataclasses.fields(PlantModel)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"plant model has no parameter(s) {unknown}; known: {sorted(known)}")
    model = PlantModel(**{**PLANT_MODELS[name], **overrides})
    model.validate()
    return model


def _continuous_plant(model: PlantModel, phase: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space ``(A, b, c)`` from the torque command to the load angle of ``model`` in ``phase``."""
    J, B = getattr(model, f"J_{phase}"), getattr(model, f"B_{phase}")
    sign = -1.0 if phase == "stance" else 1.0
    kg = sign * GRAVITY[phase] * math.cos(model.theta0) if model.gravity else 0.0   # restoring stiffness
    if model.compliance:
        jm, k, c = model.motor_inertia, model.stiffness, model.transmission_damping
        jl = J - jm
        A = [[0, 1, 0, 0], [-k / jm, -c / jm, k / jm, c / jm], [0, 0, 0, 1],
             [k / jl, c / jl, -(k + kg) / jl, -(c + B) / jl]]
        Bv, C = [0, 1 / jm, 0, 0], [0, 0, 1, 0]
    else:
        A, Bv, C = [[0, 1], [-kg / J, -B / J]], [0, 1 / J], [1, 0]
    A, Bv, C = np.array(A, float), np.array(Bv, float), np.array(C, float)
    if model.actuator_bandwidth_hz > 0:
        wa = 2.0 * math.pi * model.actuator_bandwidth_hz
        n = len(A)
        A2 = np.zeros((n + 1, n + 1))
        A2[:n, :n], A2[:n, n], A2[n, n] = A, Bv, -wa
        A, Bv, C = A2, np.r_[np.zeros(n), wa], np.r_[C, 0.0]
    return A, Bv, C


def _discrete_tf(Ad, Bd, Cd, delay_samples: int) -> TF:
    """``z^-1`` transfer function of a discrete single-input single-output state space, with an
    input delay of whole samples."""
    num, den = signal.ss2tf(Ad, Bd, Cd, np.zeros((1, 1)))
    num = np.atleast_1d(np.squeeze(num)).astype(float)
    num[np.abs(num) < 1e-14 * np.max(np.abs(num))] = 0.0
    d = int(delay_samples)
    num = np.concatenate([np.zeros(d), num])
    den = np.concatenate([np.asarray(den, float), np.zeros(d)])
    return tuple(num / den[0]), tuple(den / den[0])


def two_inertia_plant(model: PlantModel, phase: str, Ts: float) -> TF:
    """ZOH equivalent from the torque command to the load angle of ``model`` in ``phase``
    (``stance`` or ``swing``), as ``(num, den)`` in powers of ``z^-1``."""
    Ts = check_sampling_period(Ts)
    A, Bv, C = _continuous_plant(model, phase)
    Ad, Bd, Cd, _, _ = signal.cont2discrete((A, Bv[:, None], C[None, :], np.zeros((1, 1))), Ts, method="zoh")
    return _discrete_tf(Ad, Bd, Cd, model.delay_samples)


def _zoh_exp(em: np.ndarray) -> np.ndarray:
    """``expm(em)`` through the eigenvectors when they are well conditioned, else scipy's ``expm``.
    (scipy's Pade ``expm`` of these stiff matrices, norms of 1e4 to 1e6, sometimes takes
    milliseconds; a map needs hundreds of them.)"""
    w, V = np.linalg.eig(em)
    if np.linalg.cond(V) < 1e6:
        return ((V * np.exp(w)) @ np.linalg.inv(V)).real
    return linalg.expm(em)


def two_inertia_plants(models: list[PlantModel], phase: str, Ts: float) -> list[TF]:
    """:func:`two_inertia_plant` of many models (the map's cells), the ZOH matrix exponential of
    ``[[A, b], [0, 0]] Ts`` taken by :func:`_zoh_exp` (equal to scipy's ZOH to about 1e-8)."""
    out = []
    for m in models:
        A, Bv, C = _continuous_plant(m, phase)
        n = A.shape[0]
        em = np.zeros((n + 1, n + 1))
        em[:n, :n], em[:n, n] = A, Bv
        ms = _zoh_exp(Ts * em)
        out.append(_discrete_tf(ms[:n, :n], ms[:n, n:], C[None, :], m.delay_samples))
    return out


def _ctf(tf: TF, Ts: float) -> "control.TransferFunction":
    """A ``z^-1`` transfer function as python-control's (descending powers of z, same length)."""
    num, den = (np.asarray(p, float) for p in tf)
    n = max(len(num), len(den))
    return control.tf(np.pad(num, (0, n - len(num))), np.pad(den, (0, n - len(den))), Ts)


def _controller_tf(cfg: ControllerConfig, phase: str) -> "control.TransferFunction":
    """The feedback part ``K`` of the controller frozen in ``phase``: ``u = -K theta`` (reference and
    dither zero), ``K = (Cfb + F_theta) / (1 - F_u)`` for the DOB modes (the controller's own
    filters, :func:`gacpp.core.controller.feedback_filters`), ``Cfb`` for PD."""
    Ts = cfg.Ts
    cfb = _ctf((pd_filter(cfg.Kp, cfg.Kd, Ts), (1.0,)), Ts)
    if cfg.mode == "pd":
        return cfb
    f_theta, f_u = feedback_filters(cfg, phase)
    return (cfb + _ctf(f_theta, Ts)) / (1 - _ctf(f_u, Ts))


#: Variants of :func:`loop_analysis`: name -> controller parameters over the given configuration.
LOOP_VARIANTS = {
    "pd": {"mode": "pd"},
    "dob-mean": {"mode": "dob", "nominal": "mean"},
    "hybrid": {"mode": "hybrid"},
    "gacpp-paper": {"mode": "gacpp", "allowance": "paper"},
    "gacpp-dc": {"mode": "gacpp", "allowance": "dc"},
}

SLOW_HZ = 100.0


def _pole_entry(poles: np.ndarray, mask: np.ndarray, Ts: float) -> dict | None:
    if not np.any(mask):
        return None
    sel = poles[mask]
    z = sel[np.argmax(np.abs(sel))]
    r = abs(z)
    zeta = -math.log(r) / math.hypot(math.log(r), abs(np.angle(z))) if 0 < r and (r != 1 or np.angle(z)) else 0.0
    return {"modulus": float(r), "frequency_hz": float(abs(np.angle(z)) / (2 * math.pi * Ts)),
            "damping": float(zeta), "real": float(z.real), "imag": float(abs(z.imag))}


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _margins(loop) -> tuple[float | None, float | None, float | None]:
    """``(phase margin deg, its crossover Hz, vector margin)`` of a loop gain: the phase margin at
    the highest gain crossover (the loop's bandwidth; the DOB's integral action and the stance
    plant's unstable pole make crossings near 0 Hz whose margins mean little), and the vector
    margin ``min |1 + L|`` over frequency."""
    with warnings.catch_warnings():  # python-control's note that it evaluates the response on a grid
        warnings.simplefilter("ignore", UserWarning)
        _, pm, sm, _, wp, _ = control.stability_margins(loop, returnall=True)
    pm, wp, sm = (np.atleast_1d(np.asarray(a, float)) for a in (pm, wp, sm))
    ok = np.isfinite(wp) & np.isfinite(pm)
    vm = _finite(float(np.min(sm))) if sm.size and np.all(np.isfinite(sm)) else None
    if not np.any(ok):
        return None, None, vm
    i = int(np.argmax(np.where(ok, wp, -np.inf)))
    return float(pm[i]), float(wp[i] / (2 * math.pi)), vm


def loop_analysis(cfg: ControllerConfig | None = None, plant: PlantModel | None = None, *,
                  near_nyquist: float = 0.5, variants: dict | None = None) -> dict:
    """The closed loop of every variant (:data:`LOOP_VARIANTS`) around ``plant``, per phase.

    Parameters
    ----------
    cfg : ControllerConfig, optional
        Controller parameters shared by the variants (Ts, gains, Q order and relative degree,
        cut-off, alpha0, nominal models, ``loop_delay``); each variant sets its mode and allowance
        form, and its loop has the filters that controller runs.
    plant : PlantModel, optional
        The linear knee (default: the walkon plant's linear part, :func:`plant_model`).
    near_nyquist : float
        Fraction of the Nyquist frequency from which a pole counts as near Nyquist (0.5: from
        250 Hz at 1 kHz).

    Returns
    -------
    dict
        ``{"Ts", "q_order", "q_rel_degree", "q_cutoff_hz", "alpha0", "loop_delay", "plant": {...},
        "variants": {name: {phase: {"max_modulus", "stable", "near_nyquist": {"modulus",
        "frequency_hz", "damping", ...} | None, "slow": {...}, "h2_noise_to_tau",
        "tau_rms_quantization", "hf_noise_gain", "hf_noise_gain_hz", "phase_margin_deg",
        "crossover_hz", "vector_margin"}}}}`` (noise gains in N m/rad); the
        H2 figures are None for an unstable loop, a margin is None when the loop has none.
    """
    cfg = cfg or ControllerConfig()
    plant = plant or plant_model()
    plant.validate()
    Ts = cfg.Ts
    quantum = 2.0 * math.pi / plant.encoder_counts
    out = {"Ts": Ts, "q_order": cfg.q_order, "q_rel_degree": cfg.q_rel_degree, "q_cutoff_hz": cfg.q_cutoff_hz,
           "alpha0": cfg.alpha0, "loop_delay": cfg.loop_delay, "slow_below_hz": SLOW_HZ,
           "near_nyquist_from_hz": near_nyquist * 0.5 / Ts,
           "plant": {**dataclasses.asdict(plant), "stiffness": plant.stiffness,
                     "resonance_hz": {ph: plant.resonance(ph) for ph in ("stance", "swing")},
                     "quantum_rad": quantum},
           "variants": {}}
    for name, params in (variants or LOOP_VARIANTS).items():
        vcfg = dataclasses.replace(cfg, **params)
        rows = {}
        for phase in ("stance", "swing"):
            G = _ctf(two_inertia_plant(plant, phase, Ts), Ts)
            K = _controller_tf(vcfg, phase)
            poles = np.asarray(control.feedback(G, K).poles(), dtype=complex)
            freq = np.abs(np.angle(poles)) / (2 * math.pi * Ts)
            stable = bool(np.max(np.abs(poles)) < 1.0)
            T = control.feedback(K, G)                   # encoder noise -> torque
            h2 = float(control.norm(T, p=2)) if stable else math.inf
            f_hf = np.linspace(near_nyquist * 0.5 / Ts, 0.5 / Ts, 1001)
            gain_hf = np.abs(T(np.exp(2j * math.pi * f_hf * Ts)))
            pm, wp, vm = _margins(G * K)
            rows[phase] = {
                "max_modulus": float(np.max(np.abs(poles))),
                "stable": stable,
                "near_nyquist": _pole_entry(poles, freq >= near_nyquist * 0.5 / Ts, Ts),
                "slow": _pole_entry(poles, freq < SLOW_HZ, Ts),
                "h2_noise_to_tau": _finite(h2),
                "hf_noise_gain": _finite(float(np.max(gain_hf))) if stable else None,
                "hf_noise_gain_hz": float(f_hf[np.argmax(gain_hf)]),
                "tau_rms_quantization": _finite(h2 * quantum / math.sqrt(12.0)),
                "phase_margin_deg": pm,
                "crossover_hz": wp,
                "vector_margin": vm,
            }
        out["variants"][name] = rows
    return out


def _cell(entry: dict | None) -> str:
    if entry is None:
        return f"{'-':>21}"
    return f"{entry['modulus']:6.3f} @ {entry['frequency_hz']:5.0f} Hz z{entry['damping']:5.2f}"


def format_loop_analysis(result: dict) -> str:
    """Text form of :func:`loop_analysis`: one line per variant and phase."""
    pl = result["plant"]
    res = pl["resonance_hz"]
    trans = (f"two-mass transmission, k = {pl['stiffness']:.4g} N m/rad (resonance {res['stance']:.0f} Hz in "
             f"stance, {res['swing']:.0f} Hz in swing)" if pl["compliance"] else "rigid transmission")
    lag = f"torque lag {pl['actuator_bandwidth_hz']:g} Hz" if pl["actuator_bandwidth_hz"] > 0 else "no torque lag"
    grav = f"gravity linearised at {math.degrees(pl['theta0']):.3g} deg" if pl["gravity"] else "no gravity"
    lines = [f"Closed loops around the linear knee: {trans}, {lag}, {pl['delay_samples']} sample(s) of delay, {grav}",
             f"Q order {result['q_order']}, relative degree {result['q_rel_degree']}, "
             f"cut-off {result['q_cutoff_hz']:g} Hz, "
             f"alpha0 {result['alpha0']:g}"
             + (f", designed for {result['loop_delay']} sample(s) of loop delay" if result.get("loop_delay") else "")
             + f"; near Nyquist: from {result['near_nyquist_from_hz']:g} Hz; "
             f"noise: encoder quantum {pl['quantum_rad']:.3g} rad",
             "",
             f"{'variant':<12} {'phase':<7} {'max |z|':>8}  {'near-Nyquist pole':<24} {'largest pole < 100 Hz':<24} "
             f"{'H2 n->tau':>10} {'tau RMS':>8} {'HF gain':>10} {'at':>5} {'PM':>6} {'at':>5} {'VM':>5}",
             f"{'':<12} {'':<7} {'':>8}  {'|z| @ f, damping':<24} {'|z| @ f, damping':<24} "
             f"{'N m/rad':>10} {'N m':>8} {'N m/rad':>10} {'Hz':>5} {'deg':>6} {'Hz':>5} {'':>5}"]
    for name, rows in result["variants"].items():
        for phase, r in rows.items():
            h2 = "unstable" if r["h2_noise_to_tau"] is None else f"{r['h2_noise_to_tau']:10.4g}"
            rms = "-" if r["tau_rms_quantization"] is None else f"{r['tau_rms_quantization']:8.3f}"
            hf = "-" if r["hf_noise_gain"] is None else f"{r['hf_noise_gain']:10.4g}"
            hz = "-" if r["hf_noise_gain"] is None else f"{r['hf_noise_gain_hz']:5.0f}"
            pm = "-" if r["phase_margin_deg"] is None else f"{r['phase_margin_deg']:6.1f}"
            wp = "-" if r["crossover_hz"] is None else f"{r['crossover_hz']:5.0f}"
            vm = "-" if r["vector_margin"] is None else f"{r['vector_margin']:5.2f}"
            lines.append(f"{name:<12} {phase:<7} {r['max_modulus']:8.4f}  {_cell(r['near_nyquist']):<24} "
                         f"{_cell(r['slow']):<24} {h2:>10} {rms:>8} {hf:>10} {hz:>5} {pm:>6} {wp:>5} {vm:>5}")
    return "\n".join(lines)


def format_analysis(result: dict) -> str:
    """Text form of :func:`analyze` (the sampling zeros, zeros of Ga and |Zd/G| per phase)."""
    lines = [f"Ts = {result['Ts']:g} s, Q cut-off {result['q_cutoff_hz']:g} Hz, alpha0 = {result['alpha0']:g}"]
    if result.get("loop_delay"):
        lines[0] += (f" (the zeros and |Zd/G| below are of the design without delay, eqs. 7-8; the loops "
                     f"further down are designed for loop_delay = {result['loop_delay']})")
    for phase, d in result["phases"].items():
        lines += ["", f"{phase}: J = {d['J']:g} kg m^2, B = {d['B']:g} N m s/rad, p = {d['p']:.6f}",
                  f"  sampling zero of G       {d['sampling_zero']:+.4f}"]
        lines += [f"  zero of Ga, {form + ' form':<11} {z:+.4f}" for form, z in d["zero_Ga"].items()]
        lines.append("  |Zd/G|                  0.1 Hz     10 Hz")
        lines += [f"    {name:<18} {v['0.1Hz']:9.5f} {v['10Hz']:9.5f}" for name, v in d["zd_over_g"].items()]
    return "\n".join(lines)


def report(cfg: ControllerConfig | None = None, plant: PlantModel | None = None, *, as_json: bool = False) -> str:
    """:func:`analyze` and :func:`loop_analysis` of ``cfg`` (and ``plant``) as text, or as one JSON
    object (``analyze``'s keys, and ``loop``); ``gacpp analyze`` prints it with the robustness map
    (:func:`gacpp.core.robustness.analyze_report`)."""
    cfg = cfg or ControllerConfig()
    zeros, loop = analyze(cfg), loop_analysis(cfg, plant)
    if as_json:
        return json.dumps({**zeros, "loop": loop}, indent=2)
    return format_analysis(zeros) + "\n\n" + format_loop_analysis(loop)
