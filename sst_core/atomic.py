"""Writing files and folders atomically, and the one rule about overwriting.

Readers never see a half-written file or folder: everything is written under a temporary
name beside its target and renamed into place when complete; a failure leaves the target
as it was. Nothing existing is overwritten unless the caller passes ``force``.
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import secrets
import shutil
import tempfile

import numpy as np

from sst_core.errors import InputError


def check_target(path, force: bool) -> None:
    """Refuse to write ``path`` when it is a folder, or exists and ``force`` is false.

    The one "exists; pass --force" rule of every writer (meshes, reports, figures, videos).

    Raises
    ------
    InputError
        Naming the path and what to do.
    """
    path = pathlib.Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder; expected a file name")
    if path.exists() and not force:
        raise InputError(path, "exists; pass --force to overwrite")


@contextlib.contextmanager
def atomic_path(path, *, force: bool = False):
    """Write a file under a temporary name in the same folder, then rename it into place.

    Readers never see a half-written file, and if the writer fails the old file (if any) is
    left as it was and the temporary file is removed. The temporary name keeps the target's
    suffix, so writers that pick a format by suffix (``np.savez``, ``imageio``) still work.
    Missing parent folders are created.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write.
    force : bool
        Overwrite ``path`` if it exists; without it an existing file is an :class:`InputError`.

    Yields
    ------
    pathlib.Path
        The temporary path to write to; it must exist when the ``with`` block ends.

    Examples
    --------
    >>> with atomic_path(tmp / "corpus.npz") as part:  # doctest: +SKIP
    ...     np.savez(part, vertices=vertices)
    """
    path = pathlib.Path(path)
    check_target(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield part
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)


def atomic_write_bytes(path, data: bytes, *, force: bool = False) -> pathlib.Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns the path."""
    path = pathlib.Path(path)
    with atomic_path(path, force=force) as part:
        part.write_bytes(data)
    return path


@contextlib.contextmanager
def atomic_folder(path, *, force: bool = False):
    """Fill a folder under a temporary name, then rename it into place.

    An existing non-empty ``path`` is an :class:`InputError` unless ``force``; with it,
    the old folder is replaced only once the new one is complete. If the block fails,
    nothing of it is left and ``path`` is as it was.

    Yields
    ------
    pathlib.Path
        The temporary folder to write into.
    """
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(path, "exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise InputError(path, "exists and is not empty; pass --force to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield staging
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old.{secrets.token_hex(4)}")
            os.replace(path, old)
        os.replace(staging, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


# -- writing ----------------------------------------------------------------------------------


def npy_bytes(array: np.ndarray) -> bytes:
    """The bytes of ``array`` as a ``.npy`` file (C order, no pickles)."""
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()
