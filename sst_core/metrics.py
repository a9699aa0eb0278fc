"""Evaluation metrics between generated and ground-truth meshes, in metres.

Pure functions on vertex arrays with shared vertex order.  They take numpy arrays or
torch tensors (detached and moved to the CPU); only :func:`per_vertex_error` keeps the
input's type, the others return floats or numpy arrays.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.spatial import cKDTree


def _as_numpy(name: str, x) -> np.ndarray:
    """Float64 numpy copy of ``x`` (numpy array or tensor) with a trailing axis of 3."""
    if torch.is_tensor(x):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < 1 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {x.shape}")
    return x


def _check_pair(pred, target, ndims: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    pred, target = _as_numpy("pred", pred), _as_numpy("target", target)
    if pred.shape != target.shape:
        raise ValueError(
            f"pred and target must have the same shape, got {pred.shape} and {target.shape}"
        )
    if pred.ndim not in ndims:
        wanted = " or ".join({2: "(V, 3)", 3: "(T, V, 3)"}[n] for n in ndims)
        raise ValueError(f"pred must have shape {wanted}, got {pred.shape}")
    if pred.shape[-2] == 0:
        raise ValueError("pred and target need at least one vertex")
    return pred, target


def per_vertex_error(pred, target):
    """Euclidean distance between corresponding vertices.

    Parameters
    ----------
    pred, target : np.ndarray or torch.Tensor
        Vertices, shape ``(..., V, 3)``, both of the same type and shape.

    Returns
    -------
    np.ndarray or torch.Tensor
        Shape ``(..., V)``, the type of the inputs (a tensor keeps its graph and device).

    Raises
    ------
    ValueError
        If the shapes differ or do not end in 3, or one input is a tensor and the other
        is not.
    """
    if torch.is_tensor(pred) != torch.is_tensor(target):
        raise ValueError("pred and target must both be numpy arrays or both torch tensors")
    if pred.shape != target.shape or pred.ndim < 1 or pred.shape[-1] != 3:
        raise ValueError(
            "pred and target must have the same shape (..., 3), "
            f"got {tuple(pred.shape)} and {tuple(target.shape)}"
        )
    if torch.is_tensor(pred):
        return torch.linalg.vector_norm(pred - target, dim=-1)  # (..., V)
    return np.linalg.norm(np.asarray(pred) - np.asarray(target), axis=-1)  # (..., V)


def rmse(pred, target):
    r"""Root mean squared vertex distance, the paper's RMSD.

    :math:`\sqrt{\frac{1}{V}\sum_v \lVert a_v - b_v \rVert^2}`.

    Parameters
    ----------
    pred, target : np.ndarray or torch.Tensor
        Vertices, shape ``(V, 3)`` or a sequence ``(T, V, 3)``.

    Returns
    -------
    float or np.ndarray
        A float for ``(V, 3)``, shape ``(T,)`` for ``(T, V, 3)``.

    Raises
    ------
    ValueError
        On mismatched or unsupported shapes, or ``V == 0``.
    """
    pred, target = _check_pair(pred, target, (2, 3))
    out = np.sqrt(np.square(pred - target).sum(axis=-1).mean(axis=-1))  # () or (T,)
    return float(out) if pred.ndim == 2 else out


def rmse_centred(pred, target):
    """RMSE with each mesh centred on its own vertex centroid: shape error without placement.

    NPT's PMD centres on the bounding box; the centroid is the least-squares choice, so
    ``rmse_centred <= rmse`` always.

    Parameters
    ----------
    pred, target : array-like
        ``(V, 3)`` or ``(B, V, 3)``.

    Returns
    -------
    float or numpy.ndarray
        Metres; ``(B,)`` for batched input.
    """
    p, t = _check_pair(pred, target, (2, 3))
    p = p - p.mean(axis=-2, keepdims=True)
    t = t - t.mean(axis=-2, keepdims=True)
    return rmse(p, t)


def rmse_canonical(pred, target):
    """RMSE with each mesh in its own canonical frame: where it stands and faces do not count.

    The frame is :func:`sst_core.frames.identity_frame` (centroid at the origin, heading
    turned to the canonical one), the frame a de-posed identity is read in
    (:meth:`sst_core.residual.BaseResidual.depose`).

    Parameters
    ----------
    pred, target : array-like
        ``(B, V, 3)``.

    Returns
    -------
    numpy.ndarray
        Metres, ``(B,)``.
    """
    from sst_core.frames import identity_frame

    p, t = (torch.as_tensor(a) for a in _check_pair(pred, target, (3,)))
    return rmse(identity_frame(p).to_canonical(p), identity_frame(t).to_canonical(t))


def masked_rmse(pred, target, mask):
    """RMSE over the vertices where ``mask`` is true (NaN where none is).

    Parameters
    ----------
    pred, target : array-like
        ``(B, V, 3)``.
    mask : array-like
        ``(B, V)`` bool.

    Returns
    -------
    numpy.ndarray
        ``(B,)`` metres.
    """
    p, t = _check_pair(pred, target, (3,))
    m = np.asarray(mask, dtype=bool)
    if m.shape != p.shape[:2]:
        raise ValueError(f"mask must have shape {p.shape[:2]}, got {m.shape}")
    sq = ((p - t) ** 2).sum(axis=-1)  # (B, V)
    count = m.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(m, sq, 0.0).sum(axis=1) / count)  # (B,)


def _directed_max(a: np.ndarray, b: np.ndarray) -> float:
    """``max_{x in a} min_{y in b} |x - y|``."""
    dist, _ = cKDTree(b).query(a, k=1)
    return float(dist.max())


def _symmetric_hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) == 0 or len(b) == 0:
        raise ValueError("Hausdorff distance needs two non-empty point sets")
    return max(_directed_max(a, b), _directed_max(b, a))


def hausdorff(a, b) -> float:
    r"""Symmetric Hausdorff distance between two vertex sets.

    :math:`d_H(A, B) = \max\{\sup_{a} d(a, B), \sup_{b} d(b, A)\}`, by nearest-neighbour
    queries in :class:`scipy.spatial.cKDTree`; equals the larger of
    :func:`scipy.spatial.distance.directed_hausdorff` taken both ways.

    Parameters
    ----------
    a : np.ndarray or torch.Tensor
        Points, shape ``(Va, 3)``.
    b : np.ndarray or torch.Tensor
        Points, shape ``(Vb, 3)``; ``Vb`` may differ from ``Va``.

    Returns
    -------
    float
        Distance in the inputs' units.

    Raises
    ------
    ValueError
        If an input is not ``(N, 3)`` or is empty.
    """
    a, b = _as_numpy("a", a), _as_numpy("b", b)
    if a.ndim != 2 or b.ndim != 2:
        raise ValueError(f"a and b must have shape (N, 3), got {a.shape} and {b.shape}")
    return _symmetric_hausdorff(a, b)


def hausdorff_batch(pred, target) -> np.ndarray:
    """:func:`hausdorff` of every frame of a sequence.

    Parameters
    ----------
    pred, target : np.ndarray or torch.Tensor
        Vertices, shape ``(T, V, 3)``.

    Returns
    -------
    np.ndarray
        Shape ``(T,)``.

    Raises
    ------
    ValueError
        On mismatched or unsupported shapes, or ``V == 0``.
    """
    pred, target = _check_pair(pred, target, (3,))
    return np.array([_symmetric_hausdorff(p, t) for p, t in zip(pred, target)])  # (T,)


def _sample_surface(verts: np.ndarray, faces: np.ndarray, n: int, rng) -> np.ndarray:
    """``n`` points drawn uniformly by area on the triangles, shape ``(n, 3)``."""
    tri = verts[faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    if n == 0 or area.sum() <= 0:
        return np.empty((0, 3))
    pick = rng.choice(len(faces), size=n, p=area / area.sum())  # (n,)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1  # reflect into the triangle, keeping the density uniform
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]  # (n, 3, 3)
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def surface_hausdorff(verts_a, faces_a, verts_b, faces_b, n_samples=20000, seed=0) -> float:
    """Hausdorff distance between two surfaces, approximated by sampling.

    Each surface is represented by its vertices plus ``n_samples`` points drawn uniformly
    by area on its triangles; the result is the symmetric :func:`hausdorff` of those sets.
    Unlike the vertex version it does not depend on where the vertices happen to lie,
    so it can compare meshes of different resolution.  It is an estimate that tends
    to the true surface distance from below as ``n_samples`` grows.

    Parameters
    ----------
    verts_a : np.ndarray or torch.Tensor
        Vertices of the first mesh, shape ``(Va, 3)``.
    faces_a : np.ndarray or torch.Tensor
        Its triangles, shape ``(Fa, 3)``.
    verts_b : np.ndarray or torch.Tensor
        Vertices of the second mesh, shape ``(Vb, 3)``.
    faces_b : np.ndarray or torch.Tensor
        Its triangles, shape ``(Fb, 3)``.
    n_samples : int, default 20000
        Surface points per mesh.
    seed : int, default 0
        Seed of the sampler; the same seed gives the same result.

    Returns
    -------
    float
        Distance in the inputs' units.

    Raises
    ------
    ValueError
        On badly shaped vertices or faces, or a face index outside the vertex range.
    """
    rng = np.random.default_rng(seed)
    sets = []
    for name, verts, faces in (("a", verts_a, faces_a), ("b", verts_b, faces_b)):
        verts = _as_numpy(f"verts_{name}", verts)
        faces = np.asarray(faces.cpu() if torch.is_tensor(faces) else faces)
        if verts.ndim != 2:
            raise ValueError(f"verts_{name} must have shape (V, 3), got {verts.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"faces_{name} must be integer (F, 3), got {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
            raise ValueError(f"faces_{name} index vertices outside [0, {len(verts)})")
        sets.append(np.concatenate([verts, _sample_surface(verts, faces, n_samples, rng)]))
    return _symmetric_hausdorff(*sets)


def pmd(pred, target) -> float:
    """Point-wise mesh Euclidean distance (PMD) of Neural Pose Transfer.

    Each mesh (each frame) is first centred on its own bounding-box centre; PMD is then
    the mean over all vertices and coordinates of the squared difference, in square
    metres (papers print it times 1e-4).  Without the centring it equals ``rmse**2 / 3``.

    Parameters
    ----------
    pred, target : np.ndarray or torch.Tensor
        Vertices, shape ``(V, 3)`` or ``(T, V, 3)``; a sequence is averaged over frames.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        On mismatched or unsupported shapes, or ``V == 0``.
    """
    pred, target = _check_pair(pred, target, (2, 3))

    def centred(x: np.ndarray) -> np.ndarray:
        return x - 0.5 * (x.min(axis=-2, keepdims=True) + x.max(axis=-2, keepdims=True))

    return float(np.square(centred(pred) - centred(target)).mean())


def jitter(pred_seq, gt_seq) -> float:
    r"""Excess temporal jitter of a generated sequence over the ground truth's.

    .. math::

        \frac{1}{(T-2)V}\sum_{t=1}^{T-2}\sum_v \lVert p_{t+1,v} - 2p_{t,v} + p_{t-1,v}\rVert
        - \frac{1}{(T-2)V}\sum_{t=1}^{T-2}\sum_v \lVert g_{t+1,v} - 2g_{t,v} + g_{t-1,v}\rVert

    in metres per frame squared: the mean magnitude of the per-vertex second difference
    (acceleration) of the prediction minus that of the ground truth.  Positive means
    the output shakes more than the motion it should follow; 0 means as smooth.

    Parameters
    ----------
    pred_seq, gt_seq : np.ndarray or torch.Tensor
        Sequences, shape ``(T, V, 3)``, ``T >= 3``.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        On mismatched shapes or fewer than 3 frames.
    """
    pred, gt = _check_pair(pred_seq, gt_seq, (3,))
    if pred.shape[0] < 3:
        raise ValueError(f"jitter needs at least 3 frames, got {pred.shape[0]}")

    def mean_accel(x: np.ndarray) -> float:
        return float(np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1).mean())

    return mean_accel(pred) - mean_accel(gt)


@dataclasses.dataclass
class FrameMetrics:
    """The per-frame readout of the viewer.

    Attributes
    ----------
    rmse_m : float
        :func:`rmse`, metres.
    hausdorff_m : float
        :func:`hausdorff` of the vertex sets, metres.
    mean_mm : float
        Mean per-vertex error, millimetres.
    max_mm : float
        Largest per-vertex error, millimetres.
    """

    rmse_m: float
    hausdorff_m: float
    mean_mm: float
    max_mm: float


def frame_metrics(pred, target) -> FrameMetrics:
    """All :class:`FrameMetrics` of one frame.

    Parameters
    ----------
    pred, target : np.ndarray or torch.Tensor
        Vertices, shape ``(V, 3)``.

    Returns
    -------
    FrameMetrics

    Raises
    ------
    ValueError
        On mismatched or unsupported shapes, or ``V == 0``.
    """
    pred, target = _check_pair(pred, target, (2,))
    err = per_vertex_error(pred, target)  # (V,)
    return FrameMetrics(
        rmse_m=rmse(pred, target),
        hausdorff_m=_symmetric_hausdorff(pred, target),
        mean_mm=float(err.mean() * 1000.0),
        max_mm=float(err.max() * 1000.0),
    )
