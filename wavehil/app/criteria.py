"""Evaluating a scenario's ``[criteria]`` against a run's result (either harness).

:func:`evaluate` turns a :class:`~wavehil.app.scenario.Scenario` and a
:class:`~wavehil.app.simulator.RunResult` into an :class:`Evaluation` of :class:`Check` rows;
the blackout windows and the recovery time it needs are computed here too.  The semantics of
each criterion are in ``scenarios/README.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .scenario import Scenario, blackout_end_s


class Check(NamedTuple):
    """One evaluated criterion: ``(criterion, passed, measured, limit)``."""

    criterion: str
    passed: bool
    measured: Any
    limit: Any

    def describe(self) -> str:
        op = _OPS.get(self.criterion, "=")
        return f"{self.criterion} {_fmt(self.measured)} (required {op + ' ' if op else ''}{_fmt(self.limit)})"


_OPS = {
    "final_error_m": "<=",
    "rms_error_m": "<=",
    "max_error_m": "<=",
    "final_yaw_error_rad": "<=",
    "lemma1_margin_min": ">=",
    "recover_after_blackout_s": "<=",
    "rejected_min": ">=",
    "expect_unstable": "",
}


def _fmt(x) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


@dataclass(frozen=True)
class Evaluation:
    """Result of :func:`evaluate`.

    Attributes
    ----------
    passed : bool
        All checks passed.
    checks : list of Check
        One entry per criterion, in a fixed order.
    name : str
        Scenario name.
    """

    passed: bool
    checks: list
    name: str = ""

    @property
    def failed(self) -> list:
        return [c for c in self.checks if not c.passed]

    @property
    def verdict(self) -> str:
        """``PASS <name>: …`` or ``FAIL <name>: …`` naming every failed criterion."""
        if self.passed:
            return f"PASS {self.name}: all {len(self.checks)} criteria met"
        return f"FAIL {self.name}: " + "; ".join(c.describe() for c in self.failed)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "passed": self.passed,
            "verdict": self.verdict,
            "checks": [
                {"criterion": c.criterion, "passed": c.passed, "measured": c.measured, "limit": c.limit}
                for c in self.checks
            ],
        }


def recovery_time_s(result, after_s: float, threshold_m: float) -> float | None:
    """Time after ``after_s`` from which the error stays below ``threshold_m`` to the end.

    Uses the ``t`` and ``error_m`` columns of ``result.rows`` (one row per telemetry period, so
    the resolution is that period).  Returns 0.0 if no row at or after ``after_s`` reaches the
    threshold, None if the run did not reach ``after_s`` or the last row is still at or above
    it (never recovered), else ``t_r − after_s`` where ``t_r`` is the row following the last one
    at or above the threshold.
    """
    cols = list(result.columns)
    rows = np.asarray(result.rows, dtype=float)
    if rows.ndim != 2 or rows.shape[0] == 0:
        return None
    t = rows[:, cols.index("t")]
    err = rows[:, cols.index("error_m")]
    if t[-1] <= after_s:  # nothing after the blackout: recovery not shown
        return None
    mask = t >= after_s
    above = np.nonzero(mask & ~(err < threshold_m))[0]  # NaN counts as above
    if above.size == 0:
        return 0.0
    last = above[-1]
    if last == rows.shape[0] - 1:
        return None
    return float(t[last + 1] - after_s)


def evaluate(scenario: Scenario, result, config=None) -> Evaluation:
    """Check a run against the scenario's criteria.

    Parameters
    ----------
    scenario : Scenario
    result : wavehil.app.simulator.RunResult
        Its ``summary`` gives the scalar measures; ``rows``/``columns`` (``t``, ``error_m``)
        the recovery time.
    config : SimConfig, optional
        The configuration actually run (after CLI overrides); defaults to
        ``scenario.sim_config``.  Its blackouts define the recovery reference time.

    Returns
    -------
    Evaluation
    """
    c = scenario.criteria
    s = result.summary
    cfg = config if config is not None else scenario.sim_config
    checks: list[Check] = []
    stable = bool(s.get("stable"))
    if c.expect_unstable:
        checks.append(Check("expect_unstable", not stable, s.get("verdict"), "unstable"))
    if c.stable is not None:
        checks.append(Check("stable", stable == c.stable, stable, c.stable))

    def upper(name, measured, limit):
        ok = measured is not None and math.isfinite(measured) and measured <= limit
        checks.append(Check(name, bool(ok), measured, limit))

    for name in ("final_error_m", "rms_error_m", "max_error_m"):
        limit = getattr(c, name)
        if limit is not None:
            upper(name, s.get(name), limit)
    if c.final_yaw_error_rad is not None:
        y = s.get("final_yaw_error_rad")
        upper("final_yaw_error_rad", abs(y) if y is not None else None, c.final_yaw_error_rad)
    if c.ledgers_hold is not None:
        held = bool(s.get("ledger_holds"))
        checks.append(Check("ledgers_hold", held == c.ledgers_hold, held, c.ledgers_hold))
    if c.lemma1_margin_min is not None:
        # the running minimum over the run (wavehil.shared.monitors); a summary without one (a .tlog) has the final value
        m = s.get("lemma1_margin_min") if "lemma1_margin_min" in s else s.get("lemma1_margin")
        ok = m is not None and math.isfinite(m) and m >= c.lemma1_margin_min
        checks.append(Check("lemma1_margin_min", bool(ok), m, c.lemma1_margin_min))
    if c.lemma1_holds is not None:
        held = s.get("lemma1_holds")
        checks.append(Check("lemma1_holds", held is c.lemma1_holds, held, c.lemma1_holds))
    if c.recover_after_blackout_s is not None:
        end = blackout_end_s(cfg)
        rec = recovery_time_s(result, end, c.recover_error_m) if end is not None else None
        ok = rec is not None and rec <= c.recover_after_blackout_s
        checks.append(Check("recover_after_blackout_s", bool(ok), rec, c.recover_after_blackout_s))
    if c.rejected_min is not None:
        rej = int(sum((s.get("rejected") or {}).values()))
        checks.append(Check("rejected_min", rej >= c.rejected_min, rej, c.rejected_min))
    return Evaluation(passed=all(ch.passed for ch in checks), checks=checks, name=scenario.name)


def format_evaluation(ev: Evaluation) -> str:
    lines = [f"scenario      {ev.verdict}"]
    for ch in ev.checks:
        mark = "ok  " if ch.passed else "FAIL"
        op = _OPS.get(ch.criterion, "=")
        req = f"{op} {_fmt(ch.limit)}" if op else _fmt(ch.limit)
        lines.append(f"  {mark} {ch.criterion:<26} measured {_fmt(ch.measured):<12} required {req}")
    return "\n".join(lines)
