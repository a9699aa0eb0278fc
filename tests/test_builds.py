"""Builds past anny's phenotype space and other meshings, in training batches and validation."""

import numpy as np
import pytest
import torch

from sst_core.batch_source import BatchSource
from sst_core.batches import deposed_identities
from sst_core.body import Identity, get_body
from sst_core.builds import RANGES, Build, build_offsets, eval_builds, random_build, with_builds
from sst_core.corpus import Corpus
from sst_core.external import enclosed_volume
from sst_core.geometry import vertex_normals
from sst_core.heldout import build_triplets
from sst_core.meshing import resample
from sst_core.model import PRESETS, Generator
from sst_core.train import Trainer
from sst_core.train_config import TrainConfig

TOPOLOGY = "notoes_collapse5pc"


def _volumes(builds) -> np.ndarray:
    body = get_body(TOPOLOGY)
    rest = body.rest_shape([Identity("x", {})] * len(builds))
    shape = with_builds(rest, builds, torch.as_tensor(body.faces))
    neutral = body.pose(shape, *body.neutral_pose(len(builds)))
    return enclosed_volume(neutral.double().numpy(), body.faces)


def test_a_build_makes_its_region_heavier_or_thinner_and_nothing_else():
    heavy = {name: RANGES[name][1] for name in RANGES}
    thin = {name: RANGES[name][0] for name in RANGES}
    v = _volumes([None, Build(), Build(**heavy), Build(**thin), Build(belly=0.1)])
    assert v[1] == pytest.approx(v[0], abs=1e-12)  # no build, no change
    assert v[2] > 1.8 * v[0] and v[3] < 0.85 * v[0] and v[0] < v[4] < v[2]

    body = get_body(TOPOLOGY)
    rest = body.rest_shape([Identity("x", {})]).vertices[0]
    rest = rest - torch.tensor([0.0, 0.0, float(rest[:, 2].min())])
    normals = vertex_normals(rest[None], torch.as_tensor(body.faces))[0]
    height = rest[:, 2].max()
    field = build_offsets(rest, normals, Build(belly=0.1), height)
    moved = field.norm(dim=-1) > 0.01
    assert moved.any()
    direction = field[moved].sum(0) / field[moved].sum(0).norm()
    assert direction[1] < -0.9  # it pushes the front forward (anny faces -Y)
    h = rest[moved, 2] / height
    assert h.min() > 0.4 and h.max() < 0.75  # between the hips and the chest
    assert field[rest[:, 2] < 0.1 * height].abs().max() < 1e-6  # the feet stay on the floor


def test_builds_outside_their_range_are_refused_and_draws_are_seeded():
    with pytest.raises(ValueError, match="belly"):
        Build(belly=1.0)
    a = [random_build(np.random.default_rng(3)) for _ in range(2)]
    assert a[0] == a[1] and a[0] != random_build(np.random.default_rng(4))
    assert eval_builds(5) == eval_builds(5)
    drawn = {random_build(np.random.default_rng(s)) for s in range(200)}
    assert not drawn & set(eval_builds(48))


def test_sampling_with_builds_poses_exact_ground_truth(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    plain = corpus.sample("train", 4, np.random.default_rng(0), 0.5, 0.5)
    same = corpus.sample("train", 4, np.random.default_rng(0), 0.5, 0.5, build_share=0.0)
    assert plain.source_builds is None and torch.equal(plain.gt, same.gt)  # nothing more drawn

    t = corpus.sample("train", 6, np.random.default_rng(1), 0.5, 0.5, build_share=1.0)
    assert all(b is not None for b in t.source_builds + t.target_builds)
    gt = corpus.pose_frames(t.target, t.motion, t.frame, t.target_builds)
    pose = corpus.pose_frames(t.source, t.motion, t.frame, t.source_builds)
    torch.testing.assert_close(t.gt, gt)
    torch.testing.assert_close(t.pose, pose)
    neutral = t.identity_motion < 0
    torch.testing.assert_close(t.identity[neutral],
                               corpus.neutral(t.target, t.target_builds)[neutral])  # fmt: skip
    bare = corpus.pose_frames(t.target, t.motion, t.frame)
    assert (t.gt - bare).norm(dim=-1).amax() > 0.01  # the builds are there


def _config(corpus, out, **overrides) -> TrainConfig:
    values = dict(corpus=str(corpus), out=str(out), preset="tiny", steps=4, batch=2,
                  max_vertices=64, warmup=1, dist_vertices=32, val_every=1000,
                  val_triplets=4, ckpt_every=1000, log_every=1, threads=1)  # fmt: skip
    values.update(overrides)
    return TrainConfig(**values)


def test_a_meshing_batch_is_the_same_triplets_on_another_meshing(tiny_corpus, tmp_path):
    corpus = Corpus(tiny_corpus)
    config = _config(tiny_corpus, tmp_path, meshing_share=1.0, meshings=2, build_share=0.5)
    source = BatchSource(config, corpus, Generator(PRESETS["tiny"]), torch.device("cpu"), 0,
                         torch.Generator().manual_seed(0))  # fmt: skip
    whole, edges = source.draw_whole(with_edges=True)
    meshings = [source.meshing(i)[0] for i in range(2)]
    n = whole.gt.shape[1]
    assert n in [m.n_vertices for m in meshings] and n != corpus.n_vertices
    assert int(edges.max()) == n - 1

    # the ground truth is the corpus's, resampled: drawn again from the same state
    again = BatchSource(config, corpus, Generator(PRESETS["tiny"]), torch.device("cpu"), 0,
                        torch.Generator().manual_seed(0))  # fmt: skip
    t = corpus.sample("train", 2, again.rng, config.identity_posed, config.random_share, 0.5)
    m = meshings[int(again.rng.integers(2))] if again.rng.random() < 1.0 else None
    gt = resample(t.gt, corpus.faces, m.face_index, m.weights)
    assert gt.shape[1] == n
    # whole.gt is in the pose's canonical frame: compare shapes up to that rigid move
    def distances(x):
        x = torch.as_tensor(x).double()
        return (x[:, None] - x[None]).norm(dim=-1)

    torch.testing.assert_close(distances(whole.gt[0]), distances(gt[0]), atol=1e-5, rtol=0)


def _fitted_model() -> torch.nn.Module:
    """A tiny fitted-base transfer model that reads the foreign channel, de-poser attached."""
    from sst_core.model import ModelConfig
    from sst_core.residual import BaseResidual

    def model(base_rotations, foreign_channel, seed):
        torch.manual_seed(seed)
        config = {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": base_rotations,
                  "foreign_channel": foreign_channel}  # fmt: skip
        return BaseResidual(ModelConfig.from_dict(config)).eval()

    generator = model("fitted", True, 0)
    generator.attach_deposer(model("pose", False, 1))
    return generator


@pytest.mark.parametrize("mapped", [False, True])
def test_a_mapped_meshing_batch_reads_the_poses_neutral_meshes(tiny_corpus, tmp_path, mapped):
    """Through the registration (``mapped_share``) the base reads the poses' neutral meshes,
    resampled, and the identities are de-posed on anny's topology; otherwise it reads the
    identity's rotations (the foreign channel says which)."""
    corpus = Corpus(tiny_corpus)
    config = _config(tiny_corpus, tmp_path, meshing_share=1.0, meshings=1, identity_posed=1.0,
                     mapped_share=float(mapped), base_rotations="fitted",
                     deposer="given")  # fmt: skip

    def source():
        return BatchSource(config, corpus, _fitted_model(), torch.device("cpu"), 0,
                           torch.Generator().manual_seed(0))  # fmt: skip

    drawn = source()
    whole = drawn.draw_whole()
    assert whole.pose.shape[1] == drawn.meshing(0)[0].n_vertices
    assert (whole.pose[..., -1] == float(not mapped)).all()
    # the identity read: de-posed on anny's topology, then resampled (mapped), or as given
    again = source()
    t = corpus.sample("train", 2, again.rng, 1.0, config.random_share, 0.0)
    m = drawn.meshing(0)[0]
    want = deposed_identities(t, again.faces, again.depose).identity if mapped else t.identity
    want = resample(want, corpus.faces, m.face_index, m.weights)

    def distances(x):
        x = torch.as_tensor(x).double()
        return (x[:, None] - x[None]).norm(dim=-1)

    torch.testing.assert_close(distances(whole.identity[0, :, :3]), distances(want[0]),
                               atol=1e-5, rtol=0)  # fmt: skip


def test_a_meshing_batch_reads_its_rotations_per_bone_with_meshing_bones(tiny_corpus, tmp_path):
    """``meshing_bones``: a meshing batch that is not mapped reads the identity's rotations per
    bone of anny's skinning at the meshing's vertices, as inference does where anny does not
    fit; the same triplets and frames as per 1-ring, only the base differs."""
    from sst_core.rotation_transfer import RotationTransfer

    corpus = Corpus(tiny_corpus)
    wholes = {}
    for bones in (False, True):
        config = _config(tiny_corpus, tmp_path, meshing_share=1.0, meshings=1,
                         identity_posed=0.0, base_rotations="fitted", deposer="given",
                         meshing_bones=bones)  # fmt: skip
        source = BatchSource(config, corpus, _fitted_model(), torch.device("cpu"), 0,
                             torch.Generator().manual_seed(0))  # fmt: skip
        wholes[bones] = source.draw_whole()
    weights = source.meshing_bones(0)  # (W, J)
    meshing = source.meshing(0)[0]
    assert weights.shape == (meshing.n_vertices, get_body(corpus.config.topology).n_bones)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    plain, per_bone = wholes[False], wholes[True]
    torch.testing.assert_close(per_bone.identity, plain.identity)
    torch.testing.assert_close(per_bone.pose[..., :6], plain.pose[..., :6])  # the pose itself
    assert (per_bone.pose[..., -1] == 1.0).all()  # still the identity's rotations
    # the base (channels 6:9) is the rotation transfer per bone of the canonical meshes
    transfer = RotationTransfer(meshing.faces, meshing.n_vertices)
    identity = per_bone.identity[..., :3].double().numpy()
    posed = per_bone.pose[..., :3].double().numpy()
    want = transfer(identity, posed, bones=weights)
    np.testing.assert_allclose(per_bone.pose[..., 6:9].numpy(), want, atol=1e-5)
    assert np.abs(plain.pose[..., 6:9].numpy() - want).max() > 1e-3


def test_a_run_with_builds_and_meshings_resumes_exactly(tiny_corpus, tmp_path):
    cfg = dict(build_share=0.5, meshing_share=0.5, meshings=2, steps=4, ckpt_every=2)
    straight = tmp_path / "straight"
    Trainer(_config(tiny_corpus, straight, **cfg)).fit(progress=False)
    broken = tmp_path / "broken"
    Trainer(_config(tiny_corpus, broken, **{**cfg, "steps": 2})).fit(progress=False)
    Trainer(_config(tiny_corpus, broken, **cfg)).fit(resume=True, progress=False)

    def losses(run):
        import json

        rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
        return [(r["step"], r["rec"]) for r in rows if "rec" in r]

    a, b = dict(losses(straight)), dict(losses(broken))
    assert sorted(a) == [1, 2, 3, 4]
    for step in (3, 4):
        assert b[step] == pytest.approx(a[step], rel=1e-6)


def test_the_held_out_build_split_has_exact_ground_truth(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    t = build_triplets(corpus)
    plain = corpus.eval_triplets("val_unseen_both")
    builds = eval_builds(len(t.target))
    assert t.target_builds == tuple(builds)
    torch.testing.assert_close(t.gt, corpus.pose_frames(t.target, t.motion, t.frame, builds))
    torch.testing.assert_close(t.pose, plain.pose)
    changed = [b for b, build in enumerate(builds) if build != Build()]
    assert changed and (t.gt[changed] - plain.gt[changed]).norm(dim=-1).amax() > 0.005
