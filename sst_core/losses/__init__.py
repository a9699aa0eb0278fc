"""Generator and discriminator losses of the paper, one family per module."""

from .adversarial import discriminator_loss, generator_adversarial_loss
from .distance import distance_loss
from .edge import edge_loss
from .reconstruction import reconstruction_loss
from .weights import LossWeights

__all__ = [
    "LossWeights",
    "discriminator_loss",
    "distance_loss",
    "edge_loss",
    "generator_adversarial_loss",
    "reconstruction_loss",
]
