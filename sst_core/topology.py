"""Which topology a mesh has: anny's topologies told apart by their faces, and their references.

A mesh is one of anny's topologies when it has that topology's vertex count and the same
triangles (:func:`faces_digest`); the reference body of each (every phenotype 0.5, the
neutral pose) is what de-posing, the base's rotations and the mirror map
read. Anny's model of a topology is built on first use only.
"""

from __future__ import annotations

import functools
import hashlib

import numpy as np


def faces_digest(faces) -> str:
    """A short digest of a topology's triangles, to tell topologies apart."""
    return hashlib.sha256(np.asarray(faces, dtype=np.int64).tobytes()).hexdigest()[:16]


@functools.lru_cache(maxsize=4)
def anny_topology_reference(topology: str) -> tuple:
    """``(faces digest, (V, 3) vertices)`` of anny's reference body in the neutral pose."""
    from sst_core.body import Identity, get_body

    body = get_body(topology)
    neutral = body.neutral_vertices([Identity("reference", {})])[0]  # (V, 3)
    return faces_digest(body.faces), neutral.numpy()


def anny_topology(digest: str, n_vertices: int) -> str | None:
    """The name of anny's topology with this vertex count and faces digest, or None."""
    from sst_core.body import TOPOLOGIES

    for topology, count in TOPOLOGIES.items():
        if count == n_vertices and anny_topology_reference(topology)[0] == digest:
            return topology
    return None


def anny_reference(digest: str, n_vertices: int) -> np.ndarray | None:
    """The reference body of anny (every phenotype 0.5) in the neutral pose, ``(V, 3)``.

    Only for meshes in one of anny's topologies (the same vertex count and the faces of
    :func:`faces_digest` ``digest``); ``None`` for any other topology. Builds anny's
    model of that topology on first use.
    """
    topology = anny_topology(digest, n_vertices)
    return None if topology is None else anny_topology_reference(topology)[1]
