"""Mirror images: the twin maps of anny's topologies, mirrored training triplets, and the
mirror-averaged transfer."""


import numpy as np
import pytest
import torch
from torch import nn

from sst_core.body import Identity, get_body
from sst_core.checkpoint import export_checkpoint, load_checkpoint, save_checkpoint
from sst_core.corpus import Corpus
from sst_core.frames import rotation_z
from sst_core.model import PRESETS, ModelConfig
from sst_core.residual import BaseResidual
from sst_core.symmetry import mirror, mirror_map, topology_mirror_map
from sst_core.transfer import prepare_identity, run_model

COARSE = ("notoes_collapse5pc", "notoes_collapse10pc")


@pytest.mark.parametrize("topology", COARSE)
def test_twin_map_pairs_left_with_right_and_maps_faces_to_faces(topology):
    body = get_body(topology)
    twin = topology_mirror_map(body.faces, body.n_vertices)
    assert twin is not None and twin.shape == (body.n_vertices,)
    np.testing.assert_array_equal(twin[twin], np.arange(body.n_vertices))  # an involution
    assert (twin != np.arange(body.n_vertices)).mean() > 0.8  # most vertices have a twin
    faces = {tuple(sorted(f)) for f in body.faces.tolist()}
    assert {tuple(sorted(f)) for f in twin[body.faces].tolist()} == faces
    mesh = torch.rand(2, body.n_vertices, 3)
    torch.testing.assert_close(mirror(mirror(mesh, twin), twin), mesh)


def test_an_asymmetric_mesh_has_no_twin_map():
    points = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.3, 1.0, 0.0]])
    assert mirror_map(points) is None
    assert mirror_map(None) is None
    faces = np.array([[0, 1, 2]])
    assert topology_mirror_map(faces, 3) is None  # not one of anny's topologies


def _mirrored_rotations(rotvecs: torch.Tensor, labels: list) -> torch.Tensor:
    """The pose's mirror image: left and right bones swapped, rotation vectors reflected."""
    swap = {label: label[:-2] + {".L": ".R", ".R": ".L"}[label[-2:]] for label in labels
            if label[-2:] in (".L", ".R")}  # fmt: skip
    order = [labels.index(swap.get(label, label)) for label in labels]
    # an axial vector under x -> -x: (x, y, z) -> (x, -y, -z)
    return rotvecs[:, order] * torch.tensor([1.0, -1.0, -1.0])


def test_a_mirrored_posed_body_is_the_body_in_the_mirrored_pose():
    body = get_body("notoes_collapse10pc")
    rest = body.rest_shape([Identity("reference", {})])  # a left-right symmetric build
    rotvecs, translation = body.neutral_pose(1)
    for label, rotvec in (("upperarm01.L", (0.2, 0.9, -0.4)), ("lowerleg01.R", (1.1, 0, 0)),
                          ("spine03", (0.1, 0.2, 0.3)), ("root", (0.0, 0.1, 0.6))):  # fmt: skip
        rotvecs[0, body.bone_labels.index(label)] = torch.tensor(rotvec)
    posed = body.pose(rest, rotvecs, translation)
    twin = topology_mirror_map(body.faces, body.n_vertices)
    image = body.pose(rest, _mirrored_rotations(rotvecs, body.bone_labels), translation)
    assert (
        float((posed - body.neutral_vertices([Identity("reference", {})])).norm(dim=-1).max()) > 0.2
    )
    error = (mirror(posed, twin) - image).norm(dim=-1)
    assert float(error.max()) < 2e-3  # metres; the topology's own asymmetry is 0.35 mm


def _model(seed=0) -> BaseResidual:
    torch.manual_seed(seed)
    config = {**PRESETS["tiny"].to_dict(), "normals": True}
    model = BaseResidual(ModelConfig.from_dict(config))
    nn.init.normal_(model.head.weight, std=0.2)  # non-zero heads: the network does act
    nn.init.normal_(model.placement[-1].weight, std=0.2)
    nn.init.normal_(model.anchor.weight, std=0.5)
    return model.eval()


def test_mirror_average_is_the_mean_of_both_answers_and_still_follows_moves(tiny_corpus):
    corpus = Corpus(tiny_corpus)
    t = corpus.eval_triplets("val_unseen_identity", 2)
    twin = topology_mirror_map(corpus.faces, corpus.n_vertices)
    model = _model()
    with torch.no_grad():
        plain = run_model(model, t.pose, t.identity, corpus.faces)
        image = run_model(model, mirror(t.pose, twin), mirror(t.identity, twin), corpus.faces)
        averaged = run_model(model, t.pose, t.identity, corpus.faces, mirror=True)
        turn, shift = rotation_z(torch.tensor([0.7, -2.0])), torch.tensor([0.4, -1.2, 0.3])
        moved = run_model(model, t.pose @ turn.transpose(1, 2) + shift, t.identity - 2.0,
                          corpus.faces, mirror=True)  # fmt: skip
        model.mirror_average = True  # the checkpoint's setting: the default of every caller
        by_default = run_model(model, t.pose, t.identity, corpus.faces)
    assert float((image - plain).norm(dim=-1).mean()) > 1e-3  # two answers, not one
    torch.testing.assert_close(averaged, 0.5 * (plain + mirror(image, twin)), atol=2e-5, rtol=0)
    torch.testing.assert_close(by_default, averaged)
    torch.testing.assert_close(moved, averaged @ turn.transpose(1, 2) + shift, atol=2e-4, rtol=0)


def test_mirror_average_is_ignored_on_a_topology_without_twins():
    model = _model()
    model.mirror_average = True
    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0), indexing="ij"), -1).reshape(-1, 2)
    vertices = np.c_[grid * [0.3, 0.2] + [0.05, 0], np.sin(grid[:, 0])]  # no midplane
    faces = np.array(
        [[i * 3 + j, i * 3 + j + 3, i * 3 + j + 1] for i in range(3) for j in range(2)]
    )
    identity = torch.tensor(vertices, dtype=torch.float32)[None]
    prepared = prepare_identity(model, identity, faces)
    assert prepared.mirrored is None and prepared.twin is None


def _run_checkpoint(path):
    """A training run's checkpoint of :func:`_model`, at 615 vertices."""
    model = _model()
    payload = {"method": "sst_residual", "model_config": model.config.to_dict(),
               "train_config": {}, "topology": "notoes_collapse5pc", "n_vertices": 615,
               "step": 3, "metrics": {}, "generator": model.state_dict()}  # fmt: skip
    return save_checkpoint(path, payload)


def test_export_records_the_mirror_average_and_load_sets_it(tmp_path):
    source = _run_checkpoint(tmp_path / "run.pt")
    plain = export_checkpoint(source, tmp_path / "plain.pt")
    averaged = export_checkpoint(source, tmp_path / "averaged.pt", mirror_average=True)
    assert load_checkpoint(plain).mirror_average is False
    assert load_checkpoint(averaged).mirror_average is True
    again = export_checkpoint(averaged, tmp_path / "again.pt")  # an export of an export
    assert load_checkpoint(again).mirror_average is False  # the flag is the export's choice


def _residual_checkpoint(path):
    return export_checkpoint(_run_checkpoint(path.parent / "run.pt"), path)


def _written(folder) -> np.ndarray:
    """A run's frames as written (a random network's bodies fail read_sequence's checks)."""
    import trimesh

    files = sorted(folder.iterdir())
    return np.stack([np.asarray(trimesh.load(f, process=False).vertices) for f in files])


def test_sst_transfer_mirror_flag_writes_the_mirror_average(tiny_example, tmp_path):
    from sst_core.cli.transfer import main
    from sst_core.io import read_mesh, read_sequence

    checkpoint = _residual_checkpoint(tmp_path / "model.pt")
    for name, extra in (("plain", []), ("mirror", ["--mirror"])):
        args = [str(tiny_example.identity), str(tiny_example.seq), "-o", str(tmp_path / name)]
        assert main(args + ["--checkpoint", str(checkpoint)] + extra) == 0
    identity = read_mesh(tiny_example.identity)
    seq = read_sequence(tiny_example.seq)
    with torch.no_grad():
        want = run_model(load_checkpoint(checkpoint), torch.as_tensor(seq.vertices),
                         torch.as_tensor(identity.vertices)[None].expand(len(seq.vertices), -1, -1),
                         identity.faces, mirror=True)  # fmt: skip
    plain, averaged = (_written(tmp_path / name) for name in ("plain", "mirror"))
    assert np.abs(averaged - plain).max() > 1e-4
    np.testing.assert_allclose(averaged, want.numpy(), atol=1e-5)


def test_evaluate_mirror_averages_every_network(tiny_corpus, tmp_path):
    from sst_core.evaluate import evaluate

    checkpoint = _residual_checkpoint(tmp_path / "model.pt")
    splits = ["val_unseen_identity"]
    reports = [evaluate(tiny_corpus, {"m": checkpoint}, splits=splits, progress=False, mirror=m)
               for m in (False, True)]  # fmt: skip
    plain, averaged = (r.methods["m"]["val_unseen_identity"]["rmse_m"] for r in reports)
    copy = reports[1].methods["copy_input"]["val_unseen_identity"]["rmse_m"]
    assert plain != averaged
    assert copy == reports[0].methods["copy_input"]["val_unseen_identity"]["rmse_m"]


def test_sst_view_mirror_flag_caches_the_mirror_average_apart(tiny_example, tmp_path):
    from sst_viewer.cli import main

    checkpoint = _residual_checkpoint(tmp_path / "model.pt")
    cache = tmp_path / "cache"
    base = [str(tiny_example.identity), str(tiny_example.seq), "--checkpoint", str(checkpoint),
            "--cache-dir", str(cache), "--size", "384x128", "--offscreen",
            "--frames", "0"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "plain.png")]) == 0
    assert main([*base, "--out", str(tmp_path / "mirror.png"), "--mirror"]) == 0
    folders = sorted(cache.glob("transfer-*"))
    assert len(folders) == 2  # one cache per output: plain and mirror-averaged
    name = sorted(f.name for f in folders[0].glob("*.npy"))[0]  # a frame, keyed by its pose
    a, b = (np.load(folder / name) for folder in folders)
    assert np.abs(a - b).max() > 1e-4
    with pytest.raises(SystemExit) as e:  # the explorer's live preview is plain
        main(["--explore", "--mirror"])
    assert e.value.code == 2
