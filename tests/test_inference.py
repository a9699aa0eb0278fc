"""The fast inference path (sst_core.inference) against Generator.deform, the reference."""

import copy
import dataclasses
import doctest

import pytest
import torch
from torch import nn

import sst_core.inference
from sst_core.inference import _Moments, fast_deform
from sst_core.model import PRESETS, Generator


def perturbed(preset: str, normals: bool, seed: int = 0, dtype=torch.float64) -> Generator:
    """A generator of ``preset`` with every parameter random, the head included."""
    torch.manual_seed(seed)
    model = Generator(dataclasses.replace(PRESETS[preset], normals=normals)).eval()
    with torch.no_grad():
        for p in model.parameters():  # default-scale weights, non-zero biases and head
            p.add_(0.1 * torch.randn_like(p))
    return model.to(dtype)


def inputs(model: Generator, n_items: int, n_verts: int, seed: int = 1, dtype=torch.float64):
    """Canonical-looking pose and identity inputs ``(B, V, C_in)``, normals unit length."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(2):
        x = torch.rand(n_items, n_verts, 3, generator=g, dtype=dtype) - 0.5
        x = x * torch.tensor([0.5, 0.3, 1.7], dtype=dtype)
        if model.config.normals:
            x = torch.cat([x, nn.functional.normalize(torch.randn_like(x), dim=-1)], dim=-1)
        out.append(x)
    return out


@pytest.mark.parametrize("preset", ["tiny", "small"])
@pytest.mark.parametrize("normals", [False, True])
@pytest.mark.parametrize("style_items", [3, 1])
def test_equals_deform_in_float64(preset, normals, style_items):
    model = perturbed(preset, normals)
    pose, identity = inputs(model, 3, 300)
    with torch.no_grad():
        style = model.style(identity[:style_items])  # 1: broadcast over the batch
        want = model.deform(pose, style)
    got = fast_deform(model, pose, style, chunk=128)
    assert got.shape == want.shape == (3, 300, 3) and got.dtype == want.dtype
    torch.testing.assert_close(got, want, atol=1e-10, rtol=0)
    assert (got - pose[..., :3]).abs().max() > 1e-3  # the offsets are not trivially zero


@pytest.mark.parametrize("preset", ["tiny", "small"])
@pytest.mark.parametrize("normals", [False, True])
def test_float32_rounding_is_no_worse_than_deforms(preset, normals):
    exact = perturbed(preset, normals)  # float64: the truth for float32 to round from
    model = copy.deepcopy(exact).float()
    pose, identity = inputs(exact, 2, 3000)
    with torch.no_grad():
        truth = exact.deform(pose, exact.style(identity))
        style = model.style(identity.float())
        reference_error = (model.deform(pose.float(), style) - truth).abs().max()
    error = (fast_deform(model, pose.float(), style) - truth).abs().max()
    assert error <= 2 * reference_error + 1e-7


def test_subclasses_with_their_own_deform_are_refused():
    from sst_core.baselines import AbsoluteOutput

    model = AbsoluteOutput(PRESETS["tiny"])
    pose, identity = torch.rand(1, 20, 3), torch.rand(1, 20, 3)
    with pytest.raises(TypeError, match="AbsoluteOutput has its own deform"):
        fast_deform(model, pose, model.style(identity))


def perturbed_residual(seed: int = 0, context: tuple = ()):
    """A BaseResidual (the shipped design) with every parameter random, heads included."""
    from sst_core.residual import BaseResidual

    torch.manual_seed(seed)
    config = dataclasses.replace(PRESETS["tiny"], normals=True, context=context)
    model = BaseResidual(config).eval()
    with torch.no_grad():
        for p in model.parameters():  # the zero-initialised heads, anchor and placement too
            p.add_(0.1 * torch.randn_like(p))
    return model.double()


def residual_inputs(n_items: int, n_verts: int, seed: int = 1):
    """``(B, V, 21)`` pose inputs with a base and proper rotations, ``(B, V, 6)`` identity."""
    g = torch.Generator().manual_seed(seed)
    shape, f64 = (n_items, n_verts, 3), torch.float64
    points = [torch.rand(shape, generator=g, dtype=f64) - 0.5 for _ in "pbi"]
    normals = [nn.functional.normalize(torch.randn_like(p), dim=-1) for p in points]
    rotation, _ = torch.linalg.qr(torch.randn(*shape, 3, generator=g, dtype=f64))
    pose = torch.cat([points[0], normals[0], points[1], normals[1], rotation.flatten(2)], dim=-1)
    return pose, torch.cat([points[2], normals[2]], dim=-1)


@pytest.mark.parametrize("style_items", [2, 1])
def test_equals_the_shipped_designs_deform(style_items):
    model = perturbed_residual()
    pose, identity = residual_inputs(2, 300)
    with torch.no_grad():
        style = model.style(identity[:style_items])  # 1: broadcast over the batch
        want = model.deform(pose, style)
    got = fast_deform(model, pose, style, chunk=128)
    assert got.shape == want.shape == (2, 300, 3)
    torch.testing.assert_close(got, want, atol=1e-10, rtol=0)
    base = pose[..., 6:9]
    assert (got - base).abs().max() > 1e-3  # offsets, placement and anchor are not zero
    with pytest.raises(ValueError, match=r"\(B, V, 21\)"):
        fast_deform(model, pose[..., :6], style)


def test_the_shipped_model_is_unchanged_by_the_fast_path():
    """deform_world runs the shipped model through fast_deform: it must answer as deform."""
    from sst_core.body import Identity, get_body
    from sst_core.checkpoint import load_checkpoint
    from sst_core.frames import pose_frame
    from sst_core.transfer import canonical_inputs, prepare_identity, pretrained_path

    model = load_checkpoint(pretrained_path()).eval()
    body = get_body()
    rest = body.rest_shape([Identity("probe", {"weight": 0.8, "height": 0.3})])
    rotvecs = torch.zeros(1, body.n_bones, 3)
    rotvecs[0, body.bone_labels.index("upperarm01.L"), 0] = 0.6
    pose = body.pose(rest, rotvecs, torch.zeros(1, 3))
    identity = body.neutral_vertices([Identity("reference", {})])
    prepared = prepare_identity(model, identity, body.faces)
    frame = pose_frame(pose, prepared.canonical)
    with torch.no_grad():
        inputs = canonical_inputs(pose, frame, prepared.faces)
        inputs = model.with_base(inputs, prepared.canonical, prepared.faces)
        fast = fast_deform(model, inputs, prepared.style)
        error = (fast - model.deform(inputs, prepared.style)).abs().max()
    assert error < 1e-5


@pytest.mark.parametrize("chunk", [1, 7, 64, 300, 10_000])
def test_chunk_size_does_not_change_the_result(chunk):
    model = perturbed("tiny", False)
    pose, identity = inputs(model, 2, 300)
    style = model.style(identity)
    want = fast_deform(model, pose, style, chunk=300)
    torch.testing.assert_close(
        fast_deform(model, pose, style, chunk=chunk), want, atol=1e-12, rtol=0
    )


@pytest.mark.parametrize("n_verts", [2, 5])  # 1 vertex: InstanceNorm1d itself refuses
def test_few_vertices(n_verts):
    model = perturbed("tiny", True)
    pose, identity = inputs(model, 2, n_verts)
    with torch.no_grad():
        style = model.style(identity)
        want = model.deform(pose, style)
    torch.testing.assert_close(fast_deform(model, pose, style, chunk=2), want, atol=1e-10, rtol=0)


def naive_moments(y: torch.Tensor) -> tuple:
    """Per-row mean and biased variance of ``y (C, V)``, one row and one value at a time."""
    means, variances = [], []
    for row in y.double().tolist():
        mean = sum(row) / len(row)
        means.append(mean)
        variances.append(sum((v - mean) ** 2 for v in row) / len(row))
    return torch.tensor(means, dtype=torch.float64), torch.tensor(variances, dtype=torch.float64)


def moments_of(y: torch.Tensor, chunk: int, twice: bool) -> tuple:
    """``_Moments`` of ``y (C, V)`` written chunk by chunk through an identity product."""
    c, n = y.shape
    starts = range(0, n, chunk)
    moments = _Moments(c, len(starts), y)
    stored = torch.empty_like(y)
    eye = torch.eye(c, dtype=y.dtype)
    for k, start in enumerate(starts):
        sl = slice(start, start + chunk)
        moments.product(eye, y[:, sl], stored[:, sl], k)
    rate, offset = moments.coefficients(1e-5, twice=twice)
    return stored * rate + offset, rate  # IN(y) (or IN(IN(y))), (C, V); (C, 1)


def test_chunked_moments_match_a_naive_loop_despite_a_large_mean():
    torch.manual_seed(2)
    # float32 rows whose mean is up to 1e4 times their spread: E[y^2] - E[y]^2 would cancel
    spread = torch.tensor([[1.0], [0.1], [3.0], [0.0]], dtype=torch.float64)
    y = (1000.0 + torch.randn(4, 3000, dtype=torch.float64) * spread).float()
    normalised, rate = moments_of(y, 700, twice=False)
    mean, var = naive_moments(y)
    want = (y.double() - mean[:, None]) * torch.rsqrt(var[:, None] + 1e-5)
    torch.testing.assert_close(rate[:, 0].double(), torch.rsqrt(var + 1e-5), rtol=1e-4, atol=0)
    torch.testing.assert_close(normalised.double(), want, atol=1e-4, rtol=0)


def test_twice_is_instance_norm_applied_twice():
    torch.manual_seed(3)
    spread = torch.tensor([[1.0], [1e-3], [0.0], [5.0], [1e-2]], dtype=torch.float64)
    y = 2.0 + torch.randn(5, 200, dtype=torch.float64) * spread
    norm = nn.InstanceNorm1d(5)
    for chunk in (200, 64):
        normalised, _ = moments_of(y, chunk, twice=True)
        torch.testing.assert_close(normalised, norm(norm(y[None]))[0], atol=1e-9, rtol=0)


def test_does_not_touch_the_model_or_record_gradients():
    model = perturbed("tiny", False, dtype=torch.float32)
    before = copy.deepcopy(model.state_dict())
    pose, identity = inputs(model, 1, 50, dtype=torch.float32)
    pose.requires_grad_(True)
    out = fast_deform(model, pose, model.style(identity))
    assert not out.requires_grad
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k])


def test_bad_arguments_raise():
    model = perturbed("tiny", False)
    pose, identity = inputs(model, 1, 10)
    style = model.style(identity)
    with pytest.raises(ValueError, match=r"\(B, V, 3\)"):
        fast_deform(model, pose[..., :2], style)
    with pytest.raises(ValueError, match="chunk"):
        fast_deform(model, pose, style, chunk=0)


def test_docstring_examples_run():
    assert doctest.testmod(sst_core.inference).failed == 0


def test_equals_deform_with_neighbourhood_context_channels():
    model = perturbed_residual(context=(0.02, 0.05))  # 21 + 2 x 12 channels
    pose, identity = residual_inputs(2, 300)
    context = torch.rand(2, 300, 24, generator=torch.Generator().manual_seed(3), dtype=pose.dtype)
    pose = torch.cat([pose, context], dim=-1)
    with torch.no_grad():
        style = model.style(identity)
        want = model.deform(pose, style)
        got = fast_deform(model, pose, style, chunk=128)
        # the context is read: other context, other output; the rotation is not read from it
        other = model.deform(torch.cat([pose[..., :21], context.flip(1)], dim=-1), style)
    torch.testing.assert_close(got, want, atol=1e-10, rtol=0)
    assert (other - want).abs().max() > 1e-4
    with pytest.raises(ValueError, match=r"\(B, V, 45\)"):
        fast_deform(model, pose[..., :21], style)


def grid_faces(n: int) -> torch.Tensor:
    """Triangles of an ``n`` by ``n`` vertex grid, ``(2 (n-1)^2, 3)``."""
    i = torch.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    return torch.cat([torch.stack([a, b, d], -1), torch.stack([a, d, c], -1)]).reshape(-1, 3)


@pytest.mark.parametrize("size, hops", [(900, 1), (60, None)])
def test_the_spread_subset_is_even_and_as_small_as_asked(size, hops):
    import numpy as np
    import scipy.sparse as sp
    from scipy.sparse.csgraph import shortest_path

    from sst_core.geometry import mesh_edges
    from sst_core.inference import _spread_subset

    n = 30 * 30
    edges = mesh_edges(grid_faces(30)).numpy()
    graph = sp.coo_matrix((np.ones(len(edges)), tuple(edges.T)), shape=(n, n))
    graph = (graph + graph.T).tocsr()
    subset = _spread_subset(graph, size)
    assert len(subset) <= size and (np.diff(subset) > 0).all()
    hop = shortest_path(graph, unweighted=True, indices=subset)  # (S, V)
    blocked = hop[:, subset][~np.eye(len(subset), dtype=bool)].min() - 1  # the hops it used
    if hops is not None:
        assert blocked == hops  # one hop where that is few enough: a maximal independent set
    assert hop.min(axis=0).max() <= blocked  # every vertex within them of one taken
    np.testing.assert_array_equal(_spread_subset(graph, size), subset)  # the same every time


def test_a_dense_mesh_runs_the_network_on_its_subset():
    from sst_core.inference import NetworkSubset

    model = perturbed_residual()
    faces = grid_faces(20)  # 400 vertices
    pose, identity = residual_inputs(2, 400)
    with torch.no_grad():
        assert NetworkSubset.build(model, faces, identity[:1], size=400) is None
        network = NetworkSubset.build(model, faces, identity[:1], size=150)
        read = network.subset
        assert len(read) <= 150
        got = network.deform(model, pose)
        style = model.style(identity[:1, read])  # the identity's style of the subset alone
        want = fast_deform(model, pose[:, read], style)
        full = model.style(identity[:1])
    torch.testing.assert_close(network.style.code, style.code, atol=1e-12, rtol=0)
    base = pose[..., 6:9]
    correction = (want - base[:, read])[:, network.nearest]
    torch.testing.assert_close(got, base + correction, atol=1e-12, rtol=0)
    torch.testing.assert_close(got[:, read], want, atol=1e-12, rtol=0)  # read: their own
    # every vertex copies the correction of a read vertex beside it
    assert set(network.nearest.tolist()) == set(range(len(read)))
    # all of it read: the whole network's answer
    every = torch.arange(400)
    whole = NetworkSubset(every, every, full).deform(model, pose)
    torch.testing.assert_close(whole, fast_deform(model, pose, full), atol=1e-12, rtol=0)
