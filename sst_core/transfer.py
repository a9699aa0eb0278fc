"""Transfer an identity's body shape onto posed frames: the public inference API.

The identity's AdaIN modulations are computed once per sequence; frames stream through
the network in batches, so memory is bounded by the batch, not the sequence length.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
import torch

from sst_core.checkpoint import load_checkpoint
from sst_core.errors import InputError
from sst_core.model import Generator, centre_xy

PRETRAINED = "sst_pretrained.pt"


def pretrained_path() -> Path:
    """Where the shipped checkpoint lies inside the package."""
    return Path(str(resources.files("sst_core") / "assets" / PRETRAINED))


def load_pretrained(device: str | torch.device = "cpu") -> Generator:
    """The shipped model (trained on the default corpus, topology ``notoes``)."""
    return load_checkpoint(pretrained_path(), device=device)


def check_topology(model: Generator, n_vertices: int, path=None) -> None:
    """Raise :class:`InputError` when meshes do not have the model's vertex count."""
    expected = getattr(model, "n_vertices", None)
    if expected is not None and n_vertices != expected:
        raise InputError(
            path,
            f"has {n_vertices:,} vertices; the model expects {expected:,} "
            f"(topology {getattr(model, 'topology', '?')})",
        )


def _device_of(model: Generator, device) -> torch.device:
    return torch.device(device) if device is not None else next(model.parameters()).device


@torch.no_grad()
def transfer_stream(
    model: Generator,
    identity_vertices,
    frames: Iterable,
    batch_size: int = 8,
    device=None,
) -> Iterator[np.ndarray]:
    """Yield one ``(V, 3)`` output per ``(V, 3)`` input frame, in order.

    Parameters
    ----------
    model : Generator
        A loaded model (:func:`load_pretrained`, :func:`load_checkpoint`).
    identity_vertices : array-like
        The target identity, ``(V, 3)`` metres.
    frames : iterable of array-like
        Posed frames ``(V, 3)``; read lazily, ``batch_size`` at a time.
    batch_size : int
        Frames per forward pass.
    device : str or torch.device, optional
        Where to run; defaults to the model's device.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    device = _device_of(model, device)
    model = model.to(device).eval()
    identity = torch.as_tensor(np.asarray(identity_vertices, dtype=np.float32), device=device)[None]
    check_topology(model, identity.shape[1])
    style = model.style(identity - centre_xy(identity))  # once per sequence
    pending = []
    for frame in frames:
        pending.append(np.asarray(frame, dtype=np.float32))
        if len(pending) == batch_size:
            yield from _run(model, style, pending, device)
            pending = []
    if pending:
        yield from _run(model, style, pending, device)


def _run(model: Generator, style: list, frames: list, device) -> Iterator[np.ndarray]:
    pose = torch.as_tensor(np.stack(frames), device=device)  # (b, V, 3)
    if pose.shape[1] != style[0][0][0].shape[-1]:
        raise ValueError(
            f"frames have {pose.shape[1]} vertices, the identity {style[0][0][0].shape[-1]}"
        )
    out = model.deform(pose, style).float().cpu().numpy()
    yield from out


def transfer(
    model: Generator,
    identity_vertices,
    pose_vertices,
    batch_size: int = 8,
    device=None,
    progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Give posed frames the identity's body shape.

    Parameters
    ----------
    model : Generator
        A loaded model.
    identity_vertices : array-like
        ``(V, 3)`` metres, Z up, feet at z=0.
    pose_vertices : array-like
        ``(T, V, 3)`` (or ``(V, 3)`` for one frame) in the same vertex order.
    batch_size : int
        Frames per forward pass.
    device : str or torch.device, optional
        Where to run.
    progress : callable, optional
        Called with the number of frames done after each frame.

    Returns
    -------
    numpy.ndarray
        ``(T, V, 3)`` float32 (``(V, 3)`` for a single frame).

    Examples
    --------
    >>> model = load_pretrained()                             # doctest: +SKIP
    >>> out = transfer(model, identity, frames)               # doctest: +SKIP
    """
    poses = np.asarray(pose_vertices, dtype=np.float32)
    single = poses.ndim == 2
    poses = poses[None] if single else poses
    if poses.ndim != 3 or poses.shape[-1] != 3:
        raise ValueError(f"pose_vertices must be (T, V, 3), got {poses.shape}")
    out = np.empty_like(poses)
    for t, frame in enumerate(transfer_stream(model, identity_vertices, poses, batch_size, device)):
        out[t] = frame
        if progress is not None:
            progress(t + 1)
    return out[0] if single else out
