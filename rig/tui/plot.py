"""A small line plot in braille characters: 2 x 4 dots per terminal cell, no dependencies.

Each dot column covers a bin of samples and is drawn from the bin's minimum to its maximum (and
joined to the previous bin), so a 2 Hz oscillation squeezed into a few columns still shows its
envelope instead of aliasing. A reference series (a command) is drawn dim under the measured one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rig.tui.feed import PlotSpec
from rig.tui.lines import LinesWidget, Run

_BRAILLE = np.array([chr(0x2800 + i) for i in range(256)], dtype=object)
TITLE, LINE, REFERENCE = ".braille-plot--title", ".braille-plot--line", ".braille-plot--reference"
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
    vmin = np.minimum.reduceat(v, starts)  # an empty bin (fewer samples than columns) holds one
    vmax = np.maximum.reduceat(v, starts)
    last = v[np.maximum(edges[1:] - 1, 0)]
    prev = np.concatenate(([vmin[0]], last[:-1]))  # join each column to where the previous one ended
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
    span = max(hi - lo, min_span, 1e-6 * max(abs(lo), abs(hi)))  # never narrower than the float spacing
    mid = (hi + lo) / 2
    return mid - 0.55 * span, mid + 0.55 * span


def plot_lines(
    values: np.ndarray,
    reference: np.ndarray | None,
    capacity: int,
    width: int,
    height: int,
    title: str,
    unit: str,
    min_span: float,
) -> list[list[Run]]:
    """The plot as lines of (text, style) runs: a title line with the value and y range, then the dots."""
    lo, hi = y_range(values, reference, min_span)
    last = values[-1] if values.size else math.nan
    head = f"{title} {unit}"
    span = f"{lo:+.1f}..{hi:+.1f}" if values.size else "no data"
    now = f"{last:+.2f}" if math.isfinite(last) else ""
    gap = max(1, width - len(head) - len(span) - len(now) - 2)
    lines: list[list[Run]] = [[(f"{head} {now}{' ' * gap}{span}"[:width], TITLE)]]
    rows = max(0, height - 1)
    if rows == 0 or width <= 0:
        return lines
    # a window not yet full is drawn at the right: the time axis stays the same
    used = min(2 * width, max(1, math.ceil(2 * width * values.size / max(capacity, 1))))
    grid = np.zeros((4 * rows, 2 * width), dtype=bool)
    grid[:, 2 * width - used :] = dot_grid(values, used, 4 * rows, lo, hi)
    main = braille_codes(grid)
    if reference is not None:
        grid[:] = False
        grid[:, 2 * width - used :] = dot_grid(reference, used, 4 * rows, lo, hi)
        back = braille_codes(grid)
    else:
        back = np.zeros_like(main)
    for r in range(rows):
        m = main[r]
        chars = _BRAILLE[np.where(m > 0, m, back[r])]
        bright = m > 0
        cuts = np.flatnonzero(np.diff(bright.astype(np.int8))) + 1  # runs of one style
        line: list[Run] = []
        for a, b in zip(np.concatenate(([0], cuts)), np.concatenate((cuts, [width])), strict=True):
            line.append(("".join(chars[a:b]), LINE if bright[a] else REFERENCE))
        lines.append(line)
    return lines


class BraillePlots(LinesWidget):
    """Plots stacked in one widget, sharing its height: each the last seconds of one channel (bright)
    and its command (dim), with the value and the y range in its title line. One widget rather than
    one per plot: a redraw then repaints one region, not three widgets and their container."""

    COMPONENT_CLASSES = {"braille-plot--title", "braille-plot--line", "braille-plot--reference"}

    def __init__(
        self, specs: Sequence[PlotSpec], *, name: str | None = None, id: str | None = None, classes: str | None = None
    ) -> None:
        super().__init__(name=name, id=id, classes=classes)
        self.specs = tuple(specs)
        self._data: tuple[tuple[np.ndarray, np.ndarray | None], ...] = tuple((np.empty(0), None) for _ in specs)
        self._capacity = 1

    def show(self, series: Sequence[tuple[np.ndarray, np.ndarray | None]], capacity: int) -> None:
        """Draw each plot's (values, reference) as the newest part of a window of ``capacity`` samples."""
        self._data = tuple(series)
        self._capacity = capacity
        self._draw()

    def _draw(self) -> None:
        size = self.content_size
        n = len(self.specs)
        lines: list[list[Run]] = []
        for k, (spec, (values, ref)) in enumerate(zip(self.specs, self._data, strict=True)):
            h = size.height * (k + 1) // n - size.height * k // n
            lines += plot_lines(values, ref, self._capacity, size.width, h, spec.title, spec.unit, spec.min_span)
        self.show_lines(lines)

    def on_resize(self) -> None:
        super().on_resize()
        self._draw()
