"""``wavehil dashboard``: the Textual terminal dashboard.

Thin shell: the data live in :mod:`wavehil.app.dashboard.model` (built on the feed
thread, handed over as immutable snapshots at ≤ 10 Hz through a latest-wins
slot), the text in :mod:`wavehil.app.dashboard.views`, commands are built and
validated by :class:`~wavehil.app.dashboard.commands.Commands` and published through
the feed.  At 80×24 the panels are five pages (keys 1–5); from 150×40 on the
first four are shown at once, with the fault history (page 5) under the controller.

A fleet of several vehicles (:mod:`wavehil.app.fleet`, fed by
:class:`~wavehil.app.dashboard.feed.FleetZenohFeed`) adds page 6, Fleet: every vehicle on one map
in the fleet frame (home + local position) and a table of their links, ledgers, failsafes and
alarms, with a fleet alarm banner on every page.  One vehicle is *selected* (v / V cycle): pages
1–5 show it and every key of the single-vehicle dashboard operates it, in its own key space
``wavehil/<id>/…`` and its own local frame (setpoints relative to its home).  Each vehicle keeps
its own operator state (:class:`VehicleOps`: last setpoint, waypoint runner, link commands), so
a trajectory flown on one goes on while another is operated.  A fleet of one is today's dashboard.
"""

from __future__ import annotations

import asyncio
import dataclasses
import io
import math
import signal
import time
from collections import deque

from rich.text import Text
from textual import events
from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.message import Message
from textual.screen import ModalScreen
from textual.widgets import Footer, Input, Label, Static

from wavehil.app.flags import CliError
from wavehil.app.fleet import Fleet, fleet_of_flags
from wavehil.groundstation.setpoint import SetpointLimits
from wavehil.groundstation.trajectory import TrajectoryKind
from wavehil.shared.config import LoopConfig, read_loop_config
from wavehil.shared.signing_setup import signing_from_args
from wavehil.shared.supervision import signal_self, watch_parent
from wavehil.shared.transport import Keys, fleet_endpoints, transport_from_args

from . import views
from .commands import Commands, parse_blackout, parse_impairment, parse_setpoint_fields
from .feed import FleetZenohFeed, ZenohFeed
from .fleetmodel import FleetSnapshot
from .model import Snapshot
from .waypoints import PRESET_DWELL_S, WaypointRunner, preset_waypoints
from .widgets import Plot, TextPanel

PAGES = (
    ("flight", "Flight"),
    ("link", "Link"),
    ("passivity", "Passivity"),
    ("command", "Command"),
    ("faults", "Faults"),
)
FLEET_PAGE = ("fleet", "Fleet")  # page 6, only with a fleet of several vehicles
NUDGE_M = 0.5
NUDGE_YAW_DEG = 15.0
DELAY_STEP_MS = 50.0
DIRECTIONS = ("both", "up", "down")

#: Every key: (binding keys, action, what it does, footer label or "").  The help screen and
#: the README table are generated from this list.
KEYMAP: tuple[tuple[str, str, str, str], ...] = (
    ("q,ctrl+c", "quit", "quit (closes the Zenoh session)", "Quit"),
    ("question_mark,f1", "help", "help: this list of keys", "Help"),
    ("p", "pause", "pause / resume the view (data keep arriving)", "Pause"),
    ("1", "page('flight')", "page Flight: vehicle, N–E map, N/E/D/ψ vs setpoint", ""),
    ("2", "page('link')", "page Link: per-direction link stats + impairment form", ""),
    ("3", "page('passivity')", "page Passivity: energy ledgers, V, Lemma 1, processes", ""),
    ("4", "page('command')", "page Command: setpoint form, waypoints, controller", ""),
    ("5", "page('faults')", "page Faults: failsafe state, fault history (failsafe, peers, blackouts, rejects)", ""),
    ("6", "page('fleet')", "page Fleet (a fleet only): every vehicle on one map, links, ledgers, failsafes", ""),
    ("v", "select_vehicle(1)", "fleet: select the next vehicle (pages 1–5 and every key act on it)", ""),
    ("V", "select_vehicle(-1)", "fleet: select the previous vehicle", ""),
    ("s", "edit_setpoint", "edit the setpoint (N, E, D m; ψ deg); enter sends", "Setpoint"),
    ("escape", "leave_form", "leave a form / close help", "Leave form"),
    ("up", "nudge(1, 0, 0, 0)", "nudge setpoint north +0.5 m", ""),
    ("down", "nudge(-1, 0, 0, 0)", "nudge setpoint south −0.5 m", ""),
    ("right", "nudge(0, 1, 0, 0)", "nudge setpoint east +0.5 m", ""),
    ("left", "nudge(0, -1, 0, 0)", "nudge setpoint west −0.5 m", ""),
    ("pageup", "nudge(0, 0, -1, 0)", "climb 0.5 m (D − 0.5)", ""),
    ("pagedown", "nudge(0, 0, 1, 0)", "descend 0.5 m (D + 0.5)", ""),
    ("right_square_bracket", "nudge(0, 0, 0, 1)", "yaw +15°", ""),
    ("left_square_bracket", "nudge(0, 0, 0, -1)", "yaw −15°", ""),
    ("h", "home", "go home (the --home setpoint)", "Home"),
    ("r", "preset('square')", "fly the square preset (3 m side around the setpoint, 4 s per corner)", ""),
    ("o", "preset('circle')", "fly the circle preset (radius 1.5 m, 16 points, 1 s each)", ""),
    ("8", "preset('figure8')", "fly the figure-8 preset (3 m north × 1.5 m east, 24 points, 1 s each)", ""),
    ("a", "add_waypoint", "add the form's setpoint to the waypoint list", ""),
    ("w", "fly_waypoints", "fly the waypoint list", ""),
    ("x", "clear_waypoints", "clear the waypoint list", ""),
    ("z", "stop_trajectory", "stop the trajectory (hold the current setpoint)", ""),
    ("u", "cycle_direction", "impairment direction: both → up → down", "Dir"),
    ("i", "edit_impairment", "edit delay ms / jitter ms / loss % / blackout s; enter applies", "Impair"),
    ("plus", "delay_step(1)", "delay +50 ms (selected direction)", ""),
    ("minus", "delay_step(-1)", "delay −50 ms (selected direction)", ""),
    ("g", "burst", "Gilbert–Elliott burst loss (p 5 %, r 30 %: 14 % mean, bursts of 3.3)", ""),
    ("b", "blackout", "blackout for N s (the form's value, default 2 s)", ""),
    ("n", "reset_link", "reset the link to no impairment", ""),
    ("m", "toggle_controller", "switch controller passive ↔ naive (NAIVE is not passive)", "Mode"),
    ("A", "acknowledge", "acknowledge the latched passivity alarm (re-arms it)", ""),
)

_NO_FORM_ACTIONS = {
    "nudge",
    "home",
    "preset",
    "add_waypoint",
    "fly_waypoints",
    "clear_waypoints",
    "stop_trajectory",
    "cycle_direction",
    "delay_step",
    "burst",
    "blackout",
    "reset_link",
    "toggle_controller",
    "acknowledge",
    "page",
    "pause",
    "edit_setpoint",
    "edit_impairment",
    "help",
    "select_vehicle",
}
FLEET_ACTIONS = {"select_vehicle"}  # and page('fleet'): nothing to do without a fleet


def _display_key(keys: str) -> str:
    names = {
        "question_mark": "?",
        "right_square_bracket": "]",
        "left_square_bracket": "[",
        "plus": "+",
        "minus": "-",
        "up": "↑",
        "down": "↓",
        "left": "←",
        "right": "→",
        "pageup": "PgUp",
        "pagedown": "PgDn",
        "escape": "Esc",
        "f1": "F1",
        "ctrl+c": "Ctrl+C",
        "A": "Shift+A",
        "V": "Shift+V",
    }
    return " / ".join(names.get(k, k) for k in keys.split(","))


def keymap_rows() -> list[tuple[str, str]]:
    """(keys as typed, what they do) for every binding, plus the form keys."""
    rows = [(_display_key(k), d) for k, _, d, _ in KEYMAP]
    at = 1 + next(i for i, (k, *_) in enumerate(KEYMAP) if k == "s")  # the form keys follow "s"
    rows.insert(at, ("Enter", "in a form: send the setpoint / apply the impairment / start the blackout"))
    rows.insert(at + 1, ("Tab / Shift+Tab", "next / previous form field"))
    return rows


def keymap_markdown() -> str:
    lines = ["| key | action |", "|---|---|"]
    for k, d in keymap_rows():
        lines.append(f"| `{k}` | {d} |".replace("`|`", "`\\|`"))
    return "\n".join(lines)


class SnapshotReady(Message):
    """A new snapshot waits in the feed's latest-wins slot (posted from the feed thread)."""

    def can_replace(self, message: Message) -> bool:
        return isinstance(message, SnapshotReady)


def help_text() -> Text:
    """The help screen's body: every key, then a note on units and limits."""
    table = Text()
    for k, d in keymap_rows():
        table.append(f"{k:>15}  ", style="bold cyan")
        table.append(d + "\n")
    table.append(
        "\nYaw is typed in degrees; positions are NED metres (D < 0 is up). Setpoints are checked "
        "against the geofence, altitude band and step limit before they are sent; the ground station "
        "checks them again.",
        style="dim",
    )
    return table


class HelpScreen(ModalScreen):
    """Every key (scroll with ↑/↓/PgUp/PgDn; Esc, q or ? closes)."""

    BINDINGS = [Binding("escape,q,question_mark,f1", "close", "close")]

    def compose(self) -> ComposeResult:
        with Vertical(id="help-box"):
            yield Static(Text("wavehil dashboard — keys   (↑/↓ scroll, Esc closes)", style="bold"), id="help-title")
            with VerticalScroll(id="help-scroll"):
                yield Static(help_text(), id="help-body")

    def on_mount(self) -> None:
        self.query_one("#help-scroll").focus()

    def action_close(self) -> None:
        self.app.pop_screen()


class VehicleOps:
    """What the operator has going on one vehicle: its command builder (its key space ``wavehil/<id>/…``,
    its last setpoint), its waypoint runner and timer, the last link commands, the controller asked for."""

    def __init__(self, commands: Commands) -> None:
        self.commands = commands
        self.runner = WaypointRunner()
        self.timer = None
        self.last_link_cmd: dict[str, str] = {}
        self.requested_controller = ""
        self.requested_t = -math.inf

    @property
    def vehicle_id(self) -> int:
        return self.commands.keys.vehicle_id


class DashboardApp(App):
    """The dashboard.  ``feed``: a :class:`~wavehil.app.dashboard.feed.ZenohFeed` or
    :class:`~wavehil.app.dashboard.feed.QueueFeed` (anything with ``keys``, ``state``,
    ``start(notify)``, ``take()``, ``publish(key, payload)``, ``close()``).
    """

    CSS_PATH = "dashboard.tcss"
    TITLE = "wavehil dashboard"
    AUTO_FOCUS = None
    ENABLE_COMMAND_PALETTE = False
    HORIZONTAL_BREAKPOINTS = [(0, "-narrow"), (150, "-wide")]
    VERTICAL_BREAKPOINTS = [(0, "-short"), (40, "-tall")]
    BINDINGS = [Binding(k, a, label or d, show=bool(label)) for k, a, d, label in KEYMAP]

    def __init__(
        self,
        feed,
        limits: SetpointLimits | None = None,
        home=(0.0, 0.0, 0.0, 0.0),
        dwell_scale: float = 1.0,
        handle_signals: bool = False,
        clock=time.monotonic,
        record_frames: bool = False,
        loop: LoopConfig | None = None,
    ) -> None:
        super().__init__()
        self.feed = feed
        self.loop = loop  # the run's loop configuration, when known: its shaper and air are shown
        self.keys = feed.keys
        fleet = getattr(feed, "fleet", None)
        #: the fleet's vehicle ids in order (one id: the single-vehicle dashboard)
        self.fleet_ids: tuple[int, ...] = tuple(fleet.ids) if fleet is not None else (feed.keys.vehicle_id,)
        self.is_fleet = len(self.fleet_ids) > 1
        self.pages = PAGES + ((FLEET_PAGE,) if self.is_fleet else ())
        endpoint = getattr(feed, "command_endpoint", None)  # one signer for every vehicle: one link
        self.ops = {
            vid: VehicleOps(Commands(feed.keys if vid == feed.keys.vehicle_id else Keys(vid), limits, home, endpoint))
            for vid in self.fleet_ids
        }
        self.selected = self.fleet_ids[0]
        self.dwell_scale = float(dwell_scale)
        self.handle_signals = handle_signals
        self.clock = clock
        self.direction = "both"
        self.paused = False
        self.page = "flight"
        self.snapshot = Snapshot(vehicle_id=self.selected)  # the selected vehicle's
        self.fleet_snapshot = FleetSnapshot(
            ids=self.fleet_ids, homes={m.vehicle_id: m.home for m in fleet.members} if fleet is not None else {}
        )
        self.latest = self.snapshot  # the newest snapshot received (a FleetSnapshot with a fleet)
        self._shown = self.snapshot  # the one shown
        self.updates = 0  # snapshots shown
        self.received_updates = 0  # SnapshotReady messages handled
        self.message: tuple[str, bool] = ("", False)
        self.frame_log: deque | None = deque(maxlen=100000) if record_frames else None
        self._closed = False
        self._widgets: dict = {}
        self._last_content: dict = {}
        self._main = None

    # ------------------------------------------------------------------ the selected vehicle
    @property
    def op(self) -> VehicleOps:
        """The selected vehicle's operator state."""
        return self.ops[self.selected]

    @property
    def commands(self) -> Commands:
        return self.op.commands

    @property
    def runner(self) -> WaypointRunner:
        return self.op.runner

    @property
    def last_link_cmd(self) -> dict[str, str]:
        return self.op.last_link_cmd

    @last_link_cmd.setter
    def last_link_cmd(self, value: dict[str, str]) -> None:
        self.op.last_link_cmd = dict(value)

    @property
    def requested_controller(self) -> str:
        return self.op.requested_controller

    @requested_controller.setter
    def requested_controller(self, value: str) -> None:
        self.op.requested_controller = value

    @property
    def requested_t(self) -> float:
        return self.op.requested_t

    @requested_t.setter
    def requested_t(self, value: float) -> None:
        self.op.requested_t = value

    def vehicle_snapshot(self, vehicle_id: int) -> Snapshot:
        """The newest shown snapshot of one vehicle of the fleet."""
        if vehicle_id == self.selected or not self.is_fleet:
            return self.snapshot
        return self.fleet_snapshot.vehicle(vehicle_id)

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield TextPanel(id="status")
        yield TextPanel(id="naive-banner")
        yield TextPanel(id="alarm-banner")
        yield TextPanel(id="failsafe-banner")
        yield TextPanel(id="fleet-banner")
        yield TextPanel(id="pages")
        with Vertical(id="body"):
            with Vertical(id="page-flight", classes="page -current"):
                with Horizontal(id="flight-top"):
                    yield TextPanel(id="vehicle", classes="panel")
                    yield Plot("track", id="track", classes="panel")
                with Vertical(id="series", classes="panel"):
                    for k in range(4):
                        yield Plot("series", k, id=f"series-{k}", classes="series")
            with Vertical(id="page-link", classes="page"):
                yield TextPanel(id="link", classes="panel")
                with Vertical(id="impair", classes="panel"):
                    with Horizontal(classes="form-row"):
                        yield Label("delay ms", classes="flabel")
                        yield Input(id="imp-delay", classes="num", compact=True)
                        yield Label("jitter ms", classes="flabel")
                        yield Input(id="imp-jitter", classes="num", compact=True)
                        yield Label("loss %", classes="flabel")
                        yield Input(id="imp-loss", classes="num", compact=True)
                        yield Label("blackout s", classes="flabel")
                        yield Input(id="imp-blackout", classes="num", compact=True, placeholder="2")
                    yield TextPanel(id="imp-dir", classes="msg")
                    yield TextPanel(id="imp-msg", classes="msg")
            with Vertical(id="page-passivity", classes="page"):
                yield TextPanel(id="ledger", classes="panel")
                yield TextPanel(id="alarm", classes="panel")
                yield TextPanel(id="procs", classes="panel")
                yield TextPanel(id="events", classes="panel")
            with Vertical(id="page-command", classes="page"):
                with Vertical(id="sp-panel", classes="panel"):
                    with Horizontal(classes="form-row"):
                        yield Label("N", classes="flabel")
                        yield Input(id="sp-n", classes="num", compact=True)
                        yield Label("E", classes="flabel")
                        yield Input(id="sp-e", classes="num", compact=True)
                        yield Label("D", classes="flabel")
                        yield Input(id="sp-d", classes="num", compact=True)
                        yield Label("ψ°", classes="flabel")
                        yield Input(id="sp-yaw", classes="num", compact=True)
                    yield TextPanel(id="sp-msg", classes="msg")
                    yield TextPanel(id="sp-info", classes="msg")
                yield TextPanel(id="waypoints", classes="panel")
                yield TextPanel(id="mode", classes="panel")
                yield TextPanel(id="faults-wide", classes="panel")  # the full layout's page 5
            with Vertical(id="page-faults", classes="page"):
                yield TextPanel(id="faults", classes="panel")
            with Vertical(id="page-fleet", classes="page"):
                yield Plot("fleet", id="fleet-map", classes="panel")
                yield TextPanel(id="fleet-table", classes="panel")
        yield Footer()

    def _q(self, selector: str, _type=None):
        """A widget of the main screen (cached; works while the help screen is on top)."""
        w = self._widgets.get(selector)
        if w is None:
            w = self._widgets[selector] = self._main.query_one(selector)
        return w

    def _put(self, selector: str, content) -> None:
        """Update a panel only when its content changed (no redraw for identical text)."""
        if self._last_content.get(selector) == content:
            return
        self._last_content[selector] = content
        self._q(selector).set(content)

    def on_mount(self) -> None:
        self._main = self.screen
        titles = {
            "vehicle": "Vehicle",
            "track": "N–E map",
            "series": "N E D ψ vs setpoint (30 s)",
            "link": "Link per direction",
            "impair": "Impairments → shim",
            "ledger": "Passivity ledgers",
            "alarm": "Alarm",
            "procs": "Processes",
            "events": "Events",
            "sp-panel": "Setpoint",
            "waypoints": "Waypoints & presets",
            "mode": "Controller",
            "faults": "Fault history",
            "faults-wide": "Fault history",
            "fleet-map": "Fleet map (N–E, fleet frame: home + local)",
            "fleet-table": "Vehicles",
        }
        for wid, title in titles.items():
            self._q(f"#{wid}").border_title = title
        self._q("#impair").border_subtitle = "i edit · u dir · +/- delay · g burst · b blackout · n reset"
        self._q("#sp-panel").border_subtitle = "s edit · enter send · arrows/PgUp/PgDn/[ ] nudge · h home"
        self._q("#fleet-table").border_subtitle = "v / V select · every key acts on the selected (▶)"
        self._main.set_class(self.is_fleet, "-fleet")
        if self.is_fleet:  # a fleet opens on its fleet page
            self.page = "fleet"
            self._q("#page-flight").set_class(False, "-current")
            self._q("#page-fleet").set_class(True, "-current")
            self._main.set_class(True, "-fleetpage")
        self._refresh_all(self.snapshot)
        self._set_msg("#sp-msg", "")
        self._set_msg("#imp-msg", "")
        if self.handle_signals:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGHUP):
                try:
                    loop.add_signal_handler(sig, self.exit)
                except (NotImplementedError, RuntimeError, ValueError):
                    pass
        self.feed.start(self._notify)

    def _notify(self) -> None:  # feed thread
        self.post_message(SnapshotReady())

    def on_unmount(self) -> None:
        self.close_feed()

    def exit(self, *args, **kwargs) -> None:  # type: ignore[override]
        """Every way out (q, Ctrl+Q, SIGTERM) closes the feed's Zenoh session at once: Textual
        does not always deliver Unmount to the app when it exits from inside."""
        super().exit(*args, **kwargs)
        self.close_feed()

    def export_text(self) -> str:
        """The current screen as plain text (what export_screenshot draws, without styles)."""
        from rich.console import Console

        width, height = self.size
        console = Console(
            width=width,
            height=height,
            file=io.StringIO(),
            force_terminal=True,
            color_system=None,
            record=True,
            legacy_windows=False,
            safe_box=False,
        )
        console.print(self.screen._compositor.render_update(full=True, screen_stack=self._background_screens))
        return console.export_text()

    def close_feed(self) -> None:
        if not self._closed:
            self._closed = True
            self.feed.close()

    # ------------------------------------------------------------------ snapshots
    def on_snapshot_ready(self, _message: SnapshotReady) -> None:
        snap = self.feed.take()
        if snap is None or self._closed or not self.is_running:
            return
        self.received_updates += 1
        self.latest = snap
        if self.paused:
            self._update_status()
            return
        self.show_snapshot(snap)

    def show_snapshot(self, snap: Snapshot | FleetSnapshot) -> None:
        """Render ``snap`` (tests call this directly with deterministic snapshots); a
        :class:`FleetSnapshot` shows the fleet page and the selected vehicle's pages."""
        if isinstance(snap, FleetSnapshot):
            self.fleet_snapshot = snap
            vehicle = snap.vehicle(self.selected)
        else:
            vehicle = snap
        self.snapshot = vehicle
        self._shown = snap
        self.latest = snap if snap.now >= self.latest.now else self.latest
        self.updates += 1
        self._refresh_all(vehicle)
        if self.frame_log is not None:
            t_data = vehicle.vehicle_t_s
            self.call_after_refresh(lambda: self.frame_log.append((time.monotonic(), t_data)))

    @property
    def full_layout(self) -> bool:
        return self.screen.has_class("-wide") and self.screen.has_class("-tall")

    def _visible(self, page: str) -> bool:
        if page == "fleet" or self.page == "fleet":  # the fleet page is shown alone, at any size
            return self.page == page
        return self.page == page or self.full_layout

    def _refresh_all(self, snap: Snapshot) -> None:
        self._update_status()
        naive = views.naive_banner(snap)
        self._q("#naive-banner").set_class(naive is not None, "-on")
        if naive is not None:
            self._put("#naive-banner", naive)
        alarm = views.alarm_banner(snap)
        self._q("#alarm-banner").set_class(alarm is not None, "-on")
        if alarm is not None:
            self._put("#alarm-banner", alarm)
        failsafe = views.failsafe_banner(snap)
        self._q("#failsafe-banner").set_class(failsafe is not None, "-on")
        if failsafe is not None:
            self._put("#failsafe-banner", failsafe)
        if self.is_fleet:
            fleet_alarm = views.fleet_banner(self.fleet_snapshot)
            self._q("#fleet-banner").set_class(fleet_alarm is not None, "-on")
            if fleet_alarm is not None:
                self._put("#fleet-banner", fleet_alarm)
        self._update_pages()
        wp, active = self.runner.waypoints, self.runner.index
        if self._visible("flight"):
            vehicle = self._q("#vehicle")
            self._put("#vehicle", views.vehicle_panel(snap, vehicle.content_size.width or 34))
            vehicle.border_subtitle = views.vehicle_clock(snap)
            self._q("#track", Plot).show(snap, wp, active)
            for k in range(4):
                self._q(f"#series-{k}", Plot).show(snap)
        if self._visible("link"):
            self._put("#link", views.link_panel(snap, self.last_link_cmd))
            self._put("#imp-dir", views.direction_selector(self.direction))
        if self._visible("passivity"):
            self._put("#ledger", views.passivity_panel(snap))
            self._put("#alarm", views.alarm_panel(snap))
            self._put("#procs", views.process_panel(snap, self.loop))
            self._put("#events", views.events_panel(snap))
        if self._visible("command"):
            self._update_command(snap)
        if self._visible("faults"):
            panel = "#faults-wide" if self.full_layout else "#faults"
            height = self._q(panel).content_size.height
            self._put(panel, views.faults_panel(snap, height - 1 if height > 1 else 6))
        if self._visible("fleet"):
            self._q("#fleet-map", Plot).show(self.fleet_snapshot, selected=self.selected)
            self._put("#fleet-table", views.fleet_table(self.fleet_snapshot, self.selected))

    def _update_status(self) -> None:
        fleet = self.fleet_ids if self.is_fleet else ()
        self._put("#status", views.status_line(self.snapshot, self.paused, self.direction, self.size.width, fleet))

    def _update_command(self, snap: Snapshot) -> None:
        lim = self.commands.limits
        cur = self.commands.current_setpoint(snap.setpoint, self.clock())
        info = Text(no_wrap=True, overflow="ellipsis")
        info.append(f"now {cur[0]:+.2f} {cur[1]:+.2f} {cur[2]:+.2f} {math.degrees(cur[3]):+.0f}°", style="yellow")
        info.append(
            f"  fence {lim.geofence_m:g} m  alt {lim.min_altitude_m:g}..{lim.max_altitude_m:g} m  "
            f"step ≤ {lim.max_step_m:g} m",
            style="dim",
        )
        self._put("#sp-info", info)
        r = self.runner
        self._put("#waypoints", views.waypoint_panel(r.waypoints, r.index, r.name or "waypoints", r.dwell_s))
        ctrl = snap.controller or snap.ground_controller or "unknown"
        t = Text(no_wrap=True, overflow="ellipsis")
        t.append("controller ")
        t.append(ctrl.upper(), style="bold white on red" if ctrl == "naive" else "bold green")
        if self.requested_controller and self.requested_controller != ctrl:
            t.append(f"  (requested {self.requested_controller}…)", style="yellow")
        t.append("   m: switch to " + ("passive" if ctrl == "naive" else "naive"), style="dim")
        self._put("#mode", t)

    def _update_pages(self) -> None:
        self._put("#pages", views.page_bar(self.page, self.pages, *self.message))

    def _set_msg(self, selector: str, text: str, error: bool = False) -> None:
        """Show an operator message inline (``selector``) and in the page bar."""
        self._put(selector, Text(text, style="bold red" if error else "green", no_wrap=True, overflow="ellipsis"))
        if text:
            self.message = (text, error)
            self._update_pages()

    def notify_error(self, selector: str, text: str) -> None:
        self._set_msg(selector, "✗ " + text, error=True)
        self.bell()

    # ------------------------------------------------------------------ key plumbing
    def check_action(self, action: str, parameters) -> bool | None:
        in_form = isinstance(self.focused, Input)
        if action == "leave_form":
            return in_form
        if action in _NO_FORM_ACTIONS and in_form:
            return False
        if not self.is_fleet and (action in FLEET_ACTIONS or (action == "page" and tuple(parameters) == ("fleet",))):
            return False
        if isinstance(self.screen, HelpScreen) and action not in ("quit",):
            return False
        return True

    def on_resize(self, _event: events.Resize) -> None:
        if self._main is not None:
            self.call_after_refresh(lambda: self._refresh_all(self.snapshot))

    def _publish(self, cmd: tuple[str, bytes]) -> None:
        key, payload = cmd
        self.feed.publish(key, payload)

    def _show_page(self, page: str) -> None:
        self.page = page
        for name, _ in self.pages:
            self._q(f"#page-{name}").set_class(name == page, "-current")
        self._main.set_class(page == "fleet", "-fleetpage")
        self._refresh_all(self.snapshot)
        self.call_after_refresh(lambda: self._refresh_all(self.snapshot))  # panels sized to the new page

    def action_page(self, page: str) -> None:
        self._show_page(page)

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    def action_pause(self) -> None:
        self.paused = not self.paused
        if not self.paused and self.latest is not self._shown:
            self.show_snapshot(self.latest)
        else:
            self._update_status()

    def action_leave_form(self) -> None:
        self.set_focus(None)

    # ------------------------------------------------------------------ setpoints
    def _send_setpoint(self, build, msg_prefix: str = "sent", op: VehicleOps | None = None) -> bool:
        """Publish what ``build()`` makes (on ``op``'s vehicle, default the selected), or say why not."""
        op = op or self.op
        try:
            cmd = build()
        except ValueError as exc:
            self.notify_error("#sp-msg", str(exc))
            return False
        self._publish(cmd)
        n, e, d, yaw = op.commands.commanded
        who = f"{op.vehicle_id}: " if self.is_fleet else ""
        self._set_msg("#sp-msg", f"✓ {who}{msg_prefix} N {n:+.2f} E {e:+.2f} D {d:+.2f} ψ {math.degrees(yaw):+.1f}°")
        if self._visible("command"):
            self._update_command(self.snapshot)
        return True

    def _fill_form(self, value) -> None:
        n, e, d, yaw = value
        for wid, x in (("sp-n", n), ("sp-e", e), ("sp-d", d), ("sp-yaw", math.degrees(yaw))):
            self._q(f"#{wid}", Input).value = f"{x:g}" if abs(x) >= 1e-9 else "0"

    def action_edit_setpoint(self) -> None:
        if not self._visible("command"):
            self._show_page("command")
        if not any(self._q(f"#{w}", Input).value for w in ("sp-n", "sp-e", "sp-d", "sp-yaw")):
            self._fill_form(self.commands.current_setpoint(self.snapshot.setpoint, self.clock()))
        self._q("#sp-n", Input).focus()

    def form_setpoint(self):
        """The form's setpoint (N, E, D, yaw rad) or ValueError."""
        texts = [self._q(f"#{w}", Input).value for w in ("sp-n", "sp-e", "sp-d", "sp-yaw")]
        return parse_setpoint_fields(*texts)

    def submit_setpoint(self) -> bool:
        now = self.clock()

        def build():
            value = self.form_setpoint()
            return self.commands.setpoint(value, self.commands.current_setpoint(self.snapshot.setpoint, now), now)

        if self.runner.active:
            self._stop_trajectory("stopped by a manual setpoint")
        return self._send_setpoint(build)

    def action_nudge(self, dn: int, de: int, dd: int, dyaw: int) -> None:
        now = self.clock()
        delta = (dn * NUDGE_M, de * NUDGE_M, dd * NUDGE_M, math.radians(dyaw * NUDGE_YAW_DEG))
        self._send_setpoint(lambda: self.commands.nudge(delta, self.snapshot.setpoint, now), "nudged to")

    def action_home(self) -> None:
        now = self.clock()
        if self.runner.active:
            self._stop_trajectory("stopped: going home")
        self._send_setpoint(lambda: self.commands.go_home(self.snapshot.setpoint, now), "home")

    # ------------------------------------------------------------------ trajectories
    def _start_runner(self) -> None:
        """Fly the selected vehicle's runner; it goes on (on that vehicle) when another is selected."""
        op = self.op
        runner, commands = op.runner, op.commands
        now = self.clock()
        cur = commands.current_setpoint(self.snapshot.setpoint, now)
        prev = cur
        for k, w in enumerate(runner.waypoints):  # validate the whole chain before flying it
            try:
                prev = commands.check_setpoint(w, prev)
            except ValueError as exc:
                runner.stop()
                self.notify_error("#sp-msg", f"waypoint {k + 1}: {exc}")
                self._refresh_all(self.snapshot)
                return
        first = runner.start()
        if first is None:
            self.notify_error("#sp-msg", "the waypoint list is empty")
            return
        if op.timer is not None:
            op.timer.stop()
        if self._send_setpoint(lambda: commands.setpoint(first, cur, now), f"{runner.name} 1:", op):
            op.timer = self.set_interval(runner.dwell_s * self.dwell_scale, lambda: self._trajectory_tick(op))
        else:
            runner.stop()
        self._refresh_all(self.snapshot)

    def _trajectory_tick(self, op: VehicleOps | None = None) -> None:
        op = op or self.op
        runner, commands = op.runner, op.commands
        wp = runner.next()
        if wp is None:
            self._stop_trajectory(f"{runner.name} finished", op)
            return
        now = self.clock()
        k = runner.index
        reported = self.vehicle_snapshot(op.vehicle_id).setpoint
        if not self._send_setpoint(
            lambda: commands.setpoint(wp, commands.current_setpoint(reported, now), now),
            f"{runner.name} {k + 1}:",
            op,
        ):
            self._stop_trajectory(op=op)
        self._refresh_all(self.snapshot)

    def _stop_trajectory(self, why: str = "", op: VehicleOps | None = None) -> None:
        op = op or self.op
        op.runner.stop()
        if op.timer is not None:
            op.timer.stop()
            op.timer = None
        if why:
            self._set_msg("#sp-msg", f"{op.vehicle_id}: {why}" if self.is_fleet else why)

    def action_preset(self, name: str) -> None:
        kind = TrajectoryKind.parse(name)
        centre = self.commands.current_setpoint(self.snapshot.setpoint, self.clock())
        self.runner.load(preset_waypoints(kind, centre), kind.value, PRESET_DWELL_S[kind])
        self._start_runner()

    def action_add_waypoint(self) -> None:
        try:
            value = self.form_setpoint()
            prev = (
                self.runner.waypoints[-1]
                if self.runner.name == "waypoints" and self.runner.waypoints
                else self.commands.current_setpoint(self.snapshot.setpoint, self.clock())
            )
            value = self.commands.check_setpoint(value, prev)
        except ValueError as exc:
            self.notify_error("#sp-msg", str(exc))
            return
        if self.runner.active:
            self._stop_trajectory()
        self.runner.add(value)
        self._set_msg("#sp-msg", f"waypoint {len(self.runner.waypoints)} added")
        self._refresh_all(self.snapshot)

    def action_fly_waypoints(self) -> None:
        if self.runner.name != "waypoints":
            self.notify_error("#sp-msg", "no waypoint list (a adds the form's setpoint)")
            return
        self.runner.dwell_s = PRESET_DWELL_S[TrajectoryKind.SQUARE]
        self._start_runner()

    def action_clear_waypoints(self) -> None:
        self._stop_trajectory()
        self.runner.clear()
        self._set_msg("#sp-msg", "waypoints cleared")
        self._refresh_all(self.snapshot)

    def action_stop_trajectory(self) -> None:
        self._stop_trajectory("trajectory stopped" if self.runner.active else "")
        self._refresh_all(self.snapshot)

    # ------------------------------------------------------------------ fleet
    def action_select_vehicle(self, step: int) -> None:
        """Select the next (``step`` 1) or previous (−1) vehicle of the fleet: pages 1–5 show it and
        every key operates it.  The setpoint form is emptied (``s`` fills it from the new one)."""
        ids = self.fleet_ids
        self.selected = ids[(ids.index(self.selected) + step) % len(ids)]
        self.snapshot = self.fleet_snapshot.vehicle(self.selected)
        for wid in ("sp-n", "sp-e", "sp-d", "sp-yaw"):
            self._q(f"#{wid}", Input).value = ""
        self._set_msg("#sp-msg", "")
        self._set_msg("#imp-msg", "")
        self.message = (f"operating vehicle {self.selected} (wavehil/{self.selected}/…)", False)
        self._refresh_all(self.snapshot)

    # ------------------------------------------------------------------ impairments
    def _link(self, build, text: str) -> None:
        try:
            cmd = build()
        except ValueError as exc:
            self.notify_error("#imp-msg", str(exc))
            return
        self._publish(cmd)
        for d in ("up", "down") if self.direction == "both" else (self.direction,):
            self.last_link_cmd[d] = text
        who = f"{self.selected} " if self.is_fleet else ""
        self._set_msg("#imp-msg", f"✓ {who}{self.direction}: {text}")
        self._refresh_all(self.snapshot)

    def action_cycle_direction(self) -> None:
        self.direction = DIRECTIONS[(DIRECTIONS.index(self.direction) + 1) % len(DIRECTIONS)]
        self._update_status()
        self._set_msg("#imp-msg", f"impairments now apply to: {self.direction}")

    def action_edit_impairment(self) -> None:
        if not self._visible("link"):
            self._show_page("link")
        self._q("#imp-delay", Input).focus()

    def submit_impairment(self) -> None:
        def build():
            imp = parse_impairment(
                self._q("#imp-delay", Input).value,
                self._q("#imp-jitter", Input).value,
                self._q("#imp-loss", Input).value,
            )
            self._pending_text = " ".join(
                f"{k.replace('_ms', '')} {v * 100:g}%" if k == "loss" else f"{k.replace('_ms', '')} {v:g}ms"
                for k, v in imp.fields().items()
            )
            return self.commands.impairment(self.direction, imp)

        self._pending_text = ""
        try:
            cmd = build()
        except ValueError as exc:
            self.notify_error("#imp-msg", str(exc))
            return
        self._link(lambda: cmd, self._pending_text)

    def action_delay_step(self, sign: int) -> None:
        links = self.snapshot.links
        dirs = ("up", "down") if self.direction == "both" else (self.direction,)
        known = [links[d].delay_ms for d in dirs if d in links and math.isfinite(links[d].delay_ms)]
        base = max(known) if known else 0.0
        new = min(max(base + sign * DELAY_STEP_MS, 0.0), 10000.0)
        self._link(lambda: self.commands.link(self.direction, delay_ms=new), f"delay {new:g}ms")

    def action_burst(self) -> None:
        self._link(lambda: self.commands.burst(self.direction), "GE burst p5% r30%")

    def action_blackout(self) -> None:
        try:
            seconds = parse_blackout(self._q("#imp-blackout", Input).value)
        except ValueError as exc:
            self.notify_error("#imp-msg", str(exc))
            return
        self._link(lambda: self.commands.blackout(self.direction, seconds), f"blackout {seconds:g}s")

    def action_reset_link(self) -> None:
        self._link(lambda: self.commands.reset_link(self.direction), "reset (no impairment)")

    # ------------------------------------------------------------------ mode / alarm
    def action_toggle_controller(self) -> None:
        """Switch passive ↔ naive; a request not yet confirmed by the loop (3 s) counts as done."""
        now = self.clock()
        reported = self.snapshot.controller or self.snapshot.ground_controller or "passive"
        pending = self.requested_controller if now - self.requested_t < 3.0 else ""
        target = "passive" if (pending or reported) == "naive" else "naive"
        self._publish(self.commands.controller(target))
        self.requested_controller, self.requested_t = target, now
        who = f"vehicle {self.selected} " if self.is_fleet else ""
        self.notify(f"{who}controller → {target.upper()}", severity="warning" if target == "naive" else "information")
        self._refresh_all(self.snapshot)

    def action_acknowledge(self) -> None:
        if self.is_fleet:
            self.feed.state.acknowledge(self.selected)  # the selected vehicle's alarm
        else:
            self.feed.state.acknowledge()

    # ------------------------------------------------------------------ forms
    def on_input_submitted(self, event: Input.Submitted) -> None:
        wid = event.input.id or ""
        if wid.startswith("sp-"):
            self.submit_setpoint()
        elif wid == "imp-blackout":
            self.action_blackout()
        elif wid.startswith("imp-"):
            self.submit_impairment()


# --------------------------------------------------------------------------- entry points
def _home(text: str):
    parts = text.split(",")
    if len(parts) != 4:
        raise ValueError(f"--home expects N,E,D,YAW, got {text!r}")
    vals = tuple(float(x) for x in parts)
    if not all(math.isfinite(x) for x in vals):
        raise ValueError(f"--home must be finite, got {text!r}")
    return vals


def fleet_of_args(args) -> Fleet:
    """The fleet the dashboard shows: ``--fleet FILE`` (a :meth:`Fleet.to_json` file), else
    ``--vehicles`` / ``--spacing`` / ``--vehicle-id``; ValueError saying which flag is wrong."""
    return fleet_of_flags(getattr(args, "fleet", None), args)


def run_dashboard(args) -> int:
    """Run the dashboard against a live system; returns the exit status.

    ``args`` needs the transport flags (:func:`wavehil.shared.transport.add_transport_flags`)
    and may carry the dashboard flags (:func:`wavehil.app.dashboard.add_dashboard_flags`; defaults apply
    when missing).  Blocks until the user quits or SIGTERM/SIGHUP arrives; the Zenoh
    session is closed in every case.  With ``--parent-pid`` (``wavehil up`` passes it)
    the death of that process sends this one SIGTERM (:mod:`wavehil.shared.supervision`).
    """
    try:
        fleet = fleet_of_args(args)
        keys = Keys(fleet.ids[0])
        limits = SetpointLimits(
            getattr(args, "geofence_m", 50.0),
            getattr(args, "max_altitude_m", 30.0),
            getattr(args, "min_altitude_m", -5.0),
            getattr(args, "max_step_m", 100.0),
        )
        home = _home(getattr(args, "home", "0,0,0,0"))
        loop_path = getattr(args, "loop_config", None)
        loop = read_loop_config(loop_path) if loop_path else None
        rate = float(getattr(args, "rate_hz", 10.0))
        if not (math.isfinite(rate) and 0 < rate <= 60):
            raise ValueError(f"--rate-hz must be in (0, 60], got {rate:g}")
        limits.check(home)
        transport = transport_from_args(args, "dashboard")
        if fleet.size > 1 and not (args.connect or args.listen or args.zenoh_mode != "peer"):
            # the local mesh of a fleet: every vehicle's processes listen on their own block of ports
            transport = dataclasses.replace(transport, connect=fleet_endpoints(args.base_port, fleet.size))
        signing = signing_from_args(args)
    except ValueError as exc:  # a SigningKeyError too: the message says how to make a key
        raise CliError(str(exc)) from None
    if fleet.size > 1:
        feed = FleetZenohFeed(fleet, transport, rate_hz=rate, signing=signing)
    else:
        feed = ZenohFeed(keys, transport, rate_hz=rate, signing=signing)
    app = DashboardApp(feed, limits=limits, home=home, handle_signals=True, loop=loop)
    try:
        # the app's SIGTERM handler exits cleanly (closing the Zenoh session)
        watch_parent(getattr(args, "parent_pid", None), signal_self(signal.SIGTERM))
        app.run()
    finally:
        app.close_feed()
    return 0


def main(args) -> int:
    return run_dashboard(args)
