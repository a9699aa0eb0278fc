"""The generator's training objectives: the paper's weighted sum, and NPT's published loss.

Units: reconstruction and distance terms are measured in centimetres squared. For
reconstruction this keeps, with the paper's weight 2.0, the balance it had in the
authors' code (a sum of squares in metres over SMPL's 6,890 vertices is close to a mean
in cm²). It does *not* for the distance term: the authors' is a mean over vertex pairs
in square metres, so here it weighs about 10⁴ times more against the others than there
(a departure, listed in the README's Table 1). The edge term is a ratio and the
adversarial terms are BCE.
"""

from __future__ import annotations

import torch

from .adversarial import generator_adversarial_loss
from .distance import distance_loss
from .edge import edge_loss
from .reconstruction import reconstruction_loss
from .weights import LossWeights

CM2 = 1e4  # m² -> cm²
NPT_EDGE_WEIGHT = 0.0005  # NPT's published weight of its edge-ratio term


def generator_losses(
    pred: torch.Tensor,
    batch,
    fake_logits: torch.Tensor | None,
    weights: LossWeights,
    dist_vertices: int,
    generator: torch.Generator,
) -> dict:
    """Every term of the paper's generator loss and their weighted total (``"total"``).

    Parameters
    ----------
    pred : torch.Tensor
        Generated vertices, ``(B, S, 3)``.
    batch : sst_core.batches.Batch
        The step's inputs: ``gt (B, S, 3)``, ``identity (B, S, C)`` (xyz first) and
        ``edges (E, 2)`` into the subset.
    fake_logits : torch.Tensor or None
        The discriminator's logits on ``pred``; None trains without the adversarial term.
    weights : LossWeights
        The terms' weights.
    dist_vertices : int
        Vertices the distance-matrix term samples.
    generator : torch.Generator
        Draws that sample.

    Returns
    -------
    dict
        ``rec`` and ``dist`` (cm²), ``edge``, ``adv`` (with ``fake_logits``) and ``total``,
        each a scalar tensor.
    """
    terms = {
        "rec": CM2 * reconstruction_loss(pred, batch.gt),
        "edge": edge_loss(pred, batch.identity[..., :3], batch.edges),
        "dist": CM2
        * distance_loss(pred, batch.gt, max_vertices=dist_vertices, generator=generator),
    }
    total = weights.reconstruction * terms["rec"] + weights.edge * terms["edge"]
    total = total + weights.distance * terms["dist"]
    if fake_logits is not None:
        terms["adv"] = generator_adversarial_loss(fake_logits)
        total = total + weights.adversarial * terms["adv"]
    terms["total"] = total
    return terms


def npt_losses(pred: torch.Tensor, batch) -> dict:
    """Neural Pose Transfer's published loss: coordinate MSE (m²) + 0.0005 edge ratio.

    Parameters
    ----------
    pred : torch.Tensor
        Generated vertices, ``(B, S, 3)``.
    batch : sst_core.batches.Batch
        As for :func:`generator_losses`.

    Returns
    -------
    dict
        ``rec`` (the MSE per coordinate, in cm², for the log), ``edge`` and ``total``
        (in m², the published weighting).
    """
    terms = {
        "rec": CM2 * reconstruction_loss(pred, batch.gt) / 3.0,  # per coordinate, in cm²
        "edge": edge_loss(pred, batch.identity[..., :3], batch.edges),
    }
    mse_m2 = reconstruction_loss(pred, batch.gt) / 3.0
    terms["total"] = mse_m2 + NPT_EDGE_WEIGHT * terms["edge"]
    return terms
