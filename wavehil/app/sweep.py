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

Outputs in ``--out DIR``
    ``results.csv`` (one row per run: the grid values and the summary fields, see
    :data:`RESULT_COLUMNS`), ``sweep.json`` (the grid and fixed parameters), and PNG plots:
    ``stability.png`` (delay × loss, a marker per point: stable / unstable / mixed over seeds,
    one panel per controller/receiver and jitter value) and ``error_final.png`` /
    ``error_rms.png`` (heat maps of the median error over seeds of the stable runs; cells where
    no run was stable are grey and marked ✗).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from wavehil.netem.model import LinkProfile
from wavehil.shared.config import LoopConfig
from wavehil.shared.options import ControllerKind, ModelVariant, choices

from .flags import JITTER_DISTS, RECEIVERS, CliError, _nonneg, _positive, _probability, _setpoint
from .simulator import SimConfig, simulate

__all__ = ["SweepPoint", "RESULT_COLUMNS", "build_grid", "run_sweep", "write_results", "plot_sweep",
           "register", "main"]

DEFAULT_SETPOINT = (1.0, (1.0, 0.5, -1.0, 0.3))

GRID_COLUMNS = ["run", "controller", "receiver", "delay_ms", "loss", "jitter_ms", "seed", "duration_s"]
SUMMARY_COLUMNS = ["stable", "verdict", "final_error_m", "rms_error_m", "max_error_m", "final_yaw_error_rad",
                   "ledger_holds", "lemma1_margin", "up_dropped", "down_dropped", "rejected", "simulated_s",
                   "realtime_factor", "wall_s"]
#: Columns of ``results.csv``.
RESULT_COLUMNS = GRID_COLUMNS + SUMMARY_COLUMNS


@dataclass(frozen=True)
class SweepPoint:
    """One grid point (``receiver`` is ``hold_last`` for the naive controller)."""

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
                            points.append(SweepPoint(len(points), controller, receiver, float(delay), float(loss),
                                                     float(jitter), int(seed)))
    return points


def point_config(point: SweepPoint, duration_s: float, setpoints, reorder: bool = False,
                 jitter_dist: str = "uniform", model: str = "exact"):
    """The SimConfig of a grid point (raises ValueError for bad values)."""
    link = LinkProfile(delay_ms=point.delay_ms, jitter_ms=point.jitter_ms, loss=point.loss, reorder=reorder,
                       jitter_dist=jitter_dist)
    receiver = point.receiver if point.controller == "passive" else "budget"  # ignored by the naive loop
    loop = LoopConfig(controller=point.controller, receiver=receiver, model=model)
    return SimConfig(duration_s=duration_s, setpoints=tuple(setpoints), loop=loop, up=link, down=link,
                     seed=point.seed)


def _row(point: SweepPoint, config, summary: dict | None, error: str | None = None) -> dict:
    row = {"run": point.run, "controller": point.controller, "receiver": point.receiver,
           "delay_ms": point.delay_ms, "loss": point.loss, "jitter_ms": point.jitter_ms, "seed": point.seed,
           "duration_s": config.duration_s}
    if summary is None:
        row.update({k: None for k in SUMMARY_COLUMNS})
        row["verdict"] = f"error: {error}"
        return row
    for k in ("stable", "verdict", "final_error_m", "rms_error_m", "max_error_m", "final_yaw_error_rad",
              "lemma1_margin", "simulated_s", "realtime_factor", "wall_s"):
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
        text = (f"[wavehil sweep] [{bar}] {done}/{self.total} runs {100 * frac:5.1f} %  "
                f"{elapsed:5.0f} s elapsed  eta {eta:4.0f} s")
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


def run_sweep(items, jobs: int | None = None, progress: bool = True, stream=None) -> list[dict]:
    """Run ``[(SweepPoint, SimConfig), …]``; return the result rows in grid order.

    Parameters
    ----------
    items : list of (SweepPoint, SimConfig)
    jobs : int, optional
        Worker processes (default ``os.cpu_count()``); 1 runs in this process.
    progress : bool
        Show progress on ``stream`` (default stderr).
    """
    stream = sys.stderr if stream is None else stream
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    bar = _Progress(len(items), stream, progress)
    rows = []
    bar.update(0)
    if jobs == 1 or len(items) <= 1:
        for item in items:
            rows.append(_work(item))
            bar.update(len(rows))
    else:
        with _context().Pool(processes=min(jobs, len(items))) as pool:
            for row in pool.imap_unordered(_work, items, chunksize=1):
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
    return [r for r in rows if (r["controller"], r["receiver"]) == combo and r["jitter_ms"] == jitter
            and r["delay_ms"] == delay and r["loss"] == loss]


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
    styles = {"stable": ("o", "tab:green"), "unstable": ("X", "tab:red"), "mixed": ("^", "tab:orange"),
              "error": ("s", "tab:gray")}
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
    handles = [Line2D([], [], marker=m, color=c, linestyle="", markeredgecolor="black", markersize=8, label=k)
               for k, (m, c) in styles.items()]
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
                    vals = [r[key] for r in _group(rows, combo, jit, d, loss)
                            if r["stable"] and r[key] is not None and math.isfinite(r[key])]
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


def plot_sweep(out_dir: str, rows: list[dict]) -> list[str]:
    """Write ``stability.png``, ``error_final.png`` and ``error_rms.png``; return their paths."""
    paths = [os.path.join(out_dir, n) for n in ("stability.png", "error_final.png", "error_rms.png")]
    plot_stability(paths[0], rows)
    plot_error_map(paths[1], rows, "final_error_m", "Final position error")
    plot_error_map(paths[2], rows, "rms_error_m", "RMS position error")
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
        "sweep", help="run an impairment grid in parallel; results.csv + stability/error plots",
        description="Run a delay × loss × jitter × controller × receiver grid in virtual time, in parallel. "
                    "Grid flags take comma lists. The naive controller ignores --receiver (it holds the last "
                    "sample) and is run once per network point.")
    g = p.add_argument_group("grid (comma lists)")
    g.add_argument("--delay-ms", type=_list_of(_nonneg, "--delay-ms"), default=[0.0], metavar="LIST",
                   help="one-way delay each way [ms] (default 0)")
    g.add_argument("--loss", type=_list_of(_probability, "--loss"), default=[0.0], metavar="LIST",
                   help="Bernoulli loss probability each way [0..1] (default 0)")
    g.add_argument("--jitter-ms", type=_list_of(_nonneg, "--jitter-ms"), default=[0.0], metavar="LIST",
                   help="delay jitter [ms] (default 0)")
    g.add_argument("--controller", type=_list_of(_choice_item(choices(ControllerKind)), "--controller"),
                   default=choices(ControllerKind), metavar="LIST", help="passive,naive (default both)")
    g.add_argument("--receiver", type=_list_of(_choice_item(RECEIVERS), "--receiver"), default=["budget"],
                   metavar="LIST", help="wave receivers of the passive runs: zero,budget,playout (default budget)")
    g.add_argument("--seed", type=_list_of(_seed_item, "--seed"), default=[0], metavar="LIST",
                   help="impairment seeds (default 0); several give replicates")
    f = p.add_argument_group("fixed for every run")
    f.add_argument("--duration", type=_positive, default=30.0, metavar="S", help="run length [s] (default 30)")
    f.add_argument("--setpoint", type=_setpoint, action="append", default=[], metavar="T:N,E,D,YAW",
                   help="as wavehil sim (repeatable); default the step 1:1,0.5,-1,0.3")
    f.add_argument("--reorder", action="store_true", help="let jittered packets overtake (default FIFO)")
    f.add_argument("--jitter-dist", choices=JITTER_DISTS, default="uniform", help="jitter distribution")
    f.add_argument("--model", choices=choices(ModelVariant), default=ModelVariant.EXACT.value,
                   help="backstepping design model")
    o = p.add_argument_group("execution and output")
    o.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                   help=f"worker processes (default os.cpu_count() = {os.cpu_count()})")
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


def cmd_sweep(args) -> int:
    setpoints = tuple(args.setpoint) if args.setpoint else (DEFAULT_SETPOINT,)
    points = build_grid(args.delay_ms, args.loss, args.jitter_ms, args.controller, args.receiver, args.seed)
    items = []
    for pt in points:
        try:
            items.append((pt, point_config(pt, args.duration, setpoints, args.reorder, args.jitter_dist,
                                           args.model)))
        except ValueError as exc:
            raise CliError(f"grid point {pt}: {exc}") from None
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create --out {args.out!r}: {exc.strerror or exc}") from None
    t0 = time.perf_counter()
    rows = run_sweep(items, jobs=args.jobs, progress=not args.quiet)
    wall = time.perf_counter() - t0
    path = write_results(args.out, rows)
    with open(os.path.join(args.out, "sweep.json"), "w") as fh:
        json.dump({
            "grid": {"delay_ms": args.delay_ms, "loss": args.loss, "jitter_ms": args.jitter_ms,
                     "controller": args.controller, "receiver": args.receiver, "seed": args.seed},
            "duration_s": args.duration, "setpoints": [[t, list(v)] for t, v in setpoints],
            "reorder": args.reorder, "jitter_dist": args.jitter_dist, "model": args.model,
            "runs": len(rows), "jobs": args.jobs or os.cpu_count(), "wall_s": wall,
            "note": "naive runs ignore the receiver (hold_last) and are run once per network point",
        }, fh, indent=2)
        fh.write("\n")
    plots = [] if args.no_plots else plot_sweep(args.out, rows)
    errors = [r for r in rows if r["stable"] is None]
    if not args.quiet:
        print(f"{len(rows)} runs in {wall:.1f} s ({len(rows) / wall:.2f} runs/s) -> {path}")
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
