"""MAVLink 2 messages other than wave samples: :class:`MavEndpoint` packs and parses them.

One endpoint per process identity: it packs any message of the dialect with its own sequence
number (signed with a signer), has builders for the messages the processes send, and parses
payloads of one or more frames without ever raising (bad frames counted by reason in
:attr:`MavEndpoint.rejects`, :data:`PARSE_REJECT_REASONS`).  Framing and CRC are checked with
the helpers of :mod:`wavehil.shared.mavcodec`; see its docstring for why pymavlink's stream
parser is not used.  :func:`link_config_changes` and :func:`mode_changes` decode the two
command messages into plain dicts.

An endpoint speaks the wave link's slice of the dialect (:mod:`wavehil.shared.mavlink.wavelink_v20`:
the project's messages and the few standard ones the processes exchange) unless it is given the
whole dialect (``MavEndpoint(dialect=wavehil_v20)``: the GCS bridge, the tlog tools), so that a
process of the loop never loads the 1.8 MB module.
"""

from __future__ import annotations

import inspect
import math
import struct
from functools import cache
from typing import Any

from wavehil.shared.mavlink import wavelink_v20 as mav
from wavehil.shared.packets import RejectCounter, RejectedFrame
from wavehil.shared.samples import Direction

from .mavcodec import _CRC, _DIRS, _HEADER_LEN, _MAGIC, _MIN_FRAME, _SIG_LEN, _WAVE_MAX_CH, _crc16
from .mavcodes import UNCHANGED_U8, UNCHANGED_U16, enum_code, enum_name

__all__ = [
    "LINK_CONFIG_FLAGS",
    "PARSE_REJECT_REASONS",
    "TYPE_MASK_POSITION_YAW",
    "MavEndpoint",
    "link_config_changes",
    "mode_changes",
]

#: Reasons :meth:`MavEndpoint.parse` counts in :attr:`MavEndpoint.rejects`.
PARSE_REJECT_REASONS: tuple[str, ...] = (
    "bad_type",  # the payload is not bytes-like
    "bad_magic",  # a run of bytes not starting a MAVLink 2 frame (counted once per run)
    "truncated",  # the payload ends inside a frame (counted once; parsing stops there)
    "bad_flags",  # incompat_flags != 0 (signed frames, unknown incompatible features)
    "unknown_message",  # message id not in the dialect (CRC cannot be checked)
    "bad_crc",  # CRC mismatch; the frame's declared length is skipped
    "unsigned",  # with a verifier: frame not signed (and unsigned frames not allowed)
    "bad_signature",  # with a verifier: signature does not match the key
    "replayed",  # with a verifier: timestamp not newer than the stream's last verified one
    "stale_timestamp",  # with a verifier: a new stream > 60 s behind the verifier's clock
    "bad_payload",  # pymavlink could not unpack the payload
    "malformed",  # anything else (defensive; not expected)
)


#: SET_POSITION_TARGET_LOCAL_NED type_mask for "position + yaw" (ignore
#: velocity, acceleration and yaw rate): 8|16|32|64|128|256|2048 = 2552.
TYPE_MASK_POSITION_YAW = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)

#: LINK_CONFIG field -> WAVEHIL_LINK_CONFIG_FLAG bit.
LINK_CONFIG_FLAGS: dict[str, int] = {
    "delay_ms": mav.WAVEHIL_LINK_CONFIG_FLAG_DELAY,
    "jitter_ms": mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER,
    "loss": mav.WAVEHIL_LINK_CONFIG_FLAG_LOSS,
    "loss_corr": mav.WAVEHIL_LINK_CONFIG_FLAG_LOSS_CORR,
    "duplicate": mav.WAVEHIL_LINK_CONFIG_FLAG_DUPLICATE,
    "corrupt": mav.WAVEHIL_LINK_CONFIG_FLAG_CORRUPT,
    "rate_kbps": mav.WAVEHIL_LINK_CONFIG_FLAG_RATE,
    "ge_p": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "ge_r": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "ge_loss_bad": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "ge_loss_good": mav.WAVEHIL_LINK_CONFIG_FLAG_GE,
    "jitter_dist": mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER_DIST,
    "reorder": mav.WAVEHIL_LINK_CONFIG_FLAG_REORDER,
    "blackout_s": mav.WAVEHIL_LINK_CONFIG_FLAG_BLACKOUT,
    "jitter_corr": mav.WAVEHIL_LINK_CONFIG_FLAG_JITTER_CORR,
    "queue_limit": mav.WAVEHIL_LINK_CONFIG_FLAG_QUEUE_LIMIT,
}

_ENUM_FIELDS = {"controller", "receiver", "model", "verdict", "jitter_dist", "direction"}


@cache
def _field_info(cls) -> tuple[dict[str, int], frozenset[str]]:
    """(array length by field, fields whose constructor argument has a default)."""
    params = inspect.signature(cls.__init__).parameters
    optional = frozenset(n for n, p in params.items() if p.default is not inspect.Parameter.empty)
    return dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)), optional


def _f32(x: float) -> float:
    """The float64 nearest the decimal a human meant for a float32 field.

    ``float32(0.1)`` arrives as 0.10000000149011612; this returns the shortest
    decimal that rounds to the same float32 (0.1).
    """
    if not math.isfinite(x):
        return x
    bits = struct.pack("<f", x)
    for digits in range(1, 10):
        y = float(f"{x:.{digits}g}")
        try:
            if struct.pack("<f", y) == bits:
                return y
        except OverflowError:  # near the float32 maximum a short decimal can round past it
            continue
    return x  # pragma: no cover - 9 digits always round-trip a float32


def link_config_changes(msg) -> dict[str, Any]:
    """Decode a ``WAVEHIL_LINK_CONFIG`` message into the changes it requests.

    Returns a dict with the keys ``vehicle_id`` (int), ``directions`` (a
    tuple of :class:`Direction`, both for direction 2), ``reset`` (bool), and
    only the *flagged* parameters, named like ``wavehil.netem.model.LinkProfile``
    fields: ``delay_ms``, ``jitter_ms``, ``jitter_dist`` (str), ``jitter_corr``,
    ``reorder`` (bool), ``loss``, ``loss_corr``, ``duplicate``, ``corrupt``,
    ``rate_kbps`` (None = unlimited), ``queue_limit`` (int),
    ``gilbert_elliott`` (dict ``p, r, loss_bad, loss_good`` or None), plus
    ``blackout_s`` (start a blackout now). Flagging ``loss`` without the GE
    group sets ``gilbert_elliott`` to None (back to Bernoulli loss). Float32
    fields are returned as the shortest decimal they encode (0.1, not
    0.10000000149).

    Raises
    ------
    ValueError
        If the message is not a ``WAVEHIL_LINK_CONFIG`` or has an unknown
        direction or jitter distribution code.
    """
    if getattr(msg, "id", None) != mav.MAVLINK_MSG_ID_WAVEHIL_LINK_CONFIG:
        raise ValueError(f"not a WAVEHIL_LINK_CONFIG message: {msg!r}")
    d = msg.direction
    if d == mav.WAVEHIL_DIRECTION_BOTH:
        dirs: tuple[Direction, ...] = (Direction.UP, Direction.DOWN)
    elif d in (0, 1):
        dirs = (_DIRS[d],)
    else:
        raise ValueError(f"WAVEHIL_LINK_CONFIG.direction must be 0, 1 or 2, got {d}")
    flags = msg.flags
    out: dict[str, Any] = {"vehicle_id": msg.vehicle_id, "directions": dirs, "reset": bool(msg.reset)}
    for name in ("delay_ms", "jitter_ms", "loss", "loss_corr", "duplicate", "corrupt", "blackout_s", "jitter_corr"):
        if flags & LINK_CONFIG_FLAGS[name]:
            out[name] = _f32(getattr(msg, name))
    if flags & LINK_CONFIG_FLAGS["rate_kbps"]:
        r = _f32(msg.rate_kbps)
        out["rate_kbps"] = r if r > 0 else None
    if flags & LINK_CONFIG_FLAGS["jitter_dist"]:
        out["jitter_dist"] = enum_name("jitter_dist", msg.jitter_dist)
    if flags & LINK_CONFIG_FLAGS["reorder"]:
        out["reorder"] = bool(msg.reorder)
    if flags & LINK_CONFIG_FLAGS["queue_limit"]:
        out["queue_limit"] = int(msg.queue_limit)
    if flags & mav.WAVEHIL_LINK_CONFIG_FLAG_GE:
        ge = {
            "p": _f32(msg.ge_p),
            "r": _f32(msg.ge_r),
            "loss_bad": _f32(msg.ge_loss_bad),
            "loss_good": _f32(msg.ge_loss_good),
        }
        out["gilbert_elliott"] = ge if any(ge.values()) else None
    elif flags & mav.WAVEHIL_LINK_CONFIG_FLAG_LOSS:
        out["gilbert_elliott"] = None
    return out


def mode_changes(msg) -> dict[str, Any]:
    """Decode a ``WAVEHIL_MODE`` message into the changes it requests.

    Returns ``{"vehicle_id": int}`` plus only the changed settings:
    ``controller`` and ``receiver`` as project names (str), ``epsilon``
    (float, > 0) and ``playout_d`` (int).

    Raises
    ------
    ValueError
        If the message is not a ``WAVEHIL_MODE``, or a code is unknown, or
        epsilon is negative or infinite.
    """
    if getattr(msg, "id", None) != mav.MAVLINK_MSG_ID_WAVEHIL_MODE:
        raise ValueError(f"not a WAVEHIL_MODE message: {msg!r}")
    out: dict[str, Any] = {"vehicle_id": msg.vehicle_id}
    if msg.controller != UNCHANGED_U8:
        out["controller"] = enum_name("controller", msg.controller)
    if msg.receiver != UNCHANGED_U8:
        out["receiver"] = enum_name("receiver", msg.receiver)
    eps = msg.epsilon
    if not (math.isnan(eps) or eps == 0.0):
        if not (math.isfinite(eps) and eps > 0.0):
            raise ValueError(f"WAVEHIL_MODE.epsilon must be > 0, NaN or 0, got {eps!r}")
        out["epsilon"] = _f32(eps)
    if msg.playout_d != UNCHANGED_U16:
        out["playout_d"] = int(msg.playout_d)
    return out


class MavEndpoint:
    """One MAVLink sender/receiver identity for a process.

    Parameters
    ----------
    system_id, component_id : int
        ``srcSystem``/``srcComponent`` of every frame this endpoint packs
        (vehicle: its vehicle id and ``MAV_COMP_ID_AUTOPILOT1`` = 1; ground
        station: 255 and ``MAV_COMP_ID_MISSIONPLANNER`` = 190 by MAVLink
        convention).
    signer : wavehil.shared.signing.Signer or None
        Sign every frame :meth:`pack` (and so every builder) returns.
    verifier : wavehil.shared.signing.Verifier or None
        Verify every frame :meth:`parse` sees; frames failing verification
        are dropped and counted in :attr:`rejects` by reason (``unsigned``,
        ``bad_signature``, ``replayed``, ``stale_timestamp``). Without one,
        signed frames are dropped as ``bad_flags``.
    dialect : module or None
        The generated dialect module whose messages this endpoint packs and parses: by default
        the wave link's slice (:mod:`wavehil.shared.mavlink.wavelink_v20`); the GCS bridge and
        the tlog tools pass the whole dialect (:mod:`wavehil.shared.mavlink.wavehil_v20`).
        A frame of a message outside it counts as ``unknown_message``.

    Attributes
    ----------
    mav : the dialect module's MAVLink
        The generated MAVLink object (``*_encode`` helpers build message
        objects for :meth:`pack`). Do not call its ``*_send`` helpers or
        ``parse_*`` methods through this endpoint.
    rejects : RejectCounter
        Bad frames seen by :meth:`parse`, by reason
        (:data:`PARSE_REJECT_REASONS`).
    received : int
        Messages returned by :meth:`parse` so far.

    Besides the explicit builders below, ``ep.<message>(...)`` exists for
    every message of the dialect (``ep.system_time(t_us, 0)``,
    ``ep.command_ack(...)``), taking the generated ``<message>_encode``
    arguments.

    Builders return the packed frame (``bytes``, one complete MAVLink 2
    frame, ready to be one Zenoh payload) and advance the MAVLink sequence
    number (mod 256). They raise ``ValueError``/``TypeError`` for bad
    arguments (unknown field, value out of range for its wire type); only
    :meth:`parse` is guaranteed never to raise. Not thread-safe.
    """

    def __init__(self, system_id: int = 1, component_id: int = 1, signer=None, verifier=None, dialect=None) -> None:
        for name, v in (("system_id", system_id), ("component_id", component_id)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise ValueError(f"{name} must be an integer in 0..255, got {v!r}")
        dialect = mav if dialect is None else dialect
        self.mav = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._map = dialect.mavlink_map
        self._by_name = _messages_by_name(dialect)
        self.rejects = RejectCounter()
        self.received = 0
        self.signer = signer
        self.verifier = verifier

    @property
    def system_id(self) -> int:
        return self.mav.srcSystem

    @property
    def component_id(self) -> int:
        return self.mav.srcComponent

    # ------------------------------------------------------------------ packing
    def pack(self, msg) -> bytes:
        """Pack a pymavlink message object into one MAVLink 2 frame.

        Uses this endpoint's system/component id and sequence number, then
        advances the sequence number mod 256.

        Raises
        ------
        ValueError
            If a field does not fit its wire type.
        """
        try:
            frame = msg.pack(self.mav)
        except (struct.error, IndexError, TypeError, AttributeError) as exc:
            raise ValueError(f"cannot pack {getattr(msg, 'msgname', msg)!r}: {exc}") from None
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.signer is not None:
            frame = self.signer.sign(frame, msg.crc_extra)
        return frame

    def build(self, msgname: str, **fields: Any) -> bytes:
        """Pack any dialect message by name from keyword arguments.

        Missing fields are 0 (arrays: all 0, strings: empty), or the
        generated constructor's default where it has one (extension fields,
        HEARTBEAT's mavlink_version = 3). Enum fields
        named ``controller``, ``receiver``, ``model``, ``verdict``,
        ``jitter_dist`` and ``direction`` of the ``WAVEHIL_*`` messages also
        accept project names (see :func:`enum_code`); integers are sent as
        they are (e.g. 255 = unchanged in ``WAVEHIL_MODE``). Arrays must have their
        declared length.

        Raises
        ------
        TypeError
            For an unknown message or field name.
        ValueError
            For a value that does not fit its wire type.
        """
        cls = self._by_name.get(msgname.upper())
        if cls is None:
            raise TypeError(f"unknown MAVLink message {msgname!r}")
        unknown = set(fields).difference(cls.fieldnames)
        if unknown:
            raise TypeError(f"{cls.msgname} has no field(s) {sorted(unknown)}; fields are {cls.fieldnames}")
        custom = cls.msgname.startswith("WAVEHIL_")
        lengths, optional = _field_info(cls)
        args: dict[str, Any] = {}
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            length = lengths[name]
            if name not in fields:
                if name in optional:
                    continue
                if name == "mavlink_version":  # HEARTBEAT: uint8_t_mavlink_version
                    args[name] = 3
                elif ftype == "char":
                    args[name] = b""
                elif length:
                    args[name] = [0] * length
                else:
                    args[name] = 0
                continue
            value = fields[name]
            if custom and name in _ENUM_FIELDS and not isinstance(value, int):
                value = enum_code(name, value)  # names; integer codes go through as they are
            if ftype == "char":
                if isinstance(value, str):
                    value = value.encode("ascii", errors="replace")
                if not isinstance(value, (bytes, bytearray)) or len(value) > max(length, 1):
                    raise ValueError(f"{cls.msgname}.{name} must be at most {max(length, 1)} bytes, got {value!r}")
                value = bytes(value)
            elif length:
                value = list(value)
                if len(value) != length:
                    raise ValueError(f"{cls.msgname}.{name} needs {length} values, got {len(value)}")
            args[name] = value
        return self.pack(cls(**args))

    def __getattr__(self, name: str):
        """Builders for every other dialect message: ``ep.system_time(t_us, 0)``.

        ``ep.<msg>(*args, **kw)`` packs ``ep.mav.<msg>_encode(*args, **kw)``
        (the generated encoder's positional arguments, in XML order) and
        returns the frame, like the explicit builders.
        """
        if name.startswith("_"):
            raise AttributeError(name)
        encode = getattr(self.__dict__.get("mav"), f"{name}_encode", None)
        if encode is None:
            raise AttributeError(
                f"{type(self).__name__!s} has no attribute {name!r} (and the dialect has no message {name.upper()!r})"
            )

        def builder(*args: Any, **kwargs: Any) -> bytes:
            return self.pack(encode(*args, **kwargs))

        builder.__name__ = name
        builder.__doc__ = encode.__doc__
        return builder

    # ------------------------------------------------------------------ standard messages
    def heartbeat(
        self,
        type: int = mav.MAV_TYPE_QUADROTOR,  # noqa: A002 - MAVLink's name
        autopilot: int = mav.MAV_AUTOPILOT_GENERIC,
        base_mode: int = 0,
        custom_mode: int = 0,
        system_status: int = mav.MAV_STATE_ACTIVE,
    ) -> bytes:
        """HEARTBEAT (defaults: a generic quadrotor autopilot, active).

        A ground station sends ``type=mav.MAV_TYPE_GCS,
        autopilot=mav.MAV_AUTOPILOT_INVALID``.
        """
        return self.pack(self.mav.heartbeat_encode(type, autopilot, base_mode, custom_mode, system_status))

    def attitude(
        self,
        time_boot_ms: int,
        roll: float,
        pitch: float,
        yaw: float,
        rollspeed: float,
        pitchspeed: float,
        yawspeed: float,
    ) -> bytes:
        """ATTITUDE: ms since boot, Euler angles in rad, body rates in rad/s."""
        return self.pack(self.mav.attitude_encode(time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed))

    def local_position_ned(
        self, time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float
    ) -> bytes:
        """LOCAL_POSITION_NED: ms since boot, position (N, E, D) in m, velocity in m/s."""
        return self.pack(self.mav.local_position_ned_encode(time_boot_ms, x, y, z, vx, vy, vz))

    def set_position_target_local_ned(
        self,
        time_boot_ms: int,
        target_system: int,
        n: float,
        e: float,
        d: float,
        yaw: float,
        target_component: int = mav.MAV_COMP_ID_AUTOPILOT1,
    ) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED for a position (m, NED) + yaw (rad) setpoint.

        ``coordinate_frame = MAV_FRAME_LOCAL_NED`` and ``type_mask =``
        :data:`TYPE_MASK_POSITION_YAW` (2552: velocity, acceleration and yaw
        rate ignored); the ignored fields are sent as 0.
        """
        return self.pack(
            self.mav.set_position_target_local_ned_encode(
                time_boot_ms,
                target_system,
                target_component,
                mav.MAV_FRAME_LOCAL_NED,
                TYPE_MASK_POSITION_YAW,
                n,
                e,
                d,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                yaw,
                0.0,
            )
        )

    def statustext(self, severity: int | str, text: str) -> bytes:
        """STATUSTEXT. ``severity`` is a MAV_SEVERITY code or name (``"info"``,
        ``"WARNING"``, ``"MAV_SEVERITY_ERROR"``). The text is sent as ASCII
        (other characters become ``?``) and cut to the field's 50 bytes.
        """
        if isinstance(severity, str):
            key = severity.strip().upper()
            key = key if key.startswith("MAV_SEVERITY_") else "MAV_SEVERITY_" + key
            code = getattr(mav, key, None)
            if not isinstance(code, int) or key.endswith("_ENUM_END"):
                raise ValueError(f"unknown MAV_SEVERITY {severity!r}")
            severity = code
        raw = str(text).encode("ascii", errors="replace")[:50]
        return self.pack(self.mav.statustext_encode(severity, raw))

    # ------------------------------------------------------------------ project messages
    def wave_sample(self, **fields: Any) -> bytes:
        """WAVEHIL_WAVE_SAMPLE. ``values`` may be shorter than 8 (zero padded);
        ``channels`` defaults to ``len(values)``. (Wave traffic normally goes
        through :class:`MavlinkWaveCodec`, which also checks the packet.)"""
        if "values" in fields:
            vals = list(fields["values"])
            if len(vals) > _WAVE_MAX_CH:
                raise ValueError(f"at most {_WAVE_MAX_CH} values, got {len(vals)}")
            fields.setdefault("channels", len(vals))
            fields["values"] = vals + [0.0] * (_WAVE_MAX_CH - len(vals))
        return self.build("WAVEHIL_WAVE_SAMPLE", **fields)

    def link_config(self, **fields: Any) -> bytes:
        """WAVEHIL_LINK_CONFIG. Unless ``flags`` is given it is computed from
        the parameters passed (``link_config(vehicle_id=1, direction="both",
        delay_ms=200)`` changes only the delay). ``rate_kbps=None`` means
        unlimited (sent as 0). When any ``ge_*`` is given, ``ge_loss_bad``
        defaults to 1.0 as in ``wavehil.netem.model.GilbertElliott``. Booleans are
        accepted for ``reorder`` and ``reset``.
        """
        if "flags" not in fields:
            flags = 0
            for name in fields:
                flags |= LINK_CONFIG_FLAGS.get(name, 0)
            fields["flags"] = flags
        if fields["flags"] & mav.WAVEHIL_LINK_CONFIG_FLAG_GE:
            fields.setdefault("ge_loss_bad", 1.0)
        if "rate_kbps" in fields and fields["rate_kbps"] is None:
            fields["rate_kbps"] = 0.0
        for name in ("reorder", "reset"):
            if name in fields:
                fields[name] = int(bool(fields[name]))
        return self.build("WAVEHIL_LINK_CONFIG", **fields)

    def link_stats(self, **fields: Any) -> bytes:
        """WAVEHIL_LINK_STATS (missing fields are 0)."""
        if "blackout_active" in fields:
            fields["blackout_active"] = int(bool(fields["blackout_active"]))
        return self.build("WAVEHIL_LINK_STATS", **fields)

    def loop_status(self, **fields: Any) -> bytes:
        """WAVEHIL_LOOP_STATUS (missing fields are 0; enum fields accept names)."""
        return self.build("WAVEHIL_LOOP_STATUS", **fields)

    def ground_status(self, **fields: Any) -> bytes:
        """WAVEHIL_GROUND_STATUS (missing fields are 0; enum fields accept names)."""
        return self.build("WAVEHIL_GROUND_STATUS", **fields)

    def mode(
        self,
        vehicle_id: int,
        controller: Any = None,
        receiver: Any = None,
        epsilon: float | None = None,
        playout_d: int | None = None,
    ) -> bytes:
        """WAVEHIL_MODE: request to switch the loop of ``vehicle_id``.

        ``None`` leaves a setting unchanged (sent as 255 / NaN / 65535);
        controller and receiver accept names or codes.
        """
        return self.build(
            "WAVEHIL_MODE",
            vehicle_id=vehicle_id,
            controller=UNCHANGED_U8 if controller is None else enum_code("controller", controller),
            receiver=UNCHANGED_U8 if receiver is None else enum_code("receiver", receiver),
            epsilon=math.nan if epsilon is None else float(epsilon),
            playout_d=UNCHANGED_U16 if playout_d is None else playout_d,
        )

    # ------------------------------------------------------------------ parsing
    def parse(self, data: Any) -> list:
        """Decode every message in a payload; never raises.

        ``data`` normally holds exactly one frame (one frame per Zenoh
        sample); several concatenated frames are decoded in order. Bad
        frames are skipped and counted in :attr:`rejects`: a run of bytes
        that does not start with 0xFD counts once as ``bad_magic`` and
        parsing resumes at the next 0xFD; a frame with a bad CRC or an
        unknown id is skipped by its declared length; a frame cut short by
        the end of ``data`` counts as ``truncated``. No state is kept between
        calls.

        Returns
        -------
        list of pymavlink message objects
            (``msg.get_type()``, ``msg.get_srcSystem()``, fields as
            attributes, ``msg.to_dict()``).
        """
        out: list = []
        try:
            if type(data) is not bytes:
                if not isinstance(data, (bytes, bytearray, memoryview)):
                    self.rejects.add("bad_type")
                    return out
                data = bytes(data)
            n = len(data)
            i = 0
            while i < n:
                if data[i] != _MAGIC:
                    self.rejects.add("bad_magic")
                    i = data.find(b"\xfd", i + 1)
                    if i < 0:
                        break
                    continue
                if n - i < _MIN_FRAME:
                    self.rejects.add("truncated")
                    break
                mlen = data[i + 1]
                flags = data[i + 2]
                end = i + _HEADER_LEN + mlen
                total = end + 2 + (_SIG_LEN if flags & 1 else 0)
                if total > n:
                    self.rejects.add("truncated")
                    break
                frame = data[i:total]
                i = total
                verifier = self.verifier
                if flags and (verifier is None or flags & ~1):
                    self.rejects.add("bad_flags")
                    continue
                msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
                cls = self._map.get(msgid)
                if cls is None:
                    self.rejects.add("unknown_message")
                    continue
                cend = _HEADER_LEN + mlen  # the CRC follows the payload (then the signature, if any)
                (crc,) = _CRC.unpack_from(frame, cend)
                if _crc16(frame[1:cend] + bytes((cls.crc_extra,))) != crc:
                    self.rejects.add("bad_crc")
                    continue
                if verifier is not None:
                    try:
                        verifier.check(frame)
                    except RejectedFrame as exc:
                        self.rejects.add(exc.reason)
                        continue
                try:
                    msg = self.mav.decode(bytearray(frame))
                except Exception:
                    self.rejects.add("bad_payload")
                    continue
                out.append(msg)
                self.received += 1
        except Exception:  # defensive: parse never raises
            self.rejects.add("malformed")
        return out


@cache
def _messages_by_name(dialect) -> dict[str, type]:
    """A dialect module's message classes by MAVLink name."""
    return {cls.msgname: cls for cls in dialect.mavlink_map.values()}
