"""The launcher's and runtime's small pieces, without real processes: partial summaries,
startup reasons, held ports, Zenoh error text, stop semantics, transport settings."""

from __future__ import annotations

import json
import os
import signal
import socket
import types

import pytest

from tests.support import free_base_port, wait_until
from wavehil.app.launcher import held_ports, merge_summary, startup_error
from wavehil.app.summary import DASH, format_summary
from wavehil.shared.config import LoopConfig
from wavehil.shared.runtime import StopFlag, zenoh_error_text
from wavehil.shared.transport import (
    DEFAULT_LEASE_MS,
    LOCAL_HANDSHAKE_TIMEOUT_MS,
    REAL_TIME_QUEUE_BATCHES,
    TransportConfig,
    local_mesh,
    tcp_endpoint_in_use,
)


def _args(**kw):
    base = dict(loop=LoopConfig(), seed=0, duration=5.0, connect=[], base_port=17447)
    base.update(kw)
    return types.SimpleNamespace(**base)


class _EmptyRecorder:
    rows: list = []
    events: list = []


def test_a_summary_of_a_run_that_never_started_prints_dashes():
    """Every child died before saying anything: the summary has None where numbers would be."""
    s = merge_summary(
        _args(),
        _EmptyRecorder(),
        {"vehicle": None, "ground": None, "netem": None},
        {},
        "netem: tcp/127.0.0.1:17448 is in use by another program",
        None,
    )
    assert s["epsilon"] is None and s["max_error_m"] is None
    text = format_summary(s)
    assert "ε —" in text and "final error   — m" in text and "speed         —x" in text
    assert "run incomplete: netem: tcp/127.0.0.1:17448 is in use by another program" in text


def test_format_summary_survives_missing_and_odd_fields():
    assert DASH in format_summary({})
    text = format_summary(
        {
            "verdict": "ok",
            "epsilon": float("nan"),
            "packets": {"up": None},
            "ledger": {"down": {"sent": "x"}},
            "rejected": {"bad_crc": 3},
        }
    )
    assert text.splitlines()[0] == "verdict       ok"
    assert "rejected      3 {'bad_crc': 3}" in text


def test_startup_error_is_the_childs_last_error_line(tmp_path):
    log = tmp_path / "ground.log"
    log.write_text(
        "[ground] signing on\n[ground] error: first\n[ground] error: tcp/127.0.0.1:1 is in use "
        "by another program\nsome other line\n"
    )
    assert startup_error("ground", str(log)) == "ground: tcp/127.0.0.1:1 is in use by another program"
    log.write_text("Traceback (most recent call last):\n")
    assert startup_error("ground", str(log)) is None
    assert startup_error("ground", str(tmp_path / "missing.log")) is None


def test_held_ports_names_the_first_child_whose_port_is_taken():
    base = free_base_port()
    assert held_ports(_args(base_port=base)) is None
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", base + 3))  # the ground station's port
        blocker.listen()
        assert held_ports(_args(base_port=base)) == f"ground: tcp/127.0.0.1:{base + 3} is in use by another program"
        assert tcp_endpoint_in_use(f"tcp/127.0.0.1:{base + 3}")
        assert held_ports(_args(base_port=base, connect=["tcp/127.0.0.1:7447"])) is None  # not the local mesh
    assert not tcp_endpoint_in_use(f"tcp/127.0.0.1:{base + 3}")
    assert not tcp_endpoint_in_use("udp/127.0.0.1:1") and not tcp_endpoint_in_use("tcp/nonsense")


def test_zenoh_errors_become_one_plain_line():
    held = (
        "Can not create a new TCP listener bound to tcp/127.0.0.1:23901: [127.0.0.1:23901: Address already "
        "in use (os error 98) at /root/.cargo/x/tcp.rs:61.] at /root/.cargo/y/unicast.rs:338."
    )
    assert zenoh_error_text(Exception(held)) == "tcp/127.0.0.1:23901 is in use by another program"
    other = zenoh_error_text(Exception("Invalid endpoint 'x' at /root/.cargo/z.rs:1."))
    assert other == "cannot open the Zenoh session: Invalid endpoint 'x'"


def test_a_signal_after_a_stop_request_is_a_clean_stop_not_an_exit():
    """The parent watch asks for a stop, then the kernel's SIGTERM arrives: one clean stop, keeping
    the first reason (a second *signal* would end the process at once)."""
    saved = {s: signal.getsignal(s) for s in StopFlag.SIGNALS}
    try:
        stop = StopFlag().install()
        stop.set("launcher (pid 1) gone")
        os.kill(os.getpid(), signal.SIGTERM)  # handled by the main thread soon after: we are still here
        wait_until(lambda: stop.signalled, 5.0, what="SIGTERM handled")
        assert stop.is_set() and stop.reason == "launcher (pid 1) gone" and stop.signalled
        fresh = StopFlag().install()
        os.kill(os.getpid(), signal.SIGHUP)
        wait_until(lambda: fresh.signalled, 5.0, what="SIGHUP handled")
        assert fresh.is_set() and fresh.reason == "SIGHUP"
    finally:
        import faulthandler

        faulthandler.cancel_dump_traceback_later()
        for s, h in saved.items():
            signal.signal(s, h)


def test_transport_settings_lease_and_local_handshake_timeout():
    mesh = local_mesh("vehicle", 20000)
    assert mesh.handshake_timeout_ms == LOCAL_HANDSHAKE_TIMEOUT_MS and mesh.lease_ms == DEFAULT_LEASE_MS
    assert DEFAULT_LEASE_MS >= 2 * 5_000  # a 5 s stall keeps the session, with a margin
    cfg = mesh.zenoh_config()
    for key in ("open_timeout", "accept_timeout"):
        assert json.loads(cfg.get_json(f"transport/unicast/{key}")) == LOCAL_HANDSHAKE_TIMEOUT_MS
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == DEFAULT_LEASE_MS
    assert json.loads(cfg.get_json("transport/link/tx/queue/size/real_time")) == REAL_TIME_QUEUE_BATCHES
    with pytest.raises(ValueError, match="handshake timeout"):
        TransportConfig(handshake_timeout_ms=5)
