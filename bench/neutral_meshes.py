"""What the bodies' neutral meshes are worth: placement rules, and posed identities.

The shipped model never sees a body's neutral mesh when it is given a pose: it de-poses
the moving body (its base's rotations, :meth:`sst_core.residual.BaseResidual.deposed_pose`)
and an identity given in a pose (:meth:`~sst_core.residual.BaseResidual.depose`) by
rotation transfer into the reference's neutral pose. This script measures what the
corpus's true neutral meshes would give instead, in two places.

**1. Placement rules** (``--splits``). Most of the shipped model's error on unseen
identities is placement (where the whole body stands), not shape
(``bench/error_anatomy.py``). The corpus places every body by its root joint
(``sst_core.body.BodyModel.pose``): the root moves along the motion's path, its rest
position is the body's own (anny's rest frame), and its height is scaled by the body's
root height in the neutral pose. So the ground truth's root is

    root_out = root_pose + (rest_root_identity - rest_root_source)   across the floor,
    root_out = floor + (root_pose - floor) * h_identity / h_source    in height,

where ``h`` is a body's neutral root height. A rule that finds these quantities in the
meshes can move the output so that its root lands there. Each rule reads the moving
body's neutral mesh from one of three sources:

- ``oracle``: the corpus's own neutral mesh of the moving body (not available to a
  model);
- ``de-posed``: the pose de-posed into the reference's neutral pose, as the shipped
  model's base reads it;
- ``anny fit``: anny's own inverter (``anny.anny_inverter.AnnyInverter``) fitted to the
  posed mesh and to the identity (pose and phenotype).

Each rule is checked twice: moving the **ground truth** by it (a right rule leaves it
where it is: the figure is the rule's own error), and moving the shipped model's
**output** by it. Rest roots are read with a least-squares regressor from the vertices
skinned to the root's children (fitted on random anny bodies, its held-out error
printed), a posed root through the rigid fit of those vertices. The oracle neutral mesh
is also swapped into the trained model's base (``drop-in``), to show what a better
de-posing gives a network trained on the current one.

**2. Posed identities** (``--posed-count`` triplets of ``val_posed_identity``): the
shipped model on the identity as given (de-posed by the model) and on the corpus's true
neutral mesh of the same identity, and how far the de-posed mesh is from that neutral
mesh (in their canonical frames) and in height.

It reads errors; it times nothing::

    python bench/neutral_meshes.py --corpus corpus --model sst_core/assets/sst_pretrained.pt
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch
from harness import machine

from sst_core.arap import best_rotations
from sst_core.body import PHENOTYPE_KEYS, Identity, get_body
from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import Corpus
from sst_core.frames import identity_frame
from sst_core.metrics import rmse, rmse_canonical, rmse_centred
from sst_core.predict import predict

ROOT_CHILDREN = ("pelvis.L", "pelvis.R", "spine05")  # bones whose heads are the root's
SKIN_MIN = 0.3  # a vertex's summed weight on them to be read as the pelvis


def pelvis_vertices(body) -> np.ndarray:
    """Indices of the vertices skinned to the root's children by at least SKIN_MIN."""
    bones = [body.bone_labels.index(name) for name in ROOT_CHILDREN]
    idx, weights = body.model.vertex_bone_indices.numpy(), body.model.vertex_bone_weights.numpy()
    return np.where((weights * np.isin(idx, bones)).sum(axis=1) >= SKIN_MIN)[0]


def root_regressor(body, pelvis: np.ndarray, bodies: int = 200) -> np.ndarray:
    """Affine weights ``(P,)`` reading the rest root from neutral pelvis vertices."""
    rng = np.random.default_rng(0)
    ids = [
        Identity(f"r{k}", {key: float(rng.uniform()) for key in PHENOTYPE_KEYS})
        for k in range(bodies)
    ]
    rest = body.rest_shape(ids)
    neutral = body.pose(rest, *body.neutral_pose(bodies))[:, pelvis].double().numpy()
    shift = torch.zeros(bodies, 3)
    shift[:, 2] = rest.floor_shift
    root = (rest.bone_poses[:, 0, :3, 3] + shift).double().numpy()  # on the floor
    half = bodies // 2

    def fit(rows: slice, lam: float = 1e-5) -> np.ndarray:
        a = neutral[rows].transpose(0, 2, 1).reshape(-1, len(pelvis))
        k = np.zeros((len(pelvis) + 1,) * 2)
        k[:-1, :-1] = a.T @ a + lam * np.eye(len(pelvis))
        k[:-1, -1] = k[-1, :-1] = 1.0  # weights sum to one: moves with the mesh
        rhs = np.concatenate([a.T @ root[rows].reshape(-1) + lam / len(pelvis), [1.0]])
        return np.linalg.solve(k, rhs)[:-1]

    held = np.einsum("bpc,p->bc", neutral[half:], fit(slice(0, half))) - root[half:]
    error = (1e3 * np.sqrt((held**2).mean(axis=0))).round(2)
    print("root regressor, held-out error per axis (mm):", error)
    return fit(slice(None))


class Rules:
    """The rest roots, neutral root heights and posed roots of meshes (module docstring)."""

    def __init__(self, body):
        self.pelvis = pelvis_vertices(body)
        self.weights = root_regressor(body, self.pelvis)

    def rest(self, neutral: np.ndarray) -> tuple:
        """Rest roots ``(B, 3)`` and root heights over the lowest vertex ``(B,)``."""
        root = np.einsum("bpc,p->bc", neutral[:, self.pelvis], self.weights)
        return root, root[:, 2] - neutral[..., 2].min(axis=1)

    def carry(self, point: np.ndarray, rest: np.ndarray, posed: np.ndarray) -> np.ndarray:
        """``point (B, 3)`` of ``rest`` carried by the rigid fit of its pelvis onto ``posed``."""
        a, b = rest[:, self.pelvis], posed[:, self.pelvis]
        ca, cb = a.mean(axis=1), b.mean(axis=1)
        cov = np.einsum("bvi,bvj->bij", a - ca[:, None], b - cb[:, None])
        rotation = best_rotations(cov[:, None])[:, 0]
        return np.einsum("bij,bj->bi", rotation, point - ca) + cb

    def target(self, pose, source_neutral, identity_neutral, root=None) -> np.ndarray:
        """Where the output's root belongs ``(B, 3)``; the floor is the pose's lowest vertex.

        ``root`` is the moving body's posed root ``(B, 3)`` where known (anny's fit);
        else it is carried from its neutral mesh through the pelvis.
        """
        rest_s, h_s = self.rest(source_neutral)
        rest_i, h_i = self.rest(identity_neutral)
        if root is None:
            root = self.carry(rest_s, source_neutral, pose)
        floor = pose[..., 2].min(axis=1)
        out = root + rest_i - rest_s
        out[:, 2] = floor + (root[:, 2] - floor) * h_i / h_s
        return out

    def place(self, mesh, identity_neutral, target) -> np.ndarray:
        """``mesh`` moved so that its root (found via the identity's pelvis) is at ``target``."""
        rest_i, _ = self.rest(identity_neutral)
        return mesh + (target - self.carry(rest_i, identity_neutral, mesh))[:, None]


def anny_fit(body, meshes: np.ndarray) -> dict:
    """anny's inverter on meshes ``(B, V, 3)``: fitted neutral meshes on their own floor, roots."""
    from anny.anny_inverter import AnnyInverter

    inverter = AnnyInverter(body.model, max_n_iters=5)
    pose, phenotype, _ = inverter(torch.as_tensor(meshes).float(), optimize_phenotypes=True)
    with torch.no_grad():
        out = body.model(
            pose_parameters=pose,
            phenotype_kwargs=phenotype,
            pose_parameterization=body.model.pose_parameterization,
        )
    rest = out["rest_vertices"].double().numpy()
    rest[..., 2] -= rest[..., 2].min(axis=1, keepdims=True)
    return {"neutral": rest, "root": out["bone_poses"][:, 0, :3, 3].double().numpy()}


def signature(mesh: np.ndarray) -> tuple:
    """A few vertex-to-vertex distances of a mesh ``(V, 3)``: the same wherever it stands."""
    n = len(mesh)
    pairs = [(0, n // 2), (n // 8, 3 * n // 4), (n // 4, n - 1), (n // 2 + 7, 7 * n // 8)]
    return tuple(round(float(np.linalg.norm(mesh[a] - mesh[b])), 4) for a, b in pairs)


def summary(mesh: np.ndarray, gt: np.ndarray) -> str:
    """RMSE in mm and the mean error's RMS per axis."""
    mean = 1e3 * (mesh - gt).mean(axis=1)
    axes = np.sqrt((mean**2).mean(axis=0))
    return "%5.1f (x %4.1f y %4.1f z %4.1f)" % (1e3 * rmse(mesh, gt).mean(), *axes)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="corpus")
    parser.add_argument("--model", default="sst_core/assets/sst_pretrained.pt")
    parser.add_argument("--splits", default="val_unseen_identity,val_random_pose")
    parser.add_argument("--count", type=int, default=16, help="first triplets of each split")
    parser.add_argument("--posed-count", type=int, default=48, help="posed-identity triplets")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    print(machine())
    corpus = Corpus(args.corpus)
    model = load_checkpoint(args.model).eval()
    body = get_body()
    rules = Rules(body)
    reference = model.reference_for(np.asarray(corpus.faces), corpus.n_vertices).astype(np.float64)
    transfer = model.transfer_for(torch.as_tensor(np.asarray(corpus.faces)), corpus.n_vertices)
    for split in args.splits.split(","):
        t = corpus.eval_triplets(split, args.count)
        pose, gt = t.pose.double().numpy(), t.gt.double().numpy()
        identity = model.depose(t.identity, corpus.faces).double().numpy()
        pred = predict(model, t, 4, "cpu", corpus.faces)[0].double().numpy()
        print(f"\n{split}, first {len(pose)} triplets: RMSE mm (mean error's RMS per axis)")
        print(
            f"  shipped output          {summary(pred, gt)}   centred "
            f"{1e3 * rmse_centred(pred, gt).mean():.1f}"
        )
        oracle = corpus.neutral(t.source).double().numpy()
        deposed = transfer(pose, np.broadcast_to(reference, pose.shape))
        deposed[..., 2] -= deposed[..., 2].min(axis=1, keepdims=True)
        fits = {"oracle": (oracle, identity), "de-posed": (deposed, identity)}
        fit_s, fit_i = anny_fit(body, pose), anny_fit(body, identity)
        fits["anny fit"] = (fit_s["neutral"], fit_i["neutral"])
        _, h_true = rules.rest(oracle)
        tall = np.ptp(oracle[..., 2], axis=1)
        for name in ("de-posed", "anny fit"):
            _, h = rules.rest(fits[name][0])
            height = np.ptp(fits[name][0][..., 2], axis=1)
            print(
                f"  moving body's neutral from {name:<9} root height off by "
                f"{1e3 * np.sqrt(((h - h_true) ** 2).mean()):.1f} mm RMS "
                f"({1e2 * np.sqrt((((h - h_true) / h_true) ** 2).mean()):.1f} %), "
                f"body height by {1e3 * np.sqrt(((height - tall) ** 2).mean()):.1f} mm"
            )
        for name, (source_neutral, identity_neutral) in fits.items():
            root = fit_s["root"] if name == "anny fit" else None  # the fit's own posed root
            target = rules.target(pose, source_neutral, identity_neutral, root)
            moved_gt = rules.place(gt, identity, target)
            moved = rules.place(pred, identity, target)
            height = pred.copy()
            height[..., 2] = moved[..., 2]
            print(f"  rule from {name:<9}  ground truth moved {summary(moved_gt, gt)}")
            print(f"  {'':<19}  output moved       {summary(moved, gt)}")
            print(f"  {'':<19}  output, height only {summary(height, gt)}")
        oracle_t = torch.as_tensor(oracle)
        canonical = identity_frame(oracle_t).to_canonical(oracle_t).numpy()
        table = {signature(p): canonical[k] for k, p in enumerate(pose)}
        keep = model.deposed_pose
        model.deposed_pose = lambda posed, faces: np.stack([table[signature(p)] for p in posed])
        try:
            swapped = predict(model, t, 4, "cpu", corpus.faces)[0].double().numpy()
        finally:
            model.deposed_pose = keep
        print(
            f"  drop-in: the base reads the oracle neutral mesh {summary(swapped, gt)}   centred "
            f"{1e3 * rmse_centred(swapped, gt).mean():.1f}"
        )

    posed_identities(corpus, model, args.posed_count)


def posed_identities(corpus, model, count: int) -> None:
    """Part 2 of the module docstring: posed identities as given and as their neutral mesh."""
    t = corpus.eval_triplets("val_posed_identity", count)
    truth = corpus.neutral(t.target)
    given = predict(model, t, 4, "cpu", corpus.faces)[0].double().numpy()
    neutral = dataclasses.replace(t, identity=truth)
    swapped = predict(model, neutral, 4, "cpu", corpus.faces)[0].double().numpy()
    gt = t.gt.double().numpy()
    print(f"\nval_posed_identity, {len(gt)} triplets: RMSE mm (mean error's RMS per axis)")
    for name, mesh in (
        ("as given (de-posed by the model)", given),  # by fitting anny: model.fit_anny
        ("given as its true neutral mesh", swapped),
    ):
        print(f"  identity {name:<33} {summary(mesh, gt)}   centred "
              f"{1e3 * rmse_centred(mesh, gt).mean():.1f}")  # fmt: skip
    deposed = model.depose(t.identity, corpus.faces)  # the learnt de-poser: no fit
    distance = 1e3 * rmse_canonical(deposed, truth).mean()
    a, b = deposed.double().numpy(), truth.double().numpy()  # heights: the vertical is kept
    height = 1e3 * np.sqrt(((np.ptp(a[..., 2], axis=1) - np.ptp(b[..., 2], axis=1)) ** 2).mean())
    print(f"  identity de-posed by the learnt de-poser against its true neutral mesh: "
          f"{distance:.1f} mm RMSE, "
          f"height off by {height:.1f} mm RMS")  # fmt: skip


if __name__ == "__main__":
    main()
