"""Non-passive baseline ground station (docs/theory.md §6), for comparison only.

The ground station receives sampled v̄ directly (no wave variables), computes
y_c = H(v̄ − x_d) with the same discrete lag H as the passive loop, and the vehicle applies
ū = −y_c (held).  This is the classical sampled PI-like loop: it is **not passive** once the
network delays or drops samples: ``scenarios/naive_delay_500ms.toml`` shows it diverging at
0.5 s of delay where the wave-variable loop (``scenarios/delay_500ms.toml``) stays bounded.
Never present it as a passive option.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .lag import DiscreteLag, LagGains, _channel_values, _method_name, _positive_float, lag_coefficients

__all__ = ["NaiveCompensator"]


class NaiveCompensator:
    """Baseline compensator y_c = H(v̄ − x_d), one discrete lag per channel; NOT passive.

    Parameters
    ----------
    gains : LagGains
        The same lag gains as the passive loop (H = H_sop discretised at T_N).
    period_s : float
        T_N [s], ``> 0``.
    channels : int
        Number of channels (4: N, E, D, ψ).
    method : {"tustin", "ipesh"}
        Discretisation of the lag.

    Notes
    -----
    The vehicle applies ū = −y_c, held over the period; that is not done here.
    """

    __slots__ = ("_gains", "_period", "_method", "_lag", "_n", "_yc")

    def __init__(self, gains: LagGains, period_s: float, channels: int = 4, method: str = "tustin") -> None:
        if not isinstance(gains, LagGains):
            raise TypeError(f"gains must be a LagGains, got {type(gains).__name__}")
        self._gains = gains
        self._period = _positive_float(period_s, "period_s")
        self._method = _method_name(method)
        self._lag = DiscreteLag(lag_coefficients(gains, self._period, self._method), channels)
        self._n = self._lag.channels
        self._yc: list[float] = [0.0] * self._n

    @property
    def gains(self) -> LagGains:
        return self._gains

    @property
    def period_s(self) -> float:
        return self._period

    @property
    def method(self) -> str:
        return self._method

    @property
    def channels(self) -> int:
        return self._n

    @property
    def coeffs(self) -> tuple[float, float, float]:
        """``(b0, b1, a1)`` of the discrete lag."""
        return self._lag.coeffs

    @property
    def state(self) -> NDArray[np.float64]:
        """Copy of the lag state."""
        return self._lag.state

    @property
    def y_c(self) -> NDArray[np.float64]:
        """Copy of the last output y_c (zeros before the first step)."""
        return np.array(self._yc)

    def step(self, v_bar_sample: ArrayLike, x_d: ArrayLike) -> NDArray[np.float64]:
        """One period: sampled v̄ and setpoint x_d (both shape (channels,)) in, y_c out.

        Raises
        ------
        ValueError
            On a wrong shape or a non-finite entry; the state is then unchanged.
        """
        return np.array(self.step_values(v_bar_sample, x_d))

    def step_values(self, v_bar_sample: ArrayLike, x_d: ArrayLike) -> list[float]:
        """:meth:`step` with y_c as a list of Python floats (the ground node's, every tick), no arrays made.

        The same checks (ValueError, the state unchanged), arithmetic and state as :meth:`step`.
        """
        v = _channel_values(v_bar_sample, self._n, "v_bar_sample")
        xd = _channel_values(x_d, self._n, "x_d")
        y = self._lag.step_values([vi - xi for vi, xi in zip(v, xd, strict=True)])
        self._yc = y
        return y[:]  # the caller's own copy

    def reset(self) -> None:
        """Zero the lag state and the last output."""
        self._lag.reset()
        self._yc = [0.0] * self._n
