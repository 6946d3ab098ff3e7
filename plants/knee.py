"""Hybrid knee-joint plant of the WalkON Suit (eqs. 1-2 of the paper) with switchable
hardware effects.

Rigid plant, theta = knee flexion (rad, 0 straight, positive flexing), tau = joint torque (N m)::

    stance:  J_st theta'' + B_st theta' = tau + m_st g l_st sin(theta) + d_h(t)
    swing:   J_sw theta'' + B_sw theta' = tau - m_sw g l_sw sin(theta) + d_h(t)

Switchable effects (all off in the ``ideal`` scenario, all on in ``walkon``):

* torque saturation at +-tau_max (always on);
* computation/bus delay: the torque command issued at t acts from t + delay_s;
* actuator lag: first-order current (torque) loop, tau_a' = w_a (v - tau_a);
* transmission compliance: two-mass model, motor side J_m, spring k and damper c, load side
  J - J_m (Table 2's J is the total), damping B on the load side;
* load-side encoder quantisation;
* step-to-step variation of J and B (a new uniform draw within Table 2's min/max at the start
  of every phase segment);
* human disturbance d_h in stance: upper-body slant and crutch impacts;
* backlash: a dead zone (the transmission's play) in the two-mass transmission;
* Coulomb friction of the drive train (motor side with compliance, joint without).

Integration
-----------
The stance dynamics is stiff at the 1-ms control period: B_st / J_st = 2095 1/s, so explicit RK4
at h = 1 ms works at h*lambda = -2.1, close to its stability limit (-2.79), and is inaccurate
there; ``scipy.integrate.solve_ivp`` called per 1-ms step costs 0.4-1 ms (measured, DOP853 at
tight tolerances), far over the budget of a 1-kHz loop. The plant therefore uses its own
exponential integrator. The state equation of the current phase is written as::

    x' = L x + G v + e n(theta_load, t)

with L the linear part (damping, spring/damper, actuator lag and the gravity term linearised at
the angle of a 0.05-rad cell around the step's start angle), v the held (saturated, delayed)
command and n the scalar remainder ``+-m g l (sin(theta) - cos(theta_cell) theta) + d_h(t)``,
which enters the load acceleration row only (e = unit vector scaled by 1 / J_load). ETDRK4 (Cox
and Matthews, 2002) integrates the linear part and the constant held input exactly; its
phi-functions of hL and hL/2 come once per (phase parameters, cell, sub-step length) from the
exponential of an augmented block matrix (see :func:`phi_functions`) and are cached, so a step
costs three small matrix-vector products, four sines and a few scalings of fixed columns, in
plain Python floats. Keeping the linearised gravity in L matters: with the full gravity in n the
error at 1 ms was 2e-7 rad over 3 s, with it 4e-10 rad (``plants/README.md``).

Backlash and friction make the drive train piecewise linear (``drivetrain.py``): each
(sub-)step, at most a quarter period of the engaged transmission long, is integrated in the mode
of its start, and a sub-step that leaves its mode (``drivetrain.leaves_mode``) is halved, down to
``h / 2**_MODE_DEPTH``, so the mode change falls within the finest sub-step.
The halvings have a fixed depth, so a step costs at most ``2**(_MODE_DEPTH + 1) - 1`` kernel
calls whatever the state; the sub-step lengths come from a fixed set, so their coefficients are cached.

The parameters are in ``config.py``, the linear models in ``drivetrain.py``, the human
disturbance in ``disturbance.py``, the phi-functions and kernels in ``integrators.py``.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
from fractions import Fraction
from typing import Any

import numpy as np

from .config import KneePlantConfig
from .disturbance import draw_events, human_torque
from .drivetrain import NO_MODE, contact_frequency, layout, leaves_mode, linear_model, mode_of
from .integrators import coefficients, step_any, step_rigid

__all__ = ["KneePlant", "STATE_VERSION"]

logger = logging.getLogger(__name__)

#: Version of the dictionary layout returned by :meth:`KneePlant.get_state`.
STATE_VERSION = 1

# Relative tolerance (fraction of the step) below which a delayed command's activation instant
# is taken to coincide with a step boundary: it absorbs rounding in k*h grids, so a delay that
# is a multiple of h never creates sub-steps of a few 1e-19 s.
_SNAP = 1e-9
# Coefficient sets kept per plant (phase parameters x linearisation cell x sub-step length, and
# x mode with backlash or friction).
_CACHE_SIZE = 512
_CACHE_SIZE_MODAL = 4096
# Width (rad) of the cells of the gravity linearisation angle, see KneePlant._coefficients.
_CELL = 0.05
# Halvings of a sub-step that leaves its drive-train mode (h / 64 at depth 6).
_MODE_DEPTH = 6


class KneePlant:
    """Hybrid knee plant with an exponential (ETDRK4) integrator.

    Parameters
    ----------
    config : KneePlantConfig or None
        Parameters; None gives the ``ideal`` defaults. The configuration is validated and
        copied: later changes to the passed object have no effect.

    Notes
    -----
    A phase segment starts at the first step and at every step whose ``stance`` differs from
    the previous step's. At a segment start the J and B of the new phase are drawn (variation
    on), times the wearer's factors (``KneePlantConfig.wearer_factors``), and, in stance, the
    human-disturbance events of that stance (disturbance on). Before the first step J and B
    report the stance values and d_human is 0.
    """

    def __init__(self, config: KneePlantConfig | None = None) -> None:
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._setup(KneePlantConfig() if config is None else config)
        self.reset()

    # ------------------------------------------------------------------ setup
    def _setup(self, config: KneePlantConfig) -> None:
        config.validate()
        cfg = dataclasses.replace(config)
        self._cfg = cfg
        self._cache.clear()
        self._rates: dict = {}
        lay = self._layout = layout(cfg)
        self._compliance = lay.compliance
        self._actuator = lay.actuator
        self._ith, self._iom, self._ita, self._n = lay.ith, lay.iom, lay.ita, lay.n
        self._modal = lay.modal
        self._cache_size = _CACHE_SIZE_MODAL if lay.modal else _CACHE_SIZE
        self._tau_max = float(cfg.tau_max)
        self._delay = bool(cfg.delay)
        self._D = float(cfg.delay_s)
        self._quant = bool(cfg.quantization)
        self._q = 2.0 * math.pi / int(cfg.encoder_counts)
        self._variation = bool(cfg.variation)
        self._disturbance = bool(cfg.disturbance)
        self._mgl_st = float(cfg.m_stance) * float(cfg.g) * float(cfg.l_stance)
        self._mgl_sw = float(cfg.m_swing) * float(cfg.g) * float(cfg.l_swing)
        if lay.modal:
            self._advance = self._advance_modal
        elif self._n == 2:
            self._advance = self._advance2
        else:
            self._advance = self._advance_n
        self._inv_cell = 1.0 / _CELL

    @property
    def config(self) -> KneePlantConfig:
        """A copy of the plant's configuration."""
        return dataclasses.replace(self._cfg)

    def reset(self) -> None:
        """Return to the state of a freshly constructed instance (same configuration, seed)."""
        cfg = self._cfg
        th0, om0 = float(cfg.theta0), float(cfg.omega0)
        x = [0.0] * self._n
        x[self._ith] = th0
        x[self._iom] = om0
        if self._compliance:
            x[0], x[1] = th0, om0
        self._x = x
        self._t_base = float(cfg.t0)       # time at the start of the current run of equal h
        self._t_base_lo = 0.0              # compensation term of that sum (Neumaier)
        self._h_run = 0.0
        self._n_run = 0
        self._run_id = 0
        self._stance: bool | None = None
        f_j, f_b = cfg.wearer_factors(True, float(cfg.t0))
        self._J, self._B = float(cfg.J_stance) * f_j, float(cfg.B_stance) * f_b
        self._f_contact = contact_frequency(self._cfg, self._layout, self._J)
        self._gk = self._mgl_st
        self._segment = 0
        self._segment_start = float(cfg.t0)
        self._v = 0.0                      # held command acting on the actuator input now
        self._tau_cmd = 0.0                # last saturated command issued
        self._pending: collections.deque = collections.deque()
        self._slant: tuple[float, float, float] | None = None
        self._pulses: tuple[tuple[float, float, float], ...] = ()
        self._dist_on = False              # disturbance active in the current segment
        self._coef_h = None                # coefficients of the full step h_run, current params
        self._cell = None                  # gravity linearisation cell of the current step
        seeds = np.random.SeedSequence(int(cfg.seed)).spawn(2)
        self._rng_var = np.random.Generator(np.random.PCG64(seeds[0]))
        self._rng_dist = np.random.Generator(np.random.PCG64(seeds[1]))

    # ------------------------------------------------------------------ outputs
    @property
    def t(self) -> float:
        """Plant time (s): t0 plus the steps taken (counted per run of equal step sizes)."""
        return self._t_base + (self._t_base_lo + self._n_run * self._h_run)

    @property
    def theta_true(self) -> float:
        """True load-side knee angle (rad)."""
        return self._x[self._ith]

    @property
    def theta(self) -> float:
        """Measured knee angle (rad): the load-side encoder output, quantised to a whole count
        (nearest count, zero calibrated to the middle of a count) when quantisation is on."""
        th = self._x[self._ith]
        if self._quant:
            q = self._q
            return q * math.floor(th / q + 0.5)
        return th

    @property
    def omega(self) -> float:
        """True load-side angular velocity (rad/s)."""
        return self._x[self._iom]

    @property
    def theta_motor(self) -> float:
        """Motor-side angle reflected to the joint (rad); equals theta_true without compliance."""
        return self._x[0]

    @property
    def omega_motor(self) -> float:
        """Motor-side angular velocity reflected to the joint (rad/s)."""
        return self._x[1]

    @property
    def tau_applied(self) -> float:
        """Torque acting on the joint at the end of the last step (N m): after saturation,
        delay and actuator lag."""
        if self._actuator:
            return self._x[self._ita]
        return self._v

    @property
    def tau_command(self) -> float:
        """Last command issued, after saturation (N m)."""
        return self._tau_cmd

    @property
    def d_human(self) -> float:
        """Human disturbance torque at the current time t (N m)."""
        if not self._dist_on:
            return 0.0
        return self._human(self.t)

    @property
    def J(self) -> float:
        """Actual total inertia of the current phase segment (kg m^2)."""
        return self._J

    @property
    def B(self) -> float:
        """Actual damping of the current phase segment (N m s/rad)."""
        return self._B

    @property
    def stance(self) -> bool | None:
        """Phase of the last step (None before the first step)."""
        return self._stance

    @property
    def segment(self) -> int:
        """Number of phase segments started so far."""
        return self._segment

    @property
    def segment_start(self) -> float:
        """Start time of the current phase segment (s)."""
        return self._segment_start

    @property
    def disturbance_events(self) -> dict[str, Any]:
        """Human-disturbance events of the current segment: ``slant`` (t_start s, ramp s,
        level N m) or None, and ``impacts`` [(onset s, duration s, peak N m), ...]."""
        return {"slant": self._slant, "impacts": list(self._pulses)}

    # ------------------------------------------------------------------ disturbance
    def _human(self, t: float) -> float:
        return human_torque(t, self._slant, self._pulses)

    def human_torque(self, t: float) -> float:
        """Human disturbance torque (N m) at time t under the current segment's events (zero
        in swing or with the disturbance off). For diagnostics and reference solutions."""
        if not self._dist_on:
            return 0.0
        return self._human(t)

    # ------------------------------------------------------------------ segments
    def _begin_segment(self, stance: bool, t: float) -> None:
        cfg = self._cfg
        self._stance = stance
        self._segment += 1
        self._segment_start = t
        if stance:
            lo_j, hi_j, lo_b, hi_b = cfg.J_stance_min, cfg.J_stance_max, cfg.B_stance_min, cfg.B_stance_max
            nom_j, nom_b = cfg.J_stance, cfg.B_stance
            self._gk = self._mgl_st
        else:
            lo_j, hi_j, lo_b, hi_b = cfg.J_swing_min, cfg.J_swing_max, cfg.B_swing_min, cfg.B_swing_max
            nom_j, nom_b = cfg.J_swing, cfg.B_swing
            self._gk = -self._mgl_sw
        f_j, f_b = cfg.wearer_factors(stance, t)   # the wearer's factors (1: Table 2's plant)
        if self._variation:
            rng = self._rng_var
            self._J = float(rng.uniform(float(lo_j), float(hi_j))) * f_j
            self._B = float(rng.uniform(float(lo_b), float(hi_b))) * f_b
        else:
            self._J, self._B = float(nom_j) * f_j, float(nom_b) * f_b
        self._coef_h = None
        self._f_contact = contact_frequency(self._cfg, self._layout, self._J)
        self._dist_on = self._disturbance and stance
        if self._dist_on:
            self._slant, self._pulses = draw_events(self._rng_dist, cfg, t)
        else:
            self._slant = None
            self._pulses = ()
        logger.debug("segment %d at t=%.6f s: %s, J=%.6g, B=%.6g", self._segment, t,
                     "stance" if stance else "swing", self._J, self._B)

    # ------------------------------------------------------------------ coefficients
    def _coefficients(self, h: float, mode: tuple[int, int] = NO_MODE) -> tuple:
        """ETDRK4 coefficients for the current phase parameters, the current gravity
        linearisation cell, the drive-train mode and step length h (cached)."""
        key = (self._J, self._B, self._gk, self._cell, h, mode)
        coef = self._cache.get(key)
        if coef is not None:
            self._cache.move_to_end(key)
            return coef
        gc = self._gk * math.cos(self._cell * _CELL)
        L, G, e, w = linear_model(self._cfg, self._layout, self._J, self._B, gc, mode)
        coef = coefficients(L, G, e, w, h, gc)
        self._cache[key] = coef
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        if self._layout.friction:  # the friction velocity's row, for leaves_mode's rates
            if len(self._rates) > self._cache_size:  # both at once: no cached coef without its row
                self._rates.clear()
                self._cache = collections.OrderedDict({key: coef})
            i = self._layout.ifr
            self._rates[key[:4] + key[5:]] = (tuple(L[i].tolist()), float(G[i]), float(w[i]), float(e[i]), gc)
        return coef

    # ------------------------------------------------------------------ kernels
    def _advance2(self, v: float, t: float, h: float, coef: tuple) -> None:
        """One ETDRK4 step of the rigid plant without actuator (x = theta, omega)."""
        self._x = step_rigid(self._x, v, t, h, coef, self._gk, self._human if self._dist_on else None)

    def _advance_n(self, v: float, t: float, h: float, coef: tuple) -> None:
        """One ETDRK4 step for any state layout."""
        self._x = step_any(self._x, v, t, h, coef, self._gk, self._human if self._dist_on else None,
                           self._ith)

    def _acceleration(self, mode: tuple[int, int], x: list[float], v: float, t: float) -> float:
        """Rate of the friction velocity in a mode at state x (the row kept by _coefficients)."""
        Lr, g, w, e, gc = self._rates[(self._J, self._B, self._gk, self._cell, mode)]
        acc = sum(a * b for a, b in zip(Lr, x)) + g * v + w
        if e:
            th = x[self._ith]
            acc += e * (self._gk * math.sin(th) - gc * th + (self._human(t) if self._dist_on else 0.0))
        return acc

    def _advance_modal(self, v: float, t: float, h: float, coef: tuple | None = None) -> None:
        """Integrate [t, t + h] through the drive-train modes (backlash, friction): in the mode
        of the start; a sub-step that leaves its mode (:func:`plants.drivetrain.leaves_mode`) is
        redone as two halves, down to ``h / 2**_MODE_DEPTH``, which is kept as it is (``coef``
        is not used: each sub-step takes the coefficients of its mode). The first sub-steps are
        at most a quarter period of the contact resonance long. At most
        ``2**(_MODE_DEPTH + 1) - 1`` kernel calls (a full binary tree of halvings)."""
        lay = self._layout
        hum = self._human if self._dist_on else None
        ith, gk = self._ith, self._gk
        # sub-steps of at most a quarter period of the transmission's contact resonance, so that
        # the cubic interpolants of leaves_mode follow the oscillation (2**first of them)
        first = min(_MODE_DEPTH, max(0, math.ceil(math.log2(4.0 * h * self._f_contact)))) if self._f_contact else 0
        hs = h / (1 << first)
        todo = [(t + i * hs, hs, first) for i in range((1 << first) - 1, -1, -1)]  # last one first
        while todo:
            ts, hs, depth = todo.pop()
            x0 = self._x
            mode = mode_of(lay, x0)
            x1 = step_any(x0, v, ts, hs, self._coefficients(hs, mode), gk, hum, ith, True)
            if depth < _MODE_DEPTH:
                acc0 = acc1 = 0.0
                if lay.friction:
                    acc0, acc1 = self._acceleration(mode, x0, v, ts), self._acceleration(mode, x1, v, ts + hs)
                if leaves_mode(lay, mode, x0, x1, hs, acc0, acc1):
                    half = 0.5 * hs
                    todo.append((ts + half, half, depth + 1))
                    todo.append((ts, half, depth + 1))
                    continue
            self._x = x1

    # ------------------------------------------------------------------ stepping
    def step(self, tau: float, stance: bool, h: float) -> None:
        """Integrate over [t, t + h] with the command held and the phase held.

        Parameters
        ----------
        tau : float
            Torque command (N m), held over the step; saturated at +-tau_max; with the delay
            on it acts from t + delay_s.
        stance : bool
            Gait phase of the load side over the step (True stance, False swing).
        h : float
            Step length (s), > 0. Steps of different lengths may be mixed.

        Raises
        ------
        ValueError
            If tau is not finite or h is not a finite positive number; the state is unchanged.
        """
        if not math.isfinite(tau):
            raise ValueError(f"KneePlant.step: tau = {tau!r}: expected a finite torque (N m)")
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"KneePlant.step: h = {h!r}: expected a finite step > 0 (s)")
        tm = self._tau_max
        u = float(tau)
        if u > tm:
            u = tm
        elif u < -tm:
            u = -tm
        if h != self._h_run:
            self._close_run()
            self._h_run = float(h)
            self._n_run = 0
            self._run_id += 1
            self._coef_h = None
        t = self._t_base + (self._t_base_lo + self._n_run * self._h_run)
        st = bool(stance)
        if st is not self._stance:
            self._begin_segment(st, t)
        cell = math.floor(self._x[self._ith] * self._inv_cell + 0.5)
        if cell != self._cell:
            self._cell = cell
            self._coef_h = None
        self._tau_cmd = u
        if self._delay:
            self._step_delayed(u, t, h)
        else:
            self._v = u
            self._advance(u, t, h, self._full_step_coefficients(h))
        self._n_run += 1

    def _full_step_coefficients(self, h: float) -> tuple | None:
        """Coefficients of a whole step h (kept until the parameters or the cell change); None
        with backlash or friction, whose sub-steps take those of their mode."""
        if self._modal:
            return None
        coef = self._coef_h
        if coef is None:
            coef = self._coef_h = self._coefficients(h)
        return coef

    def _sub_step(self, v: float, t: float, h: float) -> None:
        """Integrate a part [t, t + h] of a step (delayed command activating inside it)."""
        self._advance(v, t, h, None if self._modal else self._coefficients(h))

    def _close_run(self) -> None:
        """Add the finished run's duration n_run * h_run to the base time, compensated, so
        that mixing step sizes does not accumulate rounding (t stays within an ulp or two)."""
        n, h = self._n_run, self._h_run
        if n == 0:
            return
        inc = n * h
        # exact rounding error of the product (Fraction arithmetic, only at run changes)
        inc_err = float(Fraction(n) * Fraction(h) - Fraction(inc)) if n > 1 else 0.0
        hi = self._t_base
        total = hi + inc
        if abs(hi) >= abs(inc):
            err = (hi - total) + inc
        else:
            err = (inc - total) + hi
        self._t_base = total
        self._t_base_lo += err + inc_err

    def _step_delayed(self, u: float, t: float, h: float) -> None:
        pending = self._pending
        pending.append((self._run_id, self._n_run, t, u))
        D = self._D
        run, n_now, h_run = self._run_id, self._n_run, self._h_run
        tol = _SNAP * h
        pos = 0.0
        v = self._v
        while pending:
            r, n_issue, t_issue, value = pending[0]
            # Activation instant relative to the step start; within one run computed from step
            # counts, so it is the same number at every step of a constant-h run.
            off = D - (n_now - n_issue) * h_run if r == run else (t_issue + D) - t
            if off <= pos + tol:
                v = value
                pending.popleft()
                continue
            if off >= h - tol:
                break
            self._sub_step(v, t + pos, off - pos)
            pos = off
            v = value
            pending.popleft()
        if pos == 0.0:
            self._advance(v, t, h, self._full_step_coefficients(h))
        else:
            self._sub_step(v, t + pos, h - pos)
        self._v = v

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Complete memory of the plant as plain data (survives JSON and pickle).

        Returns
        -------
        dict
            Configuration, state vector, time bookkeeping, phase, drawn parameters,
            disturbance events, delay queue and both random generators' states.
        """
        return {
            "version": STATE_VERSION,
            "config": self._cfg.to_dict(),
            "x": list(self._x),
            "t_base": self._t_base,
            "t_base_lo": self._t_base_lo,
            "h_run": self._h_run,
            "n_run": self._n_run,
            "run_id": self._run_id,
            "stance": self._stance,
            "J": self._J,
            "B": self._B,
            "segment": self._segment,
            "segment_start": self._segment_start,
            "v": self._v,
            "tau_cmd": self._tau_cmd,
            "pending": [list(p) for p in self._pending],
            "slant": None if self._slant is None else list(self._slant),
            "pulses": [list(p) for p in self._pulses],
            "dist_on": self._dist_on,
            "rng_variation": _plain(self._rng_var.bit_generator.state),
            "rng_disturbance": _plain(self._rng_dist.bit_generator.state),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by :meth:`get_state` (also after a JSON round trip): the
        continuation is bit-for-bit identical. The stored configuration is restored too.

        Raises
        ------
        ValueError
            If the dictionary is not a plant state of this version or is inconsistent.
        """
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"KneePlant.set_state: state version = {got!r}: expected a "
                             f"dictionary from get_state() with version {STATE_VERSION}")
        missing = [k for k in ("config", "x", "t_base", "t_base_lo", "h_run", "n_run",
                               "run_id", "stance", "J", "B", "segment", "segment_start", "v",
                               "tau_cmd", "pending", "slant", "pulses", "dist_on",
                               "rng_variation", "rng_disturbance") if k not in state]
        if missing:
            raise ValueError(f"KneePlant.set_state: missing key(s) {missing}")
        cfg = KneePlantConfig.from_dict(dict(state["config"]))
        if cfg != self._cfg:
            self._setup(cfg)
        x = [float(v) for v in state["x"]]
        if len(x) != self._n:
            raise ValueError(f"KneePlant.set_state: x has {len(x)} entries: expected "
                             f"{self._n} for this configuration")
        self._x = x
        self._t_base = float(state["t_base"])
        self._t_base_lo = float(state["t_base_lo"])
        self._h_run = float(state["h_run"])
        self._n_run = int(state["n_run"])
        self._run_id = int(state["run_id"])
        st = state["stance"]
        self._stance = None if st is None else bool(st)
        self._J = float(state["J"])
        self._B = float(state["B"])
        self._f_contact = contact_frequency(self._cfg, self._layout, self._J)
        self._gk = -self._mgl_sw if self._stance is False else self._mgl_st
        self._segment = int(state["segment"])
        self._segment_start = float(state["segment_start"])
        self._v = float(state["v"])
        self._tau_cmd = float(state["tau_cmd"])
        self._pending = collections.deque(
            (int(p[0]), int(p[1]), float(p[2]), float(p[3])) for p in state["pending"])
        sl = state["slant"]
        self._slant = None if sl is None else (float(sl[0]), float(sl[1]), float(sl[2]))
        self._pulses = tuple((float(p[0]), float(p[1]), float(p[2])) for p in state["pulses"])
        self._dist_on = bool(state["dist_on"])
        self._coef_h = None
        self._cell = None
        self._rng_var = np.random.Generator(np.random.PCG64())
        self._rng_var.bit_generator.state = _plain(state["rng_variation"])
        self._rng_dist = np.random.Generator(np.random.PCG64())
        self._rng_dist.bit_generator.state = _plain(state["rng_disturbance"])

    def __repr__(self) -> str:
        return f"KneePlant(t={self.t!r}, theta={self.theta_true!r}, stance={self._stance!r})"


def _plain(obj: Any) -> Any:
    """Deep copy of nested dicts/lists of plain scalars (numpy scalars become Python ones)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
