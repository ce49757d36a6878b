"""Tests for wavehil.shared.waves: the wave transforms (16)/(17) (ISIS-11-104 Sec. IX; docs/theory.md §1.2)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wavehil.shared.waves import controller_wave, plant_wave

M = 4
finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
vec = arrays(np.float64, (M,), elements=finite)
eps_st = st.floats(min_value=1e-3, max_value=1e3)


def _tol(scale: float, eps: float) -> float:
    # float64 rounding: each product/sum costs ~1.1e-16 relative to the largest term; the terms
    # involve eps, sqrt(2 eps) and 1/eps, so the absolute error is bounded by a small multiple of
    # 1e-16 * scale * max(eps, 1/eps). 1e-13 leaves ~1000x margin and is still far below any real bug.
    return 1e-13 * max(1.0, scale) * max(eps, 1.0 / eps)


@settings(max_examples=200, deadline=None)
@given(v_p=vec, y_p=vec, eps=eps_st)
def test_plant_identity(v_p, y_p, eps):
    u_p, y_dc = plant_wave(v_p, y_p, eps)
    lhs = float(y_dc @ y_p)
    rhs = 0.5 * (u_p @ u_p - v_p @ v_p)
    scale = float(u_p @ u_p + v_p @ v_p + abs(y_dc) @ abs(y_p))
    assert abs(lhs - rhs) <= _tol(scale, eps)


@settings(max_examples=200, deadline=None)
@given(u_c=vec, y_c=vec, eps=eps_st)
def test_controller_identity(u_c, y_c, eps):
    v_c, y_dp = controller_wave(u_c, y_c, eps)
    lhs = float(y_dp @ y_c)
    rhs = 0.5 * (u_c @ u_c - v_c @ v_c)
    scale = float(u_c @ u_c + v_c @ v_c + abs(y_dp) @ abs(y_c))
    assert abs(lhs - rhs) <= _tol(scale, eps)


@settings(max_examples=200, deadline=None)
@given(y_p=vec, y_c=vec, eps=eps_st)
def test_zero_delay_transparency(y_p, y_c, eps):
    # Solve the zero-delay loop u_c = u_p, v_p = v_c by hand (independently of the module):
    #   v_c = u_p - sqrt(2/eps) y_c and u_p = -v_c + sqrt(2 eps) y_p
    #   => v_c = (sqrt(2 eps) y_p - sqrt(2/eps) y_c) / 2.
    v_c = 0.5 * (math.sqrt(2 * eps) * y_p - math.sqrt(2 / eps) * y_c)
    u_p, y_dc = plant_wave(v_c, y_p, eps)  # v_p = v_c
    v_c2, y_dp = controller_wave(u_p, y_c, eps)  # u_c = u_p
    scale = float(np.max(np.abs(y_p)) + np.max(np.abs(y_c)))
    tol = _tol(scale, eps)
    assert np.max(np.abs(v_c2 - v_c)) <= tol  # the loop is consistent
    assert np.max(np.abs(y_dc - y_c)) <= tol  # plant sees the controller output
    assert np.max(np.abs(y_dp - y_p)) <= tol  # controller sees the plant output


def test_formulas_exact_values():
    # eps = 2: sqrt(2 eps) = 2, sqrt(2/eps) = 1; all values are exactly representable.
    u_p, y_dc = plant_wave(np.array([1.0, -2.0]), np.array([3.0, 0.5]), 2.0)
    np.testing.assert_array_equal(u_p, [-1.0 + 6.0, 2.0 + 1.0])
    np.testing.assert_array_equal(y_dc, [-2.0 + 6.0, 4.0 + 1.0])
    v_c, y_dp = controller_wave(np.array([1.0, -2.0]), np.array([3.0, 0.5]), 2.0)
    np.testing.assert_array_equal(v_c, [1.0 - 3.0, -2.0 - 0.5])
    np.testing.assert_array_equal(y_dp, [1.0 - 1.5, -2.0 - 0.25])


def test_any_shape_and_scalars():
    a = np.arange(12.0).reshape(3, 2, 2)
    u, y = plant_wave(a, a, 0.5)
    assert u.shape == y.shape == (3, 2, 2)
    u, y = controller_wave(1.0, 2.0, 8.0)  # sqrt(2/8) = 0.5, 1/8 exact
    assert (float(u), float(y)) == (0.0, 0.5 - 0.25)


@pytest.mark.parametrize("eps", [0.0, -1.0, math.inf, math.nan, "x", None])
def test_bad_epsilon(eps):
    with pytest.raises(ValueError, match="epsilon"):
        plant_wave([1.0], [1.0], eps)
    with pytest.raises(ValueError, match="epsilon"):
        controller_wave([1.0], [1.0], eps)


def test_bad_signals():
    with pytest.raises(ValueError, match="same shape"):
        plant_wave(np.zeros(4), np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="finite"):
        controller_wave(np.array([1.0, np.nan]), np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="finite"):
        plant_wave(np.zeros(2), np.array([np.inf, 0.0]), 1.0)
