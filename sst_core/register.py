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
import torch

from sst_core.atomic import atomic_path
from sst_core.body import DEFAULT_TOPOLOGY, PHENOTYPE_KEYS, Identity, get_body
from sst_core.errors import InputError
from sst_core.geometry import sampling_weights
from sst_core.register_fit import (
    FIT_EVERY,
    FIT_ROUNDS,
    ITERATIONS,
    REACH_M,
    RIGID_ROUNDS,
    SAMPLES,
    _fit_anny,
    _icp_loss,
    _lbfgs,
    _normals,
    heading_candidates,
    refine,
    sample_surface,
)
from sst_core.surface import interpolate, local_frames, project_to_surface

FORMAT = 1  # version of the saved map; a cached map of another version is rebuilt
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

    def vertex_weights(self, vertices, faces) -> np.ndarray:
        """How many of anny's vertices each vertex of the template stands for, ``(V,)``.

        A mesh's vertex means (its centroid, its principal axis, the feet's third moment
        that tells its front, :mod:`sst_core.frames`) follow its sampling, and the
        network learnt anny's, which is dense at the head, hands and feet: the weights
        (:func:`sst_core.geometry.sampling_weights`, anny's reference body as the
        reference) make a weighted mean over the template close to the plain mean over
        anny's vertices of the same body. Normalised to a mean of 1.

        Parameters
        ----------
        vertices : np.ndarray
            One mesh of the template ``(V, 3)`` (the identity): its areas.
        faces : np.ndarray
            The template's triangles ``(F, 3)``.
        """
        from sst_core.topology import anny_topology_reference

        mesh = self._check(vertices, self.n_vertices, "vertex_weights")[0][0]
        reference = anny_topology_reference(self.topology)[1]
        return sampling_weights(
            mesh, faces, reference, self.anny_faces, self.from_face, self.from_bary
        )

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
