"""What the tests of the C controller share (tests/test_c_controller*.py, tests/test_c_adapt.py):
one FMU instance through fmpy with raw calls and captured log messages (:class:`Slave`), the
fixtures that build and unzip the FMUs, and the walking loops of a C and a Python controller."""

from __future__ import annotations

import ctypes
import math
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
from support import FmuHost

from gacpp.core.controller import CHOICES, ControllerConfig, GacppController
from gacpp.plants import GaitPattern, KneePlant, scenario

__all__ = ["H", "D", "FILTERS", "OUTPUTS", "HATS", "Slave", "checked_fmus", "unzip_fmus", "slave_factory",
           "walking_loops", "run_inputs", "lockstep"]

H = 1e-3
D = ControllerConfig()
FILTERS = ("q", "ff", "ff_preview", "f_theta", "f_u", "psi")  # the codes 0..5 of gacpp_controller_design


def checked_fmus(project_fmus) -> dict:
    """The session's FMUs, with the three C FMUs built."""
    for name in ("GacppControllerC", "GaitPatternC", "ExoKneeIdealC"):
        assert name in project_fmus, f"build_all did not build {name}"
    return project_fmus


def unzip_fmus(fmus, tmp_path_factory) -> dict:
    """The C and Python controller FMUs, the C pattern and the C plant, each unzipped."""
    out = {}
    for name in ("GacppControllerC", "GacppController", "GaitPatternC", "ExoKneeIdealC"):
        d = tmp_path_factory.mktemp(name)
        with zipfile.ZipFile(fmus[name]) as zf:
            zf.extractall(d)
        out[name] = d
    return out


class Slave(FmuHost):
    """One instance through fmpy's FMU2Slave (:class:`support.FmuHost`, its plain logger): raw
    calls return their status."""

    def __init__(self, unzip: Path, name: str = "s", instantiate: bool = True):
        super().__init__(unzip, name, unzip, instantiate=instantiate, formatted=False)
        self.var = self.vars

    @property
    def dll(self):
        return self.fmu.dll

    @property
    def c(self):
        return self.fmu.component

    def _vr(self, names):
        return (ctypes.c_uint * len(names))(*[self.var[n].valueReference for n in names])

    def set(self, name, value):
        t = self.var[name].type
        if t == "Real":
            return self.dll.fmi2SetReal(self.c, self._vr([name]), 1, (ctypes.c_double * 1)(value))
        fn = self.dll.fmi2SetInteger if t == "Integer" else self.dll.fmi2SetBoolean
        return fn(self.c, self._vr([name]), 1, (ctypes.c_int * 1)(int(value)))

    def get(self, *names):
        buf = (ctypes.c_double * len(names))()
        st = self.dll.fmi2GetReal(self.c, self._vr(names), len(names), buf)
        return st, list(buf)

    def do_step(self, t, h=H):
        return self.dll.fmi2DoStep(self.c, ctypes.c_double(t), ctypes.c_double(h), 1)

    def setup(self):
        return self.dll.fmi2SetupExperiment(self.c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0,
                                            ctypes.c_double(0.0))

    def init(self, **params):
        """setupExperiment, the parameters (codes or names of choices), enter/exit; the statuses."""
        out = [self.setup()]
        for k, v in params.items():
            out.append(self.set(k, CHOICES[k].index(v) if k in CHOICES and isinstance(v, str) else v))
        out.append(self.dll.fmi2EnterInitializationMode(self.c))
        out.append(self.dll.fmi2ExitInitializationMode(self.c))
        return out

    def design(self, which: int, phase: int):
        fn = self.dll.gacpp_controller_design
        fn.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_double),
                       ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)]
        fn.restype = ctypes.c_int
        num, den = (ctypes.c_double * 16)(), (ctypes.c_double * 16)()  # MAXC
        nn, nd = ctypes.c_int(), ctypes.c_int()
        n = fn(self.c, which, phase, num, byref(nn), den, byref(nd))
        return n, tuple(num[:nn.value]), tuple(den[:nd.value])



def slave_factory(unzipped):
    """A generator for a fixture: yields ``factory(model="GacppControllerC", name="s", **kw)`` that
    makes :class:`Slave` instances, and frees them all at the end."""
    made = []

    def factory(model="GacppControllerC", name="s", **kw):
        s = Slave(unzipped[model], name, **kw)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


OUTPUTS = ("tau", "d_hat", "r", "theta_hat", "u_c", "dither")


def walking_loops(s, params, n, preview=True):
    """n steps of the walking loop on two ideal plants, one under the C controller ``s``, one under
    GacppController; returns both rows of (theta, *OUTPUTS)."""
    cfg = ControllerConfig(**{**D.to_dict(), **params})
    ctl = GacppController(cfg)
    plants = KneePlant(scenario("ideal")), KneePlant(scenario("ideal"))
    pattern = GaitPattern()
    assert s.init(**params) == [0] * (len(params) + 3), s.errors()
    vr_in = (ctypes.c_uint * 3)(*[s.var[n].valueReference for n in ("theta_ref", "theta_ref_preview", "theta")])
    vr_st = (ctypes.c_uint * 1)(s.var["stance"].valueReference)
    vr_out = (ctypes.c_uint * len(OUTPUTS))(*[s.var[n].valueReference for n in OUTPUTS])
    vals, out, st = (ctypes.c_double * 3)(), (ctypes.c_double * len(OUTPUTS))(), (ctypes.c_int * 1)()
    rows_c, rows_p = [], []
    for k in range(n):
        t = k * H
        theta_ref, stance = pattern.reference(t)
        ahead = pattern.reference(t + 2 * H)[0]
        vals[0], vals[1], vals[2] = theta_ref, ahead, plants[0].theta
        st[0] = int(stance)
        nin = 3 if preview else 1
        if not preview:
            vals[1] = vals[2]
            vr = (ctypes.c_uint * 2)(vr_in[0], vr_in[2])
            assert s.dll.fmi2SetReal(s.c, vr, 2, (ctypes.c_double * 2)(theta_ref, plants[0].theta)) == 0
        else:
            assert s.dll.fmi2SetReal(s.c, vr_in, nin, vals) == 0
        assert s.dll.fmi2SetBoolean(s.c, vr_st, 1, st) == 0
        assert s.do_step(t) == 0, s.errors()
        assert s.dll.fmi2GetReal(s.c, vr_out, len(OUTPUTS), out) == 0
        plants[0].step(out[0], stance, H)
        rows_c.append((plants[0].theta, *out))
        tau = ctl.step(theta_ref, plants[1].theta, stance, ahead if preview else None)
        plants[1].step(tau, stance, H)
        rows_p.append((plants[1].theta, ctl.tau, ctl.d_hat, ctl.r, ctl.theta_hat, ctl.u_c, ctl.dither))
    return np.array(rows_c), np.array(rows_p)


def run_inputs(s, k0, n):
    """Steps k0 .. k0 + n - 1 of ``s`` on synthetic inputs (a sine, the phase switching every 150
    samples); the outputs of each step."""
    rows = []
    for k in range(k0, k0 + n):
        assert s.set("theta_ref", 0.1 + 0.05 * math.sin(0.01 * k)) == 0
        assert s.set("theta_ref_preview", 0.1 + 0.05 * math.sin(0.01 * (k + 2))) == 0
        assert s.set("theta", 0.1 + 0.049 * math.sin(0.01 * k - 0.02)) == 0
        assert s.set("stance", (k // 150) % 2 == 0) == 0
        assert s.do_step(k * H) == 0, s.errors()
        rows.append(tuple(s.get(*OUTPUTS)[1]))
    return rows



HATS = ("J_stance_hat", "B_stance_hat", "J_swing_hat", "B_swing_hat")


def lockstep(s, params, n, plant, *, outputs=OUTPUTS + HATS, sets=None):
    """n steps of the walking loop on two copies of the plant configuration ``plant``, one under
    the FMU ``s`` (initialised with ``params``), one under a GacppController of the same
    parameters. ``sets``: ``{k: {name: value}}`` of the nominal-model parameters set on the FMU
    before step k; the library's controller gets :meth:`GacppController.set_nominal` of the
    phase's parameter pair (as the FMUs apply it). Returns the rows (theta, *outputs) of both
    and the library controller."""
    cfg = ControllerConfig(**{**D.to_dict(), **params})
    ctl = GacppController(cfg)
    assert s.init(**params) == [0] * (len(params) + 3), s.errors()
    params = dict(params)
    plants = KneePlant(plant), KneePlant(plant)
    pattern = GaitPattern()
    vr_in = (ctypes.c_uint * 3)(*[s.var[n].valueReference for n in ("theta_ref", "theta_ref_preview", "theta")])
    vr_st = (ctypes.c_uint * 1)(s.var["stance"].valueReference)
    vr_out = (ctypes.c_uint * len(outputs))(*[s.var[n].valueReference for n in outputs])
    vals, out, st = (ctypes.c_double * 3)(), (ctypes.c_double * len(outputs))(), (ctypes.c_int * 1)()
    rows_c, rows_p = [], []
    for k in range(n):
        for name, value in (sets or {}).get(k, {}).items():
            assert s.set(name, value) == 0, s.errors()
            params[name] = value
        for phase in {name.split("_", 1)[1] for name in (sets or {}).get(k, {})}:
            ctl.set_nominal(phase, params.get(f"J_{phase}", getattr(cfg, f"J_{phase}")),
                            params.get(f"B_{phase}", getattr(cfg, f"B_{phase}")))
        t = k * H
        theta_ref, stance = pattern.reference(t)
        ahead = pattern.reference(t + 2 * H)[0]
        vals[0], vals[1], vals[2] = theta_ref, ahead, plants[0].theta
        st[0] = int(stance)
        assert s.dll.fmi2SetReal(s.c, vr_in, 3, vals) == 0
        assert s.dll.fmi2SetBoolean(s.c, vr_st, 1, st) == 0
        assert s.do_step(t) == 0, s.errors()
        assert s.dll.fmi2GetReal(s.c, vr_out, len(outputs), out) == 0
        plants[0].step(out[0], stance, H)
        rows_c.append((plants[0].theta, *out))
        tau = ctl.step(theta_ref, plants[1].theta, stance, ahead)
        plants[1].step(tau, stance, H)
        rows_p.append((plants[1].theta, *(getattr(ctl, name) for name in outputs)))
    return np.array(rows_c), np.array(rows_p), ctl
