"""A fixed-size widget that draws prepared lines of styled runs through textual's line API.

The panels that change at the UI rate (readouts, plots, banner, queue, health) are drawn this
way: each line is a few (text, style) runs turned straight into a Strip, so a redraw costs no
markup parsing, no text wrapping and no layout pass; a line that did not change is not redrawn.
This keeps the UI thread's share of a core small at 20 Hz (bench/tui_cost.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

Run = tuple[str, str]  # (text, style: a rich style string, or "." + component class name)
Line = Sequence[Run]


@lru_cache(maxsize=256)
def _parse(style: str) -> Style:
    return Style.parse(style) if style else Style()


class LinesWidget(Widget):
    """Draws ``show_lines`` content, one Strip per line, cropped or padded to the widget's width."""

    def __init__(self, *, name: str | None = None, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(name=name, id=id, classes=classes)
        self._lines: tuple[tuple[Run, ...], ...] = ()
        self._strips: dict[int, Strip] = {}
        self._component_styles: dict[str, Style] = {}
        self._base: Style | None = None  # the widget's own style, looked up once per change

    @property
    def plain(self) -> str:
        """The text on show, lines joined by newlines (for tests and logs)."""
        return "\n".join("".join(t for t, _ in line) for line in self._lines)

    def show_lines(self, lines: Sequence[Line]) -> None:
        """Show ``lines``; nothing is redrawn if they did not change, and only changed lines are rebuilt."""
        new = tuple(tuple(line) for line in lines)
        old = self._lines
        if new == old:
            return
        self._lines = new
        self._base = None
        for y in range(max(len(new), len(old))):
            if y >= len(new) or y >= len(old) or new[y] != old[y]:
                self._strips.pop(y, None)
        self.refresh()

    def _style(self, style: str) -> Style:
        if style.startswith("."):
            s = self._component_styles.get(style)
            if s is None:
                s = self._component_styles[style] = self.get_component_rich_style(style[1:], partial=True)
            return s
        return _parse(style)

    def render_line(self, y: int) -> Strip:
        width = self.size.width
        base = self._base
        if base is None:
            base = self._base = self.rich_style
        if y >= len(self._lines):
            return Strip.blank(width, base)
        strip = self._strips.get(y)
        if strip is None:
            strip = Strip([Segment(text, base + self._style(style)) for text, style in self._lines[y] if text])
            self._strips[y] = strip
        return strip.crop_extend(0, width, base)

    def on_resize(self) -> None:
        self._strips.clear()
        self._base = None

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._strips.clear()
        self._base = None
        self._component_styles.clear()
