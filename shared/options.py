"""Option enums of the loop: one place drives the CLI choices, validation and the wire tables."""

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


class ModelVariant(str, enum.Enum):
    """Design model used by the backstepping controller."""

    PAPER = "paper"
    EXACT = "exact"


class FailsafeAction(str, enum.Enum):
    """What the vehicle flies when the downlink has been silent too long."""

    NONE = "none"
    HOLD = "hold"
    RTL = "rtl"
    LAND = "land"


class Discretisation(str, enum.Enum):
    """How the lag compensator is discretised at T_N (docs/theory.md §5.2, §5.3)."""

    TUSTIN = "tustin"
    IPESH = "ipesh"


class JitterDist(str, enum.Enum):
    """Distribution of the netem delay jitter (netem/jitter.py).

    The definition order is the integer code of the impairment kernels (netem/model.py).
    """

    UNIFORM = "uniform"
    NORMAL = "normal"
    PARETO = "pareto"
    PARETONORMAL = "paretonormal"


def choices(enum_cls: type[enum.Enum]) -> list[str]:
    """The values of ``enum_cls`` in definition order (argparse ``choices``, validation lists)."""
    return [member.value for member in enum_cls]
