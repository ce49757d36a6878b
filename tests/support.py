"""Helpers for the tests (and benchmarks) that start real processes on loopback."""

from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

#: Where the test processes of this machine record which port blocks they hold.
PORT_LOCK_DIR = os.path.join(tempfile.gettempdir(), "wavehil-test-ports")
#: Port blocks are taken from here: below the kernel's ephemeral range (32768 and up on
#: Linux), so no outgoing connection of any program is ever given one of them.
PORT_RANGE = (10000, 32000)
BLOCK = 10  # ports per block: router … launcher use base + 0 … base + 5
_held: list = []  # lock files of the blocks this process holds (released when it exits)


def _ephemeral_low() -> int:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _block_free(base: int) -> bool:
    for port in range(base, base + BLOCK):
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_base_port(start: int | None = None, blocks: int = 1) -> int:
    """A block of ten loopback ports (base … base + 9) that this test process owns; with ``blocks``,
    that many consecutive blocks (base … base + 10·blocks − 1: a fleet of that many vehicles).

    No bind-and-release race with other test runs: a block is claimed by an exclusive
    ``flock`` on ``PORT_LOCK_DIR/<base>.lock``, held until this process exits, and only
    then checked to be free of foreign listeners.  The blocks lie below the ephemeral
    port range, so no program's outgoing connection lands on one.  Every call returns a
    new block; ``start`` (optional) is where the search begins.
    """
    os.makedirs(PORT_LOCK_DIR, exist_ok=True)
    low, high = PORT_RANGE
    high = min(high, _ephemeral_low() - BLOCK * blocks)
    first = low if start is None else max(low, min(int(start), high))
    first -= (first - low) % BLOCK
    span = (high - low) // BLOCK
    offset = ((first - low) // BLOCK + (os.getpid() % 64) * 7) % span  # parallel runs start apart
    for i in range(span):
        base = low + ((offset + i) % span) * BLOCK
        locks = []
        for b in range(base, base + BLOCK * blocks, BLOCK):
            fh = open(os.path.join(PORT_LOCK_DIR, f"{b}.lock"), "w")
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.close()
                break
            locks.append(fh)
        if len(locks) == blocks and all(_block_free(fh_base) for fh_base in range(base, base + BLOCK * blocks, BLOCK)):
            _held.extend(locks)
            return base
        for fh in locks:
            fh.close()
    raise RuntimeError(f"no free {blocks} block(s) of {BLOCK} loopback ports in {low}..{high}")


def free_port() -> int:
    """One loopback port this test process owns (the first of a fresh block)."""
    return free_base_port()


def processes(base_port: int) -> list[tuple[int, str]]:
    """(pid, command line) of live (non-zombie) processes started with ``--base-port base_port``."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{pid}/stat") as fh:
                state = fh.read().split(")")[-1].split()[0]
        except OSError:
            continue
        if state != "Z" and f"--base-port {base_port} " in cmd + " ":
            found.append((int(pid), cmd))
    return found


def leftover(base_port: int) -> list[str]:
    """Command lines of live (non-zombie) processes started with ``--base-port base_port``."""
    return [cmd for _, cmd in processes(base_port)]


def wait_until(predicate, timeout_s: float, poll_s: float = 0.05, what: str = "condition"):
    """Poll ``predicate`` until it returns something truthy (returned) or ``timeout_s`` passes
    (AssertionError naming ``what`` and the last value seen)."""
    import time

    deadline = time.monotonic() + timeout_s
    value = predicate()
    while not value and time.monotonic() < deadline:
        time.sleep(poll_s)
        value = predicate()
    assert value, f"{what}: not within {timeout_s:g} s (last seen: {value!r})"
    return value


# --------------------------------------------------------------------------- Dask
def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def dask_cluster_processes(port: int) -> list[str]:
    """Command lines of live processes of the test cluster on ``port`` (scheduler or workers)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid() or not _alive(int(pid)):
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "distributed.cli.dask_" in cmd and (f"127.0.0.1:{port} " in cmd + " " or f"--port {port} " in cmd + " "):
            found.append(cmd)
    return found


class LocalDaskCluster:
    """A Dask scheduler and ``nworkers`` worker processes (one thread each, no nanny) on loopback.

    Started as ``python -m distributed.cli.dask_scheduler`` / ``…dask_worker`` (what the ``dask
    scheduler`` / ``dask worker`` commands run), each in its own session, on ports of one
    :func:`free_base_port` block (scheduler ``base``, workers ``base + 1`` …); logs in
    ``workdir``.  :meth:`wait_for_workers` waits on registration, :meth:`stop` ends them all.
    """

    def __init__(self, workdir: str, nworkers: int = 2):
        base = free_base_port()
        self.port = base
        self.address = f"tcp://127.0.0.1:{base}"
        self.procs: list[subprocess.Popen] = []
        self.logs = []
        py = sys.executable
        self._start(
            "scheduler",
            [py, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(base), "--no-dashboard"],
            workdir,
        )
        self.workers = []
        for i in range(nworkers):
            self.workers.append(
                self._start(
                    f"worker{i}",
                    [
                        py,
                        "-m",
                        "distributed.cli.dask_worker",
                        self.address,
                        "--host",
                        "127.0.0.1",
                        "--worker-port",
                        str(base + 1 + i),
                        "--nthreads",
                        "1",
                        "--no-nanny",
                        "--no-dashboard",
                        "--name",
                        f"wavehil-test-{i}",
                        "--local-directory",
                        os.path.join(workdir, f"worker{i}"),
                    ],
                    workdir,
                )
            )

    def _start(self, name, cmd, workdir):
        log = open(os.path.join(workdir, f"{name}.log"), "w")
        self.logs.append((name, log))
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
        self.procs.append(proc)
        return proc

    def wait_for_workers(self, n: int, timeout_s: float) -> float:
        """Wait until the scheduler has ``n`` workers (a Client asks it); return the seconds it took."""
        from distributed import Client

        t0 = time.monotonic()
        # the scheduler may not listen yet: Client retries its connect until its timeout
        client = Client(self.address, timeout=timeout_s, set_as_default=False)
        try:
            if n > 0:  # n = 0: the scheduler answers
                client.wait_for_workers(n, timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
            workers = client.scheduler_info(n_workers=-1)["workers"]
            assert len(workers) == n, workers
        finally:
            client.close()
        return time.monotonic() - t0

    def log_text(self) -> str:
        out = []
        for name, fh in self.logs:
            fh.flush()
            with open(fh.name) as r:
                out.append(f"--- {name}\n" + "".join(r.readlines()[-15:]))
        return "\n".join(out)

    def stop(self):
        """Workers first (a worker whose scheduler is gone first waits on it before it exits), then the
        scheduler; SIGTERM, SIGKILL what is still there after 15 s."""
        for group in (self.procs[1:], self.procs[:1]):
            for proc in group:
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGTERM)
            deadline = time.monotonic() + 15
            for proc in group:
                try:
                    proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=10)
        for _, fh in self.logs:
            fh.close()


#: The signing key every test process uses (tests/conftest.py puts it in WAVEHIL_SIGNING_KEY).
TEST_SIGNING_KEY = bytes.fromhex("5761766548494c2074657374206b6579206f6e6c79202d206e6f742073656372")


def signing_for_tests():
    """The :class:`~wavehil.shared.signing_setup.SigningSetup` of the test key, as the processes resolve it."""
    from wavehil.shared.signing_setup import STREAM_REORDER_WINDOW, SigningSetup

    return SigningSetup(TEST_SIGNING_KEY, reorder_window=STREAM_REORDER_WINDOW)


def signed_endpoint(system_id: int = 254, component_id: int = 1, verify: bool = True):
    """A MavEndpoint of the test process itself (link id ``tools``): signs with the test key and
    verifies what it parses, as every process of the system does."""
    return signing_for_tests().endpoint("tools", system_id, component_id, verify=verify)


def signed_codec(system_id: int = 1, component_id: int = 1):
    """A wave codec signing and verifying with the test key (link id ``tools``)."""
    return signing_for_tests().wave_codec("tools", 4, system_id, component_id)
