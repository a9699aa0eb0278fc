"""What a training step reads: canonical whole-mesh inputs, then a vertex subset.

Every batch is in canonical frames (:mod:`sst_core.frames`), computed on whole meshes
before a vertex subset is cut, so training sees what inference sees. The whole-mesh part
(:func:`whole_inputs`: frames, normals, de-posed identities, a model's base) is what a
step waits for; the cut (:func:`cut_batch`) is cheap. :mod:`sst_core.batch_source` draws
a run's batches with them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from sst_core.corpus import Triplets
from sst_core.frames import canonical_inputs, identity_frame, pose_frame


def edge_subset(edges: torch.Tensor, n_edges: int, generator: torch.Generator) -> tuple:
    """Vertices of ``n_edges`` random edges and those edges re-indexed into them.

    Returns
    -------
    tuple
        ``(vertex indices (S,), edges (n_edges, 2) into them)``.
    """
    pick = torch.randperm(edges.shape[0], generator=generator)[:n_edges]
    chosen = edges[pick]  # (n, 2)
    vertices, inverse = torch.unique(chosen, return_inverse=True)
    return vertices, inverse.reshape(-1, 2)


@dataclasses.dataclass
class Batch:
    """Model inputs for one step: a vertex subset of whole meshes in canonical frames.

    The frames (:mod:`sst_core.frames`) and normals come from the whole meshes, so a
    subset sees exactly what the same vertices see in a whole-mesh run.
    """

    pose: torch.Tensor  # (B, S, C_in), the pose's canonical frame
    identity: torch.Tensor  # (B, S, C_in), the identity's canonical frame
    gt: torch.Tensor  # (B, S, 3), the pose's canonical frame
    edges: torch.Tensor  # (E, 2) into the subset


@dataclasses.dataclass
class WholeBatch:
    """Whole-mesh model inputs in canonical frames, before :func:`cut_batch` takes a subset."""

    pose: torch.Tensor  # (B, V, C_in), the base appended where the model reads one
    identity: torch.Tensor  # (B, V, C_in)
    gt: torch.Tensor  # (B, V, 3)


def deposed_identities(triplets: Triplets, faces, depose) -> Triplets:
    """``triplets`` with their posed identities de-posed, then counted as neutral.

    A posed identity has ``identity_motion >= 0``; ``depose(identities, faces)`` de-poses
    them and their ``identity_motion`` becomes -1. ``depose`` None: ``triplets`` as given.
    """
    posed = np.asarray(triplets.identity_motion) >= 0
    if depose is None or not posed.any():
        return triplets
    rows = torch.as_tensor(posed)
    identity = triplets.identity.clone()
    identity[rows] = depose(identity[rows], faces)
    motion = np.where(posed, -1, triplets.identity_motion)
    return dataclasses.replace(triplets, identity=identity, identity_motion=motion)


def whole_inputs(
    triplets: Triplets, faces=None, base=None, depose=None, weights=None, bones=None
) -> WholeBatch:
    """The canonical frames, normals, de-posed identities and base of :func:`make_batch`.

    Where ``triplets.pose_rest`` is given, the base reads its rotations from it (the
    poses' own neutral meshes) rather than de-posing the poses. ``weights`` ``(V,)``:
    each vertex's count in the canonical frames (:mod:`sst_core.frames`; another
    meshing of anny, :meth:`sst_core.meshing.Meshing.vertex_weights`), as inference
    reads that template. ``bones`` ``(V, J)``: skinning weights from which a base with no
    ``pose_rest`` reads the identity's rotations per bone (``with_base``'s ``bones``).
    """
    given = deposed_identities(triplets, faces, depose).identity
    if weights is not None:
        weights = torch.as_tensor(weights, dtype=given.dtype)
    id_frame = identity_frame(given, weights)
    identity = canonical_inputs(given, id_frame, faces)
    frame = pose_frame(triplets.pose, identity[..., :3], weights)
    pose = canonical_inputs(triplets.pose, frame, faces)
    if base is not None and triplets.pose_rest is not None:
        rest = identity_frame(triplets.pose_rest, weights).to_canonical(triplets.pose_rest)
        pose = base(pose, identity[..., :3], faces, rest=rest)
    elif base is not None:
        pose = base(pose, identity[..., :3], faces, bones=bones)
    return WholeBatch(pose, identity, frame.to_canonical(triplets.gt))


def cut_batch(
    whole: WholeBatch, edges, max_vertices: int, generator, device, whole_pose: bool = False
) -> Batch:
    """The vertex subset of :func:`make_batch`, drawn from ``generator``."""
    n = whole.pose.shape[1]
    if max_vertices:
        index, sub_edges = edge_subset(edges, max_vertices // 2, generator)
    elif whole_pose:
        index = torch.randperm(n, generator=generator)
        rank = torch.empty_like(index)
        rank[index] = torch.arange(n)
        sub_edges = rank[edges]
    else:
        index, sub_edges = torch.arange(n), edges
    pose_index = torch.randperm(n, generator=generator) if whole_pose else index
    return Batch(
        pose=whole.pose[:, pose_index].to(device),
        identity=whole.identity[:, index].to(device),
        gt=whole.gt[:, index].to(device),
        edges=sub_edges.to(device),
    )


def make_batch(
    triplets: Triplets,
    edges,
    max_vertices: int,
    generator,
    device,
    faces=None,
    whole_pose: bool = False,
    base=None,
    depose=None,
) -> Batch:
    """Canonical frames of whole-mesh triplets, then a vertex subset (0: keep all).

    ``faces`` (``(F, 3)``) adds the vertex normals the model reads, when it reads them.
    With ``whole_pose`` (models that pool the pose into one code, NPT's protocol) the
    pose is the whole mesh in a random vertex order and the identity and ground truth
    are a subset (or all vertices) in another random order, so no vertex order is shared.
    ``base`` (a model's ``with_base``, for models that correct a geometric base) appends
    the base to the whole-mesh pose inputs before the subset is cut. ``depose`` (a
    model's ``depose``) turns the identities given in a pose of their own into the
    neutral pose first, as inference does; neutral ones are read as given (they are
    below its ramp).
    """
    whole = whole_inputs(triplets, faces, base, depose)
    return cut_batch(whole, edges, max_vertices, generator, device, whole_pose)
