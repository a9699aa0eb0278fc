"""anny registered to a foreign template (sst_core.register) and its surface helpers.

The barycentric helpers are checked against deliberately naive loops; the registration
against an anny body given on another meshing (anny's 1,229-vertex topology), where the
true 12,272-vertex surface is known.
"""

import importlib

import numpy as np
import pytest
import torch

from sst_core import register as reg
from sst_core import register_fit
from sst_core.errors import InputError
from sst_core.surface import closest_on_triangles, interpolate, local_frames, project_to_surface

# -- naive references --------------------------------------------------------------------------


def naive_closest(p, a, b, c):
    """Closest point of one triangle: the plane's foot if inside, else the best edge point."""
    n = np.cross(b - a, c - a)
    foot = p - np.dot(p - a, n) / np.dot(n, n) * n
    # barycentric weights of the foot by areas
    area = np.dot(np.cross(b - a, c - a), n)
    w = [
        np.dot(np.cross(c - b, foot - b), n) / area,
        np.dot(np.cross(a - c, foot - c), n) / area,
        np.dot(np.cross(b - a, foot - a), n) / area,
    ]
    if min(w) >= 0:
        return foot, np.array(w)
    best = None
    for i, j, x, y in ((0, 1, a, b), (1, 2, b, c), (0, 2, a, c)):
        t = min(max(np.dot(p - x, y - x) / np.dot(y - x, y - x), 0.0), 1.0)
        q = x + t * (y - x)
        if best is None or np.linalg.norm(p - q) < np.linalg.norm(p - best[0]):
            bary = np.zeros(3)
            bary[i], bary[j] = 1 - t, t
            best = (q, bary)
    return best


def naive_project(points, vertices, faces):
    out = []
    for p in points:
        best = None
        for fi, f in enumerate(faces):
            q, _ = naive_closest(p, *vertices[f])
            d = np.linalg.norm(p - q)
            if best is None or d < best[1]:
                best = (fi, d)
        out.append(best)
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def sphere(n_lat=8, n_lon=10, radius=1.0):
    """A closed UV sphere, ``(V, 3)`` and ``(F, 3)``."""
    verts = [[0, 0, radius]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append(
                [
                    radius * np.sin(th) * np.cos(ph),
                    radius * np.sin(th) * np.sin(ph),
                    radius * np.cos(th),
                ]
            )
    verts.append([0, 0, -radius])
    faces = []
    for j in range(n_lon):
        faces.append([0, 1 + j, 1 + (j + 1) % n_lon])
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + (j + 1) % n_lon
            faces += [[a, a + n_lon, b], [b, a + n_lon, b + n_lon]]
    last = len(verts) - 1
    for j in range(n_lon):
        a, b = last - n_lon + j, last - n_lon + (j + 1) % n_lon
        faces.append([a, last, b])
    return np.array(verts, float), np.array(faces)


# -- surface helpers ---------------------------------------------------------------------------


def test_closest_on_triangles_matches_naive_loop():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(300, 3, 3))
    p = rng.normal(size=(300, 3)) * 2
    point, bary = closest_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])  # (N, 3) each
    for i in range(len(p)):
        q, w = naive_closest(p[i], *tri[i])
        np.testing.assert_allclose(point[i], q, atol=1e-9)
        np.testing.assert_allclose(bary[i], w, atol=1e-7)
    assert np.allclose(bary.sum(1), 1) and bary.min() >= 0


def test_closest_on_degenerate_triangle_is_on_an_edge():
    a, b, c = np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([2.0, 0, 0])
    point, bary = closest_on_triangles(np.array([1.5, 1.0, 0]), a, b, c)
    np.testing.assert_allclose(point, [1.5, 0, 0], atol=1e-12)
    assert np.isclose(bary.sum(), 1)


def test_project_to_surface_matches_brute_force():
    rng = np.random.default_rng(1)
    vertices, faces = sphere()
    vertices = vertices * rng.uniform(0.5, 1.5, size=(1, 3))  # an ellipsoid
    # a few big faces among small ones: the exactness check of the size groups matters
    vertices = np.concatenate([vertices, [[3, 0, 0], [3, 3, 0], [3, 0, 3]]])
    faces = np.concatenate([faces, [[len(vertices) - 3, len(vertices) - 2, len(vertices) - 1]]])
    points = rng.normal(size=(60, 3)) * 1.5
    hit = project_to_surface(points, vertices, faces)
    _, distance = naive_project(points, vertices, faces)
    np.testing.assert_allclose(hit.distance, distance, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(hit.point - points, axis=1), distance, atol=1e-9)
    np.testing.assert_allclose(
        interpolate(vertices, faces, hit.face, hit.bary), hit.point, atol=1e-9
    )
    # ties (points nearest a shared edge or corner) may pick another face: as near, though
    chosen = [
        np.linalg.norm(p - naive_closest(p, *vertices[faces[f]])[0])
        for p, f in zip(points, hit.face)
    ]
    np.testing.assert_allclose(chosen, distance, atol=1e-9)


def test_project_with_normals_matches_brute_force():
    rng = np.random.default_rng(4)
    vertices, faces = sphere()
    points = rng.normal(size=(60, 3)) * 0.6  # inside and outside
    normals = rng.normal(size=(60, 3))
    tri = vertices[faces]
    face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    hit = project_to_surface(points, vertices, faces, normals=normals, slack=0.3)
    for p, n, d in zip(points, normals, hit.distance):
        plain = min(np.linalg.norm(p - naive_closest(p, *vertices[f])[0]) for f in faces)
        facing = [
            np.linalg.norm(p - naive_closest(p, *vertices[f])[0])
            for f, fn in zip(faces, face_normals)
            if fn @ n > 0
        ]
        best = min(facing) if facing and min(facing) <= plain + 0.3 else plain
        assert d == pytest.approx(best, abs=1e-9)


def test_touching_sheets_go_to_their_own_side():
    # two squares 1 mm apart facing away from each other, as two thighs that touch
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    vertices = np.concatenate([square, square + [0, 0, 0.001]])
    faces = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]])  # lower faces -z, upper +z
    point = np.array([[0.5, 0.5, 0.0002]])  # nearer the lower sheet
    assert project_to_surface(point, vertices, faces).face[0] in (0, 1)
    up = project_to_surface(point, vertices, faces, normals=np.array([[0, 0, 1.0]]))
    assert up.face[0] in (2, 3) and up.distance[0] == pytest.approx(0.0008)
    # a side that is too far (past the slack) does not pull it away
    far = project_to_surface(point, vertices, faces, normals=np.array([[0, 0, 1.0]]), slack=1e-4)
    assert far.face[0] in (0, 1)


def test_project_to_surface_empty_input():
    vertices, faces = sphere(4, 6)
    hit = project_to_surface(np.zeros((0, 3)), vertices, faces)
    assert hit.face.shape == (0,) and hit.bary.shape == (0, 3)


def test_interpolate_matches_loop():
    rng = np.random.default_rng(2)
    values = rng.normal(size=(4, 10, 3)).astype(np.float32)  # (T, V, 3)
    faces = rng.integers(0, 10, size=(7, 3))
    face = rng.integers(0, 7, size=5)
    bary = rng.dirichlet([1, 1, 1], size=5)
    out = interpolate(values, faces, face, bary)
    assert out.shape == (4, 5, 3) and out.dtype == np.float32
    for t in range(4):
        for n in range(5):
            expected = sum(bary[n, k] * values[t, faces[face[n], k]] for k in range(3))
            np.testing.assert_allclose(out[t, n], expected, rtol=1e-5, atol=1e-6)


def test_local_frames_are_orthonormal_and_turn_with_the_mesh():
    rng = np.random.default_rng(3)
    vertices, faces = sphere()
    face = rng.integers(0, len(faces), size=40)
    bary = rng.dirichlet([1, 1, 1], size=40)
    frames = local_frames(vertices, faces, face, bary)  # (N, 3, 3)
    eye = np.einsum("nji,njk->nik", frames, frames)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(frames), 1, atol=1e-9)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    turned = local_frames(vertices @ q.T + 1.0, faces, face, bary)
    np.testing.assert_allclose(turned, q @ frames, atol=1e-9)
    # the normals point out of the sphere
    points = interpolate(vertices, faces, face, bary)
    assert (np.einsum("nd,nd->n", frames[:, :, 2], points) > 0).all()


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda v, f: (v[:, :2], f), "must be (V, 3)"),
        (lambda v, f: (v[:50], f[(f < 50).all(1)]), "100 or more"),
        (lambda v, f: (np.where(np.arange(len(v))[:, None] == 3, np.nan, v), f), "not all finite"),
        (lambda v, f: (v, np.where(f == 0, len(v), f)), "index outside"),
        (lambda v, f: (v, f.astype(float)), "integers"),
        (lambda v, f: (v * 100, f), "expected a standing body in metres"),
        (lambda v, f: (v[:, [0, 2, 1]], f), "Z up"),
    ],
)
def test_bad_mesh_gets_a_clear_error(change, message):
    vertices, faces = sphere(12, 16)  # 100 or more vertices
    body = vertices * [0.25, 0.15, 0.85] + [0, 0, 0.85]  # a 1.7 m standing "body"
    reg.check_mesh(body, faces)
    v, f = change(body, faces)
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        reg.register_template(v, f)


# -- registration ------------------------------------------------------------------------------

PHENOTYPE = {"gender": 0.2, "weight": 0.7, "height": 0.6, "muscle": 0.4}


@pytest.fixture(scope="module")
def coarse_registration():
    """anny registered to a body of its 1,229-vertex topology (about 30 s on 2 cores)."""
    from sst_core.body import Identity, get_body

    ident = Identity("coarse", PHENOTYPE)
    coarse = get_body("notoes_collapse10pc")
    vertices = coarse.neutral_vertices([ident])[0].numpy()
    truth = get_body("notoes").neutral_vertices([ident])[0].numpy()
    mapping = reg.register_template(vertices, coarse.faces)
    return mapping, vertices, coarse.faces, truth


@pytest.mark.slow
def test_registration_recovers_the_notoes_surface(coarse_registration):
    from sst_core.body import get_body

    mapping, vertices, faces, truth = coarse_registration
    resampled = mapping.to_anny(vertices, faces)  # (A, 3)
    assert resampled.shape == (12272, 3)
    # the coarse mesh is itself a few mm off the fine surface; anny's resampling lies on it
    off_surface = project_to_surface(resampled, truth, get_body("notoes").faces).distance
    assert off_surface.mean() < 0.003
    # and each resampled vertex is near its own true place, not only on the surface
    per_vertex = np.linalg.norm(resampled - truth, axis=1)
    assert np.median(per_vertex) < 0.005 and per_vertex.mean() < 0.01
    assert (
        mapping.stats["anny_to_foreign_mean_mm"] < 2
        and mapping.stats["foreign_to_anny_mean_mm"] < 3
    )


@pytest.mark.slow
def test_round_trip_on_the_registration_mesh(coarse_registration):
    mapping, vertices, faces, _ = coarse_registration
    back = mapping.from_anny(mapping.to_anny(vertices, faces))
    assert back.shape == vertices.shape
    assert np.abs(back - vertices).max() < 1e-4
    frames = np.stack([vertices, vertices + [0.1, 0, 0]])  # (T, V, 3)
    assert mapping.to_anny(frames, faces).shape == (2, 12272, 3)


@pytest.mark.slow
def test_from_anny_follows_a_rigid_motion(coarse_registration):
    mapping, vertices, faces, _ = coarse_registration
    angle = 0.7
    q = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = mapping.to_anny(vertices, faces) @ q.T + [0.3, -1.0, 0.2]
    np.testing.assert_allclose(
        mapping.from_anny(moved), vertices @ q.T + [0.3, -1.0, 0.2], atol=1e-4
    )


@pytest.mark.slow
def test_vertex_weights_make_the_template_s_means_anny_s(coarse_registration):
    """Weighted, the coarse mesh's centroid is that of anny's 12,272 vertices of the body."""
    mapping, vertices, faces, truth = coarse_registration
    w = mapping.vertex_weights(vertices, faces)
    assert w.shape == (len(vertices),) and (w > 0).all() and w.mean() == pytest.approx(1.0)
    weighted = (w[:, None] * vertices).sum(0) / w.sum()
    plain = vertices.mean(0)
    assert np.linalg.norm(weighted - truth.mean(0)) < 0.5 * np.linalg.norm(plain - truth.mean(0))


@pytest.mark.slow
def test_a_posed_mesh_of_the_template_is_de_posed_through_the_map(coarse_registration):
    """anny fitted to a posed mesh resampled onto its topology, its neutral mesh mapped back,
    is close to the template's own neutral mesh; a fit that misses is not used."""
    from sst_core.body import Identity, get_body
    from sst_core.foreign import through_map
    from sst_core.frames import identity_frame
    from sst_core.motions.library import get_motion, motion_names

    mapping, vertices, faces, _ = coarse_registration
    body = get_body("notoes_collapse10pc")
    clip = get_motion(motion_names("heldout")[0])
    frame = clip.n_frames // 2
    posed = body.pose(body.rest_shape([Identity("coarse", PHENOTYPE)]),
                      torch.tensor(clip.rotvecs[frame : frame + 1]),
                      torch.tensor(clip.translation[frame : frame + 1]))[0].numpy()  # fmt: skip

    def canonical_rmse(a, b):
        a, b = torch.as_tensor(a).double()[None], torch.as_tensor(b).double()[None]
        a, b = identity_frame(a).to_canonical(a), identity_frame(b).to_canonical(b)
        return float((a - b).pow(2).sum(-1).mean().sqrt())

    neutral = through_map(mapping, posed[None], faces)
    assert neutral.shape == (1, *vertices.shape)
    assert canonical_rmse(neutral[0], vertices) < 0.25 * canonical_rmse(posed, vertices)
    noisy = posed + np.random.default_rng(0).normal(0.0, 0.04, posed.shape)  # 4 cm of noise
    assert through_map(mapping, noisy[None].astype(np.float32), faces) is None  # not used


@pytest.mark.slow
def test_an_identity_de_posed_through_the_map_only_with_its_moving_body(coarse_registration):
    """A moving body whose fit misses gives no neutral mesh; the base then reads the
    identity's rotations, from the identity as given, not as mapped, and per bone."""
    import dataclasses

    from sst_core.body import Identity, get_body
    from sst_core.model import PRESETS, ModelConfig
    from sst_core.motions.library import get_motion, motion_names
    from sst_core.residual import BaseResidual
    from sst_core.transfer import deform_world, prepare_identity, prepare_source

    mapping, vertices, faces, _ = coarse_registration
    faces = np.ascontiguousarray(np.asarray(faces)[:, [1, 2, 0]])  # the same triangles, and
    mapping = dataclasses.replace(  # a template that is not anny's: no reference body
        mapping, digest=reg.template_digest(faces, len(vertices)),
        to_bary=np.ascontiguousarray(mapping.to_bary[:, [1, 2, 0]]),
    )  # fmt: skip
    torch.manual_seed(0)
    config = ModelConfig.from_dict(
        {**PRESETS["tiny"].to_dict(), "normals": True, "base_rotations": "fitted"}
    )
    model = BaseResidual(config).eval()
    body = get_body("notoes_collapse10pc")  # the identity in a pose anny fits through the map
    clip = get_motion(motion_names("heldout")[0])
    frame = clip.n_frames // 2
    identity = body.pose(body.rest_shape([Identity("coarse", PHENOTYPE)]),
                         torch.tensor(clip.rotvecs[frame : frame + 1]),
                         torch.tensor(clip.translation[frame : frame + 1]))  # fmt: skip
    noisy = vertices + np.random.default_rng(1).normal(0.0, 0.04, vertices.shape)
    frames = torch.as_tensor(noisy.astype(np.float32))[None]
    with torch.no_grad():
        prepared = prepare_identity(model, identity, faces, fit=True, template=mapping)
        assert prepared.deposed and prepared.as_given is not None
        source = prepare_source(model, frames, prepared, fit=True)
        assert source.rest is None  # no anny fits the noisy body
        got = deform_world(model, frames, prepared, source)
        plain = prepare_identity(model, identity, faces, fit=False, template=mapping)
        assert not plain.deposed
        torch.testing.assert_close(got, deform_world(model, frames, plain, source))
        # its rotations are fitted per bone of anny's carried onto the template
        per_ring = deform_world(model, frames, dataclasses.replace(plain, template=None), source)
        assert (got - per_ring).norm(dim=-1).max() > 0.005


@pytest.mark.slow
def test_template_bones_are_anny_s_skinning_carried_through_the_map(coarse_registration):
    """Registered to a coarse topology of anny's, the carried weights are that topology's own."""
    from sst_core.body import get_body
    from sst_core.foreign import template_bones

    mapping, vertices, faces, _ = coarse_registration
    bones = template_bones(mapping)  # (V, J)
    coarse = get_body("notoes_collapse10pc")
    index, weight = coarse.model.vertex_bone_indices.long(), coarse.model.vertex_bone_weights
    truth = torch.zeros(len(vertices), coarse.n_bones, dtype=torch.float64)
    truth = truth.scatter_add_(1, index, weight.double()).numpy()
    assert bones.shape == truth.shape and (bones >= 0).all()
    np.testing.assert_allclose(bones.sum(axis=1), 1.0)
    assert (bones.argmax(axis=1) == truth.argmax(axis=1)).mean() > 0.9
    assert np.abs(bones - truth).sum(axis=1).mean() < 0.1  # of 2 at most


@pytest.mark.slow
def test_save_load_and_cache(coarse_registration, tmp_path, monkeypatch):
    mapping, vertices, faces, _ = coarse_registration
    path = mapping.save(tmp_path / "map.npz")
    loaded = reg.TemplateMap.load(path)
    np.testing.assert_array_equal(loaded.to_face, mapping.to_face)
    np.testing.assert_allclose(
        loaded.from_anny(loaded.to_anny(vertices, faces)), vertices, atol=1e-4
    )
    assert loaded.phenotype == pytest.approx(mapping.phenotype)
    assert loaded.stats == pytest.approx(mapping.stats)
    # the cache is keyed by the template; a cached map is read, not registered again
    monkeypatch.setenv("SST_CACHE", str(tmp_path / "cache"))
    target = reg.cache_folder() / f"{reg.template_digest(faces, len(vertices))}.npz"
    mapping.save(target)

    def refuse(*args, **kwargs):
        raise AssertionError("registered again despite the cache")

    monkeypatch.setattr(reg, "register_template", refuse)
    cached = reg.template_map(vertices + 0.01, faces)  # another mesh of the same template
    np.testing.assert_array_equal(cached.from_face, mapping.from_face)
    with pytest.raises(ValueError, match="not the template"):
        cached.to_anny(vertices, faces[:, [0, 2, 1]])
    (tmp_path / "bad.npz").write_bytes(b"not a map")
    with pytest.raises(InputError, match="bad.npz: cannot be read"):
        reg.TemplateMap.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="not a template map"):
        reg.TemplateMap.load(tmp_path / "other.npz")


def test_a_registration_that_missed_is_refused():
    good = {"anny_to_foreign_mean_mm": 2.9, "foreign_to_anny_mean_mm": 1.6}
    reg.check_registration(good)
    with pytest.raises(InputError, match="did not register.*89 mm.*A or T pose"):
        reg.check_registration({**good, "foreign_to_anny_mean_mm": 88.6})


def test_digest_depends_on_faces_and_count():
    _, faces = sphere(4, 6)
    assert reg.template_digest(faces, 20) == reg.template_digest(faces.astype(np.int32), 20)
    assert reg.template_digest(faces, 20) != reg.template_digest(faces, 21)
    assert reg.template_digest(faces, 20) != reg.template_digest(faces[::-1], 20)


def test_heading_follows_the_feet():
    from sst_core.body import Identity, get_body

    body = get_body("notoes_collapse10pc").neutral_vertices([Identity("a", {})])[0].numpy()

    def turn(vertices):
        (angle,) = register_fit.heading_candidates(vertices.astype(float))
        return (np.degrees(angle) + 180) % 360 - 180  # in [-180, 180)

    assert turn(body) == pytest.approx(0, abs=3)
    assert abs(turn(body * [-1, -1, 1])) == pytest.approx(180, abs=3)  # facing +Y


@pytest.mark.slow
def test_transfer_via_anny_runs_on_anny_and_maps_back(coarse_registration, monkeypatch):
    """``via_anny``: the meshes resampled onto anny, transferred there, mapped back."""
    from sst_core.model import PRESETS, ModelConfig
    from sst_core.residual import BaseResidual

    api = importlib.import_module("sst_core.transfer")  # the module, not its function
    mapping, vertices, faces, _ = coarse_registration
    monkeypatch.setattr(importlib.import_module("sst_core.foreign"), "template_map",
                        lambda v, f: mapping)  # the fixture's map  # fmt: skip
    torch.manual_seed(0)
    config = ModelConfig.from_dict({**PRESETS["tiny"].to_dict(), "normals": True})
    model = BaseResidual(config).eval()
    frames = np.stack([vertices, vertices + np.array([0.2, 0.0, 0.0], np.float32)])
    got = api.transfer(model, vertices, frames, faces=faces, via_anny=True, fit=False)
    anny = api.transfer(model, mapping.to_anny(vertices, faces), mapping.to_anny(frames, faces),
                        faces=mapping.anny_faces, fit=False)  # fmt: skip
    assert got.shape == frames.shape
    np.testing.assert_allclose(got, mapping.from_anny(anny), atol=1e-6)
    np.testing.assert_allclose(got[1], got[0] + np.array([0.2, 0.0, 0.0]), atol=1e-4)
