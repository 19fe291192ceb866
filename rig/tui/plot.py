"""A small line plot in braille characters: 2 x 4 dots per terminal cell, no dependencies.

Each dot column covers a bin of samples and is drawn from the bin's minimum to its maximum (and
joined to the previous bin), so a 2 Hz oscillation squeezed into a few columns still shows its
envelope instead of aliasing. A reference series (a command) is drawn dim under the measured one.
"""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text
from textual.reactive import reactive
from textual.widget import Widget

_BRAILLE = np.array([chr(0x2800 + i) for i in range(256)], dtype=object)
# bit of the dot at (row 0..3, column 0..1) of a braille cell
_BITS = np.array([[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]], dtype=np.int32)


def dot_grid(values: np.ndarray, width_dots: int, height_dots: int, lo: float, hi: float) -> np.ndarray:
    """Boolean (height_dots, width_dots) grid, row 0 at the top, of ``values`` scaled to [lo, hi]."""
    grid = np.zeros((height_dots, width_dots), dtype=bool)
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0 or width_dots <= 0 or height_dots <= 0 or not hi > lo:
        return grid
    edges = np.linspace(0, v.size, width_dots + 1).astype(np.int64)
    starts = np.minimum(edges[:-1], v.size - 1)
    vmin = np.minimum.reduceat(v, starts)              # an empty bin (fewer samples than columns) holds one
    vmax = np.maximum.reduceat(v, starts)
    last = v[np.maximum(edges[1:] - 1, 0)]
    prev = np.concatenate(([vmin[0]], last[:-1]))      # join each column to where the previous one ended
    lo_v, hi_v = np.minimum(vmin, prev), np.maximum(vmax, prev)
    scale = (height_dots - 1) / (hi - lo)
    top = np.clip(np.rint((hi - hi_v) * scale), 0, height_dots - 1).astype(np.int64)
    bottom = np.clip(np.rint((hi - lo_v) * scale), 0, height_dots - 1).astype(np.int64)
    rows = np.arange(height_dots)[:, None]
    grid |= (rows >= top[None, :]) & (rows <= bottom[None, :])
    return grid


def braille_codes(grid: np.ndarray) -> np.ndarray:
    """(rows, columns) of braille code points 0..255 for a (4 * rows, 2 * columns) dot grid."""
    h, w = grid.shape
    g = grid.reshape(h // 4, 4, w // 2, 2)
    return np.einsum("rycx,yx->rc", g.astype(np.int32), _BITS)


def y_range(values: np.ndarray, reference: np.ndarray | None, min_span: float) -> tuple[float, float]:
    """Axis limits holding both series, at least ``min_span`` wide, centred on the data."""
    parts = [values] + ([reference] if reference is not None else [])
    finite = np.concatenate([p[np.isfinite(p)] for p in parts]) if parts else np.empty(0)
    if finite.size == 0:
        return -min_span / 2, min_span / 2
    lo, hi = float(finite.min()), float(finite.max())
    span = max(hi - lo, min_span)
    mid = (hi + lo) / 2
    return mid - 0.55 * span, mid + 0.55 * span


class BraillePlot(Widget):
    """The last seconds of one channel (bright) and its command (dim), with the y range in the title."""

    DEFAULT_CSS = """
    BraillePlot { height: 4; }
    """
    COMPONENT_CLASSES = {"braille-plot--title", "braille-plot--line", "braille-plot--reference"}

    data: reactive[tuple[np.ndarray, np.ndarray | None, int] | None] = reactive(None, always_update=True)

    def __init__(self, title: str, unit: str, min_span: float, *, name: str | None = None, id: str | None = None,
                 classes: str | None = None) -> None:
        super().__init__(name=name, id=id, classes=classes)
        self.title = title
        self.unit = unit
        self.min_span = min_span

    def show(self, values: np.ndarray, reference: np.ndarray | None, capacity: int) -> None:
        """Draw ``values`` (and ``reference``) as the newest part of a window of ``capacity`` samples."""
        self.data = (values, reference, capacity)

    def render(self) -> Text:
        w, h = self.size.width, self.size.height
        title_style = self.get_component_rich_style("braille-plot--title")
        line_style = self.get_component_rich_style("braille-plot--line")
        ref_style = self.get_component_rich_style("braille-plot--reference")
        values, ref, capacity = self.data if self.data is not None else (np.empty(0), None, 1)
        lo, hi = y_range(values, ref, self.min_span)
        last = values[-1] if values.size else math.nan
        head = f"{self.title} {self.unit}"
        span = f"{lo:+.1f}..{hi:+.1f}" if values.size else "no data"
        now = f"{last:+.2f}" if math.isfinite(last) else ""
        gap = max(1, w - len(head) - len(span) - len(now) - 2)
        out = Text(no_wrap=True, overflow="crop")
        out.append(f"{head} {now}{' ' * gap}{span}"[:w] + "\n", style=title_style)
        rows = max(0, h - 1)
        if rows == 0 or w <= 0:
            return out
        # a window not yet full is drawn at the right: the time axis stays the same
        used = min(2 * w, max(1, math.ceil(2 * w * values.size / max(capacity, 1))))
        grid = np.zeros((4 * rows, 2 * w), dtype=bool)
        grid[:, 2 * w - used:] = dot_grid(values, used, 4 * rows, lo, hi)
        main = braille_codes(grid)
        if ref is not None:
            grid[:] = False
            grid[:, 2 * w - used:] = dot_grid(ref, used, 4 * rows, lo, hi)
            back = braille_codes(grid)
        else:
            back = np.zeros_like(main)
        for r in range(rows):
            m, b = main[r], back[r]
            chars = _BRAILLE[np.where(m > 0, m, b)]
            bright = m > 0
            # runs of the same style: one span per run
            i = 0
            while i < w:
                j = i + 1
                while j < w and bright[j] == bright[i]:
                    j += 1
                out.append("".join(chars[i:j]), style=line_style if bright[i] else ref_style)
                i = j
            if r < rows - 1:
                out.append("\n")
        return out
