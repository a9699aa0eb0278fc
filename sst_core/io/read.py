"""Mesh files in, checked on the way in: the reading half of :mod:`sst_core.io`.

The package docstring gives the rules (vertex order kept, one-line :class:`InputError`,
metres, Z up, the up axis decided once per set).
"""

import dataclasses
import os
import pathlib
import re

import numpy as np
import trimesh

from sst_core.errors import InputError
from sst_core.upaxis import (  # noqa: F401  (the rotations are re-exported)
    PROBE_FRAMES,
    UP_AXES,
    UpAxis,
    decide_up,
    upright_votes,
    y_up_to_z_up,
    z_up_to_y_up,
)

MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl", ".glb", ".gltf")
WRITE_SUFFIXES = (".ply", ".obj")
HUMAN_SIZE_M = (0.4, 2.5)  # what a body's largest extent may be, in metres, in any pose
_UNIT_SCALES = (("centimetres", 100.0), ("millimetres", 1000.0))


@dataclasses.dataclass
class Mesh:
    """One triangle mesh, in metres, Z up."""

    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int64
    path: pathlib.Path | None = None


@dataclasses.dataclass
class Sequence:
    """Frames of one mesh moving: same vertex count and faces in every frame."""

    vertices: np.ndarray  # (T, V, 3) float32
    faces: np.ndarray  # (F, 3) int64
    paths: list[pathlib.Path]  # (T,) the frame files, natural order

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return len(self.vertices)


def natural_key(name) -> tuple:
    """Sort key that orders digit runs by value: ``frame_2`` before ``frame_10``.

    Parameters
    ----------
    name : str or os.PathLike
        A file name; for a path only its last component counts.

    Returns
    -------
    tuple
        Comparable key; ties between names differing only in case are broken by the name.

    Examples
    --------
    >>> sorted(["frame_10.ply", "frame_2.ply", "frame_1.ply"], key=natural_key)
    ['frame_1.ply', 'frame_2.ply', 'frame_10.ply']
    """
    text = os.path.basename(os.fspath(name))
    parts = re.split(r"([0-9]+)", text)  # odd positions are the digit runs
    key = tuple((0, int(p), "") if i % 2 else (1, 0, p.lower()) for i, p in enumerate(parts) if p)
    return key + ((2, 0, text),)


# -- reading ----------------------------------------------------------------------------------


def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _read_obj(path: pathlib.Path) -> tuple:
    # Our own reader of ``v`` and ``f`` lines: trimesh splits vertices at UV and normal
    # seams, which would break the vertex order that is the correspondence.
    vertices, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for number, line in enumerate(fh, 1):
            fields = line.split()
            if not fields or fields[0] not in ("v", "f"):
                continue
            try:
                if fields[0] == "v":
                    vertices.append([float(x) for x in fields[1:4]])
                    if len(vertices[-1]) != 3:
                        raise ValueError("a vertex needs 3 coordinates")
                    continue
                ids = [int(x.split("/")[0]) for x in fields[1:]]
            except ValueError as e:
                raise InputError(path, f"line {number} is not valid OBJ ({e})") from None
            if len(ids) < 3:
                raise InputError(path, f"line {number}: a face needs at least 3 vertices")
            ids = [i - 1 if i > 0 else len(vertices) + i for i in ids]  # 1-based or relative
            faces.extend([ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1))
    vertices = np.asarray(vertices, np.float64).reshape(-1, 3)  # (V, 3)
    return vertices, np.asarray(faces, np.int64).reshape(-1, 3)  # (F, 3)


def _merge_soup(vertices: np.ndarray, faces: np.ndarray) -> tuple:
    # Merge bit-identical positions, numbering them by first appearance.
    unique, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return unique[order], rank[inverse.reshape(-1)][faces]


def _read_trimesh(path: pathlib.Path) -> tuple:
    scene = trimesh.load_scene(path, process=False)
    meshes = scene.dump()  # one per instance, its node transform applied
    if len(meshes) != 1:
        raise InputError(path, f"{len(meshes)} meshes in the scene; expected one")
    mesh = meshes[0]
    faces = getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        raise InputError(path, "has no faces (a point cloud?); expected a triangle mesh")
    vertices, faces = np.asarray(mesh.vertices), np.asarray(faces, np.int64)
    if path.suffix.lower() == ".stl":
        vertices, faces = _merge_soup(vertices, faces)
    return vertices, faces


def _load(path) -> tuple:
    """Vertices and triangles of one file, as stored, checked for being a usable mesh."""
    path = pathlib.Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a folder; expected a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        accepted = ", ".join(MESH_SUFFIXES)
        raise InputError(path, f"unsupported suffix {suffix!r}; accepted: {accepted}")
    try:
        vertices, faces = _read_obj(path) if suffix == ".obj" else _read_trimesh(path)
    except InputError:
        raise
    except Exception as e:  # trimesh raises many kinds on a bad file
        kind = suffix[1:].upper()
        raise InputError(path, f"cannot read as {kind} (corrupt or truncated?): {_first_line(e)}")
    if len(faces) == 0:
        raise InputError(path, "has no faces (a point cloud?); expected a triangle mesh")
    if faces.min() < 0 or faces.max() >= len(vertices):
        bad = faces.max() if faces.max() >= len(vertices) else faces.min()
        raise InputError(path, f"a face refers to vertex {bad}; the file has {len(vertices):,}")
    bad = int((~np.isfinite(vertices).all(axis=1)).sum())
    if bad:
        raise InputError(path, f"{bad:,} of {len(vertices):,} vertices have non-finite coordinates")
    return vertices.astype(np.float32), faces


def _check_count(path, n: int, expect_vertices: int | None, expected_by: str | None) -> None:
    if expect_vertices is None or n == expect_vertices:
        return
    stl = path.suffix.lower() == ".stl"
    hint = "; STL stores no shared vertices, use PLY or OBJ" if stl else ""
    by = expected_by or "expected"
    raise InputError(path, f"has {n:,} vertices; {by} {expect_vertices:,}{hint}")


def _check_size(path, vertices: np.ndarray) -> None:
    """Refuse a body not in metres; ``vertices`` (T, V, 3), checked on the median frame.

    The largest extent along any axis is what is read, so a frame of someone lying down
    or crouching passes as well as a standing one; which way is up is not decided here
    (:mod:`sst_core.upaxis`).
    """
    extent = np.median((vertices.max(axis=1) - vertices.min(axis=1)).max(axis=-1))
    size = float(extent)
    low, high = HUMAN_SIZE_M
    if low <= size <= high:
        return
    for unit, scale in _UNIT_SCALES:
        if low * scale <= size <= high * scale:
            raise InputError(path, f"looks like {unit} (largest extent {size:,.0f}); "
                                   "convert to metres")
    raise InputError(path, f"largest extent {size:.3g} is not a human's {low} to {high} m; "
                           "check the units")


def read_mesh(
    path,
    *,
    up: str = "z",
    expect_vertices: int | None = None,
    expected_by: str | None = None,
) -> Mesh:
    """Read one body mesh, keeping the file's vertex order.

    PLY, OFF, GLB/GLTF (one mesh in the scene) and STL go through trimesh with
    ``process=False``; OBJ is read from its ``v`` and ``f`` lines, so a vertex split at a
    UV seam stays one vertex. Polygons are split into triangles the same way every time.
    STL stores each triangle's corners separately: bit-identical positions are merged,
    numbered by first appearance, so STL vertex order matches another file only by luck.

    Parameters
    ----------
    path : str or os.PathLike
        The mesh file (one of :data:`MESH_SUFFIXES`).
    up : str
        The file's up axis, ``"z"`` (ours: as stored) or ``"y"`` (Y up, facing +Z:
        rotated into our Z up, facing -Y, :func:`~sst_core.upaxis.y_up_to_z_up`). Decide
        it once for a set of meshes with :func:`decide_files_up`, not per file.
    expect_vertices : int, optional
        Refuse a mesh with another vertex count, e.g. the model template's.
    expected_by : str, optional
        Who expects ``expect_vertices``, for the error (e.g. ``"the identity a.ply has"``).

    Returns
    -------
    Mesh
        Vertices in metres, Z up.

    Raises
    ------
    InputError
        Missing, unreadable or truncated file, no faces, several meshes in a scene, wrong
        vertex count, non-finite coordinates, or a size that looks like centimetres or
        millimetres. A body's pose is never a reason.

    Examples
    --------
    >>> mesh = read_mesh("scan.obj", up="y", expect_vertices=12272)  # doctest: +SKIP
    >>> mesh.vertices.shape  # doctest: +SKIP
    (12272, 3)
    """
    path = pathlib.Path(path)
    vertices, faces = _load(path)
    _check_count(path, len(vertices), expect_vertices, expected_by)
    vertices = UpAxis(up).to_z_up(vertices)
    _check_size(path, vertices[None])
    return Mesh(vertices=vertices, faces=faces, path=path)


def _frame_files(folder: pathlib.Path) -> list:
    if not folder.exists():
        raise InputError(folder, "no such folder")
    if not folder.is_dir():
        raise InputError(folder, "is a file; expected a folder of mesh files, one per frame")
    files = [p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")]
    if not files:
        raise InputError(folder, "folder is empty; expected mesh files, one per frame")
    meshes = [p for p in files if p.suffix.lower() in MESH_SUFFIXES]
    if not meshes:
        raise InputError(
            folder, f"no mesh files among {len(files)} files; accepted: {', '.join(MESH_SUFFIXES)}"
        )
    kinds = sorted({p.suffix.lower() for p in meshes})
    if len(kinds) > 1:
        raise InputError(folder, f"mixes mesh formats ({', '.join(kinds)}); expected one")
    return sorted(meshes, key=natural_key)


def read_sequence(
    folder,
    *,
    up: str = "z",
    expect_vertices: int | None = None,
    expected_by: str | None = None,
    max_frames: int | None = None,
) -> Sequence:
    """Read a folder of mesh files, one per frame, in natural order (``2`` before ``10``).

    Every frame is read as by :func:`read_mesh` and must have the first frame's vertex
    count and faces. Hidden files and files of other suffixes are ignored; the folder must
    hold one mesh format only. The units check uses the median frame.

    Parameters
    ----------
    folder : str or os.PathLike
        The folder of frames.
    up, expect_vertices, expected_by
        As for :func:`read_mesh`.
    max_frames : int, optional
        Read only the first ``max_frames`` frames.

    Returns
    -------
    Sequence
        ``vertices`` ``(T, V, 3)`` in metres, Z up.

    Raises
    ------
    InputError
        Missing or empty folder, no mesh files, any frame that :func:`read_mesh` would
        refuse, or a frame whose vertex count or faces differ from the first frame's.

    Examples
    --------
    >>> seq = read_sequence("walk/", max_frames=100)  # doctest: +SKIP
    >>> seq.vertices.shape, seq.paths[0].name  # doctest: +SKIP
    ((100, 12272, 3), 'frame_0001.ply')
    """
    folder = pathlib.Path(folder)
    paths = sequence_files(folder, max_frames)
    checked = list(_checked_frames(paths, expect_vertices, expected_by))
    vertices = np.stack([v for _, v, _ in checked])  # (T, V, 3)
    vertices = UpAxis(up).to_z_up(vertices)
    _check_size(folder, vertices)
    return Sequence(vertices=vertices, faces=checked[0][2], paths=paths)


def sequence_files(folder, max_frames: int | None = None) -> list:
    """The mesh files of a sequence folder, in natural order, checked as for reading."""
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames must be at least 1, got {max_frames}")
    return _frame_files(pathlib.Path(folder))[:max_frames]


def decide_files_up(identity, seq_dir=None, given: str | None = None) -> UpAxis:
    """The up axis of an identity file and its sequence folder, decided once for both.

    The identity is read as stored; the frames only if it cannot tell (at most
    :data:`~sst_core.upaxis.PROBE_FRAMES` of them, evenly spaced). See
    :func:`sst_core.upaxis.decide_up` for the rule.

    Parameters
    ----------
    identity : str or os.PathLike
        The identity mesh file.
    seq_dir : str or os.PathLike, optional
        The folder of frames.
    given : str, optional
        ``"y"`` or ``"z"`` from ``--y-up`` / ``--z-up``: taken as it is, nothing read.

    Returns
    -------
    UpAxis

    Raises
    ------
    InputError
        A file that cannot be read, or a set that really is ambiguous.
    """
    if given is not None:
        if given not in UP_AXES:
            raise ValueError(f"given must be one of {UP_AXES} or None, got {given!r}")
        return decide_up(None, given=given)
    vertices, _ = _load(pathlib.Path(identity))
    frames = None
    if seq_dir is not None and not upright_votes(vertices):
        paths = sequence_files(seq_dir)
        pick = np.unique(np.linspace(0, len(paths) - 1, min(len(paths), PROBE_FRAMES)).round())
        frames = [_load(paths[int(i)])[0] for i in pick]
    return decide_up(vertices, frames, path=seq_dir if frames else identity)


def _checked_frames(paths: list, expect_vertices, expected_by):
    """Yield ``(path, vertices, faces)`` per frame, each checked against the first."""
    first_vertices, faces = _load(paths[0])
    _check_count(paths[0], len(first_vertices), expect_vertices, expected_by)
    yield paths[0], first_vertices, faces
    for path in paths[1:]:
        vertices, frame_faces = _load(path)
        if len(vertices) != len(first_vertices):
            raise InputError(path, f"has {len(vertices):,} vertices; the first frame "
                                   f"{paths[0].name} has {len(first_vertices):,}")
        if not np.array_equal(frame_faces, faces):
            raise InputError(path, f"faces differ from the first frame {paths[0].name} "
                                   f"({len(frame_faces):,} and {len(faces):,} triangles)")
        yield path, vertices, frame_faces


def iter_sequence(
    folder,
    *,
    up: str = "z",
    expect_vertices: int | None = None,
    expected_by: str | None = None,
    max_frames: int | None = None,
):
    """Read a sequence folder lazily, one frame at a time (bounded memory).

    The checks are those of :func:`read_sequence`, except that the units check looks at
    each frame rather than the median one (its largest extent, whatever the pose).

    Yields
    ------
    tuple
        ``(path, vertices (V, 3) float32)`` per frame, in natural order.
    """
    up_axis = UpAxis(up)
    paths = sequence_files(folder, max_frames)
    for path, vertices, _ in _checked_frames(paths, expect_vertices, expected_by):
        vertices = up_axis.to_z_up(vertices)
        _check_size(path, vertices[None])
        yield path, vertices
