"""Where a model's error is: placement or shape, which body parts, which sources.

For a checkpoint, over all stored triplets of each split (or the first ``--count``):

1. **placement against shape.** RMSE as stored, centred (each mesh on its own centroid:
   the error left if the placement were right) and the root mean square over triplets
   of the mean error along each axis (x across, y front to back, z up, in the corpus's
   world frame);
2. **body parts** (each vertex labelled by the anny bone that weighs most on it, grouped
   into head, hands, arms, torso, legs and feet): each part's share of the squared
   error, its RMSE and the root mean square of its mean error, on ``--parts-split``;
3. **the source's garments**: RMSE and mean vertical error of the triplets grouped by
   the garments the moving body wears, on ``--parts-split``.

This reads the error; it times nothing::

    python bench/error_anatomy.py --corpus corpus --model sst_core/assets/sst_pretrained.pt
"""

from __future__ import annotations

import argparse
import collections

import numpy as np
import torch
from harness import machine

from sst_core.body import get_body
from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import SPLITS, Corpus
from sst_core.metrics import masked_rmse, rmse, rmse_centred
from sst_core.predict import predict

# bone-name prefixes of each part (anny's rig)
PARTS = {
    "head": ("head", "neck"),
    "hands": ("wrist", "metacarpal", "finger"),
    "arms": ("clavicle", "shoulder", "upperarm", "lowerarm"),
    "torso": ("spine", "pelvis", "root"),
    "legs": ("upperleg", "lowerleg"),
    "feet": ("foot", "toe"),
}


def vertex_parts(topology: str) -> np.ndarray:
    """Each vertex's part name (:data:`PARTS`, else ``"other"``), ``(V,)``."""
    body = get_body(topology)
    weights, bones = body.model.vertex_bone_weights, body.model.vertex_bone_indices
    main = bones[torch.arange(len(bones)), weights.argmax(dim=1)].numpy()  # (V,)
    names = np.asarray(body.bone_labels)[main]
    part = np.full(len(names), "other", dtype=object)
    for name, prefixes in PARTS.items():
        part[[n.startswith(prefixes) for n in names]] = name
    return part


def anatomy(pred: np.ndarray, gt: np.ndarray) -> dict:
    """Raw and centred RMSE (mean over triplets) and the mean error's RMS per axis, metres."""
    mean_error = (pred - gt).mean(axis=1)  # (K, 3)
    return {
        "rmse": float(rmse(pred, gt).mean()),
        "centred": float(rmse_centred(pred, gt).mean()),
        "mean_error_rms": np.sqrt((mean_error**2).mean(axis=0)),  # (3,)
    }


def part_table(pred: np.ndarray, gt: np.ndarray, parts: np.ndarray) -> list:
    """``(part, share of squared error, RMSE, mean error RMS (3,))`` rows, largest share first."""
    squared = ((pred - gt) ** 2).sum(axis=-1)  # (K, V)
    rows = []
    for name in sorted(set(parts)):
        mask = parts == name
        mean_error = (pred[:, mask] - gt[:, mask]).mean(axis=1)  # (K, 3)
        rmse_part = masked_rmse(pred, gt, np.broadcast_to(mask, squared.shape)).mean()
        share = squared[:, mask].sum() / squared.sum()
        rows.append((name, share, rmse_part, np.sqrt((mean_error**2).mean(axis=0))))
    return sorted(rows, key=lambda row: -row[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--corpus", default="corpus")
    ap.add_argument("--model", default="sst_core/assets/sst_pretrained.pt")
    ap.add_argument("--splits", nargs="+", default=list(SPLITS))
    ap.add_argument("--parts-split", default="val_unseen_identity")
    ap.add_argument("--count", type=int, default=None, help="first triplets (default all)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    corpus = Corpus(args.corpus)
    model = load_checkpoint(args.model)
    model.eval()
    print(f"# error anatomy: {args.model} on {corpus.n_vertices:,} vertices; {machine()}")
    print("| split | RMSE mm | centred mm | mean error RMS x / y / z mm |")
    print("|---|---|---|---|")
    kept = {}
    for split in dict.fromkeys(args.splits + [args.parts_split]):
        triplets = corpus.eval_triplets(split, args.count)
        pred, _ = predict(model, triplets, 4, "cpu", corpus.faces)
        pred, gt = pred.double().numpy(), triplets.gt.double().numpy()
        kept[split] = (triplets, pred, gt)
        a = anatomy(pred, gt)
        axes = " / ".join(f"{1e3 * v:.1f}" for v in a["mean_error_rms"])
        print(f"| {split} | {1e3 * a['rmse']:.1f} | {1e3 * a['centred']:.1f} | {axes} |")

    triplets, pred, gt = kept[args.parts_split]
    print(f"\n## body parts, {args.parts_split}")
    print("| part | vertices | share of squared error | RMSE mm | mean error RMS x / y / z mm |")
    print("|---|---|---|---|---|")
    parts = vertex_parts(corpus.config.topology)
    for name, share, err, axes in part_table(pred, gt, parts):
        axes = " / ".join(f"{1e3 * v:.0f}" for v in axes)
        count = int((parts == name).sum())
        print(f"| {name} | {count:,} | {100 * share:.0f} % | {1e3 * err:.1f} | {axes} |")

    print(f"\n## the source's garments, {args.parts_split}")
    print("| source wears | triplets | RMSE mm | mean vertical error mm (output minus truth) |")
    print("|---|---|---|---|")
    identities = corpus.manifest["identities"]
    groups = collections.defaultdict(list)
    for k, source in enumerate(triplets.source):
        kinds = sorted({g["kind"] for g in identities[source]["garments"]}) or ["nothing"]
        for kind in kinds:
            groups[kind].append(k)
    errors = rmse(pred, gt)  # (K,)
    vertical = (pred - gt)[..., 2].mean(axis=1)  # (K,)
    for kind, rows in sorted(groups.items(), key=lambda item: item[0] != "nothing"):
        print(f"| {kind} | {len(rows)} | {1e3 * errors[rows].mean():.1f} | "
              f"{1e3 * vertical[rows].mean():+.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
