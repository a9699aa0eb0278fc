import math

import numpy as np
import pytest
import torch
from scipy.spatial.distance import directed_hausdorff

from sst_core.metrics import (
    FrameMetrics,
    frame_metrics,
    hausdorff,
    hausdorff_batch,
    jitter,
    per_vertex_error,
    pmd,
    rmse,
    rmse_canonical,
    surface_hausdorff,
)


def points(*shape, seed=0):
    return np.random.default_rng(seed).normal(size=shape)


# --- deliberately naive loop versions --------------------------------------------------


def naive_norm(u):
    return math.sqrt(sum(c * c for c in u))


def naive_rmse(a, b):
    return math.sqrt(sum(naive_norm(a[v] - b[v]) ** 2 for v in range(len(a))) / len(a))


def naive_hausdorff(a, b):
    def directed(x, y):
        return max(min(naive_norm(p - q) for q in y) for p in x)

    return max(directed(a, b), directed(b, a))


def naive_pmd(a, b):
    def centred(x):
        lo = [min(p[k] for p in x) for k in range(3)]
        hi = [max(p[k] for p in x) for k in range(3)]
        return [[p[k] - (lo[k] + hi[k]) / 2 for k in range(3)] for p in x]

    ca, cb = centred(a), centred(b)
    return sum((ca[v][k] - cb[v][k]) ** 2 for v in range(len(a)) for k in range(3)) / (3 * len(a))


def naive_jitter(p, g):
    def mean_accel(x):
        total, count = 0.0, 0
        for t in range(1, len(x) - 1):
            for v in range(x.shape[1]):
                total += naive_norm(x[t + 1, v] - 2 * x[t, v] + x[t - 1, v])
                count += 1
        return total / count

    return mean_accel(p) - mean_accel(g)


# --- per-vertex error and RMSE ----------------------------------------------------------


def test_per_vertex_error_matches_naive_and_keeps_type():
    a, b = points(4, 7, 3), points(4, 7, 3, seed=1)
    got = per_vertex_error(a, b)
    assert isinstance(got, np.ndarray) and got.shape == (4, 7)
    want = [[naive_norm(a[t, v] - b[t, v]) for v in range(7)] for t in range(4)]
    np.testing.assert_allclose(got, want)
    ta, tb = torch.from_numpy(a).requires_grad_(), torch.from_numpy(b)
    got_t = per_vertex_error(ta, tb)
    assert torch.is_tensor(got_t) and got_t.requires_grad
    np.testing.assert_allclose(got_t.detach().numpy(), want)


def test_per_vertex_error_rejects_mixed_types_and_shapes():
    with pytest.raises(ValueError, match="both"):
        per_vertex_error(points(5, 3), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="same shape"):
        per_vertex_error(points(5, 3), points(4, 3))


def test_rmse_matches_naive_single_and_sequence():
    a, b = points(3, 9, 3), points(3, 9, 3, seed=1)
    single = rmse(a[0], b[0])
    assert isinstance(single, float)
    assert single == pytest.approx(naive_rmse(a[0], b[0]))
    seq = rmse(a, b)
    assert seq.shape == (3,)
    np.testing.assert_allclose(seq, [naive_rmse(a[t], b[t]) for t in range(3)])
    assert rmse(torch.from_numpy(a[0]), torch.from_numpy(b[0])) == pytest.approx(single)


def test_identical_inputs_give_zero():
    a = points(2, 9, 3)
    assert rmse(a[0], a[0]) == 0.0
    assert hausdorff(a[0], a[0]) == 0.0
    assert pmd(a, a) == 0.0
    assert jitter(a[[0, 1, 0]], a[[0, 1, 0]]) == 0.0
    np.testing.assert_array_equal(hausdorff_batch(a, a), [0.0, 0.0])
    assert frame_metrics(a[0], a[0]) == FrameMetrics(0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("fn", [rmse, pmd, hausdorff_batch, jitter, frame_metrics])
def test_bad_shapes_raise(fn):
    with pytest.raises(ValueError):
        fn(points(2, 5, 3), points(2, 4, 3))
    with pytest.raises(ValueError):
        fn(points(2, 5, 2), points(2, 5, 2))


# --- Hausdorff ----------------------------------------------------------------------------


def test_hausdorff_matches_naive_and_scipy_with_different_sizes():
    a, b = points(40, 3), points(25, 3, seed=1) + 0.3
    got = hausdorff(a, b)
    scipy_both = max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0])
    assert got == pytest.approx(scipy_both, rel=1e-12)
    assert got == pytest.approx(naive_hausdorff(a, b), rel=1e-12)
    assert hausdorff(b, a) == got
    assert hausdorff(torch.from_numpy(a).float(), torch.from_numpy(b).float()) == pytest.approx(
        got, rel=1e-6
    )


def test_hausdorff_is_not_the_directed_distance():
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0, 0], [0, 0, 2.0]])
    assert directed_hausdorff(a, b)[0] == 0.0
    assert hausdorff(a, b) == 2.0


def test_hausdorff_batch_matches_per_frame():
    a, b = points(3, 20, 3), points(3, 20, 3, seed=1)
    np.testing.assert_allclose(hausdorff_batch(a, b), [naive_hausdorff(x, y) for x, y in zip(a, b)])


def test_hausdorff_empty_or_bad_raises():
    with pytest.raises(ValueError, match="non-empty"):
        hausdorff(np.zeros((0, 3)), points(4, 3))
    with pytest.raises(ValueError, match="shape"):
        hausdorff(points(2, 4, 3), points(4, 3))


def grid(n, z=0.0):
    """Unit square in the plane ``z``, ``n x n`` quads, two triangles each."""
    xs = np.linspace(0.0, 1.0, n + 1)
    verts = np.array([[x, y, z] for y in xs for x in xs])
    faces = []
    for r in range(n):
        for c in range(n):
            i = r * (n + 1) + c
            faces += [[i, i + 1, i + n + 2], [i, i + n + 2, i + n + 1]]
    return verts, np.array(faces)


def test_surface_hausdorff_of_parallel_planes_is_their_gap():
    va, fa = grid(1)
    vb, fb = grid(1, z=0.1)
    got = surface_hausdorff(va, fa, vb, fb, n_samples=4000)
    assert got == pytest.approx(0.1, abs=0.01)
    assert got >= 0.1


def test_surface_hausdorff_ignores_tessellation_unlike_vertex_hausdorff():
    coarse, fine = grid(1), grid(8)
    vertex_only = hausdorff(coarse[0], fine[0])  # fine vertices far from the 4 corners
    surface = surface_hausdorff(*coarse, *fine, n_samples=20000, seed=3)
    assert vertex_only > 0.5 and surface < 0.05
    assert surface == surface_hausdorff(*coarse, *fine, n_samples=20000, seed=3)


def test_surface_hausdorff_rejects_bad_faces():
    verts, faces = grid(1)
    with pytest.raises(ValueError, match="faces_b"):
        surface_hausdorff(verts, faces, verts, faces + 10)
    with pytest.raises(ValueError, match="faces_a"):
        surface_hausdorff(verts, faces.astype(float), verts, faces)


# --- PMD and jitter -----------------------------------------------------------------------


def test_pmd_matches_naive_and_ignores_translation():
    a, b = points(11, 3), points(11, 3, seed=1)
    assert pmd(a, b) == pytest.approx(naive_pmd(a, b))
    assert pmd(a + [1.0, -3.0, 2.0], b) == pytest.approx(pmd(a, b))
    seq_a, seq_b = points(2, 11, 3), points(2, 11, 3, seed=1)
    want = np.mean([naive_pmd(x, y) for x, y in zip(seq_a, seq_b)])
    assert pmd(seq_a, seq_b) == pytest.approx(want)


def test_pmd_without_offset_is_rmse_squared_over_three():
    a = points(11, 3)
    b = a.copy()
    b[3] += [0.0, 0.0, 1e-3]  # inside the bounding box: centres unchanged
    assert pmd(a, b) == pytest.approx(rmse(a, b) ** 2 / 3)


def test_jitter_matches_naive():
    p, g = points(6, 5, 3), points(6, 5, 3, seed=1)
    assert jitter(p, g) == pytest.approx(naive_jitter(p, g))


def test_jitter_of_constant_velocity_output_is_minus_the_truths():
    t = np.arange(5.0)[:, None, None]
    smooth = points(1, 4, 3) + t * np.array([0.1, 0.0, 0.0])  # (T, V, 3), no acceleration
    gt = points(5, 4, 3, seed=2)
    assert jitter(smooth, gt) == pytest.approx(-naive_jitter(gt, smooth))


def test_jitter_needs_three_frames():
    with pytest.raises(ValueError, match="3 frames"):
        jitter(points(2, 4, 3), points(2, 4, 3))


# --- frame metrics ----------------------------------------------------------------------


def test_frame_metrics_agree_with_the_single_metrics():
    a, b = points(30, 3), points(30, 3, seed=1)
    m = frame_metrics(torch.from_numpy(a), torch.from_numpy(b))
    err = [naive_norm(a[v] - b[v]) for v in range(30)]
    assert m.rmse_m == pytest.approx(naive_rmse(a, b))
    assert m.hausdorff_m == pytest.approx(naive_hausdorff(a, b))
    assert m.mean_mm == pytest.approx(1000 * np.mean(err))
    assert m.max_mm == pytest.approx(1000 * max(err))


@pytest.mark.parametrize(
    "fn, shape",
    [(rmse, (0, 3)), (pmd, (0, 3)), (frame_metrics, (0, 3)), (hausdorff_batch, (2, 0, 3))],
)
def test_no_vertices_raise(fn, shape):
    empty = np.zeros(shape)
    with pytest.raises(ValueError, match="at least one vertex"):
        fn(empty, empty)


def test_rmse_canonical_ignores_where_a_mesh_stands_and_faces_but_not_its_shape():
    from sst_core.frames import rotation_z

    g = torch.Generator().manual_seed(0)
    mesh = (torch.rand(2, 200, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor(
        [0.6, 0.3, 1.7], dtype=torch.float64
    )
    turned = mesh @ rotation_z(torch.tensor([0.7, -2.0], dtype=torch.float64)).transpose(1, 2)
    moved = turned + torch.tensor([1.5, -0.3, 0.2], dtype=torch.float64)
    np.testing.assert_allclose(rmse_canonical(moved, mesh), 0.0, atol=1e-12)
    taller = mesh * torch.tensor([1.0, 1.0, 1.1], dtype=torch.float64)
    assert (rmse_canonical(taller, mesh) > 1e-3).all()  # a change of shape still counts
