"""Points on triangle meshes: closest-point projection, barycentric interpolation, local frames.

Pure functions on NumPy arrays. A point on a surface is a face index and three barycentric
weights that sum to one; it follows the mesh through any deformation of its vertices
(:func:`interpolate`). :mod:`sst_core.register` builds its maps between templates from these.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.spatial import cKDTree

from sst_core.geometry import vertex_normals

CANDIDATES = 16  # nearest face centroids tried per point before the exactness check
CHUNK = 8192  # points per block: bounds the (N, k, 3) temporaries


@dataclasses.dataclass
class Projection:
    """Closest points of some query points on a mesh.

    Attributes
    ----------
    face : np.ndarray
        Face of each closest point, ``(N,)`` int64.
    bary : np.ndarray
        Its barycentric weights on that face, ``(N, 3)`` float64, each row summing to 1.
    point : np.ndarray
        The closest points, ``(N, 3)`` float64.
    distance : np.ndarray
        Distances from the queries to them, ``(N,)`` float64.
    """

    face: np.ndarray  # (N,)
    bary: np.ndarray  # (N, 3)
    point: np.ndarray  # (N, 3)
    distance: np.ndarray  # (N,)


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple:
    """Closest point of each triangle ``(a, b, c)`` to ``p``, vectorised over leading axes.

    Ericson, *Real-Time Collision Detection*, 5.1.5.

    Parameters
    ----------
    p, a, b, c : np.ndarray
        Points and triangle corners, ``(..., 3)``, broadcast together.

    Returns
    -------
    tuple of np.ndarray
        The closest points ``(..., 3)`` and their barycentric weights ``(..., 3)``.
        A degenerate triangle gives the closest point of its longest edge.

    Examples
    --------
    >>> tri = np.eye(3)
    >>> closest_on_triangles(np.array([1.0, 1.0, 1.0]), *tri)[1].round(3).tolist()
    [0.333, 0.333, 0.333]
    """
    p, a, b, c = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (p, a, b, c)))
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    shape = p.shape[:-1]
    # inside the face by default; the Voronoi regions of corners and edges overwrite it,
    # in reverse order of Ericson's early returns so that the first test that holds wins
    denom = va + vb + vc
    safe = np.where(np.abs(denom) > 1e-300, denom, 1.0)
    v, w = vb / safe, vc / safe
    bary = np.stack([1 - v - w, v, w], -1)  # (..., 3)
    edges = {
        "bc": ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 1, 2, d4 - d3, (d4 - d3) + (d5 - d6)),
        "ac": ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 0, 2, d2, d2 - d6),
        "ab": ((vc <= 0) & (d1 >= 0) & (d3 <= 0), 0, 1, d1, d1 - d3),
    }
    corners = {
        "c": ((d6 >= 0) & (d5 <= d6), 2),
        "b": ((d3 >= 0) & (d4 <= d3), 1),
        "a": ((d1 <= 0) & (d2 <= 0), 0),
    }
    for name in ("bc", "ac", "c", "ab", "b", "a"):
        if name in edges:
            mask, i, j, num, den = edges[name]
            t = num / np.where(np.abs(den) > 1e-300, den, 1.0)
            region = np.zeros(shape + (3,))
            region[..., i], region[..., j] = 1 - t, t
        else:
            mask, i = corners[name]
            region = np.zeros(shape + (3,))
            region[..., i] = 1.0
        bary = np.where(mask[..., None], region, bary)
    # a triangle of no area has no inside: its closest point is on one of its edges
    degenerate = denom <= 1e-12 * _dot(ab, ab) * _dot(ac, ac)
    if degenerate.any():
        bary[degenerate] = _closest_on_edges(
            p[degenerate], a[degenerate], b[degenerate], c[degenerate]
        )
    point = bary[..., :1] * a + bary[..., 1:2] * b + bary[..., 2:] * c
    return point, bary


def _dot(x, y):
    return np.einsum("...k,...k->...", x, y)


def _closest_on_edges(p, a, b, c) -> np.ndarray:
    """Barycentric weights ``(N, 3)`` of the closest point of the three edges of each triangle."""
    best, best_d = None, None
    for i, j, x, y in ((0, 1, a, b), (1, 2, b, c), (0, 2, a, c)):
        e = y - x
        t = np.clip(_dot(p - x, e) / np.maximum(_dot(e, e), 1e-300), 0.0, 1.0)
        d = _dot(p - x - t[:, None] * e, p - x - t[:, None] * e)
        bary = np.zeros((len(p), 3))
        bary[:, i], bary[:, j] = 1 - t, t
        if best is None:
            best, best_d = bary, d
        else:
            closer = d < best_d
            best[closer], best_d[closer] = bary[closer], d[closer]
    return best


def _best_of(points, vertices, faces, candidates, normals=None, face_normals=None) -> tuple:
    """The closest of ``candidates`` ``(N, k)`` faces for each point: face, bary, point, d.

    With ``normals`` ``(N, 3)``, faces facing away (``face_normals`` ``(F, 3)``) are
    skipped: their distance is infinite.
    """
    tri = vertices[faces[candidates]]  # (N, k, 3, 3)
    near, bary = closest_on_triangles(
        points[:, None], tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    )
    d = np.linalg.norm(near - points[:, None], axis=-1)  # (N, k)
    if normals is not None:
        facing = np.einsum("nd,nkd->nk", normals, face_normals[candidates]) > 0
        d = np.where(facing, d, np.inf)
    pick = d.argmin(1)
    rows = np.arange(len(points))
    return candidates[rows, pick], bary[rows, pick], near[rows, pick], d[rows, pick]


def project_to_surface(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray | None = None,
    slack: float = 0.01,
) -> Projection:
    """The closest point of a triangle mesh to each of ``points``, exactly.

    Faces are grouped by size (their largest centroid-to-corner distance, the *reach*, in
    octaves). In each group the :data:`CANDIDATES` faces with the nearest centroids are
    tried first; a point whose answer could still lie on a face further away (its distance
    plus the group's reach goes past the last candidate's centroid) tries every face of
    the group whose centroid is near enough. The nearest over the groups wins.

    Parameters
    ----------
    points : np.ndarray
        Query points, ``(N, 3)``.
    vertices : np.ndarray
        Mesh vertices, ``(V, 3)``.
    faces : np.ndarray
        Triangles, ``(F, 3)`` integer indices into ``vertices``.
    normals : np.ndarray, optional
        Normals of the queries, ``(N, 3)``: only faces that face the same way (positive
        dot product with their normal) are taken, so that a point where two parts of a
        body touch goes onto its own side. A query whose nearest such face is more than
        ``slack`` further than the nearest face of all (or is not among the
        :data:`CANDIDATES` of any group) takes the nearest face of all: a normal that
        points nowhere useful (a crumpled region) does not send it far away.
    slack : float
        In the units of ``vertices``.

    Returns
    -------
    Projection
        Face, barycentric weights, point and distance of each query.

    Examples
    --------
    >>> square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    >>> two = np.array([[0, 1, 2], [0, 2, 3]])
    >>> hit = project_to_surface(np.array([[0.25, 0.5, 2.0]]), square, two)
    >>> hit.face.tolist(), hit.distance.round(6).tolist()
    ([1], [2.0])
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(points)
    found = [np.zeros(n, np.int64), np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, np.inf)]
    if n == 0:
        return Projection(*found)
    tri = vertices[faces]  # (F, 3, 3)
    centroids = tri.mean(1)  # (F, 3)
    reach = np.linalg.norm(tri - centroids[:, None], axis=-1).max(1)  # (F,)
    face_normals = None
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3)
    octave = np.floor(np.log2(np.maximum(reach, 1e-12) / max(reach.min(), 1e-12)))
    # with normals, a facing face further than the nearest of all plus the slack is not
    # taken: that bounds the search
    limit = np.full(n, np.inf)
    if normals is not None:
        plain = project_to_surface(points, vertices, faces)
        limit = plain.distance + slack
    for level in np.unique(octave):
        group = np.nonzero(octave == level)[0]  # (G,)
        tree = cKDTree(centroids[group])
        k = min(CANDIDATES, len(group))
        for start in range(0, n, CHUNK):
            block = points[start : start + CHUNK]
            rows = slice(start, start + len(block))
            dist_k, cand = tree.query(block, k=k)
            cand = group[cand.reshape(len(block), k)]
            block_normals = None if normals is None else normals[rows]
            mine = _best_of(block, vertices, faces, cand, block_normals, face_normals)
            if k < len(group):
                # a face whose centroid is further than d + reach cannot be closer than d
                bound = np.minimum(mine[3], limit[rows]) + reach[group].max()
                unsure = np.nonzero(dist_k.reshape(len(block), k)[:, -1] <= bound)[0]
                _refine(
                    block,
                    vertices,
                    faces,
                    group,
                    tree,
                    bound,
                    unsure,
                    mine,
                    block_normals,
                    face_normals,
                )
            closer = mine[3] < found[3][rows]
            for target, value in zip(found, mine):
                target[rows][closer] = value[closer]
    if normals is not None:
        lost = ~(found[3] <= limit)  # none facing its way near enough
        for target, value in zip(found, (plain.face, plain.bary, plain.point, plain.distance)):
            target[lost] = value[lost]
    return Projection(*found)


def _refine(
    points, vertices, faces, group, tree, radius, rows, found, normals, face_normals
) -> None:
    """Try the faces of ``group`` near the points ``rows``; update ``found`` where closer.

    Near: the centroid within ``radius`` ``(N,)`` of the point.
    """
    for start in range(0, len(rows), 512):
        part = rows[start : start + 512]
        balls = tree.query_ball_point(points[part], radius[part])
        owner = np.repeat(np.arange(len(part)), [len(b) for b in balls])  # (P,)
        if not len(owner):
            continue
        cand = group[np.concatenate([np.asarray(b, np.int64) for b in balls])]  # (P,)
        tri = vertices[faces[cand]]  # (P, 3, 3)
        near, bary = closest_on_triangles(points[part][owner], tri[:, 0], tri[:, 1], tri[:, 2])
        d = np.linalg.norm(near - points[part][owner], axis=-1)  # (P,)
        if normals is not None:
            d = np.where(
                np.einsum("pd,pd->p", normals[part][owner], face_normals[cand]) > 0, d, np.inf
            )
        order = np.lexsort((d, owner))
        first = order[np.r_[0, np.nonzero(np.diff(owner[order]))[0] + 1]]  # nearest per owner
        better = d[first] < found[3][part[owner[first]]]
        keep, rows_kept = first[better], part[owner[first[better]]]
        found[0][rows_kept], found[1][rows_kept] = cand[keep], bary[keep]
        found[2][rows_kept], found[3][rows_kept] = near[keep], d[keep]


def interpolate(
    values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray
) -> np.ndarray:
    """Values at surface points, from values at the mesh's vertices.

    Parameters
    ----------
    values : np.ndarray
        Per-vertex values, ``(..., V, C)`` (frames of a sequence: ``(T, V, 3)``).
    faces : np.ndarray
        Triangles, ``(F, 3)``.
    face, bary : np.ndarray
        The points: face indices ``(N,)`` and barycentric weights ``(N, 3)``.

    Returns
    -------
    np.ndarray
        ``(..., N, C)``, in the dtype of ``values`` (float64 where it is not floating).
    """
    values = np.asarray(values)
    dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.float64
    corners = values[..., faces[face], :]  # (..., N, 3, C)
    return np.einsum("...nkc,nk->...nc", corners, bary.astype(dtype)).astype(dtype)


def local_frames(
    vertices: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray
) -> np.ndarray:
    """An orthonormal frame at each surface point, smooth across faces.

    The normal is the interpolated area-weighted vertex normal; the first tangent is the
    face's first edge made orthogonal to it; the second completes a right-handed frame.

    Parameters
    ----------
    vertices : np.ndarray
        ``(T, V, 3)`` or ``(V, 3)``.
    faces : np.ndarray
        ``(F, 3)``.
    face, bary : np.ndarray
        ``(N,)`` and ``(N, 3)``.

    Returns
    -------
    np.ndarray
        Frames ``(T, N, 3, 3)`` (or ``(N, 3, 3)``), columns tangent, bitangent, normal.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    single = vertices.ndim == 2
    verts = vertices[None] if single else vertices  # (T, V, 3)
    normals = vertex_normals(torch.from_numpy(verts), torch.from_numpy(np.asarray(faces, np.int64)))
    n = _unit(interpolate(normals.numpy(), faces, face, bary))  # (T, N, 3)
    corner = verts[:, faces[face]]  # (T, N, 3, 3)
    edge = corner[:, :, 1] - corner[:, :, 0]
    t = edge - _dot(edge, n)[..., None] * n
    # an edge along the normal (a degenerate face) leaves any tangent: take the next edge
    other = corner[:, :, 2] - corner[:, :, 0]
    other = other - _dot(other, n)[..., None] * n
    t = np.where((np.linalg.norm(t, axis=-1) > 1e-12)[..., None], t, other)
    t = _unit(t)
    frames = np.stack([t, np.cross(n, t), n], -1)  # (T, N, 3, 3)
    return frames[0] if single else frames


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
