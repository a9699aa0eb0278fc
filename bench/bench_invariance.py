"""Does the shipped model hold up on meshes that are merely moved, turned or re-meshed?

On the first ``--triplets`` stored ``val_unseen_identity`` triplets of a corpus, side by
side in one run:

- **moved**: identity and poses shifted by 0.9 m down and 1.3 m sideways (the identity by
  another amount again): how far the output moves beyond the poses' own shift (mm, max
  over vertices and triplets); target <= 0.1 mm;
- **turned**: identity, poses and ground truth turned about the vertical axis by 30, 90 and
  180 degrees: RMSE turned / RMSE unturned; target <= 1.15;
- **coarser topology** (optional, ``--coarse CORPUS``): the same split of a corpus built at
  another anny topology, RMSE beside the full-resolution one (the model is per vertex).

::

    python bench/bench_invariance.py --corpus corpus --coarse runs/table1/corpus_coarse
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch
from harness import machine

from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import Corpus
from sst_core.frames import rotation_z
from sst_core.metrics import rmse
from sst_core.predict import predict
from sst_core.transfer import load_pretrained

SPLIT = "val_unseen_identity"


def _turn(vertices: torch.Tensor, degrees: float) -> torch.Tensor:
    rotation = rotation_z(torch.tensor([math.radians(degrees)]))[0]  # (3, 3)
    return vertices @ rotation.T


def main(argv=None) -> int:
    """Print the table; write it to ``--out`` as well."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--corpus", default="corpus")
    p.add_argument("--checkpoint", help="default: the shipped model")
    p.add_argument("--triplets", type=int, default=16)
    p.add_argument("--coarse", help="a corpus of another topology (optional)")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_invariance.txt"))
    args = p.parse_args(argv)
    model = load_checkpoint(args.checkpoint) if args.checkpoint else load_pretrained()
    corpus = Corpus(args.corpus)
    t = corpus.eval_triplets(SPLIT, args.triplets)
    faces = corpus.faces

    def run(pose, identity):
        return predict(model, type(t)(pose, identity, t.gt, *_index(t)), 4, "cpu", faces)[0]

    base = run(t.pose, t.identity)
    base_rmse = float(np.mean(rmse(base, t.gt)))
    lines = [
        f"# {machine()}",
        f"# model step {model.checkpoint.step}, {SPLIT}, {len(t.target)} triplets",
        f"unturned RMSE {1000 * base_rmse:.2f} mm",
    ]
    shift = torch.tensor([1.3, -0.4, -0.9])
    moved = run(t.pose + shift, t.identity - 2.0 * shift)
    drift = float((moved - shift - base).norm(dim=-1).max())
    moved_by = tuple(round(float(x), 2) for x in shift)
    lines.append(f"moved (poses by {moved_by} m, identity elsewhere): output moves "
                 f"{1000 * drift:.4f} mm beyond the shift (target <= 0.1)")  # fmt: skip
    for degrees in (30.0, 90.0, 180.0):
        turned = run(_turn(t.pose, degrees), _turn(t.identity, degrees))
        ratio = float(np.mean(rmse(turned, _turn(t.gt, degrees)))) / base_rmse
        lines.append(f"turned {degrees:5.0f} deg: RMSE ratio {ratio:.4f} (target <= 1.15)")
    if args.coarse:
        coarse = Corpus(args.coarse)
        c = coarse.eval_triplets(SPLIT, args.triplets)
        pred = predict(model, c, 4, "cpu", coarse.faces)[0]
        lines.append(f"{coarse.config.topology} ({coarse.n_vertices:,} vertices): RMSE "
                     f"{1000 * float(np.mean(rmse(pred, c.gt))):.2f} mm against "
                     f"{1000 * base_rmse:.2f} at {corpus.n_vertices:,}")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text, end="")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    return 0


def _index(t) -> tuple:
    return (t.source, t.target, t.motion, t.frame, t.identity_motion, t.identity_frame)


if __name__ == "__main__":
    raise SystemExit(main())
