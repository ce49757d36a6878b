"""The wire seam for wave samples: rejection reasons, the codec protocol, a reject counter.

A :class:`~wavehil.shared.samples.WavePacket` (the loop's data) becomes bytes through a codec:
:class:`wavehil.shared.mavcodec.MavlinkWaveCodec`, one MAVLink 2 frame per packet
(docs/architecture.md §4).  A codec needs two methods, ``encode(packet) -> bytes`` and
``decode(data, vehicle_id=None, direction=None) -> WavePacket``, and must raise
:class:`RejectedFrame` with a reason from :data:`REJECT_REASONS` for every bad frame (see
:class:`WaveCodec`).
"""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass, field
from functools import partial
from typing import Protocol

import numpy as np

from .samples import Direction, WavePacket, _check_int, sample_energy

__all__ = [
    "REJECT_REASONS",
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


#: Every reason the wave codec (:meth:`wavehil.shared.mavcodec.MavlinkWaveCodec.decode`, with or
#: without a signing verifier) gives, in the order its checks run; mavcodec exports it as
#: ``WAVE_REJECT_REASONS``.
REJECT_REASONS: tuple[str, ...] = (
    "truncated",  # shorter than the MAVLink 2 header + CRC, or than the header's length byte needs
    "bad_magic",  # first byte is not 0xFD (not a MAVLink 2 frame; MAVLink 1 included)
    "trailing_bytes",  # more bytes than one frame: a second frame or junk after the frame
    "bad_flags",  # incompat_flags != 0 (signed frames, unknown incompatible features)
    "bad_crc",  # CRC mismatch (checked for every message id the dialect knows)
    "foreign_message",  # a valid frame of another message (e.g. HEARTBEAT) or an unknown id
    "unsigned",  # with a verifier: frame not signed (and unsigned frames not allowed)
    "bad_signature",  # with a verifier: signature does not match the key
    "replayed",  # with a verifier: timestamp not newer than the stream's last verified one
    "stale_timestamp",  # with a verifier: a new stream > 60 s behind the verifier's clock
    "bad_length",  # payload longer than WAVEHIL_WAVE_SAMPLE's 95 bytes
    "bad_channels",  # channels is 0, > 8, differs from the codec's, or an unused value is non-zero
    "bad_direction",  # direction byte is not 0 or 1
    "non_finite",  # a used value or the energy is NaN or infinite
    "bad_energy",  # negative cumulative energy
    "bad_period",  # period_us == 0
    "wrong_vehicle",  # valid frame for another vehicle id
    "wrong_direction",  # valid frame for the other direction
    "malformed",  # anything else (defensive; not expected)
)


class WaveCodec(Protocol):
    """The seam for wire formats: what every codec must provide."""

    def encode(self, pkt: WavePacket) -> bytes: ...

    def decode(self, data: bytes, vehicle_id: int | None = None, direction: Direction | None = None) -> WavePacket: ...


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


def decode_wave(
    codec, payload: bytes, vehicle_id: int, direction, tick: int, max_lead_ticks: int | None, rejects: RejectCounter
):
    """Decode one delivered wave frame for this receiver, or count why not and return None.

    ``max_lead_ticks`` (None without a shared epoch): with a shared epoch no honest sender
    is ahead of our tick, and a far-future seq would make every later sample look stale.
    """
    try:
        packet = codec.decode(payload, vehicle_id, direction)  # positional: the seam's signature, cheaper
    except RejectedFrame as exc:
        rejects.add(exc.reason)
        return None
    if max_lead_ticks is not None and packet.seq > tick + max_lead_ticks:
        rejects.add("future_seq")
        return None
    return packet


@dataclass(slots=True)
class TickOutput:
    """What one call of a vehicle or ground node returns to its harness (two a tick: slotted, it is
    built in 0.7 us instead of 1.3)."""

    frames: list[bytes] = field(default_factory=list)  # wave frames to send
    events: list[str] = field(default_factory=list)  # one-line operator events
    accepted: list[int] = field(default_factory=list)  # seqs of the wave samples taken in (delivery log)


def new_incarnation() -> int:
    """A random non-zero 32-bit sender incarnation (0 is the harnesses' fixed default)."""
    return secrets.randbits(32) or 1


_NDARRAY = np.ndarray
_F64 = np.dtype(np.float64)
_INF = math.inf


class WaveSender:
    """One node's outgoing wave samples: E_s kept, non-finite samples dropped and counted, frames encoded.

    ``incarnation`` identifies this sender's lifetime (docs/theory.md §4.5): a process picks a
    new one at every start (:func:`new_incarnation`), so receivers can tell that its E_s began again.

    A sample with a NaN or infinite value never reaches the wire and never counts as sent energy;
    it is counted in ``rejects`` as ``non_finite_outgoing``.
    """

    def __init__(
        self,
        codec: WaveCodec,
        vehicle_id: int,
        direction: Direction,
        period_s: float,
        rejects: RejectCounter,
        incarnation: int = 0,
    ) -> None:
        self.codec = codec
        self.incarnation = incarnation  # stamped on every frame; a restarted sender has another one
        self.vehicle_id = vehicle_id
        self.direction = direction
        self.period_us = int(round(period_s * 1e6))
        self.rejects = rejects
        self.sent_energy = 0.0  # E_s, the cumulative energy of the waves sent
        self.baseline_energy = 0.0  # Σ|·|² of the non-passive baseline's samples (not waves, not in E_s)
        self.sent = 0
        # the fields every frame shares are checked once, here, as a packet would check them
        probe = WavePacket(vehicle_id, direction, 0, 0, (), 0.0, self.period_us, incarnation)
        self._direction_code = int(probe.direction)
        # a codec that can write a frame from the fields (MavlinkWaveCodec.frame_writer, or its encode_fields)
        # skips the packet
        writer = getattr(codec, "frame_writer", None)
        if writer is not None:
            # exact: frame() passes a tuple of Python floats and int fields, as a decoded packet holds them
            # (the probe's normalised ids): a codec that recalls its frames can then remember them
            exact = {"exact": True} if getattr(codec, "recall", 0) else {}
            self._write = writer(probe.vehicle_id, self._direction_code, **exact)
        else:
            encode_fields = getattr(codec, "encode_fields", None)
            self._write = None if encode_fields is None else partial(encode_fields, vehicle_id, self._direction_code)

    def frame(self, seq: int, t: float, wave, passive: bool = True) -> bytes | None:
        """The encoded sample ``seq`` sent at ``t``, or None (counted) if a value is not finite.

        ``passive`` False: a sample of the non-passive baseline (v̄ or y_c, not a wave); its
        energy is booked in ``baseline_energy``, not in E_s, and the frame carries E_s unchanged.
        """
        if type(wave) is _NDARRAY and wave.dtype is _F64 and wave.ndim == 1:
            values = tuple(wave.tolist())  # Python floats already: float(x) of each is x
        elif type(wave) is list:  # the compensator's list of floats (the ground node's every tick)
            values = tuple(map(float, wave))
        else:
            # an ndarray's tolist() holds the numbers float(x) of each element gives, at a fraction of the cost
            tolist = getattr(wave, "tolist", None)
            values = tuple(map(float, wave if tolist is None else tolist()))
        energy = sample_energy(values)
        # a NaN or infinite value makes |w|^2 NaN or inf (finite values only if it overflows): one test of
        # the energy stands for the test of every value
        if not energy < _INF and not all(map(math.isfinite, values)):
            self.rejects.add("non_finite_outgoing")
            return None
        if passive:
            self.sent_energy += energy
        else:
            self.baseline_energy += energy
        energy = self.sent_energy
        write = self._write
        if write is None or not energy < _INF:
            # any other codec takes a packet; an E_s beyond the float range is the packet's ValueError
            packet = WavePacket(
                self.vehicle_id,
                self.direction,
                seq,
                int(round(t * 1e6)),
                values,
                energy,
                self.period_us,
                self.incarnation,
            )
            self.sent += 1
            return self.codec.encode(packet)
        # the fields are this sender's own (values checked finite above, E_s finite and >= 0): the codec
        # writes the frame of WavePacket(...) without building and re-checking the packet
        if type(seq) is not int or seq < 0:
            seq = _check_int("seq", seq, 0)
        frame = write(seq, int(round(t * 1e6)), values, energy, self.period_us, self.incarnation)
        self.sent += 1
        return frame
