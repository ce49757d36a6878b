"""The pure vehicle and ground nodes, and that both harnesses fly them the same way.

The simulator and the real-time processes used to carry two copies of the per-tick logic; two of
the differences the copies had drifted into are pinned here, through each harness's own entry
point (the command line for the processes, SimConfig for the simulator):

- the real-time vehicle built its failsafe lag from K_P and K_I only, so ``--omega-i`` and
  ``--epsilon-b`` changed the failsafe in ``sim`` but not in ``up``;
- only the real-time vehicle dropped non-finite outgoing samples: the simulator raised, and a
  non-finite compensator output made the real-time ground station raise.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from wavehil.app import cli
from wavehil.app import flags as app_flags
from wavehil.app.simulator import SimConfig, Simulation
from wavehil.groundstation.node import GroundNode
from wavehil.groundstation.process import GroundProcess
from wavehil.shared.config import LoopConfig
from wavehil.shared.lag import LagGains
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.mavendpoint import MavEndpoint
from wavehil.shared.samples import Direction, WavePacket
from wavehil.shared.transport import Keys
from wavehil.vehicle.node import VehicleNode
from wavehil.vehicle.process import VehicleProcess
from wavehil.vehicle.quadrotor import CHANNELS

STEP = ((1.0, (1.0, 0.5, -1.0, 0.3)),)
GAIN_FLAGS = ["--kp", "1.5", "--ki", "3", "--omega-i", "5", "--epsilon-b", "0.01"]
EXPECTED_GAINS = LagGains(kp=1.5, ki=3.0, omega_i=5.0, epsilon_b=0.01)


class _Pub:
    def __init__(self):
        self.frames: list[bytes] = []

    def put(self, payload):
        self.frames.append(bytes(payload))


class _TransportNode:
    """What a process uses of wavehil.shared.transport.Node, without a Zenoh session."""

    def __init__(self, vehicle_id=1):
        self.keys = Keys(vehicle_id)
        self.pubs: dict[str, _Pub] = {}
        self.inbox: list = []

    def publisher(self, key, realtime=True):
        return self.pubs.setdefault(key, _Pub())

    def subscribe(self, key, tag=None):
        pass

    def watch_presence(self):
        pass

    def drain(self):
        items, self.inbox = self.inbox, []
        return items


def _process_args(role: str, *flags: str) -> argparse.Namespace:
    """A side's namespace exactly as ``wavehil <role> …`` parses and resolves it."""
    args = cli.build_parser().parse_args([role, "--no-signing", *flags])
    app_flags.resolve_loop(args)
    return args


class _Clock:
    def now(self):
        return 0.0


def _vehicle_process(*flags: str) -> tuple[VehicleProcess, _TransportNode]:
    node = _TransportNode()
    return VehicleProcess(node, _process_args("vehicle", *flags), _Clock()), node


def _ground_process(*flags: str) -> tuple[GroundProcess, _TransportNode]:
    node = _TransportNode()
    return GroundProcess(node, _process_args("ground", *flags), _Clock()), node


def test_failsafe_gains_are_the_loops_in_both_harnesses():
    sim = Simulation(app_flags.sim_config(cli.build_parser().parse_args(["sim", *GAIN_FLAGS])))
    proc, _ = _vehicle_process(*GAIN_FLAGS)
    assert sim.vehicle_node.failsafe.gains == EXPECTED_GAINS
    assert proc.vehicle.failsafe.gains == EXPECTED_GAINS
    # and the ground station compensates with the same lag
    ground, _ = _ground_process(*GAIN_FLAGS)
    assert ground.ground.gains == EXPECTED_GAINS == sim.ground_node.gains


def test_up_hands_both_sides_the_same_loop_file(tmp_path):
    """The launcher resolves the loop once and both children read that one file."""
    from wavehil.app.launcher import child_commands

    args = cli.build_parser().parse_args(["up", "--headless", "--no-signing", *GAIN_FLAGS, "--period-ms", "10"])
    app_flags.resolve_loop(args)
    commands = child_commands(args, str(tmp_path))
    loop_files = {role: cmd[cmd.index("--loop-config") + 1] for role, cmd in commands.items() if "--loop-config" in cmd}
    assert set(loop_files) == {"vehicle", "ground"} and len(set(loop_files.values())) == 1
    for role in ("vehicle", "ground"):
        child = _process_args(role, "--loop-config", loop_files[role])
        assert child.loop == args.loop
        assert child.loop.gains == EXPECTED_GAINS and child.loop.period_s == 0.01


def test_a_flag_given_to_a_child_overrides_its_loop_file(tmp_path):
    from wavehil.shared.config import write_loop_config

    path = tmp_path / "loop.json"
    write_loop_config(LoopConfig(kp=1.5), str(path))
    child = _process_args("vehicle", "--loop-config", str(path), "--ki", "3")
    assert (child.loop.kp, child.loop.ki) == (1.5, 3.0)


def test_bad_loop_file_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "loop.json"
    path.write_text('{"period_s": 0.0205}')
    assert cli.main(["vehicle", "--loop-config", str(path), "--no-signing"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "whole multiple" in err and str(path) in err


# ---------------------------------------------------------------------- non-finite outgoing samples
def test_simulator_drops_a_non_finite_uplink_sample_and_says_so():
    """A state gone NaN before the first sample: nothing non-finite reaches the link, the run ends as nan."""
    sim = Simulation(SimConfig(duration_s=1.0, setpoints=STEP, loop=LoopConfig(controller="naive")))
    sim.vehicle.z[0] = math.nan  # v̄ is computed from the state: the naive uplink sample is NaN
    summary = sim.run().summary
    assert summary["rejected"].get("non_finite_outgoing", 0) >= 1
    assert sim.up_link.stats.sent == 0
    assert summary["verdict"].startswith("nan")


def test_real_time_vehicle_drops_a_non_finite_uplink_sample():
    proc, node = _vehicle_process()
    proc.vehicle.fast[:] = math.nan  # the block the passive sampler integrates
    proc.tick(1, 0.02)
    assert node.pubs[node.keys.wave("up", "raw")].frames == []
    assert proc.vehicle.rejects.as_dict() == {"non_finite_outgoing": 1}
    assert proc.vehicle.sent_energy == 0.0  # nothing counted as sent energy either


class _NanCompensator:
    """Stands in for a compensator whose state went non-finite."""

    def step(self, received, reference):
        return np.full(CHANNELS, math.nan)


def _nan_compensator(node: GroundNode) -> None:
    node.compensator = _NanCompensator()


def test_simulator_ground_drops_a_non_finite_command():
    sim = Simulation(SimConfig(duration_s=0.1, setpoints=STEP))
    _nan_compensator(sim.ground_node)
    summary = sim.run().summary
    assert sim.down_link.stats.sent == 0
    assert summary["rejected"]["non_finite_outgoing"] == 6  # one per tick, t = 0 … 0.1 s
    assert summary["ledger"]["down"]["sent"] == 0.0


def test_real_time_ground_drops_a_non_finite_command():
    proc, node = _ground_process()
    _nan_compensator(proc.ground)
    proc.tick(0, 0.0)
    assert node.pubs[node.keys.wave("down", "raw")].frames == []
    assert proc.ground.rejects.as_dict() == {"non_finite_outgoing": 1}


# ---------------------------------------------------------------------- the node contract
def _codec():
    return MavlinkWaveCodec(CHANNELS, system_id=1)


def test_vehicle_node_counts_foreign_and_future_frames():
    node = VehicleNode(LoopConfig(), _codec(), MavEndpoint(1, 1), max_lead_ticks=10)
    far = WavePacket(1, Direction.DOWN, 500, 0, (0.1,) * CHANNELS, 0.04, 20000)
    up = WavePacket(1, Direction.UP, 1, 0, (0.1,) * CHANNELS, 0.04, 20000)
    out = node.receive(
        1,
        0.02,
        [("down", _codec().encode(far)), ("down", _codec().encode(up)), ("down", b"\x00garbage"), ("telemetry", b"x")],
    )
    assert out.accepted == []
    counts = node.rejects.as_dict()
    assert counts["future_seq"] == 1 and counts["wrong_direction"] == 1 and counts["foreign_message"] == 1
    assert node.rejects.total == 4


def test_ground_node_takes_a_setpoint_within_limits_and_rejects_one_outside():
    endpoint = MavEndpoint(255, 190)
    node = GroundNode(LoopConfig(), _codec(), endpoint)
    gcs = MavEndpoint(250, 1)
    mask = 0b0000_1001_1111_1000
    good = gcs.pack(
        gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, mask, 1.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.5, 0)
    )
    fenced = gcs.pack(
        gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, mask, 900.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0)
    )
    out = node.tick(0, 0.0, [("setpoint", good), ("setpoint", fenced)])
    assert node.schedule.value_at(0.0).tolist() == pytest.approx([1.0, 0.0, -2.0, 0.5])
    assert node.setpoint_rejects == 1
    assert any(text.startswith("ground: rejected") for text in out.events)
    assert len(out.frames) == 1  # one downlink sample per tick, whatever came in


def test_nodes_close_the_loop_without_any_harness():
    """Vehicle and ground nodes wired back to back at zero delay fly the step; the ledgers hold."""
    config = LoopConfig()
    codec = _codec()
    vehicle = VehicleNode(config, codec)
    from wavehil.groundstation.setpoint import SetpointSchedule

    ground = GroundNode(config, codec, setpoints=SetpointSchedule(np.zeros(4), list(STEP)))
    for j in range(int(8.0 / config.period_s)):
        t = j * config.period_s
        up = vehicle.sample(j, t)
        down = ground.tick(j, t, [("up", f) for f in up]).frames
        vehicle.receive(j, t, [("down", f) for f in down])
        vehicle.advance_block()
    error = np.linalg.norm(vehicle.loop.z[0:3] - np.array(STEP[0][1][:3]))
    assert error < 0.05  # the simulator is within 5 mm at 8 s; 5 cm is the tracking requirement
    assert ground.up_emitted_energy <= vehicle.sent_energy + 1e-9
    assert vehicle.down_emitted_energy <= ground.sent_energy + 1e-9


def test_stepping_per_h_equals_stepping_per_block():
    """The real-time vehicle steps its node once per h, the simulator once per block: the same numbers."""
    from wavehil.groundstation.setpoint import SetpointSchedule

    config = LoopConfig()
    codec = _codec()
    per_step, per_block = VehicleNode(config, codec), VehicleNode(config, codec)
    grounds = [GroundNode(config, codec, setpoints=SetpointSchedule(np.zeros(4), list(STEP))) for _ in range(2)]
    for j in range(100):
        t = j * config.period_s
        for vehicle, ground in zip((per_step, per_block), grounds, strict=True):
            down = ground.tick(j, t, [("up", f) for f in vehicle.sample(j, t)]).frames
            vehicle.receive(j, t, [("down", f) for f in down])
        for idx in range(config.ratio):
            per_step.step(idx)
        per_block.advance_block()
    # one kernel call per step or one per block run the same arithmetic in the same order: bit for bit
    np.testing.assert_array_equal(per_step.loop.z, per_block.loop.z)
