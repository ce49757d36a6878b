"""Quadrotor and controller parameters: one documented, overridable place.

The defaults are the Hummingbird parameters of the UPenn GRASP lab
(``docs/theory.md`` §2.1) and a gain / limit set that flies well at h = 1 ms,
tuned here for the generic framework (``docs/theory.md`` §2.3).

Everything is a frozen dataclass: build a variant with :func:`dataclasses.replace`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray


def _finite_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the plant of ISIS-11-104 Sec. VII (eqs. (8)–(15)).

    Attributes
    ----------
    mass_kg : float
        m, vehicle mass.
    inertia_kgm2 : tuple of float
        (I_xx, I_yy, I_zz), diagonal body inertia I_b of eq. (9).
    arm_m : float
        δ, rotor distance from the centre of gravity along the body x/y axes, eq. (14).
    yaw_moment_m : float
        K_t = k_M/k_F, rotor drag-torque to thrust ratio of eq. (14).
    thrust_max_n : float
        T_max, per-rotor thrust saturation (T_id ∈ [0, T_max]).
    rotor_lag_s : float
        τ, the first-order rotor lag of eq. (15).
    gravity : float
        g in m/s², NED: gravity points along +D.
    """

    mass_kg: float = 0.5
    inertia_kgm2: tuple[float, float, float] = (2.32e-3, 2.32e-3, 4.00e-3)
    arm_m: float = 0.175
    yaw_moment_m: float = 0.0245
    thrust_max_n: float = 3.07
    rotor_lag_s: float = 0.1
    gravity: float = 9.81

    def __post_init__(self) -> None:
        _finite_positive("mass_kg", self.mass_kg)
        if len(self.inertia_kgm2) != 3:
            raise ValueError(f"inertia_kgm2 needs 3 values, got {self.inertia_kgm2!r}")
        for name, value in zip(("I_xx", "I_yy", "I_zz"), self.inertia_kgm2, strict=True):
            _finite_positive(name, value)
        for name in ("arm_m", "yaw_moment_m", "thrust_max_n", "rotor_lag_s", "gravity"):
            _finite_positive(name, getattr(self, name))
        if 4 * self.thrust_max_n <= self.mass_kg * self.gravity:
            raise ValueError(f"thrust_max_n={self.thrust_max_n} cannot lift mass_kg={self.mass_kg}: need 4*T_max > m*g")

    @property
    def hover_thrust_n(self) -> float:
        """Total thrust m·g that holds hover."""
        return self.mass_kg * self.gravity

    def as_array(self) -> NDArray[np.float64]:
        """Packed float64 vector read by the compiled kernels (see ``wavehil.vehicle.quadrotor``)."""
        ixx, iyy, izz = self.inertia_kgm2
        return np.array(
            [
                self.mass_kg,
                ixx,
                iyy,
                izz,
                self.arm_m,
                self.yaw_moment_m,
                self.thrust_max_n,
                self.rotor_lag_s,
                self.gravity,
            ],
            dtype=np.float64,
        )


@dataclass(frozen=True)
class FilterParams:
    """Command filter of Fig. 1 for one level (ISIS-11-104 Sec. V; docs/theory.md §2.3).

    q̇1 = q2, q̇2 = a[S^R(b[S^M(α) − q1]) − q2] with a = 2ζω_n, b = ω_n/(2ζ).
    Unsaturated it is ω_n²/(s² + 2ζω_n s + ω_n²).

    Attributes
    ----------
    omega_n : float
        ω_n in rad/s.
    zeta : float
        ζ ∈ (0, 1].
    magnitude : tuple of (lo, hi) per component
        S^M limits on the filtered reference x_(j,i+1),c.
    rate : tuple of (lo, hi) per component
        S^R limits on the rate command, hence on ẋ_(j,i+1),c.
    growth : tuple of float per component, optional
        The S^M bounds widen by growth·|v_(j,1)| (each side): room for the steady-state offset the
        reference holds far from the origin (docs/theory.md §2.6).  None: fixed bounds.
    anti_windup : bool
        Conditional integration of the ξ filter of this level: the part of α that S^M clips off
        no longer drives ξ, scaled so that Lemma 1 keeps holding (docs/theory.md §2.6).  Off by
        default.
    """

    omega_n: float
    zeta: float
    magnitude: tuple[tuple[float, float], ...]
    rate: tuple[tuple[float, float], ...]
    growth: tuple[float, ...] | None = None
    anti_windup: bool = False

    def __post_init__(self) -> None:
        _finite_positive("omega_n", self.omega_n)
        if not (0 < self.zeta <= 1):
            raise ValueError(f"zeta must be in (0, 1], got {self.zeta!r}")
        if len(self.magnitude) != len(self.rate):
            raise ValueError("magnitude and rate limits need one (lo, hi) pair per component")
        for kind, pairs in (("magnitude", self.magnitude), ("rate", self.rate)):
            for lo, hi in pairs:
                if not (lo < hi) or math.isnan(lo) or math.isnan(hi):
                    raise ValueError(f"{kind} limit needs lo < hi, got ({lo}, {hi})")
        if not isinstance(self.anti_windup, bool):
            raise ValueError(f"anti_windup must be a bool, got {self.anti_windup!r}")
        if self.growth is not None:
            if len(self.growth) != len(self.magnitude):
                raise ValueError("growth needs one coefficient per component")
            for c in self.growth:
                if not (math.isfinite(c) and c >= 0):
                    raise ValueError(f"growth coefficients must be finite and >= 0, got {c!r}")

    @property
    def width(self) -> int:
        return len(self.magnitude)


def _sym(lo_hi: float, n: int) -> tuple[tuple[float, float], ...]:
    return tuple((-lo_hi, lo_hi) for _ in range(n))


def default_filters(quad: QuadrotorParams) -> tuple[tuple[FilterParams, ...], ...]:
    """Command filters for the three chains of the quadrotor realisation (Section VIII).

    Chain 1 filters produce (v_N, v_E), (φ, θ), (p, q), (γ_x, γ_y) references;
    chain 2 produces v_D and T; chain 3 produces r and γ_z.  The limits keep the
    references inside what the rotors can deliver around hover, so actuator
    limits act through S^M/S^R (docs/theory.md §2.3, point 2).
    """
    mg = quad.hover_thrust_n
    # differential thrust available around hover bounds the roll/pitch torque
    hover_rotor = mg / 4.0
    gamma_xy = 0.8 * quad.arm_m * min(hover_rotor, quad.thrust_max_n - hover_rotor)
    gamma_z = 0.8 * quad.yaw_moment_m * 2.0 * min(hover_rotor, quad.thrust_max_n - hover_rotor)
    thrust_hi = min(2.2 * mg, 0.95 * 4 * quad.thrust_max_n)
    z = 0.9
    # The references of the upper levels are not the physical velocity and attitude: hovering at
    # v̄ = p they hold offsets linear in p (about 0.055 (m/s)/m in v_N, v_E, 0.09 rad/m in φ, θ and
    # 0.29 (m/s)/m in v_D with the default gains, docs/theory.md §2.6).  Their S^M bounds grow with
    # |v_(j,1)| by 1.4 times that, so a held far setpoint never saturates them while near the
    # origin they stay the physical bounds; the reference shaper keeps the transients inside.
    chain1 = (
        FilterParams(25.0, z, _sym(2.0, 2), _sym(5.0, 2), growth=(0.077, 0.077)),  # v_N, v_E  [m/s]
        FilterParams(30.0, z, _sym(0.35, 2), _sym(3.0, 2), growth=(0.126, 0.126)),  # φ, θ      [rad]
        FilterParams(40.0, z, _sym(3.0, 2), _sym(40.0, 2)),  # p, q      [rad/s]
        FilterParams(60.0, z, _sym(gamma_xy, 2), _sym(5.0, 2)),  # γ_x, γ_y  [N m]
    )
    chain2 = (
        FilterParams(25.0, z, _sym(1.5, 1), _sym(4.0, 1), growth=(0.41,)),  # v_D       [m/s]
        FilterParams(40.0, z, ((0.4 * mg, thrust_hi),), _sym(30.0, 1)),  # T [N]
    )
    chain3 = (
        FilterParams(25.0, z, _sym(1.5, 1), _sym(3.0, 1)),  # r         [rad/s]
        FilterParams(40.0, z, _sym(gamma_z, 1), _sym(1.0, 1)),  # γ_z       [N m]
    )
    return (chain1, chain2, chain3)


@dataclass(frozen=True)
class BacksteppingGains:
    """Feedback gains k_(j,i) > 0 (scalars × I) for the three quadrotor chains.

    Lemma 1's ε_b = λ_min(diag(k_(j,1))) is the smallest first-level gain.
    """

    chain1: tuple[float, ...] = (1.0, 2.0, 6.0, 12.0, 10.0)
    chain2: tuple[float, ...] = (1.0, 3.0, 10.0)
    chain3: tuple[float, ...] = (1.0, 4.0, 10.0)

    def __post_init__(self) -> None:
        for name, expected in (("chain1", 5), ("chain2", 3), ("chain3", 3)):
            gains = getattr(self, name)
            if len(gains) != expected:
                raise ValueError(f"{name} needs {expected} gains, got {len(gains)}")
            for k in gains:
                _finite_positive(f"{name} gain", k)

    def as_chains(self) -> tuple[tuple[float, ...], ...]:
        return (self.chain1, self.chain2, self.chain3)


@dataclass(frozen=True)
class VehicleConfig:
    """Everything the vehicle side needs: plant, controller, rates."""

    quad: QuadrotorParams = field(default_factory=QuadrotorParams)
    gains: BacksteppingGains = field(default_factory=BacksteppingGains)
    filters: tuple[tuple[FilterParams, ...], ...] | None = None  # None: default_filters(quad)
    step_s: float = 0.001  # h, the fast vehicle step

    def __post_init__(self) -> None:
        _finite_positive("step_s", self.step_s)

    def resolved_filters(self) -> tuple[tuple[FilterParams, ...], ...]:
        return self.filters if self.filters is not None else default_filters(self.quad)

    def replace(self, **changes: Any) -> VehicleConfig:
        return replace(self, **changes)
