"""``wavehil sweep``: run an impairment grid in parallel and map where each loop stays stable.

Grid flags take comma lists; the grid is their Cartesian product::

    wavehil sweep --delay-ms 0,250,500 --loss 0,0.2 --jitter-ms 0,50 \\
                  --controller passive,naive --receiver budget,zero --duration 30 --out DIR

Every point is one virtual-time run (:func:`wavehil.app.simulator.simulate`) with the same
impairment in both directions (``LinkProfile(delay_ms, jitter_ms, loss, …)`` up and down).

The naive controller
    ignores ``--receiver``: the ordinary networked PI holds whatever arrived last
    (``hold_last``).  It is therefore run **once** per (delay, loss, jitter, seed) and recorded
    with ``receiver = hold_last``, not once per receiver value.

Setpoints
    as ``wavehil sim --setpoint``; with none given the sweep uses the standard step
    ``1:1,0.5,-1,0.3`` (a hover at the origin has no excitation and would hide instability).

Parallelism
    ``--jobs N`` worker processes (default ``os.cpu_count()``) from a ``forkserver``
    multiprocessing context (``spawn`` where forkserver is unavailable) whose server preloads
    :mod:`wavehil.app.simulator` once, so each worker starts with the compiled (numba-cached) plant
    already imported.  ``--jobs 1`` runs in this process.  Progress goes to stderr as plain
    text (a ``\\r`` bar on a terminal, a line per 10 % otherwise).

On a Dask cluster
    ``--dask tcp://HOST:PORT`` sends every run to an existing Dask distributed cluster instead
    (:class:`DaskCluster`; the ``dask`` extra, imported only then).  The local pool and the
    cluster take the same ``(point, config)`` items and run the same pure :func:`_work`, so the
    rows are identical but for ``wall_s`` and ``realtime_factor``.  Runs on a worker that dies
    are rescheduled by the scheduler; the summary and ``sweep.json`` list them.  On the local pool
    a worker that dies (killed, out of memory) costs only the runs it was running: they run again
    (:class:`LocalPool`), and a run that kills every worker it meets gets an error row.

Scenario sweeps
    ``--scenario FILE --seed LIST`` sweeps a scenario file's run over seeds (and ``--controller``
    / ``--receiver`` if given) instead of the grid (:func:`scenario_items`).

Outputs in ``--out DIR``
    ``results.csv`` (one row per run: the grid values and the summary fields, see
    :data:`RESULT_COLUMNS`), ``sweep.json`` (the grid and fixed parameters), and PNG plots:
    ``stability.png`` (delay × loss, a marker per point: stable / unstable / mixed over seeds,
    one panel per controller/receiver and jitter value), ``tracking.png`` (RMS error and settling
    time against delay, a line per controller × loss) and ``error_final.png`` /
    ``error_rms.png`` (heat maps of the median error over seeds of the stable runs; cells where
    no run was stable are grey and marked ✗).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import multiprocessing as mp
import os
import sys
import time
import uuid
from dataclasses import dataclass

import numpy as np

from wavehil.netem.model import LinkProfile
from wavehil.shared.config import LoopConfig
from wavehil.shared.options import ControllerKind, ModelVariant, choices

from .flags import JITTER_DISTS, RECEIVERS, CliError, _nonneg, _positive, _probability, _setpoint
from .scenario import ScenarioError, load_scenario

__all__ = [
    "SweepPoint",
    "RESULT_COLUMNS",
    "build_grid",
    "scenario_items",
    "LocalPool",
    "DaskCluster",
    "DaskError",
    "run_sweep",
    "write_results",
    "plot_sweep",
    "register",
    "main",
]

DEFAULT_SETPOINT = (1.0, (1.0, 0.5, -1.0, 0.3))

GRID_COLUMNS = ["run", "controller", "receiver", "delay_ms", "loss", "jitter_ms", "seed", "duration_s"]
SUMMARY_COLUMNS = [
    "stable",
    "verdict",
    "final_error_m",
    "rms_error_m",
    "max_error_m",
    "final_yaw_error_rad",
    "settling_time_s",
    "ledger_holds",
    "lemma1_margin",
    "up_dropped",
    "down_dropped",
    "rejected",
    "simulated_s",
    "realtime_factor",
    "wall_s",
]
#: Columns of ``results.csv``.
RESULT_COLUMNS = GRID_COLUMNS + SUMMARY_COLUMNS


@dataclass(frozen=True)
class SweepPoint:
    """One grid point (``receiver`` is ``hold_last`` for the naive controller; ``delay_ms``, ``loss`` and
    ``jitter_ms`` are ``None`` in a scenario sweep, whose network is the scenario's)."""

    run: int
    controller: str
    receiver: str
    delay_ms: float
    loss: float
    jitter_ms: float
    seed: int


def _unique(items):
    out = []
    for x in items:
        if x not in out:
            out.append(x)
    return out


def build_grid(delays_ms, losses, jitters_ms, controllers, receivers, seeds=(0,)) -> list[SweepPoint]:
    """The Cartesian grid, naive runs once per network point (receiver ``hold_last``)."""
    points = []
    for controller in _unique(controllers):
        recs = _unique(receivers) if controller == "passive" else ["hold_last"]
        for receiver in recs:
            for jitter in _unique(jitters_ms):
                for delay in _unique(delays_ms):
                    for loss in _unique(losses):
                        for seed in _unique(seeds):
                            points.append(
                                SweepPoint(
                                    len(points),
                                    controller,
                                    receiver,
                                    float(delay),
                                    float(loss),
                                    float(jitter),
                                    int(seed),
                                )
                            )
    return points


def point_config(
    point: SweepPoint,
    duration_s: float,
    setpoints,
    reorder: bool = False,
    jitter_dist: str = "uniform",
    model: str = "exact",
):
    """The SimConfig of a grid point (raises ValueError for bad values)."""
    from .simulator import SimConfig  # here, not at import: the simulator loads the compiled loop (numba)

    link = LinkProfile(
        delay_ms=point.delay_ms, jitter_ms=point.jitter_ms, loss=point.loss, reorder=reorder, jitter_dist=jitter_dist
    )
    receiver = point.receiver if point.controller == "passive" else "budget"  # ignored by the naive loop
    loop = LoopConfig(controller=point.controller, receiver=receiver, model=model)
    return SimConfig(duration_s=duration_s, setpoints=tuple(setpoints), loop=loop, up=link, down=link, seed=point.seed)


def scenario_items(scenario, seeds, controllers=None, receivers=None) -> list:
    """``[(SweepPoint, SimConfig), …]`` of a scenario swept over seeds (and, if given, controllers and
    receivers); everything else is the scenario's own ``SimConfig``, network schedule included.

    The points' ``delay_ms``/``loss``/``jitter_ms`` are ``None`` (blank in ``results.csv``): the
    scenario's network is a profile per direction over time, not one grid value.
    """
    base = scenario.sim_config
    controllers = _unique(controllers or [base.loop.controller.value])
    receivers = _unique(receivers or [base.loop.receiver.value])
    items = []
    for controller in controllers:
        for receiver in receivers if controller == "passive" else ["hold_last"]:
            for seed in _unique(seeds):
                loop = base.loop.replace(
                    controller=controller, receiver=receiver if controller == "passive" else base.loop.receiver
                )
                pt = SweepPoint(len(items), controller, receiver, None, None, None, int(seed))  # type: ignore[arg-type]
                items.append((pt, dataclasses.replace(base, loop=loop, seed=int(seed))))
    return items


def _row(point: SweepPoint, config, summary: dict | None, error: str | None = None) -> dict:
    row = {
        "run": point.run,
        "controller": point.controller,
        "receiver": point.receiver,
        "delay_ms": point.delay_ms,
        "loss": point.loss,
        "jitter_ms": point.jitter_ms,
        "seed": point.seed,
        "duration_s": config.duration_s,
    }
    if summary is None:
        row.update({k: None for k in SUMMARY_COLUMNS})
        row["verdict"] = f"error: {error}"
        return row
    for k in (
        "stable",
        "verdict",
        "final_error_m",
        "rms_error_m",
        "max_error_m",
        "final_yaw_error_rad",
        "settling_time_s",
        "lemma1_margin",
        "simulated_s",
        "realtime_factor",
        "wall_s",
    ):
        row[k] = summary.get(k)
    row["ledger_holds"] = summary.get("ledger_holds")
    row["up_dropped"] = summary["packets"]["up"]["dropped"]
    row["down_dropped"] = summary["packets"]["down"]["dropped"]
    row["rejected"] = int(sum(summary.get("rejected", {}).values()))
    return row


def _work(item):
    """Worker: run one point; never raises (an exception becomes an ``error:`` verdict)."""
    point, config = item
    try:
        from .simulator import simulate

        return _row(point, config, simulate(config).summary)
    except Exception as exc:  # noqa: BLE001 - reported in results.csv, the sweep goes on
        return _row(point, config, None, f"{type(exc).__name__}: {exc}")


class _Progress:
    def __init__(self, total: int, stream, enabled: bool):
        self.total = total
        self.stream = stream
        self.enabled = enabled and total > 0
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.next_line = 0.1

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        frac = done / self.total
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        width = 30
        bar = "#" * int(width * frac) + "." * (width - int(width * frac))
        text = (
            f"[wavehil sweep] [{bar}] {done}/{self.total} runs {100 * frac:5.1f} %  "
            f"{elapsed:5.0f} s elapsed  eta {eta:4.0f} s"
        )
        if self.tty:
            self.stream.write("\r" + text)
            if done == self.total:
                self.stream.write("\n")
        elif frac + 1e-12 >= self.next_line or done == self.total:
            self.stream.write(text + "\n")
            while self.next_line <= frac + 1e-12:
                self.next_line += 0.1
        self.stream.flush()


def _context():
    methods = mp.get_all_start_methods()
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["wavehil.app.simulator"])
        return ctx
    return mp.get_context("spawn")


#: Times a run is tried again on the local pool after the worker running it died (killed, out of
#: memory): then its row says so and the sweep goes on.
LOCAL_RETRIES = 2

_started = None  # in a pool worker: the shared array where it marks the run it starts (_pool_init)


def _pool_init(started) -> None:
    global _started
    _started = started


def _tracked(work, index: int, item):
    """Pool worker: mark run ``index`` as started (so a dead worker's run is known), then work."""
    if _started is not None:
        _started[index] = 1
    return index, work(item)


class LocalPool:
    """The local executor: ``jobs`` worker processes (see the module docstring); 1 runs in this process.

    A worker that dies mid-run (killed, out of memory) breaks the pool, and the pool ends the
    other workers' runs with it.  The runs that were running then (each worker marks the run it
    starts in shared memory) are *suspects*; they run again one at a time in a pool of their own,
    so the run that kills its worker is told apart from those that happened to run beside it, and
    the runs still queued go on in a fresh pool.  A run whose worker dies on its own more than
    :data:`LOCAL_RETRIES` times gets an ``error: worker died`` row; the sweep never hangs on it.
    Runs that ran again are listed in :attr:`retried` (run numbers).  ``work`` replaces
    :func:`_work` (tests).
    """

    def __init__(self, jobs: int | None = None, work=None):
        self.jobs = max(1, int(jobs or os.cpu_count() or 1))
        self.retried: list[int] = []
        self.workers = self.jobs
        self.work = work if work is not None else _work

    def describe(self) -> dict:
        return {"executor": "local", "jobs": self.jobs, "retried_runs": self.retried}

    def rows(self, items):
        """Yield the row of every item, in completion order."""
        if self.jobs == 1 or len(items) <= 1:
            for item in items:
                yield self.work(item)
            return
        ctx = _context()
        pending = dict(enumerate(items))
        suspects: list[int] = []  # ran beside a worker that died: run alone next
        deaths = dict.fromkeys(pending, 0)
        while pending:
            alone = bool(suspects)
            batch = suspects[:1] if alone else list(pending)
            started = ctx.Array("b", len(items), lock=False)
            lost = []
            for index, row in self._run_batch(ctx, batch, pending, started, 1 if alone else self.jobs):
                if row is None:
                    lost.append(index)
                    continue
                del pending[index]
                if index in suspects:
                    suspects.remove(index)
                yield row
            for index in lost:
                if not started[index]:
                    continue  # still queued when the pool broke: not a suspect
                if index not in suspects:
                    suspects.append(index)
                run = pending[index][0].run
                if run not in self.retried:
                    self.retried.append(run)
                if alone:  # it killed its own worker
                    deaths[index] += 1
                    if deaths[index] > LOCAL_RETRIES:
                        suspects.remove(index)
                        point, config = pending.pop(index)
                        yield _row(point, config, None, f"worker died {deaths[index]} times running this run")
        self.retried.sort()

    def _run_batch(self, ctx, batch, pending, started, jobs):
        """Run ``batch`` (indices into ``pending``) on a fresh pool; yield (index, row) as runs finish,
        (index, None) for a run the broken pool lost."""
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        with ProcessPoolExecutor(
            max_workers=min(jobs, len(batch)), mp_context=ctx, initializer=_pool_init, initargs=(started,)
        ) as pool:
            futures = {pool.submit(_tracked, self.work, i, pending[i]): i for i in batch}
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    yield futures[fut], None


#: Seconds ``--dask`` waits to reach the scheduler and for its first worker.
DASK_CONNECT_TIMEOUT_S = 10.0
#: Resubmissions of a run whose task *raised* on a worker (``_work`` itself never raises, so this
#: covers failures around it, e.g. unpickling on a broken worker).  A worker that *dies* mid-run is
#: handled by the scheduler: it reschedules the run elsewhere, up to its ``allowed-failures``
#: (default 3) deaths per run, after which the run fails for good with ``KilledWorker``.
DASK_RETRIES = 2


class DaskError(Exception):
    """``--dask`` cannot be used: dask missing, scheduler unreachable or without workers."""


class DaskCluster:
    """An existing Dask distributed cluster as executor (``wavehil sweep --dask tcp://HOST:PORT``).

    Every item becomes one task running the same :func:`_work` on a worker (which must have
    wavehil installed).  Runs rescheduled after a lost worker are listed in :attr:`retried`
    (run indices), from the scheduler's ``remove-worker`` events.  dask is imported here only.
    """

    def __init__(self, address: str, timeout_s: float = DASK_CONNECT_TIMEOUT_S, retries: int = DASK_RETRIES):
        self.address = address
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.retried: list[int] = []
        self.workers = 0
        self._client = None

    def describe(self) -> dict:
        return {
            "executor": "dask",
            "address": self.address,
            "workers": self.workers,
            "retries": self.retries,
            "retried_runs": self.retried,
        }

    def connect(self):
        """Reach the scheduler and wait for a worker (raises :class:`DaskError`); return the client."""
        if self._client is not None:
            return self._client
        try:
            from distributed import Client
        except ImportError:
            raise DaskError("--dask needs dask distributed: pip install 'wavehil[dask]'") from None
        from distributed.comm.addressing import parse_address, parse_host_port

        try:  # a malformed address is told before a Client exists (a half-made one complains when collected)
            parse_host_port(parse_address(self.address, strict=True)[1])
        except ValueError as exc:
            raise DaskError(
                f"--dask expects a scheduler address like tcp://HOST:PORT, got {self.address!r} ({exc})"
            ) from None
        try:
            client = Client(self.address, timeout=self.timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise DaskError(
                f"cannot reach the Dask scheduler at {self.address} within {self.timeout_s:g} s: "
                f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            ) from None
        try:
            client.wait_for_workers(1, timeout=self.timeout_s)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise DaskError(f"the Dask scheduler at {self.address} has no worker after {self.timeout_s:g} s") from exc
        try:
            self.workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
        except TypeError:  # older distributed: no n_workers argument
            self.workers = len(client.scheduler_info().get("workers", {}))
        self._client = client
        return client

    def rows(self, items):
        """Yield the row of every item, in completion order (a run that failed for good: an error row)."""
        from distributed import as_completed

        client = self.connect()
        tag = uuid.uuid4().hex[:12]
        keys = {}
        try:
            futures = []
            for point, config in items:
                key = f"wavehil-sweep-{tag}-run{point.run}"
                keys[key] = point.run
                futures.append(client.submit(_work, (point, config), key=key, pure=False, retries=self.retries))
            by_key = {f.key: item for f, item in zip(futures, items, strict=True)}
            for fut in as_completed(futures, loop=client.loop):
                point, config = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost scheduler: the run's error row
                    row = _row(point, config, None, f"{type(exc).__name__}: {exc}")
                fut.release()  # the worker may free it; a result not held cannot be lost and recomputed
                yield row
            self.retried = sorted(keys[k] for k in self._rescheduled(client) if k in keys)
        finally:
            self._client = None
            client.close()

    @staticmethod
    def _rescheduled(client) -> set[str]:
        """Keys that were running on (or held by) a worker the scheduler lost."""
        keys: set[str] = set()
        try:
            events = client.get_events("all")
        except Exception:  # noqa: BLE001 - the count is a report, not a result
            return keys
        for _, msg in events:
            if isinstance(msg, dict) and msg.get("action") == "remove-worker":
                for k in list(msg.get("processing-tasks") or ()) + list(msg.get("lost-computed-tasks") or ()):
                    keys.add(str(k))
        return keys


def run_sweep(items, jobs: int | None = None, progress: bool = True, stream=None, executor=None) -> list[dict]:
    """Run ``[(SweepPoint, SimConfig), …]``; return the result rows in grid order.

    Parameters
    ----------
    items : list of (SweepPoint, SimConfig)
    jobs : int, optional
        Worker processes of the default :class:`LocalPool` (default ``os.cpu_count()``); 1 runs in
        this process.  Ignored when ``executor`` is given.
    progress : bool
        Show progress on ``stream`` (default stderr).
    executor : LocalPool or DaskCluster, optional
        Where the runs go; either yields the rows of the same pure :func:`_work`, so a run's row
        does not depend on where it ran (but for its wall-clock columns).
    """
    stream = sys.stderr if stream is None else stream
    executor = LocalPool(jobs) if executor is None else executor
    bar = _Progress(len(items), stream, progress)
    rows = []
    bar.update(0)
    for row in executor.rows(items):
        rows.append(row)
        bar.update(len(rows))
    rows.sort(key=lambda r: r["run"])
    return rows


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def write_results(out_dir: str, rows: list[dict]) -> str:
    """Write ``results.csv`` (columns :data:`RESULT_COLUMNS`); return its path."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "results.csv")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(RESULT_COLUMNS)
        for r in rows:
            w.writerow([_cell(r.get(k)) for k in RESULT_COLUMNS])
    return path


# --------------------------------------------------------------------------- plots
def _combos(rows):
    return _unique([(r["controller"], r["receiver"]) for r in rows])


def _label(combo) -> str:
    c, r = combo
    return f"{c} / {r}" if c == "passive" else f"{c} (hold-last)"


def _panels(rows):
    combos = _combos(rows)
    jitters = sorted(_unique([r["jitter_ms"] for r in rows]))
    delays = sorted(_unique([r["delay_ms"] for r in rows]))
    losses = sorted(_unique([r["loss"] for r in rows]))
    return combos, jitters, delays, losses


def _group(rows, combo, jitter, delay, loss):
    return [
        r
        for r in rows
        if (r["controller"], r["receiver"]) == combo
        and r["jitter_ms"] == jitter
        and r["delay_ms"] == delay
        and r["loss"] == loss
    ]


def _figure(nrows, ncols, w=3.8, h=3.2):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w * ncols + 0.8, h * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def plot_stability(path: str, rows: list[dict]) -> None:
    """Stability map: delay × loss per controller/receiver (columns) and jitter (rows)."""
    from matplotlib.lines import Line2D

    combos, jitters, delays, losses = _panels(rows)
    fig, axes = _figure(len(jitters), len(combos))
    styles = {
        "stable": ("o", "tab:green"),
        "unstable": ("X", "tab:red"),
        "mixed": ("^", "tab:orange"),
        "error": ("s", "tab:gray"),
    }
    for i, jit in enumerate(jitters):
        for k, combo in enumerate(combos):
            ax = axes[i][k]
            for d in delays:
                for loss in losses:
                    g = _group(rows, combo, jit, d, loss)
                    if not g:
                        continue
                    flags = [r["stable"] for r in g]
                    if any(f is None for f in flags):
                        kind = "error"
                    elif all(flags):
                        kind = "stable"
                    elif not any(flags):
                        kind = "unstable"
                    else:
                        kind = "mixed"
                    m, col = styles[kind]
                    ax.scatter([d], [loss * 100], marker=m, color=col, s=90, edgecolors="black", linewidths=0.5)
            ax.set_title(_label(combo) + (f", jitter {jit:g} ms" if len(jitters) > 1 else ""), fontsize=10)
            ax.set_xlabel("one-way delay [ms]")
            ax.set_ylabel("loss [%]")
            ax.margins(0.15)
            ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], marker=m, color=c, linestyle="", markeredgecolor="black", markersize=8, label=k)
        for k, (m, c) in styles.items()
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=9)
    fig.suptitle("Stability over the impairment grid (same network both directions)")
    fig.savefig(path, dpi=110)


def plot_error_map(path: str, rows: list[dict], key: str, title: str) -> None:
    """Heat map of the median ``key`` over seeds (stable runs only) per delay × loss cell."""
    from matplotlib.colors import LogNorm

    combos, jitters, delays, losses = _panels(rows)
    grids = {}
    for jit in jitters:
        for combo in combos:
            a = np.full((len(losses), len(delays)), np.nan)
            for x, d in enumerate(delays):
                for y, loss in enumerate(losses):
                    vals = [
                        r[key]
                        for r in _group(rows, combo, jit, d, loss)
                        if r["stable"] and r[key] is not None and math.isfinite(r[key])
                    ]
                    if vals:
                        a[y, x] = float(np.median(vals))
            grids[(jit, combo)] = a
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()]) if grids else np.array([])
    positive = finite[finite > 0]
    vmin = max(float(positive.min()), 1e-4) if positive.size else 1e-3
    vmax = max(float(positive.max()), vmin * 1.5) if positive.size else 1.0
    norm = LogNorm(vmin=vmin, vmax=vmax)
    fig, axes = _figure(len(jitters), len(combos), w=3.6, h=3.0)
    mesh = None
    annotate = len(delays) <= 12 and len(losses) <= 12
    for i, jit in enumerate(jitters):
        for k, combo in enumerate(combos):
            ax = axes[i][k]
            a = grids[(jit, combo)]
            ax.set_facecolor("0.8")
            shown = np.where(np.isfinite(a), np.maximum(a, vmin), np.nan)
            mesh = ax.imshow(np.ma.masked_invalid(shown), origin="lower", aspect="auto", norm=norm, cmap="viridis")
            ax.set_xticks(range(len(delays)), [f"{d:g}" for d in delays], fontsize=8)
            ax.set_yticks(range(len(losses)), [f"{100 * v:g}" for v in losses], fontsize=8)
            ax.set_xlabel("one-way delay [ms]")
            ax.set_ylabel("loss [%]")
            ax.set_title(_label(combo) + (f", jitter {jit:g} ms" if len(jitters) > 1 else ""), fontsize=10)
            if annotate:
                for y in range(len(losses)):
                    for x in range(len(delays)):
                        v = a[y, x]
                        txt = "✗" if not np.isfinite(v) else f"{v:.2g}"
                        color = "black" if not np.isfinite(v) or norm(max(v, vmin)) > 0.6 else "white"
                        ax.text(x, y, txt, ha="center", va="center", fontsize=8, color=color)
    if mesh is not None:
        from matplotlib.ticker import FuncFormatter

        cb = fig.colorbar(mesh, ax=axes.ravel().tolist(), label=f"{key} (median over seeds) [m]", shrink=0.9)
        fmt = FuncFormatter(lambda v, _: f"{v:.2g}")
        cb.ax.yaxis.set_major_formatter(fmt)
        cb.ax.yaxis.set_minor_formatter(fmt)
    fig.suptitle(title + "  (✗ / grey: no stable run)")
    fig.savefig(path, dpi=110)


def _median_or_none(group: list[dict], key: str) -> float | None:
    """Median of ``key`` over a cell's runs if every run is stable and has the figure, else None."""
    vals = [r.get(key) for r in group]
    if not group or not all(r["stable"] for r in group):
        return None
    if any(v is None or not math.isfinite(v) for v in vals):
        return None
    return float(np.median(vals))


def plot_tracking(path: str, rows: list[dict]) -> None:
    """Tracking figure: RMS error and settling time against delay, one line per controller × loss.

    A cell (delay, loss) is drawn when every run in it (all seeds) is stable and, for the settling
    time, settled; otherwise it is marked at the top of its panel: ✗ diverged (some run unstable),
    ○ stable but never inside the 5 cm band by the end of the run.  Only the first jitter value
    of the grid is drawn.
    """
    from matplotlib.lines import Line2D

    combos, jitters, delays, losses = _panels(rows)
    jit = jitters[0] if jitters else 0.0
    fig, axes = _figure(1, 2, w=4.6, h=3.4)
    colors = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown"]
    styles = ["-", "--", ":", "-."]
    panels = (
        (axes[0][0], "rms_error_m", "RMS position error [m]"),
        (axes[0][1], "settling_time_s", "settling time [s]"),
    )
    for ax, key, ylabel in panels:
        marks: list[tuple[float, str, str]] = []
        for k, combo in enumerate(combos):
            color = colors[k % len(colors)]
            for m, loss in enumerate(losses):
                xs, ys = [], []
                for d in delays:
                    g = _group(rows, combo, jit, d, loss)
                    if not g:
                        continue
                    v = _median_or_none(g, key)
                    if v is not None:
                        xs.append(d)
                        ys.append(v)
                    else:
                        marks.append((d, "x" if not all(r["stable"] for r in g) else "o", color))
                if xs:
                    ax.plot(xs, ys, linestyle=styles[m % len(styles)], marker=".", color=color)
        if key == "rms_error_m":
            ax.set_yscale("log")
        ax.set_xlabel("one-way delay [ms]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if marks:
            top = ax.get_ylim()[1]
            for d, marker, color in marks:
                ax.scatter([d], [top], marker=marker, color=color, s=60, clip_on=False)
    handles = [Line2D([], [], color=colors[k % len(colors)], label=_label(c)) for k, c in enumerate(combos)]
    handles += [
        Line2D([], [], color="black", linestyle=styles[m % len(styles)], label=f"loss {100 * loss:g} %")
        for m, loss in enumerate(losses)
    ]
    handles += [
        Line2D([], [], marker="x", color="black", linestyle="", label="diverged"),
        Line2D([], [], marker="o", color="black", linestyle="", label="not settled"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize=9)
    fig.suptitle("Tracking against delay (median over seeds; settling into 5 cm after the last step)")
    fig.savefig(path, dpi=110)


def plot_sweep(out_dir: str, rows: list[dict]) -> list[str]:
    """Write ``stability.png``, ``tracking.png``, ``error_final.png`` and ``error_rms.png``; return their paths."""
    names = ("stability.png", "tracking.png", "error_final.png", "error_rms.png")
    paths = [os.path.join(out_dir, n) for n in names]
    plot_stability(paths[0], rows)
    plot_tracking(paths[1], rows)
    plot_error_map(paths[2], rows, "final_error_m", "Final position error")
    plot_error_map(paths[3], rows, "rms_error_m", "RMS position error")
    return paths


# --------------------------------------------------------------------------- CLI
def _list_of(item_type, name):
    def parse(text: str):
        items = [x.strip() for x in text.split(",")]
        if not items or any(not x for x in items):
            raise argparse.ArgumentTypeError(f"{name} expects a comma list without empty items, got {text!r}")
        out = []
        for x in items:
            try:
                out.append(item_type(x))
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentTypeError(f"{name} item {x!r}: {exc}") from None
        return _unique(out)

    return parse


def _choice_item(options):
    def parse(text):
        if text not in options:
            raise argparse.ArgumentTypeError(f"must be one of {', '.join(options)}")
        return text

    return parse


def _seed_item(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError("not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError("must be >= 0")
    return v


def _jobs(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``wavehil sweep`` to a subparsers action."""
    p = subparsers.add_parser(
        "sweep",
        help="run an impairment grid in parallel; results.csv + stability/error plots",
        description="Run a delay × loss × jitter × controller × receiver grid in virtual time, in parallel. "
        "Grid flags take comma lists. The naive controller ignores --receiver (it holds the last "
        "sample) and is run once per network point.",
    )
    g = p.add_argument_group("grid (comma lists)")
    # network, controller and receiver default to None here, so that --scenario can tell given from default
    g.add_argument(
        "--delay-ms",
        type=_list_of(_nonneg, "--delay-ms"),
        default=None,
        metavar="LIST",
        help="one-way delay each way [ms] (default 0)",
    )
    g.add_argument(
        "--loss",
        type=_list_of(_probability, "--loss"),
        default=None,
        metavar="LIST",
        help="Bernoulli loss probability each way [0..1] (default 0)",
    )
    g.add_argument(
        "--jitter-ms",
        type=_list_of(_nonneg, "--jitter-ms"),
        default=None,
        metavar="LIST",
        help="delay jitter [ms] (default 0)",
    )
    g.add_argument(
        "--controller",
        type=_list_of(_choice_item(choices(ControllerKind)), "--controller"),
        default=None,
        metavar="LIST",
        help="passive,naive (default both; with --scenario its own)",
    )
    g.add_argument(
        "--receiver",
        type=_list_of(_choice_item(RECEIVERS), "--receiver"),
        default=None,
        metavar="LIST",
        help="wave receivers of the passive runs: zero,budget,playout (default budget; with --scenario its own)",
    )
    g.add_argument(
        "--seed",
        type=_list_of(_seed_item, "--seed"),
        default=[0],
        metavar="LIST",
        help="impairment seeds (default 0); several give replicates",
    )
    f = p.add_argument_group("fixed for every run")
    f.add_argument("--duration", type=_positive, default=None, metavar="S", help="run length [s] (default 30)")
    f.add_argument(
        "--setpoint",
        type=_setpoint,
        action="append",
        default=[],
        metavar="T:N,E,D,YAW",
        help="as wavehil sim (repeatable); default the step 1:1,0.5,-1,0.3",
    )
    f.add_argument("--reorder", action="store_true", help="let jittered packets overtake (default FIFO)")
    f.add_argument("--jitter-dist", choices=JITTER_DISTS, default=None, help="jitter distribution (default uniform)")
    f.add_argument(
        "--model", choices=choices(ModelVariant), default=None, help="backstepping design model (default exact)"
    )
    g.add_argument(
        "--scenario",
        default=None,
        metavar="FILE.toml",
        help="sweep a scenario file instead of the grid: its runs over --seed (and --controller/"
        "--receiver if given); the network flags and the fixed-run flags do not combine with it",
    )
    o = p.add_argument_group("execution and output")
    o.add_argument(
        "--jobs",
        type=_jobs,
        default=None,
        metavar="N",
        help=f"worker processes (default os.cpu_count() = {os.cpu_count()})",
    )
    o.add_argument(
        "--dask",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run on an existing Dask distributed cluster (its scheduler's address) instead of the "
        "local pool; needs the dask extra",
    )
    o.add_argument(
        "--dask-timeout",
        type=_positive,
        default=DASK_CONNECT_TIMEOUT_S,
        metavar="S",
        help=f"seconds to reach the scheduler and its first worker (default {DASK_CONNECT_TIMEOUT_S:g})",
    )
    o.add_argument("--out", required=True, metavar="DIR", help="write results.csv, sweep.json and PNGs here")
    o.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    o.add_argument("--quiet", action="store_true", help="no progress, no summary")
    p.set_defaults(func=cmd_sweep)
    return p


def _summary_lines(rows) -> list[str]:
    lines = []
    for combo in _combos(rows):
        g = [r for r in rows if (r["controller"], r["receiver"]) == combo]
        n_stable = sum(1 for r in g if r["stable"])
        lines.append(f"{_label(combo):<22} {n_stable}/{len(g)} stable")
    return lines


#: Grid flags that --scenario replaces (the scenario sets the network and the run).
_SCENARIO_EXCLUDES = {
    "delay_ms": "--delay-ms",
    "loss": "--loss",
    "jitter_ms": "--jitter-ms",
    "duration": "--duration",
    "setpoint": "--setpoint",
    "reorder": "--reorder",
    "jitter_dist": "--jitter-dist",
    "model": "--model",
}


def _grid_items(args, setpoints):
    points = build_grid(args.delay_ms, args.loss, args.jitter_ms, args.controller, args.receiver, args.seed)
    items = []
    for pt in points:
        try:
            items.append((pt, point_config(pt, args.duration, setpoints, args.reorder, args.jitter_dist, args.model)))
        except ValueError as exc:
            raise CliError(f"grid point {pt}: {exc}") from None
    return items


def _scenario_sweep_items(args):
    given = [flag for dest, flag in _SCENARIO_EXCLUDES.items() if getattr(args, dest) not in (None, [], False)]
    if given:
        raise CliError(f"--scenario sets the network and the run; {', '.join(given)} cannot be combined with it")
    try:
        scenario = load_scenario(args.scenario)
        return scenario, scenario_items(scenario, args.seed, args.controller, args.receiver)
    except (ScenarioError, ValueError) as exc:
        raise CliError(str(exc)) from None


def cmd_sweep(args) -> int:
    scenario = None
    if args.scenario:
        scenario, items = _scenario_sweep_items(args)
        setpoints = scenario.sim_config.setpoints
        args.duration = scenario.sim_config.duration_s
    else:
        for dest, default in (
            ("delay_ms", [0.0]),
            ("loss", [0.0]),
            ("jitter_ms", [0.0]),
            ("controller", choices(ControllerKind)),
            ("receiver", ["budget"]),
            ("duration", 30.0),
            ("jitter_dist", "uniform"),
            ("model", ModelVariant.EXACT.value),
        ):
            if getattr(args, dest) is None:
                setattr(args, dest, default)
        setpoints = tuple(args.setpoint) if args.setpoint else (DEFAULT_SETPOINT,)
        items = _grid_items(args, setpoints)
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create --out {args.out!r}: {exc.strerror or exc}") from None
    if args.dask and args.jobs is not None:
        raise CliError("--jobs sets the local pool; with --dask the cluster's workers run the sweep")
    if args.dask:
        executor = DaskCluster(args.dask, timeout_s=args.dask_timeout)
        try:
            executor.connect()
        except DaskError as exc:
            raise CliError(str(exc)) from None
    else:
        executor = LocalPool(args.jobs)
    t0 = time.perf_counter()
    if not args.quiet and not args.dask:  # the local workers share this machine's compile cache
        from .warmup import announce_compile

        announce_compile(sys.stderr, "wavehil sweep")
    rows = run_sweep(items, progress=not args.quiet, executor=executor)
    wall = time.perf_counter() - t0
    path = write_results(args.out, rows)
    with open(os.path.join(args.out, "sweep.json"), "w") as fh:
        meta = {
            "grid": {
                "delay_ms": args.delay_ms,
                "loss": args.loss,
                "jitter_ms": args.jitter_ms,
                "controller": args.controller,
                "receiver": args.receiver,
                "seed": args.seed,
            },
            "duration_s": args.duration,
            "setpoints": [[t, list(v)] for t, v in setpoints],
            "reorder": args.reorder,
            "jitter_dist": args.jitter_dist,
            "model": args.model,
            "runs": len(rows),
            "jobs": executor.workers,
            "wall_s": wall,
            **executor.describe(),
            "note": "naive runs ignore the receiver (hold_last) and are run once per network point",
        }
        if scenario is not None:
            meta["scenario"] = {"name": scenario.name, "path": os.path.abspath(scenario.path)}
        json.dump(meta, fh, indent=2)
        fh.write("\n")
    # the delay x loss maps need grid values; a scenario's network is a profile over time
    plots = [] if args.no_plots or scenario is not None else plot_sweep(args.out, rows)
    errors = [r for r in rows if r["stable"] is None]
    if not args.quiet:
        where = (
            f"on the Dask cluster {args.dask} ({executor.workers} worker(s))"
            if args.dask
            else f"on {executor.jobs} local worker(s)"
        )
        print(f"{len(rows)} runs in {wall:.1f} s ({len(rows) / wall:.2f} runs/s) {where} -> {path}")
        if scenario is not None:
            print(f"  scenario {scenario.name} ({scenario.path}) over seeds {', '.join(map(str, args.seed))}")
        if args.dask or executor.retried:
            print(
                f"  {len(executor.retried)} run(s) retried after a lost worker, {len(errors)} failed for good"
                + (f" (retried: {', '.join(map(str, executor.retried))})" if executor.retried else "")
            )
        for line in _summary_lines(rows):
            print("  " + line)
        for p in plots:
            print(f"  plot {p}")
        for r in errors:
            print(f"  run {r['run']} failed: {r['verdict']}")
    return 1 if errors else 0


def main(argv=None) -> int:
    """``python -m wavehil.app.sweep …`` (same as ``wavehil sweep …``)."""
    parser = argparse.ArgumentParser(prog="wavehil")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
