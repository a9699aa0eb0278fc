"""Left-right mirror images of meshes in correspondence: augmentation and a second opinion.

A body and its mirror image are both bodies, and so are a transfer triplet (pose,
identity, ground truth) and its mirror image: the mirrored identity's build in the
mirrored pose. Anny's topologies are symmetric: each vertex has a twin across the
body's midplane (itself on the midplane), so a mesh's mirror image is again a mesh of
the same topology, with the same faces, once its vertices are renumbered by the twin map
:func:`mirror_map` gives. That makes two uses possible:

- **training augmentation** (``TrainConfig.mirror``): a share of the triplets is
  mirrored, so the network sees every pose and build on both sides;
- **a second opinion at inference** (:func:`sst_core.transfer.prepare_identity`'s
  ``mirror``, a model's ``mirror_average``): the mirrored inputs run through the
  network too, and the answer mirrored back is averaged with the plain answer; the two
  errors are partly independent.

The reflection is ``x -> -x``, across a vertical plane: the model does not depend on
where a body stands or which way it faces (:mod:`sst_core.frames`), and a reflection
across any vertical plane is the reflection across the body's own midplane, turned and
moved. Only the renumbering must pair left with right, so the twin map is read from the
reference body in its canonical frame, where its midplane is ``x = 0``. The faces stay
as they are: a reflection reverses every triangle's orientation and the renumbering
reverses it back.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from sst_core.frames import identity_frame
from sst_core.topology import anny_reference, faces_digest

# a topology is taken as symmetric when every reference vertex, reflected, lands this
# close to a vertex; anny's topologies: 0.41 mm (12,272 vertices), 0.35 mm (1,229)
SYMMETRY_TOLERANCE_M = 0.002
REFLECT = (-1.0, 1.0, 1.0)  # x -> -x, the canonical frames' midplane


@functools.lru_cache(maxsize=8)
def _twin_map(key: bytes, shape: tuple) -> np.ndarray | None:
    from scipy.spatial import cKDTree

    reference = np.frombuffer(key, dtype=np.float64).reshape(shape)
    distance, twin = cKDTree(reference).query(reference * np.asarray(REFLECT))
    if distance.max() > SYMMETRY_TOLERANCE_M:
        return None
    return twin.astype(np.int64)


def mirror_map(reference: np.ndarray | None) -> np.ndarray | None:
    """Each vertex's twin across the midplane of a symmetric reference mesh, or None.

    Parameters
    ----------
    reference : np.ndarray or None
        A body of the topology, ``(V, 3)``, its midplane ``x = 0`` (anny's reference
        body in its canonical frame: :func:`topology_mirror_map`); None: no known
        reference, no map.

    Returns
    -------
    np.ndarray or None
        ``(V,)`` int64: ``mirror(mesh)[v]`` is vertex ``twin[v]`` of ``mesh`` reflected.
        None where the reference is not symmetric within :data:`SYMMETRY_TOLERANCE_M`.

    Examples
    --------
    >>> square = np.array([[-1.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    >>> mirror_map(square).tolist()
    [1, 0, 2]
    """
    if reference is None:
        return None
    array = np.ascontiguousarray(reference, dtype=np.float64)
    return _twin_map(array.tobytes(), array.shape)


def topology_mirror_map(faces, n_vertices: int, reference=None) -> np.ndarray | None:
    """The twin map of one of anny's topologies (:func:`mirror_map`), or None for another.

    ``reference`` is the topology's neutral reference body, ``(V, 3)``, where the caller
    has it (a model's :meth:`~sst_core.residual.BaseResidual.reference_for`, read from
    its checkpoint); else anny's own is built (:func:`sst_core.topology.anny_reference`).
    """
    if reference is None:
        reference = anny_reference(faces_digest(faces), n_vertices)
    if reference is None:
        return None
    mesh = torch.as_tensor(np.asarray(reference, dtype=np.float64))[None]
    return mirror_map(identity_frame(mesh).to_canonical(mesh)[0].numpy())


def mirror(vertices: torch.Tensor, twin) -> torch.Tensor:
    """Mirror images of meshes ``(..., V, 3)``: reflected (``x -> -x``) and renumbered.

    Its own inverse where ``twin`` is an involution, as the maps of anny's topologies
    read in the reference's canonical frame are (:func:`topology_mirror_map`).
    """
    twin = torch.as_tensor(twin, dtype=torch.int64, device=vertices.device)
    flip = torch.tensor(REFLECT, dtype=vertices.dtype, device=vertices.device)
    return vertices[..., twin, :] * flip
