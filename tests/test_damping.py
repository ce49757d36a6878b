"""Damping you can see and trust (issue #17 part 1): the step table's targets, and who meets them.

Every run is a virtual-time ``wavehil sim`` run (deterministic for its seed) of one step given at
1 s from hover at the origin, flown through the default reference shaper and measured as
``bench/bench_steps.py`` and ``wavehil tune`` measure it (:func:`wavehil.app.tune.steps_of`,
:func:`wavehil.app.metrics.step_metrics`): the overshoot along the step's direction, settling into
5 cm and 0.02 rad counted from the shaped reference's arrival, flown until 15 s after it.

Targets, asserted as the issue states them (no tolerance added: the runs are deterministic, and the
setting meets them with margin, docs/theory.md §1.8):

- perfect link: overshoot <= 10 % of the step or 5 cm, whichever is larger, and settled <= 3 s
  after the reference arrives;
- 500 ms each way + 20 % loss: overshoot <= 25 % of the step, and stable.

They are asserted for the defaults, the vehicle-matched wave impedance of docs/theory.md §1.8
(ε = 0.7, ω_I = 2 rad/s, :data:`MATCHED`, which must be ``LoopConfig()``), which meet all of them.
The old defaults (ε = K_P + K_I = 6, ω_I = 3 rad/s, :data:`OLD_DEFAULTS`) are the negative control:
they overshoot a 1 m step by 57 % at 500 ms + 20 %, so the check can fail.
"""

from __future__ import annotations

import math

import pytest

from wavehil.app.simulator import SimConfig
from wavehil.app.tune import _run_case, steps_of
from wavehil.netem.model import LinkProfile
from wavehil.shared.config import LoopConfig

STEP_AT_S = 1.0
WINDOW_S = 15.0  # flown after the shaped reference arrives, as in bench/bench_steps.py
#: The wave impedance matched to the vehicle's port and the slower integral term (docs/theory.md §1.8).
MATCHED = LoopConfig(epsilon=0.7, omega_i=2.0)
#: The defaults before §1.8: ε = K_P + K_I (the controller end's high-frequency match) and ω_I = 3 rad/s.
OLD_DEFAULTS = LoopConfig(epsilon=6.0, omega_i=3.0)


def _steps() -> list[tuple[float, float, float, float]]:
    """1, 5 and 20 m north, up, and along a diagonal (N, E, up) with a 1 rad yaw change."""
    out = []
    for size in (1.0, 5.0, 20.0):
        k = size / math.sqrt(3.0)
        out += [(size, 0.0, 0.0, 0.0), (0.0, 0.0, -size, 0.0), (k, k, -k, 1.0)]
    return out


STEPS = _steps()
IDS = [f"{name}{size:g}m" for size in (1, 5, 20) for name in ("north", "up", "diagonal+yaw")]


def fly(step, delay_ms: float, loss: float, loop: LoopConfig | None = None, seed: int = 0) -> dict:
    """The step figures of one run of ``step`` over a link of ``delay_ms`` each way and ``loss``."""
    loop = loop or MATCHED
    (measured,) = steps_of([(STEP_AT_S, step)], (0.0, 0.0, 0.0, 0.0), loop)
    profile = LinkProfile(delay_ms=delay_ms, loss=loss)
    config = SimConfig(
        duration_s=measured.arrival_s + WINDOW_S,
        setpoints=((STEP_AT_S, step),),
        loop=loop,
        up=profile,
        down=profile,
        seed=seed,
    )
    _, figures, error = _run_case(("damping", config, [measured]))
    assert error is None, error
    (f,) = figures
    print(step, f"{delay_ms:g} ms {loss:g}", {k: f[k] for k in ("overshoot_m", "overshoot_fraction", "settling_s")})
    return f


@pytest.mark.parametrize("step", STEPS, ids=IDS)
def test_perfect_link_overshoot_and_settling(step):
    f = fly(step, 0.0, 0.0)
    assert f["stable"]
    assert f["overshoot_m"] <= max(0.10 * f["size_m"], 0.05)
    assert f["settling_s"] is not None and f["settling_s"] <= 3.0


@pytest.mark.parametrize("step", STEPS, ids=IDS)
def test_500ms_and_20pct_loss_overshoot(step):
    f = fly(step, 500.0, 0.2)
    assert f["stable"]
    assert f["overshoot_fraction"] <= 0.25


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("step", [STEPS[0], STEPS[2]], ids=["north1m", "diagonal+yaw1m"])
def test_the_1m_steps_hold_the_500ms_target_on_other_seeds(step, seed):
    """Loss is random: the worst 1 m step over seeds 0-5 overshoots 19 % (docs/theory.md §1.8; 70 % with the defaults)."""
    f = fly(step, 500.0, 0.2, seed=seed)
    assert f["stable"] and f["overshoot_fraction"] <= 0.25


def test_the_matched_setting_is_the_default():
    """Issue #17 part 1 asks for *defaults* that meet the targets: what this file flies is what a user gets."""
    assert LoopConfig() == MATCHED
    assert LoopConfig().scattering_gain == 0.7 and LoopConfig().gains.omega_i == 2.0


def test_the_old_defaults_fail_the_target_so_the_check_can_fail():
    """ε = K_P + K_I = 6 and ω_I = 3 rad/s: 1 m north at 500 ms + 20 % overshoots 57 %."""
    assert OLD_DEFAULTS.scattering_gain == OLD_DEFAULTS.kp + OLD_DEFAULTS.ki == 6.0
    f = fly(STEPS[0], 500.0, 0.2, loop=OLD_DEFAULTS)
    assert f["stable"]
    assert f["overshoot_fraction"] > 0.25
