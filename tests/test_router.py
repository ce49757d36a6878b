"""``wavehil router`` and the container glue (docker/entrypoint.py, healthcheck.py, verdict.py).

The router runs as a real subprocess on a free loopback port; two client-mode
Zenoh sessions talk through it.  Every session is closed and every process is
waited for (bounded) or killed, so nothing is left behind.
"""

from __future__ import annotations

import importlib.util
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from tests.support import free_port  # noqa: E402  (a locked port block: no bind-and-release race)
from wavehil.app.router import ALIVE_KEY, READY_LINE, add_router_flags, router_config  # noqa: E402
from wavehil.shared.transport import TransportConfig  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"wavehil_docker_{name}", ROOT / "docker" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def router_command(*args: str) -> list[str]:
    from wavehil.app.cli import SUBCOMMAND_MODULES

    if "wavehil.app.router" in SUBCOMMAND_MODULES:
        return [sys.executable, "-m", "wavehil", "router", *args]
    return [sys.executable, "-m", "wavehil.app.router", *args]  # same flags, before the subcommand is registered


class Router:
    """A router subprocess; stderr is collected by a thread so the pipe never fills."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen(
            router_command(*args),
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self.ready = threading.Event()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))
            if READY_LINE in line:
                self.ready.set()

    def wait_ready(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not self.ready.is_set():
            if self.proc.poll() is not None:
                raise AssertionError(f"router exited with {self.proc.returncode}: {self.output()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"router not ready after {timeout} s: {self.output()}")
            self.ready.wait(0.05)

    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self, sig=signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self.reader.join(timeout=5)


@pytest.fixture
def router():
    port = free_port()
    r = Router("--listen", f"tcp/127.0.0.1:{port}")
    r.endpoint = f"tcp/127.0.0.1:{port}"
    try:
        r.wait_ready()
        yield r
    finally:
        r.kill()


def client(endpoint: str):
    return zenoh.open(TransportConfig(mode="client", connect=(endpoint,)).zenoh_config())


@pytest.mark.system
def test_two_clients_exchange_ten_messages_and_router_stops_on_sigint(router):
    received: queue.SimpleQueue = queue.SimpleQueue()
    sub_session = client(router.endpoint)
    try:
        pub_session = client(router.endpoint)
        try:
            sub_session.declare_subscriber("wavehil/1/test", lambda s: received.put(s.payload.to_bytes()))
            pub = pub_session.declare_publisher("wavehil/1/test", congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 10
            while not pub.matching_status.matching:  # the subscription has reached the publisher via the router
                assert time.monotonic() < deadline, "subscriber never matched through the router"
                time.sleep(0.02)
            for i in range(10):
                pub.put(f"msg {i}".encode())
            got = []
            deadline = time.monotonic() + 5
            while len(got) < 10 and time.monotonic() < deadline:
                try:
                    got.append(received.get(timeout=0.1))
                except queue.Empty:
                    pass
        finally:
            pub_session.close()
    finally:
        sub_session.close()
    assert got == [f"msg {i}".encode() for i in range(10)]
    t0 = time.monotonic()
    assert router.stop(signal.SIGINT) == 0
    assert time.monotonic() - t0 < 10
    assert "stopped (SIGINT)" in router.output()


@pytest.mark.system
def test_router_stops_on_sigterm_and_its_liveliness_token_is_visible(router):
    healthcheck = _load("healthcheck")
    ok, text = healthcheck.check(router.endpoint, healthcheck.token_key("router", 1), timeout_s=3.0)
    assert ok, text
    ok, text = healthcheck.check(router.endpoint, healthcheck.token_key("vehicle", 1), timeout_s=0.5)
    assert not ok and "vehicle.running not alive" in text
    assert router.stop(signal.SIGTERM) == 0
    ok, text = healthcheck.check(router.endpoint, ALIVE_KEY, timeout_s=0.5)
    assert not ok and "cannot reach" in text


def _socket_inodes(pid: int) -> set[str]:
    out = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(target[8:-1])
    return out


def _bound_sockets(pid: int) -> list[tuple[str, str, str]]:
    """(protocol, local address hex, state) of this process's inet sockets."""
    inodes = _socket_inodes(pid)
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        try:
            with open(f"/proc/{pid}/net/{proto}") as fh:
                rows = fh.readlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if cols[9] in inodes:
                found.append((proto, cols[1], cols[3]))
    return found


@pytest.mark.system
@pytest.mark.skipif(not os.path.exists("/proc/self/net/tcp"), reason="needs Linux /proc")
def test_router_listens_on_loopback_only_by_default():
    port = free_port()
    r = Router("--base-port", str(port))
    try:
        r.wait_ready()
        assert f"listening on tcp/127.0.0.1:{port}" in r.output()
        sockets = _bound_sockets(r.proc.pid)
        listening = [s for s in sockets if s[0].startswith("tcp") and s[2] == "0A"]
        assert listening, sockets
        loopback_v4 = "0100007F"
        for proto, local, _state in sockets:
            addr = local.split(":")[0]
            assert proto in ("tcp", "udp") and addr == loopback_v4, f"router bound {proto} {local}: {sockets}"
        assert any(local == f"{loopback_v4}:{port:04X}" for _p, local, _s in listening)
    finally:
        assert r.stop() == 0


@pytest.mark.system
def test_router_port_in_use_fails_at_once():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = subprocess.run(
            router_command("--listen", f"tcp/127.0.0.1:{port}"),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
            stdin=subprocess.DEVNULL,
        )
    assert proc.returncode == 1
    assert "cannot open a router session" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.system
def test_router_bad_endpoint_is_a_one_line_error():
    proc = subprocess.run(
        router_command("--listen", "127.0.0.1:7447"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 2
    assert "zenoh endpoint must look like" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.system
def test_router_duration_ends_it():
    proc = subprocess.run(
        router_command("--base-port", str(free_port()), "--duration", "0.5"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, proc.stderr
    assert "stopped (duration reached)" in proc.stderr


def test_router_config_defaults():
    import argparse

    p = argparse.ArgumentParser()
    add_router_flags(p)
    cfg = router_config(p.parse_args([]))
    assert cfg.mode == "router" and cfg.listen == ("tcp/127.0.0.1:17447",) and not cfg.multicast
    assert cfg.connect == ()
    cfg = router_config(p.parse_args(["--base-port", "20000", "--connect", "tcp/127.0.0.1:20100"]))
    assert cfg.listen == ("tcp/127.0.0.1:20000",) and cfg.connect == ("tcp/127.0.0.1:20100",)
    cfg = router_config(p.parse_args(["--listen", "tcp/127.0.0.1:1", "--listen", "tcp/[::1]:2"]))
    assert cfg.listen == ("tcp/127.0.0.1:1", "tcp/[::1]:2")


# ---------------------------------------------------------------- container glue (pure functions)


def test_entrypoint_maps_environment_to_flags():
    ep = _load("entrypoint")
    env = {
        "WAVEHIL_ROUTER": "tcp/127.0.0.1:7447",
        "VEHICLE_ID": "3",
        "WAVEHIL_DELAY_MS": "200",
        "WAVEHIL_LOSS": "0.1",
        "WAVEHIL_REORDER": "1",
        "WAVEHIL_SETPOINTS": "0:0,0,-1,0; 5:1,0.5,-2,0",
        "WAVEHIL_CONTROLLER": "passive",
        "WAVEHIL_SUMMARY_DIR": "/run/wavehil",
        "WAVEHIL_JITTER_MS": "",
    }
    assert ep.build_argv(["netem"], env) == [
        "wavehil",
        "netem",
        "--zenoh-mode",
        "client",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--vehicle-id",
        "3",
        "--delay-ms",
        "200",
        "--loss",
        "0.1",
        "--reorder",
        "--summary-file",
        "/run/wavehil/netem-3.json",
    ]
    assert ep.build_argv(["ground"], env) == [
        "wavehil",
        "ground",
        "--zenoh-mode",
        "client",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--vehicle-id",
        "3",
        "--controller",
        "passive",
        "--setpoint",
        "0:0,0,-1,0",
        "--setpoint",
        "5:1,0.5,-2,0",
        "--summary-file",
        "/run/wavehil/ground-3.json",
    ]
    assert ep.build_argv(["router"], env) == ["wavehil", "router", "--listen", "tcp/127.0.0.1:7447"]
    # what the command line gives is not added again, other subcommands get nothing
    assert ep.build_argv(["ground", "--setpoint", "1:0,0,-3,0", "--vehicle-id", "4"], env) == [
        "wavehil",
        "ground",
        "--zenoh-mode",
        "client",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--controller",
        "passive",
        "--summary-file",
        "/run/wavehil/ground-3.json",
        "--setpoint",
        "1:0,0,-3,0",
        "--vehicle-id",
        "4",
    ]
    assert ep.build_argv(["sim", "--duration", "5"], env) == ["wavehil", "sim", "--duration", "5"]
    assert ep.build_argv(["--help"], env) == ["wavehil", "--help"]
    assert ep.build_argv(["vehicle"], {"WAVEHIL_ARGS": "--telemetry-hz 10"}) == [
        "wavehil",
        "vehicle",
        "--telemetry-hz",
        "10",
    ]


def test_entrypoint_flags_parse_with_the_real_cli():
    from wavehil.app.cli import build_parser

    ep = _load("entrypoint")
    env = {
        "WAVEHIL_ROUTER": "tcp/127.0.0.1:7447",
        "VEHICLE_ID": "2",
        "WAVEHIL_DELAY_MS": "200",
        "WAVEHIL_LOSS": "0.1",
        "WAVEHIL_JITTER_DIST": "normal",
        "WAVEHIL_SEED": "7",
        "WAVEHIL_DURATION": "20",
        "WAVEHIL_BLACKOUTS": "5:6",
        "WAVEHIL_SETPOINTS": "2:1,0.5,-2,0",
        "WAVEHIL_RECEIVER": "playout",
        "WAVEHIL_PERIOD_MS": "20",
        "WAVEHIL_EPSILON": "6",
        "WAVEHIL_SUMMARY_DIR": "/tmp",
    }
    parser = build_parser()
    for role in ("vehicle", "ground", "netem", "up"):
        args = parser.parse_args(ep.build_argv([role], env)[1:])
        assert args.connect == ["tcp/127.0.0.1:7447"] and args.zenoh_mode == "client" and args.vehicle_id == 2
    netem = parser.parse_args(ep.build_argv(["netem"], env)[1:])
    assert (netem.delay_ms, netem.loss, netem.jitter_dist, netem.seed, netem.blackout) == (
        200,
        0.1,
        "normal",
        7,
        ["5:6"],
    )
    ground = parser.parse_args(ep.build_argv(["ground"], env)[1:])
    assert ground.loop_receiver == "playout" and len(ground.setpoint) == 1
    # a fleet: up and the dashboard fly / show N vehicles from VEHICLE_ID on; a lone process ignores it
    fleet_env = env | {"WAVEHIL_VEHICLES": "4", "WAVEHIL_SPACING": "3"}
    for role in ("up", "dashboard"):
        args = parser.parse_args(ep.build_argv([role], fleet_env)[1:])
        assert (args.vehicles, args.spacing, args.vehicle_id) == (4, 3.0, 2), role
    assert "--vehicles" not in ep.build_argv(["vehicle"], fleet_env)


def test_healthcheck_keys_and_verdict_target():
    hc = _load("healthcheck")
    assert hc.token_key("router", 5) == "wavehil/router/alive"
    assert hc.token_key("vehicle", 5) == "wavehil/5/alive/vehicle.running"
    assert hc.token_key("netem", 1, session_only=True) == "wavehil/1/alive/netem"
    assert hc.token_key("dashboard", 1) == "wavehil/1/alive/dashboard"
    verdict = _load("verdict")
    assert verdict.last_setpoint_target("0:0,0,-1,0;  5:1,0.5,-2,0.3") == (1.0, 0.5, -2.0)
    assert verdict.last_setpoint_target("  ") is None


def test_compose_file_names_the_services():
    """Plain-text checks (PyYAML is not a dependency); scripts/container-test.sh runs `docker-compose config`."""
    import re

    text = (ROOT / "docker-compose.yml").read_text()
    body = text[text.index("\nservices:\n") :]
    services = re.findall(r"^  ([a-z0-9_-]+):\s*(?:#.*)?$", body, flags=re.M)
    assert {"router", "netem", "vehicle", "ground", "fleet-up"} <= set(services), services
    assert "--wait-start" not in text
    assert "network_mode: host" in text and "ports:" not in text
    assert text.count("<<: *wavehil") == len(services)  # every service takes the host-network anchor
    assert body.count("condition: service_healthy") >= 4
