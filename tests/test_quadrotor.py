"""Quadrotor plant (Section VII) and its 3-triangular realisation (Section VIII)."""

from __future__ import annotations

import numpy as np
import pytest

from wavehil.shared.options import ModelVariant
from wavehil.vehicle.params import QuadrotorParams, VehicleConfig
from wavehil.vehicle.quadrotor import (
    LoopMode,
    QuadrotorLoop,
    kernel_params,
    plant_rhs,
    quad_fg,
    quadrotor_system,
    rotor_commands,
    to_triangular,
)

RNG = np.random.default_rng(2011)


def _random_state(rng, tilt=0.4):
    s = np.zeros(16)
    s[0:3] = rng.normal(size=3)
    s[3:6] = rng.normal(size=3)
    s[6:8] = rng.uniform(-tilt, tilt, size=2)
    s[8] = rng.uniform(-np.pi, np.pi)
    s[9:12] = rng.normal(size=3)
    s[12:16] = rng.uniform(0.3, 2.5, size=4)
    return s


def _design_derivative(system, p, x, u):
    """ẋ of the triangular design model: f + g x_next (or f + g u at the last level)."""
    lay = system.layout
    buf = lay.buffers()
    quad_fg(x, p, buf.f, buf.g)
    dx = np.zeros(lay.n_state)
    for row in lay.table:
        w, wn, xo, go, last, uo = (int(row[k]) for k in (0, 1, 2, 3, 9, 11))
        gmat = buf.g[go : go + w * wn].reshape(w, wn)
        nxt = u[uo : uo + wn] if last else x[xo + w : xo + w + wn]
        dx[xo : xo + w] = buf.f[xo : xo + w] + gmat @ nxt
    return dx


@pytest.mark.parametrize("trial", range(20))
def test_exact_variant_equals_plant_and_paper_does_not(trial):
    """The `exact` design model reproduces the plant's triangular-coordinate derivative."""
    rng = np.random.default_rng(trial)
    config = VehicleConfig()
    system = quadrotor_system(config)
    s = _random_state(rng)
    u = np.array([rng.normal(scale=0.05), rng.normal(scale=0.05), rng.uniform(3, 8), rng.normal(scale=0.01)])
    tid = np.zeros(4)
    p_exact = kernel_params(config, ModelVariant.EXACT)
    assert not rotor_commands(u, p_exact, tid), "test input must not saturate a rotor"
    ds = np.zeros(16)
    plant_rhs(s, tid, p_exact, ds)
    x = np.zeros(16)
    to_triangular(s, p_exact, x)
    dx_plant = np.zeros(16)
    to_triangular(ds, p_exact, dx_plant)  # the map is linear in s
    dx_exact = _design_derivative(system, p_exact, x, u)
    # identical formulas up to rounding of O(10) magnitudes: 1e-10 absolute
    np.testing.assert_allclose(dx_exact, dx_plant, atol=1e-10)
    dx_paper = _design_derivative(system, kernel_params(config, ModelVariant.PAPER), x, u)
    # the small-angle model misses sin/cos terms at tilts up to 0.4 rad: a clear difference
    assert np.abs(dx_paper - dx_plant).max() > 1e-3


def test_mixing_inverse():
    p = kernel_params(VehicleConfig(), ModelVariant.EXACT)
    quad = QuadrotorParams()
    u = np.array([0.05, -0.03, 5.0, 0.004])
    tid = np.zeros(4)
    assert not rotor_commands(u, p, tid)
    arm, kt = quad.arm_m, quad.yaw_moment_m
    mix = np.array([[0, -arm, 0, arm], [arm, 0, -arm, 0], [-kt, kt, -kt, kt], [1, 1, 1, 1]])
    gx, gy, gz, total = mix @ tid
    np.testing.assert_allclose([gx, gy, total, gz], u, atol=1e-12)
    assert rotor_commands(np.array([0.0, 0.0, 100.0, 0.0]), p, tid)
    assert np.all(tid == quad.thrust_max_n)


@pytest.mark.parametrize("mode", [LoopMode.PASSIVE, LoopMode.NAIVE])
def test_hover_is_held(mode):
    loop = QuadrotorLoop(mode=mode)
    for _ in range(250):  # 5 s
        loop.advance(np.zeros(4), 20)
    # hover at the origin is an exact equilibrium: only rounding may move it
    assert np.abs(loop.position).max() < 1e-9
    assert np.abs(loop.attitude).max() < 1e-9
    np.testing.assert_allclose(loop.rotor_thrusts, QuadrotorParams().hover_thrust_n / 4, rtol=1e-12)
    assert loop.status == 0


def _continued_fraction_gain(gains, couplings):
    """DC gain of v_(j,1) from ū_(j,1) for the chain v̇ = (−K + Ḡ)v + [ū; 0].

    Setting v̇ = 0 level by level gives v_1 = ū / (k_1 + g_1²/(k_2 + g_2²/(k_3 + …))).
    """
    acc = gains[-1]
    for k, g in zip(reversed(gains[:-1]), reversed(couplings)):
        acc = k + g * g / acc
    return 1.0 / acc


def test_steady_state_gain_matches_lemma1_dynamics():
    """v̄ = x̄ = P0·ū at steady state, P0 from the skew-symmetric v-dynamics of Lemma 1's proof.

    Independent reference: the continued fraction of the gains and the hover
    couplings g_(j,i) (docs/theory.md §2.5 quotes P0_NE = 0.9475, P0_D = 0.7727, P0_ψ = 0.9998).
    """
    config = VehicleConfig()
    quad = config.quad
    mg_over_m = quad.gravity
    ixx, _, izz = quad.inertia_kgm2
    p0_ne = _continued_fraction_gain(config.gains.chain1, [1.0, mg_over_m, 1.0, 1 / ixx])
    p0_d = _continued_fraction_gain(config.gains.chain2, [1.0, 1 / quad.mass_kg])
    p0_psi = _continued_fraction_gain(config.gains.chain3, [1.0, 1 / izz])
    assert abs(p0_ne - 0.9475) < 1e-4 and abs(p0_d - 0.7727) < 1e-4 and abs(p0_psi - 0.9998) < 1e-4
    loop = QuadrotorLoop(mode=LoopMode.NAIVE)
    ubar = np.array([0.4, -0.3, -0.5, 0.2])
    for _ in range(1500):  # 30 s: slowest mode (chain 2) settles well before
        loop.advance(ubar, 20)
    vbar, _, _, _ = loop.outputs()
    expected = ubar * np.array([p0_ne, p0_ne, p0_d, p0_psi])
    # settled to 1e-6 after 30 s (slowest closed-loop pole ~ −0.8 1/s)
    np.testing.assert_allclose(vbar, expected, atol=1e-6)
    np.testing.assert_allclose(loop.position, expected[:3], atol=1e-6)


def test_lemma1_along_quadrotor_exact_trajectory():
    """Exact variant, rotors unsaturated: ∫(v̄ᵀū − ε_b v̄ᵀv̄) − ΔV ≥ 0 along the run."""
    loop = QuadrotorLoop(variant="exact", mode=LoopMode.NAIVE)
    margins = []
    for j in range(600):  # 12 s of a smooth, moderate ū(t)
        t = j * 0.02
        ubar = np.array(
            [0.3 * np.sin(0.7 * t), 0.2 * np.sin(0.5 * t + 1), -0.2 * np.sin(0.9 * t), 0.2 * np.sin(0.3 * t)]
        )
        loop.advance(ubar, 20)
        margins.append(loop.lemma1_margin)
    assert loop.saturated_steps == 0
    # RK4 at 1 ms: the identity holds to ~1e-9; ū is held per 20 ms block (exact for the ODE)
    assert min(margins) >= -1e-7
    assert margins[-1] > 0.0  # strictly dissipative (−Σ vᵀk v terms)


def test_bad_epsilon_and_start_rejected():
    with pytest.raises(ValueError, match="epsilon"):
        QuadrotorLoop(epsilon=0.0)
    with pytest.raises(ValueError, match="start position"):
        QuadrotorLoop(start_ned=(0.0, float("nan"), 0.0))


def test_nan_state_is_flagged_not_raised():
    loop = QuadrotorLoop(mode=LoopMode.NAIVE)
    fast, _ = loop.advance(np.array([np.nan, 0, 0, 0]), 5)
    assert loop.nonfinite
    assert np.all(np.isfinite(fast))


def test_hold_input_of_any_array_like_flies_the_same_bits():
    """The hold input is any array-like of 4 values: a list, a float32 array and a strided view fly
    the float64 array's bits; a wrong length is refused."""
    hold = np.array([0.3, -0.2, 0.1, 0.05])
    f32 = np.array([0.5, -0.25, 0.125, 0.0625], dtype=np.float32)  # exact in float32
    runs = {}
    for name, inputs in (
        ("float64", (hold, f32.astype(np.float64))),
        ("list", (hold.tolist(), [float(v) for v in f32])),
        ("other", (np.repeat(hold, 2)[::2], f32)),
    ):
        loop = QuadrotorLoop()
        fasts = [loop.advance(inp, 20)[0] for inp in inputs]
        runs[name] = (loop.z.copy(), np.concatenate(fasts), loop.outputs()[1])
    for name in ("list", "other"):
        for got, want in zip(runs[name], runs["float64"], strict=True):
            assert np.array_equal(got, want), name
    with pytest.raises(ValueError):
        QuadrotorLoop().advance(np.zeros(3), 1)


def test_mode_switch_reaches_the_kernels():
    """LoopMode set on the loop is what the next evaluation uses: NAIVE applies the hold input as ū."""
    loop = QuadrotorLoop()
    hold = np.array([0.3, -0.2, 0.1, 0.05])
    loop.advance(hold, 1)
    passive_ubar = loop.outputs()[1]
    loop.mode = LoopMode.NAIVE
    assert loop.mode is LoopMode.NAIVE
    naive_ubar = loop.outputs()[1]
    assert np.array_equal(naive_ubar, hold) and not np.array_equal(passive_ubar, hold)
    loop.mode = LoopMode.PASSIVE
    assert np.array_equal(loop.outputs()[1], passive_ubar)
