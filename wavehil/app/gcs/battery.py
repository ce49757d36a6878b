"""An emulated flight battery that drains with thrust (pure: no I/O, no clock).

The vehicle has no battery model of its own; the GCS expects one (BATTERY_STATUS, SYS_STATUS's
battery fields, PX4's low-battery warnings).  :class:`Battery` integrates a current drawn by the
rotors, from their thrusts T_1..T_4 (WAVEHIL_LOOP_STATUS.rotor_thrust) or, without them, the
hover thrust m·g:

    I = I_idle + I_hover · (ΣT / (m g))^(3/2)          (armed; disarmed: I_idle only)

(momentum theory: rotor power ∝ T^(3/2) at constant voltage).  The charge is counted
(coulomb counting, the state of charge q = 1 − consumed / capacity) and the pack voltage is
N_cells · (V_empty + (V_charged − V_empty) · f(q)) − I · R, with f a typical LiPo open-circuit
curve normalised to [0, 1].  PX4's warning levels are BAT_LOW_THR 15 %, BAT_CRIT_THR 7 %,
BAT_EMERGEN_THR 5 %; crossing one is reported once as an event.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

__all__ = ["Battery", "BatteryConfig", "LEVELS"]

#: (state of charge q, normalised open-circuit cell voltage f(q)): a LiPo discharge curve.
_CURVE = ((0.0, 0.0), (0.05, 0.2), (0.1, 0.35), (0.2, 0.5), (0.5, 0.65), (0.8, 0.82), (0.9, 0.9), (1.0, 1.0))
#: (threshold of q, name, STATUSTEXT) of PX4's warning levels, highest first.
LEVELS = (
    (0.15, "low", "Low battery level! Return advised"),
    (0.07, "critical", "Critical battery level! Land soon"),
    (0.05, "emergency", "Emergency battery level! Land now"),
)


@dataclass(frozen=True)
class BatteryConfig:
    """Pack and drain parameters (BAT1_CAPACITY, BAT1_N_CELLS, BAT1_V_CHARGED, BAT1_V_EMPTY …)."""

    capacity_mah: float = 1500.0
    cells: int = 3
    v_charged: float = 4.05  # V per cell, full
    v_empty: float = 3.5  # V per cell, empty
    hover_current_a: float = 6.0  # I_hover: a 0.5 kg quadrotor hovers at about 70 W
    idle_current_a: float = 0.3  # I_idle: electronics
    cell_resistance_ohm: float = 0.015
    hover_thrust_n: float = 0.5 * 9.81  # m g of the default airframe

    def __post_init__(self) -> None:
        for name in ("capacity_mah", "v_charged", "hover_current_a", "hover_thrust_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"battery {name} must be finite and > 0, got {v!r}")
        if not (isinstance(self.cells, int) and self.cells >= 1):
            raise ValueError(f"battery cells must be an integer >= 1, got {self.cells!r}")
        if not (0 < self.v_empty < self.v_charged):
            raise ValueError(f"battery v_empty must be in (0, v_charged), got {self.v_empty!r}")


def _shape(q: float) -> float:
    q = min(max(q, 0.0), 1.0)
    xs = [p[0] for p in _CURVE]
    i = min(max(bisect.bisect_right(xs, q), 1), len(_CURVE) - 1)
    (x0, y0), (x1, y1) = _CURVE[i - 1], _CURVE[i]
    return y0 + (y1 - y0) * (q - x0) / (x1 - x0)


class Battery:
    """See the module docstring.  :meth:`update` once per telemetry sample."""

    def __init__(self, config: BatteryConfig | None = None) -> None:
        self.config = config or BatteryConfig()
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current_a = self.config.idle_current_a
        self.level = "ok"
        self._t: float | None = None

    def reconfigure(self, config: BatteryConfig) -> None:
        """New pack parameters; what was consumed stays consumed."""
        self.config = config

    @property
    def remaining(self) -> float:
        """State of charge q in [0, 1]."""
        return max(0.0, 1.0 - self.consumed_mah / self.config.capacity_mah)

    @property
    def cell_voltage(self) -> float:
        c = self.config
        ocv = c.v_empty + (c.v_charged - c.v_empty) * _shape(self.remaining)
        return max(0.0, ocv - self.current_a * c.cell_resistance_ohm)

    @property
    def voltage(self) -> float:
        return self.cell_voltage * self.config.cells

    def draw(self, thrust_n: float | None, armed: bool) -> float:
        """The current [A] for a total thrust ΣT [N] (None: hover thrust)."""
        c = self.config
        if not armed:
            return c.idle_current_a
        total = c.hover_thrust_n if thrust_n is None or not math.isfinite(thrust_n) else max(thrust_n, 0.0)
        return c.idle_current_a + c.hover_current_a * (total / c.hover_thrust_n) ** 1.5

    def update(self, now: float, thrust_n: float | None, armed: bool) -> str | None:
        """Integrate to ``now``; the warning text when a PX4 warning level is crossed, else None."""
        self.current_a = self.draw(thrust_n, armed)
        if self._t is not None and now > self._t:
            dt = min(now - self._t, 1.0)  # a gap in telemetry is not flown time
            self.consumed_mah += self.current_a * dt / 3.6
            self.energy_j += self.current_a * self.voltage * dt
        self._t = now
        q = self.remaining
        for threshold, name, text in reversed(LEVELS):
            if q <= threshold:
                if name != self.level:
                    self.level = name
                    return text
                return None
        self.level = "ok"
        return None

    @property
    def time_remaining_s(self) -> int:
        """At the present current, until empty."""
        if self.current_a <= 0:
            return 0
        return int(self.remaining * self.config.capacity_mah * 3.6 / self.current_a)
