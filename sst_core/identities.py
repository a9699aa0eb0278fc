"""The corpus's characters: training identities, unseen validation ones, detailed ones.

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
# ~0.38 a teenager (anny's age anchors are baby, child, young, old).
TRAIN_RANGES = {
    "gender": (0.0, 1.0),
    "age": (0.40, 1.0),
    "muscle": (0.0, 1.0),
    "weight": (0.0, 1.0),
    "height": (0.05, 0.95),
    "proportions": (0.15, 0.85),
}

VALIDATION_IDENTITIES = (
    Identity(
        "val_heavy",
        {
            "gender": 0.35,
            "age": 0.6,
            "muscle": 0.35,
            "weight": 1.0,
            "height": 0.5,
            "proportions": 0.45,
        },
    ),
    Identity(
        "val_thin",
        {
            "gender": 0.7,
            "age": 0.5,
            "muscle": 0.3,
            "weight": 0.0,
            "height": 0.6,
            "proportions": 0.55,
        },
    ),
    Identity(
        "val_muscular",
        {
            "gender": 0.95,
            "age": 0.55,
            "muscle": 1.0,
            "weight": 0.65,
            "height": 0.65,
            "proportions": 0.5,
        },
    ),
    Identity(
        "val_short",
        {
            "gender": 0.3,
            "age": 0.65,
            "muscle": 0.5,
            "weight": 0.55,
            "height": 0.03,
            "proportions": 0.4,
        },
    ),
    Identity(
        "val_tall",
        {
            "gender": 0.8,
            "age": 0.5,
            "muscle": 0.55,
            "weight": 0.4,
            "height": 0.97,
            "proportions": 0.6,
        },
    ),
    Identity(
        "val_female",
        {
            "gender": 0.0,
            "age": 0.5,
            "muscle": 0.45,
            "weight": 0.5,
            "height": 0.45,
            "proportions": 0.5,
        },
    ),
    Identity(
        "val_male",
        {
            "gender": 1.0,
            "age": 0.52,
            "muscle": 0.6,
            "weight": 0.5,
            "height": 0.55,
            "proportions": 0.5,
        },
    ),
    Identity(
        "val_older",
        {
            "gender": 0.6,
            "age": 1.0,
            "muscle": 0.3,
            "weight": 0.6,
            "height": 0.4,
            "proportions": 0.45,
        },
    ),
    Identity(
        "val_teen",
        {
            "gender": 0.45,
            "age": 0.38,
            "muscle": 0.4,
            "weight": 0.35,
            "height": 0.5,
            "proportions": 0.5,
        },
    ),
)

DETAIL_IDENTITIES = (
    Identity(
        "detail_hoodie_backpack",
        {
            "gender": 0.8,
            "age": 0.5,
            "muscle": 0.5,
            "weight": 0.6,
            "height": 0.6,
            "proportions": 0.5,
        },
        local_changes={"stomach-pregnant-incr": 0.4, "measure-neck-circ-incr": 0.5},
        garments=(Garment("hood", 0.05), Garment("backpack", 0.09), Garment("shirt", 0.02)),
    ),
    Identity(
        "detail_skirt",
        {
            "gender": 0.1,
            "age": 0.55,
            "muscle": 0.4,
            "weight": 0.45,
            "height": 0.45,
            "proportions": 0.6,
        },
        local_changes={"hip-scale-horiz-incr": 0.5, "buttocks-volume-incr": 0.6},
        garments=(Garment("skirt", 0.07),),
    ),
    Identity(
        "detail_loose_shirt",
        {
            "gender": 0.6,
            "age": 0.7,
            "muscle": 0.3,
            "weight": 0.75,
            "height": 0.35,
            "proportions": 0.4,
        },
        local_changes={"measure-upperarm-circ-incr": 0.6, "torso-scale-horiz-incr": 0.4},
        garments=(Garment("shirt", 0.035),),
    ),
    Identity(
        "detail_long_legs",
        {
            "gender": 0.4,
            "age": 0.45,
            "muscle": 0.6,
            "weight": 0.3,
            "height": 0.7,
            "proportions": 0.7,
        },
        local_changes={
            "upperlegs-height-incr": 0.7,
            "lowerlegs-height-incr": 0.5,
            "head-scale-vert-incr": -0.4,
        },
        garments=(Garment("shirt", 0.02), Garment("backpack", 0.06)),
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
