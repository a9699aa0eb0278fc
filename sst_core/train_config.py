"""One training run's settings (:class:`TrainConfig`) and its learning-rate schedule.

Every field is an ``sst-train`` option (:mod:`sst_core.cli.train` builds the help from
the field descriptions below) and a key of a recipe stage (:mod:`sst_core.recipe`); the
checkpoint stores the config as a dict.
"""

from __future__ import annotations

import dataclasses
import math

from sst_core.errors import InputError
from sst_core.losses import LossWeights
from sst_core.residual import context_problem

LOSS_KINDS = ("paper", "npt")  # TrainConfig.loss
TASKS = ("transfer", "depose")  # TrainConfig.task
# earlier names of fields, as format-1 checkpoints store them
RENAMED = {"vertices": "max_vertices", "identity_frame": "identity_posed"}
# fields of earlier runs' configs that no run reads now (dropped when a config is read)
REMOVED = (
    "mirror", "stop_at", "keep_every", "echo", "pairs_per_pose", "identity_poses",
    "depose_from", "depose",
)  # fmt: skip


@dataclasses.dataclass
class TrainConfig:
    """One training run; every field can be set from ``sst-train``.

    Parameters
    ----------
    corpus, out : str
        Corpus folder and run folder (``last.pt``, the log, the curves).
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
    ckpt_every : int
        Steps between writes of the run's resumable state, ``last.pt``.
    minutes : float
        Wall-clock budget (0: none). With a budget the learning-rate schedule runs on
        elapsed time instead of steps and training stops when it is spent; ``steps``
        stays an upper bound.
    identity_posed : float
        Probability, per triplet, that the target identity is shown in a random frame of
        a training motion instead of the neutral pose (the paper's identity mesh comes
        with its own pose). A base-reading model de-poses such identities
        (:meth:`sst_core.residual.BaseResidual.depose`) as it does at inference.
    deposer : str
        Checkpoint of a de-posing run (``task = "depose"``) of the corpus's topology, or
        empty. Its network, frozen, de-poses the posed training identities
        (:meth:`~sst_core.residual.BaseResidual.attach_deposer`), as a model exported
        with it does at inference; ``--export`` embeds it (by default the run's own).
    random_share : float
        Probability, per triplet, that the pose comes from a random clip
        (:mod:`sst_core.motions.random_poses`) rather than the keyframed library.
    build_share : float
        Probability, per body of a triplet (source and target on their own), of a build
        past anny's phenotype space added to its rest shape before skinning
        (:mod:`sst_core.builds`: belly, chest, hips, thighs, arms, heavier or thinner).
    meshing_share : float
        Probability, per batch, that the batch is resampled onto one of ``meshings``
        other meshings of anny's surface (:mod:`sst_core.meshing`, exact ground truth),
        taking the path a template that is not anny's takes at inference.
    mapped_share : float
        Probability, per meshing batch, that it takes the path of a template that anny
        fits through its registration (:func:`sst_core.batch_source.on_meshing`'s
        ``mapped``: the poses' neutral meshes resampled with them, the identities
        de-posed on anny's topology first) rather than the identity's rotations.
    meshing_bones : bool
        The other meshing batches read the identity's rotations per bone (anny's skinning
        weights at each vertex of the meshing, from its barycentric coordinates), as
        inference does on a template anny is registered to but does not fit
        (:func:`sst_core.rotation_transfer.bone_rotations`); False: per 1-ring.
    meshings : int
        How many training meshings (:data:`sst_core.batch_source.MESHING_DENSITIES`).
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
    foreign_channel : bool
        A base-reading model also reads whether its base's rotations came from the
        identity, as on a template with no neutral mesh of the pose (the meshings of
        ``meshing_share``), or from the pose's neutral mesh
        (:attr:`sst_core.model.ModelConfig.foreign_channel`).
    base_stretch : bool
        A base-reading model's base turns the identity's edges by each vertex's whole map
        from the pose's neutral mesh, stretch included
        (:attr:`sst_core.model.ModelConfig.base_stretch`).
    loss : str
        ``"paper"`` (the paper's weighted reconstruction, edge, distance and adversarial
        terms, :class:`~sst_core.losses.LossWeights`) or ``"npt"`` (Neural Pose
        Transfer's published loss, :func:`sst_core.losses.npt_losses`; no
        discriminator).
    task : str
        ``"transfer"`` (:data:`TASKS`): the shape transfer itself. ``"depose"``: the
        de-posing network of a base-reading model (:meth:`BaseResidual.depose
        <sst_core.residual.BaseResidual.depose>`): every triplet's identity is the
        posing body of a training triplet (a keyframed or a random frame, by
        ``random_share``), de-posed fully by rotation transfer first; its pose is the
        reference body in the neutral pose and its ground truth that body's neutral
        mesh, so the network learns to correct the rotation transfer's de-posing.
        Validation: the same on the first stored ``val_posed_identity`` identities
        (with the identity ramp) and ``val_unseen_motion`` and ``val_random_pose``
        poses; ``copy_rmse_m`` is the rotation transfer's own error.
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
    deposer: str = ""
    random_share: float = 0.5
    build_share: float = 0.0
    meshing_share: float = 0.0
    mapped_share: float = 0.0
    meshing_bones: bool = False
    meshings: int = 6
    normals: bool = True
    base_rotations: str = "identity"
    context: tuple = ()
    foreign_channel: bool = False
    base_stretch: bool = False
    loss: str = "paper"
    task: str = "transfer"
    init: str = ""
    seed: int = 0
    val_every: int = 500
    val_triplets: int = 16
    ckpt_every: int = 100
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
            "warmup": 0, "threads": 0, "minutes": 0, "meshings": 1,
        }  # fmt: skip
        for name, low in at_least.items():
            value = getattr(self, name)
            if value < low:
                raise InputError(cli_flag(name), f"must be at least {low}, got {value}")
        for name in ("lr", "d_lr"):
            if not getattr(self, name) > 0:
                raise InputError(cli_flag(name), f"must be positive, got {getattr(self, name)}")
        if not 0 <= self.lr_min <= self.lr:
            raise InputError(cli_flag("lr_min"), f"must lie in [0, --lr], got {self.lr_min}")
        shares = ("identity_posed", "random_share", "build_share", "meshing_share", "mapped_share")
        for name in shares:
            if not 0 <= getattr(self, name) <= 1:
                raise InputError(cli_flag(name), f"is a share in [0, 1], got {getattr(self, name)}")
        for name, valid in (("loss", LOSS_KINDS), ("task", TASKS)):
            if (value := getattr(self, name)) not in valid:
                raise InputError(cli_flag(name), f"is one of {', '.join(valid)}, got {value!r}")
        if problem := context_problem(self.context):
            raise InputError(cli_flag("context"), problem)
        if self.base_rotations in ("learnt", "fitted") and not self.deposer:
            raise InputError(
                cli_flag("base_rotations"),
                f"'{self.base_rotations}' de-poses the pose by a de-poser"
                + (" where it cannot be fitted" if self.base_rotations == "fitted" else "")
                + ": give --deposer",
            )
        for name, value in dataclasses.asdict(self.weights).items():
            if value < 0:
                raise InputError(f"--w-{name}", f"must not be negative, got {value}")

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; reads earlier runs' configs too (:data:`RENAMED`)."""
        d = {k: v for k, v in d.items() if k not in REMOVED}
        for old, new in RENAMED.items():
            if old in d:
                d[new] = d.pop(old)
        d["weights"] = LossWeights(**d.get("weights", {}))
        return TrainConfig(**d)


def cli_flag(name: str) -> str:
    """The command-line flag of a :class:`TrainConfig` field (``sst-train --val-every``)."""
    return "--" + name.replace("_", "-")


def learning_rate(config: TrainConfig, step: int, elapsed_s: float = 0.0) -> float:
    """Warm-up then cosine decay, over steps or, with ``config.minutes``, over wall time."""
    if step < config.warmup:
        return config.lr * (step + 1) / config.warmup
    progress = min(1.0, (step - config.warmup) / max(1, config.steps - config.warmup))
    if config.minutes:
        progress = min(1.0, elapsed_s / (60.0 * config.minutes))
    return config.lr_min + 0.5 * (config.lr - config.lr_min) * (1 + math.cos(math.pi * progress))
