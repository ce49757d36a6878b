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
    listens on HOST:PORT.  Several ground stations at once: every address
    that sent a valid frame in the last 30 s gets the streams; replies
    (PARAM_VALUE on request, COMMAND_ACK, PING, MISSION_*) go to the sender.
    (Note that pymavlink's ``mavutil`` reads a bare ``udp:`` as *listen*;
    here it means *send*, as in PX4's and QGroundControl's usage.)

Sent streams (default rates; ``MAV_CMD_SET_MESSAGE_INTERVAL`` changes any of them):
HEARTBEAT 1 Hz, SYS_STATUS 1 Hz (with the battery), ATTITUDE 20 Hz, LOCAL_POSITION_NED 20 Hz,
GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT 2 Hz (3D fix), POSITION_TARGET_LOCAL_NED
2 Hz (the ground station's current setpoint), HOME_POSITION 0.5 Hz,
EXTENDED_SYS_STATE 1 Hz (landed state, VTOL state MC), BATTERY_STATUS 1 Hz
(:mod:`~wavehil.app.gcs.battery`, drains with the rotor thrusts), MISSION_CURRENT 1 Hz
(with the mission module); AUTOPILOT_VERSION on request.  Streams run only while the vehicle's telemetry
is fresh (< 1.5 s old): when the vehicle stops, the GCS sees the link go quiet
instead of a heartbeat from a bridge that does not know the vehicle's state
(mavlink devguide, heartbeat service).

Identity: ``MAV_TYPE_QUADROTOR`` with ``MAV_AUTOPILOT_PX4``, and PX4's behaviour:
:class:`~wavehil.app.gcs.flightmode.FlightModes` (a pure state machine fed each poll with
the vehicle's telemetry) *starts disarmed and landed* and holds the vehicle at home on
the ground (setpoint N = E = D = 0) until a GCS arms it; MAV_CMD_COMPONENT_ARM_DISARM
(disarm only when landed, unless forced with 21196), NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH, MAV_CMD_DO_SET_MODE with PX4's main / sub modes (POSCTL, OFFBOARD,
AUTO.TAKEOFF / LOITER / MISSION / RTL / LAND) and MAV_CMD_MISSION_START; PX4's offboard
contract (position + yaw SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, streamed
before OFFBOARD is accepted, flown only in OFFBOARD), PX4's SITL ports and default home,
and PX4's custom_mode encoding (main mode << 16 | sub mode << 24).  ArduPilot's id would
make GCSs expect ArduPilot's parameter set and mode numbers.  HEARTBEAT: SAFETY_ARMED
while armed; system_status STANDBY disarmed, ACTIVE armed, CRITICAL on a tilt verdict,
EMERGENCY when the plant is frozen (nan/singular).  STATUSTEXT tells every mode change,
denial and failsafe (offboard loss, GCS link loss per NAV_DLL_ACT, battery levels);
critical ones also go to the dashboard's event log.

This PX4 behaviour applies where a bridge is attached (``--gcs``): ``wavehil up`` without
one flies its setpoints as before (the demo), with one the GCS is the pilot.

Received: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (table
:data:`~wavehil.app.gcs.params.PARAMS`: the ``WH_*`` tunables and PX4's names with PX4's types,
INT32 byte-wise), COMMAND_LONG and COMMAND_INT
(answered with COMMAND_ACK, see :meth:`GcsBridge._command`; every refusal is counted in
``command_rejections``), PING (a request is answered to its sender),
SET_POSITION_TARGET_LOCAL_NED (position + yaw only, validated with the same
:class:`~wavehil.groundstation.setpoint.SetpointLimits` as the dashboard, the ground
station validates again), MISSION_* (to the mission module's ``MissionProtocol`` when it
is installed; without it MISSION_REQUEST_LIST gets ``MISSION_COUNT 0`` so GCSs stop
waiting), FILE_TRANSFER_PROTOCOL (answered with a NAK so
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

from .battery import Battery, BatteryConfig
from .flightmode import FORCE_DISARM, FlightConfig, FlightModes, Telemetry
from .flightmode import MODES as _FLIGHT_MODES
from .flightmode import custom_mode as _custom_mode
from .geo import DEFAULT_HOME, ned_to_geodetic, parse_endpoint, parse_home
from .link import GCS_FORGET_S, UdpLink
from .params import INT32, PARAM_INDEX, PARAMS, decode_value, encode_value

try:  # the mission protocol (its own module; the bridge works without it: no missions)
    from . import mission as _mission
except ImportError:  # pragma: no cover - only while the mission module is absent
    _mission = None  # type: ignore[assignment]

__all__ = ["BROADCAST_COMMANDS", "DEFAULT_STREAMS", "GCS_FORGET_S", "PX4_MODES", "REQUESTABLE", "GcsBridge"]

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


#: PX4 custom_mode values the bridge reports (px4_custom_mode.h: main POSCTL 3, OFFBOARD 6, AUTO 4
#: with sub modes TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6).
PX4_MODES = {name: _custom_mode(*mm) for name, mm in _FLIGHT_MODES.items()}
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
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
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
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
#: Messages MAV_CMD_REQUEST_MESSAGE can ask for.
REQUESTABLE = set(DEFAULT_STREAMS) | {mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
#: Commands PX4 takes with target_system 0 (mavlink_receiver's evaluate_target_ok): in a fleet every
#: vehicle answers them; any other command so addressed gets COMMAND_ACK FAILED from each vehicle.
BROADCAST_COMMANDS = frozenset({mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION})
#: MAV_CMD_DO_SET_MODE / MAV_CMD_MISSION_START (numbers of common.xml, named here for readability).
_CMD_DO_SET_MODE = mav.MAV_CMD_DO_SET_MODE
_CMD_MISSION_START = mav.MAV_CMD_MISSION_START
#: The level-1 command filters S^M of the vehicle saturate beyond these speeds (vehicle/params.py):
#: a live speed limit above them is refused.
_COMMAND_FILTER_SPEED = {"MPC_XY_VEL_MAX": 2.0, "MPC_Z_VEL_MAX_UP": 1.5, "MPC_Z_VEL_MAX_DN": 1.5}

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
    link : wavehil.app.gcs.link.UdpLink, optional
        The UDP side shared with the other vehicles of a fleet
        (:class:`~wavehil.app.gcs.fleetbridge.FleetBridge`, which reads it and routes each
        message by ``target_system`` to :meth:`receive`; this bridge then has no thread or
        socket of its own, and ``target_system`` 0 is taken as PX4 takes it, see
        :meth:`_broadcast_refused`).  Default: a socket of its own on ``endpoint_spec``.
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
        link: UdpLink | None = None,
    ):
        self.node = node
        self.vid = node.keys.vehicle_id if vehicle_id is None else int(vehicle_id)
        self.keys = node.keys if self.vid == node.keys.vehicle_id else Keys(self.vid)
        self.home = parse_home(home)
        self.limits = limits if limits is not None else SetpointLimits(min_altitude_m=-5.0)
        self.clock = clock
        parse_endpoint(endpoint_spec)  # ValueError before anything is opened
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
        self.values[PARAM_INDEX["GF_MAX_HOR_DIST"]] = min(self.param("GF_MAX_HOR_DIST"), lim.geofence_m)
        self.values[PARAM_INDEX["GF_MAX_VER_DIST"]] = min(self.param("GF_MAX_VER_DIST"), lim.max_altitude_m)
        self.values[PARAM_INDEX["MAV_SYS_ID"]] = float(self.vid)
        self._loop_limits = lim  # the loop's own (the ground checks again with these); GF_* only tighten them
        self._pending: dict[int, float] = {}  # param index -> time of a live PARAM_SET
        # MAVLink endpoints: GCS-facing (the vehicle's ids) and Zenoh-facing (a ground-side component)
        self.gcs_ep = MavEndpoint(system_id=self.vid, component_id=mav.MAV_COMP_ID_AUTOPILOT1, dialect=mav)
        signing = signing or OFF
        self.zep = signing.endpoint("gcs", 255, _BRIDGE_COMPONENT, verify=False)
        self.zenoh_rx = {
            tag: signing.endpoint("gcs", 255, _BRIDGE_COMPONENT) for tag in ("telemetry", "ground", "events")
        }
        # UDP: a socket of our own, or the one of the fleet this bridge is a member of
        self._owns_link = link is None
        self.link = UdpLink(endpoint_spec, self.vid) if link is None else link
        self._px4_broadcast = not self._owns_link  # fleet member: target_system 0 as PX4 treats it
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
        # commanded state: PX4's modes (starts disarmed and landed, holding the vehicle at home)
        self.target: tuple | None = None  # last setpoint forwarded (n, e, d, yaw)
        self.target_t = -math.inf
        self.flight = FlightModes(check=self._check_target, mission_factory=self._mission_runner)
        self.battery = Battery()
        self.missions = None
        if _mission is not None:
            self.missions = _mission.MissionProtocol(
                system_id=self.vid,
                component_id=mav.MAV_COMP_ID_AUTOPILOT1,
                home=self.home,
                max_horizontal_m=self.param("GF_MAX_HOR_DIST"),
                max_vertical_m=self.param("GF_MAX_VER_DIST"),
            )
        self._apply_bridge_params()
        self.command_rejections: dict[str, int] = {}
        self.pings = 0
        self.offboard_setpoints = 0
        self._reply_to = None  # the sender of the message being handled
        self._mission_peer = None  # the GCS of the mission transfer in progress
        self.mission_seq = 0  # MISSION_CURRENT.seq: the item flown (or last flown)
        self._speed_h_sent = self.param("MPC_XY_VEL_MAX")  # the shaper's horizontal limit as last sent (or started)
        # streams
        self.intervals = dict(DEFAULT_STREAMS)
        self._next_due = {mid: 0.0 for mid in self.intervals}
        # counters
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
        self._lock = self.link.lock  # poll() vs summary() from another thread (one lock for a whole fleet)
        self._closed = False

    # ------------------------------------------------------------------ the UDP side (this bridge's or its fleet's)
    @property
    def sock(self):
        return self.link.sock

    @property
    def mode(self) -> str:
        return self.link.mode

    @property
    def endpoint_spec(self) -> str:
        return self.link.endpoint_spec

    @property
    def local_address(self):
        return self.link.local_address

    @property
    def rx_ep(self) -> MavEndpoint:
        return self.link.rx_ep

    @property
    def rx_datagrams(self) -> int:
        return self.link.rx_datagrams

    @property
    def remotes(self) -> dict:
        return self.link.remotes

    @property
    def remote(self):
        return self.link.remote

    @remote.setter
    def remote(self, value) -> None:
        self.link.remote = value

    @property
    def gcs_last(self) -> float | None:
        return self.link.gcs_last

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> GcsBridge:
        """Run :meth:`poll` on a thread of its own (sleeps in ``select`` on the socket, ≤ 20 ms)."""
        if not self._owns_link:
            raise RuntimeError(f"vehicle {self.vid} is a fleet member: its fleet's thread polls it")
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
        self.link.wait(min(max_s, self.next_wakeup()))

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
        if self._owns_link:
            self.link.close()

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
                self.before_udp(now)
                self._drain_udp(now)
                self.after_udp(now)
        except Exception as exc:  # a bug must not kill the owner's loop or the thread; count and report once
            self.count_internal_error(exc)

    def count_internal_error(self, exc: BaseException) -> None:
        self.internal_errors += 1
        if self.internal_errors == 1:
            log("gcs", f"vehicle {self.vid}: internal error (counted, continuing): {type(exc).__name__}: {exc}")

    def before_udp(self, now: float) -> None:
        """The part of a poll before the GCS's input: the Zenoh queue, then the flight modes' cycle
        (the commands act on the latest telemetry, and re-run it).  Caller holds ``link.lock``."""
        self._drain_zenoh(now)
        self._cycle(now)

    def after_udp(self, now: float) -> None:
        """The part of a poll after the GCS's input: mission retries, the streams that are due."""
        if self.missions is not None:
            for msg in self.missions.poll(now):
                self._send_msg(msg, to=self._mission_peer)
        self._send_streams(now)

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
        errors = self.link.rx_errors
        batch = self.link.receive(now)
        self.tx_errors += self.link.rx_errors - errors  # e.g. ICMP port unreachable reported on the socket
        for addr, msgs in batch:
            for msg in msgs:
                self.receive(msg, addr, now)

    def receive(self, msg, addr, now: float) -> None:
        """Handle one message a GCS at ``addr`` sent (replies go back there).  Caller holds ``link.lock``."""
        self._reply_to = addr
        try:
            self._handle(msg, addr, now)
        finally:
            self._reply_to = None

    # ------------------------------------------------------------------ sending
    def destinations(self, now: float | None = None) -> list[tuple]:
        """Where the streams go: the configured GCS (``udp:``) and every address heard from lately."""
        return self.link.destinations(self.clock() if now is None else now)

    def _send(self, frame: bytes, kind: str, to=None) -> None:
        targets = [to] if to is not None else self.destinations()
        if not targets:
            self.tx_no_remote += 1
            return
        for addr in targets:
            try:
                self.sock.sendto(frame, addr)
            except OSError:
                self.tx_errors += 1
                continue
            self.tx[kind] = self.tx.get(kind, 0) + 1

    def _pack(self, msg) -> bytes:
        return self.gcs_ep.pack(msg)

    def _send_msg(self, msg, to=None) -> None:
        self._send(self._pack(msg), msg.get_type(), to)

    def _reply(self, msg) -> None:
        """To the sender of the message being handled (every GCS when there is none)."""
        self._send_msg(msg, to=self._reply_to)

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
        if not self.fresh(now) or not self.destinations(now):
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
                if self.flight.armed
                else mav.MAV_STATE_STANDBY  # PX4: STANDBY while disarmed, ACTIVE armed
            )
            base = _BASE_MODE | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.flight.armed else 0)
            return m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, self.custom_mode, status)
        if mid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            health = _SENSORS
            if self.verdict() != "ok":
                health &= ~_CONTROL_BITS
            if not self.inside_limits():
                health &= ~mav.MAV_SYS_STATUS_GEOFENCE
            if self.battery.level != "ok":
                health &= ~mav.MAV_SYS_STATUS_SENSOR_BATTERY
            bad = self.rx_ep.rejects.total + self.wrong_target
            bat = self.battery
            return m.sys_status_encode(
                _SENSORS,
                _SENSORS,
                health,
                0,
                min(int(round(bat.voltage * 1000)), _UINT16_MAX - 1),
                min(int(round(bat.current_a * 100)), 32767),
                int(round(bat.remaining * 100)),
                0,
                min(bad, _UINT16_MAX),
                0,
                0,
                0,
                0,
            )
        if mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return m.extended_sys_state_encode(mav.MAV_VTOL_STATE_MC, self.flight.landed_state)
        if mid == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self._battery_status()
        if mid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            if self.missions is None:
                return None
            total = len(self.missions.items)
            return m.mission_current_encode(min(self.mission_seq, _UINT16_MAX), total=min(total, _UINT16_MAX))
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
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT if self.missions is not None else 0),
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

    def _battery_status(self):
        bat = self.battery
        cells = bat.config.cells
        cell_mv = min(int(round(bat.cell_voltage * 1000)), _UINT16_MAX - 1)
        voltages = [cell_mv] * min(cells, 10) + [_UINT16_MAX] * (10 - min(cells, 10))
        charge = {
            "ok": mav.MAV_BATTERY_CHARGE_STATE_OK,
            "low": mav.MAV_BATTERY_CHARGE_STATE_LOW,
            "critical": mav.MAV_BATTERY_CHARGE_STATE_CRITICAL,
            "emergency": mav.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
        }[bat.level]
        return self.gcs_ep.mav.battery_status_encode(
            0,
            mav.MAV_BATTERY_FUNCTION_ALL,
            mav.MAV_BATTERY_TYPE_LIPO,
            32767,  # temperature unknown (INT16_MAX)
            voltages,
            min(int(round(bat.current_a * 100)), 32767),
            int(round(bat.consumed_mah)),
            int(round(bat.energy_j / 100.0)),
            int(round(bat.remaining * 100)),
            time_remaining=bat.time_remaining_s,
            charge_state=charge,
        )

    # ------------------------------------------------------------------ parameters
    def param_value(self, index: int):
        """PARAM_VALUE with PX4's type; an INT32 value byte-wise in the float field."""
        p = PARAMS[index]
        return self.gcs_ep.mav.param_value_encode(
            p.name.encode(), encode_value(self.values[index], p.ptype), p.ptype, len(PARAMS), index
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

    def _mission_speed(self, now: float) -> None:
        """A mission's DO_CHANGE_SPEED is the shaper's horizontal limit while AUTO.MISSION flies (at most where the
        command filters saturate); MPC_XY_VEL_MAX again once the mission ends or is left."""
        speed = self.flight.speed_m_s if self.flight.mode == "MISSION" and self.flight.armed else None
        cap = _COMMAND_FILTER_SPEED["MPC_XY_VEL_MAX"]
        wanted = self.param("MPC_XY_VEL_MAX") if speed is None or not speed > 0 else min(float(speed), cap)
        if _f32(wanted) == _f32(self._speed_h_sent):
            return
        if speed is not None and speed > cap:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"mission speed {speed:g} m/s limited to {cap:g} m/s", now)
        self._send_shaper_speed("MPC_XY_VEL_MAX", now, value=wanted)

    def _send_shaper_speed(self, name: str, now: float, value: float | None = None) -> None:
        """MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_* to the ground's reference shaper (a PARAM_SET on the mode key)."""
        if name == "MPC_XY_VEL_MAX":
            ground_name = "SHAPE_SPEED_H"
            value = self.param("MPC_XY_VEL_MAX") if value is None else value
            self._speed_h_sent = value
        else:  # the shaper has one vertical limit: the lower of ascent and descent
            ground_name, value = "SHAPE_SPEED_V", min(self.param("MPC_Z_VEL_MAX_UP"), self.param("MPC_Z_VEL_MAX_DN"))
        frame = self.zep.build(
            "PARAM_SET",
            target_system=self.vid,
            target_component=0,
            param_id=ground_name.encode(),
            param_value=value,
            param_type=mav.MAV_PARAM_TYPE_REAL32,
        )
        self.pub_mode.put(frame)
        self.modes_published += 1
        self._statustext(mav.MAV_SEVERITY_INFO, f"{name}: shaper {ground_name}={value:g} m/s sent to the loop", now)

    def _param_set(self, msg, now: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        idx = PARAM_INDEX.get(name)
        if idx is None:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"unknown parameter {name}", now)
            return
        p = PARAMS[idx]
        try:
            value = p.check(decode_value(msg.param_value, msg.param_type if p.ptype == INT32 else p.ptype))
            if name in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT"):
                loop = self._loop_limits.geofence_m if name == "GF_MAX_HOR_DIST" else self._loop_limits.max_altitude_m
                if value > loop:
                    raise ValueError(f"above the loop's limit {loop:g} m")
            cap = _COMMAND_FILTER_SPEED.get(name)
            if cap is not None and value > cap:
                raise ValueError(f"above {cap:g} m/s, where the vehicle's command filters saturate")
        except ValueError as exc:
            self._statustext(mav.MAV_SEVERITY_WARNING, f"{name} rejected: {exc}", now, zenoh=True)
            self._send_msg(self.param_value(idx))  # the old value, so the GCS shows what holds
            return
        if p.live == "shaper":
            self.values[idx] = value
            self._send_shaper_speed(name, now)
        elif p.live in ("controller", "receiver", "epsilon"):
            kwargs = {p.live: int(value) if p.integer else value}
            self.pub_mode.put(self.zep.mode(self.vid, **kwargs))
            self.modes_published += 1
            self._pending[idx] = now
            self._statustext(mav.MAV_SEVERITY_INFO, f"{name}={value:g} sent to the loop", now, zenoh=True)
        elif p.live is None:
            self._statustext(mav.MAV_SEVERITY_INFO, f"{name}={value:g} stored (applies at next start)", now)
        self.values[idx] = value
        if p.live == "bridge":
            self._apply_bridge_params()
        self._send_msg(self.param_value(idx))  # PX4 broadcasts the new value to every GCS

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

    def submit_setpoint(self, value, now: float, force: bool = False) -> str | None:
        """Validate and publish a setpoint; returns None or why it was rejected."""
        try:
            checked = self.limits.check(value, self.current_setpoint(now))
        except ValueError as exc:
            self.setpoints_rejected += 1
            return str(exc)
        if force or checked != self.target or now - self.target_t >= SETPOINT_RESEND_S:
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
        why = self.flight.offboard_setpoint((msg.x, msg.y, msg.z, msg.yaw), now)
        if why is not None:
            self.setpoints_rejected += 1
            self._statustext(mav.MAV_SEVERITY_WARNING, f"setpoint rejected: {why}", now, zenoh=True)
            return
        self.offboard_setpoints += 1
        if self.flight.mode == "OFFBOARD" and self.flight.armed:  # on to the loop at once, refreshed once a second
            self.submit_setpoint(self.flight.target, now)

    @property
    def custom_mode(self) -> int:
        return self.flight.custom_mode

    @property
    def armed(self) -> bool:
        return self.flight.armed

    def _check_target(self, target) -> tuple:
        """The flight modes' validation of a target: the bridge's limits against the current setpoint."""
        return self.limits.check(target, self.current_setpoint(self.clock()))

    def _mission_runner(self, first_seq: int, now: float):
        """A runner for the accepted mission from item ``first_seq`` (None: no mission)."""
        if _mission is None or self.missions is None or not self.missions.items:
            return None
        runner = _mission.MissionRunner(
            self.missions.items,
            home=self.home,
            takeoff_alt_m=self.param("MIS_TAKEOFF_ALT"),
            acceptance_radius_m=self.param("NAV_ACC_RAD"),
        )
        runner.start(max(0, min(int(first_seq), len(self.missions.items) - 1)), now)
        return runner

    def _apply_bridge_params(self) -> None:
        """Make the live ("bridge") parameters take effect: flight modes, limits, battery, missions."""
        lim = self._loop_limits
        self.limits = SetpointLimits(
            min(lim.geofence_m, self.param("GF_MAX_HOR_DIST")),
            min(lim.max_altitude_m, self.param("GF_MAX_VER_DIST")),
            lim.min_altitude_m,
            lim.max_step_m,
        )
        self.flight.config = FlightConfig(
            takeoff_alt_m=self.param("MIS_TAKEOFF_ALT"),
            rtl_return_alt_m=self.param("RTL_RETURN_ALT"),
            disarm_land_s=self.param("COM_DISARM_LAND"),
            disarm_preflight_s=self.param("COM_DISARM_PRFLT"),
            offboard_loss_s=self.param("COM_OF_LOSS_T"),
            datalink_loss_s=self.param("COM_DL_LOSS_T"),
            datalink_action=int(self.param("NAV_DLL_ACT")),
        )
        self.battery.reconfigure(
            BatteryConfig(
                capacity_mah=self.param("BAT1_CAPACITY"),
                cells=int(self.param("BAT1_N_CELLS")),
                v_charged=self.param("BAT1_V_CHARGED"),
                v_empty=min(self.param("BAT1_V_EMPTY"), self.param("BAT1_V_CHARGED") - 0.05),
            )
        )
        if self.missions is not None:  # the fence of the next upload
            for name, value in (
                ("max_horizontal_m", self.limits.geofence_m),
                ("max_vertical_m", self.limits.max_altitude_m),
            ):
                if hasattr(self.missions, name):
                    setattr(self.missions, name, value)

    def _cycle(self, now: float) -> None:
        """Once per poll: the flight modes see the latest telemetry; the battery drains; the target goes out."""
        p, a = self.position, self.attitude
        telemetry = None
        if p is not None and self.fresh(now):
            telemetry = Telemetry(p.x, p.y, p.z, p.vx, p.vy, p.vz, a.yaw if a is not None else 0.0)
        self.flight.update(telemetry, now, self.gcs_last)
        if telemetry is not None:
            thrust = None
            if self.loop_status is not None:
                total = float(sum(self.loop_status.rotor_thrust))
                thrust = total if math.isfinite(total) and total > 0 else None
            warning = self.battery.update(now, thrust, self.flight.armed)
            if warning is not None:
                self._statustext(
                    mav.MAV_SEVERITY_CRITICAL if self.battery.level != "low" else mav.MAV_SEVERITY_WARNING,
                    warning,
                    now,
                    zenoh=True,
                )
        for severity, text in self.flight.events:
            self._statustext(severity, text, now, zenoh=severity <= mav.MAV_SEVERITY_CRITICAL)
        self.flight.events.clear()
        for msg in self.flight.outbox:
            self._send_msg(msg)
        self.flight.outbox.clear()
        self._mission_speed(now)
        if self.flight.mission_current is not None:  # kept after the mission ends (RTL, landing), as PX4 reports
            self.mission_seq = self.flight.mission_current
            self.flight.mission_current = None
        self._drive(now)

    def _drive(self, now: float) -> None:
        """Submit the flight modes' target when it changed; while disarmed also whenever the ground holds
        another one for 2 s (a disarmed vehicle stays on the ground whatever else sends setpoints; armed,
        a dashboard setpoint is let be)."""
        if not self.fresh(now):
            return
        target = self.flight.target
        reported = self.reported_setpoint()
        differs = reported is not None and max(abs(x - y) for x, y in zip(reported, target)) > 1e-3
        stray = differs and not self.flight.armed and now - self.target_t >= 2.0
        if self.target is None or tuple(target) != tuple(self.target) or stray:
            why = self.submit_setpoint(target, now, force=True)
            if why is not None:
                self._statustext(mav.MAV_SEVERITY_WARNING, f"target refused by the limits: {why}", now)

    # ------------------------------------------------------------------ commands
    def _command(self, command: int, params: list, frame: int | None, now: float) -> tuple[int, list]:
        """Result code and messages to send after the COMMAND_ACK (a refusal is counted by command)."""
        result, after = self._command_result(command, params, frame, now)
        if result != mav.MAV_RESULT_ACCEPTED:
            key = mav.enums["MAV_CMD"][command].name if command in mav.enums["MAV_CMD"] else str(command)
            self.command_rejections[key] = self.command_rejections.get(key, 0) + 1
        return result, after

    def _command_result(self, command: int, params: list, frame: int | None, now: float) -> tuple[int, list]:
        m = self.gcs_ep.mav
        fl = self.flight
        fresh = self.position is not None and self.fresh(now)
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = params[1] == FORCE_DISARM
            result = fl.arm(now, fresh, force=force) if params[0] == 1 else fl.disarm(now, force=force)
            self._cycle(now)  # armed in OFFBOARD / MISSION: the target goes out at once
            return result, []
        if command in (
            mav.MAV_CMD_NAV_TAKEOFF,
            mav.MAV_CMD_NAV_LAND,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            _CMD_DO_SET_MODE,
            _CMD_MISSION_START,
        ):
            if not fresh:
                return mav.MAV_RESULT_TEMPORARILY_REJECTED, []
            if command == mav.MAV_CMD_NAV_TAKEOFF:
                yaw = math.radians(params[3]) if math.isfinite(params[3]) else None
                alt = self._takeoff_altitude(params[6], frame)
                result = fl.takeoff(alt, yaw, now)
            elif command == mav.MAV_CMD_NAV_LAND:
                result = fl.land(now)
            elif command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                result = fl.rtl(now)
            elif command == _CMD_MISSION_START:
                first = int(params[0]) if math.isfinite(params[0]) and params[0] >= 0 else 0
                result = fl.mission(first, now)
            else:
                base = int(params[0]) if math.isfinite(params[0]) else 0
                if not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                    fl.rejections["set_mode"] = fl.rejections.get("set_mode", 0) + 1
                    self._statustext(mav.MAV_SEVERITY_WARNING, "DO_SET_MODE without custom mode: PX4 modes only", now)
                    return mav.MAV_RESULT_UNSUPPORTED, []
                main = int(params[1]) if math.isfinite(params[1]) else -1
                sub = int(params[2]) if math.isfinite(params[2]) else 0
                first = int(getattr(self.missions, "current_seq", 0)) if self.missions is not None else 0
                result = fl.set_mode(main, sub, now, first_seq=first)  # AUTO.MISSION resumes at the current item
            self._cycle(now)  # the new target at once, the texts before the ACK's followers
            return result, []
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
            if mid not in DEFAULT_STREAMS or not math.isfinite(interval_us):  # every stream the bridge sends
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
        self._statustext(mav.MAV_SEVERITY_WARNING, f"command {command} unsupported", now)
        return mav.MAV_RESULT_UNSUPPORTED, []

    def _takeoff_altitude(self, value: float, frame: int | None) -> float:
        """Takeoff altitude above home [m] from param7 / z.

        NaN: ``MIS_TAKEOFF_ALT``.  COMMAND_INT says which: GLOBAL frames are AMSL,
        *_RELATIVE_ALT frames relative.  COMMAND_LONG has no frame: PX4 reads
        AMSL (QGroundControl sends home + relative) while ArduPilot-style
        clients (MAVProxy ``takeoff 10``) send a relative altitude; a value that
        is a valid AMSL altitude within the altitude band is taken as AMSL,
        anything else as relative.
        """
        if not math.isfinite(value):
            return self.param("MIS_TAKEOFF_ALT")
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
        if (
            self._px4_broadcast
            and getattr(msg, "target_system", None) == 0
            and self._broadcast_refused(msg, src, srccomp)
        ):
            return
        if kind == "PING":
            self._ping(msg, src, srccomp, now)
        elif kind == "PARAM_REQUEST_LIST":
            for i in range(len(PARAMS)):
                self._reply(self.param_value(i))
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            idx = msg.param_index if msg.param_index >= 0 else PARAM_INDEX.get(name.rstrip("\x00"), -1)
            if 0 <= idx < len(PARAMS):
                self._reply(self.param_value(idx))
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
            self._reply(m.command_ack_encode(msg.command, result, target_system=src, target_component=srccomp))
            for extra in after:
                if extra is not None:
                    self._reply(extra)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._set_position_target(msg, now)
        elif kind.startswith("MISSION_") and self.missions is not None:
            self._mission_peer = self._reply_to
            generation = self.missions.generation
            requests = getattr(self.missions, "current_requests", 0)
            for reply in self.missions.handle(msg, now):
                self._reply(reply)
            if getattr(self.missions, "current_requests", 0) != requests:  # MISSION_SET_CURRENT
                self.mission_seq = int(self.missions.current_seq)
                if self.flight.mode == "MISSION" and self.flight.runner is not None:
                    self.flight.runner.start(self.mission_seq, now)
            if self.missions.generation != generation:
                self.mission_seq = 0
                if self.flight.mode == "MISSION":
                    self.flight.hold(now)  # the mission flown was replaced: hold, as PX4 does on a new upload
        elif kind == "MISSION_REQUEST_LIST":
            self._reply(m.mission_count_encode(src, srccomp, 0, msg.mission_type))
        elif kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL"):
            result = mav.MAV_MISSION_UNSUPPORTED if kind == "MISSION_COUNT" else mav.MAV_MISSION_ACCEPTED
            self._reply(m.mission_ack_encode(src, srccomp, result, msg.mission_type))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(msg, src, srccomp)
        else:
            self._count_ignored(kind)

    def _broadcast_refused(self, msg, src: int, srccomp: int) -> bool:
        """PX4's rules for ``target_system`` 0, as each of several PX4s on one network applies them (a fleet
        member's; a lone bridge takes 0 as its own id).  Taken by every vehicle: PING, SET_POSITION_TARGET_LOCAL_NED,
        FILE_TRANSFER_PROTOCOL and the :data:`BROADCAST_COMMANDS`.  Refused: any other command (COMMAND_ACK
        FAILED, counted in ``command_rejections`` as ``NAME(broadcast)``); PARAM_* and MISSION_*, which PX4 takes
        only for its own id (ignored, counted in ``ignored`` as ``KIND(broadcast)``)."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command in BROADCAST_COMMANDS:
                return False
            cmds = mav.enums["MAV_CMD"]
            key = (cmds[msg.command].name if msg.command in cmds else str(msg.command)) + "(broadcast)"
            self.command_rejections[key] = self.command_rejections.get(key, 0) + 1
            self._reply(
                self.gcs_ep.mav.command_ack_encode(
                    msg.command, mav.MAV_RESULT_FAILED, target_system=src, target_component=srccomp
                )
            )
            return True
        if kind.startswith(("PARAM_", "MISSION_")):
            self._count_ignored(f"{kind}(broadcast)")
            return True
        return False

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
        self._reply(self.gcs_ep.mav.file_transfer_protocol_encode(0, src, srccomp, body))

    def _ping(self, msg, src: int, srccomp: int, now: float) -> None:
        """PING (mavlink devguide, ping protocol): a request (target 0/0) is answered to its sender
        with the same time_usec and seq; a reply addressed to us is only counted."""
        self.pings += 1
        if msg.target_system == 0 and msg.target_component == 0:
            self._reply(self.gcs_ep.mav.ping_encode(msg.time_usec, msg.seq, src, srccomp))

    # ------------------------------------------------------------------ reporting
    def describe(self) -> str:
        lat, lon, alt = self.home
        return f"GCS bridge for vehicle {self.vid}: MAVLink 2 {self.link.describe()}, home {lat:.6f},{lon:.6f},{alt:g}"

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
            "armed": self.flight.armed,
            "flight_mode": self.flight.mode,
            "landed": self.flight.landed,
            "command_rejections": dict(self.command_rejections),
            "flight_rejections": dict(self.flight.rejections),
            "offboard_setpoints": self.offboard_setpoints,
            "pings": self.pings,
            "gcs_addresses": [list(a) for a in self.remotes],
            "battery": {
                "remaining": round(self.battery.remaining, 4),
                "consumed_mah": round(self.battery.consumed_mah, 2),
                "voltage_v": round(self.battery.voltage, 3),
            },
            "missions": None
            if self.missions is None
            else {
                "items": len(self.missions.items),
                "generation": self.missions.generation,
                "rejected": self.missions.rejected,
            },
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
