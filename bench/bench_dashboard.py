"""Dashboard cost and display lag, headless (``App.run_test``) with the real Zenoh feed.

Two sources:

* ``synthetic`` (default): a child process joins the local mesh as role ``vehicle`` and
  publishes what the real processes do at their default rates — HEARTBEAT 1 Hz, ATTITUDE,
  LOCAL_POSITION_NED and WAVEHIL_LOOP_STATUS at 50 Hz, WAVEHIL_GROUND_STATUS at 50 Hz,
  WAVEHIL_LINK_STATS for both directions at 10 Hz (``--rate-hz`` scales the 50 Hz streams,
  e.g. 1000 to check that a 1 kHz source does not flood the UI).
* ``--live``: a real ``wavehil up --headless`` run (vehicle, ground station, shim).

``--vehicles N`` (synthetic only): the source publishes N vehicles' traffic, each in its own key
space ``wavehil/<id>/…`` at the rates above (:class:`~wavehil.app.dashboard.synthetic.SyntheticFleet`),
and the dashboard runs its fleet feed (one subscription per vehicle and key) and opens on the fleet
page; ``--page 1`` … ``6`` presses that page's key before measuring (the selected vehicle's Flight
page, say).

Printed: the dashboard process's CPU share (all its threads: Textual, feed, Zenoh; the
source runs in other processes), snapshots shown per second, and the display lag — from a
LOCAL_POSITION_NED's publish time (epoch + time_boot_ms) to the screen refresh after the
snapshot holding it was applied (``call_after_refresh``).  The synthetic source is told
the epoch; in ``--live`` mode the epoch is read from the launcher's start message.

MAVLink signing is on, as in a deployed system: the bench makes a fresh key for the run (in a
temporary directory) and gives it to every process it starts (``--signing-key``); the synthetic
source signs what it publishes and the dashboard's feed verifies it, as ``wavehil dashboard``
does.  ``--no-signing`` runs everything unsigned.

Run: ``.venv/bin/python bench/bench_dashboard.py [--live] [--vehicles N] [--page K] [--duration 15] [--size 120x40] [--quick]``
(``--quick``: 5 s measured after a 1 s warm-up, the CI smoke;
``BENCH_PAUSED=1``: measure with the view paused, i.e. transport + feed only;
``BENCH_PROFILE=1``: cProfile of the UI thread while measuring).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support import free_base_port as _free_base_port  # noqa: E402
from wavehil.shared.keys import create_key, key_fingerprint  # noqa: E402
from wavehil.shared.signing_setup import OFF, SigningSetup, signing_from_args  # noqa: E402
from wavehil.shared.transport import Keys, Node, TransportConfig, local_mesh  # noqa: E402

FAST_RETRY = (("connect/retry", {"period_init_ms": 50, "period_max_ms": 200, "period_increase_factor": 2}),)


def free_base_port() -> int:
    return _free_base_port(31000)


def resolve_signing(signing_key: str | None, enabled: bool = True) -> SigningSetup:
    """The setup of a key file, resolved as the processes resolve ``--signing-key``."""
    if not enabled:
        return OFF
    return signing_from_args(argparse.Namespace(signing=True, signing_key=signing_key, allow_unsigned=False))


def run_signing(tmp: str, enabled: bool = True) -> tuple[SigningSetup, list[str]]:
    """This run's signing: a fresh key in ``tmp`` and the flags that give it to a process."""
    if not enabled:
        return OFF, ["--no-signing"]
    path = str(create_key(os.path.join(tmp, "signing.key")))
    return resolve_signing(path), ["--signing-key", path]


# --------------------------------------------------------------------------- synthetic source (child)
def run_source(
    base: int, epoch: float, duration: float, rate_hz: float, signing: SigningSetup = OFF, vehicles: int = 1
) -> int:
    from wavehil.app.dashboard.synthetic import SyntheticFleet
    from wavehil.app.fleet import line_fleet
    from wavehil.shared.runtime import StopFlag

    stop = StopFlag().install()
    keys = Keys(1)
    systems = list(SyntheticFleet(line_fleet(vehicles), delay_ms=150.0, loss=0.05).systems.values())
    for system in systems:  # sign as the three real processes do (one link id each, their system and component ids)
        system.veh = signing.endpoint("vehicle", system.vid, 1, verify=False)
        system.gnd = signing.endpoint("ground", 255, 190, verify=False)
        system.net = signing.endpoint("netem", system.vid, 200, verify=False)
    with Node("vehicle", keys, local_mesh("vehicle", base)) as node:
        node.announce("vehicle.running")
        liveliness = node.session.liveliness()
        tokens = [
            liveliness.declare_token(Keys(s.vid).alive(r)) for s in systems[1:] for r in ("vehicle", "vehicle.running")
        ]
        pubs = {}
        for system in systems:
            k = system.keys
            pubs.update({key: node.publisher(key, realtime=False) for key in (k.telemetry, k.ground, k.netem_stats)})
        period = 1.0 / rate_hz
        stats_every = max(1, int(round(rate_hz / 10.0)))
        k = 0
        while not stop.is_set():
            t_due = k * period
            now = time.time() - epoch
            if now < t_due:
                time.sleep(min(t_due - now, 0.05))
                continue
            if t_due > duration:
                break
            t = time.time() - epoch  # stamp with the real publish time
            hb = k % int(round(rate_hz)) == 0
            for system in systems:
                for key, payload in system.vehicle(t, heartbeat=hb) + system.ground(t):
                    pubs[key].put(payload)
                if k % stats_every == 0:
                    for key, payload in system.link(t):
                        pubs[key].put(payload)
            k += 1
        for token in tokens:
            token.undeclare()
    return 0


# --------------------------------------------------------------------------- measurement
async def measure(
    base: int,
    duration: float,
    size,
    epoch_getter,
    warmup_s: float = 2.0,
    signing: SigningSetup = OFF,
    vehicles: int = 1,
    page: str | None = None,
) -> dict:
    from wavehil.app.dashboard.app import DashboardApp
    from wavehil.app.dashboard.feed import FleetZenohFeed, ZenohFeed
    from wavehil.app.fleet import line_fleet

    transport = TransportConfig(mode="peer", connect=local_mesh("dashboard", base).connect, extra=FAST_RETRY)
    if vehicles > 1:
        feed = FleetZenohFeed(line_fleet(vehicles), transport, signing=signing)
        endpoints = [s.ep for s in feed.state.states.values()]
    else:
        endpoint = signing.endpoint("dashboard", 255, 192)  # what ZenohFeed builds; kept to read its rejects
        feed = ZenohFeed(Keys(1), transport, signing=signing, endpoint=endpoint)
        endpoints = [endpoint]

    def rejected() -> dict:
        out: dict = {}
        for ep in endpoints:
            for k, v in ep.rejects.as_dict().items():
                if v:
                    out[k] = out.get(k, 0) + v
        return out

    def everyone_heard() -> bool:
        if vehicles == 1:
            return bool(np.isfinite(app.snapshot.vehicle_t_s))
        fleet = app.fleet_snapshot
        return all(np.isfinite(fleet.vehicle(v).vehicle_t_s) for v in fleet.ids)

    app = DashboardApp(feed, record_frames=True)
    try:
        async with app.run_test(size=size) as pilot:
            t_wait = time.monotonic() + 60
            while not everyone_heard() and time.monotonic() < t_wait:
                await pilot.pause(0.05)
            if not everyone_heard():
                raise RuntimeError(
                    f"no telemetry reached the dashboard from every vehicle (frames rejected: {rejected()})"
                )
            if page:
                await pilot.press(page)
            await pilot.pause(warmup_s)
            if os.environ.get("BENCH_PAUSED"):
                await pilot.press("p")
            app.frame_log.clear()
            shown0 = app.updates
            cpu0, wall0 = time.process_time(), time.monotonic()
            if os.environ.get("BENCH_PROFILE"):
                import cProfile
                import pstats

                prof = cProfile.Profile()
                prof.enable()
                await pilot.pause(duration)
                prof.disable()
                pstats.Stats(prof).sort_stats("tottime").print_stats(30)
            else:
                await pilot.pause(duration)
            cpu = time.process_time() - cpu0
            wall = time.monotonic() - wall0
            shown = app.updates - shown0
            log = list(app.frame_log)
            ingested = feed.pump.ingested
            rejects = rejected()
            shown_page = app.page
    finally:
        feed.close()
    epoch = epoch_getter()
    mono_to_unix = time.time() - time.monotonic()
    lags = np.array([(m + mono_to_unix) - (epoch + t) for m, t in log if np.isfinite(t)]) * 1e3
    return {
        "cpu_share": cpu / wall,
        "wall_s": wall,
        "snapshots_shown_per_s": shown / wall,
        "messages_ingested": ingested,
        "frames": len(log),
        "rejected": rejects,
        "vehicles": vehicles,
        "page": shown_page,
        "lag_ms": {
            "p50": float(np.percentile(lags, 50)),
            "p90": float(np.percentile(lags, 90)),
            "p99": float(np.percentile(lags, 99)),
            "max": float(lags.max()),
        }
        if lags.size
        else None,
    }


def bench_synthetic(args, signing: SigningSetup, signing_flags: list[str]) -> dict:
    base = free_base_port()
    epoch = time.time() + 1.0
    total = args.duration + args.warmup + 10.0
    child = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--source",
            "--base-port",
            str(base),
            "--epoch",
            repr(epoch),
            "--duration",
            str(total),
            "--rate-hz",
            str(args.rate_hz),
            "--vehicles",
            str(args.vehicles),
            *signing_flags,
        ],
        cwd=ROOT,
        start_new_session=True,
    )
    try:
        return asyncio.run(
            measure(base, args.duration, args.size, lambda: epoch, args.warmup, signing, args.vehicles, args.page)
        )
    finally:
        _stop(child)


def bench_live(args, signing: SigningSetup, signing_flags: list[str]) -> dict:
    """Against ``wavehil up``.  The processes share the launcher's epoch but the dashboard is not
    told it, so a probe estimates it from the shim's WAVEHIL_LINK_STATS (shim clock = time since
    the epoch): epoch ≈ min(arrival − time_usec), which is early by the shim→probe latency only
    (~0.2 ms on loopback), so the vehicle→dashboard path stays fully inside the measured lag."""
    base = free_base_port()
    keys = Keys(1)
    probe = Node(
        "bench",
        keys,
        TransportConfig(mode="peer", connect=local_mesh("dashboard", base).connect, extra=FAST_RETRY),
        announce=False,
    )
    probe.subscribe(keys.netem_stats, "stats")
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wavehil",
            "up",
            "--headless",
            "--quiet",
            "--base-port",
            str(base),
            "--duration",
            str(args.duration + args.warmup + 20),
            "--setpoint",
            "1:1,0.5,-1,0.3",
            "--delay-ms",
            "100",
            "--loss",
            "0.05",
            *signing_flags,
        ],
        cwd=ROOT,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
    )

    def epoch() -> float:
        ep = signing.endpoint("tools", 254, 1)  # verifies the shim's signed stats
        mono_to_unix = time.time() - time.monotonic()
        offsets = [
            item.t_mono + mono_to_unix - msg.time_usec / 1e6
            for item in probe.drain()
            for msg in ep.parse(item.payload)
            if msg.get_type() == "WAVEHIL_LINK_STATS"
        ]
        if not offsets:
            raise RuntimeError(f"no WAVEHIL_LINK_STATS reached the probe (rejected: {ep.rejects.as_dict()})")
        return min(offsets)

    try:
        return asyncio.run(measure(base, args.duration, args.size, epoch, args.warmup, signing, page=args.page))
    finally:
        probe.close()
        _stop(child)


def _stop(child: subprocess.Popen) -> None:
    if child.poll() is None:
        os.killpg(child.pid, signal.SIGINT)
    try:
        child.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--live", action="store_true", help="measure against a real `wavehil up --headless` run")
    p.add_argument("--quick", action="store_true", help="5 s measured after a 1 s warm-up (CI smoke)")
    p.add_argument("--duration", type=float, default=None, help="measured seconds (default 15; 5 with --quick)")
    p.add_argument("--warmup", type=float, default=None, help="seconds before measuring (default 2; 1 with --quick)")
    p.add_argument("--size", default="120x40", help="terminal size WxH (default 120x40; 160x48 = full layout)")
    p.add_argument("--rate-hz", type=float, default=50.0, help="synthetic telemetry rate (default 50)")
    p.add_argument(
        "--vehicles", type=int, default=1, metavar="N", help="synthetic fleet of N vehicles (default 1: one vehicle)"
    )
    p.add_argument("--page", default=None, metavar="K", help="press page key K (1-6) before measuring")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument(
        "--no-signing",
        dest="signing",
        action="store_false",
        help="run everything unsigned (default: sign with a fresh per-run key)",
    )
    p.add_argument("--signing-key", help=argparse.SUPPRESS)  # the source child's key
    p.add_argument("--source", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--base-port", type=int, help=argparse.SUPPRESS)
    p.add_argument("--epoch", type=float, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.duration is None:
        args.duration = 5.0 if args.quick else 15.0
    if args.warmup is None:
        args.warmup = 1.0 if args.quick else 2.0
    if args.source:
        return run_source(
            args.base_port,
            args.epoch,
            args.duration,
            args.rate_hz,
            resolve_signing(args.signing_key, args.signing),
            args.vehicles,
        )
    if not 1 <= args.vehicles <= 32:
        p.error(f"--vehicles must be in 1..32, got {args.vehicles}")
    if args.live and args.vehicles > 1:
        p.error("--vehicles is for the synthetic source (wavehil up --vehicles is the launcher's part)")
    w, h = (int(x) for x in args.size.lower().split("x"))
    args.size = (w, h)
    with tempfile.TemporaryDirectory(prefix="wavehil-bench-dashboard-") as tmp:
        signing, signing_flags = run_signing(tmp, args.signing)
        res = (bench_live if args.live else bench_synthetic)(args, signing, signing_flags)
    res["signing"] = key_fingerprint(signing.key) if signing.enabled else None
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    src = "live wavehil up" if args.live else f"synthetic {args.rate_hz:g} Hz telemetry + 10 Hz stats"
    if args.vehicles > 1:
        src += f" × {args.vehicles} vehicles, page {res['page']}"
    lag = res["lag_ms"]
    print(f"source          {src}, terminal {w}x{h}, {res['wall_s']:.1f} s measured")
    print(
        "signing         "
        + (f"on (fresh run key {res['signing']}); the feed verifies every frame" if res["signing"] else "off")
    )
    print(f"dashboard CPU   {100 * res['cpu_share']:.1f} % of one core (target < 20 %)")
    print(
        f"redraws         {res['snapshots_shown_per_s']:.1f} snapshots/s shown; {res['messages_ingested']} messages in"
    )
    if lag:
        print(
            f"display lag     p50 {lag['p50']:.0f} ms  p90 {lag['p90']:.0f} ms  p99 {lag['p99']:.0f} ms  "
            f"max {lag['max']:.0f} ms  (publish → rendered)"
        )
    if res["rejected"]:
        print(f"rejected        {res['rejected']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
