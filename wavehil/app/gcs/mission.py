"""The MAVLink mission protocol and the mission runner, pure: no sockets, no clock reads, no Zenoh.

The GCS bridge owns one :class:`MissionProtocol`, passes every MISSION_* message it
receives to :meth:`MissionProtocol.handle` with the current time, calls
:meth:`MissionProtocol.poll` each cycle, and sends back what they return (pymavlink
message objects of the project's dialect, which contains common.xml).  In PX4's
AUTO.MISSION it builds a :class:`MissionRunner` from :attr:`MissionProtocol.items` and
calls :meth:`MissionRunner.step` each cycle; the runner returns the NED position + yaw
to submit (it goes through the ground station's reference shaper like any other
setpoint) and the MISSION_CURRENT / MISSION_ITEM_REACHED messages to send.

Protocol (mavlink devguide, mission protocol; mission_type MISSION (0) only)
    Upload: MISSION_COUNT -> MISSION_REQUEST_INT 0 -> MISSION_ITEM_INT 0 -> ... ->
    MISSION_ACK.  A GCS that answers with the float MISSION_ITEM (MAVProxy without
    ``wp_use_mission_int``, old scripts) is accepted as well: each item is converted to
    the INT form (degE7) and the next request is a MISSION_REQUEST, as PX4 does.  An
    upload replaces the mission only when the last item is accepted; a refused or
    timed-out upload leaves the previous mission in place.  A count of 0 clears.
    Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then each MISSION_REQUEST_INT ->
    MISSION_ITEM_INT (MISSION_REQUEST -> MISSION_ITEM, float degrees), ended by the
    GCS's MISSION_ACK.  MISSION_CLEAR_ALL (mission or ALL) -> MISSION_ACK ACCEPTED.
    MISSION_SET_CURRENT -> MISSION_CURRENT (a bridge flying the mission is to restart its
    runner at :attr:`MissionProtocol.current_seq` when :attr:`MissionProtocol.current_requests`
    changes, and to start the next mission there).
    Timing as PX4's ``mavlink_mission.cpp``: an item not received within
    :data:`RETRY_S` (0.25 s) is requested again; no item for :data:`TIMEOUT_S` (5 s)
    cancels the upload with MISSION_ACK MAV_MISSION_OPERATION_CANCELLED.  A GCS's
    MISSION_ACK OPERATION_CANCELLED cancels its upload.  The last item sent again after
    the upload completed (the GCS missed the ACK) is answered with ACCEPTED again.

Refusals (each counted in :attr:`MissionProtocol.rejected` and by reason in
:attr:`MissionProtocol.rejections`, with a STATUSTEXT saying why, then the MISSION_ACK;
any refusal of an item ends the upload)
    ========================================  =================================
    fence or rally mission_type               MAV_MISSION_UNSUPPORTED
    partial upload / download                 MAV_MISSION_UNSUPPORTED
    command not in :data:`COMMANDS`           MAV_MISSION_UNSUPPORTED
    frame other than GLOBAL(_INT),            MAV_MISSION_UNSUPPORTED_FRAME
    GLOBAL_RELATIVE_ALT(_INT), LOCAL_NED
    (MISSION also for DO / RTL / DELAY)
    latitude / north NaN or out of range      MAV_MISSION_INVALID_PARAM5_X
    longitude / east NaN or out of range      MAV_MISSION_INVALID_PARAM6_Y
    altitude NaN or beyond 100 km             MAV_MISSION_INVALID_PARAM7
    hold / loiter / delay time, speed type    MAV_MISSION_INVALID_PARAM1
    acceptance radius, speed                  MAV_MISSION_INVALID_PARAM2
    yaw infinite                              MAV_MISSION_INVALID_PARAM4
    item seq ahead of the one requested       MAV_MISSION_INVALID_SEQUENCE
    download of a seq not in the mission      MAV_MISSION_INVALID_SEQUENCE
    more than ``max_items`` items             MAV_MISSION_NO_SPACE
    outside the geofence                      MAV_MISSION_ERROR
    item or count from a second GCS           MAV_MISSION_DENIED
    during another's upload
    item while no upload is under way         MAV_MISSION_ERROR
    no item for 5 s                           MAV_MISSION_OPERATION_CANCELLED
    ========================================  =================================

    The geofence is PX4's GF_MAX_HOR_DIST / GF_MAX_VER_DIST around home, checked on
    upload: an item whose horizontal distance from home exceeds ``max_horizontal_m``,
    or whose altitude differs from home's by more than ``max_vertical_m``, ends the
    upload with MAV_MISSION_ERROR (what PX4's feasibility check gives: no dedicated
    result code exists) and a STATUSTEXT ``Mission item 3 outside geofence: 62 m > 50 m``
    (every refusal's text fits one 50-character STATUSTEXT).  A TAKEOFF or LAND item at
    latitude = longitude = 0 means "where the vehicle is" and skips the horizontal
    check; a LAND item's
    altitude is not checked (the vehicle lands on the ground whatever it says).  A
    repeated item (seq behind the one requested, a retransmission) is not refused:
    it is counted in :attr:`MissionProtocol.duplicates` and the awaited item is
    requested again.

Item 0 of a QGC WPL 110 file (MAVProxy ``wp load``) is the home position.  PX4 has
no home item: it stores and flies item 0 like any other, and so does this module (a
download returns it unchanged).  Such an item lies at home on the ground; the runner
starts there, so it is reached at once, and PX4's implicit takeoff (below) lifts the
vehicle for the first item that is not.

Runner
    Flies the items in order.  NAV_WAYPOINT: fly to the point, reached within the
    acceptance radius (param2, else ``acceptance_radius_m``; 3-D distance), then hold
    param1 s; yaw param4 ° when finite, else the yaw held so far.  NAV_TAKEOFF: climb
    vertically to max(item altitude, ``takeoff_alt_m``) above home (reached at once when
    already higher).  NAV_LOITER_TIME: fly to the point, loiter param1 s.  NAV_LAND: fly to the point at the current
    altitude, then ``action == "land"`` down to the ground (reached when less than
    :data:`GROUND_ALT_M` above home).  NAV_DELAY (what MAVSDK sends for a
    ``loiter_time_s``): hold where the last item left the vehicle for param1 s.
    NAV_RETURN_TO_LAUNCH: ``action == "rtl"`` with no target from then on: the bridge
    switches to its RTL, as PX4 leaves the mission for AUTO.RTL; the item is never
    reported reached (PX4 does not either, and MAVSDK counts on that: with
    ``set_return_to_launch_after_mission`` it sees the mission finished when the item
    before the RTL is reached).  DO_CHANGE_SPEED: speed type 0/1 (air/ground) sets
    :attr:`MissionStep.speed_m_s` (-1 no change, -2 back to the default, None);
    types 2/3 (climb/descent) are accepted and ignored; the item is passed (and reported
    reached) at once.
    As PX4, a landed vehicle (less than :data:`GROUND_ALT_M` above home) whose next
    WAYPOINT / LOITER_TIME is not already reached first climbs vertically to
    max(``takeoff_alt_m``, the item's altitude): a mission without a TAKEOFF item
    (MAVSDK's, unless an item has VehicleAction.TAKEOFF) starts with a takeoff.  MISSION_ITEM_REACHED is sent when
    an item is completed (after its hold, as PX4), MISSION_CURRENT whenever the current
    item changes; an item with autocontinue 0 is held after it is reached.  After the
    last item: ``action == "done"`` holding the last target (None if none), and a
    MISSION_CURRENT with mission_state COMPLETE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from wavehil.shared.mavlink import wavehil_v20 as mav  # the whole dialect: a GCS speaks common.xml

from .geo import geodetic_to_ned

__all__ = [
    "COMMANDS",
    "GROUND_ALT_M",
    "MAX_ITEMS",
    "RETRY_S",
    "TIMEOUT_S",
    "MissionItem",
    "MissionProtocol",
    "MissionRunner",
    "MissionStep",
    "item_position_ned",
]

RETRY_S = 0.25  # PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT: re-request an item not received within this
TIMEOUT_S = 5.0  # PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT: no item for this long cancels the upload
MAX_ITEMS = 500  # items the vehicle stores (MAV_MISSION_NO_SPACE above)
GROUND_ALT_M = 0.3  # below this height above home the vehicle counts as landed
MAX_ABS_Z_M = 100_000.0  # |param7| beyond this is not an altitude
MAX_HOLD_S = 3600.0
MAX_RADIUS_M = 1000.0
MAX_SPEED_M_S = 50.0
_TEXT_LEN = 50

_WAYPOINT = mav.MAV_CMD_NAV_WAYPOINT  # 16
_LOITER_TIME = mav.MAV_CMD_NAV_LOITER_TIME  # 19
_RTL = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
_LAND = mav.MAV_CMD_NAV_LAND  # 21
_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF  # 22
_DELAY = mav.MAV_CMD_NAV_DELAY  # 93
_CHANGE_SPEED = mav.MAV_CMD_DO_CHANGE_SPEED  # 178
#: The commands a mission may hold.
COMMANDS = frozenset({_WAYPOINT, _LOITER_TIME, _RTL, _LAND, _TAKEOFF, _DELAY, _CHANGE_SPEED})
_POSITIONAL = frozenset({_WAYPOINT, _LOITER_TIME, _LAND, _TAKEOFF})
_HERE_ALLOWED = frozenset({_LAND, _TAKEOFF})  # lat = lon = 0: where the vehicle is

_GLOBAL_AMSL = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
_GLOBAL_REL = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_GLOBAL = _GLOBAL_AMSL | _GLOBAL_REL
_LOCAL = mav.MAV_FRAME_LOCAL_NED
_POSITION_FRAMES = _GLOBAL | {_LOCAL}
_ANY_FRAMES = _POSITION_FRAMES | {mav.MAV_FRAME_MISSION}
_LOCAL_SCALE = 1e4  # MISSION_ITEM_INT x, y in a local frame: metres * 1e4
_DEG_E7 = 1e7
_INT32_MAX = (1 << 31) - 1


@dataclass(frozen=True)
class MissionItem:
    """One mission item as accepted, in the MISSION_ITEM_INT form.

    ``x``, ``y``: latitude, longitude in degE7 for the global frames, north, east in
    m * 1e4 for MAV_FRAME_LOCAL_NED, the integer params 5 and 6 for commands without a
    position; ``z``: altitude [m] (AMSL, above home, or down for LOCAL_NED).
    """

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    autocontinue: int

    def fields(self) -> tuple:
        """All fields, NaN replaced by None (so two items can be compared with ==)."""
        return tuple(None if isinstance(v, float) and math.isnan(v) else v for v in self.__dict__.values())


def item_position_ned(item: MissionItem, home) -> tuple[float, float, float] | None:
    """The NED point [m] of a positional item around ``home`` (lat °, lon °, alt m AMSL).

    None for commands without a position; for TAKEOFF / LAND at lat = lon = 0 the
    north and east are NaN (where the vehicle is).
    """
    if item.command not in _POSITIONAL:
        return None
    lat0, lon0, alt0 = home
    if item.frame == _LOCAL:
        return item.x / _LOCAL_SCALE, item.y / _LOCAL_SCALE, float(item.z)
    alt = item.z if item.frame in _GLOBAL_AMSL else alt0 + item.z
    if item.command in _HERE_ALLOWED and item.x == 0 and item.y == 0:
        return math.nan, math.nan, alt0 - alt
    return geodetic_to_ned(item.x / _DEG_E7, item.y / _DEG_E7, alt, home)


class _Refusal(Exception):
    def __init__(self, result: int, reason: str, text: str) -> None:
        super().__init__(text)
        self.result, self.reason, self.text = result, reason, text


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    int_mode: bool = True
    received: list = field(default_factory=list)
    requested_at: float = 0.0
    progress_at: float = 0.0
    requests_sent: int = 0


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _num(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _statustext(severity: int, text: str):
    return mav.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:_TEXT_LEN])


# --------------------------------------------------------------------------- protocol
class MissionProtocol:
    """The MISSION_INT protocol for mission_type MISSION (0); see the module docstring.

    Parameters
    ----------
    system_id, component_id : int
        The vehicle's ids: messages addressed to another system or component are
        ignored (counted in :attr:`ignored`).
    home : (lat °, lon °, alt m AMSL)
        The geofence centre and the reference of relative altitudes.
    max_horizontal_m, max_vertical_m : float
        GF_MAX_HOR_DIST / GF_MAX_VER_DIST (0 or less: no limit, as PX4).  Plain
        attributes: a PARAM_SET may change them; they apply to the next upload.
    max_items : int
        Items stored at most (a larger MISSION_COUNT is refused with NO_SPACE).

    Attributes
    ----------
    items : tuple of MissionItem
        The accepted mission (() if none).
    generation : int
        +1 on each accepted upload or clear.
    current_seq : int
        The item MISSION_SET_CURRENT asked for (0 after an upload or clear).
    current_requests : int
        +1 on each accepted MISSION_SET_CURRENT.
    rejected : int
        Counted refusals; ``rejections`` the same by reason.
    duplicates, ignored : int
        Repeated items (re-requested), messages not for this vehicle or not handled.
    last_error : str
        The text of the last refusal ("" if none).
    """

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        home: tuple[float, float, float],
        max_horizontal_m: float,
        max_vertical_m: float,
        max_items: int = MAX_ITEMS,
    ) -> None:
        for name, v in (("system_id", system_id), ("component_id", component_id)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise ValueError(f"{name} must be an integer in 0..255, got {v!r}")
        if len(home) != 3 or not all(_finite(v) for v in home) or not -89.0 <= home[0] <= 89.0:
            raise ValueError(f"home must be finite (lat °, lon °, alt m AMSL) with |lat| <= 89, got {home!r}")
        for name, v in (("max_horizontal_m", max_horizontal_m), ("max_vertical_m", max_vertical_m)):
            if not _finite(v):
                raise ValueError(f"{name} must be a finite number of metres, got {v!r}")
        if isinstance(max_items, bool) or not isinstance(max_items, int) or not 1 <= max_items <= 65535:
            raise ValueError(f"max_items must be an integer in 1..65535, got {max_items!r}")
        self.system_id = system_id
        self.component_id = component_id
        self.home = (float(home[0]), float(home[1]), float(home[2]))
        self.max_horizontal_m = float(max_horizontal_m)
        self.max_vertical_m = float(max_vertical_m)
        self.max_items = max_items
        self.items: tuple[MissionItem, ...] = ()
        self.generation = 0
        self.current_seq = 0
        self.current_requests = 0
        self.rejected = 0
        self.rejections: dict[str, int] = {}
        self.duplicates = 0
        self.ignored = 0
        self.last_error = ""
        self._upload: _Upload | None = None
        self._last_uploader: tuple[int, int] | None = None

    @property
    def uploading(self) -> bool:
        """True while an upload is under way."""
        return self._upload is not None

    # ------------------------------------------------------------------ entry points
    def handle(self, msg, now: float) -> list:
        """Replies (message objects) for the sender of ``msg``; never raises on bad input."""
        kind = msg.get_type()
        ts = getattr(msg, "target_system", None)
        if ts is not None and (
            ts not in (0, self.system_id) or getattr(msg, "target_component", 0) not in (0, self.component_id)
        ):
            self.ignored += 1
            return []
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            if kind == "MISSION_COUNT":
                return self._count(msg, partner, now)
            if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                return self._item(msg, partner, now)
            if kind == "MISSION_REQUEST_LIST":
                return self._request_list(msg, partner)
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                return self._request(msg, partner)
            if kind == "MISSION_CLEAR_ALL":
                return self._clear(msg, partner)
            if kind == "MISSION_SET_CURRENT":
                return self._set_current(msg)
            if kind == "MISSION_ACK":
                return self._ack(msg, partner)
            if kind in ("MISSION_WRITE_PARTIAL_LIST", "MISSION_REQUEST_PARTIAL_LIST"):
                raise _Refusal(mav.MAV_MISSION_UNSUPPORTED, "partial", "Partial mission transfers not supported")
        except _Refusal as refusal:
            mission_type = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
            return self._refuse(refusal, partner, mission_type)
        self.ignored += 1
        return []

    def poll(self, now: float) -> list:
        """Re-requests an item not received within RETRY_S; cancels the upload after TIMEOUT_S."""
        up = self._upload
        if up is None or now - up.requested_at < RETRY_S:
            return []
        if now - up.progress_at >= TIMEOUT_S:
            self._upload = None
            seq = len(up.received)
            refusal = _Refusal(
                mav.MAV_MISSION_OPERATION_CANCELLED,
                "timeout",
                f"Mission upload cancelled: no item {seq} for {TIMEOUT_S:g} s",
            )
            return self._refuse(refusal, up.partner, mav.MAV_MISSION_TYPE_MISSION)
        return [self._request_next(up, now)]

    # ------------------------------------------------------------------ upload
    def _count(self, msg, partner, now: float) -> list:
        if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            raise _Refusal(
                mav.MAV_MISSION_UNSUPPORTED, "mission_type", f"Mission type {msg.mission_type} not supported"
            )
        if self._upload is not None and self._upload.partner != partner:
            raise _Refusal(mav.MAV_MISSION_DENIED, "busy", "Mission upload by another GCS under way")
        if msg.count > self.max_items:
            self._upload = None
            raise _Refusal(
                mav.MAV_MISSION_NO_SPACE, "no_space", f"Mission rejected: {msg.count} items > {self.max_items}"
            )
        if msg.count == 0:
            self._upload = None
            self._commit(())
            return [self._ack_msg(partner, mav.MAV_MISSION_ACCEPTED)]
        self._upload = _Upload(partner=partner, count=msg.count, progress_at=now)
        return [self._request_next(self._upload, now)]

    def _item(self, msg, partner, now: float) -> list:
        up = self._upload
        if up is None:
            last = self.items[-1] if self.items else None
            if (
                partner == self._last_uploader
                and last is not None
                and msg.seq == last.seq
                and _to_item(msg).fields() == last.fields()
            ):
                self.duplicates += 1  # the GCS missed our ACK: say it again
                return [self._ack_msg(partner, mav.MAV_MISSION_ACCEPTED)]
            raise _Refusal(mav.MAV_MISSION_ERROR, "no_upload", f"Mission item {msg.seq} but no upload under way")
        if partner != up.partner:
            raise _Refusal(mav.MAV_MISSION_DENIED, "busy", "Mission upload by another GCS under way")
        expected = len(up.received)
        if msg.seq < expected:
            self.duplicates += 1
            return [self._request_next(up, now)]
        self._upload = None  # any refusal below ends the upload
        if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            raise _Refusal(
                mav.MAV_MISSION_UNSUPPORTED, "mission_type", f"Mission type {msg.mission_type} not supported"
            )
        if msg.seq > expected:
            raise _Refusal(
                mav.MAV_MISSION_INVALID_SEQUENCE,
                "sequence",
                f"Mission rejected: item {msg.seq} sent, {expected} expected",
            )
        item = self._accept(msg)
        up.received.append(item)
        up.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        up.progress_at = now
        if len(up.received) < up.count:
            self._upload = up
            return [self._request_next(up, now)]
        self._commit(tuple(up.received))
        self._last_uploader = partner
        return [self._ack_msg(partner, mav.MAV_MISSION_ACCEPTED)]

    def _accept(self, msg) -> MissionItem:
        """The checked item, or _Refusal."""
        seq, command, frame = msg.seq, msg.command, msg.frame
        if command not in COMMANDS:
            raise _Refusal(mav.MAV_MISSION_UNSUPPORTED, "command", f"Mission item {seq}: command {command} unsupported")
        frames = _POSITION_FRAMES if command in _POSITIONAL else _ANY_FRAMES
        if frame not in frames:
            raise _Refusal(mav.MAV_MISSION_UNSUPPORTED_FRAME, "frame", f"Mission item {seq}: frame {frame} unsupported")
        if command in _POSITIONAL:
            self._check_coordinates(msg)
        item = _to_item(msg)
        self._check_params(item)
        if command in _POSITIONAL:
            self._check_fence(item)
        return item

    def _check_coordinates(self, msg) -> None:
        seq, x, y, z = msg.seq, msg.x, msg.y, msg.z
        int_form = msg.get_type() == "MISSION_ITEM_INT"
        if msg.frame == _LOCAL:
            limit = _INT32_MAX if int_form else _INT32_MAX / _LOCAL_SCALE
            lat_ok = _finite(x) and abs(x) <= limit
            lon_ok = _finite(y) and abs(y) <= limit
        elif int_form:  # MISSION_ITEM_INT: degE7
            lat_ok, lon_ok = abs(x) <= 90 * _DEG_E7, abs(y) <= 180 * _DEG_E7
        else:  # MISSION_ITEM: degrees
            lat_ok = _finite(x) and abs(x) <= 90.0
            lon_ok = _finite(y) and abs(y) <= 180.0
        if not lat_ok:
            raise _Refusal(mav.MAV_MISSION_INVALID_PARAM5_X, "x", f"Mission item {seq}: latitude/x {_num(x)} invalid")
        if not lon_ok:
            raise _Refusal(mav.MAV_MISSION_INVALID_PARAM6_Y, "y", f"Mission item {seq}: longitude/y {_num(y)} invalid")
        if not (_finite(z) and abs(z) <= MAX_ABS_Z_M):
            raise _Refusal(mav.MAV_MISSION_INVALID_PARAM7, "z", f"Mission item {seq}: altitude {_num(z)} invalid")

    def _check_params(self, item: MissionItem) -> None:
        seq, c = item.seq, item.command

        def bad(code: int, name: str, value) -> _Refusal:
            return _Refusal(code, name, f"Mission item {seq}: {name} {_num(value)} invalid")

        if c in (_WAYPOINT, _LOITER_TIME, _DELAY) and not (_finite(item.param1) and 0.0 <= item.param1 <= MAX_HOLD_S):
            raise bad(mav.MAV_MISSION_INVALID_PARAM1, "hold time", item.param1)
        if c == _WAYPOINT and not (_finite(item.param2) and 0.0 <= item.param2 <= MAX_RADIUS_M):
            raise bad(mav.MAV_MISSION_INVALID_PARAM2, "acceptance radius", item.param2)
        if c in _POSITIONAL and math.isinf(item.param4):
            raise bad(mav.MAV_MISSION_INVALID_PARAM4, "yaw", item.param4)
        if c == _CHANGE_SPEED:
            if item.param1 not in (0.0, 1.0, 2.0, 3.0):
                raise bad(mav.MAV_MISSION_INVALID_PARAM1, "speed type", item.param1)
            s = item.param2
            if not (_finite(s) and (s in (-1.0, -2.0) or 0.0 < s <= MAX_SPEED_M_S)):
                raise bad(mav.MAV_MISSION_INVALID_PARAM2, "speed", s)

    def _check_fence(self, item: MissionItem) -> None:
        n, e, d = item_position_ned(item, self.home)  # type: ignore[misc]
        if self.max_horizontal_m > 0 and not math.isnan(n):
            dist = math.hypot(n, e)
            if dist > self.max_horizontal_m:
                raise _Refusal(
                    mav.MAV_MISSION_ERROR,
                    "geofence",
                    f"Mission item {item.seq} outside geofence: {dist:.0f} m > {self.max_horizontal_m:g} m",
                )
        if self.max_vertical_m > 0 and item.command != _LAND and abs(d) > self.max_vertical_m:
            raise _Refusal(
                mav.MAV_MISSION_ERROR,
                "geofence",
                f"Mission item {item.seq} outside geofence: {abs(d):.0f} m {'up' if d < 0 else 'down'}"
                f" > {self.max_vertical_m:g} m",
            )

    def _commit(self, items: tuple[MissionItem, ...]) -> None:
        self.items = items
        self.generation += 1
        self.current_seq = 0

    def _request_next(self, up: _Upload, now: float):
        up.requested_at = now
        up.requests_sent += 1
        seq = len(up.received)
        cls = mav.MAVLink_mission_request_int_message if up.int_mode else mav.MAVLink_mission_request_message
        return cls(up.partner[0], up.partner[1], seq, mav.MAV_MISSION_TYPE_MISSION)

    # ------------------------------------------------------------------ download, clear, current
    def _request_list(self, msg, partner) -> list:
        if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            raise _Refusal(
                mav.MAV_MISSION_UNSUPPORTED, "mission_type", f"Mission type {msg.mission_type} not supported"
            )
        return [mav.MAVLink_mission_count_message(partner[0], partner[1], len(self.items), msg.mission_type)]

    def _request(self, msg, partner) -> list:
        if msg.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            raise _Refusal(
                mav.MAV_MISSION_UNSUPPORTED, "mission_type", f"Mission type {msg.mission_type} not supported"
            )
        if not 0 <= msg.seq < len(self.items):
            raise _Refusal(
                mav.MAV_MISSION_INVALID_SEQUENCE,
                "sequence",
                f"Mission item {msg.seq} requested, mission has {len(self.items)}",
            )
        item = self.items[msg.seq]
        current = int(item.seq == self.current_seq)
        if msg.get_type() == "MISSION_REQUEST_INT":
            return [
                mav.MAVLink_mission_item_int_message(
                    partner[0],
                    partner[1],
                    item.seq,
                    item.frame,
                    item.command,
                    current,
                    item.autocontinue,
                    item.param1,
                    item.param2,
                    item.param3,
                    item.param4,
                    item.x,
                    item.y,
                    item.z,
                    mav.MAV_MISSION_TYPE_MISSION,
                )
            ]
        x, y = _float_xy(item)
        return [
            mav.MAVLink_mission_item_message(
                partner[0],
                partner[1],
                item.seq,
                item.frame,
                item.command,
                current,
                item.autocontinue,
                item.param1,
                item.param2,
                item.param3,
                item.param4,
                x,
                y,
                item.z,
                mav.MAV_MISSION_TYPE_MISSION,
            )
        ]

    def _clear(self, msg, partner) -> list:
        if msg.mission_type not in (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_ALL):
            raise _Refusal(
                mav.MAV_MISSION_UNSUPPORTED, "mission_type", f"Mission type {msg.mission_type} not supported"
            )
        self._upload = None
        self._commit(())
        return [self._ack_msg(partner, mav.MAV_MISSION_ACCEPTED, msg.mission_type)]

    def _set_current(self, msg) -> list:
        if not 0 <= msg.seq < len(self.items):
            self.rejected += 1
            self.rejections["sequence"] = self.rejections.get("sequence", 0) + 1
            self.last_error = f"Mission item {msg.seq} cannot be current: mission has {len(self.items)}"
            return [_statustext(mav.MAV_SEVERITY_WARNING, self.last_error)]
        self.current_seq = msg.seq
        self.current_requests += 1
        return [mav.MAVLink_mission_current_message(msg.seq, len(self.items))]

    def _ack(self, msg, partner) -> list:
        up = self._upload
        if up is not None and partner == up.partner and msg.type == mav.MAV_MISSION_OPERATION_CANCELLED:
            self._upload = None  # the GCS gave up its upload
        return []  # otherwise the end of a download (nothing to do) or a stray ACK

    # ------------------------------------------------------------------ replies
    def _ack_msg(self, partner, result: int, mission_type: int = mav.MAV_MISSION_TYPE_MISSION):
        return mav.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)

    def _refuse(self, refusal: _Refusal, partner, mission_type: int) -> list:
        self.rejected += 1
        self.rejections[refusal.reason] = self.rejections.get(refusal.reason, 0) + 1
        self.last_error = refusal.text
        return [
            _statustext(mav.MAV_SEVERITY_WARNING, refusal.text),
            self._ack_msg(partner, refusal.result, mission_type),
        ]


def _to_item(msg) -> MissionItem:
    """MISSION_ITEM_INT as is; MISSION_ITEM (float x, y) converted to the INT form (call after the checks)."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        # params 5 and 6 of a command without a position are integers in the INT form
        scale = 1.0
        if msg.command in _POSITIONAL:
            scale = _LOCAL_SCALE if msg.frame == _LOCAL else _DEG_E7
        x, y = _scaled_int(x, scale), _scaled_int(y, scale)
    return MissionItem(
        seq=msg.seq,
        frame=msg.frame,
        command=msg.command,
        param1=float(msg.param1),
        param2=float(msg.param2),
        param3=float(msg.param3),
        param4=float(msg.param4),
        x=int(x),
        y=int(y),
        z=float(msg.z),
        autocontinue=int(msg.autocontinue),
    )


def _scaled_int(v: float, scale: float) -> int:
    """round(v * scale) within int32; 0 for NaN or out of range (refused before, where it matters)."""
    if not _finite(v) or abs(v * scale) > _INT32_MAX:
        return 0
    return int(round(v * scale))


def _float_xy(item: MissionItem) -> tuple[float, float]:
    if item.command not in _POSITIONAL:
        return float(item.x), float(item.y)
    scale = _LOCAL_SCALE if item.frame == _LOCAL else _DEG_E7
    return item.x / scale, item.y / scale


# --------------------------------------------------------------------------- runner
@dataclass
class MissionStep:
    """What the bridge does this cycle.

    ``target``: NED position [m] + yaw [rad] to submit (through the shaper), None when
    there is none (``rtl``: the bridge's own RTL).  ``action``: ``fly`` | ``loiter`` |
    ``land`` | ``rtl`` | ``done``.  ``speed_m_s``: the DO_CHANGE_SPEED in effect (None:
    the default).  ``messages``: MISSION_CURRENT / MISSION_ITEM_REACHED to send.
    """

    target: tuple[float, float, float, float] | None
    action: str
    speed_m_s: float | None
    messages: list


class MissionRunner:
    """Flies the accepted items in order: NAV_WAYPOINT (acceptance radius param2, hold param1),
    NAV_TAKEOFF, NAV_LOITER_TIME, NAV_LAND, NAV_DELAY, NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED
    (see the module docstring, "Runner").

    Parameters
    ----------
    items : sequence of MissionItem
        Usually :attr:`MissionProtocol.items`.
    home : (lat °, lon °, alt m AMSL)
        The NED origin (the same home as the protocol's).
    takeoff_alt_m : float
        MIS_TAKEOFF_ALT: the least takeoff height above home [m] (>= 0; PX4 allows 0:
        then a takeoff climbs to the item's altitude only).
    acceptance_radius_m : float
        Reached distance [m] of items without their own (> 0).
    """

    def __init__(
        self, items, *, home: tuple[float, float, float], takeoff_alt_m: float, acceptance_radius_m: float = 0.5
    ) -> None:
        if not (_finite(takeoff_alt_m) and takeoff_alt_m >= 0):
            raise ValueError(f"takeoff_alt_m must be a number of metres >= 0, got {takeoff_alt_m!r}")
        if not (_finite(acceptance_radius_m) and acceptance_radius_m > 0):
            raise ValueError(f"acceptance_radius_m must be a positive number of metres, got {acceptance_radius_m!r}")
        self.items: tuple[MissionItem, ...] = tuple(items)
        for it in self.items:
            if not isinstance(it, MissionItem) or it.command not in COMMANDS:
                raise ValueError(f"not an accepted mission item: {it!r}")
        self.home = home
        self.takeoff_alt_m = float(takeoff_alt_m)
        self.acceptance_radius_m = float(acceptance_radius_m)
        self._points = [item_position_ned(it, home) for it in self.items]
        self.current = 0
        self.speed_m_s: float | None = None
        self.finished = False
        self._phase = "enter"
        self._target: tuple[float, float, float] | None = None
        self._hold_until = 0.0
        self._climb_to = (0.0, 0.0, 0.0)
        self._yaw: float | None = None
        self._reported: int | None = None
        self._last_target: tuple[float, float, float, float] | None = None

    def start(self, seq: int = 0, now: float = 0.0) -> None:
        """(Re)start at item ``seq``; ValueError if the mission has no such item."""
        if not self.items and seq == 0:
            self.current, self.finished, self._reported = 0, True, None
            return
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < len(self.items):
            raise ValueError(f"mission has items 0..{len(self.items) - 1}, cannot start at {seq!r}")
        self.current = seq
        self.finished = False
        self._phase = "enter"
        self._reported = None

    def step(self, position_ned, yaw: float, now: float) -> MissionStep:
        """The target and messages for the vehicle at ``position_ned`` (N, E, D m) with ``yaw`` [rad]."""
        n, e, d = (float(v) for v in position_ned)
        if self._yaw is None:
            self._yaw = float(yaw)
        messages: list = []
        for _ in range(len(self.items) + 2):  # passes over DO items and items reached at once
            if self.finished:
                if self._reported != -1:
                    self._reported = -1
                    last = max(len(self.items) - 1, 0)
                    messages.append(
                        mav.MAVLink_mission_current_message(last, len(self.items), mav.MISSION_STATE_COMPLETE)
                    )
                return MissionStep(self._last_target, "done", self.speed_m_s, messages)
            if self._reported != self.current:
                self._reported = self.current
                messages.append(
                    mav.MAVLink_mission_current_message(self.current, len(self.items), mav.MISSION_STATE_ACTIVE)
                )
            out = self._advance(n, e, d, now, messages)
            if out is not None:
                action, target = out
                if target is not None:
                    self._last_target = target
                return MissionStep(target, action, self.speed_m_s, messages)
        raise AssertionError("mission runner made no progress")  # pragma: no cover - each pass moves on

    # ------------------------------------------------------------------ one item
    def _advance(self, n: float, e: float, d: float, now: float, messages: list):
        """(action, target) to return now, or None when the item was completed at once (next pass)."""
        item = self.items[self.current]
        c = item.command
        radius = item.param2 if c == _WAYPOINT and item.param2 > 0 else self.acceptance_radius_m
        landed = -d < GROUND_ALT_M
        if self._phase == "enter":
            if c in _POSITIONAL and _finite(item.param4):
                self._yaw = math.radians(item.param4)
            point = self._points[self.current]
            if c == _CHANGE_SPEED:
                if item.param1 in (0.0, 1.0) and item.param2 != -1.0:
                    self.speed_m_s = None if item.param2 == -2.0 else float(item.param2)
                return self._complete(item, messages)
            if c == _RTL:
                self._target = (0.0, 0.0, 0.0)
                self._phase = "rtl"
            elif c == _DELAY:
                self._target = self._last_target[:3] if self._last_target is not None else (n, e, d)
                self._hold_until = now + item.param1
                self._phase = "hold"
            elif c == _TAKEOFF:
                assert point is not None
                alt = max(-point[2], self.takeoff_alt_m)
                self._target = (n, e, -alt)
                self._phase = "climb"
            elif c == _LAND:
                assert point is not None
                ln, le = (n, e) if math.isnan(point[0]) else (point[0], point[1])
                self._target = (ln, le, d)
                self._phase = "approach"
            else:  # WAYPOINT, LOITER_TIME
                assert point is not None
                self._target = point
                if landed and _dist3(point, (n, e, d)) > radius:
                    alt = max(self.takeoff_alt_m, -point[2])
                    self._climb_to = (n, e, -alt)
                    self._phase = "takeoff"
                else:
                    self._phase = "go"
        target = self._target
        assert target is not None
        if self._phase == "takeoff":  # PX4's implicit takeoff of a landed vehicle
            if abs(d - self._climb_to[2]) > self.acceptance_radius_m:
                return "fly", self._with_yaw(self._climb_to)
            self._phase = "go"
        if self._phase == "climb":  # NAV_TAKEOFF: done once high enough (never a descent, as PX4)
            if d - target[2] > self.acceptance_radius_m:
                return "fly", self._with_yaw(target)
            return self._complete(item, messages)
        if self._phase == "approach":  # NAV_LAND, above the point
            if not landed and math.hypot(n - target[0], e - target[1]) > self.acceptance_radius_m:
                return "fly", self._with_yaw(target)
            self._target = target = (target[0], target[1], 0.0)
            self._phase = "land"
        if self._phase == "land":
            if not landed:
                return "land", self._with_yaw(target)
            return self._complete(item, messages)
        if self._phase == "rtl":  # the bridge's RTL from here on; PX4 never reports this item reached
            return "rtl", None
        if self._phase == "go":
            if _dist3(target, (n, e, d)) > radius:
                return "fly", self._with_yaw(target)
            self._hold_until = now + max(item.param1, 0.0)
            self._phase = "hold"
        if self._phase == "hold":
            if now < self._hold_until:
                return "loiter", self._with_yaw(target)
            return self._complete(item, messages)
        if self._phase == "paused":  # autocontinue 0: hold where the reached item left the vehicle
            return "loiter", self._last_target
        raise AssertionError(f"unknown phase {self._phase!r}")  # pragma: no cover

    def _complete(self, item: MissionItem, messages: list):
        messages.append(mav.MAVLink_mission_item_reached_message(item.seq))
        if not item.autocontinue:
            self._phase = "paused"
            return "loiter", self._last_target
        if self.current + 1 >= len(self.items):
            self.finished = True
            return None
        self.current += 1
        self._phase = "enter"
        return None

    def _with_yaw(self, p) -> tuple[float, float, float, float]:
        return (float(p[0]), float(p[1]), float(p[2]), float(self._yaw if self._yaw is not None else 0.0))


def _dist3(a, b) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)
