"""Trajectory presets and the waypoint runner of the dashboard (shapes from :mod:`wavehil.groundstation.trajectory`)."""

from __future__ import annotations

from wavehil.groundstation.trajectory import TrajectoryKind, lap_points

#: The preset patterns (wavehil.groundstation.trajectory), in key order r, o, 8.
PRESETS = tuple(TrajectoryKind)
#: Waypoints per lap of each preset: the square's corners, 16 and 24 points on the curves.
PRESET_POINTS = {TrajectoryKind.SQUARE: 4, TrajectoryKind.CIRCLE: 16, TrajectoryKind.FIGURE8: 24}
#: Dwell per waypoint [s].
PRESET_DWELL_S = {TrajectoryKind.SQUARE: 4.0, TrajectoryKind.CIRCLE: 1.0, TrajectoryKind.FIGURE8: 1.0}
#: Pattern size [m] (wavehil.groundstation.trajectory: square side, circle diameter, figure-8 length).
PRESET_SIZE_M = 3.0

__all__ = ["PRESETS", "PRESET_DWELL_S", "PRESET_POINTS", "PRESET_SIZE_M", "WaypointRunner", "preset_waypoints"]


def preset_waypoints(name, centre, size_m: float = PRESET_SIZE_M) -> list[tuple[float, float, float, float]]:
    """Waypoints of a preset trajectory around ``centre`` (n, e, d, yaw), ending back at it.

    ``name`` is a :class:`~wavehil.groundstation.trajectory.TrajectoryKind` or its name
    (``figure-8`` and ``eight`` are accepted).  One lap of the pattern of
    :func:`wavehil.groundstation.trajectory.shape_point` sampled at ``PRESET_POINTS[kind]``
    evenly spaced phases, its start point repeated at the end, then the centre:
    ``square``: the corners of a square of side size_m from the north-west corner clockwise;
    ``circle``: 16 points on a circle of diameter size_m from its northern point clockwise;
    ``figure-8``: 24 points on a lemniscate of Gerono through the centre, size_m long along
    north and size_m/2 wide along east. Altitude and yaw stay the centre's.
    """
    kind = TrajectoryKind.parse(name)
    n0, e0, d0, yaw0 = (float(x) for x in centre)
    pts = lap_points(kind, float(size_m), PRESET_POINTS[kind])
    out = [(n0 + dn, e0 + de, d0, yaw0) for dn, de in pts]
    out.append((n0, e0, d0, yaw0))
    return out


class WaypointRunner:
    """Steps through a waypoint list, one waypoint every ``dwell_s`` seconds.

    Pure bookkeeping: the app's timer calls :meth:`next`; the runner says which
    waypoint to send (or None when finished).
    """

    def __init__(self) -> None:
        self.waypoints: list[tuple] = []
        self.name = ""
        self.index = -1  # waypoint last sent, -1 = not running
        self.dwell_s = 2.0

    @property
    def active(self) -> bool:
        return 0 <= self.index < len(self.waypoints)

    def load(self, waypoints, name: str = "waypoints", dwell_s: float = 2.0) -> None:
        self.waypoints = [tuple(float(x) for x in w) for w in waypoints]
        self.name = name
        self.dwell_s = float(dwell_s)
        self.index = -1

    def add(self, waypoint) -> None:
        if self.name != "waypoints":
            self.waypoints, self.name, self.index = [], "waypoints", -1
        self.waypoints.append(tuple(float(x) for x in waypoint))

    def clear(self) -> None:
        self.waypoints, self.index = [], -1

    def start(self) -> tuple | None:
        if not self.waypoints:
            return None
        self.index = 0
        return self.waypoints[0]

    def next(self) -> tuple | None:
        """Advance; the next waypoint to send, or None (and stop) after the last."""
        if not self.active:
            return None
        self.index += 1
        if self.index >= len(self.waypoints):
            self.index = -1
            return None
        return self.waypoints[self.index]

    def stop(self) -> None:
        self.index = -1
