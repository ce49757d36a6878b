"""Step-response figures of one run: settling time after the last setpoint change.

Pure functions of a run's error history; no I/O.  The settling time is the control engineer's
usual one: the time from the last setpoint change until the position error enters a band around
the final setpoint and stays inside it to the end of the run.  A run that is outside the band at
its end has not settled (None), whatever it did before.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["SETTLING_BAND_M", "settling_time"]

#: Band of the settling time [m]: the final-error figure the acceptance runs use (5 cm).
SETTLING_BAND_M = 0.05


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
