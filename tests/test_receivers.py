"""Tests for wavehil.shared.receivers: receiver policies and the energy ledger (docs/theory.md §4)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wavehil.shared.receivers import (
    DUPLICATE_WINDOW,
    BudgetReceiver,
    HoldLastReceiver,
    PlayoutReceiver,
    ReceiverPolicy,
    ZeroReceiver,
    make_receiver,
)
from wavehil.shared.samples import Direction, PacketSequencer, WavePacket, sample_energy

M = 4
# Relative tolerance when comparing the receiver's ledger with energies recomputed here by another
# summation order (numpy dot + running sum): both are float64 sums of <= a few hundred squares, so
# they differ by < 1e-13 relative. The receiver's own ledger (emitted <= sent_known) is checked exactly.
REL = 1e-12

val = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
sample = st.tuples(val, val, val, val)


def _packets(samples, period_us=20000):
    seqr = PacketSequencer(1, Direction.UP, M, period_us)
    return [seqr.make(s, k * period_us) for k, s in enumerate(samples)]


@st.composite
def channels(draw):
    """A random impaired channel: per sample loss, delay (ticks), duplicates, arrival order."""
    samples = draw(st.lists(sample, min_size=1, max_size=40))
    pkts = _packets(samples)
    max_delay = draw(st.integers(0, 6))
    loss_one_in = draw(st.integers(2, 10))
    arrivals: dict[int, list[tuple[float, WavePacket]]] = {}
    for p in pkts:
        copies = 0 if draw(st.integers(0, loss_one_in - 1)) == 0 else 1
        copies += draw(st.integers(0, 2)) if copies else 0  # duplicates of delivered packets
        for _ in range(copies):
            d = draw(st.integers(0, max_delay))
            key = draw(st.floats(0.0, 1.0))  # order within the tick
            arrivals.setdefault(p.seq + d, []).append((key, p))  # sent at tick seq, causal
    schedule = {t: [p for _, p in sorted(lst, key=lambda kp: kp[0])] for t, lst in arrivals.items()}
    return pkts, schedule, len(pkts) + max_delay + 3


def _run_and_check_ledger(rx, pkts, schedule, ticks):
    """Drive a receiver; after every tick check the ledger against what was actually sent."""
    sent_cum = [p.energy for p in pkts]  # E_s(k), from the sender
    emitted = 0.0
    outs = []
    for t in range(ticks):
        for p in schedule.get(t, []):
            rx.offer(p)
        out = rx.tick(t)
        assert out.shape == (M,)
        outs.append(out)
        emitted += float(out @ out)
        sent_by_t = sent_cum[min(t, len(pkts) - 1)]  # everything sent at ticks <= t
        led = rx.ledger
        assert led.sent_known <= sent_by_t  # causality of the test channel
        assert led.emitted <= led.sent_known  # exact: the clamp is float-exact
        assert led.margin >= 0.0
        assert emitted <= led.sent_known * (1 + REL) + 1e-300
        assert emitted <= sent_by_t * (1 + REL) + 1e-300
        assert math.isclose(led.emitted, emitted, rel_tol=REL, abs_tol=1e-300)
    return outs


def _parallel_shrink_of_some_sample(out, pkts):
    """True if out == c * w for some sent sample w and 0 <= c <= 1 (never scaled up)."""
    if not np.any(out):
        return True
    for p in pkts:
        w = np.array(p.values)
        scale = float(np.max(np.abs(w)))
        if scale == 0.0:
            continue
        # normalise first: |w|² of a tiny (e.g. 1e-277) sample underflows to 0 in float64
        wn, on = w / scale, out / scale
        c = float(on @ wn) / float(wn @ wn)
        # 1e-15: c is exactly 1 or a float scale factor; the residual is a few ulp of |w|
        if -1e-15 <= c <= 1.0 + 1e-15 and np.max(np.abs(out - c * w)) <= 1e-13 * np.max(np.abs(w)):
            return True
    return False


def _count_invariant(rx, pending):
    assert rx.offered == rx.used + rx.stale + rx.duplicates + rx.overflow + pending


@settings(max_examples=150, deadline=None)
@given(ch=channels())
def test_zero_ledger_every_prefix(ch):
    pkts, schedule, ticks = ch
    rx = ZeroReceiver(M)
    outs = _run_and_check_ledger(rx, pkts, schedule, ticks)
    sent = {p.values for p in pkts}
    for o in outs:  # each output is a sample or zero
        assert not np.any(o) or tuple(o.tolist()) in sent
    _count_invariant(rx, 0)
    assert rx.empty_ticks + rx.used == ticks


@settings(max_examples=150, deadline=None)
@given(ch=channels())
def test_budget_ledger_every_prefix(ch):
    pkts, schedule, ticks = ch
    rx = BudgetReceiver(M)
    outs = _run_and_check_ledger(rx, pkts, schedule, ticks)
    assert all(_parallel_shrink_of_some_sample(o, pkts) for o in outs)
    _count_invariant(rx, 0)
    assert rx.empty_ticks + rx.used == ticks


@settings(max_examples=150, deadline=None)
@given(ch=channels(), delay=st.integers(0, 4))
def test_playout_ledger_every_prefix(ch, delay):
    pkts, schedule, ticks = ch
    rx = PlayoutReceiver(M, delay)
    outs = _run_and_check_ledger(rx, pkts, schedule, ticks + delay)
    assert all(_parallel_shrink_of_some_sample(o, pkts) for o in outs)
    _count_invariant(rx, rx.pending)
    assert rx.empty_ticks + rx.used == ticks + delay


def test_hold_last_violates_ledger():
    # one sample of energy 1, then 5 ticks: hold-last emits it 5 times (energy 5 > 1 sent)
    rx = HoldLastReceiver(M)
    assert not rx.passive and not ReceiverPolicy.HOLD_LAST.passive
    rx.offer(_packets([(1.0, 0.0, 0.0, 0.0)])[0])
    outs = [rx.tick(t) for t in range(5)]
    assert all(np.array_equal(o, [1.0, 0.0, 0.0, 0.0]) for o in outs)
    assert rx.ledger.sent_known == 1.0 and rx.ledger.emitted == 5.0
    assert rx.ledger.margin == -4.0
    # the same channel through the budget receiver keeps the ledger
    b = BudgetReceiver(M)
    b.offer(_packets([(1.0, 0.0, 0.0, 0.0)])[0])
    outs = [b.tick(t) for t in range(5)]
    assert np.array_equal(outs[0], [1.0, 0, 0, 0]) and all(not np.any(o) for o in outs[1:])
    assert b.ledger.emitted == 1.0 and b.ledger.margin == 0.0


def test_zero_no_impairment_is_identity():
    rng = np.random.default_rng(1)
    samples = [tuple(rng.normal(size=M)) for _ in range(50)]
    rx = ZeroReceiver(M)
    for t, p in enumerate(_packets(samples)):
        rx.offer(p)
        np.testing.assert_array_equal(rx.tick(t), samples[t])  # exact: no arithmetic on values
    assert rx.used == 50 and rx.stale == rx.duplicates == rx.empty_ticks == rx.scaled_ticks == 0


@pytest.mark.parametrize("k", [0, 1, 3, 7])
def test_budget_constant_delay_is_transparent(k):
    rng = np.random.default_rng(k)
    samples = [tuple(rng.normal(size=M)) for _ in range(60)]
    pkts = _packets(samples)
    rx = BudgetReceiver(M)
    for t in range(len(samples) + k):
        if t - k >= 0 and t - k < len(pkts):
            rx.offer(pkts[t - k])
        out = rx.tick(t)
        expected = samples[t - k] if t >= k else (0.0,) * M
        # exact: emitted and E_s are the same fsum-based running sums, so the budget never binds
        np.testing.assert_array_equal(out, expected)
    assert rx.scaled_ticks == 0 and rx.ledger.margin == 0.0
    assert rx.used == 60 and rx.empty_ticks == k


@pytest.mark.parametrize("delay", [0, 2, 5])
def test_playout_absorbs_jitter_up_to_d(delay):
    # random delays 0..D with reordering and no loss: output = input delayed by exactly D
    rng = np.random.default_rng(delay)
    samples = [tuple(rng.normal(size=M)) for _ in range(60)]
    pkts = _packets(samples)
    arrivals: dict[int, list] = {}
    for p in pkts:
        arrivals.setdefault(p.seq + int(rng.integers(0, delay + 1)), []).append(p)
    rx = PlayoutReceiver(M, delay)
    for t in range(len(samples) + delay):
        lst = arrivals.get(t, [])
        for i in rng.permutation(len(lst)):
            rx.offer(lst[i])
        out = rx.tick(t)
        expected = samples[t - delay] if t >= delay else (0.0,) * M
        np.testing.assert_array_equal(out, expected)
    assert rx.used == 60 and rx.stale == 0 and rx.empty_ticks == delay and rx.pending == 0


def test_zero_stale_and_duplicate_counting():
    p = _packets([(float(k), 0.0, 0.0, 0.0) for k in range(7)])
    schedule = {0: [p[0]], 1: [p[1], p[0]], 2: [p[3], p[2]], 3: [p[2]], 4: [p[4], p[4]], 5: [p[6]], 6: [p[5]]}
    rx = ZeroReceiver(M)
    firsts = []
    for t in range(7):
        for q in schedule.get(t, []):
            rx.offer(q)
        firsts.append(rx.tick(t)[0])
    assert firsts == [0.0, 1.0, 3.0, 0.0, 4.0, 6.0, 0.0]
    # dup: p0 at t1, p2 at t3, second p4; stale: p2 superseded by p3 at t2, p5 late at t6
    assert (rx.used, rx.stale, rx.duplicates, rx.empty_ticks) == (5, 2, 3, 2)
    _count_invariant(rx, 0)


def test_budget_stale_duplicate_and_scaling():
    # samples: w0 = (1,0,0,0), w1 lost, w2 = (2,0,0,0); energies E_s = 1, 2, 6 (exact)
    p = _packets([(1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0)])
    rx = BudgetReceiver(M, reserve_ticks=0)  # the plain budget rule; the reserve has its own tests
    rx.offer(p[0])
    assert rx.tick(0)[0] == 1.0  # emitted 1 = known 1
    assert rx.tick(1)[0] == 0.0  # holding w0 would exceed the budget: scaled to 0
    rx.offer(p[2])  # known 6: the lost w1's energy is now known
    rx.offer(p[0])  # duplicate
    assert rx.tick(2)[0] == 2.0  # emitted 1 + 4 = 5 <= 6
    assert rx.tick(3)[0] == 1.0  # held w2 scaled by sqrt(1/4): energy 1 left
    assert rx.tick(4)[0] == 0.0
    rx.offer(p[1])  # late, older than the newest: stale
    assert rx.tick(5)[0] == 0.0
    assert rx.ledger.emitted == rx.ledger.sent_known == 6.0
    assert (rx.used, rx.stale, rx.duplicates, rx.empty_ticks) == (2, 1, 1, 4)
    assert rx.scaled_ticks == 4  # ticks 1, 3, 4, 5


def test_playout_fallback_late_and_overflow():
    p = _packets([(float(k + 1), 0.0, 0.0, 0.0) for k in range(6)])
    rx = PlayoutReceiver(M, delay_ticks=1, max_pending=2)
    rx.offer(p[0])
    assert rx.tick(0)[0] == 0.0  # slot -1: nothing due yet
    assert rx.tick(1)[0] == 1.0  # slot 0 played
    # p1 missing at slot 1: fallback holds w0 under the budget (known E_s(0) = 1, all spent)
    assert rx.tick(2)[0] == 0.0
    rx.offer(p[1])  # late for slot 1: stale, but becomes fallback
    rx.offer(p[3])
    rx.offer(p[4])
    rx.offer(p[5])  # buffer of 2: p5 (farthest) dropped
    assert (rx.stale, rx.overflow, rx.pending) == (1, 1, 2)
    # the dropped p5 was still sent: its E_s counts, known = E_s(5) = 1+4+9+16+25+36 = 91
    assert rx.ledger.sent_known == 91.0
    assert rx.tick(3)[0] == 2.0  # slot 2 missing: fallback w1 = 2 (energy 4)
    assert rx.tick(4)[0] == 4.0  # slot 3 played
    assert rx.tick(5)[0] == 5.0  # slot 4 played
    assert rx.ledger.emitted == 1 + 4 + 16 + 25
    _count_invariant(rx, rx.pending)
    rx.offer(p[5])  # a copy of a seq already offered: duplicate
    assert rx.duplicates == 1 and rx.pending == 0
    assert rx.tick(9)[0] == 5.0  # slot 8 missing: hold w4 (71 <= 91)
    out = rx.tick(10)[0]  # 71 + 25 > 91: scaled to sqrt(20)
    assert out == pytest.approx(math.sqrt(20.0), rel=1e-15)
    assert rx.ledger.emitted <= rx.ledger.sent_known == 91.0
    assert rx.tick(11)[0] == pytest.approx(0.0, abs=1e-7)  # budget spent (up to rounding)
    _count_invariant(rx, rx.pending)


def test_playout_skipped_ticks():
    # D = 0 and the ticks jump over slots. A buffered sample whose slot was skipped is stale, but
    # as the newest due value it becomes the fallback.
    p = _packets([(float(k + 1), 0.0, 0.0, 0.0) for k in range(4)])  # E_s = 1, 5, 14, 30
    rx = PlayoutReceiver(M, 0)
    for q in p[:3]:
        rx.offer(q)
    assert rx.tick(0)[0] == 1.0
    assert rx.tick(2)[0] == 3.0  # slot 1 skipped, slot 2 played
    assert (rx.used, rx.stale, rx.pending) == (2, 1, 0)
    # slot 3 missing: hold w2 = 3 (energy 9), but only 14 - 10 = 4 is left: scaled to 2
    assert rx.tick(3)[0] == pytest.approx(2.0, rel=1e-15)
    assert rx.ledger.emitted <= rx.ledger.sent_known == 14.0

    rx2 = PlayoutReceiver(M, 0)
    rx2.offer(p[0])
    rx2.offer(p[1])
    assert rx2.tick(0)[0] == 1.0
    rx2.offer(p[3])  # known 30; waits for slot 3
    assert rx2.tick(2)[0] == 2.0  # slot 1 skipped -> w1 is the fallback, in full
    assert (rx2.used, rx2.stale, rx2.pending, rx2.empty_ticks) == (1, 1, 1, 1)
    assert rx2.tick(3)[0] == 4.0  # slot 3 played
    _count_invariant(rx2, rx2.pending)


def test_factory_and_policy():
    assert isinstance(make_receiver("budget", M), BudgetReceiver)
    assert isinstance(make_receiver(ReceiverPolicy.ZERO, M), ZeroReceiver)
    assert isinstance(make_receiver(" Hold_Last ", M), HoldLastReceiver)
    rx = make_receiver("playout", M, playout_delay_ticks=5)
    assert isinstance(rx, PlayoutReceiver) and rx.delay_ticks == 5
    assert [p.passive for p in ReceiverPolicy] == [True, True, True, False]
    assert ReceiverPolicy("zero") is ReceiverPolicy.ZERO and ReceiverPolicy.ZERO == "zero"
    with pytest.raises(ValueError, match="zero, budget, playout, hold_last"):
        make_receiver("newest", M)
    with pytest.raises(ValueError, match="delay_ticks"):
        make_receiver("playout", M, playout_delay_ticks=-1)


def test_input_validation():
    rx = BudgetReceiver(M)
    with pytest.raises(ValueError, match="values"):
        rx.offer(WavePacket(1, Direction.UP, 0, 0, (1.0, 2.0), 5.0, 1000))
    rx.tick(3)
    with pytest.raises(ValueError, match="increase"):
        rx.tick(3)
    with pytest.raises(ValueError, match="channels"):
        ZeroReceiver(0)


def test_lying_sender_cannot_break_budget_ledger():
    # A sender that under-reports E_s (here energy 0.25 for a sample of energy 1): budget and zero
    # clamp to the known energy, so the ledger holds exactly.
    for cls in (BudgetReceiver, ZeroReceiver, lambda m: PlayoutReceiver(m, 0)):
        rx = cls(M)
        rx.offer(WavePacket(1, Direction.UP, 0, 0, (1.0, 0.0, 0.0, 0.0), 0.25, 1000))
        out = rx.tick(0)
        assert out[0] == pytest.approx(0.5, rel=1e-15) and rx.ledger.emitted <= 0.25
        assert sample_energy(out.tolist()) <= 0.25


# ---------------------------------------------------------------------- the budget receiver's reserve
@settings(max_examples=100, deadline=None)
@given(ch=channels(), reserve=st.integers(0, 3))
def test_budget_with_any_reserve_keeps_the_ledger_every_prefix(ch, reserve):
    """The reserve only withholds and holds: the ledger still holds after every tick, every output is a
    shrink of a sent sample, and the counters add up, for any L (small L: the reserve fills and runs out)."""
    pkts, schedule, ticks = ch
    rx = BudgetReceiver(M, reserve_ticks=reserve)
    outs = _run_and_check_ledger(rx, pkts, schedule, ticks)
    assert all(_parallel_shrink_of_some_sample(o, pkts) for o in outs)
    _count_invariant(rx, 0)
    assert rx.empty_ticks + rx.used == ticks


def _large_wave_with_loss(reserve_ticks, ticks=3000, seed=3):
    """A wave of the size the loop carries 20 m from the origin, slowly growing, 20 % independent loss.

    Returns the outputs, the samples they stand for (the newest sent by each tick), which ticks
    brought their sample, and the receiver.
    """
    rng = np.random.default_rng(seed)
    base = np.array([5.7, 2.9, -1.5, 0.0])
    samples = [tuple(base * (1.0 + 0.1 * k / ticks)) for k in range(ticks)]
    pkts = _packets(samples)
    rx = BudgetReceiver(M, reserve_ticks=reserve_ticks)
    outs, delivered = [], []
    for t, p in enumerate(pkts):
        delivered.append(rng.random() >= 0.2)
        if delivered[-1]:
            rx.offer(p)
        outs.append(rx.tick(t))
    return np.array(outs), np.array(samples), np.array(delivered), rx


def test_reserve_holds_through_misses_where_the_plain_budget_emits_zero():
    """The cause of the tilt of issue #13's impaired big step, and its fix (docs/theory.md §4.3).

    Without a reserve the first miss after a stream with constant delay has no budget left: the
    output is 0, a jolt of the whole wave (ū jumps by ε|v̄|, 130 units 20 m out).  With the reserve
    every miss after the first 5 s (while the reserve builds) holds the last output, and the reserve's
    scaling stays a slow drift of at most 1 % (1 − √0.98) in amplitude.
    """
    outs_plain, samples, _, plain = _large_wave_with_loss(0)
    outs, _, delivered, rx = _large_wave_with_loss(BudgetReceiver.RESERVE_TICKS)
    norm = np.linalg.norm(samples, axis=1)
    late = slice(250, None)  # after 5 s: the reserve is built from the first miss on, at most 2 % a tick
    ratio_plain = np.linalg.norm(outs_plain, axis=1)[late] / norm[late]
    ratio = np.linalg.norm(outs, axis=1)[late] / norm[late]
    print("plain: zero outputs", int(np.sum(ratio_plain == 0.0)), "reserve: smallest ratio", ratio.min())
    assert np.sum(ratio_plain == 0.0) >= 3  # the plain rule drops to 0 again and again (5 times here)
    assert ratio.min() > 0.985  # the 1 % drift of the scale, and the wave's growth over a hold
    assert rx.reserve_ticks_scaled > 0 and rx.scaled_ticks < plain.scaled_ticks
    # the scale moves by at most RESERVE_SLEW per fresh sample (plus rounding, 1e-12), once the budget
    # no longer clamps (the first seconds)
    fresh = np.flatnonzero(delivered)
    fresh = fresh[fresh >= 250]
    scales = np.linalg.norm(outs[fresh], axis=1) / norm[fresh]
    assert np.max(np.abs(np.diff(scales))) <= BudgetReceiver.RESERVE_SLEW + 1e-12
    assert rx.ledger.emitted <= rx.ledger.sent_known


def test_reserve_is_not_built_on_a_loss_free_stream():
    """No miss, no reserve: the output is the input exactly (the transparency of §4.3 stays)."""
    rng = np.random.default_rng(5)
    samples = [tuple(rng.normal(size=M) * 30.0) for _ in range(200)]
    rx = BudgetReceiver(M)
    assert rx.reserve_ticks == BudgetReceiver.RESERVE_TICKS > 0
    for t, p in enumerate(_packets(samples)):
        rx.offer(p)
        np.testing.assert_array_equal(rx.tick(t), samples[t])
    assert rx.reserve_ticks_scaled == 0 and rx.ledger.margin == 0.0


def test_a_paused_senders_zero_wave_is_held_not_emitted():
    """A zero wave after a live stream (a paused ground station, docs/theory.md §7.1) carries no energy:
    the reserve holds the last output over it instead of jolting to 0; the plain rule emits it."""
    w = (4.0, 2.0, -1.0, 0.0)
    zero = (0.0, 0.0, 0.0, 0.0)
    stream = [w] * 600 + [zero] * 3 + [w] * 5  # 12 s: the reserve has been built by the pause
    for reserve, expect_hold in ((BudgetReceiver.RESERVE_TICKS, True), (0, False)):
        pkts = _packets(stream)
        rx = BudgetReceiver(M, reserve_ticks=reserve)
        outs = []
        for t, p in enumerate(pkts):
            if t != 5:  # one loss: the reserve starts to build
                rx.offer(p)
            outs.append(rx.tick(t))
        paused = np.array(outs[600:603])
        if expect_hold:
            assert np.all(np.linalg.norm(paused, axis=1) > 0.9 * np.linalg.norm(w)) and rx.paused_holds == 3
        else:
            assert not np.any(paused) and rx.paused_holds == 0
        assert rx.ledger.emitted <= rx.ledger.sent_known


def test_reserve_ticks_is_validated():
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="reserve_ticks"):
            BudgetReceiver(M, reserve_ticks=bad)  # type: ignore[arg-type]


class _BitmaskWindow:
    """The duplicate window as a bitmask (bit k set <=> seq hi - k seen): the reference for the ring."""

    def __init__(self, window: int) -> None:
        self.window, self.hi, self.seen = window, -1, 0

    def duplicate(self, seq: int) -> bool:
        if seq > self.hi:
            shift = seq - self.hi
            self.seen = ((self.seen << shift) | 1) & ((1 << self.window) - 1) if shift < self.window else 1
            self.hi = seq
            return False
        off = self.hi - seq
        if off < self.window:
            if self.seen & (1 << off):
                return True
            self.seen |= 1 << off
        return False


@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(
        st.one_of(
            st.integers(-3, 3),  # near the newest: duplicates, small reorders
            st.integers(-DUPLICATE_WINDOW - 2, -DUPLICATE_WINDOW + 2),  # at the window's edge
            st.integers(DUPLICATE_WINDOW - 2, DUPLICATE_WINDOW + 2),  # jumps of about a window
            st.just("restart"),
        ),
        max_size=300,
    ),
    policy=st.sampled_from(["zero", "budget", "playout", "hold_last"]),
)
def test_duplicate_window_is_the_bitmasks(steps, policy):
    """Which packets count as duplicates: exactly the bitmask window's verdict, across jumps, the window's
    edge and sender restarts (a new incarnation forgets the seqs)."""
    rx = make_receiver(policy, 1)
    ref = _BitmaskWindow(DUPLICATE_WINDOW)
    seq, incarnation, duplicates = 0, 1, 0
    for step in steps:
        if step == "restart":
            incarnation += 1
            seq = 0
            ref = _BitmaskWindow(DUPLICATE_WINDOW)
        else:
            seq = max(0, seq + step)
        duplicates += ref.duplicate(seq)
        rx.offer(WavePacket(0, Direction.UP, seq, 0, (0.5,), 1.0 + seq, 20_000, incarnation))
        assert rx.duplicates == duplicates


@settings(max_examples=80, deadline=None)
@given(ch=channels(), policy=st.sampled_from(list(ReceiverPolicy)), reserve=st.booleans())
def test_tick_values_is_tick_as_floats(ch, policy, reserve):
    """tick_values() (the ground node's per-tick path) emits tick()'s values as Python floats and leaves
    the receiver (counters, ledger) exactly as tick() leaves it; a non-increasing tick is refused alike."""
    pkts, schedule, ticks = ch

    def make():
        rx = make_receiver(policy, M, 2)
        if reserve and isinstance(rx, BudgetReceiver):
            rx = BudgetReceiver(M, reserve_ticks=3)
        return rx

    a, b = make(), make()
    for t in range(ticks):
        for p in schedule.get(t, []):
            a.offer(p)
            b.offer(p)
        out, values = a.tick(t), b.tick_values(t)
        assert all(type(x) is float for x in values) and np.array(values).tobytes() == out.tobytes(), t
        assert a.counts() == b.counts()
        assert (a.ledger.emitted, a.ledger.sent_known) == (b.ledger.emitted, b.ledger.sent_known)
    with pytest.raises(ValueError, match="increase strictly"):
        b.tick_values(ticks - 1)
