"""Outages a pilot can live with (issue #13 part 2), in virtual time.

The failsafe engages within a few periods of downlink silence (how few depends on the loss and
jitter the link showed), holds where the link was lost without a step in ū, hands back on the
fraction of fresh periods over a window, and rejoins the wave loop through the port's own waves
while the ground station's lag stays paused (``docs/theory.md`` §7.1).  Excursions are measured
from the position at the start of the blackout; 0.25 m is the issue's bound, 5 cm its
tracking bound for a setpoint given after the outage.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from wavehil.app.cli import main
from wavehil.app.simulator import SimConfig, simulate
from wavehil.groundstation.node import WAVE, GroundNode
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import ConfigError, LoopConfig
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.packets import RejectCounter, WaveSender
from wavehil.shared.samples import Direction

FIRST = (1.0, (1.0, 0.5, -1.0, 0.3))
LATER = (0.0, 1.0, -1.5, 0.0)  # a setpoint given after the blackout


def _flight(blackout, later_at, duration, loss=0.1, jitter_ms=0.0, delay_ms=300.0, seed=0):
    link = LinkProfile(delay_ms=delay_ms, loss=loss, jitter_ms=jitter_ms, blackouts=(blackout,))
    res = simulate(SimConfig(duration_s=duration, setpoints=(FIRST, (later_at, LATER)), up=link, down=link, seed=seed))
    cols = res.columns
    t = res.rows[:, cols.index("t")]
    pos = res.rows[:, [cols.index(c) for c in ("n", "e", "d")]]
    s = res.summary
    back = [
        e["t"] for e in s["events"] if e["text"] == "vehicle: downlink back, wave loop resumed" and e["t"] > blackout[0]
    ]
    deviation = np.linalg.norm(pos - pos[np.searchsorted(t, blackout[0])], axis=1)
    hand_back = back[0] if back else None
    during = deviation[(t >= blackout[0]) & (t <= (hand_back or later_at))].max()
    after = deviation[(t >= (hand_back or later_at)) & (t < later_at)].max() if back else float("nan")
    print(f"blackout {blackout} loss {loss} jitter {jitter_ms} ms: during {during:.3f} m, hand-back at "
          f"{hand_back} s, after {after:.3f} m, final {s['final_error_m']:.4f} m, failsafe {s['failsafe']}")  # fmt: skip
    return s, during, after, hand_back


def test_ten_second_blackout_at_300ms_and_10pct_loss():
    """The acceptance: ≤ 0.25 m during the blackout and after the hand-back, the later setpoint within 5 cm.

    Before: 1.26 m towards home before the failsafe engaged (2 s), a 1.24 m kick at hand-back,
    and no hand-back at all within 20 s of the link's return (50 fresh periods in a row).
    """
    s, during, after, hand_back = _flight((15.0, 25.0), later_at=32.0, duration=45.0)
    assert s["stable"], s["verdict"]
    assert s["failsafe"]["activations"] == 1 and s["failsafe"]["recoveries"] == 1
    assert hand_back is not None and hand_back < 28.0  # within a window and a round trip (+ margin)
    assert during <= 0.25
    assert after <= 0.25
    assert s["final_error_m"] < 0.05
    assert s["ledger_holds"]


def test_two_second_blackout_from_the_command_line_hands_back(tmp_path):
    """The issue's command: it ended with failsafe.recoveries 0 in state hold, and the later setpoint ignored."""
    out = tmp_path / "summary.json"
    argv = ["sim", "--duration", "45", "--setpoint", "1:1,0.5,-1,0.3", "--setpoint", "20:0,1,-1.5,0"]
    argv += ["--delay-ms", "300", "--loss", "0.1", "--blackout", "10:12", "--quiet", "--json", str(out)]
    assert main(argv) == 0
    s = json.loads(out.read_text())
    print(s["failsafe"], s["final_error_m"])
    assert s["failsafe"]["recoveries"] == 1 and s["failsafe"]["state_at_exit"] == "none"
    assert s["final_error_m"] < 0.05  # the setpoint given after the blackout was flown
    assert s["ledger_holds"]


def test_hand_back_under_20pct_loss_with_40ms_jitter():
    s, _, after, hand_back = _flight((10.0, 12.0), later_at=20.0, duration=30.0, loss=0.2, jitter_ms=40.0)
    assert s["failsafe"]["recoveries"] == s["failsafe"]["activations"] >= 1
    assert hand_back is not None and hand_back < 15.0
    assert after <= 0.25
    assert s["final_error_m"] < 0.05


@pytest.mark.parametrize("loss", [0.0, 0.1, 0.2, 0.4])
def test_ten_second_blackout_loss_matrix_with_jitter(loss):
    """0/10/20/40 % loss with 40 ms jitter: one engagement, ≤ 0.25 m during the blackout, a hand-back
    within 3 s of the link's return, no kick, and the later setpoint flown; the ledgers hold throughout.

    During the blackout it was 0.42/0.53/0.47/0.23 m: until the failsafe engaged (0.12–0.25 s of
    silence) the budget receiver ran out of energy to hold with, so v_p = 0 and ū = −εv̄ pulled the
    vehicle home; jitter made it worse because the outage threshold adds the longest jitter gap, so
    the failsafe engaged later (at 10 % loss 0.52 s into the blackout instead of 0.40 s) while the
    receiver starved.  The reserve (docs/theory.md §4.3, §7.1) holds the last wave over the silence.
    """
    s, during, after, hand_back = _flight((15.0, 25.0), later_at=30.0, duration=40.0, loss=loss, jitter_ms=40.0)
    assert s["stable"], s["verdict"]
    assert s["failsafe"]["activations"] == 1 and s["failsafe"]["recoveries"] == 1
    assert during <= 0.25
    assert hand_back is not None and hand_back < 28.0
    assert after <= 0.25
    assert s["final_error_m"] < 0.05
    assert s["ledger_holds"]


@pytest.mark.parametrize("loss", [0.1, 0.2])
def test_no_outage_no_failsafe_under_random_loss(loss):
    """Random loss alone, with jitter, is the wave loop's business, not the failsafe's."""
    link = LinkProfile(delay_ms=300.0, loss=loss, jitter_ms=40.0)
    s = simulate(SimConfig(duration_s=40.0, setpoints=(FIRST,), up=link, down=link, seed=3)).summary
    assert s["failsafe"]["activations"] == 0, s["events"]
    assert s["stable"] and s["final_error_m"] < 0.05


def test_at_40pct_loss_every_engagement_is_handed_back():
    """Design decision: at 40 % loss with jitter a silence of ~0.2 s comes by now and then; the
    failsafe may hold for it, and then hands back (the fraction stays above one half)."""
    link = LinkProfile(delay_ms=300.0, loss=0.4, jitter_ms=40.0)
    s = simulate(SimConfig(duration_s=40.0, setpoints=(FIRST,), up=link, down=link, seed=3)).summary
    print(s["failsafe"], s["final_error_m"])
    assert s["failsafe"]["recoveries"] == s["failsafe"]["activations"]
    assert s["stable"] and s["final_error_m"] < 0.05


# ---------------------------------------------------------------------- the ground side
def _ground_with_uplink(ticks_up: int):
    codec = MavlinkWaveCodec(4, system_id=1)
    ground = GroundNode(LoopConfig(), codec)
    sender = WaveSender(codec, 1, Direction.UP, 0.02, RejectCounter())
    frames = []
    for j in range(ticks_up):
        out = ground.tick(j, j * 0.02, [(WAVE, sender.frame(j, j * 0.02, np.array([1.4, 0.7, -1.2, 0.4])))])
        frames += out.frames
    return codec, ground, sender, frames


def test_a_silent_uplink_pauses_the_lag_and_sends_the_zero_wave():
    """Exact accounting: while paused the lag's state does not move and nothing is sent that carries energy."""
    codec, ground, sender, _ = _ground_with_uplink(100)
    assert not ground.paused
    j = 100
    while not ground.paused:
        ground.tick(j, j * 0.02, [])
        j += 1
    assert (j - 100) * 0.02 <= 0.12 + 1e-9  # a perfect link: a short silence (MIN_SILENCE_S) is already an outage
    state, sent = ground.compensator.state, ground.sent_energy
    steps = ground.compensator.steps
    for k in range(j, j + 200):
        out = ground.tick(k, k * 0.02, [])
        packet = codec.decode(out.frames[0], vehicle_id=1, direction=Direction.DOWN)
        assert packet.values == (0.0, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(ground.compensator.state, state)  # not one step against u_c = 0
    assert ground.compensator.steps == steps
    assert ground.sent_energy == sent
    j += 200
    ground.tick(j, j * 0.02, [(WAVE, sender.frame(j, j * 0.02, np.array([1.4, 0.7, -1.2, 0.4])))])
    assert not ground.paused and ground.compensator.steps == steps + 1  # resumed where it stopped
    assert ground.pauses == 1
    assert ground.up_emitted_energy <= sender.sent_energy


def test_the_ground_does_not_pause_before_it_heard_the_vehicle():
    codec = MavlinkWaveCodec(4, system_id=1)
    ground = GroundNode(LoopConfig(), codec)
    for j in range(300):
        ground.tick(j, j * 0.02, [])
    assert not ground.paused and ground.compensator.steps == 300


# ---------------------------------------------------------------------- settings
@pytest.mark.parametrize(
    "changes",
    [
        dict(failsafe_window_s=0.0),
        dict(failsafe_engage_fraction=0.5, failsafe_recover_fraction=0.5),
        dict(failsafe_recover_fraction=1.2),
        dict(failsafe_engage_fraction=-0.1),
        dict(failsafe_window_s=float("nan")),
    ],
)
def test_bad_failsafe_settings_are_rejected(changes):
    with pytest.raises(ConfigError, match="failsafe"):
        LoopConfig(**changes)


def test_failsafe_flags_reach_the_vehicle(tmp_path):
    out = tmp_path / "s.json"
    argv = ["sim", "--duration", "1", "--quiet", "--json", str(out), "--failsafe-window-s", "0.5"]
    argv += ["--failsafe-engage-fraction", "0.1", "--failsafe-recover-fraction", "0.9"]
    assert main(argv) == 0
    assert json.loads(out.read_text())["stable"]
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--duration", "1", "--quiet", "--failsafe-recover-fraction", "0"])
    assert exc.value.code == 2
    assert main(["sim", "--duration", "1", "--quiet", "--failsafe-engage-fraction", "0.6"]) == 2  # not < 0.5


# ---------------------------------------------------------------------- real processes
@pytest.mark.system
def test_blackout_hand_back_and_a_later_setpoint_with_real_processes(tmp_path):
    """``wavehil up --headless``: a 10 s blackout at 300 ms + 10 % loss, the hand-back, and a setpoint
    given after it.  Tolerances are looser than in virtual time (0.5 m, 0.1 m): on a loaded 2-core
    machine a stalled process adds silences the virtual-time run does not have."""
    from tests.test_runtime import free_base_port, run_up

    base = free_base_port()
    run_dir = tmp_path / "run"
    s, proc = run_up(
        tmp_path,
        base,
        *("--duration", "42", "--setpoint", "1:1,0.5,-1,0.3", "--setpoint", "28:0,1,-1.5,0"),
        *("--delay-ms", "300", "--loss", "0.1", "--blackout", "12:22", "--out", str(run_dir)),
        timeout=240,
    )
    print(s["verdict"], s["failsafe"], s["final_error_m"], s["ledger_holds"])
    print("\n".join(str(e) for e in s["events"]))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert s["stable"], s["verdict"]
    fs = s["failsafe"]
    assert fs["activations"] >= 1 and fs["recoveries"] == fs["activations"] and fs["state_at_exit"] == "none"
    assert s["final_error_m"] < 0.1  # the setpoint given after the blackout was flown
    assert s["ledger_holds"]
    rows = np.genfromtxt(run_dir / "timeseries.csv", delimiter=",", names=True)
    t, pos = rows["t"], np.column_stack([rows["n"], rows["e"], rows["d"]])
    at_start = pos[np.searchsorted(t, 12.0)]
    excursion = np.linalg.norm(pos[(t >= 12.0) & (t < 28.0)] - at_start, axis=1).max()
    print(f"excursion from the blackout's start to the later setpoint: {excursion:.3f} m")
    assert excursion < 0.5
