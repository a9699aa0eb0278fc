"""Drawing a training batch with the de-poser in the loop: posed identities kept or not.

The shipped recipe's batches are drawn one step ahead in a second thread
(:meth:`sst_core.train.Trainer._draw`); with a de-poser in the loop that drawing, not the
network's step, is what a step waits for. This times, in one process and interleaved
round by round (:func:`harness.interleaved_times`), for the shipped recipe on the corpus
given:

- ``any frame``: ``identity_poses=0``, every posed identity de-posed as it is drawn
  (the third fine-tune's run);
- ``kept``: ``identity_poses=K``, the posed identities drawn from K fixed poses and
  their de-posed meshes kept (:meth:`sst_core.train.Trainer.kept_deposed`), timed once
  every posed identity of the timed batches is kept (the state a run reaches once each
  body has been shown in each pose);
- ``train_step``: the network's step itself on a pre-drawn batch (forward, losses and
  both optimiser steps), which the drawing overlaps;

and the cost of keeping one de-posed identity, the price of the first time each body is
shown in each pose. Run from ``bench/`` with the corpus and the shipped state::

    python bench_draw.py --corpus ../corpus --state ../docs/training/state
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from harness import interleaved_times, machine

from sst_core.train import TrainConfig, Trainer


def recipe(corpus: str, state: Path, identity_poses: int, threads: int) -> TrainConfig:
    """The third fine-tune's configuration (``docs/training/state/train_config.json``)."""
    return TrainConfig(
        corpus=corpus, out="/tmp/sst_bench_draw", method="sst_residual", batch=16,
        max_vertices=512, depose=True, deposer=str(state / "deposer.pt"),
        base_rotations="pose", init=str(state / "last.pt"), identity_poses=identity_poses,
        threads=threads, val_every=1000, val_triplets=8,
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="../corpus")
    parser.add_argument("--state", type=Path, default=Path("../docs/training/state"))
    parser.add_argument("--poses", type=int, default=32, help="K of the kept variant")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(machine().rsplit(",", 1)[0] + f", {args.threads} torch thread(s)")
    plain = Trainer(recipe(args.corpus, args.state, 0, args.threads))
    kept = Trainer(recipe(args.corpus, args.state, args.poses, args.threads))
    cfg = kept.config
    # the kept variant's timed batches, drawn ahead so their posed identities can be kept
    draws = np.random.default_rng(7)
    batches = [
        kept.corpus.sample("train", cfg.batch, draws, cfg.identity_posed, cfg.random_share,
                           cfg.identity_poses)  # fmt: skip
        for _ in range(args.repeats + 1)
    ]
    start = time.perf_counter()
    for triplets in batches:
        kept.kept_deposed(triplets)
    fill = (time.perf_counter() - start) / max(len(kept._kept_deposed), 1)
    queue = iter(batches)
    kept.corpus.sample = lambda *a, **k: next(queue)  # replays them, all kept
    generator = torch.Generator().manual_seed(0)
    stepper = Trainer(recipe(args.corpus, args.state, 0, args.threads))
    stepper.close()  # no drawing ahead: each step takes the one pre-drawn batch
    fixed = plain._draw(generator)
    stepper._draw = lambda _generator: fixed
    fns = {
        "any frame": lambda: plain._draw(generator),
        "kept": lambda: kept._draw(generator),
        "train_step": stepper.train_step,
    }
    times = interleaved_times(fns, warmup=1, repeats=args.repeats)
    print(f"median of {args.repeats} interleaved rounds after 1 warm-up; batch {cfg.batch}, "
          f"identity_posed {cfg.identity_posed}, K = {args.poses}")  # fmt: skip
    base = statistics.median(times["any frame"])
    for name, values in times.items():
        median = statistics.median(values)
        print(f"  {name:<11} {median:6.2f} s   {base / median:5.2f}x the any-frame draw")
    print(f"  keeping one de-posed identity (first time shown): {fill:.2f} s")
    plain.close()
    kept.close()


if __name__ == "__main__":
    main()
