"""The shape-style-transfer network (the paper's Table 1) and its discriminator.

Every layer works per vertex (1x1 convolutions) except the statistics of the instance
normalisations, so a model trained on random vertex subsets runs on whole meshes.

Generator: a PointNet-like encoder reads the posed mesh; a decoder of
convolution + InstanceNorm + adaptive residual blocks, whose AdaIN scale and shift come
per vertex from the identity mesh, predicts the deformation of the posed mesh toward the
identity's body shape. The output is ``pose + scale * tanh(decoder)``.

Inputs are in canonical frames (:mod:`sst_core.frames`): every generator here sees the
identity and the pose already centred and turned, and answers in the pose's canonical
frame; :func:`sst_core.transfer.run_model` moves meshes in and out. With
``ModelConfig.normals`` each vertex also carries its unit normal (channels 3-5), which
tells a per-vertex network which way the surface faces there.

The modulation is ``IN(x) * (1 + gamma) + beta`` (SPADE's form), not NPT's
``IN(x) * gamma + beta``: with ``gamma`` starting near zero it starts as plain instance
normalisation, which keeps the first steps from collapsing or diverging.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Widths of a generator and its discriminator.

    Parameters
    ----------
    encoder : tuple of int
        Channels of the encoder's 1x1 convolutions (paper: 64, 128, 1024).
    decoder : tuple of int
        Channels of the decoder's three stages (paper: 1024, 512, 256).
    output_scale : float
        Largest displacement per coordinate in metres (the tanh's scale).
    discriminator : tuple of int
        Per-vertex channels of the PointNet discriminator before its global pooling.
    normals : bool
        Feed each vertex's unit normal beside its coordinates, to the encoder and to the
        AdaIN modulations (6 input channels instead of 3).
    base_rotations : str
        :class:`~sst_core.residual.BaseResidual` only: where its base reads each vertex's
        rotation into the pose. ``"identity"``: from the identity's 1-rings to the
        pose's. ``"pose"``: from the posed body's own, de-posed into the neutral pose,
        so that the two bodies' difference in build (and the identity's garments) does
        not turn the rotations (``bench/bench_base.py``). ``"learnt"``: as ``"pose"``,
        de-posed further by the model's de-posing network
        (:meth:`~sst_core.residual.BaseResidual.attach_deposer`), which keeps the body's
        lengths better. ``"fitted"``: from the posed body's own neutral mesh (the
        corpus's in training, anny fitted to the moving body at inference; the learnt
        de-poser where it cannot be fitted).
    context : tuple of float
        :class:`~sst_core.residual.BaseResidual` only: lengths in metres, ascending, over
        which each vertex's 1-ring rotation and its pose-minus-base gap are also averaged
        along the surface and read by the encoder beside the vertex's own, so that a
        vertex sees how its neighbourhood bends. Empty: each vertex reads its own alone.
    foreign_channel : bool
        :class:`~sst_core.residual.BaseResidual` only: one more input channel, 1 where the
        base read its rotations from the identity because the template has no neutral
        mesh of the posed body to read them from (not anny's: the base then carries the
        moving body's build), 0 where it read them from that neutral mesh. The two bases
        need different corrections; without it the network cannot tell them apart.
    base_stretch : bool
        :class:`~sst_core.residual.BaseResidual` only: where the base reads a neutral mesh
        of the posed body, it turns the identity's edges by each vertex's whole linear map
        from that mesh to the pose, stretch included
        (:func:`sst_core.rotation_transfer.one_ring_maps`), not by its rotation alone.
    """

    encoder: tuple = (64, 128, 1024)
    decoder: tuple = (1024, 512, 256)
    output_scale: float = 1.0
    discriminator: tuple = (64, 128, 256)
    normals: bool = False
    base_rotations: str = "identity"
    context: tuple = ()
    foreign_channel: bool = False
    base_stretch: bool = False

    @property
    def in_channels(self) -> int:
        """Channels per input vertex: xyz, plus the normal when :attr:`normals`."""
        return 6 if self.normals else 3

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        """Inverse of :meth:`to_dict`."""
        return ModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


PRESETS = {
    "paper": ModelConfig(),
    "small": ModelConfig(
        encoder=(64, 128, 256), decoder=(256, 128, 64), discriminator=(64, 128, 128)
    ),
    # small's decoder twice as wide: sst-train --preset medium --init a small checkpoint
    # widens it without changing what it computes (sst_core.train.warm_start)
    "medium": ModelConfig(
        encoder=(64, 128, 512), decoder=(512, 256, 128), discriminator=(64, 128, 128)
    ),
    "tiny": ModelConfig(encoder=(16, 32, 64), decoder=(64, 32, 16), discriminator=(16, 32, 32)),
}


class AdaIN(nn.Module):
    """Instance normalisation modulated per vertex by the identity mesh.

    ``gamma`` and ``beta`` are 1x1 convolutions of the identity's coordinates (NPT's
    SPAdaIN), applied as ``IN(x) * (1 + gamma) + beta``. They depend on the identity
    only, so :meth:`modulation` can be computed once per sequence.
    """

    def __init__(self, channels: int, in_channels: int = 3):
        super().__init__()
        self.norm = nn.InstanceNorm1d(channels, affine=False)
        self.gamma = nn.Conv1d(in_channels, channels, 1)
        self.beta = nn.Conv1d(in_channels, channels, 1)

    def modulation(self, identity: torch.Tensor) -> tuple:
        """``identity (B, in_channels, V)`` -> ``(1 + gamma, beta)``, each ``(B, C, V)``."""
        return 1 + self.gamma(identity), self.beta(identity)

    def forward(self, x: torch.Tensor, modulation: tuple) -> torch.Tensor:
        """``x (B, C, V)`` and a :meth:`modulation` -> ``(B, C, V)``."""
        scale, shift = modulation
        return self.norm(x) * scale + shift


class AdaptiveResBlock(nn.Module):
    """SPADE residual block with AdaIN: two [AdaIN, ReLU, conv] plus a shortcut one."""

    def __init__(self, channels: int, in_channels: int = 3):
        super().__init__()
        self.norm1, self.conv1 = AdaIN(channels, in_channels), nn.Conv1d(channels, channels, 1)
        self.norm2, self.conv2 = AdaIN(channels, in_channels), nn.Conv1d(channels, channels, 1)
        self.norm_s, self.conv_s = AdaIN(channels, in_channels), nn.Conv1d(channels, channels, 1)

    def modulation(self, identity: torch.Tensor) -> tuple:
        """The three AdaINs' modulations for ``identity (B, in_channels, V)``."""
        return tuple(n.modulation(identity) for n in (self.norm1, self.norm2, self.norm_s))

    def forward(self, x: torch.Tensor, modulation: tuple) -> torch.Tensor:
        """``x (B, C, V)`` and a :meth:`modulation` -> ``(B, C, V)``."""
        m1, m2, ms = modulation
        h = self.conv1(torch.relu(self.norm1(x, m1)))
        h = self.conv2(torch.relu(self.norm2(h, m2)))
        return h + self.conv_s(torch.relu(self.norm_s(x, ms)))


class Network(nn.Module):
    """What inference reads of every generator, here as one that reads no base has it.

    :class:`~sst_core.residual.BaseResidual` sets them from its checkpoint; the baselines
    and the paper's generator keep these.
    """

    pools_pose = False  # reads the pose per vertex, in the identity's vertex order
    reads_base = False  # its inputs carry a geometric base (BaseResidual.with_base)
    fit_anny = False  # fits anny to posed meshes of anny's topology at inference
    mirror_average = False  # runs the mirror images too and averages the answers

    def reference_for(self, faces, n_vertices: int):
        """A topology's reference body in the neutral pose ``(V, 3)``; None: none read."""
        return None


class Generator(Network):
    """Posed mesh + identity mesh -> the posed mesh with the identity's shape.

    Parameters
    ----------
    config : ModelConfig
        Widths.

    Examples
    --------
    >>> g = Generator(PRESETS["tiny"])
    >>> pose, identity = torch.rand(2, 50, 3), torch.rand(2, 50, 3)
    >>> g(pose, identity).shape
    torch.Size([2, 50, 3])
    """

    def __init__(self, config: ModelConfig = PRESETS["paper"]):
        super().__init__()
        self.config = config
        widths = (config.in_channels, *config.encoder)
        self.encoder = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(widths, widths[1:]))
        stages = (config.encoder[-1], *config.decoder)
        self.stage_convs = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(stages, stages[1:]))
        self.stage_norms = nn.ModuleList(nn.InstanceNorm1d(b) for b in config.decoder)
        self.blocks = nn.ModuleList(
            AdaptiveResBlock(b, config.in_channels) for b in config.decoder
        )
        self.head = nn.Conv1d(config.decoder[-1], 3, 1)
        # a zero head starts the generator at "copy the posed input" rather than at a
        # random deformation of up to output_scale metres
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def features(self, pose: torch.Tensor) -> torch.Tensor:
        """Encoder features of canonical posed vertices ``(B, V, C_in)`` -> ``(B, C, V)``."""
        x = pose.transpose(1, 2)
        for conv in self.encoder:
            x = torch.relu(conv(x))
        return x

    def style(self, identity: torch.Tensor) -> list:
        """Every AdaIN modulation of a canonical identity ``(B, V, C_in)``: compute once."""
        identity = identity.transpose(1, 2)  # (B, C_in, V)
        return [block.modulation(identity) for block in self.blocks]

    def decode(self, features: torch.Tensor, style: list) -> torch.Tensor:
        """The decoder's stages: features ``(B, C, V)`` and a :meth:`style` -> ``(B, C', V)``."""
        x = features
        for conv, norm, block, modulation in zip(
            self.stage_convs, self.stage_norms, self.blocks, style
        ):
            x = block(norm(conv(x)), modulation)
        return x

    def offsets(self, features: torch.Tensor, style: list) -> torch.Tensor:
        """Decoder and head: features ``(B, C, V)`` and a :meth:`style` -> ``(B, V, 3)``."""
        x = self.decode(features, style)
        return self.config.output_scale * torch.tanh(self.head(x)).transpose(1, 2)

    def forward(self, pose: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """Deform canonical ``pose (B, V, C_in)`` toward ``identity (B, V, C_in)``.

        Returns the output's coordinates in the pose's canonical frame, ``(B, V, 3)``.
        """
        return self.deform(pose, self.style(identity))

    def deform(self, pose: torch.Tensor, style: list) -> torch.Tensor:
        """Deform ``pose (B, V, C_in)`` with a precomputed :meth:`style` (batch 1 broadcasts)."""
        return pose[..., :3] + self.offsets(self.features(pose), style)


class Discriminator(nn.Module):
    """Real (1) or generated (0) body shape, as a logit.

    A PointNet: per-vertex 1x1 convolutions, max and mean pooling over vertices, then an
    MLP. Unlike an MLP on the flattened vertex array, it does not tie the discriminator to
    one vertex count, so it trains on the same vertex subsets as the generator.
    """

    def __init__(self, config: ModelConfig = PRESETS["paper"]):
        super().__init__()
        widths = (3, *config.discriminator)  # coordinates only: normals are not a shape
        self.points = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(widths, widths[1:]))
        width = config.discriminator[-1]
        self.head = nn.Sequential(
            nn.Linear(2 * width, width), nn.LeakyReLU(0.2), nn.Linear(width, 1)
        )

    def forward(self, vertices: torch.Tensor) -> torch.Tensor:
        """``vertices (B, V, 3)`` (a canonical frame) -> logits ``(B,)``."""
        x = vertices.transpose(1, 2)
        for conv in self.points:
            x = torch.nn.functional.leaky_relu(conv(x), 0.2)
        pooled = torch.cat([x.amax(dim=2), x.mean(dim=2)], dim=1)  # (B, 2C)
        return self.head(pooled).squeeze(1)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
