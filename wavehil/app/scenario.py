"""Scenario files: a run, its network impairment over time, and pass/fail criteria (TOML).

A scenario is one TOML file (``scenarios/example.toml`` is the commented reference,
``scenarios/README.md`` the prose).  Top-level keys:

``name``, ``description``
    Strings; ``name`` defaults to the file stem.
``[run]``
    ``duration_s``, ``seed``, ``controller`` (passive | naive), ``receiver`` (zero | budget |
    playout), ``playout_ticks``, ``model`` (exact | paper), ``epsilon``, ``period_ms``,
    ``step_ms``, ``discretisation`` (tustin | ipesh), ``anti_aliasing``, ``start = {ned, yaw}``,
    ``failsafe`` (hold | rtl | land | none), ``failsafe_after_s``, ``failsafe_window_s``,
    ``failsafe_engage_fraction`` and ``failsafe_recover_fraction`` (the vehicle's link-loss
    failsafe, see :mod:`wavehil.vehicle.failsafe`).
    Defaults are the ``wavehil sim`` defaults.
``[gains]``, ``[limits]``
    Ground-station lag gains (kp, ki, omega_i, epsilon_b) and verdict thresholds
    (fly_away_m, tilt_rad, diverging_m, tracking_m) of :class:`wavehil.app.simulator.VerdictLimits`.
``[shaper]``
    The ground station's reference shaper (:mod:`wavehil.groundstation.shaper`): ``enabled``
    (default true), ``speed_h`` / ``accel_h`` (north and east, m/s and m/s²), ``speed_v`` /
    ``accel_v`` (down), ``yaw_rate`` / ``yaw_accel`` (rad/s, rad/s²); the ``--shape-*`` and
    ``--no-shaper`` flags of ``sim`` and ``up`` override them.
``[air]``
    The air the plant flies in (docs/theory.md §7.2): ``wind = [N, E, D]`` m/s, ``gusts =
    [{t = 5.0, duration = 2.0, peak = [0, 4, 0]}, …]`` (1−cos), ``turbulence`` (none | light |
    moderate | severe, Dryden), ``turbulence_seed``, ``drag_ns_m`` (default 0.2); the ``--wind``,
    ``--gust``, ``--turbulence`` and ``--drag`` flags override them.  Under wind Lemma 1 is not
    judged (``lemma1_holds`` is null in the summary).
``[sensors]``
    Noise and bias on the state the controller reads (docs/theory.md §7.3): ``position``,
    ``velocity``, ``attitude``, ``rate`` (σ in m, m/s, rad, rad/s, white per vehicle step h),
    ``position_bias = [x, y, z]`` and likewise for the other groups, ``seed``; the
    ``--sensor-noise`` and ``--sensor-noise-seed`` flags override them.  Off by default; under
    noise Lemma 1 is not judged either.
``[[setpoints]]``
    ``{t = 1.0, ned = [1, 0.5, -1], yaw = 0.3}``; ``yaw`` defaults to the previous setpoint's.
``[[trajectory]]``
    Generators ``square``, ``circle``, ``figure8`` (:mod:`wavehil.groundstation.trajectory`)
    expanded into piecewise-constant waypoints every ``step_s`` (default 0.5 s); see
    :func:`expand_trajectory`.
``[link.both]``, ``[link.up]``, ``[link.down]``
    Base :class:`wavehil.netem.model.LinkProfile` fields per direction (``both`` applies to up and
    down, a direction's own keys override it), ``trace = "traces/x.csv"`` (relative to the
    scenario file) for replay, and ``[[link.<dir>.at]]`` timed changes ``{t = 10.0, <fields>}``
    which become the ``ImpairedLink`` schedule (``both.at`` entries go to both directions;
    at equal times a direction's own entry is applied after the ``both`` one).
    ``gilbert_elliott = "off"`` / ``rate_kbps = "off"`` switch those features off in a change.
``vehicles = N`` / ``spacing``, ``[[vehicles]]``
    A fleet (:func:`fleet_of`): N vehicles in a line, or one table per vehicle with ``id``,
    ``home``, its own ``setpoints`` / ``trajectory`` (relative to its home) and ``link`` tables
    overriding the fleet's ``[link.*]`` key by key (see :func:`_parse_vehicles`).  Every criterion
    then holds on every vehicle (:mod:`wavehil.app.scenario_cli`).
``[criteria]``
    See :class:`Criteria`.
``tuning``
    A tuning file written by ``wavehil tune`` (path relative to the scenario): its ε and lag gains
    replace the defaults; the scenario's own ``[run] epsilon`` and ``[gains]`` keys win over it.

Validation is strict: an unknown key, a wrong type, an out-of-range value, a negative time or a
missing trace file raises :class:`ScenarioError` naming the file, the key path (for example
``link.up.at[2].loss``) and the bad value.

Evaluating the criteria against a result is :mod:`wavehil.app.criteria`; running a scenario from
the command line, with explicit flags overriding the file, is :mod:`wavehil.app.scenario_cli`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from wavehil.groundstation.trajectory import TrajectoryKind, shape_point
from wavehil.netem.model import GilbertElliott, ImpairedLink, LinkProfile
from wavehil.netem.trace import DelayLossTrace
from wavehil.shared.config import SENSOR_GROUPS, TURBULENCE_LEVELS, LoopConfig, sensor_noise_text
from wavehil.shared.options import ControllerKind, Discretisation, FailsafeAction, JitterDist, ModelVariant, choices
from wavehil.shared.receivers import ReceiverPolicy

__all__ = [
    "Criteria",
    "Scenario",
    "ScenarioError",
    "TRAJECTORY_KINDS",
    "blackout_end_s",
    "blackout_windows",
    "expand_trajectory",
    "fleet_of",
    "load_scenario",
]

#: Trajectory kinds a scenario's ``[[trajectory]]`` may name (``figure-8``, ``eight`` are accepted too).
TRAJECTORY_KINDS = tuple(k.value for k in TrajectoryKind)
#: Default spacing of the waypoints a trajectory generator emits [s].
DEFAULT_TRAJECTORY_STEP_S = 0.5

_CONTROLLERS = tuple(choices(ControllerKind))
# hold_last is deliberately absent: it is not passive (docs/theory.md §4.3) and is not offered as a policy.
_RECEIVERS = tuple(p.value for p in ReceiverPolicy if p.passive)
_MODELS = tuple(choices(ModelVariant))
_DISCRETISATIONS = tuple(choices(Discretisation))
_DIRECTIONS = ("both", "up", "down")


class ScenarioError(ValueError):
    """A scenario file is unreadable or invalid.

    Attributes
    ----------
    file : str
        The scenario file.
    key : str
        Key path of the offending entry (``""`` for the whole file), e.g. ``link.up.at[2].loss``.
    """

    def __init__(self, file: str, key: str, message: str):
        self.file = file
        self.key = key
        where = f"{file}: {key}: " if key else f"{file}: "
        super().__init__(where + message)


# --------------------------------------------------------------------------- criteria & results
@dataclass(frozen=True)
class Criteria:
    """Pass/fail criteria of a scenario (every field optional; at least one must be set).

    Attributes
    ----------
    stable : bool or None
        The run's verdict must be stable (``ok`` or ``bounded``) if True, unstable if False.
    final_error_m, rms_error_m, max_error_m : float or None
        Upper limits [m] on the summary's position errors.
    final_yaw_error_rad : float or None
        Upper limit on |final yaw error| [rad].
    ledgers_hold : bool or None
        Required value of the summary's ``ledger_holds`` (both receivers' energy ledgers).
    lemma1_margin_min : float or None
        Lower limit on the running minimum of the Lemma 1 margin ∫v̄ᵀū − ε_b|v̄|² − ΔV over the run
        (≥ 0 means the margin never dipped, saturated rotors or not).
    lemma1_holds : bool or None
        Required value of the summary's ``lemma1_holds``: the margin's increment is ≥ 0 over every
        sliding window without a saturated rotor, the stretches Lemma 1 covers (wavehil.shared.monitors).
    recover_after_blackout_s, recover_error_m : float or None
        Given together: at most ``recover_after_blackout_s`` after the end of the last blackout
        (any direction, base profile or timed change) the error must be below
        ``recover_error_m`` and stay below it until the end of the run (:func:`recovery_time_s`).
    rejected_min : int or None
        At least this many frames rejected by the decoder (corruption scenarios).
    expect_unstable : bool
        The run must **not** be stable: the naive half of a passive-vs-naive pair.  Cannot be
        combined with ``stable`` or the error/recovery limits.
    """

    stable: bool | None = None
    final_error_m: float | None = None
    rms_error_m: float | None = None
    max_error_m: float | None = None
    final_yaw_error_rad: float | None = None
    ledgers_hold: bool | None = None
    lemma1_margin_min: float | None = None
    lemma1_holds: bool | None = None
    recover_after_blackout_s: float | None = None
    recover_error_m: float | None = None
    rejected_min: int | None = None
    expect_unstable: bool = False

    def as_dict(self) -> dict:
        """The criteria that are set (``expect_unstable`` only when true)."""
        d = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        if not self.expect_unstable:
            d.pop("expect_unstable")
        return d


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario file.

    Attributes
    ----------
    name, description : str
    sim_config : wavehil.app.simulator.SimConfig
        The complete virtual-time configuration.
    criteria : Criteria
    path : str
        The source file.
    fleet : wavehil.app.fleet.Fleet or None
        The scenario's vehicles (``vehicles = N`` or ``[[vehicles]]``), None for one vehicle; see
        :func:`fleet_of`.  ``sim_config`` is the fleet-wide configuration every vehicle starts from.
    """

    name: str
    description: str
    sim_config: Any
    criteria: Criteria
    path: str
    fleet: Any = None


# --------------------------------------------------------------------------- value checkers
class _Ctx:
    def __init__(self, file: str):
        self.file = file

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(self.file, key, message)


def _typename(v) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "array"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def _got(v) -> str:
    return f"got {v!r} ({_typename(v)})"


def _number(ctx, key, v, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ctx.fail(key, f"must be a number, {_got(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise ctx.fail(key, f"must be finite, got {v!r}")
    bad = (lo is not None and (x < lo or (lo_open and x == lo))) or (
        hi is not None and (x > hi or (hi_open and x == hi))
    )
    if bad:
        left = "" if lo is None else ("(" if lo_open else "[") + f"{lo:g}"
        right = "" if hi is None else f"{hi:g}" + (")" if hi_open else "]")
        if lo is not None and hi is not None:
            rng = f"in {left}, {right}"
        elif lo is not None:
            rng = (">" if lo_open else ">=") + f" {lo:g}"
        else:
            rng = ("<" if hi_open else "<=") + f" {hi:g}"
        raise ctx.fail(key, f"must be {rng}, got {v!r}")
    return x


def _integer(ctx, key, v, lo=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ctx.fail(key, f"must be an integer, {_got(v)}")
    if lo is not None and v < lo:
        raise ctx.fail(key, f"must be >= {lo}, got {v!r}")
    return int(v)


def _boolean(ctx, key, v) -> bool:
    if not isinstance(v, bool):
        raise ctx.fail(key, f"must be true or false, {_got(v)}")
    return v


def _string(ctx, key, v) -> str:
    if not isinstance(v, str):
        raise ctx.fail(key, f"must be a string, {_got(v)}")
    return v


def _choice(ctx, key, v, options) -> str:
    if not isinstance(v, str) or v not in options:
        raise ctx.fail(key, f"must be one of {', '.join(map(repr, options))}, {_got(v)}")
    return v


def _table(ctx, key, v) -> dict:
    if not isinstance(v, dict):
        raise ctx.fail(key, f"must be a table, {_got(v)}")
    return v


def _array(ctx, key, v) -> list:
    if not isinstance(v, list):
        raise ctx.fail(key, f"must be an array, {_got(v)}")
    return v


def _keys(ctx, key, table: dict, allowed, required=()) -> None:
    for k in table:
        if k not in allowed:
            where = f"{key}.{k}" if key else k
            raise ctx.fail(where, f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in table:
            raise ctx.fail(key, f"missing required key {k!r}")


def _vector(ctx, key, v, n) -> tuple[float, ...]:
    arr = _array(ctx, key, v)
    if len(arr) != n:
        raise ctx.fail(key, f"must be an array of {n} numbers, got {v!r}")
    return tuple(_number(ctx, f"{key}[{i}]", x) for i, x in enumerate(arr))


def _time_s(ctx, key, v) -> float:
    return _number(ctx, key, v, lo=0.0)


def _prob(ctx, key, v):
    return _number(ctx, key, v, lo=0.0, hi=1.0)


def _corr(ctx, key, v):
    return _number(ctx, key, v, lo=0.0, hi=1.0, hi_open=True)


def _nonneg(ctx, key, v):
    return _number(ctx, key, v, lo=0.0)


def _jitter_dist(ctx, key, v):
    return _choice(ctx, key, v, tuple(choices(JitterDist)))


def _gilbert(ctx, key, v):
    if v == "off":
        return None
    if not isinstance(v, dict):
        raise ctx.fail(key, f'must be a table {{p, r, loss_bad, loss_good}} or "off", {_got(v)}')
    t = v
    _keys(ctx, key, t, ("p", "r", "loss_bad", "loss_good"), required=("p", "r"))
    vals = {k: _prob(ctx, f"{key}.{k}", x) for k, x in t.items()}
    return GilbertElliott(**vals)


def _rate(ctx, key, v):
    if v == "off":
        return None
    return _number(ctx, key, v, lo=0.0, lo_open=True)


def _queue(ctx, key, v):
    return _integer(ctx, key, v, lo=1)


def _blackouts(ctx, key, v):
    arr = _array(ctx, key, v)
    out = []
    for i, win in enumerate(arr):
        k = f"{key}[{i}]"
        if not isinstance(win, list) or len(win) != 2:
            raise ctx.fail(k, f"must be a [start_s, end_s] pair, {_got(win)}")
        a = _time_s(ctx, f"{k}[0]", win[0])
        b = _time_s(ctx, f"{k}[1]", win[1])
        if b < a:
            raise ctx.fail(k, f"end_s must be >= start_s, got {win!r}")
        out.append((a, b))
    return tuple(out)


#: LinkProfile fields accepted in ``[link.*]`` and ``[[link.*.at]]`` with their checkers.
LINK_FIELDS: dict[str, Callable] = {
    "delay_ms": _nonneg,
    "jitter_ms": _nonneg,
    "jitter_dist": _jitter_dist,
    "jitter_corr": _corr,
    "reorder": _boolean,
    "loss": _prob,
    "loss_corr": _corr,
    "gilbert_elliott": _gilbert,
    "duplicate": _prob,
    "corrupt": _prob,
    "rate_kbps": _rate,
    "queue_limit": _queue,
    "blackouts": _blackouts,
}


# --------------------------------------------------------------------------- trajectories
def expand_trajectory(
    kind: str,
    t0: float,
    size_m: float,
    period_s: float,
    altitude_m: float = 1.0,
    center=(0.0, 0.0),
    yaw: float = 0.0,
    laps: int = 1,
    step_s: float = DEFAULT_TRAJECTORY_STEP_S,
):
    """Waypoints ``[(t, (n, e, d, yaw)), …]`` of a trajectory generator.

    Parameters
    ----------
    kind : TrajectoryKind or str
        ``square``, ``circle`` or ``figure8`` (also ``figure-8``), the patterns of
        :func:`wavehil.groundstation.trajectory.shape_point`: ``square``: side ``size_m``,
        centred on ``center``, from its north-west corner clockwise (seen from above: N → E) at
        constant speed along the perimeter.  ``circle``: diameter ``size_m``, from its northern
        point clockwise.  ``figure8``: a lemniscate of Gerono n = (size/2)·sin(2πs),
        e = (size/4)·sin(4πs) through ``center`` (``size_m`` long along N, half as wide along E).
    t0 : float
        Start time [s].
    size_m, period_s : float
        Pattern size [m] and duration of one lap [s].
    altitude_m : float
        Height above the origin [m]: D = −altitude_m.
    center : (n, e)
    yaw : float
        Constant yaw [rad] during the pattern.
    laps : int
    step_s : float
        Waypoint spacing [s]: one waypoint at t0 + k·step_s holding the pattern point of that
        instant (sample-and-hold), plus a last one at t0 + laps·period_s at the pattern's end
        point (its start point: every pattern is closed), held afterwards.

    Returns
    -------
    list of (float, tuple)
    """
    kind = TrajectoryKind.parse(kind)
    total = laps * period_s
    n_steps = int(math.floor(total / step_s + 1e-9))
    times = [k * step_s for k in range(n_steps + 1)]
    if total - times[-1] > 1e-9:
        times.append(total)
    else:
        times[-1] = total
    out = []
    for tau in times:
        dn, de = shape_point(kind, tau / period_s, size_m)
        out.append((t0 + tau, (center[0] + dn, center[1] + de, -altitude_m, yaw)))
    return out


# --------------------------------------------------------------------------- loading
_TOP_KEYS = (
    "name",
    "description",
    "run",
    "gains",
    "limits",
    "shaper",
    "air",
    "sensors",
    "setpoints",
    "trajectory",
    "link",
    "criteria",
    "tuning",
    "vehicles",
    "spacing",
)
_RUN_KEYS = (
    "duration_s",
    "seed",
    "controller",
    "receiver",
    "playout_ticks",
    "model",
    "epsilon",
    "period_ms",
    "step_ms",
    "discretisation",
    "anti_aliasing",
    "start",
    "failsafe",
    "failsafe_after_s",
    "failsafe_window_s",
    "failsafe_engage_fraction",
    "failsafe_recover_fraction",
)
_FAILSAFES = tuple(choices(FailsafeAction))
_GAIN_KEYS = ("kp", "ki", "omega_i", "epsilon_b")
_LIMIT_KEYS = ("fly_away_m", "tilt_rad", "diverging_m", "tracking_m")
#: ``[shaper]`` key -> LoopConfig field (the ground station's reference shaper, groundstation/shaper.py)
_SHAPER_KEYS = {
    "enabled": "shaper",
    "speed_h": "shape_speed_h",
    "accel_h": "shape_accel_h",
    "speed_v": "shape_speed_v",
    "accel_v": "shape_accel_v",
    "yaw_rate": "shape_yaw_rate",
    "yaw_accel": "shape_yaw_accel",
}
_CRITERIA_KEYS = tuple(f.name for f in dataclasses.fields(Criteria))
_TRAJ_KEYS = ("kind", "t", "size_m", "period_s", "altitude_m", "center", "yaw", "laps", "step_s")


def _parse_run(ctx, run: dict) -> dict:
    _keys(ctx, "run", run, _RUN_KEYS)
    out: dict[str, Any] = {}
    checks = {
        "duration_s": lambda k, v: _number(ctx, k, v, lo=0.0, lo_open=True),
        "seed": lambda k, v: _integer(ctx, k, v, lo=0),
        "controller": lambda k, v: _choice(ctx, k, v, _CONTROLLERS),
        "receiver": lambda k, v: _choice(ctx, k, v, _RECEIVERS),
        "playout_ticks": lambda k, v: _integer(ctx, k, v, lo=0),
        "model": lambda k, v: _choice(ctx, k, v, _MODELS),
        "epsilon": lambda k, v: _number(ctx, k, v, lo=0.0, lo_open=True),
        "period_ms": lambda k, v: _number(ctx, k, v, lo=0.0, lo_open=True),
        "step_ms": lambda k, v: _number(ctx, k, v, lo=0.0, lo_open=True),
        "discretisation": lambda k, v: _choice(ctx, k, v, _DISCRETISATIONS),
        "anti_aliasing": lambda k, v: _boolean(ctx, k, v),
        "failsafe": lambda k, v: _choice(ctx, k, v, _FAILSAFES),
        "failsafe_after_s": lambda k, v: _number(ctx, k, v, lo=0.0, lo_open=True),
        "failsafe_window_s": lambda k, v: _number(ctx, k, v, lo=0.0, lo_open=True),
        "failsafe_engage_fraction": lambda k, v: _number(ctx, k, v, lo=0.0, hi=1.0),
        "failsafe_recover_fraction": lambda k, v: _number(ctx, k, v, lo=0.0, hi=1.0),
    }
    for k, v in run.items():
        if k == "start":
            t = _table(ctx, "run.start", v)
            _keys(ctx, "run.start", t, ("ned", "yaw"))
            ned = _vector(ctx, "run.start.ned", t.get("ned", [0.0, 0.0, 0.0]), 3)
            yaw = _number(ctx, "run.start.yaw", t.get("yaw", 0.0))
            out["start"] = (*ned, yaw)
        else:
            out[k] = checks[k](f"run.{k}", v)
    return out


def _parse_shaper(ctx, table: dict) -> dict:
    """``[shaper]`` -> LoopConfig changes: ``enabled`` (bool), speeds and accelerations (> 0)."""
    _keys(ctx, "shaper", table, tuple(_SHAPER_KEYS))
    out: dict[str, Any] = {}
    for k, v in table.items():
        if k == "enabled":
            out[_SHAPER_KEYS[k]] = _boolean(ctx, f"shaper.{k}", v)
        else:
            out[_SHAPER_KEYS[k]] = _number(ctx, f"shaper.{k}", v, lo=0.0, lo_open=True)
    return out


_AIR_KEYS = ("wind", "gusts", "turbulence", "turbulence_seed", "drag_ns_m")


def _parse_air(ctx, table: dict) -> dict:
    """``[air]`` -> LoopConfig changes: ``wind = [N, E, D]``, ``gusts = [{t, duration, peak}, …]``,
    ``turbulence``, ``turbulence_seed``, ``drag_ns_m`` (docs/theory.md §7.2)."""
    _keys(ctx, "air", table, _AIR_KEYS)
    out: dict[str, Any] = {}
    if "wind" in table:
        out["wind"] = _vector(ctx, "air.wind", table["wind"], 3)
    if "gusts" in table:
        gusts = []
        for k, g in enumerate(_array(ctx, "air.gusts", table["gusts"])):
            key = f"air.gusts[{k}]"
            g = _table(ctx, key, g)
            _keys(ctx, key, g, ("t", "duration", "peak"), required=("t", "duration", "peak"))
            start = _number(ctx, f"{key}.t", g["t"], lo=0.0)
            duration = _number(ctx, f"{key}.duration", g["duration"], lo=0.0, lo_open=True)
            gusts.append((start, duration, *_vector(ctx, f"{key}.peak", g["peak"], 3)))
        out["gusts"] = tuple(gusts)
    if "turbulence" in table:
        out["turbulence"] = _choice(ctx, "air.turbulence", table["turbulence"], TURBULENCE_LEVELS)
    if "turbulence_seed" in table:
        out["turbulence_seed"] = _integer(ctx, "air.turbulence_seed", table["turbulence_seed"], lo=0)
    if "drag_ns_m" in table:
        out["drag_ns_m"] = _number(ctx, "air.drag_ns_m", table["drag_ns_m"], lo=0.0, hi=100.0)
    return out


# --- [sensors] (sensor noise, docs/theory.md §7.3) ---------------------------------------------------
_SENSOR_KEYS = (*SENSOR_GROUPS, *(g + "_bias" for g in SENSOR_GROUPS), "seed")


def _parse_sensors(ctx, table: dict) -> dict:
    """``[sensors]`` -> LoopConfig changes: σ per group, ``<group>_bias = [x, y, z]``, ``seed``."""
    _keys(ctx, "sensors", table, _SENSOR_KEYS)
    out: dict[str, Any] = {}
    values: dict[str, Any] = {}
    for k, v in table.items():
        if k == "seed":
            out["sensor_noise_seed"] = _integer(ctx, "sensors.seed", v, lo=0)
        elif k.endswith("_bias"):
            limit = SENSOR_GROUPS[k.removesuffix("_bias")]
            values[k] = tuple(
                _number(ctx, f"sensors.{k}[{i}]", x, lo=-limit, hi=limit)
                for i, x in enumerate(_vector(ctx, f"sensors.{k}", v, 3))
            )
        else:
            values[k] = _number(ctx, f"sensors.{k}", v, lo=0.0, hi=SENSOR_GROUPS[k])
    if values:
        out["sensor_noise"] = sensor_noise_text(values)
    return out


# --- end of [sensors] ----------------------------------------------------------------------------------


def _parse_setpoints(ctx, raw_sp, raw_traj, start_yaw: float, prefix: str = ""):
    """Merged, time-sorted setpoint entries ``((t, (n, e, d, yaw)), …)``; ``prefix`` goes before the key
    paths in errors (``vehicles[1].``)."""
    points = []  # (t, order, ned, yaw or None)
    windows = []  # (t0, t1, key)
    order = 0
    for i, sp in enumerate(_array(ctx, f"{prefix}setpoints", raw_sp)):
        key = f"{prefix}setpoints[{i}]"
        sp = _table(ctx, key, sp)
        _keys(ctx, key, sp, ("t", "ned", "yaw"), required=("t", "ned"))
        t = _time_s(ctx, f"{key}.t", sp["t"])
        ned = _vector(ctx, f"{key}.ned", sp["ned"], 3)
        yaw = _number(ctx, f"{key}.yaw", sp["yaw"]) if "yaw" in sp else None
        points.append((t, order, ned, yaw, key))
        order += 1
    for i, tr in enumerate(_array(ctx, f"{prefix}trajectory", raw_traj)):
        key = f"{prefix}trajectory[{i}]"
        tr = _table(ctx, key, tr)
        _keys(ctx, key, tr, _TRAJ_KEYS, required=("kind", "t", "size_m", "period_s"))
        try:
            kind = TrajectoryKind.parse(tr["kind"])
        except ValueError:
            raise ctx.fail(
                f"{key}.kind", f"must be one of {', '.join(map(repr, TRAJECTORY_KINDS))}, {_got(tr['kind'])}"
            ) from None
        t0 = _time_s(ctx, f"{key}.t", tr["t"])
        size = _number(ctx, f"{key}.size_m", tr["size_m"], lo=0.0, lo_open=True)
        period = _number(ctx, f"{key}.period_s", tr["period_s"], lo=0.0, lo_open=True)
        alt = _number(ctx, f"{key}.altitude_m", tr.get("altitude_m", 1.0))
        center = _vector(ctx, f"{key}.center", tr.get("center", [0.0, 0.0]), 2)
        yaw = _number(ctx, f"{key}.yaw", tr["yaw"]) if "yaw" in tr else None
        laps = _integer(ctx, f"{key}.laps", tr.get("laps", 1), lo=1)
        step = _number(ctx, f"{key}.step_s", tr.get("step_s", DEFAULT_TRAJECTORY_STEP_S), lo=0.0, lo_open=True)
        if step > period:
            raise ctx.fail(f"{key}.step_s", f"must be <= period_s ({period:g}), got {tr.get('step_s')!r}")
        if period * laps / step > 100_000:
            raise ctx.fail(f"{key}.step_s", f"too many waypoints ({period * laps / step:.0f} > 100000)")
        t1 = t0 + laps * period
        for a, b, other in windows:
            if t0 < b and a < t1:
                raise ctx.fail(key, f"overlaps {other} ([{t0:g}, {t1:g}] s vs [{a:g}, {b:g}] s)")
        windows.append((t0, t1, key))
        for t, (n, e, d, _yaw) in expand_trajectory(kind, t0, size, period, alt, center, 0.0, laps, step):
            points.append((t, order, (n, e, d), yaw, key))
            order += 1
    explicit = f"{prefix}setpoints"
    for t, _, _, _, key in points:
        if key.startswith(explicit):
            for a, b, other in windows:
                if a < t < b:
                    raise ctx.fail(f"{key}.t", f"{t:g} s falls inside {other} ([{a:g}, {b:g}] s)")
    # by time; at equal times trajectory waypoints first, so an explicit setpoint wins (the last
    # entry at a time wins in SetpointSchedule), then in the order given
    points.sort(key=lambda p: (p[0], p[4].startswith(explicit), p[1]))
    out = []
    yaw_now = start_yaw
    for t, _, ned, yaw, _ in points:
        if yaw is not None:
            yaw_now = yaw
        out.append((t, (ned[0], ned[1], ned[2], yaw_now)))
    return tuple(out)


def _parse_fields(ctx, key, table: dict) -> dict:
    return {k: LINK_FIELDS[k](ctx, f"{key}.{k}", v) for k, v in table.items()}


def _parse_link(ctx, raw, base_dir, where: str = "link", traces: bool = True):
    """Per direction: (base field dict, trace or None, schedule entries).  ``where``: the table's key
    path (``vehicles[1].link``); ``traces``: whether ``trace`` is allowed there."""
    link = _table(ctx, where, raw)
    _keys(ctx, where, link, _DIRECTIONS)
    parsed = {}
    for direction in _DIRECTIONS:
        key = f"{where}.{direction}"
        sec = _table(ctx, key, link.get(direction, {}))
        _keys(ctx, key, sec, (*LINK_FIELDS, "at", *(("trace",) if traces else ())))
        fields = _parse_fields(ctx, key, {k: v for k, v in sec.items() if k in LINK_FIELDS})
        trace = None
        if "trace" in sec:
            rel = _string(ctx, f"{key}.trace", sec["trace"])
            path = os.path.normpath(os.path.join(base_dir, rel))
            if not os.path.isfile(path):
                raise ctx.fail(f"{key}.trace", f"trace file not found: {rel!r} (looked for {path})")
            try:
                trace = DelayLossTrace.from_csv(path)
            except (OSError, ValueError) as exc:
                raise ctx.fail(f"{key}.trace", f"bad trace file {rel!r}: {exc}") from None
        schedule = []
        for i, entry in enumerate(_array(ctx, f"{key}.at", sec.get("at", []))):
            ekey = f"{key}.at[{i}]"
            entry = _table(ctx, ekey, entry)
            _keys(ctx, ekey, entry, ("t", *LINK_FIELDS), required=("t",))
            t = _time_s(ctx, f"{ekey}.t", entry["t"])
            changes = _parse_fields(ctx, ekey, {k: v for k, v in entry.items() if k != "t"})
            if not changes:
                raise ctx.fail(ekey, "a timed change needs at least one field besides t")
            schedule.append((t, changes, ekey))
        parsed[direction] = (fields, trace, schedule)
    return parsed


def _build_links(ctx, parsed):
    both_fields, both_trace, both_sched = parsed["both"]
    out = {}
    for direction in ("up", "down"):
        fields, trace, sched = parsed[direction]
        merged = {**both_fields, **fields}
        try:
            profile = LinkProfile(**merged)
        except ValueError as exc:
            raise ctx.fail(f"link.{direction}", str(exc)) from None
        entries = sorted(both_sched + sched, key=lambda e: e[0])  # stable: both.at first at ties
        schedule = tuple((t, dict(ch)) for t, ch, _ in entries)
        # validate the combination (e.g. changes applied in order) like the simulator will
        try:
            ImpairedLink(profile, seed=0, schedule=schedule, trace=trace if trace is not None else both_trace)
        except ValueError as exc:
            raise ctx.fail(f"link.{direction}.at", str(exc)) from None
        out[direction] = (profile, schedule, trace if trace is not None else both_trace)
    return out


def _parse_criteria(ctx, raw) -> Criteria:
    crit = _table(ctx, "criteria", raw)
    _keys(ctx, "criteria", crit, _CRITERIA_KEYS)
    vals: dict[str, Any] = {}
    for k, v in crit.items():
        key = f"criteria.{k}"
        if k in ("stable", "ledgers_hold", "lemma1_holds", "expect_unstable"):
            vals[k] = _boolean(ctx, key, v)
        elif k == "rejected_min":
            vals[k] = _integer(ctx, key, v, lo=0)
        elif k == "lemma1_margin_min":
            vals[k] = _number(ctx, key, v)
        elif k in ("recover_after_blackout_s", "recover_error_m"):
            vals[k] = _number(ctx, key, v, lo=0.0, lo_open=True)
        else:
            vals[k] = _number(ctx, key, v, lo=0.0)
    c = Criteria(**vals)
    if (c.recover_after_blackout_s is None) != (c.recover_error_m is None):
        raise ctx.fail("criteria", "recover_after_blackout_s and recover_error_m must be given together")
    if c.expect_unstable:
        clash = [
            k
            for k in (
                "stable",
                "final_error_m",
                "rms_error_m",
                "max_error_m",
                "final_yaw_error_rad",
                "recover_after_blackout_s",
            )
            if getattr(c, k) is not None
        ]
        if clash:
            raise ctx.fail(
                "criteria.expect_unstable",
                f"cannot be combined with {', '.join(clash)} (an unstable run has no tracking)",
            )
    if not c.as_dict():
        raise ctx.fail("criteria", "no criteria given (a scenario must be able to fail)")
    return c


def load_scenario(path) -> Scenario:
    """Load and validate a scenario file.

    Parameters
    ----------
    path : str or os.PathLike
        The TOML file; trace paths inside are relative to its directory.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        For an unreadable file, a TOML syntax error, an unknown key, a wrong type, an
        out-of-range value, a negative time or a missing/bad trace file.  The message names the
        file, the key path and the bad value.
    """
    from .simulator import (
        SimConfig,
        VerdictLimits,
    )  # here, not at import: the simulator loads the compiled loop (numba)

    file = os.fspath(path)
    ctx = _Ctx(file)
    try:
        with open(file, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ctx.fail("", "no such scenario file") from None
    except IsADirectoryError:
        raise ctx.fail("", "is a directory, not a scenario file") from None
    except OSError as exc:
        raise ctx.fail("", f"cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ctx.fail("", f"not valid TOML: {exc}") from None

    _keys(ctx, "", doc, _TOP_KEYS)
    if "criteria" not in doc:
        raise ctx.fail("criteria", "missing [criteria] table (a scenario must be able to fail)")
    name = _string(ctx, "name", doc.get("name", os.path.splitext(os.path.basename(file))[0]))
    description = _string(ctx, "description", doc.get("description", ""))
    run = _parse_run(ctx, _table(ctx, "run", doc.get("run", {})))
    gains_t = _table(ctx, "gains", doc.get("gains", {}))
    _keys(ctx, "gains", gains_t, _GAIN_KEYS)
    gains_v = {k: _number(ctx, f"gains.{k}", v) for k, v in gains_t.items()}
    limits_t = _table(ctx, "limits", doc.get("limits", {}))
    _keys(ctx, "limits", limits_t, _LIMIT_KEYS)
    limits_v = {k: _number(ctx, f"limits.{k}", v, lo=0.0, lo_open=True) for k, v in limits_t.items()}
    start = run.get("start", (0.0, 0.0, 0.0, 0.0))
    setpoints = _parse_setpoints(ctx, doc.get("setpoints", []), doc.get("trajectory", []), start[3])
    base_dir = os.path.dirname(os.path.abspath(file))
    parsed_link = _parse_link(ctx, doc.get("link", {}), base_dir)
    links = _build_links(ctx, parsed_link)
    fleet = _parse_vehicles(ctx, doc, parsed_link, start[3], base_dir)
    criteria = _parse_criteria(ctx, doc["criteria"])
    if criteria.recover_after_blackout_s is not None and fleet is None:  # a fleet's: every vehicle, below
        if blackout_end_s_of(links["up"][0], links["up"][1], links["down"][0], links["down"][1]) is None:
            raise ctx.fail("criteria.recover_after_blackout_s", "the scenario has no blackout to recover from")

    try:
        limits = VerdictLimits(**limits_v)
    except (TypeError, ValueError) as exc:
        raise ctx.fail("limits", str(exc)) from None
    period_ms, step_ms = run.get("period_ms", 20.0), run.get("step_ms", 1.0)
    ratio = period_ms / step_ms
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ctx.fail("run.period_ms", f"must be a whole multiple of step_ms = {step_ms:g}, got {period_ms!r}")
    loop_settings = {
        key: run[key]
        for key in (
            "controller",
            "receiver",
            "playout_ticks",
            "model",
            "epsilon",
            "discretisation",
            "anti_aliasing",
            "failsafe",
            "failsafe_after_s",
            "failsafe_window_s",
            "failsafe_engage_fraction",
            "failsafe_recover_fraction",
        )
        if key in run
    }
    if "period_ms" in run:
        loop_settings["period_s"] = run["period_ms"] / 1000.0
    if "step_ms" in run:
        loop_settings["step_s"] = run["step_ms"] / 1000.0
    base_loop = LoopConfig()
    if "tuning" in doc:  # a tuning file (wavehil tune) under the scenario's own [run] / [gains] keys
        from .tuning import TuningError, apply_tuning

        rel = _string(ctx, "tuning", doc["tuning"])
        tuning_path = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(file)), rel))
        try:
            base_loop = apply_tuning(base_loop, tuning_path)
        except TuningError as exc:
            raise ctx.fail("tuning", f"bad tuning file {rel!r}: {exc}") from None
    try:
        loop = base_loop.replace(**loop_settings)
    except ValueError as exc:
        raise ctx.fail("run", str(exc)) from None
    try:
        loop = loop.replace(**gains_v)
    except ValueError as exc:
        raise ctx.fail("gains", str(exc)) from None
    shaper_v = _parse_shaper(ctx, _table(ctx, "shaper", doc.get("shaper", {})))
    try:
        loop = loop.replace(**shaper_v)
    except ValueError as exc:
        raise ctx.fail("shaper", str(exc)) from None
    air_v = _parse_air(ctx, _table(ctx, "air", doc.get("air", {})))
    try:
        loop = loop.replace(**air_v)
    except ValueError as exc:
        raise ctx.fail("air", str(exc)) from None
    sensors_v = _parse_sensors(ctx, _table(ctx, "sensors", doc.get("sensors", {})))  # sensor noise
    try:
        loop = loop.replace(**sensors_v)
    except ValueError as exc:
        raise ctx.fail("sensors", str(exc)) from None
    try:
        config = SimConfig(
            duration_s=run.get("duration_s", 30.0),
            setpoints=setpoints,
            start=start,
            loop=loop,
            up=links["up"][0],
            down=links["down"][0],
            up_schedule=links["up"][1],
            down_schedule=links["down"][1],
            up_trace=links["up"][2],
            down_trace=links["down"][2],
            seed=run.get("seed", 0),
            limits=limits,
        )
    except ValueError as exc:
        raise ctx.fail("run", str(exc)) from None
    if fleet is not None and criteria.recover_after_blackout_s is not None:
        from .fleetsim import member_config

        for k, m in enumerate(fleet.members):
            if blackout_end_s(member_config(config, fleet, m)) is None:
                raise ctx.fail(
                    "criteria.recover_after_blackout_s",
                    f"vehicle {m.vehicle_id} (vehicles[{k}]) has no blackout to recover from; every vehicle is judged",
                )
    return Scenario(name=name, description=description, sim_config=config, criteria=criteria, path=file, fleet=fleet)


# --------------------------------------------------------------------------- fleets
_VEHICLE_KEYS = ("id", "home", "setpoints", "trajectory", "link")


def _parse_vehicles(ctx, doc: dict, fleet_link, start_yaw: float, base_dir: str):
    """``vehicles = N`` / ``spacing`` or ``[[vehicles]]`` → a :class:`~wavehil.app.fleet.Fleet` (None: no key).

    A table's ``id`` defaults to the previous vehicle's + 1 (the first: 1), its ``home`` to
    ``spacing · k`` metres east (k = its index); its ``setpoints`` / ``trajectory`` (relative to
    its home) replace the fleet's; its ``link`` tables override the fleet's ``[link.*]`` key by
    key (fleet both < fleet direction < vehicle both < vehicle direction), and its timed changes
    follow the fleet's (:func:`_vehicle_links`).
    """
    from .fleet import DEFAULT_SPACING_M, MAX_VEHICLES, MIN_SPACING_M, Fleet, Member, line_fleet

    raw = doc.get("vehicles")
    if raw is None:
        if "spacing" in doc:
            raise ctx.fail("spacing", "needs vehicles (vehicles = N or [[vehicles]] tables)")
        return None
    spacing = _number(ctx, "spacing", doc.get("spacing", DEFAULT_SPACING_M), lo=MIN_SPACING_M)
    if isinstance(raw, int) and not isinstance(raw, bool):
        if not 1 <= raw <= MAX_VEHICLES:
            raise ctx.fail("vehicles", f"must be in [1, {MAX_VEHICLES}], got {raw!r}")
        return line_fleet(raw, spacing)
    if not isinstance(raw, list):
        raise ctx.fail("vehicles", f"must be a number of vehicles or an array of [[vehicles]] tables, {_got(raw)}")
    if not 1 <= len(raw) <= MAX_VEHICLES:
        raise ctx.fail("vehicles", f"must list 1 to {MAX_VEHICLES} vehicles, got {len(raw)}")
    members = []
    seen: dict[int, str] = {}
    next_id = 1
    for k, table in enumerate(raw):
        key = f"vehicles[{k}]"
        table = _table(ctx, key, table)
        _keys(ctx, key, table, _VEHICLE_KEYS)
        vid = _integer(ctx, f"{key}.id", table.get("id", next_id), lo=1)
        if vid > 255:
            raise ctx.fail(f"{key}.id", f"must be <= 255 (a MAVLink system id), got {vid!r}")
        if vid in seen:
            raise ctx.fail(f"{key}.id", f"vehicle id {vid} is {seen[vid]}'s already")
        seen[vid] = key
        home = _vector(ctx, f"{key}.home", table["home"], 3) if "home" in table else (0.0, spacing * k, 0.0)
        setpoints = None
        if "setpoints" in table or "trajectory" in table:
            setpoints = _parse_setpoints(
                ctx, table.get("setpoints", []), table.get("trajectory", []), start_yaw, prefix=f"{key}."
            )
        links = {"up": (None, ()), "down": (None, ())}
        if "link" in table:
            own = _parse_link(ctx, table["link"], base_dir, where=f"{key}.link", traces=False)
            links = _vehicle_links(ctx, fleet_link, own, f"{key}.link")
        try:
            members.append(
                Member(
                    vid,
                    home,
                    setpoints,
                    up=links["up"][0],
                    down=links["down"][0],
                    up_schedule=links["up"][1],
                    down_schedule=links["down"][1],
                )
            )
        except ValueError as exc:
            raise ctx.fail(key, str(exc)) from None
        next_id = vid + 1
    return Fleet(tuple(members))


def _vehicle_links(ctx, fleet_link, own, where: str) -> dict:
    """Per direction: (the vehicle's LinkProfile, its timed changes: the fleet's, then its own at equal times)."""
    out = {}
    for direction in ("up", "down"):
        fields = {**fleet_link["both"][0], **fleet_link[direction][0], **own["both"][0], **own[direction][0]}
        try:
            profile = LinkProfile(**fields)
        except ValueError as exc:
            raise ctx.fail(f"{where}.{direction}", str(exc)) from None
        entries = fleet_link["both"][2] + fleet_link[direction][2] + own["both"][2] + own[direction][2]
        schedule = tuple((t, dict(ch)) for t, ch, _ in sorted(entries, key=lambda e: e[0]))
        trace = fleet_link[direction][1] if fleet_link[direction][1] is not None else fleet_link["both"][1]
        try:
            ImpairedLink(profile, seed=0, schedule=schedule, trace=trace)
        except ValueError as exc:
            raise ctx.fail(f"{where}.{direction}.at", str(exc)) from None
        out[direction] = (profile, schedule)
    return out


def fleet_of(scenario: Scenario):
    """The :class:`~wavehil.app.fleet.Fleet` a scenario flies: its ``vehicles`` (each
    :class:`~wavehil.app.fleet.Member` with its home, and its own setpoints, link profiles and
    timed changes where the file gives them), or one vehicle (id 1 at the origin) flying
    ``scenario.sim_config`` as it stands.  Vehicle k flies
    ``wavehil.app.fleetsim.member_config(scenario.sim_config, fleet, member)``."""
    from .fleet import Fleet, Member

    return scenario.fleet if scenario.fleet is not None else Fleet((Member(scenario.sim_config.vehicle_id),))


# --------------------------------------------------------------------------- blackouts
def _windows(profile, schedule):
    """Effective blackout windows of one direction, as ``[(start, end), …]``.

    A timed change that sets ``blackouts`` (or a whole LinkProfile) replaces the list from its
    time on, so each list only counts within its segment ``[t_change, t_next_change)``.
    """
    segments = [(-math.inf, tuple(profile.blackouts))]
    for t, entry in sorted(schedule, key=lambda e: e[0]):
        if isinstance(entry, dict):
            if "blackouts" in entry:
                segments.append((float(t), tuple(tuple(w) for w in entry["blackouts"])))
        else:
            segments.append((float(t), tuple(entry.blackouts)))
    wins = []
    for k, (a, windows) in enumerate(segments):
        b = segments[k + 1][0] if k + 1 < len(segments) else math.inf
        for start, end in windows:
            lo, hi = max(float(start), a), min(float(end), b)
            if hi > lo:
                wins.append((lo, hi))
    return wins


def blackout_end_s_of(up, up_schedule, down, down_schedule) -> float | None:
    wins = _windows(up, up_schedule) + _windows(down, down_schedule)
    wins = [w for w in wins if w[1] > w[0]]
    return max(w[1] for w in wins) if wins else None


def blackout_windows(config) -> dict:
    """``{"up": [[start, end], …], "down": […]}``: the effective blackout windows of a SimConfig."""
    return {
        "up": [list(w) for w in _windows(config.up, config.up_schedule)],
        "down": [list(w) for w in _windows(config.down, config.down_schedule)],
    }


def blackout_end_s(config) -> float | None:
    """End [s] of the last non-empty blackout window of a SimConfig (either direction), or None."""
    return blackout_end_s_of(config.up, config.up_schedule, config.down, config.down_schedule)
