import pathlib
import time

import numpy as np
import pytest
import trimesh

from sst_core import io, upaxis
from sst_core.cli.common import run
from sst_core.errors import InputError
from sst_core.io import (
    MESH_SUFFIXES,
    natural_key,
    read_mesh,
    read_sequence,
    write_mesh,
    write_sequence,
)
from sst_core.upaxis import given_up


@pytest.fixture(scope="module")
def body():
    """A real body mesh: 615 vertices, metres, Z up, facing -Y."""
    from sst_core.body import BodyModel, Identity

    model = BodyModel("notoes_collapse5pc")
    vertices = model.neutral_vertices([Identity("a", {})])[0].numpy()  # (615, 3)
    return vertices, np.asarray(model.faces, np.int64)


def box(extents=(0.5, 0.3, 1.7)):
    """A body-sized box: 8 vertices, 12 triangles."""
    return trimesh.creation.box(extents=extents)


def error(excinfo, path, *words):
    """The error names the file, is one line and says each of ``words``."""
    message = str(excinfo.value)
    assert isinstance(excinfo.value, InputError)
    assert excinfo.value.path == pathlib.Path(path)
    assert "\n" not in message
    assert message.startswith(f"{path}: "), message
    for word in words:
        assert word in message, message
    return message


def frames(body, n=3):
    vertices, faces = body
    shift = np.arange(n, dtype=np.float32)[:, None, None] * np.float32(0.01)
    return vertices[None] + shift, faces  # (n, V, 3)


# -- round trips ------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_write_read_round_trip_is_exact(tmp_path, body, suffix):
    vertices, faces = body
    path = write_mesh(tmp_path / f"body{suffix}", vertices, faces)
    mesh = read_mesh(path, expect_vertices=615)
    assert mesh.path == path
    assert mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.int64
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.faces, faces)


def test_write_accepts_torch(tmp_path, body):
    import torch

    vertices, faces = body
    path = write_mesh(tmp_path / "t.ply", torch.from_numpy(vertices).requires_grad_(), faces)
    np.testing.assert_array_equal(read_mesh(path).vertices, vertices)


def test_ply_is_binary(tmp_path, body):
    path = write_mesh(tmp_path / "b.ply", *body)
    assert b"format binary_little_endian" in path.read_bytes()[:200]


def test_read_off_keeps_order(tmp_path, body):
    vertices, faces = body
    path = tmp_path / "body.off"
    path.write_text(trimesh.Trimesh(vertices, faces, process=False).export(file_type="off"))
    mesh = read_mesh(path)
    np.testing.assert_allclose(mesh.vertices, vertices, atol=1e-6)
    np.testing.assert_array_equal(mesh.faces, faces)


def test_read_glb_keeps_order(tmp_path, body):
    vertices, faces = body
    path = tmp_path / "body.glb"
    scene = trimesh.Scene([trimesh.Trimesh(vertices, faces, process=False)])
    path.write_bytes(scene.export(file_type="glb"))
    mesh = read_mesh(path)
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.faces, faces)


def test_read_gltf_with_its_buffer(tmp_path, body):
    vertices, faces = body
    scene = trimesh.Scene([trimesh.Trimesh(vertices, faces, process=False)])
    for name, data in scene.export(file_type="gltf").items():
        (tmp_path / name).write_bytes(data)
    mesh = read_mesh(tmp_path / "model.gltf")
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.faces, faces)


def test_read_stl_merges_corners(tmp_path, body):
    vertices, faces = body
    path = tmp_path / "body.stl"
    path.write_bytes(trimesh.Trimesh(vertices, faces, process=False).export(file_type="stl"))
    mesh = read_mesh(path)
    corners = vertices[faces]  # (F, 3, 3)
    np.testing.assert_array_equal(mesh.vertices[mesh.faces], corners)  # same triangles
    assert len(mesh.vertices) == len(np.unique(corners.reshape(-1, 3), axis=0))


def test_obj_uv_seams_do_not_split_vertices(tmp_path):
    # a quad with per-corner UVs and normals: trimesh would split, we must not
    path = tmp_path / "seam.obj"
    path.write_text(
        "v 0 0 0\nv 0.4 0 0\nv 0.4 0 1.7\nv 0 0 1.7\nv 0.2 0.2 0.8\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 -1 0\n"
        "f 1/1/1 2/2/1 3/3/1 4/4/1\nf -5/2/1 -4/1/1 -1/3/1\n"
    )
    mesh = read_mesh(path)
    assert mesh.vertices.shape == (5, 3)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])


# -- sequences --------------------------------------------------------------------------------


def test_natural_key():
    names = ["frame_10.ply", "frame_2.ply", "Frame_1.ply", "frame_1a.ply", "a.ply"]
    assert sorted(names, key=natural_key) == [
        "a.ply", "Frame_1.ply", "frame_1a.ply", "frame_2.ply", "frame_10.ply"
    ]
    assert natural_key(pathlib.Path("x/frame_2")) == natural_key("frame_2")


def test_sequence_round_trip_in_natural_order(tmp_path, body):
    vertices, faces = frames(body, 3)
    names = ["frame_10.ply", "frame_2.ply", "frame_1.ply"]
    written = write_sequence(tmp_path / "out", vertices, faces, names)
    assert [p.name for p in written] == names
    (tmp_path / "out" / "notes.txt").write_text("ignored")
    (tmp_path / "out" / ".hidden.ply").write_text("ignored")
    seq = read_sequence(tmp_path / "out", expect_vertices=615)
    assert [p.name for p in seq.paths] == ["frame_1.ply", "frame_2.ply", "frame_10.ply"]
    assert seq.vertices.shape == (3, 615, 3) and seq.vertices.dtype == np.float32
    assert seq.n_frames == 3
    np.testing.assert_array_equal(seq.vertices, vertices[[2, 1, 0]])
    np.testing.assert_array_equal(seq.faces, faces)
    assert read_sequence(tmp_path / "out", max_frames=2).paths == seq.paths[:2]


def test_read_sequence_is_fast(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=5)  # 10,242 vertices
    base = np.asarray(sphere.vertices, np.float32) * np.float32([0.3, 0.15, 0.85])
    base = np.concatenate([base, base[: 12272 - len(base)]])  # (12272, 3)
    vertices = np.repeat(base[None], 100, axis=0)  # (100, 12272, 3)
    write_sequence(tmp_path, vertices, sphere.faces, [f"f{t:03d}.ply" for t in range(100)])
    start = time.perf_counter()
    seq = read_sequence(tmp_path, expect_vertices=12272)
    assert time.perf_counter() - start < 10.0  # ~0.5 s on 2 cores
    assert seq.vertices.shape == (100, 12272, 3)


def test_y_up_is_rotated_to_z_up(tmp_path, body):
    vertices, faces = body  # Z up, facing -Y
    y_up = np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)  # facing +Z
    path = write_mesh(tmp_path / "yup.ply", y_up, faces)
    np.testing.assert_allclose(read_mesh(path).vertices, y_up, atol=1e-7)  # as stored
    np.testing.assert_allclose(read_mesh(path, up="y").vertices, vertices, atol=1e-7)
    np.testing.assert_allclose(io.y_up_to_z_up(np.float32([[1, 2, 3]])), [[1, -3, 2]])
    seq_path = write_sequence(tmp_path / "seq", y_up[None], faces, ["f.ply"])[0].parent
    np.testing.assert_allclose(read_sequence(seq_path, up="y").vertices[0], vertices, atol=1e-7)
    up = io.decide_files_up(path, seq_path)
    assert (up.axis, up.automatic) == ("y", True)
    assert "Y up" in up.note("yup.ply") and "--z-up" in up.note("yup.ply")
    assert io.decide_files_up(tmp_path / "missing.ply", given="z").axis == "z"  # nothing read


def crouched(vertices):
    """A Z-up body squashed to a crouch: as deep as it is tall, so alone it cannot tell."""
    return vertices * np.float32([1.0, 2.0, 0.55])  # (V, 3)


def lying(vertices):
    """A Z-up body lying on its back along Y: alone it would look Y up."""
    return np.stack([vertices[:, 0], vertices[:, 2], vertices[:, 1]], axis=1)  # (V, 3)


def test_crouching_and_lying_z_up_frames_are_accepted(tmp_path, body):
    """The standing identity decides once; a crouching or lying frame is never refused."""
    vertices, faces = body
    assert upaxis.upright_votes(crouched(vertices)) == 0
    assert upaxis.upright_votes(lying(vertices)) == -1
    identity = write_mesh(tmp_path / "identity.ply", vertices, faces)
    frames = np.stack([vertices, crouched(vertices), lying(vertices)])  # (3, V, 3)
    seq = write_sequence(tmp_path / "seq", frames, faces, ["a.ply", "b.ply", "c.ply"])[0].parent
    up = io.decide_files_up(identity, seq)
    assert (up.axis, up.basis) == ("z", "the standing identity")
    assert up.note("identity.ply") is None  # automatic Z says nothing
    np.testing.assert_array_equal(read_sequence(seq, up=up.axis).vertices, frames)
    assert len(list(io.iter_sequence(seq, up=up.axis))) == 3
    read_mesh(seq / "c.ply")  # a lying frame alone is read as stored


@pytest.mark.parametrize("axis", ["z", "y"])
def test_the_set_decides_when_the_identity_cannot_tell(tmp_path, body, axis):
    vertices, faces = body
    to_file = upaxis.UpAxis(axis).from_z_up
    identity = write_mesh(tmp_path / "identity.ply", to_file(crouched(vertices)), faces)
    frames = to_file(np.stack([vertices, vertices + 0.1, crouched(vertices)]))
    seq = write_sequence(tmp_path / "seq", frames, faces, ["a.ply", "b.ply", "c.ply"])[0].parent
    up = io.decide_files_up(identity, seq)
    assert up.axis == axis and up.automatic and "2 of the 2 upright" in up.basis


def test_an_ambiguous_set_asks_for_an_axis(tmp_path, body):
    vertices, faces = body
    identity = write_mesh(tmp_path / "identity.ply", crouched(vertices), faces)
    frames = np.stack([crouched(vertices), crouched(vertices) + 0.1])
    seq = write_sequence(tmp_path / "seq", frames, faces, ["a.ply", "b.ply"])[0].parent
    with pytest.raises(InputError) as e:
        io.decide_files_up(identity, seq)
    error(e, seq, "cannot tell the up axis", "--y-up or --z-up")
    assert io.decide_files_up(identity, seq, given="z").axis == "z"


def naive_votes(meshes) -> list:
    """One mesh at a time, in plain Python."""
    out = []
    for mesh in meshes:
        lo = [min(p[k] for p in mesh) for k in range(3)]
        hi = [max(p[k] for p in mesh) for k in range(3)]
        ext = [h - low for h, low in zip(hi, lo)]
        vote = 0
        if ext[2] >= 1.5 * ext[1] and ext[2] >= 0.6 * max(ext):
            vote = 1
        if ext[1] >= 1.5 * ext[2] and ext[1] >= 0.6 * max(ext):
            vote = -1
        out.append(vote)
    return out


def test_upright_votes_match_a_naive_loop():
    rng = np.random.default_rng(0)
    meshes = rng.normal(size=(64, 20, 3)) * rng.uniform(0.1, 2.0, size=(64, 1, 3))
    assert upaxis.upright_votes(meshes).tolist() == naive_votes(meshes.tolist())
    assert upaxis.upright_votes(meshes[0]).shape == ()


def test_rotations_invert_each_other():
    x = np.random.default_rng(1).normal(size=(4, 5, 3))
    np.testing.assert_allclose(io.z_up_to_y_up(io.y_up_to_z_up(x)), x)
    up = upaxis.UpAxis("y")
    np.testing.assert_allclose(up.from_z_up(up.to_z_up(x)), x)
    with pytest.raises(ValueError):
        upaxis.UpAxis("x")
    assert [given_up(), given_up(y_up=True), given_up(z_up=True)] == [None, "y", "z"]
    with pytest.raises(InputError):
        given_up(True, True)


# -- validation -------------------------------------------------------------------------------


def test_missing_file_and_folder_given_as_file(tmp_path):
    with pytest.raises(InputError) as e:
        read_mesh(tmp_path / "nope.ply")
    error(e, tmp_path / "nope.ply", "no such file")
    with pytest.raises(InputError) as e:
        read_mesh(tmp_path)
    error(e, tmp_path, "is a folder")


def test_unsupported_suffix(tmp_path):
    path = tmp_path / "body.xyz"
    path.write_text("0 0 0\n")
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "unsupported suffix '.xyz'", ".ply", ".glb")


@pytest.mark.parametrize("data", [b"", b"ply\nformat nonsense\n", b"\x00\xff" * 40])
def test_corrupt_ply(tmp_path, data):
    path = tmp_path / "bad.ply"
    path.write_bytes(data)
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "cannot read as PLY")


def test_truncated_ply(tmp_path, body):
    path = write_mesh(tmp_path / "cut.ply", *body)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(InputError) as e:
        read_mesh(path)
    # every read error says "corrupt or truncated?"; this one must also give the cause
    error(e, path, "cannot read as PLY", "unexpected length")


def test_corrupt_obj(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 zero 0\nf 1 2 3\n")
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "line 2 is not valid OBJ")


def test_face_index_out_of_range(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 0.4 0 0\nv 0 0 1.7\nf 1 2 9\n")
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "refers to vertex 8", "has 3")


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_point_cloud(tmp_path, suffix):
    path = tmp_path / f"cloud{suffix}"
    if suffix == ".ply":
        points = trimesh.PointCloud(box().vertices)
        path.write_bytes(points.export(file_type="ply"))
    else:
        path.write_text("v 0 0 0\nv 0.4 0 0\nv 0 0 1.7\n")
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "no faces", "point cloud")


def test_several_meshes_in_a_scene(tmp_path):
    path = tmp_path / "two.glb"
    path.write_bytes(trimesh.Scene([box(), box()]).export(file_type="glb"))
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "2 meshes in the scene; expected one")


def test_non_finite(tmp_path, body):
    vertices, faces = body
    vertices = vertices.copy()
    vertices[[3, 7], 0] = np.nan
    vertices[9, 2] = np.inf
    path = tmp_path / "nan.obj"
    np.savetxt(path, vertices, fmt="v %.9g %.9g %.9g")
    with open(path, "a") as fh:
        np.savetxt(fh, faces + 1, fmt="f %d %d %d")
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, "3 of 615 vertices have non-finite coordinates")


def test_vertex_count_against_the_identity(tmp_path, body):
    path = write_mesh(tmp_path / "body.ply", *body)
    with pytest.raises(InputError) as e:
        read_mesh(path, expect_vertices=12272, expected_by="the identity a.ply has")
    error(e, path, "has 615 vertices; the identity a.ply has 12,272")
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path, expect_vertices=1229)
    error(e, path, "has 615 vertices; expected 1,229")


@pytest.mark.parametrize(
    "scale, words",
    [
        (100.0, ["looks like centimetres (largest extent 162)", "convert to metres"]),
        (1000.0, ["looks like millimetres (largest extent 1,623)", "convert to metres"]),
        (10.0, ["largest extent 16.2 is not a human's", "check the units"]),
    ],
)
def test_units(tmp_path, body, scale, words):
    vertices, faces = body
    path = write_mesh(tmp_path / "big.ply", vertices * scale, faces)
    with pytest.raises(InputError) as e:
        read_mesh(path)
    error(e, path, *words)


def test_empty_folder_and_no_mesh_files(tmp_path):
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path / "missing")
    error(e, tmp_path / "missing", "no such folder")
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path)
    error(e, tmp_path, "empty")
    (tmp_path / "readme.txt").write_text("hi")
    (tmp_path / "scene.mtl").write_text("hi")
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path)
    error(e, tmp_path, "no mesh files among 2 files", *MESH_SUFFIXES)
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path / "readme.txt")
    error(e, tmp_path / "readme.txt", "expected a folder")


def test_mixed_formats(tmp_path, body):
    write_mesh(tmp_path / "f1.ply", *body)
    write_mesh(tmp_path / "f2.obj", *body)
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path)
    error(e, tmp_path, "mixes mesh formats (.obj, .ply)")


def test_frame_with_another_vertex_count(tmp_path, body):
    vertices, faces = body
    write_mesh(tmp_path / "frame_1.ply", vertices, faces)
    write_mesh(tmp_path / "frame_2.ply", vertices[:600], faces[(faces < 600).all(axis=1)])
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path)
    error(e, tmp_path / "frame_2.ply", "has 600 vertices; the first frame frame_1.ply has 615")


def test_frame_with_other_faces(tmp_path, body):
    vertices, faces = body
    write_mesh(tmp_path / "frame_1.ply", vertices, faces)
    write_mesh(tmp_path / "frame_2.ply", vertices, faces[:, [1, 0, 2]])
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path)
    error(e, tmp_path / "frame_2.ply", "faces differ from the first frame frame_1.ply")


QUAD_OBJ = "v 0 0 0\nv 0.4 0 0\nv 0.4 0.1 1.7\nv 0 0.1 1.7\n"


def test_quads_are_triangulated_consistently(tmp_path):
    for t in (1, 2):
        (tmp_path / f"q{t}.obj").write_text(QUAD_OBJ + "f 1 2 3 4\n")
    seq = read_sequence(tmp_path)
    np.testing.assert_array_equal(seq.faces, [[0, 1, 2], [0, 2, 3]])
    (tmp_path / "q3.obj").write_text(QUAD_OBJ + "f 2 3 4 1\n")  # same quad, other split
    with pytest.raises(InputError) as e:
        read_sequence(tmp_path)
    error(e, tmp_path / "q3.obj", "faces differ", "q1.obj")


def test_ply_quads_are_triangulated(tmp_path):
    path = tmp_path / "quad.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\n0.4 0 0\n0.4 0.1 1.7\n0 0.1 1.7\n4 0 1 2 3\n"
    )
    assert read_mesh(path).faces.shape == (2, 3)


# -- writing ----------------------------------------------------------------------------------


def test_no_overwrite_without_force(tmp_path, body):
    vertices, faces = body
    path = write_mesh(tmp_path / "a.ply", vertices, faces)
    before = path.read_bytes()
    with pytest.raises(InputError) as e:
        write_mesh(path, vertices + 1, faces)
    error(e, path, "exists; pass --force to overwrite")
    assert path.read_bytes() == before
    write_mesh(path, vertices + 1, faces, force=True)
    np.testing.assert_array_equal(read_mesh(path).vertices, vertices + 1)


def test_write_refuses_other_suffixes(tmp_path, body):
    with pytest.raises(InputError) as e:
        write_mesh(tmp_path / "a.stl", *body)
    error(e, tmp_path / "a.stl", "cannot write .stl", ".ply or .obj")


def test_write_rejects_bad_arrays(tmp_path, body):
    vertices, faces = body
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        write_mesh(tmp_path / "a.ply", vertices[:, :2], faces)
    with pytest.raises(ValueError, match="faces index"):
        write_mesh(tmp_path / "a.ply", vertices[:10], faces)
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_keeps_old_file_when_writer_fails(tmp_path, body, monkeypatch):
    vertices, faces = body
    path = write_mesh(tmp_path / "a.ply", vertices, faces)
    before = path.read_bytes()

    def half_then_fail(self, data):
        with open(self, "wb") as fh:
            fh.write(data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_bytes", half_then_fail)
    with pytest.raises(OSError, match="No space"):
        write_mesh(path, vertices + 1, faces, force=True)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.ply"]


def test_write_sequence_writes_nothing_if_a_target_exists(tmp_path, body):
    vertices, faces = frames(body, 3)
    names = ["f1.obj", "f2.obj", "f3.obj"]
    (tmp_path / "f2.obj").write_text("keep")
    (tmp_path / "f3.obj").write_text("keep")
    with pytest.raises(InputError) as e:
        write_sequence(tmp_path, vertices, faces, names)
    error(e, tmp_path / "f2.obj", "exists (and 1 more of the 3 frames); pass --force")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f2.obj", "f3.obj"]
    assert (tmp_path / "f2.obj").read_text() == "keep"
    write_sequence(tmp_path, vertices, faces, names, force=True)
    np.testing.assert_array_equal(read_sequence(tmp_path).vertices, vertices)


def test_write_sequence_checks_names(tmp_path, body):
    vertices, faces = frames(body, 2)
    with pytest.raises(ValueError, match="2 frames"):
        write_sequence(tmp_path, vertices, faces, ["a.ply"])
    with pytest.raises(ValueError, match="distinct"):
        write_sequence(tmp_path, vertices, faces, ["a.ply", "a.ply"])
    with pytest.raises(ValueError, match="plain file names"):
        write_sequence(tmp_path, vertices, faces, ["a.ply", "x/b.ply"])
    with pytest.raises(InputError) as e:
        write_sequence(tmp_path, vertices, faces, ["a.ply", "b.stl"])
    error(e, tmp_path / "b.stl", "cannot write .stl")
    assert list(tmp_path.iterdir()) == []


# -- the CLI wrapper --------------------------------------------------------------------------


def test_run_turns_known_errors_into_one_line(tmp_path, capsys):
    def bad_file(argv):
        read_mesh(tmp_path / argv[0])

    assert run(bad_file, ["nope.ply"], prog="sst-x") == 2
    assert capsys.readouterr().err == f"sst-x: error: {tmp_path / 'nope.ply'}: no such file\n"

    def unreadable(argv):
        open(tmp_path / "missing" / "x")

    assert run(unreadable, [], prog="sst-x") == 2
    err = capsys.readouterr().err
    assert err.startswith("sst-x: error: ") and "No such file" in err and err.count("\n") == 1


def test_run_exit_statuses(capsys):
    assert run(lambda argv: None, [], prog="p") == 0
    assert run(lambda argv: 3, [], prog="p") == 3

    def interrupted(argv):
        raise KeyboardInterrupt

    assert run(interrupted, [], prog="p") == 130
    assert capsys.readouterr().err == "p: interrupted\n"

    def unknown(argv):
        raise KeyError("unknown motion 'jog'; valid: walk, run")

    assert run(unknown, [], prog="p", catch=(KeyError,)) == 2
    assert capsys.readouterr().err == "p: error: unknown motion 'jog'; valid: walk, run\n"
    with pytest.raises(KeyError):
        run(unknown, [], prog="p")

    def usage(argv):
        raise SystemExit(2)

    with pytest.raises(SystemExit):
        run(usage, [], prog="p")
