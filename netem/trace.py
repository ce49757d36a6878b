"""Replay of a recorded per-packet delay/loss trace (pure, no I/O except ``from_csv``)."""

from __future__ import annotations

import csv
import math
import os
from bisect import bisect_right
from collections.abc import Sequence

__all__ = ["DelayLossTrace"]

_LOST_WORDS = frozenset({"", "nan", "lost"})


class DelayLossTrace:
    """Replay of a recorded per-packet delay/loss trace.

    The trace is a list of rows ``(t_s, delay_ms)``; ``delay_ms = NaN`` means
    "lost". At send time ``t`` the row with the greatest ``t_s <= t`` applies
    (step interpolation); before the first row the first row applies, after the
    last row the last row applies forever (no wrap-around).

    Parameters
    ----------
    t_s : Sequence[float]
        Row times in seconds, finite and strictly increasing, at least one row.
    delay_ms : Sequence[float]
        One-way delay in milliseconds for each row, finite and ``>= 0``, or NaN
        for a lost packet. Same length as ``t_s``.

    Raises
    ------
    ValueError
        On empty input, length mismatch, non-finite or unsorted times,
        negative or infinite delays.
    """

    __slots__ = ("_t", "_d")

    def __init__(self, t_s: Sequence[float], delay_ms: Sequence[float]) -> None:
        try:
            times = [float(v) for v in t_s]
            delays = [float(v) for v in delay_ms]
        except (TypeError, ValueError) as exc:
            raise ValueError(f"trace t_s and delay_ms must be sequences of numbers: {exc}") from None
        if len(times) != len(delays):
            raise ValueError(f"trace t_s and delay_ms must have the same length, got {len(times)} and {len(delays)}")
        if not times:
            raise ValueError("trace must have at least one row, got 0")
        prev = -math.inf
        for i, (t, d) in enumerate(zip(times, delays, strict=True)):
            if not math.isfinite(t):
                raise ValueError(f"trace t_s[{i}] must be finite, got {t!r}")
            if not t > prev:
                raise ValueError(f"trace t_s must be strictly increasing, got t_s[{i}]={t!r} after {prev!r}")
            if not (d != d or (0.0 <= d < math.inf)):
                raise ValueError(f"trace delay_ms[{i}] must be >= 0 and finite, or NaN for lost, got {d!r}")
            prev = t
        self._t = times
        self._d = delays

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> DelayLossTrace:
        """Read a trace from a CSV file.

        Format: a header line ``t_s,delay_ms`` followed by one row per packet.
        A ``delay_ms`` cell that is empty, ``nan`` or ``lost`` (any case) means
        lost. Blank lines and lines starting with ``#`` are ignored.

        Parameters
        ----------
        path : str or os.PathLike
            File to read (UTF-8, an optional BOM is accepted).

        Returns
        -------
        DelayLossTrace

        Raises
        ------
        ValueError
            With the file name and line number, on a missing/wrong header, a
            row without exactly two cells, unparsable, non-finite or negative
            values, or unsorted times.
        """
        times: list[float] = []
        delays: list[float] = []
        header_seen = False
        with open(path, newline="", encoding="utf-8-sig") as fh:
            for lineno, row in enumerate(csv.reader(fh), start=1):
                cells = [c.strip() for c in row]
                if not cells or (len(cells) == 1 and cells[0] == "") or cells[0].startswith("#"):
                    continue
                where = f"{os.fspath(path)}:{lineno}"
                if not header_seen:
                    if cells != ["t_s", "delay_ms"]:
                        raise ValueError(f"{where}: expected header 't_s,delay_ms', got {','.join(row)!r}")
                    header_seen = True
                    continue
                if len(cells) != 2:
                    raise ValueError(f"{where}: expected 2 cells (t_s,delay_ms), got {len(cells)}: {row!r}")
                try:
                    t = float(cells[0])
                except ValueError:
                    raise ValueError(f"{where}: t_s is not a number: {cells[0]!r}") from None
                if not math.isfinite(t):
                    raise ValueError(f"{where}: t_s must be finite, got {cells[0]!r}")
                if times and not t > times[-1]:
                    raise ValueError(f"{where}: t_s must be strictly increasing, got {t!r} after {times[-1]!r}")
                if cells[1].lower() in _LOST_WORDS:
                    d = math.nan
                else:
                    try:
                        d = float(cells[1])
                    except ValueError:
                        raise ValueError(
                            f"{where}: delay_ms must be a number, empty, 'nan' or 'lost', got {cells[1]!r}"
                        ) from None
                    if not 0.0 <= d < math.inf:
                        raise ValueError(f"{where}: delay_ms must be >= 0 and finite, got {cells[1]!r}")
                times.append(t)
                delays.append(d)
        if not header_seen:
            raise ValueError(f"{os.fspath(path)}: empty file, expected header 't_s,delay_ms'")
        if not times:
            raise ValueError(f"{os.fspath(path)}: trace has a header but no rows")
        return cls(times, delays)

    def lookup(self, t_s: float) -> float:
        """Delay in ms (or NaN = lost) that applies to a packet sent at ``t_s``.

        Parameters
        ----------
        t_s : float
            Send time in seconds.

        Returns
        -------
        float
            ``delay_ms`` of the last row with ``row.t_s <= t_s`` (the first row
            if ``t_s`` precedes it).
        """
        i = bisect_right(self._t, t_s) - 1
        return self._d[i if i > 0 else 0]

    @property
    def t_s(self) -> tuple[float, ...]:
        """Row times in seconds."""
        return tuple(self._t)

    @property
    def delay_ms(self) -> tuple[float, ...]:
        """Row delays in ms (NaN = lost)."""
        return tuple(self._d)

    def __len__(self) -> int:
        return len(self._t)

    def __repr__(self) -> str:
        return f"DelayLossTrace({len(self._t)} rows, t_s {self._t[0]!r}..{self._t[-1]!r})"
