"""Wave-sample packets and a temporary binary codec (docs/theory.md §4.1).

Every wave sample that crosses the network is a :class:`WavePacket`. It carries
the vehicle id, the direction, the sequence number ``j``, the sender time, the
``m`` wave values, the sender's cumulative sent energy
``E_s(j) = sum_{k<=j} |w(k)|^2`` and the sender's network period (docs/theory.md §4.1).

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

import enum
import math
import operator
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "REJECT_REASONS",
    "BinaryCodec",
    "Direction",
    "PacketSequencer",
    "RejectCounter",
    "RejectedFrame",
    "WaveCodec",
    "WavePacket",
    "sample_energy",
]


class Direction(enum.IntEnum):
    """Direction of a wave packet.

    ``UP`` runs vehicle → ground and carries the sampler output u_s.
    ``DOWN`` runs ground → vehicle and carries the controller wave v_c.
    """

    UP = 0
    DOWN = 1


def sample_energy(values: Iterable[float]) -> float:
    """Return the energy ``|w|^2`` of one wave sample.

    It is computed as ``math.fsum`` of the float64 squares, which is
    correctly rounded and so independent of summation order (``inf`` if
    the energy exceeds the float64 range). Senders
    (through :class:`PacketSequencer`) and receivers use this same function,
    so the cumulative energies they keep agree bit for bit when they sum the
    same samples.
    """
    v = values if isinstance(values, (tuple, list)) else tuple(values)
    try:
        return math.fsum(map(operator.mul, v, v))
    except OverflowError:  # partial sums beyond float range
        return math.inf


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool):
        raise ValueError(f"WavePacket.{name} must be an integer, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise ValueError(f"WavePacket.{name} must be an integer, got {value!r}") from None
    if n < low:
        raise ValueError(f"WavePacket.{name} must be >= {low}, got {value!r}")
    return n


@dataclass(frozen=True, slots=True)
class WavePacket:
    """One wave sample as sent over the network (docs/theory.md §4.1).

    Parameters
    ----------
    vehicle_id : int
        Vehicle identifier, >= 0.
    direction : Direction
        ``UP`` (samples u_s) or ``DOWN`` (samples v_c). An int 0/1 is
        converted.
    seq : int
        Sequence number ``j`` >= 0 of the sample in its direction. It is the
        index of the sender's network period, so receivers can compare it
        with their own tick index.
    sender_time_us : int
        Sender clock in microseconds when the sample was produced.
    values : tuple of float
        The ``m`` wave values. Any iterable is converted to a tuple of floats.
    energy : float
        E_s(seq), the cumulative sent energy up to and including this
        sample: ``sum_{k<=seq} |w(k)|^2``. Finite and >= 0.
    period_us : int
        Sender's network period ``T_N`` in microseconds, > 0.

    Raises
    ------
    ValueError
        For negative ids or sequence numbers, non-finite values or energy,
        negative energy, or a non-positive period.
    """

    vehicle_id: int
    direction: Direction
    seq: int
    sender_time_us: int
    values: tuple[float, ...]
    energy: float
    period_us: int

    def __post_init__(self) -> None:
        setattr_ = object.__setattr__
        if type(self.direction) is not Direction:
            try:
                setattr_(self, "direction", Direction(self.direction))
            except ValueError:
                raise ValueError(f"WavePacket.direction must be 0 (UP) or 1 (DOWN), "
                                 f"got {self.direction!r}") from None
        if type(self.vehicle_id) is not int or self.vehicle_id < 0:
            setattr_(self, "vehicle_id", _check_int("vehicle_id", self.vehicle_id, 0))
        if type(self.seq) is not int or self.seq < 0:
            setattr_(self, "seq", _check_int("seq", self.seq, 0))
        if type(self.sender_time_us) is not int:
            setattr_(self, "sender_time_us",
                     _check_int("sender_time_us", self.sender_time_us, -(1 << 63)))
        if type(self.period_us) is not int or self.period_us <= 0:
            setattr_(self, "period_us", _check_int("period_us", self.period_us, 1))
        vals = self.values
        if type(vals) is not tuple:
            try:
                vals = tuple(map(float, vals))
            except (TypeError, ValueError):
                raise ValueError(f"WavePacket.values must be a sequence of floats, "
                                 f"got {self.values!r}") from None
            setattr_(self, "values", vals)
        isfinite = math.isfinite
        try:
            ok = all(map(isfinite, vals))
        except TypeError:
            ok = False
        if not ok:
            raise ValueError(f"WavePacket.values must be finite floats, got {vals!r}")
        e = self.energy
        try:
            ok = isfinite(e) and e >= 0.0
        except TypeError:
            ok = False
        if not ok:
            raise ValueError(f"WavePacket.energy must be finite and >= 0, got {e!r}")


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

    def __repr__(self) -> str:
        return f"RejectCounter({self._counts!r})"


class PacketSequencer:
    """Stamp outgoing wave samples with sequence numbers and cumulative energy.

    This is a helper for senders. It keeps ``seq`` and
    ``E_s(seq) = sum_{k<=seq} |w(k)|^2``, using :func:`sample_energy`,
    so every sender computes the energy the way receivers expect (docs/theory.md §4.1).

    Parameters
    ----------
    vehicle_id : int
        Vehicle id put in every packet.
    direction : Direction
        Direction put in every packet.
    channels : int
        Number of values per sample.
    period_us : int
        Initial network period in microseconds (see :meth:`set_period_us`).
    first_seq : int
        Sequence number of the first packet (default 0).

    Attributes
    ----------
    seq : int
        Sequence number the next packet will get.
    energy : float
        Cumulative energy of all samples stamped so far.
    """

    __slots__ = ("_vehicle_id", "_direction", "_channels", "_period_us", "seq", "energy")

    def __init__(self, vehicle_id: int, direction: Direction, channels: int,
                 period_us: int, first_seq: int = 0) -> None:
        probe = WavePacket(vehicle_id, direction, first_seq, 0, (0.0,), 0.0, period_us)
        if isinstance(channels, bool) or not isinstance(channels, int) or channels <= 0:
            raise ValueError(f"channels must be a positive integer, got {channels!r}")
        self._vehicle_id = probe.vehicle_id
        self._direction = probe.direction
        self._channels = channels
        self._period_us = probe.period_us
        self.seq = probe.seq
        self.energy = 0.0

    def set_period_us(self, period_us: int) -> None:
        """Change the period stamped on the following packets."""
        if isinstance(period_us, bool) or not isinstance(period_us, int) or period_us <= 0:
            raise ValueError(f"period_us must be a positive integer, got {period_us!r}")
        self._period_us = period_us

    def make(self, values: Iterable[float], sender_time_us: int) -> WavePacket:
        """Return the packet for the next sample and advance ``seq``.

        Raises
        ------
        ValueError
            If the sample has the wrong length or a non-finite value.
        """
        vals = tuple(map(float, values))
        if len(vals) != self._channels:
            raise ValueError(f"sample has {len(vals)} values, expected {self._channels}")
        energy = self.energy + sample_energy(vals)
        pkt = WavePacket(self._vehicle_id, self._direction, self.seq, sender_time_us,
                         vals, energy, self._period_us)
        self.energy = energy
        self.seq += 1
        return pkt
