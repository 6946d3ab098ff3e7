"""Per-sample discrete filter runtime in plain Python floats, with serial and parallel switching.

Coefficients are in ascending powers of ``z^-1`` and normalised so that ``a[0] == 1`` (the
convention of ``scipy.signal.lfilter``).  The realisation is direct form I: the filter keeps its
past inputs and past outputs, which is what *serial switching* (paper, Sec. 3.2, Fig. 4a) needs:

* **serial**: one history; at every sample the coefficients of the current phase are used on it,
  so the previous outputs are treated as if the current model had produced them;
* **parallel**: one history per phase; every phase filter runs at every sample on the same input
  and only the output of the current phase is passed on (Fig. 4b).

The runtime holds only tuples and lists of floats, so its state pickles, serialises to JSON and
restores bit for bit.  Numpy is deliberately not used per sample: on histories of a few elements
scalar arithmetic is several times faster.
"""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["normalize", "Filter", "SwitchedFilter", "SWITCHING"]

SWITCHING = ("serial", "parallel")


def normalize(num: Sequence[float], den: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Return ``(b, a)`` as float tuples divided by ``den[0]``; trailing zeros of ``den`` are kept.

    Raises ValueError when ``den[0]`` is zero or a coefficient is not finite.
    """
    num = [float(v) for v in num]
    den = [float(v) for v in den]
    if not num or not den:
        raise ValueError(f"filter needs a numerator and a denominator, got num={num!r}, den={den!r}")
    if not all(math.isfinite(v) for v in num + den):
        raise ValueError(f"filter coefficients must be finite, got num={num!r}, den={den!r}")
    a0 = den[0]
    if a0 == 0.0:
        raise ValueError(f"den[0] must be non-zero (causal filter), got den={den!r}")
    return tuple(v / a0 for v in num), tuple(v / a0 for v in den)


def _pad(values: Sequence[float], n: int) -> tuple[float, ...]:
    return tuple(values) + (0.0,) * (n - len(values))


class Filter:
    """A single linear time-invariant filter ``y = (b / a) x`` (direct form I).

    Parameters
    ----------
    num, den : sequence of float
        Numerator and denominator in ascending powers of ``z^-1``.
    """

    __slots__ = ("b0", "bt", "at", "xh", "yh")

    def __init__(self, num: Sequence[float], den: Sequence[float]) -> None:
        b, a = normalize(num, den)
        self.b0 = b[0]
        self.bt = b[1:]
        self.at = a[1:]
        self.xh = [0.0] * len(self.bt)
        self.yh = [0.0] * len(self.at)

    def step(self, x: float) -> float:
        """Advance one sample with input ``x`` and return the output."""
        xh = self.xh
        yh = self.yh
        y = self.b0 * x
        bt = self.bt
        for i in range(len(bt)):
            y += bt[i] * xh[i]
        at = self.at
        for i in range(len(at)):
            y -= at[i] * yh[i]
        if xh:
            xh.pop()
            xh.insert(0, x)
        if yh:
            yh.pop()
            yh.insert(0, y)
        return y

    def fill(self, x: float, y: float) -> None:
        """Set every past input to ``x`` and every past output to ``y`` (a steady state)."""
        self.xh[:] = [float(x)] * len(self.xh)
        self.yh[:] = [float(y)] * len(self.yh)

    def get_state(self) -> dict:
        return {"xh": list(self.xh), "yh": list(self.yh)}

    def set_state(self, state: dict) -> None:
        xh, yh = [float(v) for v in state["xh"]], [float(v) for v in state["yh"]]
        if len(xh) != len(self.xh) or len(yh) != len(self.yh):
            raise ValueError(
                f"filter state has {len(xh)} inputs and {len(yh)} outputs, expected "
                f"{len(self.xh)} and {len(self.yh)}"
            )
        self.xh[:] = xh
        self.yh[:] = yh


class SwitchedFilter:
    """A filter whose model is selected per sample by a phase index, serially or in parallel.

    Parameters
    ----------
    nums, dens : sequence of sequences of float
        One numerator and one denominator per phase (ascending powers of ``z^-1``); phases may have
        different orders (shorter ones are padded with zeros).
    switching : {"serial", "parallel"}
        Serial keeps one input/output memory for all phases; parallel runs every phase filter.
    """

    __slots__ = ("switching", "b0", "bt", "at", "xh", "yh", "_n")

    def __init__(
        self,
        nums: Sequence[Sequence[float]],
        dens: Sequence[Sequence[float]],
        switching: str = "serial",
    ) -> None:
        if switching not in SWITCHING:
            raise ValueError(f"switching must be one of {SWITCHING}, got {switching!r}")
        if len(nums) != len(dens) or not nums:
            raise ValueError(f"need one numerator and one denominator per phase, got {len(nums)} and {len(dens)}")
        pairs = [normalize(n, d) for n, d in zip(nums, dens)]
        nb = max(len(b) for b, _ in pairs)
        na = max(len(a) for _, a in pairs)
        self.switching = switching
        self.b0 = tuple(b[0] for b, _ in pairs)
        self.bt = tuple(_pad(b, nb)[1:] for b, _ in pairs)
        self.at = tuple(_pad(a, na)[1:] for _, a in pairs)
        self._n = len(pairs)
        copies = 1 if switching == "serial" else self._n
        self.xh = [0.0] * (nb - 1)  # inputs are common to all phases
        self.yh = [[0.0] * (na - 1) for _ in range(copies)]

    def step(self, x: float, phase: int) -> float:
        """Advance one sample with input ``x`` in phase ``phase`` (0-based) and return the output."""
        xh = self.xh
        if self.switching == "serial":
            # inlined: this is the controller's hot path
            yh = self.yh[0]
            bt = self.bt[phase]
            at = self.at[phase]
            y = self.b0[phase] * x
            for i in range(len(bt)):
                y += bt[i] * xh[i]
            for i in range(len(at)):
                y -= at[i] * yh[i]
            if yh:
                yh.pop()
                yh.insert(0, y)
        else:
            y = 0.0
            for k in range(self._n):
                yh = self.yh[k]
                yk = self._output(k, x, xh, yh)
                if yh:
                    yh.pop()
                    yh.insert(0, yk)
                if k == phase:
                    y = yk
        if xh:
            xh.pop()
            xh.insert(0, x)
        return y

    def _output(self, k: int, x: float, xh: list, yh: list) -> float:
        bt = self.bt[k]
        at = self.at[k]
        y = self.b0[k] * x
        for i in range(len(bt)):
            y += bt[i] * xh[i]
        for i in range(len(at)):
            y -= at[i] * yh[i]
        return y

    @property
    def lengths(self) -> tuple[int, int]:
        """``(numerator, denominator)`` coefficients the filter holds per phase (its orders + 1)."""
        return len(self.bt[0]) + 1, len(self.at[0]) + 1

    def set_phase(self, phase: int, num: Sequence[float], den: Sequence[float]) -> None:
        """New coefficients of phase ``phase`` (0-based), the memory kept: serial switching's rule
        (past outputs are taken as the new model's). ValueError when they are longer than the
        filter's orders (:attr:`lengths`) or not finite; the filter is then unchanged."""
        b, a = normalize(num, den)
        nb, na = self.lengths
        if len(b) > nb or len(a) > na:
            raise ValueError(f"phase {phase}: {len(b)} and {len(a)} coefficients do not fit a filter of "
                             f"{nb} and {na}")
        self.b0 = self.b0[:phase] + (b[0],) + self.b0[phase + 1:]
        self.bt = self.bt[:phase] + (_pad(b, nb)[1:],) + self.bt[phase + 1:]
        self.at = self.at[:phase] + (_pad(a, na)[1:],) + self.at[phase + 1:]

    def fill(self, x: float, y: float) -> None:
        """Set every past input to ``x`` and every past output (of every copy) to ``y``."""
        self.xh[:] = [float(x)] * len(self.xh)
        for yh in self.yh:
            yh[:] = [float(y)] * len(yh)

    def get_state(self) -> dict:
        return {"xh": list(self.xh), "yh": [list(v) for v in self.yh]}

    def set_state(self, state: dict) -> None:
        xh = [float(v) for v in state["xh"]]
        yh = [[float(v) for v in row] for row in state["yh"]]
        if len(xh) != len(self.xh) or [len(r) for r in yh] != [len(r) for r in self.yh]:
            raise ValueError("switched-filter state does not match the filter's orders or switching")
        self.xh[:] = xh
        for dst, src in zip(self.yh, yh):
            dst[:] = src
