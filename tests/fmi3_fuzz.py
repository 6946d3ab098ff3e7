"""Random FMI 3.0 call sequences against one co-simulation FMU, through the raw C API (ctypes).

The FMI 3.0 twin of tests/fmi_fuzz.py, run by tests/test_fmi3_native.py as a child process:

    python tests/fmi3_fuzz.py FMU SEED SEQUENCES CALLS [--wide]

Each sequence instantiates the FMU (sometimes with a wrong instantiation token, event mode or
required intermediate variables) and makes CALLS random calls: the mode calls (enter
initialization with odd experiments, exit, terminate, reset), doStep (mostly continuing the last
communication point with the right step size, sometimes not, with NULL output pointers now and
then), get and set of every FMI 3.0 type on random value references (valid, of another type,
unknown, the independent variable) with nValues right or wrong, ordinary, extreme and
non-finite values and Booleans that are neither 0 nor 1, get/set/serialize/deserialize of FMU
states (intact and corrupted), the event-mode, clock, configuration, derivative, dependency and
model-exchange functions. It stops with a message and a non-zero exit code at the first of:

* a call that returns fmi3Fatal (4) or a status outside 0..4;
* a fmi3GetFloat64 answered fmi3OK (or fmi3Warning) with a non-finite value;
* a call that does not return within 5 s (faulthandler prints where it hangs and exits 1).

A crash of the process shows as a signal in the parent. The last line is ``FUZZ OK`` and the
count of calls per status.
"""

from __future__ import annotations

import ctypes
import faulthandler
import math
import random
import sys
from collections import Counter
from pathlib import Path

from fmi_fuzz import HANG_S, FuzzBase, FuzzFailure, fuzz_main

c_vp, c_d, c_sz, c_u, c_b = ctypes.c_void_p, ctypes.c_double, ctypes.c_size_t, ctypes.c_uint, ctypes.c_uint8
LOGGER = ctypes.CFUNCTYPE(None, c_vp, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
#: FMI 3.0 type: (ctypes element, kind of values)
TYPES = {"Float64": (c_d, "real"), "Float32": (ctypes.c_float, "real"), "Int32": (ctypes.c_int32, "int"),
         "Int64": (ctypes.c_int64, "int"), "Int8": (ctypes.c_int8, "int"), "UInt8": (ctypes.c_uint8, "int"),
         "Int16": (ctypes.c_int16, "int"), "UInt16": (ctypes.c_uint16, "int"), "UInt32": (ctypes.c_uint32, "int"),
         "UInt64": (ctypes.c_uint64, "int"), "Boolean": (c_b, "bool"), "String": (ctypes.c_char_p, "str")}
#: functions of features the FMUs do not have, with their argument count after the instance
ABSENT = {"EnterEventMode": 0, "EnterStepMode": 0, "EnterConfigurationMode": 0, "ExitConfigurationMode": 0,
          "EvaluateDiscreteStates": 0, "EnterContinuousTimeMode": 0}


def main(argv: list[str]) -> int:
    def refuse(md):
        if md.fmiVersion != "3.0" or md.coSimulation is None:
            return "is not an FMI 3.0 co-simulation FMU"
        return None
    return fuzz_main(argv, Fuzzer, refuse)


class Fuzzer(FuzzBase):
    def __init__(self, md, unzip: Path, rng: random.Random, wide: bool):
        self.md, self.rng, self.wide = md, rng, wide
        self.lib = ctypes.CDLL(str(unzip / "binaries" / "x86_64-linux" / f"{md.coSimulation.modelIdentifier}.so"))
        self.token = md.guid.encode()
        de = md.defaultExperiment
        self.h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        self.vars = list(md.modelVariables)
        self.by_type = {t: [v for v in self.vars if self._type(v) == t] for t in TYPES}
        self.max_vr = max(v.valueReference for v in self.vars)
        self.messages: list[str] = []
        self.logger = LOGGER(self._log)
        self.status = Counter()
        self._types()

    @staticmethod
    def _type(v) -> str:
        return "Int64" if v.type == "Enumeration" else v.type

    def _log(self, env, status, category, message):
        self.messages.append(message.decode("utf-8", "replace") if message else "")
        del self.messages[:-5]

    def _types(self):
        lib = self.lib
        lib.fmi3InstantiateCoSimulation.restype = c_vp
        lib.fmi3InstantiateCoSimulation.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, c_b, c_b, c_b,
                                                    c_b, c_vp, c_sz, c_vp, LOGGER, c_vp]
        lib.fmi3FreeInstance.argtypes = [c_vp]
        lib.fmi3FreeInstance.restype = None
        lib.fmi3EnterInitializationMode.argtypes = [c_vp, c_b, c_d, c_d, c_b, c_d]
        lib.fmi3DoStep.argtypes = [c_vp, c_d, c_d, c_b, c_vp, c_vp, c_vp, c_vp]
        for name in ("ExitInitializationMode", "Terminate", "Reset", *ABSENT):
            getattr(lib, "fmi3" + name).argtypes = [c_vp]
        for kind in TYPES:
            getattr(lib, f"fmi3Get{kind}").argtypes = [c_vp, c_vp, c_sz, c_vp, c_sz]
            getattr(lib, f"fmi3Set{kind}").argtypes = [c_vp, c_vp, c_sz, c_vp, c_sz]
        lib.fmi3GetClock.argtypes = [c_vp, c_vp, c_sz, c_vp]
        lib.fmi3GetIntervalDecimal.argtypes = [c_vp, c_vp, c_sz, c_vp, c_vp]
        lib.fmi3GetOutputDerivatives.argtypes = [c_vp, c_vp, c_sz, c_vp, c_vp, c_sz]
        lib.fmi3SetTime.argtypes = [c_vp, c_d]
        lib.fmi3UpdateDiscreteStates.argtypes = [c_vp] + [c_vp] * 6
        lib.fmi3GetFMUState.argtypes = [c_vp, ctypes.POINTER(c_vp)]
        lib.fmi3SetFMUState.argtypes = [c_vp, c_vp]
        lib.fmi3FreeFMUState.argtypes = [c_vp, ctypes.POINTER(c_vp)]
        lib.fmi3SerializedFMUStateSize.argtypes = [c_vp, c_vp, ctypes.POINTER(c_sz)]
        lib.fmi3SerializeFMUState.argtypes = [c_vp, c_vp, c_vp, c_sz]
        lib.fmi3DeserializeFMUState.argtypes = [c_vp, c_vp, c_sz, ctypes.POINTER(c_vp)]
        lib.fmi3SetDebugLogging.argtypes = [c_vp, c_b, c_sz, c_vp]

    def value(self, kind: str, v):
        rng = self.rng
        if kind == "real":
            start = float(v.start) if v is not None and v.start is not None else 1.0
            bounds = [float(x) for x in ((v.min, v.max) if v is not None else ()) if x is not None]
            pool = [start, start * 2, -start, 0.0, 1.0, math.nan, math.inf, -math.inf, *bounds,
                    *(b * (1 + 1e-9) + 1e-12 for b in bounds), rng.uniform(-10, 10) * (abs(start) or 1)]
            if self.wide:
                pool += [1e308, -1e308, 5e-324, rng.uniform(-1e300, 1e300)]
            return rng.choice(pool)
        if kind == "int":
            start = int(v.start) if v is not None and v.start is not None else 0
            lo = int(v.min) if v is not None and v.min is not None else start - 3
            hi = int(v.max) if v is not None and v.max is not None else start + 3
            pool = [start, lo, hi, lo - 1, hi + 1, rng.randint(min(lo, hi), max(lo, hi))]
            if self.wide:
                pool += [2**31 - 1, -2**31, 2**31, -2**63, 2**63 - 1]
            return rng.choice(pool)
        if kind == "bool":
            return rng.choice([0, 1, 1, 2, 255])
        return rng.choice([b"", b"abc", b"\xff\xfe", bytes(rng.randrange(1, 256) for _ in range(5))])

    def vrs(self, kind: str) -> list[int]:
        rng, own = self.rng, self.by_type[kind]
        out = []
        for _ in range(rng.choice([1, 1, 2, 3])):
            r = rng.random()
            if own and r < 0.75:
                out.append(rng.choice(own).valueReference)
            elif r < 0.9:
                out.append(rng.choice(self.vars).valueReference)
            else:
                out.append(rng.choice([self.max_vr + 1, 2**31, 2**32 - 1]))
        return out

    def array(self, ctype, kind: str, values):
        if kind == "int":
            bits = ctypes.sizeof(ctype) * 8
            signed = ctype(-1).value < 0
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
            values = [min(max(int(x), lo), hi) for x in values]
        return (ctype * len(values))(*values)

    def sequence(self, seq: int, n_calls: int) -> None:
        lib, rng = self.lib, self.rng
        token = self.token if rng.random() > 0.05 else b"not-the-token"
        event_mode = rng.random() < 0.03
        required = (c_u * 1)(0) if rng.random() < 0.03 else None
        self.last = "fmi3InstantiateCoSimulation"
        faulthandler.dump_traceback_later(HANG_S, exit=True)
        c = lib.fmi3InstantiateCoSimulation(f"fuzz{seq}".encode(), token, None, 0, 1, event_mode, rng.random() < 0.5,
                                            required, 1 if required is not None else 0, None, self.logger, None)
        faulthandler.cancel_dump_traceback_later()
        if not c:
            if token == self.token and not event_mode and required is None:
                raise FuzzFailure(f"fmi3InstantiateCoSimulation returned NULL: {self.messages[-1:]}")
            return
        self.t = 0.0
        states: list[c_vp] = []
        try:
            for _ in range(n_calls):
                self.one(c, states)
        finally:
            for s in states:
                self.call("fmi3FreeFMUState", lib.fmi3FreeFMUState, c, ctypes.byref(s))
            self.call("fmi3FreeInstance", lib.fmi3FreeInstance, c)

    def step(self, c) -> None:
        rng, h = self.rng, self.h
        t, hh = self.t, h
        q = rng.random()
        if q < 0.1:
            t = rng.choice([t + 5 * h, -h, math.nan, 1e300])
        elif q < 0.2:
            hh = rng.choice([0.0, -h, h * 2, h / 3, math.nan, math.inf, 1e-300])
        flags = [c_b() for _ in range(3)]
        last = c_d()
        ptrs = [ctypes.byref(x) for x in (*flags, last)]
        if rng.random() < 0.03:
            ptrs[rng.randrange(4)] = None
        st = self.call(f"fmi3DoStep(t={t!r}, h={hh!r})", self.lib.fmi3DoStep, c, t, hh, 1, *ptrs)
        if st == 0:
            self.t = t + hh
            if flags[0].value or flags[2].value or last.value != self.t:
                raise FuzzFailure(f"fmi3DoStep OK with eventHandlingNeeded={flags[0].value}, earlyReturn="
                                  f"{flags[2].value}, lastSuccessfulTime={last.value} (t + h = {self.t})")

    def get_or_set(self, c, is_set: bool) -> None:
        rng = self.rng
        kind = rng.choice(list(TYPES) + ["Float64", "Float64", "Boolean", "Int64", "Int32"])
        ctype, vkind = TYPES[kind]
        vr = self.vrs(kind)
        n = len(vr)
        n_values = n if rng.random() > 0.05 else n + rng.choice([-1, 1])
        vra = (c_u * n)(*vr)
        if not is_set:
            out = (ctype * max(n, n_values, 1))()
            st = self.call(f"fmi3Get{kind}({vr})", getattr(self.lib, f"fmi3Get{kind}"), c, vra, n, out, n_values)
            if kind == "Float64" and st <= 1 and not all(math.isfinite(out[i]) for i in range(n)):
                raise FuzzFailure(f"fmi3GetFloat64({vr}) returned {st} with values {list(out)[:n]}")
            return
        by_vr = {v.valueReference: v for v in self.by_type[kind]}
        values = [self.value(vkind, by_vr.get(x)) for x in vr]
        arr = self.array(ctype, vkind, values) if vkind != "str" else (ctype * n)(*values)
        self.call(f"fmi3Set{kind}({vr}, {values})", getattr(self.lib, f"fmi3Set{kind}"), c, vra, n, arr, n_values)

    def absent(self, c) -> None:
        lib, rng = self.lib, self.rng
        what = rng.choice([*ABSENT, "GetClock", "GetIntervalDecimal", "GetOutputDerivatives", "SetTime",
                           "UpdateDiscreteStates", "SetDebugLogging"])
        vr = (c_u * 1)(rng.choice(self.vars).valueReference)
        buf = (c_d * 4)()
        if what in ABSENT:
            self.call(f"fmi3{what}", getattr(lib, f"fmi3{what}"), c)
        elif what == "GetClock":
            self.call("fmi3GetClock", lib.fmi3GetClock, c, vr, 1, buf)
        elif what == "GetIntervalDecimal":
            self.call("fmi3GetIntervalDecimal", lib.fmi3GetIntervalDecimal, c, vr, 1, buf, buf)
        elif what == "GetOutputDerivatives":
            orders = (ctypes.c_int32 * 1)(1)
            self.call("fmi3GetOutputDerivatives", lib.fmi3GetOutputDerivatives, c, vr, rng.choice([0, 1]), orders,
                      buf, 1)
        elif what == "SetTime":
            self.call("fmi3SetTime", lib.fmi3SetTime, c, 0.5)
        elif what == "UpdateDiscreteStates":
            flags = [ctypes.byref(c_b()) for _ in range(5)]
            self.call("fmi3UpdateDiscreteStates", lib.fmi3UpdateDiscreteStates, c, *flags, ctypes.byref(c_d()))
        else:
            names = (ctypes.c_char_p * 2)(b"logAll", rng.choice([b"logStatusError", b"noSuchCategory"]))
            self.call("fmi3SetDebugLogging", lib.fmi3SetDebugLogging, c, rng.random() < 0.8, rng.choice([0, 1, 2]),
                      names)

    def one(self, c, states) -> None:
        lib, rng = self.lib, self.rng
        r = rng.random()
        if r < 0.14:
            start, stop = rng.choice([0.0, 0.0, 0.0, -1.0, math.nan]), rng.choice([10.0, 0.5, math.inf])
            self.call("fmi3EnterInitializationMode", lib.fmi3EnterInitializationMode, c, rng.random() < 0.5, 1e-6,
                      start, rng.random() < 0.3, stop)
            self.t = 0.0
        elif r < 0.26:
            self.call("fmi3ExitInitializationMode", lib.fmi3ExitInitializationMode, c)
        elif r < 0.46:
            self.step(c)
        elif r < 0.60:
            self.get_or_set(c, False)
        elif r < 0.78:
            self.get_or_set(c, True)
        elif r < 0.84:
            s = c_vp()
            if self.call("fmi3GetFMUState", lib.fmi3GetFMUState, c, ctypes.byref(s)) <= 1 and s:
                states.append(s)
        elif r < 0.88 and states:
            self.call("fmi3SetFMUState", lib.fmi3SetFMUState, c, rng.choice(states))
        elif r < 0.91 and states:
            self.serialize_roundtrip(c, rng.choice(states), states)
        elif r < 0.94:
            self.call("fmi3Reset", lib.fmi3Reset, c)
            self.t = 0.0
        elif r < 0.96:
            self.call("fmi3Terminate", lib.fmi3Terminate, c)
        else:
            self.absent(c)

    def serialize_roundtrip(self, c, state, states) -> None:
        lib, rng = self.lib, self.rng
        size = c_sz()
        if self.call("fmi3SerializedFMUStateSize", lib.fmi3SerializedFMUStateSize, c, state, ctypes.byref(size)) > 1:
            return
        n = size.value
        if n > 1 << 26:
            raise FuzzFailure(f"fmi3SerializedFMUStateSize says {n} bytes")
        buf = (ctypes.c_char * max(n, 1))()
        if self.call("fmi3SerializeFMUState", lib.fmi3SerializeFMUState, c, state, buf, n) > 1:
            return
        data = bytearray(buf.raw[:n])
        q = rng.random()
        if q < 0.3 and data:
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        elif q < 0.45:
            data = data[: rng.randrange(len(data) + 1)]
        elif q < 0.55:
            data = bytearray(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        raw = (ctypes.c_char * max(len(data), 1)).from_buffer_copy(bytes(data) or b"\0")
        new = c_vp()
        if self.call("fmi3DeserializeFMUState", lib.fmi3DeserializeFMUState, c, raw, len(data),
                     ctypes.byref(new)) <= 1 and new:
            states.append(new)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
