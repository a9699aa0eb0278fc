"""Table 1's training schedule: every learned method at one budget, resumable, in order.

One :class:`Budget` (steps, batch, vertices per triplet) is shared by every run; each
method differs from the proposed network only where its definition says so:

============================  ==============================================================
``proposed_with_d``           the paper's network and losses, with the discriminator
``proposed_without_d``        the same without the discriminator
``proposed_absolute_output``  with D, but the authors' absolute ``2 tanh`` output, no zero head
``npt``                       NPT (per-vertex pose code), this project's losses, no D
``npt_maxpool``               NPT max-pool, this project's losses, no D, whole meshes of
                              anny's 1,229-vertex topology (its pose code is pooled over
                              every vertex in training as at test)
``npt_published``             NPT max-pool trained as published: coordinate MSE + 0.0005
                              edge ratio, Adam 5e-5, batch 8, whole meshes, pose and
                              identity in independent random vertex orders
============================  ==============================================================

Every run uses the same canonical frames (:mod:`sst_core.frames`), the same pose
distribution (keyframed and random clips, identities posed half of the time) and the
paper's xyz inputs (no normals). ``proposed_with_d``, ``proposed_without_d`` and the
better of ``npt`` and ``npt_maxpool`` (by ``val_unseen_identity`` RMSE after seed 0) get a
second seed. A run that stopped resumes from its ``last.pt``; a finished one is skipped::

    python -m sst_core.schedule --corpus corpus --out runs/table1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from pathlib import Path

from sst_core.atomic import atomic_write_bytes
from sst_core.checkpoint import read_checkpoint
from sst_core.corpus import Corpus, build_corpus
from sst_core.errors import InputError
from sst_core.train import train
from sst_core.train_config import TrainConfig

COARSE_TOPOLOGY = "notoes_collapse10pc"
SECOND_SEED = ("proposed_with_d", "proposed_without_d")
BUDGET_FILE = "budget.json"
NPT_CANDIDATES = ("npt", "npt_maxpool")


@dataclasses.dataclass(frozen=True)
class Budget:
    """What every method of the schedule gets.

    Attributes
    ----------
    steps, batch : int
        Optimisation steps and triplets per step.
    max_vertices : int
        Vertex subset per triplet for per-vertex methods (max-pool ones train on whole
        coarse meshes).
    seeds : tuple of int
        Seeds of the repeated methods.
    """

    steps: int = 3000
    batch: int = 4
    max_vertices: int = 256
    seeds: tuple = (0, 1)

    def to_dict(self) -> dict:
        """The ``budget`` record of ``report.json``."""
        return {
            "steps": self.steps,
            "batch": self.batch,
            "vertices": self.max_vertices,
            "seeds": list(self.seeds),
        }


def method_overrides(method: str, budget: Budget, coarse_corpus: str) -> dict:
    """The :class:`~sst_core.train_config.TrainConfig` fields that define a Table-1 method."""
    table = {
        "proposed_with_d": {"method": "sst", "discriminator": True},
        "proposed_without_d": {"method": "sst", "discriminator": False},
        "proposed_absolute_output": {"method": "sst_absolute", "discriminator": True},
        "npt": {"method": "npt", "discriminator": False},
        "npt_maxpool": {
            "method": "npt_maxpool", "discriminator": False, "corpus": coarse_corpus,
            "max_vertices": 0,
        },
        "npt_published": {
            "method": "npt_maxpool", "discriminator": False, "corpus": coarse_corpus,
            "max_vertices": 0, "loss": "npt", "lr": 5e-5, "lr_min": 5e-5, "batch": 8,
        },
    }  # fmt: skip
    if method not in table:
        raise KeyError(f"unknown Table-1 method {method!r}; valid: {', '.join(table)}")
    return table[method]


def run_config(method: str, seed: int, corpus: str, out: Path, budget: Budget) -> TrainConfig:
    """The training config of one run of the schedule."""
    coarse = str(Path(out) / "corpus_coarse")
    values = dict(
        corpus=corpus,
        out=str(Path(out) / f"{method}_s{seed}"),
        preset="small",
        steps=budget.steps,
        batch=budget.batch,
        max_vertices=budget.max_vertices,
        normals=False,
        seed=seed,
        warmup=100,
        val_every=budget.steps,
        val_triplets=8,
        ckpt_every=250,
        log_every=50,
        threads=1,
    )
    values.update(method_overrides(method, budget, coarse))
    return TrainConfig(**values)


def _finished(config: TrainConfig) -> bool:
    path = Path(config.out) / "last.pt"
    return path.exists() and int(read_checkpoint(path)["step"]) >= config.steps


def _val_rmse(config: TrainConfig) -> float:
    return read_checkpoint(Path(config.out) / "last.pt")["metrics"]["val_unseen_identity"]["rmse_m"]


def ensure_coarse_corpus(corpus: str, out: Path) -> Path:
    """A corpus like ``corpus`` at :data:`COARSE_TOPOLOGY` (for the max-pool methods)."""
    config = dataclasses.replace(Corpus(corpus).config, topology=COARSE_TOPOLOGY)
    target = Path(out) / "corpus_coarse"
    build_corpus(target, config, progress=False)
    return target


def first_round() -> list:
    """Methods of seed 0, in the order they run."""
    return [
        "proposed_with_d",
        "proposed_without_d",
        "npt",
        "npt_maxpool",
        "proposed_absolute_output",
        "npt_published",
    ]


def run_schedule(corpus: str, out, budget: Budget = Budget(), progress: bool = True) -> dict:
    """Train (or resume) every run of the schedule; returns ``{run name: checkpoint}``.

    The second seed's runs follow the first round; which NPT variant gets one is decided
    from the first round's validation.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(budget.to_dict(), indent=1) + "\n"
    atomic_write_bytes(out / BUDGET_FILE, text.encode(), force=True)
    ensure_coarse_corpus(corpus, out)
    done = {}
    plan = [(m, budget.seeds[0]) for m in first_round()]
    index = 0
    while index < len(plan):
        method, seed = plan[index]
        config = run_config(method, seed, corpus, out, budget)
        if not _finished(config):
            print(f"sst-schedule: {method} seed {seed}", file=sys.stderr, flush=True)
            train(config, resume=True, progress=progress)
        done[f"{method}_s{seed}"] = Path(config.out) / "last.pt"
        index += 1
        if index == len(plan) and len(plan) == len(first_round()):
            first = budget.seeds[0]
            scores = {
                m: _val_rmse(run_config(m, first, corpus, out, budget)) for m in NPT_CANDIDATES
            }
            better = min(scores, key=scores.get)
            plan += [(m, s) for s in budget.seeds[1:] for m in (*SECOND_SEED, better)]
    return done


def finished_runs(out) -> tuple:
    """``(budget dict, {method: [last.pt of each finished seed]})`` of a schedule folder.

    Raises
    ------
    InputError
        When the folder holds no schedule or no finished run.
    """
    out = Path(out)
    if not (out / BUDGET_FILE).is_file():
        raise InputError(out, f"no {BUDGET_FILE}: not a schedule (python -m sst_core.schedule)")
    budget = json.loads((out / BUDGET_FILE).read_text())
    runs = {}
    for path in sorted(out.glob("*_s[0-9]*/last.pt")):
        method, _, seed = path.parent.name.rpartition("_s")
        if seed.isdigit() and int(read_checkpoint(path)["step"]) >= budget["steps"]:
            runs.setdefault(method, []).append(path)
    if not runs:
        raise InputError(out, "no finished run yet")
    return budget, runs


def _stop(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """``python -m sst_core.schedule --corpus corpus --out runs/table1``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--corpus", default="corpus", help="training corpus (default: corpus)")
    p.add_argument("--out", default="runs/table1", help="schedule folder (default: runs/table1)")
    p.add_argument("--steps", type=int, default=Budget.steps, help="steps per run (default: 3000)")
    p.add_argument("--batch", type=int, default=Budget.batch, help="triplets per step (default: 4)")
    p.add_argument("--vertices", type=int, default=Budget.max_vertices,
                   help="vertex subset per triplet (default: 256)")  # fmt: skip
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _stop)  # a kill saves the running run like Ctrl-C does
    budget = Budget(steps=args.steps, batch=args.batch, max_vertices=args.vertices)
    for name, path in run_schedule(args.corpus, args.out, budget).items():
        print(f"{name}\t{path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
