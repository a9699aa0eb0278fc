"""Training: the generator with or without the discriminator, resumable, on CPU or CUDA.

Read top to bottom: config, the losses, one step, validation, checkpoints, the loop (the
batch a step reads is :mod:`sst_core.batches`). Multi-process data parallel runs under
``torchrun --nproc_per_node N`` (gloo on the CPU, NCCL on CUDA).

Loss units: reconstruction and distance terms are measured in centimetres squared. For
reconstruction this keeps, with the paper's weight 2.0, the balance it had in the
authors' code (a sum of squares in metres over SMPL's 6,890 vertices is close to a mean
in cm²). It does *not* for the distance term: the authors' is a mean over vertex pairs
in square metres, so here it weighs about 10⁴ times more against the others than there
(a departure, listed in the README's Table 1). The edge term is a ratio and the
adversarial terms are BCE.

Every batch is in canonical frames, computed on whole meshes before a vertex subset is
cut (:mod:`sst_core.batches`), so training sees what inference sees.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import pickle
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sst_core.batches import Batch, WholeBatch, cut_batch, whole_inputs
from sst_core.checkpoint import build_deposer, read_checkpoint, read_deposer, save_checkpoint
from sst_core.corpus import SPLITS, Corpus, Triplets
from sst_core.errors import InputError
from sst_core.generators import build_generator
from sst_core.geometry import mesh_edges
from sst_core.losses import (
    LossWeights,
    discriminator_loss,
    distance_loss,
    edge_loss,
    generator_adversarial_loss,
    reconstruction_loss,
)
from sst_core.metrics import hausdorff_batch, rmse, rmse_canonical
from sst_core.model import PRESETS, Discriminator
from sst_core.plots import plot_curves
from sst_core.residual import CODE, context_problem
from sst_core.symmetry import mirror, topology_mirror_map
from sst_core.transfer import predict

CM2 = 1e4  # m² -> cm²


@dataclasses.dataclass
class TrainConfig:
    """One training run; every field can be set from ``sst-train``.

    Parameters
    ----------
    corpus, out : str
        Corpus folder and run folder (checkpoints, log, curves).
    preset : str
        Model widths, a key of :data:`sst_core.model.PRESETS`.
    method : str
        ``sst`` (the paper's network) or another key of
        :data:`sst_core.generators.GENERATORS`.
    steps, batch : int
        Optimisation steps and triplets per step (per process).
    max_vertices : int
        Upper bound on the vertices per triplet per step: the endpoints of
        ``max_vertices // 2`` random edges (shared endpoints make it fewer), so the edge
        loss has whole edges; 0 trains on whole meshes.
    lr, lr_min, warmup : float, float, int
        Adam learning rate: linear warm-up, then cosine decay to ``lr_min``.
    discriminator : bool
        Train with the discriminator (the paper's "with D" variant).
    d_lr : float
        Discriminator learning rate.
    dist_vertices : int
        Vertices the distance-matrix loss samples per step (bounded memory).
    ckpt_every, keep_every : int
        Steps between writes of ``last.pt``; between kept snapshots ``step_NNNNNN.pt``
        (0: none), which let methods be compared at the same budget.
    stop_at : int
        Stop after this step (0: at ``steps``) with the schedule still set by ``steps``,
        so a shorter run follows a longer run's learning-rate curve.
    minutes : float
        Wall-clock budget (0: none). With a budget the learning-rate schedule runs on
        elapsed time instead of steps and training stops when it is spent, so recipes
        of different speeds can be compared at equal wall time; ``steps`` stays an upper
        bound.
    identity_posed : float
        Probability, per triplet, that the target identity is shown in a random frame of
        a training motion instead of the neutral pose (the paper's identity mesh comes
        with its own pose).
    depose : bool
        For a model that de-poses its identities at inference
        (:meth:`sst_core.residual.BaseResidual.depose`), de-pose the posed training
        identities too, so that training reads identities as inference does.
    deposer : str
        Checkpoint of a de-posing run (``--task depose``) of the corpus's topology, or
        empty. With ``depose`` its network, frozen, de-poses the posed training
        identities (:meth:`~sst_core.residual.BaseResidual.attach_deposer`), as a model
        exported with it does at inference; ``--export`` embeds it (by default the
        run's own).
    identity_poses : int
        Draw the posed identities' poses from a fixed set of this many (motion, frame)
        pairs (:meth:`sst_core.corpus.Corpus.identity_pose_set`), the same for every
        identity, and keep each posed identity's de-posed mesh once computed (0: any
        frame, nothing kept). With ``depose`` this spares most of a step's de-posing
        (two thirds of a batch's drawing with a de-poser); the kept meshes take
        ``identities * identity_poses * V * 12`` bytes (170 MB for 36 identities, 32
        poses, 12,272 vertices).
    pairs_per_pose : int
        Give each pose drawn for a batch to this many of its triplets, each with a
        target of its own (``batch`` must be a multiple of it;
        :meth:`sst_core.corpus.Corpus.sample`). A ``learnt`` base de-poses each pose
        once for its pairs (:meth:`BaseResidual.deposed_pose
        <sst_core.residual.BaseResidual.deposed_pose>`), most of a step's cost: with 2,
        a step of the seventh fine-tune took 5.2 s against 8.5 (half as many poses per
        batch; ``docs/training/README.md``).
    echo : int
        Steps each drawn batch serves, each on a vertex subset of its own ("data
        echoing", Choi et al. 2019). Drawing a batch (posing, de-posing, the base) takes
        several times longer than the network's step on this machine's CPUs, so the
        network can take more steps in the same wall time; 1 (the default) draws a new
        batch every step.
    random_share : float
        Probability, per triplet, that the pose comes from a random clip
        (:mod:`sst_core.motions.random_poses`) rather than the keyframed library.
    mirror : float
        Probability, per triplet, that the whole triplet (pose, identity as the network
        reads it, ground truth) is replaced by its mirror image
        (:mod:`sst_core.symmetry`): the mirrored identity's build in the mirrored pose.
        Needs a symmetric topology (anny's are); 0 draws as before.
    normals : bool
        Feed vertex normals to the network (:attr:`sst_core.model.ModelConfig.normals`).
    base_rotations : str
        Where a base-reading model's base reads its rotations
        (:attr:`sst_core.model.ModelConfig.base_rotations`): ``identity``, ``pose``,
        ``learnt`` (which needs ``deposer``) or ``fitted`` (the same; in training the base
        reads each pose's true neutral mesh from the corpus, which anny's fit stands in
        for at inference).
    context : tuple of float
        Lengths in metres, ascending, over which a base-reading model also reads each
        vertex's neighbourhood (:attr:`sst_core.model.ModelConfig.context`); empty: none.
        A warm start from a model without them gives their weights zeros.
    loss : str
        ``"paper"`` (the paper's weighted reconstruction, edge, distance and adversarial
        terms, :class:`~sst_core.losses.LossWeights`) or ``"npt"`` (Neural Pose
        Transfer's published loss: mean squared coordinate error plus
        :data:`NPT_EDGE_WEIGHT` times the edge-length ratio to the identity; no
        discriminator).
    task : str
        ``"transfer"`` (:data:`TASKS`): the shape transfer itself. ``"depose"``: a
        de-posing network for a base-reading model (:meth:`BaseResidual.depose
        <sst_core.residual.BaseResidual.depose>`): every triplet's pose is the
        reference body in the neutral pose, its identity a training body in a pose of
        its own, its ground truth that body's neutral mesh, so the network learns to
        correct the rotation-transfer de-posing of a posed body (validation: the same
        on the first stored ``val_posed_identity`` identities, split
        ``depose_posed_identity``; its ``copy_rmse_m`` is the rotation-transfer
        de-posing's own error).
    depose_from : str
        Which posed bodies the de-posing task (``task`` ``"depose"``) learns from
        (:data:`DEPOSE_FROM`). ``"identity"``: training identities in frames of the
        keyframed motions, the identities a model de-poses. ``"pose"``: the posing
        bodies of the transfer's own triplets, in frames of keyframed or random clips
        (``random_share``), de-posed fully first (``depose(ramp=False)``): what a
        ``learnt`` base de-poses (:meth:`BaseResidual._depose_poses
        <sst_core.residual.BaseResidual._depose_poses>`). Its validation adds the same
        on the first stored ``val_unseen_motion`` and ``val_random_pose`` poses
        (``depose_unseen_motion``, ``depose_random_pose``).
    init : str
        Checkpoint to start the generator from (its weights only; a 3-channel model
        starts a normals model with zero weights on the normal channels), or empty.
    seed : int
        Seeds the weights, the triplets drawn and the vertex subsets.
    val_every, val_triplets : int
        Steps between validations; stored triplets per split each validation uses.
    log_every : int
        Steps between lines of ``log.jsonl``.
    device : str
        ``cpu`` or ``cuda``.
    amp : bool
        bf16 autocast on CUDA.
    threads : int
        Torch CPU threads (0: torch's default).
    weights : LossWeights
        The paper's loss weights (``--w-*`` on the command line).
    """

    corpus: str = "corpus"
    out: str = "runs/default"
    preset: str = "small"
    method: str = "sst"
    steps: int = 20000
    batch: int = 16
    max_vertices: int = 1024
    lr: float = 1e-3
    lr_min: float = 2e-5
    warmup: int = 200
    discriminator: bool = True
    d_lr: float = 2e-4
    weights: LossWeights = dataclasses.field(default_factory=LossWeights)
    dist_vertices: int = 256
    identity_posed: float = 0.5
    depose: bool = False
    deposer: str = ""
    identity_poses: int = 0
    pairs_per_pose: int = 1
    echo: int = 1
    random_share: float = 0.5
    mirror: float = 0.0
    normals: bool = True
    base_rotations: str = "identity"
    context: tuple = ()
    loss: str = "paper"
    task: str = "transfer"
    depose_from: str = "identity"
    init: str = ""
    seed: int = 0
    val_every: int = 500
    val_triplets: int = 16
    ckpt_every: int = 100
    keep_every: int = 0
    stop_at: int = 0
    minutes: float = 0.0
    log_every: int = 10
    device: str = "cpu"
    amp: bool = True
    threads: int = 0

    def __post_init__(self):
        self.context = tuple(self.context)  # the command line and JSON give lists

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return dataclasses.asdict(self)

    def check(self) -> None:
        """Refuse values no run can use, before anything is built or written.

        Raises
        ------
        InputError
            Naming the command-line flag and the value, e.g. ``--val-every: must be at
            least 1, got 0`` (a count of steps between validations cannot be zero).
        """
        at_least = {
            "steps": 1, "batch": 1, "max_vertices": 1, "dist_vertices": 1,
            "val_every": 1, "val_triplets": 1, "ckpt_every": 1, "log_every": 1,
            "warmup": 0, "keep_every": 0, "stop_at": 0, "threads": 0, "minutes": 0,
            "identity_poses": 0, "pairs_per_pose": 1, "echo": 1,
        }  # fmt: skip
        for name, low in at_least.items():
            value = getattr(self, name)
            if value < low:
                raise InputError(cli_flag(name), f"must be at least {low}, got {value}")
        for name in ("lr", "d_lr"):
            if not getattr(self, name) > 0:
                raise InputError(cli_flag(name), f"must be positive, got {getattr(self, name)}")
        if self.batch % self.pairs_per_pose:
            raise InputError(
                cli_flag("pairs_per_pose"),
                f"--batch {self.batch} is not a multiple of {self.pairs_per_pose}",
            )
        if not 0 <= self.lr_min <= self.lr:
            raise InputError(cli_flag("lr_min"), f"must lie in [0, --lr], got {self.lr_min}")
        for name in ("identity_posed", "random_share", "mirror"):
            if not 0 <= getattr(self, name) <= 1:
                raise InputError(cli_flag(name), f"is a share in [0, 1], got {getattr(self, name)}")
        if problem := context_problem(self.context):
            raise InputError(cli_flag("context"), problem)
        if self.depose_from != "identity" and self.task != "depose":
            raise InputError(cli_flag("depose_from"), "serves --task depose only")
        if self.base_rotations in ("learnt", "fitted") and not (self.deposer and self.depose):
            raise InputError(
                cli_flag("base_rotations"),
                f"'{self.base_rotations}' de-poses the pose by a de-poser"
                + (" where it cannot be fitted" if self.base_rotations == "fitted" else "")
                + ": give --depose --deposer",
            )
        for name, value in dataclasses.asdict(self.weights).items():
            if value < 0:
                raise InputError(f"--w-{name}", f"must not be negative, got {value}")

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        """Inverse of :meth:`to_dict` (also reads the names of format-1 checkpoints)."""
        d = dict(d)
        for old, new in RENAMED.items():
            if old in d:
                d[new] = d.pop(old)
        d["weights"] = LossWeights(**d.get("weights", {}))
        return TrainConfig(**d)


RENAMED = {"vertices": "max_vertices", "identity_frame": "identity_posed"}


def cli_flag(name: str) -> str:
    """The command-line flag of a :class:`TrainConfig` field (``sst-train --val-every``)."""
    return "--" + name.replace("_", "-")


def warm_start(generator: torch.nn.Module, path) -> None:
    """Load a checkpoint's generator weights into ``generator``, adapting what changed.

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


FORMAT1_CENTROID_Z = 1.14  # m: mean vertex centroid height of the neutral training identities


def learning_rate(config: TrainConfig, step: int, elapsed_s: float = 0.0) -> float:
    """Warm-up then cosine decay, over steps or, with ``config.minutes``, over wall time."""
    if step < config.warmup:
        return config.lr * (step + 1) / config.warmup
    progress = min(1.0, (step - config.warmup) / max(1, config.steps - config.warmup))
    if config.minutes:
        progress = min(1.0, elapsed_s / (60.0 * config.minutes))
    return config.lr_min + 0.5 * (config.lr - config.lr_min) * (1 + math.cos(math.pi * progress))


LOSS_KINDS = ("paper", "npt")
TASKS = ("transfer", "depose")
DEPOSE_FROM = ("identity", "pose")  # TrainConfig.depose_from


NPT_EDGE_WEIGHT = 0.0005  # NPT's published weight of its edge-ratio term


def npt_losses(pred, batch: Batch) -> dict:
    """Neural Pose Transfer's published loss: coordinate MSE (m²) + 0.0005 edge ratio."""
    terms = {
        "rec": CM2 * reconstruction_loss(pred, batch.gt) / 3.0,  # per coordinate, in cm²
        "edge": edge_loss(pred, batch.identity[..., :3], batch.edges),
    }
    mse_m2 = reconstruction_loss(pred, batch.gt) / 3.0
    terms["total"] = mse_m2 + NPT_EDGE_WEIGHT * terms["edge"]
    return terms


def generator_losses(
    pred, batch: Batch, fake_logits, weights: LossWeights, dist_vertices, generator
) -> dict:
    """Every generator loss term and their weighted total (``"total"``)."""
    terms = {
        "rec": CM2 * reconstruction_loss(pred, batch.gt),
        "edge": edge_loss(pred, batch.identity[..., :3], batch.edges),
        "dist": CM2
        * distance_loss(pred, batch.gt, max_vertices=dist_vertices, generator=generator),
    }
    total = weights.reconstruction * terms["rec"] + weights.edge * terms["edge"]
    total = total + weights.distance * terms["dist"]
    if fake_logits is not None:
        terms["adv"] = generator_adversarial_loss(fake_logits)
        total = total + weights.adversarial * terms["adv"]
    terms["total"] = total
    return terms


class Trainer:
    """Owns the models, optimisers, RNG states and the run folder."""

    def __init__(self, config: TrainConfig):
        config.check()
        self.config = config
        self.rank = int(os.environ.get("RANK", 0))
        self.world = int(os.environ.get("WORLD_SIZE", 1))
        self.device = torch.device(config.device)
        if config.loss not in LOSS_KINDS:
            raise KeyError(f"unknown loss {config.loss!r}; valid: {', '.join(LOSS_KINDS)}")
        if config.task not in TASKS:
            raise KeyError(f"unknown task {config.task!r}; valid: {', '.join(TASKS)}")
        if config.depose_from not in DEPOSE_FROM:
            raise KeyError(
                f"unknown depose_from {config.depose_from!r}; valid: {', '.join(DEPOSE_FROM)}"
            )
        if config.threads:
            torch.set_num_threads(config.threads)
        self._owns_group = self.world > 1 and not torch.distributed.is_initialized()
        if self._owns_group:  # closed by close(): see there
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            torch.distributed.init_process_group(backend)
        if self.device.type == "cuda" and self.world > 1:
            self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
            torch.cuda.set_device(self.device)
        self.out = Path(config.out)
        self.corpus = Corpus(config.corpus)
        self.edges = mesh_edges(self.corpus.faces)
        torch.manual_seed(config.seed)
        self.model_config = dataclasses.replace(
            PRESETS[config.preset],
            normals=config.normals,
            base_rotations=config.base_rotations,
            context=config.context,
        )
        self.faces = torch.as_tensor(self.corpus.faces) if config.normals else None
        self.generator = build_generator(config.method, self.model_config)
        if config.init:
            warm_start(self.generator, config.init)
        self.generator = self.generator.to(self.device)
        self.discriminator = Discriminator(self.model_config).to(self.device)
        self.g_opt = torch.optim.Adam(self.generator.parameters(), lr=config.lr, betas=(0.9, 0.99))
        self.d_opt = torch.optim.Adam(
            self.discriminator.parameters(), lr=config.d_lr, betas=(0.5, 0.99)
        )
        self.g, self.d = self.generator, self.discriminator
        if self.world > 1:
            ddp = torch.nn.parallel.DistributedDataParallel
            self.g = ddp(self.generator)
            self.d = ddp(self.discriminator)
        self.rng = np.random.default_rng([config.seed, self.rank])
        self.torch_rng = torch.Generator().manual_seed(config.seed * 1000 + self.rank)
        # a model that corrects a geometric base spends a numpy fit per triplet: its
        # batches are drawn one step ahead in a second thread, with their own generator
        reads_base = getattr(self.generator, "reads_base", False)
        if config.task == "depose" and not reads_base:
            raise ValueError(
                f"the de-posing task trains a base-reading model (sst_residual), "
                f"not {config.method!r}"
            )
        self._neutral_reference = None  # the de-posing task's pose, (1, V, 3): see deposing
        if config.task == "depose":
            reference = self.generator.reference_for(self.corpus.faces, self.corpus.n_vertices)
            if reference is None:
                raise ValueError("the de-posing task needs a topology with a known reference body")
            self._neutral_reference = torch.as_tensor(reference, dtype=torch.float32)[None]
        if config.deposer:
            if not (reads_base and config.depose and config.task == "transfer"):
                raise ValueError("a de-poser (--deposer) serves --depose in the transfer task")
            inner = read_deposer(config.deposer, self.corpus.config.topology)
            # on the CPU, where the batches are drawn; anny's reference body, as ours
            self.generator.attach_deposer(build_deposer(inner, self.generator.reference))
        self.base = self.generator.with_base if reads_base else None
        # a "fitted" base reads the poses' true neutral meshes (anny's fit stands in for
        # them at inference): in training and in validation
        self.true_rests = reads_base and self.generator.config.base_rotations == "fitted"
        self.depose = self.generator.depose if reads_base and config.depose else None
        self._kept_deposed = {}  # (body, motion, frame) -> de-posed mesh: see kept_deposed
        self._twin = None  # the topology's twin map, for TrainConfig.mirror: see mirrored
        if config.mirror:
            self._twin = topology_mirror_map(self.corpus.faces, self.corpus.n_vertices)
            if self._twin is None:
                raise ValueError("--mirror needs a symmetric topology: one of anny's")
        self.batch_rng = torch.Generator().manual_seed(config.seed * 1000 + 500 + self.rank)
        self._prefetch = ThreadPoolExecutor(1) if self.base is not None else None
        self._next = None
        self._pending_state = None
        self._gather_buffers = None  # the last gather_objects tensors: see there
        # TrainConfig.echo: the batch in use, its steps so far, and the draw states before
        # it and before the one drawn ahead (a resume draws the batch in use again)
        self._whole, self._uses, self._resumed_uses = None, 0, 0
        self._whole_state, self._ahead_state = None, None
        self.step = 0
        self.elapsed_s = 0.0  # training wall time over every session of the run
        self.metrics = {}
        self.writer = None

    # -- one step -----------------------------------------------------------------------
    def train_step(self) -> dict:
        """Sample a batch, update G (and D); returns the loss terms as floats."""
        cfg = self.config
        for group in self.g_opt.param_groups:
            group["lr"] = learning_rate(cfg, self.step, self.elapsed_s)
        if cfg.echo > 1:
            batch = self._echoed_batch()
        elif self._prefetch is None:
            batch = self._draw(self.torch_rng)
        else:
            batch = (self._next or self._prefetch.submit(self._draw, self.batch_rng)).result()
            self._pending_state = self._draw_state()  # what the drawn-ahead batch starts from
            self._next = self._prefetch.submit(self._draw, self.batch_rng)
        autocast = torch.autocast(
            "cuda", dtype=torch.bfloat16, enabled=cfg.amp and self.device.type == "cuda"
        )
        with autocast:
            pred = self.g(batch.pose, batch.identity)
            if cfg.loss == "npt":
                terms = npt_losses(pred.float(), batch)
            else:
                fake_logits = self.d(pred) if cfg.discriminator else None
                terms = generator_losses(
                    pred.float(), batch, fake_logits, cfg.weights, cfg.dist_vertices,
                    self.torch_rng,
                )  # fmt: skip
        self.g_opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        self.g_opt.step()
        if cfg.discriminator and cfg.loss != "npt":
            with autocast:
                real = self.d(batch.gt)
                fake = self.d(pred.detach())
                terms["disc"] = discriminator_loss(real.float(), fake.float())
            self.d_opt.zero_grad(set_to_none=True)
            terms["disc"].backward()
            self.d_opt.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in terms.items()}

    def _draw(self, generator: torch.Generator) -> Batch:
        """Sample training triplets and cut their batch."""
        cfg = self.config
        return cut_batch(
            self._draw_whole(), self.edges, cfg.max_vertices, generator, self.device,
            self.generator.pools_pose,
        )  # fmt: skip

    def _draw_whole(self) -> WholeBatch:
        """Sample training triplets: their whole-mesh inputs (:func:`whole_inputs`)."""
        cfg = self.config
        if cfg.task == "depose" and cfg.depose_from == "pose":  # the posing bodies
            triplets = self.deposing(self.posing_bodies(
                self.corpus.sample("train", cfg.batch, self.rng, 0.0, cfg.random_share)
            ))  # fmt: skip
        elif cfg.task == "depose":  # every identity posed: its neutral mesh is the answer
            triplets = self.deposing(self.corpus.sample("train", cfg.batch, self.rng, 1.0))
        else:
            triplets = self.corpus.sample(
                "train", cfg.batch, self.rng, cfg.identity_posed, cfg.random_share,
                cfg.identity_poses, cfg.pairs_per_pose,
            )  # fmt: skip
        depose = self.depose
        if depose is not None and cfg.task == "depose" and cfg.depose_from == "pose":
            depose = functools.partial(depose, ramp=False)  # as a learnt base de-poses
        if depose is not None and cfg.identity_poses and cfg.task == "transfer":
            triplets, depose = self.kept_deposed(triplets), None  # all de-posed now
        if self.true_rests:
            rest = self.corpus.neutral(triplets.source).to(triplets.pose.dtype)
            triplets = dataclasses.replace(triplets, pose_rest=rest)
        if cfg.mirror:
            triplets = self.mirrored(triplets)
        return whole_inputs(triplets, self.faces, self.base, depose)

    def _echoed_batch(self) -> Batch:
        """The next step's batch under ``TrainConfig.echo``: a new subset of the batch in use.

        A batch is drawn (ahead, in the batch thread, where the model reads a base) once
        the one in use has served ``echo`` steps; the subsets are cut here, from
        ``batch_rng``, which the batch thread then never touches.
        """
        cfg = self.config
        if self._whole is None or self._uses >= cfg.echo:
            if self._next is not None:
                self._whole, self._whole_state = self._next.result(), self._ahead_state
            else:
                self._whole_state = self.rng.bit_generator.state
                self._whole = self._draw_whole()
            self._uses, self._resumed_uses = self._resumed_uses, 0
            if self._prefetch is not None:
                self._ahead_state = self.rng.bit_generator.state
                self._next = self._prefetch.submit(self._draw_whole)
        self._uses += 1
        return cut_batch(
            self._whole, self.edges, cfg.max_vertices, self.batch_rng, self.device,
            self.generator.pools_pose,
        )  # fmt: skip

    def mirrored(self, triplets: Triplets) -> Triplets:
        """``triplets``, a share ``TrainConfig.mirror`` of them mirrored (:mod:`sst_core.symmetry`).

        The pose, the identity (de-posed already where :meth:`kept_deposed` ran; else
        it is de-posed after, as mirrored) and the ground truth are mirrored together,
        so each mirrored triplet is again an exact one. The triplets that share a pose
        (``TrainConfig.pairs_per_pose``) are mirrored together: their pose is still
        de-posed once.
        """
        pairs = self.config.pairs_per_pose
        chosen = self.rng.random(len(triplets.target) // pairs) < self.config.mirror
        rows = np.flatnonzero(np.repeat(chosen, pairs))
        if not len(rows):
            return triplets
        meshes = {}
        for key in ("pose", "identity", "gt", "pose_rest"):
            if getattr(triplets, key) is None:
                continue
            mesh = getattr(triplets, key).clone()
            mesh[rows] = mirror(mesh[rows], self._twin)
            meshes[key] = mesh
        return dataclasses.replace(triplets, **meshes)

    def kept_deposed(self, triplets: Triplets) -> Triplets:
        """``triplets`` with their posed identities de-posed, each computed once per run.

        A posed identity is one training body in one of the fixed identity poses
        (``TrainConfig.identity_poses``), so it recurs; its de-posed mesh (a frozen
        de-poser's or the rotation transfer's, both fixed for the run) is kept by body,
        motion and frame. Each is computed alone, so it does not depend on which others
        shared its batch, and a resumed run reads the same meshes.
        """
        rows = np.flatnonzero(triplets.identity_motion >= 0)
        if not len(rows):
            return triplets
        identity = triplets.identity.clone()
        for row in rows:
            key = (
                int(triplets.target[row]),
                int(triplets.identity_motion[row]),
                int(triplets.identity_frame[row]),
            )
            if key not in self._kept_deposed:
                self._kept_deposed[key] = self.depose(identity[row : row + 1], self.corpus.faces)[0]
            identity[row] = self._kept_deposed[key]
        return dataclasses.replace(triplets, identity=identity)

    @staticmethod
    def posing_bodies(triplets: Triplets) -> Triplets:
        """``triplets`` with each posing body (in its frame) given as the posed identity."""
        return dataclasses.replace(
            triplets,
            identity=triplets.pose,
            target=triplets.source,
            identity_motion=triplets.motion,
            identity_frame=triplets.frame,
        )

    def deposing(self, triplets: Triplets) -> Triplets:
        """Triplets of the de-posing task (``TrainConfig.task``) from posed identities."""
        pose = self._neutral_reference.to(triplets.pose.dtype)
        return dataclasses.replace(
            triplets,
            pose=pose.expand(len(triplets.target), -1, -1).contiguous(),
            gt=self.corpus.neutral(triplets.target).to(triplets.pose.dtype),
        )

    # -- validation ---------------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> dict:
        """RMSE and Hausdorff (metres) on each split's first evaluation triplets."""
        self.generator.eval()
        report = {}
        if self.config.task == "depose":
            count = self.config.val_triplets
            t = self.deposing(self.corpus.eval_triplets("val_posed_identity", count))
            report["depose_posed_identity"] = self._depose_report(t, ramp=True)
            if self.config.depose_from == "pose":
                for split in ("val_unseen_motion", "val_random_pose"):
                    t = self.deposing(self.posing_bodies(self.corpus.eval_triplets(split, count)))
                    report["depose_" + split[4:]] = self._depose_report(t, ramp=False)
            self.generator.train()
            return report
        for split in SPLITS:
            t = self.corpus.eval_triplets(split, self.config.val_triplets)
            if self.true_rests:  # not seconds-long fits of each pose
                self.generator.keep_deposed(t.pose, self.corpus.neutral(t.source))
            preds, _ = predict(self.generator, t, 4, self.device, self.corpus.faces)
            gt, pose = t.gt, t.pose
            report[split] = {
                "rmse_m": float(rmse(preds, gt).mean()),
                "hausdorff_m": float(hausdorff_batch(preds, gt).mean()),
                "copy_rmse_m": float(rmse(pose, gt).mean()),
            }
        self.generator.train()
        return report

    def _depose_report(self, t: Triplets, ramp: bool) -> dict:
        """The de-posing of ``t``'s identities against their neutral meshes, as inference does.

        ``ramp``: as an identity is de-posed (:meth:`BaseResidual.depose
        <sst_core.residual.BaseResidual.depose>`); otherwise fully, as a ``learnt`` base
        de-poses a pose. ``copy_rmse_m`` is the rotation transfer's own error.
        """
        faces = self.corpus.faces
        ring = self.generator.depose(t.identity, faces, ramp=ramp)
        deposed = dataclasses.replace(t, identity=ring)  # de-posed already: read as neutral
        preds, _ = predict(self.generator, deposed, 4, self.device, faces, neutral=True)
        return {
            "rmse_m": float(rmse_canonical(preds, t.gt).mean()),
            "hausdorff_m": float(hausdorff_batch(preds, t.gt).mean()),
            "copy_rmse_m": float(rmse_canonical(ring, t.gt).mean()),
        }

    # -- checkpoints ----------------------------------------------------------------------
    def _draw_state(self) -> dict:
        return {"numpy": self.rng.bit_generator.state, "batch_torch": self.batch_rng.get_state()}

    def _rng_states(self) -> list:
        # a batch drawn ahead is drawn again after a resume: save the state before it
        state = {"torch": self.torch_rng.get_state(), **(self._pending_state or self._draw_state())}
        if self.config.echo > 1:  # the batch in use is drawn again, and its steps counted
            if self._whole is not None and self._uses < self.config.echo:
                state["numpy"], state["echo_uses"] = self._whole_state, self._uses
            elif self._next is not None:
                state["numpy"] = self._ahead_state
        if self.world == 1:
            return [state]
        gathered, self._gather_buffers = gather_objects(state, self.world)
        return gathered

    def save(self, name: str = "last.pt") -> None:
        """Write ``name`` in the run folder atomically (rank 0), with every rank's RNG state."""
        states = self._rng_states()
        if self.rank != 0:
            return
        save_checkpoint(
            self.out / name,
            {
                "method": self.config.method,
                "model_config": self.model_config.to_dict(),
                "train_config": self.config.to_dict(),
                "topology": self.corpus.config.topology,
                "n_vertices": self.corpus.n_vertices,
                "step": self.step,
                "elapsed_s": self.elapsed_s,
                "corpus": {
                    "seed": self.corpus.config.seed,
                    "digest": self.corpus.manifest["digest"],
                },
                "metrics": self.metrics,
                "generator": self.generator.state_dict(),
                "discriminator": self.discriminator.state_dict(),
                "g_opt": self.g_opt.state_dict(),
                "d_opt": self.d_opt.state_dict(),
                "rng": states,
            },
        )

    def resume(self) -> bool:
        """Load ``last.pt`` if present; returns whether it did."""
        path = self.out / "last.pt"
        if not path.exists():
            return False
        data = read_checkpoint(path)
        self.generator.load_state_dict(data["generator"])
        self.discriminator.load_state_dict(data["discriminator"])
        self.g_opt.load_state_dict(data["g_opt"])
        self.d_opt.load_state_dict(data["d_opt"])
        self.step = int(data["step"])
        self.elapsed_s = float(data.get("elapsed_s", 0.0))
        self.metrics = data.get("metrics", {})
        state = data["rng"][self.rank]
        self.rng.bit_generator.state = state["numpy"]
        self.torch_rng.set_state(state["torch"])
        if "batch_torch" in state:
            self.batch_rng.set_state(state["batch_torch"])
        self._resumed_uses = int(state.get("echo_uses", 0)) if self.config.echo > 1 else 0
        return True

    # -- logging --------------------------------------------------------------------------
    def log(self, record: dict) -> None:
        """Append to ``log.jsonl``; mirror scalars to TensorBoard when installed."""
        if self.rank != 0:
            return
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.writer is not None:
            for key, value in record.items():
                if isinstance(value, (int, float)) and key != "step":
                    self.writer.add_scalar(key, value, record["step"])
                elif isinstance(value, dict):
                    for split, numbers in value.items():
                        for name, number in numbers.items():
                            self.writer.add_scalar(f"{key}/{split}/{name}", number, record["step"])

    def _open_log(self) -> None:
        """Drop log lines past the resumed step, so a resumed run's log has no repeats."""
        path = self.out / "log.jsonl"
        if self.rank != 0:
            return
        if path.exists():
            lines = [
                ln
                for ln in path.read_text().splitlines()
                if ln and json.loads(ln)["step"] <= self.step
            ]
            path.write_text("".join(ln + "\n" for ln in lines))
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.out / "tensorboard"))
        except ImportError:
            self.writer = None

    # -- the loop -------------------------------------------------------------------------
    def fit(self, resume: bool = False, progress: bool = True) -> dict:
        """Train to ``config.steps``; returns the last validation metrics."""
        cfg = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        if resume:
            self.resume()
        self._open_log()
        bar = tqdm(
            total=cfg.steps,
            initial=self.step,
            desc="sst-train",
            disable=not progress or self.rank != 0,
        )
        last = min(cfg.steps, cfg.stop_at or cfg.steps)
        try:
            self._loop(last, bar)
        except KeyboardInterrupt:
            if self.world == 1:  # keep every finished step; resume continues exactly here
                self.save()
            raise
        finally:
            bar.close()
        return self.metrics

    def close(self, synchronise: bool = True) -> None:
        """Stop the batch thread and destroy the process group this trainer opened.

        A process that leaves with its gloo group alive can abort at exit ("terminate
        called without an active exception", pytorch/pytorch#190489): one rank of the
        two-process test run did, after a finished run. Another rank once hung in the
        group's destructor instead (see :func:`gather_objects`). ``synchronise`` waits
        for every rank first; after a failure it is off, since the other ranks may
        never come.
        """
        if self._prefetch is not None:
            self._prefetch.shutdown(wait=True, cancel_futures=True)
            self._prefetch, self._next = None, None
        if self._owns_group and torch.distributed.is_initialized():
            if synchronise:  # no rank tears down while another still talks
                torch.distributed.barrier()
            # the wrappers' reducers go while the group still lives, so that the group's
            # own destruction (which joins gloo's worker threads) happens in
            # destroy_process_group; see gather_objects for why no worker waits on the GIL
            self.g, self.d = self.generator, self.discriminator
            torch.distributed.destroy_process_group()
            self._owns_group = False
        self._gather_buffers = None

    def _out_of_time(self) -> bool:
        return bool(self.config.minutes) and self.elapsed_s >= 60.0 * self.config.minutes

    def _loop(self, last: int, bar) -> None:
        cfg = self.config
        start, before = time.perf_counter(), self.elapsed_s
        while self.step < last and not self._out_of_time():
            terms = self.train_step()
            self.elapsed_s = before + time.perf_counter() - start
            end = self.step == last or self._out_of_time()
            bar.update(1)
            if self.step % cfg.log_every == 0:
                bar.set_postfix(
                    rec_cm2=f"{terms['rec']:.3g}",
                    lr=f"{learning_rate(cfg, self.step, self.elapsed_s):.2g}",
                )
                self.log({"step": self.step, "time_s": self.elapsed_s, **terms})
            if self.step % cfg.val_every == 0 or end:
                if self.rank == 0:
                    self.metrics = {"step": self.step, **self.validate()}
                    self.log(
                        {
                            "step": self.step,
                            "time_s": self.elapsed_s,
                            "val": {k: v for k, v in self.metrics.items() if k != "step"},
                        }
                    )
                    plot_curves(self.out / "log.jsonl", self.out / "curves.png")
            if self.step % cfg.ckpt_every == 0 or end:
                self.save()
            if cfg.keep_every and self.step % cfg.keep_every == 0:
                self.save(f"step_{self.step:06d}.pt")


def gather_objects(obj, world: int) -> tuple[list, tuple]:
    """Every rank's picklable ``obj``, in rank order, and the tensors that carried them.

    ``torch.distributed.all_gather_object`` drops its tensors when it returns, so a
    gloo worker thread may hold their last reference and free them later; freeing a
    tensor that Python has seen takes the GIL. A rank of the two-process test hung
    that way (gdb): its main thread, holding the GIL, destroyed the DDP reducer and
    with it the group, whose destructor joins the worker, which waited for the GIL
    to free an all-gather's tensor. Here the caller keeps the returned tensors until
    the group is gone (:meth:`Trainer.close`), so no worker frees them.
    """
    payload = torch.frombuffer(bytearray(pickle.dumps(obj)), dtype=torch.uint8)
    size = torch.tensor([payload.numel()], dtype=torch.long)
    sizes = [torch.zeros_like(size) for _ in range(world)]
    torch.distributed.all_gather(sizes, size)
    padded = torch.zeros(int(max(sizes)), dtype=torch.uint8)
    padded[: payload.numel()] = payload
    received = [torch.empty_like(padded) for _ in range(world)]
    torch.distributed.all_gather(received, padded)
    objects = [pickle.loads(r[: int(n)].numpy().tobytes()) for r, n in zip(received, sizes)]
    return objects, (payload, size, sizes, padded, received)


def train(config: TrainConfig, resume: bool = False, progress: bool = True) -> dict:
    """Run (or resume) a training run; returns its last validation metrics."""
    trainer = Trainer(config)
    try:
        metrics = trainer.fit(resume=resume, progress=progress)
    except BaseException:
        trainer.close(synchronise=False)
        raise
    trainer.close()
    return metrics
