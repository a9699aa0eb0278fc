import numpy as np
import pytest
import torch

from sst_core.geometry import mesh_edges


def naive_edges(faces):
    edges = set()
    for face in faces:
        for k in range(3):
            i, j = int(face[k]), int(face[(k + 1) % 3])
            if i != j:
                edges.add((min(i, j), max(i, j)))
    return sorted(edges)


def test_matches_naive_on_random_faces():
    rng = np.random.default_rng(0)
    faces = rng.integers(0, 30, size=(80, 3))
    got = mesh_edges(faces)
    assert got.dtype == torch.int64
    assert got.tolist() == [list(e) for e in naive_edges(faces)]


def test_tetrahedron_has_six_edges_and_accepts_tensors():
    faces = torch.tensor([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]], dtype=torch.int32)
    got = mesh_edges(faces)
    assert got.shape == (6, 2)
    assert bool((got[:, 0] < got[:, 1]).all())
    assert torch.equal(got, mesh_edges(faces.numpy()))


def test_shared_edges_counted_once_regardless_of_orientation():
    got = mesh_edges(np.array([[0, 1, 2], [2, 1, 3]]))
    assert got.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]


def test_empty_faces_give_no_edges():
    got = mesh_edges(np.zeros((0, 3), dtype=np.int64))
    assert got.shape == (0, 2) and got.dtype == torch.int64


@pytest.mark.parametrize("faces", [np.zeros((4, 4), int), np.zeros(3, int), np.zeros((2, 3))])
def test_bad_faces_raise(faces):
    with pytest.raises(ValueError, match="faces"):
        mesh_edges(faces)
