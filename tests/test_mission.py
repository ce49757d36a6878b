"""The MAVLink mission protocol and runner (wavehil.app.gcs.mission), and geodetic_to_ned.

Every message a test sends is built by pymavlink (the project's dialect, or pymavlink's own
common dialect through ``mavwp`` as MAVProxy does), packed into a MAVLink 2 frame by a GCS-side
:class:`MavEndpoint` and parsed back by the vehicle side, so the protocol sees exactly what the
bridge would hand it; every reply is packed and parsed the other way, so a reply that does not
pack (a wrong field type) fails.  No sockets, no processes, no clock: time is an argument.
"""

from __future__ import annotations

import math
import random

import pytest
from pymavlink import mavwp

from wavehil.app.gcs.geo import DEFAULT_HOME, geodetic_to_ned, ned_to_geodetic
from wavehil.app.gcs.mission import (
    GROUND_ALT_M,
    MAX_ITEMS,
    RETRY_S,
    TIMEOUT_S,
    MissionItem,
    MissionProtocol,
    MissionRunner,
    item_position_ned,
)
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.mavlink import wavehil_v20 as mav

HOME = DEFAULT_HOME
GCS_ID = (255, 190)
OTHER_GCS_ID = (254, 190)
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
WP, LOITER, RTL, LAND, TAKEOFF, DELAY, SPEED = 16, 19, 20, 21, 22, 93, 178


# --------------------------------------------------------------------------- helpers
class Link:
    """A GCS and a vehicle endpoint: what goes in and out of the protocol crosses the wire."""

    def __init__(self, gcs_id=GCS_ID) -> None:
        self.gcs = MavEndpoint(*gcs_id, dialect=mav)
        self.gcs_rx = MavEndpoint(*gcs_id, dialect=mav)
        self.veh = MavEndpoint(1, 1, dialect=mav)
        self.veh_rx = MavEndpoint(1, 1, dialect=mav)
        self.m = self.gcs.mav  # message builders

    def to_vehicle(self, msg):
        (out,) = self.veh_rx.parse(self.gcs.pack(msg))
        return out

    def to_gcs(self, msgs):
        out = [self.gcs_rx.parse(self.veh.pack(msg)) for msg in msgs]
        assert all(len(o) == 1 for o in out), out
        return [o[0] for o in out]


def make_protocol(**kw) -> MissionProtocol:
    args = dict(system_id=1, component_id=1, home=HOME, max_horizontal_m=50.0, max_vertical_m=30.0)
    args.update(kw)
    return MissionProtocol(**args)


def geo(n, e):
    """degE7 of the point n, e [m] from home."""
    lat, lon, _ = ned_to_geodetic(n, e, 0.0, HOME)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def item_int(link, seq, command=WP, n=0.0, e=0.0, alt=5.0, frame=REL, p1=0.0, p2=0.0, p3=0.0, p4=math.nan, auto=1):
    x, y = geo(n, e) if command in (WP, LOITER, LAND, TAKEOFF) and frame != 1 else (0, 0)
    if frame == mav.MAV_FRAME_LOCAL_NED:
        x, y = int(round(n * 1e4)), int(round(e * 1e4))
    return link.m.mission_item_int_encode(1, 1, seq, frame, command, int(seq == 0), auto, p1, p2, p3, p4, x, y, alt)


def four_waypoints(link):
    """A square of 4 waypoints 10 m on a side at 5 m, the second with a 1 s hold, then RTL."""
    return [
        item_int(link, 0, WP, 10, 0),
        item_int(link, 1, WP, 10, 10, p1=1.0),
        item_int(link, 2, WP, 0, 10),
        item_int(link, 3, WP, 0, 0),
        item_int(link, 4, RTL, alt=0.0),
    ]


def upload(proto, link, items, now=0.0, count=None):
    """Play the GCS side of an upload: answer each request; return (replies seen, the final ACK)."""
    seen = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, count or len(items))), now))
    for _ in range(3 * len(items) + 3):
        last = seen[-1]
        if last.get_type() == "MISSION_ACK":
            return seen, last
        assert last.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"), last
        seen += link.to_gcs(proto.handle(link.to_vehicle(items[last.seq]), now))
    raise AssertionError(f"upload did not end: {seen}")


def download(proto, link, use_int=True):
    (count,) = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_request_list_encode(1, 1)), 0.0))
    assert count.get_type() == "MISSION_COUNT"
    out = []
    for seq in range(count.count):
        req = link.m.mission_request_int_encode(1, 1, seq) if use_int else link.m.mission_request_encode(1, 1, seq)
        (item,) = link.to_gcs(proto.handle(link.to_vehicle(req), 0.0))
        out.append(item)
    assert proto.handle(link.to_vehicle(link.m.mission_ack_encode(1, 1, 0)), 0.0) == []
    return out


def wire_fields(msg):
    names = ("seq", "frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z", "autocontinue")
    return tuple(None if isinstance(v, float) and math.isnan(v) else v for v in (getattr(msg, n) for n in names))


# --------------------------------------------------------------------------- geodetic_to_ned
@pytest.mark.parametrize("home", [HOME, (0.0, 0.0, 0.0), (-33.9, 151.2, 20.0), (60.0, -179.99, 5.0)])
@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (10.0, -20.0, -5.0), (-4000.0, 2500.0, 100.0)])
def test_geodetic_to_ned_inverts_ned_to_geodetic(home, ned):
    # tolerance 1e-6 m: both are closed forms in double precision (a degree is 1.1e5 m, its last bit 1e-9 m)
    back = geodetic_to_ned(*ned_to_geodetic(*ned, home=home), home=home)
    assert back == pytest.approx(ned, abs=1e-6)


def test_geodetic_to_ned_takes_longitude_the_short_way_round():
    home = (0.0, 179.9999, 0.0)
    n, e, d = geodetic_to_ned(0.0, -179.9999, 0.0, home)
    # 0.0002° of longitude at the equator is 22.3 m east, not 40 000 km west (tolerance 0.1 m: rounding only)
    assert e == pytest.approx(math.radians(0.0002) * 6378137.0, abs=0.1)
    assert n == 0.0 and d == 0.0


# --------------------------------------------------------------------------- upload and download
def test_upload_then_download_gives_the_same_items():
    link, proto = Link(), make_protocol()
    items = [
        item_int(link, 0, TAKEOFF, alt=4.0),
        item_int(link, 1, SPEED, frame=mav.MAV_FRAME_MISSION, p1=1.0, p2=3.0, p3=-1.0, alt=0.0),
        item_int(link, 2, WP, 10, 5, alt=6.0, p1=2.0, p2=1.5, p4=90.0),
        item_int(link, 3, LOITER, -10, 5, alt=8.0, p1=3.0, frame=mav.MAV_FRAME_GLOBAL_INT),
        item_int(link, 4, WP, 3, -4, alt=-5.0, frame=mav.MAV_FRAME_LOCAL_NED),
        item_int(link, 5, LAND, 0, 0, alt=0.0),
        item_int(link, 6, RTL, alt=0.0),
    ]
    items[3].z = HOME[2] + 8.0  # AMSL in MAV_FRAME_GLOBAL_INT
    seen, ack = upload(proto, link, items)
    assert ack.type == mav.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert [m.seq for m in seen[:-1]] == list(range(len(items)))
    assert {m.get_type() for m in seen[:-1]} == {"MISSION_REQUEST_INT"}
    assert all((m.target_system, m.target_component) == GCS_ID for m in seen)
    assert proto.generation == 1 and proto.rejected == 0 and not proto.uploading
    sent = [wire_fields(link.to_vehicle(i)) for i in items]
    assert [it.fields() for it in proto.items] == sent
    got = download(proto, link)
    assert [wire_fields(m) for m in got] == sent
    assert [m.current for m in got] == [1, 0, 0, 0, 0, 0, 0]  # current_seq is 0 after an upload


def test_float_mission_items_from_a_qgc_wpl_file_as_mavproxy_sends_them(tmp_path):
    """MAVProxy ``wp load`` without wp_use_mission_int: pymavlink's mavwp reads a QGC WPL 110 file into
    MISSION_ITEM (float degrees); item 0 is home.  Accepted in the INT form, and the vehicle then
    requests with MISSION_REQUEST as PX4 does."""
    lat0, lon0, alt0 = HOME
    wp1 = ned_to_geodetic(8.0, 0.0, 0.0, HOME)
    wp2 = ned_to_geodetic(8.0, 8.0, 0.0, HOME)
    lines = [
        "QGC WPL 110",
        f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t{alt0:.2f}\t1",
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5.000000\t1",
        f"2\t0\t3\t16\t0\t0\t0\t0\t{wp1[0]:.7f}\t{wp1[1]:.7f}\t5.000000\t1",
        f"3\t0\t3\t16\t0\t0\t0\t0\t{wp2[0]:.7f}\t{wp2[1]:.7f}\t5.000000\t1",
        "4\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1",
    ]
    path = tmp_path / "square.waypoints"
    path.write_text("\n".join(lines) + "\n")
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == 5
    loaded = [loader.wp(i) for i in range(loader.count())]
    assert {i.get_type() for i in loaded} == {"MISSION_ITEM"}
    # the same fields in the project's MAVLink 2 dialect (mavwp builds with whichever dialect mavutil
    # loaded first in this process, MAVLink 1 unless MAVLINK20 was set; MAVProxy talks MAVLink 2 to PX4)
    items = [mav.MAVLink_mission_item_message(*(getattr(w, f) for f in w.fieldnames)) for w in loaded]

    link, proto = Link(), make_protocol()
    seen, ack = upload(proto, link, items)
    assert ack.type == mav.MAV_MISSION_ACCEPTED, proto.last_error
    assert [m.get_type() for m in seen[:-1]] == ["MISSION_REQUEST_INT"] + ["MISSION_REQUEST"] * 4
    home_item = proto.items[0]
    # float32 degrees on the wire: half a float32 step at 47° is 1.9e-6° (19 degE7 units), at 8.5° 2.4e-7°
    assert abs(home_item.x - round(lat0 * 1e7)) <= 20 and abs(home_item.y - round(lon0 * 1e7)) <= 20
    assert home_item.frame == mav.MAV_FRAME_GLOBAL and home_item.command == WP  # stored as PX4 does: an item
    assert (proto.items[1].x, proto.items[1].y) == (0, 0)  # takeoff "here"
    n, e, d = item_position_ned(proto.items[3], HOME)
    assert (n, e, d) == pytest.approx((8.0, 8.0, -5.0), abs=0.5)  # float32 lat/lon: 0.5 m
    back = download(proto, link, use_int=False)
    assert [m.get_type() for m in back] == ["MISSION_ITEM"] * 5
    # degE7 is finer than float32 degrees: the download gives back exactly the float32 values received
    received = [link.to_vehicle(i) for i in items]
    assert [(m.x, m.y, m.z) for m in back] == [(m.x, m.y, m.z) for m in received]


def test_count_zero_and_clear_all_empty_the_mission():
    link, proto = Link(), make_protocol()
    upload(proto, link, four_waypoints(link))
    (ack,) = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, 0)), 1.0))
    assert ack.type == mav.MAV_MISSION_ACCEPTED and proto.items == () and proto.generation == 2
    upload(proto, link, four_waypoints(link))
    msg = link.m.mission_clear_all_encode(1, 1, mav.MAV_MISSION_TYPE_ALL)
    (ack,) = link.to_gcs(proto.handle(link.to_vehicle(msg), 2.0))
    assert ack.type == mav.MAV_MISSION_ACCEPTED and ack.mission_type == mav.MAV_MISSION_TYPE_ALL
    assert proto.items == () and proto.generation == 4 and proto.rejected == 0


def test_the_last_item_sent_again_gets_the_ack_again():
    link, proto = Link(), make_protocol()
    items = four_waypoints(link)
    upload(proto, link, items)
    (ack,) = link.to_gcs(proto.handle(link.to_vehicle(items[-1]), 1.0))
    assert ack.type == mav.MAV_MISSION_ACCEPTED and proto.rejected == 0 and proto.generation == 1


def test_set_current_answers_mission_current_or_refuses():
    link, proto = Link(), make_protocol()
    upload(proto, link, four_waypoints(link))
    (cur,) = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_set_current_encode(1, 1, 2)), 0.0))
    assert cur.get_type() == "MISSION_CURRENT" and cur.seq == 2 and cur.total == 5
    assert proto.current_seq == 2 and proto.current_requests == 1
    (text,) = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_set_current_encode(1, 1, 9)), 0.0))
    assert text.get_type() == "STATUSTEXT" and proto.rejected == 1 and proto.current_seq == 2


def test_messages_for_another_vehicle_are_ignored():
    link, proto = Link(), make_protocol()
    assert proto.handle(link.to_vehicle(link.m.mission_count_encode(7, 1, 3)), 0.0) == []
    assert proto.handle(link.to_vehicle(link.m.mission_request_list_encode(1, 50)), 0.0) == []
    assert proto.ignored == 2 and not proto.uploading and proto.rejected == 0


# --------------------------------------------------------------------------- refusals
def _bad(link, **kw):
    return item_int(link, 2, **kw)


REFUSALS = [
    ("unsupported command", lambda L: _bad(L, command=mav.MAV_CMD_DO_SET_SERVO), mav.MAV_MISSION_UNSUPPORTED, "command"),
    ("terrain frame", lambda L: _bad(L, frame=mav.MAV_FRAME_GLOBAL_TERRAIN_ALT), mav.MAV_MISSION_UNSUPPORTED_FRAME, "frame"),
    ("waypoint in MISSION frame", lambda L: _bad(L, frame=mav.MAV_FRAME_MISSION), mav.MAV_MISSION_UNSUPPORTED_FRAME, "frame"),
    ("latitude > 90", lambda L: _set(_bad(L), x=900_000_001), mav.MAV_MISSION_INVALID_PARAM5_X, "x"),
    ("longitude < -180", lambda L: _set(_bad(L), y=-1_800_000_001), mav.MAV_MISSION_INVALID_PARAM6_Y, "y"),
    ("altitude NaN", lambda L: _bad(L, alt=math.nan), mav.MAV_MISSION_INVALID_PARAM7, "z"),
    ("altitude infinite", lambda L: _bad(L, alt=math.inf), mav.MAV_MISSION_INVALID_PARAM7, "z"),
    ("float latitude NaN", lambda L: _float(L, x=math.nan), mav.MAV_MISSION_INVALID_PARAM5_X, "x"),
    ("float longitude 200", lambda L: _float(L, y=200.0), mav.MAV_MISSION_INVALID_PARAM6_Y, "y"),
    ("local east NaN", lambda L: _local(L, y=math.nan), mav.MAV_MISSION_INVALID_PARAM6_Y, "y"),
    ("negative hold", lambda L: _bad(L, p1=-1.0), mav.MAV_MISSION_INVALID_PARAM1, "hold time"),
    ("NaN acceptance radius", lambda L: _bad(L, p2=math.nan), mav.MAV_MISSION_INVALID_PARAM2, "acceptance radius"),
    ("infinite yaw", lambda L: _bad(L, p4=math.inf), mav.MAV_MISSION_INVALID_PARAM4, "yaw"),
    ("speed type 7", lambda L: _bad(L, command=SPEED, frame=2, p1=7.0, p2=3.0), mav.MAV_MISSION_INVALID_PARAM1, "speed type"),
    ("speed 0", lambda L: _bad(L, command=SPEED, frame=2, p1=1.0, p2=0.0), mav.MAV_MISSION_INVALID_PARAM2, "speed"),
    ("60 m from home", lambda L: _bad(L, n=60.0), mav.MAV_MISSION_ERROR, "geofence"),
    ("40 m up", lambda L: _bad(L, alt=40.0), mav.MAV_MISSION_ERROR, "geofence"),
    ("40 m down (AMSL)", lambda L: _bad(L, frame=0, alt=HOME[2] - 40.0), mav.MAV_MISSION_ERROR, "geofence"),
    ("local 51 m east", lambda L: _bad(L, frame=1, e=51.0, alt=-5.0), mav.MAV_MISSION_ERROR, "geofence"),
    ("fence item type", lambda L: _set(_bad(L), mission_type=1), mav.MAV_MISSION_UNSUPPORTED, "mission_type"),
    ("seq ahead", lambda L: _set(_bad(L), seq=3), mav.MAV_MISSION_INVALID_SEQUENCE, "sequence"),
]  # fmt: skip


def _set(msg, **fields):
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def _float(link, x=None, y=None):
    lat, lon = (v / 1e7 for v in geo(5, 5))
    x = lat if x is None else x
    y = lon if y is None else y
    return link.m.mission_item_encode(1, 1, 2, 3, WP, 0, 1, 0, 0, 0, 0, x, y, 5.0)


def _local(link, x=1.0, y=1.0):
    return link.m.mission_item_encode(1, 1, 2, mav.MAV_FRAME_LOCAL_NED, WP, 0, 1, 0, 0, 0, 0, x, y, -5.0)


@pytest.mark.parametrize(("case", "make_bad", "result", "reason"), REFUSALS, ids=[r[0] for r in REFUSALS])
def test_a_bad_item_is_refused_with_its_result_and_keeps_the_old_mission(case, make_bad, result, reason):
    link, proto = Link(), make_protocol()
    upload(proto, link, four_waypoints(link))
    old = proto.items
    items = [item_int(link, 0, WP, 1, 1), item_int(link, 1, WP, 2, 2), make_bad(link), item_int(link, 3, WP, 3, 3)]
    seen, ack = upload(proto, link, items)
    print(case, "->", proto.last_error)
    assert ack.type == result, proto.last_error
    assert (ack.target_system, ack.target_component) == GCS_ID
    assert seen[-2].get_type() == "STATUSTEXT"  # the reason comes first, then the ACK
    assert proto.rejected == 1 and proto.rejections == {reason: 1}
    assert proto.items == old and proto.generation == 1 and not proto.uploading
    assert seen[-2].text.startswith("Mission") and len(proto.last_error) <= 50  # one STATUSTEXT, not cut
    if reason == "geofence":
        assert "geofence" in seen[-2].text


@pytest.mark.parametrize(
    ("command", "frame", "alt"),
    [(TAKEOFF, REL, 5.0), (LAND, REL, 0.0), (LAND, mav.MAV_FRAME_GLOBAL_INT, 0.0)],
    ids=["takeoff here", "land here", "land at AMSL 0"],
)
def test_takeoff_and_land_where_the_vehicle_is_pass_the_fence(command, frame, alt):
    """lat = lon = 0 is 'here' for TAKEOFF / LAND; a LAND altitude is not an altitude to fly to."""
    link, proto = Link(), make_protocol()
    msg = link.m.mission_item_int_encode(1, 1, 0, frame, command, 0, 1, 0, 0, 0, math.nan, 0, 0, alt)
    _, ack = upload(proto, link, [msg])
    assert ack.type == mav.MAV_MISSION_ACCEPTED, proto.last_error


def test_a_waypoint_at_lat_lon_zero_is_outside_the_fence():
    link, proto = Link(), make_protocol()
    msg = link.m.mission_item_int_encode(1, 1, 0, REL, WP, 0, 1, 0, 0, 0, math.nan, 0, 0, 5.0)
    _, ack = upload(proto, link, [msg])
    assert ack.type == mav.MAV_MISSION_ERROR and proto.rejections == {"geofence": 1}


def test_a_fence_of_zero_means_no_limit_as_px4():
    link, proto = Link(), make_protocol(max_horizontal_m=0.0, max_vertical_m=0.0)
    _, ack = upload(proto, link, [item_int(link, 0, WP, 5000.0, 0.0, alt=900.0)])
    assert ack.type == mav.MAV_MISSION_ACCEPTED


def test_the_fence_applies_as_set_at_the_next_upload():
    link, proto = Link(), make_protocol()
    items = [item_int(link, 0, WP, 45.0, 0.0)]
    assert upload(proto, link, items)[1].type == mav.MAV_MISSION_ACCEPTED
    proto.max_horizontal_m = 40.0  # a PARAM_SET of GF_MAX_HOR_DIST
    assert upload(proto, link, items)[1].type == mav.MAV_MISSION_ERROR


def test_too_many_items_is_no_space():
    link, proto = Link(), make_protocol()
    text, ack = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, MAX_ITEMS + 1)), 0.0))
    assert ack.type == mav.MAV_MISSION_NO_SPACE and proto.rejections == {"no_space": 1} and not proto.uploading
    (req,) = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, MAX_ITEMS)), 0.0))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0


@pytest.mark.parametrize("mission_type", [mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY])
@pytest.mark.parametrize("kind", ["count", "request_list", "request_int", "clear_all"])
def test_fence_and_rally_are_unsupported(kind, mission_type):
    link, proto = Link(), make_protocol()
    msg = {
        "count": lambda: link.m.mission_count_encode(1, 1, 2, mission_type),
        "request_list": lambda: link.m.mission_request_list_encode(1, 1, mission_type),
        "request_int": lambda: link.m.mission_request_int_encode(1, 1, 0, mission_type),
        "clear_all": lambda: link.m.mission_clear_all_encode(1, 1, mission_type),
    }[kind]()
    text, ack = link.to_gcs(proto.handle(link.to_vehicle(msg), 0.0))
    assert text.get_type() == "STATUSTEXT"
    assert ack.type == mav.MAV_MISSION_UNSUPPORTED and ack.mission_type == mission_type
    assert proto.rejections == {"mission_type": 1} and not proto.uploading


@pytest.mark.parametrize("kind", ["write", "request"])
def test_partial_transfers_are_unsupported_not_silent(kind):
    link, proto = Link(), make_protocol()
    upload(proto, link, four_waypoints(link))
    build = link.m.mission_write_partial_list_encode if kind == "write" else link.m.mission_request_partial_list_encode
    text, ack = link.to_gcs(proto.handle(link.to_vehicle(build(1, 1, 1, 2)), 0.0))
    assert ack.type == mav.MAV_MISSION_UNSUPPORTED and proto.rejections == {"partial": 1}
    assert len(proto.items) == 5 and proto.generation == 1


def test_a_repeated_item_is_requested_on_not_refused():
    link, proto = Link(), make_protocol()
    items = four_waypoints(link)
    link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, len(items))), 0.0))
    proto.handle(link.to_vehicle(items[0]), 0.0)
    (req,) = link.to_gcs(proto.handle(link.to_vehicle(items[0]), 0.1))  # the GCS resends item 0
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 1
    assert proto.duplicates == 1 and proto.rejected == 0 and proto.uploading


def test_download_of_a_missing_item_is_an_invalid_sequence():
    link, proto = Link(), make_protocol()
    upload(proto, link, four_waypoints(link))
    text, ack = link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_request_int_encode(1, 1, 5)), 0.0))
    assert ack.type == mav.MAV_MISSION_INVALID_SEQUENCE and proto.rejections == {"sequence": 1}


def test_an_item_without_an_upload_is_refused():
    link, proto = Link(), make_protocol()
    text, ack = link.to_gcs(proto.handle(link.to_vehicle(item_int(link, 0)), 0.0))
    assert ack.type == mav.MAV_MISSION_ERROR and proto.rejections == {"no_upload": 1}


def test_a_second_gcs_is_denied_during_an_upload_and_the_first_completes():
    link, other, proto = Link(), Link(OTHER_GCS_ID), make_protocol()
    items = four_waypoints(link)
    link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, len(items))), 0.0))
    text, ack = other.to_gcs(proto.handle(other.to_vehicle(other.m.mission_count_encode(1, 1, 2)), 0.0))
    assert ack.type == mav.MAV_MISSION_DENIED and (ack.target_system, ack.target_component) == OTHER_GCS_ID
    text, ack = other.to_gcs(proto.handle(other.to_vehicle(item_int(other, 0)), 0.0))
    assert ack.type == mav.MAV_MISSION_DENIED and proto.uploading
    for it in items:
        (reply,) = link.to_gcs(proto.handle(link.to_vehicle(it), 0.0))
    assert reply.get_type() == "MISSION_ACK" and reply.type == mav.MAV_MISSION_ACCEPTED
    assert len(proto.items) == 5 and proto.rejections == {"busy": 2}


def test_an_item_not_received_is_requested_again_then_the_upload_times_out():
    link, proto = Link(), make_protocol()
    upload(proto, link, four_waypoints(link))
    old = proto.items
    items = four_waypoints(link)
    link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, len(items))), 10.0))
    proto.handle(link.to_vehicle(items[0]), 10.1)  # progress at 10.1, item 1 requested
    assert proto.poll(10.1 + RETRY_S / 2) == []
    (req,) = link.to_gcs(proto.poll(10.1 + RETRY_S))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 1
    assert proto.poll(10.1 + RETRY_S * 1.5) == []  # the retry restarted the retry clock
    retries = 1
    t = 10.1 + RETRY_S
    while t + RETRY_S < 10.1 + TIMEOUT_S:
        t += RETRY_S
        (req,) = link.to_gcs(proto.poll(t))
        assert req.seq == 1
        retries += 1
    assert proto.uploading and proto.rejected == 0
    text, ack = link.to_gcs(proto.poll(10.1 + TIMEOUT_S))
    print(f"{retries} requests again, then: {text.text!r}")
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED and proto.rejections == {"timeout": 1}
    assert not proto.uploading and proto.items == old and proto.poll(20.0) == []


def test_the_gcs_cancelling_ends_its_upload_without_a_refusal():
    link, proto = Link(), make_protocol()
    link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, 3)), 0.0))
    cancel = link.m.mission_ack_encode(1, 1, mav.MAV_MISSION_OPERATION_CANCELLED)
    assert proto.handle(link.to_vehicle(cancel), 0.1) == []
    assert not proto.uploading and proto.rejected == 0 and proto.poll(10.0) == []


def test_random_items_never_raise_and_every_refusal_is_counted():
    """Garbage in every field of MISSION_ITEM / MISSION_ITEM_INT: an ACK each time, never an exception."""
    rng = random.Random(15)
    specials = [math.nan, math.inf, -math.inf, 0.0, -1.0, 1e30, -1e30, 91.0, 1e-30]
    link = Link()
    for _ in range(300):
        proto = make_protocol()
        link.to_gcs(proto.handle(link.to_vehicle(link.m.mission_count_encode(1, 1, 1)), 0.0))
        f = [rng.choice(specials + [rng.uniform(-200, 200)]) for _ in range(7)]
        cmd = rng.choice([16, 19, 20, 21, 22, 178, 183, 0, 65535])
        frame = rng.choice([0, 1, 2, 3, 5, 6, 10, 255])
        if rng.random() < 0.5:
            msg = link.m.mission_item_encode(1, 1, 0, frame, cmd, 0, 1, *f)
        else:
            x, y = (
                rng.choice([0, 1, -(1 << 31), (1 << 31) - 1, rng.randint(-2_000_000_000, 2_000_000_000)]) for _ in "xy"
            )
            msg = link.m.mission_item_int_encode(1, 1, 0, frame, cmd, 0, 1, *f[:4], x, y, f[6])
        replies = link.to_gcs(proto.handle(link.to_vehicle(msg), 0.0))
        ack = replies[-1]
        assert ack.get_type() == "MISSION_ACK"
        if ack.type == mav.MAV_MISSION_ACCEPTED:
            assert len(proto.items) == 1 and proto.rejected == 0
        else:
            assert proto.rejected == 1 and proto.items == () and replies[0].get_type() == "STATUSTEXT"


@pytest.mark.parametrize(
    "kw",
    [
        {"system_id": 256},
        {"home": (95.0, 0.0, 0.0)},
        {"home": (math.nan, 0.0, 0.0)},
        {"max_horizontal_m": math.nan},
        {"max_items": 0},
    ],
)
def test_bad_protocol_settings_are_a_clear_error(kw):
    with pytest.raises(ValueError):
        make_protocol(**kw)


# --------------------------------------------------------------------------- runner
class Follower:
    """A scripted position trace: the vehicle moves straight at the target at speed_m_s (virtual time)."""

    def __init__(self, position=(0.0, 0.0, 0.0), speed_m_s=2.0, dt=0.05) -> None:
        self.p = list(position)
        self.speed, self.dt = speed_m_s, dt
        self.t = 0.0

    def move(self, target) -> None:
        self.t += self.dt
        if target is None:
            return
        delta = [target[i] - self.p[i] for i in range(3)]
        dist = math.sqrt(sum(v * v for v in delta))
        step = min(dist, self.speed * self.dt)
        if dist > 0:
            self.p = [self.p[i] + delta[i] * step / dist for i in range(3)]


def fly(runner, vehicle, max_s=200.0):
    """Step the runner until "done" or "rtl" (the bridge leaves the mission); the log of (t, step, position)."""
    log = []
    runner.start(0, vehicle.t)
    while vehicle.t < max_s:
        step = runner.step(tuple(vehicle.p), 0.0, vehicle.t)
        log.append((vehicle.t, step, tuple(vehicle.p)))
        if step.action in ("done", "rtl"):
            return log
        vehicle.move(step.target)
    raise AssertionError(f"mission not done after {max_s} s at item {runner.current}")


def reached(log):
    return [m.seq for _, s, _ in log for m in s.messages if m.get_type() == "MISSION_ITEM_REACHED"]


def currents(log):
    return [(m.seq, m.mission_state) for _, s, _ in log for m in s.messages if m.get_type() == "MISSION_CURRENT"]


def accepted(items) -> tuple[MissionItem, ...]:
    link, proto = Link(), make_protocol()
    _, ack = upload(proto, link, items)
    assert ack.type == mav.MAV_MISSION_ACCEPTED, proto.last_error
    return proto.items


def test_a_four_waypoint_mission_is_flown_in_order_from_the_ground():
    link = Link()
    items = accepted(four_waypoints(link))
    runner = MissionRunner(items, home=HOME, takeoff_alt_m=2.5, acceptance_radius_m=0.5)
    log = fly(runner, Follower())
    assert reached(log) == [0, 1, 2, 3]  # the RTL item (4) hands over to the bridge's RTL, never "reached"
    active = mav.MISSION_STATE_ACTIVE
    assert currents(log) == [(0, active), (1, active), (2, active), (3, active), (4, active)]
    # PX4's implicit takeoff: straight up over the start until 5 m (the first waypoint's altitude)
    leave = next(p for _, _, p in log if math.hypot(p[0], p[1]) > 0.05)
    assert leave[2] == pytest.approx(-5.0, abs=0.5 + 0.1)  # within the acceptance radius (+ one 0.1 m move)
    # each waypoint is reached within its acceptance radius (0.5 m) of its point, in order
    for seq in range(4):
        point = item_position_ned(runner.items[seq], HOME)
        at = next(p for _, s, p in log if seq in [m.seq for m in s.messages if m.get_type() == "MISSION_ITEM_REACHED"])
        assert math.dist(at, point) <= 0.5 + 1e-9
    # the 1 s hold at item 1: reached 1 s after arriving (one step of 0.05 s of slack)
    wp1 = item_position_ned(runner.items[1], HOME)
    arrive = next(t for t, s, p in log if math.dist(p, wp1) <= 0.5)
    done1 = next(t for t, s, p in log if 1 in [m.seq for m in s.messages if m.get_type() == "MISSION_ITEM_REACHED"])
    assert 1.0 <= done1 - arrive <= 1.0 + 0.05 + 1e-9
    assert [s.action for _, s, _ in log if s.action == "loiter"]  # held
    last = log[-1][1]
    assert last.action == "rtl" and last.target is None and runner.current == 4
    again = runner.step((0.0, 0.0, -5.0), 0.0, 999.0)  # until the bridge leaves the mission
    assert again.action == "rtl" and again.messages == []
    print(f"flown in {log[-1][0]:.2f} s virtual, {len(log)} steps, items reached {reached(log)}")


def test_takeoff_speed_loiter_land_then_rtl():
    link = Link()
    items = accepted(
        [
            item_int(link, 0, TAKEOFF, alt=1.0),  # below MIS_TAKEOFF_ALT: climbs to 3 m
            item_int(link, 1, SPEED, frame=2, p1=1.0, p2=4.0, p3=-1.0, alt=0.0),
            item_int(link, 2, LOITER, 6, 0, alt=3.0, p1=2.0),
            item_int(link, 3, SPEED, frame=2, p1=1.0, p2=-2.0, alt=0.0),
            item_int(link, 4, LAND, 6, 6, alt=0.0),
            item_int(link, 5, TAKEOFF, alt=3.0),
            _set(item_int(link, 6, DELAY, frame=2, p1=1.5, p2=-1.0, p3=-1.0, p4=-1.0, alt=0.0), z=0.0),
            item_int(link, 7, RTL, alt=0.0),
        ]
    )
    runner = MissionRunner(items, home=HOME, takeoff_alt_m=3.0)
    log = fly(runner, Follower())
    assert reached(log) == [0, 1, 2, 3, 4, 5, 6]
    climb = [p[2] for t, s, p in log if s.target is not None and s.target[:2] == (0.0, 0.0)]
    assert min(climb) == pytest.approx(-3.0, abs=0.5 + 0.1)  # the takeoff went to 3 m, not 1 m
    # DO_CHANGE_SPEED is passed at once: reached in the same step as the takeoff before it
    step_of = {
        seq: i
        for i, (_, s, _) in enumerate(log)
        for m in s.messages
        if m.get_type() == "MISSION_ITEM_REACHED"
        for seq in [m.seq]
    }
    assert step_of[1] == step_of[0] and step_of[3] == step_of[2]
    speeds = {s.speed_m_s for _, s, _ in log[step_of[1] : step_of[2]]}
    assert speeds == {4.0} and log[step_of[3]][1].speed_m_s is None and log[-1][1].speed_m_s is None
    # the loiter held 2 s at (6, 0, -3)
    loiter = [t for t, s, p in log[step_of[1] : step_of[2] + 1] if s.action == "loiter"]
    assert loiter and max(loiter) - min(loiter) == pytest.approx(2.0, abs=0.05 + 1e-9)
    # NAV_LAND: fly over (6, 6) at the loiter's altitude, then "land" straight down
    ln, le, _ = item_position_ned(runner.items[4], HOME)  # (6, 6) to the degE7 quantum (1.1 cm)
    landing = [p for t, s, p in log[step_of[3] : step_of[4]] if s.action == "land"]
    assert landing and all(math.hypot(p[0] - ln, p[1] - le) <= 0.5 + 1e-9 for p in landing)
    assert landing[0][2] == pytest.approx(-3.0, abs=1e-9)  # the descent starts at the loiter's altitude
    # NAV_DELAY: 1.5 s where the takeoff left the vehicle (3 m over the landing point)
    # (it starts in the step that completes the takeoff and ends 1.5 s later, within one 0.05 s step)
    assert log[step_of[6]][0] - log[step_of[5]][0] == pytest.approx(1.5, abs=0.05 + 1e-9)
    delay = log[step_of[5] : step_of[6]]
    assert {s.action for _, s, _ in delay} == {"loiter"}
    assert {s.target for _, s, _ in delay} == {log[step_of[5] - 1][1].target}
    assert log[-1][1].action == "rtl" and log[-1][1].target is None


def test_a_takeoff_item_above_its_altitude_is_reached_at_once_not_flown_down_to():
    link = Link()
    items = accepted([item_int(link, 0, TAKEOFF, alt=3.0), item_int(link, 1, WP, 4, 0, alt=10.0)])
    runner = MissionRunner(items, home=HOME, takeoff_alt_m=2.5)
    runner.start()
    first = runner.step((0.0, 0.0, -10.0), 0.0, 0.0)
    assert [m.get_type() for m in first.messages] == ["MISSION_CURRENT", "MISSION_ITEM_REACHED", "MISSION_CURRENT"]
    assert runner.current == 1 and first.target[2] == pytest.approx(-10.0)


def test_mis_takeoff_alt_zero_takes_off_to_the_first_waypoint():
    """PX4's MIS_TAKEOFF_ALT may be 0 (the bridge's parameter table allows it): no crash, the climb
    goes to the waypoint's own altitude."""
    link = Link()
    runner = MissionRunner(accepted([item_int(link, 0, WP, 4, 0, alt=3.0)]), home=HOME, takeoff_alt_m=0.0)
    runner.start()
    first = runner.step((0.0, 0.0, 0.0), 0.0, 0.0)
    assert first.action == "fly" and first.target == pytest.approx((0.0, 0.0, -3.0, 0.0))
    assert reached(fly(runner, Follower())) == [0]


def test_the_qgc_home_item_is_reached_at_once_on_the_ground():
    link = Link()
    home_item = link.m.mission_item_int_encode(
        1, 1, 0, mav.MAV_FRAME_GLOBAL_INT, WP, 1, 1, 0, 0, 0, 0, *geo(0, 0), HOME[2]
    )
    items = accepted([home_item, item_int(link, 1, WP, 5, 0, alt=4.0), item_int(link, 2, LAND, alt=0.0)])
    runner = MissionRunner(items, home=HOME, takeoff_alt_m=2.5)
    runner.start()
    first = runner.step((0.0, 0.0, 0.0), 0.0, 0.0)
    assert [m.get_type() for m in first.messages] == ["MISSION_CURRENT", "MISSION_ITEM_REACHED", "MISSION_CURRENT"]
    assert runner.current == 1 and first.action == "fly" and first.target == pytest.approx((0, 0, -4.0, 0.0))
    log = fly(runner, Follower())
    assert reached(log) == [0, 1, 2]


def test_autocontinue_zero_holds_the_reached_item():
    link = Link()
    items = accepted([item_int(link, 0, WP, 0, 0, alt=2.0, auto=0), item_int(link, 1, WP, 4, 0, alt=2.0)])
    runner = MissionRunner(items, home=HOME, takeoff_alt_m=2.0)
    runner.start()
    vehicle = Follower()
    for _ in range(400):
        step = runner.step(tuple(vehicle.p), 0.0, vehicle.t)
        vehicle.move(step.target)
    assert runner.current == 0 and step.action == "loiter" and step.target == pytest.approx((0, 0, -2.0, 0))
    runner.start(1)
    assert fly_from(runner, vehicle) == [1]


def fly_from(runner, vehicle):
    seqs = []
    for _ in range(2000):
        step = runner.step(tuple(vehicle.p), 0.0, vehicle.t)
        seqs += [m.seq for m in step.messages if m.get_type() == "MISSION_ITEM_REACHED"]
        if step.action == "done":
            return seqs
        vehicle.move(step.target)
    raise AssertionError("not done")


def test_yaw_of_an_item_is_used_and_kept():
    link = Link()
    items = accepted([item_int(link, 0, WP, 0, 0, alt=2.0, p4=90.0), item_int(link, 1, WP, 3, 0, alt=2.0)])
    runner = MissionRunner(items, home=HOME, takeoff_alt_m=2.0)
    runner.start()
    step = runner.step((0.0, 0.0, -2.0), 0.3, 0.0)
    assert step.target[3] == pytest.approx(math.pi / 2)
    assert runner.current == 1 and runner.step((0.0, 0.0, -2.0), 0.3, 0.1).target[3] == pytest.approx(math.pi / 2)


def test_runner_refuses_bad_starts_and_an_empty_mission_is_done():
    link = Link()
    runner = MissionRunner(accepted(four_waypoints(link)), home=HOME, takeoff_alt_m=2.5)
    with pytest.raises(ValueError, match="cannot start at 5"):
        runner.start(5)
    for bad in (-1.0, math.nan):
        with pytest.raises(ValueError, match="takeoff_alt_m"):
            MissionRunner((), home=HOME, takeoff_alt_m=bad)
    with pytest.raises(ValueError, match="acceptance_radius_m"):
        MissionRunner((), home=HOME, takeoff_alt_m=2.5, acceptance_radius_m=0.0)
    empty = MissionRunner((), home=HOME, takeoff_alt_m=2.5)
    empty.start()
    step = empty.step((0.0, 0.0, 0.0), 0.0, 0.0)
    assert step.action == "done" and step.target is None


def mavsdk_items(link, with_takeoff_and_land=False):
    """The MISSION_ITEM_INTs MAVSDK's mission plugin builds (mission_impl.cpp, convert_to_int_items) for
    four MissionItems at 5 m, the first with speed_m_s 3 and loiter_time_s 2, then
    set_return_to_launch_after_mission(True)."""
    nan = math.nan
    out = []

    def add(frame, command, p, x=0, y=0, z=0.0):
        seq = len(out)
        out.append(link.m.mission_item_int_encode(1, 1, seq, frame, command, int(seq == 0), 1, *p, x, y, z))

    corners = [(10, 0), (10, 10), (0, 10), (0, 0)]
    if with_takeoff_and_land:
        add(REL, TAKEOFF, (nan, nan, nan, nan), *geo(0, 0), 5.0)
    for i, (n, e) in enumerate(corners):
        add(REL, WP, (0.5, 1.0, 0.0, nan), *geo(n, e), 5.0)  # hold 0.5 s (not fly-through), radius 1 m
        if i == 0:
            add(mav.MAV_FRAME_MISSION, SPEED, (1.0, 3.0, -1.0, 0.0), 0, 0, nan)
            add(mav.MAV_FRAME_MISSION, DELAY, (2.0, -1.0, -1.0, -1.0))
    if with_takeoff_and_land:
        add(REL, LAND, (nan, nan, nan, nan), *geo(0, 0), 0.0)
    else:
        add(mav.MAV_FRAME_MISSION, RTL, (nan, nan, nan, nan))
    return out


@pytest.mark.parametrize("with_takeoff_and_land", [False, True], ids=["then RTL", "takeoff and land actions"])
def test_a_mission_as_mavsdk_builds_it_is_accepted_flown_and_seen_finished(with_takeoff_and_land):
    link, proto = Link(), make_protocol()
    sent = mavsdk_items(link, with_takeoff_and_land)
    _, ack = upload(proto, link, sent)
    assert ack.type == mav.MAV_MISSION_ACCEPTED, proto.last_error
    assert [wire_fields(m) for m in download(proto, link)] == [wire_fields(link.to_vehicle(m)) for m in sent]
    runner = MissionRunner(proto.items, home=HOME, takeoff_alt_m=2.5)
    log = fly(runner, Follower())
    seqs = reached(log)
    assert seqs == sorted(seqs) == list(range(len(seqs)))
    # MAVSDK's is_mission_finished: last reached + (2 with RTL after the mission, else 1) == item count
    assert seqs[-1] + (1 if with_takeoff_and_land else 2) == len(sent)
    assert log[-1][1].action == ("done" if with_takeoff_and_land else "rtl")
    if with_takeoff_and_land:
        assert currents(log)[-1] == (len(sent) - 1, mav.MISSION_STATE_COMPLETE)
        assert -log[-1][2][2] < GROUND_ALT_M
