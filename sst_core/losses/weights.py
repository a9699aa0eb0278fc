"""The paper's loss weights (Eq. 1)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class LossWeights:
    r"""Weights :math:`\vartheta` of the generator loss.

    :math:`L_g = \vartheta_{adver} L_{adver} + \vartheta_{rec} L_{rec}
    + \vartheta_{edge} L_{edge} + \vartheta_{dist} L_{dist}`; the defaults are the paper's.

    Attributes
    ----------
    adversarial : float
        Weight of :func:`generator_adversarial_loss` in the generator's loss. Setting it
        to 0 removes D's signal from G but still trains D; the paper's variant without D
        is ``TrainConfig.discriminator = False`` (``sst-train --no-discriminator``).
    reconstruction : float
        Weight of :func:`reconstruction_loss`.
    edge : float
        Weight of :func:`edge_loss`.
    distance : float
        Weight of :func:`distance_loss`.
    """

    adversarial: float = 0.1
    reconstruction: float = 2.0
    edge: float = 0.5
    distance: float = 2.0
