"""In-process walking closed loop (no FMU), in the master order of the role contract.

At each communication point ``t_k = k Ts``: the pattern gives ``theta_ref(t_k)`` and ``stance(t_k)``,
the plant gives ``theta(t_k)``; the controller steps and returns ``tau_k``; the plant then
integrates to ``t_k + Ts`` with ``tau_k`` held and the phase ``stance(t_k)``.  Row ``k`` of the
result holds every signal at ``t_k`` with the torque the controller issued there.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gacpp.core.controller import ControllerConfig, GacppController
from gacpp.cosim.metrics import summarize
from gacpp.cosim.params import coerce_field, parse_assignment
from gacpp.cosim.results import Result, steps_of
from gacpp.cosim.roles import ROLES
from gacpp.errors import ControllerError
from gacpp.plants import GaitConfig, GaitPattern, KneePlant, KneePlantConfig, scenario

__all__ = ["Setup", "make_setup", "apply_assignments", "simulate_inprocess", "UNITS"]

#: Unit of every recorded signal (SI; "1" for dimensionless or Boolean).
UNITS = {
    "time": "s",
    "theta_ref": "rad",
    "stance": "1",
    "theta_ref_preview": "rad",
    "theta": "rad",
    "omega": "rad/s",
    "theta_true": "rad",
    "tau": "N.m",
    "tau_applied": "N.m",
    "d_hat": "N.m",
    "r": "rad",
    "theta_hat": "rad",
    "u_c": "N.m",
    "dither": "N.m",
    "d_human": "N.m",
    "J": "kg.m2",
    "B": "N.m.s/rad",
    "J_stance_hat": "kg.m2",
    "B_stance_hat": "N.m.s/rad",
    "J_swing_hat": "kg.m2",
    "B_swing_hat": "N.m.s/rad",
}


@dataclass
class Setup:
    """Everything that defines a walking run."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    plant: KneePlantConfig = field(default_factory=lambda: scenario("walkon"))
    gait: GaitConfig = field(default_factory=GaitConfig)
    duration: float = 10.0
    scenario: str = "walkon"

    @property
    def Ts(self) -> float:
        return float(self.controller.Ts)

    @property
    def n_steps(self) -> int:
        n = round(self.duration / self.Ts)
        return int(n)

    def to_dict(self) -> dict:
        return {
            "controller": self.controller.to_dict(),
            "plant": self.plant.to_dict(),
            "gait": dataclasses.asdict(self.gait),
            "duration": self.duration,
            "scenario": self.scenario,
        }


def apply_assignments(config, role: str, assignments: dict[str, Any]):
    """A copy of the configuration dataclass with ``{name: value}`` set, each value converted by
    :func:`gacpp.cosim.params.coerce_field` (ValueError naming ``role.name``)."""
    names = {f.name for f in dataclasses.fields(config)}
    for name in assignments:
        if name not in names:
            raise ValueError(f"{role} has no parameter {name!r}; known: {', '.join(sorted(names))}")
    changes = {name: coerce_field(config, name, value, f"{role}.{name}") for name, value in assignments.items()}
    return dataclasses.replace(config, **changes)


def make_setup(
    mode: str = "gacpp",
    scenario_name: str = "walkon",
    duration: float = 10.0,
    sets: list[str] | tuple[str, ...] = (),
) -> Setup:
    """Build a :class:`Setup` from the command-line style arguments.

    ``sets`` are ``ROLE.NAME=VALUE`` strings applied to the controller, plant or gait
    configuration; values are converted to the field's type and validated.
    """
    by_role: dict[str, dict[str, str]] = {r: {} for r in ROLES}
    for text in sets:
        role, name, value = parse_assignment(text)
        by_role[role][name] = value
    ctrl = apply_assignments(ControllerConfig(mode=mode), "controller", by_role["controller"])
    ctrl.validate()
    plant = apply_assignments(scenario(scenario_name), "plant", by_role["plant"])
    plant.validate()
    gait = apply_assignments(GaitConfig(), "pattern", by_role["pattern"])
    gait.validate()
    steps_of(duration, ctrl.Ts, len(UNITS))
    return Setup(controller=ctrl, plant=plant, gait=gait, duration=float(duration), scenario=scenario_name)


def simulate_inprocess(setup: Setup, *, progress=None, controller: GacppController | None = None,
                       plant: KneePlant | None = None) -> Result:
    """Run the closed loop of controller, plant and pattern objects in this process.

    ``progress``, when given, is called as ``progress(k, n)`` every few hundred steps.
    ``controller``, when given, is the controller that runs instead of one made from
    ``setup.controller``, from its present state (e.g. with nominal models set by
    :meth:`GacppController.set_nominal`); its ``Ts`` must be the setup's. The result's
    configuration is then the controller's, and its summary says ``controller_given``.

    ``plant``, likewise, is a plant object that runs instead of one made from ``setup.plant``
    (e.g. a subclass whose parameters change during the run).

    The rows record the nominal models the controller used for each row's torque
    (``J_stance_hat`` ... ``B_swing_hat``); with the adaptation on, the summary has its checks,
    updates and refused updates per phase (``adaptation``).
    """
    if controller is not None and controller.config.Ts != setup.Ts:
        raise ValueError(f"the controller's Ts = {controller.config.Ts!r} s is not the setup's {setup.Ts!r} s")
    ctrl = controller if controller is not None else GacppController(setup.controller)
    plant = plant if plant is not None else KneePlant(setup.plant)
    pattern = GaitPattern(setup.gait)
    Ts, n = setup.Ts, setup.n_steps
    names = ["time", "theta_ref", "stance", "theta", "omega", "theta_true", "tau", "tau_applied",
             "d_hat", "r", "theta_hat", "u_c", "d_human", "J", "B", "theta_ref_preview", "dither",
             "J_stance_hat", "B_stance_hat", "J_swing_hat", "B_swing_hat"]
    rows = np.empty((n, len(names)))
    error = None
    t0 = time.perf_counter()
    reference = pattern.reference
    ahead = 2 * Ts  # the pattern FMU's theta_ref_preview: two samples ahead (its preview_s)
    step_c = ctrl.step
    step_p = plant.step
    nominal = ctrl.nominal
    for k in range(n):
        t = k * Ts
        theta_ref, stance = reference(t)
        preview = reference(t + ahead)[0]
        theta = plant.theta
        try:
            tau = step_c(theta_ref, theta, stance, preview)
        except ControllerError as exc:  # torque not finite: output 0, stop and report
            error = str(exc)
            rows = rows[:k]
            break
        (Js, Bs), (Jw, Bw) = nominal["stance"], nominal["swing"]  # in use for this step's torque
        rows[k] = (t, theta_ref, stance, theta, plant.omega, plant.theta_true, tau, plant.tau_applied,
                   ctrl.d_hat, ctrl.r, ctrl.theta_hat, ctrl.u_c, plant.d_human, plant.J, plant.B, preview, ctrl.dither,
                   Js, Bs, Jw, Bw)
        nominal = ctrl.nominal
        step_p(tau, stance, Ts)
        if progress is not None and k % 500 == 0:
            progress(k, n)
    wall = time.perf_counter() - t0
    data = {name: rows[:, i] for i, name in enumerate(names)}
    if len(rows):
        summary = summarize(data, Ts, ctrl.config.tau_max)
    else:
        summary = {"stable": False}
    if error:
        summary["stable"] = False
        summary["error"] = error
    if ctrl.adaptation is not None:
        a = ctrl.adaptation
        summary["adaptation"] = {ph: {"checks": a.checks[ph], "updates": a.updates[ph], "refused": a.refused[ph]}
                                 for ph in a.checks}
    summary.update({
        "engine": "inprocess",
        "controller_given": controller is not None,
        "mode": ctrl.config.mode,
        "scenario": setup.scenario,
        "duration_s": setup.duration,
        "Ts": Ts,
        "tau_max": ctrl.config.tau_max,
        "wall_s": wall,
        "realtime_factor": (len(rows) * Ts / wall) if wall > 0 else math.inf,
    })
    config = setup.to_dict()
    config["controller"] = ctrl.config.to_dict()
    return Result(data=data, units={k: UNITS[k] for k in names}, summary=summary, config=config)
