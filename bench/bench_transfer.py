"""A sequence's cost: the body prepared once per sequence against today's per-frame fit.

For 1, 8 and 60 frames of the demo (an unseen identity, a held-out motion) at 12,272
vertices (anny's ``notoes``: the base fits anny) and at 49,082 (the same meshes split
once by edge midpoints: a template the model never saw, no fit), each path runs in a
fresh process of its own, so that its peak memory is its own:

- ``sequence``: :func:`sst_core.transfer.transfer_stream`'s default: the identity and the
  moving body (from frame 0) prepared once, every frame reading them;
- ``per-frame``: ``per_frame=True``: every frame de-posed on its own (on anny's topology
  anny fitted to each frame, warm-started from the frame before: the path before).

Printed per row: the sequence's one-off cost (identity and body), the cost of each
further frame, the total per frame, the peak resident memory of the process, and the
ratio of the per-frame path's total per frame to the sequence path's. ``--accuracy``
also prints both paths' RMSE against the ground truth; ``--invariance`` instead moves
and turns the demo's identity and first 6 frames and prints how far the output moves
beyond the same shift or turn (max over vertices); ``--dense`` times, at 49,082 vertices,
the network on its spread subset (:class:`sst_core.inference.NetworkSubset`, the default)
against the whole mesh and prints how far apart their outputs are::

    OMP_NUM_THREADS=2 python bench/bench_transfer.py --threads 2 [--per-frame-max 8]

``--per-frame-max`` caps the frames the per-frame path runs (it takes seconds a frame);
its per-frame cost is then extrapolated to the row's frame count and marked ``*``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import torch

SIZES = ("12k", "49k")
FRAMES = (1, 8, 60)


def demo_meshes(size: str) -> tuple:
    """``(identity (V, 3), frames (60, V, 3), gt (60, V, 3), faces)`` of the demo."""
    from sst_core.demo import demo_arrays, ensure_demo

    d = demo_arrays(ensure_demo())
    meshes = (d["identity"], d["seq"], d["gt"], d["faces"])
    if size == "12k":
        return meshes
    import trimesh

    def split(vertices):  # midpoint subdivision: the same new faces for every mesh
        return trimesh.remesh.subdivide(vertices, d["faces"])

    faces = split(d["identity"])[1]
    identity = split(d["identity"])[0].astype(np.float32)
    frames = np.stack([split(v)[0] for v in d["seq"]]).astype(np.float32)
    gt = np.stack([split(v)[0] for v in d["gt"]]).astype(np.float32)
    return identity, frames, gt, faces


def run_one(size: str, path: str, n_frames: int, threads: int) -> dict:
    """In this process: one path on ``n_frames`` frames; what it cost."""
    torch.set_num_threads(threads)
    from sst_core.transfer import deform_world, load_pretrained, prepare_identity, prepare_source

    identity, frames, gt, faces = demo_meshes(size)
    frames, gt = frames[:n_frames], gt[:n_frames]
    model = load_pretrained().eval()
    start = time.perf_counter()
    with torch.no_grad():
        prepared = prepare_identity(model, torch.as_tensor(identity)[None], faces)
        source = None
        if path == "sequence":
            source = prepare_source(model, torch.as_tensor(frames[:1]), prepared)
        once = time.perf_counter() - start
        out = np.empty_like(frames)
        start = time.perf_counter()
        for t in range(0, n_frames, 8):
            pose = torch.as_tensor(frames[t : t + 8])
            out[t : t + 8] = deform_world(model, pose, prepared, source).numpy()
        each = (time.perf_counter() - start) / n_frames
    rmse = float(np.sqrt(((out - gt) ** 2).sum(-1).mean(-1)).mean()) * 1000
    return {"once_s": once, "frame_s": each, "rmse_mm": rmse}


def measure(size: str, path: str, n_frames: int, threads: int) -> dict:
    """:func:`run_one` in a fresh process: its result and its peak memory."""
    cmd = [sys.executable, __file__, "--child", size, path, str(n_frames), str(threads)]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    out = child.stdout.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed with status {child.returncode}")
    result = json.loads(out.strip().splitlines()[-1])
    result["peak_gb"] = usage.ru_maxrss / 2**20  # ru_maxrss is in KiB on Linux
    return result


def invariance(n_frames: int = 6) -> None:
    """The demo's identity and first frames moved and turned: the output's change beyond it."""
    import roma

    from sst_core.transfer import load_pretrained, transfer

    identity, frames, _, faces = demo_meshes("12k")
    frames = frames[:n_frames]
    plain = transfer(load_pretrained(), identity, frames, faces=faces)
    turn = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, np.pi / 2])).numpy()
    cases = {
        "moved (0.5, -1.2, 0.3) m": (np.eye(3), np.array([0.5, -1.2, 0.3])),
        "moved (-2.0, 0.7, -0.9) m": (np.eye(3), np.array([-2.0, 0.7, -0.9])),
        "turned 90 deg about Z": (turn, np.zeros(3)),
    }
    for name, (rotation, shift) in cases.items():
        # frames and identity moved alike; the identity's own place would not matter
        out = transfer(load_pretrained(), identity @ rotation.T + shift,
                       frames @ rotation.T + shift, faces=faces)
        beyond = np.linalg.norm(out - (plain @ rotation.T + shift), axis=-1).max() * 1000
        print(f"{name:<28} output change beyond it, max over vertices: {beyond:.4f} mm",
              flush=True)


def dense(n_frames: int = 16, rounds: int = 2) -> None:
    """At 49,082 vertices: the network on its spread subset against the whole mesh.

    One process, the two alternated ``rounds`` times over the same ``n_frames`` frames
    (the sequence path); prints each one's cost per frame, the ratio, and how far the
    subset's output is from the whole network's (RMS and max over vertices).
    """
    from sst_core.transfer import deform_world, load_pretrained, prepare_identity, prepare_source

    identity, frames, gt, faces = demo_meshes("49k")
    frames, gt = frames[:n_frames], gt[:n_frames]
    model = load_pretrained().eval()
    with torch.no_grad():
        ident = torch.as_tensor(identity)[None]
        ways = {"subset": prepare_identity(model, ident, faces),
                "whole": prepare_identity(model, ident, faces, network_vertices=len(identity))}
        source = prepare_source(model, torch.as_tensor(frames[:1]), ways["subset"])
        print(f"49,082 vertices; the network reads {len(ways['subset'].network.subset):,} of them")
        times, outs = {"subset": [], "whole": []}, {}
        for _ in range(rounds):
            for name, prepared in ways.items():
                start = time.perf_counter()
                outs[name] = np.concatenate([
                    deform_world(model, torch.as_tensor(frames[t : t + 8]), prepared, source)
                    .numpy() for t in range(0, n_frames, 8)
                ])  # fmt: skip
                times[name].append((time.perf_counter() - start) / n_frames)
    for name in times:
        rmse = np.sqrt(((outs[name] - gt) ** 2).sum(-1).mean(-1)).mean() * 1000
        print(f"{name:<7} {min(times[name]):.3f} s/frame (best of {rounds}), "
              f"RMSE to the ground truth {rmse:.2f} mm")
    gap = np.linalg.norm(outs["subset"] - outs["whole"], axis=-1) * 1000
    print(f"whole / subset: {min(times['whole']) / min(times['subset']):.2f}x; subset against "
          f"whole: RMS {np.sqrt((gap**2).mean()):.3f} mm, max {gap.max():.3f} mm")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--sizes", default=",".join(SIZES))
    p.add_argument("--frames", default=",".join(map(str, FRAMES)))
    p.add_argument("--per-frame-max", type=int, default=None,
                   help="run the per-frame path on at most this many frames (extrapolated)")
    p.add_argument("--accuracy", action="store_true", help="print RMSE against the ground truth")
    p.add_argument("--invariance", action="store_true",
                   help="only: the demo moved and turned, the output's change beyond it")
    p.add_argument("--dense", action="store_true",
                   help="only: at 49k vertices, the network on its subset against the whole")
    p.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.dense:
        torch.set_num_threads(args.threads)
        dense()
        return
    if args.invariance:
        torch.set_num_threads(args.threads)
        invariance()
        return
    if args.child:
        size, path, n, threads = args.child
        print(json.dumps(run_one(size, path, int(n), int(threads))))
        return
    from harness import machine

    torch.set_num_threads(args.threads)
    print(machine())
    head = (f"{'size':<5} {'frames':>6}  {'path':<9} {'once s':>8} {'frame s':>8} "
            f"{'total s/frame':>13} {'peak GB':>8} {'ratio':>6}")
    if args.accuracy:
        head += f" {'RMSE mm':>8}"
    print(head)
    for size in args.sizes.split(","):
        for n in map(int, args.frames.split(",")):
            rows = {}
            for path in ("sequence", "per-frame"):
                ran = n if path == "sequence" or not args.per_frame_max else min(
                    n, args.per_frame_max)
                r = measure(size, path, ran, args.threads)
                r["total"] = r["once_s"] / n + r["frame_s"]
                r["mark"] = "*" if ran < n else " "
                rows[path] = r
            for path, r in rows.items():
                ratio = r["total"] / rows["sequence"]["total"]
                line = (f"{size:<5} {n:>6}  {path:<9} {r['once_s']:>8.2f} {r['frame_s']:>8.3f}"
                        f"{r['mark']}{r['total']:>12.3f} {r['peak_gb']:>8.2f} {ratio:>5.1f}x")
                if args.accuracy:
                    line += f" {r['rmse_mm']:>8.2f}"
                print(line, flush=True)


if __name__ == "__main__":
    main()
