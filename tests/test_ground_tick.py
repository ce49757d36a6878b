"""The ground node's per-tick shortcuts hand the compensator what the array arithmetic gave, bit for bit.

:meth:`GroundNode.tick` forms the shaped r_c on Python floats and makes it once while the
shaper rests (the shaper hands out the same lists then); :attr:`GroundNode.reference` makes one
array per x_s(t_j).  Here a stand-in compensator records what it is given, against the
pre-rework formula on arrays, ``dc_compensation(ε_b) * (−√T_N · mean)`` (passive) or
``dc_compensation(ε_b) * x_s`` (naive), from an independent shaper, across live switches of the
controller at rest and on the way.
"""

from __future__ import annotations

import numpy as np
import pytest

from wavehil.groundstation.node import GroundNode
from wavehil.groundstation.setpoint import SetpointSchedule
from wavehil.groundstation.shaper import ReferenceShaper, ShaperLimits, dc_compensation
from wavehil.shared.config import LoopConfig
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.shared.options import ControllerKind


class _Recorder:
    """Stands in for the compensator: keeps every (u_c, r_c) and answers the zero wave."""

    def __init__(self) -> None:
        self.references: list[np.ndarray] = []

    def step(self, received, reference):
        self.references.append(np.array(reference, dtype=np.float64))
        return np.zeros(4)


def test_the_shaped_reference_is_the_array_formulas_across_controller_switches():
    config = LoopConfig()
    start = (0.0, 0.0, -1.0, 0.0)
    entries = [(0.3, (1.0, -0.5, -2.0, 0.3)), (2.5, (1.0, -0.5, -2.0, 0.3)), (3.0, (0.0, 0.0, -1.0, -0.0))]
    node = GroundNode(config, MavlinkWaveCodec(4, system_id=1), setpoints=SetpointSchedule(start, entries))
    recorder = _Recorder()
    node.compensator = recorder  # type: ignore[assignment]  # a stand-in on purpose
    oracle = ReferenceShaper(ShaperLimits.of(config), config.period_s, start)
    dc = dc_compensation(config.epsilon_b)
    root = np.sqrt(config.period_s)
    switches = {
        10: ControllerKind.NAIVE,
        11: ControllerKind.PASSIVE,
        60: ControllerKind.NAIVE,
        90: ControllerKind.PASSIVE,
    }
    switches |= {250: ControllerKind.NAIVE, 252: ControllerKind.PASSIVE, 400: ControllerKind.NAIVE}
    passive_ticks = 0
    for j in range(450):
        node.controller = switches.get(j, node.controller)
        out = node.tick(j, j * config.period_s, [])
        assert len(out.frames) == 1
        now, mean = oracle.step(node.schedule.value_at(j * config.period_s))
        passive = node.controller is ControllerKind.PASSIVE
        passive_ticks += passive
        expected = dc * (-root * mean) if passive else dc * now
        assert recorder.references[-1].tobytes() == expected.tobytes(), j
        reference = node.reference
        assert reference.tobytes() == now.tobytes() and node.reference is reference
        values = node.reference_values()  # the simulator's per-tick reading: the array's elements, as floats
        assert all(type(x) is float for x in values) and np.array(values).tobytes() == now.tobytes()
        with pytest.raises(ValueError):
            reference[0] = 1.0  # shared by every reader of this tick: not to be changed
    assert 0 < passive_ticks < 450 and not oracle.moving  # both loops, and the last ticks at rest


def test_the_unshaped_reference_is_the_array_formulas():
    """Without a shaper: r_c = ipes_reference (passive) or x_d(t_j) (naive), as arrays gave them."""
    config = LoopConfig(shaper=False)
    schedule = SetpointSchedule((0.0, -0.0, -1.0, 0.2), [(0.05, (1.0, 0.5, -2.0, 0.1)), (0.31, (0.0, 0.0, -0.0, 0.0))])
    node = GroundNode(config, MavlinkWaveCodec(4, system_id=1), setpoints=schedule)
    recorder = _Recorder()
    node.compensator = recorder  # type: ignore[assignment]  # a stand-in on purpose
    T = config.period_s
    for j in range(40):
        node.controller = ControllerKind.NAIVE if 10 <= j < 20 else ControllerKind.PASSIVE
        node.tick(j, j * T, [])
        if node.controller is ControllerKind.PASSIVE:
            t0, t1 = j * T, (j + 1) * T
            expected = -np.sqrt(T) * (schedule.integral(t0, t1) / (t1 - t0))
        else:
            expected = schedule.value_at(j * T)
        assert recorder.references[-1].tobytes() == expected.tobytes(), j
        assert node.reference.tobytes() == schedule.value_at(j * T).tobytes()
        assert node.reference_values() == node.reference.tolist()
