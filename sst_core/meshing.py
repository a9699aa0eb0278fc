"""Other meshings of anny's body, with exact ground truth carried through barycentric coordinates.

A meshing here is a new triangulation of anny's ``notoes`` surface whose every vertex is
a point *on* that surface: a face of anny's mesh and three barycentric weights. Any anny
body in any pose, interpolated at those points (:func:`resample`), is that body on the new
meshing, so an identity, a pose and the ground truth all come across exactly, and a
transfer on the new meshing has an exact answer.

How one is made (:func:`make_meshing`), deterministic for a seed:

1. **subdivide** the neutral reference body once, splitting every edge at a random point
   (between 30 % and 70 % of its length) into four triangles per face;
2. **decimate** by half-edge collapses, shortest edge first (lengths jittered by the
   seed), each removing one vertex and leaving the other where it was, until
   ``n_vertices`` remain. A collapse is refused where it would change the topology (the
   link condition), turn a triangle over, leave a vertex of valence above
   :data:`MAX_VALENCE`, or touch the mesh's boundary.

Vertices never move, so each keeps the barycentric coordinates it got from step 1: an
anny vertex (one weight 1) or a point on an anny edge (two weights).

**One meshing is reserved for evaluation** (:data:`EVAL_MESHING`, the
``val_foreign_template`` check of ``sst-eval``, :data:`EVAL_SEED` at
:data:`EVAL_DENSITY`): meshings for training must use other seeds
(:func:`training_meshing` refuses the reserved one), so that check keeps measuring a
template training never saw.

Examples
--------
>>> m = eval_meshing()                                                 # doctest: +SKIP
>>> verts = resample(anny_verts, body.faces, m.face_index, m.weights)  # doctest: +SKIP
>>> anny_verts.shape, verts.shape                                      # doctest: +SKIP
(torch.Size([8, 12272, 3]), (8, 7363, 3))
"""

from __future__ import annotations

import dataclasses
import functools
import heapq
import math

import numpy as np

from sst_core.body import DEFAULT_TOPOLOGY, TOPOLOGIES, get_body

MAX_VALENCE = 12
MIN_COS = 0.2  # a collapse may turn a triangle's normal by at most ~78 degrees
SPLIT_RANGE = (0.3, 0.7)  # where along an edge the subdivision puts its new vertex
JITTER = 0.5  # edge lengths are multiplied by 1 + JITTER * U(0, 1) for the collapse order


@dataclasses.dataclass(frozen=True)
class MeshingSpec:
    """What a meshing is made from: a seed and a density.

    Attributes
    ----------
    seed : int
        Seeds the split points and the collapse order.
    density : float
        Vertices of the new meshing per vertex of ``topology``'s, in (0, 4).
    topology : str
        The anny topology whose surface is remeshed.
    """

    seed: int
    density: float
    topology: str = DEFAULT_TOPOLOGY

    @property
    def n_vertices(self) -> int:
        """Vertices wanted: ``density`` times the topology's."""
        return max(4, round(self.density * TOPOLOGIES[self.topology]))


EVAL_SEED = 30_0001  # reserved for evaluation: training meshings use any other seed
EVAL_DENSITY = 0.6  # 7,363 vertices on notoes' 12,272
EVAL_MESHING = MeshingSpec(EVAL_SEED, EVAL_DENSITY)


@dataclasses.dataclass(frozen=True)
class Meshing:
    """A meshing of anny's surface.

    Attributes
    ----------
    spec : MeshingSpec
    faces : np.ndarray
        ``(F', 3)`` int64 triangles of the new meshing.
    face_index : np.ndarray
        ``(W,)`` int64: the anny face each new vertex lies on.
    weights : np.ndarray
        ``(W, 3)`` float64 barycentric weights on that face's corners (rows sum to 1).
    """

    spec: MeshingSpec
    faces: np.ndarray  # (F', 3)
    face_index: np.ndarray  # (W,)
    weights: np.ndarray  # (W, 3)

    @property
    def n_vertices(self) -> int:
        """Vertices of the new meshing ``W``."""
        return len(self.face_index)

    def vertex_weights(self) -> np.ndarray:
        """How many of anny's vertices each vertex stands for, exactly, ``(W,)``, mean 1.

        :func:`sst_core.geometry.sampling_weights` on anny's reference body: what
        :meth:`sst_core.register.TemplateMap.vertex_weights` estimates for a template
        through a registration, here from the meshing's own barycentric coordinates
        (training's meshing batches read their canonical frames with it).
        """
        from sst_core.geometry import sampling_weights
        from sst_core.topology import anny_topology_reference

        body = get_body(self.spec.topology)
        reference = anny_topology_reference(self.spec.topology)[1]
        faces = np.asarray(body.faces, dtype=np.int64)
        mesh = resample(reference[None], faces, self.face_index, self.weights)[0]
        return sampling_weights(mesh, self.faces, reference, faces, self.face_index, self.weights)


def resample(vertices, source_faces, face_index, weights) -> np.ndarray:
    """Interpolate meshes at barycentric points: ``(..., V, 3)`` -> ``(..., W, 3)``.

    Parameters
    ----------
    vertices : array_like
        ``(..., V, 3)`` meshes of the source topology (numpy or torch).
    source_faces : array_like
        ``(F, 3)`` the source topology's triangles.
    face_index : array_like
        ``(W,)`` a source face per new vertex.
    weights : array_like
        ``(W, 3)`` barycentric weights on that face's corners.

    Returns
    -------
    np.ndarray
        ``(..., W, 3)``, the input's dtype.
    """
    v = np.asarray(vertices.detach().cpu() if hasattr(vertices, "detach") else vertices)
    corners = np.asarray(source_faces)[np.asarray(face_index)]  # (W, 3)
    w = np.asarray(weights, dtype=np.float64)  # (W, 3)
    out = sum(v[..., corners[:, k], :] * w[:, k, None] for k in range(3))  # (..., W, 3)
    return out.astype(v.dtype, copy=False)


def _subdivide(vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator) -> tuple:
    """Split every edge at a random point: 4 triangles per face, barycentrics per vertex."""
    n = len(vertices)
    pairs = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # (3F, 2)
    key = np.sort(pairs, axis=1)
    edges, inverse = np.unique(key, axis=0, return_inverse=True)  # (E, 2), (3F,)
    t = rng.uniform(*SPLIT_RANGE, size=len(edges))  # (E,) from edges[:, 0] to [:, 1]
    mid = n + inverse.reshape(3, -1).T  # (F, 3): new vertex of edges 01, 12, 20
    a, b, c = faces.T
    ab, bc, ca = mid.T
    new_faces = np.concatenate([
        np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
        np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1),
    ])  # fmt: skip
    points = vertices[edges[:, 0]] * (1 - t)[:, None] + vertices[edges[:, 1]] * t[:, None]
    # barycentrics: an anny vertex on a face it belongs to, an edge point on the first
    # face that has the edge
    face_of = np.empty(n + len(edges), np.int64)
    weights = np.zeros((n + len(edges), 3))
    corner_face = np.repeat(np.arange(len(faces)), 3)[::-1]  # last write wins: first face
    face_of[faces.reshape(-1)[::-1]] = corner_face
    slot = np.argmax(faces[face_of[:n]] == np.arange(n)[:, None], axis=1)  # (V,)
    weights[np.arange(n), slot] = 1.0
    slot_pairs = np.array([[0, 1], [1, 2], [2, 0]])
    first = np.full(len(edges), -1)
    order = np.arange(len(inverse))[::-1]
    first[inverse[order]] = order  # first occurrence (face-major in slot blocks)
    f_first, s_first = first % len(faces), first // len(faces)
    face_of[n:] = f_first
    sa, sb = slot_pairs[s_first, 0], slot_pairs[s_first, 1]
    va = faces[f_first, sa]  # the corner in slot sa
    t_at_a = np.where(va == edges[:, 0], 1 - t, t)  # weight of corner va
    weights[n + np.arange(len(edges)), sa] = t_at_a
    weights[n + np.arange(len(edges)), sb] = 1 - t_at_a
    return np.concatenate([vertices, points]), new_faces, face_of, weights


def _normals(tri: np.ndarray) -> np.ndarray:
    """Unnormalised normals of triangles ``(k, 3, 3)`` -> ``(k, 3)``."""
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)  # fmt: skip


class _Decimator:
    """Half-edge collapses, shortest first, on a mutable face list (pure Python sets)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator):
        self.x = vertices
        self.points = vertices.tolist()  # plain floats: math.dist is 10x numpy per edge
        self.faces = faces.copy()
        self.alive_face = np.ones(len(faces), bool)
        self.faces_of = [set() for _ in range(len(vertices))]
        for f, tri in enumerate(faces.tolist()):
            for v in tri:
                self.faces_of[v].add(f)
        self.alive = np.ones(len(vertices), bool)
        self.version = np.zeros(len(vertices), np.int64)
        self.jitter = (1.0 + JITTER * rng.random(len(vertices))).tolist()
        self.heap = []
        edge_count: dict = {}
        for tri in faces.tolist():
            for i in range(3):
                e = tuple(sorted((tri[i], tri[(i + 1) % 3])))
                edge_count[e] = edge_count.get(e, 0) + 1
        self.boundary = np.zeros(len(vertices), bool)
        for (u, v), count in edge_count.items():
            if count != 2:
                self.boundary[[u, v]] = True
        for u, v in edge_count:
            self._push(u, v)

    def _neighbours(self, u: int) -> set:
        out = set()
        for f in self.faces_of[u]:
            out.update(self.faces[f].tolist())
        out.discard(u)
        return out

    def _push(self, u: int, v: int) -> None:
        length = math.dist(self.points[u], self.points[v]) * self.jitter[u] * self.jitter[v]
        heapq.heappush(self.heap, (length, u, v, int(self.version[u]), int(self.version[v])))

    def _can_collapse(self, u: int, v: int) -> bool:
        """Whether removing ``u`` into ``v`` keeps the mesh manifold and unflipped."""
        if self.boundary[u]:
            return False
        nu, nv = self._neighbours(u), self._neighbours(v)
        shared = [f for f in self.faces_of[u] if v in self.faces[f]]
        if len(shared) != 2 or len(nu & nv) != 2:  # link condition
            return False
        if len(nu | nv) - 2 > MAX_VALENCE:
            return False
        moved = [f for f in self.faces_of[u] if f not in shared]
        tri = self.x[self.faces[moved]]  # (k, 3, 3)
        before = _normals(tri)
        tri[self.faces[moved] == u] = self.x[v]
        after = _normals(tri)
        norms = np.sqrt((before**2).sum(1) * (after**2).sum(1))  # (k,)
        return bool(np.all((before * after).sum(1) > MIN_COS * norms))

    def _collapse(self, u: int, v: int) -> None:
        for f in list(self.faces_of[u]):
            tri = self.faces[f]
            if v in tri:
                self.alive_face[f] = False
                for w in tri.tolist():
                    self.faces_of[w].discard(f)
            else:
                tri[tri == u] = v
                self.faces_of[v].add(f)
        self.faces_of[u] = set()
        self.alive[u] = False
        self.version[v] += 1
        for w in self._neighbours(v):
            self._push(v, w)

    def run(self, n_vertices: int) -> None:
        """Collapse until ``n_vertices`` are alive or no edge may collapse."""
        n = int(self.alive.sum())
        while n > n_vertices and self.heap:
            _, u, v, ver_u, ver_v = heapq.heappop(self.heap)
            if not (self.alive[u] and self.alive[v]):
                continue
            if ver_u != self.version[u] or ver_v != self.version[v]:
                continue
            # remove the endpoint the jitter picks, else try the other one
            first, second = (u, v) if self.jitter[u] < self.jitter[v] else (v, u)
            for a, b in ((first, second), (second, first)):
                if self._can_collapse(a, b):
                    self._collapse(a, b)
                    n -= 1
                    break

    def result(self) -> tuple:
        """``(kept vertex ids (W,), faces (F', 3) renumbered)``."""
        kept = np.flatnonzero(self.alive)
        number = np.full(len(self.alive), -1)
        number[kept] = np.arange(len(kept))
        return kept, number[self.faces[self.alive_face]]


def remesh(vertices, faces, n_vertices: int, seed: int) -> tuple:
    """A new meshing of a surface, every vertex on it (steps 1-2 of the module docstring).

    Parameters
    ----------
    vertices : array_like
        ``(V, 3)`` the surface.
    faces : array_like
        ``(F, 3)`` its triangles.
    n_vertices : int
        Vertices wanted (fewer than 4x the input's; the result may keep a few more where
        no edge could collapse).
    seed : int
        Seeds the split points and the collapse order.

    Returns
    -------
    tuple
        ``(faces (F', 3) int64, face_index (W,) int64, weights (W, 3) float64)``.
    """
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    if n_vertices < 4:
        raise ValueError(f"n_vertices must be at least 4, got {n_vertices}")
    rng = np.random.default_rng(seed)
    points, sub_faces, face_of, weights = _subdivide(vertices, faces, rng)
    decimator = _Decimator(points, sub_faces, rng)
    decimator.run(n_vertices)
    kept, new_faces = decimator.result()
    return new_faces, face_of[kept], weights[kept]


def make_meshing(spec: MeshingSpec) -> Meshing:
    """The meshing ``spec`` describes, made on the neutral reference body of its topology."""
    from sst_core.body import Identity, get_body

    body = get_body(spec.topology)
    reference = body.neutral_vertices([Identity("reference", {})])[0].double().numpy()
    faces, face_index, weights = remesh(reference, body.faces, spec.n_vertices, spec.seed)
    return Meshing(spec, faces, face_index, weights)


@functools.lru_cache(maxsize=4)
def eval_meshing(topology: str = DEFAULT_TOPOLOGY) -> Meshing:
    """The meshing reserved for evaluation (:data:`EVAL_SEED`, :data:`EVAL_DENSITY`).

    Made once per process (about 15 s for ``notoes``).
    """
    return make_meshing(MeshingSpec(EVAL_SEED, EVAL_DENSITY, topology))


def training_meshing(seed: int, density: float, topology: str = DEFAULT_TOPOLOGY) -> Meshing:
    """A meshing for training; refuses the seed reserved for evaluation.

    Raises
    ------
    ValueError
        ``seed`` is :data:`EVAL_SEED`.
    """
    if seed == EVAL_SEED:
        raise ValueError(f"seed {seed} is reserved for the evaluation meshing; train on others")
    return make_meshing(MeshingSpec(seed, density, topology))
