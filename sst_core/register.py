"""anny registered once to a user's template: a dense correspondence both ways, cached.

The shipped model is in its own distribution on anny's ``notoes`` topology (12,272
vertices), where it fits anny to de-pose and reads anny's references. A mesh of another
template (SMPL's 6,890 vertices, a scan's, a character's) is brought there and back:

1. **Coarse alignment.** Both meshes are Z up. The foreign mesh's horizontal principal
   axis is taken as its left-right axis; both headings along it are tried, and the one
   whose fit ends closer is kept. Scale starts from the height.
2. **anny's build and pose.** anny's phenotype, the rotations of its main bones and fingers
   (:data:`FIT_BONES`), a heading, a translation and a scale are fitted by L-BFGS to a
   symmetric, normal-compatible ICP objective: anny's vertices to the foreign surface
   (point to plane) and points sampled on the foreign surface to anny's vertices, pairs
   whose normals are more than 60 degrees apart or that are too far apart left out;
   the pairs are found again every round, the distance allowed shrinking.
3. **Non-rigid refinement.** Per-vertex offsets of anny's fitted mesh, smooth under a
   graph-Laplacian term, pulled onto the foreign surface by the same two terms; each
   round is one sparse linear solve, the smoothness relaxed from round to round.
4. **The maps.** Each registered anny vertex is projected onto the foreign surface (face
   and barycentric weights): :meth:`TemplateMap.to_anny` interpolates any frame of the
   template there. Each foreign vertex is projected onto the foreign mesh *so resampled*
   (anny face and weights), and its residual offset kept in a local frame of that surface:
   :meth:`TemplateMap.from_anny` reproduces the registration mesh exactly and follows any
   anny-topology frame. Both projections take only faces that face the query's way
   (:func:`sst_core.surface.project_to_surface`), so where two parts touch (heavy thighs)
   each point stays on its own side.

Where the foreign body has a part anny lacks or a deep fold (TOSCA's genitals, a heavy
belly over the groin, SMPL's mitten hands), anny's faces stretch over it, and a pose
that opens it moves the few foreign vertices carried there by centimetres
(``bench/bench_register.py``).

The map depends on the template (its faces and vertex count), not on the person: it is
built from one mesh, cached under :func:`cache_folder` by :func:`template_digest`, and
reused for every mesh of that template (:func:`template_map`). The registration mesh
should stand upright, in an A or T pose or near one; the frames it maps later can be in
any pose.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pathlib
import time
import zipfile

import numpy as np
import roma
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch
from scipy.spatial import cKDTree

from sst_core.atomic import atomic_path
from sst_core.body import DEFAULT_TOPOLOGY, PHENOTYPE_KEYS, Identity, get_body
from sst_core.errors import InputError
from sst_core.geometry import vertex_normals
from sst_core.surface import interpolate, local_frames, project_to_surface

FORMAT = 1  # version of the saved map; a cached map of another version is rebuilt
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
MIN_VERTICES = 100
# a registration whose mean distance either way is over this has not found the body
# (a registration mesh far from an A or T pose: SMPL demo mesh 2, a jump, ends at 89 mm)
WORST_MEAN_MM = 10.0


@dataclasses.dataclass
class TemplateMap:
    """A dense correspondence between a foreign template and anny's topology.

    Attributes
    ----------
    digest : str
        :func:`template_digest` of the foreign template.
    n_vertices : int
        Vertices of the foreign template, ``V``.
    topology : str
        anny's topology, ``notoes``: ``A`` = 12,272 vertices.
    anny_faces : np.ndarray
        anny's triangles, ``(F_a, 3)`` int64.
    to_face, to_bary : np.ndarray
        For each anny vertex, a point of the foreign surface: foreign face ``(A,)`` and
        barycentric weights ``(A, 3)``.
    from_face, from_bary, from_offset : np.ndarray
        For each foreign vertex, a point of the resampled surface: anny face ``(V,)``,
        weights ``(V, 3)`` and the offset from it to the vertex in that point's local
        frame (:func:`sst_core.surface.local_frames`), ``(V, 3)`` metres.
    phenotype : dict
        anny's fitted build.
    stats : dict
        How well it registered: surface distances in mm (``anny_to_foreign_mean_mm``,
        ``..._max_mm``, ``foreign_to_anny_mean_mm``, ``..._max_mm``), ``seconds``.
    """

    digest: str
    n_vertices: int
    topology: str
    anny_faces: np.ndarray  # (F_a, 3)
    to_face: np.ndarray  # (A,)
    to_bary: np.ndarray  # (A, 3)
    from_face: np.ndarray  # (V,)
    from_bary: np.ndarray  # (V, 3)
    from_offset: np.ndarray  # (V, 3)
    phenotype: dict
    stats: dict

    def _check(self, frames: np.ndarray, n: int, what: str) -> tuple:
        frames = np.asarray(frames)
        single = frames.ndim == 2
        frames = frames[None] if single else frames
        if frames.ndim != 3 or frames.shape[1:] != (n, 3):
            raise ValueError(f"{what}: expected (T, {n}, 3) or ({n}, 3), got {frames.shape}")
        return frames, single

    def to_anny(self, frames: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Resample frames of the foreign template onto anny's topology.

        Parameters
        ----------
        frames : np.ndarray
            ``(T, V, 3)`` (or one mesh ``(V, 3)``), in the registration's frame and units.
        faces : np.ndarray
            The template's triangles ``(F, 3)``: checked against :attr:`digest`.

        Returns
        -------
        np.ndarray
            ``(T, A, 3)`` (or ``(A, 3)``) float32.
        """
        if template_digest(faces, self.n_vertices) != self.digest:
            raise ValueError("these faces are not the template this map was registered to")
        frames, single = self._check(frames, self.n_vertices, "to_anny")
        out = interpolate(
            frames.astype(np.float64), np.asarray(faces, np.int64), self.to_face, self.to_bary
        )
        out = out.astype(np.float32)  # (T, A, 3)
        return out[0] if single else out

    def from_anny(self, frames_anny: np.ndarray) -> np.ndarray:
        """Map frames of anny's topology back onto the foreign template.

        Parameters
        ----------
        frames_anny : np.ndarray
            ``(T, A, 3)`` (or ``(A, 3)``).

        Returns
        -------
        np.ndarray
            ``(T, V, 3)`` (or ``(V, 3)``) float32: each foreign vertex at its point of the
            anny surface plus its offset, turned with the surface's local frame.
        """
        frames, single = self._check(frames_anny, len(self.to_face), "from_anny")
        frames = frames.astype(np.float64)
        base = interpolate(frames, self.anny_faces, self.from_face, self.from_bary)  # (T, V, 3)
        axes = local_frames(frames, self.anny_faces, self.from_face, self.from_bary)  # (T, V, 3, 3)
        out = (base + np.einsum("tvij,vj->tvi", axes, self.from_offset)).astype(np.float32)
        return out[0] if single else out

    def save(self, path) -> pathlib.Path:
        """Write the map to an ``.npz`` file atomically (an existing file is replaced)."""
        path = pathlib.Path(path)
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        arrays["phenotype"] = np.array([self.phenotype[k] for k in PHENOTYPE_KEYS])
        arrays["stats_keys"] = np.array(sorted(self.stats))
        arrays["stats_values"] = np.array([self.stats[k] for k in sorted(self.stats)], float)
        del arrays["stats"]
        arrays["format"] = np.array(FORMAT)
        with atomic_path(path, force=True) as part:
            np.savez(part, **arrays)
        return path

    @staticmethod
    def load(path) -> "TemplateMap":
        """Read a map written by :meth:`save`.

        Raises
        ------
        InputError
            The file cannot be read, or is not a map of this version.
        """
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile) as e:
            raise InputError(path, f"cannot be read as a template map ({e})") from None
        with data:
            if not hasattr(data, "files") or "format" not in data or int(data["format"]) != FORMAT:
                raise InputError(path, f"is not a template map of format {FORMAT}")
            keys = [str(k) for k in data["stats_keys"]]
            return TemplateMap(
                digest=str(data["digest"]),
                n_vertices=int(data["n_vertices"]),
                topology=str(data["topology"]),
                anny_faces=data["anny_faces"],
                to_face=data["to_face"],
                to_bary=data["to_bary"],
                from_face=data["from_face"],
                from_bary=data["from_bary"],
                from_offset=data["from_offset"],
                phenotype=dict(zip(PHENOTYPE_KEYS, data["phenotype"].tolist())),
                stats=dict(zip(keys, data["stats_values"].tolist())),
            )


# -- checks and cache ---------------------------------------------------------------------


def check_mesh(vertices, faces) -> tuple:
    """The template mesh as ``(V, 3)`` float64 and ``(F, 3)`` int64, or a one-line error.

    Raises
    ------
    InputError
        Wrong shapes, too few vertices, non-finite coordinates, face indices out of range,
        no area, or a mesh that does not look like a standing body of human size.
    """
    v, f = np.asarray(vertices), np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(None, f"template vertices must be (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise InputError(None, f"template faces must be (F, 3) integers, got {f.shape} {f.dtype}")
    if len(v) < MIN_VERTICES:
        raise InputError(
            None, f"a template of {len(v)} vertices; {MIN_VERTICES} or more are needed"
        )
    if not np.isfinite(v).all():
        raise InputError(None, "the template's vertices are not all finite")
    if f.size == 0 or f.min() < 0 or f.max() >= len(v):
        raise InputError(None, f"the template's faces index outside its {len(v)} vertices")
    v = v.astype(np.float64)
    tri = v[f]
    if np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() <= 0:
        raise InputError(None, "the template's faces have no area")
    extent = v.max(0) - v.min(0)
    if not 0.5 <= extent[2] <= 2.6 or extent[2] < 0.8 * extent[:2].min():
        raise InputError(
            None,
            f"the registration mesh is {extent[2]:.2f} m tall and {extent[0]:.2f} x "
            f"{extent[1]:.2f} m wide: expected a standing body in metres, Z up "
            "(convert Y-up meshes with sst_core.io.y_up_to_z_up)",
        )
    return v, f.astype(np.int64)


def template_digest(faces, n_vertices: int) -> str:
    """A name for a template: SHA-256 of its faces (as int64) and its vertex count."""
    h = hashlib.sha256(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    h.update(str(int(n_vertices)).encode())
    return h.hexdigest()[:24]


def cache_folder() -> pathlib.Path:
    """Where maps are cached: ``$SST_CACHE/templates``, else ``~/.cache/sst/templates``."""
    root = os.environ.get("SST_CACHE")
    return (pathlib.Path(root) if root else pathlib.Path.home() / ".cache" / "sst") / "templates"


def template_map(vertices, faces, cache: bool = True, **options) -> TemplateMap:
    """The template's map from the cache, or registered from ``vertices`` and cached.

    Parameters
    ----------
    vertices : np.ndarray
        One mesh of the template, ``(V, 3)``, Z up, metres (the identity, standing).
    faces : np.ndarray
        ``(F, 3)``.
    cache : bool
        Read and write :func:`cache_folder`.
    **options
        Passed to :func:`register_template`.
    """
    path = cache_folder() / f"{template_digest(faces, len(vertices))}.npz"
    if cache and path.exists():
        try:
            return TemplateMap.load(path)
        except (InputError, KeyError):
            pass  # an older or damaged map: register again and replace it
    result = register_template(vertices, faces, **options)
    if cache:
        result.save(path)
    return result


# -- the fit ----------------------------------------------------------------------------------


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
    optimiser = torch.optim.LBFGS(
        params, lr=1.0, max_iter=iterations, history_size=20, line_search_fn="strong_wolfe"
    )

    def closure():
        optimiser.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    optimiser.step(closure)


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


def register_template(
    vertices, faces, seed: int = 0, verbose: bool = False, debug=None
) -> TemplateMap:
    """Register anny's ``notoes`` body to one mesh of a foreign template; see the module.

    Parameters
    ----------
    vertices : np.ndarray
        ``(V, 3)``, Z up, metres: a standing body (A or T pose or near one).
    faces : np.ndarray
        ``(F, 3)``.
    seed : int
        Seeds the surface samples.
    verbose : bool
        Print each stage's time.
    debug : dict, optional
        Receives the intermediate meshes (``fitted``, ``registered``, ``(A, 3)``).

    Returns
    -------
    TemplateMap

    Raises
    ------
    InputError
        A mesh that cannot be registered (:func:`check_mesh`), or a registration that
        did not find the body (:func:`check_registration`).
    """
    start = time.perf_counter()
    v, f = check_mesh(vertices, faces)
    samples, sample_normals = sample_surface(v, f, SAMPLES, seed)
    body = get_body(DEFAULT_TOPOLOGY)
    anny_faces = body.faces.astype(np.int64)
    neutral = body.neutral_vertices([Identity("register", {})])[0].double().numpy()
    scale = (v[:, 2].max() - v[:, 2].min()) / (neutral[:, 2].max() - neutral[:, 2].min())
    # anny stands with its origin near the pelvis: centre it where the foreign mesh is
    best = None
    for heading in heading_candidates(v):
        fit, value = _fit_anny(samples, sample_normals, heading, scale, (RIGID_ROUNDS, 3))
        if verbose:
            print(f"register: heading {np.degrees(heading):.0f} deg, loss {value:.1f} mm^2")
        if best is None or value < best[1]:
            best = (fit, value)
    fit = best[0]
    rows = np.arange(0, len(neutral), FIT_EVERY)
    everything = [fit.heading, fit.offset, fit.log_scale, fit.phenotype, fit.rotvecs]
    reaches = np.geomspace(REACH_M[0] / 3, REACH_M[1], FIT_ROUNDS)
    for r in range(FIT_ROUNDS):
        _lbfgs(
            everything, _icp_loss(fit, rows, samples, sample_normals, reaches[r], True), ITERATIONS
        )
    with torch.no_grad():
        fitted = fit.vertices().double().numpy()
    if debug is not None:
        debug["fitted"] = fitted
    if verbose:
        print(f"register: anny fitted in {time.perf_counter() - start:.1f} s")
    registered = refine(fitted, anny_faces, samples, sample_normals)
    if debug is not None:
        debug["registered"] = registered
    if verbose:
        print(f"register: refined in {time.perf_counter() - start:.1f} s")
    result = build_map(registered, v, f, anny_faces)
    result.phenotype = dict(zip(PHENOTYPE_KEYS, torch.sigmoid(fit.phenotype)[0].tolist()))
    result.stats["seconds"] = time.perf_counter() - start
    check_registration(result.stats)
    return result


def check_registration(stats: dict) -> None:
    """Refuse a registration that has not found the body (:data:`WORST_MEAN_MM`).

    Raises
    ------
    InputError
        Naming the distances and what to do.
    """
    worst = max(stats["anny_to_foreign_mean_mm"], stats["foreign_to_anny_mean_mm"])
    if worst > WORST_MEAN_MM:
        raise InputError(
            None,
            f"anny did not register to this mesh (mean distance {worst:.0f} mm, over "
            f"{WORST_MEAN_MM:.0f}): register the template from a mesh of it standing in an "
            "A or T pose",
        )


def build_map(
    registered: np.ndarray, vertices: np.ndarray, faces: np.ndarray, anny_faces: np.ndarray
) -> TemplateMap:
    """The two maps from anny registered onto a foreign mesh.

    Parameters
    ----------
    registered : np.ndarray
        anny's vertices lying on the foreign surface, ``(A, 3)``.
    vertices, faces : np.ndarray
        The foreign mesh, ``(V, 3)`` and ``(F, 3)``.
    anny_faces : np.ndarray
        ``(F_a, 3)``.

    Returns
    -------
    TemplateMap
        With ``phenotype`` empty and ``stats`` holding the surface distances.
    """
    # where two parts of a body touch (heavy thighs, an arm on the chest) a point is near
    # both: the normals tell which side is its own
    to = project_to_surface(registered, vertices, faces, normals=_normals(registered, anny_faces))
    resampled = interpolate(vertices, faces, to.face, to.bary)  # (A, 3)
    back = project_to_surface(vertices, resampled, anny_faces, normals=_normals(vertices, faces))
    onto = project_to_surface(vertices, registered, anny_faces).distance  # the fit's quality
    axes = local_frames(resampled, anny_faces, back.face, back.bary)  # (V, 3, 3)
    offset = np.einsum("vji,vj->vi", axes, vertices - back.point)  # (V, 3) in local frames
    stats = {
        "anny_to_foreign_mean_mm": 1e3 * float(to.distance.mean()),
        "anny_to_foreign_max_mm": 1e3 * float(to.distance.max()),
        "foreign_to_anny_mean_mm": 1e3 * float(onto.mean()),
        "foreign_to_anny_max_mm": 1e3 * float(onto.max()),
        "offset_mean_mm": 1e3 * float(back.distance.mean()),
        "offset_max_mm": 1e3 * float(back.distance.max()),
    }
    return TemplateMap(
        digest=template_digest(faces, len(vertices)),
        n_vertices=len(vertices),
        topology=DEFAULT_TOPOLOGY,
        anny_faces=anny_faces,
        to_face=to.face,
        to_bary=to.bary,
        from_face=back.face,
        from_bary=back.bary,
        from_offset=offset,
        phenotype={},
        stats=stats,
    )
