"""The plant's disturbance models against their defining statistics (vehicle/disturbances.py).

Every expected value here is computed independently of the code under test: the Dryden parameters
by hand from MIL-HDBK-1797's formulas, the spectra from their closed forms, the gust from its
definition.  Statistical tolerances are stated where they are used, sized from the number of
independent samples (about four standard errors).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wavehil.vehicle.disturbances import (
    DrydenTurbulence,
    Gust,
    SensorNoise,
    SensorNoiseSpec,
    TurbulenceLevel,
    WindField,
    WindSpec,
    dryden_parameters,
    dryden_psd,
    parse_sensor_noise,
)


def test_dryden_parameters_match_the_handbook_formulas_by_hand():
    # moderate (W20 = 30 kt = 15.433 m/s) at 10 m = 32.808 ft: 0.177 + 0.000823·32.808 = 0.204001;
    # σ_w = 1.5433 m/s, σ_u = σ_w/0.204001^0.4 = 2.9148 m/s, L_u = 32.808 ft/0.204001^1.2 = 221.02 ft
    sigma, length = dryden_parameters(TurbulenceLevel.MODERATE, 10.0)
    assert sigma == pytest.approx([2.9148, 2.9148, 1.54333], rel=2e-4)
    assert length == pytest.approx([67.366, 67.366, 10.0], rel=2e-4)
    light, _ = dryden_parameters(TurbulenceLevel.LIGHT, 10.0)
    severe, _ = dryden_parameters(TurbulenceLevel.SEVERE, 10.0)
    assert light == pytest.approx(sigma / 2) and severe == pytest.approx(sigma * 1.5)
    # below 10 ft the model is used at 10 ft
    assert dryden_parameters(TurbulenceLevel.LIGHT, 0.0)[1][2] == pytest.approx(10 * 0.3048)
    with pytest.raises(ValueError, match="altitude"):
        dryden_parameters(TurbulenceLevel.LIGHT, -1.0)


@pytest.mark.parametrize("component", ["u", "w"])
def test_each_spectrum_integrates_to_its_variance(component):
    # ∫₀^∞ Φ dω = σ² by the closed forms (trapezoid on a log grid; 1e-3 covers the truncated tails)
    omega = np.logspace(-5, 5, 200001)
    psd = dryden_psd(omega, 2.0, 30.0, 5.0, component)
    area = float(np.sum(0.5 * (psd[1:] + psd[:-1]) * np.diff(omega)))
    assert area == pytest.approx(4.0, rel=1e-3)


def _welch(x: np.ndarray, dt: float, nseg: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD per rad/s (Hann window, 50 % overlap), written out so the test depends on numpy only."""
    window = np.hanning(nseg)
    scale = 1.0 / (np.sum(window**2) / dt)  # per Hz, then one-sided and per rad/s below
    segments = [x[i : i + nseg] for i in range(0, len(x) - nseg + 1, nseg // 2)]
    power = np.mean([np.abs(np.fft.rfft(window * (s - s.mean()))) ** 2 for s in segments], axis=0) * scale
    freq_hz = np.fft.rfftfreq(nseg, dt)
    return 2 * math.pi * freq_hz, 2.0 * power / (2 * math.pi)


def test_turbulence_has_the_dryden_variance_correlation_and_spectra():
    dt = 0.05
    turb = DrydenTurbulence(TurbulenceLevel.MODERATE, dt, seed=3, altitude_m=10.0, airspeed_m_s=5.0)
    x = turb.next(1 << 18)  # 13107 s
    sigma, length = turb.sigma, turb.length_m
    # variance: the record holds 13107 s / (2 L/V) ≈ 490 independent stretches of u (L_u/V = 13.5 s),
    # so the relative standard error of σ² is about sqrt(2/490) = 6 %: 25 % is four of them
    assert x.std(axis=0) == pytest.approx(sigma, rel=0.25 / 2)
    # u's autocorrelation is exactly exponential: e^(−1) at τ = L_u/V (± 0.1: ~4 standard errors)
    lag = int(round(length[0] / 5.0 / dt))
    u = x[:, 0] - x[:, 0].mean()
    rho = float(np.dot(u[:-lag], u[lag:]) / np.dot(u, u))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.1)
    # spectra: segments long enough to resolve ωL/V ≈ 0.1 (u: 819 s, 31 of them; w: 102 s, 255), so the
    # PSD's relative error per bin is 18 % and 6 %, and less over the several bins of a band; bins are
    # grouped around the corner ωL/V = 1 and compared with the closed forms within 25 %
    for k, comp, nseg in ((0, "u", 16384), (2, "w", 2048)):
        om, psd = _welch(x[:, k], dt, nseg)
        xs = om * length[k] / 5.0
        for lo, hi in ((0.3, 1.0), (1.0, 3.0), (3.0, 10.0)):
            band = (xs >= lo) & (xs < hi)
            assert band.sum() >= 2, (comp, lo, hi)
            ratio = psd[band].mean() / dryden_psd(om[band], sigma[k], length[k], 5.0, comp).mean()
            assert ratio == pytest.approx(1.0, abs=0.25), (comp, lo, hi, ratio)
    # the two shapes differ: at ωL/V = 3 the v/w form is (1+27)/(1+9)² = 0.28 of its DC value, u's is 0.1
    assert dryden_psd(3.0, 1.0, 1.0, 1.0, "w") / dryden_psd(0.0, 1.0, 1.0, 1.0, "w") == pytest.approx(0.28)
    assert dryden_psd(3.0, 1.0, 1.0, 1.0, "u") / dryden_psd(0.0, 1.0, 1.0, 1.0, "u") == pytest.approx(0.1)


def test_turbulence_is_seeded_and_chunking_does_not_change_it():
    a = DrydenTurbulence(TurbulenceLevel.LIGHT, 0.02, seed=5)
    b = DrydenTurbulence(TurbulenceLevel.LIGHT, 0.02, seed=5)
    c = DrydenTurbulence(TurbulenceLevel.LIGHT, 0.02, seed=6)
    whole = a.next(300)
    assert np.array_equal(np.vstack([b.next(100), b.next(1), b.next(199)]), whole)
    assert not np.allclose(c.next(300), whole)


def test_gust_is_one_minus_cosine():
    g = Gust(2.0, 4.0, (3.0, 0.0, -1.0))
    t = np.array([0.0, 1.999, 2.0, 3.0, 4.0, 5.0, 6.0, 6.001, 10.0])
    v = g.at(t)
    # ½A(1 − cos 2π(t − 2)/4): 0 at the ends, A/2 at the quarter points, A at the middle
    assert v[:, 0] == pytest.approx([0, 0, 0, 1.5, 3.0, 1.5, 0, 0, 0], abs=1e-12)
    assert v[:, 2] == pytest.approx(-v[:, 0] / 3.0, abs=1e-12)
    # its integral is A·T/2
    tt = np.linspace(0, 10, 100001)
    assert float(np.trapezoid(g.at(tt)[:, 0], tt)) == pytest.approx(6.0, rel=1e-6)
    for bad in ((-1.0, 1.0, (1, 0, 0)), (0.0, 0.0, (1, 0, 0)), (0.0, 1.0, (1, math.nan, 0))):
        with pytest.raises(ValueError):
            Gust(*bad)


def test_wind_field_sums_steady_gusts_and_turbulence_in_the_mean_wind_frame():
    calm = WindSpec()
    assert calm.calm and not WindSpec(steady=(0, 3, 0)).calm
    steady = WindField(WindSpec(steady=(0.0, 3.0, 0.0), gusts=(Gust(1.0, 2.0, (0.0, 0.0, 1.0)),)), dt=0.5)
    v = steady.next(8)  # t = 0, 0.5, …, 3.5
    assert v[:, 1] == pytest.approx([3.0] * 8) and v[:, 0] == pytest.approx([0.0] * 8)
    assert v[:, 2] == pytest.approx([0, 0, 0, 0.5, 1.0, 0.5, 0, 0], abs=1e-12)  # 1 s to 3 s, peak at 2 s
    # turbulence convected with a 12 m/s east wind: the along-wind component u (σ_u > σ_w) lies east
    field = WindField(WindSpec(steady=(0.0, 12.0, 0.0), turbulence=TurbulenceLevel.SEVERE, seed=2), dt=0.05)
    assert field.turbulence is not None and field.turbulence.airspeed_m_s == pytest.approx(12.0)
    x = field.next(1 << 16) - np.array([0.0, 12.0, 0.0])
    # the mean wind is still 12 m/s east: its error over 3277 s is a few tenths of σ_u/sqrt(records)
    assert x.mean(axis=0) == pytest.approx([0, 0, 0], abs=0.6)
    # u along east, v along north (to its left: the frame turned by +90°): both σ_u, w down σ_w
    sigma = field.turbulence.sigma
    assert x.std(axis=0) == pytest.approx([sigma[1], sigma[0], sigma[2]], rel=0.25)


def test_sensor_noise_has_its_bias_and_standard_deviation():
    spec = SensorNoiseSpec(position=0.02, velocity=0.05, attitude=0.01, rate=0.0, position_bias=(0.1, 0, -0.1), seed=4)
    x = SensorNoise(spec).next(40000)
    # 40000 white samples: the standard error of a mean is σ/200, of a σ estimate 0.35 %; 4 of each
    assert x.mean(axis=0)[:3] == pytest.approx([0.1, 0.0, -0.1], abs=4 * 0.02 / 200)
    assert x.std(axis=0) == pytest.approx(spec.sigmas, rel=0.014, abs=1e-15)
    assert np.all(x[:, 9:] == 0.0), "rates exact: σ = 0 and no bias"
    assert np.array_equal(SensorNoise(spec).next(10), SensorNoise(spec).next(10))
    assert SensorNoiseSpec().exact and not spec.exact


def test_sensor_noise_is_white_seeded_and_the_same_in_any_chunking():
    spec = SensorNoiseSpec(position=0.02, velocity=0.05, attitude=0.005, rate=0.001, seed=11)
    n = 40000
    x = (SensorNoise(spec).next(n) - spec.biases) / spec.sigmas  # standardised: unit white noise if right
    # white: the lag-1 autocorrelation of each axis and the correlation between axes are 0 within
    # 4 standard errors, 4/sqrt(n) = 0.02
    lag1 = [float(np.dot(x[:-1, k], x[1:, k]) / np.dot(x[:, k], x[:, k])) for k in range(12)]
    assert np.max(np.abs(lag1)) < 4 / math.sqrt(n), lag1
    corr = np.corrcoef(x.T) - np.eye(12)
    assert np.max(np.abs(corr)) < 4 / math.sqrt(n)
    # seeded: the same seed the same stream, another seed another; drawn 1, 7 or 992 rows at a time
    # (the real-time vehicle steps one h at a time, the simulator a block) or in place, the same numbers
    a, b = SensorNoise(spec), SensorNoise(spec)
    whole = a.next(1000)
    parts = [b.next(1), b.next(7), np.empty((992, 12))]
    b.fill(parts[2])
    assert np.array_equal(np.vstack(parts), whole)
    other = SensorNoise(SensorNoiseSpec(position=0.02, velocity=0.05, attitude=0.005, rate=0.001, seed=12))
    assert not np.any(other.next(1000) == whole)
    # switching a group on does not change another group's stream
    only_position = SensorNoise(SensorNoiseSpec(position=0.02, seed=11)).next(1000)
    assert np.array_equal(only_position[:, :3], whole[:, :3])


def test_text_forms_and_their_errors():
    import argparse

    from wavehil.shared.config import _air_flag, _gusts_flag  # what --wind and --gust read

    assert _air_flag("1,-2,0.5") == (1.0, -2.0, 0.5)
    assert _gusts_flag("10:2.5:0,4,0") == ((10.0, 2.5, 0.0, 4.0, 0.0),)
    spec = parse_sensor_noise("position=0.02, attitude=0.005, velocity_bias=0.1/0/0", seed=9)
    assert (spec.position, spec.attitude, spec.velocity_bias, spec.seed) == (0.02, 0.005, (0.1, 0.0, 0.0), 9)
    for bad, error, match in (
        (lambda: _air_flag("1,2"), argparse.ArgumentTypeError, "three numbers"),
        (lambda: _air_flag("1,x,2"), argparse.ArgumentTypeError, "N,E,D"),
        (lambda: _air_flag("1,nan,2"), argparse.ArgumentTypeError, "finite"),
        (lambda: _gusts_flag("10:2"), argparse.ArgumentTypeError, "START:DURATION"),
        (lambda: _gusts_flag("a:2:1,0,0"), argparse.ArgumentTypeError, "could not convert"),
        (lambda: _gusts_flag("1:-2:1,0,0"), argparse.ArgumentTypeError, "duration > 0"),
        (lambda: parse_sensor_noise("altitude=0.1"), ValueError, "KEY=SIGMA"),
        (lambda: parse_sensor_noise("position=-1"), ValueError, r"in \[0, 10\]"),
        (lambda: parse_sensor_noise("position=abc"), ValueError, "bad value"),
        (lambda: parse_sensor_noise("rate_bias=1/2"), ValueError, "bad value"),
        (lambda: parse_sensor_noise("rate=inf"), ValueError, "finite"),
        (lambda: parse_sensor_noise("attitude=2"), ValueError, r"in \[0, 1\]"),
        (lambda: parse_sensor_noise("position=1,position=2"), ValueError, "twice"),
    ):
        with pytest.raises(error, match=match):
            bad()


# --------------------------------------------------------------------------- in the loop
def _fly_in(air_spec: WindSpec | None, delay_ms: float = 0.0, loss: float = 0.0, drag: float = 0.2):
    """A 40 s virtual-time run to 1, 0.5, -1 (yaw 0.3) at 1 s in the given air; (summary, errors after 10 s)."""
    from wavehil.app.simulator import COLUMNS, SimConfig, Simulation
    from wavehil.netem.model import LinkProfile

    link = LinkProfile(delay_ms=delay_ms, loss=loss)
    cfg = SimConfig(duration_s=40.0, setpoints=((1.0, (1.0, 0.5, -1.0, 0.3)),), up=link, down=link, seed=0)
    sim = Simulation(cfg)
    if air_spec is not None:
        sim.vehicle_node.set_air(WindField(air_spec, cfg.loop.period_s), drag)
    result = sim.run()
    col = {c: i for i, c in enumerate(COLUMNS)}
    rows = result.rows
    err = np.linalg.norm(rows[:, [col["n"], col["e"], col["d"]]] - np.array([1.0, 0.5, -1.0]), axis=1)
    return result.summary, err[rows[:, col["t"]] > 10.0]


def test_calm_air_leaves_the_plant_bit_for_bit_and_wind_moves_it():
    calm, calm_err = _fly_in(None)
    zero, zero_err = _fly_in(WindSpec(), drag=0.0)
    assert np.array_equal(calm_err, zero_err) and calm["final_error_m"] == zero["final_error_m"]
    windy, windy_err = _fly_in(WindSpec(steady=(3.0, 0.0, 0.0)))
    assert not np.array_equal(calm_err, windy_err), "a 3 m/s wind through 0.2 N·s/m of drag must push the vehicle"


def test_steady_wind_is_rejected_to_the_final_error_target():
    """Issue #17 part 3: steady 3 m/s wind, final error < 5 cm.  The lag's DC gain 1/ε_b = 500 is the
    integral action: measured 0.13 mm with c_d = 0.2 N·s/m (a 0.6 N push on the 0.5 kg airframe)."""
    summary, err = _fly_in(WindSpec(steady=(3.0, 0.0, 0.0)))
    print("steady 3 m/s: final", summary["final_error_m"], "max after 10 s", err.max())
    assert summary["stable"] and summary["final_error_m"] < 0.05 and summary["ledger_holds"]


@pytest.mark.parametrize(
    "delay_ms,loss,rms_limit",
    [(0.0, 0.0, 0.10), (250.0, 0.1, 0.25), (500.0, 0.2, None)],
    ids=["perfect", "250ms+10%", "500ms+20%"],
)
def test_moderate_turbulence_is_rejected(delay_ms, loss, rms_limit):
    """Issue #17 part 3: moderate turbulence, RMS error < 10 cm on a perfect link, < 25 cm at 250 ms +
    10 % loss, stable at 500 ms + 20 % (measured 2.6, 3.4 and 4.1 cm RMS with seed 1)."""
    summary, err = _fly_in(WindSpec(turbulence=TurbulenceLevel.MODERATE, seed=1), delay_ms, loss)
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"moderate turbulence at {delay_ms:g} ms + {loss:.0%}: RMS {rms:.4f} m, max {err.max():.3f} m")
    assert summary["stable"] and summary["ledger_holds"], "the wind acts on the plant only: the ledgers hold"
    if rms_limit is not None:
        assert rms < rms_limit


# --------------------------------------------------------------------------- flags, files, summaries
def test_loop_config_carries_the_air_and_round_trips_through_json():
    import json

    from wavehil.shared.config import ConfigError, LoopConfig

    cfg = LoopConfig(wind=[3, 0, 0], gusts=[[5, 2, 0, 4, 0]], turbulence="moderate", turbulence_seed=2)
    assert cfg.wind == (3.0, 0.0, 0.0) and cfg.gusts == ((5.0, 2.0, 0.0, 4.0, 0.0),) and not cfg.calm
    assert LoopConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg  # what `up` hands its processes
    assert LoopConfig().calm and LoopConfig().air_dict() is None
    for bad, match in (
        ({"wind": (1, 2)}, "three numbers"),
        ({"wind": (0, 0, 99)}, "±50"),
        ({"gusts": ((1, 0, 1, 0, 0),)}, "duration > 0"),
        ({"gusts": ((1, 1, 1, 0),)}, "START|start_s"),
        ({"turbulence": "strong"}, "one of none, light, moderate, severe"),
        ({"turbulence_seed": -1}, ">= 0"),
        ({"drag_ns_m": float("nan")}, "finite"),
    ):
        with pytest.raises(ConfigError, match=match):
            LoopConfig(**bad)


def test_vehicle_node_flies_in_the_configured_air():
    from wavehil.shared.config import LoopConfig
    from wavehil.shared.mavcodec import MavlinkWaveCodec
    from wavehil.vehicle.node import VehicleNode
    from wavehil.vehicle.quadrotor import CHANNELS, P_CD, P_WN

    codec = MavlinkWaveCodec(CHANNELS, system_id=1)
    calm = VehicleNode(LoopConfig(), codec)
    assert calm.air is None and calm.loop.params[P_CD] == 0.0
    windy = VehicleNode(LoopConfig(wind=(0, 3, 0), drag_ns_m=0.3), codec)
    windy.receive(0, 0.0, [])
    assert windy.loop.params[P_CD] == 0.3 and list(windy.loop.params[P_WN : P_WN + 3]) == [0.0, 3.0, 0.0]


def test_sim_flags_and_summary_of_a_windy_run(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "s.json"
    cmd = [sys.executable, "-m", "wavehil", "sim", "--duration", "4", "--setpoint", "1:1,0,-1,0"]
    run = subprocess.run(
        [*cmd, "--wind", "3,0,0", "--gust", "2:1:0,2,0", "--json", str(out)], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    s = json.loads(out.read_text())
    assert s["air"]["wind"] == [3.0, 0.0, 0.0] and s["air"]["gusts"] == [[2.0, 1.0, 0.0, 2.0, 0.0]]
    assert s["lemma1_holds"] is None and s["ledger_holds"] is True
    assert "air           wind 3,0,0 m/s  gusts 1" in run.stdout
    for flag, value, match in (
        ("--wind", "3,0", "expected N,E,D"),
        ("--gust", "2:0:1,0,0", "duration > 0"),
        ("--turbulence", "strong", "invalid choice"),
    ):
        bad = subprocess.run([*cmd, flag, value], capture_output=True, text=True)
        assert bad.returncode == 2 and match in bad.stderr, bad.stderr


def test_scenario_air_table(tmp_path):
    from wavehil.app.scenario import ScenarioError, load_scenario

    path = tmp_path / "windy.toml"
    path.write_text(
        "[air]\nwind = [0, 2, 0]\nturbulence = 'light'\nturbulence_seed = 4\n"
        "gusts = [{t = 3.0, duration = 1.5, peak = [1, 0, 0]}]\n[criteria]\nstable = true\n"
    )
    loop = load_scenario(str(path)).sim_config.loop
    assert (loop.wind, loop.turbulence, loop.turbulence_seed) == ((0.0, 2.0, 0.0), "light", 4)
    assert loop.gusts == ((3.0, 1.5, 1.0, 0.0, 0.0),)
    for body, key in (
        ("[air]\nwind = [0, 2]\n", "air.wind"),
        ("[air]\ngusts = [{t = 3.0, peak = [1, 0, 0]}]\n", "air.gusts[0]"),
        ("[air]\nturbulence = 'gale'\n", "air.turbulence"),
        ("[air]\nbreeze = 1\n", "air.breeze"),
    ):
        path.write_text(body + "[criteria]\nstable = true\n")
        with pytest.raises(ScenarioError) as info:
            load_scenario(str(path))
        assert info.value.key == key, str(info.value)


# --------------------------------------------------------------------------- sensor noise in the loop
MODERATE_NOISE = "position=0.02,velocity=0.05,attitude=0.005,rate=0.001"


def test_the_controller_reads_the_true_state_plus_the_noise_and_the_plant_stays_true():
    """The kernel's own measured state (the buffer the controller's triangular state is built from) is
    the true state plus this step's generator row, exactly: (s + n) − s = n to within one rounding of
    s (|s| ≤ 2 here, so 1e-15)."""
    from wavehil.vehicle.quadrotor import N_PLANT, QuadrotorLoop, to_triangular

    spec = SensorNoiseSpec(position=0.02, velocity=0.05, attitude=0.005, rate=0.001, attitude_bias=(0.01, 0, 0))
    reference = SensorNoise(spec).next(41)  # the stream the loop must read, drawn independently
    loop = QuadrotorLoop(start_ned=(0.0, 0.0, -1.0))
    loop.set_sensor_noise(SensorNoise(spec))
    hold = np.array([0.3, -0.2, 0.1, 0.05])
    for steps_done, chunk in ((0, 0), (20, 20), (21, 1), (40, 19)):
        loop.advance(hold, chunk)
        true = loop.z[:N_PLANT].copy()
        measured = loop.measured_state()
        assert np.allclose(measured[:12] - true[:12], reference[steps_done], rtol=0, atol=1e-15), steps_done
        assert np.array_equal(measured[12:], true[12:]), "the rotor thrusts are not sensed"
        # the controller's triangular state is the measured one's (chain 1, 2, 3 levels): the kernel's
        # evaluation at this state (outputs) builds it from its own s + n, bit for bit measured_state()'s
        loop.outputs()
        x_true = np.zeros(loop.layout.n_state)
        x_meas = np.zeros(loop.layout.n_state)
        to_triangular(true, loop.params, x_true)
        to_triangular(measured, loop.params, x_meas)
        assert np.array_equal(loop._ws[0], x_meas) and not np.array_equal(x_meas, x_true)
    assert np.array_equal(loop.position, loop.z[0:3]), "the state reported (telemetry, rows) is the true one"


def test_noise_off_is_the_exact_loop_bit_for_bit():
    """Exact sensors run the old kernel path; a generator that adds only zeros runs the noisy path and
    must give the same bits (the noise is the path's only change)."""
    from wavehil.app.simulator import SimConfig, Simulation
    from wavehil.shared.config import LoopConfig

    setpoints = ((0.5, (1.0, 0.5, -1.0, 0.3)),)
    exact = Simulation(SimConfig(duration_s=3.0, setpoints=setpoints)).run()
    named_off = Simulation(SimConfig(duration_s=3.0, setpoints=setpoints, loop=LoopConfig(sensor_noise="none"))).run()
    zeros = Simulation(SimConfig(duration_s=3.0, setpoints=setpoints))
    zeros.vehicle_node.loop.set_sensor_noise(SensorNoise(SensorNoiseSpec()))  # σ = 0, bias 0: adds +0.0
    zero_rows = zeros.run().rows
    assert exact.rows.tobytes() == named_off.rows.tobytes() == zero_rows.tobytes()
    assert exact.summary["sensors"] is None and exact.summary["lemma1_holds"] is True


def test_per_step_and_per_block_read_the_same_noise():
    """The real-time vehicle steps once per h, the simulator once per block: with noise, the same bits."""
    from wavehil.shared.config import LoopConfig
    from wavehil.shared.mavcodec import MavlinkWaveCodec
    from wavehil.vehicle.node import VehicleNode
    from wavehil.vehicle.quadrotor import CHANNELS

    config = LoopConfig(sensor_noise=MODERATE_NOISE, sensor_noise_seed=3)
    codec = MavlinkWaveCodec(CHANNELS, system_id=1)
    per_step, per_block = VehicleNode(config, codec), VehicleNode(config, codec)
    for node in (per_step, per_block):
        node.hold_input[:] = (0.2, 0.1, -0.1, 0.0)
    for _ in range(60):  # 1.2 s, 1200 steps: past the first refill of the 1024-row buffer
        for idx in range(config.ratio):
            per_step.step(idx)
        per_block.advance_block()
    np.testing.assert_array_equal(per_step.loop.z, per_block.loop.z)
    exact = VehicleNode(LoopConfig(), codec)
    exact.hold_input[:] = per_block.hold_input
    for _ in range(60):
        exact.advance_block()
    assert not np.array_equal(exact.loop.z, per_block.loop.z), "the noise must reach the plant through the controller"


def _fly_noisy(noise: str, seed: int = 0, duration_s: float = 30.0):
    from wavehil.app.simulator import COLUMNS, SimConfig, Simulation
    from wavehil.shared.config import LoopConfig

    loop = LoopConfig(sensor_noise=noise, sensor_noise_seed=seed)
    cfg = SimConfig(duration_s=duration_s, setpoints=((1.0, (1.0, 0.5, -1.0, 0.3)),), loop=loop)
    result = Simulation(cfg).run()
    col = {c: i for i, c in enumerate(COLUMNS)}
    rows = result.rows
    late = rows[rows[:, col["t"]] > 10.0]
    return result.summary, late[:, [col["n"], col["e"], col["d"]]]


def test_a_position_bias_moves_the_true_vehicle_by_minus_the_bias():
    """The controller drives the *measured* position to the setpoint, so a bias b leaves the true
    vehicle at setpoint − b: the defining effect of a bias, and proof that it reaches the controller.
    Integral action makes it exact at rest: within 2 mm (measured 0.1 mm) after 30 s."""
    summary, ned = _fly_noisy("position_bias=0.1/-0.05/0.02")
    final = ned[-1]
    print("biased: final true position", final, "summary final error", summary["final_error_m"])
    assert np.allclose(final, [0.9, 0.55, -1.02], atol=2e-3)
    assert summary["stable"] and summary["ledger_holds"] and summary["lemma1_holds"] is None


def test_moderate_sensor_noise_stays_stable_within_a_stated_rms_error():
    """Moderate noise (2 cm, 5 cm/s, 5 mrad, 1 mrad/s white at 1 kHz): stable, every ledger holding,
    RMS error of the true position after 10 s below 2 cm (measured 4 mm with seed 0; the bound is the
    target's 5× margin, and an order of magnitude under the turbulence targets of issue #17).  The
    rates are the sensitive group: the backstepping law feeds p, q, r into the rotor commands with a
    gain of 123 and 255 N per rad/s (docs/theory.md §7.3)."""
    summary, ned = _fly_noisy(MODERATE_NOISE)
    err = np.linalg.norm(ned - np.array([1.0, 0.5, -1.0]), axis=1)
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"moderate sensor noise: RMS {rms:.4f} m, max {err.max():.4f} m, verdict {summary['verdict']}")
    assert summary["stable"] and summary["ledger_holds"], "the noise enters the controller, not a port"
    assert summary["lemma1_holds"] is None and summary["sensors"]["position"] == 0.02
    assert 1e-4 < rms < 0.02, "noise that reaches the controller moves the vehicle, and not by much"


def test_loop_config_carries_the_sensor_noise_and_round_trips_through_json():
    import json

    from wavehil.shared.config import ConfigError, LoopConfig

    cfg = LoopConfig(sensor_noise=" velocity=0.05 , position=0.020, rate_bias=0/0/0.001", sensor_noise_seed=7)
    assert cfg.sensor_noise == "position=0.02,velocity=0.05,rate_bias=0.0/0.0/0.001"  # canonical order and form
    assert cfg.noisy and not cfg.lemma1_judged and cfg.calm
    assert LoopConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg  # what `up` hands its processes
    sensors = cfg.sensors_dict()
    assert sensors is not None and sensors["rate_bias"] == [0.0, 0.0, 0.001] and sensors["seed"] == 7
    assert LoopConfig(sensor_noise="position=0").sensor_noise == "none" and LoopConfig().sensors_dict() is None
    for bad, match in (
        ({"sensor_noise": "altitude=1"}, "sensor_noise: entries are KEY=SIGMA"),
        ({"sensor_noise": "position=x"}, "sensor_noise: position has a bad value"),
        ({"sensor_noise": 0.02}, "must be text"),
        ({"sensor_noise_seed": -1}, "sensor_noise_seed"),
    ):
        with pytest.raises(ConfigError, match=match):
            LoopConfig(**bad)


def test_sim_flags_and_summary_of_a_noisy_run(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "s.json"
    cmd = [sys.executable, "-m", "wavehil", "sim", "--duration", "2", "--setpoint", "0.5:1,0,-1,0"]
    run = subprocess.run(
        [*cmd, "--sensor-noise", "position=0.01,attitude_bias=0.002/0/0", "--sensor-noise-seed", "5"]
        + ["--json", str(out)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    s = json.loads(out.read_text())
    assert s["sensors"]["position"] == 0.01 and s["sensors"]["attitude_bias"] == [0.002, 0.0, 0.0]
    assert s["sensors"]["seed"] == 5 and s["lemma1_holds"] is None and s["ledger_holds"] is True
    assert "sensors       position=0.01,attitude_bias=0.002/0.0/0.0  seed 5  (Lemma 1 not judged)" in run.stdout
    for value, match in (
        ("position=abc", "position has a bad value 'abc'"),
        ("gps=0.1", "entries are KEY=SIGMA"),
        ("rate=-1", "rate must be a standard deviation in [0, 10]"),
        ("velocity_bias=1/2", "expected three numbers"),
    ):
        bad = subprocess.run([*cmd, "--sensor-noise", value], capture_output=True, text=True)
        errors = [line for line in bad.stderr.splitlines() if "error" in line]
        assert bad.returncode == 2 and len(errors) == 1, bad.stderr
        assert "argument --sensor-noise" in errors[0] and match in errors[0], bad.stderr


def test_scenario_sensors_table(tmp_path):
    from wavehil.app.scenario import ScenarioError, load_scenario

    path = tmp_path / "noisy.toml"
    path.write_text(
        "[sensors]\nposition = 0.02\nrate = 0.001\nvelocity_bias = [0.1, 0, 0]\nseed = 4\n[criteria]\nstable = true\n"
    )
    loop = load_scenario(str(path)).sim_config.loop
    assert loop.sensor_noise == "position=0.02,rate=0.001,velocity_bias=0.1/0.0/0.0" and loop.sensor_noise_seed == 4
    for body, key in (
        ("[sensors]\nposition = -0.1\n", "sensors.position"),
        ("[sensors]\nattitude = 'big'\n", "sensors.attitude"),
        ("[sensors]\nrate_bias = [0, 0]\n", "sensors.rate_bias"),
        ("[sensors]\nposition_bias = [0, 0, 99]\n", "sensors.position_bias[2]"),
        ("[sensors]\nseed = -1\n", "sensors.seed"),
        ("[sensors]\ngps = 1\n", "sensors.gps"),
    ):
        path.write_text(body + "[criteria]\nstable = true\n")
        with pytest.raises(ScenarioError) as info:
            load_scenario(str(path))
        assert info.value.key == key, str(info.value)


def test_report_states_the_sensor_noise(tmp_path):
    from wavehil.app.report import _lemma1_holds, _sensors_text
    from wavehil.shared.config import LoopConfig

    sensors = LoopConfig(sensor_noise="rate=0.001,position_bias=0.1/0/0", sensor_noise_seed=2).sensors_dict()
    assert _sensors_text(sensors) == "position σ 0 m bias (0.1, 0, 0); rate σ 0.001 rad/s; seed 2"
    assert _sensors_text(None) == "exact (the controller reads the true state)"
    assert _lemma1_holds({"lemma1_holds": None, "sensors": sensors}) == "not judged (sensor noise)"
    assert _lemma1_holds({"lemma1_holds": None, "sensors": sensors, "air": {}}) == "not judged (wind, sensor noise)"
    assert _lemma1_holds({"lemma1_holds": True, "sensors": None}) == "True"


def test_the_failsafe_holds_the_pose_the_vehicle_reads():
    """A vehicle only knows its measured pose: with a position bias b the failsafe of a downlink
    blackout holds the measured pose, so the true flight is the unbiased one shifted by −b throughout
    (holding the true pose with a biased controller would shift it by −2b while the failsafe flies).
    A bias is a change of coordinates, so the shift is exact up to the integration's rounding: 1 mm."""
    from wavehil.app.simulator import COLUMNS, SimConfig, Simulation
    from wavehil.netem.model import LinkProfile
    from wavehil.shared.config import LoopConfig

    col = {c: i for i, c in enumerate(COLUMNS)}
    north = {}
    for noise in ("none", "position_bias=0.1/0/0"):
        cfg = SimConfig(
            duration_s=20.0,
            setpoints=((1.0, (1.0, 0.5, -1.0, 0.0)),),
            loop=LoopConfig(sensor_noise=noise),
            down=LinkProfile(blackouts=((12.0, 18.0),)),
        )
        result = Simulation(cfg).run()
        assert result.summary["failsafe"]["activations"] == 1, result.summary["failsafe"]
        rows = result.rows
        north[noise] = rows[rows[:, col["t"]] > 10.0, col["n"]]
    shift = north["position_bias=0.1/0/0"] - north["none"]
    print("true north, biased − unbiased, from 10 s (blackout 12–18 s):", shift.min(), shift.max())
    assert np.allclose(shift, -0.1, atol=1e-3)
