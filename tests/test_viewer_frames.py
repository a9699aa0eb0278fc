"""Frames as they are needed: lazy arrays, the per-frame disk cache, the worker thread,
methods from checkpoints and folders, and off-screen work computing only what it draws."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sst_core.errors import InputError
from sst_viewer import app
from sst_viewer.frames.cache import FrameCache, default_cache_dir
from sst_viewer.frames.compute import HIST_BINS, histograms
from sst_viewer.frames.lazy import LazyFrames
from sst_viewer.frames.worker import Filler
from sst_viewer.heatmap import default_clim, percentile_of_histogram, readable_top
from sst_viewer.methods import MethodSpec

SIZE = ["--size", "480x200"]


def test_lazy_frames_compute_once_and_only_what_is_asked():
    calls = []
    lazy = LazyFrames(5, lambda f: calls.append(list(f)) or np.array(f)[:, None] * 2.0)
    lazy.ensure([3, 1, 3])
    assert calls == [[1, 3]] and lazy.n_ready == 2
    assert lazy.get(3)[0] == 6.0 and calls == [[1, 3]]
    np.testing.assert_array_equal(lazy.take([1, 4])[:, 0], [2.0, 8.0])
    assert calls == [[1, 3], [4]]
    with pytest.raises(IndexError):
        lazy.ensure([5])


def test_histogram_percentile_matches_numpy():
    rng = np.random.default_rng(0)
    values = rng.gamma(2.0, 12.0, size=(6, 500)).astype(np.float32)  # (T, V) mm
    hist = histograms(LazyFrames.from_array(values)).take(list(range(6)))
    assert hist.shape == (6, HIST_BINS) and hist.sum() == values.size
    for q in (50, 95, 99):
        got = percentile_of_histogram(hist.sum(0), q)
        assert np.percentile(values, q) <= got <= np.percentile(values, q) + 1.0 + 1e-3
    clim = default_clim([hist[:3], hist[3:]])
    assert clim == readable_top(percentile_of_histogram(hist.sum(0), 95))
    assert clim % 5 == 0


def test_readable_top():
    assert [readable_top(v) for v in (0.0, 3.0, 24.0, 25.0, 99.0, 101.0, 480.0)] == [
        5.0, 5.0, 25.0, 25.0, 100.0, 150.0, 500.0]


def test_cache_is_per_frame_atomic_and_keyed_by_model(tmp_path):
    identity, faces = np.zeros((4, 3), np.float32), np.array([[0, 1, 2]])
    a = FrameCache(tmp_path, identity, faces, "model-a")
    pose = np.arange(12, dtype=np.float32).reshape(4, 3)
    assert a.load(pose) is None
    a.save(pose, pose + 1)
    np.testing.assert_array_equal(a.load(pose), pose + 1)
    assert FrameCache(tmp_path, identity, faces, "model-b").load(pose) is None
    assert [p.name for p in a.folder.iterdir()] == [a.path(pose).name]  # no temporary left
    a.path(pose).write_bytes(b"damaged")
    assert a.load(pose) is None


def test_cache_is_keyed_by_the_code_that_makes_the_outputs(monkeypatch, tmp_path, request):
    # a fit changed in sst_core (same checkpoint) must not show the old fit's outputs
    import shutil

    import sst_core
    from sst_viewer.frames import cache

    request.addfinalizer(cache.code_digest.cache_clear)  # no copy's digest left behind
    package = tmp_path / "pkg" / "sst_core"
    shutil.copytree(Path(sst_core.__file__).parent, package,
                    ignore=shutil.ignore_patterns("assets", "__pycache__"))  # fmt: skip
    monkeypatch.setattr(sst_core, "__file__", str(package / "__init__.py"))
    identity, faces = np.zeros((4, 3), np.float32), np.array([[0, 1, 2]])
    cache.code_digest.cache_clear()
    before = FrameCache(tmp_path, identity, faces, "model-a").folder
    assert FrameCache(tmp_path, identity, faces, "model-a").folder == before  # stable
    fitting = package / "fitting.py"
    source = fitting.read_text()
    assert "ROBUST_SCALE_M = 0.01" in source
    fitting.write_text(source.replace("ROBUST_SCALE_M = 0.01", "ROBUST_SCALE_M = 0.02"))
    cache.code_digest.cache_clear()
    assert FrameCache(tmp_path, identity, faces, "model-a").folder != before


def test_default_cache_dir_shares_the_demo_root(monkeypatch, tmp_path):
    from sst_core.demo import demo_cache_dir

    monkeypatch.setenv("SST_CACHE", str(tmp_path))
    assert default_cache_dir() == tmp_path / "viewer"
    assert default_cache_dir().parent == demo_cache_dir().parent


def test_filler_computes_everything_wanted_frame_first_and_stops():
    order, gate = [], threading.Event()

    def compute(frames):
        gate.wait(5)
        order.append(list(frames))
        return np.array(frames, float)[:, None]

    lazy = LazyFrames(20, compute)
    filler = Filler([lazy], batch_size=4)
    filler.request(17)
    filler.start()
    gate.set()
    for _ in range(200):
        if filler.done:
            break
        time.sleep(0.02)
    filler.stop()
    assert filler.done and filler.progress == (20, 20)
    assert order[0] == [17]
    assert max(len(o) for o in order) == 4


def test_method_specs():
    spec = MethodSpec.parse("copy=some/dir", "folder")
    assert spec.name == "copy" and str(spec.folder) == "some/dir"
    for bad in ("nodir", "=x", "a b=c"):
        with pytest.raises(InputError, match="NAME=PATH"):
            MethodSpec.parse(bad, "checkpoint")


def _frames_computed(cache):
    return sorted(p.name for p in cache.rglob("*.npy"))


def test_offscreen_figure_transfers_only_the_frames_it_draws(tiny_example, tiny_checkpoint,
                                                             tmp_path):
    cache = tmp_path / "cache"
    data = app.load_data(tiny_example.identity, tiny_example.seq, tiny_example.gt,
                         methods=[MethodSpec("tiny", checkpoint=tiny_checkpoint)],
                         cache_dir=cache)
    outputs = app.Outputs(figure=tmp_path / "f.png", frames="2")
    data.ensure(outputs.needed_frames(data.n_frames))
    # the model computed frame 2 alone; frame 0 was read too: the moving body is prepared
    # from it (sst_core.transfer.prepare_source)
    assert data.methods[0].verts.n_ready == 1 and data.inputs.poses.n_ready == 2
    assert data.inputs.poses.is_ready(0) and data.inputs.poses.is_ready(2)
    assert len(_frames_computed(cache)) == 1
    # drawing and writing the figure computes no other frame (not the turntable's middle one)
    from sst_viewer.config import ViewerConfig
    from sst_viewer.scene import Explorer

    first = app.Outputs(figure=tmp_path / "f.png", frames="0")
    explorer = Explorer(data, ViewerConfig(), off_screen=True)  # it opens on frame 0
    try:
        app.write_outputs(explorer, first)
    finally:
        explorer.close()
    verts = data.methods[0].verts
    assert first.figure.is_file() and verts.n_ready == 2 and verts.is_ready(0)
    # the cache entry is reused by a second session
    again = app.load_data(tiny_example.identity, tiny_example.seq, tiny_example.gt,
                          methods=[MethodSpec("tiny", checkpoint=tiny_checkpoint)],
                          cache_dir=cache)
    np.testing.assert_array_equal(again.methods[0].verts.get(2), data.methods[0].verts.get(2))


def test_output_folder_is_a_method(tiny_example, tiny_checkpoint, tmp_path):
    data = app.load_data(tiny_example.identity, tiny_example.seq, tiny_example.gt,
                         methods=[MethodSpec("tiny", checkpoint=tiny_checkpoint),
                                  MethodSpec("copy", folder=tiny_example.seq)],
                         cache_dir=tmp_path)
    np.testing.assert_array_equal(data.methods[1].verts.get(3), data.inputs.poses.get(3))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="lacks 6 of the sequence's 6 frames"):
        app.load_data(tiny_example.identity, tiny_example.seq,
                      methods=[MethodSpec("x", folder=empty)])
