"""Multi-rate passive sampler and passive hold (ISIS-11-104 Fig. 4; docs/theory.md §3).

The vehicle runs at a fast step ``h``; the network at ``T_N = N h``. Per channel:

* The vehicle integrator produces the fast IPES samples
  ``u(i) = (1/sqrt(h)) * integral of u_p over fast step i``. By Cauchy–Schwarz
  ``u(i)^2 <= integral of u_p^2`` over the step.
* :class:`PassiveSampler` filters them with an optional anti-aliasing filter
  ``H_aa`` (``max |H_aa| <= 1``, zero initial state), giving ``u_f``. It then
  applies the passive downsampler ``u_s(j) = (1/sqrt(N)) * sum_{k<N} u_f(jN - k)``.
* :class:`PassiveHold` turns a received wave sample ``v_c(j)`` into the constant
  level ``v_p = v_c(j)/sqrt(T_N)`` over the next hold interval. This is lossless.

For every prefix of blocks this gives (docs/theory.md §3.4)
``sum u_s^2 <= sum u_f^2 <= sum u(i)^2 <= integral u_p^2`` and
``integral v_p^2 = sum v_c^2``. The downsampler step is Cauchy–Schwarz on each
block. The filter step holds because a causal filter with gain at most 1,
started from rest, cannot raise the energy of any prefix. The ratio may change
between blocks, because each block satisfies the inequalities on its own.

A constant wave ``U`` maps to ``u_s = sqrt(T_N) * U``, the same as a slow IPES
(DC consistency). The anti-aliasing filter keeps this after its transient
because it has unity DC gain.
"""

from __future__ import annotations

import math
import operator
import random
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np
from numpy.polynomial import chebyshev as C
from numpy.typing import ArrayLike, NDArray

from .kernels import njit

__all__ = [
    "AA_GAIN_TOLERANCE",
    "PassiveHold",
    "PassiveSampler",
    "aa_peak_gain",
    "default_aa_filter",
    "validate_aa_filter",
]

#: Allowed excess of ``max |H_aa(e^{jw})|`` over 1. This covers the float64
#: rounding of a unity-DC design such as a Butterworth, whose DC gain is only
#: 1 up to a few ulp.
AA_GAIN_TOLERANCE = 1e-9

_GRID_POINTS = 8192


def _positive_int(name: str, value: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be a positive integer, got {value!r}") from None
    if n <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return n


def _positive_float(name: str, value: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}") from None
    if not (x > 0.0 and math.isfinite(x)):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return x


def _autocorr_cheb(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Chebyshev coefficients (in x = cos w) of |C(e^{jw})|^2 for real coefficients c."""
    r: NDArray[np.float64] = np.correlate(c, c, mode="full")[c.size - 1 :]
    cheb = r.copy()
    cheb[1:] *= 2.0
    return cheb


def _gain_at(b: NDArray[np.float64], a: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    zb = np.exp(-1j * np.outer(w, np.arange(b.size)))
    za = np.exp(-1j * np.outer(w, np.arange(a.size)))
    gain: NDArray[np.float64] = np.abs((zb @ b) / (za @ a))
    return gain


def aa_peak_gain(b: ArrayLike, a: ArrayLike) -> float:
    """Return the peak magnitude ``max_w |H(e^{jw})|`` of a real discrete filter.

    Two methods are combined. First, the magnitude is evaluated on a dense
    grid of 8192 frequencies in ``[0, pi]``. Second, every stationary point
    of ``|H|^2`` is found: it is a rational function of ``x = cos w``, so its
    stationary points are the real roots in ``[-1, 1]`` of a polynomial. The
    gain is evaluated directly at those points, so narrow resonances between
    grid points are not missed.

    Parameters
    ----------
    b, a : sequence of float
        Numerator and denominator coefficients in powers of ``z^-1``
        (scipy convention). ``a[0]`` must be non-zero.

    Returns
    -------
    float
        The peak gain. It is meaningful only for a stable filter; see
        :func:`validate_aa_filter`.
    """
    bv = np.asarray(b, dtype=float)
    av = np.asarray(a, dtype=float)
    # the same filter (every vehicle's default one) is checked once per process: a pure function of the
    # coefficients' bits, so the cached peak is the one this call would compute
    key = (bv.tobytes(), av.tobytes(), bv.shape, av.shape)
    peak = _PEAK_CACHE.get(key)
    if peak is None:
        peak = _peak_gain(bv, av)
        if len(_PEAK_CACHE) >= _PEAK_CACHE_SIZE:
            _PEAK_CACHE.clear()
        _PEAK_CACHE[key] = peak
    return peak


#: aa_peak_gain's results by the coefficients' bytes (a few filters per process; cleared when full)
_PEAK_CACHE: dict[tuple[bytes, bytes, tuple[int, ...], tuple[int, ...]], float] = {}
_PEAK_CACHE_SIZE = 64


def _peak_gain(bv: NDArray[np.float64], av: NDArray[np.float64]) -> float:
    """:func:`aa_peak_gain` computed: the grid, then the stationary points of |H|²."""
    w = np.linspace(0.0, math.pi, _GRID_POINTS)
    peak = float(np.max(_gain_at(bv, av, w)))
    nb = C.Chebyshev(_autocorr_cheb(bv))
    na = C.Chebyshev(_autocorr_cheb(av))
    stationary = nb.deriv() * na - nb * na.deriv()
    if np.any(stationary.coef):
        roots = stationary.roots()
        x = roots.real[(np.abs(roots.imag) <= 1e-9) & (np.abs(roots.real) <= 1.0 + 1e-12)]
        if x.size:
            wx = np.arccos(np.clip(x, -1.0, 1.0))
            peak = max(peak, float(np.max(_gain_at(bv, av, wx))))
    return peak


def validate_aa_filter(b: ArrayLike, a: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Check that ``(b, a)`` is an admissible anti-aliasing filter H_aa (docs/theory.md §3.2).

    Admissible means: real, finite coefficients; ``a[0] != 0``; all poles
    strictly inside the unit circle; and a peak gain
    ``max |H_aa(e^{jw})| <= 1 + AA_GAIN_TOLERANCE`` (see :func:`aa_peak_gain`).

    Parameters
    ----------
    b, a : sequence of float
        Numerator and denominator coefficients in powers of ``z^-1``.

    Returns
    -------
    b, a : numpy.ndarray
        The coefficients normalised so that ``a[0] == 1``.

    Raises
    ------
    ValueError
        If any of the conditions above fails. The message names the value.
    """
    try:
        bb = np.array(b, dtype=float)
        aa = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"aa_filter must be two real coefficient sequences (b, a), got b={b!r}, a={a!r}") from None
    if bb.ndim != 1 or aa.ndim != 1 or bb.size == 0 or aa.size == 0:
        raise ValueError(f"aa_filter b and a must be non-empty 1-D sequences, got b={b!r}, a={a!r}")
    if not (np.isfinite(bb).all() and np.isfinite(aa).all()):
        raise ValueError(f"aa_filter coefficients must be finite, got b={b!r}, a={a!r}")
    if aa[0] == 0.0:
        raise ValueError(f"aa_filter a[0] must be non-zero, got a={a!r}")
    bb, aa = bb / aa[0], aa / aa[0]
    if aa.size > 1:
        radius = float(np.max(np.abs(np.roots(aa)))) if np.any(aa[1:]) else 0.0
        if not radius < 1.0:
            raise ValueError(
                f"aa_filter must be stable (poles inside the unit circle), got a={a!r} with pole radius {radius:.6g}"
            )
    peak = aa_peak_gain(bb, aa)
    if peak > 1.0 + AA_GAIN_TOLERANCE:
        raise ValueError(
            f"aa_filter peak gain max|H_aa| must be <= 1 (passivity, docs/theory.md §3.2), "
            f"got {peak:.12g} for b={b!r}, a={a!r}"
        )
    return bb, aa


def default_aa_filter(ratio: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Return the default anti-aliasing filter for a downsampling ratio.

    The default is a 2nd-order Butterworth low-pass, ``scipy.signal.butter(2, 1/ratio)``
    in closed form (bilinear transform of the prewarped analogue prototype; the two agree to
    rounding, tests/test_sampling.py, and this module needs no scipy at import).  Its cutoff
    ``Wn = 1/ratio`` is normalised to the fast Nyquist frequency, so
    the -3 dB point is the network Nyquist frequency ``1/(2 T_N)``: 25 Hz for
    ``T_N = 20 ms`` (docs/theory.md §3.2). A Butterworth magnitude response is
    monotone with unity DC gain, so ``max |H_aa| = 1`` up to rounding, which
    meets the passivity bound, and the sampler stays DC consistent.

    Parameters
    ----------
    ratio : int
        The downsampling ratio ``N >= 1``. For ``N = 1`` there is no
        downsampling and so no aliasing, and the identity filter
        ``((1.0,), (1.0,))`` is returned.

    Returns
    -------
    (b, a) : tuple of tuple of float
        Coefficients in powers of ``z^-1``.
    """
    n = _positive_int("ratio", ratio)
    if n == 1:
        return (1.0,), (1.0,)
    # s-plane prototype 1/(s² + √2 s + 1) at the prewarped cutoff K = tan(π Wn / 2), s = (1 - z⁻¹)/(1 + z⁻¹)/K
    k = math.tan(math.pi / (2.0 * n))
    k2 = k * k
    norm = 1.0 + math.sqrt(2.0) * k + k2
    b0 = k2 / norm
    return (b0, 2.0 * b0, b0), (1.0, 2.0 * (k2 - 1.0) / norm, (1.0 - math.sqrt(2.0) * k + k2) / norm)


_Kernel = TypeVar("_Kernel", bound=Callable[..., object])


# the per-block calls, looked up once (the same functions: the arithmetic is unchanged)
_NDARRAY = np.ndarray
_F64 = np.dtype(np.float64)  # the float64 arrays' own dtype object (an equal one elsewhere: np.asarray, no copy)
_vdot = np.vdot
_empty_like = np.empty_like
_empty = np.empty
_add_reduce = np.add.reduce
_multiply = np.multiply
_isfinite = math.isfinite

#: float64 vectors shorter than this are dotted by OpenBLAS's ddot in its plain loop (``dot += y[i]*x[i]``;
#: longer ones in its SIMD kernel, another summation order)
_SHORT_DOT = 16
#: :func:`sequential_dot_is_numpys` by vector length (decided once per process)
_SEQUENTIAL_DOT: dict[int, bool] = {}


def sequential_dot_is_numpys(n: int) -> bool:
    """Whether ``Σ x_i²`` summed in order from 0.0 in float64 is, bit for bit, ``np.vdot(x, x)`` for length ``n`` here.

    ``np.vdot`` of float64 is ``0.0 +`` the BLAS ``ddot``; OpenBLAS's ddot sums a vector shorter than
    16 in a plain loop, which is this sum unless the library's build contracts it into fused
    multiply-adds.  So it is checked once per length, on probe vectors with mixed signs and magnitudes
    (a fused or reordered sum differs on a large share of them); False for ``n >= 16`` or any
    mismatch, and the callers keep ``np.vdot``.  The energies of the sampler and the hold are then
    the same numbers either way, and the short sums skip numpy's per-call cost (~1.5 us each).
    """
    ok = _SEQUENTIAL_DOT.get(n)
    if ok is None:
        ok = 0 < n < _SHORT_DOT
        if ok:
            rng = random.Random(20240611)  # the stdlib's: numpy.random's first use costs ~20 ms
            for _ in range(128):
                scale = math.exp(rng.uniform(-30.0, 30.0))
                values = [rng.gauss(0.0, 1.0) * scale for _ in range(n)]
                total = 0.0
                for value in values:
                    total += value * value
                if total != float(_vdot(np.array(values), np.array(values))):
                    ok = False
                    break
        _SEQUENTIAL_DOT[n] = ok
    return ok


def _compiled(fn: _Kernel) -> _Kernel:
    """``fn`` compiled by ``numba.njit(cache=True)`` (lazily: wavehil.shared.kernels), its annotations kept."""
    return njit(cache=True)(fn)


@_compiled
def _lfilter_df2t(
    b: NDArray[np.float64],
    a: NDArray[np.float64],
    x: NDArray[np.float64],
    zi: NDArray[np.float64],
    y: NDArray[np.float64],
) -> None:
    """y = H(z)x column-wise, transposed direct form II, state ``zi`` (order, channels) updated in place.

    The same recursion as ``scipy.signal.lfilter(b, a, x, axis=0, zi=zi)`` for a
    normalised ``a`` (a[0] = 1), without its per-call overhead.
    """
    order = b.shape[0] - 1
    n, m = x.shape
    for c in range(m):
        for k in range(n):
            xk = x[k, c]
            yk = b[0] * xk + zi[0, c]
            for i in range(1, order):
                zi[i - 1, c] = b[i] * xk - a[i] * yk + zi[i, c]
            zi[order - 1, c] = b[order] * xk - a[order] * yk
            y[k, c] = yk


@_compiled
def _filter_downsample(
    b: NDArray[np.float64],
    a: NDArray[np.float64],
    x: NDArray[np.float64],
    zi: NDArray[np.float64],
    y: NDArray[np.float64],
    us: NDArray[np.float64],
    scale: float,
) -> float:
    """:func:`_lfilter_df2t` into ``y`` (C-contiguous), then ``us = scale · Σ_k y[k]`` per column; returns ``Σ us²``.

    The same operations in the same order as the sampler's numpy code for a C-contiguous block of
    two or more columns: ``np.add.reduce(y, 0)`` adds each column's rows in order from 0.0 (its
    inner loop runs over the columns), times ``scale``; the energy is summed in order from 0.0, as
    ``np.vdot(us, us)`` does when :func:`sequential_dot_is_numpys` (the caller's condition to use it).
    """
    order = b.shape[0] - 1
    n, m = x.shape
    energy = 0.0
    for c in range(m):
        total = 0.0
        for k in range(n):
            xk = x[k, c]
            yk = b[0] * xk + zi[0, c]
            for i in range(1, order):
                zi[i - 1, c] = b[i] * xk - a[i] * yk + zi[i, c]
            zi[order - 1, c] = b[order] * xk - a[order] * yk
            y[k, c] = yk
            total += yk
        value = total * scale
        us[c] = value
        energy += value * value
    return energy


class PassiveSampler:
    """Multi-rate passive sampler: anti-aliasing filter then passive downsampler.

    This is the plant-side sampler of ISIS-11-104 Fig. 4 (docs/theory.md §3.2).
    The input is the block of ``N`` fast IPES samples
    ``u(i) = (1/sqrt(h)) * integral of u_p dt``, where u_p is the plant-side
    outgoing wave of eq. (16). The vehicle integrator computes these samples.
    The output is one network-rate sample per block,
    ``u_s(j) = (1/sqrt(N)) * sum_{k<N} u_f(jN - k)``.

    Parameters
    ----------
    channels : int
        Number of wave channels ``m`` (4 for the quadrotor).
    fast_period_s : float
        The fast (vehicle) step ``h`` in seconds, > 0.
    ratio : int
        Initial downsampling ratio ``N`` >= 1, so ``T_N = N h``.
    aa_filter : (b, a) or None
        Optional discrete anti-aliasing filter ``H_aa`` at the fast rate,
        applied per channel, stateful across blocks, starting from rest.
        It is checked by :func:`validate_aa_filter` (gain at most 1, stable).
        :func:`default_aa_filter` gives a suitable one.

    Attributes
    ----------
    fast_energy : float
        Sum of ``u(i)^2`` over all channels and all fast samples so far.
    filtered_energy : float
        Sum of ``u_f(i)^2`` (the same as ``fast_energy`` without a filter).
    sent_energy : float
        Sum of ``u_s(j)^2`` over all channels and blocks so far.

    Notes
    -----
    For every prefix of blocks,
    ``sent_energy <= filtered_energy <= fast_energy``. This is exact in real
    arithmetic; in float64 it holds up to rounding, about 1e-15 relative.
    The filter is not redesigned when the ratio changes.
    """

    __slots__ = (
        "_channels",
        "_h",
        "_ratio",
        "_inv_sqrt_n",
        "_b",
        "_a",
        "_zi",
        "_gain",
        "fast_energy",
        "filtered_energy",
        "sent_energy",
        "blocks",
        "_own_sampling",
        "_uf",
        "_us_short",
    )

    def __init__(
        self,
        channels: int,
        fast_period_s: float,
        ratio: int,
        aa_filter: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> None:
        self._channels = _positive_int("channels", channels)
        self._h = _positive_float("fast_period_s", fast_period_s)
        self._ratio = _positive_int("ratio", ratio)
        self._inv_sqrt_n = 1.0 / math.sqrt(self._ratio)
        self._b: NDArray[np.float64] | None = None
        self._a: NDArray[np.float64] | None = None
        self._zi: NDArray[np.float64] | None = None
        self._gain: float | None = None
        # sample_finite_block books the block itself unless a subclass samples its own way
        self._own_sampling = type(self).sample_block is PassiveSampler.sample_block
        # the filter's output block, reused (internal: never returned); its shape follows the ratio
        self._uf: NDArray[np.float64] | None = None
        # the compiled block (filter, downsampler and Σu_s²) for >= 2 channels: see _filter_downsample
        self._us_short = self._channels >= 2 and sequential_dot_is_numpys(self._channels)
        if aa_filter is not None:
            try:
                b, a = aa_filter
            except (TypeError, ValueError):
                raise ValueError(f"aa_filter must be a pair (b, a) or None, got {aa_filter!r}") from None
            self._b, self._a = validate_aa_filter(b, a)
            size = max(self._b.size, self._a.size)
            # equal lengths for the compiled recursion (trailing zeros change nothing)
            self._b = np.pad(self._b, (0, size - self._b.size))
            self._a = np.pad(self._a, (0, size - self._a.size))
            if size == 1:
                self._gain = float(self._b[0])  # static gain |g| <= 1: no state needed
        self.reset()

    def reset(self) -> None:
        """Return the filter to rest and zero the energy bookkeeping."""
        self._zi = None
        if self._b is not None and self._a is not None and self._gain is None:
            order = max(self._b.size, self._a.size) - 1
            self._zi = np.zeros((order, self._channels))
        self.fast_energy = 0.0
        self.filtered_energy = 0.0
        self.sent_energy = 0.0
        self.blocks = 0

    @property
    def channels(self) -> int:
        """Number of channels ``m``."""
        return self._channels

    @property
    def fast_period_s(self) -> float:
        """Fast step ``h`` in seconds."""
        return self._h

    @property
    def ratio(self) -> int:
        """Downsampling ratio ``N`` used for the next block."""
        return self._ratio

    @property
    def network_period_s(self) -> float:
        """Network period ``T_N = N h`` of the next block, in seconds."""
        return self._ratio * self._h

    @property
    def aa_filter(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """The normalised anti-aliasing filter ``(b, a)``, or None."""
        if self._b is None or self._a is None:
            return None
        return tuple(self._b.tolist()), tuple(self._a.tolist())

    def set_ratio(self, ratio: int) -> None:
        """Change ``N`` for the following blocks.

        Call this between blocks only (docs/theory.md §3.4: N changes at block boundaries).
        The filter state carries over unchanged.
        """
        self._ratio = _positive_int("ratio", ratio)
        self._inv_sqrt_n = 1.0 / math.sqrt(self._ratio)

    def sample_finite_block(self, fast: ArrayLike) -> NDArray[np.float64] | None:
        """:meth:`sample_block`, or None (nothing booked, the filter untouched) if a value is not finite.

        For a caller that counts a non-finite block rather than treating it as an error (the vehicle
        node); the finiteness test is the one :meth:`sample_block` makes anyway.
        """
        u = self._block(fast)
        e_fast = float(_vdot(u, u))
        if not _isfinite(e_fast) and not np.isfinite(u).all():  # finite |u|² ⇒ every value finite
            return None
        if not self._own_sampling:
            return self.sample_block(u)  # a subclass's own sampling
        return self._book(u, e_fast)

    def _block(self, fast: ArrayLike) -> NDArray[np.float64]:
        u = fast if type(fast) is _NDARRAY and fast.dtype is _F64 else np.asarray(fast, dtype=float)
        if u.shape != (self._ratio, self._channels):
            raise ValueError(
                f"fast block must have shape (ratio, channels) = {(self._ratio, self._channels)}, got {u.shape}"
            )
        return u

    def sample_block(self, fast: ArrayLike) -> NDArray[np.float64]:
        """Filter and downsample one block of fast IPES samples.

        Parameters
        ----------
        fast : numpy.ndarray, shape (ratio, channels)
            The fast samples ``u(i)`` of the block, oldest first (row ``k``
            is ``u(jN - N + 1 + k)``).

        Returns
        -------
        numpy.ndarray, shape (channels,)
            The network sample ``u_s(j)``.

        Raises
        ------
        ValueError
            If the shape is wrong or a value is not finite.
        """
        u = self._block(fast)
        e_fast = float(_vdot(u, u))
        if not _isfinite(e_fast) and not np.isfinite(u).all():  # finite |u|² ⇒ every value finite
            raise ValueError(f"fast block must be finite, got {u!r}")
        return self._book(u, e_fast)

    def _book(self, u: NDArray[np.float64], e_fast: float) -> NDArray[np.float64]:
        """Filter and downsample the checked block ``u`` whose energy is ``e_fast``; book the energies."""
        if self._zi is not None and self._us_short and u.flags.c_contiguous:
            assert self._b is not None and self._a is not None  # set together in __init__
            uf = self._uf
            if uf is None or uf.shape != u.shape:
                uf = self._uf = _empty(u.shape)
            sampled = _empty(self._channels)
            # _book's numpy arithmetic below for this case, compiled as one kernel (same operations, same order)
            e_sent = _filter_downsample(self._b, self._a, u, self._zi, uf, sampled, self._inv_sqrt_n)
            self.fast_energy += e_fast
            self.filtered_energy += float(_vdot(uf, uf))
            self.sent_energy += e_sent
            self.blocks += 1
            return sampled
        if self._zi is not None:
            assert self._b is not None and self._a is not None  # set together in __init__
            uf = _empty_like(u)
            _lfilter_df2t(self._b, self._a, u, self._zi, uf)  # scipy.signal.lfilter's form, compiled
            e_filt = float(_vdot(uf, uf))
        elif self._gain is not None:
            uf = u * self._gain
            e_filt = float(_vdot(uf, uf))
        else:
            uf = u
            e_filt = e_fast
        us: NDArray[np.float64] = _add_reduce(uf, 0) * self._inv_sqrt_n  # uf.sum(axis=0)
        self.fast_energy += e_fast
        self.filtered_energy += e_filt
        self.sent_energy += float(_vdot(us, us))
        self.blocks += 1
        return us


class PassiveHold:
    """Passive hold: a wave sample becomes a constant level over the hold interval.

    This is the plant-side hold of ISIS-11-104 Fig. 4 (docs/theory.md §3.3). ``hold(v_c)`` returns
    ``v_p = v_c / sqrt(T_N)``, the level of v_p, the held incoming wave at the
    plant port of eq. (16). The vehicle applies it over the next interval of
    length ``T_N``. The energy is then
    ``integral of v_p^2 = (v_c/sqrt(T_N))^2 * T_N = v_c^2``: the hold is lossless.

    Parameters
    ----------
    channels : int
        Number of wave channels ``m``.
    period_s : float
        Hold interval ``T_N`` in seconds, > 0.

    Attributes
    ----------
    received_energy : float
        Sum of ``|v_c|^2`` over all held samples.
    held_energy : float
        Integral of ``|v_p|^2`` over all hold intervals. It assumes each level
        is applied for the period that was in force when :meth:`hold` was
        called. It equals ``received_energy`` up to float rounding.
    """

    __slots__ = ("_channels", "_period", "_inv_sqrt_t", "received_energy", "held_energy", "holds", "_short")

    def __init__(self, channels: int, period_s: float) -> None:
        self._channels = _positive_int("channels", channels)
        # |v_c|² and |v_p|² summed on Python floats, the same numbers as np.vdot (sequential_dot_is_numpys)
        self._short = sequential_dot_is_numpys(self._channels)
        self.set_period(period_s)
        self.received_energy = 0.0
        self.held_energy = 0.0
        self.holds = 0

    @property
    def channels(self) -> int:
        """Number of channels ``m``."""
        return self._channels

    @property
    def period_s(self) -> float:
        """Current hold interval ``T_N`` in seconds."""
        return self._period

    def set_period(self, period_s: float) -> None:
        """Change the hold interval. Call it at a block boundary (docs/theory.md §3.4)."""
        self._period = _positive_float("period_s", period_s)
        self._inv_sqrt_t = 1.0 / math.sqrt(self._period)

    def hold(self, v_c: ArrayLike, out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Convert one received wave sample into the level to hold.

        Parameters
        ----------
        v_c : numpy.ndarray, shape (channels,)
            The wave sample from the downlink receiver.
        out : numpy.ndarray, shape (channels,), float64, optional
            Where to write the level (the caller's hold input); written only once ``v_c`` passed
            the checks.  None: a new array.

        Returns
        -------
        numpy.ndarray, shape (channels,)
            The constant ``v_p = v_c / sqrt(T_N)`` for the next interval (``out`` if given).

        Raises
        ------
        ValueError
            If the shape is wrong or a value is not finite.
        """
        v = v_c if type(v_c) is _NDARRAY and v_c.dtype is _F64 else np.asarray(v_c, dtype=float)
        if v.shape != (self._channels,):
            raise ValueError(f"v_c must have shape ({self._channels},), got {v.shape}")
        if self._short and type(out) is _NDARRAY and out.dtype is _F64:
            return self.hold_floats(v.tolist(), out)
        energy = float(_vdot(v, v))
        if not _isfinite(energy) and not np.isfinite(v).all():  # finite |v|² ⇒ every value finite
            raise ValueError(f"v_c must be finite, got {v!r}")
        vp = v * self._inv_sqrt_t if out is None else _multiply(v, self._inv_sqrt_t, out=out)
        self.received_energy += energy
        self.held_energy += float(_vdot(vp, vp)) * self._period
        self.holds += 1
        return vp

    def hold_floats(self, v_c: list[float], out: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`hold` of a sample given as Python floats (:meth:`Receiver.tick_values`), into ``out``.

        The same checks, numbers and bookkeeping as ``hold(np.array(v_c), out=out)``: the level is
        ``v_c[i] · (1/√T_N)``, the IEEE products numpy forms, and the energies are summed in order
        (``np.vdot``'s sums for this length, :func:`sequential_dot_is_numpys`; numpy's otherwise).
        """
        n = self._channels
        if len(v_c) != n or out.shape != (n,):
            if len(v_c) != n:
                raise ValueError(f"v_c must have shape ({n},), got ({len(v_c)},)")
            raise ValueError(f"out must have shape ({n},), got {out.shape}")
        if not self._short:
            return self.hold(np.array(v_c, dtype=float), out=out)
        inv = self._inv_sqrt_t
        if n == 4:  # the quadrotor's four channels: the sums and products written out
            a, b, c, d = v_c
            energy = a * a + b * b + c * c + d * d
            if not _isfinite(energy) and not all(map(_isfinite, v_c)):  # finite |v|² ⇒ every value finite
                raise ValueError(f"v_c must be finite, got {np.array(v_c)!r}")
            a *= inv
            b *= inv
            c *= inv
            d *= inv
            out[0] = a
            out[1] = b
            out[2] = c
            out[3] = d
            held = a * a + b * b + c * c + d * d
        else:
            energy = 0.0
            for x in v_c:
                energy += x * x
            if not _isfinite(energy) and not all(map(_isfinite, v_c)):
                raise ValueError(f"v_c must be finite, got {np.array(v_c)!r}")
            levels = [x * inv for x in v_c]
            out[:] = levels
            held = 0.0
            for x in levels:
                held += x * x
        self.received_energy += energy
        self.held_energy += held * self._period
        self.holds += 1
        return out
