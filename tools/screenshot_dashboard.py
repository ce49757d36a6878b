#!/usr/bin/env python3
"""Write ``docs/dashboard.svg``: the dashboard on deterministic synthetic data.

Usage::

    python tools/screenshot_dashboard.py                     # docs/dashboard.svg, 160×48 (all panels)
    python tools/screenshot_dashboard.py --size 80x24 --page 1 --out /tmp/compact.svg
    python tools/screenshot_dashboard.py --vehicles 4 --out docs/dashboard-fleet.svg   # the fleet page

The vehicle flies the circle preset (a first-order lag behind each waypoint) with
150 ms delay and 5 % loss on the link; no Zenoh, no clocks: the same bytes every run.
With ``--vehicles N`` a fleet of N (homes 2 m apart east) flies a formation, vehicle k to
(1 + 0.5 k, 0.5, −1) in its own frame, and vehicle 3's failsafe holds (the fleet alarm).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wavehil.app.dashboard.app import DashboardApp  # noqa: E402
from wavehil.app.dashboard.feed import QueueFeed  # noqa: E402
from wavehil.app.dashboard.synthetic import SyntheticSystem  # noqa: E402
from wavehil.app.dashboard.waypoints import PRESET_DWELL_S, preset_waypoints  # noqa: E402

ROLES = {"vehicle", "vehicle.running", "ground", "ground.running", "netem", "netem.running"}
HOVER = (0.0, 0.0, -1.5, 0.0)
T_START = 6.0  # the circle starts here
T_SHOT = 19.5  # screenshot time (mid-circle)


class FollowingVehicle(SyntheticSystem):
    """A vehicle lagging its setpoint by a first-order filter (τ = 0.7 s)."""

    def __init__(self, waypoints, dwell_s: float, **kw):
        super().__init__(setpoint=HOVER, delay_ms=150.0, loss=0.05, **kw)
        self.waypoints = waypoints
        self.dwell_s = dwell_s
        self.x = [0.0, 0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.t = 0.0

    def setpoint_at(self, t: float):
        if t < T_START:
            return HOVER
        k = int((t - T_START) / self.dwell_s)
        return self.waypoints[min(k, len(self.waypoints) - 1)]

    def advance(self, t: float) -> None:
        dt = t - self.t
        self.t = t
        self.setpoint = self.setpoint_at(t)
        a = 1.0 - math.exp(-dt / 0.7)
        old = list(self.x)
        self.x = [x + a * (s - x) for x, s in zip(self.x, self.setpoint)]
        self.v = [(x - o) / dt if dt > 0 else 0.0 for x, o in zip(self.x[:3], old[:3])]

    def _state(self, t: float):
        n, e, d, yaw = self.x
        return n, e, d, yaw, *self.v


def build_feed() -> tuple[QueueFeed, list, float]:
    waypoints = preset_waypoints("circle", HOVER)
    dwell = PRESET_DWELL_S["circle"]
    feed = QueueFeed(presence=ROLES, threaded=False)
    system = FollowingVehicle(waypoints, dwell)
    k = 0
    while k / 50.0 <= T_SHOT + 1e-9:
        t = k / 50.0
        system.advance(t)
        for _, payload in system.vehicle(t) + system.ground(t):
            feed.state.ingest(t, payload)
        if k % 5 == 0:
            for _, payload in system.link(t, blackout_up=False):
                feed.state.ingest(t, payload)
        k += 1
    for text in (
        "ground: setpoint 0.00,0.00,-1.50,0.00",
        "netem: up+down {'delay_ms': 150.0, 'loss': 0.05}",
        "ground: setpoint 1.50,0.00,-1.50,0.00",
        "ground: setpoint 1.39,0.57,-1.50,0.00",
    ):
        feed.state.ingest(T_SHOT, system.event(text)[1])
    active = min(int((T_SHOT - T_START) / dwell), len(waypoints) - 1)
    return feed, waypoints, active


async def shoot(out: Path, size, page: str) -> None:
    feed, waypoints, active = build_feed()
    app = DashboardApp(feed)
    async with app.run_test(size=size) as pilot:
        app.runner.load(waypoints, "circle", PRESET_DWELL_S["circle"])
        app.runner.index = active
        app.last_link_cmd = {"up": "delay 150ms loss 5%", "down": "delay 150ms loss 5%"}
        await pilot.press(page)
        feed.pump.frame(T_SHOT, force=True)
        await pilot.pause()
        app._set_msg("#sp-msg", f"circle {active + 1}: N +1.39 E +0.57 D -1.50 ψ +0.0°")
        await pilot.pause()
        out.parent.mkdir(parents=True, exist_ok=True)
        app.save_screenshot(out.name, str(out.parent))
        app.runner.stop()  # no timer is running: the runner was loaded by hand


def build_fleet_feed(count: int):
    from wavehil.app.dashboard.feed import FleetQueueFeed
    from wavehil.app.dashboard.synthetic import SyntheticFleet, fill_fleet_state
    from wavehil.app.fleet import line_fleet
    from wavehil.shared.mavcodec import mav

    fleet = line_fleet(count, 2.0)
    feed = FleetQueueFeed(fleet, presence={v: ROLES for v in fleet.ids}, threaded=False)
    traffic = SyntheticFleet(fleet, delay_ms=150.0, delay_step_ms=25.0, loss=0.05)
    if 3 in traffic.systems:
        traffic.systems[3].failsafe, traffic.systems[3].link_silence_s = mav.WAVEHIL_FAILSAFE_HOLD, 1.6
    fill_fleet_state(feed.state, traffic, T_SHOT)
    return feed


async def shoot_fleet(out: Path, size, count: int) -> None:
    feed = build_fleet_feed(count)
    app = DashboardApp(feed)
    async with app.run_test(size=size) as pilot:
        feed.pump.frame(T_SHOT, force=True)
        await pilot.pause()
        out.parent.mkdir(parents=True, exist_ok=True)
        app.save_screenshot(out.name, str(out.parent))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "docs" / "dashboard.svg"))
    p.add_argument("--size", default="160x48", help="terminal WxH (default 160x48: every panel at once)")
    p.add_argument("--page", default="1", choices="1234", help="page shown in the compact layout")
    p.add_argument("--vehicles", type=int, default=1, metavar="N", help="a fleet of N (2..9): its fleet page")
    args = p.parse_args()
    w, h = (int(x) for x in args.size.lower().split("x"))
    if args.vehicles > 1:
        if args.vehicles > 9:
            p.error("--vehicles: 2..9 (one digit each on the map)")
        asyncio.run(shoot_fleet(Path(args.out), (w, h), args.vehicles))
    else:
        asyncio.run(shoot(Path(args.out), (w, h), args.page))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
