"""What the plant's tests share (tests/test_plant*.py): a PD closed loop that drives realistic
command sequences, and the plant's equations written out independently of its own matrices."""

from __future__ import annotations

import math

from gacpp.plants import GaitPattern, KneePlant, KneePlantConfig

__all__ = ["TS", "PAT", "MGL_ST", "MGL_SW", "pd_torque", "reference_rhs", "initial_vector", "state_vector", "run"]

TS = 1e-3
PAT = GaitPattern()
MGL_ST = 70.5 * 9.81 * 0.457
MGL_SW = 11.0 * 9.81 * 0.237


def pd_torque(theta: float, omega: float, t: float) -> tuple[float, bool]:
    """PD (Kp 600, Kd 0.6) plus gravity compensation: drives realistic command sequences."""
    ref, st = PAT.reference(t)
    tau = 600.0 * (ref - theta) - 0.6 * omega
    tau += -MGL_ST * math.sin(theta) if st else MGL_SW * math.sin(theta)
    return tau, st


def reference_rhs(cfg: KneePlantConfig, J: float, B: float, stance: bool, v: float, dist):
    """Right-hand side written directly from the equations (independent of the plant's L)."""
    grav = cfg.m_stance * cfg.g * cfg.l_stance if stance else -cfg.m_swing * cfg.g * cfg.l_swing
    wa = 2.0 * math.pi * cfg.actuator_bandwidth_hz

    def f(t, x):
        if cfg.compliance:
            thm, omm, th, om = x[0], x[1], x[2], x[3]
            drive = x[4] if cfg.actuator else v
            jm = cfg.motor_inertia
            spring = cfg.transmission_stiffness * (thm - th) + cfg.transmission_damping * (
                omm - om)
            out = [omm, (drive - spring) / jm, om,
                   (spring - B * om + grav * math.sin(th) + dist(t)) / (J - jm)]
        else:
            th, om = x[0], x[1]
            drive = x[2] if cfg.actuator else v
            out = [om, (drive - B * om + grav * math.sin(th) + dist(t)) / J]
        if cfg.actuator:
            out.append(wa * (v - x[-1]))
        return out
    return f


def initial_vector(cfg: KneePlantConfig) -> list[float]:
    x = [cfg.theta0, cfg.omega0, cfg.theta0, cfg.omega0] if cfg.compliance else [cfg.theta0,
                                                                                 cfg.omega0]
    if cfg.actuator:
        x.append(0.0)
    return x


def state_vector(p: KneePlant, cfg: KneePlantConfig) -> list[float]:
    x = ([p.theta_motor, p.omega_motor, p.theta_true, p.omega] if cfg.compliance
         else [p.theta_true, p.omega])
    if cfg.actuator:
        x.append(p.tau_applied)
    return x


def run(p: KneePlant, n: int, t0: float = 0.0, h: float = TS) -> list[tuple]:
    """Closed-loop steps; returns the trajectory of every output (exact floats)."""
    out = []
    for k in range(n):
        tau, st = pd_torque(p.theta, p.omega, t0 + k * h)
        p.step(tau, st, h)
        out.append((p.t, p.theta, p.omega, p.theta_true, p.tau_applied, p.d_human, p.J, p.B))
    return out
