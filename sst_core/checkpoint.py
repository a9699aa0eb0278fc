"""Checkpoints: everything needed to rebuild a model, written atomically.

A checkpoint is a ``torch.save`` dict::

    format          int
    method          "sst" or a baseline's name
    model_config    ModelConfig.to_dict()
    train_config    TrainConfig as a dict (empty for exported models)
    topology        body-model topology id
    n_vertices      vertices the model was trained on (template)
    normalisation   how inputs are framed (documentation for other tools)
    step            optimisation steps done
    corpus          {"seed", "digest"} of the corpus trained on
    metrics         last validation metrics
    generator       state dict (fp16 in exported models)
    elapsed_s       training wall time so far
    discriminator, g_opt, d_opt, rng   (training checkpoints only; the learning rate is
                    recomputed from the step, so no scheduler state is saved)
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
from importlib import resources
from pathlib import Path

import torch

from sst_core.atomic import atomic_write_bytes
from sst_core.errors import InputError
from sst_core.generators import GENERATORS, build_generator
from sst_core.model import Generator, ModelConfig
from sst_core.topology import anny_topology_reference

FORMAT = 2  # 1: inputs centred on the horizontal bounding box, z above the floor
NORMALISATION = (
    "canonical frames (sst_core.frames): identity and pose centred on their centroids, "
    "identity turned to its principal heading, pose turned onto the identity"
)
PRETRAINED = "sst_pretrained.pt"


def pretrained_path() -> Path:
    """Where the shipped checkpoint lies inside the package."""
    return Path(str(resources.files("sst_core") / "assets" / PRETRAINED))


def save_checkpoint(path, payload: dict) -> Path:
    """Write ``payload`` to ``path`` atomically (temp file, then rename)."""
    buffer = io.BytesIO()
    torch.save(dict(payload, format=FORMAT, normalisation=NORMALISATION), buffer)
    return atomic_write_bytes(Path(path), buffer.getvalue(), force=True)


def read_checkpoint(path, weights: bool = True) -> dict:
    """Read a checkpoint dict; a missing or corrupt file is an :class:`InputError`.

    A finished recipe stage whose weights no later stage needed is kept as its step and
    configuration alone (:func:`sst_core.recipe.keep_state`); reading it is an
    :class:`InputError` too, unless ``weights`` is False (whether the stage finished).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a bad file
        raise InputError(path, f"not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(data, dict) or "generator" not in data or "model_config" not in data:
        raise InputError(path, "not an sst checkpoint (no generator or model_config)")
    if weights and data.get("weights_kept") is False:
        raise InputError(path, "a finished stage kept without its weights (sst-train "
                         "--keep-state): nothing can start from it")  # fmt: skip
    return data


@dataclasses.dataclass(frozen=True)
class CheckpointInfo:
    """What a loaded model's file said about it, attached once as ``model.checkpoint``.

    Attributes
    ----------
    path : Path
        The file.
    sha256 : str
        Its digest (what caches key on).
    method : str
        A key of :data:`sst_core.generators.GENERATORS`.
    topology : str
        The anny topology it was trained on (information: any mesh in correspondence runs).
    n_vertices : int
        That topology's vertex count.
    step : int
        Optimisation steps done.
    metrics : dict
        The last validation metrics.
    model_config, train_config : dict
        The configs it was built and trained with.
    corpus : dict
        ``{"seed", "digest"}`` of the corpus it was trained on.
    """

    path: Path
    sha256: str
    method: str
    topology: str
    n_vertices: int
    step: int
    metrics: dict
    model_config: dict
    train_config: dict
    corpus: dict


def load_checkpoint(path, device: str | torch.device = "cpu") -> Generator:
    """Rebuild a generator from a checkpoint file alone.

    The returned module is in eval mode and float32; ``model.checkpoint`` is its
    :class:`CheckpointInfo`.
    """
    path = Path(path)
    data = read_checkpoint(path)
    method = data.get("method", "sst")
    model = build_generator(method, ModelConfig.from_dict(data["model_config"]))
    model.load_state_dict({k: v.float() for k, v in data["generator"].items()})
    if "reference_neutral" in data:
        ref = data["reference_neutral"]
        model.reference = (ref["faces"], ref["vertices"].float().numpy())
    if "deposer" in data:  # a network that de-poses posed identities (BaseResidual.depose)
        model.attach_deposer(build_deposer(data["deposer"], model.reference, device))
    # the mirror images run too, their answers averaged (sst_core.transfer.prepare_identity)
    model.mirror_average = bool(data.get("mirror_average", False))
    model.checkpoint = CheckpointInfo(
        path=path,
        sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        method=method,
        topology=data["topology"],
        n_vertices=int(data["n_vertices"]),
        step=int(data.get("step", 0)),
        metrics=data.get("metrics", {}),
        model_config=data["model_config"],
        train_config=data.get("train_config", {}),
        corpus=data.get("corpus", {}),
    )
    return model.to(device).eval()


def load_pretrained(device: str | torch.device = "cpu") -> Generator:
    """The shipped model (trained on the default corpus, topology ``notoes``)."""
    return load_checkpoint(pretrained_path(), device=device)


def export_checkpoint(
    source,
    target,
    half: bool = False,
    average=(),
    deposer: str | Path = "",
    mirror_average: bool = False,
) -> Path:
    """Strip a training checkpoint to what inference needs (optionally fp16 weights).

    ``deposer`` names the checkpoint of a run of the de-posing task (``sst-train --task
    depose``, a base-reading model of the same topology); its generator is embedded, and
    the loaded model de-poses posed identities with it (:meth:`BaseResidual.depose
    <sst_core.residual.BaseResidual.depose>`).

    ``average`` names more checkpoints of the same model (earlier states of the run,
    say); the exported generator is then the mean of their weights and the source's,
    and ``averaged_steps`` lists the steps averaged. Averaging the states a run passes
    through as its learning rate decays smooths out the step-to-step noise of the last
    updates (the model has no running statistics to recompute: its norms are instance
    norms).

    ``mirror_average`` records that the loaded model should also run the mirror images
    of its inputs and average the two answers (:mod:`sst_core.symmetry`). A source that
    embeds a de-poser already (an exported model) keeps it unless ``deposer`` is given.
    """
    data = read_checkpoint(source)
    keep = (
        "method",
        "model_config",
        "train_config",
        "topology",
        "n_vertices",
        "step",
        "corpus",
        "metrics",
    )
    out = {k: data[k] for k in keep if k in data}
    weights = {k: v.double() for k, v in data["generator"].items()}
    steps = [data.get("step")]
    for path in average:
        other = read_checkpoint(path)
        same = other.get("method", "sst") == data.get("method", "sst")
        if not same or other.get("model_config") != data["model_config"]:
            raise InputError(path, f"not the same model as {source}: cannot average them")
        for k, v in other["generator"].items():
            weights[k] += v.double()
        steps.append(other.get("step"))
    if average:
        out["averaged_steps"] = steps
    dtype = torch.float16 if half else torch.float32
    out["generator"] = {k: (v / len(steps)).to(dtype) for k, v in weights.items()}
    if getattr(GENERATORS.get(data.get("method", "sst")), "reads_base", False):
        # the neutral reference of depose, so that inference on this topology needs no anny
        digest, vertices = anny_topology_reference(data["topology"])
        out["reference_neutral"] = {"faces": digest, "vertices": torch.as_tensor(vertices)}
    if deposer:
        inner = read_deposer(deposer, data["topology"])
        out["deposer"] = dict(
            inner, generator={k: v.to(dtype) for k, v in inner["generator"].items()}
        )
    elif "deposer" in data:
        out["deposer"] = data["deposer"]
    if mirror_average:
        out["mirror_average"] = True
    return save_checkpoint(target, out)


def read_deposer(path, topology: str) -> dict:
    """The network of a de-posing run (``sst-train --task depose``) of ``topology``.

    Returns ``{"method", "model_config", "step", "generator"}``, the form a model embeds
    (:func:`export_checkpoint`); an exported model of ``topology`` gives the de-poser it
    embeds (a fine-tune of the shipped model keeps the shipped de-poser). A checkpoint
    of another task, method or topology is an :class:`InputError`.
    """
    data = read_checkpoint(path)
    if isinstance(data.get("deposer"), dict) and data.get("topology") == topology:
        return dict(data["deposer"])
    task = data.get("train_config", {}).get("task", "transfer")
    reads_base = getattr(GENERATORS.get(data.get("method", "sst")), "reads_base", False)
    if task != "depose" or not reads_base or data["topology"] != topology:
        raise InputError(path, f"not a de-posing run (sst-train --task depose) of {topology}")
    return {k: data.get(k) for k in ("method", "model_config", "step", "generator")}


def build_deposer(inner: dict, reference, device: str | torch.device = "cpu"):
    """The de-posing network of :func:`read_deposer`'s dict, in eval mode, float32.

    ``reference`` is the neutral reference body it de-poses onto
    (:attr:`sst_core.residual.BaseResidual.reference`).
    """
    deposer = build_generator(inner["method"], ModelConfig.from_dict(inner["model_config"]))
    deposer.load_state_dict({k: v.float() for k, v in inner["generator"].items()})
    deposer.reference = reference
    return deposer.to(device).eval()
