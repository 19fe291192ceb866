"""A small line plot in braille characters: 2 x 4 dots per terminal cell, no dependencies.

Each dot column covers a bin of samples and is drawn from the bin's minimum to its maximum (and
joined to the previous bin), so a 2 Hz oscillation squeezed into a few columns still shows its
envelope instead of aliasing. A reference series (a command) is drawn dim under the measured one.
The y axis has tick labels at round numbers (its limits widened to them); the plots share one time
axis, in seconds before now.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rig.tui.feed import PlotSpec
from rig.tui.lines import LinesWidget, Run

_BRAILLE = np.array([chr(0x2800 + i) for i in range(256)], dtype=object)
TITLE, LINE, REFERENCE = ".braille-plot--title", ".braille-plot--line", ".braille-plot--reference"
AXIS = ".braille-plot--axis"
Y_LABELS = 7  # characters of y tick labels left of the dots: "-12.5" and the tick mark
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


def nice_ticks(lo: float, hi: float, intervals: int = 2) -> tuple[float, float, list[float]]:
    """Axis limits widened to multiples of a 1-2-2.5-5 step, and the ticks at those multiples: the
    top and bottom rows of a plot then read as round numbers."""
    span = hi - lo
    if not (math.isfinite(span) and span > 0):
        return lo, hi, [lo, hi]
    raw = span / max(intervals, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw * (1 - 1e-9))
    a, b = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step
    n = int(round((b - a) / step))
    return a, b, [a + k * step for k in range(n + 1)]


def tick_text(value: float, step: float, width: int) -> str:
    """A tick label: as many decimals as the step needs, right-aligned in ``width`` characters."""
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 1
    if step > 0 and abs(step * 10**decimals - round(step * 10**decimals)) > 1e-6:
        decimals += 1  # 2.5, 0.25
    return f"{value + 0.0:.{decimals}f}"[-width:].rjust(width)


def plot_lines(
    values: np.ndarray,
    reference: np.ndarray | None,
    capacity: int,
    width: int,
    height: int,
    title: str,
    unit: str,
    min_span: float,
    label_width: int = Y_LABELS,
) -> list[list[Run]]:
    """The plot as lines of (text, style) runs: a title line (name, unit, latest value), then the dots
    with y tick labels at their rows on the left (``label_width`` characters, the last a tick mark)."""
    lo, hi, ticks = nice_ticks(*y_range(values, reference, min_span))
    last = values[-1] if values.size else math.nan
    now = f"  {last:+.2f} {unit}" if math.isfinite(last) else "  no data"
    ref = "  (command dim)" if reference is not None else ""
    lines: list[list[Run]] = [[(f"{title} [{unit}]{now}{ref}"[:width], TITLE)]]
    rows = max(0, height - 1)
    dots_w = width - label_width
    if rows == 0 or dots_w <= 0:
        return lines
    labels = [" " * (label_width - 1) + "│"] * rows
    step = ticks[1] - ticks[0] if len(ticks) > 1 else 0.0
    scale = (4 * rows - 1) / (hi - lo) if hi > lo else 0.0
    for t in ticks:  # each at the character row holding its dot row; the top and bottom ticks first
        r = min(rows - 1, max(0, int(round((hi - t) * scale)) // 4))
        if labels[r].endswith("│"):
            labels[r] = tick_text(t, step, label_width - 1) + "┤"
    # a window not yet full is drawn at the right: the time axis stays the same
    used = min(2 * dots_w, max(1, math.ceil(2 * dots_w * values.size / max(capacity, 1))))
    grid = np.zeros((4 * rows, 2 * dots_w), dtype=bool)
    grid[:, 2 * dots_w - used :] = dot_grid(values, used, 4 * rows, lo, hi)
    main = braille_codes(grid)
    if reference is not None:
        grid[:] = False
        grid[:, 2 * dots_w - used :] = dot_grid(reference, used, 4 * rows, lo, hi)
        back = braille_codes(grid)
    else:
        back = np.zeros_like(main)
    for r in range(rows):
        m = main[r]
        chars = _BRAILLE[np.where(m > 0, m, back[r])]
        bright = m > 0
        cuts = np.flatnonzero(np.diff(bright.astype(np.int8))) + 1  # runs of one style
        line: list[Run] = [(labels[r], AXIS)]
        for a, b in zip(np.concatenate(([0], cuts)), np.concatenate((cuts, [dots_w])), strict=True):
            line.append(("".join(chars[a:b]), LINE if bright[a] else REFERENCE))
        lines.append(line)
    return lines


def time_axis(width: int, window_s: float, label_width: int = Y_LABELS) -> list[Run]:
    """The shared time axis under the plots: whole seconds before now, the newest at the right."""
    dots_w = width - label_width
    if dots_w <= 0 or window_s <= 0:
        return [("", AXIS)]
    cells = [" "] * dots_w
    step = 1.0 if window_s <= 10 else 5.0 if window_s <= 60 else 30.0
    k = 0
    while k * step <= window_s + 1e-9:
        x = int(round((1.0 - k * step / window_s) * (dots_w - 1)))
        text = "0 s" if k == 0 else f"-{k * step:g}"
        at = x - len(text) + 1 if k == 0 else x - len(text) // 2
        at = max(0, min(dots_w - len(text), at))
        if all(c == " " for c in cells[max(0, at - 1) : at + len(text) + 1]):
            cells[at : at + len(text)] = list(text)
        k += 1
    return [(" " * (label_width - 2) + "t ", AXIS), ("".join(cells), AXIS)]


class BraillePlots(LinesWidget):
    """Plots stacked in one widget, sharing its height and one time axis at the bottom: each the last
    seconds of one channel (bright) and its command (dim), its name, unit and latest value in its
    title line, y ticks on the left. One widget rather than one per plot: a redraw then repaints one
    region, not three widgets and their container."""

    COMPONENT_CLASSES = {"braille-plot--title", "braille-plot--line", "braille-plot--reference", "braille-plot--axis"}

    def __init__(
        self,
        specs: Sequence[PlotSpec],
        *,
        window_s: float = 5.0,
        name: str | None = None,
        id: str | None = None,
        classes: str | None = None,
    ) -> None:
        super().__init__(name=name, id=id, classes=classes)
        self.specs = tuple(specs)
        self.window_s = window_s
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
        height = max(0, size.height - 1)  # the last line: the time axis
        lines: list[list[Run]] = []
        for k, (spec, (values, ref)) in enumerate(zip(self.specs, self._data, strict=True)):
            h = height * (k + 1) // n - height * k // n
            lines += plot_lines(values, ref, self._capacity, size.width, h, spec.title, spec.unit, spec.min_span)
        if size.height > 0:
            lines.append(time_axis(size.width, self.window_s))
        self.show_lines(lines)

    def on_resize(self) -> None:
        super().on_resize()
        self._draw()
