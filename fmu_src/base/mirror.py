"""The value mirror shared with the FMI shim (``fmu_src/shim/gacpp_fmi2_shim.c``): the block
the shim answers get/set from in step mode, without calling Python (see :class:`_Mirror`)."""

from __future__ import annotations

import ctypes
import functools
import logging
import operator
import os
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from gacpp.fmu_src.base.declarations import _STEP_MODE, _Slot

# ``slave`` below is an FmuSlaveBase (typed Any: slave.py imports this module)
_pylog = logging.getLogger(__name__)

_MIRROR_GET = {"Real": 1, "Integer": 4, "Boolean": 16}
_MIRROR_SET = {"Real": 2, "Integer": 8, "Boolean": 32}
_MIRROR_WRITTEN = 64  # set by the shim: the host set this input through the mirror
_MIRROR_CLAIM = "gacpp_shim_claim_mirror"


def _ctypes_dlclose(handle: int) -> None:
    try:
        import _ctypes

        _ctypes.dlclose(handle)
    except (ImportError, AttributeError, OSError):
        pass


def _values_getter(names: Sequence[str]) -> Callable[[Any], tuple]:
    """``f(obj)`` -> the attributes ``names`` of ``obj`` as a tuple, in one C call."""
    if not names:
        return lambda obj: ()
    if len(names) == 1:  # attrgetter of one name returns the value itself
        get = operator.attrgetter(names[0])
        return lambda obj: (get(obj),)
    return operator.attrgetter(*names)


class _MirrorHeader(ctypes.Structure):
    # must match ShimMirror in fmu_src/shim/gacpp_fmi2_shim.c
    _fields_ = [("active", ctypes.c_int), ("dirty", ctypes.c_int), ("n", ctypes.c_size_t),
                ("real", ctypes.c_void_p), ("ints", ctypes.c_void_p), ("flags", ctypes.c_void_p),
                ("reason", ctypes.c_char * 512)]


# bits of _MirrorHeader.dirty (DIRTY_INPUTS, DIRTY_REFUSED in the shim)
_DIRTY_INPUTS = 1
_DIRTY_REFUSED = 2


class _Mirror:
    """The shim's copy of this instance's values, so that get/set in step mode stay in C.

    A get or set through pythonfmu costs a few microseconds of Python per call; a communication
    step of the walking loop makes six of them and three doSteps. The FMI shim therefore keeps a
    mirror of the Integer, Real and Boolean inputs, parameters and outputs (those declared
    without direct feedthrough, ``depends_on=()``). While ``active`` (the
    instance is in the state stepComplete) it answers fmi2GetXXX of mirrored variables from it
    and stores fmi2SetXXX of inputs that need no check beyond "finite" into it (setting
    ``dirty``), without calling Python. Any other call (another state, another variable, a NaN,
    an input with min/max or a validator) goes to the slave as before, which refuses and logs.

    The slave's attributes stay the values of record: every FMI call that reaches Python first
    takes the inputs the shim stored (when ``dirty``) and ends by writing the values back (after
    doStep the outputs and inputs only; parameters cannot change there) and ``active``.
    """

    __slots__ = ("header", "real", "ints", "flags", "pull_slots", "step_slots", "all_slots", "active")

    def __init__(self, address: int, slots: Sequence[_Slot], serve: bool = True):
        n = len(slots)
        self.header = _MirrorHeader.from_address(address)
        self.real = (ctypes.c_double * n).from_address(self.header.real)
        self.ints = (ctypes.c_int * n).from_address(self.header.ints)
        self.active = False  # what header.active holds (the shim only reads it)
        self.flags = flags = (ctypes.c_ubyte * n).from_address(self.header.flags)
        pull, step, every = [], [], []
        for s in slots:
            flag = 0
            # an output is served only if declared without direct feedthrough (depends_on=()):
            # one that follows its inputs between two doSteps must be read from the slave
            servable = s.causality in ("input", "parameter") or (s.causality == "output" and s.depends_on == ())
            if serve and s.type in _MIRROR_GET and servable:
                flag |= _MIRROR_GET[s.type]
                every.append(s)
                if s.causality != "parameter":
                    step.append(s)
                if s.causality == "input" and s.min is None and s.max is None and s.validator is None:
                    flag |= _MIRROR_SET[s.type]
                    pull.append(s)
            flags[s.vr] = flag
        self.pull_slots = tuple((s.vr, s.name, s.pytype) for s in pull)
        self.step_slots, self.all_slots = self._runs(step), self._runs(every)

    def _runs(self, slots: Sequence[_Slot]) -> tuple:
        """(array, first vr, last vr + 1, getter of the values as a tuple) per run of
        consecutive value references of one array: one slice assignment each."""
        out = []
        for real in (True, False):
            chosen = [s for s in slots if (s.pytype is float) == real]
            array = self.real if real else self.ints
            i = 0
            while i < len(chosen):
                j = i + 1
                while j < len(chosen) and chosen[j].vr == chosen[j - 1].vr + 1:
                    j += 1
                getter = _values_getter([s.name for s in chosen[i:j]])
                out.append((array, chosen[i].vr, chosen[j - 1].vr + 1, getter))
                i = j
        return tuple(out)

    @classmethod
    def claim(cls, slave: Any) -> Optional["_Mirror"]:
        """The mirror the shim made for this instance, or None (no shim, or an older one).

        Every slave claims it, also one with ``value_mirror = False`` (then no variable is
        flagged): the block is also how the shim hands over a call it refused itself.
        """
        if not slave.resources or not hasattr(os, "RTLD_NOLOAD"):
            return None
        binaries = Path(slave.resources).parent / "binaries"
        for lib in sorted(binaries.glob("*/*.so")):
            if lib.name == "pythonfmu-export.so":
                continue
            try:  # only the binary the importer already loaded, never a second copy
                shim = ctypes.CDLL(str(lib), mode=os.RTLD_NOLOAD | os.RTLD_LOCAL)
                claim = getattr(shim, _MIRROR_CLAIM)
            except (OSError, AttributeError):
                continue
            claim.restype = ctypes.c_void_p
            claim.argtypes = [ctypes.c_size_t]
            address = claim(len(slave._slots))
            # the importer keeps the binary loaded; give back the reference RTLD_NOLOAD took, so
            # that the importer's dlclose unloads it
            _ctypes_dlclose(shim._handle)
            if address:
                return cls(address, slave._slots, slave.value_mirror)
        return None

    def written(self, vr: int) -> bool:
        """Whether the host set this input through the mirror since the slave was created."""
        return bool(self.flags[vr] & _MIRROR_WRITTEN)

    def pull(self, slave: Any) -> None:
        """Take the inputs the shim stored, and a call the shim refused (the error state)."""
        header = self.header
        dirty = header.dirty
        header.dirty = 0
        if dirty & _DIRTY_INPUTS:
            real, ints = self.real, self.ints
            for vr, name, pytype in self.pull_slots:
                setattr(slave, name, real[vr] if pytype is float else pytype(ints[vr]))
        if dirty & _DIRTY_REFUSED:  # the shim logged the reason already
            slave._fail(header.reason.decode("utf-8", "replace"), log=False)

    def push(self, slave: Any, runs) -> None:
        """Write values back and say whether the shim may serve calls (state stepComplete)."""
        try:
            for array, first, stop, values_of in runs:
                array[first:stop] = values_of(slave)
        except Exception as exc:  # a value ctypes cannot store: keep every call in Python
            _pylog.debug("%s: value mirror off: %s", slave.instance_name, exc)
            self.header.active = 0
            self.active = False
            return
        active = slave._mode is _STEP_MODE
        if active is not self.active:
            self.header.active = 1 if active else 0
            self.active = active


def _entry(method):
    """An FMI entry point other than doStep: inputs from the mirror first, every value back after."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        mirror = self._mirror
        if mirror is None:
            return method(self, *args, **kwargs)
        try:
            if mirror.header.dirty:
                mirror.pull(self)
            return method(self, *args, **kwargs)
        finally:
            mirror.push(self, mirror.all_slots)

    return wrapper
