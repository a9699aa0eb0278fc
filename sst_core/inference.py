r"""A faster ``Generator.deform`` for inference: same outputs, fewer passes over memory.

:func:`fast_deform` computes what :meth:`sst_core.model.Generator.deform` computes (equal
within float32 rounding) from the same weights and the same ``style``, with the network
rewritten by exact identities so that less element-wise work is left between the
matrix products:

- **One frame at a time, the model's layout, plain products.** A frame's activations
  are ``(C, V)``, so instance norm statistics reduce along contiguous rows and the
  style's modulations are read in place; each 1x1 convolution of a chunk is one
  ``torch.mm`` of ``(C_out, C_in)`` by ``(C_in, v)`` written straight into its
  destination (``out=``), with no bias pass. Frames of a batch run one after the other:
  one frame's tensors stay in the cache, a batch's do not, and batching buys nothing
  else on a CPU (the old path is slower per frame at batch 4 than at batch 1).
- **No decoder biases.** Instance normalisation removes any per-channel constant, so
  the biases of the stage convolutions and of each block's first convolution vanish, and
  the biases of a block's output convolutions (``conv2``, ``conv_s``) vanish in the next
  stage's normalisation. Only the last block's reach the head; they are folded into the
  head's bias: ``b_head + W_head (b_2 + b_s)``.
- **One normalisation per stage input.** Each stage's convolution output ``y`` goes
  through ``IN`` and then, inside the block, through ``IN`` again (``norm1`` and
  ``norm_s`` read the same tensor). ``IN(y)`` has mean 0 and variance ``v / (v + eps)``,
  so ``IN(IN(y)) = (y - mu) * r`` with ``r = 1 / sqrt(v + eps) / sqrt(v / (v + eps) +
  eps)``: one set of statistics, one pass, shared by both AdaINs.
- **Lean element-wise steps.** The normalisation is one multiply-add with per-channel
  coefficients, ``IN(x) * scale + shift`` another, both into preallocated chunk buffers;
  the ReLUs are in place, ``conv2`` accumulates onto the shortcut's output with
  ``addmm_``, and the statistics are sums gathered chunk by chunk while each chunk is
  still in the cache (``torch.var_mean`` on a whole tensor is ten times slower than a
  sum on this CPU build).
- **Vertex chunks.** Between two instance-norm statistics, all the work (normalise,
  modulate, ReLU, the products, the next stage's convolution; the whole encoder) runs
  over chunks of vertices small enough to stay in the core's cache, instead of
  streaming whole tensors through memory between steps. Per stage only three tensors
  of ``(B, C, V)`` are written: the stage input, ``conv1``'s output and the block's
  output, which the statistics need whole.

The statistics are the only whole-mesh quantities, as in the model, so the result does
not depend on the chunk size (beyond rounding).

The shipped model, a :class:`sst_core.residual.BaseResidual`, runs the same network
with 21 input channels and reads two more things from it: the mean of the encoder's
output (its placement MLP's input, summed chunk by chunk as the encoder runs) and the
anchor's logit per vertex (a 1x1 convolution of the last block's output, taken from each
chunk beside the head, its bias folded as the head's is). :func:`fast_deform` then
assembles its output as :meth:`~sst_core.residual.BaseResidual.deform` does: offsets
turned by each vertex's rotation, the base, the placement shift and the anchor.

**Dense meshes.** Past :data:`NETWORK_VERTICES` vertices a residual model's network reads
at most that many, spread evenly over the mesh (:class:`NetworkSubset`), as training reads
subsets of 512: every per-vertex step is per vertex, and the instance-norm statistics, the
encoder's mean and the anchor are means over the vertices read. Every other vertex takes
the correction (output minus base) of its nearest read vertex along the mesh's edges, and
the model then diffuses the correction over 7 cm
(:meth:`~sst_core.residual.BaseResidual.smooth_correction`), so the network's cost stops
growing with the mesh. On the demo split to 49,082 vertices (11,359 read) the output is
within 0.26 mm RMS of the whole network's (``bench/bench_transfer.py --dense``).

``torch.compile`` does work on this CPU build (inductor and gcc), but it took 30 s to
compile one element-wise AdaIN chain, and the fused kernel ran no faster than the same
chain as the preallocated eager kernels used here; so it is not used.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from scipy.sparse.csgraph import dijkstra

from sst_core.model import Generator
from sst_core.residual import BaseResidual, ResidualStyle, input_channels
from sst_core.topology import faces_digest

CHUNK = 2048  # vertices per chunk: measured best of 1024-4096 (bench/bench_infer.py)
# a residual model reads at most this many vertices of a mesh (module docstring)
NETWORK_VERTICES = 16_384
_SUBSETS = {}  # (faces digest, V, size) -> (subset, nearest): a topology's NetworkSubset


def _spread_subset(graph, size: int) -> np.ndarray:
    """At most ``size`` vertices of a mesh's edge ``graph``, spread evenly, ascending.

    ``graph``: a sparse ``(V, V)`` CSR matrix whose pattern is the mesh's symmetric
    adjacency (its values are not read).

    Vertices are visited in a fixed random order; each one not yet blocked is taken and
    blocks every vertex within ``hops`` edges of it (a maximal independent set at one hop:
    about a quarter of a triangle mesh's vertices, none two adjacent, every other one next
    to one taken). ``hops`` grows from 1 until at most ``size`` are taken. Spread evenly,
    they estimate the smoothed correction with half the scatter of as many drawn at random.
    """
    n = graph.shape[0]
    order = np.random.default_rng(0).permutation(n)
    ind, ptr = graph.indices, graph.indptr
    hops = 1
    while True:
        blocked = np.zeros(n, dtype=bool)
        taken = []
        for v in order:
            if blocked[v]:
                continue
            taken.append(v)
            ring = np.array([v])
            for _ in range(hops):
                ring = np.unique(np.concatenate([ind[ptr[u] : ptr[u + 1]] for u in ring]))
            blocked[ring] = True
            blocked[v] = True
        if len(taken) <= size:
            return np.sort(np.asarray(taken, dtype=np.int64))
        hops += 1


@dataclasses.dataclass
class NetworkSubset:
    """The vertices a residual model's network reads of a dense mesh, and its style there.

    Attributes
    ----------
    subset : torch.Tensor
        ``(S,)`` int64, ascending: the vertices read.
    nearest : torch.Tensor
        ``(V,)`` int64: for every vertex, the position in ``subset`` of the read vertex
        fewest edges away (itself where it is read).
    style : ResidualStyle
        The identity's style (:meth:`~sst_core.residual.BaseResidual.style`) of its
        vertices at ``subset`` alone.
    """

    subset: torch.Tensor
    nearest: torch.Tensor
    style: ResidualStyle

    @classmethod
    def build(cls, model, faces, identity_inputs: torch.Tensor, size: int = NETWORK_VERTICES):
        """The subset for a mesh of ``faces``, or None: not a residual model, or ``V <= size``.

        The subset (:func:`_spread_subset`) is chosen once per topology (cached by its
        faces) from the faces alone, so a moved or turned mesh reads the same vertices.
        The identity's style is computed from its canonical inputs ``(B, V, C_in)`` at
        the subset alone: its modulations there, and its pooled code over those vertices
        (training pools 512).
        """
        n_vertices = identity_inputs.shape[1]
        if type(model) is not BaseResidual or faces is None or n_vertices <= size:
            return None
        faces = torch.as_tensor(faces, dtype=torch.int64)
        key = (faces_digest(faces.cpu().numpy()), n_vertices, size)
        if key not in _SUBSETS:
            # the mesh's edges: the pattern of its base's 1-ring mean (factorised for the base)
            graph = model.transfer_for(faces, n_vertices).neighbour_mean
            subset = _spread_subset(graph, size)
            # every vertex is within the blocked hops of one read (each piece has one)
            _, _, sources = dijkstra(
                graph, directed=False, indices=subset, unweighted=True, min_only=True,
                return_predecessors=True,
            )  # fmt: skip
            nearest = np.searchsorted(subset, sources)
            _SUBSETS[key] = (torch.as_tensor(subset), torch.as_tensor(nearest))
        subset, nearest = _SUBSETS[key]
        return cls(subset, nearest, model.style(identity_inputs.index_select(1, subset)))

    def deform(self, model: BaseResidual, pose_in: torch.Tensor) -> torch.Tensor:
        """:func:`fast_deform` of the whole meshes ``(B, V, C_in)``, the network on the subset."""
        c = model.config.in_channels
        base = pose_in[..., c : c + 3]
        read = pose_in.index_select(1, self.subset)
        out = fast_deform(model, read, self.style)
        return base + (out - read[..., c : c + 3]).index_select(1, self.nearest)


def _w(conv: torch.nn.Conv1d) -> torch.Tensor:
    """The ``(C_out, C_in)`` matrix of a 1x1 convolution (a view)."""
    return conv.weight[:, :, 0]


class _Moments:
    """A ``(C, V)`` convolution output written chunk by chunk, and its per-channel moments.

    The tensor is stored less a per-channel shift, the mean of its first chunk, which
    instance normalisation removes anyway; so the sums of the stored values and of
    their squares give the variance without catastrophic cancellation, and need no
    centring pass. Each chunk's sums are taken while it is still in the cache, in
    float32 over one chunk; the totals over chunks in float64.
    """

    def __init__(self, channels: int, n_chunks: int, like: torch.Tensor):
        self.shift = None  # (C, 1), set by the first chunk
        self.sums = like.new_empty(2, channels, n_chunks)  # sums, norms per chunk
        self.count = 0

    def product(self, weight: torch.Tensor, x: torch.Tensor, out: torch.Tensor, k: int):
        """``out = weight @ x - shift`` for chunk ``k`` (in order), its sums kept; ``out``."""
        if self.shift is None:
            torch.mm(weight, x, out=out)
            self.shift = out.mean(dim=1, keepdim=True)  # (C, 1)
            out.sub_(self.shift)
        else:
            torch.addmm(self.shift, weight, x, beta=-1, out=out)
        torch.sum(out, dim=1, out=self.sums[0, :, k])
        torch.linalg.vector_norm(out, dim=1, out=self.sums[1, :, k])
        self.count += out.shape[1]
        return out

    def coefficients(self, eps: float, twice: bool) -> tuple:
        """``(rate, offset)``, each ``(C, 1)``, with ``IN(y) = stored * rate + offset``.

        With ``twice``, those of ``IN(IN(y))`` (module docstring).
        """
        sums = self.sums.double()
        m = sums[0].sum(dim=1, keepdim=True) / self.count  # (C, 1): E[d]
        var = ((sums[1] ** 2).sum(dim=1, keepdim=True) / self.count - m * m).clamp_min_(0.0)
        rate = torch.rsqrt(var + eps)
        if twice:  # IN(y) has mean 0 and variance var / (var + eps)
            rate = rate * torch.rsqrt(var * rate * rate + eps)
        return rate.to(self.sums.dtype), (-m * rate).to(self.sums.dtype)


def _affine(out, x, scale, shift) -> torch.Tensor:
    """``x * scale + shift`` into ``out`` (two kernels: ``addcmul`` is 2x slower here)."""
    return torch.mul(x, scale, out=out).add_(shift)


def _adain_relu(out, normalised, modulation: tuple, sl: slice) -> torch.Tensor:
    """``relu(normalised * scale + shift)`` into ``out (C, v)`` for the chunk ``sl``."""
    scale, shift = modulation
    return _affine(out, normalised, scale[:, sl], shift[:, sl]).relu_()


@torch.no_grad()
def fast_deform(model: Generator, pose_in: torch.Tensor, style, chunk: int = CHUNK):
    """``model.deform(pose_in, style)``, faster (module docstring).

    Parameters
    ----------
    model : Generator
        The network, a :class:`~sst_core.model.Generator` or a
        :class:`~sst_core.residual.BaseResidual` (its weights are read, never changed).
    pose_in : torch.Tensor
        Canonical posed inputs ``(B, V, C_in)``; for a ``BaseResidual``, with the base
        appended (``(B, V, 21)``, :meth:`~sst_core.residual.BaseResidual.with_base`).
    style : list or ResidualStyle
        ``model.style(identity_in)`` for ``B`` identities or one (broadcast).
    chunk : int
        Vertices per chunk of the element-wise work; the result does not depend on it
        beyond rounding.

    Returns
    -------
    torch.Tensor
        ``(B, V, 3)``, as ``model.deform`` returns.

    Raises
    ------
    TypeError
        For another subclass of :class:`~sst_core.model.Generator` (its ``deform``
        differs).
    ValueError
        If ``pose_in`` does not have the model's input channels, or ``chunk < 1``.

    Examples
    --------
    >>> from sst_core.model import PRESETS
    >>> g = Generator(PRESETS["tiny"]).eval()
    >>> pose, identity = torch.rand(2, 50, 3), torch.rand(2, 50, 3)
    >>> style = g.style(identity)
    >>> torch.allclose(fast_deform(g, pose, style), g.deform(pose, style), atol=1e-6)
    True
    """
    residual = type(model) is BaseResidual
    if type(model) is not Generator and not residual:
        raise TypeError(
            f"fast_deform computes Generator.deform; a {type(model).__name__} has its own deform"
        )
    channels = input_channels(model.config) if residual else model.config.in_channels
    if pose_in.ndim != 3 or pose_in.shape[2] != channels:
        raise ValueError(f"pose_in must be (B, V, {channels}), got {tuple(pose_in.shape)}")
    if chunk < 1:
        raise ValueError(f"chunk must be positive, got {chunk}")
    modulations = style.modulations if residual else style
    # one item at a time: a frame's tensors fit in the cache, a batch's do not
    out = []
    for b in range(pose_in.shape[0]):
        item = [
            tuple(tuple(m[b if m.shape[0] > 1 else 0] for m in pair) for pair in block)
            for block in modulations
        ]
        head, encoded, logits = _network(model, pose_in[b].t(), item, chunk, residual)
        local = head.tanh_().mul_(model.config.output_scale).t()  # (V, 3)
        if not residual:
            out.append(pose_in[b, :, :3] + local)
            continue
        code = style.code[b if style.code.shape[0] > 1 else 0]
        out.append(_assemble(model, pose_in[b], local, encoded, logits, code))
    return torch.stack(out)  # (B, V, 3)


def _assemble(model: BaseResidual, inputs, local, encoded, logits, code) -> torch.Tensor:
    """One item's :meth:`BaseResidual.deform` from its network's parts, ``(V, 3)``."""
    c = model.config.in_channels
    base = inputs[:, c : c + 3]
    rotation = inputs[:, 2 * c : 2 * c + 9].unflatten(-1, (3, 3))  # (V, 3, 3)
    offsets = (rotation @ local[..., None])[..., 0]
    weights = torch.softmax(logits, dim=0)  # (V,)
    gap = inputs[:, :3] - base
    align = weights @ gap - gap.mean(dim=0)  # (3,)
    shift = model.placement(torch.cat([encoded, code])[None])[0]  # (3,)
    return base + offsets + (shift + model.anchor_gate * align)


def _network(model, inputs: torch.Tensor, style: list, chunk: int, residual: bool) -> tuple:
    """One item's network: ``inputs (C_in, V)``, its ``(C, V)`` modulations.

    Returns the head's pre-activation ``(3, V)``, and for a ``BaseResidual`` (``residual``)
    the encoder's mean output ``(C_enc,)`` and the anchor's logits ``(V,)`` (else None).
    """
    n = inputs.shape[1]
    eps = model.stage_norms[0].eps
    buffers = [inputs.new_empty(max(model.config.decoder), min(chunk, n)) for _ in range(2)]
    chunks = list(enumerate(slice(s, min(s + chunk, n)) for s in range(0, n, chunk)))
    # the encoder and the first stage's convolution: only the stage's output is kept
    first = model.stage_convs[0]
    y = inputs.new_empty(first.out_channels, n)  # (C, V)
    y_moments = _Moments(first.out_channels, len(chunks), y)
    encoded = inputs.new_zeros(model.encoder[-1].out_channels, dtype=torch.float64)
    for k, sl in chunks:
        x = inputs[:, sl]  # (C_in, v)
        for conv in model.encoder:
            x = torch.addmm(conv.bias[:, None], _w(conv), x).relu_()
        if residual:
            encoded += x.sum(dim=1)
        y_moments.product(_w(first), x, y[:, sl], k)  # no bias: IN removes it
    offsets = inputs.new_empty(3, n)  # (3, V)
    logits = inputs.new_empty(1, n) if residual else None
    for i, (block, (m1, m2, ms)) in enumerate(zip(model.blocks, style)):
        c = y.shape[0]
        rate, offset = y_moments.coefficients(eps, twice=True)  # stage norm, norm1/norm_s
        z = torch.empty_like(y)  # conv1's output, (C, V)
        z_moments = _Moments(c, len(chunks), z)
        out = torch.empty_like(y)  # the block's output, (C, V)
        for k, sl in chunks:
            yn, h = (buf[:c, : sl.stop - sl.start] for buf in buffers[:2])
            _affine(yn, y[:, sl], rate, offset)  # IN(IN(y))
            z_moments.product(_w(block.conv1), _adain_relu(h, yn, m1, sl), z[:, sl], k)
            torch.mm(_w(block.conv_s), _adain_relu(h, yn, ms, sl), out=out[:, sl])
        rate, offset = z_moments.coefficients(eps, twice=False)
        last = i + 1 == len(model.blocks)
        following = model.head if last else model.stage_convs[i + 1]
        if not last:
            y = y.new_empty(following.out_channels, n)
            y_moments = _Moments(following.out_channels, len(chunks), y)
        for k, sl in chunks:
            zn, h = (buf[:c, : sl.stop - sl.start] for buf in buffers[:2])
            _affine(zn, z[:, sl], rate, offset)
            o = out[:, sl].addmm_(_w(block.conv2), _adain_relu(h, zn, m2, sl))  # + conv_s's
            # the next convolution while the chunk is in the cache
            if last:
                torch.mm(_w(model.head), o, out=offsets[:, sl])
                if residual:
                    torch.mm(_w(model.anchor), o, out=logits[:, sl])
            else:
                y_moments.product(_w(following), o, y[:, sl], k)
    # the biases of the last block's output convolutions, which no IN removes
    last = model.blocks[-1]
    block_bias = last.conv2.bias + last.conv_s.bias
    offsets.add_((model.head.bias + _w(model.head) @ block_bias)[:, None])  # (3, V)
    if not residual:
        return offsets, None, None
    logits.add_(model.anchor.bias + _w(model.anchor) @ block_bias)
    return offsets, (encoded / n).to(inputs.dtype), logits[0]
