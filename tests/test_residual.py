"""The residual model (sst_core.residual) and its base (sst_core.rotation_transfer)."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from sst_core import arap, residual
from sst_core.arap import PULL_LENGTH, ArapFit
from sst_core.batch_source import posing_bodies
from sst_core.batches import make_batch
from sst_core.checkpoint import export_checkpoint, load_checkpoint, read_checkpoint
from sst_core.cli import train as train_cli
from sst_core.corpus import Corpus
from sst_core.depose import SIGNATURE_VERTICES
from sst_core.errors import InputError
from sst_core.frames import identity_frame, rotation_z
from sst_core.geometry import mesh_edges
from sst_core.metrics import rmse, rmse_centred
from sst_core.model import PRESETS, ModelConfig
from sst_core.residual import BaseResidual
from sst_core.rotation_transfer import BODY_AREA_M2, RotationTransfer
from sst_core.train import TrainConfig, Trainer, warm_start
from sst_core.transfer import deposer_run as learnt_of
from sst_core.transfer import run_model


def _triplets(corpus_path, count=3):
    corpus = Corpus(corpus_path)
    return corpus, corpus.eval_triplets("val_unseen_identity", count)


def _uniform(vertices, faces, min_weight=arap.MIN_WEIGHT):
    edges = mesh_edges(np.asarray(faces)).numpy()
    return edges, np.ones(len(edges))


def test_rotation_transfer_is_the_first_arap_step_with_unit_weights(tiny_corpus, monkeypatch):
    corpus, t = _triplets(tiny_corpus, 2)
    faces = np.asarray(corpus.faces)
    fast = RotationTransfer(faces, corpus.n_vertices)(t.identity.numpy(), t.pose.numpy())
    monkeypatch.setattr(arap, "cotangent_weights", _uniform)
    for b in range(2):
        p = t.identity[b].double().numpy()
        area = (
            0.5
            * np.linalg.norm(
                np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]]), axis=1
            ).sum()
        )
        # the same lambda: ArapFit's 2 A / V / l^2 with A the identity's own area
        pull = PULL_LENGTH * math.sqrt(area / BODY_AREA_M2)
        slow = ArapFit(p, faces, pull_length=pull, max_iter=1).fit(t.pose[b : b + 1].numpy())
        np.testing.assert_allclose(fast[b], slow.verts[0], atol=1e-7)


def test_rotation_transfer_reproduces_a_rigidly_moved_identity(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 1)
    p = t.identity[0].double()
    rot = torch.as_tensor(
        [[0.36, 0.48, -0.8], [-0.8, 0.6, 0.0], [0.48, 0.64, 0.6]], dtype=torch.float64
    )  # a proper rotation, not about Z only
    moved = p @ rot.T + torch.tensor([0.3, -1.2, 0.7], dtype=torch.float64)
    out = RotationTransfer(corpus.faces, corpus.n_vertices)(p[None].numpy(), moved[None].numpy())
    np.testing.assert_allclose(out[0], moved.numpy(), atol=1e-9)


def test_rotation_transfer_broadcasts_one_identity_and_stands_on_the_floor(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 3)
    transfer = RotationTransfer(corpus.faces, corpus.n_vertices)
    one = t.identity[:1].numpy()
    together = transfer(one, t.pose.numpy())
    apart = np.concatenate([transfer(one, t.pose[b : b + 1].numpy()) for b in range(3)])
    np.testing.assert_allclose(together, apart, atol=1e-12)
    np.testing.assert_allclose(together[..., 2].min(1), t.pose[..., 2].amin(1).numpy(), atol=1e-6)
    # the base is the identity's build in the pose: far nearer the truth than the pose is
    centred = lambda x: x - x.mean(1, keepdims=True)  # noqa: E731
    gt, own = t.gt.numpy(), transfer(t.identity.numpy(), t.pose.numpy())
    base_err = np.sqrt(((centred(own) - centred(gt)) ** 2).sum(-1).mean())
    copy_err = np.sqrt(((centred(t.pose.numpy()) - centred(gt)) ** 2).sum(-1).mean())
    assert base_err < 0.6 * copy_err


def test_residual_model_needs_normals():
    with pytest.raises(ValueError, match="normals"):
        BaseResidual(PRESETS["tiny"])


def _model(
    seed=0, trained=False, base_rotations="identity", context=(), foreign_channel=False
) -> BaseResidual:
    torch.manual_seed(seed)
    config = {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": base_rotations,
              "context": list(context), "foreign_channel": foreign_channel}  # fmt: skip
    model = BaseResidual(ModelConfig.from_dict(config))
    if trained:  # non-zero heads, so offsets and shift are not zero
        nn.init.normal_(model.head.weight, std=0.2)
        nn.init.normal_(model.placement[-1].weight, std=0.2)
        nn.init.normal_(model.placement[-1].bias, std=0.05)
        nn.init.normal_(model.anchor.weight, std=0.5)
        nn.init.normal_(model.anchor_gate, std=0.5)
    return model.eval()


def test_untrained_residual_model_answers_its_base(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 3)
    model = _model()
    with torch.no_grad():
        out = run_model(model, t.pose, t.identity, corpus.faces)
    neutral = model.depose(t.identity, corpus.faces).numpy()  # the identity, de-posed
    base = RotationTransfer(corpus.faces, corpus.n_vertices)(neutral, t.pose.numpy())
    np.testing.assert_allclose(out.numpy(), base, atol=2e-5)  # float32 frames, both ways


def _deposer(seed=1) -> BaseResidual:
    """A tiny de-posing network with non-zero heads, so it does correct its base."""
    return _model(seed=seed, trained=True, base_rotations="pose")


@pytest.mark.parametrize("base_rotations", ["identity", "pose", "learnt"])
def test_residual_output_follows_moved_and_turned_inputs(tiny_corpus, base_rotations):
    corpus, t = _triplets(tiny_corpus, 2)
    model = _model(trained=True, base_rotations=base_rotations)
    if base_rotations == "learnt":
        model.attach_deposer(_deposer())
    with torch.no_grad():
        out = run_model(model, t.pose, t.identity, corpus.faces)
        turn = rotation_z(torch.tensor([0.9, 2.5]))
        shift = torch.tensor([[[1.5, -2.0, 0.4]], [[-0.7, 0.2, -0.9]]])
        moved = run_model(
            model, t.pose @ turn.transpose(1, 2) + shift, t.identity + 3.0, corpus.faces
        )
    assert float((out - t.pose).norm(dim=-1).mean()) > 0.01  # the heads do act
    torch.testing.assert_close(moved, out @ turn.transpose(1, 2) + shift, atol=2e-4, rtol=0)


def test_residual_output_of_a_mesh_is_the_same_alone_as_in_a_batch(tiny_corpus):
    # the smoothing counts its steps from each mesh's own edges, not the batch's: two
    # bodies of different builds in one batch each get the answer they get alone
    corpus = Corpus(tiny_corpus)
    t = corpus.sample("train", 4, np.random.default_rng(3), 0.5, 0.5)
    model = _model(trained=True)
    with torch.no_grad():
        both = run_model(model, t.pose[[0, 2]], t.identity[[0, 2]], corpus.faces)
        alone = run_model(model, t.pose[[2]], t.identity[[2]], corpus.faces)
    torch.testing.assert_close(both[1:], alone, atol=2e-5, rtol=0)


def test_make_batch_appends_the_base_of_whole_meshes(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 2)
    model, faces = _model(), torch.as_tensor(corpus.faces)
    edges = mesh_edges(corpus.faces)
    whole = make_batch(
        t, edges, 0, torch.Generator().manual_seed(0), "cpu", faces, base=model.with_base
    )
    sub = make_batch(
        t, edges, 64, torch.Generator().manual_seed(0), "cpu", faces, base=model.with_base
    )
    assert whole.pose.shape == (2, corpus.n_vertices, 21) and sub.pose.shape[-1] == 21
    index = torch.unique(
        edges[torch.randperm(len(edges), generator=torch.Generator().manual_seed(0))[:32]]
    )
    torch.testing.assert_close(sub.pose, whole.pose[:, index])


def _config(corpus, out, **overrides) -> TrainConfig:
    values = dict(corpus=str(corpus), out=str(out), preset="tiny", method="sst_residual",
                  steps=4, batch=2, max_vertices=128, warmup=2, dist_vertices=64,
                  val_every=1000, val_triplets=2, ckpt_every=2, log_every=1, threads=1)  # fmt: skip
    values.update(overrides)
    return TrainConfig(**values)


def _interrupted_at(trainer, step: int):
    """``trainer`` with its ``train_step`` raising Ctrl-C once ``step`` steps are done."""
    train_step = trainer.train_step

    def interrupted():
        if trainer.step == step:
            raise KeyboardInterrupt
        return train_step()

    trainer.train_step = interrupted
    return trainer


def test_residual_training_saves_loads_and_resumes_exactly(tiny_corpus, tmp_path):
    straight, staged = tmp_path / "straight", tmp_path / "staged"
    # the posed training identities are de-posed, as the model de-poses them at inference
    trainer = Trainer(_config(tiny_corpus, straight))
    assert trainer.batches.depose is not None
    trainer.fit(progress=False)
    with pytest.raises(KeyboardInterrupt):
        _interrupted_at(Trainer(_config(tiny_corpus, staged)), 2).fit(progress=False)
    assert read_checkpoint(staged / "last.pt")["step"] == 2
    Trainer(_config(tiny_corpus, staged)).fit(resume=True, progress=False)
    a, b = read_checkpoint(straight / "last.pt"), read_checkpoint(staged / "last.pt")
    assert a["method"] == "sst_residual" and a["step"] == b["step"] == 4
    for k, v in a["generator"].items():  # the batch drawn ahead is drawn again on resume
        torch.testing.assert_close(b["generator"][k], v, rtol=1e-6, atol=1e-7)
    model = load_checkpoint(straight / "last.pt")
    assert isinstance(model, BaseResidual)
    corpus, t = _triplets(tiny_corpus, 2)
    with torch.no_grad():
        out = run_model(model, t.pose, t.identity, corpus.faces)
    assert torch.isfinite(out).all()


def test_deposing_task_trains_exports_and_deposes_posed_identities(
    tiny_corpus, tmp_path, monkeypatch
):
    deposer_run, transfer_run = tmp_path / "deposer", tmp_path / "transfer"
    trainer = Trainer(_config(tiny_corpus, deposer_run, task="depose", val_every=2))
    batch = trainer.batches.draw(torch.Generator().manual_seed(0))
    corpus = trainer.corpus
    reference = torch.as_tensor(trainer.generator.reference_for(corpus.faces, corpus.n_vertices))
    triplets = trainer.batches.deposing(corpus.sample("train", 2, np.random.default_rng(0), 1.0))
    torch.testing.assert_close(triplets.pose, reference[None].expand(2, -1, -1).float())
    torch.testing.assert_close(triplets.gt, corpus.neutral(triplets.target))
    assert (triplets.identity_motion >= 0).all()  # every identity is given in a pose
    assert batch.pose.shape[-1] == 21
    trainer.fit(progress=False)
    trainer.close()
    records = [json.loads(line) for line in (deposer_run / "log.jsonl").read_text().splitlines()]
    val = [r["val"] for r in records if "val" in r][-1]
    assert 0 < val["depose_posed_identity"]["copy_rmse_m"] < 0.5
    Trainer(_config(tiny_corpus, transfer_run)).fit(progress=False)
    exported = tmp_path / "with_deposer.pt"
    export_checkpoint(transfer_run / "last.pt", exported, deposer=deposer_run / "last.pt")
    model = load_checkpoint(exported)
    assert isinstance(model.deposer, BaseResidual) and model.deposer.deposer is None
    _, t = _triplets(tiny_corpus, 2)
    posed = corpus.pose_frames(t.target, t.motion, t.frame)  # identities in a pose of their own
    with torch.no_grad():
        deposed = model.depose(posed, corpus.faces, learnt=learnt_of(model))
        plain = load_checkpoint(transfer_run / "last.pt").depose(posed, corpus.faces)
    assert deposed.shape == posed.shape and torch.isfinite(deposed).all()
    assert (deposed - plain).abs().max() > 1e-6  # the de-poser's correction is used
    neutral = corpus.neutral(t.target)  # below the ramp: never reaches the de-poser
    with torch.no_grad():
        torch.testing.assert_close(
            model.depose(neutral, corpus.faces, learnt=learnt_of(model)), neutral
        )
    with pytest.raises(InputError, match="not a de-posing run"):  # a transfer run is refused
        export_checkpoint(transfer_run / "last.pt", exported, deposer=transfer_run / "last.pt")
    with pytest.raises(ValueError, match="base-reading model"):
        Trainer(_config(tiny_corpus, tmp_path / "plain", method="sst", task="depose"))

    # training with the de-poser in the loop: the posed training identities are de-posed
    # as the exported model de-poses them, and the de-poser's weights stay its own
    looped, deposer = tmp_path / "looped", str(deposer_run / "last.pt")
    trainer = Trainer(_config(tiny_corpus, looped, deposer=deposer))
    generator = trainer.generator
    assert isinstance(generator.deposer, BaseResidual)
    assert not any(k.startswith("deposer.") for k in generator.state_dict())
    alone = load_checkpoint(transfer_run / "last.pt")  # the same design, no de-poser
    assert len(list(generator.parameters())) == len(list(alone.parameters()))
    with torch.no_grad():
        torch.testing.assert_close(trainer.batches.depose(posed, corpus.faces), deposed)
    # a training mesh of more than DEPOSER_VERTICES: the de-poser's network reads a spread
    # subset of it (the whole mesh above at this size), as deposer_run(model, n) does
    import sst_core.batch_source as batch_source

    n = corpus.n_vertices // 3
    monkeypatch.setattr(batch_source, "DEPOSER_VERTICES", n)
    with torch.no_grad():
        subset = trainer.batches.depose(posed, corpus.faces)
        torch.testing.assert_close(
            subset, model.depose(posed, corpus.faces, learnt=learnt_of(model, n))
        )
    assert 1e-6 < float((subset - deposed).abs().max()) < 0.05
    monkeypatch.undo()
    frozen = {id(p) for p in generator.deposer.parameters()}
    trained = [p for group in trainer.g_opt.param_groups for p in group["params"]]
    assert trained and not any(id(p) in frozen for p in trained)  # no optimiser sees it
    assert not any(p.requires_grad for p in generator.deposer.parameters())
    trainer.fit(progress=False)
    trainer.close()
    # --export embeds the run's own de-poser unless told another
    assert train_cli.main(["--out", str(looped), "--export", str(exported)]) == 0
    again = load_checkpoint(exported)
    with torch.no_grad():
        torch.testing.assert_close(
            again.depose(posed, corpus.faces, learnt=learnt_of(again)), deposed
        )
    with pytest.raises(ValueError, match="serves a base-reading model's transfer"):
        Trainer(_config(tiny_corpus, tmp_path / "bad", deposer=deposer, task="depose"))


def test_deposing_task_learns_from_the_posing_bodies(tiny_corpus, tmp_path):
    # the posing bodies, de-posed fully, as a learnt base de-poses
    trainer = Trainer(_config(tiny_corpus, tmp_path / "run", task="depose", val_every=2))
    corpus = trainer.corpus
    t = corpus.sample("train", 3, np.random.default_rng(0), 0.0, 1.0)
    bodies = trainer.batches.deposing(posing_bodies(t))
    torch.testing.assert_close(bodies.gt, corpus.neutral(t.source))
    np.testing.assert_array_equal(bodies.identity_motion, t.motion)
    torch.testing.assert_close(bodies.identity, t.pose)
    assert (bodies.pose == bodies.pose[:1]).all()  # the reference body, every row
    # the batch's bodies go through the model's own de-posing without the ramp
    calls, depose = [], trainer.batches.depose

    def recorded(mesh, faces, **options):
        calls.append(options)
        return depose(mesh, faces, **options)

    trainer.batches.depose = recorded
    batch = trainer.batches.draw(torch.Generator().manual_seed(0))
    assert calls == [{"ramp": False}] and batch.pose.shape[-1] == 21
    trainer.batches.depose = depose
    trainer.fit(progress=False)
    trainer.close()
    lines = (tmp_path / "run" / "log.jsonl").read_text().splitlines()
    val = [r["val"] for r in map(json.loads, lines) if "val" in r][-1]
    assert set(val) == {"depose_posed_identity", "depose_unseen_motion", "depose_random_pose"}
    for split in val.values():
        assert 0 < split["rmse_m"] < 0.5 and 0 < split["copy_rmse_m"] < 0.5


def test_rotation_transfer_iterations_refit_and_refuse_zero(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 2)
    transfer = RotationTransfer(corpus.faces, corpus.n_vertices)
    pose = t.pose.double().numpy()
    before = pose.copy()
    one, two = (transfer(t.identity.numpy(), pose, iterations=k) for k in (1, 2))
    assert np.abs(two - one).max() > 1e-4  # the second local step sees the fit, not the pose
    np.testing.assert_array_equal(pose, before)  # the caller's array is left as it was
    with pytest.raises(ValueError, match="at least 1"):
        transfer(t.identity.numpy(), pose, iterations=0)


def _inputs_of(model, corpus, t):
    """Canonical-free inputs for smooth_correction: the pose, with its base appended."""
    pose = torch.cat([t.pose, torch.zeros_like(t.pose)], dim=-1)  # normals unused here
    return model.with_base(pose, t.identity, corpus.faces)


def test_smoothing_keeps_a_constant_correction_and_removes_noise(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 2)
    model = _model()
    inputs = _inputs_of(model, corpus, t)
    base = inputs[..., 6:9]
    shift = torch.tensor([[[0.03, -0.02, 0.05]], [[-0.01, 0.04, 0.0]]])
    kept = model.smooth_correction(base + shift, inputs, corpus.faces)
    torch.testing.assert_close(kept, base + shift, atol=1e-6, rtol=0)
    noise = 0.01 * torch.randn(base.shape, generator=torch.Generator().manual_seed(0))
    smoothed = model.smooth_correction(base + shift + noise, inputs, corpus.faces) - base
    edges = mesh_edges(np.asarray(corpus.faces))

    def roughness(field):  # mean squared difference across the mesh's edges
        return float(((field[:, edges[:, 0]] - field[:, edges[:, 1]]) ** 2).sum(-1).mean())

    assert roughness(smoothed) < 0.3 * roughness(noise)  # 2 steps on this coarse mesh
    # the mean is kept (a uniform mesh keeps it nearly: the diffusion is not symmetric)
    torch.testing.assert_close(smoothed.mean(1), (shift + noise).mean(1), atol=1e-3, rtol=0)


def test_smoothing_steps_follow_the_mesh_size_and_carry_gradients(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 1)
    model = _model()
    inputs = _inputs_of(model, corpus, t)
    base = inputs[..., 6:9]
    noise = 0.01 * torch.randn(base.shape, generator=torch.Generator().manual_seed(1))
    # a body 100 times larger has edges far longer than the smoothing length: no step
    huge = inputs.clone()
    huge[..., 6:9] = 100.0 * base
    out = model.smooth_correction(100.0 * base + noise, huge, corpus.faces)
    torch.testing.assert_close(out, 100.0 * base + noise, atol=1e-4, rtol=0)
    wanted = (base + noise).requires_grad_(True)
    model.smooth_correction(wanted, inputs, corpus.faces).square().sum().backward()
    assert wanted.grad is not None and float(wanted.grad.abs().sum()) > 0


def test_diffusion_gradient_is_the_transposed_diffusion(tiny_corpus):
    from sst_core.residual import _Diffuse

    corpus = Corpus(tiny_corpus)
    operator = RotationTransfer(corpus.faces, corpus.n_vertices).neighbour_mean
    x = torch.randn(corpus.n_vertices, 1, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: _Diffuse.apply(v, operator, 3), (x,))
    # one step against a loop over the vertices and their 1-rings
    rings = [set() for _ in range(corpus.n_vertices)]
    for a, b in mesh_edges(np.asarray(corpus.faces)).tolist():
        rings[a].add(b)
        rings[b].add(a)
    field = x.detach().numpy()[:, 0]
    naive = [0.5 * (field[v] + np.mean([field[u] for u in ring])) for v, ring in enumerate(rings)]
    step = _Diffuse.apply(x.detach(), operator, 1)[:, 0].numpy()
    np.testing.assert_allclose(step, naive, atol=1e-12)


def _centred_rmse(a, b):
    """Mean RMSE of two batches of meshes, each in its canonical frame (centred, heading)."""
    a, b = torch.as_tensor(a, dtype=torch.float64), torch.as_tensor(b, dtype=torch.float64)
    return float(rmse(identity_frame(a).to_canonical(a), identity_frame(b).to_canonical(b)).mean())


def test_depose_turns_a_posed_identity_into_its_neutral_shape(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    t = corpus.eval_triplets("val_posed_identity", 4)
    assert (t.identity_motion >= 0).all()  # the identity meshes come in a pose
    neutral = corpus.neutral(t.target).numpy()
    deposed = _model().depose(t.identity, corpus.faces)
    before = _centred_rmse(t.identity, neutral)
    after = _centred_rmse(deposed, neutral)
    assert after < 0.2 * before, (before, after)  # 382 mm to 35 on this coarse mesh
    # a neutral identity is read as it is (its de-posed mesh is 11 mm from it here)
    kept = _model().depose(torch.as_tensor(neutral), corpus.faces)
    np.testing.assert_allclose(kept.numpy(), neutral, atol=1e-6)


def test_depose_leaves_an_unknown_topology_as_given(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 1)
    faces = np.asarray(corpus.faces)[:, [0, 2, 1]]  # the same mesh turned inside out
    out = _model().depose(t.identity, faces)
    assert out is t.identity


def test_exported_residual_checkpoint_carries_its_neutral_reference(tiny_corpus, tmp_path):
    from sst_core.checkpoint import export_checkpoint, save_checkpoint
    from sst_core.topology import anny_reference, faces_digest

    corpus = Corpus(tiny_corpus)
    model = _model()
    save_checkpoint(tmp_path / "run.pt", {
        "method": "sst_residual", "model_config": model.config.to_dict(),
        "topology": corpus.config.topology, "n_vertices": corpus.n_vertices,
        "generator": model.state_dict(),
    })  # fmt: skip
    export_checkpoint(tmp_path / "run.pt", tmp_path / "model.pt")
    loaded = load_checkpoint(tmp_path / "model.pt")
    digest, vertices = loaded.reference
    assert digest == faces_digest(corpus.faces)
    np.testing.assert_allclose(vertices, anny_reference(digest, corpus.n_vertices))
    assert loaded.reference_for(np.asarray(corpus.faces), corpus.n_vertices) is vertices


def test_prepare_identity_skips_deposing_an_identity_known_to_be_neutral(tiny_corpus):
    from sst_core.transfer import prepare_identity

    corpus = Corpus(tiny_corpus)
    t = corpus.eval_triplets("val_posed_identity", 1)
    model = _model()
    as_given = prepare_identity(model, t.identity, corpus.faces, neutral=True)
    deposed = prepare_identity(model, t.identity, corpus.faces)
    expected = model.depose(t.identity, corpus.faces)
    torch.testing.assert_close(as_given.canonical, as_given.frame.to_canonical(t.identity))
    torch.testing.assert_close(deposed.canonical, deposed.frame.to_canonical(expected))


def test_make_batch_deposes_only_the_posed_identities(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    posed = corpus.eval_triplets("val_posed_identity", 1)
    neutral = corpus.eval_triplets("val_unseen_identity", 1)
    t = dataclasses.replace(
        neutral,
        **{
            k: torch.cat([getattr(neutral, k), getattr(posed, k)])
            for k in ("pose", "identity", "gt")
        },
        **{
            k: np.concatenate([getattr(neutral, k), getattr(posed, k)])
            for k in ("source", "target", "motion", "frame", "identity_motion", "identity_frame")
        },
    )
    model, faces = _model(), torch.as_tensor(corpus.faces)
    edges = mesh_edges(corpus.faces)
    args = (t, edges, 0, torch.Generator().manual_seed(0), "cpu", faces)
    plain = make_batch(*args, base=model.with_base)
    deposed = make_batch(*args, base=model.with_base, depose=model.depose)
    # the neutral row is read as given; the posed one as its de-posed mesh, in its frame
    torch.testing.assert_close(deposed.identity[0], plain.identity[0])
    expected = model.depose(posed.identity, faces)
    frame = identity_frame(expected)
    torch.testing.assert_close(deposed.identity[1, :, :3], frame.to_canonical(expected)[0])
    assert float((deposed.identity[1] - plain.identity[1]).abs().max()) > 0.05
    # and the base is built from it: the pose inputs change with the identity
    assert float((deposed.pose[1, :, 6:9] - plain.pose[1, :, 6:9]).abs().max()) > 0.01


def test_rotation_transfer_reads_its_rotations_from_a_rest_shape(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 2)
    transfer = RotationTransfer(corpus.faces, corpus.n_vertices)
    ident, pose = t.identity.double().numpy(), t.pose.double().numpy()
    # the identity as its own rest shape is the plain transfer
    np.testing.assert_allclose(transfer(ident, pose, rest=ident), transfer(ident, pose))
    # the posed body's own neutral mesh gives the rotations of the pose itself: closer to
    # the truth than rotations read across two builds
    neutral = corpus.neutral(t.source).double().numpy()
    plain, rotations = transfer(ident, pose, rotations=True)
    own, own_rotations = transfer(ident, pose, rotations=True, rest=neutral)
    assert (rmse_centred(own, t.gt) < rmse_centred(plain, t.gt)).all()  # 8 of 8 triplets here
    assert not np.allclose(own_rotations, rotations)


def test_base_reading_the_pose_rotations_is_the_transfer_from_the_deposed_pose(tiny_corpus):
    from sst_core.frames import canonical_inputs, pose_frame

    corpus, t = _triplets(tiny_corpus, 2)
    model, faces = _model(base_rotations="pose"), torch.as_tensor(corpus.faces)
    with torch.no_grad():
        out = run_model(model, t.pose, t.identity, corpus.faces)
    # untrained, it answers the base: the identity turned by the rotations from the pose,
    # de-posed into the reference's neutral pose, to the pose (in canonical frames)
    ident = identity_frame(t.identity)
    canonical = ident.to_canonical(t.identity)
    frame = pose_frame(t.pose, canonical)
    pose = canonical_inputs(t.pose, frame, faces)[..., :3].double().numpy()
    transfer = RotationTransfer(corpus.faces, corpus.n_vertices)
    reference = torch.as_tensor(model.reference_for(corpus.faces, corpus.n_vertices))[None]
    reference = identity_frame(reference).to_canonical(reference).numpy()
    deposed = transfer(pose, np.broadcast_to(reference, pose.shape))
    base = transfer(canonical.double().numpy(), pose, rest=deposed)
    expected = frame.to_world(torch.as_tensor(base, dtype=torch.float32))
    torch.testing.assert_close(out, expected, atol=2e-5, rtol=0)
    with torch.no_grad():
        plain = run_model(_model(), t.pose, t.identity, corpus.faces)
    assert float((out - plain).norm(dim=-1).mean()) > 1e-3  # the rotations differ
    with pytest.raises(ValueError, match="base_rotations"):
        _model(base_rotations="source")


def test_base_reading_learnt_rotations_reads_the_pose_deposed_by_the_deposer(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 2)
    faces = torch.as_tensor(corpus.faces)
    pose = identity_frame(t.pose).to_canonical(t.pose).double().numpy()
    learnt = _model(base_rotations="learnt")
    with pytest.raises(ValueError, match="de-poser: none is attached"):
        learnt.deposed_pose(pose, corpus.faces)
    learnt.attach_deposer(_deposer())
    run = learnt_of(learnt)
    with pytest.raises(ValueError, match="pass learnt"):
        learnt.deposed_pose(pose, corpus.faces)  # the de-poser is run by whoever is given it
    # the pose de-posed as an identity is (rotation transfer, then the de-poser), in its
    # own canonical frame, the frame the identity is read in
    with torch.no_grad():
        deposed = learnt.depose(torch.as_tensor(pose, dtype=torch.float32), faces, learnt=run)
    expected = identity_frame(deposed).to_canonical(deposed).double().numpy()
    got = learnt.deposed_pose(pose, corpus.faces, run)
    np.testing.assert_allclose(got, expected, atol=1e-5)  # float32, batched alike
    by_transfer = _model(base_rotations="pose").deposed_pose(pose, corpus.faces)
    assert rmse(torch.as_tensor(got), torch.as_tensor(by_transfer)).min() > 1e-3  # it acts
    # a pose near the neutral one is de-posed all the same (as an identity it would be
    # read as given): taken as neutral, it would give the base no rotation at all
    neutral = corpus.neutral(t.target)
    with torch.no_grad():
        torch.testing.assert_close(learnt.depose(neutral, faces, learnt=run), neutral)
    mesh = identity_frame(neutral).to_canonical(neutral)
    near = learnt.deposed_pose(mesh.double().numpy(), corpus.faces, run)
    assert rmse(torch.as_tensor(near), mesh.double()).min() > 1e-3
    # and the base reads its rotations from it
    with torch.no_grad():
        out = run_model(learnt, t.pose, t.identity, corpus.faces)
        plain = run_model(_model(base_rotations="pose"), t.pose, t.identity, corpus.faces)
    assert float((out - plain).norm(dim=-1).mean()) > 1e-3


def test_deposed_poses_are_kept_for_the_same_pose_moved_or_turned(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 2)
    model = _model(base_rotations="pose")
    pose = t.pose.double().numpy()
    first = model.deposed_pose(pose, corpus.faces)
    turn = rotation_z(torch.tensor([0.7, -2.0])).double().numpy()
    moved = np.einsum("bij,bvj->bvi", turn, pose) + np.array([0.4, -1.0, 0.2])
    again = model.deposed_pose(moved, corpus.faces)
    assert len(model._deposed) == 2  # both meshes were found again
    np.testing.assert_array_equal(again, first)
    nudged = pose.copy()
    # two vertices past those compared first, a tenth of a millimetre up and down (the
    # centroid and heading, so the canonical frame, stay as they were)
    nudged[:, SIGNATURE_VERTICES + 10, 2] += 1e-4
    nudged[:, SIGNATURE_VERTICES + 20, 2] -= 1e-4
    model.deposed_pose(nudged, corpus.faces)
    assert len(model._deposed) == 4  # another pose, not one of the kept ones
    # what was kept is what a fresh model computes for the moved poses
    fresh = _model(base_rotations="pose").deposed_pose(moved, corpus.faces)
    np.testing.assert_allclose(fresh, first, atol=1e-8)
    # in training mode (a new pose per pair) nothing is kept, and the result is the same
    training = _model(base_rotations="pose").train()
    np.testing.assert_array_equal(training.deposed_pose(pose, corpus.faces), first)
    assert len(training._deposed) == 0


def test_context_is_each_vertex_neighbourhood_diffused_per_mesh(tiny_corpus):
    corpus, t = _triplets(tiny_corpus, 3)
    model = _model(context=(0.05, 0.15))
    inputs = _inputs_of(model, corpus, t)  # (B, V, 21 + 24)
    assert inputs.shape[-1] == 45
    own = torch.cat([inputs[..., 12:21], inputs[..., :3] - inputs[..., 6:9]], dim=-1)
    near, far = inputs[..., 21:33], inputs[..., 33:45]
    transfer = model.transfer_for(torch.as_tensor(corpus.faces), corpus.n_vertices)
    steps = [[residual._diffusion_steps(length, residual._mean_edge(b, transfer))
              for b in inputs[..., 6:9]] for length in (0.05, 0.15)]  # fmt: skip
    assert all(0 < a < b for a, b in zip(*steps))  # both lengths diffuse, the second further
    # each mesh's context is its own diffusion: by hand, one mesh at a time
    for b in range(3):
        values = own[b].double().numpy()
        for step in range(max(steps[0][b], steps[1][b])):
            if step == steps[0][b]:
                np.testing.assert_allclose(near[b].numpy(), values, atol=1e-5)
            values = 0.5 * (values + transfer.neighbour_mean @ values)
        np.testing.assert_allclose(far[b].numpy(), values, atol=1e-5)
    # a mesh alone gets what it gets in a batch (its own steps, not the batch's)
    one = dataclasses.replace(t, pose=t.pose[1:2], identity=t.identity[1:2])
    alone = _inputs_of(model, corpus, one)
    torch.testing.assert_close(alone[0, :, 21:], inputs[1, :, 21:], atol=1e-6, rtol=0)

    def roughness(field):  # mean squared difference across the mesh's edges
        edges = mesh_edges(np.asarray(corpus.faces))
        return float(((field[:, edges[:, 0]] - field[:, edges[:, 1]]) ** 2).sum(-1).mean())

    assert roughness(far) < roughness(near) < roughness(own)


def test_context_channels_warm_start_as_the_model_without_them(tiny_corpus, tmp_path):
    corpus, t = _triplets(tiny_corpus, 2)
    plain = _model(trained=True, base_rotations="pose")
    path = tmp_path / "plain.pt"
    state = {"generator": plain.state_dict(), "model_config": plain.config.to_dict()}
    torch.save({"format": 2, **state}, path)
    wide = _model(seed=1, base_rotations="pose", context=(0.05,))
    warm_start(wide, str(path))
    wide.eval()
    with torch.no_grad():
        want = run_model(plain, t.pose, t.identity, corpus.faces)
        got = run_model(wide, t.pose, t.identity, corpus.faces)
    torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
    assert wide.encoder[0].in_channels == 33 and not wide.encoder[0].weight[:, 21:].any()


def test_the_foreign_channel_says_whether_the_base_read_the_identity(tiny_corpus, tmp_path):
    corpus, t = _triplets(tiny_corpus, 2)
    pose = torch.cat([t.pose, torch.zeros_like(t.pose)], dim=-1)
    rest = t.identity  # any neutral meshes of the poses will do
    ident = torch.cat([t.identity, torch.zeros_like(t.identity)], dim=-1)
    plain = _model(trained=True, base_rotations="pose")
    flagged = _model(trained=True, base_rotations="pose", foreign_channel=True)
    assert flagged.encoder[0].in_channels == plain.encoder[0].in_channels + 1
    given = flagged.with_base(pose, t.identity, corpus.faces, rest=rest)
    want = plain.with_base(pose, t.identity, corpus.faces, rest=rest)
    torch.testing.assert_close(given[..., :-1], want)  # the channel is appended, last
    assert not given[..., -1].any()  # the pose's own neutral mesh: 0
    foreign = _model(base_rotations="identity", foreign_channel=True)
    read = foreign.with_base(pose, t.identity, corpus.faces)
    assert (read[..., -1] == 1).all()  # rotations from the identity: 1
    # a model without it warm-starts into one with it and computes the same
    path = tmp_path / "plain.pt"
    torch.save({"format": 2, "generator": plain.state_dict(),
                "model_config": plain.config.to_dict()}, path)  # fmt: skip
    warm = _model(seed=1, base_rotations="pose", foreign_channel=True)
    warm_start(warm, str(path))
    warm.eval()
    with torch.no_grad():
        torch.testing.assert_close(warm.deform(given, warm.style(ident)),
                                   plain.deform(want, plain.style(ident)),
                                   atol=1e-6, rtol=0)  # fmt: skip


def _wider(config: ModelConfig, seed=1) -> BaseResidual:
    torch.manual_seed(seed)
    wide = dataclasses.replace(
        config,
        encoder=tuple(2 * w for w in config.encoder),
        decoder=tuple(2 * w for w in config.decoder),
    )
    return BaseResidual(wide)


def test_a_wider_preset_warm_starts_as_the_narrow_model_and_learns_in_its_new_channels(
    tiny_corpus, tmp_path
):
    corpus, t = _triplets(tiny_corpus, 2)
    narrow = _model(trained=True, base_rotations="pose", context=(0.05,))
    path = tmp_path / "narrow.pt"
    state = {"generator": narrow.state_dict(), "model_config": narrow.config.to_dict()}
    torch.save({"format": 2, **state}, path)
    wide = _wider(narrow.config)
    warm_start(wide, str(path))
    wide.eval()
    with torch.no_grad():
        want = run_model(narrow, t.pose, t.identity, corpus.faces)
        got = run_model(wide, t.pose, t.identity, corpus.faces)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    old = narrow.config.decoder[-1]
    assert wide.head.weight.shape[1] == 2 * old and not wide.head.weight[:, old:].any()
    assert wide.blocks[0].conv1.weight[narrow.config.decoder[0]:].any()  # new rows as drawn
    # one gradient step moves the output through the new channels
    wide.train()
    out = run_model(wide, t.pose, t.identity, corpus.faces)
    (out - t.gt).square().mean().backward()
    assert wide.head.weight.grad[:, old:].abs().sum() > 0


def test_a_narrower_preset_is_refused_naming_the_checkpoint(tiny_corpus, tmp_path):
    narrow = _model(base_rotations="pose")
    wide = _wider(narrow.config)
    path = tmp_path / "wide.pt"
    torch.save({"format": 2, "generator": wide.state_dict(),
                "model_config": wide.config.to_dict()}, path)  # fmt: skip
    with pytest.raises(InputError, match=r"wide\.pt: .* can widen a model, not narrow it"):
        warm_start(narrow, str(path))


@pytest.mark.parametrize("context", [(0.0,), (0.05, 0.02), (-0.1, 0.2)])
def test_context_lengths_must_be_positive_and_ascending(tiny_corpus, tmp_path, context):
    with pytest.raises(ValueError, match="context lengths"):
        _model(context=context)
    with pytest.raises(InputError, match="--context"):
        _config(tiny_corpus, tmp_path / "run", context=context).check()


def test_context_trains_resumes_and_loads_from_the_command_line(tiny_corpus, tmp_path):
    out = tmp_path / "run"
    args = ["--corpus", str(tiny_corpus), "--out", str(out), "--preset", "tiny",
            "--method", "sst_residual", "--steps", "2", "--batch", "2", "--max-vertices", "64",
            "--dist-vertices", "32", "--val-every", "1000", "--val-triplets", "1",
            "--ckpt-every", "1", "--threads", "1", "--context", "0.03", "0.06"]  # fmt: skip
    assert train_cli.main(args) == 0
    data = read_checkpoint(out / "last.pt")
    assert data["model_config"]["context"] == [0.03, 0.06]
    assert TrainConfig.from_dict(data["train_config"]).context == (0.03, 0.06)
    model = load_checkpoint(out / "last.pt")
    assert model.config.context == (0.03, 0.06) and model.encoder[0].in_channels == 45
    corpus, t = _triplets(tiny_corpus, 1)
    with torch.no_grad():
        assert torch.isfinite(run_model(model, t.pose, t.identity, corpus.faces)).all()
    assert train_cli.main(args[:9] + ["4"] + args[10:] + ["--resume"]) == 0
    assert read_checkpoint(out / "last.pt")["step"] == 4


def test_fitted_base_trains_on_the_poses_true_neutral_meshes(tiny_corpus, tmp_path, monkeypatch):
    # base_rotations "fitted": in training the base reads each pose's own neutral mesh
    # from the corpus (which anny's fit stands in for at inference), not a de-posed pose
    deposer_run = tmp_path / "deposer"
    Trainer(_config(tiny_corpus, deposer_run, task="depose", steps=2)).fit(progress=False)
    config = _config(tiny_corpus, tmp_path / "fitted", base_rotations="fitted",
                     deposer=str(deposer_run / "last.pt"), steps=2, val_every=2,
                     identity_posed=0.0)  # fmt: skip
    trainer = Trainer(config)
    import sst_core.batch_source as batch_source
    from sst_core.frames import canonical_inputs, pose_frame

    seen = []
    whole_inputs = batch_source.whole_inputs

    def spying(triplets, *args):
        seen.append(triplets)
        return whole_inputs(triplets, *args)

    monkeypatch.setattr(batch_source, "whole_inputs", spying)
    whole = trainer.batches.draw_whole()
    corpus, t = trainer.corpus, seen[-1]
    torch.testing.assert_close(t.pose_rest, corpus.neutral(t.source))
    # the base channels are those of the rotations from the true neutral meshes
    rest = identity_frame(t.pose_rest).to_canonical(t.pose_rest)
    faces = torch.as_tensor(corpus.faces)
    id_frame = identity_frame(t.identity)
    identity = id_frame.to_canonical(t.identity)
    frame = pose_frame(t.pose, identity)
    pose = canonical_inputs(t.pose, frame, faces)
    expected = trainer.generator.with_base(pose, identity, faces, rest=rest)
    torch.testing.assert_close(whole.pose, expected, atol=1e-5, rtol=0)
    by_deposer = learnt_of(trainer.generator)
    learnt = trainer.generator.with_base(pose, identity, faces, learnt=by_deposer)  # de-posed
    assert float((learnt[..., 6:9] - expected[..., 6:9]).norm(dim=-1).mean()) > 1e-4
    # validation reads the true neutral meshes too, kept for its poses
    trainer.fit(progress=False)
    trainer.close()
    v = corpus.eval_triplets("val_random_pose", 2)
    mesh = identity_frame(v.pose).to_canonical(v.pose).double().numpy()
    kept = trainer.generator.eval().deposed_pose(mesh, corpus.faces)
    neutral = corpus.neutral(v.source).double()
    np.testing.assert_allclose(kept, identity_frame(neutral).to_canonical(neutral), atol=1e-6)
    with pytest.raises(InputError, match="'fitted' de-poses the pose by a de-poser"):
        _config(tiny_corpus, "unused", base_rotations="fitted").check()
