"""The wire codes of the option enums: one table per WAVEHIL_* enum of the dialect.

Each table is built from the project's enum (:mod:`wavehil.shared.options`,
:mod:`wavehil.shared.receivers`) ordered by the codes of the matching enum in
``shared/mavlink/wavehil.xml``; a name on one side without its match on the other fails at
import.  ``controller_code("passive")`` / ``controller_name(0)`` and their siblings convert.
"""

from __future__ import annotations

from typing import Any

from wavehil.shared.mavlink import wavelink_v20 as mav
from wavehil.shared.options import ControllerKind, FailsafeAction, JitterDist, ModelVariant, Verdict, choices
from wavehil.shared.receivers import ReceiverPolicy
from wavehil.shared.samples import Direction

__all__ = [
    "CONTROLLERS",
    "DIRECTIONS",
    "FAILSAFES",
    "JITTER_DISTS",
    "MODELS",
    "RECEIVERS",
    "UNCHANGED_U8",
    "UNCHANGED_U16",
    "VERDICTS",
    "controller_code",
    "controller_name",
    "direction_code",
    "direction_name",
    "enum_code",
    "enum_name",
    "failsafe_code",
    "failsafe_name",
    "jitter_dist_code",
    "jitter_dist_name",
    "model_code",
    "model_name",
    "receiver_code",
    "receiver_name",
    "verdict_code",
    "verdict_name",
]


def _wire_names(xml_enum: str, values) -> tuple[str, ...]:
    """The project names ``values`` ordered by their wire code in the dialect's ``xml_enum``.

    An entry ``WAVEHIL_X_FLY_AWAY`` matches the name ``"fly-away"`` (upper case, ``-`` as ``_``).
    The dialect and the project must list the same names, codes 0..n-1: this is checked at
    import, so an edit of either side that is not mirrored in the other fails loudly.
    """
    xml = {v: e.name for v, e in mav.enums[xml_enum].items() if not e.name.endswith("_ENUM_END")}
    by_entry = {f"{xml_enum}_{_norm(str(n)).upper()}": str(n) for n in values}
    if sorted(xml) != list(range(len(xml))) or set(xml.values()) != set(by_entry):
        raise ImportError(
            f"{xml_enum} in wavehil.xml {sorted(xml.values())} differs from the project's "
            f"names {sorted(by_entry)}: update the dialect or the enum"
        )
    return tuple(by_entry[xml[code]] for code in range(len(xml)))


def _norm(name: str) -> str:
    return name.strip().lower().replace("-", "_")


#: Names used throughout the project, from their enums (wavehil.shared.options,
#: wavehil.shared.receivers), indexed by the wire code of the matching WAVEHIL_* enum.
CONTROLLERS: tuple[str, ...] = _wire_names("WAVEHIL_CONTROLLER", choices(ControllerKind))
RECEIVERS: tuple[str, ...] = _wire_names("WAVEHIL_RECEIVER", choices(ReceiverPolicy))
MODELS: tuple[str, ...] = _wire_names("WAVEHIL_MODEL", choices(ModelVariant))
VERDICTS: tuple[str, ...] = _wire_names("WAVEHIL_VERDICT", choices(Verdict))
JITTER_DISTS: tuple[str, ...] = _wire_names("WAVEHIL_JITTER_DIST", choices(JitterDist))
FAILSAFES: tuple[str, ...] = _wire_names("WAVEHIL_FAILSAFE", choices(FailsafeAction))
#: Direction has no project enum for "both" (shared.samples.Direction is a packet's up/down).
DIRECTIONS: tuple[str, ...] = _wire_names("WAVEHIL_DIRECTION", [d.name.lower() for d in Direction] + ["both"])

_ENUM_TABLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "controller": ("WAVEHIL_CONTROLLER", CONTROLLERS),
    "receiver": ("WAVEHIL_RECEIVER", RECEIVERS),
    "model": ("WAVEHIL_MODEL", MODELS),
    "verdict": ("WAVEHIL_VERDICT", VERDICTS),
    "jitter_dist": ("WAVEHIL_JITTER_DIST", JITTER_DISTS),
    "failsafe": ("WAVEHIL_FAILSAFE", FAILSAFES),
    "direction": ("WAVEHIL_DIRECTION", DIRECTIONS),
}

#: Wire value meaning "leave unchanged" in WAVEHIL_MODE (controller, receiver)
#: and in its uint16 field playout_d.
UNCHANGED_U8 = 255
UNCHANGED_U16 = 65535


def enum_name(kind: str, code: int) -> str:
    """Return the project name of a wire enum code.

    ``kind`` is one of ``controller``, ``receiver``, ``model``, ``verdict``,
    ``jitter_dist``, ``failsafe``, ``direction``. Names are the project's spellings
    (``wavehil.shared.options.Verdict`` values, e.g. ``"fly-away"``).

    Raises
    ------
    ValueError
        For an unknown kind or code.

    Examples
    --------
    >>> enum_name("verdict", 4), enum_name("receiver", 3)
    ('fly-away', 'hold_last')
    """
    try:
        names = _ENUM_TABLES[kind][1]
    except KeyError:
        raise ValueError(f"unknown enum kind {kind!r}; one of {sorted(_ENUM_TABLES)}") from None
    if isinstance(code, bool) or not isinstance(code, int) or not 0 <= code < len(names):
        raise ValueError(f"{kind} code must be an integer in 0..{len(names) - 1}, got {code!r}")
    return names[code]


def enum_code(kind: str, value: Any) -> int:
    """Return the wire code of a name (or pass a valid code through).

    Accepts a string (case-insensitive; ``-`` and ``_`` are equivalent, so
    ``"fly_away"`` and ``"fly-away"`` both work), an ``enum.Enum`` member whose
    value is such a string (``ControllerKind.NAIVE``, ``ReceiverPolicy.ZERO``,
    ``Verdict.TILT``, ``Direction.DOWN``), or an integer code.

    Raises
    ------
    ValueError
        For an unknown kind, name or code.

    Examples
    --------
    >>> enum_code("controller", "naive"), enum_code("verdict", "FLY_AWAY"), enum_code("model", 1)
    (1, 4, 1)
    """
    try:
        names = _ENUM_TABLES[kind][1]
    except KeyError:
        raise ValueError(f"unknown enum kind {kind!r}; one of {sorted(_ENUM_TABLES)}") from None
    raw = value
    if isinstance(value, int) and not isinstance(value, bool):
        if 0 <= value < len(names):
            return int(value)
        raise ValueError(f"{kind} code must be in 0..{len(names) - 1}, got {raw!r}")
    value = getattr(value, "value", value)
    if isinstance(value, str):
        key = _norm(value)
        for i, n in enumerate(names):
            if _norm(n) == key:
                return i
    raise ValueError(f"unknown {kind} {raw!r}; one of {list(names)}")


def controller_name(code: int) -> str:
    """``WAVEHIL_CONTROLLER`` code -> ``"passive"``/``"naive"`` (``ControllerKind`` values)."""
    return enum_name("controller", code)


def controller_code(name: Any) -> int:
    """``"passive"``/``"naive"`` (or a ``ControllerKind``) -> ``WAVEHIL_CONTROLLER`` code."""
    return enum_code("controller", name)


def receiver_name(code: int) -> str:
    """``WAVEHIL_RECEIVER`` code -> ``ReceiverPolicy`` value (``"zero"``, ``"budget"``, ...)."""
    return enum_name("receiver", code)


def receiver_code(name: Any) -> int:
    """``ReceiverPolicy`` value or member -> ``WAVEHIL_RECEIVER`` code."""
    return enum_code("receiver", name)


def model_name(code: int) -> str:
    """``WAVEHIL_MODEL`` code -> ``"exact"``/``"paper"``."""
    return enum_name("model", code)


def model_code(name: Any) -> int:
    """``"exact"``/``"paper"`` -> ``WAVEHIL_MODEL`` code."""
    return enum_code("model", name)


def verdict_name(code: int) -> str:
    """``WAVEHIL_VERDICT`` code -> ``Verdict`` value (``"ok"``, ..., ``"fly-away"``)."""
    return enum_name("verdict", code)


def verdict_code(name: Any) -> int:
    """``Verdict`` value or member (``"fly_away"`` also accepted) -> ``WAVEHIL_VERDICT`` code."""
    return enum_code("verdict", name)


def jitter_dist_name(code: int) -> str:
    """``WAVEHIL_JITTER_DIST`` code -> ``"uniform"``, ``"normal"``, ``"pareto"``, ``"paretonormal"``."""
    return enum_name("jitter_dist", code)


def jitter_dist_code(name: Any) -> int:
    """Jitter distribution name -> ``WAVEHIL_JITTER_DIST`` code."""
    return enum_code("jitter_dist", name)


def failsafe_name(code: int) -> str:
    """``WAVEHIL_FAILSAFE`` code -> ``FailsafeAction`` value (``"none"``, ``"hold"``, ``"rtl"``, ``"land"``)."""
    return enum_name("failsafe", code)


def failsafe_code(name: Any) -> int:
    """``FailsafeAction`` value or member -> ``WAVEHIL_FAILSAFE`` code."""
    return enum_code("failsafe", name)


def direction_name(code: int) -> str:
    """``WAVEHIL_DIRECTION`` code -> ``"up"``, ``"down"``, ``"both"``."""
    return enum_name("direction", code)


def direction_code(name: Any) -> int:
    """``"up"``/``"down"``/``"both"`` or a :class:`Direction` -> ``WAVEHIL_DIRECTION`` code."""
    return enum_code("direction", name)
