"""Fitting anny to a foreign mesh without correspondence: the work of :mod:`sst_core.register`.

A coarse heading from the feet, then anny's build, bone rotations, heading, translation
and scale fitted by L-BFGS to a symmetric, normal-compatible ICP objective, then per-vertex
offsets refined under a graph-Laplacian smoothness term (:func:`refine`). Pure functions
and one small parameter holder (``_Fit``); :func:`sst_core.register.register_template`
drives them.
"""

from __future__ import annotations

import numpy as np
import roma
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch
from scipy.spatial import cKDTree

from sst_core.body import DEFAULT_TOPOLOGY, PHENOTYPE_KEYS, get_body
from sst_core.geometry import vertex_normals
from sst_core.solvers import lbfgs

FIT_BONES = (
    "root", "upperleg01.L", "lowerleg01.L", "foot.L", "upperleg01.R", "lowerleg01.R",
    "foot.R", "spine05", "spine03", "spine01", "clavicle.L", "upperarm01.L", "lowerarm01.L",
    "wrist.L", "clavicle.R", "upperarm01.R", "lowerarm01.R", "wrist.R", "neck01", "head",
) + tuple(
    # the fingers' first two joints: on SMPL's flat hands they take the hands from 12 to 8 mm
    f"finger{i}-{j}.{side}" for side in "LR" for i in range(1, 6) for j in (1, 2)
)  # fmt: skip
SAMPLES = 20000  # points sampled on the foreign surface for the fit
FIT_EVERY = 3  # anny's vertices in the fit's data term: every third one
NORMAL_COS = 0.5  # pairs whose normals are further apart than 60 degrees are left out
RIGID_ROUNDS, FIT_ROUNDS, ITERATIONS = 6, 14, 15
REACH_M = (0.3, 0.1)  # the distance a pair may span, first round to last (a belly can be far)
ROTATION_PRIOR = 1e-2  # mm^2 per rad^2 of bone rotation: keeps unseen bones at rest
SCALE_PRIOR = 1e3  # mm^2 per (log scale)^2: the phenotype's height explains height first
SMOOTHNESS = (30.0, 10.0, 3.0, 1.0, 0.3, 0.1)  # Laplacian weight of each refinement round

def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> tuple:
    """``n`` points uniformly on the surface and their face normals, ``(n, 3)`` each."""
    tri = vertices[faces]  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3)
    area = np.linalg.norm(cross, axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.stack([1 - u - v, u, v], 1)  # (n, 3)
    points = np.einsum("nk,nkd->nd", bary, tri[face])
    return points, cross[face] / np.maximum(area[face], 1e-300)[:, None]


def _normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v = torch.as_tensor(vertices, dtype=torch.float64)[None]
    return vertex_normals(v, torch.as_tensor(faces, dtype=torch.int64))[0].numpy()  # (V, 3)


def _rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one]).reshape(3, 3)


def feet_forward(vertices: np.ndarray) -> np.ndarray:
    """Where a standing body's feet reach out from its shins, horizontally, ``(2,)`` metres.

    Toes point forward: the mean of the lowest 4 % of the body's height lies in front of
    the mean of the shins (10 to 20 %): anny's is ``(0, -0.10)``, facing -Y.
    """
    z = vertices[:, 2] - vertices[:, 2].min()
    height = z.max()
    feet = vertices[z < 0.04 * height, :2]
    shins = vertices[(z > 0.1 * height) & (z < 0.2 * height), :2]
    if not len(feet) or not len(shins):
        return np.zeros(2)
    return feet.mean(0) - shins.mean(0)


def heading_candidates(vertices: np.ndarray) -> list:
    """Rotations about Z (radians) that may turn the foreign body to face -Y as anny does.

    The horizontal principal axis of a standing body is its left-right axis (shoulders,
    spread arms). Of the two ways to face along it, the one the feet point to
    (:func:`feet_forward`) is taken when they point clearly (more than 3 % of the height
    forward); otherwise both are returned and the fit decides.
    """
    xy = vertices[:, :2] - vertices[:, :2].mean(0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    major = vecs[:, -1]  # left-right
    base = -np.arctan2(major[1], major[0])  # turns it onto +X
    candidates = [float(base), float(base + np.pi)]
    feet = feet_forward(vertices)
    height = np.ptp(vertices[:, 2])
    facing = []
    for angle in candidates:
        c, s = np.cos(angle), np.sin(angle)
        facing.append(-(s * feet[0] + c * feet[1]))  # how far forward (-Y) once turned
    if max(facing) > 0.03 * height:
        return [candidates[int(np.argmax(facing))]]
    return candidates


class _Fit:
    """anny posed, built, turned, moved and scaled: differentiable parameters and forward."""

    def __init__(self, heading: float, offset: np.ndarray, scale: float):
        body = get_body(DEFAULT_TOPOLOGY)
        self.body, self.model = body, body.model
        self.faces = body.faces.astype(np.int64)
        self.bones = torch.tensor([body.bone_labels.index(b) for b in FIT_BONES])
        self.phenotype = torch.zeros(1, len(PHENOTYPE_KEYS), requires_grad=True)  # logits
        self.rotvecs = torch.zeros(len(FIT_BONES), 3, requires_grad=True)
        self.heading = torch.tensor(heading, dtype=torch.float32, requires_grad=True)
        self.offset = torch.tensor(offset, dtype=torch.float32, requires_grad=True)
        self.log_scale = torch.tensor(np.log(scale), dtype=torch.float32, requires_grad=True)
        self._posed = None  # anny's own vertices, kept while only the similarity is fitted

    def anny_vertices(self) -> torch.Tensor:
        """Anny's vertices for the current build and pose, its own frame, ``(A, 3)``."""
        n = self.body.n_bones
        rotations = (
            torch.eye(3)
            .repeat(n, 1, 1)
            .index_copy(0, self.bones, roma.rotvec_to_rotmat(self.rotvecs))
        )
        delta = torch.eye(4).repeat(1, n, 1, 1)
        delta = torch.cat(
            [torch.cat([rotations[None], delta[..., :3, 3:]], -1), delta[..., 3:, :]], -2
        )
        phenotype = torch.sigmoid(self.phenotype)
        out = self.model(
            pose_parameters=delta,
            phenotype_kwargs={k: phenotype[:, i] for i, k in enumerate(PHENOTYPE_KEYS)},
        )
        return out["vertices"][0].float()  # (A, 3)

    def world(self, anny: torch.Tensor) -> torch.Tensor:
        """Anny's vertices ``(A, 3)`` in the foreign mesh's frame."""
        return torch.exp(self.log_scale) * anny @ _rot_z(self.heading).T + self.offset

    def vertices(self, posed: bool = True) -> torch.Tensor:
        """The fitted mesh in the foreign frame, ``(A, 3)``.

        ``posed=False`` keeps anny's build and pose as last computed (while only the
        similarity is fitted).
        """
        if posed or self._posed is None:
            self._posed = self.anny_vertices()
        return self.world(self._posed)

    def prior(self) -> torch.Tensor:
        return ROTATION_PRIOR * self.rotvecs[1:].pow(2).sum() + SCALE_PRIOR * self.log_scale.pow(2)


def _lbfgs(params, loss_fn, iterations: int) -> None:
    """:func:`sst_core.solvers.lbfgs` with torch's tolerances and a history of 20."""
    lbfgs(params, loss_fn, iterations, 20, tolerance_grad=1e-7, tolerance_change=1e-9)


def _pairs(
    x: np.ndarray, x_normals: np.ndarray, tree: cKDTree, target_normals: np.ndarray, reach: float
) -> tuple:
    """Nearest target of each of ``x`` ``(N, 3)`` and which pairs are kept: ``(N,)``, ``(N,)``."""
    d, j = tree.query(x)
    keep = (d < reach) & (np.einsum("nd,nd->n", x_normals, target_normals[j]) > NORMAL_COS)
    return j, keep


def _icp_loss(fit: _Fit, rows, samples, sample_normals, reach: float, posed: bool):
    """The symmetric ICP loss for the current pairs, as a closure for L-BFGS (mm^2)."""
    with torch.no_grad():
        x = fit.vertices(posed=True).double().numpy()
    normals = _normals(x, fit.faces)
    tree_f = cKDTree(samples)
    j, keep_f = _pairs(x[rows], normals[rows], tree_f, sample_normals, reach)
    k, keep_b = _pairs(samples, sample_normals, cKDTree(x), normals, reach)
    rows_f = torch.as_tensor(rows[keep_f])
    target_f = torch.as_tensor(samples[j[keep_f]], dtype=torch.float32)  # (P, 3)
    normal_f = torch.as_tensor(sample_normals[j[keep_f]], dtype=torch.float32)
    rows_b = torch.as_tensor(k[keep_b])
    target_b = torch.as_tensor(samples[keep_b], dtype=torch.float32)  # (Q, 3)

    def loss():
        x = fit.vertices(posed=posed)
        diff = x[rows_f] - target_f
        forward = (diff * normal_f).sum(-1).pow(2) + 0.1 * diff.pow(2).sum(-1)
        backward = (x[rows_b] - target_b).pow(2).sum(-1)
        return 1e6 * (forward.mean() + backward.mean()) + fit.prior()

    return loss


def _fit_anny(samples, sample_normals, heading, scale, rounds: tuple) -> tuple:
    """Fit anny from one heading; returns the fit and its final ICP loss (mm^2).

    It starts with its feet on the foreign mesh's lowest point and its box centred on the
    foreign box.
    """
    fit = _Fit(heading, np.zeros(3), scale)
    with torch.no_grad():
        x = fit.vertices().numpy()
        low, high = samples.min(0), samples.max(0)
        start = np.r_[(low[:2] + high[:2] - x.min(0)[:2] - x.max(0)[:2]) / 2, low[2] - x.min(0)[2]]
        fit.offset.copy_(torch.as_tensor(start, dtype=torch.float32))
    rows = np.arange(0, len(fit.body.model.template_vertices), FIT_EVERY)
    similarity = [fit.heading, fit.offset, fit.log_scale]
    everything = similarity + [fit.phenotype, fit.rotvecs]
    total = rounds[0] + rounds[1]
    reaches = np.geomspace(REACH_M[0], REACH_M[1], total)
    value = np.inf
    for r in range(total):
        rigid = r < rounds[0]
        if rigid and fit._posed is None:
            with torch.no_grad():
                fit._posed = fit.anny_vertices()
        loss = _icp_loss(fit, rows, samples, sample_normals, reaches[r], posed=not rigid)
        _lbfgs(similarity if rigid else everything, loss, ITERATIONS)
        with torch.no_grad():
            value = float(loss())
    return fit, value


def _laplacian(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """Uniform graph Laplacian ``I - D^-1 A`` of a mesh, ``(n, n)``."""
    i = faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    j = faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adjacency = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    adjacency.data[:] = 1.0
    degree = np.asarray(adjacency.sum(1)).ravel()
    return (sp.identity(n) - sp.diags(1.0 / np.maximum(degree, 1)) @ adjacency).tocsr()


def refine(
    x0: np.ndarray, faces: np.ndarray, samples, sample_normals, smoothness=SMOOTHNESS
) -> np.ndarray:
    """Non-rigid refinement of a fitted mesh onto a surface given by samples and normals.

    Each round pairs every vertex with its nearest sample (target: the foot of the vertex
    on the sample's tangent plane) and every sample with its nearest vertex, keeps the
    normal-compatible pairs, and solves
    ``min sum w |x - target|^2 + lambda |L (x - x0)|^2 + 1e-4 |x - x0|^2``,
    one sparse solve per round.

    Parameters
    ----------
    x0 : np.ndarray
        The fitted mesh, ``(A, 3)``.
    faces : np.ndarray
        Its triangles ``(F, 3)``.
    samples, sample_normals : np.ndarray
        The target surface, ``(S, 3)`` each.
    smoothness : sequence of float
        ``lambda`` of each round.

    Returns
    -------
    np.ndarray
        The refined vertices, ``(A, 3)``.
    """
    n = len(x0)
    lap = _laplacian(faces, n)
    smooth = (lap.T @ lap).tocsc()
    x = x0.copy()
    tree_s = cKDTree(samples)
    for lam in smoothness:
        normals = _normals(x, faces)
        reach = 0.1
        j, keep_f = _pairs(x, normals, tree_s, sample_normals, reach)
        step = np.einsum("nd,nd->n", samples[j] - x, sample_normals[j])
        target_f = x + step[:, None] * sample_normals[j]  # (A, 3): feet on the tangent planes
        k, keep_b = _pairs(samples, sample_normals, cKDTree(x), normals, reach)
        w_f = keep_f.astype(float)
        # each sample pulls its vertex with weight (vertices / samples): both terms weigh alike
        w_b = np.bincount(k[keep_b], minlength=n) * (n / len(samples))
        pull_b = np.zeros((n, 3))
        for d in range(3):
            pull_b[:, d] = np.bincount(k[keep_b], weights=samples[keep_b, d], minlength=n)
        pull_b *= n / len(samples)
        diag = sp.diags(w_f + w_b + 1e-4)
        system = (diag + lam * smooth).tocsc()
        rhs = w_f[:, None] * target_f + pull_b + 1e-4 * x0 + lam * (smooth @ x0)
        x = spla.splu(system).solve(rhs)
    return x
