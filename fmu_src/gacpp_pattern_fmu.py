"""GaitPattern: the planned knee trajectory as an FMI 2.0 co-simulation slave.

Phases alternate (stance first by default), ``stance_duration`` and ``swing_duration`` long; in
each phase the reference is a base angle plus a sin^2 bump that starts and ends at the base
angle with zero velocity::

    theta_ref(t) = base_angle + bump_phase * sin(pi s)^2,   s = (t - t_phase_start) / T_phase

so value and velocity are continuous at every switch.  With ``csv_path`` set, the pattern is read
from that CSV file instead (columns time [s], theta_ref [rad], stance [1/0]; theta_ref linear
between rows, stance held; the last row is held after the end); only a regular file of at most
16 MiB is read (``plants.MAX_CSV_BYTES``).  Every numeric parameter has a physical range (its min
and max; ``plants.GAIT_BOUNDS``).  Outputs at a communication point are the pattern at that time
(on the grid ``t0 + k h``).  The algorithm is ``plants.GaitPattern``.
"""

from pythonfmu import DefaultExperiment

from gacpp.fmu_src.base import FmuSlaveBase, Var
from gacpp.plants import GAIT_BOUNDS, GaitConfig, GaitPattern

_D = GaitConfig()


def _real(name: str, description: str) -> Var:
    lo, hi, unit = GAIT_BOUNDS[name]
    return Var.parameter(name, getattr(_D, name), unit=unit, min=lo, max=hi, description=description)


class GaitPatternSlave(FmuSlaveBase):
    author = "gacpp project"
    description = "Planned knee angle and gait phase of the walking pattern"
    model_name = "GaitPattern"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    variables = (
        _real("stance_duration", "duration of every stance phase"),
        _real("swing_duration", "duration of every swing phase"),
        Var.parameter("start_in_stance", _D.start_in_stance, type="Boolean",
                      description="true: the pattern starts with a stance phase"),
        _real("base_angle", "knee flexion at every switching instant"),
        _real("stance_bump", "peak extra flexion in stance (loading response)"),
        _real("swing_bump", "peak extra flexion in swing"),
        Var.parameter("csv_path", "", type="String",
                      description="CSV file (a regular file of at most 16 MiB) with columns time,theta_ref,stance; "
                                  "empty: the analytic pattern"),
        Var.parameter("preview_s", 2e-3, unit="s", min=1e-6, max=1.0,
                      description="how far ahead theta_ref_preview looks: two samples of the controller (2 Ts)"),
        Var.output("theta_ref", unit="rad", depends_on=(), initial_depends_on=("base_angle",),
                   description="planned knee angle"),
        Var.output("stance", type="Boolean", depends_on=(), initial_depends_on=("start_in_stance",),
                   description="true while the leg carries the body"),
        Var.output("theta_ref_preview", unit="rad", depends_on=(), initial_depends_on=("base_angle", "preview_s"),
                   description="planned knee angle preview_s ahead (the controller's feedforward preview)"),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.pattern = None
        self.k = 0
        self.h = None

    def _pattern(self) -> GaitPattern:
        cfg = GaitConfig(
            stance_duration=self.stance_duration,
            swing_duration=self.swing_duration,
            start_in_stance=self.start_in_stance,
            base_angle=self.base_angle,
            stance_bump=self.stance_bump,
            swing_bump=self.swing_bump,
            csv_path=self.csv_path or None,
        )
        return GaitPattern(cfg)

    def _publish(self, t):
        self.theta_ref, self.stance = self.pattern.reference(t)
        self.theta_ref_preview = self.pattern.reference(t + self.preview_s)[0]

    def update_initial_outputs(self):
        self.pattern = self._pattern()
        self._publish(self.start_time)

    def setup(self):
        self.pattern = self._pattern()
        self.k, self.h = 0, None
        self._publish(self.start_time)

    def step(self, t, h):
        # time on the grid t0 + k h while the step size stays the same (no accumulated rounding)
        if self.h is None or h != self.h:
            self.t_base, self.h, self.k = t, h, 0
        self.k += 1
        self._publish(self.t_base + self.k * h)

    def _memory(self):
        return {"k": self.k, "h": self.h, "t_base": getattr(self, "t_base", self.start_time)}

    def _restore(self, memory):
        self.k, self.h, self.t_base = memory["k"], memory["h"], memory["t_base"]
