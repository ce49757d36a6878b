"""Supervision with real processes: no orphans, no tracebacks, stalls that are not deaths.

Every wait here is on a condition with a deadline sized for a machine loaded twice
over; the fixed sleeps are the faults themselves (how long a process is stopped).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from tests.support import free_base_port, leftover, processes, wait_until
from wavehil.shared.supervision import set_parent_death_signal
from wavehil.shared.transport import Keys, Node, TransportConfig, local_endpoint

pytestmark = pytest.mark.system  # real processes on loopback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = [sys.executable, "-m", "wavehil"]
#: Bring-up of `wavehil up` takes ~10 s idle and ~20 s on a loaded CI machine: allow twice that.
BRING_UP_S = 90.0
#: What the issue promises: nothing of a run is left this long after its launcher got the signal.
NO_ORPHANS_AFTER_S = 5.0


def _start_up(tmp_path, base: int, *flags: str) -> tuple[subprocess.Popen, object]:
    log = tmp_path / "up.log"
    fh = open(log, "w")
    proc = subprocess.Popen(
        CLI + ["up", "--headless", "--base-port", str(base), "--json", str(tmp_path / "s.json"), *flags],
        cwd=ROOT,
        stdout=fh,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    fh.close()
    return proc, log


def _wait_flying(proc, log) -> None:
    wait_until(
        lambda: "all processes running" in log.read_text() or proc.poll() is not None,
        BRING_UP_S,
        what="up reports all processes running",
    )
    assert proc.poll() is None, log.read_text()[-3000:]


def _children_gone_within(base: int, seconds: float, t0: float) -> float:
    """Seconds from ``t0`` (monotonic) until no process of the run is left; AssertionError (with
    what is left) once ``seconds`` have passed since ``t0``."""
    left = leftover(base)
    while left and time.monotonic() - t0 < seconds:
        time.sleep(0.05)
        left = leftover(base)
    assert not left, f"still running {seconds:g} s after the launcher's signal: {left}"
    return time.monotonic() - t0


def _kill_leftovers(proc: subprocess.Popen | None, base: int) -> None:
    """After a test, whatever happened: the process it started and anything of its run."""
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()
    for pid, _ in processes(base):
        os.kill(pid, signal.SIGKILL)


def test_the_kernel_offers_a_parent_death_signal():
    assert set_parent_death_signal(signal.SIGTERM) is True  # Linux prctl(PR_SET_PDEATHSIG)
    set_parent_death_signal(0)  # and clear it again for the test process


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_a_signal_to_up_leaves_no_process(tmp_path, signum):
    """SIGHUP (terminal closed) and SIGTERM are a clean stop with a summary; after SIGKILL, where
    the launcher runs no code at all, its children see it die and stop by themselves."""
    base = free_base_port()
    proc, log = _start_up(tmp_path, base, "--duration", "120")
    try:
        _wait_flying(proc, log)
        children = processes(base)
        assert {"vehicle", "ground", "netem"} <= {cmd.split()[3] for _, cmd in children}, children
        t_signal = time.monotonic()
        os.kill(proc.pid, signum)
        code = proc.wait(timeout=30)
        up_s = time.monotonic() - t_signal
        gone_s = _children_gone_within(base, NO_ORPHANS_AFTER_S, t_signal)
        print(f"{signum.name}: up exited {code} after {up_s:.2f} s, its children gone {gone_s:.2f} s after the signal")
    finally:
        _kill_leftovers(proc, base)
    if signum == signal.SIGKILL:
        assert code == -signal.SIGKILL
        return
    assert code == 130, log.read_text()[-3000:]
    summary = json.loads((tmp_path / "s.json").read_text())
    assert f"interrupted ({signum.name})" in summary["verdict"]
    assert all(p["exit_code"] == 0 for p in summary["processes"].values()), summary["processes"]
    assert "Traceback" not in log.read_text()


def test_a_child_whose_launcher_dies_stops_even_without_the_kernel_signal():
    """The second line of defence: a child whose --parent-pid is not (or no longer) its parent stops
    at once (clean stop, summary written), as when the launcher died before the child could ask the
    kernel for its death signal."""
    base = free_base_port()
    t0 = time.monotonic()
    proc = subprocess.run(
        CLI + ["netem", "--base-port", str(base), "--parent-pid", "1", "--duration", "60"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    took = time.monotonic() - t0
    print(f"netem with a dead launcher exited {proc.returncode} after {took:.1f} s")
    # 0 once its loop ran, 1 when the stop came while its session was still opening
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    assert "[netem] stopping: launcher (pid 1) gone" in proc.stderr.splitlines(), proc.stderr[-2000:]
    assert took < 60, "ran its whole --duration: the dead launcher went unnoticed"
    assert "Traceback" not in proc.stderr


def test_a_process_that_does_not_stop_is_ended_after_the_grace_period():
    """ParentWatch's last resort: should the clean stop not end the process, os._exit does."""
    code = (
        "import time; from wavehil.shared.supervision import ParentWatch\n"
        "ParentWatch(1, on_gone=lambda r: print('gone:', r, flush=True), grace_s=0.5).start()\n"
        "time.sleep(60)\n"
    )
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == 129, (proc.returncode, proc.stderr)
    assert "gone: launcher (pid 1) gone" in proc.stdout
    assert took < 30, f"took {took:.1f} s"


def test_kill9_of_an_intermediate_parent_stops_the_child_through_the_kernel(tmp_path):
    """The first line: a parent killed with SIGKILL; its child (given the parent's pid) stops."""
    base = free_base_port()
    child_pid_file = tmp_path / "child.pid"
    parent_code = (
        "import os, subprocess, sys, time\n"
        f"cmd = {CLI!r} + ['ground', '--base-port', '{base}', '--parent-pid', str(os.getpid()), '--duration', '120',"
        f" '--summary-file', {str(tmp_path / 'ground.json')!r}]\n"
        "p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
        f"open({str(child_pid_file)!r}, 'w').write(str(p.pid))\n"
        "time.sleep(300)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", parent_code], cwd=ROOT, start_new_session=True)
    watcher = Node("tester", Keys(1), TransportConfig(mode="peer", connect=(local_endpoint("ground", base),)))
    try:
        watcher.watch_presence()
        wait_until(lambda: child_pid_file.exists() and child_pid_file.read_text(), 60, what="child started")
        assert not watcher.presence.wait_for({"ground.running"}, BRING_UP_S), "ground never ran"
        t_kill = time.monotonic()
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=30)
        gone_s = _children_gone_within(base, NO_ORPHANS_AFTER_S, t_kill)
        stopped_by = json.loads((tmp_path / "ground.json").read_text())["stopped_by"]
        # SIGTERM: the kernel's death signal came first; "launcher … gone": the watcher thread did
        print(f"ground gone {gone_s:.2f} s after its parent was killed, stopped by {stopped_by}")
        assert stopped_by in ("SIGTERM", f"launcher (pid {parent.pid}) gone")
    finally:
        watcher.close()
        _kill_leftovers(parent, base)


def test_a_port_held_by_another_program_is_one_line_and_exit_2(tmp_path):
    """The shim's port is taken by a foreign listener: `up` names the child and the port, exits 2
    at once (nothing started, nothing left), still writes its summary, never a traceback."""
    base = free_base_port()
    t_help = time.monotonic()
    subprocess.run(CLI + ["--help"], cwd=ROOT, capture_output=True, timeout=120, check=True)
    help_s = time.monotonic() - t_help  # this machine's cost of starting the CLI at all, right now
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", base + 1))  # the netem port
    blocker.listen()
    try:
        out = tmp_path / "s.json"
        t0 = time.monotonic()
        proc = subprocess.run(
            CLI + ["up", "--headless", "--quiet", "--base-port", str(base), "--json", str(out), "--duration", "5"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        took = time.monotonic() - t0
    finally:
        blocker.close()
    print(f"refused after {took:.1f} s (starting the CLI costs {help_s:.1f} s here now): {proc.stderr.strip()}")
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines == [f"[up] error: netem: tcp/127.0.0.1:{base + 1} is in use by another program"], lines
    assert took < help_s + 5.0
    assert not leftover(base)
    s = json.loads(out.read_text())
    assert s["stable"] is False and "netem" in s["verdict"] and "in use" in s["verdict"]


def test_a_child_started_by_hand_on_a_held_port_says_so(tmp_path):
    """The same check inside each process, for a port taken after `up` looked (or a process started by hand)."""
    base = free_base_port()
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", base + 2))  # the vehicle port
    blocker.listen()
    try:
        proc = subprocess.run(
            CLI + ["vehicle", "--base-port", str(base), "--duration", "5"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        blocker.close()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f"[vehicle] error: tcp/127.0.0.1:{base + 2} is in use by another program" in proc.stderr.splitlines()
    assert "Traceback" not in proc.stderr


def test_sigint_stops_a_process_whose_zenoh_handshake_hangs(tmp_path):
    """A foreign listener accepts on the shim's port and never answers: the vehicle's Zenoh
    handshake with it hangs.  SIGINT still ends the vehicle at once, summary written."""
    base = free_base_port()
    blocker = socket.socket()
    blocker.bind(("127.0.0.1", base + 1))
    blocker.listen()
    summary = tmp_path / "vehicle.json"
    proc = subprocess.Popen(
        CLI + ["vehicle", "--base-port", str(base), "--summary-file", str(summary)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    watcher = Node("tester", Keys(1), TransportConfig(mode="peer", connect=(local_endpoint("vehicle", base),)))
    try:
        watcher.watch_presence()
        assert not watcher.presence.wait_for({"vehicle.running"}, BRING_UP_S), "vehicle never ran"
        # the vehicle has been connecting to the blocker: a handshake is pending on it
        wait_until(lambda: len(_accepted(blocker)) > 0, 30, what="the vehicle's connection to the foreign listener")
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        watcher.close()
        blocker.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    print(f"vehicle stopped {took:.2f} s after SIGINT with a hung handshake pending")
    assert proc.returncode == 0, out[-2000:]
    assert took < NO_ORPHANS_AFTER_S, out[-2000:]
    assert json.loads(summary.read_text())["stopped_by"] == "SIGINT"
    assert "Traceback" not in out


_accepted_conns: list = []


def _accepted(listener: socket.socket) -> list:
    listener.setblocking(False)
    try:
        while True:
            conn, _ = listener.accept()
            _accepted_conns.append(conn)  # kept open and never answered: the handshake hangs
    except BlockingIOError:
        pass
    return _accepted_conns


def test_a_stopped_vehicle_is_stalled_and_back_never_gone(tmp_path):
    """SIGSTOP the vehicle for 4 s mid-flight: its session survives (the lease is longer), `up`
    reports it stalled and back, never gone, the vehicle re-announces itself, and the run ends ok."""
    base = free_base_port()
    proc, log = _start_up(tmp_path, base, "--duration", "20", "--setpoint", "1:0.5,0,-0.5,0")
    try:
        _wait_flying(proc, log)
        vehicle = [pid for pid, cmd in processes(base) if " vehicle " in cmd]
        assert len(vehicle) == 1, processes(base)
        time.sleep(3.0)  # fly a little first (the fault is at t ≈ 3 s)
        os.kill(vehicle[0], signal.SIGSTOP)
        time.sleep(4.0)  # the fault: 4 s without a single instruction
        os.kill(vehicle[0], signal.SIGCONT)
        code = proc.wait(timeout=120)
    finally:
        _kill_leftovers(proc, base)
    text = log.read_text()
    summary = json.loads((tmp_path / "s.json").read_text())
    print("health:", summary["health"], "events:", [e for e in summary["events"] if "stall" in e or "back" in e])
    assert code == 0, text[-3000:]
    veh = summary["health"]["vehicle"]
    assert veh["gone"] == 0 and veh["stalls"] >= 1, summary["health"]
    assert veh["longest_stall_s"] >= 3.5, summary["health"]  # the whole 4 s silence, seen as one stall
    assert "vehicle stalled" in text and "vehicle back after" in text
    assert "gone" not in " ".join(summary["events"])
    assert summary["stable"], summary["verdict"]
    assert summary["verdict"].startswith("ok"), summary["verdict"]
    assert not leftover(base)


def test_kill9_of_up_also_ends_its_dashboard(tmp_path):
    """The interactive demo: `up` with its dashboard in a terminal (a pty here), `up` killed -9.
    The dashboard, in the terminal's foreground group, goes too, as do the three children."""
    import pty
    import threading

    base = free_base_port()
    master, slave = pty.openpty()
    os.set_blocking(master, False)
    screen = bytearray()
    done = threading.Event()

    def drain():  # a terminal that nobody reads would block the dashboard's writes
        while not done.is_set():
            try:
                screen.extend(os.read(master, 65536))
                del screen[:-65536]
            except BlockingIOError:
                time.sleep(0.02)
            except OSError:
                return

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    env = dict(os.environ, TERM="xterm-256color", COLUMNS="120", LINES="40")
    proc = subprocess.Popen(
        CLI + ["up", "--base-port", str(base)],
        cwd=ROOT,
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        start_new_session=True,
    )
    os.close(slave)
    try:
        # the dashboard is live once it shows what the vehicle's telemetry says (its controller)
        wait_until(
            lambda: b"passive" in screen, BRING_UP_S, what=f"the dashboard showing the vehicle: {processes(base)}"
        )
        dash = [pid for pid, cmd in processes(base) if " dashboard " in cmd]
        assert len(dash) == 1 and proc.poll() is None, processes(base)
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        gone_s = _children_gone_within(base, NO_ORPHANS_AFTER_S, t_kill)
        print(f"dashboard {dash} and children gone {gone_s:.2f} s after kill -9 of up")
    finally:
        done.set()
        _kill_leftovers(proc, base)
        os.close(master)
