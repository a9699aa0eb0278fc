"""The corpus"s characters: training identities, unseen validation ones, detailed ones.

Training identities are a Latin-hypercube sample of the phenotype space (deterministic
from a seed). Validation identities are hand-placed at the extremes of that space, each
named after what makes it extreme. Detail identities add anny local changes and garment
offsets, which lie outside the phenotype space the network is trained on, and still have
exact ground truth in every pose.
"""

from __future__ import annotations

import numpy as np

from sst_core.body import PHENOTYPE_KEYS, Garment, Identity

# Where training samples each phenotype; "age" 0.5 is a young adult, 1.0 an old one,
# ~0.38 a teenager (anny"s age anchors are baby, child, young, old).
TRAIN_RANGES = {
    "gender": (0.0, 1.0),
    "age": (0.40, 1.0),
    "muscle": (0.0, 1.0),
    "weight": (0.0, 1.0),
    "height": (0.05, 0.95),
    "proportions": (0.15, 0.85),
}


def phenotype(gender, age, muscle, weight, height, proportions) -> dict:
    """A phenotype dict from its six values, in :data:`PHENOTYPE_KEYS` order."""
    return dict(zip(PHENOTYPE_KEYS, (gender, age, muscle, weight, height, proportions)))


VALIDATION_IDENTITIES = (
    Identity("val_heavy", phenotype(0.35, 0.6, 0.35, 1.0, 0.5, 0.45)),
    Identity("val_thin", phenotype(0.7, 0.5, 0.3, 0.0, 0.6, 0.55)),
    Identity("val_muscular", phenotype(0.95, 0.55, 1.0, 0.65, 0.65, 0.5)),
    Identity("val_short", phenotype(0.3, 0.65, 0.5, 0.55, 0.03, 0.4)),
    Identity("val_tall", phenotype(0.8, 0.5, 0.55, 0.4, 0.97, 0.6)),
    Identity("val_female", phenotype(0.0, 0.5, 0.45, 0.5, 0.45, 0.5)),
    Identity("val_male", phenotype(1.0, 0.52, 0.6, 0.5, 0.55, 0.5)),
    Identity("val_older", phenotype(0.6, 1.0, 0.3, 0.6, 0.4, 0.45)),
    Identity("val_teen", phenotype(0.45, 0.38, 0.4, 0.35, 0.5, 0.5)),
)

DETAIL_IDENTITIES = (
    Identity(
        "detail_hoodie_backpack",
        phenotype(0.8, 0.5, 0.5, 0.6, 0.6, 0.5),
        local_changes={"stomach-pregnant-incr": 0.4, "measure-neck-circ-incr": 0.5},
        garments=(
            Garment("hood", 0.05),
            Garment("backpack", 0.09),
            Garment("shirt", 0.02),
        ),
    ),
    Identity(
        "detail_skirt",
        phenotype(0.1, 0.55, 0.4, 0.45, 0.45, 0.6),
        local_changes={"hip-scale-horiz-incr": 0.5, "buttocks-volume-incr": 0.6},
        garments=(Garment("skirt", 0.07),),
    ),
    Identity(
        "detail_loose_shirt",
        phenotype(0.6, 0.7, 0.3, 0.75, 0.35, 0.4),
        local_changes={"measure-upperarm-circ-incr": 0.6, "torso-scale-horiz-incr": 0.4},
        garments=(Garment("shirt", 0.035),),
    ),
    Identity(
        "detail_long_legs",
        phenotype(0.4, 0.45, 0.6, 0.3, 0.7, 0.7),
        local_changes={
            "upperlegs-height-incr": 0.7,
            "lowerlegs-height-incr": 0.5,
            "head-scale-vert-incr": -0.4,
        },
        garments=(
            Garment("shirt", 0.02),
            Garment("backpack", 0.06),
        ),
    ),
)


def training_identities(count: int = 36, seed: int = 0) -> tuple:
    """A Latin-hypercube sample of :data:`TRAIN_RANGES`, deterministic from ``seed``.

    Parameters
    ----------
    count : int
        Number of identities.
    seed : int
        Seed of the sample.

    Returns
    -------
    tuple of Identity
        Named ``train_00``, ``train_01``, ...
    """
    rng = np.random.default_rng(seed)
    columns = []
    for key in PHENOTYPE_KEYS:
        low, high = TRAIN_RANGES[key]
        strata = (rng.permutation(count) + rng.random(count)) / count
        columns.append(low + (high - low) * strata)
    values = np.round(np.stack(columns, axis=1), 4)  # (count, 6)
    return tuple(
        Identity(f"train_{i:02d}", dict(zip(PHENOTYPE_KEYS, map(float, row))))
        for i, row in enumerate(values)
    )
