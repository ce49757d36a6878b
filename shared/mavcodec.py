"""MAVLink 2 wire format for wavehil (docs/architecture.md §3, §4): framing, CRC and the wave codec.

The wire codes of the option enums are in :mod:`wavehil.shared.mavcodes`, the endpoint for every
other message (:class:`~wavehil.shared.mavendpoint.MavEndpoint`) in :mod:`wavehil.shared.mavendpoint`;
both use the framing and CRC helpers defined here.

Two pieces, both built on the committed dialect module
:mod:`wavehil.shared.mavlink.wavehil_v20` (generated from ``shared/mavlink/wavehil.xml``
by ``tools/gen_dialect.py``; imported directly, never through ``mavutil``):

:class:`MavlinkWaveCodec`
    The wave codec (the :class:`wavehil.shared.packets.WaveCodec` seam): one :class:`WavePacket` is one
    complete MAVLink 2 frame of ``WAVEHIL_WAVE_SAMPLE`` (id 25000). Values and
    the cumulative energy are doubles on the wire, so the round trip is bit
    exact and the receivers' energy ledgers see the sender's numbers.

:class:`MavEndpoint`
    Packs any message of the dialect (standard common.xml messages and the
    project's) with a per-endpoint MAVLink sequence number, has builders for
    the messages the processes send, and parses payloads holding one or more
    frames without ever raising (bad frames are counted by reason in
    :attr:`MavEndpoint.rejects`).

Framing and checking are done here, not by pymavlink's stream parser
(``MAVLink.parse_char``), because that parser keeps a byte buffer between
calls (a bad or truncated frame would leak into the next payload), raises on
bad input unless ``robust_parsing`` is set, and skips the CRC check whenever
the ``MAV_IGNORE_CRC`` environment variable is set. Here every call starts from
nothing: the frame length comes from the header, the CRC-16/MCRF4XX (with the
message's CRC_EXTRA from the generated module) is always checked, and only
then is the payload unpacked (for :class:`MavEndpoint` with the generated
module's stateless ``MAVLink.decode``). No pymavlink exception escapes.

What is not accepted (both classes): MAVLink 1 frames (magic ``0xFE``; a
MAVLink 1 frame cannot carry ids > 255 anyway) and frames with any
``incompat_flags`` bit set, which includes *signed* frames, unless a
:class:`wavehil.shared.signing.Verifier` is given (pymavlink would accept a signed
frame without checking its signature when no key is configured).

Signing (:mod:`wavehil.shared.signing`): both classes take optional ``signer=`` and
``verifier=``. With a signer every frame sent is signed (``incompat_flags``
0x01, +13 bytes: link id, 48-bit timestamp, 6-byte SHA-256 signature). With a
verifier the signed flag is accepted (any other incompat bit is still
``bad_flags``), and after the CRC check each frame goes through
:meth:`wavehil.shared.signing.Verifier.check`, which rejects ``unsigned``,
``bad_signature``, ``replayed`` and ``stale_timestamp`` frames; a verifier
keeps per-stream timestamps, so decoding is then no longer independent of
earlier calls. Without either, behaviour and output are byte for byte what
they were before signing existed.

Wave-sample frame (``WAVEHIL_WAVE_SAMPLE``, payload 95 bytes, frame 107 bytes)::

    header  0xFD len incompat=0 compat=0 seq sysid compid msgid(3, LE)
    payload time_usec u64, energy f64, values f64[8], seq u32, period_us u32,
            incarnation u32, vehicle_id u8, direction u8, channels u8      (MAVLink size order)
    crc     CRC-16/MCRF4XX over header[1:] + payload + CRC_EXTRA

Rejection reasons of :meth:`MavlinkWaveCodec.decode`, in the order the checks
run, are :data:`WAVE_REJECT_REASONS`; :meth:`MavEndpoint.parse` counts
:data:`wavehil.shared.mavendpoint.PARSE_REJECT_REASONS`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from wavehil.shared.mavlink import wavelink_v20 as mav
from wavehil.shared.packets import REJECT_REASONS, RejectedFrame
from wavehil.shared.samples import Direction, WavePacket, trusted_packet

__all__ = [
    "WAVE_REJECT_REASONS",
    "MavlinkWaveCodec",
    "mav",
]

#: Reasons :meth:`MavlinkWaveCodec.decode` gives, in the order the checks run (defined, with
#: what each means, as :data:`wavehil.shared.packets.REJECT_REASONS`).
WAVE_REJECT_REASONS: tuple[str, ...] = REJECT_REASONS

_MAGIC = mav.PROTOCOL_MARKER_V2  # 0xFD
_HEADER_LEN = mav.HEADER_LEN_V2  # 10
_SIG_LEN = mav.MAVLINK_SIGNATURE_BLOCK_LEN
_MIN_FRAME = _HEADER_LEN + 2
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_U64 = (1 << 64) - 1
_I64_MIN = -(1 << 63)
_I64_LIM = 1 << 63
_INF = math.inf
_MAP = mav.mavlink_map

if mav.mcrf4xx is not None:  # fastcrc, the normal case: called as it is, no Python frame around it
    _crc16 = mav.mcrf4xx  # its initial value defaults to CRC-16/MCRF4XX's 0xFFFF
    if _crc16(b"123456789") != 0x6F91:  # pragma: no cover - the algorithm's check value
        raise ImportError("fastcrc.crc16.mcrf4xx does not compute CRC-16/MCRF4XX")
else:  # pragma: no cover - pure-Python fallback of the generated module

    def _crc16(buf) -> int:
        return mav.x25crc(bytes(buf)).crc


_WAVE = mav.MAVLink_wavehil_wave_sample_message
_WAVE_ID = _WAVE.id
_WAVE_STRUCT = _WAVE.unpacker
_WAVE_LEN = _WAVE_STRUCT.size
_WAVE_MAX_CH = 8
_WAVE_EXTRA = bytes((_WAVE.crc_extra,))
if (
    _WAVE.ordered_fieldnames
    != ["time_usec", "energy", "values", "seq", "period_us", "incarnation", "vehicle_id", "direction", "channels"]
    or _WAVE_STRUCT.format != "<Qd8dIIIBBB"
):  # pragma: no cover - guards a dialect edit
    raise ImportError("WAVEHIL_WAVE_SAMPLE layout changed: update shared/mavcodec.py")
_DIRS = (Direction.UP, Direction.DOWN)
_ZERO_PAD = tuple((0.0,) * k for k in range(_WAVE_MAX_CH + 1))
# The whole unsigned frame in one layout (header, payload, and for decoding the CRC): the same
# bytes as _HEADER.pack(...) + _WAVE_STRUCT.pack(...) + _CRC.pack(...), one struct call each way.
_WAVE_BODY = struct.Struct("<BBBBBBBHB" + _WAVE_STRUCT.format[1:])
_WAVE_FRAME = struct.Struct(_WAVE_BODY.format + "H")
_WAVE_FRAME_LEN = _WAVE_FRAME.size  # 107
_WAVE_ID_LO, _WAVE_ID_HI = _WAVE_ID & 0xFFFF, _WAVE_ID >> 16
_trusted_packet = trusted_packet


# --------------------------------------------------------------------------- wave codec
def _checked_fields(
    vals: tuple[float, ...],
    t: int,
    energy: float,
    period: int,
    vid: int,
    dirn: int,
    ch: int,
    channels: int,
    vehicle_id: int | None,
    direction: Direction | None,
) -> tuple[int, tuple[float, ...]]:
    """The checks of a decoded wave sample's fields, in order, each with its reason; (signed t, the
    ``ch`` values).  Both decoders (:meth:`MavlinkWaveCodec._decode` and its one-unpack fast path)
    call this one, so they cannot disagree on what is rejected or why."""
    if ch != channels:
        raise RejectedFrame("bad_channels", f"{ch} channels, expected {channels}")
    if ch < _WAVE_MAX_CH:
        if any(vals[ch:]):
            raise RejectedFrame("bad_channels", f"non-zero value beyond channel {ch}")
        vals = vals[:ch]
    if dirn > 1:
        raise RejectedFrame("bad_direction", str(dirn))
    isfinite = math.isfinite
    if not isfinite(energy) or not all(map(isfinite, vals)):
        raise RejectedFrame("non_finite")
    if energy < 0.0:
        raise RejectedFrame("bad_energy", repr(energy))
    if period == 0:
        raise RejectedFrame("bad_period")
    if vehicle_id is not None and vid != vehicle_id:
        raise RejectedFrame("wrong_vehicle", f"{vid}, expected {vehicle_id}")
    if direction is not None and dirn != direction:
        raise RejectedFrame("wrong_direction", f"{dirn}, expected {int(direction)}")
    if t >= _I64_LIM:
        t -= 1 << 64
    return t, vals


class MavlinkWaveCodec:
    """:class:`WavePacket` as one MAVLink 2 ``WAVEHIL_WAVE_SAMPLE`` frame.

    The :class:`wavehil.shared.packets.WaveCodec` seam: ``encode(packet) ->
    bytes`` and ``decode(data, vehicle_id=None, direction=None) ->
    WavePacket`` raising :class:`RejectedFrame`.

    Parameters
    ----------
    channels : int
        Number of wave values per packet, 1..8 (the message has room for 8;
        unused entries are sent as 0). Frames with another count are rejected
        (``bad_channels``).
    system_id : int
        MAVLink ``srcSystem`` of **down** frames (the ground station's id; the
        MAVLink convention for a GCS would be 255). **Up** frames carry the
        packet's ``vehicle_id`` as ``srcSystem``, as a vehicle's MAVLink
        system id. The header ids are informational (they make captures
        readable by MAVLink tools): ``decode`` trusts only the payload's
        ``vehicle_id`` and ``direction``, which are CRC protected like the
        header.
    component_id : int
        MAVLink ``srcComponent`` of every frame.
    signer : wavehil.shared.signing.Signer or None
        Sign every encoded frame (120 bytes instead of 107).
    verifier : wavehil.shared.signing.Verifier or None
        Verify every decoded frame (see the module docstring); without one,
        signed frames are rejected as ``bad_flags``.
    recall : int, default 0
        Remember up to ``recall`` frames written by :meth:`frame_writer`'s ``exact`` writers and not
        decoded yet, each with the fields :meth:`decode` would read from it, so that decoding one of
        those very ``bytes`` objects (``data is frame``) takes the fields instead of unpacking,
        CRC-checking and checking them again: the same packet (bytes are immutable: the object holds
        the bytes written, whose CRC was computed from them).  A frame is forgotten when it is
        decoded, and all are when ``recall`` are kept (frames a lossy link never delivers).  Only frames whose fields pass every check of the decoder that does
        not depend on its arguments are remembered; the arguments (``vehicle_id``, ``direction``)
        are still checked, and any other frame (an equal copy, a corrupted copy, bytes from a
        socket) is decoded in full.  For a harness in which one codec writes and reads every frame
        (the virtual-time simulator); a process reading frames from a socket gains nothing from it.
        Ignored (0) with a signer or a verifier.

    Notes
    -----
    The MAVLink sequence number (header byte 4) increments mod 256 per
    direction, i.e. per MAVLink stream, so one codec object can serve both
    ends in the single-process simulator and each stream's seq still has no
    gaps. The codec never looks at the received MAVLink seq: ordering and
    loss are the business of the wave ``seq`` in the payload.

    Range limits of the wire format (``encode`` raises ``ValueError``
    outside them): ``vehicle_id`` 0..255, ``seq`` < 2**32 (49.7 days at
    1 kHz), ``period_us`` < 2**32, ``sender_time_us`` in the int64 range (it is
    sent as its 64-bit two's complement in the uint64 ``time_usec`` and
    restored as signed, so the round trip is exact for every int64).

    Not thread-safe (the sequence counters); use one codec per thread.
    """

    __slots__ = (
        "_channels",
        "_system_id",
        "_component_id",
        "_seq",
        "_pad",
        "_signer",
        "_verifier",
        "_recall",
        "_recalled",
    )

    def __init__(
        self,
        channels: int = 4,
        system_id: int = 1,
        component_id: int = 1,
        signer=None,
        verifier=None,
        recall: int = 0,
    ) -> None:
        if isinstance(channels, bool) or not isinstance(channels, int) or not 1 <= channels <= _WAVE_MAX_CH:
            raise ValueError(f"channels must be an integer in 1..{_WAVE_MAX_CH}, got {channels!r}")
        for name, v in (("system_id", system_id), ("component_id", component_id)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise ValueError(f"{name} must be an integer in 0..255, got {v!r}")
        self._channels = channels
        self._system_id = system_id
        self._component_id = component_id
        self._seq = [0, 0]
        self._pad = _ZERO_PAD[_WAVE_MAX_CH - channels]
        self._signer = signer
        self._verifier = verifier
        if isinstance(recall, bool) or not isinstance(recall, int) or recall < 0:
            raise ValueError(f"recall must be an integer >= 0, got {recall!r}")
        # the frames written and not decoded yet (recall): id(frame) -> (frame, the fields decode would read from it)
        self._recall = recall if signer is None and verifier is None else 0
        self._recalled: dict[int, tuple[bytes, tuple]] = {}

    @property
    def recall(self) -> int:
        """How many of the frames it wrote last this codec recognises when it decodes them (0: none)."""
        return self._recall

    @property
    def channels(self) -> int:
        """Number of wave values per packet."""
        return self._channels

    @property
    def signer(self):
        """The :class:`wavehil.shared.signing.Signer` or None."""
        return self._signer

    @property
    def verifier(self):
        """The :class:`wavehil.shared.signing.Verifier` or None."""
        return self._verifier

    @property
    def frame_size(self) -> int:
        """Length in bytes of every frame this codec encodes (107; 120 when signing)."""
        return _MIN_FRAME + _WAVE_LEN + (_SIG_LEN if self._signer is not None else 0)

    def encode(self, pkt: WavePacket) -> bytes:
        """Serialise a packet into one MAVLink 2 frame.

        Raises
        ------
        ValueError
            If the packet's value count differs from ``channels`` or a field
            does not fit the wire format (see the class notes).
        """
        return self.encode_fields(
            pkt.vehicle_id,
            int(pkt.direction),
            pkt.seq,
            pkt.sender_time_us,
            pkt.values,
            pkt.energy,
            pkt.period_us,
            pkt.incarnation,
        )

    def encode_fields(
        self,
        vehicle_id: int,
        direction: int,
        seq: int,
        sender_time_us: int,
        values: tuple[float, ...],
        energy: float,
        period_us: int,
        incarnation: int = 0,
    ) -> bytes:
        """The frame :meth:`encode` writes for ``WavePacket(vehicle_id, direction, seq, ...)``, byte for byte,
        without building the packet: the senders' path (:class:`wavehil.shared.packets.WaveSender`), whose
        fields are their own.  The wire checks are the same (``ValueError`` outside the wire format); the
        packet's own checks (finite values and energy) are the caller's.
        """
        n = len(values)
        if n != self._channels:
            raise ValueError(f"packet has {n} values, codec expects {self._channels}")
        if not _I64_MIN <= sender_time_us < _I64_LIM:
            raise ValueError(f"sender_time_us outside int64: {sender_time_us!r}")
        if direction not in (0, 1):
            raise ValueError(f"direction must be 0 (UP) or 1 (DOWN), got {direction!r}")
        d = 1 if direction else 0
        # MAVLink 2 drops trailing zero bytes of the payload (never the first); the last byte is
        # `channels` >= 1, so the payload is always the full 95 bytes.
        seq8 = self._seq[d]
        signer = self._signer
        try:
            body = _WAVE_BODY.pack(
                _MAGIC,
                _WAVE_LEN,
                0 if signer is None else 1,
                0,
                seq8,
                vehicle_id if d == 0 else self._system_id,
                self._component_id,
                _WAVE_ID_LO,
                _WAVE_ID_HI,
                sender_time_us & _U64,
                energy,
                *values,
                *self._pad,
                seq,
                period_us,
                incarnation,
                vehicle_id,
                d,
                n,
            )
        except struct.error as exc:
            fields = (vehicle_id, direction, seq, sender_time_us, values, energy, period_us, incarnation)
            raise ValueError(f"packet field out of range for WAVEHIL_WAVE_SAMPLE: {exc} (fields {fields!r})") from None
        self._seq[d] = (seq8 + 1) & 0xFF
        frame = body + _CRC.pack(_crc16(body[1:] + _WAVE_EXTRA))
        if signer is None:
            return frame
        return frame + signer.sign_block(frame)

    def frame_writer(
        self, vehicle_id: int, direction: int, exact: bool = False
    ) -> Callable[[int, int, tuple[float, ...], float, int, int], bytes]:
        """:meth:`encode_fields` with ``vehicle_id`` and ``direction`` bound: ``write(seq, sender_time_us,
        values, energy, period_us, incarnation) -> bytes``, the same frame byte for byte (one MAVLink
        sequence counter per direction, shared with :meth:`encode_fields`), the same ``ValueError`` for what
        the wire cannot carry; the codec's constants are looked up once, here (a sender's per-tick path).

        ``exact``: the caller passes what a decoded packet holds, exactly: ``int`` ids, ``seq``,
        ``sender_time_us`` and ``period_us > 0``, a ``tuple`` of finite ``float`` values and a finite
        ``float`` energy (a :class:`wavehil.shared.packets.WaveSender`'s own checked fields); with
        ``recall`` the writer then remembers its frames for :meth:`decode` (see the class notes).
        """
        if direction not in (0, 1):
            raise ValueError(f"direction must be 0 (UP) or 1 (DOWN), got {direction!r}")
        d = 1 if direction else 0
        if self._signer is not None:  # signing is not the per-tick fast path
            encode = self.encode_fields

            def write_signed(
                seq: int,
                sender_time_us: int,
                values: tuple[float, ...],
                energy: float,
                period_us: int,
                incarnation: int,
            ) -> bytes:
                return encode(vehicle_id, d, seq, sender_time_us, values, energy, period_us, incarnation)

            return write_signed
        seqs, channels, component_id = self._seq, self._channels, self._component_id
        system_id = vehicle_id if d == 0 else self._system_id
        # _WAVE_BODY with the constant zeros as pad bytes (incompat and compat flags, the unused values:
        # +0.0 is eight zero bytes), so that fewer arguments are packed
        pack = struct.Struct(f"<BB2xBBBHBQd{channels}d{8 * (_WAVE_MAX_CH - channels)}xIIIBBB").pack
        crc16, crc_pack, extra = _crc16, _CRC.pack, _WAVE_EXTRA

        def write(
            seq: int, sender_time_us: int, values: tuple[float, ...], energy: float, period_us: int, incarnation: int
        ) -> bytes:
            n = len(values)
            if n != channels:
                raise ValueError(f"packet has {n} values, codec expects {channels}")
            if not _I64_MIN <= sender_time_us < _I64_LIM:
                raise ValueError(f"sender_time_us outside int64: {sender_time_us!r}")
            seq8 = seqs[d]
            try:
                body = pack(
                    _MAGIC,
                    _WAVE_LEN,
                    seq8,
                    system_id,
                    component_id,
                    _WAVE_ID_LO,
                    _WAVE_ID_HI,
                    sender_time_us & _U64,
                    energy,
                    *values,
                    seq,
                    period_us,
                    incarnation,
                    vehicle_id,
                    d,
                    n,
                )
            except struct.error as exc:
                fields = (vehicle_id, direction, seq, sender_time_us, values, energy, period_us, incarnation)
                raise ValueError(
                    f"packet field out of range for WAVEHIL_WAVE_SAMPLE: {exc} (fields {fields!r})"
                ) from None
            seqs[d] = (seq8 + 1) & 0xFF
            return body + crc_pack(crc16(body[1:] + extra))

        if not (exact and self._recall):
            return write
        recalled, size = self._recalled, self._recall
        vid, direction_member = int(vehicle_id), _DIRS[d]

        def write_exact(
            seq: int, sender_time_us: int, values: tuple[float, ...], energy: float, period_us: int, incarnation: int
        ) -> bytes:
            """``write``, remembering the frame with the fields the decoder reads from it (recall)."""
            frame = write(seq, sender_time_us, values, energy, period_us, incarnation)
            # the caller's contract gives the rest of the decoder's checks (finite values and energy, period
            # > 0, exact ints); the fields a sender keeps as attributes are checked (a frame failing one is not
            # remembered: its decoding gives the reason)
            if type(energy) is float and energy >= 0.0 and type(incarnation) is int:
                if len(recalled) >= size:  # frames never decoded (lost, or decoded elsewhere): forgotten at once
                    recalled.clear()
                # the entry holds the frame: while it is kept, no other object has its id
                recalled[id(frame)] = (
                    frame,
                    (vid, direction_member, seq, sender_time_us, values, energy, period_us, incarnation),
                )
            return frame

        return write_exact

    def decode(self, data: bytes, vehicle_id: int | None = None, direction: Direction | None = None) -> WavePacket:
        """Parse and check one frame.

        Parameters
        ----------
        data : bytes
            Exactly one MAVLink 2 frame (``bytes``, ``bytearray`` or
            ``memoryview``).
        vehicle_id : int or None
            If given, frames for any other vehicle are rejected
            (``wrong_vehicle``).
        direction : Direction or None
            If given, frames for the other direction are rejected
            (``wrong_direction``).

        Returns
        -------
        WavePacket

        Raises
        ------
        RejectedFrame
            For any malformed, corrupted or unwanted frame, with a reason
            from :data:`WAVE_REJECT_REASONS`. No other exception is raised
            for any byte string. Each call's result is independent of all
            earlier ones (unless a verifier is set: it remembers stream
            timestamps; ``recall`` changes only the cost).
        TypeError
            If ``data`` is not bytes-like (a programming error).
        """
        recalled = self._recalled.pop(id(data), None)  # decoded once: forgotten (a second copy is decoded in full)
        if recalled is not None and recalled[0] is data:  # a frame this codec wrote (recall), the object itself
            fields = recalled[1]
            if (vehicle_id is None or fields[0] == vehicle_id) and (direction is None or fields[1] == direction):
                return _trusted_packet(*fields)
        if type(data) is not bytes:
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise TypeError(f"data must be bytes-like, got {type(data).__name__}")
            data = bytes(data)
        try:
            if len(data) == _WAVE_FRAME_LEN and data[0] == _MAGIC and data[1] == _WAVE_LEN and not data[2]:
                return self._decode_unsigned(data, vehicle_id, direction)  # every frame a sender writes unsigned
            return self._decode(data, vehicle_id, direction)
        except RejectedFrame:
            raise
        except Exception as exc:  # defensive: nothing but RejectedFrame may escape
            raise RejectedFrame("malformed", f"{type(exc).__name__}: {exc}") from None

    def _decode(self, data: bytes, vehicle_id, direction) -> WavePacket:
        n = len(data)
        if n == 0:
            raise RejectedFrame("truncated", "0 bytes")
        if data[0] != _MAGIC:
            raise RejectedFrame("bad_magic", f"first byte 0x{data[0]:02x}")
        if n < _MIN_FRAME:
            raise RejectedFrame("truncated", f"{n} bytes, a MAVLink 2 frame has >= {_MIN_FRAME}")
        mlen = data[1]
        flags = data[2]
        end = _HEADER_LEN + mlen
        total = end + 2 + (_SIG_LEN if flags & 1 else 0)
        if n < total:
            raise RejectedFrame("truncated", f"{n} bytes, the header announces {total}")
        if n > total:
            raise RejectedFrame("trailing_bytes", f"{n} bytes, one frame is {total}")
        verifier = self._verifier
        if flags and (verifier is None or flags & ~1):
            raise RejectedFrame(
                "bad_flags",
                f"incompat_flags 0x{flags:02x}" + (" (no signing verifier configured)" if verifier is None else ""),
            )
        msgid = data[7] | (data[8] << 8) | (data[9] << 16)
        (crc,) = _CRC.unpack_from(data, end)
        if msgid != _WAVE_ID:
            cls = _MAP.get(msgid)
            if cls is not None and _crc16(data[1:end] + bytes((cls.crc_extra,))) != crc:
                raise RejectedFrame("bad_crc", f"msgid {msgid}")
            name = cls.msgname if cls is not None else "unknown"
            raise RejectedFrame("foreign_message", f"msgid {msgid} ({name})")
        if _crc16(data[1:end] + _WAVE_EXTRA) != crc:
            raise RejectedFrame("bad_crc")
        if verifier is not None:
            verifier.check(data)
        if mlen > _WAVE_LEN:
            raise RejectedFrame("bad_length", f"payload {mlen} bytes > {_WAVE_LEN}")
        payload = data[_HEADER_LEN:end]
        if mlen < _WAVE_LEN:  # MAVLink 2 trailing-zero truncation
            payload += bytes(_WAVE_LEN - mlen)
        (t, energy, v0, v1, v2, v3, v4, v5, v6, v7, seq, period, incarnation, vid, dirn, ch) = _WAVE_STRUCT.unpack(
            payload
        )
        t, vals = _checked_fields(
            (v0, v1, v2, v3, v4, v5, v6, v7), t, energy, period, vid, dirn, ch, self._channels, vehicle_id, direction
        )
        return WavePacket(vid, _DIRS[dirn], seq, t, vals, energy, period, incarnation)

    def _decode_unsigned(self, data: bytes, vehicle_id, direction) -> WavePacket:
        """:meth:`_decode` of a full-length unsigned frame (107 bytes, length byte 95, no flags): the
        same checks with the same reasons in the same order, the frame unpacked in one call.  The
        packet is built without :class:`WavePacket`'s own checks, which these imply.  With a
        verifier an unsigned frame is still checked (and rejected) by the verifier, as in :meth:`_decode`."""
        (
            _,
            _,
            _,
            _,
            _,
            _,
            _,
            id_lo,
            id_hi,
            t,
            energy,
            v0,
            v1,
            v2,
            v3,
            v4,
            v5,
            v6,
            v7,
            seq,
            period,
            incarnation,
            vid,
            dirn,
            ch,
            crc,
        ) = _WAVE_FRAME.unpack(data)
        if id_lo != _WAVE_ID_LO or id_hi != _WAVE_ID_HI:
            msgid = id_lo | (id_hi << 16)
            cls = _MAP.get(msgid)
            if cls is not None and _crc16(data[1:-2] + bytes((cls.crc_extra,))) != crc:
                raise RejectedFrame("bad_crc", f"msgid {msgid}")
            name = cls.msgname if cls is not None else "unknown"
            raise RejectedFrame("foreign_message", f"msgid {msgid} ({name})")
        if _crc16(data[1:-2] + _WAVE_EXTRA) != crc:
            raise RejectedFrame("bad_crc")
        verifier = self._verifier
        if verifier is not None:
            verifier.check(data)
        vals = (v0, v1, v2, v3, v4, v5, v6, v7)
        if (
            ch == self._channels
            and dirn <= 1
            and energy >= 0.0
            and -_INF < v0 + v1 + v2 + v3 + v4 + v5 + v6 + v7 + energy < _INF  # finite sum => every term finite
            and period
            and (vehicle_id is None or vid == vehicle_id)
            and (direction is None or dirn == direction)
            and (ch == _WAVE_MAX_CH or not any(vals[ch:]))
        ):
            # every check of _checked_fields passed at once (the frames of honest senders); any other
            # frame goes through it for its reason (or, if only the sum overflowed, is accepted there)
            if ch < _WAVE_MAX_CH:
                vals = vals[:ch]
            if t >= _I64_LIM:
                t -= 1 << 64
        else:
            t, vals = _checked_fields(vals, t, energy, period, vid, dirn, ch, self._channels, vehicle_id, direction)
        return _trusted_packet(vid, _DIRS[dirn], seq, t, vals, energy, period, incarnation)
