"""Ground-station lag compensator and its wave-variable controller port.

The compensator runs the strictly-output-passive lag (:mod:`wavehil.shared.lag`) of ISIS-11-104 Sec. IX (docs/theory.md §5),

    H_c(s)   = K_P + K_I (s + ω_I)/s = K_a + K_b/s,   K_a = K_P + K_I,  K_b = K_I ω_I,
    H_sop(s) = H_c(s) / (1 + ε_b H_c(s)),

applied as one SISO filter per channel (N, E, D, ψ) and discretised at the network period T_N
by Tustin (docs/theory.md §5.2) or by the IPESH transform (docs/theory.md §5.3).
:class:`WaveCompensator` closes the controller side of the loop of ISIS-11-104 Fig. 3
(docs/theory.md §1.1): it receives the wave u_c, forms e_c = r_c + y_dp, runs the lag to get
y_c and returns the wave v_c, solving the algebraic loop through the wave transform (17) exactly
(docs/theory.md §5.4).

Everything here is pure: no I/O, no clocks, no module-level state.  Symbols of the report are
named once in the docstrings and then used under plain Python names: ``epsilon_b`` (ε_b),
``epsilon`` (ε), ``period_s`` / ``T_s`` (T_N), ``r_c``, ``e_c``, ``y_c``, ``y_dp``, ``u_c``,
``v_c``.
"""

from __future__ import annotations

from math import isfinite

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wavehil.shared.lag import (
    DiscreteLag,
    LagGains,
    _channel_values,
    _method_name,
    _positive_float,
    lag_coefficients,
)
from wavehil.shared.waves import controller_gain

__all__ = ["WaveCompensator"]

_F64 = np.dtype(np.float64)


class WaveCompensator:
    """Controller side of the wave-variable loop (docs/theory.md §1.1, §5.4), one step per period.

    Per channel, with the discrete lag ``x⁺ = a x + b e_c``, ``y_c = c x + d e_c`` and the wave
    transform (17) ``v_c = u_c − √(2/ε) y_c``, ``y_dp = √(2/ε) u_c − y_c/ε``, the summing
    junction ``e_c = r_c + y_dp`` closes an algebraic loop that is solved exactly
    (docs/theory.md §5.4; M = (I + D_c/ε)⁻¹ reduces to ε/(ε + d) per channel):

        y_c  = (c x + d (r_c + √(2/ε) u_c)) · ε/(ε + d)
        y_dp = √(2/ε) u_c − y_c/ε,   e_c = r_c + y_dp,   v_c = u_c − √(2/ε) y_c,
        x⁺   = a x + b e_c.

    The controller port then obeys y_dpᵀ y_c = ½(|u_c|² − |v_c|²) (docs/theory.md §1.2).

    Parameters
    ----------
    gains : LagGains
        Lag gains (K_P, K_I, ω_I, ε_b).
    period_s : float
        T_N, the network/controller period [s], ``> 0``.
    epsilon : float
        ε, the wave impedance, ``> 0`` (see :func:`recommended_epsilon`).
    channels : int
        Number of channels (4: N, E, D, ψ).
    method : {"tustin", "ipesh"}
        Discretisation of H_sop.

    Notes
    -----
    ``supply_energy`` accumulates Σ e_cᵀ y_c and ``output_energy`` Σ |y_c|²; from the zero
    state a strictly output passive lag keeps ``supply_energy >= epsilon_b * output_energy``
    (a passivity monitor can check this).  Plain float arithmetic per channel is used because
    it is several times faster than numpy for four channels; the transform (17) itself is
    :mod:`wavehil.shared.waves`' per-channel primitives written out (the same operations as
    :func:`wavehil.shared.waves.controller_wave` applies to arrays, held to it by a test).
    """

    __slots__ = (
        "_gains", "_period", "_eps", "_n", "_method", "_coeffs",
        "_a", "_b", "_c", "_d", "_s", "_inv_eps", "_g",
        "_x", "_yc", "_ydp", "_ec", "_supply", "_out_energy", "_steps",
    )  # fmt: skip
    _x: list[float]
    _yc: list[float]
    _ydp: list[float]
    _ec: list[float]
    _supply: float
    _out_energy: float
    _steps: int

    def __init__(
        self,
        gains: LagGains,
        period_s: float,
        epsilon: float,
        channels: int = 4,
        method: str = "tustin",
    ) -> None:
        if not isinstance(gains, LagGains):
            raise TypeError(f"gains must be a LagGains, got {type(gains).__name__}")
        self._gains = gains
        self._period = _positive_float(period_s, "period_s")
        self._eps = _positive_float(epsilon, "epsilon")
        self._method = _method_name(method)
        lag = DiscreteLag(lag_coefficients(gains, self._period, self._method), channels)
        self._n = lag.channels
        self._coeffs = lag.coeffs
        self._a, self._b, self._c, self._d = lag.state_space
        if not self._eps + self._d > 0.0:  # d > 0 for H_sop; kept as a guard for well-posedness
            raise ValueError(f"epsilon + d must be > 0 (epsilon={self._eps!r}, d={self._d!r})")
        self._s = controller_gain(self._eps)
        self._inv_eps = 1.0 / self._eps
        self._g = self._eps / (self._eps + self._d)
        self.reset()

    # ---- configuration -------------------------------------------------------------------
    @property
    def gains(self) -> LagGains:
        return self._gains

    @property
    def period_s(self) -> float:
        return self._period

    @property
    def epsilon(self) -> float:
        return self._eps

    @property
    def channels(self) -> int:
        return self._n

    @property
    def method(self) -> str:
        return self._method

    @property
    def coeffs(self) -> tuple[float, float, float]:
        """``(b0, b1, a1)`` of the discrete lag."""
        return self._coeffs

    @property
    def state_space(self) -> tuple[float, float, float, float]:
        """``(a, b, c, d)`` of the discrete lag (see :class:`DiscreteLag`)."""
        return self._a, self._b, self._c, self._d

    # ---- signals -------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """Copy of the lag state ``x`` (shape (channels,))."""
        return np.array(self._x)

    @property
    def y_c(self) -> np.ndarray:
        """Copy of the last controller output y_c (zeros before the first step)."""
        return np.array(self._yc)

    @property
    def y_dp(self) -> np.ndarray:
        """Copy of the last wave-transform output y_dp."""
        return np.array(self._ydp)

    @property
    def e_c(self) -> np.ndarray:
        """Copy of the last controller input e_c = r_c + y_dp."""
        return np.array(self._ec)

    @property
    def supply_energy(self) -> float:
        """Σ over steps and channels of e_c · y_c since the last reset."""
        return self._supply

    @property
    def output_energy(self) -> float:
        """Σ over steps and channels of y_c² since the last reset."""
        return self._out_energy

    @property
    def steps(self) -> int:
        """Number of completed steps since the last reset."""
        return self._steps

    # ---- stepping ------------------------------------------------------------------------
    def step(self, u_c: ArrayLike, r_c: ArrayLike) -> NDArray[np.float64]:
        """One controller period: received wave ``u_c`` and reference ``r_c`` in, ``v_c`` out.

        Parameters
        ----------
        u_c : array_like, shape (channels,)
            Wave sample from the vehicle after the receiver (0 when nothing usable arrived).
        r_c : array_like, shape (channels,)
            Reference, e.g. :func:`wavehil.groundstation.setpoint.ipes_reference`.

        Returns
        -------
        ndarray, shape (channels,)
            The wave v_c to send to the vehicle.

        Raises
        ------
        ValueError
            On a wrong shape or a non-finite entry; nothing (state, energies, last signals)
            is changed, so the caller can count the fault and carry on.
        """
        n = self._n
        return np.array(self._step(_channel_values(u_c, n, "u_c"), _channel_values(r_c, n, "r_c")))

    def step_values(self, u_c: list[float] | ArrayLike, r_c: list[float] | ArrayLike) -> list[float]:
        """:meth:`step` for a caller holding Python floats (the ground node, every tick): lists in, a list out.

        ``u_c`` and ``r_c`` are lists of ``channels`` Python floats, or float64 arrays of that shape
        (anything else goes through :meth:`step`'s conversion); the arithmetic and the checks are
        :meth:`step`'s (ValueError on a wrong length or a non-finite entry, nothing changed),
        without the arrays.
        """
        n = self._n
        if type(u_c) is list and type(r_c) is list and n == 4 and len(u_c) == 4 and len(r_c) == 4:
            # the node's every tick (the receiver's list, the node's list): the step itself judges finiteness
            try:
                return self._step4(u_c, r_c, False)
            except (TypeError, OverflowError):  # not numbers, or an int beyond the float range: the checks below
                pass
        # the receiver's float64 array (or a list of another length or a tuple) and the node's list of floats
        uv = u_c.tolist() if type(u_c) is np.ndarray and u_c.dtype is _F64 and u_c.shape == (n,) else u_c
        if isinstance(uv, list) and isinstance(r_c, list) and len(uv) == n and len(r_c) == n:
            try:
                if isfinite(sum(uv, sum(r_c))):  # a finite sum ⇒ every entry finite
                    return self._step(uv, r_c)
            except (TypeError, OverflowError):  # not numbers, or an int beyond the float range
                pass
        # anything else, or a sum that is not finite: step's conversion and checks (and their ValueError)
        return self._step(_channel_values(u_c, n, "u_c"), _channel_values(r_c, n, "r_c"))

    def _step(self, uv: list[float], rv: list[float]) -> list[float]:
        """One period on checked inputs (lists of ``channels`` finite floats); returns v_c.

        The transform (17) is written out here, operand for operand the per-channel primitives'
        (``controller_effort``: √(2/ε)·u_c − y_c·(1/ε); ``controller_outgoing``: u_c − √(2/ε)·y_c):
        one call each per channel cost a third of this step.  The loop's four channels are
        unrolled (the general loop's operations and sums, in its order; a few µs per tick less).
        tests/test_waves_in_production.py holds the results to
        :func:`wavehil.shared.waves.controller_wave`'s, and tests/test_compensator.py the unrolled
        step to the loop, bit for bit.
        """
        if self._n == 4:  # the loop's four channels (N, E, D, ψ), unrolled
            return self._step4(uv, rv, True)
        a, b, c, d = self._a, self._b, self._c, self._d
        s, inv_eps, g = self._s, self._inv_eps, self._g
        xn: list[float] = []
        yc: list[float] = []
        ydp: list[float] = []
        ec: list[float] = []
        vc: list[float] = []
        supply = 0.0
        out_e = 0.0
        for x, u, r in zip(self._x, uv, rv, strict=True):
            y = (c * x + d * (r + s * u)) * g  # the algebraic loop, solved exactly
            yd = s * u - y * inv_eps  # y_dp of (17)
            e = r + yd
            xn.append(a * x + b * e)
            yc.append(y)
            ydp.append(yd)
            ec.append(e)
            vc.append(u - s * y)  # v_c of (17)
            supply += e * y
            out_e += y * y
        self._x = xn
        self._yc = yc
        self._ydp = ydp
        self._ec = ec
        self._supply += supply
        self._out_energy += out_e
        self._steps += 1
        return vc

    def _step4(self, uv: list[float], rv: list[float], checked: bool) -> list[float]:
        """:meth:`_step` for four channels, unrolled: the general loop's operations and sums, channel by channel.

        ``checked`` False: ``uv`` and ``rv`` are lists of four numbers not yet known to be finite.  The
        step is computed first and committed only if Σ y_c² is finite, which it is not if an entry
        (or the state) is not: y_c = (c x + d (r_c + √(2/ε) u_c)) · ε/(ε + d) with d, ε > 0 carries
        a NaN or ±inf of u_c or r_c.  Otherwise the entries are checked one by one as :meth:`step`
        checks them (ValueError naming the first bad one, nothing changed), and finite ones (an
        overflow) are committed as :meth:`step` commits them.
        """
        a, b, c, d = self._a, self._b, self._c, self._d
        s, inv_eps, g = self._s, self._inv_eps, self._g
        x0, x1, x2, x3 = self._x
        u0, u1, u2, u3 = uv
        r0, r1, r2, r3 = rv
        y0 = (c * x0 + d * (r0 + s * u0)) * g
        y1 = (c * x1 + d * (r1 + s * u1)) * g
        y2 = (c * x2 + d * (r2 + s * u2)) * g
        y3 = (c * x3 + d * (r3 + s * u3)) * g
        out_e = (((0.0 + y0 * y0) + y1 * y1) + y2 * y2) + y3 * y3
        if not checked and out_e - out_e != 0.0:  # Σ y_c² is NaN or ±inf: a bad entry, or an overflow
            _channel_values(uv, 4, "u_c")
            _channel_values(rv, 4, "r_c")
        d0, d1, d2, d3 = s * u0 - y0 * inv_eps, s * u1 - y1 * inv_eps, s * u2 - y2 * inv_eps, s * u3 - y3 * inv_eps
        e0, e1, e2, e3 = r0 + d0, r1 + d1, r2 + d2, r3 + d3
        self._x = [a * x0 + b * e0, a * x1 + b * e1, a * x2 + b * e2, a * x3 + b * e3]
        self._yc = [y0, y1, y2, y3]
        self._ydp = [d0, d1, d2, d3]
        self._ec = [e0, e1, e2, e3]
        self._supply += (((0.0 + e0 * y0) + e1 * y1) + e2 * y2) + e3 * y3
        self._out_energy += out_e
        self._steps += 1
        return [u0 - s * y0, u1 - s * y1, u2 - s * y2, u3 - s * y3]

    def reset(self) -> None:
        """Zero the state, the last signals and the energy counters."""
        n = self._n
        self._x = [0.0] * n
        self._yc = [0.0] * n
        self._ydp = [0.0] * n
        self._ec = [0.0] * n
        self._supply = 0.0
        self._out_energy = 0.0
        self._steps = 0

    def __repr__(self) -> str:
        return (
            f"WaveCompensator(gains={self._gains!r}, period_s={self._period!r}, "
            f"epsilon={self._eps!r}, channels={self._n}, method={self._method!r})"
        )
