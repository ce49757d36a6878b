"""Scenario files: loader validation, evaluation logic, the shipped library, and that its
criteria are meaningful (a deliberately broken loop fails them)."""

from __future__ import annotations

import dataclasses
import glob
import json
import math
import os
import sys
import textwrap

import numpy as np
import pytest

from wavehil.app import cli, flags
from wavehil.app.criteria import evaluate, recovery_time_s
from wavehil.app.scenario import Criteria, Scenario, ScenarioError, blackout_end_s, expand_trajectory, load_scenario
from wavehil.app.scenario_cli import apply_cli_overrides, explicit_cli_flags
from wavehil.app.simulator import COLUMNS, RunResult, SimConfig, simulate
from wavehil.shared.config import LoopConfig

HERE = os.path.dirname(os.path.abspath(__file__))
SCENARIO_DIR = os.path.join(os.path.dirname(HERE), "scenarios")
FILES = sorted(glob.glob(os.path.join(SCENARIO_DIR, "*.toml")))
NAMES = [os.path.splitext(os.path.basename(f))[0] for f in FILES]


def _path(name: str) -> str:
    return os.path.join(SCENARIO_DIR, f"{name}.toml")


_RUNS: dict = {}


def _run(name: str):
    """Run a shipped scenario once per test session (deterministic, so caching is exact)."""
    if name not in _RUNS:
        sc = load_scenario(_path(name))
        _RUNS[name] = (sc, simulate(sc.sim_config))
    return _RUNS[name]


def _mutated(name: str, **changes):
    sc = load_scenario(_path(name))
    loop_changes = {k: changes.pop(k) for k in list(changes) if k in ("controller", "receiver", "model")}
    cfg = dataclasses.replace(sc.sim_config, loop=sc.sim_config.loop.replace(**loop_changes), **changes)
    return evaluate(sc, simulate(cfg), cfg)


# --------------------------------------------------------------------------- the shipped library
def test_library_covers_the_issue():
    """At least 12 scenarios including every family the issue asks for and two naive pairs."""
    required = {
        "ideal",
        "delay_50ms",
        "delay_250ms",
        "delay_500ms",
        "delay_1s",
        "jitter_reorder",
        "loss_20",
        "loss_bursty",
        "blackout_recovery",
        "blackout_no_failsafe",
        "delay_ramp",
        "asymmetric",
        "dup_corrupt",
        "trace_replay",
        "example",
    }
    assert required <= set(NAMES)
    assert len(FILES) >= 12
    pairs = [n for n in NAMES if n.startswith("naive_") and n[len("naive_") :] in NAMES]
    assert len(pairs) >= 2, pairs
    for n in pairs:
        naive, passive = load_scenario(_path(n)), load_scenario(_path(n[len("naive_") :]))
        assert naive.criteria.expect_unstable and naive.sim_config.loop.controller.value == "naive"
        assert passive.sim_config.loop.controller.value == "passive"
        # "same network": identical link configuration and setpoints in both halves
        for attr in ("up", "down", "up_schedule", "down_schedule", "setpoints", "duration_s", "seed"):
            assert getattr(naive.sim_config, attr) == getattr(passive.sim_config, attr), (n, attr)


@pytest.mark.parametrize("name", NAMES)
def test_shipped_scenario_passes(name):
    sc, result = _run(name)
    ev = evaluate(sc, result)
    assert ev.passed, ev.verdict
    assert 15.0 <= sc.sim_config.duration_s <= 40.0  # keeps the library well under a minute
    if not sc.criteria.expect_unstable:
        # every passive scenario demands stability, passivity and Lemma 1
        assert sc.criteria.stable is True and sc.criteria.ledgers_hold is True
        # the running minimum of the margin, or, where the rotors clip, every window without a clipped rotor
        assert sc.criteria.lemma1_margin_min == 0.0 or sc.criteria.lemma1_holds is True
        assert sc.criteria.final_error_m is not None and sc.criteria.rms_error_m is not None


def test_trace_scenario_really_replays_the_trace():
    sc, result = _run("trace_replay")
    assert sc.sim_config.up_trace is not None and sc.sim_config.down_trace is not None
    assert len(sc.sim_config.up_trace) > 1000
    # the trace has 3 % random loss and a 0.6 s burst (30 rows): drops must show up
    assert result.summary["packets"]["up"]["dropped"] >= 40


# --------------------------------------------------------------------------- criteria are meaningful
# Forcing the naive controller on the passive scenarios with >= 250 ms of delay loses the
# vehicle (the naive loop is measured unstable at 250 ms one-way in test_simulator too).
NAIVE_DIVERGES = ["delay_250ms", "delay_500ms", "delay_1s", "delay_ramp", "asymmetric", "trace_replay", "figure8_250ms"]
#: Flown longer than the scenario: with the lag's ω_I = 2 rad/s (the default since docs/theory.md §1.8;
#: the baseline flies the loop's own gains, §6) the naive loop rides out the cellular trace's 30 s
#: with a 1.9 m excursion at its handover spike, and is lost at 39 s (measured) on the trace's last
#: delay (160 ms, held after its end, netem/trace.py); with ω_I = 3 rad/s it was lost at 24 s.
NAIVE_DURATION_S = {"trace_replay": 60.0}


@pytest.mark.parametrize("name", NAIVE_DIVERGES)
def test_forcing_naive_fails_the_delay_scenarios(name):
    longer = {"duration_s": NAIVE_DURATION_S[name]} if name in NAIVE_DURATION_S else {}
    ev = _mutated(name, controller="naive", **longer)
    assert not ev.passed
    failed = {c.criterion for c in ev.failed}
    assert "stable" in failed, ev.verdict
    assert "ledgers_hold" in failed  # the naive loop is never passive
    if longer:  # the same network flown as long holds the passive loop: the contrast is the controller's
        assert _mutated(name, **longer).passed


# hold_last re-emits the newest sample with no budget. It is not *guaranteed* to overdraw on a
# given realisation: the ledger breaks when losses or gaps (reordering, a growing delay) hit
# while the wave amplitude is falling, so the held sample is larger than the ones it replaces.
# Measured over seeds 0-9 at ε = 6: example 10/10, jitter_reorder 7/10, dup_corrupt 5/10, loss_20
# 4/10, loss_bursty 1/10, delay_ramp (no randomness) always. The criterion must catch it on some
# realisation of each of these networks: the shipped seed first, then seeds 0, 1, 2, ... (this
# keeps the test independent of how the impairment model draws its random streams). Scenarios
# with a constant delay and no loss are not listed: there hold_last emits exactly what was sent.
HOLD_LAST_BREAKS_LEDGER = ["jitter_reorder", "loss_20", "loss_bursty", "dup_corrupt", "delay_ramp", "example"]
#: The ε these realisations are flown at: the controller-end match K_P + K_I = 6 (the default before
#: docs/theory.md §1.8).  What hold_last re-spends grows with how fast the waves change; at the default
#: ε = 0.7 they no longer ring and hold_last broke the ledger of loss_20 on none of seeds 0-29 and of
#: dup_corrupt on one (measured), so the test pins the ε at which the receiver's non-passivity shows.
HOLD_LAST_EPSILON = 6.0


def test_simulator_accepts_hold_last_in_the_passive_loop():
    cfg = SimConfig(loop=LoopConfig(receiver="hold_last"), duration_s=1.0)
    assert cfg.loop.receiver.value == "hold_last" and cfg.loop.controller.value == "passive"
    assert simulate(cfg).summary["receiver"] == "hold_last"


@pytest.mark.parametrize("name", HOLD_LAST_BREAKS_LEDGER)
def test_non_passive_hold_last_receiver_fails_the_ledger(name):
    sc = load_scenario(_path(name))
    seeds = [sc.sim_config.seed] + [s for s in range(10) if s != sc.sim_config.seed]
    verdicts = []
    loop = sc.sim_config.loop.replace(epsilon=HOLD_LAST_EPSILON)
    for seed in seeds:
        cfg = dataclasses.replace(sc.sim_config, loop=loop.replace(receiver="hold_last"), seed=seed)
        ev = evaluate(sc, simulate(cfg), cfg)
        if "ledgers_hold" in {c.criterion for c in ev.failed}:
            break
        verdicts.append((seed, ev.verdict))
    else:
        pytest.fail(f"hold_last never broke the ledger of {name}: {verdicts}")
    # and the budget receiver on that very realisation keeps it
    cfg = dataclasses.replace(sc.sim_config, loop=loop, seed=seed)
    assert simulate(cfg).summary["ledger_holds"]


# The report's zero-insertion receiver collapses under loss/jitter (docs/theory.md §2.5, §4.3): the
# tracking criteria of every lossy or jittery scenario must catch it.
ZERO_FAILS_TRACKING = [
    "jitter_reorder",
    "loss_20",
    "loss_bursty",
    "asymmetric",
    "dup_corrupt",
    "trace_replay",
    "figure8_250ms",
    "example",
]


@pytest.mark.parametrize("name", ZERO_FAILS_TRACKING)
def test_zero_receiver_fails_tracking_of_lossy_scenarios(name):
    ev = _mutated(name, receiver="zero")
    failed = {c.criterion for c in ev.failed}
    assert failed & {"final_error_m", "rms_error_m"}, ev.verdict
    assert "ledgers_hold" not in failed  # zero is passive: it fails on performance, not on energy


@pytest.mark.parametrize("name", [n for n in NAMES if n.startswith("naive_")])
def test_passive_controller_fails_the_naive_half_of_a_pair(name):
    """expect_unstable can fail: the passive loop on the same network is stable."""
    ev = _mutated(name, controller="passive")
    assert [c.criterion for c in ev.failed] == ["expect_unstable"], ev.verdict


@pytest.mark.parametrize("name", ["blackout_recovery", "blackout_no_failsafe"])
def test_recovery_criterion_fails_when_the_blackout_lasts_to_the_end(name):
    sc = load_scenario(_path(name))
    # a blackout that covers the rest of the run shows no recovery (even if the failsafe holds)
    cfg = dataclasses.replace(
        sc.sim_config,
        down=sc.sim_config.down.replace(blackouts=((10.0, 25.0),)),
        up=sc.sim_config.up.replace(blackouts=((10.0, 25.0),)),
    )
    ev = evaluate(sc, simulate(cfg), cfg)
    check = {c.criterion: c for c in ev.checks}["recover_after_blackout_s"]
    assert not check.passed


@pytest.mark.parametrize(("name", "delay_ms"), [("blackout_recovery", 3000.0), ("blackout_no_failsafe", 1000.0)])
def test_recovery_criterion_fails_for_a_slow_loop(name, delay_ms):
    """The same blackout over a slow link (instead of 50 ms) still ends stable but needs 11.7 s
    (no failsafe, 1 s link) / 11.0 s (hold failsafe, 3 s link) to get back within 0.1 m (measured
    with the defaults, ε = 0.7, ω_I = 2 rad/s): the 6.5 s limit is a real limit.  With the hold
    failsafe the matched loop rejoins fast (0.9 s over a 1 s link, 1.8 s over 2 s, 3.1 s over
    2.5 s), so the slow link is 3 s; at ε = 6 it took 4.8 s over 1 s and never got back over 2 s."""
    sc = load_scenario(_path(name))
    base = sc.sim_config
    cfg = dataclasses.replace(base, up=base.up.replace(delay_ms=delay_ms), down=base.down.replace(delay_ms=delay_ms))
    ev = evaluate(sc, simulate(cfg), cfg)
    assert "recover_after_blackout_s" in {c.criterion for c in ev.failed}, ev.verdict


def test_rejected_min_fails_without_corruption():
    sc = load_scenario(_path("dup_corrupt"))
    cfg = dataclasses.replace(
        sc.sim_config, up=sc.sim_config.up.replace(corrupt=0.0), down=sc.sim_config.down.replace(corrupt=0.0)
    )
    ev = evaluate(sc, simulate(cfg), cfg)
    assert [c.criterion for c in ev.failed] == ["rejected_min"], ev.verdict


# --------------------------------------------------------------------------- loader: good files
def _write(tmp_path, text: str, name="s.toml") -> str:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return str(p)


MINIMAL_CRITERIA = "\n[criteria]\nstable = true\n"


def test_minimal_file_uses_sim_defaults(tmp_path):
    sc = load_scenario(_write(tmp_path, MINIMAL_CRITERIA, "minimal.toml"))
    assert sc.name == "minimal" and sc.description == ""
    default = SimConfig()
    cfg = sc.sim_config
    for attr in ("duration_s", "loop", "up", "down", "seed", "limits", "start", "vehicle", "telemetry_period_s"):
        assert getattr(cfg, attr) == getattr(default, attr), attr
    assert sc.criteria == Criteria(stable=True)


def test_shaper_and_failsafe_keys_reach_the_loop(tmp_path):
    sc = load_scenario(
        _write(
            tmp_path,
            """
            [run]
            failsafe_window_s = 2.0
            failsafe_engage_fraction = 0.1
            failsafe_recover_fraction = 0.8
            [shaper]
            speed_h = 0.5
            accel_v = 0.25
            yaw_rate = 0.2
            """
            + MINIMAL_CRITERIA,
        )
    )
    loop = sc.sim_config.loop
    assert (loop.failsafe_window_s, loop.failsafe_engage_fraction, loop.failsafe_recover_fraction) == (2.0, 0.1, 0.8)
    assert (loop.shape_speed_h, loop.shape_accel_v, loop.shape_yaw_rate) == (0.5, 0.25, 0.2)
    assert loop.shaper and loop.shape_accel_h == LoopConfig().shape_accel_h  # untouched keys keep the defaults
    off = load_scenario(_write(tmp_path, "[shaper]\nenabled = false\n" + MINIMAL_CRITERIA, "off.toml"))
    assert off.sim_config.loop.shaper is False
    # an impossible pair (hand back below the engage fraction) names the table it came from
    with pytest.raises(ScenarioError) as info:
        load_scenario(
            _write(
                tmp_path,
                "[run]\nfailsafe_engage_fraction = 0.6\nfailsafe_recover_fraction = 0.5\n" + MINIMAL_CRITERIA,
                "pair.toml",
            )
        )
    assert info.value.key == "run" and "failsafe_engage_fraction" in str(info.value)


def test_a_scenario_shaper_flies_the_step_at_its_own_speed(tmp_path):
    """The file's [shaper] limits reach the ground station's shaper in the simulator: a 3 m step
    north at 0.5 m/s is still far from done when the 1.5 m/s default has arrived (a ramp at 0.5 m/s
    needs >= 6 s for 3 m; the default needs about 3.5 s), and both arrive in the end."""
    body = """
        [run]
        duration_s = {d}
        [[setpoints]]
        t = 0.0
        ned = [3.0, 0.0, 0.0]
        {shaper}
        """
    slow = load_scenario(
        _write(tmp_path, body.format(d=14, shaper="[shaper]\nspeed_h = 0.5") + MINIMAL_CRITERIA, "slow.toml")
    )
    fast = load_scenario(_write(tmp_path, body.format(d=14, shaper="") + MINIMAL_CRITERIA, "fast.toml"))
    rs, rf = simulate(slow.sim_config), simulate(fast.sim_config)
    north = COLUMNS.index("n")
    t_col = COLUMNS.index("t")
    at = lambda r, t: float(r.rows[np.searchsorted(r.rows[:, t_col], t), north])  # noqa: E731
    print("north at 4 s: slow", at(rs, 4.0), "fast", at(rf, 4.0))
    # at 4 s a 0.5 m/s ramp has covered at most 2 m (plus the loop's lag it is behind that)
    assert at(rs, 4.0) < 2.05 and at(rf, 4.0) > 2.8
    assert abs(rs.summary["final_error_m"]) < 0.05 and abs(rf.summary["final_error_m"]) < 0.05


def test_link_merging_schedules_and_trace(tmp_path):
    (tmp_path / "traces").mkdir()
    (tmp_path / "traces" / "t.csv").write_text("t_s,delay_ms\n0,10\n1,lost\n2,30\n")
    path = _write(
        tmp_path,
        """
        [link.both]
        delay_ms = 100
        loss = 0.1
        [[link.both.at]]
        t = 5.0
        delay_ms = 300.0
        [link.up]
        loss = 0.3
        gilbert_elliott = { p = 0.1, r = 0.5 }
        [[link.up.at]]
        t = 5.0
        gilbert_elliott = "off"
        [[link.up.at]]
        t = 2.0
        blackouts = [[2.0, 3.0]]
        [link.down]
        trace = "traces/t.csv"
        rate_kbps = 64
        [criteria]
        stable = true
    """,
    )
    cfg = load_scenario(path).sim_config
    assert cfg.up.delay_ms == 100.0 and cfg.up.loss == 0.3 and cfg.up.gilbert_elliott.p == 0.1
    assert cfg.down.delay_ms == 100.0 and cfg.down.loss == 0.1 and cfg.down.rate_kbps == 64.0
    # both.at first, then up.at, stably sorted by time: the up change at 5 s follows the both one
    assert [t for t, _ in cfg.up_schedule] == [2.0, 5.0, 5.0]
    assert cfg.up_schedule[1][1] == {"delay_ms": 300.0}
    assert cfg.up_schedule[2][1] == {"gilbert_elliott": None}
    assert cfg.down_schedule == ((5.0, {"delay_ms": 300.0}),)
    assert cfg.up_trace is None and cfg.down_trace is not None and math.isnan(cfg.down_trace.lookup(1.5))
    assert blackout_end_s(cfg) == 3.0
    simulate(dataclasses.replace(cfg, duration_s=6.0))  # the simulator takes the schedules as they are


def test_setpoints_yaw_carry_forward_and_trajectory_merge(tmp_path):
    path = _write(
        tmp_path,
        """
        [run]
        start = { ned = [0, 0, -1], yaw = 0.2 }
        [[setpoints]]
        t = 1.0
        ned = [1, 0, -1]
        [[setpoints]]
        t = 2.0
        ned = [1, 1, -1]
        yaw = 0.5
        [[trajectory]]
        kind = "circle"
        t = 3.0
        size_m = 2.0
        period_s = 4.0
        step_s = 1.0
        [[setpoints]]
        t = 7.0
        ned = [0, 0, -2]
        [criteria]
        stable = true
    """,
    )
    sp = load_scenario(path).sim_config.setpoints
    assert sp[0] == (1.0, (1.0, 0.0, -1.0, 0.2))  # yaw from the start point
    assert sp[1] == (2.0, (1.0, 1.0, -1.0, 0.5))
    times = [t for t, _ in sp]
    assert times == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 7.0]
    assert all(v[3] == 0.5 for _, v in sp[2:])  # the trajectory and later setpoints keep yaw 0.5
    assert sp[-1] == (7.0, (0.0, 0.0, -2.0, 0.5))  # the later setpoint at the trajectory's end wins


@pytest.mark.parametrize("kind", ["square", "circle", "figure8"])
def test_trajectory_generators(kind):
    size, period, step = 2.0, 8.0, 0.5
    pts = expand_trajectory(kind, 3.0, size, period, altitude_m=1.5, center=(1.0, -1.0), yaw=0.1, laps=2, step_s=step)
    times = np.array([t for t, _ in pts])
    xyz = np.array([v for _, v in pts])
    assert times[0] == 3.0 and times[-1] == pytest.approx(3.0 + 2 * period)
    assert np.allclose(np.diff(times), step)
    assert np.allclose(xyz[:, 2], -1.5) and np.allclose(xyz[:, 3], 0.1)
    assert np.allclose(xyz[0], xyz[-1])  # closed: the final waypoint is the start point
    n, e = xyz[:, 0] - 1.0, xyz[:, 1] + 1.0
    if kind == "circle":
        assert np.allclose(np.hypot(n, e), size / 2)
        assert (n[0], e[0]) == pytest.approx((1.0, 0.0))
        assert e[int(period / step / 4)] == pytest.approx(1.0)  # a quarter lap later: east (clockwise)
    elif kind == "square":
        assert np.allclose(np.maximum(abs(n), abs(e)), size / 2)
        assert (n[0], e[0]) == pytest.approx((1.0, -1.0))  # NW corner
        assert (n[4], e[4]) == pytest.approx((1.0, 1.0))  # NE corner after a quarter lap
    else:
        assert (n[0], e[0]) == pytest.approx((0.0, 0.0))
        assert n.max() == pytest.approx(size / 2) and e.max() == pytest.approx(size / 4)


def test_trajectory_kind_aliases_load_the_same_waypoints(tmp_path):
    # "figure-8" / "eight" are accepted spellings of figure8 (wavehil.groundstation.trajectory)
    body = """
        [[trajectory]]
        kind = "{}"
        t = 0.0
        size_m = 3.0
        period_s = 6.0
        [criteria]
        stable = true
    """
    loaded = [
        load_scenario(_write(tmp_path, body.format(k), name=f"{k}.toml")).sim_config.setpoints
        for k in ("figure8", "figure-8", "eight")
    ]
    assert loaded[0] == loaded[1] == loaded[2] and len(loaded[0]) == 13


# --------------------------------------------------------------------------- loader: bad files
BAD = [
    # (toml body, key path that must be named, bad value that must be quoted)
    ("[run]\nduraton_s = 5\n", "run.duraton_s", "unknown key"),
    ("colour = 'red'\n", "colour", "unknown key"),
    ("[link.up]\ndelay_ms = '50'\n", "link.up.delay_ms", "'50'"),
    ("[run]\nseed = 1.5\n", "run.seed", "1.5"),
    ("[run]\ncontroller = 'pid'\n", "run.controller", "'pid'"),
    ("[run]\nreceiver = 'hold_last'\n", "run.receiver", "'hold_last'"),  # not passive: not offered
    ("[link.both]\nreorder = 1\n", "link.both.reorder", "1"),
    ("[link.down]\nloss = 1.5\n", "link.down.loss", "1.5"),
    ("[link.up]\nloss_corr = 1.0\n", "link.up.loss_corr", "1.0"),
    (
        "[link.up]\n" + "[[link.up.at]]\nt = 1\ndelay_ms = 5\n" * 2 + "[[link.up.at]]\nt = 3\nloss = 1.5\n",
        "link.up.at[2].loss",
        "1.5",
    ),
    ("[[link.both.at]]\nt = 1\nlossy = 0.1\n", "link.both.at[0].lossy", "unknown key"),
    ("[[link.both.at]]\nt = -2.0\ndelay_ms = 5\n", "link.both.at[0].t", "-2.0"),
    ("[[link.both.at]]\ndelay_ms = 5\n", "link.both.at[0]", "'t'"),
    ("[[link.both.at]]\nt = 2\n", "link.both.at[0]", "at least one field"),
    ("[link.both]\ntrace = 'traces/none.csv'\n", "link.both.trace", "none.csv"),
    ("[link.both]\nblackouts = [[-1.0, 2.0]]\n", "link.both.blackouts[0][0]", "-1.0"),
    ("[link.both]\nblackouts = [[3.0, 2.0]]\n", "link.both.blackouts[0]", "[3.0, 2.0]"),
    ("[link.both]\ngilbert_elliott = { p = 0.1 }\n", "link.both.gilbert_elliott", "'r'"),
    ("[link.both]\njitter_dist = 'gauss'\n", "link.both.jitter_dist", "'gauss'"),
    ("[link.sideways]\ndelay_ms = 1\n", "link.sideways", "unknown key"),
    ("[[setpoints]]\nt = -1.0\nned = [0, 0, -1]\n", "setpoints[0].t", "-1.0"),
    ("[[setpoints]]\nt = 1.0\nned = [0, 0]\n", "setpoints[0].ned", "[0, 0]"),
    ("[[setpoints]]\nt = 1.0\nned = [0, 0, 'up']\n", "setpoints[0].ned[2]", "'up'"),
    ("[[trajectory]]\nkind = 'spiral'\nt = 0\nsize_m = 1\nperiod_s = 5\n", "trajectory[0].kind", "'spiral'"),
    (
        "[[trajectory]]\nkind = 'circle'\nt = 0\nsize_m = 1\nperiod_s = 5\n"
        "[[trajectory]]\nkind = 'square'\nt = 4\nsize_m = 1\nperiod_s = 5\n",
        "trajectory[1]",
        "overlaps",
    ),
    (
        "[[trajectory]]\nkind = 'circle'\nt = 0\nsize_m = 1\nperiod_s = 5\n[[setpoints]]\nt = 2.0\nned = [0, 0, -1]\n",
        "setpoints[0].t",
        "inside trajectory[0]",
    ),
    ("[run]\nperiod_ms = 2.5\n", "run.period_ms", "2.5"),
    ("[run]\nduration_s = inf\n", "run.duration_s", "inf"),
    ("[run]\nfailsafe = 'panic'\n", "run.failsafe", "'panic'"),
    ("[run]\nfailsafe_engage_fraction = 1.5\n", "run.failsafe_engage_fraction", "1.5"),
    ("[run]\nfailsafe_window_s = 0\n", "run.failsafe_window_s", "0"),
    ("[shaper]\nspeed_h = 0\n", "shaper.speed_h", "0"),
    ("[shaper]\nyaw_rate = -1.0\n", "shaper.yaw_rate", "-1.0"),
    ("[shaper]\nenabled = 'no'\n", "shaper.enabled", "'no'"),
    ("[shaper]\nspeed = 2.0\n", "shaper.speed", "unknown key"),
]


@pytest.mark.parametrize("body,key,value", BAD, ids=[b[1] for b in BAD])
def test_bad_file_names_file_key_and_value(tmp_path, body, key, value):
    path = _write(tmp_path, body + MINIMAL_CRITERIA, "bad.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert path in msg and f": {key}: " in msg and value in msg, msg
    assert info.value.key == key and isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "body,key,value",
    [
        ("", "criteria", "missing"),
        ("[criteria]\n", "criteria", "no criteria"),
        ("[criteria]\nfinal_error = 0.1\n", "criteria.final_error", "unknown key"),
        ("[criteria]\nfinal_error_m = -0.1\n", "criteria.final_error_m", "-0.1"),
        ("[criteria]\nstable = 'yes'\n", "criteria.stable", "'yes'"),
        ("[criteria]\nexpect_unstable = true\nstable = true\n", "criteria.expect_unstable", "stable"),
        ("[criteria]\nrecover_after_blackout_s = 3.0\n", "criteria", "together"),
        (
            "[criteria]\nrecover_after_blackout_s = 3.0\nrecover_error_m = 0.1\n",
            "criteria.recover_after_blackout_s",
            "no blackout",
        ),
    ],
)
def test_bad_criteria(tmp_path, body, key, value):
    path = _write(tmp_path, body, "crit.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert f": {key}: " in str(info.value) and value in str(info.value), str(info.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match="not valid TOML.*line 1"):
        load_scenario(_write(tmp_path, "[run\nduration_s = 3\n"))
    (tmp_path / "traces").mkdir()
    (tmp_path / "traces" / "bad.csv").write_text("time,delay\n0,1\n")
    with pytest.raises(ScenarioError, match=r"link\.up\.trace: bad trace file"):
        load_scenario(_write(tmp_path, "[link.up]\ntrace = 'traces/bad.csv'\n" + MINIMAL_CRITERIA))


# --------------------------------------------------------------------------- evaluate() on synthetic results
def _synthetic(t, err, **summary):
    rows = np.zeros((len(t), len(COLUMNS)))
    rows[:, COLUMNS.index("t")] = t
    rows[:, COLUMNS.index("error_m")] = err
    base = {
        "stable": True,
        "verdict": "ok: stable",
        "final_error_m": float(err[-1]),
        "rms_error_m": 0.3,
        "max_error_m": float(np.max(err)),
        "final_yaw_error_rad": -0.004,
        "ledger_holds": True,
        "lemma1_margin": 1.0,
        "rejected": {"crc": 3, "length": 2},
    }
    base.update(summary)
    return RunResult(base, list(COLUMNS), rows)


def _scenario(cfg=None, **criteria):
    return Scenario("synthetic", "", cfg if cfg is not None else SimConfig(), Criteria(**criteria), "<mem>")


def test_evaluate_every_criterion_passes_and_fails():
    t = np.arange(0, 10.0001, 0.5)
    err = np.full(t.size, 0.01)
    res = _synthetic(t, err)
    all_pass = dict(
        stable=True,
        final_error_m=0.02,
        rms_error_m=0.3,
        max_error_m=0.01,
        final_yaw_error_rad=0.004,
        ledgers_hold=True,
        lemma1_margin_min=0.0,
        rejected_min=5,
    )
    ev = evaluate(_scenario(**all_pass), res)
    assert ev.passed and len(ev.checks) == 8 and ev.verdict.startswith("PASS synthetic")
    assert [tuple(c) for c in ev.checks][0] == ("stable", True, True, True)
    # limits are inclusive; now tighten each one just below the measured value
    tight = dict(
        stable=False,
        final_error_m=0.0099,
        rms_error_m=0.29,
        max_error_m=0.0099,
        final_yaw_error_rad=0.0039,
        ledgers_hold=False,
        lemma1_margin_min=1.01,
        rejected_min=6,
    )
    for key, value in tight.items():
        ev = evaluate(_scenario(**(all_pass | {key: value})), res)
        assert not ev.passed and [c.criterion for c in ev.failed] == [key], (key, ev.verdict)
        assert ev.verdict.startswith("FAIL synthetic: " + key)


def test_evaluate_names_every_failed_criterion_and_handles_missing_values():
    t = np.arange(0, 5.0001, 0.5)
    res = _synthetic(
        t,
        np.full(t.size, 1.0),
        stable=False,
        verdict="nan: state became NaN/inf",
        final_error_m=None,
        rms_error_m=float("nan"),
        lemma1_margin=None,
        ledger_holds=False,
    )
    ev = evaluate(
        _scenario(stable=True, final_error_m=1.0, rms_error_m=1.0, ledgers_hold=True, lemma1_margin_min=0.0), res
    )
    names = [c.criterion for c in ev.failed]
    assert names == ["stable", "final_error_m", "rms_error_m", "ledgers_hold", "lemma1_margin_min"]
    for n in names:
        assert n in ev.verdict
    assert "n/a" in ev.verdict  # a missing measurement is shown, and fails
    json.dumps(ev.as_dict())  # JSON-able for --json


def test_expect_unstable_logic():
    t = np.arange(0, 5.0001, 0.5)
    sc = _scenario(expect_unstable=True)
    assert evaluate(sc, _synthetic(t, np.ones(t.size), stable=False, verdict="tilt: x")).passed
    ev = evaluate(sc, _synthetic(t, np.ones(t.size)))
    assert not ev.passed and "expect_unstable" in ev.verdict


def test_recovery_time_from_rows():
    from wavehil.netem.model import LinkProfile

    link = LinkProfile(blackouts=((2.0, 4.0),))
    cfg = SimConfig(duration_s=10.0, up=link, down=LinkProfile(blackouts=((1.0, 3.0),)))
    assert blackout_end_s(cfg) == 4.0
    t = np.round(np.arange(0, 10.0001, 0.02), 10)
    err = np.where((t >= 3.0) & (t < 6.5), 1.0, 0.02)
    err[np.isclose(t, 5.0)] = 0.05  # dips below the threshold do not count as recovered
    res = _synthetic(t, err)
    assert recovery_time_s(res, 4.0, 0.1) == pytest.approx(2.5)
    sc = _scenario(cfg, recover_after_blackout_s=2.5, recover_error_m=0.1)
    assert evaluate(sc, res).passed
    sc = _scenario(cfg, recover_after_blackout_s=2.48, recover_error_m=0.1)
    assert not evaluate(sc, res).passed
    assert recovery_time_s(res, 4.0, 2.0) == 0.0  # never above the threshold
    assert recovery_time_s(_synthetic(t, np.ones(t.size)), 4.0, 0.1) is None  # never recovers
    assert recovery_time_s(_synthetic(t[:100], err[:100]), 4.0, 0.1) is None  # run ended before the blackout did
    nan_err = err.copy()
    nan_err[-1] = np.nan
    assert recovery_time_s(_synthetic(t, nan_err), 4.0, 0.1) is None  # NaN is not "below"


def test_timed_blackout_changes_replace_the_list():
    from wavehil.netem.model import LinkProfile

    cfg = SimConfig(
        duration_s=10.0,
        up=LinkProfile(blackouts=((1.0, 8.0),)),
        up_schedule=((5.0, {"blackouts": ((6.0, 7.0),)}), (6.5, {"blackouts": ()})),
    )
    # the base window is cut at 5 s, the timed one at 6.5 s
    assert blackout_end_s(cfg) == 6.5


# --------------------------------------------------------------------------- the CLI
def test_cli_runs_a_scenario_and_writes_the_evaluation(tmp_path, capsys):
    out = tmp_path / "run"
    js = tmp_path / "s.json"
    rc = cli.main(["sim", _path("ideal"), "--out", str(out), "--json", str(js)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "verdict       ok" in text and "PASS ideal" in text and "ok   final_error_m" in text
    for f in (js, out / "summary.json"):
        s = json.loads(f.read_text())
        assert s["scenario"]["passed"] is True and s["scenario"]["name"] == "ideal"
        assert {c["criterion"] for c in s["scenario"]["checks"]} >= {"stable", "final_error_m"}
    assert (out / "timeseries.csv").exists()


def test_cli_override_makes_a_passive_scenario_fail(capsys):
    rc = cli.main(["sim", _path("delay_500ms"), "--controller", "naive"])
    text = capsys.readouterr().out
    assert rc == 1
    assert "FAIL delay_500ms" in text and "FAIL stable" in text and "--controller=naive" in text


def test_cli_override_equal_to_the_default_is_seen_via_argv(monkeypatch, capsys):
    """--controller passive (the parser default) on a naive scenario must still override it."""
    argv = ["sim", _path("naive_delay_500ms"), "--controller", "passive", "--quiet"]
    monkeypatch.setattr(sys, "argv", ["wavehil", *argv])
    assert cli.main(argv) == 1  # the passive loop is stable: expect_unstable fails


def test_explicit_flag_detection():
    """What was given is read off the namespace alone: a flag equal to its default still counts."""
    parser = cli.build_parser()
    argv = [
        "sim",
        "x.toml",
        "--duration",
        "30",
        "--up-loss",
        "0.1",
        "--reorder",
        "--controller",
        "passive",
        "--period-ms",
        "20",
    ]
    args = parser.parse_args(argv)
    assert explicit_cli_flags(args) == {"duration", "up_loss", "reorder", "loop_controller", "loop_period_s"}
    assert explicit_cli_flags(parser.parse_args(["sim", "x.toml"])) == set()


def test_apply_cli_overrides_changes_only_what_was_given():
    sc = load_scenario(_path("asymmetric"))
    parser = cli.build_parser()
    argv = [
        "sim",
        "x",
        "--loss",
        "0.3",
        "--down-delay-ms",
        "10",
        "--seed",
        "9",
        "--kp",
        "1.5",
        "--setpoint",
        "2:0,0,-2,0",
        "--blackout",
        "3:4",
    ]
    args = parser.parse_args(argv)
    cfg = apply_cli_overrides(sc.sim_config, args, explicit_cli_flags(args))
    base = sc.sim_config
    assert cfg.up == base.up.replace(loss=0.3, blackouts=((3.0, 4.0),))
    assert cfg.down == base.down.replace(loss=0.3, delay_ms=10.0, blackouts=((3.0, 4.0),))
    assert cfg.seed == 9 and cfg.loop.gains.kp == 1.5 and cfg.loop.gains.ki == base.loop.gains.ki
    assert cfg.setpoints == ((2.0, (0.0, 0.0, -2.0, 0.0)),)
    assert (cfg.duration_s, cfg.loop.controller, cfg.loop.receiver) == (
        base.duration_s,
        base.loop.controller,
        base.loop.receiver,
    )


def test_cli_bad_file_exits_2_with_one_line(tmp_path, capsys):
    path = _write(tmp_path, "[link.up]\nloss = 1.5\n" + MINIMAL_CRITERIA)
    assert cli.main(["sim", path]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("wavehil: error: ") and "link.up.loss" in err and "1.5" in err
    assert cli.main(["sim", str(tmp_path / "absent.toml")]) == 2


# --------------------------------------------------------------------------- the real-process harness adapter
def test_up_args_forward_what_flags_can_express():
    from wavehil.app.scenario_cli import up_args_for

    sc = load_scenario(_path("figure8_250ms"))
    args = cli.build_parser().parse_args(["sim", _path("figure8_250ms")])
    ns = up_args_for(sc.sim_config, args)
    assert ns.setpoint == [(t, tuple(v)) for t, v in sc.sim_config.setpoints] and len(ns.setpoint) > 40
    assert (ns.duration, ns.loop, ns.seed) == (40.0, sc.sim_config.loop, 6)
    assert (ns.up_delay_ms, ns.down_delay_ms, ns.up_loss, ns.down_loss) == (250.0, 250.0, 0.1, 0.1)
    assert ns.delay_ms is None and ns.loss is None and ns.blackout == []
    assert args.duration is None  # the caller's namespace is not modified
    # the forwarded flags rebuild the same configuration through the ordinary CLI path
    rebuilt = flags.sim_config(ns)
    for attr in ("duration_s", "setpoints", "loop", "up", "down", "seed"):
        assert getattr(rebuilt, attr) == getattr(sc.sim_config, attr), attr
    bo = load_scenario(_path("blackout_recovery"))
    assert up_args_for(bo.sim_config, args).blackout == ["10.0:13.0"]


@pytest.mark.parametrize("name", ["delay_ramp", "trace_replay", "loss_bursty", "asymmetric"])
def test_up_forwards_any_network_through_the_links_file(name, tmp_path):
    """Timed changes, traces, Gilbert–Elliott and per-direction shapes reach the shim as a links
    file; the shim's links then drop and delay exactly the packets the simulator's would."""
    from wavehil.app.scenario_cli import up_args_for
    from wavehil.netem.model import ImpairedLink, link_seeds
    from wavehil.netem.shim import read_links_file, write_links_file

    cfg = load_scenario(_path(name)).sim_config
    up_args_for(cfg, cli.build_parser().parse_args(["sim"]))  # accepted
    path = tmp_path / "links.json"
    write_links_file(str(path), cfg)
    links, seed = read_links_file(str(path))
    assert seed == cfg.seed
    seeds = link_seeds(seed)
    for i, d in enumerate(("up", "down")):
        profile, schedule, trace = links[d]
        a = ImpairedLink(profile, seed=seeds[i], schedule=schedule, trace=trace)
        b = ImpairedLink(
            getattr(cfg, d), seed=seeds[i], schedule=getattr(cfg, f"{d}_schedule"), trace=getattr(cfg, f"{d}_trace")
        )
        for k in range(1500):  # 30 s at 50 Hz
            a.send(k * 0.02, b"x%d" % k)
            b.send(k * 0.02, b"x%d" % k)
        got = [(x.payload, x.due_s) for x in a.deliver(1e9)]
        want = [(x.payload, x.due_s) for x in b.deliver(1e9)]
        assert got == want


def test_up_args_refuse_what_the_processes_cannot_take(tmp_path):
    from wavehil.app.scenario_cli import up_args_for

    text = open(_path("ideal")).read().replace("[run]", "[run]\nstart = { ned = [1.0, 0.0, 0.0], yaw = 0.0 }", 1)
    f = tmp_path / "start.toml"
    f.write_text(text)
    with pytest.raises(flags.CliError, match="run.start"):
        up_args_for(load_scenario(str(f)).sim_config, cli.build_parser().parse_args(["sim"]))


# --------------------------------------------------------------------------- fleets: vehicles = N, [[vehicles]]
def test_fleet_scenario_builds_each_vehicle_from_its_table():
    from wavehil.app.fleetsim import fleet_configs
    from wavehil.app.scenario import fleet_of
    from wavehil.netem.model import LinkProfile

    sc = load_scenario(_path("fleet_3"))
    fleet = fleet_of(sc)
    assert fleet.ids == (1, 2, 3) and [m.home for m in fleet.members] == [(0, 0, 0), (0, 2, 0), (0, 4, 0)]
    one, two, three = fleet_configs(sc.sim_config, fleet)
    assert one.up == LinkProfile() and one.setpoints == sc.sim_config.setpoints  # the fleet-wide ones
    assert (two.up.delay_ms, two.up.loss, two.down.delay_ms, two.down.loss) == (250.0, 0.1, 250.0, 0.1)
    assert two.setpoints == ((1.0, (0.5, 0.0, -1.5, 0.0)), (12.0, (1.0, -0.5, -1.0, 0.0)))  # yaw carried on
    assert three.up.blackouts == ((10.0, 12.0),) == three.down.blackouts and three.up.loss == 0.2
    assert blackout_end_s(three) == 12.0 and blackout_end_s(one) is None
    # the real-time harness takes the Fleet: it survives its JSON form
    from wavehil.app.fleet import Fleet

    assert Fleet.from_json(fleet.to_json()).members[2].up == three.up


def test_vehicle_links_fall_back_to_the_fleet_key_by_key(tmp_path):
    from wavehil.app.fleetsim import fleet_configs
    from wavehil.app.scenario import fleet_of

    path = _write(
        tmp_path,
        """
        spacing = 3.0
        [link.both]
        delay_ms = 100.0
        loss = 0.05
        [[link.up.at]]
        t = 5.0
        delay_ms = 200.0
        [[vehicles]]
        [[vehicles]]
        id = 7
        [vehicles.link.down]
        loss = 0.3
        [[vehicles.link.down.at]]
        t = 2.0
        jitter_ms = 10.0
        """
        + MINIMAL_CRITERIA,
    )
    sc = load_scenario(path)
    fleet = fleet_of(sc)
    assert fleet.ids == (1, 7) and fleet.members[1].home == (0.0, 3.0, 0.0)
    first, seventh = fleet_configs(sc.sim_config, fleet)
    assert first.down == sc.sim_config.down and first.up_schedule == ((5.0, {"delay_ms": 200.0}),)
    assert (seventh.down.delay_ms, seventh.down.loss, seventh.up.loss) == (100.0, 0.3, 0.05)
    assert seventh.down_schedule == ((2.0, {"jitter_ms": 10.0}),) and seventh.up_schedule == first.up_schedule
    # the shorthand: a line of N vehicles
    shorthand = load_scenario(_write(tmp_path, "vehicles = 4\nspacing = 1.5\n" + MINIMAL_CRITERIA, "n.toml"))
    assert fleet_of(shorthand).ids == (1, 2, 3, 4) and fleet_of(shorthand).members[3].home == (0.0, 4.5, 0.0)
    assert fleet_of(load_scenario(_path("ideal"))).ids == (1,) and load_scenario(_path("ideal")).fleet is None


FLEET_BAD = [
    ("vehicles = 0\n", "vehicles", "0"),
    ("vehicles = 'three'\n", "vehicles", "'three'"),
    ("spacing = 2.0\n", "spacing", "needs vehicles"),
    ("vehicles = 2\nspacing = 0.1\n", "spacing", "0.1"),
    ("[[vehicles]]\ncolour = 'red'\n", "vehicles[0].colour", "unknown key"),
    ("[[vehicles]]\nid = 2\n[[vehicles]]\nid = 2\n", "vehicles[1].id", "2"),
    ("[[vehicles]]\nid = 300\n", "vehicles[0].id", "300"),
    ("[[vehicles]]\nhome = [0, 1]\n", "vehicles[0].home", "[0, 1]"),
    ("[[vehicles]]\n[[vehicles]]\n[vehicles.link.up]\ndelay_ms = -5.0\n", "vehicles[1].link.up.delay_ms", "-5.0"),
    ("[[vehicles]]\n[vehicles.link.both]\ntrace = 'x.csv'\n", "vehicles[0].link.both.trace", "unknown key"),
    ("[[vehicles]]\n[[vehicles.setpoints]]\nt = -1.0\nned = [0, 0, -1]\n", "vehicles[0].setpoints[0].t", "-1.0"),
]


@pytest.mark.parametrize("body,key,value", FLEET_BAD, ids=[b[1] + ":" + b[2] for b in FLEET_BAD])
def test_bad_vehicles_name_file_key_and_value(tmp_path, body, key, value):
    path = _write(tmp_path, body + MINIMAL_CRITERIA, "bad.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert path in msg and f": {key}: " in msg and value in msg, msg


def test_fleet_recovery_criterion_needs_a_blackout_on_every_vehicle(tmp_path):
    body = "[[vehicles]]\n[vehicles.link.both]\nblackouts = [[1.0, 2.0]]\n[[vehicles]]\n"
    body += "[criteria]\nrecover_after_blackout_s = 3.0\nrecover_error_m = 0.1\n"
    with pytest.raises(ScenarioError, match=r"criteria\.recover_after_blackout_s: vehicle 2 \(vehicles\[1\]\)"):
        load_scenario(_write(tmp_path, body))


def test_fleet_scenario_passes_on_every_vehicle(tmp_path, capsys):
    js = tmp_path / "fleet.json"
    assert cli.main(["sim", _path("fleet_3"), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    s = json.loads(js.read_text())
    print({k: (v["rms_error_m"], v["max_error_m"]) for k, v in s["vehicles"].items()})
    assert s["scenario"]["passed"] is True and "PASS fleet_3 (3 vehicles)" in text
    for vid in ("1", "2", "3"):
        assert s["vehicles"][vid]["scenario"]["passed"] is True and f"PASS fleet_3 vehicle {vid}" in text
    assert s["vehicles"]["3"]["scenario"]["blackouts"] == {"up": [[10.0, 12.0]], "down": [[10.0, 12.0]]}
    # the fleet's measured value is the worst vehicle's
    rms = {c["criterion"]: c["measured"] for c in s["scenario"]["checks"]}["rms_error_m"]
    assert rms == max(v["rms_error_m"] for v in s["vehicles"].values())


def test_forcing_naive_fails_the_fleet_scenario(tmp_path, capsys):
    """The naive loop loses the vehicles on 250 ms and 500 ms; the clean one still passes, the fleet fails."""
    js = tmp_path / "naive.json"
    assert cli.main(["sim", _path("fleet_3"), "--controller", "naive", "--json", str(js), "--quiet"]) == 1
    s = json.loads(js.read_text())
    passed = {vid: v["scenario"]["passed"] for vid, v in s["vehicles"].items()}
    print(passed, s["verdict"])
    assert passed == {"1": False, "2": False, "3": False} or passed == {"1": True, "2": False, "3": False}
    assert not passed["2"] and not passed["3"] and s["scenario"]["passed"] is False and s["stable"] is False


def test_fleet_scenario_refuses_vehicles_flag_and_up(capsys):
    assert cli.main(["sim", _path("fleet_3"), "--vehicles", "4", "--quiet"]) == 2
    assert "lists its own vehicles" in capsys.readouterr().err


def test_vehicles_flag_flies_a_one_vehicle_scenario_as_a_line(tmp_path):
    js = tmp_path / "two.json"
    assert cli.main(["sim", _path("ideal"), "--vehicles", "2", "--spacing", "4", "--json", str(js), "--quiet"]) == 0
    s = json.loads(js.read_text())
    assert s["fleet"]["homes"] == {"1": [0.0, 0.0, 0.0], "2": [0.0, 4.0, 0.0]} and s["scenario"]["passed"] is True
    # vehicle 1 is the scenario's one-vehicle run; vehicle 2 flies the same perfect network and setpoints
    sc, alone = _run("ideal")
    assert s["vehicles"]["1"]["rms_error_m"] == alone.summary["rms_error_m"]
    assert s["vehicles"]["2"]["rms_error_m"] == pytest.approx(alone.summary["rms_error_m"], abs=1e-9)
