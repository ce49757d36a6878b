"""Link-loss failsafe: what the vehicle does when the ground station is gone.

While valid downlink samples keep arriving the passive wave loop is in control
and this module does nothing, so the passivity argument (Theorem 1) is untouched
while the link is up.  After ``after_s`` seconds without a valid downlink sample
the vehicle closes a *local* loop — the same strictly output passive lag H_sop,
on board, with no network in it, ū = −H(v̄ − x_target) — towards a target chosen
by the configured action:

``hold``  the position and yaw at the last valid downlink sample (the pilot's default);
``rtl``   home (N = E = 0) at the current altitude, then land;
``land``  descend where it is at ``land_speed_mps`` until D = 0.

When samples have been arriving again for ``recover_s`` the passive loop takes
over again.  Pure module: the caller supplies time, freshness and the vehicle
outputs; it returns the command.  Without downlink energy the wave loop lets v̄
relax towards 0, i.e. the vehicle drifts home; so the default timeout is short
(2 s, against PX4's 10 s COM_DL_LOSS_T) and ``hold`` flies back to where the link
was last heard.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wavehil.shared.baseline import NaiveCompensator
from wavehil.shared.lag import LagGains
from wavehil.shared.options import FailsafeAction


class FailsafeState(enum.IntEnum):
    """Matches WAVEHIL_FAILSAFE in the dialect."""

    NONE = 0
    HOLD = 1
    RTL = 2
    LAND = 3


class LinkLossFailsafe:
    """Detects link loss from downlink freshness and produces the local command.

    Parameters
    ----------
    action : FailsafeAction
    period_s : float
        T_N; :meth:`tick` is called once per network period.
    after_s : float
        Downlink silence that triggers the failsafe.
    recover_s : float
        Continuous downlink activity needed to hand control back.
    gains : LagGains
        Gains of the on-board lag (defaults: the ground station's).
    home : sequence of 3 floats
        Home position (NED) for ``rtl``.
    """

    def __init__(
        self,
        action: FailsafeAction | str = FailsafeAction.HOLD,
        period_s: float = 0.02,
        after_s: float = 2.0,
        recover_s: float = 1.0,
        gains: LagGains | None = None,
        home: ArrayLike = (0.0, 0.0, 0.0),
        land_speed_mps: float = 0.5,
        home_radius_m: float = 0.3,
    ) -> None:
        self.action = FailsafeAction(action)
        for name, value in (
            ("period_s", period_s),
            ("after_s", after_s),
            ("recover_s", recover_s),
            ("land_speed_mps", land_speed_mps),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"failsafe {name} must be finite and > 0, got {value!r}")
        self.period_s = float(period_s)
        self.after_ticks = max(1, int(round(after_s / period_s)))
        self.recover_ticks = max(1, int(round(recover_s / period_s)))
        self.gains = gains or LagGains()
        self.home = np.asarray(home, dtype=float)
        self.land_speed = float(land_speed_mps)
        self.home_radius = float(home_radius_m)
        self.state = FailsafeState.NONE
        self.silent_ticks = 0
        self.fresh_run = 0
        self.seen_link = False
        self.target = np.zeros(4)
        self.last_link_pose = (np.zeros(3), 0.0)  # where the vehicle was at the last valid sample
        self.local: NaiveCompensator | None = None
        self.activations = 0
        self.recoveries = 0

    @property
    def active(self) -> bool:
        return self.state is not FailsafeState.NONE

    def link_silence_s(self) -> float:
        return self.silent_ticks * self.period_s

    def tick(self, fresh: bool, position: ArrayLike, yaw: float) -> FailsafeState:
        """Advance one network period; ``fresh`` = a valid downlink sample arrived in it.

        Returns the state after this period (the caller asks :meth:`command` when active).
        Nothing happens before the link was seen once: a vehicle waiting for its ground
        station on the pad is not in failsafe.
        """
        if fresh:
            self.seen_link = True
            self.silent_ticks = 0
            self.fresh_run += 1
            if not self.active:
                self.last_link_pose = (np.array(position, dtype=float), float(yaw))
        else:
            self.silent_ticks += 1
            self.fresh_run = 0
        if self.action is FailsafeAction.NONE or not self.seen_link:
            return self.state
        if not self.active and self.silent_ticks >= self.after_ticks:
            self._engage(*self.last_link_pose)
        elif self.active and self.fresh_run >= self.recover_ticks:
            self.state = FailsafeState.NONE
            self.local = None
            self.recoveries += 1
        return self.state

    def _engage(self, position: NDArray[np.float64], yaw: float) -> None:
        self.activations += 1
        self.local = NaiveCompensator(self.gains, self.period_s, 4)
        self.target = np.array([position[0], position[1], position[2], yaw])
        self.state = {
            FailsafeAction.HOLD: FailsafeState.HOLD,
            FailsafeAction.RTL: FailsafeState.RTL,
            FailsafeAction.LAND: FailsafeState.LAND,
        }[self.action]
        if self.state is FailsafeState.RTL:
            self.target[0:2] = self.home[0:2]

    def command(self, vbar: ArrayLike, position: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
        """ū for the next period from the on-board lag: ū = −H(v̄ − x_target)."""
        if self.state is FailsafeState.RTL:
            if math.hypot(position[0] - self.home[0], position[1] - self.home[1]) < self.home_radius:
                self.state = FailsafeState.LAND
        if self.state is FailsafeState.LAND:
            # D grows towards 0 (the ground) at the landing speed
            self.target[2] = min(0.0, self.target[2] + self.land_speed * self.period_s)
        assert self.local is not None, "command() is asked only while the failsafe is active"
        return -self.local.step(np.asarray(vbar, dtype=float), self.target)
