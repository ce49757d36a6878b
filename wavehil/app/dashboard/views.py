"""Renderers: :class:`~wavehil.app.dashboard.model.Snapshot` → Rich text for each panel.

Pure functions (no Textual), so the panels can be tested and benchmarked
without an app.  Every number says its unit; NaN/unknown shows as ``–``.
"""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text

from .fleetmodel import FleetSnapshot
from .model import LedgerView, LinkView, Snapshot
from .plot import Canvas, bar, equal_limits, fit_runs, heading_arrow, nice_limits

DASH = "–"
ROLE_LABELS = (("vehicle", "veh"), ("ground", "gnd"), ("netem", "net"))
STALE_S = 2.0
QUIET_S = 0.5  # downlink silence shown as "quiet" before the failsafe engages
FAILSAFE_DOES = {"hold": "holding its position", "rtl": "flying home to land", "land": "landing in place"}
FAULT_STYLES = {"error": "bold red", "warning": "yellow", "ok": "green"}


def num(x, fmt: str = "{:+.2f}", width: int = 0) -> str:
    try:
        ok = x is not None and math.isfinite(x)
    except TypeError:
        ok = False
    s = fmt.format(x) if ok else DASH
    if ok and s.lstrip().startswith("-") and not any(c in s for c in "123456789"):
        s = s.replace("-", "+" if "+" in fmt else " ", 1)  # no "-0.00"
    return s.rjust(width) if width else s


def deg(rad) -> float:
    return math.degrees(rad) if rad is not None and math.isfinite(rad) else math.nan


def role_state(snap: Snapshot, role: str) -> tuple[str, str]:
    """(symbol, style) of a role: running, stalled (late, session up), present, stale data, or absent.

    Red only without a session: a process that is only late (:class:`wavehil.app.health.StallWatch`
    says ``stalled``) is yellow.
    """
    present = role in snap.presence
    running = f"{role}.running" in snap.presence
    age = snap.heard_age_s.get(role, math.inf)
    health = snap.health.get(role)
    if present and running:
        if health == "stalled" or (health in (None, "waiting", "gone") and age >= STALE_S):
            return "●", "bold yellow"  # running but silent: stalled, or not heard yet
        return "●", "bold green"
    if present:
        return "◐", "yellow"  # session up, loop not running (yet)
    if age < STALE_S:
        return "○", "yellow"  # data but no liveliness token (another router path?)
    return "○", "red"


def role_word(snap: Snapshot, role: str) -> tuple[str, str]:
    """(word, style) of a role in the process panel: ``running``, ``stalled`` (running token and
    session up, nothing heard for the stall threshold), ``up`` (session, no loop), ``gone``
    (session lost after it was heard) or ``absent``."""
    if f"{role}.running" in snap.presence:
        if snap.health.get(role) == "stalled":
            return "stalled", "bold yellow"
        return "running", ""
    if role in snap.presence:
        return "up", "yellow"
    if snap.health.get(role) == "gone":
        return "gone", "bold red"
    return "absent", ""


def status_line(snap: Snapshot, paused: bool, direction: str, width: int = 80, fleet: tuple = ()) -> Text:
    """One line: presence, controller, receivers, ε, T_N, verdict, passivity, time, link direction.
    ``fleet``: the fleet's vehicle ids when there are several (the line says which one is selected)."""
    t = Text(no_wrap=True, overflow="ellipsis")
    if paused:
        t.append(" PAUSED ", style="bold black on yellow")
        t.append(f" {snap.vehicle_id} ", style="bold reverse")
    else:
        t.append(f" wavehil {snap.vehicle_id} ", style="bold reverse")
    if len(fleet) > 1 and snap.vehicle_id in fleet:
        t.append(f" {fleet.index(snap.vehicle_id) + 1}/{len(fleet)}", style="bold cyan")
    for role, label in ROLE_LABELS:
        sym, style = role_state(snap, role)
        t.append(" " + sym, style=style)
        t.append(label)
    t.append(" │ ", style="dim")
    ctrl = snap.controller or snap.ground_controller
    if ctrl == "naive":
        t.append("NAIVE", style="bold white on red")
    elif ctrl:
        t.append("PASSIVE", style="bold green")
    else:
        t.append("no loop", style="dim")
    if snap.receiver_down or snap.receiver_up:
        rx = {snap.receiver_up or DASH, snap.receiver_down or DASH}
        t.append(" " + (rx.pop() if len(rx) == 1 else f"{snap.receiver_up or DASH}/{snap.receiver_down or DASH}"))
    t.append(f" ε{num(snap.epsilon, '{:g}')} T_N{num(snap.period_ms, '{:g}')}ms")
    t.append(" │ ", style="dim")
    verdict = snap.verdict or DASH
    t.append(
        verdict,
        style="bold green" if verdict in ("ok", "bounded") else ("dim" if verdict == DASH else "bold white on red"),
    )
    t.append(" │ ", style="dim")
    if snap.alarm.latched:
        t.append("ALARM", style="bold white on red")
    elif snap.lemma_checks:
        t.append("passive✓", style="green")
    else:
        t.append("passive?", style="dim")
    t.append(f" │ ⇄{direction}")
    return t


def naive_banner(snap: Snapshot) -> Text | None:
    ctrl = (snap.controller, snap.ground_controller)
    if "naive" not in ctrl:
        return None
    where = " and ".join(w for w, c in zip(("vehicle", "ground"), ctrl) if c == "naive")
    return Text(
        f" NAIVE controller ({where}): NOT passive — delay can destabilise it.  m: back to passive ",
        style="bold white on red",
        justify="center",
        no_wrap=True,
        overflow="ellipsis",
    )


def alarm_banner(snap: Snapshot) -> Text | None:
    a = snap.alarm
    if not a.latched:
        return None
    more = f" (+{a.count - 1} more)" if a.count > 1 else ""
    return Text(
        f" ⚠ PASSIVITY VIOLATED (latched): {a.first}{more}  —  A: acknowledge ",
        style="bold white on dark_red",
        no_wrap=True,
        overflow="ellipsis",
    )


def failsafe_active(snap: Snapshot) -> bool:
    return snap.failsafe not in ("", "none")


def failsafe_text(snap: Snapshot, short: bool = False) -> tuple[str, str]:
    """(text, style) of the vehicle's link-loss failsafe state: ``FAILSAFE HOLD (no downlink 2.3 s)``
    (``short``: ``FAILSAFE HOLD 2.3 s``), ``link quiet 0.8 s`` before it engages, ``link ok``."""
    silence = num(snap.link_silence_s, "{:.1f}")
    if failsafe_active(snap):
        name = snap.failsafe.upper()
        return (
            f"FAILSAFE {name} {silence} s" if short else f"FAILSAFE {name} (no downlink {silence} s)",
            "bold white on red",
        )
    if snap.failsafe == "none":
        if math.isfinite(snap.link_silence_s) and snap.link_silence_s >= QUIET_S:
            return f"link quiet {silence} s", "bold yellow"
        return "link ok", "green"
    return (f"failsafe {DASH}" if short else f"failsafe {DASH} (not reported)"), "dim"


def failsafe_banner(snap: Snapshot) -> Text | None:
    if not failsafe_active(snap):
        return None
    does = FAILSAFE_DOES.get(snap.failsafe, "")
    text, _ = failsafe_text(snap)
    return Text(
        f" ⚠ {text}{' — ' + does if does else ''} · 5: faults ",
        style="bold white on dark_orange3",
        justify="center",
        no_wrap=True,
        overflow="ellipsis",
    )


def page_bar(current: str, pages, message: str = "", error: bool = False) -> Text:
    """Page tabs, then the latest operator message (so it is seen from every page)."""
    t = Text(no_wrap=True, overflow="ellipsis")
    for k, (name, title) in enumerate(pages, 1):
        style = "bold reverse" if name == current else "dim"
        t.append(f" {k} {title} ", style=style)
        t.append(" ")
    if message:
        t.append("│ ", style="dim")
        t.append(message, style="bold red" if error else "green")
    else:
        t.append("│ ? help", style="dim")
    return t


# --------------------------------------------------------------------------- vehicle
def vehicle_clock(snap: Snapshot) -> str:
    """The vehicle panel's subtitle: the vehicle clock."""
    return f"t {num(snap.vehicle_t_s, '{:.1f}')} s"


def vehicle_panel(snap: Snapshot, width: int = 34) -> Text:
    n, e, d = snap.position
    vn, ve, vd = snap.velocity
    r, p, y = snap.attitude
    t = Text(no_wrap=True, overflow="crop")
    t.append("N ", style="bold")
    t.append(num(n, "{:+7.2f}"))
    t.append("  E ", style="bold")
    t.append(num(e, "{:+7.2f}"))
    t.append("  D ", style="bold")
    t.append(num(d, "{:+7.2f}"))
    t.append(" m\n")
    t.append(f"v {num(vn, '{:+6.2f}')} {num(ve, '{:+6.2f}')} {num(vd, '{:+6.2f}')} m/s\n")
    t.append(f"φ {num(deg(r), '{:+6.1f}')}° θ {num(deg(p), '{:+6.1f}')}° ψ {num(deg(y), '{:+7.1f}')}°\n")
    bar_w = max(width - 17, 4)
    tmax = snap.thrust_max_n if snap.thrust_max_n > 0 else 1.0
    for i, thrust in enumerate(snap.thrust):
        sat = bool(snap.saturated & (1 << i))
        t.append(f"T{i + 1} ")
        t.append(bar(thrust / tmax, bar_w), style="bold red" if sat else "green")
        t.append(f" {num(thrust, '{:4.2f}')}N")
        t.append(" SAT" if sat else "    ", style="bold white on red" if sat else "")
        t.append("\n")
    verdict = snap.verdict or DASH
    t.append("verdict ")
    t.append(
        verdict,
        style="bold green" if verdict in ("ok", "bounded") else ("dim" if verdict == DASH else "bold white on red"),
    )
    t.append("  ")
    t.append(*failsafe_text(snap, short=True))  # the vehicle clock is the panel's subtitle
    t.append("\n")
    sp = snap.setpoint
    if sp is not None:
        t.append(f"sp {sp[0]:+6.2f} {sp[1]:+6.2f} {sp[2]:+6.2f} ψ {deg(sp[3]):+.0f}°", style="yellow")
    else:
        t.append("sp –", style="dim")
    t.append("\n")
    t.append(*reference_text(snap))
    return t


def reference_text(snap: Snapshot) -> tuple[str, str]:
    """The shaped reference the loop flies now (one 34-column line, like the setpoint's), and
    while the shaper is still under way how far it has to go to the setpoint."""
    ref, sp = snap.reference, snap.setpoint
    if ref is None:
        return "ref –", "dim"
    if sp is not None:
        to_go = math.dist(ref[:3], sp[:3])
        yaw_to_go = abs(math.remainder(sp[3] - ref[3], math.tau))
        if to_go >= 0.01 or yaw_to_go >= 0.01:
            return f"ref {ref[0]:+6.2f} {ref[1]:+6.2f} {ref[2]:+6.2f} →{to_go:.1f}m", "cyan"
    return f"ref {ref[0]:+6.2f} {ref[1]:+6.2f} {ref[2]:+6.2f} ψ {deg(ref[3]):+.0f}°", "dim"


# --------------------------------------------------------------------------- tracking
SERIES = (
    ("N", 1, 5, 1.0, "m", 0.5),
    ("E", 2, 6, 1.0, "m", 0.5),
    ("D", 3, 7, 1.0, "m", 0.5),
    ("ψ", 4, 8, 180.0 / math.pi, "°", 10.0),
)
LABEL_W = 13


def series_plot(snap: Snapshot, channel: int, width: int, height: int, window_s: float = 30.0) -> list:
    """One channel (0 N, 1 E, 2 D, 3 ψ): actual (cyan) and setpoint (yellow) over the last
    ``window_s`` seconds, with the current values in a label column.  Rows of (text, style) runs."""
    name, col, sp_col, scale, unit, min_span = SERIES[channel]
    rows = snap.series
    plot_w = max(width - LABEL_W, 1)
    canvas = Canvas(plot_w, height)
    act_now = sp_now = math.nan
    ylim = (math.nan, math.nan)
    if rows.shape[0]:
        t = rows[:, 0]
        act = rows[:, col] * scale
        sp = rows[:, sp_col] * scale
        t1 = t[-1]
        xlim = (t1 - window_s, t1)
        ylim = nice_limits(np.concatenate((act, sp)), min_span)
        canvas.plot(t, sp, xlim, ylim, "yellow")
        canvas.plot(t, act, xlim, ylim, "bold cyan")
        act_now, sp_now = act[-1], sp[-1]
    labels = [
        [(f"{name} ", "bold"), (num(act_now, "{:+7.2f}"), "cyan"), (unit, "")],
        [("sp", "dim"), (num(sp_now, "{:+7.2f}").rjust(7), "yellow"), (unit, "")],
        [(f"{num(ylim[1], '{:+.1f}')}..{num(ylim[0], '{:+.1f}')}", "dim")],
    ]
    out = []
    for i, line in enumerate(canvas.runs()):
        lab = labels[i] if i < len(labels) and (height > 2 or i < 2) else []
        out.append(fit_runs(lab, LABEL_W) + line)
    return out


def track_plot(snap: Snapshot, width: int, height: int, waypoints=(), active: int = -1, track_s: float = 60.0) -> list:
    """Top-down N–E map (north up, east right): track, setpoint, waypoints, vehicle heading.
    Rows of (text, style) runs; the last row is a scale legend."""
    rows = snap.series
    if rows.shape[0]:
        rows = rows[rows[:, 0] >= rows[-1, 0] - track_s]
    n, e = (rows[:, 1], rows[:, 2]) if rows.shape[0] else (np.zeros(0), np.zeros(0))
    xs = [e]
    ys = [n]
    sp = snap.setpoint
    if sp is not None:
        xs.append(np.array([sp[1]]))
        ys.append(np.array([sp[0]]))
    if waypoints:
        wp = np.asarray(waypoints, dtype=float)
        xs.append(wp[:, 1])
        ys.append(wp[:, 0])
    xs.append(np.array([0.0]))
    ys.append(np.array([0.0]))
    canvas = Canvas(width, max(height - 1, 1))
    xlim, ylim = equal_limits(np.concatenate(xs), np.concatenate(ys), canvas.w, canvas.h)
    if sp is not None and rows.shape[0]:
        canvas.plot(rows[:, 6], rows[:, 5], xlim, ylim, "yellow")
    canvas.plot(e, n, xlim, ylim, "cyan")
    canvas.mark(0.0, 0.0, xlim, ylim, "H", "dim")
    for k, w in enumerate(waypoints):
        style = "bold black on magenta" if k == active else "magenta"
        canvas.mark(w[1], w[0], xlim, ylim, str((k + 1) % 10) if len(waypoints) <= 10 else "∘", style)
    if sp is not None:
        canvas.mark(sp[1], sp[0], xlim, ylim, "✚", "bold yellow")
    if e.size:
        canvas.mark(e[-1], n[-1], xlim, ylim, heading_arrow(snap.attitude[2]), "bold white")
    span = xlim[1] - xlim[0]
    foot = fit_runs([(f"↑N →E  {span:.1f} m across  H home ✚ sp", "dim")], width)
    return canvas.runs() + [foot]


# --------------------------------------------------------------------------- link
def _link_cells(v: LinkView | None) -> list:
    """Cells of one direction, each a list of (text, style) runs."""
    if v is None:
        return [[(DASH, "dim")]] * 8
    spread = v.delay_p99_ms - v.delay_p50_ms
    return [
        [(f"{num(v.delay_ms, '{:.0f}')} │ {num(v.delay_p50_ms, '{:.1f}')} / {num(v.delay_p99_ms, '{:.1f}')}", "")],
        [(f"{num(v.jitter_ms, '{:.0f}')} │ p99−p50 {num(spread, '{:.1f}')}", "")],
        [
            (
                f"{num(100 * v.loss, '{:.1f}')} │ 5 s {num(100 * v.loss_window, '{:.1f}')}  "
                f"all {num(100 * v.loss_total, '{:.1f}')}",
                "",
            )
        ],
        [(f"loss {v.loss_dropped}  blk {v.blackout_dropped}  queue {v.queue_dropped}", "")],
        [("ACTIVE", "bold white on red")] if v.blackout_active else [("no", "dim")],
        [(f"reord {v.reordered}  dup {v.duplicated}  corrupt {v.corrupted}", "")],
        [(f"{v.in_flight}", "")],
        [(f"{v.sent} / {v.delivered}", "")],
    ]


LINK_ROWS = (
    "delay ms cfg│p50/p99",
    "jitter ms cfg│meas",
    "loss % cfg│meas",
    "drops",
    "blackout",
    "order/copies",
    "in flight",
    "sent / deliv",
)


def _grid(rows, widths, styles=None) -> Text:
    """Rows of cells (each a list of runs) as fixed-width columns (cheaper than a Rich Table)."""
    t = Text(no_wrap=True, overflow="ellipsis")
    for r, cells in enumerate(rows):
        if r:
            t.append("\n")
        for c, (cell, w) in enumerate(zip(cells, widths)):
            fitted = fit_runs(cell, w) if c < len(widths) - 1 else cell
            for chunk, style in fitted:
                t.append(chunk, style=style or (styles[c] if styles else None) or None)
            if c < len(widths) - 1:
                t.append(" ")
    return t


def link_panel(snap: Snapshot, last_cmd: dict | None = None) -> Text:
    up = _link_cells(snap.links.get("up"))
    down = _link_cells(snap.links.get("down"))
    rows = [[[("", "")], [("uplink (veh→gnd)", "bold")], [("downlink (gnd→veh)", "bold")]]]
    rows += [[[(label, "bold")], a, b] for label, a, b in zip(LINK_ROWS, up, down)]
    rows.append(
        [
            [("rejected", "bold")],
            [(f"{snap.ground_rejected} at ground" if snap.ledgers else DASH, "")],
            [("(vehicle: not reported)", "dim")],
        ]
    )
    if last_cmd:
        rows.append(
            [[("last command", "bold")], [(last_cmd.get("up", ""), "cyan")], [(last_cmd.get("down", ""), "cyan")]]
        )
    return _grid(rows, (20, 28, 28))


def direction_selector(direction: str) -> Text:
    t = Text(no_wrap=True, overflow="ellipsis")
    t.append("applies to (u): ")
    for d in ("both", "up", "down"):
        t.append(f" {d} ", style="bold black on cyan" if d == direction else "dim")
        t.append(" ")
    return t


# --------------------------------------------------------------------------- passivity
def _ledger_row(v: LedgerView | None) -> list:
    if v is None:
        return [[(DASH, "dim")]] * 5
    margin = v.margin
    if not v.checked:
        mark = [(f"not checked ({v.receiver or DASH})", "dim")]
    elif math.isfinite(margin) and margin >= -1e-9 * max(1.0, abs(v.known)):
        mark = [(f"✓ {v.receiver}", "green")]
    else:
        mark = [(f"✗ {v.receiver}", "bold white on red")]
    star = "*" if v.excess else " "
    return [
        [(num(x, fmt).rjust(11), "")] for x, fmt in ((v.sent, "{:.6g}"), (v.known, "{:.6g}"), (v.emitted, "{:.6g}"))
    ] + [[(num(margin, "{:.4g}").rjust(10) + star, "")], mark]


def passivity_panel(snap: Snapshot) -> Text:
    head = [
        [(h.rjust(w) if k else h, "bold")]
        for k, (h, w) in enumerate(
            (("energy", 9), ("sent E_s", 11), ("known K", 11), ("emitted E_e", 11), ("K − E_e", 11), ("receiver", 8))
        )
    ]
    rows = [head]
    for d in ("up", "down"):
        rows.append([[(d, "bold")]] + _ledger_row(snap.ledgers.get(d)))
    lemma = snap.lemma1_margin
    ok = math.isfinite(lemma) and lemma >= -1e-6
    verdict = (
        [("≥ 0 ✓", "green")] if ok else ([("≥ 0 ✗", "bold white on red")] if snap.lemma_checks else [(DASH, "dim")])
    )
    rows.append(
        [
            [("storage V", "bold")],
            [(num(snap.storage, "{:.4g}").rjust(11), "")],
            [("Lemma 1".rjust(11), "bold")],
            [(num(lemma, "{:.4g}").rjust(11), "")],
            [(" " * 6, "")] + verdict,
            [(f"{snap.lemma_checks} checks", "dim")],
        ]
    )
    rows.append(_monitor_row(snap))
    if any(v.excess for v in snap.ledgers.values()):
        rows.append([[("", "")], [("* E_e > K when checking began: it must not grow", "dim")]])
    return _grid(rows, (9, 11, 11, 11, 11, 20))


def _monitor_row(snap: Snapshot) -> list:
    """The monitors' row (wavehil.shared.monitors): the Lemma 1 margin's running minimum, its
    increment over the last window and the smallest over windows without a saturated rotor, and the
    time the rotors spent saturated."""
    low = snap.lemma1_window_min
    style = "bold white on red" if math.isfinite(low) and low < -1e-6 else ""
    return [
        [("min / Δ", "bold")],
        [(num(snap.lemma1_margin_min, "{:.4g}").rjust(11), "")],
        [(num(snap.lemma1_window_increment, "{:.4g}").rjust(11), "")],
        [(num(low, "{:.4g}").rjust(11), style)],
        [(f"/{snap.lemma1_window_s:g} s".rjust(11), "dim")],
        [(f"rotors sat {num(snap.rotor_saturated_s, '{:.2f}')} s", "bold red" if snap.rotor_saturated_s > 0 else "")],
    ]


def alarm_panel(snap: Snapshot) -> Text:
    a = snap.alarm
    if a.latched:
        t = Text("⚠ VIOLATED (latched) ", style="bold white on red")
        t.append(f" first: {a.first}", style="bold red")
        if a.count > 1:
            t.append(f"\n  {a.count} violations, last: {a.last}", style="red")
        t.append("\n  A acknowledges and re-arms", style="dim")
        return t
    if a.count:
        return Text(
            f"✓ no violation since acknowledgement #{a.acknowledged} ({a.count} before; last: {a.last})", style="yellow"
        )
    if snap.lemma_checks:
        return Text("✓ no violation since the dashboard started", style="green")
    return Text("waiting for vehicle status…", style="dim")


def loop_settings_text(loop) -> str:
    """The run's reference shaper, air and sensor noise (from its loop configuration), one line."""
    if loop is None:
        return ""
    if loop.shaper:
        shaper = (
            f"shaper {loop.shape_speed_h:g} m/s {loop.shape_accel_h:g} m/s² h, "
            f"{loop.shape_speed_v:g} m/s {loop.shape_accel_v:g} m/s² v"
        )
    else:
        shaper = "shaper off"
    sensors = f"  sensors {loop.sensor_noise}" if loop.noisy else ""
    judged = "" if loop.lemma1_judged else " (Lemma 1 not judged)"
    if loop.calm:
        return shaper + "  air calm" + sensors + judged
    parts = []
    if any(loop.wind):
        parts.append("wind " + ",".join(f"{x:g}" for x in loop.wind) + " m/s")
    if loop.gusts:
        parts.append(f"{len(loop.gusts)} gust{'s' if len(loop.gusts) > 1 else ''}")
    if loop.turbulence != "none":
        parts.append(f"{loop.turbulence} turbulence")
    return shaper + "  air " + ", ".join(parts) + sensors + judged


def process_panel(snap: Snapshot, loop=None) -> Text:
    t = Text(no_wrap=True, overflow="ellipsis")
    desc = {
        "vehicle": f"controller {snap.controller or DASH}  rx {snap.receiver_down or DASH}  model {snap.model or DASH}",
        "ground": f"controller {snap.ground_controller or DASH}  rx {snap.receiver_up or DASH}",
        "netem": "impairment shim",
    }
    for role, _ in ROLE_LABELS:
        sym, style = role_state(snap, role)
        age = snap.heard_age_s.get(role, math.inf)
        state, state_style = role_word(snap, role)
        t.append(f"{sym} ", style=style)
        t.append(f"{role:<8}", style="bold")
        t.append(f"{state:<8}", style=state_style or None)
        heard = "never heard" if not math.isfinite(age) else "heard < 1 s" if age < 1.0 else f"heard {age:.0f} s ago"
        t.append(f"{heard:<15}", style="dim" if age < STALE_S else "yellow")
        t.append(desc[role] + "\n")
    playout = f"  playout D {snap.playout_d}" if snap.playout_d else ""
    t.append(
        f"ε {num(snap.epsilon, '{:g}')}  T_N {num(snap.period_ms, '{:g}')} ms{playout}  "
        f"vehicle step late p99 {num(snap.step_late_p99_us / 1e3, '{:.2f}')} ms"
    )
    settings = loop_settings_text(loop)
    if settings:
        t.append("\n" + settings, style="dim")
    others = sorted(r for r in snap.presence if "." not in r and r not in ("vehicle", "ground", "netem"))
    if others:
        t.append(f"\nalso: {', '.join(others)}", style="dim")
    return t


def events_panel(snap: Snapshot, lines: int = 4) -> Text:
    ev = list(snap.events)[-lines:]
    if not ev:
        return Text("no events yet", style="dim")
    return Text("\n".join(ev), no_wrap=True, overflow="ellipsis")


def _ago(seconds: float) -> str:
    if not math.isfinite(seconds):
        return DASH
    seconds = max(seconds, 0.0)
    if seconds < 60:
        return f"{seconds:.0f} s ago"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min ago"
    return f"{seconds / 3600:.1f} h ago"


def faults_panel(snap: Snapshot, lines: int = 6) -> Text:
    """The failsafe state and blackouts now, then the newest ``lines`` fault-history entries
    (newest last), each with the vehicle clock and how long ago it was received."""
    t = Text(no_wrap=True, overflow="ellipsis")
    t.append("now ", style="bold")
    t.append(*failsafe_text(snap))
    for d, label in (("up", "uplink"), ("down", "downlink")):
        v = snap.links.get(d)
        if v is not None and v.blackout_active:
            t.append("  ")
            t.append(f"{label} BLACKOUT", style="bold white on red")
    faults = list(snap.faults)[-max(lines, 0) :] if lines > 0 else []
    if not faults:
        t.append("\nno faults since the dashboard started", style="dim")
        return t
    hidden = len(snap.faults) - len(faults)
    if hidden:
        t.append(f"  (+{hidden} older)", style="dim")
    for f in faults:
        t.append(f"\nt {num(f.vehicle_t_s, '{:.1f}', 6)} s {_ago(snap.now - f.t):>10}  ", style="dim")
        t.append(f.text, style=FAULT_STYLES.get(f.level, ""))
    return t


def waypoint_panel(waypoints, active: int, name: str, dwell_s: float, lines: int = 6) -> Text:
    t = Text(no_wrap=True, overflow="ellipsis")
    if not waypoints:
        t.append("no waypoints: r square, o circle, 8 figure-8, a adds the form's setpoint", style="dim")
        return t
    state = f"flying {active + 1}/{len(waypoints)}" if active >= 0 else "stopped (w flies the list)"
    t.append(
        f"{name}: {len(waypoints)} points, {dwell_s:g} s each — {state}\n", style="bold magenta" if active >= 0 else ""
    )
    start = max(0, min(active - 1, len(waypoints) - lines)) if active >= 0 else 0
    shown = waypoints[start : start + lines]
    for k, w in enumerate(shown, start):
        style = "bold black on magenta" if k == active else ""
        t.append(
            f"{k + 1:>2} N {num(w[0], '{:+6.2f}')} E {num(w[1], '{:+6.2f}')} D {num(w[2], '{:+6.2f}')} "
            f"ψ {num(deg(w[3]), '{:+4.0f}')}°",
            style=style,
        )
        if k < start + len(shown) - 1:
            t.append("\n")
    return t


# --------------------------------------------------------------------------- fleet
def fleet_banner(fleet: FleetSnapshot) -> Text | None:
    """The fleet alarm: every vehicle with a latched passivity alarm or an engaged failsafe."""
    alarmed, failsafes = fleet.alarmed, fleet.failsafes
    if not alarmed and not failsafes:
        return None
    parts = [f"vehicle {v} PASSIVITY VIOLATED" for v in alarmed]
    parts += [f"vehicle {v} FAILSAFE {fleet.vehicle(v).failsafe.upper()}" for v in failsafes]
    return Text(
        f" ⚠ FLEET: {' · '.join(parts)}  —  v/V select, 6 fleet ",
        style="bold white on dark_red",
        no_wrap=True,
        overflow="ellipsis",
    )


def _ledger_mark(v: LedgerView | None) -> tuple[str, str]:
    """One character for a direction's receiver ledger: ✓ holds, ✗ overdrawn, · not checked, – unknown."""
    if v is None or not math.isfinite(v.margin):
        return DASH, "dim"
    if not v.checked:
        return "·", "dim"
    if v.margin >= -1e-9 * max(1.0, abs(v.known)):
        return "✓", "green"
    return "✗", "bold white on red"


def _link_cell(v: LinkView | None) -> list:
    """Measured median delay and 5 s loss of one direction, ``201ms 10%``."""
    if v is None:
        return [(DASH, "dim")]
    loss = v.loss_window if math.isfinite(v.loss_window) else v.loss_total
    style = "bold white on red" if v.blackout_active else ""
    return [(f"{num(v.delay_p50_ms, '{:.0f}')}ms {num(100 * loss, '{:.0f}')}%", style)]


def _fleet_failsafe(snap: Snapshot) -> tuple[str, str]:
    silence = num(snap.link_silence_s, "{:.1f}")
    if failsafe_active(snap):
        return f"{snap.failsafe.upper()} {silence}s", "bold white on red"
    if snap.failsafe == "none":
        if math.isfinite(snap.link_silence_s) and snap.link_silence_s >= QUIET_S:
            return f"quiet {silence}s", "bold yellow"
        return "ok", "green"
    return DASH, "dim"


FLEET_COLUMNS = (("", 4), ("N E D fleet m", 17), ("err", 4), ("up ms loss", 10), ("down", 10), ("ldg", 3))
FLEET_COLUMNS += (("failsafe", 10), ("alarm", 5), ("vgn", 3))


def fleet_table(fleet: FleetSnapshot, selected: int) -> Text:
    """One row per vehicle: id (▶ selected), position in the fleet frame, distance to its setpoint,
    each direction's measured delay and loss, its ledgers (up, down), failsafe, alarm, processes."""
    rows = [[[(h, "bold")] for h, _ in FLEET_COLUMNS]]
    for vid in fleet.ids:
        s = fleet.vehicle(vid)
        n, e, d = fleet.fleet_position(vid)
        sel = vid == selected
        err = math.dist(s.position, s.setpoint[:3]) if s.setpoint is not None else math.nan
        up, down = (_ledger_mark(s.ledgers.get(k)) for k in ("up", "down"))
        if s.alarm.latched:
            alarm = ("ALARM", "bold white on red")
        elif s.lemma_checks:
            alarm = ("ok", "green")
        else:
            alarm = (DASH, "dim")
        procs = [role_state(s, role) for role, _ in ROLE_LABELS]
        rows.append(
            [
                [(f"{'▶' if sel else ' '}{vid:>3}", "bold black on cyan" if sel else "bold")],
                [(f"{num(n, '{:+5.1f}')} {num(e, '{:+5.1f}')} {num(d, '{:+5.1f}')}", "bold" if sel else "")],
                [(num(err, "{:.2f}"), "")],
                _link_cell(s.links.get("up")),
                _link_cell(s.links.get("down")),
                [up, down],
                [_fleet_failsafe(s)],
                [alarm],
                procs,
            ]
        )
    return _grid(rows, tuple(w for _, w in FLEET_COLUMNS))


def fleet_map_plot(fleet: FleetSnapshot, selected: int, width: int, height: int) -> list:
    """Top-down N–E map of the whole fleet in the fleet frame (home + local; north up, east right):
    every vehicle's track and setpoint, its home (H) and its id's last digit where it is now,
    the selected one highlighted and a vehicle in alarm or failsafe in red.  Rows of (text, style)
    runs; the last row is a legend."""
    canvas = Canvas(width, max(height - 1, 1))
    xs, ys, drawn = [], [], []
    for vid in fleet.ids:
        s = fleet.vehicle(vid)
        hn, he, _ = fleet.home(vid)
        rows = s.series
        n = rows[:, 1] + hn if rows.shape[0] else np.zeros(0)
        e = rows[:, 2] + he if rows.shape[0] else np.zeros(0)
        sp = None if s.setpoint is None else (s.setpoint[0] + hn, s.setpoint[1] + he)
        now = fleet.fleet_position(vid)
        xs += [e, np.array([he, now[1]])]
        ys += [n, np.array([hn, now[0]])]
        if sp is not None:
            xs.append(np.array([sp[1]]))
            ys.append(np.array([sp[0]]))
        drawn.append((vid, s, (hn, he), n, e, sp, now))
    xlim, ylim = equal_limits(np.concatenate(xs), np.concatenate(ys), canvas.w, canvas.h)
    for vid, _s, _home, n, e, _sp, _now in drawn:
        canvas.plot(e, n, xlim, ylim, "bold cyan" if vid == selected else "cyan")
    for _vid, _s, home, *_ in drawn:
        canvas.mark(home[1], home[0], xlim, ylim, "H", "dim")
    for vid, _s, _home, _n, _e, sp, _now in drawn:
        if sp is not None:
            canvas.mark(sp[1], sp[0], xlim, ylim, "✚", "bold yellow" if vid == selected else "yellow")
    for vid, s, _home, _n, _e, _sp, now in drawn:
        if vid == selected:
            continue  # drawn last, on top
        bad = s.alarm.latched or failsafe_active(s)
        canvas.mark(now[1], now[0], xlim, ylim, str(vid)[-1], "bold white on red" if bad else "bold white")
    for vid, s, _home, _n, _e, _sp, now in drawn:
        if vid == selected:
            bad = s.alarm.latched or failsafe_active(s)
            canvas.mark(now[1], now[0], xlim, ylim, str(vid)[-1], "bold white on red" if bad else "bold black on cyan")
    span = xlim[1] - xlim[0]
    foot = fit_runs([(f"↑N →E  {span:.1f} m across  digit: vehicle (▶ {selected})  H home ✚ sp", "dim")], width)
    return canvas.runs() + [foot]
