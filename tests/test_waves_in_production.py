"""Production computes the wave transforms (16)/(17) with wavehil.shared.waves, the code test_waves tests.

These are not grep tests: each one runs the production object (the ground station's
:class:`WaveCompensator`, the vehicle's :class:`QuadrotorLoop` kernels) on random signals and
checks that its wave signals equal what :func:`plant_wave` / :func:`controller_wave` give for the
same inputs.  Where production and the tested functions share the per-channel primitives the
results are bit-identical, so the comparison is exact (tolerance 0); a re-derived formula with a
different operand order or a sign slip shows up as a mismatch on some random input.
"""

from __future__ import annotations

import numpy as np
import pytest

from wavehil.groundstation.compensator import WaveCompensator
from wavehil.shared.lag import LagGains
from wavehil.shared.waves import controller_wave, plant_wave
from wavehil.vehicle.quadrotor import LoopMode, QuadrotorLoop


@pytest.mark.parametrize("eps", [0.3, 6.0, 47.0])
@pytest.mark.parametrize("method", ["tustin", "ipesh"])
def test_compensator_wave_is_controller_wave_of_its_own_output(eps, method):
    rng = np.random.default_rng(12)
    comp = WaveCompensator(LagGains(), 0.02, eps, method=method)
    for _ in range(200):
        u = rng.normal(scale=3.0, size=4)
        r = rng.normal(scale=2.0, size=4)
        v = comp.step(u, r)
        v_ref, y_dp_ref = controller_wave(u, comp.y_c, eps)
        np.testing.assert_array_equal(v, v_ref)
        np.testing.assert_array_equal(comp.y_dp, y_dp_ref)
        np.testing.assert_array_equal(comp.e_c, r + y_dp_ref)


@pytest.mark.parametrize("eps", [0.5, 6.0, 30.0])
def test_vehicle_ubar_is_minus_plant_wave_effort(eps):
    # ū = −y_dc (r_p = 0) with y_dc of (16) evaluated at the held wave v_p and the current v̄.
    rng = np.random.default_rng(16)
    loop = QuadrotorLoop(mode=LoopMode.PASSIVE, epsilon=eps)
    for _ in range(30):
        v_p = rng.normal(scale=0.3, size=4)
        loop.advance(v_p, 5)
        vbar, ubar, _, _ = loop.outputs()
        _, y_dc = plant_wave(v_p, vbar, eps)
        np.testing.assert_array_equal(ubar, -y_dc)


@pytest.mark.parametrize("eps", [0.5, 6.0])
def test_vehicle_fast_samples_follow_plant_wave_outgoing(eps):
    # A fast sample is (1/√h)∫u_p dt over one step h with u_p of (16) = −v_p + √(2ε)v̄.  With
    # v_p held, ∫u_p dt / h lies within the range u_p takes over the step, up to the change of
    # v̄ inside the step; v̄ is smooth, so bounding by the endpoint values widened by
    # |Δu_p| (the same size as the curvature term of the RK4 quadrature) is safe and still
    # catches a wrong sign, gain or operand (those move the sample by O(|u_p|), not O(|Δu_p|)).
    rng = np.random.default_rng(17)
    loop = QuadrotorLoop(mode=LoopMode.PASSIVE, epsilon=eps)
    h = loop.config.step_s
    loop.advance(np.zeros(4), 50)
    for _ in range(20):
        v_p = rng.normal(scale=0.3, size=4)
        loop.advance(v_p, 1)  # hold the new input, then sample one step
        before = plant_wave(v_p, loop.outputs()[0], eps)[0]
        fast, _ = loop.advance(v_p, 1)
        after = plant_wave(v_p, loop.outputs()[0], eps)[0]
        mean = fast[0] / np.sqrt(h)
        spread = np.abs(after - before)
        assert np.all(mean >= np.minimum(before, after) - spread - 1e-12)
        assert np.all(mean <= np.maximum(before, after) + spread + 1e-12)
        assert np.any(np.abs(before) > 20 * (spread + 1e-12))  # the bound is tight: not vacuous
