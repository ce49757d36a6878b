"""Setpoints x_d(t) and the non-causal IPES reference r_c (ISIS-11-104 Sec. X; docs/theory.md §1.6).

A setpoint is x_d = (N, E, D, ψ): NED position [m] and yaw [rad].  At steady state the
wave-variable loop gives v̄ = x̄ → −r_c/√T_N (as ε_b → 0⁺), so the ground station commands x_d(t) with

    r_c(j) = −(1/√T_N) ∫_{jT_N}^{(j+1)T_N} x_d(t) dt        (= −√T_N · x_d for a held x_d).

Yaw is a plain real number here (no wrapping): ψ is a continuous plant state, and a jump of 2π
in the setpoint would command a full turn.  Pure module: no I/O, no clocks.
"""

from __future__ import annotations

import math
import sys
from bisect import bisect_left, bisect_right
from collections.abc import Iterable
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SetpointSchedule",
    "SetpointLimits",
    "ipes_reference",
    "ipes_reference_values",
    "parse_setpoint",
    "SETPOINT_SIZE",
]

#: Components of a setpoint: N, E, D [m] and yaw [rad].
SETPOINT_SIZE = 4
#: An empty interval (no t lies in it): the value at t must be looked up.
_NO_SPAN: tuple[float, float, tuple[float, float, float, float]] = (math.inf, -math.inf, (0.0, 0.0, 0.0, 0.0))


def _time(t: object, name: str = "t") -> float:
    if type(t) is float and t - t == 0.0:  # the common case: a finite float (inf − inf and NaN − NaN are NaN)
        return t
    if isinstance(t, bool) or not isinstance(t, Real):
        raise ValueError(f"{name} must be a finite real number of seconds, got {t!r}")
    out = float(t)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {t!r}")
    return out


def _setpoint(value: ArrayLike, name: str) -> tuple[float, float, float, float]:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf" or arr.shape != (SETPOINT_SIZE,):
        raise ValueError(f"{name} must be 4 real numbers (n, e, d, yaw), got {value!r}")
    vals = tuple(float(v) for v in arr.astype(np.float64))
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return vals  # type: ignore[return-value]


class SetpointSchedule:
    """Piecewise-constant, right-continuous setpoint x_d(t) ∈ R⁴ (N, E, D [m], yaw [rad]).

    Parameters
    ----------
    start : array_like, shape (4,)
        Setpoint held before the first entry (typically the initial hover point).
    entries : iterable of (t_s, (n, e, d, yaw))
        From time ``t_s`` (seconds, ``>= 0``) on, the setpoint is the given value, until the
        next entry.  Entries are sorted by time (stable); when several share a time, the last
        one given wins.

    Raises
    ------
    ValueError
        On a non-finite or negative time, or a value that is not 4 finite numbers.
    """

    __slots__ = ("_start", "_times", "_values", "_span")

    def __init__(self, start: ArrayLike, entries: Iterable[tuple[float, ArrayLike]] = ()) -> None:
        self._start = _setpoint(start, "start")
        parsed: list[tuple[float, tuple[float, float, float, float]]] = []
        for k, item in enumerate(entries):
            try:
                t, value = item
            except (TypeError, ValueError):
                raise ValueError(f"entries[{k}] must be a pair (t_s, (n, e, d, yaw)), got {item!r}") from None
            parsed.append(self._check_entry(t, value, f"entries[{k}]"))
        parsed.sort(key=lambda tv: tv[0])  # stable: equal times keep input order
        self._times: list[float] = []
        self._values: list[tuple[float, float, float, float]] = []
        for t, v in parsed:
            if self._times and self._times[-1] == t:
                self._values[-1] = v
            else:
                self._times.append(t)
                self._values.append(v)
        self._span = _NO_SPAN

    @staticmethod
    def _check_entry(t: object, value: ArrayLike, name: str) -> tuple[float, tuple[float, float, float, float]]:
        ts = _time(t, f"{name} time")
        if ts < 0.0:
            raise ValueError(f"{name} time must be >= 0, got {t!r}")
        return ts, _setpoint(value, f"{name} value")

    @property
    def start(self) -> NDArray[np.float64]:
        """Copy of the setpoint held before the first entry."""
        return np.array(self._start)

    @property
    def entries(self) -> tuple[tuple[float, tuple[float, float, float, float]], ...]:
        """The sorted entries as ``((t_s, (n, e, d, yaw)), ...)`` (an immutable copy)."""
        return tuple(zip(self._times, self._values, strict=True))

    def __len__(self) -> int:
        return len(self._times)

    def __repr__(self) -> str:
        return f"SetpointSchedule(start={self._start!r}, entries={list(self.entries)!r})"

    def add(self, t_s: float, value: ArrayLike) -> None:
        """Live setpoint: from ``t_s`` on the setpoint is ``value``.

        Every entry at or after ``t_s`` is discarded (the new command supersedes the plan).
        """
        ts, v = self._check_entry(t_s, value, "setpoint")
        k = bisect_left(self._times, ts)
        del self._times[k:]
        del self._values[k:]
        self._times.append(ts)
        self._values.append(v)
        self._span = _NO_SPAN  # the entries changed: the last value's interval is looked up again

    def _value_tuple(self, t: float) -> tuple[float, float, float, float]:
        lo, hi, value = self._span
        if lo <= t < hi:
            return value
        times = self._times
        k = bisect_right(times, t) - 1
        value = self._start if k < 0 else self._values[k]
        # the interval of entry k, as bisect_right sees it: times[k] <= t < times[k + 1]
        self._span = (
            times[k] if k >= 0 else -sys.float_info.max,  # the start's: every finite t before the first entry
            times[k + 1] if k + 1 < len(times) else math.inf,
            value,
        )
        return value

    def value_at(self, t: float) -> NDArray[np.float64]:
        """x_d(t), shape (4,).  At an entry's time the new value already holds."""
        return np.array(self._value_tuple(_time(t)))

    def value_tuple(self, t: float) -> tuple[float, float, float, float]:
        """x_d(t) as a tuple (:meth:`value_at` without the array, for a per-tick reader).

        The interval [lo, hi) on which the last value looked up holds is kept: a float t in it (a
        per-tick reader's, most of the time) is answered without the time check and the search.
        Every t in an interval passes that check (lo is finite; ±inf and NaN lie in none).
        """
        lo, hi, value = self._span
        if type(t) is float and lo <= t < hi:
            return value
        return self._value_tuple(_time(t))

    def integral(self, t0: float, t1: float) -> NDArray[np.float64]:
        """∫_{t0}^{t1} x_d(t) dt, exact for the piecewise-constant x_d; requires t0 <= t1."""
        return np.array(self.integral_values(t0, t1))

    def integral_values(self, t0: float, t1: float) -> list[float]:
        """:meth:`integral` as a list of Python floats (for a per-tick reader)."""
        a = _time(t0, "t0")
        b = _time(t1, "t1")
        if b < a:
            raise ValueError(f"integral needs t0 <= t1, got t0={t0!r}, t1={t1!r}")
        times, values = self._times, self._values
        k = bisect_right(times, a)  # first entry strictly after a
        cur = self._start if k == 0 else values[k - 1]
        acc = [0.0, 0.0, 0.0, 0.0]
        t = a
        while k < len(times) and times[k] < b:
            dt = times[k] - t
            for i in range(SETPOINT_SIZE):
                acc[i] += cur[i] * dt
            t = times[k]
            cur = values[k]
            k += 1
        dt = b - t
        for i in range(SETPOINT_SIZE):
            acc[i] += cur[i] * dt
        return acc


def ipes_reference(schedule: SetpointSchedule, j: int | np.integer[Any], period_s: float) -> NDArray[np.float64]:
    """Non-causal IPES reference r_c(j) = −(1/√T_N) ∫_{jT_N}^{(j+1)T_N} x_d(t) dt.

    See docs/theory.md §1.6.  Computed as −√T_N times the mean of x_d over the period,
    so a held setpoint gives −√T_N · x_d to rounding; a period straddling a change gives the
    time-weighted mix.

    Parameters
    ----------
    schedule : SetpointSchedule
    j : int
        Controller step index, ``>= 0``; the period is [j T_N, (j+1) T_N).
    period_s : float
        T_N [s], ``> 0``.

    Returns
    -------
    ndarray, shape (4,)
    """
    return np.array(ipes_reference_values(schedule, j, period_s))


def ipes_reference_values(schedule: SetpointSchedule, j: int | np.integer[Any], period_s: float) -> list[float]:
    """:func:`ipes_reference` as a list of Python floats (the ground node's, every tick); the same checks."""
    if not isinstance(schedule, SetpointSchedule):
        raise TypeError(f"schedule must be a SetpointSchedule, got {type(schedule).__name__}")
    if type(j) is not int and (isinstance(j, bool) or not isinstance(j, Integral)) or j < 0:
        raise ValueError(f"j must be an integer >= 0, got {j!r}")
    T = _time(period_s, "period_s")
    if T <= 0.0:
        raise ValueError(f"period_s must be > 0, got {period_s!r}")
    t0 = int(j) * T
    t1 = (int(j) + 1) * T
    dt = t1 - t0
    root = -math.sqrt(T)
    # −√T_N · (∫x_d / (t1 − t0)), per axis: the arithmetic of the array form, in its order
    return [root * (x / dt) for x in schedule.integral_values(t0, t1)]


def parse_setpoint(text: str) -> tuple[float, tuple[float, float, float, float]]:
    """Parse the command-line form ``T:N,E,D,YAW``, e.g. ``"1:1,0.5,-1,0.3"``.

    Returns
    -------
    (t_s, (n, e, d, yaw)) : tuple
        Time [s] (``>= 0``), NED position [m] and yaw [rad], all finite floats.

    Raises
    ------
    ValueError
        For malformed, negative-time or non-finite text; the message quotes the text.
    """
    if not isinstance(text, str):
        raise ValueError(f"setpoint must be text 'T:N,E,D,YAW', got {text!r}")
    head, sep, tail = text.strip().partition(":")
    fields = tail.split(",")
    if not sep or ":" in tail or len(fields) != SETPOINT_SIZE:
        raise ValueError(f"invalid setpoint {text!r}: expected 'T:N,E,D,YAW', e.g. '1:1,0.5,-1,0.3'")
    try:
        t = float(head)
        vals = tuple(float(f) for f in fields)
    except ValueError:
        raise ValueError(f"invalid setpoint {text!r}: T, N, E, D and YAW must be numbers") from None
    if not (math.isfinite(t) and all(math.isfinite(v) for v in vals)):
        raise ValueError(f"invalid setpoint {text!r}: values must be finite")
    if t < 0.0:
        raise ValueError(f"invalid setpoint {text!r}: time must be >= 0")
    return t, vals  # type: ignore[return-value]


class SetpointLimits:
    """Validation applied to every live setpoint (dashboard, Zenoh, GCS) before the loop sees it.

    Parameters
    ----------
    geofence_m : float
        Maximum horizontal distance √(N² + E²) from the origin [m].
    max_altitude_m : float
        Highest allowed altitude −D [m] (D is down, so D ≥ −max_altitude_m).
    min_altitude_m : float
        Lowest allowed altitude −D [m] (0: never below the take-off point).
    max_step_m : float
        Largest jump from the current setpoint in one command [m].  The default, 100 m, is the
        geofence's diameter: the reference shaper moves the vehicle at a bounded speed whatever the
        jump, so only a deliberately tighter limit rejects a jump inside the fence.

    Yaw is wrapped to (−π, π] relative to the current setpoint's yaw, so a command
    never asks for more than half a turn.
    """

    def __init__(
        self,
        geofence_m: float = 50.0,
        max_altitude_m: float = 30.0,
        min_altitude_m: float = 0.0,
        max_step_m: float = 100.0,
    ) -> None:
        for name, value in (("geofence_m", geofence_m), ("max_altitude_m", max_altitude_m), ("max_step_m", max_step_m)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(min_altitude_m) and min_altitude_m < max_altitude_m):
            raise ValueError(f"min_altitude_m must be finite and below max_altitude_m, got {min_altitude_m!r}")
        self.geofence_m = float(geofence_m)
        self.max_altitude_m = float(max_altitude_m)
        self.min_altitude_m = float(min_altitude_m)
        self.max_step_m = float(max_step_m)

    def check(self, value: ArrayLike, current: ArrayLike | None = None) -> tuple[float, float, float, float]:
        """Return the validated setpoint (yaw wrapped near ``current``) or raise ValueError saying why."""
        n, e, d, yaw = _setpoint(value, "setpoint")
        if math.hypot(n, e) > self.geofence_m:
            raise ValueError(f"setpoint N={n:g}, E={e:g} is outside the {self.geofence_m:g} m geofence")
        altitude = -d
        if altitude > self.max_altitude_m:
            raise ValueError(f"setpoint altitude {altitude:g} m (D={d:g}) is above the {self.max_altitude_m:g} m limit")
        if altitude < self.min_altitude_m:
            raise ValueError(f"setpoint altitude {altitude:g} m (D={d:g}) is below the {self.min_altitude_m:g} m floor")
        if current is not None:
            cur = _setpoint(current, "current setpoint")
            jump = math.dist((n, e, d), cur[:3])
            if jump > self.max_step_m:
                raise ValueError(f"setpoint jump of {jump:.1f} m exceeds the {self.max_step_m:g} m step limit")
            yaw = cur[3] + math.remainder(yaw - cur[3], 2 * math.pi)
        return (n, e, d, yaw)
