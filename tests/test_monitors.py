"""Monitors that can fail (wavehil.shared.monitors, wavehil.vehicle.monitors; docs/theory.md §4.6).

Each check of the energy chain, Lemma 1 and rotor saturation is shown to pass on an honest run and
to fail on a negative control: a receiver that leaks energy, a sampler that over-reports, an ε_b
larger than the gains give.  Tolerances are the module's (ENERGY_RTOL, LEMMA1_ATOL: rounding
allowances); every injected fault is orders of magnitude above them.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from wavehil.app.simulator import SimConfig, Simulation
from wavehil.app.summary import format_summary
from wavehil.netem.model import LinkProfile
from wavehil.shared.monitors import (
    ENERGY_RTOL,
    EnergyInequality,
    Increments,
    Lemma1Window,
    ReceiverLedger,
    SaturationClock,
    window_ticks,
)
from wavehil.shared.receivers import BudgetReceiver
from wavehil.shared.samples import sample_energy
from wavehil.shared.sampling import PassiveSampler

STEP = ((0.5, (0.5, 0.3, -0.5, 0.2)),)  # a modest step, no rotor clipped: honest runs of 3 s
# 80 ms delay, 60 ms uniform jitter, reordering (the jitter_reorder scenario's link): the step clips
# the rotors and the Lemma 1 margin dips below 0 for a while; its final value is positive again
JITTER = LinkProfile(delay_ms=80.0, jitter_ms=60.0, jitter_dist="uniform", reorder=True)


def _run(sim: Simulation) -> dict:
    result = sim.run()
    json.dumps(result.summary)  # JSON-able, as `wavehil sim --out` writes it
    return result.summary


# ------------------------------------------------------------------ the pure checks
def test_energy_inequality_window_catches_what_the_cumulative_slack_hides():
    check = EnergyInequality("x", window_ticks=5)
    for k in range(100):  # a lossy stage: demand 90 % of supply, slack builds up
        assert check.add(0.02 * k, 1.0, 0.9)
    assert check.holds and check.worst_margin == pytest.approx(0.1)
    # one block over-reports by 60 %: the cumulative sum still has 9.4 units of slack
    assert not check.add(2.0, 1.0, 1.6)
    assert check.supply - check.demand == pytest.approx(9.4)  # the cumulative check alone would not see it
    assert check.first is not None and check.first.span == "window"
    assert check.first.excess == pytest.approx((4 * 0.9 + 1.6) - 5 * 1.0)


def test_energy_inequality_cumulative_only_allows_spending_earlier_supply():
    # a receiver may emit in one window what was sent in an earlier one: only prefixes count
    check = EnergyInequality("rx", window_ticks=2, windowed=False)
    for k in range(10):
        assert check.add(k, 1.0, 0.0)
    for k in range(10, 19):
        assert check.add(k, 0.0, 1.0)
    assert check.holds
    assert not check.add(19, 0.0, 1.0 + 1e-6)  # one part in a million over: caught
    assert check.first is not None and check.first.span == "cumulative"


def test_energy_inequality_tolerance_is_rounding_only():
    check = EnergyInequality("x", window_ticks=3)
    assert check.add(0.0, 1.0, 1.0 + 0.5 * ENERGY_RTOL)  # inside the rounding allowance
    assert not check.add(1.0, 1.0, 1.0 + 10 * ENERGY_RTOL)


def test_energy_inequality_windows_do_not_drift_after_large_energies():
    # running window sums after energies 10⁹ times larger: the window is re-added exactly near a violation
    check = EnergyInequality("x", window_ticks=50)
    for k in range(60):
        assert check.add(k, 1e6, 1e6)
    for k in range(60, 300):
        assert check.add(k, 1e-3, 1e-3)  # equality, tick after tick: no false alarm
    assert not check.add(300, 1e-3, 1e-3 * (1 + 1e-6))  # 1e-9 over on window sums of 0.05: caught
    assert check.first is not None and check.first.span == "window"


@pytest.mark.parametrize("bad", [-1e-3, math.nan, math.inf])
def test_energy_inequality_rejects_a_bad_energy_with_a_clear_error(bad):
    check = EnergyInequality("up: x", window_ticks=3)
    with pytest.raises(ValueError, match="up: x: demand must be a finite energy >= 0"):
        check.add(0.0, 1.0, bad)
    with pytest.raises(ValueError, match="window_ticks"):
        EnergyInequality("x", window_ticks=0)
    with pytest.raises(ValueError, match="window"):
        window_ticks(0.0, 0.02)


def test_receiver_ledger_catches_energy_spent_twice_across_a_switch():
    ledger = ReceiverLedger("down")
    assert ledger.observe(0.0, emitted=0.0, known=0.0)
    assert ledger.observe(1.0, emitted=5.0, known=5.0)  # receiver 1 spent what it knew
    # a fresh receiver after a live switch: the next packet hands it the sender's whole E_s (6)
    assert not ledger.observe(2.0, emitted=5.0 + 6.0, known=6.0)
    assert ledger.check.first is not None and ledger.check.first.excess == pytest.approx(5.0)
    hold_last = ReceiverLedger("naive")
    assert hold_last.observe(0.0, emitted=9.0, known=1.0, passive=False)  # no ledger to keep


def test_increments_follow_a_reset():
    inc = Increments()
    assert inc.delta(2.0) == 2.0 and inc.delta(5.0) == 3.0
    assert inc.delta(1.5) == 1.5  # went down: the owner reset and booked 1.5 since
    assert inc.delta(4.0, reset=True) == 4.0


def test_lemma1_window_catches_a_dip_that_the_final_value_hides():
    lemma = Lemma1Window(window_s=0.1)
    t = np.arange(0, 2.0, 0.02)
    margin = 0.5 * t  # growing: the lemma's dissipation
    margin[50:55] -= np.linspace(0.0, 0.3, 5)  # a dip of 0.3 that recovers, total stays positive
    margin[55:] -= 0.3
    for ti, m in zip(t, margin):
        lemma.add(float(ti), float(m))
    assert margin[-1] > 0 and margin.min() >= 0  # the cumulative margin never went negative
    assert not lemma.holds and lemma.first is not None and lemma.first.span == "window"
    assert lemma.min_window_increment < -0.1


def test_lemma1_window_excuses_only_windows_with_a_clipped_rotor():
    lemma = Lemma1Window(window_s=0.1)
    for k in range(20):  # a deficit from the clip at t = 0.1 s on, 0.01 per tick
        lemma.add(0.02 * k, -0.01 * max(k - 4, 0), saturated=(k == 5))
    # the cumulative deficit after the clip is excused, the windows once the clip is out of them are not
    assert lemma.excused > 0 and not lemma.holds
    assert lemma.first is not None and lemma.first.t == pytest.approx(0.2) and lemma.first.span == "window"
    assert lemma.min_margin == pytest.approx(-0.15)


def test_lemma1_window_counts_a_non_finite_margin_and_restarts_on_time_going_back():
    lemma = Lemma1Window(window_s=1.0)
    assert lemma.add(0.0, 0.0) and lemma.add(1.0, 1.0)
    assert lemma.add(0.5, 0.2)  # a restarted vehicle: no increment against the old run's margins
    assert lemma.last_window_increment == 0.0
    assert not lemma.add(2.0, math.nan) and lemma.violations == 1
    with pytest.raises(ValueError, match="Lemma 1 window"):
        Lemma1Window(0.0)


def _lemma_state(lemma: Lemma1Window) -> tuple:
    return tuple(getattr(lemma, name) for name in Lemma1Window.__slots__ if name != "_history") + (
        tuple(lemma._history),
    )


def test_lemma1_add_many_is_add_tick_by_tick_bit_for_bit():
    """The batched flush's Lemma 1 path: the same returns, increments and state as one add per tick,
    through deficits (excused and not), a restart (time going back) and a non-finite margin."""
    rng = np.random.default_rng(7)
    t = [0.02 * k for k in range(300)]
    t[150:] = [0.02 * k for k in range(150)]  # a restarted vehicle
    margin = np.cumsum(rng.normal(0.0, 1e-9, 300)).tolist()
    margin[40:46] = [-1e-6 * k for k in range(6)]  # a dip: cumulative and window deficits
    margin[200] = math.nan
    supply = np.abs(rng.normal(0.0, 10.0, 300)).tolist()
    saturated = (rng.random(300) < 0.05).tolist()
    one, many = Lemma1Window(0.1), Lemma1Window(0.1)
    ok_one, inc_one = [], []
    for k in range(300):
        ok_one.append(one.add(t[k], margin[k], supply[k], saturated=saturated[k]))
        inc_one.append(one.last_window_increment)
    ok_many, inc_many = many.add_many(t, margin, supply, saturated)
    assert ok_many == ok_one and not all(ok_one) and one.excused > 0
    assert np.array_equal(np.array(inc_many), np.array(inc_one), equal_nan=True)
    assert repr(_lemma_state(many)) == repr(_lemma_state(one))


def test_saturation_clock_add_steps_many_is_add_steps_per_tick():
    totals = [0, 0, 3, 3, 7, 7, 7, 8]
    one, many = SaturationClock(), SaturationClock()
    seconds, last = [], 0
    for total in totals:
        one.add_steps(total - last, 0.001)
        last = total
        seconds.append(one.seconds)
    assert many.add_steps_many(totals, 0, 0.001) == seconds
    assert (many.seconds, many.episodes, many._was) == (one.seconds, one.episodes, one._was) and one.episodes == 3
    with pytest.raises(ValueError, match="saturated steps"):
        many.add_steps_many([7, 5], 7, 0.001)  # a count going back
    with pytest.raises(ValueError, match="saturated steps"):
        SaturationClock().add_steps_many([0], 0, 0.0)


def test_saturation_clock_from_steps_and_from_telemetry_masks():
    steps = SaturationClock()
    steps.add_steps(3, 0.001)
    steps.add_steps(0, 0.001)
    steps.add_steps(2, 0.001)
    assert steps.seconds == pytest.approx(0.005) and steps.episodes == 2
    frames = SaturationClock()
    for t, mask in [(0.0, 0), (0.1, 0b0100), (0.2, 0b0100), (0.3, 0), (0.4, 1), (0.5, 0)]:
        frames.add_sample(t, mask)
    assert frames.seconds == pytest.approx(0.3) and frames.episodes == 2


# ------------------------------------------------------------------ honest runs pass
def test_an_honest_run_passes_every_check():
    s = _run(Simulation(SimConfig(duration_s=3.0, setpoints=STEP)))
    mon = s["monitors"]
    assert mon["chain_holds"] and s["ledger_holds"] and s["lemma1_holds"], mon
    for d in ("up", "down"):
        for name, check in mon[d].items():
            assert check["holds"] and check["violations"] == 0, (d, name, check)
    up = mon["up"]
    # the chain of docs/theory.md §3.4, each stage's total at most the one before (rounding aside)
    port, fast = up["fast<=port"]["supply"], up["fast<=port"]["demand"]
    filt, sampled = up["sampled<=filtered"]["supply"], up["sampled<=filtered"]["demand"]
    assert sampled <= filt * (1 + ENERGY_RTOL) and filt <= fast * (1 + ENERGY_RTOL)
    assert fast <= port * (1 + ENERGY_RTOL) and sampled > 0
    assert s["rotor_saturated_s"] == 0.0 and s["lemma1_margin_min"] >= 0.0


# ------------------------------------------------------------------ negative controls
class LeakyReceiver(BudgetReceiver):
    """Emits 20 % more than the budget allows (and books what it emitted, honestly)."""

    def _emit(self, j: int):
        out = super()._emit(j)
        leaked = [1.2 * x for x in out]
        self.ledger.emitted += sample_energy(leaked) - sample_energy(out)
        return leaked


@pytest.mark.parametrize("direction", ["up", "down"])
def test_a_receiver_that_leaks_energy_fails_its_direction(direction):
    sim = Simulation(SimConfig(duration_s=3.0, setpoints=STEP))
    node = sim.ground_node if direction == "up" else sim.vehicle_node
    node.rx = LeakyReceiver(4)
    s = _run(sim)
    mon = s["monitors"]
    assert not s["ledger_holds"] and not mon["chain_holds"]
    assert not mon[direction]["emitted<=sent"]["holds"]
    other = "down" if direction == "up" else "up"
    assert mon[other]["emitted<=sent"]["holds"]
    if direction == "down":
        assert not mon["down"]["emitted<=known"]["holds"]  # the vehicle sees it alone, as in real time
    assert any("MONITOR" in e["text"] for e in s["events"])
    print(direction, {k: v["first_violation"] for k, v in mon[direction].items()})


class OverReportingSampler(PassiveSampler):
    """A sampler that sends 5 % more amplitude than its input supports, and books it as sampled."""

    __slots__ = ()

    def sample_block(self, fast):
        honest = super().sample_block(fast)
        louder = 1.05 * honest
        self.sent_energy += float(np.vdot(louder, louder) - np.vdot(honest, honest))
        return louder


def test_a_sampler_that_over_reports_fails_the_uplink_chain():
    cfg = SimConfig(duration_s=3.0, setpoints=STEP)
    sim = Simulation(cfg)
    v = sim.vehicle_node
    v.sampler = OverReportingSampler(4, cfg.loop.step_s, cfg.ratio, v.sampler.aa_filter)
    s = _run(sim)
    up = s["monitors"]["up"]
    # the receivers' ledgers still hold (what was sent is what is announced) ...
    assert up["emitted<=sent"]["holds"] and s["monitors"]["down"]["emitted<=sent"]["holds"]
    # ... but the sampled energy exceeds what the filter passed on, block by block
    assert not up["sampled<=filtered"]["holds"]
    assert up["sampled<=filtered"]["first_violation"]["span"] in ("window", "cumulative")
    assert not s["ledger_holds"]
    print(up["sampled<=filtered"])


def test_a_sender_that_sends_more_than_its_sampler_fails_sent_le_sampled():
    sim = Simulation(SimConfig(duration_s=2.0, setpoints=STEP))
    sender = sim.vehicle_node.sender
    honest_frame = sender.frame

    def louder(j, t, values, **kw):
        return honest_frame(j, t, 1.05 * np.asarray(values), **kw)

    sender.frame = louder
    s = _run(sim)
    assert not s["monitors"]["up"]["sent<=sampled"]["holds"] and not s["ledger_holds"]


def test_an_epsilon_b_the_gains_do_not_give_breaks_lemma1():
    sim = Simulation(SimConfig(duration_s=3.0, setpoints=STEP))
    loop = sim.vehicle
    honest = loop.layout.epsilon_b
    loop.layout = dataclasses.replace(loop.layout, epsilon_b=4.0 * honest)  # λ_min(diag k_(j,1)) is 1
    s = _run(sim)
    lemma = s["monitors"]["lemma1"]
    assert s["rotor_saturated_s"] == 0.0  # no clipped rotor to excuse it
    assert not s["lemma1_holds"] and lemma["violations"] > 0 and lemma["margin_min"] < 0
    assert s["ledger_holds"]  # the energy chain is not what broke
    print(lemma)


# ------------------------------------------------------------------ the new user's item (issue #13)
def test_the_monitors_are_not_blind():
    """Issue #13, "the monitors": ledger_holds covered the receivers only, lemma1_margin_min was the
    final value, rotor saturation was never reported.  Fails before the monitors (no such keys)."""
    cfg = SimConfig(duration_s=3.0, setpoints=((1.0, (1.0, 0.5, -1.0, 0.3)),), up=JITTER, down=JITTER)
    result = Simulation(cfg).run()
    s = result.summary
    # the rotors clip after the step, and it is reported in the summary, its text and the time series
    assert s["rotor_saturated_s"] > 0.0
    text = format_summary(s)
    assert "rotors        saturated" in text and "0.000 s" not in text.split("rotors")[1].split("\n")[0]
    sat = result.rows[:, result.columns.index("rotor_saturated_s")]
    assert sat[-1] == pytest.approx(s["rotor_saturated_s"]) and np.all(np.diff(sat) >= 0)
    # the margin dipped below 0 while they clipped, and the minimum says so though the final value is > 0
    assert s["lemma1_margin_min"] < 0.0 < s["lemma1_margin"]
    assert s["lemma1_holds"]  # every window without a clipped rotor kept Lemma 1
    assert s["monitors"]["lemma1"]["excused_while_saturated"] > 0
    # the sampler chain is part of ledger_holds: an over-reporting sampler turns it False
    sim = Simulation(SimConfig(duration_s=2.0, setpoints=STEP))
    v = sim.vehicle_node
    v.sampler = OverReportingSampler(4, cfg.loop.step_s, cfg.ratio, v.sampler.aa_filter)
    assert sim.run().summary["ledger_holds"] is False
    print(text)


def test_the_lemma1_holds_criterion_passes_and_fails():
    from wavehil.app.criteria import evaluate
    from wavehil.app.scenario import Criteria, Scenario

    sim = Simulation(SimConfig(duration_s=2.0, setpoints=STEP))
    result = sim.run()
    scenario = Scenario("lemma", "", sim.config, Criteria(lemma1_holds=True, lemma1_margin_min=0.0), "<mem>")
    assert evaluate(scenario, result).passed
    result.summary["lemma1_holds"] = False
    result.summary["lemma1_margin_min"] = -0.1  # the running minimum, not the final value, is compared
    ev = evaluate(scenario, result)
    assert [c.criterion for c in ev.failed] == ["lemma1_margin_min", "lemma1_holds"], ev.verdict


# ------------------------------------------------------------------ the dashboard
class _DippingMargin:
    """The synthetic vehicle's endpoint, with its Lemma 1 margin lowered by ``dip`` from ``t_dip`` on."""

    def __init__(self, endpoint, t_dip: float, dip: float) -> None:
        self._endpoint, self.t_dip, self.dip = endpoint, t_dip, dip

    def __getattr__(self, name):
        return getattr(self._endpoint, name)

    def loop_status(self, **fields):
        if fields["time_usec"] / 1e6 >= self.t_dip:
            fields["lemma1_margin"] -= self.dip
        return self._endpoint.loop_status(**fields)


def test_dashboard_alarms_on_a_lemma1_dip_the_cumulative_margin_hides():
    from wavehil.app.dashboard import views
    from wavehil.app.dashboard.model import DashboardState
    from wavehil.app.dashboard.synthetic import SyntheticSystem

    system = SyntheticSystem()
    system.saturated = 0  # Lemma 1 applies throughout
    # the margin grows 0.2/s and is 0.4 at t = 2 s: a dip of 0.3 leaves it > 0, but it fell over the last second
    system.veh = _DippingMargin(system.veh, t_dip=2.0, dip=0.3)
    state = DashboardState()
    frames = system.frames_until(2.1)
    for t, _, payload in (f for f in frames if f[0] < 2.0):
        state.ingest(t, payload)
    assert not state.snapshot(1.99).alarm.latched
    for t, _, payload in (f for f in frames if f[0] >= 2.0):
        state.ingest(t, payload)
    snap = state.snapshot(2.1)
    assert snap.alarm.latched and "Lemma 1 margin fell 0.1" in snap.alarm.first, snap.alarm
    assert snap.alarm.first_t == pytest.approx(2.0)
    assert snap.lemma1_margin_min >= 0 and snap.lemma1_window_min == pytest.approx(-0.1, abs=0.01)  # 0 at t = 0
    assert "min / Δ" in views.passivity_panel(snap).plain


def test_dashboard_adds_up_the_rotor_saturation_time():
    from wavehil.app.dashboard import views
    from wavehil.app.dashboard.model import DashboardState
    from wavehil.app.dashboard.synthetic import SyntheticSystem, fill_state

    system = SyntheticSystem()  # rotor 3 at its limit all along
    state = DashboardState()
    fill_state(state, system, 2.0)
    snap = state.snapshot(2.0)
    assert snap.rotor_saturated_s == pytest.approx(2.0, abs=0.05)
    assert "rotors sat 2.00 s" in views.passivity_panel(snap).plain
    assert not snap.alarm.latched  # a margin that keeps growing: saturation alone is no violation


# ------------------------------------------------------------------ real processes
@pytest.mark.system
def test_the_real_time_vehicle_runs_the_monitors(tmp_path):
    """`wavehil up` with a step under delay and loss: the vehicle's chain holds, the running Lemma 1
    minimum and the saturated time are in its summary (the process exits on its own: no sleeps)."""
    import os
    import subprocess
    import sys

    from tests.support import free_base_port, leftover

    base = free_base_port(20000)
    out = tmp_path / "summary.json"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    flags = ["--duration", "8", "--setpoint", "1:1,0.5,-1,0.3", "--delay-ms", "100", "--loss", "0.1"]
    proc = subprocess.run(
        [sys.executable, "-m", "wavehil", "up", "--headless", "--quiet", "--base-port", str(base), "--json", str(out)]
        + flags,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert not leftover(base), "processes left behind"
    assert out.exists(), f"no summary; exit {proc.returncode}\n{proc.stderr[-3000:]}"
    s = json.loads(out.read_text())
    mon = s["monitors"]
    print({k: s.get(k) for k in ("verdict", "ledger_holds", "lemma1_margin_min", "lemma1_holds", "rotor_saturated_s")})
    for d in ("up", "down"):
        print(d, {k: (c["holds"], c["worst_window_margin"]) for k, c in mon[d].items()})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert mon["chain_holds"] and s["ledger_holds"]
    assert mon["up"]["sampled<=filtered"]["demand"] > 0  # the sampler chain was booked
    assert s["lemma1_margin_min"] is not None and s["lemma1_margin_min"] <= s["lemma1_margin"]
    assert s["rotor_saturated_s"] is not None and s["rotor_saturated_s"] >= 0.0
    assert s["lemma1_holds"] is True
    ground = mon["ground"]["up"]["emitted<=known"]
    assert ground["holds"] and ground["supply"] > 0  # the ground's receivers, across switches
