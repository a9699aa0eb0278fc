"""Argument checks and the batch reduction shared by every loss in this package."""

from __future__ import annotations

import torch

REDUCTIONS = ("mean", "sum", "none")


def check_reduction(reduction: str) -> None:
    """Raise ``ValueError`` unless ``reduction`` is one of :data:`REDUCTIONS`."""
    if reduction not in REDUCTIONS:
        raise ValueError(
            f"reduction must be one of {', '.join(map(repr, REDUCTIONS))}, got {reduction!r}"
        )


def check_verts(name: str, verts: torch.Tensor) -> None:
    """Raise ``ValueError`` unless ``verts`` is a floating ``(B, V, 3)`` tensor."""
    if not torch.is_tensor(verts):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(verts).__name__}")
    if verts.ndim != 3 or verts.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, V, 3), got {tuple(verts.shape)}")
    if not verts.dtype.is_floating_point:
        raise ValueError(f"{name} must be floating point, got dtype {verts.dtype}")


def check_same_shape(a_name: str, a: torch.Tensor, b_name: str, b: torch.Tensor) -> None:
    """Raise ``ValueError`` unless ``a`` and ``b`` have the same shape."""
    if a.shape != b.shape:
        raise ValueError(
            f"{a_name} and {b_name} must have the same shape, "
            f"got {tuple(a.shape)} and {tuple(b.shape)}"
        )


def reduce_batch(per_sample: torch.Tensor, reduction: str) -> torch.Tensor:
    """Reduce per-sample losses over the batch.

    Parameters
    ----------
    per_sample : torch.Tensor
        Loss of each sample, shape ``(B,)``.
    reduction : {"mean", "sum", "none"}
        ``"mean"`` averages over the batch (an empty batch gives 0, not NaN), ``"sum"``
        sums, ``"none"`` returns ``per_sample`` unchanged.

    Returns
    -------
    torch.Tensor
        A scalar, or ``(B,)`` for ``"none"``.
    """
    check_reduction(reduction)
    if reduction == "none":
        return per_sample
    total = per_sample.sum()
    if reduction == "sum":
        return total
    return total / max(per_sample.shape[0], 1)
