"""The algorithm: phase models, filters, design, the controller, analysis and identification.

numpy and scipy only; this room imports nothing else of the project. The names below are
imported when first used, so ``import gacpp.core`` (and ``gacpp.core.paper``, which the plants
and every FMU import) costs nothing.

=====================  ====================================================================
module                 what it holds
=====================  ====================================================================
``paper``              the paper's numbers: Table 2, human factors, gains, torque limit
``models``             ZOH phase models ``G = Bo/Ao`` and their sampling zero
``filters``            the per-sample filter runtime, serial and parallel switching
``design``             Q filter, allowance forms, DOB filters, ZPETC feedforward, PD
``controller``         :class:`GacppController` and :class:`ControllerConfig`
``analysis``           loop analysis: pole-zero data, Zu/Zd, closed-loop poles, margins
``identify``           per-phase recursive identification of J and B
=====================  ====================================================================
"""

from __future__ import annotations

import importlib

_NAMES = {
    "paper": ("TABLE2", "G", "TAU_MAX", "KP", "KD", "Q_CUTOFF_HZ", "PHASE_DURATION"),
    "models": ("PHASES", "PhaseModel", "DiscreteModel", "discretize", "phase_models", "check_sampling_period"),
    "filters": ("Filter", "SwitchedFilter", "SWITCHING", "normalize"),
    "design": ("ALLOWANCE_FORMS", "Q_METHODS", "q_filter", "allowance_filter", "dob_filters", "feedforward",
               "pd_filter"),
    "controller": ("MODES", "CHOICES", "ControllerConfig", "GacppController", "controller_design"),
    "analysis": ("analyze", "closed_loop_poles", "stability_table", "zd_over_g", "pole_zero_data", "loop_analysis",
                 "report", "plant_model", "PlantModel"),
    "identify": ("identify", "identify_log", "PhaseRLS", "IdentificationResult"),
}
_WHERE = {name: module for module, names in _NAMES.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'gacpp.core' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"gacpp.core.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
