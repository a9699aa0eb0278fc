"""Scene facts off-screen: panels, one camera, heatmap scalars, in-place updates, controls.

The model output here is the ground truth plus a known displacement field, chosen in
:func:`stand_in_output`, so the heatmap's expected values are known exactly.
"""

import dataclasses

import numpy as np
import pytest

from sst_core.demo import export_example
from sst_core.errors import InputError
from sst_core.io import write_mesh
from sst_core.metrics import per_vertex_error
from sst_viewer import export, state
from sst_viewer.config import ViewerConfig
from sst_viewer.loader import ViewerData, load_inputs, run_transfer
from sst_viewer.scene import HEATMAP, Explorer
from sst_viewer.window import Controls

SIZE = (480, 160)  # 5 panels of 96 x 160: small renders on 2 cores


def stand_in_output(gt):
    """Ground truth moved by a smooth field of up to 30 mm (explicitly not a model)."""
    t = np.arange(len(gt), dtype=np.float32)[:, None, None]
    return (gt + 0.03 * np.sin(7.0 * gt + t)).astype(np.float32)  # (T, V, 3)


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return export_example(
        tmp_path_factory.mktemp("sample") / "walk", "train_03", "walk", "val_heavy",
        topology="notoes_collapse5pc", frames=8,
    )


@pytest.fixture(scope="module")
def data(sample):
    inputs = load_inputs(sample.identity, sample.seq, sample.gt)
    return ViewerData.from_inputs(inputs, stand_in_output(inputs.gt))


@pytest.fixture
def explorer(data):
    ex = Explorer(data, ViewerConfig(window_size=SIZE), off_screen=True)
    yield ex
    ex.close()


def test_panels_and_one_shared_camera(explorer, data):
    assert [p.key for p in explorer.panels] == ["identity", "input", "output", "gt", HEATMAP]
    renderers = explorer.plotter.renderers
    assert len(renderers) == 5
    cameras = {id(r.GetActiveCamera()) for r in renderers}
    assert len(cameras) == 1
    explorer.orbit(30.0)
    assert all(r.GetActiveCamera() is renderers[0].GetActiveCamera() for r in renderers)


def test_without_gt_four_panels_and_displacement(data):
    no_gt = dataclasses.replace(data, gt=None)
    ex = Explorer(no_gt, ViewerConfig(window_size=(384, 160)), off_screen=True)
    try:
        assert [p.key for p in ex.panels] == ["identity", "input", "output", HEATMAP]
        assert ex.heatmap.label == "displacement from input (mm)"
        assert "displacement from input (mm)" in ex.plotter.scalar_bars
        expected = 1000 * per_vertex_error(data.output[0], data.poses[0])
        np.testing.assert_allclose(ex.meshes[HEATMAP]["distance_mm"], expected, rtol=1e-5)
    finally:
        ex.close()


def test_heatmap_scalars_are_per_vertex_errors_and_clim_fixed(explorer, data):
    lut = explorer.actors[HEATMAP].mapper.lookup_table
    clim = tuple(explorer.actors[HEATMAP].mapper.scalar_range)
    assert "error vs ground truth (mm)" in explorer.plotter.scalar_bars
    for frame in (0, 3, 7):
        explorer.apply(lambda s, f=frame: state.seek(s, f))
        expected = 1000 * per_vertex_error(data.output[frame], data.gt[frame])  # (V,)
        np.testing.assert_allclose(explorer.meshes[HEATMAP]["distance_mm"], expected, rtol=1e-5)
        assert tuple(explorer.actors[HEATMAP].mapper.scalar_range) == clim
        assert f"{expected.mean():.1f}" in explorer.texts["stats"].input
    assert clim == (0.0, explorer.heatmap.clim)
    assert lut.GetUseAboveRangeColor()
    assert explorer.heatmap.clim == 5 * np.ceil(
        np.percentile(1000 * per_vertex_error(data.output, data.gt), 99) / 5
    )


def test_frame_change_updates_geometry_in_place(explorer, data):
    meshes = dict(explorer.meshes)
    n_actors = [len(r.actors) for r in explorer.plotter.renderers]
    explorer.apply(lambda s: state.seek(s, 5))
    assert explorer.meshes == meshes  # the same PolyData objects
    assert [len(r.actors) for r in explorer.plotter.renderers] == n_actors
    shift = explorer._shift[5]
    np.testing.assert_allclose(explorer.meshes["output"].points, data.output[5] + shift, atol=1e-6)
    np.testing.assert_allclose(explorer.meshes["gt"].points, data.gt[5] + shift, atol=1e-6)
    # what the renderer draws is that same dataset
    assert explorer.actors["output"].mapper.dataset is explorer.meshes["output"]


def _press(explorer, keysym):
    iren = explorer.plotter.iren.interactor
    iren.SetKeySym(keysym)
    iren.InvokeEvent("KeyPressEvent")


def test_real_key_events_move_the_frame(explorer):
    controls = Controls(explorer)
    controls.attach()
    before = explorer.meshes["input"].points.copy()
    _press(explorer, "Right")
    _press(explorer, "Right")
    assert explorer.state.frame == 2
    assert not np.allclose(explorer.meshes["input"].points, before)
    assert controls.slider.GetRepresentation().GetValue() == 2
    _press(explorer, "End")
    assert explorer.state.frame == 7
    _press(explorer, "Home")
    _press(explorer, "Left")
    assert explorer.state.frame == 0
    start_fps = explorer.state.fps
    _press(explorer, "bracketright")
    assert explorer.state.fps > start_fps
    _press(explorer, "bracketleft")
    assert explorer.state.fps == start_fps
    _press(explorer, "l")
    assert explorer.state.loop is False
    _press(explorer, "space")
    assert explorer.state.playing
    _press(explorer, "h")
    assert explorer.texts["help"].GetVisibility()


def test_timer_events_advance_only_while_playing(explorer):
    controls = Controls(explorer)
    controls.attach()
    iren = explorer.plotter.iren.interactor
    iren.InvokeEvent("TimerEvent")
    assert explorer.state.frame == 0
    explorer.apply(state.toggle_play)
    for _ in range(3):
        iren.InvokeEvent("TimerEvent")
    assert explorer.state.frame == 3
    for _ in range(5):
        iren.InvokeEvent("TimerEvent")
    assert explorer.state.frame == 0  # looped


def test_slider_scrubs(explorer, data):
    controls = Controls(explorer)
    rep = controls.slider.GetRepresentation()
    rep.SetValue(6.4)
    controls.slider.InvokeEvent("InteractionEvent")
    assert explorer.state.frame == 6
    np.testing.assert_allclose(
        explorer.meshes[HEATMAP]["distance_mm"],
        1000 * per_vertex_error(data.output[6], data.gt[6]),
        rtol=1e-5,
    )


def test_click_picks_the_vertex_under_the_cursor(explorer, data):
    explorer.image()  # a rendered frame to pick in
    col = len(explorer.panels) - 1
    renderer = explorer.plotter.renderers[col]
    # the vertex nearest the camera along the heatmap panel's centre line
    points = explorer.meshes[HEATMAP].points
    chest = int(np.argmin(points[:, 1] + 10 * np.abs(points[:, 2] - 1.3)))
    renderer.SetWorldPoint(*points[chest], 1.0)
    renderer.WorldToDisplay()
    x, y, _ = renderer.GetDisplayPoint()
    info = explorer.pick(x, y)
    assert info is not None and info.panel == HEATMAP
    assert np.linalg.norm(points[info.vertex] - points[chest]) < 0.05
    np.testing.assert_allclose(info.position, data.output[0][info.vertex], atol=1e-6)
    assert info.value_mm == pytest.approx(explorer.heatmap.values_mm[0, info.vertex])
    assert f"vertex {info.vertex}" in explorer.texts["pick"].input
    assert explorer.pick(2, 2) is None  # empty background


def test_selection_follows_the_frame(explorer, data):
    explorer.select("gt", 10)
    explorer.apply(lambda s: state.seek(s, 4))
    info = explorer.pick_info()
    np.testing.assert_allclose(info.position, data.gt[4][10])
    assert info.value_mm == pytest.approx(explorer.heatmap.values_mm[4, 10])
    with pytest.raises(ValueError):
        explorer.select("gt", data.n_vertices)


def test_screenshot_key_never_overwrites(tmp_path, data):
    ex = Explorer(data, ViewerConfig(window_size=SIZE, screenshot_dir=str(tmp_path)))
    try:
        first, second = ex.save_screenshot(), ex.save_screenshot()
    finally:
        ex.close()
    assert first.name == "sst-view_frame_0000.png" and second.name == "sst-view_frame_0000_1.png"


# -- the loader's cache ---------------------------------------------------------------


def test_cache_skips_the_model_and_follows_inputs_and_fingerprint(sample, tmp_path):
    calls = []

    def gt_as_output(identity, poses, progress):  # explicit: ground truth as the "output"
        calls.append(len(poses))
        progress(len(poses))
        return load_inputs(sample.identity, sample.seq, sample.gt).gt

    inputs = load_inputs(sample.identity, sample.seq)
    first = run_transfer(inputs, gt_as_output, "a", tmp_path, progress=False)
    again = run_transfer(inputs, gt_as_output, "a", tmp_path, progress=False)
    assert calls == [8]
    np.testing.assert_array_equal(first, again)
    run_transfer(inputs, gt_as_output, "b", tmp_path, progress=False)
    assert calls == [8, 8]
    moved = dataclasses.replace(inputs, identity=inputs.identity + 0.001)
    run_transfer(moved, gt_as_output, "a", tmp_path, progress=False)
    assert calls == [8, 8, 8]
    assert len(list(tmp_path.glob("transfer-*.npy"))) == 3


def test_loader_rejects_mismatched_inputs(sample, tmp_path):
    with pytest.raises(InputError, match="615"):
        load_inputs(sample.identity, sample.seq, expect_vertices=12272)
    short = tmp_path / "gt_short"
    short.mkdir()
    for p in sorted(sample.gt.iterdir())[:3]:
        (short / p.name).write_bytes(p.read_bytes())
    with pytest.raises(InputError, match="has 3 frames"):
        load_inputs(sample.identity, sample.seq, short)
    other = tmp_path / "other.ply"
    inputs = load_inputs(sample.identity, sample.seq)
    write_mesh(other, inputs.identity, inputs.faces[:, [0, 2, 1]])
    with pytest.raises(InputError, match="faces differ"):
        load_inputs(other, sample.seq)


# -- exports --------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_decodes_with_frame_count_and_size(explorer, tmp_path, suffix):
    written = export.export_video(explorer, tmp_path / f"play{suffix}", progress=False)
    assert (written.n_frames, written.size) == (8, SIZE)
    info = export.read_video_info(written.path)
    assert (info.n_frames, info.size) == (8, SIZE)
    import imageio.v3 as iio

    frames = iio.imread(written.path, index=None, plugin="pillow" if suffix == ".gif" else None)
    assert frames.shape[:3] == (8, SIZE[1], SIZE[0])


def test_turntable_orbits_and_restores_camera_and_state(explorer, tmp_path):
    explorer.apply(lambda s: state.seek(s, 3))
    camera = explorer.plotter.camera_position
    before = explorer.state
    written = export.export_video(
        explorer, tmp_path / "turn.gif", turntable=True, n_frames=6, progress=False
    )
    assert (written.n_frames, written.size) == (6, SIZE)
    assert explorer.state == before
    np.testing.assert_allclose(explorer.plotter.camera_position.position, camera.position)
    import imageio.v3 as iio

    frames = iio.imread(written.path, index=None)
    assert not np.array_equal(frames[0], frames[3])  # the camera did move


def test_exports_refuse_to_overwrite(explorer, tmp_path):
    target = tmp_path / "fig.png"
    target.write_bytes(b"keep")
    with pytest.raises(InputError, match="--force"):
        export.save_figure(explorer, [0], target, progress=False)
    assert target.read_bytes() == b"keep"
    with pytest.raises(InputError, match="unsupported"):
        export.export_video(explorer, tmp_path / "x.avi", progress=False)
    written = export.save_figure(explorer, [0, 4], target, force=True, progress=False)
    assert written.size == (SIZE[0], 2 * SIZE[1])
