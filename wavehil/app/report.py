"""``wavehil report RUN_DIR``: plots and a Markdown summary of one run.

``RUN_DIR`` is a directory written by ``wavehil sim --out`` (``timeseries.csv`` with one row per
telemetry period and the columns of :data:`wavehil.app.simulator.COLUMNS`, and ``summary.json``).
The report is written into ``RUN_DIR`` (or ``--out DIR``):

``trajectory.png``
    N, E, D, yaw against their setpoints over time, and the position error.
``track.png``
    Top-down N–E track (north up, east right) with the setpoint path.
``energy.png``
    Energy ledgers over time: cumulative sent vs emitted wave energy per direction, the
    ledger margin sent − emitted (≥ 0 is what passivity needs) and the Lemma 1 margin.
``network.png``
    Delivered and dropped packets per second and the loss fraction per direction, from the
    cumulative ``*_delivered`` / ``*_dropped`` columns over 0.5 s windows, and rejected frames.
    Per-row delays are drawn when the time series has ``up_delay_ms`` / ``down_delay_ms``
    columns; otherwise the summary's p50/p99 delays are printed on the panel.
``waves.png``
    ū (virtual desired setpoint, eq. (16)) and v̄ per channel (N, E, D, ψ).
``report.md``
    The summary table (and the scenario verdict if the run came from a scenario file) with the
    plots embedded.

A missing directory, missing or unparsable files or missing columns give a one-line error and
exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings

import numpy as np

from .flags import CliError
from .tlog import tlog_to_run_dir

__all__ = ["RunData", "load_run", "write_report", "register", "main", "REPORT_FILES"]

REPORT_FILES = ("trajectory.png", "track.png", "energy.png", "network.png", "waves.png", "report.md")
REQUIRED_COLUMNS = (
    "t",
    "n",
    "e",
    "d",
    "yaw",
    "sp_n",
    "sp_e",
    "sp_d",
    "sp_yaw",
    "ubar_n",
    "ubar_e",
    "ubar_d",
    "ubar_yaw",
    "vbar_n",
    "vbar_e",
    "vbar_d",
    "vbar_yaw",
    "lemma1_margin",
    "up_sent_energy",
    "up_emitted_energy",
    "down_sent_energy",
    "down_emitted_energy",
    "up_delivered",
    "up_dropped",
    "down_delivered",
    "down_dropped",
    "rejected",
    "error_m",
)
CHANNELS = ("n", "e", "d", "yaw")
WINDOW_S = 0.5


class ReportError(Exception):
    """A run directory that cannot be reported on (exit status 2)."""


class RunData:
    """A loaded run directory: ``summary`` (dict) and the time series by column name."""

    def __init__(self, path: str, summary: dict, columns: list[str], rows: np.ndarray):
        self.path = path
        self.summary = summary
        self.columns = columns
        self.rows = rows
        self._index = {c: i for i, c in enumerate(columns)}

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[:, self._index[name]]

    def has(self, name: str) -> bool:
        return name in self._index


def load_run(run_dir) -> RunData:
    """Read ``timeseries.csv`` and ``summary.json`` from a ``wavehil sim --out`` directory.

    Raises
    ------
    ReportError
        Naming the directory or file and what is wrong.
    """
    run_dir = os.fspath(run_dir)
    if not os.path.isdir(run_dir):
        raise ReportError(f"{run_dir}: not a directory (expected the --out DIR of wavehil sim)")
    ts = os.path.join(run_dir, "timeseries.csv")
    sj = os.path.join(run_dir, "summary.json")
    for f in (ts, sj):
        if not os.path.isfile(f):
            raise ReportError(f"{f}: missing (is {run_dir} a wavehil sim --out directory?)")
    try:
        with open(sj) as fh:
            summary = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ReportError(f"{sj}: not valid JSON: {exc}") from None
    if not isinstance(summary, dict):
        raise ReportError(f"{sj}: expected a JSON object, got {type(summary).__name__}")
    try:
        with open(ts) as fh:
            header = fh.readline().strip()
        columns = [c.strip() for c in header.split(",")] if header else []
        if not columns or not columns[0]:
            raise ReportError(f"{ts}: empty file (no header)")
        missing = [c for c in REQUIRED_COLUMNS if c not in columns]
        if missing:
            raise ReportError(f"{ts}: missing column(s) {', '.join(missing)}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy warns on an empty body; handled below
            rows = np.loadtxt(ts, delimiter=",", skiprows=1, ndmin=2)
    except ReportError:
        raise
    except (OSError, ValueError) as exc:
        raise ReportError(f"{ts}: cannot parse: {exc}") from None
    if rows.shape[0] < 2:
        raise ReportError(f"{ts}: needs at least 2 data rows, got {rows.shape[0]}")
    if rows.shape[1] != len(columns):
        raise ReportError(f"{ts}: {rows.shape[1]} values per row but {len(columns)} header columns")
    return RunData(run_dir, summary, columns, rows)


# --------------------------------------------------------------------------- plots
def _figure(nrows, ncols=1, w=10.0, h=2.2, sharex=True):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h * nrows + 0.8), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=sharex)
    return fig, axes[:, 0] if ncols == 1 else axes


def _blackouts(run: RunData) -> list[tuple[float, float]]:
    sc = run.summary.get("scenario") or {}
    wins = sc.get("blackouts") or {}
    out = []
    for d in ("up", "down"):
        for w in wins.get(d, []) if isinstance(wins, dict) else []:
            try:
                out.append((float(w[0]), float(w[1])))
            except (TypeError, ValueError, IndexError):
                continue
    return sorted(set(out))


def _shade(ax, run: RunData) -> None:
    for a, b in _blackouts(run):
        ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0)


def _title(run: RunData, what: str) -> str:
    s = run.summary
    name = (s.get("scenario") or {}).get("name")
    head = f"{name}: " if name else ""
    return f"{head}{what} — {s.get('controller', '?')} / {s.get('receiver', '?')}, verdict {str(s.get('verdict', '?')).split(':')[0]}"


def plot_trajectory(run: RunData, path: str) -> None:
    t = run["t"]
    fig, axes = _figure(5)
    labels = {"n": "N [m]", "e": "E [m]", "d": "D [m] (down)", "yaw": "yaw [rad]"}
    for ax, ch in zip(axes, CHANNELS):
        ax.plot(t, run[ch], label="vehicle", color="tab:blue")
        ax.step(t, run[f"sp_{ch}"], where="post", label="setpoint", color="black", ls="--", lw=1)
        ax.set_ylabel(labels[ch])
        ax.grid(alpha=0.3)
        _shade(ax, run)
    axes[0].legend(loc="best", fontsize=8)
    axes[4].plot(t, run["error_m"], color="tab:red")
    axes[4].set_ylabel("|error| [m]")
    axes[4].set_xlabel("t [s]")
    axes[4].grid(alpha=0.3)
    _shade(axes[4], run)
    fig.suptitle(_title(run, "trajectory vs setpoint"))
    fig.savefig(path, dpi=100)


def plot_track(run: RunData, path: str) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 6.5), layout="constrained")
    ax = fig.subplots()
    sp = np.column_stack([run["sp_e"], run["sp_n"]])
    keep = np.r_[True, np.any(np.diff(sp, axis=0) != 0, axis=1)]  # one point per setpoint change
    ax.plot(sp[keep, 0], sp[keep, 1], color="black", ls="--", lw=1, marker=".", ms=4, label="setpoint")
    ax.plot(run["e"], run["n"], color="tab:blue", label="vehicle")
    ax.plot(run["e"][0], run["n"][0], "o", color="tab:green", label="start")
    ax.plot(run["e"][-1], run["n"][-1], "s", color="tab:red", label="end")
    ax.set_xlabel("E [m]")
    ax.set_ylabel("N [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(_title(run, "top-down track"), fontsize=10)
    fig.savefig(path, dpi=100)


def plot_energy(run: RunData, path: str) -> None:
    t = run["t"]
    fig, axes = _figure(3, h=2.6)
    colours = {"up": "tab:blue", "down": "tab:orange"}
    for d in ("up", "down"):
        axes[0].plot(t, run[f"{d}_sent_energy"], color=colours[d], label=f"{d}link sent Σ|w|²")
        axes[0].plot(t, run[f"{d}_emitted_energy"], color=colours[d], ls="--", label=f"{d}link emitted")
        axes[1].plot(
            t, run[f"{d}_sent_energy"] - run[f"{d}_emitted_energy"], color=colours[d], label=f"{d}link sent − emitted"
        )
    axes[0].set_ylabel("wave energy")
    axes[0].legend(fontsize=8, ncols=2)
    axes[1].axhline(0.0, color="black", lw=0.8)
    axes[1].set_ylabel("ledger margin")
    axes[1].legend(fontsize=8)
    axes[2].plot(t, run["lemma1_margin"], color="tab:green")
    axes[2].axhline(0.0, color="black", lw=0.8)
    axes[2].set_ylabel("Lemma 1 margin\n∫v̄ᵀū − ΔV")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        _shade(ax, run)
    held = run.summary.get("ledger_holds")
    fig.suptitle(_title(run, f"energy ledgers (hold: {held})"))
    fig.savefig(path, dpi=100)


def _windowed_rate(t: np.ndarray, cum: np.ndarray, window_s: float):
    """(centre times, increments per window) of a cumulative counter sampled at times t."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else window_s
    k = max(1, int(round(window_s / dt)) if dt > 0 else 1)
    idx = np.arange(0, t.size, k)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)
    tc = 0.5 * (t[idx[1:]] + t[idx[:-1]])
    span = np.maximum(t[idx[1:]] - t[idx[:-1]], 1e-12)
    inc = np.diff(cum[idx])
    return tc, inc, span


def plot_network(run: RunData, path: str) -> None:
    t = run["t"]
    fig, axes = _figure(4, h=2.3)
    colours = {"up": "tab:blue", "down": "tab:orange"}
    for d in ("up", "down"):
        tc, deliv, span = _windowed_rate(t, run[f"{d}_delivered"], WINDOW_S)
        _, drop, _ = _windowed_rate(t, run[f"{d}_dropped"], WINDOW_S)
        axes[0].plot(tc, deliv / span, color=colours[d], label=f"{d} delivered")
        axes[0].plot(tc, drop / span, color=colours[d], ls="--", label=f"{d} dropped")
        total = deliv + drop
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(total > 0, drop / total, np.nan)
        axes[1].plot(tc, 100 * frac, color=colours[d], label=f"{d}link")
    axes[0].set_ylabel("packets/s")
    axes[0].legend(fontsize=8, ncols=2)
    axes[1].set_ylabel(f"loss [%] per {WINDOW_S:g} s")
    axes[1].legend(fontsize=8)
    if run.has("up_delay_ms") or run.has("down_delay_ms"):
        for d in ("up", "down"):
            if run.has(f"{d}_delay_ms"):
                axes[2].plot(t, run[f"{d}_delay_ms"], color=colours[d], label=f"{d}link")
        axes[2].legend(fontsize=8)
    else:
        pk = run.summary.get("packets") or {}
        lines = []
        for d in ("up", "down"):
            p = pk.get(d) or {}
            p50, p99 = p.get("delay_p50_ms"), p.get("delay_p99_ms")
            if p50 is not None:
                axes[2].axhline(p50, color=colours[d], lw=1.5, label=f"{d} p50")
            if p99 is not None:
                axes[2].axhline(p99, color=colours[d], lw=1, ls=":", label=f"{d} p99")
            lines.append(f"{d}: p50 {_num(p50, '{:.1f}')} ms, p99 {_num(p99, '{:.1f}')} ms")
        top = max([v for d in ("up", "down") for v in ((pk.get(d) or {}).get("delay_p99_ms"),) if v] or [1.0])
        axes[2].set_ylim(0.0, 1.6 * top)
        axes[2].text(
            0.01,
            0.95,
            "per-row delay not recorded; whole-run delay quantiles:\n" + "\n".join(lines),
            transform=axes[2].transAxes,
            va="top",
            fontsize=8,
        )
        if any(ln for ln in axes[2].get_lines()):
            axes[2].legend(fontsize=8, loc="lower right")
    axes[2].set_ylabel("delay [ms]")
    axes[3].plot(t, run["rejected"], color="tab:red")
    axes[3].set_ylabel("rejected frames\n(cumulative)")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        _shade(ax, run)
    fig.suptitle(_title(run, "network"))
    fig.savefig(path, dpi=100)


def plot_waves(run: RunData, path: str) -> None:
    t = run["t"]
    fig, axes = _figure(2, h=2.8)
    for ch in CHANNELS:
        axes[0].plot(t, run[f"ubar_{ch}"], label=ch)
        axes[1].plot(t, run[f"vbar_{ch}"], label=ch)
    axes[0].set_ylabel("ū (eq. 16)")
    axes[1].set_ylabel("v̄")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.legend(fontsize=8, ncols=4)
        ax.grid(alpha=0.3)
        _shade(ax, run)
    fig.suptitle(_title(run, "ū and v̄ per channel"))
    fig.savefig(path, dpi=100)


# --------------------------------------------------------------------------- markdown
def _num(x, fmt="{:.4g}") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, (int, float)) and math.isfinite(x):
        return fmt.format(x)
    return str(x)


def _lemma1_holds(s: dict) -> str:
    """Lemma 1's verdict; under wind it is not judged (the air does work its supply does not count), nor
    under sensor noise (the controller's storage is the measured state's, docs/theory.md §7.3)."""
    if s.get("lemma1_holds") is None:
        why = [w for w, key in (("wind", "air"), ("sensor noise", "sensors")) if isinstance(s.get(key), dict)]
        if why:
            return f"not judged ({', '.join(why)})"
    return str(s.get("lemma1_holds"))


def _sensors_text(sensors) -> str:
    """The noise on the state the controller read (docs/theory.md §7.3), or exact."""
    if not isinstance(sensors, dict):
        return "exact (the controller reads the true state)"
    units = {"position": "m", "velocity": "m/s", "attitude": "rad", "rate": "rad/s"}
    parts = []
    for group, unit in units.items():
        sigma, bias = sensors.get(group) or 0.0, sensors.get(group + "_bias") or [0.0, 0.0, 0.0]
        if sigma or any(bias):
            text = f"{group} σ {_num(sigma)} {unit}"
            if any(bias):
                text += " bias (" + ", ".join(_num(x) for x in bias) + ")"
            parts.append(text)
    return "; ".join(parts) + f"; seed {sensors.get('seed')}"


def _air_text(air) -> str:
    """The air the plant flew in (docs/theory.md §7.2), or calm."""
    if not isinstance(air, dict):
        return "calm (the report's drag-free plant)"
    wind = ", ".join(_num(x) for x in air.get("wind") or [])
    parts = [f"wind ({wind}) m/s", f"{len(air.get('gusts') or [])} gust(s)", f"turbulence {air.get('turbulence')}"]
    return "; ".join(parts) + f"; drag {_num(air.get('drag_ns_m'))} N·s/m"


def _markdown(run: RunData) -> str:
    s = run.summary
    sc = s.get("scenario")
    title = f"Run report: {sc['name']}" if isinstance(sc, dict) and sc.get("name") else "Run report"
    lines = [f"# {title}", "", f"Run directory: `{os.path.abspath(run.path)}`", ""]
    rows = [
        ("verdict", s.get("verdict")),
        ("stable", s.get("stable")),
        ("controller / receiver / model", f"{s.get('controller')} / {s.get('receiver')} / {s.get('model')}"),
        ("ε (scattering gain)", _num(s.get("epsilon"))),
        ("T_N / h [s]", f"{_num(s.get('period_s'))} / {_num(s.get('step_s'))}"),
        ("simulated [s]", _num(s.get("simulated_s"))),
        ("final error [m]", _num(s.get("final_error_m"))),
        ("rms error [m]", _num(s.get("rms_error_m"))),
        ("max error [m]", _num(s.get("max_error_m"))),
        ("final yaw error [rad]", _num(s.get("final_yaw_error_rad"))),
        ("ledgers hold", s.get("ledger_holds")),
        ("Lemma 1 margin", _num(s.get("lemma1_margin"))),
        ("rotor-saturated steps", s.get("rotor_saturated_steps")),
        ("rotor-saturated [s]", _num(s.get("rotor_saturated_s"))),
        ("Lemma 1 margin min / holds", f"{_num(s.get('lemma1_margin_min'))} / {_lemma1_holds(s)}"),
        ("air", _air_text(s.get("air"))),
        ("sensors", _sensors_text(s.get("sensors"))),
        ("realtime factor", _num(s.get("realtime_factor"), "{:.0f}x")),
        ("seed", s.get("seed")),
    ]
    lines += ["| quantity | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows] + [""]
    pk = s.get("packets") or {}
    led = s.get("ledger") or {}
    if pk:
        lines += [
            "| link | sent | delivered | dropped | duplicated | reordered | corrupted | delay p50 / p99 [ms] "
            "| energy sent | energy emitted |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for d in ("up", "down"):
            p = pk.get(d) or {}
            e = led.get(d) or {}
            lines.append(
                f"| {d}link | {p.get('sent')} | {p.get('delivered')} | {p.get('dropped')} | {p.get('duplicated')} "
                f"| {p.get('reordered')} | {p.get('corrupted')} | {_num(p.get('delay_p50_ms'))} / "
                f"{_num(p.get('delay_p99_ms'))} | {_num(e.get('sent'))} | {_num(e.get('emitted'))} |"
            )
        rej = s.get("rejected") or {}
        lines += ["", f"Rejected frames: {sum(rej.values()) if rej else 0} {json.dumps(rej) if rej else ''}", ""]
    if isinstance(sc, dict):
        lines += [f"## Scenario `{sc.get('name')}`", "", f"File: `{sc.get('path')}`", ""]
        if sc.get("description"):
            lines += [sc["description"], ""]
        if sc.get("overrides"):
            lines += [f"Command-line overrides: `{' '.join(sc['overrides'])}`", ""]
        lines += [f"**{sc.get('verdict')}**", "", "| criterion | passed | measured | limit |", "|---|---|---|---|"]
        for ch in sc.get("checks", []):
            lines.append(
                f"| {ch.get('criterion')} | {'yes' if ch.get('passed') else '**no**'} "
                f"| {_num(ch.get('measured'))} | {_num(ch.get('limit'))} |"
            )
        lines.append("")
    captions = {
        "trajectory.png": "Trajectory vs setpoint (N, E, D, yaw) and position error",
        "track.png": "Top-down N–E track",
        "energy.png": "Energy ledgers: sent vs emitted per direction, ledger margin, Lemma 1 margin",
        "network.png": f"Network: delivered/dropped per {WINDOW_S:g} s window, loss fraction, delay, rejections",
        "waves.png": "ū and v̄ per channel",
    }
    lines.append("## Plots")
    lines.append("")
    for f, cap in captions.items():
        lines += [f"### {cap}", "", f"![{cap}]({f})", ""]
    return "\n".join(lines)


def write_report(run_dir, out_dir=None) -> list[str]:
    """Write the plots and ``report.md``; return the paths written.

    Raises
    ------
    ReportError
        For a missing or broken run directory.
    """
    run_dir = os.fspath(run_dir)
    if os.path.isfile(run_dir) and run_dir.endswith(".tlog"):
        # a recorded run: rebuild the time series from its telemetry first
        try:
            run_dir = tlog_to_run_dir(run_dir, out_dir if out_dir is not None else run_dir + ".report")
        except (OSError, ValueError) as exc:
            raise ReportError(f"{run_dir}: cannot read the log: {exc}") from None
    run = load_run(run_dir)
    out = os.fspath(out_dir) if out_dir is not None else run.path
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{out}: cannot create: {exc.strerror or exc}") from None
    paths = []
    for name, fn in (
        ("trajectory.png", plot_trajectory),
        ("track.png", plot_track),
        ("energy.png", plot_energy),
        ("network.png", plot_network),
        ("waves.png", plot_waves),
    ):
        p = os.path.join(out, name)
        fn(run, p)
        paths.append(p)
    md = os.path.join(out, "report.md")
    with open(md, "w") as fh:
        fh.write(_markdown(run))
        fh.write("\n")
    paths.append(md)
    return paths


# --------------------------------------------------------------------------- CLI
def register(subparsers) -> argparse.ArgumentParser:
    """Add ``wavehil report`` to a subparsers action."""
    p = subparsers.add_parser(
        "report",
        help="plots and a Markdown summary of a wavehil sim --out directory",
        description="Write trajectory, track, energy, network and wave plots and report.md "
        "for a run directory written by `wavehil sim --out DIR`.",
    )
    p.add_argument(
        "run_dir",
        metavar="RUN_DIR",
        help="directory with timeseries.csv and summary.json, or a run.tlog (replayed into RUN.tlog.report/)",
    )
    p.add_argument("--out", metavar="DIR", default=None, help="write the report here (default RUN_DIR)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=cmd_report)
    return p


def cmd_report(args) -> int:
    try:
        paths = write_report(args.run_dir, args.out)
    except ReportError as exc:
        raise CliError(str(exc)) from None
    if not args.quiet:
        for p in paths:
            print(p)
    return 0


def main(argv=None) -> int:
    """``python -m wavehil.app.report RUN_DIR`` (same as ``wavehil report RUN_DIR``)."""
    parser = argparse.ArgumentParser(prog="wavehil")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["report", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except CliError as exc:
        print(f"wavehil: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
