"""A plain pythonfmu plant whose angle becomes NaN at t >= 0.05 s: a run that fails mid-way
(the controller refuses the NaN input with fmi2Error)."""

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class NanPlant(Fmi2Slave):
    author = "tests"
    description = "First-order plant whose output turns NaN at 0.05 s"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau = 0.0
        self.stance = True
        self.theta = 0.1
        self.omega = 0.0
        self.register_variable(Real("tau", causality=Fmi2Causality.input, description="torque"))
        self.register_variable(Boolean("stance", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete, description="phase"))
        self.register_variable(Real("theta", causality=Fmi2Causality.output, description="angle"))
        self.register_variable(Real("omega", causality=Fmi2Causality.output, description="velocity"))

    def do_step(self, t, h):
        self.omega = 1e-3 * self.tau
        self.theta = float("nan") if t + h >= 0.05 else self.theta + h * self.omega
        return True
