"""Shared base of the project's pythonfmu slaves (see ``fmu_src/README.md``).

- :mod:`.slave`: :class:`FmuSlaveBase`, the FMI 2.0 state machine, error state and FMU state;
- :mod:`.declarations`: :class:`Var`, the validators and :class:`Mode`;
- :mod:`.state`: the plain-data encoding of the FMU state;
- :mod:`.mirror`: the value mirror shared with the FMI shim.
"""

from .declarations import Mode, Var, in_range, nonnegative, positive
from .slave import COMM_POINT_RTOL, STEP_SIZE_RTOL, FmuSlaveBase
from .state import STATE_FORMAT

__all__ = [
    "FmuSlaveBase",
    "Mode",
    "Var",
    "positive",
    "nonnegative",
    "in_range",
    "STATE_FORMAT",
    "COMM_POINT_RTOL",
    "STEP_SIZE_RTOL",
]
