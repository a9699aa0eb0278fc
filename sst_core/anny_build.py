"""anny's first build, with its blend-shape files read by numpy.

The first time a topology is used, anny builds its model from 1,258 gzipped text files of
blend-shape offsets (``anny.models.full_model.load_blend_shape``), reading them a line and
a ``torch.as_tensor`` at a time: 93 of the 190 s a fresh ``sst-view --demo`` takes on a
2-core machine. :func:`read_blend_shape` reads a file as one numpy array instead and gives
the same tensor, bit for bit (``tests/test_body.py`` checks it against anny's own on its
files); :func:`faster_blend_shapes` puts it in anny's place for the length of a build.
anny caches what it builds (``~/.cache/anny``), so later starts read none of these files.
"""

from __future__ import annotations

import contextlib
import gzip

import numpy as np
import torch


def read_blend_shape(filename, vertices_count: int, world_transformation, dtype) -> torch.Tensor:
    """One blend shape ``(vertices_count, 3)``, as anny's ``load_blend_shape`` reads it.

    Each line of the file is a vertex index and its offset (decimetres, anny's axes), the
    vertices it does not name are 0; ``world_transformation`` takes it to anny's world.
    """
    with gzip.open(filename, "rb") as archive:
        values = np.array(archive.read().split(), dtype=np.float64)
    if len(values) % 4:
        raise ValueError(f"{filename}: a line is not a vertex index and three offsets")
    table = values.reshape(-1, 4)  # (N, 4): index, x, y, z
    ids = table[:, 0].astype(np.int64)
    if len(ids) and (ids.min() < 0 or ids.max() >= vertices_count or (ids != table[:, 0]).any()):
        raise ValueError(f"{filename}: a vertex index outside 0 to {vertices_count - 1}")
    # a vertex named twice takes its last line, as anny's line-by-line reading does
    last = len(ids) - 1 - np.unique(ids[::-1], return_index=True)[1]
    offsets = np.zeros((vertices_count, 3))
    offsets[ids[last]] = table[last, 1:]
    # each value rounded once, from the double its text reads as, as torch.as_tensor does
    return world_transformation.apply(torch.as_tensor(offsets).to(dtype))


@contextlib.contextmanager
def faster_blend_shapes():
    """Inside the ``with``, anny's builds read their blend shapes by :func:`read_blend_shape`."""
    from anny.models import full_model

    original = full_model.load_blend_shape
    full_model.load_blend_shape = read_blend_shape
    try:
        yield
    finally:
        full_model.load_blend_shape = original
