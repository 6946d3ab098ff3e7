"""GacppController: the GACPP knee controller as an FMI 2.0 co-simulation slave.

Per communication step (t, h = Ts) the controller reads ``theta_ref``, ``theta`` and ``stance``
at t and computes the joint torque held over [t, t + Ts]::

    r     = Ff theta_ref                                 hybrid feedforward (ZPETC G*, 2-sample preview)
    u_c   = Kp (r - theta) + Kd (e[k] - e[k-1]) / Ts      PD, backward difference
    d_hat = Q Ao/Ba theta - Q Bo/Ba u                     DOB, allowance filter cancelled analytically
    tau   = sat(u_c - d_hat, tau_max)

with the phase models ``G = Bo/Ao`` (ZOH of ``1/(J s^2 + B s)``) switched by ``stance`` (serially:
coefficients switch, filter memory kept; or in parallel).  ``Ba`` is ``Bo`` (no allowance
filter), ``b1 z`` (paper, alpha0 = -1) or ``(b1 + b0) z`` (DC-matched).  The communication step
must equal ``Ts``; another step size is refused.  When no finite torque can be computed the
output ``tau`` is 0 and the FMU reports the error.  The nominal models ``J_stance`` ...
``B_swing`` are tunable: set between steps, they are used from the next step on; with ``adapt``
on, the adaptation moves them too, and ``J_stance_hat`` ... ``B_swing_hat`` are the models in
use.  The parameters are the rows of ``gacpp.core.parameters.PARAMETERS``.  The algorithm is
``gacpp.GacppController``.
"""

from pythonfmu import DefaultExperiment

from gacpp.core.adapt import PHASE_INDEX
from gacpp.core.controller import ControllerConfig, GacppController
from gacpp.core.parameters import CHOICES, PARAMETERS, Parameter
from gacpp.fmu_src.base import FmuSlaveBase, Var, positive

_D = ControllerConfig()


def _parameter(p: Parameter) -> Var:
    """The FMU variable of a row of the controller's parameter table (gacpp.core.parameters)."""
    if p.kind == "choice":
        codes = ", ".join(f"{i} = {v}" for i, v in enumerate(p.choices))
        lo, hi = p.code_bounds
        return Var.parameter(p.name, p.choices.index(p.default), type="Integer", min=lo, max=hi,
                             tunable=p.tunable, description=f"{p.description} ({codes})")
    kw = {} if p.unit is None else {"unit": p.unit}
    if p.min is not None and not p.min_open:
        kw["min"] = p.min
    if p.max is not None:
        kw["max"] = p.max
    return Var.parameter(p.name, p.default, type=p.fmi_type, tunable=p.tunable,
                         validator=positive if p.min_open else None, description=p.description, **kw)


class GacppControllerSlave(FmuSlaveBase):
    author = "gacpp project"
    description = "GACPP knee-exoskeleton controller: hybrid feedforward, PD and (hybrid, allowance-filtered) DOB"
    model_name = "GacppController"
    # 1 s = 1000 steps: fmpy simulate keeps stepSize as its communication step only up to 1000 steps
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=_D.Ts)
    step_size_parameter = "Ts"

    variables = (
        *(_parameter(p) for p in PARAMETERS),
        Var.input("theta_ref", 0.0, unit="rad", description="planned knee angle"),
        Var.input("theta_ref_preview", 0.0, unit="rad",
                  description="planned knee angle two samples ahead (optional: extrapolated when not connected)"),
        Var.input("theta", 0.0, unit="rad", description="measured knee angle"),
        Var.input("stance", True, type="Boolean", description="gait phase: true in stance"),
        Var.output("tau", start=0.0, unit="N.m", depends_on=(), description="joint torque command"),
        Var.output("d_hat", start=0.0, unit="N.m", depends_on=(), description="estimated input disturbance"),
        Var.output("r", start=0.0, unit="rad", depends_on=(), description="filtered reference (feedforward output)"),
        Var.output("theta_hat", start=0.0, unit="rad", depends_on=(),
                   description="adjusted output theta + Psi u (diagnostic; drifts with the paper's allowance filter)"),
        Var.output("u_c", start=0.0, unit="N.m", depends_on=(), description="tracking torque of feedforward and PD"),
        Var.output("dither", start=0.0, unit="N.m", depends_on=(), description="dither torque in tau"),
        *(Var.output(f"{q}_{ph}_hat", unit=unit, depends_on=(), initial_depends_on=(f"{q}_{ph}",),
                     description=f"nominal {ph} {word} in use (the parameter, or the adaptation's)")
          for ph in PHASE_INDEX for q, unit, word in (("J", "kg.m2", "inertia"), ("B", "N.m.s/rad", "damping"))),
    )
    safe_outputs = {"tau": 0.0}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.ctrl = None

    def _config(self) -> ControllerConfig:
        values = {}
        for p in PARAMETERS:
            v = getattr(self, p.name)
            values[p.name] = CHOICES[p.name][v] if p.kind == "choice" else v
        return ControllerConfig(**values)

    def update_initial_outputs(self):
        self._publish_nominal(((self.J_stance, self.B_stance), (self.J_swing, self.B_swing)))

    def _publish_nominal(self, pairs):
        (self.J_stance_hat, self.B_stance_hat), (self.J_swing_hat, self.B_swing_hat) = pairs

    def setup(self):
        self.ctrl = GacppController(self._config())  # ValueError names the parameter
        self._seen = [list(self.ctrl.nominal[ph]) for ph in PHASE_INDEX]
        self._publish_nominal([self.ctrl.nominal[ph] for ph in PHASE_INDEX])

    def step(self, t, h):
        c = self.ctrl
        # a nominal model the host set between steps (tunable J_stance ... B_swing) is used from
        # this step on; the values applied last are part of the memory
        for i, ph in enumerate(PHASE_INDEX):
            pair = [getattr(self, f"J_{ph}"), getattr(self, f"B_{ph}")]
            if pair != self._seen[i]:
                c.set_nominal(ph, *pair)  # ValueError: a model the design refuses, a failed step
                self._seen[i] = pair
        # the preview is used when the master connected it (set it before the first step); from
        # then on the controller holds that decision (uses_preview, part of its state)
        preview = c.uses_preview or (c.k == 0 and self.was_set("theta_ref_preview"))
        self.tau = c.step(self.theta_ref, self.theta, self.stance, self.theta_ref_preview if preview else None)
        self.d_hat, self.r, self.theta_hat, self.u_c, self.dither = c.d_hat, c.r, c.theta_hat, c.u_c, c.dither
        nominal = c.nominal
        self.J_stance_hat, self.B_stance_hat = nominal["stance"]
        self.J_swing_hat, self.B_swing_hat = nominal["swing"]

    def _memory(self):
        return {"ctrl": self.ctrl.get_state(), "seen": [list(p) for p in self._seen]}

    def _restore(self, memory):
        self.ctrl.set_state(memory["ctrl"])
        self._seen = [[float(v) for v in p] for p in memory["seen"]]
