"""Bridge to a real ground-control station: standard MAVLink 2 on UDP.

:class:`GcsBridge` makes the emulated vehicle look like a PX4 quadrotor to
QGroundControl, MAVProxy, MAVSDK or a pymavlink script.  It is a component that
lives in any process that has a :class:`~wavehil.shared.transport.Node` (the launcher,
the ground station, or its own ``wavehil gcs-bridge`` process):

Zenoh side (through the node's session)
    subscribes ``telemetry`` (ATTITUDE, LOCAL_POSITION_NED,
    WAVEHIL_LOOP_STATUS), ``ground`` (WAVEHIL_GROUND_STATUS: current setpoint,
    controller, receiver, ε) and ``events`` (STATUSTEXT, forwarded to the
    GCS); publishes SET_POSITION_TARGET_LOCAL_NED on ``setpoint``,
    WAVEHIL_MODE on ``mode`` and its own STATUSTEXT on ``events``.  The
    subscriptions feed the bridge's *own* queue (not ``node.inbox``, which the
    owner's loop drains for its own keys); the Zenoh callbacks only enqueue.

UDP side (common.xml messages only, sysid = vehicle id, compid 1)
    ``udp:HOST:PORT`` (or ``udpout:``) *sends* to a GCS listening on
    HOST:PORT, the way PX4 SITL sends to QGroundControl on 14550; replies
    come back to the bridge's own ephemeral port.  ``udpin:HOST:PORT``
    listens on HOST:PORT and answers whoever sent the last valid frame.
    (Note that pymavlink's ``mavutil`` reads a bare ``udp:`` as *listen*;
    here it means *send*, as in PX4's and QGroundControl's usage.)

Sent streams (default rates; ``MAV_CMD_SET_MESSAGE_INTERVAL`` changes them):
HEARTBEAT 1 Hz, SYS_STATUS 1 Hz, ATTITUDE 20 Hz, LOCAL_POSITION_NED 20 Hz,
GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT 2 Hz (3D fix), POSITION_TARGET_LOCAL_NED
2 Hz (the ground station's current setpoint), HOME_POSITION 0.5 Hz;
AUTOPILOT_VERSION on request.  Streams run only while the vehicle's telemetry
is fresh (< 1.5 s old): when the vehicle stops, the GCS sees the link go quiet
instead of a heartbeat from a bridge that does not know the vehicle's state
(mavlink devguide, heartbeat service).

Identity: ``MAV_TYPE_QUADROTOR`` with ``MAV_AUTOPILOT_PX4``.  The bridge
implements PX4's *offboard* contract - position + yaw
SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, PX4's SITL ports and
default home - and PX4's custom_mode encoding (main mode << 16 | sub mode <<
24) names exactly what it does: OFFBOARD while following GCS setpoints,
AUTO.TAKEOFF / AUTO.LOITER / AUTO.LAND / AUTO.RTL after the matching commands
(GCSs decode these to names; MAVProxy prints ``Mode OFFBOARD``).  ArduPilot's
id would make GCSs expect ArduPilot's parameter set and mode numbers.
Armed (SAFETY_ARMED) while the loop runs; system_status ACTIVE, CRITICAL on a
tilt verdict, EMERGENCY when the plant is frozen (nan/singular).

Received: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (table
:data:`~wavehil.app.gcs.params.PARAMS`, all MAV_PARAM_TYPE_REAL32), COMMAND_LONG and COMMAND_INT
(answered with COMMAND_ACK, see :meth:`GcsBridge._command`),
SET_POSITION_TARGET_LOCAL_NED (position + yaw only, validated with the same
:class:`~wavehil.groundstation.setpoint.SetpointLimits` as the dashboard, the ground
station validates again), MISSION_REQUEST_LIST (``MISSION_COUNT 0``: no mission
support, but GCSs stop waiting), FILE_TRANSFER_PROTOCOL (answered with a NAK so
MAVProxy falls back to PARAM_REQUEST_LIST at once instead of after a 10 s FTP
timeout), HEARTBEAT (GCS presence).  Everything else is counted in
``ignored``; undecodable input (garbage, other dialects' messages, signed or
MAVLink 1 frames, bad CRC) in ``rx_rejects``; frames for another system or
component in ``wrong_target`` - never an exception.

Threading: either call :meth:`GcsBridge.poll` from the owner's loop (it never
blocks: drains UDP, drains the bridge's queue, sends what is due; wake it at
least every 20 ms, :meth:`GcsBridge.fileno` and :meth:`GcsBridge.next_wakeup`
help with ``select``), or :meth:`GcsBridge.start` a thread that does exactly
that.  That thread publishes on Zenoh with ``put`` (allowed: it is not a Zenoh
callback); it never declares or closes anything.  Close the bridge before the
node.
"""

from __future__ import annotations

import math
import queue
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from importlib.metadata import version

from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.shared.mavcodes import verdict_name
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.mavlink import wavehil_v20 as mav
from wavehil.shared.runtime import log
from wavehil.shared.signing_setup import OFF
from wavehil.shared.transport import Keys

from .geo import DEFAULT_HOME, ned_to_geodetic, parse_endpoint, parse_home
from .params import PARAM_INDEX, PARAMS

__all__ = ["DEFAULT_STREAMS", "PX4_MODES", "REQUESTABLE", "GcsBridge"]

TELEMETRY_TIMEOUT_S = 1.5
SETPOINT_RESEND_S = 1.0  # a repeated identical GCS setpoint is forwarded at most this often
TEXT_REPEAT_S = 1.0  # an identical STATUSTEXT is sent at most this often
MIN_INTERVAL_S = 0.01  # SET_MESSAGE_INTERVAL: at most 100 Hz
TYPE_MASK_POSITION_YAW = 2552
_VEL_ACC_BITS = 0b1_1111_1000  # ignore vx vy vz afx afy afz
_POS_BITS = 0b111
_YAW_BIT = 1 << 10
_UINT16_MAX = 65535
_BRIDGE_COMPONENT = mav.MAV_COMP_ID_UDP_BRIDGE  # 240: the bridge's id on the Zenoh side (sysid 255)


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


#: PX4 custom_mode values the bridge reports (px4_custom_mode.h: main OFFBOARD 6, AUTO 4 with
#: sub modes TAKEOFF 2, LOITER 3, RTL 5, LAND 6).
PX4_MODES = {
    "OFFBOARD": _px4_mode(6),
    "TAKEOFF": _px4_mode(4, 2),
    "LOITER": _px4_mode(4, 3),
    "RTL": _px4_mode(4, 5),
    "LAND": _px4_mode(4, 6),
}
_BASE_MODE = (
    mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mav.MAV_MODE_FLAG_AUTO_ENABLED
    | mav.MAV_MODE_FLAG_GUIDED_ENABLED
    | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
)  # 29, as PX4 sends

_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_GEOFENCE
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)
_CONTROL_BITS = (
    mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_AHRS
)

#: Streams and their default intervals [s].
DEFAULT_STREAMS: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5,
    mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.5,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
}
#: Messages MAV_CMD_REQUEST_MESSAGE can ask for.
REQUESTABLE = set(DEFAULT_STREAMS) | {mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

# MAVFTP (mavlink devguide, file transfer protocol): header <HBBBBBBI then data
_FTP_HEADER = struct.Struct("<HBBBBBBI")
_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --------------------------------------------------------------------------- the bridge
class GcsBridge:
    """See the module docstring.

    Parameters
    ----------
    node : wavehil.shared.transport.Node
    endpoint_spec : str
        ``udp:HOST:PORT`` (send to a listening GCS), ``udpin:HOST:PORT``
        (listen; port 0 picks a free one, see :attr:`local_address`).
    home : (lat °, lon °, alt m AMSL)
        Geodetic position of the NED origin.
    vehicle_id : int, optional
        MAVLink system id and Zenoh key prefix (default ``node.keys.vehicle_id``).
    params : dict, optional
        Initial values by parameter name (see :data:`~wavehil.app.gcs.params.PARAMS`), e.g. from
        :func:`~wavehil.app.gcs.arguments.params_from_args`.  ValueError for unknown names or invalid values.
    limits : wavehil.groundstation.setpoint.SetpointLimits, optional
        Validation of every GCS setpoint (default: the dashboard's).
    clock : callable
        Monotonic seconds (tests may pass a fake).
    signing : wavehil.shared.signing_setup.SigningSetup, optional
        When the Zenoh side signs (``signing.enabled``): what the bridge
        publishes is signed with link id ``LINK_IDS["gcs"]`` and each of its
        three subscriptions verifies with its own verifier (frames of one
        sender arrive on several keys).  The UDP side is not signed.
    """

    def __init__(
        self,
        node,
        endpoint_spec: str = "udp:127.0.0.1:14550",
        home=DEFAULT_HOME,
        vehicle_id: int | None = None,
        params: dict | None = None,
        limits=None,
        clock: Callable[[], float] = time.monotonic,
        signing=None,
    ):
        self.node = node
        self.vid = node.keys.vehicle_id if vehicle_id is None else int(vehicle_id)
        self.keys = node.keys if self.vid == node.keys.vehicle_id else Keys(self.vid)
        self.home = parse_home(home)
        self.limits = limits if limits is not None else SetpointLimits(min_altitude_m=-5.0)
        self.clock = clock
        self.mode, host, port = parse_endpoint(endpoint_spec)
        self.endpoint_spec = endpoint_spec
        # parameters
        self.values = [float(p.default) for p in PARAMS]
        lim = self.limits
        for name, value in (
            ("WH_FENCE_M", lim.geofence_m),
            ("WH_ALT_MAX_M", lim.max_altitude_m),
            ("WH_ALT_MIN_M", lim.min_altitude_m),
            ("WH_MAX_STEP_M", lim.max_step_m),
        ):
            self.values[PARAM_INDEX[name]] = float(value)
        for name, value in (params or {}).items():
            idx = PARAM_INDEX.get(name)
            if idx is None:
                raise ValueError(f"unknown GCS parameter {name!r}; known: {', '.join(PARAM_INDEX)}")
            try:
                self.values[idx] = PARAMS[idx].check(value)
            except ValueError as exc:
                raise ValueError(f"GCS parameter {name}={value!r}: {exc}") from None
        self._pending: dict[int, float] = {}  # param index -> time of a live PARAM_SET
        # MAVLink endpoints: GCS-facing (the vehicle's ids) and Zenoh-facing (a ground-side component)
        self.gcs_ep = MavEndpoint(system_id=self.vid, component_id=mav.MAV_COMP_ID_AUTOPILOT1, dialect=mav)
        self.rx_ep = MavEndpoint(system_id=self.vid, component_id=mav.MAV_COMP_ID_AUTOPILOT1, dialect=mav)
        signing = signing or OFF
        self.zep = signing.endpoint("gcs", 255, _BRIDGE_COMPONENT, verify=False)
        self.zenoh_rx = {
            tag: signing.endpoint("gcs", 255, _BRIDGE_COMPONENT) for tag in ("telemetry", "ground", "events")
        }
        # UDP
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            if self.mode == "in":
                self.sock.bind((host, port))
                self.remote = None
            else:
                self.remote = (socket.gethostbyname(host), port)
                local = "127.0.0.1" if self.remote[0].startswith("127.") else "0.0.0.0"
                self.sock.bind((local, 0))
        except OSError:
            self.sock.close()
            raise
        self.local_address = self.sock.getsockname()
        # Zenoh
        self.pub_setpoint = node.publisher(self.keys.setpoint)
        self.pub_mode = node.publisher(self.keys.mode)
        self.pub_events = node.publisher(self.keys.events, realtime=False)
        self._inbox: queue.Queue = queue.Queue()  # see wavehil.shared.transport.Node.inbox
        self._subs = []
        inbox = self._inbox
        for key, tag in (
            (self.keys.telemetry, "telemetry"),
            (self.keys.ground, "ground"),
            (self.keys.events, "events"),
        ):

            def on_sample(sample, tag=tag):  # Zenoh thread: enqueue only
                inbox.put((tag, sample.payload.to_bytes()))

            self._subs.append(node.session.declare_subscriber(key, on_sample))
        # vehicle state from Zenoh
        self.attitude = None
        self.position = None
        self.loop_status = None
        self.ground_status = None
        self.last_telemetry = -math.inf
        # commanded state
        self.custom_mode = PX4_MODES["OFFBOARD"]
        self.target: tuple | None = None  # last setpoint forwarded (n, e, d, yaw)
        self.target_t = -math.inf
        self._auto_target = None  # takeoff / RTL target to switch to LOITER at
        # streams
        self.intervals = dict(DEFAULT_STREAMS)
        self._next_due = {mid: 0.0 for mid in self.intervals}
        # counters
        self.rx_datagrams = 0
        self.rx_messages: dict[str, int] = {}
        self.ignored: dict[str, int] = {}
        self.wrong_target = 0
        self.tx: dict[str, int] = {}
        self.tx_errors = 0
        self.tx_no_remote = 0
        self.setpoints_forwarded = 0
        self.setpoints_rejected = 0
        self.modes_published = 0
        self.internal_errors = 0
        self.texts_suppressed = 0
        self.gcs_heartbeats = 0
        self.gcs_address = None
        self._text_times: dict[str, float] = {}
        self._text_id = 0
        self._thread = None
        self._stop = threading.Event()
        self._lock = threading.Lock()  # poll() vs summary() from another thread
        self._closed = False

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> GcsBridge:
        """Run :meth:`poll` on a thread of its own (sleeps in ``select`` on the socket, ≤ 20 ms)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"gcs-bridge-{self.vid}", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.wait(0.02)
            if self._stop.is_set():
                break
            self.poll()

    def wait(self, max_s: float = 0.02) -> None:
        """Sleep until UDP input arrives, a stream is due, or ``max_s`` passes."""
        timeout = max(0.0, min(max_s, self.next_wakeup()))
        try:
            select.select([self.sock], [], [], timeout)
        except (OSError, ValueError):  # socket closed under us: close() is running
            time.sleep(timeout)

    def fileno(self) -> int:
        return self.sock.fileno()

    def next_wakeup(self, now: float | None = None) -> float:
        """Seconds until the next stream is due (0 if one is due now)."""
        now = self.clock() if now is None else now
        due = [t for mid, t in self._next_due.items() if self.intervals.get(mid, -1) > 0]
        return max(0.0, min(due) - now) if due else 1.0

    def close(self) -> None:
        """Stop the thread, undeclare the subscriptions, close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # already gone with the session
                pass
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # ------------------------------------------------------------------ the loop body
    def poll(self, now: float | None = None) -> None:
        """One non-blocking round: drain UDP and the Zenoh queue, send due streams."""
        if self._closed:
            return
        now = self.clock() if now is None else now
        try:
            with self._lock:
                self._drain_zenoh(now)
                self._drain_udp(now)
                self._send_streams(now)
        except Exception as exc:  # a bug must not kill the owner's loop or the thread; count and report once
            self.internal_errors += 1
            if self.internal_errors == 1:
                log("gcs", f"internal error (counted, continuing): {type(exc).__name__}: {exc}")

    def _drain_zenoh(self, now: float) -> None:
        inbox = self._inbox
        for _ in range(10000):
            try:
                tag, payload = inbox.get_nowait()
            except queue.Empty:
                return
            for msg in self.zenoh_rx[tag].parse(payload):
                self._take_zenoh(tag, msg, now)

    def _take_zenoh(self, tag: str, msg, now: float) -> None:
        kind = msg.get_type()
        if tag == "telemetry":
            if msg.get_srcSystem() != self.vid:
                return
            self.last_telemetry = now
            if kind == "ATTITUDE":
                self.attitude = msg
            elif kind == "LOCAL_POSITION_NED":
                self.position = msg
                self._check_auto_target()
            elif kind == "WAVEHIL_LOOP_STATUS":
                self.loop_status = msg
        elif tag == "ground" and kind == "WAVEHIL_GROUND_STATUS":
            if msg.vehicle_id != self.vid:
                return
            self.ground_status = msg
            self._sync_live_params(msg, now)
        elif tag == "events" and kind == "STATUSTEXT":
            if msg.get_srcSystem() == 255 and msg.get_srcComponent() == _BRIDGE_COMPONENT:
                return  # our own
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            self._statustext(msg.severity, text.rstrip("\x00"), now)

    def _drain_udp(self, now: float) -> None:
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                self.tx_errors += 1
                return
            self.rx_datagrams += 1
            msgs = self.rx_ep.parse(data)
            if msgs and self.mode == "in":
                self.remote = addr
            for msg in msgs:
                self._handle(msg, addr, now)

    # ------------------------------------------------------------------ sending
    def _send(self, frame: bytes, kind: str) -> None:
        if self.remote is None:
            self.tx_no_remote += 1
            return
        try:
            self.sock.sendto(frame, self.remote)
        except OSError:
            self.tx_errors += 1
            return
        self.tx[kind] = self.tx.get(kind, 0) + 1

    def _pack(self, msg) -> bytes:
        return self.gcs_ep.pack(msg)

    def _send_msg(self, msg) -> None:
        self._send(self._pack(msg), msg.get_type())

    def _statustext(self, severity: int, text: str, now: float, zenoh: bool = False) -> None:
        """STATUSTEXT to the GCS (chunked past 50 characters); identical texts at most once per second."""
        if now - self._text_times.get(text, -math.inf) < TEXT_REPEAT_S:
            self.texts_suppressed += 1
            return
        self._text_times[text] = now
        if len(self._text_times) > 256:
            self._text_times = {t: s for t, s in self._text_times.items() if now - s < TEXT_REPEAT_S}
        raw = text.encode("ascii", errors="replace")
        m = self.gcs_ep.mav
        if len(raw) <= 50:
            self._send_msg(m.statustext_encode(severity, raw))
        else:
            self._text_id = self._text_id % 65535 + 1
            chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
            if len(raw) % 50 == 0:
                chunks.append(b"")
            for seq, chunk in enumerate(chunks):
                self._send_msg(m.statustext_encode(severity, chunk, id=self._text_id, chunk_seq=seq))
        if zenoh:
            self.pub_events.put(self.zep.statustext(severity, ("gcs: " + text)[:50]))

    def fresh(self, now: float | None = None) -> bool:
        """True while the vehicle's telemetry is recent enough to speak for it."""
        now = self.clock() if now is None else now
        return now - self.last_telemetry < TELEMETRY_TIMEOUT_S

    def _send_streams(self, now: float) -> None:
        if not self.fresh(now) or self.remote is None:
            return
        for mid, interval in self.intervals.items():
            if interval <= 0:
                continue
            due = self._next_due.get(mid, 0.0)
            if now < due:
                continue
            nxt = due + interval
            self._next_due[mid] = nxt if nxt > now else now + interval
            msg = self.build(mid, now)
            if msg is not None:
                self._send_msg(msg)

    # ------------------------------------------------------------------ message builders
    def _time_boot_ms(self) -> int:
        src = self.position or self.attitude
        return int(src.time_boot_ms) if src is not None else 0

    def verdict(self) -> str:
        if self.loop_status is None:
            return "ok"
        try:
            return verdict_name(self.loop_status.verdict)
        except ValueError:
            return "ok"

    def inside_limits(self) -> bool:
        """Is the vehicle (not the setpoint) inside the geofence and altitude band?"""
        if self.position is None:
            return True
        p = self.position
        lim = self.limits
        return math.hypot(p.x, p.y) <= lim.geofence_m and lim.min_altitude_m <= -p.z <= lim.max_altitude_m

    def build(self, mid: int, now: float):
        """The message object for stream / request ``mid`` (None if there is no data for it yet)."""
        m = self.gcs_ep.mav
        pos = self.position
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            verdict = self.verdict()
            status = (
                mav.MAV_STATE_EMERGENCY
                if verdict in ("nan", "singular")
                else mav.MAV_STATE_CRITICAL
                if verdict == "tilt"
                else mav.MAV_STATE_ACTIVE
            )
            base = _BASE_MODE | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.fresh(now) else 0)
            return m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, self.custom_mode, status)
        if mid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            health = _SENSORS
            if self.verdict() != "ok":
                health &= ~_CONTROL_BITS
            if not self.inside_limits():
                health &= ~mav.MAV_SYS_STATUS_GEOFENCE
            bad = self.rx_ep.rejects.total + self.wrong_target
            return m.sys_status_encode(
                _SENSORS, _SENSORS, health, 0, _UINT16_MAX, -1, -1, 0, min(bad, _UINT16_MAX), 0, 0, 0, 0
            )
        if mid == mav.MAVLINK_MSG_ID_ATTITUDE:
            a = self.attitude
            if a is None:
                return None
            return m.attitude_encode(a.time_boot_ms, a.roll, a.pitch, a.yaw, a.rollspeed, a.pitchspeed, a.yawspeed)
        if mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if pos is None:
                return None
            return m.local_position_ned_encode(pos.time_boot_ms, pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz)
        if mid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if pos is None:
                return None
            lat, lon, alt = ned_to_geodetic(pos.x, pos.y, pos.z, self.home)
            hdg = _UINT16_MAX
            if self.attitude is not None:
                hdg = int(round(math.degrees(self.attitude.yaw) * 100)) % 36000
            return m.global_position_int_encode(
                pos.time_boot_ms,
                _deg_e7(lat),
                _deg_e7(lon),
                _mm(alt),
                _mm(-pos.z),
                _cm_s(pos.vx),
                _cm_s(pos.vy),
                _cm_s(pos.vz),
                hdg,
            )
        if mid == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            if pos is None:
                return None
            lat, lon, alt = ned_to_geodetic(pos.x, pos.y, pos.z, self.home)
            speed = math.hypot(pos.vx, pos.vy)
            cog = int(round(math.degrees(math.atan2(pos.vy, pos.vx)) * 100)) % 36000 if speed > 0.2 else _UINT16_MAX
            return m.gps_raw_int_encode(
                pos.time_boot_ms * 1000,
                mav.GPS_FIX_TYPE_3D_FIX,
                _deg_e7(lat),
                _deg_e7(lon),
                _mm(alt),
                80,
                120,
                min(int(round(speed * 100)), _UINT16_MAX - 1),
                cog,
                12,
            )
        if mid == mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            sp = self.reported_setpoint()
            if sp is None:
                return None
            n, e, d, yaw = sp
            return m.position_target_local_ned_encode(
                self._time_boot_ms(), mav.MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION_YAW, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0
            )
        if mid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = self.home
            return m.home_position_encode(
                _deg_e7(lat),
                _deg_e7(lon),
                _mm(alt),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                time_usec=self._time_boot_ms() * 1000,
            )
        if mid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return m.autopilot_version_encode(
                mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                _version_word(),
                0,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                self.vid,
            )
        return None

    # ------------------------------------------------------------------ parameters
    def param_value(self, index: int):
        p = PARAMS[index]
        return self.gcs_ep.mav.param_value_encode(
            p.name.encode(), self.values[index], mav.MAV_PARAM_TYPE_REAL32, len(PARAMS), index
        )

    def param(self, name: str) -> float:
        """Current value of a parameter by name."""
        return self.values[PARAM_INDEX[name]]

    def _sync_live_params(self, gs, now: float) -> None:
        """Follow mode switches made elsewhere (dashboard): the ground status is the truth."""
        reported = {"WH_CONTROLLER": float(gs.controller), "WH_EPSILON": float(gs.epsilon)}
        if gs.receiver <= 2:  # 3 = hold_last (naive loop): not a settable receiver
            reported["WH_RECEIVER"] = float(gs.receiver)
        for name, value in reported.items():
            idx = PARAM_INDEX[name]
            if now - self._pending.get(idx, -math.inf) < 2.0 or not math.isfinite(value):
                continue
            if _f32(self.values[idx]) != _f32(value):
                self.values[idx] = value
                self._send_msg(self.param_value(idx))

    def _param_set(self, msg, now: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        idx = PARAM_INDEX.get(name)
        if idx is None:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"unknown parameter {name}", now)
            return
        p = PARAMS[idx]
        try:
            value = p.check(msg.param_value)
        except ValueError as exc:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"{name} rejected: {exc}", now, zenoh=True)
            self._send_msg(self.param_value(idx))  # the old value, so the GCS shows what holds
            return
        if p.live in ("controller", "receiver", "epsilon"):
            kwargs = {p.live: int(value) if p.integer else value}
            self.pub_mode.put(self.zep.mode(self.vid, **kwargs))
            self.modes_published += 1
            self._pending[idx] = now
            self._statustext(mav.MAV_SEVERITY_INFO, f"{name}={value:g} sent to the loop", now, zenoh=True)
        elif p.live is None:
            self._statustext(mav.MAV_SEVERITY_INFO, f"{name}={value:g} stored (applies at next start)", now)
        self.values[idx] = value
        self._send_msg(self.param_value(idx))

    # ------------------------------------------------------------------ setpoints
    def reported_setpoint(self) -> tuple | None:
        gs = self.ground_status
        if gs is None:
            return None
        sp = tuple(float(x) for x in gs.setpoint)
        return sp if all(math.isfinite(x) for x in sp) else None

    def current_setpoint(self, now: float) -> tuple:
        """What a new setpoint is checked against (as the dashboard does): ours if sent in the
        last 2 s, else the ground station's report, else ours, else the origin."""
        reported = self.reported_setpoint()
        if self.target is not None and (reported is None or now - self.target_t < 2.0):
            return self.target
        if reported is not None:
            return reported
        return self.target if self.target is not None else (0.0, 0.0, 0.0, 0.0)

    def submit_setpoint(self, value, now: float) -> str | None:
        """Validate and publish a setpoint; returns None or why it was rejected."""
        try:
            checked = self.limits.check(value, self.current_setpoint(now))
        except ValueError as exc:
            self.setpoints_rejected += 1
            return str(exc)
        if checked != self.target or now - self.target_t >= SETPOINT_RESEND_S:
            n, e, d, yaw = checked
            ms = self._time_boot_ms() & 0xFFFFFFFF
            self.pub_setpoint.put(self.zep.set_position_target_local_ned(ms, self.vid, n, e, d, yaw))
            self.setpoints_forwarded += 1
            self.target_t = now
        self.target = checked
        return None

    def _set_position_target(self, msg, now: float) -> None:
        mask = msg.type_mask
        if msg.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
            self.setpoints_rejected += 1
            self._statustext(
                mav.MAV_SEVERITY_WARNING,
                f"setpoint frame {msg.coordinate_frame} ignored: only MAV_FRAME_LOCAL_NED (1)",
                now,
            )
            return
        if mask & _POS_BITS or mask & _YAW_BIT or (mask & _VEL_ACC_BITS) != _VEL_ACC_BITS:
            self.setpoints_rejected += 1
            self._statustext(
                mav.MAV_SEVERITY_WARNING,
                f"setpoint type_mask {mask} ignored: only position+yaw ({TYPE_MASK_POSITION_YAW})",
                now,
            )
            return
        why = self.submit_setpoint((msg.x, msg.y, msg.z, msg.yaw), now)
        if why is not None:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"setpoint rejected: {why}", now, zenoh=True)
            return
        self.custom_mode = PX4_MODES["OFFBOARD"]
        self._auto_target = None

    def _check_auto_target(self) -> None:
        """AUTO.TAKEOFF / AUTO.RTL become AUTO.LOITER on arrival (as PX4 switches to Hold)."""
        if self._auto_target is None or self.position is None:
            return
        p = self.position
        if math.dist((p.x, p.y, p.z), self._auto_target[:3]) < 0.3:
            self.custom_mode = PX4_MODES["LOITER"]
            self._auto_target = None

    # ------------------------------------------------------------------ commands
    def _command(self, command: int, params: list, frame: int | None, now: float) -> tuple[int, list]:
        """Result code and messages to send after the COMMAND_ACK."""
        m = self.gcs_ep.mav
        if command in (mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            if self.position is None or not self.fresh(now):
                return mav.MAV_RESULT_TEMPORARILY_REJECTED, []
            p = self.position
            yaw = self.current_setpoint(now)[3]
            if command == mav.MAV_CMD_NAV_TAKEOFF:
                if math.isfinite(params[3]):
                    yaw = math.radians(params[3])
                target = (p.x, p.y, -self._takeoff_altitude(params[6], frame), yaw)
                mode = "TAKEOFF"
            elif command == mav.MAV_CMD_NAV_LAND:
                target = (p.x, p.y, 0.0, yaw)
                mode = "LAND"
            else:
                target = (0.0, 0.0, p.z, yaw)
                mode = "RTL"
            why = self.submit_setpoint(target, now)
            if why is not None:
                self._statustext(mav.MAV_SEVERITY_WARNING, f"{mode.lower()} rejected: {why}", now, zenoh=True)
                return mav.MAV_RESULT_DENIED, []
            self.custom_mode = PX4_MODES[mode]
            self._auto_target = self.target if mode != "LAND" else None
            return mav.MAV_RESULT_ACCEPTED, []
        if command == mav.MAV_CMD_REQUEST_MESSAGE:
            mid = int(params[0]) if math.isfinite(params[0]) else -1
            if mid not in REQUESTABLE:
                return mav.MAV_RESULT_DENIED, []
            msg = self.build(mid, now)
            return (mav.MAV_RESULT_ACCEPTED, [msg]) if msg is not None else (mav.MAV_RESULT_TEMPORARILY_REJECTED, [])
        if command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return mav.MAV_RESULT_ACCEPTED, [self.build(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)]
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(params[0]) if math.isfinite(params[0]) else -1
            interval_us = params[1]
            if mid not in DEFAULT_STREAMS or not math.isfinite(interval_us):
                return mav.MAV_RESULT_DENIED, []
            if interval_us == 0:
                interval = DEFAULT_STREAMS[mid]
            elif interval_us < 0:
                interval = -1.0
            else:
                interval = max(interval_us / 1e6, MIN_INTERVAL_S)
            self.intervals[mid] = interval
            self._next_due[mid] = now
            return mav.MAV_RESULT_ACCEPTED, []
        if command == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(params[0]) if math.isfinite(params[0]) else -1
            if mid not in DEFAULT_STREAMS:
                return mav.MAV_RESULT_ACCEPTED, [m.message_interval_encode(max(mid, 0) & 0xFFFF, 0)]
            interval = self.intervals[mid]
            return mav.MAV_RESULT_ACCEPTED, [
                m.message_interval_encode(mid, -1 if interval <= 0 else int(round(interval * 1e6)))
            ]
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if not self.fresh(now):
                return mav.MAV_RESULT_TEMPORARILY_REJECTED, []
            if params[0] == 1:
                return mav.MAV_RESULT_ACCEPTED, []  # the loop runs: already armed
            self._statustext(mav.MAV_SEVERITY_WARNING, "disarm denied: the emulated loop runs until stopped", now)
            return mav.MAV_RESULT_DENIED, []
        return mav.MAV_RESULT_UNSUPPORTED, []

    def _takeoff_altitude(self, value: float, frame: int | None) -> float:
        """Takeoff altitude above home [m] from param7 / z.

        NaN: ``WH_TKOFF_ALT``.  COMMAND_INT says which: GLOBAL frames are AMSL,
        *_RELATIVE_ALT frames relative.  COMMAND_LONG has no frame: PX4 reads
        AMSL (QGroundControl sends home + relative) while ArduPilot-style
        clients (MAVProxy ``takeoff 10``) send a relative altitude; a value that
        is a valid AMSL altitude within the altitude band is taken as AMSL,
        anything else as relative.
        """
        if not math.isfinite(value):
            return self.param("WH_TKOFF_ALT")
        home_alt = self.home[2]
        if frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT):
            return value - home_alt
        if frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return value
        rel = value - home_alt
        if self.limits.min_altitude_m <= rel <= self.limits.max_altitude_m:
            return rel
        return value

    # ------------------------------------------------------------------ dispatch
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is None:
            return True
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.vid) or tc not in (0, mav.MAV_COMP_ID_AUTOPILOT1):
            self.wrong_target += 1
            return False
        return True

    def _handle(self, msg, addr, now: float) -> None:
        kind = msg.get_type()
        self.rx_messages[kind] = self.rx_messages.get(kind, 0) + 1
        if kind == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS:
                self.gcs_heartbeats += 1
                self.gcs_address = addr
            return
        if not self._for_us(msg):
            return
        m = self.gcs_ep.mav
        src, srccomp = msg.get_srcSystem(), msg.get_srcComponent()
        if kind == "PARAM_REQUEST_LIST":
            for i in range(len(PARAMS)):
                self._send_msg(self.param_value(i))
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            idx = msg.param_index if msg.param_index >= 0 else PARAM_INDEX.get(name.rstrip("\x00"), -1)
            if 0 <= idx < len(PARAMS):
                self._send_msg(self.param_value(idx))
            else:
                self._count_ignored("PARAM_REQUEST_READ(unknown)")
        elif kind == "PARAM_SET":
            self._param_set(msg, now)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if kind == "COMMAND_LONG":
                params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
                frame = None
            else:
                params = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
                frame = msg.frame
            result, after = self._command(msg.command, params, frame, now)
            self._send_msg(m.command_ack_encode(msg.command, result, target_system=src, target_component=srccomp))
            for extra in after:
                if extra is not None:
                    self._send_msg(extra)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._set_position_target(msg, now)
        elif kind == "MISSION_REQUEST_LIST":
            self._send_msg(m.mission_count_encode(src, srccomp, 0, msg.mission_type))
        elif kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL"):
            result = mav.MAV_MISSION_UNSUPPORTED if kind == "MISSION_COUNT" else mav.MAV_MISSION_ACCEPTED
            self._send_msg(m.mission_ack_encode(src, srccomp, result, msg.mission_type))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(msg, src, srccomp)
        else:
            self._count_ignored(kind)

    def _count_ignored(self, kind: str) -> None:
        self.ignored[kind] = self.ignored.get(kind, 0) + 1

    def _ftp_nak(self, msg, src: int, srccomp: int) -> None:
        """MAVFTP is not offered (no FTP capability bit): NAK every request at once."""
        payload = bytes(msg.payload)
        if len(payload) < _FTP_HEADER.size:
            self._count_ignored("FILE_TRANSFER_PROTOCOL(short)")
            return
        seq, session, opcode, _size, _req, _burst, _pad, _offset = _FTP_HEADER.unpack_from(payload)
        head = _FTP_HEADER.pack((seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0)
        body = list(head + bytes((_FTP_ERR_UNKNOWN_COMMAND,)))
        body += [0] * (251 - len(body))
        self._send_msg(self.gcs_ep.mav.file_transfer_protocol_encode(0, src, srccomp, body))

    # ------------------------------------------------------------------ reporting
    def describe(self) -> str:
        where = (
            f"sending to {self.remote[0]}:{self.remote[1]}"
            if self.mode == "out"
            else f"listening on {self.local_address[0]}:{self.local_address[1]}"
        )
        lat, lon, alt = self.home
        return f"GCS bridge for vehicle {self.vid}: MAVLink 2 {where}, home {lat:.6f},{lon:.6f},{alt:g}"

    def summary(self) -> dict:
        """Counters (JSON-ready); safe to call from any thread."""
        with self._lock:
            return self._summary()

    def _summary(self) -> dict:
        return {
            "endpoint": self.endpoint_spec,
            "local_address": list(self.local_address),
            "rx_datagrams": self.rx_datagrams,
            "rx_messages": dict(self.rx_messages),
            "rx_rejects": self.rx_ep.rejects.as_dict(),
            "zenoh_rejects": {tag: ep.rejects.as_dict() for tag, ep in self.zenoh_rx.items() if ep.rejects.total},
            "wrong_target": self.wrong_target,
            "ignored": dict(self.ignored),
            "tx": dict(self.tx),
            "tx_errors": self.tx_errors,
            "setpoints_forwarded": self.setpoints_forwarded,
            "setpoints_rejected": self.setpoints_rejected,
            "modes_published": self.modes_published,
            "gcs_heartbeats": self.gcs_heartbeats,
            "texts_suppressed": self.texts_suppressed,
            "internal_errors": self.internal_errors,
            "params": {p.name: self.values[i] for i, p in enumerate(PARAMS)},
        }

    @property
    def bad_input(self) -> int:
        """Undecodable datagram content plus frames addressed elsewhere."""
        return self.rx_ep.rejects.total + self.wrong_target


def _deg_e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _mm(m: float) -> int:
    return max(-(1 << 31), min(int(round(m * 1000)), (1 << 31) - 1))


def _cm_s(v: float) -> int:
    return max(-32768, min(int(round(v * 100)), 32767))


def _version_word() -> int:
    """AUTOPILOT_VERSION.flight_sw_version: the project version as major<<24|minor<<16|patch<<8|DEV."""
    try:
        parts = [int(x) for x in version("wavehil").split(".")[:3]]
    except Exception:
        parts = [0, 1, 0]
    parts += [0] * (3 - len(parts))
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | mav.FIRMWARE_VERSION_TYPE_DEV
