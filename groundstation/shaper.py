"""The reference shaper: the reference x_s(t) the ground station actually commands (docs/theory.md §2.5).

A setpoint schedule x_d(t) is piecewise constant: a 50 m step asks the loop for a jump that the
vehicle's command filters S^M (level 1: ±2 m/s horizontally, ±1.5 m/s vertically) cannot follow,
and a saturated filter winds the backstepping states ξ up.  The shaper turns x_d into a reference
that moves at most ``speed`` and accelerates at most ``accel`` per axis (N, E, D [m], yaw [rad]):
per network period it takes the target x_d(t_j) and plans the time-optimal trapezoidal profile
from its own state (position, velocity) at t_j to rest at the target; the reference over
[t_j, t_j+1) is that profile.  Within a period the acceleration is piecewise constant, so the
reference is piecewise quadratic and both its value at the grid points and its integral over each
period are computed in closed form: the IPES reference r_c(j) = −(1/√T_N)∫_{t_j}^{t_j+1} x_s dt of
the passive loop is exact, and a held target is reached exactly (position = target, velocity 0) at
the end of its profile, never approached asymptotically.

It is causal (x_d at t_j only), deterministic, and outside the passive loop: it only changes the
external input r_c of the loop, so every passivity argument is untouched.  Pure module: no I/O,
no clocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from wavehil.shared.config import LoopConfig

__all__ = ["ShaperLimits", "ReferenceShaper", "VEHICLE_DC_GAIN", "arrival_time", "dc_compensation", "plan_axis"]

AXES = 4

#: P0, the vehicle's DC gain ū → v̄ per axis (N, E, D, ψ) with the default backstepping gains
#: (docs/theory.md §2.5; tests/test_shaper.py recomputes it from the vehicle's parameters).
VEHICLE_DC_GAIN = (0.94747680187168, 0.94747680187168, 0.7727272727272727, 0.9998401278976817)


def dc_compensation(epsilon_b: float, dc_gain: tuple[float, ...] = VEHICLE_DC_GAIN) -> NDArray[np.float64]:
    """Per-axis factor (1 + P0·k_c)/(P0·k_c) = 1 + ε_b/P0 that undoes the loop's steady-state gain.

    With the compensator's DC gain k_c = 1/ε_b the loop settles at v̄ = P0·k_c/(1 + P0·k_c)·x_d
    (docs/theory.md §1.6): 99.79 % of a north setpoint, 10 cm short at 50 m.  Commanding the
    reference times this factor makes the held setpoint exact; it scales the external input only.
    """
    if not (math.isfinite(epsilon_b) and epsilon_b > 0):
        raise ValueError(f"epsilon_b must be finite and > 0, got {epsilon_b!r}")
    return 1.0 + epsilon_b / np.asarray(dc_gain, dtype=np.float64)


@dataclass(frozen=True)
class ShaperLimits:
    """Speed and acceleration limits of the shaped reference, per axis.

    The defaults keep this airframe's level-1 command filters (±2 m/s N/E, ±1.5 m/s D, tilt
    0.35 rad) out of saturation with margin for the tracking transient: 1.5 m/s and 1 m/s²
    horizontally (a tilt of about 0.1 rad), 1 m/s and 0.5 m/s² vertically, 0.5 rad/s and
    0.5 rad/s² in yaw.  ``math.inf`` for a speed or acceleration disables that limit.
    """

    horizontal_speed: float = 1.5  # m/s, N and E each
    horizontal_accel: float = 1.0  # m/s²
    vertical_speed: float = 1.0  # m/s, D
    vertical_accel: float = 0.5  # m/s²
    yaw_rate: float = 0.5  # rad/s
    yaw_accel: float = 0.5  # rad/s²

    def __post_init__(self) -> None:
        for name in (
            "horizontal_speed",
            "horizontal_accel",
            "vertical_speed",
            "vertical_accel",
            "yaw_rate",
            "yaw_accel",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value) or value <= 0:
                raise ValueError(f"shaper {name} must be a number > 0 (inf: no limit), got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def of(cls, loop: LoopConfig) -> ShaperLimits:
        """The limits a loop configuration sets (its ``shape_*`` fields, ``--shape-*`` flags)."""
        return cls(
            loop.shape_speed_h,
            loop.shape_accel_h,
            loop.shape_speed_v,
            loop.shape_accel_v,
            loop.shape_yaw_rate,
            loop.shape_yaw_accel,
        )

    @property
    def speeds(self) -> tuple[float, float, float, float]:
        return (self.horizontal_speed, self.horizontal_speed, self.vertical_speed, self.yaw_rate)

    @property
    def accels(self) -> tuple[float, float, float, float]:
        return (self.horizontal_accel, self.horizontal_accel, self.vertical_accel, self.yaw_accel)

    @property
    def unlimited(self) -> bool:
        """No limit at all: the shaper passes x_d through."""
        return all(math.isinf(x) for x in self.speeds + self.accels)


# A segment of constant acceleration: (duration [s], acceleration).
Segment = tuple[float, float]


def plan_axis(position: float, velocity: float, target: float, speed: float, accel: float) -> list[Segment]:
    """The time-optimal profile from (position, velocity) to rest at ``target`` with |v| ≤ speed, |a| ≤ accel.

    Returns the segments of constant acceleration (at most three: towards the peak speed,
    cruise, brake); after the last one the state is (target, 0).  ``speed`` and ``accel`` must be
    finite and > 0; a velocity above ``speed`` is first brought down to it.
    """
    d = target - position
    stop = velocity * abs(velocity) / (2.0 * accel)  # signed stopping distance at full braking
    rest = d - stop
    if rest == 0.0 and velocity == 0.0:
        return []
    s = 1.0 if (rest > 0.0 or (rest == 0.0 and velocity > 0.0)) else -1.0
    # peak speed along s without cruise: accelerate from v0 to s·vp, brake from s·vp to 0
    vp_sq = accel * s * d + 0.5 * velocity * velocity
    vp = math.sqrt(max(vp_sq, 0.0))
    cruise = 0.0
    if vp > speed:
        vp = speed
        first = (vp * vp - velocity * velocity) / (2.0 * accel * (1.0 if s * velocity <= vp else -1.0))
        brake = vp * vp / (2.0 * accel)
        cruise = max((s * d - first - brake) / vp, 0.0)
    dv = s * vp - velocity
    a1 = accel if dv > 0 else -accel
    segments: list[Segment] = []
    if dv != 0.0:
        segments.append((abs(dv) / accel, a1))
    if cruise > 0.0:
        segments.append((cruise, 0.0))
    if vp > 0.0:
        segments.append((vp / accel, -s * accel))
    return segments


def _advance(
    position: float, velocity: float, segments: list[Segment], duration: float
) -> tuple[float, float, float, bool]:
    """(position, velocity, ∫ position dt, finished) after ``duration`` s along ``segments``."""
    p, v, area, left = position, velocity, 0.0, duration
    for length, a in segments:
        tau = min(length, left)
        area += p * tau + 0.5 * v * tau * tau + a * tau**3 / 6.0
        p += v * tau + 0.5 * a * tau * tau
        v += a * tau
        left -= tau
        if left <= 0.0 and tau < length:
            return p, v, area, False
    return p, v, area, True


class ReferenceShaper:
    """Causal, deterministic speed/acceleration limiter of a setpoint, on the network grid t_j = j·T_N.

    Parameters
    ----------
    limits : ShaperLimits
    period_s : float
        T_N [s].
    start : array_like, shape (4,)
        The reference at t_0, at rest (the vehicle's initial hover point).

    :meth:`step` (once per tick, in order) takes the target x_d(t_j) and returns the reference at
    t_j and its mean over [t_j, t_j+1); the internal state then holds the reference at t_j+1.
    :meth:`step_values` is the same step on Python floats (the ground node's, every tick).

    The state (``position``, ``velocity``) is kept in Python floats; the arrays ``position`` and
    ``velocity`` are made at their first reading and from then on are the state itself (writes to
    them are the next step's state, and each step updates them in place, as before).  A step
    that leaves the state bit for bit where it was (at rest on the target) is remembered: the next
    step towards that same target (the same tuple, e.g. a schedule entry's) with the same limits
    and period returns its result without recomputing it, which is what the step would compute.
    """

    def __init__(self, limits: ShaperLimits, period_s: float, start: ArrayLike) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be finite and > 0, got {period_s!r}")
        self.limits = limits
        self.period_s = float(period_s)
        self._p: list[float] = np.array(start, dtype=np.float64).reshape(AXES).tolist()
        self._v: list[float] = [0.0] * AXES
        # (position, velocity) once read: from then on the state is these arrays
        self._arrays: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._speeds = limits.speeds
        self._accels = limits.accels
        # (target, speeds, accels, period, mean) of a step that changed nothing: its fixed point
        self._rest: tuple[object, object, object, float, list[float]] | None = None

    def _state_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        arrays = self._arrays
        if arrays is None:
            arrays = self._arrays = (np.array(self._p), np.array(self._v))
            self._rest = None  # the arrays can be written from outside: no fixed point is trusted any more
        return arrays

    @property
    def position(self) -> NDArray[np.float64]:
        """The reference at the next grid point, shape (4,): the state itself (writes change it)."""
        return self._state_arrays()[0]

    @position.setter
    def position(self, value: ArrayLike) -> None:
        self._arrays = (np.asarray(value, dtype=np.float64).reshape(AXES), self._state_arrays()[1])

    @property
    def velocity(self) -> NDArray[np.float64]:
        """The reference's rate at the next grid point, shape (4,): the state itself (writes change it)."""
        return self._state_arrays()[1]

    @velocity.setter
    def velocity(self, value: ArrayLike) -> None:
        self._arrays = (self._state_arrays()[0], np.asarray(value, dtype=np.float64).reshape(AXES))

    def set_state(self, position: Sequence[float], velocity: Sequence[float]) -> None:
        """Put the reference at ``position`` moving at ``velocity`` (4 floats each), from the next step on."""
        if len(position) != AXES or len(velocity) != AXES:
            raise ValueError(f"position and velocity must have {AXES} entries, got {position!r}, {velocity!r}")
        self._rest = None
        if self._arrays is None:
            self._p, self._v = [float(x) for x in position], [float(x) for x in velocity]
        else:
            self._arrays[0][:] = position
            self._arrays[1][:] = velocity

    def set_limits(self, limits: ShaperLimits) -> None:
        """New limits from the next :meth:`step` on; the state (position, velocity) carries over.

        A velocity above a lowered speed limit is brought down to it at the acceleration limit
        (:func:`plan_axis`), so a live change never makes the reference jump.
        """
        self.limits = limits
        self._speeds = limits.speeds
        self._accels = limits.accels
        self._rest = None

    @property
    def moving(self) -> bool:
        velocity = self._v if self._arrays is None else self._arrays[1].tolist()
        return any(v != 0.0 for v in velocity)

    def step(self, target: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(reference at t_j, mean reference over [t_j, t_j+1)) for the target x_d(t_j); advances one period."""
        now, mean = self._period(np.asarray(target, dtype=np.float64).reshape(AXES).tolist())
        return np.array(now), np.array(mean)

    def step_values(self, target: Sequence[float]) -> tuple[list[float], list[float]]:
        """:meth:`step` on Python floats: ``target`` x_d(t_j) as 4 floats, the two references as lists.

        A tuple of 4 is taken as it is (a :meth:`SetpointSchedule.value_tuple
        <wavehil.groundstation.setpoint.SetpointSchedule.value_tuple>` holds finite floats); anything
        else is converted as :meth:`step` converts it.  The lists are the shaper's own: read them,
        do not change them.
        """
        rest = self._rest
        if (
            rest is not None
            and target is rest[0]
            and self._speeds is rest[1]
            and self._accels is rest[2]
            and self.period_s is rest[3]
        ):
            return self._p, rest[4]  # the state is this step's fixed point: its result again
        if type(target) is not tuple or len(target) != AXES:
            target = np.asarray(target, dtype=np.float64).reshape(AXES).tolist()
        return self._period(target)

    def _period(self, goal: Sequence[float]) -> tuple[list[float], list[float]]:
        """One period towards ``goal`` (4 floats): the reference at t_j (the state before) and the mean."""
        arrays = self._arrays
        if arrays is None:
            now = self._p
            velocity = self._v
        else:
            now = arrays[0].tolist()
            velocity = arrays[1].tolist()
        # the per-axis arithmetic on Python floats, into a new position list (``now`` is handed out)
        position = now[:]
        mean = [0.0] * AXES
        T = self.period_s
        isinf, copysign = math.isinf, math.copysign
        # whether every axis stays bit for bit where it is (only a tuple target can be recognised again)
        resting = arrays is None and type(goal) is tuple
        for i in range(AXES):
            speed, accel = self._speeds[i], self._accels[i]
            p, v, g = position[i], velocity[i], goal[i]
            if isinf(accel):
                if isinf(speed):
                    mean[i] = g  # no shaping: x_d held over the period
                    position[i], velocity[i] = g, 0.0
                    resting = resting and p is g and v == 0.0 and copysign(1.0, v) == 1.0
                    continue
                # pure rate limit: velocity jumps
                move = max(-speed * T, min(speed * T, g - p))
                end = p + move
                mean[i] = 0.5 * (p + end) if abs(move) == speed * T else _rate_limited_mean(p, g, speed, T)
                position[i], velocity[i] = end, (0.0 if end == g else math.copysign(speed, move))
                resting = False
                continue
            if v == 0.0 and g == p:  # at rest on the target: no segments (plan_axis), the reference stays there
                mean[i] = (0.0 + g * T) / T  # the general branch's arithmetic for an empty plan
                position[i], velocity[i] = g, 0.0
                resting = resting and p is g and copysign(1.0, v) == 1.0
                continue
            segments = plan_axis(p, v, g, speed if math.isfinite(speed) else math.inf, accel)
            p1, v1, area, done = _advance(p, v, segments, T)
            if done:  # at rest on the target within this period: exactly there
                p1, v1 = g, 0.0
                area += g * (T - sum(length for length, _ in segments))
            mean[i] = area / T
            position[i], velocity[i] = p1, v1
            resting = False
        if arrays is None:
            self._p = position
            self._v = velocity
        else:
            arrays[0][:] = position
            arrays[1][:] = velocity
        # the same target again finds the state unchanged: this result again (step_values)
        self._rest = (goal, self._speeds, self._accels, T, mean) if resting else None
        return now, mean


def _rate_limited_mean(p: float, g: float, speed: float, T: float) -> float:
    """Mean over one period of a reference moving at ``speed`` from p until it reaches g (within the period)."""
    tau = abs(g - p) / speed
    return (p * tau + 0.5 * (g - p) * tau + g * (T - tau)) / T


def arrival_time(limits: ShaperLimits, period_s: float, start: ArrayLike, target: ArrayLike) -> float:
    """Seconds the shaper takes from ``start`` at rest to rest at ``target`` (a whole number of T_N).

    The time the reference needs for a step; a flight-quality figure counts settling from it.
    Raises ValueError for a target no limit lets it reach within a day.
    """
    shaper = ReferenceShaper(limits, period_s, start)
    goal = np.asarray(target, dtype=np.float64).reshape(AXES)
    if np.array_equal(shaper.position, goal):
        return 0.0
    for k in range(1, int(math.ceil(86400.0 / shaper.period_s)) + 1):
        shaper.step(goal)
        if not shaper.moving and np.array_equal(shaper.position, goal):
            return k * shaper.period_s
    raise ValueError(f"the shaper does not reach {goal.tolist()} within a day")
