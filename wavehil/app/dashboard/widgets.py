"""Two cheap widgets drawn with Textual's line API.

At 10 Hz the dashboard re-renders a few thousand cells; going through
``Static.update`` (Rich text → Content → wrapped strips) for every panel cost
more than the data work.  These widgets turn rows straight into cached
:class:`~textual.strip.Strip` objects and skip the update entirely when the
content did not change.

* :class:`TextPanel` shows a single- or multi-line Rich :class:`~rich.text.Text`
  (no wrapping: lines are cropped at the widget's width).
* :class:`Plot` shows rows of ``(text, style)`` runs from :mod:`.views` (braille plots).
"""

from __future__ import annotations

from rich.segment import Segment
from rich.style import Style
from rich.text import Text
from textual.strip import Strip
from textual.widget import Widget

from . import views
from .plot import fit_runs

_STYLES: dict = {"": None, None: None}


def style_of(spec) -> Style | None:
    """A cached :class:`Style` from a style string (or a Style, or a tuple of them combined)."""
    st = _STYLES.get(spec)
    if st is None and spec not in _STYLES:
        if isinstance(spec, tuple):
            parts = [style_of(p) for p in spec]
            st = Style.combine([p for p in parts if p is not None]) if any(parts) else None
        elif isinstance(spec, Style):
            st = spec
        else:
            st = Style.parse(spec)
        _STYLES[spec] = st
    return st


def text_segments(line: Text) -> list[Segment]:
    """Segments of a one-line Text: its base style plus every span covering each stretch."""
    plain = line.plain
    if not plain:
        return []
    base = line.style or ""
    spans = line.spans
    if not spans:
        return [Segment(plain, style_of(base))]
    cuts = sorted({0, len(plain), *(s.start for s in spans), *(s.end for s in spans)})
    out = []
    for a, b in zip(cuts, cuts[1:]):
        if b <= a or a >= len(plain):
            continue
        covering = tuple(s.style for s in spans if s.start <= a and s.end >= b)
        key = (base, *covering) if covering else base
        out.append(Segment(plain[a:b], style_of(key)))
    return out


class TextPanel(Widget):
    """A panel of Rich text, redrawn only when the text changes."""

    DEFAULT_CSS = "TextPanel { height: auto; }"

    def __init__(self, content: Text | str = "", **kw) -> None:
        super().__init__(**kw)
        self._text = Text("")
        self._lines: list[Text] = []
        self._strips: dict[int, list[Strip]] = {}
        self.set(content)

    @property
    def text(self) -> Text:
        return self._text

    def set(self, content: Text | str) -> bool:
        """Show ``content``; returns False (and does nothing) if it is unchanged."""
        text = content if isinstance(content, Text) else Text(str(content))
        if text == self._text and text.style == self._text.style:
            return False
        old_height = len(self._lines)
        self._text = text
        self._lines = text.split("\n", allow_blank=True) if text.plain else []
        self._strips = {}
        self.refresh(layout=len(self._lines) != old_height)
        return True

    def get_content_height(self, container, viewport, width: int) -> int:
        return max(len(self._lines), 1)

    def get_content_width(self, container, viewport) -> int:
        return max((line.cell_len for line in self._lines), default=0)

    def render_line(self, y: int) -> Strip:
        width = self.content_size.width
        strips = self._strips.get(width)
        if strips is None:
            strips = [Strip(text_segments(line)).crop_extend(0, width, None) for line in self._lines]
            self._strips = {width: strips}
        if y < len(strips):
            return strips[y]
        return Strip.blank(width)


class Plot(Widget):
    """A braille plot (``kind``: ``track``, ``series`` + channel, or ``fleet``: the fleet map of a
    :class:`~wavehil.app.dashboard.fleetmodel.FleetSnapshot` with vehicle ``selected`` highlighted):
    rows of (text, style) runs from :mod:`.views` become cached strips, rebuilt only on new data
    or a new size."""

    DEFAULT_CSS = "Plot { height: 1fr; }"

    def __init__(self, kind: str, channel: int = 0, **kw) -> None:
        super().__init__(**kw)
        self.kind = kind
        self.channel = channel
        self.snap = None
        self.waypoints: list = []
        self.active = -1
        self.selected = 0
        self._strips: list[Strip] | None = None
        self._strips_size = None

    def show(self, snap, waypoints=(), active: int = -1, selected: int = 0) -> None:
        self.snap = snap
        self.waypoints = list(waypoints)
        self.active = active
        self.selected = selected
        self._strips = None
        self.refresh()

    def rows(self, width: int, height: int) -> list:
        if self.snap is None:
            return []
        if self.kind == "fleet":
            return views.fleet_map_plot(self.snap, self.selected, width, height)
        if self.kind == "track":
            return views.track_plot(self.snap, width, height, self.waypoints, self.active)
        return views.series_plot(self.snap, self.channel, width, height)

    def render_line(self, y: int) -> Strip:
        w, h = self.content_size
        if self._strips is None or self._strips_size != (w, h):
            self._strips_size = (w, h)
            self._strips = [
                Strip([Segment(t, style_of(s)) for t, s in fit_runs(row, w)], w)
                for row in (self.rows(w, h) if w >= 2 and h >= 1 else [])
            ]
        if y < len(self._strips):
            return self._strips[y]
        return Strip.blank(w)
