"""Tests for wavehil.shared.sampling: passive sampler and passive hold (docs/theory.md §3)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wavehil.shared.sampling import PassiveHold, PassiveSampler, aa_peak_gain, default_aa_filter, validate_aa_filter

# Relative tolerance for energy inequalities that hold exactly in real arithmetic: every energy is a
# float64 sum of at most a few thousand squares, so rounding is < 1e-13 relative; 1e-12 leaves margin
# while a real violation (e.g. a gain of 1 + 1e-9, or a missing 1/sqrt(N)) is orders of magnitude larger.
REL = 1e-12

knot = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False, allow_infinity=False)


def _le(a: float, b: float) -> bool:
    return a <= b * (1.0 + REL) + 1e-300


def _filter_choice(kind: str, ratio: int):
    if kind == "none":
        return None
    if kind == "butter":
        return default_aa_filter(ratio)
    if kind == "first_order":  # (1-p)/(1 - p z^-1): DC gain 1 = peak gain
        return (0.3,), (1.0, -0.7)
    if kind == "fir_boxcar":  # (1 + z^-1)/2: peak gain 1 at DC
        return (0.5, 0.5), (1.0,)
    if kind == "static":  # a pure gain < 1
        return (0.8,), (1.0,)
    raise AssertionError(kind)


@settings(max_examples=150, deadline=None)
@given(
    data=st.data(),
    channels=st.integers(1, 4),
    h=st.sampled_from([1e-3, 2.5e-3, 0.01]),
    ratios=st.lists(st.integers(1, 8), min_size=1, max_size=10),
    kind=st.sampled_from(["none", "butter", "first_order", "fir_boxcar", "static"]),
)
def test_sampler_energy_chain_every_prefix(data, channels, h, ratios, kind):
    # Piecewise-linear u_p(t): linear from a to b over each fast step of length h, so exactly
    #   integral u_p = h (a + b) / 2  and  integral u_p^2 = h (a^2 + a b + b^2) / 3.
    steps = sum(ratios)
    knots = data.draw(arrays(np.float64, (steps + 1, channels), elements=knot))
    a, b = knots[:-1], knots[1:]
    fast = math.sqrt(h) * (a + b) / 2.0  # IPES u(i) = (1/sqrt h) * integral
    cont = (h * (a * a + a * b + b * b) / 3.0).sum(axis=1)  # integral of |u_p|^2 per step

    sampler = PassiveSampler(channels, h, ratios[0], _filter_choice(kind, ratios[0]))
    i = 0
    sent_direct = 0.0
    for n in ratios:
        sampler.set_ratio(n)  # rate change at a block boundary
        us = sampler.sample_block(fast[i : i + n])
        i += n
        assert us.shape == (channels,)
        sent_direct += float(us @ us)
        cont_prefix = float(cont[:i].sum())
        fast_prefix = float((fast[:i] ** 2).sum())
        assert math.isclose(sampler.fast_energy, fast_prefix, rel_tol=REL, abs_tol=1e-300)
        assert math.isclose(sampler.sent_energy, sent_direct, rel_tol=REL, abs_tol=1e-300)
        # the chain of docs/theory.md §3.4, for this prefix
        assert _le(sampler.sent_energy, sampler.filtered_energy)
        assert _le(sampler.filtered_energy, sampler.fast_energy)
        assert _le(sampler.fast_energy, cont_prefix)
    assert sampler.blocks == len(ratios)


@settings(max_examples=100, deadline=None)
@given(
    u=arrays(np.float64, (4,), elements=knot),
    h=st.sampled_from([1e-3, 5e-3]),
    ratios=st.lists(st.integers(1, 8), min_size=1, max_size=6),
)
def test_dc_consistency_no_filter(u, h, ratios):
    # A constant wave U gives u(i) = sqrt(h) U, and u_s = sqrt(N h) U = sqrt(T_N) U for every block,
    # including after a ratio change. Tolerance 1e-14 relative: a sum of N <= 8 equal terms and two
    # square roots, i.e. a few ulp.
    s = PassiveSampler(4, h, ratios[0])
    for n in ratios:
        s.set_ratio(n)
        assert s.network_period_s == pytest.approx(n * h, rel=1e-15)
        us = s.sample_block(np.tile(math.sqrt(h) * u, (n, 1)))
        np.testing.assert_allclose(us, math.sqrt(n * h) * u, rtol=1e-14, atol=1e-300)


@pytest.mark.parametrize("ratio", [2, 4, 5, 10, 20])
def test_dc_consistency_with_default_filter(ratio):
    # The Butterworth has unity DC gain (up to rounding), so after its transient decays (poles have
    # radius < 0.95 for these ratios: 600 blocks * ratio samples shrink it below 1e-30) the output is
    # sqrt(T_N) U again. Tolerance 1e-12 relative covers the DC-gain rounding (~1e-14 for N=50) and
    # the float error of the recursive filter.
    h = 1e-3
    u = np.array([1.0, -2.0, 0.5, 3.0])
    s = PassiveSampler(4, h, ratio, default_aa_filter(ratio))
    block = np.tile(math.sqrt(h) * u, (ratio, 1))
    for _ in range(600):
        us = s.sample_block(block)
    np.testing.assert_allclose(us, math.sqrt(ratio * h) * u, rtol=1e-12)


def test_default_filter_properties():
    assert default_aa_filter(1) == ((1.0,), (1.0,))
    for n in (2, 3, 4, 8, 20, 50):
        b, a = default_aa_filter(n)
        assert len(b) == len(a) == 3  # 2nd order
        assert aa_peak_gain(b, a) <= 1.0 + 1e-12  # passes the bound by rounding only
        assert sum(b) / sum(a) == pytest.approx(1.0, rel=1e-12)  # unity DC gain
        validate_aa_filter(b, a)  # accepted


def test_default_filter_is_scipys_butterworth():
    # the closed form replaces scipy.signal.butter(2, 1/N) (so that importing the sampler loads no
    # scipy); both round a handful of float64 operations, so they agree to a few ulp: 1e-14 absolute
    # on coefficients of magnitude <= 2, while a wrong prewarp or pole pair is off by > 1e-3
    from scipy import signal

    for n in (2, 3, 4, 5, 8, 10, 20, 50, 100, 1000):
        b, a = default_aa_filter(n)
        b_ref, a_ref = signal.butter(2, 1.0 / n)
        np.testing.assert_allclose(b, b_ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-14)


def test_filter_with_gain_above_one_rejected():
    with pytest.raises(ValueError, match="peak gain"):
        PassiveSampler(4, 1e-3, 4, ((1.5,), (1.0,)))
    # resonant: DC gain 0.2/1.81 < 1 but |H(e^{j pi/2})| = 0.2/0.19 > 1
    with pytest.raises(ValueError, match="peak gain"):
        PassiveSampler(4, 1e-3, 4, ((0.2,), (1.0, 0.0, 0.81)))
    # a Butterworth scaled by 1 + 1e-6 exceeds the 1e-9 tolerance
    b, a = default_aa_filter(4)
    with pytest.raises(ValueError, match="peak gain"):
        PassiveSampler(4, 1e-3, 4, ([x * (1 + 1e-6) for x in b], a))


def test_narrow_resonance_between_grid_points_is_found():
    # Pole radius 1 - 1e-6 half-way between grid frequencies: the 8192-point grid sees a gain
    # ~200x below the true peak. The numerator is scaled so that the true peak is about 1.01.
    r = 1.0 - 1e-6
    w0 = 1000.5 * math.pi / 8191
    a = np.array([1.0, -2.0 * r * math.cos(w0), r * r])
    peak_unit = abs(1.0 / np.polyval(a[::-1], np.exp(-1j * w0)))  # |1/A(e^{j w0})|
    b = [1.01 / peak_unit]
    assert aa_peak_gain(b, a) == pytest.approx(1.01, rel=1e-3)
    with pytest.raises(ValueError, match="peak gain"):
        validate_aa_filter(b, a)


@pytest.mark.parametrize(
    "b,a,match",
    [
        ((0.5,), (1.0, -1.5), "stable"),
        ((0.5,), (0.0, 1.0), r"a\[0\]"),
        ((), (1.0,), "non-empty"),
        ((np.nan,), (1.0,), "finite"),
        ("ab", (1.0,), "real coefficient"),
    ],
)
def test_bad_filters(b, a, match):
    with pytest.raises(ValueError, match=match):
        validate_aa_filter(b, a)


def test_filter_normalised_and_state_carries_across_blocks():
    # a[0] = 2 is normalised away; the filter state spans blocks, so filtering 2 blocks of 3 equals
    # filtering 6 samples at once. Compared with scipy directly; 1e-15 absolute on O(1) values.
    from scipy import signal

    bb, aa = (0.6, 0.2), (2.0, -0.6)
    s = PassiveSampler(1, 1e-3, 3, (bb, aa))
    assert s.aa_filter == ((0.3, 0.1), (1.0, -0.3))
    x = np.array([[1.0], [2.0], [-1.0], [0.5], [0.0], [4.0]])
    us = [s.sample_block(x[:3]), s.sample_block(x[3:])]
    yf = signal.lfilter(bb, aa, x[:, 0])
    np.testing.assert_allclose(
        [us[0][0], us[1][0]], [yf[:3].sum() / math.sqrt(3), yf[3:].sum() / math.sqrt(3)], rtol=0, atol=1e-15
    )
    assert s.filtered_energy == pytest.approx(float(yf @ yf), rel=1e-15)
    s.reset()
    assert (s.fast_energy, s.filtered_energy, s.sent_energy, s.blocks) == (0.0, 0.0, 0.0, 0)
    np.testing.assert_allclose(s.sample_block(x[:3]), us[0], rtol=0, atol=0)


def test_sampler_input_validation():
    s = PassiveSampler(4, 1e-3, 4)
    with pytest.raises(ValueError, match="shape"):
        s.sample_block(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="finite"):
        s.sample_block(np.full((4, 4), np.inf))
    s.set_ratio(2)
    with pytest.raises(ValueError, match="shape"):
        s.sample_block(np.zeros((4, 4)))  # the new ratio applies to the next block
    assert s.sample_block(np.zeros((2, 4))).shape == (4,)
    for bad in (0, -1, 1.5, True, "4"):
        with pytest.raises(ValueError, match="ratio"):
            s.set_ratio(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fast_period_s"):
        PassiveSampler(4, 0.0, 4)
    with pytest.raises(ValueError, match="fast_period_s"):
        PassiveSampler(4, math.nan, 4)
    with pytest.raises(ValueError, match="channels"):
        PassiveSampler(0, 1e-3, 4)
    with pytest.raises(ValueError, match="aa_filter"):
        PassiveSampler(4, 1e-3, 4, (1.0,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="ratio"):
        default_aa_filter(0)


@settings(max_examples=100, deadline=None)
@given(
    vs=st.lists(arrays(np.float64, (4,), elements=knot), min_size=1, max_size=20),
    periods=st.lists(st.sampled_from([1e-3, 4e-3, 0.02, 0.05]), min_size=1, max_size=20),
)
def test_hold_lossless(vs, periods):
    # integral of v_p^2 over the hold intervals, computed here from the returned levels and the
    # period in force, equals sum v_c^2 (lossless). Rounding: one multiply, square and divide per
    # term, so 1e-12 relative is generous.
    hold = PassiveHold(4, periods[0])
    integral = 0.0
    received = 0.0
    for k, v in enumerate(vs):
        t = periods[k % len(periods)]
        hold.set_period(t)
        vp = hold.hold(v)
        np.testing.assert_allclose(vp, v / math.sqrt(t), rtol=1e-15, atol=1e-300)
        integral += float(vp @ vp) * t
        received += float(v @ v)
        assert math.isclose(hold.held_energy, integral, rel_tol=REL, abs_tol=1e-300)
        assert math.isclose(hold.received_energy, received, rel_tol=REL, abs_tol=1e-300)
        assert math.isclose(hold.held_energy, hold.received_energy, rel_tol=REL, abs_tol=1e-300)
    assert hold.holds == len(vs)


def test_hold_validation():
    with pytest.raises(ValueError, match="period_s"):
        PassiveHold(4, 0.0)
    with pytest.raises(ValueError, match="period_s"):
        PassiveHold(4, -0.02)
    h = PassiveHold(4, 0.02)
    with pytest.raises(ValueError, match="shape"):
        h.hold(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        h.hold(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="period_s"):
        h.set_period(math.inf)
    assert h.period_s == 0.02


def test_hold_into_the_callers_array_is_hold_bit_for_bit():
    rng = np.random.default_rng(5)
    a, b = PassiveHold(4, 0.02), PassiveHold(4, 0.02)
    out = np.zeros(4)
    for _ in range(50):
        v = rng.standard_normal(4)
        expected = a.hold(v)
        assert b.hold(v, out=out) is out and out.tobytes() == expected.tobytes()
    assert (b.received_energy, b.held_energy, b.holds) == (a.received_energy, a.held_energy, a.holds)
    before = out.copy()
    with pytest.raises(ValueError, match="finite"):
        b.hold(np.array([0.0, np.nan, 0.0, 0.0]), out=out)
    assert out.tobytes() == before.tobytes()  # a rejected sample leaves the caller's hold input alone


def test_compiled_filter_matches_scipy_lfilter():
    """The sampler's compiled recursion is scipy.signal.lfilter's transposed direct form II.

    Same arithmetic, different evaluation order at most: agreement to 1e-12 of O(1) signals.
    """
    from scipy import signal as _signal

    from wavehil.shared.sampling import _lfilter_df2t

    rng = np.random.default_rng(5)
    b, a = (np.asarray(c, dtype=float) for c in default_aa_filter(20))
    x = rng.normal(size=(20, 4))
    zi = rng.normal(size=(len(a) - 1, 4))
    want_y, want_z = _signal.lfilter(b, a, x, axis=0, zi=zi.copy())
    got_y, got_z = np.empty_like(x), zi.copy()
    _lfilter_df2t(b, a, x, got_z, got_y)
    np.testing.assert_allclose(got_y, want_y, atol=1e-12)
    np.testing.assert_allclose(got_z, want_z, atol=1e-12)


def test_filters_with_unequal_numerator_and_denominator_lengths():
    """b shorter than a (a pure lag) and a shorter than b (FIR): both run and keep the energy chain."""
    rng = np.random.default_rng(9)
    for b, a in (((0.5,), (1.0, -0.5)), ((0.25, 0.5, 0.25), (1.0,))):
        sampler = PassiveSampler(2, 0.001, 4, (b, a))
        for _ in range(20):
            sampler.sample_block(rng.normal(size=(4, 2)))
        assert sampler.sent_energy <= sampler.filtered_energy <= sampler.fast_energy


def test_short_sums_are_numpys_vdot_where_the_sampler_and_hold_use_them():
    """sequential_dot_is_numpys(n) True means Σx² in order is np.vdot(x, x) bit for bit (fresh vectors,
    not the probe's); never True from 16 values on, where OpenBLAS's SIMD kernel sums in another order."""
    from wavehil.shared.sampling import sequential_dot_is_numpys

    rng = np.random.default_rng(77)
    for n in range(1, 20):
        if not sequential_dot_is_numpys(n):
            continue
        assert n < 16
        for x in rng.standard_normal((2000, n)) * np.exp(rng.uniform(-20.0, 20.0, (2000, 1))):
            total = 0.0
            for value in x.tolist():
                total += value * value
            assert total == float(np.vdot(x, x))
    assert not sequential_dot_is_numpys(16) and not sequential_dot_is_numpys(80)


@pytest.mark.parametrize("channels", [2, 3, 4, 7])
@pytest.mark.parametrize("kind", ["butter", "first_order", "fir_boxcar"])
@pytest.mark.parametrize("ratio", [1, 5, 20])
def test_compiled_block_is_the_numpy_sampler_bit_for_bit(channels, kind, ratio):
    """The one-kernel block (filter, Σ over the block, 1/√N, Σu_s²) gives numpy's numbers exactly,
    -0.0 sums included; a non-C-contiguous block takes the numpy way and agrees too."""
    aa = _filter_choice(kind, ratio) if kind != "butter" or ratio > 1 else None
    fast = PassiveSampler(channels, 0.001, ratio, aa)
    slow = PassiveSampler(channels, 0.001, ratio, aa)
    slow._us_short = False  # the numpy arithmetic the kernel replaces
    rng = np.random.default_rng(channels * 100 + ratio)
    for k in range(60):
        x = rng.standard_normal((ratio, channels)) * math.exp(rng.uniform(-10.0, 10.0))
        if k % 7 == 3:
            x[:] = -0.0
        if k % 11 == 5:
            x = np.asfortranarray(x)
        got, want = fast.sample_block(x), slow.sample_block(x.copy(order="K"))
        assert got.tobytes() == want.tobytes()
        assert (fast.fast_energy, fast.filtered_energy, fast.sent_energy, fast.blocks) == (
            slow.fast_energy,
            slow.filtered_energy,
            slow.sent_energy,
            slow.blocks,
        )


@pytest.mark.parametrize("channels", [1, 4, 6, 16])
def test_hold_of_python_floats_is_hold_bit_for_bit(channels):
    rng = np.random.default_rng(channels)
    a, b = PassiveHold(channels, 0.02), PassiveHold(channels, 0.02)
    a._short = False  # numpy's vdot throughout
    out = np.zeros(channels)
    for _ in range(200):
        v = rng.standard_normal(channels) * math.exp(rng.uniform(-30.0, 30.0))
        expected = a.hold(v)
        assert b.hold_floats(v.tolist(), out) is out and out.tobytes() == expected.tobytes()
    assert (b.received_energy, b.held_energy, b.holds) == (a.received_energy, a.held_energy, a.holds)
    before = out.copy()
    with pytest.raises(ValueError, match="finite"):
        b.hold_floats([math.nan] + [0.0] * (channels - 1), out)
    with pytest.raises(ValueError, match="shape"):
        b.hold_floats([0.0] * (channels + 1), out)
    with pytest.raises(ValueError, match="shape"):
        b.hold_floats([0.0] * channels, np.zeros(channels + 1))
    assert out.tobytes() == before.tobytes() and b.holds == 200  # a rejected sample books and writes nothing


def test_the_short_sum_probe_rejects_a_dot_that_sums_in_another_order(monkeypatch):
    """A BLAS that pairs the squares ((x0²+x2²)+(x1²+x3²), a SIMD order) or fuses them is caught by the
    probe: the hold and sampler then keep np.vdot."""
    from wavehil.shared import sampling

    def paired(x, y):
        p = [a * b for a, b in zip(x.tolist(), y.tolist(), strict=True)]
        return (p[0] + p[2]) + (p[1] + p[3])

    monkeypatch.setattr(sampling, "_SEQUENTIAL_DOT", {})
    monkeypatch.setattr(sampling, "_vdot", paired)
    assert not sampling.sequential_dot_is_numpys(4)
    hold = PassiveHold(4, 0.02)
    assert not hold._short
    hold.hold_floats([1.0, 2.0, 3.0, 4.0], np.zeros(4))  # numpy's way (here: the patched dot)
    assert hold.received_energy == paired(np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 2.0, 3.0, 4.0]))
