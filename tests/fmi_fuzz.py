"""Random FMI 2.0 call sequences against one FMU, through the raw C API (ctypes, no fmpy wrapper).

Run by tests/test_fmi_fuzz.py as a child process, one per FMU:

    python tests/fmi_fuzz.py FMU SEED SEQUENCES CALLS

Each sequence instantiates the FMU and makes CALLS random calls: the mode calls, doStep (mostly
continuing the last communication point with the right step size, sometimes not), get and set of
every type on random value references (valid and invalid) with ordinary, extreme and non-finite
values, strings that are not UTF-8, get/set/serialize/deserialize of FMU states (intact and
corrupted), reset, terminate, cancelStep, the status inquiries and the model-exchange functions.
It stops with a message and a non-zero exit code at the first of:

* a call that returns fmi2Fatal (4) or a status outside 0..5;
* a getReal answered fmi2OK (or fmi2Warning) with a non-finite value;
* a call that does not return within 5 s (faulthandler prints where it hangs and exits 1).

A crash of the process shows as a signal in the parent. The last line is ``FUZZ OK`` and the
count of calls per status. The values set stay within the orders of magnitude of each
variable's start, min and max (``--wide`` sets any finite value).
"""

from __future__ import annotations

import ctypes
import faulthandler
import math
import random
import shutil
import sys
from collections import Counter
from pathlib import Path

from fmpy import extract, read_model_description

HANG_S = 5.0


def fuzz_main(argv: list[str], fuzzer, refuse=lambda md: None) -> int:
    """``FMU SEED SEQUENCES CALLS [--wide]``: the FMU extracted, ``fuzzer(md, unzip, rng, wide)``
    run, the extraction removed; ``refuse(md)``: a reason not to fuzz this FMU, or None."""
    wide = "--wide" in argv
    args = [a for a in argv if a != "--wide"]
    path, seed, n_seq, n_calls = Path(args[0]), int(args[1]), int(args[2]), int(args[3])
    md = read_model_description(str(path), validate=False)
    reason = refuse(md)
    if reason:
        print(f"FUZZ FAIL {path} {reason}", flush=True)
        return 2
    unzip = Path(extract(str(path)))
    try:
        return fuzzer(md, unzip, random.Random(seed), wide).run(n_seq, n_calls)
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


def main(argv: list[str]) -> int:
    return fuzz_main(argv, Fuzzer)


LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
ALLOC = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
STEP_FINISHED = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)


class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocateMemory", ALLOC), ("freeMemory", FREE),
                ("stepFinished", STEP_FINISHED), ("componentEnvironment", ctypes.c_void_p)]


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


class FuzzFailure(Exception):
    pass


class FuzzBase:
    """What the FMI 2.0 and 3.0 fuzzers share: a call with its time limit and status count, and
    the run of the sequences. A subclass provides ``sequence(seq, n_calls)``, ``status`` (a
    Counter) and ``messages``, and sets ``HIGHEST``, the highest status of its FMI version
    (fmi2Pending is 5; FMI 3.0 ends at fmi3Fatal); fmi2Fatal and fmi3Fatal are both 4."""

    FATAL = 4
    HIGHEST = 4

    def call(self, what: str, fn, *args) -> int:
        self.last = what
        faulthandler.dump_traceback_later(HANG_S, exit=True)
        try:
            st = fn(*args)
        finally:
            faulthandler.cancel_dump_traceback_later()
        if st is None:
            return 0
        self.status[st] += 1
        if st == self.FATAL or not 0 <= st <= self.HIGHEST:
            raise FuzzFailure(f"{what} returned {st}: {self.messages[-1:] or ''}")
        return st

    def run(self, n_seq: int, n_calls: int) -> int:
        seq = 0
        try:
            for seq in range(n_seq):
                self.sequence(seq, n_calls)
        except FuzzFailure as exc:
            print(f"FUZZ FAIL sequence {seq}: {exc}", flush=True)
            return 1
        print("FUZZ OK " + " ".join(f"{k}:{v}" for k, v in sorted(self.status.items())), flush=True)
        return 0


class Fuzzer(FuzzBase):
    HIGHEST = 5  # fmi2Pending

    def __init__(self, md, unzip: Path, rng: random.Random, wide: bool):
        self.md, self.rng, self.wide = md, rng, wide
        cs = md.coSimulation
        self.lib = ctypes.CDLL(str(unzip / "binaries" / "linux64" / f"{cs.modelIdentifier}.so"))
        self.uri = (unzip / "resources").as_uri().encode()
        self.guid = md.guid.encode()
        de = md.defaultExperiment
        self.h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        self.vars = list(md.modelVariables)
        self.by_type = {t: [v for v in self.vars if v.type == t] for t in ("Real", "Integer", "Boolean", "String")}
        self.max_vr = max(v.valueReference for v in self.vars)
        self.messages: list[str] = []
        self.callbacks = Callbacks(LOGGER(self._log), ALLOC(lambda n, s: _libc.calloc(n, s)),
                                   FREE(lambda p: _libc.free(p)), STEP_FINISHED(0), None)
        self.status = Counter()
        self.last = "(none)"
        self._types()

    def _log(self, env, name, status, category, message):
        self.messages.append(message.decode("utf-8", "replace") if message else "")
        del self.messages[:-5]

    def _types(self):
        lib, c_vp, c_d, c_i, c_sz = self.lib, ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_size_t
        lib.fmi2Instantiate.restype = c_vp
        lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, c_i, ctypes.c_char_p, ctypes.c_char_p,
                                        ctypes.POINTER(Callbacks), c_i, c_i]
        lib.fmi2FreeInstance.argtypes = [c_vp]
        lib.fmi2FreeInstance.restype = None
        lib.fmi2SetupExperiment.argtypes = [c_vp, c_i, c_d, c_d, c_i, c_d]
        lib.fmi2DoStep.argtypes = [c_vp, c_d, c_d, c_i]
        for name in ("EnterInitializationMode", "ExitInitializationMode", "Terminate", "Reset", "CancelStep"):
            getattr(lib, "fmi2" + name).argtypes = [c_vp]
        # model-exchange functions: a co-simulation-only FMU need not export them
        self.me = {name: getattr(lib, "fmi2" + name, None) for name in ("EnterEventMode", "SetTime")}
        if self.me["EnterEventMode"] is not None:
            self.me["EnterEventMode"].argtypes = [c_vp]
        if self.me["SetTime"] is not None:
            self.me["SetTime"].argtypes = [c_vp, c_d]
        for kind, ctype in (("Real", c_d), ("Integer", c_i), ("Boolean", c_i), ("String", ctypes.c_char_p)):
            getattr(lib, f"fmi2Get{kind}").argtypes = [c_vp, c_vp, c_sz, c_vp]
            getattr(lib, f"fmi2Set{kind}").argtypes = [c_vp, c_vp, c_sz, c_vp]
        lib.fmi2GetFMUstate.argtypes = [c_vp, ctypes.POINTER(c_vp)]
        lib.fmi2SetFMUstate.argtypes = [c_vp, c_vp]
        lib.fmi2FreeFMUstate.argtypes = [c_vp, ctypes.POINTER(c_vp)]
        lib.fmi2SerializedFMUstateSize.argtypes = [c_vp, c_vp, ctypes.POINTER(c_sz)]
        lib.fmi2SerializeFMUstate.argtypes = [c_vp, c_vp, c_vp, c_sz]
        lib.fmi2DeSerializeFMUstate.argtypes = [c_vp, c_vp, c_sz, ctypes.POINTER(c_vp)]
        for kind in ("", "Real", "Integer", "Boolean", "String"):
            getattr(lib, f"fmi2Get{kind}Status").argtypes = [c_vp, c_i, c_vp]

    def value(self, v):
        rng, t = self.rng, v.type
        if t == "Real":
            start = float(v.start) if v.start is not None else 1.0
            bounds = [float(x) for x in (v.min, v.max) if x is not None]
            pool = [start, start * 2, start / 2, -start, 0.0, 1.0, -1.0, math.nan, math.inf, -math.inf,
                    *bounds, *(b * (1 + 1e-9) + 1e-12 for b in bounds), rng.uniform(-10, 10) * (abs(start) or 1)]
            if self.wide:
                pool += [1e308, -1e308, 5e-324, 1e-310, rng.uniform(-1e300, 1e300)]
            return rng.choice(pool)
        if t == "Integer":
            start = int(v.start) if v.start is not None else 0
            lo = int(v.min) if v.min is not None else start - 3
            hi = int(v.max) if v.max is not None else start + 3
            pool = [start, lo, hi, lo - 1, hi + 1, rng.randint(lo, hi) if lo <= hi else start]
            if self.wide:
                pool += [2**31 - 1, -2**31, rng.randint(-2**31, 2**31 - 1)]
            return rng.choice(pool)
        if t == "Boolean":
            return rng.choice([0, 1, 1, 2, -1])
        pool = [b"", b"abc", (v.start or "").encode(), "\u00e9t\u00e9 \u2028".encode(), b"\xff\xfe", b"\xc0\xaf",
                b"\xed\xa0\x80", bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 20)))]
        return rng.choice(pool)

    def vrs(self, kind: str) -> list[int]:
        rng = self.rng
        own = self.by_type[kind]
        n = rng.choice([1, 1, 2, 3])
        out = []
        for _ in range(n):
            r = rng.random()
            if own and r < 0.8:
                out.append(rng.choice(own).valueReference)
            elif r < 0.9:
                out.append(rng.choice(self.vars).valueReference)  # another type
            else:
                out.append(rng.choice([self.max_vr + 1, 2**31, 2**32 - 1]))
        return out

    def sequence(self, seq: int, n_calls: int) -> None:
        lib, rng = self.lib, self.rng
        guid = self.guid if rng.random() > 0.05 else b"not-the-guid"
        self.last = "fmi2Instantiate"
        faulthandler.dump_traceback_later(HANG_S, exit=True)
        c = lib.fmi2Instantiate(f"fuzz{seq}".encode(), 1, guid, self.uri, ctypes.byref(self.callbacks), 0, 1)
        faulthandler.cancel_dump_traceback_later()
        if not c:
            if guid == self.guid:
                raise FuzzFailure(f"fmi2Instantiate returned NULL: {self.messages[-1:]}")
            return
        self.t = 0.0
        states: list[ctypes.c_void_p] = []
        try:
            for _ in range(n_calls):
                self.one(c, states)
        finally:
            for s in states:
                self.call("fmi2FreeFMUstate", lib.fmi2FreeFMUstate, c, ctypes.byref(s))
            self.call("fmi2FreeInstance", lib.fmi2FreeInstance, c)

    def one(self, c, states) -> None:
        """One random call (or a few, for a state's serialisation round trip) on instance ``c``."""
        lib, rng = self.lib, self.rng
        r = rng.random()
        if r < 0.12:
            self.call("fmi2SetupExperiment", lib.fmi2SetupExperiment, c, rng.random() < 0.5, 1e-6,
                      rng.choice([0.0, 0.0, -1.0, math.nan]), rng.random() < 0.3, rng.choice([10.0, 0.5, math.inf]))
            self.t = 0.0
        elif r < 0.22:
            self.call("fmi2EnterInitializationMode", lib.fmi2EnterInitializationMode, c)
        elif r < 0.32:
            self.call("fmi2ExitInitializationMode", lib.fmi2ExitInitializationMode, c)
        elif r < 0.50:
            self.do_step(c)
        elif r < 0.62:
            self.get_values(c)
        elif r < 0.80:
            self.set_values(c)
        elif r < 0.86:
            s = ctypes.c_void_p()
            if self.call("fmi2GetFMUstate", lib.fmi2GetFMUstate, c, ctypes.byref(s)) <= 1 and s:
                states.append(s)
        elif r < 0.90 and states:
            self.call("fmi2SetFMUstate", lib.fmi2SetFMUstate, c, rng.choice(states))
        elif r < 0.93 and states:
            self.serialize_roundtrip(c, rng.choice(states), states)
        elif r < 0.96:
            self.call("fmi2Reset", lib.fmi2Reset, c)
            self.t = 0.0
        elif r < 0.975:
            self.call("fmi2Terminate", lib.fmi2Terminate, c)
        else:
            self.rare_call(c)

    def do_step(self, c) -> None:
        """fmi2DoStep, mostly on the communication grid, sometimes at a wrong time or with a bad step."""
        lib, rng, h = self.lib, self.rng, self.h
        t, hh = self.t, h
        q = rng.random()
        if q < 0.1:
            t = rng.choice([t + 5 * h, -h, math.nan, 1e300])
        elif q < 0.2:
            hh = rng.choice([0.0, -h, h * 2, h / 3, math.nan, math.inf, 1e-300])
        st = self.call(f"fmi2DoStep(t={t!r}, h={hh!r})", lib.fmi2DoStep, c, t, hh, 1)
        if st == 0:
            self.t = t + hh

    def get_values(self, c) -> None:
        """fmi2GetXXX of random value references; a Real answered OK must be finite."""
        lib, rng = self.lib, self.rng
        kind = rng.choice(("Real", "Integer", "Boolean", "String"))
        vr = self.vrs(kind)
        n = len(vr)
        vra = (ctypes.c_uint * n)(*vr)
        if kind == "Real":
            out = (ctypes.c_double * n)()
            st = self.call(f"fmi2GetReal({vr})", lib.fmi2GetReal, c, vra, n, out)
            if st <= 1 and not all(math.isfinite(x) for x in out):
                raise FuzzFailure(f"fmi2GetReal({vr}) returned {st} with values {list(out)}")
        elif kind == "String":
            out = (ctypes.c_char_p * n)()
            self.call(f"fmi2GetString({vr})", lib.fmi2GetString, c, vra, n, out)
        else:
            out = (ctypes.c_int * n)()
            self.call(f"fmi2Get{kind}({vr})", getattr(lib, f"fmi2Get{kind}"), c, vra, n, out)

    def set_values(self, c) -> None:
        """fmi2SetXXX of random value references to random (often hostile) values."""
        lib, rng = self.lib, self.rng
        kind = rng.choice(("Real", "Integer", "Boolean", "String"))
        vr = self.vrs(kind)
        n = len(vr)
        vra = (ctypes.c_uint * n)(*vr)
        by_vr = {v.valueReference: v for v in self.by_type[kind]}
        fallback = self.by_type[kind][0] if self.by_type[kind] else None
        values = [self.value(by_vr.get(x) or fallback) if (by_vr.get(x) or fallback) else 0 for x in vr]
        if kind == "Real":
            arr = (ctypes.c_double * n)(*[float(x) for x in values])
        elif kind == "String":
            arr = (ctypes.c_char_p * n)(*[x if isinstance(x, bytes) else b"" for x in values])
        else:
            arr = (ctypes.c_int * n)(*[int(x) for x in values])
        self.call(f"fmi2Set{kind}({vr}, {values})", getattr(lib, f"fmi2Set{kind}"), c, vra, n, arr)

    def rare_call(self, c) -> None:
        """A call that a co-simulation FMU must refuse or answer trivially (status queries, cancel,
        Model Exchange functions)."""
        lib, rng = self.lib, self.rng
        what = rng.choice(("CancelStep", "GetStatus", "GetRealStatus", "GetBooleanStatus", "GetIntegerStatus",
                           "GetStringStatus", "EnterEventMode", "SetTime"))
        if what == "CancelStep":
            self.call("fmi2CancelStep", lib.fmi2CancelStep, c)
        elif what == "EnterEventMode":
            if self.me[what] is not None:
                self.call("fmi2EnterEventMode", self.me[what], c)
        elif what == "SetTime":
            if self.me[what] is not None:
                self.call("fmi2SetTime", self.me[what], c, 0.5)
        else:
            buf = ctypes.create_string_buffer(16)
            self.call(f"fmi2{what}", getattr(lib, f"fmi2{what}"), c, rng.randrange(0, 4), buf)

    def serialize_roundtrip(self, c, state, states) -> None:
        lib, rng = self.lib, self.rng
        size = ctypes.c_size_t()
        if self.call("fmi2SerializedFMUstateSize", lib.fmi2SerializedFMUstateSize, c, state, ctypes.byref(size)) > 1:
            return
        n = size.value
        if n > 1 << 26:
            raise FuzzFailure(f"fmi2SerializedFMUstateSize says {n} bytes")
        buf = (ctypes.c_char * max(n, 1))()
        if self.call("fmi2SerializeFMUstate", lib.fmi2SerializeFMUstate, c, state, buf, n) > 1:
            return
        data = bytearray(buf.raw[:n])
        q = rng.random()
        if q < 0.3 and data:  # one flipped bit
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        elif q < 0.45:
            data = data[: rng.randrange(len(data) + 1)]
        elif q < 0.55:
            data = bytearray(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        raw = (ctypes.c_char * max(len(data), 1)).from_buffer_copy(bytes(data) or b"\0")
        new = ctypes.c_void_p()
        if self.call("fmi2DeSerializeFMUstate", lib.fmi2DeSerializeFMUstate, c, raw, len(data),
                     ctypes.byref(new)) <= 1 and new:
            states.append(new)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
