"""The reference shaper (groundstation/shaper.py) and the big steps it makes flyable (issue #13 part 1).

Virtual-time runs through the simulator API: each is a few seconds of wall time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wavehil.app.simulator import SimConfig, simulate
from wavehil.groundstation.shaper import VEHICLE_DC_GAIN, ReferenceShaper, ShaperLimits, dc_compensation, plan_axis
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import ConfigError, LoopConfig
from wavehil.vehicle.params import VehicleConfig

T = 0.02
LIMITS = ShaperLimits()


def _run_shaper(limits: ShaperLimits, period: float, target, steps: int, start=(0.0, 0.0, 0.0, 0.0)):
    shaper = ReferenceShaper(limits, period, start)
    now, mean, vel = [], [], []
    for _ in range(steps):
        p, m = shaper.step(target)
        now.append(p)
        mean.append(m)
        vel.append(shaper.velocity.copy())
    return np.array(now), np.array(mean), np.array(vel)


@pytest.mark.parametrize(
    "target",
    [(50.0, 0.0, 0.0, 0.0), (-30.0, 40.0, -10.0, 3.1), (0.3, -0.01, 2.0, -0.2), (1e-9, 0.0, 0.0, 0.0)],
)
def test_limits_hold_and_the_target_is_reached_exactly(target):
    now, _, vel = _run_shaper(LIMITS, T, target, 4000)
    speeds = np.array(LIMITS.speeds)
    accels = np.array(LIMITS.accels)
    # 1e-12: rounding of sums of a few hundred terms of size ≤ 50
    assert np.all(np.abs(vel) <= speeds + 1e-12)
    assert np.all(np.abs(np.diff(vel, axis=0)) <= accels * T + 1e-12)
    # exactly at rest on the target, not asymptotically near it
    assert tuple(now[-1]) == tuple(target)
    assert np.all(vel[-1] == 0.0)
    # no overshoot: each axis moves monotonically towards its target from rest
    for i in range(4):
        path = now[:, i] * math.copysign(1.0, target[i] or 1.0)
        assert np.all(np.diff(path) >= -1e-12)


def test_travel_time_is_the_time_optimal_one():
    """50 m at 1.5 m/s and 1 m/s²: 1.5 s accelerating, 1.5 s braking, 50/1.5 − 1.5 s cruising."""
    now, _, _ = _run_shaper(LIMITS, T, (50.0, 0.0, 0.0, 0.0), 3000)
    arrival = np.argmax(now[:, 0] == 50.0) * T
    expected = 50.0 / 1.5 + 1.5
    assert abs(arrival - expected) <= T  # reached within the period the profile ends in


def test_grid_exactness_a_finer_grid_gives_the_same_reference():
    """The reference is one piecewise-quadratic function of time: sampled every T or every T/10, its
    values at the common grid points and its period means agree (to rounding, 1e-9 m)."""
    target = (12.0, -7.0, -4.0, 1.0)
    coarse_now, coarse_mean, _ = _run_shaper(LIMITS, T, target, 1000)
    fine_now, fine_mean, _ = _run_shaper(LIMITS, T / 10, target, 10000)
    np.testing.assert_allclose(coarse_now, fine_now[::10], atol=1e-9)
    np.testing.assert_allclose(coarse_mean, fine_mean.reshape(1000, 10, 4).mean(axis=1), atol=1e-9)


def test_mean_is_the_integral_of_the_profile():
    """Mean over a period from the closed form against a 2000-point midpoint rule (error ~1e-9)."""
    shaper = ReferenceShaper(LIMITS, 1.0, (0.0, 0.0, 0.0, 0.0))
    shaper.step((10.0, 0.0, 0.0, 0.0))
    p0, v0 = float(shaper.position[0]), float(shaper.velocity[0])
    segments = plan_axis(p0, v0, 10.0, LIMITS.horizontal_speed, LIMITS.horizontal_accel)
    _, mean = shaper.step((10.0, 0.0, 0.0, 0.0))
    ts = (np.arange(2000) + 0.5) / 2000

    def position(t):
        p, v, left = p0, v0, t
        for length, a in segments:
            tau = min(length, left)
            p, v, left = p + v * tau + 0.5 * a * tau * tau, v + a * tau, left - tau
        return p

    assert abs(mean[0] - np.mean([position(t) for t in ts])) < 1e-6


def test_live_retarget_mid_flight_brakes_and_turns_back_within_the_limits():
    shaper = ReferenceShaper(LIMITS, T, (0.0, 0.0, 0.0, 0.0))
    for _ in range(300):
        shaper.step((50.0, 0.0, 0.0, 0.0))
    assert shaper.velocity[0] == pytest.approx(1.5)
    previous = shaper.velocity.copy()
    for _ in range(3000):
        shaper.step((0.0, 0.0, 0.0, 0.0))
        assert abs(shaper.velocity[0] - previous[0]) <= LIMITS.horizontal_accel * T + 1e-12
        previous = shaper.velocity.copy()
    assert shaper.position[0] == 0.0 and shaper.velocity[0] == 0.0


def test_unlimited_limits_pass_the_setpoint_through():
    inf = math.inf
    now, mean, _ = _run_shaper(ShaperLimits(inf, inf, inf, inf, inf, inf), T, (5.0, 1.0, -2.0, 0.5), 3)
    np.testing.assert_array_equal(mean[0], (5.0, 1.0, -2.0, 0.5))
    np.testing.assert_array_equal(now[1], (5.0, 1.0, -2.0, 0.5))


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), True, "2"])
def test_bad_limits_are_refused_with_a_message(bad):
    with pytest.raises(ValueError, match="horizontal_speed"):
        ShaperLimits(horizontal_speed=bad)
    with pytest.raises(ConfigError, match="shape_speed_h"):
        LoopConfig(shape_speed_h=bad)


def test_loop_config_shaper_flags_round_trip():
    cfg = LoopConfig(shape_speed_h=2.0, shaper=False)
    assert LoopConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="shaper"):
        LoopConfig(shaper="yes")


def test_dc_gain_constants_are_the_vehicles():
    """P0 per axis from the continued fraction of the default gains (docs/theory.md §2.5), to 1e-12."""

    def chain_gain(gains, couplings):
        acc = gains[-1]
        for k, g in zip(reversed(gains[:-1]), reversed(couplings), strict=True):
            acc = k + g * g / acc
        return 1.0 / acc

    cfg = VehicleConfig()
    quad = cfg.quad
    ixx, _, izz = quad.inertia_kgm2
    p0_ne = chain_gain(cfg.gains.chain1, [1.0, quad.gravity, 1.0, 1 / ixx])
    p0_d = chain_gain(cfg.gains.chain2, [1.0, 1 / quad.mass_kg])
    p0_psi = chain_gain(cfg.gains.chain3, [1.0, 1 / izz])
    np.testing.assert_allclose(VEHICLE_DC_GAIN, (p0_ne, p0_ne, p0_d, p0_psi), rtol=1e-12)
    np.testing.assert_allclose(dc_compensation(0.002), 1 + 0.002 / np.array(VEHICLE_DC_GAIN), rtol=1e-15)


# ---------------------------------------------------------------------- closed loop, virtual time
def _fly(setpoint, duration, seed=0, **link):
    profile = LinkProfile(**link)
    config = SimConfig(duration_s=duration, setpoints=((1.0, setpoint),), up=profile, down=profile, seed=seed)
    return simulate(config).summary


@pytest.mark.parametrize(
    ("setpoint", "duration"),
    [((50.0, 0.0, 0.0, 0.0), 90.0), ((0.0, 0.0, -20.0, 0.0), 60.0), ((-30.0, 40.0, -10.0, 3.1), 120.0)],
)
def test_big_steps_on_a_perfect_link_are_reached(setpoint, duration):
    """Acceptance: stable, final error < 5 cm, final yaw error < 0.02 rad (the issue's bounds)."""
    s = _fly(setpoint, duration)
    print(setpoint, s["verdict"], s["final_error_m"], s["final_yaw_error_rad"], s["max_error_m"])
    assert s["stable"] and s["verdict"].startswith("ok")
    assert s["final_error_m"] < 0.05
    assert abs(s["final_yaw_error_rad"]) < 0.02
    assert s["rotor_saturated_steps"] == 0
    assert s["lemma1_margin"] >= 0.0  # the growing S^M bounds act inside Lemma 1 (docs/theory.md §2.6)
    assert s["ledger_holds"]


@pytest.mark.parametrize("setpoint", [(4.0, 0.0, 0.0, 0.0), (0.0, 0.0, -10.0, 0.0), (0.0, 0.0, -5.0, 0.0)])
def test_the_steps_that_flew_away_now_reach_the_setpoint(setpoint):
    """Before: 4 m north flew away (25 m off at 10 s), 10 m up flew away, 5 m up stalled 4.1 m short."""
    s = _fly(setpoint, 20.0)
    print(setpoint, s["verdict"], s["final_error_m"])
    assert s["verdict"].startswith("ok")
    assert s["final_error_m"] < 0.05


def test_the_verdict_measures_from_the_shaped_reference():
    """A 50 m step is no fly-away at t = 1 s: 5 s into it the vehicle is where the reference is."""
    s = _fly((50.0, 0.0, 0.0, 0.0), 5.0)
    print(s["verdict"], s["max_error_m"], s["final_position_ned"])
    assert s["verdict"].startswith("ok") and s["simulated_s"] == pytest.approx(5.0)
    assert s["max_error_m"] < 0.5  # tracking error from the shaped reference, not 50 m from the target
    assert 2.0 < s["final_position_ned"][0] < 6.0  # on its way: 1.5 m/s after 1.5 s of acceleration


@pytest.mark.parametrize("seed", [0, 6])
def test_big_step_under_delay_and_loss(seed):
    """Acceptance (issue #13): 20 m N, 10 m E, 5 m up at 500 ms and 20 % loss, 90 s: stable, < 10 cm.

    It tilted before the receivers kept an energy reserve (docs/theory.md §4.3): at 20 m the waves are
    tens of units, and a miss with no budget left emitted 0, a jolt of ε|v̄| in ū.  Seed 6 also has a
    run of 7 lost downlink samples, which engaged the failsafe (and its rejoin jolted) before the
    outage threshold's false-alarm rate went down to 1e-6 (docs/theory.md §7.1).
    """
    s = _fly((20.0, 10.0, -5.0, 0.0), 90.0, delay_ms=500.0, loss=0.2, seed=seed)
    print(seed, s["verdict"], s["final_error_m"], s["max_error_m"], s["rotor_saturated_s"], s["failsafe"])
    assert s["verdict"].startswith("ok") and s["final_error_m"] < 0.10
    assert s["ledger_holds"] and s["monitors"]["chain_holds"]
    assert s["failsafe"]["activations"] == 0  # a run of losses is bridged by the reserve, not by the failsafe


def _fixed_bound_filters():
    from dataclasses import replace

    from wavehil.vehicle.params import default_filters

    return tuple(tuple(replace(f, growth=None) for f in chain) for chain in default_filters(VehicleConfig().quad))


def test_without_growing_bounds_a_far_setpoint_saturates_at_rest_and_flies_away():
    """Negative control for docs/theory.md §2.6: shaped, but with the old fixed S^M bounds, 50 m north
    still flies away (the attitude reference's offset at rest exceeds 0.35 rad beyond ~3.9 m)."""
    vehicle = VehicleConfig(filters=_fixed_bound_filters())
    s = simulate(SimConfig(duration_s=60.0, setpoints=((1.0, (50.0, 0.0, 0.0, 0.0)),), vehicle=vehicle)).summary
    print(s["verdict"], s["max_error_m"])
    assert not s["verdict"].startswith("ok")


def test_growth_coefficients_are_validated_and_packed():
    from wavehil.vehicle.params import FilterParams
    from wavehil.vehicle.quadrotor import quadrotor_system

    with pytest.raises(ValueError, match="growth"):
        FilterParams(25.0, 0.9, ((-1.0, 1.0),), ((-1.0, 1.0),), growth=(-0.1,))
    with pytest.raises(ValueError, match="growth"):
        FilterParams(25.0, 0.9, ((-1.0, 1.0),), ((-1.0, 1.0),), growth=(0.1, 0.1))
    grown = quadrotor_system(VehicleConfig()).layout
    fixed = quadrotor_system(VehicleConfig(filters=_fixed_bound_filters())).layout
    n = fixed.mag_lo.shape[0]
    # without growth the layout is as before; with it, the coefficients follow the upper bounds
    assert fixed.mag_hi.shape == (n,) and grown.mag_hi.shape == (2 * n,)
    np.testing.assert_array_equal(grown.mag_hi[:n], fixed.mag_hi)
    assert grown.mag_hi[n] == pytest.approx(0.077)


# ---------------------------------------------------------------------- ξ anti-windup (docs/theory.md §2.6)
def _forced_saturation_filters(anti_windup: bool):
    """The old fixed S^M bounds (growth None): a step beyond ~3.9 m saturates the attitude reference at rest."""
    from dataclasses import replace

    from wavehil.vehicle.params import default_filters

    return tuple(
        tuple(replace(f, growth=None, anti_windup=anti_windup) for f in chain)
        for chain in default_filters(VehicleConfig().quad)
    )


@pytest.mark.parametrize("north", [4.0, 10.0])
def test_anti_windup_keeps_lemma1_and_removes_the_fly_away_of_a_saturated_filter(north):
    """Forced saturation: with fixed S^M bounds 4 m and 10 m north fly away (ξ absorbs the clipped
    deficit and the vehicle cruises; the issue's first report).  With the slack-gated conditional
    integration of ξ the same steps are reached, and Lemma 1 holds over every window: its margin never
    falls below its start (tolerance 1e-9: rounding of the integrated supply, docs/theory.md §4.6)."""
    cfg = dict(duration_s=60.0, setpoints=((1.0, (north, 0.0, 0.0, 0.0)),))
    before = simulate(SimConfig(**cfg, vehicle=VehicleConfig(filters=_forced_saturation_filters(False)))).summary
    after = simulate(SimConfig(**cfg, vehicle=VehicleConfig(filters=_forced_saturation_filters(True)))).summary
    print(north, before["verdict"], before["simulated_s"], "|", after["verdict"], after["final_error_m"])
    assert before["verdict"].startswith("fly-away")
    assert after["verdict"].startswith("ok") and after["simulated_s"] == pytest.approx(60.0)
    # 10 cm: the saturated equilibrium is approached slowly (5.7 cm at 60 s for 10 m, 0.4 cm for 4 m)
    assert after["final_error_m"] < 0.10
    assert after["rotor_saturated_steps"] == 0
    assert after["lemma1_holds"] and after["lemma1_margin_min"] >= -1e-9


def test_anti_windup_is_validated_and_packed_after_the_rate_bounds():
    from wavehil.vehicle.params import FilterParams
    from wavehil.vehicle.quadrotor import quadrotor_system

    with pytest.raises(ValueError, match="anti_windup"):
        FilterParams(25.0, 0.9, ((-1.0, 1.0),), ((-1.0, 1.0),), anti_windup=1)  # type: ignore[arg-type]
    off = quadrotor_system(VehicleConfig(filters=_forced_saturation_filters(False))).layout
    on = quadrotor_system(VehicleConfig(filters=_forced_saturation_filters(True))).layout
    n = off.mag_lo.shape[0]
    # off (the default): the layout is as before; on: one switch per filter component after the bounds
    assert off.rate_lo.shape == (n,) and on.rate_lo.shape == (2 * n,)
    np.testing.assert_array_equal(on.rate_lo[:n], off.rate_lo)
    assert np.all(on.rate_lo[n:] == 1.0)


def test_anti_windup_flag_reaches_every_command_filter():
    """`--anti-windup` (LoopConfig.anti_windup) turns on the conditional integration on every filter of
    the vehicle's loop; off by default, where the kernel is the one without it, bit for bit."""
    import argparse

    from wavehil.shared.config import LoopConfig, add_loop_config_flags, loop_flag_changes
    from wavehil.shared.mavcodec import MavlinkWaveCodec
    from wavehil.vehicle.node import VehicleNode
    from wavehil.vehicle.quadrotor import CHANNELS

    codec = MavlinkWaveCodec(CHANNELS, system_id=1)
    off = VehicleNode(LoopConfig(), codec)
    on = VehicleNode(LoopConfig(anti_windup=True), codec)
    assert not any(f.anti_windup for chain in off.loop.config.resolved_filters() for f in chain)
    assert all(f.anti_windup for chain in on.loop.config.resolved_filters() for f in chain)
    parser = argparse.ArgumentParser()
    add_loop_config_flags(parser)
    assert loop_flag_changes(parser.parse_args(["--anti-windup"])) == {"anti_windup": True}
    assert loop_flag_changes(parser.parse_args([])) == {}


def _bits(x) -> bytes:
    return np.asarray(x, dtype=np.float64).tobytes()


@pytest.mark.parametrize(
    "limits",
    [
        LIMITS,
        ShaperLimits(math.inf, 1.0, 1.0, math.inf, math.inf, math.inf),
        ShaperLimits(0.7, 3.0, 0.2, 0.1, 2.0, 0.3),
    ],
)
def test_the_float_state_and_the_rest_shortcut_give_the_array_steps_results(limits):
    """Three shapers fly the same targets: one read as arrays every step (its state the arrays, the
    form tests/test_loop_speed_paths.py holds to the old array-based step), one stepped by
    :meth:`step` and one by :meth:`step_values` (schedule-like tuples, so its rest shortcut
    serves the held targets), never read until the end.  Bit for bit equal references, states,
    through a live limit change and a resumed state, the sign of zero included."""
    start = (0.0, -0.0, -1.0, 0.25)
    arrays, floats, values = (ReferenceShaper(limits, T, start) for _ in range(3))
    rng = np.random.default_rng(3)
    target = start
    served = 0  # steps the rest shortcut answered
    for k in range(2400):
        if k % 400 == 0:  # a new target now and then, held long enough to arrive and rest on it
            target = tuple(np.round(rng.uniform(-3, 3, 4), int(rng.integers(0, 3))).tolist())
            if k % 800 == 0:
                target = (target[0], -0.0, 0.0, target[3])
        if k == 1000:  # a live limit change, at rest or on the way
            for shaper in (arrays, floats, values):
                shaper.set_limits(ShaperLimits(horizontal_speed=0.3))
        if k == 1500:  # a restarted station resumes at the vehicle's pose, moving
            pose, rate = (1.0, 2.0, -0.0, 0.5), (0.1, 0.0, -0.2, 0.0)
            arrays.position[:], arrays.velocity[:] = pose, rate
            floats.set_state(pose, rate)
            values.set_state(pose, rate)
        served += values._rest is not None and values._rest[0] is target
        a_now, a_mean = arrays.step(target)
        f_now, f_mean = floats.step(np.array(target))
        v_now, v_mean = values.step_values(target)
        assert _bits(a_now) == _bits(f_now) == _bits(v_now), k
        assert _bits(a_mean) == _bits(f_mean) == _bits(v_mean), k
        assert _bits(arrays.position) + _bits(arrays.velocity) != b""  # read every step: the arrays are its state
        assert arrays.moving == floats.moving == values.moving, k
    assert served > 100  # the held targets (every case's limits are finite after the change at k = 1000)
    for shaper in (floats, values):  # read at last
        assert _bits(shaper.position) == _bits(arrays.position) and _bits(shaper.velocity) == _bits(arrays.velocity)


def test_the_rest_shortcut_does_not_outlive_a_change_of_state():
    """At rest on a target, a new state (resumed, or written into the arrays) is flown from, not skipped."""
    target = (2.0, 0.0, -1.0, 0.0)
    shaper = ReferenceShaper(LIMITS, T, (0.0, 0.0, 0.0, 0.0))
    for _ in range(400):
        shaper.step_values(target)
    now, mean = shaper.step_values(target)
    assert now == list(target) and not shaper.moving  # resting on it
    shaper.set_state((1.0, 0.0, -1.0, 0.0), (0.0, 0.0, 0.0, 0.0))
    now, mean = shaper.step_values(target)
    assert now[0] == 1.0 and 1.0 < mean[0] < 1.01 and shaper.moving
    for _ in range(200):
        shaper.step_values(target)
    assert shaper.step_values(target)[0] == list(target)
    shaper.position[0] = 1.5  # the arrays, once read, are the state
    assert shaper.step_values(target)[0][0] == 1.5 and shaper.position[0] > 1.5
    with pytest.raises(ValueError, match="4 entries"):
        shaper.set_state((0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
