"""Where each panel goes: a pure function of how many methods there are.

- One method: one row, ``identity | input | output | [ground truth] | error`` (the first
  explorer's layout).
- Two to four (or more): the shared panels ``identity | input | [ground truth]`` then one
  column per method on the top row, each method's error panel right under its output on
  the second row; the cell under the shared panels holds the frame counter and the legend.

The timeline (and the help overlay, which replaces it while shown, so it never hides a
panel) is a strip across the bottom of the window.
"""

from __future__ import annotations

import dataclasses

import numpy as np

PANEL_SIZE = (320, 400)  # default pixels per panel
STRIP_HEIGHT = 140  # default pixels of the timeline strip


@dataclasses.dataclass(frozen=True)
class Layout:
    """A grid of panels.

    Attributes
    ----------
    shape : tuple of int
        ``(rows, columns)`` of the plotter.
    cells : dict
        Panel key to ``(row, col)``.
    groups : list
        pyvista ``groups``: cells merged across columns.
    row_weights : list of float
        Relative row heights.
    legend : tuple or None
        ``(row, col)`` of the counter/legend cell (two or more methods).
    strip : tuple or None
        ``(row, col)`` of the timeline strip.
    """

    shape: tuple
    cells: dict
    groups: list
    row_weights: list
    legend: tuple | None
    strip: tuple | None

    @property
    def panel_rows(self) -> int:
        """Rows of bodies (the strip not counted)."""
        return self.shape[0] - (self.strip is not None)

    def default_size(self) -> tuple:
        """Window size giving each panel :data:`PANEL_SIZE`."""
        width = PANEL_SIZE[0] * self.shape[1]
        height = PANEL_SIZE[1] * self.panel_rows + (STRIP_HEIGHT if self.strip else 0)
        return width, height

    def panel_pixels(self, window_size: tuple) -> tuple:
        """``(width, height)`` of one body panel in a window of ``window_size``."""
        width, height = window_size
        weights = np.asarray(self.row_weights, float)
        return width / self.shape[1], height * weights[0] / weights.sum()


def grid(methods: list, has_gt: bool, timeline: bool) -> Layout:
    """The layout for ``methods`` (names in order).

    Parameters
    ----------
    methods : list of str
        Method names.
    has_gt : bool
        Whether there is a ground-truth panel.
    timeline : bool
        Add the strip across the bottom; rows keep the proportions of
        :data:`PANEL_SIZE` and :data:`STRIP_HEIGHT` whatever the window size.

    Examples
    --------
    >>> grid(["a"], True, False).cells["heatmap:a"]
    (0, 4)
    >>> grid(["a", "b"], True, True).cells["heatmap:b"]
    (1, 4)
    """
    shared = ["identity", "input"] + (["gt"] if has_gt else [])
    cells, groups, legend = {}, [], None
    if len(methods) == 1:
        keys = ["identity", "input", f"output:{methods[0]}"] + (["gt"] if has_gt else [])
        keys.append(f"heatmap:{methods[0]}")
        cells = {k: (0, c) for c, k in enumerate(keys)}
        rows, cols = 1, len(keys)
    else:
        cells = {k: (0, c) for c, k in enumerate(shared)}
        for j, name in enumerate(methods):
            cells[f"output:{name}"] = (0, len(shared) + j)
            cells[f"heatmap:{name}"] = (1, len(shared) + j)
        rows, cols = 2, len(shared) + len(methods)
        legend = (1, 0)
        groups.append((1, np.s_[: len(shared)]))
    weights = [float(PANEL_SIZE[1])] * rows
    strip = None
    if timeline:
        strip = (rows, 0)
        groups.append((rows, np.s_[:]))
        weights.append(float(STRIP_HEIGHT))
        rows += 1
    return Layout((rows, cols), cells, groups, weights, legend, strip)
