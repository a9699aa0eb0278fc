"""The ARAP baseline (sst_core.arap) against naive per-vertex loops, on tiny meshes."""

import math

import numpy as np
import pytest
import torch

from sst_core.arap import (
    MIN_WEIGHT,
    ArapFit,
    ArapMethod,
    _polar_newton,
    _svd_rotations,
    arap_transfer,
    best_rotations,
    cotangent_weights,
)


def grid_mesh(n: int = 4, seed: int = 0):
    """An ``n x n`` vertex sheet with jittered vertices: boundary edges and obtuse angles."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    verts = np.stack([u, v, np.zeros_like(u)], -1).reshape(-1, 3).astype(float)
    verts += rng.normal(scale=[0.25, 0.25, 0.2], size=verts.shape)
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            faces += [[a, b, c], [a, c, d]]
    return verts, np.array(faces)


def blob_mesh(seed: int = 0):
    """A closed, lumpy, stretched icosphere (42 vertices, 80 faces)."""
    t = (1 + 5**0.5) / 2
    verts = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
             [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    faces = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
             [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
             [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]  # fmt: skip
    verts = [np.array(v, float) / np.linalg.norm(v) for v in verts]
    midpoint = {}

    def mid(a, b):
        key = (min(a, b), max(a, b))
        if key not in midpoint:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            midpoint[key] = len(verts) - 1
        return midpoint[key]

    fine = []
    for a, b, c in faces:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        fine += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    rng = np.random.default_rng(seed)
    verts = np.array(verts) * [0.3, 0.2, 0.8]
    verts *= 1 + 0.15 * rng.standard_normal((len(verts), 1))
    return verts, np.array(fine)


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def naive_cotangent_weights(verts, faces) -> dict:
    """``{(i, j): w_ij}`` by looping over triangles and their corners with angles."""
    weights = {}
    for face in faces:
        for k in range(3):
            o, a, b = face[k], face[(k + 1) % 3], face[(k + 2) % 3]
            u, v = verts[a] - verts[o], verts[b] - verts[o]
            angle = math.acos(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
            key = (min(a, b), max(a, b))
            weights[key] = weights.get(key, 0.0) + 0.5 / math.tan(angle)
    return {k: max(w, MIN_WEIGHT) for k, w in weights.items()}


def neighbours(faces, n: int) -> list:
    ring = [set() for _ in range(n)]
    for face in faces:
        for a in face:
            ring[a].update(int(b) for b in face if b != a)
    return [sorted(r) for r in ring]


def naive_rotation(cov: np.ndarray) -> np.ndarray:
    """The rotation maximising ``trace(R @ cov)``, by one SVD and an explicit sign check."""
    u, _, vt = np.linalg.svd(cov)
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:
        u = u.copy()
        u[:, 2] = -u[:, 2]
        r = vt.T @ u.T
    return r


def naive_local_step(verts, faces, x):
    """Per-vertex rotations ``(V, 3, 3)`` fitting ``x (V, 3)``, one vertex at a time."""
    w = naive_cotangent_weights(verts, faces)
    out = []
    for i, ring in enumerate(neighbours(faces, len(verts))):
        cov = np.zeros((3, 3))
        for j in ring:
            cov += w[min(i, j), max(i, j)] * np.outer(verts[i] - verts[j], x[i] - x[j])
        out.append(naive_rotation(cov))
    return np.array(out)


def naive_energy(verts, faces, x, rot, s, lam) -> float:
    w = naive_cotangent_weights(verts, faces)
    total = 0.0
    for i, ring in enumerate(neighbours(faces, len(verts))):
        for j in ring:
            diff = (x[i] - x[j]) - rot[i] @ (verts[i] - verts[j])
            total += w[min(i, j), max(i, j)] * diff @ diff
    return total + lam * np.square(x - s).sum()


def bent(verts, rng, amount: float = 0.3) -> np.ndarray:
    """A smooth non-rigid deformation of ``verts``: twisted about Z, plus noise."""
    angle = amount * verts[:, 2] / np.ptp(verts[:, 2])
    c, s = np.cos(angle), np.sin(angle)
    out = np.stack([c * verts[:, 0] - s * verts[:, 1], s * verts[:, 0] + c * verts[:, 1],
                    verts[:, 2]], -1)  # fmt: skip
    return out * [1.2, 0.9, 1.0] + 0.01 * rng.standard_normal(verts.shape)


@pytest.mark.parametrize("mesh", [grid_mesh, blob_mesh])
def test_cotangent_weights_match_naive_loop(mesh):
    verts, faces = mesh()
    edges, weights = cotangent_weights(verts, faces)
    naive = naive_cotangent_weights(verts, faces)
    assert sorted(naive) == [tuple(e) for e in edges.tolist()]
    np.testing.assert_allclose(weights, [naive[tuple(e)] for e in edges.tolist()], rtol=1e-10)
    assert (weights >= MIN_WEIGHT).all()


def test_cotangent_weights_clamp_obtuse_angles():
    verts = np.array([[0.0, 0, 0], [2, 0, 0], [1, 0.1, 0]])  # 169 degrees at vertex 2
    _, weights = cotangent_weights(verts, np.array([[0, 1, 2]]))
    assert weights[0] == MIN_WEIGHT  # edge (0, 1), opposite the obtuse angle


def test_best_rotations_are_optimal_rotations_including_reflections():
    rng = np.random.default_rng(1)
    cov = rng.standard_normal((50, 3, 3))
    cov[:25, :, 0] *= -1  # flip half of the determinants so both signs occur
    rot = best_rotations(cov)
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot, [naive_rotation(c) for c in cov], atol=1e-12)
    best = np.einsum("nab,nba->n", rot, cov)  # trace(R @ C)
    for _ in range(200):  # no random rotation does better
        q = random_rotation(rng)
        assert (np.einsum("ab,nba->n", q, cov) <= best + 1e-12).all()


def test_best_rotations_newton_path_equals_the_svd_and_degenerate_ones_fall_back():
    rng = np.random.default_rng(3)
    near = np.eye(3) + 0.3 * rng.standard_normal((400, 3, 3))  # 1-rings: det C > 0
    near[:5] *= 1e-9  # tiny but well conditioned
    v = rng.standard_normal((3, 3))
    degenerate = np.stack([
        np.zeros((3, 3)),
        np.outer(v[0], v[1]),  # rank 1
        np.outer(v[0], v[1]) + np.outer(v[1], v[2]),  # rank 2: a flat 1-ring
        np.diag([1.0, 1.0, 1e-9]),  # nearly flat
        np.diag([1.0, 1e-5, 1e-5]),
    ])  # fmt: skip
    cov = np.concatenate([near, degenerate])
    rot = best_rotations(cov.reshape(5, 81, 3, 3)).reshape(-1, 3, 3)  # any leading shape
    expected = _svd_rotations(cov.copy())
    np.testing.assert_allclose(rot, expected, atol=1e-12)
    _, done = _polar_newton(cov)
    positive = np.linalg.det(near) > 0
    assert positive.mean() > 0.9 and (done[:400] == positive).all()
    assert not done[400:].any()  # reflections and degenerate ones took the SVD
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)


@pytest.mark.parametrize("mesh", [grid_mesh, blob_mesh])
def test_local_step_matches_naive_loop(mesh):
    verts, faces = mesh()
    rng = np.random.default_rng(2)
    x = np.stack(
        [bent(verts, rng), verts @ random_rotation(rng).T + 0.1 * rng.standard_normal(verts.shape)]
    )
    fit = ArapFit(verts, faces)
    got = fit.rotations(x)  # (2, V, 3, 3)
    for t in range(2):
        np.testing.assert_allclose(got[t], naive_local_step(verts, faces, x[t]), atol=1e-10)


def test_energy_matches_naive_loop():
    verts, faces = blob_mesh()
    rng = np.random.default_rng(3)
    s = bent(verts, rng)[None]
    x = s + 0.05 * rng.standard_normal(s.shape)
    fit = ArapFit(verts, faces, pull_length=0.2)
    rot = fit.rotations(x)
    got = fit.energy(x, rot, s)
    np.testing.assert_allclose(
        got, [naive_energy(verts, faces, x[0], rot[0], s[0], fit.lam)], rtol=1e-10
    )


def test_global_step_minimises_the_energy_for_fixed_rotations():
    verts, faces = blob_mesh()
    rng = np.random.default_rng(4)
    s = bent(verts, rng)[None]
    fit = ArapFit(verts, faces, pull_length=0.2)
    rot = fit.rotations(s)
    x = fit.positions(rot, s)
    best = fit.energy(x, rot, s)[0]
    for _ in range(20):  # E is quadratic in x: any step away from the minimum costs energy
        assert fit.energy(x + 1e-3 * rng.standard_normal(x.shape), rot, s)[0] > best
    # and the normal equations hold: the gradient of the naive energy vanishes
    xt = torch.tensor(x[0], requires_grad=True)
    w = naive_cotangent_weights(verts, faces)
    e = torch.zeros((), dtype=torch.float64)
    for i, ring in enumerate(neighbours(faces, len(verts))):
        for j in ring:
            d = (xt[i] - xt[j]) - torch.from_numpy(rot[0, i] @ (verts[i] - verts[j]))
            e = e + w[min(i, j), max(i, j)] * d @ d
    e = e + fit.lam * torch.sum((xt - torch.from_numpy(s[0])) ** 2)
    e.backward()
    assert xt.grad.abs().max() < 1e-9


@pytest.mark.parametrize("pull_length", [0.05, 1.0, 100.0])
def test_rigidly_moved_identity_is_reproduced_exactly(pull_length):
    verts, faces = blob_mesh()
    rng = np.random.default_rng(5)
    rot = random_rotation(rng)
    source = np.stack([verts @ rot.T + [0.3, -1.0, 2.0], verts @ rot @ rot + [5.0, 0, 0]])
    result = ArapFit(verts, faces, pull_length=pull_length).fit(source)
    np.testing.assert_allclose(result.verts, source, atol=1e-9)  # placed where the source is


def test_centroid_placement_keeps_the_source_centroid():
    verts, faces = blob_mesh()
    source = bent(verts, np.random.default_rng(6))[None] + [0.0, 0.0, 1.5]
    result = ArapFit(verts, faces, pull_length=10.0, placement="centroid").fit(source)
    np.testing.assert_allclose(result.verts.mean(axis=1), source.mean(axis=1), atol=1e-10)


def test_floor_placement_puts_the_lowest_vertex_at_the_sources():
    verts, faces = blob_mesh()
    rng = np.random.default_rng(6)
    source = np.stack([bent(verts, rng) * [1, 1, 1.3], bent(verts, rng) * [1, 1, 0.7]])
    source += [0.5, -0.2, 1.0]
    result = ArapFit(verts, faces, pull_length=10.0).fit(source)
    centroid = ArapFit(verts, faces, pull_length=10.0, placement="centroid").fit(source)
    np.testing.assert_allclose(
        result.verts[..., 2].min(axis=1), source[..., 2].min(axis=1), atol=1e-12
    )
    np.testing.assert_allclose(result.verts[..., :2], centroid.verts[..., :2], atol=1e-12)
    shift = result.verts - centroid.verts  # (T, V, 3): one vertical translation per frame
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-12)
    assert np.abs(shift[:, 0, 2]).min() > 1e-3  # the two placements differ here


def test_energy_decreases_monotonically_and_the_stopping_rule():
    verts, faces = blob_mesh()
    rng = np.random.default_rng(7)
    source = np.stack([bent(verts, rng, 1.0), bent(verts, rng, 2.0)])
    result = ArapFit(verts, faces, pull_length=0.5, max_iter=15, tol=0.0).fit(source)
    assert (result.iterations == 15).all()
    steps = np.diff(result.energy, axis=1)  # (T, 14)
    assert (steps <= 1e-12 * result.energy[:, :1]).all()
    assert (steps < 0).any()
    stopped = ArapFit(verts, faces, pull_length=0.5, max_iter=50, tol=1e-2).fit(source)
    for t, k in enumerate(stopped.iterations):
        e = stopped.energy[t]
        assert 1 < k < 50 and np.isnan(e[k:]).all()
        assert e[k - 2] - e[k - 1] <= 1e-2 * e[k - 2]  # the last step gained too little
        assert (e[: k - 2] - e[1 : k - 1] > 1e-2 * e[: k - 2]).all()  # the earlier ones not


def test_mismatched_vertex_counts_raise_one_line():
    verts, faces = blob_mesh()
    with pytest.raises(ValueError, match="poses have 43 vertices, the identity 42"):
        ArapFit(verts, faces).fit(np.zeros((1, 43, 3)))
    with pytest.raises(ValueError, match="same|both"):
        ArapMethod(faces)(torch.zeros(1, 43, 3), torch.zeros(1, 42, 3))


@pytest.mark.parametrize(
    "kwargs", [{"pull_length": 0.0}, {"max_iter": 0}, {"tol": -1.0}, {"placement": "top"}]
)
def test_bad_options_raise(kwargs):
    verts, faces = blob_mesh()
    with pytest.raises(ValueError):
        ArapFit(verts, faces, **kwargs)


def test_bad_shapes_raise():
    verts, faces = blob_mesh()
    with pytest.raises(ValueError, match=r"\(T, V, 3\)"):
        ArapFit(verts, faces).fit(np.zeros((42, 3)))
    with pytest.raises(ValueError, match="outside"):
        ArapFit(verts, faces + 1)


def test_method_matches_arap_transfer_and_caches_per_identity():
    verts, faces = blob_mesh()
    other, _ = blob_mesh(seed=1)
    rng = np.random.default_rng(8)
    poses = np.stack([bent(verts, rng), bent(other, rng), bent(verts, rng, 0.8)])
    identities = np.stack([verts, other, verts])
    method = ArapMethod(torch.from_numpy(faces), pull_length=0.5)
    out = method(
        torch.tensor(poses, dtype=torch.float32), torch.tensor(identities, dtype=torch.float32)
    )
    assert out.dtype == torch.float32 and out.shape == poses.shape
    assert len(method._fits) == 2  # one factorisation per distinct identity
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731  (the method's inputs)
    for b in range(3):
        want = arap_transfer(f32(identities[b]), f32(poses[b : b + 1]), faces, pull_length=0.5)
        np.testing.assert_allclose(out[b].numpy(), want[0], atol=1e-5)
    method(
        torch.tensor(poses[:1], dtype=torch.float32),
        torch.tensor(identities[:1], dtype=torch.float32),
    )
    assert len(method._fits) == 2  # reused


def test_method_cache_is_bounded():
    verts, faces = blob_mesh()
    method = ArapMethod(faces, cache_size=2)
    for k in range(4):
        ident = torch.tensor(verts * (1 + 0.1 * k))[None]
        method(ident, ident)
    assert len(method._fits) == 2
