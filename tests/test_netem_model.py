"""Tests of the pure netem impairment model (netem/model.py, netem/jitter.py, netem/trace.py).

Statistical tests use a fixed seed (so they are deterministic) *and* bounds of
about 5 standard errors of the estimated statistic (derivations in the
comments), so that they would also pass for practically any other seed
(two-sided 5-sigma: p ~ 6e-7 per check).
"""

from __future__ import annotations

import math
import random
from statistics import NormalDist

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import integrate, special

from wavehil.netem.jitter import JITTER_DISTS, PARETONORMAL_SCALE, gaussian_corr, lag1_corr, standard_jitter
from wavehil.netem.model import BLOCK, DelayLossTrace, Delivery, GilbertElliott, ImpairedLink, LinkProfile, LinkStats

SEED = 20240613


# --------------------------------------------------------------------------- helpers
def run(profile, n, dt=0.001, seed=None, payload=b"0123456789", deliver_every=1, **kw):
    """Send n packets every dt seconds, polling deliver(); return (link, deliveries)."""
    link = ImpairedLink(profile, seed=SEED if seed is None else seed, **kw)
    out: list[Delivery] = []
    for i in range(n):
        t = i * dt
        link.send(t, payload)
        if i % deliver_every == 0:
            out.extend(link.deliver(t))
    out.extend(link.deliver(math.inf))
    return link, out


def lost_mask(n, deliveries):
    """True where the original of send index i was not delivered."""
    lost = np.ones(n, dtype=bool)
    for d in deliveries:
        if not d.duplicate:
            lost[d.index] = False
    return lost


def runs_of_true(mask):
    """Lengths of maximal runs of True."""
    x = np.concatenate(([0], mask.astype(np.int8), [0]))
    edges = np.diff(x)
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def lag1(x):
    x = np.asarray(x, dtype=float)
    return float(np.corrcoef(x[:-1], x[1:])[0, 1])


def delays_by_index(deliveries, n):
    """Delay (ms) of the original of each index (NaN if not delivered)."""
    d = np.full(n, np.nan)
    for x in deliveries:
        if not x.duplicate:
            d[x.index] = (x.due_s - x.sent_s) * 1000.0
    return d


def reconcile(link):
    s = link.stats
    assert s.sent + s.duplicated == s.delivered + s.dropped + link.in_flight
    assert s.dropped == s.loss_dropped + s.blackout_dropped + s.queue_dropped
    assert s.in_flight == link.in_flight


# --------------------------------------------------------------------------- no impairment / delay
def test_no_impairment_delivers_everything_at_send_time_in_order():
    rng = random.Random(1)
    link = ImpairedLink(LinkProfile(), seed=SEED)
    t = 0.0
    sent = []
    got = []
    for _ in range(2000):
        t += rng.choice([0.0, 0.001, 0.0173])
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        link.send(t, payload)
        sent.append((t, payload))
        if rng.random() < 0.7:
            got.extend(link.deliver(t))
    got.extend(link.deliver(t))
    assert [d.index for d in got] == list(range(2000))
    for d, (ts, payload) in zip(got, sent):
        assert d.sent_s == ts and d.due_s == ts
        assert d.payload == payload
        assert not d.duplicate and not d.corrupted
    s = link.stats
    assert (s.sent, s.delivered, s.dropped, s.duplicated, s.reordered, s.corrupted) == (2000, 2000, 0, 0, 0, 0)
    assert link.in_flight == 0 and link.next_due() is None
    assert s.delay_quantile_ms(0.5) == 0.0 and s.mean_delay_ms() == 0.0


def test_constant_delay_is_exact():
    delay_ms = 37.5
    link = ImpairedLink(LinkProfile(delay_ms=delay_ms, jitter_ms=0.0), seed=SEED)
    times = [0.0, 0.0, 0.001, 0.5, 0.5001, 3.25]
    for t in times:
        link.send(t, b"x")
    assert link.next_due() == times[0] + delay_ms / 1000.0
    assert link.deliver(times[0] + delay_ms / 1000.0 - 1e-9) == []  # not before due
    out = link.deliver(100.0)
    assert [d.due_s for d in out] == [t + delay_ms / 1000.0 for t in times]
    assert [d.index for d in out] == list(range(len(times)))
    s = link.stats
    assert s.delay_quantile_ms(0.5) == pytest.approx(delay_ms, abs=1e-9)
    assert s.delay_quantile_ms(0.99) == pytest.approx(delay_ms, abs=1e-9)
    assert s.mean_delay_ms() == pytest.approx(delay_ms, abs=1e-9)
    d = s.as_dict()
    assert d["delivered"] == len(times) and d["delay_p50_ms"] == pytest.approx(delay_ms, abs=1e-9)


def test_deliver_order_is_due_then_send_order():
    link = ImpairedLink(LinkProfile(delay_ms=10.0, reorder=True), seed=SEED)
    link.send(0.0, b"a")  # due 0.01
    link.set_profile({"delay_ms": 0.0})
    link.send(0.01, b"b")  # due 0.01 too: send order decides
    link.set_profile({"delay_ms": 20.0})
    link.send(0.01, b"c")  # due 0.03
    assert link.next_due() == 0.01
    assert [d.payload for d in link.deliver(0.02)] == [b"a", b"b"]
    assert link.in_flight == 1 and link.next_due() == pytest.approx(0.03)
    assert [d.payload for d in link.deliver(0.03)] == [b"c"]


JITTERY = LinkProfile(delay_ms=100.0, jitter_ms=50.0, jitter_dist="normal")


def test_fifo_never_reorders_even_with_large_jitter():
    n = 5000  # jitter 50 ms >> 1 ms gap
    link, out = run(JITTERY, n, deliver_every=7)
    assert [d.index for d in out] == list(range(n))
    dues = [d.due_s for d in out]
    assert all(a <= b for a, b in zip(dues, dues[1:]))
    assert link.stats.reordered == 0
    # FIFO due = running max of the unconstrained due times (same seed => same raw draws)
    _, free = run(JITTERY.replace(reorder=True), n)
    raw = {d.index: d.due_s for d in free}
    expect = np.maximum.accumulate([raw[i] for i in range(n)])
    assert np.array_equal(np.array(dues), expect)
    assert np.count_nonzero(np.array(dues) > np.array([raw[i] for i in range(n)])) > n // 2  # FIFO mattered


def test_reorder_true_lets_packets_overtake_and_counts_it():
    n = 5000
    link, out = run(JITTERY.replace(reorder=True), n, deliver_every=3)
    hi, expected = -1, 0
    for d in out:
        if d.index < hi:
            expected += 1
        hi = max(hi, d.index)
    assert expected > n // 4  # jitter std 50x the gap: most packets are overtaken
    assert link.stats.reordered == expected
    dues = [d.due_s for d in out]
    assert all(a <= b for a, b in zip(dues, dues[1:]))  # deliver() order is by due time


# --------------------------------------------------------------------------- loss
def test_bernoulli_loss_rate():
    n, p = 50_000, 0.1
    link, out = run(LinkProfile(loss=p), n)
    lost = lost_mask(n, out)
    # se of the rate = sqrt(p(1-p)/n) = 0.00134; bound 0.007 = 5.2 se
    assert abs(lost.mean() - p) < 0.007
    # independent: lag-1 correlation ~ N(0, 1/n), se 0.0045; bound 0.025 = 5.6 se
    assert abs(lag1(lost)) < 0.025
    assert link.stats.loss_dropped == link.stats.dropped == np.count_nonzero(lost)
    reconcile(link)


def test_correlated_loss_preserves_rate_and_has_documented_bursts():
    n, p, c = 100_000, 0.1, 0.5
    link, out = run(LinkProfile(loss=p, loss_corr=c), n)
    lost = lost_mask(n, out)
    # Markov chain with lag-k correlation c**k: var(mean) = p(1-p)/n * (1+c)/(1-c)
    # -> se 0.00164; bound 0.0085 = 5.2 se
    assert abs(lost.mean() - p) < 0.0085
    # bursts are geometric with q = 1 - P(1|1) = (1-p)(1-c) = 0.45: mean 1/q = 2.222,
    # std sqrt(1-q)/q = 1.65, ~n p q = 4500 bursts -> se 0.025; bound 0.13 = 5.3 se
    bursts = runs_of_true(lost)
    assert abs(bursts.mean() - 1.0 / ((1 - p) * (1 - c))) < 0.13
    # gaps geometric with mean 1/(p(1-c)) = 20, std ~19.5, 4500 gaps -> se 0.29; bound 1.5
    gaps = runs_of_true(~lost)[1:-1]
    assert abs(gaps.mean() - 1.0 / (p * (1 - c))) < 1.5
    # lag-1 correlation: empirical se 0.0045 over 50 seeds (n = 1e5); bound 0.025 = 5.6 se
    assert abs(lag1(lost) - c) < 0.025
    reconcile(link)


def test_loss_zero_and_one_are_exact_even_with_correlation():
    _, out = run(LinkProfile(loss=0.0, loss_corr=0.9), 2000)
    assert len(out) == 2000
    link, out = run(LinkProfile(loss=1.0, loss_corr=0.9), 2000)
    assert out == [] and link.stats.loss_dropped == 2000
    # switching to loss=0 in the middle of a burst ends the burst immediately
    link = ImpairedLink(LinkProfile(loss=0.5, loss_corr=0.99), seed=SEED)
    for i in range(100):
        link.send(i * 0.001, b"x")
    link.set_profile({"loss": 0.0})
    for i in range(100, 300):
        link.send(i * 0.001, b"x")
    assert {d.index for d in link.deliver(1e9)} >= set(range(100, 300))


def test_gilbert_elliott_stationary_loss_rate():
    n = 100_000
    ge = GilbertElliott(p=0.05, r=0.25, loss_bad=0.8, loss_good=0.02)
    # pi_B = p/(p+r) = 1/6; loss = pi_B*0.8 + (1-pi_B)*0.02 = (p*0.8 + r*0.02)/(p+r) = 0.15
    assert ge.mean_loss == pytest.approx(0.15)
    assert ge.bad_fraction == pytest.approx(1 / 6)
    link, out = run(LinkProfile(gilbert_elliott=ge, loss=0.9), n)  # loss ignored when GE set
    lost = lost_mask(n, out)
    # state autocorrelation lam = 1-p-r = 0.7; n var(mean) = s2 + 2 v lam/(1-lam) with
    # s2 = 0.15*0.85, v = pi_B(1-pi_B)(0.8-0.02)^2 = 0.0845 -> 0.522; se 0.0023; bound 0.012 = 5.2 se
    assert abs(lost.mean() - 0.15) < 0.012
    reconcile(link)


def test_simple_gilbert_burst_length_is_one_over_r():
    n, p, r = 100_000, 0.02, 0.2
    link, out = run(LinkProfile(gilbert_elliott=GilbertElliott(p=p, r=r)), n)
    lost = lost_mask(n, out)
    # loss rate p/(p+r) = 0.0909; n var(mean) = pi(1-pi)(1 + 2 lam/(1-lam)), lam = 0.78 -> se 0.0026
    assert abs(lost.mean() - p / (p + r)) < 0.0135  # 5.2 se
    # loss bursts = sojourns in Bad: geometric, mean 1/r = 5, std sqrt(1-r)/r = 4.47,
    # ~ n p pi_G = 1800 bursts -> se 0.105; bound 0.55 = 5.2 se
    assert abs(runs_of_true(lost).mean() - 1.0 / r) < 0.55


def test_gilbert_elliott_as_mapping_and_degenerate_chain():
    prof = LinkProfile(gilbert_elliott={"p": 0.0, "r": 0.0, "loss_good": 0.0})
    assert isinstance(prof.gilbert_elliott, GilbertElliott)
    assert prof.mean_loss == 0.0
    _, out = run(prof, 500)  # chain starts Good and stays there: nothing lost
    assert len(out) == 500


# --------------------------------------------------------------------------- delay distributions
@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_uniform_and_normal_jitter_moments(dist):
    n, delay, jit = 20_000, 100.0, 12.0
    link, out = run(LinkProfile(delay_ms=delay, jitter_ms=jit, jitter_dist=dist, reorder=True), n)
    d = delays_by_index(out, n)
    sigma = jit / math.sqrt(3) if dist == "uniform" else jit
    # mean: se = sigma/sqrt(n) (<= 0.085); bound 5 se
    assert abs(d.mean() - delay) < 5 * sigma / math.sqrt(n)
    # std: se = sigma sqrt((kurtosis-1)/(4n)), kurtosis 1.8 (uniform) / 3 (normal); bound 5 se
    kurt = 1.8 if dist == "uniform" else 3.0
    assert abs(d.std() - sigma) < 5 * sigma * math.sqrt((kurt - 1) / (4 * n))
    if dist == "uniform":
        assert d.min() >= delay - jit and d.max() <= delay + jit
    # the link's own running statistics agree with the deliveries
    assert link.stats.mean_delay_ms() == pytest.approx(d.mean(), rel=1e-9)
    assert link.stats.std_delay_ms() == pytest.approx(d.std(), rel=1e-6)
    # histogram quantile within 0.05 ms (bin half-width) of the sample lower quantile
    assert abs(link.stats.delay_quantile_ms(0.5) - np.sort(d)[math.ceil(0.5 * n) - 1]) <= 0.05 + 1e-9


def _pareto_quantile(q):
    return ((1 - q) ** (-1 / 3) - 1.5) / math.sqrt(0.75)


def _paretonormal_scale_quad():
    """sqrt(Var(z/4 + Phi(-z)**(-1/3))) by adaptive quadrature (independent of the module)."""
    ezq, _ = integrate.quad(
        lambda z: z * special.ndtr(-z) ** (-1 / 3) * math.exp(-z * z / 2) / math.sqrt(2 * math.pi),
        -30,
        30,
        limit=500,
        epsabs=1e-13,
    )
    return math.sqrt(1 / 16 + 3 / 4 + ezq / 2)


def _paretonormal_quantile(q, scale):
    return (0.25 * NormalDist().inv_cdf(q) + (1 - q) ** (-1 / 3) - 1.5) / scale


def test_unit_shapes_are_standardised_as_documented():
    assert PARETONORMAL_SCALE == pytest.approx(_paretonormal_scale_quad(), abs=1e-9)
    phi = lambda z: math.exp(-z * z / 2) / math.sqrt(2 * math.pi)  # noqa: E731
    for dist in JITTER_DISTS:
        m, _ = integrate.quad(lambda z, dist=dist: standard_jitter(dist, z) * phi(z), -30, 30, limit=500)
        v, _ = integrate.quad(lambda z, dist=dist: standard_jitter(dist, z) ** 2 * phi(z), -30, 30, limit=500)
        assert m == pytest.approx(0.0, abs=1e-8)
        assert v == pytest.approx(1 / 3 if dist == "uniform" else 1.0, abs=1e-8)
    # quantile functions (T is increasing in z, so T(Phi^-1(q)) is the q-quantile)
    for q in (0.01, 0.3, 0.5, 0.9, 0.999):
        z = NormalDist().inv_cdf(q)
        assert standard_jitter("pareto", z) == pytest.approx(_pareto_quantile(q), rel=1e-9, abs=1e-12)
        assert standard_jitter("paretonormal", z) == pytest.approx(
            _paretonormal_quantile(q, PARETONORMAL_SCALE), rel=1e-9, abs=1e-12
        )
        assert standard_jitter("uniform", z) == pytest.approx(2 * q - 1, abs=1e-12)


@pytest.mark.parametrize("dist", ["pareto", "paretonormal"])
def test_pareto_shapes_have_documented_mean_and_quantiles(dist):
    n, delay, jit = 40_000, 100.0, 10.0
    _, out = run(LinkProfile(delay_ms=delay, jitter_ms=jit, jitter_dist=dist, reorder=True), n)
    d = delays_by_index(out, n)
    # mean delay_ms; the variance is finite (std = jitter) so se = jit/sqrt(n) = 0.05; bound 5 se
    assert abs(d.mean() - delay) < 5 * jit / math.sqrt(n)
    # scale/shape via the CDF at the documented quantiles: the fraction below x_q is binomial,
    # se = sqrt(q(1-q)/n); bound 5 se (robust, unlike the sample std of a heavy tail)
    scale = _paretonormal_scale_quad()
    for q in (0.05, 0.25, 0.5, 0.75, 0.95, 0.99):
        tq = _pareto_quantile(q) if dist == "pareto" else _paretonormal_quantile(q, scale)
        frac = np.mean(d <= delay + jit * tq)
        assert abs(frac - q) < 5 * math.sqrt(q * (1 - q) / n), q
    if dist == "pareto":
        assert d.min() >= delay - jit / math.sqrt(3) - 1e-9  # documented minimum


def test_delay_is_clipped_at_zero():
    _, out = run(LinkProfile(delay_ms=1.0, jitter_ms=50.0, jitter_dist="normal", reorder=True), 5000)
    d = delays_by_index(out, 5000)
    assert d.min() == 0.0  # P(delay < 0) = P(z < -0.02) ~ 0.49: many clipped
    assert np.mean(d == 0.0) > 0.4


def test_link_reproduces_documented_stream_and_transform_exactly():
    """White box: the delay stream is child 0 of SeedSequence(seed).spawn(5), in blocks of BLOCK."""
    n, seed, rho = 2 * BLOCK + 10, 7, 0.6
    gen = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed).spawn(5)[0]))
    e = np.concatenate([gen.standard_normal(BLOCK) for _ in range(3)])
    for dist in JITTER_DISTS:
        rho_g = gaussian_corr(dist, rho)
        z = np.empty(n)
        z[0] = e[0]
        for i in range(1, n):
            z[i] = rho_g * z[i - 1] + math.sqrt(1 - rho_g**2) * e[i]
        expect = [max(0.0, 50.0 + 20.0 * standard_jitter(dist, zi)) for zi in z]
        prof = LinkProfile(delay_ms=50.0, jitter_ms=20.0, jitter_dist=dist, jitter_corr=rho, reorder=True)
        _, out = run(prof, n, seed=seed)
        got = delays_by_index(out, n)
        assert np.allclose(got, expect, rtol=0, atol=1e-9)


@pytest.mark.parametrize("dist", ["normal", "uniform"])
def test_jitter_corr_gives_lag1_autocorrelation_and_keeps_std(dist):
    n, rho, delay, jit = 20_000, 0.6, 200.0, 15.0
    prof = LinkProfile(delay_ms=delay, jitter_ms=jit, jitter_dist=dist, jitter_corr=rho, reorder=True)
    _, out = run(prof, n)
    d = delays_by_index(out, n)
    # Bartlett: se(r1) ~ sqrt((1-rho^2)/n) = 0.0057 (empirically 0.0059 over 50 seeds for
    # both shapes); bound 0.03 = 5.1 se
    assert abs(lag1(d) - rho) < 0.03
    sigma = jit / math.sqrt(3) if dist == "uniform" else jit
    # sample std of an AR(1) series: se ~ sigma sqrt((1+rho^2)/(2n(1-rho^2))) = 0.0073 sigma
    # (normal; empirically 0.0080 sigma normal, 0.0049 sigma uniform over 50 seeds); bound 0.04 sigma = 5 se
    assert abs(d.std() - sigma) < 0.04 * sigma
    # mean: se = sigma/sqrt(n) * sqrt((1+rho)/(1-rho)) = 0.0141 sigma; bound 5 se
    assert abs(d.mean() - delay) < 5 * 0.0141 * sigma
    # and without correlation the lag-1 autocorrelation is ~0 (se 1/sqrt(n) = 0.007)
    _, out0 = run(prof.replace(jitter_corr=0.0), n)
    assert abs(lag1(delays_by_index(out0, n))) < 0.035


@pytest.mark.parametrize("dist", ["pareto", "paretonormal", "uniform"])
@pytest.mark.parametrize("rho", [0.2, 0.6, 0.95])
def test_gaussian_corr_calibration_matches_independent_quadrature(dist, rho):
    """corr(T(z1), T(z2)) with corr(z1, z2) = rho_g, by a 2-D trapezoid in rotated coordinates."""
    rho_g = gaussian_corr(dist, rho)
    assert lag1_corr(dist, rho_g) == pytest.approx(rho, abs=1e-12)
    zz = np.linspace(-12, 12, 1201)
    w = np.exp(-(zz**2) / 2) / math.sqrt(2 * math.pi) * (zz[1] - zz[0])

    def T(z):
        if dist == "uniform":
            return np.sqrt(3) * (2 * special.ndtr(z) - 1)
        u = np.maximum(special.ndtr(-z), 1e-300) ** (-1 / 3)
        if dist == "pareto":
            return (u - 1.5) / math.sqrt(0.75)
        return (0.25 * z + u - 1.5) / PARETONORMAL_SCALE

    z1 = zz[:, None]
    z2 = rho_g * z1 + math.sqrt(1 - rho_g**2) * zz[None, :]
    corr = float(np.sum(T(z1) * T(z2) * w[:, None] * w[None, :]))
    assert corr == pytest.approx(rho, abs=2e-4)


def test_pareto_jitter_corr_gives_the_copula_rank_correlation():
    """Heavy tails make the sample Pearson r unreliable; the rank correlation is exact:
    Spearman(T(z1), T(z2)) = (6/pi) asin(rho_g/2) for any increasing T."""
    n, rho = 20_000, 0.6
    for dist in ("pareto", "paretonormal"):
        prof = LinkProfile(delay_ms=300.0, jitter_ms=10.0, jitter_dist=dist, jitter_corr=rho, reorder=True)
        _, out = run(prof, n)
        d = delays_by_index(out, n)
        ranks = np.argsort(np.argsort(d))
        expect = 6 / math.pi * math.asin(gaussian_corr(dist, rho) / 2)
        # se of the lag-1 rank correlation: empirically 0.0055-0.0058 over 50 seeds; bound 0.04 ~ 7 se
        assert abs(lag1(ranks) - expect) < 0.04


# --------------------------------------------------------------------------- duplicate / corrupt
def test_duplication_rate_and_copies():
    n, p = 20_000, 0.2
    link, out = run(LinkProfile(delay_ms=20.0, jitter_ms=5.0, jitter_dist="normal", duplicate=p, reorder=True), n)
    s = link.stats
    # binomial: se = sqrt(p(1-p)/n) = 0.0028; bound 5 se
    assert abs(s.duplicated / n - p) < 5 * math.sqrt(p * (1 - p) / n)
    dups = [d for d in out if d.duplicate]
    assert len(dups) == s.duplicated and s.delivered == n + s.duplicated
    orig = {d.index: d for d in out if not d.duplicate}
    assert len(orig) == n  # every original delivered, each index at most once as original
    assert all(d.due_s != orig[d.index].due_s for d in dups)  # the copy has its own delay draw
    reconcile(link)


def test_duplicate_of_a_lost_packet_is_still_delivered():
    n = 20_000
    link, out = run(LinkProfile(loss=0.5, duplicate=0.5), n)
    s = link.stats
    per_index = {}
    for d in out:
        per_index.setdefault(d.index, []).append(d.duplicate)
    only_dup = sum(1 for v in per_index.values() if v == [True])
    # P(lost and duplicated) = 0.25: binomial se = 0.0031 n; bound 5 se
    assert abs(only_dup / n - 0.25) < 5 * math.sqrt(0.25 * 0.75 / n)
    assert s.delivered + s.dropped == s.sent + s.duplicated
    reconcile(link)


def test_corruption_flips_exactly_one_bit_at_the_given_rate():
    n, p, size = 20_000, 0.1, 32
    rng = np.random.default_rng(3)
    payloads = [rng.bytes(size) for _ in range(n)]
    link = ImpairedLink(LinkProfile(corrupt=p), seed=SEED)
    out = []
    for i, pl in enumerate(payloads):
        link.send(i * 0.001, pl)
        out.extend(link.deliver(i * 0.001))
    assert len(out) == n
    n_cor = 0
    bytes_hit = set()
    for d in out:
        diff = np.bitwise_xor(np.frombuffer(d.payload, np.uint8), np.frombuffer(payloads[d.index], np.uint8))
        ham = int(np.unpackbits(diff).sum())
        if d.corrupted:
            n_cor += 1
            assert ham == 1
            bytes_hit.add(int(np.flatnonzero(diff)[0]))
        else:
            assert ham == 0
    assert n_cor == link.stats.corrupted
    assert abs(n_cor / n - p) < 5 * math.sqrt(p * (1 - p) / n)  # binomial, 5 se = 0.0106
    assert bytes_hit == set(range(size))  # ~62 hits per byte expected: P(a byte missed) ~ 32 e^-62
    # empty payloads cannot be corrupted
    link = ImpairedLink(LinkProfile(corrupt=1.0), seed=SEED)
    link.send(0.0, b"")
    assert link.deliver(0.0)[0] == Delivery(b"", 0.0, 0.0, 0, False, False)


# --------------------------------------------------------------------------- blackouts / queue / rate
def test_blackouts_drop_exactly_packets_sent_inside_windows():
    windows = ((1.0, 2.0), (3.5, 3.6), (3.55, 3.8), (4.0, 4.0))
    n, dt = 500, 0.01
    link, out = run(LinkProfile(delay_ms=50.0, blackouts=windows), n, dt=dt)
    times = [i * dt for i in range(n)]
    inside = {i for i, t in enumerate(times) if any(a <= t < b for a, b in windows)}
    assert {d.index for d in out} == set(range(n)) - inside
    assert link.stats.blackout_dropped == link.stats.dropped == len(inside) > 0
    # a packet sent just before a window but due inside it is delivered
    assert max(i for i in range(n) if times[i] < 1.0) in {d.index for d in out}


def test_queue_limit_drops_and_counts_independently_of_polling():
    prof = LinkProfile(delay_ms=1000.0, queue_limit=10)
    results = []
    for poll in (True, False):
        link = ImpairedLink(prof, seed=SEED)
        out = []
        sends = [i * 0.001 for i in range(100)] + [1.0, 1.0, 1.0005]
        for t in sends:
            link.send(t, b"x")
            if poll:
                out.extend(link.deliver(t))
        out.extend(link.deliver(math.inf))
        s = link.stats
        # 10 accepted (0..9); at t=1.0 packet 0 (due 1.0) has left: one more accepted, then full
        assert [d.index for d in out] == list(range(10)) + [100]
        assert s.queue_dropped == s.dropped == 92
        reconcile(link)
        results.append([(d.index, d.due_s) for d in out])
    assert results[0] == results[1]


def test_rate_limit_spaces_packets_and_queues():
    size, rate = 100, 80.0  # 800 bit / 80 kbit/s = 10 ms per packet
    tx = size * 8 / (rate * 1000)
    link = ImpairedLink(LinkProfile(delay_ms=5.0, rate_kbps=rate), seed=SEED)
    for _ in range(20):
        link.send(0.0, bytes(size))
    out = link.deliver(math.inf)
    assert [d.due_s for d in out] == pytest.approx([0.005 + (i + 1) * tx for i in range(20)], abs=1e-12)
    # packets spaced wider than the serialisation time are not queued
    link = ImpairedLink(LinkProfile(delay_ms=5.0, rate_kbps=rate), seed=SEED)
    for i in range(20):
        link.send(i * 0.02, bytes(size))
    out = link.deliver(math.inf)
    assert [d.due_s for d in out] == pytest.approx([i * 0.02 + 0.005 + tx for i in range(20)], abs=1e-12)
    # with a queue limit a burst overflows the serialiser
    link = ImpairedLink(LinkProfile(rate_kbps=rate, queue_limit=5), seed=SEED)
    for _ in range(20):
        link.send(0.0, bytes(size))
    assert link.stats.queue_dropped == 15 and link.in_flight == 5


# --------------------------------------------------------------------------- schedule / live / trace
def test_schedule_changes_take_effect_at_their_times():
    schedule = [
        (2.0, LinkProfile(delay_ms=5.0, reorder=True)),  # reorder: no FIFO hold-back at the 50->5 drop
        (0.5, {"loss": 1.0}),
        (1.0, {"loss": 0.0, "delay_ms": 50.0}),
    ]  # unsorted on purpose: sorted by time
    link = ImpairedLink(LinkProfile(delay_ms=10.0), seed=SEED, schedule=schedule)
    assert link.profile == LinkProfile(delay_ms=10.0)  # applied lazily, by send time
    n, dt = 300, 0.01
    for i in range(n):
        link.send(i * dt, b"x")
    out = {d.index: (d.due_s - d.sent_s) * 1000 for d in link.deliver(math.inf)}
    for i in range(n):
        t = i * dt
        if t < 0.5:
            assert out[i] == pytest.approx(10.0)
        elif t < 1.0:
            assert i not in out
        elif t < 2.0:
            assert out[i] == pytest.approx(50.0)
        else:
            assert out[i] == pytest.approx(5.0)
    assert link.profile == LinkProfile(delay_ms=5.0, reorder=True)


def test_set_profile_is_live_and_not_overridden_by_older_schedule_entries():
    link = ImpairedLink(LinkProfile(delay_ms=10.0), seed=SEED)
    link.send(0.0, b"a")
    link.set_profile({"delay_ms": 20.0})
    link.send(0.1, b"b")
    link.set_profile(LinkProfile(delay_ms=30.0, loss=1.0))
    link.send(0.2, b"c")
    link.set_profile(link.profile.replace(loss=0.0))
    link.send(0.3, b"d")
    got = {d.payload: round((d.due_s - d.sent_s) * 1000, 9) for d in link.deliver(math.inf)}
    assert got == {b"a": 10.0, b"b": 20.0, b"d": 30.0}
    # an older scheduled entry is applied before a live change that passes t_s
    link = ImpairedLink(LinkProfile(), seed=SEED, schedule=[(1.0, {"delay_ms": 100.0})])
    link.send(0.0, b"a")
    link.set_profile({"jitter_ms": 0.0, "delay_ms": 7.0}, t_s=1.5)
    link.send(1.6, b"b")
    assert (link.deliver(math.inf)[1].due_s - 1.6) * 1000 == pytest.approx(7.0)


def test_trace_replay_reproduces_delays_and_losses_exactly():
    t_rows = [0.0, 0.1, 0.25, 0.3, 0.7]
    d_rows = [10.0, math.nan, 30.0, 5.0, 0.0]
    trace = DelayLossTrace(t_rows, d_rows)
    assert math.isnan(trace.lookup(0.1)) and trace.lookup(-1.0) == 10.0 and trace.lookup(99.0) == 0.0
    # profile loss/jitter are replaced by the trace; reorder=True keeps the trace delays unmodified
    prof = LinkProfile(delay_ms=500.0, jitter_ms=100.0, loss=0.9, reorder=True)
    link = ImpairedLink(prof, seed=SEED, trace=trace)
    sends = [i * 0.01 for i in range(100)]
    for t in sends:
        link.send(t, b"x")
    out = {d.index: d for d in link.deliver(math.inf)}
    for i, t in enumerate(sends):
        want = trace.lookup(t)
        if math.isnan(want):
            assert i not in out
        else:
            assert out[i].due_s == t + want / 1000.0
    assert link.stats.loss_dropped == sum(1 for t in sends if math.isnan(trace.lookup(t))) == 15
    # with FIFO (default) a delay drop (30 ms -> 5 ms at t=0.3) cannot overtake earlier packets
    link = ImpairedLink(LinkProfile(), seed=SEED, trace=trace)
    for t in sends:
        link.send(t, b"x")
    dues = [d.due_s for d in link.deliver(math.inf)]
    assert all(a <= b for a, b in zip(dues, dues[1:]))


def test_trace_from_csv(tmp_path):
    p = tmp_path / "trace.csv"
    p.write_text("# recorded\nt_s,delay_ms\n0.0,12.5\n0.5,lost\n\n0.75,\n1.0,NaN\n2.0, 3\n")
    tr = DelayLossTrace.from_csv(p)
    assert tr.t_s == (0.0, 0.5, 0.75, 1.0, 2.0)
    assert tr.delay_ms[0] == 12.5 and tr.delay_ms[4] == 3.0
    assert all(math.isnan(x) for x in tr.delay_ms[1:4])
    assert len(tr) == 5


@pytest.mark.parametrize(
    "text, match",
    [
        ("t_s,delay\n0,1\n", "header"),
        ("", "empty"),
        ("t_s,delay_ms\n", "no rows"),
        ("t_s,delay_ms\n0,1\nabc,2\n", ":3: t_s"),
        ("t_s,delay_ms\n0,1\n1,-2\n", ":3: delay_ms"),
        ("t_s,delay_ms\n0,1\n1,fast\n", ":3: delay_ms"),
        ("t_s,delay_ms\n0,1\n1,inf\n", ":3: delay_ms"),
        ("t_s,delay_ms\n0,1\n0,2\n", ":3: t_s must be strictly increasing"),
        ("t_s,delay_ms\n0,1,2\n", ":2: expected 2 cells"),
        ("t_s,delay_ms\nnan,1\n", ":2: t_s must be finite"),
    ],
)
def test_trace_from_csv_errors_name_the_line(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        DelayLossTrace.from_csv(p)


# --------------------------------------------------------------------------- determinism / streams
FULL = LinkProfile(
    delay_ms=40.0,
    jitter_ms=15.0,
    jitter_dist="paretonormal",
    jitter_corr=0.4,
    reorder=True,
    loss=0.15,
    loss_corr=0.3,
    duplicate=0.1,
    corrupt=0.05,
)


def _sig(out):
    return [(d.index, d.due_s, d.payload, d.duplicate, d.corrupted) for d in out]


def test_same_seed_gives_identical_deliveries():
    _, a = run(FULL, 3000, seed=11, deliver_every=5)
    _, b = run(FULL, 3000, seed=11, deliver_every=5)
    _, c = run(FULL, 3000, seed=12, deliver_every=5)
    assert _sig(a) == _sig(b)
    assert _sig(a) != _sig(c)


def _originals(out):
    return {d.index: d.due_s for d in out if not d.duplicate}


@pytest.mark.parametrize(
    "change",
    [{"duplicate": 0.0}, {"duplicate": 0.6}, {"corrupt": 0.0}, {"corrupt": 0.9}, {"blackouts": ((0.5, 0.6),)}],
)
def test_other_features_do_not_shift_loss_or_delay_draws(change):
    n = 3000
    _, base = run(FULL, n)
    _, changed = run(FULL.replace(**change), n)
    a, b = _originals(base), _originals(changed)
    if "blackouts" in change:  # only the blacked-out packets differ
        a = {i: v for i, v in a.items() if not 0.5 <= i * 0.001 < 0.6}
        b = {i: v for i, v in b.items() if not 0.5 <= i * 0.001 < 0.6}
    assert a == b  # same packets lost, same delays for every surviving original


def test_loss_does_not_shift_delays_and_jitter_does_not_shift_losses():
    n = 3000
    _, base = run(FULL, n)
    _, no_loss = run(FULL.replace(loss=0.0), n)
    a, b = _originals(base), _originals(no_loss)
    assert all(b[i] == a[i] for i in a)  # survivors keep their delays
    _, no_jit = run(FULL.replace(jitter_ms=0.0, jitter_dist="uniform"), n)
    assert set(_originals(no_jit)) == set(a)  # same losses


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "field, value",
    [
        ("delay_ms", -1.0),
        ("delay_ms", math.nan),
        ("delay_ms", math.inf),
        ("delay_ms", "5"),
        ("jitter_ms", -0.1),
        ("jitter_ms", math.inf),
        ("jitter_dist", "cauchy"),
        ("jitter_dist", None),
        ("jitter_corr", 1.0),
        ("jitter_corr", -0.1),
        ("jitter_corr", math.nan),
        ("reorder", 1),
        ("loss", 1.5),
        ("loss", -0.01),
        ("loss", math.nan),
        ("loss", True),
        ("loss_corr", 1.0),
        ("duplicate", 2.0),
        ("corrupt", -1.0),
        ("rate_kbps", 0.0),
        ("rate_kbps", -5.0),
        ("rate_kbps", math.inf),
        ("queue_limit", 0),
        ("queue_limit", 2.5),
        ("queue_limit", True),
        ("blackouts", ((2.0, 1.0),)),
        ("blackouts", ((0.0, math.inf),)),
        ("blackouts", ((1.0,),)),
        ("blackouts", 5),
        ("gilbert_elliott", 0.3),
    ],
)
def test_bad_parameters_raise_value_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        LinkProfile(**{field: value})
    with pytest.raises(ValueError, match=field):
        LinkProfile().replace(**{field: value})


def test_error_message_style():
    with pytest.raises(ValueError, match=r"^loss must be in \[0, 1\], got 1\.5$"):
        LinkProfile(loss=1.5)
    with pytest.raises(ValueError, match=r"blackouts\[1\] must have end_s >= start_s"):
        LinkProfile(blackouts=[(0, 1), (3, 2)])


@pytest.mark.parametrize("field", ["p", "r", "loss_bad", "loss_good"])
def test_bad_gilbert_elliott_parameters(field):
    kw = {"p": 0.1, "r": 0.5, field: 1.2}
    with pytest.raises(ValueError, match=f"GilbertElliott.{field} must be in"):
        GilbertElliott(**kw)
    with pytest.raises(ValueError, match=f"GilbertElliott.{field}"):
        LinkProfile(gilbert_elliott=kw)


def test_other_bad_inputs():
    with pytest.raises(ValueError, match="unknown LinkProfile field"):
        LinkProfile().replace(delay=3)
    with pytest.raises(ValueError, match="gilbert_elliott"):
        LinkProfile(gilbert_elliott={"p": 0.1})  # r missing
    with pytest.raises(ValueError, match="seed"):
        ImpairedLink(seed=-1)
    with pytest.raises(ValueError, match="seed"):
        ImpairedLink(seed=1.5)
    with pytest.raises(ValueError, match="schedule"):
        ImpairedLink(schedule=[(1.0, {"loss": 2.0})])
    with pytest.raises(ValueError, match="schedule"):
        ImpairedLink(schedule=[(math.nan, {"loss": 0.1})])
    with pytest.raises(ValueError, match="schedule"):
        ImpairedLink(schedule=[(1.0, {"bogus": 1})])
    with pytest.raises(ValueError, match="schedule"):
        ImpairedLink(schedule=[(1.0, 3)])
    with pytest.raises(ValueError, match="profile"):
        ImpairedLink({"nope": 1})
    with pytest.raises(ValueError, match="trace"):
        ImpairedLink(trace=[(0.0, 1.0)])
    link = ImpairedLink()
    link.send(1.0, b"x")
    for bad_t in (0.5, math.nan, math.inf):
        with pytest.raises(ValueError, match="t_s"):
            link.send(bad_t, b"x")
    with pytest.raises(ValueError, match="t_s"):
        link.deliver(math.nan)
    with pytest.raises(ValueError, match="loss"):
        link.set_profile({"loss": -1})
    with pytest.raises(ValueError, match="q must be"):
        link.stats.delay_quantile_ms(1.5)
    for args, match in [
        (([0.0, 1.0], [1.0]), "same length"),
        (([], []), "at least one row"),
        (([1.0, 0.5], [1.0, 1.0]), "strictly increasing"),
        (([0.0], [-1.0]), r"delay_ms\[0\]"),
        (([0.0], [math.inf]), r"delay_ms\[0\]"),
        (([math.nan], [1.0]), r"t_s\[0\]"),
    ]:
        with pytest.raises(ValueError, match=match):
            DelayLossTrace(*args)


def test_profile_roundtrip_and_stats_dict():
    prof = LinkProfile(delay_ms=3, gilbert_elliott=GilbertElliott(0.1, 0.2), blackouts=[[1, 2]])
    assert prof.delay_ms == 3.0 and prof.blackouts == ((1.0, 2.0),)
    assert LinkProfile(**prof.as_dict()) == prof
    assert hash(prof) == hash(LinkProfile(**prof.as_dict()))
    s = LinkStats()
    d = s.as_dict()
    assert d["delay_p50_ms"] is None and math.isnan(s.delay_quantile_ms(0.5))
    assert set(d) >= {
        "sent",
        "delivered",
        "dropped",
        "duplicated",
        "reordered",
        "corrupted",
        "loss_dropped",
        "blackout_dropped",
        "queue_dropped",
        "delay_p50_ms",
        "delay_p99_ms",
        "delay_mean_ms",
    }
    s.record_delays_ms([1.0, 2.0, 3.0, 20000.0])
    edges, counts, overflow = s.delay_histogram(bin_ms=1.0)
    assert counts.sum() == 3 and overflow == 1 and edges[-1] == pytest.approx(10_000.0)
    assert s.delay_quantile_ms(0.99) == 20000.0  # overflow bin reports the max
    assert s.delay_quantile_ms(0.5) == pytest.approx(2.05)  # bin centre, within 0.05 ms


# --------------------------------------------------------------------------- property-based
probs = st.floats(0.0, 1.0)
corrs = st.floats(0.0, 0.99)
profiles = st.builds(
    LinkProfile,
    delay_ms=st.floats(0.0, 200.0),
    jitter_ms=st.floats(0.0, 100.0),
    jitter_dist=st.sampled_from(JITTER_DISTS),
    jitter_corr=corrs,
    reorder=st.booleans(),
    loss=probs,
    loss_corr=corrs,
    gilbert_elliott=st.none() | st.builds(GilbertElliott, probs, probs, probs, probs),
    duplicate=probs,
    corrupt=probs,
    rate_kbps=st.none() | st.floats(1.0, 10_000.0),
    queue_limit=st.integers(1, 40),
    blackouts=st.lists(
        st.tuples(st.floats(0.0, 2.0), st.floats(0.0, 0.5)).map(lambda w: (w[0], w[0] + w[1])), max_size=3
    ).map(tuple),
)
steps = st.lists(
    st.tuples(st.floats(0.0, 0.05), st.sampled_from(["send", "send", "deliver", "both"]), st.binary(max_size=24)),
    max_size=120,
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=profiles, other=profiles, seed=st.integers(0, 2**32), ops=steps, switch_at=st.floats(0.0, 3.0))
def test_random_profiles_never_raise_and_counts_reconcile(profile, other, seed, ops, switch_at):
    link = ImpairedLink(profile, seed=seed, schedule=[(switch_at, other)])
    t = 0.0
    fifo_only = not profile.reorder and not other.reorder
    delivered: list[Delivery] = []
    for dt, op, payload in ops:
        t += dt
        if op in ("send", "both"):
            link.send(t, payload)
        if op in ("deliver", "both"):
            got = link.deliver(t)
            for d in got:
                assert d.sent_s <= d.due_s <= t
            assert [d.due_s for d in got] == sorted(d.due_s for d in got)
            delivered.extend(got)
        reconcile(link)
        nd = link.next_due()
        assert (nd is None) == (link.in_flight == 0)
    delivered.extend(link.deliver(math.inf))
    reconcile(link)
    s = link.stats
    assert link.in_flight == 0 and s.sent + s.duplicated == s.delivered + s.dropped
    assert s.delivered == len(delivered)
    for d in delivered:
        assert d.due_s >= d.sent_s and 0 <= d.index < s.sent
    if fifo_only:
        idx = [d.index for d in delivered]
        assert idx == sorted(idx) and s.reordered == 0


_DELAY_STATE = ("_hist", "_coarse", "_overflow", "_n", "_shift", "_sum", "_sumsq", "_min", "_max")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=profiles, seed=st.integers(0, 2**32), ops=steps)
def test_deliver_books_delays_as_record_delays_ms(profile, seed, ops):
    """deliver() keeps the delay bookkeeping in line: bit for bit what LinkStats.record_delays_ms makes of
    the same delays in the same batches (histogram, running sums from the first delay, min, max)."""
    link = ImpairedLink(profile, seed=seed)
    ref = LinkStats()
    t = 0.0
    for dt, op, payload in [*ops, (10.0, "deliver", b"")]:
        t += dt
        if op in ("send", "both"):
            link.send(t, payload)
        if op in ("deliver", "both"):
            ref.record_delays_ms([(d.due_s - d.sent_s) * 1000.0 for d in link.deliver(t)])
        for name in _DELAY_STATE:
            assert getattr(link.stats, name) == getattr(ref, name), name

    def delay_summary(stats: LinkStats) -> dict:
        return {k: v for k, v in stats.as_dict().items() if k.startswith("delay_")}

    assert delay_summary(link.stats) == delay_summary(ref)


def test_delivery_is_a_frozen_delivery():
    """The link's Delivery (built in a writable twin of its slots, then given its class) is a Delivery."""
    import dataclasses
    import pickle

    link = ImpairedLink(LinkProfile(), seed=0)
    link.send(0.0, b"ab")
    (d,) = link.deliver(0.0)
    assert type(d) is Delivery and d == Delivery(b"ab", 0.0, 0.0, 0, False, False)
    assert hash(d) == hash(Delivery(b"ab", 0.0, 0.0, 0, False, False)) and pickle.loads(pickle.dumps(d)) == d
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.index = 1  # type: ignore[misc]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(profile=profiles, seed=st.integers(0, 2**32), ops=steps)
def test_deliver_payloads_is_deliver_without_the_items(profile, seed, ops):
    """deliver_payloads() (the simulator's per-tick path) pops the same copies in the same order as
    deliver() and leaves the link and its statistics exactly as deliver() leaves them."""
    a, b = ImpairedLink(profile, seed=seed), ImpairedLink(profile, seed=seed)
    t = 0.0
    for dt, op, payload in [*ops, (10.0, "deliver", b"")]:
        t += dt
        if op in ("send", "both"):
            a.send(t, payload)
            b.send(t, payload)
        if op in ("deliver", "both"):
            got = b.deliver_payloads(t)
            assert got == [d.payload for d in a.deliver(t)]
            assert all(type(p) is bytes for p in got)
        assert a.stats.as_dict() == b.stats.as_dict() and a.in_flight == b.in_flight
        for name in _DELAY_STATE:
            assert getattr(a.stats, name) == getattr(b.stats, name), name
    with pytest.raises(ValueError, match="NaN"):
        b.deliver_payloads(math.nan)


def _link_state(link: ImpairedLink) -> dict:
    """Everything a link holds: its attributes, its statistics' and its random streams' states."""
    out = {}
    for name, value in vars(link).items():
        if name == "_straight":  # a test's spy
            continue
        if isinstance(value, np.random.Generator):
            out[name] = value.bit_generator.state
        elif isinstance(value, LinkStats):
            out[name] = dict(vars(value))
        elif isinstance(value, float) and math.isnan(value):
            out[name] = "nan"
        else:
            out[name] = value
    return out


relay_steps = st.lists(
    st.tuples(
        st.floats(0.0, 0.05),
        st.integers(0, 2),  # packets sent this step
        st.binary(max_size=24),
        st.sampled_from([0.0, 1e-9, 0.02, -0.001]),  # until_s - t_s
    ),
    max_size=120,
)


def _relay_both(a: ImpairedLink, b: ImpairedLink, ops, spy: list | None = None) -> None:
    """Drive ``a`` with send + deliver_payloads and ``b`` with relay; the results and states stay equal."""
    t = 0.0
    for dt, n, payload, ahead in ops:
        t += dt
        payloads = [payload + bytes([i]) for i in range(n)]
        for p in payloads:
            a.send(t, p)
        want = a.deliver_payloads(t + ahead)
        got = b.relay(t, payloads, t + ahead)
        assert got == want and all(type(p) is bytes for p in got)
        assert _link_state(a) == _link_state(b)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    profile=profiles,
    seed=st.integers(0, 2**32),
    ops=relay_steps,
    switch_at=st.floats(0.0, 3.0),
    clean_first=st.booleans(),
)
def test_relay_is_send_then_deliver_payloads(profile, seed, ops, switch_at, clean_first):
    """relay() (the simulator's per-tick path, straight through a clean link) returns what send() of each
    packet then deliver_payloads() return, and leaves the link, its statistics and its random streams
    exactly as they leave them, also across a schedule switch between a clean profile and any other."""
    first, then = (LinkProfile(), profile) if clean_first else (profile, LinkProfile())
    a = ImpairedLink(first, seed=seed, schedule=[(switch_at, then)])
    b = ImpairedLink(first, seed=seed, schedule=[(switch_at, then)])
    _relay_both(a, b, ops)


def test_relay_takes_the_straight_path_on_a_clean_link_across_block_refills():
    a, b = ImpairedLink(LinkProfile(), seed=4), ImpairedLink(LinkProfile(), seed=4)
    straight = []
    inner = b._straight
    b._straight = lambda t, p: straight.append(t) or inner(t, p)  # type: ignore[method-assign]
    ops = [(0.02, 1, b"frame", 1e-9)] * (2 * BLOCK + 5) + [(0.02, 0, b"", 1e-9), (0.02, 2, b"xy", 0.0)]
    _relay_both(a, b, ops)
    assert len(straight) == 2 * BLOCK + 5 and b.stats.delivered == 2 * BLOCK + 7
    # a delay, a packet in flight or a bad time: the general path, its errors
    c = ImpairedLink(LinkProfile(), seed=4, schedule=[(1.0, {"delay_ms": 30.0})])
    assert (
        c.relay(0.5, [b"a"], 0.5) == [b"a"]
        and c.relay(1.0, [b"b"], 1.0) == []
        and c.relay(1.01, [b"c"], 1.035) == [b"b"]
    )
    with pytest.raises(ValueError, match="non-decreasing"):
        c.relay(0.9, [b"d"], 1.0)
    with pytest.raises(ValueError, match="NaN"):
        c.relay(2.0, [b"e"], math.nan)


def test_delay_histogram_is_no_container_for_the_garbage_collector():
    """The 100 000 delay bins are C int64 counts (not a list whose every element the collector visits at
    every collection that reaches it), counted and reported as before."""
    import gc

    link = ImpairedLink(LinkProfile(delay_ms=12.34), seed=0)
    assert len(gc.get_referents(link.stats._hist)) <= 1 and len(gc.get_referents(link.stats._coarse)) <= 1
    for j in range(5):
        link.send(j * 0.02, b"x")
    link.deliver(1.0)
    edges, counts, overflow = link.stats.delay_histogram(0.1)
    assert counts.dtype == np.int64 and counts.sum() == 5 and counts[123] == 5 and overflow == 0
    assert link.stats.delay_quantile_ms(0.5) == pytest.approx(12.34)  # the bin centre, clamped to [min, max]
