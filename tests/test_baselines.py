"""Baselines: NPT and its max-pool variant (widths, vertex order, centring), copy input."""

import numpy as np
import pytest
import torch
from torch import nn

from sst_core.baselines import (
    NPT_SCALE,
    CopyInput,
    NeuralPoseTransfer,
    NeuralPoseTransferMaxPool,
    npt_widths,
)
from sst_core.checkpoint import load_checkpoint, read_checkpoint
from sst_core.generators import GENERATORS, build_generator
from sst_core.model import (
    PRESETS,
    AdaptiveResBlock,
    count_parameters,
)
from sst_core.train import TrainConfig, Trainer
from sst_core.transfer import run_model, transfer

NPTS = ("npt", "npt_maxpool")


def _inputs(b=2, v=60, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    size = torch.tensor([0.5, 0.3, 1.7], dtype=torch.float64)  # a body's bounding box
    pose = torch.rand(b, v, 3, generator=g, dtype=torch.float64) * size
    identity = torch.rand(b, v, 3, generator=g, dtype=torch.float64) * size
    return pose.to(dtype), identity.to(dtype)


def _model(method, preset="tiny", seed=0, dtype=torch.float32):
    # identities between models are checked in float64: the max-pool variant's
    # unnormalised first block amplifies float32 rounding to ~1e-4
    torch.manual_seed(seed)
    return build_generator(method, PRESETS[preset]).to(dtype).eval()


def test_registered_by_name():
    assert {"sst", "sst_residual", "sst_absolute", *NPTS, "copy_input"} == set(GENERATORS)
    assert isinstance(build_generator("npt", PRESETS["tiny"]), NeuralPoseTransfer)
    assert isinstance(build_generator("npt_maxpool", PRESETS["tiny"]), NeuralPoseTransferMaxPool)
    assert isinstance(build_generator("copy_input", PRESETS["tiny"]), CopyInput)


def test_paper_preset_has_npt_widths():
    npt = NeuralPoseTransfer(PRESETS["paper"])
    convs = lambda cs: [(c.in_channels, c.out_channels) for c in cs]  # noqa: E731
    assert convs(npt.encoder) == [(3, 64), (64, 128), (128, 1024)]
    assert all(isinstance(n, nn.InstanceNorm1d) for n in npt.encoder_norms)
    assert convs(npt.stage_convs) == [(1027, 1027), (1027, 513), (513, 256)]
    assert all(isinstance(b, AdaptiveResBlock) for b in npt.blocks)
    assert convs([npt.blocks[1].conv1, npt.blocks[1].conv_s]) == [(513, 513)] * 2
    assert convs([npt.head]) == [(256, 3)]


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_widths_scale_with_the_preset(preset):
    config = PRESETS[preset]
    widths = npt_widths(config)
    assert widths[0] == config.encoder[-1] + 3
    assert widths[1:] == tuple((widths[0] * d) // config.decoder[0] for d in config.decoder[1:])
    # equal size: within 10 % of the paper network at the same preset
    ours = count_parameters(build_generator("sst", config))
    assert abs(count_parameters(NeuralPoseTransfer(config)) / ours - 1) < 0.1


@pytest.mark.parametrize("method", NPTS)
@pytest.mark.parametrize("preset", ["tiny", "small"])
def test_shapes_and_bounded_coordinates(method, preset):
    pose, identity = _inputs()
    model = _model(method, preset)
    nn.init.normal_(model.head.weight, std=100.0)  # saturate the tanh
    out = model(pose, identity)
    assert out.shape == pose.shape and out.dtype == pose.dtype
    assert out.abs().max() <= NPT_SCALE + 1e-5  # in the pose's canonical frame
    assert out.abs().max() > 0.9 * NPT_SCALE


@pytest.mark.parametrize("method", NPTS)
def test_output_is_placed_at_the_pose(method):
    from sst_core.transfer import run_model

    pose, identity = _inputs(dtype=torch.float64)
    model = _model(method, dtype=torch.float64)
    out = run_model(model, pose, identity)
    shift = torch.tensor([0.7, -1.3, -0.4], dtype=torch.float64)
    assert torch.allclose(run_model(model, pose + shift, identity), out + shift, atol=1e-10)
    # where the identity stands does not matter, only its shape
    assert torch.allclose(run_model(model, pose, identity + shift), out, atol=1e-10)


@pytest.mark.parametrize("method", NPTS)
def test_output_depends_on_pose_and_identity(method):
    pose, identity = _inputs()
    other_pose, other_identity = _inputs(seed=1)
    model = _model(method)
    out = model(pose, identity)
    assert (model(other_pose, identity) - out).abs().max() > 1e-4
    assert (model(pose, other_identity) - out).abs().max() > 1e-4


def test_npt_output_follows_a_shared_vertex_order():
    pose, identity = _inputs(dtype=torch.float64)
    model = _model("npt", dtype=torch.float64)
    perm = torch.randperm(pose.shape[1], generator=torch.Generator().manual_seed(3))
    out = model(pose, identity)
    assert torch.allclose(model(pose[:, perm], identity[:, perm]), out[:, perm], atol=1e-10)


def test_max_pool_output_is_in_the_identity_vertex_order():
    pose, identity = _inputs(dtype=torch.float64)
    model = _model("npt_maxpool", dtype=torch.float64)
    g = torch.Generator().manual_seed(4)
    p, q = torch.randperm(pose.shape[1], generator=g), torch.randperm(pose.shape[1], generator=g)
    out = model(pose, identity)
    # the pose enters only through a global code: its order is irrelevant
    assert torch.allclose(model(pose[:, q], identity[:, p]), out[:, p], atol=1e-10)


@pytest.mark.parametrize("method", (*NPTS, "copy_input"))
def test_style_then_deform_equals_forward(method):
    pose, identity = _inputs(b=3, dtype=torch.float64)
    model = _model(method, dtype=torch.float64)
    style = model.style(identity)
    assert torch.allclose(model.deform(pose, style), model(pose, identity), atol=1e-10)
    one = model.style(identity[:1])  # batch 1 broadcasts
    assert torch.allclose(model.deform(pose, one), model(pose, identity[:1].expand(3, -1, -1)),
                          atol=1e-10)  # fmt: skip


@pytest.mark.parametrize("method", (*NPTS, "copy_input"))
def test_transfer_api_runs_baselines(method):
    pose, identity = _inputs(b=5)
    model = _model(method)
    out = transfer(model, identity[0].numpy(), pose.numpy(), batch_size=2)
    expected = run_model(model, pose, identity[:1].expand(5, -1, -1)).detach().numpy()
    np.testing.assert_allclose(out, expected, atol=1e-4)  # float32: 0.1 mm


def test_copy_input_is_the_pose_without_parameters():
    pose, identity = _inputs()
    model = CopyInput()
    assert count_parameters(model) == 0
    assert torch.equal(model(pose, identity), pose)


@pytest.mark.parametrize("method", NPTS)
def test_trains_through_the_trainer_and_round_trips(method, tiny_corpus, tmp_path):
    config = TrainConfig(
        corpus=str(tiny_corpus), out=str(tmp_path / method), preset="tiny", method=method,
        steps=3, batch=2, max_vertices=128, warmup=1, dist_vertices=32, val_every=3,
        val_triplets=4, ckpt_every=3, log_every=1,
    )  # fmt: skip
    trainer = Trainer(config)
    before = {k: v.clone() for k, v in trainer.generator.state_dict().items()}
    metrics = trainer.fit(progress=False)
    assert all(np.isfinite(m["rmse_m"]) for k, m in metrics.items() if k != "step")
    after = trainer.generator.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)

    path = tmp_path / method / "last.pt"
    assert read_checkpoint(path)["method"] == method
    loaded = load_checkpoint(path)
    assert type(loaded) is type(trainer.generator)
    assert loaded.config.normals  # the trainer's default recipe reads normals
    pose, identity = _inputs(v=615)
    faces = trainer.corpus.faces
    trainer.generator.eval()
    with torch.no_grad():
        assert torch.allclose(
            run_model(loaded, pose, identity, faces),
            run_model(trainer.generator, pose, identity, faces),
        )
