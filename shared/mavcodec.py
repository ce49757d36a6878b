"""MAVLink 2 wire format for wavehil (docs/architecture.md §3, §4).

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

Wave-sample frame (``WAVEHIL_WAVE_SAMPLE``, payload 91 bytes, frame 103 bytes)::

    header  0xFD len incompat=0 compat=0 seq sysid compid msgid(3, LE)
    payload time_usec u64, energy f64, values f64[8], seq u32, period_us u32,
            vehicle_id u8, direction u8, channels u8      (MAVLink size order)
    crc     CRC-16/MCRF4XX over header[1:] + payload + CRC_EXTRA

Rejection reasons of :meth:`MavlinkWaveCodec.decode`, in the order the checks
run, are :data:`WAVE_REJECT_REASONS`; :meth:`MavEndpoint.parse` counts
:data:`PARSE_REJECT_REASONS`.
"""

from __future__ import annotations

import inspect
import math
import struct
from functools import lru_cache
from typing import Any

from wavehil.shared.mavlink import wavehil_v20 as mav
from wavehil.shared.options import ControllerKind, FailsafeAction, JitterDist, ModelVariant, Verdict, choices
from wavehil.shared.receivers import ReceiverPolicy
from wavehil.shared.samples import Direction, WavePacket
from wavehil.shared.packets import REJECT_REASONS, RejectCounter, RejectedFrame

__all__ = [
    "CONTROLLERS",
    "DIRECTIONS",
    "FAILSAFES",
    "JITTER_DISTS",
    "LINK_CONFIG_FLAGS",
    "MODELS",
    "PARSE_REJECT_REASONS",
    "RECEIVERS",
    "TYPE_MASK_POSITION_YAW",
    "UNCHANGED_U8",
    "UNCHANGED_U16",
    "VERDICTS",
    "WAVE_REJECT_REASONS",
    "MavEndpoint",
    "MavlinkWaveCodec",
    "controller_code",
    "controller_name",
    "direction_code",
    "direction_name",
    "enum_code",
    "enum_name",
    "failsafe_code",
    "failsafe_name",
    "jitter_dist_code",
    "jitter_dist_name",
    "link_config_changes",
    "mav",
    "mode_changes",
    "model_code",
    "model_name",
    "receiver_code",
    "receiver_name",
    "verdict_code",
    "verdict_name",
]

#: Reasons :meth:`MavlinkWaveCodec.decode` gives, in the order the checks run (defined, with
#: what each means, as :data:`wavehil.shared.packets.REJECT_REASONS`).
WAVE_REJECT_REASONS: tuple[str, ...] = REJECT_REASONS

#: Reasons :meth:`MavEndpoint.parse` counts in :attr:`MavEndpoint.rejects`.
PARSE_REJECT_REASONS: tuple[str, ...] = (
    "bad_type",         # the payload is not bytes-like
    "bad_magic",        # a run of bytes not starting a MAVLink 2 frame (counted once per run)
    "truncated",        # the payload ends inside a frame (counted once; parsing stops there)
    "bad_flags",        # incompat_flags != 0 (signed frames, unknown incompatible features)
    "unknown_message",  # message id not in the dialect (CRC cannot be checked)
    "bad_crc",          # CRC mismatch; the frame's declared length is skipped
    "unsigned",         # with a verifier: frame not signed (and unsigned frames not allowed)
    "bad_signature",    # with a verifier: signature does not match the key
    "replayed",         # with a verifier: timestamp not newer than the stream's last verified one
    "stale_timestamp",  # with a verifier: a new stream > 60 s behind the verifier's clock
    "bad_payload",      # pymavlink could not unpack the payload
    "malformed",        # anything else (defensive; not expected)
)

_MAGIC = mav.PROTOCOL_MARKER_V2          # 0xFD
_HEADER_LEN = mav.HEADER_LEN_V2          # 10
_SIG_LEN = mav.MAVLINK_SIGNATURE_BLOCK_LEN
_MIN_FRAME = _HEADER_LEN + 2
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_U64 = (1 << 64) - 1
_I64_MIN = -(1 << 63)
_I64_LIM = 1 << 63
_MAP = mav.mavlink_map

if mav.mcrf4xx is not None:  # fastcrc, the normal case
    _mcrf4xx = mav.mcrf4xx

    def _crc16(buf) -> int:
        return _mcrf4xx(buf, 0xFFFF)
else:  # pragma: no cover - pure-Python fallback of the generated module
    def _crc16(buf) -> int:
        return mav.x25crc(bytes(buf)).crc

_WAVE = mav.MAVLink_wavehil_wave_sample_message
_WAVE_ID = _WAVE.id
_WAVE_STRUCT = _WAVE.unpacker
_WAVE_LEN = _WAVE_STRUCT.size
_WAVE_MAX_CH = 8
_WAVE_EXTRA = bytes((_WAVE.crc_extra,))
if (_WAVE.ordered_fieldnames != ["time_usec", "energy", "values", "seq", "period_us",
                                 "vehicle_id", "direction", "channels"]
        or _WAVE_STRUCT.format != "<Qd8dIIBBB"):  # pragma: no cover - guards a dialect edit
    raise ImportError("WAVEHIL_WAVE_SAMPLE layout changed: update shared/mavcodec.py")
_DIRS = (Direction.UP, Direction.DOWN)
_ZERO_PAD = tuple((0.0,) * k for k in range(_WAVE_MAX_CH + 1))


# --------------------------------------------------------------------------- enums <-> strings
def _wire_names(xml_enum: str, values) -> tuple[str, ...]:
    """The project names ``values`` ordered by their wire code in the dialect's ``xml_enum``.

    An entry ``WAVEHIL_X_FLY_AWAY`` matches the name ``"fly-away"`` (upper case, ``-`` as ``_``).
    The dialect and the project must list the same names, codes 0..n-1: this is checked at
    import, so an edit of either side that is not mirrored in the other fails loudly.
    """
    xml = {v: e.name for v, e in mav.enums[xml_enum].items() if not e.name.endswith("_ENUM_END")}
    by_entry = {f"{xml_enum}_{_norm(str(n)).upper()}": str(n) for n in values}
    if sorted(xml) != list(range(len(xml))) or set(xml.values()) != set(by_entry):
        raise ImportError(f"{xml_enum} in wavehil.xml {sorted(xml.values())} differs from the project's "
                          f"names {sorted(by_entry)}: update the dialect or the enum")
    return tuple(by_entry[xml[code]] for code in range(len(xml)))


def _norm(name: str) -> str:
    return name.strip().lower().replace("-", "_")


#: Names used throughout the project, from their enums (wavehil.shared.options,
#: wavehil.shared.receivers), indexed by the wire code of the matching WAVEHIL_* enum.
CONTROLLERS: tuple[str, ...] = _wire_names("WAVEHIL_CONTROLLER", choices(ControllerKind))
RECEIVERS: tuple[str, ...] = _wire_names("WAVEHIL_RECEIVER", choices(ReceiverPolicy))
MODELS: tuple[str, ...] = _wire_names("WAVEHIL_MODEL", choices(ModelVariant))
VERDICTS: tuple[str, ...] = _wire_names("WAVEHIL_VERDICT", choices(Verdict))
JITTER_DISTS: tuple[str, ...] = _wire_names("WAVEHIL_JITTER_DIST", choices(JitterDist))
FAILSAFES: tuple[str, ...] = _wire_names("WAVEHIL_FAILSAFE", choices(FailsafeAction))
#: Direction has no project enum for "both" (shared.samples.Direction is a packet's up/down).
DIRECTIONS: tuple[str, ...] = _wire_names("WAVEHIL_DIRECTION", [d.name.lower() for d in Direction] + ["both"])

_ENUM_TABLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "controller": ("WAVEHIL_CONTROLLER", CONTROLLERS),
    "receiver": ("WAVEHIL_RECEIVER", RECEIVERS),
    "model": ("WAVEHIL_MODEL", MODELS),
    "verdict": ("WAVEHIL_VERDICT", VERDICTS),
    "jitter_dist": ("WAVEHIL_JITTER_DIST", JITTER_DISTS),
    "failsafe": ("WAVEHIL_FAILSAFE", FAILSAFES),
    "direction": ("WAVEHIL_DIRECTION", DIRECTIONS),
}

#: Wire value meaning "leave unchanged" in WAVEHIL_MODE (controller, receiver)
#: and in its uint16 field playout_d.
UNCHANGED_U8 = 255
UNCHANGED_U16 = 65535


def enum_name(kind: str, code: int) -> str:
    """Return the project name of a wire enum code.

    ``kind`` is one of ``controller``, ``receiver``, ``model``, ``verdict``,
    ``jitter_dist``, ``failsafe``, ``direction``. Names are the project's spellings
    (``wavehil.shared.options.Verdict`` values, e.g. ``"fly-away"``).

    Raises
    ------
    ValueError
        For an unknown kind or code.

    Examples
    --------
    >>> enum_name("verdict", 4), enum_name("receiver", 3)
    ('fly-away', 'hold_last')
    """
    try:
        names = _ENUM_TABLES[kind][1]
    except KeyError:
        raise ValueError(f"unknown enum kind {kind!r}; one of {sorted(_ENUM_TABLES)}") from None
    if isinstance(code, bool) or not isinstance(code, int) or not 0 <= code < len(names):
        raise ValueError(f"{kind} code must be an integer in 0..{len(names) - 1}, got {code!r}")
    return names[code]


def enum_code(kind: str, value: Any) -> int:
    """Return the wire code of a name (or pass a valid code through).

    Accepts a string (case-insensitive; ``-`` and ``_`` are equivalent, so
    ``"fly_away"`` and ``"fly-away"`` both work), an ``enum.Enum`` member whose
    value is such a string (``ControllerKind.NAIVE``, ``ReceiverPolicy.ZERO``,
    ``Verdict.TILT``, ``Direction.DOWN``), or an integer code.

    Raises
    ------
    ValueError
        For an unknown kind, name or code.

    Examples
    --------
    >>> enum_code("controller", "naive"), enum_code("verdict", "FLY_AWAY"), enum_code("model", 1)
    (1, 4, 1)
    """
    try:
        names = _ENUM_TABLES[kind][1]
    except KeyError:
        raise ValueError(f"unknown enum kind {kind!r}; one of {sorted(_ENUM_TABLES)}") from None
    raw = value
    if isinstance(value, int) and not isinstance(value, bool):
        if 0 <= value < len(names):
            return int(value)
        raise ValueError(f"{kind} code must be in 0..{len(names) - 1}, got {raw!r}")
    value = getattr(value, "value", value)
    if isinstance(value, str):
        key = _norm(value)
        for i, n in enumerate(names):
            if _norm(n) == key:
                return i
    raise ValueError(f"unknown {kind} {raw!r}; one of {list(names)}")


def controller_name(code: int) -> str:
    """``WAVEHIL_CONTROLLER`` code -> ``"passive"``/``"naive"`` (``ControllerKind`` values)."""
    return enum_name("controller", code)


def controller_code(name: Any) -> int:
    """``"passive"``/``"naive"`` (or a ``ControllerKind``) -> ``WAVEHIL_CONTROLLER`` code."""
    return enum_code("controller", name)


def receiver_name(code: int) -> str:
    """``WAVEHIL_RECEIVER`` code -> ``ReceiverPolicy`` value (``"zero"``, ``"budget"``, ...)."""
    return enum_name("receiver", code)


def receiver_code(name: Any) -> int:
    """``ReceiverPolicy`` value or member -> ``WAVEHIL_RECEIVER`` code."""
    return enum_code("receiver", name)


def model_name(code: int) -> str:
    """``WAVEHIL_MODEL`` code -> ``"exact"``/``"paper"``."""
    return enum_name("model", code)


def model_code(name: Any) -> int:
    """``"exact"``/``"paper"`` -> ``WAVEHIL_MODEL`` code."""
    return enum_code("model", name)


def verdict_name(code: int) -> str:
    """``WAVEHIL_VERDICT`` code -> ``Verdict`` value (``"ok"``, ..., ``"fly-away"``)."""
    return enum_name("verdict", code)


def verdict_code(name: Any) -> int:
    """``Verdict`` value or member (``"fly_away"`` also accepted) -> ``WAVEHIL_VERDICT`` code."""
    return enum_code("verdict", name)


def jitter_dist_name(code: int) -> str:
    """``WAVEHIL_JITTER_DIST`` code -> ``"uniform"``, ``"normal"``, ``"pareto"``, ``"paretonormal"``."""
    return enum_name("jitter_dist", code)


def jitter_dist_code(name: Any) -> int:
    """Jitter distribution name -> ``WAVEHIL_JITTER_DIST`` code."""
    return enum_code("jitter_dist", name)


def failsafe_name(code: int) -> str:
    """``WAVEHIL_FAILSAFE`` code -> ``FailsafeAction`` value (``"none"``, ``"hold"``, ``"rtl"``, ``"land"``)."""
    return enum_name("failsafe", code)


def failsafe_code(name: Any) -> int:
    """``FailsafeAction`` value or member -> ``WAVEHIL_FAILSAFE`` code."""
    return enum_code("failsafe", name)


def direction_name(code: int) -> str:
    """``WAVEHIL_DIRECTION`` code -> ``"up"``, ``"down"``, ``"both"``."""
    return enum_name("direction", code)


def direction_code(name: Any) -> int:
    """``"up"``/``"down"``/``"both"`` or a :class:`Direction` -> ``WAVEHIL_DIRECTION`` code."""
    return enum_code("direction", name)


# --------------------------------------------------------------------------- wave codec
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
        Sign every encoded frame (116 bytes instead of 103).
    verifier : wavehil.shared.signing.Verifier or None
        Verify every decoded frame (see the module docstring); without one,
        signed frames are rejected as ``bad_flags``.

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

    __slots__ = ("_channels", "_system_id", "_component_id", "_seq", "_pad", "_signer", "_verifier")

    def __init__(self, channels: int = 4, system_id: int = 1, component_id: int = 1,
                 signer=None, verifier=None) -> None:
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
        """Length in bytes of every frame this codec encodes (103; 116 when signing)."""
        return _MIN_FRAME + _WAVE_LEN + (_SIG_LEN if self._signer is not None else 0)

    def encode(self, pkt: WavePacket) -> bytes:
        """Serialise a packet into one MAVLink 2 frame.

        Raises
        ------
        ValueError
            If the packet's value count differs from ``channels`` or a field
            does not fit the wire format (see the class notes).
        """
        vals = pkt.values
        n = len(vals)
        if n != self._channels:
            raise ValueError(f"packet has {n} values, codec expects {self._channels}")
        t = pkt.sender_time_us
        if not _I64_MIN <= t < _I64_LIM:
            raise ValueError(f"sender_time_us outside int64: {t!r}")
        d = int(pkt.direction)
        try:
            payload = _WAVE_STRUCT.pack(t & _U64, pkt.energy, *vals, *self._pad, pkt.seq,
                                        pkt.period_us, pkt.vehicle_id, d, n)
        except struct.error as exc:
            raise ValueError(f"packet field out of range for WAVEHIL_WAVE_SAMPLE: {exc} "
                             f"(packet {pkt!r})") from None
        # MAVLink 2 drops trailing zero bytes of the payload (never the first).
        # The last byte is `channels` >= 1, so nothing is dropped in practice.
        if payload[-1] == 0:  # pragma: no cover - unreachable with channels >= 1
            payload = payload.rstrip(b"\x00") or payload[:1]
        seq = self._seq[d]
        self._seq[d] = (seq + 1) & 0xFF
        signer = self._signer
        header = _HEADER.pack(_MAGIC, len(payload), 0 if signer is None else 1, 0, seq,
                              pkt.vehicle_id if d == 0 else self._system_id,
                              self._component_id, _WAVE_ID & 0xFFFF, _WAVE_ID >> 16)
        body = header + payload
        frame = body + _CRC.pack(_crc16(body[1:] + _WAVE_EXTRA))
        if signer is None:
            return frame
        return frame + signer.sign_block(frame)

    def decode(self, data: bytes, vehicle_id: int | None = None,
               direction: Direction | None = None) -> WavePacket:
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
            for any byte string. Each call is independent of all earlier
            ones (unless a verifier is set: it remembers stream
            timestamps).
        TypeError
            If ``data`` is not bytes-like (a programming error).
        """
        if type(data) is not bytes:
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise TypeError(f"data must be bytes-like, got {type(data).__name__}")
            data = bytes(data)
        try:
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
            raise RejectedFrame("bad_flags", f"incompat_flags 0x{flags:02x}" +
                                (" (no signing verifier configured)" if verifier is None else ""))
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
        (t, energy, v0, v1, v2, v3, v4, v5, v6, v7,
         seq, period, vid, dirn, ch) = _WAVE_STRUCT.unpack(payload)
        vals = (v0, v1, v2, v3, v4, v5, v6, v7)
        if ch != self._channels:
            raise RejectedFrame("bad_channels", f"{ch} channels, expected {self._channels}")
        if ch < _WAVE_MAX_CH and any(vals[ch:]):
            raise RejectedFrame("bad_channels", f"non-zero value beyond channel {ch}")
        if dirn > 1:
            raise RejectedFrame("bad_direction", str(dirn))
        vals = vals[:ch]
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
        return WavePacket(vid, _DIRS[dirn], seq, t, vals, energy, period)


# --------------------------------------------------------------------------- endpoint
#: SET_POSITION_TARGET_LOCAL_NED type_mask for "position + yaw" (ignore
#: velocity, acceleration and yaw rate): 8|16|32|64|128|256|2048 = 2552.
TYPE_MASK_POSITION_YAW = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)

#: LINK_CONFIG field -> WAVEHIL_LINK_CONFIG_FLAG bit.
LINK_CONFIG_FLAGS: dict[str, int] = {
    "delay_ms": mav.WAVEHIL_LINK_CONFIG_FLAG_DELAY,
    "jitter_ms": mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER,
    "loss": mav.WAVEHIL_LINK_CONFIG_FLAG_LOSS,
    "loss_corr": mav.WAVEHIL_LINK_CONFIG_FLAG_LOSS_CORR,
    "duplicate": mav.WAVEHIL_LINK_CONFIG_FLAG_DUPLICATE,
    "corrupt": mav.WAVEHIL_LINK_CONFIG_FLAG_CORRUPT,
    "rate_kbps": mav.WAVEHIL_LINK_CONFIG_FLAG_RATE,
    "ge_p": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "ge_r": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "ge_loss_bad": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "ge_loss_good": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "jitter_dist": mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER_DIST,
    "reorder": mav.WAVEHIL_LINK_CONFIG_FLAG_REORDER,
    "blackout_s": mav.WAVEHIL_LINK_CONFIG_FLAG_BLACKOUT,
    "jitter_corr": mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER_CORR,
    "queue_limit": mav.WAVEHIL_LINK_CONFIG_FLAG_QUEUE_LIMIT,
}

_ENUM_FIELDS = {"controller", "receiver", "model", "verdict", "jitter_dist", "direction"}


@lru_cache(maxsize=None)
def _field_info(cls) -> tuple[dict[str, int], frozenset[str]]:
    """(array length by field, fields whose constructor argument has a default)."""
    params = inspect.signature(cls.__init__).parameters
    optional = frozenset(n for n, p in params.items() if p.default is not inspect.Parameter.empty)
    return dict(zip(cls.ordered_fieldnames, cls.array_lengths)), optional


def _f32(x: float) -> float:
    """The float64 nearest the decimal a human meant for a float32 field.

    ``float32(0.1)`` arrives as 0.10000000149011612; this returns the shortest
    decimal that rounds to the same float32 (0.1).
    """
    if not math.isfinite(x):
        return x
    bits = struct.pack("<f", x)
    for digits in range(1, 10):
        y = float(f"{x:.{digits}g}")
        try:
            if struct.pack("<f", y) == bits:
                return y
        except OverflowError:   # near the float32 maximum a short decimal can round past it
            continue
    return x  # pragma: no cover - 9 digits always round-trip a float32


def link_config_changes(msg) -> dict[str, Any]:
    """Decode a ``WAVEHIL_LINK_CONFIG`` message into the changes it requests.

    Returns a dict with the keys ``vehicle_id`` (int), ``directions`` (a
    tuple of :class:`Direction`, both for direction 2), ``reset`` (bool), and
    only the *flagged* parameters, named like ``wavehil.netem.model.LinkProfile``
    fields: ``delay_ms``, ``jitter_ms``, ``jitter_dist`` (str), ``jitter_corr``,
    ``reorder`` (bool), ``loss``, ``loss_corr``, ``duplicate``, ``corrupt``,
    ``rate_kbps`` (None = unlimited), ``queue_limit`` (int),
    ``gilbert_elliott`` (dict ``p, r, loss_bad, loss_good`` or None), plus
    ``blackout_s`` (start a blackout now). Flagging ``loss`` without the GE
    group sets ``gilbert_elliott`` to None (back to Bernoulli loss). Float32
    fields are returned as the shortest decimal they encode (0.1, not
    0.10000000149).

    Raises
    ------
    ValueError
        If the message is not a ``WAVEHIL_LINK_CONFIG`` or has an unknown
        direction or jitter distribution code.
    """
    if getattr(msg, "id", None) != mav.MAVLINK_MSG_ID_WAVEHIL_LINK_CONFIG:
        raise ValueError(f"not a WAVEHIL_LINK_CONFIG message: {msg!r}")
    d = msg.direction
    if d == mav.WAVEHIL_DIRECTION_BOTH:
        dirs: tuple[Direction, ...] = (Direction.UP, Direction.DOWN)
    elif d in (0, 1):
        dirs = (_DIRS[d],)
    else:
        raise ValueError(f"WAVEHIL_LINK_CONFIG.direction must be 0, 1 or 2, got {d}")
    flags = msg.flags
    out: dict[str, Any] = {"vehicle_id": msg.vehicle_id, "directions": dirs, "reset": bool(msg.reset)}
    for name in ("delay_ms", "jitter_ms", "loss", "loss_corr", "duplicate", "corrupt",
                 "blackout_s", "jitter_corr"):
        if flags & LINK_CONFIG_FLAGS[name]:
            out[name] = _f32(getattr(msg, name))
    if flags & LINK_CONFIG_FLAGS["rate_kbps"]:
        r = _f32(msg.rate_kbps)
        out["rate_kbps"] = r if r > 0 else None
    if flags & LINK_CONFIG_FLAGS["jitter_dist"]:
        out["jitter_dist"] = enum_name("jitter_dist", msg.jitter_dist)
    if flags & LINK_CONFIG_FLAGS["reorder"]:
        out["reorder"] = bool(msg.reorder)
    if flags & LINK_CONFIG_FLAGS["queue_limit"]:
        out["queue_limit"] = int(msg.queue_limit)
    if flags & mav.WAVEHIL_LINK_CONFIG_FLAG_GE:
        ge = {"p": _f32(msg.ge_p), "r": _f32(msg.ge_r),
              "loss_bad": _f32(msg.ge_loss_bad), "loss_good": _f32(msg.ge_loss_good)}
        out["gilbert_elliott"] = ge if any(ge.values()) else None
    elif flags & mav.WAVEHIL_LINK_CONFIG_FLAG_LOSS:
        out["gilbert_elliott"] = None
    return out


def mode_changes(msg) -> dict[str, Any]:
    """Decode a ``WAVEHIL_MODE`` message into the changes it requests.

    Returns ``{"vehicle_id": int}`` plus only the changed settings:
    ``controller`` and ``receiver`` as project names (str), ``epsilon``
    (float, > 0) and ``playout_d`` (int).

    Raises
    ------
    ValueError
        If the message is not a ``WAVEHIL_MODE``, or a code is unknown, or
        epsilon is negative or infinite.
    """
    if getattr(msg, "id", None) != mav.MAVLINK_MSG_ID_WAVEHIL_MODE:
        raise ValueError(f"not a WAVEHIL_MODE message: {msg!r}")
    out: dict[str, Any] = {"vehicle_id": msg.vehicle_id}
    if msg.controller != UNCHANGED_U8:
        out["controller"] = enum_name("controller", msg.controller)
    if msg.receiver != UNCHANGED_U8:
        out["receiver"] = enum_name("receiver", msg.receiver)
    eps = msg.epsilon
    if not (math.isnan(eps) or eps == 0.0):
        if not (math.isfinite(eps) and eps > 0.0):
            raise ValueError(f"WAVEHIL_MODE.epsilon must be > 0, NaN or 0, got {eps!r}")
        out["epsilon"] = _f32(eps)
    if msg.playout_d != UNCHANGED_U16:
        out["playout_d"] = int(msg.playout_d)
    return out


class MavEndpoint:
    """One MAVLink sender/receiver identity for a process.

    Parameters
    ----------
    system_id, component_id : int
        ``srcSystem``/``srcComponent`` of every frame this endpoint packs
        (vehicle: its vehicle id and ``MAV_COMP_ID_AUTOPILOT1`` = 1; ground
        station: 255 and ``MAV_COMP_ID_MISSIONPLANNER`` = 190 by MAVLink
        convention).
    signer : wavehil.shared.signing.Signer or None
        Sign every frame :meth:`pack` (and so every builder) returns.
    verifier : wavehil.shared.signing.Verifier or None
        Verify every frame :meth:`parse` sees; frames failing verification
        are dropped and counted in :attr:`rejects` by reason (``unsigned``,
        ``bad_signature``, ``replayed``, ``stale_timestamp``). Without one,
        signed frames are dropped as ``bad_flags``.

    Attributes
    ----------
    mav : wavehil.shared.mavlink.wavehil_v20.MAVLink
        The generated MAVLink object (``*_encode`` helpers build message
        objects for :meth:`pack`). Do not call its ``*_send`` helpers or
        ``parse_*`` methods through this endpoint.
    rejects : RejectCounter
        Bad frames seen by :meth:`parse`, by reason
        (:data:`PARSE_REJECT_REASONS`).
    received : int
        Messages returned by :meth:`parse` so far.

    Besides the explicit builders below, ``ep.<message>(...)`` exists for
    every message of the dialect (``ep.system_time(t_us, 0)``,
    ``ep.command_ack(...)``), taking the generated ``<message>_encode``
    arguments.

    Builders return the packed frame (``bytes``, one complete MAVLink 2
    frame, ready to be one Zenoh payload) and advance the MAVLink sequence
    number (mod 256). They raise ``ValueError``/``TypeError`` for bad
    arguments (unknown field, value out of range for its wire type); only
    :meth:`parse` is guaranteed never to raise. Not thread-safe.
    """

    def __init__(self, system_id: int = 1, component_id: int = 1, signer=None, verifier=None) -> None:
        for name, v in (("system_id", system_id), ("component_id", component_id)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise ValueError(f"{name} must be an integer in 0..255, got {v!r}")
        self.mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.rejects = RejectCounter()
        self.received = 0
        self.signer = signer
        self.verifier = verifier

    @property
    def system_id(self) -> int:
        return self.mav.srcSystem

    @property
    def component_id(self) -> int:
        return self.mav.srcComponent

    # ------------------------------------------------------------------ packing
    def pack(self, msg) -> bytes:
        """Pack a pymavlink message object into one MAVLink 2 frame.

        Uses this endpoint's system/component id and sequence number, then
        advances the sequence number mod 256.

        Raises
        ------
        ValueError
            If a field does not fit its wire type.
        """
        try:
            frame = msg.pack(self.mav)
        except (struct.error, IndexError, TypeError, AttributeError) as exc:
            raise ValueError(f"cannot pack {getattr(msg, 'msgname', msg)!r}: {exc}") from None
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.signer is not None:
            frame = self.signer.sign(frame, msg.crc_extra)
        return frame

    def build(self, msgname: str, **fields: Any) -> bytes:
        """Pack any dialect message by name from keyword arguments.

        Missing fields are 0 (arrays: all 0, strings: empty), or the
        generated constructor's default where it has one (extension fields,
        HEARTBEAT's mavlink_version = 3). Enum fields
        named ``controller``, ``receiver``, ``model``, ``verdict``,
        ``jitter_dist`` and ``direction`` of the ``WAVEHIL_*`` messages also
        accept project names (see :func:`enum_code`); integers are sent as
        they are (e.g. 255 = unchanged in ``WAVEHIL_MODE``). Arrays must have their
        declared length.

        Raises
        ------
        TypeError
            For an unknown message or field name.
        ValueError
            For a value that does not fit its wire type.
        """
        cls = _MESSAGES_BY_NAME.get(msgname.upper())
        if cls is None:
            raise TypeError(f"unknown MAVLink message {msgname!r}")
        unknown = set(fields).difference(cls.fieldnames)
        if unknown:
            raise TypeError(f"{cls.msgname} has no field(s) {sorted(unknown)}; "
                            f"fields are {cls.fieldnames}")
        custom = cls.msgname.startswith("WAVEHIL_")
        lengths, optional = _field_info(cls)
        args: dict[str, Any] = {}
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            length = lengths[name]
            if name not in fields:
                if name in optional:
                    continue
                if name == "mavlink_version":  # HEARTBEAT: uint8_t_mavlink_version
                    args[name] = 3
                elif ftype == "char":
                    args[name] = b""
                elif length:
                    args[name] = [0] * length
                else:
                    args[name] = 0
                continue
            value = fields[name]
            if custom and name in _ENUM_FIELDS and not isinstance(value, int):
                value = enum_code(name, value)  # names; integer codes go through as they are
            if ftype == "char":
                if isinstance(value, str):
                    value = value.encode("ascii", errors="replace")
                if not isinstance(value, (bytes, bytearray)) or len(value) > max(length, 1):
                    raise ValueError(f"{cls.msgname}.{name} must be at most {max(length, 1)} "
                                     f"bytes, got {value!r}")
                value = bytes(value)
            elif length:
                value = list(value)
                if len(value) != length:
                    raise ValueError(f"{cls.msgname}.{name} needs {length} values, got {len(value)}")
            args[name] = value
        return self.pack(cls(**args))

    def __getattr__(self, name: str):
        """Builders for every other dialect message: ``ep.system_time(t_us, 0)``.

        ``ep.<msg>(*args, **kw)`` packs ``ep.mav.<msg>_encode(*args, **kw)``
        (the generated encoder's positional arguments, in XML order) and
        returns the frame, like the explicit builders.
        """
        if name.startswith("_"):
            raise AttributeError(name)
        encode = getattr(self.__dict__.get("mav"), f"{name}_encode", None)
        if encode is None:
            raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r} "
                                 f"(and the dialect has no message {name.upper()!r})")

        def builder(*args: Any, **kwargs: Any) -> bytes:
            return self.pack(encode(*args, **kwargs))

        builder.__name__ = name
        builder.__doc__ = encode.__doc__
        return builder

    # ------------------------------------------------------------------ standard messages
    def heartbeat(self, type: int = mav.MAV_TYPE_QUADROTOR,  # noqa: A002 - MAVLink's name
                  autopilot: int = mav.MAV_AUTOPILOT_GENERIC, base_mode: int = 0,
                  custom_mode: int = 0, system_status: int = mav.MAV_STATE_ACTIVE) -> bytes:
        """HEARTBEAT (defaults: a generic quadrotor autopilot, active).

        A ground station sends ``type=mav.MAV_TYPE_GCS,
        autopilot=mav.MAV_AUTOPILOT_INVALID``.
        """
        return self.pack(self.mav.heartbeat_encode(type, autopilot, base_mode, custom_mode, system_status))

    def attitude(self, time_boot_ms: int, roll: float, pitch: float, yaw: float,
                 rollspeed: float, pitchspeed: float, yawspeed: float) -> bytes:
        """ATTITUDE: ms since boot, Euler angles in rad, body rates in rad/s."""
        return self.pack(self.mav.attitude_encode(time_boot_ms, roll, pitch, yaw,
                                                  rollspeed, pitchspeed, yawspeed))

    def local_position_ned(self, time_boot_ms: int, x: float, y: float, z: float,
                           vx: float, vy: float, vz: float) -> bytes:
        """LOCAL_POSITION_NED: ms since boot, position (N, E, D) in m, velocity in m/s."""
        return self.pack(self.mav.local_position_ned_encode(time_boot_ms, x, y, z, vx, vy, vz))

    def set_position_target_local_ned(self, time_boot_ms: int, target_system: int,
                                      n: float, e: float, d: float, yaw: float,
                                      target_component: int = mav.MAV_COMP_ID_AUTOPILOT1) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED for a position (m, NED) + yaw (rad) setpoint.

        ``coordinate_frame = MAV_FRAME_LOCAL_NED`` and ``type_mask =``
        :data:`TYPE_MASK_POSITION_YAW` (2552: velocity, acceleration and yaw
        rate ignored); the ignored fields are sent as 0.
        """
        return self.pack(self.mav.set_position_target_local_ned_encode(
            time_boot_ms, target_system, target_component, mav.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_POSITION_YAW, n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0))

    def statustext(self, severity: int | str, text: str) -> bytes:
        """STATUSTEXT. ``severity`` is a MAV_SEVERITY code or name (``"info"``,
        ``"WARNING"``, ``"MAV_SEVERITY_ERROR"``). The text is sent as ASCII
        (other characters become ``?``) and cut to the field's 50 bytes.
        """
        if isinstance(severity, str):
            key = severity.strip().upper()
            key = key if key.startswith("MAV_SEVERITY_") else "MAV_SEVERITY_" + key
            code = getattr(mav, key, None)
            if not isinstance(code, int) or key.endswith("_ENUM_END"):
                raise ValueError(f"unknown MAV_SEVERITY {severity!r}")
            severity = code
        raw = str(text).encode("ascii", errors="replace")[:50]
        return self.pack(self.mav.statustext_encode(severity, raw))

    # ------------------------------------------------------------------ project messages
    def wave_sample(self, **fields: Any) -> bytes:
        """WAVEHIL_WAVE_SAMPLE. ``values`` may be shorter than 8 (zero padded);
        ``channels`` defaults to ``len(values)``. (Wave traffic normally goes
        through :class:`MavlinkWaveCodec`, which also checks the packet.)"""
        if "values" in fields:
            vals = list(fields["values"])
            if len(vals) > _WAVE_MAX_CH:
                raise ValueError(f"at most {_WAVE_MAX_CH} values, got {len(vals)}")
            fields.setdefault("channels", len(vals))
            fields["values"] = vals + [0.0] * (_WAVE_MAX_CH - len(vals))
        return self.build("WAVEHIL_WAVE_SAMPLE", **fields)

    def link_config(self, **fields: Any) -> bytes:
        """WAVEHIL_LINK_CONFIG. Unless ``flags`` is given it is computed from
        the parameters passed (``link_config(vehicle_id=1, direction="both",
        delay_ms=200)`` changes only the delay). ``rate_kbps=None`` means
        unlimited (sent as 0). When any ``ge_*`` is given, ``ge_loss_bad``
        defaults to 1.0 as in ``wavehil.netem.model.GilbertElliott``. Booleans are
        accepted for ``reorder`` and ``reset``.
        """
        if "flags" not in fields:
            flags = 0
            for name in fields:
                flags |= LINK_CONFIG_FLAGS.get(name, 0)
            fields["flags"] = flags
        if fields["flags"] & mav.WAVEHIL_LINK_CONFIG_FLAG_GE:
            fields.setdefault("ge_loss_bad", 1.0)
        if "rate_kbps" in fields and fields["rate_kbps"] is None:
            fields["rate_kbps"] = 0.0
        for name in ("reorder", "reset"):
            if name in fields:
                fields[name] = int(bool(fields[name]))
        return self.build("WAVEHIL_LINK_CONFIG", **fields)

    def link_stats(self, **fields: Any) -> bytes:
        """WAVEHIL_LINK_STATS (missing fields are 0)."""
        if "blackout_active" in fields:
            fields["blackout_active"] = int(bool(fields["blackout_active"]))
        return self.build("WAVEHIL_LINK_STATS", **fields)

    def loop_status(self, **fields: Any) -> bytes:
        """WAVEHIL_LOOP_STATUS (missing fields are 0; enum fields accept names)."""
        return self.build("WAVEHIL_LOOP_STATUS", **fields)

    def ground_status(self, **fields: Any) -> bytes:
        """WAVEHIL_GROUND_STATUS (missing fields are 0; enum fields accept names)."""
        return self.build("WAVEHIL_GROUND_STATUS", **fields)

    def mode(self, vehicle_id: int, controller: Any = None, receiver: Any = None,
             epsilon: float | None = None, playout_d: int | None = None) -> bytes:
        """WAVEHIL_MODE: request to switch the loop of ``vehicle_id``.

        ``None`` leaves a setting unchanged (sent as 255 / NaN / 65535);
        controller and receiver accept names or codes.
        """
        return self.build(
            "WAVEHIL_MODE", vehicle_id=vehicle_id,
            controller=UNCHANGED_U8 if controller is None else enum_code("controller", controller),
            receiver=UNCHANGED_U8 if receiver is None else enum_code("receiver", receiver),
            epsilon=math.nan if epsilon is None else float(epsilon),
            playout_d=UNCHANGED_U16 if playout_d is None else playout_d)

    # ------------------------------------------------------------------ parsing
    def parse(self, data: Any) -> list:
        """Decode every message in a payload; never raises.

        ``data`` normally holds exactly one frame (one frame per Zenoh
        sample); several concatenated frames are decoded in order. Bad
        frames are skipped and counted in :attr:`rejects`: a run of bytes
        that does not start with 0xFD counts once as ``bad_magic`` and
        parsing resumes at the next 0xFD; a frame with a bad CRC or an
        unknown id is skipped by its declared length; a frame cut short by
        the end of ``data`` counts as ``truncated``. No state is kept between
        calls.

        Returns
        -------
        list of pymavlink message objects
            (``msg.get_type()``, ``msg.get_srcSystem()``, fields as
            attributes, ``msg.to_dict()``).
        """
        out: list = []
        try:
            if type(data) is not bytes:
                if not isinstance(data, (bytes, bytearray, memoryview)):
                    self.rejects.add("bad_type")
                    return out
                data = bytes(data)
            n = len(data)
            i = 0
            while i < n:
                if data[i] != _MAGIC:
                    self.rejects.add("bad_magic")
                    i = data.find(b"\xfd", i + 1)
                    if i < 0:
                        break
                    continue
                if n - i < _MIN_FRAME:
                    self.rejects.add("truncated")
                    break
                mlen = data[i + 1]
                flags = data[i + 2]
                end = i + _HEADER_LEN + mlen
                total = end + 2 + (_SIG_LEN if flags & 1 else 0)
                if total > n:
                    self.rejects.add("truncated")
                    break
                frame = data[i:total]
                i = total
                verifier = self.verifier
                if flags and (verifier is None or flags & ~1):
                    self.rejects.add("bad_flags")
                    continue
                msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
                cls = _MAP.get(msgid)
                if cls is None:
                    self.rejects.add("unknown_message")
                    continue
                cend = _HEADER_LEN + mlen  # the CRC follows the payload (then the signature, if any)
                (crc,) = _CRC.unpack_from(frame, cend)
                if _crc16(frame[1:cend] + bytes((cls.crc_extra,))) != crc:
                    self.rejects.add("bad_crc")
                    continue
                if verifier is not None:
                    try:
                        verifier.check(frame)
                    except RejectedFrame as exc:
                        self.rejects.add(exc.reason)
                        continue
                try:
                    msg = self.mav.decode(bytearray(frame))
                except Exception:
                    self.rejects.add("bad_payload")
                    continue
                out.append(msg)
                self.received += 1
        except Exception:  # defensive: parse never raises
            self.rejects.add("malformed")
        return out


_MESSAGES_BY_NAME: dict[str, type] = {cls.msgname: cls for cls in _MAP.values()}
