import dataclasses

import numpy as np
import pytest
import torch

from sst_core.body import GARMENT_KINDS, Garment, Identity, get_body
from sst_core.geometry import mesh_edges
from sst_core.identities import (
    DETAIL_GARMENT_AMOUNTS,
    DETAIL_IDENTITIES,
    TRAIN_GARMENT_AMOUNTS,
    TRAIN_GARMENT_SHAPE,
    random_garments,
    training_identities,
)

TOPO = "notoes_collapse5pc"


@pytest.fixture(scope="module")
def body():
    return get_body(TOPO)


@pytest.fixture(scope="module")
def plain(body):
    return body.neutral_vertices([Identity("p", {})])[0]  # (V, 3)


def offset_of(body, plain, *garments):
    return body.neutral_vertices([Identity("d", {}, garments=garments)])[0] - plain  # (V, 3)


def detail_garment(kind):
    low, high = DETAIL_GARMENT_AMOUNTS[kind]
    return Garment(kind, high)


@pytest.fixture(scope="module")
def fine():
    """The full-resolution body, whose edges are short enough to measure smoothness on."""
    body = get_body("notoes")
    return body, body.neutral_vertices([Identity("p", {})])[0]


@pytest.mark.parametrize("kind", GARMENT_KINDS)
def test_offsets_are_finite_and_smooth(fine, kind):
    body, plain = fine
    amount = DETAIL_GARMENT_AMOUNTS[kind][1]
    offset = offset_of(body, plain, Garment(kind, amount))
    assert torch.isfinite(offset).all()
    edges = mesh_edges(body.faces)  # (E, 2)
    size = offset.norm(dim=-1)  # (V,)
    jump = (size[edges[:, 0]] - size[edges[:, 1]]).abs()  # (E,)
    length = (plain[edges[:, 0]] - plain[edges[:, 1]]).norm(dim=-1)
    # no seam: the offset grows by at most 4 mm per mm along the surface (a backpack's
    # edge, a skirt's hem), and never by its full amount from one vertex to the next
    assert float((jump / length).max()) < 4.0
    assert float(jump.max()) < 0.75 * amount


# where each garment may move the body: a range of z / height (and a side for some)
REGIONS = {
    "shirt": (0.40, 0.90),
    "puffer": (0.40, 0.92),
    "skirt": (0.25, 0.62),  # between the knees and the hips
    "backpack": (0.55, 0.90),
    "hood": (0.75, 0.95),
    "hair": (0.84, 1.01),  # above the neck
}


@pytest.mark.parametrize("kind", GARMENT_KINDS)
def test_offsets_stay_in_their_region(body, plain, kind):
    moved = offset_of(body, plain, detail_garment(kind)).norm(dim=-1) > 1e-5  # (V,)
    h = plain[:, 2] / plain[:, 2].amax()
    low, high = REGIONS[kind]
    assert moved.any()
    assert bool(((h[moved] > low) & (h[moved] < high)).all())
    if kind in ("backpack", "hood"):
        back = plain[:, 1] > plain[:, 1].mean()  # the back faces +Y
        assert float(back[moved].float().mean()) > 0.95


def test_backpack_depth(fine):
    body, plain = fine
    for amount in (*DETAIL_GARMENT_AMOUNTS["backpack"], *TRAIN_GARMENT_AMOUNTS["backpack"]):
        offset = offset_of(body, plain, Garment("backpack", amount))
        assert 0.10 - 1e-4 <= float(offset[:, 1].max()) <= 0.15 + 1e-4


def test_skirt_bridges_the_legs(body, plain):
    """Between the crotch and the hem the gap between the thighs all but closes."""
    dressed = plain + offset_of(body, plain, detail_garment("skirt"))
    h = plain[:, 2] / plain[:, 2].amax()
    band = (h > 0.38) & (h < 0.44)
    assert float(plain[band, 0].abs().min()) > 0.02  # bare legs are apart there
    assert float(dressed[band, 0].abs().min()) < 0.01


def test_puffer_is_thicker_than_shirt():
    assert min(TRAIN_GARMENT_AMOUNTS["puffer"]) > min(TRAIN_GARMENT_AMOUNTS["shirt"])
    assert min(DETAIL_GARMENT_AMOUNTS["puffer"]) > max(DETAIL_GARMENT_AMOUNTS["shirt"])


def test_training_and_detail_ranges_are_disjoint():
    assert set(TRAIN_GARMENT_AMOUNTS) == set(DETAIL_GARMENT_AMOUNTS) == set(GARMENT_KINDS)
    for kind in GARMENT_KINDS:
        t_low, t_high = TRAIN_GARMENT_AMOUNTS[kind]
        d_low, d_high = DETAIL_GARMENT_AMOUNTS[kind]
        assert t_low < t_high and d_low < d_high
        assert t_high < d_low or d_high < t_low, kind
    for ident in DETAIL_IDENTITIES:
        for g in ident.garments:
            low, high = DETAIL_GARMENT_AMOUNTS[g.kind]
            assert low <= g.amount <= high, (ident.name, g)


def test_training_garments_are_in_their_ranges_and_deterministic():
    ids = training_identities(200, seed=3)
    assert ids == training_identities(200, seed=3)
    assert ids != training_identities(200, seed=4)
    dressed = [i for i in ids if i.garments]
    assert 0.4 < len(dressed) / len(ids) < 0.6
    for ident in dressed:
        kinds = [g.kind for g in ident.garments]
        assert 1 <= len(kinds) <= 2 and len(set(kinds)) == len(kinds)
        assert not {"shirt", "puffer"} <= set(kinds)
        for g in ident.garments:
            low, high = TRAIN_GARMENT_AMOUNTS[g.kind]
            assert low <= g.amount <= high
            for key, (low, high) in TRAIN_GARMENT_SHAPE.items():
                assert low <= getattr(g, key) <= high
    assert {g.kind for i in dressed for g in i.garments} == set(GARMENT_KINDS)


def test_garments_leave_the_phenotypes_as_they_were():
    """Phenotypes are drawn exactly as before garments were added."""
    count, seed = 12, 5
    rng = np.random.default_rng(seed)
    for k, ident in enumerate(training_identities(count, seed)):
        assert set(ident.phenotype) == {
            "gender",
            "age",
            "muscle",
            "weight",
            "height",
            "proportions",
        }
    from sst_core.identities import TRAIN_RANGES

    columns = []
    for low, high in TRAIN_RANGES.values():
        columns.append(low + (high - low) * (rng.permutation(count) + rng.random(count)) / count)
    expected = np.round(np.stack(columns, axis=1), 4)  # (count, 6)
    got = np.array([list(i.phenotype.values()) for i in training_identities(count, seed)])
    np.testing.assert_array_equal(got, expected)


def test_random_garments_are_reproducible():
    a = random_garments(np.random.default_rng(7))
    b = random_garments(np.random.default_rng(7))
    assert a == b and 1 <= len(a) <= 2


def test_identity_round_trip_keeps_garment_fields():
    ident = Identity(
        "x",
        {"weight": 0.3},
        garments=(
            Garment("backpack", 0.12, length=0.9, width=1.1, lift=-0.02),
            Garment("hair", 0.02),
        ),
    )
    d = ident.to_dict()
    assert d["garments"][0] == dataclasses.asdict(ident.garments[0])
    assert Identity.from_dict(d) == ident
    for train in training_identities(10):
        assert Identity.from_dict(train.to_dict()) == train


def test_bad_garment_values():
    with pytest.raises(ValueError, match="amount"):
        Garment("shirt", -0.01)
    with pytest.raises(ValueError, match="length"):
        Garment("skirt", 0.05, length=0.0)
