"""The corpus"s characters: training identities, unseen validation ones, detailed ones.

Training identities are a Latin-hypercube sample of the phenotype space (deterministic
from a seed). Validation identities are hand-placed at the extremes of that space, each
named after what makes it extreme. Detail identities add anny local changes and garment
offsets, which lie outside the phenotype space the network is trained on, and still have
exact ground truth in every pose. About half of the training identities wear one or two
weaker garments, drawn from amount ranges disjoint from those of the detail identities.
"""

from __future__ import annotations

import numpy as np

from sst_core.body import GARMENT_KINDS, PHENOTYPE_KEYS, Garment, Identity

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

# Garment amounts (metres) of the detail identities and of the training ones: disjoint per
# kind, so that no training garment is as strong as a detail garment of its kind
DETAIL_GARMENT_AMOUNTS = {
    "shirt": (0.025, 0.045),
    "puffer": (0.05, 0.08),
    "skirt": (0.08, 0.12),
    "backpack": (0.125, 0.15),
    "hood": (0.055, 0.08),
    "hair": (0.035, 0.06),
}
TRAIN_GARMENT_AMOUNTS = {
    "shirt": (0.008, 0.022),
    "puffer": (0.025, 0.045),
    "skirt": (0.035, 0.07),
    "backpack": (0.10, 0.12),
    "hood": (0.025, 0.05),
    "hair": (0.012, 0.03),
}
# how training garments vary in size and placement (see Garment)
TRAIN_GARMENT_SHAPE = {"length": (0.85, 1.15), "width": (0.85, 1.15), "lift": (-0.015, 0.015)}
TRAIN_GARMENT_FRACTION = 0.5  # of training identities that wear garments
_SAME_LAYER = {"shirt": "puffer", "puffer": "shirt"}  # never worn together

DETAIL_IDENTITIES = (
    Identity(
        "detail_hoodie_backpack",
        phenotype(0.8, 0.5, 0.5, 0.6, 0.6, 0.5),
        local_changes={"stomach-pregnant-incr": 0.4, "measure-neck-circ-incr": 0.5},
        garments=(
            Garment("hood", 0.08, width=1.2),
            Garment("backpack", 0.13, length=0.9, lift=-0.045),
            Garment("shirt", 0.03, width=1.5),
        ),
    ),
    Identity(
        "detail_skirt",
        phenotype(0.1, 0.55, 0.4, 0.45, 0.45, 0.6),
        local_changes={"hip-scale-horiz-incr": 0.5, "buttocks-volume-incr": 0.6},
        garments=(Garment("skirt", 0.10), Garment("hair", 0.04, length=2.0)),
    ),
    Identity(
        "detail_loose_shirt",
        phenotype(0.6, 0.7, 0.3, 0.75, 0.35, 0.4),
        local_changes={"measure-upperarm-circ-incr": 0.6, "torso-scale-horiz-incr": 0.4},
        garments=(Garment("shirt", 0.04, length=1.2),),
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
            Garment("shirt", 0.025),
            Garment("backpack", 0.14, length=0.8, width=0.9),
        ),
    ),
    Identity(
        "detail_puffer_hair",
        phenotype(0.3, 0.5, 0.5, 0.4, 0.5, 0.5),
        garments=(Garment("puffer", 0.065), Garment("hair", 0.05)),
    ),
)


def random_garments(rng: np.random.Generator) -> tuple:
    """One or two garments of distinct kinds, in :data:`TRAIN_GARMENT_AMOUNTS` ranges.

    Parameters
    ----------
    rng : np.random.Generator
        Source of the draws.

    Returns
    -------
    tuple of Garment
        Never a shirt and a puffer together.
    """
    kinds = [str(k) for k in rng.permutation(GARMENT_KINDS)]
    chosen = kinds[:1]
    if rng.random() < 0.5:
        chosen += [k for k in kinds[1:] if k != _SAME_LAYER.get(chosen[0])][:1]
    garments = []
    for kind in chosen:
        low, high = TRAIN_GARMENT_AMOUNTS[kind]
        shape = {key: float(np.round(rng.uniform(*r), 4)) for key, r in TRAIN_GARMENT_SHAPE.items()}
        garments.append(Garment(kind, float(np.round(rng.uniform(low, high), 4)), **shape))
    return tuple(garments)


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
        Named ``train_00``, ``train_01``, ...; about :data:`TRAIN_GARMENT_FRACTION` of
        them wear :func:`random_garments`.
    """
    rng = np.random.default_rng(seed)
    columns = []
    for key in PHENOTYPE_KEYS:
        low, high = TRAIN_RANGES[key]
        strata = (rng.permutation(count) + rng.random(count)) / count
        columns.append(low + (high - low) * strata)
    values = np.round(np.stack(columns, axis=1), 4)  # (count, 6)
    # garments come from a generator of their own, so the phenotypes stay as they were
    garment_rng = np.random.default_rng([seed, 1])
    dressed = garment_rng.random(count) < TRAIN_GARMENT_FRACTION  # (count,)
    return tuple(
        Identity(
            f"train_{i:02d}",
            dict(zip(PHENOTYPE_KEYS, map(float, row))),
            garments=random_garments(garment_rng) if dressed[i] else (),
        )
        for i, row in enumerate(values)
    )
