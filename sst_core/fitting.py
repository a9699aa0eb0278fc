"""De-posing a mesh of one of anny's topologies by fitting anny to it.

An identity given in a pose of its own has to be read in the neutral pose. The learnt
de-poser (``sst-train --task depose``) leaves the corpus's posed identities about 10 mm
from their true neutral meshes. For a mesh of anny's own topology the body model itself
can do better: fit anny's build and pose to the mesh, then undo the fitted skinning.

1. **The build, with no pose.** A vertex that anny skins to one bone alone (weight over
   :data:`~sst_core.rig.RIGID_WEIGHT`) moves rigidly with that bone, so each such region of
   the posed mesh is the same region of the rest shape, moved rigidly. The phenotype is
   fitted to those regions (:data:`~sst_core.rig.RIGID_REGION_MIN` vertices or more, found
   by :class:`~sst_core.rig.Rig`), each aligned to its rest counterpart by a rigid fit of
   its own, from several starting builds (the fit has local minima). No pose enters this
   step, so pose and build cannot trade against each other.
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
import hashlib
import threading

import numpy as np
import roma
import torch

from sst_core.body import PHENOTYPE_KEYS, RestShape
from sst_core.rig import Rig, get_rig
from sst_core.solvers import levenberg_marquardt, levenberg_marquardt_batch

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
# step 2 takes at most POSE_STEPS Levenberg-Marquardt steps (sst_core.solvers; an undressed
# anny body takes about 6)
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


def can_fit(topology: str) -> bool:
    """Whether anny's ``topology`` has the rigid regions step 1 needs (its 12,272-vertex one)."""
    return len(get_rig(topology).regions) >= REGIONS_NEEDED


def _centred(points: torch.Tensor, labels: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """``points (..., R, 3)`` less the mean of each one's region.

    ``labels (R,)``: the region of each point; ``counts (K, 1)``: the points in each.
    """
    means = points.new_zeros(*points.shape[:-2], len(counts), 3)
    means = means.index_add(-2, labels, points) / counts
    # index_select, not means[labels]: its gradient adds in a fixed order (indexing's
    # accumulates across threads, and the fit would differ from run to run)
    return points - means.index_select(-2, labels)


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
    """Centred regions ``part`` ``(..., R, 3)`` turned onto ``target`` ``(R, 3)``, less it.

    Each region's rotation is its cross-covariance's special Procrustes (every region of
    every body in one batched call); ``(residual (..., R, 3), rotations (..., R, 3, 3))``.
    """
    covariance = part.new_zeros(*part.shape[:-2], regions, 3, 3).index_add(
        -3, labels, target[..., :, None] * part[..., None, :]
    )  # (..., K, 3, 3)
    rotations = roma.special_procrustes(covariance).index_select(-3, labels)  # (..., R, 3, 3)
    return (rotations @ part[..., None])[..., 0] - target, rotations


def _fit_phenotype(rig: Rig, mesh: torch.Tensor, steps: int) -> torch.Tensor:
    """Step 1: the phenotype ``(1, 6)`` from the rigid regions alone.

    Levenberg-Marquardt on :func:`region_error`, each step's Jacobian with every region's
    rotation held (at the best rotation the error's derivative by the build is the same
    with the rotation held or not). The region fit has local minima away from the middle
    of anny's phenotype space (an old, short, heavy body came back at muscle 0.69 against
    0.05, its regions 1.5 mm^2 off against 0.0005 at its true build), so it starts from
    the middle and from :data:`BUILD_STARTS` fixed random builds, runs :data:`BUILD_PROBE`
    steps from each, goes on from the :data:`BUILD_KEPT` best for up to ``steps`` and keeps
    the best it ends at; the starts run side by side
    (:func:`~sst_core.solvers.levenberg_marquardt_batch`).
    """
    cut = rig.cut_rows(rig.rigid)
    labels = rig.region_labels
    counts = torch.bincount(labels).float()[:, None]  # (K, 1)
    target = _centred(mesh[rig.rigid], labels, counts)

    def error(values):  # (B, P)
        rest, _ = rig.rest(rig.coefficients(values), cut=cut)
        part = _centred(rest, labels, counts)
        residual, rotations = _region_residual(part, target, labels, len(counts))
        return residual.double().pow(2).sum((1, 2)), (residual, rotations)

    def linearise(values, kept):
        residual, rotations = kept  # (B, R, 3), (B, R, 3, 3)
        _, shapes, _ = cut
        by_value = rig.coefficient_jacobian(values)  # (B, P, C)
        moved = (by_value.to(shapes.dtype) @ shapes).reshape(*by_value.shape[:2], -1, 3)
        moved = _centred(moved.float(), labels, counts).permute(0, 2, 3, 1)  # (B, R, 3, P)
        jacobian = (rotations @ moved).flatten(1, 2)  # (B, 3R, P)
        normal = jacobian.transpose(1, 2) @ jacobian
        gradient = (jacobian.transpose(1, 2) @ residual.reshape(len(values), -1, 1))[..., 0]
        return normal.double(), gradient.double()

    def apply(values, step):
        return (values + step).clamp(0, 1)

    generator = torch.Generator().manual_seed(BUILD_SEED)  # the same starts for every mesh
    starts = [torch.full((1, len(PHENOTYPE_KEYS)), 0.5)]
    starts += [torch.rand(1, len(PHENOTYPE_KEYS), generator=generator) for _ in range(BUILD_STARTS)]
    with torch.no_grad():
        probed, values = levenberg_marquardt_batch(
            torch.cat(starts), error, linearise, apply, BUILD_PROBE
        )
        kept = sorted(range(len(starts)), key=lambda k: (float(values[k]), k))[:BUILD_KEPT]
        finished, values = levenberg_marquardt_batch(
            probed[kept], error, linearise, apply, steps
        )
    best = min(range(len(kept)), key=lambda i: (float(values[i]), kept[i]))
    return finished[best : best + 1]


def _initial_pose(rig: Rig, mesh: torch.Tensor, coefficients: torch.Tensor) -> tuple:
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


# e_ijk: (a x b)_i = e_ijk a_j b_k
_LEVI_CIVITA = torch.tensor([[[0.0, 0, 0], [0, 0, 1], [0, -1, 0]],
                             [[0, 0, -1], [0, 0, 0], [1, 0, 0]],
                             [[0, 1, 0], [-1, 0, 0], [0, 0, 0]]])  # fmt: skip


def _normal_equations(by_build, arms, carried, residual, weight) -> tuple:
    """Step 2's weighted normal equations ``(N, N)`` and gradient ``(N,)``, float64.

    From the Jacobian's pieces, without the Jacobian: ``by_build (R, 3, P)``, the
    vertices' derivatives by the phenotype; ``arms (R, J, 3)`` and ``carried (R,)``,
    :meth:`Rig.lever_arms`'s (bone k's small turn ``t`` moves vertex v by ``t x a_vk``, so
    its Jacobian is ``-[a_vk]x``; the root's shift moves it by ``c_v`` times itself);
    ``residual (R, 3)``, ``weight (R,)``. The parameters in the order build, turns
    (bone-major), root. The turn block ``(k, l)`` is ``sum_v w_v ((a_vk . a_vl) I - a_vl
    a_vk^T)``: one ``(3J, R)`` by ``(R, 3J)`` product instead of the dense ``(3R, N)``
    Jacobian's ``(N, 3R)`` by ``(3R, N)``, three times the arithmetic and its copies.
    """
    n, j = arms.shape[:2]
    p = by_build.shape[-1]
    eye = torch.eye(3)
    wa, wb, wc = weight[:, None, None] * arms, weight[:, None, None] * by_build, weight * carried
    build_build = torch.einsum("vip,viq->pq", wb, by_build)
    crossed = torch.einsum("jmn,vnp->vmjp", _LEVI_CIVITA, by_build)  # a x b_p = a . crossed
    build_turn = torch.einsum("vkm,vmjp->pkj", wa, crossed).reshape(p, 3 * j)
    build_root = torch.einsum("v,vjp->pj", wc, by_build)
    products = (wa.reshape(n, -1).T @ arms.reshape(n, -1)).reshape(j, 3, j, 3)
    dots = products.diagonal(dim1=1, dim2=3).sum(-1)  # (J, J): sum_v w_v a_vk . a_vl
    turn_turn = dots[:, None, :, None] * eye[None, :, None, :] - products.permute(0, 3, 2, 1)
    moment = torch.einsum("v,vkm->km", wc, arms)  # (J, 3)
    turn_root = torch.einsum("imj,km->kij", _LEVI_CIVITA, moment)  # [m_k]x, (J, 3, 3)
    root_root = (wc * carried).sum() * eye
    normal = torch.cat([
        torch.cat([build_build, build_turn, build_root], 1),
        torch.cat([build_turn.T, turn_turn.reshape(3 * j, 3 * j), turn_root.reshape(3 * j, 3)], 1),
        torch.cat([build_root.T, turn_root.reshape(3 * j, 3).T, root_root], 1),
    ])  # fmt: skip
    gradient = torch.cat([
        torch.einsum("vip,vi->p", wb, residual),
        torch.linalg.cross(wa, residual[:, None].expand_as(wa)).sum(0).reshape(-1),
        (wc[:, None] * residual).sum(0),
    ])  # fmt: skip
    return normal.double(), gradient.double()


def _pose_fit(rig: Rig, target: torch.Tensor, rows: torch.Tensor, start, steps: int) -> tuple:
    """Step 2: ``(phenotype, rotvecs, root)`` from ``start`` fitted to ``target (R, 3)``.

    Levenberg-Marquardt (:func:`~sst_core.solvers.levenberg_marquardt`) on every
    parameter at once: each bone's rotation turned by a small rotation in world axes
    (:meth:`Rig.lever_arms` gives its Jacobian), the root moved, the phenotype changed
    (:meth:`Rig.build_tangents`), on the Cauchy error of :data:`ROBUST_SCALE_M` (each
    vertex weighted by its derivative, iteratively reweighted). Fitted to its minimum, two
    meshes a rounding error apart end about a rounding error apart (L-BFGS's 600
    iterations left them 0.1 mm apart).
    """
    cut = rig.cut_rows(rows)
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
        # d log1p(e / s^2) / de: each vertex's weight
        weight = (1.0 / (ROBUST_SCALE_M**2 + squared)).float()
        return _normal_equations(by_build, arms, carried, vertices - target, weight)

    def apply(state, step):
        phenotype, rotations, root = state
        build, turn, shift = torch.split(step, [n_phenotype, 3 * n_bones, 3])
        turn = roma.rotvec_to_rotmat(turn.reshape(1, n_bones, 3))
        return (phenotype + build).clamp(0, 1), turn @ rotations, root + shift

    state = (phenotype.clamp(0, 1), roma.rotvec_to_rotmat(rotvecs), root)
    with torch.no_grad():
        (phenotype, rotations, root), _ = levenberg_marquardt(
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
    rig = get_rig(topology)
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
