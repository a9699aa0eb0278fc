"""The training batches a run draws, and the state that draws them again after a resume.

A :class:`BatchSource` samples triplets from the corpus, turns them into a task's
triplets, builds their whole-mesh inputs (:func:`sst_core.batches.whole_inputs`: frames,
normals, de-posed identities, a model's base) and cuts a vertex subset
(:func:`sst_core.batches.cut_batch`). A model that reads a geometric base spends a numpy
fit per triplet, so its batches are drawn one step ahead in a second thread, with a torch
generator of their own; the state saved is the one before the batch drawn ahead, which a
resumed run draws again.
"""

from __future__ import annotations

import dataclasses
import functools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from sst_core.batches import Batch, cut_batch, deposed_identities, whole_inputs
from sst_core.corpus import Corpus, Triplets
from sst_core.foreign import skinning_at
from sst_core.geometry import mesh_edges
from sst_core.train_config import TrainConfig
from sst_core.transfer import deposer_run

# the training meshings (sst_core.meshing.training_meshing): seeds 1, 2, ... at these
# densities in turn (vertices per vertex of anny's topology), made when first drawn (about
# 15 s each); the one reserved for evaluation is neither
MESHING_DENSITIES = (0.3, 0.45, 0.7, 0.9, 1.3, 1.8)
# the de-poser's network reads at most this many vertices of a training mesh (a spread
# subset, sst_core.inference.NetworkSubset: 2,836 of anny's 12,272): it de-poses
# half of every batch's identities and was most of a batch's cost
DEPOSER_VERTICES = 4096


def posing_bodies(triplets: Triplets) -> Triplets:
    """``triplets`` with each posing body (in its frame) given as the posed identity."""
    return dataclasses.replace(
        triplets,
        identity=triplets.pose,
        target=triplets.source,
        identity_motion=triplets.motion,
        identity_frame=triplets.frame,
        target_builds=triplets.source_builds,
    )


def on_meshing(triplets: Triplets, corpus_faces, meshing, mapped: bool = False) -> Triplets:
    """``triplets`` resampled onto another meshing of anny's surface (exact ground truth).

    Their base takes a path a template that is not anny's takes at inference. Not
    ``mapped``: where anny cannot be fitted through the template's registration, no
    de-posing and rotations read from the identity (``pose_rest`` is dropped).
    ``mapped``: where it can (:func:`sst_core.foreign.through_map`), the poses' neutral
    meshes are resampled with them (the corpus's true ones, which the fit mapped back
    stands in for, as on anny's topology); the caller has de-posed the identities on
    anny's topology first (:func:`sst_core.batches.deposed_identities`).
    """
    from sst_core.meshing import resample

    def move(x):
        return torch.from_numpy(resample(x, corpus_faces, meshing.face_index, meshing.weights))

    dtype = triplets.pose.dtype
    names = ("pose", "identity", "gt") + (("pose_rest",) if mapped else ())
    moved = {k: move(v).to(dtype) for k in names if (v := getattr(triplets, k)) is not None}
    return dataclasses.replace(triplets, **{"pose_rest": None, **moved})


class BatchSource:
    """Draws one run's batches; :meth:`state` and :meth:`load_state` resume it exactly.

    Parameters
    ----------
    config : TrainConfig
        The run (``task``, ``batch``, the shares, ``max_vertices``, ``seed``).
    corpus : Corpus
        The training corpus.
    generator : torch.nn.Module
        The model being trained (unwrapped): whether it reads a base, de-poses its
        identities or pools its pose decides what a batch holds.
    device : torch.device
        Where a batch's tensors go.
    rank : int
        This process's rank (each rank draws its own triplets).
    torch_rng : torch.Generator
        The trainer's generator, which cuts the subsets of batches drawn inline (the
        distance loss draws from it too).
    """

    def __init__(
        self,
        config: TrainConfig,
        corpus: Corpus,
        generator: torch.nn.Module,
        device: torch.device,
        rank: int,
        torch_rng: torch.Generator,
    ):
        self.config, self.corpus, self.device = config, corpus, device
        self.edges = mesh_edges(corpus.faces)
        self.faces = torch.as_tensor(corpus.faces) if config.normals else None
        self.pools_pose = generator.pools_pose
        reads_base = generator.reads_base
        # as inference de-poses: with the de-poser network attached to the generator then
        self.base = self.depose = None
        if reads_base:
            self.base = functools.partial(_given_deposer, generator.with_base, generator)
            self.depose = functools.partial(_given_deposer, generator.depose, generator)
        # a "fitted" base reads the poses' true neutral meshes (anny's fit stands in for
        # them at inference)
        self.true_rests = reads_base and generator.config.base_rotations == "fitted"
        self.neutral_reference = None  # the de-posing task's pose, (1, V, 3): see deposing
        if config.task == "depose":
            reference = generator.reference_for(corpus.faces, corpus.n_vertices)
            if reference is None:
                raise ValueError("the de-posing task needs a topology with a known reference body")
            self.neutral_reference = torch.as_tensor(reference, dtype=torch.float32)[None]
        self.rng = np.random.default_rng([config.seed, rank])
        self.torch_rng = torch_rng
        self.batch_rng = torch.Generator().manual_seed(config.seed * 1000 + 500 + rank)
        self._prefetch = ThreadPoolExecutor(1) if self.base is not None else None
        self._next = None  # the batch drawn ahead, a future
        self._pending = None  # the draw state before it
        self._meshings = {}  # index into MESHING_DENSITIES -> (Meshing, faces, edges, weights)
        self._bones = {}  # index into MESHING_DENSITIES -> anny's skinning weights (W, J)

    def next(self) -> Batch:
        """The next step's batch (and, drawing ahead, the one after it started)."""
        if self._prefetch is None:
            return self.draw(self.torch_rng)
        batch = (self._next or self._prefetch.submit(self.draw, self.batch_rng)).result()
        self._pending = self._draw_state()  # what the batch drawn ahead starts from
        self._next = self._prefetch.submit(self.draw, self.batch_rng)
        return batch

    def settle(self) -> None:
        """Wait for the batch being drawn ahead.

        Drawing runs the model's de-posing and base, whose caches (kept de-posed poses)
        validation reads too: a validation beside a draw got results that differed from
        run to run by about 1e-9 m; after the draw they are the same every time.
        """
        if self._next is not None:
            self._next.result()

    def draw(self, generator: torch.Generator) -> Batch:
        """Sample training triplets and cut their batch, its subsets drawn from ``generator``."""
        whole, edges = self.draw_whole(with_edges=True)
        return cut_batch(
            whole, edges, self.config.max_vertices, generator, self.device, self.pools_pose
        )

    def draw_whole(self, with_edges: bool = False):
        """Sample training triplets: their whole-mesh inputs (:func:`whole_inputs`).

        A share of the batches (``TrainConfig.meshing_share``) is resampled onto one of
        the training meshings (:func:`on_meshing`); ``with_edges`` also returns the
        batch's mesh edges, ``(WholeBatch, (E, 2))``.
        """
        cfg = self.config
        if cfg.task == "depose":  # the posing bodies, de-posed fully as the base de-poses
            sampled = self.corpus.sample("train", cfg.batch, self.rng, 0.0, cfg.random_share,
                                         cfg.build_share)  # fmt: skip
            triplets = self.deposing(posing_bodies(sampled))
            depose = functools.partial(self.depose, ramp=False)
        else:
            triplets = self.corpus.sample(
                "train", cfg.batch, self.rng, cfg.identity_posed, cfg.random_share,
                cfg.build_share,
            )  # fmt: skip
            depose = self.depose
        if self.true_rests:
            rest = self.corpus.neutral(triplets.source, triplets.source_builds)
            triplets = dataclasses.replace(triplets, pose_rest=rest.to(triplets.pose.dtype))
        faces, edges, weights, bones = self.faces, self.edges, None, None
        if cfg.task != "depose" and cfg.meshing_share and self.rng.random() < cfg.meshing_share:
            index = int(self.rng.integers(cfg.meshings))
            meshing, mesh_faces, edges, weights = self.meshing(index)
            mapped = bool(cfg.mapped_share) and self.rng.random() < cfg.mapped_share
            if mapped:  # de-posed on anny's topology, as inference does through the map
                triplets = deposed_identities(triplets, self.faces, depose)
            elif cfg.meshing_bones:  # as inference reads a template anny does not fit
                bones = self.meshing_bones(index)
            triplets = on_meshing(triplets, self.corpus.faces, meshing, mapped)
            faces = mesh_faces if self.faces is not None else None
        whole = whole_inputs(triplets, faces, self.base, depose, weights, bones)
        return (whole, edges) if with_edges else whole

    def meshing_bones(self, index: int) -> np.ndarray:
        """The skinning weights of anny at each vertex of training meshing ``index``, ``(W, J)``."""
        if index not in self._bones:
            meshing = self.meshing(index)[0]
            self._bones[index] = skinning_at(self.corpus.config.topology, self.corpus.faces,
                                             meshing.face_index, meshing.weights)  # fmt: skip
        return self._bones[index]

    def meshing(self, index: int) -> tuple:
        """Training meshing ``index``: ``(Meshing, faces (F, 3), edges (E, 2), weights (W,))``."""
        if index not in self._meshings:
            from sst_core.meshing import training_meshing

            density = MESHING_DENSITIES[index % len(MESHING_DENSITIES)]
            meshing = training_meshing(index + 1, density, self.corpus.config.topology)
            faces = torch.as_tensor(meshing.faces, dtype=torch.int64)
            # the vertex weights its canonical frames are read with (Meshing.vertex_weights)
            weights = meshing.vertex_weights()
            self._meshings[index] = (meshing, faces, mesh_edges(meshing.faces), weights)
        return self._meshings[index]

    def deposing(self, triplets: Triplets) -> Triplets:
        """Triplets of the de-posing task (``TrainConfig.task``) from posed identities."""
        pose = self.neutral_reference.to(triplets.pose.dtype)
        return dataclasses.replace(
            triplets,
            pose=pose.expand(len(triplets.target), -1, -1).contiguous(),
            gt=self.corpus.neutral(triplets.target, triplets.target_builds).to(triplets.pose.dtype),
        )

    def _draw_state(self) -> dict:
        return {"numpy": self.rng.bit_generator.state, "batch_torch": self.batch_rng.get_state()}

    def state(self) -> dict:
        """What :meth:`load_state` needs to draw the same batches from here on.

        Returns
        -------
        dict
            ``{"numpy": ..., "batch_torch": ...}``; a batch drawn ahead and not yet used
            is drawn again after a resume, so the state is the one before it.
        """
        return dict(self._pending or self._draw_state())

    def load_state(self, state: dict) -> None:
        """Go on from a :meth:`state` (a checkpoint's ``rng`` entry of this rank)."""
        self.rng.bit_generator.state = state["numpy"]
        if "batch_torch" in state:
            self.batch_rng.set_state(state["batch_torch"])

    def close(self) -> None:
        """Stop the thread that draws ahead."""
        if self._prefetch is not None:
            self._prefetch.shutdown(wait=True, cancel_futures=True)
            self._prefetch, self._next = None, None


def _given_deposer(method, generator, *args, **kwargs):
    """``method(*args, **kwargs)`` given the generator's de-poser network as it is now."""
    return method(*args, learnt=deposer_run(generator, DEPOSER_VERTICES), **kwargs)
