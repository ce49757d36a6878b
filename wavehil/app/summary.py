"""The human-readable summary of a run, as ``wavehil sim``, ``up`` and scenario runs print it (a fleet's: the
fleet's lines, then one line per vehicle and the fleet's verdict)."""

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
    vehicles = s.get("vehicles")
    if isinstance(vehicles, dict) and len(vehicles) > 1:  # a fleet: the lines above are the fleet's (fleetsim.py)
        lines += _fleet_lines(s, vehicles, num, text)
    return "\n".join(lines)


def _fleet_lines(s: dict, vehicles: dict, num, text) -> list[str]:
    """One line per vehicle (home, verdict, errors, ledgers, Lemma 1, packets delivered/sent) and the fleet's verdict."""
    fleet = s.get("fleet") if isinstance(s.get("fleet"), dict) else {}
    homes = fleet.get("homes") if isinstance(fleet.get("homes"), dict) else {}
    lines = [f"vehicles      {len(vehicles)}   (errors in each vehicle's own frame; home in the fleet frame)"]
    for vid, v in vehicles.items():
        if not isinstance(v, dict):
            lines.append(f"  vehicle {vid:<3} {DASH}")
            continue
        home = homes.get(str(vid))
        where = ",".join(f"{x:g}" for x in home) if isinstance(home, list) else DASH
        pk = v.get("packets") if isinstance(v.get("packets"), dict) else {}

        def link(d, pk=pk):
            p = pk.get(d) if isinstance(pk.get(d), dict) else {}
            return f"{num(p.get('delivered'), '{}')}/{num(p.get('sent'), '{}')}"

        verdict = text(v.get("verdict")).split(":")[0]
        lines.append(
            f"  vehicle {vid:<3} home {where:<12} {verdict:<9} final {num(v.get('final_error_m'))} m"
            f"  max {num(v.get('max_error_m'))}  rms {num(v.get('rms_error_m'))}"
            f"  ledgers {text(v.get('ledger_holds'))}  Lemma 1 {text(v.get('lemma1_holds'))}"
            f"  up {link('up')}  down {link('down')}"
        )
    stable = sum(1 for v in vehicles.values() if isinstance(v, dict) and v.get("stable"))
    state = "STABLE" if s.get("stable") else "NOT STABLE"
    lines.append(
        f"fleet         {state}: {stable} of {len(vehicles)} vehicles stable; verdict {text(s.get('verdict'))}"
    )
    return lines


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
