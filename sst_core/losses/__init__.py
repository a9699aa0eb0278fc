"""The paper's losses, one family per module, and the objectives that weigh them."""

from .adversarial import discriminator_loss, generator_adversarial_loss
from .distance import distance_loss
from .edge import edge_loss
from .objectives import generator_losses, npt_losses
from .reconstruction import reconstruction_loss
from .weights import LossWeights

__all__ = [
    "LossWeights",
    "discriminator_loss",
    "distance_loss",
    "edge_loss",
    "generator_adversarial_loss",
    "generator_losses",
    "npt_losses",
    "reconstruction_loss",
]
