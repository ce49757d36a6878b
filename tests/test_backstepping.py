"""The generic m-triangular backstepping controller (ISIS-11-104 Sec. V; docs/theory.md §2.3).

Lemma 1 is checked along trajectories of *random* m-triangular systems: random
numbers of chains, levels and widths, random smooth f(x) and x-dependent g(x)
of full row rank, random ū(t), with the command filters' magnitude and rate
limits active.  The lemma is an identity for these systems
(V̇ = −Σ vᵀk v + v̄ᵀū), so the margin ∫(v̄ᵀū − ε_b v̄ᵀv̄ − V̇)dt must be ≥ 0 up to
the RK4 integration error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from numba import njit
from scipy import signal

from wavehil.vehicle.backstepping import ChainSpec, ChainSystem, command_filter_accel, simulate_triangular
from wavehil.vehicle.params import FilterParams


@njit(cache=False)
def random_fg(x, p, f, g):
    """f = F·tanh(x) + f0,  g_k(x) = G0_k + amp·sin(C_k·x + φ_k)  (entry-wise, flat layout)."""
    nx = int(p[0])
    ng = int(p[1])
    amp = p[2]
    off = 3
    for r in range(nx):
        acc = p[off + nx * nx + r]
        for c in range(nx):
            acc += p[off + r * nx + c] * math.tanh(x[c])
        f[r] = acc
    off += nx * nx + nx
    for k in range(ng):
        arg = p[off + ng + ng * nx + k]
        for c in range(nx):
            arg += p[off + ng + k * nx + c] * x[c]
        g[k] = p[off + k] + amp * math.sin(arg)


def _random_system(rng, n_chains, max_levels, max_width, tight_limits):
    chains = []
    for _ in range(n_chains):
        levels = int(rng.integers(1, max_levels + 1))
        widths = [int(rng.integers(1, max_width + 1))]
        for _ in range(levels):
            widths.append(widths[-1] + int(rng.integers(0, 2)))
        gains = []
        for i in range(levels):
            w = widths[i]
            if rng.random() < 0.5:
                gains.append(float(rng.uniform(0.5, 4.0)))
            else:
                a = rng.normal(size=(w, w))
                gains.append(a @ a.T + 0.5 * np.eye(w))
        filters = []
        for i in range(levels - 1):
            wn = widths[i + 1]
            lim = 0.3 if tight_limits else 50.0
            filters.append(
                FilterParams(
                    omega_n=float(rng.uniform(10, 40)),
                    zeta=float(rng.uniform(0.5, 1.0)),
                    magnitude=tuple((-lim, lim) for _ in range(wn)),
                    rate=tuple((-5 * lim, 5 * lim) for _ in range(wn)),
                )
            )
        chains.append(ChainSpec(tuple(widths), tuple(gains), tuple(filters)))
    return ChainSystem(chains)


def _random_params(rng, system: ChainSystem, amp: float):
    lay = system.layout
    nx, ng = lay.n_state, lay.n_g
    F = rng.normal(scale=0.5, size=(nx, nx))
    f0 = rng.normal(scale=0.2, size=nx)
    g0 = np.zeros(ng)
    for row in lay.table:
        w, wn, go = int(row[0]), int(row[1]), int(row[3])
        block = rng.normal(scale=0.3, size=(w, wn))
        block[:, :w] += np.eye(w) * rng.choice([-1.0, 1.0]) * 1.5  # keeps full row rank for small amp
        g0[go : go + w * wn] = block.ravel()
    C = rng.normal(scale=0.5, size=(ng, nx))
    phase = rng.uniform(0, 2 * np.pi, size=ng)
    return np.concatenate([[nx, ng, amp], F.ravel(), f0, g0, C.ravel(), phase])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n_chains=st.integers(1, 3),
    max_levels=st.integers(1, 4),
    max_width=st.integers(1, 3),
    tight=st.booleans(),
)
def test_lemma1_random_m_triangular(seed, n_chains, max_levels, max_width, tight):
    rng = np.random.default_rng(seed)
    system = _random_system(rng, n_chains, max_levels, max_width, tight)
    lay = system.layout
    params = _random_params(rng, system, amp=0.2)
    x0 = rng.normal(scale=0.3, size=lay.n_state)
    steps, h = 2000, 1e-3
    t = np.arange(steps) * h
    freqs = rng.uniform(0.2, 3.0, size=lay.n_bar)
    ubar = np.sin(np.outer(t, freqs) * 2 * np.pi) * rng.uniform(0.2, 2.0, size=lay.n_bar)
    traj, storage, singular = simulate_triangular(system, random_fg, params, x0, np.zeros(lay.n_ctrl), ubar, h)
    assume(not singular and np.all(np.isfinite(traj)))
    supply = traj[:, -1]
    margin = supply - (storage - storage[0])
    # RK4 at h = 1 ms on these O(1) dynamics: global error ~1e-9 relative; allow 1e-6
    # of the energy scale so the bound is not tighter than the integrator.
    scale = 1.0 + np.abs(storage).max() + np.abs(supply).max()
    assert margin.min() >= -1e-6 * scale


def test_lemma1_margin_fails_without_xi_compensation():
    """Negative control: dropping the ξ terms (v = x̃) breaks the Lemma 1 inequality.

    With saturating command filters x_(j,i+1),c ≠ α_(j,i), and only ξ absorbs the
    difference; evaluating V with v = x̃ must show a violation, which proves the
    margin test above can fail.
    """
    rng = np.random.default_rng(7)
    system = _random_system(rng, 1, 3, 1, tight_limits=True)
    # force three levels so that filters exist
    while system.chains[0].levels < 3:
        system = _random_system(rng, 1, 3, 1, tight_limits=True)
    lay = system.layout
    params = _random_params(rng, system, amp=0.0)
    steps, h = 3000, 1e-3
    ubar = np.full((steps, lay.n_bar), 3.0)
    traj, storage, singular = simulate_triangular(
        system, random_fg, params, np.zeros(lay.n_state), np.zeros(lay.n_ctrl), ubar, h
    )
    assert not singular
    # recompute V with ξ removed: v = x − x_c
    nx = lay.n_state
    xs = traj[:, :nx]
    cs = traj[:, nx : nx + lay.n_ctrl]
    v_no_xi = xs.copy()
    for level in range(1, system.chains[0].levels):
        sl = system.level_slice(0, level)
        q1, _ = system.filter_slices(0, level - 1)
        v_no_xi[:, sl] -= cs[:, q1]
    storage_wrong = 0.5 * np.sum(v_no_xi**2, axis=1)
    supply_wrong = np.concatenate(
        [[0.0], np.cumsum(h * (np.sum(v_no_xi[:-1, :1] * ubar[:, :1], axis=1) - lay.epsilon_b * v_no_xi[:-1, 0] ** 2))]
    )
    margin_wrong = supply_wrong - (storage_wrong - storage_wrong[0])
    margin_right = traj[:, -1] - (storage - storage[0])
    assert margin_right.min() >= -1e-6
    assert margin_wrong.min() < -1e-3


def _filter_step(omega, zeta, target, limits, t_end=1.0, h=1e-4):
    a, b = 2 * zeta * omega, omega / (2 * zeta)
    mlo, mhi, rlo, rhi = limits
    q1 = q2 = 0.0
    out = []

    def acc(q1_, q2_):
        return command_filter_accel(q1_, q2_, target, a, b, mlo, mhi, rlo, rhi)

    for _ in range(int(round(t_end / h))):
        k1 = (q2, acc(q1, q2))
        k2 = (q2 + 0.5 * h * k1[1], acc(q1 + 0.5 * h * k1[0], q2 + 0.5 * h * k1[1]))
        k3 = (q2 + 0.5 * h * k2[1], acc(q1 + 0.5 * h * k2[0], q2 + 0.5 * h * k2[1]))
        k4 = (q2 + h * k3[1], acc(q1 + h * k3[0], q2 + h * k3[1]))
        q1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        q2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out.append((q1, q2))
    return np.array(out)


@pytest.mark.parametrize("omega", [5.0, 25.0, 60.0])
@pytest.mark.parametrize("zeta", [0.5, 0.9, 1.0])
def test_command_filter_is_second_order_when_unsaturated(omega, zeta):
    h = 1e-4
    got = _filter_step(omega, zeta, 0.7, (-1e9, 1e9, -1e9, 1e9), t_end=1.0, h=h)
    t = np.arange(0, got.shape[0] + 1) * h  # scipy's response starts at t[0] = 0
    _, ref = signal.step(signal.lti([omega**2], [1, 2 * zeta * omega, omega**2]), T=t)
    ref = ref[1:]
    # RK4 at h = 1e-4 s vs scipy's exact matrix-exponential step: agreement to 1e-6
    # of the step size is far above rounding and far below any modelling error.
    np.testing.assert_allclose(got[:, 0], 0.7 * ref, atol=1e-6 * 0.7)


@pytest.mark.parametrize("target", [-5.0, 0.2, 5.0])
def test_command_filter_respects_limits(target):
    mag, rate = (-0.5, 0.5), (-1.0, 1.0)
    got = _filter_step(30.0, 1.0, target, (*mag, *rate), t_end=3.0)
    q1, q2 = got[:, 0], got[:, 1]
    # q2 approaches the clamped rate command from below: exact bound (first-order lag of a clamped input)
    assert q2.max() <= rate[1] + 1e-12 and q2.min() >= rate[0] - 1e-12
    # ζ = 1: no overshoot, q1 settles on the clamped α
    expected = min(max(target, mag[0]), mag[1])
    assert abs(q1[-1] - expected) < 1e-3
    assert q1.max() <= mag[1] + 1e-9 and q1.min() >= mag[0] - 1e-9


def test_singular_g_is_reported():
    """g_(1,1) = x_1 (zero at the origin) has no right inverse: the run says so."""

    @njit(cache=False)
    def degenerate_fg(x, p, f, g):
        f[0] = 0.0
        g[0] = x[0]

    system = ChainSystem([ChainSpec((1, 1), (1.0,), ())])
    _, _, singular = simulate_triangular(
        system, degenerate_fg, np.zeros(1), np.zeros(1), np.zeros(0), np.ones((10, 1)), 1e-3
    )
    assert singular


def test_chain_spec_validation_names_the_problem():
    with pytest.raises(ValueError, match="widths must not shrink"):
        ChainSpec((2, 1), (1.0,), ())
    with pytest.raises(ValueError, match="positive definite"):
        ChainSpec((1, 1), (-1.0,), ())
    with pytest.raises(ValueError, match="command filters"):
        ChainSpec((1, 1, 1), (1.0, 1.0), ())
    with pytest.raises(ValueError, match="zeta"):
        FilterParams(10.0, 1.5, ((-1, 1),), ((-1, 1),))


def _solve_both(a, b):
    """(ok, work) of the generic elimination and of the written-out 2 × 2 one on the same system."""
    from wavehil.vehicle.backstepping import _solve2, _solve_inplace

    generic = np.concatenate([np.ravel(a), b]).astype(np.float64)
    fast = generic.copy()
    return (_solve_inplace(generic, 2), generic), (_solve2(fast), fast)


@pytest.mark.parametrize(
    "a",
    [
        [[2.0, 1.0], [1.0, 3.0]],  # no pivoting
        [[1e-3, 1.0], [2.0, 0.5]],  # row swap
        [[0.0, 1.0], [1.0, 0.0]],  # zero leading entry
        [[1.0, 2.0], [0.0, 4.0]],  # fac = 0: elimination skipped
        [[1.0, 2.0], [2.0, 4.0]],  # singular
        [[0.0, 0.0], [0.0, 0.0]],  # zero matrix
        [[1.0, 1e-13], [0.0, 1e-13]],  # second pivot below the tolerance
        [[1e-12, 0.0], [0.0, 1.0]],  # first pivot exactly at the tolerance 1e-12·scale: singular
        [[1.0, 0.0], [0.0, 1e-12]],  # second pivot exactly at the tolerance
        [[math.nan, 1.0], [1.0, 2.0]],  # NaN entry
        [[math.inf, 1.0], [1.0, 2.0]],  # infinite entry
        [[-3.0, 1e300], [1e-300, 2.0]],  # extreme magnitudes
    ],
)
def test_written_out_2x2_solve_is_the_generic_elimination_bit_for_bit(a):
    # The quadrotor's chain 1 uses the written-out solve; it must change no bit of any result, so
    # the comparison is exact (array_equal, NaN positions included), including the singular verdict.
    (ok_generic, w_generic), (ok_fast, w_fast) = _solve_both(a, np.array([0.7, -1.3]))
    assert ok_generic == ok_fast
    if ok_generic:
        np.testing.assert_array_equal(w_fast[4:], w_generic[4:])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False), min_size=6, max_size=6),
)
def test_written_out_2x2_solve_matches_on_random_systems(entries):
    (ok_generic, w_generic), (ok_fast, w_fast) = _solve_both(np.reshape(entries[:4], (2, 2)), np.array(entries[4:]))
    assert ok_generic == ok_fast
    if ok_generic:
        np.testing.assert_array_equal(w_fast[4:], w_generic[4:])


def _generic_controller(x, f, g, cs, ubar, lay, dcs, u, v, alpha, work):
    """The controller's generic loops (every level through them, as before the 1 → 1 and 2 → 2
    levels were written out), in Python floats with the kernel's own helpers: the reference the
    written-out levels must reproduce bit for bit."""
    from wavehil.vehicle import backstepping as bs

    table, kmat, fa, fb = lay.table, lay.gains, lay.filter_a, lay.filter_b
    mlo, mhi, rlo, rhi = lay.mag_lo, lay.mag_hi, lay.rate_lo, lay.rate_hi
    col = {name: getattr(bs, name) for name in ("W", "WN", "XO", "GO", "KO", "QO", "XIO", "AO", "FIRST", "LAST")}
    W, WN, XO, GO, KO, QO, XIO, AO, FIRST, LAST = col.values()
    t = [[int(e) for e in row] for row in table]
    mw = max(max(r[W], r[WN]) for r in t)
    rhs = work[4 * mw * mw + mw : 4 * mw * mw + 2 * mw]
    status = 0
    for l, row in enumerate(t):
        w, wn, xo, ko, first, last = row[W], row[WN], row[XO], row[KO], row[FIRST] == 1, row[LAST] == 1
        for r in range(w):
            xc = 0.0 if first else float(cs[t[l - 1][QO] + r])
            xi = 0.0 if last else float(cs[row[XIO] + r])
            v[xo + r] = (float(x[xo + r]) - xc) - xi
        for r in range(w):
            acc = -float(f[xo + r])
            if not first:
                acc += float(cs[t[l - 1][QO] + t[l - 1][WN] + r])
            for c in range(w):
                xc = 0.0 if first else float(cs[t[l - 1][QO] + c])
                acc -= float(kmat[ko + r * w + c]) * (float(x[xo + c]) - xc)
            if first:
                acc += float(ubar[row[bs.UBO] + r])
            else:
                for k in range(t[l - 1][W]):
                    acc -= float(g[t[l - 1][GO] + k * w + r]) * float(v[t[l - 1][XO] + k])
            rhs[r] = acc
        if not bs._right_inverse_apply(g, row[GO], w, wn, rhs, alpha, row[AO], work):
            status = bs.SINGULAR
            alpha[row[AO] : row[AO] + wn] = 0.0
        if last:
            u[row[bs.UO] : row[bs.UO] + wn] = alpha[row[AO] : row[AO] + wn]
    nm = mlo.shape[0]
    lam = 0.0
    if rlo.shape[0] > nm:
        slack = cost = 0.0
        for l, row in enumerate(t):
            w, xo, ko = row[W], row[XO], row[KO]
            if row[FIRST] != 1:
                for r in range(w):
                    for c in range(w):
                        slack += float(v[xo + r]) * float(kmat[ko + r * w + c]) * float(v[xo + c])
            if row[LAST] != 1:
                cost += bs._xi_clip_cost(v, g, alpha, mlo, mhi, rlo, table, l)
        lam = 1.0
        if cost < 0.0:
            lam = min(max(0.0, slack) / -cost, 1.0)
    for l, row in enumerate(t):
        if row[LAST] == 1:
            continue
        w, wn, qo, lo, ao, ko = row[W], row[WN], row[QO], row[bs.LIMO], row[AO], row[KO]
        widen = bs._magnitude_widening(v, table, l) if mhi.shape[0] > nm else 0.0
        for k in range(wn):
            grow = widen * float(mhi[nm + lo + k]) if widen > 0.0 else 0.0
            dcs[qo + k] = cs[qo + wn + k]
            dcs[qo + wn + k] = command_filter_accel(
                cs[qo + k], cs[qo + wn + k], alpha[ao + k], fa[l], fb[l],
                float(mlo[lo + k]) - grow, float(mhi[lo + k]) + grow, rlo[lo + k], rhi[lo + k],
            )  # fmt: skip
        for r in range(w):
            acc = 0.0
            for k in range(wn):
                d = float(cs[qo + k]) - float(alpha[ao + k])
                if t[l + 1][LAST] != 1:
                    d += float(cs[t[l + 1][XIO] + k])
                if lam > 0.0 and rlo[nm + lo + k] != 0.0:
                    grow = widen * float(mhi[nm + lo + k]) if widen > 0.0 else 0.0
                    d -= lam * bs._clipped(alpha[ao + k], float(mlo[lo + k]) - grow, float(mhi[lo + k]) + grow)
                acc += float(g[row[GO] + r * wn + k]) * d
            for c in range(w):
                acc -= float(kmat[ko + r * w + c]) * float(cs[row[XIO] + c])
            dcs[row[XIO] + r] = acc
    return status


@pytest.mark.parametrize("seed", range(6))
def test_written_out_levels_are_the_generic_loops_bit_for_bit(seed):
    # controller_eval writes the 1 → 1 and 2 → 2 levels out on scalars (all of the quadrotor's);
    # they must be the generic loops' operations in the same order, so every output is compared
    # byte for byte, on systems mixing them with generic levels, with the S^M growth and the ξ
    # anti-windup on and off and some g singular or NaN
    from wavehil.vehicle.backstepping import controller_eval

    rng = np.random.default_rng(seed)
    widths = [(2, 2, 2, 2), (1, 1, 1), (1, 2, 2), (2, 3)][: 2 + seed % 3]
    growth, windup = seed % 2 == 0, seed % 3 != 0
    chains = []
    for ws in widths:
        gains = []
        for w in ws[:-1]:  # scalar × I or a full symmetric positive definite matrix (the cross terms count)
            a = rng.normal(size=(w, w))
            gains.append(float(rng.uniform(0.5, 5.0)) if rng.random() < 0.4 else a @ a.T + w * np.eye(w))
        flts = [
            FilterParams(
                float(rng.uniform(5.0, 50.0)), 0.9, ((-1.0, 1.0),) * wn, ((-3.0, 3.0),) * wn,
                growth=tuple(float(c) for c in rng.uniform(0.0, 0.5, wn)) if growth else None, anti_windup=windup,
            )
            for wn in ws[1:-1]
        ]  # fmt: skip
        chains.append(ChainSpec(ws, tuple(gains), tuple(flts)))
    lay = ChainSystem(chains).layout
    for trial in range(200):
        x = rng.normal(size=lay.n_state) * rng.choice([0.1, 1.0, 5.0])
        f = rng.normal(size=lay.n_state)
        g = rng.normal(size=lay.n_g)
        if trial % 13 == 0:
            g[rng.integers(lay.n_g)] = 0.0 if trial % 2 else math.nan
        cs = rng.normal(size=lay.n_ctrl) * rng.choice([0.1, 1.0, 5.0])
        ub = rng.normal(size=lay.n_bar)
        got, want = lay.buffers(), lay.buffers()
        dcs_got, dcs_want = np.full(lay.n_ctrl, 7.0), np.full(lay.n_ctrl, 7.0)
        arrays = (lay.table, lay.gains, lay.filter_a, lay.filter_b, lay.mag_lo, lay.mag_hi, lay.rate_lo, lay.rate_hi)
        st_got = controller_eval(x, f, g, cs, ub, *arrays, dcs_got, got.u, got.v, got.alpha, got.work)
        st_want = _generic_controller(x, f, g, cs, ub, lay, dcs_want, want.u, want.v, want.alpha, want.work)
        assert st_got == st_want
        for a, b in ((dcs_got, dcs_want), (got.u, want.u), (got.v, want.v), (got.alpha, want.alpha)):
            assert a.tobytes() == b.tobytes(), (trial, a, b)
