"""The residual model's base (:class:`~sst_core.rotation_transfer.RotationTransfer`) vs ARAP.

Both are the same deformation transfer (the identity's edges turned by the pose's 1-ring
rotations, integrated, lowest vertex on the pose's floor); ``RotationTransfer`` weights
every edge 1 and factorises once per topology, :class:`sst_core.arap.ArapFit` weights by
cotangents and factorises per identity. Per split: RMSE raw and centred (each mesh on
its own centroid), mean over the first ``--count`` triplets, and the time per pair
including the factorisation an unseen identity needs (training draws a new identity
mesh for almost every pair), measured in the same run. Two more tables follow: the
uniform transfer with 1, 2 and 4 local-global iterations, and how much of its raw error
is placement: the base moved across the floor so that the ~400 vertices within 15 cm of
anny's root joint (in the target's rest shape) coincide on average with the pose's, an
oracle that knows anny's rig (the model may not use it: it must work on any topology),
and where the base's rotations are read from: the identity's 1-rings (the base), the
posed body de-posed into the reference's neutral pose (:meth:`RotationTransfer` from the
pose to anny's reference body), and the posed body's own neutral mesh from the corpus (an
oracle: the pose's rotations free of the two bodies' difference in build), and, with
``--model``, the posed body de-posed by that checkpoint's de-posing network
(``base_rotations = "learnt"``, :meth:`sst_core.residual.BaseResidual.depose`), with how
far each de-posed pose is from the posing body's neutral mesh (both in their canonical
frames); an identity given in a pose is de-posed first in that table, as the model does::

    python bench/bench_base.py --corpus corpus --count 16
    python bench/bench_base.py --corpus corpus --count 16 --rotations-only \
        --model sst_core/assets/sst_pretrained.pt
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from bench_arap import errors
from harness import machine

from sst_core.arap import ArapFit
from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import Corpus
from sst_core.frames import identity_frame
from sst_core.metrics import rmse
from sst_core.rotation_transfer import RotationTransfer
from sst_core.topology import anny_reference, faces_digest

SPLITS = ("val_unseen_identity", "val_unseen_motion", "val_random_pose",
          "val_posed_identity", "detail")  # fmt: skip


ANCHOR_RADIUS = 0.15  # m around anny's root joint, for the placement oracle


def anchored(corpus: Corpus, triplets, base: np.ndarray) -> np.ndarray:
    """The placement oracle: ``base`` moved across the floor onto the pose at anny's root."""
    rest = corpus.rest_shape(triplets.target)
    out = base.copy()
    for k in range(len(base)):
        root = rest.bone_poses[k, 0, :3, 3].double().numpy()
        near = np.linalg.norm(rest.vertices[k].double().numpy() - root, axis=1) < ANCHOR_RADIUS
        out[k, :, :2] += (triplets.pose[k, near, :2].double().numpy() - base[k, near, :2]).mean(0)
    return out


def canonical(meshes: np.ndarray) -> torch.Tensor:
    """Meshes ``(B, V, 3)`` in their own canonical frames (:func:`identity_frame`)."""
    m = torch.as_tensor(meshes, dtype=torch.float64)
    return identity_frame(m).to_canonical(m)


def onto(meshes: np.ndarray, frames_of: np.ndarray) -> np.ndarray:
    """``meshes`` moved rigidly, through the canonical frames, onto ``frames_of``'s."""
    target = torch.as_tensor(frames_of, dtype=torch.float64)
    return identity_frame(target).to_world(canonical(meshes)).numpy()


def rotations_table(corpus: Corpus, uniform: RotationTransfer, rows: dict, model) -> None:
    """The base by where its rotations are read from (module docstring), per split."""
    faces = np.asarray(corpus.faces)
    reference = anny_reference(faces_digest(faces), corpus.n_vertices)
    learnt = "   by the de-poser (distance to neutral: transfer / de-poser)" if model else ""
    print(f"\n{'split':<20} {'rotations read from: identity':>30} {'de-posed pose':>14} "
          f"{'its own neutral (oracle)':>25}{learnt}   raw / centred mm")  # fmt: skip
    for split, (t, base) in rows.items():
        identity, pose = t.identity.double().numpy(), t.pose.double().numpy()
        neutral_pose = np.broadcast_to(reference, pose.shape)
        if (t.identity_motion >= 0).any():  # rotations of the pose turn a neutral identity
            identity = uniform(identity, neutral_pose)  # as the model de-poses it
            base = uniform(identity, pose)
        deposed = uniform(pose, neutral_pose)
        own = corpus.neutral(t.source).double().numpy()
        rests = [deposed, own]
        if model is not None:
            with torch.no_grad():
                posed = torch.as_tensor(pose, dtype=torch.float32)
                by_model = model.depose(posed, faces, ramp=False)  # as the base de-poses
            rests.append(onto(by_model.double().numpy(), deposed))
        cells = [errors(base, t.gt.numpy())] + [
            errors(uniform(identity, pose, rest=rest), t.gt.numpy()) for rest in rests
        ]
        line = " ".join(f"{1000 * r:>14.1f} / {1000 * c:>5.1f}" for r, c in cells)
        if model is not None:
            gaps = [rmse(canonical(rest), canonical(own)).mean() for rest in (deposed, rests[2])]
            line += f"   ({1000 * gaps[0]:.1f} / {1000 * gaps[1]:.1f})"
        print(f"{split:<20} " + line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="corpus")
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--model", help="a checkpoint with a de-poser: one more column")
    parser.add_argument("--rotations-only", action="store_true",
                        help="only the table of where the rotations are read from")  # fmt: skip
    args = parser.parse_args()
    print(machine())
    corpus = Corpus(args.corpus)
    faces = np.asarray(corpus.faces)
    start = time.perf_counter()
    uniform = RotationTransfer(faces, corpus.n_vertices)
    print(f"RotationTransfer factorisation, once per topology: {time.perf_counter() - start:.2f} s")
    model = load_checkpoint(args.model).eval() if args.model else None
    if args.rotations_only:
        rows = {}
        for split in SPLITS:
            t = corpus.eval_triplets(split, args.count)
            rows[split] = (t, uniform(t.identity.numpy(), t.pose.numpy()))
        rotations_table(corpus, uniform, rows, model)
        return
    print(f"{'split':<20} {'cotangent raw/centred':>22} {'ms/pair':>8} "
          f"{'uniform raw/centred':>20} {'ms/pair':>8} {'speed-up':>8}")  # fmt: skip
    rows = {}
    for split in SPLITS:
        t = corpus.eval_triplets(split, args.count)
        gt = t.gt.numpy()
        cot, cot_s = [], 0.0
        for k in range(len(gt)):
            begin = time.perf_counter()
            fit = ArapFit(t.identity[k].numpy(), faces, max_iter=1)
            cot.append(fit.fit(t.pose[k : k + 1].numpy()).verts[0])
            cot_s += time.perf_counter() - begin
        uni, uni_s = [], 0.0
        for k in range(len(gt)):
            begin = time.perf_counter()
            uni.append(uniform(t.identity[k : k + 1].numpy(), t.pose[k : k + 1].numpy())[0])
            uni_s += time.perf_counter() - begin
        (cr, cc), (ur, uc) = errors(np.stack(cot), gt), errors(np.stack(uni), gt)
        n = len(gt)
        print(f"{split:<20} {1000 * cr:>10.1f} / {1000 * cc:>5.1f} mm {1000 * cot_s / n:>8.0f} "
              f"{1000 * ur:>8.1f} / {1000 * uc:>5.1f} mm {1000 * uni_s / n:>8.0f} "
              f"{cot_s / uni_s:>7.1f}x")  # fmt: skip
        rows[split] = (t, np.stack(uni))
    print(f"\n{'split':<20} {'raw/centred, 1 iteration':>25} {'2':>16} {'4':>16}")
    for split, (t, _) in rows.items():
        runs = [uniform(t.identity.numpy(), t.pose.numpy(), iterations=k) for k in (1, 2, 4)]
        cells = [errors(x, t.gt.numpy()) for x in runs]
        print(f"{split:<20} " + " ".join(f"{1000 * r:>8.1f} / {1000 * c:>5.1f}" for r, c in cells))
    print(f"\n{'split':<20} {'base raw':>9} {'anchored at the root (oracle)':>30} {'centred':>8}")
    for split, (t, base) in rows.items():
        raw, cen = errors(base, t.gt.numpy())
        fixed, _ = errors(anchored(corpus, t, base), t.gt.numpy())
        print(f"{split:<20} {1000 * raw:>9.1f} {1000 * fixed:>30.1f} {1000 * cen:>8.1f}")
    rotations_table(corpus, uniform, rows, model)


if __name__ == "__main__":
    main()
