"""``.tlog`` recording and replay of the Zenoh traffic of one vehicle.

File format (the QGroundControl / MAVProxy telemetry log that pymavlink reads):
a sequence of records, each an 8-byte **big-endian** uint64 timestamp in µs since
the Unix epoch followed by one raw MAVLink frame (big-endian because pymavlink's
``mavutil.mavlogfile``, the de-facto reader, unpacks it as ``'>Q'``).  Every
Zenoh payload of the project is exactly one MAVLink 2 frame, so one sample is
one record (a payload holding several concatenated frames gives one record per
frame, all with the sample's arrival time).

Key index (``<file>.keys``, written beside the log): the MAVLink frames of
``wave/up/raw`` and ``wave/up/delivered`` are byte-identical (the shim forwards
the payload), so the log alone cannot say on which key a frame travelled.  The
index is a small text file with one line per record, in record order::

    #wavehil-tlog-keys 1
    =0 wave/up/raw          <- defines code 0 (key relative to wavehil/<v>/)
    0                       <- record 0 came on code 0
    =1 telemetry
    1
    0

pymavlink and other tlog readers never look at it; :func:`iter_records` and
:func:`replay` use it when it is there.

Pieces
------
:class:`TlogRecorder`
    ``record(frame, t_unix, key=None)`` appends records; counts per
    (key, message type); timestamps are forced non-decreasing (a later
    record never carries an earlier time: such an arrival is clamped to the
    previous one and counted in ``clamped``).  Payloads that are not whole
    MAVLink 2 frames (garbage, truncated frames, a corrupted length byte) are
    *not* written - a reader relies on each frame's length byte to find the
    next record - and are counted in ``unframed`` per key.  Frames that frame
    correctly but fail their CRC (netem's ``--corrupt``) are written as they
    arrived; readers report them as bad data.
:func:`attach` / :class:`TlogTap`
    Zenoh side: subscribes ``wavehil/<v>/**`` (wave raw/delivered, setpoint,
    telemetry, ground, netem stats/control, events, mode, start) through the
    owner's :class:`~wavehil.shared.transport.Node` session.  Its Zenoh callback only
    stamps the arrival (monotonic clock) and enqueues on the tap's *own* queue
    (never ``node.inbox``, which the owner's loop drains for its own keys);
    the queue is written either by the tap's own thread (``thread=True``, the
    default: it only reads that queue and writes the file, it never calls
    Zenoh) or by the owner calling :meth:`TlogTap.pump`.
:func:`read_tlog`, :func:`iter_records`
    Read a log with the project dialect module
    :mod:`wavehil.shared.mavlink.wavehil_v20` directly (no ``MAVLINK_DIALECT``).
:func:`replay`
    Re-emit the records with their original timing (scaled by ``speed``)
    to a callable, e.g. :func:`zenoh_publisher` for the dashboard.
``python -m wavehil.app.tlog dump FILE [mavlogdump options]``
    pymavlink's own ``mavlogdump.py`` with the project dialect registered
    in-process (see :func:`register_dialect`); nothing is written to
    site-packages.  ``python -m wavehil.app.tlog stats FILE`` prints the counts.
"""

from __future__ import annotations

import argparse
import json
import mmap
import os
import queue
import runpy
import struct
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymavlink.dialects.v20 as v20pkg

from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.mavlink import wavehil_v20 as mav
from wavehil.shared.runtime import StopFlag, log
from wavehil.shared.signing import LINK_IDS, UncheckedSignatures, resign
from wavehil.shared.signing_setup import add_signing_flags, signing_from_args
from wavehil.shared.transport import Keys, Node, add_transport_flags, transport_from_args

from .flags import CliError
from .recorder import Recorder, summary_from_rows

__all__ = [
    "INDEX_SUFFIX",
    "REPLAY_SAFE_KEYS",
    "TlogFormatError",
    "TlogRecord",
    "TlogRecorder",
    "TlogTap",
    "attach",
    "frame_type",
    "iter_records",
    "mavlogdump",
    "read_index",
    "read_tlog",
    "register",
    "register_dialect",
    "replay",
    "split_frames",
    "tlog_counts",
    "zenoh_publisher",
]

INDEX_SUFFIX = ".keys"
_INDEX_MAGIC = "#wavehil-tlog-keys 1"
_TS = struct.Struct(">Q")
_V2 = 0xFD
_V1 = 0xFE
_V2_HEADER = 10
_V1_HEADER = 6
_SIG_LEN = 13
_MAP = mav.mavlink_map

#: Keys :func:`zenoh_publisher` re-publishes by default: what a dashboard or
#: report consumes.  Wave, setpoint, mode and netem-control frames are left out
#: so a replay into a live system cannot steer it.
REPLAY_SAFE_KEYS: tuple[str, ...] = ("telemetry", "ground", "netem/stats", "events")


class TlogFormatError(ValueError):
    """The file is not a sequence of (timestamp, MAVLink frame) records."""


# --------------------------------------------------------------------------- framing
def _frame_len(data, i: int) -> int | None:
    """Length of the MAVLink frame starting at ``data[i]``, or None if no frame can start there."""
    n = len(data) - i
    if n < 3:
        return None
    magic = data[i]
    if magic == _V2:
        total = _V2_HEADER + data[i + 1] + 2 + (_SIG_LEN if data[i + 2] & 1 else 0)
    elif magic == _V1:
        total = _V1_HEADER + data[i + 1] + 2
    else:
        return None
    return total


def split_frames(payload) -> tuple[list[bytes], str | None]:
    """Split a payload into whole MAVLink 2 frames.

    Returns ``(frames, problem)``: ``problem`` is None when the payload is
    exactly a concatenation of MAVLink 2 frames (by their length bytes; CRCs
    are not checked), else one of ``"empty"``, ``"bad_magic"`` (not starting
    with 0xFD, MAVLink 1 included), ``"trailing_bytes"`` (junk after whole
    frames), ``"truncated"`` (shorter than the header's length) - and then
    ``frames`` is empty: a payload is recorded whole or not at all.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        return [], "bad_type"
    data = bytes(payload)
    if not data:
        return [], "empty"
    frames = []
    i = 0
    while i < len(data):
        if data[i] != _V2:
            return [], "bad_magic" if i == 0 else "trailing_bytes"
        total = _frame_len(data, i)
        if total is None or len(data) - i < _V2_HEADER + 2 or i + total > len(data):
            return [], "truncated"
        frames.append(data[i : i + total])
        i += total
    return frames, None


def frame_type(frame: bytes) -> str:
    """Message name of a MAVLink 2 frame from its header (``UNKNOWN_<id>`` if not in the dialect)."""
    if len(frame) < _V2_HEADER or frame[0] != _V2:
        return "BAD_DATA"
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    cls = _MAP.get(msgid)
    return cls.msgname if cls is not None else f"UNKNOWN_{msgid}"


# --------------------------------------------------------------------------- recorder
class TlogRecorder:
    """Append MAVLink frames with their arrival time to a ``.tlog`` file.

    Parameters
    ----------
    path : str
        The log file (truncated if it exists).
    index : bool
        Also write the key index ``path + ".keys"`` (see the module docstring).

    Attributes
    ----------
    counts : Counter
        Records written per ``(key, message type)`` (key ``None`` when
        ``record`` was called without one).
    unframed : Counter
        Payloads not written per ``(key, reason)`` (see :func:`split_frames`).
    clamped : int
        Records whose timestamp was raised to the previous record's (arrivals
        stamped on different Zenoh threads can be enqueued out of order by a
        few µs); ``max_clamp_us`` is the largest correction.

    Thread-safe (one lock); normally used from one thread.
    """

    def __init__(self, path: str, index: bool = True):
        self.path = os.fspath(path)
        self._fh = open(self.path, "wb")
        self._index = open(self.path + INDEX_SUFFIX, "w") if index else None
        if self._index is not None:
            self._index.write(_INDEX_MAGIC + "\n")
        self._codes: dict[str | None, int] = {}
        self._lock = threading.Lock()
        self.counts: Counter = Counter()
        self.unframed: Counter = Counter()
        self.records = 0
        self.bytes = 0
        self.clamped = 0
        self.max_clamp_us = 0
        self.first_us: int | None = None
        self.last_us: int | None = None
        self.closed = False

    def record(self, frame, t_unix: float, key: str | None = None) -> int:
        """Write ``frame`` (one or more whole MAVLink 2 frames) stamped ``t_unix``.

        Returns the number of records written (0 if the payload is not whole
        frames, or the recorder is closed).
        """
        frames, problem = split_frames(frame)
        with self._lock:
            if self.closed:
                return 0
            if problem is not None:
                self.unframed[(key, problem)] += 1
                return 0
            t_us = int(round(float(t_unix) * 1e6))
            if t_us < 0:
                t_us = 0
            if self.last_us is not None and t_us < self.last_us:
                self.clamped += 1
                self.max_clamp_us = max(self.max_clamp_us, self.last_us - t_us)
                t_us = self.last_us
            if self.first_us is None:
                self.first_us = t_us
            self.last_us = t_us
            head = _TS.pack(t_us)
            code = None
            if self._index is not None:
                code = self._codes.get(key)
                if code is None:
                    code = self._codes[key] = len(self._codes)
                    self._index.write(f"={code} {'' if key is None else key}\n")
            for f in frames:
                self._fh.write(head)
                self._fh.write(f)
                if code is not None:
                    self._index.write(f"{code}\n")
                self.counts[(key, frame_type(f))] += 1
                self.records += 1
                self.bytes += 8 + len(f)
            return len(frames)

    def flush(self) -> None:
        with self._lock:
            if not self.closed:
                self._fh.flush()
                if self._index is not None:
                    self._index.flush()

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._fh.close()
            if self._index is not None:
                self._index.close()

    def by_key(self) -> dict:
        """``{key: {message type: records}}`` (JSON-ready; key None -> ``""``)."""
        out: dict = {}
        for (key, kind), n in sorted(self.counts.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
            out.setdefault("" if key is None else key, {})[kind] = n
        return out

    def summary(self) -> dict:
        """Counters for a run summary (JSON-ready)."""
        unframed: dict = {}
        for (key, reason), n in self.unframed.items():
            unframed.setdefault("" if key is None else key, {})[reason] = n
        return {
            "path": self.path,
            "records": self.records,
            "bytes": self.bytes,
            "by_key": self.by_key(),
            "unframed": unframed,
            "clamped": self.clamped,
            "max_clamp_us": self.max_clamp_us,
            "span_s": (self.last_us - self.first_us) / 1e6 if self.records else 0.0,
        }

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# --------------------------------------------------------------------------- Zenoh tap
class TlogTap:
    """Record every sample under ``wavehil/<v>/**`` (or ``keys``) into a :class:`TlogRecorder`.

    Parameters
    ----------
    node : wavehil.shared.transport.Node
        Its session is used to declare the tap's own subscriber(s).
    recorder : TlogRecorder or str
        A recorder, or a path (then the tap owns the recorder and closes it).
    keys : iterable of str, optional
        Key expressions; default ``[node.keys.base + "/**"]``.  Recorded keys
        are stored relative to ``node.keys.base`` (``wave/up/raw``,
        ``telemetry``...); keys outside it are stored in full.
    thread : bool
        True (default): a writer thread drains the queue.  False: the owner
        calls :meth:`pump` from its loop (e.g. every iteration).

    Close with :meth:`close` (before ``node.close()``): it undeclares the
    subscriber, writes what is queued and closes the file if owned.
    """

    def __init__(self, node, recorder, keys: Iterable[str] | None = None, thread: bool = True):
        self.recorder = recorder if isinstance(recorder, TlogRecorder) else TlogRecorder(recorder)
        self._own_recorder = not isinstance(recorder, TlogRecorder)
        self.base = node.keys.base
        self._prefix = self.base + "/"
        self._queue: queue.Queue = queue.Queue()  # see wavehil.shared.transport.Node.inbox
        # one fixed offset maps the callback's monotonic stamps to Unix time, so
        # spacing between records is not disturbed by wall-clock steps during a run
        self.unix_offset = time.time() - time.monotonic()
        self.received = 0
        self._stop = threading.Event()
        self._closed = False
        self._subs = []
        self._last_arrival = [time.monotonic()]
        q = self._queue
        monotonic = time.monotonic
        last = self._last_arrival

        def on_sample(sample):  # Zenoh thread: stamp and enqueue, nothing else
            t = monotonic()
            last[0] = t
            q.put((t, str(sample.key_expr), sample.payload.to_bytes()))

        for key in list(keys) if keys is not None else [self.base + "/**"]:
            self._subs.append(node.session.declare_subscriber(key, on_sample))
        self._thread = None
        if thread:
            self._thread = threading.Thread(target=self._run, name="tlog-writer", daemon=True)
            self._thread.start()

    def _tag(self, key: str) -> str:
        return key[len(self._prefix) :] if key.startswith(self._prefix) else key

    def _write(self, batch: list) -> None:
        batch.sort(key=lambda item: item[0])  # stable: same-stamp items keep arrival order
        rec = self.recorder
        off = self.unix_offset
        for t_mono, key, payload in batch:
            rec.record(payload, t_mono + off, self._tag(key))
        self.received += len(batch)

    def _drain(self) -> list:
        out = []
        q = self._queue
        while True:
            try:
                out.append(q.get_nowait())
            except queue.Empty:
                return out

    def pump(self) -> int:
        """Write every queued sample; returns how many (owner-loop mode)."""
        batch = self._drain()
        if batch:
            self._write(batch)
        return len(batch)

    def _run(self) -> None:
        last_flush = time.monotonic()
        while not self._stop.is_set():
            try:
                first = self._queue.get(timeout=0.1)
            except queue.Empty:
                first = None
            batch = ([first] if first is not None else []) + self._drain()
            if batch:
                self._write(batch)
            if time.monotonic() - last_flush > 0.5:
                self.recorder.flush()
                last_flush = time.monotonic()

    def wait_idle(self, quiet_s: float = 0.2, timeout_s: float = 2.0) -> bool:
        """Block until no sample has arrived for ``quiet_s`` (True) or ``timeout_s`` passed (False).

        For the end of a run: after the children have exited, their last
        frames may still be between the sockets and the queue; call this
        before :meth:`close` so they are recorded.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            idle = now - self._last_arrival[0]
            if idle >= quiet_s:
                return True
            if now >= deadline:
                return False
            time.sleep(min(quiet_s - idle, deadline - now, 0.05))

    def summary(self) -> dict:
        out = self.recorder.summary()
        out["samples"] = self.received
        return out

    def close(self) -> dict:
        """Undeclare, write what is queued, stop the thread, close an owned file; returns :meth:`summary`."""
        if not self._closed:
            self._closed = True
            for sub in self._subs:
                try:
                    sub.undeclare()
                except Exception:  # session already closed: the subscriber is gone with it
                    pass
            self._stop.set()
            if self._thread is not None:
                self._thread.join(timeout=5.0)
            self.pump()
            self.recorder.flush()
            if self._own_recorder:
                self.recorder.close()
        return self.summary()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def attach(node, recorder, keys: Iterable[str] | None = None, thread: bool = True) -> TlogTap:
    """Start recording ``node``'s vehicle traffic; see :class:`TlogTap`.

    >>> tap = attach(node, os.path.join(run_dir, "run.tlog"))   # doctest: +SKIP
    >>> ...; summary["tlog"] = tap.close()                     # doctest: +SKIP
    """
    return TlogTap(node, recorder, keys, thread)


# --------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class TlogRecord:
    """One record: arrival time (Unix s), raw frame, key (from the index, else None),
    decoded message (None if the frame does not decode: bad CRC, unknown id, MAVLink 1)."""

    t_unix: float
    frame: bytes
    key: str | None
    msg: Any

    @property
    def type(self) -> str:
        return self.msg.get_type() if self.msg is not None else "BAD_DATA"


def read_index(path: str) -> list[str | None] | None:
    """Keys of the records of ``path`` from ``path + ".keys"`` (None if there is no index)."""
    ipath = os.fspath(path) + INDEX_SUFFIX
    if not os.path.exists(ipath):
        return None
    names: dict[int, str | None] = {}
    out: list[str | None] = []
    with open(ipath) as fh:
        for lineno, line in enumerate(fh, 1):
            line = line.rstrip("\n")
            if not line or line.startswith("#"):
                continue
            if line.startswith("="):
                code, _, key = line[1:].partition(" ")
                names[int(code)] = key or None
                continue
            try:
                out.append(names[int(line)])
            except (KeyError, ValueError):
                raise TlogFormatError(f"{ipath}:{lineno}: bad index line {line!r}") from None
    return out


def iter_records(path: str, decode: bool = True, keys: bool = True) -> Iterator[TlogRecord]:
    """Iterate the records of a ``.tlog`` file.

    Frames are found by their own length bytes (MAVLink 2, also MAVLink 1 and
    signed frames, as pymavlink writes them); decoding uses the project
    dialect module directly with the CRC always checked (signed frames
    decode, their signature unchecked; MAVLink 1 frames do not).
    A cut-off last record (writer killed) ends the iteration quietly.

    Raises
    ------
    TlogFormatError
        If a record does not start with a MAVLink magic byte.
    """
    decoder = mav.MAVLink(None, srcSystem=0, srcComponent=0)
    index = read_index(path) if keys else None
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        data = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    try:
        i = 0
        k = 0
        n = len(data)
        while i + 8 + 3 <= n:
            (t_us,) = _TS.unpack_from(data, i)
            total = _frame_len(data, i + 8)
            if total is None:
                raise TlogFormatError(f"{path}: record {k} at byte {i} does not hold a MAVLink frame")
            if i + 8 + total > n:
                break  # the writer was stopped inside this record
            frame = bytes(data[i + 8 : i + 8 + total])
            msg = _decode(frame, decoder) if decode else None
            if msg is not None:
                msg._timestamp = t_us / 1e6
            key = index[k] if index is not None and k < len(index) else None
            yield TlogRecord(t_us / 1e6, frame, key, msg)
            i += 8 + total
            k += 1
    finally:
        if size:
            data.close()


def _decode(frame: bytes, decoder):
    """Decode one MAVLink 2 frame with the project dialect, CRC always checked; None if it does not decode.

    Signed frames decode too (their signature is not checked: offline there
    is no key, and a log holds the same signed frame twice, raw and
    delivered, which a verifier would call a replay).
    """
    if len(frame) < _V2_HEADER + 2 or frame[0] != _V2 or frame[2] & ~1:
        return None
    end = _V2_HEADER + frame[1]
    if len(frame) != end + 2 + (_SIG_LEN if frame[2] & 1 else 0):
        return None
    cls = _MAP.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    if cls is None:
        return None
    (crc,) = struct.unpack_from("<H", frame, end)
    if mav.x25crc(frame[1:end] + bytes((cls.crc_extra,))).crc != crc:
        return None
    try:
        return decoder.decode(bytearray(frame))
    except Exception:  # pymavlink found the payload unpackable: bad data
        return None


def read_tlog(path: str) -> Iterator[tuple[float, Any]]:
    """``(t_unix, msg)`` for every record that decodes with the project dialect."""
    for rec in iter_records(path, keys=False):
        if rec.msg is not None:
            yield rec.t_unix, rec.msg


def tlog_counts(path: str) -> dict:
    """``{key: {type: n}}`` of a log (key ``""`` without an index); bad frames are ``BAD_DATA``."""
    out: dict = {}
    for rec in iter_records(path):
        per = out.setdefault(rec.key or "", {})
        per[rec.type] = per.get(rec.type, 0) + 1
    return out


# --------------------------------------------------------------------------- replay
def replay(
    path: str,
    speed: float = 1.0,
    publish: Callable[[TlogRecord], Any] = None,
    *,
    keys: Iterable[str] | None = None,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], Any] = time.sleep,
) -> dict:
    """Re-emit the records of ``path`` to ``publish(record)`` with their original spacing.

    Parameters
    ----------
    speed : float
        Time scale: 1 real time, 2 twice as fast; ``0`` or ``inf`` = no waiting.
    publish : callable
        Called with each :class:`TlogRecord` (``record.frame`` are the raw
        bytes, ``record.key`` the original key if the log has an index,
        ``record.msg`` the decoded message) from the calling thread.
    keys : iterable of str, optional
        Only records on these keys (needs the index).
    stop : threading.Event, optional
        Set it to end the replay early.
    clock, sleep : callables
        Monotonic seconds and a sleep (tests pass fakes).

    Returns
    -------
    dict
        ``records`` emitted, ``wall_s``, and the emission lateness against the
        schedule: ``late_max_ms``, ``late_p99_ms``.

    The first emitted record is the time origin: record r is emitted at
    ``start + (t_r - t_0) / speed`` on ``clock`` (an absolute schedule: a
    stall of the replaying thread delays the records due during it, never
    the ones after); sleeping is in slices of at most 50 ms so ``stop`` is
    honoured.
    """
    if publish is None:
        raise TypeError("replay needs a publish callable")
    if not (speed == speed and speed >= 0):
        raise ValueError(f"speed must be >= 0, got {speed!r}")
    wanted = set(keys) if keys is not None else None
    fast = speed == 0 or speed == float("inf")
    late = []
    t0 = start = None
    count = 0
    for rec in iter_records(path):
        if wanted is not None and rec.key not in wanted:
            continue
        if stop is not None and stop.is_set():
            break
        if t0 is None:
            t0, start = rec.t_unix, clock()
        if not fast:
            due = start + (rec.t_unix - t0) / speed
            while True:
                remaining = due - clock()
                if remaining <= 0 or (stop is not None and stop.is_set()):
                    break
                sleep(min(remaining, 0.05))
            late.append(clock() - due)
        publish(rec)
        count += 1
    late.sort()
    return {
        "records": count,
        "wall_s": clock() - start if start is not None else 0.0,
        "late_max_ms": late[-1] * 1e3 if late else 0.0,
        "late_p99_ms": late[min(len(late) - 1, int(0.99 * len(late)))] * 1e3 if late else 0.0,
    }


def zenoh_publisher(
    node, keys: Iterable[str] = REPLAY_SAFE_KEYS, base: str | None = None, reliable: bool = True, signer=None
):
    """A ``publish`` callable for :func:`replay` that puts each frame back on Zenoh.

    Records are published on ``<base>/<record key>`` (``base`` defaults to
    ``node.keys.base``; replay under another vehicle id to keep a live system
    apart).  Only ``keys`` are re-published (default :data:`REPLAY_SAFE_KEYS`:
    telemetry, ground status, netem stats, events); records without a key
    are skipped.  ``reliable`` publishers block instead of dropping when a
    fast replay outruns the link (``Node.publisher(realtime=True)``).  Call
    it from the replaying thread, never from a Zenoh callback.  Every frame
    goes out with its recorded signature replaced: signed afresh by
    ``signer`` (a :class:`wavehil.shared.signing.Signer`), or unsigned without one —
    a recorded signature is stale, and a replay, to any live verifier.
    """
    base = base or node.keys.base
    allowed = set(keys)
    pubs: dict = {}

    def publish(rec: TlogRecord) -> None:
        if rec.key is None or rec.key not in allowed:
            return
        pub = pubs.get(rec.key)
        if pub is None:
            pub = pubs[rec.key] = node.publisher(f"{base}/{rec.key}", realtime=reliable, block=reliable)
        try:
            frame = resign(rec.frame, signer)
        except ValueError:  # not one MAVLink 2 frame of the dialect: sent as recorded
            frame = rec.frame
        pub.put(frame)

    return publish


# --------------------------------------------------------------------------- mavlogdump
def register_dialect(name: str = "wavehil") -> None:
    """Make ``mavutil.mavlink_connection(..., dialect=name)`` use the project module.

    Registers :mod:`wavehil.shared.mavlink.wavehil_v20` as
    ``pymavlink.dialects.v20.<name>`` in ``sys.modules`` *and* as an attribute
    of the package (mavutil's ``set_dialect`` needs both), in this process
    only: nothing is generated into or copied to site-packages.  Sets
    ``MAVLINK20=1`` (mavutil decides its wire version at import).
    """
    os.environ["MAVLINK20"] = "1"
    sys.modules[f"pymavlink.dialects.v20.{name}"] = mav
    setattr(v20pkg, name, mav)


def mavlogdump(argv: list[str]) -> int:
    """Run pymavlink's ``mavlogdump.py`` with ``--dialect wavehil`` in this process.

    ``argv`` are mavlogdump's own arguments (``FILE``, ``--types``,
    ``--format json``, ``--show-source`` ...; a later ``--dialect`` wins).
    """
    register_dialect("wavehil")
    saved = sys.argv
    sys.argv = ["mavlogdump.py", "--dialect", "wavehil", *argv]
    try:
        runpy.run_module("pymavlink.tools.mavlogdump", run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except BrokenPipeError:  # `... | head`: the reader went away, not an error
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    finally:
        sys.argv = saved
    return 0


# --------------------------------------------------------------------------- command line
def _cmd_dump(args) -> int:
    return mavlogdump([args.file, *args.mavlogdump_args])


def _cmd_stats(args) -> int:
    counts = tlog_counts(args.file)
    records = sum(sum(v.values()) for v in counts.values())
    times = [rec.t_unix for rec in iter_records(args.file, decode=False, keys=False)]
    print(
        json.dumps(
            {
                "file": args.file,
                "records": records,
                "span_s": (times[-1] - times[0]) if times else 0.0,
                "by_key": counts,
            },
            indent=2,
        )
    )
    return 0


def _add_actions(p) -> None:
    tsub = p.add_subparsers(dest="tlog_command", metavar="ACTION", required=True)
    d = tsub.add_parser(
        "dump",
        help="pymavlink mavlogdump.py with --dialect wavehil",
        description="FILE first; any further arguments go to mavlogdump (e.g. --types "
        "LOCAL_POSITION_NED --format json, --show-source).",
    )
    d.add_argument("file", metavar="FILE")
    d.add_argument("mavlogdump_args", nargs=argparse.REMAINDER, metavar="...")
    d.set_defaults(func=_cmd_dump)
    s = tsub.add_parser("stats", help="records per key and message type (JSON)")
    s.add_argument("file", metavar="FILE")
    s.set_defaults(func=_cmd_stats)
    r = tsub.add_parser(
        "replay",
        help="re-publish a recorded run on Zenoh with its original timing (watch it with wavehil dashboard)",
        description="Every frame goes back on the key it was recorded from; the dashboard "
        "(same --base-port / --connect) shows the run as it happened.",
    )
    r.add_argument("file", metavar="FILE")
    r.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast, 0 = no waiting)")
    r.add_argument(
        "--wait-s",
        type=float,
        default=10.0,
        metavar="S",
        help="wait up to S seconds for a subscriber (e.g. a dashboard) before starting (default 10)",
    )
    add_transport_flags(r)
    add_signing_flags(r)  # the replayed frames are signed afresh with this key (or unsigned: --no-signing)
    r.set_defaults(func=_cmd_replay)


def _cmd_replay(args) -> int:
    """Publish the log's frames on their recorded keys (needs the ``.keys`` index)."""
    if not os.path.isfile(args.file):
        raise CliError(f"{args.file}: no such file")
    if not os.path.isfile(args.file + ".keys"):
        raise CliError(f"{args.file}.keys: missing; replay needs the key index written beside the log")
    if not (args.speed >= 0):
        raise CliError(f"--speed must be >= 0, got {args.speed}")
    try:
        signing = signing_from_args(args)
    except ValueError as exc:  # no key / a bad one: the message says what to do
        raise CliError(str(exc)) from None
    stop = StopFlag().install()
    # listen where a dashboard looks for the vehicle in the local mesh
    transport = transport_from_args(args, "vehicle")
    with Node("replay", Keys(args.vehicle_id), transport) as node:
        # telemetry, ground status, netem stats and events only: a replay never steers a live system
        publish = zenoh_publisher(node, signer=signing.signer(LINK_IDS["tools"]))
        # wait (bounded) for someone to watch: a peer subscribed to the vehicle's telemetry
        probe = node.publisher(node.keys.telemetry, realtime=False)
        deadline = time.monotonic() + args.wait_s
        while (
            not stop.is_set()
            and time.monotonic() < deadline
            and not (node.session.info.peers_zid() and probe.matching_status.matching)
        ):
            time.sleep(0.05)
        if not probe.matching_status.matching:
            log("replay", f"nobody subscribed within {args.wait_s:g} s; replaying anyway")
        log("replay", f"replaying {args.file} at {args.speed:g}x")
        stats = replay(args.file, speed=args.speed, publish=publish, stop=stop.event)
    print(json.dumps(stats))
    return 0


def tlog_to_run_dir(path: str, out_dir: str) -> str:
    """Rebuild a ``timeseries.csv`` + ``summary.json`` run directory from a run's ``.tlog``.

    The rows are made by the same recorder ``wavehil up`` uses on live telemetry,
    so ``wavehil report`` can plot a recorded (or someone else's) run.
    """
    from .simulator import COLUMNS  # here, not at import: the simulator loads the compiled loop (numba)

    class _Item:
        __slots__ = ("payload",)

        def __init__(self, payload):
            self.payload = payload

    # a signed run's frames are read without their signatures checked: offline there is no key
    recorder = Recorder(MavEndpoint(system_id=254, component_id=191, verifier=UncheckedSignatures(), dialect=mav))
    records = 0
    for rec in iter_records(path, keys=False):
        recorder.take(_Item(rec.frame))
        records += 1
    rows = np.asarray(recorder.rows, dtype=float).reshape(-1, len(COLUMNS))
    os.makedirs(out_dir, exist_ok=True)
    np.savetxt(
        os.path.join(out_dir, "timeseries.csv"), rows, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.9g"
    )
    summary = summary_from_rows(recorder, rows)
    summary["source_tlog"] = os.path.abspath(path)
    summary["tlog_records"] = records
    with open(os.path.join(out_dir, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    return out_dir


def register(sub) -> None:
    """``wavehil tlog dump FILE [mavlogdump args]`` and ``wavehil tlog stats FILE``."""
    p = sub.add_parser(
        "tlog",
        help="inspect a .tlog recording (mavlogdump with the project dialect, counts)",
        description="Read .tlog files written by wavehil (or any MAVLink tlog).",
    )
    _add_actions(p)


def main(argv: list[str] | None = None) -> int:
    """``python -m wavehil.app.tlog dump|stats FILE ...`` (same as ``wavehil tlog ...``)."""
    parser = argparse.ArgumentParser(
        prog="python -m wavehil.app.tlog", description="Read .tlog files written by wavehil (or any MAVLink tlog)."
    )
    _add_actions(parser)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
