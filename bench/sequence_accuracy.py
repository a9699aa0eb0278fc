"""Accuracy of the per-sequence path against today's per-frame fit, on whole sequences.

Every frame of each held-out motion, a training identity moving and an unseen identity
as the target (``val_unseen_both``'s kind of pair, one pair a motion, fixed), run as one
sequence through :func:`sst_core.transfer.transfer` twice: the default path (the moving
body fitted once, from frame 0) and ``per_frame=True`` (anny fitted to every frame, each
warm-started from the frame before, in a fresh model per sequence). Prints the RMSE
against the ground truth of each sequence and of all frames, and the RMS distance
between the two paths' outputs::

    OMP_NUM_THREADS=1 python bench/sequence_accuracy.py --corpus corpus [--motions 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from sst_core.corpus import Corpus
from sst_core.transfer import load_pretrained, transfer


def sequences(corpus: Corpus, count: int | None) -> list:
    """``(source, target, motion)`` indices: one fixed pair per held-out motion."""
    ids = corpus.manifest["identities"]
    train = [i for i, x in enumerate(ids) if x["split"] == "train"]
    val = [i for i, x in enumerate(ids) if x["split"] == "val"]
    motions = [i for i, m in enumerate(corpus.motions) if m["split"] == "heldout"]
    picked = [(train[(3 * k) % len(train)], val[k % len(val)], m) for k, m in enumerate(motions)]
    return picked[:count]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--corpus", default="corpus")
    p.add_argument("--motions", type=int, default=None, help="the first N held-out motions")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    corpus = Corpus(args.corpus)
    errors = {"sequence": [], "per-frame": []}
    gaps = []
    head = (f"{'motion':<16} {'src':>4} {'tgt':>4} {'T':>4}  {'sequence mm':>11} "
            f"{'per-frame mm':>12} {'paths apart mm':>14} {'s/frame seq':>11} {'per-frame':>9}")
    print(head, flush=True)
    for source, target, motion in sequences(corpus, args.motions):
        n = len(corpus.motion_arrays(motion)[0])
        rows = np.arange(n)
        pose = corpus.pose_frames([source] * n, [motion] * n, rows).numpy()
        gt = corpus.pose_frames([target] * n, [motion] * n, rows).numpy()
        identity = corpus.neutral([target])[0].numpy()
        outs, seconds = {}, {}
        for path in errors:
            model = load_pretrained()  # a fresh model: no fit kept from another sequence
            start = time.perf_counter()
            outs[path] = transfer(model, identity, pose, faces=corpus.faces,
                                  per_frame=path == "per-frame")
            seconds[path] = (time.perf_counter() - start) / n
            errors[path].append(np.sqrt(((outs[path] - gt) ** 2).sum(-1).mean(-1)))  # (T,)
        gaps.append(np.sqrt(((outs["sequence"] - outs["per-frame"]) ** 2).sum(-1).mean(-1)))
        name = corpus.motions[motion]["name"]
        print(f"{name:<16} {source:>4} {target:>4} {n:>4}  "
              f"{errors['sequence'][-1].mean() * 1e3:>11.2f} "
              f"{errors['per-frame'][-1].mean() * 1e3:>12.2f} {gaps[-1].mean() * 1e3:>14.2f} "
              f"{seconds['sequence']:>11.2f} {seconds['per-frame']:>9.2f}", flush=True)
    seq, per = np.concatenate(errors["sequence"]), np.concatenate(errors["per-frame"])
    print(f"all {len(seq)} frames: sequence {seq.mean() * 1e3:.2f} mm, per-frame "
          f"{per.mean() * 1e3:.2f} mm, difference {(seq.mean() - per.mean()) * 1e3:+.2f} mm; "
          f"outputs {np.concatenate(gaps).mean() * 1e3:.2f} mm apart (RMS per frame, mean)")


if __name__ == "__main__":
    main()
