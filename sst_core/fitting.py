"""De-posing a mesh of one of anny's topologies by fitting anny to it.

An identity given in a pose of its own has to be read in the neutral pose. The learnt
de-poser (``sst-train --task depose``) leaves the corpus's posed identities about 10 mm
from their true neutral meshes. For a mesh of anny's own topology the body model itself
can do better: fit anny's build and pose to the mesh, then undo the fitted skinning.

1. **The build, with no pose.** A vertex that anny skins to one bone alone (weight over
   :data:`RIGID_WEIGHT`) moves rigidly with that bone, so each such region of the posed
   mesh is the same region of the rest shape, moved rigidly. The phenotype is fitted to
   those regions (:data:`RIGID_REGION_MIN` vertices or more), each aligned to its rest
   counterpart by a rigid fit of its own, from several starting builds (the fit has local
   minima). No pose enters this step, so pose and build cannot trade against each other.
2. **The pose.** Each bone's rotation from rest, in world axes, and the root's position
   are fitted to the whole mesh with the phenotype of step 1, starting from each bone's
   rigid fit (anny's ``world-orient`` parameterisation: a bone's head follows its parent,
   so the skeleton stays joined), the phenotype with them, by Levenberg-Marquardt
   (:func:`_pose_fit`, to its minimum: an undressed anny body comes back within a
   micrometre). The error is robust (Cauchy, :data:`ROBUST_SCALE_M`) from the start, so
   that garments and local changes, which anny's parameters do not hold, pull the pose
   less: a squared-error stage first (as the L-BFGS fit before it ran) let them pull it,
   and the network's error on the corpus's dressed bodies grew by 0.2 to 0.4 mm.
3. **The neutral mesh.** Each vertex's blended skinning transform is inverted and applied
   to the *given* vertices, which gives the mesh's rest shape with everything the fit does
   not model (garments, local changes, noise) still in it; that shape is then posed in
   the neutral pose, feet on the floor, as the corpus poses every body.

On the corpus's posed unseen identities (no garments) the result is within a millimetre
of the true neutral mesh; on posed training bodies it is 0.5 to 0.8 mm without garments
and a few millimetres with them (``docs/training/README.md``). The fit does not depend on
where the mesh stands or which way it faces. It takes seconds per mesh: a posed identity
is fitted once per sequence, and a model whose base reads fitted poses (``base_rotations``
``"fitted"``) fits every frame, each starting from the fit of the one before (``start``).
Only anny's 12,272-vertex topology has enough rigid regions for step 1 (:func:`can_fit`).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import threading

import numpy as np
import roma
import torch

from sst_core.body import PHENOTYPE_KEYS, RestShape, get_body

RIGID_WEIGHT = 0.99
RIGID_REGION_MIN = 20
# a topology with fewer rigid regions than this leaves the build unknown (anny's 1,229 and
# 615-vertex topologies have 3 and 1): it is not fitted (:func:`can_fit`)
REGIONS_NEEDED = 8
ROBUST_SCALE_M = 0.01
# step 1 starts from the middle of the phenotype space and from this many fixed random
# builds, BUILD_PROBE Levenberg-Marquardt steps each, then goes on from the BUILD_KEPT best
# of them and keeps the best it ends at (_fit_phenotype)
BUILD_STARTS, BUILD_PROBE, BUILD_KEPT, BUILD_SEED = 8, 10, 2, 20261221
FIT_EVERY = 3  # the pose is fitted on every third vertex; the inversion uses all of them
FITS_KEPT = 16  # fit_anny_kept keeps this many fits, found again by the mesh's bytes
# the fit's Levenberg-Marquardt (_levenberg_marquardt): its first damping (times the normal
# equations' diagonal), the factor a refused step grows it by and an accepted one shrinks it
# by, the damping it gives up at, and the relative decrease of the error it stops under;
# step 2 takes at most POSE_STEPS steps (an undressed anny body takes about 6)
LM_DAMPING, LM_GROW, LM_MAX_DAMPING, LM_TOLERANCE = 1e-4, 10.0, 1e4, 1e-3
POSE_STEPS = 12


@dataclasses.dataclass
class AnnyFit:
    """anny fitted to a posed mesh.

    Attributes
    ----------
    phenotype : dict
        The fitted build, :data:`sst_core.body.PHENOTYPE_KEYS` to values in [0, 1].
    rms_m : float
        RMS distance from the fitted anny body to the given mesh, metres.
    neutral : np.ndarray
        The given mesh in the neutral pose, feet on ``z = 0``, in anny's frame,
        ``(V, 3)`` float32.
    """

    phenotype: dict
    rms_m: float
    neutral: np.ndarray
    parameters: tuple = ()  # (phenotype (1, 6), rotvecs (1, J, 3), root (1, 3)): a start


@dataclasses.dataclass(frozen=True)
class _PhenotypeTables:
    """What :meth:`_Rig.coefficients` reads of anny's phenotype model, cut once.

    ``F`` interpolated phenotypes the fit sets, ``N`` anchors at most, ``S`` variations
    of anny's, ``K`` phenotype blend shapes.
    """

    columns: torch.Tensor  # (F,): where each is in the phenotype vector
    anchors: torch.Tensor  # (F, N): its anchors, padded with the last
    counts: torch.Tensor  # (F, 1): how many
    lows: torch.Tensor  # (F, 1): the first anchor
    highs: torch.Tensor  # (F, 1): the last
    pick: torch.Tensor  # (S - C,): the varying weights among the (F, N) grid, flattened
    order: torch.Tensor  # (S,): varying then constant weights -> anny's variations' order
    constant: torch.Tensor  # (1, C): the weights of the phenotypes the fit does not set
    factors: torch.Tensor  # (K, M): each blend shape's variations; S is a factor of 1


class _Rig:
    """anny's skinning of one topology, as differentiable torch pieces."""

    def __init__(self, topology: str):
        self.body = get_body(topology)
        model = self.body.model
        self.model = model
        self.weights = model.vertex_bone_weights.float()  # (V, K)
        self.indices = model.vertex_bone_indices.long()  # (V, K)
        self.n_bones = self.body.n_bones
        parents = [0] + [int(p) for p in model.bone_parents[1:]]
        self.parents = torch.tensor(parents)
        # path[c, e] = 1 where bone e (not the root) is on the chain from the root to c, c
        # included: a posed head is the root's plus the turned rest offsets along its chain
        path = torch.zeros(self.n_bones, self.n_bones)
        for c in range(1, self.n_bones):
            e = c
            while e:
                path[c, e] = 1.0
                e = parents[e]
        self.path = path
        self.n_local = len(model.local_change_labels)
        # the phenotype's coefficients come first, then the local changes' (two each)
        self.n_phenotype = model.blendshapes.shape[0] - 2 * self.n_local
        top, arg = self.weights.max(dim=1)
        bone = self.indices.gather(1, arg[:, None])[:, 0]
        regions = []
        for b in range(self.n_bones):
            rows = torch.nonzero((top > RIGID_WEIGHT) & (bone == b))[:, 0]
            if len(rows) >= RIGID_REGION_MIN:
                regions.append(rows)
        self.regions = regions
        self.rigid = torch.cat(regions)  # (R,)
        self.region_labels = torch.cat(
            [torch.full((len(rows),), k) for k, rows in enumerate(regions)]
        )  # (R,): which region each of rigid's vertices is in
        dense = torch.zeros(len(self.weights), self.n_bones)
        dense.scatter_add_(1, self.indices, self.weights)
        self.dense_weights = dense  # (V, J): a matrix product blends faster than a gather
        # each bone's vertices weighted by the square of their weight: its rigid fit
        self.bone_weights = dense**2  # (V, J)
        self._cut: dict = {}  # rows -> (template, blend shapes, skinning weights): see _rows
        self._tables: _PhenotypeTables | None = None  # what coefficients reads

    def coefficients(self, phenotype: torch.Tensor, local: bool = False) -> torch.Tensor:
        """Blend-shape coefficients of phenotypes ``(B, 6)``.

        The phenotype's alone, or all of them (no local change) with ``local``. The
        phenotype's are anny's ``phenotype_blendshape_weights`` (each blend shape the
        product of one interpolation weight per phenotype it varies, then projected),
        computed here from tables cut once (:meth:`_phenotype_tables`): a fit evaluates
        them hundreds of times, and anny's general code spends most of its time on small
        operations. The same values and gradients, to rounding (``tests/test_fitting.py``).
        """
        model = self.model
        if local:
            b = phenotype.shape[0]
            return model._get_phenotype_blendshape_coefficients(
                phenotype, torch.zeros(b, self.n_local), torch.zeros(b, 0)
            )
        if self._tables is None:
            self._tables = self._phenotype_tables()
        t = self._tables
        value = phenotype[:, t.columns].T  # (F, B): each interpolated phenotype's values
        value = torch.where(value < t.lows, t.lows, value)  # anny clamps to the anchors
        value = torch.where(value > t.highs, t.highs, value)
        index = torch.searchsorted(t.anchors, value.contiguous(), side="left")
        index = torch.minimum(index.clamp(min=1), t.counts - 1)  # (F, B)
        lower, upper = t.anchors.gather(1, index - 1), t.anchors.gather(1, index)
        alpha = (value - lower) / (upper - lower)
        weights = value.new_zeros(*value.shape, t.anchors.shape[1])
        weights = weights.scatter(2, (index - 1)[..., None], (1 - alpha)[..., None])
        weights = weights.scatter(2, index[..., None], alpha[..., None])  # (F, B, N)
        varying = weights.transpose(0, 1).reshape(len(phenotype), -1)[:, t.pick]
        every = torch.cat([varying, t.constant.expand(len(phenotype), -1)], dim=1)[:, t.order]
        every = torch.cat([every, every.new_ones(len(every), 1)], dim=1)  # a factor of 1
        out = every[:, t.factors].prod(dim=-1)  # (B, K): one factor per phenotype varied
        if model.phenotype_blendshape_projection is not None:
            out = out @ model.phenotype_blendshape_projection
        return out

    def _phenotype_tables(self) -> "_PhenotypeTables":
        """What :meth:`coefficients` reads, cut from anny's phenotype model once.

        The interpolated phenotypes the fit sets (the model's ``phenotype_labels``): their
        columns, anchors (padded with their last), anchor counts and ranges; where their
        weights go among anny's variations; the weights of the rest (the defaults, 0.5,
        and a third for each race), and for each blend shape the variations it is a
        product of (padded with the column of ones).
        """
        from anny.models.phenotype import PHENOTYPE_VARIATIONS, phenotype_blendshape_weights

        model = self.model
        labels = list(model.phenotype_labels)
        if model.extrapolate_phenotypes or any(k in labels for k in PHENOTYPE_VARIATIONS["race"]):
            raise ValueError("the fit's phenotype tables assume clamped phenotypes and no race")
        varied = [f for f in PHENOTYPE_VARIATIONS if f != "race" and f in labels]
        width = max(len(PHENOTYPE_VARIATIONS[f]) for f in varied)
        anchors = torch.stack([torch.cat([model.anchors[f], model.anchors[f][-1:].expand(
            width - len(model.anchors[f]))]) for f in varied])  # fmt: skip
        counts = torch.tensor([len(PHENOTYPE_VARIATIONS[f]) for f in varied])[:, None]
        lows = torch.stack([model.anchors[f][0] for f in varied])[:, None]
        highs = torch.stack([model.anchors[f][-1] for f in varied])[:, None]
        slots = [(f, i) for f, keys in PHENOTYPE_VARIATIONS.items() for i in range(len(keys))]
        pick = [varied.index(f) * width + i for f, i in slots if f in varied]
        fixed = [j for j, (f, _) in enumerate(slots) if f not in varied]
        moved = [j for j, (f, _) in enumerate(slots) if f in varied]
        # the constant weights: anny's own, at the default phenotype, for the rest
        default = torch.full((1, len(labels)), 0.5)
        mask = model.stacked_phenotype_blend_shapes_mask
        one_each = torch.eye(len(slots))  # each variation alone: its weight, read back
        stacked = phenotype_blendshape_weights(
            default, labels, model.anchors, one_each, extrapolate=False
        )  # (1, variations): the weights of the variations at the default phenotype
        constant = stacked[:, fixed]
        order = torch.argsort(torch.tensor(moved + fixed))
        factors = []
        for row in mask:
            found = torch.nonzero(row)[:, 0].tolist()
            factors.append(found + [len(slots)] * (mask.shape[1] - len(found)))
        factors = torch.tensor(factors)[:, : int(mask.sum(1).max())]
        columns = torch.tensor([labels.index(f) for f in varied])
        return _PhenotypeTables(columns, anchors, counts, lows, highs, torch.tensor(pick), order,
                                constant, factors)  # fmt: skip

    def rest(self, coefficients: torch.Tensor, rows=None, cut=None) -> tuple:
        """Rest vertices (of ``rows``) and bone heads, ``(B, R, 3)`` and ``(B, J, 3)``.

        ``coefficients`` are the phenotype's alone (:meth:`coefficients`); ``cut``: what
        :meth:`_rows` gives for ``rows``, given in its place (a fit cuts them once).
        """
        template, shapes, _ = self._rows(rows) if cut is None else cut
        b = coefficients.shape[0]
        vertices = template + (coefficients.to(shapes.dtype) @ shapes).reshape(b, -1, 3)
        heads = self.model.template_bone_heads[None] + torch.einsum(
            "cjd,bc->bjd", self.model.bone_heads_blendshapes[: self.n_phenotype], coefficients
        )
        return vertices.float(), heads.float()

    def _rows(self, rows) -> tuple:
        """The template ``(1, R, 3)``, blend shapes ``(C, 3R)`` and weights ``(R, J)`` of ``rows``.

        The phenotype's blend shapes and the dense skinning weights, cut once per set of
        rows (a fit evaluates the same rows hundreds of times).
        """
        key = None if rows is None else rows.numpy().tobytes()
        if key not in self._cut:
            template = self.model.template_vertices
            shapes = self.model.blendshapes[: self.n_phenotype]
            weights = self.dense_weights
            if rows is not None:
                template, shapes, weights = template[rows], shapes[:, rows], weights[rows]
            if len(self._cut) >= 4:
                self._cut.pop(next(iter(self._cut)))
            shapes = shapes.reshape(len(shapes), -1).contiguous()
            self._cut[key] = (template[None], shapes, weights.contiguous())
        return self._cut[key]

    def skin(self, coefficients, rotations, root, rows, cut=None) -> tuple:
        """Posed vertices of ``rows`` and their blended transforms ``[M | t]``, ``(B, R, 3, 4)``.

        ``rotations`` ``(B, J, 3, 3)``: each bone's rotation from rest in world axes;
        ``root`` ``(B, 3)``: the root's head. anny's ``world-orient`` forward kinematics
        (``anny.utils.kinematics.forward_kinematic``; the rest orientations are I): a
        bone turns by its own rotation about its head, and its head is where its parent
        takes it, ``q_c = q_p + D_p (h_c - h_p)``, so every posed head is the root's plus
        the turned rest offsets along its chain, one product with :attr:`path` instead of
        a loop over the chain's levels (the fits evaluate this hundreds of times).
        ``cut``: as :meth:`rest`'s.
        """
        cut = self._rows(rows) if cut is None else cut
        rest, heads = self.rest(coefficients, cut=cut)
        return self._pose(rest, heads, rotations, root, cut[2])

    def _pose(self, rest, heads, rotations, root, weights) -> tuple:
        """:meth:`skin` from rest vertices ``(B, R, 3)``, heads ``(B, J, 3)``, weights ``(R, J)``.

        Affine in ``rest``, ``heads`` and ``root`` together: given their derivatives (and
        a root of 0) it answers the posed vertices' (:meth:`build_tangents`).
        """
        b = rotations.shape[0]
        offsets = heads - heads[:, self.parents]  # (B, J, 3); the root's is 0
        turned = (rotations[:, self.parents] @ offsets[..., None])[..., 0]  # D_p (h_c - h_p)
        posed_heads = root[:, None] + self.path @ turned  # (B, J, 3)
        shifts = posed_heads - (rotations @ heads[..., None])[..., 0]  # T_c = [D_c | shift]
        transforms = torch.cat([rotations, shifts[..., None]], dim=-1)  # (B, J, 3, 4)
        blend = (weights @ transforms.reshape(b, self.n_bones, 12)).reshape(b, -1, 3, 4)
        # 3x3 by 3 per vertex: products and a sum run faster than a batched matmul
        posed = (blend[..., :3] * rest[..., None, :]).sum(-1) + blend[..., 3]
        return posed, blend

    def coefficient_jacobian(self, phenotype: torch.Tensor) -> torch.Tensor:
        """The phenotype's coefficients' derivatives by the phenotype ``(1, P)``: ``(P, C)``.

        By reverse mode: the transposed Jacobian's product with a probe, then one backward
        pass by the probe for each column (torch's forward mode would import its compiler
        the first time, 1.5 s).
        """
        with torch.enable_grad():
            value = phenotype.detach().requires_grad_(True)
            coefficients = self.coefficients(value)  # (1, C)
            probe = torch.zeros_like(coefficients, requires_grad=True)
            (pulled,) = torch.autograd.grad(coefficients, value, probe, create_graph=True)
            columns = [torch.autograd.grad(pulled[0, k], probe, retain_graph=True)[0][0]
                       for k in range(value.shape[1])]  # fmt: skip
        return torch.stack(columns).detach()

    def build_tangents(self, phenotype: torch.Tensor, rotations, cut) -> torch.Tensor:
        """The posed vertices' derivatives by the phenotype ``(1, P)``: ``(R, 3, P)``.

        :meth:`coefficient_jacobian` carried through the blend shapes and the skinning,
        which are linear in the coefficients.
        """
        by_value = self.coefficient_jacobian(phenotype)  # (P, C)
        _, shapes, weights = cut
        rest = (by_value.to(shapes.dtype) @ shapes).reshape(len(by_value), -1, 3).float()
        shifts = self.model.bone_heads_blendshapes[: self.n_phenotype]  # (C, J, 3)
        heads = torch.einsum("cjd,pc->pjd", shifts, by_value.to(shifts.dtype)).float()
        turned = rotations.expand(len(by_value), -1, -1, -1)
        posed, _ = self._pose(rest, heads, turned, rest.new_zeros(len(by_value), 3), weights)
        return posed.permute(1, 2, 0)  # (R, 3, P)

    def lever_arms(self, coefficients, rotations, root, cut) -> tuple:
        """Posed vertices ``(R, 3)``, their lever arms ``(R, J, 3)`` and weights' sums ``(R,)``.

        One body (``B`` = 1), the rows of ``cut`` (:meth:`_rows`). Bone ``k``'s rotation
        turned by a small rotation ``t`` in world axes moves vertex ``v`` by ``t x a_vk``:
        its own part of the vertex, ``w_vk D_k (x_v - h_k)``, and the heads of its
        children ``c`` carried with it, ``D_k (h_c - h_k)``, each weighted by the vertex's
        weights on the child's subtree (the other bones keep their world rotations, so
        the subtree moves rigidly with the child's head). The root's position moves every
        vertex by the sum of its weights. :func:`_pose_fit` builds its Jacobian from these.
        """
        rest, heads = self.rest(coefficients, cut=cut)
        vertices = self._pose(rest, heads, rotations, root, cut[2])[0][0]
        offsets = heads - heads[:, self.parents]  # (1, J, 3)
        turned = (rotations[:, self.parents] @ offsets[..., None])[0, ..., 0]  # (J, 3)
        weights = cut[2]  # (R, J)
        own = torch.einsum("kij,rkj->rki", rotations[0], rest[0][:, None] - heads[0][None])
        arms = weights[..., None] * own  # (R, J, 3)
        subtree = weights @ self.path  # (R, J): each vertex's weight on each subtree
        carried = subtree[:, 1:, None] * turned[None, 1:]  # child c's head, turned by its parent
        arms = arms.index_add(1, self.parents[1:], carried)
        return vertices, arms, weights.sum(-1)


@functools.lru_cache(maxsize=3)
def _rig(topology: str) -> _Rig:
    return _Rig(topology)


def can_fit(topology: str) -> bool:
    """Whether anny's ``topology`` has the rigid regions step 1 needs (its 12,272-vertex one)."""
    return len(_rig(topology).regions) >= REGIONS_NEEDED


def lbfgs(
    params,
    loss_fn,
    iterations: int,
    history_size: int = 30,
    tolerance_grad: float = 1e-12,
    tolerance_change: float = 1e-16,
) -> None:
    """Minimise ``loss_fn()`` over ``params`` by L-BFGS (strong Wolfe line search), in place.

    The defaults run the full ``iterations``; :mod:`sst_core.register_fit` (the one user
    since the fit of anny went to Levenberg-Marquardt) passes torch's own tolerances and a
    shorter history.
    """
    optimiser = torch.optim.LBFGS(
        params,
        lr=1.0,
        max_iter=iterations,
        history_size=history_size,
        line_search_fn="strong_wolfe",
        tolerance_grad=tolerance_grad,
        tolerance_change=tolerance_change,
    )

    def closure():
        optimiser.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    optimiser.step(closure)


def _centred(points: torch.Tensor, labels: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """``points (R, 3)`` less the mean of each one's region (``labels (R,)``, ``counts (K, 1)``)."""
    means = points.new_zeros(len(counts), 3).index_add(0, labels, points) / counts
    # index_select, not means[labels]: its gradient adds in a fixed order (indexing's
    # accumulates across threads, and the fit would differ from run to run)
    return points - means.index_select(0, labels)


def region_error(rest: torch.Tensor, posed: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean squared distance, mm^2, of rigid regions from their best rigid fits.

    ``rest`` and ``posed`` ``(R, 3)``: the same vertices, ``labels (R,)`` the region of
    each (0 to K - 1). Each region of ``rest`` is centred, turned by the rotation that
    best maps it onto the centred region of ``posed`` (its cross-covariance's special
    Procrustes, every region in one batched call) and compared; step 1 of the fit
    (:func:`_fit_phenotype`) minimises this over the build.
    """
    counts = torch.bincount(labels).to(rest.dtype)[:, None]  # (K, 1)
    part, target = _centred(rest, labels, counts), _centred(posed, labels, counts)
    residual, _ = _region_residual(part, target, labels, len(counts))
    return residual.pow(2).sum() / len(rest) * 1e6


def _region_residual(part, target, labels, regions: int) -> tuple:
    """Centred regions ``part`` turned onto ``target`` ``(R, 3)``, less it, and the turns.

    Each region's rotation is its cross-covariance's special Procrustes (every region in
    one batched call); ``(residual (R, 3), rotations (R, 3, 3))``.
    """
    covariance = part.new_zeros(regions, 3, 3).index_add(
        0, labels, target[:, :, None] * part[:, None, :]
    )  # (K, 3, 3)
    rotations = roma.special_procrustes(covariance).index_select(0, labels)  # (R, 3, 3)
    return (rotations @ part[:, :, None])[..., 0] - target, rotations


def _fit_phenotype(rig: _Rig, mesh: torch.Tensor, steps: int) -> torch.Tensor:
    """Step 1: the phenotype ``(1, 6)`` from the rigid regions alone.

    Levenberg-Marquardt (:func:`_levenberg_marquardt`) on :func:`region_error`, each
    step's Jacobian with every region's rotation held (at the best rotation the error's
    derivative by the build is the same with the rotation held or not). The region fit has
    local minima away from the middle of anny's phenotype space (an old, short, heavy body
    came back at muscle 0.69 against 0.05, its regions 1.5 mm^2 off against 0.0005 at its
    true build), so it starts from the middle and from :data:`BUILD_STARTS` fixed random
    builds, runs :data:`BUILD_PROBE` steps from each, goes on from the :data:`BUILD_KEPT`
    best for up to ``steps`` and keeps the best it ends at.
    """
    cut = rig._rows(rig.rigid)
    labels = rig.region_labels
    counts = torch.bincount(labels).float()[:, None]  # (K, 1)
    target = _centred(mesh[rig.rigid], labels, counts)

    def error(value):
        rest, _ = rig.rest(rig.coefficients(value), cut=cut)
        part = _centred(rest[0], labels, counts)
        residual, rotations = _region_residual(part, target, labels, len(counts))
        return float(residual.double().pow(2).sum()), (residual, rotations)

    def linearise(value, kept):
        residual, rotations = kept
        _, shapes, _ = cut
        by_value = rig.coefficient_jacobian(value)  # (P, C)
        moved = (by_value.to(shapes.dtype) @ shapes).reshape(len(by_value), -1, 3).float()
        moved = torch.stack([_centred(m, labels, counts) for m in moved], -1)  # (R, 3, P)
        jacobian = (rotations @ moved).reshape(-1, len(by_value))  # (3R, P)
        return (jacobian.T @ jacobian).double(), (jacobian.T @ residual.reshape(-1)).double()

    def apply(value, step):
        return (value + step[None]).clamp(0, 1)

    generator = torch.Generator().manual_seed(BUILD_SEED)  # the same starts for every mesh
    starts = [torch.full((1, len(PHENOTYPE_KEYS)), 0.5)]
    starts += [torch.rand(1, len(PHENOTYPE_KEYS), generator=generator) for _ in range(BUILD_STARTS)]
    with torch.no_grad():
        probed = [(*_levenberg_marquardt(start, error, linearise, apply, BUILD_PROBE)[::-1], k)
                  for k, start in enumerate(starts)]  # fmt: skip
        kept = sorted(probed, key=lambda item: (item[0], item[2]))[:BUILD_KEPT]
        finished = [(*_levenberg_marquardt(value, error, linearise, apply, steps)[::-1], k)
                    for _, value, k in kept]  # fmt: skip
    return min(finished, key=lambda item: (item[0], item[2]))[1]


def _initial_pose(rig: _Rig, mesh: torch.Tensor, coefficients: torch.Tensor) -> tuple:
    """Each bone's rigid fit from the rest shape to the mesh, and the root that centres it."""
    every = torch.arange(len(mesh))
    rest, heads = rig.rest(coefficients)
    rotations = []
    for b in range(rig.n_bones):
        weight = rig.bone_weights[:, b]
        if float(weight.sum()) < 1e-6:  # a bone that skins nothing turns with its parent
            rotations.append(rotations[rig.model.bone_parents[b]] if b else torch.eye(3))
            continue
        rotations.append(roma.rigid_points_registration(rest[0], mesh, weights=weight)[0])
    rotations = torch.stack(rotations)[None]  # (1, J, 3, 3)
    root = heads[:, 0].clone()
    posed, _ = rig.skin(coefficients, rotations, root, every)
    root = root + (mesh - posed[0]).mean(0)
    return roma.rotmat_to_rotvec(rotations), root


def _levenberg_marquardt(state, error, linearise, apply, steps: int) -> tuple:
    """Minimise ``error(state) -> (value, kept)`` from ``state``; ``(state, value)``.

    ``linearise(state, kept) -> (normal, gradient)``: the Gauss-Newton normal equations
    at ``state`` in float64 (``kept``: what ``error`` worked out there), ``apply(state,
    step)``: the state moved by the solution. A step that does not lower the error is
    solved again with :data:`LM_GROW` times the damping (of the normal equations'
    diagonal). It stops after ``steps`` steps, where a step lowers the error by less than
    :data:`LM_TOLERANCE` of it, or where no damping up to :data:`LM_MAX_DAMPING` lowers it:
    near the minimum, not after a count of iterations, so that two meshes a rounding
    error apart end about a rounding error apart.
    """
    now, kept = error(state)
    damping = LM_DAMPING
    for _ in range(steps):
        normal, gradient = linearise(state, kept)
        diagonal = torch.diagonal(normal)
        diagonal = diagonal.clamp(min=1e-9 * float(diagonal.max()))
        while damping <= LM_MAX_DAMPING:
            step = torch.linalg.solve(normal + torch.diag(damping * diagonal), -gradient)
            moved = apply(state, step.float())
            after, moved_kept = error(moved)
            if after < now:
                break
            damping *= LM_GROW
        else:
            break  # no damping lowers the error: at the minimum
        state, lowered, now, kept = moved, now - after, after, moved_kept
        damping = max(damping / LM_GROW, LM_DAMPING)
        if lowered < LM_TOLERANCE * now:
            break
    return state, now


def _pose_fit(rig: _Rig, target: torch.Tensor, rows: torch.Tensor, start, steps: int) -> tuple:
    """Step 2: ``(phenotype, rotvecs, root)`` from ``start`` fitted to ``target (R, 3)``.

    Levenberg-Marquardt (:func:`_levenberg_marquardt`) on every parameter at once: each
    bone's rotation turned by a small rotation in world axes (:meth:`_Rig.lever_arms`
    gives its Jacobian), the root moved, the phenotype changed
    (:meth:`_Rig.build_tangents`), on the Cauchy error of :data:`ROBUST_SCALE_M` (each
    vertex weighted by its derivative, iteratively reweighted). Fitted to its minimum, two
    meshes a rounding error apart end about a rounding error apart (L-BFGS's 600
    iterations left them 0.1 mm apart).
    """
    cut = rig._rows(rows)
    phenotype, rotvecs, root = (p.detach().float() for p in start)
    n_phenotype, n_bones = phenotype.shape[1], rig.n_bones

    def error(state):
        phenotype, rotations, root = state
        vertices = rig.skin(rig.coefficients(phenotype), rotations, root, None, cut)[0][0]
        squared = (vertices - target).double().pow(2).sum(-1)  # (R,) m^2
        return float(torch.log1p(squared / ROBUST_SCALE_M**2).sum()), squared

    def linearise(state, squared):
        phenotype, rotations, root = state
        coefficients = rig.coefficients(phenotype)
        vertices, arms, carried = rig.lever_arms(coefficients, rotations, root, cut)
        by_build = rig.build_tangents(phenotype, rotations, cut)  # (R, 3, P)
        ax, ay, az = arms.unbind(-1)  # (R, J): d vertex = turn x arm = -[arm]x turn
        zero = torch.zeros_like(ax)
        by_turn = torch.stack([zero, az, -ay, -az, zero, ax, ay, -ax, zero], -1)
        by_turn = by_turn.reshape(-1, n_bones, 3, 3).transpose(1, 2)  # (R, 3, J, 3)
        by_root = torch.diag_embed(carried[:, None].expand(-1, 3))  # (R, 3, 3)
        jacobian = torch.cat([by_build, by_turn.reshape(-1, 3, 3 * n_bones), by_root], -1)
        jacobian = jacobian.reshape(-1, jacobian.shape[-1])  # (3R, P)
        residual = (vertices - target).reshape(-1)
        # d log1p(e / s^2) / de, each vertex's three rows
        weight = (1.0 / (ROBUST_SCALE_M**2 + squared)).float().repeat_interleave(3)
        weighted = weight[:, None] * jacobian
        return (weighted.T @ jacobian).double(), (weighted.T @ residual).double()

    def apply(state, step):
        phenotype, rotations, root = state
        build, turn, shift = torch.split(step, [n_phenotype, 3 * n_bones, 3])
        turn = roma.rotvec_to_rotmat(turn.reshape(1, n_bones, 3))
        return (phenotype + build).clamp(0, 1), turn @ rotations, root + shift

    state = (phenotype.clamp(0, 1), roma.rotvec_to_rotmat(rotvecs), root)
    with torch.no_grad():
        (phenotype, rotations, root), _ = _levenberg_marquardt(
            state, error, linearise, apply, steps
        )
    return phenotype, roma.rotmat_to_rotvec(rotations), root


def fit_anny(
    mesh: np.ndarray,
    topology: str,
    build_steps: int = 10,
    pose_steps: int = POSE_STEPS,
    start: AnnyFit | None = None,
) -> AnnyFit:
    """Fit anny to one posed mesh of its ``topology`` ``(V, 3)``; see the module docstring.

    ``start``: the fit of a nearby pose of the same body in the same frame (the previous
    frame of a sequence, both in their canonical frames). Its build and pose are where
    step 2 starts, instead of step 1 and the rigid fits (``bench/bench_fit.py`` compares
    the two). ``build_steps``, ``pose_steps``: the most steps of steps 1 and 2.
    """
    rig = _rig(topology)
    if not can_fit(topology):
        raise ValueError(
            f"anny's {topology} has {len(rig.regions)} rigid regions, "
            f"{REGIONS_NEEDED} are needed to fit its build"
        )
    given = torch.as_tensor(np.asarray(mesh, dtype=np.float32))
    if given.shape != (len(rig.weights), 3):
        raise ValueError(
            f"a mesh of {given.shape[0]:,} vertices for anny's {topology} "
            f"({len(rig.weights):,} vertices)"
        )
    if start is not None and start.parameters:
        parameters = tuple(p.detach().clone() for p in start.parameters)
    else:
        phenotype = _fit_phenotype(rig, given, build_steps)
        parameters = (phenotype, *_initial_pose(rig, given, rig.coefficients(phenotype)))
    rows = torch.arange(0, len(given), FIT_EVERY)
    phenotype, rotvecs, root = _pose_fit(rig, given[rows], rows, parameters, pose_steps)
    with torch.no_grad():
        coefficients = rig.coefficients(phenotype)
        every = torch.arange(len(given))
        posed, blend = rig.skin(coefficients, roma.rotvec_to_rotmat(rotvecs), root, every)
        rms = float((posed[0] - given).pow(2).sum(-1).mean().sqrt())
        # each vertex's blended transform undone: x = M^-1 (y - t)
        inverse = torch.linalg.inv(blend[0, :, :, :3].double())  # (V, 3, 3)
        rest = (inverse @ (given.double() - blend[0, :, :, 3].double())[:, :, None])[..., 0]
        every_coefficient = rig.coefficients(phenotype, local=True)
        bone_poses = rig.model.get_rest_model(every_coefficient)["rest_bone_poses"].float()
        shape = RestShape(rest.float()[None], bone_poses, torch.zeros(1), torch.ones(1))
        neutral = rig.body.pose(shape, *rig.body.neutral_pose(1))[0]
        neutral[:, 2] -= neutral[:, 2].min()
    values = phenotype[0].tolist()
    parameters = (phenotype, rotvecs.detach().clone(), root.detach().clone())
    return AnnyFit(dict(zip(PHENOTYPE_KEYS, values)), rms, neutral.numpy(), parameters)


_kept: collections.OrderedDict = collections.OrderedDict()
_kept_lock = threading.Lock()


def fit_anny_kept(mesh: np.ndarray, topology: str) -> AnnyFit:
    """:func:`fit_anny`, kept for the last :data:`FITS_KEPT` meshes given.

    The explorer and ``sst-eval`` prepare the same identity again and again (a new
    sequence, each batch of triplets); the fit takes seconds, so the same mesh is fitted
    once.
    """
    values = np.ascontiguousarray(mesh, dtype=np.float32)
    key = (topology, hashlib.sha256(values.tobytes()).hexdigest())
    with _kept_lock:
        if key in _kept:
            _kept.move_to_end(key)
            return _kept[key]
    result = fit_anny(values, topology)
    with _kept_lock:
        _kept[key] = result
        while len(_kept) > FITS_KEPT:
            _kept.popitem(last=False)
    return result
