"""The explorer's scene: linked body panels, updated in place frame by frame.

The same :class:`Explorer` draws the desktop window and the off-screen images (figure,
videos, tests): only ``off_screen`` differs, and whether a frame that is not computed yet
is waited for (off-screen: computed on the spot, so only drawn frames are computed) or
shown as "computing" until the worker has it (the window: the interface never blocks).
Changing the frame writes new coordinates into the existing meshes and new scalars into
the error panels; no actor is ever re-added.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import imageio.v3 as imageio
import numpy as np
import pyvista as pv
from vtkmodules.vtkRenderingCore import vtkCellPicker  # not `import vtk`: every module, 1 s

from sst_viewer import backend, heatmap, panels
from sst_viewer.config import ViewerConfig
from sst_viewer.keys import help_text
from sst_viewer.layout import PANEL_SIZE, Layout, grid
from sst_viewer.loader import ViewerData
from sst_viewer.state import PlaybackState
from sst_viewer.timeline import Timeline

BACKGROUND = "white"
TEXT_COLOR = "#202020"
MARKER_COLOR = "#00c8ff"
VIEW_ANGLE_DEG = 30.0
BODY_BAND = (0.22, 0.89)  # bodies fill this vertical part of a panel: text above and below
FIT_MARGIN = 1.04  # room for frames not computed when the camera is fitted
HELP_COLUMNS = 4  # the help overlay in the timeline strip


@dataclasses.dataclass(frozen=True)
class PickInfo:
    """A vertex chosen by clicking, read at the current frame.

    Attributes
    ----------
    panel : str
        Key of the panel it was clicked in.
    vertex : int
        Vertex index.
    position : np.ndarray
        Its coordinates in that panel's mesh file, metres, ``(3,)``.
    values_mm : dict
        Each method's distance there (error against ground truth, or displacement), for
        the methods computed at this frame.
    """

    panel: str
    vertex: int
    position: np.ndarray  # (3,)
    values_mm: dict

    def text(self, against_gt: bool) -> str:
        """Two lines for the screen."""
        what = "error" if against_gt else "displacement"
        x, y, z = self.position
        values = ", ".join(f"{k} {v:.1f}" for k, v in self.values_mm.items())
        return f"vertex {self.vertex}: {what} {values} mm\nat ({x:+.3f}, {y:+.3f}, {z:+.3f}) m"


class Explorer:
    """The linked-panel view of a sequence and its methods, in a window or off-screen.

    Parameters
    ----------
    data : ViewerData
        What to show.
    config : ViewerConfig
        Size, colour range, timeline, playback rate.
    off_screen : bool
        Render into images instead of a window.
    wait : bool, optional
        Compute a frame that is not ready before drawing it (default: ``off_screen``);
        otherwise its panels say "computing" and :attr:`on_missing` is told.
    layout : Layout, optional
        Where the panels go (default :func:`sst_viewer.layout.grid`); cells of other keys
        (``--explore``'s ``controls``) are left to the caller's widgets.

    Attributes
    ----------
    plotter : pyvista.Plotter
        The grid of subplots; the body panels share one camera.
    panels : tuple of Panel
        Body panels (:func:`sst_viewer.panels.make_panels`).
    layout : Layout
        Where each panel is.
    meshes, actors : dict
        Per panel key, updated in place.
    state : PlaybackState
        Current frame and playback settings; change it with :meth:`set_state`.
    clim : float
        Top of the shared colour range in mm.
    timeline : Timeline or None
        The error timeline, when ``config.timeline``.
    on_missing : callable or None
        ``on_missing(frame)`` when a frame is shown before it is computed.
    """

    def __init__(
        self,
        data: ViewerData,
        config: ViewerConfig = ViewerConfig(),
        *,
        off_screen: bool = True,
        wait: bool | None = None,
        layout: Layout | None = None,
    ):
        backend.prepare(off_screen)
        self.data = data
        self.config = config
        self.off_screen = off_screen
        self.wait = off_screen if wait is None else wait
        self.against_gt = data.inputs.gt is not None
        self.state = PlaybackState(n_frames=data.n_frames, fps=config.fps, loop=config.loop)
        self.panels = panels.make_panels(data)
        self.layout = layout or grid([m.name for m in data.methods], self.against_gt,
                                     config.timeline)
        self.window_size = tuple(config.window_size or self.layout.default_size())
        self.selection: tuple | None = None  # (panel key, vertex)
        self.on_missing: Callable[[int], None] | None = None
        self._listeners: list[Callable[[PlaybackState, PlaybackState], None]] = []
        self._versions = None
        self._drawn = None  # the frame every panel last showed completely
        if self.wait:
            data.ensure([0])
        self.clim = config.clim or self._default_clim()

        self.plotter = pv.Plotter(
            shape=self.layout.shape,
            groups=self.layout.groups or None,
            row_weights=self.layout.row_weights,
            off_screen=off_screen,
            window_size=list(self.window_size),
            border=False,
            title="sst-view",
        )
        self.plotter.set_background(BACKGROUND)
        panel_w, panel_h = self.layout.panel_pixels(self.window_size)
        # text sizes were chosen for 320 x 400 pixel panels; keep their proportion
        self._text_scale = min(panel_w / PANEL_SIZE[0], panel_h / PANEL_SIZE[1])
        self.meshes: dict[str, pv.PolyData] = {}
        self.actors: dict[str, pv.Actor] = {}
        self.texts: dict[str, pv.Text] = {}
        self.markers: dict[str, tuple] = {}
        self._renderer_keys: dict[int, str] = {}
        for panel in self.panels:
            self._add_panel(panel)
        self._add_scalar_bar()
        self._add_overlays()
        self.timeline = None
        if self.layout.strip is not None:
            self.plotter.subplot(*self.layout.strip)
            self.timeline = Timeline(self.plotter.renderer, data.methods, self._text)
        self.plotter.link_views()
        self.home_camera = self._fit_camera()
        self.reset_camera()
        self.update()

    # -- building -------------------------------------------------------------------

    def _default_clim(self) -> float:
        return heatmap.default_clim(
            [m.hist.data[m.hist.ready] for m in self.data.methods if m.hist.n_ready]
        )

    def shift(self, frame: int) -> np.ndarray:
        """The display shift of ``frame`` ``(3,)``: minus the input's horizontal centroid."""
        shift = np.zeros(3, np.float32)
        if self.config.follow:
            shift[:2] = -self.data.inputs.poses.data[frame][:, :2].mean(axis=0)
        return shift

    def _identity_shift(self) -> np.ndarray:
        shift = np.zeros(3, np.float32)
        if self.config.follow:
            shift[:2] = -self.data.inputs.identity[:, :2].mean(axis=0)
        return shift

    def _cell(self, key: str) -> tuple:
        return self.layout.cells[key]

    def _add_panel(self, panel: panels.Panel) -> None:
        self.plotter.subplot(*self._cell(panel.key))
        index = self.plotter.renderers.loc_to_index(self._cell(panel.key))
        self._renderer_keys[int(index)] = panel.key
        points = np.zeros((self.data.n_vertices, 3), np.float32)
        mesh, actor = panels.add_body(self.plotter, panel, self.data.inputs.faces, points,
                                      self.clim)
        self.meshes[panel.key], self.actors[panel.key] = mesh, actor
        self.texts[f"title:{panel.key}"] = self._text(panel.title, (0.5, 0.975), 8, "center",
                                                      "top")
        self.texts[f"wait:{panel.key}"] = self._text("", (0.5, 0.55), 7, "center", "center")
        if panel.dist is not None:
            self.texts[f"stats:{panel.key}"] = self._text("", (0.5, 0.915), 6, "center", "top")
            marker = pv.PolyData(np.zeros((1, 3), np.float32))
            marker_actor = self.plotter.add_mesh(
                marker, color=MARKER_COLOR, point_size=14, render_points_as_spheres=True,
                reset_camera=False, pickable=False,
            )
            marker_actor.visibility = False
            self.markers[panel.key] = (marker, marker_actor)
        if panel.static:
            panel.ensure(0)
            panels.draw(panel, mesh, 0, self._identity_shift())

    def _heatmap_keys(self) -> list:
        return [p.key for p in self.panels if p.dist is not None]

    def _add_scalar_bar(self) -> None:
        """One colour bar for every error panel: in the legend cell, else the error panel."""
        legend = self.layout.legend
        self.plotter.subplot(*(legend or self._cell(self._heatmap_keys()[0])))
        width = 0.6 if legend else 0.84
        title = heatmap.label(self.against_gt)
        self.plotter.add_scalar_bar(
            title=title,
            mapper=self.actors[self._heatmap_keys()[0]].mapper,
            above_label=f"> {self.clim:g}",
            n_labels=6,
            fmt="%.0f",
            position_x=(1 - width) / 2,
            position_y=0.035,
            width=width,
            height=0.12,
            color=TEXT_COLOR,
            title_font_size=max(6, round(13 * self._text_scale)),
            label_font_size=max(5, round(11 * self._text_scale)),
        )
        self.scalar_bar = self.plotter.scalar_bars[title]
        # labels under the bar, title over it, so the two never overlap
        self.scalar_bar.SetTextPositionToPrecedeScalarBar()

    def _text(self, text, position, size, horizontal="left", vertical="bottom",
              color=TEXT_COLOR) -> pv.Text:
        actor = self.plotter.add_text(
            text,
            position=position,
            viewport=True,
            font_size=max(3, round(size * self._text_scale)),
            color=color,
            render=False,
        )
        actor.prop.justification_horizontal = horizontal
        actor.prop.justification_vertical = vertical
        return actor

    def _add_overlays(self) -> None:
        legend = self.layout.legend
        if legend is not None:
            self.plotter.subplot(*legend)
            self.texts["counter"] = self._text("", (0.03, 0.95), 7, "left", "top")
            lines = [f"{m.name}: {m.source}" for m in self.data.methods]
            self.texts["legend"] = self._text("\n".join(lines), (0.03, 0.72), 6, "left", "top")
            self.texts["pick"] = self._text("", (0.03, 0.3), 6)
        else:
            self.plotter.subplot(*self._cell("input"))
            self.texts["counter"] = self._text("", (0.03, 0.015), 6)
            self.plotter.subplot(*self._cell(self._heatmap_keys()[0]))
            self.texts["pick"] = self._text("", (0.03, 0.2), 6)
        # one line saying what is shown (a phenotype): under the timeline, else the identity
        self.plotter.subplot(*(self.layout.strip or self._cell("identity")))
        self.texts["caption"] = self._text("", (0.06 if self.layout.strip else 0.03, 0.02), 6)
        help_cell = self.layout.strip or legend or self._cell("identity")
        self.plotter.subplot(*help_cell)
        columns = HELP_COLUMNS if self.layout.strip else 1
        self.texts["help"] = self._text(help_text(columns), (0.02, 0.95), 6, "left", "top")
        self.texts["help"].prop.font_family = "courier"
        self.texts["help"].prop.background_color = "white"
        self.texts["help"].prop.background_opacity = 0.85
        self.texts["help"].SetVisibility(False)

    def _fit_camera(self) -> tuple:
        """A front view (looking along +Y, Z up) fitting every panel at the computed frames.

        The bodies are fitted into :data:`BODY_BAND` of the panel height, leaving room for
        the titles and stats above and the colour bar below; :data:`FIT_MARGIN` leaves
        room for frames computed later.
        """
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for p in self.panels:
            if p.static:
                drawn = p.verts.data[0] + self._identity_shift()
            else:
                frames = np.flatnonzero(p.verts.ready & self.data.inputs.poses.ready)
                if not len(frames):
                    continue
                drawn = p.verts.data[frames] + np.stack([self.shift(t) for t in frames])[:, None]
            lo = np.minimum(lo, drawn.reshape(-1, 3).min(axis=0))
            hi = np.maximum(hi, drawn.reshape(-1, 3).max(axis=0))
        centre = (lo + hi) / 2
        lo, hi = centre + (lo - centre) * FIT_MARGIN, centre + (hi - centre) * FIT_MARGIN
        # room for an orbit: a sphere around everything
        radius = float(np.linalg.norm(hi - lo)) / 2
        self._bounds = tuple(v for c in centre for v in (c - radius, c + radius))
        panel_w, panel_h = self.layout.panel_pixels(self.window_size)
        aspect = panel_w / panel_h
        band_lo, band_hi = BODY_BAND
        # half the visible height at the focal plane, fitting height and width
        half = max((hi[2] - lo[2]) / (band_hi - band_lo), 1.1 * (hi[0] - lo[0]) / aspect) / 2
        focal_z = centre[2] - ((band_lo + band_hi) / 2 - 0.5) * 2 * half
        distance = half / math.tan(math.radians(VIEW_ANGLE_DEG) / 2) + (hi[1] - lo[1]) / 2
        focal = (centre[0], centre[1], focal_z)
        position = (centre[0], centre[1] - distance, focal_z)
        return (position, focal, (0.0, 0.0, 1.0))

    # -- camera ---------------------------------------------------------------------

    @property
    def camera(self) -> pv.Camera:
        """The one camera every panel shares."""
        return self.plotter.renderers[0].camera

    def reset_camera(self) -> None:
        """Back to the front view that fits the sequence."""
        self.set_camera(self.home_camera)

    def set_camera(self, camera_position) -> None:
        """Place the shared camera (a pyvista camera position), clipping range included."""
        self.plotter.camera_position = camera_position
        self.camera.view_angle = VIEW_ANGLE_DEG
        self.plotter.renderers[0].ResetCameraClippingRange(self._bounds)

    def orbit(self, degrees: float) -> None:
        """Turn the shared camera about the vertical axis through its focal point."""
        self.camera.Azimuth(degrees)
        self.plotter.renderers[0].ResetCameraClippingRange(self._bounds)

    # -- state and updates ----------------------------------------------------------

    def add_listener(self, listener: Callable[[PlaybackState, PlaybackState], None]) -> None:
        """Call ``listener(old, new)`` after every state change."""
        self._listeners.append(listener)

    def set_state(self, state: PlaybackState) -> None:
        """Make ``state`` current, update the scene in place and tell the listeners."""
        old, self.state = self.state, state
        self.update()
        for listener in self._listeners:
            listener(old, state)

    def apply(self, transition: Callable[[PlaybackState], PlaybackState]) -> None:
        """``set_state(transition(state))``, for the functions of :mod:`sst_viewer.state`."""
        self.set_state(transition(self.state))

    def frame_ready(self, frame: int) -> bool:
        """Whether every panel can show ``frame`` now (always, when it waits for frames)."""
        return self.wait or self.data.ready(frame)

    def update(self) -> None:
        """Write the current frame into the meshes, scalars and texts (no re-adding)."""
        t = self.state.frame
        if self.wait:
            self.data.ensure([t])
        pose_ready = self.data.inputs.poses.is_ready(t)
        complete = True
        for panel in self.panels:
            if panel.static:
                continue
            ready = pose_ready and panel.ready(t)
            complete &= ready
            self.actors[panel.key].visibility = ready
            self.texts[f"wait:{panel.key}"].input = "" if ready else f"computing frame {t}\u2026"
            if ready:
                panels.draw(panel, self.meshes[panel.key], t, self.shift(t))
            if panel.dist is not None:
                stats = heatmap.stats_text(panel.stats.data[t]) if ready else ""
                self.texts[f"stats:{panel.key}"].input = stats
        self._drawn = t if complete else None
        if not complete and self.on_missing is not None:
            self.on_missing(t)
        self.texts["counter"].input = self._counter_text()
        if self.timeline is not None:
            self.timeline.refresh()
            self.timeline.set_frame(t)
        self._update_selection()

    def poll(self, progress: tuple | None = None) -> bool:
        """Take in frames computed since the last call; ``True`` when anything changed.

        Refreshes the default colour range, the timeline and, once its frame is ready,
        the current view; ``progress`` is ``(frames done, n_frames)`` for the timeline.
        """
        versions = tuple(a.version for a in self.data.arrays)
        if versions == self._versions:
            return False
        self._versions = versions
        if self.config.clim is None:
            self.set_clim(self._default_clim())
        if self.timeline is not None:
            self.timeline.refresh()
            if progress is not None:
                done, total = progress
                self.timeline.set_progress("" if done == total else
                                           f"computing: {done} of {total} frames")
        if self._drawn != self.state.frame:
            self.update()
        return True

    def set_data(self, data: ViewerData) -> None:
        """Show ``data`` in the same panels (a new identity, say): in place, camera kept.

        ``data`` must have the same panels and vertex count; the current frame is kept
        (clamped to its length).  Without a fixed ``clim`` the colour range follows it.
        """
        new = panels.make_panels(data)
        if [p.key for p in new] != [p.key for p in self.panels]:
            raise ValueError("set_data needs data with the same panels")
        if data.n_vertices != self.data.n_vertices:
            raise ValueError(f"set_data: {data.n_vertices} vertices, shown {self.data.n_vertices}")
        self.data, self.panels = data, new
        self.state = PlaybackState(frame=min(self.state.frame, data.n_frames - 1),
                                   playing=self.state.playing, fps=self.state.fps,
                                   loop=self.state.loop, n_frames=data.n_frames)
        if self.wait:
            data.ensure([self.state.frame])
        for panel in self.panels:
            if panel.static:
                panel.ensure(0)
                panels.draw(panel, self.meshes[panel.key], 0, self._identity_shift())
        if self.timeline is not None:
            self.timeline.methods, self.timeline.versions = tuple(data.methods), None
        self._versions = self._drawn = None
        if self.config.clim is None:
            self.set_clim(self._default_clim())
        self.update()

    def set_caption(self, text: str) -> None:
        """The caption line (under the timeline, else under the identity)."""
        self.texts["caption"].input = text

    def set_clim(self, clim: float) -> None:
        """Make ``clim`` mm the top of every error panel's colour range."""
        if clim == self.clim:
            return
        self.clim = float(clim)
        for key in self._heatmap_keys():
            self.actors[key].mapper.scalar_range = (0.0, self.clim)
        self.scalar_bar.SetAboveRangeAnnotation(f"> {self.clim:g}")

    def _counter_text(self) -> str:
        s = self.state
        name = self.data.inputs.frame_names[s.frame]
        counter = f"frame {s.frame} / {s.n_frames - 1}  {name}"
        if self.off_screen:
            return counter  # figures and videos: no playback status
        mode = f"playing {s.fps} fps" if s.playing else f"paused, {s.fps} fps"
        return f"{counter}\n{mode}{', loop' if s.loop else ''}   h: help"

    # -- picking --------------------------------------------------------------------

    def panel(self, key: str) -> panels.Panel:
        """The panel of ``key``."""
        return next(p for p in self.panels if p.key == key)

    def select(self, panel: str, vertex: int) -> PickInfo:
        """Show vertex ``vertex`` of ``panel``'s mesh: markers, errors and coordinates."""
        if not 0 <= vertex < self.data.n_vertices:
            raise ValueError(f"vertex {vertex} outside [0, {self.data.n_vertices})")
        self.selection = (panel, int(vertex))
        self._update_selection()
        return self.pick_info()

    def pick_info(self) -> PickInfo | None:
        """The selected vertex at the current frame, or ``None`` (none, or not computed)."""
        if self.selection is None:
            return None
        key, vertex = self.selection
        panel, t = self.panel(key), self.state.frame
        if not panel.ready(t):
            return None
        position = panel.verts.data[panel.frame_of(t)][vertex]
        values = {m.name: float(m.dist.data[t, vertex]) for m in self.data.methods
                  if m.dist.is_ready(t)}
        return PickInfo(key, vertex, position.copy(), values)

    def _update_selection(self) -> None:
        info = self.pick_info()
        for key, (marker, actor) in self.markers.items():
            actor.visibility = info is not None and self.actors[key].visibility
            if actor.visibility:
                marker.points[:] = self.meshes[key].points[info.vertex]
        self.texts["pick"].input = "" if info is None else info.text(self.against_gt)

    def _renderer_at(self, x: float, y: float) -> tuple:
        """``(index, renderer)`` under display position ``(x, y)``, or ``(None, None)``."""
        width, height = self.plotter.window_size
        for index, renderer in enumerate(self.plotter.renderers):
            x0, y0, x1, y1 = renderer.GetViewport()
            if x0 * width <= x < x1 * width and y0 * height <= y < y1 * height:
                return index, renderer
        return None, None

    def pick(self, x: float, y: float) -> PickInfo | None:
        """Select the vertex under display position ``(x, y)`` (pixels, origin bottom left).

        Returns
        -------
        PickInfo or None
            ``None`` when no body is under that position.
        """
        index, renderer = self._renderer_at(x, y)
        key = self._renderer_keys.get(index)
        if key is None:
            return None
        picker = vtkCellPicker()
        picker.SetTolerance(0.0005)
        if not picker.Pick(x, y, 0, renderer):
            return None
        if picker.GetActor() is not self.actors[key] or picker.GetPointId() < 0:
            return None
        return self.select(key, picker.GetPointId())

    def timeline_frame(self, x: float, y: float) -> int | None:
        """The frame under display position ``(x, y)`` on the timeline, or ``None``."""
        if self.timeline is None:
            return None
        _, renderer = self._renderer_at(x, y)
        if renderer is not self.timeline.renderer or self.texts["help"].GetVisibility():
            return None
        return self.timeline.frame_at_pixel(x)

    # -- output ---------------------------------------------------------------------

    def render(self) -> None:
        """Redraw the window (no-op cost off-screen until an image is taken)."""
        self.plotter.render()

    def image(self) -> np.ndarray:
        """The current view as an RGB image, ``(H, W, 3)`` uint8."""
        self.plotter.render()
        return self.plotter.screenshot(return_img=True)

    def strip_pixels(self) -> int:
        """Height in pixels of the timeline strip at the bottom of :meth:`image` (0: none)."""
        if self.layout.strip is None:
            return 0
        _, y0, _, y1 = self.timeline.renderer.GetViewport()
        return round((y1 - y0) * self.plotter.window_size[1])

    def save_screenshot(self) -> Path:
        """Write the current view to ``screenshot_dir/sst-view_frame_NNNN[_k].png``.

        Never overwrites: an existing name gets the next free ``_k`` suffix.
        """
        folder = Path(self.config.screenshot_dir)
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"sst-view_frame_{self.state.frame:04d}"
        path, k = folder / f"{stem}.png", 1
        while path.exists():
            path, k = folder / f"{stem}_{k}.png", k + 1
        imageio.imwrite(path, self.image())
        print(f"sst-view: saved {path}", flush=True)
        return path

    def toggle_help(self) -> None:
        """Show or hide the key list (in the timeline strip, which it replaces meanwhile)."""
        visible = not self.texts["help"].GetVisibility()
        self.texts["help"].SetVisibility(visible)
        if self.timeline is not None:
            self.timeline.set_visible(not visible)
        self.render()

    def close(self) -> None:
        """Release the render window."""
        self.plotter.close()
