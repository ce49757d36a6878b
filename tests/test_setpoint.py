"""Tests of wavehil.groundstation.setpoint: piecewise-constant x_d(t), the IPES reference, the CLI form."""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wavehil.groundstation.setpoint import SetpointSchedule, ipes_reference, ipes_reference_values, parse_setpoint

START = (0.0, 0.0, 0.0, 0.0)
A = (1.0, 2.0, 3.0, 4.0)
B = (-1.0, 0.0, 0.5, 0.0)


def schedule():
    return SetpointSchedule(START, [(1.0, A), (3.0, B)])


def test_value_at_is_right_continuous_piecewise_constant():
    s = schedule()
    np.testing.assert_array_equal(s.value_at(0.0), START)
    np.testing.assert_array_equal(s.value_at(0.999), START)
    np.testing.assert_array_equal(s.value_at(1.0), A)  # the new value holds from its time on
    np.testing.assert_array_equal(s.value_at(2.5), A)
    np.testing.assert_array_equal(s.value_at(3.0), B)
    np.testing.assert_array_equal(s.value_at(1e6), B)
    np.testing.assert_array_equal(s.value_at(-5.0), START)  # before everything: start


def test_integral_matches_hand_computed_piecewise_sums():
    s = schedule()
    # [0.5, 4]: 0.5 s of START + 2 s of A + 1 s of B = (2 − 1, 4 + 0, 6 + 0.5, 8 + 0)
    # all terms are small binary fractions, so the sum is exact: compare with equality
    np.testing.assert_array_equal(s.integral(0.5, 4.0), [1.0, 4.0, 6.5, 8.0])
    # inside one piece: 0.25 s of A
    np.testing.assert_array_equal(s.integral(1.5, 1.75), [0.25, 0.5, 0.75, 1.0])
    # exactly on the breakpoints: [1, 3] is 2 s of A
    np.testing.assert_array_equal(s.integral(1.0, 3.0), [2.0, 4.0, 6.0, 8.0])
    # empty interval
    np.testing.assert_array_equal(s.integral(2.0, 2.0), 0.0)
    # non-binary fractions: 0.3 s of START + 0.7 s of A + 0.1 s of B ... to rounding (1e-15)
    np.testing.assert_allclose(s.integral(0.7, 3.1), np.array(A) * 2.0 + np.array(B) * 0.1, rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match="t0 <= t1"):
        s.integral(2.0, 1.0)
    with pytest.raises(ValueError, match="t1"):
        s.integral(0.0, float("inf"))


def reference_integral(start, entries, t0, t1):
    """Independent reference: Σ over pieces of value × overlap of [t0, t1] with the piece."""
    times = [-math.inf] + [t for t, _ in entries] + [math.inf]
    values = [start] + [v for _, v in entries]
    acc = np.zeros(4)
    for k, v in enumerate(values):
        overlap = min(t1, times[k + 1]) - max(t0, times[k])
        if overlap > 0:
            acc += np.asarray(v) * overlap
    return acc


finite = st.floats(min_value=-100, max_value=100, allow_nan=False)
setpoints = st.tuples(finite, finite, finite, finite)


@settings(max_examples=200, deadline=None)
@given(
    start=setpoints,
    entries=st.lists(st.tuples(st.floats(0, 50), setpoints), max_size=8),
    t0=st.floats(-5, 60),
    dt=st.floats(0, 30),
    cut=st.floats(0, 1),
)
def test_integral_matches_overlap_reference_and_is_additive(start, entries, t0, dt, cut):
    s = SetpointSchedule(start, entries)
    t1 = t0 + dt
    tm = t0 + cut * (t1 - t0)
    ref = reference_integral(s.start, s.entries, t0, t1)
    scale = 100.0 * max(dt, 1.0)  # |value| ≤ 100: absolute rounding bound ~1e-13 of this
    np.testing.assert_allclose(s.integral(t0, t1), ref, rtol=0, atol=1e-12 * scale)
    # additivity over a split point (same bound)
    np.testing.assert_allclose(s.integral(t0, tm) + s.integral(tm, t1), s.integral(t0, t1), rtol=0, atol=1e-12 * scale)


def test_entries_are_sorted_and_equal_times_keep_the_last():
    s = SetpointSchedule(START, [(3.0, B), (1.0, A), (1.0, B)])
    assert s.entries == ((1.0, B), (3.0, B))
    assert len(s) == 2
    s2 = SetpointSchedule(START)  # no entries: held start
    np.testing.assert_array_equal(s2.value_at(10.0), START)
    assert s2.entries == ()


def test_add_replaces_later_entries():
    s = SetpointSchedule(START, [(1.0, A), (3.0, B), (5.0, A)])
    s.add(2.0, (9.0, 9.0, 9.0, 9.0))
    assert s.entries == ((1.0, A), (2.0, (9.0, 9.0, 9.0, 9.0)))
    np.testing.assert_array_equal(s.value_at(4.0), [9.0, 9.0, 9.0, 9.0])
    s.add(1.0, B)  # same time as an existing entry: it is replaced too
    assert s.entries == ((1.0, B),)
    with pytest.raises(ValueError, match="setpoint"):
        s.add(1.0, (0.0, 0.0, math.nan, 0.0))
    assert s.entries == ((1.0, B),)  # a rejected add changes nothing


def _searched(s: SetpointSchedule, t: float):
    """x_d(t) found by the search alone (the pre-interval lookup): the entry in force at t, or the start."""
    k = bisect_right([ts for ts, _ in s.entries], t) - 1
    return s.entries[k][1] if k >= 0 else tuple(s.start.tolist())


@settings(max_examples=100, deadline=None)
@given(
    entries=st.lists(st.tuples(st.sampled_from([0.0, -0.0, 0.02, 0.5, 1.0, 1.5, 3.0]), setpoints), max_size=5),
    times=st.lists(st.sampled_from([-1.0, -0.0, 0.0, 0.01, 0.02, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 1e9]), max_size=30),
    add_at=st.integers(0, 30),
)
def test_value_tuple_keeps_the_answer_of_the_search_across_intervals_and_adds(entries, times, add_at):
    """The interval kept of the last lookup answers what the search answers, at the edges too, and after an add."""
    s = SetpointSchedule(START, entries)
    for k, t in enumerate(times):
        if k == add_at:
            s.add(0.75, B)  # the entries change under the kept interval
        got = s.value_tuple(t)
        assert got == _searched(s, t) and got is s.value_tuple(t), (t, s.entries)
        np.testing.assert_array_equal(s.value_at(t), got)


def test_value_tuple_checks_every_time_outside_the_kept_interval():
    s = SetpointSchedule(START, [(1.0, A)])
    assert s.value_tuple(0.5) == tuple(START) and s.value_tuple(2.0) == A  # the start's interval, then the last one
    for bad in (math.inf, -math.inf, math.nan, True):
        with pytest.raises(ValueError):
            s.value_tuple(bad)
    assert s.value_tuple(-5.0) == tuple(START) and s.value_tuple(5) == A  # any finite time, an int too


@pytest.mark.parametrize(
    "start, entries, match",
    [
        ((0.0, 0.0, 0.0), [], "start"),
        ((0.0, 0.0, 0.0, math.nan), [], "start"),
        (START, [(-1.0, A)], "time must be >= 0"),
        (START, [(math.inf, A)], "time"),
        (START, [(1.0, (1.0, 2.0))], "value"),
        (START, [(1.0, (1.0, 2.0, math.inf, 0.0))], "value"),
        (START, [(1.0,)], "pair"),
        (START, [("1", A)], "time"),
    ],
)
def test_schedule_rejects_bad_input(start, entries, match):
    with pytest.raises(ValueError, match=match):
        SetpointSchedule(start, entries)


def test_value_at_rejects_non_finite_time():
    with pytest.raises(ValueError, match="finite"):
        schedule().value_at(math.nan)


@pytest.mark.parametrize("T", [0.005, 0.02, 0.1])
@pytest.mark.parametrize("j", [0, 1, 7, 12345])
def test_ipes_reference_of_held_setpoint_is_minus_sqrt_t_times_setpoint(T, j):
    x_d = np.array([2.0, 1.0, -1.0, 0.5])
    r = ipes_reference(SetpointSchedule(x_d), j, T)
    # docs/theory.md §1.6: r_c = −√T·x_d for a held setpoint; computed as −√T × mean, so the only
    # rounding is the mean of a constant (1 ulp): rtol 1e-15.
    np.testing.assert_allclose(r, -math.sqrt(T) * x_d, rtol=1e-15)


def test_ipes_reference_straddling_a_change_is_the_weighted_mix():
    T = 0.02
    s = SetpointSchedule(START, [(0.025, A)])
    # period j = 1 is [0.02, 0.04): 0.005 s of START and 0.015 s of A
    r = ipes_reference(s, 1, T)
    expected = -(0.25 * np.array(START) + 0.75 * np.array(A)) * math.sqrt(T)
    # the weights come from float differences of decimal times: ~1e-15 relative to |r|
    np.testing.assert_allclose(r, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(ipes_reference(s, 0, T), 0.0)  # before the change
    # the definition: −(1/√T) ∫ over the period
    np.testing.assert_allclose(r, -s.integral(0.02, 0.04) / math.sqrt(T), rtol=1e-12)


def test_ipes_reference_validation():
    s = schedule()
    for j in (-1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="j"):
            ipes_reference(s, j, 0.02)  # type: ignore[arg-type]  # the wrong types are the point
    for T in (0.0, -0.02, math.nan, math.inf):
        with pytest.raises(ValueError, match="period_s"):
            ipes_reference(s, 0, T)
    assert ipes_reference(s, np.int64(3), 0.02).shape == (4,)  # numpy integers are fine


def test_ipes_reference_values_are_the_array_formulas_floats():
    """The per-tick list form gives −√T·(∫x_d/(t1 − t0)) of the arrays bit for bit, straddling changes too."""
    s = SetpointSchedule((0.0, -0.0, -1.0, 0.3), [(0.031, (1.0, 0.5, -2.0, 0.1)), (0.5, (-3.0, 0.0, -0.0, 2.0))])
    for T in (0.02, 0.013):
        for j in range(60):
            t0, t1 = j * T, (j + 1) * T
            expected = -math.sqrt(T) * (s.integral(t0, t1) / (t1 - t0))  # the formula before the list form
            values = ipes_reference_values(s, j, T)
            assert all(type(v) is float for v in values)
            assert np.array(values).tobytes() == expected.tobytes() == ipes_reference(s, j, T).tobytes(), (T, j)
            assert s.integral_values(t0, t1) == s.integral(t0, t1).tolist()
    bad: tuple[object, ...] = (-1, 1.5, True)
    for wrong in bad:
        with pytest.raises(ValueError, match="j"):
            ipes_reference_values(s, wrong, 0.02)  # type: ignore[arg-type]  # the wrong types are the point
    assert len(ipes_reference_values(s, np.int64(3), 0.02)) == 4


@pytest.mark.parametrize(
    "text, expected",
    [
        ("1:1,0.5,-1,0.3", (1.0, (1.0, 0.5, -1.0, 0.3))),
        ("0:0,0,0,0", (0.0, (0.0, 0.0, 0.0, 0.0))),
        (" 2.5 : 1e1, -2, 3 , 4 ", (2.5, (10.0, -2.0, 3.0, 4.0))),
    ],
)
def test_parse_setpoint_accepts_good_text(text, expected):
    assert parse_setpoint(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "1:1,2",
        "x:1,2,3,4",
        "1:nan,0,0,0",
        "1:inf,0,0,0",
        "1:0,0,0,-inf",
        "inf:0,0,0,0",
        "-1:0,0,0,0",
        "1:1,2,3,4,5",
        "1:1,,3,4",
        "1:1,2,3,4:5",
        "1;1,2,3,4",
        "1,2,3,4",
        "",
        ":",
    ],
)
def test_parse_setpoint_rejects_bad_text(text):
    with pytest.raises(ValueError) as info:
        parse_setpoint(text)
    assert repr(text) in str(info.value)  # the message quotes the offending text


def test_parse_setpoint_round_trips_into_a_schedule():
    t, value = parse_setpoint("1:1,0.5,-1,0.3")
    s = SetpointSchedule(START)
    s.add(t, value)
    np.testing.assert_array_equal(s.value_at(1.0), [1.0, 0.5, -1.0, 0.3])


def test_big_jumps_inside_the_geofence_are_accepted_and_the_fence_still_holds():
    """Issue #13: the shaper moves the vehicle at a bounded speed, so the old 20 m jump limit is gone by
    default (100 m, the fence's diameter); the geofence and the altitude band still reject."""
    from wavehil.groundstation.setpoint import SetpointLimits

    limits = SetpointLimits()
    assert limits.check((50.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))[0] == 50.0
    assert limits.check((-30.0, 40.0, -10.0, 3.1), (0.0, 0.0, 0.0, 0.0))[:3] == (-30.0, 40.0, -10.0)
    with pytest.raises(ValueError, match="geofence"):
        limits.check((50.1, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="above the 30 m limit"):
        limits.check((0.0, 0.0, -30.5, 0.0), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="step limit"):
        SetpointLimits(max_step_m=20.0).check((25.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
