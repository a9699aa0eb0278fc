"""The network as a correction of a geometric transfer: the shipped model's design.

:class:`BaseResidual` is the paper's generator (PointNet-like encoder, decoder of
AdaIN residual blocks conditioned per vertex on the identity) with two changes:

- **a base to correct.** Before the network runs, the identity is turned into the pose by
  :class:`~sst_core.rotation_transfer.RotationTransfer`: its edges rotated by the pose's
  per-vertex rotations and integrated, its lowest vertex on the pose's floor. The encoder
  reads the pose, the base (coordinates and normals of both) and each vertex's 1-ring
  rotation from the identity to the pose (21 channels), and with ``ModelConfig.context``
  that rotation and ``pose - base`` diffused over the surface around each vertex
  (:meth:`BaseResidual.context`, 12 channels per length). The decoder's offsets are read in
  the identity's frame and turned by that rotation, so a correction learnt on a limb follows
  the limb, and the output is ``base + R offsets + shift``. With its zero-initialised heads
  the untrained network answers the base, so training starts at the geometric fit's error
  (23 mm centred on val_unseen_identity, where a zero-head
  :class:`~sst_core.model.Generator` starts at the copy floor's 87) and only has to learn
  what rotation transfer gets wrong: joints, where the pose's 1-rings turn with its own
  body, not the identity's, and the shrinking of a least-squares integration. Where the
  rotations are read from is ``ModelConfig.base_rotations``: from the identity's 1-rings to
  the pose's (``"identity"``), or from the posed body's own 1-rings, de-posed into the
  reference's neutral pose, to the pose's (``"pose"``), or from that de-posed pose corrected
  by the de-posing network (``"learnt"``, :meth:`BaseResidual.attach_deposer`), or from the
  posed body's own neutral mesh (``"fitted"``: the corpus's in training, anny fitted to the
  pose at inference, :meth:`BaseResidual._depose_poses`). The last three are the pose's
  rotations without the two builds' difference in them (a belly, a garment on the identity),
  which turned the first: with the corpus's own neutral meshes in their place the base would
  be at 10.5 mm centred instead of 23.2, and the de-posed pose gets part of the way there
  (``bench/bench_base.py``), the de-poser's further.
- **a global placement head.** Every layer of the paper's generator is per vertex and
  the decoder's instance normalisations remove per-mesh means, so nothing in it can move
  the whole body by an amount that depends on the pair. Yet where a body stands follows
  from both builds (a taller body's centroid is higher on the same floor, a backpack
  moves it back). The translation has two parts: an MLP on the mean encoder features and
  the identity's mean point features, and an *anchor*: the mean of ``pose - base`` over
  vertices weighted by a softmax of per-vertex logits, less its plain mean, gated per
  axis. The anchor lets the network say which vertices should coincide in the pose and
  in the output: the motion moves every body's root joint alike, and a joint sits inside
  the ring of vertices around it, whatever the build. The subtraction, not a closed
  gate (it starts at 1), makes the anchor start at zero, so its logits learn from the
  first step; with zero logits and heads the untrained model answers the base.

Two more steps run on whole meshes only, at inference (training sees vertex subsets):
:meth:`BaseResidual.depose` turns an identity given in a pose of its own into the
neutral pose first, and :meth:`BaseResidual.smooth_correction` diffuses the network's
correction over the surface before it is added.

The means make the model independent of vertex count and order (training runs on
vertex subsets); the base needs the faces, so :meth:`BaseResidual.with_base` is called
by :func:`sst_core.transfer.deform_world` and :func:`sst_core.batches.make_batch`, on
whole meshes in their canonical frames, before any subset is cut.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn

from sst_core.depose import Deposing
from sst_core.geometry import vertex_normals
from sst_core.model import Generator, ModelConfig
from sst_core.rotation_transfer import RotationTransfer

CODE = 128  # width of the identity's pooled code and of the placement MLP
BASE_ROTATIONS = ("identity", "pose", "learnt", "fitted")  # where the base reads its rotations
BASE_CHANNELS = 21  # per vertex: pose xyz + normal, base xyz + normal, 1-ring rotation
# per length of ModelConfig.context: the 1-ring rotation (9) and pose - base (3), averaged
CONTEXT_CHANNELS = 12
# the correction of a whole mesh is diffused over this length before it is added
# (:meth:`BaseResidual.smooth_correction`); 40 steps on anny's 12,272-vertex topology
SMOOTHING_LENGTH_M = 0.07


@dataclasses.dataclass
class ResidualStyle:
    """What a :class:`BaseResidual` keeps of an identity (computed once per sequence).

    Attributes
    ----------
    modulations : list
        The AdaIN modulations, as :meth:`sst_core.model.Generator.style`.
    code : torch.Tensor
        The identity's mean point features, ``(B, CODE)``.
    """

    modulations: list
    code: torch.Tensor


class _Diffuse(torch.autograd.Function):
    """``steps`` times ``x <- (x + W x) / 2`` with a scipy sparse ``W (V, V)`` on ``x (V, C)``.

    SciPy's sparse products are several times faster than torch's on the CPU; the
    backward pass applies the transposed steps.
    """

    @staticmethod
    def forward(ctx, x, operator, steps):
        ctx.operator, ctx.steps = operator, steps
        return _diffuse(x, operator, steps)

    @staticmethod
    def backward(ctx, grad):
        return _diffuse(grad, ctx.operator.T.tocsr(), ctx.steps), None, None


def _diffuse(x: torch.Tensor, operator, steps: int) -> torch.Tensor:
    if steps == 0:
        return x.clone()
    y = x.detach().cpu().double().numpy()
    for _ in range(steps):
        y = 0.5 * (y + operator @ y)
    return torch.as_tensor(y, dtype=x.dtype).to(x.device)


def input_channels(config: ModelConfig) -> int:
    """Channels per vertex a :class:`BaseResidual` of ``config`` reads (``with_base``)."""
    return BASE_CHANNELS + CONTEXT_CHANNELS * len(config.context) + int(config.foreign_channel)


def context_problem(lengths) -> str | None:
    """Why ``lengths`` cannot be a ``ModelConfig.context`` (not positive, ascending), or None."""
    lengths = tuple(lengths)
    if any(v <= 0 for v in lengths) or any(b <= a for a, b in zip(lengths, lengths[1:])):
        return f"lengths must be positive, ascending; got {lengths}"
    return None


def _mean_edge(mesh: torch.Tensor, transfer: RotationTransfer) -> float:
    """Mean edge length of ``mesh (..., V, 3)`` (every mesh of a batch together)."""
    src, dst = torch.as_tensor(transfer.src), torch.as_tensor(transfer.dst)
    mesh = mesh.detach().cpu()
    return float((mesh[..., src, :] - mesh[..., dst, :]).norm(dim=-1).mean())


def _diffusion_steps(length: float, edge: float) -> int:
    """Half-steps to the 1-ring mean that spread a value over about ``length`` metres."""
    return int(round((length / max(edge, 1e-9)) ** 2))


class BaseResidual(Deposing, Generator):
    """The paper's generator, correcting a rotation-transfer base (module docstring).

    Parameters
    ----------
    config : ModelConfig
        Widths; ``normals`` must be set (the base is read with its normals).
    """

    reads_base = True  # inputs carry the base: see with_base

    def __init__(self, config: ModelConfig):
        if not config.normals:
            raise ValueError("BaseResidual reads normals: use a config with normals=True")
        if config.base_rotations not in BASE_ROTATIONS:
            raise ValueError(
                f"base_rotations must be one of {', '.join(BASE_ROTATIONS)}, "
                f"got {config.base_rotations!r}"
            )
        super().__init__(config)
        c = config.in_channels
        if problem := context_problem(config.context):
            raise ValueError(f"context {problem}")
        self.encoder[0] = nn.Conv1d(input_channels(config), config.encoder[0], 1)
        self.identity_points = nn.Sequential(
            nn.Conv1d(c, CODE // 2, 1), nn.ReLU(), nn.Conv1d(CODE // 2, CODE, 1), nn.ReLU()
        )
        self.placement = nn.Sequential(
            nn.Linear(config.encoder[-1] + CODE, CODE), nn.ReLU(), nn.Linear(CODE, 3)
        )
        nn.init.zeros_(self.placement[-1].weight)  # starts at the base's placement
        nn.init.zeros_(self.placement[-1].bias)
        self.anchor = nn.Conv1d(config.decoder[-1], 1, 1)  # per-vertex anchor logit
        nn.init.zeros_(self.anchor.weight)
        nn.init.zeros_(self.anchor.bias)
        self.anchor_gate = nn.Parameter(torch.ones(3))  # per axis
        self._transfers: dict = {}
        self._init_deposing()
        # (faces digest, (V, 3) vertices): the reference body in the neutral pose for
        # :meth:`depose`, set from the checkpoint by sst_core.checkpoint.load_checkpoint
        self.reference: tuple | None = None
        # a BaseResidual trained to de-pose (sst-train --task depose), set by
        # attach_deposer; None: depose uses the rotation transfer alone
        self.deposer: BaseResidual | None = None
        # run the mirror images too and average (sst_core.transfer.prepare_identity);
        # set from the checkpoint by sst_core.checkpoint.load_checkpoint
        self.mirror_average = False
        # at inference, de-pose a posed identity of anny's 12,272-vertex topology by
        # fitting anny to it (sst_core.fitting, sst_core.transfer.prepare_identity);
        # and, with base_rotations "fitted", each pose of the base (_depose_poses);
        # False: the learnt de-poser, milliseconds against seconds. Training never fits
        # (docs/training/README.md, *Fitting anny*)
        self.fit_anny = True

    def attach_deposer(self, deposer: "BaseResidual | None") -> None:
        """Use ``deposer`` in :meth:`depose` (None: the rotation transfer alone).

        It is held as a plain attribute, not a submodule: it is another model, frozen,
        so its weights are neither this model's parameters (an optimiser never sees
        them) nor in its ``state_dict``. It stays on the device it was built on.
        """
        if deposer is not None:
            deposer.requires_grad_(False).eval()
        object.__setattr__(self, "deposer", deposer)

    # -- the base -----------------------------------------------------------------------
    def transfer_for(self, faces: torch.Tensor, n_vertices: int) -> RotationTransfer:
        """The factorised :class:`RotationTransfer` of one topology (cached: 8 at most)."""
        array = faces.detach().cpu().numpy().astype(np.int64)
        key = (n_vertices, array.shape, array.tobytes())
        if key not in self._transfers:
            if len(self._transfers) >= 8:
                self._transfers.pop(next(iter(self._transfers)))
            self._transfers[key] = RotationTransfer(array, n_vertices)
        return self._transfers[key]

    @torch.no_grad()
    def with_base(
        self, pose: torch.Tensor, identity: torch.Tensor, faces, rest=None, learnt=None,
        bones=None,
    ) -> torch.Tensor:  # fmt: skip
        """Append the base to canonical pose inputs.

        Parameters
        ----------
        pose : torch.Tensor
            Pose inputs in the pose's canonical frame, ``(B, V, 6)``.
        identity : torch.Tensor
            The canonical identity's coordinates, ``(B, V, 3)`` or ``(1, V, 3)``.
        faces : torch.Tensor
            ``(F, 3)`` int64.
        rest : array-like, optional
            The posed bodies' own meshes in the neutral pose, each in its canonical frame,
            ``(B, V, 3)``: what the base reads its rotations from, in place of
            :meth:`deposed_pose`'s (training a ``"fitted"`` model reads the corpus's).
        learnt : callable, optional
            The :attr:`deposer` network, run (:meth:`depose`'s ``learnt``), where
            :meth:`deposed_pose` needs it.
        bones : np.ndarray, optional
            ``(V, J)`` skinning weights (a foreign template's, :func:`sst_core.foreign.
            template_bones`): where the rotations come from the identity, they are fitted
            per bone (:func:`sst_core.rotation_transfer.bone_rotations`).

        Returns
        -------
        torch.Tensor
            ``(B, V, input_channels(config))``: pose xyz, pose normal, base xyz, base
            normal, the row-major rotation from the identity's 1-ring to the pose's, the
            :meth:`context` at each of ``config.context``'s lengths and, with
            ``config.foreign_channel``, 1 where the rotations came from the identity (no
            neutral mesh of the pose: ``rest`` not given and none de-posed), else 0.
        """
        faces = torch.as_tensor(faces, dtype=torch.int64, device=pose.device)
        transfer = self.transfer_for(faces, pose.shape[1])
        ident = identity.detach().cpu().double().numpy()
        posed = pose[..., :3].cpu().double().numpy()  # (B, V, 3)
        if rest is not None:
            rest = (
                rest.detach().cpu().double().numpy()
                if torch.is_tensor(rest)
                else np.asarray(rest, dtype=np.float64)
            )
        elif self.config.base_rotations != "identity":
            rest = self.deposed_pose(posed, faces, learnt)
        bones = bones if rest is None else None  # a neutral mesh of the pose needs no bones
        stretch = self.config.base_stretch and rest is not None
        base, rot = transfer(ident, posed, rotations=True, rest=rest, bones=bones, stretch=stretch)
        base = torch.as_tensor(base, dtype=pose.dtype, device=pose.device)
        rot = torch.as_tensor(rot, dtype=pose.dtype, device=pose.device).flatten(2)  # (B, V, 9)
        inputs = torch.cat([pose, base, vertex_normals(base, faces), rot], dim=-1)
        if self.config.context:
            inputs = torch.cat([inputs, self.context(inputs, transfer)], dim=-1)
        if self.config.foreign_channel:
            flag = inputs.new_full((*inputs.shape[:-1], 1), float(rest is None))
            inputs = torch.cat([inputs, flag], dim=-1)
        return inputs

    def context(self, inputs: torch.Tensor, transfer: RotationTransfer) -> torch.Tensor:
        """What each vertex's neighbourhood does, ``(B, V, CONTEXT_CHANNELS * len(context))``.

        The network reads every vertex on its own (training sees random vertex subsets),
        so near a joint a vertex knows its own rotation but not how fast the rotations
        change around it. This gives it that: its 1-ring rotation and its gap from the
        pose to the base (``pose - base``), each diffused along the surface over every
        length of ``config.context`` (the steps of :meth:`smooth_correction`, counted from
        each mesh's own mean edge, so a length means the same on any topology and a
        mesh gets the same answer alone as in a batch). Computed on whole meshes, before
        any subset is cut; in the canonical frame, so it moves and turns with the pose.
        """
        c = self.config.in_channels
        gap = inputs[..., :3] - inputs[..., c : c + 3]
        values = torch.cat([inputs[..., 2 * c : 2 * c + 9], gap], dim=-1)  # (B, V, 12)
        values = values.detach().cpu().float().numpy().transpose(1, 0, 2).copy()  # (V, B, 12)
        n, b, k = values.shape
        edges = [_mean_edge(mesh, transfer) for mesh in inputs[..., c : c + 3]]
        steps = np.array([[_diffusion_steps(d, e) for e in edges] for d in self.config.context])
        operator = transfer.neighbour_mean32
        walked, out = np.zeros(b, dtype=int), []
        for target in steps:  # (B,): every mesh walks its own number of steps
            while (walked < target).any():
                items = np.nonzero(walked < target)[0]
                if len(items) == b:  # the common case: no copy
                    flat = values.reshape(n, -1)
                    flat += operator @ flat
                    flat *= 0.5
                else:
                    part = values[:, items].reshape(n, -1)
                    values[:, items] = (0.5 * (part + operator @ part)).reshape(n, len(items), k)
                walked[items] += 1
            out.append(values.copy())
        out = np.concatenate(out, axis=2).transpose(1, 0, 2)  # (B, V, 12 * lengths)
        return torch.as_tensor(out, dtype=inputs.dtype, device=inputs.device)

    def smooth_correction(self, out: torch.Tensor, inputs: torch.Tensor, faces) -> torch.Tensor:
        """The output of whole meshes with its correction ``out - base`` diffused.

        The network answers each vertex on its own (training sees vertex subsets), so
        its correction carries vertex-to-vertex noise: faint seams and lumps on a
        smooth body. Diffusing it over :data:`SMOOTHING_LENGTH_M` along the surface
        (each step moves every vertex's correction halfway to its 1-ring's mean) keeps
        the base's own detail and the correction's global shift: a constant is kept
        exactly. The number of steps follows from each base's own mean edge length, so
        the length is the same on any topology and a mesh gets the same answer alone as
        in a batch. Differentiable in ``out``.

        Parameters
        ----------
        out : torch.Tensor
            :meth:`deform`'s output, ``(B, V, 3)``.
        inputs : torch.Tensor
            The inputs it was computed from (:meth:`with_base`), ``(B, V, 21)``.
        faces : torch.Tensor
            ``(F, 3)`` int64.
        """
        c = self.config.in_channels
        base = inputs[..., c : c + 3]
        faces = torch.as_tensor(faces, dtype=torch.int64, device=out.device)
        transfer = self.transfer_for(faces, out.shape[1])
        steps = [_diffusion_steps(SMOOTHING_LENGTH_M, _mean_edge(mesh, transfer)) for mesh in base]
        n, gap = out.shape[1], out - base
        smoothed = [None] * len(steps)
        for count in sorted(set(steps)):  # the meshes of one count of steps together
            items = [b for b, k in enumerate(steps) if k == count]
            x = gap[items].transpose(0, 1).reshape(n, 3 * len(items))  # (V, 3B')
            x = _Diffuse.apply(x, transfer.neighbour_mean, count)
            for b, mesh in zip(items, x.reshape(n, len(items), 3).transpose(0, 1)):
                smoothed[b] = mesh
        return base + torch.stack(smoothed)

    # -- the network --------------------------------------------------------------------
    def style(self, identity: torch.Tensor) -> ResidualStyle:
        """Modulations and pooled code of a canonical identity ``(B, V, C_in)``."""
        code = self.identity_points(identity.transpose(1, 2)).mean(dim=2)  # (B, CODE)
        return ResidualStyle(super().style(identity), code)

    def deform(self, inputs: torch.Tensor, style: ResidualStyle) -> torch.Tensor:
        """``inputs (B, V, input_channels)`` (:meth:`with_base`) -> the output ``(B, V, 3)``."""
        c = self.config.in_channels
        base = inputs[..., c : c + 3]
        rotation = inputs[..., 2 * c : 2 * c + 9].unflatten(-1, (3, 3))  # (B, V, 3, 3)
        features = self.features(inputs)  # (B, C, V)
        x = self.decode(features, style.modulations)  # (B, C', V)
        local = self.config.output_scale * torch.tanh(self.head(x)).transpose(1, 2)
        offsets = (rotation @ local[..., None])[..., 0]  # (B, V, 3), turned with the 1-ring
        # where the pose and the base should coincide: a learnt weighting of the vertices
        # (relative to equal weights, so that it is zero while the logits are)
        weights = torch.softmax(self.anchor(x)[:, 0], dim=1)  # (B, V)
        gap = inputs[..., :3] - base  # (B, V, 3)
        align = (weights[..., None] * gap).sum(dim=1) - gap.mean(dim=1)  # (B, 3)
        code = style.code.expand(inputs.shape[0], -1)
        shift = self.placement(torch.cat([features.mean(dim=2), code], dim=1))  # (B, 3)
        return base + offsets + (shift + self.anchor_gate * align)[:, None, :]

    def forward(self, pose: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """``pose (B, V, 21)`` with its base and ``identity (B, V, 6)`` -> ``(B, V, 3)``."""
        return self.deform(pose, self.style(identity))
