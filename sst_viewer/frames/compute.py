"""What each lazy frame array computes: meshes, model outputs, what panels derive.

Meshes are read from files, outputs come from a model, and the panels derive normals,
per-vertex errors and per-frame statistics from them.

Every function returns a :class:`~sst_viewer.frames.lazy.LazyFrames`; nothing is read or
computed until a frame is asked for.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from sst_core.errors import InputError
from sst_core.geometry import vertex_normals
from sst_core.io import read_mesh
from sst_viewer.frames.cache import FrameCache
from sst_viewer.frames.lazy import LazyFrames

HIST_STEP_MM = 1.0  # bin width of the per-frame error histograms behind the colour range
HIST_BINS = 4000  # up to 4 m; larger values fall into the last bin


def mesh_frames(
    paths: list, faces: np.ndarray, n_vertices: int, expected_by: str, name: str
) -> LazyFrames:
    """The vertices of one mesh file per frame, read and checked when first asked for.

    Each file must have ``n_vertices`` vertices and ``faces``, those of ``expected_by``.

    Raises
    ------
    sst_core.errors.InputError
        When a frame is read: unreadable file, other vertex count or faces.
    """
    def read(frames: list) -> np.ndarray:
        out = []
        for f in frames:
            mesh = read_mesh(paths[f], expect_vertices=n_vertices, expected_by=expected_by)
            if not np.array_equal(mesh.faces, faces):
                raise InputError(paths[f], f"its faces differ from those of {expected_by}")
            out.append(mesh.vertices.astype(np.float32))
        return np.stack(out)  # (k, V, 3)

    return LazyFrames(len(paths), read, name)


def model_frames(
    model,
    identity: np.ndarray,
    faces: np.ndarray,
    poses: LazyFrames,
    *,
    batch_size: int = 8,
    cache: FrameCache | None = None,
    name: str = "",
    neutral: bool = False,
    mirror: bool | None = None,
    fit: bool | None = None,
    register: bool = False,
) -> LazyFrames:
    """A model's output per input frame, from the disk cache where it was computed before.

    The identity and the moving body (:func:`sst_core.transfer.prepare_source`, from
    frame 0) are prepared once, on the first frame asked for that is not cached; frames
    then go through :func:`sst_core.transfer.deform_world` ``batch_size`` at a time, and
    each finished frame is written to ``cache`` at once. ``neutral``: the identity is
    known to be in the neutral pose; ``mirror``: average with the mirror images' answers;
    ``fit``: fit anny to a posed identity and to the moving body (None for both: as the
    model's checkpoint says; :func:`sst_core.transfer.prepare_identity`); ``register``:
    on a template that is not anny's, read the canonical frames with the weights of a
    registration of anny to the identity (:func:`sst_core.foreign.foreign_template`). A
    ``cache`` must be one of the same ``mirror``, ``fit``, ``register`` and frame 0 (its
    fingerprint says so).
    """
    from sst_core.foreign import foreign_template
    from sst_core.transfer import deform_world, prepare_identity, prepare_source

    prepared = []  # filled on first use, under the LazyFrames lock

    @torch.no_grad()
    def compute(frames: list) -> np.ndarray:
        pose = poses.take(frames)  # (k, V, 3)
        out = np.empty_like(pose)
        todo = []
        for j, p in enumerate(pose):
            cached = cache.load(p) if cache is not None else None
            if cached is None:
                todo.append(j)
            else:
                out[j] = cached
        if todo and not prepared:
            model.eval()
            ident = torch.from_numpy(np.ascontiguousarray(identity, dtype=np.float32))[None]
            template = foreign_template(identity, faces) if register else None
            ident = prepare_identity(model, ident, faces, neutral=neutral, mirror=mirror, fit=fit,
                                     template=template)  # fmt: skip
            first = torch.from_numpy(np.ascontiguousarray(poses.take([0])))  # (1, V, 3)
            prepared.extend([ident, prepare_source(model, first, ident, fit=fit)])
        for start in range(0, len(todo), batch_size):
            chunk = todo[start : start + batch_size]
            batch = torch.from_numpy(np.ascontiguousarray(pose[chunk]))  # (b, V, 3)
            out[chunk] = deform_world(model, batch, *prepared).float().numpy()
            if cache is not None:
                for j in chunk:
                    cache.save(pose[j], out[j])
        return out

    return LazyFrames(poses.n_frames, compute, name)


def normals_of(verts: LazyFrames, faces: np.ndarray) -> LazyFrames:
    """Unit vertex normals of ``verts``' frames, ``(T, V, 3)``, batched per call."""
    faces_t = torch.from_numpy(np.ascontiguousarray(faces, dtype=np.int64))

    def compute(frames: list) -> np.ndarray:
        v = torch.from_numpy(np.ascontiguousarray(verts.take(frames), dtype=np.float32))
        return vertex_normals(v, faces_t).numpy()  # (k, V, 3)

    return LazyFrames(verts.n_frames, compute, f"normals of {verts.name}")


def distances_mm(output: LazyFrames, reference: LazyFrames) -> LazyFrames:
    """Per-vertex distance of ``output`` from ``reference`` in mm, ``(T, V)`` float32."""

    def compute(frames: list) -> np.ndarray:
        diff = output.take(frames) - reference.take(frames)  # (k, V, 3)
        return (np.linalg.norm(diff, axis=-1) * 1000.0).astype(np.float32)  # (k, V)

    return LazyFrames(output.n_frames, compute, f"distances of {output.name}")


STAT_NAMES = ("mean_mm", "max_mm", "rmse_mm")


def frame_stats(dist: LazyFrames) -> LazyFrames:
    """Mean, max and RMSE of each frame's distances in mm, ``(T, 3)`` (:data:`STAT_NAMES`)."""

    def compute(frames: list) -> np.ndarray:
        d = dist.take(frames).astype(np.float64)  # (k, V)
        return np.stack([d.mean(1), d.max(1), np.sqrt((d**2).mean(1))], axis=1)  # (k, 3)

    return LazyFrames(dist.n_frames, compute, f"stats of {dist.name}")


def histograms(dist: LazyFrames) -> LazyFrames:
    """Each frame's distances binned by :data:`HIST_STEP_MM`, ``(T, HIST_BINS)`` int32.

    What the default colour range is read from: a percentile over many frames costs a
    sum of histograms, not a sort of every value.
    """

    def compute(frames: list) -> np.ndarray:
        bins = np.minimum(dist.take(frames) / HIST_STEP_MM, HIST_BINS - 1).astype(np.int64)
        return np.stack([np.bincount(b, minlength=HIST_BINS) for b in bins]).astype(np.int32)

    return LazyFrames(dist.n_frames, compute, f"histograms of {dist.name}")


@dataclasses.dataclass
class MethodTrack:
    """One method's per-frame arrays: what its output and error panels show.

    Attributes
    ----------
    name : str
        As given on the command line (``--method NAME=...``).
    source : str
        Where the output comes from (a checkpoint or a folder), for the legend.
    verts, normals : LazyFrames
        Output vertices and normals, ``(T, V, 3)``.
    dist : LazyFrames
        Distance from the reference (ground truth, else the input), mm, ``(T, V)``.
    stats : LazyFrames
        Mean, max, RMSE per frame, mm, ``(T, 3)``.
    hist : LazyFrames
        Histogram of ``dist`` per frame, ``(T, HIST_BINS)``.
    """

    name: str
    source: str
    verts: LazyFrames
    normals: LazyFrames
    dist: LazyFrames
    stats: LazyFrames
    hist: LazyFrames

    @staticmethod
    def of(name: str, source: str, verts: LazyFrames, reference: LazyFrames, faces):
        """The track of output ``verts`` measured against ``reference``."""
        dist = distances_mm(verts, reference)
        return MethodTrack(
            name, source, verts, normals_of(verts, faces), dist, frame_stats(dist),
            histograms(dist),
        )

    @property
    def arrays(self) -> tuple:
        """Its lazy arrays, each after those it reads."""
        return (self.verts, self.normals, self.dist, self.stats, self.hist)


def output_folder_frames(
    folder, frame_names: tuple, faces: np.ndarray, n_vertices: int, name: str
) -> LazyFrames:
    """A method's output read from ``folder``, one mesh per input frame, same file names.

    Raises
    ------
    sst_core.errors.InputError
        The folder is missing or lacks a file of the sequence (checked now; the meshes
        themselves when each frame is read).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "no such folder (--output NAME=DIR)")
    missing = [n for n in frame_names if not (folder / n).is_file()]
    if missing:
        raise InputError(
            folder, f"lacks {len(missing)} of the sequence's {len(frame_names)} frames, "
            f"e.g. {missing[0]}"
        )
    paths = [folder / n for n in frame_names]
    return mesh_frames(paths, faces, n_vertices, "the identity", name)
