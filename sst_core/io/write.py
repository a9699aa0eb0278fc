"""Mesh files out: written atomically, nothing overwritten unless asked (:mod:`sst_core.io`)."""

from __future__ import annotations

import io
import os
import pathlib

import numpy as np
import trimesh

from sst_core.atomic import atomic_write_bytes
from sst_core.errors import InputError
from sst_core.io.read import WRITE_SUFFIXES


def _as_numpy(x) -> np.ndarray:
    return np.asarray(x.detach().cpu() if hasattr(x, "detach") else x)  # torch without import


def _checked_arrays(vertices, faces, frames: bool = False) -> tuple:
    vertices = _as_numpy(vertices).astype(np.float32, copy=False)
    faces = _as_numpy(faces).astype(np.int64, copy=False)
    shape = "(T, V, 3)" if frames else "(V, 3)"
    if vertices.ndim != (3 if frames else 2) or vertices.shape[-1] != 3:
        raise ValueError(f"vertices must be {shape}, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must be (F, 3) with F > 0, got {faces.shape}")
    if faces.min() < 0 or faces.max() >= vertices.shape[-2]:
        raise ValueError(f"faces index vertices 0..{vertices.shape[-2] - 1}, got {faces.max()}")
    if not np.isfinite(vertices).all():
        raise ValueError(f"{(~np.isfinite(vertices)).sum()} vertex coordinates are not finite")
    return vertices, faces


def _writable(path: pathlib.Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise InputError(path, f"cannot write {suffix or 'a file without suffix'}; "
                               f"use {' or '.join(WRITE_SUFFIXES)}")
    return suffix


def _encode(suffix: str, vertices: np.ndarray, faces: np.ndarray) -> bytes:
    if suffix == ".ply":  # binary, float32 coordinates
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        return mesh.export(file_type="ply", encoding="binary")
    text = io.StringIO()
    text.write("# sst\n")
    np.savetxt(text, vertices, fmt="v %.9g %.9g %.9g")  # 9 digits: float32 round trips
    np.savetxt(text, faces + 1, fmt="f %d %d %d")
    return text.getvalue().encode()


def write_mesh(path, vertices, faces, *, force: bool = False) -> pathlib.Path:
    """Write a mesh as binary PLY or OBJ (by suffix), atomically, in the given vertex order.

    Parameters
    ----------
    path : str or os.PathLike
        Target file, ``.ply`` or ``.obj``; missing folders are created.
    vertices : array_like
        ``(V, 3)`` coordinates in metres (numpy or torch).
    faces : array_like
        ``(F, 3)`` vertex indices.
    force : bool
        Overwrite an existing file.

    Returns
    -------
    pathlib.Path
        The path written.

    Raises
    ------
    InputError
        The file exists and ``force`` is false, or the suffix is not writable.
    ValueError
        Arrays of the wrong shape, out-of-range faces or non-finite vertices (a bug upstream).
    """
    path = pathlib.Path(path)
    suffix = _writable(path)
    vertices, faces = _checked_arrays(vertices, faces)
    return atomic_write_bytes(path, _encode(suffix, vertices, faces), force=force)


def write_sequence(folder, vertices, faces, names: list, *, force: bool = False) -> list:
    """Write one mesh file per frame, ``folder / names[t]``, after checking every target.

    Nothing is written unless all targets are writable: a refused overwrite leaves the
    folder as it was. Each file is written atomically, so an interruption leaves complete
    frames only.

    Parameters
    ----------
    folder : str or os.PathLike
        Target folder; created if missing.
    vertices : array_like
        ``(T, V, 3)`` frames.
    faces : array_like
        ``(F, 3)`` shared by all frames.
    names : list of str
        ``T`` file names (``.ply`` or ``.obj``), e.g. the input frames' names.
    force : bool
        Overwrite existing files.

    Returns
    -------
    list of pathlib.Path
        The files written, in frame order.
    """
    folder = pathlib.Path(folder)
    vertices, faces = _checked_arrays(vertices, faces, frames=True)
    names = [str(n) for n in names]
    if len(names) != len(vertices):
        raise ValueError(f"{len(names)} names for {len(vertices)} frames")
    if len(set(names)) != len(names) or any(os.path.basename(n) != n or not n for n in names):
        raise ValueError("names must be distinct plain file names")
    paths = [folder / n for n in names]
    suffixes = [_writable(p) for p in paths]
    if folder.exists() and not folder.is_dir():
        raise InputError(folder, "is a file; expected a folder")
    existing = [p for p in paths if p.exists()]
    if existing and not force:
        more = f" (and {len(existing) - 1:,} more of the {len(paths):,} frames)"
        more = more if len(existing) > 1 else ""
        raise InputError(existing[0], f"exists{more}; pass --force to overwrite")
    for path, suffix, frame in zip(paths, suffixes, vertices):
        atomic_write_bytes(path, _encode(suffix, frame, faces), force=force)
    return paths
