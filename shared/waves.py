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

The per-channel formulas are written once, as scalar primitives that production calls
directly: the vehicle's numba kernels (:mod:`wavehil.vehicle.quadrotor`) call the compiled
plant-side ones (``plant_*_jit``), the ground station's :class:`~wavehil.groundstation.compensator.WaveCompensator`
the controller-side ones, and :func:`plant_wave` / :func:`controller_wave` apply the same
primitives to whole arrays.  The gains are passed in precomputed (``plant_gain(eps)`` =
sqrt(2 eps), ``controller_gain(eps)`` = sqrt(2/eps) and ``1/eps``) so a kernel computes them
once per call, not once per channel.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .kernels import njit

__all__ = [
    "check_epsilon",
    "controller_effort",
    "controller_gain",
    "controller_outgoing",
    "controller_wave",
    "plant_effort",
    "plant_effort_jit",
    "plant_gain",
    "plant_gain_jit",
    "plant_outgoing",
    "plant_outgoing_jit",
    "plant_wave",
]


# ---- per-channel primitives ----------------------------------------------------------------
# Plain functions of floats (or of numpy arrays, elementwise).  The plant-side ones also exist
# numba-compiled (``*_jit``, the same Python source) so the vehicle's kernels can call them; a
# compiled call from a kernel is inlined by LLVM.  The controller side runs in plain Python
# (WaveCompensator).  The operand order of every expression is part of the contract: production
# results are bit-identical to the inline code these replaced.

#: a wave value: one float, or a numpy array of them (elementwise)
_Value = TypeVar("_Value", float, NDArray[np.float64])


def plant_gain(epsilon: float) -> float:
    """sqrt(2 eps), the gain of transform (16) for the impedance ``epsilon`` (unchecked)."""
    return math.sqrt(2.0 * epsilon)


def plant_outgoing(v_p: _Value, y_p: _Value, gain: float) -> _Value:
    """u_p = -v_p + sqrt(2 eps) y_p, the plant's outgoing wave of (16); ``gain`` = plant_gain(eps)."""
    return -v_p + gain * y_p


def plant_effort(v_p: _Value, y_p: _Value, gain: float, epsilon: float) -> _Value:
    """y_dc = -sqrt(2 eps) v_p + eps y_p, the controller effort seen by the plant, (16)."""
    return -gain * v_p + epsilon * y_p


# numba's dispatchers are untyped to mypy: the compiled functions keep the scalar signatures
_kernel = njit(cache=True, error_model="numpy")
plant_gain_jit = cast(Callable[[float], float], _kernel(plant_gain))
plant_outgoing_jit = cast(Callable[[float, float, float], float], _kernel(plant_outgoing))
plant_effort_jit = cast(Callable[[float, float, float, float], float], _kernel(plant_effort))


def controller_gain(epsilon: float) -> float:
    """sqrt(2/eps), the gain of transform (17) for the impedance ``epsilon`` (unchecked)."""
    return math.sqrt(2.0 / epsilon)


def controller_outgoing(u_c: _Value, y_c: _Value, gain: float) -> _Value:
    """v_c = u_c - sqrt(2/eps) y_c, the controller's outgoing wave of (17); ``gain`` = controller_gain(eps)."""
    return u_c - gain * y_c


def controller_effort(u_c: _Value, y_c: _Value, gain: float, inv_epsilon: float) -> _Value:
    """y_dp = sqrt(2/eps) u_c - y_c/eps, the plant output seen by the controller, (17).

    ``inv_epsilon`` is ``1.0 / eps`` computed once by the caller (a product, not a division,
    per sample).
    """
    return gain * u_c - y_c * inv_epsilon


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
    s = plant_gain(eps)
    return plant_outgoing(v, y, s), plant_effort(v, y, s, eps)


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
    closed form by the compensator (docs/theory.md §5.4), which then uses the same
    primitives (:func:`controller_outgoing`, :func:`controller_effort`) per channel. Per sample
    ``y_dp . y_c = (|u_c|^2 - |v_c|^2)/2`` (docs/theory.md §1.2).
    """
    eps = check_epsilon(epsilon)
    u, y = _pair(u_c, y_c, "u_c", "y_c")
    s = controller_gain(eps)
    return controller_outgoing(u, y, s), controller_effort(u, y, s, 1.0 / eps)
