"""Other meshings of a surface, every vertex on it: resampling, remeshing, the reserved seed."""

import numpy as np
import pytest
import trimesh

from sst_core import meshing
from sst_core.meshing import EVAL_SEED, MeshingSpec, remesh, resample, training_meshing


@pytest.fixture(scope="module")
def sphere():
    """A closed surface: 162 vertices, 320 triangles, stretched so lengths vary."""
    mesh = trimesh.creation.icosphere(subdivisions=2)
    return mesh.vertices * [0.3, 0.2, 0.9], np.asarray(mesh.faces, np.int64)


def naive_resample(vertices, faces, face_index, weights):
    """One new vertex at a time, one corner at a time."""
    out = np.zeros((len(face_index), 3))
    for w, (f, bary) in enumerate(zip(face_index, weights)):
        for k in range(3):
            out[w] += bary[k] * np.asarray(vertices[faces[f][k]])
    return out


def test_resample_matches_a_naive_loop(sphere):
    vertices, faces = sphere
    rng = np.random.default_rng(0)
    face_index = rng.integers(len(faces), size=50)
    weights = rng.dirichlet(np.ones(3), size=50)
    got = resample(vertices, faces, face_index, weights)
    np.testing.assert_allclose(got, naive_resample(vertices, faces, face_index, weights))
    batch = np.stack([vertices, 2 * vertices]).astype(np.float32)  # (2, V, 3)
    got = resample(batch, faces, face_index, weights)
    assert got.shape == (2, 50, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got[1], 2 * got[0], rtol=1e-5)


def test_remesh_is_another_closed_meshing_of_the_same_surface(sphere):
    vertices, faces = sphere
    new_faces, face_index, weights = remesh(vertices, faces, 300, seed=1)
    assert len(face_index) == 300 and new_faces.max() == 299
    np.testing.assert_allclose(weights.sum(1), 1.0)
    assert (weights >= 0).all() and ((weights > 0).sum(1) <= 2).all()  # a vertex or an edge
    points = resample(vertices, faces, face_index, weights)
    new = trimesh.Trimesh(points, new_faces, process=False)
    old = trimesh.Trimesh(vertices, faces, process=False)
    assert new.is_watertight and new.is_winding_consistent
    assert new.volume == pytest.approx(old.volume, rel=0.1)
    assert len(new_faces) == 2 * 300 - 4  # a closed genus-0 surface: F = 2V - 4
    # the new vertices are not the old ones: most lie on edges, between two old vertices
    assert ((weights > 0).sum(1) == 2).mean() > 0.5


def test_ground_truth_comes_across_exactly(sphere):
    """Any deformation of the surface, resampled, is that deformation on the new meshing."""
    vertices, faces = sphere
    new_faces, face_index, weights = remesh(vertices, faces, 250, seed=3)
    rotation = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    moved = vertices @ rotation.T + [0.1, -0.2, 0.3]  # rigid, so linear in the vertices
    np.testing.assert_allclose(
        resample(moved, faces, face_index, weights),
        resample(vertices, faces, face_index, weights) @ rotation.T + [0.1, -0.2, 0.3],
        atol=1e-12,
    )


def test_seeded_and_deterministic(sphere):
    vertices, faces = sphere
    a = remesh(vertices, faces, 280, seed=5)
    b = remesh(vertices, faces, 280, seed=5)
    c = remesh(vertices, faces, 280, seed=6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[2], c[2])


def test_bad_arguments_and_the_reserved_seed(sphere):
    with pytest.raises(ValueError):
        remesh(*sphere, 2, seed=0)
    with pytest.raises(ValueError, match="reserved"):
        training_meshing(EVAL_SEED, 0.5)
    assert MeshingSpec(1, 0.6).n_vertices == round(0.6 * 12272)


@pytest.mark.slow
def test_a_meshing_of_anny():
    m = meshing.make_meshing(MeshingSpec(7, 0.5, "notoes_collapse5pc"))
    assert m.n_vertices == round(0.5 * 615)
    from sst_core.body import Identity, get_body

    body = get_body("notoes_collapse5pc")
    posed = body.neutral_vertices([Identity("x", {"weight": 0.9})])  # (1, 615, 3)
    points = resample(posed, body.faces, m.face_index, m.weights)  # (1, W, 3)
    assert points.shape == (1, m.n_vertices, 3) and np.isfinite(points).all()


@pytest.mark.slow
def test_vertex_weights_give_the_eval_meshing_anny_s_canonical_frame():
    """A vertex mean follows the sampling: unweighted, the eval meshing of anny's reference
    body faces +Y (the feet's third moment changes sign); weighted by how many of anny's
    vertices each vertex stands for, its frame is anny's own."""
    import torch

    from sst_core.body import get_body
    from sst_core.frames import heading, identity_frame
    from sst_core.topology import anny_topology_reference

    m = meshing.eval_meshing()
    reference = anny_topology_reference("notoes")[1].astype(np.float64)
    mesh = resample(reference[None], get_body("notoes").faces, m.face_index, m.weights)
    w = m.vertex_weights()
    assert w.shape == (m.n_vertices,) and (w > 0).all() and w.mean() == pytest.approx(1.0)

    def turn(a, b):
        return abs(np.degrees((float(a) - float(b) + np.pi) % (2 * np.pi) - np.pi))

    anny = heading(torch.as_tensor(reference)[None])[0]
    mesh = torch.as_tensor(mesh)
    assert turn(heading(mesh)[0], anny) > 170  # what the weights are for
    assert turn(heading(mesh, torch.as_tensor(w))[0], anny) < 1
    centre = identity_frame(mesh, torch.as_tensor(w)).centre[0, 0].numpy()
    assert np.linalg.norm(centre - reference.mean(0)) < 0.01
    assert np.linalg.norm(mesh[0].numpy().mean(0) - reference.mean(0)) > 0.1
