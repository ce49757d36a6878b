"""Trajectory patterns flown by the ground station: one definition for scenarios, dashboard and GCS.

A pattern is a closed lap in the horizontal plane, given as the offset (north, east) [m] from
its centre at a lap phase ``phase`` ∈ [0, 1) (:func:`shape_point`).  Scenario files sample it in
time (:func:`wavehil.app.scenario.expand_trajectory`), the dashboard's presets at evenly spaced
phases (:func:`lap_points`); both call :func:`shape_point`, so the same kind, size and centre give
the same points.

Conventions (NED, seen from above with north up and east right; ``size_m`` is the pattern's
extent along north):

``square``
    Side ``size_m``, centred, from the north-west corner clockwise (NW → NE → SE → SW) at
    constant speed along the perimeter.
``circle``
    Diameter ``size_m``, from the northern point clockwise (north, then east).
``figure8``
    A lemniscate of Gerono through the centre, ``north = (size_m/2)·sin 2π·phase``,
    ``east = (size_m/4)·sin 4π·phase``: ``size_m`` long along north, half as wide along east,
    starting at the centre heading north-east.

The kind names are :class:`TrajectoryKind`; :meth:`TrajectoryKind.parse` also accepts the
spellings ``figure-8`` and ``eight``.  Pure: no I/O.
"""

from __future__ import annotations

import enum
import math

__all__ = ["TrajectoryKind", "lap_points", "shape_point"]


class TrajectoryKind(str, enum.Enum):
    """The trajectory patterns; the value is the canonical name (scenario files, the dashboard)."""

    SQUARE = "square"
    CIRCLE = "circle"
    FIGURE8 = "figure8"

    @classmethod
    def parse(cls, name: TrajectoryKind | str) -> TrajectoryKind:
        """The kind named ``name`` (a kind, its value, or an alias such as ``figure-8``)."""
        if isinstance(name, cls):
            return name
        if isinstance(name, str):
            key = name.strip().lower()
            key = _ALIASES.get(key, key)
            for kind in cls:
                if kind.value == key:
                    return kind
        raise ValueError(
            f"unknown trajectory {name!r}; one of {', '.join(k.value for k in cls)} (also {', '.join(_ALIASES)})"
        )


_ALIASES = {"figure-8": "figure8", "eight": "figure8"}


def shape_point(kind: TrajectoryKind | str, phase: float, size_m: float) -> tuple[float, float]:
    """Offset (north, east) [m] from the centre of pattern ``kind`` at lap phase ``phase``.

    ``phase`` is taken modulo 1 (1.0 is the start point again: every pattern is closed).
    See the module docstring for each kind's size and orientation.
    """
    kind = TrajectoryKind.parse(kind)
    s = phase % 1.0
    if kind is TrajectoryKind.CIRCLE:
        r = size_m / 2.0
        return r * math.cos(2 * math.pi * s), r * math.sin(2 * math.pi * s)
    if kind is TrajectoryKind.FIGURE8:
        return (size_m / 2.0) * math.sin(2 * math.pi * s), (size_m / 4.0) * math.sin(4 * math.pi * s)
    a = size_m / 2.0
    corners = ((a, -a), (a, a), (-a, a), (-a, -a))  # NW, NE, SE, SW
    q = s * 4.0
    k = int(q) % 4
    f = q - int(q)
    (n0, e0), (n1, e1) = corners[k], corners[(k + 1) % 4]
    return n0 + f * (n1 - n0), e0 + f * (e1 - e0)


def lap_points(kind: TrajectoryKind | str, size_m: float, count: int) -> list[tuple[float, float]]:
    """``count + 1`` offsets (north, east) at phases 0, 1/count, …, 1 (one closed lap)."""
    if int(count) != count or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    count = int(count)
    return [shape_point(kind, k / count, size_m) for k in range(count + 1)]
