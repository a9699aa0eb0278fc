"""Rotation transfer: the one-step, uniformly weighted deformation transfer of the base.

The first global step of :class:`sst_core.arap.ArapFit` with every edge weighted 1, so
that its system matrix depends on the faces only and is factorised once per topology:
the geometric base the shipped network corrects (:mod:`sst_core.residual`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from sst_core.arap import PULL_LENGTH, best_rotations
from sst_core.geometry import mesh_edges, vertex_normals

BODY_AREA_M2 = 1.8  # a body's surface, for the anchor of RotationTransfer


class RotationTransfer:
    r"""One-step deformation transfer with uniform weights: one factorisation per topology.

    The first global step of :class:`ArapFit` (rotations read from the posed source's
    1-rings, the identity's edges turned by them and integrated), with every edge weighted
    1 instead of by its cotangent. The system matrix ``D^T D + lambda I`` then depends on
    the faces only, so it is factorised once per topology and every (identity, pose) pair
    costs one local step and one back-substitution; :class:`ArapFit` factorises per
    identity. This is the base the residual network (:mod:`sst_core.residual`) corrects,
    and training draws a new identity mesh for almost every pair.

    On the first 16 triplets of each validation split (``bench/bench_base.py``,
    ``bench/results/bench_base.txt``) the centred RMSE with uniform weights is within
    1.3 mm of the cotangent one on the four body splits (better on two of them) and
    7.6 mm worse on the detail identities, whose garments make the triangles uneven; a
    pair with an unseen identity costs 6 to 16 times less.

    ``lambda = 2 * BODY_AREA_M2 / V / PULL_LENGTH**2``, the pull of :class:`ArapFit` for a
    body's area: it only anchors the centroid, which equals the source's. The result is
    then moved along Z so that its lowest vertex is as high as the source's (the floor
    placement of :class:`ArapFit`).

    Parameters
    ----------
    faces : array-like
        ``(F, 3)`` triangles shared by every mesh.
    n_vertices : int
        Vertices per mesh.
    """

    def __init__(self, faces, n_vertices: int):
        self.faces = torch.as_tensor(np.asarray(faces, dtype=np.int64))  # (F, 3)
        edges = mesh_edges(self.faces.numpy()).numpy()  # (E, 2)
        self.src = np.concatenate([edges[:, 0], edges[:, 1]])  # (H,) half-edge tails
        self.dst = np.concatenate([edges[:, 1], edges[:, 0]])  # (H,) heads
        h, n = len(self.src), n_vertices
        rows = np.arange(h)
        signs = np.r_[np.ones(h), -np.ones(h)]
        d = sp.csr_matrix((signs, (np.r_[rows, rows], np.r_[self.src, self.dst])), shape=(h, n))
        self.d_t = d.T.tocsr()  # (V, H)
        self.gather = sp.csr_matrix((np.ones(h), (self.src, rows)), shape=(n, h))  # (V, H)
        self.lam = 2.0 * BODY_AREA_M2 / n / PULL_LENGTH**2
        system = (d.T @ d + self.lam * sp.identity(n)).tocsc()
        self.solve = spla.splu(system, permc_spec="MMD_AT_PLUS_A").solve
        self.n_vertices = n
        degree = np.bincount(self.src, minlength=n).astype(np.float64)
        adjacency = sp.csr_matrix((np.ones(h), (self.src, self.dst)), shape=(n, n))
        # each vertex's 1-ring mean, for smoothing fields over the mesh (V, V)
        self.neighbour_mean = (sp.diags(1.0 / np.maximum(degree, 1.0)) @ adjacency).tocsr()
        self.neighbour_mean32 = self.neighbour_mean.astype(np.float32)  # for float32 fields

    def ring_sum(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``sum x y^T`` over each vertex's half-edges: ``(B, H, 3)`` twice -> ``(B, V, 3, 3)``."""
        b, h = x.shape[0], len(self.src)
        outer = (x[..., :, None] * y[..., None, :]).transpose(1, 0, 2, 3).reshape(h, 9 * b)
        return (self.gather @ outer).reshape(self.n_vertices, b, 3, 3).transpose(1, 0, 2, 3)

    def __call__(
        self,
        identity: np.ndarray,
        pose: np.ndarray,
        rotations: bool = False,
        iterations: int = 1,
        rest: np.ndarray | None = None,
        bones: np.ndarray | None = None,
        stretch: bool = False,
    ):
        """The identity ``(B or 1, V, 3)`` turned into each pose ``(B, V, 3)``.

        Returns ``(B, V, 3)``, or with ``rotations`` also the per-vertex rotations
        ``(B, V, 3, 3)`` from the identity's 1-rings to the pose's. ``iterations`` above
        1 refits the rotations to the result and solves again (ARAP's local-global
        steps with this matrix; ``bench/bench_base.py`` measures them). ``rest``
        (``(B or 1, V, 3)``) reads the first rotations from its 1-rings instead of the
        identity's: the posed body's own rest shape gives the pose's rotations free of
        the two bodies' difference in shape (``bench/bench_base.py`` measures that too).
        ``bones`` (``(V, J)``, each row a vertex's skinning weights over ``J`` bones) fits
        the first rotations per bone instead of per 1-ring (:func:`bone_rotations`).
        ``stretch`` (with ``rest``) turns the identity's edges by each vertex's whole linear
        map from ``rest`` to the pose (:func:`one_ring_maps`: its stretch as well as its
        rotation, deformation transfer's gradients) instead of by its rotation; the
        rotations returned are still the 1-rings' best ones.
        """
        if iterations < 1:
            raise ValueError(f"iterations must be at least 1, got {iterations}")
        p = np.asarray(identity, dtype=np.float64)
        s = np.asarray(pose, dtype=np.float64)
        b, n, h = s.shape[0], self.n_vertices, len(self.src)
        e = np.broadcast_to(p[:, self.src] - p[:, self.dst], (b, h, 3))  # identity edges
        read = e  # the edges the first rotations are read from
        if rest is not None:
            q = np.asarray(rest, dtype=np.float64)
            read = np.broadcast_to(q[:, self.src] - q[:, self.dst], (b, h, 3))
        x = s
        for step in range(iterations):
            d = x[:, self.src] - x[:, self.dst]  # (B, H, 3) edges of the pose, then the fit
            f = read if step == 0 else e  # (B, H, 3)
            cov = self.ring_sum(f, d)  # (B, V, 3, 3)
            if step == 0 and bones is not None:
                rot = bone_rotations(cov, bones)  # (B, V, 3, 3)
            else:
                rot = best_rotations(cov)  # (B, V, 3, 3)
            turn = rot
            if step == 0 and stretch and rest is not None:
                turn = one_ring_maps(f, cov, self, np.broadcast_to(q, s.shape), s)
            r = np.einsum("bhij,bhj->hbi", turn[:, self.src], e).reshape(h, 3 * b)  # R_src e
            rhs = self.d_t @ r + self.lam * s.transpose(1, 0, 2).reshape(n, 3 * b)
            x = self.solve(rhs).reshape(n, b, 3).transpose(1, 0, 2)  # (B, V, 3)
        x[..., 2] += (s[..., 2].min(axis=1) - x[..., 2].min(axis=1))[:, None]
        return (x, rot) if rotations else x


def bone_rotations(covariance: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """Each vertex's rotation blended from rigid fits of the bones it is skinned to.

    A 1-ring's rotation from one body to another carries their difference in build (a belly
    turns the surface under it), which the base then passes on; a bone's rotation, fitted
    over all the vertices it moves, is the pose's alone. Each bone's covariance is the sum of
    its vertices' 1-ring covariances weighted by their skinning weights, its rotation the
    best one for it (Kabsch), and each vertex's rotation the best one for its weights' blend
    of its bones' rotations, so that it changes across a joint as the skinning does.

    Parameters
    ----------
    covariance : np.ndarray
        ``(B, V, 3, 3)`` 1-ring covariances (:func:`sst_core.arap.best_rotations`'s).
    bones : np.ndarray
        ``(V, J)`` skinning weights, each row summing to 1.

    Returns
    -------
    np.ndarray
        ``(B, V, 3, 3)`` proper rotations.
    """
    weights = np.asarray(bones, dtype=np.float64)  # a bone that moves none: weighted 0
    b, n = covariance.shape[:2]
    per_bone = weights.T @ covariance.reshape(b, n, 9)  # (B, J, 9)
    turns = best_rotations(per_bone.reshape(b, -1, 3, 3))  # (B, J, 3, 3)
    # the best rotation for sum_j w_j R_j maximises trace(R C) with C = sum_j w_j R_j^T
    blend = weights @ turns.transpose(0, 1, 3, 2).reshape(b, -1, 9)  # (B, V, 9)
    return best_rotations(blend.reshape(b, n, 3, 3))


def one_ring_maps(read, covariance, transfer: RotationTransfer, rest, pose) -> np.ndarray:
    """Each vertex's linear map ``A`` from its 1-ring in ``rest`` to the pose's, ``(B, V, 3, 3)``.

    The least-squares ``A`` with ``d = A f`` over the vertex's half-edges (``read`` ``f``,
    ``(B, H, 3)``; ``covariance``: ``sum f d^T``, the rotations' own,
    :meth:`RotationTransfer.ring_sum`) and its unit normal, scaled to its mean edge length,
    mapped onto the pose's (a 1-ring is nearly flat: its edges alone leave the normal's
    direction free). It carries the pose's stretch at a joint (LBS's, or a real
    body's) that a rotation drops: on TOSCA's people in two poses, through anny's map, the
    base alone came 13.4 mm from the pose against 20.0 with rotations, on unseen anny
    identities 9.4 mm centred against 11.2 (docs/HISTORY.md).
    """
    n = transfer.n_vertices
    read_read, pose_read = transfer.ring_sum(read, read), np.swapaxes(covariance, -1, -2)
    degree = np.maximum(np.bincount(transfer.src, minlength=n), 1)[None, :, None, None]
    length2 = np.trace(read_read, axis1=-2, axis2=-1)[..., None, None] / degree
    normal_rest = vertex_normals(torch.tensor(np.asarray(rest)), transfer.faces)
    normal_pose = vertex_normals(torch.tensor(np.asarray(pose)), transfer.faces)
    nr, ns = normal_rest.double().numpy(), normal_pose.double().numpy()
    read_read = read_read + length2 * nr[..., :, None] * nr[..., None, :]
    pose_read = pose_read + length2 * ns[..., :, None] * nr[..., None, :]
    return pose_read @ np.linalg.inv(read_read)
