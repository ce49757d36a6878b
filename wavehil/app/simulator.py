"""Deterministic virtual-time simulator: vehicle ⇄ impairment model ⇄ ground station.

One process, as fast as the machine allows, the same pure components the
real-time processes use (docs/architecture.md §2).  Timing per network tick j (t_j = j·T_N,
T_N = N·h), as in docs/theory.md §1.5:

1. the vehicle's passive sampler emits u_s(j) covering ((j−1)T_N, jT_N] (passive
   loop) or the instantaneous v̄(t_j) (naive loop); it is encoded and handed to the
   uplink impairment model;
2. the ground station takes what the uplink delivered by t_j, its receiver emits
   u_c(j), the compensator solves the algebraic loop with (17) against
   r_c(j) = −(1/√T_N)∫x_d over the period (non-causal IPES) and sends v_c(j)
   (passive) — or y_c(j) = H(v̄ − x_d) (naive) — down;
3. the vehicle takes what the downlink delivered by t_j, its receiver emits one
   sample, and the passive hold applies v_p = v_c/√T_N over [t_j, t_j+1)
   (naive: ū = −y_c held);
4. the plant + backstepping loop integrates N RK4 steps of h.

Bytes cross the impairment model: every packet is a MAVLink 2 WAVEHIL_WAVE_SAMPLE
frame, encoded and decoded as in the real-time processes (the codec seam: any object with ``encode(packet) -> bytes`` and
``decode(data, vehicle_id=, direction=) -> WavePacket`` raising
``RejectedFrame``).  The same seed gives the same result, bit for bit.
"""

from __future__ import annotations

import ctypes
import heapq
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import chain

import numpy as np

from wavehil.groundstation.node import WAVE as GROUND_WAVE
from wavehil.groundstation.node import GroundNode
from wavehil.groundstation.setpoint import SetpointSchedule
from wavehil.netem.model import DelayLossTrace, ImpairedLink, LinkProfile, link_seeds
from wavehil.shared import monitor_kernels
from wavehil.shared.config import LoopConfig
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.monitors import EnergyInequality, Increments
from wavehil.shared.options import Verdict
from wavehil.shared.samples import Direction
from wavehil.vehicle.monitors import DEFAULT_WINDOW_S, VehicleMonitors, increments
from wavehil.vehicle.node import WAVE as VEHICLE_WAVE
from wavehil.vehicle.node import VehicleNode
from wavehil.vehicle.params import VehicleConfig
from wavehil.vehicle.quadrotor import CHANNELS, STATUS_NONFINITE, STATUS_SINGULAR

from .metrics import settling_time

# A packet due "at" a tick must be delivered on that tick: j·T_N + delay is computed in
# floating point (0.06 + 0.1 = 0.16000000000000003 > 0.16), so deliveries are taken up to
# 1 ns past the tick.  1 ns is 10⁷ times the rounding error and 10⁻⁷ of a period.
TICK_SLACK_S = 1e-9

#: frames the simulator's codec recalls (MavlinkWaveCodec's ``recall``) until they are decoded: two are written a
#: tick, so frames delayed by up to 128 periods (2.56 s at T_N = 20 ms) fit; once 256 are kept (a longer delay,
#: or lost frames piling up) all are forgotten, and those are decoded in full
CODEC_RECALL = 256

#: ticks the simulator's monitors keep before booking them (Simulation.batch_monitors): bounds the
#: readings held in memory on a long run (about 1 kB per tick kept)
MONITOR_BATCH_TICKS = 4096


# OpenBLAS's thread-count controls, by the names numpy's and scipy's builds export them under
_OPENBLAS_CONTROLS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)
_blas_lock = threading.Lock()
_kernels_loaded = False  # Simulation.run has loaded the tick's kernels in this process
_blas_users = 0
_blas_restore: list[tuple[Callable[[int], object], int]] = []


_controls_seen: tuple[int, list[tuple[Callable[[], int], Callable[[int], object]]]] | None = None


def _openblas_thread_controls() -> list[tuple[Callable[[], int], Callable[[int], object]]]:
    """(get, set) of the thread count of every OpenBLAS loaded in this process (none found: empty).

    Scanning the process's mappings costs about a millisecond, every run: the result is kept until a
    module is imported (the way a library brings its own OpenBLAS in).  One it missed would only leave
    that library's threads as they are: the sums are the same on any number of threads."""
    global _controls_seen
    modules = len(sys.modules)
    if _controls_seen is not None and _controls_seen[0] == modules:
        return _controls_seen[1]
    controls = _scan_openblas_thread_controls()
    _controls_seen = (modules, controls)
    return controls


def _scan_openblas_thread_controls() -> list[tuple[Callable[[], int], Callable[[int], object]]]:
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line})
    except OSError:  # not Linux: leave BLAS as it is
        return []
    controls = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _OPENBLAS_CONTROLS:
            if hasattr(lib, get_name) and hasattr(lib, set_name):
                get, set_ = getattr(lib, get_name), getattr(lib, set_name)
                get.restype, get.argtypes = ctypes.c_int, []
                set_.restype, set_.argtypes = None, [ctypes.c_int]
                controls.append((get, set_))
                break
    return controls


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with OpenBLAS on one thread, then restore its thread count.

    The loop's BLAS calls are dot products of 3 to 80 numbers (the sampler's, the hold's and the
    errors' energies): a second BLAS thread never helps them, while its pool costs every call
    about a microsecond more, and on a loaded machine its spinning worker takes a core from the
    loop (measured: the default run at 24x real time instead of 62x under a load average of 4).
    One thread computes the same sums (OpenBLAS splits only vectors far longer than these).
    Nested and concurrent runs share one setting; the last to leave restores it.
    """
    global _blas_users
    with _blas_lock:
        if _blas_users == 0:
            _blas_restore.clear()
            for get, set_ in _openblas_thread_controls():
                n = get()
                if n != 1:
                    set_(1)
                    _blas_restore.append((set_, n))
        _blas_users += 1
    try:
        yield
    finally:
        with _blas_lock:
            _blas_users -= 1
            if _blas_users == 0:
                for set_, n in _blas_restore:
                    set_(n)
                _blas_restore.clear()


@dataclass(frozen=True)
class VerdictLimits:
    """Thresholds that turn a trajectory into a verdict."""

    fly_away_m: float = 25.0  # distance from the setpoint that counts as lost
    tilt_rad: float = 1.2  # |roll| or |pitch| beyond this: lost attitude
    diverging_m: float = 3.0  # last-quarter error above this and twice the middle half's: diverging
    tracking_m: float = 0.5  # final error above this: bounded but not tracking


@dataclass(frozen=True)
class SimConfig:
    """Everything a virtual-time run needs: the loop (:class:`~wavehil.shared.config.LoopConfig`), the
    network and the run.  Validated at construction."""

    duration_s: float = 30.0
    setpoints: tuple[tuple[float, tuple[float, float, float, float]], ...] = ()
    start: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    loop: LoopConfig = field(default_factory=LoopConfig)
    up: LinkProfile = field(default_factory=LinkProfile)
    down: LinkProfile = field(default_factory=LinkProfile)
    up_schedule: tuple = ()  # ((t_s, LinkProfile | dict of changes), ...) per direction
    down_schedule: tuple = ()
    up_trace: DelayLossTrace | None = None  # replay of a recorded delay/loss trace
    down_trace: DelayLossTrace | None = None
    seed: int = 0
    telemetry_period_s: float | None = None  # rows of the time series; None: every T_N
    vehicle: VehicleConfig | None = None  # quadrotor parameters; None: the defaults at the loop's h
    vehicle_id: int = 1
    limits: VerdictLimits = field(default_factory=VerdictLimits)
    # a real-time run's deliveries ((seq, tick), ...), see DeliveryReplay; None: the link's own timing
    up_deliveries: tuple | None = None
    down_deliveries: tuple | None = None
    monitor_window_s: float = DEFAULT_WINDOW_S  # sliding window of the monitors (wavehil.shared.monitors)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration must be a finite positive number of seconds, got {self.duration_s!r}")
        if not isinstance(self.loop, LoopConfig):
            raise ValueError(f"loop must be a LoopConfig, got {type(self.loop).__name__}")
        if self.vehicle is not None and abs(self.vehicle.step_s - self.loop.step_s) > 1e-15:
            raise ValueError(f"vehicle step h={self.vehicle.step_s} s differs from the loop's {self.loop.step_s} s")
        tel = self.telemetry_period / self.loop.period_s
        if not (math.isfinite(self.telemetry_period) and self.telemetry_period > 0) or abs(tel - round(tel)) > 1e-9:
            raise ValueError(
                f"telemetry period {self.telemetry_period_s!r} s must be a positive whole multiple of "
                f"T_N={self.loop.period_s} s"
            )
        start = np.asarray(self.start, dtype=float)
        if start.shape != (4,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start must be 4 finite values (N, E, D, yaw), got {self.start!r}")
        self.up.validate()
        self.down.validate()

    @property
    def telemetry_period(self) -> float:
        return self.telemetry_period_s if self.telemetry_period_s is not None else self.loop.period_s

    @property
    def period_s(self) -> float:
        """T_N."""
        return self.loop.period_s

    @property
    def ratio(self) -> int:
        """N = T_N / h."""
        return self.loop.ratio

    @property
    def scattering_gain(self) -> float:
        return self.loop.scattering_gain


@dataclass
class RunResult:
    """Summary (JSON-able dict) and time series (column names + 2-D array)."""

    summary: dict
    columns: list[str]
    rows: np.ndarray

    def write(self, out_dir) -> None:
        """Write ``timeseries.csv`` (pandas-readable) and ``summary.json`` into ``out_dir``."""
        os.makedirs(out_dir, exist_ok=True)
        np.savetxt(
            os.path.join(out_dir, "timeseries.csv"),
            self.rows,
            delimiter=",",
            header=",".join(self.columns),
            comments="",
            fmt="%.9g",
        )
        with open(os.path.join(out_dir, "summary.json"), "w") as fh:
            json.dump(self.summary, fh, indent=2)
            fh.write("\n")


COLUMNS = [
    "t",
    "n",
    "e",
    "d",
    "vn",
    "ve",
    "vd",
    "roll",
    "pitch",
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
    "storage_V",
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
    "rotor1",
    "rotor2",
    "rotor3",
    "rotor4",
    # the monitors (wavehil.shared.monitors): saturated time so far, Lemma 1 margin's increment over the
    # last window, and the uplink's plant-port and sampled energy (the sampler chain)
    "rotor_saturated_s",
    "lemma1_window_increment",
    "up_port_energy",
    "up_sampled_energy",
    "error_m",  # last: the recorder and the launcher read the error from the last column
]


_COL_SATURATED = COLUMNS.index("rotor_saturated_s")
_COL_INCREMENT = COLUMNS.index("lemma1_window_increment")
_COL_SAMPLED = COLUMNS.index("up_sampled_energy")


def judge(errors: np.ndarray, limits: VerdictLimits, verdict: Verdict = Verdict.OK) -> Verdict:
    """Turn a tracking-error history into a verdict (shared by both harnesses).

    A hard verdict found during the run (nan, singular, tilt, fly-away) stands.
    Otherwise: fly-away if the error ever exceeded ``fly_away_m``; diverging if the
    last quarter's error exceeds ``diverging_m`` and twice the middle half's;
    bounded (stable but not tracking) if the final error exceeds ``tracking_m``.
    """
    if verdict is not Verdict.OK:
        return verdict
    n = errors.shape[0]
    if n == 0:
        return Verdict.OK
    if not np.all(np.isfinite(errors)):
        return Verdict.NAN
    if errors.max() > limits.fly_away_m:
        return Verdict.FLY_AWAY
    if n >= 8:
        quarter = max(n // 4, 1)
        late = errors[-quarter:].max()
        middle = errors[quarter : n - quarter].max()
        if late > limits.diverging_m and late > 2.0 * middle:
            return Verdict.DIVERGING
    if errors[-1] > limits.tracking_m:
        return Verdict.BOUNDED
    return Verdict.OK


VERDICT_REASONS = {
    Verdict.OK: "stable: bounded and tracking",
    Verdict.BOUNDED: "stable but not tracking: final error above {tracking_m} m",
    Verdict.NAN: "state became NaN/inf",
    Verdict.SINGULAR: "a g_(j,i) lost full row rank (thrust or tilt out of range)",
    Verdict.TILT: "attitude beyond {tilt_rad} rad",
    Verdict.FLY_AWAY: "more than {fly_away_m} m from the setpoint",
    Verdict.DIVERGING: "tracking error grew to more than {diverging_m} m in the last quarter of the run",
}


def verdict_text(verdict: Verdict, limits: VerdictLimits) -> str:
    return verdict.value + ": " + VERDICT_REASONS[verdict].format(**limits.__dict__)


@dataclass(frozen=True)
class _Replayed:
    payload: bytes


class DeliveryReplay:
    """Offer each packet at the ticks a real-time run's receiver took it in.

    ``rows`` are the ``(seq, tick)`` pairs a vehicle or ground process logged
    (``wavehil.shared.runtime.DeliveryLog``).  The simulated link still runs (same seeds,
    so its counters are the run's), but what the receiver is offered at tick j is
    exactly what the real-time receiver took in at tick j: the packets sent with
    those sequence numbers, re-sent by this simulation.  A tick slip of a loaded
    machine is thereby reproduced rather than guessed at.  A logged sequence number
    this run never sent is counted as ``missing``.
    """

    def __init__(self, rows):
        self.at: dict[int, list[int]] = {}
        for seq, tick in rows:
            self.at.setdefault(int(tick), []).append(int(seq))
        self.rows = sum(len(v) for v in self.at.values())
        self.frames: dict[int, bytes] = {}
        self.offered = 0
        self.missing = 0

    def sent(self, seq: int, frame: bytes) -> None:
        self.frames[seq] = frame

    def due(self, tick: int) -> list[_Replayed]:
        out = []
        for seq in self.at.pop(tick, ()):
            frame = self.frames.get(seq)
            if frame is None:
                self.missing += 1
                continue
            out.append(_Replayed(frame))
        self.offered += len(out)
        return out

    def counts(self) -> dict:
        return {
            "rows": self.rows,
            "offered": self.offered,
            "missing": self.missing,
            "not_reached": sum(len(v) for v in self.at.values()),
        }


def read_deliveries(path: str) -> tuple[tuple[int, int], ...]:
    """The ``seq,tick`` CSV a process wrote with ``--deliveries-file``; ValueError naming the problem."""
    rows = []
    try:
        with open(path) as fh:
            header = fh.readline().strip()
            if header != "seq,tick":
                raise ValueError(f"{path}: not a deliveries file (first line {header[:40]!r}, expected 'seq,tick')")
            for n, line in enumerate(fh, start=2):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                seq, _, tick = line.partition(",")
                try:
                    rows.append((int(seq), int(tick)))
                except ValueError:
                    raise ValueError(f"{path}:{n}: expected two integers 'seq,tick', got {line[:40]!r}") from None
    except OSError as exc:
        raise ValueError(f"cannot read deliveries file {path}: {exc.strerror}") from None
    return tuple(rows)


class Simulation:
    """A configured run; :meth:`run` executes it and returns a :class:`RunResult`.

    A thin shell: the per-tick logic is the :class:`~wavehil.vehicle.node.VehicleNode` and the
    :class:`~wavehil.groundstation.node.GroundNode` the real-time processes run; this class holds
    virtual time, the two impaired links and the record.
    """

    def __init__(self, config: SimConfig, codec=None, batch_monitors: bool = True):
        self.config = config
        # book the monitors in batches (VehicleMonitors.record / flush) instead of per tick (observe):
        # the same verdicts, events and record, bit for bit (tests/test_monitor_batch.py), in less time
        self.batch_monitors = batch_monitors
        cfg = config
        loop = cfg.loop
        # one codec writes and reads every frame here: it recalls the frames it wrote (MavlinkWaveCodec's
        # recall), so a frame a link hands over as it was sent is not unpacked and checked again
        self.codec = (
            codec if codec is not None else MavlinkWaveCodec(CHANNELS, system_id=cfg.vehicle_id, recall=CODEC_RECALL)
        )
        self.period = loop.period_s
        self.ratio = loop.ratio
        self.passive = loop.controller.value == "passive"
        self.epsilon = loop.scattering_gain
        start = np.asarray(cfg.start, dtype=float)
        self.schedule = SetpointSchedule(start, list(cfg.setpoints))
        self.vehicle_node = VehicleNode(
            loop, self.codec, MavEndpoint(cfg.vehicle_id, 1), cfg.vehicle_id, start=start, vehicle=cfg.vehicle
        )
        self.ground_node = GroundNode(loop, self.codec, MavEndpoint(255, 190), cfg.vehicle_id, setpoints=self.schedule)
        self.vehicle = self.vehicle_node.loop
        seeds = link_seeds(cfg.seed)
        self.up_link = ImpairedLink(cfg.up, seed=seeds[0], schedule=cfg.up_schedule, trace=cfg.up_trace)
        self.down_link = ImpairedLink(cfg.down, seed=seeds[1], schedule=cfg.down_schedule, trace=cfg.down_trace)
        self.ledger_violations = 0
        self.fast_energy = 0.0  # ∫|u_p|² dt, the passive sampler's input energy
        self.monitors = VehicleMonitors(self.vehicle_node, cfg.monitor_window_s)
        # the receivers against the far sender, which only a harness that holds both nodes sees
        k = self.monitors.window_ticks
        self.cross = {
            "up": (
                EnergyInequality("up: ground emitted <= vehicle E_s", k, windowed=False),
                Increments(),
                Increments(),
            ),
            "down": (
                EnergyInequality("down: vehicle emitted <= ground E_s", k, windowed=False),
                Increments(),
                Increments(),
            ),
        }
        self.events: list[tuple[float, str]] = []
        self._monitor_events: list[tuple[float, str]] = []  # the batched monitors' events, merged in at the end
        self._cross_pending: list[tuple[float, float, float, float]] = []  # the ledgers (_ledgers) of each tick kept
        self._rows_pending: list[tuple[list[float], int]] = []  # (row, index of its tick in the pending batch)
        self.replay = {
            Direction.UP: None if cfg.up_deliveries is None else DeliveryReplay(cfg.up_deliveries),
            Direction.DOWN: None if cfg.down_deliveries is None else DeliveryReplay(cfg.down_deliveries),
        }

    # the receivers, as the record and the tests know them
    @property
    def rx_up(self):
        return self.ground_node.rx

    @property
    def rx_down(self):
        return self.vehicle_node.rx

    @property
    def rejects(self):
        return self.vehicle_node.rejects.merged(self.ground_node.rejects)

    # ------------------------------------------------------------------ helpers
    def _send(self, link: ImpairedLink, replay: DeliveryReplay | None, j: int, t: float, frames: list[bytes]) -> None:
        for frame in frames:
            link.send(t, frame)
            if replay is not None:
                replay.sent(j, frame)

    @staticmethod
    def _delivered(link: ImpairedLink, replay: DeliveryReplay | None, j: int, t: float, tag: str):
        deliveries = link.deliver(t + TICK_SLACK_S)
        if replay is not None:
            deliveries = replay.due(j)
        return [(tag, item.payload) for item in deliveries] if deliveries else ()

    def _ledgers_hold(self) -> bool:
        tol = 1e-9
        up_ok = self.ground_node.up_emitted_energy <= self.vehicle_node.sent_energy * (1 + tol) + tol
        down_ok = self.vehicle_node.down_emitted_energy <= self.ground_node.sent_energy * (1 + tol) + tol
        return up_ok and down_ok

    def _monitor(self, t: float, margin: float | None = None) -> None:
        """Book tick t into the monitors (after the receive, before the block is integrated);
        ``margin``: the Lemma 1 margin at t if the caller has it."""
        events = self.monitors.observe(t, margin)
        if events:
            self._events(t, events)
        vehicle, ground = self.vehicle_node, self.ground_node
        for d, sent, emitted in (
            ("up", vehicle.sent_energy, ground.up_emitted_energy),
            ("down", ground.sent_energy, vehicle.down_emitted_energy),
        ):
            check, sent_inc, emitted_inc = self.cross[d]
            held = check.holds
            if self.passive and not check.add(t, sent_inc.delta(sent), emitted_inc.delta(emitted)) and held:
                self._events(t, [f"simulator: MONITOR {d} emitted<=sent failed at t={t:.2f} s"])

    def _ledgers(self) -> tuple[float, float, float, float]:
        """(vehicle E_s, ground emitted, ground E_s, vehicle emitted) now: the two ledgers' four sides."""
        vehicle, ground = self.vehicle_node, self.ground_node
        return (
            vehicle.sender.sent_energy,
            ground.rx.wave_ledger.emitted,
            ground.sender.sent_energy,
            vehicle.rx.wave_ledger.emitted,
        )

    def _monitor_record(
        self,
        t: float,
        margin: float,
        supply: float | None = None,
        ledgers: tuple[float, float, float, float] | None = None,
    ) -> None:
        """:meth:`_monitor`'s readings of tick t, booked by :meth:`_monitor_flush`; ``supply`` and
        ``ledgers`` (:meth:`_ledgers`): the loop's supply integral and the ledgers now, if the caller has them."""
        self.monitors.record(t, margin, supply)
        self._cross_pending.append(ledgers if ledgers is not None else self._ledgers())

    def _monitor_flush(self) -> None:
        """Book the ticks kept by :meth:`_monitor_record` as :meth:`_monitor` would have booked each:
        the same checks, events (kept apart, merged by time at the end) and record columns."""
        if not self.monitors.pending:
            return
        booked = self.monitors.flush()
        cross = self._cross_pending[:]  # the list itself stays: _run appends to it through a bound method
        self._cross_pending.clear()
        t = booked.t
        ordered = [(k, 0, text) for k, text in booked.events]
        if self.passive:
            # np.array(cross)'s doubles, from one flat iteration (numpy's discovery of nested tuples costs more)
            columns = np.fromiter(chain.from_iterable(cross), np.float64, 4 * len(cross)).reshape(len(cross), 4)
            for order, (d, sent_col, emitted_col) in enumerate((("up", 0, 1), ("down", 2, 3)), start=1):
                check, sent_inc, emitted_inc = self.cross[d]
                held = check.holds
                sent = increments(sent_inc, np.ascontiguousarray(columns[:, sent_col]))
                emitted = increments(emitted_inc, np.ascontiguousarray(columns[:, emitted_col]))
                good, _ = monitor_kernels.energy_add_many(check, t, sent, emitted)
                bad = np.flatnonzero(~good)
                if held and bad.size:
                    k = int(bad[0])
                    ordered.append((k, order, f"simulator: MONITOR {d} emitted<=sent failed at t={float(t[k]):.2f} s"))
        ordered.sort(key=lambda e: (e[0], e[1]))
        self._monitor_events += [(float(t[k]), text) for k, _, text in ordered]
        # as Python floats once (tolist: each element's float), then one list index per cell
        saturated = booked.saturated_s.tolist()
        increment = booked.lemma1_window_increment.tolist()
        sampled = booked.up_sampled_energy.tolist()
        for row, k in self._rows_pending:
            row[_COL_SATURATED] = saturated[k]
            row[_COL_INCREMENT] = increment[k]
            row[_COL_SAMPLED] = sampled[k]
        self._rows_pending.clear()

    def _merge_monitor_events(self) -> None:
        """Put the batched monitors' events where :meth:`_monitor` would have: after the nodes' events of
        their tick (heapq.merge keeps the first iterable's items first among equal times)."""
        if self._monitor_events:
            self.events = list(heapq.merge(self.events, self._monitor_events, key=lambda e: e[0]))
            self._monitor_events = []

    def monitors_summary(self) -> dict:
        """The summary's ``monitors`` section: the vehicle's checks and the cross checks per direction."""
        out = self.monitors.summary()
        for d, (check, _, _) in self.cross.items():
            out[d]["emitted<=sent"] = check.as_dict()
        out["chain_holds"] = self.monitors.chain_holds and all(c.holds for c, _, _ in self.cross.values())
        return out

    def _events(self, t: float, events: list[str]) -> None:
        for text in events:
            self.events.append((t, text))

    # ------------------------------------------------------------------ run
    def run(self, progress: Callable[[float, float, float], None] | None = None) -> RunResult:
        # Load every compiled kernel a tick calls before the clock starts (numba loads a cached
        # kernel at its first call; no state changes), once per process: the summary's
        # realtime_factor is the loop's speed, the cache's load time is start-up.
        global _kernels_loaded
        if not _kernels_loaded:
            self.vehicle_node.warm_up()
            self.ground_node.warm_up()
            monitor_kernels.warm_up()
            _kernels_loaded = True
        with one_blas_thread():
            return self._run(progress)

    def _run(self, progress: Callable[[float, float, float], None] | None) -> RunResult:
        cfg = self.config
        period = self.period
        vehicle, ground = self.vehicle_node, self.ground_node
        veh = self.vehicle
        up_link, down_link = self.up_link, self.down_link
        up_replay, down_replay = self.replay[Direction.UP], self.replay[Direction.DOWN]
        schedule_value = self.schedule.value_tuple
        sample, ground_tick, receive, advance = vehicle.sample, ground.tick, vehicle.receive, vehicle.advance_block
        reference_values = ground.reference_values
        up_relay, down_relay = up_link.relay, down_link.relay
        setpoint_seen: tuple[float, ...] | None = None
        ticks = int(math.ceil(cfg.duration_s / period - 1e-9))
        tel_every = int(round(cfg.telemetry_period / period))
        rows: list[list[float]] = []
        verdict = verdict_ok = Verdict.OK
        limits = cfg.limits
        tilt, fly_away = limits.tilt_rad, limits.fly_away_m
        passive = self.passive
        wall0 = time.perf_counter()
        last_progress = wall0
        errors: list[float] = []
        target_errors: list[float] = []
        ticks_done = 0
        sqrt, isfinite = math.sqrt, math.isfinite
        batch = self.batch_monitors
        # _monitor_record, in line: the vehicle's monitors keep the tick, the cross checks its ledgers
        record, cross_append, rows_pending = self.monitors.record, self._cross_pending.append, self._rows_pending
        booked_every = MONITOR_BATCH_TICKS
        kept = 0  # ticks recorded since the last flush (the index of the next one in the pending batch)
        tol = 1e-9  # the ledgers' allowance (_ledgers_hold)
        tol1 = 1 + tol
        row_of = self._row
        errors_append, target_append, rows_append = errors.append, target_errors.append, rows.append
        sp_n = sp_e = sp_d = 0.0
        vehicle_sender, ground_sender = vehicle.sender, ground.sender  # a node's sender is its own for its life
        hard_status = STATUS_NONFINITE | STATUS_SINGULAR

        for j in range(ticks + 1):
            t = j * period
            # 1. vehicle → uplink
            frames = sample(j, t)
            # 2. ground station, with what the uplink delivered by t_j (the link's send, then its deliver)
            if up_replay is not None:
                self._send(up_link, up_replay, j, t, frames)
                delivered = self._delivered(up_link, up_replay, j, t, GROUND_WAVE)
            else:
                got = up_relay(t, frames, t + TICK_SLACK_S)
                delivered = [(GROUND_WAVE, got[0])] if len(got) == 1 else [(GROUND_WAVE, p) for p in got]
            out = ground_tick(j, t, delivered)
            if out.events:
                self._events(t, out.events)
            # 3. vehicle ← downlink: the hold for [t_j, t_j+1)
            if down_replay is not None:
                self._send(down_link, down_replay, j, t, out.frames)
                delivered = self._delivered(down_link, down_replay, j, t, VEHICLE_WAVE)
            else:
                got = down_relay(t, out.frames, t + TICK_SLACK_S)
                delivered = [(VEHICLE_WAVE, got[0])] if len(got) == 1 else [(VEHICLE_WAVE, p) for p in got]
            out = receive(j, t, delivered)
            if out.events:
                self._events(t, out.events)
            # the ledgers' four sides, read once for the check, the monitors and the record
            ledgers = (
                vehicle_sender.sent_energy,
                ground.rx.wave_ledger.emitted,
                ground_sender.sent_energy,
                vehicle.rx.wave_ledger.emitted,
            )
            if passive and not (  # _ledgers_hold's test
                ledgers[1] <= ledgers[0] * tol1 + tol and ledgers[3] <= ledgers[2] * tol1 + tol
            ):
                self.ledger_violations += 1
            # the plant's outputs at t_j, once for the monitors and the record
            outputs = vehicle.outputs()
            supply = veh.supply_integral
            margin = supply - (outputs[2] - veh.storage0)
            if batch:
                record(t, margin, supply)
                cross_append(ledgers)
            else:
                self._monitor(t, margin)
            # telemetry at t_j
            z = veh.z.tolist()  # the state as Python floats, once for the record and the verdict
            setpoint = schedule_value(t)
            # the verdict's error: from the reference the loop is commanded (the shaped one), not the target;
            # np.linalg.norm's arithmetic √(d·d), d·d summed in order, on Python floats (the same IEEE operations)
            r = reference_values()
            n, e, dd = z[0] - r[0], z[1] - r[1], z[2] - r[2]
            err = sqrt(n * n + e * e + dd * dd)
            errors_append(err)
            if setpoint is not setpoint_seen:  # the schedule hands out one tuple per entry
                setpoint_seen = setpoint
                sp_n, sp_e, sp_d = (float(x) for x in setpoint[:3])
            n, e, dd = z[0] - sp_n, z[1] - sp_e, z[2] - sp_d
            target_append(sqrt(n * n + e * e + dd * dd))  # for the settling time
            if j % tel_every == 0:
                row = row_of(t, setpoint, err, outputs, margin, z, batch, ledgers)
                rows_append(row)
                if batch:  # its monitor columns are filled in when the tick is booked
                    rows_pending.append((row, kept))
            if batch:
                kept += 1
                if j % booked_every == booked_every - 1:
                    self._monitor_flush()
                    kept = 0
            # verdict checks at t_j (Simulation._check)
            if veh.status & hard_status:  # veh.nonfinite or veh.singular
                verdict = self._check(err, limits)
            else:
                roll, pitch = z[6], z[7]
                if not isfinite(sum(z)) and not all(map(isfinite, z)):  # finite sum ⇒ all finite
                    verdict = Verdict.NAN
                elif abs(roll) > tilt or abs(pitch) > tilt:
                    verdict = Verdict.TILT
                elif err > fly_away:
                    verdict = Verdict.FLY_AWAY
            if verdict is not verdict_ok or j == ticks:
                ticks_done = j
                break
            # 4. integrate the block [t_j, t_j+1)
            self.fast_energy += advance()
            if progress is not None and (j & 63) == 0:
                now = time.perf_counter()
                if now - last_progress > 0.5:
                    last_progress = now
                    progress(t, cfg.duration_s, t / max(now - wall0, 1e-9))
        if batch:
            self._monitor_flush()
        wall = time.perf_counter() - wall0
        if batch:
            self._merge_monitor_events()
        simulated = ticks_done * period
        if rows and rows[-1][0] != simulated:
            rows.append(self._row(simulated, self.schedule.value_tuple(simulated), errors[-1]))
        errors_arr = np.asarray(errors)
        verdict = judge(errors_arr, limits, verdict)
        summary = self._summary(verdict, errors_arr, np.asarray(target_errors), simulated, wall)
        return RunResult(summary, list(COLUMNS), np.asarray(rows, dtype=float))

    def _check(self, err: float, limits: VerdictLimits) -> Verdict:
        veh = self.vehicle
        if veh.nonfinite or not (math.isfinite(veh.z.sum()) or np.isfinite(veh.z).all()):  # finite sum ⇒ all finite
            return Verdict.NAN
        if veh.singular:
            return Verdict.SINGULAR
        roll, pitch = veh.z[6], veh.z[7]
        if abs(roll) > limits.tilt_rad or abs(pitch) > limits.tilt_rad:
            return Verdict.TILT
        if err > limits.fly_away_m:
            return Verdict.FLY_AWAY
        return Verdict.OK

    def _row(
        self,
        t: float,
        setpoint: tuple[float, ...],
        err: float,
        outputs: tuple | None = None,
        margin: float | None = None,
        state: list[float] | None = None,
        monitors_later: bool = False,
        ledgers: tuple[float, float, float, float] | None = None,
    ) -> list[float]:
        """One row of the time series (:data:`COLUMNS`), as Python floats.

        ``state``: the plant's state ``z.tolist()`` if the caller has it; ``monitors_later``: the monitors'
        columns are left 0.0, for the batched monitors to fill in when they book the tick; ``ledgers``:
        :meth:`_ledgers` if the caller has read them."""
        veh = self.vehicle
        vbar, ubar, storage, _ = outputs if outputs is not None else self.vehicle_node.outputs()
        z = state if state is not None else veh.z.tolist()
        up, down = self.up_link.stats, self.down_link.stats
        if margin is None:
            margin = veh.supply_integral - (storage - veh.storage0)
        vehicle, ground, monitors = self.vehicle_node, self.ground_node, self.monitors
        up_sent, up_emitted, down_sent, down_emitted = ledgers if ledgers is not None else self._ledgers()
        if monitors_later:
            saturated = window_increment = sampled = 0.0
        else:
            saturated = monitors.saturation.seconds
            window_increment = monitors.lemma1.last_window_increment
            sampled = monitors.up["sampled<=filtered"].demand
        return [
            t,
            *z[0:9],
            *setpoint,
            *ubar.tolist(),
            *vbar.tolist(),
            storage,
            margin,
            up_sent,
            up_emitted,
            down_sent,
            down_emitted,
            up.delivered,
            up.dropped,
            down.delivered,
            down.dropped,
            vehicle.rejects.total + ground.rejects.total,
            *z[12:16],
            saturated,
            window_increment,
            vehicle.port_energy,
            sampled,
            err,
        ]

    def _summary(self, verdict: Verdict, errors: np.ndarray, target: np.ndarray, simulated: float, wall: float) -> dict:
        cfg = self.config
        veh = self.vehicle
        final_sp = self.schedule.value_at(simulated)
        pos = veh.z[0:3]
        yaw_err = float((veh.z[8] - final_sp[3] + math.pi) % (2 * math.pi) - math.pi)

        def link_dict(link: ImpairedLink) -> dict:
            st = link.stats.as_dict()
            return {k: st[k] for k in ("sent", "delivered", "dropped", "duplicated", "reordered", "corrupted")} | {
                "delay_p50_ms": st.get("delay_p50_ms"),
                "delay_p99_ms": st.get("delay_p99_ms"),
            }

        def clean(x: float):
            return float(x) if math.isfinite(x) else None

        lemma = veh.lemma1_margin if not veh.nonfinite else float("nan")
        last_change = max((t for t, _ in self.schedule.entries if t <= simulated), default=0.0)
        # settling: into the band around the target itself (the pilot's setpoint), not the shaped reference
        settling = settling_time(np.arange(target.size) * self.period, target, last_change) if target.size else None
        ledger = {
            "up": {"sent": self.vehicle_node.sent_energy, "emitted": self.ground_node.up_emitted_energy},
            "down": {"sent": self.ground_node.sent_energy, "emitted": self.vehicle_node.down_emitted_energy},
        }
        monitors = self.monitors_summary()
        ledger_ok = self.passive and self.ledger_violations == 0 and self._ledgers_hold() and monitors["chain_holds"]
        return {
            "duration_s": cfg.duration_s,
            "simulated_s": simulated,
            "controller": cfg.loop.controller.value,
            "receiver": self.rx_up.policy.value,
            "model": cfg.loop.model.value,
            "epsilon": self.epsilon,
            "period_s": self.period,
            "step_s": cfg.loop.step_s,
            "seed": cfg.seed,
            "stable": verdict.stable,
            "verdict": verdict_text(verdict, cfg.limits),
            "final_error_m": clean(float(np.linalg.norm(pos - final_sp[:3]))),
            "max_error_m": clean(float(errors.max())) if errors.size else None,
            "rms_error_m": clean(float(np.sqrt(np.mean(errors**2)))) if errors.size else None,
            "final_yaw_error_rad": clean(yaw_err),
            "settling_time_s": settling,
            "final_position_ned": [clean(x) for x in pos],
            "ledger": ledger,
            "ledger_holds": bool(ledger_ok),
            "lemma1_margin": clean(lemma),
            "lemma1_margin_min": monitors["lemma1"]["margin_min"],
            "lemma1_window_increment_min": monitors["lemma1"]["window_increment_min"],
            # Lemma 1 is a statement about the undisturbed plant: under wind it is not judged (theory §7.2)
            "lemma1_holds": monitors["lemma1"]["holds"] if cfg.loop.lemma1_judged else None,
            "air": cfg.loop.air_dict(),
            "sensors": cfg.loop.sensors_dict(),
            "rotor_saturated_steps": int(veh.saturated_steps),
            "rotor_saturated_s": monitors["rotor_saturated_s"],
            "monitors": monitors,
            "failsafe": self.vehicle_node.failsafe_summary(),
            "packets": {"up": link_dict(self.up_link), "down": link_dict(self.down_link)},
            "rejected": self.rejects.as_dict(),
            "receiver_counts": {"up": self.ground_node.rx.counts(), "down": self.vehicle_node.rx.counts()},
            "events": [{"t": t, "text": text} for t, text in self.events],
            **(
                {"deliveries_replayed": {d.name.lower(): r.counts() for d, r in self.replay.items() if r is not None}}
                if any(r is not None for r in self.replay.values())
                else {}
            ),
            "realtime_factor": simulated / wall if wall > 0 else None,
            "wall_s": wall,
        }


def simulate(config: SimConfig, progress=None, codec=None) -> RunResult:
    """Run one virtual-time simulation (see :class:`Simulation`)."""
    return Simulation(config, codec=codec).run(progress)
