"""Small mesh helpers shared by the body model, losses, metrics, frames and viewer."""

from __future__ import annotations

import numpy as np
import torch


def mesh_edges(faces: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Unique undirected edges of a triangle mesh.

    Parameters
    ----------
    faces : np.ndarray or torch.Tensor
        Triangle vertex indices, shape ``(F, 3)``, any integer dtype.

    Returns
    -------
    torch.Tensor
        Edges, shape ``(E, 2)``, int64, each row ``(i, j)`` with ``i < j``, rows sorted
        lexicographically and unique.  On the device of ``faces`` when it is a tensor,
        on the CPU otherwise.  ``F == 0`` gives ``E == 0``.

    Raises
    ------
    ValueError
        If ``faces`` is not ``(F, 3)`` or not integer.

    Examples
    --------
    >>> mesh_edges(np.array([[0, 1, 2], [2, 1, 3]])).tolist()
    [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    """
    faces = torch.as_tensor(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {tuple(faces.shape)}")
    if faces.dtype.is_floating_point or faces.dtype.is_complex or faces.dtype == torch.bool:
        raise ValueError(f"faces must be integer indices, got dtype {faces.dtype}")
    faces = faces.long()
    pairs = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # (3F, 2)
    pairs, _ = pairs.sort(dim=1)  # (3F, 2), i <= j
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]  # degenerate triangles give no self-loops
    return torch.unique(pairs, dim=0)  # (E, 2), sorted rows


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    vertices : torch.Tensor
        ``(B, V, 3)``.
    faces : torch.Tensor
        ``(F, 3)`` int64.

    Returns
    -------
    torch.Tensor
        ``(B, V, 3)`` unit normals.
    """
    tri = vertices[:, faces]  # (B, F, 3, 3)
    face_normal = torch.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
    normals = vertices.new_zeros(vertices.shape)
    for k in range(3):
        normals.index_add_(1, faces[:, k], face_normal)
    return torch.nn.functional.normalize(normals, dim=-1, eps=1e-12)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each vertex's share of the surface, a third of its triangles' areas, ``(V,)`` m^2."""
    x = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    area = 0.5 * np.linalg.norm(np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]), axis=1)
    out = np.zeros(len(x))
    np.add.at(out, f.ravel(), np.repeat(area / 3.0, 3))
    return out


def sampling_weights(vertices, faces, reference, reference_faces, face_index, bary) -> np.ndarray:
    """How many vertices of a reference meshing each vertex of a mesh stands for, ``(V,)``.

    ``vertices``/``faces`` are a mesh of the same surface as ``reference``/
    ``reference_faces`` (anny's body), each vertex at point ``bary`` ``(V, 3)`` of the
    reference's face ``face_index`` ``(V,)``. A vertex's weight is its share of the
    surface times the reference's vertex density there (one over each reference
    vertex's area, interpolated), so a weighted mean over the mesh is close to the plain
    mean over the reference's vertices. Normalised to a mean of 1.
    """
    density = 1.0 / vertex_areas(reference, reference_faces)  # (A,) per m^2
    corners = np.asarray(reference_faces, dtype=np.int64)[np.asarray(face_index)]  # (V, 3)
    weights = vertex_areas(vertices, faces) * np.einsum("vk,vk->v", bary, density[corners])
    return weights / weights.mean()
