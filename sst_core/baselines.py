"""Baselines of the paper's Table 1: NPT, its max-pool variant, the absolute output, copy input.

Neural Pose Transfer (NPT; Wang et al., CVPR 2020) runs the other way round from the
paper's network: it deforms the *identity* mesh into the pose, predicting coordinates
(``2 * tanh``), not an offset of the posed input. Its output is in the identity's vertex
order, which here is the posed mesh's order too, since every mesh shares one topology.

- Encoder over the posed mesh: 1x1 conv 3 -> 64 -> 128 -> 1024, each followed by
  InstanceNorm and ReLU (the max-pool variant then pools globally and repeats).
- The pose features are concatenated with the identity's xyz (1024 + 3 = 1027 channels).
- Decoder: conv 1027 -> 1027, SPAdaIN-ResBlock; conv -> 513, ResBlock; conv -> 256,
  ResBlock; conv -> 3, ``2 * tanh``. The ResBlock is :class:`sst_core.model.AdaptiveResBlock`
  (NPT's: two [SPAdaIN, ReLU, conv] plus a [SPAdaIN, ReLU, conv] shortcut).

Departures from NPT, on purpose: the modulation is ``IN(x) * (1 + gamma) + beta``
(:class:`sst_core.model.AdaIN`, SPADE's form) rather than ``IN(x) * gamma + beta``; a later
method (3D-CoreNet) reports that without the ``+x`` term training went NaN. Widths follow
the :class:`~sst_core.model.ModelConfig` preset so that comparisons are at equal size:
the first decoder width is ``encoder[-1] + 3`` and the later ones shrink with the
preset's decoder widths, floored as NPT's ``//2``, ``//4`` are (paper preset: 1027, 513,
256).

Inputs are the same canonical frames as the proposed network's (:mod:`sst_core.frames`:
centroid at the origin, heading turned), so NPT's ``2 * tanh`` output covers 2 m on
either side of the posed mesh's centroid, enough for the tallest body; the predicted
coordinates are in the pose's canonical frame.
"""

from __future__ import annotations

import torch
from torch import nn

from sst_core.model import AdaptiveResBlock, Generator, ModelConfig, Network

NPT_SCALE = 2.0  # NPT's output is 2 * tanh(.), metres


def npt_widths(config: ModelConfig) -> tuple:
    """Decoder stage widths of NPT at a preset's size (paper preset: 1027, 513, 256)."""
    first = config.encoder[-1] + config.in_channels
    return tuple(first * d // config.decoder[0] for d in config.decoder)


class NeuralPoseTransfer(Network):
    """NPT: the identity mesh deformed into the posed mesh's pose.

    Parameters
    ----------
    config : ModelConfig
        Widths (``encoder``, ``decoder``; the other fields are unused).
    max_pool : bool
        The max-pool variant: the encoder's features are pooled over all vertices and
        repeated per vertex, and the first ResBlock modulates without normalising (the
        instance norm would remove the pooled, per-vertex constant pose code).

    Examples
    --------
    >>> from sst_core.model import PRESETS
    >>> npt = NeuralPoseTransfer(PRESETS["tiny"])
    >>> pose, identity = torch.rand(2, 50, 3), torch.rand(2, 50, 3)
    >>> npt(pose, identity).shape
    torch.Size([2, 50, 3])
    """

    def __init__(self, config: ModelConfig, max_pool: bool = False):
        super().__init__()
        self.config = config
        self.max_pool = max_pool
        # the max-pool variant reads the pose only through a global code, so the trainer
        # gives it the whole posed mesh (in any order) and a vertex subset of the identity
        self.pools_pose = max_pool
        widths = (config.in_channels, *config.encoder)
        self.encoder = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(widths, widths[1:]))
        self.encoder_norms = nn.ModuleList(nn.InstanceNorm1d(b) for b in config.encoder)
        stages = (config.encoder[-1] + config.in_channels, *npt_widths(config))
        self.stage_convs = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in zip(stages, stages[1:]))
        self.blocks = nn.ModuleList(AdaptiveResBlock(b, config.in_channels) for b in stages[1:])
        if max_pool:
            for norm in (self.blocks[0].norm1, self.blocks[0].norm2, self.blocks[0].norm_s):
                norm.norm = nn.Identity()  # no parameters: state dicts stay alike
        self.head = nn.Conv1d(stages[-1], 3, 1)

    def features(self, pose: torch.Tensor) -> torch.Tensor:
        """Encoder features of canonical posed vertices ``(B, V, C_in)`` -> ``(B, C, V)``."""
        x = pose.transpose(1, 2)
        for conv, norm in zip(self.encoder, self.encoder_norms):
            x = torch.relu(norm(conv(x)))
        if self.max_pool:
            x = x.amax(dim=2, keepdim=True)  # (B, C, 1): one code, repeated per vertex
        return x

    def style(self, identity: torch.Tensor) -> list:
        """A canonical identity ``(B, V, C_in)`` -> every block's modulation, then itself.

        Returns
        -------
        list
            ``[modulation of block 1, 2, 3, identity (B, C_in, V)]``; compute once per
            sequence and pass to :meth:`deform`.
        """
        identity = identity.transpose(1, 2)  # (B, C_in, V)
        return [*(block.modulation(identity) for block in self.blocks), identity]

    def deform(self, pose: torch.Tensor, style: list) -> torch.Tensor:
        """The identity of ``style`` in the pose of ``pose (B, V, C_in)``; ``(B, V', 3)``.

        A :meth:`style` of batch 1 broadcasts over the poses. The output is in the pose's
        canonical frame and in the identity's vertex order (``V'`` of the identity; the
        max-pool variant accepts a pose with another vertex count or order).
        """
        *modulations, identity = style
        features = self.features(pose)  # (B, C, V), or (B, C, 1) pooled
        batch = max(features.shape[0], identity.shape[0])
        features = features.expand(batch, -1, identity.shape[2])
        x = torch.cat([features, identity.expand(batch, -1, -1)], dim=1)
        for conv, block, modulation in zip(self.stage_convs, self.blocks, modulations):
            x = block(conv(x), modulation)
        return NPT_SCALE * torch.tanh(self.head(x)).transpose(1, 2)

    def forward(self, pose: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """Canonical ``pose`` and ``identity (B, V, C_in)`` -> the identity posed, ``(B, V, 3)``."""
        return self.deform(pose, self.style(identity))


class AbsoluteOutput(Generator):
    """The proposed network with the authors' absolute output, to measure the residual's head start.

    The authors' public code outputs ``2 * tanh(decoder)`` as coordinates, not an offset
    of the posed input, and initialises the head like any other layer; this is that
    form, in the same canonical frame (:class:`~sst_core.model.Generator` otherwise).
    """

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.head.reset_parameters()  # no zero head: it does not start at the copy

    def deform(self, pose: torch.Tensor, style: list) -> torch.Tensor:
        """Coordinates ``NPT_SCALE * tanh(decoder)`` in the pose's canonical frame."""
        offsets = self.offsets(self.features(pose), style)  # output_scale * tanh(...)
        return (NPT_SCALE / self.config.output_scale) * offsets


class NeuralPoseTransferMaxPool(NeuralPoseTransfer):
    """NPT's max-pool variant (see :class:`NeuralPoseTransfer`, ``max_pool=True``)."""

    def __init__(self, config: ModelConfig):
        super().__init__(config, max_pool=True)


class CopyInput(Network):
    """The floor: return the posed input unchanged (no training needed).

    It holds one empty parameter only so that code that finds a model's device from its
    parameters (:mod:`sst_core.transfer`) works for it too.
    """

    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        self.config = config
        self.anchor = nn.Parameter(torch.empty(0), requires_grad=False)

    def style(self, identity: torch.Tensor) -> list:
        """Nothing: the copy does not look at the identity."""
        return []

    def deform(self, pose: torch.Tensor, style: list) -> torch.Tensor:
        """The coordinates of ``pose (B, V, C_in)`` themselves, ``(B, V, 3)``."""
        return pose[..., :3]

    def forward(self, pose: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """The coordinates of ``pose (B, V, C_in)`` themselves, ``(B, V, 3)``."""
        return pose[..., :3]
