"""De-posing a posed identity: fitting anny against the learnt de-poser, side by side.

For the first ``--count`` stored ``val_posed_identity`` identities (unseen bodies in a
frame of a held-out motion) and as many ``val_random_pose`` poses (training bodies, some
dressed), each mesh is de-posed by the shipped model's learnt de-poser
(:meth:`sst_core.residual.BaseResidual.depose`, as ``--no-fit`` does) and by fitting anny
(:func:`sst_core.fitting.fit_anny`, the default for posed identities). Printed per mesh:
its distance from the body's true neutral mesh (RMS, each mesh in its own canonical
frame) and the seconds each took, then the RMS over the meshes and the ratio of the two
times. Both run one after the other in this process.

Then a sequence, as a model whose base reads fitted poses de-poses its frames: the first
``--frames`` consecutive frames of the first stored ``val_unseen_motion`` triplet's
motion, on its posing body, each fitted from scratch and each started from the fit of
the frame before (:func:`sst_core.fitting.fit_anny`'s ``start``), one after the other::

    python bench/bench_fit.py --corpus corpus --model sst_core/assets/sst_pretrained.pt
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from sst_core.checkpoint import load_checkpoint
from sst_core.corpus import Corpus
from sst_core.fitting import fit_anny
from sst_core.frames import identity_frame
from sst_core.transfer import deposer_run


def _canonical_rmse(a, b) -> float:
    a, b = torch.as_tensor(a).double()[None], torch.as_tensor(b).double()[None]
    a, b = identity_frame(a).to_canonical(a), identity_frame(b).to_canonical(b)
    return float((a - b).pow(2).sum(-1).mean().sqrt())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--corpus", default="corpus")
    p.add_argument("--model", default="sst_core/assets/sst_pretrained.pt")
    p.add_argument("--count", type=int, default=4)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    corpus = Corpus(args.corpus)
    model = load_checkpoint(args.model).eval()
    faces = torch.as_tensor(np.asarray(corpus.faces))
    cases = []
    posed = corpus.eval_triplets("val_posed_identity", args.count)
    for k in range(args.count):
        cases.append(("posed identity", posed.identity[k], int(posed.target[k])))
    random = corpus.eval_triplets("val_random_pose", args.count)
    for k in range(args.count):
        cases.append(("random pose", random.pose[k], int(random.source[k])))
    fit_anny(cases[0][1].numpy(), corpus.config.topology, 5, 5)  # warm-up: builds anny's rig
    learnt_run = deposer_run(model)
    with torch.no_grad():
        model.depose(cases[0][1][None], faces, ramp=False, learnt=learnt_run)
    rows = {"learnt": [], "fit": []}
    print(f"{'mesh':<16} {'body':<10} {'learnt mm':>9} {'s':>6} {'fit mm':>8} {'s':>6}")
    for kind, mesh, body in cases:
        truth = corpus.neutral([body])[0].numpy()
        start = time.perf_counter()
        with torch.no_grad():
            learnt = model.depose(mesh[None], faces, ramp=False, learnt=learnt_run)[0].numpy()
        learnt_s = time.perf_counter() - start
        start = time.perf_counter()
        fitted = fit_anny(mesh.numpy(), corpus.config.topology).neutral
        fit_s = time.perf_counter() - start
        pair = (_canonical_rmse(learnt, truth), learnt_s), (_canonical_rmse(fitted, truth), fit_s)
        rows["learnt"].append(pair[0])
        rows["fit"].append(pair[1])
        name = corpus.identities[body].name
        print(
            f"{kind:<16} {name:<10} {pair[0][0] * 1000:9.2f} {learnt_s:6.2f} "
            f"{pair[1][0] * 1000:8.2f} {fit_s:6.2f}",
            flush=True,
        )
    for name, values in rows.items():
        errors, seconds = np.array(values).T
        rms = np.sqrt(np.mean(errors**2)) * 1000
        print(f"{name}: {rms:.2f} mm RMS, {seconds.mean():.2f} s a mesh")
    ratio = np.mean([s for _, s in rows["fit"]]) / np.mean([s for _, s in rows["learnt"]])
    print(f"the fit takes {ratio:.1f}x the learnt de-poser's time")
    sequence(corpus, args.frames)


def sequence(corpus: Corpus, count: int) -> None:
    """Consecutive frames fitted from scratch and from the frame before (module docstring)."""
    t = corpus.eval_triplets("val_unseen_motion", 1)
    body, motion = int(t.source[0]), int(t.motion[0])
    frames = list(range(count))
    poses = corpus.pose_frames([body] * count, [motion] * count, frames)
    truth = corpus.neutral([body])[0].numpy()
    name = corpus.identities[body].name
    print(f"\n{name} in {corpus.motions[motion]['name']}, frames 0 to {count - 1}")
    print(f"{'frame':<6} {'scratch mm':>10} {'s':>6} {'started mm':>10} {'s':>6} {'apart mm':>9}")
    rows, last = [], None
    for frame, pose in zip(frames, poses):
        mesh = identity_frame(pose.double()[None]).to_canonical(pose.double()[None])[0]
        mesh = mesh.numpy().astype(np.float32)
        start = time.perf_counter()
        cold = fit_anny(mesh, corpus.config.topology)
        cold_s = time.perf_counter() - start
        start = time.perf_counter()
        warm = fit_anny(mesh, corpus.config.topology, start=last) if last else cold
        warm_s = time.perf_counter() - start if last else cold_s
        last = warm
        row = (_canonical_rmse(cold.neutral, truth), cold_s, _canonical_rmse(warm.neutral, truth),
               warm_s, _canonical_rmse(cold.neutral, warm.neutral))  # fmt: skip
        rows.append(row)
        print(f"{frame:<6} {row[0] * 1000:10.2f} {row[1]:6.2f} {row[2] * 1000:10.2f} "
              f"{row[3]:6.2f} {row[4] * 1000:9.3f}", flush=True)  # fmt: skip
    cold_mm, cold_s, warm_mm, warm_s, apart = np.array(rows[1:]).T  # the frames after the first
    print(f"frames 1 on: from scratch {np.sqrt(np.mean(cold_mm**2)) * 1000:.2f} mm RMS, "
          f"{cold_s.mean():.2f} s a frame; started {np.sqrt(np.mean(warm_mm**2)) * 1000:.2f} mm, "
          f"{warm_s.mean():.2f} s; {apart.max() * 1000:.3f} mm apart at most; started from the "
          f"frame before takes {warm_s.mean() / cold_s.mean():.2f}x the time")  # fmt: skip


if __name__ == "__main__":
    main()
