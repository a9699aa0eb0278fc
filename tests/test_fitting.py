"""Fitting anny to a posed mesh of its topology, to de-pose identities (sst_core.fitting)."""

import numpy as np
import pytest
import roma
import torch

from sst_core.body import Garment, Identity, get_body
from sst_core.fitting import can_fit, fit_anny, fit_anny_kept
from sst_core.frames import identity_frame
from sst_core.motions.library import get_motion, motion_names
from sst_core.transfer import deposer_run

TOPO = "notoes"
# a build off anny's phenotype anchors, as the corpus's unseen identities are
BUILD = {"gender": 0.8, "age": 0.55, "muscle": 0.3, "weight": 0.35, "height": 0.9}


def _canonical_rmse(a, b) -> float:
    a, b = torch.as_tensor(a).double()[None], torch.as_tensor(b).double()[None]
    a, b = identity_frame(a).to_canonical(a), identity_frame(b).to_canonical(b)
    return float((a - b).pow(2).sum(-1).mean().sqrt())


def _random_skinning(rig, generator, bodies: int, turn: float, every: int) -> tuple:
    """Random builds, bone rotations (rotation vectors ``turn`` times a normal draw) and
    roots of ``bodies`` bodies, and every ``every``-th vertex: what the rig skins."""
    coefficients = rig.coefficients(torch.rand(bodies, 6, generator=generator))
    turns = turn * torch.randn(bodies, rig.n_bones, 3, generator=generator)
    root = torch.randn(bodies, 3, generator=generator)
    rows = torch.arange(0, len(rig.weights), every)
    return coefficients, roma.rotvec_to_rotmat(turns), root, rows


def _posed(identity: Identity, motion: str, frame: int) -> np.ndarray:
    body = get_body(TOPO)
    clip = get_motion(motion)
    rotvecs = torch.tensor(clip.rotvecs[frame : frame + 1])
    translation = torch.tensor(clip.translation[frame : frame + 1])
    return body.pose(body.rest_shape([identity]), rotvecs, translation)[0].numpy()


@pytest.fixture(scope="module")
def posed_identity():
    """An unseen build in a frame of a held-out motion, moved and turned; its neutral mesh."""
    identity = Identity("fit", BUILD)
    motion = motion_names("heldout")[0]
    mesh = _posed(identity, motion, get_motion(motion).n_frames // 2)
    turn = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, 2.1])).numpy()
    mesh = mesh @ turn.T + np.array([1.5, -0.7, 0.9])  # another origin, another heading
    neutral = get_body(TOPO).neutral_vertices([identity])[0].numpy()
    return mesh.astype(np.float32), neutral


def test_fit_recovers_the_build_and_the_neutral_mesh_of_a_posed_identity(posed_identity):
    mesh, neutral = posed_identity
    assert _canonical_rmse(mesh, neutral) > 0.05  # the pose moves it by centimetres
    fit = fit_anny_kept(mesh, TOPO)
    assert fit.rms_m < 0.003, fit.rms_m
    for key, value in BUILD.items():
        assert abs(fit.phenotype[key] - value) < 0.05, (key, fit.phenotype)
    # 0.0001 mm here (L-BFGS's 600 iterations left it at 0.05 mm)
    assert _canonical_rmse(fit.neutral, neutral) < 1e-5
    assert abs(float(fit.neutral[:, 2].min())) < 1e-6  # feet on the floor


def test_fit_keeps_a_neutral_identity_with_a_garment_as_it_is():
    identity = Identity("dressed", BUILD, garments=(Garment("shirt", 0.02),))
    neutral = get_body(TOPO).neutral_vertices([identity])[0].numpy()
    fit = fit_anny(neutral, TOPO)
    # the shirt is outside anny's parameters: the inversion keeps it in the mesh, and the
    # robust error keeps it from turning the fitted pose much (measured 4.1 mm)
    assert _canonical_rmse(fit.neutral, neutral) < 0.006


def test_fitted_meshes_are_kept_by_their_vertices(posed_identity):
    mesh, _ = posed_identity
    assert fit_anny_kept(mesh, TOPO) is fit_anny_kept(mesh.copy(), TOPO)


def test_fit_refuses_a_coarse_topology_and_a_wrong_vertex_count():
    assert can_fit(TOPO) and not can_fit("notoes_collapse5pc")
    with pytest.raises(ValueError, match="rigid regions"):
        fit_anny(np.zeros((615, 3), np.float32), "notoes_collapse5pc")
    with pytest.raises(ValueError, match="12,272 vertices"):
        fit_anny(np.zeros((100, 3), np.float32), TOPO)


def test_depose_by_fit_places_the_fitted_neutral_mesh_where_the_identity_stands(
    posed_identity,
):
    from sst_core.model import PRESETS, ModelConfig
    from sst_core.residual import BaseResidual

    mesh, neutral = posed_identity
    faces = get_body(TOPO).faces
    config = {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": "pose"}
    model = BaseResidual(ModelConfig.from_dict(config)).eval()
    given = torch.as_tensor(mesh)[None]
    fitted = model.depose(given, faces, fit=True)[0].numpy()
    plain = model.depose(given, faces)[0].numpy()  # the rotation transfer alone
    assert _canonical_rmse(fitted, neutral) < 0.003
    assert _canonical_rmse(plain, neutral) > 3 * _canonical_rmse(fitted, neutral)
    # it stands where the identity stood: the same canonical frame
    frame_given = identity_frame(given.double())
    frame_out = identity_frame(torch.as_tensor(fitted).double()[None])
    torch.testing.assert_close(frame_out.centre, frame_given.centre, atol=0.03, rtol=0)


def test_the_tools_fit_by_default_and_not_with_no_fit(tiny_corpus, tmp_path, monkeypatch):
    """``sst-transfer`` and ``sst-eval`` tell the model whether to fit (``--no-fit``)."""
    from sst_core.checkpoint import save_checkpoint
    from sst_core.corpus import Corpus
    from sst_core.evaluate import evaluate
    from sst_core.io import write_mesh
    from sst_core.model import PRESETS, ModelConfig
    from sst_core.residual import BaseResidual
    from sst_core.sequence import transfer_files

    corpus = Corpus(tiny_corpus)
    config = {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": "pose"}
    model = BaseResidual(ModelConfig.from_dict(config))
    save_checkpoint(tmp_path / "model.pt", {
        "method": "sst_residual", "model_config": model.config.to_dict(),
        "topology": corpus.config.topology, "n_vertices": corpus.n_vertices,
        "generator": model.state_dict(),
    })  # fmt: skip
    asked = []
    depose = BaseResidual.depose

    def recording(self, identity, faces, ramp=True, fit=False, learnt=None):
        if ramp:  # an identity, not a pose of the base
            asked.append(fit)
        return depose(self, identity, faces, ramp=ramp, fit=fit, learnt=learnt)

    monkeypatch.setattr(BaseResidual, "depose", recording)
    t = corpus.eval_triplets("val_posed_identity", 1)
    (tmp_path / "seq").mkdir()
    write_mesh(tmp_path / "identity.ply", t.identity[0].numpy(), corpus.faces)
    write_mesh(tmp_path / "seq" / "f0.ply", t.pose[0].numpy(), corpus.faces)
    for fit in (True, False):
        out = tmp_path / f"out_{fit}"
        transfer_files(tmp_path / "identity.ply", tmp_path / "seq", out,
                       checkpoint=tmp_path / "model.pt", progress=False, fit=fit)  # fmt: skip
        evaluate(tiny_corpus, {"m": str(tmp_path / "model.pt")}, copy_floor=False,
                 splits=["val_posed_identity"], progress=False, fit=fit)  # fmt: skip
        assert set(asked) == {fit}, asked
        asked.clear()


def test_fitted_base_reads_the_pose_fitted_by_anny(posed_identity):
    """``base_rotations="fitted"``: the base's pose is de-posed by fitting anny to it."""
    from sst_core.model import PRESETS, ModelConfig
    from sst_core.residual import BaseResidual

    mesh, neutral = posed_identity
    faces = get_body(TOPO).faces

    def model(base_rotations):
        torch.manual_seed(0)
        config = {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": base_rotations}
        out = BaseResidual(ModelConfig.from_dict(config)).eval()
        torch.manual_seed(1)
        deposer = {**config, "base_rotations": "pose"}
        out.attach_deposer(BaseResidual(ModelConfig.from_dict(deposer)))
        return out

    def canonical(vertices):
        vertices = torch.as_tensor(vertices).double()[None]
        return identity_frame(vertices).to_canonical(vertices).numpy()

    def deposed(m, poses):  # the base's de-posing, given the de-poser network
        return m.deposed_pose(poses, faces, deposer_run(m))

    fitted = deposed(model("fitted"), canonical(mesh))
    assert _canonical_rmse(fitted[0], neutral) < 0.003
    learnt = deposed(model("learnt"), canonical(mesh))
    assert _canonical_rmse(learnt[0], neutral) > 3 * _canonical_rmse(fitted[0], neutral)
    # the same pose moved and turned, fitted afresh, gives the same mesh
    turn = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, -0.8])).numpy()
    moved = mesh @ turn.T + np.array([-0.4, 2.0, 0.3])
    again = deposed(model("fitted"), canonical(moved)[0][None] @ turn.T)
    # up to the fit's conditioning: the moved mesh's float32 coordinates are 1e-7 m off,
    # and the build's fit to the rigid regions is flat enough along some builds that it
    # comes back 1e-4 apart, a few vertices of the neutral mesh 0.1-0.2 mm apart
    apart = np.linalg.norm(again - fitted, axis=-1)
    assert apart.max() < 3e-4 and np.sqrt((apart**2).mean()) < 3e-5
    # without fitting, the learnt de-poser's answer
    plain = model("fitted")
    plain.fit_anny = False
    np.testing.assert_allclose(deposed(plain, canonical(mesh)), learnt, atol=1e-6)


def test_a_sequences_next_frame_starts_from_the_last_fit(monkeypatch):
    """A nearby pose starts from the last fit: a few times faster, the same mesh."""
    import sst_core.fitting as fitting
    from sst_core.model import PRESETS, ModelConfig
    from sst_core.residual import BaseResidual

    identity = Identity("walker", BUILD)
    motion = motion_names("heldout")[0]
    frames = [_posed(identity, motion, f) for f in (10, 11)]
    neutral = get_body(TOPO).neutral_vertices([identity])[0].numpy()
    canonical = [identity_frame(torch.as_tensor(f).double()[None]).to_canonical(
        torch.as_tensor(f).double()[None])[0].numpy().astype(np.float32) for f in frames]
    first = fit_anny(canonical[0], TOPO)
    cold = fit_anny(canonical[1], TOPO)
    warm = fit_anny(canonical[1], TOPO, start=first)
    assert _canonical_rmse(warm.neutral, cold.neutral) < 5e-4
    assert _canonical_rmse(warm.neutral, neutral) < 0.003
    # the model starts each frame from the last one it fitted
    starts = []
    fit = fitting.fit_anny

    def spying(mesh, topology, *args, start=None, **options):
        starts.append(start is not None)
        return fit(mesh, topology, *args, start=start, **options)

    monkeypatch.setattr(fitting, "fit_anny", spying)
    config = {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": "fitted"}
    model = BaseResidual(ModelConfig.from_dict(config)).eval()
    model.attach_deposer(BaseResidual(ModelConfig.from_dict({**config, "base_rotations": "pose"})))
    out = model.deposed_pose(
        np.stack(canonical).astype(np.float64), get_body(TOPO).faces, deposer_run(model)
    )
    assert starts == [False, True]
    assert _canonical_rmse(out[1], cold.neutral) < 5e-4


def test_a_mesh_a_rounding_error_away_is_fitted_as_close(posed_identity):
    """The pose is fitted to its minimum, not for a count of iterations: 64 coordinates
    moved by 0.01 mm (the rounding that a shifted copy of a float32 mesh crosses) move
    the neutral mesh by 0.01 mm at most (L-BFGS's 600 iterations: 0.12 mm)."""
    mesh, _ = posed_identity
    canonical = identity_frame(torch.as_tensor(mesh).double()[None])
    canonical = canonical.to_canonical(torch.as_tensor(mesh).double()[None])[0].numpy()
    canonical = canonical.astype(np.float32)
    nudged = canonical.copy()
    generator = np.random.default_rng(0)
    nudged.reshape(-1)[generator.choice(nudged.size, 64, replace=False)] += generator.choice(
        [-1e-5, 1e-5], 64
    )
    a, b = fit_anny(canonical, TOPO), fit_anny(nudged, TOPO)
    assert np.linalg.norm(a.neutral - b.neutral, axis=-1).max() < 2e-5


def test_the_lever_arms_are_the_skinnings_jacobian():
    """Each bone turned by a small rotation in world axes, the root moved, the build
    changed: the fit's Jacobian against forward mode."""
    from sst_core.rig import get_rig

    rig = get_rig(TOPO)
    generator = torch.Generator().manual_seed(5)
    coefficients, rotations, root, rows = _random_skinning(rig, generator, 1, 0.4, 7)
    cut = rig.cut_rows(rows)
    vertices, arms, carried = rig.lever_arms(coefficients, rotations, root, cut)
    n = 3 * rig.n_bones

    def moved(t):
        turn = roma.rotvec_to_rotmat(t[:n].reshape(1, -1, 3))
        return rig.skin(coefficients, turn @ rotations, root + t[n:][None], None, cut)[0][0]

    jacobian = torch.func.jacfwd(moved)(torch.zeros(n + 3))  # (R, 3, 3J + 3)
    torch.testing.assert_close(vertices, moved(torch.zeros(n + 3)))
    # vertex v moves by t_k x a_vk for a turn t_k of bone k
    turns = torch.eye(3).expand(rig.n_bones, 3, 3)  # (J, 3 axes, 3)
    want = torch.cross(turns[None], arms[:, :, None].expand(-1, -1, 3, -1), dim=-1)
    got = jacobian[..., :n].reshape(len(rows), 3, rig.n_bones, 3).permute(0, 2, 3, 1)
    torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
    by_root = torch.diag_embed(carried[:, None].expand(-1, 3))
    torch.testing.assert_close(jacobian[..., n:], by_root, atol=1e-6, rtol=0)
    # and by the phenotype
    phenotype = torch.rand(1, 6, generator=generator)

    def built(value):
        return rig.skin(rig.coefficients(value), rotations, root, None, cut)[0][0]

    want = torch.func.jacfwd(built)(phenotype)[:, :, 0]  # (R, 3, 6)
    torch.testing.assert_close(rig.build_tangents(phenotype, rotations, cut), want,
                               atol=1e-5, rtol=1e-4)  # fmt: skip


def test_the_rig_skins_as_anny_forward_kinematics_does():
    """The fit's skinning (heads along each chain in one product) is anny's world-orient."""
    from anny.utils import kinematics

    from sst_core.rig import get_rig

    rig = get_rig(TOPO)
    generator = torch.Generator().manual_seed(3)
    coefficients, rotations, root, rows = _random_skinning(rig, generator, 2, 0.6, 5)
    posed, blend = rig.skin(coefficients, rotations, root, rows)
    # anny's own chain: rest orientations I, each bone's delta its world rotation
    rest, heads = rig.rest(coefficients, rows)
    bone_poses = torch.eye(4).repeat(2, rig.n_bones, 1, 1)
    bone_poses[..., :3, 3] = heads
    deltas = torch.eye(4).repeat(2, rig.n_bones, 1, 1)
    deltas[..., :3, :3] = rotations
    deltas[:, 0, :3, 3] = root
    chain = (rig.model.kinematic_chain_levels, rig.model.kinematic_chain_indices)
    transforms, _ = kinematics.forward_kinematic(chain, bone_poses, deltas, "world-orient")
    weights = rig.dense_weights[rows]
    want = (weights @ transforms.reshape(2, rig.n_bones, 16)).reshape(2, -1, 4, 4)
    torch.testing.assert_close(blend, want[..., :3, :], atol=2e-6, rtol=0)
    torch.testing.assert_close(
        posed, (want[..., :3, :3] @ rest[..., None])[..., 0] + want[..., :3, 3], atol=2e-6, rtol=0
    )


def test_the_rigs_phenotype_coefficients_are_annys():
    """The fit's blend-shape coefficients: anny's values and gradients, anchors included."""
    from anny.models.phenotype import phenotype_blendshape_weights

    from sst_core.rig import get_rig

    rig = get_rig(TOPO)
    model = rig.model

    def annys(phenotype):
        weights = phenotype_blendshape_weights(
            phenotype, model.phenotype_labels, model.anchors,
            model.stacked_phenotype_blend_shapes_mask, extrapolate=False,
        )  # fmt: skip
        return weights @ model.phenotype_blendshape_projection

    generator = torch.Generator().manual_seed(5)
    cases = [torch.rand(3, 6, generator=generator), torch.full((1, 6), 0.5),  # 0.5: an anchor
             torch.tensor([[0.0, 1.0, 0.5, 0.0, 1.0, 0.25]])]  # fmt: skip
    for phenotype in cases:
        a = phenotype.clone().requires_grad_(True)
        b = phenotype.clone().requires_grad_(True)
        want, got = annys(a), rig.coefficients(b)
        torch.testing.assert_close(got, want, atol=1e-7, rtol=0)
        weights = torch.randn(want.shape, generator=generator)
        (want * weights).sum().backward()
        (got * weights).sum().backward()
        torch.testing.assert_close(b.grad, a.grad, atol=1e-6, rtol=1e-6)


def test_region_error_is_each_regions_rigid_fit_one_at_a_time():
    """The batched Procrustes of every rigid region against a loop over the regions."""
    from sst_core.fitting import region_error

    generator = torch.Generator().manual_seed(7)
    labels = torch.tensor([0] * 5 + [1] * 7 + [2] * 4)
    rest = torch.randn(16, 3, generator=generator, dtype=torch.float64, requires_grad=True)
    turns = roma.rotvec_to_rotmat(torch.randn(3, 3, generator=generator, dtype=torch.float64))
    posed = (turns[labels] @ rest.detach()[..., None])[..., 0]
    posed = posed + 0.05 * torch.randn(16, 3, generator=generator, dtype=torch.float64)

    def by_loop(points):
        total = 0.0
        for k in range(3):
            part = points[labels == k] - points[labels == k].mean(0)
            target = posed[labels == k] - posed[labels == k].mean(0)
            rotation = roma.special_procrustes(target.T @ part)
            total = total + (part @ rotation.T - target).pow(2).sum()
        return total / len(points) * 1e6

    got, want = region_error(rest, posed, labels), by_loop(rest)
    torch.testing.assert_close(got, want)
    assert float(want.detach()) > 1.0  # the noise leaves each region off its rigid fit
    (grad_got,) = torch.autograd.grad(got, rest)
    (grad_want,) = torch.autograd.grad(by_loop(rest), rest)
    torch.testing.assert_close(grad_got, grad_want)
    # exactly rigid regions fit exactly
    exact = (turns[labels] @ rest.detach()[..., None])[..., 0] + torch.tensor([0.3, -1.0, 2.0])
    assert float(region_error(rest.detach(), exact.double(), labels)) < 1e-12


def test_the_builds_gradient_is_the_same_every_time_on_two_threads():
    """Step 1's gradient adds in a fixed order, so a fit is the same from run to run."""
    from sst_core.fitting import region_error
    from sst_core.rig import get_rig

    rig = get_rig(TOPO)
    target = rig.rest(rig.coefficients(torch.full((1, 6), 0.6)), rig.rigid)[0][0] * 1.02
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        grads = []
        for _ in range(20):
            build = torch.full((1, 6), 0.4, requires_grad=True)
            rest = rig.rest(rig.coefficients(build), rig.rigid)[0][0]
            region_error(rest, target, rig.region_labels).backward()
            grads.append(build.grad)
    finally:
        torch.set_num_threads(threads)
    assert grads[0].abs().max() > 0
    assert all(torch.equal(g, grads[0]) for g in grads)


def test_step_2s_normal_equations_are_the_dense_jacobians():
    """The structured normal equations against J^T W J of the Jacobian written out."""
    from sst_core.fitting import _normal_equations

    g = torch.Generator().manual_seed(3)
    n, j, p = 50, 4, 6
    by_build, arms = torch.randn(n, 3, p, generator=g), torch.randn(n, j, 3, generator=g)
    carried, weight = torch.rand(n, generator=g), torch.rand(n, generator=g)
    residual = torch.randn(n, 3, generator=g)
    ax, ay, az = arms.unbind(-1)  # (n, J): d vertex = turn x arm = -[arm]x turn
    zero = torch.zeros_like(ax)
    by_turn = torch.stack([zero, az, -ay, -az, zero, ax, ay, -ax, zero], -1)
    by_turn = by_turn.reshape(n, j, 3, 3).transpose(1, 2).reshape(n, 3, 3 * j)
    by_root = torch.diag_embed(carried[:, None].expand(-1, 3))
    jacobian = torch.cat([by_build, by_turn, by_root], -1).reshape(3 * n, -1).double()
    weighted = weight.double().repeat_interleave(3)[:, None] * jacobian
    normal, gradient = _normal_equations(by_build, arms, carried, residual, weight)
    torch.testing.assert_close(normal, weighted.T @ jacobian, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(gradient, weighted.T @ residual.reshape(-1).double(),
                               rtol=1e-5, atol=1e-5)  # fmt: skip
