"""The GACPP controller: hybrid feedforward, PD feedback and a (hybrid, allowance-filtered) DOB.

Per sample ``k`` (inputs ``theta_ref[k]``, measured ``theta[k]``, phase ``stance[k]``)::

    r      = Ff theta_ref                        hybrid feedforward (paper eq. 12)
    u_c    = Kp (r - theta) + Kd (e - e_prev)/Ts  PD, backward difference
    d_hat  = F_theta theta - F_u u               DOB, cancelled realisation (see gacpp.core.design)
    tau    = sat(u_c - d_hat, tau_max)

and ``u`` in the DOB is the saturated torque actually commanded.  ``F_u`` is strictly proper, so
``d_hat[k]`` uses ``u`` up to ``k - 1`` only: there is no algebraic loop.

Modes
-----
``pd``      PD feedback alone, ``r = theta_ref`` (the floor).
``dob``     conventional DOB with one fixed nominal model (``nominal``: stance, swing or mean),
            feedforward on the same fixed model, no switching.
``hybrid``  phase-switched nominal models (DOB and feedforward), no allowance filter.
``gacpp``   hybrid plus allowance filter (``allowance``: ``paper`` = eq. 5 with ``alpha0``,
            or ``dc`` = the DC-matched form).

Choices the paper leaves open, and what this module does (``ControllerConfig`` defaults):

* ``Ts = 1 ms`` ("fast sampling"; 1 kHz is usual for exoskeleton joints) — a parameter.
* Q: binomial ``(3 tau s + 1) / (tau s + 1)^3`` (order 3, relative degree 2), ZOH-discretised,
  ``tau = 1 / (2 pi q_cutoff_hz)``; discrete relative degree 1, the least that avoids an
  algebraic loop, so the DOB reacts as fast as the sampling allows.
* conventional DOB nominal model: the mean of the two phases (a designer without phase
  information would average); stance and swing selectable.
* ``G*`` of the feedforward: zero-phase-error tracking with extrapolated two-sample preview.
* PD acts on the measured angle; the feedforward is off in ``pd`` mode (``feedforward`` applies to
  the DOB modes).
* At the first step every filter memory is filled with the steady state of the first inputs
  (reference and angle held, zero disturbance estimate), so a run starting at rest has no start
  transient from zero-initialised filters.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, astuple, dataclass, fields

from gacpp.core import paper
from gacpp.core.design import ALLOWANCE_FORMS, Q_METHODS, allowance_filter, dob_filters, feedforward, pd_filter, q_filter
from gacpp.core.filters import SWITCHING, SwitchedFilter
from gacpp.core.models import PHASES, TABLE2, check_sampling_period, phase_models
from gacpp.errors import ControllerError

__all__ = ["MODES", "CHOICES", "ControllerConfig", "ControllerDesign", "GacppController", "ControllerError", "controller_design"]

MODES = ("pd", "dob", "hybrid", "gacpp")

#: The text-valued choices of :class:`ControllerConfig`, in the order of their integer codes
#: (an FMU exposes them as Integer parameters: code ``i`` means ``CHOICES[name][i]``).
CHOICES = {
    "mode": MODES,
    "q_discretization": Q_METHODS,
    "allowance": ALLOWANCE_FORMS[1:],
    "switching": SWITCHING,
    "nominal": PHASES,
}


@dataclass
class ControllerConfig:
    """Parameters of the controller (SI units).

    Attributes
    ----------
    mode : {"pd", "dob", "hybrid", "gacpp"}
    Ts : float
        Sampling period [s].
    Kp : float
        Proportional gain [N m/rad].
    Kd : float
        Derivative gain [N m s/rad].
    tau_max : float
        Torque saturation [N m].
    q_cutoff_hz : float
        Q-filter cut-off [Hz] (paper: 45 Hz).
    q_order, q_rel_degree : int
        Q denominator order and continuous relative degree.
    q_discretization : {"zoh", "tustin"}
    allowance : {"paper", "dc"}
        Allowance-filter form in ``gacpp`` mode.
    alpha0 : float
        Static gain of the paper's allowance filter (paper: -1).
    switching : {"serial", "parallel"}
        Block switching of the hybrid modes (paper: serial).
    nominal : {"stance", "swing", "mean"}
        Fixed nominal model of the ``dob`` mode.
    feedforward : bool
        Hybrid feedforward on (DOB modes).
    ff_extrapolation : int
        Order of the reference extrapolation giving the feedforward its two-sample preview
        (-1: use the reference delayed by two samples).
    J_stance, B_stance, J_swing, B_swing : float
        Nominal phase models [kg m^2], [N m s/rad] (Table 2 means).
    """

    mode: str = "gacpp"
    Ts: float = 1e-3
    Kp: float = paper.KP
    Kd: float = paper.KD
    tau_max: float = paper.TAU_MAX
    q_cutoff_hz: float = paper.Q_CUTOFF_HZ
    q_order: int = 3
    q_rel_degree: int = 2
    q_discretization: str = "zoh"
    allowance: str = "paper"
    alpha0: float = -1.0
    switching: str = "serial"
    nominal: str = "mean"
    feedforward: bool = True
    ff_extrapolation: int = 3
    J_stance: float = TABLE2["stance"]["J"][0]
    B_stance: float = TABLE2["stance"]["B"][0]
    J_swing: float = TABLE2["swing"]["J"][0]
    B_swing: float = TABLE2["swing"]["B"][0]

    def validate(self) -> None:
        """Raise ValueError naming the first bad parameter, its value and what is expected."""
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        check_sampling_period(self.Ts)
        for name in ("tau_max", "J_stance", "B_stance", "J_swing", "B_swing"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if self.allowance not in ALLOWANCE_FORMS[1:]:
            raise ValueError(f"allowance must be one of {ALLOWANCE_FORMS[1:]}, got {self.allowance!r}")
        if self.switching not in SWITCHING:
            raise ValueError(f"switching must be one of {SWITCHING}, got {self.switching!r}")
        if self.nominal not in PHASES:
            raise ValueError(f"nominal must be one of {PHASES}, got {self.nominal!r}")
        if self.q_discretization not in Q_METHODS:
            raise ValueError(f"q_discretization must be one of {Q_METHODS}, got {self.q_discretization!r}")
        # the design functions validate the rest with messages naming the parameter
        pd_filter(self.Kp, self.Kd, self.Ts)
        controller_design(self)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ControllerConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown controller parameter(s) {unknown}; known: {sorted(known)}")
        return cls(**data)


@dataclass(frozen=True)
class ControllerDesign:
    """Every filter of a configuration (coefficient tuples, no runtime state), one per phase
    in ``phases`` (the nominal model of the dob mode, or stance and swing)."""

    phases: tuple[str, ...]
    q: tuple = ()
    ff: tuple = ()
    f_theta: tuple = ()
    f_u: tuple = ()
    psi: tuple = ()


def controller_design(cfg: ControllerConfig) -> ControllerDesign:
    """The design of a configuration, computed once per configuration in a process: validating
    a configuration and building its controller use the same design."""
    return _design(astuple(cfg))


@functools.lru_cache(maxsize=64)
def _design(key: tuple) -> ControllerDesign:
    cfg = ControllerConfig(*key)
    if cfg.mode == "pd":
        return ControllerDesign(phases=())
    models = phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing, B_swing=cfg.B_swing)
    phases = (cfg.nominal,) if cfg.mode == "dob" else ("stance", "swing")
    form = cfg.allowance if cfg.mode == "gacpp" else None
    q = q_filter(cfg.q_cutoff_hz, cfg.Ts, cfg.q_order, cfg.q_rel_degree, cfg.q_discretization)
    ff, fth, fu, psi = [], [], [], []
    for ph in phases:
        m = models[ph]
        ff.append(feedforward(m, cfg.Kp, cfg.Kd, cfg.ff_extrapolation))
        f_theta, f_u = dob_filters(m, q, form, cfg.alpha0)
        fth.append(f_theta)
        fu.append(f_u)
        psi.append(allowance_filter(m, form, cfg.alpha0))
    return ControllerDesign(phases, q, tuple(ff), tuple(fth), tuple(fu), tuple(psi))


def _switched(tfs, switching: str) -> SwitchedFilter:
    return SwitchedFilter([n for n, _ in tfs], [d for _, d in tfs], switching)


class GacppController:
    """Per-sample controller.  ``step(theta_ref, theta, stance) -> tau`` [rad, rad, bool -> N m].

    Diagnostics after each step: ``r`` (filtered reference, rad), ``u_c`` (tracking torque, N m),
    ``d_hat`` (estimated input disturbance, N m), ``theta_hat`` (adjusted output
    ``theta + Psi u``, rad; equals ``theta`` without allowance filter; with the paper's form it
    contains the integral of ``u`` and drifts — it is not used by the control law), ``tau``,
    ``saturated``.
    """

    def __init__(self, config: ControllerConfig | None = None, **overrides) -> None:
        cfg = config if config is not None else ControllerConfig()
        if overrides:
            cfg = ControllerConfig.from_dict({**cfg.to_dict(), **overrides})
        cfg.validate()
        self.config = cfg
        d = controller_design(cfg)
        self._n_phases = len(d.phases)
        self._dob = cfg.mode != "pd"
        self._use_ff = self._dob and cfg.feedforward
        self._psi_on = cfg.mode == "gacpp"
        sw = cfg.switching if self._n_phases > 1 else "serial"
        if self._dob:
            self._ff = _switched(d.ff, sw)
            self._fth = _switched(d.f_theta, sw)
            self._fu = _switched(d.f_u, sw)
            self._psi = _switched(d.psi, sw)
        k0, k1 = pd_filter(cfg.Kp, cfg.Kd, cfg.Ts)
        self._k0, self._k1 = k0, k1
        self._tau_max = float(cfg.tau_max)
        self.reset()

    # -- runtime ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Return to the state of a freshly constructed controller."""
        self.k = 0
        self.failed = False
        self.r = 0.0
        self.u_c = 0.0
        self.d_hat = 0.0
        self.theta_hat = 0.0
        self.tau = 0.0
        self.saturated = False
        self._e_prev = 0.0
        if self._dob:
            for f in (self._ff, self._fth, self._fu, self._psi):
                f.fill(0.0, 0.0)

    def step(self, theta_ref: float, theta: float, stance: bool) -> float:
        """Compute the torque command of this sample [N m].

        Raises
        ------
        ValueError
            When ``theta_ref`` or ``theta`` is not finite (the state is left unchanged).
        ControllerError
            When the torque is not finite; ``tau`` is then 0 until ``reset()``.
        """
        if not (math.isfinite(theta_ref) and math.isfinite(theta)):
            name = "theta_ref" if not math.isfinite(theta_ref) else "theta"
            raise ValueError(f"{name} must be finite, got {theta_ref if name == 'theta_ref' else theta!r}")
        if self.failed:
            raise ControllerError("controller failed earlier (non-finite torque); call reset()")
        phase = 0 if (stance or self._n_phases == 1) else 1
        if self.k == 0:
            self._warm_start(theta_ref, theta)
        if self._dob:
            r = self._ff.step(theta_ref, phase) if self._use_ff else theta_ref
        else:
            r = theta_ref
        e = r - theta
        u_c = self._k0 * e + self._k1 * self._e_prev
        self._e_prev = e
        if self._dob:
            # F_u is strictly proper: its output this sample depends on past torques only,
            # so step it with a placeholder and write the real torque into its memory after.
            d_hat = self._fth.step(theta, phase) - self._fu.step(0.0, phase)
            u = u_c - d_hat
        else:
            d_hat = 0.0
            u = u_c
        tau_max = self._tau_max
        if u > tau_max:
            tau, sat = tau_max, True
        elif u < -tau_max:
            tau, sat = -tau_max, True
        else:
            tau, sat = u, False
        if not math.isfinite(u):
            self.failed = True
            self.tau = 0.0
            raise ControllerError(f"non-finite torque at sample {self.k} (u_c={u_c!r}, d_hat={d_hat!r}); output set to 0")
        if self._dob:
            self._fu.xh[0] = tau
            self.theta_hat = theta + self._psi.step(tau, phase) if self._psi_on else theta
        else:
            self.theta_hat = theta
        self.r, self.u_c, self.d_hat, self.tau, self.saturated = r, u_c, d_hat, tau, sat
        self.k += 1
        return tau

    def _warm_start(self, theta_ref: float, theta: float) -> None:
        self._e_prev = theta_ref - theta
        if self._dob:
            self._ff.fill(theta_ref, theta_ref)  # Ff(1) = 1
            self._fth.fill(theta, 0.0)  # F_theta(1) = 0 (it contains the 1 - z^-1 of Ao)
            self._fu.fill(0.0, 0.0)
            self._psi.fill(0.0, 0.0)

    # -- state as plain data ---------------------------------------------------------------------
    def get_state(self) -> dict:
        """Complete memory as plain data (JSON- and pickle-safe)."""
        st = {
            "config": self.config.to_dict(),
            "k": self.k,
            "failed": self.failed,
            "e_prev": self._e_prev,
            "outputs": [self.r, self.u_c, self.d_hat, self.theta_hat, self.tau, self.saturated],
        }
        if self._dob:
            st["filters"] = {name: getattr(self, name).get_state() for name in ("_ff", "_fth", "_fu", "_psi")}
        return st

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` of a controller with the same configuration."""
        if state.get("config") != self.config.to_dict():
            raise ValueError("controller state was saved with a different configuration")
        self.k = int(state["k"])
        self.failed = bool(state["failed"])
        self._e_prev = float(state["e_prev"])
        r, u_c, d_hat, theta_hat, tau, sat = state["outputs"]
        self.r, self.u_c, self.d_hat, self.theta_hat, self.tau = map(float, (r, u_c, d_hat, theta_hat, tau))
        self.saturated = bool(sat)
        if self._dob:
            for name, fs in state["filters"].items():
                getattr(self, name).set_state(fs)
