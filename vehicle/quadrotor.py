"""The quadrotor plant (Section VII) and its 3-triangular realisation (Section VIII).

Physical state (16 floats, NED inertial frame, body frame x forward / z down)::

    s = [ζ_N, ζ_E, ζ_D,  v_N, v_E, v_D,  φ, θ, ψ,  p, q, r,  T_1, T_2, T_3, T_4]

Equations (8)–(15): ζ̇ = v_I; m v̇_I = m g e_D − T Rᵀ(η) e_z with R of (11);
I_b ω̇ = −ω × I_b ω + Γ (9); η̇ = J(η) ω with J of (12); the "+"-frame mixing (14)
maps rotor thrusts to (γ_x, γ_y, γ_z, T); each rotor follows T_i = T_id/(τs + 1)
(15) with T_id clipped to [0, T_max].

The triangular coordinates (Section VIII) are

    chain 1: (ζ_N, ζ_E) → (v_N, v_E) → (φ, θ) → (p, q) → (γ_x, γ_y) → u_1 = (γ_xd, γ_yd)
    chain 2: ζ_D → v_D → T → u_2 = T_d
    chain 3: ψ → r → γ_z → u_3 = γ_zd

Two variants of f, g (:class:`ModelVariant`): ``paper`` uses the printed small-angle
forms of (v̇_N, v̇_E) and ψ̇ ≈ qφ + r; ``exact`` moves the neglected terms into f, so
the design model equals the plant and Lemma 1 holds for the real plant up to rotor
saturation.  The remaining levels are printed exactly in the report already.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import ArrayLike

from wavehil.shared.lag import DEFAULT_EPSILON
from wavehil.shared.options import ModelVariant
from wavehil.shared.waves import plant_effort_jit, plant_gain_jit, plant_outgoing_jit

from .backstepping import (
    F64,
    FIRST,
    I64,
    OFFSET_MASK,
    SINGULAR,
    UBO,
    XIO,
    XO,
    ChainSpec,
    ChainSystem,
    Layout,
    W,
    controller_eval,
    njit,
    storage_value,
    supply_rate,
)
from .disturbances import SensorNoise
from .params import VehicleConfig

N_PLANT = 16
N_MEASURED = 12  # the sensed part of s: position, velocity, attitude, rates (vehicle/disturbances.py SensorNoise)
CHANNELS = 4  # ū, v̄ ordered (N, E, D, ψ)

# status bits returned by the block integrator
STATUS_SINGULAR = SINGULAR  # 1: a g_(j,i) lost full row rank (e.g. T = 0, φ = ±90°)
STATUS_SATURATED = 2  # some rotor command was clipped to [0, T_max]
STATUS_NONFINITE = 4  # the state became NaN/inf

# the kernels' arrays, in this order, in one buffer (QuadrotorLoop._buf): the workspace x, f, g, v, α,
# u, work, ū, v̄, rotor commands, ŝ; the RK4 stages k1..k4 and point; outputs()'s derivative; then the
# inputs the kernels read: the parameter vector, the hold input, the layout's k, a, b, S^M and S^R
# bounds (one array and its bounds unbox faster than the arrays one by one: numba checks each)
WS_X, WS_F, WS_G, WS_V, WS_ALPHA, WS_U, WS_WORK, WS_UBAR, WS_VBAR, WS_TID, WS_MEAS, WS_K1 = range(12)
WS_TMP = WS_K1 + 4
WS_SCRATCH = WS_TMP + 1
WS_P, WS_INP, WS_KMAT, WS_FA, WS_FB, WS_MLO, WS_MHI, WS_RLO, WS_RHI = range(WS_SCRATCH + 1, WS_SCRATCH + 10)


class LoopMode(enum.IntEnum):
    """How ū is formed on board."""

    PASSIVE = 0  # ū = −y_dc = √(2ε)·v_p − ε·v̄  (wave transform (16), r_p = 0; shared.waves)
    NAIVE = 1  # ū = the held command from the non-passive baseline


def quadrotor_system(config: VehicleConfig) -> ChainSystem:
    """The 3-triangular realisation of Section VIII with the configured gains and filters."""
    f1, f2, f3 = config.resolved_filters()
    k1, k2, k3 = config.gains.as_chains()
    return ChainSystem(
        [
            ChainSpec(widths=(2, 2, 2, 2, 2, 2), gains=k1, filters=f1),
            ChainSpec(widths=(1, 1, 1, 1), gains=k2, filters=f2),
            ChainSpec(widths=(1, 1, 1, 1), gains=k3, filters=f3),
        ]
    )


def kernel_params(config: VehicleConfig, variant: ModelVariant | str) -> F64:
    """Float vector read by :func:`quad_fg` and the plant kernels.

    After the airframe's parameters and the design-model flag come the air: the linear drag
    coefficient c_d [N·s/m] (0: the report's drag-free plant) and the air's NED velocity w [m/s],
    which :meth:`QuadrotorLoop.set_wind` updates per block (docs/theory.md §7.2).  Last, constants
    of :func:`quad_fg` that depend on the airframe only, computed here once with the kernel's own
    operations (the same IEEE divisions, so the same bits): (I_yy − I_zz)/I_xx, (I_zz − I_xx)/I_yy,
    (I_xx − I_yy)/I_zz, 1/I_xx, 1/I_yy, 1/I_zz and 1/τ.
    """
    variant = ModelVariant(variant)
    exact = 1.0 if variant is ModelVariant.EXACT else 0.0
    quad = config.quad.as_array()
    ixx, iyy, izz, tau = quad[P_IXX], quad[P_IYY], quad[P_IZZ], quad[P_TAU]
    with np.errstate(all="ignore"):  # float64 scalars: inf rather than an exception, as in the kernel
        derived = [(iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz]
        derived += [1.0 / ixx, 1.0 / iyy, 1.0 / izz, 1.0 / tau]
    return np.concatenate([quad, [exact, 0.0, 0.0, 0.0, 0.0], derived])


# parameter vector indices
P_M, P_IXX, P_IYY, P_IZZ, P_ARM, P_KT, P_TMAX, P_TAU, P_G, P_EXACT, P_CD, P_WN, P_WE, P_WD = range(14)
# the derived constants (kernel_params): inertia ratios of ṗ, q̇, ṙ in f; 1/I_xx, 1/I_yy, 1/I_zz, 1/τ in g
P_RX, P_RY, P_RZ, P_INV_IXX, P_INV_IYY, P_INV_IZZ, P_INV_TAU = range(14, 21)


@njit(cache=True, error_model="numpy", _nrt=False)
def to_triangular(s: F64, p: F64, x: F64) -> None:
    """Map the physical state s to the triangular state x (rotor thrusts → γ, T by (14))."""
    arm = p[P_ARM]
    kt = p[P_KT]
    t1 = s[12]
    t2 = s[13]
    t3 = s[14]
    t4 = s[15]
    x[0] = s[0]
    x[1] = s[1]
    x[2] = s[3]
    x[3] = s[4]
    x[4] = s[6]
    x[5] = s[7]
    x[6] = s[9]
    x[7] = s[10]
    x[8] = arm * (t4 - t2)
    x[9] = arm * (t1 - t3)
    x[10] = s[2]
    x[11] = s[5]
    x[12] = t1 + t2 + t3 + t4
    x[13] = s[8]
    x[14] = s[11]
    x[15] = kt * (-t1 + t2 - t3 + t4)


@njit(cache=True, error_model="numpy", _nrt=False)
def quad_fg(x: F64, p: F64, f: F64, g: F64) -> None:
    """f_(j,i)(x), g_(j,i)(x) of Section VIII, flat in :class:`~wavehil.vehicle.backstepping.Layout` order."""
    phi = x[4]
    theta = x[5]
    psi = x[13]
    _quad_fg_trig(
        x, p, f, g, math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    )


@njit(cache=True, error_model="numpy", _nrt=False)
def _quad_fg_trig(
    x: F64, p: F64, f: F64, g: F64, cphi: float, sphi: float, cth: float, sth: float, cpsi: float, spsi: float
) -> None:
    """:func:`quad_fg` with the cosines and sines of φ, θ, ψ = x[4], x[5], x[13] given (the loop's RHS
    reads the same angles for the plant: one libm call each, the same values)."""
    m = p[P_M]
    tau = p[P_TAU]
    inv_tau = p[P_INV_TAU]
    grav = p[P_G]
    exact = p[P_EXACT] > 0.5
    phi = x[4]
    theta = x[5]
    pr = x[6]
    qr = x[7]
    thrust = x[12]
    rr = x[14]
    tth = sth / cth
    # chain 1 ------------------------------------------------------------ level (1,1)
    f[0] = 0.0
    f[1] = 0.0
    g[0] = 1.0
    g[1] = 0.0
    g[2] = 0.0
    g[3] = 1.0
    # level (1,2): v̇_NE = f + g (φ, θ); g = −T/m [[sψ, cφcψ], [−cψ, cφsψ]]
    c = -thrust / m
    g[4] = c * spsi
    g[5] = c * cphi * cpsi
    g[6] = -c * cpsi
    g[7] = c * cphi * spsi
    if exact:
        an = c * (cphi * sth * cpsi + sphi * spsi)
        ae = c * (cphi * sth * spsi - sphi * cpsi)
        f[2] = an - (g[4] * phi + g[5] * theta)
        f[3] = ae - (g[6] * phi + g[7] * theta)
    else:
        f[2] = 0.0
        f[3] = 0.0
    # level (1,3): (φ̇, θ̇) from J(η), exact as printed
    f[4] = rr * cphi * tth
    f[5] = -rr * sphi
    g[8] = 1.0
    g[9] = sphi * tth
    g[10] = 0.0
    g[11] = cphi
    # level (1,4): (ṗ, q̇)
    f[6] = p[P_RX] * rr * qr  # (I_yy − I_zz)/I_xx · r · q, the ratio from kernel_params
    f[7] = p[P_RY] * rr * pr
    g[12] = p[P_INV_IXX]
    g[13] = 0.0
    g[14] = 0.0
    g[15] = p[P_INV_IYY]
    # level (1,5): rotor lag on (γ_x, γ_y)
    f[8] = -x[8] / tau
    f[9] = -x[9] / tau
    g[16] = inv_tau
    g[17] = 0.0
    g[18] = 0.0
    g[19] = inv_tau
    # chain 2 ------------------------------------------------------------
    f[10] = 0.0
    g[20] = 1.0
    f[11] = grav
    g[21] = -cphi * cth / m
    f[12] = -thrust / tau
    g[22] = inv_tau
    # chain 3 ------------------------------------------------------------
    if exact:
        f[13] = (sphi * qr + cphi * rr) / cth - rr
    else:
        f[13] = qr * phi
    g[23] = 1.0
    f[14] = p[P_RZ] * pr * qr
    g[24] = p[P_INV_IZZ]
    f[15] = -x[15] / tau
    g[25] = inv_tau


@njit(cache=True, error_model="numpy", _nrt=False)
def rotor_commands(u: F64, p: F64, out: F64) -> bool:
    """Inverse of the mixing (14): (γ_xd, γ_yd, T_d, γ_zd) → T_id, clipped to [0, T_max].

    ``u`` is the controller output (u_1 = (γ_xd, γ_yd), u_2 = T_d, u_3 = γ_zd).
    Returns True when a command was clipped.
    """
    arm = p[P_ARM]
    kt = p[P_KT]
    tmax = p[P_TMAX]
    gx = u[0]
    gy = u[1]
    td = u[2]
    gz = u[3]
    out[0] = 0.25 * td + gy / (2.0 * arm) - gz / (4.0 * kt)
    out[1] = 0.25 * td - gx / (2.0 * arm) + gz / (4.0 * kt)
    out[2] = 0.25 * td - gy / (2.0 * arm) - gz / (4.0 * kt)
    out[3] = 0.25 * td + gx / (2.0 * arm) + gz / (4.0 * kt)
    clipped = False
    for i in range(4):
        if out[i] < 0.0:
            out[i] = 0.0
            clipped = True
        elif out[i] > tmax:
            out[i] = tmax
            clipped = True
    return clipped


@njit(cache=True, error_model="numpy", _nrt=False)
def plant_rhs(s: F64, tid: F64, p: F64, ds: F64) -> None:
    """Physical plant derivative, eqs. (8)–(15), for rotor commands ``tid``."""
    phi = s[6]
    theta = s[7]
    psi = s[8]
    _plant_rhs_trig(
        s, tid, p, ds, math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    )


@njit(cache=True, error_model="numpy", _nrt=False)
def _plant_rhs_trig(
    s: F64, tid: F64, p: F64, ds: F64, cphi: float, sphi: float, cth: float, sth: float, cpsi: float, spsi: float
) -> None:
    """:func:`plant_rhs` with the cosines and sines of φ, θ, ψ = s[6], s[7], s[8] given."""
    m = p[P_M]
    ixx = p[P_IXX]
    iyy = p[P_IYY]
    izz = p[P_IZZ]
    arm = p[P_ARM]
    kt = p[P_KT]
    tau = p[P_TAU]
    grav = p[P_G]
    pr = s[9]
    qr = s[10]
    rr = s[11]
    t1 = s[12]
    t2 = s[13]
    t3 = s[14]
    t4 = s[15]
    thrust = t1 + t2 + t3 + t4
    gx = arm * (t4 - t2)
    gy = arm * (t1 - t3)
    gz = kt * (-t1 + t2 - t3 + t4)
    ds[0] = s[3]
    ds[1] = s[4]
    ds[2] = s[5]
    c = -thrust / m
    ds[3] = c * (cphi * sth * cpsi + sphi * spsi)
    ds[4] = c * (cphi * sth * spsi - sphi * cpsi)
    ds[5] = grav + c * cth * cphi
    ds[6] = pr + (sphi * qr + cphi * rr) * sth / cth
    ds[7] = cphi * qr - sphi * rr
    ds[8] = (sphi * qr + cphi * rr) / cth
    cd = p[P_CD]
    if cd != 0.0:  # the air's drag c_d(w − ṗ) (docs/theory.md §7.2); the report's plant has none
        ds[3] += cd * (p[P_WN] - s[3]) / m
        ds[4] += cd * (p[P_WE] - s[4]) / m
        ds[5] += cd * (p[P_WD] - s[5]) / m
    ds[9] = ((iyy - izz) * qr * rr + gx) / ixx
    ds[10] = ((izz - ixx) * pr * rr + gy) / iyy
    ds[11] = ((ixx - iyy) * pr * qr + gz) / izz
    for i in range(4):
        ds[12 + i] = (tid[i] - s[12 + i]) / tau


@njit(cache=True, error_model="numpy", _nrt=False)
def _vbar_of(x: F64, cs: F64, table: I64, out: F64) -> None:
    """v̄ = [v_(1,1); v_(2,1); v_(3,1)] = x_(j,1) − ξ_(j,1) (x_(j,1),c = 0)."""
    for l in range(table.shape[0]):
        if table[l, FIRST] == 1:
            xo = table[l, XO] & OFFSET_MASK
            uo = table[l, UBO] & OFFSET_MASK
            xio = table[l, XIO] & OFFSET_MASK
            for r in range(table[l, W] & OFFSET_MASK):
                out[uo + r] = x[xo + r] - cs[xio + r]


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _loop_rhs(
    z: F64,
    mode: int,
    inp: F64,
    eps: float,
    p: F64,
    table: I64,
    kmat: F64,
    fa: F64,
    fb: F64,
    mlo: F64,
    mhi: F64,
    rlo: F64,
    rhi: F64,
    epsilon_b: float,
    nc: int,
    noise: F64,
    row: int,
    x: F64,
    f: F64,
    g: F64,
    v: F64,
    alpha: F64,
    u: F64,
    work: F64,
    ubar: F64,
    vbar: F64,
    tid: F64,
    meas: F64,
    dz: F64,
) -> int:
    """Closed loop: physical plant + backstepping + on-board wave transform (16).

    z = [s (16), controller (nc), ∫supply, ∫u_p over the step (4), ∫|u_p|² over the step].
    Returns status bits.

    Sensor noise (docs/theory.md §7.3): with ``row >= 0`` the controller reads the measured state
    ŝ = s + n, n = ``noise[row]`` (position, velocity, attitude, rates; the rotor thrusts are not
    measured), written into ``meas``; the plant integrates the true s.  ``row < 0``: exact sensors,
    the controller reads s itself (the same operations as before noise existed, bit for bit).
    """
    s = z[:N_PLANT]
    cs = z[N_PLANT : N_PLANT + nc]
    # cos, sin of the true φ, θ, ψ (the plant's); with exact sensors also the controller's (x[4], x[5],
    # x[13] are copies of s[6], s[7], s[8]): computed once, the same libm calls on the same values
    cphi = math.cos(s[6])
    sphi = math.sin(s[6])
    cth = math.cos(s[7])
    sth = math.sin(s[7])
    cpsi = math.cos(s[8])
    spsi = math.sin(s[8])
    if row >= 0:
        for k in range(N_MEASURED):
            meas[k] = s[k] + noise[row, k]
        for k in range(N_MEASURED, N_PLANT):
            meas[k] = s[k]
        to_triangular(meas, p, x)
        quad_fg(x, p, f, g)
    else:
        to_triangular(s, p, x)
        _quad_fg_trig(x, p, f, g, cphi, sphi, cth, sth, cpsi, spsi)
    _vbar_of(x, cs, table, vbar)
    root = plant_gain_jit(eps)
    if mode == 0:
        for k in range(CHANNELS):
            ubar[k] = -plant_effort_jit(inp[k], vbar[k], root, eps)  # ū = −y_dc, e_p = r_p − y_dc, r_p = 0
    else:
        for k in range(CHANNELS):
            ubar[k] = inp[k]
    status = controller_eval(
        x, f, g, cs, ubar, table, kmat, fa, fb, mlo, mhi, rlo, rhi, dz[N_PLANT : N_PLANT + nc], u, v, alpha, work
    )
    if rotor_commands(u, p, tid):
        status |= STATUS_SATURATED
    _plant_rhs_trig(s, tid, p, dz[:N_PLANT], cphi, sphi, cth, sth, cpsi, spsi)
    base = N_PLANT + (nc & OFFSET_MASK)  # masked: non-negative to the compiler (see OFFSET_MASK)
    dz[base] = supply_rate(v, ubar, table, epsilon_b)
    sq = 0.0
    for k in range(CHANNELS):
        up = plant_outgoing_jit(inp[k], vbar[k], root)
        dz[base + 1 + k] = up
        sq += up * up
    dz[base + 5] = sq
    return status


@njit(cache=True, error_model="numpy", _nrt=False, inline="always")
def _inputs(buf: F64, bounds: I64) -> tuple[F64, F64, F64, F64, F64, F64, F64, F64, F64]:
    """The kernels' inputs in ``buf`` (see :func:`advance_block`): p, the hold input, k, a, b, the
    S^M bounds (low, high + growth) and the S^R bounds (low + anti-windup, high)."""
    return (
        buf[bounds[WS_P] : bounds[WS_P + 1]],
        buf[bounds[WS_INP] : bounds[WS_INP + 1]],
        buf[bounds[WS_KMAT] : bounds[WS_KMAT + 1]],
        buf[bounds[WS_FA] : bounds[WS_FA + 1]],
        buf[bounds[WS_FB] : bounds[WS_FB + 1]],
        buf[bounds[WS_MLO] : bounds[WS_MLO + 1]],
        buf[bounds[WS_MHI] : bounds[WS_MHI + 1]],
        buf[bounds[WS_RLO] : bounds[WS_RLO + 1]],
        buf[bounds[WS_RHI] : bounds[WS_RHI + 1]],
    )


@njit(cache=True, error_model="numpy", _nrt=False)
def advance_block(
    z: F64,
    mode: int,
    eps: float,
    nsteps: int,
    h: float,
    table: I64,
    epsilon_b: float,
    nc: int,
    noise: F64,
    row0: int,
    fast_out: F64,
    buf: F64,
    bounds: I64,
) -> tuple[int, float, int]:
    """Integrate ``nsteps`` RK4 steps of length h with the hold input ``inp`` constant.

    Writes the fast IPES samples u(i) = (1/√h)∫u_p dt of each step into
    ``fast_out[i]`` and returns (status bits, Σ∫|u_p|² dt over the block,
    number of steps with a clipped rotor).

    ``row0 >= 0``: step n's sensor noise is ``noise[row0 + n]``, held over its four RK4 stages (one
    reading per step h, as a sampled sensor gives; redrawn per stage, white noise would enter the
    stages with RK4's weights and its effect would depend on the integrator, not on σ and h);
    ``row0 < 0``: exact sensors.

    ``buf`` holds the scratch arrays (:attr:`QuadrotorLoop._ws`, the RK4 stages) and the inputs (the
    parameter vector p, the hold input, the layout's float arrays), ``buf[bounds[i] : bounds[i + 1]]``
    the i-th (``WS_*`` order): one array and its bounds cost less to pass than the 25 arrays.
    """
    p, inp, kmat, fa, fb, mlo, mhi, rlo, rhi = _inputs(buf, bounds)
    ws_x = buf[bounds[WS_X] : bounds[WS_X + 1]]
    ws_f = buf[bounds[WS_F] : bounds[WS_F + 1]]
    ws_g = buf[bounds[WS_G] : bounds[WS_G + 1]]
    ws_v = buf[bounds[WS_V] : bounds[WS_V + 1]]
    ws_alpha = buf[bounds[WS_ALPHA] : bounds[WS_ALPHA + 1]]
    ws_u = buf[bounds[WS_U] : bounds[WS_U + 1]]
    ws_work = buf[bounds[WS_WORK] : bounds[WS_WORK + 1]]
    ws_ubar = buf[bounds[WS_UBAR] : bounds[WS_UBAR + 1]]
    ws_vbar = buf[bounds[WS_VBAR] : bounds[WS_VBAR + 1]]
    ws_tid = buf[bounds[WS_TID] : bounds[WS_TID + 1]]
    ws_meas = buf[bounds[WS_MEAS] : bounds[WS_MEAS + 1]]
    k1 = buf[bounds[WS_K1] : bounds[WS_K1 + 1]]
    k2 = buf[bounds[WS_K1 + 1] : bounds[WS_K1 + 2]]
    k3 = buf[bounds[WS_K1 + 2] : bounds[WS_K1 + 3]]
    k4 = buf[bounds[WS_K1 + 3] : bounds[WS_K1 + 4]]
    tmp = buf[bounds[WS_TMP] : bounds[WS_TMP + 1]]
    nz = z.shape[0]
    base = N_PLANT + (nc & OFFSET_MASK)  # masked: non-negative to the compiler (see OFFSET_MASK)
    inv_root_h = 1.0 / math.sqrt(h)
    status = 0
    energy = 0.0
    saturated_steps = 0
    half_h = 0.5 * h
    stages = (k1, k2, k3, k4)
    for n in range(nsteps):
        row = row0 + n if row0 >= 0 else -1
        for k in range(5):
            z[base + 1 + k] = 0.0
        st = 0
        for stage in range(4):
            # RK4's stage points: z, z + h/2·k1, z + h/2·k2, z + h·k3 (one call site of the RHS)
            at = z
            if stage > 0:
                prev = stages[stage - 1]
                c = h if stage == 3 else half_h
                for k in range(nz):
                    tmp[k] = z[k] + c * prev[k]
                at = tmp
            st |= _loop_rhs(
                at,
                mode,
                inp,
                eps,
                p,
                table,
                kmat,
                fa,
                fb,
                mlo,
                mhi,
                rlo,
                rhi,
                epsilon_b,
                nc,
                noise,
                row,
                ws_x,
                ws_f,
                ws_g,
                ws_v,
                ws_alpha,
                ws_u,
                ws_work,
                ws_ubar,
                ws_vbar,
                ws_tid,
                ws_meas,
                stages[stage],
            )
        finite = True
        for k in range(nz):
            z[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
            if not np.isfinite(z[k]):
                finite = False
        if st & STATUS_SATURATED:
            saturated_steps += 1
        status |= st
        for k in range(CHANNELS):
            fast_out[n, k] = z[base + 1 + k] * inv_root_h
        energy += z[base + 5]
        if not finite:
            status |= STATUS_NONFINITE
            for m in range(n, nsteps):
                for k in range(CHANNELS):
                    fast_out[m, k] = 0.0
            break
        if status & SINGULAR:
            break
    return status, energy, saturated_steps


@njit(cache=True, error_model="numpy", _nrt=False)
def evaluate_outputs(
    z: F64,
    mode: int,
    eps: float,
    table: I64,
    epsilon_b: float,
    nc: int,
    noise: F64,
    row: int,
    buf: F64,
    bounds: I64,
) -> float:
    """The loop's right-hand side at z (the derivative into the scratch array, dropped): the
    workspace in ``buf`` (see :func:`advance_block`) then holds v̄, ū, v and the rotor commands
    there.  Returns V = ½vᵀv.  The same RHS as the steps' (no second controller kernel, issue #14)."""
    p, inp, kmat, fa, fb, mlo, mhi, rlo, rhi = _inputs(buf, bounds)
    _loop_rhs(
        z,
        mode,
        inp,
        eps,
        p,
        table,
        kmat,
        fa,
        fb,
        mlo,
        mhi,
        rlo,
        rhi,
        epsilon_b,
        nc,
        noise,
        row,
        buf[bounds[WS_X] : bounds[WS_X + 1]],
        buf[bounds[WS_F] : bounds[WS_F + 1]],
        buf[bounds[WS_G] : bounds[WS_G + 1]],
        buf[bounds[WS_V] : bounds[WS_V + 1]],
        buf[bounds[WS_ALPHA] : bounds[WS_ALPHA + 1]],
        buf[bounds[WS_U] : bounds[WS_U + 1]],
        buf[bounds[WS_WORK] : bounds[WS_WORK + 1]],
        buf[bounds[WS_UBAR] : bounds[WS_UBAR + 1]],
        buf[bounds[WS_VBAR] : bounds[WS_VBAR + 1]],
        buf[bounds[WS_TID] : bounds[WS_TID + 1]],
        buf[bounds[WS_MEAS] : bounds[WS_MEAS + 1]],
        buf[bounds[WS_SCRATCH] : bounds[WS_SCRATCH + 1]],
    )
    return storage_value(buf[bounds[WS_V] : bounds[WS_V + 1]])


class QuadrotorLoop:
    """The vehicle's continuous-time side: plant + backstepping + wave transform (16).

    This is H_cl: ū → v̄ of Theorem 1 wrapped by the on-board wave transform.  The
    caller (simulator or real-time vehicle process) supplies the held input of
    each block and receives the fast IPES samples of u_p for the passive sampler.

    Parameters
    ----------
    config : VehicleConfig
    variant : ModelVariant or str
        ``"exact"`` or ``"paper"`` design model.
    mode : LoopMode
        PASSIVE (wave variables) or NAIVE (ū applied directly).
    epsilon : float
        ε, the scattering gain of (16) (ignored in NAIVE mode except for reporting); default the
        loop's, :data:`~wavehil.shared.lag.DEFAULT_EPSILON`.
    start_ned : sequence of 3 floats
        Initial position (hover there).
    """

    def __init__(
        self,
        config: VehicleConfig | None = None,
        variant: ModelVariant | str = "exact",
        mode: LoopMode = LoopMode.PASSIVE,
        epsilon: float = DEFAULT_EPSILON,
        start_ned: ArrayLike = (0.0, 0.0, 0.0),
        start_yaw: float = 0.0,
    ) -> None:
        self.config = config or VehicleConfig()
        self.variant = ModelVariant(variant)
        self.mode = LoopMode(mode)
        if not (math.isfinite(epsilon) and epsilon > 0):
            raise ValueError(f"epsilon (scattering gain ε) must be finite and > 0, got {epsilon!r}")
        self.epsilon = float(epsilon)
        self.system = quadrotor_system(self.config)
        lay = self.system.layout
        self.layout = lay
        params = kernel_params(self.config, self.variant)
        self.nc = lay.n_ctrl
        self.z = np.zeros(N_PLANT + self.nc + 6)
        start = np.asarray(start_ned, dtype=float)
        if start.shape != (3,) or not np.all(np.isfinite(start)) or not math.isfinite(start_yaw):
            raise ValueError(f"start position must be 3 finite NED values, got {start_ned!r}")
        self.z[0:3] = start
        self.z[8] = start_yaw
        hover = self.config.quad.hover_thrust_n
        self.z[12:16] = hover / 4.0
        # thrust command filter (chain 2, filter 2) starts at m·g (docs/theory.md §2.3, point 4)
        q1, _ = self.system.filter_slices(1, 1)
        self.z[N_PLANT + q1.start] = hover
        nz = self.z.shape[0]
        # the scratch arrays (WS_* order) are views of one buffer, which the kernels take with its bounds
        sizes = [lay.n_state, lay.n_state, lay.n_g, lay.n_state, lay.n_alpha, lay.n_input, lay.buffers().work.shape[0]]
        sizes += [CHANNELS, CHANNELS, 4, N_PLANT] + [nz] * 6
        inputs = [params, np.zeros(CHANNELS), lay.gains, lay.filter_a, lay.filter_b]
        inputs += [lay.mag_lo, lay.mag_hi, lay.rate_lo, lay.rate_hi]
        sizes += [a.shape[0] for a in inputs]
        self._bounds = np.zeros(len(sizes) + 1, dtype=np.int64)
        self._bounds[1:] = np.cumsum(sizes)
        self._buf = np.zeros(int(self._bounds[-1]))
        views = tuple(self._buf[self._bounds[i] : self._bounds[i + 1]] for i in range(len(sizes)))
        for view, values in zip(views[WS_P:], inputs, strict=True):
            view[:] = values  # copies: assigning ``layout`` later copies the new one's (the setter)
        self._views = views
        # the parameter vector (set_wind updates it) and the hold input, the kernels' own views
        self.params = views[WS_P]
        # x, f, g, v, α, u, work, ū, v̄, rotor commands, ŝ (the measured state the controller read)
        self._ws = views[:WS_K1]
        self._rk = views[WS_K1:WS_SCRATCH]  # k1..k4 and the stage point
        self._scratch = views[WS_SCRATCH]  # the derivative outputs() computes and drops
        # sensor noise (set_sensor_noise): offsets drawn ahead into a buffer, rows consumed one per step
        self.sensor_noise: SensorNoise | None = None
        self._noise = np.zeros((0, N_MEASURED))
        self._noise_at = 0  # the row of the next step (and of the reading outputs() evaluates)
        self._inp = views[WS_INP]
        self.status = 0
        self.saturated_steps = 0
        self.steps = 0
        # the kernels' fixed arguments after the table (the layout's float arrays are in the buffer)
        self._lay_tail = (lay.table, lay.epsilon_b, self.nc)
        self.storage0 = self.storage()

    @property
    def mode(self) -> LoopMode:
        """How ū is formed on board (:class:`LoopMode`); the kernels take it as a plain int, kept with it."""
        return self._mode

    @mode.setter
    def mode(self, mode: LoopMode) -> None:
        self._mode = LoopMode(mode)
        self._mode_int = int(self._mode)

    @property
    def layout(self) -> Layout:
        """The controller's layout (table, gains, command filters, bounds, ε_b) the kernels fly."""
        return self._layout

    @layout.setter
    def layout(self, lay: Layout) -> None:
        """A new layout takes effect at the next step: its arrays are copied into the kernels' buffer.

        It must have the shape of the one the loop was built with (the same chain system).
        """
        self._layout = lay
        if not hasattr(self, "_views"):  # __init__: the buffer is made from it next
            return
        if lay.n_ctrl != self.nc or lay.table.shape != self._lay_tail[0].shape:
            raise ValueError("a layout for another chain system: build a new QuadrotorLoop for it")
        arrays = (lay.gains, lay.filter_a, lay.filter_b, lay.mag_lo, lay.mag_hi, lay.rate_lo, lay.rate_hi)
        for view, values in zip(self._views[WS_P + 2 :], arrays, strict=True):
            if view.shape != np.shape(values):
                raise ValueError("a layout for another chain system: build a new QuadrotorLoop for it")
            view[:] = values
        self._lay_tail = (lay.table, lay.epsilon_b, self.nc)

    # ------------------------------------------------------------------ stepping
    def advance(self, inp: ArrayLike, nsteps: int, fast_out: F64 | None = None) -> tuple[F64, float]:
        """Integrate ``nsteps`` vehicle steps with the hold input ``inp`` (4,) constant.

        In PASSIVE mode ``inp`` is v_p, the held downlink wave level v_c/√T_N; in
        NAIVE mode it is ū itself.

        Returns
        -------
        fast : (nsteps, 4) array of fast IPES samples u(i) = (1/√h)∫u_p dt
        energy : float, ∫|u_p|² dt over the block
        """
        self._inp[:] = inp
        if fast_out is None:
            fast_out = np.zeros((nsteps, CHANNELS))
        row0 = -1
        if self.sensor_noise is not None:
            row0 = self._noise_rows(nsteps)
            self._noise_at += nsteps
        status, energy, sat = advance_block(
            self.z,
            self._mode_int,
            self.epsilon,
            int(nsteps),
            self.config.step_s,
            *self._lay_tail,
            self._noise,
            row0,
            fast_out,
            self._buf,
            self._bounds,
        )
        self.status |= status
        self.saturated_steps += sat
        self.steps += nsteps
        return fast_out, energy

    def set_wind(self, drag_ns_m: float, air_ned: ArrayLike) -> None:
        """The air for the next blocks: linear drag c_d [N·s/m] and the air's NED velocity [m/s].

        The drag force c_d(w − ṗ) acts on the plant only (docs/theory.md §7.2); c_d = 0 is the
        report's drag-free plant, bit for bit.
        """
        w = np.asarray(air_ned, dtype=np.float64)
        if not (math.isfinite(drag_ns_m) and drag_ns_m >= 0) or w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ValueError(
                f"wind needs a finite drag >= 0 and three finite NED values, got {drag_ns_m!r}, {air_ned!r}"
            )
        self.params[P_CD] = drag_ns_m
        self.params[P_WN : P_WD + 1] = w

    def set_sensor_noise(self, noise: SensorNoise | None) -> None:
        """Let the controller read the state through ``noise`` from the next step on (docs/theory.md §7.3).

        Step n reads ŝ = s + n-th offset of the generator (position, velocity, attitude, rates), held
        over the step's RK4 stages; the plant integrates the true s, and :attr:`position` and the
        other state properties stay the true state.  None: exact sensors, the report's loop bit for bit.
        """
        self.sensor_noise = noise
        self._noise = np.zeros((0 if noise is None else 1024, N_MEASURED))
        self._noise_at = self._noise.shape[0]  # empty: the first use draws

    def _noise_rows(self, nsteps: int) -> int:
        """The buffer row of the next step, with at least ``nsteps`` + 1 rows drawn from there on
        (the one after the last step is the reading :meth:`outputs` evaluates at the block's end)."""
        assert self.sensor_noise is not None
        buf, at = self._noise, self._noise_at
        need = nsteps + 1
        if at + need > buf.shape[0]:
            left = buf.shape[0] - at
            if need > buf.shape[0]:
                grown = np.empty((need + 1024, N_MEASURED))
                grown[:left] = buf[at:]
                self._noise = buf = grown
            else:
                buf[:left] = buf[at:].copy()
            self.sensor_noise.fill(buf[left:])  # the stream continues in order: chunking does not change it
            self._noise_at = at = 0
        return at

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> tuple[F64, F64, float, F64]:
        """(v̄, ū, V, rotor commands) at the current state with the current hold input.

        With sensor noise they are the controller's, at the reading the next step will hold (the
        offsets are drawn ahead, so evaluating them consumes nothing).
        """
        ws = self._ws
        row = self._noise_rows(0) if self.sensor_noise is not None else -1
        # the loop's own right-hand side at the current state (its derivative into a scratch array):
        # no second kernel compiling the controller again (issue #14, first run)
        storage = evaluate_outputs(
            self.z,
            self._mode_int,
            self.epsilon,
            *self._lay_tail,
            self._noise,
            row,
            self._buf,
            self._bounds,
        )
        return ws[WS_VBAR].copy(), ws[WS_UBAR].copy(), storage, ws[WS_TID].copy()

    def measured_state(self) -> F64:
        """ŝ: the 16 physical states as the controller reads them now (the true ones without sensor
        noise): s + the offsets of the reading the next step holds, the kernel's sum ``s[k] + n[k]``
        (the same additions, without evaluating the loop's right-hand side for them)."""
        if self.sensor_noise is None:
            return self.z[:N_PLANT].copy()
        row = self._noise_rows(0)
        meas = self.z[:N_PLANT].copy()
        meas[:N_MEASURED] += self._noise[row]
        return meas

    def storage(self) -> float:
        return self.outputs()[2]

    @property
    def supply_integral(self) -> float:
        """∫(v̄ᵀū − ε_b v̄ᵀv̄) dt since the start."""
        return float(self.z[N_PLANT + self.nc])

    @property
    def lemma1_margin(self) -> float:
        """∫(v̄ᵀū − ε_b v̄ᵀv̄ − V̇) dt = ∫supply − (V(t) − V(0)); ≥ 0 when Lemma 1 holds."""
        return self.supply_integral - (self.storage() - self.storage0)

    @property
    def position(self) -> F64:
        return self.z[0:3].copy()

    @property
    def velocity(self) -> F64:
        return self.z[3:6].copy()

    @property
    def attitude(self) -> F64:
        return self.z[6:9].copy()

    @property
    def rates(self) -> F64:
        return self.z[9:12].copy()

    @property
    def rotor_thrusts(self) -> F64:
        return self.z[12:16].copy()

    @property
    def singular(self) -> bool:
        return bool(self.status & STATUS_SINGULAR)

    @property
    def nonfinite(self) -> bool:
        return bool(self.status & STATUS_NONFINITE)
