"""The random streams of ExoKneePlantC against numpy's (fmu_src/native/ExoKneePlantC/exoknee_plant.c).

The C plant draws its variation and disturbance from numpy's ``SeedSequence(seed).spawn(2)``,
``PCG64`` and ``Generator.uniform`` / ``integers`` / ``random``, written in C. The FMU's binary
exports ``exoknee_pcg64`` for these tests: it seeds a generator as ``PCG64(SeedSequence(seed)
.spawn(child + 1)[child])`` and makes a list of draws. Every draw and the bit generator's state
after them (128-bit state and increment, the buffered 32-bit half) must equal numpy's, bit for
bit, over many seeds, both children and interleaved kinds (the 32-bit buffer of ``integers``
carries over from one call to the next, so the order of kinds matters).
"""

from __future__ import annotations

import ctypes
import random
import zipfile

import numpy as np
import pytest

from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

RANDOM, UNIFORM, INTEGERS = 0, 1, 2


@pytest.fixture(scope="module")
def draw(project_fmus, tmp_path_factory):
    assert "ExoKneePlantC" in project_fmus, "build_all did not build ExoKneePlantC"
    d = tmp_path_factory.mktemp("pcg64")
    with zipfile.ZipFile(project_fmus["ExoKneePlantC"]) as zf:
        zf.extractall(d)
    lib = ctypes.CDLL(str(d / "binaries" / "linux64" / "ExoKneePlantC.so"))
    fn = lib.exoknee_pcg64
    fn.argtypes = [ctypes.c_uint, ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_int),
                   ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                   ctypes.POINTER(ctypes.c_ulonglong)]
    fn.restype = ctypes.c_int

    def run(seed: int, child: int, ops: list[tuple[int, float, float]]):
        n = len(ops)
        kinds = (ctypes.c_int * max(n, 1))(*[k for k, _, _ in ops])
        a = (ctypes.c_double * max(n, 1))(*[x for _, x, _ in ops])
        b = (ctypes.c_double * max(n, 1))(*[y for _, _, y in ops])
        out = (ctypes.c_double * max(n, 1))()
        state = (ctypes.c_ulonglong * 6)()
        assert fn(seed, child, n, kinds, a, b, out, state) == 0
        return list(out)[:n], list(state)

    return run


def _numpy(seed: int, child: int, ops: list[tuple[int, float, float]]):
    gen = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed).spawn(child + 1)[child]))
    out = []
    for kind, a, b in ops:
        if kind == RANDOM:
            out.append(float(gen.random()))
        elif kind == UNIFORM:
            out.append(float(gen.uniform(a, b)))
        else:
            out.append(float(gen.integers(int(a), int(b))))
    st = gen.bit_generator.state
    mask = (1 << 64) - 1
    return out, [st["state"]["state"] >> 64, st["state"]["state"] & mask, st["state"]["inc"] >> 64,
                 st["state"]["inc"] & mask, st["has_uint32"], st["uinteger"]]


def _seeds(rng: random.Random, n: int) -> list[int]:
    return [0, 1, 2, 3, 2 ** 31 - 1, 2 ** 31 - 2, 12345] + [rng.randrange(2 ** 31) for _ in range(n)]


def test_seeding_equals_numpy_over_many_seeds(draw):
    """The state right after seeding (SeedSequence's hashing and PCG64's set_seed) for both
    streams of 1000 seeds, and the first 64-bit draws."""
    rng = random.Random(1)
    for seed in _seeds(rng, 1000):
        for child in (0, 1):
            ops = [(RANDOM, 0.0, 0.0)] * 3
            assert draw(seed, child, []) == _numpy(seed, child, []), (seed, child)
            assert draw(seed, child, ops) == _numpy(seed, child, ops), (seed, child)


def test_the_plants_draws_equal_numpy(draw):
    """The sequences the plant draws: a segment's J and B (uniform), a stance's slant, its crutch
    count and per impact onset, duration, peak and sign (plants/disturbance.py), many segments."""
    rng = random.Random(2)
    for seed in _seeds(rng, 150):
        var = [(UNIFORM, 0.0036194, 0.0069679), (UNIFORM, 3.1, 6.9), (UNIFORM, 0.035649, 0.037462),
               (UNIFORM, 65.541, 84.397)] * 20
        dist = []
        for _ in range(20):
            dist += [(UNIFORM, -10.0, 10.0), (UNIFORM, 0.2, 0.5), (INTEGERS, 1, 3)]
            dist += [(UNIFORM, 0.05, 0.85), (UNIFORM, 0.03, 0.08), (UNIFORM, 5.0, 15.0), (RANDOM, 0.0, 0.0)] * 2
        assert draw(seed, 0, var) == _numpy(seed, 0, var), seed
        assert draw(seed, 1, dist) == _numpy(seed, 1, dist), seed


def _random_ops(rng: random.Random, n: int) -> list[tuple[int, float, float]]:
    ops = []
    for _ in range(n):
        kind = rng.choice((RANDOM, UNIFORM, INTEGERS, INTEGERS))
        if kind == UNIFORM:
            lo = rng.uniform(-1e3, 1e3)
            ops.append((UNIFORM, lo, lo + rng.choice((0.0, 1e-9, 1.0, 1e3, rng.uniform(0, 1e6)))))
        elif kind == INTEGERS:
            lo = rng.randrange(-2 ** 40, 2 ** 40)
            # ranges of 1 (no draw), small (often rejected: 3 of 2^32 ... ), 2^32 - 1, 2^32, above 2^32
            width = rng.choice((1, 2, 3, 11, 2 ** 31 + 1, 3 * 2 ** 30, 2 ** 32 - 1, 2 ** 32, 2 ** 32 + 1, 2 ** 40 + 7,
                                rng.randrange(1, 2 ** 32)))
            ops.append((INTEGERS, float(lo), float(lo + width)))
        else:
            ops.append((RANDOM, 0.0, 0.0))
    return ops


def test_interleaved_draws_equal_numpy(draw):
    """Random mixes of the three kinds, ranges from 1 (no draw) through the 32-bit buffered path
    (rejections, the full 2^32 range) to 64-bit Lemire, 500 draws per seed."""
    rng = random.Random(3)
    for seed in _seeds(rng, 60):
        for child in (0, 1):
            ops = _random_ops(rng, 500)
            got, want = draw(seed, child, ops), _numpy(seed, child, ops)
            assert got[1] == want[1], (seed, child)
            assert got[0] == want[0], (seed, child)


def test_a_range_of_one_draws_nothing(draw):
    """integers(k, k + 1) returns k and leaves the state as it was (numpy does not draw)."""
    ops = [(INTEGERS, 7.0, 8.0)] * 5
    assert draw(5, 0, ops) == ([7.0] * 5, draw(5, 0, [])[1]) == _numpy(5, 0, ops)


def test_the_streams_differ():
    """The two children and neighbouring seeds are different streams (a check of the test's own
    reference: equal streams would hide a seeding error)."""
    a, b = _numpy(1, 0, [(RANDOM, 0, 0)] * 4), _numpy(1, 1, [(RANDOM, 0, 0)] * 4)
    c = _numpy(2, 0, [(RANDOM, 0, 0)] * 4)
    assert a[0] != b[0] and a[0] != c[0]
