"""External checks: the measures against naive loops, and the TOSCA / SMPL-demo runs on small
synthetic files laid out as ``shared/external`` is (the real folder is read by one marked test).
"""

import math

import numpy as np
import pytest
import torch
import trimesh

from sst_core import external
from sst_core.arap import ArapMethod
from sst_core.baselines import CopyInput
from sst_core.upaxis import z_up_to_y_up

REAL = external.default_root()


@pytest.fixture(scope="module")
def ellipsoid():
    """A closed, body-tall surface, Z up: 162 vertices, 320 outward triangles."""
    mesh = trimesh.creation.icosphere(subdivisions=2)
    return (mesh.vertices * [0.25, 0.15, 0.85]).astype(np.float32), np.asarray(mesh.faces)


def posed(vertices, k: int) -> np.ndarray:
    """A smooth, non-rigid "pose" ``k`` of a body: a bend and a twist that grow with height."""
    z = vertices[:, 2:3]
    bend = np.concatenate([0.1 * k * z**2, 0.05 * k * np.sin(3 * z), 0 * z], axis=1)
    angle = 0.3 * k * z[:, 0]
    c, s = np.cos(angle), np.sin(angle)
    x, y = vertices[:, 0] * c - vertices[:, 1] * s, vertices[:, 0] * s + vertices[:, 1] * c
    return (np.stack([x, y, vertices[:, 2]], 1) + bend).astype(np.float32)


def crouched(vertices) -> np.ndarray:
    """As deep as it is tall: a mesh that cannot tell which way is up."""
    extent = vertices.max(0) - vertices.min(0)
    return (vertices * np.float32([1.0, 0.9 / extent[1], 0.9 / extent[2]])).astype(np.float32)


@pytest.fixture(scope="module")
def folder(tmp_path_factory, ellipsoid):
    """``tosca_david.npz`` and ``tosca_michael.npz`` (Z up) and ``smpl_demo.npz`` (Y up)."""
    vertices, faces = ellipsoid
    root = tmp_path_factory.mktemp("external")
    for person in ("david", "michael"):
        numbers = sorted({n for pair in external.TOSCA_PAIRS[person] for n in pair})
        meshes = np.stack([posed(vertices, k) for k in range(len(numbers))])
        meshes[numbers.index(2) if 2 in numbers else 1] = crouched(meshes[1])
        if person == "michael":
            meshes[numbers.index(5)] = crouched(meshes[numbers.index(5)])
        np.savez(root / f"tosca_{person}.npz", vertices=meshes, faces=faces.astype(np.int32),
                 poses=np.array(numbers))  # fmt: skip
    names = list(external.SMPL_PEOPLE.values()) + ["KangsanKim07/13_643.obj"]
    scales = np.linspace(0.8, 1.3, len(names))[:, None, None]
    people = np.stack([posed(vertices, k) for k in range(len(names))]) * np.float32([1, 1, 0.1])
    people = people * scales + vertices * np.float32([0, 0, 0.9])  # build varies, height less
    np.savez(root / "smpl_demo.npz", vertices=z_up_to_y_up(people).astype(np.float32),
             faces=faces.astype(np.int32), names=np.array(names))  # fmt: skip
    return root


# -- the measures against naive loops ---------------------------------------------------------


def naive_volume(vertices, faces) -> float:
    total = 0.0
    for a, b, c in faces:
        pa, pb, pc = (np.asarray(vertices[i], np.float64) for i in (a, b, c))
        total += float(np.dot(pa, np.cross(pb, pc))) / 6.0
    return total


def naive_normal_angle(a, b, faces) -> float:
    def normals(v):
        out = [np.zeros(3) for _ in v]
        for f in faces:
            p = [np.asarray(v[i], np.float64) for i in f]
            n = np.cross(p[1] - p[0], p[2] - p[0])
            for i in f:
                out[i] += n
        return [n / np.linalg.norm(n) for n in out]

    angles = [math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(x, y))))))
              for x, y in zip(normals(a), normals(b))]  # fmt: skip
    return sum(angles) / len(angles)


def test_enclosed_volume_matches_trimesh_and_a_naive_loop(ellipsoid):
    vertices, faces = ellipsoid
    other = posed(vertices, 2)
    got = external.enclosed_volume(np.stack([vertices, other]), faces)  # (2,)
    assert got.shape == (2,)
    for v, g in zip((vertices, other), got):
        assert g == pytest.approx(naive_volume(v, faces), rel=1e-9)
        assert g == pytest.approx(trimesh.Trimesh(v, faces, process=False).volume, rel=1e-6)
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    assert external.enclosed_volume(box.vertices, box.faces) == pytest.approx(6.0)


def test_volume_error_pct(ellipsoid):
    vertices, faces = ellipsoid
    assert external.volume_error_pct(vertices * 1.1, vertices, faces) == pytest.approx(33.1)
    got = external.volume_error_pct(np.stack([vertices, posed(vertices, 1)]), vertices, faces)
    want = 100 * (naive_volume(posed(vertices, 1), faces) / naive_volume(vertices, faces) - 1)
    np.testing.assert_allclose(got, [0.0, want], atol=1e-9)


def test_normal_angle_matches_a_naive_loop(ellipsoid):
    vertices, faces = ellipsoid
    other = posed(vertices, 3)
    assert external.normal_angle_deg(other, vertices, faces) == pytest.approx(
        naive_normal_angle(other, vertices, faces), rel=1e-6
    )
    got = external.normal_angle_deg(np.stack([vertices, other]), np.stack([vertices] * 2), faces)
    assert got.shape == (2,) and got[0] == pytest.approx(0.0, abs=1e-5)
    assert external.normal_angle_deg(vertices * [1, 1, -1], vertices, faces) > 30  # mirrored


# -- methods on any template ------------------------------------------------------------------


def test_transfer_with_copy_arap_and_a_network(ellipsoid):
    from sst_core.model import Generator, ModelConfig

    vertices, faces = ellipsoid
    frames = np.stack([posed(vertices, 1), posed(vertices, 2)])
    np.testing.assert_array_equal(external.transfer_with(CopyInput(), vertices, frames, faces),
                                  frames)  # fmt: skip
    arap = ArapMethod(np.empty((0, 3), np.int64))  # made for the faces it is given
    out = external.transfer_with(arap, vertices, frames, faces)
    assert out.shape == frames.shape and np.isfinite(out).all()
    assert external.for_faces(arap, faces).faces.shape == faces.shape
    torch.manual_seed(0)
    config = ModelConfig(encoder=(8, 16, 32), decoder=(32, 16, 8), output_scale=0.05)
    out = external.transfer_with(Generator(config), vertices, frames, faces)
    assert out.shape == frames.shape and np.isfinite(out).all()


# -- the runs on synthetic files --------------------------------------------------------------


def test_tosca_self_transfer(folder):
    methods = {"copy_input": CopyInput(), "arap": ArapMethod(np.empty((0, 3), np.int64))}
    result = external.tosca_self_transfer(methods, folder)
    assert result["pairs"] == {p: [list(x) for x in external.TOSCA_PAIRS[p]]
                               for p in ("david", "michael")}  # victoria's file is absent
    assert result["up"] == {"david": "z", "michael": "z"}  # michael 5 crouches: the set decides
    copy, arap = result["methods"]["copy_input"], result["methods"]["arap"]
    assert copy["rmse_centred_m"] == 0.0 and len(copy["per_pair"]) == 6
    assert arap["rmse_centred_m"] > 0 and set(arap["per_person"]) == {"david", "michael"}
    worst = max(arap["per_pair"].values())
    assert arap["worst_rmse_centred_m"] == worst
    assert arap["rmse_centred_m"] == pytest.approx(np.mean(list(arap["per_pair"].values())))
    assert set(result["seconds_per_frame"]) == {"copy_input", "arap"}


def test_smpl_demo_is_read_y_up_and_measured(folder, ellipsoid):
    _, faces = ellipsoid
    result = external.smpl_demo({"copy_input": CopyInput()}, folder)
    assert result["up"] == "y" and result["pairs"] == [list(p) for p in external.SMPL_PAIRS]
    (note,) = result["notes"]
    assert note.startswith("smpl_demo.npz: Y up") and external.notes({"smpl_demo": result})
    assert not external.smpl_demo({"copy_input": CopyInput()}, folder, up="y")["notes"]
    copy = result["methods"]["copy_input"]
    assert copy["normal_angle_deg"] == pytest.approx(0.0, abs=1e-4)
    data = np.load(folder / "smpl_demo.npz")
    names = list(data["names"])
    volume = {p: naive_volume(data["vertices"][names.index(n)], faces)
              for p, n in external.SMPL_PEOPLE.items()}  # fmt: skip
    errors = [100 * (volume[j] / volume[i] - 1) for i, j in external.SMPL_PAIRS]
    assert copy["volume_error_pct_mean"] == pytest.approx(np.mean(np.abs(errors)), rel=1e-6)
    assert abs(copy["volume_error_pct_worst"]) == pytest.approx(max(np.abs(errors)), rel=1e-6)
    assert result["volumes_l"]["18"] == pytest.approx(1000 * abs(volume["18"]), abs=0.01)


def test_run_external_adds_the_baselines_and_skips_an_absent_folder(folder, tmp_path):
    result = external.run_external({}, folder)
    assert set(result["smpl_demo"]["methods"]) == {"arap", "copy_input"}
    assert set(result["tosca"]["methods"]) == {"arap", "copy_input"}
    skipped = external.run_external({}, tmp_path / "none")
    assert "no external meshes at" in skipped["skipped"] and str(tmp_path) in skipped["skipped"]
    assert "skipped: no external meshes" in external.render_markdown(skipped)
    md = external.render_markdown(result)
    assert "TOSCA self-transfer" in md and "SMPL demo" in md
    assert external.missing(folder) is None


@pytest.mark.slow
@pytest.mark.skipif(external.missing(REAL) is not None,
                    reason=f"the external meshes are not here ({REAL})")  # fmt: skip
def test_the_real_files_are_read_with_the_right_up_axis():
    """On ``shared/external``: SMPL is Y up, TOSCA Z up, michael's crouching poses included."""
    result = external.smpl_demo({"copy_input": CopyInput()}, REAL)
    assert result["up"] == "y"
    assert 35 < result["volumes_l"]["26"] < 45 and 160 < result["volumes_l"]["18"] < 170
    vertices, _, poses, axis = external.load_npz(REAL / "tosca_michael.npz", None)
    assert axis.axis == "z" and {2, 5, 11, 18} <= set(int(p) for p in poses)
