"""GACPP: hybrid disturbance-observer control of a knee exoskeleton, as FMI 2.0 co-simulation components.

The public face: the names below are imported when first used, so ``import gacpp`` is cheap
(every FMU carries this file):

    from gacpp import GacppController, ControllerConfig
    ctl = GacppController(ControllerConfig(mode="gacpp", allowance="dc"))
    tau = ctl.step(theta_ref, theta, stance)

The rooms (README, "Layout"): :mod:`gacpp.core` the algorithm, :mod:`gacpp.plants` the
physics, :mod:`gacpp.fmu` making FMUs, :mod:`gacpp.cosim` running the loop, :mod:`gacpp.study`
comparisons and sweeps, :mod:`gacpp.cli` the command line; :mod:`gacpp.errors` the exceptions.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_NAMES = {
    "gacpp.core.controller": ("GacppController", "ControllerConfig", "MODES", "controller_design"),
    "gacpp.core.design": ("q_filter", "allowance_filter", "dob_filters", "feedforward", "pd_filter"),
    "gacpp.core.models": ("phase_models", "discretize"),
    "gacpp.core.paper": ("TABLE2",),
    "gacpp.core.analysis": ("analyze",),
    "gacpp.core.identify": ("identify", "identify_log"),
    "gacpp.plants": ("KneePlant", "KneePlantConfig", "GaitPattern", "GaitConfig", "scenario"),
    "gacpp.cosim.inprocess": ("make_setup", "simulate_inprocess"),
    "gacpp.cosim.fmu_engine": ("run_cosimulation",),
    "gacpp.errors": ("GacppError", "ControllerError", "ContractError", "FmuError", "FmuBuildError"),
}

# editors and type checkers see the names where they live; tests/test_layout.py holds this in step with _NAMES
if TYPE_CHECKING:
    from gacpp.core.analysis import analyze
    from gacpp.core.controller import MODES, ControllerConfig, GacppController, controller_design
    from gacpp.core.design import allowance_filter, dob_filters, feedforward, pd_filter, q_filter
    from gacpp.core.identify import identify, identify_log
    from gacpp.core.models import discretize, phase_models
    from gacpp.core.paper import TABLE2
    from gacpp.cosim.fmu_engine import run_cosimulation
    from gacpp.cosim.inprocess import make_setup, simulate_inprocess
    from gacpp.errors import ContractError, ControllerError, FmuBuildError, FmuError, GacppError
    from gacpp.plants import GaitConfig, GaitPattern, KneePlant, KneePlantConfig, scenario

_WHERE = {name: module for module, names in _NAMES.items() for name in names}

__all__ = ["__version__", *sorted(_WHERE)]


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'gacpp' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
