"""A run seen through its telemetry: the ``wavehil sim``-style time series (:class:`Recorder`)
and what can be said of the run from it alone (:func:`summary_from_rows`).

Used live by ``wavehil up`` (:mod:`wavehil.app.launcher`) and afterwards on a recorded or
foreign ``.tlog`` (:mod:`wavehil.app.tlog`).
"""

from __future__ import annotations

import math

import numpy as np

from wavehil.shared.mavcodes import enum_name
from wavehil.shared.monitors import FLOAT32_RTOL, Lemma1Window, SaturationClock
from wavehil.shared.options import Verdict


class Recorder:
    """Builds the ``wavehil sim``-style time series from live telemetry."""

    def __init__(self, endpoint):
        self.ep = endpoint
        self.rows: list[list[float]] = []
        self.attitude = [math.nan] * 3
        self.loop = None
        self.ground = None
        self.stats = {0: None, 1: None}
        self.events: list[str] = []
        self.setpoint = np.zeros(4)
        # the monitors telemetry allows (wavehil.shared.monitors): saturated time from the LOOP_STATUS
        # bitmask, the Lemma 1 margin over 1 s windows; the sampler chain is the vehicle's own summary's
        self.saturation = SaturationClock()
        self.lemma1 = Lemma1Window(1.0, atol=1e-6, rtol=FLOAT32_RTOL)  # the margin travels as a float32
        self.reference: np.ndarray | None = None  # the ground's commanded (shaped) reference, once heard

    def take(self, item) -> None:
        for msg in self.ep.parse(item.payload):
            kind = msg.get_type()
            if kind == "ATTITUDE":
                self.attitude = [msg.roll, msg.pitch, msg.yaw]
            elif kind == "WAVEHIL_LOOP_STATUS":
                self.loop = msg
                t = msg.time_usec / 1e6
                self.saturation.add_sample(t, msg.saturated)
                self.lemma1.add(t, msg.lemma1_margin, saturated=bool(msg.saturated))
            elif kind == "WAVEHIL_GROUND_STATUS":
                self.ground = msg
                self.setpoint = np.array(msg.setpoint, dtype=float)
            elif kind == "POSITION_TARGET_LOCAL_NED":
                self.reference = np.array((msg.x, msg.y, msg.z), dtype=float)
            elif kind == "WAVEHIL_LINK_STATS":
                self.stats[msg.direction] = msg
            elif kind == "STATUSTEXT":
                self.events.append(msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace"))
            elif kind == "LOCAL_POSITION_NED":
                self._row(msg)

    def _row(self, pos) -> None:
        nan4 = [math.nan] * 4
        lp, gs = self.loop, self.ground
        up, down = self.stats[0], self.stats[1]
        sp = self.setpoint
        # the verdict's error: from the reference the loop is commanded (shaped), as in the simulator
        err = math.dist((pos.x, pos.y, pos.z), sp[:3] if self.reference is None else self.reference)
        self.rows.append(
            [
                pos.time_boot_ms / 1000.0,
                pos.x,
                pos.y,
                pos.z,
                pos.vx,
                pos.vy,
                pos.vz,
                *self.attitude,
                *sp,
                *(lp.ubar if lp else nan4),
                *(lp.vbar if lp else nan4),
                lp.storage if lp else math.nan,
                lp.lemma1_margin if lp else math.nan,
                lp.up_sent_energy if lp else math.nan,
                gs.up_emitted_energy if gs else math.nan,
                gs.down_sent_energy if gs else math.nan,
                lp.down_emitted_energy if lp else math.nan,
                up.delivered if up else math.nan,
                up.dropped if up else math.nan,
                down.delivered if down else math.nan,
                down.dropped if down else math.nan,
                gs.rejected if gs else math.nan,
                *(lp.rotor_thrust if lp else nan4),
                self.saturation.seconds,
                self.lemma1.last_window_increment,
                math.nan,  # up_port_energy, up_sampled_energy: not in the telemetry
                math.nan,
                err,
            ]
        )


def summary_from_rows(recorder: Recorder, rows: np.ndarray) -> dict:
    """What can be said about a run from its telemetry alone (a replayed or foreign .tlog)."""
    from .simulator import (
        VerdictLimits,
        judge,
        verdict_text,
    )  # here, not at import: the simulator loads the compiled loop (numba)

    errors = rows[:, -1] if rows.size else np.zeros(0)
    limits = VerdictLimits()
    lp, gs = recorder.loop, recorder.ground
    hard = Verdict.OK
    if lp is not None:
        name = enum_name("verdict", lp.verdict)
        hard = Verdict(name) if name in {v.value for v in Verdict} else Verdict.OK
    verdict = judge(errors, limits, hard)

    def clean(x):
        return float(x) if x is not None and math.isfinite(x) else None

    stats = {d: recorder.stats[i] for i, d in enumerate(("up", "down"))}
    return {
        "harness": "tlog",
        "simulated_s": float(rows[-1, 0] - rows[0, 0]) if rows.size else 0.0,
        "controller": enum_name("controller", lp.controller) if lp else None,
        "receiver": enum_name("receiver", lp.receiver) if lp else None,
        "model": enum_name("model", lp.model) if lp else None,
        "epsilon": clean(lp.epsilon) if lp else None,
        "period_s": clean(lp.period_ms / 1e3) if lp else None,
        "stable": verdict.stable,
        "verdict": verdict_text(verdict, limits),
        "final_error_m": clean(float(errors[-1])) if errors.size else None,
        "max_error_m": clean(float(errors.max())) if errors.size else None,
        "rms_error_m": clean(float(np.sqrt(np.mean(errors**2)))) if errors.size else None,
        "ledger": {
            "up": {"sent": lp.up_sent_energy if lp else None, "emitted": gs.up_emitted_energy if gs else None},
            "down": {"sent": gs.down_sent_energy if gs else None, "emitted": lp.down_emitted_energy if lp else None},
        },
        "lemma1_margin": clean(lp.lemma1_margin) if lp else None,
        "lemma1_margin_min": clean(recorder.lemma1.min_margin) if lp else None,
        "rotor_saturated_s": recorder.saturation.seconds if lp else None,
        "packets": {
            d: (
                {
                    k: getattr(st, k)
                    for k in (
                        "sent",
                        "delivered",
                        "dropped",
                        "duplicated",
                        "reordered",
                        "corrupted",
                        "delay_p50_ms",
                        "delay_p99_ms",
                    )
                }
                if st
                else {}
            )
            for d, st in stats.items()
        },
        "events": recorder.events[-50:],
    }
