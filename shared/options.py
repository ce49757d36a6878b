"""Option enums shared by the simulator, the processes and the CLI."""

from __future__ import annotations

import enum


class ControllerKind(str, enum.Enum):
    """Which ground-station loop closes the network.

    PASSIVE: wave variables, the strictly output passive lag (docs/theory.md §1, §5).
    NAIVE: the non-passive baseline — sampled v̄ goes up, ū = −y_c comes down.
    """

    PASSIVE = "passive"
    NAIVE = "naive"


class Verdict(str, enum.Enum):
    """Why a run ended the way it did (readable in summaries and scenarios)."""

    OK = "ok"
    BOUNDED = "bounded"
    NAN = "nan"
    SINGULAR = "singular"
    FLY_AWAY = "fly-away"
    DIVERGING = "diverging"
    TILT = "tilt"

    @property
    def stable(self) -> bool:
        """Bounded (the L2-stability claim): OK, or BOUNDED without tracking."""
        return self in (Verdict.OK, Verdict.BOUNDED)


def choices(enum_cls) -> list[str]:
    return [member.value for member in enum_cls]
