"""Best-fit rotations of 1-ring covariances: Newton's polar iteration against the SVD.

:func:`sst_core.arap.best_rotations` (every rotation transfer: the shipped model's base,
its de-posing, the ARAP baseline) takes Newton's iteration where ``det C`` is clearly
positive and the SVD for the rest. This times it against the SVD alone
(``sst_core.arap._svd_rotations``) on the covariances a real rotation transfer builds,
captured from the shipped model's base on stored triplets of the corpus, interleaved
round by round in one process (:func:`harness.interleaved_times`), and prints how far
apart the two answers are and how many covariances took the SVD::

    python bench/bench_rotations.py --corpus corpus
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch
from harness import interleaved_times, machine

import sst_core.arap as arap
from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import Corpus
from sst_core.predict import predict


def captured_covariances(corpus: Corpus, model, split: str, count: int) -> list:
    """The covariances ``(B, V, 3, 3)`` of every ``best_rotations`` call of a prediction."""
    seen = []
    plain = arap.best_rotations

    def recording(covariance):
        seen.append(np.array(covariance))
        return plain(covariance)

    arap.best_rotations = recording
    try:
        predict(model, corpus.eval_triplets(split, count), count, "cpu", corpus.faces)
    finally:
        arap.best_rotations = plain
    return seen


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="corpus")
    parser.add_argument("--model", default="sst_core/assets/sst_pretrained.pt")
    parser.add_argument("--split", default="val_posed_identity")
    parser.add_argument("--count", type=int, default=8, help="triplets, one batch")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(machine().rsplit(",", 1)[0] + ", 1 torch thread")
    corpus = Corpus(args.corpus)
    model = load_checkpoint(args.model).eval()
    calls = captured_covariances(corpus, model, args.split, args.count)
    matrices = sum(c.size // 9 for c in calls)
    print(f"{len(calls)} calls on {args.count} triplets of {args.split}: "
          f"{matrices:,} covariances of {corpus.n_vertices:,}-vertex 1-rings")  # fmt: skip
    times = interleaved_times(
        {
            "svd": lambda: [arap._svd_rotations(c.reshape(-1, 3, 3).copy()) for c in calls],
            "newton + svd": lambda: [arap.best_rotations(c) for c in calls],
        },
        repeats=args.repeats,
    )
    svd, newton = (statistics.median(times[k]) for k in ("svd", "newton + svd"))
    gap = max(
        float(np.abs(arap.best_rotations(c) - arap._svd_rotations(c.copy())).max())
        for c in calls
    )
    fallback = sum(int((~arap._polar_newton(c.reshape(-1, 3, 3))[1]).sum()) for c in calls)
    print(f"median of {args.repeats} interleaved rounds after 1 warm-up, all calls per round")
    print(f"  svd alone      {svd:6.3f} s")
    print(f"  newton + svd   {newton:6.3f} s   {svd / newton:4.2f}x faster")
    print(f"  largest difference between the two rotations: {gap:.1e}")
    print(f"  covariances that took the SVD: {fallback:,} of {matrices:,} "
          f"({100 * fallback / matrices:.1f} %)")  # fmt: skip


if __name__ == "__main__":
    main()
