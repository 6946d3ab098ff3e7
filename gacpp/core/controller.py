"""The GACPP controller: hybrid feedforward, PD feedback and a (hybrid, allowance-filtered) DOB.

Per sample ``k`` (inputs ``theta_ref[k]``, measured ``theta[k]``, phase ``stance[k]``)::

    r      = Ff theta_ref                        hybrid feedforward (paper eq. 12)
    u_c    = Kp (r - theta) + Kd (e - e_prev)/Ts  PD, backward difference
    d_hat  = F_theta theta - F_u u               DOB, cancelled realisation (see gacpp.core.design)
    tau    = sat(u_c - d_hat + dither, tau_max)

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
* ``G*`` of the feedforward: zero-phase-error tracking, which needs the reference two samples
  ahead. The gait pattern knows its future, so the loop passes ``theta_ref_preview`` (the
  pattern FMU's optional output of that name) and the feedforward uses it; a pattern without it
  gets a cubic extrapolation of the reference (``ff_extrapolation``), which the paper preset uses.
* Default allowance form: ``dc``, the DC-matched form (``docs/reproduction.md`` shows why the
  paper's form, eq. 5, leaves half of a slow disturbance; :data:`PRESETS` ``paper`` restores it).
* An optional dither (a pseudo-random binary torque, off by default) gives identification the
  excitation it needs in stance (``gacpp.core.identify``).
* PD acts on the measured angle; the feedforward is off in ``pd`` mode (``feedforward`` applies to
  the DOB modes).
* At the first step every filter memory is filled with the steady state of the first inputs
  (reference and angle held, zero disturbance estimate), so a run starting at rest has no start
  transient from zero-initialised filters.
* ``loop_delay`` (0 by default): a known transport delay of the loop, part of the design
  (``gacpp.core.design``, "A known transport delay").
* ``adapt`` (off by default): the nominal phase models follow online estimates of J and B
  (:mod:`gacpp.core.adapt`; ``docs/controller.md`` has the measurements behind the default).

Every parameter is a row of :data:`gacpp.core.parameters.PARAMETERS`; :class:`ControllerConfig`
is made from the rows. The nominal models in use change with :meth:`GacppController.set_nominal`
and the adaptation: the phase's filters are redesigned (plain floats, what depends on J and B
only) and keep their memory, serial switching's rule.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field, fields, make_dataclass

from gacpp.core.adapt import PHASE_INDEX, Adaptation
from gacpp.core.design import (
    MESSAGES,
    allowance_filter,
    check_model,
    dob_filters,
    feedforward_pair,
    pd_filter,
    q_filter,
)
from gacpp.core.filters import SwitchedFilter, normalize
from gacpp.core.models import phase_models
from gacpp.core.parameters import CHOICES, KINDS, MODES, PARAMETERS, PRBS_MAX, check_value, config_docstring
from gacpp.errors import ControllerError

__all__ = ["MODES", "CHOICES", "PRESETS", "ControllerConfig", "ControllerDesign", "GacppController", "ControllerError",
           "controller_design", "feedback_filters", "prbs_step", "PRBS_MAX"]


#: Named configurations: each a set of controller parameters applied over the defaults. The
#: defaults are the project's recommended configuration (GACPP with the DC-matched allowance
#: filter and the exact reference preview); ``paper`` is the paper's exact form (eq. 5 with
#: alpha0 = -1, the feedforward's preview extrapolated), which docs/reproduction.md uses.
PRESETS = {
    "recommended": {},
    "paper": {"allowance": "paper", "alpha0": -1.0, "ff_preview": False},
}

_PRBS_TAPS = 0x48000000


def prbs_step(register: int) -> tuple[int, int]:
    """One step of the dither's Galois shift register: ``(new register, output bit)``."""
    bit = register & 1
    register >>= 1
    if bit:
        register ^= _PRBS_TAPS
    return register, bit


class _ConfigMethods:
    """The methods of :class:`ControllerConfig` (its fields come from the parameter table)."""

    def validate(self) -> None:
        """Raise ValueError naming the first bad parameter, its value and what is expected.

        Each value against its row of :data:`gacpp.core.parameters.PARAMETERS` (the FMUs' texts:
        ``parameter 'Kp' = -1.0 refused: below the minimum 0.0``), then the combinations the
        design judges (:data:`gacpp.core.design.MESSAGES`).
        """
        for p in PARAMETERS:
            check_value(p.name, getattr(self, p.name))
        if not self.dither_amplitude <= self.tau_max:
            raise ValueError(MESSAGES["dither"] % (repr(float(self.tau_max)), repr(float(self.dither_amplitude))))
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


#: The controller's parameters: one field per row of :data:`gacpp.core.parameters.PARAMETERS`,
#: in its order, with its default (the docstring lists them).
ControllerConfig = make_dataclass(
    "ControllerConfig", [(p.name, KINDS[p.kind][1], field(default=p.default)) for p in PARAMETERS],
    bases=(_ConfigMethods,), namespace={"__doc__": config_docstring(), "__module__": __name__})


@dataclass(frozen=True)
class ControllerDesign:
    """Every filter of a configuration (coefficient tuples, no runtime state), one per phase
    in ``phases`` (the nominal model of the dob mode, or stance and swing)."""

    phases: tuple[str, ...]
    q: tuple = ()
    ff: tuple = ()          # fed with the reference, its preview extrapolated
    ff_preview: tuple = ()  # fed with the reference preview (two samples ahead)
    f_theta: tuple = ()
    f_u: tuple = ()
    psi: tuple = ()


#: The filters of a design phase, in the order :func:`_phase_design` returns them.
_FILTERS = ("ff", "ff_preview", "f_theta", "f_u", "psi")

#: The parameters the design does not depend on (left out of its cache key).
_NOT_DESIGN = tuple(p.name for p in PARAMETERS if p.name.startswith("adapt") or p.name.startswith("dither"))


def controller_design(cfg: ControllerConfig) -> ControllerDesign:
    """The design of a configuration, computed once per configuration in a process: validating
    a configuration and building its controller use the same design."""
    return _design(tuple(getattr(cfg, p.name) for p in PARAMETERS if p.name not in _NOT_DESIGN))


def _form(cfg: ControllerConfig):
    return cfg.allowance if cfg.mode == "gacpp" else None


def _phase_design(cfg: ControllerConfig, model, q, name: str) -> tuple:
    """The filters of one design phase on ``model`` (the nominal model called ``name``):
    ``(ff, ff_preview, f_theta, f_u, psi)``. What depends on J and B, in plain floats."""
    check_model(model, name)
    d, form = cfg.loop_delay, _form(cfg)
    f_theta, f_u = dob_filters(model, q, form, cfg.alpha0, d)
    ff, ffp = feedforward_pair(model, cfg.Kp, cfg.Kd, cfg.ff_extrapolation, d)
    return ff, ffp, f_theta, f_u, allowance_filter(model, form, cfg.alpha0, d)


@functools.lru_cache(maxsize=64)
def _design(key: tuple) -> ControllerDesign:
    names = [p.name for p in PARAMETERS if p.name not in _NOT_DESIGN]
    cfg = ControllerConfig(**dict(zip(names, key)))
    if cfg.mode == "pd":
        return ControllerDesign(phases=())
    models = phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing,
                          B_swing=cfg.B_swing)
    phases = (cfg.nominal,) if cfg.mode == "dob" else ("stance", "swing")
    for ph in phases:
        check_model(models[ph], ph)
    q = q_filter(cfg.q_cutoff_hz, cfg.Ts, cfg.q_order, cfg.q_rel_degree, cfg.q_discretization)
    per_phase = [_phase_design(cfg, models[ph], q, ph) for ph in phases]
    return ControllerDesign(phases, q, *(tuple(f[i] for f in per_phase) for i in range(len(_FILTERS))))


def feedback_filters(cfg: ControllerConfig, phase: str) -> tuple:
    """``(F_theta, F_u)`` of ``cfg``'s design in ``phase`` (``stance`` or ``swing``; the dob mode's
    one model in either), as ``(num, den)`` in powers of ``z^-1``: with the PD, the feedback part
    ``K = (Cfb + F_theta) / (1 - F_u)`` of the loop frozen in that phase (``loop_delay`` included).
    ValueError in the pd mode (no DOB)."""
    d = controller_design(cfg)
    if not d.phases:
        raise ValueError("the pd mode has no DOB filters")
    i = 0 if len(d.phases) == 1 else ("stance", "swing").index(phase)
    return d.f_theta[i], d.f_u[i]


def _switched(tfs, switching: str) -> SwitchedFilter:
    return SwitchedFilter([n for n, _ in tfs], [d for _, d in tfs], switching)


def _model_pairs(cfg: ControllerConfig) -> dict[str, tuple[float, float]]:
    return {"stance": (float(cfg.J_stance), float(cfg.B_stance)), "swing": (float(cfg.J_swing), float(cfg.B_swing))}


#: The parameters a controller's state need not share with the controller it is restored into:
#: the tunable nominal models (the state carries the ones in use).
_TUNABLE = tuple(p.name for p in PARAMETERS if p.tunable)


class GacppController:
    """Per-sample controller.  ``step(theta_ref, theta, stance[, theta_ref_preview]) -> tau``
    [rad, rad, bool, rad -> N m].

    ``theta_ref_preview`` is the planned angle two samples ahead. Given at the first step (and
    ``ff_preview`` on), the feedforward uses it at every step; otherwise it extrapolates the
    reference (``ff_extrapolation``) for the whole run.

    The nominal phase models in use (``nominal``; the attributes ``J_stance_hat``,
    ``B_stance_hat``, ``J_swing_hat``, ``B_swing_hat``) start as the configuration's and change
    with :meth:`set_nominal` and, with ``adapt`` on (modes hybrid and gacpp), with the
    adaptation (:mod:`gacpp.core.adapt`); a change takes effect at the next step, the filters
    keeping their memory.

    Diagnostics after each step: ``r`` (filtered reference, rad), ``u_c`` (tracking torque, N m),
    ``d_hat`` (estimated input disturbance, N m), ``theta_hat`` (adjusted output
    ``theta + Psi u``, rad; equals ``theta`` without allowance filter; with the paper's form it
    contains the integral of ``u`` and drifts — it is not used by the control law), ``dither``
    (N m), ``tau``, ``saturated``; ``uses_preview``.
    """

    def __init__(self, config: ControllerConfig | None = None, **overrides) -> None:
        cfg = config if config is not None else ControllerConfig()
        if overrides:
            cfg = ControllerConfig.from_dict({**cfg.to_dict(), **overrides})
        cfg.validate()
        self.config = cfg
        d = controller_design(cfg)
        self._design = d
        self._n_phases = len(d.phases)
        self._dob = cfg.mode != "pd"
        self._use_ff = self._dob and cfg.feedforward
        self._psi_on = cfg.mode == "gacpp"
        sw = cfg.switching if self._n_phases > 1 else "serial"
        if self._dob:
            self._ff = _switched(d.ff, sw)
            self._ffp = _switched(d.ff_preview, sw)
            self._fth = _switched(d.f_theta, sw)
            self._fu = _switched(d.f_u, sw)
            self._psi = _switched(d.psi, sw)
        k0, k1 = pd_filter(cfg.Kp, cfg.Kd, cfg.Ts)
        self._k0, self._k1 = k0, k1
        self._tau_max = float(cfg.tau_max)
        self._dither_on = cfg.dither_amplitude > 0.0
        self.nominal = _model_pairs(cfg)
        adapting = cfg.adapt and cfg.mode in ("hybrid", "gacpp")
        self.adaptation = Adaptation(cfg, self.nominal) if adapting else None
        self.reset()

    # -- the nominal models ----------------------------------------------------------------------
    @property
    def J_stance_hat(self) -> float:
        """Nominal stance inertia in use [kg m^2]."""
        return self.nominal["stance"][0]

    @property
    def B_stance_hat(self) -> float:
        """Nominal stance damping in use [N m s/rad]."""
        return self.nominal["stance"][1]

    @property
    def J_swing_hat(self) -> float:
        """Nominal swing inertia in use [kg m^2]."""
        return self.nominal["swing"][0]

    @property
    def B_swing_hat(self) -> float:
        """Nominal swing damping in use [N m s/rad]."""
        return self.nominal["swing"][1]

    def set_nominal(self, phase: str, J: float, B: float) -> None:
        """Use ``J`` [kg m^2] and ``B`` [N m s/rad] as ``phase``'s nominal model from the next step
        on (``phase``: "stance" or "swing"); with the adaptation on they also become the anchors of
        its bounds. ValueError (the parameter table's texts, or the design's) leaves the
        controller unchanged."""
        if phase not in PHASE_INDEX:
            raise ValueError(f"phase must be one of {PHASE_INDEX}, got {phase!r}")
        check_value(f"J_{phase}", J)
        check_value(f"B_{phase}", B)
        self._use_model(phase, float(J), float(B))
        if self.adaptation is not None:
            self.adaptation.set_anchor(phase, J, B)

    def _use_model(self, phase: str, J: float, B: float) -> None:
        """Redesign what depends on ``phase``'s model and swap it into the filters (their memory
        kept); the models in use are unchanged when the design refuses the model (ValueError)."""
        nominal = dict(self.nominal)
        nominal[phase] = (J, B)
        if self._dob:
            cfg = self.config
            (Js, Bs), (Jw, Bw) = nominal["stance"], nominal["swing"]
            models = phase_models(cfg.Ts, J_stance=Js, B_stance=Bs, J_swing=Jw, B_swing=Bw)
            if self._n_phases == 1:
                changed = [(0, cfg.nominal)] if cfg.nominal in (phase, "mean") else []
            else:
                changed = [(PHASE_INDEX.index(phase), phase)]
            designs = [(i, name, _phase_design(cfg, models[name], self._design.q, name)) for i, name in changed]
            for _, name, tfs in designs:  # every filter checked before any changes
                for f, label, (num, den) in zip(self._filters(), _FILTERS, tfs):
                    normalize(num, den)  # ValueError for a coefficient that is not finite
                    nb, na = f.lengths
                    if len(num) > nb or len(den) > na:
                        m = models[name]
                        raise ValueError(MESSAGES["model_fit"] % (name, repr(m.J), repr(m.B), label, len(num),
                                                                  len(den), nb, na))
            for i, _, tfs in designs:
                for f, (num, den) in zip(self._filters(), tfs):
                    f.set_phase(i, num, den)
        self.nominal = nominal

    # -- runtime ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Return to the state of a freshly constructed controller."""
        self.k = 0
        self.failed = False
        self.uses_preview = False
        self.r = 0.0
        self.u_c = 0.0
        self.d_hat = 0.0
        self.theta_hat = 0.0
        self.dither = 0.0
        self.tau = 0.0
        self.saturated = False
        self._e_prev = 0.0
        self._prbs = int(self.config.dither_seed)
        if self.nominal != _model_pairs(self.config):
            self._install(_model_pairs(self.config))
        if self.adaptation is not None:
            self.adaptation.reset()
        if self._dob:
            for f in self._filters():
                f.fill(0.0, 0.0)

    def _install(self, nominal: dict[str, tuple[float, float]]) -> None:
        """Use the nominal models ``nominal``: the configuration's design when they are its own."""
        if nominal == _model_pairs(self.config):
            if self._dob:
                d = self._design
                for i in range(self._n_phases):
                    for f, tfs in zip(self._filters(), (d.ff, d.ff_preview, d.f_theta, d.f_u, d.psi)):
                        f.set_phase(i, *tfs[i])
            self.nominal = dict(nominal)
            return
        for phase in PHASE_INDEX:
            if nominal[phase] != self.nominal[phase]:
                self._use_model(phase, *nominal[phase])

    def _filters(self):
        return (self._ff, self._ffp, self._fth, self._fu, self._psi)

    def step(self, theta_ref: float, theta: float, stance: bool, theta_ref_preview: float | None = None) -> float:
        """Compute the torque command of this sample [N m].

        Raises
        ------
        ValueError
            When ``theta_ref``, ``theta`` or a needed ``theta_ref_preview`` is not finite (the
            state is left unchanged).
        ControllerError
            When the torque is not finite; ``tau`` is then 0 until ``reset()``.
        """
        if not (math.isfinite(theta_ref) and math.isfinite(theta)):
            name = "theta_ref" if not math.isfinite(theta_ref) else "theta"
            raise ValueError(f"{name} must be finite, got {theta_ref if name == 'theta_ref' else theta!r}")
        if self.failed:
            raise ControllerError("controller failed earlier (non-finite torque); call reset()")
        if self.k == 0:
            self.uses_preview = self._use_ff and self.config.ff_preview and theta_ref_preview is not None
            self._check_preview(theta_ref_preview)
            self._warm_start(theta_ref, theta, theta_ref_preview)
        elif self.uses_preview:
            self._check_preview(theta_ref_preview)
        phase = 0 if (stance or self._n_phases == 1) else 1
        if not self._use_ff:
            r = theta_ref
        elif self.uses_preview:
            r = self._ffp.step(theta_ref_preview, phase)
        else:
            r = self._ff.step(theta_ref, phase)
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
        if self._dither_on:
            if self.k % self.config.dither_hold == 0:
                self._prbs, bit = prbs_step(self._prbs)
                self.dither = self.config.dither_amplitude if bit else -self.config.dither_amplitude
            u += self.dither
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
            raise ControllerError(f"non-finite torque at sample {self.k} (u_c={u_c!r}, d_hat={d_hat!r}); "
                                  "output set to 0")
        if self._dob:
            self._fu.xh[0] = tau
            self.theta_hat = theta + self._psi.step(tau, phase) if self._psi_on else theta
        else:
            self.theta_hat = theta
        self.r, self.u_c, self.d_hat, self.tau, self.saturated = r, u_c, d_hat, tau, sat
        self.k += 1
        if self.adaptation is not None:
            self._adapt(theta, stance, tau)
        return tau

    def _adapt(self, theta: float, stance: bool, tau: float) -> None:
        """The adaptation's step; an update it calls for that the design refuses is left out
        (counted)."""
        update = self.adaptation.step(theta, stance, tau, self.nominal)
        if update is not None:
            phase, J, B = update
            try:
                self._use_model(phase, J, B)
            except ValueError:
                self.adaptation.refused[phase] += 1

    def _check_preview(self, theta_ref_preview: float | None) -> None:
        if self.uses_preview and (theta_ref_preview is None or not math.isfinite(theta_ref_preview)):
            raise ValueError(f"theta_ref_preview must be finite at every step once it was given, got "
                             f"{theta_ref_preview!r}")

    def _warm_start(self, theta_ref: float, theta: float, theta_ref_preview: float | None) -> None:
        self._e_prev = theta_ref - theta
        if self._dob:
            self._ff.fill(theta_ref, theta_ref)  # Ff(1) = 1
            preview = theta_ref_preview if self.uses_preview else theta_ref
            self._ffp.fill(preview, preview)
            self._fth.fill(theta, 0.0)  # F_theta(1) = 0 (it contains the 1 - z^-1 of Ao)
            self._fu.fill(0.0, 0.0)
            self._psi.fill(0.0, 0.0)

    # -- state as plain data ---------------------------------------------------------------------
    def get_state(self) -> dict:
        """Complete memory as plain data (JSON- and pickle-safe)."""
        st = {
            "config": _fixed_part(self.config.to_dict()),
            "k": self.k,
            "failed": self.failed,
            "uses_preview": self.uses_preview,
            "e_prev": self._e_prev,
            "prbs": self._prbs,
            "outputs": [self.r, self.u_c, self.d_hat, self.theta_hat, self.dither, self.tau, self.saturated],
            "nominal": [list(self.nominal[ph]) for ph in PHASE_INDEX],
        }
        if self._dob:
            st["filters"] = {name: getattr(self, name).get_state() for name in ("_ff", "_ffp", "_fth", "_fu", "_psi")}
        if self.adaptation is not None:
            st["adaptation"] = self.adaptation.get_state()
        return st

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` of a controller with the same configuration
        (the tunable nominal models may differ: the state's are used)."""
        if state.get("config") != _fixed_part(self.config.to_dict()):
            raise ValueError("controller state was saved with a different configuration")
        nominal = {ph: (float(state["nominal"][i][0]), float(state["nominal"][i][1]))
                   for i, ph in enumerate(PHASE_INDEX)}
        self._install(nominal)
        self.k = int(state["k"])
        self.failed = bool(state["failed"])
        self.uses_preview = bool(state["uses_preview"])
        self._e_prev = float(state["e_prev"])
        self._prbs = int(state["prbs"])
        r, u_c, d_hat, theta_hat, dither, tau, sat = state["outputs"]
        self.r, self.u_c, self.d_hat, self.theta_hat, self.dither, self.tau = map(
            float, (r, u_c, d_hat, theta_hat, dither, tau))
        self.saturated = bool(sat)
        if self._dob:
            for name, fs in state["filters"].items():
                getattr(self, name).set_state(fs)
        if self.adaptation is not None:
            self.adaptation.set_state(state["adaptation"])


def _fixed_part(config: dict) -> dict:
    """A configuration less its tunable parameters."""
    return {k: v for k, v in config.items() if k not in _TUNABLE}
