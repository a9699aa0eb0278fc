"""Steps per second of the shipped recipe with and without data echoing (``--echo``),
at the shipped width and at the ``medium`` preset's.

With the de-poser in the loop a step waits on drawing its batch (posing, de-posing the
poses, the base), not on the network. ``TrainConfig.echo`` serves each drawn batch for
several steps, each on a vertex subset of its own. This times, in one process and
interleaved round by round (:func:`harness.interleaved_times`), ``--steps`` training
steps of the shipped recipe at ``echo`` 1 and 4, each round starting with no batch drawn
ahead (so every round pays for every batch it uses: ``steps`` draws at echo 1,
``steps / 4`` at echo 4). The ``medium`` preset (the decoder twice as wide, warm-started
from the ``small`` state by function-preserving widening) is timed at echo 2 and 4 beside
them: its network step costs more, so less of the draw is left to hide. Identities are
shown neutral (``identity_posed=0``): a run that keeps its de-posed identities
(``--identity-poses``) reads them back at almost no cost once each is kept, so the draw
is the poses' alone, as in most of a run. Run from ``bench/`` with the corpus and the
shipped state::

    python bench_echo.py --corpus ../corpus --state ../docs/training/state
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch
from harness import interleaved_times, machine

from sst_core.train import TrainConfig, Trainer

VARIANTS = (("small", 1), ("small", 4), ("medium", 2), ("medium", 4))  # (preset, echo)


def recipe(corpus: str, state: Path, preset: str, echo: int, threads: int) -> TrainConfig:
    """The shipped fine-tune's configuration, at ``preset`` and ``echo``."""
    return TrainConfig(
        preset=preset,
        corpus=corpus, out="/tmp/sst_bench_echo", method="sst_residual", batch=16,
        max_vertices=512, depose=True, deposer=str(state / "deposer.pt"),
        base_rotations="learnt", pairs_per_pose=2, context=(0.025, 0.05),
        init=str(state / "last.pt"), identity_posed=0.0, threads=threads, echo=echo,
        lr=1e-5, lr_min=0.0, warmup=0, val_every=1000, val_triplets=8,
    )  # fmt: skip


def rounds(trainer: Trainer, steps: int):
    """A function running ``steps`` steps from no batch in hand or drawn ahead."""

    def run():
        if trainer._next is not None:  # drawn during another variant's round: dropped
            trainer._next.result()
        trainer._next, trainer._whole = None, None
        for _ in range(steps):
            trainer.train_step()

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", default="../corpus")
    parser.add_argument("--state", type=Path, default=Path("../docs/training/state"))
    parser.add_argument("--steps", type=int, default=8, help="steps per round, a multiple of 4")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(machine().rsplit(",", 1)[0] + f", {args.threads} torch thread(s)")
    trainers = {
        f"{preset} echo {echo}": Trainer(
            recipe(args.corpus, args.state, preset, echo, args.threads)
        )
        for preset, echo in VARIANTS
    }
    fns = {name: rounds(t, args.steps) for name, t in trainers.items()}
    times = interleaved_times(fns, warmup=1, repeats=args.repeats)
    print(f"median of {args.repeats} interleaved rounds of {args.steps} steps after 1 warm-up; "
          f"batch 16, two pairs a pose, the de-poser in the loop")  # fmt: skip
    base = statistics.median(times["small echo 1"]) / args.steps
    for name, values in times.items():
        per_step = statistics.median(values) / args.steps
        ratio = base / per_step
        print(f"  {name:<14} {per_step:5.2f} s a step   {ratio:5.2f}x the steps a second "
              "of small echo 1")  # fmt: skip
    for trainer in trainers.values():
        trainer.close()


if __name__ == "__main__":
    main()
