"""Operator input of the dashboard, validated and turned into messages: no Textual, no Zenoh.

:class:`Commands` validates what the operator typed and builds the messages the dashboard
sends, each as a ``(key, payload)`` pair: setpoints (SET_POSITION_TARGET_LOCAL_NED, checked
with :class:`wavehil.groundstation.setpoint.SetpointLimits` before anything is sent),
impairments (WAVEHIL_LINK_CONFIG) and controller switches (WAVEHIL_MODE).  A
:class:`Publisher` is anything with ``publish(key, payload)``: the Zenoh feed in production,
a recorder in tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.shared.mavcodes import direction_code
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.transport import Keys

__all__ = [
    "Commands",
    "Impairment",
    "Publisher",
    "RecordingPublisher",
    "parse_blackout",
    "parse_impairment",
    "parse_setpoint_fields",
]


class Publisher(Protocol):
    """Where commands go: the Zenoh feed, or a recorder in tests."""

    def publish(self, key: str, payload: bytes) -> None: ...


class RecordingPublisher:
    """A :class:`Publisher` that keeps every ``(key, payload)`` (tests, dry runs)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def publish(self, key: str, payload: bytes) -> None:
        self.sent.append((key, bytes(payload)))


def _number(label: str, text: str) -> float:
    s = str(text).strip()
    if not s:
        raise ValueError(f"{label} is empty")
    try:
        x = float(s)
    except ValueError:
        raise ValueError(f"{label} {s!r} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{label} must be finite, got {s!r}")
    return x


def parse_setpoint_fields(n: str, e: str, d: str, yaw_deg: str) -> tuple[float, float, float, float]:
    """Parse the form's four texts into (N, E, D [m], yaw [rad]); yaw is typed in degrees.

    Raises
    ------
    ValueError
        Naming the field, for empty, non-numeric or non-finite text ("nan", "inf").

    Examples
    --------
    >>> parse_setpoint_fields("1", "0.5", "-1", "90")[3] == math.pi / 2
    True
    """
    return (_number("N", n), _number("E", e), _number("D", d), math.radians(_number("yaw", yaw_deg)))


@dataclass(frozen=True)
class Impairment:
    """Parsed impairment form: only the fields that were filled in are set."""

    delay_ms: float | None = None
    jitter_ms: float | None = None
    loss: float | None = None  # probability 0..1 (typed as %)

    def fields(self) -> dict:
        return {
            k: v
            for k, v in (("delay_ms", self.delay_ms), ("jitter_ms", self.jitter_ms), ("loss", self.loss))
            if v is not None
        }


MAX_DELAY_MS = 10000.0
MAX_BLACKOUT_S = 600.0


def parse_impairment(delay_ms: str = "", jitter_ms: str = "", loss_pct: str = "") -> Impairment:
    """Parse the impairment form (empty fields are left unchanged).

    Raises
    ------
    ValueError
        For a non-numeric or out-of-range value (delay and jitter 0..10000 ms, loss 0..100 %),
        or when every field is empty.
    """
    out = {}
    for label, text, hi, key, scale in (
        ("delay", delay_ms, MAX_DELAY_MS, "delay_ms", 1.0),
        ("jitter", jitter_ms, MAX_DELAY_MS, "jitter_ms", 1.0),
        ("loss %", loss_pct, 100.0, "loss", 0.01),
    ):
        if str(text).strip():
            x = _number(label, text)
            if not 0.0 <= x <= hi:
                raise ValueError(f"{label} must be in 0..{hi:g}, got {x:g}")
            out[key] = x * scale
    if not out:
        raise ValueError("type a delay, jitter or loss first")
    return Impairment(**out)


def parse_blackout(text: str) -> float:
    """Blackout length in seconds from the form (default 2 s when empty)."""
    if not str(text).strip():
        return 2.0
    x = _number("blackout", text)
    if not 0.0 < x <= MAX_BLACKOUT_S:
        raise ValueError(f"blackout must be in (0, {MAX_BLACKOUT_S:g}] s, got {x:g}")
    return x


#: Gilbert–Elliott burst preset: P(G→B) 5 %, P(B→G) 30 % per packet, all lost in Bad:
#: mean loss 14.3 %, mean burst 3.3 packets (66 ms at T_N = 20 ms).
GE_PRESET = {"ge_p": 0.05, "ge_r": 0.3, "ge_loss_bad": 1.0, "ge_loss_good": 0.0}


class Commands:
    """Build validated commands as ``(key, payload)`` pairs.

    Parameters
    ----------
    keys : Keys
    limits : SetpointLimits
        Applied to every setpoint before it is built (the ground station checks again).
    home : (n, e, d, yaw)
        "Go home" target (validated like any setpoint).
    """

    def __init__(
        self,
        keys: Keys,
        limits: SetpointLimits | None = None,
        home=(0.0, 0.0, 0.0, 0.0),
        endpoint: MavEndpoint | None = None,
    ) -> None:
        self.keys = keys
        self.limits = limits or SetpointLimits(min_altitude_m=-5.0)
        self.home = tuple(float(x) for x in home)
        # ``endpoint``: one with a signer when the system signs (see wavehil.shared.signing)
        self.ep = endpoint if endpoint is not None else MavEndpoint(system_id=255, component_id=192)
        self.commanded: tuple | None = None  # last setpoint we sent
        self.commanded_t = -math.inf

    def current_setpoint(self, reported, now: float, fresh_s: float = 2.0) -> tuple:
        """The setpoint nudges start from: ours if sent in the last ``fresh_s`` s, else the
        ground station's report, else ours, else home."""
        if self.commanded is not None and (reported is None or now - self.commanded_t < fresh_s):
            return self.commanded
        if reported is not None and all(math.isfinite(x) for x in reported):
            return tuple(reported)
        return self.commanded if self.commanded is not None else self.home

    def check_setpoint(self, value, current) -> tuple:
        """Validated (yaw wrapped near ``current``) or ValueError saying why."""
        return self.limits.check(value, current)

    def setpoint(self, value, current, now: float) -> tuple[str, bytes]:
        """Validate ``value`` against ``current`` and build SET_POSITION_TARGET_LOCAL_NED."""
        n, e, d, yaw = self.check_setpoint(value, current)
        ms = int(max(now, 0.0) * 1000) & 0xFFFFFFFF
        frame = self.ep.set_position_target_local_ned(ms, self.keys.vehicle_id, n, e, d, yaw)
        self.commanded = (n, e, d, yaw)
        self.commanded_t = now
        return self.keys.setpoint, frame

    def nudge(self, delta, reported, now: float) -> tuple[str, bytes]:
        cur = self.current_setpoint(reported, now)
        target = tuple(c + dc for c, dc in zip(cur, delta))
        return self.setpoint(target, cur, now)

    def go_home(self, reported, now: float) -> tuple[str, bytes]:
        return self.setpoint(self.home, self.current_setpoint(reported, now), now)

    def link(self, direction: str, **fields) -> tuple[str, bytes]:
        """WAVEHIL_LINK_CONFIG for ``direction`` (up, down, both) changing only ``fields``."""
        frame = self.ep.link_config(vehicle_id=self.keys.vehicle_id, direction=direction_code(direction), **fields)
        return self.keys.netem_control, frame

    def impairment(self, direction: str, imp: Impairment) -> tuple[str, bytes]:
        return self.link(direction, **imp.fields())

    def burst(self, direction: str) -> tuple[str, bytes]:
        return self.link(direction, **GE_PRESET)

    def blackout(self, direction: str, seconds: float) -> tuple[str, bytes]:
        return self.link(direction, blackout_s=float(seconds))

    def reset_link(self, direction: str) -> tuple[str, bytes]:
        return self.link(direction, reset=True)

    def controller(self, name: str) -> tuple[str, bytes]:
        return self.keys.mode, self.ep.mode(self.keys.vehicle_id, controller=name)
