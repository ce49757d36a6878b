"""A fleet: N vehicles on one network, each with its own loop, key space and home.

Frames.  Every vehicle flies in its *own* local NED frame whose origin is its home, as a PX4
vehicle's LOCAL_POSITION_NED is relative to its own origin: its plant starts at (0, 0, 0), its
setpoints, telemetry, failsafe and ledgers are in that frame, and nothing inside one loop knows
about the others.  The fleet frame (the one map of the dashboard, the GCS bridge's geodetic
positions) is the local frame shifted by the vehicle's home: ``fleet = home + local``.  So a
setpoint given on the command line is flown by every vehicle relative to its own home, which
is a formation; a scenario may give each vehicle its own setpoints (also relative to its home).

Vehicle k of ``--vehicles N`` (k = 0 … N−1) has MAVLink system id ``first_id + k`` (the Zenoh key
prefix ``wavehil/<id>/``) and its home ``spacing · k`` metres east of the first's.

Pure: no I/O beyond ``to_json`` / ``from_json`` of plain data.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field

from wavehil.netem.model import LinkProfile

DEFAULT_SPACING_M = 2.0
#: The most vehicles one command flies.  Every vehicle costs a real-time process (or its share of
#: one); 32 is far beyond what two cores fly in real time and still a quick virtual-time sweep.
MAX_VEHICLES = 32
#: The closest two homes may be [m]: the airframe is about 0.5 m across rotor tip to rotor tip.
MIN_SPACING_M = 0.5


@dataclass(frozen=True)
class Member:
    """One vehicle of a fleet.

    ``home``: its home in the fleet frame (N, E, D) [m].  ``setpoints``: its own schedule
    ``((t_s, (n, e, d, yaw)), …)`` relative to its home, or None for the fleet's (the command
    line's).  ``up`` / ``down``: its own link profile per direction, or None for the fleet's;
    ``up_schedule`` / ``down_schedule``: its own timed changes ``((t_s, LinkProfile | dict), …)``.
    """

    vehicle_id: int
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)
    setpoints: tuple | None = None
    up: LinkProfile | None = None
    down: LinkProfile | None = None
    up_schedule: tuple = ()
    down_schedule: tuple = ()

    def __post_init__(self) -> None:
        vid = self.vehicle_id
        if not (isinstance(vid, int) and not isinstance(vid, bool) and 1 <= vid <= 255):
            raise ValueError(f"vehicle id must be an integer in 1..255 (a MAVLink system id), got {vid!r}")
        home = tuple(self.home)
        if len(home) != 3 or not all(isinstance(x, int | float) and math.isfinite(x) for x in home):
            raise ValueError(f"vehicle {vid}: home must be 3 finite numbers (N, E, D in metres), got {self.home!r}")
        object.__setattr__(self, "home", tuple(float(x) for x in home))
        for d in ("up", "down"):
            p = getattr(self, d)
            if p is not None:
                if not isinstance(p, LinkProfile):
                    raise ValueError(f"vehicle {vid}: {d} must be a LinkProfile, got {type(p).__name__}")
                p.validate()

    def to_fleet(self, local_ned) -> tuple[float, float, float]:
        """A point of this vehicle's local frame in the fleet frame."""
        return (self.home[0] + local_ned[0], self.home[1] + local_ned[1], self.home[2] + local_ned[2])

    def as_dict(self) -> dict:
        def sched(entries):
            return [[float(t), p.as_dict() if isinstance(p, LinkProfile) else dict(p)] for t, p in entries]

        return {
            "vehicle_id": self.vehicle_id,
            "home": list(self.home),
            "setpoints": None
            if self.setpoints is None
            else [[float(t), list(map(float, sp))] for t, sp in self.setpoints],
            "up": None if self.up is None else self.up.as_dict(),
            "down": None if self.down is None else self.down.as_dict(),
            "up_schedule": sched(self.up_schedule),
            "down_schedule": sched(self.down_schedule),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Member:
        def sched(entries):
            return tuple((float(t), dict(p)) for t, p in entries or ())

        sps = d.get("setpoints")
        return cls(
            vehicle_id=int(d["vehicle_id"]),
            home=tuple(d.get("home", (0.0, 0.0, 0.0))),
            setpoints=None if sps is None else tuple((float(t), tuple(map(float, sp))) for t, sp in sps),
            up=None if d.get("up") is None else LinkProfile(**d["up"]),
            down=None if d.get("down") is None else LinkProfile(**d["down"]),
            up_schedule=sched(d.get("up_schedule")),
            down_schedule=sched(d.get("down_schedule")),
        )


@dataclass(frozen=True)
class Fleet:
    """The vehicles of one run, in order (the first is the one a single-vehicle command flies)."""

    members: tuple[Member, ...] = field(default_factory=lambda: (Member(1),))

    def __post_init__(self) -> None:
        members = tuple(self.members)
        if not members:
            raise ValueError("a fleet needs at least one vehicle")
        if len(members) > MAX_VEHICLES:
            raise ValueError(f"at most {MAX_VEHICLES} vehicles, got {len(members)}")
        ids = [m.vehicle_id for m in members]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"vehicle ids must differ, {dup} given twice")
        object.__setattr__(self, "members", members)

    @property
    def size(self) -> int:
        return len(self.members)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.vehicle_id for m in self.members)

    def member(self, vehicle_id: int) -> Member:
        for m in self.members:
            if m.vehicle_id == vehicle_id:
                return m
        raise KeyError(f"no vehicle {vehicle_id} in the fleet {list(self.ids)}")

    def to_json(self) -> str:
        return json.dumps({"members": [m.as_dict() for m in self.members]})

    @classmethod
    def from_json(cls, text: str) -> Fleet:
        try:
            data = json.loads(text)
            return cls(tuple(Member.from_dict(d) for d in data["members"]))
        except (KeyError, TypeError, AttributeError, json.JSONDecodeError) as exc:
            raise ValueError(f"not a fleet description: {exc}") from None


def line_fleet(count: int, spacing_m: float = DEFAULT_SPACING_M, first_id: int = 1) -> Fleet:
    """``count`` vehicles, ids ``first_id …``, homes ``spacing_m`` apart along east."""
    if not (isinstance(count, int) and 1 <= count <= MAX_VEHICLES):
        raise ValueError(f"--vehicles must be an integer in 1..{MAX_VEHICLES}, got {count!r}")
    if not (math.isfinite(spacing_m) and spacing_m >= MIN_SPACING_M):
        raise ValueError(f"--spacing must be at least {MIN_SPACING_M} m (homes closer collide), got {spacing_m!r}")
    if first_id + count - 1 > 255:
        raise ValueError(f"vehicle ids {first_id}..{first_id + count - 1} pass 255, the last MAVLink system id")
    return Fleet(tuple(Member(first_id + k, (0.0, spacing_m * k, 0.0)) for k in range(count)))


def add_fleet_flags(parser: argparse.ArgumentParser) -> None:
    """``--vehicles N`` and ``--spacing M`` (with ``--vehicle-id`` as the first vehicle's id)."""
    g = parser.add_argument_group("fleet")
    g.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="N",
        help=f"fly N vehicles (1..{MAX_VEHICLES}), ids from --vehicle-id on, each in its own key space (default 1)",
    )
    g.add_argument(
        "--spacing",
        type=float,
        default=DEFAULT_SPACING_M,
        metavar="M",
        help=f"east distance between two vehicles' homes [m] (default {DEFAULT_SPACING_M:g}); "
        "setpoints apply relative to each vehicle's home",
    )


def read_fleet_file(path: str) -> Fleet:
    """The fleet of a ``--fleet FILE`` (:meth:`Fleet.to_json`'s text); ValueError naming the file."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        raise ValueError(f"--fleet {path}: cannot read it: {exc.strerror or exc}") from None
    try:
        return Fleet.from_json(text)
    except ValueError as exc:
        raise ValueError(f"--fleet {path}: {exc}") from None


def fleet_of_flags(path: str | None, args: argparse.Namespace) -> Fleet:
    """The fleet a command's flags give: ``--fleet FILE`` (``path``) or ``--vehicles`` / ``--spacing`` /
    ``--vehicle-id``, not both; ValueError saying which flag is wrong."""
    if path:
        if int(getattr(args, "vehicles", 1) or 1) != 1:
            raise ValueError("give --fleet FILE or --vehicles N, not both")
        return read_fleet_file(path)
    return fleet_from_args(args)


def fleet_from_args(args: argparse.Namespace) -> Fleet:
    """The fleet of ``--vehicles`` / ``--spacing`` / ``--vehicle-id`` (ValueError with the flag's name if bad)."""
    count, first = getattr(args, "vehicles", None), getattr(args, "vehicle_id", None)
    spacing = getattr(args, "spacing", None)
    return line_fleet(  # None: not given; 0 is a bad value, not the default
        1 if count is None else int(count),
        DEFAULT_SPACING_M if spacing is None else float(spacing),
        1 if first is None else int(first),
    )


def vehicle_seed(run_seed: int, fleet: Fleet, vehicle_id: int) -> int:
    """The seed vehicle ``vehicle_id`` of ``fleet`` runs its links with, for a run's ``--seed``.

    The fleet's first vehicle keeps ``run_seed`` itself, so a one-vehicle fleet (and the first
    vehicle of any fleet) draws exactly the random streams of today's single-vehicle run.  Every
    other vehicle's seed is drawn from ``(run_seed, vehicle_id)`` by NumPy's ``SeedSequence``, so no
    two vehicles share a stream, and a vehicle keeps its own when the fleet around it changes.
    Its link seeds per direction are then ``link_seeds`` of this seed, as for one vehicle.
    """
    import numpy as np

    fleet.member(vehicle_id)  # KeyError for a vehicle not in the fleet
    if vehicle_id == fleet.ids[0]:
        return int(run_seed)
    return int(np.random.SeedSequence((int(run_seed), int(vehicle_id))).generate_state(1)[0])


def vehicle_loop(loop, fleet: Fleet, vehicle_id: int):
    """The loop configuration vehicle ``vehicle_id`` of ``fleet`` flies: ``loop`` with its own
    turbulence and sensor-noise seeds (:func:`vehicle_seed` of the fleet's), so no two vehicles fly
    the same gusts or read the same noise; the first vehicle keeps ``loop`` as it is."""
    import dataclasses

    if vehicle_id == fleet.ids[0]:
        fleet.member(vehicle_id)
        return loop
    return dataclasses.replace(
        loop,
        turbulence_seed=vehicle_seed(loop.turbulence_seed, fleet, vehicle_id),
        sensor_noise_seed=vehicle_seed(loop.sensor_noise_seed, fleet, vehicle_id),
    )
