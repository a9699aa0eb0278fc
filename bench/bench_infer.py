"""Inference speed by mesh resolution and batch size, with FLOPs and the fraction of peak.

What is timed is one ``Generator.deform`` call on a batch of frames with the identity's
style computed beforehand, under ``torch.no_grad`` in eval mode: the work
:func:`sst_core.transfer.transfer_stream` does per batch. Presets ``small`` (the shipped
model's) and ``paper``, random weights (speed does not depend on them), on the body
model's meshes at 615, 1,229 and 12,272 vertices.

FLOPs per frame are counted analytically from the config: every layer is a 1x1
convolution, so a frame costs ``V * sum(in * out)`` multiply-adds over the convolutions
that run per frame (the AdaIN gamma/beta convolutions run once per sequence and are
listed apart), times 2 for FLOPs; instance norms and activations are left out. The count
is checked against ``torch.utils.flop_counter.FlopCounterMode``. The machine's matmul peak
is a large ``torch.mm`` measured in the same run with the same thread count::

    python bench/bench_infer.py --repeats 3
"""

from __future__ import annotations

import argparse
import time

import torch
from harness import machine, measure

from sst_core.model import PRESETS, Generator, ModelConfig, centre_xy

VERTICES = (615, 1229, 12272)
BATCHES = (1, 4, 16)


def macs_per_vertex(config: ModelConfig) -> tuple:
    """``(per-frame multiply-adds, once-per-sequence style multiply-adds)`` per vertex."""
    enc = (3, *config.encoder)
    per_frame = sum(a * b for a, b in zip(enc, enc[1:]))
    stages = (config.encoder[-1], *config.decoder)
    per_frame += sum(a * b for a, b in zip(stages, stages[1:]))
    per_frame += sum(3 * c * c for c in config.decoder)  # conv1, conv2, shortcut per block
    per_frame += config.decoder[-1] * 3  # head
    style = sum(3 * 2 * 3 * c for c in config.decoder)  # 3 AdaINs x (gamma, beta) x 3 -> c
    return per_frame, style


def counted_flops(model: Generator, pose: torch.Tensor, style: list) -> int:
    """FLOPs of one ``deform`` as torch's flop counter sees them."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model.deform(pose, style)
    return counter.get_total_flops()


def matmul_peak(n: int = 2048, repeats: int = 5) -> float:
    """Measured FLOP/s of an ``n x n`` float32 ``torch.mm``."""
    a, b = torch.rand(n, n), torch.rand(n, n)
    return 2 * n**3 / measure(lambda: torch.mm(a, b), warmup=2, repeats=repeats)


def time_deform(model: Generator, pose, style, repeats: int, long_call_s: float) -> float:
    """Median seconds of ``deform``; a single timed call after warm-up when calls are long."""
    with torch.no_grad():
        start = time.perf_counter()
        model.deform(pose, style)  # warm-up
        first = time.perf_counter() - start
        n = 1 if first > long_call_s else repeats
        return measure(lambda: model.deform(pose, style), warmup=0, repeats=n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--long-call-s", type=float, default=4.0,
                        help="calls slower than this are timed once after warm-up")  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    from sst_core.body import PHENOTYPE_KEYS, TOPOLOGIES, Identity, get_body

    average = Identity("average", {k: 0.5 for k in PHENOTYPE_KEYS})
    meshes = {v: get_body(t).rest_vertices([average]) for t, v in TOPOLOGIES.items()}
    peak = matmul_peak()
    print(machine())
    print(f"matmul peak (2048^3 float32 torch.mm, {args.threads} thread(s)): "
          f"{peak / 1e9:.1f} GFLOP/s")  # fmt: skip
    for name in ("small", "paper"):
        per_frame, style = macs_per_vertex(PRESETS[name])
        print(
            f"{name}: {2 * per_frame / 1e6:.3f} MFLOP per vertex per frame "
            f"(+{2 * style / 1e3:.1f} kFLOP per vertex once per sequence for the style)"
        )
    print()
    header = (
        f"{'preset':<6} {'V':>7} {'batch':>5} {'ms/call':>9} {'ms/frame':>9} "
        f"{'GFLOP/frame':>11} {'GFLOP/s':>8} {'of peak':>8} {'x batch 1':>9}"
    )
    print(header)
    checked = False
    for name in ("small", "paper"):
        model = Generator(PRESETS[name]).eval()
        torch.nn.init.normal_(model.head.weight, std=0.01)
        per_frame, _ = macs_per_vertex(PRESETS[name])
        for v in VERTICES:
            identity = meshes[v][:1]  # (1, V, 3)
            with torch.no_grad():
                style = model.style(identity - centre_xy(identity))
            base = None
            for batch in BATCHES:
                pose = identity.expand(batch, -1, -1).contiguous()
                flops = 2 * per_frame * v  # per frame
                if not checked:
                    counted = counted_flops(model, pose, style) / batch
                    print(f"  (flop counter: {counted / 1e9:.4f} GFLOP/frame, analytic "
                          f"{flops / 1e9:.4f})")  # fmt: skip
                    checked = True
                seconds = time_deform(model, pose, style, args.repeats, args.long_call_s)
                per = seconds / batch
                base = base or per
                rate = flops / per
                print(f"{name:<6} {v:>7,} {batch:>5} {1e3 * seconds:>9.1f} {1e3 * per:>9.2f} "
                      f"{flops / 1e9:>11.3f} {rate / 1e9:>8.1f} {rate / peak:>7.1%} "
                      f"{base / per:>8.2f}x", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
