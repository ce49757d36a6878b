"""Fuzzing every decoder and loader with hypothesis (runs in CI; ~20 s).

Contract checked for each entry point, for any input:

* ``MavlinkWaveCodec.decode``: a valid
  :class:`WavePacket` or :class:`RejectedFrame` with a documented reason,
  nothing else; the signed paths (signer + verifier) likewise, and a mutated
  signed frame is never accepted.
* ``MavEndpoint.parse``: never raises; every reject reason is documented.
* ``Signer.sign`` / ``Verifier.check``: ``ValueError`` resp. ``RejectedFrame``
  only, and whatever the signer accepts, the verifier accepts.
* Receivers: valid but extreme packets (seq up to 2**64, values near the
  float64 limit, energies that do not add up, duplicates, huge tick gaps)
  never raise, every output is finite with the right shape, and the passive
  policies keep ``emitted <= sent_known`` after every tick.
* ``link_config_changes``: ``ValueError`` or changes that the shim can apply
  (``LinkProfile.replace``) giving a valid profile, or ``ValueError`` there.
* ``LinkProfile(**random)``: ``ValueError`` or a profile that validates.
* ``load_scenario`` on random TOML: a ``Scenario`` or ``ScenarioError``.
* ``wavehil sim`` with random flags: exit status 0/1/2 and, on 2, a one-line
  message, never a traceback.

``bench/soak_decoders.py`` pushes >= 100 000 frames through the decoders
for a longer soak.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wavehil.netem.model import GilbertElliott, LinkProfile
from wavehil.shared.mavcodec import WAVE_REJECT_REASONS, MavlinkWaveCodec, mav
from wavehil.shared.mavendpoint import PARSE_REJECT_REASONS, MavEndpoint, link_config_changes, mode_changes
from wavehil.shared.packets import RejectedFrame
from wavehil.shared.receivers import ReceiverPolicy, make_receiver
from wavehil.shared.samples import Direction, WavePacket
from wavehil.shared.signing import SIGNING_REJECT_REASONS, Signer, Verifier

FUZZ = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FEW = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KEY = bytes(range(32))
ROOT = Path(__file__).resolve().parent.parent

# --------------------------------------------------------------------------- strategies
big = st.sampled_from(
    [
        0.0,
        -0.0,
        5e-324,
        -5e-324,
        2.2e-308,
        1.0,
        -1.0,
        1e154,
        -1e154,
        1e155,
        1.3e154,
        1.7976931348623157e308,
        -1.7976931348623157e308,
        3.4e38,
        1e-300,
    ]
)
finite = st.one_of(st.floats(allow_nan=False, allow_infinity=False), big)
energies = st.one_of(
    st.floats(min_value=0.0, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 5e-324, 1.7976931348623157e308, 1e300]),
)
any_float = st.floats(allow_nan=True, allow_infinity=True)
u32_edges = st.sampled_from([0, 1, 2**31 - 1, 2**31, 2**32 - 2, 2**32 - 1])


@st.composite
def packets(draw, channels: int, max_seq: int = 2**32 - 1, max_vid: int = 255):
    return WavePacket(
        vehicle_id=draw(st.one_of(st.integers(0, max_vid), st.sampled_from([0, max_vid]))),
        direction=draw(st.sampled_from(Direction)),
        seq=draw(st.one_of(st.integers(0, max_seq), st.sampled_from([0, 1, max_seq]))),
        sender_time_us=draw(st.integers(-(2**63), 2**63 - 1)),
        values=tuple(draw(st.lists(finite, min_size=channels, max_size=channels))),
        energy=draw(energies),
        period_us=draw(st.one_of(st.integers(1, 2**32 - 1), st.sampled_from([1, 2**32 - 1]))),
    )


@st.composite
def mutated(draw, base: bytes) -> bytes:
    """A frame after 0-4 random edits: bit flips, byte sets, cuts, insertions, appends."""
    data = bytearray(base)
    for _ in range(draw(st.integers(0, 4))):
        op = draw(st.sampled_from(["flip", "set", "truncate", "insert", "delete", "append", "header"]))
        n = len(data)
        if op == "flip" and n:
            i = draw(st.integers(0, n - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and n:
            data[draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
        elif op == "truncate":
            del data[draw(st.integers(0, n)) :]
        elif op == "insert":
            i = draw(st.integers(0, n))
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete" and n:
            i = draw(st.integers(0, n - 1))
            del data[i : i + draw(st.integers(1, 8))]
        elif op == "append":
            data += draw(st.binary(min_size=1, max_size=20))
        elif op == "header" and n > 3:
            data[draw(st.integers(1, min(9, n - 1)))] = draw(
                st.sampled_from([0, 1, 2, 3, 0x7F, 0x80, 0xFD, 0xFE, 0xFF])
            )
    return bytes(data)


def _check_packet(pkt: WavePacket, channels: int) -> None:
    assert isinstance(pkt, WavePacket)
    assert len(pkt.values) == channels and all(math.isfinite(v) for v in pkt.values)
    assert math.isfinite(pkt.energy) and pkt.energy >= 0.0
    assert pkt.period_us >= 1 and pkt.seq >= 0 and pkt.vehicle_id >= 0
    assert pkt.direction in (Direction.UP, Direction.DOWN)


def _decode_or_reject(codec, data, reasons, **kw):
    try:
        pkt = codec.decode(data, **kw)
    except RejectedFrame as exc:
        assert exc.reason in reasons, exc.reason
        return None
    _check_packet(pkt, codec.channels)
    return pkt


# --------------------------------------------------------------------------- wave codecs
@FUZZ
@given(
    data=st.one_of(
        st.binary(max_size=300),
        st.binary(max_size=140).map(lambda b: b"\xfd" + b),
        st.binary(max_size=140).map(lambda b: b"\xfd" + bytes([len(b) % 256]) + b),
    ),
    m=st.integers(1, 8),
)
def test_codecs_on_random_bytes(data, m):
    _decode_or_reject(MavlinkWaveCodec(m), data, WAVE_REJECT_REASONS)
    _decode_or_reject(MavlinkWaveCodec(m, verifier=Verifier(KEY)), data, WAVE_REJECT_REASONS)
    for view in (bytearray(data), memoryview(data)):
        _decode_or_reject(MavlinkWaveCodec(m), view, WAVE_REJECT_REASONS)


@FUZZ
@given(data=st.data(), m=st.integers(1, 8))
def test_mavlink_codec_on_mutated_frames(data, m):
    pkt = data.draw(packets(m))
    frame = MavlinkWaveCodec(m).encode(pkt)
    bad = data.draw(mutated(frame))
    got = _decode_or_reject(
        MavlinkWaveCodec(m),
        bad,
        WAVE_REJECT_REASONS,
        vehicle_id=data.draw(st.none() | st.integers(0, 255)),
        direction=data.draw(st.none() | st.sampled_from(Direction)),
    )
    if bad == frame and got is not None:
        assert got == pkt


@FUZZ
@given(data=st.data(), m=st.integers(1, 8))
def test_signed_codec_never_accepts_a_mutated_frame(data, m):
    pkt = data.draw(packets(m))
    frame = MavlinkWaveCodec(m, signer=Signer(KEY, 1)).encode(pkt)
    bad = data.draw(mutated(frame))
    rx = MavlinkWaveCodec(m, verifier=Verifier(KEY))
    got = _decode_or_reject(rx, bad, WAVE_REJECT_REASONS)
    if bad != frame:
        assert got is None and rx.verifier.accepted == 0
    else:
        assert got == pkt
        assert _decode_or_reject(rx, bad, WAVE_REJECT_REASONS) is None  # replay
    assert set(rx.verifier.rejects.as_dict()) <= set(SIGNING_REJECT_REASONS)


@FEW
@given(
    fields=st.fixed_dictionaries(
        {
            "time_usec": st.integers(0, 2**64 - 1),
            "energy": any_float,
            "seq": u32_edges | st.integers(0, 2**32 - 1),
            "period_us": u32_edges,
            "incarnation": u32_edges,
            "vehicle_id": st.integers(0, 255),
            "direction": st.integers(0, 255),
            "channels": st.integers(0, 255),
            "values": st.lists(any_float, min_size=8, max_size=8),
        }
    )
)
def test_mavlink_codec_on_any_field_values(fields):
    """Frames with correct CRC but any field values (NaN, inf, bad counts) built by pymavlink."""
    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = tx.wavehil_wave_sample_encode(**fields).pack(tx)
    for m in (1, 4, 8):
        pkt = _decode_or_reject(MavlinkWaveCodec(m), frame, WAVE_REJECT_REASONS)
        if pkt is not None:
            assert pkt.values == tuple(fields["values"][:m]) and pkt.energy == fields["energy"]


# --------------------------------------------------------------------------- endpoint
def _sample_frames(ep: MavEndpoint) -> list[bytes]:
    return [
        ep.heartbeat(),
        ep.attitude(1, 0.1, 0.2, 0.3, 0, 0, 0),
        ep.statustext("info", "hi"),
        ep.mode(1, controller="naive"),
        ep.link_config(vehicle_id=1, delay_ms=20.0),
        ep.wave_sample(values=[1.0, 2.0], energy=5.0, period_us=1, seq=1),
    ]


@FUZZ
@given(data=st.data())
def test_endpoint_parse_never_raises(data):
    signed = data.draw(st.booleans())
    tx = MavEndpoint(3, 1, signer=Signer(KEY, 1) if signed else None)
    frames = _sample_frames(tx)
    parts = data.draw(st.lists(st.one_of(st.sampled_from(frames), st.binary(max_size=40)), max_size=6))
    payload = data.draw(mutated(b"".join(parts)))
    as_type = data.draw(st.sampled_from([bytes, bytearray, memoryview]))
    for rx in (
        MavEndpoint(255, 190),
        MavEndpoint(255, 190, verifier=Verifier(KEY)),
        MavEndpoint(255, 190, verifier=Verifier(KEY, allow_unsigned=True)),
    ):
        out = rx.parse(as_type(payload))
        assert isinstance(out, list) and rx.received == len(out)
        assert set(rx.rejects.as_dict()) <= set(PARSE_REJECT_REASONS)
        for msg in out:
            assert msg.get_type() in {cls.msgname for cls in mav.mavlink_map.values()} and msg.to_dict()


@FEW
@given(junk=st.one_of(st.none(), st.integers(), st.text(max_size=5), st.lists(st.integers(0, 255), max_size=5)))
def test_endpoint_parse_non_bytes(junk):
    rx = MavEndpoint(255, 190, verifier=Verifier(KEY))
    assert rx.parse(junk) == [] and set(rx.rejects.as_dict()) <= {"bad_type", "malformed"}


# --------------------------------------------------------------------------- signer / verifier
@FUZZ
@given(
    data=st.one_of(
        st.binary(max_size=120),
        st.binary(max_size=60).map(lambda b: b"\xfd" + b),
        st.sampled_from(_sample_frames(MavEndpoint(3, 1))).flatmap(mutated),
    ),
    crc_extra=st.none() | st.integers(0, 255),
    allow=st.booleans(),
)
def test_signer_and_verifier_on_random_bytes(data, crc_extra, allow):
    v = Verifier(KEY, allow_unsigned=allow)
    try:
        v.check(data)
    except RejectedFrame as exc:
        assert exc.reason in SIGNING_REJECT_REASONS
    else:
        assert allow and v.unsigned_accepted == 1
    try:
        signed = Signer(KEY, 7).sign(data, crc_extra)
    except ValueError:
        return
    assert len(signed) == len(data) + 13 and signed[2] & 1
    Verifier(KEY).check(signed)
    rx = MavEndpoint(255, 190, verifier=Verifier(KEY))
    rx.parse(signed)
    assert set(rx.rejects.as_dict()) <= {"bad_crc", "bad_payload", "unknown_message", "bad_flags"}


# --------------------------------------------------------------------------- receivers
@st.composite
def receiver_ops(draw, channels: int):
    ops = []
    for _ in range(draw(st.integers(1, 40))):
        if draw(st.booleans()):
            ops.append(("offer", draw(packets(channels, max_seq=2**64 - 1, max_vid=2**16))))
        else:
            ops.append(("tick", draw(st.one_of(st.integers(1, 3), st.integers(1, 2**40), st.just(2**62)))))
    return ops


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    policy=st.sampled_from(list(ReceiverPolicy)),
    m=st.integers(1, 8),
    data=st.data(),
    j0=st.integers(-(2**63), 2**63),
    delay=st.integers(0, 5),
)
def test_receivers_with_extreme_valid_packets(policy, m, data, j0, delay):
    rx = make_receiver(policy, m, playout_delay_ticks=delay)
    ops = data.draw(receiver_ops(m))
    # sometimes replay a packet (duplicates) and re-offer in reverse (reordering)
    offered = [p for op, p in ops if op == "offer"]
    if offered and data.draw(st.booleans()):
        ops += [("offer", p) for p in reversed(offered)] + [("tick", 1)]
    j = j0
    for op, arg in ops:
        if op == "offer":
            rx.offer(arg)
            continue
        j += arg
        out = rx.tick(j)
        assert isinstance(out, np.ndarray) and out.shape == (m,)
        assert np.isfinite(out).all()
        if rx.passive:
            assert rx.ledger.emitted <= rx.ledger.sent_known, rx.ledger
            assert rx.ledger.margin >= 0.0
    for name in ("offered", "used", "stale", "duplicates", "empty_ticks", "scaled_ticks", "overflow"):
        assert getattr(rx, name) >= 0
    assert rx.used <= rx.offered and rx.duplicates <= rx.offered
    if policy is ReceiverPolicy.PLAYOUT:
        assert rx.pending <= 256


@FEW
@given(
    policy=st.sampled_from(list(ReceiverPolicy)), values=st.lists(any_float, min_size=2, max_size=2), energy=any_float
)
def test_nan_and_inf_never_reach_a_receiver(policy, values, energy):
    """Non-finite values are stopped by WavePacket and by both codecs before any receiver sees them."""
    bad = not all(math.isfinite(v) for v in values) or not (math.isfinite(energy) and energy >= 0)
    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = tx.wavehil_wave_sample_encode(0, energy, 1, 20000, 0, 1, 0, 2, values + [0.0] * 6).pack(tx)
    rx = make_receiver(policy, 2)
    try:
        pkt = MavlinkWaveCodec(2).decode(frame)
    except RejectedFrame as exc:
        assert bad and exc.reason in ("non_finite", "bad_energy")
    else:
        assert not bad
        rx.offer(pkt)
    if bad:
        with pytest.raises(ValueError):
            WavePacket(1, Direction.UP, 1, 0, tuple(values), energy, 20000)
    assert np.isfinite(rx.tick(0)).all()


# --------------------------------------------------------------------------- link config / profiles
f32 = st.one_of(
    st.floats(width=32),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, 0.999, 1.0000001, 1e30, float("nan"), float("inf"), float("-inf")]),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fields=st.fixed_dictionaries(
        {
            "vehicle_id": st.integers(0, 255),
            "direction": st.integers(0, 255),
            "flags": st.one_of(st.integers(0, 65535), st.just(65535)),
            "delay_ms": f32,
            "jitter_ms": f32,
            "loss": f32,
            "loss_corr": f32,
            "duplicate": f32,
            "corrupt": f32,
            "rate_kbps": f32,
            "ge_p": f32,
            "ge_r": f32,
            "ge_loss_bad": f32,
            "ge_loss_good": f32,
            "jitter_dist": st.integers(0, 255),
            "reorder": st.integers(0, 255),
            "blackout_s": f32,
            "reset": st.integers(0, 255),
            "jitter_corr": f32,
            "queue_limit": st.integers(0, 65535),
        }
    )
)
def test_link_config_changes_on_any_field_values(fields):
    tx, rx = MavEndpoint(1, 1), MavEndpoint(1, 1)
    (msg,) = rx.parse(tx.build("WAVEHIL_LINK_CONFIG", **fields))
    try:
        changes = link_config_changes(msg)
    except ValueError:
        return
    assert set(changes) >= {"vehicle_id", "directions", "reset"}
    assert changes["directions"] and all(isinstance(d, Direction) for d in changes["directions"])
    profile_changes = {k: v for k, v in changes.items() if k not in ("vehicle_id", "directions", "reset", "blackout_s")}
    for base in (LinkProfile(), LinkProfile(delay_ms=5.0, loss=0.1, gilbert_elliott={"p": 0.1, "r": 0.5})):
        try:
            new = base.replace(**profile_changes)  # what netem/shim.py does
        except ValueError:
            continue
        new.validate()
        for name in ("delay_ms", "jitter_ms", "loss", "duplicate", "corrupt"):
            assert math.isfinite(getattr(new, name))


@FEW
@given(
    fields=st.fixed_dictionaries(
        {
            "vehicle_id": st.integers(0, 255),
            "controller": st.integers(0, 255),
            "receiver": st.integers(0, 255),
            "epsilon": f32,
            "playout_d": st.integers(0, 65535),
        }
    )
)
def test_mode_changes_on_any_field_values(fields):
    tx, rx = MavEndpoint(1, 1), MavEndpoint(1, 1)
    (msg,) = rx.parse(tx.build("WAVEHIL_MODE", **fields))
    try:
        changes = mode_changes(msg)
    except ValueError:
        return
    if "epsilon" in changes:
        assert math.isfinite(changes["epsilon"]) and changes["epsilon"] > 0


weird = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    st.integers(),
    any_float,
    st.text(max_size=6),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.sampled_from(["uniform", "normal", "pareto", "paretonormal", "off", "", "NaN"]),
    st.sampled_from([np.float64(0.5), np.int64(5), np.bool_(True), np.float32("nan")]),
)
blackout_values = st.one_of(
    weird, st.lists(st.one_of(st.tuples(any_float, any_float), st.lists(weird, max_size=3), weird), max_size=3)
)
ge_values = st.one_of(
    weird,
    st.fixed_dictionaries({"p": any_float | weird, "r": any_float | weird}),
    st.dictionaries(st.sampled_from(["p", "r", "loss_bad", "loss_good", "x"]), any_float, max_size=5),
    st.builds(GilbertElliott, p=st.floats(0, 1), r=st.floats(0, 1)),
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kwargs=st.fixed_dictionaries(
        {},
        optional={
            "delay_ms": weird,
            "jitter_ms": weird,
            "jitter_dist": weird,
            "jitter_corr": weird,
            "reorder": weird,
            "loss": weird,
            "loss_corr": weird,
            "gilbert_elliott": ge_values,
            "duplicate": weird,
            "corrupt": weird,
            "rate_kbps": weird,
            "queue_limit": weird,
            "blackouts": blackout_values,
        },
    )
)
def test_link_profile_random_fields(kwargs):
    try:
        p = LinkProfile(**kwargs)
    except ValueError:
        return
    p.validate()
    assert isinstance(p.reorder, bool) and isinstance(p.queue_limit, int) and p.queue_limit >= 1
    for name in ("delay_ms", "jitter_ms", "loss", "loss_corr", "duplicate", "corrupt", "jitter_corr"):
        assert math.isfinite(getattr(p, name))
    assert all(math.isfinite(a) and math.isfinite(b) and a <= b for a, b in p.blackouts)


# --------------------------------------------------------------------------- scenario loader
def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) and k.isascii() else _toml_value(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):  # TOML basic string; astral characters literally (JSON would use surrogates)
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(doc: dict) -> str:
    """Tiny TOML writer: scalars and inline values at the top, then one [table] per dict."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{_toml_key(k)}]")
            lines += [f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


leaf = st.one_of(
    st.booleans(),
    st.integers(-5, 100),
    st.integers(),
    st.floats(allow_nan=True),
    st.sampled_from([0.0, 0.5, 1.0, 1.5, 20.0, 1e9, -1.0, 1e308]),
    st.text(max_size=8),
    st.sampled_from(["passive", "naive", "zero", "budget", "playout", "off", "uniform", "x"]),
)
weird_value = st.recursive(
    leaf,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(["t", "ned", "yaw", "x"]), inner, max_size=3)
    ),
    max_leaves=6,
)
pos = st.sampled_from([0.0, 0.01, 0.5, 1.0, 2.0, 5.0, 20.0])
prob = st.sampled_from([0.0, 0.01, 0.1, 0.5, 0.99, 1.0])
vec3 = st.lists(st.sampled_from([0.0, 1.0, -1.0, 0.5, -2.0]), min_size=3, max_size=3)
#: Plausible (mostly valid) values per key; the generator swaps in a weird value now and then.
PLAUSIBLE = {
    # [run]
    "duration_s": pos,
    "seed": st.integers(0, 5),
    "controller": st.sampled_from(["passive", "naive"]),
    "receiver": st.sampled_from(["zero", "budget", "playout"]),
    "playout_ticks": st.integers(0, 4),
    "model": st.sampled_from(["exact", "paper"]),
    "epsilon": st.sampled_from([1.0, 6.0, 0.5]),
    "period_ms": st.sampled_from([20.0, 10.0, 40.0]),
    "step_ms": st.sampled_from([1.0, 2.0, 0.5]),
    "discretisation": st.sampled_from(["tustin", "ipesh"]),
    "anti_aliasing": st.booleans(),
    "start": st.fixed_dictionaries({}, optional={"ned": vec3, "yaw": pos}),
    "failsafe": st.sampled_from(["hold", "rtl", "land", "none"]),
    "failsafe_after_s": pos,
    # [gains] / [limits]
    "kp": pos,
    "ki": pos,
    "omega_i": pos,
    "epsilon_b": st.sampled_from([0.002, 0.1, 0.0]),
    "fly_away_m": pos,
    "tilt_rad": pos,
    "diverging_m": pos,
    "tracking_m": pos,
    # [criteria]
    "stable": st.booleans(),
    "final_error_m": pos,
    "rms_error_m": pos,
    "max_error_m": pos,
    "final_yaw_error_rad": pos,
    "ledgers_hold": st.booleans(),
    "lemma1_margin_min": pos,
    "recover_after_blackout_s": pos,
    "recover_error_m": pos,
    "rejected_min": st.integers(0, 5),
    "expect_unstable": st.booleans(),
    # setpoints / trajectory
    "t": pos,
    "ned": vec3,
    "yaw": pos,
    "kind": st.sampled_from(["square", "circle", "figure8", "spiral"]),
    "size_m": pos,
    "period_s": pos,
    "altitude_m": pos,
    "center": st.lists(st.sampled_from([0.0, 1.0]), min_size=2, max_size=2),
    "laps": st.integers(1, 3),
    "step_s": st.sampled_from([0.5, 0.25, 1.0]),
    # link fields
    "delay_ms": pos,
    "jitter_ms": pos,
    "jitter_dist": st.sampled_from(["uniform", "normal", "pareto", "paretonormal"]),
    "jitter_corr": prob,
    "reorder": st.booleans(),
    "loss": prob,
    "loss_corr": prob,
    "gilbert_elliott": st.one_of(
        st.just("off"), st.fixed_dictionaries({"p": prob, "r": prob}, optional={"loss_bad": prob})
    ),
    "duplicate": prob,
    "corrupt": prob,
    "rate_kbps": st.one_of(pos, st.just("off")),
    "queue_limit": st.integers(1, 2000),
    "blackouts": st.lists(st.lists(pos, min_size=2, max_size=2), max_size=2),
    "trace": st.sampled_from(["traces/missing.csv", "example.toml", ""]),
}
RUN_KEYS = [
    "duration_s",
    "seed",
    "controller",
    "receiver",
    "playout_ticks",
    "model",
    "epsilon",
    "period_ms",
    "step_ms",
    "discretisation",
    "anti_aliasing",
    "start",
    "failsafe",
    "failsafe_after_s",
]
CRIT_KEYS = [
    "stable",
    "final_error_m",
    "rms_error_m",
    "max_error_m",
    "final_yaw_error_rad",
    "ledgers_hold",
    "lemma1_margin_min",
    "recover_after_blackout_s",
    "recover_error_m",
    "rejected_min",
    "expect_unstable",
]
LINK_FIELDS = [
    "delay_ms",
    "jitter_ms",
    "jitter_dist",
    "jitter_corr",
    "reorder",
    "loss",
    "loss_corr",
    "gilbert_elliott",
    "duplicate",
    "corrupt",
    "rate_kbps",
    "queue_limit",
    "blackouts",
]


# (rare branches test ``== 5``: hypothesis favours boundary values such as 0)
@st.composite
def _fields(draw, keys, max_size=4, required=()):
    out = {}
    chosen = list(required) + [
        k for k in draw(st.lists(st.sampled_from(keys), max_size=max_size, unique=True)) if k not in required
    ]
    for k in chosen:
        out[k] = draw(weird_value) if draw(st.integers(0, 12)) == 5 else draw(PLAUSIBLE[k])
    if draw(st.integers(0, 40)) == 5:
        out[draw(st.sampled_from(["bogus", "Loss", "delay"]))] = draw(weird_value)
    return out


@st.composite
def scenario_docs(draw):
    doc: dict = {}
    if draw(st.integers(0, 15)) != 5:
        doc["criteria"] = draw(_fields(CRIT_KEYS, 2, required=(draw(st.sampled_from(CRIT_KEYS[:7])),)))
    else:
        doc["criteria"] = draw(weird_value)
    for name, keys in (
        ("run", RUN_KEYS),
        ("gains", ["kp", "ki", "omega_i", "epsilon_b"]),
        ("limits", ["fly_away_m", "tilt_rad", "diverging_m", "tracking_m"]),
    ):
        if draw(st.booleans()):
            doc[name] = draw(_fields(keys))
    if draw(st.booleans()):
        doc["setpoints"] = draw(st.lists(_fields(["yaw"], 1, required=("t", "ned")), max_size=3))
    if draw(st.integers(0, 3)) == 0:
        doc["trajectory"] = draw(
            st.lists(
                _fields(
                    ["altitude_m", "center", "yaw", "laps", "step_s"], 2, required=("kind", "t", "size_m", "period_s")
                ),
                max_size=2,
            )
        )
    if draw(st.booleans()):
        link = {}
        for d in draw(st.lists(st.sampled_from(["both", "up", "down"]), max_size=3, unique=True)):
            sec = draw(_fields(LINK_FIELDS + ["trace"], 3))
            if draw(st.booleans()):
                sec["at"] = draw(st.lists(_fields(LINK_FIELDS, 2, required=("t",)), max_size=3))
            link[d] = sec
        doc["link"] = link
    for k in ("name", "description"):
        if draw(st.integers(0, 4)) == 0:
            doc[k] = draw(st.text(max_size=10)) if draw(st.integers(0, 5)) != 5 else draw(weird_value)
    if draw(st.integers(0, 20)) == 5:
        doc["bogus"] = draw(weird_value)
    return doc


@settings(
    max_examples=int(os.environ.get("FUZZ_SCENARIO_EXAMPLES", "100")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(doc=scenario_docs())
def test_scenario_loader_on_random_documents(doc, tmp_path):
    from wavehil.app.scenario import Scenario, ScenarioError, load_scenario

    path = tmp_path / "fuzz.toml"
    path.write_text(to_toml(doc))
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        assert str(exc)
        return
    assert isinstance(sc, Scenario)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    text=st.one_of(
        st.text(max_size=200),
        st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
        st.sampled_from(
            [
                "[criteria]\nverdict = 'ok'\n",
                "[criteria]\n[run]\nduration_s = -1\n",
                "criteria = 1",
                "[[criteria]]",
                "\x00",
                "[link.up]\nat = [{t = 1}]\n",
            ]
        ),
    )
)
def test_scenario_loader_on_random_text(text, tmp_path):
    from wavehil.app.scenario import Scenario, ScenarioError, load_scenario

    path = tmp_path / "text.toml"
    path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
    try:
        assert isinstance(load_scenario(path), Scenario)
    except ScenarioError:
        pass


def test_scenario_loader_bad_paths(tmp_path):
    from wavehil.app.scenario import ScenarioError, load_scenario

    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[criteria]")
    for p in (tmp_path / "missing.toml", tmp_path, tmp_path / "bin.toml"):
        with pytest.raises(ScenarioError):
            load_scenario(p)


# --------------------------------------------------------------------------- CLI
# Each flag gets a value that is usually valid (so whole runs happen) and sometimes an edge case.
# Run lengths stay tiny: --duration is always given (it also overrides a scenario's), and no
# value makes the vehicle step tiny while still valid.
_BAD = ["", "abc", "nan", "inf", "-inf", "-1", "0x10", "\u0663", "1e-320", "1e308"]
_NUM = {  # flag: (valid values, edge values)
    "--epsilon": (["1", "6", "0.5", "100"], _BAD + ["0", "5e-324", "1e-300", "1e300"]),
    "--period-ms": (["20", "10", "40"], _BAD + ["0", "2.5", "1e9", "1e300"]),
    "--step-ms": (["1", "0.5", "2", "5"], ["", "abc", "nan", "inf", "-1", "0", "3", "20", "1e308", "1e-320"]),
    "--kp": (["2", "0", "10"], _BAD + ["0", "1e300"]),
    "--ki": (["4", "0.1", "20"], _BAD + ["0", "1e300"]),
    "--omega-i": (["3", "0.5"], _BAD + ["0", "1e300"]),
    "--epsilon-b": (["0.002", "0.1"], _BAD + ["0", "1e300"]),
    "--seed": (["0", "1", "12345", "99999999999999999999999"], ["-1", "-99", "1.5", "x", "2**70", ""]),
    "--failsafe-after-s": (["2", "0.01", "100"], _BAD + ["0", "5e-324"]),
    "--playout-ticks": (["0", "2", "5"], ["-1", "100000", "x", "1.5", ""]),
    "--delay-ms": (["0", "20", "250"], _BAD + ["1e300", "5e-324"]),
    "--jitter-ms": (["0", "5"], _BAD + ["1e300"]),
    "--loss": (["0", "0.1", "1"], _BAD + ["1.0000001", "2"]),
    "--loss-corr": (["0", "0.5"], _BAD + ["1", "0.9999999"]),
    "--duplicate": (["0", "0.3"], _BAD + ["2"]),
    "--corrupt": (["0", "0.3", "1"], _BAD + ["2"]),
    "--up-loss": (["0", "0.5"], _BAD),
    "--down-delay-ms": (["0", "40"], _BAD),
}
_CHOICE = {
    "--setpoint": (
        ["1:1,0,-1,0", "0:0,0,0,0.5", "0.01:2,2,-2,3"],
        ["x", "1:a,b,c,d", "-1:0,0,0,0", "1:nan,0,0,0", "1:1e308,0,0,0", "", "1:1,2", "1:1e300,1e300,0,0"],
    ),
    "--controller": (["passive", "naive"], ["other", ""]),
    "--receiver": (["zero", "budget", "playout"], ["hold_last", "x"]),
    "--model": (["exact", "paper"], ["x"]),
    "--discretisation": (["tustin", "ipesh"], ["x"]),
    "--failsafe": (["hold", "rtl", "land", "none"], ["x"]),
    "--jitter-dist": (["uniform", "normal", "pareto", "paretonormal"], ["x"]),
    "--blackout": (["0:0.01", "1:2", "0.01:0.02"], ["2:1", "a:b", "0:nan", "0:inf", "1", "-1:1", "0:1:2", "0:1e308"]),
    "--unknown-flag": ([], ["1"]),
}
SIM_FLAGS = {**_NUM, **_CHOICE}
DURATIONS = (["0.02", "0.04"], ["0", "-1", "nan", "x", "1e-9", "inf", "1e308"])
SWITCHES = ["--reorder", "--quiet", "--help-not", "-x"]

#: Inputs the fuzzer found that crash ``wavehil sim`` with a traceback (bugs outside this
#: test's modules, reported to the lead): each is a strict xfail below and is tolerated by
#: the random test. Delete an entry once its bug is fixed (the xfail then fails as XPASS).
KNOWN_CLI_CRASHES: dict[tuple[str, str], str] = {  # were tracebacks before the CLI bounded its inputs
    ("--seed", "-1"): "ValueError from numpy SeedSequence (negative seed accepted by argparse type=int)",
    ("--seed", "-99"): "ValueError from numpy SeedSequence",
    ("--kp", "1e308"): "ValueError 'b0 must be finite' from the lag compensator discretisation",
    ("--ki", "1e308"): "ValueError from the lag compensator discretisation",
    ("--omega-i", "1e308"): "ValueError from the lag compensator discretisation",
    ("--epsilon-b", "1e308"): "ValueError 'a1 must be finite' from the lag compensator discretisation",
    ("--epsilon", "1e-320"): "subnormal epsilon: NaN wave values -> ValueError in WavePacket",
    ("--epsilon", "5e-324"): "subnormal epsilon: NaN wave values -> ValueError in WavePacket",
    ("--period-ms", "1e308"): "ValueError 'aa_filter must be stable' from the sampler",
    ("--period-ms", "1e300"): "ValueError 'aa_filter must be stable' from the sampler",
    ("--period-ms", "1e9"): "ValueError 'aa_filter peak gain' from the sampler",
    ("--step-ms", "1e-320"): "OverflowError: float infinity to integer",
    ("--failsafe-after-s", "1e308"): "OverflowError: float infinity to integer",
    ("--duration", "1e308"): "OverflowError: float infinity to integer",
}


def _run_cli(argv):
    from wavehil.app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code
    return code, err.getvalue()


def _arg(flag: str, val: str) -> list[str]:
    return [f"{flag}={val}"] if val.startswith("-") or not val else [flag, val]


@st.composite
def sim_argv(draw):
    positional = draw(st.sampled_from([None, None, "missing.toml", str(ROOT / "scenarios" / "ideal.toml")]))
    valid, edge = DURATIONS
    duration = draw(st.sampled_from(valid) if draw(st.integers(0, 4)) else st.sampled_from(edge))
    argv = ["sim"] + ([positional] if positional else []) + _arg("--duration", duration) + ["--quiet"]
    pairs = [("--duration", duration)]
    for flag in draw(st.lists(st.sampled_from(sorted(SIM_FLAGS)), max_size=6, unique=True)):
        valid, edge = SIM_FLAGS[flag]
        pool = valid if valid and draw(st.integers(0, 3)) else edge
        val = draw(st.sampled_from(pool))
        argv += _arg(flag, val)
        pairs.append((flag, val))
    argv += draw(st.lists(st.sampled_from(SWITCHES), max_size=2, unique=True))
    return argv, pairs


@settings(
    max_examples=int(os.environ.get("FUZZ_CLI_EXAMPLES", "80")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(case=sim_argv())
def test_cli_sim_random_flags(case):
    argv, pairs = case
    try:
        code, text = _run_cli(argv)
    except Exception:
        raise
    assert "Traceback" not in text
    assert code in (0, 1, 2), (argv, code, text)
    if code == 2:
        assert "error" in text, (argv, text)


@pytest.mark.parametrize("flag,value", sorted(KNOWN_CLI_CRASHES))
def test_cli_crashes_found_by_the_fuzzer_are_one_line_errors(flag, value):
    """Regression list of crashes the fuzzer found (now bounded at the CLI): each is a one-line error (exit 2)."""
    code, text = _run_cli(["sim", "--duration", "0.04", "--quiet", *_arg(flag, value)])
    assert code == 2 and "error" in text
