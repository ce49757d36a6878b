"""MAVLink 2 dialect, wave-sample codec and endpoint (docs/theory.md §4.1, docs/architecture.md §4)."""

from __future__ import annotations

import importlib.util
import math
import struct
import zlib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wavehil.shared import mavcodes
from wavehil.shared.mavcodec import WAVE_REJECT_REASONS, MavlinkWaveCodec, mav
from wavehil.shared.mavcodes import enum_code, enum_name
from wavehil.shared.mavendpoint import (
    PARSE_REJECT_REASONS,
    TYPE_MASK_POSITION_YAW,
    MavEndpoint,
    link_config_changes,
    mode_changes,
)
from wavehil.shared.packets import RejectedFrame
from wavehil.shared.samples import Direction, WavePacket

ROOT = Path(__file__).resolve().parent.parent
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite = st.floats(allow_nan=False, allow_infinity=False)
energies = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
CODECS = {m: MavlinkWaveCodec(m) for m in range(1, 9)}
C4 = CODECS[4]


@st.composite
def packets(draw, channels=None):
    m = channels if channels is not None else draw(st.integers(1, 8))
    return WavePacket(
        vehicle_id=draw(st.integers(0, 255)),
        direction=draw(st.sampled_from(Direction)),
        seq=draw(st.integers(0, 2**32 - 1)),
        sender_time_us=draw(st.integers(-(2**63), 2**63 - 1)),
        values=tuple(draw(st.lists(finite, min_size=m, max_size=m))),
        energy=draw(energies),
        period_us=draw(st.integers(1, 2**32 - 1)),
        incarnation=draw(st.integers(0, 2**32 - 1)),
    )


PKT = WavePacket(7, Direction.UP, 3, 100, (1.0, -2.0, 3.5, 0.25), 17.3125, 20000)


def _frame(**kw) -> bytes:
    """Pack a WAVEHIL_WAVE_SAMPLE with pymavlink itself (any field values, NaN included)."""
    f = dict(
        time_usec=100,
        energy=1.0,
        seq=3,
        period_us=20000,
        incarnation=0,
        vehicle_id=7,
        direction=0,
        channels=4,
        values=[1.0, 2.0, 3.0, 4.0, 0.0, 0.0, 0.0, 0.0],
    )
    f.update(kw)
    tx = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    return tx.wavehil_wave_sample_encode(**f).pack(tx)


def _raw_frame(msgid: int, payload: bytes, crc_extra: int, flags: int = 0) -> bytes:
    """A MAVLink 2 frame built by hand (independent of pymavlink and of the codec)."""
    body = struct.pack("<BBBBBBBHB", 0xFD, len(payload), flags, 0, 0, 1, 1, msgid & 0xFFFF, msgid >> 16) + payload
    crc = mav.x25crc(body[1:] + bytes([crc_extra])).crc
    return body + struct.pack("<H", crc)


def _reason(data: bytes, codec=C4, **kw) -> str:
    with pytest.raises(RejectedFrame) as info:
        codec.decode(data, **kw)
    assert info.value.reason in WAVE_REJECT_REASONS
    return info.value.reason


# --------------------------------------------------------------------------- dialect
def _gen_module():
    spec = importlib.util.spec_from_file_location("gen_dialect", ROOT / "tools" / "gen_dialect.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_regenerated_dialect_is_byte_identical(tmp_path):
    gen = _gen_module()
    out = gen.generate(ROOT / "shared" / "mavlink" / "wavehil.xml", tmp_path / "any_name.py")
    committed = (ROOT / "shared" / "mavlink" / "wavehil_v20.py").read_bytes()
    assert out.read_bytes() == committed, "run `python tools/gen_dialect.py` and commit the result"
    assert b'DIALECT = "wavehil"' in committed and str(tmp_path).encode() not in committed
    # --check: 0 for the committed file, 1 for a stale one
    assert gen.main(["--check"]) == 0
    stale = tmp_path / "stale.py"
    stale.write_bytes(committed + b"# edited\n")
    assert gen.main(["--check", "--out", str(stale)]) == 1


def test_message_ids_are_ours_and_free():
    from pymavlink.dialects.v20 import all as mav_all

    ours = {cls.id: cls.msgname for cls in mav.mavlink_map.values() if cls.msgname.startswith("WAVEHIL_")}
    assert ours == {
        25000: "WAVEHIL_WAVE_SAMPLE",
        25001: "WAVEHIL_LINK_CONFIG",
        25002: "WAVEHIL_LINK_STATS",
        25003: "WAVEHIL_LOOP_STATUS",
        25004: "WAVEHIL_GROUND_STATUS",
        25005: "WAVEHIL_MODE",
    }
    taken = set(mav_all.mavlink_map)
    assert not taken.intersection(range(25000, 25100))  # no registered dialect uses our block
    # the standard messages come from common.xml, unchanged
    for name in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "STATUSTEXT"):
        cls = getattr(mav, f"MAVLink_{name.lower()}_message")
        ref = mav_all.mavlink_map[cls.id]
        assert (ref.msgname, ref.crc_extra) == (cls.msgname, cls.crc_extra)
    assert mav.WIRE_PROTOCOL_VERSION == "2.0"
    # payloads fit MAVLink (<= 255 bytes); the wave sample is 95 bytes
    assert mav.MAVLink_wavehil_wave_sample_message.unpacker.size == 95
    assert all(mav.mavlink_map[i].unpacker.size <= 255 for i in ours)


def test_enum_tables_match_the_project_and_the_xml():
    from wavehil.netem.jitter import JITTER_DISTS
    from wavehil.shared.options import ControllerKind, Verdict
    from wavehil.shared.receivers import ReceiverPolicy

    assert mavcodes.CONTROLLERS == tuple(k.value for k in ControllerKind)
    assert mavcodes.VERDICTS == tuple(v.value for v in Verdict)
    assert mavcodes.RECEIVERS == tuple(r.value for r in ReceiverPolicy)
    assert mavcodes.JITTER_DISTS == tuple(JITTER_DISTS)
    assert mavcodes.MODELS == ("exact", "paper")
    assert (
        mav.WAVEHIL_VERDICT_FLY_AWAY,
        mav.WAVEHIL_RECEIVER_HOLD_LAST,
        mav.WAVEHIL_JITTER_DIST_PARETONORMAL,
        mav.WAVEHIL_CONTROLLER_NAIVE,
        mav.WAVEHIL_MODEL_PAPER,
        mav.WAVEHIL_DIRECTION_BOTH,
    ) == (4, 3, 3, 1, 1, 2)
    for kind, names in (
        ("controller", mavcodes.CONTROLLERS),
        ("receiver", mavcodes.RECEIVERS),
        ("model", mavcodes.MODELS),
        ("verdict", mavcodes.VERDICTS),
        ("jitter_dist", mavcodes.JITTER_DISTS),
        ("direction", mavcodes.DIRECTIONS),
    ):
        for code, name in enumerate(names):
            assert enum_name(kind, code) == name
            assert enum_code(kind, name) == code == enum_code(kind, code)
            assert enum_code(kind, name.upper().replace("_", "-")) == code
    assert enum_code("verdict", Verdict.FLY_AWAY) == enum_code("verdict", "fly_away") == 4
    assert enum_code("controller", ControllerKind.NAIVE) == 1
    assert enum_code("receiver", ReceiverPolicy.HOLD_LAST) == 3
    assert enum_code("direction", Direction.DOWN) == 1
    for bad in (("verdict", 7), ("verdict", -1), ("verdict", "wobbly"), ("colour", 0), ("model", True)):
        with pytest.raises(ValueError):
            enum_code(*bad)
    with pytest.raises(ValueError):
        enum_name("receiver", 4)
    # the per-kind shorthands the processes use
    for kind in ("controller", "receiver", "model", "verdict", "jitter_dist", "direction"):
        to_name, to_code = getattr(mavcodes, f"{kind}_name"), getattr(mavcodes, f"{kind}_code")
        for code in range(len(getattr(mavcodes, {"jitter_dist": "JITTER_DISTS"}.get(kind, kind.upper() + "S")))):
            assert to_code(to_name(code)) == code and to_name(code) == enum_name(kind, code)
    assert mavcodes.verdict_code(Verdict.FLY_AWAY.value) == 4 and mavcodes.receiver_name(2) == "playout"


# --------------------------------------------------------------------------- codec: round trip
@settings(max_examples=300, deadline=None)
@given(pkt=packets())
def test_round_trip_exact(pkt):
    codec = CODECS[len(pkt.values)]
    data = codec.encode(pkt)
    assert len(data) == codec.frame_size == 107
    out = codec.decode(data, vehicle_id=pkt.vehicle_id, direction=pkt.direction)
    assert out == pkt  # doubles on the wire: bit exact
    assert [math.copysign(1, x) for x in out.values] == [math.copysign(1, x) for x in pkt.values]
    assert math.copysign(1, out.energy) == math.copysign(1, pkt.energy)
    assert type(out.direction) is Direction


@settings(max_examples=200, deadline=None)
@given(pkt=packets())
def test_frames_are_what_pymavlink_writes_and_reads(pkt):
    m = len(pkt.values)
    codec = MavlinkWaveCodec(m, system_id=200, component_id=42)
    data = codec.encode(pkt)
    src = pkt.vehicle_id if pkt.direction is Direction.UP else 200
    tx = mav.MAVLink(None, srcSystem=src, srcComponent=42)
    ref = tx.wavehil_wave_sample_encode(
        pkt.sender_time_us % 2**64,
        pkt.energy,
        pkt.seq,
        pkt.period_us,
        pkt.incarnation,
        pkt.vehicle_id,
        int(pkt.direction),
        m,
        list(pkt.values) + [0.0] * (8 - m),
    )
    assert data == ref.pack(tx)
    msgs = mav.MAVLink(None).parse_buffer(data)  # a fresh pymavlink parser
    assert len(msgs) == 1
    got = msgs[0]
    assert got.get_type() == "WAVEHIL_WAVE_SAMPLE" and got.get_srcSystem() == src
    assert (got.seq, got.channels, got.vehicle_id, got.direction) == (pkt.seq, m, pkt.vehicle_id, pkt.direction)
    assert got.values[:m] == list(pkt.values) and got.energy == pkt.energy and got.incarnation == pkt.incarnation


def test_header_ids_and_mavlink_seq_per_direction():
    codec = MavlinkWaveCodec(4, system_id=255, component_id=190)
    sent = {Direction.UP: 0, Direction.DOWN: 0}
    for k in range(600):
        d = Direction.DOWN if k % 3 == 0 else Direction.UP
        f = codec.encode(WavePacket(9, d, k, k, (0.0, 0.0, 0.0, 0.0), 0.0, 1000))
        assert f[4] == sent[d] % 256  # MAVLink seq: per stream, mod 256, no gaps
        assert f[5] == (9 if d is Direction.UP else 255)  # srcSystem: vehicle id up, ground id down
        assert f[6] == 190 and f[7:10] == (25000).to_bytes(3, "little")
        sent[d] += 1
        assert codec.decode(f).seq == k
    assert sent[Direction.UP] > 256 and sent[Direction.DOWN] > 0


def test_encode_refuses_what_the_wire_cannot_carry():
    ok = dict(vehicle_id=1, direction=0, seq=0, sender_time_us=0, values=(0.0,) * 4, energy=0.0, period_us=1)
    for change in (
        dict(vehicle_id=256),
        dict(seq=2**32),
        dict(sender_time_us=2**63),
        dict(period_us=2**32),
        dict(values=(0.0,) * 3),
    ):
        with pytest.raises(ValueError):
            C4.encode(WavePacket(**{**ok, **change}))
    for ch in (0, 9, True, 4.0):
        with pytest.raises(ValueError):
            MavlinkWaveCodec(ch)
    with pytest.raises(ValueError):
        MavlinkWaveCodec(4, system_id=256)
    with pytest.raises(TypeError):
        C4.decode("not bytes")
    assert C4.decode(bytearray(C4.encode(PKT))) == PKT == C4.decode(memoryview(C4.encode(PKT)))


# --------------------------------------------------------------------------- codec: rejection
def test_every_prefix_is_truncated():
    frame = C4.encode(PKT)
    for n in range(len(frame)):
        assert _reason(frame[:n]) == "truncated"
    assert _reason(b"\x00" + frame[1:]) == "bad_magic"
    hb1 = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    assert _reason(hb1.heartbeat_encode(2, 0, 0, 0, 4).pack(hb1, force_mavlink1=True)) == "bad_magic"


def test_every_single_bit_flip_is_rejected():
    seen = set()
    for pkt in (PKT, WavePacket(255, Direction.DOWN, 2**32 - 1, -1, (-0.0, 1e300, -1e-300, 5.0), 1e308, 2**32 - 1)):
        frame = C4.encode(pkt)
        for bit in range(8 * len(frame)):
            bad = bytearray(frame)
            bad[bit // 8] ^= 1 << (bit % 8)
            seen.add(_reason(bytes(bad)))
    # the header bytes fail their own checks; everything the CRC covers fails the CRC
    assert {"bad_magic", "truncated", "trailing_bytes", "bad_flags", "bad_crc"} <= seen


@settings(max_examples=300, deadline=None)
@given(pkt=packets(channels=4), bits=st.lists(st.integers(0, 8 * 107 - 1), min_size=2, max_size=3, unique=True))
def test_two_or_three_bit_flips_are_rejected(pkt, bits):
    # CRC-16/MCRF4XX has Hamming distance 4 at this length: any 2 or 3 flipped bits are caught
    frame = bytearray(C4.encode(pkt))
    for bit in bits:
        frame[bit // 8] ^= 1 << (bit % 8)
    _reason(bytes(frame))


def test_foreign_messages():
    ep = MavEndpoint(1, 1)
    assert _reason(ep.heartbeat()) == "foreign_message"
    assert _reason(ep.attitude(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)) == "foreign_message"
    assert _reason(ep.loop_status(vehicle_id=7)) == "foreign_message"
    unknown = _raw_frame(42424, b"\x01\x02\x03", crc_extra=99)  # an id from someone else's dialect
    assert 42424 not in mav.mavlink_map
    assert _reason(unknown) == "foreign_message"
    bad_hb = bytearray(ep.heartbeat())
    bad_hb[12] ^= 0x10  # a corrupted HEARTBEAT fails its CRC
    assert _reason(bytes(bad_hb)) == "bad_crc"


def test_wrong_vehicle_and_direction():
    frame = C4.encode(PKT)
    assert C4.decode(frame, vehicle_id=7, direction=Direction.UP) == PKT
    assert _reason(frame, vehicle_id=8) == "wrong_vehicle"
    assert _reason(frame, direction=Direction.DOWN) == "wrong_direction"
    assert _reason(_frame(direction=2)) == "bad_direction"


@pytest.mark.parametrize(
    "field, value",
    [
        ("values", [math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ("values", [0.0, 0.0, 0.0, -math.inf, 0.0, 0.0, 0.0, 0.0]),
        ("values", [0.0, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ("energy", math.nan),
        ("energy", math.inf),
    ],
)
def test_non_finite(field, value):
    assert _reason(_frame(**{field: value})) == "non_finite"


def test_channel_count_energy_period_length():
    assert _reason(_frame(channels=9)) == "bad_channels"
    assert _reason(_frame(channels=255)) == "bad_channels"
    assert _reason(_frame(channels=0)) == "bad_channels"
    assert _reason(_frame(channels=3)) == "bad_channels"  # codec expects 4
    assert _reason(_frame(channels=4), codec=CODECS[3]) == "bad_channels"
    assert _reason(_frame(values=[1.0, 2.0, 3.0, 4.0, 0.0, 0.0, 0.0, 1.0])) == "bad_channels"  # unused slot set
    assert C4.decode(_frame(values=[1.0, 2.0, 3.0, 4.0, -0.0, 0.0, 0.0, 0.0])).values == (1.0, 2.0, 3.0, 4.0)
    assert _reason(_frame(energy=-1.0)) == "bad_energy"
    assert _reason(_frame(energy=-5e-324)) == "bad_energy"
    assert _reason(_frame(period_us=0)) == "bad_period"
    payload = _frame()[10:-2] + b"\x07"  # 92-byte payload, valid CRC
    assert _reason(_raw_frame(25000, payload, mav.MAVLink_wavehil_wave_sample_message.crc_extra)) == "bad_length"
    # MAVLink 2 trailing-zero truncation is undone: a short payload with valid CRC decodes
    short = _raw_frame(
        25000,
        _frame(time_usec=5, values=[0.0] * 8, channels=4, vehicle_id=0, direction=0, period_us=1, seq=0, energy=0.0)[
            10:-2
        ],
        mav.MAVLink_wavehil_wave_sample_message.crc_extra,
    )
    assert C4.decode(short) == WavePacket(0, Direction.UP, 0, 5, (0.0,) * 4, 0.0, 1)


def test_trailing_bytes_and_signed_frames():
    a, b = C4.encode(PKT), C4.encode(PKT)
    assert _reason(a + b) == "trailing_bytes"
    assert _reason(a + b"\x00") == "trailing_bytes"
    tx = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    tx.signing.secret_key = bytes(range(32))
    tx.signing.sign_outgoing = True
    tx.signing.timestamp = 1
    signed = tx.wavehil_wave_sample_encode(100, 1.0, 3, 20000, 0, 7, 0, 4, [1.0] * 4 + [0.0] * 4).pack(tx)
    assert len(signed) == 107 + 13 and signed[2] == 1
    assert _reason(signed) == "bad_flags"
    assert _reason(signed[:-13]) == "truncated"


def test_a_bad_frame_does_not_poison_the_next_decode():
    good = C4.encode(PKT)
    bad = [
        good[:40],
        b"\xfd\xff" + bytes(10),
        b"junk",
        good + good,
        bytes(good[:-1]) + b"\x00",
        _frame(energy=math.nan),
        MavEndpoint().heartbeat(),
        b"",
    ]
    for junk in bad:
        _reason(junk)
        assert C4.decode(good) == PKT
    ep = MavEndpoint()
    assert ep.parse(good[:50]) == [] and ep.rejects.as_dict() == {"truncated": 1}
    (msg,) = ep.parse(good)  # the half frame left nothing behind
    assert msg.seq == PKT.seq


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.binary(max_size=300).map(lambda b: b"\xfd" + b)))
def test_fuzz_random_bytes(data):
    try:
        C4.decode(data)
    except RejectedFrame as exc:
        assert exc.reason in WAVE_REJECT_REASONS
    ep = MavEndpoint()
    msgs = ep.parse(data)
    assert isinstance(msgs, list)
    assert set(ep.rejects.as_dict()) <= set(PARSE_REJECT_REASONS)


@st.composite
def mutated_frames(draw):
    frame = bytearray(C4.encode(draw(packets(channels=4))))
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["set", "insert", "delete", "cut", "xor"]))
        i = draw(st.integers(0, max(len(frame) - 1, 0)))
        if op == "set" and frame:
            frame[i] = draw(st.integers(0, 255))
        elif op == "xor" and frame:
            frame[i] ^= draw(st.integers(1, 255))
        elif op == "insert":
            frame[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and frame:
            del frame[i : i + draw(st.integers(1, 8))]
        elif op == "cut":
            del frame[i:]
    return bytes(frame)


@FUZZ
@given(data=mutated_frames())
def test_fuzz_mutated_frames(data):
    try:
        out = C4.decode(data)
    except RejectedFrame as exc:
        assert exc.reason in WAVE_REJECT_REASONS
    else:  # a CRC collision (p ~ 2**-16) must still be a sound packet
        assert isinstance(out, WavePacket) and len(out.values) == 4
    ep = MavEndpoint()
    assert isinstance(ep.parse(data), list)
    assert isinstance(ep.parse(data + data[: len(data) // 2]), list)


@FUZZ
@given(payload=st.binary(min_size=1, max_size=120))
def test_fuzz_payloads_with_valid_crc(payload):
    # get past the CRC: every field combination is either a sound packet or a known rejection
    frame = _raw_frame(25000, payload, mav.MAVLink_wavehil_wave_sample_message.crc_extra)
    try:
        out = C4.decode(frame)
    except RejectedFrame as exc:
        assert exc.reason in WAVE_REJECT_REASONS
    else:
        assert len(out.values) == 4 and all(map(math.isfinite, out.values))
        assert math.isfinite(out.energy) and out.energy >= 0 and out.period_us > 0
        assert C4.decode(C4.encode(out)) == out
    assert isinstance(MavEndpoint().parse(frame), list)


# --------------------------------------------------------------------------- endpoint
def test_set_position_target_local_ned_frame_decodes_in_a_fresh_pymavlink_parser():
    ep = MavEndpoint(255, 190)
    frame = ep.set_position_target_local_ned(123456, 7, 10.0, -3.25, -8.5, 0.75)
    (m,) = mav.MAVLink(None, srcSystem=1, srcComponent=1).parse_buffer(frame)
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
    assert (m.time_boot_ms, m.target_system, m.target_component) == (123456, 7, 1)
    assert m.coordinate_frame == mav.MAV_FRAME_LOCAL_NED == 1
    assert m.type_mask == TYPE_MASK_POSITION_YAW == 2552
    # float32 fields: these values are exact in float32; others round to the nearest float32
    assert (m.x, m.y, m.z, m.yaw) == (10.0, -3.25, -8.5, 0.75)
    assert (m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw_rate) == (0.0,) * 7
    (m2,) = mav.MAVLink(None).parse_buffer(ep.set_position_target_local_ned(1, 7, 0.1, 0, 0, 0))
    assert m2.x == struct.unpack("<f", struct.pack("<f", 0.1))[0]


def test_parse_several_frames_in_one_payload():
    vehicle = MavEndpoint(3, 1)
    frames = [
        vehicle.heartbeat(),
        vehicle.attitude(10, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03),
        vehicle.local_position_ned(10, 1.0, 2.0, -3.0, 0.5, 0.0, -0.5),
        vehicle.statustext("warning", "battery low"),
        vehicle.loop_status(
            time_usec=5,
            vehicle_id=3,
            controller="naive",
            receiver="hold_last",
            model="paper",
            verdict="fly-away",
            ubar=[1, 2, 3, 4],
            up_sent_energy=0.1,
            steps=99,
            saturated=0b0101,
        ),
        vehicle.link_stats(vehicle_id=3, direction=1, sent=10, delivered=9, delay_p99_ms=12.5, blackout_active=True),
    ]
    assert [f[4] for f in frames] == list(range(6))  # MAVLink seq advances per frame
    gcs = MavEndpoint(255, 190)
    msgs = gcs.parse(b"".join(frames))
    assert [m.get_type() for m in msgs] == [
        "HEARTBEAT",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "STATUSTEXT",
        "WAVEHIL_LOOP_STATUS",
        "WAVEHIL_LINK_STATS",
    ]
    assert gcs.rejects.total == 0 and gcs.received == 6
    hb, att, pos, text, loop, stats = msgs
    assert (hb.type, hb.autopilot, hb.system_status, hb.mavlink_version) == (
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_AUTOPILOT_GENERIC,
        mav.MAV_STATE_ACTIVE,
        3,
    )
    assert all(m.get_srcSystem() == 3 for m in msgs)
    assert att.pitch == pytest.approx(-0.2, abs=1e-7) and pos.z == -3.0
    assert (text.severity, text.text) == (mav.MAV_SEVERITY_WARNING, "battery low")
    assert (
        enum_name("controller", loop.controller),
        enum_name("receiver", loop.receiver),
        enum_name("model", loop.model),
        enum_name("verdict", loop.verdict),
    ) == ("naive", "hold_last", "paper", "fly-away")
    assert loop.ubar == [1.0, 2.0, 3.0, 4.0] and loop.up_sent_energy == 0.1 and loop.steps == 99
    assert (stats.sent, stats.delivered, stats.delay_p99_ms, stats.blackout_active) == (10, 9, 12.5, 1)
    # one frame per payload, as on Zenoh
    assert [gcs.parse(f)[0].get_type() for f in frames] == [m.get_type() for m in msgs]


def test_parse_counts_bad_frames_and_never_raises():
    ep = MavEndpoint(1, 1)
    good = ep.heartbeat()
    bad_crc = bytearray(ep.attitude(1, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5))
    bad_crc[15] ^= 1
    unknown = _raw_frame(42424, b"\x05", crc_extra=0)
    tx = mav.MAVLink(None)
    tx.signing.secret_key, tx.signing.sign_outgoing = bytes(32), True
    signed = tx.heartbeat_encode(2, 0, 0, 0, 4).pack(tx)
    rx = MavEndpoint(255, 190)
    data = b"garbage" + good + bytes(bad_crc) + unknown + signed + good + good[:7]
    msgs = rx.parse(data)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert rx.rejects.as_dict() == {"bad_magic": 1, "bad_crc": 1, "unknown_message": 1, "bad_flags": 1, "truncated": 1}
    assert rx.parse(None) == [] and rx.parse(12) == [] and rx.parse(b"") == []
    assert rx.rejects.as_dict()["bad_type"] == 2
    assert [m.get_type() for m in rx.parse(bytearray(good)) + rx.parse(memoryview(good))] == ["HEARTBEAT"] * 2


def test_link_config_builder_sets_only_the_flags_given():
    ep = MavEndpoint(255, 190)
    rx = MavEndpoint()
    (m,) = rx.parse(ep.link_config(vehicle_id=2, direction="both", delay_ms=200.1, jitter_dist="paretonormal"))
    assert m.flags == mav.WAVEHIL_LINK_CONFIG_FLAG_DELAY | mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER_DIST
    assert link_config_changes(m) == {
        "vehicle_id": 2,
        "directions": (Direction.UP, Direction.DOWN),
        "reset": False,
        "delay_ms": 200.1,
        "jitter_dist": "paretonormal",
    }
    (m,) = rx.parse(
        ep.link_config(
            vehicle_id=2,
            direction=1,
            reset=True,
            loss=0.3,
            loss_corr=0.25,
            duplicate=0.01,
            corrupt=0.001,
            rate_kbps=None,
            reorder=True,
            blackout_s=1.5,
            jitter_ms=20,
            jitter_corr=0.5,
            queue_limit=50,
        )
    )
    assert link_config_changes(m) == {
        "vehicle_id": 2,
        "directions": (Direction.DOWN,),
        "reset": True,
        "loss": 0.3,
        "loss_corr": 0.25,
        "duplicate": 0.01,
        "corrupt": 0.001,
        "rate_kbps": None,
        "reorder": True,
        "blackout_s": 1.5,
        "jitter_ms": 20.0,
        "jitter_corr": 0.5,
        "queue_limit": 50,
        "gilbert_elliott": None,
    }
    (m,) = rx.parse(ep.link_config(vehicle_id=1, direction=0, ge_p=0.01, ge_r=0.2, rate_kbps=256))
    ch = link_config_changes(m)
    assert ch["gilbert_elliott"] == {"p": 0.01, "r": 0.2, "loss_bad": 1.0, "loss_good": 0.0}
    assert ch["rate_kbps"] == 256.0 and "loss" not in ch
    (m,) = rx.parse(ep.link_config(vehicle_id=1, direction=0, flags=mav.WAVEHIL_LINK_CONFIG_FLAG_GE, ge_loss_bad=0.0))
    assert link_config_changes(m)["gilbert_elliott"] is None  # all-zero GE group removes the model
    (m,) = rx.parse(ep.link_config(vehicle_id=1, direction=0, flags=0, delay_ms=5.0))
    assert set(link_config_changes(m)) == {"vehicle_id", "directions", "reset"}
    with pytest.raises(ValueError):
        link_config_changes(rx.parse(ep.heartbeat())[0])


def test_mode_builder_and_decoder():
    ep, rx = MavEndpoint(255, 190), MavEndpoint()
    (m,) = rx.parse(ep.mode(4))
    assert (m.controller, m.receiver, m.playout_d) == (255, 255, 65535) and math.isnan(m.epsilon)
    assert mode_changes(m) == {"vehicle_id": 4}
    (m,) = rx.parse(ep.mode(4, controller="naive", receiver="playout", epsilon=0.7, playout_d=3))
    assert mode_changes(m) == {
        "vehicle_id": 4,
        "controller": "naive",
        "receiver": "playout",
        "epsilon": 0.7,
        "playout_d": 3,
    }
    (m,) = rx.parse(ep.build("WAVEHIL_MODE", vehicle_id=4, controller=255, receiver=1, epsilon=0.0, playout_d=65535))
    assert mode_changes(m) == {"vehicle_id": 4, "receiver": "budget"}
    (m,) = rx.parse(ep.build("WAVEHIL_MODE", vehicle_id=4, controller=255, receiver=255, epsilon=-1.0, playout_d=65535))
    with pytest.raises(ValueError):
        mode_changes(m)


def test_builders_validate_their_arguments():
    ep = MavEndpoint()
    with pytest.raises(TypeError):
        ep.loop_status(vehicle_id=1, bogus=2)
    with pytest.raises(TypeError):
        ep.build("NO_SUCH_MESSAGE")
    with pytest.raises(ValueError):
        ep.loop_status(ubar=[1.0, 2.0])  # float[4] needs 4 values
    with pytest.raises(ValueError):
        ep.ground_status(vehicle_id=300)  # uint8
    with pytest.raises(ValueError):
        ep.loop_status(verdict="wobbly")
    with pytest.raises(ValueError):
        ep.statustext("loud", "x")
    with pytest.raises(ValueError):
        ep.wave_sample(values=[0.0] * 9)
    seq_before = ep.mav.seq
    with pytest.raises(ValueError):
        ep.ground_status(ticks=-1)
    assert ep.mav.seq == seq_before  # a failed pack does not consume a seq number
    (t,) = MavEndpoint().parse(ep.statustext("MAV_SEVERITY_INFO", "é" + "x" * 80))
    assert t.severity == mav.MAV_SEVERITY_INFO and t.text == "?" + "x" * 49
    (g,) = MavEndpoint().parse(
        ep.ground_status(
            vehicle_id=1,
            controller="passive",
            receiver="zero",
            setpoint=(1, 2, -3, 0.5),
            up_known_energy=2.5,
            rejected=4,
        )
    )
    assert (g.setpoint, g.up_known_energy, g.rejected) == ([1.0, 2.0, -3.0, 0.5], 2.5, 4)
    # a wave sample built by the endpoint is decoded by the codec
    frame = ep.wave_sample(
        time_usec=9, energy=2.0, seq=1, period_us=10, vehicle_id=5, direction="down", values=[1.0, -1.0, 0.0, 0.0]
    )
    assert C4.decode(frame) == WavePacket(5, Direction.DOWN, 1, 9, (1.0, -1.0, 0.0, 0.0), 2.0, 10)


def test_every_other_message_has_a_generic_builder():
    ep, rx = MavEndpoint(254, 191), MavEndpoint()
    (m,) = rx.parse(ep.system_time(1_700_000_000_000_000, 5))
    assert (m.get_type(), m.time_unix_usec, m.time_boot_ms, m.get_srcSystem()) == (
        "SYSTEM_TIME",
        1_700_000_000_000_000,
        5,
        254,
    )
    # a message outside the wave link's slice (wavelink_v20): an endpoint of the whole dialect builds
    # and parses it; a default endpoint has no builder for it and counts its frame as unknown
    from wavehil.shared.mavlink import wavehil_v20 as full

    gcs, gcs_rx = MavEndpoint(254, 191, dialect=full), MavEndpoint(dialect=full)
    frame = gcs.command_ack(full.MAV_CMD_COMPONENT_ARM_DISARM, full.MAV_RESULT_ACCEPTED)
    (m,) = gcs_rx.parse(frame)
    assert (m.command, m.result) == (400, 0)
    assert not hasattr(ep, "command_ack")
    assert rx.parse(frame) == [] and rx.rejects.as_dict().get("unknown_message") == 1
    with pytest.raises(AttributeError):
        ep.no_such_message  # noqa: B018 - the attribute access itself must raise
    with pytest.raises(ValueError):
        ep.system_time(-1, 0)


# --------------------------------------------------------------------------- the simulator seam
class _Crc32Codec:
    """A second, test-local implementation of the WaveCodec seam: struct fields + CRC-32.

    CRC-32 detects every single-bit flip (the shim's corruption), so, like the MAVLink codec, it
    rejects exactly the corrupted copies; the loop must then not care which codec carries it.
    """

    def __init__(self, channels: int) -> None:
        self._body = struct.Struct(f"<BHQqId{channels}d")

    def encode(self, p: WavePacket) -> bytes:
        body = self._body.pack(p.direction, p.vehicle_id, p.seq, p.sender_time_us, p.period_us, p.energy, *p.values)
        return body + struct.pack("<I", zlib.crc32(body))

    def decode(self, data, vehicle_id=None, direction=None) -> WavePacket:
        data = bytes(data)
        if len(data) != self._body.size + 4:
            raise RejectedFrame("truncated")
        if zlib.crc32(data[:-4]) != struct.unpack_from("<I", data, len(data) - 4)[0]:
            raise RejectedFrame("bad_crc")
        d, vid, seq, t_us, period, energy, *values = self._body.unpack_from(data)
        if vehicle_id is not None and vid != vehicle_id:
            raise RejectedFrame("wrong_vehicle")
        if direction is not None and d != direction:
            raise RejectedFrame("wrong_direction")
        return WavePacket(vid, Direction(d), seq, t_us, tuple(values), energy, period)


def test_simulator_behaves_identically_with_the_mavlink_codec():
    from wavehil.app.simulator import SimConfig, simulate
    from wavehil.netem.model import LinkProfile

    link = LinkProfile(delay_ms=60, jitter_ms=10, loss=0.1, duplicate=0.05, corrupt=0.1)
    cfg = SimConfig(duration_s=2.0, setpoints=((0.5, (1.0, 0.5, -1.0, 0.3)),), up=link, down=link, seed=3)
    a = simulate(cfg, codec=_Crc32Codec(4))
    b = simulate(cfg, codec=MavlinkWaveCodec(4))
    assert (a.rows == b.rows).all()  # same bytes-independent behaviour, bit for bit
    corrupted = sum(b.summary["packets"][d]["corrupted"] for d in ("up", "down"))
    assert corrupted > 0 and sum(b.summary["rejected"].values()) == corrupted


def test_f32_decimal_near_the_float32_maximum():
    """A float32 just under the maximum (3.4025e38): a shorter decimal such as 3.403e38 would round
    past float32's range; the shortest decimal that does round-trip is returned (found by test_fuzz)."""
    import struct

    from wavehil.shared.mavendpoint import _f32

    x = struct.unpack("<f", struct.pack("<f", 3.4025001647762064e38))[0]
    y = _f32(x)
    assert struct.pack("<f", y) == struct.pack("<f", x)
    assert _f32(0.10000000149011612) == 0.1


def test_wire_tables_come_from_the_enums_in_dialect_order():
    from wavehil.shared.options import FailsafeAction, JitterDist, ModelVariant, choices

    # the enums' definition order need not be the wire order: the dialect decides the codes
    assert mavcodes.MODELS[mav.WAVEHIL_MODEL_EXACT] == ModelVariant.EXACT.value
    assert sorted(mavcodes.MODELS) == sorted(choices(ModelVariant))
    assert mavcodes.FAILSAFES == tuple(mavcodes.failsafe_name(c) for c in range(4)) == ("none", "hold", "rtl", "land")
    assert sorted(mavcodes.FAILSAFES) == sorted(choices(FailsafeAction))
    assert mavcodes.failsafe_code(FailsafeAction.RTL) == mav.WAVEHIL_FAILSAFE_RTL
    assert mavcodes.JITTER_DISTS == tuple(choices(JitterDist))
    # the import-time check: a project enum that lost or gained a name no longer matches the XML
    with pytest.raises(ImportError, match="WAVEHIL_MODEL"):
        mavcodes._wire_names("WAVEHIL_MODEL", ["exact"])
    with pytest.raises(ImportError, match="WAVEHIL_MODEL"):
        mavcodes._wire_names("WAVEHIL_MODEL", ["exact", "paper", "hybrid"])
    assert mavcodes._wire_names("WAVEHIL_MODEL", ["paper", "exact"]) == ("exact", "paper")
