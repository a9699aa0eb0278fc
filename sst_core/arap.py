r"""A training-free baseline: an as-rigid-as-possible (ARAP) fit of the identity to the pose.

The identity mesh ``P`` and the posed source ``S`` are in correspondence, so the source's
pose can be read per vertex: the rotation of each 1-ring from the identity to the source.
The fit finds vertices ``X`` that keep the identity's local shape (its edge vectors, each
turned by one rotation per vertex) while sitting where the source is:

.. math::

    E(X, R) = \sum_i \sum_{j \in N(i)} w_{ij}
              \lVert (x_i - x_j) - R_i (p_i - p_j) \rVert^2
              + \lambda \sum_i \lVert x_i - s_i \rVert^2

with cotangent weights ``w_ij`` of the identity mesh (clamped to be positive) and the sum
over both directions of every edge (Sorkine & Alexa 2007). It alternates

- a **local step**: each ``R_i`` is the rotation that best maps the identity's 1-ring
  onto the current one (Kabsch: SVD of a 3x3 weighted covariance, with the reflection
  fix), batched over vertices and frames;
- a **global step**: with the rotations fixed, ``E`` is quadratic in ``X`` and its normal
  equations are ``(D^T W D + lambda I) X = D^T W r + lambda S``. The matrix depends on
  the identity only, so it is factorised once per identity and reused for every
  iteration and every frame.

The rotations start from the source (the local step with ``X = S``), so the first global
step is already a deformation transfer: the identity's edges turned by the source's
1-ring rotations, integrated in the least-squares sense. Each step minimises ``E`` over
its own variables exactly, so ``E`` never increases; the fit stops when one iteration
lowers it by less than ``tol`` (relative) or after ``max_iter`` global steps.

Lowering ``E`` is not the same as approaching the ground truth: the later iterations
re-fit the rotations to ``X`` itself, and with a weak pull they drift from the source's
pose toward whatever is most rigid. On the corpus the error is lowest after 2-3 global
steps and grows steadily after that (at 20 steps it is 1.7x the 3-step error), so
``max_iter`` defaults to 3.

**Placement.** The pull term anchors the fit where the source is. With one ``lambda``
for every vertex the centroid of ``X`` equals the source's exactly: the rows of the
normal equations sum to ``lambda * sum(x - s) = 0`` because the edge terms cancel in
pairs (``placement="centroid"``). A body of another build has its centroid at another
height, though, while it stands on the same floor, so by default
(``placement="floor"``) the fit is then moved along Z (up) so that its lowest vertex is
as high as the source's lowest vertex; across the floor it keeps the source's centroid.

**Choosing lambda.** For a deviation that varies over a length ``l`` along the surface,
the edge term stiffens like ``2 * A / l**2`` per vertex (``A`` the mean area per vertex:
a cotangent Laplacian integrates the Laplace operator over a vertex's area), the pull
like ``lambda``. So ``lambda = 2 * A / pull_length**2``: shape differences over lengths
shorter than ``pull_length`` follow the identity, longer ones the source's position. The
same ``pull_length`` in metres means the same fit at any mesh resolution. The default,
3 m (longer than a body: the pull only anchors the fit, the shape is all the
identity's), was picked on the corpus with 0.3, 1, 3 and 10 m (``bench/bench_arap.py``,
``bench/results/bench_arap.txt``); 10 m gives the same error within 3%, 1 m 1.6x it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from sst_core.geometry import mesh_edges

PULL_LENGTH = 3.0  # metres; chosen on val_unseen_identity, see the module docstring
MAX_ITER = 3  # global steps; more lower E but raise the error (module docstring)
PLACEMENTS = ("floor", "centroid")
MIN_WEIGHT = 1e-3  # floor of the cotangent weights (obtuse angles make them negative)


def cotangent_weights(vertices: np.ndarray, faces: np.ndarray, min_weight: float = MIN_WEIGHT):
    """Cotangent weight of every edge, ``w_ij = (cot a_ij + cot b_ij) / 2``, clamped.

    ``a_ij`` and ``b_ij`` are the angles opposite the edge in its one or two triangles.

    Parameters
    ----------
    vertices : np.ndarray
        ``(V, 3)``.
    faces : np.ndarray
        ``(F, 3)`` integer triangles.
    min_weight : float
        Weights below this (obtuse or degenerate triangles) are raised to it, so that the
        energy stays a sum of squares.

    Returns
    -------
    edges : np.ndarray
        ``(E, 2)`` int64, as :func:`sst_core.geometry.mesh_edges` (``i < j``, sorted).
    weights : np.ndarray
        ``(E,)`` float64, each ``>= min_weight``.
    """
    verts = np.asarray(vertices, dtype=np.float64)  # (V, 3)
    faces = np.asarray(faces, dtype=np.int64)  # (F, 3)
    edges = mesh_edges(faces).numpy()  # (E, 2)
    n = len(verts)
    keys = edges[:, 0] * n + edges[:, 1]  # (E,), sorted because the rows are
    weights = np.zeros(len(edges))
    for k in range(3):  # the angle at corner k is opposite the edge (k+1, k+2)
        o, a, b = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]  # (F,)
        u, v = verts[a] - verts[o], verts[b] - verts[o]  # (F, 3)
        cross = np.linalg.norm(np.cross(u, v), axis=1)  # (F,)
        norms = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)  # (F,)
        cot = (u * v).sum(axis=1) / np.maximum(cross, 1e-12 * norms + 1e-300)  # (F,)
        face_keys = np.minimum(a, b) * n + np.maximum(a, b)  # (F,)
        np.add.at(weights, np.searchsorted(keys, face_keys), 0.5 * cot)
    return edges, np.maximum(weights, min_weight)


def best_rotations(covariance: np.ndarray) -> np.ndarray:
    """Rotations ``R`` maximising ``trace(R @ C)`` for each covariance ``C``.

    For ``C = sum_j w_j e_j d_j^T`` this is the rotation minimising
    ``sum_j w_j |d_j - R e_j|^2`` (Kabsch): with ``C = U S V^T``, ``R = V U^T``, and when
    that is a reflection the column of ``U`` with the smallest singular value is negated.

    Where ``det C`` is clearly positive (nearly every 1-ring of a mesh) ``R`` is the
    orthogonal polar factor of ``C^T``, found by Newton's iteration
    (:func:`_polar_newton`), 2.6 times faster than numpy's batched SVD of 3x3
    matrices on a rotation transfer's covariances and equal to it to 1e-13
    (``bench/bench_rotations.py``); the rest (reflections, flat or degenerate
    covariances, any that has not converged) take the SVD.

    Parameters
    ----------
    covariance : np.ndarray
        ``(..., 3, 3)``.

    Returns
    -------
    np.ndarray
        ``(..., 3, 3)`` proper rotations.
    """
    flat = np.asarray(covariance, dtype=np.float64).reshape(-1, 3, 3)
    out, done = _polar_newton(flat)
    rest = np.flatnonzero(~done)
    if len(rest):
        out[rest] = _svd_rotations(flat[rest])
    return out.reshape(np.shape(covariance))


def _svd_rotations(covariance: np.ndarray) -> np.ndarray:
    """:func:`best_rotations` by SVD, for any ``(N, 3, 3)``."""
    u, _, vt = np.linalg.svd(covariance)  # (..., 3, 3) each, singular values descending
    sign = np.sign(np.linalg.det(vt) * np.linalg.det(u))  # (...,)
    sign[sign == 0] = 1.0
    u[..., :, 2] *= sign[..., None]
    return np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)  # (..., 3, 3)


POLAR_MIN_DET = 1e-6  # det of C / max |C_ij|^3 below which the SVD is used
POLAR_TOLERANCE, POLAR_MAX_ITER = 1e-13, 20


def _polar_newton(covariance: np.ndarray) -> tuple:
    """Orthogonal polar factors of ``C^T`` by Newton's iteration, ``(N, 3, 3)``.

    ``X <- (g X + X^-T / g) / 2`` with the determinant scaling ``g = |det X|^(-1/3)``,
    on the nine entries as separate arrays (numpy is several times faster on those than
    on strided ``(N, 3, 3)`` slices); ``X^-T`` is the cofactor matrix over ``det X``.
    It converges quadratically where ``det C > 0``, to the rotation the SVD gives.

    Returns
    -------
    tuple
        ``(rotations (N, 3, 3), done (N,) bool)``: rows not done (``det C`` at most
        :data:`POLAR_MIN_DET` of its scale, or not converged) hold no rotation.
    """
    n = len(covariance)
    scale = np.abs(covariance).reshape(n, 9).max(axis=1)
    scale[scale == 0] = 1.0
    x = [[covariance[:, j, i] / scale for j in range(3)] for i in range(3)]  # x = C^T
    det = _det3(x)
    done = det > POLAR_MIN_DET
    det = np.where(done, det, 1.0)
    for _ in range(POLAR_MAX_ITER):
        g = det ** (-1.0 / 3.0)
        a, b = 0.5 * g, 0.5 / (g * det)
        cof = _cofactors(x)
        new = [[a * x[i][j] + b * cof[i][j] for j in range(3)] for i in range(3)]
        step = np.max([np.abs(new[i][j] - x[i][j]) for i in range(3) for j in range(3)], axis=0)
        x, det = new, np.where(done, _det3(new), 1.0)
        if not (step[done] > POLAR_TOLERANCE).any():
            break
    done &= step <= POLAR_TOLERANCE
    out = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(3):
            out[:, i, j] = x[i][j]
    return out, done


def _det3(x: list) -> np.ndarray:
    """Determinants of 3x3 matrices given as nested lists of entry arrays."""
    return (
        x[0][0] * (x[1][1] * x[2][2] - x[1][2] * x[2][1])
        - x[0][1] * (x[1][0] * x[2][2] - x[1][2] * x[2][0])
        + x[0][2] * (x[1][0] * x[2][1] - x[1][1] * x[2][0])
    )


def _cofactors(x: list) -> list:
    """Cofactor matrices (``det X * X^-T``) of 3x3 matrices given as entry arrays."""
    return [
        [
            x[(i + 1) % 3][(j + 1) % 3] * x[(i + 2) % 3][(j + 2) % 3]
            - x[(i + 1) % 3][(j + 2) % 3] * x[(i + 2) % 3][(j + 1) % 3]
            for j in range(3)
        ]
        for i in range(3)
    ]


@dataclasses.dataclass
class ArapResult:
    """What :meth:`ArapFit.fit` found.

    Attributes
    ----------
    verts : np.ndarray
        The fitted vertices, ``(T, V, 3)`` float64, placed (:class:`ArapFit`).
    energy : np.ndarray
        ``E`` after each global step, ``(T, max_iter)``, before placement; NaN after a
        frame stopped.
    iterations : np.ndarray
        Global steps taken per frame, ``(T,)``.
    """

    verts: np.ndarray  # (T, V, 3)
    energy: np.ndarray  # (T, n_steps)
    iterations: np.ndarray  # (T,)


class ArapFit:
    """The ARAP fit of one identity, factorised once, for any number of posed frames.

    Parameters
    ----------
    identity : np.ndarray
        The identity's vertices ``(V, 3)``, metres.
    faces : np.ndarray
        ``(F, 3)`` triangles shared by the identity and the frames.
    pull_length : float
        Metres; sets ``lambda = 2 * A / pull_length**2`` (module docstring).
    max_iter : int
        Most global steps per frame.
    tol : float
        Stop a frame when an iteration lowers its energy by less than this fraction.
    placement : {"floor", "centroid"}
        Where the fit goes (module docstring): the source's centroid, or that across the
        floor and the source's lowest height along Z.

    Examples
    --------
    >>> fit = ArapFit(identity, faces)             # doctest: +SKIP
    >>> fit.fit(poses).verts.shape                 # doctest: +SKIP
    (16, 12272, 3)
    """

    def __init__(
        self, identity, faces, pull_length: float = PULL_LENGTH, max_iter: int = MAX_ITER,
        tol: float = 1e-3, placement: str = "floor",
    ):  # fmt: skip
        if placement not in PLACEMENTS:
            raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")
        if pull_length <= 0 or max_iter < 1 or tol < 0:
            raise ValueError(
                f"need pull_length > 0, max_iter >= 1, tol >= 0; got {pull_length}, "
                f"{max_iter}, {tol}"
            )
        p = np.asarray(identity, dtype=np.float64)  # (V, 3)
        faces = np.asarray(faces, dtype=np.int64)  # (F, 3)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"identity must be (V, 3), got {p.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(p)):
            raise ValueError(f"faces index vertices outside [0, {len(p)})")
        self.identity, self.max_iter, self.tol, self.placement = p, max_iter, tol, placement
        n = len(p)
        edges, w = cotangent_weights(p, faces)  # (E, 2), (E,)
        # every edge in both directions: half-edge h runs from src[h] to dst[h]
        self.src = np.concatenate([edges[:, 0], edges[:, 1]])  # (H,)
        dst = np.concatenate([edges[:, 1], edges[:, 0]])  # (H,)
        self.w = np.concatenate([w, w])  # (H,)
        self.e = p[self.src] - p[dst]  # (H, 3) identity edge vectors p_i - p_j
        rows = np.arange(len(self.src))
        signs = np.r_[np.ones(len(rows)), -np.ones(len(rows))]  # (2H,)
        self.d = sp.csr_matrix(  # (H, V): (D x)_h = x_src - x_dst
            (signs, (np.r_[rows, rows], np.r_[self.src, dst])), shape=(len(rows), n)
        )
        # W_a[i, j] = w_ij e_ij[a] and c_i = sum_j w_ij e_ij: the covariance of vertex i
        # is S_i[a, :] = c_i[a] x_i - sum_j W_a[i, j] x_j
        we = self.w[:, None] * self.e  # (H, 3)
        w_a = [sp.csr_matrix((we[:, a], (self.src, dst)), shape=(n, n)) for a in range(3)]
        self.c = np.zeros((n, 3))  # (V, 3)
        np.add.at(self.c, self.src, we)
        self.cov_op = sp.vstack([sp.diags(self.c[:, a]) - w_a[a] for a in range(3)]).tocsr()
        self.rhs_op = sp.hstack(w_a).tocsr()  # (V, 3V)
        area = (
            0.5
            * np.linalg.norm(
                np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]]), axis=1
            ).sum()
        )
        self.lam = 2.0 * area / n / pull_length**2
        system = (self.d.T @ sp.diags(self.w) @ self.d + self.lam * sp.identity(n)).tocsc()
        # the one factorisation per identity; the symmetric ordering suits an SPD matrix
        self.solve = spla.splu(system, permc_spec="MMD_AT_PLUS_A").solve

    @property
    def n_vertices(self) -> int:
        """Vertices per mesh."""
        return len(self.identity)

    def _check(self, poses) -> np.ndarray:
        s = np.asarray(poses, dtype=np.float64)
        if s.ndim != 3 or s.shape[2] != 3:
            raise ValueError(f"poses must be (T, V, 3), got {s.shape}")
        if s.shape[1] != self.n_vertices:
            raise ValueError(
                f"poses have {s.shape[1]:,} vertices, the identity {self.n_vertices:,}"
            )
        return s

    def rotations(self, x: np.ndarray) -> np.ndarray:
        """Local step: per-vertex rotations ``(T, V, 3, 3)`` fitting ``x (T, V, 3)``."""
        t, n, _ = x.shape
        flat = self.cov_op @ x.transpose(1, 0, 2).reshape(n, 3 * t)  # (3V, 3T)
        cov = flat.reshape(3, n, t, 3).transpose(2, 1, 0, 3)  # (T, V, 3, 3): S_i[a, b]
        return best_rotations(cov)

    def positions(self, rotations: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Global step: the vertices ``(T, V, 3)`` minimising ``E`` for fixed rotations."""
        t, n = s.shape[:2]
        # D^T W r at vertex i is sum_j w_ij (R_i + R_j) e_ij
        own = np.einsum("tvab,vb->tva", rotations, self.c)  # (T, V, 3): R_i c_i
        cols = rotations.transpose(3, 1, 0, 2).reshape(3 * n, 3 * t)  # (3V, 3T): column b of R_j
        rhs = own.transpose(1, 0, 2).reshape(n, 3 * t) + self.rhs_op @ cols  # (V, 3T)
        rhs += self.lam * s.transpose(1, 0, 2).reshape(n, 3 * t)
        return self.solve(rhs).reshape(n, t, 3).transpose(1, 0, 2)  # (T, V, 3)

    def energy(self, x: np.ndarray, rotations: np.ndarray, s: np.ndarray) -> np.ndarray:
        """``E(X, R)`` per frame, ``(T,)``."""
        t, n = x.shape[:2]
        d = (self.d @ x.transpose(1, 0, 2).reshape(n, 3 * t)).reshape(-1, t, 3)  # (H, T, 3)
        r = sum(rotations[..., b][:, self.src] * self.e[None, :, None, b] for b in range(3))
        edge = np.einsum("h,htk->t", self.w, np.square(d - r.transpose(1, 0, 2)))  # (T,)
        return edge + self.lam * np.square(x - s).sum(axis=(1, 2))

    def fit(self, poses) -> ArapResult:
        """Fit the identity to posed frames ``(T, V, 3)`` (metres, in correspondence).

        Raises
        ------
        ValueError
            If the frames are not ``(T, V, 3)`` with the identity's vertex count.
        """
        s = self._check(poses)  # (T, V, 3)
        x = s.copy()
        rot = self.rotations(s)  # (T, V, 3, 3), from the source's 1-rings
        energies = np.full((len(s), self.max_iter), np.nan)
        active = np.arange(len(s))  # frames still iterating
        steps = np.zeros(len(s), dtype=np.int64)
        for k in range(self.max_iter):
            x[active] = self.positions(rot, s[active])
            energy = self.energy(x[active], rot, s[active])  # (A,)
            energies[active, k] = energy
            steps[active] = k + 1
            if k:
                previous = energies[active, k - 1]
                keep = previous - energy > self.tol * previous
                active, rot = active[keep], rot[keep]
            if not len(active) or k + 1 == self.max_iter:
                break
            rot = self.rotations(x[active])
        if self.placement == "floor":
            x[..., 2] += (s[..., 2].min(axis=1) - x[..., 2].min(axis=1))[:, None]
        return ArapResult(x, energies, steps)


def arap_transfer(identity, poses, faces, **options) -> np.ndarray:
    """Give posed frames the identity's shape by an ARAP fit (:class:`ArapFit`).

    Parameters
    ----------
    identity : array-like
        ``(V, 3)`` metres.
    poses : array-like
        ``(T, V, 3)`` in correspondence with the identity.
    faces : array-like
        ``(F, 3)`` shared triangles.
    **options
        ``pull_length``, ``max_iter``, ``tol``, ``placement`` of :class:`ArapFit`.

    Returns
    -------
    np.ndarray
        ``(T, V, 3)`` float64.
    """
    return ArapFit(identity, faces, **options).fit(poses).verts


class ArapMethod:
    """ARAP as an evaluated method: world coordinates in and out, one fit cached per identity.

    Parameters
    ----------
    faces : array-like
        ``(F, 3)`` triangles of every mesh it will see.
    cache_size : int
        Identities kept factorised (the oldest is dropped first).
    **options
        ``pull_length``, ``max_iter``, ``tol``, ``placement`` of :class:`ArapFit`.
    """

    def __init__(self, faces, cache_size: int = 8, **options):
        self.faces = np.asarray(faces.cpu() if torch.is_tensor(faces) else faces, dtype=np.int64)
        self.cache_size, self.options = cache_size, options
        self._fits: dict = {}

    def fit_for(self, identity: np.ndarray) -> ArapFit:
        """The cached :class:`ArapFit` of ``identity (V, 3)``, built on first use."""
        key = (identity.shape, identity.dtype.str, identity.tobytes())
        if key not in self._fits:
            if len(self._fits) >= self.cache_size:
                self._fits.pop(next(iter(self._fits)))
            self._fits[key] = ArapFit(identity, self.faces, **self.options)
        return self._fits[key]

    def __call__(self, pose: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """``pose (B, V, 3)`` and ``identity (B, V, 3)`` tensors -> ``(B, V, 3)`` like ``pose``."""
        if pose.ndim != 3 or pose.shape != identity.shape:
            raise ValueError(
                f"pose and identity must both be (B, V, 3), got {tuple(pose.shape)} and "
                f"{tuple(identity.shape)}"
            )
        poses = pose.detach().cpu().numpy()  # (B, V, 3)
        identities = identity.detach().cpu().numpy()  # (B, V, 3)
        out = np.empty(poses.shape)
        groups: dict = {}  # frames of one identity fit together
        for b in range(len(poses)):
            groups.setdefault(identities[b].tobytes(), []).append(b)
        for rows in groups.values():
            out[rows] = self.fit_for(identities[rows[0]]).fit(poses[rows]).verts
        return torch.as_tensor(out, dtype=pose.dtype, device=pose.device)
