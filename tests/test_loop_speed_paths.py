"""The simulator's per-tick shortcuts compute what the general paths compute, bit for bit.

* :meth:`VehicleNode.outputs` keeps the plant's outputs for a state; after every integration,
  mode or ε switch it must give what :meth:`QuadrotorLoop.outputs` gives then (exact equality:
  the same kernel on the same state).
* :meth:`ReferenceShaper.step` runs its axes on Python floats with a shortcut at rest on the
  target; it must give the references of the previous array-based step (kept here as the
  oracle) bit for bit, for shaped, rate-limited and unshaped axes.
* :func:`one_blas_thread` puts OpenBLAS on one thread for a run and restores it.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from wavehil.app import simulator
from wavehil.app.simulator import SimConfig, Simulation
from wavehil.groundstation.shaper import ReferenceShaper, ShaperLimits, _advance, _rate_limited_mean, plan_axis
from wavehil.shared.config import LoopConfig
from wavehil.shared.mavcodec import MavlinkWaveCodec
from wavehil.vehicle.node import VehicleNode
from wavehil.vehicle.quadrotor import LoopMode


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_vehicle_outputs_follow_every_change_of_the_plant():
    node = VehicleNode(LoopConfig(), MavlinkWaveCodec(4), vehicle_id=1)
    loop = node.loop
    first = node.outputs()
    assert _same(first, loop.outputs())
    assert node.outputs() is first  # unchanged state: evaluated once
    assert node.lemma1_margin == loop.lemma1_margin
    node.hold_input[:] = (0.3, -0.2, 0.1, 0.05)
    node.advance_block()
    assert _same(node.outputs(), loop.outputs()) and not _same(node.outputs(), first)
    node.step(0)
    assert _same(node.outputs(), loop.outputs())
    assert node.lemma1_margin == loop.lemma1_margin
    before = node.outputs()
    loop.mode = LoopMode.NAIVE  # the failsafe's switch
    assert _same(node.outputs(), loop.outputs()) and not _same(node.outputs(), before)
    loop.mode = LoopMode.PASSIVE
    loop.epsilon = 2.5 * loop.epsilon  # a live ε switch
    assert _same(node.outputs(), loop.outputs())
    # a mode message through the node
    node.apply_mode(SimpleNamespace(vehicle_id=1, controller=255, receiver=255, epsilon=1.5), [])
    assert loop.epsilon == 1.5 and _same(node.outputs(), loop.outputs())


def _old_step(shaper: ReferenceShaper, target):
    """ReferenceShaper.step before the per-tick rework (array elements, no shortcut): the oracle."""
    goal = np.asarray(target, dtype=np.float64).reshape(4)
    now = shaper.position.copy()
    mean = np.empty(4)
    T = shaper.period_s
    for i in range(4):
        speed, accel = shaper._speeds[i], shaper._accels[i]
        p, v, g = float(shaper.position[i]), float(shaper.velocity[i]), float(goal[i])
        if math.isinf(speed) and math.isinf(accel):
            mean[i] = g
            shaper.position[i], shaper.velocity[i] = g, 0.0
            continue
        if math.isinf(accel):
            move = max(-speed * T, min(speed * T, g - p))
            end = p + move
            mean[i] = 0.5 * (p + end) if abs(move) == speed * T else _rate_limited_mean(p, g, speed, T)
            shaper.position[i], shaper.velocity[i] = end, (0.0 if end == g else math.copysign(speed, move))
            continue
        segments = plan_axis(p, v, g, speed if math.isfinite(speed) else math.inf, accel)
        p1, v1, area, done = _advance(p, v, segments, T)
        if done:
            p1, v1 = g, 0.0
            area += g * (T - sum(length for length, _ in segments))
        mean[i] = area / T
        shaper.position[i], shaper.velocity[i] = p1, v1
    return now, mean


@pytest.mark.parametrize(
    "limits",
    [
        ShaperLimits(),
        ShaperLimits(math.inf, 1.0, 1.0, math.inf, math.inf, math.inf),  # unlimited speed; rate-limited D; unshaped yaw
        ShaperLimits(0.7, 3.0, 0.2, 0.1, 2.0, 0.3),
    ],
)
@pytest.mark.parametrize("period_s", [0.02, 0.013])
def test_shaper_gives_the_references_of_the_array_based_step(limits, period_s):
    rng = np.random.default_rng(7)
    start = (0.0, -0.0, -1.0, 0.25)
    new, old = ReferenceShaper(limits, period_s, start), ReferenceShaper(limits, period_s, start)
    target = np.array(start)
    for k in range(3000):
        if k % 800 == 0:  # a new setpoint now and then, held long enough to arrive and rest on it
            target = np.round(rng.uniform(-4, 4, 4), int(rng.integers(0, 3)))
            if k % 1600 == 0:
                target[1] = -0.0
        a, b = new.step(target), _old_step(old, target)
        for x, y in zip(a, b, strict=True):
            assert x.tobytes() == y.tobytes(), k  # bit for bit, the sign of zero included
        assert new.position.tobytes() == old.position.tobytes() and new.velocity.tobytes() == old.velocity.tobytes()


def test_a_run_holds_blas_at_one_thread_and_restores_it():
    controls = simulator._openblas_thread_controls()
    if not controls:
        pytest.skip("no OpenBLAS thread control in this process (not Linux, or another BLAS)")
    get, set_ = controls[0]
    set_(2)
    seen = []
    sim = Simulation(SimConfig(duration_s=0.1))
    advance = sim.vehicle_node.advance_block

    def advance_and_look() -> float:
        seen.append(get())
        return advance()

    sim.vehicle_node.advance_block = advance_and_look
    sim.run()
    assert seen and set(seen) == {1}
    assert get() == 2
    with simulator.one_blas_thread():
        with simulator.one_blas_thread():
            assert get() == 1
        assert get() == 1  # the outer run still holds it
    assert get() == 2


def test_blas_controls_are_scanned_again_only_after_an_import(monkeypatch):
    import sys
    import types

    scans = []
    monkeypatch.setattr(simulator, "_scan_openblas_thread_controls", lambda: scans.append(1) or [])
    monkeypatch.setattr(simulator, "_controls_seen", None)
    simulator._openblas_thread_controls()
    simulator._openblas_thread_controls()
    assert len(scans) == 1  # the mappings read once while nothing new was imported
    monkeypatch.setitem(sys.modules, "wavehil_test_new_module", types.ModuleType("wavehil_test_new_module"))
    simulator._openblas_thread_controls()
    assert len(scans) == 2  # a new module may have brought its own OpenBLAS: scanned again
