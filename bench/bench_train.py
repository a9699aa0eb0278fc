"""Training speed and peak memory: whole meshes versus a vertex subset, by mesh resolution.

Each row runs in a fresh subprocess: a :class:`sst_core.train.Trainer` on a small corpus
of that topology (built once into ``--cache``), whose ``Corpus.sample`` is replaced by one
pre-drawn batch, so the timed ``train_step`` is the network, the losses and both
optimiser steps (with the discriminator, the default) and not the posing of the body
model. Rows:

- preset ``small`` at 615, 1,229 and 12,272 vertices, whole mesh (``max_vertices=0``)
  versus a ``--subset`` (endpoints of ``subset // 2`` random edges);
- preset ``paper`` at the subset size on the 12,272-vertex mesh;
- preset ``paper`` on the whole 12,272-vertex mesh at batch 1 and 2 (does full-resolution
  training fit in 8 GB?).

Peak memory is the process's ``ru_maxrss`` over the timed steps only: the high-water mark
is reset (``/proc/self/clear_refs``) after set-up, so it is the peak resident set of
training, model and data included. tracemalloc would miss torch's tensors (they are not
Python allocations)::

    python bench/bench_train.py --batch 8 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from harness import Row, machine, measure

TOPOLOGIES = {615: "notoes_collapse5pc", 1229: "notoes_collapse10pc", 12272: "notoes"}


def ensure_corpus(cache: Path, topology: str) -> Path:
    """A 4-identity corpus of ``topology`` under ``cache`` (built on first use)."""
    from sst_core.corpus import CorpusConfig, build_corpus

    out = cache / topology
    if not (out / "manifest.json").exists():
        build_corpus(out, CorpusConfig(topology=topology, n_train_identities=4, eval_triplets=2))
    return out


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def worker(spec: dict) -> dict:
    """Time ``spec['repeats']`` training steps of one configuration in this process."""
    import torch

    import sst_core.batch_source as batch_source
    import sst_core.train as train

    config = train.TrainConfig(
        corpus=spec["corpus"], out=spec["out"], preset=spec["preset"], batch=spec["batch"],
        max_vertices=spec["vertices"], steps=1000, warmup=1, threads=spec["threads"],
    )  # fmt: skip
    trainer = train.Trainer(config)
    fixed = trainer.corpus.sample("train", config.batch, trainer.batches.rng)
    trainer.corpus.sample = lambda *args, **kwargs: fixed
    seen = []
    cut_batch = batch_source.cut_batch

    def recording(*args, **kwargs):
        batch = cut_batch(*args, **kwargs)
        seen.append(batch.pose.shape[1])
        return batch

    batch_source.cut_batch = recording
    before = _rss_mb()
    Path("/proc/self/clear_refs").write_text("5")  # reset the peak-RSS high-water mark
    seconds = measure(trainer.train_step, warmup=1, repeats=spec["repeats"])
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB -> MB on Linux
    return {
        "seconds": seconds,
        "vertices_per_triplet": sum(seen) / len(seen),
        "peak_mb": peak,
        "before_mb": before,
        "threads": torch.get_num_threads(),
    }


def run_row(spec: dict) -> dict:
    """Run :func:`worker` in a fresh interpreter; returns its result."""
    command = [sys.executable, __file__, "--worker", json.dumps(spec)]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")]
    if done.returncode or not lines:
        raise RuntimeError(f"worker failed for {spec}:\n{done.stderr[-2000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--subset", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/sst_bench"))
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print("RESULT " + json.dumps(worker(json.loads(args.worker))))
        return

    corpora = {v: str(ensure_corpus(args.cache, t)) for v, t in TOPOLOGIES.items()}
    out = str(args.cache / "run")
    plan = []
    for v in TOPOLOGIES:
        for vertices in (0, args.subset):
            plan.append(("small", v, vertices, args.batch))
    plan.append(("paper", 12272, args.subset, args.batch))
    plan += [("paper", 12272, 0, 1), ("paper", 12272, 0, 2)]

    print(machine().rsplit(",", 1)[0] + f", {args.threads} torch thread(s) per row")
    print(
        f"median of {args.repeats} train_step calls after 1 warm-up, with the discriminator; "
        "peak RSS over the timed steps (ru_maxrss, high-water mark reset after set-up)"
    )
    header = (
        f"{'preset':<6} {'mesh V':>7} {'mode':<12} {'batch':>5} {'V/triplet':>9} "
        f"{'s/step':>8} {'samples/s':>10} {'peak MB':>8} {'+MB':>7}"
    )
    print(header)
    results = {}
    for preset, v, vertices, batch in plan:
        spec = dict(corpus=corpora[v], out=out, preset=preset, batch=batch, vertices=vertices,
                    repeats=args.repeats if preset == "small" or vertices else 1,
                    threads=args.threads)  # fmt: skip
        start = time.perf_counter()
        r = run_row(spec)
        mode = "whole mesh" if vertices == 0 else f"subset {vertices}"
        row = Row(f"{preset} {v} {mode} b{batch}", r["seconds"], batch)
        results[(preset, v, vertices, batch)] = (row, r)
        print(f"{preset:<6} {v:>7,} {mode:<12} {batch:>5} {r['vertices_per_triplet']:>9.0f} "
              f"{row.seconds:>8.3f} {row.rate:>10.2f} {r['peak_mb']:>8.0f} "
              f"{r['peak_mb'] - r['before_mb']:>7.0f}   ({time.perf_counter() - start:.0f} s)",
              flush=True)  # fmt: skip

    print(f"\nsubset {args.subset} / whole mesh, preset small, batch {args.batch}:")
    print(f"{'mesh V':>7} {'samples/s ratio':>16} {'peak-RSS ratio':>15}")
    for v in TOPOLOGIES:
        (full, rf), (sub, rs) = (
            results[("small", v, 0, args.batch)],
            results[("small", v, args.subset, args.batch)],
        )
        print(f"{v:>7,} {sub.rate / full.rate:>15.2f}x {rs['peak_mb'] / rf['peak_mb']:>14.2f}x")
    paper, small = (
        results[("paper", 12272, args.subset, args.batch)][0],
        results[("small", 12272, args.subset, args.batch)][0],
    )
    print(f"paper / small at subset {args.subset}: {paper.rate / small.rate:.3f}x samples/s")
    for batch in (1, 2):
        _, r = results[("paper", 12272, 0, batch)]
        print(
            f"paper, whole 12,272-vertex mesh, batch {batch}: peak RSS {r['peak_mb'] / 1024:.2f} "
            f"GB ({'fits' if r['peak_mb'] < 8192 else 'does NOT fit'} in 8 GB)"
        )


if __name__ == "__main__":
    main()
