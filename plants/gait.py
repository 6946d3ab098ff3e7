"""Planned knee trajectory (gait pattern) of the exoskeleton.

The pattern alternates stance and swing phases of fixed durations. In each phase the knee
reference is a base angle plus a ``sin^2`` bump that starts and ends at the base angle with zero
velocity, so value and velocity are continuous at every switching instant (the acceleration
jumps by a small amount there)::

    theta_ref(t) = base + A_phase * sin(pi * s)**2,    s = (t - t_start_of_phase) / T_phase

Angles are in radians (SI, as in the FMU), in the configuration and in everything returned.
A pattern can also be read from a CSV file (columns ``time, theta_ref, stance``).

Sign convention: knee flexion, 0 = straight leg, positive when flexing (same as the plant).
"""

from __future__ import annotations

import bisect
import csv
import io
import logging
import math
import os
import stat
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

__all__ = ["GaitConfig", "GaitPattern", "DEFAULT_INITIAL_ANGLE", "SWITCH_TOLERANCE", "GAIT_BOUNDS",
           "MAX_CSV_BYTES"]

logger = logging.getLogger(__name__)

#: Instants closer than this to a switching instant (s) count as the switching instant itself,
#: i.e. as the first instant of the new phase. It absorbs the rounding of ``k * Ts`` grids.
SWITCH_TOLERANCE = 1e-9

_BASE = math.radians(5.0)
_STANCE_BUMP = math.radians(7.0)
_SWING_BUMP = math.radians(55.0)

#: Initial reference angle (rad) of the default pattern: the base angle.
DEFAULT_INITIAL_ANGLE = _BASE

#: ``name: (min, max, unit)`` of every numeric parameter of :class:`GaitConfig`: a phase lasts
#: from 50 ms to 100 s (a stumble to standing still), the knee flexes from -30 deg
#: (hyperextension far beyond the joint's stop) to 150 deg (full flexion); a bump may be
#: negative (extension).
GAIT_BOUNDS: dict[str, tuple[float, float, str]] = {
    "stance_duration": (0.05, 100.0, "s"),
    "swing_duration": (0.05, 100.0, "s"),
    "base_angle": (-math.radians(30.0), math.radians(150.0), "rad"),
    "stance_bump": (-math.radians(180.0), math.radians(180.0), "rad"),
    "swing_bump": (-math.radians(180.0), math.radians(180.0), "rad"),
}

#: Largest gait CSV file read (bytes): 16 MiB, some 400,000 rows, seven minutes of a 1-kHz
#: pattern. A larger file, or anything but a regular file (a FIFO would block, /dev/zero never
#: ends), is refused before it is read.
MAX_CSV_BYTES = 16 * 1024 * 1024


@dataclass
class GaitConfig:
    """Parameters of the planned gait.

    Parameters
    ----------
    stance_duration : float
        Duration of every stance phase (s), > 0. Paper, Sec. 4.3: 1 s.
    swing_duration : float
        Duration of every swing phase (s), > 0. Paper: 1 s.
    start_in_stance : bool
        True: the pattern starts (t = 0) with a stance phase; False: with a swing phase.
    base_angle : float
        Knee flexion at every switching instant (rad). Default 5 deg (nearly straight leg at
        heel strike and toe off).
    stance_bump : float
        Peak extra flexion of the stance bump (rad), loading response. Default 7 deg, so the
        stance knee never exceeds 12 deg: with the stance gravity term m g l = 316 N m the
        nominal required torque peaks at about 82 N m (see ``plants/README.md``).
    swing_bump : float
        Peak extra flexion of the swing bump (rad). Default 55 deg (60 deg peak swing flexion).
    csv_path : str or None
        If given, the pattern is read from this CSV file instead (see
        :meth:`GaitPattern.from_csv`); the shape parameters above are then ignored.
    """

    stance_duration: float = 1.0
    swing_duration: float = 1.0
    start_in_stance: bool = True
    base_angle: float = _BASE
    stance_bump: float = _STANCE_BUMP
    swing_bump: float = _SWING_BUMP
    csv_path: str | None = None

    def validate(self) -> None:
        """Check every parameter; raise ValueError naming the parameter, its value and the
        expected range."""
        for name, (lo, hi, unit) in GAIT_BOUNDS.items():
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value):
                raise ValueError(f"GaitConfig.{name} = {value!r}: expected a finite number ({unit})")
            if not lo <= value <= hi:
                side, bound = (">=", "minimum") if value < lo else ("<=", "maximum")
                raise ValueError(f"GaitConfig.{name} = {value!r}: expected a value {side} "
                                 f"{lo if value < lo else hi!r} {unit}, the {bound} of its range "
                                 f"[{lo!r}, {hi!r}]")
        if not isinstance(self.start_in_stance, (bool, np.bool_)):
            raise ValueError(
                f"GaitConfig.start_in_stance = {self.start_in_stance!r}: expected a bool")
        if self.csv_path is not None and not isinstance(self.csv_path, (str, os.PathLike)):
            raise ValueError(
                f"GaitConfig.csv_path = {self.csv_path!r}: expected None or a file path")


def _read_bounded(path: str) -> str:
    """The text of a regular file of at most :data:`MAX_CSV_BYTES`; ValueError otherwise (checked
    before opening, so a FIFO or a device is never opened, and read with a limit, so a file
    that grows meanwhile cannot exhaust memory)."""
    try:
        info = os.stat(path)
    except OSError as exc:
        raise ValueError(f"gait CSV {path!r}: cannot be read ({exc})") from exc
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"gait CSV {path!r}: not a regular file (a FIFO, device or directory); "
                         "expected a CSV file")
    if info.st_size > MAX_CSV_BYTES:
        raise ValueError(f"gait CSV {path!r}: {info.st_size} bytes, more than the {MAX_CSV_BYTES} "
                         "bytes (16 MiB) a pattern file may have")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_CSV_BYTES + 1)
    except OSError as exc:
        raise ValueError(f"gait CSV {path!r}: cannot be read ({exc})") from exc
    if len(data) > MAX_CSV_BYTES:
        raise ValueError(f"gait CSV {path!r}: grew beyond {MAX_CSV_BYTES} bytes (16 MiB) while read")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"gait CSV {path!r}: not UTF-8 text ({exc})") from None


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def _csv_values(path: str, line: int, row: list[str], index: dict[str, int]) -> dict[str, float]:
    """``{"time", "theta_ref", "stance"}`` of one data row of a gait CSV (stance as 1.0/0.0;
    ``true``/``false`` accepted), each a finite number; ValueError naming the file, line and column."""
    values = {}
    for col in ("time", "theta_ref", "stance"):
        j = index[col]
        if j >= len(row):
            raise ValueError(
                f"gait CSV {path!r}: line {line} has no value in column {col!r}")
        text = row[j].strip()
        if col == "stance" and text.lower() in ("true", "false"):
            values[col] = 1.0 if text.lower() == "true" else 0.0
            continue
        try:
            value = float(text)
        except ValueError:
            raise ValueError(
                f"gait CSV {path!r}: line {line}, column {col!r}: {text!r} is not a "
                "number") from None
        if not math.isfinite(value):
            raise ValueError(
                f"gait CSV {path!r}: line {line}, column {col!r}: value {text!r} is "
                "not finite; expected a finite number")
        values[col] = value
    if values["stance"] not in (0.0, 1.0):
        raise ValueError(
            f"gait CSV {path!r}: line {line}, column 'stance': {values['stance']!r}; "
            "expected 1 (stance) or 0 (swing)")
    return values

class GaitPattern:
    """Planned knee angle and gait phase as a pure function of time.

    Parameters
    ----------
    config : GaitConfig or None
        Pattern parameters; None gives the defaults. With ``config.csv_path`` set, the table in
        that file is used.

    Notes
    -----
    :meth:`reference` keeps no memory, so any instant can be asked in any order (a pattern FMU
    needs no state beyond time). Times before 0 (before the first table row for a CSV pattern)
    return the initial value and phase.
    """

    def __init__(self, config: GaitConfig | None = None) -> None:
        self.config = GaitConfig() if config is None else config
        self.config.validate()
        self._times: list[float] | None = None
        self._thetas: list[float] = []
        self._stances: list[bool] = []
        self._path: str | None = None
        c = self.config
        self._base = float(c.base_angle)
        self._amp_st = float(c.stance_bump)
        self._amp_sw = float(c.swing_bump)
        self._t_st = float(c.stance_duration)
        self._t_sw = float(c.swing_duration)
        self._cycle = self._t_st + self._t_sw
        # Durations of (first phase, second phase) and their amplitudes and phase flags.
        if c.start_in_stance:
            self._first = (self._t_st, self._amp_st, True)
            self._second = (self._t_sw, self._amp_sw, False)
        else:
            self._first = (self._t_sw, self._amp_sw, False)
            self._second = (self._t_st, self._amp_st, True)
        if c.csv_path is not None:
            self._load_csv(os.fspath(c.csv_path))

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_csv(cls, path: str | os.PathLike) -> "GaitPattern":
        """Read a pattern from a CSV file.

        Parameters
        ----------
        path : str or path-like
            CSV file with a header row naming at least the columns ``time`` (s, strictly
            increasing), ``theta_ref`` (rad) and ``stance`` (1 or 0; also true/false). Other
            columns are ignored; the column order is free; blank lines are skipped.

        Returns
        -------
        GaitPattern
            ``theta_ref`` is linearly interpolated between rows; ``stance`` is held from the
            previous row (a row's phase holds until the next row's time). Before the first row
            the first row's values are returned, after the last row the last row's values are
            held.

        Raises
        ------
        ValueError
            Missing file or column, a value that is not a number, NaN or infinite, a stance
            value other than 0/1, time not strictly increasing, or no data row. The message
            names the file, the column and the line.
        """
        return cls(GaitConfig(csv_path=os.fspath(path)))

    def _load_csv(self, path: str) -> None:
        # Drop blank lines but remember the original (1-based) line numbers.
        numbered = []
        reader = csv.reader(io.StringIO(_read_bounded(path), newline=""))
        try:
            for i, row in enumerate(reader):
                if any(f.strip() for f in row):
                    numbered.append((i + 1, row))
        except csv.Error as exc:
            raise ValueError(f"gait CSV {path!r}: line {reader.line_num}: not a CSV row ({exc})") from None
        if not numbered:
            raise ValueError(f"gait CSV {path!r}: empty file, expected a header row "
                             "'time,theta_ref,stance' and at least one data row")
        header_line, header = numbered[0]
        names = [h.strip() for h in header]
        index = {}
        for col in ("time", "theta_ref", "stance"):
            if col not in names:
                raise ValueError(
                    f"gait CSV {path!r}: missing column {col!r} in the header on line "
                    f"{header_line} (found {names}); expected columns time,theta_ref,stance")
            index[col] = names.index(col)
        data = numbered[1:]
        if not data:
            raise ValueError(f"gait CSV {path!r}: no data row after the header")
        times: list[float] = []
        thetas: list[float] = []
        stances: list[bool] = []
        for line, row in data:
            values = _csv_values(path, line, row, index)
            if times and not values["time"] > times[-1]:
                raise ValueError(
                    f"gait CSV {path!r}: line {line}, column 'time': {values['time']!r} does "
                    f"not increase (previous row: {times[-1]!r}); expected strictly "
                    "increasing time")
            times.append(values["time"])
            thetas.append(values["theta_ref"])
            stances.append(values["stance"] == 1.0)
        self._times, self._thetas, self._stances, self._path = times, thetas, stances, path
        logger.debug("gait pattern: %d rows from %s (%.6g s .. %.6g s)",
                     len(times), path, times[0], times[-1])

    # ------------------------------------------------------------------ queries
    @property
    def initial_angle(self) -> float:
        """Reference angle at the start of the pattern (rad): t = 0, or the first CSV row."""
        if self._times is not None:
            return self._thetas[0]
        return self._base

    @property
    def initial_stance(self) -> bool:
        """Gait phase at the start of the pattern (True = stance)."""
        if self._times is not None:
            return self._stances[0]
        return bool(self.config.start_in_stance)

    @property
    def is_table(self) -> bool:
        """True if the pattern comes from a CSV table."""
        return self._times is not None

    def _locate(self, t: float) -> tuple[float, float, float, bool]:
        """Return (s, duration, amplitude, stance) of the analytic phase containing t."""
        if t <= 0.0:
            d, a, st = self._first
            return 0.0, d, a, st
        k = math.floor(t / self._cycle)
        r = t - k * self._cycle
        if r >= self._cycle - SWITCH_TOLERANCE:
            r = 0.0
        elif r < 0.0:  # rounding of k * cycle
            r = 0.0
        d1, a1, st1 = self._first
        if r < d1 - SWITCH_TOLERANCE:
            return r / d1, d1, a1, st1
        d2, a2, st2 = self._second
        r2 = max(r - d1, 0.0)
        return r2 / d2, d2, a2, st2

    def reference(self, t: float) -> tuple[float, bool]:
        """Planned knee angle and phase at time t.

        Parameters
        ----------
        t : float
            Time (s).

        Returns
        -------
        theta_ref : float
            Planned knee flexion (rad).
        stance : bool
            True in stance, False in swing. A switching instant belongs to the phase that
            starts there.
        """
        if self._times is not None:
            return self._table_value(t)
        s, _, a, st = self._locate(t)
        sn = math.sin(math.pi * s)
        return self._base + a * sn * sn, st

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """Planned angle, velocity and acceleration at time t.

        Parameters
        ----------
        t : float
            Time (s).

        Returns
        -------
        tuple of float
            (theta rad, theta' rad/s, theta'' rad/s^2). Analytic for the built-in shape; for a
            CSV pattern the slope of the interpolating segment and zero acceleration.
        """
        if self._times is not None:
            times = self._times
            theta, _ = self._table_value(t)
            i = bisect.bisect_right(times, t) - 1
            if i < 0 or i >= len(times) - 1:
                return theta, 0.0, 0.0
            slope = (self._thetas[i + 1] - self._thetas[i]) / (times[i + 1] - times[i])
            return theta, slope, 0.0
        if t < 0.0:
            return self._base, 0.0, 0.0
        s, d, a, _ = self._locate(t)
        w = math.pi / d
        sn = math.sin(math.pi * s)
        return (self._base + a * sn * sn,
                a * w * math.sin(2.0 * math.pi * s),
                2.0 * a * w * w * math.cos(2.0 * math.pi * s))

    def _table_value(self, t: float) -> tuple[float, bool]:
        times = self._times
        assert times is not None
        i = bisect.bisect_right(times, t) - 1
        if i < 0:
            return self._thetas[0], self._stances[0]
        if i >= len(times) - 1:
            return self._thetas[-1], self._stances[-1]
        t0, t1 = times[i], times[i + 1]
        th0, th1 = self._thetas[i], self._thetas[i + 1]
        return th0 + (th1 - th0) * (t - t0) / (t1 - t0), self._stances[i]

    def switching_times(self, t_end: float) -> list[float]:
        """Instants in (0, t_end] at which the phase changes (s)."""
        if self._times is not None:
            return [self._times[i] for i in range(1, len(self._times))
                    if self._stances[i] != self._stances[i - 1] and self._times[i] <= t_end]
        out: list[float] = []
        d1 = self._first[0]
        k = 0
        while True:
            base = k * self._cycle
            for tt in (base + d1, base + self._cycle):
                if tt > t_end + SWITCH_TOLERANCE:
                    return out
                out.append(tt)
            k += 1

    def sample(self, times: Iterable[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate :meth:`reference` at many instants.

        Parameters
        ----------
        times : array_like of float
            Instants (s).

        Returns
        -------
        theta_ref : numpy.ndarray of float
            Planned angles (rad).
        stance : numpy.ndarray of bool
            Phases.
        """
        ts = np.asarray(list(times) if not isinstance(times, np.ndarray) else times,
                        dtype=float)
        theta = np.empty(ts.shape)
        stance = np.empty(ts.shape, dtype=bool)
        for i, t in enumerate(ts.ravel()):
            theta.flat[i], stance.flat[i] = self.reference(float(t))
        return theta, stance

    def to_csv(self, path: str | os.PathLike, times: Sequence[float] | np.ndarray) -> None:
        """Write the pattern sampled at ``times`` to a CSV file readable by :meth:`from_csv`.

        Parameters
        ----------
        path : str or path-like
            Output file.
        times : array_like of float
            Strictly increasing instants (s).
        """
        ts = np.asarray(times, dtype=float)
        if ts.ndim != 1 or ts.size == 0 or not np.all(np.isfinite(ts)) or np.any(
                np.diff(ts) <= 0):
            raise ValueError("GaitPattern.to_csv: times must be a non-empty, finite, strictly "
                             "increasing 1-D sequence (s)")
        theta, stance = self.sample(ts)
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["time", "theta_ref", "stance"])
            for t, th, st in zip(ts, theta, stance):
                w.writerow([repr(float(t)), repr(float(th)), 1 if st else 0])

    def __repr__(self) -> str:
        if self._path is not None:
            return f"GaitPattern.from_csv({self._path!r})"
        return f"GaitPattern({self.config!r})"
