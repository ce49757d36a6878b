"""Step-response figures of one run: settling time, overshoot, RMS and ITAE of a step.

Pure functions of a run's history; no I/O.  The settling time is the control engineer's usual one:
the time from a given instant until the position error enters a band around the final setpoint
and stays inside it to the end of the run.  A run that is outside the band at its end has not
settled (None), whatever it did before.

:func:`step_metrics` judges one step the way the flight-quality targets are stated: the overshoot
is measured *along the step's direction* beyond the target (as a length and as a fraction of the
step), and settling is counted from when the shaped reference arrives at the target (the shaper,
not the loop, sets how long a 20 m move takes).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["SETTLING_BAND_M", "YAW_BAND_RAD", "StepMetrics", "settling_time", "step_metrics"]

#: Band of the settling time [m]: the final-error figure the acceptance runs use (5 cm).
SETTLING_BAND_M = 0.05
#: Yaw band of a step's settling [rad] (the final yaw error of the acceptance runs).
YAW_BAND_RAD = 0.02


def settling_time(
    times_s: ArrayLike, errors_m: ArrayLike, since_s: float, band_m: float = SETTLING_BAND_M
) -> float | None:
    """Seconds from ``since_s`` until ``errors_m`` stays within ``band_m`` to the end of the run.

    ``times_s`` ascending sample times, ``errors_m`` the distance to the setpoint in force at each
    time (same length).  Samples before ``since_s`` are ignored.  Returns 0.0 when the error is in
    the band from ``since_s`` on, None when the last sample is outside the band, non-finite, or no
    sample lies at or after ``since_s``.
    """
    t = np.asarray(times_s, dtype=float)
    e = np.asarray(errors_m, dtype=float)
    if t.shape != e.shape or t.ndim != 1:
        raise ValueError(f"times and errors must be 1-D of one length, got {t.shape} and {e.shape}")
    if not (math.isfinite(band_m) and band_m > 0):
        raise ValueError(f"band_m must be a positive number of metres, got {band_m!r}")
    after = t >= since_s
    if not after.any():
        return None
    t, e = t[after], e[after]
    outside = ~(np.isfinite(e) & (e <= band_m))
    if outside[-1]:
        return None
    if not outside.any():
        return 0.0
    last_out = int(np.flatnonzero(outside)[-1])
    return float(t[last_out + 1] - since_s)


@dataclass(frozen=True)
class StepMetrics:
    """One step's figures; see :func:`step_metrics`."""

    size_m: float  # |target − start| in position
    overshoot_m: float  # the furthest beyond the target along the step's direction (>= 0)
    overshoot_fraction: float  # overshoot_m / size_m (0 for a pure yaw step)
    settling_s: float | None  # from the reference's arrival into 5 cm and 0.02 rad, to the end; None: never
    rms_m: float  # RMS distance to the target from the step on
    itae: float  # ∫ (t − t_step)·|e| dt from the step on [m·s²]

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def step_metrics(
    times_s: ArrayLike,
    position: ArrayLike,
    yaw: ArrayLike,
    start: ArrayLike,
    target: ArrayLike,
    step_s: float,
    arrival_s: float,
    band_m: float = SETTLING_BAND_M,
    yaw_band_rad: float = YAW_BAND_RAD,
) -> StepMetrics:
    """Figures of a step from ``start`` to ``target`` (each N, E, D [m], yaw [rad]) given at ``step_s``.

    ``position`` (n, 3) and ``yaw`` (n,) are the vehicle's at ``times_s``; ``arrival_s`` is when the
    shaped reference reaches the target (settling is counted from it; negative if the vehicle was
    already in the band then).  The error of each sample is its distance to the target.
    """
    t = np.asarray(times_s, dtype=float)
    p = np.asarray(position, dtype=float)
    psi = np.asarray(yaw, dtype=float)
    a = np.asarray(start, dtype=float).reshape(4)
    b = np.asarray(target, dtype=float).reshape(4)
    if p.shape != (t.size, 3) or psi.shape != t.shape:
        raise ValueError(f"position must be (n, 3) and yaw (n,) for n = {t.size} times, got {p.shape}, {psi.shape}")
    after = t >= step_s
    if not after.any():
        raise ValueError(f"no sample at or after the step at {step_s:g} s")
    t, p, psi = t[after], p[after], psi[after]
    move = b[:3] - a[:3]
    size = float(np.linalg.norm(move))
    err = np.linalg.norm(p - b[:3], axis=1)
    yaw_err = np.abs(np.remainder(psi - b[3] + math.pi, math.tau) - math.pi)
    if size > 0:
        along = (p - a[:3]) @ (move / size)
        overshoot = max(0.0, float(np.nanmax(along)) - size)
    else:
        overshoot = 0.0
    inside = np.isfinite(err) & (err <= band_m) & (yaw_err <= yaw_band_rad)
    if not inside[-1]:
        settling: float | None = None
    elif inside.all():
        settling = float(t[0] - arrival_s)
    else:
        settling = float(t[int(np.flatnonzero(~inside)[-1]) + 1] - arrival_s)
    dt = np.diff(t, prepend=t[0])
    return StepMetrics(
        size_m=size,
        overshoot_m=overshoot,
        overshoot_fraction=overshoot / size if size > 0 else 0.0,
        settling_s=settling,
        rms_m=float(np.sqrt(np.mean(err**2))),
        itae=float(np.sum((t - step_s) * err * dt)),
    )
