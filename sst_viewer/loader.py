"""The explorer's inputs: read and check the meshes, run the model once, cache its output.

The output of a sequence is cached on disk under a key made of the vertex data actually
used (identity, every input frame, the faces) and the checkpoint's fingerprint, so that
re-opening the same inputs with the same model skips the network entirely, while any
change to a mesh or to the checkpoint recomputes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sst_core.errors import InputError
from sst_core.io import atomic_write_bytes, read_mesh, read_sequence

CACHE_VERSION = b"sst-view transfer cache v1"

# transfer_fn(identity (V, 3), poses (T, V, 3), progress) -> output (T, V, 3), where
# progress(n_done) is called with the number of frames finished so far
TransferFn = Callable[[np.ndarray, np.ndarray, Callable[[int], None]], np.ndarray]


@dataclasses.dataclass
class ViewerData:
    """Everything the explorer shows, in metres.

    Attributes
    ----------
    identity : np.ndarray
        The identity mesh's vertices, ``(V, 3)`` float32.
    poses : np.ndarray
        Input (posed) frames, ``(T, V, 3)`` float32.
    output : np.ndarray
        Model output per frame, ``(T, V, 3)`` float32.
    gt : np.ndarray or None
        Ground truth per frame, ``(T, V, 3)`` float32, when given.
    faces : np.ndarray
        Shared triangles, ``(F, 3)`` int64.
    frame_names : tuple of str
        Input frame file names, for the frame counter.
    """

    identity: np.ndarray  # (V, 3)
    poses: np.ndarray  # (T, V, 3)
    output: np.ndarray  # (T, V, 3)
    gt: np.ndarray | None  # (T, V, 3)
    faces: np.ndarray  # (F, 3)
    frame_names: tuple

    @staticmethod
    def from_inputs(inputs: "Inputs", output: np.ndarray) -> "ViewerData":
        """Checked inputs and the model's output for them (:func:`run_transfer`)."""
        return ViewerData(
            identity=inputs.identity,
            poses=inputs.poses,
            output=output,
            gt=inputs.gt,
            faces=inputs.faces,
            frame_names=inputs.frame_names,
        )

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return len(self.poses)

    @property
    def n_vertices(self) -> int:
        """Vertices per mesh ``V``."""
        return self.identity.shape[0]


@dataclasses.dataclass
class Inputs:
    """Checked input meshes before the model runs (see :func:`load_inputs`)."""

    identity: np.ndarray  # (V, 3)
    poses: np.ndarray  # (T, V, 3)
    gt: np.ndarray | None  # (T, V, 3)
    faces: np.ndarray  # (F, 3)
    frame_names: tuple


def default_cache_dir() -> Path:
    """``$SST_CACHE/viewer``, else ``~/.cache/sst/viewer`` (next to the demo's cache)."""
    return Path(os.environ.get("SST_CACHE", Path.home() / ".cache" / "sst")) / "viewer"


def load_inputs(
    identity_path, seq_dir, gt_dir=None, *, expect_vertices: int | None = None
) -> Inputs:
    """Read the identity, the input sequence and optional ground truth, and check them.

    Parameters
    ----------
    identity_path : str or os.PathLike
        One mesh file.
    seq_dir, gt_dir : str or os.PathLike
        Folders of one mesh per frame, in file-name order; ``gt_dir`` must have as many
        frames as ``seq_dir``.
    expect_vertices : int, optional
        The model's vertex count; every mesh must have it.

    Returns
    -------
    Inputs

    Raises
    ------
    sst_core.errors.InputError
        A missing or unreadable file, a vertex count or topology that does not match, or
        ground truth with a different number of frames.
    """
    identity = read_mesh(identity_path, expect_vertices=expect_vertices)
    expect = {
        "expect_vertices": identity.vertices.shape[0],
        "expected_by": f"the identity {Path(identity_path).name} has",
    }
    seq = read_sequence(seq_dir, **expect)
    if not np.array_equal(seq.faces, identity.faces):
        raise InputError(seq_dir, f"its faces differ from those of {identity_path}")
    gt = None
    if gt_dir is not None:
        gt_seq = read_sequence(gt_dir, **expect)
        if len(gt_seq.vertices) != len(seq.vertices):
            raise InputError(
                gt_dir, f"has {len(gt_seq.vertices)} frames; {seq_dir} has {len(seq.vertices)}"
            )
        gt = gt_seq.vertices.astype(np.float32)
    return Inputs(
        identity=identity.vertices.astype(np.float32),
        poses=seq.vertices.astype(np.float32),
        gt=gt,
        faces=seq.faces,
        frame_names=tuple(Path(p).name for p in seq.paths),
    )


def cache_key(inputs: Inputs, fingerprint: str) -> str:
    """Hex digest of the identity, the input frames, the faces and the model fingerprint."""
    h = hashlib.sha256(CACHE_VERSION)
    for array in (inputs.identity, inputs.poses, inputs.faces):
        h.update(str((array.dtype, array.shape)).encode())
        h.update(np.ascontiguousarray(array).tobytes())
    h.update(fingerprint.encode())
    return h.hexdigest()


def run_transfer(
    inputs: Inputs,
    transfer_fn: TransferFn,
    fingerprint: str,
    cache_dir=None,
    progress: bool = True,
) -> np.ndarray:
    """The model output for every frame, from the cache when the same run was done before.

    Parameters
    ----------
    inputs : Inputs
        From :func:`load_inputs`.
    transfer_fn : callable
        ``transfer_fn(identity (V, 3), poses (T, V, 3), progress) -> (T, V, 3)``; see
        :func:`model_transfer_fn` for the network.
    fingerprint : str
        Identifies the model (the checkpoint's sha256); part of the cache key.
    cache_dir : str or os.PathLike, optional
        Where outputs are cached; :func:`default_cache_dir` when omitted.
    progress : bool
        Show a progress bar on stderr while the model runs.

    Returns
    -------
    np.ndarray
        ``(T, V, 3)`` float32.
    """
    path = Path(cache_dir or default_cache_dir()) / f"transfer-{cache_key(inputs, fingerprint)}.npy"
    expected = inputs.poses.shape
    if path.exists():
        try:
            cached = np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            cached = None  # a damaged cache entry is recomputed and replaced
        if cached is not None and cached.shape == expected:
            return cached
    with tqdm(
        total=len(inputs.poses), desc="transfer", unit="frame", disable=not progress
    ) as bar:

        def report(n_done: int) -> None:
            bar.update(n_done - bar.n)

        output = np.asarray(transfer_fn(inputs.identity, inputs.poses, report), dtype=np.float32)
        report(len(inputs.poses))
    if output.shape != expected:
        raise ValueError(f"transfer returned shape {output.shape}, expected {expected}")
    buffer = io.BytesIO()
    np.save(buffer, output, allow_pickle=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buffer.getvalue(), force=True)
    return output


def model_transfer_fn(model, faces: np.ndarray, batch_size: int = 8) -> TransferFn:
    """Wrap :func:`sst_core.transfer` on ``model`` as a :data:`TransferFn` for meshes of ``faces``."""
    from sst_core.transfer import transfer

    def run(identity, poses, progress):
        return transfer(
            model, identity, poses, batch_size=batch_size, progress=progress, faces=faces
        )

    return run
