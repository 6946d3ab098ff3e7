"""The compiled Model Exchange loops (gacpp/cosim/csrc/me_steps.c) on fake FMI functions (ctypes
callbacks that record each call and answer a chosen status): the calls are made one at a time in
their order, the first status above fmi2Warning stops the loop before the next call, and the
status reported is the worst one returned (fmi2Warning then fmi2Discard is fmi2Discard, not the
fmi2Error an OR of the two would give)."""

from __future__ import annotations

import ctypes
from ctypes import CFUNCTYPE, POINTER, byref, c_double, c_int, c_long, c_size_t, c_void_p

import pytest

from gacpp.cosim import model_exchange

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3
FAULT_STATUS = 1
RK4_REACHED, RK4_FAILED = 0, -1

_TIME = CFUNCTYPE(c_int, c_void_p, c_double)
_VECTOR = CFUNCTYPE(c_int, c_void_p, POINTER(c_double), c_size_t)
_COMPLETED = CFUNCTYPE(c_int, c_void_p, c_int, POINTER(c_int), POINTER(c_int))
_ARRAY = CFUNCTYPE(c_void_p, c_void_p)  # N_VGetArrayPointer: here the "vector" is the array itself


class _Me(ctypes.Structure):
    """GacppMe of gacpp/cosim/csrc/me_steps.c."""

    _fields_ = [("set_time", c_void_p), ("set_x", c_void_p), ("get_dx", c_void_p), ("get_z", c_void_p),
                ("completed", c_void_p), ("array", c_void_p), ("c", c_void_p), ("nx", c_size_t), ("nz", c_size_t),
                ("needs_completed", c_int), ("discrete", c_int), ("evaluations", c_long),
                ("max_evaluations", c_long), ("fault", c_int), ("status", c_int), ("fault_time", c_double)]


class FakeFmu:
    """The Model Exchange functions the loops call, as callbacks: ``calls`` lists the names in
    order; ``answers[name]`` is a list of the statuses of that function's next calls (OK after)."""

    def __init__(self, nx=1, nz=0, discrete=False, **answers):
        self.calls: list[str] = []
        self.answers = {k: list(v) for k, v in answers.items()}
        self._keep = [_TIME(self._time), _VECTOR(self._vector("set_x")), _VECTOR(self._vector("get_dx")),
                      _VECTOR(self._vector("get_z")), _COMPLETED(self._completed), _ARRAY(lambda v: v)]
        self.me = _Me(*[ctypes.cast(f, c_void_p) for f in self._keep], None, nx, nz, 0, int(discrete), 0, 10_000,
                      0, 0, 0.0)

    def _answer(self, name: str) -> int:
        self.calls.append(name)
        queue = self.answers.get(name)
        return queue.pop(0) if queue else OK

    def _time(self, _c, _t):
        return self._answer("set_time")

    def _vector(self, name):
        def call(_c, values, n):
            if name == "get_dx":
                for i in range(n):
                    values[i] = -1.0  # dx/dt = -1: finite, harmless
            elif name == "get_z":
                for i in range(n):
                    values[i] = 1.0  # no sign change
            return self._answer(name)
        return call

    def _completed(self, _c, _no_set, enter, stop):
        enter[0] = stop[0] = 0
        return self._answer("completed")


@pytest.fixture(scope="module")
def steps():
    shared = model_exchange.steps_library()
    if shared is None:
        pytest.skip("the Model Exchange loops do not compile here")
    lib = ctypes.CDLL(shared._name)  # function objects of its own: the host's argument types stay as they are
    lib.gacpp_me_rhs.restype = lib.gacpp_me_roots.restype = lib.gacpp_me_rk4.restype = c_int
    lib.gacpp_me_rk4.argtypes = [POINTER(_Me), POINTER(c_double), POINTER(c_double), c_double, c_double, c_double,
                                 c_int, c_int, POINTER(c_double), POINTER(c_double), POINTER(c_double)]
    lib.gacpp_me_rhs.argtypes = [c_double, c_void_p, c_void_p, POINTER(_Me)]
    lib.gacpp_me_roots.argtypes = [c_double, c_void_p, POINTER(c_double), POINTER(_Me)]
    return lib


def _rhs(steps, fake):
    y, ydot = (c_double * 1)(0.5), (c_double * 1)()
    return steps.gacpp_me_rhs(0.25, ctypes.addressof(y), ctypes.addressof(ydot), byref(fake.me))


def test_rhs_calls_in_order_and_stops_at_the_first_failure(steps):
    fake = FakeFmu()
    assert _rhs(steps, fake) == 0 and fake.calls == ["set_time", "set_x", "get_dx"]
    fake = FakeFmu(set_time=[WARNING], set_x=[DISCARD])
    assert _rhs(steps, fake) == -1
    assert fake.calls == ["set_time", "set_x"]  # get_dx is not called on a refused state
    assert (fake.me.fault, fake.me.status, fake.me.fault_time) == (FAULT_STATUS, DISCARD, 0.25)
    fake = FakeFmu(set_time=[WARNING], get_dx=[WARNING])
    assert _rhs(steps, fake) == 0 and fake.me.fault == 0  # warnings only: the evaluation stands


def test_roots_keep_the_worst_status(steps):
    gout = (c_double * 2)()
    y = (c_double * 1)(0.5)
    fake = FakeFmu(nz=2, set_time=[WARNING], get_z=[DISCARD])
    assert steps.gacpp_me_roots(1.0, ctypes.addressof(y), gout, byref(fake.me)) == -1
    assert fake.calls == ["set_time", "set_x", "get_z"] and fake.me.status == DISCARD
    fake = FakeFmu(nz=2, discrete=True, set_time=[ERROR])
    assert steps.gacpp_me_roots(1.0, ctypes.addressof(y), gout, byref(fake.me)) == -1
    assert fake.calls == ["set_time"] and fake.me.status == ERROR


def _rk4(steps, fake, target=0.01, step=0.01):
    t, at = c_double(0.0), c_double(0.0)
    x, z, work = (c_double * 1)(1.0), (c_double * 1)(1.0), (c_double * 16)()
    return steps.gacpp_me_rk4(byref(fake.me), byref(t), byref(at), target, step, 1e-12, 0, 0, x, z, work)


RK4_CALLS = ["set_time", "set_x", "get_dx", "set_time", "set_x", "get_dx", "set_x", "get_dx", "set_time", "set_x",
             "get_dx", "set_x", "get_z"]


def test_rk4_makes_its_calls_in_order(steps):
    fake = FakeFmu(nz=1)
    assert _rk4(steps, fake) == RK4_REACHED and fake.calls == RK4_CALLS


@pytest.mark.parametrize("where", range(len(RK4_CALLS)))
def test_rk4_stops_at_the_first_failing_call_with_its_status(steps, where):
    """A fmi2Warning on every call before ``where``, fmi2Discard at it: the loop ends right there
    and reports fmi2Discard."""
    name = RK4_CALLS[where]
    answers: dict[str, list[int]] = {}
    for k, call in enumerate(RK4_CALLS[:where + 1]):
        answers.setdefault(call, []).append(WARNING if k < where else DISCARD)
    fake = FakeFmu(nz=1, **answers)
    assert _rk4(steps, fake) == RK4_FAILED
    assert fake.calls == RK4_CALLS[:where + 1], name
    assert (fake.me.fault, fake.me.status) == (FAULT_STATUS, DISCARD)
