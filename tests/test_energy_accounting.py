"""Energy accounting that survives live switches, restarts and stalls (issue #13 part 3, docs/theory.md §4.5).

Each "tried as a new user would" item has a test here that failed on the code before the fix:

- a live switch of controller, receiver or ε built a fresh receiver with an empty ledger, and the
  next packet handed it the sender's whole cumulative E_s: energy spent twice;
- a restarted ground station's E_s began at 0 while the vehicle kept the old maximum, so the budget
  receiver starved the link;
- after a stall the real-time vehicle resynchronised and sampled the previous block's leftover
  fast samples: energy the plant port never produced.

Tolerances: the nodes' ledgers are compared with the other node's E_s, two float64 sums of the same
samples in the same order, so they agree to a few ulps; 1e-9 relative (plus 1e-12) is far above
that and far below any real double spend (whole samples, 1e-4 and up here).
"""

from __future__ import annotations

import math
import signal
import time
from collections import deque

import numpy as np
import pytest

from wavehil.groundstation.node import GroundNode
from wavehil.groundstation.setpoint import SetpointSchedule
from wavehil.shared.config import LoopConfig
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.receivers import BudgetReceiver, EnergyLedger, HoldLastReceiver, ZeroReceiver, make_receiver
from wavehil.shared.samples import Direction, WavePacket
from wavehil.vehicle.node import VehicleNode
from wavehil.vehicle.quadrotor import CHANNELS

TARGET = (1.0, 0.5, -1.0, 0.3)


def _tol(x: float) -> float:
    return 1e-9 * abs(x) + 1e-12


def _pkt(seq: int, value: float, energy: float, incarnation: int = 0) -> WavePacket:
    return WavePacket(1, Direction.DOWN, seq, 0, (value,), energy, 20000, incarnation)


# ---------------------------------------------------------------------- receiver ledger, unit
@pytest.mark.parametrize("new", ["zero", "budget", "playout"])
def test_a_receiver_built_by_a_switch_inherits_the_ledger(new):
    old = BudgetReceiver(1)
    energy = 0.0
    for j in range(5):  # five samples of energy 1, all emitted
        energy += 1.0
        old.offer(_pkt(j, 1.0, energy))
        old.tick(j)
    assert old.ledger.emitted == old.ledger.sent_known == 5.0
    rx = make_receiver(new, 1, 0).inherit(old)
    assert rx.ledger is old.ledger, "one ledger across the switch"
    # the next packet carries the whole cumulative E_s = 6: only its own sample may be emitted
    rx.offer(_pkt(5, 1.0, 6.0))
    for j in range(5, 15):  # then ten ticks without anything new
        rx.tick(j)
    led = rx.ledger
    assert led.emitted <= led.sent_known == 6.0
    assert led.emitted == pytest.approx(6.0, abs=1e-12)  # the new sample, and nothing spent twice
    # a copy of a packet the old receiver had seen is a duplicate, not fresh energy
    before = rx.duplicates
    rx.offer(_pkt(4, 1.0, 5.0))
    assert rx.duplicates == before + 1


def test_a_naive_leg_is_booked_apart_and_does_not_starve_the_passive_receiver_after_it():
    rx0 = BudgetReceiver(1)
    rx0.offer(_pkt(0, 1.0, 1.0))
    rx0.tick(0)  # the passive loop: 1 known, 1 emitted
    naive = HoldLastReceiver(1).inherit(rx0, apart=True)  # the baseline controller's leg
    naive.offer(_pkt(1, 1.0, 1.0))  # the baseline's sender adds nothing to E_s (signals, not waves)
    for j in range(1, 6):
        naive.tick(j)  # the baseline re-emits its sample five times ...
    assert naive.ledger.margin < 0, "... and its own ledger shows it"
    assert naive.wave_ledger is rx0.ledger
    assert (rx0.ledger.sent_known, rx0.ledger.emitted) == (1.0, 1.0), "the passive ledger is untouched by the leg"
    rx = BudgetReceiver(1).inherit(naive)
    assert rx.ledger is rx0.ledger
    rx.offer(_pkt(6, 2.0, 5.0))  # the passive sender's next wave, of energy 4
    assert rx.tick(6)[0] == 2.0, "emitted in full: the leg left no debt to starve the loop"
    assert rx.ledger.emitted == rx.ledger.sent_known == 5.0
    assert rx.tick(7)[0] == 0.0, "and nothing more than is known"


def test_a_new_sender_incarnation_starts_a_ledger_segment_and_old_frames_are_discarded():
    rx = BudgetReceiver(1)
    for j in range(10):  # incarnation 1 sends 10 samples of energy 1; all emitted
        rx.offer(_pkt(j, 1.0, j + 1.0, incarnation=1))
        rx.tick(j)
    led = rx.ledger
    assert (led.sent_known, led.emitted) == (10.0, 10.0)
    # the sender restarts (incarnation 2): its E_s counts from 0 again
    rx.offer(_pkt(10, 0.5, 0.25, incarnation=2))
    assert led.sent_known == 10.25 and led.segment_base == 10.0 and led.segment_known == 0.25
    assert rx.tick(10)[0] == 0.5, "the restarted sender's sample is emitted in full"
    # a late frame of incarnation 1 is discarded and counted, not taken for a third segment
    rx.offer(_pkt(9, 1.0, 10.0, incarnation=1))
    assert rx.old_incarnation == 1 and led.incarnation == 2 and led.sent_known == 10.25
    assert rx.counts()["old_incarnation"] == 1
    # the new sender's seqs may begin again (no shared epoch): they are not stale
    rx.offer(_pkt(0, 0.5, 0.5, incarnation=2))
    assert rx.tick(11)[0] == 0.5 and led.emitted <= led.sent_known == 10.5


@pytest.mark.parametrize("cls", [ZeroReceiver, BudgetReceiver])
def test_ledger_is_monotone_across_many_restarts(cls):
    rx = cls(1)
    known = []
    j = 0
    for inc in range(1, 6):
        for k in range(4):
            rx.offer(_pkt(k, 1.0, k + 1.0, incarnation=inc))
            rx.tick(j)
            j += 1
            known.append(rx.ledger.sent_known)
            assert rx.ledger.emitted <= rx.ledger.sent_known
    assert known == sorted(known) and known[-1] == 20.0 and rx.ledger.segments == 5


def test_an_out_of_range_incarnation_is_a_clear_error_and_a_bad_frame_a_counted_rejection():
    with pytest.raises(ValueError, match="incarnation"):
        WavePacket(1, Direction.UP, 0, 0, (0.0,), 0.0, 20000, 1 << 32)
    codec = MavlinkWaveCodec(1)
    frame = bytearray(codec.encode(WavePacket(1, Direction.UP, 0, 0, (0.5,), 0.25, 20000, 0xDEADBEEF)))
    assert codec.decode(bytes(frame)).incarnation == 0xDEADBEEF
    frame[10 + 8 + 8 + 64 + 8] ^= 1  # a bit of the incarnation: the CRC catches it
    from wavehil.shared.packets import RejectCounter, decode_wave

    rejects = RejectCounter()
    assert decode_wave(codec, bytes(frame), 1, Direction.UP, 0, None, rejects) is None
    assert rejects.as_dict() == {"bad_crc": 1}


def test_the_incarnation_is_signed():
    from wavehil.shared.packets import RejectedFrame
    from wavehil.shared.signing import Signer, Verifier

    key = bytes(range(32))
    tx = MavlinkWaveCodec(1, signer=Signer(key, link_id=1))
    rx = MavlinkWaveCodec(1, verifier=Verifier(key))
    frame = bytearray(tx.encode(WavePacket(1, Direction.UP, 0, 0, (0.5,), 0.25, 20000, 7)))
    assert rx.decode(bytes(frame)).incarnation == 7
    frame[10 + 88] ^= 1  # forge the incarnation and fix the CRC: the signature still fails
    from wavehil.shared.mavcodec import mav

    end = 10 + frame[1]
    crc = mav.x25crc(bytes(frame[1:end]) + bytes((mav.MAVLink_wavehil_wave_sample_message.crc_extra,))).crc
    frame[end : end + 2] = crc.to_bytes(2, "little")
    with pytest.raises(RejectedFrame) as info:
        MavlinkWaveCodec(1, verifier=Verifier(key)).decode(bytes(frame))
    assert info.value.reason == "bad_signature"


# ---------------------------------------------------------------------- nodes back to back (virtual time)
class Pair:
    """Vehicle and ground nodes back to back: a downlink delay of ``delay`` ticks and an optional loss rule."""

    def __init__(self, config: LoopConfig, delay: int = 2, lose=None):
        self.config = config
        self.codec = MavlinkWaveCodec(CHANNELS, system_id=1)
        self.gcs = MavEndpoint(250, 1)
        self.vehicle = VehicleNode(config, self.codec, MavEndpoint(1, 1))
        self.ground = self._ground()
        self.delay = delay
        self.lose = lose or (lambda j: False)
        self.pipe: deque = deque()
        self.j = 0
        self.sent_before = 0.0  # E_s of ground stations that have been replaced (restarts)
        self.pending_mode: list[bytes] = []
        self.events: list[str] = []

    def _ground(self) -> GroundNode:
        return GroundNode(
            self.config, self.codec, MavEndpoint(255, 190), setpoints=SetpointSchedule(np.zeros(4), [(0.5, TARGET)])
        )

    def switch(self, **mode):
        self.pending_mode.append(self.gcs.mode(1, **mode))

    def restart_ground(self, incarnation: int):
        self.sent_before += self.ground.sent_energy
        self.ground = self._ground()
        self.ground.sender.incarnation = incarnation  # what the process does at each start

    @property
    def t(self) -> float:
        return self.j * self.config.period_s

    def run(self, seconds: float, check=None):
        for _ in range(int(round(seconds / self.config.period_s))):
            j, t = self.j, self.t
            modes = [("mode", m) for m in self.pending_mode]
            self.pending_mode = []
            up = self.vehicle.sample(j, t)
            out = self.ground.tick(j, t, [("up", f) for f in up] + modes)
            self.events += out.events
            self.pipe.append([] if self.lose(j) else out.frames)
            down = self.pipe.popleft() if len(self.pipe) > self.delay else []
            self.events += self.vehicle.receive(j, t, [("down", f) for f in down] + modes).events
            self.vehicle.advance_block()
            self.j += 1
            if check is not None:
                check(self)

    def error(self) -> float:
        return float(np.linalg.norm(self.vehicle.loop.z[0:3] - np.array(TARGET[:3])))


def _ledgers_hold(pair: Pair):
    v, g = pair.vehicle, pair.ground
    # each receiving node's cumulative ledger, exact (both numbers are the node's own float sums) ...
    assert v.down_emitted_energy <= v.rx.ledger.sent_known, (pair.j, v.down_emitted_energy, v.rx.ledger.sent_known)
    assert g.up_emitted_energy <= g.rx.ledger.sent_known, (pair.j, g.up_emitted_energy, g.rx.ledger.sent_known)
    # ... and against what the other node really sent
    down_sent = pair.sent_before + g.sent_energy
    assert v.down_emitted_energy <= down_sent + _tol(down_sent), (pair.j, v.down_emitted_energy, down_sent)
    assert g.up_emitted_energy <= v.sent_energy + _tol(v.sent_energy), (pair.j, g.up_emitted_energy)


def _lossy(j: int) -> bool:
    return j % 3 == 1  # a third of the downlink lost: the budget receiver holds, paid by the lost samples' E_s


def _lossy_then_silent(j: int) -> bool:
    # and right after the switch at 4 s, 0.4 s of nothing: the receiver holds with no new energy known
    return _lossy(j) or 200 <= j < 220


@pytest.mark.parametrize(
    "mode",
    [{"epsilon": 0.8}, {"receiver": "zero"}, {"receiver": "playout"}, {"receiver": "budget", "epsilon": 1.2}],
    ids=["epsilon", "zero", "playout", "budget+epsilon"],
)
def test_a_live_switch_spends_nothing_twice(mode):
    """New-user item "a live switch": before the fix the new receiver was handed the whole E_s again."""
    pair = Pair(LoopConfig(), delay=2, lose=_lossy_then_silent)
    pair.run(4.0, _ledgers_hold)
    pair.switch(**mode)
    pair.run(8.0, _ledgers_hold)
    v = pair.vehicle
    # the same link flown in the new mode from the start: the switch itself costs no tracking
    fields = {"receiver": mode.get("receiver", "budget"), "epsilon": mode.get("epsilon")}
    reference = Pair(LoopConfig(**fields), delay=2, lose=_lossy_then_silent)
    reference.run(12.0)
    print(
        f"after {mode}: down emitted {v.down_emitted_energy:.6g} sent {pair.ground.sent_energy:.6g}; "
        f"error {pair.error():.4f} m, {reference.error():.4f} m without the switch"
    )
    assert pair.error() < reference.error() + 0.05  # 5 cm: the tracking requirement


def test_passive_naive_passive_keeps_the_passive_ledger_and_tracks():
    """The baseline overdraws (that is what it is for); back in passive mode nothing more is overdrawn."""
    pair = Pair(LoopConfig(), delay=2, lose=_lossy)
    pair.run(4.0, _ledgers_hold)
    pair.switch(controller="naive")
    pair.run(2.0)
    pair.lose = lambda j: True  # a 1 s downlink blackout: hold_last re-emits, more than was sent
    pair.run(1.0)
    pair.lose = _lossy
    pair.switch(controller="passive")
    pair.run(0.1)  # the switch reaches both nodes
    v = pair.vehicle
    excess = v.down_emitted_energy - v.rx.ledger.sent_known  # > 0 if the baseline overdrew the ledger
    start_emitted = v.down_emitted_energy

    def passive_ledger_holds(p: Pair):
        # back in passive mode: nothing is spent until the excess is paid back, and then no more than known
        known = p.vehicle.rx.ledger.sent_known
        assert p.vehicle.down_emitted_energy <= max(start_emitted, known) + _tol(known)

    pair.lose = lambda j: True  # 1.5 s with nothing new: the passive receiver may hold only what is known
    pair.run(1.5, passive_ledger_holds)
    pair.lose = _lossy
    pair.run(10.0, passive_ledger_holds)
    led = v.rx.ledger
    print(f"baseline excess {excess:.6g}; 11.5 s later emitted {led.emitted:.6g}, known {led.sent_known:.6g}")
    assert led.emitted <= led.sent_known, "the cumulative ledger holds again"
    assert pair.error() < 0.05, "and the vehicle tracks (5 cm)"


#: The loop the restart bounds below were measured with (ε = K_P + K_I = 6, ω_I = 3 rad/s, the defaults
#: before docs/theory.md §1.8).  The restarted station's shaper ramps from the schedule's start, 1.5 m from
#: the target; how far the vehicle follows that transient depends on the loop, not on the ledger: the
#: default ε = 0.7, ω_I = 2 rad/s follows it to 1.08 m (0.33 m with the reference resumed, below), and a
#: starved link (a restart without a new incarnation, what the old code did) drifts 1.50 m and never
#: comes back there (measured).  The default loop's restart is checked by the resume test below.
RESTART_LOOP = LoopConfig(epsilon=6.0, omega_i=3.0)


def test_a_restarted_ground_station_does_not_starve_the_link():
    """New-user item "a restarted ground station": before the fix the vehicle kept the old E_s maximum
    and emitted nothing (budget spent) until the new station's E_s caught up."""
    pair = Pair(RESTART_LOOP, delay=2)
    pair.run(6.0, _ledgers_hold)
    assert pair.error() < 0.05
    pair.restart_ground(incarnation=7)
    worst, back_at = 0.0, math.nan

    def watch(p: Pair):
        nonlocal worst, back_at
        _ledgers_hold(p)
        e = p.error()
        worst = max(worst, e)
        if e < 0.05 and math.isnan(back_at):
            back_at = p.t
        elif e >= 0.05:
            back_at = math.nan

    pair.run(10.0, watch)
    led = pair.vehicle.rx.ledger
    print(
        f"worst {worst:.3f} m after the restart, back within 5 cm from t={back_at:.2f} s; "
        f"ledger known {led.sent_known:.6g} emitted {led.emitted:.6g}"
    )
    # the restarted station starts from rest: its compensator, and its reference shaper, which cannot
    # tell a restart from a late start and so ramps from the schedule's start again (0.70 m measured);
    # a transient, bounded, then tracking again.  The starved link of the old code drifted 1.66 m.
    assert worst < 1.0 and back_at < 6.0 + 8.0
    assert led.emitted <= led.sent_known
    assert any("ground station restarted" in e for e in pair.events) and led.segments == 2


def _restart_transient(resume: bool) -> float:
    """Worst distance from the target over 10 s after a ground restart at 6 s (vehicle settled there)."""
    pair = Pair(LoopConfig(), delay=2)
    pair.run(6.0)
    pair.restart_ground(incarnation=7)
    if resume:  # what the process does with the vehicle's telemetry before its first tick
        z = pair.vehicle.loop.z
        assert pair.ground.resume_reference(pair.t, (z[0], z[1], z[2], z[8]), (z[3], z[4], z[5], 0.0))
    worst = 0.0

    def watch(p: Pair):
        nonlocal worst
        _ledgers_hold(p)
        worst = max(worst, p.error())

    pair.run(10.0, watch)
    assert pair.error() < 0.05
    return worst


def test_a_restarted_station_resumes_its_reference_at_the_vehicle():
    """The restarted station's shaper starts where the vehicle hovers instead of at the schedule's start:
    measured 1.08 m → 0.33 m with the defaults (0.70 m → 0.29 m at ε = 6, ω_I = 3 rad/s; the rest is its
    compensator starting from rest).  The bound 0.35 m was the ε = 6 value plus 6 cm; the run is
    deterministic."""
    fresh, resumed = _restart_transient(False), _restart_transient(True)
    print(f"worst after a restart: {fresh:.3f} m from the schedule's start, {resumed:.3f} m resumed")
    assert resumed < 0.35 and resumed < 0.5 * fresh


def test_resume_reference_only_in_the_first_second_and_only_finite():
    cfg = LoopConfig()
    codec = MavlinkWaveCodec(CHANNELS, system_id=1)
    sched = SetpointSchedule(np.zeros(4), [(0.0, (20.0, 0.0, -2.0, 3.0))])
    g = GroundNode(cfg, codec, MavEndpoint(255, 190), setpoints=sched)
    assert not g.resume_reference(0.0, (1.0, math.nan, -2.0, 0.0)), "a NaN pose changes nothing"
    # the vehicle reports yaw -3.1 (wrapped) while the target is +3.0: the shaper turns the short way
    assert g.resume_reference(0.0, (5.0, 1.0, -2.0, -3.1))
    assert g.reference == pytest.approx((5.0, 1.0, -2.0, -3.1 + math.tau))
    g.tick(0, 0.0, [])
    ref = g.reference
    assert ref[0] == pytest.approx(5.0) and ref[3] == pytest.approx(-3.1 + math.tau)  # starts there, at rest
    # telemetry that comes a few ticks late (a session still connecting) still counts ...
    assert g.resume_reference(0.02, (6.0, 1.0, -2.0, 3.0))
    g.tick(1, 0.02, [])
    assert g.reference[0] == pytest.approx(6.0)
    # ... but not after the first second: by then the station flies its own reference
    for j in range(2, 51):
        g.tick(j, 0.02 * j, [])
    ref = g.reference
    assert not g.resume_reference(1.02, (0.0, 0.0, 0.0, 0.0)), "too late: the shaper is already flying"
    assert g.reference == pytest.approx(ref)
    no_shaper = GroundNode(cfg.replace(shaper=False), codec, MavEndpoint(255, 190), setpoints=sched)
    assert not no_shaper.resume_reference(0.0, (5.0, 1.0, -2.0, 0.0))


def test_a_vehicle_sees_each_restart_once_even_with_late_frames_of_the_old_station():
    pair = Pair(LoopConfig(), delay=5)
    pair.run(2.0)
    in_flight = [f for frames in pair.pipe for f in frames]
    pair.restart_ground(incarnation=9)
    pair.run(1.0)
    out = pair.vehicle.receive(pair.j, pair.t, [("down", f) for f in in_flight])  # replayed late
    assert pair.vehicle.rx.old_incarnation == len(in_flight) > 0
    assert not any("restarted" in e for e in out.events) and pair.vehicle.rx.ledger.segments == 2
    pair.j += 1


def test_a_ground_station_sees_a_restarted_vehicle_as_a_new_ledger_segment():
    """The other direction: a restarted vehicle's uplink E_s begins at 0 again."""
    config = LoopConfig()
    codec = MavlinkWaveCodec(CHANNELS, system_id=1)
    ground = GroundNode(config, codec)
    events: list[str] = []
    energy = 0.0
    for j in range(1, 40):
        if j == 20:
            energy = 0.0  # the vehicle process restarted with a new incarnation
        energy += 0.01
        inc = 5 if j < 20 else 6
        frame = codec.encode(WavePacket(1, Direction.UP, j, 0, (0.1, 0.0, 0.0, 0.0), energy, 20000, inc))
        events += ground.tick(j, j * config.period_s, [("up", frame)]).events
    led = ground.rx.ledger
    assert events == ["ground: vehicle restarted: new ledger segment, 0.19 known before it"]
    assert led.segments == 2 and led.sent_known == pytest.approx(0.39, rel=1e-12)
    assert ground.up_emitted_energy <= led.sent_known
    assert ground.rx.used == 39, "the restarted vehicle's samples (seq continuing) are all used"


def test_ledger_segments_are_reported_in_a_summary():
    led = EnergyLedger()
    led.new_segment(3)
    led.know(2.0)
    led.new_segment(4)
    led.know(1.0)
    assert led.as_dict() == {
        "known": 3.0,
        "emitted": 0.0,
        "sender_incarnation": 4,
        "segments": 2,
        "known_before_segment": 2.0,
        "known_this_segment": 1.0,
    }


# ---------------------------------------------------------------------- stall resync (real-time vehicle, fake clock)
class _StallClock:
    """The process's clock, driven by its own sleeps: one stall of ``stall_s`` when step ``at_k`` is due."""

    def __init__(self, h: float, at_k: int, stall_s: float):
        self.t = 0.0
        self.stall_at = at_k * h
        self.stall_s = stall_s
        self.stalled = False

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float, stop=None) -> float:
        if not self.stalled and deadline >= self.stall_at - 1e-12:
            self.stalled = True
            self.t = deadline + self.stall_s  # SIGSTOP: the process wakes up this late
        if self.t < deadline:
            self.t = deadline
        return self.t - deadline


class _NoStop:
    event = None

    def is_set(self) -> bool:
        return False


@pytest.mark.parametrize("stall_idx", [3, 0], ids=["mid-block", "at-a-tick"])
def test_stall_resync_samples_only_what_the_plant_port_produced(stall_idx):
    """New-user item "after a stall over 200 ms": the resynchronised vehicle sampled the previous
    block's leftover fast samples; every sampled block must hold exactly the rows the plant port
    produced since the last sample (zeros where it produced none)."""
    from tests.test_nodes import _process_args, _TransportNode
    from wavehil.vehicle.process import VehicleProcess

    args = _process_args("vehicle")
    ratio = args.loop.ratio
    h = args.loop.step_s
    clock = _StallClock(h, at_k=7 * ratio + stall_idx, stall_s=0.3)
    transport = _TransportNode()
    transport.reannounce = lambda: None  # the resync re-announces the session; no session here
    proc = VehicleProcess(transport, args, clock)
    vehicle = proc.vehicle
    vehicle.loop.z[0] = 0.5  # 0.5 m off: the port u_p is not zero, so stale rows would show
    produced: dict[int, np.ndarray] = {}
    checked = []
    step, sample = vehicle.step, vehicle.sample

    def spy_step(idx):
        text = step(idx)
        produced[idx] = vehicle.fast[idx].copy()
        return text

    def spy_sample(j, t):
        expected = np.array([produced.get(i, np.zeros(CHANNELS)) for i in range(ratio)])
        checked.append((j, len(produced), bool(np.array_equal(vehicle.fast, expected))))
        produced.clear()
        return sample(j, t)

    vehicle.step, vehicle.sample = spy_step, spy_sample
    proc.run(_NoStop(), duration_s=0.6)
    after = [c for c in checked if c[0] > 7]
    print(f"skipped {proc.skipped_steps} steps; first ticks after the stall (j, rows produced, exact): {after[:3]}")
    assert proc.skipped_steps > 0 and after and after[0][1] == (stall_idx or ratio)
    assert all(ok for _, _, ok in checked), [c for c in checked if not c[2]]


# ---------------------------------------------------------------------- real processes
def _ledger_holds(summary: dict, direction: str) -> tuple[float, float]:
    known, emitted = summary[f"{direction}_known_energy"], summary[f"{direction}_emitted_energy"]
    assert emitted <= known + _tol(known), (direction, emitted, known)
    return known, emitted


@pytest.mark.system
def test_live_passive_naive_passive_switch_with_real_processes(tmp_path):
    """The acceptance line: a live passive→naive→passive switch, the ledger holding, tracking again."""
    from tests.support import signed_endpoint
    from tests.test_faults import _fly
    from wavehil.shared.transport import Keys

    def fault(system, watcher):
        pub = watcher.node.publisher(Keys(1).mode)
        ep = signed_endpoint(255, 190)
        pub.put(ep.mode(1, controller="naive"))
        watcher.pump(5.0)
        pub.put(ep.mode(1, controller="passive"))

    system, watcher, codes, t_fault = _fly(tmp_path, fault, after_s=20.0)
    assert all(code == 0 for code in codes.values()), codes
    veh, gnd = system.summary("vehicle"), system.summary("ground")
    assert veh["controller"] == gnd["controller"] == "passive" and veh["verdict"] == "ok"
    down = _ledger_holds(veh, "down")
    up = _ledger_holds(gnd, "up")
    # known <= what the other process sent (one sender incarnation each, no restart)
    assert down[0] <= gnd["down_sent_energy"] + _tol(down[0]) and up[0] <= veh["up_sent_energy"] + _tol(up[0])
    recovery = watcher.recovered_after(t_fault + 5.0, tol_m=0.05)
    print(f"ledgers down {down} up {up}; back within 5 cm {recovery} s after the switch back")
    for log in ("vehicle1.log", "ground1.log"):
        print(log, [line for line in (tmp_path / log).read_text().splitlines() if "mode" in line])
    assert recovery is not None and recovery < 15.0


@pytest.mark.system
def test_ground_station_restart_keeps_the_ledger_and_does_not_starve_the_link(tmp_path):
    """The acceptance line: a ground restart with the ledger holding; the vehicle is back within 5 cm."""
    from tests.test_faults import _fly
    from wavehil.shared.transport import local_endpoint

    def fault(system, watcher):
        # the new station starts while the old one still runs, so the downlink never goes silent
        # (no failsafe: what is measured is the ledger, not the outage); the old one is killed as
        # soon as the vehicle has taken the new incarnation, and its frames still in flight are
        # discarded as old
        old = system.procs["ground"]
        mesh = ["--connect", local_endpoint("netem", system.base), "--connect", local_endpoint("vehicle", system.base)]
        # the old station still holds the ground's port: the new one listens on a spare port of the block
        system.extra["ground"] = ["--listen", f"tcp/127.0.0.1:{system.base + 8}", *mesh]
        system.start("ground")
        vlog = tmp_path / "vehicle1.log"
        deadline = time.monotonic() + 60.0
        while "ground station restarted" not in vlog.read_text() and time.monotonic() < deadline:
            watcher.pump(0.2)
        old.send_signal(signal.SIGKILL)
        old.wait()
        fault.t_restart = time.time() - system.epoch

    system, watcher, codes, t_fault = _fly(tmp_path, fault, after_s=15.0)
    codes.pop("ground", None)  # the killed generation's code is not the restarted one's
    t_fault = fault.t_restart
    assert all(code == 0 for code in codes.values()), codes
    veh, gnd = system.summary("vehicle"), system.summary("ground")
    assert veh["verdict"] == "ok"
    down = _ledger_holds(veh, "down")
    led = veh["down_ledger"]
    vlog = (tmp_path / "vehicle1.log").read_text()
    recovery = watcher.recovered_after(t_fault, tol_m=0.05)
    worst = max(e for t, e in watcher.track if t >= t_fault)
    print(f"vehicle ledger {led}; worst {worst:.3f} m; back within 5 cm after {recovery} s")
    print([line for line in vlog.splitlines() if "restarted" in line or "FAILSAFE" in line or "downlink" in line])
    assert led["segments"] == 2 and led["sender_incarnation"] == gnd["incarnation"]
    assert led["known_this_segment"] <= gnd["down_sent_energy"] + _tol(down[0])
    assert "ground station restarted: new ledger segment" in vlog and "FAILSAFE" not in vlog
    # the old station's frames that came after the new one's were discarded, not credited
    print("receiver counts", veh["receiver_counts"])
    assert veh["receiver_counts"]["old_incarnation"] > 0
    # the restarted station (its log is ground2.log) heard the vehicle's telemetry and started its
    # shaper where the vehicle hovers, at the target (1, 0.5, -1), not at the schedule's start
    glog = (tmp_path / "ground2.log").read_text()
    print([line for line in glog.splitlines() if "shaper starts" in line])
    assert "ground: shaper starts at vehicle N1.0 E0.5 D-1.0" in glog
    # measured 0.34 m with the resumed shaper, 0.79 m when it re-flew the profile from the origin;
    # 0.6 m lies between the two with room for a loaded machine's timing
    assert worst < 0.6, f"the restart transient is {worst:.3f} m"
    # the restarted station's compensator starts from rest (a transient of ~0.2 m in virtual time);
    # a starved link instead leaves the vehicle 1.5 m off, relaxing towards the origin
    assert recovery is not None and recovery < 10.0, "the link is not starved after the restart"
