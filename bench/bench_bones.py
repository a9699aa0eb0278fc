"""The base's rotations per 1-ring or per bone, where anny does not fit (docs/model.md §3).

Side by side in one run, with the shipped model and with its base alone (every head zeroed):

- the SMPL demo's 8 pairs (``shared/external/smpl_demo.npz``, through anny registered to the
  template): volume error against the identity, normal angle to the source;
- ``val_foreign_template``'s first ``--triplets`` (exact ground truth), with no fit used (the
  identity read as given, the moving body's neutral mesh not estimated), RMSE and centred;
- the floor of the normal angle: on anny's ``val_unseen_identity``, the ground truth's own
  angle to the source.

Run::

    python bench/bench_bones.py --corpus CORPUS [--triplets 12] [--external DIR] [--checkpoint CKPT]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from sst_core import external
from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import Corpus
from sst_core.foreign import foreign_template
from sst_core.heldout import foreign_triplets
from sst_core.transfer import deform_world, prepare_identity, prepare_source, pretrained_path


def base_alone(checkpoint):
    """The model with every head zeroed: it answers its base."""
    model = load_checkpoint(checkpoint)
    with torch.no_grad():
        for layer in (model.head, model.placement[-1], model.anchor):
            layer.weight.zero_()
            layer.bias.zero_()
    return model


def run(model, identity, frames, faces, template, per_bone: bool) -> np.ndarray:
    """One identity ``(V, 3)`` onto frames ``(T, V, 3)``, no fit used, bones or 1-rings."""
    ident = torch.as_tensor(np.asarray(identity, np.float32))[None]
    poses = torch.as_tensor(np.asarray(frames, np.float32))
    with torch.no_grad():
        prepared = prepare_identity(model, ident, faces, fit=False, template=template)
        if not per_bone:
            prepared = dataclasses.replace(prepared, template=None)  # no bones
        source = prepare_source(model, poses[:1], prepared, fit=False)
        return deform_world(model, poses, prepared, source).numpy()


def smpl(models: dict, root) -> None:
    vertices, faces, names, _ = external.load_npz(f"{root}/smpl_demo.npz")
    mesh = {p: vertices[names.index(n)] for p, n in external.SMPL_PEOPLE.items()}
    template = foreign_template(mesh["13"], faces)
    for name, model in models.items():
        for per_bone in (False, True):
            vols, angles = [], []
            for i, j in external.SMPL_PAIRS:
                out = run(model, mesh[i], mesh[j][None], faces, template, per_bone)[0]
                vols.append(float(external.volume_error_pct(out, mesh[i], faces)))
                angles.append(float(external.normal_angle_deg(out, mesh[j], faces)))
            print(f"SMPL demo, {name}, per {'bone' if per_bone else '1-ring'}: volume error "
                  f"{np.mean(np.abs(vols)):.2f} % mean, {max(vols, key=abs):+.1f} % worst; "
                  f"normals {np.mean(angles):.2f} deg", flush=True)  # fmt: skip


def rmse_mm(out: np.ndarray, gt: np.ndarray) -> tuple:
    raw = np.sqrt(((out - gt) ** 2).sum(-1).mean())
    centred = out - out.mean(0) - (gt - gt.mean(0))
    return 1000 * raw, 1000 * np.sqrt((centred**2).sum(-1).mean())


def foreign(models: dict, corpus: Corpus, count: int) -> None:
    triplets, meshing = foreign_triplets(corpus)
    template = foreign_template(triplets.identity[0].numpy(), meshing.faces)
    for name, model in models.items():
        for per_bone in (False, True):
            start, errors = time.perf_counter(), []
            for k in range(count):
                out = run(model, triplets.identity[k], triplets.pose[k][None], meshing.faces,
                          template, per_bone)[0]  # fmt: skip
                errors.append(rmse_mm(out, triplets.gt[k].numpy()))
            raw, centred = np.mean(errors, axis=0)
            print(f"val_foreign_template, first {count}, no fit, {name}, per "
                  f"{'bone' if per_bone else '1-ring'}: {raw:.1f} ({centred:.1f}) mm "
                  f"[{time.perf_counter() - start:.0f} s]", flush=True)  # fmt: skip


def normal_floor(corpus: Corpus) -> None:
    faces = corpus.faces
    for split in ("val_unseen_identity", "val_unseen_both"):
        t = corpus.eval_triplets(split)
        angles = [float(external.normal_angle_deg(t.gt[k].numpy(), t.pose[k].numpy(), faces))
                  for k in range(len(t.gt))]  # fmt: skip
        print(f"{split}: the ground truth's normal angle to the source {np.mean(angles):.2f} deg"
              f" mean, {np.max(angles):.1f} max ({len(angles)} triplets)", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--corpus", required=True)
    p.add_argument("--triplets", type=int, default=12)
    p.add_argument("--external", default=str(external.default_root()))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--checkpoint", default=str(pretrained_path()), help="default: shipped")
    p.add_argument("--no-floor", action="store_true", help="skip the ground truth's angles")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    corpus = Corpus(args.corpus)
    models = {"model": load_checkpoint(args.checkpoint), "base alone": base_alone(args.checkpoint)}
    if not args.no_floor:
        normal_floor(corpus)
    smpl(models, args.external)
    foreign(models, corpus, args.triplets)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
