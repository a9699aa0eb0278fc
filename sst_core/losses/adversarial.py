"""L_adver and L_d: the GAN losses, on discriminator logits."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ._common import check_same_shape, reduce_batch


def _bce_per_sample(logits: torch.Tensor, label: float) -> torch.Tensor:
    """Binary cross-entropy of ``logits`` (B, ...) against a constant label, mean per sample."""
    if not torch.is_tensor(logits) or logits.ndim == 0:
        raise ValueError("logits must be a tensor with a leading batch axis (B, ...)")
    if not logits.dtype.is_floating_point:
        raise ValueError(f"logits must be floating point, got dtype {logits.dtype}")
    flat = logits.reshape(logits.shape[0], math.prod(logits.shape[1:]))  # (B, K)
    bce = F.binary_cross_entropy_with_logits(
        flat, torch.full_like(flat, label), reduction="none"
    )  # (B, K)
    return bce.sum(dim=-1) / max(flat.shape[1], 1)  # (B,)


def generator_adversarial_loss(fake_logits: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    r"""Generator's adversarial loss :math:`\mathcal{L}_{adver} = \mathrm{BCE}(D(G(x)), 1)`.

    Computed from logits with :func:`torch.nn.functional.binary_cross_entropy_with_logits`
    (stable for any logit, unlike a sigmoid followed by a log).

    Parameters
    ----------
    fake_logits : torch.Tensor
        Discriminator logits for generated shapes, shape ``(B,)`` or ``(B, ...)``; extra
        axes are averaged per sample.
    reduction : {"mean", "sum", "none"}, default "mean"
        How to combine the ``B`` per-sample losses; ``"none"`` returns shape ``(B,)``.

    Returns
    -------
    torch.Tensor
        Scalar, or ``(B,)`` for ``reduction="none"``; an empty batch gives 0.

    Raises
    ------
    ValueError
        On a bad ``reduction`` or a 0-d / non-floating ``fake_logits``.
    """
    return reduce_batch(_bce_per_sample(fake_logits, 1.0), reduction)


def discriminator_loss(
    real_logits: torch.Tensor, fake_logits: torch.Tensor, reduction: str = "mean"
) -> torch.Tensor:
    r"""Discriminator loss :math:`\mathcal{L}_d = \mathrm{BCE}(D(y), 1) + \mathrm{BCE}(D(G(x)), 0)`.

    Pass ``fake_logits`` computed from detached generator outputs so this loss does not
    reach the generator.

    Parameters
    ----------
    real_logits : torch.Tensor
        Logits for ground-truth shapes, shape ``(B, ...)``.
    fake_logits : torch.Tensor
        Logits for generated shapes, same shape as ``real_logits``.
    reduction : {"mean", "sum", "none"}, default "mean"
        How to combine the ``B`` per-sample losses (real term plus fake term of sample
        ``b``); ``"none"`` returns shape ``(B,)``.

    Returns
    -------
    torch.Tensor
        Scalar, or ``(B,)`` for ``reduction="none"``; an empty batch gives 0.

    Raises
    ------
    ValueError
        On a bad ``reduction``, mismatched shapes, or 0-d / non-floating logits.
    """
    per_real = _bce_per_sample(real_logits, 1.0)  # (B,)
    per_fake = _bce_per_sample(fake_logits, 0.0)  # (B,)
    check_same_shape("real_logits", real_logits, "fake_logits", fake_logits)
    return reduce_batch(per_real + per_fake, reduction)
