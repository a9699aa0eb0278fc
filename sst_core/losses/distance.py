r"""L_dist: the dense vertex distance matrix of the output against the ground truth's.

The matrices are ``(V, V)``: at 12,272 vertices one float32 matrix is 600 MB and autograd
would keep several.  :func:`distance_loss` therefore never builds them whole.  It walks
the upper triangle in blocks of ``chunk`` rows; when a gradient is needed each block runs
under :func:`torch.utils.checkpoint.checkpoint`, which keeps only the block's scalar
result and recomputes the block in the backward pass.  Peak memory is then one block's
temporaries instead of ``O(B V^2)``, for roughly one extra forward pass of compute.
``max_vertices`` trades exactness for speed by subsampling vertices (an unbiased
estimate of the same mean).

Measured on 2 shared CPU cores, float32, ``B = 1``, ``V = 12,272``, default ``chunk``
(341 rows a block): forward plus backward in 3 to 8 s, peak resident memory 0.35 to
0.4 GiB above the process's baseline (``ru_maxrss``).  One block over the whole matrix
needs 0.86 GiB already at ``V = 6,000`` and grows as ``V^2`` (about 3.6 GiB at 12,272).
"""

from __future__ import annotations

import torch
from torch.utils.checkpoint import checkpoint

from ._common import check_same_shape, check_verts, reduce_batch

# Pair elements per block when ``chunk`` is None: 2**22 keeps a block near 160 MB.
_AUTO_BLOCK = 2**22


def _block_sq_diff(pred: torch.Tensor, target: torch.Tensor, start: int, stop: int) -> torch.Tensor:
    """Sum of squared distance differences over rows ``[start, stop)`` of the upper triangle.

    Distances use :func:`torch.cdist` without its Gram-matrix shortcut: exact near zero
    (the shortcut loses about 1e-3 of a unit to cancellation), and the zero-distance
    diagonal gets a zero gradient instead of ``nan``.

    Returns
    -------
    torch.Tensor
        Shape ``(B,)``.
    """
    mode = "donot_use_mm_for_euclid_dist"
    d_pred = torch.cdist(
        pred[:, start:stop], pred[:, start:], compute_mode=mode
    )  # (B, R, V - start)
    d_gt = torch.cdist(
        target[:, start:stop], target[:, start:], compute_mode=mode
    )  # (B, R, V - start)
    rows = torch.arange(stop - start, device=pred.device)
    cols = torch.arange(pred.shape[1] - start, device=pred.device)
    upper = cols[None, :] > rows[:, None]  # (R, V - start), strictly above the diagonal
    sq = (d_pred - d_gt).square() * upper  # (B, R, V - start)
    return sq.sum(dim=(1, 2))  # (B,)


def distance_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    reduction: str = "mean",
    max_vertices: int | None = None,
    generator: torch.Generator | None = None,
    chunk: int | None = None,
) -> torch.Tensor:
    r"""Dense distance-matrix loss, the paper's :math:`\mathcal{L}_{dist}`.

    With :math:`U = \mathrm{cdist}(\tilde V, \tilde V)` and
    :math:`U^{gt} = \mathrm{cdist}(V, V)`, per sample
    :math:`\frac{2}{V(V-1)} \sum_{i<j} (U_{ij} - U^{gt}_{ij})^2`.

    Parameters
    ----------
    pred : torch.Tensor
        Generated vertices, shape ``(B, V, 3)``.
    target : torch.Tensor
        Ground-truth vertices in the same order, shape ``(B, V, 3)``.
    reduction : {"mean", "sum", "none"}, default "mean"
        How to combine the ``B`` per-sample losses; ``"none"`` returns shape ``(B,)``.
    max_vertices : int, optional
        If given and smaller than ``V``, use only this many vertices, drawn without
        replacement (the same indices for ``pred``, ``target`` and every sample).  The
        result is an unbiased estimate of the full loss; ``None`` uses all vertices.
    generator : torch.Generator, optional
        CPU generator for the subsample, for reproducible draws.
    chunk : int, optional
        Rows of the distance matrix per block.  The result is exact and the same for
        any value; smaller blocks use less memory.  ``None`` picks the largest block of
        at most ``2**22`` pair elements per batch.

    Returns
    -------
    torch.Tensor
        Scalar, or ``(B,)`` for ``reduction="none"``.  ``V < 2`` gives 0 per sample; an
        empty batch gives 0 for ``"mean"`` and ``"sum"``.

    Raises
    ------
    ValueError
        On a bad ``reduction``, mismatched shapes, or a non-positive ``max_vertices`` or
        ``chunk``.

    Notes
    -----
    Memory and time at ``V = 12,272`` are in this module's docstring.
    """
    check_verts("pred", pred)
    check_verts("target", target)
    check_same_shape("pred", pred, "target", target)
    reduce_batch(pred.new_zeros(0), reduction)  # validates reduction before the work
    if max_vertices is not None and max_vertices < 1:
        raise ValueError(f"max_vertices must be a positive integer, got {max_vertices}")
    if chunk is not None and chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk}")

    n_verts = pred.shape[1]
    if max_vertices is not None and max_vertices < n_verts:
        idx = torch.randperm(n_verts, generator=generator)[:max_vertices].to(pred.device)
        pred, target = pred[:, idx], target[:, idx]  # (B, M, 3)
        n_verts = max_vertices
    if chunk is None:
        chunk = max(1, _AUTO_BLOCK // max(pred.shape[0] * n_verts, 1))

    starts = range(0, n_verts, chunk)
    use_checkpoint = (
        len(starts) > 1 and torch.is_grad_enabled() and (pred.requires_grad or target.requires_grad)
    )
    total = pred.sum(dim=(1, 2)) * 0.0  # (B,), keeps the graph when there are no pairs
    for start in starts:
        stop = min(start + chunk, n_verts)
        if use_checkpoint:
            block = checkpoint(_block_sq_diff, pred, target, start, stop, use_reentrant=False)
        else:
            block = _block_sq_diff(pred, target, start, stop)
        total = total + block  # (B,)
    n_pairs = n_verts * (n_verts - 1) // 2
    return reduce_batch(total / max(n_pairs, 1), reduction)
