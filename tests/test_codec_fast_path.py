"""The wave codec's per-tick paths against its general ones and against pymavlink.

The simulator and the processes write every wave frame with
:meth:`~wavehil.shared.mavcodec.MavlinkWaveCodec.encode_fields` (no packet object) and read every
full-length unsigned frame with a one-call unpack that builds the packet without re-checking it
(:meth:`~wavehil.shared.samples.WavePacket.trusted`).  These tests hold the fast paths to the
frames pymavlink writes (byte for byte, CRC included) and to the general decoder's verdict on
every malformed frame (same reason, same packet), with exact comparisons (tolerance 0: the
wire carries doubles, nothing is rounded).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wavehil.shared.mavcodec import MavlinkWaveCodec, mav
from wavehil.shared.packets import RejectCounter, RejectedFrame, WaveSender, decode_wave
from wavehil.shared.samples import Direction, WavePacket

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
anyfloat = st.floats(width=64)  # NaN and ±inf included


@st.composite
def fields(draw):
    m = draw(st.integers(1, 8))
    return dict(
        vehicle_id=draw(st.integers(0, 255)),
        direction=draw(st.sampled_from(Direction)),
        seq=draw(st.integers(0, 2**32 - 1)),
        sender_time_us=draw(st.integers(-(2**63), 2**63 - 1)),
        values=tuple(draw(st.lists(finite, min_size=m, max_size=m))),
        energy=draw(st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)),
        period_us=draw(st.integers(1, 2**32 - 1)),
        incarnation=draw(st.integers(0, 2**32 - 1)),
    )


def _pymavlink_frame(f: dict, src: int, comp: int, mavseq: int) -> bytes:
    m = len(f["values"])
    tx = mav.MAVLink(None, srcSystem=src, srcComponent=comp)
    tx.seq = mavseq
    msg = tx.wavehil_wave_sample_encode(
        f["sender_time_us"] % 2**64,
        f["energy"],
        f["seq"],
        f["period_us"],
        f["incarnation"],
        f["vehicle_id"],
        int(f["direction"]),
        m,
        list(f["values"]) + [0.0] * (8 - m),
    )
    return msg.pack(tx)


@settings(max_examples=300, deadline=None)
@given(f=fields(), k=st.integers(0, 300))
def test_encode_fields_writes_pymavlinks_frame(f, k):
    """encode_fields, encode(WavePacket) and pymavlink's packer agree byte for byte (CRC included),
    also after the per-direction MAVLink sequence number has wrapped."""
    m = len(f["values"])
    fast, slow = (
        MavlinkWaveCodec(m, system_id=200, component_id=42),
        MavlinkWaveCodec(m, system_id=200, component_id=42),
    )
    for _ in range(k):  # advance both streams' sequence numbers
        fast.encode_fields(**{**f, "direction": Direction.UP})
        slow.encode(WavePacket(**{**f, "direction": Direction.UP}))
    data = fast.encode_fields(**f)
    assert data == slow.encode(WavePacket(**f))
    src = f["vehicle_id"] if f["direction"] is Direction.UP else 200
    mavseq = (k if f["direction"] is Direction.UP else 0) % 256
    assert data == _pymavlink_frame(f, src, 42, mavseq)


@settings(max_examples=200, deadline=None)
@given(f=fields(), order=st.lists(st.booleans(), min_size=1, max_size=12))
def test_frame_writer_is_encode_fields_bound(f, order):
    """frame_writer(vehicle_id, direction) writes encode_fields' frame byte for byte, interleaved with
    encode_fields on the same codec (one MAVLink sequence counter per direction)."""
    m = len(f["values"])
    a, b = MavlinkWaveCodec(m, system_id=9, component_id=3), MavlinkWaveCodec(m, system_id=9, component_id=3)
    rest = {k: v for k, v in f.items() if k not in ("vehicle_id", "direction")}
    write = a.frame_writer(f["vehicle_id"], int(f["direction"]))
    for use_writer in order:
        got = write(**rest) if use_writer else a.encode_fields(**f)
        assert got == b.encode_fields(**f)


def test_frame_writer_refuses_what_encode_fields_refuses():
    codec, ref = MavlinkWaveCodec(4), MavlinkWaveCodec(4)
    ok = dict(seq=3, sender_time_us=0, values=(0.0,) * 4, energy=0.0, period_us=20000, incarnation=0)
    with pytest.raises(ValueError):
        codec.frame_writer(1, 2)
    for vid, bad in (
        (1, {"values": (0.0,) * 3}),
        (256, {}),
        (-1, {}),
        (1, {"seq": 2**32}),
        (1, {"period_us": 2**32}),
        (1, {"incarnation": -1}),
        (1, {"sender_time_us": 2**63}),
    ):
        write = codec.frame_writer(vid, 1)
        with pytest.raises(ValueError) as got:
            write(**{**ok, **bad})
        with pytest.raises(ValueError) as want:
            ref.encode_fields(vid, 1, **{**ok, **bad})
        assert str(got.value) == str(want.value)
    # a refused frame does not use up a MAVLink sequence number
    assert codec.frame_writer(1, 1)(**ok)[4] == 0


def test_sender_values_from_any_sequence_are_the_same_floats():
    """The sender's shortcut for a 1-d float64 array gives the frame of the general conversion (lists,
    float32 and integer arrays, big-endian doubles), and a non-finite value is refused on every path."""
    codec_a, codec_b = MavlinkWaveCodec(4), MavlinkWaveCodec(4)
    wave = [0.1, -2.5, 1e-300, 7.0]
    for other in (
        wave,
        tuple(wave),
        np.array(wave, dtype=">f8"),
        np.array(wave, dtype=np.float32),
        np.array([1, 2, 3, 4]),
        np.array([1, 2, 3, 4], dtype=np.float32),
    ):
        fast = WaveSender(codec_a, 1, Direction.UP, 0.02, RejectCounter())
        slow = WaveSender(codec_b, 1, Direction.UP, 0.02, RejectCounter())
        expected = [float(x) for x in other]
        assert fast.frame(0, 0.0, np.array(expected)) == slow.frame(0, 0.0, other)
        assert fast.sent_energy == slow.sent_energy
    for bad in (math.nan, math.inf, -math.inf):
        rejects = RejectCounter()
        sender = WaveSender(MavlinkWaveCodec(4), 1, Direction.UP, 0.02, rejects)
        assert sender.frame(0, 0.0, np.array([0.0, bad, 0.0, 0.0])) is None
        assert sender.frame(1, 0.0, [0.0, bad, 0.0, 0.0]) is None
        assert rejects.as_dict() == {"non_finite_outgoing": 2} and sender.sent_energy == 0.0 and sender.sent == 0
    # finite values whose energy overflows: not a non-finite sample, but an E_s the wire cannot carry
    rejects = RejectCounter()
    sender = WaveSender(MavlinkWaveCodec(4), 1, Direction.UP, 0.02, rejects)
    with pytest.raises(ValueError, match="energy"):
        sender.frame(0, 0.0, np.array([1e200, 0.0, 0.0, 0.0]))
    assert rejects.total == 0


def test_encode_fields_refuses_what_the_wire_cannot_carry():
    codec = MavlinkWaveCodec(4)
    ok = dict(
        vehicle_id=1,
        direction=0,
        seq=3,
        sender_time_us=0,
        values=(0.0,) * 4,
        energy=0.0,
        period_us=20000,
        incarnation=0,
    )
    codec.encode_fields(**ok)
    for bad in (
        {"values": (0.0,) * 3},
        {"vehicle_id": 256},
        {"vehicle_id": -1},
        {"seq": 2**32},
        {"period_us": 2**32},
        {"incarnation": -1},
        {"sender_time_us": 2**63},
        {"direction": 2},
    ):
        with pytest.raises(ValueError):
            codec.encode_fields(**{**ok, **bad})
    # a refused frame does not use up a MAVLink sequence number
    assert codec.encode_fields(**ok)[4] == 1


@settings(max_examples=300, deadline=None)
@given(f=fields())
def test_decoded_packet_equals_the_constructed_one(f):
    """The packet the fast decoder builds without checks is the one the constructor builds."""
    codec = MavlinkWaveCodec(len(f["values"]))
    out = codec.decode(codec.encode_fields(**f), vehicle_id=f["vehicle_id"], direction=f["direction"])
    ref = WavePacket(**f)
    assert out == ref
    assert [type(getattr(out, name)) for name in ref.__slots__] == [type(getattr(ref, name)) for name in ref.__slots__]
    assert [math.copysign(1, x) for x in out.values] == [math.copysign(1, x) for x in ref.values]


def _general(codec: MavlinkWaveCodec, data: bytes, **kw):
    """The general decoder's verdict: the packet, or the reason."""
    try:
        return codec._decode(bytes(data), kw.get("vehicle_id"), kw.get("direction"))
    except RejectedFrame as exc:
        return exc.reason


def _fast(codec: MavlinkWaveCodec, data: bytes, **kw):
    try:
        return codec.decode(data, **kw)
    except RejectedFrame as exc:
        return exc.reason


def _valid_crc(payload: bytes, msgid: int = 25000, crc_extra: int | None = None) -> bytes:
    extra = mav.MAVLink_wavehil_wave_sample_message.crc_extra if crc_extra is None else crc_extra
    body = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1, msgid & 0xFFFF, msgid >> 16) + payload
    return body + struct.pack("<H", mav.x25crc(body[1:] + bytes([extra])).crc)


WAVE = struct.Struct("<Qd8dIIIBBB")


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    t=st.integers(0, 2**64 - 1),
    energy=anyfloat,
    head=st.lists(st.one_of(finite, finite, anyfloat), min_size=4, max_size=4),
    tail=st.one_of(st.just([0.0] * 4), st.lists(st.one_of(st.just(0.0), anyfloat), min_size=4, max_size=4)),
    seq=st.integers(0, 2**32 - 1),
    period=st.integers(0, 3),
    inc=st.integers(0, 2**32 - 1),
    vid=st.integers(0, 3),
    dirn=st.integers(0, 3),
    ch=st.sampled_from([4, 4, 4, 4, 0, 3, 5, 8, 9]),  # mostly the codec's count, so the later checks are reached
    want_vid=st.sampled_from([None, 1]),
    want_dir=st.sampled_from([None, Direction.UP, Direction.DOWN]),
)
def test_fast_decoder_gives_the_general_verdict_on_crc_valid_payloads(
    t, energy, head, tail, seq, period, inc, vid, dirn, ch, want_vid, want_dir
):
    """Frames with a valid CRC and any field values: same packet or same rejection reason."""
    data = _valid_crc(WAVE.pack(t, energy, *head, *tail, seq, period, inc, vid, dirn, ch))
    assert len(data) == 107
    codec = MavlinkWaveCodec(4)
    kw = {"vehicle_id": want_vid, "direction": want_dir}
    assert _fast(codec, data, **kw) == _general(codec, data, **kw)


@settings(max_examples=300, deadline=None)
@given(f=fields(), flips=st.lists(st.integers(0, 107 * 8 - 1), min_size=1, max_size=3))
def test_fast_decoder_gives_the_general_verdict_on_corrupted_frames(f, flips):
    """Bit flips anywhere (header, payload, CRC): same verdict as the general decoder."""
    codec = MavlinkWaveCodec(len(f["values"]))
    data = bytearray(codec.encode_fields(**f))
    for bit in flips:
        data[bit >> 3] ^= 1 << (bit & 7)
    kw = {"vehicle_id": f["vehicle_id"], "direction": f["direction"]}
    got = _fast(codec, bytes(data), **kw)
    assert got == _general(codec, bytes(data), **kw)


@pytest.mark.parametrize(
    "energy, head",
    [
        (1e308, [1e308, 1e308, -1e308, 1.0]),  # every term finite, their sum overflows: accepted
        (0.0, [1e308, 1e308, 1e308, 1e308]),
        (1e308, [math.inf, -math.inf, 0.0, 0.0]),  # inf - inf: non_finite, not a finite sum
        (math.nan, [1.0, 2.0, 3.0, 4.0]),
        (-0.0, [-0.0, 0.0, -0.0, 5e-324]),
    ],
)
def test_fast_decoder_on_sums_that_overflow_or_cancel(energy, head):
    """The one-test finiteness check (a finite sum of the values and E_s) leaves the verdict to the general
    checks when it fails: an overflowing sum of finite numbers is accepted, inf - inf rejected."""
    data = _valid_crc(WAVE.pack(7, energy, *head, 0.0, 0.0, 0.0, 0.0, 3, 20_000, 0, 1, 0, 4))
    codec = MavlinkWaveCodec(4)
    got = _fast(codec, data, vehicle_id=1, direction=Direction.UP)
    assert got == _general(codec, data, vehicle_id=1, direction=Direction.UP)
    finite_ = all(map(math.isfinite, [energy, *head]))
    assert isinstance(got, WavePacket) == finite_
    if finite_:
        assert got.values == tuple(head) and got.energy == energy


def test_foreign_message_of_wave_length_and_wrong_crc():
    """A 107-byte frame of another message id takes the foreign/bad_crc branch like the general path."""
    payload = bytes(95)
    heartbeat = mav.MAVLink_heartbeat_message
    for data in (
        _valid_crc(payload, heartbeat.id, heartbeat.crc_extra),
        _valid_crc(payload, heartbeat.id, (heartbeat.crc_extra + 1) & 0xFF),
        _valid_crc(payload, 0xFFFFFF, 0),
    ):
        codec = MavlinkWaveCodec(4)
        assert _fast(codec, data) == _general(codec, data) in ("foreign_message", "bad_crc")


def test_sender_counts_and_the_receiver_counts_malformed_frames():
    """The sender's fast path: E_s as before, non-finite samples counted not sent; the receiving side
    counts every malformed frame by reason and never raises."""
    codec = MavlinkWaveCodec(4)
    tx_rejects, rx_rejects = RejectCounter(), RejectCounter()
    sender = WaveSender(codec, 3, Direction.UP, 0.02, tx_rejects)
    good = sender.frame(5, 0.1, (1.0, 2.0, 3.0, 4.0))
    assert sender.sent_energy == 30.0 and sender.sent == 1
    assert sender.frame(6, 0.12, (1.0, math.nan, 0.0, 0.0)) is None
    assert tx_rejects.as_dict() == {"non_finite_outgoing": 1} and sender.sent == 1
    pkt = decode_wave(codec, good, 3, Direction.UP, 5, None, rx_rejects)
    assert pkt == WavePacket(3, Direction.UP, 5, 100000, (1.0, 2.0, 3.0, 4.0), 30.0, 20000)
    bad = bytearray(good)
    bad[30] ^= 0x10
    for data in (bytes(bad), good[:-1], good + b"\x00", good, b""):
        decode_wave(codec, data, 4 if data == good else 3, Direction.UP, 5, None, rx_rejects)
    assert rx_rejects.as_dict() == {"bad_crc": 1, "truncated": 2, "trailing_bytes": 1, "wrong_vehicle": 1}


def test_sender_checks_its_fixed_fields_once():
    with pytest.raises(ValueError):
        WaveSender(MavlinkWaveCodec(4), -1, Direction.UP, 0.02, RejectCounter())
    with pytest.raises(ValueError):
        WaveSender(MavlinkWaveCodec(4), 1, 7, 0.02, RejectCounter())


def test_sender_with_a_packet_only_codec_builds_packets():
    """A codec without encode_fields (the seam's two methods only) still gets WavePackets."""
    seen = []

    class PacketCodec:
        def encode(self, pkt):
            seen.append(pkt)
            return b"x"

        def decode(self, data, vehicle_id=None, direction=None):  # pragma: no cover - not used here
            raise RejectedFrame("malformed")

    sender = WaveSender(PacketCodec(), 2, Direction.DOWN, 0.02, RejectCounter())
    assert sender.frame(1, 0.02, [0.5, 0.5, 0.0, 0.0]) == b"x"
    assert seen == [WavePacket(2, Direction.DOWN, 1, 20000, (0.5, 0.5, 0.0, 0.0), 0.5, 20000)]


def test_trusted_packet_is_a_frozen_wave_packet():
    """The decoders' packet (built in a writable twin of WavePacket's slots, then given its class) is a
    WavePacket in every respect: its type, equality, hash, immutability, pickling; a subclass gets its own."""
    import dataclasses
    import pickle

    from wavehil.shared.samples import trusted_packet

    f = (3, Direction.DOWN, 9, -5, (0.5, -0.0), 2.25, 20_000, 7)
    ref = WavePacket(*f)
    for pkt in (trusted_packet(*f), WavePacket.trusted(*f)):
        assert type(pkt) is WavePacket
        assert pkt == ref and hash(pkt) == hash(ref) and repr(pkt) == repr(ref)
        assert pickle.loads(pickle.dumps(pkt)) == ref
        with pytest.raises(dataclasses.FrozenInstanceError):
            pkt.seq = 10  # type: ignore[misc]

    @dataclasses.dataclass(frozen=True, slots=True)
    class Tagged(WavePacket):
        tag: str = "x"

    sub = Tagged.trusted(*f)
    assert type(sub) is Tagged and sub.seq == 9 and sub.incarnation == 7


def _exact(pkt: WavePacket) -> tuple:
    """A packet's fields with their types and float bit patterns (== alone takes -0.0 for 0.0)."""
    out = []
    for name in WavePacket.__slots__:
        v = getattr(pkt, name)
        items = v if name == "values" else (v,)
        out.append((name, type(v), tuple((type(x), struct.pack("<d", x) if type(x) is float else x) for x in items)))
    return tuple(out)


def _verdict(codec: MavlinkWaveCodec, data, vehicle_id=None, direction=None):
    try:
        return _exact(codec.decode(data, vehicle_id, direction))
    except RejectedFrame as exc:
        return exc.reason


@settings(max_examples=200, deadline=None)
@given(f=fields(), args=st.sampled_from([(None, None), ("own", "own"), ("other", "own"), ("own", "other")]))
def test_recalled_frames_decode_to_the_general_decoders_packet(f, args):
    """A codec with recall decodes the frames its exact writer wrote (the objects themselves) to the very
    packet, or the very rejection, that a codec without it gives for a copy of the bytes."""
    m = len(f["values"])
    codec, plain = MavlinkWaveCodec(m, recall=4), MavlinkWaveCodec(m)
    assert codec.recall == 4 and plain.recall == 0
    rest = {k: v for k, v in f.items() if k not in ("vehicle_id", "direction")}
    rest["values"] = tuple(map(float, rest["values"]))
    rest["energy"] = float(rest["energy"])
    data = codec.frame_writer(f["vehicle_id"], int(f["direction"]), exact=True)(**rest)
    assert data == plain.frame_writer(f["vehicle_id"], int(f["direction"]))(**rest)  # the same bytes
    assert id(data) in codec._recalled
    vid = {None: None, "own": f["vehicle_id"], "other": (f["vehicle_id"] + 1) % 256}[args[0]]
    dirn = {None: None, "own": f["direction"], "other": Direction(1 - f["direction"])}[args[1]]
    assert _verdict(codec, data, vid, dirn) == _verdict(plain, bytes(bytearray(data)), vid, dirn)


def test_recall_keeps_the_last_frames_and_only_what_the_decoder_accepts():
    codec, plain = MavlinkWaveCodec(4, recall=3), MavlinkWaveCodec(4)
    write = codec.frame_writer(7, 0, exact=True)
    frames = [write(j, 20_000 * j, (0.5, -0.0, 1.0, 2.0), 5.25 * (j + 1), 20_000, 0) for j in range(5)]
    # at most three kept: the fourth frame found them full and forgot them
    assert sorted(codec._recalled) == sorted(map(id, frames[3:]))
    for data in frames:  # recalled or not, the same packets
        assert _verdict(codec, data, 7, Direction.UP) == _verdict(plain, bytes(bytearray(data)), 7, Direction.UP)
    assert not codec._recalled  # a decoded frame is forgotten: a second copy of it is decoded in full
    assert _verdict(codec, frames[4], 7, Direction.UP) == _verdict(plain, frames[4], 7, Direction.UP)
    frames = [write(j, 0, (0.5, -0.0, 1.0, 2.0), 40.0, 20_000, 0) for j in range(5, 8)]
    # a negative energy or a non-int incarnation is not remembered: the decoder gives its reason
    negative = write(9, 0, (0.0,) * 4, -1.0, 20_000, 0)
    assert id(negative) not in codec._recalled and _verdict(codec, negative) == "bad_energy"
    flagged = write(10, 0, (0.0,) * 4, 1.0, 20_000, True)
    assert id(flagged) not in codec._recalled and _verdict(codec, flagged) == _verdict(plain, bytes(flagged))
    # an equal copy and a corrupted copy are decoded in full
    copy = bytes(bytearray(frames[-1]))
    assert copy == frames[-1] and _verdict(codec, copy) == _verdict(plain, copy)
    bad = bytearray(frames[-1])
    bad[30] ^= 0x10
    assert _verdict(codec, bytes(bad)) == "bad_crc"
    # not an exact writer, a signer or a verifier: nothing is remembered
    codec.frame_writer(7, 1)(0, 0, (0.0,) * 4, 0.0, 20_000, 0)
    assert sorted(codec._recalled) == sorted(map(id, frames))
    from wavehil.shared.signing import Signer, Verifier

    assert MavlinkWaveCodec(4, signer=Signer(b"k" * 32, 1), recall=8).recall == 0
    assert MavlinkWaveCodec(4, verifier=Verifier(b"k" * 32), recall=8).recall == 0
    for bad_recall in (-1, 1.5, True):
        with pytest.raises(ValueError):
            MavlinkWaveCodec(4, recall=bad_recall)


def test_sender_on_a_recalling_codec_writes_the_same_frames():
    """WaveSender uses the exact writer of a codec with recall: the same bytes, the same packets decoded."""
    a, b = MavlinkWaveCodec(4, recall=16), MavlinkWaveCodec(4)
    sa = WaveSender(a, 3, Direction.DOWN, 0.02, RejectCounter(), incarnation=5)
    sb = WaveSender(b, 3, Direction.DOWN, 0.02, RejectCounter(), incarnation=5)
    rng = np.random.default_rng(1)
    for j in range(40):
        w = rng.normal(size=4)
        fa, fb = sa.frame(j, j * 0.02, w), sb.frame(j, j * 0.02, w)
        assert fa == fb and id(fa) in a._recalled
        assert _verdict(a, fa, 3, Direction.DOWN) == _verdict(b, fb, 3, Direction.DOWN)
