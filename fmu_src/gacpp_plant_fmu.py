"""ExoKneePlant: the hybrid knee plant of the WalkON Suit as an FMI 2.0 co-simulation slave.

    stance:  J_st theta'' + B_st theta' = tau + m_st g l_st sin(theta) + d_h(t)
    swing:   J_sw theta'' + B_sw theta' = tau - m_sw g l_sw sin(theta) + d_h(t)

theta is knee flexion (0 straight, positive flexing).  The input torque is saturated at
``tau_max`` and held over each step; the phase input ``stance`` is held too.  Switchable effects
(``scenario``: the codes of ``plants.SCENARIOS``, 0 = ideal: all off, 1 = walkon: the six
hardware effects on, 2 = backlash: walkon with a 3-arcmin play; each switch parameter -1 follows
the scenario, 0 forces off, 1 forces on): actuator torque lag, two-mass transmission compliance,
load-side encoder quantisation, computation/bus delay, step-to-step variation of J and B within
Table 2, human disturbance in stance (upper-body slant, crutch impacts; seeded), backlash (a
dead zone in the transmission), Coulomb friction.  The wearer: factors on J and B per phase
(``*_factor``, 1 = Table 2) that may drift along a ramp (``*_drift``, ``drift_start``,
``drift_duration``; held over each phase segment).  A parameter the host does not set takes the
scenario's value: the start values are those of ideal and walkon, and backlash changes two of
them (``transmission_damping`` 0.05 N.m.s/rad, ``backlash_arcmin`` 3).  Every parameter has a
physical range (its min and max; ``plants.BOUNDS``), refused outside it.  The plant is integrated by an exponential
integrator exact for the linear part (see ``plants/README.md``).  The algorithm is
``plants.KneePlant``.
"""

from pythonfmu import DefaultExperiment

from gacpp.fmu_src.base import FmuSlaveBase, Var
from gacpp.plants import BOUNDS, SCENARIOS, SWITCHES, KneePlant, KneePlantConfig, scenario

_D = KneePlantConfig()
SCENARIO_CODES = SCENARIOS

# name -> (unit, description) of every physical parameter of plants.KneePlantConfig
_PARAMS = {
    "J_stance": ("kg.m2", "total joint inertia in stance (Table 2 mean)"),
    "B_stance": ("N.m.s/rad", "viscous damping in stance (Table 2 mean)"),
    "m_stance": ("kg", "mass of the stance gravity term (body over the knee)"),
    "l_stance": ("m", "lever arm of the stance gravity term"),
    "J_swing": ("kg.m2", "total joint inertia in swing (Table 2 mean)"),
    "B_swing": ("N.m.s/rad", "viscous damping in swing (Table 2 mean)"),
    "m_swing": ("kg", "mass of the swing gravity term (shank and foot)"),
    "l_swing": ("m", "lever arm of the swing gravity term"),
    "g": ("m/s2", "gravitational acceleration"),
    "tau_max": ("N.m", "torque saturation of the actuator"),
    "theta0": ("rad", "initial knee angle"),
    "omega0": ("rad/s", "initial knee velocity"),
    "actuator_bandwidth_hz": ("Hz", "bandwidth of the first-order torque (current-loop) lag"),
    "motor_inertia": ("kg.m2", "motor-side inertia of the two-mass transmission (part of J)"),
    "transmission_stiffness": ("N.m/rad", "torsional stiffness of reducer and structure"),
    "transmission_damping": ("N.m.s/rad",
                             "damping of the transmission spring (not set: the scenario's; backlash: 0.05)"),
    "encoder_counts": (None, "load-side encoder counts per revolution"),
    "delay_s": ("s", "computation/bus delay of the torque command"),
    "J_stance_min": ("kg.m2", "smallest stance inertia drawn by the variation"),
    "J_stance_max": ("kg.m2", "largest stance inertia drawn by the variation"),
    "B_stance_min": ("N.m.s/rad", "smallest stance damping drawn by the variation"),
    "B_stance_max": ("N.m.s/rad", "largest stance damping drawn by the variation"),
    "J_swing_min": ("kg.m2", "smallest swing inertia drawn by the variation"),
    "J_swing_max": ("kg.m2", "largest swing inertia drawn by the variation"),
    "B_swing_min": ("N.m.s/rad", "smallest swing damping drawn by the variation"),
    "B_swing_max": ("N.m.s/rad", "largest swing damping drawn by the variation"),
    "slant_torque_max": ("N.m", "largest upper-body slant torque"),
    "slant_ramp_min": ("s", "shortest ramp of a slant change"),
    "slant_ramp_max": ("s", "longest ramp of a slant change"),
    "crutch_count_min": (None, "fewest crutch impacts per stance"),
    "crutch_count_max": (None, "most crutch impacts per stance"),
    "crutch_torque_min": ("N.m", "smallest crutch-impact torque"),
    "crutch_torque_max": ("N.m", "largest crutch-impact torque"),
    "crutch_duration_min": ("s", "shortest crutch impact"),
    "crutch_duration_max": ("s", "longest crutch impact"),
    "crutch_onset_min": ("s", "earliest impact after the stance onset"),
    "crutch_onset_max": ("s", "latest impact after the stance onset"),
    "seed": (None, "seed of the random generator (variation and disturbance)"),
    "backlash_arcmin": ("1", "total play of the transmission in arcmin (the spring is slack within it)"),
    "friction_torque": ("N.m", "Coulomb friction torque of the drive train, reflected to the joint"),
    "friction_velocity": ("rad/s", "velocity below which the friction is viscous (regularised sign)"),
    **{f"{q}_{ph}_factor": ("1", f"the wearer: factor on the {ph} {q} (1 = Table 2), nominal and drawn")
       for ph in ("stance", "swing") for q in ("J", "B")},
    **{f"{q}_{ph}_drift": ("1", f"change of the {ph} {q} factor over the drift ramp (0 = none)")
       for ph in ("stance", "swing") for q in ("J", "B")},
    "drift_start": ("s", "start of the drift ramp after the start time"),
    "drift_duration": ("s", "length of the drift ramp (the factors are held at factor + drift after it)"),
}


def _param(name: str) -> Var:
    unit, text = _PARAMS[name]
    default = getattr(_D, name)
    lo, hi, _ = BOUNDS[name]
    if isinstance(default, int) and not isinstance(default, bool):
        return Var.parameter(name, default, type="Integer", min=lo, max=hi, description=text)
    return Var.parameter(name, float(default), unit=unit, min=float(lo), max=float(hi), description=text)


class ExoKneePlantSlave(FmuSlaveBase):
    author = "gacpp project"
    description = "Hybrid stance/swing knee plant of a powered exoskeleton with switchable hardware effects"
    model_name = "ExoKneePlant"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    variables = (
        Var.parameter("scenario", 1, type="Integer", min=0, max=len(SCENARIO_CODES) - 1,
                      description="defaults of the switches: "
                                  + ", ".join(f"{i} = {n}" for i, n in enumerate(SCENARIO_CODES))),
        *(Var.parameter(s, -1, type="Integer", min=-1, max=1,
                        description=f"{s} effect: -1 = as the scenario says, 0 = off, 1 = on") for s in SWITCHES),
        *(_param(name) for name in _PARAMS),
        Var.input("tau", 0.0, unit="N.m", description="torque command, held over the step"),
        Var.input("stance", True, type="Boolean", description="load side: body (stance) or free shank (swing)"),
        Var.output("theta", unit="rad", depends_on=(), initial_depends_on=("theta0", "scenario", "quantization"),
                   description="measured knee angle (after the encoder model)"),
        Var.output("omega", unit="rad/s", depends_on=(), initial_depends_on=("omega0",),
                   description="knee (load-side) angular velocity"),
        Var.output("theta_true", unit="rad", depends_on=(), initial_depends_on=("theta0",),
                   description="true knee angle (before the encoder model)"),
        Var.output("tau_applied", start=0.0, unit="N.m", depends_on=(),
                   description="torque acting on the joint (after saturation, delay and actuator lag)"),
        Var.output("d_human", start=0.0, unit="N.m", depends_on=(), description="human disturbance torque"),
        Var.output("J", unit="kg.m2", depends_on=(), initial_depends_on=("J_stance",),
                   description="actual inertia of the current phase"),
        Var.output("B", unit="N.m.s/rad", depends_on=(), initial_depends_on=("B_stance",),
                   description="actual damping of the current phase"),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.plant = None

    def _config(self) -> KneePlantConfig:
        switches = {s: bool(getattr(self, s)) for s in SWITCHES if getattr(self, s) >= 0}
        # a parameter the host did not set takes the scenario's value (the start values are those
        # of ideal and walkon; backlash has its own contact damping)
        params = {name: getattr(self, name) for name in _PARAMS if self.was_set(name)}
        return scenario(SCENARIO_CODES[self.scenario], t0=self.start_time, **params, **switches)

    def _publish(self):
        p = self.plant
        self.theta, self.omega, self.theta_true = p.theta, p.omega, p.theta_true
        self.tau_applied, self.d_human, self.J, self.B = p.tau_applied, p.d_human, p.J, p.B

    def update_initial_outputs(self):
        self.plant = KneePlant(self._config())
        self._publish()

    def setup(self):
        self.plant = KneePlant(self._config())  # ValueError names the parameter
        self._publish()

    def step(self, t, h):
        self.plant.step(self.tau, self.stance, h)
        self._publish()

    def _memory(self):
        return self.plant.get_state()

    def _restore(self, memory):
        self.plant.set_state(memory)
        self._publish()
