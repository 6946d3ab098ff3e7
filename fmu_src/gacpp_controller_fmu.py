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
output ``tau`` is 0 and the FMU reports the error.  The algorithm is ``gacpp.GacppController``.
"""

from gacpp.fmu_src.base import FmuSlaveBase, Var, positive
from gacpp.core.controller import CHOICES, PRBS_MAX, ControllerConfig, GacppController
from pythonfmu import DefaultExperiment

_D = ControllerConfig()


def _codes(name: str) -> str:
    return ", ".join(f"{i} = {v}" for i, v in enumerate(CHOICES[name]))


def _choice(name: str, description: str) -> Var:
    default = CHOICES[name].index(getattr(_D, name))
    return Var.parameter(name, default, type="Integer", min=0, max=len(CHOICES[name]) - 1,
                         description=f"{description} ({_codes(name)})")


class GacppControllerSlave(FmuSlaveBase):
    author = "gacpp project"
    description = "GACPP knee-exoskeleton controller: hybrid feedforward, PD and (hybrid, allowance-filtered) DOB"
    model_name = "GacppController"
    # 1 s = 1000 steps: fmpy simulate keeps stepSize as its communication step only up to 1000 steps
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=_D.Ts)
    step_size_parameter = "Ts"

    variables = (
        _choice("mode", "controller mode"),
        Var.parameter("Ts", _D.Ts, unit="s", max=0.1, validator=positive, description="sampling period = communication step"),
        Var.parameter("Kp", _D.Kp, unit="N.m/rad", min=0.0, max=1e6, description="proportional gain of the PD"),
        Var.parameter("Kd", _D.Kd, unit="N.m.s/rad", min=0.0, max=1e4, description="derivative gain of the PD"),
        Var.parameter("tau_max", _D.tau_max, unit="N.m", max=10000.0, validator=positive, description="torque saturation"),
        Var.parameter("q_cutoff_hz", _D.q_cutoff_hz, unit="Hz", max=1e5, validator=positive,
                      description="Q-filter cut-off, below the Nyquist frequency 1/(2 Ts)"),
        Var.parameter("q_order", _D.q_order, type="Integer", min=1, max=8, description="Q-filter denominator order"),
        Var.parameter("q_rel_degree", _D.q_rel_degree, type="Integer", min=0, max=8,
                      description="Q-filter continuous relative degree (discrete relative degree must be >= 1)"),
        _choice("q_discretization", "Q-filter discretisation"),
        _choice("allowance", "allowance-filter form in gacpp mode"),
        Var.parameter("alpha0", _D.alpha0, unit="1", min=-10.0, max=10.0, description="static gain of the paper's allowance filter"),
        _choice("switching", "block switching of the hybrid modes"),
        _choice("nominal", "fixed nominal model of the dob mode"),
        Var.parameter("feedforward", _D.feedforward, type="Boolean", description="hybrid feedforward on (DOB modes)"),
        Var.parameter("ff_extrapolation", _D.ff_extrapolation, type="Integer", min=-1, max=6,
                      description="order of the reference extrapolation giving the feedforward its 2-sample preview (-1: none)"),
        Var.parameter("J_stance", _D.J_stance, unit="kg.m2", max=100.0, validator=positive, description="nominal stance inertia"),
        Var.parameter("B_stance", _D.B_stance, unit="N.m.s/rad", max=1e5, validator=positive, description="nominal stance damping"),
        Var.parameter("J_swing", _D.J_swing, unit="kg.m2", max=100.0, validator=positive, description="nominal swing inertia"),
        Var.parameter("B_swing", _D.B_swing, unit="N.m.s/rad", max=1e5, validator=positive, description="nominal swing damping"),
        Var.parameter("ff_preview", _D.ff_preview, type="Boolean",
                      description="use theta_ref_preview when the master sets it before the first step"),
        Var.parameter("dither_amplitude", _D.dither_amplitude, unit="N.m", min=0.0, max=10000.0,
                      description="pseudo-random binary torque added for identification (0: off)"),
        Var.parameter("dither_hold", _D.dither_hold, type="Integer", min=1, max=1000000,
                      description="samples each dither level is held"),
        Var.parameter("dither_seed", _D.dither_seed, type="Integer", min=1, max=PRBS_MAX,
                      description="start of the dither's 31-bit shift register"),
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
    )
    safe_outputs = {"tau": 0.0}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.ctrl = None

    def _config(self) -> ControllerConfig:
        values = {}
        for f in ControllerConfig.__dataclass_fields__:
            v = getattr(self, f)
            values[f] = CHOICES[f][v] if f in CHOICES else v
        return ControllerConfig(**values)

    def setup(self):
        self.ctrl = GacppController(self._config())  # ValueError names the parameter

    def step(self, t, h):
        c = self.ctrl
        # the preview is used when the master connected it (set it before the first step); from
        # then on the controller holds that decision (uses_preview, part of its state)
        preview = c.uses_preview or (c.k == 0 and self.was_set("theta_ref_preview"))
        self.tau = c.step(self.theta_ref, self.theta, self.stance, self.theta_ref_preview if preview else None)
        self.d_hat, self.r, self.theta_hat, self.u_c, self.dither = c.d_hat, c.r, c.theta_hat, c.u_c, c.dither

    def _memory(self):
        return {"ctrl": self.ctrl.get_state()}

    def _restore(self, memory):
        self.ctrl.set_state(memory["ctrl"])
