"""Warm start: a checkpoint's generator weights loaded into a model that may have grown.

``sst-train --init`` (``TrainConfig.init``, a recipe stage's ``init``) starts a run from
another run's generator: its weights only, adapted where the model changed since
(:func:`warm_start`).
"""

from __future__ import annotations

import torch

from sst_core.checkpoint import read_checkpoint
from sst_core.errors import InputError
from sst_core.residual import CODE

FORMAT1_CENTROID_Z = 1.14  # m: mean vertex centroid height of the neutral training identities


def warm_start(generator: torch.nn.Module, path) -> None:
    """Load a checkpoint's generator weights into ``generator``, adapting what changed.

    Parameters
    ----------
    generator : torch.nn.Module
        A freshly built generator; its state is replaced in place.
    path : path-like
        The checkpoint (a run's ``last.pt`` or an export).

    Raises
    ------
    InputError
        Where a layer of the checkpoint is wider than the model's (a model can be
        widened, not narrowed).

    Notes
    -----
    - Input channels added since (normals, context): their weights start at zero, so the
      warm-started model first computes what the checkpoint computed.
    - A wider preset (``sst-train --preset medium --init`` a ``small`` checkpoint): each
      layer's old channels keep their weights and read nothing from the new ones, whose
      own weights start as initialised; every layer's normalisation is per channel, and
      the head, anchor and placement read the new channels with zero weights, so the
      model again first computes what the checkpoint computed (function-preserving
      widening, Chen et al. 2016, *Net2Net*).
    - A format-1 checkpoint saw z above the floor; canonical frames put the centroid at
      the origin, so the input layers' biases absorb the mean centroid height
      (:data:`FORMAT1_CENTROID_Z`), again keeping the function close to the checkpoint's.
    """
    data = read_checkpoint(path)
    state = generator.state_dict()
    format1 = data.get("format", 1) < 2
    for key, value in data["generator"].items():
        state[key] = _grown(path, key, value.float(), state[key])
    if format1:
        for key in [k for k in state if k.endswith(".weight") and state[k].ndim == 3]:
            if state[key].shape[1] in (3, 6) and key.replace(".weight", ".bias") in state:
                bias = key.replace(".weight", ".bias")
                state[bias] = state[bias] + FORMAT1_CENTROID_Z * state[key][:, 2, 0]
    generator.load_state_dict(state)


def _grown(path, key: str, value: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """A checkpoint's ``value`` in the shape of ``target``, its freshly drawn counterpart.

    Old entries are kept, old outputs read new inputs with zero weights, new outputs keep
    their initial values (:func:`warm_start`).
    """
    if value.shape == target.shape:
        return value
    if value.ndim != target.ndim or any(a > b for a, b in zip(value.shape, target.shape)):
        raise InputError(
            path,
            f"{key} is {tuple(value.shape)} here and {tuple(target.shape)} in the "
            "preset: --init can widen a model, not narrow it",
        )
    if key == "placement.0.weight":  # reads [pooled features, identity code]: keep the code's
        features = value.shape[1] - CODE  # columns at the end, new feature columns between
        wider = torch.zeros(value.shape[0], target.shape[1])
        wider[:, :features], wider[:, -CODE:] = value[:, :features], value[:, features:]
        value = wider
    grown = target.clone()
    if value.ndim > 1:
        grown[: value.shape[0]] = 0
    grown[tuple(slice(0, n) for n in value.shape)] = value
    return grown
