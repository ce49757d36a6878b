"""MAVLink 2 signing (wavehil.shared.signing) and its codec/endpoint integration.

The wire format is checked against an independent computation (hashlib on the
bytes the MAVLink 2 signing spec names) and against pymavlink's own signing
code in both directions. The replay rules, the "update the stream timestamp
only after the signature verified" rule and the pymavlink 2.4.50 flaw it
avoids are tested explicitly.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import os
import stat
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wavehil.app import keygen
from wavehil.shared import signing_setup
from wavehil.shared.keys import (
    MissingKeyError,
    SigningKeyError,
    create_key,
    default_key_path,
    key_fingerprint,
    key_from_text,
    load_key,
    missing_key_message,
    passphrase_key,
)
from wavehil.shared.mavcodec import WAVE_REJECT_REASONS, MavlinkWaveCodec, mav
from wavehil.shared.mavendpoint import PARSE_REJECT_REASONS, MavEndpoint
from wavehil.shared.packets import RejectedFrame
from wavehil.shared.samples import Direction, WavePacket
from wavehil.shared.signing import (
    EPOCH_2015_UNIX,
    LINK_IDS,
    NEW_STREAM_MAX_AGE,
    SIGNING_REJECT_REASONS,
    Signer,
    Verifier,
    timestamp_now,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
T0 = 1_800_000_000.0  # a fixed Unix time for deterministic clocks
PKT = WavePacket(7, Direction.UP, 3, 100, (1.0, -2.0, 3.5, 0.25), 17.3125, 20000)
SIGN_REASONS = {"unsigned", "bad_signature", "replayed", "stale_timestamp"}


class FakeClock:
    def __init__(self, t: float = T0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def _ts(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def _reason(fn, *args, **kw) -> str:
    with pytest.raises(RejectedFrame) as info:
        fn(*args, **kw)
    return info.value.reason


def _with_timestamp(frame: bytes, ts: int, key: bytes | None = None) -> bytes:
    """Replace the signed frame's timestamp; re-sign with ``key`` or keep the (now wrong) signature."""
    body = frame[:-12] + ts.to_bytes(6, "little")
    sig = hashlib.sha256(key + body).digest()[:6] if key is not None else frame[-6:]
    return body + sig


# --------------------------------------------------------------------------- keys
def test_key_from_text_hex_and_passphrase():
    hexkey = KEY.hex()
    assert key_from_text(hexkey) == KEY
    assert key_from_text(f"  {hexkey.upper()}\n") == KEY
    # anything that is not exactly 64 hex characters is a passphrase, hashed as MAVProxy does
    assert key_from_text("correct horse") == hashlib.sha256(b"correct horse").digest()
    assert key_from_text("correct horse\n") == passphrase_key("correct horse")
    assert key_from_text(hexkey[:-1]) == hashlib.sha256(hexkey[:-1].encode()).digest()
    assert len(key_from_text("x")) == 32
    for empty in ("", "  \n"):
        with pytest.raises(SigningKeyError):
            key_from_text(empty)


@pytest.fixture
def no_key_env(monkeypatch, tmp_path):
    """No key in the environment and an empty config directory."""
    monkeypatch.delenv("WAVEHIL_SIGNING_KEY", raising=False)
    monkeypatch.delenv("WAVEHIL_SIGNING_KEY_FILE", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return tmp_path


def test_default_key_path_follows_xdg(no_key_env):
    assert default_key_path() == no_key_env / "config" / "wavehil" / "signing.key"


def test_load_key_lookup_order(no_key_env, monkeypatch):
    tmp = no_key_env
    with pytest.raises(MissingKeyError) as info:
        load_key()
    assert "wavehil keygen" in str(info.value) and str(default_key_path()) in str(info.value)
    # default file
    default = create_key()
    assert default == default_key_path()
    k_default = load_key()
    assert len(k_default) == 32
    # env var file beats the default file
    f = tmp / "other.key"
    f.write_text("my passphrase\n")
    monkeypatch.setenv("WAVEHIL_SIGNING_KEY_FILE", str(f))
    assert load_key() == passphrase_key("my passphrase")
    # env var material beats both
    monkeypatch.setenv("WAVEHIL_SIGNING_KEY", KEY.hex())
    assert load_key() == KEY
    # an explicit path beats everything
    assert load_key(default) == k_default
    # a custom env name, or env=None (files only)
    monkeypatch.setenv("MY_KEY", "pass")
    assert load_key(env="MY_KEY") == passphrase_key("pass")
    assert load_key(env=None) == k_default
    # explicit missing path: a MissingKeyError naming it
    with pytest.raises(MissingKeyError) as info:
        load_key(tmp / "nope.key")
    assert "nope.key" in str(info.value) and "--out" in str(info.value)


def test_load_key_bad_files(no_key_env, monkeypatch):
    tmp = no_key_env
    empty = tmp / "empty.key"
    empty.write_text("\n")
    with pytest.raises(SigningKeyError, match="empty"):
        load_key(empty)
    binary = tmp / "bin.key"
    binary.write_bytes(b"\xff\xfe\x00" * 11)
    with pytest.raises(SigningKeyError, match="not text"):
        load_key(binary)
    with pytest.raises(SigningKeyError):
        load_key(tmp)  # a directory
    monkeypatch.setenv("WAVEHIL_SIGNING_KEY", "   ")  # blank: ignored, falls through to the files
    with pytest.raises(MissingKeyError):
        load_key()


def test_create_key_file(no_key_env):
    path = no_key_env / "deep" / "dir" / "k.key"
    assert create_key(path) == path
    text = path.read_text()
    assert len(text) == 65 and text.endswith("\n") and bytes.fromhex(text.strip())
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    with pytest.raises(FileExistsError):
        create_key(path)
    old = load_key(path)
    create_key(path, overwrite=True)
    assert load_key(path) != old
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600


def test_missing_key_message_says_how_to_fix():
    msg = missing_key_message()
    for needle in ("wavehil keygen", "WAVEHIL_SIGNING_KEY", "--signing-key", "--no-signing", str(default_key_path())):
        assert needle in msg


def test_key_fingerprint_is_short_and_not_the_key():
    fp = key_fingerprint(KEY)
    assert len(fp) == 8 and fp not in KEY.hex() and fp == key_fingerprint(KEY) != key_fingerprint(OTHER_KEY)


def test_keygen_subcommand(no_key_env, capsys):
    parser = argparse.ArgumentParser(prog="wavehil")
    keygen.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["keygen"])
    assert args.func(args) == 0
    assert default_key_path().exists() and "key id" in capsys.readouterr().out
    args = parser.parse_args(["keygen"])
    assert args.func(args) == 2  # exists
    assert "--force" in capsys.readouterr().err
    out = no_key_env / "run" / "signing.key"
    args = parser.parse_args(["keygen", "--out", str(out)])
    assert args.func(args) == 0 and load_key(out) != load_key()
    assert f"--signing-key {out}" in capsys.readouterr().out
    args = parser.parse_args(["keygen", "--out", str(out), "--force"])
    assert args.func(args) == 0


def test_signing_flags_and_setup(no_key_env, monkeypatch):
    parser = argparse.ArgumentParser()
    signing_setup.add_signing_flags(parser)
    setup = signing_setup.signing_from_args(parser.parse_args(["--no-signing"]))
    assert not setup.enabled and setup.signer(1) is None and setup.verifier() is None
    assert "off" in setup.describe()
    with pytest.raises(MissingKeyError):
        signing_setup.signing_from_args(parser.parse_args([]))  # signing is on by default
    monkeypatch.setenv("WAVEHIL_SIGNING_KEY", KEY.hex())
    setup = signing_setup.signing_from_args(parser.parse_args(["--allow-unsigned"]))
    assert setup.enabled and setup.key == KEY and key_fingerprint(KEY) in setup.describe()
    signer, verifier = setup.signer(LINK_IDS["vehicle"]), setup.verifier()
    assert signer.link_id == 2 and verifier.allow_unsigned
    # one process's wave codec and endpoint sign one stream with one signer: timestamps never tie or
    # go back across the two, so a verifier seeing both never takes one for a replay
    assert setup.signer(2) is signer and setup.signer(3) is not signer
    codec, ep = setup.wave_codec("vehicle", 4, 1, 1), setup.endpoint("vehicle", 1, 1)
    stamps = []
    for k in range(50):
        frame = codec.encode(WavePacket(1, Direction.UP, k, 0, (0.0,) * 4, 0.0, 20000)) if k % 2 else ep.heartbeat()
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    key_file = create_key(no_key_env / "k")
    assert signing_setup.signing_from_args(parser.parse_args(["--signing-key", str(key_file)])).key == load_key(
        key_file
    )


def test_timestamp_epoch():
    assert timestamp_now(EPOCH_2015_UNIX) == 0
    assert timestamp_now(EPOCH_2015_UNIX + 1.0) == 100_000
    assert timestamp_now(EPOCH_2015_UNIX - 5) == 0
    assert abs(timestamp_now() - timestamp_now(__import__("time").time())) < 100_000


# --------------------------------------------------------------------------- signer: wire format
def _unsigned_heartbeat(sysid=1, compid=1) -> bytes:
    tx = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return tx.heartbeat_encode(2, 3, 0, 0, 4).pack(tx)


def test_signed_frame_layout_matches_the_spec():
    clock = FakeClock()
    s = Signer(KEY, link_id=42, clock=clock)
    unsigned = _unsigned_heartbeat()
    frame = s.sign(unsigned)
    assert len(frame) == len(unsigned) + 13
    assert frame[2] == 0x01 and frame[0] == 0xFD and frame[3:10] == unsigned[3:10]
    assert frame[10:-15] == unsigned[10:-2]  # payload unchanged
    # the CRC covers the header with the signed flag set
    crc = mav.x25crc(frame[1:-15] + bytes([mav.MAVLink_heartbeat_message.crc_extra])).crc
    assert struct.unpack("<H", frame[-15:-13])[0] == crc
    assert frame[-13] == 42
    assert _ts(frame) == int((T0 - EPOCH_2015_UNIX) * 100_000)
    # signature = SHA-256(key + header + payload + CRC + link id + timestamp)[:6]
    assert frame[-6:] == hashlib.sha256(KEY + frame[:-6]).digest()[:6]


def test_signer_timestamps_strictly_increase_from_the_wall_clock():
    clock = FakeClock()
    s = Signer(KEY, 1, clock=clock)
    ts = [_ts(s.sign(_unsigned_heartbeat())) for _ in range(5)]
    base = int((T0 - EPOCH_2015_UNIX) * 100_000)
    assert ts == [base + k for k in range(5)]  # frozen clock: +1 per frame
    clock.t += 1.0
    assert _ts(s.sign(_unsigned_heartbeat())) == base + 100_000  # jumps to the clock
    clock.t -= 10.0  # clock going backwards never makes the timestamp go backwards
    assert _ts(s.sign(_unsigned_heartbeat())) == base + 100_001
    assert s.signed == 7 and s.timestamp == base + 100_001
    real = Signer(KEY, 1)
    assert abs(_ts(real.sign(_unsigned_heartbeat())) - timestamp_now()) < 100_000
    assert Signer(KEY, 1, clock=clock, initial_timestamp=2**47).next_timestamp() == 2**47
    last = Signer(KEY, 1, clock=clock, initial_timestamp=2**48 - 1)
    assert last.next_timestamp() == 2**48 - 1
    with pytest.raises(OverflowError):
        last.next_timestamp()


def test_signer_rejects_bad_input():
    s = Signer(KEY, 1)
    good = _unsigned_heartbeat()
    for bad in (b"", b"\xfe" + good[1:], good + b"\x00", good[:-1], s.sign(good)):
        with pytest.raises(ValueError):
            s.sign(bad)
    unknown = bytearray(good)
    unknown[7:10] = (99999).to_bytes(3, "little")
    with pytest.raises(ValueError, match="crc_extra"):
        s.sign(bytes(unknown))
    assert s.sign(bytes(unknown), crc_extra=0)[2] == 1
    for key in (b"short", "x" * 32, None):
        with pytest.raises(ValueError):
            Signer(key)
        with pytest.raises(ValueError):
            Verifier(key)
    for link in (-1, 256, True, 1.0):
        with pytest.raises(ValueError):
            Signer(KEY, link)
    with pytest.raises(ValueError):
        Verifier(KEY, reorder_window=-1)


def _pymavlink_rx(key=KEY, mod=mav):
    rx = mod.MAVLink(None, srcSystem=255, srcComponent=190)
    rx.signing.secret_key = key
    rx.signing.timestamp = timestamp_now()
    return rx


def test_pymavlink_accepts_our_signed_frames():
    ep = MavEndpoint(7, 1, signer=Signer(KEY, 3))
    codec = MavlinkWaveCodec(4, signer=Signer(KEY, 4))
    rx = _pymavlink_rx()
    frames = [ep.heartbeat(), ep.statustext("info", "hello"), codec.encode(PKT), ep.heartbeat()]
    msgs = [rx.parse_buffer(f)[0] for f in frames]
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "STATUSTEXT", "WAVEHIL_WAVE_SAMPLE", "HEARTBEAT"]
    assert rx.signing.goodsig_count == 4 and rx.signing.badsig_count == 0
    # with another key pymavlink rejects them
    rx2 = _pymavlink_rx(OTHER_KEY)
    with pytest.raises(mav.MAVError, match="signature"):
        rx2.parse_buffer(ep.heartbeat())


def test_we_accept_pymavlink_signed_frames():
    tx = mav.MAVLink(None, srcSystem=9, srcComponent=1)
    tx.signing.secret_key = KEY
    tx.signing.sign_outgoing = True
    tx.signing.link_id = 5
    tx.signing.timestamp = timestamp_now()
    ep = MavEndpoint(255, 190, verifier=Verifier(KEY))
    f1 = tx.heartbeat_encode(2, 0, 0, 0, 4).pack(tx)
    f2 = tx.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(tx)
    msgs = ep.parse(f1 + f2)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "ATTITUDE"] and ep.rejects.total == 0
    assert ep.verifier.stream_timestamp(5, 9, 1) == _ts(f2)
    assert ep.parse(f1) == [] and ep.rejects.as_dict() == {"replayed": 1}


# --------------------------------------------------------------------------- verifier rules
def test_verifier_accepts_and_rejects_each_reason():
    clock = FakeClock()
    s = Signer(KEY, 1, clock=clock)
    v = Verifier(KEY, clock=clock)
    f1, f2 = s.sign(_unsigned_heartbeat()), s.sign(_unsigned_heartbeat())
    v.check(f1)
    v.check(f2)
    assert v.accepted == 2 and v.stream_timestamp(1, 1, 1) == _ts(f2)
    assert _reason(v.check, f2) == "replayed"  # identical frame again
    assert _reason(v.check, f1) == "replayed"  # older frame
    assert _reason(v.check, _unsigned_heartbeat()) == "unsigned"
    assert _reason(v.check, Signer(OTHER_KEY, 1, clock=clock).sign(_unsigned_heartbeat())) == "bad_signature"
    tampered = bytearray(s.sign(_unsigned_heartbeat()))
    tampered[11] ^= 0x10  # payload changed, signature not (the codec would say bad_crc first)
    assert _reason(v.check, bytes(tampered)) == "bad_signature"
    assert _reason(v.check, b"\xfd\x00") == "truncated"
    assert _reason(v.check, f1[:12] + b"\x00") == "truncated"
    assert v.rejects.as_dict() == {"replayed": 2, "unsigned": 1, "bad_signature": 2, "truncated": 2}
    assert set(v.rejects.as_dict()) <= set(SIGNING_REJECT_REASONS)
    assert v.accepts(s.sign(_unsigned_heartbeat())) and not v.accepts(f1)
    assert "accepted=3" in repr(v) and "link_id=1" in repr(s)


def test_new_stream_stale_limit_is_60_s():
    clock = FakeClock()
    v = Verifier(KEY, clock=clock)
    base = int((T0 - EPOCH_2015_UNIX) * 100_000)
    old = Signer(KEY, 1, clock=FakeClock(T0 - 61.0)).sign(_unsigned_heartbeat())
    assert _reason(v.check, old) == "stale_timestamp"
    ok = Signer(KEY, 2, clock=FakeClock(T0 - 59.0)).sign(_unsigned_heartbeat())
    v.check(ok)
    assert _ts(ok) + NEW_STREAM_MAX_AGE >= base
    # an established stream may lag the clock by any amount, as long as it moves forward
    clock.t += 3600
    v.check(Signer(KEY, 2, clock=FakeClock(T0 - 58.0)).sign(_unsigned_heartbeat()))
    # the verifier's clock also follows the newest verified timestamp (a sender ahead of us)
    clock.t = T0
    ahead = Signer(KEY, 3, clock=FakeClock(T0 + 1000)).sign(_unsigned_heartbeat())
    v.check(ahead)
    assert v.now() == _ts(ahead)
    late = Signer(KEY, 4, clock=FakeClock(T0 + 1000 - 61)).sign(_unsigned_heartbeat())
    assert _reason(v.check, late) == "stale_timestamp"


def test_streams_are_per_link_system_component():
    clock = FakeClock()
    v = Verifier(KEY, clock=clock)
    s = Signer(KEY, 1, clock=clock)
    a = s.sign(_unsigned_heartbeat(1, 1))
    b = s.sign(_unsigned_heartbeat(1, 2))
    c = Signer(KEY, 2, clock=clock).sign(_unsigned_heartbeat(1, 1))  # same ts as a, other link
    d = s.sign(_unsigned_heartbeat(2, 1))
    for f in (d, c, b, a):  # newest first: each is a different stream, so none is a replay
        v.check(f)
    assert set(v.streams) == {(1, 1, 1), (1, 1, 2), (2, 1, 1), (1, 2, 1)}


def test_allow_unsigned_never_accepts_a_bad_signature():
    v = Verifier(KEY, allow_unsigned=True)
    v.check(_unsigned_heartbeat())
    assert v.unsigned_accepted == 1 and v.accepted == 0
    assert _reason(v.check, Signer(OTHER_KEY, 1).sign(_unsigned_heartbeat())) == "bad_signature"
    f = Signer(KEY, 1).sign(_unsigned_heartbeat())
    v.check(f)
    assert _reason(v.check, f) == "replayed"


def test_forged_future_frame_does_not_lock_out_the_stream():
    """The spec: never update the stream timestamp from an incorrectly signed packet."""
    s = Signer(KEY, 1)
    v = Verifier(KEY)
    ep = MavEndpoint(255, 190, verifier=Verifier(KEY))
    first = s.sign(_unsigned_heartbeat())
    v.check(first)
    assert ep.parse(first)
    before = v.stream_timestamp(1, 1, 1)
    future = _ts(first) + 10 * 365 * 24 * 3600 * 100_000  # ten years ahead
    forged = _with_timestamp(s.sign(_unsigned_heartbeat()), future)  # bad signature (no key)
    assert _reason(v.check, forged) == "bad_signature"
    assert v.stream_timestamp(1, 1, 1) == before and v.now() < future
    assert ep.parse(forged) == [] and ep.rejects.as_dict() == {"bad_signature": 1}
    for _ in range(3):  # the legitimate stream keeps flowing
        f = s.sign(_unsigned_heartbeat())
        v.check(f)
        assert [m.get_type() for m in ep.parse(f)] == ["HEARTBEAT"]
    assert v.accepted == 4 and v.rejects.as_dict() == {"bad_signature": 1}
    # and through the wave codec
    tx = MavlinkWaveCodec(4, signer=Signer(KEY, 2))
    rx = MavlinkWaveCodec(4, verifier=Verifier(KEY))
    assert rx.decode(tx.encode(PKT)) == PKT
    forged_wave = _with_timestamp(tx.encode(PKT), future)
    assert _reason(rx.decode, forged_wave) == "bad_signature"
    assert rx.decode(tx.encode(PKT)) == PKT


@pytest.mark.parametrize("dialect", ["stock common", "wavehil"])
def test_pymavlink_2_4_50_has_the_lockout_flaw(dialect):
    """Stock pymavlink 2.4.48-2.4.50 stores the timestamp before checking the hash (docs/security.md §1).

    Shown here with pymavlink's own ``common`` dialect and with our generated
    module: after one forged far-future frame, every legitimate frame of
    that stream is rejected. wavehil's Verifier (above) is not affected.
    """
    if dialect == "stock common":
        from pymavlink.dialects.v20 import common as mod
    else:
        mod = mav
    tx = mod.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.signing.secret_key = KEY
    tx.signing.sign_outgoing = True
    tx.signing.link_id = 1
    tx.signing.timestamp = timestamp_now()
    rx = _pymavlink_rx(mod=mod)

    def legit():
        return tx.heartbeat_encode(2, 3, 0, 0, 4).pack(tx)

    assert rx.parse_buffer(legit())
    forged = _with_timestamp(legit(), tx.signing.timestamp + 10**12)
    with pytest.raises(mod.MAVError):
        rx.parse_buffer(forged)
    locked_out = 0
    for _ in range(3):
        try:
            rx.parse_buffer(legit())
        except mod.MAVError:
            locked_out += 1
    version = importlib.metadata.version("pymavlink")
    if version in ("2.4.48", "2.4.49", "2.4.50"):
        assert locked_out == 3, "pymavlink's check_signature flaw is expected in this version"
        assert rx.signing.stream_timestamps[(1, 1, 1)] > tx.signing.timestamp  # the forged timestamp
    # the same sequence through wavehil's Verifier: no lockout
    v = Verifier(KEY)
    tx.signing.timestamp += 1
    v.check(legit())
    assert _reason(v.check, _with_timestamp(legit(), tx.signing.timestamp + 10**12)) == "bad_signature"
    for _ in range(3):
        v.check(legit())


def test_reorder_window():
    clock = FakeClock()
    s = Signer(KEY, 1, clock=clock)
    frames = []
    for _ in range(6):
        frames.append(s.sign(_unsigned_heartbeat()))
        clock.t += 0.02  # 50 Hz
    strict = Verifier(KEY, clock=clock)
    windowed = Verifier(KEY, clock=clock, reorder_window=100_000)  # 1 s
    order = [0, 2, 1, 3, 5, 4, 4, 1]  # two swaps, then a duplicate and a late duplicate
    results = {}
    for name, v in (("strict", strict), ("window", windowed)):
        results[name] = [v.accepts(frames[k]) for k in order]
    assert results["strict"] == [True, True, False, True, True, False, False, False]
    assert results["window"] == [True, True, True, True, True, True, False, False]
    assert windowed.rejects.as_dict() == {"replayed": 2}
    # beyond the window: replayed
    clock.t += 5
    late = s.sign(_unsigned_heartbeat())
    windowed.check(late)
    assert not windowed.accepts(frames[5])
    # the set of remembered timestamps stays bounded
    for _ in range(500):
        clock.t += 0.02
        windowed.check(s.sign(_unsigned_heartbeat()))
    assert max(len(entry[0]) for entry in windowed._recent.values()) <= 2 * 51 + 1


# --------------------------------------------------------------------------- codec and endpoint
finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def packets(draw, channels):
    return WavePacket(
        vehicle_id=draw(st.integers(0, 255)),
        direction=draw(st.sampled_from(Direction)),
        seq=draw(st.integers(0, 2**32 - 1)),
        sender_time_us=draw(st.integers(-(2**63), 2**63 - 1)),
        values=tuple(draw(st.lists(finite, min_size=channels, max_size=channels))),
        energy=draw(st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)),
        period_us=draw(st.integers(1, 2**32 - 1)),
    )


def test_codec_without_signing_is_unchanged():
    plain = MavlinkWaveCodec(4, system_id=9, component_id=2)
    explicit = MavlinkWaveCodec(4, system_id=9, component_id=2, signer=None, verifier=None)
    pkts = [PKT, WavePacket(7, Direction.DOWN, 4, -5, (0.0,) * 4, 0.0, 1)]
    assert [plain.encode(p) for p in pkts] == [explicit.encode(p) for p in pkts]
    assert plain.frame_size == 107 and plain.signer is None and plain.verifier is None
    signed = MavlinkWaveCodec(4, signer=Signer(KEY, 1)).encode(PKT)
    assert _reason(plain.decode, signed) == "bad_flags"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(m=st.integers(1, 8), data=st.data())
def test_codec_signed_round_trip(m, data):
    tx = MavlinkWaveCodec(m, system_id=200, signer=Signer(KEY, 1))
    rx = MavlinkWaveCodec(m, verifier=Verifier(KEY))
    pkts = data.draw(st.lists(packets(channels=m), min_size=1, max_size=4))
    for pkt in pkts:
        frame = tx.encode(pkt)
        assert len(frame) == tx.frame_size == 120 and frame[2] == 1
        assert rx.decode(frame) == pkt
        assert _reason(rx.decode, frame) == "replayed"
    assert rx.verifier.accepted == len(pkts)


def test_codec_signing_reasons_and_order():
    tx = MavlinkWaveCodec(4, signer=Signer(KEY, 1))
    rx = MavlinkWaveCodec(4, verifier=Verifier(KEY))
    frame = tx.encode(PKT)
    unsigned = MavlinkWaveCodec(4).encode(PKT)
    assert _reason(rx.decode, unsigned) == "unsigned"
    assert MavlinkWaveCodec(4, verifier=Verifier(KEY, allow_unsigned=True)).decode(unsigned) == PKT
    flags3 = bytearray(frame)
    flags3[2] = 0x03
    assert _reason(rx.decode, bytes(flags3)) == "bad_flags"  # unknown incompat bit, even with a verifier
    corrupt_payload = bytearray(frame)
    corrupt_payload[20] ^= 1
    assert _reason(rx.decode, bytes(corrupt_payload)) == "bad_crc"  # the CRC is checked first
    corrupt_sig = bytearray(frame)
    corrupt_sig[-1] ^= 1
    assert _reason(rx.decode, bytes(corrupt_sig)) == "bad_signature"
    assert rx.decode(frame) == PKT
    assert _reason(rx.decode, frame) == "replayed"
    assert _reason(rx.decode, frame[:-1]) == "truncated"
    assert _reason(rx.decode, frame + b"\x00") == "trailing_bytes"
    other = MavlinkWaveCodec(4, signer=Signer(OTHER_KEY, 1)).encode(PKT)
    assert _reason(rx.decode, other) == "bad_signature"
    # content checks still run after a good signature
    assert _reason(rx.decode, tx.encode(PKT), vehicle_id=8) == "wrong_vehicle"
    assert set(rx.verifier.rejects.as_dict()) <= SIGN_REASONS
    # foreign messages: rejected as before (their signature is not looked at)
    hb = MavEndpoint(1, 1, signer=Signer(KEY, 1)).heartbeat()
    assert _reason(rx.decode, hb) == "foreign_message"
    assert SIGN_REASONS <= set(WAVE_REJECT_REASONS) and SIGN_REASONS <= set(PARSE_REJECT_REASONS)


@settings(max_examples=200, deadline=None)
@given(bits=st.lists(st.integers(0, 8 * 120 - 1), min_size=1, max_size=3, unique=True))
def test_no_bit_flip_of_a_signed_frame_is_accepted(bits):
    tx = MavlinkWaveCodec(4, signer=Signer(KEY, 1))
    rx = MavlinkWaveCodec(4, verifier=Verifier(KEY))
    frame = bytearray(tx.encode(PKT))
    for b in bits:
        frame[b // 8] ^= 1 << (b % 8)
    with pytest.raises(RejectedFrame) as info:
        rx.decode(bytes(frame))
    assert info.value.reason in WAVE_REJECT_REASONS
    assert rx.verifier.accepted == 0


def test_endpoint_signing():
    clock = FakeClock()
    tx = MavEndpoint(7, 1, signer=Signer(KEY, 2, clock=clock))
    rx = MavEndpoint(255, 190, verifier=Verifier(KEY, clock=clock))
    frames = [
        tx.heartbeat(),
        tx.mode(7, controller="naive"),
        tx.link_config(vehicle_id=7, delay_ms=20.0),
        tx.build("SYSTEM_TIME", time_unix_usec=5),
        tx.system_time(6, 0),
    ]
    assert all(f[2] == 1 for f in frames) and tx.mav.seq == 5
    assert [f[4] for f in frames] == [0, 1, 2, 3, 4]
    msgs = rx.parse(b"".join(frames))
    assert [m.get_type() for m in msgs] == [
        "HEARTBEAT",
        "WAVEHIL_MODE",
        "WAVEHIL_LINK_CONFIG",
        "SYSTEM_TIME",
        "SYSTEM_TIME",
    ]
    assert msgs[1].controller == 1 and rx.rejects.total == 0 and rx.received == 5
    # mixed payload: replay, unsigned, foreign key, a good one, garbage, bad flags
    plain = MavEndpoint(7, 1).heartbeat()
    foreign = MavEndpoint(7, 1, signer=Signer(OTHER_KEY, 2, clock=clock)).heartbeat()
    good = tx.heartbeat()
    flags3 = bytearray(tx.heartbeat())
    flags3[2] = 3
    out = rx.parse(frames[0] + plain + foreign + b"junk" + good + bytes(flags3))
    assert [m.get_type() for m in out] == ["HEARTBEAT"]
    assert rx.rejects.as_dict() == {"replayed": 1, "unsigned": 1, "bad_signature": 1, "bad_magic": 1, "bad_flags": 1}
    # without a verifier signed frames are bad_flags, as before
    plain_rx = MavEndpoint(255, 190)
    assert plain_rx.parse(good) == [] and plain_rx.rejects.as_dict() == {"bad_flags": 1}
    # a signed frame cut short
    short = MavEndpoint(255, 190, verifier=Verifier(KEY))
    assert short.parse(tx.heartbeat()[:-3]) == [] and short.rejects.as_dict() == {"truncated": 1}


def test_endpoint_signed_frames_decode_with_pymavlink_fields():
    tx = MavEndpoint(7, 1, signer=Signer(KEY, 2))
    rx = MavEndpoint(255, 190, verifier=Verifier(KEY))
    (msg,) = rx.parse(tx.statustext("warning", "signed hello"))
    assert msg.text == "signed hello" and msg.get_srcSystem() == 7 and msg.severity == mav.MAV_SEVERITY_WARNING


def test_shared_signer_across_codec_and_endpoint_keeps_timestamps_increasing():
    s = Signer(KEY, 1)
    codec = MavlinkWaveCodec(4, signer=s)
    ep = MavEndpoint(7, 1, signer=s)
    ts = [_ts(f) for f in (codec.encode(PKT), ep.heartbeat(), codec.encode(PKT), ep.heartbeat())]
    assert ts == sorted(set(ts)) and s.signed == 4
