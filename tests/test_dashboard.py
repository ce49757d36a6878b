"""Terminal dashboard: pure model, renderers, every control, layouts, coalescing, and one live run.

The app is driven headless with ``App.run_test`` (asyncio.run, no pytest plugin).  Controls
are checked on the wire: each test decodes the recorded (key, payload) pairs with
``MavEndpoint.parse`` and asserts the fields.  Screens are checked as text
(``DashboardApp.export_text``) built from deterministic synthetic traffic: the feed runs
without its thread (``QueueFeed(threaded=False)``) and frames are taken at fixed times.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from textual.widgets import Input, Static

from tests.support import free_base_port, leftover, signing_for_tests  # noqa: E402
from wavehil.app.dashboard import dashboard_command, views
from wavehil.app.dashboard.app import KEYMAP, DashboardApp, HelpScreen, keymap_markdown, keymap_rows
from wavehil.app.dashboard.commands import GE_PRESET, Commands, parse_impairment, parse_setpoint_fields
from wavehil.app.dashboard.feed import LatestSlot, QueueFeed, ZenohFeed
from wavehil.app.dashboard.model import DashboardState, LedgerCheck, Ring
from wavehil.app.dashboard.plot import Canvas, bar, equal_limits, heading_arrow
from wavehil.app.dashboard.synthetic import SyntheticSystem, fill_state
from wavehil.app.dashboard.waypoints import preset_waypoints
from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.shared.mavcodec import mav
from wavehil.shared.mavendpoint import LINK_CONFIG_FLAGS, TYPE_MASK_POSITION_YAW, MavEndpoint
from wavehil.shared.transport import Keys, local_mesh

ROOT = Path(__file__).resolve().parents[1]
ROLES = frozenset({"vehicle", "vehicle.running", "ground", "ground.running", "netem", "netem.running"})
T_END = 12.0
SP = (1.0, 0.5, -1.0, 0.3)  # the synthetic ground station's setpoint


def run(coro):
    return asyncio.run(coro)


def decode(payload: bytes):
    msgs = MavEndpoint().parse(payload)
    assert len(msgs) == 1, msgs
    return msgs[0]


def sent_messages(feed, key: str | None = None):
    return [decode(p) for k, p in feed.sent if key is None or k == key]


def make_feed(t_end: float = T_END, **system_kw) -> tuple[QueueFeed, SyntheticSystem]:
    feed = QueueFeed(presence=ROLES, threaded=False)
    system = SyntheticSystem(**system_kw)
    fill_state(feed.state, system, t_end, events=["ground: setpoint 1.00,0.50,-1.00,0.30"])
    return feed, system


async def frame(app, pilot, now: float = T_END) -> None:
    app.feed.pump.frame(now, force=True)
    await pilot.pause()


class Harness:
    """An app on deterministic data, ready for keys: ``async with Harness() as (app, pilot, feed)``."""

    def __init__(self, size=(80, 24), t_end=T_END, limits=None, **system_kw):
        self.feed, self.system = make_feed(t_end, **system_kw)
        self.app = DashboardApp(self.feed, limits=limits, dwell_scale=0.01)
        self.size = size
        self.t_end = t_end

    async def __aenter__(self):
        self._ctx = self.app.run_test(size=self.size)
        pilot = await self._ctx.__aenter__()
        await frame(self.app, pilot, self.t_end)
        return self.app, pilot, self.feed

    async def __aexit__(self, *exc):
        await self._ctx.__aexit__(*exc)
        assert self.feed.closed, "the app must close its feed on exit"


async def type_into(pilot, app, wid: str, text: str) -> None:
    inp = app.query_one(f"#{wid}", Input)
    inp.focus()
    inp.value = ""
    await pilot.press(*text)


async def wait_until(pilot, cond, timeout_s: float, step_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        await pilot.pause(step_s)
    return cond()


# =========================================================================== pure model
def test_ring_keeps_newest_rows_in_order():
    r = Ring(4, 2)
    assert len(r) == 0 and r.array().shape == (0, 2) and r.last() is None
    for k in range(10):
        r.append((k, -k))
    assert len(r) == 4 and r.capacity == 4
    assert r.array()[:, 0].tolist() == [6, 7, 8, 9]
    assert r.array(newest=2)[:, 1].tolist() == [-8, -9]
    assert r.last().tolist() == [9, -9]


def test_state_builds_views_from_synthetic_traffic():
    feed, system = make_feed()
    snap = feed.state.snapshot(T_END)
    assert snap.setpoint == pytest.approx(SP, abs=1e-6)
    assert snap.position[0] == pytest.approx(system._state(T_END)[0], abs=1e-5)
    assert snap.controller == "passive" and snap.receiver_down == "budget" and snap.receiver_up == "budget"
    assert snap.epsilon == 6 and snap.period_ms == 20 and snap.verdict == "ok"
    assert snap.saturated == 0b0100 and snap.thrust[2] == pytest.approx(3.07, abs=1e-6)
    assert snap.links["up"].delay_ms == 200 and snap.links["down"].duplicated == 2
    assert snap.links["up"].loss_window == pytest.approx(0.1, abs=0.02)
    assert not snap.alarm.latched and snap.lemma_checks > 500
    assert snap.ledgers["up"].checked and snap.ledgers["down"].margin > 0
    # series: 30 s window of 50 Hz positions with the setpoint beside them
    assert snap.series.shape[1] == 9 and snap.series.shape[0] == int(T_END * 50) + 1
    assert np.all(np.diff(snap.series[:, 0]) > 0)
    assert snap.series[-1, 5:9] == pytest.approx(SP, abs=1e-6)
    assert snap.events[-1].startswith("ground: setpoint")


def test_state_ignores_other_vehicles_and_garbage():
    state = DashboardState(vehicle_id=1)
    other = SyntheticSystem(vehicle_id=2)
    for _, payload in other.vehicle(1.0) + other.ground(1.0) + other.link(1.0):
        state.ingest(1.0, payload)
    state.ingest(1.0, b"\x00garbage\xfd\x01")
    snap = state.snapshot(1.0)
    assert snap.setpoint is None and math.isnan(snap.position[0]) and not snap.links
    assert snap.parse_rejects >= 1 and snap.version == 0


@pytest.mark.parametrize("broken", ["up", "down"])
def test_broken_receiver_ledger_latches_alarm_until_acknowledged(broken):
    feed, system = make_feed(t_end=2.0)
    state = feed.state
    assert not state.snapshot(2.0).alarm.latched
    system.break_ledger = broken
    for _, payload in system.vehicle(2.02) + system.ground(2.02):
        state.ingest(2.02, payload)
    snap = state.snapshot(2.02)
    assert snap.alarm.latched and f"{broken} receiver emitted" in snap.alarm.first
    system.break_ledger = None
    for _, payload in system.vehicle(2.04) + system.ground(2.04):
        state.ingest(2.04, payload)
    assert state.snapshot(2.04).alarm.latched, "the alarm stays latched after the violation ends"
    state.acknowledge()
    snap = state.snapshot(2.06)
    assert not snap.alarm.latched and snap.alarm.count >= 1 and snap.alarm.acknowledged == 1


@pytest.mark.parametrize("saturated", [0, 0b0100])
def test_lemma1_violation_latches_and_says_if_rotors_saturated(saturated):
    system = SyntheticSystem()
    state = DashboardState()
    system.saturated = saturated
    for t, _, payload in system.frames_until(1.0):
        state.ingest(t, payload)
    assert not state.snapshot(1.0).alarm.latched
    system.break_lemma, system.saturated = True, 0
    for _, payload in system.vehicle(1.02):
        state.ingest(1.02, payload)
    alarm = state.snapshot(1.02).alarm
    assert alarm.latched and alarm.first.startswith("Lemma 1 margin -0.5 < 0")
    assert ("rotors saturated 0.0 s before" in alarm.first) == bool(saturated)


def test_ledger_known_above_sent_is_caught_only_after_the_lag():
    check = LedgerCheck("up", lag_s=0.5)
    assert check.receiver(1.0, "passive", "budget", 6.0, known=10.0, emitted=9.0) == []
    assert check.sender(1.2, sent=9.5) == [], "a sender status racing the receiver's is not compared"
    assert check.sender(1.6, sent=9.5) == ["up known 10 > sent 9.5"]
    assert check.sender(2.0, sent=12.0) == []


def test_ledger_transport_check_survives_a_sender_restart_and_still_catches_a_lie():
    """A restarted sender's E_s begins at 0; the receiver's K keeps the old segment (issue #13)."""
    check = LedgerCheck("down", lag_s=0.5)
    assert check.receiver(1.0, "passive", "budget", 6.0, known=100.0, emitted=99.0) == []
    assert check.sender(1.6, sent=100.5) == []
    assert check.sender(2.0, sent=0.3) == [], "the restart itself is no violation"
    assert check.view.sent == 100.8
    # the receiver opened a new segment: K = 100.25 (old) + 2 (new incarnation's E_s)
    assert check.receiver(2.5, "passive", "budget", 6.0, known=102.25, emitted=101.0) == []
    assert check.sender(3.1, sent=4.0) == []
    # negative control: a K above everything both incarnations sent is still caught
    assert check.receiver(3.2, "passive", "budget", 6.0, known=110.0, emitted=101.0) == []
    assert check.sender(3.8, sent=5.0) == ["down known 110 > sent 105.5"]


def test_ledger_after_a_switch_is_the_true_cumulative_one_and_a_real_violation_alarms():
    """No re-baselining on a switch (issue #13): 58 emitted against 12 known is a violation."""
    check = LedgerCheck("down")
    # naive: hold_last emits without a budget; nothing is checked
    assert check.receiver(1.0, "naive", "hold_last", 6.0, known=5.0, emitted=50.0) == []
    assert not check.view.checked and check.view.margin == -45.0
    # back to passive: the baseline's excess is a real violation, said once
    assert check.receiver(2.0, "passive", "budget", 6.0, known=8.0, emitted=50.0) == [
        "down ledger overdrawn: emitted 50 > known 8"
    ]
    assert check.view.excess == 42.0 and check.view.margin == -42.0
    # a receiver handed the whole E_s again (the old double spend): 58 emitted against 12 known
    assert check.receiver(3.0, "passive", "budget", 6.0, known=12.0, emitted=58.0) == [
        "down receiver emitted 58 > known 12"
    ]
    assert check.view.checked and check.view.checks == 2 and check.view.margin == -46.0


def test_ledger_check_lets_the_excess_be_paid_back_and_alarms_when_it_grows_again():
    check = LedgerCheck("down")
    check.receiver(1.0, "naive", "hold_last", 6.0, known=5.0, emitted=50.0)
    assert check.receiver(2.0, "passive", "budget", 6.0, known=8.0, emitted=50.0) != []
    # the inherited ledger pays the excess back: K catches up, E_e does not move
    assert check.receiver(3.0, "passive", "budget", 6.0, known=30.0, emitted=50.0) == []
    assert check.receiver(4.0, "passive", "budget", 6.0, known=60.0, emitted=55.0) == []
    assert check.view.excess == 0.0 and check.view.margin == 5.0
    # negative control: once paid back, any E_e > K is a violation again
    assert check.receiver(5.0, "passive", "zero", 1.2, known=61.0, emitted=62.0) == [
        "down receiver emitted 62 > known 61"
    ]


def test_ledger_check_across_passive_switches_does_not_alarm():
    check = LedgerCheck("up")
    for t, (rx, eps, known, emitted) in enumerate(
        [
            ("budget", 6.0, 10.0, 9.0),
            ("zero", 6.0, 14.0, 13.5),
            ("playout", 1.2, 20.0, 19.0),
            ("budget", 1.2, 24.0, 24.0),
        ]
    ):
        assert check.receiver(float(t), "passive", rx, eps, known=known, emitted=emitted) == []
    assert check.view.checks == 4 and check.view.excess == 0.0


@pytest.mark.parametrize(
    "texts, match",
    [
        (("nan", "0", "-1", "0"), "N must be finite"),
        (("1", "inf", "-1", "0"), "E must be finite"),
        (("1", "0", "", "0"), "D is empty"),
        (("1", "0", "-1", "abc"), "yaw 'abc' is not a number"),
    ],
)
def test_setpoint_text_rejects(texts, match):
    with pytest.raises(ValueError, match=match):
        parse_setpoint_fields(*texts)


def test_setpoint_fields_and_limits():
    assert parse_setpoint_fields(" 1 ", "0.5", "-1", "180") == pytest.approx((1, 0.5, -1, math.pi))
    cmds = Commands(Keys(3), SetpointLimits(geofence_m=10.0, max_altitude_m=5.0, min_altitude_m=0.0))
    with pytest.raises(ValueError, match="geofence"):
        cmds.setpoint((8, 8, -1, 0), (0, 0, -1, 0), 0.0)
    with pytest.raises(ValueError, match="above"):
        cmds.setpoint((0, 0, -6, 0), (0, 0, -1, 0), 0.0)
    key, payload = cmds.setpoint((1, 2, -3, 3 * math.pi / 2), (0, 0, -1, 0), 1.5)  # yaw wraps to -π/2
    msg = decode(payload)
    assert key == "wavehil/3/setpoint" and msg.target_system == 3 and msg.time_boot_ms == 1500
    assert msg.type_mask == TYPE_MASK_POSITION_YAW and msg.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    assert (msg.x, msg.y, msg.z, msg.yaw) == pytest.approx((1, 2, -3, -math.pi / 2), abs=1e-6)


@pytest.mark.parametrize(
    "args, match",
    [
        (("", "", ""), "type a delay"),
        (("-5", "", ""), "delay must be in"),
        (("", "x", ""), "not a number"),
        (("", "", "150"), "loss % must be in"),
        (("nan", "", ""), "finite"),
    ],
)
def test_impairment_text_rejects(args, match):
    with pytest.raises(ValueError, match=match):
        parse_impairment(*args)


@pytest.mark.parametrize("name, count", [("square", 6), ("circle", 18), ("figure-8", 26), ("figure8", 26)])
def test_presets_stay_around_the_centre_and_come_back(name, count):
    centre = (1.0, -2.0, -1.5, 0.4)
    wps = preset_waypoints(name, centre, size_m=3.0)  # square side / circle diameter / figure-8 length
    assert len(wps) == count and wps[-1] == centre
    arr = np.asarray(wps)
    assert np.all(np.hypot(arr[:, 0] - 1.0, arr[:, 1] + 2.0) <= 1.5 * math.sqrt(2) + 1e-9)
    assert np.all(arr[:, 2] == -1.5) and np.all(arr[:, 3] == 0.4)
    assert len({(round(w[0], 6), round(w[1], 6)) for w in wps}) >= 5
    with pytest.raises(ValueError):
        preset_waypoints("zigzag", centre)


def test_canvas_draws_braille_lines_and_marks():
    c = Canvas(10, 2)
    c.plot([0, 1], [0.5, 0.5], (0, 1), (0, 1), "cyan")
    c.mark(0.0, 1.0, (0, 1), (0, 1), "X", "red")
    lines = [t.plain for t in c.render()]
    assert len(lines) == 2 and all(len(s) == 10 for s in lines)
    assert lines[0][0] == "X"
    # y = 0.5 of 8 dot rows rounds to dot row 4 (top of cell row 1): dots 0x01|0x08 in every cell
    assert set(lines[1]) == {chr(0x2809)} and set(lines[0][1:]) == {chr(0x2800)}
    xlim, ylim = equal_limits([0, 4], [0, 1], 20, 5)
    assert (xlim[1] - xlim[0]) / 39 == pytest.approx((ylim[1] - ylim[0]) / 19)
    assert heading_arrow(0.0) == "↑" and heading_arrow(math.pi / 2) == "→" and heading_arrow(math.nan) == "●"
    assert bar(0.5, 4) == "██  " and bar(1.0, 3) == "███" and bar(math.nan, 2) == "  "


def test_keymap_lists_every_binding_once():
    keys = [k for entry in KEYMAP for k in entry[0].split(",")]
    assert len(keys) == len(set(keys))
    table = keymap_markdown()
    assert table.count("\n") == len(keymap_rows()) + 1
    assert "`Shift+A`" in table and "`PgUp`" in table and "`[`" in table
    assert table in (ROOT / "README.md").read_text(encoding="utf-8"), "README key map out of date"


def test_dashboard_command_forwards_transport_flags():
    class A:
        vehicle_id, base_port, connect, zenoh_mode, multicast, zenoh_config = (
            4,
            24000,
            ["tcp/h:1"],
            "client",
            True,
            None,
        )

    cmd = dashboard_command(A())
    assert cmd[1:4] == ["-m", "wavehil", "dashboard"]
    assert cmd[4:] == [
        "--vehicle-id",
        "4",
        "--base-port",
        "24000",
        "--connect",
        "tcp/h:1",
        "--zenoh-mode",
        "client",
        "--multicast",
        "--parent-pid",
        str(os.getpid()),
    ]  # the launcher is the parent
    import argparse

    from wavehil.app.dashboard import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(cmd[3:])  # the dashboard accepts every flag it is given
    assert args.parent_pid == os.getpid() and args.connect == ["tcp/h:1"] and args.base_port == 24000


def test_run_dashboard_watches_its_parent_before_the_app_runs(monkeypatch):
    import argparse

    import wavehil.app.dashboard.app as app_module
    from wavehil.app.dashboard import register
    from wavehil.app.dashboard.app import run_dashboard

    calls = []
    # patched where run_dashboard looks them up (imported at the top of the app module)
    monkeypatch.setattr(app_module, "ZenohFeed", lambda keys, transport, rate_hz, signing: QueueFeed(keys))
    monkeypatch.setattr(app_module, "watch_parent", lambda pid, on_gone: calls.append(("watch", pid, on_gone)))
    monkeypatch.setattr(DashboardApp, "run", lambda self: calls.append(("run", self.handle_signals)))
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert run_dashboard(parser.parse_args(["dashboard", "--parent-pid", "4242"])) == 0
    assert [c[:2] for c in calls] == [("watch", 4242), ("run", True)]
    got = []  # the parent's death is a SIGTERM to the dashboard itself
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    try:
        calls[0][2]("launcher (pid 4242) gone")
        deadline = time.monotonic() + 2
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert got == [signal.SIGTERM]
    calls.clear()
    assert run_dashboard(parser.parse_args(["dashboard"])) == 0
    assert [c[:2] for c in calls] == [("watch", None), ("run", True)]  # watch_parent(None): not watched


def test_cli_registers_dashboard_subcommand():
    import argparse

    from wavehil.app.dashboard import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["dashboard", "--vehicle-id", "2", "--base-port", "25000", "--rate-hz", "5"])
    assert args.vehicle_id == 2 and args.base_port == 25000 and args.rate_hz == 5 and callable(args.func)
    assert args.parent_pid is None  # started by hand: not watched
    assert local_mesh("dashboard", 25000).listen == ()


# =========================================================================== failsafe, fault history
VEH = MavEndpoint(system_id=1, component_id=1)
NET = MavEndpoint(system_id=1, component_id=200)
GND = MavEndpoint(system_id=255, component_id=190)


#: WAVEHIL_LOOP_STATUS payload length without its extension fields (failsafe uint8, link_silence_s float)
LOOP_BASE_LEN = mav.MAVLink_wavehil_loop_status_message.unpacker.size - 5


def loop_frame(t: float, **ext) -> bytes:
    """A WAVEHIL_LOOP_STATUS of vehicle 1 at vehicle time ``t``; ``ext``: failsafe / link_silence_s."""
    return VEH.loop_status(
        time_usec=int(t * 1e6),
        vehicle_id=1,
        controller="passive",
        receiver="budget",
        epsilon=6.0,
        period_ms=20.0,
        **ext,
    )


def fault_texts(snap) -> list[str]:
    return [f.text for f in snap.faults]


def test_failsafe_engage_and_clear_give_one_history_entry_per_transition():
    state = DashboardState()
    for k in range(5):  # link up: a period of silence at most
        state.ingest(1.0 + 0.02 * k, loop_frame(1.0 + 0.02 * k, failsafe=0, link_silence_s=0.02))
    snap = state.snapshot(1.1)
    assert snap.failsafe == "none" and snap.link_silence_s == pytest.approx(0.02)
    assert snap.faults == () and "link ok" in views.vehicle_panel(snap).plain
    assert views.failsafe_banner(snap) is None
    for k in range(10):  # repeated HOLD frames: one entry
        t = 3.0 + 0.1 * k
        state.ingest(t, loop_frame(t, failsafe=mav.WAVEHIL_FAILSAFE_HOLD, link_silence_s=2.0 + 0.1 * k))
    snap = state.snapshot(4.0)
    assert snap.failsafe == "hold" and snap.link_silence_s == pytest.approx(2.9)
    (engaged,) = snap.faults
    assert engaged.text == "FAILSAFE HOLD: no downlink for 2.0 s" and engaged.level == "error"
    assert (engaged.t, engaged.vehicle_t_s) == (3.0, 3.0)
    assert "verdict ok  FAILSAFE HOLD 2.9 s" in views.vehicle_panel(snap).plain
    assert "⚠ FAILSAFE HOLD (no downlink 2.9 s) — holding its position" in views.failsafe_banner(snap).plain
    # recovery: failsafe NONE with zero silence is cut from the frame by MAVLink 2 truncation,
    # and reads as "none" (the receiver zero-fills what was trimmed)
    assert loop_frame(9.0, failsafe=0, link_silence_s=0.0)[1] == loop_frame(9.0)[1] <= LOOP_BASE_LEN
    for k in range(5):
        state.ingest(9.0 + 0.02 * k, loop_frame(9.0 + 0.02 * k))
    snap = state.snapshot(9.1)
    assert snap.failsafe == "none" and snap.link_silence_s == 0.0
    assert fault_texts(snap) == [
        "FAILSAFE HOLD: no downlink for 2.0 s",
        "failsafe cleared after 6.0 s (HOLD): downlink back",
    ]
    assert snap.faults[1].level == "ok" and snap.faults[1].t == 9.0
    assert "verdict ok  link ok" in views.vehicle_panel(snap).plain and views.failsafe_banner(snap) is None
    # RTL turning into LAND near home is a transition too
    state.ingest(20.0, loop_frame(20.0, failsafe=mav.WAVEHIL_FAILSAFE_RTL, link_silence_s=2.0))
    state.ingest(25.0, loop_frame(25.0, failsafe=mav.WAVEHIL_FAILSAFE_LAND, link_silence_s=7.0))
    state.ingest(25.1, loop_frame(25.1, failsafe=mav.WAVEHIL_FAILSAFE_LAND, link_silence_s=7.1))
    assert fault_texts(state.snapshot(25.1))[2:] == ["FAILSAFE RTL: no downlink for 2.0 s", "FAILSAFE RTL → LAND"]


def test_link_quiet_is_shown_before_the_failsafe_engages():
    state = DashboardState()
    state.ingest(1.0, loop_frame(1.0, failsafe=0, link_silence_s=1.2))
    snap = state.snapshot(1.0)
    assert "link quiet 1.2 s" in views.vehicle_panel(snap).plain and snap.faults == ()


def test_peer_running_token_lost_and_back_gives_two_history_entries():
    state = DashboardState()
    state.set_presence({"vehicle", "ground", "netem"}, 0.5)
    state.set_presence(ROLES, 1.0)  # first start of the loops: not a fault
    assert state.snapshot(1.0).faults == ()
    for t in (2.0, 2.1, 2.2):  # the ground loop stops, its session stays
        state.set_presence(ROLES - {"ground.running"}, t)
    state.set_presence(ROLES, 4.0)
    state.set_presence(ROLES, 4.1)
    snap = state.snapshot(5.0)
    assert fault_texts(snap) == ["ground stopped (running token lost, session up)", "ground running again"]
    assert [(f.t, f.level) for f in snap.faults] == [(2.0, "error"), (4.0, "ok")]
    state.set_presence(ROLES - {"vehicle", "vehicle.running"}, 6.0)  # the vehicle process killed
    snap = state.snapshot(6.0)
    assert fault_texts(snap)[2:] == ["vehicle gone (session lost)"]  # one entry for both tokens
    assert snap.faults[-1].level == "error"


# --------------------------------------------------------------------------- late, not gone (StallWatch)
class Traffic:
    """Synthetic traffic at the real rates through a threadless feed, with the feed's 10 Hz frames.

    ``silent``: role -> (t0, t1), a role that sends nothing for t0 < t < t1."""

    def __init__(self, roles=ROLES, **state_kw):
        self.feed = QueueFeed(presence=roles, threaded=False, **state_kw)
        self.state = self.feed.state
        self.system = SyntheticSystem()
        self.k = 0  # next 50 Hz tick

    def until(self, t_end: float, silent=None) -> None:
        silent = silent or {}
        while self.k / 50 <= t_end + 1e-9:
            t = self.k / 50

            def sends(role, t=t):
                t0, t1 = silent.get(role, (math.inf, -math.inf))
                return not t0 < t < t1

            frames = []
            if sends("vehicle"):
                frames += self.system.vehicle(t)
            if sends("ground"):
                frames += self.system.ground(t)
            if self.k % 5 == 0 and sends("netem"):  # link stats at the shim's 10 Hz
                frames += self.system.link(t)
            for _, payload in frames:
                self.state.ingest(t, payload)
            if self.k % 5 == 0:
                self.feed.pump.frame(t)  # set_presence(roles, t) and a snapshot, as the thread does
            self.k += 1

    def faults(self) -> list[tuple[float, str, str]]:
        return [(round(f.t, 6), f.text, f.level) for f in self.state.faults]


def test_vehicle_silent_4_s_with_its_tokens_up_is_stalled_then_back_never_gone():
    tr = Traffic()
    tr.until(2.0)
    assert tr.faults() == [] and tr.state.snapshot(2.0).health == dict.fromkeys(
        ("vehicle", "ground", "netem"), "running"
    )
    tr.until(4.0, silent={"vehicle": (2.0, 6.0)})  # SIGSTOP: nothing for 4 s, the session stays up
    snap = tr.state.snapshot(4.0)
    assert snap.health == {"vehicle": "stalled", "ground": "running", "netem": "running"}
    assert views.role_state(snap, "vehicle") == ("●", "bold yellow")
    assert views.role_word(snap, "vehicle") == ("stalled", "bold yellow")
    procs = views.process_panel(snap).plain
    assert "vehicle stalled heard 2 s ago" in procs and "ground  running heard < 1 s" in procs, procs
    assert "gone" not in procs
    # the first receipt more than 1 s after the last one (ground status at 3.02 s) tells
    assert tr.faults() == [(3.02, "vehicle stalled (silent 1.0 s, session up)", "warning")]
    tr.until(10.0, silent={"vehicle": (2.0, 6.0)})
    snap = tr.state.snapshot(10.0)
    assert tr.faults() == [
        (3.02, "vehicle stalled (silent 1.0 s, session up)", "warning"),
        (6.0, "vehicle back after 4.0 s stalled", "ok"),
    ]
    assert snap.health["vehicle"] == "running" and views.role_state(snap, "vehicle") == ("●", "bold green")
    assert "vehicle running heard < 1 s" in views.process_panel(snap).plain
    assert tr.state.health.counts["vehicle"] == {"stalls": 1, "longest_stall_s": 4.0, "gone": 0}
    assert not any("gone" in text for _, text, _ in tr.faults())


def test_lost_tokens_are_one_gone_entry_and_a_restart_one_running_again():
    tr = Traffic()
    tr.until(2.0)
    killed = ROLES - {"vehicle", "vehicle.running"}
    tr.feed.roles = set(killed)  # kill -9: both tokens go (seen at the 2.1 s frame)
    tr.until(8.0, silent={"vehicle": (2.0, math.inf)})
    snap = tr.state.snapshot(8.0)
    assert tr.faults() == [(2.1, "vehicle gone (session lost)", "error")]  # no "stalled", no second "gone"
    assert snap.health["vehicle"] == "gone"
    assert views.role_state(snap, "vehicle") == ("○", "red") and views.role_word(snap, "vehicle") == (
        "gone",
        "bold red",
    )
    tr.feed.roles = set(killed | {"vehicle"})  # restarted: its session first ...
    tr.until(8.4, silent={"vehicle": (2.0, math.inf)})
    tr.feed.roles = set(ROLES)  # ... then its loop, and data again
    tr.until(12.0, silent={"vehicle": (2.0, 8.6)})
    assert tr.faults() == [
        (2.1, "vehicle gone (session lost)", "error"),
        (8.1, "vehicle session back", "ok"),
        (8.5, "vehicle running again", "ok"),
    ]
    assert tr.state.snapshot(12.0).health["vehicle"] == "running"
    # both tokens back at once: one entry; then a stall of the restarted vehicle is told as usual
    tr.feed.roles = set(killed)
    tr.until(13.0, silent={"vehicle": (12.0, math.inf)})
    tr.feed.roles = set(ROLES)
    tr.until(14.0, silent={"vehicle": (12.0, 13.3)})
    tr.until(16.0, silent={"vehicle": (14.0, 15.5)})
    assert tr.faults()[3:] == [
        (12.1, "vehicle gone (session lost)", "error"),
        (13.1, "vehicle running again", "ok"),
        (15.02, "vehicle stalled (silent 1.0 s, session up)", "warning"),
        (15.5, "vehicle back after 1.5 s stalled", "ok"),
    ]
    assert tr.state.health.counts["vehicle"] == {"stalls": 1, "longest_stall_s": 1.5, "gone": 2}


def test_a_stall_that_ends_in_a_lost_session_is_stalled_then_gone():
    tr = Traffic()
    tr.until(2.0)
    tr.until(5.0, silent={"ground": (2.0, math.inf)})
    tr.feed.roles = set(ROLES - {"ground", "ground.running"})  # the lease expired
    tr.until(7.0, silent={"ground": (2.0, math.inf)})
    assert tr.faults() == [
        (3.02, "ground stalled (silent 1.0 s, session up)", "warning"),
        (5.1, "ground gone (session lost)", "error"),
    ]
    assert tr.state.health.counts["ground"] == {"stalls": 1, "longest_stall_s": 0.0, "gone": 1}


def test_a_stopped_loop_is_stopped_not_also_stalled():
    tr = Traffic()
    tr.until(2.0)
    tr.feed.roles = set(ROLES - {"netem.running"})  # the shim's loop ends, its session stays
    tr.until(6.0, silent={"netem": (2.0, math.inf)})
    snap = tr.state.snapshot(6.0)
    assert tr.faults() == [(2.1, "netem stopped (running token lost, session up)", "error")]
    assert views.role_word(snap, "netem") == ("up", "yellow") and views.role_state(snap, "netem") == ("◐", "yellow")
    tr.feed.roles = set(ROLES)  # running again, but silent: judged afresh from then
    tr.until(8.0, silent={"netem": (2.0, 7.5)})
    assert tr.faults()[1:] == [
        (6.1, "netem running again", "ok"),
        (7.12, "netem stalled (silent 1.0 s, session up)", "warning"),
        (7.5, "netem back after 1.4 s stalled", "ok"),
    ]


def test_a_silence_seen_only_between_two_receipts_is_one_stall():
    """No frame tick in between (the feed thread was busy): the gap between two messages still tells."""
    state = DashboardState()
    state.set_presence(ROLES, 0.5)
    state.ingest(1.0, loop_frame(1.0))
    state.ingest(5.0, loop_frame(5.0))
    assert [(f.t, f.text, f.level) for f in state.snapshot(5.0).faults] == [
        (5.0, "vehicle stalled (silent 4.0 s, session up)", "warning"),
        (5.0, "vehicle back after 4.0 s stalled", "ok"),
    ]


def test_data_without_a_running_token_is_never_called_stalled():
    """Without a ``<role>.running`` token the dashboard cannot say "session up": no stall entries."""
    state = DashboardState()
    state.ingest(1.0, loop_frame(1.0))
    state.ingest(5.0, loop_frame(5.0))  # 4 s of silence, no liveliness at all
    snap = state.snapshot(10.0)
    assert snap.faults == () and snap.health["vehicle"] == "stalled"
    assert views.role_word(snap, "vehicle") == ("absent", "")


def test_stall_threshold_is_well_above_every_publish_period():
    import inspect

    from wavehil.app.health import DEFAULT_STALL_AFTER_S
    from wavehil.netem.shim import Shim

    stats_period_s = inspect.signature(Shim.__init__).parameters["stats_period_s"].default
    assert DashboardState().health.stall_after_s == DEFAULT_STALL_AFTER_S
    assert 5 * stats_period_s <= DEFAULT_STALL_AFTER_S, "the shim's link stats would look like stalls"
    assert 5 * (1 / 50) <= DEFAULT_STALL_AFTER_S  # vehicle telemetry and ground status
    assert DashboardState(stall_after_s=3.0).health.stall_after_s == 3.0
    with pytest.raises(ValueError, match="stall_after_s"):
        DashboardState(stall_after_s=0.0)


def test_blackout_start_and_end_per_direction():
    state = DashboardState()

    def stats(t, direction, active, blackout_dropped=0):
        state.ingest(
            t,
            NET.link_stats(
                time_usec=int(t * 1e6),
                vehicle_id=1,
                direction=direction,
                sent=int(50 * t),
                blackout_active=active,
                blackout_dropped=blackout_dropped,
            ),
        )

    stats(1.0, 0, False)
    stats(1.0, 1, False)
    for k in range(5):  # 0 → 1 on the uplink, repeated
        stats(2.0 + 0.1 * k, 0, True, 5 * k)
        stats(2.0 + 0.1 * k, 1, False)
    snap = state.snapshot(2.5)
    assert fault_texts(snap) == ["uplink blackout started"]
    assert "now link" not in views.faults_panel(snap).plain  # failsafe not reported here
    assert (
        "uplink BLACKOUT" in views.faults_panel(snap).plain
        and "downlink BLACKOUT" not in views.faults_panel(snap).plain
    )
    stats(12.0, 0, False, 500)  # 1 → 0
    stats(12.1, 0, False, 500)
    snap = state.snapshot(12.1)
    assert fault_texts(snap) == ["uplink blackout started", "uplink blackout ended after 10.0 s (500 dropped)"]
    assert [f.level for f in snap.faults] == ["warning", "ok"]
    assert "BLACKOUT" not in views.faults_panel(snap).plain


def test_ground_rejected_counter_is_summarised_at_most_once_a_second():
    state = DashboardState()
    for t, rejected in (
        (1.0, 3),
        (1.2, 5),
        (1.5, 9),
        (2.0, 9),
        (2.3, 12),
        (2.4, 12),
        (5.0, 0),
        (7.0, 1),
    ):  # 5.0: the ground station restarted
        state.ingest(t, GND.ground_status(time_usec=int(t * 1e6), vehicle_id=1, rejected=rejected))
    snap = state.snapshot(7.0)
    assert fault_texts(snap) == [
        "ground rejected +2 frames (5 total)",
        "ground rejected +7 frames (12 total)",
        "ground rejected +1 frames (1 total)",
    ]
    assert [f.t for f in snap.faults] == [1.2, 2.3, 7.0]


def test_fault_history_is_bounded_and_the_panel_shows_the_newest_last():
    state = DashboardState()
    for k in range(60):
        state.set_presence(ROLES if k % 2 == 0 else ROLES - {"netem.running"}, float(k))
    snap = state.snapshot(60.0)
    assert len(snap.faults) == DashboardState.FAULTS_KEPT
    lines = views.faults_panel(snap, lines=3).plain.split("\n")
    assert len(lines) == 4 and "(+47 older)" in lines[0]
    assert lines[-1].endswith("netem stopped (running token lost, session up)") and "1 s ago" in lines[-1]
    assert "netem running again" in lines[-2]


def test_loop_status_without_extension_bytes_reads_as_no_failsafe():
    """A frame without the extension bytes (an older vehicle, or a healthy one whose zeros MAVLink 2
    trimmed) means failsafe NONE, silence 0, as the receiver zero-fills; only a message object of a
    dialect without the fields at all leaves the state unknown."""
    system = SyntheticSystem()
    system.failsafe = None  # an older vehicle: no failsafe / link_silence_s
    state = DashboardState()
    payload = system.vehicle(1.0)[-1][1]
    assert payload[1] <= LOOP_BASE_LEN  # the payload length: no extension bytes
    state.ingest(1.0, payload)
    snap = state.snapshot(1.0)
    assert snap.controller == "passive" and snap.lemma_checks == 1  # the rest of the frame is used
    assert snap.failsafe == "none" and snap.link_silence_s == 0.0 and snap.faults == ()
    assert "verdict ok  link ok" in views.vehicle_panel(snap).plain
    assert views.failsafe_banner(snap) is None
    # a message object of a dialect without the fields at all
    other = DashboardState()
    msg = MavEndpoint().parse(payload)[0]
    del msg.failsafe, msg.link_silence_s
    other.ingest_message(1.1, msg)
    snap = other.snapshot(1.1)
    assert snap.failsafe == "" and math.isnan(snap.link_silence_s) and snap.faults == ()
    assert "verdict ok  failsafe –" in views.vehicle_panel(snap).plain
    assert views.faults_panel(snap).plain.startswith("now failsafe – (not reported)")


def test_failsafe_banner_flight_panel_and_faults_page_in_the_app():
    async def go():
        async with Harness() as (app, pilot, feed):
            assert "verdict ok  link ok" in app.export_text()
            system = SyntheticSystem()
            system.failsafe, system.link_silence_s = mav.WAVEHIL_FAILSAFE_HOLD, 2.3
            feed.state.ingest(T_END + 0.02, system.vehicle(T_END + 0.02)[-1][1])
            feed.roles = set(ROLES - {"ground.running"})
            await frame(app, pilot, T_END + 0.02)
            lines = _check_frame(app.export_text(), (80, 24))
            text = "\n".join(lines)
            assert "⚠ FAILSAFE HOLD (no downlink 2.3 s) — holding its position · 5: faults" in text
            assert "verdict ok  FAILSAFE HOLD 2.3 s" in text and "t 12.0 s" in text
            await pilot.press("5")
            text = "\n".join(_check_frame(app.export_text(), (80, 24)))
            assert "Fault history" in text and "Vehicle" not in text
            assert "now FAILSAFE HOLD (no downlink 2.3 s)" in text
            assert "t   12.0 s    0 s ago  FAILSAFE HOLD: no downlink for 2.3 s" in text
            assert "t   12.0 s    0 s ago  ground stopped (running token lost, session up)" in text
            order = [text.index(s) for s in ("FAILSAFE HOLD: no downlink", "ground stopped")]
            assert order == sorted(order), "newest last"
            feed.state.ingest(T_END + 5, SyntheticSystem().vehicle(T_END + 5)[-1][1])  # downlink back
            feed.roles = set(ROLES)
            await frame(app, pilot, T_END + 5)
            text = app.export_text()
            assert "now link ok" in text and "FAILSAFE HOLD (no downlink" not in text
            assert "failsafe cleared after 5.0 s (HOLD): downlink back" in text and "ground running again" in text
            assert "5 s ago  FAILSAFE HOLD: no downlink" in text

    run(go())


# =========================================================================== controls (80×24)
def test_setpoint_form_typed_and_sent():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("s")
            assert app.page == "command" and app.focused.id == "sp-n"
            # the form starts at the current setpoint; focus selects the text, typing replaces it
            assert app.query_one("#sp-n", Input).value == "1"
            await pilot.press("2", "tab", "-", "1", "tab", "-", "2", ".", "5", "tab", "9", "0", "enter")
            msgs = sent_messages(feed)
            assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED"]
            m = msgs[0]
            assert feed.sent[0][0] == "wavehil/1/setpoint" and m.target_system == 1
            assert (m.x, m.y, m.z, m.yaw) == pytest.approx((2, -1, -2.5, math.pi / 2), abs=1e-6)
            assert m.type_mask == TYPE_MASK_POSITION_YAW
            assert "sent N +2.00 E -1.00 D -2.50" in app.export_text()
            await pilot.press("escape")
            assert app.focused is None

    run(go())


NUDGES = [
    (("up",), (1.5, 0.5, -1.0, 0.3)),
    (("down",), (0.5, 0.5, -1.0, 0.3)),
    (("right",), (1.0, 1.0, -1.0, 0.3)),
    (("left",), (1.0, 0.0, -1.0, 0.3)),
    (("pageup",), (1.0, 0.5, -1.5, 0.3)),
    (("pagedown",), (1.0, 0.5, -0.5, 0.3)),
    (("right_square_bracket",), (1.0, 0.5, -1.0, 0.3 + math.radians(15))),
    (("left_square_bracket",), (1.0, 0.5, -1.0, 0.3 - math.radians(15))),
    (("up", "up", "left"), (2.0, 0.0, -1.0, 0.3)),  # nudges accumulate on what we sent
    (("h",), (0.0, 0.0, 0.0, 0.0)),
]


def test_nudge_and_home_keys():
    async def go():
        async with Harness() as (app, pilot, feed):
            for keys, expected in NUDGES:
                app.commands.commanded = None  # start each case from the ground's setpoint
                feed.sent.clear()
                await pilot.press(*keys)
                msgs = sent_messages(feed, "wavehil/1/setpoint")
                assert len(msgs) == len(keys), keys
                m = msgs[-1]
                assert (m.x, m.y, m.z, m.yaw) == pytest.approx(expected, abs=1e-6), keys

    run(go())


def test_preset_trajectories_publish_successive_waypoints():
    async def go():
        async with Harness() as (app, pilot, feed):
            for key, name in (("r", "square"), ("o", "circle"), ("8", "figure8")):
                app.commands.commanded = None
                feed.sent.clear()
                await pilot.press(key)
                want = preset_waypoints(name, SP)
                assert app.runner.name == name and feed.sent
                assert await wait_until(pilot, lambda: not app.runner.active, 10.0)
                got = [(m.x, m.y, m.z, m.yaw) for m in sent_messages(feed, "wavehil/1/setpoint")]
                assert len(got) == len(want), name
                for g, w in zip(got, want):
                    assert g == pytest.approx(w, abs=1e-5), name
                assert f"{name} finished" in app.export_text()

    run(go())


def test_stop_trajectory_key():
    async def go():
        async with Harness() as (app, pilot, feed):
            app.dwell_scale = 1.0
            await pilot.press("r")
            assert len(feed.sent) == 1 and app.runner.active
            await pilot.press("z")
            assert not app.runner.active
            await pilot.pause(0.3)
            assert len(feed.sent) == 1

    run(go())


def test_waypoint_list_add_fly_clear():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("w")  # nothing to fly yet
            assert feed.sent == [] and "no waypoint list" in app.export_text()
            for values in (("2", "0", "-1", "0"), ("2", "2", "-1.5", "45")):
                for wid, text in zip(("sp-n", "sp-e", "sp-d", "sp-yaw"), values):
                    await type_into(pilot, app, wid, text)
                await pilot.press("escape", "a")
            assert len(app.runner.waypoints) == 2 and feed.sent == []
            await pilot.press("4")
            assert "waypoints: 2 points" in app.export_text()
            await pilot.press("w")
            assert await wait_until(pilot, lambda: not app.runner.active, 5.0)
            got = [(m.x, m.y, m.z, m.yaw) for m in sent_messages(feed)]
            assert len(got) == 2
            assert got[0] == pytest.approx((2, 0, -1, 0), abs=1e-6)
            assert got[1] == pytest.approx((2, 2, -1.5, math.radians(45)), abs=1e-6)
            await pilot.press("x")
            assert app.runner.waypoints == [] and "no waypoints" in app.export_text()

    run(go())


def link_msgs(feed):
    msgs = sent_messages(feed, "wavehil/1/netem/control")
    assert all(m.get_type() == "WAVEHIL_LINK_CONFIG" and m.vehicle_id == 1 for m in msgs)
    return msgs


def test_direction_selector_and_delay_steps():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("plus")
            await pilot.press("u", "minus")  # up only
            await pilot.press("u", "plus")  # down only
            await pilot.press("u")  # back to both
            assert app.direction == "both"
            msgs = link_msgs(feed)
            assert [m.direction for m in msgs] == [2, 0, 1]
            assert [m.delay_ms for m in msgs] == [250.0, 150.0, 250.0]  # from the configured 200 ms
            assert all(m.flags == LINK_CONFIG_FLAGS["delay_ms"] for m in msgs)

    run(go())


def test_impairment_form_applies_delay_jitter_loss():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("u")  # up
            await pilot.press("i")
            assert app.page == "link" and app.focused.id == "imp-delay"
            await pilot.press("3", "0", "0", "tab", "2", "5", "tab", "1", "2", ".", "5", "enter")
            (m,) = link_msgs(feed)
            assert m.direction == 0
            assert m.flags == LINK_CONFIG_FLAGS["delay_ms"] | LINK_CONFIG_FLAGS["jitter_ms"] | LINK_CONFIG_FLAGS["loss"]
            assert (m.delay_ms, m.jitter_ms, m.loss) == pytest.approx((300, 25, 0.125), abs=1e-6)
            # a single field changes only that parameter
            await type_into(pilot, app, "imp-jitter", "")
            await type_into(pilot, app, "imp-loss", "")
            await type_into(pilot, app, "imp-delay", "40")
            await pilot.press("enter")
            m = link_msgs(feed)[-1]
            assert m.flags == LINK_CONFIG_FLAGS["delay_ms"] and m.delay_ms == 40
            assert "up: delay 40ms" in app.export_text()

    run(go())


def test_burst_blackout_reset_keys():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("g", "b")
            await type_into(pilot, app, "imp-blackout", "5.5")
            await pilot.press("enter")  # enter in the blackout field starts it
            await pilot.press("escape", "n")
            ge, b1, b2, reset = link_msgs(feed)
            assert ge.flags == mav.WAVEHIL_LINK_CONFIG_FLAG_GE and ge.direction == 2
            assert (ge.ge_p, ge.ge_r, ge.ge_loss_bad, ge.ge_loss_good) == pytest.approx(
                tuple(GE_PRESET[k] for k in ("ge_p", "ge_r", "ge_loss_bad", "ge_loss_good")), abs=1e-6
            )
            assert b1.flags == mav.WAVEHIL_LINK_CONFIG_FLAG_BLACKOUT and b1.blackout_s == 2.0
            assert b2.blackout_s == 5.5
            assert reset.reset == 1 and reset.flags == 0

    run(go())


def test_controller_switch_and_naive_banner():
    async def go():
        async with Harness() as (app, pilot, feed):
            assert "NAIVE controller" not in app.export_text()
            await pilot.press("m")
            (m,) = sent_messages(feed, "wavehil/1/mode")
            assert m.get_type() == "WAVEHIL_MODE" and m.vehicle_id == 1
            assert m.controller == 1 and m.receiver == 255 and math.isnan(m.epsilon) and m.playout_d == 65535
            # the loop reports naive: a red banner, and m goes back to passive
            app.feed.state.ingest(T_END, SyntheticSystem(controller="naive").vehicle(T_END + 0.02)[-1][1])
            await frame(app, pilot)
            text = app.export_text()
            assert "NAIVE controller (vehicle): NOT passive" in text and "NAIVE" in text.splitlines()[0]
            await pilot.press("m")
            assert sent_messages(feed, "wavehil/1/mode")[-1].controller == 0

    run(go())


def test_alarm_banner_and_acknowledge_key():
    async def go():
        async with Harness() as (app, pilot, feed):
            sys_ = SyntheticSystem()
            sys_.break_lemma = True
            feed.state.ingest(T_END + 0.02, sys_.vehicle(T_END + 0.02)[-1][1])
            await frame(app, pilot, T_END + 0.02)
            text = app.export_text()
            assert "PASSIVITY VIOLATED (latched): Lemma 1 margin -0.5 < 0" in text and "ALARM" in text
            await pilot.press("A")
            await frame(app, pilot, T_END + 0.04)
            assert "PASSIVITY VIOLATED" not in app.export_text()
            await pilot.press("3")
            assert "no violation since acknowledgement #1" in app.export_text()

    run(go())


def test_pause_freezes_the_view_and_resume_shows_latest():
    async def go():
        async with Harness() as (app, pilot, feed):
            shown = app.updates
            await pilot.press("p")
            assert "PAUSED" in app.export_text()
            feed.state.ingest(T_END + 1, SyntheticSystem(setpoint=(3, 3, -2, 0)).ground(T_END + 1)[0][1])
            await frame(app, pilot, T_END + 1)
            assert app.updates == shown and app.snapshot.setpoint == pytest.approx(SP, abs=1e-6)
            await pilot.press("p")
            assert app.updates == shown + 1 and app.snapshot.setpoint == pytest.approx((3, 3, -2, 0))
            assert "PAUSED" not in app.export_text()

    run(go())


def test_page_keys_and_help_screen_and_quit():
    async def go():
        async with Harness() as (app, pilot, feed):
            titles = {
                "1": "Vehicle",
                "2": "Link per direction",
                "3": "Passivity ledgers",
                "4": "Waypoints & presets",
                "5": "Fault history",
            }
            for key, title in titles.items():
                await pilot.press(key)
                text = app.export_text()
                assert title in text
                for other in set(titles.values()) - {title}:
                    assert other not in text
            await pilot.press("question_mark")
            assert isinstance(app.screen, HelpScreen)
            assert "wavehil dashboard — keys" in app.export_text()
            body = app.screen.query_one("#help-body", Static).render()
            for keys, what in keymap_rows():  # every key is listed (the body scrolls at 80×24)
                assert keys in str(body) and what in str(body)
            scroll = app.screen.query_one("#help-scroll")
            assert scroll.max_scroll_y > 0
            await pilot.press("pagedown")
            assert scroll.scroll_y > 0 or scroll.scroll_target_y > 0
            await pilot.press("escape")
            assert not isinstance(app.screen, HelpScreen)
            await pilot.press("q")
            await pilot.pause()
            assert not app.is_running

    run(go())


def test_help_blocks_other_keys_survives_updates_and_ctrl_c_quits():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("f1")
            assert isinstance(app.screen, HelpScreen)
            await pilot.press("m", "h", "up")  # no command while the help is open
            assert feed.sent == []
            feed.state.ingest(T_END + 1, SyntheticSystem(setpoint=(2, 2, -2, 0)).ground(T_END + 1)[0][1])
            await frame(app, pilot, T_END + 1)  # the main screen keeps updating underneath
            assert app.snapshot.setpoint == pytest.approx((2, 2, -2, 0))
            await pilot.press("q")  # q closes the help first
            assert not isinstance(app.screen, HelpScreen) and app.is_running
            await pilot.press("ctrl+c")
            await pilot.pause()
            assert not app.is_running

    run(go())


def test_run_dashboard_rejects_bad_flags_before_opening_zenoh():
    import argparse

    from wavehil.app.dashboard import register
    from wavehil.app.dashboard.app import run_dashboard
    from wavehil.app.flags import CliError

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    for argv, match in (
        (["--home", "1,2"], "--home expects"),
        (["--home", "99,0,0,0"], "geofence"),
        (["--rate-hz", "0"], "--rate-hz"),
        (["--geofence-m", "-1"], "geofence_m"),
    ):
        with pytest.raises(CliError, match=match):
            run_dashboard(parser.parse_args(["dashboard", *argv]))


# =========================================================================== validation
def test_setpoint_outside_geofence_or_nan_publishes_nothing():
    async def go():
        async with Harness(limits=SetpointLimits(geofence_m=1.2, min_altitude_m=-5)) as (app, pilot, feed):
            await pilot.press("up")  # (1.5, 0.5) is 1.58 m out: beyond the 1.2 m fence
            assert feed.sent == []
            await pilot.press("4")
            assert "✗ setpoint N=1.5, E=0.5 is outside the 1.2 m geofence" in app.export_text()
            await pilot.press("s")
            await type_into(pilot, app, "sp-n", "nan")
            await pilot.press("enter")
            assert feed.sent == []
            assert "✗ N must be finite, got 'nan'" in app.export_text()
            await type_into(pilot, app, "sp-n", "5")
            await pilot.press("enter")
            assert feed.sent == [] and "outside the 1.2 m geofence" in app.export_text()
            await pilot.press("escape", "r")  # the square leaves the fence: rejected before flying
            assert feed.sent == [] and not app.runner.active
            assert "waypoint 1:" in app.export_text()

    run(go())


def test_bad_impairment_values_publish_nothing():
    async def go():
        async with Harness() as (app, pilot, feed):
            await pilot.press("i", "1", "5", "0", "0", "0", "enter")
            assert feed.sent == [] and "✗ delay must be in 0..10000" in app.export_text()
            await type_into(pilot, app, "imp-delay", "")
            await type_into(pilot, app, "imp-loss", "abc")
            await pilot.press("enter")
            assert feed.sent == [] and "✗ loss % 'abc' is not a number" in app.export_text()
            await type_into(pilot, app, "imp-blackout", "-1")
            await pilot.press("enter")
            assert feed.sent == [] and "✗ blackout must be in (0, 600] s" in app.export_text()

    run(go())


# =========================================================================== screens
def _check_frame(text: str, size) -> list[str]:
    lines = text.rstrip("\n").split("\n")
    assert len(lines) == size[1] and max(len(s) for s in lines) <= size[0]
    return lines


def test_screens_80x24_deterministic():
    async def go():
        async with Harness() as (app, pilot, feed):
            pages = {}
            for key in "1234":
                await pilot.press(key)
                pages[key] = _check_frame(app.export_text(), (80, 24))
            top = pages["1"][0]
            for needle in ("●veh", "●gnd", "●net", "PASSIVE budget ε6 T_N20ms", "ok", "passive✓"):
                assert needle in top
            assert top.rstrip().endswith("⇄both"), top
            flight = "\n".join(pages["1"])
            for needle in (
                "N   +0.97  E   +0.53  D   -1.00 m",
                "ψ   +17.2°",
                "3.07N SAT",
                "verdict ok  link ok",
                "t 12.0 s",
                "sp  +1.00  +0.50  -1.00 ψ +17°",
                "N–E map",
                "m across",
                "sp  +1.00m",
                "ψ  +17.18°",
            ):
                assert needle in flight, needle
            link = "\n".join(pages["2"])
            for needle in (
                "200 │ 200.4 / 201.6",
                "10.0 │ 5 s 10.0",
                "reord 1  dup 2  corrupt 1",
                "600 / 531",
                "3 at ground",
                "applies to (u):  both",
            ):
                assert needle in link, needle
            passivity = "\n".join(pages["3"])
            for needle in (
                "up                 48        47.2      45.312      1.888  ✓ budget",
                "Lemma 1",
                "601 checks",
                "no violation since the dashboard started",
                "vehicle running heard < 1 s",
                "step late p99 0.85 ms",
                "ground: setpoint 1.00",
            ):
                assert needle in passivity, needle
            command = "\n".join(pages["4"])
            for needle in ("now +1.00 +0.50 -1.00 +17°", "fence 50 m  alt -5..30 m", "controller PASSIVE"):
                assert needle in command, needle

    run(go())


def test_full_layout_on_a_big_terminal_shows_every_panel():
    async def go():
        async with Harness(size=(160, 48)) as (app, pilot, feed):
            assert app.full_layout
            lines = _check_frame(app.export_text(), (160, 48))
            text = "\n".join(lines)
            for title in (
                "Vehicle",
                "N–E map",
                "N E D ψ vs setpoint",
                "Link per direction",
                "Impairments",
                "Passivity ledgers",
                "Processes",
                "Setpoint",
                "Waypoints",
                "Controller",
                "Fault history",
            ):
                assert title in text, title
            assert "no faults since the dashboard started" in text
            assert "1 Flight" not in text  # no page bar: everything is on screen
            await pilot.press("o")  # waypoints appear on the map as digits
            await frame(app, pilot)
            assert "circle: 18 points" in app.export_text()
            await pilot.resize_terminal(80, 24)
            await pilot.pause()
            assert not app.full_layout and "1 Flight" in app.export_text()

    run(go())


# =========================================================================== coalescing
def test_latest_slot_notifies_once_until_taken():
    slot = LatestSlot()
    assert slot.put(1) is True and slot.put(2) is False and slot.put(3) is False
    assert slot.take() == 3 and slot.take() is None and slot.replaced == 2
    assert slot.put(4) is True


def test_ten_thousand_messages_give_a_bounded_number_of_ui_updates():
    async def go():
        feed = QueueFeed(presence=ROLES, rate_hz=10.0)  # the real feed thread
        system = SyntheticSystem()
        app = DashboardApp(feed)
        async with app.run_test(size=(80, 24)) as pilot:
            t0 = time.monotonic()
            n = 0
            k = 0
            while n < 10000:
                t = k / 1000.0  # a 1 kHz source, delivered as fast as possible
                for _, payload in system.vehicle(t, position_only=True):
                    feed.put(payload)
                    n += 1
                k += 1
            last_n = float(np.float32(system._state((k - 1) / 1000.0)[0]))  # LOCAL_POSITION_NED is float32
            assert await wait_until(pilot, lambda: feed.inbox.empty() and app.snapshot.position[0] == last_n, 20.0)
            await pilot.pause(0.3)
            elapsed = time.monotonic() - t0
            assert feed.pump.ingested == n
            bound = 10.0 * elapsed + 3
            assert 1 <= app.received_updates <= bound, (app.received_updates, elapsed)
            assert app.updates == app.received_updates
            assert app.snapshot.series.shape[0] == feed.state.series.capacity  # 10 s at 1 kHz > 6000 rows kept

    run(go())


# =========================================================================== live, real processes
def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _seen(app, t0: float, log_path: Path | None = None) -> str:
    """What the dashboard saw, for a failure message: presence, health, the fault history, events."""
    s = app.snapshot
    ages = {k: round(v, 1) for k, v in sorted(s.heard_age_s.items())}
    faults = "".join(f"\n    t+{f.t - t0:6.1f} s [{f.level}] {f.text}" for f in s.faults) or " (none)"
    out = (
        f"\n  {time.monotonic() - t0:.1f} s after the launch"
        f"\n  presence {sorted(s.presence)}\n  health {s.health}  heard ages {ages}"
        f"\n  controller vehicle {s.controller!r} ground {s.ground_controller!r}  failsafe {s.failsafe!r}"
        f"\n  position {s.position}  setpoint {s.setpoint}  links {sorted(s.links)}"
        f"\n  fault history:{faults}\n  events {list(s.events)}"
    )
    if log_path is not None and log_path.exists():
        tail = log_path.read_text(errors="replace").splitlines()[-15:]
        out += "\n  wavehil up output (last lines):" + "".join(f"\n    {line}" for line in tail)
    return out


@pytest.mark.system
def test_end_to_end_setpoint_typed_in_the_form_flies_the_real_vehicle(tmp_path):
    base = free_base_port()
    # the run must outlast every wait below (worst case ~45 s after the vehicle is seen): a run that
    # ends mid-test would look like a lost vehicle.  The test stops it with SIGINT when done.
    cmd = [
        sys.executable,
        "-m",
        "wavehil",
        "up",
        "--headless",
        "--duration",
        "120",
        "--base-port",
        str(base),
        "--quiet",
    ]
    log_path = tmp_path / "up.log"
    t0 = time.monotonic()
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 45
        while not _port_open(base + 2):  # the vehicle listens
            assert proc.poll() is None, f"wavehil up exited early ({proc.returncode}): {log_path.read_text()}"
            assert time.monotonic() < deadline, f"the vehicle does not listen after 45 s: {log_path.read_text()}"
            time.sleep(0.1)

        async def go():
            feed = ZenohFeed(Keys(1), local_mesh("dashboard", base), signing=signing_for_tests())
            app = DashboardApp(feed)
            try:
                async with app.run_test(size=(100, 30)) as pilot:

                    def seen() -> str:
                        return _seen(app, t0, log_path)

                    assert await wait_until(
                        pilot,
                        lambda: "vehicle.running" in app.snapshot.presence and math.isfinite(app.snapshot.position[0]),
                        40.0,
                    ), f"vehicle not seen:{seen()}"
                    await pilot.press("s")
                    for wid, text in zip(("sp-n", "sp-e", "sp-d", "sp-yaw"), ("1", "0.5", "-1", "0")):
                        await type_into(pilot, app, wid, text)
                    await pilot.press("enter")
                    target = (1.0, 0.5, -1.0)

                    def arrived():
                        s = app.snapshot
                        return (
                            s.setpoint is not None
                            and s.setpoint[:3] == pytest.approx(target, abs=1e-6)
                            and math.dist(s.position, target) < 0.3
                        )

                    assert await wait_until(pilot, arrived, 20.0), f"not arrived at {target}:{seen()}"
                    # the energy ledgers must hold; Lemma 1 may dip only after rotor saturation
                    # (its assumption), and the alarm must then say so
                    alarm = app.snapshot.alarm
                    assert not alarm.latched or all("rotors saturated" in a for a in (alarm.first, alarm.last)), (
                        f"{alarm}{seen()}"
                    )
                    assert app.snapshot.controller == "passive" and app.snapshot.links, seen()
                    # the other two command channels reach the shim and the loop
                    await pilot.press("escape", "plus", "b")  # leave the form; +50 ms both ways; 2 s blackout
                    assert await wait_until(
                        pilot,
                        lambda: (
                            all(v.delay_ms == 50 for v in app.snapshot.links.values())
                            and any(v.blackout_active for v in app.snapshot.links.values())
                        ),
                        8.0,
                    ), f"no +50 ms and blackout on the links {app.snapshot.links}:{seen()}"
                    await pilot.press("m")
                    # 15 s: a loaded CI machine once missed 8 s (the message says what was seen)
                    assert await wait_until(
                        pilot,
                        lambda: app.snapshot.controller == "naive" and app.snapshot.ground_controller == "naive",
                        15.0,
                    ), f"the switch to naive was not confirmed:{seen()}"
                    assert "NAIVE controller (vehicle and ground)" in app.export_text(), seen()
                    # late is fine (stalled → back); a lost session is not
                    gone = [f.text for f in app.snapshot.faults if " gone " in f.text or "stopped" in f.text]
                    assert gone == [], f"a process was lost during the run:{seen()}"
                    await pilot.press("q")
                    await pilot.pause()
            finally:
                feed.close()
            assert feed._closed

        run(go())
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    deadline = time.monotonic() + 10
    while leftover(base) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert leftover(base) == [], "leftover wavehil processes"
    assert proc.returncode in (0, 130), f"{proc.returncode}: {log_path.read_text(errors='replace')[-3000:]}"


def _reference_frame(t: float, n: float, e: float, d: float, yaw: float) -> bytes:
    """The ground's POSITION_TARGET_LOCAL_NED: its shaped reference at ground time ``t``."""
    return GND.build(
        "POSITION_TARGET_LOCAL_NED",
        time_boot_ms=int(t * 1e3),
        coordinate_frame=1,
        type_mask=0b0000101111111000,
        x=n,
        y=e,
        z=d,
        yaw=yaw,
    )


def test_vehicle_panel_shows_the_shaped_reference_and_what_it_has_to_go():
    state = DashboardState()
    assert "ref –" in views.vehicle_panel(state.snapshot(0.0)).plain  # nothing heard yet
    # a 20 m step north: the ground reports the setpoint, its shaper has flown 4.5 m of it
    state.ingest(1.0, GND.ground_status(time_usec=1_000_000, vehicle_id=1, setpoint=(20.0, 0.0, -2.0, 0.0)))
    state.ingest(1.0, _reference_frame(1.0, 4.5, 0.0, -2.0, 0.0))
    snap = state.snapshot(1.0)
    assert snap.reference == pytest.approx((4.5, 0.0, -2.0, 0.0))
    text, style = views.reference_text(snap)
    assert text == "ref  +4.50  +0.00  -2.00 →15.5m" and style == "cyan"
    # a non-finite reference is not shown: the last good one stays
    state.ingest(1.1, _reference_frame(1.1, math.nan, 0.0, -2.0, 0.0))
    assert state.snapshot(1.1).reference == pytest.approx((4.5, 0.0, -2.0, 0.0))
    # arrived: the reference sits at the setpoint (within 1 cm and 0.01 rad)
    state.ingest(20.0, _reference_frame(20.0, 20.0, 0.0, -2.0, 0.0))
    text, style = views.reference_text(state.snapshot(20.0))
    assert text == "ref +20.00  +0.00  -2.00 ψ +0°" and style == "dim"
    assert text in views.vehicle_panel(state.snapshot(20.0)).plain


def test_process_panel_shows_the_runs_shaper_and_air(tmp_path):
    """`wavehil up` hands the dashboard its loop.json: the shaper limits and the air are on screen."""
    from wavehil.shared.config import LoopConfig, write_loop_config

    snap = DashboardState().snapshot(0.0)
    assert "shaper" not in views.process_panel(snap).plain  # attached by hand, without a loop file: nothing
    calm = views.process_panel(snap, LoopConfig()).plain
    assert "shaper 1.5 m/s 1 m/s² h, 1 m/s 0.5 m/s² v  air calm" in calm
    windy = LoopConfig(wind=(3, 0, 0), gusts=((5, 2, 0, 4, 0),), turbulence="moderate", shaper=False)
    text = views.loop_settings_text(windy)
    assert text == "shaper off  air wind 3,0,0 m/s, 1 gust, moderate turbulence (Lemma 1 not judged)"
    noisy = views.loop_settings_text(LoopConfig(sensor_noise="position=0.02"))
    assert noisy.endswith("air calm  sensors position=0.02 (Lemma 1 not judged)"), noisy
    assert "sensors" not in views.loop_settings_text(LoopConfig())
    # the flag reads the file up writes; a broken file is a clear error, not a crash
    from wavehil.app.dashboard import dashboard_command  # noqa: F401  (the flag lives beside it)
    from wavehil.app.dashboard.app import run_dashboard
    from wavehil.app.flags import CliError

    path = tmp_path / "loop.json"
    write_loop_config(windy, str(path))
    bad = tmp_path / "bad.json"
    bad.write_text('{"wind": [1, 2]}')

    class Args:
        vehicle_id = 1
        loop_config = str(bad)

    with pytest.raises(CliError, match="wind"):
        run_dashboard(Args())


# =========================================================================== fleet page (#16)
def make_fleet_feed(count: int = 3, t_end: float = T_END, fleet=None, **fleet_kw):
    """A fleet feed without its thread on ``t_end`` s of synthetic traffic of every vehicle:
    vehicle k (k = 0 …) flies to SP + (0.5 k, 0, 0, 0) in its own frame, link delay 200 + 50 k ms."""
    from wavehil.app.dashboard.feed import FleetQueueFeed
    from wavehil.app.dashboard.synthetic import SyntheticFleet
    from wavehil.app.fleet import line_fleet

    fleet = fleet or line_fleet(count, 2.0)
    feed = FleetQueueFeed(fleet, presence={v: ROLES for v in fleet.ids}, threaded=False)
    traffic = SyntheticFleet(fleet, **fleet_kw)
    return feed, traffic


class FleetHarness(Harness):
    """``Harness`` on a fleet: ``async with FleetHarness(3) as (app, pilot, feed)``; ``self.traffic``
    holds each vehicle's SyntheticSystem (break one before entering)."""

    def __init__(self, count: int = 3, size=(80, 24), t_end=T_END, fleet=None, prepare=None, **fleet_kw):
        from wavehil.app.dashboard.synthetic import fill_fleet_state

        self.feed, self.traffic = make_fleet_feed(count, t_end, fleet, **fleet_kw)
        if prepare is not None:
            prepare(self.traffic.systems)
        fill_fleet_state(self.feed.state, self.traffic, t_end)
        self.app = DashboardApp(self.feed, dwell_scale=0.01)
        self.size = size
        self.t_end = t_end


def fleet_rows(text: str) -> dict[int, str]:
    """The fleet table's row of each vehicle id, from the screen text."""
    import re

    rows = {}
    for line in text.splitlines():
        m = re.match(r"│ ([▶ ])\s*(\d+) ", line)
        if m:
            rows[int(m.group(2))] = line
    return rows


def map_marks(text: str, chars: str) -> dict[str, list[tuple[int, int]]]:
    """(row, column) of each of ``chars`` inside the fleet map panel (between its title and legend)."""
    lines = text.splitlines()
    top = next(i for i, s in enumerate(lines) if "Fleet map" in s)
    bottom = next(i for i, s in enumerate(lines) if "m across" in s and i > top)
    out: dict[str, list[tuple[int, int]]] = {c: [] for c in chars}
    for r in range(top + 1, bottom):
        for c, ch in enumerate(lines[r][1:-1]):
            if ch in out:
                out[ch].append((r, c))
    return out


def test_fleet_state_routes_by_tag_and_counts_what_belongs_to_no_vehicle():
    from wavehil.app.dashboard.fleetmodel import FleetState
    from wavehil.app.fleet import line_fleet
    from wavehil.shared.transport import Inbound

    state = FleetState(line_fleet(2))
    one, two = SyntheticSystem(1, setpoint=(1, 0, -1, 0)), SyntheticSystem(2, setpoint=(-3, 0, -2, 0))
    for t in (0.0, 5.0):
        for _, payload in one.vehicle(t):
            state.ingest_item(Inbound("1", t, payload))
        for _, payload in two.vehicle(t):
            state.ingest_item(Inbound("2", t, payload))
    # vehicle 2's frames tagged as vehicle 1's are not vehicle 1's: its state checks the source id
    state.ingest_item(Inbound("1", 6.0, two.vehicle(6.0, position_only=True)[0][1]))
    state.ingest_item(Inbound("9", 6.0, one.vehicle(6.0)[0][1]))  # no vehicle 9 in the fleet
    state.ingest_item(Inbound("2", 6.0, b"\x00garbage"))  # a bad payload: rejected by its parser
    snap = state.snapshot(6.0)
    assert snap.unrouted == 1
    # each vehicle's own newest position (LOCAL_POSITION_NED carries float32: 1e-6 m)
    assert snap.vehicle(1).position[0] == pytest.approx(one._state(5.0)[0], abs=1e-6)
    assert snap.vehicle(2).position[0] == pytest.approx(two._state(5.0)[0], abs=1e-6)
    assert snap.vehicle(1).series.shape[0] == 2 and snap.vehicle(2).series.shape[0] == 2
    # fleet frame = home + local: vehicle 2's home is 2 m east
    assert snap.fleet_position(2)[1] == pytest.approx(2.0 + snap.vehicle(2).position[1])
    assert snap.vehicle(2).parse_rejects >= 1 and snap.vehicle(1).parse_rejects == 0


def test_fleet_presence_reads_every_vehicles_tokens_from_one_wildcard():
    from wavehil.app.dashboard.feed import FleetPresence

    p = FleetPresence((1, 2, 3))
    p.update("wavehil/2/alive/vehicle", True)
    p.update("wavehil/2/alive/vehicle.running", True)
    p.update("wavehil/3/alive/ground", True)
    p.update("wavehil/9/alive/vehicle", True)  # not in the fleet
    p.update("wavehil/x/alive/vehicle", True)  # not a vehicle id
    p.update("other/1/alive/vehicle", True)
    p.update("wavehil/1/telemetry", True)
    p.update("wavehil/3/alive/ground", False)
    assert p.snapshot() == {1: set(), 2: {"vehicle", "vehicle.running"}, 3: set()}


def test_fleet_page_shows_every_vehicle_at_its_fleet_position():
    async def go():
        async with FleetHarness(3) as (app, pilot, feed):
            assert app.page == "fleet"  # a fleet opens on its fleet page
            text = "\n".join(_check_frame(app.export_text(), (80, 24)))
            assert "6 Fleet" in text and "Vehicles" in text and "Fleet map" in text
            rows = fleet_rows(text)
            assert sorted(rows) == [1, 2, 3], text
            snap = app.fleet_snapshot
            for k, vid in enumerate((1, 2, 3)):
                # local position ≈ SP + (0.5 k, 0, 0) (12 s of a τ = 1.5 s approach, ±0.03 m wobble);
                # the fleet frame adds the home, 2 k m east: the row shows both sums to 0.1 m
                n, e, d = snap.fleet_position(vid)
                assert (n, e, d) == pytest.approx((1.0 + 0.5 * k, 0.5 + 2.0 * k, -1.0), abs=0.1)
                assert f"{n:+5.1f} {e:+5.1f} {d:+5.1f}" in rows[vid], rows[vid]
                assert "200ms" in rows[1] and f"{200 + 50 * k}ms" in rows[vid]  # each its own link
                assert "✓✓" in rows[vid] and "ALARM" not in rows[vid]
            assert rows[1].startswith("│ ▶") and not rows[2].startswith("│ ▶")
            marks = map_marks(text, "123H")
            assert all(len(marks[c]) == 1 for c in "123"), marks
            (r1, c1), (r2, c2), (r3, c3) = (marks[c][0] for c in "123")
            assert c1 < c2 < c3, "homes 2 m apart east: vehicle 1 west of 2 west of 3"
            assert r1 >= r2 >= r3 and r1 > r3, "vehicle 3 flies 1 m further north than vehicle 1"
            assert len(marks["H"]) == 3 and len({r for r, _ in marks["H"]}) == 1, "three homes on one east line"
            assert [c for _, c in sorted(marks["H"], key=lambda m: m[1])] == sorted(c for _, c in marks["H"])

    run(go())


def test_fleet_map_uses_the_fleets_own_homes():
    """Homes from the fleet description, not a line: a vehicle whose home is 6 m north shows there."""
    from wavehil.app.fleet import Fleet, Member

    fleet = Fleet.from_json(Fleet((Member(4, (0.0, 0.0, 0.0)), Member(7, (6.0, -3.0, 0.0)))).to_json())

    async def go():
        async with FleetHarness(fleet=fleet, step=(0.0, 0.0, 0.0, 0.0)) as (app, pilot, feed):
            text = app.export_text()
            rows = fleet_rows(text)
            assert sorted(rows) == [4, 7]
            assert "+1.0  +0.5  -1.0" in rows[4] and "+7.0  -2.5  -1.0" in rows[7], rows
            marks = map_marks(text, "47")
            (r4, c4), (r7, c7) = marks["4"][0], marks["7"][0]
            assert r7 < r4 and c7 < c4, "vehicle 7 is north-west of vehicle 4"

    run(go())


def test_selecting_vehicle_2_sends_its_setpoints_and_commands_on_its_own_keys():
    async def go():
        async with FleetHarness(3) as (app, pilot, feed):
            await pilot.press("v")
            assert app.selected == 2
            assert " wavehil 2  2/3" in app.export_text().splitlines()[0]
            await pilot.press("s")  # the form opens with vehicle 2's setpoint (its own frame)
            assert app.page == "command" and app.query_one("#sp-n", Input).value == "1.5"
            await pilot.press("2", "tab", "-", "1", "tab", "-", "2", "tab", "0", "enter")
            assert [k for k, _ in feed.sent] == ["wavehil/2/setpoint"]
            m = sent_messages(feed)[0]
            assert m.target_system == 2 and (m.x, m.y, m.z) == pytest.approx((2, -1, -2), abs=1e-6)
            assert "✓ 2: sent N +2.00 E -1.00 D -2.00" in app.export_text()
            await pilot.press("escape", "up", "m", "plus")
            keys = [k for k, _ in feed.sent]
            assert keys == ["wavehil/2/setpoint", "wavehil/2/setpoint", "wavehil/2/mode", "wavehil/2/netem/control"]
            nudge, mode, link = sent_messages(feed)[1:]
            assert nudge.target_system == 2 and nudge.x == pytest.approx(2.5, abs=1e-6)  # from what we sent
            assert mode.vehicle_id == 2 and link.vehicle_id == 2
            assert link.delay_ms == 300.0  # vehicle 2's configured 250 ms + 50
            feed.sent.clear()
            await pilot.press("V", "up")  # back to vehicle 1: its own setpoint, not vehicle 2's
            assert app.selected == 1
            (m,) = sent_messages(feed, "wavehil/1/setpoint")
            assert m.target_system == 1 and m.x == pytest.approx(SP[0] + 0.5, abs=1e-6)
            assert not any(k.startswith("wavehil/2/") for k, _ in feed.sent)
            await pilot.press("V")
            assert app.selected == 3  # cycles

    run(go())


def test_a_trajectory_goes_on_on_its_vehicle_while_another_is_operated():
    async def go():
        async with FleetHarness(2) as (app, pilot, feed):
            app.dwell_scale = 0.25  # 1 s a corner: time to operate vehicle 2 meanwhile
            await pilot.press("r")  # the square on vehicle 1
            await pilot.press("v", "down")  # vehicle 2 nudged south while 1 flies
            assert app.ops[1].runner.active and not app.ops[2].runner.active
            assert await wait_until(pilot, lambda: not app.ops[1].runner.active, 10.0)
            ones = sent_messages(feed, "wavehil/1/setpoint")
            twos = sent_messages(feed, "wavehil/2/setpoint")
            want = preset_waypoints("square", SP)
            assert len(ones) == len(want) and all(m.target_system == 1 for m in ones)
            for g, w in zip(ones, want):
                assert (g.x, g.y, g.z, g.yaw) == pytest.approx(w, abs=1e-5)
            assert len(twos) == 1 and twos[0].x == pytest.approx(SP[0] + 0.5 - 0.5, abs=1e-6)

    run(go())


def test_a_vehicle_whose_ledger_fails_or_failsafe_engages_shows_in_its_row_and_the_fleet_alarm():
    def prepare(systems):
        systems[3].break_ledger = "down"  # vehicle 3's downlink receiver emits more than it knows

    async def go():
        async with FleetHarness(3, prepare=prepare) as (app, pilot, feed):
            hold = SyntheticSystem(2, setpoint=(1.5, 0.5, -1.0, 0.3))
            hold.failsafe, hold.link_silence_s = mav.WAVEHIL_FAILSAFE_HOLD, 2.3
            feed.state.ingest(2, T_END + 0.02, hold.vehicle(T_END + 0.02)[-1][1])
            await frame(app, pilot, T_END + 0.02)
            text = "\n".join(_check_frame(app.export_text(), (80, 24)))
            assert "⚠ FLEET: vehicle 3 PASSIVITY VIOLATED · vehicle 2 FAILSAFE HOLD" in text
            rows = fleet_rows(text)
            assert "✓✗" in rows[3] and "ALARM" in rows[3], rows[3]
            assert "HOLD 2.3s" in rows[2] and "ALARM" not in rows[2], rows[2]
            assert "✓✓" in rows[1] and " ok " in rows[1] and "ALARM" not in rows[1], rows[1]
            await pilot.press("1")  # vehicle 1's own pages: no alarm of its own, the fleet alarm stays
            text = app.export_text()
            assert "⚠ FLEET: vehicle 3" in text and "PASSIVITY VIOLATED (latched)" not in text
            await pilot.press("v", "v")  # vehicle 3: its own alarm banner; A acknowledges its alarm only
            text = app.export_text()
            assert "PASSIVITY VIOLATED (latched): down receiver" in text or "down ledger" in text, text
            await pilot.press("A")
            await frame(app, pilot, T_END + 0.04)
            assert not app.fleet_snapshot.vehicle(3).alarm.latched
            text = app.export_text()
            assert "vehicle 3 PASSIVITY VIOLATED" not in text and "vehicle 2 FAILSAFE HOLD" in text

    run(go())


def test_a_fleet_of_one_looks_as_today():
    """A one-vehicle fleet is today's dashboard: the same screens, no page 6, v does nothing."""
    from wavehil.app.dashboard.feed import FleetQueueFeed
    from wavehil.app.fleet import line_fleet

    async def screens(app, feed):
        out = []
        async with app.run_test(size=(80, 24)) as pilot:
            feed.pump.frame(T_END, force=True)
            await pilot.pause()
            for key in "123456v":
                await pilot.press(key)
                out.append(app.export_text())
        return out

    today, _ = make_feed()
    one = FleetQueueFeed(line_fleet(1), presence={1: ROLES}, threaded=False)
    fill_state(one.state.state(1), SyntheticSystem(), T_END, events=["ground: setpoint 1.00,0.50,-1.00,0.30"])
    app_today, app_one = DashboardApp(today), DashboardApp(one)
    assert not app_one.is_fleet and app_one.pages == app_today.pages
    shown = run(screens(app_one, one))
    assert shown == run(screens(app_today, today))
    assert "6 Fleet" not in shown[0] and "Vehicles" not in shown[5] and "wavehil 1 " in shown[6]


def test_fleet_snapshots_stay_bounded_with_four_vehicles():
    """The one pump and latest-wins slot bound the UI at 10 snapshots a second whatever N is."""
    from wavehil.app.dashboard.feed import FleetQueueFeed
    from wavehil.app.fleet import line_fleet

    async def go():
        fleet = line_fleet(4)
        feed = FleetQueueFeed(fleet, presence={v: ROLES for v in fleet.ids}, rate_hz=10.0)  # the real thread
        systems = {v: SyntheticSystem(v) for v in fleet.ids}
        app = DashboardApp(feed)
        async with app.run_test(size=(80, 24)) as pilot:
            t0 = time.monotonic()
            n = k = 0
            while n < 10000:
                t = k / 1000.0  # four 1 kHz sources, delivered as fast as possible
                for vid, system in systems.items():
                    for _, payload in system.vehicle(t, position_only=True):
                        feed.put(vid, payload)
                        n += 1
                k += 1
            last_n = float(np.float32(systems[4]._state((k - 1) / 1000.0)[0]))

            def done():
                return feed.inbox.empty() and app.fleet_snapshot.vehicle(4).position[0] == last_n

            assert await wait_until(pilot, done, 20.0)
            await pilot.pause(0.3)
            elapsed = time.monotonic() - t0
            assert feed.pump.ingested == n
            assert 1 <= app.received_updates <= 10.0 * elapsed + 3, (app.received_updates, elapsed)
            assert all(app.fleet_snapshot.vehicle(v).series.shape[0] == k for v in fleet.ids)

    run(go())


def test_dashboard_command_forwards_the_fleet(tmp_path):
    import argparse

    from wavehil.app.dashboard import register
    from wavehil.app.fleet import line_fleet

    class A:
        vehicle_id, base_port, vehicles, spacing = 3, 24000, 4, 2.5

    path = tmp_path / "fleet.json"
    cmd = dashboard_command(A(), fleet_file=path)
    assert cmd[cmd.index("--fleet") + 1] == str(path) and "--vehicles" not in cmd
    cmd_flags = dashboard_command(A())  # no file: the flags themselves
    assert cmd_flags[cmd_flags.index("--vehicles") + 1 :][:3] == ["4", "--spacing", "2.5"]
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    from wavehil.app.dashboard.app import fleet_of_args

    path.write_text(line_fleet(4, 2.5, 3).to_json())
    assert fleet_of_args(parser.parse_args(cmd[3:])) == line_fleet(4, 2.5, 3)
    assert fleet_of_args(parser.parse_args(cmd_flags[3:])) == line_fleet(4, 2.5, 3)


def test_run_dashboard_opens_a_fleet_feed_for_a_fleet_and_rejects_a_bad_one(monkeypatch, tmp_path):
    import argparse

    import wavehil.app.dashboard.app as app_module
    from wavehil.app.dashboard import register
    from wavehil.app.dashboard.app import run_dashboard
    from wavehil.app.dashboard.feed import FleetQueueFeed
    from wavehil.app.flags import CliError
    from wavehil.app.fleet import Fleet, Member

    opened = []
    monkeypatch.setattr(
        app_module, "ZenohFeed", lambda keys, transport, rate_hz, signing: opened.append(keys) or QueueFeed(keys)
    )
    monkeypatch.setattr(
        app_module,
        "FleetZenohFeed",
        lambda fleet, transport, rate_hz, signing: opened.append(fleet) or FleetQueueFeed(fleet),
    )
    monkeypatch.setattr(DashboardApp, "run", lambda self: opened.append(("ran", self.fleet_ids)))
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert run_dashboard(parser.parse_args(["dashboard", "--vehicles", "3", "--vehicle-id", "5"])) == 0
    assert opened[0].ids == (5, 6, 7) and opened[0].member(7).home == (0.0, 4.0, 0.0)
    assert opened[1] == ("ran", (5, 6, 7))
    opened.clear()
    path = tmp_path / "fleet.json"
    path.write_text(Fleet((Member(2, (1.0, 1.0, 0.0)), Member(9))).to_json())
    assert run_dashboard(parser.parse_args(["dashboard", "--fleet", str(path)])) == 0
    assert opened[0].ids == (2, 9) and opened[1] == ("ran", (2, 9))
    opened.clear()
    assert run_dashboard(parser.parse_args(["dashboard", "--vehicles", "1", "--vehicle-id", "4"])) == 0
    assert isinstance(opened[0], Keys) and opened[0].vehicle_id == 4  # a fleet of one: today's feed
    opened.clear()
    bad = tmp_path / "bad.json"
    bad.write_text('{"members": [{"vehicle_id": 1}, {"vehicle_id": 1}]}')
    for argv, match in (
        (["--fleet", str(bad)], "given twice"),
        (["--fleet", str(tmp_path / "missing.json")], "cannot read"),
        (["--fleet", str(path), "--vehicles", "2"], "not both"),
        (["--vehicles", "40"], "--vehicles"),
        (["--vehicles", "2", "--spacing", "0.1"], "--spacing"),
    ):
        with pytest.raises(CliError, match=match):
            run_dashboard(parser.parse_args(["dashboard", *argv]))
    assert opened == [], "nothing opened for a bad fleet"


@pytest.mark.system
def test_fleet_zenoh_feed_routes_each_vehicles_traffic_and_publishes_on_its_keys():
    """Three vehicles' traffic and tokens on one Zenoh mesh reach their own rows; a command for
    vehicle 2 is published on wavehil/2/… only."""
    from wavehil.app.dashboard.feed import FleetZenohFeed
    from wavehil.app.fleet import line_fleet
    from wavehil.shared.transport import Node

    base = free_base_port()
    fleet = line_fleet(3)
    source = Node("vehicle", Keys(1), local_mesh("vehicle", base), announce=False)
    feed = None
    tokens: list = []
    try:
        liveliness = source.session.liveliness()
        tokens = [liveliness.declare_token(Keys(vid).alive("vehicle")) for vid in fleet.ids]
        tokens += [liveliness.declare_token(Keys(vid).alive("vehicle.running")) for vid in (1, 2)]  # not 3
        for vid in fleet.ids:
            source.subscribe(Keys(vid).setpoint, f"sp{vid}")
        pubs = {vid: source.publisher(Keys(vid).telemetry, realtime=False) for vid in fleet.ids}
        feed = FleetZenohFeed(fleet, local_mesh("dashboard", base))
        feed.pump.start(lambda: None, thread=False)
        systems = {vid: SyntheticSystem(vid, setpoint=(vid, 0.0, -1.0, 0.0)) for vid in fleet.ids}

        def arrived(snap) -> bool:
            return (
                snap is not None
                and all(0.5 * v < snap.vehicle(v).position[0] < v + 0.1 for v in fleet.ids)
                and all("vehicle.running" in snap.vehicle(v).presence for v in (1, 2))
            )

        deadline = time.monotonic() + 30
        t = 0.0
        snap = None
        while time.monotonic() < deadline:
            for vid, system in systems.items():
                for _, payload in system.vehicle(t, position_only=True):
                    pubs[vid].put(payload)
            t += 0.5
            time.sleep(0.05)
            feed.pump.drain()
            feed.pump.frame(time.monotonic(), force=True)
            snap = feed.take()
            if arrived(snap):
                break
        seen = {v: (snap.vehicle(v).position, sorted(snap.vehicle(v).presence)) for v in fleet.ids} if snap else None
        print("seen", seen)
        # vehicle v flies to N = v (τ = 1.5 s): each row holds its own vehicle's position, nobody else's
        assert arrived(snap), seen
        assert "vehicle.running" not in snap.vehicle(3).presence and "vehicle" in snap.vehicle(3).presence, seen
        cmd = Commands(Keys(2)).setpoint((1.0, 2.0, -1.0, 0.0), (0.0, 0.0, 0.0, 0.0), 1.0)
        got = []
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            feed.publish(*cmd)
            time.sleep(0.1)
            got = source.drain()
        print("received", [(i.tag, len(i.payload)) for i in got])
        assert got and {i.tag for i in got} == {"sp2"}
        with pytest.raises(KeyError):
            feed.publish("wavehil/9/setpoint", cmd[1])
    finally:
        if feed is not None:
            feed.close()
        for token in tokens:
            token.undeclare()
        source.close()


def test_fleet_pause_freezes_every_vehicle_and_resume_shows_the_latest():
    async def go():
        async with FleetHarness(2) as (app, pilot, feed):
            await pilot.press("v", "p")
            shown = app.updates
            moved = SyntheticSystem(2, setpoint=(3, 3, -2, 0)).ground(T_END + 1)[0][1]
            feed.state.ingest(2, T_END + 1, moved)
            await frame(app, pilot, T_END + 1)
            assert app.updates == shown and app.snapshot.setpoint == pytest.approx((1.5, 0.5, -1.0, 0.3), abs=1e-6)
            await pilot.press("p")
            assert app.updates == shown + 1 and app.snapshot.setpoint == pytest.approx((3, 3, -2, 0))
            assert app.fleet_snapshot.vehicle(2).setpoint == pytest.approx((3, 3, -2, 0))
            assert app.fleet_snapshot.vehicle(1).setpoint == pytest.approx(SP, abs=1e-6)  # vehicle 1 untouched

    run(go())
