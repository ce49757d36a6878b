"""``wavehil netem``: the application-level impairment shim between raw and delivered keys.

Relays ``wave/<dir>/raw`` → ``wave/<dir>/delivered`` through an
:class:`~wavehil.netem.model.ImpairedLink` per direction, on the wall clock (the kernel
here has no netem qdisc, and this keeps the model identical to the virtual-time
simulator's).  Reconfigurable live by WAVEHIL_LINK_CONFIG on ``netem/control``;
publishes WAVEHIL_LINK_STATS per direction on ``netem/stats``.

Arrival times are stamped in the Zenoh callback (which only enqueues); the main
loop sleeps until the next arrival or the next due delivery, whichever is first.
"""

from __future__ import annotations

import json
import math
import queue

import numpy as np

from wavehil.shared.mavendpoint import link_config_changes
from wavehil.shared.runtime import Clock, StopFlag, log, serve
from wavehil.shared.signing_setup import OFF, process_signing
from wavehil.shared.transport import Node

from .model import DelayLossTrace, ImpairedLink, LinkProfile, link_seeds

DIRECTIONS = ("up", "down")


def write_links_file(path: str, config) -> None:
    """Everything the shim needs from a SimConfig-like ``config`` as JSON: both profiles, the
    timed changes and the replay traces.  Lets ``wavehil up`` run any scenario's network."""

    def sched(entries):
        return [[t, p.as_dict() if isinstance(p, LinkProfile) else dict(p)] for t, p in entries]

    def trace(tr):
        return None if tr is None else {"t_s": list(map(float, tr.t_s)), "delay_ms": list(map(float, tr.delay_ms))}

    data = {"seed": int(config.seed)}
    for d in DIRECTIONS:
        data[d] = {
            "profile": getattr(config, d).as_dict(),
            "schedule": sched(getattr(config, f"{d}_schedule")),
            "trace": trace(getattr(config, f"{d}_trace")),
        }
    with open(path, "w") as fh:
        json.dump(data, fh)


def read_links_file(path: str) -> tuple[dict, int]:
    """``({direction: (profile, schedule, trace)}, seed)`` from :func:`write_links_file`'s JSON."""
    try:
        with open(path) as fh:
            data = json.load(fh)
        out = {}
        for d in DIRECTIONS:
            part = data[d]
            tr = part.get("trace")
            out[d] = (
                LinkProfile(**part["profile"]),
                # a full profile written as a dict of every field changes the link to exactly it
                [(float(t), dict(p)) for t, p in part["schedule"]],
                DelayLossTrace(tr["t_s"], tr["delay_ms"]) if tr else None,
            )
        return out, int(data.get("seed", 0))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"links file {path!r}: {exc}") from None


class Shim:
    """The relay loop.  Pure bookkeeping here; ``run`` does the I/O."""

    STALL_S = 1.0  # a loop pass longer than this is reported as a stall

    def __init__(
        self,
        node: Node,
        profiles: dict,
        seed: int,
        clock: Clock,
        stats_period_s: float = 0.1,
        schedules: dict | None = None,
        traces: dict | None = None,
        signing=None,
    ):
        self.node = node
        self.keys = node.keys
        self.clock = clock
        seeds = link_seeds(seed)
        schedules = schedules or {}
        traces = traces or {}
        self.links = {
            d: ImpairedLink(profiles[d], seed=seeds[i], schedule=schedules.get(d, ()), trace=traces.get(d))
            for i, d in enumerate(DIRECTIONS)
        }
        self.base_profiles = dict(profiles)
        # signs the shim's own stats and events, verifies link configs; wave frames pass unchanged
        self.endpoint = (signing or OFF).endpoint("netem", system_id=node.keys.vehicle_id, component_id=200)
        self.pubs = {d: node.publisher(self.keys.wave(d, "delivered")) for d in DIRECTIONS}
        self.stats_pub = node.publisher(self.keys.netem_stats, realtime=False)
        self.events_pub = node.publisher(self.keys.events, realtime=False)
        for d in DIRECTIONS:
            node.subscribe(self.keys.wave(d, "raw"), d)
        node.subscribe(self.keys.netem_control, "control")
        self.stats_period_s = stats_period_s
        self.next_stats = 0.0
        self.control_applied = 0
        self.control_rejected = 0
        self.forwarded = {d: 0 for d in DIRECTIONS}
        self.lateness_ms = {d: [] for d in DIRECTIONS}  # publish time − due time, for the delay-error benchmark

    # ------------------------------------------------------------------ control
    def apply_control(self, payload: bytes) -> None:
        for msg in self.endpoint.parse(payload):
            if msg.get_type() != "WAVEHIL_LINK_CONFIG":
                self.control_rejected += 1
                continue
            if msg.vehicle_id != self.keys.vehicle_id:
                self.control_rejected += 1
                continue
            try:
                changes = link_config_changes(msg)
                reset = changes.pop("reset")
                blackout = changes.pop("blackout_s", 0.0)
                targets = tuple(DIRECTIONS[int(d)] for d in changes.pop("directions"))
                changes.pop("vehicle_id", None)
                if not (math.isfinite(blackout) and blackout >= 0):
                    raise ValueError(f"blackout_s must be finite and >= 0, got {blackout}")
                now = self.clock.now()
                for d in targets:
                    link = self.links[d]
                    base = LinkProfile() if reset else link.profile
                    new = base.replace(**changes) if changes else base
                    if blackout > 0:
                        new = new.replace(blackouts=tuple(new.blackouts) + ((now, now + blackout),))
                    link.set_profile(new, t_s=now)
                self.control_applied += 1
                self.event(
                    f"netem: {'+'.join(targets)} {changes or ''}{f' blackout {blackout:.1f}s' if blackout else ''}"
                    f"{' reset' if reset else ''}"
                )
            except (ValueError, IndexError, TypeError) as exc:
                self.control_rejected += 1
                self.event(f"netem: rejected link config: {exc}")

    def started(self, priority: str) -> None:
        log(
            "netem",
            f"relaying {self.keys.base}/wave/*/raw -> delivered ({priority}) "
            f"up={self.links['up'].profile} down={self.links['down'].profile}",
        )

    def event(self, text: str) -> None:
        log("netem", text)
        self.events_pub.put(self.endpoint.statustext(6, text[:50]))

    # ------------------------------------------------------------------ stats
    def publish_stats(self, now: float) -> None:
        for i, d in enumerate(DIRECTIONS):
            link = self.links[d]
            st = link.stats.as_dict()
            prof = link.profile
            active = any(a <= now < b for a, b in prof.blackouts)

            def f(x):
                return float("nan") if x is None else float(x)

            frame = self.endpoint.link_stats(
                time_usec=int(now * 1e6),
                vehicle_id=self.keys.vehicle_id,
                direction=i,
                sent=st["sent"],
                delivered=st["delivered"],
                dropped=st["dropped"],
                duplicated=st["duplicated"],
                reordered=st["reordered"],
                corrupted=st["corrupted"],
                in_flight=link.in_flight,
                delay_p50_ms=f(st["delay_p50_ms"]),
                delay_p99_ms=f(st["delay_p99_ms"]),
                delay_mean_ms=f(st["delay_mean_ms"]),
                delay_ms=prof.delay_ms,
                jitter_ms=prof.jitter_ms,
                loss=prof.loss if prof.gilbert_elliott is None else prof.mean_loss,
                blackout_active=int(active),
                loss_dropped=st["loss_dropped"],
                blackout_dropped=st["blackout_dropped"],
                queue_dropped=st["queue_dropped"],
            )
            self.stats_pub.put(frame)

    # ------------------------------------------------------------------ loop
    def run(self, stop: StopFlag, duration_s: float | None = None) -> None:
        clock = self.clock
        inbox = self.node.inbox
        links = self.links
        last_send = {d: -math.inf for d in DIRECTIONS}
        last_pass = clock.now()
        while not stop.is_set():
            now = clock.now()
            if duration_s is not None and now >= duration_s:
                break
            if now - last_pass > self.STALL_S:  # a pass waits 50 ms at most: this was a stall
                self.event(f"netem: stalled {(now - last_pass) * 1e3:.0f} ms")
                self.node.reannounce()  # in case a peer dropped the session meanwhile
            last_pass = now
            due = [t for t in (links[d].next_due() for d in DIRECTIONS) if t is not None]
            wait = min(min(due) - now if due else 0.05, self.next_stats - now, 0.05)
            items = []
            try:
                items.append(inbox.get(timeout=max(wait, 0.0)) if wait > 0 else inbox.get_nowait())
            except queue.Empty:
                pass
            items.extend(self.node.drain())
            for item in items:
                if item.tag in links:
                    # callbacks stamp arrivals; clamp so each link sees non-decreasing send times
                    t_arr = max(item.t_mono - clock.mono0, last_send[item.tag])
                    last_send[item.tag] = t_arr
                    links[item.tag].send(t_arr, item.payload)
                elif item.tag == "control":
                    self.apply_control(item.payload)
            now = clock.now()
            for d in DIRECTIONS:
                for delivery in links[d].deliver(now):
                    self.pubs[d].put(delivery.payload)
                    self.forwarded[d] += 1
                    late = (clock.now() - delivery.due_s) * 1e3
                    if len(self.lateness_ms[d]) < 200000:
                        self.lateness_ms[d].append(late)
            if now >= self.next_stats:
                self.publish_stats(now)
                self.next_stats = now + self.stats_period_s

    def summary(self) -> dict:
        return {
            "role": "netem",
            "links": {d: self.links[d].stats.as_dict() for d in DIRECTIONS},
            "forwarded": dict(self.forwarded),
            "control_applied": self.control_applied,
            "control_rejected": self.control_rejected,
            "message_rejected": self.endpoint.rejects.as_dict(),
            "publish_lateness_ms": {d: _quantiles(v) for d, v in self.lateness_ms.items()},
        }


def _quantiles(values) -> dict:
    if not values:
        return {"count": 0}
    arr = np.asarray(values)
    return {
        "count": int(arr.size),
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
    }


def main(args, profiles: dict, seed: int, schedules: dict | None = None, traces: dict | None = None) -> int:
    """Run the shim process with the built links: ``profiles`` (and optional timed ``schedules`` and
    replay ``traces``) per direction, from the flags or a links file (the CLI is in
    :mod:`wavehil.app.sides`); ``args`` carries the process, transport and signing flags."""
    # SCHED_RR (else nice -5) for the relay and its Zenoh threads: every wave frame passes through
    # them, and at normal priority a CPU hog held the transmit threads past Zenoh's 1 ms
    # wait-before-drop (frames lost under congestion) and past the receivers' tick. No SCHED_FIFO
    # loop thread and the default GIL interval.
    return serve(
        "netem",
        args,
        lambda node, clock: Shim(
            node, profiles, seed, clock, schedules=schedules, traces=traces, signing=process_signing(args)
        ),
        nice=True,
    )
