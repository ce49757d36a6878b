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
    32 bytes. A key file or the ``WAVEHIL_SIGNING_KEY`` environment variable
    holds either 64 hexadecimal characters (the key itself, what
    ``wavehil keygen`` writes) or a passphrase, hashed with SHA-256 as
    MAVProxy's ``signing setup PASSPHRASE`` does, so a passphrase shared with
    MAVProxy/ArduPilot gives the same key. See :func:`load_key`.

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
(116, 1)
>>> rx.decode(frame) == pkt
True
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import re
import secrets
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from wavehil.shared.mavcodec import MavlinkWaveCodec, _crc16, mav

from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.packets import RejectCounter, RejectedFrame

__all__ = [
    "DEFAULT_ENV",
    "EPOCH_2015_UNIX",
    "KEY_LEN",
    "LINK_IDS",
    "MAX_TIMESTAMP",
    "NEW_STREAM_MAX_AGE",
    "SIGNATURE_BLOCK_LEN",
    "SIGNING_REJECT_REASONS",
    "MissingKeyError",
    "Signer",
    "SigningKeyError",
    "SigningSetup",
    "Verifier",
    "add_signing_flags",
    "create_key",
    "default_key_path",
    "generate_key",
    "key_fingerprint",
    "key_from_text",
    "load_key",
    "missing_key_message",
    "resign",
    "strip_signature",
    "UncheckedSignatures",
    "process_signing",
    "passphrase_key",
    "register",
    "signing_from_args",
    "timestamp_now",
]

#: Length of a MAVLink 2 signing key in bytes.
KEY_LEN = 32
#: Bytes appended to a signed frame: link_id (1) + timestamp (6) + signature (6).
SIGNATURE_BLOCK_LEN = 13
#: Unix time of the signing epoch, 2015-01-01 00:00:00 UTC.
EPOCH_2015_UNIX = 1420070400
#: Largest 48-bit timestamp.
MAX_TIMESTAMP = (1 << 48) - 1
#: A new stream may start at most this far (in 10 µs units: 60 s) behind the verifier's clock.
NEW_STREAM_MAX_AGE = 60 * 100_000
#: Environment variable holding the key (64 hex characters or a passphrase);
#: ``<DEFAULT_ENV>_FILE`` may name a key file instead.
DEFAULT_ENV = "WAVEHIL_SIGNING_KEY"

#: Reasons :class:`Verifier` rejects a frame with, in the order the checks run.
SIGNING_REJECT_REASONS: tuple[str, ...] = (
    "truncated",        # not even a signed MAVLink 2 frame's length (only when used on its own)
    "unsigned",         # no signature, and allow_unsigned is False
    "bad_signature",    # signature does not match the key (forged, corrupted or another key)
    "replayed",         # timestamp <= the newest verified one of its (link_id, sysid, compid) stream
    "stale_timestamp",  # first frame of a stream, > 60 s behind the verifier's clock
)

#: Suggested signing link id per role, so the streams of different senders
#: never share a (link_id, sysid, compid) key even if two roles use the same
#: system and component id.
LINK_IDS: dict[str, int] = {"netem": 1, "vehicle": 2, "ground": 3, "dashboard": 4, "launcher": 5,
                            "gcs": 6, "tools": 7}

_MAGIC_V2 = 0xFD
_HEADER_LEN = 10
_SIGNED_FLAG = 0x01
_HEX64 = re.compile(r"[0-9a-fA-F]{64}")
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
        raise ValueError(f"a MAVLink signing key is {KEY_LEN} bytes, got "
                         f"{len(key) if isinstance(key, bytes) else type(key).__name__}")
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

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time,
                 initial_timestamp: int = 0) -> None:
        self._key = _check_key(key)
        if isinstance(link_id, bool) or not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be an integer in 0..255, got {link_id!r}")
        if isinstance(initial_timestamp, bool) or not isinstance(initial_timestamp, int) \
                or not 0 <= initial_timestamp <= MAX_TIMESTAMP:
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
            raise ValueError(f"frame is {n} bytes, its header announces {_HEADER_LEN + frame[1] + 2}"
                             " (already signed, or not exactly one frame)")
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
        raise ValueError(f"frame is {len(frame)} bytes, a signed frame of this payload has "
                         f"{end + 2 + SIGNATURE_BLOCK_LEN}")
    return _reflag(frame[:end], False, crc_extra)


def _reflag(body: bytes, signed: bool, crc_extra: int | None) -> bytes:
    """Header + payload (no CRC) with the signed flag set or cleared, and the CRC recomputed over
    it (the flag is covered by the CRC); ``crc_extra`` defaults to the dialect's for the message id."""
    if crc_extra is None:
        msgid = body[7] | (body[8] << 8) | (body[9] << 16)
        cls = mav.mavlink_map.get(msgid)
        if cls is None:
            raise ValueError(f"unknown message id {msgid}: pass crc_extra")
        crc_extra = cls.crc_extra
    out = bytearray(body)
    out[2] = out[2] | _SIGNED_FLAG if signed else out[2] & ~_SIGNED_FLAG & 0xFF
    out += _CRC.pack(_crc16(bytes(out[1:]) + bytes((crc_extra,))))
    return bytes(out)


def resign(frame: bytes, signer: "Signer | None") -> bytes:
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

    __slots__ = ("_key", "allow_unsigned", "_clock", "_window", "_streams", "_recent",
                 "_clock_ts", "rejects", "accepted", "unsigned_accepted")

    def __init__(self, key: bytes, allow_unsigned: bool = False, clock: Callable[[], float] = time.time,
                 reorder_window: int = 0) -> None:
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
                raise self._reject("stale_timestamp", f"new stream {stream} is "
                                   f"{(self.now() - ts) / 1e5:.1f} s behind")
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
        return (f"Verifier(key={key_fingerprint(self._key)}, allow_unsigned={self.allow_unsigned}, "
                f"accepted={self.accepted}, rejects={self.rejects.as_dict()})")


# --------------------------------------------------------------------------- keys
class SigningKeyError(ValueError):
    """A signing key could not be read or is not valid."""


class MissingKeyError(SigningKeyError):
    """Signing is on but no key was found; ``str(exc)`` is :func:`missing_key_message`."""


def default_key_path() -> Path:
    """``$XDG_CONFIG_HOME/wavehil/signing.key`` (``~/.config/wavehil/signing.key``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "wavehil" / "signing.key"


def passphrase_key(passphrase: str) -> bytes:
    """SHA-256 of the UTF-8 passphrase (MAVProxy's ``signing setup PASSPHRASE``)."""
    return _sha256(passphrase.encode("utf-8")).digest()


def key_from_text(text: str) -> bytes:
    """Key from text: 64 hex characters are the key itself, anything else is a passphrase.

    Leading and trailing whitespace (a newline at the end of a file) is
    ignored.

    Raises
    ------
    SigningKeyError
        For empty text.
    """
    s = text.strip()
    if not s:
        raise SigningKeyError("empty signing key (expected 64 hex characters or a passphrase)")
    if _HEX64.fullmatch(s):
        return bytes.fromhex(s)
    return passphrase_key(s)


def key_fingerprint(key: bytes) -> str:
    """Short public identifier of a key (first 8 hex digits of SHA-256(key)), safe to log."""
    return _sha256(b"wavehil-key-id" + bytes(key)).hexdigest()[:8]


def _read_key_file(path: Path) -> bytes:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key {str(path)!r}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key file {str(path)!r} is not text (expected 64 hex characters "
                              "or a passphrase)") from None
    try:
        return key_from_text(text)
    except SigningKeyError as exc:
        raise SigningKeyError(f"{path}: {exc}") from None


def load_key(path: str | os.PathLike | None = None, env: str | None = DEFAULT_ENV) -> bytes:
    """Find and read the signing key.

    Lookup order: ``path`` if given (it must exist); else the environment
    variable ``env`` (64 hex characters or a passphrase); else the file named
    by ``<env>_FILE``; else :func:`default_key_path`.

    Returns
    -------
    bytes
        The 32-byte key.

    Raises
    ------
    MissingKeyError
        If no key is found (the message says how to create one).
    SigningKeyError
        If a key is found but unreadable or empty.
    """
    if path is not None:
        p = Path(os.fspath(path)).expanduser()
        try:
            return _read_key_file(p)
        except FileNotFoundError:
            raise MissingKeyError(missing_key_message(p, env)) from None
    if env:
        value = os.environ.get(env)
        if value is not None and value.strip():
            try:
                return key_from_text(value)
            except SigningKeyError as exc:
                raise SigningKeyError(f"${env}: {exc}") from None
        file_value = os.environ.get(f"{env}_FILE")
        if file_value:
            p = Path(file_value).expanduser()
            try:
                return _read_key_file(p)
            except FileNotFoundError:
                raise MissingKeyError(missing_key_message(p, env)) from None
    p = default_key_path()
    try:
        return _read_key_file(p)
    except FileNotFoundError:
        raise MissingKeyError(missing_key_message(None, env)) from None


def missing_key_message(path: str | os.PathLike | None = None, env: str | None = DEFAULT_ENV) -> str:
    """First-run text for a process that signs but found no key."""
    where = Path(os.fspath(path)) if path is not None else default_key_path()
    looked = f"{where}" + (f", ${env} or ${env}_FILE" if env and path is None else "")
    return (
        f"MAVLink signing is on but no signing key was found (looked for {looked}).\n"
        f"  Create one (once per machine/user):   wavehil keygen"
        + ("" if path is None else f" --out {where}") + "\n"
        f"  or set {env or 'WAVEHIL_SIGNING_KEY'} to 64 hex characters or a passphrase shared by all processes,\n"
        f"  or pass --signing-key FILE; every process of one system needs the same key.\n"
        f"  To run without authentication (trusted loopback only): --no-signing."
    )


def generate_key() -> bytes:
    """A new random 32-byte key (``secrets.token_bytes``)."""
    return secrets.token_bytes(KEY_LEN)


def create_key(path: str | os.PathLike | None = None, overwrite: bool = False) -> Path:
    """Write a new random key as 64 hex characters to ``path`` (mode 0600).

    Parameters
    ----------
    path : path-like, optional
        Default :func:`default_key_path`. Missing directories are created
        (mode 0700).
    overwrite : bool
        Replace an existing file (every process must then get the new key).

    Returns
    -------
    pathlib.Path
        Where the key was written.

    Raises
    ------
    FileExistsError
        If the file exists and ``overwrite`` is False.
    """
    p = Path(os.fspath(path)).expanduser() if path is not None else default_key_path()
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, mode=0o700, exist_ok=True)
    data = (generate_key().hex() + "\n").encode("ascii")
    if overwrite:
        tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    else:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)
    return p


# --------------------------------------------------------------------------- process glue
#: Reorder window of the verifiers of wave streams and of control/telemetry endpoints (1 s in 10 µs
#: units): the shim reorders and delays wave samples and one sender's frames reach a subscriber on
#: several keys, so the strict MAVLink rule would turn reordering into loss; exact duplicates
#: (a replay, or the shim's duplication) are still rejected as ``replayed``.
STREAM_REORDER_WINDOW = 100_000

@dataclass(frozen=True)
class SigningSetup:
    """What a process needs for signing: the key (None = signing off) and options."""

    key: bytes | None
    allow_unsigned: bool = False
    reorder_window: int = 0
    _signers: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def signer(self, link_id: int) -> Signer | None:
        """The :class:`Signer` of ``link_id`` (None when signing is off), one per link id and setup:
        the codec and the endpoint of one process sign one stream (link id, sysid, compid), so they
        must share its strictly increasing timestamp (a Signer is thread-safe)."""
        if self.key is None:
            return None
        signer = self._signers.get(link_id)
        if signer is None:
            signer = self._signers.setdefault(link_id, Signer(self.key, link_id))
        return signer

    def verifier(self, reorder_window: int | None = None) -> Verifier | None:
        """A new :class:`Verifier` (None when signing is off); use one per subscription."""
        if self.key is None:
            return None
        window = self.reorder_window if reorder_window is None else reorder_window
        return Verifier(self.key, allow_unsigned=self.allow_unsigned, reorder_window=window)

    def endpoint(self, role: str, system_id: int, component_id: int, verify: bool = True):
        """A :class:`~wavehil.shared.mavendpoint.MavEndpoint` that signs as ``role`` (link id :data:`LINK_IDS`)
        and, with ``verify``, checks what it parses with its own verifier."""
        return MavEndpoint(system_id, component_id, signer=self.signer(LINK_IDS[role]),
                           verifier=self.verifier() if verify else None)

    def wave_codec(self, role: str, channels: int, system_id: int, component_id: int):
        """A :class:`~wavehil.shared.mavcodec.MavlinkWaveCodec` signing as ``role`` and verifying what it decodes."""
        return MavlinkWaveCodec(channels, system_id, component_id, signer=self.signer(LINK_IDS[role]),
                                verifier=self.verifier())

    def describe(self) -> str:
        if self.key is None:
            return "MAVLink signing off"
        return (f"MAVLink signing on (key {key_fingerprint(self.key)}"
                + (", unsigned frames accepted" if self.allow_unsigned else "") + ")")


def add_signing_flags(parser: argparse.ArgumentParser) -> None:
    """``--signing-key FILE``, ``--no-signing``, ``--allow-unsigned`` (signing on by default)."""
    g = parser.add_argument_group("MAVLink signing")
    g.add_argument("--signing-key", metavar="FILE", default=None,
                   help=f"signing key file (default: ${DEFAULT_ENV}, ${DEFAULT_ENV}_FILE, "
                        f"then {default_key_path()}; create one with `wavehil keygen`)")
    g.add_argument("--no-signing", dest="signing", action="store_false", default=True,
                   help="send unsigned frames and accept them (no authentication; trusted networks only)")
    g.add_argument("--allow-unsigned", action="store_true", default=False,
                   help="sign outgoing frames but also accept unsigned ones (migration); "
                        "badly signed frames are still rejected")


def signing_from_args(args) -> SigningSetup:
    """Build the :class:`SigningSetup` from :func:`add_signing_flags` flags.

    Raises
    ------
    MissingKeyError
        Signing is on and no key was found; print ``str(exc)`` and exit 2.
    SigningKeyError
        The key file is unreadable or empty.
    """
    if not getattr(args, "signing", True):
        return SigningSetup(None)
    key = load_key(getattr(args, "signing_key", None))
    return SigningSetup(key, allow_unsigned=bool(getattr(args, "allow_unsigned", False)),
                        reorder_window=STREAM_REORDER_WINDOW)


OFF = SigningSetup(None)


def process_signing(args) -> SigningSetup:
    """The setup :func:`wavehil.shared.runtime.serve` resolved into ``args.signing_setup``; signing off
    for objects built without it (unit tests that construct a process directly)."""
    setup = getattr(args, "signing_setup", None)
    return setup if isinstance(setup, SigningSetup) else OFF


def cmd_keygen(args) -> int:
    try:
        path = create_key(args.out, overwrite=args.force)
    except FileExistsError:
        target = args.out or default_key_path()
        print(f"wavehil: error: {target} exists; keep it, or replace it with --force "
              "(every process must then use the new key)", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"wavehil: error: cannot write the key: {exc}", file=sys.stderr)
        return 2
    key = load_key(path)
    print(f"wrote a new MAVLink signing key to {path} (key id {key_fingerprint(key)}, mode 0600)")
    if args.out is not None and Path(args.out).expanduser() != default_key_path():
        print(f"processes read it with --signing-key {path} or {DEFAULT_ENV}_FILE={path}")
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``wavehil keygen [--out PATH] [--force]``."""
    p = subparsers.add_parser("keygen", help="create a MAVLink signing key",
                              description="Write a new random 32-byte MAVLink 2 signing key as 64 hex "
                                          f"characters (mode 0600). Default: {default_key_path()}.")
    p.add_argument("--out", metavar="PATH", default=None, help=f"key file (default {default_key_path()})")
    p.add_argument("--force", action="store_true", help="replace an existing key file")
    p.set_defaults(func=cmd_keygen)
    return p
