"""Step-metrics table: overshoot, settling and RMS of 1 / 5 / 20 m steps over three networks.

Each row is one virtual-time run (``wavehil sim``: deterministic, seed 0) of a step given at 1 s from
hover at the origin, flown through the default reference shaper.  Figures
(:func:`wavehil.app.metrics.step_metrics`):

- overshoot: the furthest beyond the target along the step's direction, in m and % of the step;
- settling: from the shaped reference's arrival at the target into 5 cm and 0.02 rad, to the end
  of the run (negative: already inside when the reference arrived; "never": outside at the end);
- RMS: distance to the target from the step on.

The flight-quality targets (issue #17 part 1) are marked in the last column: overshoot <= 10 % of the
step or 5 cm, whichever is larger, and settling <= 3 s on a perfect link; overshoot <= 25 % at
500 ms + 20 % loss.  No assertions: figures are printed (``tests/test_damping.py`` asserts them).

    python bench/bench_steps.py            # 1, 5, 20 m along N, D and a diagonal with yaw, 3 networks
    python bench/bench_steps.py --quick    # 1 and 5 m north, perfect link and 250 ms + 10 %
    python bench/bench_steps.py --epsilon 6 --omega-i 3     # the defaults before docs/theory.md §1.8
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

STEP_AT_S = 1.0
SETTLE_WINDOW_S = 15.0  # simulated after the reference arrives
LINKS = {"perfect": (0.0, 0.0), "250ms+10%": (250.0, 0.1), "500ms+20%": (500.0, 0.2)}


def directions(size: float) -> list[tuple[float, float, float, float]]:
    """North, climb, and a diagonal with a yaw change, each ``size`` m long."""
    k = size / math.sqrt(3.0)
    return [(size, 0.0, 0.0, 0.0), (0.0, 0.0, -size, 0.0), (k, k, -k, 1.0)]


def run_step(step: tuple[float, float, float, float], link: str, changes: dict | None = None) -> dict:
    """One run of ``step`` over ``link``, measured as the tuner measures a step (``wavehil.app.tune``).

    ``changes``: loop settings over the defaults (``LoopConfig.replace``), e.g. ``{"epsilon": 0.7}``.
    """
    from wavehil.app.simulator import SimConfig
    from wavehil.app.tune import _run_case, steps_of
    from wavehil.netem.model import LinkProfile
    from wavehil.shared.config import LoopConfig

    delay_ms, loss = LINKS[link]
    loop = LoopConfig().replace(**(changes or {}))
    (measured,) = steps_of([(STEP_AT_S, step)], (0.0, 0.0, 0.0, 0.0), loop)
    profile = LinkProfile(delay_ms=delay_ms, loss=loss)
    cfg = SimConfig(
        duration_s=measured.arrival_s + SETTLE_WINDOW_S,
        setpoints=((STEP_AT_S, step),),
        loop=loop,
        up=profile,
        down=profile,
        seed=0,
    )
    _, figures, error = _run_case((link, cfg, [measured]))
    if error is not None:
        raise RuntimeError(f"{step} over {link}: {error}")
    return {**figures[0], "step": step, "link": link, "arrive": measured.arrival_s}


def verdict(row: dict) -> str:
    if not row["stable"]:
        return "✗ unstable"
    if row["link"] == "perfect":
        over_ok = row["overshoot_m"] <= max(0.10 * row["size_m"], 0.05)
        settle_ok = row["settling_s"] is not None and row["settling_s"] <= 3.0
        return (
            "✓"
            if over_ok and settle_ok
            else "✗ " + ("overshoot " if not over_ok else "") + ("settling" if not settle_ok else "")
        )
    if row["link"] == "500ms+20%":
        return "✓" if row["overshoot_fraction"] <= 0.25 else "✗ overshoot"
    return ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 and 5 m north on two networks")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--epsilon", type=float, default=None, help="scattering gain ε (default: the loop's)")
    ap.add_argument("--omega-i", type=float, default=None, help="lag ω_I [rad/s] (default: the loop's)")
    args = ap.parse_args()
    changes = {k: v for k, v in (("epsilon", args.epsilon), ("omega_i", args.omega_i)) if v is not None}
    if args.quick:
        cases = [((s, 0.0, 0.0, 0.0), link) for s in (1.0, 5.0) for link in ("perfect", "250ms+10%")]
    else:
        cases = [(step, link) for link in LINKS for size in (1.0, 5.0, 20.0) for step in directions(size)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        steps, links = zip(*cases)
        rows = list(pool.map(run_step, steps, links, [changes] * len(cases)))
    wall = time.perf_counter() - t0
    loop = ", ".join(f"{k} {v:g}" for k, v in changes.items()) or "default gains"
    print(f"step metrics: {len(rows)} runs in {wall:.1f} s wall ({args.jobs} jobs), {loop}, default shaper, seed 0")
    head = f"{'step N,E,D,yaw':26s} {'link':10s} {'size':>5s} {'overshoot':>16s} {'settling':>9s} {'RMS':>7s}  target"
    print(head)
    print("-" * len(head))
    for r in rows:
        step = ",".join(f"{x:g}" for x in (round(v, 2) for v in r["step"]))
        settle = "never" if r["settling_s"] is None else f"{r['settling_s']:+.2f} s"
        over = f"{r['overshoot_m']:.3f} m {100 * r['overshoot_fraction']:5.1f} %"
        print(
            f"{step:26s} {r['link']:10s} {r['size_m']:5.1f} {over:>16s} {settle:>9s} {r['rms_m']:6.3f}m  {verdict(r)}"
        )
    judged = [verdict(r) for r in rows if verdict(r)]
    print(f"targets met: {sum(v == '✓' for v in judged)} of {len(judged)} judged rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
