"""The body panels: what each one shows, and drawing a frame into it in place.

A panel's mesh is made once; a new frame writes new coordinates and normals (and, for an
error panel, new scalars) into it.  A frame that is not computed yet hides the body and
says so in the panel instead of waiting for it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pyvista as pv

from sst_viewer.frames.lazy import LazyFrames
from sst_viewer.heatmap import ABOVE_COLOR, CMAP
from sst_viewer.loader import ViewerData

COLORS = {"identity": "#b8c4d6", "input": "#d9c2a5", "output": "#e8a87c", "gt": "#9fc9a0"}


@dataclasses.dataclass(frozen=True)
class Panel:
    """One body panel.

    Attributes
    ----------
    key : str
        ``identity``, ``input``, ``gt``, ``output:NAME`` or ``heatmap:NAME``.
    title : str
        Shown at the top.
    verts, normals : LazyFrames
        What it draws, ``(T, V, 3)``; ``(1, V, 3)`` for the static identity.
    method : str or None
        The method of an output or error panel.
    dist : LazyFrames or None
        Per-vertex distances in mm, ``(T, V)``, for an error panel.
    stats : LazyFrames or None
        ``(T, 3)`` mean, max, RMSE, for an error panel.
    """

    key: str
    title: str
    verts: LazyFrames
    normals: LazyFrames
    method: str | None = None
    dist: LazyFrames | None = None
    stats: LazyFrames | None = None

    @property
    def kind(self) -> str:
        """``identity``, ``input``, ``gt``, ``output`` or ``heatmap``."""
        return self.key.split(":")[0]

    @property
    def static(self) -> bool:
        """Whether it shows one frame throughout (the identity)."""
        return self.verts.n_frames == 1

    def frame_of(self, frame: int) -> int:
        """The row of ``verts`` drawn at sequence frame ``frame``."""
        return 0 if self.static else frame

    def ready(self, frame: int) -> bool:
        """Whether everything it draws at ``frame`` is computed."""
        t = self.frame_of(frame)
        arrays = [self.verts, self.normals] + ([self.dist, self.stats] if self.dist else [])
        return all(a.is_ready(t) for a in arrays)

    def ensure(self, frame: int) -> None:
        """Compute what it draws at ``frame`` (blocking)."""
        t = self.frame_of(frame)
        for array in (self.verts, self.normals, self.dist, self.stats):
            if array is not None:
                array.ensure([t])


def make_panels(data: ViewerData) -> tuple:
    """Every body panel of ``data``, keyed as in :func:`sst_viewer.layout.grid`."""
    from sst_viewer.frames.compute import normals_of

    inputs = data.inputs
    identity = LazyFrames.from_array(inputs.identity[None], "identity")
    panels = [
        Panel("identity", "identity", identity, normals_of(identity, inputs.faces)),
        Panel("input", "input pose", inputs.poses, data.pose_normals),
    ]
    if inputs.gt is not None:
        panels.append(Panel("gt", "ground truth", inputs.gt, data.gt_normals))
    several = len(data.methods) > 1
    what = "error vs ground truth" if inputs.gt is not None else "displacement from input"
    for m in data.methods:
        panels.append(Panel(f"output:{m.name}", m.name if several else "output", m.verts,
                            m.normals, m.name))
        panels.append(Panel(f"heatmap:{m.name}", f"{m.name}: {what}" if several else what,
                            m.verts, m.normals, m.name, m.dist, m.stats))
    return tuple(panels)


def add_body(plotter, panel: Panel, faces: np.ndarray, points: np.ndarray, clim: float):
    """Add ``panel``'s mesh to the current subplot; returns ``(mesh, actor)``."""
    vtk_faces = np.hstack([np.full((len(faces), 1), 3, np.int64), faces]).ravel()  # (4F,)
    mesh = pv.PolyData(points.astype(np.float32), vtk_faces)
    mesh.point_data["Normals"] = np.zeros_like(points, dtype=np.float32)
    mesh.point_data.active_normals_name = "Normals"
    if panel.dist is not None:
        mesh.point_data["distance_mm"] = np.zeros(len(points), np.float32)
        actor = plotter.add_mesh(
            mesh, scalars="distance_mm", cmap=CMAP, clim=(0.0, clim), above_color=ABOVE_COLOR,
            show_scalar_bar=False, smooth_shading=False, reset_camera=False,
        )
    else:
        color = COLORS[panel.kind]
        actor = plotter.add_mesh(mesh, color=color, smooth_shading=False, reset_camera=False)
    # normals are ours (written in place each frame), so shade with them
    actor.prop.interpolation = "gouraud"
    return mesh, actor


def draw(panel: Panel, mesh: pv.PolyData, frame: int, shift: np.ndarray) -> None:
    """Write ``panel``'s frame ``frame`` (computed) into ``mesh``, moved by ``shift`` ``(3,)``."""
    t = panel.frame_of(frame)
    mesh.points[:] = panel.verts.data[t] + shift
    mesh.point_data["Normals"][:] = panel.normals.data[t]
    if panel.dist is not None:
        mesh.point_data["distance_mm"][:] = panel.dist.data[t]
