import math

import pytest
import torch

from sst_core.geometry import mesh_edges
from sst_core.losses import (
    LossWeights,
    discriminator_loss,
    distance_loss,
    edge_loss,
    generator_adversarial_loss,
    reconstruction_loss,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
REDUCTIONS = ["mean", "sum", "none"]
FACES = torch.tensor([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [1, 2, 5]])
EDGES = mesh_edges(FACES)


def verts(*shape, seed=0, requires_grad=False):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64).requires_grad_(requires_grad)


def reduce_naive(per_sample, reduction):
    if reduction == "none":
        return torch.stack(per_sample)
    total = sum(per_sample, torch.zeros((), dtype=torch.float64))
    return total / max(len(per_sample), 1) if reduction == "mean" else total


def dist(a, b):
    return torch.sqrt(sum((a[k] - b[k]) ** 2 for k in range(3)))


# --- deliberately naive loop versions --------------------------------------------------


def naive_reconstruction(pred, target, reduction):
    out = []
    for b in range(pred.shape[0]):
        acc = 0.0
        for v in range(pred.shape[1]):
            acc = acc + sum((pred[b, v, k] - target[b, v, k]) ** 2 for k in range(3))
        out.append(acc / pred.shape[1])
    return reduce_naive(out, reduction)


def naive_edge(pred, ref, edges, reduction, mode):
    out = []
    for b in range(pred.shape[0]):
        acc = 0.0
        for i, j in edges.tolist():
            lp, lr = dist(pred[b, i], pred[b, j]), dist(ref[b, i], ref[b, j])
            acc = acc + (abs(lp / lr - 1) if mode == "relative" else (lp - lr) ** 2)
        out.append(acc / len(edges))
    return reduce_naive(out, reduction)


def naive_distance(pred, target, reduction, indices=None):
    out = []
    idx = list(range(pred.shape[1])) if indices is None else indices
    n = len(idx)
    for b in range(pred.shape[0]):
        acc = 0.0
        for a in range(n):
            for c in range(a + 1, n):
                i, j = idx[a], idx[c]
                du = dist(pred[b, i], pred[b, j]) - dist(target[b, i], target[b, j])
                acc = acc + du**2
        out.append(acc / (n * (n - 1) / 2))
    return reduce_naive(out, reduction)


def naive_bce(logit, label):
    p = 1 / (1 + math.exp(-logit))
    return -(label * math.log(p) + (1 - label) * math.log(1 - p))


# --- values and gradients against the naive versions -----------------------------------


def assert_same_value_and_grad(fast_fn, naive_fn, *inputs):
    fast = fast_fn(*inputs)
    grads_fast = torch.autograd.grad(fast.sum(), inputs)
    naive = naive_fn(*inputs)
    grads_naive = torch.autograd.grad(naive.sum(), inputs)
    torch.testing.assert_close(fast, naive)
    for gf, gn in zip(grads_fast, grads_naive):
        torch.testing.assert_close(gf, gn)


@pytest.mark.parametrize("reduction", REDUCTIONS)
def test_reconstruction_matches_naive(reduction):
    pred, target = verts(2, 6, 3, requires_grad=True), verts(2, 6, 3, seed=1, requires_grad=True)
    assert_same_value_and_grad(
        lambda p, t: reconstruction_loss(p, t, reduction),
        lambda p, t: naive_reconstruction(p, t, reduction),
        pred,
        target,
    )


@pytest.mark.parametrize("mode", ["relative", "squared"])
@pytest.mark.parametrize("reduction", REDUCTIONS)
def test_edge_matches_naive(reduction, mode):
    pred, ref = verts(2, 6, 3, requires_grad=True), verts(2, 6, 3, seed=1, requires_grad=True)
    assert_same_value_and_grad(
        lambda p, r: edge_loss(p, r, EDGES, reduction, mode=mode),
        lambda p, r: naive_edge(p, r, EDGES, reduction, mode),
        pred,
        ref,
    )


@pytest.mark.parametrize("chunk", [None, 1, 2, 4, 6, 50])
@pytest.mark.parametrize("reduction", REDUCTIONS)
def test_distance_matches_naive_for_any_chunk(reduction, chunk):
    pred, target = verts(2, 6, 3, requires_grad=True), verts(2, 6, 3, seed=1, requires_grad=True)
    assert_same_value_and_grad(
        lambda p, t: distance_loss(p, t, reduction, chunk=chunk),
        lambda p, t: naive_distance(p, t, reduction),
        pred,
        target,
    )


@pytest.mark.parametrize("reduction", REDUCTIONS)
def test_adversarial_losses_match_naive(reduction):
    real, fake = verts(4, 1, seed=2), verts(4, 1, seed=3)
    g_naive = [torch.tensor(naive_bce(x.item(), 1.0), dtype=torch.float64) for x in fake[:, 0]]
    d_naive = [
        torch.tensor(naive_bce(r.item(), 1.0) + naive_bce(f.item(), 0.0), dtype=torch.float64)
        for r, f in zip(real[:, 0], fake[:, 0])
    ]
    torch.testing.assert_close(
        generator_adversarial_loss(fake, reduction), reduce_naive(g_naive, reduction)
    )
    torch.testing.assert_close(
        discriminator_loss(real, fake, reduction), reduce_naive(d_naive, reduction)
    )


def test_adversarial_gradients_match_sigmoid_formula():
    # d/dx BCE(x, y) = sigmoid(x) - y
    real, fake = verts(5, seed=2, requires_grad=True), verts(5, seed=3, requires_grad=True)
    discriminator_loss(real, fake, "sum").backward()
    torch.testing.assert_close(real.grad, torch.sigmoid(real) - 1)
    torch.testing.assert_close(fake.grad, torch.sigmoid(fake))
    fake.grad = None
    generator_adversarial_loss(fake, "sum").backward()
    torch.testing.assert_close(fake.grad, torch.sigmoid(fake) - 1)


def test_adversarial_is_stable_for_huge_logits():
    logits = torch.tensor([[-1e4], [1e4]], requires_grad=True)
    loss = generator_adversarial_loss(logits, "none")
    torch.testing.assert_close(loss, torch.tensor([1e4, 0.0]))
    loss.sum().backward()
    assert bool(torch.isfinite(logits.grad).all())


# --- gradcheck on tiny float64 inputs --------------------------------------------------


def test_gradcheck_all_losses():
    pred, other = verts(2, 6, 3, requires_grad=True), verts(2, 6, 3, seed=1, requires_grad=True)
    logits_a, logits_b = verts(2, 3, seed=4, requires_grad=True), verts(2, 3, seed=5)
    checks = [
        (lambda p, t: reconstruction_loss(p, t, "none"), (pred, other)),
        (lambda p, r: edge_loss(p, r, EDGES, "none"), (pred, other)),
        (lambda p, r: edge_loss(p, r, EDGES, "none", mode="squared"), (pred, other)),
        (lambda p, t: distance_loss(p, t, "none"), (pred, other)),
        (lambda p, t: distance_loss(p, t, "none", chunk=2), (pred, other)),  # checkpointed
        (lambda x: generator_adversarial_loss(x, "none"), (logits_a,)),
        (lambda x: discriminator_loss(x, logits_b, "none"), (logits_a,)),
    ]
    for fn, inputs in checks:
        assert torch.autograd.gradcheck(fn, inputs)


# --- distance loss: sampling, chunking, memory bound -----------------------------------


def test_distance_sampling_all_vertices_equals_dense():
    pred, target = verts(2, 10, 3), verts(2, 10, 3, seed=1)
    dense = distance_loss(pred, target)
    for m in (10, 11, 1000):
        g = torch.Generator().manual_seed(0)
        torch.testing.assert_close(distance_loss(pred, target, max_vertices=m, generator=g), dense)


def test_distance_sampling_uses_same_indices_and_is_deterministic():
    pred, target = verts(2, 12, 3), verts(2, 12, 3, seed=1)
    draw = [
        distance_loss(pred, target, "none", 5, torch.Generator().manual_seed(7)) for _ in range(2)
    ]
    torch.testing.assert_close(draw[0], draw[1])
    idx = torch.randperm(12, generator=torch.Generator().manual_seed(7))[:5].tolist()
    torch.testing.assert_close(draw[0], naive_distance(pred, target, "none", idx))
    other = distance_loss(pred, target, "none", 5, torch.Generator().manual_seed(8))
    assert not torch.allclose(draw[0], other)


def test_distance_of_rigidly_moved_mesh_is_zero():
    target = verts(1, 20, 3)
    rot = torch.linalg.qr(verts(3, 3, seed=9))[0]
    moved = target @ rot.T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    torch.testing.assert_close(distance_loss(moved, target, chunk=3), target.new_zeros(()))


@pytest.mark.slow
def test_distance_runs_at_full_anny_resolution():
    # 12,272 vertices: a dense (V, V) graph would need several GiB; blocks stay small.
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(1, 12272, 3, generator=g, requires_grad=True)
    target = pred.detach() + 0.01 * torch.randn(1, 12272, 3, generator=g)
    loss = distance_loss(pred, target)
    loss.backward()
    assert loss.item() > 0 and bool(torch.isfinite(pred.grad).all())
    sampled = distance_loss(pred, target, max_vertices=2000, generator=g)
    torch.testing.assert_close(sampled, loss, rtol=0.1, atol=0)


# --- edge cases --------------------------------------------------------------------------


def test_identical_inputs_give_zero():
    x = verts(2, 6, 3)
    zero = x.new_zeros(())
    torch.testing.assert_close(reconstruction_loss(x, x), zero)
    torch.testing.assert_close(edge_loss(x, x, EDGES), zero)
    torch.testing.assert_close(edge_loss(x, x, EDGES, mode="squared"), zero)
    torch.testing.assert_close(distance_loss(x, x, chunk=4), zero)


@pytest.mark.parametrize("reduction", REDUCTIONS)
def test_empty_batch(reduction):
    x = torch.zeros(0, 6, 3, requires_grad=True)
    logits = torch.zeros(0, 1)
    for loss in (
        reconstruction_loss(x, x, reduction),
        edge_loss(x, x, EDGES, reduction),
        distance_loss(x, x, reduction),
        generator_adversarial_loss(logits, reduction),
        discriminator_loss(logits, logits, reduction),
    ):
        if reduction == "none":
            assert loss.shape == (0,)
        else:
            assert loss.shape == () and loss.item() == 0.0


def test_empty_vertices_and_edges_give_zero_with_a_gradient():
    x = torch.zeros(2, 0, 3, requires_grad=True)
    y = torch.randn(2, 1, 3, requires_grad=True)
    no_edges = torch.zeros(0, 2, dtype=torch.int64)
    for loss in (
        reconstruction_loss(x, x, "none"),
        distance_loss(x, x, "none"),
        distance_loss(y, y.detach(), "none"),  # one vertex: no pairs
        edge_loss(y, y.detach(), no_edges, "none"),
    ):
        assert loss.tolist() == [0.0, 0.0]
        loss.sum().backward()  # still part of the graph


@pytest.mark.parametrize("device", DEVICES)
def test_outputs_follow_input_device_and_dtype(device):
    for dtype in (torch.float32, torch.float64):
        pred = torch.randn(2, 6, 3, dtype=dtype, device=device)
        ref = torch.randn(2, 6, 3, dtype=dtype, device=device)
        edges = EDGES.to(device)
        for loss in (
            reconstruction_loss(pred, ref),
            edge_loss(pred, ref, edges),
            distance_loss(pred, ref, chunk=2),
            distance_loss(pred, ref, max_vertices=3, generator=torch.Generator()),
            generator_adversarial_loss(pred[:, 0]),
            discriminator_loss(pred[:, 0], ref[:, 0]),
        ):
            assert loss.device.type == device and loss.dtype == dtype


def test_degenerate_reference_edge_stays_finite():
    ref = verts(1, 6, 3)
    ref[0, 1] = ref[0, 0]  # edge (0, 1) has zero length
    assert math.isfinite(edge_loss(verts(1, 6, 3, seed=1), ref, EDGES).item())


# --- argument validation ---------------------------------------------------------------


@pytest.mark.parametrize("bad", ["avg", "batchmean", None])
def test_bad_reduction_names_the_valid_ones(bad):
    x, logits = verts(2, 6, 3), verts(2, 1)
    calls = [
        lambda: reconstruction_loss(x, x, bad),
        lambda: edge_loss(x, x, EDGES, bad),
        lambda: distance_loss(x, x, bad),
        lambda: generator_adversarial_loss(logits, bad),
        lambda: discriminator_loss(logits, logits, bad),
    ]
    for call in calls:
        with pytest.raises(ValueError, match="'mean', 'sum', 'none'"):
            call()


@pytest.mark.parametrize(
    "pred, target",
    [
        (torch.zeros(6, 3), torch.zeros(6, 3)),  # no batch axis
        (torch.zeros(2, 6, 2), torch.zeros(2, 6, 2)),  # 2-D points
        (torch.zeros(2, 6, 3), torch.zeros(2, 5, 3)),  # vertex counts differ
        (torch.zeros(2, 6, 3, dtype=torch.int64), torch.zeros(2, 6, 3, dtype=torch.int64)),
    ],
)
def test_bad_vertex_shapes_raise(pred, target):
    for call in (reconstruction_loss, distance_loss, lambda p, t: edge_loss(p, t, EDGES)):
        with pytest.raises(ValueError, match="pred|target|reference"):
            call(pred, target)


def test_bad_edge_arguments_raise():
    x = verts(1, 6, 3)
    with pytest.raises(ValueError, match=r"\(E, 2\)"):
        edge_loss(x, x, FACES)
    with pytest.raises(ValueError, match="integer"):
        edge_loss(x, x, EDGES.double())
    with pytest.raises(ValueError, match="outside"):
        edge_loss(x, x, torch.tensor([[0, 6]]))
    with pytest.raises(ValueError, match="mode"):
        edge_loss(x, x, EDGES, mode="cubic")


def test_bad_distance_arguments_raise():
    x = verts(1, 6, 3)
    with pytest.raises(ValueError, match="max_vertices"):
        distance_loss(x, x, max_vertices=0)
    with pytest.raises(ValueError, match="chunk"):
        distance_loss(x, x, chunk=0)


def test_bad_logits_raise():
    with pytest.raises(ValueError, match="batch"):
        generator_adversarial_loss(torch.tensor(0.5))
    with pytest.raises(ValueError, match="same shape"):
        discriminator_loss(torch.zeros(3, 1), torch.zeros(4, 1))


def test_loss_weights_are_the_papers():
    assert LossWeights() == LossWeights(adversarial=0.1, reconstruction=2.0, edge=0.5, distance=2.0)
