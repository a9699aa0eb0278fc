"""The training corpus: identities x motions with exact ground truth.

A corpus folder stores parameters, not every mesh: each identity's rest shape (the
skinning input), each motion's joint rotations, and a fixed set of evaluation triplets per
split as meshes. Training triplets are posed on demand by the body model, so the corpus
stays small and a reader never loads it whole::

    corpus/
      manifest.json            config, identities, motions, splits, file digests
      faces.npy                (F, 3) int64
      identities/<array>.npy   rest shapes of every identity, in manifest order
      motions/<name>.npy       (T, J, 3) rotations and (T, 3) translations per motion
      eval/<split>/<array>.npy fixed triplets: pose, identity, gt (K, V, 3) and indices

Every file is written atomically; a build that is interrupted keeps what it finished
(``build_state.json``) and resumes there. The same seed gives the same bytes.

A triplet is (pose mesh: identity *a* in motion *m* at frame *t*; identity mesh:
identity *b* in the neutral pose, or in a frame of another motion; ground truth: *b* in
*m* at *t*). Motions are the keyframed library and random clips
(:mod:`sst_core.motions.random_poses`): ``random`` ones for training, ``random_val`` ones,
from a seed never used in training, for the ``val_random_pose`` split.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from sst_core import motions as motion_library
from sst_core.atomic import atomic_write_bytes, npy_bytes
from sst_core.body import DEFAULT_TOPOLOGY, BodyModel, Identity, RestShape, get_body
from sst_core.builds import random_build, with_builds
from sst_core.identities import DETAIL_IDENTITIES, VALIDATION_IDENTITIES, training_identities

FORMAT_VERSION = 2
SPLITS = (
    "train",
    "val_unseen_identity",
    "val_unseen_motion",
    "val_unseen_both",
    "detail",
    "val_random_pose",
    "val_posed_identity",
)
REST_ARRAYS = ("rest_vertices", "bone_poses", "floor_shift", "stride", "neutral")
INDEX_ARRAYS = ("source", "target", "motion", "frame", "identity_motion", "identity_frame")


@dataclasses.dataclass(frozen=True)
class CorpusConfig:
    """What a corpus is built from.

    Parameters
    ----------
    seed : int
        Seeds the training identities and the evaluation triplets.
    topology : str
        Body-model topology of every mesh.
    n_train_identities : int
        Latin-hypercube sample size of training identities (the paper had 18).
    eval_triplets : int
        Triplets stored as meshes per split, for validation and the report.
    """

    seed: int = 0
    topology: str = DEFAULT_TOPOLOGY
    n_train_identities: int = 36
    eval_triplets: int = 48


@dataclasses.dataclass
class Triplets:
    """A batch of training or evaluation triplets.

    Attributes
    ----------
    pose : torch.Tensor
        Source identity in the motion, ``(B, V, 3)``.
    identity : torch.Tensor
        Target identity, neutral pose (or a random frame), ``(B, V, 3)``.
    gt : torch.Tensor
        Target identity in the source's pose, ``(B, V, 3)``.
    source, target, motion, frame : np.ndarray
        Indices into the manifest's identities and motions, and frame numbers, ``(B,)``.
    identity_motion, identity_frame : np.ndarray
        The motion and frame the identity mesh is posed in, ``-1`` for the neutral pose,
        ``(B,)``.
    pose_rest : torch.Tensor or None
        The source identity in the neutral pose, ``(B, V, 3)``, where a trainer gives it:
        the base of a ``"fitted"`` model reads it
        (:meth:`sst_core.residual.BaseResidual.with_base`).
    source_builds, target_builds : tuple or None
        Per row, the :class:`sst_core.builds.Build` added to the source's or the target's
        rest shape (or None), where :meth:`Corpus.sample` drew builds.
    """

    pose: torch.Tensor  # (B, V, 3)
    identity: torch.Tensor  # (B, V, 3)
    gt: torch.Tensor  # (B, V, 3)
    source: np.ndarray  # (B,)
    target: np.ndarray  # (B,)
    motion: np.ndarray  # (B,)
    frame: np.ndarray  # (B,)
    identity_motion: np.ndarray  # (B,)
    identity_frame: np.ndarray  # (B,)
    pose_rest: torch.Tensor | None = None  # (B, V, 3)
    source_builds: tuple | None = None  # (B,) Build or None
    target_builds: tuple | None = None  # (B,) Build or None


def all_identities(config: CorpusConfig) -> list:
    """Every identity of a corpus with its split: ``[(Identity, split), ...]``."""
    return (
        [(i, "train") for i in training_identities(config.n_train_identities, config.seed)]
        + [(i, "val") for i in VALIDATION_IDENTITIES]
        + [(i, "detail") for i in DETAIL_IDENTITIES]
    )


def split_definition(split: str) -> tuple:
    """Identity and motion splits a triplet split draws from.

    Returns
    -------
    tuple
        ``(source identity split, target identity split, motion splits, identity pose)``;
        the last is the motion splits the identity mesh is posed from, or ``None`` for
        the neutral pose.
    """
    table = {
        "train": ("train", "train", ("train", "random"), None),
        "val_unseen_identity": ("train", "val", ("train",), None),
        "val_unseen_motion": ("train", "train", ("heldout",), None),
        "val_unseen_both": ("train", "val", ("heldout",), None),
        "detail": ("train", "detail", ("train", "heldout"), None),
        "val_random_pose": ("train", "val", ("random_val",), None),
        "val_posed_identity": ("train", "val", ("train",), ("heldout",)),
    }
    if split not in table:
        raise KeyError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    return table[split]


def _json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()


def _config_digest(config: CorpusConfig, motion_names: list) -> str:
    key = json.dumps([dataclasses.asdict(config), motion_names, FORMAT_VERSION], sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def rest_arrays(body: BodyModel, identities: list) -> dict:
    """The stored form of identities' rest shapes, as numpy arrays."""
    shape = body.rest_shape(identities)
    neutral = body.pose(shape, *body.neutral_pose(len(identities)))
    return {
        "rest_vertices": shape.vertices.numpy(),  # (N, V, 3)
        "bone_poses": shape.bone_poses.numpy(),  # (N, J, 4, 4)
        "floor_shift": shape.floor_shift.numpy(),  # (N,)
        "stride": shape.stride.numpy(),  # (N,)
        "neutral": neutral.numpy(),  # (N, V, 3)
    }


class _Builder:
    """One corpus build: a list of named parts, each written atomically once."""

    def __init__(self, out: Path, config: CorpusConfig):
        self.out = Path(out)
        self.config = config
        self.motion_names = motion_library.all_motion_names()
        self.digest = _config_digest(config, self.motion_names)
        self.state_path = self.out / "build_state.json"
        self.state = self._read_state()
        self.files = dict(self.state.get("files", {}))

    def _read_state(self) -> dict:
        if self.state_path.exists():
            state = json.loads(self.state_path.read_text())
            if state.get("digest") == self.digest:
                return state
        return {"digest": self.digest, "done": [], "files": {}}

    def write(self, relative: str, data: bytes) -> None:
        path = self.out / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, data, force=True)
        self.files[relative] = hashlib.sha256(data).hexdigest()

    def finish_part(self, name: str) -> None:
        self.state["done"].append(name)
        self.state["files"] = self.files
        atomic_write_bytes(self.state_path, _json_bytes(self.state), force=True)

    def done(self, name: str) -> bool:
        return name in self.state["done"]


def build_corpus(out, config: CorpusConfig = CorpusConfig(), progress: bool = True) -> Path:
    """Build (or resume building) a corpus folder.

    Parameters
    ----------
    out : path-like
        Target folder; created if missing.
    config : CorpusConfig
        What to build.
    progress : bool
        Show a progress bar.

    Returns
    -------
    Path
        The manifest's path.
    """
    builder = _Builder(Path(out), config)
    body = get_body(config.topology)
    identities = all_identities(config)
    parts = ["faces", "identities", "motions", *[f"eval/{s}" for s in SPLITS]]
    bar = tqdm(parts, desc="sst-data build", disable=not progress, unit="part")
    arrays = None
    for part in bar:
        bar.set_postfix_str(part)
        if builder.done(part):
            continue
        if part == "faces":
            builder.write("faces.npy", npy_bytes(body.faces.astype(np.int64)))
        elif part == "identities":
            arrays = rest_arrays(body, [i for i, _ in identities])
            for key, value in arrays.items():
                builder.write(f"identities/{key}.npy", npy_bytes(value))
        elif part == "motions":
            for name in builder.motion_names:
                motion = motion_library.get_motion(name)
                builder.write(f"motions/{name}.rotvecs.npy", npy_bytes(motion.rotvecs))
                builder.write(f"motions/{name}.translation.npy", npy_bytes(motion.translation))
        else:
            split = part.split("/", 1)[1]
            reader = Corpus(builder.out, _manifest=_manifest(builder, identities))
            rng = np.random.default_rng([config.seed, SPLITS.index(split)])
            batch = reader.sample(split, config.eval_triplets, rng)
            for key in ("pose", "identity", "gt"):
                builder.write(f"eval/{split}/{key}.npy", npy_bytes(getattr(batch, key).numpy()))
            for key in INDEX_ARRAYS:
                builder.write(
                    f"eval/{split}/{key}.npy", npy_bytes(getattr(batch, key).astype(np.int64))
                )
        builder.finish_part(part)
    manifest = _manifest(builder, identities)
    manifest["files"] = dict(sorted(builder.files.items()))
    atomic_write_bytes(builder.out / "manifest.json", _json_bytes(manifest), force=True)
    return builder.out / "manifest.json"


def motion_entry(motion) -> dict:
    """A motion's manifest entry: name, split, frames, fps, tags."""
    return {
        "name": motion.name,
        "split": motion.split,
        "frames": motion.n_frames,
        "fps": motion.fps,
        "tags": list(motion.tags),
    }


def _manifest(builder: _Builder, identities: list) -> dict:
    motions = [motion_library.get_motion(n) for n in builder.motion_names]
    return {
        "format": FORMAT_VERSION,
        "config": dataclasses.asdict(builder.config),
        "digest": builder.digest,
        "n_vertices": get_body(builder.config.topology).n_vertices,
        "identities": [dict(i.to_dict(), split=s) for i, s in identities],
        "motions": [motion_entry(m) for m in motions],
        "splits": {
            s: dict(zip(("source", "target", "motions", "identity_pose"), split_definition(s)))
            for s in SPLITS
        },
    }


class Corpus:
    """Read a corpus folder and draw triplets from it.

    Parameters
    ----------
    path : path-like
        The folder :func:`build_corpus` wrote.

    Examples
    --------
    >>> corpus = Corpus("corpus")                                   # doctest: +SKIP
    >>> batch = corpus.sample("train", 8, np.random.default_rng(0))  # doctest: +SKIP
    >>> batch.pose.shape                                            # doctest: +SKIP
    torch.Size([8, 12272, 3])
    """

    def __init__(self, path, _manifest: dict | None = None):
        self.path = Path(path)
        manifest_path = self.path / "manifest.json"
        if _manifest is None:
            if not manifest_path.exists():
                raise FileNotFoundError(f"{manifest_path}: no corpus here (run sst-data build)")
            _manifest = json.loads(manifest_path.read_text())
        self.manifest = _manifest
        self.config = CorpusConfig(**self.manifest["config"])
        self.identities = [Identity.from_dict(d) for d in self.manifest["identities"]]
        self.identity_split = [d["split"] for d in self.manifest["identities"]]
        self.motions = self.manifest["motions"]
        self.body = get_body(self.config.topology)
        self.faces = np.load(self.path / "faces.npy")
        self._faces_t = torch.as_tensor(self.faces, dtype=torch.int64)
        rest = {
            k: torch.from_numpy(np.load(self.path / f"identities/{k}.npy")) for k in REST_ARRAYS
        }
        self._neutral = rest.pop("neutral")  # (N, V, 3)
        self._shapes = RestShape(  # every identity, in manifest order
            rest["rest_vertices"], rest["bone_poses"], rest["floor_shift"], rest["stride"]
        )
        self._motion_cache = {}

    @property
    def n_vertices(self) -> int:
        """Vertices per mesh."""
        return int(self.manifest["n_vertices"])

    def motion_arrays(self, index: int) -> tuple:
        """``(rotvecs (T, J, 3), translation (T, 3))`` of a motion, as tensors."""
        if index not in self._motion_cache:
            name = self.motions[index]["name"]
            self._motion_cache[index] = (
                torch.from_numpy(np.load(self.path / f"motions/{name}.rotvecs.npy")),
                torch.from_numpy(np.load(self.path / f"motions/{name}.translation.npy")),
            )
        return self._motion_cache[index]

    def rest_shape(self, indices, builds=None) -> RestShape:
        """Stored rest shapes of identities, batched, with their ``builds`` where given."""
        shape = self._shapes.take(np.asarray(indices))
        if builds is None or not any(b is not None for b in builds):
            return shape
        return with_builds(shape, list(builds), self._faces_t)

    def garment_offsets(self, indices) -> torch.Tensor:
        """Length of each vertex's garment offset in the rest pose, ``(B, V)`` metres.

        The rest shape with the identity's garments minus the same identity without them
        (phenotype and local changes kept), so zero for identities without garments.
        """
        idents = [self.identities[int(i)] for i in np.asarray(indices)]
        bare = [dataclasses.replace(i, garments=()) for i in idents]
        dressed = self.body.rest_shape(idents).vertices
        return (dressed - self.body.rest_shape(bare).vertices).norm(dim=-1)  # (B, V)

    def neutral(self, indices, builds=None) -> torch.Tensor:
        """Identities in the neutral pose, ``(B, V, 3)``, with their ``builds`` where given."""
        out = self._neutral[torch.as_tensor(np.asarray(indices), dtype=torch.int64)]
        rows = [] if builds is None else [b for b, build in enumerate(builds) if build is not None]
        if rows:
            index = np.asarray(indices)[rows]
            shape = self.rest_shape(index, [builds[b] for b in rows])
            out[rows] = self.body.pose(shape, *self.body.neutral_pose(len(rows)))
        return out

    def pose_frames(self, identities, motions, frames, builds=None) -> torch.Tensor:
        """Identities posed at motion frames (one each, with its build if any), ``(B, V, 3)``."""
        rot = torch.stack([self.motion_arrays(m)[0][f] for m, f in zip(motions, frames)])
        trans = torch.stack([self.motion_arrays(m)[1][f] for m, f in zip(motions, frames)])
        return self.body.pose(self.rest_shape(identities, builds), rot, trans)

    def _motions_of(self, splits) -> np.ndarray:
        return np.array([i for i, m in enumerate(self.motions) if m["split"] in splits])

    def members(self, split: str) -> tuple:
        """``(source identity indices, target identity indices, motion indices)`` of a split."""
        source, target, motion_splits, _ = split_definition(split)
        ids = np.arange(len(self.identities))
        split_of = np.array(self.identity_split)
        return ids[split_of == source], ids[split_of == target], self._motions_of(motion_splits)

    def _frames(self, motions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.integers(self.motions[m]["frames"]) for m in motions])

    def sample(
        self,
        split: str,
        batch: int,
        rng: np.random.Generator,
        identity_posed: float = 0.0,
        random_share: float | None = None,
        build_share: float = 0.0,
    ) -> Triplets:
        """Draw a batch of triplets, posed on demand.

        Parameters
        ----------
        split : str
            One of :data:`SPLITS`.
        batch : int
            Number of triplets.
        rng : numpy.random.Generator
            Source of randomness; the same state gives the same batch.
        identity_posed : float
            Probability, per triplet, that the target identity is shown in a random frame
            of a keyframed motion of the split instead of the neutral pose (splits that
            define an identity pose always use theirs).
        random_share : float, optional
            Probability, per triplet, of a random clip rather than a keyframed one; by
            default every motion of the split is equally likely.
        build_share : float
            Probability, per body (the source and the target of each triplet on their own),
            of a build past anny's (:func:`sst_core.builds.random_build`) added to its rest
            shape; 0 draws nothing more from ``rng``.
        """
        sources, targets, motions = self.members(split)
        source = rng.choice(sources, batch)
        target = rng.choice(targets, batch)
        if split == "train":  # a source and target that differ teach the transfer
            same = source == target
            while same.any():
                target[same] = rng.choice(targets, int(same.sum()))
                same = source == target
        if random_share is None:
            motion = rng.choice(motions, batch)
        else:
            is_random = np.array([self.motions[m]["split"].startswith("random") for m in motions])
            from_random = rng.random(batch) < random_share
            motion = np.where(
                from_random,
                rng.choice(motions[is_random], batch),
                rng.choice(motions[~is_random], batch),
            )
        frame = self._frames(motion, rng)
        builds = None
        if build_share > 0:
            builds = tuple(random_build(rng) if rng.random() < build_share else None
                           for _ in range(2 * batch))  # fmt: skip
        posed = self.pose_frames(
            np.concatenate([source, target]), np.tile(motion, 2), np.tile(frame, 2), builds
        )
        identity_splits = split_definition(split)[3]
        # an identity mesh comes in a plausible pose: a keyframed one, not a random clip's
        is_random = [self.motions[m]["split"].startswith("random") for m in motions]
        keyframed = motions[~np.array(is_random, dtype=bool)]
        own = keyframed if len(keyframed) else motions
        pose_motions = own if identity_splits is None else self._motions_of(identity_splits)
        chance = identity_posed if identity_splits is None else 1.0
        shown = rng.random(batch) < chance
        identity_motion = np.where(shown, rng.choice(pose_motions, batch), -1)
        identity_frame = np.where(shown, self._frames(np.maximum(identity_motion, 0), rng), -1)
        target_builds = None if builds is None else builds[batch:]
        identity = self.neutral(target, target_builds)
        if shown.any():
            identity[shown] = self.pose_frames(
                target[shown], identity_motion[shown], identity_frame[shown],
                None if builds is None else [target_builds[b] for b in np.flatnonzero(shown)],
            )  # fmt: skip
        return Triplets(
            posed[:batch], identity, posed[batch:], source, target, motion, frame,
            identity_motion, identity_frame, None,
            None if builds is None else builds[:batch], target_builds,
        )  # fmt: skip

    def eval_triplets(self, split: str, count: int | None = None) -> Triplets:
        """The fixed evaluation triplets of a split (the first ``count``, or all).

        The mesh arrays are memory-mapped, so only the rows asked for are read.
        """
        folder = self.path / "eval" / split
        if not folder.exists():
            raise KeyError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
        rows = slice(None, count)
        meshes = {
            k: torch.from_numpy(np.array(np.load(folder / f"{k}.npy", mmap_mode="r")[rows]))
            for k in ("pose", "identity", "gt")
        }
        index = {k: np.load(folder / f"{k}.npy")[rows] for k in INDEX_ARRAYS}
        return Triplets(**meshes, **index)
