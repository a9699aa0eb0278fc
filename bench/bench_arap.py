"""The ARAP baseline (:mod:`sst_core.arap`) on evaluation triplets: error, speed, lambda.

For each run, ``PULL_LENGTH:MAX_ITER`` (the pull length sets ``lambda``), every triplet
is fitted one frame at a time
with the identity's factorisation cached by :class:`sst_core.arap.ArapMethod`:
``ms/frame`` is the mean fit time per frame once the identity is factorised, ``setup ms``
the mean factorisation time per identity. Errors are per-mesh
RMSE against the ground truth, raw (as placed: ``floor``, and ``centroid`` beside it) and
with each mesh centred on its own centroid, mean over the triplets, beside
copy-the-posed-input::

    python bench/bench_arap.py --corpus corpus --split val_unseen_identity --count 16
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch
from harness import machine

from sst_core.arap import MAX_ITER, PULL_LENGTH, ArapMethod
from sst_core.corpus import Corpus
from sst_core.metrics import rmse


def centred(x: np.ndarray) -> np.ndarray:
    """Each mesh of ``x (T, V, 3)`` moved so that its centroid is at the origin."""
    return x - x.mean(axis=1, keepdims=True)


def errors(pred: np.ndarray, gt: np.ndarray) -> tuple:
    """``(mean RMSE, mean centroid-centred RMSE)`` over the meshes of ``(T, V, 3)`` arrays."""
    return float(rmse(pred, gt).mean()), float(rmse(centred(pred), centred(gt)).mean())


def run(method: ArapMethod, triplets) -> tuple:
    """Fit every triplet alone.

    Returns ``(predictions (K, V, 3), fit s/frame, setup s/identity, mean iterations)``;
    the fit is timed as :meth:`ArapMethod.__call__` runs it, less the tensor conversion.
    """
    outputs, fit_s, setup_s, iters = [], [], [], []
    for k in range(triplets.pose.shape[0]):
        pose, identity = triplets.pose[k : k + 1].numpy(), triplets.identity[k].numpy()
        start = time.perf_counter()
        fit = method.fit_for(identity)  # factorises on an identity's first frame
        mid = time.perf_counter()
        result = fit.fit(pose)
        fit_s.append(time.perf_counter() - mid)
        if mid - start > 1e-3:
            setup_s.append(mid - start)
        outputs.append(result.verts)
        iters.append(result.iterations[0])
    return np.concatenate(outputs), np.mean(fit_s), np.mean(setup_s), np.mean(iters)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="corpus")
    parser.add_argument("--split", default="val_unseen_identity")
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--runs", nargs="+", default=["0.3:3", "1:3", "3:3", "10:3", "3:1", "3:20"],
                        help="PULL_LENGTH:MAX_ITER pairs")  # fmt: skip
    parser.add_argument("--start", type=int, default=0, help="first triplet")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    corpus = Corpus(args.corpus)
    triplets = corpus.eval_triplets(args.split, args.start + args.count)
    triplets = dataclasses.replace(
        triplets, pose=triplets.pose[args.start :], identity=triplets.identity[args.start :],
        gt=triplets.gt[args.start :],
    )  # fmt: skip
    gt = triplets.gt.double().numpy()
    pose = triplets.pose.double().numpy()
    print(machine())
    print(f"{args.split}, triplets {args.start}-{args.start + len(gt) - 1}, "
          f"{corpus.n_vertices:,} vertices; defaults pull_length {PULL_LENGTH} m, "
          f"max_iter {MAX_ITER}, tol 1e-3, placement floor")  # fmt: skip
    raw, cen = errors(pose, gt)
    print(f"{'method':<18} {'lambda':>17} {'RMSE m':>7} {'centroid':>8} {'centred':>8} "
          f"{'ms/frame':>9} {'setup ms':>9} {'iters':>6}")  # fmt: skip
    print(f"{'copy_input':<18} {'':>17} {raw:>7.4f} {'':>8} {cen:>8.4f}")
    for spec in args.runs:
        length, max_iter = float(spec.split(":")[0]), int(spec.split(":")[1])
        method = ArapMethod(corpus.faces, cache_size=64, pull_length=length, max_iter=max_iter)
        pred, fit_s, setup_s, iters = run(method, triplets)
        lams = [f.lam for f in method._fits.values()]
        raw, cen = errors(pred, gt)
        # the centroid placement differs by one vertical shift per frame: undo it
        at_centroid = pred.copy()
        at_centroid[..., 2] += (pose - pred)[..., 2].mean(axis=1, keepdims=True)
        raw_c, _ = errors(at_centroid, gt)
        name = f"arap {length:g}m/{max_iter}it"
        lam = f"{min(lams):.1e}-{max(lams):.1e}"
        print(f"{name:<18} {lam:>17} {raw:>7.4f} {raw_c:>8.4f} {cen:>8.4f} {1e3 * fit_s:>9.1f} "
              f"{1e3 * setup_s:>9.1f} {iters:>6.1f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
