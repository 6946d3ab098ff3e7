"""A knee plant written without the project's code: a plain pythonfmu slave (no project base
class, no project packages) with its own integrator (RK4 with 50 sub-steps), standing in for a
plant exported by another tool.  It implements the ideal scenario of eqs. (1)-(2)."""

import math

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class AlienKneePlant(Fmi2Slave):
    author = "tests"
    description = "Rigid two-phase knee plant (ideal scenario), RK4"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau = 0.0
        self.stance = True
        self.theta = math.radians(5.0)
        self.omega = 0.0
        self.register_variable(Real("tau", causality=Fmi2Causality.input, description="torque"))
        self.register_variable(Boolean("stance", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete, description="phase"))
        self.register_variable(Real("theta", causality=Fmi2Causality.output, description="angle"))
        self.register_variable(Real("omega", causality=Fmi2Causality.output, description="velocity"))

    def do_step(self, t, h):
        if self.stance:
            J, B, k = 0.036548, 76.587, 70.5 * 9.81 * 0.457
        else:
            J, B, k = 0.0049783, 4.9100, -11.0 * 9.81 * 0.237
        tau = max(-115.0, min(115.0, self.tau))

        def f(th, w):
            return w, (tau + k * math.sin(th) - B * w) / J

        n = 50
        dt = h / n
        th, w = self.theta, self.omega
        for _ in range(n):
            a1, b1 = f(th, w)
            a2, b2 = f(th + 0.5 * dt * a1, w + 0.5 * dt * b1)
            a3, b3 = f(th + 0.5 * dt * a2, w + 0.5 * dt * b2)
            a4, b4 = f(th + dt * a3, w + dt * b3)
            th += dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            w += dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        self.theta, self.omega = th, w
        return True
