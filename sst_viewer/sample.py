"""A small exact sample on disk for the viewer's tests and bench: identity, motion, truth.

Character A (the reference body) performs a motion; B is another identity.  Ground truth
is B posed exactly as A (:mod:`sst_core.body`), written in the layout of ``sst-data
export``: ``identity.ply``, ``seq/frame_0000.ply ...``, ``gt/frame_0000.ply ...``.  It holds
no model: what stands in for a model output in a test is chosen in that test.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from sst_core.body import Identity, get_body
from sst_core.io import write_mesh, write_sequence
from sst_core.motions import get_motion

IDENTITY_B = Identity("sample_b", {"gender": 0.3, "weight": 0.95, "muscle": 0.3, "height": 0.7})


@dataclasses.dataclass(frozen=True)
class SamplePaths:
    """Where :func:`write_sample` put the files."""

    identity: Path
    seq: Path
    gt: Path


def write_sample(
    folder, topology: str = "notoes_collapse5pc", motion: str = "walk", n_frames: int = 12,
    stride: int = 2,
) -> SamplePaths:
    """Write identity B, A's motion and B's ground truth under ``folder``.

    Parameters
    ----------
    folder : str or os.PathLike
        Created if missing; existing sample files are kept (nothing is overwritten).
    topology : str
        Body topology; the 615-vertex ``notoes_collapse5pc`` keeps tests fast.
    motion : str
        A name from :func:`sst_core.motions.motion_names`.
    n_frames : int
        Frames to write, taken every ``stride`` frames of the motion from its start.
    stride : int
        Step between motion frames.

    Returns
    -------
    SamplePaths
    """
    folder = Path(folder)
    paths = SamplePaths(folder / "identity.ply", folder / "seq", folder / "gt")
    if paths.identity.exists() and paths.seq.exists() and paths.gt.exists():
        return paths
    body = get_body(topology)
    clip = get_motion(motion)
    index = torch.arange(0, clip.rotvecs.shape[0], stride)[:n_frames]
    rotvecs = torch.as_tensor(clip.rotvecs)[index]  # (T, J, 3)
    translation = torch.as_tensor(clip.translation)[index]  # (T, 3)
    rest_a, rest_b = (body.rest_shape([i]) for i in (Identity("sample_a", {}), IDENTITY_B))
    poses = body.pose(rest_a, rotvecs, translation)  # (T, V, 3)
    gt = body.pose(rest_b, rotvecs, translation)  # (T, V, 3)
    names = [f"frame_{t:04d}.ply" for t in range(len(index))]
    write_mesh(paths.identity, body.rest_vertices([IDENTITY_B])[0], body.faces)
    write_sequence(paths.seq, poses, body.faces, names)
    write_sequence(paths.gt, gt, body.faces, names)
    return paths
