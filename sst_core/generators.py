"""The registry of generators: every method name a checkpoint or ``sst-train`` may name.

The proposed network lives in :mod:`sst_core.model`, the baselines in
:mod:`sst_core.baselines`; neither imports this module, so the registry is the one place
that knows them all.
"""

from __future__ import annotations

from torch import nn

from sst_core.baselines import (
    AbsoluteOutput,
    CopyInput,
    NeuralPoseTransfer,
    NeuralPoseTransferMaxPool,
)
from sst_core.model import Generator, ModelConfig
from sst_core.residual import BaseResidual

GENERATORS = {
    "sst": Generator,
    "sst_residual": BaseResidual,
    "sst_absolute": AbsoluteOutput,
    "npt": NeuralPoseTransfer,
    "npt_maxpool": NeuralPoseTransferMaxPool,
    "copy_input": CopyInput,
}


def build_generator(method: str, config: ModelConfig) -> nn.Module:
    """A generator by method name (a key of :data:`GENERATORS`).

    Raises
    ------
    KeyError
        For an unknown name; the message lists the valid ones.
    """
    if method not in GENERATORS:
        raise KeyError(f"unknown method {method!r}; valid: {', '.join(GENERATORS)}")
    return GENERATORS[method](config)
