"""The step program of the master: one communication step as a fixed list of FMI calls.

:class:`Exchange` holds the arrays of one typed block of variables of one FMU (with the unit
conversions of the role binding); :class:`Op` is one call (get, set, doStep with its sub-steps,
or the recording of a row). :class:`PythonLoop` and :class:`CLoop` run the same program, in
Python or in ``gacpp/cosim/csrc/cosim_steps.c`` (:mod:`gacpp.cosim.cloop`), with the same calls
in the same order and the same arithmetic, so that both give the same results bit for bit.
"""

from __future__ import annotations

import ctypes

from gacpp.cosim import cloop
from gacpp.cosim.role_fmu import value_references

__all__ = ["EXCHANGED", "Exchange", "Op", "PythonLoop", "CLoop"]


#: the exchanged kinds of FMU variable: (kind, FMI 2.0 types, FMI 3.0 types)
EXCHANGED = (("Real", ("Real",), ("Float64",)), ("Integer", ("Integer", "Enumeration"), ("Int32",)),
              ("Boolean", ("Boolean",), ("Boolean",)))


class Exchange:
    """Pre-built arrays for one typed block of variables of one FMU; ``conversions``: ``{index:
    Conversion}`` of the elements whose unit the role binding converts."""

    __slots__ = ("names", "vr", "buf", "n", "kind", "conversions", "tmp")

    def __init__(self, variables, kind: str, conversions=None):
        self.names = [v.name for v in variables]
        self.vr = value_references(variables)
        self.n = len(variables)
        self.kind = kind
        self.buf = (ctypes.c_double * self.n)() if kind == "Real" else (ctypes.c_int * self.n)()
        self.conversions = dict(conversions or {})
        self.tmp = (ctypes.c_bool * self.n)() if kind == "Boolean" else None


class Op:
    """One FMI call of the step program (or the recording of a row)."""

    __slots__ = ("op", "rf", "ex", "links", "last", "fn", "fmi", "substeps")

    def __init__(self, op: int, rf, ex: Exchange | None = None):
        self.op, self.rf, self.ex = op, rf, ex
        self.links = []
        self.last = None
        self.fmi = rf.fmi if rf is not None else 2
        self.substeps = rf.binding.substeps if rf is not None and rf.binding is not None else 1
        if op == cloop.OP_GET:
            self.fn = rf.getter(ex.kind)
        elif op == cloop.OP_SET:
            self.fn = rf.setter(ex.kind)
        elif op == cloop.OP_STEP:
            self.fn = rf.stepper()
        else:
            self.fn = None

    def what(self, t: float, h: float) -> str:
        if self.op == cloop.OP_GET:
            return f"get{self.ex.kind}"
        if self.op == cloop.OP_SET:
            return f"set{self.ex.kind}"
        return f"doStep(t={t:.6g}, h={h:g})"

    def run_python(self, t: float, h: float) -> None:
        """The call in Python (initialisation, and the loop without a C compiler): the same calls
        and the same arithmetic as gacpp_cosim_steps."""
        op = self.op
        if op == cloop.OP_GET:
            st = self._get()
        elif op == cloop.OP_SET:
            ex = self.ex
            buf = ex.buf
            for j, src, i in self.links:
                buf[j] = src[i]
            for j, c in ex.conversions.items():
                buf[j] = (buf[j] - c.offset) / c.factor
            now = buf[:]
            if now == self.last:  # inputs keep their values: only changed ones are sent
                return
            st = self._set(buf)
            if st > 1:
                self.rf.check(st, self.what(t, h))
            self.last = now
            return
        else:
            st = self._step(t, h)
        if st > 1:
            self.rf.check(st, self.what(t, h))

    def _get(self) -> int:
        ex, c = self.ex, self.rf._c
        if self.fmi == 2:
            st = self.fn(c, ex.vr, ex.n, ex.buf)
        elif ex.kind == "Boolean":
            st = self.fn(c, ex.vr, ex.n, ex.tmp, ex.n)
            for j in range(ex.n):
                ex.buf[j] = 1 if ex.tmp[j] else 0
        else:
            st = self.fn(c, ex.vr, ex.n, ex.buf, ex.n)
        buf = ex.buf
        for j, conv in ex.conversions.items():
            buf[j] = conv.factor * buf[j] + conv.offset
        return st

    def _set(self, buf) -> int:
        ex, c = self.ex, self.rf._c
        if self.fmi == 2:
            return self.fn(c, ex.vr, ex.n, buf)
        if ex.kind == "Boolean":
            for j in range(ex.n):
                ex.tmp[j] = buf[j] != 0
            return self.fn(c, ex.vr, ex.n, ex.tmp, ex.n)
        return self.fn(c, ex.vr, ex.n, buf, ex.n)

    def _step(self, t: float, h: float) -> int:
        k = self.substeps
        hs = h / k if k > 1 else h
        worst = 0
        for i in range(k):
            ti = t + i * hs if k > 1 else t
            if self.fmi == 2:
                st = self.fn(self.rf._c, ctypes.c_double(ti), ctypes.c_double(hs), 1)
            else:
                flags = [ctypes.c_bool(False) for _ in range(3)]
                last = ctypes.c_double(ti)
                st = self.fn(self.rf._c, ctypes.c_double(ti), ctypes.c_double(hs), True, *map(ctypes.byref, flags),
                             ctypes.byref(last))
                if st <= 1 and flags[1].value:  # terminateSimulation
                    self.rf.hosted.messages.append((3, "the FMU asked to terminate the simulation"))
                    st = 3
            worst = max(worst, st)
            if worst > 1:
                break
        return worst


class PythonLoop:
    name = "python"

    def __init__(self, program, columns, rows):
        self.program, self.columns, self.rows = program, columns, rows
        self.count = 0

    def run(self, k0: int, k1: int, h: float) -> None:
        program, columns, rows = self.program, self.columns, self.rows
        for k in range(k0, k1):
            t = k * h
            for op in program:
                if op.op == cloop.OP_RECORD:
                    rows[self.count] = [buf[j] for buf, j, _ in columns]
                    self.count += 1
                else:
                    op.run_python(t, h)


class CLoop:
    """The same program as C structures for ``gacpp_cosim_steps`` (gacpp/cosim/csrc/cosim_steps.c)."""

    name = "c"

    def __init__(self, lib, program, columns, rows):
        self._fn = lib.gacpp_cosim_steps
        self.program = program
        self._ops = (cloop.GacppOp * len(program))()
        self._keep = []  # arrays the C structures point into
        for i, op in enumerate(program):
            c = self._ops[i]
            c.op = op.op
            if op.op == cloop.OP_RECORD:
                continue
            c.fn = ctypes.cast(op.fn, ctypes.c_void_p).value
            c.c = op.rf._c
            c.fmi = op.fmi
            c.substeps = op.substeps
            if op.ex is not None:
                ex = op.ex
                c.kind = _C_KINDS[ex.kind]
                c.vr = ctypes.addressof(ex.vr)
                c.n = ex.n
                c.buf = ctypes.addressof(ex.buf)
                if ex.tmp is not None:
                    c.tmp = ctypes.addressof(ex.tmp)
                if ex.conversions:
                    index = (ctypes.c_size_t * len(ex.conversions))(*ex.conversions)
                    factor = (ctypes.c_double * len(ex.conversions))(*[v.factor for v in ex.conversions.values()])
                    offset = (ctypes.c_double * len(ex.conversions))(*[v.offset for v in ex.conversions.values()])
                    self._keep += [index, factor, offset]
                    c.nconv = len(ex.conversions)
                    c.conv_index, c.conv_factor, c.conv_offset = map(ctypes.addressof, (index, factor, offset))
            if op.op == cloop.OP_SET:
                src = (ctypes.c_void_p * ex.n)(*[_element(buf, i) for _, buf, i in op.links])
                last = type(ex.buf)()
                if op.last is not None:  # the values sent at initialisation
                    last[:] = op.last
                    c.have_last = 1
                self._keep += [src, last]
                c.src = ctypes.addressof(src)
                c.last = ctypes.addressof(last)
        cols = (ctypes.c_void_p * max(len(columns), 1))(*[_element(buf, j) for buf, j, _ in columns])
        kinds = (ctypes.c_int * max(len(columns), 1))(*[_C_KINDS[kind] for _, _, kind in columns])
        self._keep += [cols, kinds, rows]
        self._rec = cloop.GacppRecord(len(columns), ctypes.addressof(cols), ctypes.addressof(kinds),
                                      rows.ctypes.data, rows.shape[0], 0)
        self._k = ctypes.c_long()
        self._i = ctypes.c_size_t()
        self._st = ctypes.c_int()

    @property
    def count(self) -> int:
        return self._rec.count

    def run(self, k0: int, k1: int, h: float) -> None:
        why = self._fn(self._ops, len(self.program), ctypes.byref(self._rec), k0, k1, h,
                       ctypes.byref(self._k), ctypes.byref(self._i), ctypes.byref(self._st))
        if why == cloop.STOP_NONE:
            return
        if why != cloop.STOP_STATUS:  # a bug of the master, not of an FMU
            raise RuntimeError(f"gacpp_cosim_steps stopped with code {why} at step {self._k.value}")
        op = self.program[self._i.value]
        op.rf.check(self._st.value, op.what(self._k.value * h, h))


_C_KINDS = {"Real": cloop.KIND_REAL, "Integer": cloop.KIND_INT, "Boolean": cloop.KIND_BOOL}


def _element(buf, i: int) -> int:
    """Address of element ``i`` of a ctypes array."""
    return ctypes.addressof(buf) + i * ctypes.sizeof(buf._type_)
