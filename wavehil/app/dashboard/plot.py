"""A small braille plot canvas (2 × 4 dots per terminal cell), vectorised with numpy.

Pure: builds Rich :class:`~rich.text.Text` lines, no Textual.  Used for the
tracking time series and the top-down N–E map.  Each :meth:`Canvas.plot`
call is one layer with one style; where layers share a cell the later layer's
colour wins and the dots are merged.  :meth:`Canvas.mark` puts a character on
top (vehicle, setpoint, waypoints).

A terminal cell is about twice as tall as wide, so a braille dot (½ cell
wide, ¼ cell tall) is square: :func:`equal_limits` gives x/y limits with the
same metres per dot for the map.
"""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text

# dot bit of (row 0..3, column 0..1) inside a braille cell (Unicode 2800 block)
_DOT = np.array([[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]], dtype=np.uint8)
_MAX_SEGMENT = 4096  # pixels drawn per line segment at most (a far off-screen point)


class Canvas:
    """``width`` × ``height`` terminal cells of braille dots."""

    def __init__(self, width: int, height: int) -> None:
        self.w = max(int(width), 1)
        self.h = max(int(height), 1)
        self.bits: list[tuple[np.ndarray, str]] = []
        self.marks: dict[tuple[int, int], tuple[str, str]] = {}

    @property
    def px_width(self) -> int:
        return 2 * self.w

    @property
    def px_height(self) -> int:
        return 4 * self.h

    def _to_px(self, x, y, xlim, ylim):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        x0, x1 = xlim
        y0, y1 = ylim
        sx = (self.px_width - 1) / (x1 - x0) if x1 > x0 else 0.0
        sy = (self.px_height - 1) / (y1 - y0) if y1 > y0 else 0.0
        return (x - x0) * sx, (y1 - y) * sy

    def plot(self, x, y, xlim, ylim, style: str, connect: bool = True) -> None:
        """Add a layer: points (x, y) in data units; NaN breaks a line."""
        px, py = self._to_px(x, y, xlim, ylim)
        if px.size == 0:
            return
        # keep far-away points from producing huge segments: clip to one canvas beyond each edge
        W, H = self.px_width, self.px_height
        px = np.clip(px, -W, 2 * W)
        py = np.clip(py, -H, 2 * H)
        ok = np.isfinite(px) & np.isfinite(py)
        if connect and px.size > 1:
            seg = ok[:-1] & ok[1:]
            x0, y0 = px[:-1][seg], py[:-1][seg]
            dx, dy = px[1:][seg] - x0, py[1:][seg] - y0
            n = np.clip(np.ceil(np.maximum(np.abs(dx), np.abs(dy))).astype(int), 1, _MAX_SEGMENT)
            if n.size:
                idx = np.repeat(np.arange(n.size), n)
                starts = np.repeat(np.cumsum(n) - n, n)
                frac = (np.arange(idx.size) - starts) / n[idx]
                lx = np.concatenate((x0[idx] + dx[idx] * frac, px[ok]))
                ly = np.concatenate((y0[idx] + dy[idx] * frac, py[ok]))
            else:
                lx, ly = px[ok], py[ok]
        else:
            lx, ly = px[ok], py[ok]
        ix = np.rint(lx).astype(np.int64)
        iy = np.rint(ly).astype(np.int64)
        inside = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
        ix, iy = ix[inside], iy[inside]
        grid = np.zeros((self.h, self.w), dtype=np.uint8)
        if ix.size:
            np.bitwise_or.at(grid, (iy >> 2, ix >> 1), _DOT[iy & 3, ix & 1])
        self.bits.append((grid, style))

    def hline(self, y, xlim, ylim, style: str) -> None:
        """A horizontal line at data ``y`` across the whole width."""
        self.plot(np.array(xlim, dtype=float), np.array([y, y], dtype=float), xlim, ylim, style)

    def mark(self, x, y, xlim, ylim, char: str, style: str) -> bool:
        """Put ``char`` on the cell holding data point (x, y); False if it is off the canvas."""
        px, py = self._to_px([x], [y], xlim, ylim)
        if not (np.isfinite(px[0]) and np.isfinite(py[0])):
            return False
        col, row = int(round(px[0])) >> 1, int(round(py[0])) >> 2
        if 0 <= col < self.w and 0 <= row < self.h:
            self.marks[(row, col)] = (char, style)
            return True
        return False

    def runs(self) -> list[list[tuple[str, str]]]:
        """Each cell row as (text, style) runs; style "" = unstyled.

        A blank braille cell shows nothing whatever its style, so it takes its left
        neighbour's style: a row is a handful of runs, not one per dot (the terminal
        compositor's cost is per run).  Vectorised per row with numpy.
        """
        h, w = self.h, self.w
        merged = np.zeros((h, w), dtype=np.uint32)
        owner = np.full((h, w), -1, dtype=np.int32)
        for k, (grid, _) in enumerate(self.bits):
            merged |= grid
            owner[grid != 0] = k
        styles = [s for _, s in self.bits]
        codes = merged + 0x2800
        for (mr, mc), (ch, st) in self.marks.items():
            codes[mr, mc] = ord(ch)
            owner[mr, mc] = len(styles)
            styles.append(st)
        styles.append("")  # index -1: unstyled
        # forward-fill blank cells with the owner on their left
        cols = np.where(owner >= 0, np.arange(w), 0)
        np.maximum.accumulate(cols, axis=1, out=cols)
        filled = np.take_along_axis(owner, cols, axis=1)
        rows = []
        for r in range(h):
            line = codes[r].astype("<u4").tobytes().decode("utf-32-le")
            own = filled[r]
            cuts = np.flatnonzero(own[1:] != own[:-1]) + 1
            starts = [0, *cuts.tolist()]
            ends = [*cuts.tolist(), w]
            rows.append([(line[a:b], styles[own[a]]) for a, b in zip(starts, ends)])
        return rows

    def render(self) -> list[Text]:
        """One Rich Text per cell row."""
        return [runs_to_text(row) for row in self.runs()]


Runs = list  # list of (text, style) pairs: one terminal row


def runs_to_text(row) -> Text:
    text = Text(no_wrap=True, overflow="crop")
    for chunk, style in row:
        text.append(chunk, style=style or None)
    return text


def fit_runs(row, width: int) -> list:
    """Crop or pad a row of runs to exactly ``width`` cells (all runs here are 1 cell per char)."""
    out, used = [], 0
    for chunk, style in row:
        if used >= width:
            break
        chunk = chunk[: width - used]
        out.append((chunk, style))
        used += len(chunk)
    if used < width:
        out.append((" " * (width - used), ""))
    return out


def nice_limits(values, min_span: float, pad: float = 0.1) -> tuple[float, float]:
    """(lo, hi) covering the finite ``values`` with ``pad`` margins and at least ``min_span``."""
    arr = np.asarray(values, dtype=float)
    arr = arr[np.isfinite(arr)]
    if arr.size == 0:
        return (-min_span / 2, min_span / 2)
    lo, hi = float(arr.min()), float(arr.max())
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    half = 0.5 * span * (1 + 2 * pad)
    return (mid - half, mid + half)


def equal_limits(
    xs, ys, width_cells: int, height_cells: int, min_span: float = 2.0, pad: float = 0.1
) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits with equal units per braille dot (a square dot is ½ × ¼ cell)."""
    xs = np.asarray(xs, dtype=float)
    ys = np.asarray(ys, dtype=float)
    xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
    cx = 0.5 * (xs.min() + xs.max()) if xs.size else 0.0
    cy = 0.5 * (ys.min() + ys.max()) if ys.size else 0.0
    sx = (xs.max() - xs.min()) if xs.size else 0.0
    sy = (ys.max() - ys.min()) if ys.size else 0.0
    pw, ph = max(2 * width_cells - 1, 1), max(4 * height_cells - 1, 1)
    per_dot = max(sx / pw, sy / ph, min_span / min(pw, ph)) * (1 + 2 * pad)
    hx, hy = 0.5 * per_dot * pw, 0.5 * per_dot * ph
    return (cx - hx, cx + hx), (cy - hy, cy + hy)


def heading_arrow(yaw_rad: float) -> str:
    """Arrow pointing along the heading on a north-up map (ψ = 0 north, π/2 east)."""
    if not math.isfinite(yaw_rad):
        return "●"
    k = int(round((yaw_rad % (2 * math.pi)) / (math.pi / 4))) % 8
    return "↑↗→↘↓↙←↖"[k]


def bar(fraction: float, width: int) -> str:
    """A horizontal bar of ``width`` cells filled to ``fraction`` (eighth-cell steps)."""
    if not math.isfinite(fraction):
        return " " * width
    f = min(max(fraction, 0.0), 1.0) * width
    full = int(f)
    rest = int(round((f - full) * 8))
    if rest == 8:
        full, rest = full + 1, 0
    s = "█" * full + (" ▏▎▍▌▋▊▉"[rest] if full < width and rest else "")
    return s.ljust(width)
