"""The inference API: style caching, batching, streaming, checkpoint loading and errors."""

import numpy as np
import pytest
import torch

from sst_core.checkpoint import export_checkpoint, load_checkpoint
from sst_core.corpus import Corpus
from sst_core.errors import InputError
from sst_core.model import Generator
from sst_core.transfer import run_model, transfer, transfer_stream

# float32 kernels round differently by batch size (up to ~20 um seen here; float64 agrees
# exactly, see test_model): 0.1 mm is far below the model's accuracy
ATOL = 1e-4


@pytest.fixture(scope="module")
def meshes(tiny_corpus):
    """``(identity (V, 3), frames (T, V, 3))`` numpy float32 from the tiny corpus."""
    t = Corpus(tiny_corpus).eval_triplets("val_unseen_identity")
    return t.identity[0].numpy(), t.pose[:7].numpy()


def test_load_checkpoint_rebuilds_the_saved_model(tiny_checkpoint):
    model = load_checkpoint(tiny_checkpoint)
    assert isinstance(model, Generator) and not model.training
    info = model.checkpoint
    assert (info.topology, info.n_vertices, info.step) == ("notoes_collapse5pc", 615, 7)
    assert info.metrics["val_unseen_identity"]["rmse_m"] == 0.1 and len(info.sha256) == 64
    assert model.head.weight.abs().max() > 0
    assert all(p.dtype == torch.float32 for p in model.parameters())


def test_style_caching_transfer_equals_the_plain_forward(tiny_checkpoint, meshes):
    model = load_checkpoint(tiny_checkpoint)
    identity, frames = meshes
    out = transfer(model, identity, frames, batch_size=3)
    with torch.no_grad():
        plain = run_model(
            model,
            torch.from_numpy(frames),
            torch.from_numpy(identity)[None].expand(len(frames), -1, -1),
        )
    np.testing.assert_allclose(out, plain.numpy(), atol=ATOL, rtol=0)
    assert np.abs(out - frames).max() > 1e-3  # the model does move the vertices


@pytest.mark.parametrize("batch_size", [2, 4, 16])
def test_transfer_in_batches_equals_frame_by_frame(tiny_checkpoint, meshes, batch_size):
    model = load_checkpoint(tiny_checkpoint)
    identity, frames = meshes
    one = np.stack([transfer(model, identity, f) for f in frames])
    batched = transfer(model, identity, frames, batch_size=batch_size)
    assert batched.shape == frames.shape and batched.dtype == np.float32
    np.testing.assert_allclose(batched, one, atol=ATOL, rtol=0)


def test_transfer_stream_reads_frames_lazily_and_in_order(tiny_checkpoint, meshes):
    model = load_checkpoint(tiny_checkpoint)
    identity, frames = meshes
    read = []

    def lazy():
        for i, f in enumerate(frames):
            read.append(i)
            yield f

    stream = transfer_stream(model, identity, lazy(), batch_size=3)
    first = next(stream)
    assert read == [0, 1, 2]  # one batch read, no more
    rest = list(stream)
    np.testing.assert_allclose(
        np.stack([first, *rest]), transfer(model, identity, frames), atol=ATOL, rtol=0
    )


def test_single_frame_in_single_frame_out_and_progress(tiny_checkpoint, meshes):
    model = load_checkpoint(tiny_checkpoint)
    identity, frames = meshes
    assert transfer(model, identity, frames[0]).shape == (615, 3)
    done = []
    transfer(model, identity, frames, batch_size=4, progress=done.append)
    assert done == list(range(1, len(frames) + 1))


def test_any_vertex_count_in_correspondence_and_bad_arguments(tiny_checkpoint, meshes):
    model = load_checkpoint(tiny_checkpoint)
    identity, frames = meshes
    # the checkpoint's 615-vertex topology is information, not a gate: per-vertex layers
    # run on any mesh whose identity and frames are in correspondence
    assert transfer(model, identity[:600], frames[:, :600]).shape == (len(frames), 600, 3)
    with pytest.raises(ValueError, match="vertices"):
        transfer(model, identity, frames[:, :600])
    with pytest.raises(ValueError, match="batch_size"):
        transfer(model, identity, frames, batch_size=0)
    with pytest.raises(ValueError, match=r"\(T, V, 3\)"):
        transfer(model, identity, frames[..., :2])


def test_export_keeps_the_outputs_exactly(tiny_checkpoint, meshes, tmp_path):
    exported = export_checkpoint(tiny_checkpoint, tmp_path / "exported.pt")
    identity, frames = meshes
    full = transfer(load_checkpoint(tiny_checkpoint), identity, frames)
    np.testing.assert_array_equal(transfer(load_checkpoint(exported), identity, frames), full)


def test_export_halves_the_weights_and_keeps_the_outputs(tiny_checkpoint, meshes, tmp_path):
    exported = export_checkpoint(tiny_checkpoint, tmp_path / "small.pt", half=True)
    assert exported.stat().st_size < tiny_checkpoint.stat().st_size
    identity, frames = meshes
    full = transfer(load_checkpoint(tiny_checkpoint), identity, frames)
    half = transfer(load_checkpoint(exported), identity, frames)
    error = np.linalg.norm(half - full, axis=-1)  # (T, V) metres
    # fp16 weights moved this random tiny model's vertices by up to ~7 mm, median ~0.9 mm
    assert error.max() < 2e-2 and np.median(error) < 2e-3, (error.max(), np.median(error))


def test_export_averages_the_weights_of_several_states(tiny_checkpoint, tmp_path):
    from sst_core.checkpoint import read_checkpoint, save_checkpoint

    data = read_checkpoint(tiny_checkpoint)
    shifted = dict(data, step=9, generator={k: v + 1.0 for k, v in data["generator"].items()})
    other = save_checkpoint(tmp_path / "later.pt", shifted)
    out = read_checkpoint(export_checkpoint(tiny_checkpoint, tmp_path / "mean.pt", average=[other]))
    assert out["averaged_steps"] == [7, 9] and out["step"] == 7
    for k, v in data["generator"].items():
        torch.testing.assert_close(out["generator"][k], v + 0.5)
    # another model cannot be averaged in, and nothing is written
    wider = dict(data, model_config=dict(data["model_config"], encoder=[8, 8, 8]))
    bad = save_checkpoint(tmp_path / "wider.pt", wider)
    with pytest.raises(InputError, match="not the same model"):
        export_checkpoint(tiny_checkpoint, tmp_path / "none.pt", average=[bad])
    assert not (tmp_path / "none.pt").exists()
    # the command line: sst-train --out RUN --export PATH --average CKPT
    from sst_core.cli.train import main

    save_checkpoint(tmp_path / "run" / "last.pt", data)
    argv = ["--out", str(tmp_path / "run"), "--export", str(tmp_path / "cli.pt")]
    assert main([*argv, "--average", str(other)]) == 0
    assert read_checkpoint(tmp_path / "cli.pt")["averaged_steps"] == [7, 9]


@pytest.mark.parametrize(
    "content",
    [b"", b"not a checkpoint at all", b"PK\x03\x04broken zip"],
    ids=["empty", "text", "broken-zip"],
)
def test_load_checkpoint_on_a_bad_file_raises_input_error(tmp_path, content):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(InputError, match="bad.pt") as info:
        load_checkpoint(path)
    assert info.value.path == path
    assert "\n" not in str(info.value)


def test_load_checkpoint_on_a_foreign_torch_file_raises_input_error(tmp_path):
    path = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, path)
    with pytest.raises(InputError, match="not an sst checkpoint"):
        load_checkpoint(path)
    torch.save([1, 2, 3], path)
    with pytest.raises(InputError, match="not an sst checkpoint"):
        load_checkpoint(path)


def test_load_checkpoint_on_a_missing_file_raises_input_error(tmp_path):
    with pytest.raises(InputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "nowhere.pt")
    with pytest.raises(InputError):
        load_checkpoint(tmp_path)  # a folder is not a checkpoint file


def test_foreign_template_registers_only_a_template_that_is_not_anny_s(
    tiny_corpus, meshes, monkeypatch, capsys
):
    """anny's own topology counts every vertex once, with no registration; another template
    is registered once (a cached map) and a refusal is one line, the vertices then once."""
    import importlib

    api = importlib.import_module("sst_core.foreign")
    faces = Corpus(tiny_corpus).faces
    identity, _ = meshes

    def refuse(vertices, faces):
        raise InputError(None, "anny did not register to this mesh (a test)")

    monkeypatch.setattr(api, "template_map", refuse)
    assert api.foreign_template(identity, faces) is None  # anny's notoes_collapse5pc
    assert capsys.readouterr().err == ""
    other = np.ascontiguousarray(np.asarray(faces)[:, [0, 2, 1]])  # another template
    monkeypatch.setenv("SST_CACHE", str(tiny_corpus / "no_cache_here"))
    assert api.foreign_template(identity, other) is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "registering anny" in err[0] and "did not register" in err[1]


def test_weighted_frames_with_equal_weights_are_the_plain_ones(meshes):
    from sst_core.frames import identity_frame, pose_frame

    identity, frames = meshes
    ident, pose = torch.as_tensor(identity)[None].double(), torch.as_tensor(frames).double()
    ones = torch.full((identity.shape[0],), 3.0, dtype=torch.float64)
    plain, weighted = identity_frame(ident), identity_frame(ident, ones)
    torch.testing.assert_close(weighted.rotation, plain.rotation)
    torch.testing.assert_close(weighted.centre, plain.centre)
    canonical = plain.to_canonical(ident)
    a, b = pose_frame(pose, canonical), pose_frame(pose, canonical, ones)
    torch.testing.assert_close(b.rotation, a.rotation)
    torch.testing.assert_close(b.centre, a.centre)
    # uneven weights: the weighted centroid, and the weighted least-squares turn about Z
    w = torch.as_tensor(np.random.default_rng(0).uniform(0.1, 3.0, identity.shape[0]))
    weighted = identity_frame(ident, w)
    expect = (identity * w.numpy()[:, None]).sum(0) / w.numpy().sum()
    np.testing.assert_allclose(weighted.centre[0, 0].numpy(), expect, atol=1e-9)
    assert not torch.allclose(weighted.centre, plain.centre)
    frame = pose_frame(pose, canonical, w)
    p = (pose - frame.centre)[..., :2].numpy()
    q = canonical[..., :2].numpy()
    cross = ((p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]) * w.numpy()).sum(1)
    dot = ((p * q).sum(-1) * w.numpy()).sum(1)
    angle = np.arctan2(cross, dot)
    np.testing.assert_allclose(frame.rotation[:, 0, 0].numpy(), np.cos(angle), atol=1e-9)
    np.testing.assert_allclose(frame.rotation[:, 1, 0].numpy(), np.sin(angle), atol=1e-9)
