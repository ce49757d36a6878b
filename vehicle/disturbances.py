"""Disturbances of the plant: the air's velocity (steady wind, 1−cos gusts, Dryden turbulence) and
sensor noise on the state the controller uses.

Everything here acts outside the passive interconnection's ports (docs/theory.md §7.2): the wind
enters the airframe through its drag, and the noise is added to the state the backstepping
controller reads.  Neither changes a port, so the wave transforms, the sampler, the hold and every
energy ledger are exactly as before; Lemma 1 gains the disturbance's work as a second supply
(§7.2).  What they change is how well the loop tracks, which is what they are for.

Models
------
Steady wind
    A constant NED air velocity w̄ [m/s].
Gust (1−cos)
    ``w(t) = ½ A (1 − cos(2π (t − t₀)/T))`` for t₀ ≤ t ≤ t₀ + T, zero otherwise: the discrete gust
    of the airworthiness codes (CS-25.341's ½U(1 − cos(πs/H)) over s ∈ [0, 2H], written in time),
    peak ``A`` (an NED vector) at t₀ + T/2.
Dryden turbulence (MIL-HDBK-1797, low altitude)
    Three independent components in the mean-wind frame: u along the horizontal mean wind (north
    when there is none), v across it (horizontal, to the right), w down.  At altitude h [ft]:
    ``L_w = h``, ``L_u = L_v = h/(0.177 + 0.000823 h)^1.2``, ``σ_w = 0.1 W₂₀``,
    ``σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4``, with W₂₀ (the wind at 20 ft) 15, 30 and 45 kt for
    light, moderate and severe turbulence.  Frozen turbulence convected at the airspeed V
    (Taylor's hypothesis) gives the spectra

        Φ_u(ω) = σ_u² (2L_u/πV) / (1 + (L_u ω/V)²)
        Φ_v(ω) = σ_v² (L_v/πV) (1 + 3(L_v ω/V)²) / (1 + (L_v ω/V)²)²     (Φ_w alike),

    each integrating to σ² over ω ∈ [0, ∞).  They are generated *exactly* at the sample times:
    u is the AR(1) process with correlation e^(−V Δt/L) (the Dryden u autocorrelation is exactly
    exponential); v and w are the two-state realisations of (1 + √3 (L/V) s)/(1 + (L/V) s)² whose
    discrete noise covariance is Q = P − A P Aᵀ with P the stationary covariance, started from P,
    so the sampled process is the continuous one with no start-up transient.  A hovering vehicle has
    no airspeed of its own, so V is the mean wind's speed, at least :data:`MIN_AIRSPEED_M_S`.
Sensor noise
    Gaussian white noise of standard deviation σ plus a constant bias, per group (position m,
    velocity m/s, attitude rad, body rates rad/s) and axis, seeded: the offsets n added to the
    state the controller reads, x̂ = x + n (docs/theory.md §7.3).  One sample per vehicle step h
    (a 1 kHz sensor by default), independent across steps and axes; the stream does not depend
    on how it is drawn in chunks, so the real-time vehicle (one step at a time) and the simulator
    (a block at a time) read the same noise.

All generators are deterministic for a seed and pure: no I/O, no clocks, no module state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wavehil.shared.config import parse_sensor_noise_text

__all__ = [
    "MIN_AIRSPEED_M_S",
    "DrydenTurbulence",
    "Gust",
    "SensorNoise",
    "SensorNoiseSpec",
    "TurbulenceLevel",
    "WindField",
    "WindSpec",
    "air_from_config",
    "dryden_parameters",
    "dryden_psd",
    "noise_from_config",
    "parse_sensor_noise",
]

FT = 0.3048  # m
KT = 0.514444  # m/s
#: The convection speed of frozen turbulence past a hovering vehicle, when the mean wind is slower [m/s].
MIN_AIRSPEED_M_S = 5.0
#: The Dryden low-altitude forms hold from 10 ft up; a vehicle near the ground uses them at 10 ft.
MIN_ALTITUDE_FT = 10.0


class TurbulenceLevel(Enum):
    """Dryden intensities by the wind at 20 ft, W₂₀ (MIL-HDBK-1797): 15, 30, 45 kt."""

    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"

    @property
    def w20_m_s(self) -> float:
        return {"light": 15.0, "moderate": 30.0, "severe": 45.0}[self.value] * KT


def _vector3(value: ArrayLike, name: str) -> NDArray[np.float64]:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be three finite numbers N,E,D, got {value!r}")
    return v


def dryden_parameters(level: TurbulenceLevel, altitude_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(σ_u, σ_v, σ_w) [m/s] and (L_u, L_v, L_w) [m] of the low-altitude Dryden model at ``altitude_m``."""
    if not (math.isfinite(altitude_m) and altitude_m >= 0):
        raise ValueError(f"altitude must be finite and >= 0 m, got {altitude_m!r}")
    h = max(altitude_m / FT, MIN_ALTITUDE_FT)
    base = 0.177 + 0.000823 * h
    sigma_w = 0.1 * level.w20_m_s
    sigma_uv = sigma_w / base**0.4
    length_uv = h / base**1.2 * FT
    return np.array([sigma_uv, sigma_uv, sigma_w]), np.array([length_uv, length_uv, h * FT])


def dryden_psd(omega: ArrayLike, sigma: float, length_m: float, airspeed_m_s: float, component: str) -> NDArray:
    """One-sided Dryden PSD Φ(ω) [(m/s)²/(rad/s)] of component ``"u"`` or ``"v"``/``"w"``; ∫₀^∞ Φ dω = σ²."""
    x = np.asarray(omega, dtype=np.float64) * length_m / airspeed_m_s
    scale = sigma**2 * length_m / (math.pi * airspeed_m_s)
    if component == "u":
        return 2.0 * scale / (1.0 + x**2)
    if component in ("v", "w"):
        return scale * (1.0 + 3.0 * x**2) / (1.0 + x**2) ** 2
    raise ValueError(f"component must be 'u', 'v' or 'w', got {component!r}")


class DrydenTurbulence:
    """Exact discrete-time Dryden turbulence at a fixed sample interval ``dt``; see the module docstring.

    :meth:`next` returns the next ``n`` samples as an (n, 3) array in the mean-wind frame (u, v, w);
    :meth:`to_ned` turns them into N, E, D.
    """

    def __init__(
        self,
        level: TurbulenceLevel,
        dt: float,
        seed: int = 0,
        altitude_m: float = 10.0,
        airspeed_m_s: float = MIN_AIRSPEED_M_S,
        heading_rad: float = 0.0,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if not (math.isfinite(airspeed_m_s) and airspeed_m_s > 0):
            raise ValueError(f"airspeed must be finite and > 0, got {airspeed_m_s!r}")
        self.level = level
        self.dt = float(dt)
        self.airspeed_m_s = float(airspeed_m_s)
        self.sigma, self.length_m = dryden_parameters(level, altitude_m)
        self.heading_rad = float(heading_rad)
        self._rng = np.random.default_rng(seed)
        # u: AR(1), correlation e^(−V dt/L_u), stationary variance σ_u²
        self._phi_u = math.exp(-self.airspeed_m_s * self.dt / self.length_m[0])
        self._u = self.sigma[0] * self._rng.standard_normal()
        # v, w: x'' + 2a x' + a² x = white (unit intensity), y = (σ/√a)(a² x + √3 a x'), a = V/L
        self._A: list[NDArray[np.float64]] = []
        self._Lq: list[NDArray[np.float64]] = []
        self._C: list[NDArray[np.float64]] = []
        self._x: list[NDArray[np.float64]] = []
        for k in (1, 2):
            a = self.airspeed_m_s / self.length_m[k]
            h = self.dt
            e = math.exp(-a * h)
            A = e * np.array([[1.0 + a * h, h], [-(a**2) * h, 1.0 - a * h]])
            P = np.diag([1.0 / (4.0 * a**3), 1.0 / (4.0 * a)])
            Q = P - A @ P @ A.T
            self._A.append(A)
            self._Lq.append(_cholesky2(0.5 * (Q + Q.T)))
            self._C.append(self.sigma[k] / math.sqrt(a) * np.array([a**2, math.sqrt(3.0) * a]))
            self._x.append(np.linalg.cholesky(P) @ self._rng.standard_normal(2))

    def next(self, n: int) -> NDArray[np.float64]:
        """The next ``n`` samples (u, v, w) [m/s], one per ``dt`` (chunking does not change them)."""
        out = np.empty((n, 3))
        noise = self._rng.standard_normal((n, 5))
        phi, gain = self._phi_u, self.sigma[0] * math.sqrt(1.0 - self._phi_u**2)
        u = self._u
        col = out[:, 0]
        for i, z in enumerate(noise[:, 0].tolist()):
            col[i] = u
            u = phi * u + gain * z
        self._u = u
        for k in (1, 2):
            (a11, a12), (a21, a22) = self._A[k - 1].tolist()
            (l11, _), (l21, l22) = self._Lq[k - 1].tolist()
            c1, c2 = self._C[k - 1].tolist()
            x1, x2 = self._x[k - 1].tolist()
            col = out[:, k]
            for i, (z1, z2) in enumerate(noise[:, 2 * k - 1 : 2 * k + 1].tolist()):
                col[i] = c1 * x1 + c2 * x2
                x1, x2 = a11 * x1 + a12 * x2 + l11 * z1, a21 * x1 + a22 * x2 + l21 * z1 + l22 * z2
            self._x[k - 1] = np.array([x1, x2])
        return out

    def to_ned(self, uvw: NDArray[np.float64]) -> NDArray[np.float64]:
        """(u, v, w) in the mean-wind frame → (N, E, D): u along the heading, v to its right, w down."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        ned = np.empty_like(uvw)
        ned[:, 0] = c * uvw[:, 0] - s * uvw[:, 1]
        ned[:, 1] = s * uvw[:, 0] + c * uvw[:, 1]
        ned[:, 2] = uvw[:, 2]
        return ned


def _cholesky2(Q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Lower Cholesky factor of a 2×2 covariance that may be singular within rounding."""
    q11 = max(Q[0, 0], 0.0)
    l11 = math.sqrt(q11)
    l21 = Q[1, 0] / l11 if l11 > 0 else 0.0
    l22 = math.sqrt(max(Q[1, 1] - l21**2, 0.0))
    return np.array([[l11, 0.0], [l21, l22]])


@dataclass(frozen=True)
class Gust:
    """A 1−cos gust: zero before ``start_s``, peak ``peak`` (NED m/s) at start_s + duration_s/2, zero after."""

    start_s: float
    duration_s: float
    peak: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"gust start must be finite and >= 0 s, got {self.start_s!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"gust duration must be finite and > 0 s, got {self.duration_s!r}")
        object.__setattr__(self, "peak", tuple(float(x) for x in _vector3(self.peak, "gust peak")))

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """The gust's air velocity (n, 3) [m/s] at times ``t`` [s]."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        phase = (t - self.start_s) / self.duration_s
        shape = np.where((phase >= 0) & (phase <= 1), 0.5 * (1.0 - np.cos(2.0 * math.pi * phase)), 0.0)
        return shape[:, None] * np.asarray(self.peak)[None, :]


@dataclass(frozen=True)
class WindSpec:
    """What the air does: steady NED wind [m/s], gusts, Dryden turbulence (None: calm), and its seed."""

    steady: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: tuple[Gust, ...] = ()
    turbulence: TurbulenceLevel | None = None
    seed: int = 0
    altitude_m: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "steady", tuple(float(x) for x in _vector3(self.steady, "wind")))
        object.__setattr__(self, "gusts", tuple(self.gusts))
        if self.turbulence is not None and not isinstance(self.turbulence, TurbulenceLevel):
            object.__setattr__(self, "turbulence", TurbulenceLevel(self.turbulence))

    @property
    def calm(self) -> bool:
        return not any(self.steady) and not self.gusts and self.turbulence is None


class WindField:
    """The air's NED velocity at the plant's steps: steady + gusts + turbulence, ``next(n)`` at a time."""

    def __init__(self, spec: WindSpec, dt: float) -> None:
        self.spec = spec
        self.dt = float(dt)
        self.steps = 0
        self.turbulence: DrydenTurbulence | None = None
        if spec.turbulence is not None:
            horizontal = math.hypot(spec.steady[0], spec.steady[1])
            heading = math.atan2(spec.steady[1], spec.steady[0]) if horizontal > 0 else 0.0
            self.turbulence = DrydenTurbulence(
                spec.turbulence,
                dt,
                seed=spec.seed,
                altitude_m=spec.altitude_m,
                airspeed_m_s=max(float(np.linalg.norm(spec.steady)), MIN_AIRSPEED_M_S),
                heading_rad=heading,
            )

    def next(self, n: int) -> NDArray[np.float64]:
        """Air velocity (n, 3) [m/s NED] at the next ``n`` steps (t = steps·dt, …)."""
        t = (self.steps + np.arange(n)) * self.dt
        self.steps += n
        wind = np.broadcast_to(np.asarray(self.spec.steady), (n, 3)).copy()
        for gust in self.spec.gusts:
            wind += gust.at(t)
        if self.turbulence is not None:
            wind += self.turbulence.to_ned(self.turbulence.next(n))
        return wind


@dataclass(frozen=True)
class SensorNoiseSpec:
    """Standard deviations and biases of the state the controller reads (0: exact), per group.

    ``position`` m, ``velocity`` m/s, ``attitude`` rad (φ, θ, ψ), ``rate`` rad/s (p, q, r); each
    bias is three numbers (one per axis) added to every reading.
    """

    position: float = 0.0
    velocity: float = 0.0
    attitude: float = 0.0
    rate: float = 0.0
    position_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "attitude", "rate"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"sensor noise {name} must be a finite standard deviation >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
            bias = f"{name}_bias"
            object.__setattr__(self, bias, tuple(float(x) for x in _vector3(getattr(self, bias), bias)))

    @property
    def sigmas(self) -> NDArray[np.float64]:
        """σ of the 12 readings: position (3), velocity (3), attitude (3), rates (3)."""
        return np.repeat([self.position, self.velocity, self.attitude, self.rate], 3)

    @property
    def biases(self) -> NDArray[np.float64]:
        return np.concatenate([self.position_bias, self.velocity_bias, self.attitude_bias, self.rate_bias])

    @property
    def exact(self) -> bool:
        return not np.any(self.sigmas) and not np.any(self.biases)


@dataclass
class SensorNoise:
    """Offsets (n, 12) to add to the readings position, velocity, attitude, rates at the next n steps.

    Every step draws twelve standard normals whatever the σ (a group with σ = 0 reads its bias
    exactly), so switching one group on does not change another's stream.
    """

    spec: SensorNoiseSpec
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.spec.seed)

    def next(self, n: int) -> NDArray[np.float64]:
        return self.spec.biases[None, :] + self._rng.standard_normal((n, 12)) * self.spec.sigmas[None, :]

    def fill(self, out: NDArray[np.float64]) -> None:
        """Write the next ``len(out)`` steps' offsets into ``out`` (n, 12): :meth:`next` without a new array."""
        self._rng.standard_normal(out=out)
        out *= self.spec.sigmas[None, :]
        out += self.spec.biases[None, :]


def air_from_config(
    wind: ArrayLike,
    gusts: tuple[tuple[float, float, float, float, float], ...],
    turbulence: str,
    seed: int,
    period_s: float,
) -> WindField | None:
    """The wind field a loop configuration asks for (its ``wind``, ``gusts``, ``turbulence``,
    ``turbulence_seed``), sampled at the network period; None for calm air."""
    spec = WindSpec(
        steady=tuple(float(x) for x in np.asarray(wind, dtype=np.float64).reshape(3)),  # type: ignore[arg-type]
        gusts=tuple(Gust(g[0], g[1], (g[2], g[3], g[4])) for g in gusts),
        turbulence=None if turbulence == "none" else TurbulenceLevel(turbulence),
        seed=seed,
    )
    return None if spec.calm else WindField(spec, period_s)


# --------------------------------------------------------------------------- text forms
# (wind, gusts and sensor noise are read by the loop configuration's flags, shared/config.py: one parser each)


def parse_sensor_noise(text: str, seed: int = 0) -> SensorNoiseSpec:
    """``"position=0.02,velocity=0.05,attitude=0.005,rate=0.01"`` (σ each) and ``KEY_bias=X/Y/Z``
    entries → :class:`SensorNoiseSpec`; unnamed groups are exact.  The text is read by the parser of
    ``--sensor-noise`` (:func:`wavehil.shared.config.parse_sensor_noise_text`); ValueError names the entry."""
    return SensorNoiseSpec(seed=seed, **parse_sensor_noise_text(text))  # type: ignore[arg-type]


def noise_from_config(text: str, seed: int) -> SensorNoise | None:
    """The sensor noise a loop configuration asks for (its ``sensor_noise``, ``sensor_noise_seed``);
    None for exact sensors."""
    spec = parse_sensor_noise(text, seed)
    return None if spec.exact else SensorNoise(spec)
