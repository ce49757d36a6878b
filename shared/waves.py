"""Wave (scattering) transforms of the networked loop.

The vehicle and the ground station never exchange the physical port signals
(``y_p``, ``y_c``); they exchange *wave variables* only (docs/theory.md §1.1). This module
holds the two algebraic transforms of the report, eq. (16) on the plant side
and eq. (17) on the controller side, for a wave impedance ``epsilon`` > 0.

Both functions are elementwise and accept scalars or numpy arrays of any shape
(the two signal arguments must have the same shape). They satisfy, for every
sample (docs/theory.md §1.2):

* plant side      ``y_dc . y_p = (|u_p|^2 - |v_p|^2) / 2``
* controller side ``y_dp . y_c = (|u_c|^2 - |v_c|^2) / 2``

and with zero delay (``u_c = u_p``, ``v_p = v_c``) they give ``y_dc = y_c``
and ``y_dp = y_p`` (docs/theory.md §1.4), so the wave channel is transparent.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["plant_wave", "controller_wave", "check_epsilon"]


def check_epsilon(epsilon: float) -> float:
    """Validate the wave impedance and return it as a float.

    Parameters
    ----------
    epsilon : float
        epsilon, the wave impedance of eqs. (16)/(17). Any finite value
        > 0 gives an L2-stable loop (Lemma 2-I of ISIS-11-104; docs/theory.md §1.7).

    Returns
    -------
    float
        ``epsilon`` converted to ``float``.

    Raises
    ------
    ValueError
        If the impedance is not a finite number > 0.
    """
    try:
        eps = float(epsilon)
    except (TypeError, ValueError):
        raise ValueError(f"epsilon must be a real number, got {epsilon!r}") from None
    if not (eps > 0.0 and math.isfinite(eps)):
        raise ValueError(f"epsilon must be finite and > 0, got {epsilon!r}")
    return eps


def _pair(a: ArrayLike, b: ArrayLike, name_a: str, name_b: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Convert two signals to float arrays of equal shape with finite values."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError(f"{name_a} and {name_b} must be finite, got {name_a}={x!r}, {name_b}={y!r}")
    return x, y


def plant_wave(v_p: ArrayLike, y_p: ArrayLike, epsilon: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Plant-side wave transform, eq. (16).

    Computes ``u_p = -v_p + sqrt(2 eps) y_p`` and
    ``y_dc = -sqrt(2 eps) v_p + eps y_p``.

    Parameters
    ----------
    v_p : array_like
        v_p, the incoming (held) wave at the plant port, eq. (16).
    y_p : array_like
        y_p, the plant output (for the quadrotor the backstepping output
        ``v̄``, docs/theory.md §1.1). Same shape as the incoming wave.
    epsilon : float
        Wave impedance, finite and > 0.

    Returns
    -------
    u_p : numpy.ndarray
        u_p, the plant-side outgoing wave of eq. (16), fed to the passive
        sampler.
    y_dc : numpy.ndarray
        y_dc, the controller effort seen by the plant (``e_p = r_p - y_dc``).

    Raises
    ------
    ValueError
        For a non-positive or non-finite impedance, mismatched shapes or
        non-finite signal values.

    Notes
    -----
    Per sample ``y_dc . y_p = (|u_p|^2 - |v_p|^2)/2`` holds exactly
    (docs/theory.md §1.2): the power leaving the plant into the channel.
    """
    eps = check_epsilon(epsilon)
    v, y = _pair(v_p, y_p, "v_p", "y_p")
    s = math.sqrt(2.0 * eps)
    return s * y - v, eps * y - s * v


def controller_wave(u_c: ArrayLike, y_c: ArrayLike, epsilon: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Controller-side wave transform, eq. (17).

    Computes ``v_c = u_c - sqrt(2/eps) y_c`` and
    ``y_dp = sqrt(2/eps) u_c - y_c / eps``.

    Parameters
    ----------
    u_c : array_like
        u_c, the wave received by the ground station (the receiver output
        on the uplink), eq. (17).
    y_c : array_like
        y_c, the compensator output. Same shape as the received wave.
    epsilon : float
        Wave impedance, finite and > 0.

    Returns
    -------
    v_c : numpy.ndarray
        v_c, the controller-side outgoing wave of eq. (17), sent on the
        downlink.
    y_dp : numpy.ndarray
        y_dp, the plant output as reconstructed at the controller
        (``e_c = r_c + y_dp``).

    Raises
    ------
    ValueError
        For a non-positive or non-finite impedance, mismatched shapes or
        non-finite signal values.

    Notes
    -----
    The compensator has a direct feedthrough, so in the ground station
    ``y_c`` and ``y_dp`` form an algebraic loop; it is solved exactly in
    closed form by the compensator (docs/theory.md §5.4), which then uses this function
    (or the same formulas) for the outgoing wave. Per sample
    ``y_dp . y_c = (|u_c|^2 - |v_c|^2)/2`` (docs/theory.md §1.2).
    """
    eps = check_epsilon(epsilon)
    u, y = _pair(u_c, y_c, "u_c", "y_c")
    s = math.sqrt(2.0 / eps)
    return u - s * y, s * u - y / eps
