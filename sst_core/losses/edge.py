"""L_edge: edge lengths of the generated mesh against those of the identity mesh."""

from __future__ import annotations

import torch

from ._common import check_same_shape, check_verts, reduce_batch

EDGE_MODES = ("relative", "squared")


def edge_lengths(verts: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """Euclidean length of every edge.

    Parameters
    ----------
    verts : torch.Tensor
        Vertices, shape ``(B, V, 3)``.
    edges : torch.Tensor
        Vertex index pairs, shape ``(E, 2)``, int64.

    Returns
    -------
    torch.Tensor
        Lengths, shape ``(B, E)``.
    """
    return torch.linalg.vector_norm(verts[:, edges[:, 0]] - verts[:, edges[:, 1]], dim=-1)


def edge_loss(
    pred: torch.Tensor,
    reference: torch.Tensor,
    edges: torch.Tensor,
    reduction: str = "mean",
    mode: str = "relative",
    eps: float = 1e-12,
) -> torch.Tensor:
    r"""Edge-length regulariser, the paper's :math:`\mathcal{L}_{edge}`.

    The paper compares the output's edges with the identity mesh's over each vertex's
    one-ring; every one-ring edge is a mesh edge, so the sum runs over the unique edges
    (see :func:`sst_core.geometry.mesh_edges`).  Per sample, with
    :math:`\ell_e` and :math:`r_e` the lengths of edge :math:`e` in ``pred`` and
    ``reference``:

    * ``mode="relative"`` (NPT's form, default): :math:`\frac{1}{E}\sum_e |\ell_e / r_e - 1|`,
      scale-free, so a loss value means the same on any mesh size;
    * ``mode="squared"``: :math:`\frac{1}{E}\sum_e (\ell_e - r_e)^2`, in square metres.

    Parameters
    ----------
    pred : torch.Tensor
        Generated vertices, shape ``(B, V, 3)``.
    reference : torch.Tensor
        Identity-mesh vertices with the same connectivity, shape ``(B, V, 3)``.
    edges : torch.Tensor
        Unique vertex index pairs, shape ``(E, 2)``, integer, on the vertices' device.
    reduction : {"mean", "sum", "none"}, default "mean"
        How to combine the ``B`` per-sample losses; ``"none"`` returns shape ``(B,)``.
    mode : {"relative", "squared"}, default "relative"
        Which penalty, see above.
    eps : float, default 1e-12
        Lower bound on reference lengths in ``"relative"`` mode, so a degenerate
        reference edge gives a large finite penalty instead of ``inf``.

    Returns
    -------
    torch.Tensor
        Scalar, or ``(B,)`` for ``reduction="none"``.  ``E == 0`` gives 0 per sample; an
        empty batch gives 0 for ``"mean"`` and ``"sum"``.

    Raises
    ------
    ValueError
        On a bad ``reduction`` or ``mode``, mismatched vertex shapes, ``edges`` not
        ``(E, 2)`` integer, or an edge index outside ``[0, V)``.
    """
    check_verts("pred", pred)
    check_verts("reference", reference)
    check_same_shape("pred", pred, "reference", reference)
    if mode not in EDGE_MODES:
        raise ValueError(f"mode must be one of {', '.join(map(repr, EDGE_MODES))}, got {mode!r}")
    if not torch.is_tensor(edges) or edges.ndim != 2 or edges.shape[1] != 2:
        shape = tuple(edges.shape) if hasattr(edges, "shape") else type(edges).__name__
        raise ValueError(f"edges must be a tensor of shape (E, 2), got {shape}")
    if edges.dtype.is_floating_point or edges.dtype == torch.bool:
        raise ValueError(f"edges must be integer indices, got dtype {edges.dtype}")
    edges = edges.long()
    n_verts = pred.shape[1]
    if edges.numel() and (edges.min() < 0 or edges.max() >= n_verts):
        raise ValueError(f"edges index vertices outside [0, {n_verts})")
    len_pred = edge_lengths(pred, edges)  # (B, E)
    len_ref = edge_lengths(reference, edges)  # (B, E)
    if mode == "relative":
        per_edge = (len_pred / len_ref.clamp_min(eps) - 1.0).abs()  # (B, E)
    else:
        per_edge = (len_pred - len_ref).square()  # (B, E)
    per_sample = per_edge.sum(dim=-1) / max(edges.shape[0], 1)  # (B,)
    return reduce_batch(per_sample, reduction)
