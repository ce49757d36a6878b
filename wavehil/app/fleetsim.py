"""A fleet in virtual time: ``wavehil sim --vehicles N`` (and a scenario's ``[[vehicles]]``).

Every vehicle of a :class:`~wavehil.app.fleet.Fleet` is one
:class:`~wavehil.app.simulator.Simulation` with its own :class:`~wavehil.app.simulator.SimConfig`
(:func:`member_config`): its vehicle id (the MAVLink system id of its frames), its setpoints (in its
own local frame, whose origin is its home: the command line's setpoints unchanged, so the fleet
flies a formation), its link profiles and timed changes, and its own link seeds
(:func:`wavehil.app.fleet.vehicle_seed`: the fleet's first vehicle keeps the run's ``--seed``, so a
one-vehicle fleet is today's run bit for bit).

Vehicles do not interact in virtual time (each has its own links and loop), so they run side by
side: :func:`run_fleet` hands one vehicle at a time to each of ``jobs`` worker processes forked
from this one after it has loaded the compiled loop (default: one per core; measured in
``bench/bench_fleet_sim.py``).  One vehicle runs in this process, exactly as ``wavehil sim``
always has.

The fleet's summary is :func:`merge_fleet_summaries` of the vehicles' summaries: today's keys with
a fleet meaning (the rule of each key is in its docstring), plus ``vehicles`` (every vehicle's own
summary, keyed by its id as a string) and ``fleet`` (size, spacing, homes).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .fleet import DEFAULT_SPACING_M, Fleet, Member, vehicle_loop, vehicle_seed

__all__ = [
    "FleetResult",
    "fleet_dict",
    "member_config",
    "fleet_configs",
    "merge_fleet_summaries",
    "run_fleet",
    "VEHICLES_DIR",
]

#: ``--out DIR`` puts vehicle ``id``'s own ``summary.json`` and ``timeseries.csv`` in ``DIR/vehicles/<id>/``.
VEHICLES_DIR = "vehicles"


# --------------------------------------------------------------------------- configurations
def member_config(base, fleet: Fleet, member: Member):
    """The :class:`~wavehil.app.simulator.SimConfig` vehicle ``member`` of ``fleet`` flies.

    ``base`` is the fleet-wide configuration (the command line's or the scenario's); the member's
    own setpoints, link profiles and timed changes replace the fleet's where it has them (None /
    empty: the fleet's).  Its loop has its own turbulence and noise seeds (:func:`~wavehil.app.fleet.vehicle_loop`); its seed is :func:`~wavehil.app.fleet.vehicle_seed` of the base seed, so
    the fleet's first vehicle without changes of its own flies ``base`` exactly.
    """
    changes: dict = {
        "vehicle_id": member.vehicle_id,
        "seed": vehicle_seed(base.seed, fleet, member.vehicle_id),
        "loop": vehicle_loop(base.loop, fleet, member.vehicle_id),
    }
    if member.setpoints is not None:
        changes["setpoints"] = tuple(member.setpoints)
    for d in ("up", "down"):
        if getattr(member, d) is not None:
            changes[d] = getattr(member, d)
        if getattr(member, f"{d}_schedule"):
            changes[f"{d}_schedule"] = tuple(getattr(member, f"{d}_schedule"))
    return dataclasses.replace(base, **changes)


def fleet_configs(base, fleet: Fleet) -> list:
    """:func:`member_config` of every vehicle, in the fleet's order."""
    return [member_config(base, fleet, m) for m in fleet.members]


def fleet_dict(fleet: Fleet) -> dict:
    """The summary's ``fleet`` section: ``size``, ``ids``, ``homes`` (``{"id": [n, e, d]}``, fleet
    frame, metres) and ``spacing_m`` (the east spacing of a line of homes, as ``--spacing``; None when
    the homes are not on one evenly spaced east line)."""
    homes = [m.home for m in fleet.members]
    spacing = None
    if len(homes) > 1:
        steps = [b[1] - a[1] for a, b in zip(homes, homes[1:], strict=False)]
        on_line = all(h[0] == homes[0][0] and h[2] == homes[0][2] for h in homes)
        if on_line and all(abs(s - steps[0]) <= 1e-9 for s in steps) and steps[0] > 0:
            spacing = steps[0]
    return {
        "size": fleet.size,
        "ids": list(fleet.ids),
        "homes": {str(m.vehicle_id): list(m.home) for m in fleet.members},
        "spacing_m": spacing,
    }


# --------------------------------------------------------------------------- the fleet summary
def _all_hold(values) -> bool | None:
    """A ``holds`` of the fleet: False if one vehicle's is False, None (not judged) if one's is None, else True."""
    values = list(values)
    if any(v is False for v in values):
        return False
    if any(v is None for v in values):
        return None
    return all(bool(v) for v in values)


def _num(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _worst_max(values):
    """The largest; None if one vehicle's is None (a non-finite error or never settled is the worst)."""
    values = list(values)
    if not values or any(v is None for v in values):
        return None
    return max(values)


def _lowest(values):
    vals = [v for v in values if _num(v)]
    return min(vals) if vals else None


def _same(values):
    """The value every vehicle has, else None (the vehicles differ: see ``vehicles``)."""
    values = list(values)
    return values[0] if values and all(v == values[0] for v in values) else None


def _earliest_violation(per_vehicle: dict[int, object]):
    """The first violation (``{"t": …}``) over the vehicles, with ``vehicle`` added; None if none."""
    found = [(v["t"], vid, v) for vid, v in per_vehicle.items() if isinstance(v, dict) and _num(v.get("t"))]
    if not found:
        return None
    t, vid, v = min(found, key=lambda x: (x[0], x[1]))
    return {**v, "vehicle": vid}


def _merge_nested(key: str, per_vehicle: dict[int, object]):
    """Merge one nested value (monitors, packets, counters) over the vehicles.

    ``holds``/``*_holds``: :func:`_all_hold`; ``first_violation``: the earliest; numbers named
    ``*min*``, ``worst*`` or ``*margin*``: the lowest; ``delay_p*``: the largest; ``window_s``: the
    common value; other numbers (counts, energies, seconds): summed; tables: key by key; anything
    else: the common value or None.
    """
    values = list(per_vehicle.values())
    if key == "first_violation":
        return _earliest_violation(per_vehicle)
    if key == "holds" or key.endswith("_holds"):
        return _all_hold(values)
    if all(isinstance(v, dict) for v in values):
        keys = list(dict.fromkeys(k for v in values for k in v))
        return {k: _merge_nested(k, {vid: v.get(k) for vid, v in per_vehicle.items()}) for k in keys}
    if all(_num(v) or v is None for v in values) and any(_num(v) for v in values):
        if "min" in key or key.startswith("worst") or "margin" in key:
            return _lowest(values)
        if key.startswith("delay_p"):
            return max(v for v in values if _num(v))
        if key == "window_s":
            return _same(values)
        return sum(v for v in values if _num(v))
    return _same(values)


def _worst_vehicle(per_vehicle: dict[int, dict]) -> int:
    """The vehicle whose verdict stands for the fleet's: the first unstable one, else the first not
    ``ok``, else the one with the largest final error (ties and missing errors: the first)."""
    ids = list(per_vehicle)
    for vid in ids:
        if not per_vehicle[vid].get("stable"):
            return vid
    for vid in ids:
        if not str(per_vehicle[vid].get("verdict", "")).startswith("ok"):
            return vid
    errs = [(per_vehicle[vid].get("final_error_m"), vid) for vid in ids]
    finite = [(e, vid) for e, vid in errs if _num(e)]
    return max(finite, key=lambda x: x[0])[1] if finite else ids[0]


def merge_fleet_summaries(
    per_vehicle: dict[int, dict], fleet: Fleet, *, wall_s: float | None = None, simulated_s: float | None = None
) -> dict:
    """The fleet's summary from every vehicle's own (either harness: ``wavehil sim`` and ``wavehil up``).

    Parameters
    ----------
    per_vehicle : dict of int to dict
        Vehicle id → that vehicle's summary (the keys of a one-vehicle run).
    fleet : Fleet
        The fleet flown (for the ``fleet`` section and the vehicles' order).
    wall_s, simulated_s : float, optional
        Wall-clock time of the whole fleet run and the fleet's time flown: ``realtime_factor`` is
        their ratio.  Not given: ``wall_s`` is the longest vehicle's, ``simulated_s`` the longest
        vehicle's flight.

    Returns
    -------
    dict
        One vehicle: its summary, unchanged, plus ``vehicles`` and ``fleet``.  Several: today's
        top-level keys with the fleet's meaning, then ``vehicles`` (id as a string → that
        vehicle's summary, unchanged) and ``fleet`` (:func:`fleet_dict`).  The rule of each key:

        * ``stable``: true only if every vehicle is stable.
        * ``verdict``: the common verdict if every vehicle has the same one, else the worst
          vehicle's (the first unstable, else the first not ``ok``) as ``"vehicle ID: <verdict>"``.
        * ``final_error_m``, ``max_error_m``, ``rms_error_m``, ``settling_time_s``: the worst
          vehicle's (largest); None if one vehicle's is None (non-finite, never settled).
          ``final_yaw_error_rad``: the one of largest magnitude (None as for the errors).
        * ``ledger_holds``: true only if every vehicle's ledgers hold.  ``lemma1_holds`` and
          ``monitors.*.holds`` / ``monitors.chain_holds``: false if one vehicle's fails, None if one
          vehicle's is not judged (wind), else true.
        * ``lemma1_margin``, ``lemma1_margin_min``, ``lemma1_window_increment_min``: the lowest.
        * counts and energies, summed over the vehicles: ``ledger.<dir>.sent/emitted``,
          ``packets.<dir>.*`` (but ``delay_p50_ms``/``delay_p99_ms``: the largest),
          ``rejected.*``, ``receiver_counts.*``, ``rotor_saturated_steps``, ``rotor_saturated_s``
          (vehicle-seconds) and the monitors' counters; the monitors' ``first_violation``: the
          earliest, with its ``vehicle``.
        * ``events``: every vehicle's, by time, each text prefixed ``vehicle ID:``.
        * ``controller``, ``receiver``, ``model``, ``epsilon``, ``period_s``, ``step_s``,
          ``duration_s``, ``air``, ``failsafe``: the common value (None if the vehicles differ).
        * ``seed``: the run's seed, the fleet's first vehicle's (the others derive theirs from it).
        * ``final_position_ned``: the first vehicle's, in its local frame.
        * ``simulated_s``, ``wall_s``, ``realtime_factor``: of the whole fleet run (see above).
    """
    if not per_vehicle:
        raise ValueError("a fleet summary needs at least one vehicle's summary")
    order = [vid for vid in fleet.ids if vid in per_vehicle] + [vid for vid in per_vehicle if vid not in fleet.ids]
    per = {vid: per_vehicle[vid] for vid in order}
    sums = list(per.values())
    first = sums[0]
    if len(per) == 1:  # one vehicle: its own summary, as a single-vehicle run has always written it
        alone = {k: v for k, v in first.items() if k not in ("vehicles", "fleet")}
        return alone | {"vehicles": {str(order[0]): first}, "fleet": fleet_dict(fleet)}

    def col(key):
        return [s.get(key) for s in sums]

    worst = _worst_vehicle(per)
    verdicts = col("verdict")
    verdict = (
        verdicts[0] if all(v == verdicts[0] for v in verdicts) else f"vehicle {worst}: {per[worst].get('verdict')}"
    )
    yaws = col("final_yaw_error_rad")
    yaw = None if any(y is None for y in yaws) else max(yaws, key=abs)
    simulated = simulated_s if simulated_s is not None else max((x for x in col("simulated_s") if _num(x)), default=0.0)
    wall = wall_s if wall_s is not None else max((x for x in col("wall_s") if _num(x)), default=0.0)
    events = sorted(
        (  # an event of `wavehil sim` is {t, text}; one of `wavehil up` is its text
            {"t": e.get("t"), "text": f"vehicle {vid}: {e.get('text')}"}
            if isinstance(e, dict)
            else {"t": None, "text": f"vehicle {vid}: {e}"}
            for vid, s in per.items()
            for e in s.get("events") or []
        ),
        key=lambda e: e["t"] if _num(e["t"]) else math.inf,
    )

    def nested(key):
        return _merge_nested(key, {vid: s.get(key) for vid, s in per.items()})

    out = {
        "duration_s": _same(col("duration_s")),
        "simulated_s": simulated,
        "controller": _same(col("controller")),
        "receiver": _same(col("receiver")),
        "model": _same(col("model")),
        "epsilon": _same(col("epsilon")),
        "period_s": _same(col("period_s")),
        "step_s": _same(col("step_s")),
        "seed": first.get("seed"),
        "stable": all(bool(s.get("stable")) for s in sums),
        "verdict": verdict,
        "final_error_m": _worst_max(col("final_error_m")),
        "max_error_m": _worst_max(col("max_error_m")),
        "rms_error_m": _worst_max(col("rms_error_m")),
        "final_yaw_error_rad": yaw,
        "settling_time_s": _worst_max(col("settling_time_s")),
        "final_position_ned": first.get("final_position_ned"),
        "ledger": nested("ledger"),
        "ledger_holds": all(s.get("ledger_holds") is True for s in sums),
        "lemma1_margin": _lowest(col("lemma1_margin")),
        "lemma1_margin_min": _lowest(col("lemma1_margin_min")),
        "lemma1_window_increment_min": _lowest(col("lemma1_window_increment_min")),
        "lemma1_holds": _all_hold(col("lemma1_holds")),
        "air": _same(col("air")),
        "rotor_saturated_steps": sum(x for x in col("rotor_saturated_steps") if _num(x)),
        "rotor_saturated_s": sum(x for x in col("rotor_saturated_s") if _num(x)),
        "monitors": nested("monitors"),
        "failsafe": _same(col("failsafe")),
        "packets": nested("packets"),
        "rejected": nested("rejected") or {},
        "receiver_counts": nested("receiver_counts"),
        "events": events,
        "realtime_factor": simulated / wall if wall and wall > 0 else None,
        "wall_s": wall,
    }
    extra = [k for k in first if k not in out and k not in ("vehicles", "fleet", "scenario")]
    for k in extra:  # a key this merge does not know (a newer summary): the common value
        out[k] = _same(col(k))
    out["vehicles"] = {str(vid): s for vid, s in per.items()}
    out["fleet"] = fleet_dict(fleet)
    return out


# --------------------------------------------------------------------------- running
@dataclass
class FleetResult:
    """A fleet run: ``summary`` (:func:`merge_fleet_summaries`), every vehicle's
    :class:`~wavehil.app.simulator.RunResult` by id, and the fleet."""

    summary: dict
    results: dict
    fleet: Fleet

    @property
    def first(self):
        """The fleet's first vehicle's RunResult (the one a single-vehicle command flies)."""
        return self.results[self.fleet.ids[0]]

    def write(self, out_dir) -> None:
        """``summary.json`` (the fleet's) and ``timeseries.csv`` (the first vehicle's, so ``wavehil
        report DIR`` reads the directory as today) in ``out_dir``, and every vehicle's own
        ``summary.json`` and ``timeseries.csv`` in ``out_dir/vehicles/<id>/``."""
        for vid, result in self.results.items():
            result.write(os.path.join(out_dir, VEHICLES_DIR, str(vid)))
        # the first vehicle's time series and the fleet's summary, written as a one-vehicle run writes its own
        dataclasses.replace(self.first, summary=self.summary).write(out_dir)


_progress_slots = None  # in a worker: the shared array of simulated seconds per vehicle


def _worker_init(slots) -> None:
    global _progress_slots
    _progress_slots = slots


def _fly(index: int, config):
    """Worker: fly one vehicle; its progress goes to slot ``index``."""
    from .simulator import Simulation

    def progress(t: float, total: float, factor: float) -> None:
        if _progress_slots is not None:
            _progress_slots[index] = t

    result = Simulation(config).run(progress)
    if _progress_slots is not None:
        _progress_slots[index] = result.summary["simulated_s"]
    return index, result


def _context():
    """``fork`` where there is one: the workers start with this process's loaded kernels in no time
    (``forkserver``/``spawn`` would load them again in every worker)."""
    import multiprocessing as mp

    return mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")


def default_jobs(count: int) -> int:
    """Worker processes for ``count`` vehicles: one per core, at most one per vehicle."""
    return max(1, min(count, os.cpu_count() or 1))


def run_fleet(
    configs: Sequence,
    fleet: Fleet | None = None,
    jobs: int | None = None,
    progress: Callable[[float, float, float], None] | None = None,
    built: Sequence | None = None,
) -> FleetResult:
    """Fly every configuration (one vehicle each) and merge the summaries.

    Parameters
    ----------
    configs : sequence of SimConfig
        One per vehicle, in the fleet's order (:func:`fleet_configs`); their ``vehicle_id`` must
        be the fleet's ids.
    fleet : Fleet, optional
        Default: a line of the configurations' vehicle ids at the default spacing.
    jobs : int, optional
        Worker processes (default :func:`default_jobs`); 1, or a single vehicle, runs in this
        process.
    progress : callable, optional
        ``progress(t, total, factor)`` as :meth:`Simulation.run` calls it, with ``t`` the mean
        simulated time over the vehicles and ``factor`` the fleet's speed so far.
    built : sequence of Simulation, optional
        The configurations' simulations already built (and not yet run), one per configuration: a
        run in this process flies them instead of building them again (worker processes build
        their own).

    Returns
    -------
    FleetResult
        ``summary["wall_s"]`` is the wall time from the first vehicle's start to the last's end
        (the workers' start included, loading the compiled loop before it excluded, as for one
        vehicle); ``summary["simulated_s"]`` the longest vehicle's flight.
    """
    from .simulator import Simulation  # here: the simulator loads the compiled loop

    configs = list(configs)
    if not configs:
        raise ValueError("a fleet run needs at least one vehicle")
    if fleet is None:
        fleet = Fleet(tuple(Member(c.vehicle_id, (0.0, DEFAULT_SPACING_M * k, 0.0)) for k, c in enumerate(configs)))
    if [c.vehicle_id for c in configs] != list(fleet.ids):
        raise ValueError(
            f"the configurations' vehicle ids {[c.vehicle_id for c in configs]} are not the fleet's {list(fleet.ids)}"
        )
    count = len(configs)
    jobs = default_jobs(count) if jobs is None else max(1, min(int(jobs), count))
    if built is not None and len(built) != count:
        raise ValueError(f"{len(built)} built simulations for {count} configurations")
    sims = list(built) if built is not None else [None] * count

    def simulation(k: int):
        return sims[k] if sims[k] is not None else Simulation(configs[k])

    results: dict[int, object] = {}
    if count == 1:  # exactly today's single-vehicle run
        results[configs[0].vehicle_id] = simulation(0).run(progress)
        wall = results[configs[0].vehicle_id].summary["wall_s"]
    elif jobs == 1:
        total = sum(c.duration_s for c in configs)
        done = 0.0
        wall0 = time.perf_counter()
        for k, c in enumerate(configs):

            def one(t, _total, _factor, done=done):
                if progress is not None:
                    now = max(time.perf_counter() - wall0, 1e-9)
                    mean = (done + t) / count
                    progress(mean, total / count, mean / now)

            result = simulation(k).run(one if progress is not None else None)
            done += result.summary["simulated_s"]
            results[c.vehicle_id] = result
        wall = time.perf_counter() - wall0
    else:
        # load the compiled loop here, before the workers fork from this process: one tick of the first vehicle
        Simulation(dataclasses.replace(configs[0], duration_s=configs[0].period_s)).run()
        results, wall = _run_pool(configs, jobs, progress)
    per_vehicle = {vid: r.summary for vid, r in results.items()}
    simulated = max(r.summary["simulated_s"] for r in results.values())
    summary = merge_fleet_summaries(per_vehicle, fleet, wall_s=wall, simulated_s=simulated)
    return FleetResult(summary, {vid: results[vid] for vid in fleet.ids}, fleet)


def _run_pool(configs: list, jobs: int, progress) -> tuple[dict, float]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from .errors import CliError

    ctx = _context()
    slots = ctx.Array("d", len(configs), lock=False)
    total = sum(c.duration_s for c in configs) / len(configs)
    results = {}
    wall0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init, initargs=(slots,)) as pool:
        pending = {pool.submit(_fly, i, c) for i, c in enumerate(configs)}
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    index, result = fut.result()
                except BrokenProcessPool:
                    raise CliError("a fleet worker process died (killed or out of memory); no summary") from None
                results[configs[index].vehicle_id] = result
            if progress is not None and pending:
                now = max(time.perf_counter() - wall0, 1e-9)
                mean = sum(slots) / len(configs)
                progress(mean, total, mean / now)
    wall = time.perf_counter() - wall0
    return results, wall


def progress_printer(stream, count: int):
    """The one progress line of a fleet run (``wavehil sim``'s, with the fleet's size)."""

    def show(t: float, total: float, factor: float) -> None:
        stream.write(
            f"\r[wavehil sim] {count} vehicles {t:7.1f}/{total:.1f} s  ({100 * t / total:5.1f} %)  {factor:6.0f}x real time"
        )
        stream.flush()

    return show
