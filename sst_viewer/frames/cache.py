"""The explorer's disk cache of model outputs: one file per frame, written atomically.

Entries live in one folder per (identity, faces, model) and are named after the input
frame's own bytes, so a frame is reused whatever sequence it came in, any change to a
mesh, to the checkpoint or to the code that makes the outputs (``sst_core``'s sources and
anny's version: a model whose base fits anny gives other outputs when the fit changes)
computes afresh, and a window closed (or Ctrl-C) mid-sequence
leaves every finished frame behind and no half-written one
(:func:`sst_core.io.atomic_write_bytes`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
from pathlib import Path

import numpy as np

from sst_core.atomic import atomic_write_bytes, npy_bytes

CACHE_VERSION = b"sst-view frame cache v2"


def default_cache_dir() -> Path:
    """``viewer/`` next to the demo's cache: ``$SST_CACHE/viewer``, else ``~/.cache/sst/viewer``.

    The root is :func:`sst_core.demo.demo_cache_dir`'s parent, so both caches move together.
    """
    from sst_core.demo import demo_cache_dir

    return demo_cache_dir().parent / "viewer"


def _digest(*arrays, text: str = "") -> str:
    h = hashlib.sha256(CACHE_VERSION)
    for array in arrays:
        array = np.ascontiguousarray(array)
        h.update(str((array.dtype, array.shape)).encode())
        h.update(array.tobytes())
    h.update(text.encode())
    return h.hexdigest()


def frame_digest(vertices: np.ndarray) -> str:
    """A short digest of one frame's vertices (a sequence's frame 0 in a fingerprint)."""
    return _digest(vertices)[:16]


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 of ``sst_core``'s sources and anny's version: what turns weights into outputs."""
    import sst_core

    root = Path(sst_core.__file__).parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    try:
        h.update(importlib.metadata.version("anny").encode())
    except importlib.metadata.PackageNotFoundError:
        pass
    return h.hexdigest()


class FrameCache:
    """Cached outputs of one model for one identity, one ``.npy`` file per input frame.

    Parameters
    ----------
    root : str or os.PathLike or None
        The cache folder; :func:`default_cache_dir` when ``None``.
    identity : np.ndarray
        ``(V, 3)``.
    faces : np.ndarray
        ``(F, 3)``.
    fingerprint : str
        The checkpoint's sha256 (and how it is run); :func:`code_digest` is added to it.
    """

    def __init__(self, root, identity: np.ndarray, faces: np.ndarray, fingerprint: str):
        root = Path(root) if root is not None else default_cache_dir()
        text = f"{fingerprint}:{code_digest()}"
        self.folder = root / f"transfer-{_digest(identity, faces, text=text)[:32]}"

    def path(self, pose: np.ndarray) -> Path:
        """Where the output for input frame ``pose`` ``(V, 3)`` is kept."""
        return self.folder / f"{_digest(pose)[:32]}.npy"

    def load(self, pose: np.ndarray) -> np.ndarray | None:
        """The cached output for ``pose``, or ``None`` (a damaged entry counts as none)."""
        path = self.path(pose)
        if not path.exists():
            return None
        try:
            out = np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            return None
        return out if out.shape == pose.shape else None

    def save(self, pose: np.ndarray, output: np.ndarray) -> Path:
        """Write the output for ``pose`` atomically; returns the entry's path."""
        data = npy_bytes(np.asarray(output, dtype=np.float32))
        return atomic_write_bytes(self.path(pose), data, force=True)
