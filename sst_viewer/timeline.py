"""The error timeline: per-frame RMSE and max of every method, a cursor, click to jump.

RMSE is the thick line, max the thin one; the cursor sits at the current frame.

Drawn with 2D actors in normalised viewport coordinates of the strip renderer, so the
mapping between a frame and a pixel is the pure pair :func:`x_of` / :func:`frame_at`.
Frames not computed yet leave gaps that fill in as the worker goes.
"""

from __future__ import annotations

import numpy as np
import pyvista as pv
from vtkmodules.vtkRenderingCore import vtkActor2D, vtkCoordinate, vtkPolyDataMapper2D

from sst_viewer.heatmap import readable_top

PLOT = (0.06, 0.985, 0.2, 0.78)  # x0, x1, y0, y1 of the plot area in the strip viewport
METHOD_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf")
AXIS_COLOR = "#909090"
CURSOR_COLOR = "#202020"
CLICK_MARGIN = 0.02  # clicks this far outside the plot area still count


def x_of(frame, n_frames: int):
    """Normalised x of ``frame`` (scalar or array) on the plot area."""
    x0, x1 = PLOT[:2]
    return x0 + (x1 - x0) * np.asarray(frame, float) / max(n_frames - 1, 1)


def frame_at(u: float, n_frames: int) -> int | None:
    """The frame under normalised x ``u``; ``None`` outside the plot area.

    Examples
    --------
    >>> frame_at(x_of(7, 60), 60), frame_at(0.0, 60)
    (7, None)
    """
    x0, x1 = PLOT[:2]
    if not x0 - CLICK_MARGIN <= u <= x1 + CLICK_MARGIN:
        return None
    return int(np.clip(round((u - x0) / (x1 - x0) * (n_frames - 1)), 0, n_frames - 1))


def segments(values: np.ndarray, ready: np.ndarray) -> tuple:
    """Points and 2-point lines joining consecutive known frames, and lone points.

    Returns
    -------
    tuple
        ``(frames (k,), lines (m, 2) into frames, lone (j,) into frames)``.
    """
    frames = np.flatnonzero(ready & np.isfinite(values))  # (k,)
    joined = np.flatnonzero(np.diff(frames) == 1)  # (m,)
    lines = np.stack([joined, joined + 1], axis=1)  # (m, 2)
    linked = np.zeros(len(frames), bool)
    linked[lines.ravel()] = True
    return frames, lines, np.flatnonzero(~linked)


class _Polyline2D:
    """One 2D actor whose points are normalised viewport coordinates."""

    def __init__(self, renderer, color: str, width: float):
        coord = vtkCoordinate()
        coord.SetCoordinateSystemToNormalizedViewport()
        self.mapper = vtkPolyDataMapper2D()
        self.mapper.SetTransformCoordinate(coord)
        self.actor = vtkActor2D()
        self.actor.SetMapper(self.mapper)
        prop = self.actor.GetProperty()
        prop.SetColor(pv.Color(color).float_rgb)
        prop.SetLineWidth(width)
        prop.SetPointSize(width + 1)
        renderer.AddViewProp(self.actor)
        self.set(np.zeros((0, 2)), np.zeros((0, 2), int))

    def set(self, xy: np.ndarray, lines: np.ndarray, lone=()) -> None:
        """Points ``(k, 2)``, segments ``(m, 2)`` into them, lone point indices."""
        poly = pv.PolyData()
        if len(xy):
            poly.points = np.column_stack([xy, np.zeros(len(xy))]).astype(np.float32)
            if len(lines):
                poly.lines = np.column_stack([np.full(len(lines), 2), lines]).ravel()
            if len(lone):
                poly.verts = np.column_stack([np.ones(len(lone), int), lone]).ravel()
        self.mapper.SetInputData(poly)

    def set_visible(self, visible: bool) -> None:
        self.actor.SetVisibility(visible)


class Timeline:
    """The chart in the strip renderer.

    Parameters
    ----------
    renderer : vtkmodules.vtkRenderingCore.vtkRenderer
        The strip's renderer.
    methods : sequence of MethodTrack
        Their ``stats`` are plotted.
    text : callable
        ``text(string, (x, y), size, horizontal, vertical, color)`` -> a text actor in the
        strip (the explorer's text factory).
    """

    def __init__(self, renderer, methods, text):
        self.renderer = renderer
        self.methods = tuple(methods)
        self.n_frames = self.methods[0].stats.n_frames
        self.colors = {m.name: METHOD_COLORS[i % len(METHOD_COLORS)]
                       for i, m in enumerate(self.methods)}
        x0, x1, y0, y1 = PLOT
        self.axes = _Polyline2D(renderer, AXIS_COLOR, 1)
        self.axes.set(np.array([[x0, y1], [x0, y0], [x1, y0]]), np.array([[0, 1], [1, 2]]))
        self.max_lines = {m.name: _Polyline2D(renderer, self.colors[m.name], 1)
                          for m in self.methods}
        self.rmse_lines = {m.name: _Polyline2D(renderer, self.colors[m.name], 2.5)
                           for m in self.methods}
        self.cursor = _Polyline2D(renderer, CURSOR_COLOR, 2)
        self.top_mm = 0.0
        self.texts = {
            "top": text("", (x0 - 0.006, y1), 5, "right", "center"),
            "zero": text("0", (x0 - 0.006, y0), 5, "right", "center"),
            "first": text("0", (x0, y0 - 0.04), 5, "center", "top"),
            "last": text(str(self.n_frames - 1), (x1, y0 - 0.04), 5, "center", "top"),
            "title": text("per-frame RMSE (thick) and max (thin), mm; click to jump",
                          (x0, 0.97), 5, "left", "top"),
            "progress": text("", (x1, 0.97), 5, "right", "top"),
        }
        for i, m in enumerate(self.methods):
            self.texts[f"legend:{m.name}"] = text(
                f"\u2014 {m.name}", (0.42 + 0.1 * i, 0.97), 5, "left", "top", self.colors[m.name]
            )
        self.frame = 0
        self.versions = None
        self.refresh()

    @property
    def actors(self) -> list:
        """Every actor of the chart (hidden together while the help shows)."""
        lines = [self.axes, self.cursor, *self.max_lines.values(), *self.rmse_lines.values()]
        return [p.actor for p in lines] + list(self.texts.values())

    def set_visible(self, visible: bool) -> None:
        """Show or hide the whole chart."""
        for actor in self.actors:
            actor.SetVisibility(visible)

    def y_of(self, mm: np.ndarray) -> np.ndarray:
        """Normalised y of values in mm on the current axis."""
        y0, y1 = PLOT[2:]
        return y0 + (y1 - y0) * np.asarray(mm, float) / self.top_mm

    def refresh(self) -> None:
        """Redraw the lines from the frames computed so far (only when any were added)."""
        versions = tuple(m.stats.version for m in self.methods)
        if versions == self.versions:
            return
        self.versions = versions
        known = [m.stats.data[m.stats.ready] for m in self.methods if m.stats.n_ready]
        peak = max((float(k[:, 1].max()) for k in known), default=0.0)
        self.top_mm = readable_top(peak)
        self.texts["top"].input = f"{self.top_mm:g}"
        for m in self.methods:
            if m.stats.data is None:
                continue
            for column, line in ((1, self.max_lines[m.name]), (2, self.rmse_lines[m.name])):
                values = m.stats.data[:, column]
                frames, lines, lone = segments(values, m.stats.ready)
                xy = np.column_stack([x_of(frames, self.n_frames), self.y_of(values[frames])])
                line.set(xy, lines, lone)
        self.set_frame(self.frame)

    def set_frame(self, frame: int) -> None:
        """Move the cursor to ``frame``."""
        self.frame = frame
        x = float(x_of(frame, self.n_frames))
        y0, y1 = PLOT[2:]
        self.cursor.set(np.array([[x, y0 - 0.05], [x, y1 + 0.05]]), np.array([[0, 1]]))

    def set_progress(self, text: str) -> None:
        """The worker's progress, top right."""
        self.texts["progress"].input = text

    def frame_at_pixel(self, x: float) -> int | None:
        """The frame under display x ``x`` (pixels) in the strip, or ``None``."""
        width = self.renderer.GetRenderWindow().GetSize()[0]
        vx0, _, vx1, _ = self.renderer.GetViewport()
        u = (x / width - vx0) / (vx1 - vx0)
        return frame_at(u, self.n_frames)
