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
    lines.append(
        f"speed         {num(get('realtime_factor'), '{:.0f}')}x real time"
        f" ({num(get('simulated_s'), '{:.1f}')} s simulated)"
    )
    return "\n".join(lines)
