"""The loop configuration: one frozen, validated record that both harnesses and every side read.

Resolved once, defaults → scenario file → flags, by whoever starts the loop (``wavehil sim``,
``wavehil up``, a scenario); ``wavehil up`` writes it to ``RUN_DIR/loop.json`` and hands the
file to its children with ``--loop-config``, as it does the links file.  The command-line
flags are generated from :data:`FLAGS`, one table: a flag that is not given leaves the value
alone (its argparse default is ``SUPPRESS``), so "given explicitly" needs no parser internals.

Symbols: ``period_s`` is the network period T_N, ``step_s`` the vehicle step h (T_N = N·h),
``epsilon`` the scattering gain ε of the wave transforms (16)/(17) (default
:data:`~wavehil.shared.lag.DEFAULT_EPSILON` = 0.7, docs/theory.md §1.8; None: K_P + K_I, §1.7),
``kp``/``ki``/``omega_i``/``epsilon_b`` the lag's K_P, K_I, ω_I, ε_b (ISIS-11-104 Sec. IX,
docs/theory.md §5).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .lag import DEFAULT_EPSILON, LagGains, recommended_epsilon
from .options import ControllerKind, Discretisation, FailsafeAction, ModelVariant, choices
from .receivers import ReceiverPolicy

__all__ = [
    "FALSE_ALARM",
    "FLAGS",
    "FreshnessWindow",
    "MIN_SILENCE_S",
    "bounded_float",
    "ConfigError",
    "Flag",
    "LoopConfig",
    "add_loop_config_flags",
    "loop_config_from_args",
    "parse_sensor_noise_text",
    "read_loop_config",
    "sensor_noise_text",
    "write_loop_config",
]


class ConfigError(ValueError):
    """A loop configuration value that cannot be flown; the message names the setting."""


#: The reference shaper's limits: N/E speed [m/s] and acceleration [m/s²], D the same, yaw [rad/s, rad/s²].
SHAPER_FIELDS = (
    "shape_speed_h",
    "shape_accel_h",
    "shape_speed_v",
    "shape_accel_v",
    "shape_yaw_rate",
    "shape_yaw_accel",
)


#: Dryden turbulence intensities (MIL-HDBK-1797), or none.
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")
#: The largest air speed a wind or gust component may have [m/s] (a quadrotor's flight envelope is far below).
MAX_AIR_M_S = 50.0
#: The sensor groups the controller reads (docs/theory.md §7.3) and the largest σ or |bias| each may have:
#: position [m], velocity [m/s], attitude [rad], body rates [rad/s].
SENSOR_GROUPS = {"position": 10.0, "velocity": 10.0, "attitude": 1.0, "rate": 10.0}


def _finite(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _air_vector(value: Any, name: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"{name} must be three numbers N, E, D [m/s], got {value!r}")
    n, e, d = (_finite(x, name) for x in value)
    if max(abs(n), abs(e), abs(d)) > MAX_AIR_M_S:
        raise ConfigError(f"{name} components must be within ±{MAX_AIR_M_S:g} m/s, got {value!r}")
    return (n, e, d)


def parse_sensor_noise_text(text: str) -> dict[str, float | tuple[float, float, float]]:
    """The ``--sensor-noise`` text → σ and bias of every group of :data:`SENSOR_GROUPS` (0 when unnamed).

    ``"none"`` (or empty) is exact; otherwise ``KEY=SIGMA`` and ``KEY_bias=X/Y/Z`` entries separated by
    ``,``, e.g. ``"position=0.02,velocity=0.05,attitude_bias=0.01/0/0"``.  ValueError names the bad entry.
    """
    values: dict[str, float | tuple[float, float, float]] = {}
    for group in SENSOR_GROUPS:
        values[group] = 0.0
        values[group + "_bias"] = (0.0, 0.0, 0.0)
    text = str(text).strip()
    if text.lower() in ("", "none"):
        return values
    seen: set[str] = set()
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = (part.strip() for part in item.partition("="))
        group = key.removesuffix("_bias")
        if not sep or group not in SENSOR_GROUPS:
            raise ValueError(
                f"entries are KEY=SIGMA or KEY_bias=X/Y/Z with KEY one of {', '.join(SENSOR_GROUPS)} "
                f"(or 'none'), got {item!r}"
            )
        if key in seen:
            raise ValueError(f"{key} is given twice")
        seen.add(key)
        limit = SENSOR_GROUPS[group]
        try:
            numbers = [float(x) for x in value.split("/")]
        except ValueError:
            raise ValueError(f"{key} has a bad value {value!r}") from None
        if not all(math.isfinite(x) for x in numbers):
            raise ValueError(f"{key} must be finite, got {value!r}")
        if key.endswith("_bias"):
            if len(numbers) != 3:
                raise ValueError(f"{key} has a bad value {value!r}: expected three numbers X/Y/Z")
            if max(abs(x) for x in numbers) > limit:
                raise ValueError(f"{key} components must be within ±{limit:g}, got {value!r}")
            values[key] = (numbers[0], numbers[1], numbers[2])
        else:
            if len(numbers) != 1:
                raise ValueError(f"{key} has a bad value {value!r}: expected one standard deviation")
            if not 0.0 <= numbers[0] <= limit:
                raise ValueError(f"{key} must be a standard deviation in [0, {limit:g}], got {value!r}")
            values[key] = numbers[0]
    return values


def sensor_noise_text(values: dict[str, float | tuple[float, float, float]]) -> str:
    """The canonical ``--sensor-noise`` text of :func:`parse_sensor_noise_text`'s values ("none": exact).

    Groups in :data:`SENSOR_GROUPS` order, σ then bias, zeros left out, numbers in their shortest exact
    form, so a configuration read back from loop.json is the same value.
    """
    parts = []
    for group in SENSOR_GROUPS:
        sigma = float(values.get(group, 0.0))  # type: ignore[arg-type]
        if sigma:
            parts.append(f"{group}={sigma!r}")
    for group in SENSOR_GROUPS:
        bias = tuple(float(x) for x in values.get(group + "_bias", (0.0, 0.0, 0.0)))  # type: ignore[union-attr]
        if any(bias):
            parts.append(f"{group}_bias=" + "/".join(repr(x) for x in bias))
    return ",".join(parts) or "none"


#: Receiver policies a user may pick; ``hold_last`` is the baseline's own, not an option.
RECEIVER_CHOICES = [p.value for p in ReceiverPolicy if p.passive]


@dataclass(frozen=True)
class LoopConfig:
    """Everything that shapes the closed loop, the same in ``sim``, ``up`` and each process."""

    controller: ControllerKind = ControllerKind.PASSIVE
    receiver: ReceiverPolicy = ReceiverPolicy.BUDGET
    playout_ticks: int = 2
    model: ModelVariant = ModelVariant.EXACT
    # ε matched to the vehicle's end (docs/theory.md §1.8; was K_P + K_I = 6, which None still gives)
    epsilon: float | None = DEFAULT_EPSILON
    period_s: float = 0.02
    step_s: float = 0.001
    discretisation: Discretisation = Discretisation.TUSTIN
    kp: float = 2.0
    ki: float = 4.0
    omega_i: float = 2.0  # was 3 rad/s (docs/theory.md §1.8)
    epsilon_b: float = 0.002
    anti_aliasing: bool = True
    failsafe: FailsafeAction = FailsafeAction.HOLD
    failsafe_after_s: float = 0.25
    failsafe_window_s: float = 1.0
    failsafe_engage_fraction: float = 0.25
    failsafe_recover_fraction: float = 0.5
    telemetry_hz: float = 50.0
    # the ground station's reference shaper (docs/theory.md §2.5): per-axis speed/acceleration limits
    shaper: bool = True
    # ξ anti-windup of the vehicle's command filters (docs/theory.md §2.6): off by default
    anti_windup: bool = False
    shape_speed_h: float = 1.5
    shape_accel_h: float = 1.0
    shape_speed_v: float = 1.0
    shape_accel_v: float = 0.5
    shape_yaw_rate: float = 0.5
    shape_yaw_accel: float = 0.5
    # the air the plant flies in (docs/theory.md §7.2; vehicle/disturbances.py): steady NED wind [m/s],
    # 1−cos gusts (start s, duration s, peak N, E, D m/s), Dryden turbulence and its seed, and the
    # linear drag [N·s/m] that couples the air to the airframe (used only when the air is not calm:
    # calm air is the report's drag-free plant)
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: tuple[tuple[float, float, float, float, float], ...] = ()
    turbulence: str = "none"
    turbulence_seed: int = 0
    drag_ns_m: float = 0.2
    # noise and bias on the state the controller reads (docs/theory.md §7.3; vehicle/disturbances.py), in the
    # --sensor-noise text form ("none": exact), and the seed of its white noise
    sensor_noise: str = "none"
    sensor_noise_seed: int = 0

    def __post_init__(self) -> None:
        for name, enum_cls in (
            ("controller", ControllerKind),
            ("receiver", ReceiverPolicy),
            ("model", ModelVariant),
            ("discretisation", Discretisation),
            ("failsafe", FailsafeAction),
        ):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, enum_cls(value))
            except ValueError:
                raise ConfigError(f"{name} must be one of {', '.join(choices(enum_cls))}, got {value!r}") from None
        if isinstance(self.playout_ticks, bool) or not isinstance(self.playout_ticks, int) or self.playout_ticks < 0:
            raise ConfigError(f"playout delay must be a whole number of ticks >= 0, got {self.playout_ticks!r}")
        for name in (
            "period_s",
            "step_s",
            "kp",
            "ki",
            "omega_i",
            "epsilon_b",
            "failsafe_after_s",
            "failsafe_window_s",
            "failsafe_engage_fraction",
            "failsafe_recover_fraction",
            "telemetry_hz",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.kp < 0:
            raise ConfigError(f"K_P must be >= 0, got {self.kp!r}")
        for name in (
            "period_s",
            "step_s",
            "ki",
            "omega_i",
            "epsilon_b",
            "failsafe_after_s",
            "failsafe_window_s",
            "telemetry_hz",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.failsafe_engage_fraction < self.failsafe_recover_fraction <= 1.0:
            raise ConfigError(
                "failsafe fractions must satisfy 0 <= failsafe_engage_fraction < failsafe_recover_fraction <= 1, "
                f"got {self.failsafe_engage_fraction!r} and {self.failsafe_recover_fraction!r}"
            )
        if self.epsilon is not None:
            if (
                isinstance(self.epsilon, bool)
                or not isinstance(self.epsilon, (int, float))
                or not (math.isfinite(self.epsilon) and self.epsilon > 0)
            ):
                raise ConfigError(f"epsilon (scattering gain ε) must be finite and > 0, got {self.epsilon!r}")
            object.__setattr__(self, "epsilon", float(self.epsilon))
        if not isinstance(self.anti_aliasing, bool):
            raise ConfigError(f"anti_aliasing must be true or false, got {self.anti_aliasing!r}")
        if not isinstance(self.anti_windup, bool):
            raise ConfigError(f"anti_windup must be true or false, got {self.anti_windup!r}")
        self._check_shaper()
        self._check_air()
        self._check_sensors()
        ratio = self.period_s / self.step_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"network period T_N={self.period_s * 1e3:g} ms must be a positive whole multiple "
                f"of the vehicle step h={self.step_s * 1e3:g} ms"
            )

    def _check_shaper(self) -> None:
        if not isinstance(self.shaper, bool):
            raise ConfigError(f"shaper must be true or false, got {self.shaper!r}")
        for name in SHAPER_FIELDS:
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
            object.__setattr__(self, name, float(value))

    def _check_air(self) -> None:
        object.__setattr__(self, "wind", _air_vector(self.wind, "wind"))
        gusts = self.gusts
        if not isinstance(gusts, (list, tuple)):
            raise ConfigError(f"gusts must be a list of (start_s, duration_s, N, E, D), got {gusts!r}")
        checked = []
        for gust in gusts:
            if not isinstance(gust, (list, tuple)) or len(gust) != 5:
                raise ConfigError(f"a gust must be (start_s, duration_s, N, E, D), got {gust!r}")
            start, duration = _finite(gust[0], "gust start"), _finite(gust[1], "gust duration")
            if start < 0 or duration <= 0:
                raise ConfigError(f"a gust needs start >= 0 s and duration > 0 s, got {gust!r}")
            checked.append((start, duration, *_air_vector(gust[2:], "gust peak")))
        object.__setattr__(self, "gusts", tuple(checked))
        if self.turbulence not in TURBULENCE_LEVELS:
            raise ConfigError(f"turbulence must be one of {', '.join(TURBULENCE_LEVELS)}, got {self.turbulence!r}")
        seed = self.turbulence_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"turbulence_seed must be a whole number >= 0, got {seed!r}")
        drag = _finite(self.drag_ns_m, "drag_ns_m")
        if not 0 <= drag <= 100:
            raise ConfigError(f"drag_ns_m must be in [0, 100] N·s/m, got {self.drag_ns_m!r}")
        object.__setattr__(self, "drag_ns_m", drag)

    def _check_sensors(self) -> None:
        if not isinstance(self.sensor_noise, str):
            raise ConfigError(f"sensor_noise must be text such as 'position=0.02,rate=0.01', got {self.sensor_noise!r}")
        try:
            values = parse_sensor_noise_text(self.sensor_noise)
        except ValueError as exc:
            raise ConfigError(f"sensor_noise: {exc}") from None
        object.__setattr__(self, "sensor_noise", sensor_noise_text(values))
        seed = self.sensor_noise_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise ConfigError(f"sensor_noise_seed must be a whole number in [0, 2^63), got {seed!r}")

    @property
    def noisy(self) -> bool:
        """The controller reads the state with noise or bias (docs/theory.md §7.3)."""
        return self.sensor_noise != "none"

    @property
    def lemma1_judged(self) -> bool:
        """Lemma 1's monitor gives a verdict: calm air and exact sensors (docs/theory.md §7.2, §7.3)."""
        return self.calm and not self.noisy

    def sensors_dict(self) -> dict[str, Any] | None:
        """The sensor noise for a run's summary (None when exact), with why Lemma 1 is not judged under it."""
        if not self.noisy:
            return None
        values = parse_sensor_noise_text(self.sensor_noise)
        out: dict[str, Any] = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
        out["text"] = self.sensor_noise
        out["seed"] = self.sensor_noise_seed
        out["lemma1"] = "not judged: the controller's storage is evaluated on the measured state, not the plant's"
        return out

    @property
    def calm(self) -> bool:
        """No wind, gust or turbulence: the plant is the report's, drag-free."""
        return not any(self.wind) and not self.gusts and self.turbulence == "none"

    def air_dict(self) -> dict[str, Any] | None:
        """The air for a run's summary (None when calm), with why Lemma 1 is not judged under it."""
        if self.calm:
            return None
        return {
            "wind": list(self.wind),
            "gusts": [list(g) for g in self.gusts],
            "turbulence": self.turbulence,
            "turbulence_seed": self.turbulence_seed,
            "drag_ns_m": self.drag_ns_m,
            "lemma1": "not judged: the air does work on the vehicle that Lemma 1's supply does not count",
        }

    # ------------------------------------------------------------------ derived
    @property
    def ratio(self) -> int:
        """N = T_N / h, vehicle steps per network period."""
        return int(round(self.period_s / self.step_s))

    @property
    def gains(self) -> LagGains:
        """The lag's gains (K_P, K_I, ω_I, ε_b): the ground station's and the failsafe's, always the same."""
        return LagGains(kp=self.kp, ki=self.ki, omega_i=self.omega_i, epsilon_b=self.epsilon_b)

    @property
    def scattering_gain(self) -> float:
        """ε: the configured one (default 0.7, docs/theory.md §1.8), or K_P + K_I when unset (§1.7)."""
        return self.epsilon if self.epsilon is not None else recommended_epsilon(self.gains)

    @property
    def effective_receiver(self) -> ReceiverPolicy:
        """The receiver both ends run: the configured policy, or ``hold_last`` for the naive baseline."""
        return self.receiver if self.controller is ControllerKind.PASSIVE else ReceiverPolicy.HOLD_LAST

    def replace(self, **changes: Any) -> LoopConfig:
        """A copy with ``changes`` applied and validated; ConfigError for an unknown name."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ConfigError(f"unknown loop setting(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.value if hasattr(value, "value") else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "loop configuration") -> LoopConfig:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected a table of loop settings, got {type(data).__name__}")
        try:
            return cls().replace(**data)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
        except TypeError as exc:  # pragma: no cover - replace() names unknown fields first
            raise ConfigError(f"{source}: {exc}") from None


def write_loop_config(config: LoopConfig, path: str) -> None:
    with open(path, "w") as fh:
        json.dump(config.to_dict(), fh, indent=2)
        fh.write("\n")


def read_loop_config(path: str) -> LoopConfig:
    """The configuration a launcher wrote; ConfigError naming the file and the problem."""
    try:
        with open(path) as fh:
            data = json.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read loop configuration {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not a loop configuration (JSON error at line {exc.lineno}: {exc.msg})") from None
    return LoopConfig.from_dict(data, source=path)


# ---------------------------------------------------------------------- link freshness
#: Probability per period, at a link's measured loss rate, of a silence that may count as an outage.
#: 1e-6 (was 1e-4): at 20 % loss a 90 s run met a run of 6 losses one time in four, and a failsafe
#: engaged and rejoined 20 m from the origin jolts the loop; the receivers' reserve bridges the
#: longer silence instead (docs/theory.md §7.1).
FALSE_ALARM = 1e-6
#: Samples counted in one period (jitter bunches them; duplicates beyond this are not link quality).
SAMPLES_PER_PERIOD = 3
#: Silences of the last this many windows set the least silence that counts as an outage.
GAP_MEMORY_WINDOWS = 5
#: The shortest silence that counts as an outage (never more than ``failsafe_after_s``): longer than
#: the gap a 100 ms step of the delay opens, short enough that the wave loop has not starved for long.
MIN_SILENCE_S = 0.12


class FreshnessWindow:
    """Which of the last ``window_ticks`` periods brought a fresh sample, and what silence is an outage.

    Both nodes use it with the failsafe settings of :class:`LoopConfig`: the vehicle's
    failsafe engages and hands back on it, the ground station pauses its lag on it
    (docs/theory.md §7.1).  Pure: one :meth:`record` per network period.

    At the loss rate p seen over the window a silence of k periods comes by with probability
    p^k per period (for independent losses), so :meth:`outage_ticks` is the least k with
    p^k <= :data:`FALSE_ALARM` plus the longest silence of jitter of the last
    :data:`GAP_MEMORY_WINDOWS` windows (one that ends with two or more samples at once: they were
    late, not lost), and longer than any silence of those windows (bursts of loss), between
    ``min_s`` and ``after_s``; it is re-evaluated only at fresh periods, so the
    silence itself does not raise it.
    """

    def __init__(self, period_s: float, window_s: float, after_s: float, min_s: float = MIN_SILENCE_S) -> None:
        for name, value in (("period_s", period_s), ("window_s", window_s), ("after_s", after_s)):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ConfigError(f"{name} must be finite and > 0, got {value!r}")
        self.window_ticks = max(1, int(round(window_s / period_s)))
        self.after_ticks = max(1, int(round(after_s / period_s)))
        self.min_ticks = min(self.after_ticks, max(1, int(round(min_s / period_s))))
        self._slots = [0] * self.window_ticks
        self.fresh = 0  # samples in the window
        self.ticks = 0  # periods recorded
        self.silent_ticks = 0  # periods since the last fresh one
        self._gaps: list[tuple[int, int, bool]] = []  # (tick it ended, length, of jitter) of the recent silences
        self._outage_ticks = self.after_ticks
        # the loss estimate's k of a full window, by the samples in it (0: no estimate), for window_ticks
        self._k_by_fresh: dict[int, int] = {}
        self._k_window = self.window_ticks

    @property
    def fraction(self) -> float:
        """Samples per period over the last window, at most 1 (over the periods recorded, before a window is full)."""
        return min(1.0, self.fresh / min(max(self.ticks, 1), self.window_ticks))

    @property
    def full(self) -> bool:
        return self.ticks >= self.window_ticks

    def reset(self) -> None:
        """Forget the window (the silence count and the outage threshold stay)."""
        self._slots = [0] * self.window_ticks
        self.fresh = 0
        self.ticks = 0

    def record(self, fresh: int) -> None:
        """One period that brought ``fresh`` valid samples (a bool counts as 0 or 1).

        Samples rather than periods are counted (up to :data:`SAMPLES_PER_PERIOD`), so that
        jitter, which bunches two samples into one period and none into the next, does not
        read as loss.
        """
        if type(fresh) is int and 0 <= fresh <= SAMPLES_PER_PERIOD:  # the common case, already clamped
            count = fresh
        else:
            count = min(max(int(fresh), 0), SAMPLES_PER_PERIOD)
        slots = self._slots
        ticks = self.ticks
        slot = ticks % self.window_ticks
        self.fresh += count - slots[slot]
        slots[slot] = count
        self.ticks = ticks = ticks + 1
        if fresh:
            gaps = self._gaps
            if self.silent_ticks:  # jitter: late samples arriving together after the gap, not lost ones
                gaps.append((ticks, self.silent_ticks, count > 1))
            if gaps:
                horizon = ticks - GAP_MEMORY_WINDOWS * self.window_ticks
                while gaps and gaps[0][0] <= horizon:
                    gaps.pop(0)
            self.silent_ticks = 0
            if not gaps and ticks >= self.window_ticks and self.window_ticks == self._k_window:
                # _threshold's usual case in line (a full window, no recent silence, its k known)
                k = self._k_by_fresh.get(self.fresh)
                if k:
                    self._outage_ticks = min(self.after_ticks, max(self.min_ticks, k, 1))
                    return
            self._outage_ticks = self._threshold()
        else:
            self.silent_ticks += 1

    @staticmethod
    def _loss_k(fresh: int, window: int) -> int:
        """The least k with p^k <= FALSE_ALARM at the loss p of a full window with ``fresh`` samples (0: no estimate)."""
        loss = 1.0 - min(1.0, fresh / window)  # 1 − fraction of a full window
        if loss >= 1.0:
            return 0
        return 1 if loss <= 0.0 else math.ceil(math.log(FALSE_ALARM) / math.log(loss))

    def outage_ticks(self) -> int:
        """The silence, in periods, that counts as an outage on this link."""
        return self._outage_ticks

    @property
    def outage(self) -> bool:
        """The current silence is an outage."""
        return self.silent_ticks >= self._outage_ticks

    def _threshold(self) -> int:
        window = self.window_ticks
        if self.ticks < window:  # not full: no estimate of the link yet
            return self.after_ticks
        if window != self._k_window:
            self._k_by_fresh.clear()
            self._k_window = window
        k = self._k_by_fresh.get(self.fresh)
        if k is None:  # a pure function of the window's samples: computed once per count
            k = self._k_by_fresh[self.fresh] = self._loss_k(self.fresh, window)
        if k == 0:  # nothing in the window: no estimate either
            return self.after_ticks
        gaps = self._gaps
        if not gaps:  # the usual case on a clean link
            return min(self.after_ticks, max(self.min_ticks, k, 1))
        longest = max(length for _, length, _ in gaps)
        jitter = max((length for _, length, late in gaps if late), default=0)
        return min(self.after_ticks, max(self.min_ticks, k + jitter, longest + 1))


# ---------------------------------------------------------------------- flags
def bounded_float(lo: float, hi: float, lo_open: bool = False) -> Callable[[str], float]:
    """A finite float in [lo, hi] (or (lo, hi]): huge or tiny values fail at the flag, not in the math."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if value < lo or value > hi or (lo_open and value == lo):
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"must be in {left}{lo:g}, {hi:g}], got {text!r}")
        return value

    return parse


def _air_flag(text: str) -> tuple[float, float, float]:
    """``N,E,D`` [m/s] for ``--wind``."""
    try:
        return _air_vector([float(x) for x in text.split(",")], "wind")
    except (ValueError, ConfigError) as exc:
        raise argparse.ArgumentTypeError(f"expected N,E,D in m/s, got {text!r} ({exc})") from None


def _gusts_flag(text: str) -> tuple[tuple[float, float, float, float, float], ...]:
    """``START:DURATION:N,E,D`` (s, s, peak m/s), several separated by ``;``, for ``--gust``."""
    gusts: list[tuple[float, float, float, float, float]] = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        fields = part.split(":")
        try:
            if len(fields) != 3:
                raise ValueError("three fields")
            start, duration = float(fields[0]), float(fields[1])
            peak = [float(x) for x in fields[2].split(",")]
            if len(peak) != 3:
                raise ValueError("the peak is N,E,D")
            gusts.append((start, duration, peak[0], peak[1], peak[2]))
            LoopConfig(gusts=tuple(gusts))  # the same checks as a file's
        except (ValueError, ConfigError) as exc:
            raise argparse.ArgumentTypeError(
                f"expected START:DURATION:N,E,D (s, s, m/s), several separated by ';', got {part!r} ({exc})"
            ) from None
    return tuple(gusts)


def _sensor_noise_flag(text: str) -> str:
    """``KEY=SIGMA,KEY_bias=X/Y/Z,…`` or ``none`` for ``--sensor-noise`` (the canonical text)."""
    try:
        return sensor_noise_text(parse_sensor_noise_text(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def seed_arg(text: str) -> int:
    """A random seed flag (``--seed``, ``--turbulence-seed``): a whole number in [0, 2^63)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"seed must be in [0, 2^63), got {text!r}")
    return value


def _ticks(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number of ticks: {text!r}") from None
    if not 0 <= value <= 10000:
        raise argparse.ArgumentTypeError(f"must be in [0, 10000] ticks, got {text!r}")
    return value


@dataclass(frozen=True)
class Flag:
    """One command-line flag of a :class:`LoopConfig` field (``scale`` turns the flag's unit into the field's)."""

    field: str
    flag: str
    parse: Callable[[str], Any] | None
    help: str
    metavar: str | None = None
    choices: tuple[str, ...] | None = None
    scale: float = 1.0


FLAGS: tuple[Flag, ...] = (
    Flag(
        "controller",
        "--controller",
        None,
        "passive: wave variables + strictly output passive lag; "
        "naive: the ordinary networked PI baseline (not passive)",
        choices=tuple(choices(ControllerKind)),
    ),
    Flag("receiver", "--receiver", None, "wave receiver policy of the passive loop", choices=tuple(RECEIVER_CHOICES)),
    Flag("playout_ticks", "--playout-ticks", _ticks, "playout receiver delay in network periods", "D"),
    Flag("model", "--model", None, "design model of the backstepping controller", choices=tuple(choices(ModelVariant))),
    Flag(
        "epsilon",
        "--epsilon",
        bounded_float(1e-6, 1e6),
        "scattering gain ε of the wave transforms (default 0.7, matched to the vehicle)",
        "EPS",
    ),
    Flag("period_s", "--period-ms", bounded_float(0, 10000, lo_open=True), "network period T_N [ms]", "MS", scale=1e-3),
    Flag("step_s", "--step-ms", bounded_float(0.01, 1000), "vehicle step h [ms]", "MS", scale=1e-3),
    Flag(
        "discretisation",
        "--discretisation",
        None,
        "lag compensator discretisation",
        choices=tuple(choices(Discretisation)),
    ),
    Flag("kp", "--kp", bounded_float(0, 1e6), "lag compensator K_P"),
    Flag("ki", "--ki", bounded_float(0, 1e6, lo_open=True), "lag compensator K_I"),
    Flag("omega_i", "--omega-i", bounded_float(0, 1e6, lo_open=True), "lag compensator ω_I [rad/s]"),
    Flag(
        "epsilon_b",
        "--epsilon-b",
        bounded_float(0, 1e3, lo_open=True),
        "lag compensator ε_b, which makes it strictly output passive",
    ),
    Flag("failsafe", "--failsafe", None, "the vehicle's link-loss failsafe", choices=tuple(choices(FailsafeAction))),
    Flag(
        "failsafe_after_s",
        "--failsafe-after-s",
        bounded_float(0, 1e6, lo_open=True),
        "downlink silence that triggers the failsafe [s]",
        "S",
    ),
    Flag(
        "failsafe_window_s",
        "--failsafe-window-s",
        bounded_float(0, 1e6, lo_open=True),
        "window over which the failsafe measures the fraction of fresh downlink periods [s]",
        "S",
    ),
    Flag(
        "failsafe_engage_fraction",
        "--failsafe-engage-fraction",
        bounded_float(0, 1),
        "engage the failsafe when fewer periods than this fraction of the window were fresh",
        "F",
    ),
    Flag(
        "failsafe_recover_fraction",
        "--failsafe-recover-fraction",
        bounded_float(0, 1, lo_open=True),
        "hand back to the wave loop when at least this fraction of the window was fresh",
        "F",
    ),
    Flag(
        "telemetry_hz",
        "--telemetry-hz",
        bounded_float(0, 1000, lo_open=True),
        "telemetry rate of the processes [Hz]",
        "HZ",
    ),
    Flag(
        "shape_speed_h",
        "--shape-speed-h",
        bounded_float(0, 100, lo_open=True),
        "shaper: N and E speed limit [m/s]",
        "MPS",
    ),
    Flag(
        "shape_accel_h",
        "--shape-accel-h",
        bounded_float(0, 100, lo_open=True),
        "shaper: N and E acceleration limit [m/s²]",
        "MPS2",
    ),
    Flag("shape_speed_v", "--shape-speed-v", bounded_float(0, 100, lo_open=True), "shaper: D speed limit [m/s]", "MPS"),
    Flag(
        "shape_accel_v",
        "--shape-accel-v",
        bounded_float(0, 100, lo_open=True),
        "shaper: D acceleration limit [m/s²]",
        "MPS2",
    ),
    Flag(
        "shape_yaw_rate",
        "--shape-yaw-rate",
        bounded_float(0, 100, lo_open=True),
        "shaper: yaw rate limit [rad/s]",
        "RPS",
    ),
    Flag(
        "shape_yaw_accel",
        "--shape-yaw-accel",
        bounded_float(0, 100, lo_open=True),
        "shaper: yaw acceleration limit [rad/s²]",
        "RPS2",
    ),
    Flag("wind", "--wind", _air_flag, "steady wind: the air's N,E,D velocity [m/s]", "N,E,D"),
    Flag(
        "gusts",
        "--gust",
        _gusts_flag,
        "1−cos gusts: START:DURATION:N,E,D (s, s, peak m/s), several separated by ';'",
        "T:D:N,E,D",
    ),
    Flag(
        "turbulence",
        "--turbulence",
        None,
        "Dryden turbulence (MIL-HDBK-1797 low altitude)",
        choices=TURBULENCE_LEVELS,
    ),
    Flag("turbulence_seed", "--turbulence-seed", seed_arg, "seed of the turbulence", "N"),
    Flag(
        "drag_ns_m",
        "--drag",
        bounded_float(0, 100),
        "linear drag coupling the air to the airframe [N·s/m]; calm air flies the report's drag-free plant",
        "NSM",
    ),
    Flag(
        "sensor_noise",
        "--sensor-noise",
        _sensor_noise_flag,
        "noise and bias on the state the controller reads: KEY=SIGMA and KEY_bias=X/Y/Z entries separated "
        "by ',', KEY one of position [m], velocity [m/s], attitude [rad], rate [rad/s]; white per vehicle "
        "step h, e.g. position=0.02,velocity=0.05,attitude_bias=0.01/0/0; none: exact",
        "SPEC",
    ),
    Flag("sensor_noise_seed", "--sensor-noise-seed", seed_arg, "seed of the sensor noise", "N"),
)


def _default_text(flag: Flag) -> str:
    value = getattr(LoopConfig(), flag.field)
    if value is None or value == ():
        return ""
    if isinstance(value, tuple):
        return " (default " + ",".join(f"{x:g}" for x in value) + ")"
    if hasattr(value, "value"):
        value = value.value
    if flag.scale != 1.0:
        value = value / flag.scale
    return f" (default {value:g})" if isinstance(value, float) else f" (default {value})"


def add_loop_config_flags(parser: Any, config_file: bool = True) -> None:
    """Add one flag per :data:`FLAGS` entry (and ``--loop-config FILE``) to ``parser`` or an argument group."""
    for flag in FLAGS:
        kwargs: dict[str, Any] = {
            "dest": "loop_" + flag.field,
            "default": argparse.SUPPRESS,
            "help": flag.help + _default_text(flag),
        }
        if flag.choices is not None:
            kwargs["choices"] = list(flag.choices)
        else:
            kwargs["type"] = flag.parse
            kwargs["metavar"] = flag.metavar or "X"
        parser.add_argument(flag.flag, **kwargs)
    parser.add_argument(
        "--no-anti-aliasing",
        dest="loop_anti_aliasing",
        action="store_false",
        default=argparse.SUPPRESS,
        help="sample without the passive anti-aliasing filter",
    )
    parser.add_argument(
        "--no-shaper",
        dest="loop_shaper",
        action="store_false",
        default=argparse.SUPPRESS,
        help="command the setpoints unshaped (steps as given; big steps saturate the command filters)",
    )
    parser.add_argument(
        "--anti-windup",
        dest="loop_anti_windup",
        action="store_true",
        default=argparse.SUPPRESS,
        help="ξ anti-windup of the command filters: conditional integration that keeps Lemma 1 (off by default)",
    )
    if config_file:
        parser.add_argument(
            "--loop-config",
            metavar="FILE",
            default=None,
            help="start from this loop configuration (JSON, as wavehil up writes it); flags given here override it",
        )


def loop_flag_changes(args: Any) -> dict[str, Any]:
    """The loop settings given explicitly on the command line, in the fields' units."""
    changes: dict[str, Any] = {}
    for flag in FLAGS:
        if hasattr(args, "loop_" + flag.field):
            value = getattr(args, "loop_" + flag.field)
            changes[flag.field] = value * flag.scale if flag.scale != 1.0 else value
    if hasattr(args, "loop_anti_aliasing"):
        changes["anti_aliasing"] = bool(args.loop_anti_aliasing)
    if hasattr(args, "loop_shaper"):
        changes["shaper"] = bool(args.loop_shaper)
    if hasattr(args, "loop_anti_windup"):
        changes["anti_windup"] = bool(args.loop_anti_windup)
    return changes


def loop_config_from_args(args: Any, base: LoopConfig | None = None) -> LoopConfig:
    """Resolve the loop configuration: ``base`` (or ``--loop-config FILE``, or the defaults) → flags.

    Raises ConfigError with a one-line message for a value that cannot be flown.
    """
    if base is None:
        path = getattr(args, "loop_config", None)
        base = read_loop_config(path) if path else LoopConfig()
    return base.replace(**loop_flag_changes(args))


def flag_for(field: str) -> str:
    """The command-line flag of a :class:`LoopConfig` field (for messages)."""
    for flag in FLAGS:
        if flag.field == field:
            return flag.flag
    if field == "anti_aliasing":
        return "--no-anti-aliasing"
    if field == "shaper":
        return "--no-shaper"
    if field == "anti_windup":
        return "--anti-windup"
    raise KeyError(field)
