"""Tell a process that is only late from one that is gone.

A process of the system is *gone* when its Zenoh session is lost (its liveliness
token disappears: kill -9, a clean exit, or a lease that expired).  It is
*stalled* when its session is still up but it has sent nothing for longer than
``stall_after_s`` (SIGSTOP, a starved CPU), and *back* when data flows again.
The Zenoh lease is set longer than the worst starvation the system is meant to
ride out (see ``wavehil.shared.transport.DEFAULT_LEASE_MS``), so a stall shows up here
as ``stalled`` → ``back``, never as ``gone``.

Pure bookkeeping on monotonic times given by the caller: no clocks, no I/O.  The
launcher (``wavehil up``) and the dashboard both use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Silence after which a running process is called stalled.  Every process publishes
#: something at least every 0.1 s (telemetry 50 Hz, ground status 50 Hz, link stats 10 Hz: wavehil.netem.shim
#: Shim.stats_period_s = 0.1 s), so 1 s is ten periods of the slowest of them.
DEFAULT_STALL_AFTER_S = 1.0


@dataclass(frozen=True)
class HealthEvent:
    """One transition: ``kind`` is ``stalled``, ``back``, ``gone`` or ``returned``."""

    t: float
    role: str
    kind: str
    seconds: float = math.nan  # stalled: silence so far; back: the whole silence

    @property
    def text(self) -> str:
        if self.kind == "stalled":
            return f"{self.role} stalled (silent {self.seconds:.1f} s, session up)"
        if self.kind == "back":
            return f"{self.role} back after {self.seconds:.1f} s stalled"
        if self.kind == "gone":
            return f"{self.role} gone (session lost)"
        return f"{self.role} session back"

    @property
    def level(self) -> str:
        return {"stalled": "warning", "back": "ok", "gone": "error", "returned": "ok"}[self.kind]


class StallWatch:
    """States of a fixed set of roles from data receipts and liveliness.

    ``heard(role, t)`` for every message from ``role``; ``presence(roles, t)`` with the
    set of live tokens; ``poll(t)`` returns the transitions since the previous poll.
    A role is judged only once it has been heard: before that it is ``waiting``.
    """

    def __init__(self, roles, stall_after_s: float = DEFAULT_STALL_AFTER_S):
        if not stall_after_s > 0:
            raise ValueError(f"stall_after_s must be > 0, got {stall_after_s!r}")
        self.roles = tuple(roles)
        self.stall_after_s = float(stall_after_s)
        self.last_heard: dict[str, float] = {}
        self.present: dict[str, bool] = {r: False for r in self.roles}
        self._state: dict[str, str] = {r: "waiting" for r in self.roles}
        self._pending: list[HealthEvent] = []
        self.counts: dict[str, dict[str, float]] = {
            r: {"stalls": 0, "longest_stall_s": 0.0, "gone": 0} for r in self.roles
        }

    def state(self, role: str) -> str:
        """``waiting``, ``running``, ``stalled`` or ``gone``."""
        return self._state[role]

    def heard(self, role: str, t: float) -> None:
        if role not in self._state:
            return
        previous = self.last_heard.get(role, t)
        self.last_heard[role] = t
        state = self._state[role]
        if state == "stalled":
            stalled_for = max(t - previous, 0.0)  # the whole silence, not just the part past the threshold
            c = self.counts[role]
            c["longest_stall_s"] = max(c["longest_stall_s"], stalled_for)
            self._emit(HealthEvent(t, role, "back", stalled_for))
            self._state[role] = "running"
        elif state == "waiting":
            self._state[role] = "running"
        elif state == "gone" and self.present[role]:
            self._state[role] = "running"

    def presence(self, roles, t: float) -> None:
        live = set(roles)
        for role in self.roles:
            was, now = self.present[role], role in live
            self.present[role] = now
            if was and not now and self._state[role] in ("running", "stalled"):
                self._state[role] = "gone"
                self.counts[role]["gone"] += 1
                self._emit(HealthEvent(t, role, "gone"))
            elif not was and now and self._state[role] == "gone":
                self._emit(HealthEvent(t, role, "returned"))

    def poll(self, t: float) -> list[HealthEvent]:
        for role in self.roles:
            if self._state[role] != "running":
                continue
            silent = t - self.last_heard.get(role, t)
            if silent > self.stall_after_s:
                self._state[role] = "stalled"
                self.counts[role]["stalls"] += 1
                self._emit(HealthEvent(t, role, "stalled", silent))
        out, self._pending = self._pending, []
        return out

    def _emit(self, event: HealthEvent) -> None:
        self._pending.append(event)

    def summary(self) -> dict:
        return {r: {"state": self._state[r], **self.counts[r]} for r in self.roles}
