"""The value mirror shared with the FMI shim (``fmu_src/shim/gacpp_fmi2_shim.c``): the block
the shim answers get/set from in step mode, without calling Python (see :class:`_Mirror`)."""

from __future__ import annotations

import ctypes
import functools
import logging
import operator
import os
import sys
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from gacpp.fmu_src.base.declarations import _STEP_MODE, _Slot

__all__ = ["MIRROR_FIELDS", "MIRROR_CONSTANTS", "mirror_ctype"]

# ``slave`` below is an FmuSlaveBase (typed Any: slave.py imports this module)
_pylog = logging.getLogger(__name__)

# ------------------------------------------------------------------------------------------------
# The block's layout: its one definition, for both sides
# ------------------------------------------------------------------------------------------------
# The shim's C struct ShimMirror and the constants below are written from these two tables into
# the header gacpp_shim_mirror.h by the shim's build (gacpp.fmu.shim.mirror_header), which
# fmu_src/shim/gacpp_fmi2_shim.c includes; _MirrorHeader below is made from the same tables. The
# build reads them from this file as literals (ast.literal_eval), without importing it: keep
# them plain literals, and change the layout only here.

#: The header of the block, in order: ``(name, C type, what it holds)``. A C type is a scalar of
#: :data:`_SCALARS`, a pointer (ending in ``*``) or ``<scalar>[<constant>]``.
MIRROR_FIELDS = (
    ("active", "int", "written by the slave: 1 in the state stepComplete"),
    ("dirty", "int", "DIRTY_* bits, written by the shim: what the slave has not taken yet"),
    ("n", "size_t", "value references 0 .. n-1"),
    ("real", "double *", "Real values by value reference"),
    ("ints", "int *", "Integer and Boolean values by value reference"),
    ("flags", "unsigned char *", "MIRROR_* bits by value reference, written by the slave"),
    ("reason", "char[MIRROR_REASON_SIZE]", "with DIRTY_REFUSED: why the shim refused a call"),
    # the fast doStep, armed by the slave (_Mirror.arm); the PyObject pointers are borrowed
    ("fast", "int", "written by the slave: 1 when the shim may run a doStep itself"),
    ("logged", "int", "written by the slave: it queued a message for the host"),
    ("h_accepted", "double", "the step size the slave accepted last"),
    ("t_expected", "double", "the next communication point (written by the shim after a fast step)"),
    ("t_tol", "double", "|t - t_expected| allowed on the fast path"),
    ("t_last_free", "double", "steps ending by this time need no stopTime check"),
    ("steps", "long long", "fast steps done by the shim that the slave has not counted yet"),
    ("slave", "void *", "the slave object, valid until fmi2Reset / fmi2FreeInstance"),
    ("step", "void *", "type(slave).step"),
    ("problem", "void *", "type(slave)._fast_problem(slave, t, h, exception or None)"),
    ("none", "void *", "Python's None"),
    ("real_values", "void *", "f(slave) -> tuple of the values of real[real_first:real_stop]"),
    ("int_values", "void *", "f(slave) -> tuple of the values of ints[int_first:int_stop], or NULL"),
    ("real_first", "size_t", "first value reference written by real_values"),
    ("real_stop", "size_t", "last value reference written by real_values, plus one"),
    ("int_first", "size_t", "first value reference written by int_values"),
    ("int_stop", "size_t", "last value reference written by int_values, plus one"),
    ("n_pull", "size_t", "inputs the fast doStep hands over to the slave"),
    ("pull_vr", "const size_t *", "their value references"),
    ("pull_kind", "const int *", "their kinds (PULL_REAL, PULL_INTEGER, PULL_BOOLEAN)"),
    ("pull_name", "void *const *", "their attribute names (str objects)"),
)

#: Constants both sides use: ``(name, value, meaning)``.
MIRROR_CONSTANTS = (
    ("MIRROR_REASON_SIZE", 512, "bytes of the reason, its terminating NUL included"),
    # bits of flags[vr]
    ("MIRROR_GET_REAL", 1, "the shim may answer fmi2GetReal of this variable"),
    ("MIRROR_SET_REAL", 2, "the shim may store fmi2SetReal of this input"),
    ("MIRROR_GET_INTEGER", 4, "the shim may answer fmi2GetInteger"),
    ("MIRROR_SET_INTEGER", 8, "the shim may store fmi2SetInteger"),
    ("MIRROR_GET_BOOLEAN", 16, "the shim may answer fmi2GetBoolean"),
    ("MIRROR_SET_BOOLEAN", 32, "the shim may store fmi2SetBoolean"),
    ("MIRROR_WRITTEN", 64, "set by the shim: the host set this input through the mirror at least once"),
    # bits of dirty
    ("DIRTY_INPUTS", 1, "inputs stored that the slave has not taken yet"),
    ("DIRTY_REFUSED", 2, "the shim refused a call: the slave enters the error state with the reason"),
    # pull_kind[i]
    ("PULL_REAL", 0, "a Real input: a Python float"),
    ("PULL_INTEGER", 1, "an Integer input: a Python int"),
    ("PULL_BOOLEAN", 2, "a Boolean input: a Python bool"),
)

_SCALARS = {"int": ctypes.c_int, "size_t": ctypes.c_size_t, "double": ctypes.c_double,
            "long long": ctypes.c_longlong, "char": ctypes.c_char, "unsigned char": ctypes.c_ubyte}
_CONSTANT = {name: value for name, value, _meaning in MIRROR_CONSTANTS}


def mirror_ctype(ctype: str) -> Any:
    """The ctypes type of a C type of :data:`MIRROR_FIELDS` (every pointer is ``c_void_p``: this
    side handles addresses). ValueError naming the type when it is none of the three forms."""
    if ctype.endswith("*"):
        return ctypes.c_void_p
    if ctype in _SCALARS:
        return _SCALARS[ctype]
    base, bracket, size = ctype.partition("[")
    if bracket and size.endswith("]") and base in _SCALARS and size[:-1] in _CONSTANT:
        return _SCALARS[base] * _CONSTANT[size[:-1]]
    raise ValueError(f"mirror layout: C type {ctype!r} is not a scalar of {sorted(_SCALARS)}, a pointer or "
                     "<scalar>[<constant of MIRROR_CONSTANTS>]")


_MIRROR_GET = {"Real": _CONSTANT["MIRROR_GET_REAL"], "Integer": _CONSTANT["MIRROR_GET_INTEGER"],
               "Boolean": _CONSTANT["MIRROR_GET_BOOLEAN"]}
_MIRROR_SET = {"Real": _CONSTANT["MIRROR_SET_REAL"], "Integer": _CONSTANT["MIRROR_SET_INTEGER"],
               "Boolean": _CONSTANT["MIRROR_SET_BOOLEAN"]}
_MIRROR_WRITTEN = _CONSTANT["MIRROR_WRITTEN"]
_DIRTY_INPUTS = _CONSTANT["DIRTY_INPUTS"]
_DIRTY_REFUSED = _CONSTANT["DIRTY_REFUSED"]
_PULL_KIND = {float: _CONSTANT["PULL_REAL"], int: _CONSTANT["PULL_INTEGER"], bool: _CONSTANT["PULL_BOOLEAN"]}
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
    """The block's header (ShimMirror in the shim), made from :data:`MIRROR_FIELDS`."""

    _fields_ = [(name, mirror_ctype(ctype)) for name, ctype, _what in MIRROR_FIELDS]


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

    __slots__ = ("header", "real", "ints", "flags", "pull_slots", "step_slots", "all_slots", "active",
                 "out_real", "out_ints", "covers_real_outputs", "armed", "broken", "keep")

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
        # after a successful doStep only the served outputs change (inputs are the host's,
        # parameters are fixed in step mode): one span per array (push_outputs)
        outputs = [s for s in step if s.causality == "output"]
        self.out_real = self._span(slots, [s for s in outputs if s.pytype is float])
        self.out_ints = self._span(slots, [s for s in outputs if s.pytype is not float])
        real_outputs = {s.vr for s in slots if s.pytype is float and s.causality == "output"}
        self.covers_real_outputs = real_outputs <= {s.vr for s in outputs if s.pytype is float}
        self.armed = False  # the shim's fast doStep may run this slave's steps (arm)
        self.broken = False  # a value ctypes could not store: everything through Python from now
        self.keep: tuple = ()  # what the shim's pointers point to, kept alive here

    @staticmethod
    def _span(slots: Sequence[_Slot], chosen: Sequence[_Slot]) -> Optional[tuple]:
        """``(first vr, last vr + 1, getter)`` writing the values of ``chosen`` with one slice
        assignment: the span from the first to the last, the numeric variables between them
        included (their own values: the shim reads an array's entry only for a variable of that
        array's type that it serves, so an entry of another variable is never read); None when
        nothing is chosen or a String variable lies between (then :meth:`push` does it)."""
        if not chosen:
            return None
        first, last = min(s.vr for s in chosen), max(s.vr for s in chosen)
        between = slots[first:last + 1]
        if any(s.pytype is str for s in between):
            return None
        return first, last + 1, _values_getter([s.name for s in between])

    def push_outputs(self, slave: Any) -> Optional[bool]:
        """Write the served outputs after a successful step; whether the real values written
        (the real outputs, when :attr:`covers_real_outputs`) are all finite, as one sum (None:
        not known, check them one by one)."""
        real = self.out_real
        try:
            finite = None
            if real is not None:
                first, stop, values_of = real
                values = values_of(slave)
                self.real[first:stop] = values
                total = sum(values)
                # NaN or infinity anywhere makes the sum NaN or infinite (x - x is then NaN);
                # finite values whose sum overflows only cost the slave's check of each value
                finite = total - total == 0.0
            ints = self.out_ints
            if ints is not None:
                first, stop, values_of = ints
                self.ints[first:stop] = values_of(slave)
        except Exception as exc:  # a value ctypes cannot store: keep every call in Python
            self.off(slave, exc)
            return None
        if not self.active:
            self.header.active = 1
            self.active = True
        return finite if self.covers_real_outputs else None

    def fast_outputs(self) -> Optional[tuple]:
        """What the slave's fast doStep writes: ``(real array, first, stop, getter, ints)``,
        ``ints`` None or ``(int array, first, stop, getter)``; None when the mirror does not
        serve every real output (then each doStep takes the full path)."""
        if self.out_real is None or not self.covers_real_outputs:
            return None
        ints = None if self.out_ints is None else (self.ints, *self.out_ints)
        return (self.real, *self.out_real, ints)

    def arm(self, slave: Any) -> None:
        """Let the shim run the common doStep itself (``fast_do_step`` in the shim): it sets the
        stored inputs on the slave, calls ``type(slave).step``, writes the outputs
        (:meth:`fast_outputs`) into the block and checks them finite, all in C; the slave's
        ``_fast_problem`` decides anything unusual. The shim may do so while ``fast`` is 1, which
        :meth:`sync` keeps equal to "in step mode, a step size accepted"; it counts its steps in
        ``steps`` and moves ``t_expected``, which :meth:`take_steps` hands back to the slave at the
        start of every call that reaches Python. The pointers are the objects' addresses
        (CPython); the objects are kept alive in :attr:`keep`, the slave itself by pythonfmu until
        fmi2Reset or fmi2FreeInstance, before which the shim disarms."""
        fast = self.fast_outputs()
        if fast is None:
            return
        _real, first, stop, real_values, ints = fast
        cls = type(slave)
        h = self.header
        names = tuple(sys.intern(name) for _vr, name, _t in self.pull_slots)
        vrs = (ctypes.c_size_t * max(len(names), 1))(*[vr for vr, _n, _t in self.pull_slots])
        kinds = (ctypes.c_int * max(len(names), 1))(*[_PULL_KIND.get(t, _PULL_KIND[int])
                                                      for _vr, _n, t in self.pull_slots])
        name_ptrs = (ctypes.c_void_p * max(len(names), 1))(*[id(n) for n in names])
        step, problem = cls.step, cls._fast_problem
        int_values = None if ints is None else ints[3]
        self.keep = (step, problem, real_values, int_values, names, vrs, kinds, name_ptrs)
        h.fast = 0
        h.slave, h.step, h.problem, h.real_values = id(slave), id(step), id(problem), id(real_values)
        h.none = id(None)
        h.int_values = id(int_values) if int_values is not None else None
        h.real_first, h.real_stop = first, stop
        h.int_first, h.int_stop = (ints[1], ints[2]) if ints is not None else (0, 0)
        h.pull_vr, h.pull_kind, h.pull_name = (ctypes.addressof(vrs), ctypes.addressof(kinds),
                                                ctypes.addressof(name_ptrs))
        h.n_pull = len(names)
        h.steps = 0
        self.armed = True

    def take_steps(self, slave: Any) -> None:
        """The steps the shim ran since the slave last looked: their count and the next point."""
        header = self.header
        n = header.steps
        if n:
            header.steps = 0
            slave._n_steps += n
            slave._t_expected = header.t_expected

    def sync(self, slave: Any) -> None:
        """Tell the shim what its fast doStep checks (the slave's step state) and whether it may
        run (step mode, a step size accepted, the mirror serving)."""
        header = self.header
        h = slave._h_accepted
        fast = self.armed and self.active and not self.broken and slave._mode is _STEP_MODE and h == h
        if fast:
            header.h_accepted = h
            header.t_expected = slave._t_expected
            header.t_tol = slave._t_tol
            header.t_last_free = slave._t_last_free
        header.fast = 1 if fast else 0

    def activate(self) -> None:
        """Let the shim serve calls (the instance is in step mode)."""
        self.header.active = 1
        self.active = True

    def off(self, slave: Any, exc: BaseException) -> None:
        """Stop serving from the mirror (every call then goes through Python)."""
        _pylog.debug("%s: value mirror off: %s", slave.instance_name, exc)
        self.header.fast = 0
        self.broken = True
        self.header.active = 0
        self.active = False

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
            self.off(slave, exc)
            return
        active = slave._mode is _STEP_MODE
        if active is not self.active:
            self.header.active = 1 if active else 0
            self.active = active
        if self.armed:
            self.sync(slave)


def _entry(method):
    """An FMI entry point other than doStep: inputs from the mirror first, every value back after."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        mirror = self._mirror
        if mirror is None:
            return method(self, *args, **kwargs)
        try:
            if mirror.header.steps:
                mirror.take_steps(self)
            if mirror.header.dirty:
                mirror.pull(self)
            return method(self, *args, **kwargs)
        finally:
            mirror.push(self, mirror.all_slots)

    return wrapper
