"""The human-readable summary of a run, as ``wavehil sim``, ``up`` and scenario runs print it."""

from __future__ import annotations

import math

DASH = "—"


def format_summary(s: dict) -> str:
    """The human-readable summary of a run; a field that is missing or None (a run that
    never started, a child that died) prints as ``—``, never raises."""

    def get(*path):
        x = s
        for key in path:
            if not isinstance(x, dict):
                return None
            x = x.get(key)
        return x

    def num(x, fmt="{:.3f}"):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            return DASH
        return fmt.format(x)

    def text(x):
        return DASH if x is None or x == "" else str(x)

    lines = [
        f"verdict       {text(get('verdict'))}",
        f"controller    {text(get('controller'))}  receiver {text(get('receiver'))}  model {text(get('model'))}"
        f"  ε {num(get('epsilon'), '{:g}')}",
        f"final error   {num(get('final_error_m'))} m   max {num(get('max_error_m'))} m"
        f"   rms {num(get('rms_error_m'))} m   yaw {num(get('final_yaw_error_rad'))} rad",
    ]
    if "settling_time_s" in s:  # virtual-time runs: from the last setpoint change into the 5 cm band
        settled = get("settling_time_s")
        lines[-1] += f"   settled in {num(settled, '{:.2f}')} s" if settled is not None else "   not settled"
    for d in ("up", "down"):
        lines.append(
            f"{d + 'link':<13} sent {num(get('packets', d, 'sent'), '{}')}  delivered {num(get('packets', d, 'delivered'), '{}')}"
            f"  dropped {num(get('packets', d, 'dropped'), '{}')}  dup {num(get('packets', d, 'duplicated'), '{}')}"
            f"  reordered {num(get('packets', d, 'reordered'), '{}')}  corrupted {num(get('packets', d, 'corrupted'), '{}')}"
            f"   energy sent {num(get('ledger', d, 'sent'), '{:.4g}')} emitted {num(get('ledger', d, 'emitted'), '{:.4g}')}"
        )
    rej = get("rejected") if isinstance(get("rejected"), dict) else {}
    total = sum(v for v in rej.values() if isinstance(v, (int, float)))
    lines.append(f"rejected      {total} {rej if rej else ''}".rstrip())
    lines.append(f"ledgers hold  {text(get('ledger_holds'))}   Lemma 1 margin {num(get('lemma1_margin'), '{:.4g}')}")
    air = s.get("air")
    if isinstance(air, dict):  # the plant flew in wind: Lemma 1 is not judged (docs/theory.md §7.2)
        gusts = air.get("gusts") or []
        lines.append(
            f"air           wind {','.join(f'{x:g}' for x in air.get('wind', []))} m/s  gusts {len(gusts)}"
            f"  turbulence {text(air.get('turbulence'))}  drag {num(air.get('drag_ns_m'), '{:g}')} N·s/m"
            "  (Lemma 1 not judged)"
        )
    sensors = s.get("sensors")
    if isinstance(sensors, dict):  # the controller read a noisy state: Lemma 1 is not judged (docs/theory.md §7.3)
        lines.append(
            f"sensors       {text(sensors.get('text'))}  seed {text(sensors.get('seed'))}  (Lemma 1 not judged)"
        )
    lines += _monitor_lines(get, num, text)
    lines.append(
        f"speed         {num(get('realtime_factor'), '{:.0f}')}x real time"
        f" ({num(get('simulated_s'), '{:.1f}')} s simulated)"
    )
    return "\n".join(lines)


def _monitor_lines(get, num, text) -> list[str]:
    """The monitors (wavehil.shared.monitors): the energy chain per direction, Lemma 1's running minimum
    over windows, rotor saturation; the first failed check of a direction is named."""
    lines = []
    for d in ("up", "down"):
        checks = get("monitors", d)
        if not isinstance(checks, dict):
            continue
        failed = [k for k, c in checks.items() if isinstance(c, dict) and c.get("holds") is False]
        first = get("monitors", d, failed[0], "first_violation", "t") if failed else None
        state = f"FAILED {', '.join(failed)} (first at t={num(first, '{:.2f}')} s)" if failed else "holds"
        lines.append(f"{d + ' chain':<13} {state}   ({len(checks)} checks: {', '.join(checks)})")
    lines.append(
        f"Lemma 1       holds {text(get('lemma1_holds'))}   min margin {num(get('lemma1_margin_min'), '{:.4g}')}"
        f"   min increment over {num(get('monitors', 'lemma1', 'window_s'), '{:g}')} s"
        f" {num(get('lemma1_window_increment_min'), '{:.4g}')}"
        f" (unsaturated {num(get('monitors', 'lemma1', 'unsaturated_window_increment_min'), '{:.4g}')})"
    )
    lines.append(
        f"rotors        saturated {num(get('rotor_saturated_s'), '{:.3f}')} s"
        f" ({num(get('monitors', 'rotor_saturation_episodes'), '{}')} episodes)"
    )
    return lines
