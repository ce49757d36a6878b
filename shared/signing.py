"""MAVLink 2 message signing for wavehil: keys, a signer and a verifier.

MAVLink 2 signing (devguide ``en/guide/message_signing.md``) authenticates
each frame end to end, whatever transport carries it: a frame whose
``incompat_flags`` has bit 0x01 (``MAVLINK_IFLAG_SIGNED``) set carries 13 more
bytes after its CRC::

    link_id (1) | timestamp (6, little endian) | signature (6)

    timestamp  10 µs units since 2015-01-01 00:00:00 UTC (Unix 1420070400)
    signature  first 6 bytes of SHA-256(secret_key (32) + header + payload
               + CRC + link_id + timestamp)

The header (and so the ``incompat_flags`` byte) is covered by the CRC, so
the flag must be set *before* the CRC is computed.

:class:`Signer`
    Signs outgoing frames. Its timestamp starts from the wall clock and
    increases strictly with every frame (``max(last + 1, now)``), so a
    restarted sender is never taken for a replay and a burst of frames
    inside one 10 µs tick still gets distinct timestamps.

:class:`Verifier`
    Checks incoming frames and keeps the newest timestamp of each stream
    ``(link_id, sysid, compid)``. Rejections (counted by reason in
    :attr:`Verifier.rejects`): ``unsigned`` (no signature and unsigned
    frames are not allowed), ``bad_signature``, ``replayed`` (timestamp not
    newer than the stream's), ``stale_timestamp`` (a *new* stream more than
    60 s behind the verifier's clock). **The stream timestamp is updated only
    after the signature has verified**, as the specification requires ("the
    link timestamp must never be updated with the timestamp from an
    incorrectly signed packet"). pymavlink 2.4.48-2.4.50 stores it before
    checking the hash, so one forged frame with a far-future timestamp locks
    out the legitimate stream (see ``tests/test_signing.py``); wavehil does
    not use pymavlink's signing code. Unlike pymavlink's
    ``allow_unsigned_callback``, ``allow_unsigned=True`` never accepts a frame
    whose signature is *wrong*.

Keys
    32 bytes, read, written and named by :mod:`wavehil.shared.keys`; what a
    process builds from them and its signing flags is in
    :mod:`wavehil.shared.signing_setup`.

Examples
--------
>>> key = bytes(range(32))
>>> from wavehil.shared.mavcodec import MavlinkWaveCodec
>>> tx = MavlinkWaveCodec(4, signer=Signer(key, link_id=1))
>>> rx = MavlinkWaveCodec(4, verifier=Verifier(key))
>>> from wavehil.shared.packets import WavePacket, Direction
>>> pkt = WavePacket(1, Direction.UP, 0, 0, (0.1, 0.2, 0.3, 0.4), 0.3, 20000)
>>> frame = tx.encode(pkt)
>>> len(frame), frame[2]
(120, 1)
>>> rx.decode(frame) == pkt
True
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from wavehil.shared.keys import KEY_LEN, key_fingerprint
from wavehil.shared.mavcodec import _crc16, mav
from wavehil.shared.packets import RejectCounter, RejectedFrame

__all__ = [
    "EPOCH_2015_UNIX",
    "LINK_IDS",
    "MAX_TIMESTAMP",
    "NEW_STREAM_MAX_AGE",
    "SIGNATURE_BLOCK_LEN",
    "SIGNING_REJECT_REASONS",
    "Signer",
    "UncheckedSignatures",
    "Verifier",
    "resign",
    "strip_signature",
    "timestamp_now",
]

#: Bytes appended to a signed frame: link_id (1) + timestamp (6) + signature (6).
SIGNATURE_BLOCK_LEN = 13
#: Unix time of the signing epoch, 2015-01-01 00:00:00 UTC.
EPOCH_2015_UNIX = 1420070400
#: Largest 48-bit timestamp.
MAX_TIMESTAMP = (1 << 48) - 1
#: A new stream may start at most this far (in 10 µs units: 60 s) behind the verifier's clock.
NEW_STREAM_MAX_AGE = 60 * 100_000

#: Reasons :class:`Verifier` rejects a frame with, in the order the checks run.
SIGNING_REJECT_REASONS: tuple[str, ...] = (
    "truncated",  # not even a signed MAVLink 2 frame's length (only when used on its own)
    "unsigned",  # no signature, and allow_unsigned is False
    "bad_signature",  # signature does not match the key (forged, corrupted or another key)
    "replayed",  # timestamp <= the newest verified one of its (link_id, sysid, compid) stream
    "stale_timestamp",  # first frame of a stream, > 60 s behind the verifier's clock
)

#: Suggested signing link id per role, so the streams of different senders
#: never share a (link_id, sysid, compid) key even if two roles use the same
#: system and component id.
LINK_IDS: dict[str, int] = {"netem": 1, "vehicle": 2, "ground": 3, "dashboard": 4, "launcher": 5, "gcs": 6, "tools": 7}

_MAGIC_V2 = 0xFD
_HEADER_LEN = 10
_SIGNED_FLAG = 0x01
_TS = struct.Struct("<Q")
_CRC = struct.Struct("<H")
_sha256 = hashlib.sha256
_compare = hmac.compare_digest


def timestamp_now(now_unix: float | None = None) -> int:
    """Current MAVLink signing timestamp: 10 µs units since 2015-01-01 UTC.

    >>> timestamp_now(EPOCH_2015_UNIX + 1.5)
    150000
    """
    t = time.time() if now_unix is None else now_unix
    return max(0, int((t - EPOCH_2015_UNIX) * 100_000))


def _check_key(key: Any) -> bytes:
    if isinstance(key, (bytearray, memoryview)):
        key = bytes(key)
    if not isinstance(key, bytes) or len(key) != KEY_LEN:
        raise ValueError(
            f"a MAVLink signing key is {KEY_LEN} bytes, got "
            f"{len(key) if isinstance(key, bytes) else type(key).__name__}"
        )
    return key


# --------------------------------------------------------------------------- signer
class Signer:
    """Sign outgoing MAVLink 2 frames.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    link_id : int
        0..255, sent in every signature; together with the frame's system and
        component id it names the stream the receiver tracks (see
        :data:`LINK_IDS`).
    clock : callable, optional
        Returns Unix time in seconds (default :func:`time.time`); the
        timestamp of each frame is ``max(previous + 1, clock-based now)``.
    initial_timestamp : int, optional
        Lowest timestamp to use (e.g. one persisted by an earlier run).

    Notes
    -----
    One signer may serve every codec and endpoint of a process (it is
    thread-safe); its timestamps then increase strictly across all of them.
    If the frames of one ``(link_id, sysid, compid)`` take paths with
    different delays (wave frames through the impairment shim, telemetry
    directly), give each path its own verifier at the receiver, or its own
    link id, or the later-arriving older frames look like replays.
    """

    __slots__ = ("_key", "_link_id", "_link", "_clock", "_ts", "_lock", "signed")

    def __init__(
        self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time, initial_timestamp: int = 0
    ) -> None:
        self._key = _check_key(key)
        if isinstance(link_id, bool) or not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be an integer in 0..255, got {link_id!r}")
        if (
            isinstance(initial_timestamp, bool)
            or not isinstance(initial_timestamp, int)
            or not 0 <= initial_timestamp <= MAX_TIMESTAMP
        ):
            raise ValueError(f"initial_timestamp must be an integer in 0..2**48-1, got {initial_timestamp!r}")
        self._link_id = link_id
        self._link = bytes((link_id,))
        self._clock = clock
        self._ts = initial_timestamp - 1
        self._lock = threading.Lock()
        #: Frames signed so far.
        self.signed = 0

    @property
    def link_id(self) -> int:
        return self._link_id

    @property
    def timestamp(self) -> int:
        """Timestamp of the last frame signed (-1 before the first)."""
        return self._ts

    def next_timestamp(self) -> int:
        """Reserve and return the timestamp of the next frame."""
        now = int((self._clock() - EPOCH_2015_UNIX) * 100_000)
        with self._lock:
            ts = self._ts + 1
            if now > ts:
                ts = now
            if ts > MAX_TIMESTAMP:
                raise OverflowError("MAVLink signing timestamp exhausted (48 bits)")
            self._ts = ts
            self.signed += 1
        return ts

    def sign_block(self, frame: bytes) -> bytes:
        """Return the 13-byte signature block for ``frame``.

        ``frame`` is a complete MAVLink 2 frame *without* its signature whose
        ``incompat_flags`` already has bit 0x01 set and whose CRC covers that
        flag (what :class:`wavehil.shared.mavcodec.MavlinkWaveCodec` builds). Use
        :meth:`sign` for an ordinary unsigned frame.
        """
        tail = self._link + _TS.pack(self.next_timestamp())[:6]
        return tail + _sha256(self._key + frame + tail).digest()[:6]

    def sign(self, frame: bytes, crc_extra: int | None = None) -> bytes:
        """Sign a complete *unsigned* MAVLink 2 frame.

        Sets the signed flag, recomputes the CRC (with ``crc_extra``, or the
        CRC_EXTRA of the message id in the wavehil dialect) and appends the
        signature block.

        Raises
        ------
        ValueError
            If ``frame`` is not exactly one unsigned MAVLink 2 frame, or its
            message id is unknown and no ``crc_extra`` is given.
        """
        frame = bytes(frame)
        n = len(frame)
        if n < _HEADER_LEN + 2 or frame[0] != _MAGIC_V2:
            raise ValueError("not a MAVLink 2 frame")
        if n != _HEADER_LEN + frame[1] + 2:
            raise ValueError(
                f"frame is {n} bytes, its header announces {_HEADER_LEN + frame[1] + 2}"
                " (already signed, or not exactly one frame)"
            )
        if frame[2] & _SIGNED_FLAG:
            raise ValueError("frame is already signed")
        body = _reflag(frame[:-2], True, crc_extra)
        return body + self.sign_block(body)

    def __repr__(self) -> str:
        return f"Signer(link_id={self._link_id}, key={key_fingerprint(self._key)}, signed={self.signed})"


class UncheckedSignatures:
    """Stands in for a :class:`Verifier` when a *recorded* log is read offline: signed frames are
    taken without checking the signature (offline there is no key, and a log holds each wave frame
    twice, raw and delivered, which a verifier would call a replay). Never use it on live input."""

    __slots__ = ("accepted",)

    def __init__(self) -> None:
        self.accepted = 0

    def check(self, frame: bytes) -> None:
        self.accepted += 1


def strip_signature(frame: bytes, crc_extra: int | None = None) -> bytes:
    """The unsigned form of a MAVLink 2 frame (flag cleared, CRC recomputed); unsigned frames unchanged.

    Raises ValueError as :meth:`Signer.sign` does for a frame that is not one MAVLink 2 frame.
    """
    frame = bytes(frame)
    if len(frame) < _HEADER_LEN + 2 or frame[0] != _MAGIC_V2:
        raise ValueError("not a MAVLink 2 frame")
    if not frame[2] & _SIGNED_FLAG:
        return frame
    end = _HEADER_LEN + frame[1]
    if len(frame) != end + 2 + SIGNATURE_BLOCK_LEN:
        raise ValueError(
            f"frame is {len(frame)} bytes, a signed frame of this payload has {end + 2 + SIGNATURE_BLOCK_LEN}"
        )
    return _reflag(frame[:end], False, crc_extra)


def _reflag(body: bytes, signed: bool, crc_extra: int | None) -> bytes:
    """Header + payload (no CRC) with the signed flag set or cleared, and the CRC recomputed over
    it (the flag is covered by the CRC); ``crc_extra`` defaults to the dialect's for the message id."""
    if crc_extra is None:
        msgid = body[7] | (body[8] << 8) | (body[9] << 16)
        cls = mav.mavlink_map.get(msgid)  # the wave link's slice of the dialect
        if cls is None:  # e.g. a GCS message in a tlog: the whole dialect, loaded only then
            from wavehil.shared.mavlink import wavehil_v20

            cls = wavehil_v20.mavlink_map.get(msgid)
        if cls is None:
            raise ValueError(f"unknown message id {msgid}: pass crc_extra")
        crc_extra = cls.crc_extra
    out = bytearray(body)
    out[2] = out[2] | _SIGNED_FLAG if signed else out[2] & ~_SIGNED_FLAG & 0xFF
    out += _CRC.pack(_crc16(bytes(out[1:]) + bytes((crc_extra,))))
    return bytes(out)


def resign(frame: bytes, signer: Signer | None) -> bytes:
    """A recorded frame made fit to send again now: its old signature (stale, and a replay by
    definition) removed and, with a ``signer``, signed afresh (``wavehil tlog replay``)."""
    plain = strip_signature(frame)
    return plain if signer is None else signer.sign(plain)


# --------------------------------------------------------------------------- verifier
class Verifier:
    """Verify incoming MAVLink 2 signatures and reject replays.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    allow_unsigned : bool, default False
        Accept frames without a signature (counted in
        :attr:`unsigned_accepted`). A frame *with* a wrong signature is
        always rejected.
    clock : callable, optional
        Returns Unix time in seconds (default :func:`time.time`); used for
        the 60 s limit on a new stream's first timestamp.
    reorder_window : int, default 0
        0 (the MAVLink rule): a frame must be newer than every verified frame
        of its stream. ``> 0`` (in 10 µs units, e.g. ``100_000`` = 1 s): a
        frame up to that much older than the newest is still accepted *once*
        (an anti-replay window as in IPsec/DTLS), so a network that reorders
        does not turn reordering into loss; exact duplicates are still
        ``replayed``.

    Attributes
    ----------
    rejects : RejectCounter
        Rejected frames by reason (:data:`SIGNING_REJECT_REASONS`).
    accepted : int
        Frames whose signature verified.
    unsigned_accepted : int
        Unsigned frames let through by ``allow_unsigned``.

    Notes
    -----
    Order of the checks: signature first, then the timestamp rules; the
    stream's timestamp (and the verifier's clock) move only for a frame
    whose signature verified, so a forged frame cannot lock out a stream.
    Streams are created only by correctly signed frames (key holders), so
    the state cannot be grown by an attacker without the key. Not meant to
    be shared between threads.
    """

    __slots__ = (
        "_key",
        "allow_unsigned",
        "_clock",
        "_window",
        "_streams",
        "_recent",
        "_clock_ts",
        "rejects",
        "accepted",
        "unsigned_accepted",
    )

    def __init__(
        self, key: bytes, allow_unsigned: bool = False, clock: Callable[[], float] = time.time, reorder_window: int = 0
    ) -> None:
        self._key = _check_key(key)
        self.allow_unsigned = bool(allow_unsigned)
        self._clock = clock
        if isinstance(reorder_window, bool) or not isinstance(reorder_window, int) or reorder_window < 0:
            raise ValueError(f"reorder_window must be an integer >= 0 (10 µs units), got {reorder_window!r}")
        self._window = reorder_window
        self._streams: dict[tuple[int, int, int], int] = {}
        self._recent: dict[tuple[int, int, int], list] = {}  # stream -> [timestamps in window, prune limit]
        self._clock_ts = 0  # highest verified timestamp seen
        self.rejects = RejectCounter()
        self.accepted = 0
        self.unsigned_accepted = 0

    def stream_timestamp(self, link_id: int, system_id: int, component_id: int) -> int | None:
        """Newest verified timestamp of a stream (None if never seen)."""
        return self._streams.get((link_id, system_id, component_id))

    @property
    def streams(self) -> dict[tuple[int, int, int], int]:
        """Copy of ``{(link_id, sysid, compid): newest verified timestamp}``."""
        return dict(self._streams)

    def now(self) -> int:
        """The verifier's clock: max(wall clock, newest verified timestamp)."""
        now = int((self._clock() - EPOCH_2015_UNIX) * 100_000)
        return now if now > self._clock_ts else self._clock_ts

    def _reject(self, reason: str, detail: str = "") -> RejectedFrame:
        self.rejects.add(reason)
        return RejectedFrame(reason, detail)

    def check(self, frame: bytes) -> None:
        """Verify one complete MAVLink 2 frame; return None if accepted.

        Raises
        ------
        RejectedFrame
            With a reason from :data:`SIGNING_REJECT_REASONS` (also counted
            in :attr:`rejects`).
        """
        n = len(frame)
        if n < _HEADER_LEN + 2 or not frame[2] & _SIGNED_FLAG:
            if n >= _HEADER_LEN + 2 and self.allow_unsigned:
                self.unsigned_accepted += 1
                return
            if n < _HEADER_LEN + 2:
                raise self._reject("truncated", f"{n} bytes")
            raise self._reject("unsigned")
        if n < _HEADER_LEN + 2 + SIGNATURE_BLOCK_LEN:
            raise self._reject("truncated", f"{n} bytes, a signed frame has >= 25")
        signed = frame[:-6]
        if not _compare(_sha256(self._key + signed).digest()[:6], frame[-6:]):
            raise self._reject("bad_signature")
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], frame[5], frame[6])
        last = self._streams.get(stream)
        if last is None:
            if ts + NEW_STREAM_MAX_AGE < self.now():
                raise self._reject("stale_timestamp", f"new stream {stream} is {(self.now() - ts) / 1e5:.1f} s behind")
            self._streams[stream] = ts
            if self._window:
                self._recent[stream] = [{ts}, 64]
        elif ts > last:
            self._streams[stream] = ts
            if self._window:
                entry = self._recent[stream]
                recent = entry[0]
                recent.add(ts)
                if len(recent) > entry[1]:  # amortised pruning: the limit doubles with the live size
                    low = ts - self._window
                    recent.difference_update([t for t in recent if t < low])
                    entry[1] = max(64, 2 * len(recent))
        else:
            if not self._window or ts < last - self._window:
                raise self._reject("replayed", f"timestamp {ts} <= {last} of stream {stream}")
            recent = self._recent[stream][0]
            if ts in recent:
                raise self._reject("replayed", f"timestamp {ts} already seen on stream {stream}")
            recent.add(ts)
        if ts > self._clock_ts:
            self._clock_ts = ts
        self.accepted += 1

    def accepts(self, frame: bytes) -> bool:
        """:meth:`check` as a boolean (the rejection is still counted)."""
        try:
            self.check(frame)
        except RejectedFrame:
            return False
        return True

    def __repr__(self) -> str:
        return (
            f"Verifier(key={key_fingerprint(self._key)}, allow_unsigned={self.allow_unsigned}, "
            f"accepted={self.accepted}, rejects={self.rejects.as_dict()})"
        )
