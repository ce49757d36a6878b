"""Scaffolding shared by the real-time processes (vehicle, ground, netem, launcher).

I/O lives here and in the process modules; the control math stays in the pure
packages.  Time: every process of one system shares an *epoch* (Unix time of
t = 0, handed out by the launcher), so tick j happens at epoch + j·T_N in every
process; pacing uses the monotonic clock.
"""

from __future__ import annotations

import faulthandler
import json
import math
import os
import re
import signal
import sys
import threading
import time

import numpy as np

from .keys import SigningKeyError
from .mavendpoint import MavEndpoint
from .signing_setup import add_signing_flags, signing_from_args
from .supervision import add_parent_flag, watch_parent
from .transport import Keys, Node, add_transport_flags, held_endpoint, transport_from_args


class Clock:
    """Seconds since a shared epoch, on the monotonic clock."""

    def __init__(self, epoch_unix: float | None = None):
        now_unix = time.time()
        now_mono = time.monotonic()
        self.epoch_unix = now_unix if epoch_unix is None else float(epoch_unix)
        self.mono0 = now_mono - (now_unix - self.epoch_unix)

    def now(self) -> float:
        return time.monotonic() - self.mono0

    def mono_at(self, t: float) -> float:
        return self.mono0 + t

    def sleep_until(self, t: float, stop: threading.Event | None = None) -> float:
        """Sleep until clock time t (or until ``stop`` is set); return the lateness in seconds."""
        target = self.mono0 + t
        while True:
            remaining = target - time.monotonic()
            if remaining <= 0:
                return -remaining
            if stop is not None and stop.is_set():
                return 0.0
            time.sleep(min(remaining, 0.05))


class StopFlag:
    """SIGINT, SIGTERM or SIGHUP → a threading.Event the loops poll; a second signal exits at once.

    The three are one clean stop: Ctrl-C, ``kill``, a closed terminal (SIGHUP) and the
    kernel's parent-death signal (SIGTERM, see ``wavehil.shared.supervision``) all end a process
    the same way, summary written.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self):
        self.event = threading.Event()
        self.reason = ""
        self.signalled = False  # a signal (not just a stop request) has arrived

    def install(self) -> StopFlag:
        def handler(signum, _frame):
            if self.signalled:  # the second signal: the operator insists
                os._exit(128 + signum)
            self.signalled = True
            if not self.event.is_set():  # a stop already asked for (launcher gone) keeps its reason
                self.reason = signal.Signals(signum).name
                self.event.set()
            # should the process not be gone in 8 s, print every thread's stack (works without the GIL)
            faulthandler.dump_traceback_later(8.0, exit=False)

        for signum in self.SIGNALS:
            signal.signal(signum, handler)
        return self

    def is_set(self) -> bool:
        return self.event.is_set()

    def set(self, reason: str) -> None:
        self.reason = reason
        self.event.set()


class LatencyStats:
    """Fixed-bin histogram (10 µs bins up to 1 s) of non-negative durations in seconds."""

    def __init__(self, bin_s: float = 1e-5, max_s: float = 1.0):
        self.bin_s = bin_s
        self.counts = np.zeros(int(max_s / bin_s) + 1, dtype=np.int64)
        self.n = 0
        self.total = 0.0
        self.maximum = 0.0
        self.top = 0  # the highest bin used: quantiles sum only up to it

    def add(self, value_s: float) -> None:
        if not math.isfinite(value_s):
            return
        value_s = max(value_s, 0.0)
        idx = min(int(value_s / self.bin_s), self.counts.shape[0] - 1)
        self.counts[idx] += 1
        self.n += 1
        self.total += value_s
        if value_s > self.maximum:
            self.maximum = value_s
        if idx > self.top:
            self.top = idx

    def quantile(self, q: float) -> float:
        """The upper edge of the bin holding the ``q`` quantile.

        Sums the bins up to the highest one used, not all 100 001: the vehicle asks for its p99 in
        every telemetry frame, and a cumulative sum over the whole histogram cost it 0.3-1 ms per
        tick on a loaded machine (the steps after the tick were late by as much)."""
        if self.n == 0:
            return float("nan")
        target = q * self.n
        cum = np.cumsum(self.counts[: self.top + 1])
        idx = int(np.searchsorted(cum, target, side="left"))
        return (idx + 1) * self.bin_s  # upper edge of the bin: never optimistic

    def summary_ms(self) -> dict:
        def ms(x):
            return None if not math.isfinite(x) else round(x * 1e3, 4)

        return {
            "count": self.n,
            "p50_ms": ms(self.quantile(0.5)),
            "p99_ms": ms(self.quantile(0.99)),
            "max_ms": ms(self.maximum) if self.n else None,
            "mean_ms": ms(self.total / self.n) if self.n else None,
        }


def write_json(path: str | None, data: dict) -> None:
    """Write atomically (tmp + rename) so a reader never sees half a file."""
    if not path:
        return
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=2, default=_jsonable)
        fh.write("\n")
    os.replace(tmp, path)


def _jsonable(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def log(role: str, message: str) -> None:
    sys.stderr.write(f"[{role}] {message}\n")
    sys.stderr.flush()


def wait_for_start(node, stop: StopFlag, signing=None, timeout_s: float = 120.0) -> float | None:
    """Block until the launcher publishes the shared epoch on ``<base>/start``.

    The epoch travels as a SYSTEM_TIME message (time_unix_usec = epoch), signed
    like every control message when ``signing`` (a SigningSetup) is on: a forged
    start would shift every network tick of the process.
    Returns the epoch (Unix seconds) or None if stopped / timed out.
    """
    verifier = signing.verifier() if signing is not None else None
    endpoint = MavEndpoint(system_id=node.keys.vehicle_id, component_id=250, verifier=verifier)
    node.subscribe(f"{node.keys.base}/start", "start")
    # built and listening for the epoch: only now may the launcher choose t = 0 (a vehicle still
    # loading its compiled kernels on a loaded machine would otherwise start seconds late)
    node.announce(f"{node.role}.ready")
    deadline = time.monotonic() + timeout_s
    pending = []
    while not stop.is_set() and time.monotonic() < deadline:
        try:
            item = node.inbox.get(timeout=0.1)
        except Exception:
            continue
        if item.tag == "start":
            for msg in endpoint.parse(item.payload):
                if msg.get_type() == "SYSTEM_TIME" and msg.time_unix_usec > 0:
                    return msg.time_unix_usec / 1e6
            continue
        pending.append(item)
    for item in pending:
        node.inbox.put(item)
    return None


def cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


#: Nice value of the loop processes (vehicle, ground, shim) and of every thread they start, where
#: real-time scheduling is not allowed.
LOOP_NICE = -5
#: SCHED_RR priority of every thread of the loop processes (below the loop threads' SCHED_FIFO)
PROCESS_RR_PRIORITY = 1


def raise_process_priority() -> str:
    """Best effort (needs root / CAP_SYS_NICE), called before the process starts any other thread:
    SCHED_RR at :data:`PROCESS_RR_PRIORITY` for the calling thread, and nice −5 as the fallback.

    Linux keeps the policy and the nice value per thread and a new thread inherits its creator's, so
    every thread made afterwards has them too: Zenoh's network threads and the Python callback
    thread through which every delivered frame passes.  At nice −5 alone a CPU hog still held that
    path past the half period of headroom (wave packets a tick late, failsafes engaged on clean
    links); real-time, it kept every packet on time at the same CPU (measured in
    docs/architecture.md, "The delivery path under load").  These threads sleep until a frame or a
    tick is due, so the policy removes the hog's delay and cannot starve the machine (the kernel's
    real-time throttling keeps 5 % for everything else anyway).
    Returns ``"SCHED_RR"``, ``"nice -5"`` or ``"normal"``.
    """
    try:
        os.setpriority(os.PRIO_PROCESS, 0, LOOP_NICE)  # on Linux: this thread, inherited by later ones
        got = f"nice {LOOP_NICE}"
    except (AttributeError, PermissionError, OSError):
        got = "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(PROCESS_RR_PRIORITY))
        return "SCHED_RR"
    except (AttributeError, PermissionError, OSError):
        return got


#: SCHED_FIFO priorities of the loop threads: the vehicle's 1 kHz step preempts the ground's T_N tick
FIFO_PRIORITY = {"vehicle": 10, "ground": 5}


def raise_priority(role: str, fifo: bool = True) -> str:
    """Best effort: run the calling (loop) thread under SCHED_FIFO (needs root/CAP_SYS_NICE),
    at the role's :data:`FIFO_PRIORITY`.

    The vehicle's 1 kHz loop and the ground's T_N tick sleep most of each period, so a real-time
    priority only removes scheduling jitter; it cannot starve the machine.  Returns the loop
    thread's resulting priority.
    """
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY.get(role, 10)))
            return "SCHED_FIFO"
        except (AttributeError, PermissionError, OSError):
            pass
    return f"nice {nice}" if nice else "normal"


def add_process_flags(parser) -> None:
    """Flags every real-time process takes: run length, shared clock, summary file, transport."""
    parser.add_argument(
        "--duration", type=float, default=None, help="stop after this many seconds (default: until signalled)"
    )
    parser.add_argument("--epoch", type=float, default=None, help="shared Unix time of t = 0 (default: now)")
    parser.add_argument("--wait-start", action="store_true", help="wait for the launcher's start message")
    parser.add_argument("--summary-file", metavar="FILE", help="write counters as JSON here on exit")
    parser.add_argument(
        "--deliveries-file",
        metavar="FILE",
        help="write the tick at which each wave packet was taken in, as CSV (seq,tick), on exit "
        "(vehicle and ground; wavehil up --out does this for `wavehil sim --deliveries-from`)",
    )
    add_parent_flag(parser)
    add_transport_flags(parser)
    add_signing_flags(parser)


def resolve_signing(role: str, args) -> bool:
    """Resolve the signing key into ``args.signing_setup``; False (after saying why) when it cannot be."""
    try:
        args.signing_setup = signing_from_args(args)
    except SigningKeyError as exc:  # MissingKeyError included: the message says how to make one
        log(role, f"error: {exc}")
        return False
    log(role, args.signing_setup.describe())
    return True


def open_node(role: str, keys, transport, stop: StopFlag):
    """Open the process's Zenoh session without losing Ctrl-C.

    ``zenoh.open`` runs in native code that a Python signal handler cannot interrupt,
    so it runs on a helper thread while this one waits on ``stop``.  Returns the
    :class:`~wavehil.shared.transport.Node`, or None (after saying why) when the session could
    not be opened or a stop was asked for first.
    """
    result: dict = {}

    def opener():
        try:
            result["node"] = Node(role, keys, transport)
        except Exception as exc:  # zenoh.ZError: port in use, bad endpoint, router unreachable
            result["error"] = exc

    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(0.05)
        if stop.is_set() and thread.is_alive():
            log(role, f"stopped ({stop.reason}) while the Zenoh session was opening")
            return None
    if "error" in result:
        log(role, f"error: {zenoh_error_text(result['error'])}")
        return None
    return result["node"]


def zenoh_error_text(exc: Exception) -> str:
    """Zenoh's error as one line: a held port is named plainly, the Rust source locations are cut."""
    text = str(exc)
    held = re.search(r"bound to ((?:tcp|udp)/[^:\s]+:\d+)\S*: .*Address already in use", text)
    if held:
        return f"{held.group(1)} is in use by another program"
    return "cannot open the Zenoh session: " + re.sub(r" at /\S+", "", text).strip()


def serve(role: str, args, build, realtime: bool = False, fifo: bool = True, nice: bool = False) -> int:
    """The life of one process: open the session, build, wait for t = 0, run, summarise, close.

    ``build(node, clock)`` returns an object with ``run(stop, duration_s)``,
    ``summary() -> dict``, a settable ``clock`` and ``started(priority: str)``
    (called once its loop is about to run).  The object is built *before* the
    start message arrives, so imports and compiled-kernel loading never delay t = 0.

    ``realtime``: SCHED_RR (else nice −5) for the whole process (every thread,
    :func:`raise_process_priority`), SCHED_FIFO for the loop thread (``fifo``) and a short GIL switch
    interval; ``nice`` alone: only the whole process's.

    Started by ``wavehil up`` (``--parent-pid``), the process stops when the launcher
    dies (``wavehil.shared.supervision``).  A listen port held by another program is reported
    as one line before Zenoh is asked (exit 2).  Should the session not close, the
    process still ends once its summary is written.
    """
    if realtime or nice:
        raise_process_priority()  # first, so that every thread made from here on inherits it
    stop = StopFlag().install()

    def launcher_gone(reason: str) -> None:
        log(role, f"stopping: {reason}")
        stop.set(reason)

    watch_parent(getattr(args, "parent_pid", None), launcher_gone)
    if not resolve_signing(role, args):
        return 2
    keys = Keys(args.vehicle_id)
    transport = transport_from_args(args, role)
    held = held_endpoint(transport.listen)
    if held:
        log(role, f"error: {held} is in use by another program")
        return 2
    cpu0, wall0 = cpu_seconds(), time.monotonic()
    node = open_node(role, keys, transport, stop)
    if node is None:
        if stop.is_set():
            sys.stderr.flush()
            os._exit(1)  # the half-opened session's threads would hold the interpreter's exit
        return 2
    with node:
        status = _serve_open(role, args, build, node, stop, realtime, fifo, cpu0, wall0)
    if node.close_hung:
        sys.stderr.flush()
        os._exit(status)  # everything is written; a session that will not close must not keep us alive
    return status


def _serve_open(role, args, build, node, stop: StopFlag, realtime: bool, fifo: bool, cpu0: float, wall0: float) -> int:
    try:
        proc = build(node, Clock(args.epoch))
    except (ValueError, OverflowError) as exc:  # a flag the components refuse: say which, no traceback
        log(role, f"error: {exc}")
        return 2
    if args.wait_start:
        epoch = wait_for_start(node, stop, getattr(args, "signing_setup", None))
        if epoch is None:
            log(
                role,
                "stopped before the start message" if stop.is_set() else "no start message from the launcher; exiting",
            )
            return 0 if stop.is_set() else 1
        proc.clock = Clock(epoch)
    priority = "normal"
    if realtime:
        priority = raise_priority(role, fifo)
        # hand the GIL back from Zenoh's callback threads within 0.25 ms, not the default 5 ms
        sys.setswitchinterval(0.00025)
    node.announce(f"{role}.running")
    proc.started(priority)
    proc.run(stop, args.duration)
    summary = proc.summary()
    summary["cpu_share"] = (cpu_seconds() - cpu0) / max(time.monotonic() - wall0, 1e-9)
    summary["liveliness_reannounced"] = node.reannounced
    if stop.reason:
        summary["stopped_by"] = stop.reason
    write_json(args.summary_file, summary)
    return 0


class DeliveryLog:
    """The tick at which each accepted wave packet was offered to this process's receiver.

    ``wavehil up --out DIR`` has the vehicle and the ground station write it
    (``--deliveries-file``); ``wavehil sim --deliveries-from DIR`` then offers every packet
    at exactly those ticks, so a real-time run (with the tick slips a loaded machine gives
    it) can be flown again in virtual time from the same deliveries.
    """

    LIMIT = 2_000_000  # ~11 h at T_N = 20 ms; beyond that the log says it was cut

    def __init__(self, path: str | None):
        self.path = path
        self.rows: list[tuple[int, int]] = []
        self.cut = False

    def add(self, seq: int, tick: int) -> None:
        if self.path is None:
            return
        if len(self.rows) < self.LIMIT:
            self.rows.append((seq, tick))
        else:
            self.cut = True

    def write(self) -> None:
        if self.path is None:
            return
        tmp = f"{self.path}.tmp{os.getpid()}"
        with open(tmp, "w") as fh:
            fh.write("seq,tick\n")
            fh.writelines(f"{seq},{tick}\n" for seq, tick in self.rows)
            if self.cut:
                fh.write("# cut at the row limit\n")
        os.replace(tmp, self.path)
