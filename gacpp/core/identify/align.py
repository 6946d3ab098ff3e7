"""The torque delay: which logged command acts over which row's interval, offline and online.

Definition (one for the batch identification and for an online estimator): with a torque delay
of ``d`` samples, the torque acting over row ``k``'s interval ``[t_k, t_k+1]`` is the command
logged at row ``k - d``. A drive that applies the command of bus cycle ``k`` from cycle ``k + 1``
has ``d = 1`` (the walkon plant's 1-ms delay at Ts = 1 ms). A negative ``d`` takes the torque from
a later row: a column that logs the torque at the end of the interval it acted over (the plant's
``tau_applied`` of result.csv) is aligned by ``d = -1``.

:func:`acting_torque` and :func:`align_torque` apply the definition to arrays;
:class:`TorqueDelayLine` applies it sample by sample (``d >= 0``: an online estimator knows only
the commands issued so far), with a plain-data state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["MAX_TAU_DELAY", "check_tau_delay", "acting_torque", "align_torque", "TorqueDelayLine"]

#: Largest delay, in samples, accepted by the alignment (either sign).
MAX_TAU_DELAY = 1000


def check_tau_delay(tau_delay, *, name: str = "tau_delay", causal: bool = False) -> int:
    """``tau_delay`` as an int, or ValueError naming it, its value and the accepted range.

    Parameters
    ----------
    tau_delay : int
        Torque delay [samples].
    name : str, optional
        Parameter name used in the message.
    causal : bool, optional
        Accept only ``0 .. MAX_TAU_DELAY`` (an online delay line), else ``-MAX .. MAX``.
    """
    low = 0 if causal else -MAX_TAU_DELAY
    if (isinstance(tau_delay, bool) or not isinstance(tau_delay, (int, np.integer))
            or not low <= tau_delay <= MAX_TAU_DELAY):
        raise ValueError(f"{name} must be an integer from {low} to {MAX_TAU_DELAY} samples, got {tau_delay!r}")
    return int(tau_delay)


def acting_torque(tau, tau_delay: int) -> np.ndarray:
    """The torque acting over each row's interval: ``out[k] = tau[k - tau_delay]`` [N m].

    Parameters
    ----------
    tau : array_like
        Logged torque command per row [N m].
    tau_delay : int
        Torque delay [samples] (see the module's definition).

    Returns
    -------
    numpy.ndarray
        Same length as ``tau``; NaN where ``k - tau_delay`` is outside the log.
    """
    d = check_tau_delay(tau_delay)
    tau = np.asarray(tau, dtype=float)
    out = np.full(tau.shape, np.nan)
    n = tau.size
    if abs(d) >= n:
        return out
    if d >= 0:
        out[d:] = tau[:n - d]
    else:
        out[:n + d] = tau[-d:]
    return out


def align_torque(time, theta, tau, stance, tau_delay: int, *, first_row: int | None = None,
                 stop_row: int | None = None):
    """The rows of a log at which the acting torque is known, with that torque.

    Parameters
    ----------
    time, theta, tau, stance : array_like
        The log's columns, one entry per row ([s], [rad], [N m], phase flag).
    tau_delay : int
        Torque delay [samples]: row ``k`` gets ``tau[k - tau_delay]``.
    first_row : int, optional
        First row kept (default ``max(tau_delay, 0)``, the first with a known torque); a larger
        value makes several delays see the same rows.
    stop_row : int, optional
        Row after the last kept (default ``n + min(tau_delay, 0)``, after the last with a known
        torque); a smaller value, likewise.

    Returns
    -------
    time, theta, acting, stance : numpy.ndarray
        Rows ``first_row .. stop_row - 1`` of ``time``, ``theta``, ``stance``, and
        ``acting[i] = tau[row_i - tau_delay]``.
    """
    d = check_tau_delay(tau_delay)
    time, theta, tau, stance = (np.asarray(a) for a in (time, theta, tau, stance))
    n = time.size
    start = max(d, 0) if first_row is None else int(first_row)
    if start < max(d, 0):
        raise ValueError(f"first_row must be >= tau_delay = {d} (the first row with a known torque), got {first_row!r}")
    stop = n + min(d, 0) if stop_row is None else int(stop_row)
    if stop > n + min(d, 0):
        raise ValueError(f"stop_row must be <= {n + min(d, 0)} (after the last row with a known torque at "
                         f"tau_delay = {d}), got {stop_row!r}")
    stop = max(stop, start)
    return time[start:stop], theta[start:stop], tau[start - d:stop - d], stance[start:stop]


class TorqueDelayLine:
    """Online alignment: push the command of each row, get the torque acting over that row.

    ``push(u_k)`` returns ``u_(k-d)``, the command issued ``d`` rows earlier, which is what acts
    over row ``k``'s interval (the definition of :mod:`gacpp.core.identify.align`); ``None`` for
    the first ``d`` rows after construction or :meth:`reset`, while that command is unknown. An
    online estimator feeds ``PhaseRLS.update(theta_k, line.push(u_k))`` and skips a row that
    returns ``None``.

    Parameters
    ----------
    delay : int
        Torque delay [samples], 0 to :data:`MAX_TAU_DELAY`.
    """

    def __init__(self, delay: int) -> None:
        self.delay = check_tau_delay(delay, name="delay", causal=True)
        self.reset()

    def reset(self) -> None:
        """Forget the commands pushed so far."""
        self._buf = [0.0] * (self.delay + 1)
        self._count = 0
        self._head = 0

    @property
    def ready(self) -> bool:
        """True once the next :meth:`push` returns a torque."""
        return self._count >= self.delay

    def push(self, command: float) -> float | None:
        """Add the command of the current row [N m]; return the torque acting over this row [N m].

        Raises
        ------
        ValueError
            When ``command`` is not a finite number.
        """
        command = float(command)
        if not math.isfinite(command):
            raise ValueError(f"command must be a finite torque in N m, got {command!r}")
        size = self.delay + 1
        self._buf[self._head] = command
        out_index = (self._head - self.delay) % size
        self._head = (self._head + 1) % size
        known = self._count >= self.delay
        self._count = min(self._count + 1, size)
        return self._buf[out_index] if known else None

    def get_state(self) -> dict[str, Any]:
        """The line's state as plain data (JSON-safe)."""
        return {"delay": self.delay, "buffer": list(self._buf), "count": self._count, "head": self._head}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`get_state` taken from a line with the same delay.

        Raises
        ------
        ValueError
            Naming the entry that is missing, of another delay, or out of range.
        """
        if not isinstance(state, dict):
            raise ValueError(f"state must be a dict, got {type(state).__name__}")
        for key in ("delay", "buffer", "count", "head"):
            if key not in state:
                raise ValueError(f"state misses entry {key!r}")
        if state["delay"] != self.delay:
            raise ValueError(f"state delay={state['delay']!r} is incompatible with this line's delay={self.delay!r}")
        size = self.delay + 1
        buf = [float(v) for v in state["buffer"]]
        if len(buf) != size or not all(math.isfinite(v) for v in buf):
            raise ValueError(f"state buffer must hold {size} finite values, got {state['buffer']!r}")
        count, head = state["count"], state["head"]
        for key, value in (("count", count), ("head", head)):
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= size - (key == "head"):
                raise ValueError(f"state {key} must be an integer from 0 to {size - (key == 'head')}, got {value!r}")
        self._buf, self._count, self._head = buf, count, head
