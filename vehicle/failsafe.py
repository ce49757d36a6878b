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

Engagement and hand-back are judged on the *fraction* of periods with a fresh
downlink sample over a sliding window of ``window_s``, not on runs of consecutive
periods, so that they work under loss and jitter (a run of 50 fresh periods in a
row takes about 39 s to come by at 10 % loss, and hours at 20 %):

* engage after ``after_s`` of silence, or when the fresh fraction over the window
  falls below ``engage_fraction`` (a link that delivers almost nothing);
* hand back once a whole window has passed since engaging, the fraction over the
  last window is at least ``recover_fraction`` and the current period is fresh.

``engage_fraction < recover_fraction`` gives hysteresis.  With the defaults
(1 s window, 0.25 / 0.5) a link with up to 50 % loss hands back after about one
window; beyond that the vehicle stays in the failsafe, where a loop without the
network is the better pilot.  Without downlink energy the wave loop lets v̄ relax
towards 0, i.e. the vehicle drifts home at about 0.5 m/s, so the default silence is
short (0.25 s; a silence that long is a ~1e-5 event per period even at 40 %
random loss) and the on-board lag starts where the wave loop left off: its state
is preloaded so that its first command equals ū at the last fresh period
(bumpless transfer).  Pure module: the caller supplies freshness and the vehicle
outputs; it returns the command.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wavehil.shared.config import FreshnessWindow
from wavehil.shared.lag import DiscreteLag, LagGains, lag_coefficients
from wavehil.shared.options import FailsafeAction


class FailsafeState(enum.IntEnum):
    """Matches WAVEHIL_FAILSAFE in the dialect."""

    NONE = 0
    HOLD = 1
    RTL = 2
    LAND = 3


_NOT_ACTIVE = FailsafeState.NONE  # looked up once: an enum member's class attribute costs a lookup per tick
_NO_ACTION = FailsafeAction.NONE
_NDARRAY, _F64 = np.ndarray, np.dtype(np.float64)


def _float_copy(x: ArrayLike) -> NDArray[np.float64]:
    """``np.array(x, dtype=float)``: a float64 array's copy directly (the node's every live period), anything else converted."""
    if type(x) is _NDARRAY and x.dtype is _F64:
        return x.copy(order="K")  # np.array's default layout
    return np.array(x, dtype=float)


class LinkLossFailsafe:
    """Detects link loss from downlink freshness and produces the local command.

    Parameters
    ----------
    action : FailsafeAction
    period_s : float
        T_N; :meth:`tick` is called once per network period.
    after_s : float
        Downlink silence that triggers the failsafe.
    window_s : float
        Sliding window over which the fraction of fresh periods is measured; also the
        least time in the failsafe before handing back.
    engage_fraction, recover_fraction : float
        Engage below ``engage_fraction`` fresh periods over the window; hand back at or
        above ``recover_fraction``; ``0 <= engage_fraction < recover_fraction <= 1``.
    rejoin_s : float
        Longest rejoin phase (see :meth:`tick`): a round trip of the network, with margin.
    gains : LagGains
        Gains of the on-board lag (defaults: the ground station's).
    home : sequence of 3 floats
        Home position (NED) for ``rtl``.
    """

    def __init__(
        self,
        action: FailsafeAction | str = FailsafeAction.HOLD,
        period_s: float = 0.02,
        after_s: float = 0.25,
        window_s: float = 1.0,
        gains: LagGains | None = None,
        home: ArrayLike = (0.0, 0.0, 0.0),
        land_speed_mps: float = 0.5,
        home_radius_m: float = 0.3,
        engage_fraction: float = 0.25,
        recover_fraction: float = 0.5,
        rejoin_s: float = 3.0,
    ) -> None:
        self.action = FailsafeAction(action)
        for name, value in (
            ("period_s", period_s),
            ("after_s", after_s),
            ("window_s", window_s),
            ("rejoin_s", rejoin_s),
            ("land_speed_mps", land_speed_mps),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"failsafe {name} must be finite and > 0, got {value!r}")
        if not (0.0 <= engage_fraction < recover_fraction <= 1.0):
            raise ValueError(
                "failsafe fractions must satisfy 0 <= engage < recover <= 1, "
                f"got engage={engage_fraction!r}, recover={recover_fraction!r}"
            )
        self.period_s = float(period_s)
        self.window_ticks = max(1, int(round(window_s / period_s)))
        self.engage_fraction = float(engage_fraction)
        self.recover_fraction = float(recover_fraction)
        self.live_window = FreshnessWindow(period_s, window_s, after_s)  # samples of the ground's loop
        self.link_window = FreshnessWindow(period_s, window_s, after_s)  # any valid sample, zero waves too
        self.gains = gains or LagGains()
        self.home = np.asarray(home, dtype=float)
        self.land_speed = float(land_speed_mps)
        self.home_radius = float(home_radius_m)
        self.state = FailsafeState.NONE
        self.seen_link = False
        self.ticks_in_state = 0  # periods since the last engagement
        self.rejoin_ticks = -1  # periods in the rejoin phase; -1: not rejoining
        self.rejoin_timeout_ticks = max(1, int(round(rejoin_s / period_s)))
        self.target = np.zeros(4)
        self.last_link_pose = (np.zeros(3), 0.0)  # where the vehicle was at the last valid sample
        self.last_link_command = np.zeros(4)  # ū at the last valid sample (bumpless engagement)
        self.local: _LocalLag | None = None
        self.activations = 0
        self.recoveries = 0

    @property
    def active(self) -> bool:
        return self.state is not _NOT_ACTIVE

    def link_silence_s(self) -> float:
        """Time since the last sample of the ground station's loop."""
        return self.live_window.silent_ticks * self.period_s

    def fresh_fraction(self) -> float:
        """Fraction of periods with a valid downlink sample over the last window."""
        return self.link_window.fraction

    @property
    def rejoining(self) -> bool:
        """The failsafe still flies, but the port's waves already go to the ground station (see :meth:`tick`)."""
        return self.rejoin_ticks >= 0

    def tick(
        self,
        fresh: bool | int,
        position: ArrayLike,
        yaw: float,
        command: ArrayLike | None = None,
        live: bool | None = None,
    ) -> FailsafeState:
        """Advance one network period; ``fresh``: the valid downlink samples that arrived in it (or a bool).

        ``command``: the ū the wave loop applies in this period (remembered at each live
        period for a bumpless engagement; None: zeros).  ``live``: the sample carries the
        ground station's loop, not the zero wave of a paused ground station (None: same
        as ``fresh``, and no rejoin phase).  Silence and the remembered pose count live
        samples; the fractions count every fresh one (they measure the link).

        With ``live`` given (the passive loop), the hand-back has a *rejoin* phase: once
        the link is good the failsafe keeps flying while the vehicle's port already sends
        its waves up (:attr:`rejoining`), and control passes to the wave loop at the first
        live sample, which the ground station computed from those waves; after
        ``rejoin_s`` without one, or a silence, it waits another window.

        Returns the state after this period (the caller asks :meth:`command` when active).
        Nothing happens before the link was seen once: a vehicle waiting for its ground
        station on the pad is not in failsafe.
        """
        is_live = bool(fresh) if live is None else bool(live and fresh)
        active = self.state is not _NOT_ACTIVE
        if is_live:
            self.seen_link = True
            if not active:
                self.last_link_pose = (_float_copy(position), float(yaw))
                self.last_link_command = np.zeros(4) if command is None else _float_copy(command)
        elif not self.seen_link:
            return self.state
        self.live_window.record(fresh if is_live else 0)
        self.link_window.record(fresh)
        self.ticks_in_state += 1
        if self.action is _NO_ACTION:
            return self.state
        if not active:
            window = self.live_window
            if window.outage or (window.full and window.fraction < self.engage_fraction):
                self._engage(*self.last_link_pose)
        elif self.rejoining:
            self.rejoin_ticks += 1
            if is_live:
                self._hand_back()
            elif self.rejoin_ticks >= self.rejoin_timeout_ticks or self.link_window.outage:
                self.rejoin_ticks = -1  # the ground station did not answer: wait another window
                self.ticks_in_state = 0
        elif fresh and self.ticks_in_state >= self.window_ticks and self.link_window.fraction >= self.recover_fraction:
            if live is None:
                self._hand_back()
            else:
                self.rejoin_ticks = 0
        return self.state

    def _hand_back(self) -> None:
        self.state = FailsafeState.NONE
        self.local = None
        self.rejoin_ticks = -1
        self.recoveries += 1
        self.live_window.reset()  # the failsafe's silence is not the loop's link quality

    def _engage(self, position: NDArray[np.float64], yaw: float) -> None:
        self.activations += 1
        self.ticks_in_state = 0
        self.rejoin_ticks = -1
        self.local = _LocalLag(self.gains, self.period_s, self.last_link_command)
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
        return -self.local.step(np.asarray(vbar, dtype=float) - self.target)


class _LocalLag:
    """The on-board lag H (the ground station's, discretised at T_N), y = H(e), with a preloaded state.

    The lag is ``x⁺ = a x + b e``, ``y = c x + d e`` per channel (:class:`DiscreteLag`); its
    state starts at ``x = −ū₀/c`` so that the first output for e = 0 is −ū₀ and the failsafe's
    first command ū = −y equals the wave loop's last ū₀ (no step in ū at engagement).
    """

    def __init__(self, gains: LagGains, period_s: float, command: NDArray[np.float64]) -> None:
        self.a, self.b, self.c, self.d = DiscreteLag(lag_coefficients(gains, period_s), 4).state_space
        self.x = -np.asarray(command, dtype=float) / self.c

    def step(self, e: NDArray[np.float64]) -> NDArray[np.float64]:
        y: NDArray[np.float64] = self.c * self.x + self.d * e
        self.x = self.a * self.x + self.b * e
        return y
