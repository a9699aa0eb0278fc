import numpy as np
import pytest
import torch

from sst_core.body import (
    GARMENT_KINDS,
    BodyModel,
    Garment,
    Identity,
    garment_offsets,
    get_body,
    vertex_normals,
)

TOPO = "notoes_collapse5pc"


@pytest.fixture(scope="module")
def body():
    return get_body(TOPO)


def random_pose(body, batch, seed, scale=0.3):
    g = torch.Generator().manual_seed(seed)
    rot = scale * torch.randn(batch, body.n_bones, 3, generator=g)
    trans = 0.1 * torch.randn(batch, 3, generator=g)
    return rot, trans


def test_shapes_dtypes_and_floor(body):
    ids = [Identity("a", {}), Identity("b", {"weight": 0.9, "height": 0.2})]
    verts = body.neutral_vertices(ids)
    assert verts.shape == (2, 615, 3) and verts.dtype == torch.float32
    assert body.faces.shape == (1226, 3) and body.faces.dtype == np.int64
    np.testing.assert_allclose(verts[..., 2].amin(dim=1).numpy(), 0.0, atol=1e-6)
    height = verts[..., 2].amax(dim=1)
    assert 1.4 < float(height[0]) < 1.9  # the reference body is an adult
    assert float(height[1]) < float(height[0])  # lower "height" phenotype is shorter


def test_pose_matches_anny_forward(body):
    """Posing through the wrapper equals anny's own forward (up to the floor shift)."""
    ident = Identity("a", {"muscle": 0.8, "gender": 0.2})
    rot, trans = random_pose(body, 3, 0)
    ours = body.pose(body.rest_shape([ident]), rot, torch.zeros(3, 3))
    import roma

    delta = torch.eye(4).repeat(3, body.n_bones, 1, 1)
    delta[..., :3, :3] = roma.rotvec_to_rotmat(rot)
    rest = body.rest_shape([ident])
    delta[:, 0, :3, 3] = rest.bone_poses[0, 0, :3, 3]
    pheno = {k: torch.tensor([v]) for k, v in ident.phenotype.items()}
    theirs = body.model(pose_parameters=delta, phenotype_kwargs=pheno)["vertices"].float()
    theirs[..., 2] += rest.floor_shift
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=0)


def test_batched_equals_one_at_a_time(body):
    ids = [Identity(f"i{k}", {"weight": w}) for k, w in enumerate((0.1, 0.5, 0.9))]
    rot, trans = random_pose(body, 3, 1)
    together = body.pose(body.rest_shape(ids), rot, trans)
    for k, ident in enumerate(ids):
        alone = body.pose(body.rest_shape([ident]), rot[k : k + 1], trans[k : k + 1])
        torch.testing.assert_close(together[k : k + 1], alone, atol=1e-5, rtol=0)


def test_vertical_translation_scales_with_leg_length(body):
    short, tall = Identity("s", {"height": 0.1}), Identity("t", {"height": 0.9})
    rest = body.rest_shape([short, tall])
    assert float(rest.stride[0]) < 1.0 < float(rest.stride[1])
    zero, _ = body.neutral_pose(2)
    lift = torch.tensor([[0.1, 0.0, 0.2]] * 2)
    moved = body.pose(rest, zero, lift) - body.pose(rest, zero, torch.zeros(2, 3))
    np.testing.assert_allclose(moved[:, :, 0].numpy(), 0.1, atol=1e-5)  # x kept as captured
    np.testing.assert_allclose(moved[:, :, 2].mean(1).numpy(), 0.2 * rest.stride.numpy(), atol=1e-5)


@pytest.mark.parametrize("kind", GARMENT_KINDS)
def test_garment_offsets_are_local(body, kind):
    """Each garment moves part of the body, by about its amount (smoothness: test_garments)."""
    plain = Identity("p", {})
    dressed = Identity("d", {}, garments=(Garment(kind, 0.05),))
    diff = (body.neutral_vertices([dressed]) - body.neutral_vertices([plain]))[0].norm(dim=-1)
    # the skirt also draws the inner thighs together, by up to 7 cm
    assert 0.02 < float(diff.max()) <= 0.05 + (0.07 if kind == "skirt" else 1e-6)
    assert float((diff > 1e-3).float().mean()) < 0.6  # a garment covers part of the body


def test_garment_offsets_follow_the_skinning(body):
    """Offsets are added before skinning: turning the whole body turns the garment with it."""
    import roma

    plain = Identity("p", {})
    dressed = Identity("d", {}, garments=(Garment("backpack", 0.08), Garment("skirt", 0.05)))
    rot = torch.zeros(1, body.n_bones, 3)
    rot[0, 0] = torch.tensor([0.0, 0.0, torch.pi / 2])  # root: a quarter turn about z
    trans = torch.zeros(1, 3)
    offset_rest = body.neutral_vertices([dressed]) - body.neutral_vertices([plain])
    offset_posed = body.pose(body.rest_shape([dressed]), rot, trans) - body.pose(
        body.rest_shape([plain]), rot, trans
    )
    turn = roma.rotvec_to_rotmat(rot[0, 0])
    expected = offset_rest[0] @ turn.T
    assert float(offset_rest.norm(dim=-1).max()) > 0.07
    torch.testing.assert_close(offset_posed[0], expected, atol=1e-4, rtol=0)


def test_vertex_normals_point_outward(body):
    verts = body.neutral_vertices([Identity("a", {})])
    normals = vertex_normals(verts, body.faces_t)[0]
    centre = verts[0].mean(0)
    torso = (verts[0, :, 2] > 0.9) & (verts[0, :, 2] < 1.3) & (verts[0, :, 0].abs() < 0.12)
    outward = ((verts[0] - centre) * normals)[torso].sum(-1)
    assert float((outward > 0).float().mean()) > 0.9


def test_bad_identity_values():
    with pytest.raises(ValueError, match="outside"):
        Identity("x", {"weight": 1.5})
    with pytest.raises(ValueError, match="unknown phenotype"):
        Identity("x", {"wieght": 0.5})
    with pytest.raises(ValueError, match="unknown garment"):
        Garment("cape", 0.1)
    with pytest.raises(ValueError, match="unknown topology"):
        BodyModel("smpl")


def test_garment_offsets_without_garments_are_zero():
    verts = torch.rand(10, 3)
    out = garment_offsets(verts, torch.rand(10, 3), (), torch.tensor(1.7))
    assert torch.equal(out, torch.zeros_like(verts))


def _blend_shape_files(count: int) -> list:
    from anny.paths import get_anny_root_dir

    targets = get_anny_root_dir() / "data" / "mpfb2" / "targets"
    files = sorted(targets.rglob("*.target.gz"))
    assert len(files) > 1000  # anny's macro details, proportions, local changes
    return files[:: len(files) // count]


class _Unchanged:
    def apply(self, x):
        return x


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_blend_shapes_read_by_numpy_are_anny_s_bit_for_bit(dtype):
    from anny.models.full_model import load_blend_shape

    from sst_core.anny_build import read_blend_shape

    for path in _blend_shape_files(12):
        ours = read_blend_shape(path, 20_000, _Unchanged(), dtype)
        theirs = load_blend_shape(path, 20_000, _Unchanged(), dtype)
        assert ours.dtype == theirs.dtype and torch.equal(ours, theirs), path


def test_a_blend_shape_file_with_a_bad_line_or_index_is_refused(tmp_path):
    import gzip

    from sst_core.anny_build import read_blend_shape

    cases = {"short.target.gz": b"0 0.1 0.2 0.3\n1 0.5 0.5\n",
             "index.target.gz": b"0 0.1 0.2 0.3\n7 0.5 0.5 0.5\n"}  # fmt: skip
    for name, text in cases.items():
        with gzip.open(tmp_path / name, "wb") as f:
            f.write(text)
        with pytest.raises(ValueError, match=name):
            read_blend_shape(tmp_path / name, 5, _Unchanged(), torch.float32)
    with gzip.open(tmp_path / "twice.target.gz", "wb") as f:
        f.write(b"1 0.1 0.2 0.3\n1 0.5 0.5 0.5\n")
    shape = read_blend_shape(tmp_path / "twice.target.gz", 3, _Unchanged(), torch.float64)
    assert shape.tolist() == [[0, 0, 0], [0.5, 0.5, 0.5], [0, 0, 0]]  # the last line, as anny


def test_the_faster_reading_is_in_anny_s_place_only_inside_the_with():
    from anny.models import full_model

    from sst_core.anny_build import faster_blend_shapes, read_blend_shape

    before = full_model.load_blend_shape
    with faster_blend_shapes():
        assert full_model.load_blend_shape is read_blend_shape
    assert full_model.load_blend_shape is before
