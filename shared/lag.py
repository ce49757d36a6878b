"""The strictly-output-passive lag compensator H_sop and its discretisations: pure loop math.

The lag of ISIS-11-104 Sec. IX (docs/theory.md §5),

    H_c(s)   = K_P + K_I (s + ω_I)/s = K_a + K_b/s,   K_a = K_P + K_I,  K_b = K_I ω_I,
    H_sop(s) = H_c(s) / (1 + ε_b H_c(s)),

applied as one SISO filter per channel (N, E, D, ψ) and discretised at the network period T_N
by Tustin (docs/theory.md §5.2) or by the IPESH transform (docs/theory.md §5.3).  The ground
station's wave port (:mod:`wavehil.groundstation.compensator`), the non-passive baseline
(:mod:`wavehil.shared.baseline`) and the vehicle's link-loss failsafe all run this one lag.

Everything here is pure: no I/O, no clocks, no module-level state.  ``epsilon_b`` is ε_b,
``period_s`` / ``T_s`` is T_N.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .options import Discretisation, choices

__all__ = [
    "LagGains",
    "lag_continuous",
    "ipesh_transform",
    "lag_tustin",
    "lag_ipesh",
    "lag_coefficients",
    "DiscreteLag",
    "recommended_epsilon",
    "DEFAULT_EPSILON",
    "METHODS",
]

#: Discretisation methods accepted by :func:`lag_coefficients` and the compensators.
METHODS = tuple(choices(Discretisation))

_F64 = np.dtype(np.float64)


# --------------------------------------------------------------------------------------------
# validation helpers (private)
# --------------------------------------------------------------------------------------------


def _finite_float(value: object, name: str) -> float:
    """Return ``value`` as a float, or raise ValueError naming it if it is not a finite real."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def _positive_float(value: object, name: str) -> float:
    out = _finite_float(value, name)
    if out <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return out


def _channel_count(channels: object) -> int:
    if isinstance(channels, bool) or not isinstance(channels, Integral) or channels < 1:
        raise ValueError(f"channels must be a positive integer, got {channels!r}")
    return int(channels)


def _method_name(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return method


def _channel_values(x: ArrayLike, n: int, name: str) -> list[float]:
    """Return ``x`` as a list of ``n`` finite floats, or raise ValueError naming it.

    The fast paths (a float64 ndarray of shape ``(n,)``, a list or tuple of ``n`` Python floats) cost well
    under a microsecond; they are what the simulators pass at every step.  Finiteness is checked
    on the sum (NaN and ±inf propagate through a sum); only a sum that is not finite (a bad
    entry, or an overflow of finite ones) looks at each entry.
    """
    if type(x) is np.ndarray and x.dtype is _F64 and x.shape == (n,):
        vals: list[float] = x.tolist()
    elif isinstance(x, (list, tuple)) and len(x) == n and all(type(v) is float for v in x):  # Python floats
        vals = list(x)
    else:
        arr = np.asarray(x)
        if arr.dtype.kind not in "iuf":
            raise ValueError(f"{name} must be a real numeric vector of shape ({n},), got {x!r}")
        if arr.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
        vals = arr.astype(np.float64).tolist()
    if not math.isfinite(sum(vals)):  # a finite sum ⇒ every entry finite; else find the culprit
        for i, v in enumerate(vals):
            if not math.isfinite(v):
                raise ValueError(f"{name}[{i}] must be finite, got {v!r} in {name}={vals!r}")
    return vals


def _as_matrix(m: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(m)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a real numeric matrix, got {m!r}")
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix (or a scalar), got shape {arr.shape}")
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite, got {out!r}")
    return out


# --------------------------------------------------------------------------------------------
# gains and continuous lag
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LagGains:
    """Gains of the ground-station PI made strictly output passive (docs/theory.md §5.1).

    H_c(s) = K_P + K_I (s + ω_I)/s = K_a + K_b/s and H_sop(s) = H_c(s)/(1 + ε_b H_c(s)).
    H_sop lies in the sector [0, 1/ε_b] and has DC gain 1/ε_b.  This ε_b belongs to the
    compensator; it is unrelated to the vehicle's Lemma-1 ε_b (docs/theory.md §2.4).

    Parameters
    ----------
    kp : float
        K_P, proportional gain, ``>= 0``.
    ki : float
        K_I, gain of the lag term, ``> 0``.
    omega_i : float
        ω_I [rad/s], zero of the lag term, ``> 0``.
    epsilon_b : float
        ε_b, output-passivity index of the compensator, ``> 0``; 1/ε_b is its DC gain.

    Raises
    ------
    ValueError
        If a gain is non-finite or outside the ranges above (the message names it).
    """

    kp: float = 2.0
    ki: float = 4.0
    # 2 rad/s (was 3): the slower integral term keeps a 1 m step within 10 % on a perfect link at the
    # vehicle-matched ε (docs/theory.md §1.8)
    omega_i: float = 2.0
    epsilon_b: float = 0.002

    def __post_init__(self) -> None:
        kp = _finite_float(self.kp, "kp")
        if kp < 0.0:
            raise ValueError(f"kp must be >= 0, got {self.kp!r}")
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "ki", _positive_float(self.ki, "ki"))
        object.__setattr__(self, "omega_i", _positive_float(self.omega_i, "omega_i"))
        object.__setattr__(self, "epsilon_b", _positive_float(self.epsilon_b, "epsilon_b"))

    @property
    def ka(self) -> float:
        """K_a = K_P + K_I, the PI's high-frequency gain."""
        return self.kp + self.ki

    @property
    def kb(self) -> float:
        """K_b = K_I ω_I, the PI's integral gain."""
        return self.ki * self.omega_i

    @property
    def high_frequency_gain(self) -> float:
        """H_sop(∞) = K_a / (1 + ε_b K_a)."""
        return self.ka / (1.0 + self.epsilon_b * self.ka)

    @property
    def dc_gain(self) -> float:
        """H_sop(0) = 1/ε_b."""
        return 1.0 / self.epsilon_b

    @property
    def pole(self) -> float:
        """p = ε_b K_b / (1 + ε_b K_a) [rad/s]; H_sop has its pole at s = −p."""
        return self.epsilon_b * self.kb / (1.0 + self.epsilon_b * self.ka)


def _lag_partial_fractions(gains: LagGains) -> tuple[float, float, float]:
    """H_sop(s) = d + c/(s + p); returns ``(d, c, p)`` (docs/theory.md §5.1)."""
    den = 1.0 + gains.epsilon_b * gains.ka
    d = gains.ka / den
    c = gains.kb / (den * den)  # = (K_b - K_a p)/(1 + ε_b K_a), simplified; always > 0
    return d, c, gains.pole


def lag_continuous(
    gains: LagGains,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """First-order state-space realisation of H_sop(s).

    Parameters
    ----------
    gains : LagGains

    Returns
    -------
    A, B, C, D : ndarray, each of shape (1, 1)
        ``x' = A x + B e``, ``y = C x + D e`` with A = −p, B = 1, C = c, D = d, where
        H_sop(s) = d + c/(s + p) (docs/theory.md §5.1).
    """
    if not isinstance(gains, LagGains):
        raise TypeError(f"gains must be a LagGains, got {type(gains).__name__}")
    d, c, p = _lag_partial_fractions(gains)
    return np.array([[-p]]), np.array([[1.0]]), np.array([[c]]), np.array([[d]])


# --------------------------------------------------------------------------------------------
# discretisation
# --------------------------------------------------------------------------------------------


def ipesh_transform(
    A: ArrayLike, B: ArrayLike, C: ArrayLike, D: ArrayLike, T_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """IPESH transform of a continuous state-space system (docs/theory.md §5.3).

    The discrete system is the exact sampled-data equivalent of the pairing
    u(t) = u_d(k)/√T on [kT, (k+1)T) (passive hold) and
    y_d(k) = (1/√T) ∫_{kT}^{(k+1)T} y dt (passive sampler), so that Σ u_d y_d = ∫ u y.

    Parameters
    ----------
    A, B, C, D : array_like
        Continuous system ``x' = A x + B u``, ``y = C x + D u`` with shapes (n, n), (n, m),
        (p, n), (p, m).  Scalars are read as 1×1 matrices; n = 0 (a static gain) is allowed.
    T_s : float
        Sampling period T [s], ``> 0``.

    Returns
    -------
    Ad, Bd, Cd, Dd : ndarray
        ``Ad = e^{AT}``, ``Bd = Ψ B/√T``, ``Cd = C Ψ/√T``, ``Dd = D + C Λ B/T`` with
        Ψ = ∫₀^T e^{Aσ} dσ and Λ = ∫₀^T ∫₀^τ e^{Aσ} dσ dτ, both read off one augmented
        matrix exponential.

    Raises
    ------
    ValueError
        On non-finite entries, inconsistent shapes or a non-positive ``T_s``.
    """
    T = _positive_float(T_s, "T_s")
    A = _as_matrix(A, "A")
    B = _as_matrix(B, "B")
    C = _as_matrix(C, "C")
    D = _as_matrix(D, "D")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows to match A, got shape {B.shape}")
    if C.shape[1] != n:
        raise ValueError(f"C must have {n} columns to match A, got shape {C.shape}")
    if D.shape != (C.shape[0], B.shape[1]):
        raise ValueError(f"D must have shape {(C.shape[0], B.shape[1])} to match C and B, got shape {D.shape}")
    if n == 0:
        return A.copy(), B.copy(), C.copy(), D.copy()
    # expm([[A, I, 0], [0, 0, I], [0, 0, 0]] T) = [[e^{AT}, Ψ, Λ], [0, I, T I], [0, 0, I]]
    eye = np.eye(n)
    M = np.zeros((3 * n, 3 * n))
    M[:n, :n] = A * T
    M[:n, n : 2 * n] = eye * T
    M[n : 2 * n, 2 * n :] = eye * T
    from scipy.linalg import expm  # here, not at import: scipy.linalg takes longer to load than the loop to start

    E: NDArray[np.float64] = expm(M)
    phi = E[:n, :n]
    psi = E[:n, n : 2 * n]
    lam = E[:n, 2 * n :]
    rt = math.sqrt(T)
    return phi, psi @ B / rt, C @ psi / rt, D + C @ lam @ B / T


def lag_tustin(gains: LagGains, T_s: float) -> tuple[float, float, float]:
    """Tustin (bilinear) discretisation of H_sop, closed form of docs/theory.md §5.2.

    Parameters
    ----------
    gains : LagGains
    T_s : float
        Period T_N [s], ``> 0``.

    Returns
    -------
    b0, b1, a1 : float
        H(z) = (b0 + b1 z⁻¹)/(1 + a1 z⁻¹) = H_sop(s) at s = (2/T)(z − 1)/(z + 1).
    """
    if not isinstance(gains, LagGains):
        raise TypeError(f"gains must be a LagGains, got {type(gains).__name__}")
    T = _positive_float(T_s, "T_s")
    ka, kb, eb = gains.ka, gains.kb, gains.epsilon_b
    den0 = 2.0 * (1.0 + eb * ka) / T + eb * kb
    b0 = (2.0 * ka / T + kb) / den0
    b1 = (kb - 2.0 * ka / T) / den0
    a1 = (eb * kb - 2.0 * (1.0 + eb * ka) / T) / den0
    return b0, b1, a1


def _phi1(x: float) -> float:
    """(1 − e^{−x})/x for x > 0, without cancellation."""
    return -math.expm1(-x) / x


def _phi2(x: float) -> float:
    """(x − 1 + e^{−x})/x² for x > 0, without cancellation (series below 0.1)."""
    if x < 0.1:
        # Σ_{n≥0} (−x)^n/(n+2)!, truncated after n = 10 (error < 1e-19 for x < 0.1)
        acc = 0.0
        for n in range(10, -1, -1):
            acc = acc * (-x) + 1.0 / math.factorial(n + 2)
        return acc
    return (x + math.expm1(-x)) / (x * x)


def lag_ipesh(gains: LagGains, T_s: float) -> tuple[float, float, float]:
    """IPESH-transform discretisation of H_sop, closed form of docs/theory.md §5.3.

    With H_sop(s) = d + c/(s + p), x = pT and β = e^{−x}:
    κ0 = c(pT − 1 + β)/(p²T), κ1 = c(1 − β)²/(p²T), b0 = d + κ0, b1 = −β b0 + κ1, a1 = −β.
    The small-x cancellations are evaluated with expm1 and a series; the result equals
    :func:`ipesh_transform` applied to :func:`lag_continuous`.

    Parameters
    ----------
    gains : LagGains
    T_s : float
        Period T_N [s], ``> 0``.

    Returns
    -------
    b0, b1, a1 : float
        H(z) = (b0 + b1 z⁻¹)/(1 + a1 z⁻¹); the DC gain 1/ε_b is preserved.
    """
    if not isinstance(gains, LagGains):
        raise TypeError(f"gains must be a LagGains, got {type(gains).__name__}")
    T = _positive_float(T_s, "T_s")
    d, c, p = _lag_partial_fractions(gains)
    x = p * T
    beta = math.exp(-x)
    kappa0 = c * T * _phi2(x)
    kappa1 = c * T * _phi1(x) ** 2
    b0 = d + kappa0
    return b0, -beta * b0 + kappa1, -beta


def lag_coefficients(gains: LagGains, T_s: float, method: str = "tustin") -> tuple[float, float, float]:
    """``(b0, b1, a1)`` of H_sop discretised at ``T_s`` by ``method`` ("tustin" or "ipesh")."""
    method = _method_name(method)
    return lag_tustin(gains, T_s) if method == "tustin" else lag_ipesh(gains, T_s)


#: The default wave impedance ε, matched to the vehicle's end of the channel (docs/theory.md §1.8):
#: near its DC impedance 1/P0 (1.06 for N and E), so the echoes of a long round trip are absorbed
#: there instead of ringing, and a little below it, so a lost sample disturbs the vehicle less.
#: Any ε > 0 gives a stable loop (Lemma 2-I of ISIS-11-104).
DEFAULT_EPSILON = 0.7


def recommended_epsilon(gains: LagGains) -> float:
    """The controller-end match ε = K_P + K_I, the compensator's high-frequency gain (the default before #17).

    Any ε > 0 gives a stable loop (Lemma 2-I of ISIS-11-104).  The loop's default is now
    :data:`DEFAULT_EPSILON`, matched to the vehicle's end (docs/theory.md §1.8); this is what an
    unset ε (``LoopConfig(epsilon=None)``) resolves to (docs/theory.md §1.7).  Note that it is the
    PI's K_a, slightly above H_sop's own high-frequency gain K_a/(1 + ε_b K_a).
    """
    if not isinstance(gains, LagGains):
        raise TypeError(f"gains must be a LagGains, got {type(gains).__name__}")
    return gains.ka


# --------------------------------------------------------------------------------------------
# stateful filters
# --------------------------------------------------------------------------------------------


class DiscreteLag:
    """Per-channel first-order discrete filter H(z) = (b0 + b1 z⁻¹)/(1 + a1 z⁻¹).

    Realised in transposed direct form: ``x⁺ = a x + b e``, ``y = c x + d e`` with
    a = −a1, b = b1 − a1 b0, c = 1, d = b0; ``x`` is the per-channel state, zero at start.

    Parameters
    ----------
    coeffs : tuple of float
        ``(b0, b1, a1)``, e.g. from :func:`lag_tustin` or :func:`lag_ipesh`.  Any finite values
        are accepted; stability (|a1| < 1) is the caller's business.
    channels : int
        Number of independent channels (4: N, E, D, ψ).
    """

    __slots__ = ("_coeffs", "_n", "_a", "_b", "_c", "_d", "_x")

    def __init__(self, coeffs: Iterable[float], channels: int = 4) -> None:
        try:
            b0, b1, a1 = coeffs
        except (TypeError, ValueError):
            raise ValueError(f"coeffs must be a triple (b0, b1, a1), got {coeffs!r}") from None
        b0 = _finite_float(b0, "b0")
        b1 = _finite_float(b1, "b1")
        a1 = _finite_float(a1, "a1")
        self._coeffs = (b0, b1, a1)
        self._n = _channel_count(channels)
        self._a = -a1
        self._b = b1 - a1 * b0
        self._c = 1.0
        self._d = b0
        self._x = [0.0] * self._n

    @property
    def coeffs(self) -> tuple[float, float, float]:
        """``(b0, b1, a1)``."""
        return self._coeffs

    @property
    def channels(self) -> int:
        return self._n

    @property
    def a(self) -> float:
        return self._a

    @property
    def b(self) -> float:
        return self._b

    @property
    def c(self) -> float:
        return self._c

    @property
    def d(self) -> float:
        return self._d

    @property
    def state_space(self) -> tuple[float, float, float, float]:
        """``(a, b, c, d)`` with ``x⁺ = a x + b e``, ``y = c x + d e``."""
        return self._a, self._b, self._c, self._d

    @property
    def state(self) -> NDArray[np.float64]:
        """Copy of the per-channel state ``x``, shape (channels,)."""
        return np.array(self._x)

    def output(self, e: ArrayLike) -> NDArray[np.float64]:
        """Output ``y = c x + d e`` for input ``e`` (shape (channels,)) without updating ``x``."""
        ev = _channel_values(e, self._n, "e")
        c, d = self._c, self._d
        return np.array([c * x + d * ei for x, ei in zip(self._x, ev, strict=True)])

    def step(self, e: ArrayLike) -> NDArray[np.float64]:
        """Advance one period with input ``e`` (shape (channels,)); return the output ``y``.

        Raises
        ------
        ValueError
            If ``e`` has the wrong shape or a non-finite entry; the state is then unchanged.
        """
        return np.array(self.step_values(e))

    def step_values(self, e: ArrayLike) -> list[float]:
        """:meth:`step` with the output as a list of Python floats (the baseline's every tick), no array made.

        The same checks (ValueError, the state unchanged), arithmetic and state as :meth:`step`.
        """
        ev = _channel_values(e, self._n, "e")
        a, b, c, d = self._a, self._b, self._c, self._d
        xs = self._x
        y = [c * x + d * ei for x, ei in zip(xs, ev, strict=True)]
        self._x = [a * x + b * ei for x, ei in zip(xs, ev, strict=True)]
        return y

    def reset(self) -> None:
        """Zero the state."""
        self._x = [0.0] * self._n

    def __repr__(self) -> str:
        return f"DiscreteLag(coeffs={self._coeffs!r}, channels={self._n})"
