"""A plain pythonfmu plant that kills its own process in its first doStep when its parameter
``crash`` is 1: a stand-in for a third-party FMU that segfaults (the sweep must record that run
as failed and give the runs that shared its worker their real rows)."""

import os
import signal

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class CrashPlant(Fmi2Slave):
    author = "tests"
    description = "First-order plant that kills its process when crash = 1"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau = 0.0
        self.stance = True
        self.theta = 0.1
        self.omega = 0.0
        self.crash = 0
        self.register_variable(Real("tau", causality=Fmi2Causality.input, description="torque"))
        self.register_variable(Boolean("stance", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete, description="phase"))
        self.register_variable(Integer("crash", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable, description="1: kill the process"))
        self.register_variable(Real("theta", causality=Fmi2Causality.output, description="angle"))
        self.register_variable(Real("omega", causality=Fmi2Causality.output, description="velocity"))

    def do_step(self, t, h):
        if self.crash == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        self.omega = 1e-3 * self.tau
        self.theta += h * self.omega
        return True
