"""The wire seam for wave samples: rejection reasons, the codec protocol, a reject counter.

A :class:`~wavehil.shared.samples.WavePacket` (the loop's data) becomes bytes through a codec.

:class:`BinaryCodec` is a stand-in wire format; the MAVLink dialect
(:class:`wavehil.shared.mavcodec.MavlinkWaveCodec`, docs/architecture.md §4) replaces it.
Any replacement only needs the same two methods, ``encode(packet) -> bytes`` and
``decode(data, vehicle_id=None, direction=None) -> WavePacket``, and must raise
:class:`RejectedFrame` for every bad frame (see :class:`WaveCodec`).

Frame layout of :class:`BinaryCodec` (little endian, no padding)::

    offset size field
    0      2    magic b"WV"
    2      1    version (1)
    3      1    direction (0 = UP, 1 = DOWN)
    4      2    vehicle_id (uint16)
    6      1    channels m (uint8)
    7      8    seq (uint64)
    15     8    sender_time_us (int64)
    23     4    period_us (uint32)
    27     8    energy E_s (float64)
    35     8m   values (float64 each)
    35+8m  4    CRC-32 (zlib.crc32) of all preceding bytes

CRC-32 detects every single-bit error, and every burst error up to 32 bits
long, anywhere in the covered bytes. A flip inside the CRC field itself makes
the check fail too. A flip in the channel count changes the expected length,
so the frame is rejected as ``truncated`` or ``bad_length``.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import Protocol

from .samples import Direction, WavePacket

__all__ = [
    "REJECT_REASONS",
    "BinaryCodec",
    "RejectCounter",
    "RejectedFrame",
    "WaveCodec",
]


class RejectedFrame(Exception):
    """A received frame was not accepted.

    Attributes
    ----------
    reason : str
        A short snake_case reason, one of :data:`REJECT_REASONS`.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


#: Every reason :class:`BinaryCodec` can give, in the order the checks run.
REJECT_REASONS: tuple[str, ...] = (
    "truncated",        # shorter than the header, or than the declared channel count needs
    "bad_magic",        # first two bytes are not the magic
    "bad_length",       # longer than the declared channel count allows
    "bad_crc",          # CRC-32 mismatch
    "bad_version",      # unknown format version
    "bad_channels",     # channel count differs from the codec's
    "bad_direction",    # direction byte is not 0 or 1
    "non_finite",       # a value or the energy is NaN or infinite
    "bad_energy",       # negative cumulative energy
    "bad_period",       # period_us == 0
    "wrong_vehicle",    # valid frame for another vehicle id
    "wrong_direction",  # valid frame for the other direction
)


class WaveCodec(Protocol):
    """The seam for wire formats: what every codec must provide."""

    def encode(self, pkt: WavePacket) -> bytes: ...

    def decode(self, data: bytes, vehicle_id: int | None = None,
               direction: Direction | None = None) -> WavePacket: ...


_MAGIC = b"WV"
_VERSION = 1
_HEADER = struct.Struct("<2sBBHBQqId")
_CRC = struct.Struct("<I")
_DIRECTIONS = (Direction.UP, Direction.DOWN)


class BinaryCodec:
    """Temporary binary wire format for :class:`WavePacket` (see module docstring).

    Parameters
    ----------
    channels : int
        Number of wave values per packet, 1..255. Frames with another count
        are rejected with reason ``bad_channels``.
    """

    __slots__ = ("_channels", "_struct", "_size")

    def __init__(self, channels: int = 4) -> None:
        if isinstance(channels, bool) or not isinstance(channels, int) or not 1 <= channels <= 255:
            raise ValueError(f"channels must be an integer in 1..255, got {channels!r}")
        self._channels = channels
        self._struct = struct.Struct(f"<2sBBHBQqId{channels}d")
        self._size = self._struct.size + _CRC.size

    @property
    def channels(self) -> int:
        """Number of wave values per packet."""
        return self._channels

    @property
    def frame_size(self) -> int:
        """Length in bytes of every valid frame."""
        return self._size

    def encode(self, pkt: WavePacket) -> bytes:
        """Serialise a packet into one frame.

        Raises
        ------
        ValueError
            If the packet's value count differs from ``channels``, or a field
            does not fit its wire type (vehicle_id > 65535, seq >= 2**64,
            sender_time_us outside int64, period_us >= 2**32).
        """
        if len(pkt.values) != self._channels:
            raise ValueError(f"packet has {len(pkt.values)} values, codec expects {self._channels}")
        try:
            body = self._struct.pack(_MAGIC, _VERSION, pkt.direction, pkt.vehicle_id,
                                     self._channels, pkt.seq, pkt.sender_time_us,
                                     pkt.period_us, pkt.energy, *pkt.values)
        except struct.error as exc:
            raise ValueError(f"packet field out of range for the wire format: {exc} "
                             f"(packet {pkt!r})") from None
        return body + _CRC.pack(zlib.crc32(body))

    def decode(self, data: bytes, vehicle_id: int | None = None,
               direction: Direction | None = None) -> WavePacket:
        """Parse and check one frame.

        Parameters
        ----------
        data : bytes
            The received frame (``bytes``, ``bytearray`` or ``memoryview``).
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
            For any malformed, corrupted or unwanted frame. No other
            exception is raised for any byte string.
        TypeError
            If ``data`` is not a bytes-like object (a programming error).
        """
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"data must be bytes-like, got {type(data).__name__}")
        n = len(data)
        if n < _HEADER.size + _CRC.size:
            raise RejectedFrame("truncated", f"{n} bytes")
        if data[0:2] != _MAGIC:
            raise RejectedFrame("bad_magic", repr(bytes(data[0:2])))
        declared = data[6]
        expected = _HEADER.size + 8 * declared + _CRC.size
        if n < expected:
            raise RejectedFrame("truncated", f"{n} bytes, {expected} needed for {declared} channels")
        if n > expected:
            raise RejectedFrame("bad_length", f"{n} bytes, {expected} expected for {declared} channels")
        (crc,) = _CRC.unpack_from(data, n - 4)
        if zlib.crc32(data[: n - 4]) != crc:
            raise RejectedFrame("bad_crc")
        if data[2] != _VERSION:
            raise RejectedFrame("bad_version", str(data[2]))
        if declared != self._channels:
            raise RejectedFrame("bad_channels", f"{declared} channels, expected {self._channels}")
        _, _, dirn, vid, _, seq, t_us, period, energy, *values = self._struct.unpack_from(data)
        if dirn > 1:
            raise RejectedFrame("bad_direction", str(dirn))
        isfinite = math.isfinite
        if not isfinite(energy) or not all(map(isfinite, values)):
            raise RejectedFrame("non_finite")
        if energy < 0.0:
            raise RejectedFrame("bad_energy", repr(energy))
        if period == 0:
            raise RejectedFrame("bad_period")
        if vehicle_id is not None and vid != vehicle_id:
            raise RejectedFrame("wrong_vehicle", f"{vid}, expected {vehicle_id}")
        if direction is not None and dirn != direction:
            raise RejectedFrame("wrong_direction", f"{dirn}, expected {int(direction)}")
        return WavePacket(vid, _DIRECTIONS[dirn], seq, t_us, tuple(values), energy, period)


class RejectCounter:
    """Count rejected frames by reason.

    Examples
    --------
    >>> c = RejectCounter()
    >>> c.add("bad_crc"); c.add("bad_crc"); c.total
    2
    """

    __slots__ = ("_counts", "_total")

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self._total = 0

    def add(self, reason: str) -> None:
        """Count one rejection with the given reason."""
        self._counts[reason] = self._counts.get(reason, 0) + 1
        self._total += 1

    def as_dict(self) -> dict[str, int]:
        """Return a copy of the counts, keyed by reason."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        """Total number of rejections."""
        return self._total

    def merged(self, other: RejectCounter) -> RejectCounter:
        """A new counter holding both counters' rejections."""
        out = RejectCounter()
        for counter in (self, other):
            for reason, n in counter._counts.items():
                out._counts[reason] = out._counts.get(reason, 0) + n
            out._total += counter._total
        return out

    def __repr__(self) -> str:
        return f"RejectCounter({self._counts!r})"


def decode_wave(codec, payload: bytes, vehicle_id: int, direction, tick: int, max_lead_ticks: int | None,
                rejects: RejectCounter):
    """Decode one delivered wave frame for this receiver, or count why not and return None.

    ``max_lead_ticks`` (None without a shared epoch): with a shared epoch no honest sender
    is ahead of our tick, and a far-future seq would make every later sample look stale.
    """
    try:
        packet = codec.decode(payload, vehicle_id=vehicle_id, direction=direction)
    except RejectedFrame as exc:
        rejects.add(exc.reason)
        return None
    if max_lead_ticks is not None and packet.seq > tick + max_lead_ticks:
        rejects.add("future_seq")
        return None
    return packet


@dataclass
class TickOutput:
    """What one call of a vehicle or ground node returns to its harness."""

    frames: list[bytes] = field(default_factory=list)   # wave frames to send
    events: list[str] = field(default_factory=list)     # one-line operator events
    accepted: list[int] = field(default_factory=list)   # seqs of the wave samples taken in (delivery log)
