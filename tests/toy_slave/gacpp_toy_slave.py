"""Toy slave for the tests of fmu_src/base/ and gacpp/fmu/ (not a project FMU).

First-order lag y' = (K*u - y)/T, discretised exactly over each step (zero-order hold on u):

    y(t + h) = y(t) + (1 - exp(-h/T)) * (K*u - y(t))      (held while ``hold`` is true)

plus a measured output y_meas = y + sigma * N(0, 1) from a seeded random generator (memory that
get/set FMU state must restore), a step counter, and the gacpp version as a String constant, which
proves that the project packages are importable from the FMU's resources.

The Integer parameter ``fault`` injects failures from ``fault_time`` on (tests only):
1 = raise inside step, 2 = non-finite output, 3 = memory that is not plain data,
4 = raise with a '%' in the message, 5 = log a warning in every step.
"""

import math
import random

from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

import gacpp
from gacpp.fmu_src.base import FmuSlaveBase, Var, in_range, nonnegative, positive


class ToyLag:
    """The 'algorithm': plain Python, no FMI code (as gacpp/plants objects will be)."""

    def __init__(self, T: float, K: float, y0: float, sigma: float, seed: int):
        if not T > 0:
            raise ValueError(f"T = {T!r} must be > 0")
        self.T = T
        self.K = K
        self.sigma = sigma
        self.y = y0
        self.rng = random.Random(seed)

    def step(self, u: float, h: float, hold: bool) -> tuple[float, float]:
        if not hold:
            self.y += (1.0 - math.exp(-h / self.T)) * (self.K * u - self.y)
        noise = self.rng.gauss(0.0, 1.0) if self.sigma > 0 else 0.0
        return self.y, self.y + self.sigma * noise


class GacppToySlave(FmuSlaveBase):
    author = "gacpp tests"
    description = "Toy first-order lag used to test the shared slave base"
    model_name = "GacppToy"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-2)

    variables = (
        Var.parameter("T", 0.1, unit="s", min=0.0, validator=positive, description="time constant"),
        Var.parameter("K", 1.0, unit="1", tunable=True, validator=in_range(-10.0, 10.0), description="gain"),
        Var.parameter("y0", 0.0, unit="1", description="initial output"),
        Var.parameter("sigma", 0.0, unit="1", validator=nonnegative, description="noise standard deviation"),
        Var.parameter("seed", 1, type="Integer", min=0, description="random seed"),
        Var.parameter("fault", 0, type="Integer", min=0, max=5, description="fault injection (tests)"),
        Var.parameter("fault_time", 0.0, unit="s", description="faults apply from this time on"),
        Var.input("u", 0.0, unit="1", description="input"),
        Var.input("hold", False, type="Boolean", description="freeze the lag"),
        Var.output("y", unit="1", depends_on=(), initial_depends_on=("y0",), description="lag output"),
        Var.output("y_meas", unit="1", depends_on=(), initial_depends_on=("y0",),
                   description="y with measurement noise"),
        Var.output("steps", type="Integer", start=0, depends_on=(), description="accepted steps"),
        Var.output("gacpp_version", type="String", start=gacpp.__version__, variability="constant",
                   initial="exact", description="version of the gacpp package the FMU imported"),
    )
    safe_outputs = {"y": 0.0, "y_meas": 0.0}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.lag = None

    def update_initial_outputs(self):
        self.y = self.y_meas = self.y0

    def setup(self):
        self.lag = ToyLag(self.T, self.K, self.y0, self.sigma, self.seed)
        self.y = self.y_meas = self.y0
        self.steps = 0

    def step(self, t, h):
        faulty = self.fault and t >= self.fault_time - 1e-12
        if faulty and self.fault == 1:
            raise RuntimeError(f"toy fault at t={t}")
        if faulty and self.fault == 4:
            raise RuntimeError("100% broken: %s %d %n")
        if faulty and self.fault == 5:
            self.log(f"toy note at t={t:.2f}", Fmi2Status.warning)
        self.lag.K = self.K  # tunable
        self.y, self.y_meas = self.lag.step(self.u, h, self.hold)
        if faulty and self.fault == 2:
            self.y = float("nan")
        self.steps += 1

    def _memory(self):
        if self.fault == 3:
            return {"not_plain": object()}
        return {"y": self.lag.y, "rng": self.lag.rng.getstate()}

    def _restore(self, memory):
        self.lag.y = memory["y"]
        self.lag.rng.setstate(memory["rng"])
