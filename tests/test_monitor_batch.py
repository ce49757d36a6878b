"""The monitors booked in batches (wavehil.shared.monitor_kernels, VehicleMonitors.record / flush) against
the per-tick path (EnergyInequality.add, VehicleMonitors.observe) as the oracle.

The batch path must leave the same state, return the same per-tick answers and give the same
events, summaries and time series, bit for bit: every comparison here is exact equality (no
tolerance), on honest runs and on the negative controls of tests/test_monitors.py that make each
check fail.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from wavehil.app import simulator
from wavehil.app.simulator import SimConfig, Simulation
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import LoopConfig
from wavehil.shared.monitor_kernels import _fsum, energy_add_many
from wavehil.shared.monitors import EnergyInequality
from wavehil.shared.options import ControllerKind

from .test_monitors import JITTER, STEP, LeakyReceiver, OverReportingSampler

_ENERGY_STATE = ("supply", "demand", "ticks", "worst_margin", "worst_window_margin", "_win_s", "_win_d", "_next")


def _same(a: float, b: float) -> bool:
    """Bit for bit (NaN equal to NaN)."""
    return (a != a and b != b) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


def _energy_state(check: EnergyInequality) -> tuple:
    first = None if check.first is None else check.first.as_dict()
    return tuple(getattr(check, k) for k in _ENERGY_STATE) + (check.violations, first, *check._ring_s, *check._ring_d)


def _assert_same_tuple(a: tuple, b: tuple) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, float):
            assert _same(x, y), (a, b)
        else:
            assert x == y, (a, b)


# ------------------------------------------------------------------ the exact sum
@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_exact_sum_is_math_fsum(seed):
    rng = np.random.default_rng(seed)
    partials = np.empty(400)
    for n in (0, 1, 2, 7, 50, 300):
        # magnitudes over 60 decades and both signs: many partials, cancellation, the half-even fix-up
        values = rng.standard_normal(n) * 10.0 ** rng.integers(-30, 30, n)
        assert _same(_fsum(values, partials), math.fsum(values.tolist())), (seed, n)
    for values in ([1e-16, 1.0, 1e16], [1.0, 1e100, 1.0, -1e100], [0.1] * 10, [-0.0, 0.0], [5e-324, 5e-324]):
        assert _same(_fsum(np.array(values), partials), math.fsum(values)), values


# ------------------------------------------------------------------ EnergyInequality
def _energy_stream(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick energies: an equality chain (demand = supply, the exact re-add every tick), a lossy
    stretch (the running sums), over-reports in a few ticks (window violations) and a tripling stage at
    the end (cumulative ones)."""
    supply = rng.exponential(1.0, n) * 10.0 ** rng.integers(-3, 3, n)
    demand = supply.copy()
    lossy = rng.random(n) < 0.4
    demand[lossy] *= rng.uniform(0.5, 1.0, int(lossy.sum()))
    over = rng.random(n) < 0.03
    demand[over] *= 1.0 + rng.uniform(1e-8, 0.5, int(over.sum()))
    zero = rng.random(n) < 0.05
    supply[zero] = 0.0
    demand[zero] = 0.0
    supply[-100:] = 100.0  # a stage that triples its input at the end: beyond any slack built up before
    demand[-100:] = 300.0
    return supply, demand


@pytest.mark.parametrize("window,windowed", [(1, True), (3, True), (50, True), (50, False)])
@pytest.mark.parametrize("seed", range(4))
def test_energy_batches_are_the_per_tick_adds(seed, window, windowed):
    rng = np.random.default_rng(seed)
    n = 700
    supply, demand = _energy_stream(rng, n)
    t = np.arange(n) * 0.02
    oracle = EnergyInequality("x", window, windowed=windowed)
    batched = EnergyInequality("x", window, windowed=windowed)
    expect_ok = [oracle.add(float(t[k]), float(supply[k]), float(demand[k])) for k in range(n)]
    expect_demand = []
    replay = EnergyInequality("x", window, windowed=windowed)
    for k in range(n):
        replay.add(float(t[k]), float(supply[k]), float(demand[k]))
        expect_demand.append(replay.demand)
    got_ok: list[bool] = []
    got_demand: list[float] = []
    for lo, hi in ((0, 1), (1, 130), (130, 130), (130, 699), (699, 700)):  # several batches, one empty
        ok, after = energy_add_many(batched, t[lo:hi], supply[lo:hi], demand[lo:hi])
        got_ok += ok.tolist()
        got_demand += after.tolist()
    assert got_ok == expect_ok
    assert got_demand == expect_demand
    _assert_same_tuple(_energy_state(batched), _energy_state(oracle))
    assert oracle.violations > 0 and oracle.first is not None  # the stream does fail, so the counts are compared
    print(window, windowed, oracle.as_dict())


def test_an_energy_batch_with_a_bad_reading_raises_as_the_per_tick_path_does():
    supply = np.array([1.0, 2.0, -1.0, 3.0])
    demand = np.array([0.5, 1.0, 0.0, 1.0])
    t = np.arange(4.0)
    oracle, batched = EnergyInequality("x", 2), EnergyInequality("x", 2)
    with pytest.raises(ValueError, match="supply must be a finite energy") as per_tick:
        for k in range(4):
            oracle.add(float(t[k]), float(supply[k]), float(demand[k]))
    with pytest.raises(ValueError, match="supply must be a finite energy") as batch:
        energy_add_many(batched, t, supply, demand)
    assert str(batch.value) == str(per_tick.value)
    _assert_same_tuple(_energy_state(batched), _energy_state(oracle))  # the two good ticks are booked by both


# ------------------------------------------------------------------ whole runs
def _summary_text(result) -> str:
    summary = dict(result.summary)
    for key in ("wall_s", "realtime_factor"):
        summary.pop(key)
    return json.dumps(summary, sort_keys=True)


def _louder_sender(sim: Simulation) -> None:
    sender = sim.vehicle_node.sender
    honest = sender.frame
    sender.frame = lambda j, t, values, **kw: honest(j, t, 1.05 * np.asarray(values), **kw)


def _over_reporting(sim: Simulation) -> None:
    v = sim.vehicle_node
    v.sampler = OverReportingSampler(4, sim.config.loop.step_s, sim.ratio, v.sampler.aa_filter)


def _epsilon_b(sim: Simulation) -> None:
    loop = sim.vehicle
    loop.layout = dataclasses.replace(loop.layout, epsilon_b=4.0 * loop.layout.epsilon_b)


def _leaky(direction: str):
    def fault(sim: Simulation) -> None:
        node = sim.ground_node if direction == "up" else sim.vehicle_node
        node.rx = LeakyReceiver(4)

    return fault


IMPAIRED = LinkProfile(delay_ms=200, jitter_ms=20, loss=0.1)
RUNS = {
    "default": (SimConfig(duration_s=4.0), None),
    "step, jitter, rotors clipped": (SimConfig(duration_s=3.0, setpoints=STEP, up=JITTER, down=JITTER), None),
    "impaired links": (SimConfig(duration_s=3.0, setpoints=STEP, up=IMPAIRED, down=IMPAIRED, seed=7), None),
    "naive controller": (
        SimConfig(duration_s=2.0, setpoints=STEP, loop=LoopConfig(controller=ControllerKind.NAIVE)),
        None,
    ),
    "leaky uplink receiver": (SimConfig(duration_s=3.0, setpoints=STEP), _leaky("up")),
    "leaky downlink receiver": (SimConfig(duration_s=3.0, setpoints=STEP), _leaky("down")),
    # a monitor fails at 0.52 s, the nodes' failsafe and pause events follow: the merged order is compared
    "leaky uplink receiver, downlink outage": (
        SimConfig(duration_s=4.0, setpoints=STEP, down_schedule=((1.5, {"loss": 1.0}), (2.5, {"loss": 0.0}))),
        _leaky("up"),
    ),
    "over-reporting sampler": (SimConfig(duration_s=3.0, setpoints=STEP), _over_reporting),
    "louder sender": (SimConfig(duration_s=2.0, setpoints=STEP), _louder_sender),
    "epsilon_b too large": (SimConfig(duration_s=3.0, setpoints=STEP), _epsilon_b),
}


@pytest.mark.parametrize("batch_ticks", [simulator.MONITOR_BATCH_TICKS, 7])
@pytest.mark.parametrize("name", list(RUNS))
def test_a_run_with_batched_monitors_is_the_per_tick_run(name, batch_ticks, monkeypatch):
    monkeypatch.setattr(simulator, "MONITOR_BATCH_TICKS", batch_ticks)  # 7: many flushes, mid-window
    config, fault = RUNS[name]
    results = []
    for batch in (False, True):
        sim = Simulation(config, batch_monitors=batch)
        if fault is not None:
            fault(sim)
        results.append(sim.run())
    per_tick, batched = results
    assert _summary_text(batched) == _summary_text(per_tick)
    assert batched.rows.shape == per_tick.rows.shape
    assert np.array_equal(batched.rows, per_tick.rows, equal_nan=True)
    events = [e["text"] for e in per_tick.summary["events"] if "MONITOR" in e["text"]]
    if fault is not None:  # the negative controls do fail, so their events and first violations are compared
        assert events and not (per_tick.summary["monitors"]["chain_holds"] and per_tick.summary["lemma1_holds"])
    print(name, per_tick.summary["monitors"]["chain_holds"], events)


def _lemma_full_state(lemma) -> str:
    from wavehil.shared.monitors import Lemma1Window

    first = None if lemma.first is None else lemma.first.as_dict()
    fields = [getattr(lemma, name) for name in Lemma1Window.__slots__ if name not in ("_history", "first")]
    return repr((fields, first, list(lemma._history), lemma.violations))


@pytest.mark.parametrize("rtol", [0.0, 1e-3])
def test_lemma1_add_many_in_numpy_is_add_tick_by_tick_bit_for_bit(rtol):
    """Batches of a monotone clock (the numpy path) and batches with a restart or a NaN (the per-tick
    fallback), one after the other, against one Lemma1Window.add per tick: the same returns,
    increments and state, including the history carried from one batch to the next."""
    from wavehil.shared.monitor_kernels import lemma1_add_many
    from wavehil.shared.monitors import Lemma1Window

    rng = np.random.default_rng(11)
    one, many = Lemma1Window(0.1, rtol=rtol), Lemma1Window(0.1, rtol=rtol)
    clock = 0.0
    for batch in range(8):
        n = int(rng.integers(1, 40))
        t = [clock + 0.02 * k for k in range(n)]
        clock = t[-1] + 0.02
        margin = (np.cumsum(rng.normal(0.0, 1e-9, n)) - 1e-6 * (rng.random(n) < 0.1)).tolist()  # dips
        if batch == 5:
            t[n // 2 :] = [0.02 * k for k in range(n - n // 2)]  # a restarted vehicle: time goes back
            clock = t[-1] + 0.02
        if batch == 6:
            margin[0] = math.nan
        supply = np.abs(rng.normal(0.0, 1e3, n)).tolist()
        saturated = (rng.random(n) < 0.15).tolist()
        expected, increments = [], []
        for k in range(n):
            expected.append(one.add(t[k], margin[k], supply[k], saturated=saturated[k]))
            increments.append(one.last_window_increment)
        good, inc = lemma1_add_many(many, t, margin, supply, saturated)
        assert good.tolist() == expected
        assert all(_same(a, b) for a, b in zip(inc.tolist(), increments, strict=True))
        assert _lemma_full_state(many) == _lemma_full_state(one)
    assert one.violations > 0 and one.excused > 0  # both branches were taken
