"""Tests for wavehil.shared.packets and wavehil.shared.samples: packet model, reject reasons and counting (docs/theory.md §4.1).

The wave codec itself (wavehil.shared.mavcodec.MavlinkWaveCodec) is tested in test_mavlink.py and
fuzzed in test_fuzz.py.
"""

import math

import pytest

from wavehil.shared.packets import REJECT_REASONS, RejectCounter, RejectedFrame
from wavehil.shared.samples import Direction, PacketSequencer, WavePacket, sample_energy


def test_reject_reasons_are_the_wave_codecs():
    from wavehil.shared.mavcodec import WAVE_REJECT_REASONS

    assert WAVE_REJECT_REASONS is REJECT_REASONS
    assert len(set(REJECT_REASONS)) == len(REJECT_REASONS)
    assert all(r == r.lower() and " " not in r for r in REJECT_REASONS)  # snake_case keys of the counters


def test_rejected_frame_carries_its_reason():
    exc = RejectedFrame("bad_crc", "0x1234 != 0x4321")
    assert exc.reason == "bad_crc" and str(exc) == "bad_crc: 0x1234 != 0x4321"
    assert str(RejectedFrame("truncated")) == "truncated"


def test_wave_packet_validation_and_coercion():
    p = WavePacket(1, 1, 2, 3, [1, 2.5], 7.25, 10)  # int direction, list values are converted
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
        base = dict(vehicle_id=1, direction=0, seq=0, sender_time_us=0, values=(0.0,), energy=0.0, period_us=1)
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
    d["bad_crc"] = 99  # a copy
    assert c.as_dict()["bad_crc"] == 2


def test_sequencer_stamps_seq_and_cumulative_energy():
    s = PacketSequencer(3, Direction.UP, 2, 20000)
    p0 = s.make((3.0, 4.0), 0)
    p1 = s.make([1.0, 0.0], 20000)
    assert (p0.seq, p0.energy, p1.seq, p1.energy) == (0, 25.0, 1, 26.0)  # exact small integers
    assert p1.period_us == 20000 and p1.vehicle_id == 3 and p1.direction is Direction.UP
    s.set_period_us(10000)
    assert s.make((0.0, 0.0), 1).period_us == 10000
    with pytest.raises(ValueError, match="values"):
        s.make((1.0,), 0)
    with pytest.raises(ValueError, match="finite"):
        s.make((math.nan, 0.0), 0)
    assert s.seq == 3  # failed calls do not advance


def _fsum_of_squares(values) -> float:
    """The definition: math.fsum of the float64 squares, inf when a partial sum overflows."""
    try:
        return math.fsum(x * x for x in values)
    except OverflowError:
        return math.inf


@pytest.mark.parametrize("n", [1, 3, 4, 5, 8])
def test_sample_energy_is_the_correctly_rounded_sum_of_squares_for_every_length(n):
    """Four values (the loop's channels) take an unrolled path: the same float as the definition, for
    floats, ints, numpy scalars and arrays, -0.0, subnormals, non-finite values and overflow."""
    import random

    import numpy as np

    rnd = random.Random(n)
    cases = [[rnd.uniform(-1e3, 1e3) for _ in range(n)] for _ in range(200)]
    cases += [[1e154] * n, [1e300] + [1.0] * (n - 1), [5e-324] * n, [-0.0] * n, [math.inf] * n]
    cases += [[math.nan] + [1.0] * (n - 1), [10**200] * n, list(range(n))]
    for v in cases:
        want = _fsum_of_squares(v)
        got = [sample_energy(v), sample_energy(tuple(v)), sample_energy(iter(v))]
        if all(isinstance(x, float) for x in v):
            with np.errstate(over="ignore"):  # numpy scalars' squares overflow with a warning
                got += [sample_energy(np.array(v)), sample_energy(tuple(np.array(v)))]
        assert all(g == want or (g != g and want != want) for g in got), (v, got, want)


def test_sample_energy_order_independent():
    # fsum is correctly rounded, so any order of the same squares gives the same float
    v = [1e16, 1.0, -1e16, 3.0]
    assert sample_energy(v) == sample_energy(list(reversed(v))) == math.fsum(x * x for x in v)
    assert sample_energy([1e154, 1e154, 1e154]) == math.inf
