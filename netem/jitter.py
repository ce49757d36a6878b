"""Jitter distributions and their correlation calibration for the netem model.

Every jitter draw is produced from a standard-normal variable ``z`` (the
"Gaussian copula"): an AR(1) chain on ``z`` gives correlated draws whose
*marginal* distribution is exactly the requested one, because each ``z`` is
exactly N(0, 1) whatever the correlation. ``z`` is mapped to a unit-scale
jitter value ``T(z)`` and the delay is ``delay_ms + jitter_ms * T(z)``,
clipped at 0.

Unit-scale shapes (``Phi`` is the standard normal CDF, ``U = Phi(-z)`` is a
uniform variable on (0, 1) that is small when ``z`` is large)

``uniform``
    ``T = 2 Phi(z) - 1 = erf(z / sqrt(2))``: uniform on (-1, 1), so the delay is
    uniform on ``delay_ms ± jitter_ms`` (netem's default when no distribution
    table is given); standard deviation ``jitter_ms / sqrt(3)``.
``normal``
    ``T = z``: standard deviation ``jitter_ms``.
``pareto``
    ``T = (U**(-1/3) - 1.5) / sqrt(3/4)``: a Pareto variable with shape
    ``a = 3`` and scale 1 (mean 3/2, variance 3/4), centred and standardised.
    Mean 0, standard deviation 1, minimum ``-1/sqrt(3) = -0.577``, long upper
    tail (no upper clipping). netem's ``pareto.dist`` table has the same shape
    but scales it as ``(4/3)(U**(-1/3) - 1.5)``, i.e. with standard deviation
    ``2/sqrt(3) = 1.155`` sigma, and clips it at +4 sigma.
``paretonormal``
    ``T = (z/4 + U**(-1/3) - 1.5) / PARETONORMAL_SCALE``: netem's
    ``paretonormal.dist`` ("0.25 * normal + 0.75 * pareto" built from the *same*
    quantile level, i.e. the comonotone mix ``(Phi^-1(u) + 3 * P(u)) / 4`` with
    ``P`` the netem Pareto quantile above), standardised to mean 0 and
    standard deviation 1. ``PARETONORMAL_SCALE = sqrt(1/16 + 3/4 +
    E[z U**(-1/3)] / 2) = 1.0517772...`` (computed numerically at import).
    Minimum is unbounded below only through the light normal part.

Correlation
    ``jitter_corr = rho`` is the lag-1 Pearson autocorrelation of successive
    jitter values ``T`` (hence of delays, as long as the clipping at 0 is
    negligible and the profile is constant). The Gaussian AR(1) coefficient
    ``rho_g`` is calibrated so that ``corr(T(z_n), T(z_{n+1})) = rho``:

    * ``normal``: ``rho_g = rho``;
    * ``uniform``: ``rho = (6/pi) asin(rho_g / 2)``, so ``rho_g = 2 sin(pi rho / 6)``;
    * ``pareto``/``paretonormal``: ``corr = sum_k a_k**2 rho_g**k`` with
      ``a_k = E[T(z) He_k(z)] / sqrt(k!)`` the (probabilists') Hermite
      coefficients of ``T`` (Mehler's formula), computed once by quadrature
      and inverted by bisection.

    Higher lags are ``corr_k = sum a_j**2 rho_g**(j k)`` (exactly
    ``rho**k`` for normal jitter, approximately so for the others).
"""

from __future__ import annotations

import math

import numpy as np

from wavehil.shared.options import JitterDist, choices

__all__ = [
    "JITTER_DISTS",
    "PARETO_SHAPE",
    "PARETONORMAL_SCALE",
    "standard_jitter",
    "gaussian_corr",
    "lag1_corr",
]

#: Accepted values of ``LinkProfile.jitter_dist``: wavehil.shared.options.JitterDist's values
#: (index = the kernels' internal code).
JITTER_DISTS: tuple[str, ...] = tuple(choices(JitterDist))

#: Shape parameter ``a`` of the Pareto part (as netem's tables).
PARETO_SHAPE = 3.0

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_PARETO_MEAN = PARETO_SHAPE / (PARETO_SHAPE - 1.0)  # 1.5
_PARETO_STD = math.sqrt(PARETO_SHAPE / ((PARETO_SHAPE - 1.0) ** 2 * (PARETO_SHAPE - 2.0)))  # sqrt(3/4)
_NEG_INV_A = -1.0 / PARETO_SHAPE
_TINY = 1e-300  # keeps U > 0 (U underflows only for z > 38, probability ~1e-316)

# Quadrature grid for the import-time constants: trapezoid rule on [-20, 20]
# with the N(0, 1) weight. The integrands are analytic and decay at least like
# exp(-z**2 / 12), so the rule is accurate to ~1e-12 (checked in the tests).
_QUAD_Z = np.linspace(-20.0, 20.0, 4001)
_QUAD_W = np.exp(-0.5 * _QUAD_Z**2) / math.sqrt(2.0 * math.pi) * (_QUAD_Z[1] - _QUAD_Z[0])
_QUAD_U = np.maximum(np.array([0.5 * math.erfc(v * _INV_SQRT2) for v in _QUAD_Z.tolist()]), _TINY)  # Phi(-z)
_QUAD_P = _QUAD_U**_NEG_INV_A  # U**(-1/a): Pareto(a, 1), comonotone with z

#: Standard deviation of ``z/4 + U**(-1/3)`` (``z`` and ``U = Phi(-z)`` comonotone).
PARETONORMAL_SCALE: float = math.sqrt(1.0 / 16.0 + _PARETO_STD**2 + 0.5 * float(np.sum(_QUAD_Z * _QUAD_P * _QUAD_W)))

_N_HERMITE = 80  # a_k**2 decays like 2**-k for these shapes: tail < 1e-20


def _hermite_sq(values: np.ndarray) -> tuple[float, ...]:
    """Squared normalised Hermite coefficients ``a_k**2``, k = 1.._N_HERMITE."""
    out = []
    h_prev = np.zeros_like(_QUAD_Z)
    h_k = np.ones_like(_QUAD_Z)
    for k in range(_N_HERMITE + 1):
        if k >= 1:
            out.append(float(np.sum(values * h_k * _QUAD_W)) ** 2)
        h_prev, h_k = h_k, (_QUAD_Z * h_k - math.sqrt(k) * h_prev) / math.sqrt(k + 1)
    return tuple(out)


_HERMITE_SQ: dict[str, tuple[float, ...]] = {
    "pareto": _hermite_sq((_QUAD_P - _PARETO_MEAN) / _PARETO_STD),
    "paretonormal": _hermite_sq((0.25 * _QUAD_Z + _QUAD_P - _PARETO_MEAN) / PARETONORMAL_SCALE),
}
del _QUAD_U, _QUAD_P


def standard_jitter(dist: str, z: float) -> float:
    """Unit-scale jitter value ``T(z)`` for a standard-normal input ``z``.

    Parameters
    ----------
    dist : str
        One of :data:`JITTER_DISTS`.
    z : float
        Standard-normal variate.

    Returns
    -------
    float
        ``T(z)`` as defined in the module docstring (uniform: in (-1, 1);
        the others: mean 0, standard deviation 1). The link uses an inlined
        copy of these formulas for speed; the tests check both agree.
    """
    if dist == "normal":
        return z
    if dist == "uniform":
        return math.erf(z * _INV_SQRT2)
    if dist == "pareto":
        u = max(0.5 * math.erfc(z * _INV_SQRT2), _TINY)
        return (u**_NEG_INV_A - _PARETO_MEAN) / _PARETO_STD
    if dist == "paretonormal":
        u = max(0.5 * math.erfc(z * _INV_SQRT2), _TINY)
        return (0.25 * z + u**_NEG_INV_A - _PARETO_MEAN) / PARETONORMAL_SCALE
    raise ValueError(f"jitter_dist must be one of {', '.join(map(repr, JITTER_DISTS))}, got {dist!r}")


def lag1_corr(dist: str, rho_g: float) -> float:
    """Pearson correlation of ``T(z1)`` and ``T(z2)`` when ``corr(z1, z2) = rho_g``.

    Parameters
    ----------
    dist : str
        One of :data:`JITTER_DISTS`.
    rho_g : float
        Correlation of the underlying standard normals, in [0, 1].

    Returns
    -------
    float
        The resulting correlation of the jitter values.
    """
    if dist == "normal":
        return rho_g
    if dist == "uniform":
        return 6.0 / math.pi * math.asin(rho_g / 2.0)
    if dist not in _HERMITE_SQ:
        raise ValueError(f"jitter_dist must be one of {', '.join(map(repr, JITTER_DISTS))}, got {dist!r}")
    acc = 0.0
    for c in reversed(_HERMITE_SQ[dist]):  # Horner: sum_k c_k rho**k, k >= 1
        acc = (acc + c) * rho_g
    return acc


def gaussian_corr(dist: str, corr: float) -> float:
    """AR(1) coefficient of the Gaussian chain giving jitter lag-1 correlation ``corr``.

    Parameters
    ----------
    dist : str
        One of :data:`JITTER_DISTS`.
    corr : float
        Requested lag-1 Pearson autocorrelation of the jitter values, in [0, 1).

    Returns
    -------
    float
        ``rho_g`` in [0, 1) with ``lag1_corr(dist, rho_g) == corr`` (to ~1e-12).
    """
    if not 0.0 <= corr < 1.0:
        raise ValueError(f"jitter_corr must be in [0, 1), got {corr!r}")
    if corr == 0.0 or dist == "normal":
        return float(corr)
    if dist == "uniform":
        return 2.0 * math.sin(math.pi * corr / 6.0)
    lo, hi = 0.0, 1.0
    for _ in range(200):  # lag1_corr is increasing in rho_g (all coefficients >= 0)
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if lag1_corr(dist, mid) < corr:
            lo = mid
        else:
            hi = mid
    return min(0.5 * (lo + hi), math.nextafter(1.0, 0.0))
