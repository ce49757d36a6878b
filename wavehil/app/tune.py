"""``wavehil tune``: search ε and the lag gains for an impairment profile, in virtual time.

::

    wavehil tune --scenario scenarios/delay_500ms.toml --seeds 3 --budget 40 --out tuning.toml
    wavehil tune --delay-ms 250 --loss 0.1 --jobs 2
    wavehil tune --delay-ms 500 --dask tcp://HOST:PORT

What is searched
    The scattering gain ε of the wave transforms (ISIS-11-104 eqs. (16)/(17)) and the lag's
    K_P, K_I and ω_I (Sec. IX).  ε_b stays as configured: it is the lag's strict output passivity
    margin, the term the stability argument rests on, not a performance knob; making it small
    trades robustness for nothing the cost can see, so the tuner leaves it to the user.  Any
    positive ε, K_P, K_I, ω_I keeps the loop passive, so the search only trades performance; a
    candidate is still judged unstable from the runs, never assumed stable.

The profile and the steps
    Either the link flags of ``wavehil sim`` (``--delay-ms``, ``--loss``, ``--jitter-ms`` …, both
    directions or ``--up-…``/``--down-…``) with a step set — by default :data:`DEFAULT_STEPS`
    (1 m and 5 m diagonal moves with a yaw change, each its own run from hover at the origin, the
    step at 1 s, simulated until ``--settle-window`` seconds after the shaped reference arrives),
    or ``--step N,E,D,YAW`` (repeatable) — or ``--scenario FILE``: the scenario's own run, network
    schedule and setpoints, each change of setpoint one step measured until the next one.

Cost (lower is better; :func:`candidate_cost`)
    For every seed s and step k, with the figures of :func:`wavehil.app.metrics.step_metrics`::

        J_sk = ITAE_sk / max(size_k, 0.1 m) + w · max(0, overshoot_fraction_sk − 0.10)
        J    = mean over s and k of J_sk

    ITAE = ∫ (t − t_step)·|e| dt over the step's window [m·s²], so ITAE / size is in s²; the
    overshoot is measured along the step's direction, and only the part beyond 10 % of the step is
    penalised (``--overshoot-weight`` w, default 50: 10 % too much costs 5 s²).  A candidate is
    **infeasible** (cost ∞) if any run on any seed is not stable (the summary's ``stable`` is
    false), has not settled into 5 cm and 0.02 rad by the end of its window, or failed.

Search (deterministic for ``--seed``; :func:`search`)
    The runs' seeds are ``--seed``, ``--seed`` + 1, … (``--seeds N`` of them, default 3).  Each
    parameter moves on a log grid of 2^(1/16) steps within ×1/16 … ×16 of its default, values
    rounded to 3 significant digits.  First the defaults, then a coarse one-at-a-time grid (each
    parameter ×½ and ×2), then a compass (pattern) search from the best point: all 8 neighbours at
    the current step size (×√2 first), move to the best strictly better one, else halve the step;
    when the step falls below one grid step, seeded random perturbations of the best point use the
    rest of ``--budget`` (candidate evaluations; default 40).  Each round's candidates run together
    on the local pool (``--jobs``) or a Dask cluster (``--dask``, see :class:`wavehil.app.sweep.DaskCluster`),
    and the runs are deterministic, so the result does not depend on where or in which order they
    ran.  The defaults are always evaluated and are the result unless a candidate is strictly
    better, so the recommendation is never worse than the defaults on this cost.  Ctrl-C stops the
    search and reports the best so far.

Output
    The recommended flags (``--kp … --ki … --omega-i … --epsilon …``), both costs, the step
    metrics of the recommendation against the defaults, and a tuning file (``--out``, default
    ``tuning.toml``) that ``wavehil sim --tuning``, ``wavehil up --tuning`` and a scenario's
    top-level ``tuning = "file.toml"`` key accept (:func:`read_tuning`).

Tuning file (TOML)
    ``[gains]`` ``kp``, ``ki``, ``omega_i``, ``epsilon_b``; ``[run]`` ``epsilon`` — the key names
    of scenario files, every key optional; ``[tuned_for]`` what it was found for (profile, steps,
    seeds, cost …; informational, not applied).  Unknown keys and bad values are errors naming the
    file and the key (:class:`TuningError`).
"""

from __future__ import annotations

import argparse
import math
import os
import random
import sys
import time
from dataclasses import dataclass

from wavehil.shared.config import LoopConfig

from .errors import CliError
from .tuning import TuningError, apply_tuning, read_tuning, write_tuning

__all__ = [
    "DEFAULT_STEPS",
    "TUNED_FIELDS",
    "Candidate",
    "StepRun",
    "TuningError",
    "apply_tuning",
    "candidate_cost",
    "read_tuning",
    "register",
    "search",
    "step_cost",
    "write_tuning",
]

#: The LoopConfig fields the tuner searches, in the order of the printed flags.
TUNED_FIELDS = ("kp", "ki", "omega_i", "epsilon")
#: Overshoot along the step that costs nothing (fraction of the step).
FREE_OVERSHOOT = 0.10
#: Default weight of the overshoot beyond :data:`FREE_OVERSHOOT` [s² per unit fraction].
DEFAULT_OVERSHOOT_WEIGHT = 50.0
#: The least step size ITAE is divided by [m] (a pure yaw step has size 0).
SIZE_FLOOR_M = 0.1
#: The default step set: 1 m and 5 m diagonal moves (north, east, up) with a 1 rad yaw change.
DEFAULT_STEPS: tuple[tuple[float, float, float, float], ...] = tuple(
    (k, k, -k, 1.0) for k in (size / math.sqrt(3.0) for size in (1.0, 5.0))
)
#: When the default steps are given [s] and how long after the reference arrives they are flown.
STEP_AT_S = 1.0
DEFAULT_SETTLE_WINDOW_S = 15.0
DEFAULT_BUDGET = 40
DEFAULT_SEEDS = 3

GRID = 16  # grid steps per factor 2
MAX_STEPS = 4 * GRID  # ×16 either side of the default
FLAG_OF = {"kp": "--kp", "ki": "--ki", "omega_i": "--omega-i", "epsilon": "--epsilon"}


# --------------------------------------------------------------------------- cost
def step_cost(figures: dict, overshoot_weight: float = DEFAULT_OVERSHOOT_WEIGHT) -> float:
    """J of one run's step: ITAE / max(size, 0.1 m) + w · max(0, overshoot fraction − 0.10); ∞ if infeasible.

    ``figures``: ``stable`` (the run's summary), ``error`` (None unless the run failed) and the
    :class:`wavehil.app.metrics.StepMetrics` fields ``size_m``, ``itae``, ``overshoot_fraction``,
    ``settling_s`` (None: not settled).
    """
    if figures.get("error") or not figures.get("stable") or figures.get("settling_s") is None:
        return math.inf
    itae = float(figures["itae"])
    if not math.isfinite(itae):
        return math.inf
    excess = max(0.0, float(figures["overshoot_fraction"]) - FREE_OVERSHOOT)
    return itae / max(float(figures["size_m"]), SIZE_FLOOR_M) + overshoot_weight * excess


def candidate_cost(figures: list[dict], overshoot_weight: float = DEFAULT_OVERSHOOT_WEIGHT) -> float:
    """J of a candidate: the mean of :func:`step_cost` over its runs (every seed × step); ∞ if any is ∞.

    Summed in (seed, step) order, so the value does not depend on the order the runs finished in.
    """
    if not figures:
        return math.inf
    ordered = sorted(figures, key=lambda f: (f.get("seed", 0), f.get("step", 0)))
    costs = [step_cost(f, overshoot_weight) for f in ordered]
    if any(math.isinf(c) for c in costs):
        return math.inf
    return math.fsum(costs) / len(costs)


# --------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class StepRun:
    """One step measured in a run: from ``start`` to ``target`` (N, E, D [m], yaw [rad]) at ``step_s``,
    the shaped reference arriving at ``arrival_s``, measured until ``end_s`` (exclusive; ∞: the run's end)."""

    index: int
    start: tuple[float, float, float, float]
    target: tuple[float, float, float, float]
    step_s: float
    arrival_s: float
    end_s: float


def _arrival(loop: LoopConfig, start, target, step_s: float) -> float:
    import numpy as np

    from wavehil.groundstation.shaper import ShaperLimits, arrival_time

    if not loop.shaper:
        return step_s
    limits = ShaperLimits.of(loop)
    return step_s + arrival_time(limits, loop.period_s, np.asarray(start, dtype=float), target)


def steps_of(setpoints, start, loop: LoopConfig, first_index: int = 0) -> list[StepRun]:
    """The steps of a run's setpoint schedule: each change of setpoint, measured until the next one.

    Numbered from ``first_index``.
    """
    out: list[StepRun] = []
    here = tuple(float(x) for x in start)
    pts = sorted(setpoints, key=lambda p: p[0])
    for i, (t, target) in enumerate(pts):
        target = tuple(float(x) for x in target)
        if target == here:
            continue
        end = pts[i + 1][0] if i + 1 < len(pts) else math.inf
        out.append(
            StepRun(first_index + len(out), here, target, float(t), _arrival(loop, here, target, float(t)), float(end))
        )
        here = target
    return out


def _run_case(case):
    """Worker: one run → the figures of each of its steps (never raises: a failure is an ``error``)."""
    key, config, steps = case
    try:
        from .metrics import step_metrics
        from .simulator import COLUMNS, simulate

        result = simulate(config)
        col = {c: i for i, c in enumerate(COLUMNS)}
        rows = result.rows
        t = rows[:, col["t"]]
        out = []
        for st in steps:
            sel = t < st.end_s
            m = step_metrics(
                t[sel],
                rows[sel][:, [col["n"], col["e"], col["d"]]],
                rows[sel][:, col["yaw"]],
                st.start,
                st.target,
                st.step_s,
                st.arrival_s,
            )
            out.append(
                {
                    "seed": config.seed,
                    "step": st.index,
                    "target": list(st.target),
                    "stable": bool(result.summary["stable"]),
                    **m.as_dict(),
                }
            )
        return key, out, None
    except Exception as exc:  # noqa: BLE001 - the candidate becomes infeasible, the search goes on
        return key, [], f"{type(exc).__name__}: {exc}"


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the search, which stops them (no traceback from each worker)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Executor:
    """Runs cases on a local process pool (kept for the whole search) or a Dask cluster."""

    def __init__(self, jobs: int | None = None, dask: str | None = None, dask_timeout_s: float | None = None):
        self.jobs = max(1, int(jobs or os.cpu_count() or 1))
        self.dask = dask
        self.dask_timeout_s = dask_timeout_s
        self._pool = None
        self._client = None
        self.workers = self.jobs

    def __enter__(self):
        if self.dask:
            from .sweep import DASK_CONNECT_TIMEOUT_S, DaskCluster, DaskError

            cluster = DaskCluster(self.dask, timeout_s=self.dask_timeout_s or DASK_CONNECT_TIMEOUT_S)
            try:
                self._client = cluster.connect()
            except DaskError as exc:
                raise CliError(str(exc)) from None
            self.workers = cluster.workers
        elif self.jobs > 1:
            from .sweep import _context

            self._pool = _context().Pool(processes=self.jobs, initializer=_ignore_sigint)
        return self

    def __exit__(self, *exc):
        if self._pool is not None:  # every result was taken, or the search was interrupted: no run is wanted
            self._pool.terminate()
            self._pool.join()
        if self._client is not None:
            self._client.close()
        return False

    def run(self, cases):
        """Yield ``(key, figures, error)`` of every case, in completion order."""
        if self._client is not None:
            from distributed import as_completed

            futures = [self._client.submit(_run_case, c, pure=False, retries=2) for c in cases]
            for fut in as_completed(futures, loop=self._client.loop):
                try:
                    yield fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost run makes its candidate infeasible
                    yield cases[futures.index(fut)][0], [], f"{type(exc).__name__}: {exc}"
                fut.release()
        elif self._pool is not None:
            yield from self._pool.imap_unordered(_run_case, cases, chunksize=1)
        else:
            for c in cases:
                yield _run_case(c)


# --------------------------------------------------------------------------- search
@dataclass(frozen=True)
class Candidate:
    """A point of the search: grid offsets (units of 2^(1/16)) per tuned field, its values and cost."""

    offsets: tuple[int, ...]
    values: dict
    cost: float
    figures: tuple = ()
    errors: tuple = ()


@dataclass(frozen=True)
class Problem:
    """What a candidate is judged on: the base runs ``(SimConfig, steps)``, the seeds and the cost weight."""

    base_loop: LoopConfig
    runs: tuple
    seeds: tuple[int, ...]
    overshoot_weight: float = DEFAULT_OVERSHOOT_WEIGHT

    def defaults(self) -> dict[str, float]:
        loop = self.base_loop
        return {"kp": loop.kp, "ki": loop.ki, "omega_i": loop.omega_i, "epsilon": loop.scattering_gain}

    def values(self, offsets: tuple[int, ...]) -> dict[str, float]:
        base = self.defaults()
        out = {}
        for name, k in zip(TUNED_FIELDS, offsets, strict=True):
            out[name] = base[name] if k == 0 else float(f"{base[name] * 2.0 ** (k / GRID):.3g}")
        return out

    def cases(self, key, values: dict[str, float]):
        import dataclasses

        # the defaults fly the base loop itself (its ε, or K_P + K_I when unset: the same value as in ``values``)
        loop = self.base_loop if values == self.defaults() else self.base_loop.replace(**values)
        for config, steps in self.runs:
            for seed in self.seeds:
                yield (key, dataclasses.replace(config, loop=loop, seed=seed), steps)


def _evaluate(problem: Problem, executor: _Executor, batch: list[tuple[int, ...]], progress) -> list[Candidate]:
    cases = []
    values = {}
    for offsets in batch:
        values[offsets] = problem.values(offsets)
        cases.extend(problem.cases(offsets, values[offsets]))
    figures: dict = {o: [] for o in batch}
    errors: dict = {o: [] for o in batch}
    for done, (key, figs, error) in enumerate(executor.run(cases), 1):
        figures[key].extend(figs)
        if error:
            errors[key].append(error)
        if progress:
            progress(done, len(cases))
    out = []
    for o in batch:
        cost = math.inf if errors[o] else candidate_cost(figures[o], problem.overshoot_weight)
        figs = tuple(sorted(figures[o], key=lambda f: (f["step"], f["seed"])))
        out.append(Candidate(o, values[o], cost, figs, tuple(errors[o])))
    return out


@dataclass
class SearchResult:
    best: Candidate
    defaults: Candidate
    evaluated: list
    interrupted: bool = False


def _clip(offsets) -> tuple[int, ...]:
    return tuple(max(-MAX_STEPS, min(MAX_STEPS, k)) for k in offsets)


def search(
    problem: Problem,
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    executor: _Executor | None = None,
    report=None,
) -> SearchResult:
    """Search ε, K_P, K_I, ω_I for ``problem`` (see the module docstring); deterministic for ``seed``.

    ``budget`` counts candidate evaluations, the defaults included (at least 1).  ``report(text)``
    gets a progress line per round and ``report(done, total)`` … (see :func:`_evaluate`).
    KeyboardInterrupt ends the search with the best candidate so far (``interrupted`` set).
    """
    rng = random.Random(seed)
    executor = executor or _Executor(1)
    dim = len(TUNED_FIELDS)
    zero = (0,) * dim
    seen: dict[tuple[int, ...], Candidate] = {}
    order: list[Candidate] = []
    state = {"best": None}
    say = report or (lambda *a: None)

    def run(batch) -> list[Candidate]:
        fresh = []
        for o in batch:
            o = _clip(o)
            if o not in seen and o not in fresh:
                fresh.append(o)
        fresh = fresh[: max(0, budget - len(order))]
        if not fresh:
            return []
        got = _evaluate(problem, executor, fresh, lambda d, n: say(d, n))
        for c in got:
            seen[c.offsets] = c
            order.append(c)
            best = state["best"]
            if best is None or c.cost < best.cost:  # strictly better: ties keep the earlier (the defaults first)
                state["best"] = c
        b = state["best"]
        say(
            f"{len(order)}/{budget} candidates, best cost {b.cost:.4g} at "
            + " ".join(f"{FLAG_OF[n]} {b.values[n]:g}" for n in TUNED_FIELDS)
        )
        return got

    interrupted = False
    try:
        run([zero])
        coarse = []
        for i in range(dim):
            for sign in (-1, 1):
                o = [0] * dim
                o[i] = sign * GRID
                coarse.append(tuple(o))
        run(coarse)
        step = GRID // 2
        while len(order) < budget and step >= 1:
            centre = state["best"].offsets
            polls = []
            for i in range(dim):
                for sign in (-1, 1):
                    o = list(centre)
                    o[i] += sign * step
                    polls.append(tuple(o))
            rng.shuffle(polls)
            before = state["best"]
            run(polls)
            if state["best"] is before:
                step //= 2
        while len(order) < budget:
            centre = state["best"].offsets
            batch = []
            for _ in range(max(1, executor.workers)):
                batch.append(tuple(k + rng.randint(-GRID // 2, GRID // 2) for k in centre))
            if not run(batch):
                # every perturbation already seen: widen a little, or stop when none is new
                batch = [tuple(k + rng.randint(-GRID, GRID) for k in centre) for _ in range(4 * dim)]
                if not run(batch):
                    break
    except KeyboardInterrupt:
        interrupted = True
    if not order:
        raise KeyboardInterrupt  # not even the defaults were evaluated: nothing to report
    return SearchResult(state["best"], seen[zero], order, interrupted)


# --------------------------------------------------------------------------- command line
def _step(text: str):
    from .flags import _float

    parts = text.split(",")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"a step is N,E,D,YAW (m, m, m, rad), got {text!r}")
    try:
        return tuple(_float(p) for p in parts)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"step {text!r}: {exc}") from None


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return value


def register(sub) -> None:
    from .flags import _nonneg, _positive, _seed, add_link_flags

    p = sub.add_parser(
        "tune",
        help="search ε and the lag gains for an impairment profile; prints flags, writes a tuning file",
        description="Search the scattering gain ε and the lag gains K_P, K_I, ω_I for an impairment profile, "
        "in virtual time over several seeds; print the recommended flags and write a tuning file.",
        epilog="Cost: mean over seeds and steps of ITAE / max(step, 0.1 m) + w · max(0, overshoot − 10 %); "
        "a candidate unstable or unsettled on any seed is infeasible.  See the module docstring of "
        "wavehil.app.tune for the search.",
    )
    g = p.add_argument_group("what to tune for")
    g.add_argument("--scenario", metavar="FILE", default=None, help="a scenario file: its run, network and setpoints")
    g.add_argument(
        "--step",
        type=_step,
        action="append",
        default=[],
        metavar="N,E,D,YAW",
        help="a step from hover at the origin (repeatable; default 1 m and 5 m diagonals with a 1 rad yaw change)",
    )
    g.add_argument(
        "--settle-window",
        type=_positive,
        default=None,
        metavar="S",
        help=f"seconds flown after the shaped reference arrives (default {DEFAULT_SETTLE_WINDOW_S:g})",
    )
    g.add_argument("--duration", type=_positive, default=None, metavar="S", help="with --scenario: its run length [s]")
    add_link_flags(p)
    s = p.add_argument_group("search")
    s.add_argument("--seeds", type=_count, default=DEFAULT_SEEDS, metavar="N", help="seeds per candidate (default 3)")
    s.add_argument(
        "--seed",
        type=_seed,
        default=None,
        help="search seed; the runs use SEED … SEED+N-1 (default 0, or the scenario's)",
    )
    s.add_argument(
        "--budget", type=_count, default=DEFAULT_BUDGET, metavar="N", help="candidate evaluations (default 40)"
    )
    s.add_argument(
        "--overshoot-weight",
        type=_nonneg,
        default=DEFAULT_OVERSHOOT_WEIGHT,
        metavar="W",
        help=f"cost per unit of overshoot beyond 10 %% of the step [s²] (default {DEFAULT_OVERSHOOT_WEIGHT:g})",
    )
    o = p.add_argument_group("execution and output")
    o.add_argument("--jobs", type=_count, default=None, metavar="N", help="local worker processes (default all cores)")
    o.add_argument("--dask", default=None, metavar="tcp://HOST:PORT", help="run on an existing Dask cluster")
    o.add_argument("--dask-timeout", type=_positive, default=None, metavar="S", help="seconds to reach the cluster")
    o.add_argument("--out", default="tuning.toml", metavar="FILE", help="tuning file to write (default tuning.toml)")
    o.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_tune)


_SCENARIO_EXCLUDES = ("delay_ms", "jitter_ms", "loss", "loss_corr", "duplicate", "corrupt")


def build_problem(args) -> tuple[Problem, str, str]:
    """The problem of parsed ``wavehil tune`` flags, a description of its profile and of its steps."""
    import dataclasses

    from .flags import link_profiles
    from .simulator import SimConfig

    seeds_n = args.seeds
    if args.scenario:
        given = [
            "--" + d.replace("_", "-")
            for d in _SCENARIO_EXCLUDES
            for name in (d, f"up_{d}", f"down_{d}")
            if getattr(args, name, None) is not None
        ]
        given += [
            f for f, v in (("--step", args.step), ("--blackout", args.blackout), ("--reorder", args.reorder)) if v
        ]
        given += ["--jitter-dist"] if args.jitter_dist else []
        given += ["--settle-window"] if args.settle_window is not None else []
        if given:
            raise CliError(
                f"--scenario sets the network and the steps; {', '.join(sorted(set(given)))} cannot be combined with it"
            )
        from .scenario import ScenarioError, load_scenario

        try:
            scenario = load_scenario(args.scenario)
        except ScenarioError as exc:
            raise CliError(str(exc)) from None
        config = scenario.sim_config
        if args.duration is not None:
            config = dataclasses.replace(config, duration_s=args.duration)
        steps = tuple(steps_of(config.setpoints, config.start, config.loop))
        if not steps:
            raise CliError(f"{args.scenario}: the scenario has no setpoint change to tune a step response on")
        first = config.seed if args.seed is None else args.seed
        problem = Problem(config.loop, ((config, steps),), tuple(range(first, first + seeds_n)), args.overshoot_weight)
        profile = f"scenario {scenario.name} ({args.scenario})"
        described = "; ".join(",".join(f"{x:g}" for x in (round(v, 3) for v in s.target)) for s in steps)
        return problem, profile, described
    if args.duration is not None:
        raise CliError("--duration goes with --scenario; the default steps run --settle-window after arrival")
    up, down = link_profiles(args)
    loop = LoopConfig()
    window = args.settle_window if args.settle_window is not None else DEFAULT_SETTLE_WINDOW_S
    targets = [tuple(s) for s in args.step] or list(DEFAULT_STEPS)
    runs = []
    for number, target in enumerate(targets):
        st = steps_of(((STEP_AT_S, target),), (0.0, 0.0, 0.0, 0.0), loop, first_index=number)
        if not st:
            raise CliError(f"--step {','.join(f'{x:g}' for x in target)} is the start itself: nothing to step")
        try:
            cfg = SimConfig(
                duration_s=st[0].arrival_s + window, setpoints=((STEP_AT_S, target),), loop=loop, up=up, down=down
            )
        except ValueError as exc:
            raise CliError(str(exc)) from None
        runs.append((cfg, tuple(st)))
    first = args.seed or 0
    problem = Problem(loop, tuple(runs), tuple(range(first, first + seeds_n)), args.overshoot_weight)
    profile = "up " + _link_text(up) + ", down " + _link_text(down)
    described = "; ".join(",".join(f"{x:g}" for x in (round(v, 3) for v in t)) for t in targets)
    return problem, profile, described


def _link_text(link) -> str:
    parts = [f"delay {link.delay_ms:g} ms"]
    if link.jitter_ms:
        parts.append(f"jitter {link.jitter_ms:g} ms {link.jitter_dist}")
    if link.loss:
        parts.append(f"loss {link.loss:g}" + (f" corr {link.loss_corr:g}" if link.loss_corr else ""))
    for name in ("duplicate", "corrupt"):
        if getattr(link, name):
            parts.append(f"{name} {getattr(link, name):g}")
    if link.blackouts:
        parts.append(f"{len(link.blackouts)} blackout(s)")
    return " ".join(parts)


def _fmt_cost(c: float) -> str:
    return "infeasible" if math.isinf(c) else f"{c:.4g}"


def metrics_table(result: SearchResult) -> list[str]:
    """Per step: worst overshoot and settling over the seeds, mean RMS and ITAE, defaults vs recommendation."""
    head = f"{'step N,E,D,yaw':24s} {'tuning':12s} {'overshoot':>16s} {'settling':>9s} {'RMS':>8s} {'ITAE':>8s}"
    lines = [head, "-" * len(head)]
    by_step: dict[int, dict[str, list]] = {}
    for label, cand in (("defaults", result.defaults), ("recommended", result.best)):
        for f in cand.figures:
            by_step.setdefault(f["step"], {}).setdefault(label, []).append(f)
    for k in sorted(by_step):
        for label in ("defaults", "recommended"):
            figs = by_step[k].get(label, [])
            if not figs:
                continue
            name = ",".join(f"{x:g}" for x in (round(v, 2) for v in figs[0].get("target", ()))) or f"#{k}"
            over = max(figs, key=lambda f: f["overshoot_fraction"])
            settle = [f["settling_s"] for f in figs]
            settle_txt = "never" if any(s is None for s in settle) else f"{max(settle):+.2f} s"
            rms = math.fsum(f["rms_m"] for f in figs) / len(figs)
            itae = math.fsum(f["itae"] for f in figs) / len(figs)
            over_txt = f"{over['overshoot_m']:.3f} m {100 * over['overshoot_fraction']:5.1f} %"
            lines.append(f"{name:24s} {label:12s} {over_txt:>16s} {settle_txt:>9s} {rms:7.3f}m {itae:8.3f}")
    return lines


def cmd_tune(args) -> int:
    if args.dask and args.jobs is not None:
        raise CliError("--jobs sets the local pool; with --dask the cluster's workers run the search")
    problem, profile, described = build_problem(args)
    quiet = args.quiet
    err = sys.stderr
    tty = bool(getattr(err, "isatty", lambda: False)())

    def report(*a):
        if quiet:
            return
        if len(a) == 2:  # runs done within a round
            if tty:
                err.write(f"\r[wavehil tune]   round: {a[0]}/{a[1]} runs")
                err.flush()
            return
        err.write(("\r" if tty else "") + f"[wavehil tune] {a[0]}\n")
        err.flush()

    if not quiet and not args.dask:
        from .warmup import announce_compile

        announce_compile(err, "wavehil tune")
    t0 = time.perf_counter()
    executor = _Executor(args.jobs, args.dask, args.dask_timeout)
    try:
        with executor:
            result = search(problem, args.budget, args.seed or 0, executor, report)
    except KeyboardInterrupt:
        print("wavehil tune: interrupted before the defaults were evaluated", file=err)
        return 130
    wall = time.perf_counter() - t0
    best, dflt = result.best, result.defaults
    flags = " ".join(f"{FLAG_OF[n]} {best.values[n]:g}" for n in TUNED_FIELDS)
    n_steps = sum(len(steps) for _, steps in problem.runs)
    print(
        f"wavehil tune: {profile}; {len(result.evaluated)} candidates × {n_steps} step(s) × "
        f"{len(problem.seeds)} seed(s) ({', '.join(map(str, problem.seeds))}) in {wall:.1f} s"
        + (" — interrupted, best so far" if result.interrupted else "")
    )
    change = ""
    if math.isfinite(dflt.cost) and dflt.cost > 0 and math.isfinite(best.cost):
        change = f"  ({100 * (best.cost - dflt.cost) / dflt.cost:+.1f} %)"
    print(f"cost         defaults {_fmt_cost(dflt.cost)}   recommended {_fmt_cost(best.cost)}{change}")
    print(f"recommended  {flags}" + ("   (the defaults: no candidate was better)" if best is dflt else ""))
    for e in sorted({e for c in (best, dflt) for e in c.errors}):
        print(f"  run failed: {e}")
    print()
    for line in metrics_table(result):
        print(line)
    tuned_for = {
        "profile": profile,
        "steps": described,
        "seeds": list(problem.seeds),
        "search_seed": int(args.seed or 0),
        "budget": int(args.budget),
        "evaluations": len(result.evaluated),
        "cost": float(best.cost),
        "default_cost": float(dflt.cost),
        "overshoot_weight": float(problem.overshoot_weight),
        "interrupted": bool(result.interrupted),
    }
    try:
        write_tuning(args.out, dict(best.values), tuned_for)
    except OSError as exc:
        raise CliError(f"cannot write --out {args.out!r}: {exc.strerror or exc}") from None
    print(f"\ntuning file  {args.out}   (wavehil sim --tuning {args.out} …)")
    return 130 if result.interrupted else 0


def main(argv=None) -> int:
    """``python -m wavehil.app.tune …`` (same as ``wavehil tune …``)."""
    parser = argparse.ArgumentParser(prog="wavehil")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["tune", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
