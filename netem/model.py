"""Pure, seeded network-impairment model (netem-like) for one link direction.

The model is a discrete-event object driven by the caller's clock: packets are
handed in with :meth:`ImpairedLink.send` at time ``t_s`` and collected with
:meth:`ImpairedLink.deliver` once the caller's clock has reached their due
time. No sockets, no wall clock, no global state, no output; the same seed
and the same call sequence give identical results.

Per ``send()`` the link decides, in this order (netem's order where netem has
one): schedule entries due by ``t_s`` are applied; the jitter chain and the
loss chain advance by one step (always, so blackouts or duplicates never shift
them); blackout (drop, counted as ``blackout_dropped``); duplicate decision
(independent of loss, as netem, so a lost original can still have a delivered
copy); loss; then for each surviving copy (original first) the queue limit,
the delay (base + jitter, or the trace), FIFO / rate spacing and corruption.

Random streams
    ``numpy.random.SeedSequence(seed).spawn(5)`` gives one PCG64 generator per
    feature, in this order: delay, loss, duplicate, corrupt, reorder. Every
    stream is consumed in fixed-size blocks of :data:`BLOCK` sends whatever the
    parameters are, so the draw used by packet ``i`` of one feature never
    depends on any other feature's parameters (e.g. changing ``duplicate``
    does not change which packets are lost, nor the delays of the originals).
    The ``reorder`` stream is reserved (the boolean ``reorder`` policy needs no
    randomness) so that a future netem-style ``reorder PCT`` cannot shift the
    others.

Examples
--------
>>> link = ImpairedLink(LinkProfile(delay_ms=20.0, jitter_ms=5.0, loss=0.01), seed=1)
>>> link.send(0.0, b"hello")
>>> [d.payload for d in link.deliver(1.0)]
[b'hello']
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from array import array
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from heapq import heappop, heappush
from typing import Any

import numpy as np

from .jitter import (
    _INV_SQRT2,
    _NEG_INV_A,
    _PARETO_MEAN,
    _PARETO_STD,
    _TINY,
    JITTER_DISTS,
    PARETONORMAL_SCALE,
    gaussian_corr,
)
from .trace import DelayLossTrace

__all__ = [
    "BLOCK",
    "GilbertElliott",
    "LinkProfile",
    "Delivery",
    "LinkStats",
    "DelayLossTrace",
    "ImpairedLink",
]

#: Number of sends per pre-drawn random block (per stream).
BLOCK = 1024

_INF = math.inf
# the copies of one send that the link queues, by (lost, duplicated): 0 the original, 1 the duplicate
_COPIES = (((0,), (0, 1)), ((), (1,)))


# --------------------------------------------------------------------------- validation helpers
def _real(name: str, value: Any) -> float:
    """Return ``value`` as float, or raise ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    return float(value)


def _check_prob(name: str, value: Any) -> float:
    v = _real(name, value)
    if not 0.0 <= v <= 1.0:  # also rejects NaN
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


def _check_corr(name: str, value: Any) -> float:
    v = _real(name, value)
    if not 0.0 <= v < 1.0:
        raise ValueError(f"{name} must be in [0, 1), got {value!r}")
    return v


def _check_nonneg(name: str, value: Any) -> float:
    v = _real(name, value)
    if not 0.0 <= v < _INF:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class GilbertElliott:
    """Gilbert–Elliott burst-loss model (netem ``loss gemodel p r 1-h 1-k``).

    A two-state Markov chain (Good, Bad) advanced once per packet: the state
    transition is drawn first, then the loss in the *new* state (as netem's
    ``loss_gilb_ell``). The chain starts in Good (as netem).

    Parameters
    ----------
    p : float
        P(Good -> Bad) per packet, in [0, 1].
    r : float
        P(Bad -> Good) per packet, in [0, 1].
    loss_bad : float, default 1.0
        ``1-h``: loss probability in the Bad state, in [0, 1].
    loss_good : float, default 0.0
        ``1-k``: loss probability in the Good state, in [0, 1].

    Notes
    -----
    With ``p + r > 0`` the stationary probability of Bad is ``p / (p + r)``
    and the long-run loss rate is ``(p * loss_bad + r * loss_good) / (p + r)``
    (:attr:`mean_loss`). The sojourn in Bad is geometric with mean ``1 / r``
    packets, so in the simple Gilbert case (``loss_bad = 1, loss_good = 0``)
    the mean loss-burst length is ``1 / r``. With ``p = r = 0`` the chain
    stays in Good and the loss rate is ``loss_good``.
    """

    p: float
    r: float
    loss_bad: float = 1.0
    loss_good: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p", "r", "loss_bad", "loss_good"):
            object.__setattr__(self, name, _check_prob(f"GilbertElliott.{name}", getattr(self, name)))

    def validate(self) -> None:
        """Raise ValueError if a field is outside [0, 1] or not a number."""
        for name in ("p", "r", "loss_bad", "loss_good"):
            _check_prob(f"GilbertElliott.{name}", getattr(self, name))

    @property
    def bad_fraction(self) -> float:
        """Stationary probability of the Bad state (0 if ``p = r = 0``)."""
        s = self.p + self.r
        return self.p / s if s > 0 else 0.0

    @property
    def mean_loss(self) -> float:
        """Long-run loss rate ``(p * loss_bad + r * loss_good) / (p + r)``."""
        s = self.p + self.r
        if s == 0:
            return self.loss_good
        return (self.p * self.loss_bad + self.r * self.loss_good) / s


_PROFILE_FIELDS: frozenset[str] = frozenset()  # filled after the class definition


@dataclass(frozen=True)
class LinkProfile:
    """Impairment parameters of one link direction (immutable, validated).

    Parameters
    ----------
    delay_ms : float, default 0
        Base one-way delay in ms, finite and >= 0.
    jitter_ms : float, default 0
        Jitter scale in ms, finite and >= 0. The packet delay is
        ``max(0, delay_ms + jitter_ms * T)`` with ``T`` of shape ``jitter_dist``.
    jitter_dist : {"uniform", "normal", "pareto", "paretonormal"}
        Shape of ``T`` (precise definitions in :mod:`wavehil.netem.jitter`):
        ``uniform`` = uniform on (-1, 1), i.e. ``delay_ms ± jitter_ms`` (std
        ``jitter_ms / sqrt(3)``); ``normal`` = N(0, 1) (std ``jitter_ms``);
        ``pareto`` = netem's Pareto shape (``a = 3``) standardised to mean 0 and
        std 1, so the delay has mean ``delay_ms``, std ``jitter_ms`` and minimum
        ``delay_ms - 0.577 jitter_ms``; ``paretonormal`` = netem's
        ``0.25 normal + 0.75 pareto`` (comonotone) mix, standardised likewise.
        Before clipping at 0 every shape has mean ``delay_ms``.
    jitter_corr : float, default 0
        Requested lag-1 Pearson autocorrelation of successive jitter draws, in
        [0, 1). Implemented as an AR(1) chain on a standard normal mapped
        through the shape (Gaussian copula), so the marginal distribution is
        exactly preserved; the AR coefficient is calibrated per shape
        (:func:`wavehil.netem.jitter.gaussian_corr`).
    reorder : bool, default False
        False = FIFO: a packet's due time is ``max(own, latest due time so
        far)``, so it is never delivered before one sent earlier. True =
        packets may overtake when their delays differ by more than the
        inter-packet gap (as netem's tfifo without ``rate``).
    loss : float, default 0
        Mean loss probability in [0, 1] (ignored if ``gilbert_elliott`` is set).
    loss_corr : float, default 0
        Lag-1 correlation of successive loss events, in [0, 1), *preserving*
        the mean rate: a two-state Markov chain on the loss indicator with
        ``P(lost | previous lost) = loss + loss_corr (1 - loss)`` and
        ``P(lost | previous delivered) = loss (1 - loss_corr)``; its stationary
        loss probability is ``loss`` and its lag-k correlation is
        ``loss_corr**k``. Mean loss-burst length
        ``1 / ((1 - loss)(1 - loss_corr))`` packets, mean gap between bursts
        ``1 / (loss (1 - loss_corr))``. (netem's own loss correlation does not
        preserve the rate.) The first packet is lost with probability ``loss``.
    gilbert_elliott : GilbertElliott or mapping or None
        Burst-loss model replacing ``loss``/``loss_corr``; a mapping is
        converted with ``GilbertElliott(**mapping)``.
    duplicate : float, default 0
        Probability in [0, 1] that a packet is also delivered a second time.
        Decided independently of loss (as netem): a lost original with a
        duplicate still yields one (duplicate) delivery. The copy is never
        lost by the loss model, is never duplicated again, gets its own jitter
        draw (``z_copy = rho_g z + sqrt(1 - rho_g**2) e`` from the duplicate
        stream, where ``z`` is the original's Gaussian state, so the marginal
        is preserved) and its own corruption decision, and is queued after the
        original.
    corrupt : float, default 0
        Probability in [0, 1] that one uniformly chosen bit of a delivered
        copy's payload is flipped (empty payloads cannot be corrupted).
    rate_kbps : float or None, default None
        Serialisation rate in kbit/s (1 kbit = 1000 bit), finite and > 0.
        As netem ``rate``: ``due = max(t_s + delay, latest due so far) +
        8 * len(payload) / (1000 * rate_kbps)``; queue-aware and implies FIFO.
        Only the payload bytes count (no header overhead).
    queue_limit : int, default 1000
        Maximum number of packets inside the link (>= 1): a copy arriving when
        ``queue_limit`` packets have a due time later than ``t_s`` is dropped
        (``queue_dropped``). Packets already due count as gone even if the
        caller has not called ``deliver()`` yet, so the result does not depend
        on the polling cadence.
    blackouts : tuple of (start_s, end_s)
        Packets *sent* at ``start_s <= t_s < end_s`` are dropped (counted as
        ``blackout_dropped``); ``end_s >= start_s``, both finite; windows may
        overlap. Packets already in flight are not affected.

    Raises
    ------
    ValueError
        From :meth:`validate` (called by ``__post_init__``), naming the field
        and the value, e.g. ``loss must be in [0, 1], got 1.5``.
    """

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    jitter_dist: str = "uniform"
    jitter_corr: float = 0.0
    reorder: bool = False
    loss: float = 0.0
    loss_corr: float = 0.0
    gilbert_elliott: GilbertElliott | None = None
    duplicate: float = 0.0
    corrupt: float = 0.0
    rate_kbps: float | None = None
    queue_limit: int = 1000
    blackouts: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("delay_ms", "jitter_ms", "jitter_corr", "loss", "loss_corr", "duplicate", "corrupt"):
            set_(self, name, _real(name, getattr(self, name)))
        if self.rate_kbps is not None:
            set_(self, "rate_kbps", _real("rate_kbps", self.rate_kbps))
        if isinstance(self.reorder, (bool, np.bool_)):
            set_(self, "reorder", bool(self.reorder))
        if isinstance(self.queue_limit, np.integer):
            set_(self, "queue_limit", int(self.queue_limit))
        ge = self.gilbert_elliott
        if isinstance(ge, Mapping):
            try:
                ge = GilbertElliott(**ge)
            except TypeError as exc:
                raise ValueError(f"gilbert_elliott: {exc}") from None
            set_(self, "gilbert_elliott", ge)
        set_(self, "blackouts", self._normalise_blackouts(self.blackouts))
        self.validate()

    @staticmethod
    def _normalise_blackouts(value: Any) -> tuple[tuple[float, float], ...]:
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ValueError(f"blackouts must be a sequence of (start_s, end_s) pairs, got {value!r}")
        out = []
        for i, win in enumerate(value):
            if isinstance(win, (str, bytes)) or not isinstance(win, Sequence) or len(win) != 2:
                raise ValueError(f"blackouts[{i}] must be a (start_s, end_s) pair, got {win!r}")
            out.append((_real(f"blackouts[{i}].start_s", win[0]), _real(f"blackouts[{i}].end_s", win[1])))
        return tuple(out)

    def validate(self) -> None:
        """Check every field; raise ValueError naming the field and value.

        Raises
        ------
        ValueError
            On negative/NaN/infinite delay or jitter, probabilities outside
            [0, 1], correlations outside [0, 1), an unknown ``jitter_dist``, a
            non-positive or non-finite ``rate_kbps``, ``queue_limit < 1``, a
            non-bool ``reorder``, a bad ``gilbert_elliott``, or a blackout with
            ``end_s < start_s`` or non-finite ends.
        """
        _check_nonneg("delay_ms", self.delay_ms)
        _check_nonneg("jitter_ms", self.jitter_ms)
        if not isinstance(self.jitter_dist, str) or self.jitter_dist not in JITTER_DISTS:
            raise ValueError(
                f"jitter_dist must be one of {', '.join(map(repr, JITTER_DISTS))}, got {self.jitter_dist!r}"
            )
        _check_corr("jitter_corr", self.jitter_corr)
        if not isinstance(self.reorder, bool):
            raise ValueError(f"reorder must be a bool, got {self.reorder!r}")
        _check_prob("loss", self.loss)
        _check_corr("loss_corr", self.loss_corr)
        if self.gilbert_elliott is not None:
            if not isinstance(self.gilbert_elliott, GilbertElliott):
                raise ValueError(
                    f"gilbert_elliott must be a GilbertElliott, a mapping or None, got {self.gilbert_elliott!r}"
                )
            self.gilbert_elliott.validate()
        _check_prob("duplicate", self.duplicate)
        _check_prob("corrupt", self.corrupt)
        if self.rate_kbps is not None:
            v = _real("rate_kbps", self.rate_kbps)
            if not 0.0 < v < _INF:
                raise ValueError(f"rate_kbps must be finite and > 0 (or None), got {self.rate_kbps!r}")
        if isinstance(self.queue_limit, bool) or not isinstance(self.queue_limit, int) or self.queue_limit < 1:
            raise ValueError(f"queue_limit must be an int >= 1, got {self.queue_limit!r}")
        for i, win in enumerate(self._normalise_blackouts(self.blackouts)):
            start, end = win
            if not (math.isfinite(start) and math.isfinite(end)):
                raise ValueError(f"blackouts[{i}] must have finite start_s and end_s, got {win!r}")
            if end < start:
                raise ValueError(f"blackouts[{i}] must have end_s >= start_s, got {win!r}")

    def replace(self, **changes: Any) -> LinkProfile:
        """Return a copy with ``changes`` applied, validated.

        Parameters
        ----------
        **changes
            Field names and new values.

        Returns
        -------
        LinkProfile

        Raises
        ------
        ValueError
            For unknown field names or invalid values.
        """
        unknown = sorted(set(changes) - _PROFILE_FIELDS)
        if unknown:
            raise ValueError(f"unknown LinkProfile field(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    @property
    def mean_loss(self) -> float:
        """Long-run loss probability of the loss model (excluding blackouts/queue)."""
        if self.gilbert_elliott is not None:
            return self.gilbert_elliott.mean_loss
        return self.loss

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict; ``LinkProfile(**d)`` rebuilds an equal profile."""
        d = dataclasses.asdict(self)
        d["blackouts"] = [list(w) for w in self.blackouts]
        return d


_PROFILE_FIELDS = frozenset(f.name for f in dataclasses.fields(LinkProfile))


# --------------------------------------------------------------------------- results
@dataclass(frozen=True, slots=True)
class Delivery:
    """One packet copy leaving the link.

    Attributes
    ----------
    payload : bytes
        Payload as delivered (one bit flipped if ``corrupted``).
    sent_s : float
        Time ``send()`` was called.
    due_s : float
        Delivery time (``>= sent_s``).
    index : int
        Send index (0, 1, 2, ... in order of ``send()`` calls, dropped packets
        included); a duplicate shares its original's index.
    duplicate : bool
        True for the extra copy made by ``duplicate``.
    corrupted : bool
        True if a bit of the payload was flipped.
    """

    payload: bytes
    sent_s: float
    due_s: float
    index: int
    duplicate: bool
    corrupted: bool


class _DeliveryFields:
    """:class:`Delivery`'s slots in the same layout, writable: a plain ``__init__`` fills them (slot stores,
    not the frozen dataclass's ``object.__setattr__`` per field) and ``__class__`` assignment, which
    CPython allows between classes of one slot layout, makes the object a Delivery."""

    __slots__ = Delivery.__slots__

    def __init__(self, payload: bytes, sent_s: float, due_s: float, index: int, duplicate: bool, corrupted: bool):
        self.payload = payload
        self.sent_s = sent_s
        self.due_s = due_s
        self.index = index
        self.duplicate = duplicate
        self.corrupted = corrupted


if (
    Delivery.__slots__ != tuple(f.name for f in dataclasses.fields(Delivery))
    or Delivery.__slots__ != (_DeliveryFields.__init__.__code__.co_varnames[1:7])
):  # pragma: no cover - guards an edit of Delivery
    raise ImportError("Delivery's fields changed: update _DeliveryFields in netem/model.py")


def _make_delivery(payload: bytes, sent_s: float, due_s: float, index: int, dup: bool, cor: bool) -> Delivery:
    d: Any = _DeliveryFields(payload, sent_s, due_s, index, dup, cor)
    d.__class__ = Delivery
    return d  # type: ignore[no-any-return]


_HIST_BIN_MS = 0.1
_HIST_BINS = 100_000  # 0 .. 10 s
_HIST_COARSE = 1000  # fine bins per coarse bin (100 ms)


def _zeros(n: int) -> array[int]:
    """``n`` zero counts as C int64s: the same counting as a list of ints, but an array of numbers is no
    container the garbage collector scans (a list of 100 000 ints cost each collection that reached it
    about 8 ms, two of them in a 30 s simulator run: 10 us per tick)."""
    return array("q", bytes(8 * n))


@dataclass
class LinkStats:
    """Counters and delay bookkeeping of one link (mutated by the link only).

    Attributes
    ----------
    sent : int
        ``send()`` calls.
    delivered : int
        Copies returned by ``deliver()`` (duplicates included).
    dropped : int
        All drops: ``loss_dropped + blackout_dropped + queue_dropped``.
    loss_dropped, blackout_dropped, queue_dropped : int
        Drops by the loss model (or the trace), by blackouts, by ``queue_limit``.
    duplicated : int
        Duplicate copies created (a blackout drops the packet before duplication).
    reordered : int
        Deliveries whose index is lower than the highest index already delivered.
    corrupted : int
        Delivered copies with a flipped bit.
    in_flight : int
        Copies accepted but not yet returned by ``deliver()``.

    Notes
    -----
    ``sent + duplicated == delivered + dropped + in_flight`` always holds.
    Delays (``due_s - sent_s`` of delivered copies, in ms) are kept in a
    fixed histogram of 0.1 ms bins over 0..10 s plus an overflow bin, and in
    running mean/variance/min/max, so memory is bounded. Quantiles are
    resolved to the bin (returned as the bin centre, clamped to the observed
    [min, max], i.e. within 0.05 ms); a quantile falling in the overflow bin
    (>= 10 s) is reported as the maximum observed delay.
    """

    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    loss_dropped: int = 0
    blackout_dropped: int = 0
    queue_dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    in_flight: int = 0
    _hist: array[int] = field(default_factory=lambda: _zeros(_HIST_BINS), repr=False, compare=False)
    _coarse: array[int] = field(default_factory=lambda: _zeros(_HIST_BINS // _HIST_COARSE), repr=False, compare=False)
    _overflow: int = field(default=0, repr=False, compare=False)
    _n: int = field(default=0, repr=False, compare=False)
    _shift: float = field(default=0.0, repr=False, compare=False)
    _sum: float = field(default=0.0, repr=False, compare=False)
    _sumsq: float = field(default=0.0, repr=False, compare=False)
    _min: float = field(default=_INF, repr=False, compare=False)
    _max: float = field(default=-_INF, repr=False, compare=False)

    def record_delay_ms(self, delay_ms: float) -> None:
        """Add one delivered delay (ms) to the delay bookkeeping."""
        self.record_delays_ms((delay_ms,))

    def record_delays_ms(self, delays_ms: Sequence[float]) -> None:
        """Add delivered delays (ms, each >= 0) to the delay bookkeeping (used by the link)."""
        if not delays_ms:
            return
        hist, coarse = self._hist, self._coarse
        if self._n == 0:
            self._shift = delays_ms[0]
        shift = self._shift
        s, s2, lo, hi, over = self._sum, self._sumsq, self._min, self._max, 0
        for d in delays_ms:
            b = int(d * 10.0)
            if b < _HIST_BINS:
                hist[b] += 1
                coarse[b // _HIST_COARSE] += 1
            else:
                over += 1
            x = d - shift
            s += x
            s2 += x * x
            if d < lo:
                lo = d
            if d > hi:
                hi = d
        self._n += len(delays_ms)
        self._sum, self._sumsq, self._min, self._max = s, s2, lo, hi
        self._overflow += over

    def delay_quantile_ms(self, q: float) -> float:
        """Delay quantile of delivered copies in ms (NaN if none).

        Parameters
        ----------
        q : float
            Quantile level in [0, 1] (0 = min, 1 = max). The lower quantile:
            the smallest delay with at least ``ceil(q * n)`` samples <= it.

        Returns
        -------
        float
        """
        q = _check_prob("q", q)
        n = self._n
        if n == 0:
            return math.nan
        if q == 0.0:
            return self._min
        if q == 1.0:
            return self._max
        rank = max(1, math.ceil(q * n - 1e-9))
        cum = 0
        for ci, c in enumerate(self._coarse):  # noqa: B007 - ci is read after the loop
            if cum + c >= rank:
                break
            cum += c
        else:
            return self._max  # in the overflow bin
        hist = self._hist
        b = ci * _HIST_COARSE
        while True:
            cum += hist[b]
            if cum >= rank:
                break
            b += 1
        return min(max((b + 0.5) * _HIST_BIN_MS, self._min), self._max)

    def mean_delay_ms(self) -> float:
        """Mean delay of delivered copies in ms (NaN if none)."""
        return self._shift + self._sum / self._n if self._n else math.nan

    def std_delay_ms(self) -> float:
        """Population standard deviation of delivered delays in ms (NaN if none)."""
        if not self._n:
            return math.nan
        m = self._sum / self._n
        return math.sqrt(max(self._sumsq / self._n - m * m, 0.0))

    def max_delay_ms(self) -> float:
        """Largest delivered delay in ms (NaN if none)."""
        return self._max if self._n else math.nan

    def delay_histogram(self, bin_ms: float = 1.0) -> tuple[np.ndarray, np.ndarray, int]:
        """Delay histogram of delivered copies.

        Parameters
        ----------
        bin_ms : float, default 1.0
            Bin width in ms; a positive multiple of 0.1 ms dividing 10 000 ms.

        Returns
        -------
        edges_ms : numpy.ndarray
            Bin edges from 0 to 10 000 ms.
        counts : numpy.ndarray
            Counts per bin.
        overflow : int
            Count of delays >= 10 000 ms.
        """
        factor = round(_real("bin_ms", bin_ms) / _HIST_BIN_MS)
        if factor < 1 or abs(factor * _HIST_BIN_MS - bin_ms) > 1e-9 or _HIST_BINS % factor:
            raise ValueError(f"bin_ms must be a positive multiple of 0.1 dividing 10000, got {bin_ms!r}")
        counts = np.asarray(self._hist, dtype=np.int64).reshape(-1, factor).sum(axis=1)
        edges = np.arange(counts.size + 1) * (factor * _HIST_BIN_MS)
        return edges, counts, self._overflow

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the counters and delay summary.

        Delay entries (``delay_p50_ms``, ``delay_p99_ms``, ``delay_mean_ms``,
        ``delay_std_ms``, ``delay_max_ms``) are None when nothing was delivered.
        """

        def num(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "sent": self.sent,
            "delivered": self.delivered,
            "dropped": self.dropped,
            "duplicated": self.duplicated,
            "reordered": self.reordered,
            "corrupted": self.corrupted,
            "loss_dropped": self.loss_dropped,
            "blackout_dropped": self.blackout_dropped,
            "queue_dropped": self.queue_dropped,
            "in_flight": self.in_flight,
            "delay_p50_ms": num(self.delay_quantile_ms(0.5)),
            "delay_p99_ms": num(self.delay_quantile_ms(0.99)),
            "delay_mean_ms": num(self.mean_delay_ms()),
            "delay_std_ms": num(self.std_delay_ms()),
            "delay_max_ms": num(self.max_delay_ms()),
        }


# --------------------------------------------------------------------------- the link
_ScheduleEntry = tuple[float, "LinkProfile | dict[str, Any]"]


class ImpairedLink:
    """One impaired link direction: ``send()`` packets in, ``deliver()`` them out.

    Parameters
    ----------
    profile : LinkProfile or mapping, default LinkProfile()
        Initial impairment (a mapping is ``LinkProfile(**mapping)``).
    seed : int, default 0
        Seed (>= 0) of the five per-feature random streams
        (``SeedSequence(seed).spawn(5)``); use different seeds per direction.
    schedule : sequence of (t_s, LinkProfile or mapping)
        Time-scripted profile changes: from send time ``t_s`` on, the profile
        becomes the given LinkProfile, or the current profile updated with the
        mapping's field changes. Entries are sorted stably by time and applied
        lazily in ``send()`` (so :attr:`profile` reflects entries up to the last
        send time). Validated at construction by applying them in order.
    trace : DelayLossTrace or None
        When given, each packet's delay (replacing ``delay_ms`` and jitter)
        and loss (replacing ``loss``/``gilbert_elliott``) come from
        ``trace.lookup(t_s)``; a trace loss drops the packet and any duplicate.
        Duplicates (same trace delay), corruption, blackouts, queue limit,
        rate and the FIFO/reorder policy still apply (use ``reorder=True`` to
        replay the trace delays unmodified).

    Raises
    ------
    ValueError
        For a bad profile, seed, schedule or trace.
    """

    def __init__(
        self,
        profile: LinkProfile | Mapping[str, Any] = LinkProfile(),
        seed: int = 0,
        schedule: Sequence[tuple[float, LinkProfile | Mapping[str, Any]]] = (),
        trace: DelayLossTrace | None = None,
    ) -> None:
        profile = self._coerce_profile(profile, "profile")
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        ss = np.random.SeedSequence(int(seed))
        g_delay, g_loss, g_dup, g_cor, g_reorder = (np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(5))
        self._g_delay, self._g_loss, self._g_dup, self._g_cor = g_delay, g_loss, g_dup, g_cor
        self._g_reorder = g_reorder  # reserved (see module docstring)
        if trace is not None and not isinstance(trace, DelayLossTrace):
            raise ValueError(f"trace must be a DelayLossTrace or None, got {type(trace).__name__}")
        self._trace = trace
        self._schedule = self._check_schedule(profile, schedule)
        self._sched_i = 0
        self._next_sched_t = self._schedule[0][0] if self._schedule else _INF

        self.stats = LinkStats()
        self._heap: list[tuple] = []  # (due_s, seq, payload, sent_s, index, dup, corrupted)
        self._occ: list[float] = []  # due times later than the last send time (queue occupancy)
        self._seq = 0
        self._index = 0
        self._t_last = -_INF
        self._max_due = -_INF
        self._max_delivered_index = -1
        self._z: float | None = None  # Gaussian AR(1) state of the jitter chain
        self._loss_last: bool | None = None  # previous loss outcome (None before the first)
        self._ge_bad = False  # Gilbert–Elliott state (starts Good)
        self._k = BLOCK  # forces a block draw at the first send
        self._bz: list[float] = []
        self._bl: list[float] = []
        self._bdu: list[float] = []
        self._bdz: list[float] = []
        self._bc: list[float] = []
        self._activate(profile)

    # ----------------------------------------------------------------- configuration
    @staticmethod
    def _coerce_profile(profile: Any, what: str) -> LinkProfile:
        if isinstance(profile, LinkProfile):
            return profile
        if isinstance(profile, Mapping):
            unknown = sorted(set(profile) - _PROFILE_FIELDS)
            if unknown:
                raise ValueError(f"{what}: unknown LinkProfile field(s): {', '.join(map(str, unknown))}")
            return LinkProfile(**profile)
        raise ValueError(f"{what} must be a LinkProfile or a mapping, got {type(profile).__name__}")

    @staticmethod
    def _check_schedule(profile: LinkProfile, schedule: Any) -> list[_ScheduleEntry]:
        if isinstance(schedule, (str, bytes)) or not isinstance(schedule, Sequence):
            raise ValueError(f"schedule must be a sequence of (t_s, profile) pairs, got {schedule!r}")
        entries = []
        for i, item in enumerate(schedule):
            if isinstance(item, (str, bytes)) or not isinstance(item, Sequence) or len(item) != 2:
                raise ValueError(f"schedule[{i}] must be a (t_s, LinkProfile | dict) pair, got {item!r}")
            t, entry = item
            t = _real(f"schedule[{i}].t_s", t)
            if not math.isfinite(t):
                raise ValueError(f"schedule[{i}].t_s must be finite, got {t!r}")
            if isinstance(entry, LinkProfile):
                entries.append((t, i, entry))
            elif isinstance(entry, Mapping):
                entries.append((t, i, dict(entry)))
            else:
                raise ValueError(f"schedule[{i}] profile must be a LinkProfile or a dict, got {type(entry).__name__}")
        entries.sort(key=lambda e: (e[0], e[1]))
        cur = profile
        for t, i, entry in entries:  # dry run: every entry must give a valid profile
            try:
                cur = entry if isinstance(entry, LinkProfile) else cur.replace(**entry)
            except (ValueError, TypeError) as exc:
                raise ValueError(f"schedule[{i}] (t_s={t!r}): {exc}") from None
        return [(t, entry) for t, _, entry in entries]

    def _activate(self, prof: LinkProfile) -> None:
        """Install ``prof`` and precompute the per-packet constants."""
        self._profile = prof
        self._delay_ms = prof.delay_ms
        self._jitter_ms = prof.jitter_ms
        self._dist = JITTER_DISTS.index(prof.jitter_dist)
        rho = gaussian_corr(prof.jitter_dist, prof.jitter_corr)
        self._rho = rho
        self._innov = math.sqrt(1.0 - rho * rho)
        ge = prof.gilbert_elliott
        if ge is not None:
            self._loss_mode = 2
            self._ge = (ge.p, ge.r, ge.loss_bad, ge.loss_good)
        elif prof.loss > 0.0:
            self._loss_mode = 1
            pi, c = prof.loss, prof.loss_corr
            self._p01 = pi * (1.0 - c)
            self._p11 = pi + c * (1.0 - pi)
            self._pi = pi
        else:
            self._loss_mode = 0
        self._dup_p = prof.duplicate
        self._cor_p = prof.corrupt
        self._fifo = not prof.reorder
        self._bits_per_s = prof.rate_kbps * 1000.0 if prof.rate_kbps is not None else 0.0
        self._limit = prof.queue_limit
        merged: list[list[float]] = []
        for start, end in sorted(w for w in prof.blackouts if w[1] > w[0]):
            if merged and start <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], end)
            else:
                merged.append([start, end])
        self._bo_starts = [w[0] for w in merged]
        self._bo_ends = [w[1] for w in merged]
        # nothing delays, drops, copies or changes a packet: relay()'s straight path may be taken
        self._clean = (
            self._trace is None
            and prof.delay_ms == 0.0
            and prof.jitter_ms == 0.0
            and self._loss_mode == 0
            and prof.duplicate == 0.0
            and prof.corrupt == 0.0
            and prof.rate_kbps is None
            and not merged
        )

    def _apply_schedule(self, t_s: float) -> None:
        sched = self._schedule
        i = self._sched_i
        prof = self._profile
        while i < len(sched) and sched[i][0] <= t_s:
            entry = sched[i][1]
            prof = entry if isinstance(entry, LinkProfile) else prof.replace(**entry)
            i += 1
        self._sched_i = i
        self._next_sched_t = sched[i][0] if i < len(sched) else _INF
        if prof is not self._profile:
            self._activate(prof)

    @property
    def profile(self) -> LinkProfile:
        """The profile in force (schedule entries applied up to the last send time)."""
        return self._profile

    def set_profile(self, profile: LinkProfile | Mapping[str, Any], t_s: float | None = None) -> None:
        """Change the impairment for all subsequent sends.

        Parameters
        ----------
        profile : LinkProfile or mapping
            The new profile, or field changes applied to the current one.
        t_s : float, optional
            The caller's current time. If given, schedule entries due by
            ``t_s`` are applied first, so that an older scripted entry does
            not override this live change at the next send.

        Raises
        ------
        ValueError
            For invalid or unknown fields.
        """
        if t_s is not None:
            t_s = _real("t_s", t_s)
            if t_s != t_s:
                raise ValueError("t_s must not be NaN")
            if t_s >= self._next_sched_t:
                self._apply_schedule(t_s)
        if isinstance(profile, LinkProfile):
            new = profile
        elif isinstance(profile, Mapping):
            new = self._profile.replace(**profile)
        else:
            raise ValueError(f"profile must be a LinkProfile or a mapping, got {type(profile).__name__}")
        self._activate(new)

    # ----------------------------------------------------------------- data path
    def _refill(self) -> None:
        """Draw the next block of every stream (fixed sizes => streams stay aligned)."""
        self._bz = self._g_delay.standard_normal(BLOCK).tolist()  # jitter innovation
        self._bl = self._g_loss.random(2 * BLOCK).tolist()  # (transition, loss) pairs
        self._bdu = self._g_dup.random(BLOCK).tolist()  # duplicate decision
        self._bdz = self._g_dup.standard_normal(BLOCK).tolist()  # copy's jitter innovation
        self._bc = self._g_cor.random(4 * BLOCK).tolist()  # (decision, bit) x (original, copy)
        self._k = 0

    def _jitter(self, z: float) -> float:
        """Delay in ms for Gaussian state ``z`` under the current profile (>= 0)."""
        dist = self._dist
        if dist == 1:
            t = z
        elif dist == 0:
            t = math.erf(z * _INV_SQRT2)
        else:
            u = 0.5 * math.erfc(z * _INV_SQRT2)
            q = (u if u > _TINY else _TINY) ** _NEG_INV_A
            if dist == 2:
                t = (q - _PARETO_MEAN) / _PARETO_STD
            else:
                t = (0.25 * z + q - _PARETO_MEAN) / PARETONORMAL_SCALE
        d = self._delay_ms + self._jitter_ms * t
        return d if d > 0.0 else 0.0

    def send(self, t_s: float, payload: bytes) -> None:
        """Hand a packet to the link at time ``t_s``.

        Parameters
        ----------
        t_s : float
            Send time in seconds; finite and non-decreasing across calls.
        payload : bytes
            Packet payload (bytes-like objects are copied to bytes).

        Raises
        ------
        ValueError
            If ``t_s`` is NaN, infinite or earlier than the previous send.
        """
        if type(t_s) is not float:
            t_s = _real("t_s", t_s)
        if not (self._t_last <= t_s < _INF):
            raise ValueError(f"t_s must be finite and non-decreasing, got {t_s!r} after {self._t_last!r}")
        if type(payload) is not bytes:
            payload = bytes(payload)  # TypeError for non-bytes-like, before any state change
        self._t_last = t_s
        if t_s >= self._next_sched_t:
            self._apply_schedule(t_s)
        k = self._k
        if k >= BLOCK:
            self._refill()
            k = 0
        self._k = k + 1
        index = self._index
        self._index = index + 1
        st = self.stats
        st.sent += 1

        # jitter chain: one step per send, whatever happens to the packet
        zp = self._z
        z = self._bz[k] if zp is None else self._rho * zp + self._innov * self._bz[k]
        self._z = z

        # loss: trace, or one step of the loss chain per send
        trace = self._trace
        if trace is not None:
            trace_ms = trace.lookup(t_s)
            lost = trace_ms != trace_ms
        else:
            mode = self._loss_mode
            if mode == 0:
                lost = False
            elif mode == 1:
                last = self._loss_last
                p = self._pi if last is None else (self._p11 if last else self._p01)
                lost = self._bl[2 * k + 1] < p
            else:
                p_gb, r_bg, l_bad, l_good = self._ge
                if self._ge_bad:
                    bad = not (self._bl[2 * k] < r_bg)
                else:
                    bad = self._bl[2 * k] < p_gb
                self._ge_bad = bad
                lost = self._bl[2 * k + 1] < (l_bad if bad else l_good)
            self._loss_last = lost

        dup = self._dup_p > 0.0 and self._bdu[k] < self._dup_p

        starts = self._bo_starts
        if starts:
            i = bisect_right(starts, t_s) - 1
            if i >= 0 and t_s < self._bo_ends[i]:
                st.blackout_dropped += 1
                st.dropped += 1
                return
        if lost:
            st.loss_dropped += 1
            st.dropped += 1
            if not dup or trace is not None:
                return
        if dup:
            st.duplicated += 1

        occ = self._occ
        while occ and occ[0] <= t_s:
            heappop(occ)
        heap = self._heap
        max_due = self._max_due
        jitter = self._jitter_ms > 0.0
        bits_per_s = self._bits_per_s
        cor_p = self._cor_p
        for copy in _COPIES[lost][dup]:  # (original first) the copies that survived loss
            if len(occ) >= self._limit:
                st.queue_dropped += 1
                st.dropped += 1
                continue
            # delay of this copy
            if trace is not None:
                d_ms = trace_ms
            elif jitter:
                d_ms = self._jitter(z if copy == 0 else self._rho * z + self._innov * self._bdz[k])
            else:
                d_ms = self._delay_ms
            due = t_s + d_ms / 1000.0
            if bits_per_s:
                if due < max_due:
                    due = max_due
                due += len(payload) * 8.0 / bits_per_s
            elif self._fifo and due < max_due:
                due = max_due
            if due > max_due:
                max_due = due
            if due > t_s:
                heappush(occ, due)
            # corruption of this copy
            data = payload
            cor = False
            if cor_p > 0.0 and payload and self._bc[4 * k + 2 * copy] < cor_p:
                nbits = 8 * len(payload)
                bit = int(self._bc[4 * k + 2 * copy + 1] * nbits)
                if bit >= nbits:
                    bit = nbits - 1
                buf = bytearray(payload)
                buf[bit >> 3] ^= 1 << (bit & 7)
                data = bytes(buf)
                cor = True
            seq = self._seq
            heappush(heap, (due, seq, data, t_s, index, copy == 1, cor))
            self._seq = seq + 1
        self._max_due = max_due
        st.in_flight = len(heap)

    def relay(self, t_s: float, payloads: Sequence[bytes], until_s: float) -> list[bytes]:
        """:meth:`send` each of ``payloads`` at ``t_s`` (in order), then :meth:`deliver_payloads` at ``until_s``.

        The same state changes, statistics, result and errors as those calls (the virtual-time
        simulator's per-tick path).  When the profile delays, drops, copies and changes nothing (the
        default one), nothing is in flight and ``t_s <= until_s``, one packet goes straight through:
        the steps :meth:`send` and the delivery would take for it (its random draws, its jitter and
        loss chains' steps, its zero delay booked), without the queue in between.
        """
        if (
            self._clean
            and len(payloads) == 1
            and not self._heap
            and type(t_s) is float
            and self._t_last <= t_s <= until_s
            and t_s < self._next_sched_t
            and t_s < _INF
            and self._max_due <= t_s
        ):
            payload = payloads[0]
            occ = self._occ
            while occ and occ[0] <= t_s:
                heappop(occ)
            if type(payload) is bytes and not occ:
                return self._straight(t_s, payload)
        for payload in payloads:
            self.send(t_s, payload)
        return self.deliver_payloads(until_s)

    def _straight(self, t_s: float, payload: bytes) -> list[bytes]:
        """:meth:`relay` of one packet on a clean link with nothing in flight (its conditions hold)."""
        # send(): the schedule has nothing due, the block has a draw left or is refilled
        self._t_last = t_s
        k = self._k
        if k >= BLOCK:
            self._refill()
            k = 0
        self._k = k + 1
        index = self._index
        self._index = index + 1
        st = self.stats
        st.sent += 1
        zp = self._z  # the jitter chain's step (its value delays nothing here)
        self._z = self._bz[k] if zp is None else self._rho * zp + self._innov * self._bz[k]
        self._loss_last = False  # loss mode 0: not lost, not duplicated, no blackout, the queue is empty
        due = t_s + self._delay_ms / 1000.0  # the base delay, 0: due is t_s (FIFO: max_due <= t_s <= due)
        if due > self._max_due:
            self._max_due = due
        self._seq += 1  # due > t_s is false: no queue slot taken
        # _pop_due of that one copy (due <= t_s <= until_s, nothing else in flight): the same booking
        d = (due - t_s) * 1000.0
        n = st._n
        if n == 0:
            st._shift = d
        st._n = n + 1
        b = int(d * 10.0)
        if b < _HIST_BINS:
            st._hist[b] += 1
            st._coarse[b // _HIST_COARSE] += 1
        else:  # pragma: no cover - d is 0 here
            st._overflow += 1
        x = d - st._shift
        st._sum += x
        st._sumsq += x * x
        if d < st._min:
            st._min = d
        if d > st._max:
            st._max = d
        if index < self._max_delivered_index:  # pragma: no cover - the newest index is the highest
            st.reordered += 1
        else:
            self._max_delivered_index = index
        st.delivered += 1
        st.in_flight = 0
        return [payload]

    def deliver(self, t_s: float) -> list[Delivery]:
        """Pop every pending copy with ``due_s <= t_s``.

        Parameters
        ----------
        t_s : float
            The caller's current time in seconds (need not be monotonic).

        Returns
        -------
        list of Delivery
            Ordered by ``(due_s, send order)``; empty if nothing is due.

        Raises
        ------
        ValueError
            If ``t_s`` is NaN.
        """
        if t_s != t_s:
            raise ValueError("t_s must not be NaN")
        heap = self._heap
        if not heap or heap[0][0] > t_s:
            return []
        return self._pop_due(t_s, True)

    def deliver_payloads(self, t_s: float) -> list[bytes]:
        """:meth:`deliver`, returning only each copy's payload (``Delivery.payload``), in the same order.

        The same state changes and statistics as :meth:`deliver` (the virtual-time simulator's
        per-tick path, which reads nothing but the payloads)."""
        if t_s != t_s:
            raise ValueError("t_s must not be NaN")
        heap = self._heap
        if not heap or heap[0][0] > t_s:
            return []
        return self._pop_due(t_s, False)

    def _pop_due(self, t_s: float, full: bool) -> list[Any]:
        """Pop every copy due by ``t_s`` (some is) and book it: Delivery items if ``full``, else payloads."""
        heap = self._heap
        st = self.stats
        pop = heappop
        out: list[Any] = []
        append = out.append
        hi = self._max_delivered_index
        reordered = corrupted = 0
        # the delay bookkeeping of LinkStats.record_delays_ms over these copies' delays, in line: the
        # same operations in the same order (tests/test_netem_model.py holds the two together)
        hist, coarse, n, shift = st._hist, st._coarse, st._n, st._shift
        total, total_sq, lo, top, over = st._sum, st._sumsq, st._min, st._max, 0
        while heap and heap[0][0] <= t_s:
            due, _, data, sent, index, dup, cor = pop(heap)
            if full:
                item: Any = _DeliveryFields(data, sent, due, index, dup, cor)
                item.__class__ = Delivery  # as _make_delivery
                append(item)
            else:
                append(data)
            d = (due - sent) * 1000.0
            if n == 0:
                shift = d
            n += 1
            b = int(d * 10.0)
            if b < _HIST_BINS:
                hist[b] += 1
                coarse[b // _HIST_COARSE] += 1
            else:
                over += 1
            x = d - shift
            total += x
            total_sq += x * x
            if d < lo:
                lo = d
            if d > top:
                top = d
            if index < hi:
                reordered += 1
            else:
                hi = index
            if cor:
                corrupted += 1
        self._max_delivered_index = hi
        st._n, st._shift, st._sum, st._sumsq, st._min, st._max = n, shift, total, total_sq, lo, top
        st._overflow += over
        st.delivered += len(out)
        st.reordered += reordered
        st.corrupted += corrupted
        st.in_flight = len(heap)
        return out

    def next_due(self) -> float | None:
        """Earliest pending due time in seconds, or None if nothing is in flight."""
        return self._heap[0][0] if self._heap else None

    @property
    def in_flight(self) -> int:
        """Copies accepted but not yet returned by :meth:`deliver`."""
        return len(self._heap)

    def __repr__(self) -> str:
        return f"ImpairedLink(profile={self._profile!r}, in_flight={len(self._heap)})"


def link_seeds(seed: int) -> tuple[int, int]:
    """Seeds of the (up, down) links for one run seed.

    Both harnesses (the virtual-time simulator and the real-time shim) derive
    their per-direction seeds here, so the same ``--seed`` drops the same
    packets (by send index) in both.
    """
    up, down = np.random.SeedSequence(int(seed)).generate_state(2)
    return int(up), int(down)
