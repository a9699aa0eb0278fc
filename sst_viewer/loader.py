"""The explorer's inputs: the identity now, each frame when it is first shown.

Every frame file is listed and checked up front; a frame is read only when it is first
needed (:mod:`sst_viewer.frames`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sst_core.errors import InputError
from sst_core.io import decide_files_up, read_mesh, sequence_files
from sst_core.upaxis import UpAxis
from sst_viewer.frames.compute import MethodTrack, mesh_frames, normals_of
from sst_viewer.frames.lazy import LazyFrames


@dataclasses.dataclass
class Inputs:
    """The identity and the lazily read input (and ground-truth) frames.

    Attributes
    ----------
    identity : np.ndarray
        ``(V, 3)`` float32, metres.
    faces : np.ndarray
        ``(F, 3)`` int64, shared by every mesh.
    poses : LazyFrames
        Input frames ``(T, V, 3)``.
    gt : LazyFrames or None
        Ground-truth frames ``(T, V, 3)``.
    frame_names : tuple of str
        Input frame file names (an ``--output`` folder uses the same names).
    up : UpAxis
        The files' up axis; every array here is converted to Z up already
        (:func:`in_z_up` converts another folder's frames the same way).
    """

    identity: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3)
    poses: LazyFrames  # (T, V, 3)
    gt: LazyFrames | None  # (T, V, 3)
    frame_names: tuple
    up: UpAxis = UpAxis("z")

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return self.poses.n_frames

    @property
    def n_vertices(self) -> int:
        """Vertices per mesh ``V``."""
        return self.identity.shape[0]

    @property
    def reference(self) -> LazyFrames:
        """What the heatmap measures against: ground truth, else the input."""
        return self.gt if self.gt is not None else self.poses


@dataclasses.dataclass
class ViewerData:
    """Everything the explorer shows: inputs, their normals and one track per method.

    Attributes
    ----------
    inputs : Inputs
    methods : tuple of MethodTrack
        In panel order; at least one.
    pose_normals, gt_normals : LazyFrames or None
        Normals of the input and ground-truth frames.
    """

    inputs: Inputs
    methods: tuple
    pose_normals: LazyFrames = None
    gt_normals: LazyFrames | None = None

    def __post_init__(self):
        if not self.methods:
            raise ValueError("at least one method is needed")
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise InputError(None, f"method names must differ, got {', '.join(names)}")
        if self.pose_normals is None:
            self.pose_normals = normals_of(self.inputs.poses, self.inputs.faces)
        if self.inputs.gt is not None and self.gt_normals is None:
            self.gt_normals = normals_of(self.inputs.gt, self.inputs.faces)

    @staticmethod
    def from_arrays(identity, poses, outputs, gt, faces, frame_names=None) -> "ViewerData":
        """Data already in memory (tests, benchmarks): ``outputs`` is ``{name: (T, V, 3)}``."""
        poses = np.asarray(poses, np.float32)
        names = frame_names or tuple(f"frame_{t:04d}.ply" for t in range(len(poses)))
        inputs = Inputs(
            np.asarray(identity, np.float32), np.asarray(faces, np.int64),
            LazyFrames.from_array(poses, "input"),
            None if gt is None else LazyFrames.from_array(np.asarray(gt, np.float32), "gt"),
            tuple(names),
        )
        tracks = tuple(
            MethodTrack.of(name, "in memory", LazyFrames.from_array(np.asarray(o, np.float32),
                                                                   name),
                           inputs.reference, inputs.faces)
            for name, o in outputs.items()
        )
        return ViewerData(inputs, tracks)

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return self.inputs.n_frames

    @property
    def n_vertices(self) -> int:
        """Vertices per mesh ``V``."""
        return self.inputs.n_vertices

    @property
    def arrays(self) -> tuple:
        """Every lazy array, each after those it reads (what the worker fills)."""
        inputs = [self.inputs.poses, self.pose_normals]
        if self.inputs.gt is not None:
            inputs += [self.inputs.gt, self.gt_normals]
        return (*inputs, *(a for m in self.methods for a in m.arrays))

    def ensure(self, frames) -> None:
        """Read and compute everything shown at ``frames`` (batched per array)."""
        frames = sorted(set(frames))
        for array in self.arrays:
            array.ensure(frames)

    def ready(self, frame: int) -> bool:
        """Whether everything shown at ``frame`` is ready."""
        return all(a.is_ready(frame) for a in self.arrays)


def in_z_up(frames: LazyFrames, up: UpAxis) -> LazyFrames:
    """``frames`` read in the files' frame, converted to Z up as they are read."""
    if up.axis == "z":
        return frames
    return LazyFrames(frames.n_frames, lambda f: up.to_z_up(frames.take(f)), frames.name)


def load_inputs(identity_path, seq_dir, gt_dir=None, up: str | None = None) -> Inputs:
    """Read the identity, list and check the frame files; no frame is read yet.

    Y-up files are converted to Z up here, so the explorer shows them upright.

    Parameters
    ----------
    identity_path : str or os.PathLike
        One mesh file.
    seq_dir, gt_dir : str or os.PathLike
        Folders of one mesh per frame, in file-name order; ``gt_dir`` must have as many
        frames as ``seq_dir``.  Each frame must have the identity's vertex count and faces
        (checked when it is read, see :func:`sst_viewer.frames.compute.mesh_frames`).
    up : str, optional
        ``"y"`` or ``"z"`` (``--y-up``, ``--z-up``); ``None``: decided once from the
        identity, else from the sequence (:func:`sst_core.io.decide_files_up`).

    Returns
    -------
    Inputs

    Raises
    ------
    sst_core.errors.InputError
        A missing or unreadable identity, a missing or empty folder, ground truth with
        a different number of frames, or an up axis that cannot be told.
    """
    up_axis = decide_files_up(identity_path, seq_dir, given=up)
    identity = read_mesh(identity_path, up=up_axis.axis)
    n_vertices = identity.vertices.shape[0]
    by = f"the identity {Path(identity_path).name}"
    seq_paths = sequence_files(seq_dir)
    gt = None
    if gt_dir is not None:
        gt_paths = sequence_files(gt_dir)
        if len(gt_paths) != len(seq_paths):
            raise InputError(
                gt_dir, f"has {len(gt_paths)} frames; {seq_dir} has {len(seq_paths)}"
            )
        gt = in_z_up(mesh_frames(gt_paths, identity.faces, n_vertices, by, "ground truth"),
                     up_axis)  # fmt: skip
    return Inputs(
        identity=identity.vertices.astype(np.float32),
        faces=identity.faces,
        poses=in_z_up(mesh_frames(seq_paths, identity.faces, n_vertices, by, "input"), up_axis),
        gt=gt,
        frame_names=tuple(Path(p).name for p in seq_paths),
        up=up_axis,
    )
