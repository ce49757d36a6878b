"""Monitors that can fail: the energy chain per direction, Lemma 1 over windows, rotor saturation.

Pure bookkeeping, no I/O.  A harness feeds each monitor once per network tick j (t_j = j·T_N) and
reads its verdict; the same classes serve the simulator, the real-time vehicle, the recorder and the
dashboard (docs/theory.md §4.6).

* :class:`EnergyInequality` checks one link ``demand ≤ supply`` of the energy chain of
  docs/theory.md §3.4 and §4.2 (e.g. the sampled Σ|u_s|² against the plant port's ∫|u_p|² dt, or
  a receiver's emitted against the sender's E_s), cumulatively (every prefix) and, where the
  inequality holds block by block, over a sliding window of the last ``window_ticks`` ticks.  A
  window catches a local excess that the slack built up earlier in the run would hide from the
  cumulative check.
* :class:`Lemma1Window` keeps the running minimum of the Lemma 1 margin
  ``M(t) = ∫₀ᵗ (v̄ᵀū − ε_b v̄ᵀv̄) dt − (V(t) − V(0))`` (ISIS-11-104 Sec. VI, docs/theory.md §2.4),
  and the minimum over all windows of its increment ``M(t) − M(t − W)``: Lemma 1 is the pointwise
  inequality V̇ ≤ v̄ᵀū − ε_b v̄ᵀv̄, so every window's increment is ≥ 0 while it holds.
* :class:`SaturationClock` adds up the time any rotor command sat at a thrust limit.

Tolerances (floating point, not physics):

* :data:`ENERGY_RTOL` = 1e-9 relative to the two sides' sum, plus :data:`ENERGY_ATOL` = 1e-12.  Every
  side is a float64 sum of n non-negative terms, whose rounding error is at most n·2⁻⁵³ of the
  sum; 1e-9 covers n up to 10⁷ terms (a run of 5 h at 500 ticks/s, 4 channels), while an energy
  excess of one part in a million is still caught.  The absolute term covers blocks where both sides
  are (near) zero.
* :data:`LEMMA1_ATOL` = 1e-9 plus :data:`LEMMA1_RTOL` = 1e-12 of ∫|supply| (the margin is a difference
  of two integrals that grow over the run).  The margin's increment over a tick is computed from
  the RK4-integrated supply and the storage V evaluated at the state: both are exact up to the
  integrator's local error O(h⁵) and rounding; in the default runs its smallest increment is 0 to
  within 1e-12 (docs/theory.md §4.6 gives the measurement).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = [
    "ENERGY_ATOL",
    "ENERGY_RTOL",
    "FLOAT32_RTOL",
    "LEMMA1_ATOL",
    "LEMMA1_RTOL",
    "EnergyInequality",
    "Increments",
    "Lemma1Window",
    "ReceiverLedger",
    "SaturationClock",
    "Violation",
    "window_ticks",
]

ENERGY_RTOL = 1e-9
ENERGY_ATOL = 1e-12
LEMMA1_ATOL = 1e-9
LEMMA1_RTOL = 1e-12
#: Rounding of a margin sent as a float32 (WAVEHIL_LOOP_STATUS): 2⁻²⁴ of its size at each end of a
#: window, doubled.
FLOAT32_RTOL = 2.0**-22


_INF = math.inf
_fsum = math.fsum


def window_ticks(window_s: float, period_s: float) -> int:
    """The number of whole ticks of ``period_s`` in a window of ``window_s`` seconds (at least 1)."""
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"monitor window must be a finite number of seconds > 0, got {window_s!r}")
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"network period must be a finite number of seconds > 0, got {period_s!r}")
    return max(1, int(round(window_s / period_s)))


@dataclass(frozen=True)
class Violation:
    """The first time a check failed: when, over what span, and by how much."""

    t: float
    span: str  # "cumulative" or "window"
    excess: float  # demand − supply (energy) or −increment (Lemma 1), > tolerance

    def as_dict(self) -> dict[str, float | str]:
        return {"t": self.t, "span": self.span, "excess": self.excess}


def _energy_delta(name: str, value: float) -> float:
    x = float(value)
    if not (math.isfinite(x) and x >= 0.0):
        raise ValueError(f"{name} must be a finite energy >= 0, got {value!r}")
    return x


class Increments:
    """Per-tick increments of a cumulative energy that its owner may reset to zero.

    :meth:`delta` returns the growth since the last call; after a reset (``reset`` True, or the
    value went down) the whole new value counts as growth.
    """

    __slots__ = ("last",)

    def __init__(self) -> None:
        self.last = 0.0

    def delta(self, value: float, reset: bool = False) -> float:
        v = value if type(value) is float else float(value)
        d = v if reset or v < self.last else v - self.last
        self.last = v
        return d


def _finite(x: float) -> float | None:
    """``x``, or None for a non-finite value (JSON has no inf or NaN)."""
    return x if math.isfinite(x) else None


class _Check:
    """What every check has: a count of violations and the first one."""

    __slots__ = ("violations", "first")
    violations: int
    first: Violation | None

    def _violated(self, t: float, span: str, excess: float) -> bool:
        self.violations += 1
        if self.first is None:
            self.first = Violation(t, span, excess)
        return False

    @property
    def holds(self) -> bool:
        return self.violations == 0


class EnergyInequality(_Check):
    """One link ``demand ≤ supply`` of the energy chain, cumulative and over sliding windows.

    Parameters
    ----------
    name : str
        What the check is, e.g. ``"up sampled <= port"``.
    window_ticks : int
        Length of the sliding window in ticks (>= 1).
    windowed : bool
        Check the windows too.  Only for a link that holds block by block (the IPES step, the
        downsampler, the hold, the sender against its sampler); a receiver may spend in one
        window the energy sent in an earlier one, and a filter may release energy it stored, so
        those hold for every prefix only.

    Feed :meth:`add` once per tick with that tick's energies (``>= 0``).
    """

    __slots__ = (
        "name",
        "windowed",
        "supply",
        "demand",
        "ticks",
        "worst_margin",
        "worst_window_margin",
        "_ring_s",
        "_ring_d",
        "_win_s",
        "_win_d",
        "_next",
    )

    #: A window whose running sums come within this fraction of a violation is re-added exactly.
    _NEAR = 1e-6

    def __init__(self, name: str, window_ticks: int, windowed: bool = True) -> None:
        if isinstance(window_ticks, bool) or not isinstance(window_ticks, int) or window_ticks < 1:
            raise ValueError(f"window_ticks must be an integer >= 1, got {window_ticks!r}")
        self.name = name
        self.windowed = windowed
        self.supply = 0.0
        self.demand = 0.0
        self.ticks = 0
        self.violations = 0
        self.first: Violation | None = None
        self.worst_margin = math.inf  # min over prefixes of supply − demand
        self.worst_window_margin = math.inf  # min over windows of supply − demand
        self._ring_s = [0.0] * window_ticks  # the window's per-tick energies, oldest at _next
        self._ring_d = [0.0] * window_ticks
        self._win_s = 0.0  # running sums of the rings, re-added exactly once per window
        self._win_d = 0.0
        self._next = 0

    @staticmethod
    def tolerance(supply: float, demand: float) -> float:
        """The rounding allowance for comparing two sums of non-negative terms (module docstring)."""
        return ENERGY_RTOL * (supply + demand) + ENERGY_ATOL

    def add(self, t: float, supply: float, demand: float) -> bool:
        """Book one tick's ``supply`` and ``demand``; True if the inequality still holds."""
        s = supply if type(supply) is float else float(supply)
        d = demand if type(demand) is float else float(demand)
        if not (0.0 <= s < _INF):
            _energy_delta(f"{self.name}: supply", supply)
        if not (0.0 <= d < _INF):
            _energy_delta(f"{self.name}: demand", demand)
        total_s = self.supply + s
        total_d = self.demand + d
        self.supply = total_s
        self.demand = total_d
        self.ticks += 1
        ok = True
        margin = total_s - total_d
        if margin < self.worst_margin:
            self.worst_margin = margin
        if -margin > ENERGY_RTOL * (total_s + total_d) + ENERGY_ATOL:
            ok = self._violated(t, "cumulative", -margin)
        if self.windowed:
            i = self._next
            ring_s, ring_d = self._ring_s, self._ring_d
            win_s = self._win_s + s - ring_s[i]
            win_d = self._win_d + d - ring_d[i]
            ring_s[i] = s
            ring_d[i] = d
            i += 1
            if i == len(ring_s):
                i = 0
            self._next = i
            # the running sums drift by rounding; near a violation, and once per window, add exactly
            if i == 0 or win_d - win_s > -self._NEAR * (win_s + win_d) - ENERGY_ATOL:
                win_s = _fsum(ring_s)
                win_d = _fsum(ring_d)
            self._win_s, self._win_d = win_s, win_d
            if win_s - win_d < self.worst_window_margin:
                self.worst_window_margin = win_s - win_d
            if win_d - win_s > ENERGY_RTOL * (win_s + win_d) + ENERGY_ATOL and ok:
                ok = self._violated(t, "window", win_d - win_s)
        return ok

    def as_dict(self) -> dict[str, object]:
        return {
            "holds": self.holds,
            "supply": self.supply,
            "demand": self.demand,
            "worst_margin": _finite(self.worst_margin),
            "worst_window_margin": _finite(self.worst_window_margin) if self.windowed else None,
            "violations": self.violations,
            "first_violation": None if self.first is None else self.first.as_dict(),
        }


class ReceiverLedger:
    """A node's receivers, across live switches: what they emitted against the largest E_s known.

    ``emitted ≤ known`` for every prefix (docs/theory.md §4.1): each receiver keeps it by itself, so
    this fails only when energy is spent twice, e.g. by a fresh receiver after a switch that is handed
    the sender's whole cumulative energy.  Feed :meth:`observe` with the node's cumulative emitted
    energy (all receivers so far) and the current receiver's ``sent_known``.
    """

    __slots__ = ("check", "_known_max", "_known", "_emitted")

    def __init__(self, name: str) -> None:
        self.check = EnergyInequality(name, 1, windowed=False)
        self._known_max = 0.0
        self._known = Increments()
        self._emitted = Increments()

    def observe(self, t: float, emitted: float, known: float, passive: bool = True) -> bool:
        """Book tick t; True if the ledger still holds.  ``passive`` False (a ``hold_last`` receiver, which
        keeps no ledger): the tick is not checked."""
        if known > self._known_max:
            self._known_max = float(known)
        supply, demand = self._known.delta(self._known_max), self._emitted.delta(emitted)
        return self.check.add(t, supply, demand) if passive else True


class Lemma1Window(_Check):
    """Running minimum of the Lemma 1 margin, cumulative and over sliding windows of its increment.

    Parameters
    ----------
    window_s : float
        Window length W in seconds: each :meth:`add` compares M(t) with the oldest margin booked
        at or after t − W (while the run is shorter than W, with the first one).
    atol, rtol : float
        Tolerance ``atol + rtol·max(|M(t)|, |M(t − W)|)`` on top of the integrator's allowance
        (module docstring); for a margin that travelled as a float32 (telemetry) use
        :data:`FLOAT32_RTOL`.

    Feed :meth:`add` once per tick (or telemetry frame) with the time, the margin M(t) and, for the
    tolerance, the magnitude of the supply integral ∫(v̄ᵀū − ε_b v̄ᵀv̄) dt.  A non-finite margin (the
    plant blew up) is counted as a violation, never raises; a time that goes back (a restarted
    vehicle) starts the window afresh.
    """

    __slots__ = (
        "window_s",
        "atol",
        "rtol",
        "_history",
        "min_margin",
        "min_window_increment",
        "last_window_increment",
        "min_clean_increment",
        "excused",
        "ticks",
        "_first_saturated_t",
        "_last_saturated_t",
    )

    #: Times within this of the window's start count as inside it (t_j = j·T_N in float64).
    TIME_SLACK_S = 1e-9

    def __init__(self, window_s: float, atol: float = LEMMA1_ATOL, rtol: float = 0.0) -> None:
        w = float(window_s)
        if not (math.isfinite(w) and w > 0):
            raise ValueError(f"Lemma 1 window must be a finite number of seconds > 0, got {window_s!r}")
        if not (math.isfinite(atol) and atol >= 0 and math.isfinite(rtol) and rtol >= 0):
            raise ValueError(f"Lemma 1 tolerances must be finite and >= 0, got atol={atol!r}, rtol={rtol!r}")
        self.window_s = w
        self.atol = float(atol)
        self.rtol = float(rtol)
        self._history: deque[tuple[float, float]] = deque()  # (t, M) over the last window, oldest first
        self.min_margin = math.inf
        self.min_window_increment = math.inf
        self.last_window_increment = math.nan
        self.min_clean_increment = math.inf  # over the windows without a saturated rotor
        self.violations = 0
        self.excused = 0  # deficits in a window with a saturated rotor, where the lemma does not apply
        self.first: Violation | None = None
        self.ticks = 0
        self._first_saturated_t = math.inf
        self._last_saturated_t = -math.inf

    def add(self, t: float, margin: float, supply_scale: float = 0.0, saturated: bool = False) -> bool:
        """Book M(t); True unless M or its increment over the last window is below −tolerance.

        ``saturated``: a rotor command was clipped since the last call.  Lemma 1 assumes the
        applied thrusts are the controller's (docs/theory.md §2.4), so a deficit of a window that
        contains a clipped step, or of the cumulative margin after the first one, is counted in
        :attr:`excused` instead of :attr:`violations`; the minima include every window.
        """
        m = float(margin)
        t = float(t)
        self.ticks += 1
        if saturated:
            self._first_saturated_t = min(self._first_saturated_t, t)
            self._last_saturated_t = t
        if not (math.isfinite(m) and math.isfinite(t)):
            self.last_window_increment = math.nan
            return self._violated(t, "cumulative", math.inf)
        history = self._history
        if history and t < history[-1][0]:
            history.clear()
        history.append((t, m))
        while history[0][0] < t - self.window_s - self.TIME_SLACK_S:
            history.popleft()
        t_old, m_old = history[0]
        increment = m - m_old
        self.last_window_increment = increment
        # (the minima as min(old, new) keeps them: the old one unless the new one is smaller)
        if m < self.min_margin:
            self.min_margin = m
        if increment < self.min_window_increment:
            self.min_window_increment = increment
        window_clipped = self._last_saturated_t > t_old + self.TIME_SLACK_S
        if not window_clipped and len(history) > 1 and increment < self.min_clean_increment:
            self.min_clean_increment = increment
        tol = self.atol + LEMMA1_RTOL * abs(float(supply_scale)) + self.rtol * max(abs(m), abs(m_old))
        if m < -tol:
            if self._first_saturated_t > t:
                return self._violated(t, "cumulative", -m)
            self.excused += 1
        if increment < -tol:
            if not window_clipped:
                return self._violated(t, "window", -increment)
            self.excused += 1
        return True

    def add_many(
        self, ts: list[float], margins: list[float], supply_scales: list[float], saturated: list[bool]
    ) -> tuple[list[bool], list[float]]:
        """:meth:`add` for each tick k in turn (the same operations in the same order, without a call
        per tick); returns what each call returned and :attr:`last_window_increment` after each."""
        good: list[bool] = []
        increments: list[float] = []
        history = self._history
        append, popleft = history.append, history.popleft
        window, slack, atol, rtol = self.window_s, self.TIME_SLACK_S, self.atol, self.rtol
        isfinite = math.isfinite
        for k in range(len(ts)):
            m = float(margins[k])
            t = float(ts[k])
            self.ticks += 1
            if saturated[k]:
                self._first_saturated_t = min(self._first_saturated_t, t)
                self._last_saturated_t = t
            if not (isfinite(m) and isfinite(t)):
                self.last_window_increment = math.nan
                good.append(self._violated(t, "cumulative", math.inf))
                increments.append(math.nan)
                continue
            if history and t < history[-1][0]:
                history.clear()
            append((t, m))
            while history[0][0] < t - window - slack:
                popleft()
            t_old, m_old = history[0]
            increment = m - m_old
            self.last_window_increment = increment
            increments.append(increment)
            if m < self.min_margin:
                self.min_margin = m
            if increment < self.min_window_increment:
                self.min_window_increment = increment
            window_clipped = self._last_saturated_t > t_old + slack
            if not window_clipped and len(history) > 1 and increment < self.min_clean_increment:
                self.min_clean_increment = increment
            tol = atol + LEMMA1_RTOL * abs(float(supply_scales[k])) + rtol * max(abs(m), abs(m_old))
            ok = True
            if m < -tol:
                if self._first_saturated_t > t:
                    ok = self._violated(t, "cumulative", -m)
                else:
                    self.excused += 1
            if ok and increment < -tol:
                if not window_clipped:
                    ok = self._violated(t, "window", -increment)
                else:
                    self.excused += 1
            good.append(ok)
        return good, increments

    def as_dict(self) -> dict[str, object]:
        return {
            "holds": self.holds,
            "window_s": self.window_s,
            "margin_min": _finite(self.min_margin),
            "window_increment_min": _finite(self.min_window_increment),
            "unsaturated_window_increment_min": _finite(self.min_clean_increment),
            "violations": self.violations,
            "excused_while_saturated": self.excused,
            "first_violation": None if self.first is None else self.first.as_dict(),
        }


class SaturationClock:
    """Time with a rotor command at a thrust limit (the rotor model's T_id ∈ [0, T_max] clip).

    Two ways in: :meth:`add_steps` with the integrator's count of clipped vehicle steps (exact, both
    harnesses), or :meth:`add_sample` with a telemetry sample's bitmask (bit i = rotor i+1) at time
    t, which counts the interval up to the next sample as saturated when the mask is non-zero.
    """

    __slots__ = ("seconds", "_last_t", "_last_mask", "episodes", "_was")

    def __init__(self) -> None:
        self.seconds = 0.0
        self._last_t = math.nan
        self._last_mask = 0
        self.episodes = 0  # runs of consecutive saturated samples or steps
        self._was = False

    def add_steps(self, steps: int, step_s: float) -> None:
        """Book ``steps`` clipped steps of ``step_s`` each since the last call."""
        if steps < 0 or not (math.isfinite(step_s) and step_s > 0):
            raise ValueError(f"saturated steps must be >= 0 and the step > 0 s, got {steps!r}, {step_s!r}")
        self.seconds += steps * step_s
        self._edge(steps > 0)

    def add_steps_many(self, totals: list[int], last: int, step_s: float) -> list[float]:
        """:meth:`add_steps` for each tick, given the running count of clipped steps ``totals`` (``last``:
        the count at the previous call); returns :attr:`seconds` after each."""
        out: list[float] = []
        for total in totals:
            steps = total - last
            last = total
            if steps:
                self.add_steps(steps, step_s)
            else:
                self._no_steps(step_s)
            out.append(self.seconds)
        return out

    def _no_steps(self, step_s: float) -> None:
        """:meth:`add_steps` of 0 steps: ``seconds + 0 * step_s`` is ``seconds`` (a float ≥ 0 plus +0.0)."""
        if not (math.isfinite(step_s) and step_s > 0):
            raise ValueError(f"saturated steps must be >= 0 and the step > 0 s, got 0, {step_s!r}")
        self._was = False

    def add_sample(self, t: float, mask: int) -> None:
        """A telemetry sample at ``t`` with saturation bitmask ``mask``; a time going back restarts."""
        if not math.isfinite(t):
            return
        if math.isfinite(self._last_t) and t >= self._last_t and self._last_mask:
            self.seconds += t - self._last_t
        self._last_t = t
        self._last_mask = int(mask) & 0xF
        self._edge(bool(self._last_mask))

    def _edge(self, saturated: bool) -> None:
        if saturated and not self._was:
            self.episodes += 1
        self._was = saturated
