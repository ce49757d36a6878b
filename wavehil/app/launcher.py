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
    held_endpoint,
    local_endpoint,
    local_mesh,
)

from .dashboard import dashboard_command
from .flags import DEFAULT_DURATION_S, CliError, add_link_flags, add_loop_flags, sim_config
from .gcs.arguments import add_gcs_flags, bridge_from_args
from .health import StallWatch
from .recorder import Recorder
from .summary import format_summary

ROLES = ("netem", "vehicle", "ground")


def _flag(name: str, value) -> list[str]:
    return [] if value is None else [f"--{name}", str(value)]


def child_commands(args, run_dir: str, signing_flags: list[str] = ()) -> dict[str, list[str]]:
    """Command lines of the three children, forwarding the relevant flags (``signing_flags`` from
    :func:`run_signing`)."""
    py = [sys.executable, "-m", "wavehil"]
    common = [
        "--vehicle-id",
        str(args.vehicle_id),
        "--base-port",
        str(args.base_port),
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
    loop_file = os.path.join(run_dir, "loop.json")
    write_loop_config(args.loop, loop_file)
    vehicle = py + ["vehicle", "--loop-config", loop_file]
    ground = py + ["ground", "--loop-config", loop_file]
    for t, (n, e, d, yaw) in args.setpoint:
        ground += ["--setpoint", f"{t!r}:{n!r},{e!r},{d!r},{yaw!r}"]
    netem = py + ["netem", "--seed", str(args.seed or 0), "--jitter-dist", args.jitter_dist or "uniform"]
    if getattr(args, "links_file", None):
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
        cmd += common + ["--summary-file", os.path.join(run_dir, f"{role}.json")]
    if getattr(args, "out", None):  # a kept run dir: the deliveries, for `wavehil sim --deliveries-from`
        for role in ("vehicle", "ground"):
            out[role] += ["--deliveries-file", os.path.join(run_dir, f"{role}-deliveries.csv")]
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


def held_ports(args) -> str | None:
    """``role: endpoint is in use by another program`` for the first child listen port another
    program holds now (default local mesh only), so ``up`` refuses at once, before starting anything."""
    if args.connect:
        return None
    for role in PEER_ROLES:
        held = held_endpoint(local_mesh(role, args.base_port).listen)
        if held:
            return f"{role}: {held} is in use by another program"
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
    def __init__(self, args, run_dir: str, signing_flags: list[str] = ()):
        self.args = args
        self.run_dir = run_dir
        self.signing_flags = list(signing_flags)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, str] = {}
        self.died: tuple[str, int] | None = None
        self.epoch = math.nan  # Unix time of t = 0, once handed out

    def start_children(self) -> None:
        for role, cmd in child_commands(self.args, self.run_dir, self.signing_flags).items():
            path = os.path.join(self.run_dir, f"{role}.log")
            self.logs[role] = path
            fh = open(path, "w")
            self.procs[role] = subprocess.Popen(
                cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
            )
            fh.close()

    def check_children(self) -> tuple[str, int] | None:
        for role, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                self.died = (role, code)
                return self.died
        return None

    def stop_children(self, grace_s: float = 8.0) -> dict[str, int]:
        for proc in self.procs.values():
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        codes = {}
        for role, proc in self.procs.items():
            try:
                codes[role] = proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                codes[role] = proc.wait()
                log("up", f"{role} did not stop within {grace_s:.0f} s: killed")
        return codes


def run(args) -> int:
    stop = StopFlag().install()  # SIGINT, SIGTERM and SIGHUP (a closed terminal): one clean stop
    keep_dir = args.out is not None
    run_dir = args.out or tempfile.mkdtemp(prefix="wavehil-up-")
    os.makedirs(run_dir, exist_ok=True)
    try:
        signing, signing_flags = run_signing(args, run_dir)
    except Exception:
        if not keep_dir:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    keys = Keys(args.vehicle_id)
    if args.connect:
        transport = TransportConfig(mode=args.zenoh_mode, connect=tuple(args.connect))
    else:
        transport = TransportConfig(
            mode="peer",
            connect=tuple(local_endpoint(r, args.base_port) for r in ROLES),
            handshake_timeout_ms=LOCAL_HANDSHAKE_TIMEOUT_MS,
            connect_retry_ms=LOCAL_CONNECT_RETRY_MS,  # it connects before its children listen
            wait_for_peers_at_open=LOCAL_WAIT_FOR_PEERS_AT_OPEN,  # the liveliness tokens say when they are there
        )
    launcher = Launcher(args, run_dir, signing_flags)
    ep = signing.endpoint("launcher", system_id=254, component_id=191)
    recorder = Recorder(ep)
    health = StallWatch(ROLES)
    status = 0
    reason = ""
    t_started = None
    dash = None
    codes: dict = {}
    gcs_summary = tlog_summary = None
    held = held_ports(args)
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
            dash = subprocess.Popen(dashboard_command(args) + signing_flags + loop_file)
        from .warmup import announce_compile

        announce_compile(sys.stderr, "up")  # the children compile them: say so before the wait
        try:
            session = Node("launcher", keys, transport)
        except BaseException:
            _stop_dashboard(dash)
            launcher.stop_children()
            raise
        with session as node:
            node.watch_presence()
            for key, tag in (
                (keys.telemetry, "vehicle"),
                (keys.ground, "ground"),
                (keys.netem_stats, "netem"),
                (keys.events, "events"),
            ):
                node.subscribe(key, tag)
            tlog_path = args.tlog or (os.path.join(run_dir, "run.tlog") if args.out and args.tlog_enabled else None)
            tap = None
            if tlog_path:
                from .tlog import attach  # here: the tlog tools load the whole dialect (half a second)

                tap = attach(node, tlog_path)  # records every frame from before t = 0
            bridge = bridge_from_args(node, args, signing=signing)  # None without --gcs; runs on its own thread
            try:
                _bring_up(args, node, launcher, stop, ep, keys)
                t_started = time.monotonic()
                if args.headless:
                    log("up", f"all processes running; flying for {args.duration:g} s (logs in {run_dir})")
                _fly(args, node, launcher, stop, recorder, health, dash)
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
                    _take(item, recorder, health)
                if bridge is not None:
                    bridge.close()
                    gcs_summary = bridge.summary()
                if tap is not None:
                    tap.wait_idle(0.2, 2.0)
                    tlog_summary = tap.close()
    summaries = {role: _read_json(os.path.join(run_dir, f"{role}.json")) for role in ROLES}
    summary = merge_summary(args, recorder, summaries, codes, reason, t_started)
    summary["health"] = health.summary()
    if tlog_summary:
        summary["tlog"] = tlog_summary
    if gcs_summary:
        summary["gcs"] = gcs_summary
    if args.out:
        from .simulator import COLUMNS  # here, not at import or start: it loads the compiled loop

        np.savetxt(
            os.path.join(run_dir, "timeseries.csv"),
            np.asarray(recorder.rows, dtype=float).reshape(-1, len(COLUMNS)),
            delimiter=",",
            header=",".join(COLUMNS),
            comments="",
            fmt="%.9g",
        )
        write_json(os.path.join(run_dir, "summary.json"), summary)
    if args.json:
        write_json(args.json, summary)
    if not args.quiet:
        _print_summary(summary, summaries, codes)
    if not keep_dir:
        shutil.rmtree(run_dir, ignore_errors=True)
    if status == 0 and any(code not in (0, None) for code in codes.values()):
        status = 1
    return status


def _bring_up(args, node, launcher: Launcher, stop: StopFlag, ep, keys) -> None:
    """Wait for every child's session, then hand out the epoch until every loop runs.

    A child that dies on the way is a :class:`StartupError` naming it and its reason.
    """

    def died() -> None:
        if launcher.check_children():
            role, code = launcher.died
            raise StartupError(startup_error(role, launcher.logs[role]) or f"{role} exited with code {code}")

    # 1. every child built and listening for the epoch (its ``<role>.ready`` token), while
    #    watching for early deaths; a session alone is not enough: building (compiled kernels)
    #    can take seconds on a loaded machine
    deadline = time.monotonic() + args.ready_timeout
    ready = {f"{r}.ready" for r in ROLES}
    while not stop.is_set():
        died()
        missing = ready - node.presence.snapshot()
        if not missing:
            break
        if time.monotonic() > deadline:
            names = sorted(m.split(".")[0] for m in missing)
            raise StartupError(f"{', '.join(names)} not ready after {args.ready_timeout:.0f} s")
        node.presence.changed.wait(0.1)
        node.presence.changed.clear()
    if stop.is_set():
        return
    # 2. hand out the epoch until every loop runs
    epoch = time.time() + 0.5  # every child is built and subscribed: this only covers message delivery
    launcher.epoch = epoch
    start_pub = node.publisher(f"{keys.base}/start", realtime=False)
    running = {f"{r}.running" for r in ROLES}
    deadline = time.monotonic() + args.ready_timeout
    while not stop.is_set() and not running <= node.presence.snapshot():
        start_pub.put(ep.system_time(int(epoch * 1e6), 0))  # signed afresh: a resent copy is a replay
        died()
        if time.monotonic() > deadline:
            raise StartupError(f"{', '.join(sorted(running - node.presence.snapshot()))} did not start")
        node.presence.changed.wait(0.2)
        node.presence.changed.clear()


def _take(item, recorder: Recorder, health: StallWatch) -> None:
    health.heard(item.tag, item.t_mono)  # the tag is the sending role (events: no role)
    recorder.take(item)


def _fly(args, node, launcher: Launcher, stop: StopFlag, recorder: Recorder, health: StallWatch, dash) -> None:
    """Record until --duration, or until the operator quits the dashboard; report stalls as they happen."""
    end_unix = launcher.epoch + args.duration if args.duration is not None else math.inf
    while not stop.is_set() and time.time() < end_unix:
        if dash is not None and dash.poll() is not None:
            break
        try:
            _take(node.inbox.get(timeout=0.05), recorder, health)
        except queue.Empty:
            pass
        for item in node.drain():
            _take(item, recorder, health)
        now = time.monotonic()
        health.presence(node.presence.snapshot(), now)
        for event in health.poll(now):
            log("up", event.text)
            recorder.events.append(f"up: {event.text}")
        if launcher.check_children():
            role, code = launcher.died
            raise RuntimeError(f"{role} exited with code {code} during the run")


def _print_summary(summary: dict, summaries: dict, codes: dict) -> None:
    """The summary on stdout; a terminal that is gone (SIGHUP) is no reason to fail after the files are written."""

    def pct(x):
        return f"{100 * x:.0f} %" if isinstance(x, (int, float)) and math.isfinite(x) else "—"

    lines = [format_summary(summary)]
    for role in ROLES:
        s = summaries.get(role) or {}
        late = s.get("lateness") or {}
        lines.append(
            f"{role:<13} exit {codes.get(role, '—')}  cpu {pct(s.get('cpu_share'))}"
            + (f"  step lateness p99 {late.get('p99_ms')} ms" if role == "vehicle" and late else "")
        )
    try:
        print("\n".join(lines), flush=True)
    except (OSError, ValueError):
        pass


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
        help="start vehicle, ground station and netem shim locally and fly",
        description="Launch the real-time system on this machine (Zenoh peers on loopback).",
    )
    p.add_argument("scenario", nargs="?", metavar="SCENARIO.toml", help="run a scenario file with real processes")
    add_loop_flags(p)
    add_link_flags(p)
    add_transport_flags(p)
    add_gcs_flags(p)  # --gcs udp:HOST:PORT (default off), --gcs-home LAT,LON,ALT
    add_signing_flags(p)  # on by default; a per-run key when there is none (see run_signing)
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

    return run_config
