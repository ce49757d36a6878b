"""Generic backstepping controller for m-triangular systems (ISIS-11-104 Sec. V; docs/theory.md §2.3).

An m-triangular system is a list of chains j = 1..m; chain j has levels i = 1..n_j
with states x_(j,i) ∈ R^{n_(j,i)}:

    ẋ_(j,i)   = f_(j,i)(x) + g_(j,i)(x) x_(j,i+1),     i < n_j
    ẋ_(j,n_j) = f_(j,n_j)(x) + g_(j,n_j)(x) u_j,

with every g_(j,i) of full row rank (its right inverse is used).  The controller
is written once here, for any such list of chains.  Per chain, with filtered
references x_(j,1),c = ẋ_(j,1),c = 0 and x_(j,i+1),c = q1_(j,i):

    x̃ = x − x_c,   v_(j,i) = x̃_(j,i) − ξ_(j,i)   (ξ_(j,n_j) ≡ 0)
    α_(j,1) = g⁻¹[ẋ_c − k x̃ − f + ū_(j,1)]
    α_(j,i) = g⁻¹[ẋ_c − k x̃ − f − g_(j,i−1)ᵀ v_(j,i−1)],      u_j = α_(j,n_j)
    q̇1 = q2,   q̇2 = a[S^R(b[S^M(α_(j,i)) − q1]) − q2]           (Fig. 1)
    ξ̇_(j,i) = g_(j,i)[(x_(j,i+1),c − α_(j,i)) + ξ_(j,i+1)] − k_(j,i) ξ_(j,i)

Lemma 1: V = ½vᵀv satisfies V̇ ≤ −ε_b v̄ᵀv̄ + v̄ᵀū with v̄ = [v_(1,1); …; v_(m,1)]
and ε_b = λ_min(diag k_(j,1)): the map ū → v̄ (ū the "virtual desired setpoint")
is strictly output passive.

Implementation
--------------
:class:`ChainSystem` describes the structure (widths, gains, filters) and packs it
into flat arrays (:class:`Layout`).  :func:`controller_eval` is a numba kernel
that evaluates the whole controller (α, u, v, filter and ξ derivatives) for one
state without allocating; the plant's f and g come from a caller-supplied kernel
``fg(x, params, f, g)`` filling flat buffers laid out by :class:`Layout`.
:func:`simulate_triangular` closes the loop on a plant that *is* the triangular
model (used to check Lemma 1 on random systems); ``wavehil.vehicle.quadrotor`` closes it
on the physical quadrotor.

The kernels that run per integration step never allocate, so they are compiled
without numba's reference counting (``_nrt=False``): with it, every call
incremented and decremented the count of every array argument atomically, which
was about 40 % of a step's time.  A kernel that needs to allocate (like
:func:`_simulate_triangular`) keeps it; an allocation in a ``_nrt=False`` kernel
fails to compile rather than leak.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wavehil.shared.kernels import njit as njit  # numba's njit, lazy (re-exported to quadrotor.py)

from .params import FilterParams

F64 = NDArray[np.float64]  # the kernels' float arrays
I64 = NDArray[np.int64]  # the layout table
# a plant's numba kernel fg(x, params, f, g): fills the flat f_(j,i)(x) and g_(j,i)(x) in place
FgKernel = Callable[[F64, F64, F64, F64], None]


# Layout columns (one row per level, levels of a chain consecutive, chains in order)
W, WN, XO, GO, KO, QO, XIO, AO, FIRST, LAST, UBO, UO, LIMO, CHAIN = range(14)
N_LAYOUT = 14

SINGULAR = 1  # controller_eval status: a g_(j,i) had no right inverse
# The layout's offsets and widths are far below 2^30 (ChainSystem checks).  The kernels read them
# masked with this: the compiler then knows every index built from them is non-negative and drops
# numba's negative-index wrap-around (a compare and an add per array access, ~20 % of the block).
# A -1 entry (no such offset at this level) is never used as an index, masked or not.
OFFSET_MASK = 0x3FFFFFFF


@dataclass(frozen=True)
class ChainSpec:
    """One chain j of an m-triangular system.

    Parameters
    ----------
    widths : sequence of int
        n_(j,1), …, n_(j,n_j), m_j: state widths per level then the input width
        (length n_j + 1, non-decreasing as required for full row rank g).
    gains : sequence of float or (w, w) array
        k_(j,i) for i = 1..n_j: positive scalars (× I) or symmetric positive
        definite matrices.
    filters : sequence of FilterParams
        Command filters for i = 1..n_j − 1; filter i produces x_(j,i+1),c, so its
        width is n_(j,i+1).
    """

    widths: tuple[int, ...]
    gains: tuple[ArrayLike, ...]
    filters: tuple[FilterParams, ...]

    def __post_init__(self) -> None:
        n = len(self.widths) - 1
        if n < 1:
            raise ValueError("a chain needs at least one level and an input width")
        if any(int(w) != w or w < 1 for w in self.widths):
            raise ValueError(f"widths must be positive integers, got {self.widths}")
        for a, b in zip(self.widths[:-1], self.widths[1:], strict=True):
            if b < a:
                raise ValueError(f"widths must not shrink along a chain (full row rank g), got {self.widths}")
        if len(self.gains) != n:
            raise ValueError(f"chain with {n} levels needs {n} gains, got {len(self.gains)}")
        if len(self.filters) != n - 1:
            raise ValueError(f"chain with {n} levels needs {n - 1} command filters, got {len(self.filters)}")
        for i, flt in enumerate(self.filters):
            if flt.width != self.widths[i + 1]:
                raise ValueError(f"filter {i + 1} has width {flt.width}, level {i + 2} has width {self.widths[i + 1]}")
        for i, k in enumerate(self.gains):
            _gain_matrix(k, self.widths[i])

    @property
    def levels(self) -> int:
        return len(self.widths) - 1


def _gain_matrix(k: ArrayLike, w: int) -> F64:
    mat = np.asarray(k, dtype=float)
    if mat.ndim == 0:
        mat = float(mat) * np.eye(w)
    if mat.shape != (w, w) or not np.all(np.isfinite(mat)):
        raise ValueError(f"gain must be a positive scalar or a finite {w}x{w} matrix, got {k!r}")
    if not np.allclose(mat, mat.T):
        raise ValueError("gain matrices k_(j,i) must be symmetric")
    if np.linalg.eigvalsh(mat).min() <= 0:
        raise ValueError(f"gain matrices k_(j,i) must be positive definite, got eigenvalues {np.linalg.eigvalsh(mat)}")
    return mat


@dataclass(frozen=True)
class Layout:
    """Flat-array packing of a :class:`ChainSystem` for the numba kernels."""

    table: I64  # int64 (levels, N_LAYOUT)
    gains: F64  # flat k matrices
    filter_a: F64  # a = 2ζω_n per level (0 for last levels)
    filter_b: F64  # b = ω_n/(2ζ)
    mag_lo: F64
    mag_hi: F64
    rate_lo: F64
    rate_hi: F64
    n_state: int  # total width of x
    n_ctrl: int  # controller state: q1, q2 per filter, ξ per non-last level
    n_g: int  # flat size of all g matrices
    n_alpha: int
    n_input: int  # total width of u = (u_1, …, u_m)
    n_bar: int  # width of ū and v̄
    max_width: int
    epsilon_b: float  # λ_min(diag k_(j,1))

    def buffers(self) -> Workspace:
        return Workspace(
            f=np.zeros(self.n_state),
            g=np.zeros(self.n_g),
            v=np.zeros(self.n_state),
            alpha=np.zeros(self.n_alpha),
            u=np.zeros(self.n_input),
            work=np.zeros(4 * self.max_width * self.max_width + 4 * self.max_width),
        )


@dataclass
class Workspace:
    """Scratch buffers so the kernels never allocate in the inner loop."""

    f: F64
    g: F64
    v: F64
    alpha: F64
    u: F64
    work: F64


class ChainSystem:
    """Structure of an m-triangular system plus its controller design.

    Parameters
    ----------
    chains : sequence of ChainSpec
    """

    def __init__(self, chains: Sequence[ChainSpec]):
        if not chains:
            raise ValueError("an m-triangular system needs at least one chain")
        self.chains = tuple(chains)
        rows: list[list[int]] = []
        kflat: list[float] = []
        fa: list[float] = []
        fb: list[float] = []
        mlo: list[float] = []
        mhi: list[float] = []
        growth: list[float] = []
        windup: list[float] = []
        rlo: list[float] = []
        rhi: list[float] = []
        xo = go = ko = qo = ao = ubo = uo = limo = 0
        first_gains: list[float] = []
        for j, chain in enumerate(self.chains):
            n = chain.levels
            for i in range(n):
                w, wn = chain.widths[i], chain.widths[i + 1]
                last = i == n - 1
                kmat = _gain_matrix(chain.gains[i], w)
                if i == 0:
                    first_gains.append(np.linalg.eigvalsh(kmat).min())
                row = [0] * N_LAYOUT
                row[W], row[WN], row[XO], row[GO], row[KO] = w, wn, xo, go, ko
                row[AO], row[FIRST], row[LAST], row[CHAIN] = ao, int(i == 0), int(last), j
                row[UBO] = ubo if i == 0 else -1
                row[UO] = uo if last else -1
                if last:
                    row[QO] = row[XIO] = row[LIMO] = -1
                    fa.append(0.0)
                    fb.append(0.0)
                else:
                    flt = chain.filters[i]
                    row[QO] = qo
                    qo += 2 * wn
                    row[LIMO] = limo
                    limo += wn
                    fa.append(2 * flt.zeta * flt.omega_n)
                    fb.append(flt.omega_n / (2 * flt.zeta))
                    mlo.extend(lo for lo, _ in flt.magnitude)
                    mhi.extend(hi for _, hi in flt.magnitude)
                    growth.extend(flt.growth if flt.growth is not None else (0.0,) * flt.width)
                    windup.extend((1.0 if flt.anti_windup else 0.0,) * flt.width)
                    rlo.extend(lo for lo, _ in flt.rate)
                    rhi.extend(hi for _, hi in flt.rate)
                rows.append(row)
                kflat.extend(kmat.ravel())
                if i == 0:
                    ubo += w
                if last:
                    uo += wn
                xo += w
                go += w * wn
                ko += w * w
                ao += wn
        # ξ offsets follow all filter states
        xio = qo
        for row in rows:
            if not row[LAST]:
                row[XIO] = xio
                xio += row[W]
        widths = [r[W] for r in rows] + [r[WN] for r in rows]
        if max(max(r) for r in rows) > OFFSET_MASK:
            raise ValueError("the chain system is too large for the kernels' offsets (2^30 floats)")
        self.layout = Layout(
            table=np.array(rows, dtype=np.int64),
            gains=np.array(kflat, dtype=np.float64),
            filter_a=np.array(fa),
            filter_b=np.array(fb),
            mag_lo=np.array(mlo, dtype=np.float64),
            # the upper bounds, then (when any is non-zero) the bounds' growth with |v_(j,1)| (§2.6)
            mag_hi=np.array(mhi + (growth if any(growth) else []), dtype=np.float64),
            # the lower rate bounds, then (when any filter has it) the ξ anti-windup switch (§2.6)
            rate_lo=np.array(rlo + (windup if any(windup) else []), dtype=np.float64),
            rate_hi=np.array(rhi, dtype=np.float64),
            n_state=xo,
            n_ctrl=xio,
            n_g=go,
            n_alpha=ao,
            n_input=uo,
            n_bar=ubo,
            max_width=max(widths),
            epsilon_b=float(min(first_gains)),
        )

    @property
    def epsilon_b(self) -> float:
        """ε_b = λ_min(diag k_(j,1)) of Lemma 1."""
        return self.layout.epsilon_b

    def level_slice(self, chain: int, level: int) -> slice:
        """Slice of x (and of v) holding x_(chain+1, level+1) (0-based arguments)."""
        for row in self.layout.table:
            if row[CHAIN] == chain:
                if level == 0:
                    return slice(int(row[XO]), int(row[XO] + row[W]))
                level -= 1
        raise IndexError("no such level")

    def filter_slices(self, chain: int, level: int) -> tuple[slice, slice]:
        """Slices of the controller state holding (q1, q2) of filter (chain, level), 0-based."""
        rows = [r for r in self.layout.table if r[CHAIN] == chain]
        row = rows[level]
        if row[LAST]:
            raise IndexError("the last level has no command filter")
        qo, wn = int(row[QO]), int(row[WN])
        return slice(qo, qo + wn), slice(qo + wn, qo + 2 * wn)

    def xi_slice(self, chain: int, level: int) -> slice:
        rows = [r for r in self.layout.table if r[CHAIN] == chain]
        row = rows[level]
        if row[LAST]:
            raise IndexError("ξ_(j,n_j) ≡ 0 has no state")
        return slice(int(row[XIO]), int(row[XIO] + row[W]))


# ----------------------------------------------------------------------------- kernels


@njit(cache=True, error_model="numpy", _nrt=False)
def _solve_inplace(m: F64, n: int) -> bool:
    """Solve a y = b by Gaussian elimination with partial pivoting, a and b packed in ``m``.

    ``a`` (n × n) is ``m[r * n + c]``, ``b`` is ``m[n * n + r]`` (flat rather than a 2-D view:
    building the view was a tenth of the controller's time).  Overwrites ``a`` and leaves y in
    ``b``.  Returns False if a pivot is (numerically) zero.
    """
    bo = n * n
    scale = 0.0
    for r in range(n):
        for c in range(n):
            if abs(m[r * n + c]) > scale:
                scale = abs(m[r * n + c])
    if scale == 0.0 or not np.isfinite(scale):
        return False
    tol = 1e-12 * scale
    for col in range(n):
        piv = col
        best = abs(m[col * n + col])
        for r in range(col + 1, n):
            if abs(m[r * n + col]) > best:
                best = abs(m[r * n + col])
                piv = r
        if best <= tol:
            return False
        if piv != col:
            for c in range(n):
                tmp = m[col * n + c]
                m[col * n + c] = m[piv * n + c]
                m[piv * n + c] = tmp
            tmp = m[bo + col]
            m[bo + col] = m[bo + piv]
            m[bo + piv] = tmp
        for r in range(col + 1, n):
            fac = m[r * n + col] / m[col * n + col]
            if fac != 0.0:
                for c in range(col, n):
                    m[r * n + c] -= fac * m[col * n + c]
                m[bo + r] -= fac * m[bo + col]
    for r in range(n - 1, -1, -1):
        acc = m[bo + r]
        for c in range(r + 1, n):
            acc -= m[r * n + c] * m[bo + c]
        m[bo + r] = acc / m[r * n + r]
    return True


@njit(cache=True, error_model="numpy", _nrt=False)
def _solve2_values(
    a00: float, a01: float, a10: float, a11: float, b0: float, b1: float
) -> tuple[bool, float, float, float, float, float, float]:
    """:func:`_solve_inplace` for n = 2 written out on scalars: the same comparisons and operations in
    the same order (so the same bits), without the loops over a run-time n and without the
    divisions whose result is known (a zero factor, a division by 1).  Returns (ok, the eliminated
    a00, a01, a10, a11, y0, y1); on failure the values are meaningless."""
    scale = 0.0
    if abs(a00) > scale:
        scale = abs(a00)
    if abs(a01) > scale:
        scale = abs(a01)
    if abs(a10) > scale:
        scale = abs(a10)
    if abs(a11) > scale:
        scale = abs(a11)
    if scale == 0.0 or not np.isfinite(scale):
        return False, a00, a01, a10, a11, b0, b1
    tol = 1e-12 * scale
    if abs(a10) > abs(a00):
        if abs(a10) <= tol:
            return False, a00, a01, a10, a11, b0, b1
        a00, a10 = a10, a00
        a01, a11 = a11, a01
        b0, b1 = b1, b0
    elif abs(a00) <= tol:
        return False, a00, a01, a10, a11, b0, b1
    # the divisions are the solve's latency, so the ones whose result is known are not made: with
    # a10 = 0 the factor is ±0 and the elimination is skipped anyway; x / 1 = x exactly (IEEE)
    if a10 != 0.0:
        fac = a10 / a00
        if fac != 0.0:
            a10 -= fac * a00
            a11 -= fac * a01
            b1 -= fac * b0
    if abs(a11) <= tol:
        return False, a00, a01, a10, a11, b0, b1
    if a11 != 1.0:
        b1 = b1 / a11
    b0 = b0 - a01 * b1
    if a00 != 1.0:
        b0 = b0 / a00
    return True, a00, a01, a10, a11, b0, b1


@njit(cache=True, error_model="numpy", _nrt=False)
def _solve2(m: F64) -> bool:
    """:func:`_solve_inplace` for n = 2 (:func:`_solve2_values` on ``m``): the same comparisons and
    operations in the same order (so the same bits).  Chain 1 of the quadrotor is five 2 × 2
    levels, solved four times per RK4 step."""
    ok, a00, a01, a10, a11, b0, b1 = _solve2_values(m[0], m[1], m[2], m[3], m[4], m[5])
    if not ok:
        return False
    m[0] = a00
    m[1] = a01
    m[2] = a10
    m[3] = a11
    m[4] = b0
    m[5] = b1
    return True


@njit(cache=True, error_model="numpy", _nrt=False)
def _right_inverse_apply(g: F64, go: int, w: int, wn: int, rhs: F64, out: F64, ao: int, work: F64) -> bool:
    """out[ao:ao+wn] = g⁺ rhs with g (w × wn) of full row rank, g⁺ = gᵀ(ggᵀ)⁻¹.

    For square g this is g⁻¹.  Returns False when g is singular.  ``work`` holds the
    system solved (see :func:`_solve_inplace`).
    """
    if w == 1 and wn == 1:
        d = g[go]
        if d == 0.0 or not np.isfinite(d) or abs(d) < 1e-300:
            return False
        out[ao] = rhs[0] / d
        return True
    bo = w * w
    if w == wn:
        for r in range(w):
            work[bo + r] = rhs[r]
            for c in range(w):
                work[r * w + c] = g[go + r * wn + c]
        if not (_solve2(work) if w == 2 else _solve_inplace(work, w)):
            return False
        for r in range(w):
            out[ao + r] = work[bo + r]
        return True
    for r in range(w):
        work[bo + r] = rhs[r]
        for c in range(w):
            acc = 0.0
            for k in range(wn):
                acc += g[go + r * wn + k] * g[go + c * wn + k]
            work[r * w + c] = acc
    if not _solve_inplace(work, w):
        return False
    for k in range(wn):
        acc = 0.0
        for r in range(w):
            acc += g[go + r * wn + k] * work[bo + r]
        out[ao + k] = acc
    return True


@njit(cache=True, error_model="numpy", _nrt=False)
def command_filter_accel(
    q1: float,
    q2: float,
    alpha: float,
    a: float,
    b: float,
    mag_lo: float,
    mag_hi: float,
    rate_lo: float,
    rate_hi: float,
) -> float:
    """q̇2 of the Fig. 1 command filter for one component (q̇1 = q2).

    q̇2 = a[S^R(b[S^M(α) − q1]) − q2] with S^M, S^R clamps to [mag_lo, mag_hi]
    and [rate_lo, rate_hi]; a = 2ζω_n, b = ω_n/(2ζ) so that, unsaturated, the
    filter is ω_n²/(s² + 2ζω_n s + ω_n²) from α to q1.
    """
    if alpha < mag_lo:
        alpha = mag_lo
    elif alpha > mag_hi:
        alpha = mag_hi
    rate = b * (alpha - q1)
    if rate < rate_lo:
        rate = rate_lo
    elif rate > rate_hi:
        rate = rate_hi
    return a * (rate - q2)


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _filter_xi_level(
    l: int,
    table: I64,
    kmat: F64,
    fa: F64,
    fb: F64,
    mlo: F64,
    mhi: F64,
    rlo: F64,
    rhi: F64,
    g: F64,
    cs: F64,
    alpha: F64,
    lam: float,
    widen: float,
    dcs: F64,
) -> None:
    """Level l's (not a last one) command-filter derivatives q̇1 = q2, q̇2 (Fig. 1) and ξ̇ into ``dcs``,
    from its α and the state; λ the anti-windup's scale, ``widen`` its chain's |v_(j,1)| (§2.6)."""
    nm = mlo.shape[0] & OFFSET_MASK
    w = table[l, W] & OFFSET_MASK
    wn = table[l, WN] & OFFSET_MASK
    qo = table[l, QO] & OFFSET_MASK
    lo = table[l, LIMO] & OFFSET_MASK
    ao = table[l, AO] & OFFSET_MASK
    a = fa[l]
    b = fb[l]
    if wn == 2:
        q10 = cs[qo]
        q11 = cs[qo + 1]
        q20 = cs[qo + 2]
        q21 = cs[qo + 3]
        grow0 = widen * mhi[nm + lo] if widen > 0.0 else 0.0
        grow1 = widen * mhi[nm + lo + 1] if widen > 0.0 else 0.0
        dcs[qo] = q20
        dcs[qo + 1] = q21
        dcs[qo + 2] = command_filter_accel(
            q10, q20, alpha[ao], a, b, mlo[lo] - grow0, mhi[lo] + grow0, rlo[lo], rhi[lo]
        )
        dcs[qo + 3] = command_filter_accel(
            q11, q21, alpha[ao + 1], a, b, mlo[lo + 1] - grow1, mhi[lo + 1] + grow1, rlo[lo + 1], rhi[lo + 1]
        )
    else:
        for k in range(wn):
            grow = widen * mhi[nm + lo + k] if widen > 0.0 else 0.0
            dcs[qo + k] = cs[qo + wn + k]
            dcs[qo + wn + k] = command_filter_accel(
                cs[qo + k],
                cs[qo + wn + k],
                alpha[ao + k],
                a,
                b,
                mlo[lo + k] - grow,
                mhi[lo + k] + grow,
                rlo[lo + k],
                rhi[lo + k],
            )
    # ξ̇ = g[(x_c,next − α) + ξ_next] − k ξ
    nxt_last = table[l + 1, LAST] == 1
    nxio = table[l + 1, XIO] & OFFSET_MASK
    xio = table[l, XIO] & OFFSET_MASK
    go = table[l, GO] & OFFSET_MASK
    ko = table[l, KO] & OFFSET_MASK
    if w == 1 and wn == 1:
        d0 = cs[qo] - alpha[ao]
        if not nxt_last:
            d0 += cs[nxio]
        if lam > 0.0 and rlo[nm + lo] != 0.0:
            grow = widen * mhi[nm + lo] if widen > 0.0 else 0.0
            d0 -= lam * _clipped(alpha[ao], mlo[lo] - grow, mhi[lo] + grow)
        acc0 = 0.0
        acc0 += g[go] * d0
        acc0 -= kmat[ko] * cs[xio]
        dcs[xio] = acc0
    elif w == 2 and wn == 2:
        d0 = cs[qo] - alpha[ao]
        d1 = cs[qo + 1] - alpha[ao + 1]
        if not nxt_last:
            d0 += cs[nxio]
            d1 += cs[nxio + 1]
        if lam > 0.0:
            if rlo[nm + lo] != 0.0:
                grow = widen * mhi[nm + lo] if widen > 0.0 else 0.0
                d0 -= lam * _clipped(alpha[ao], mlo[lo] - grow, mhi[lo] + grow)
            if rlo[nm + lo + 1] != 0.0:
                grow = widen * mhi[nm + lo + 1] if widen > 0.0 else 0.0
                d1 -= lam * _clipped(alpha[ao + 1], mlo[lo + 1] - grow, mhi[lo + 1] + grow)
        xi0 = cs[xio]
        xi1 = cs[xio + 1]
        acc0 = 0.0
        acc0 += g[go] * d0
        acc0 += g[go + 1] * d1
        acc0 -= kmat[ko] * xi0
        acc0 -= kmat[ko + 1] * xi1
        acc1 = 0.0
        acc1 += g[go + 2] * d0
        acc1 += g[go + 3] * d1
        acc1 -= kmat[ko + 2] * xi0
        acc1 -= kmat[ko + 3] * xi1
        dcs[xio] = acc0
        dcs[xio + 1] = acc1
    else:
        for r in range(w):
            acc = 0.0
            for k in range(wn):
                d = cs[qo + k] - alpha[ao + k]
                if not nxt_last:
                    d += cs[nxio + k]
                if lam > 0.0 and rlo[nm + lo + k] != 0.0:
                    grow = widen * mhi[nm + lo + k] if widen > 0.0 else 0.0
                    d -= lam * _clipped(alpha[ao + k], mlo[lo + k] - grow, mhi[lo + k] + grow)
                acc += g[go + r * wn + k] * d
            for c in range(w):
                acc -= kmat[ko + r * w + c] * cs[xio + c]
            dcs[xio + r] = acc


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def controller_eval(
    x: F64,
    f: F64,
    g: F64,
    cs: F64,
    ubar: F64,
    table: I64,
    kmat: F64,
    fa: F64,
    fb: F64,
    mlo: F64,
    mhi: F64,
    rlo: F64,
    rhi: F64,
    dcs: F64,
    u: F64,
    v: F64,
    alpha: F64,
    work: F64,
) -> int:
    """Evaluate the Section V controller at one instant.

    Parameters
    ----------
    x : (n_state,) triangular state;  f, g : flat f_(j,i), g_(j,i) (from the plant's fg kernel)
    cs : (n_ctrl,) controller state [q1, q2 per filter ..., ξ per level ...]
    ubar : (n_bar,) ū, the virtual desired setpoint
    table, kmat, fa, fb, mlo, mhi, rlo, rhi : :class:`Layout` arrays

    Outputs (written in place)
    --------------------------
    dcs : controller-state derivative;  u : actuator input (u_1, …, u_m);
    v : augmented outputs v_(j,i) laid out like x;  alpha : virtual controls.

    Returns
    -------
    int
        0, or SINGULAR if some g_(j,i) had no right inverse (u is then left 0).

    Levels of width 1 → 1 and 2 → 2 (all of the quadrotor's) are written out with scalars: the
    same operations in the same order as the generic loops (so the same bits), without loops over
    run-time widths and with every table entry read once per level, not once per use.
    """
    nlev = table.shape[0]
    # the generic levels' rhs lives in ``work`` after the widest level's system (its width found on
    # the first generic level: the quadrotor's levels, all 1 → 1 or 2 → 2, never need it)
    mw = -1
    rhs = work[0:0]
    nm = mlo.shape[0] & OFFSET_MASK
    status = 0
    # without the ξ anti-windup (no switch after the rate bounds) λ = 0 and each level's filter and ξ
    # derivatives follow its α in the same pass; with it λ needs every level's α and v first
    fused = rlo.shape[0] <= nm
    growing = mhi.shape[0] > nm
    widen = 0.0
    # previous level's offsets (unused on a chain's first level)
    pqo = 0
    pwn = 0
    pgo = 0
    pw = 0
    pxo = 0
    for l in range(nlev):
        w = table[l, W] & OFFSET_MASK
        wn = table[l, WN] & OFFSET_MASK
        xo = table[l, XO] & OFFSET_MASK
        ko = table[l, KO] & OFFSET_MASK
        go = table[l, GO] & OFFSET_MASK
        ao = table[l, AO] & OFFSET_MASK
        first = table[l, FIRST] == 1
        last = table[l, LAST] == 1
        xio = table[l, XIO] & OFFSET_MASK
        ubo = table[l, UBO] & OFFSET_MASK
        if not first:
            pqo = table[l - 1, QO] & OFFSET_MASK
            pwn = table[l - 1, WN] & OFFSET_MASK
            pgo = table[l - 1, GO] & OFFSET_MASK
            pw = table[l - 1, W] & OFFSET_MASK
            pxo = table[l - 1, XO] & OFFSET_MASK
        if w == 1 and wn == 1:
            # x̃, v, rhs = ẋ_c − k x̃ − f (+ ū | − g_{i−1}ᵀ v_{i−1}), α = rhs / g
            xc0 = 0.0 if first else cs[pqo]
            xt0 = x[xo] - xc0
            xi0 = 0.0 if last else cs[xio]
            v[xo] = xt0 - xi0
            acc0 = -f[xo]
            if not first:
                acc0 += cs[pqo + pwn]
            acc0 -= kmat[ko] * xt0
            if first:
                acc0 += ubar[ubo]
            else:
                for k in range(pw):
                    acc0 -= g[pgo + k] * v[pxo + k]
            d = g[go]
            if d == 0.0 or not np.isfinite(d) or abs(d) < 1e-300:
                status = SINGULAR
                alpha[ao] = 0.0
            elif d == 1.0:  # x / 1 = x exactly: no division (g = 1 at every chain's first level here)
                alpha[ao] = acc0
            else:
                alpha[ao] = acc0 / d
        elif w == 2 and wn == 2:
            if first:
                xc0 = 0.0
                xc1 = 0.0
            else:
                xc0 = cs[pqo]
                xc1 = cs[pqo + 1]
            xt0 = x[xo] - xc0
            xt1 = x[xo + 1] - xc1
            if last:
                xi0 = 0.0
                xi1 = 0.0
            else:
                xi0 = cs[xio]
                xi1 = cs[xio + 1]
            v[xo] = xt0 - xi0
            v[xo + 1] = xt1 - xi1
            acc0 = -f[xo]
            acc1 = -f[xo + 1]
            if not first:
                acc0 += cs[pqo + pwn]
                acc1 += cs[pqo + pwn + 1]
            acc0 -= kmat[ko] * xt0
            acc0 -= kmat[ko + 1] * xt1
            acc1 -= kmat[ko + 2] * xt0
            acc1 -= kmat[ko + 3] * xt1
            if first:
                acc0 += ubar[ubo]
                acc1 += ubar[ubo + 1]
            else:
                for k in range(pw):
                    vk = v[pxo + k]
                    acc0 -= g[pgo + k * 2] * vk
                    acc1 -= g[pgo + k * 2 + 1] * vk
            ok, _, _, _, _, y0, y1 = _solve2_values(g[go], g[go + 1], g[go + 2], g[go + 3], acc0, acc1)
            if ok:
                alpha[ao] = y0
                alpha[ao + 1] = y1
            else:
                status = SINGULAR
                alpha[ao] = 0.0
                alpha[ao + 1] = 0.0
        else:
            if mw < 0:
                mw = 0
                for m in range(nlev):
                    if table[m, WN] > mw:
                        mw = table[m, WN]
                    if table[m, W] > mw:
                        mw = table[m, W]
                rhs = work[4 * mw * mw + mw : 4 * mw * mw + 2 * mw]
            # x̃ and v at this level
            for r in range(w):
                xc = 0.0
                if not first:
                    xc = cs[pqo + r]
                xt = x[xo + r] - xc
                xi = 0.0
                if not last:
                    xi = cs[xio + r]
                v[xo + r] = xt - xi
            # rhs = ẋ_c − k x̃ − f (+ ū | − g_{i−1}ᵀ v_{i−1})
            for r in range(w):
                acc = -f[xo + r]
                if not first:
                    acc += cs[pqo + pwn + r]
                for c in range(w):
                    xc = 0.0
                    if not first:
                        xc = cs[pqo + c]
                    acc -= kmat[ko + r * w + c] * (x[xo + c] - xc)
                if first:
                    acc += ubar[ubo + r]
                else:
                    for k in range(pw):
                        acc -= g[pgo + k * w + r] * v[pxo + k]
                rhs[r] = acc
            ok = _right_inverse_apply(g, go, w, wn, rhs, alpha, ao, work)
            if not ok:
                status = SINGULAR
                for k in range(wn):
                    alpha[ao + k] = 0.0
        if last:
            uo = table[l, UO] & OFFSET_MASK
            for k in range(wn):
                u[uo + k] = alpha[ao + k]
        if fused:
            # no anti-windup (λ = 0): level l's filter and ξ derivatives need only its own α, so they
            # follow it here rather than in a second pass over the table (the same operations)
            if growing and first:
                widen = _magnitude_widening(v, table, l)
            if not last:
                _filter_xi_level(l, table, kmat, fa, fb, mlo, mhi, rlo, rhi, g, cs, alpha, 0.0, widen, dcs)
    if not fused:
        # ξ anti-windup (docs/theory.md §2.6): the part of the ξ drive that S^M clipped off, scaled by
        # lam so that its storage cost Σ vᵀδ never exceeds the slack Σ_{i≥2} v_iᵀK_i v_i of Lemma 1
        slack = 0.0
        cost = 0.0
        for l in range(nlev):
            w = table[l, W]
            xo = table[l, XO]
            ko = table[l, KO]
            if table[l, FIRST] != 1:
                for r in range(w):
                    for c in range(w):
                        slack += v[xo + r] * kmat[ko + r * w + c] * v[xo + c]
            if table[l, LAST] != 1:
                cost += _xi_clip_cost(v, g, alpha, mlo, mhi, rlo, table, l)
        lam = 1.0
        if cost < 0.0:
            lam = max(0.0, slack) / -cost
            if lam > 1.0:
                lam = 1.0
        # filter and ξ derivatives; the S^M bounds' widening |v_(j,1)| once per chain, at its first level
        widen = 0.0
        for l in range(nlev):
            if growing and table[l, FIRST] == 1:
                widen = _magnitude_widening(v, table, l)
            if table[l, LAST] != 1:
                _filter_xi_level(l, table, kmat, fa, fb, mlo, mhi, rlo, rhi, g, cs, alpha, lam, widen, dcs)
    return status


@njit(cache=True, error_model="numpy", _nrt=False)
def _clipped(alpha: float, lo: float, hi: float) -> float:
    """S^M(α) − α: what the magnitude limit cut off (0 inside the bounds)."""
    if alpha < lo:
        return lo - alpha
    if alpha > hi:
        return hi - alpha
    return 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def _xi_clip_cost(v: F64, g: F64, alpha: F64, mlo: F64, mhi: F64, rlo: F64, table: I64, l: int) -> float:
    """Σ_r v_r δ_r at level l for δ = −g·(S^M(α) − α) over the components with the anti-windup on:
    the anti-windup's change of ξ̇ at λ = 1 (V̇ changes by −λ·this; docs/theory.md §2.6)."""
    w = table[l, W]
    wn = table[l, WN]
    xo = table[l, XO]
    go = table[l, GO]
    lo = table[l, LIMO]
    ao = table[l, AO]
    widen = _magnitude_widening(v, table, l) if mhi.shape[0] > mlo.shape[0] else 0.0
    acc = 0.0
    for r in range(w):
        dr = 0.0
        for k in range(wn):
            if rlo[mlo.shape[0] + lo + k] == 0.0:
                continue
            grow = widen * mhi[mlo.shape[0] + lo + k] if widen > 0.0 else 0.0
            dr -= g[go + r * wn + k] * _clipped(alpha[ao + k], mlo[lo + k] - grow, mhi[lo + k] + grow)
        acc += v[xo + r] * dr
    return acc


@njit(cache=True, error_model="numpy", _nrt=False)
def _magnitude_widening(v: F64, table: I64, level: int) -> float:
    """|v_(j,1)| of the chain that ``level`` belongs to: the S^M bounds grow by this times their
    growth coefficients, covering the references' steady-state offsets (docs/theory.md §2.6)."""
    first = level
    while table[first, FIRST] != 1:
        first -= 1
    xo = table[first, XO] & OFFSET_MASK
    acc = 0.0
    for r in range(table[first, W] & OFFSET_MASK):
        acc += v[xo + r] * v[xo + r]
    return float(np.sqrt(acc))


@njit(cache=True, error_model="numpy", _nrt=False)
def storage_value(v: F64) -> float:
    """V = ½vᵀv, the storage function of Lemma 1."""
    s = 0.0
    for k in range(v.shape[0]):
        s += v[k] * v[k]
    return 0.5 * s


@njit(cache=True, error_model="numpy", _nrt=False)
def supply_rate(v: F64, ubar: F64, table: I64, epsilon_b: float) -> float:
    """v̄ᵀū − ε_b v̄ᵀv̄, the right-hand side of Lemma 1."""
    s = 0.0
    for l in range(table.shape[0]):
        if table[l, FIRST] == 1:
            xo = table[l, XO] & OFFSET_MASK
            uo = table[l, UBO] & OFFSET_MASK
            for r in range(table[l, W] & OFFSET_MASK):
                vb = v[xo + r]
                s += vb * ubar[uo + r] - epsilon_b * vb * vb
    return s


@njit(cache=True, error_model="numpy")
def _triangular_rhs(
    z: F64,
    ubar: F64,
    fg: FgKernel,
    fg_params: F64,
    table: I64,
    kmat: F64,
    fa: F64,
    fb: F64,
    mlo: F64,
    mhi: F64,
    rlo: F64,
    rhi: F64,
    epsilon_b: float,
    nx: int,
    nc: int,
    f: F64,
    g: F64,
    v: F64,
    alpha: F64,
    u: F64,
    work: F64,
    dz: F64,
) -> int:
    """Closed loop of the controller with a plant that *is* the triangular model.

    z = [x (nx), controller state (nc), ∫ supply].  Returns the controller status.
    """
    x = z[:nx]
    cs = z[nx : nx + nc]
    fg(x, fg_params, f, g)
    status = controller_eval(
        x, f, g, cs, ubar, table, kmat, fa, fb, mlo, mhi, rlo, rhi, dz[nx : nx + nc], u, v, alpha, work
    )
    for l in range(table.shape[0]):
        w = table[l, W]
        wn = table[l, WN]
        xo = table[l, XO]
        go = table[l, GO]
        last = table[l, LAST] == 1
        for r in range(w):
            acc = f[xo + r]
            for k in range(wn):
                if last:
                    acc += g[go + r * wn + k] * u[table[l, UO] + k]
                else:
                    acc += g[go + r * wn + k] * x[xo + w + k]
            dz[xo + r] = acc
    dz[nx + nc] = supply_rate(v, ubar, table, epsilon_b)
    return status


@njit(cache=True, error_model="numpy")
def _simulate_triangular(
    z0: F64,
    ubar_seq: F64,
    h: float,
    fg: FgKernel,
    fg_params: F64,
    table: I64,
    kmat: F64,
    fa: F64,
    fb: F64,
    mlo: F64,
    mhi: F64,
    rlo: F64,
    rhi: F64,
    epsilon_b: float,
    nx: int,
    nc: int,
    f: F64,
    g: F64,
    v: F64,
    alpha: F64,
    u: F64,
    work: F64,
) -> tuple[F64, F64, int]:
    """RK4 with ū held per step; returns (trajectory of z, V per step, status)."""
    nsteps = ubar_seq.shape[0]
    nz = z0.shape[0]
    traj = np.empty((nsteps + 1, nz))
    storage = np.empty(nsteps + 1)
    traj[0] = z0
    z = z0.copy()
    k1 = np.empty(nz)
    k2 = np.empty(nz)
    k3 = np.empty(nz)
    k4 = np.empty(nz)
    tmp = np.empty(nz)
    # V at t = 0
    fg(z[:nx], fg_params, f, g)
    controller_eval(
        z[:nx],
        f,
        g,
        z[nx : nx + nc],
        ubar_seq[0],
        table,
        kmat,
        fa,
        fb,
        mlo,
        mhi,
        rlo,
        rhi,
        k1[nx : nx + nc],
        u,
        v,
        alpha,
        work,
    )
    storage[0] = storage_value(v)
    status = 0
    for n in range(nsteps):
        ub = ubar_seq[n]
        status |= _triangular_rhs(
            z,
            ub,
            fg,
            fg_params,
            table,
            kmat,
            fa,
            fb,
            mlo,
            mhi,
            rlo,
            rhi,
            epsilon_b,
            nx,
            nc,
            f,
            g,
            v,
            alpha,
            u,
            work,
            k1,
        )
        for k in range(nz):
            tmp[k] = z[k] + 0.5 * h * k1[k]
        status |= _triangular_rhs(
            tmp,
            ub,
            fg,
            fg_params,
            table,
            kmat,
            fa,
            fb,
            mlo,
            mhi,
            rlo,
            rhi,
            epsilon_b,
            nx,
            nc,
            f,
            g,
            v,
            alpha,
            u,
            work,
            k2,
        )
        for k in range(nz):
            tmp[k] = z[k] + 0.5 * h * k2[k]
        status |= _triangular_rhs(
            tmp,
            ub,
            fg,
            fg_params,
            table,
            kmat,
            fa,
            fb,
            mlo,
            mhi,
            rlo,
            rhi,
            epsilon_b,
            nx,
            nc,
            f,
            g,
            v,
            alpha,
            u,
            work,
            k3,
        )
        for k in range(nz):
            tmp[k] = z[k] + h * k3[k]
        status |= _triangular_rhs(
            tmp,
            ub,
            fg,
            fg_params,
            table,
            kmat,
            fa,
            fb,
            mlo,
            mhi,
            rlo,
            rhi,
            epsilon_b,
            nx,
            nc,
            f,
            g,
            v,
            alpha,
            u,
            work,
            k4,
        )
        for k in range(nz):
            z[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
        traj[n + 1] = z
        # storage at the new state (the supply integral needs V(t) − V(0))
        fg(z[:nx], fg_params, f, g)
        controller_eval(
            z[:nx],
            f,
            g,
            z[nx : nx + nc],
            ub,
            table,
            kmat,
            fa,
            fb,
            mlo,
            mhi,
            rlo,
            rhi,
            tmp[nx : nx + nc],
            u,
            v,
            alpha,
            work,
        )
        storage[n + 1] = storage_value(v)
    return traj, storage, status


def simulate_triangular(
    system: ChainSystem,
    fg: FgKernel,
    fg_params: ArrayLike,
    x0: ArrayLike,
    ctrl0: ArrayLike,
    ubar_seq: ArrayLike,
    step_s: float,
) -> tuple[F64, F64, bool]:
    """Integrate the controller in closed loop with its own triangular model.

    Parameters
    ----------
    system : ChainSystem
    fg : numba kernel ``fg(x, params, f, g)`` filling f_(j,i)(x) and g_(j,i)(x)
    fg_params : float64 array passed to ``fg``
    x0, ctrl0 : initial plant and controller state
    ubar_seq : (steps, n_bar) ū held over each step
    step_s : RK4 step

    Returns
    -------
    traj : (steps+1, nx + nc + 1) states; the last column is ∫(v̄ᵀū − ε_b v̄ᵀv̄) dt
    storage : (steps+1,) V = ½vᵀv
    singular : bool
    """
    lay = system.layout
    buf = lay.buffers()
    z0 = np.concatenate([np.asarray(x0, float), np.asarray(ctrl0, float), [0.0]])
    if z0.shape[0] != lay.n_state + lay.n_ctrl + 1:
        raise ValueError("x0/ctrl0 have the wrong size for this system")
    ubar_seq = np.ascontiguousarray(ubar_seq, dtype=np.float64)
    traj, storage, status = _simulate_triangular(
        z0,
        ubar_seq,
        float(step_s),
        fg,
        np.asarray(fg_params, dtype=np.float64),
        lay.table,
        lay.gains,
        lay.filter_a,
        lay.filter_b,
        lay.mag_lo,
        lay.mag_hi,
        lay.rate_lo,
        lay.rate_hi,
        lay.epsilon_b,
        lay.n_state,
        lay.n_ctrl,
        buf.f,
        buf.g,
        buf.v,
        buf.alpha,
        buf.u,
        buf.work,
    )
    return traj, storage, bool(status & SINGULAR)
