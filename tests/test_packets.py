"""Tests for wavehil.shared.packets: packet model, binary codec, reject counting (docs/theory.md §4.1)."""

import math
import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wavehil.shared.samples import Direction, PacketSequencer, WavePacket, sample_energy
from wavehil.shared.packets import REJECT_REASONS, BinaryCodec, RejectCounter, RejectedFrame

finite = st.floats(allow_nan=False, allow_infinity=False)
packets = st.builds(
    WavePacket,
    vehicle_id=st.integers(0, 65535),
    direction=st.sampled_from(Direction),
    seq=st.integers(0, 2**64 - 1),
    sender_time_us=st.integers(-(2**63), 2**63 - 1),
    values=st.tuples(finite, finite, finite, finite),
    energy=st.floats(min_value=0.0, allow_nan=False, allow_infinity=False),
    period_us=st.integers(1, 2**32 - 1),
)
CODEC = BinaryCodec(4)


def _frame(direction=0, vehicle=7, channels=4, seq=3, t_us=100, period=20000, energy=1.0,
           values=(1.0, 2.0, 3.0, 4.0), version=1, magic=b"WV"):
    """Build a frame by hand, independently of the codec, with a correct CRC."""
    body = struct.pack(f"<2sBBHBQqId{len(values)}d", magic, version, direction, vehicle, channels,
                       seq, t_us, period, energy, *values)
    return body + struct.pack("<I", zlib.crc32(body))


@settings(max_examples=200, deadline=None)
@given(pkt=packets)
def test_round_trip_exact(pkt):
    data = CODEC.encode(pkt)
    assert len(data) == CODEC.frame_size == 35 + 8 * 4 + 4
    out = CODEC.decode(data, vehicle_id=pkt.vehicle_id, direction=pkt.direction)
    assert out == pkt                                    # float64 on the wire: bit exact
    assert [math.copysign(1, x) for x in out.values] == [math.copysign(1, x) for x in pkt.values]
    assert type(out.direction) is Direction


def test_encode_matches_independent_layout():
    pkt = WavePacket(7, Direction.UP, 3, 100, (1.0, 2.0, 3.0, 4.0), 1.0, 20000)
    assert CODEC.encode(pkt) == _frame()
    assert CODEC.decode(bytearray(_frame())) == pkt
    assert CODEC.decode(memoryview(_frame())) == pkt


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=120))
def test_random_bytes_only_rejected(data):
    try:
        CODEC.decode(data)
    except RejectedFrame as exc:
        assert exc.reason in REJECT_REASONS
    # a random byte string that happens to be valid is fine too (it is astronomically unlikely)


@settings(max_examples=200, deadline=None)
@given(pkt=packets, data=st.data())
def test_single_bit_flip_always_detected(pkt, data):
    frame = bytearray(CODEC.encode(pkt))
    bit = data.draw(st.integers(0, 8 * len(frame) - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(RejectedFrame) as info:
        CODEC.decode(bytes(frame))
    assert info.value.reason in REJECT_REASONS


@settings(max_examples=200, deadline=None)
@given(pkt=packets, data=st.data())
def test_random_corruption_and_truncation_only_rejected(pkt, data):
    frame = bytearray(CODEC.encode(pkt))
    for _ in range(data.draw(st.integers(1, 8))):
        bit = data.draw(st.integers(0, 8 * len(frame) - 1))
        frame[bit // 8] ^= 1 << (bit % 8)
    cut = data.draw(st.integers(0, len(frame)))
    extra = data.draw(st.binary(max_size=16))
    try:
        CODEC.decode(bytes(frame[:cut]) + extra)
    except RejectedFrame as exc:
        assert exc.reason in REJECT_REASONS


@pytest.mark.parametrize("frame,reason", [
    (b"", "truncated"),
    (_frame()[:40], "truncated"),
    (_frame()[:-1], "truncated"),
    (_frame(magic=b"XX"), "bad_magic"),
    (_frame() + b"\0", "bad_length"),
    (_frame()[:-1] + bytes([_frame()[-1] ^ 0x80]), "bad_crc"),
    (_frame(version=2), "bad_version"),
    (_frame(channels=3, values=(1.0, 2.0, 3.0)), "bad_channels"),
    (_frame(direction=2), "bad_direction"),
    (_frame(values=(1.0, math.nan, 0.0, 0.0)), "non_finite"),
    (_frame(values=(1.0, math.inf, 0.0, 0.0)), "non_finite"),
    (_frame(energy=math.inf), "non_finite"),
    (_frame(energy=math.nan), "non_finite"),
    (_frame(energy=-1.0), "bad_energy"),
    (_frame(period=0), "bad_period"),
])
def test_rejection_reasons(frame, reason):
    with pytest.raises(RejectedFrame) as info:
        CODEC.decode(frame)
    assert info.value.reason == reason


def test_wrong_vehicle_and_direction():
    frame = _frame(vehicle=7, direction=1)
    assert CODEC.decode(frame, vehicle_id=7, direction=Direction.DOWN).seq == 3
    with pytest.raises(RejectedFrame) as info:
        CODEC.decode(frame, vehicle_id=8)
    assert info.value.reason == "wrong_vehicle"
    with pytest.raises(RejectedFrame) as info:
        CODEC.decode(frame, direction=Direction.UP)
    assert info.value.reason == "wrong_direction"


def test_decode_type_error_for_non_bytes():
    with pytest.raises(TypeError):
        CODEC.decode("WV")  # type: ignore[arg-type]


def test_encode_validation():
    with pytest.raises(ValueError, match="values"):
        CODEC.encode(WavePacket(1, Direction.UP, 0, 0, (1.0, 2.0), 5.0, 1000))
    with pytest.raises(ValueError, match="out of range"):
        CODEC.encode(WavePacket(70000, Direction.UP, 0, 0, (0.0,) * 4, 0.0, 1000))
    with pytest.raises(ValueError, match="out of range"):
        CODEC.encode(WavePacket(1, Direction.UP, 2**64, 0, (0.0,) * 4, 0.0, 1000))
    for bad in (0, 256, True, 2.0):
        with pytest.raises(ValueError, match="channels"):
            BinaryCodec(bad)


def test_wave_packet_validation_and_coercion():
    p = WavePacket(1, 1, 2, 3, [1, 2.5], 7.25, 10)       # int direction, list values are converted
    assert p.direction is Direction.DOWN and p.values == (1.0, 2.5)
    with pytest.raises(AttributeError):
        p.seq = 5  # type: ignore[misc]   frozen
    for kwargs, match in [
        (dict(direction=2), "direction"),
        (dict(seq=-1), "seq"),
        (dict(vehicle_id=-1), "vehicle_id"),
        (dict(period_us=0), "period_us"),
        (dict(energy=-0.5), "energy"),
        (dict(energy=math.nan), "energy"),
        (dict(energy="1"), "energy"),
        (dict(values=(1.0, math.inf)), "values"),
        (dict(values=("a",)), "values"),
        (dict(seq=1.5), "seq"),
    ]:
        base = dict(vehicle_id=1, direction=0, seq=0, sender_time_us=0, values=(0.0,), energy=0.0,
                    period_us=1)
        base.update(kwargs)
        with pytest.raises(ValueError, match=match):
            WavePacket(**base)


def test_reject_counter():
    c = RejectCounter()
    assert c.total == 0 and c.as_dict() == {}
    for r in ["bad_crc", "truncated", "bad_crc"]:
        c.add(r)
    assert c.total == 3
    d = c.as_dict()
    assert d == {"bad_crc": 2, "truncated": 1}
    d["bad_crc"] = 99                                   # a copy
    assert c.as_dict()["bad_crc"] == 2


def test_sequencer_stamps_seq_and_cumulative_energy():
    s = PacketSequencer(3, Direction.UP, 2, 20000)
    p0 = s.make((3.0, 4.0), 0)
    p1 = s.make([1.0, 0.0], 20000)
    assert (p0.seq, p0.energy, p1.seq, p1.energy) == (0, 25.0, 1, 26.0)   # exact small integers
    assert p1.period_us == 20000 and p1.vehicle_id == 3 and p1.direction is Direction.UP
    s.set_period_us(10000)
    assert s.make((0.0, 0.0), 1).period_us == 10000
    with pytest.raises(ValueError, match="values"):
        s.make((1.0,), 0)
    with pytest.raises(ValueError, match="finite"):
        s.make((math.nan, 0.0), 0)
    assert s.seq == 3                                   # failed calls do not advance


def test_sample_energy_order_independent():
    # fsum is correctly rounded, so any order of the same squares gives the same float
    v = [1e16, 1.0, -1e16, 3.0]
    assert sample_energy(v) == sample_energy(list(reversed(v))) == math.fsum(x * x for x in v)
    assert sample_energy([1e154, 1e154, 1e154]) == math.inf
