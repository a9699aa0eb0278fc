"""Inference speed of ``Generator.deform`` against ``sst_core.inference.fast_deform``.

The last table times the shipped model (a :class:`sst_core.residual.BaseResidual`, whose
network the fused path also runs) the same way, on a real anny frame with its base.

What is timed is one call on a batch of frames with the identity's style computed
beforehand, under ``torch.no_grad`` in eval mode: the work
:func:`sst_core.transfer.transfer_stream` does per batch. The shipped preset (``small``),
random weights with a non-zero head (speed does not depend on them), 12,272 vertices,
centred random inputs with the config's input channels; batch 1 and 4, 1 and 2 threads.
Old and new are timed round-robin in the same process (``measure_interleaved``), so
their ratio compares like with like on a shared machine; the best of the repeats is
reported (the least disturbed run), the median beside it.

Limits, measured in the same run with the same thread count:

- **matmul peak**: the best FLOP/s of a few float32 ``torch.mm`` shapes: 2048^3 (the
  figure this bench used to call the peak) and the model's own widest layer,
  ``(256, 256) @ (256, N)``, which runs faster here because its operands stay in cache.
- **memory bandwidth**: a 256 MiB tensor copy (bytes read + bytes written per second),
  and a 12 MiB one (a whole-mesh activation, ``(256, 12272)``, which fits the L3).

FLOPs per frame are counted analytically (every layer is a 1x1 convolution:
``2 V sum(in * out)``; norms and activations left out) and checked against
``torch.utils.flop_counter.FlopCounterMode``. Bytes per frame: for ``deform``, the sum
over the ATen ops it runs of the bytes of their tensor operands and results (every one
a whole-mesh tensor, so each op streams them through memory); for ``fast_deform`` the
same count splits into the whole-mesh tensors (which must cross memory) and chunk
tiles (which stay in cache). Each row prints the fraction of the peak its FLOP rate
reaches and the fraction of the copy bandwidth its whole-mesh byte rate reaches::

    python bench/bench_infer.py --repeats 3
"""

from __future__ import annotations

import argparse
import statistics

import torch
from harness import interleaved_times, machine, measure
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten

from sst_core.inference import CHUNK, fast_deform
from sst_core.model import PRESETS, Generator, ModelConfig

N_VERTICES = 12272
BATCHES = (1, 4)
VIEWS = {"view", "_unsafe_view", "slice", "select", "transpose", "t", "permute", "expand",
         "unsqueeze", "squeeze", "as_strided", "alias", "reshape", "detach", "split",
         "unbind", "narrow", "lift_fresh"}  # fmt: skip


def macs_per_vertex(config: ModelConfig) -> tuple:
    """``(per-frame multiply-adds, once-per-sequence style multiply-adds)`` per vertex."""
    enc = (config.in_channels, *config.encoder)
    per_frame = sum(a * b for a, b in zip(enc, enc[1:]))
    stages = (config.encoder[-1], *config.decoder)
    per_frame += sum(a * b for a, b in zip(stages, stages[1:]))
    per_frame += sum(3 * c * c for c in config.decoder)  # conv1, conv2, shortcut per block
    per_frame += config.decoder[-1] * 3  # head
    style = sum(3 * 2 * config.in_channels * c for c in config.decoder)  # 3 AdaINs x (g, b)
    return per_frame, style


def counted_flops(fn) -> int:
    """FLOPs of ``fn()`` as torch's flop counter sees them."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


class ByteCounter(TorchDispatchMode):
    """Sum of operand and result bytes of every data-moving ATen op, split by storage.

    A tensor (or view) on a storage of at least ``whole`` float32 elements, a whole-mesh
    tensor, counts as memory traffic; one on a smaller storage (a chunk tile, a weight)
    as cache traffic. A chunk just written and read back at once counts twice, so the
    memory figure is an upper bound. An ``out=`` argument counts once, as a result; an
    in-place op's ``self`` twice (read, written).
    """

    def __init__(self, whole: int):
        super().__init__()
        self.whole, self.memory, self.cache = whole, 0, 0

    def _count(self, tensors) -> None:
        for t in tensors:
            if isinstance(t, torch.Tensor):
                n = t.numel() * t.element_size()
                if t.untyped_storage().nbytes() >= 4 * self.whole:
                    self.memory += n
                else:
                    self.cache += n

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if func.overloadpacket.__name__.rstrip("_") not in VIEWS:
            inputs = dict(kwargs)
            inputs.pop("out", None)
            self._count(tree_flatten((args, inputs))[0])
            self._count(tree_flatten(out)[0])
        return out


def count_bytes(fn, whole: int) -> tuple:
    """``(memory bytes, cache bytes)`` the ops of ``fn()`` read and write."""
    with torch.no_grad(), ByteCounter(whole) as counter:
        fn()
    return counter.memory, counter.cache


def matmul_peak(repeats: int) -> dict:
    """Measured FLOP/s of a few float32 ``torch.mm`` shapes, ``{name: FLOP/s}``."""
    shapes = {"2048^3": (2048, 2048, 2048), "256x256x2048": (256, 256, 2048),
              f"256x256x{N_VERTICES}": (256, 256, N_VERTICES)}  # fmt: skip
    rates = {}
    for name, (m, k, n) in shapes.items():
        a, b = torch.rand(m, k), torch.rand(k, n)
        rates[name] = 2 * m * k * n / measure(lambda: torch.mm(a, b), warmup=2, repeats=repeats)
    return rates


def copy_bandwidth(n_bytes: int, repeats: int) -> float:
    """Bytes per second (read + written) of copying a float32 tensor of ``n_bytes``."""
    src = torch.rand(n_bytes // 4)
    dst = torch.empty_like(src)
    return 2 * n_bytes / measure(lambda: dst.copy_(src), warmup=1, repeats=repeats)


def best_and_median(fns: dict, repeats: int) -> dict:
    """``{name: (min s, median s)}`` of ``fns``, timed round-robin after one warm-up each."""
    times = interleaved_times(fns, warmup=1, repeats=repeats)
    return {name: (min(t), statistics.median(t)) for name, t in times.items()}


def random_model(config: ModelConfig) -> Generator:
    """A generator with random weights and a non-zero head (a zero head outputs the input)."""
    model = Generator(config).eval()
    torch.nn.init.normal_(model.head.weight, std=0.01)
    torch.nn.init.normal_(model.head.bias, std=0.01)
    return model


def centred_inputs(config: ModelConfig, n_items: int, n_verts: int) -> torch.Tensor:
    """Canonical-frame-like inputs ``(B, V, C_in)``: body-sized, centred, unit normals."""
    x = (torch.rand(n_items, n_verts, 3) - 0.5) * torch.tensor([0.6, 0.3, 1.7])
    if config.normals:
        n = torch.nn.functional.normalize(torch.randn(n_items, n_verts, 3), dim=-1)
        x = torch.cat([x, n], dim=-1)
    return x


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--preset", default="small")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    config = PRESETS[args.preset]
    model = random_model(config)
    identity = centred_inputs(config, 1, N_VERTICES)
    with torch.no_grad():
        style = model.style(identity)  # once per sequence, not timed
    poses = centred_inputs(config, max(BATCHES), N_VERTICES)
    per_frame, style_macs = macs_per_vertex(config)
    flops = 2 * per_frame * N_VERTICES  # per frame

    print(machine().rsplit(",", 1)[0])
    print(f"preset {args.preset} (in_channels {config.in_channels}), {N_VERTICES:,} vertices, "
          f"fast_deform chunk {CHUNK}")  # fmt: skip
    counted = counted_flops(lambda: model.deform(poses[:1], style))
    print(f"FLOPs/frame: {flops / 1e9:.3f} GFLOP analytic ({2 * per_frame / 1e6:.3f} MFLOP per "
          f"vertex; flop counter {counted / 1e9:.3f}); style once per sequence "
          f"{2 * style_macs * N_VERTICES / 1e9:.3f} GFLOP")  # fmt: skip
    whole = N_VERTICES * min(config.decoder)  # the smallest whole-mesh activation
    old_mem, old_cache = count_bytes(lambda: model.deform(poses[:1], style), whole)
    new_mem, new_cache = count_bytes(lambda: fast_deform(model, poses[:1], style), whole)
    print(f"bytes/frame: deform {old_mem / 1e6:.0f} MB in whole-mesh tensors "
          f"(+{old_cache / 1e6:.1f} MB small); fast_deform {new_mem / 1e6:.0f} MB in "
          f"whole-mesh tensors (upper bound) + {new_cache / 1e6:.0f} MB in chunk tiles "
          f"(cache)")  # fmt: skip
    with torch.no_grad():
        diff = max(
            (fast_deform(model, poses[:b], style) - model.deform(poses[:b], style)).abs().max()
            for b in BATCHES
        )
    print(f"max |fast_deform - deform|: {diff:.2e} m (random weights)")
    print()
    for threads in args.threads:
        torch.set_num_threads(threads)
        peaks = matmul_peak(args.repeats)
        peak = max(peaks.values())
        bw = copy_bandwidth(256 * 2**20, args.repeats)
        bw_l3 = copy_bandwidth(N_VERTICES * 256 * 4, max(args.repeats, 5))
        print(f"{threads} thread(s): matmul " + ", ".join(
            f"{k} {v / 1e9:.0f}" for k, v in peaks.items()
        ) + f" GFLOP/s -> peak {peak / 1e9:.0f}; copy bandwidth 256 MiB {bw / 1e9:.1f} GB/s, "
            f"12 MiB {bw_l3 / 1e9:.1f} GB/s")  # fmt: skip
        print(f"  roofline per frame: {1e3 * flops / peak:.1f} ms of matmul at peak; "
              f"{1e3 * new_mem / bw:.1f} ms (new) / {1e3 * old_mem / bw:.1f} ms (old) of "
              f"whole-mesh traffic at the 256 MiB copy rate")  # fmt: skip
        print(f"  {'batch':>5} {'path':<12} {'ms/frame':>9} {'(median)':>9} {'GFLOP/s':>8} "
              f"{'of peak':>8} {'GB/s':>6} {'of copy':>8} {'new/old':>8}")  # fmt: skip
        for batch in BATCHES:
            pose = poses[:batch]
            with torch.no_grad():
                timed = best_and_median(
                    {"deform": lambda: model.deform(pose, style),
                     "fast_deform": lambda: fast_deform(model, pose, style)},
                    args.repeats,
                )  # fmt: skip
            for name, (best, median) in timed.items():
                per, mem = best / batch, new_mem if name == "fast_deform" else old_mem
                ratio = timed["deform"][0] / best
                print(f"  {batch:>5} {name:<12} {1e3 * per:>9.1f} {1e3 * median / batch:>9.1f} "
                      f"{flops / per / 1e9:>8.1f} {flops / per / peak:>7.0%} "
                      f"{mem / per / 1e9:>6.1f} {mem / per / bw:>7.0%} {ratio:>7.2f}x",
                      flush=True)  # fmt: skip

    shipped(args.repeats, args.threads)


def shipped(repeats: int, threads: list) -> None:
    """The shipped model (a BaseResidual): deform against fast_deform on a real frame.

    Its inputs carry the base (21 channels, :meth:`BaseResidual.with_base`), computed
    once beforehand as the style is; what is timed is the network's part of a frame.
    """
    from sst_core.body import Identity, get_body
    from sst_core.checkpoint import load_checkpoint
    from sst_core.frames import canonical_inputs, pose_frame
    from sst_core.transfer import prepare_identity, pretrained_path

    model = load_checkpoint(pretrained_path()).eval()
    body = get_body()
    rest = body.rest_shape([Identity("probe", {"weight": 0.8, "height": 0.3})])
    rotvecs = 0.3 * torch.randn(max(BATCHES), body.n_bones, 3)
    pose = body.pose(rest, rotvecs, torch.zeros(max(BATCHES), 3))
    reference = body.neutral_vertices([Identity("reference", {})])
    prepared = prepare_identity(model, reference, body.faces)
    with torch.no_grad():
        inputs = canonical_inputs(pose, pose_frame(pose, prepared.canonical), prepared.faces)
        inputs = model.with_base(inputs, prepared.canonical, prepared.faces)
        diff = fast_deform(model, inputs, prepared.style) - model.deform(inputs, prepared.style)
    print(f"\nshipped model ({type(model).__name__}, {pretrained_path().name}), "
          f"{inputs.shape[1]:,} vertices, random anny poses: max |fast_deform - deform| "
          f"{diff.abs().max():.2e} m")  # fmt: skip
    for count in threads:
        torch.set_num_threads(count)
        print(f"  {count} thread(s)  batch  path          ms/frame  (median)  new/old")
        for batch in BATCHES:
            frames = inputs[:batch]
            with torch.no_grad():
                timed = best_and_median(
                    {"deform": lambda: model.deform(frames, prepared.style),
                     "fast_deform": lambda: fast_deform(model, frames, prepared.style)},
                    repeats,
                )  # fmt: skip
            for name, (best, median) in timed.items():
                print(f"  {'':<11} {batch:>5}  {name:<12} {1e3 * best / batch:>9.1f} "
                      f"{1e3 * median / batch:>9.1f} {timed['deform'][0] / best:>7.2f}x",
                      flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
