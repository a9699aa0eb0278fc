"""The shape-style-transfer network (the paper's Table 1) and its discriminator.

Every layer works per vertex (1x1 convolutions) except the statistics of the instance
normalisations, so a model trained on random vertex subsets runs on whole meshes.

Generator: a PointNet-like encoder reads the posed mesh; a decoder of
convolution + InstanceNorm + adaptive residual blocks, whose AdaIN scale and shift come
per vertex from the identity mesh, predicts the deformation of the posed mesh toward the
identity's body shape. The output is ``pose + scale * tanh(decoder)``.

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
    """

    encoder: tuple = (64, 128, 1024)
    decoder: tuple = (1024, 512, 256)
    output_scale: float = 1.0
    discriminator: tuple = (64, 128, 256)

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
    "tiny": ModelConfig(encoder=(16, 32, 64), decoder=(64, 32, 16), discriminator=(16, 32, 32)),
}


def centre_xy(vertices: torch.Tensor) -> torch.Tensor:
    """Horizontal bounding-box centre, with z kept at 0 (the floor is meaningful).

    Parameters
    ----------
    vertices : torch.Tensor
        ``(B, V, 3)``.

    Returns
    -------
    torch.Tensor
        ``(B, 1, 3)`` to subtract.
    """
    centre = 0.5 * (vertices.amax(dim=1, keepdim=True) + vertices.amin(dim=1, keepdim=True))
    return centre * centre.new_tensor([1.0, 1.0, 0.0])  # (B, 1, 3)


class AdaIN(nn.Module):
    """Instance normalisation modulated per vertex by the identity mesh.

    ``gamma`` and ``beta`` are 1x1 convolutions of the identity's coordinates (NPT's
    SPAdaIN), applied as ``IN(x) * (1 + gamma) + beta``. They depend on the identity
    only, so :meth:`modulation` can be computed once per sequence.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.InstanceNorm1d(channels, affine=False)
        self.gamma = nn.Conv1d(3, channels, 1)
        self.beta = nn.Conv1d(3, channels, 1)

    def modulation(self, identity: torch.Tensor) -> tuple:
        """``identity (B, 3, V)`` -> ``(1 + gamma, beta)``, each ``(B, C, V)``."""
        return 1 + self.gamma(identity), self.beta(identity)

    def forward(self, x: torch.Tensor, modulation: tuple) -> torch.Tensor:
        """``x (B, C, V)`` and a :meth:`modulation` -> ``(B, C, V)``."""
        scale, shift = modulation
        return self.norm(x) * scale + shift


class AdaptiveResBlock(nn.Module):
    """SPADE residual block with AdaIN: two [AdaIN, ReLU, conv] plus a shortcut one."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm1, self.conv1 = AdaIN(channels), nn.Conv1d(channels, channels, 1)
        self.norm2, self.conv2 = AdaIN(channels), nn.Conv1d(channels, channels, 1)
        self.norm_s, self.conv_s = AdaIN(channels), nn.Conv1d(channels, channels, 1)

    def modulation(self, identity: torch.Tensor) -> tuple:
        """The three AdaINs' modulations for ``identity (B, 3, V)``."""
        return tuple(n.modulation(identity) for n in (self.norm1, self.norm2, self.norm_s))

    def forward(self, x: torch.Tensor, modulation: tuple) -> torch.Tensor:
        """``x (B, C, V)`` and a :meth:`modulation` -> ``(B, C, V)``."""
        m1, m2, ms = modulation
        h = self.conv1(torch.relu(self.norm1(x, m1)))
        h = self.conv2(torch.relu(self.norm2(h, m2)))
        return h + self.conv_s(torch.relu(self.norm_s(x, ms)))


class Generator(nn.Module):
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
        widths = (3, *config.encoder)
        self.encoder = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(widths, widths[1:]))
        stages = (config.encoder[-1], *config.decoder)
        self.stage_convs = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(stages, stages[1:]))
        self.stage_norms = nn.ModuleList(nn.InstanceNorm1d(b) for b in config.decoder)
        self.blocks = nn.ModuleList(AdaptiveResBlock(b) for b in config.decoder)
        self.head = nn.Conv1d(config.decoder[-1], 3, 1)
        # a zero head starts the generator at "copy the posed input" rather than at a
        # random deformation of up to output_scale metres
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def features(self, pose: torch.Tensor) -> torch.Tensor:
        """Encoder features of centred posed vertices ``(B, V, 3)`` -> ``(B, C, V)``."""
        x = pose.transpose(1, 2)
        for conv in self.encoder:
            x = torch.relu(conv(x))
        return x

    def style(self, identity: torch.Tensor) -> list:
        """Every AdaIN modulation of a centred identity ``(B, V, 3)``: compute once, reuse."""
        identity = identity.transpose(1, 2)  # (B, 3, V)
        return [block.modulation(identity) for block in self.blocks]

    def offsets(self, features: torch.Tensor, style: list) -> torch.Tensor:
        """Decoder: features ``(B, C, V)`` and a :meth:`style` -> offsets ``(B, V, 3)``."""
        x = features
        for conv, norm, block, modulation in zip(
            self.stage_convs, self.stage_norms, self.blocks, style
        ):
            x = block(norm(conv(x)), modulation)
        return self.config.output_scale * torch.tanh(self.head(x)).transpose(1, 2)

    def forward(
        self,
        pose: torch.Tensor,
        identity: torch.Tensor,
        pose_centre: torch.Tensor | None = None,
        identity_centre: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Deform ``pose (B, V, 3)`` toward ``identity (B, V, 3)``; returns ``(B, V, 3)``.

        The centres (``(B, 1, 3)``, see :func:`centre_xy`) default to those of the given
        vertices; pass the whole meshes' centres when the inputs are vertex subsets.
        """
        identity_centre = centre_xy(identity) if identity_centre is None else identity_centre
        return self.deform(pose, self.style(identity - identity_centre), pose_centre)

    def deform(
        self, pose: torch.Tensor, style: list, pose_centre: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Deform ``pose (B, V, 3)`` with a precomputed :meth:`style` (batch 1 broadcasts)."""
        pose_centre = centre_xy(pose) if pose_centre is None else pose_centre
        return pose + self.offsets(self.features(pose - pose_centre), style)


class Discriminator(nn.Module):
    """Real (1) or generated (0) body shape, as a logit.

    A PointNet: per-vertex 1x1 convolutions, max and mean pooling over vertices, then an
    MLP. Unlike an MLP on the flattened vertex array, it does not tie the discriminator to
    one vertex count, so it trains on the same vertex subsets as the generator.
    """

    def __init__(self, config: ModelConfig = PRESETS["paper"]):
        super().__init__()
        widths = (3, *config.discriminator)
        self.points = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(widths, widths[1:]))
        width = config.discriminator[-1]
        self.head = nn.Sequential(
            nn.Linear(2 * width, width), nn.LeakyReLU(0.2), nn.Linear(width, 1)
        )

    def forward(self, vertices: torch.Tensor) -> torch.Tensor:
        """``vertices (B, V, 3)`` (centred) -> logits ``(B,)``."""
        x = vertices.transpose(1, 2)
        for conv in self.points:
            x = torch.nn.functional.leaky_relu(conv(x), 0.2)
        pooled = torch.cat([x.amax(dim=2), x.mean(dim=2)], dim=1)  # (B, 2C)
        return self.head(pooled).squeeze(1)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


GENERATORS = {"sst": Generator}


def build_generator(method: str, config: ModelConfig) -> nn.Module:
    """A generator by method name (``sst``; baselines register themselves here too)."""
    if method not in GENERATORS:
        try:
            import sst_core.baselines  # noqa: F401  (registers the baselines)
        except ModuleNotFoundError as e:  # no baselines installed: only "sst" is known
            if e.name != "sst_core.baselines":
                raise
    if method not in GENERATORS:
        raise KeyError(f"unknown method {method!r}; valid: {', '.join(GENERATORS)}")
    return GENERATORS[method](config)
