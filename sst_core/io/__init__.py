"""Mesh files in and out: one package, checked on the way in, written atomically on the way out.

Vertex order is the correspondence between meshes, so nothing here merges or reorders
vertices (STL, which stores no shared vertices, is the one exception, see
:func:`read_mesh`). Every problem with a user's file is an :class:`InputError` whose message
is one line naming the file. Our convention (as the body model's): metres, Z up, the body
facing -Y. A file's up axis is decided once for a whole set of meshes
(:func:`decide_files_up`, :mod:`sst_core.upaxis`), never per file, so no pose is refused.
"""

from sst_core.io.read import (
    MESH_SUFFIXES,
    WRITE_SUFFIXES,
    Mesh,
    Sequence,
    decide_files_up,
    iter_sequence,
    natural_key,
    read_mesh,
    read_sequence,
    sequence_files,
    y_up_to_z_up,
    z_up_to_y_up,
)
from sst_core.io.write import write_mesh, write_sequence

__all__ = [
    "MESH_SUFFIXES", "WRITE_SUFFIXES", "Mesh", "Sequence", "decide_files_up", "iter_sequence",
    "natural_key", "read_mesh", "read_sequence", "sequence_files", "write_mesh",
    "write_sequence", "y_up_to_z_up", "z_up_to_y_up",
]  # fmt: skip
