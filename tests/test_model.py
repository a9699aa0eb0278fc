"""The network of the paper's Table 1, its presets, and the per-vertex properties."""

import pytest
import torch
from torch import nn

from sst_core.generators import build_generator
from sst_core.model import (
    PRESETS,
    AdaptiveResBlock,
    Discriminator,
    Generator,
    ModelConfig,
    count_parameters,
)


def _conv_widths(convs) -> list:
    return [(c.in_channels, c.out_channels, c.kernel_size[0]) for c in convs]


def _arb_parameters(c: int) -> int:
    convs = 3 * (c * c + c)  # conv1, conv2, shortcut conv
    adain = 3 * 2 * (3 * c + c)  # three AdaINs, gamma and beta each a 1x1 conv 3 -> c
    return convs + adain


def test_paper_preset_matches_table_1():
    g = Generator(PRESETS["paper"])
    assert _conv_widths(g.encoder) == [(3, 64, 1), (64, 128, 1), (128, 1024, 1)]
    assert _conv_widths(g.stage_convs) == [(1024, 1024, 1), (1024, 512, 1), (512, 256, 1)]
    assert [n.num_features for n in g.stage_norms] == [1024, 512, 256]
    assert all(isinstance(n, nn.InstanceNorm1d) for n in g.stage_norms)
    for block, width in zip(g.blocks, (1024, 512, 256)):
        assert isinstance(block, AdaptiveResBlock)
        assert _conv_widths([block.conv1, block.conv2, block.conv_s]) == [(width, width, 1)] * 3
        for norm in (block.norm1, block.norm2, block.norm_s):
            assert _conv_widths([norm.gamma, norm.beta]) == [(3, width, 1)] * 2
    assert _conv_widths([g.head]) == [(256, 3, 1)]

    encoder = (3 * 64 + 64) + (64 * 128 + 128) + (128 * 1024 + 1024)
    stages = (1024 * 1024 + 1024) + (1024 * 512 + 512) + (512 * 256 + 256)
    blocks = sum(_arb_parameters(c) for c in (1024, 512, 256))
    head = 256 * 3 + 3
    assert count_parameters(g) == encoder + stages + blocks + head == 6_024_323


def test_encoder_uses_relu_and_output_is_bounded_by_tanh():
    g = Generator(PRESETS["tiny"])
    pose = torch.rand(2, 40, 3)
    assert (g.features(pose) >= 0).all()  # ReLU after every encoder conv
    nn.init.normal_(g.head.weight, std=100.0)  # saturate the tanh
    offsets = g(pose, torch.rand(2, 40, 3)) - pose
    assert offsets.abs().max() <= g.config.output_scale + 1e-6
    assert offsets.abs().max() > 0.9 * g.config.output_scale


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shapes_and_dtypes_per_preset(preset, dtype):
    g = Generator(PRESETS[preset]).to(dtype)
    d = Discriminator(PRESETS[preset]).to(dtype)
    pose, identity = torch.rand(3, 37, 3, dtype=dtype), torch.rand(3, 37, 3, dtype=dtype)
    out = g(pose, identity)
    assert out.shape == (3, 37, 3) and out.dtype == dtype
    assert g.features(pose).shape == (3, PRESETS[preset].encoder[-1], 37)
    logits = d(out)
    assert logits.shape == (3,) and logits.dtype == dtype


def test_zero_head_starts_as_copy_of_the_input():
    g = Generator(PRESETS["small"])
    pose = torch.rand(2, 30, 3)
    assert torch.equal(g(pose, torch.rand(2, 30, 3)), pose)


def test_presets_are_ordered_by_size():
    sizes = [count_parameters(Generator(PRESETS[p])) for p in ("tiny", "small", "paper")]
    assert sizes == sorted(sizes)


def test_config_round_trips_through_dict():
    for config in PRESETS.values():
        assert ModelConfig.from_dict(config.to_dict()) == config


def test_build_generator_unknown_method_is_a_keyerror():
    assert isinstance(build_generator("sst", PRESETS["tiny"]), Generator)
    with pytest.raises(KeyError, match="unknown method"):
        build_generator("no-such-method", PRESETS["tiny"])


def _perturbed(preset="tiny") -> Generator:
    torch.manual_seed(0)
    g = Generator(PRESETS[preset])
    nn.init.normal_(g.head.weight, std=0.1)
    return g


def test_layers_are_per_vertex_up_to_instance_norm_statistics():
    """Permuting vertices permutes the output: no layer mixes vertices."""
    g = _perturbed()
    pose, identity = torch.rand(2, 50, 3), torch.rand(2, 50, 3)
    perm = torch.randperm(50)
    out = g(pose, identity)
    out_perm = g(pose[:, perm], identity[:, perm])
    torch.testing.assert_close(out_perm, out[:, perm], atol=1e-5, rtol=1e-5)


def test_style_once_equals_forward():
    g = _perturbed()
    pose, identity = torch.rand(4, 30, 3), torch.rand(1, 30, 3)
    style = g.style(identity)  # batch 1 broadcasts over the frames
    torch.testing.assert_close(g.deform(pose, style), g(pose, identity.expand(4, -1, -1)))


def test_world_translation_and_heading_do_not_matter():
    """Through run_model: moving or turning pose and identity moves or turns the output."""
    from sst_core.frames import rotation_z
    from sst_core.transfer import run_model

    g = _perturbed().double()
    pose = torch.rand(2, 30, 3, dtype=torch.float64) * torch.tensor([0.5, 0.3, 1.7]).double()
    identity = pose.flip(0) * 1.1
    out = run_model(g, pose, identity)
    shift = torch.tensor([0.7, -1.3, -0.9], dtype=torch.float64)
    torch.testing.assert_close(run_model(g, pose + shift, identity - 3 * shift), out + shift)
    turn = rotation_z(torch.tensor([2.1, -0.7], dtype=torch.float64)).transpose(1, 2)
    other = rotation_z(torch.tensor([0.3, 1.9], dtype=torch.float64)).transpose(1, 2)
    torch.testing.assert_close(run_model(g, pose @ turn, identity @ other), out @ turn)


def test_normals_config_adds_three_input_channels_everywhere():
    config = ModelConfig(encoder=(8, 8, 8), decoder=(8, 8, 8), normals=True)
    g = Generator(config)
    assert config.in_channels == 6 and g.encoder[0].in_channels == 6
    assert all(b.norm1.gamma.in_channels == 6 for b in g.blocks)
    assert ModelConfig.from_dict(config.to_dict()) == config
    assert g(torch.rand(2, 20, 6), torch.rand(2, 20, 6)).shape == (2, 20, 3)


def test_discriminator_accepts_any_vertex_count():
    d = Discriminator(PRESETS["tiny"])
    assert d(torch.rand(2, 10, 3)).shape == (2,)
    assert d(torch.rand(2, 1000, 3)).shape == (2,)


def test_batched_forward_equals_one_frame_at_a_time_in_float64():
    g = _perturbed().double()
    pose, identity = torch.rand(5, 40, 3, dtype=torch.float64), torch.rand(1, 40, 3).double()
    style = g.style(identity)
    one = torch.cat([g.deform(pose[i : i + 1], style) for i in range(5)])
    torch.testing.assert_close(g.deform(pose, style), one, rtol=0, atol=1e-12)
