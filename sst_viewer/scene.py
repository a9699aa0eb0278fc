"""The explorer's scene: one row of linked panels, updated in place frame by frame.

The same :class:`Explorer` draws the desktop window and the off-screen images (figure,
videos, tests): only ``off_screen`` differs.  Changing the frame writes new coordinates
into the existing meshes (``mesh.points[:] = ...``) and new scalars into the heatmap; no
actor is ever re-added.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import imageio.v3 as imageio
import numpy as np
import pyvista as pv
import torch
import vtk

from sst_core.geometry import vertex_normals
from sst_viewer import backend
from sst_viewer.config import ViewerConfig
from sst_viewer.heatmap import ABOVE_COLOR, CMAP, Heatmap, build_heatmap
from sst_viewer.keys import help_text
from sst_viewer.loader import ViewerData
from sst_viewer.state import PlaybackState

HEATMAP = "heatmap"
BACKGROUND = "white"
TEXT_COLOR = "#202020"
MARKER_COLOR = "#00c8ff"
VIEW_ANGLE_DEG = 30.0
NORMALS_BATCH = 16
BODY_BAND = (0.22, 0.89)  # bodies fill this vertical part of a panel: text above and below


@dataclasses.dataclass(frozen=True)
class Panel:
    """One column of the view.

    Attributes
    ----------
    key : str
        ``identity``, ``input``, ``output``, ``gt`` or ``heatmap``.
    title : str
        Shown at the top of the panel.
    frames : np.ndarray
        ``(T, V, 3)`` for a moving body, ``(1, V, 3)`` for the static identity.
    color : str or None
        Surface colour; ``None`` for the heatmap.
    """

    key: str
    title: str
    frames: np.ndarray  # (T or 1, V, 3)
    color: str | None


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
    value_mm : float
        The heatmap's value there: error against ground truth, or displacement.
    """

    panel: str
    vertex: int
    position: np.ndarray  # (3,)
    value_mm: float

    def text(self, against_gt: bool) -> str:
        """One line for the screen."""
        what = "error" if against_gt else "displacement"
        x, y, z = self.position
        return (
            f"vertex {self.vertex} ({self.panel}): {what} {self.value_mm:.1f} mm\n"
            f"at ({x:+.3f}, {y:+.3f}, {z:+.3f}) m"
        )


def make_panels(data: ViewerData) -> tuple:
    """The panels of ``data``: identity | input | output | [ground truth] | heatmap."""
    panels = [
        Panel("identity", "identity", data.identity[None], "#b8c4d6"),
        Panel("input", "input pose", data.poses, "#d9c2a5"),
        Panel("output", "output", data.output, "#e8a87c"),
    ]
    if data.gt is not None:
        panels.append(Panel("gt", "ground truth", data.gt, "#9fc9a0"))
    title = "error vs ground truth" if data.gt is not None else "displacement from input"
    panels.append(Panel(HEATMAP, title, data.output, None))
    return tuple(panels)


def _vtk_faces(faces: np.ndarray) -> np.ndarray:
    return np.hstack([np.full((len(faces), 1), 3, np.int64), faces]).ravel()  # (4F,)


class Explorer:
    """The linked-panel view of a sequence, in a window or off-screen.

    Parameters
    ----------
    data : ViewerData
        What to show.
    config : ViewerConfig
        Window size, colour range, playback rate.
    off_screen : bool
        Render into images instead of a window.
    heatmap : Heatmap, optional
        Precomputed heatmap; built from ``data`` and ``config.clim`` when omitted.

    Attributes
    ----------
    plotter : pyvista.Plotter
        One row of subplots sharing one camera.
    panels : tuple of Panel
        In column order.
    meshes : dict of str to pyvista.PolyData
        The mesh drawn in each panel, updated in place.
    state : PlaybackState
        Current frame and playback settings; change it with :meth:`set_state`.
    """

    def __init__(
        self,
        data: ViewerData,
        config: ViewerConfig = ViewerConfig(),
        *,
        off_screen: bool = True,
        heatmap: Heatmap | None = None,
    ):
        backend.prepare(off_screen)
        self.data = data
        self.config = config
        against_gt = data.gt is not None
        reference = data.gt if against_gt else data.poses
        self.heatmap = heatmap or build_heatmap(data.output, reference, against_gt, config.clim)
        self.state = PlaybackState(n_frames=data.n_frames, fps=config.fps, loop=config.loop)
        self.panels = make_panels(data)
        self.selection: tuple | None = None  # (panel key, vertex)
        self._listeners: list[Callable[[PlaybackState, PlaybackState], None]] = []
        self._normals: dict[int, np.ndarray] = {}
        self._faces_t = torch.from_numpy(np.ascontiguousarray(data.faces, dtype=np.int64))
        self._shift = self._display_shifts()  # (T, 3)
        self._identity_shift = self._centre_shift(data.identity[None])[0]  # (3,)

        self.plotter = pv.Plotter(
            shape=(1, len(self.panels)),
            off_screen=off_screen,
            window_size=list(config.window_size),
            border=False,
            title="sst-view",
        )
        self.plotter.set_background(BACKGROUND)
        width, height = config.window_size
        # text sizes were chosen for 320 x 400 pixel panels; keep their proportion
        self._text_scale = min(width / len(self.panels) / 320, height / 400)
        self.off_screen = off_screen
        self.meshes: dict[str, pv.PolyData] = {}
        self.actors: dict[str, pv.Actor] = {}
        self.texts: dict[str, pv.Text] = {}
        faces = _vtk_faces(data.faces)
        for col, panel in enumerate(self.panels):
            self.plotter.subplot(0, col)
            self._add_panel(panel, faces)
        self._add_overlays()
        self.plotter.link_views()
        self.home_camera = self._fit_camera()
        self.reset_camera()
        self.update()

    # -- building -------------------------------------------------------------------

    def _centre_shift(self, frames: np.ndarray) -> np.ndarray:
        shift = np.zeros((len(frames), 3), np.float32)
        if self.config.follow:
            shift[:, :2] = -frames[:, :, :2].mean(axis=1)
        return shift  # (T, 3)

    def _display_shifts(self) -> np.ndarray:
        return self._centre_shift(self.data.poses)  # (T, 3)

    def _shown(self, panel: Panel, frame: int) -> np.ndarray:
        """The panel's vertices as drawn at ``frame``, ``(V, 3)``."""
        if len(panel.frames) == 1:
            return panel.frames[0] + self._identity_shift
        return panel.frames[frame] + self._shift[frame]

    def _add_panel(self, panel: Panel, faces: np.ndarray) -> None:
        mesh = pv.PolyData(self._shown(panel, 0).astype(np.float32), faces)
        mesh.point_data["Normals"] = self._frame_normals(panel, 0)
        mesh.point_data.active_normals_name = "Normals"
        if panel.key == HEATMAP:
            mesh.point_data["distance_mm"] = self.heatmap.values_mm[0].copy()
            actor = self.plotter.add_mesh(
                mesh,
                scalars="distance_mm",
                cmap=CMAP,
                clim=(0.0, self.heatmap.clim),
                above_color=ABOVE_COLOR,
                show_scalar_bar=True,
                scalar_bar_args=dict(
                    title=self.heatmap.label,
                    above_label=f"> {self.heatmap.clim:g}",
                    n_labels=6,
                    fmt="%.0f",
                    position_x=0.08,
                    position_y=0.035,
                    width=0.84,
                    height=0.12,
                    color=TEXT_COLOR,
                    title_font_size=max(6, round(13 * self._text_scale)),
                    label_font_size=max(5, round(11 * self._text_scale)),
                ),
                smooth_shading=False,
                reset_camera=False,
            )
            # labels under the bar, title over it, so the two never overlap
            self.plotter.scalar_bars[self.heatmap.label].SetTextPositionToPrecedeScalarBar()
        else:
            actor = self.plotter.add_mesh(
                mesh, color=panel.color, smooth_shading=False, reset_camera=False
            )
        # normals are ours (written in place each frame), so shade with them
        actor.prop.interpolation = "gouraud"
        self.meshes[panel.key] = mesh
        self.actors[panel.key] = actor
        self.texts[f"title:{panel.key}"] = self._text(panel.title, (0.5, 0.975), 8, "center", "top")

    def _text(self, text, position, size, horizontal="left", vertical="bottom") -> pv.Text:
        actor = self.plotter.add_text(
            text,
            position=position,
            viewport=True,
            font_size=max(3, round(size * self._text_scale)),
            color=TEXT_COLOR,
            render=False,
        )
        actor.prop.justification_horizontal = horizontal
        actor.prop.justification_vertical = vertical
        return actor

    def _add_overlays(self) -> None:
        self.plotter.subplot(0, 1)
        self.texts["counter"] = self._text("", (0.03, 0.015), 6)
        self.plotter.subplot(0, len(self.panels) - 1)
        self.texts["stats"] = self._text("", (0.5, 0.915), 6, "center", "top")
        self.texts["pick"] = self._text("", (0.03, 0.17), 6)
        self.marker = pv.PolyData(np.zeros((1, 3), np.float32))
        self.marker_actor = self.plotter.add_mesh(
            self.marker,
            color=MARKER_COLOR,
            point_size=14,
            render_points_as_spheres=True,
            reset_camera=False,
            pickable=False,
        )
        self.marker_actor.visibility = False
        self.plotter.subplot(0, 2)
        self.texts["help"] = self._text(help_text(), (0.04, 0.88), 6, "left", "top")
        self.texts["help"].prop.font_family = "courier"
        self.texts["help"].prop.background_color = "white"
        self.texts["help"].prop.background_opacity = 0.85
        self.texts["help"].SetVisibility(False)

    def _fit_camera(self) -> tuple:
        """A front view (looking along +Y, Z up) that fits every panel at every frame.

        The bodies are fitted into :data:`BODY_BAND` of the panel height, leaving room for
        the titles and stats above and the colour bar below.
        """
        drawn = [
            p.frames + (self._identity_shift if len(p.frames) == 1 else self._shift[:, None])
            for p in self.panels
        ]
        lo = np.min([d.min(axis=(0, 1)) for d in drawn], axis=0)
        hi = np.max([d.max(axis=(0, 1)) for d in drawn], axis=0)
        centre = (lo + hi) / 2
        # room for an orbit: a sphere around everything
        radius = float(np.linalg.norm(hi - lo)) / 2
        self._bounds = tuple(v for c in centre for v in (c - radius, c + radius))
        width, height = self.config.window_size
        aspect = (width / len(self.panels)) / height
        band_lo, band_hi = BODY_BAND
        # half the visible height at the focal plane, fitting height and width
        half = max((hi[2] - lo[2]) / (band_hi - band_lo), 1.1 * (hi[0] - lo[0]) / aspect) / 2
        focal_z = centre[2] - ((band_lo + band_hi) / 2 - 0.5) * 2 * half
        distance = half / math.tan(math.radians(VIEW_ANGLE_DEG) / 2) + (hi[1] - lo[1]) / 2
        focal = (centre[0], centre[1], focal_z)
        position = (centre[0], centre[1] - distance, focal_z)
        return (position, focal, (0.0, 0.0, 1.0))

    # -- state and updates ----------------------------------------------------------

    @property
    def camera(self) -> pv.Camera:
        """The one camera every panel shares."""
        return self.plotter.renderers[0].camera

    def reset_camera(self) -> None:
        """Back to the front view that fits the whole sequence."""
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

    def update(self) -> None:
        """Write the current frame into the meshes, scalars and texts (no re-adding)."""
        t = self.state.frame
        for panel in self.panels:
            if len(panel.frames) == 1:
                continue  # the identity never moves
            mesh = self.meshes[panel.key]
            verts = self._shown(panel, t)  # (V, 3)
            mesh.points[:] = verts
            mesh.point_data["Normals"][:] = self._frame_normals(panel, t)
            if panel.key == HEATMAP:
                mesh.point_data["distance_mm"][:] = self.heatmap.values_mm[t]
        self.texts["counter"].input = self._counter_text()
        self.texts["stats"].input = self.heatmap.stats_text(t)
        self._update_selection()

    def _frame_normals(self, panel: Panel, frame: int) -> np.ndarray:
        """Unit vertex normals of ``panel`` at ``frame``, ``(V, 3)``.

        Computed for the whole sequence on first use, in batches: one batched call costs
        a few ms per frame where one call per frame costs tens on a busy CPU.  Panels
        showing the same frames (output and heatmap) share them.
        """
        key = id(panel.frames)
        if key not in self._normals:
            chunks = []
            for start in range(0, len(panel.frames), NORMALS_BATCH):
                verts = torch.from_numpy(np.ascontiguousarray(
                    panel.frames[start : start + NORMALS_BATCH], dtype=np.float32
                ))  # (B, V, 3)
                chunks.append(vertex_normals(verts, self._faces_t).numpy())
            self._normals[key] = np.concatenate(chunks)  # (T, V, 3)
        return self._normals[key][0 if len(panel.frames) == 1 else frame]

    def _counter_text(self) -> str:
        s = self.state
        name = self.data.frame_names[s.frame] if self.data.frame_names else ""
        counter = f"frame {s.frame} / {s.n_frames - 1}  {name}"
        if self.off_screen:
            return counter  # figures and videos: no playback status
        mode = f"playing {s.fps} fps" if s.playing else f"paused, {s.fps} fps"
        return f"{counter}\n{mode}{', loop' if s.loop else ''}   h: help"

    # -- picking --------------------------------------------------------------------

    def select(self, panel: str, vertex: int) -> PickInfo:
        """Show vertex ``vertex`` of ``panel``'s mesh: marker, error and coordinates."""
        if not 0 <= vertex < self.data.n_vertices:
            raise ValueError(f"vertex {vertex} outside [0, {self.data.n_vertices})")
        self.selection = (panel, int(vertex))
        self._update_selection()
        return self.pick_info()

    def pick_info(self) -> PickInfo | None:
        """The selected vertex at the current frame, or ``None``."""
        if self.selection is None:
            return None
        key, vertex = self.selection
        panel = next(p for p in self.panels if p.key == key)
        t = self.state.frame
        position = panel.frames[0 if len(panel.frames) == 1 else t][vertex]
        return PickInfo(key, vertex, position.copy(), float(self.heatmap.values_mm[t, vertex]))

    def _update_selection(self) -> None:
        info = self.pick_info()
        self.marker_actor.visibility = info is not None
        if info is None:
            self.texts["pick"].input = ""
            return
        self.marker.points[:] = self.meshes[HEATMAP].points[info.vertex]
        self.texts["pick"].input = info.text(self.heatmap.against_gt)

    def pick(self, x: float, y: float) -> PickInfo | None:
        """Select the vertex under display position ``(x, y)`` (pixels, origin bottom left).

        Returns
        -------
        PickInfo or None
            ``None`` when no body is under that position.
        """
        width, height = self.plotter.window_size
        for col, renderer in enumerate(self.plotter.renderers):
            x0, y0, x1, y1 = renderer.GetViewport()
            if not (x0 * width <= x < x1 * width and y0 * height <= y < y1 * height):
                continue
            picker = vtk.vtkCellPicker()
            picker.SetTolerance(0.0005)
            if not picker.Pick(x, y, 0, renderer):
                return None
            key = self.panels[col].key
            if picker.GetActor() is not self.actors[key] or picker.GetPointId() < 0:
                return None
            return self.select(key, picker.GetPointId())
        return None

    # -- output ---------------------------------------------------------------------

    def render(self) -> None:
        """Redraw the window (no-op cost off-screen until an image is taken)."""
        self.plotter.render()

    def image(self) -> np.ndarray:
        """The current view as an RGB image, ``(H, W, 3)`` uint8."""
        self.plotter.render()
        return self.plotter.screenshot(return_img=True)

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
        """Show or hide the key list."""
        self.texts["help"].SetVisibility(not self.texts["help"].GetVisibility())
        self.render()

    def close(self) -> None:
        """Release the render window."""
        self.plotter.close()
