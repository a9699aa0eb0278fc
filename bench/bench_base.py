"""The residual model's base (:class:`sst_core.arap.RotationTransfer`) against ARAP's step.

Both are the same deformation transfer (the identity's edges turned by the pose's 1-ring
rotations, integrated, lowest vertex on the pose's floor); ``RotationTransfer`` weights
every edge 1 and factorises once per topology, :class:`sst_core.arap.ArapFit` weights by
cotangents and factorises per identity. Per split: RMSE raw and centred (each mesh on
its own centroid), mean over the first ``--count`` triplets, and the time per pair
including the factorisation an unseen identity needs (training draws a new identity
mesh for almost every pair), measured in the same run::

    python bench/bench_base.py --corpus corpus --count 16
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_arap import errors
from harness import machine

from sst_core.arap import ArapFit, RotationTransfer
from sst_core.corpus import Corpus

SPLITS = ("val_unseen_identity", "val_unseen_motion", "val_random_pose",
          "val_posed_identity", "detail")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="corpus")
    parser.add_argument("--count", type=int, default=16)
    args = parser.parse_args()
    print(machine())
    corpus = Corpus(args.corpus)
    faces = np.asarray(corpus.faces)
    start = time.perf_counter()
    uniform = RotationTransfer(faces, corpus.n_vertices)
    print(f"RotationTransfer factorisation, once per topology: {time.perf_counter() - start:.2f} s")
    print(f"{'split':<20} {'cotangent raw/centred':>22} {'ms/pair':>8} "
          f"{'uniform raw/centred':>20} {'ms/pair':>8} {'speed-up':>8}")  # fmt: skip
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


if __name__ == "__main__":
    main()
