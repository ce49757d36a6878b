"""Tests of wavehil.groundstation.compensator and wavehil.groundstation.baseline.

Each test checks a defining property (docs/theory.md §1.6, §5.1–§5.4) against a reference
computed independently of the code under test; each tolerance is justified where it is used.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy import linalg, signal

from wavehil.groundstation.compensator import WaveCompensator
from wavehil.groundstation.setpoint import SetpointSchedule, ipes_reference
from wavehil.shared.baseline import NaiveCompensator
from wavehil.shared.lag import (
    METHODS,
    DiscreteLag,
    LagGains,
    ipesh_transform,
    lag_coefficients,
    lag_continuous,
    lag_ipesh,
    lag_tustin,
    recommended_epsilon,
)

# Gain sets: the report's default, no proportional part, a fast lag, and a large ε_b whose
# pole p·T reaches 0.1–0.3 (exercises the non-series branch of the IPESH closed form).
GAIN_SETS = [
    LagGains(),
    LagGains(kp=0.0, ki=1.0, omega_i=0.5, epsilon_b=0.01),
    LagGains(kp=5.0, ki=10.0, omega_i=10.0, epsilon_b=0.05),
    LagGains(kp=1.0, ki=4.0, omega_i=5.0, epsilon_b=1.0),
    LagGains(kp=2.0, ki=4.0, omega_i=3.0, epsilon_b=1e-6),
]
GAIN_IDS = ["default", "no-kp", "fast", "big-eb", "tiny-eb"]
PERIODS = [0.005, 0.02, 0.1]


# ---------------------------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------------------------


def h_sop(gains: LagGains, s):
    """H_sop(s) = H_c/(1 + ε_b H_c) with H_c = K_P + K_I (s + ω_I)/s, written from docs/theory.md §5.1."""
    hc = gains.kp + gains.ki * (s + gains.omega_i) / s
    return hc / (1.0 + gains.epsilon_b * hc)


def tf_response(coeffs, z):
    b0, b1, a1 = coeffs
    return (b0 + b1 / z) / (1.0 + a1 / z)


def ss_response(Ad, Bd, Cd, Dd, z):
    """SISO frequency response Dd + Cd (zI − Ad)⁻¹ Bd on an array of z."""
    n = Ad.shape[0]
    out = np.empty(z.shape, dtype=complex)
    for k, zk in enumerate(z):
        out[k] = (Dd + Cd @ np.linalg.solve(zk * np.eye(n) - Ad, Bd))[0, 0]
    return out


def unit_circle(T, n=400, include_dc=False):
    """z = e^{jωT} for ω on a log+linear grid in (0, π/T) (ω = π/T itself maps s to ∞)."""
    w = np.unique(np.concatenate([np.logspace(-6, np.log10(0.999 * np.pi), n), np.linspace(0.01, 3.14, n)]))
    if include_dc:
        w = np.concatenate([[0.0], w])
    return np.exp(1j * w)


def ipesh_impulse_from_g(g, T, n):
    """docs/theory.md §5.3: h[0] = g(T)/T, h[k] = [g((k+1)T) − 2 g(kT) + g((k−1)T)]/T."""
    t = T * np.arange(n + 1)
    gv = np.array([g(tk) for tk in t])
    h = np.empty(n)
    h[0] = gv[1] / T
    h[1:] = (gv[2:] - 2.0 * gv[1:-1] + gv[:-2]) / T
    return h


def g_lag(gains: LagGains):
    """g = L⁻¹{H_sop(s)/s²} by hand: H_sop = d + c/(s+p) ⇒ g(t) = d t + c (p t − 1 + e^{−pt})/p²."""
    den = 1.0 + gains.epsilon_b * gains.ka
    d = gains.ka / den
    p = gains.epsilon_b * gains.kb / den
    c = (gains.kb - gains.ka * p) / den
    return lambda t: d * t + c * (p * t + math.expm1(-p * t)) / (p * p)


def wave17(u_c, y_c, eps):
    """Wave transform (17) written inline (docs/theory.md §1.2): returns (v_c, y_dp)."""
    return u_c - math.sqrt(2.0 / eps) * y_c, math.sqrt(2.0 / eps) * u_c - y_c / eps


# ---------------------------------------------------------------------------------------------
# coefficients against the printed examples
# ---------------------------------------------------------------------------------------------


def test_tustin_coefficients_match_theory_example():
    b0, b1, a1 = lag_tustin(LagGains(kp=2, ki=4, omega_i=3, epsilon_b=0.002), 0.02)
    # docs/theory.md §5.2 prints 7 significant digits: allow half a unit in the last printed digit.
    assert abs(b0 - 6.045997) <= 5e-7
    assert abs(b1 - -5.808899) <= 5e-7
    assert abs(a1 - -0.9995258) <= 5e-8


def test_ipesh_coefficients_match_theory_example():
    b0, b1, a1 = lag_ipesh(LagGains(kp=2, ki=4, omega_i=3, epsilon_b=0.002), 0.02)
    # docs/theory.md §5.3 prints 7 significant digits: half a unit in the last printed digit.
    assert abs(b0 - 6.046006) <= 5e-7
    assert abs(b1 - -5.808908) <= 5e-7
    assert abs(a1 - -0.9995258) <= 5e-8
    # ... and it differs from Tustin by ~1e-5 (docs/theory.md §5.3), which the check above resolves.
    assert abs(b0 - lag_tustin(LagGains(), 0.02)[0]) > 5e-6


# ---------------------------------------------------------------------------------------------
# frequency responses (python-control discrete_test style: gains × periods × methods)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("T", PERIODS)
@pytest.mark.parametrize("gains", GAIN_SETS, ids=GAIN_IDS)
def test_discrete_lag_frequency_response_is_its_definition(gains, T, method):
    z = unit_circle(T)
    H = tf_response(lag_coefficients(gains, T, method), z)
    if method == "tustin":
        # defining property of Tustin: H(z) = H_sop(s) at s = (2/T)(z − 1)/(z + 1)
        ref = h_sop(gains, (2.0 / T) * (z - 1.0) / (z + 1.0))
    else:
        # closed form of docs/theory.md §5.3 against the general expm-based IPESH state space
        ref = ss_response(*ipesh_transform(*lag_continuous(gains), T), z)
    # Both sides evaluate the same rational function in double precision; the conditioning loss
    # is the cancellation 1 + a1 z⁻¹ ≈ pT near DC, ~eps/(pT) relative (measured ≤ 8e-12 for
    # pT ≥ 2.5e-5, ≤ 3e-10 for the tiny-eb set where pT ≈ 6e-8): rtol 1e-9, and 1e-8 there.
    rtol = 1e-8 if gains.epsilon_b < 1e-4 else 1e-9
    np.testing.assert_allclose(H, ref, rtol=rtol, atol=0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("gains", GAIN_SETS, ids=GAIN_IDS)
def test_discrete_lag_state_space_and_time_response_match_coefficients(gains, method):
    T = 0.02
    coeffs = lag_coefficients(gains, T, method)
    lag = DiscreteLag(coeffs, channels=3)
    a, b, c, d = lag.state_space
    z = unit_circle(T)
    # the (a, b, c, d) view realises the same H(z): d + c b/(z − a); 1e-9 as above
    np.testing.assert_allclose(d + c * b / (z - a), tf_response(coeffs, z), rtol=1e-9)
    rng = np.random.default_rng(1)
    e = rng.standard_normal((300, 3))
    y = np.array([lag.step(ek) for ek in e])
    ref = signal.lfilter([coeffs[0], coeffs[1]], [1.0, coeffs[2]], e, axis=0)
    # lfilter is an independent implementation (direct form, other rounding order); the
    # difference is rounding only, measured ≤ 2e-15 of max|y|: 1e-12.
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


# ---------------------------------------------------------------------------------------------
# IPESH transform against the impulse formula
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("T", PERIODS)
@pytest.mark.parametrize("gains", GAIN_SETS[:4], ids=GAIN_IDS[:4])
def test_ipesh_lag_impulse_response_matches_g_formula(gains, T):
    n = 60
    h_ref = ipesh_impulse_from_g(g_lag(gains), T, n)
    b0, b1, a1 = lag_ipesh(gains, T)
    h = signal.lfilter([b0, b1], [1.0, a1], np.r_[1.0, np.zeros(n - 1)])
    # The second difference of g cancels (|g| grows like K_a t while |h[k≥1]| ~ c T), which
    # costs a few digits of the reference: measured ≤ 1.4e-12 of max|h|, so 1e-10.
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-10 * np.abs(h_ref).max())


def test_ipesh_lag_impulse_response_matches_scipy_impulse_of_h_over_s2():
    gains, T, n = LagGains(), 0.02, 40
    den = [(1 + gains.epsilon_b * gains.ka), gains.epsilon_b * gains.kb]
    hs2 = signal.lti([gains.ka, gains.kb], np.polymul(den, [1.0, 0.0, 0.0]))
    t = T * np.arange(n + 1)
    _, gv = signal.impulse(hs2, T=t)
    h_ref = np.r_[gv[1] / T, (gv[2:] - 2 * gv[1:-1] + gv[:-2]) / T]
    b0, b1, a1 = lag_ipesh(gains, T)
    h = signal.lfilter([b0, b1], [1.0, a1], np.r_[1.0, np.zeros(n - 1)])
    # scipy's impulse propagates a 3-state realisation by matrix exponentials and the second
    # difference amplifies its rounding: measured 1e-14 of max|h|, asserted 1e-10.
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-10 * np.abs(h_ref).max())


@pytest.mark.parametrize("T", PERIODS)
@pytest.mark.parametrize("gains", GAIN_SETS, ids=GAIN_IDS)
def test_ipesh_closed_form_is_accurate_to_rounding(gains, T):
    """Closed form of docs/theory.md §5.3 evaluated in 40-digit decimal arithmetic as the reference."""
    from decimal import Decimal, localcontext

    with localcontext() as ctx:
        ctx.prec = 40
        ka = Decimal(gains.kp) + Decimal(gains.ki)
        kb = Decimal(gains.ki) * Decimal(gains.omega_i)
        eb, Td = Decimal(gains.epsilon_b), Decimal(T)
        den = 1 + eb * ka
        d, p = ka / den, eb * kb / den
        c = (kb - ka * p) / den
        beta = (-p * Td).exp()
        k0 = c * (p * Td - 1 + beta) / (p * p * Td)
        k1 = c * (1 - beta) ** 2 / (p * p * Td)
        ref = [float(d + k0), float(-beta * (d + k0) + k1), float(-beta)]
    # pT − 1 + e^{−pT} cancels catastrophically for small pT (down to 6e-8 here); the code's
    # series/expm1 keeps every coefficient within a few ulps: rtol 1e-14.
    np.testing.assert_allclose(lag_ipesh(gains, T), ref, rtol=1e-14, atol=0)


@pytest.mark.parametrize("T", PERIODS)
def test_ipesh_transform_static_gain_is_unchanged(T):
    K = np.array([[1.5, -2.0, 0.25], [0.0, 3.0, -7.0]])
    Ad, Bd, Cd, Dd = ipesh_transform(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((2, 0)), K, T)
    np.testing.assert_array_equal(Dd, K)  # no states: nothing to transform, exact
    # the same gain with a decoupled stable state (C = 0): Dd = D + CΛB/T = K exactly
    Ad, Bd, Cd, Dd = ipesh_transform([[-1.0]], [[1.0, 1.0, 1.0]], [[0.0], [0.0]], K, T)
    np.testing.assert_array_equal(Dd, K)
    np.testing.assert_array_equal(Cd, 0.0)


@pytest.mark.parametrize("T", PERIODS)
def test_ipesh_of_integrator_is_exactly_tustin(T):
    Ad, Bd, Cd, Dd = ipesh_transform(0.0, 1.0, 1.0, 0.0, T)
    # Ψ = T, Λ = T²/2 exactly in exact arithmetic; expm gives them to a few ulps.
    assert Ad[0, 0] == pytest.approx(1.0, rel=1e-15, abs=0)
    assert (Cd @ Bd)[0, 0] == pytest.approx(T, rel=1e-14)
    assert Dd[0, 0] == pytest.approx(T / 2, rel=1e-14)
    z = unit_circle(T)
    tustin = (T / 2) * (z + 1) / (z - 1)
    # rtol 1e-9: the pole at z = 1 amplifies the ulp-level differences near DC by 1/|z − 1|
    np.testing.assert_allclose(ss_response(Ad, Bd, Cd, Dd, z), tustin, rtol=1e-9)


@pytest.mark.parametrize("T", [0.01, 0.05, 0.3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ipesh_transform_second_order_matches_impulse_formula(seed, T):
    rng = np.random.default_rng(seed)
    Q = rng.standard_normal((2, 2)) + 2 * np.eye(2)
    A = Q @ np.diag(-rng.uniform(0.5, 5.0, 2)) @ np.linalg.inv(Q)  # random stable A
    B = rng.standard_normal((2, 1))
    C = rng.standard_normal((1, 2))
    D = rng.standard_normal((1, 1))
    Ad, Bd, Cd, Dd = ipesh_transform(A, B, C, D, T)
    n = 40
    h = np.array([Dd[0, 0]] + [(Cd @ np.linalg.matrix_power(Ad, k - 1) @ Bd)[0, 0] for k in range(1, n)])
    Ainv = np.linalg.inv(A)

    # g = L⁻¹{H/s²} = D t + C A⁻²(e^{At} − I − A t) B (A invertible)
    def g(t):
        return (D * t + C @ Ainv @ Ainv @ (linalg.expm(A * t) - np.eye(2) - A * t) @ B)[0, 0]

    h_ref = ipesh_impulse_from_g(g, T, n)
    # A⁻² and the second difference each cost digits of the reference: measured ≤ 2e-13 of
    # max|h| over these seeds, asserted 1e-10.
    np.testing.assert_allclose(h, h_ref, rtol=0, atol=1e-10 * np.abs(h_ref).max())


def test_ipesh_transform_validates_input():
    with pytest.raises(ValueError, match="T_s"):
        ipesh_transform(0.0, 1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="T_s"):
        ipesh_transform(0.0, 1.0, 1.0, 0.0, float("nan"))
    with pytest.raises(ValueError, match="A must be square"):
        ipesh_transform(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros((1, 2)), 0.0, 0.1)
    with pytest.raises(ValueError, match="B must have 2 rows"):
        ipesh_transform(np.eye(2), np.zeros((3, 1)), np.zeros((1, 2)), 0.0, 0.1)
    with pytest.raises(ValueError, match="C must have 2 columns"):
        ipesh_transform(np.eye(2), np.zeros((2, 1)), np.zeros((1, 3)), 0.0, 0.1)
    with pytest.raises(ValueError, match="D must have shape"):
        ipesh_transform(np.eye(2), np.zeros((2, 1)), np.zeros((1, 2)), np.zeros((2, 2)), 0.1)
    with pytest.raises(ValueError, match="A must be finite"):
        ipesh_transform([[np.inf]], 1.0, 1.0, 0.0, 0.1)


# ---------------------------------------------------------------------------------------------
# passivity: sector [0, 1/ε_b] and DC gain
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("T", PERIODS)
@pytest.mark.parametrize("gains", GAIN_SETS, ids=GAIN_IDS)
def test_discrete_lag_is_in_sector_0_inv_eps_b(gains, T, method):
    z = unit_circle(T, n=10000, include_dc=True)
    H = tf_response(lag_coefficients(gains, T, method), z)
    eb = gains.epsilon_b
    margin = H.real - eb * np.abs(H) ** 2
    scale = np.abs(H.real) + eb * np.abs(H) ** 2
    # Re H ≥ ε_b |H|² to rounding, 1e-9 relative.  The margin is exactly 0 at DC, where the
    # coefficients carry the cancellation 1 + a1 ≈ pT (relative error ~eps/(pT), measured
    # ≤ 1.3e-12 for pT ≥ 2.5e-5 and ≤ 5e-10 for tiny-eb, pT ≈ 6e-8); the tolerance is widened
    # to 10·eps/(pT) when that exceeds 1e-9 (tiny-eb only).
    tol = max(1e-9, 10 * np.finfo(float).eps / (gains.pole * T))
    assert np.all(margin >= -tol * scale)
    # ... and ε_b is the best constant (equality at DC, H(1) = 1/ε_b): 1.00001 ε_b must fail
    # by ~5e-6 relative, so this test would catch a lag that is merely passive.
    assert np.any(H.real - 1.00001 * eb * np.abs(H) ** 2 < -100 * tol * scale)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("gains", GAIN_SETS, ids=GAIN_IDS)
def test_discrete_lag_strictly_output_passive_in_time_domain(gains, method):
    rng = np.random.default_rng(7)
    T = 0.02
    lag = DiscreteLag(lag_coefficients(gains, T, method), channels=4)
    # white noise, a biased random walk (low-frequency content, where the sector is tight)
    # and a square wave, one per channel
    k = np.arange(3000)
    e = np.column_stack(
        [
            rng.standard_normal(k.size),
            np.cumsum(rng.standard_normal(k.size)) * 0.1 + 1.0,
            rng.uniform(-5, 5, k.size),
            np.sign(np.sin(2 * np.pi * k / 250.0)),
        ]
    )
    y = np.array([lag.step(ek) for ek in e])
    eb = gains.epsilon_b
    margin = np.cumsum(e * y, axis=0) - eb * np.cumsum(y * y, axis=0)
    scale = np.cumsum(np.abs(e * y) + eb * y * y, axis=0)
    # Σ e·y − ε_b Σ y² ≥ 0 for every prefix from the zero state; rounding of the running sums
    # is ≤ n·eps·scale ≈ 1e-12·scale, so −1e-9·scale is the tolerance.
    assert np.all(margin >= -1e-9 * scale)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("T", PERIODS)
@pytest.mark.parametrize("gains", GAIN_SETS, ids=GAIN_IDS)
def test_dc_gain_is_inverse_eps_b(gains, T, method):
    b0, b1, a1 = lag_coefficients(gains, T, method)
    # (b0 + b1)/(1 + a1): 1 + a1 ≈ pT cancels, relative error ~eps/(pT) (≤ 3e-9 for tiny-eb,
    # ≤ 3e-12 otherwise): rel 1e-8.
    assert (b0 + b1) / (1.0 + a1) == pytest.approx(1.0 / gains.epsilon_b, rel=1e-8)
    assert gains.dc_gain == 1.0 / gains.epsilon_b


def test_lag_gains_properties_and_continuous_realisation():
    g = LagGains(kp=2.0, ki=4.0, omega_i=3.0, epsilon_b=0.002)
    assert g.ka == 6.0 and g.kb == 12.0
    A, B, C, D = lag_continuous(g)
    for w in [1e-4, 0.1, 1.0, 10.0, 1e3]:
        s = 1j * w
        ss = (D + C @ np.linalg.solve(s * np.eye(1) - A, B))[0, 0]
        # same rational function written two ways: 1e-12 relative
        assert ss == pytest.approx(h_sop(g, s), rel=1e-12)
    # D is H_sop(∞) and the state-space DC gain is 1/ε_b
    assert D[0, 0] == pytest.approx(g.high_frequency_gain, rel=1e-15)
    assert g.high_frequency_gain == pytest.approx(6.0 / 1.012, rel=1e-15)
    assert (D - C @ np.linalg.solve(A, B))[0, 0] == pytest.approx(g.dc_gain, rel=1e-12)
    assert recommended_epsilon(g) == 6.0  # docs/theory.md §1.7: K_P + K_I


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"kp": -1.0}, "kp"),
        ({"kp": float("nan")}, "kp"),
        ({"ki": 0.0}, "ki"),
        ({"ki": float("inf")}, "ki"),
        ({"omega_i": -3.0}, "omega_i"),
        ({"omega_i": 0.0}, "omega_i"),
        ({"epsilon_b": 0.0}, "epsilon_b"),
        ({"epsilon_b": -0.002}, "epsilon_b"),
        ({"epsilon_b": float("nan")}, "epsilon_b"),
        ({"ki": "4"}, "ki"),
        ({"kp": True}, "kp"),
    ],
)
def test_lag_gains_reject_bad_values(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LagGains(**kwargs)


def test_lag_gains_frozen_and_kp_zero_allowed():
    g = LagGains(kp=0)
    assert g.kp == 0.0 and isinstance(g.kp, float)
    with pytest.raises(AttributeError):
        g.kp = 1.0  # type: ignore[misc]


def test_discretisers_validate_input():
    for f in (lag_tustin, lag_ipesh):
        with pytest.raises(ValueError, match="T_s"):
            f(LagGains(), 0.0)
        with pytest.raises(ValueError, match="T_s"):
            f(LagGains(), float("inf"))
    with pytest.raises(ValueError, match="method"):
        lag_coefficients(LagGains(), 0.02, "zoh")


# ---------------------------------------------------------------------------------------------
# DiscreteLag
# ---------------------------------------------------------------------------------------------


def test_discrete_lag_output_does_not_advance_and_reset_zeroes():
    lag = DiscreteLag(lag_tustin(LagGains(), 0.02), channels=4)
    e = np.array([1.0, -2.0, 0.5, 3.0])
    lag.step(e)
    x = lag.state
    y_peek = lag.output(e)
    np.testing.assert_array_equal(lag.state, x)  # output() must not touch the state
    np.testing.assert_array_equal(lag.step(e), y_peek)  # and predicts the next step exactly
    lag.reset()
    np.testing.assert_array_equal(lag.state, 0.0)
    np.testing.assert_array_equal(lag.step(e), lag.d * e)  # from zero state y = d e


def test_discrete_lag_rejects_bad_input_without_changing_state():
    lag = DiscreteLag(lag_tustin(LagGains(), 0.02), channels=4)
    lag.step(np.ones(4))
    x = lag.state
    with pytest.raises(ValueError, match=r"e\[2\]"):
        lag.step(np.array([0.0, 0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        lag.step(np.ones(3))
    with pytest.raises(ValueError, match="shape"):
        lag.step(np.ones((4, 1)))
    np.testing.assert_array_equal(lag.state, x)
    with pytest.raises(ValueError, match="coeffs"):
        DiscreteLag((1.0, 2.0))
    with pytest.raises(ValueError, match="a1"):
        DiscreteLag((1.0, 2.0, float("nan")))
    with pytest.raises(ValueError, match="channels"):
        DiscreteLag((1.0, 0.0, 0.0), channels=0)
    # lists and int arrays are accepted and converted
    np.testing.assert_array_equal(DiscreteLag((2.0, 0.0, 0.0), channels=2).step([1, 2]), [2.0, 4.0])


# ---------------------------------------------------------------------------------------------
# WaveCompensator: the exact algebraic loop with (17)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("eps", [0.3, 6.0, 30.0])
@pytest.mark.parametrize("gains", GAIN_SETS[:3], ids=GAIN_IDS[:3])
def test_wave_compensator_solves_algebraic_loop_exactly(gains, eps, method):
    rng = np.random.default_rng(3)
    comp = WaveCompensator(gains, 0.02, eps, channels=4, method=method)
    a, b, c, d = comp.state_space
    assert comp.coeffs == lag_coefficients(gains, 0.02, method)
    s = math.sqrt(2.0 / eps)
    supply = 0.0
    e_hist, y_hist = [], []
    for _ in range(400):
        u = rng.standard_normal(4) * 3.0
        r = rng.standard_normal(4) * 0.5
        x = comp.state
        v = comp.step(u, r)
        y, ydp, e = comp.y_c, comp.y_dp, comp.e_c
        # "≤ 1e-12 relative": each residual is a few roundings of the terms it combines,
        # so it is bounded by ~1e-15 × the sum of their magnitudes.
        sc = np.abs(r) + np.abs(s * u) + np.abs(y / eps) + np.abs(e)
        assert np.all(np.abs(e - (r + s * u - y / eps)) <= 1e-12 * sc)
        sc = np.abs(c * x) + np.abs(d * e) + np.abs(y)
        assert np.all(np.abs(y - (c * x + d * e)) <= 1e-12 * sc)
        np.testing.assert_allclose(comp.state, a * x + b * e, rtol=1e-12, atol=1e-12 * np.abs(x).max())
        # the wave transform (17), written inline, reproduces v_c and y_dp
        v17, ydp17 = wave17(u, y, eps)
        np.testing.assert_allclose(v, v17, rtol=1e-13, atol=1e-13 * np.abs(u).max())
        np.testing.assert_allclose(ydp, ydp17, rtol=1e-13, atol=1e-13 * np.abs(s * u).max())
        # docs/theory.md §5.4 matrix form: y_c = (I + D_c/ε)⁻¹ [C_c x + D_c (r_c + √(2/ε) u_c)]
        Dc, Cc = d * np.eye(4), c * np.eye(4)
        y_m = np.linalg.solve(np.eye(4) + Dc / eps, Cc @ x + Dc @ (r + s * u))
        np.testing.assert_allclose(y, y_m, rtol=1e-12, atol=1e-12 * np.abs(y_m).max())
        # energy identity y_dpᵀ y_c = ½(|u_c|² − |v_c|²) (docs/theory.md §1.2), to rounding of the squares
        lhs, rhs = ydp @ y, 0.5 * (u @ u - v @ v)
        assert abs(lhs - rhs) <= 1e-12 * (u @ u + v @ v + abs(ydp) @ abs(y))
        supply += e @ y
        e_hist.append(e)
        y_hist.append(y)
    assert comp.steps == 400
    # running Σ e_cᵀ y_c, summed in a different order: 1e-12 relative
    assert comp.supply_energy == pytest.approx(supply, rel=1e-12)
    y_arr = np.array(y_hist)
    assert comp.output_energy == pytest.approx(np.sum(y_arr**2), rel=1e-12)
    # the controller inside is exactly the stated lag: replaying e_c through DiscreteLag gives y_c
    lag = DiscreteLag(comp.coeffs, channels=4)
    y_re = np.array([lag.step(ek) for ek in e_hist])
    np.testing.assert_allclose(y_re, y_arr, rtol=0, atol=1e-9 * np.abs(y_arr).max())
    # strict output passivity from the zero state: Σ e_c y_c ≥ ε_b Σ y_c² (1e-9 relative)
    assert comp.supply_energy >= gains.epsilon_b * comp.output_energy - 1e-9 * comp.output_energy


def test_wave_compensator_first_step_closed_form():
    # From the zero state y_c = d(r + √(2/ε)u)·ε/(ε + d): a hand-checkable number.
    g, eps = LagGains(), 6.0
    comp = WaveCompensator(g, 0.02, eps)
    d = lag_tustin(g, 0.02)[0]
    u = np.array([1.0, 0.0, -2.0, 0.5])
    r = np.array([0.0, 1.0, 0.5, 0.0])
    v = comp.step(u, r)
    y = d * (r + math.sqrt(2 / eps) * u) * eps / (eps + d)
    np.testing.assert_allclose(comp.y_c, y, rtol=1e-14)
    np.testing.assert_allclose(v, u - math.sqrt(2 / eps) * y, rtol=1e-14, atol=1e-15)


def test_wave_compensator_copies_reset_and_validation():
    comp = WaveCompensator(LagGains(), 0.02, 6.0)
    np.testing.assert_array_equal(comp.y_c, 0.0)
    comp.step(np.ones(4), np.ones(4))
    y = comp.y_c
    y[:] = 123.0  # a copy: must not write through
    assert not np.any(comp.y_c == 123.0)
    x, e, energy = comp.state, comp.e_c, comp.supply_energy
    for bad_u, bad_r, name in [
        (np.array([0.0, np.nan, 0.0, 0.0]), np.zeros(4), r"u_c\[1\]"),
        (np.zeros(4), np.array([0.0, 0.0, 0.0, np.inf]), r"r_c\[3\]"),
        (np.zeros(3), np.zeros(4), "u_c"),
        (np.zeros(4), np.zeros((2, 2)), "r_c"),
        (np.zeros(4), ["a", "b", "c", "d"], "r_c"),
    ]:
        with pytest.raises(ValueError, match=name):
            comp.step(bad_u, bad_r)  # type: ignore[arg-type]  # wrong on purpose
    # a rejected step changes nothing
    np.testing.assert_array_equal(comp.state, x)
    np.testing.assert_array_equal(comp.e_c, e)
    assert comp.supply_energy == energy and comp.steps == 1
    comp.reset()
    np.testing.assert_array_equal(comp.state, 0.0)
    assert comp.supply_energy == 0.0 and comp.output_energy == 0.0 and comp.steps == 0
    bad: list[tuple[dict[str, Any], str]] = [
        ({"epsilon": 0.0}, "epsilon"),
        ({"epsilon": -1.0}, "epsilon"),
        ({"epsilon": float("nan")}, "epsilon"),
        ({"period_s": 0.0}, "period_s"),
        ({"period_s": float("inf")}, "period_s"),
        ({"channels": 0}, "channels"),
        ({"channels": 2.5}, "channels"),
        ({"method": "zoh"}, "method"),
    ]
    for kwargs, name in bad:
        args: dict[str, Any] = {"gains": LagGains(), "period_s": 0.02, "epsilon": 6.0, **kwargs}
        with pytest.raises(ValueError, match=name):
            WaveCompensator(**args)
    with pytest.raises(TypeError):
        WaveCompensator((2, 4, 3, 0.002), 0.02, 6.0)  # type: ignore[arg-type]


def test_step_values_is_step_on_python_floats():
    """The node's per-tick form gives step's wave, state and energies bit for bit, and refuses what step refuses."""
    rng = np.random.default_rng(5)
    arrays, lists = WaveCompensator(LagGains(), 0.02, 0.7), WaveCompensator(LagGains(), 0.02, 0.7)
    for k in range(300):
        u, r = rng.normal(scale=2.0, size=4), rng.normal(size=4)
        v = arrays.step(u, r)
        w = lists.step_values(u if k % 2 else u.tolist(), r.tolist())  # the receiver's array, or a list
        assert type(w) is list and np.array(w).tobytes() == v.tobytes(), k
    assert lists.state.tobytes() == arrays.state.tobytes() and lists.y_c.tobytes() == arrays.y_c.tobytes()
    assert lists.y_dp.tobytes() == arrays.y_dp.tobytes() and lists.e_c.tobytes() == arrays.e_c.tobytes()
    assert (lists.supply_energy, lists.output_energy, lists.steps) == (
        arrays.supply_energy,
        arrays.output_energy,
        arrays.steps,
    )
    x, energy = lists.state, lists.supply_energy
    zeros = [0.0] * 4
    bad: list[tuple[Any, Any, str]] = [
        ([0.0, math.nan, 0.0, 0.0], zeros, r"u_c\[1\]"),
        (np.array([0.0, np.nan, 0.0, 0.0]), zeros, r"u_c\[1\]"),
        (zeros, [0.0, 0.0, 0.0, -math.inf], r"r_c\[3\]"),
        ([0.0] * 3, zeros, "u_c"),
        (zeros, ["a", "b", "c", "d"], "r_c"),
        (zeros, [10**400, 0, 0, 0], "r_c"),  # an int beyond the float range
        (zeros, (math.nan, 0.0, 0.0, 0.0), r"r_c\[0\]"),  # not a list: step's conversion
    ]
    for bad_u, bad_r, name in bad:
        with pytest.raises(ValueError, match=name):
            lists.step_values(bad_u, bad_r)
    np.testing.assert_array_equal(lists.state, x)  # a rejected step changes nothing
    assert lists.supply_energy == energy and lists.steps == 300


def test_the_four_channel_step_is_the_general_loop():
    """Four channels are stepped unrolled; a fifth, idle channel runs the general loop: the same numbers."""
    rng = np.random.default_rng(9)
    for method in METHODS:
        four, five = (
            WaveCompensator(LagGains(), 0.02, 0.7, 4, method),
            WaveCompensator(LagGains(), 0.02, 0.7, 5, method),
        )
        for k in range(300):
            u, r = rng.normal(scale=2.0, size=4).tolist(), rng.normal(size=4).tolist()
            v4, v5 = four.step_values(u, r), five.step_values([*u, 0.0], [*r, 0.0])
            assert v4 == v5[:4] and v5[4] == 0.0, k
        for name in ("state", "y_c", "y_dp", "e_c"):
            assert getattr(four, name).tobytes() == getattr(five, name)[:4].tobytes(), name
        # the idle channel adds 0.0 · 0.0 to each sum: equal (up to the sign of a zero sum)
        assert four.supply_energy == five.supply_energy and four.output_energy == five.output_energy


def test_channel_checks_find_the_bad_entry_behind_a_non_finite_sum():
    """Finiteness is judged on the sum first: an overflowing sum of finite entries is still accepted."""
    from wavehil.shared.lag import _channel_values

    big = [1e308, 1e308, -1e308, 0.0]  # finite entries, their sum overflows
    assert _channel_values(big, 4, "x") == big and _channel_values(np.array(big), 4, "x") == big
    assert _channel_values(tuple(big), 4, "x") == big
    comp = WaveCompensator(LagGains(), 0.02, 0.7)
    comp.step_values(big, [0.0] * 4)  # accepted (checked entry by entry), as step accepts it
    comp.step(np.array(big), np.zeros(4))
    assert comp.steps == 2
    for vals, where in [([0.0, 1.0, math.inf, -math.inf], 2), ([math.nan, 1.0, 2.0, 3.0], 0)]:
        for x in (vals, tuple(vals), np.array(vals)):
            with pytest.raises(ValueError, match=rf"x\[{where}\] must be finite"):
                _channel_values(x, 4, "x")
    assert _channel_values([1, 2, 3, 4], 4, "x") == [1.0, 2.0, 3.0, 4.0]  # ints: converted, not taken as they are
    assert all(type(v) is float for v in _channel_values((1, 2.0, 3, 4), 4, "x"))
    with pytest.raises(ValueError, match="shape"):
        _channel_values([0.0] * 3, 4, "x")


# ---------------------------------------------------------------------------------------------
# closed loop against a trivial passive plant (docs/theory.md §1.6 steady-state ratio)
# ---------------------------------------------------------------------------------------------


def run_sampled_loop(comp, schedule, P0, a, steps):
    """Exact sampled-data loop of docs/theory.md §1 and §3 with zero network delay and N = 1.

    Plant per channel: y_p = x, x' = −a x + a P0 e_p (passive, DC gain P0), with the plant-side
    wave transform (16) and e_p = −y_dc, i.e. x' = −a(1 + P0 ε) x + a P0 √(2ε) v_p, and
    u_p = −v_p + √(2ε) x.  Passive hold v_p = v_c(j)/√T on [jT, (j+1)T); passive sampler
    u_c(j+1) = (1/√T) ∫ u_p dt over that interval.  Both are integrated in closed form.
    """
    T, eps = comp.period_s, comp.epsilon
    P0 = np.asarray(P0, dtype=float)
    lam = a * (1.0 + P0 * eps)
    decay = np.exp(-lam * T)
    s2e, rt = math.sqrt(2.0 * eps), math.sqrt(T)
    x = np.zeros(comp.channels)
    u_c = np.zeros(comp.channels)
    for j in range(steps):
        v_c = comp.step(u_c, ipes_reference(schedule, j, T))
        vp = v_c / rt
        x_inf = a * P0 * s2e * vp / lam
        int_x = x_inf * T + (x - x_inf) * (1.0 - decay) / lam
        x = x_inf + (x - x_inf) * decay
        u_c = (-vp * T + s2e * int_x) / rt
    return x


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("eps_choice", ["recommended", 0.5, 30.0])
@pytest.mark.parametrize("gains", [LagGains(), LagGains(epsilon_b=0.05)], ids=["eb=0.002", "eb=0.05"])
def test_closed_loop_converges_to_theory_ratio(gains, eps_choice, method):
    eps = recommended_epsilon(gains) if eps_choice == "recommended" else eps_choice
    T = 0.02
    comp = WaveCompensator(gains, T, eps, method=method)
    x_d = np.array([2.0, 1.0, -1.0, 0.5])
    P0 = np.array([0.9475, 0.9475, 0.7727, 0.9998])  # docs/theory.md §2.5 steady-state plant gains
    x = run_sampled_loop(comp, SetpointSchedule(x_d), P0, a=2.0, steps=1000)
    k_c = 1.0 / gains.epsilon_b
    expected = x_d * P0 * k_c / (1.0 + P0 * k_c)
    # docs/theory.md §1.6: y_p(∞) = x_d · P0 k_c/(1 + P0 k_c).  Required within 1e-3; the loop converges
    # geometrically (to ~1e-11 by t = 10 s, 20 s simulated), so 1e-6 is asserted.
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-6)
    if gains.epsilon_b == 0.05:
        # the finite-k_c ratio is really what is reached, not x_d itself
        assert np.all(np.abs(x - x_d) > 1e-2 * np.abs(x_d))
    # the controller port stayed strictly output passive along the way
    assert comp.supply_energy >= gains.epsilon_b * comp.output_energy * (1 - 1e-9)


# ---------------------------------------------------------------------------------------------
# baseline
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_naive_compensator_is_the_lag_of_the_error(method):
    rng = np.random.default_rng(11)
    g, T = LagGains(), 0.02
    naive = NaiveCompensator(g, T, channels=4, method=method)
    lag = DiscreteLag(lag_coefficients(g, T, method), channels=4)
    v = rng.standard_normal((200, 4))
    xd = rng.standard_normal((200, 4))
    out = np.array([naive.step(vk, xk) for vk, xk in zip(v, xd, strict=True)])
    ref = np.array([lag.step(vk - xk) for vk, xk in zip(v, xd, strict=True)])
    # same arithmetic in the same order: equal to the last bit
    np.testing.assert_array_equal(out, ref)
    # and independently: lfilter of (v̄ − x_d) with the lag's coefficients; sign is +H(v̄ − x_d)
    b0, b1, a1 = lag_coefficients(g, T, method)
    ref2 = signal.lfilter([b0, b1], [1.0, a1], v - xd, axis=0)
    np.testing.assert_allclose(out, ref2, rtol=0, atol=1e-10 * np.abs(ref2).max())
    np.testing.assert_array_equal(naive.y_c, out[-1])
    naive.reset()
    np.testing.assert_array_equal(naive.state, 0.0)
    np.testing.assert_array_equal(naive.y_c, 0.0)


def test_naive_compensator_validation():
    naive = NaiveCompensator(LagGains(), 0.02)
    with pytest.raises(ValueError, match="v_bar_sample"):
        naive.step(np.array([np.nan, 0, 0, 0]), np.zeros(4))
    with pytest.raises(ValueError, match="x_d"):
        naive.step(np.zeros(4), np.zeros(5))
    np.testing.assert_array_equal(naive.state, 0.0)
    with pytest.raises(ValueError, match="period_s"):
        NaiveCompensator(LagGains(), -0.02)
    with pytest.raises(ValueError, match="method"):
        NaiveCompensator(LagGains(), 0.02, method="euler")


def test_naive_step_values_is_the_array_step_on_python_floats():
    """The node's per-tick form of the baseline: the arrays' y = c x + d e, x⁺ = a x + b e, bit for bit."""
    rng = np.random.default_rng(13)
    naive = NaiveCompensator(LagGains(), 0.02)
    a, b, c, d = DiscreteLag(lag_coefficients(LagGains(), 0.02), 4).state_space
    x = np.zeros(4)
    for k in range(300):
        v, xd = rng.normal(scale=2.0, size=4), rng.normal(size=4)
        e = v - xd
        y, x = c * x + d * e, a * x + b * e
        got = naive.step_values(v.tolist(), tuple(xd.tolist()) if k % 2 else xd.tolist())  # a tuple: x_d(t_j)
        assert type(got) is list and all(type(g) is float for g in got)
        assert np.array(got).tobytes() == y.tobytes() and naive.y_c.tobytes() == y.tobytes(), k
        got[0] = 1e9  # the caller's copy
        assert naive.y_c.tobytes() == y.tobytes()
    assert naive.state.tobytes() == x.tobytes()
    for bad_v, bad_xd, name in [
        ([0.0, math.inf, 0.0, 0.0], [0.0] * 4, r"v_bar_sample\[1\]"),
        ([0.0] * 4, [0.0] * 3, "x_d"),
        ([1e308, 0.0, 0.0, 0.0], [-1e308, 0.0, 0.0, 0.0], r"e\[0\]"),  # finite, their difference is not
    ]:
        with pytest.raises(ValueError, match=name):
            naive.step_values(bad_v, bad_xd)
    assert naive.state.tobytes() == x.tobytes()  # a rejected step changes nothing
