"""Robustness of a controller's loop to its nominal model: a map over nominal / true J and B.

:func:`robustness_map` closes the loop of one controller configuration, frozen in each phase,
around the linear knee of :mod:`gacpp.core.analysis` (default: the walkon plant's linear part)
for a grid of ratios ``nominal / true`` of J and B (default 1/4 .. 4, every quarter octave) and
reports the largest closed-loop pole modulus, the stable region (modulus < 1) and, per J ratio,
the B ratio from which the loop is unstable (bisected between the grid points). The loops are
those of the controller's own design (its allowance form and ``loop_delay``). It also takes the
bounds the controller's adaptation holds its nominal models to (the ``adapt_*`` parameters of
the configuration, :data:`GUARD_PARAMETERS`: factors of the initial value, rate limits per
update, the margin on B) and says which ratios they let the nominal reach, whether all of those
are stable, and how far the B estimate must be off for the nominal to reach an unstable one.

What varies
-----------
By default the controller's nominal J and B are scaled by the ratio and the plant is kept: that
is what an adaptive nominal moves (its guards bound it to factors of its initial value), and the
plant stays physical (scaling the plant's swing J by 1/4 would put it below the motor side's
inertia). The reverse, the plant's J and B divided by the ratio with the nominal kept
(``vary="plant"``), is not the same loop: the PD gains, the transmission and the torque lag are
absolute, not relative to the nominal (measured: at a swing B ratio of 2 the largest pole is 1.017
with the nominal scaled, 1.044 with the plant scaled).

Speed: the characteristic polynomials (those of :func:`gacpp.core.analysis.closed_loop_poles`)
of all cells are rooted as one stack of companion matrices; the default map and the guards' box
take under a second (the result's ``loops`` and ``time_s`` say how many loops and how long).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from types import MappingProxyType

import numpy as np

from gacpp.core.analysis import (
    PlantModel,
    _add,
    _finite,
    _sub,
    analyze,
    format_analysis,
    format_loop_analysis,
    loop_analysis,
    plant_model,
    two_inertia_plant,
    two_inertia_plants,
)
from gacpp.core.controller import ControllerConfig
from gacpp.core.design import dob_filters, pd_filter, polymul, q_filter
from gacpp.core.models import DiscreteModel, PhaseModel, discretize, phase_models
from gacpp.core.parameters import BY_NAME, check_value

__all__ = ["ROBUSTNESS_RATIOS", "ROBUSTNESS_VARY", "GUARD_PARAMETERS", "ADAPTIVE_GUARDS", "guards_of",
           "robustness_map", "format_robustness", "analyze_report"]

TF = tuple[tuple[float, ...], tuple[float, ...]]

#: The ratios of the map: 2^(k/4), every quarter octave from 1/4 to 4 (0.25, 0.5, 1, 2 and 4 exact).
ROBUSTNESS_RATIOS = tuple(2.0 ** (k / 4) for k in range(-8, 9))

#: The guards of the adaptive nominal models (:mod:`gacpp.core.adapt`), each a controller parameter:
#: the nominal J and B stay within ``factor_min .. factor_max`` of their initial values and change
#: per update by at most ``x rate_up`` and ``/ rate_down``, at most one update every
#: ``update_rows`` samples of a phase; the nominal B is ``b_margin`` times the estimate.
GUARD_PARAMETERS = MappingProxyType({"factor_min": "adapt_min_factor", "factor_max": "adapt_max_factor",
                                     "rate_up": "adapt_rate_up", "rate_down": "adapt_rate_down",
                                     "update_rows": "adapt_interval", "b_margin": "adapt_b_margin"})

#: The guards' defaults: those of the parameter table (:data:`gacpp.core.parameters.BY_NAME`).
ADAPTIVE_GUARDS = MappingProxyType({key: BY_NAME[name].default for key, name in GUARD_PARAMETERS.items()})


def guards_of(cfg: ControllerConfig) -> dict:
    """The guards of ``cfg``'s adaptation, ``{key of GUARD_PARAMETERS: value}``."""
    return {key: getattr(cfg, name) for key, name in GUARD_PARAMETERS.items()}

#: What the map varies: ``nominal`` scales the controller's nominal J and B and keeps the plant;
#: ``plant`` scales the plant's J and B by the inverse ratio and keeps the nominal at its value.
ROBUSTNESS_VARY = ("nominal", "plant")

_VARY_WHY = {
    "nominal": "the controller's nominal J, B scaled by the ratio, the plant fixed: what an adaptive "
               "nominal moves (its guards bound it to factors of its initial value), and the plant stays "
               "physical (the motor side's inertia must stay below the load's J)",
    "plant": "the plant's J, B divided by the ratio, the controller's nominal fixed (a wearer other than "
             "the model); cells whose load J would fall below the motor side's inertia are left out",
}


def _batch_max_modulus(chars: list) -> np.ndarray:
    """Largest root modulus of each characteristic polynomial (ascending powers of ``z^-1``), all
    computed as the eigenvalues of one stack of companion matrices."""
    n = max(len(c) for c in chars)
    P = np.zeros((len(chars), n))
    for i, c in enumerate(chars):
        P[i, :len(c)] = c
    lead = np.abs(P).max(axis=1, keepdims=True) * 1e-14
    keep = int(np.max(np.nonzero(np.any(np.abs(P) > lead, axis=0))[0])) + 1 if P.size else 1
    P = P[:, :keep]                    # z^-(keep-1) ... the trailing all-zero columns are roots at 0
    deg = keep - 1
    if deg < 1:
        return np.zeros(len(chars))
    C = np.zeros((len(chars), deg, deg))
    C[:, 0, :] = -P[:, 1:] / P[:, :1]
    C[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
    return np.max(np.abs(np.linalg.eigvals(C)), axis=1)


def _loop_char(cfg: ControllerConfig, nominal: DiscreteModel | None, actual: TF, q, cfb) -> tuple:
    """Characteristic polynomial of :func:`closed_loop_poles` with a given nominal model and Q (the
    filters of the controller's design for that model: :func:`gacpp.core.design.dob_filters` with
    the configuration's allowance form and ``loop_delay``)."""
    Bp, Ap = actual
    if nominal is None:   # PD: no nominal model
        return _add(Ap, polymul(Bp, cfb))
    form = cfg.allowance if cfg.mode == "gacpp" else None
    (nth, dth), (nu, du) = dob_filters(nominal, q, form, cfg.alpha0, cfg.loop_delay)
    return _add(polymul(Ap, dth, _sub(du, nu)), polymul(Bp, _add(polymul(cfb, dth), nth), du))


def _nominal_of(cfg: ControllerConfig, phase: str) -> DiscreteModel | None:
    """The nominal model the loop of ``cfg`` uses in ``phase`` (None for PD)."""
    if cfg.mode == "pd":
        return None
    models = phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing,
                          B_swing=cfg.B_swing)
    return models[cfg.nominal if cfg.mode == "dob" else phase]


class _PhaseLoops:
    """The loop of ``cfg`` in one phase, evaluated for many (J ratio, B ratio) pairs at once."""

    def __init__(self, cfg: ControllerConfig, plant: PlantModel, phase: str, vary: str) -> None:
        self.cfg, self.plant, self.phase, self.vary = cfg, plant, phase, vary
        Ts = cfg.Ts
        self.q = q_filter(cfg.q_cutoff_hz, Ts, cfg.q_order, cfg.q_rel_degree, cfg.q_discretization)
        self.cfb = pd_filter(cfg.Kp, cfg.Kd, Ts)
        self.nom = _nominal_of(cfg, phase)
        self.J0, self.B0 = getattr(plant, f"J_{phase}"), getattr(plant, f"B_{phase}")
        self.fixed = two_inertia_plant(plant, phase, Ts) if vary == "nominal" else None
        self.count = 0

    def exists(self, rj: float) -> bool:
        """False where the plant's load J would not exceed the motor side's inertia."""
        return self.vary == "nominal" or not self.plant.compliance or self.J0 / rj > self.plant.motor_inertia

    def moduli(self, pairs) -> np.ndarray:
        """Largest closed-loop pole modulus for each ``(J ratio, B ratio)``; NaN where no plant exists."""
        pairs = list(pairs)
        out = np.full(len(pairs), np.nan)
        idx = [n for n, (rj, _) in enumerate(pairs) if self.exists(rj)]
        if not idx:
            return out
        Ts, nom = self.cfg.Ts, self.nom
        if self.vary == "nominal":
            chars = [_loop_char(self.cfg, None if nom is None else
                                discretize(PhaseModel(nom.J * pairs[n][0], nom.B * pairs[n][1]), Ts),
                                self.fixed, self.q, self.cfb) for n in idx]
        else:   # the plant's J, B divided by the ratio
            models = [dataclasses.replace(self.plant, **{f"J_{self.phase}": self.J0 / pairs[n][0],
                                                         f"B_{self.phase}": self.B0 / pairs[n][1]}) for n in idx]
            chars = [_loop_char(self.cfg, nom, actual, self.q, self.cfb)
                     for actual in two_inertia_plants(models, self.phase, Ts)]
        out[idx] = _batch_max_modulus(chars)
        self.count += len(idx)
        return out

    def grid(self, j_ratios, b_ratios) -> np.ndarray:
        """:meth:`moduli` over a grid, ``[i_J, i_B]``."""
        return self.moduli((rj, rb) for rj in j_ratios for rb in b_ratios).reshape(len(j_ratios), len(b_ratios))

    def crossings(self, j_ratios, b_ratios, moduli: np.ndarray, upward: bool, rtol: float = 1e-3) -> list:
        """Per J ratio, the B ratio where the modulus first reaches 1 going from B ratio 1 up (or
        down) the grid, refined by bisection in log(ratio) to ``rtol``; None when the loop stays
        stable to the grid's end (or a cell without a plant comes first)."""
        brackets = [_bracket(b_ratios, row, upward) for row in moduli]
        todo = [i for i, br in enumerate(brackets) if br is not None and br[0] is not None]
        while todo:
            mids = {i: math.sqrt(brackets[i][0] * brackets[i][1]) for i in todo}
            m = self.moduli((j_ratios[i], mids[i]) for i in todo)
            for i, v in zip(todo, m):
                lo, hi = brackets[i]
                brackets[i] = (mids[i], hi) if v < 1.0 else (lo, mids[i])
            todo = [i for i in todo if abs(math.log(brackets[i][1] / brackets[i][0])) > rtol]
        return [None if br is None else (br[1] if br[0] is not None else br[1]) for br in brackets]


def _bracket(ratios, moduli, upward: bool):
    """``(last stable ratio, first unstable ratio)`` from ratio 1 along the grid up (or down);
    ``(None, ratio)`` when the loop is unstable at the start; None when no crossing is on the grid."""
    r = np.asarray(ratios, float)
    m = np.asarray(moduli, float)
    start = int(np.argmin(np.abs(np.log(r))))
    idx = range(start, len(r)) if upward else range(start, -1, -1)
    prev = None
    for i in idx:
        if not math.isfinite(m[i]):
            return None
        if m[i] >= 1.0:
            return (None if prev is None else float(r[prev]), float(r[i]))
        prev = i
    return None


def _phase_map(loops: _PhaseLoops, j_ratios, b_ratios) -> dict:
    moduli = loops.grid(j_ratios, b_ratios)
    finite = np.isfinite(moduli)
    return {
        "max_modulus": [[_finite(v) for v in row] for row in moduli],
        "stable": [[bool(v < 1.0) if math.isfinite(v) else None for v in row] for row in moduli],
        "stable_fraction": float(np.mean(moduli[finite] < 1.0)) if finite.any() else None,
        "unstable_from_b_ratio": loops.crossings(j_ratios, b_ratios, moduli, True),
        "unstable_below_b_ratio": loops.crossings(j_ratios, b_ratios, moduli, False),
    }


def _updates(edge: float | None, rate: float) -> int | None:
    """Updates of at most ``x rate`` (or ``/ rate``) from the ratio 1 to ``edge`` (None: never)."""
    if edge is None or rate <= 1.0:
        return None
    return max(1, math.ceil(abs(math.log(edge)) / math.log(rate) - 1e-12))


def _guard_reach(loops: _PhaseLoops, guards: dict, n: int) -> dict:
    """What the guards let an adaptive nominal reach, for a wearer equal to the initial model:
    nominal / true ratios ``factor_min .. factor_max`` in J and B (``n`` log-spaced values each,
    1 and ``b_margin`` included), their stability, the range of B factors stable for every
    reachable J factor, how many updates the rate limits need to leave it from the initial value,
    whether the nominal B a right estimate gives (``b_margin`` x the true B) is stable for every
    reachable J, and by what factor the B estimate must exceed (fall below) the true B for the
    nominal to reach an unstable ratio."""
    lo, hi, margin = guards["factor_min"], guards["factor_max"], guards["b_margin"]
    marks = [1.0] + ([margin] if lo <= margin <= hi else [])
    ratios = np.unique(np.concatenate([np.exp(np.linspace(math.log(lo), math.log(hi), n)), marks])).tolist()
    m = loops.grid(ratios, ratios)
    i, j = np.unravel_index(int(np.nanargmax(m)), m.shape)
    up = [c for c in loops.crossings(ratios, ratios, m, True) if c is not None]
    down = [c for c in loops.crossings(ratios, ratios, m, False) if c is not None]
    b_hi = min(up) if up else None      # the first B factor above 1 unstable for some reachable J
    b_lo = max(down) if down else None
    stable_at_one = bool(np.all(m[:, ratios.index(1.0)] < 1.0))
    at_margin = loops.moduli((rj, margin) for rj in ratios)
    n_up, n_down = _updates(b_hi, guards["rate_up"]), _updates(b_lo, guards["rate_down"])
    rows = guards["update_rows"] * loops.cfg.Ts
    return {
        "ratios": ratios,
        "max_modulus": [[_finite(v) for v in row] for row in m],
        "all_stable": bool(np.all(m < 1.0)),
        "worst": {"modulus": float(m[i, j]), "j_ratio": float(ratios[i]), "b_ratio": float(ratios[j])},
        "stable_b_range": ([lo if b_lo is None else b_lo, hi if b_hi is None else b_hi] if stable_at_one else None),
        "unstable_from_b_ratio": b_hi,
        "unstable_below_b_ratio": b_lo,
        "updates_to_unstable_up": n_up,
        "updates_to_unstable_down": n_down,
        "time_to_unstable_up_s": None if n_up is None else n_up * rows,
        "time_to_unstable_down_s": None if n_down is None else n_down * rows,
        "margin_max_modulus": float(np.max(at_margin)),
        "margin_stable": bool(np.all(at_margin < 1.0)),
        "estimate_over_true_to_unstable_up": None if b_hi is None else b_hi / margin,
        "estimate_over_true_to_unstable_down": None if b_lo is None else b_lo / margin,
    }


def _check_guards(cfg: ControllerConfig, guards: dict | None) -> dict:
    """The guards of ``cfg`` (:func:`guards_of`) with ``guards`` over them, each checked against
    its parameter's row (ValueError naming the guard, its parameter, the value and the bound)."""
    g = {**guards_of(cfg), **(guards or {})}
    unknown = sorted(set(g) - set(GUARD_PARAMETERS))
    if unknown:
        raise ValueError(f"guards has no entry {unknown}; known: {sorted(GUARD_PARAMETERS)}")
    for key, name in GUARD_PARAMETERS.items():
        try:
            check_value(name, g[key])
        except ValueError as exc:
            raise ValueError(f"guards {key}: {exc}") from None
    return {k: (int(v) if k == "update_rows" else float(v)) for k, v in g.items()}


def _check_ratios(name: str, ratios) -> tuple:
    r = tuple(float(x) for x in ratios)
    if len(r) < 2 or not all(math.isfinite(x) and 0 < x < 1e6 for x in r) or list(r) != sorted(set(r)):
        raise ValueError(f"{name} must be at least two increasing ratios in (0, 1e6), got {ratios!r}")
    return r


def robustness_map(cfg: ControllerConfig | None = None, plant: PlantModel | None = None, *,
                   j_ratios=ROBUSTNESS_RATIOS, b_ratios=ROBUSTNESS_RATIOS, vary: str = "nominal",
                   guards: dict | None = None, guard_points: int = 9) -> dict:
    """Largest closed-loop pole modulus of ``cfg``'s loop over nominal / true J and B ratios, per phase.

    Parameters
    ----------
    cfg : ControllerConfig, optional
        The controller (default :class:`ControllerConfig`: GACPP, DC-matched allowance); its
        nominal J, B of each phase are the ratio 1.
    plant : PlantModel, optional
        The linear knee (default: the walkon plant's linear part); its J, B are the true ones.
    j_ratios, b_ratios : sequence of float
        Nominal / true ratios of J and B [-] (default :data:`ROBUSTNESS_RATIOS`, 1/4 .. 4).
    vary : {"nominal", "plant"}
        Which side the ratio scales (:data:`ROBUSTNESS_VARY`): the controller's nominal (default),
        or the plant by the inverse ratio.
    guards : dict, optional
        Guards of the adaptive nominal over ``cfg``'s own (:func:`guards_of`: its ``adapt_*``
        parameters; the keys of :data:`GUARD_PARAMETERS`), e.g. ``{"factor_max": 2.0}``.
    guard_points : int
        Values per axis of the guards' reachable box (default 9, and 1).

    Returns
    -------
    dict
        ``{"vary", "why", "mode", "allowance", "j_ratios", "b_ratios", "guards", "loops", "time_s",
        "phases": {phase: {"max_modulus": [[...]] (rows J ratio, columns B ratio), "stable",
        "stable_fraction", "unstable_from_b_ratio" (per J ratio: the B ratio above 1 from which
        the loop is unstable, interpolated, None if stable up to the grid's end),
        "unstable_below_b_ratio", "unstable_from_j_ratio", "unstable_below_j_ratio" (per B
        ratio), "guards": {...}}}}``; the guards' entry is :func:`_guard_reach`'s (always with the
        nominal varying: the guards move the nominal).
    """
    cfg = cfg or ControllerConfig()
    cfg.validate()
    plant = plant or plant_model()
    plant.validate()
    if vary not in ROBUSTNESS_VARY:
        raise ValueError(f"vary must be one of {ROBUSTNESS_VARY}, got {vary!r}")
    j_ratios, b_ratios = _check_ratios("j_ratios", j_ratios), _check_ratios("b_ratios", b_ratios)
    g = _check_guards(cfg, guards)
    if isinstance(guard_points, bool) or not (isinstance(guard_points, int) and 2 <= guard_points <= 101):
        raise ValueError(f"guard_points must be an integer from 2 to 101, got {guard_points!r}")
    t0 = time.perf_counter()
    phases = {}
    loops = 0
    for phase in ("stance", "swing"):
        grid = _PhaseLoops(cfg, plant, phase, vary)
        phases[phase] = _phase_map(grid, j_ratios, b_ratios)
        nominal = grid if vary == "nominal" else _PhaseLoops(cfg, plant, phase, "nominal")
        phases[phase]["guards"] = _guard_reach(nominal, g, guard_points)
        loops += grid.count + (nominal.count if nominal is not grid else 0)
    return {"vary": vary, "why": _VARY_WHY[vary], "mode": cfg.mode,
            "allowance": cfg.allowance if cfg.mode == "gacpp" else None, "ratio": "nominal / true",
            "j_ratios": list(j_ratios), "b_ratios": list(b_ratios), "guards": g, "loops": loops,
            "time_s": time.perf_counter() - t0, "phases": phases}


def _coarse(ratios) -> list[int]:
    """Indices of the grid's ratios nearest to the powers of two within its range."""
    r = np.log2(np.asarray(ratios, float))
    want = np.arange(math.ceil(r[0] - 1e-9), math.floor(r[-1] + 1e-9) + 1)
    idx = sorted({int(np.argmin(np.abs(r - w))) for w in want}) if want.size else []
    return idx if len(idx) >= 2 else list(range(len(ratios)))


def _x(v: float | None, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}g}"


def _format_guards(phase: str, g: dict, guards: dict) -> str:
    worst = g["worst"]
    if g["all_stable"]:
        head = f"  {phase}: every reachable nominal is stable (largest |z| {worst['modulus']:.4f})"
    else:
        head = (f"  {phase}: NOT all stable: worst |z| {worst['modulus']:.4f} at J x{worst['j_ratio']:.3g}, "
                f"B x{worst['b_ratio']:.3g}")
    rng = g["stable_b_range"]
    parts = [head]
    if rng is None:
        return head + "; unstable already at the initial B for some reachable J"
    if not g["all_stable"]:
        parts.append(f"stable for every reachable J while the nominal B stays within x{rng[0]:.3g} .. x{rng[1]:.3g}")
    for side, word, rate in (("up", "from", guards["rate_up"]), ("down", "below", guards["rate_down"])):
        edge = g[f"unstable_{word}_b_ratio"]
        if edge is not None:
            n, t = g[f"updates_to_unstable_{side}"], g[f"time_to_unstable_{side}_s"]
            step = f"x{rate:g}" if side == "up" else f"/{rate:g}"
            when = "never (no rate)" if n is None else f"in {n} update(s) ({t:.3g} s) at {step} per update"
            est = g[f"estimate_over_true_to_unstable_{side}"]
            parts.append(f"unstable {word} B x{edge:.3g} (the worst J), reached from x1 {when}, by a B estimate "
                         f"{est:.3g} x the true B")
    margin = guards["b_margin"]
    verdict = "stable" if g["margin_stable"] else "NOT stable"
    parts.append(f"a right B estimate gives B x{margin:g}: {verdict} for every reachable J "
                 f"(largest |z| {g['margin_max_modulus']:.4f})")
    return "; ".join(parts)


def format_robustness(result: dict) -> str:
    """Text form of :func:`robustness_map`: per phase a table of the largest pole modulus at the
    grid's powers of two, the B ratio from which each J ratio's loop is unstable, and what the
    adaptive guards reach."""
    jr, br = result["j_ratios"], result["b_ratios"]
    allowance = f", {result['allowance']} allowance" if result["allowance"] else ""
    g = result["guards"]
    lines = [f"Robustness to the nominal model ({result['mode']}{allowance}; ratio = nominal / true: "
             f"{result['why']}): largest closed-loop pole modulus, stable below 1; {result['loops']} loops in "
             f"{result['time_s']:.2g} s"]
    ij, ib = _coarse(jr), _coarse(br)
    for phase, p in result["phases"].items():
        m = p["max_modulus"]
        lines += ["", f"{phase}: |z| max, rows J ratio, columns B ratio",
                  "  " + "J \\ B".rjust(7) + "".join(f"{br[k]:>8.3g}" for k in ib)]
        for i in ij:
            lines.append("  " + f"{jr[i]:>7.3g}" + "".join(f"{_x(m[i][k], 4):>8}" for k in ib))
        one = int(np.argmin(np.abs(np.log(br))))
        at_one = [m[i][one] is not None and m[i][one] >= 1.0 for i in ij]

        def edge(i, value, unstable):
            return f"J x{jr[i]:.3g}: " + ("at 1" if unstable else _x(value))

        ups = ", ".join(edge(i, p["unstable_from_b_ratio"][i], u) for i, u in zip(ij, at_one))
        downs = [p["unstable_below_b_ratio"][i] for i in ij]
        below = ("stable down to the grid's B ratio " f"{br[0]:.3g}" if all(d is None for d in downs) else
                 "unstable below B ratio " + ", ".join(edge(i, d, u) for i, d, u in zip(ij, downs, at_one)))
        frac = p["stable_fraction"]
        lines.append(f"  unstable from B ratio ('-': stable up to {br[-1]:.3g}): {ups}; {below}; "
                     f"stable: {'-' if frac is None else f'{100 * frac:.0f}'} % of the grid")
    lines += ["", f"Adaptive guards (nominal J, B within x{g['factor_min']:g} .. x{g['factor_max']:g} of the initial "
              f"model, at most x{g['rate_up']:g} up and /{g['rate_down']:g} down per update, one update per "
              f"{g['update_rows']} samples of a phase, nominal B = {g['b_margin']:g} x the estimate: the controller's "
              "adapt_* parameters; a wearer equal to the initial model, so the ratios reached are the factors):"]
    lines += [_format_guards(phase, p["guards"], g) for phase, p in result["phases"].items()]
    return "\n".join(lines)


def analyze_report(cfg: ControllerConfig | None = None, plant: PlantModel | None = None, *, as_json: bool = False,
                   robustness: dict | None = None) -> str:
    """What ``gacpp analyze`` prints: :func:`gacpp.core.analysis.analyze`,
    :func:`gacpp.core.analysis.loop_analysis` and :func:`robustness_map` of ``cfg`` (and
    ``plant``) as text, or as one JSON object (``analyze``'s keys, ``loop`` and ``robustness``);
    ``robustness`` is a map already computed (default: :func:`robustness_map` with its defaults)."""
    cfg = cfg or ControllerConfig()
    zeros, loop = analyze(cfg), loop_analysis(cfg, plant)
    rob = robustness if robustness is not None else robustness_map(cfg, plant)
    if as_json:
        return json.dumps({**zeros, "loop": loop, "robustness": rob}, indent=2)
    return format_analysis(zeros) + "\n\n" + format_loop_analysis(loop) + "\n\n" + format_robustness(rob)
