"""anny's skinning of one topology as differentiable torch pieces, for fitting anny.

:class:`Rig` cuts what a fit evaluates hundreds of times once per topology: the rigid
regions (vertices anny skins to one bone alone, weight over :data:`RIGID_WEIGHT`), the
phenotype's blend-shape coefficients from tables (:class:`PhenotypeTables`), the rest shape
and the skinning of a set of rows, and the derivatives :mod:`sst_core.fitting`'s
Levenberg-Marquardt steps need (the lever arms of each bone's turn, the build's tangents).
"""

from __future__ import annotations

import dataclasses
import functools

import torch

from sst_core.body import get_body

RIGID_WEIGHT = 0.99
RIGID_REGION_MIN = 20


@dataclasses.dataclass(frozen=True)
class PhenotypeTables:
    """What :meth:`Rig.coefficients` reads of anny's phenotype model, cut once.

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


class Rig:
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
        self._tables: PhenotypeTables | None = None  # what coefficients reads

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

    def _phenotype_tables(self) -> "PhenotypeTables":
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
        return PhenotypeTables(columns, anchors, counts, lows, highs, torch.tensor(pick), order,
                                constant, factors)  # fmt: skip

    def rest(self, coefficients: torch.Tensor, rows=None, cut=None) -> tuple:
        """Rest vertices (of ``rows``) and bone heads, ``(B, R, 3)`` and ``(B, J, 3)``.

        ``coefficients`` are the phenotype's alone (:meth:`coefficients`); ``cut``: what
        :meth:`cut_rows` gives for ``rows``, given in its place (a fit cuts them once).
        """
        template, shapes, _ = self.cut_rows(rows) if cut is None else cut
        b = coefficients.shape[0]
        vertices = template + (coefficients.to(shapes.dtype) @ shapes).reshape(b, -1, 3)
        heads = self.model.template_bone_heads[None] + torch.einsum(
            "cjd,bc->bjd", self.model.bone_heads_blendshapes[: self.n_phenotype], coefficients
        )
        return vertices.float(), heads.float()

    def cut_rows(self, rows) -> tuple:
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
        cut = self.cut_rows(rows) if cut is None else cut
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
        """The phenotype's coefficients' derivatives by the phenotype ``(B, P)``: ``(B, P, C)``.

        By reverse mode: the transposed Jacobian's product with a probe, then one backward
        pass by the probe for each column, every body of the batch at once (torch's forward
        mode would import its compiler the first time, 1.5 s).
        """
        with torch.enable_grad():
            value = phenotype.detach().requires_grad_(True)
            coefficients = self.coefficients(value)  # (B, C)
            probe = torch.zeros_like(coefficients, requires_grad=True)
            (pulled,) = torch.autograd.grad(coefficients, value, probe, create_graph=True)
            columns = [torch.autograd.grad(pulled[:, k].sum(), probe, retain_graph=True)[0]
                       for k in range(value.shape[1])]  # fmt: skip
        return torch.stack(columns, 1).detach()

    def build_tangents(self, phenotype: torch.Tensor, rotations, cut) -> torch.Tensor:
        """The posed vertices' derivatives by the phenotype ``(1, P)``: ``(R, 3, P)``.

        :meth:`coefficient_jacobian` carried through the blend shapes and the skinning,
        which are linear in the coefficients.
        """
        by_value = self.coefficient_jacobian(phenotype)[0]  # (P, C)
        _, shapes, weights = cut
        rest = (by_value.to(shapes.dtype) @ shapes).reshape(len(by_value), -1, 3).float()
        shifts = self.model.bone_heads_blendshapes[: self.n_phenotype]  # (C, J, 3)
        heads = torch.einsum("cjd,pc->pjd", shifts, by_value.to(shifts.dtype)).float()
        turned = rotations.expand(len(by_value), -1, -1, -1)
        posed, _ = self._pose(rest, heads, turned, rest.new_zeros(len(by_value), 3), weights)
        return posed.permute(1, 2, 0)  # (R, 3, P)

    def lever_arms(self, coefficients, rotations, root, cut) -> tuple:
        """Posed vertices ``(R, 3)``, their lever arms ``(R, J, 3)`` and weights' sums ``(R,)``.

        One body (``B`` = 1), the rows of ``cut`` (:meth:`cut_rows`). Bone ``k``'s rotation
        turned by a small rotation ``t`` in world axes moves vertex ``v`` by ``t x a_vk``:
        its own part of the vertex, ``w_vk D_k (x_v - h_k)``, and the heads of its
        children ``c`` carried with it, ``D_k (h_c - h_k)``, each weighted by the vertex's
        weights on the child's subtree (the other bones keep their world rotations, so
        the subtree moves rigidly with the child's head). The root's position moves every
        vertex by the sum of its weights. :func:`sst_core.fitting._pose_fit` builds its
        Jacobian from these.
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
def get_rig(topology: str) -> Rig:
    """The rig of anny's ``topology``, built once (a few of them kept)."""
    return Rig(topology)
