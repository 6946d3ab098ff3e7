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
``identify``           per-phase recursive identification of J and B, the torque's delay
``parameters``         the controller's parameter table (defaults, units, bounds, refusals)
``adapt``              online adaptation of the nominal models (beyond the paper)
``robustness``         the loop's largest pole over nominal/true J and B ratios
=====================  ====================================================================
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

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
    "parameters": ("PARAMETERS", "Parameter"),
    "adapt": ("Adaptation",),
    "robustness": ("robustness_map",),
}

# editors and type checkers see the names where they live; tests/test_layout.py holds this in step with _NAMES
if TYPE_CHECKING:
    from gacpp.core.adapt import Adaptation
    from gacpp.core.analysis import (
        PlantModel,
        analyze,
        closed_loop_poles,
        loop_analysis,
        plant_model,
        pole_zero_data,
        report,
        stability_table,
        zd_over_g,
    )
    from gacpp.core.controller import CHOICES, MODES, ControllerConfig, GacppController, controller_design
    from gacpp.core.design import (
        ALLOWANCE_FORMS,
        Q_METHODS,
        allowance_filter,
        dob_filters,
        feedforward,
        pd_filter,
        q_filter,
    )
    from gacpp.core.filters import SWITCHING, Filter, SwitchedFilter, normalize
    from gacpp.core.identify import IdentificationResult, PhaseRLS, identify, identify_log
    from gacpp.core.models import PHASES, DiscreteModel, PhaseModel, check_sampling_period, discretize, phase_models
    from gacpp.core.paper import KD, KP, PHASE_DURATION, Q_CUTOFF_HZ, TABLE2, TAU_MAX, G
    from gacpp.core.parameters import PARAMETERS, Parameter
    from gacpp.core.robustness import robustness_map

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
