"""Wave samples as the loop knows them (docs/theory.md §4.1): pure data, no wire format.

Every wave sample that crosses the network is a :class:`WavePacket`. It carries
the vehicle id, the direction, the sequence number ``j``, the sender time, the
``m`` wave values, the sender's cumulative sent energy
``E_s(j) = sum_{k<=j} |w(k)|^2`` and the sender's network period.  The wire
formats (:mod:`wavehil.shared.packets`, :mod:`wavehil.shared.mavcodec`) encode it;
the receivers (:mod:`wavehil.shared.receivers`) consume it.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import operator
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

__all__ = ["Direction", "PacketSequencer", "WavePacket", "sample_energy"]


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
    v = values if type(values) is tuple or isinstance(values, (tuple, list)) else tuple(values)
    try:
        if len(v) == 4:  # the loop's four channels: the same squares, without the map's per-element calls
            a, b, c, d = v
            return _fsum((a * a, b * b, c * c, d * d))
        return _fsum(map(_mul, v, v))
    except OverflowError:  # partial sums beyond float range
        return math.inf


_fsum = math.fsum
_mul = operator.mul


def _check_int(name: str, value: int, low: int) -> int:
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
    incarnation : int
        The sender's incarnation, 0..2**32-1, chosen once per sender process
        (default 0). A restarted sender has a new one, and its ``energy``
        counts from zero again (docs/theory.md §4.5).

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
    incarnation: int = 0

    def __post_init__(self) -> None:
        setattr_ = object.__setattr__
        if type(self.direction) is not Direction:
            try:
                setattr_(self, "direction", Direction(self.direction))
            except ValueError:
                raise ValueError(f"WavePacket.direction must be 0 (UP) or 1 (DOWN), got {self.direction!r}") from None
        if type(self.vehicle_id) is not int or self.vehicle_id < 0:
            setattr_(self, "vehicle_id", _check_int("vehicle_id", self.vehicle_id, 0))
        if type(self.seq) is not int or self.seq < 0:
            setattr_(self, "seq", _check_int("seq", self.seq, 0))
        if type(self.sender_time_us) is not int:
            setattr_(self, "sender_time_us", _check_int("sender_time_us", self.sender_time_us, -(1 << 63)))
        if type(self.period_us) is not int or self.period_us <= 0:
            setattr_(self, "period_us", _check_int("period_us", self.period_us, 1))
        if type(self.incarnation) is not int or not 0 <= self.incarnation < 1 << 32:
            inc = _check_int("incarnation", self.incarnation, 0)
            if inc >= 1 << 32:
                raise ValueError(f"WavePacket.incarnation must be < 2**32, got {inc!r}")
            setattr_(self, "incarnation", inc)
        vals = self.values
        if type(vals) is not tuple:
            try:
                vals = tuple(map(float, vals))
            except (TypeError, ValueError):
                raise ValueError(f"WavePacket.values must be a sequence of floats, got {self.values!r}") from None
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

    @classmethod
    def trusted(
        cls,
        vehicle_id: int,
        direction: Direction,
        seq: int,
        sender_time_us: int,
        values: tuple[float, ...],
        energy: float,
        period_us: int,
        incarnation: int,
    ) -> WavePacket:
        """A packet whose fields are already known to pass the checks of the constructor, built without them.

        For a decoder that has just checked the same conditions on untrusted bytes
        (:class:`wavehil.shared.mavcodec.MavlinkWaveCodec`): exact ``int`` fields in range, a
        :class:`Direction`, a tuple of finite floats, finite energy >= 0, period > 0.  Validation
        happens once, at the boundary where the bytes come in; anything else uses the constructor.
        """
        if cls is not WavePacket:  # a subclass may add fields: the generic way
            pkt = _new(cls)
            fields = (vehicle_id, direction, seq, sender_time_us, values, energy, period_us, incarnation)
            for name, value in zip(_FIELDS, fields, strict=True):
                _set(pkt, name, value)
            return pkt
        return trusted_packet(vehicle_id, direction, seq, sender_time_us, values, energy, period_us, incarnation)


_new = object.__new__
_set = object.__setattr__
_FIELDS = WavePacket.__slots__


class _TrustedFields:
    """:class:`WavePacket`'s slots in the same layout, writable: filled by a plain ``__init__`` (slot
    stores, no frozen-dataclass ``object.__setattr__`` per field) and then made a WavePacket by
    ``__class__`` assignment, which CPython allows between classes of the same slot layout."""

    __slots__ = _FIELDS

    def __init__(
        self,
        vehicle_id: int,
        direction: Direction,
        seq: int,
        sender_time_us: int,
        values: tuple[float, ...],
        energy: float,
        period_us: int,
        incarnation: int,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.direction = direction
        self.seq = seq
        self.sender_time_us = sender_time_us
        self.values = values
        self.energy = energy
        self.period_us = period_us
        self.incarnation = incarnation


if (
    _FIELDS != tuple(f.name for f in dataclasses.fields(WavePacket))
    or _FIELDS != (_TrustedFields.__init__.__code__.co_varnames[1:9])
):  # pragma: no cover - guards an edit of WavePacket
    raise ImportError("WavePacket's fields changed: update _TrustedFields in shared/samples.py")


def trusted_packet(
    vehicle_id: int,
    direction: Direction,
    seq: int,
    sender_time_us: int,
    values: tuple[float, ...],
    energy: float,
    period_us: int,
    incarnation: int,
) -> WavePacket:
    """:meth:`WavePacket.trusted` as a plain function (the decoders' per-frame path)."""
    pkt: Any = _TrustedFields(vehicle_id, direction, seq, sender_time_us, values, energy, period_us, incarnation)
    pkt.__class__ = WavePacket
    return pkt  # type: ignore[no-any-return]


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

    def __init__(
        self, vehicle_id: int, direction: Direction, channels: int, period_us: int, first_seq: int = 0
    ) -> None:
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
        pkt = WavePacket(self._vehicle_id, self._direction, self.seq, sender_time_us, vals, energy, self._period_us)
        self.energy = energy
        self.seq += 1
        return pkt
