"""Sequence throughput at full resolution: identity caching, and the paper's net vs NPT.

For each method a T-frame sequence of 12,272-vertex meshes goes through

- ``stream``: :func:`sst_core.transfer.transfer_stream`, the identity's modulations
  computed once per sequence;
- ``per-batch``: ``model(pose_batch, identity)`` for every batch, the identity's
  modulations recomputed each time.

All variants run in one process, timed round-robin (median of ``--repeats``), so the
ratios are comparable; the inputs are random (throughput does not depend on values) and
the weights untrained::

    python bench/bench_sequence.py --preset small --frames 8 --batch 2 --repeats 3
"""

from __future__ import annotations

import argparse
from functools import partial

import numpy as np
import torch
from harness import Row, machine, measure_interleaved, table

from sst_core.generators import build_generator
from sst_core.model import PRESETS
from sst_core.transfer import transfer_stream

N_VERTICES = 12_272  # anny "notoes"


def per_batch(model, identity: torch.Tensor, frames: torch.Tensor, batch: int) -> None:
    """Call the model on every batch with the identity, nothing cached."""
    with torch.no_grad():
        for i in range(0, frames.shape[0], batch):
            pose = frames[i : i + batch]
            model(pose, identity.expand(pose.shape[0], -1, -1))


def stream(model, identity: np.ndarray, frames: np.ndarray, batch: int) -> None:
    """The public sequence API: identity modulations once, frames streamed."""
    for _ in transfer_stream(model, identity, frames, batch_size=batch):
        pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="small", choices=list(PRESETS))
    p.add_argument("--frames", type=int, default=16)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--methods", nargs="+", default=["sst", "npt", "npt_maxpool"])
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    g = torch.Generator().manual_seed(0)
    size = torch.tensor([0.5, 0.3, 1.7])
    frames = torch.rand(args.frames, N_VERTICES, 3, generator=g) * size  # (T, V, 3)
    identity = torch.rand(1, N_VERTICES, 3, generator=g) * size  # (1, V, 3)
    frames_np, identity_np = frames.numpy(), identity[0].numpy()

    fns = {}
    for method in args.methods:
        torch.manual_seed(0)
        model = build_generator(method, PRESETS[args.preset]).eval()
        fns[f"{method} stream"] = partial(stream, model, identity_np, frames_np, args.batch)
        fns[f"{method} per-batch"] = partial(per_batch, model, identity, frames, args.batch)
    seconds = measure_interleaved(fns, repeats=args.repeats)
    rows = [Row(name, s, args.frames) for name, s in seconds.items()]
    print(f"# bench_sequence: {args.frames} frames x {N_VERTICES:,} vertices, "
          f"preset {args.preset}, batch {args.batch}, median of {args.repeats}, "
          "variants timed round-robin")  # fmt: skip
    print(f"# {machine()}")
    print(table(rows, baseline=f"{args.methods[0]} stream"))
    for method in args.methods:
        s = next(r for r in rows if r.name == f"{method} stream")
        b = next(r for r in rows if r.name == f"{method} per-batch")
        print(f"# {method}: caching the identity gives {s.rate / b.rate:.2f}x the frames/s")


if __name__ == "__main__":
    main()
