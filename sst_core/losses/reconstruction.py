"""L_rec: squared Euclidean distance between the generated and the ground-truth vertices."""

from __future__ import annotations

import torch

from ._common import check_same_shape, check_verts, reduce_batch


def reconstruction_loss(
    pred: torch.Tensor, target: torch.Tensor, reduction: str = "mean"
) -> torch.Tensor:
    r"""Mean squared vertex distance, the paper's :math:`\mathcal{L}_{rec}`.

    Per sample, :math:`\frac{1}{V}\sum_v \lVert \tilde v_v - v_v \rVert^2`.

    Parameters
    ----------
    pred : torch.Tensor
        Generated vertices, shape ``(B, V, 3)``.
    target : torch.Tensor
        Ground-truth vertices in the same order, shape ``(B, V, 3)``.
    reduction : {"mean", "sum", "none"}, default "mean"
        How to combine the ``B`` per-sample losses; ``"none"`` returns shape ``(B,)``.

    Returns
    -------
    torch.Tensor
        Scalar, or ``(B,)`` for ``reduction="none"``.  A sample with ``V == 0``
        contributes 0; an empty batch gives 0 for ``"mean"`` and ``"sum"``.

    Raises
    ------
    ValueError
        On a bad ``reduction`` or shapes that are not matching ``(B, V, 3)``.
    """
    check_verts("pred", pred)
    check_verts("target", target)
    check_same_shape("pred", pred, "target", target)
    sq = (pred - target).square().sum(dim=-1)  # (B, V)
    per_sample = sq.sum(dim=-1) / max(pred.shape[1], 1)  # (B,)
    return reduce_batch(per_sample, reduction)
