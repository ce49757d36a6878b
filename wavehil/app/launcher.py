"""``wavehil up``: start vehicle, ground station and netem shim locally, fly, report.

Takes the same loop / impairment / setpoint flags and gives the same ``--json``
summary as ``wavehil sim``.  Each child runs in its own process group; readiness
is observed through Zenoh liveliness tokens (``alive/<role>`` when the session is
up, ``alive/<role>.running`` once its loop runs), and the shared epoch is handed
out as a SYSTEM_TIME message on ``<base>/start``.  Every child is stopped
cleanly (SIGINT, then SIGKILL after a grace period) on Ctrl-C, at the end of
``--duration``, or as soon as one child dies — and which one and why is reported.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from wavehil.shared.config import write_loop_config
from wavehil.shared.keys import MissingKeyError, SigningKeyError, create_key, key_fingerprint
from wavehil.shared.options import Verdict
from wavehil.shared.runtime import StopFlag, log, write_json
from wavehil.shared.signing_setup import add_signing_flags, signing_from_args
from wavehil.shared.transport import (
    LOCAL_CONNECT_RETRY_MS,
    LOCAL_HANDSHAKE_TIMEOUT_MS,
    LOCAL_WAIT_FOR_PEERS_AT_OPEN,
    PEER_ROLES,
    Keys,
    Node,
    TransportConfig,
    add_transport_flags,
    fleet_base_port,
    fleet_endpoints,
    held_endpoint,
    local_mesh,
)

from .dashboard import dashboard_command
from .flags import DEFAULT_DURATION_S, CliError, add_link_flags, add_loop_flags, link_profiles, sim_config
from .fleet import Fleet, Member, add_fleet_flags, fleet_from_args, fleet_of_flags, vehicle_loop, vehicle_seed
from .fleetsim import merge_fleet_summaries
from .gcs.arguments import add_gcs_flags, bridge_from_args
from .health import StallWatch
from .recorder import Recorder
from .summary import format_summary

ROLES = ("netem", "vehicle", "ground")
#: the roles whose loops end by themselves at t = --duration (the shim relays until they have)
SELF_ENDING = ("vehicle", "ground")
#: how much earlier than the launcher's clock a loop may end at --duration and still have finished
END_EARLY_S = 0.5


def _flag(name: str, value) -> list[str]:
    return [] if value is None else [f"--{name}", str(value)]


@dataclass(frozen=True)
class Child:
    """One child process of ``up``: a ``role`` (netem, vehicle, ground) of vehicle ``vehicle_id``.

    ``label``: how it is named in logs, errors and the health summary (``vehicle`` when one vehicle
    flies, as before; ``vehicle 2`` in a fleet); ``stem``: its files in the run directory
    (``vehicle.json`` / ``vehicle-2.json``, ``.log``).
    """

    role: str
    vehicle_id: int
    index: int
    single: bool

    @property
    def label(self) -> str:
        return self.role if self.single else f"{self.role} {self.vehicle_id}"

    @property
    def stem(self) -> str:
        return self.role if self.single else f"{self.role}-{self.vehicle_id}"


def fleet_of(args) -> Fleet:
    """The fleet ``up`` flies: ``args.fleet`` when set (a :class:`~wavehil.app.fleet.Fleet`), else the
    one of ``--vehicles`` / ``--spacing`` / ``--vehicle-id``."""
    fleet = getattr(args, "fleet", None)
    if fleet is not None:
        return fleet
    try:
        return fleet_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def fleet_children(fleet: Fleet) -> list[Child]:
    """Every child of the run, vehicle by vehicle (each vehicle has its own shim, vehicle and ground station)."""
    single = fleet.size == 1
    return [Child(role, m.vehicle_id, k, single) for k, m in enumerate(fleet.members) for role in ROLES]


def _has_own_links(member: Member) -> bool:
    return bool(member.up or member.down or member.up_schedule or member.down_schedule)


def _member_links_file(args, member: Member, seed_of, path: str) -> str:
    """The shim's links file for ``member``: the run's links (``--links-file`` or the impairment flags)
    with the member's own profiles and timed changes put in, and its own seed ``seed_of(run seed)``
    (:func:`~wavehil.app.fleet.vehicle_seed`, as ``wavehil sim`` seeds it: two vehicles with the same
    profile do not lose the same packets)."""
    from wavehil.netem.shim import DIRECTIONS, read_links_file

    if getattr(args, "links_file", None):
        links, seed = read_links_file(args.links_file)
    else:
        up, down = link_profiles(args)
        links, seed = {"up": (up, [], None), "down": (down, [], None)}, int(args.seed or 0)
    data: dict = {"seed": seed_of(seed)}
    for d in DIRECTIONS:
        profile, schedule, trace = links[d]
        own = getattr(member, d)
        own_schedule = getattr(member, f"{d}_schedule")
        data[d] = {
            "profile": (own if own is not None else profile).as_dict(),
            "schedule": [
                [float(t), p.as_dict() if hasattr(p, "as_dict") else dict(p)]
                for t, p in (own_schedule if own_schedule else schedule)
            ],
            "trace": None
            if trace is None
            else {"t_s": list(map(float, trace.t_s)), "delay_ms": list(map(float, trace.delay_ms))},
        }
    with open(path, "w") as fh:
        json.dump(data, fh)
    return path


def child_commands(
    args,
    run_dir: str,
    signing_flags: list[str] = (),
    member: Member | None = None,
    index: int = 0,
    single: bool = True,
    fleet: Fleet | None = None,
) -> dict[str, list[str]]:
    """Command lines of the three children of one vehicle, forwarding the relevant flags
    (``signing_flags`` from :func:`run_signing`).

    ``member`` (default: the one vehicle of ``--vehicle-id``) is vehicle ``index`` of the fleet: its
    own setpoints and links replace the command line's, and on the local mesh its children listen on
    the ports of ``fleet_base_port(--base-port, index)``.  ``single``: the only vehicle of the run
    (files ``vehicle.json`` …; in a fleet ``vehicle-<id>.json`` …).  ``fleet``: the run's (default:
    ``member`` alone); every vehicle but its first flies its own seeds (links, turbulence, sensor
    noise: :func:`~wavehil.app.fleet.vehicle_seed`, :func:`~wavehil.app.fleet.vehicle_loop`), as in
    ``wavehil sim``.
    """
    member = member if member is not None else Member(args.vehicle_id)
    fleet = fleet if fleet is not None else Fleet((member,))
    py = [sys.executable, "-m", "wavehil"]
    common = [
        "--vehicle-id",
        str(member.vehicle_id),
        "--base-port",
        str(fleet_base_port(args.base_port, index)),
        "--wait-start",
        "--parent-pid",
        str(os.getpid()),
        *signing_flags,
    ]
    for ep in args.connect:
        common += ["--connect", ep]
    if args.zenoh_mode != "peer":
        common += ["--zenoh-mode", args.zenoh_mode]
    # the loop configuration, resolved once by this launcher, reaches both sides as one file
    loop_file = os.path.join(run_dir, "loop.json" if index == 0 else f"loop-{member.vehicle_id}.json")
    write_loop_config(vehicle_loop(args.loop, fleet, member.vehicle_id), loop_file)
    vehicle = py + ["vehicle", "--loop-config", loop_file]
    ground = py + ["ground", "--loop-config", loop_file]
    # a member's own setpoints replace the command line's; both are relative to the vehicle's home
    setpoints = member.setpoints if member.setpoints is not None else args.setpoint
    for t, (n, e, d, yaw) in setpoints:
        ground += ["--setpoint", f"{t!r}:{n!r},{e!r},{d!r},{yaw!r}"]
    stem = {r: Child(r, member.vehicle_id, index, single).stem for r in ROLES}
    own_links = index > 0 or _has_own_links(member)
    netem = py + ["netem", "--seed", str(args.seed or 0), "--jitter-dist", args.jitter_dist or "uniform"]
    if own_links:
        path = os.path.join(run_dir, f"links-{member.vehicle_id}.json")
        netem += [
            "--links-file",
            _member_links_file(args, member, lambda seed: vehicle_seed(seed, fleet, member.vehicle_id), path),
        ]
    elif getattr(args, "links_file", None):
        netem += ["--links-file", args.links_file]
    if args.reorder:
        netem.append("--reorder")
    for name in ("delay_ms", "jitter_ms", "loss", "loss_corr", "duplicate", "corrupt"):
        flag = name.replace("_", "-")
        for prefix in ("", "up_", "down_"):
            value = getattr(args, prefix + name)
            if value is not None:
                netem += [f"--{prefix.replace('_', '-')}{flag}", repr(value)]
    for b in args.blackout:
        netem += ["--blackout", b]
    out = {"netem": netem, "vehicle": vehicle, "ground": ground}
    for role, cmd in out.items():
        cmd += common + ["--summary-file", os.path.join(run_dir, f"{stem[role]}.json")]
    if args.duration is not None:
        # the loops end on their own at t = --duration of the shared epoch, every vehicle after the same
        # number of ticks (the final position is the one at t = duration, not wherever each vehicle got
        # to while the launcher's stop signals reached the processes one by one on a loaded machine)
        for role in ("vehicle", "ground"):
            out[role] += ["--duration", repr(float(args.duration))]
    if getattr(args, "out", None):  # a kept run dir: the deliveries, for `wavehil sim --deliveries-from`
        for role in ("vehicle", "ground"):
            out[role] += ["--deliveries-file", os.path.join(run_dir, f"{stem[role]}-deliveries.csv")]
    return out


def run_signing(args, run_dir: str):
    """This run's MAVLink signing: ``(SigningSetup, flags for every child)``.

    ``--no-signing`` is passed on; an explicit ``--signing-key`` too; a key found in
    the environment or the default path is found the same way by the children.
    With no key anywhere the run signs with a fresh key written to
    ``RUN_DIR/signing.key`` (mode 0600), and says so: the demo works on a fresh
    machine, and a process started by hand later needs ``--signing-key`` or a
    ``wavehil keygen`` key. A key that exists but is unreadable is an error.
    """
    if not args.signing:
        return signing_from_args(args), ["--no-signing"]
    extra = ["--allow-unsigned"] if args.allow_unsigned else []
    try:
        setup = signing_from_args(args)
        return setup, (["--signing-key", args.signing_key] if args.signing_key else []) + extra
    except MissingKeyError:
        if args.signing_key:  # named explicitly but absent: the operator meant that file
            raise CliError(
                f"--signing-key {args.signing_key}: no such file; create it with "
                f"`wavehil keygen --out {args.signing_key}`"
            ) from None
    except SigningKeyError as exc:
        raise CliError(str(exc)) from None
    path = str(create_key(os.path.join(run_dir, "signing.key")))
    args.signing_key = path
    setup = signing_from_args(args)
    log(
        "up",
        f"no MAVLink signing key found: this run signs with a fresh key {path} "
        f"(key id {key_fingerprint(setup.key)}). Create a lasting one with `wavehil keygen`; "
        "a dashboard or tool started by hand for this run needs --signing-key " + path,
    )
    return setup, ["--signing-key", path] + extra


def _stop_dashboard(dash) -> None:
    """SIGTERM ends the dashboard cleanly (terminal restored, Zenoh closed); kill if it hangs."""
    if dash is None or dash.poll() is not None:
        return
    dash.terminate()
    try:
        dash.wait(5)
    except subprocess.TimeoutExpired:
        dash.kill()
        dash.wait()


def _tail(path: str, lines: int = 8) -> str:
    try:
        with open(path, errors="replace") as fh:
            return "".join(fh.readlines()[-lines:]).strip()
    except OSError:
        return ""


def startup_error(role: str, log_path: str) -> str | None:
    """The one-line reason a child gave for not starting (its last ``[role] error: …`` line)."""
    try:
        with open(log_path, errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    prefix = f"[{role}] error: "
    for line in reversed(lines):
        if line.startswith(prefix):
            return f"{role}: {line[len(prefix) :].strip()}"
    return None


def held_ports(args, fleet: Fleet | None = None) -> str | None:
    """``role: endpoint is in use by another program`` for the first child listen port another
    program holds now (default local mesh only, every vehicle of ``fleet``), so ``up`` refuses at
    once, before starting anything."""
    if args.connect:
        return None
    fleet = fleet if fleet is not None else fleet_of(args)
    for child in fleet_children(fleet):
        if child.role not in PEER_ROLES:
            continue
        held = held_endpoint(local_mesh(child.role, fleet_base_port(args.base_port, child.index)).listen)
        if held:
            return f"{child.label}: {held} is in use by another program"
    return None


class StartupError(RuntimeError):
    """A child could not start: reported as one line, exit status 2."""


def _read_json(path: str) -> dict | None:
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


class Launcher:
    """The children of one run (three per vehicle), by label (``vehicle``, or ``vehicle 2`` in a fleet)."""

    def __init__(self, args, run_dir: str, signing_flags: list[str] = (), fleet: Fleet | None = None):
        self.args = args
        self.run_dir = run_dir
        self.signing_flags = list(signing_flags)
        self.fleet = fleet if fleet is not None else fleet_of(args)
        self.children = {c.label: c for c in fleet_children(self.fleet)}
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, str] = {}
        self.died: tuple[str, int] | None = None
        self.epoch = math.nan  # Unix time of t = 0, once handed out

    def commands(self) -> dict[str, list[str]]:
        single = self.fleet.size == 1
        out = {}
        for k, member in enumerate(self.fleet.members):
            for role, cmd in child_commands(
                self.args, self.run_dir, self.signing_flags, member, k, single, self.fleet
            ).items():
                out[Child(role, member.vehicle_id, k, single).label] = cmd
        return out

    def start_children(self) -> None:
        for label, cmd in self.commands().items():
            path = os.path.join(self.run_dir, f"{self.children[label].stem}.log")
            self.logs[label] = path
            fh = open(path, "w")
            self.procs[label] = subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
            )
            fh.close()

    def check_children(self, at_end: bool = False) -> tuple[str, int] | None:
        """The first child that has exited, as ``(label, code)`` (kept in :attr:`died`), or None.

        ``at_end`` (from :data:`END_EARLY_S` before the run's end): a vehicle's or ground station's
        loop that stopped with code 0 has reached --duration and is not counted."""
        for label, proc in self.procs.items():
            code = proc.poll()
            if code is not None and not (at_end and code == 0 and self.children[label].role in SELF_ENDING):
                self.died = (label, code)
                return self.died
        return None

    def await_loops(self, end_unix: float, grace_s: float = 5.0) -> None:
        """After the run's end, give the vehicles' and ground stations' loops ``grace_s`` to end on their
        own (they have --duration); whatever still runs then is stopped by :meth:`stop_children`."""
        deadline = max(end_unix, time.time()) + grace_s
        for label, proc in self.procs.items():
            if self.children[label].role in SELF_ENDING:
                try:
                    proc.wait(timeout=max(deadline - time.time(), 0.01))
                except subprocess.TimeoutExpired:
                    pass

    def stop_children(self, grace_s: float = 8.0) -> dict[str, int]:
        for proc in self.procs.values():
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        codes = {}
        for label, proc in self.procs.items():
            try:
                codes[label] = proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                codes[label] = proc.wait()
                log("up", f"{label} did not stop within {grace_s:.0f} s: killed")
        return codes


class FleetWatch:
    """What the launcher hears, sorted by vehicle: one :class:`Recorder` per vehicle, one
    :class:`StallWatch` over every child's label, the liveliness tokens of every vehicle's roles."""

    def __init__(self, fleet: Fleet, ep):
        self.fleet = fleet
        self.children = fleet_children(fleet)
        self.single = fleet.size == 1
        self.recorders = {m.vehicle_id: Recorder(ep) for m in fleet.members}
        self.health = StallWatch([c.label for c in self.children])
        self.vehicle_of: dict[str, int] = {}  # subscription tag -> vehicle id

    def subscribe(self, node) -> None:
        for m in self.fleet.members:
            keys = Keys(m.vehicle_id)
            tags = {r: Child(r, m.vehicle_id, 0, self.single).label for r in ROLES}
            events = "events" if self.single else f"events {m.vehicle_id}"
            for key, tag in (
                (keys.telemetry, tags["vehicle"]),
                (keys.ground, tags["ground"]),
                (keys.netem_stats, tags["netem"]),
                (keys.events, events),
            ):
                self.vehicle_of[tag] = m.vehicle_id
                node.subscribe(key, tag)

    def take(self, item) -> None:
        self.health.heard(item.tag, item.t_mono)  # the tag is the sending child (events: none)
        vid = self.vehicle_of.get(item.tag)
        if vid is not None:
            self.recorders[vid].take(item)

    def tokens(self, presence: set, suffix: str = "") -> set[str]:
        """The labels of the children whose ``<role><suffix>`` token is live (``presence`` holds
        ``"<vehicle id>/<token>"``, :meth:`~wavehil.shared.transport.Node.watch_fleet_presence`)."""
        return {c.label for c in self.children if f"{c.vehicle_id}/{c.role}{suffix}" in presence}

    @property
    def labels(self) -> set[str]:
        return {c.label for c in self.children}


def run(args) -> int:
    """Fly ``args.fleet`` (a :class:`~wavehil.app.fleet.Fleet`) when set, else the fleet of
    ``--vehicles`` (one vehicle by default): three children per vehicle, one summary."""
    stop = StopFlag().install()  # SIGINT, SIGTERM and SIGHUP (a closed terminal): one clean stop
    fleet = fleet_of(args)
    keep_dir = args.out is not None
    run_dir = args.out or tempfile.mkdtemp(prefix="wavehil-up-")
    os.makedirs(run_dir, exist_ok=True)
    try:
        signing, signing_flags = run_signing(args, run_dir)
    except Exception:
        if not keep_dir:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    fleet_file = os.path.join(run_dir, "fleet.json")
    with open(fleet_file, "w") as fh:
        fh.write(fleet.to_json())
    keys = Keys(fleet.ids[0])
    if args.connect:
        transport = TransportConfig(mode=args.zenoh_mode, connect=tuple(args.connect))
    else:
        transport = TransportConfig(
            mode="peer",
            connect=fleet_endpoints(args.base_port, fleet.size),
            handshake_timeout_ms=LOCAL_HANDSHAKE_TIMEOUT_MS,
            connect_retry_ms=LOCAL_CONNECT_RETRY_MS,  # it connects before its children listen
            wait_for_peers_at_open=LOCAL_WAIT_FOR_PEERS_AT_OPEN,  # the liveliness tokens say when they are there
        )
    launcher = Launcher(args, run_dir, signing_flags, fleet)
    ep = signing.endpoint("launcher", system_id=254, component_id=191)
    watch = FleetWatch(fleet, ep)
    health = watch.health
    status = 0
    reason = ""
    t_started = None
    dash = None
    codes: dict = {}
    gcs_summary = tlog_summary = None
    held = held_ports(args, fleet)
    if held:
        reason, status = held, 2
        log("up", f"error: {held}")
    else:
        # the children first: they import and build (seconds) while this process does the rest; they
        # publish nothing before the start message, which goes out once this one subscribes
        launcher.start_children()
        if not args.headless:
            # a child in the terminal's foreground group (no new session): it owns the screen; started
            # with the children, it loads (seconds: Textual, Zenoh) while they come up and is on screen meanwhile
            loop_file = ["--loop-config", os.path.join(run_dir, "loop.json")]  # its shaper and air, to show
            # a fleet's dashboard shows every vehicle (its fleet page); one vehicle's looks as it always has
            cmd = dashboard_command(args, fleet_file=fleet_file if fleet.size > 1 else None)
            dash = subprocess.Popen(cmd + signing_flags + loop_file)
        from .warmup import announce_compile

        announce_compile(sys.stderr, "up")  # the children compile them: say so before the wait
        try:
            session = Node("launcher", keys, transport)
        except BaseException:
            _stop_dashboard(dash)
            launcher.stop_children()
            raise
        with session as node:
            node.watch_fleet_presence()
            watch.subscribe(node)
            tlog_path = args.tlog or (os.path.join(run_dir, "run.tlog") if args.out and args.tlog_enabled else None)
            tap = None
            if tlog_path:
                from .tlog import attach  # here: the tlog tools load the whole dialect (half a second)

                # records every frame from before t = 0 (of every vehicle: a fleet's keys are kept in full)
                tap = attach(node, tlog_path, None if fleet.size == 1 else [f"{Keys(v).base}/**" for v in fleet.ids])
            # None without --gcs; runs on its own thread; a fleet's: every vehicle its own MAVLink system
            bridge = bridge_from_args(node, args, signing=signing, fleet=fleet)
            try:
                _bring_up(args, node, launcher, stop, ep, watch)
                t_started = time.monotonic()
                if args.headless:
                    what = "all processes" if fleet.size == 1 else f"{fleet.size} vehicles"
                    log("up", f"{what} running; flying for {args.duration:g} s (logs in {run_dir})")
                _fly(args, node, launcher, stop, watch, dash)
                if stop.is_set():
                    reason = f"interrupted ({stop.reason})"
                    status = 130
            except RuntimeError as exc:
                _stop_dashboard(dash)
                reason = str(exc)
                status = 2 if isinstance(exc, StartupError) else 1
                if launcher.died and not isinstance(exc, StartupError):
                    tail = _tail(launcher.logs[launcher.died[0]])
                    if tail:
                        reason += f"; its last output:\n{tail}"
                log("up", f"error: {reason}")
            finally:
                _stop_dashboard(dash)
                codes = launcher.stop_children()
                for item in node.drain():
                    watch.take(item)
                if bridge is not None:
                    bridge.close()
                    gcs_summary = bridge.summary()
                if tap is not None:
                    tap.wait_idle(0.2, 2.0)
                    tlog_summary = tap.close()
    children = launcher.children
    summaries = {label: _read_json(os.path.join(run_dir, f"{c.stem}.json")) for label, c in children.items()}
    per_vehicle = {}
    for member in fleet.members:
        mine = {c.role: label for label, c in children.items() if c.vehicle_id == member.vehicle_id}
        one = merge_summary(
            args,
            watch.recorders[member.vehicle_id],
            {role: summaries[label] for role, label in mine.items()},
            {role: codes[label] for role, label in mine.items() if label in codes},
            reason,
            t_started,
        )
        one["vehicle_id"] = member.vehicle_id
        one["home_ned"] = list(member.home)
        one["seed"] = vehicle_seed(args.seed or 0, fleet, member.vehicle_id)
        per_vehicle[str(member.vehicle_id)] = one
    summary = fleet_summary(per_vehicle, fleet)
    if fleet.size > 1:
        summary["processes"] = {
            label: {
                "exit_code": codes.get(label),
                "cpu_share": (summaries.get(label) or {}).get("cpu_share"),
                "liveliness_reannounced": (summaries.get(label) or {}).get("liveliness_reannounced"),
            }
            for label in children
        }
    summary["health"] = health.summary()
    if tlog_summary:
        summary["tlog"] = tlog_summary
    if gcs_summary:
        summary["gcs"] = gcs_summary
    if args.out:
        from .simulator import COLUMNS  # here, not at import or start: it loads the compiled loop

        for k, vid in enumerate(fleet.ids):
            # the first vehicle's series keeps its name (what one vehicle always wrote); each vehicle's
            # in its own local frame
            names = ["timeseries.csv"] if k == 0 else []
            names += [] if fleet.size == 1 else [f"timeseries-{vid}.csv"]
            for name in names:
                np.savetxt(
                    os.path.join(run_dir, name),
                    np.asarray(watch.recorders[vid].rows, dtype=float).reshape(-1, len(COLUMNS)),
                    delimiter=",",
                    header=",".join(COLUMNS),
                    comments="",
                    fmt="%.9g",
                )
        write_json(os.path.join(run_dir, "summary.json"), summary)
    if args.json:
        write_json(args.json, summary)
    if not args.quiet:
        _print_summary(summary, summaries, codes, launcher.children)
    if not keep_dir:
        shutil.rmtree(run_dir, ignore_errors=True)
    if status == 0 and any(code not in (0, None) for code in codes.values()):
        status = 1
    return status


def _bring_up(args, node, launcher: Launcher, stop: StopFlag, ep, watch: FleetWatch) -> None:
    """Wait for every child's session, then hand out the epoch until every loop runs.

    A child that dies on the way is a :class:`StartupError` naming it and its reason.
    """

    def died() -> None:
        if launcher.check_children():
            label, code = launcher.died
            role = launcher.children[label].role
            why = startup_error(role, launcher.logs[label])
            if why and label != role:
                why = label + why[len(role) :]
            raise StartupError(why or f"{label} exited with code {code}")

    # 1. every child built and listening for the epoch (its ``<role>.ready`` token), while
    #    watching for early deaths; a session alone is not enough: building (compiled kernels)
    #    can take seconds on a loaded machine
    deadline = time.monotonic() + args.ready_timeout
    while not stop.is_set():
        died()
        missing = watch.labels - watch.tokens(node.presence.snapshot(), ".ready")
        if not missing:
            break
        if time.monotonic() > deadline:
            raise StartupError(f"{', '.join(sorted(missing))} not ready after {args.ready_timeout:.0f} s")
        node.presence.changed.wait(0.1)
        node.presence.changed.clear()
    if stop.is_set():
        return
    # 2. hand out the epoch, on every vehicle's start key, until every loop runs
    epoch = time.time() + 0.5  # every child is built and subscribed: this only covers message delivery
    launcher.epoch = epoch
    start_pubs = [node.publisher(f"{Keys(vid).base}/start", realtime=False) for vid in watch.fleet.ids]
    deadline = time.monotonic() + args.ready_timeout
    while not stop.is_set():
        waiting = watch.labels - watch.tokens(node.presence.snapshot(), ".running")
        if not waiting:
            break
        for pub in start_pubs:
            pub.put(ep.system_time(int(epoch * 1e6), 0))  # signed afresh: a resent copy is a replay
        died()
        if time.monotonic() > deadline:
            raise StartupError(f"{', '.join(sorted(waiting))} did not start")
        node.presence.changed.wait(0.2)
        node.presence.changed.clear()


def _fly(args, node, launcher: Launcher, stop: StopFlag, watch: FleetWatch, dash) -> None:
    """Record until --duration, or until the operator quits the dashboard; report stalls as they happen.

    With --duration the vehicles' and ground stations' loops end by themselves at t = duration (they
    have the flag too): in the last :data:`END_EARLY_S` their sessions closing is the run's end, so
    the health record stops there, and the launcher then waits for those loops
    (:meth:`Launcher.await_loops`) before it stops the rest."""
    end_unix = launcher.epoch + args.duration if args.duration is not None else math.inf
    health = watch.health
    while not stop.is_set() and time.time() < end_unix:
        if dash is not None and dash.poll() is not None:
            break
        try:
            watch.take(node.inbox.get(timeout=0.05))
        except queue.Empty:
            pass
        for item in node.drain():
            watch.take(item)
        # in the last moments the loops end on their own (--duration): their sessions closing is the
        # run's end, not a process gone, so the health record stops there
        at_end = time.time() >= end_unix - END_EARLY_S
        if not at_end:
            now = time.monotonic()
            health.presence(watch.tokens(node.presence.snapshot()), now)
            for event in health.poll(now):
                log("up", event.text)
                vid = launcher.children[event.role].vehicle_id if event.role in launcher.children else None
                if vid is not None:
                    watch.recorders[vid].events.append(f"up: {event.text}")
        if launcher.check_children(at_end):
            label, code = launcher.died
            raise RuntimeError(f"{label} exited with code {code} during the run")
    if not stop.is_set() and math.isfinite(end_unix) and time.time() >= end_unix - END_EARLY_S:
        launcher.await_loops(end_unix)


def _print_summary(summary: dict, summaries: dict, codes: dict, children: dict) -> None:
    """The summary on stdout; a terminal that is gone (SIGHUP) is no reason to fail after the files are written."""

    def pct(x):
        return f"{100 * x:.0f} %" if isinstance(x, (int, float)) and math.isfinite(x) else "—"

    lines = [format_summary(summary)]
    vehicles = summary.get("vehicles") or {}
    if len(vehicles) > 1:
        for vid, v in vehicles.items():
            err = v.get("final_error_m")
            lines.append(
                f"vehicle {vid:<5} {'stable' if v.get('stable') else 'NOT stable'}  final error "
                + (f"{err:.3f} m" if isinstance(err, (int, float)) else "— m")
                + f"  ledger {'holds' if v.get('ledger_holds') else 'FAILS'}"
            )
    for label, child in children.items():
        s = summaries.get(label) or {}
        late = s.get("lateness") or {}
        lines.append(
            f"{label:<13} exit {codes.get(label, '—')}  cpu {pct(s.get('cpu_share'))}"
            + (f"  step lateness p99 {late.get('p99_ms')} ms" if child.role == "vehicle" and late else "")
        )
    try:
        print("\n".join(lines), flush=True)
    except (OSError, ValueError):
        pass


def _worst(values, key=None):
    vals = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    return max(vals, key=key) if vals else None


def fleet_summary(per_vehicle: dict[str, dict], fleet: Fleet) -> dict:
    """One run's summary from its vehicles' (``{"<id>": merge_summary(…)}``): the merge rule of
    ``wavehil sim`` (:func:`~wavehil.app.fleetsim.merge_fleet_summaries`, one rule for both harnesses),
    plus what only a real-time run has: ``skipped_steps`` summed, ``vehicle_lateness`` the worst
    vehicle's quantiles over every vehicle's steps.  A vehicle's own ``vehicle_id`` and ``home_ned``
    stay in ``vehicles``; the speed is the whole run's (every vehicle flies the same wall time).
    """
    per = {int(k): v for k, v in per_vehicle.items()}
    out = merge_fleet_summaries(per, fleet)
    for key in ("vehicle_id", "home_ned"):
        out.pop(key, None)
    if fleet.size == 1:
        return out
    vs = list(per.values())
    out["skipped_steps"] = sum(v.get("skipped_steps") or 0 for v in vs)
    lateness = [v.get("vehicle_lateness") or {} for v in vs]
    out["vehicle_lateness"] = {
        "count": sum(x.get("count") or 0 for x in lateness),
        **{k: _worst(x.get(k) for x in lateness) for k in ("p50_ms", "p99_ms", "max_ms", "mean_ms")},
    }
    return out


def merge_summary(args, recorder: Recorder, s: dict, codes: dict, reason: str, t_started) -> dict:
    from .simulator import COLUMNS, VerdictLimits, judge, verdict_text

    veh, gnd, net = (s.get(r) or {} for r in ("vehicle", "ground", "netem"))
    rows = np.asarray(recorder.rows, dtype=float).reshape(-1, len(COLUMNS))
    errors = rows[:, -1] if rows.size else np.zeros(0)
    limits = VerdictLimits()
    hard = Verdict(veh.get("verdict", "ok")) if veh.get("verdict") in {v.value for v in Verdict} else Verdict.OK
    verdict = judge(errors, limits, hard)
    text = verdict_text(verdict, limits)
    if reason:
        text = f"{verdict.value}: run incomplete: {reason.splitlines()[0]}"
    final_sp = rows[-1, 10:14] if rows.size else np.zeros(4)
    pos = np.array(veh.get("position_ned", [math.nan] * 3), dtype=float)
    rejected: dict = {}
    for part in (
        veh.get("rejected", {}),
        gnd.get("rejected", {}),
        veh.get("message_rejected", {}),
        gnd.get("message_rejected", {}),
        net.get("message_rejected", {}),
    ):
        for k, v in part.items():
            rejected[k] = rejected.get(k, 0) + v
    for key, value in (
        ("setpoint_rejected", gnd.get("setpoint_rejected")),
        ("control_rejected", net.get("control_rejected")),
    ):
        if value:
            rejected[key] = value

    def link(direction):
        st = (net.get("links") or {}).get(direction, {})
        return {
            k: st.get(k)
            for k in (
                "sent",
                "delivered",
                "dropped",
                "duplicated",
                "reordered",
                "corrupted",
                "delay_p50_ms",
                "delay_p99_ms",
            )
        }

    def clean(x):
        return float(x) if x is not None and math.isfinite(x) else None

    loop = args.loop
    h = loop.step_s
    flown_s = float(rows[-1, 0]) if rows.size else 0.0
    expected_steps = max(flown_s, h) / h
    return {
        "harness": "up",
        "duration_s": args.duration if args.duration is not None else flown_s,
        "simulated_s": float(rows[-1, 0]) if rows.size else 0.0,
        "controller": loop.controller.value,
        "receiver": veh.get("receiver", loop.effective_receiver.value),
        "model": loop.model.value,
        "epsilon": veh.get("epsilon"),
        "period_s": loop.period_s,
        "step_s": h,
        "seed": args.seed or 0,
        "stable": verdict.stable and not reason,
        "verdict": text,
        "final_error_m": clean(float(np.linalg.norm(pos - final_sp[:3]))) if pos.size == 3 else None,
        "max_error_m": clean(float(errors.max())) if errors.size else None,
        "rms_error_m": clean(float(np.sqrt(np.mean(errors**2)))) if errors.size else None,
        "final_yaw_error_rad": clean(float(math.remainder(veh.get("yaw", math.nan) - final_sp[3], 2 * math.pi))),
        "final_position_ned": [clean(x) for x in pos],
        "ledger": {
            "up": {"sent": veh.get("up_sent_energy"), "emitted": gnd.get("up_emitted_energy")},
            "down": {"sent": gnd.get("down_sent_energy"), "emitted": veh.get("down_emitted_energy")},
        },
        "ledger_holds": bool(
            loop.controller.value == "passive"
            and veh
            and gnd
            and gnd["up_emitted_energy"] <= gnd["up_known_energy"] <= veh["up_sent_energy"] + 1e-9
            and veh["down_emitted_energy"] <= veh["down_known_energy"] <= gnd["down_sent_energy"] + 1e-9
            and (veh.get("monitors") or {}).get("chain_holds", True)  # the vehicle's sampler chain and hold
            and _ground_ledger_holds(gnd)
        ),
        "lemma1_margin": veh.get("lemma1_margin"),
        "lemma1_margin_min": veh.get("lemma1_margin_min"),
        "lemma1_holds": veh.get("lemma1_holds"),
        "sensors": loop.sensors_dict(),  # sensor noise (docs/theory.md §7.3); None: exact
        "rotor_saturated_s": veh.get("rotor_saturated_s"),
        "monitors": (veh.get("monitors") or {}) | {"ground": gnd.get("monitors")},
        "packets": {"up": link("up"), "down": link("down")},
        "rejected": rejected,
        "receiver_counts": {"up": gnd.get("receiver_counts"), "down": veh.get("receiver_counts")},
        "realtime_factor": (veh.get("steps", 0) + veh.get("skipped_steps", 0)) / expected_steps if veh else None,
        "processes": {
            role: {
                "exit_code": codes.get(role),
                "cpu_share": (s.get(role) or {}).get("cpu_share"),
                "liveliness_reannounced": (s.get(role) or {}).get("liveliness_reannounced"),
            }
            for role in ROLES
        },
        "vehicle_lateness": veh.get("lateness"),
        "skipped_steps": veh.get("skipped_steps"),
        "failsafe": veh.get("failsafe"),
        "events": recorder.events[-50:],
        "wall_s": time.monotonic() - t_started if t_started else None,
    }


def _ground_ledger_holds(gnd: dict) -> bool:
    """The ground process's monitor of its uplink receivers across switches (True if it did not report one)."""
    check = ((gnd.get("monitors") or {}).get("up") or {}).get("emitted<=known") or {}
    return bool(check.get("holds", True))


def register(sub) -> None:
    p = sub.add_parser(
        "up",
        help="start vehicle, ground station and netem shim locally (each vehicle's, with --vehicles) and fly",
        description="Launch the real-time system on this machine (Zenoh peers on loopback).",
    )
    p.add_argument("scenario", nargs="?", metavar="SCENARIO.toml", help="run a scenario file with real processes")
    add_loop_flags(p)
    add_link_flags(p)
    add_transport_flags(p)
    add_gcs_flags(p)  # --gcs udp:HOST:PORT (default off), --gcs-home LAT,LON,ALT
    add_signing_flags(p)  # on by default; a per-run key when there is none (see run_signing)
    if "--vehicles" not in p._option_string_actions:  # the run flags may bring them (as for `wavehil sim`)
        add_fleet_flags(p)  # --vehicles N, --spacing M: N vehicles, each with its own three processes
    if "--fleet" not in p._option_string_actions:  # the same guard: one --fleet, whoever defines it
        p.add_argument(
            "--fleet",
            dest="fleet_file",
            metavar="FILE",
            default=None,
            help="fly the fleet of FILE (JSON, as the run writes to RUN_DIR/fleet.json: each vehicle's id, "
            "home, and optionally its own setpoints and links) instead of --vehicles / --spacing",
        )
    g = p.add_argument_group("launcher")
    g.add_argument("--headless", action="store_true", help="no dashboard")
    g.add_argument(
        "--tlog",
        metavar="FILE",
        default=None,
        help="record every frame of the run as a .tlog (default <--out DIR>/run.tlog)",
    )
    g.add_argument("--no-tlog", dest="tlog_enabled", action="store_false", help="do not write run.tlog")

    g.add_argument(
        "--ready-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="how long to wait for every process to come up (default 60 s)",
    )
    g.add_argument("--json", metavar="FILE", help="write the summary as JSON to FILE")
    g.add_argument("--out", metavar="DIR", help="run directory: timeseries.csv, summary.json, process logs")
    g.add_argument("--quiet", action="store_true")
    # headless runs default to 30 s; with the dashboard the run lasts until you quit it
    p.set_defaults(func=main)


def main(args) -> int:
    if args.scenario:
        from .scenario_cli import run_scenario_cli

        return run_scenario_cli(args, harness="up", runner=up_runner(args))
    if args.duration is None and args.headless:
        args.duration = DEFAULT_DURATION_S  # with the dashboard, the run lasts until the operator quits
    check = argparse.Namespace(**vars(args))
    check.duration = args.duration if args.duration is not None else DEFAULT_DURATION_S
    sim_config(check)  # the same validation as `wavehil sim`: bad flags fail here, before anything starts
    if not (1 <= args.vehicle_id <= 255):
        raise CliError(f"--vehicle-id must be in 1..255, got {args.vehicle_id}")
    if getattr(args, "fleet_file", None):
        try:
            args.fleet = fleet_of_flags(args.fleet_file, args)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    fleet = fleet_of(args)  # --vehicles / --spacing checked here, before anything starts
    if not args.connect:
        try:
            fleet_base_port(args.base_port, fleet.size - 1)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    if not args.headless and not sys.stdin.isatty():
        raise CliError("the dashboard needs a terminal; use --headless (with --duration) for scripted runs")
    return run(args)


def up_runner(args):
    """The runner of a scenario under ``wavehil up`` (``run_scenario_cli(harness="up")``): forward
    the config as flags to :func:`run` and read the run directory back as a RunResult."""

    from wavehil.netem.shim import write_links_file

    from .scenario_cli import up_args_for
    from .simulator import RunResult

    def run_config(config):
        ns = up_args_for(config, args)
        keep = args.out is not None
        ns.out = args.out if keep else tempfile.mkdtemp(prefix="wavehil-up-scenario-")
        os.makedirs(ns.out, exist_ok=True)
        ns.links_file = os.path.join(ns.out, "links.json")
        write_links_file(ns.links_file, config)
        ns.json = None
        ns.quiet = True
        try:
            status = run(ns)
            with open(os.path.join(ns.out, "summary.json")) as fh:
                summary = json.load(fh)
            with open(os.path.join(ns.out, "timeseries.csv")) as fh:
                columns = fh.readline().strip().split(",")
            rows = np.loadtxt(os.path.join(ns.out, "timeseries.csv"), delimiter=",", skiprows=1, ndmin=2)
        finally:
            if not keep:
                shutil.rmtree(ns.out, ignore_errors=True)
        summary["harness_status"] = status
        return RunResult(summary, columns, rows.reshape(-1, len(columns)))

    def run_fleet_config(config, fleet: Fleet) -> UpFleetResult:
        """A fleet scenario on the real processes: ``config`` the fleet-wide configuration, ``fleet``
        its vehicles (their own setpoints and links); every vehicle's RunResult read back."""
        ns = up_args_for(config, args)
        ns.fleet = fleet
        ns.vehicles = fleet.size
        keep = args.out is not None
        ns.out = args.out if keep else tempfile.mkdtemp(prefix="wavehil-up-scenario-")
        os.makedirs(ns.out, exist_ok=True)
        ns.links_file = os.path.join(ns.out, "links.json")
        write_links_file(ns.links_file, config)  # the fleet's; a member's own links are put in per vehicle
        ns.json = None
        ns.quiet = True
        results = {}
        try:
            status = run(ns)
            with open(os.path.join(ns.out, "summary.json")) as fh:
                summary = json.load(fh)
            for vid in fleet.ids:
                path = os.path.join(ns.out, f"timeseries-{vid}.csv")
                with open(path) as fh:
                    columns = fh.readline().strip().split(",")
                rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2).reshape(-1, len(columns))
                results[vid] = RunResult(summary["vehicles"][str(vid)], columns, rows)
        finally:
            if not keep:
                shutil.rmtree(ns.out, ignore_errors=True)
        summary["harness_status"] = status
        return UpFleetResult(summary, results, fleet)

    run_config.run_fleet = run_fleet_config  # type: ignore[attr-defined]  # what a fleet scenario calls
    return run_config


@dataclass
class UpFleetResult:
    """A fleet scenario flown by ``wavehil up``: the fleet summary, every vehicle's RunResult by id.
    ``write`` puts the summary (with the scenario's verdict) into the run directory, beside the
    time series the launcher wrote there."""

    summary: dict
    results: dict
    fleet: Fleet

    def write(self, out_dir) -> None:
        os.makedirs(out_dir, exist_ok=True)
        write_json(os.path.join(out_dir, "summary.json"), self.summary)
