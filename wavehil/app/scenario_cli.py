"""``wavehil sim SCENARIO.toml`` / ``wavehil up SCENARIO.toml``: a scenario run from the command line.

Flags given explicitly override the scenario (:func:`explicit_cli_flags`,
:func:`apply_cli_overrides`); :func:`up_args_for` turns a scenario's configuration into what the
launcher forwards to the real processes; :func:`run_scenario_cli` loads, overrides, runs, prints
and evaluates.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from wavehil.shared.config import flag_for, loop_flag_changes
from wavehil.vehicle.params import VehicleConfig

from .criteria import _OPS, Check, Evaluation, evaluate, format_evaluation
from .flags import CliError, _progress_printer, parse_blackouts
from .scenario import ScenarioError, blackout_end_s, blackout_windows, fleet_of, load_scenario
from .summary import format_summary

_LINK_DESTS = {
    "delay_ms": "delay_ms",
    "jitter_ms": "jitter_ms",
    "loss": "loss",
    "loss_corr": "loss_corr",
    "duplicate": "duplicate",
    "corrupt": "corrupt",
}


def explicit_cli_flags(args) -> set[str]:
    """Names (argparse dests) of the run options given explicitly on ``wavehil sim`` / ``wavehil up``.

    No parser internals: every option a scenario can be overridden with has a default that
    means "not given" — the loop flags default to SUPPRESS (absent from ``args``, see
    :mod:`wavehil.shared.config`), ``--duration``, ``--seed``, ``--jitter-dist`` and the link
    flags to None, ``--setpoint`` and ``--blackout`` to an empty list, ``--reorder`` to False.
    So ``--controller passive`` on a naive scenario is seen, though it equals the default.
    """
    given = {"loop_" + name for name in loop_flag_changes(args)}
    for dest in (
        "duration",
        "seed",
        "jitter_dist",
        *_LINK_DESTS,
        *(f"{d}_{k}" for d in ("up", "down") for k in _LINK_DESTS),
    ):
        if getattr(args, dest, None) is not None:
            given.add(dest)
    for dest in ("setpoint", "blackout", "reorder", "tuning"):
        if getattr(args, dest, None):
            given.add(dest)
    return given


def link_changes(args, explicit: set[str], direction: str) -> dict[str, Any]:
    """The LinkProfile fields the explicit link flags set for ``direction`` (``up`` / ``down``)."""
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
    return prof_changes


def fleet_overridden(scenario, args, explicit: set[str]):
    """The scenario's fleet (:func:`wavehil.app.scenario.fleet_of`) under the command line: ``--vehicles N``
    (> 1) / ``--spacing`` / ``--vehicle-id`` fly a line of N vehicles of a one-vehicle scenario (a
    scenario that lists its vehicles refuses them); ``--setpoint`` replaces every vehicle's own
    setpoints; the link flags change every vehicle's own profiles as they change the fleet's.

    Raises
    ------
    wavehil.app.flags.CliError
    """
    from .fleet import fleet_from_args

    count = int(getattr(args, "vehicles", 1) or 1)
    if scenario.fleet is not None:
        if count > 1:
            raise CliError(f"{scenario.path} lists its own vehicles; --vehicles cannot change them")
        fleet = scenario.fleet
    else:
        try:
            fleet = fleet_from_args(args) if hasattr(args, "vehicles") else fleet_of(scenario)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    members = []
    for m in fleet.members:
        changes: dict[str, Any] = {}
        if "setpoint" in explicit:
            changes["setpoints"] = None
        for d in ("up", "down"):
            own = getattr(m, d)
            fields = link_changes(args, explicit, d)
            if own is not None and fields:
                try:
                    changes[d] = own.replace(**fields)
                except ValueError as exc:
                    raise CliError(f"scenario override: vehicle {m.vehicle_id}: {exc}") from None
        members.append(dataclasses.replace(m, **changes) if changes else m)
    return dataclasses.replace(fleet, members=tuple(members))


def fleet_evaluation(name: str, per_vehicle: dict) -> Evaluation:
    """The fleet's evaluation: every criterion passes only if it passes on every vehicle.

    ``per_vehicle``: vehicle id → that vehicle's :class:`~wavehil.app.criteria.Evaluation` (the same
    criteria, so the same checks in the same order).  A check's ``measured`` is the first failing
    vehicle's value, or, when all pass, the worst one (the largest for an upper limit, the lowest for
    a lower limit, else the first vehicle's).
    """
    evs = list(per_vehicle.values())
    checks = []
    for i, first in enumerate(evs[0].checks):
        column = [ev.checks[i] for ev in evs]
        failed = [c for c in column if not c.passed]
        measured = first.measured
        if failed:
            measured = failed[0].measured
        else:
            numbers = [
                c.measured for c in column if isinstance(c.measured, int | float) and not isinstance(c.measured, bool)
            ]
            op = _OPS.get(first.criterion, "=")
            if numbers and op == "<=":
                measured = max(numbers)
            elif numbers and op == ">=":
                measured = min(numbers)
        checks.append(Check(first.criterion, not failed, measured, first.limit))
    return Evaluation(passed=all(ev.passed for ev in evs), checks=checks, name=f"{name} ({len(evs)} vehicles)")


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
        loop = config.loop
        if "tuning" in explicit:  # --tuning FILE over the scenario's own settings, under the explicit flags
            from .tuning import apply_tuning

            loop = apply_tuning(loop, args.tuning)
        loop_changes = {k: v for k, v in loop_flag_changes(args).items() if "loop_" + k in explicit}
        if loop_changes or loop is not config.loop:
            changes["loop"] = loop.replace(**loop_changes)
            if "step_s" in loop_changes and config.vehicle is not None:
                changes["vehicle"] = dataclasses.replace(config.vehicle, step_s=loop_changes["step_s"])
        for direction in ("up", "down"):
            prof_changes = link_changes(args, explicit, direction)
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
    from .simulator import VerdictLimits  # here, not at import: the simulator loads the compiled loop (numba)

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
        raise CliError(
            "wavehil up cannot forward "
            + ", ".join(problems)
            + " to the real processes yet; run this scenario with wavehil sim"
        )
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
        return flag_for(dest[len("loop_") :])
    return "--" + dest.replace("_", "-")


def _flag_value(args, dest: str) -> str:
    """``--flag=value`` as given (lists repeated, store_true bare)."""
    value = getattr(args, dest, None)
    if dest.startswith("loop_"):  # in the flag's own unit (ms for the periods)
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
    from .simulator import simulate  # here, not at import: the simulator loads the compiled loop (numba)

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
    try:
        fleet = fleet_overridden(scenario, args, explicit)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2
    if fleet.size > 1:
        fleet_runner = getattr(runner, "run_fleet", None) if runner is not None else None
        if runner is not None and fleet_runner is None:
            print(f"wavehil: error: {scenario.path}: harness {harness!r} flies one vehicle", file=sys.stderr)
            return 2
        if harness == "up":
            try:
                up_args_for(config, args)  # refuse before anything starts
            except CliError as exc:
                print(f"wavehil: error: {exc}", file=sys.stderr)
                return 2
        return _run_fleet_scenario(scenario, config, fleet, args, explicit, harness, fleet_runner)
    if (
        scenario.fleet is not None or fleet.ids[0] != config.vehicle_id
    ):  # one vehicle of its own (vehicles = 1, --vehicle-id)
        from .fleetsim import member_config

        config = member_config(config, fleet, fleet.members[0])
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
    return _report(scenario, result, ev, config, args, explicit, harness)


def _run_fleet_scenario(scenario, config, fleet, args, explicit: set[str], harness="sim", fleet_runner=None) -> int:
    """A scenario of several vehicles: every vehicle judged by the criteria, the fleet passing only
    if every vehicle does (:func:`fleet_evaluation`); exit status as for one vehicle.  In virtual
    time (``wavehil sim``) or, with ``fleet_runner(config, fleet)`` (``wavehil up``'s), on the real
    processes; either gives the fleet summary and every vehicle's RunResult."""
    from .fleetsim import fleet_configs, progress_printer, run_fleet
    from .simulator import Simulation

    try:
        configs = fleet_configs(config, fleet)
        for c in configs:  # every vehicle's components accept their values before any flies
            Simulation(c)
    except ValueError as exc:
        print(f"wavehil: error: scenario override: {exc}", file=sys.stderr)
        return 2
    if fleet_runner is not None:
        result = fleet_runner(config, fleet)
    else:
        show_progress = not args.quiet and sys.stderr.isatty()
        progress = progress_printer(sys.stderr, fleet.size) if show_progress else None
        result = run_fleet(configs, fleet, progress=progress)
        if show_progress:
            sys.stderr.write("\r" + " " * 80 + "\r")
    per_vehicle = {}
    for c in configs:
        ev = dataclasses.replace(
            evaluate(scenario, result.results[c.vehicle_id], c), name=f"{scenario.name} vehicle {c.vehicle_id}"
        )
        per_vehicle[c.vehicle_id] = ev
        result.summary["vehicles"][str(c.vehicle_id)]["scenario"] = {
            "blackouts": blackout_windows(c),
            "blackout_end_s": blackout_end_s(c),
        } | ev.as_dict()
    ev = fleet_evaluation(scenario.name, per_vehicle)
    return _report(scenario, result, ev, configs[0], args, explicit, harness, [v.verdict for v in per_vehicle.values()])


def _report(scenario, result, ev, config, args, explicit: set[str], harness: str, lines=()) -> int:
    """A scenario run's end, for one vehicle or a fleet: the scenario's verdict into the summary, the
    files of ``--out`` / ``--json``, the printed summary and evaluation (``lines``: one more each, a
    fleet's per-vehicle verdicts), and the exit status (0 passed, 1 failed, 130 interrupted)."""
    overrides = [_flag_value(args, d) for d in sorted(explicit)]
    result.summary["scenario"] = {
        "path": scenario.path,
        "description": scenario.description,
        "harness": harness,
        "overrides": overrides,
        "blackouts": blackout_windows(config),
        "blackout_end_s": blackout_end_s(config),
    } | ev.as_dict()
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
        for line in lines:
            print(f"  {line}")
    status = result.summary.get("harness_status", 0)
    if status == 130:
        return 130
    return 0 if ev.passed and not status else 1
