#!/usr/bin/env python3
"""Did the vehicle reach its setpoint?  A one-shot client that reads live telemetry.

    verdict.py --target 1,0.5,-2 [--tolerance 0.3] [--window 3] [--timeout 30]

Connects in client mode to ``--connect`` (default ``$WAVEHIL_ROUTER``, else
tcp/127.0.0.1:7447), subscribes to ``wavehil/<v>/telemetry`` and decodes
LOCAL_POSITION_NED.  Passes (exit 0) as soon as every position received during
the last ``--window`` seconds is within ``--tolerance`` metres of the target
(and at least ``--min-samples`` arrived in that window); fails (exit 1) when
``--timeout`` passes first, or if no telemetry arrives at all.  Without
``--target`` the setpoint reported by the ground station (WAVEHIL_GROUND_STATUS)
is used.  Prints one JSON line with the figures either way.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import time


def _target(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"target must be N,E,D in metres, got {text!r}") from None
    if len(values) not in (3, 4) or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"target must be N,E,D in metres, got {text!r}")
    return values[:3]


def last_setpoint_target(text: str) -> tuple[float, float, float] | None:
    """The N,E,D of the last ``T:N,E,D,YAW`` item of a WAVEHIL_SETPOINTS-style list."""
    items = text.replace(";", " ").split()
    if not items:
        return None
    return _target(items[-1].partition(":")[2])


def main(argv=None) -> int:
    env_target = os.environ.get("WAVEHIL_SETPOINTS", "")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", default=os.environ.get("WAVEHIL_ROUTER") or "tcp/127.0.0.1:7447", metavar="ENDPOINT")
    p.add_argument("--vehicle-id", type=int, default=int(os.environ.get("VEHICLE_ID") or 1), metavar="ID")
    p.add_argument(
        "--target",
        type=_target,
        default=None,
        metavar="N,E,D",
        help="position to reach [m, NED] (default: the last of $WAVEHIL_SETPOINTS, else the ground "
        "station's reported setpoint)",
    )
    p.add_argument("--tolerance", type=float, default=0.3, metavar="M", help="allowed distance [m] (default 0.3)")
    p.add_argument("--window", type=float, default=3.0, metavar="S", help="must hold this long [s] (default 3)")
    p.add_argument("--min-samples", type=int, default=10, metavar="N")
    p.add_argument("--timeout", type=float, default=30.0, metavar="S", help="give up after [s] (default 30)")
    from wavehil.shared.signing_setup import add_signing_flags

    add_signing_flags(p)
    args = p.parse_args(argv)
    target = args.target or (last_setpoint_target(env_target) if env_target.strip() else None)

    import zenoh

    from wavehil.shared.keys import SigningKeyError
    from wavehil.shared.signing_setup import signing_from_args
    from wavehil.shared.transport import Keys, TransportConfig

    keys = Keys(args.vehicle_id)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    try:  # the telemetry is signed: verify it with the stack's key ($WAVEHIL_SIGNING_KEY_FILE)
        signing = signing_from_args(args)
    except SigningKeyError as exc:
        print(json.dumps({"ok": False, "reason": str(exc).splitlines()[0]}))
        return 1
    ep = signing.endpoint("tools", system_id=254, component_id=192)
    config = TransportConfig(mode="client", connect=(args.connect,)).zenoh_config()
    result = {"target_ned": target, "tolerance_m": args.tolerance, "window_s": args.window, "samples": 0}
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        result.update(ok=False, reason=f"cannot reach {args.connect}: {str(exc).split(' at ')[0]}")
        print(json.dumps(result))
        return 1
    t0 = time.monotonic()
    recent: list[tuple[float, float]] = []  # (arrival time, error)
    last = None
    ok = False
    try:
        for key in (keys.telemetry, keys.ground):
            session.declare_subscriber(key, lambda s: inbox.put((time.monotonic(), s.payload.to_bytes())))
        while time.monotonic() - t0 < args.timeout:
            try:
                t, payload = inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            for msg in ep.parse(payload):
                kind = msg.get_type()
                if kind == "WAVEHIL_GROUND_STATUS" and args.target is None and not env_target.strip():
                    target = tuple(float(x) for x in msg.setpoint[:3])
                elif kind == "LOCAL_POSITION_NED" and target is not None:
                    last = (msg.x, msg.y, msg.z)
                    err = math.dist(last, target)
                    result["samples"] += 1
                    recent.append((t, err))
            while recent and recent[0][0] < time.monotonic() - args.window:
                recent.pop(0)
            if (
                len(recent) >= args.min_samples
                and time.monotonic() - t0 >= args.window
                and max(e for _, e in recent) <= args.tolerance
            ):
                ok = True
                break
    finally:
        session.close()
    result.update(
        ok=ok,
        target_ned=target,
        final_position_ned=[round(v, 4) for v in last] if last else None,
        final_error_m=round(math.dist(last, target), 4) if last and target else None,
        window_max_error_m=round(max(e for _, e in recent), 4) if recent else None,
        waited_s=round(time.monotonic() - t0, 2),
    )
    if not ok:
        result["reason"] = (
            "no telemetry received"
            if not result["samples"]
            else f"not within {args.tolerance} m for {args.window} s after {args.timeout} s"
        )
    print(json.dumps(result))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
