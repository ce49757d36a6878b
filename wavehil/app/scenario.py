"""Scenario files: a run, its network impairment over time, and pass/fail criteria (TOML).

A scenario is one TOML file (``scenarios/example.toml`` is the commented reference,
``scenarios/README.md`` the prose).  Top-level keys:

``name``, ``description``
    Strings; ``name`` defaults to the file stem.
``[run]``
    ``duration_s``, ``seed``, ``controller`` (passive | naive), ``receiver`` (zero | budget |
    playout), ``playout_ticks``, ``model`` (exact | paper), ``epsilon``, ``period_ms``,
    ``step_ms``, ``discretisation`` (tustin | ipesh), ``anti_aliasing``, ``start = {ned, yaw}``,
    ``failsafe`` (hold | rtl | land | none) and ``failsafe_after_s`` (the vehicle's link-loss
    failsafe, see :mod:`wavehil.vehicle.failsafe`).
    Defaults are the ``wavehil sim`` defaults.
``[gains]``, ``[limits]``
    Ground-station lag gains (kp, ki, omega_i, epsilon_b) and verdict thresholds
    (fly_away_m, tilt_rad, diverging_m, tracking_m) of :class:`wavehil.app.simulator.VerdictLimits`.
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
``[criteria]``
    See :class:`Criteria`.

Validation is strict: an unknown key, a wrong type, an out-of-range value, a negative time or a
missing trace file raises :class:`ScenarioError` naming the file, the key path (for example
``link.up.at[2].loss``) and the bad value.

Command-line overrides (``wavehil sim SCENARIO.toml --flag …``)
    Explicit flags override the scenario; see :func:`explicit_cli_flags` for how "explicit" is
    detected (argparse defaults hide it).  Link flags change the *base* profile of the affected
    direction(s); the scenario's timed changes still apply on top of it from their times on.
    ``--setpoint`` replaces the scenario's whole setpoint list, ``--blackout`` its base
    blackouts (both directions).  The criteria are still evaluated, which is the point of
    forcing e.g. ``--controller naive`` on a passive scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tomllib
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np

from wavehil.groundstation.trajectory import TrajectoryKind, shape_point
from wavehil.netem.model import GilbertElliott, ImpairedLink, LinkProfile
from wavehil.netem.trace import DelayLossTrace
from wavehil.shared.config import LoopConfig, flag_for, loop_flag_changes
from wavehil.shared.options import ControllerKind, Discretisation, FailsafeAction, JitterDist, ModelVariant, choices
from wavehil.shared.receivers import ReceiverPolicy
from wavehil.vehicle.params import VehicleConfig

from .flags import CliError, _progress_printer, parse_blackouts
from .simulator import SimConfig, VerdictLimits, simulate
from .summary import format_summary

__all__ = [
    "Check",
    "Criteria",
    "Evaluation",
    "Scenario",
    "ScenarioError",
    "TRAJECTORY_KINDS",
    "apply_cli_overrides",
    "blackout_end_s",
    "blackout_windows",
    "evaluate",
    "expand_trajectory",
    "explicit_cli_flags",
    "load_scenario",
    "recovery_time_s",
    "run_scenario_cli",
    "up_args_for",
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
        Lower limit on the Lemma 1 margin ∫v̄ᵀū − ΔV (≥ 0 means Lemma 1 held).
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


class Check(NamedTuple):
    """One evaluated criterion: ``(criterion, passed, measured, limit)``."""

    criterion: str
    passed: bool
    measured: Any
    limit: Any

    def describe(self) -> str:
        op = _OPS.get(self.criterion, "=")
        return f"{self.criterion} {_fmt(self.measured)} (required {op + ' ' if op else ''}{_fmt(self.limit)})"


_OPS = {
    "final_error_m": "<=", "rms_error_m": "<=", "max_error_m": "<=", "final_yaw_error_rad": "<=",
    "lemma1_margin_min": ">=", "recover_after_blackout_s": "<=", "rejected_min": ">=", "expect_unstable": "",
}


def _fmt(x) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


@dataclass(frozen=True)
class Evaluation:
    """Result of :func:`evaluate`.

    Attributes
    ----------
    passed : bool
        All checks passed.
    checks : list of Check
        One entry per criterion, in a fixed order.
    name : str
        Scenario name.
    """

    passed: bool
    checks: list
    name: str = ""

    @property
    def failed(self) -> list:
        return [c for c in self.checks if not c.passed]

    @property
    def verdict(self) -> str:
        """``PASS <name>: …`` or ``FAIL <name>: …`` naming every failed criterion."""
        if self.passed:
            return f"PASS {self.name}: all {len(self.checks)} criteria met"
        return f"FAIL {self.name}: " + "; ".join(c.describe() for c in self.failed)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "passed": self.passed,
            "verdict": self.verdict,
            "checks": [
                {"criterion": c.criterion, "passed": c.passed, "measured": c.measured, "limit": c.limit}
                for c in self.checks
            ],
        }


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
    """

    name: str
    description: str
    sim_config: Any
    criteria: Criteria
    path: str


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
    bad = ((lo is not None and (x < lo or (lo_open and x == lo)))
           or (hi is not None and (x > hi or (hi_open and x == hi))))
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
        raise ctx.fail(key, f"must be a table {{p, r, loss_bad, loss_good}} or \"off\", {_got(v)}")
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
def expand_trajectory(kind: str, t0: float, size_m: float, period_s: float, altitude_m: float = 1.0,
                      center=(0.0, 0.0), yaw: float = 0.0, laps: int = 1,
                      step_s: float = DEFAULT_TRAJECTORY_STEP_S):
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
_TOP_KEYS = ("name", "description", "run", "gains", "limits", "setpoints", "trajectory", "link", "criteria")
_RUN_KEYS = ("duration_s", "seed", "controller", "receiver", "playout_ticks", "model", "epsilon",
             "period_ms", "step_ms", "discretisation", "anti_aliasing", "start", "failsafe", "failsafe_after_s")
_FAILSAFES = tuple(choices(FailsafeAction))
_GAIN_KEYS = ("kp", "ki", "omega_i", "epsilon_b")
_LIMIT_KEYS = ("fly_away_m", "tilt_rad", "diverging_m", "tracking_m")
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


def _parse_setpoints(ctx, raw_sp, raw_traj, start_yaw: float):
    """Merged, time-sorted setpoint entries ``((t, (n, e, d, yaw)), …)``."""
    points = []  # (t, order, ned, yaw or None)
    windows = []  # (t0, t1, key)
    order = 0
    for i, sp in enumerate(_array(ctx, "setpoints", raw_sp)):
        key = f"setpoints[{i}]"
        sp = _table(ctx, key, sp)
        _keys(ctx, key, sp, ("t", "ned", "yaw"), required=("t", "ned"))
        t = _time_s(ctx, f"{key}.t", sp["t"])
        ned = _vector(ctx, f"{key}.ned", sp["ned"], 3)
        yaw = _number(ctx, f"{key}.yaw", sp["yaw"]) if "yaw" in sp else None
        points.append((t, order, ned, yaw, key))
        order += 1
    for i, tr in enumerate(_array(ctx, "trajectory", raw_traj)):
        key = f"trajectory[{i}]"
        tr = _table(ctx, key, tr)
        _keys(ctx, key, tr, _TRAJ_KEYS, required=("kind", "t", "size_m", "period_s"))
        try:
            kind = TrajectoryKind.parse(tr["kind"])
        except ValueError:
            raise ctx.fail(f"{key}.kind", f"must be one of {', '.join(map(repr, TRAJECTORY_KINDS))}, "
                                          f"{_got(tr['kind'])}") from None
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
        for t, (n, e, d, yw) in expand_trajectory(kind, t0, size, period, alt, center, 0.0, laps, step):
            points.append((t, order, (n, e, d), yaw, key))
            order += 1
    for t, _, _, _, key in points:
        if key.startswith("setpoints"):
            for a, b, other in windows:
                if a < t < b:
                    raise ctx.fail(f"{key}.t", f"{t:g} s falls inside {other} ([{a:g}, {b:g}] s)")
    # by time; at equal times trajectory waypoints first, so an explicit setpoint wins (the last
    # entry at a time wins in SetpointSchedule), then in the order given
    points.sort(key=lambda p: (p[0], p[4].startswith("setpoints"), p[1]))
    out = []
    yaw_now = start_yaw
    for t, _, ned, yaw, _ in points:
        if yaw is not None:
            yaw_now = yaw
        out.append((t, (ned[0], ned[1], ned[2], yaw_now)))
    return tuple(out)


def _parse_fields(ctx, key, table: dict) -> dict:
    return {k: LINK_FIELDS[k](ctx, f"{key}.{k}", v) for k, v in table.items()}


def _parse_link(ctx, raw, base_dir):
    """Per direction: (base field dict, trace or None, schedule entries)."""
    link = _table(ctx, "link", raw)
    _keys(ctx, "link", link, _DIRECTIONS)
    parsed = {}
    for direction in _DIRECTIONS:
        key = f"link.{direction}"
        sec = _table(ctx, key, link.get(direction, {}))
        _keys(ctx, key, sec, (*LINK_FIELDS, "at", "trace"))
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
        if k in ("stable", "ledgers_hold", "expect_unstable"):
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
        clash = [k for k in ("stable", "final_error_m", "rms_error_m", "max_error_m", "final_yaw_error_rad",
                             "recover_after_blackout_s") if getattr(c, k) is not None]
        if clash:
            raise ctx.fail("criteria.expect_unstable",
                           f"cannot be combined with {', '.join(clash)} (an unstable run has no tracking)")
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
    links = _build_links(ctx, _parse_link(ctx, doc.get("link", {}), os.path.dirname(os.path.abspath(file))))
    criteria = _parse_criteria(ctx, doc["criteria"])
    if criteria.recover_after_blackout_s is not None:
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
    loop_settings = {key: run[key] for key in ("controller", "receiver", "playout_ticks", "model", "epsilon",
                                               "discretisation", "anti_aliasing", "failsafe", "failsafe_after_s")
                     if key in run}
    if "period_ms" in run:
        loop_settings["period_s"] = run["period_ms"] / 1000.0
    if "step_ms" in run:
        loop_settings["step_s"] = run["step_ms"] / 1000.0
    try:
        loop = LoopConfig().replace(**loop_settings)
    except ValueError as exc:
        raise ctx.fail("run", str(exc)) from None
    try:
        loop = loop.replace(**gains_v)
    except ValueError as exc:
        raise ctx.fail("gains", str(exc)) from None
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
    return Scenario(name=name, description=description, sim_config=config, criteria=criteria,
                    path=file)


# --------------------------------------------------------------------------- evaluation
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
    return {"up": [list(w) for w in _windows(config.up, config.up_schedule)],
            "down": [list(w) for w in _windows(config.down, config.down_schedule)]}


def blackout_end_s(config) -> float | None:
    """End [s] of the last non-empty blackout window of a SimConfig (either direction), or None."""
    return blackout_end_s_of(config.up, config.up_schedule, config.down, config.down_schedule)


def recovery_time_s(result, after_s: float, threshold_m: float) -> float | None:
    """Time after ``after_s`` from which the error stays below ``threshold_m`` to the end.

    Uses the ``t`` and ``error_m`` columns of ``result.rows`` (one row per telemetry period, so
    the resolution is that period).  Returns 0.0 if no row at or after ``after_s`` reaches the
    threshold, None if the run did not reach ``after_s`` or the last row is still at or above
    it (never recovered), else ``t_r − after_s`` where ``t_r`` is the row following the last one
    at or above the threshold.
    """
    cols = list(result.columns)
    rows = np.asarray(result.rows, dtype=float)
    if rows.ndim != 2 or rows.shape[0] == 0:
        return None
    t = rows[:, cols.index("t")]
    err = rows[:, cols.index("error_m")]
    if t[-1] <= after_s:  # nothing after the blackout: recovery not shown
        return None
    mask = t >= after_s
    above = np.nonzero(mask & ~(err < threshold_m))[0]  # NaN counts as above
    if above.size == 0:
        return 0.0
    last = above[-1]
    if last == rows.shape[0] - 1:
        return None
    return float(t[last + 1] - after_s)


def evaluate(scenario: Scenario, result, config=None) -> Evaluation:
    """Check a run against the scenario's criteria.

    Parameters
    ----------
    scenario : Scenario
    result : wavehil.app.simulator.RunResult
        Its ``summary`` gives the scalar measures; ``rows``/``columns`` (``t``, ``error_m``)
        the recovery time.
    config : SimConfig, optional
        The configuration actually run (after CLI overrides); defaults to
        ``scenario.sim_config``.  Its blackouts define the recovery reference time.

    Returns
    -------
    Evaluation
    """
    c = scenario.criteria
    s = result.summary
    cfg = config if config is not None else scenario.sim_config
    checks: list[Check] = []
    stable = bool(s.get("stable"))
    if c.expect_unstable:
        checks.append(Check("expect_unstable", not stable, s.get("verdict"), "unstable"))
    if c.stable is not None:
        checks.append(Check("stable", stable == c.stable, stable, c.stable))

    def upper(name, measured, limit):
        ok = measured is not None and math.isfinite(measured) and measured <= limit
        checks.append(Check(name, bool(ok), measured, limit))

    for name in ("final_error_m", "rms_error_m", "max_error_m"):
        limit = getattr(c, name)
        if limit is not None:
            upper(name, s.get(name), limit)
    if c.final_yaw_error_rad is not None:
        y = s.get("final_yaw_error_rad")
        upper("final_yaw_error_rad", abs(y) if y is not None else None, c.final_yaw_error_rad)
    if c.ledgers_hold is not None:
        held = bool(s.get("ledger_holds"))
        checks.append(Check("ledgers_hold", held == c.ledgers_hold, held, c.ledgers_hold))
    if c.lemma1_margin_min is not None:
        m = s.get("lemma1_margin")
        ok = m is not None and math.isfinite(m) and m >= c.lemma1_margin_min
        checks.append(Check("lemma1_margin_min", bool(ok), m, c.lemma1_margin_min))
    if c.recover_after_blackout_s is not None:
        end = blackout_end_s(cfg)
        rec = recovery_time_s(result, end, c.recover_error_m) if end is not None else None
        ok = rec is not None and rec <= c.recover_after_blackout_s
        checks.append(Check("recover_after_blackout_s", bool(ok), rec, c.recover_after_blackout_s))
    if c.rejected_min is not None:
        rej = int(sum((s.get("rejected") or {}).values()))
        checks.append(Check("rejected_min", rej >= c.rejected_min, rej, c.rejected_min))
    return Evaluation(passed=all(ch.passed for ch in checks), checks=checks, name=scenario.name)


# --------------------------------------------------------------------------- CLI
_LINK_DESTS = {"delay_ms": "delay_ms", "jitter_ms": "jitter_ms", "loss": "loss", "loss_corr": "loss_corr",
               "duplicate": "duplicate", "corrupt": "corrupt"}


def explicit_cli_flags(args) -> set[str]:
    """Names (argparse dests) of the run options given explicitly on ``wavehil sim`` / ``wavehil up``.

    No parser internals: every option a scenario can be overridden with has a default that
    means "not given" — the loop flags default to SUPPRESS (absent from ``args``, see
    :mod:`wavehil.shared.config`), ``--duration``, ``--seed``, ``--jitter-dist`` and the link
    flags to None, ``--setpoint`` and ``--blackout`` to an empty list, ``--reorder`` to False.
    So ``--controller passive`` on a naive scenario is seen, though it equals the default.
    """
    given = {"loop_" + name for name in loop_flag_changes(args)}
    for dest in ("duration", "seed", "jitter_dist", *_LINK_DESTS,
                 *(f"{d}_{k}" for d in ("up", "down") for k in _LINK_DESTS)):
        if getattr(args, dest, None) is not None:
            given.add(dest)
    for dest in ("setpoint", "blackout", "reorder"):
        if getattr(args, dest, None):
            given.add(dest)
    return given


def apply_cli_overrides(config, args, explicit: set[str]):
    """Return ``config`` with the explicitly given ``wavehil sim`` options applied.

    Raises
    ------
    wavehil.app.flags.CliError
        For a combination SimConfig / LoopConfig / LinkProfile rejects (message names the value).
    """
    changes: dict[str, Any] = {}
    if "duration" in explicit:
        changes["duration_s"] = args.duration
    if "seed" in explicit:
        changes["seed"] = args.seed
    if "setpoint" in explicit:
        changes["setpoints"] = tuple(args.setpoint)
    try:
        loop_changes = {k: v for k, v in loop_flag_changes(args).items() if "loop_" + k in explicit}
        if loop_changes:
            changes["loop"] = config.loop.replace(**loop_changes)
            if "step_s" in loop_changes and config.vehicle is not None:
                changes["vehicle"] = dataclasses.replace(config.vehicle, step_s=loop_changes["step_s"])
        for direction in ("up", "down"):
            prof_changes: dict[str, Any] = {}
            for dest, attr in _LINK_DESTS.items():
                if f"{direction}_{dest}" in explicit:
                    prof_changes[attr] = getattr(args, f"{direction}_{dest}")
                elif dest in explicit:
                    prof_changes[attr] = getattr(args, dest)
            if "jitter_dist" in explicit:
                prof_changes["jitter_dist"] = args.jitter_dist
            if "reorder" in explicit:
                prof_changes["reorder"] = bool(args.reorder)
            if "blackout" in explicit:
                prof_changes["blackouts"] = parse_blackouts(args.blackout)
            if prof_changes:
                changes[direction] = getattr(config, direction).replace(**prof_changes)
        return dataclasses.replace(config, **changes)
    except ValueError as exc:
        raise CliError(f"scenario override: {exc}") from None


_FLAG_FIELDS = ("delay_ms", "jitter_ms", "loss", "loss_corr", "duplicate", "corrupt")


def up_args_for(config, args) -> argparse.Namespace:
    """A copy of ``args`` (parsed ``wavehil up`` flags) carrying ``config``.

    The loop reaches the processes whole (``ns.loop``, written to the run's loop file), the
    network in full as a links file (:func:`wavehil.netem.shim.write_links_file`); the rest must
    be expressible as the launcher's flags: setpoints (trajectories arrive as their waypoints),
    seed, and per direction ``delay_ms``, ``jitter_ms``, ``loss``, ``loss_corr``, ``duplicate``,
    ``corrupt`` plus a common ``jitter_dist``, ``reorder`` and blackout list.

    Raises
    ------
    wavehil.app.flags.CliError
        Naming every scenario feature that cannot be forwarded (a start point other than the
        origin, custom verdict limits, a non-default vehicle, a telemetry period other than T_N).
    """
    problems = []
    up, down = config.up, config.down
    if tuple(config.start) != (0.0, 0.0, 0.0, 0.0):
        problems.append("run.start")
    if config.limits != VerdictLimits():
        problems.append("[limits]")
    if config.vehicle is not None and config.vehicle != VehicleConfig(step_s=config.loop.step_s):
        problems.append("a non-default vehicle configuration")
    if abs(config.telemetry_period - config.period_s) > 1e-12:
        problems.append("a telemetry period other than T_N")
    if problems:
        raise CliError("wavehil up cannot forward " + ", ".join(problems)
                       + " to the real processes yet; run this scenario with wavehil sim")
    ns = argparse.Namespace(**vars(args))
    ns.duration = config.duration_s
    ns.setpoint = [(t, tuple(v)) for t, v in config.setpoints]
    ns.loop = config.loop
    ns.seed = config.seed
    for name in _FLAG_FIELDS:
        setattr(ns, name, None)
        setattr(ns, f"up_{name}", getattr(up, name))
        setattr(ns, f"down_{name}", getattr(down, name))
    ns.jitter_dist = up.jitter_dist
    ns.reorder = up.reorder
    ns.blackout = [f"{a!r}:{b!r}" for a, b in up.blackouts]
    return ns


def _flag(dest: str) -> str:
    if dest.startswith("loop_"):
        return flag_for(dest[len("loop_"):])
    return "--" + dest.replace("_", "-")


def _flag_value(args, dest: str) -> str:
    """``--flag=value`` as given (lists repeated, store_true bare)."""
    value = getattr(args, dest, None)
    if dest.startswith("loop_"):   # in the flag's own unit (ms for the periods)
        return f"{_flag(dest)}={vars(args)[dest]}"
    if isinstance(value, bool):
        return _flag(dest)
    if isinstance(value, list):
        def item(v):
            if isinstance(v, tuple) and len(v) == 2 and isinstance(v[1], tuple):  # a parsed setpoint
                return f"{v[0]:g}:" + ",".join(f"{x:g}" for x in v[1])
            return str(v)
        return " ".join(f"{_flag(dest)}={item(v)}" for v in value)
    return f"{_flag(dest)}={value}"


def format_evaluation(ev: Evaluation) -> str:
    lines = [f"scenario      {ev.verdict}"]
    for ch in ev.checks:
        mark = "ok  " if ch.passed else "FAIL"
        op = _OPS.get(ch.criterion, "=")
        req = f"{op} {_fmt(ch.limit)}" if op else _fmt(ch.limit)
        lines.append(f"  {mark} {ch.criterion:<26} measured {_fmt(ch.measured):<12} required {req}")
    return "\n".join(lines)


def run_scenario_cli(args, harness: str = "sim", runner=None) -> int:
    """``wavehil sim SCENARIO.toml [flags]``: load, override, run, print, evaluate.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``wavehil sim`` arguments (``args.scenario`` is the file).
    harness : str
        ``"sim"`` runs :func:`wavehil.app.simulator.simulate`; ``"up"`` refuses, before anything
        starts, a scenario with features the real-process launcher's flags cannot express
        (:func:`up_args_for`, exit 2), and runs it with ``runner``.  Any harness but ``"sim"``
        needs ``runner``.
    runner : callable, optional
        ``runner(config: SimConfig) -> RunResult`` replacing the virtual-time simulator (for
        ``"up"``: :func:`wavehil.app.launcher.up_runner`, which forwards the configuration to the
        real processes).

    Returns
    -------
    int
        0 if every criterion passed, 1 if one failed, 2 for a bad scenario file or override
        (one-line ``wavehil: error: …`` on stderr, no traceback).
    """
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2
    explicit = explicit_cli_flags(args)
    try:
        config = apply_cli_overrides(scenario.sim_config, args, explicit)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2
    if harness == "up":
        try:
            up_args_for(config, args)  # refuse before anything starts
        except CliError as exc:
            print(f"wavehil: error: {exc}", file=sys.stderr)
            return 2
    if runner is None:
        if harness != "sim":
            print(f"wavehil: error: harness {harness!r} needs a runner", file=sys.stderr)
            return 2
        show_progress = not args.quiet and sys.stderr.isatty()
        progress = _progress_printer(sys.stderr) if show_progress else None
        result = simulate(config, progress=progress)
        if show_progress:
            sys.stderr.write("\r" + " " * 72 + "\r")
    else:
        result = runner(config)
    ev = evaluate(scenario, result, config)
    overrides = [_flag_value(args, d) for d in sorted(explicit)]
    result.summary["scenario"] = {"path": scenario.path, "description": scenario.description,
                                  "harness": harness, "overrides": overrides,
                                  "blackouts": blackout_windows(config),
                                  "blackout_end_s": blackout_end_s(config)} | ev.as_dict()
    if args.out:
        result.write(args.out)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result.summary, fh, indent=2)
            fh.write("\n")
    if not args.quiet:
        head = f"scenario file {scenario.path}"
        if overrides:
            head += f"   (overridden: {' '.join(overrides)})"
        print(head)
        print(format_summary(result.summary))
        print(format_evaluation(ev))
    status = result.summary.get("harness_status", 0)
    if status == 130:
        return 130
    return 0 if ev.passed and not status else 1
