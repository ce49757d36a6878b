"""The monitors of :mod:`wavehil.shared.monitors` fed many ticks at once, in compiled code.

A harness that holds a whole run's readings (the virtual-time simulator) books them in one call
per check instead of one call per tick: :func:`energy_add_many` is
:meth:`~wavehil.shared.monitors.EnergyInequality.add` over arrays of ticks, the nine energy checks
of a tick being most of the monitors' cost.  The kernel does the same float operations in the same
order as the per-tick method, so the state it leaves (sums, minima, rings, window sums, violation
counts, the first violation) and what it returns per tick are the per-tick path's, bit for bit;
tests/test_monitor_batch.py checks it against that path.  (Lemma 1 and the saturation clock stay
out of compiled code: a kernel for them saved 2 µs a tick and cost about 2 s more of a first run's
compile; :func:`lemma1_add_many` books a batch of Lemma 1 ticks in numpy instead.)  The exact
window re-add of the per-tick path (``math.fsum``) is :func:`_fsum`, CPython's own algorithm
(Shewchuk's exact partials, then the half-even correction): an exactly rounded sum is one number,
so it is ``math.fsum``'s.

Pure bookkeeping, no I/O.  A reading the per-tick path would reject (a negative or non-finite
energy, an energy beyond 1e300 that an exact sum could overflow) sends the whole batch through
the per-tick methods instead, which book every tick before it and raise the same error.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .kernels import njit
from .monitors import ENERGY_ATOL, ENERGY_RTOL, LEMMA1_RTOL, EnergyInequality, Lemma1Window, Violation

__all__ = ["energy_add_many", "lemma1_add_many", "warm_up"]

#: span codes of the kernels' per-tick outputs
_NONE, _CUMULATIVE, _WINDOW = 0, 1, 2
_SPANS = ("", "cumulative", "window")
#: largest energy a batch takes (an exact sum of a window of such terms cannot overflow)
_BATCH_MAX = 1e300
_NEAR = EnergyInequality._NEAR


def _compiled(fn: Any) -> Any:
    return njit(cache=True)(fn)


@_compiled
def _fsum(values: NDArray[np.float64], partials: NDArray[np.float64]) -> float:  # pragma: no cover - compiled
    """``math.fsum(values)`` for finite values whose exact sum is finite (CPython's ``math_fsum``)."""
    n = 0
    for k in range(values.shape[0]):
        x = values[k]
        i = 0
        for j in range(n):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        n = i
        if x != 0.0:
            partials[n] = x
            n += 1
    hi = 0.0
    if n > 0:
        n -= 1
        hi = partials[n]
        lo = 0.0
        while n > 0:
            x = hi
            n -= 1
            y = partials[n]
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and partials[n - 1] < 0.0) or (lo > 0.0 and partials[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            yr = x - hi
            if y == yr:
                hi = x
    return float(hi)


@_compiled
def _energy_run(
    supply: NDArray[np.float64],
    demand: NDArray[np.float64],
    windowed: bool,
    state: NDArray[np.float64],
    counters: NDArray[np.int64],
    ring_s: NDArray[np.float64],
    ring_d: NDArray[np.float64],
    partials: NDArray[np.float64],
    span_out: NDArray[np.int64],
    excess_out: NDArray[np.float64],
    demand_out: NDArray[np.float64],
) -> None:  # pragma: no cover - compiled
    """EnergyInequality.add for each tick k (state: supply, demand, worst_margin, worst_window_margin,
    win_s, win_d; counters: ticks, next)."""
    total_s, total_d, worst, worst_window, win_s, win_d = state[0], state[1], state[2], state[3], state[4], state[5]
    ticks, nxt = counters[0], counters[1]
    width = ring_s.shape[0]
    for k in range(supply.shape[0]):
        s = supply[k]
        d = demand[k]
        total_s = total_s + s
        total_d = total_d + d
        ticks += 1
        span = _NONE
        excess = 0.0
        margin = total_s - total_d
        if margin < worst:
            worst = margin
        if -margin > ENERGY_RTOL * (total_s + total_d) + ENERGY_ATOL:
            span = _CUMULATIVE
            excess = -margin
        if windowed:
            i = nxt
            ws = win_s + s - ring_s[i]
            wd = win_d + d - ring_d[i]
            ring_s[i] = s
            ring_d[i] = d
            i += 1
            if i == width:
                i = 0
            nxt = i
            if i == 0 or wd - ws > -_NEAR * (ws + wd) - ENERGY_ATOL:
                ws = _fsum(ring_s, partials)
                wd = _fsum(ring_d, partials)
            win_s = ws
            win_d = wd
            if ws - wd < worst_window:
                worst_window = ws - wd
            if wd - ws > ENERGY_RTOL * (ws + wd) + ENERGY_ATOL and span == _NONE:
                span = _WINDOW
                excess = wd - ws
        span_out[k] = span
        excess_out[k] = excess
        demand_out[k] = total_d
    state[0], state[1], state[2], state[3], state[4], state[5] = total_s, total_d, worst, worst_window, win_s, win_d
    counters[0], counters[1] = ticks, nxt


def energy_add_many(
    check: EnergyInequality, t: NDArray[np.float64], supply: NDArray[np.float64], demand: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """``check.add(t[k], supply[k], demand[k])`` for every k, in order.

    Returns (what each call returned, ``check.demand`` after each call).
    """
    t = np.asarray(t, dtype=np.float64)
    s = np.ascontiguousarray(supply, dtype=np.float64)
    d = np.ascontiguousarray(demand, dtype=np.float64)
    n = s.shape[0]
    if not (bool(np.all((s >= 0.0) & (s <= _BATCH_MAX))) and bool(np.all((d >= 0.0) & (d <= _BATCH_MAX)))):
        ok = np.empty(n, dtype=np.bool_)
        after = np.empty(n)
        for k in range(n):  # the per-tick path raises at the first bad reading, as a harness feeding ticks would
            ok[k] = check.add(float(t[k]), float(s[k]), float(d[k]))
            after[k] = check.demand
        return ok, after
    state = np.array(
        [check.supply, check.demand, check.worst_margin, check.worst_window_margin, check._win_s, check._win_d]
    )
    counters = np.array([check.ticks, check._next], dtype=np.int64)
    ring_s = np.array(check._ring_s, dtype=np.float64)
    ring_d = np.array(check._ring_d, dtype=np.float64)
    partials = np.empty(ring_s.shape[0] + 1)
    span = np.empty(n, dtype=np.int64)
    excess = np.empty(n)
    after = np.empty(n)
    _energy_run(s, d, bool(check.windowed), state, counters, ring_s, ring_d, partials, span, excess, after)
    s_state = state.tolist()
    check.supply, check.demand, check.worst_margin, check.worst_window_margin, check._win_s, check._win_d = s_state
    check.ticks, check._next = (int(x) for x in counters)
    check._ring_s[:] = ring_s.tolist()
    check._ring_d[:] = ring_d.tolist()
    _book_violations(check, t, span, excess)
    return span == _NONE, after


def lemma1_add_many(
    lemma: Lemma1Window, ts: list[float], margins: list[float], supply_scales: list[float], saturated: list[bool]
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """``lemma.add(ts[k], margins[k], supply_scales[k], saturated=saturated[k])`` for every k, in order.

    Returns (what each call returned, :attr:`~Lemma1Window.last_window_increment` after each).  Elementwise
    numpy on the same float64 operations as :meth:`~Lemma1Window.add` (the window's oldest margin found by
    a search instead of popping a deque, the running minima as accumulations that keep the earlier of two
    equal values, as ``<`` does); a batch with a non-finite time or margin, or a time going back (a
    restarted vehicle), goes through :meth:`~Lemma1Window.add_many`, tick by tick.
    """
    n = len(ts)
    t = np.array(ts, dtype=np.float64).reshape(n)
    m = np.array(margins, dtype=np.float64).reshape(n)
    history = lemma._history
    if (
        n == 0
        or not (bool(np.isfinite(t).all()) and bool(np.isfinite(m).all()))
        or bool((t[1:] < t[:-1]).any())
        or (history and t[0] < history[-1][0])
    ):
        good, incs = lemma.add_many(ts, margins, supply_scales, saturated)
        return np.array(good, dtype=np.bool_).reshape(n), np.array(incs, dtype=np.float64).reshape(n)
    sat = np.array(saturated, dtype=np.bool_).reshape(n)
    scale = np.abs(np.array(supply_scales, dtype=np.float64).reshape(n))
    kept = len(history)
    h_t = np.concatenate((np.array([h[0] for h in history], dtype=np.float64), t))
    h_m = np.concatenate((np.array([h[1] for h in history], dtype=np.float64), m))
    slack = lemma.TIME_SLACK_S
    # the oldest (t, M) kept at tick k: the first with t >= t_k − W − slack (add pops the ones before it)
    oldest = np.searchsorted(h_t, (t - lemma.window_s) - slack, side="left")
    t_old, m_old = h_t[oldest], h_m[oldest]
    increment = m - m_old
    # the saturated times as add keeps them: the earliest so far, and the latest (assigned, not a maximum)
    first_sat = np.minimum.accumulate(np.concatenate(([lemma._first_saturated_t], np.where(sat, t, np.inf))))[1:]
    last_at = np.maximum.accumulate(np.where(sat, np.arange(n), -1))
    last_sat = np.where(last_at >= 0, t[np.maximum(last_at, 0)], lemma._last_saturated_t)
    window_clipped = last_sat > t_old + slack
    clean = ~window_clipped & (oldest < kept + np.arange(n))  # len(history) > 1
    tol = (lemma.atol + LEMMA1_RTOL * scale) + lemma.rtol * np.maximum(np.abs(m), np.abs(m_old))
    cumulative_bad = m < -tol
    cumulative = cumulative_bad & (first_sat > t)
    window_bad = ~cumulative & (increment < -tol)
    window = window_bad & ~window_clipped
    excused = int(np.count_nonzero(cumulative_bad & ~cumulative)) + int(np.count_nonzero(window_bad & window_clipped))
    # the state add leaves: minima kept on ties (np.minimum keeps its first argument), history, counters
    lemma.min_margin = float(np.minimum.accumulate(np.concatenate(([lemma.min_margin], m)))[-1])
    lemma.min_window_increment = float(
        np.minimum.accumulate(np.concatenate(([lemma.min_window_increment], increment)))[-1]
    )
    lemma.min_clean_increment = float(
        np.minimum.accumulate(np.concatenate(([lemma.min_clean_increment], increment[clean])))[-1]
    )
    lemma._first_saturated_t = float(first_sat[-1])
    lemma._last_saturated_t = float(last_sat[-1])
    lemma.last_window_increment = float(increment[-1])
    lemma.ticks += n
    lemma.excused += excused
    history.clear()
    history.extend(zip(h_t[oldest[-1] :].tolist(), h_m[oldest[-1] :].tolist(), strict=True))
    failed = cumulative | window
    bad = np.flatnonzero(failed)
    if bad.size:
        lemma.violations += int(bad.size)
        if lemma.first is None:
            k = int(bad[0])
            if cumulative[k]:
                lemma.first = Violation(float(t[k]), "cumulative", float(-m[k]))
            else:
                lemma.first = Violation(float(t[k]), "window", float(-increment[k]))
    return ~failed, increment


def _book_violations(check: Any, t: NDArray[np.float64], span: NDArray[np.int64], excess: NDArray[np.float64]) -> None:
    bad = np.flatnonzero(span != _NONE)
    if bad.size:
        check.violations += int(bad.size)
        if check.first is None:
            k = int(bad[0])
            check.first = Violation(float(t[k]), _SPANS[int(span[k])], float(excess[k]))


def warm_up() -> None:
    """Load (on a first run: compile) the kernels, on throwaway checks: no state anywhere changes."""
    empty = np.empty(0)
    energy_add_many(EnergyInequality("warm-up", 2), empty, empty, empty)
    probe = EnergyInequality("warm-up", 2)
    energy_add_many(probe, np.zeros(3), np.ones(3), np.ones(3))  # the window's exact re-add too
