"""Scene facts off-screen: panels, one camera, heatmap scalars, in-place updates, controls,
methods side by side, the timeline, frames computed only when needed.

The model output here is the ground truth plus a known displacement field, chosen in
:func:`stand_in_output`, so the heatmap's expected values are known exactly.
"""


import numpy as np
import pytest

from sst_core.demo import demo_arrays, export_example
from sst_core.errors import InputError
from sst_core.io import write_mesh
from sst_core.metrics import per_vertex_error
from sst_viewer import export, heatmap, state
from sst_viewer.config import ViewerConfig
from sst_viewer.frames.lazy import LazyFrames
from sst_viewer.loader import ViewerData, load_inputs
from sst_viewer.scene import Explorer
from sst_viewer.window import Controls

SIZE = (480, 160)  # 5 panels of 96 x 160: small renders on 2 cores
HEATMAP, OUTPUT = "heatmap:sst", "output:sst"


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
def arrays(sample):
    return demo_arrays(sample)


def _data(arrays, gt=True, **outputs):
    outputs = outputs or {"sst": stand_in_output(arrays["gt"])}
    return ViewerData.from_arrays(arrays["identity"], arrays["seq"], outputs,
                                  arrays["gt"] if gt else None, arrays["faces"])


@pytest.fixture
def data(arrays):
    return _data(arrays)


@pytest.fixture
def explorer(data):
    ex = Explorer(data, ViewerConfig(window_size=SIZE), off_screen=True)
    yield ex
    ex.close()


def test_panels_and_one_shared_camera(explorer, data):
    assert [p.key for p in explorer.panels] == ["identity", "input", "gt", OUTPUT, HEATMAP]
    assert [explorer.layout.cells[k] for k in ("identity", "input", OUTPUT, "gt", HEATMAP)] == [
        (0, c) for c in range(5)
    ]
    renderers = explorer.plotter.renderers
    assert len(renderers) == 5
    cameras = {id(r.GetActiveCamera()) for r in renderers}
    assert len(cameras) == 1
    explorer.orbit(30.0)
    assert all(r.GetActiveCamera() is renderers[0].GetActiveCamera() for r in renderers)


def test_without_gt_four_panels_and_displacement(arrays):
    no_gt = _data(arrays, gt=False)
    ex = Explorer(no_gt, ViewerConfig(window_size=(384, 160)), off_screen=True)
    try:
        assert [p.key for p in ex.panels] == ["identity", "input", OUTPUT, HEATMAP]
        assert "displacement from input (mm)" in ex.plotter.scalar_bars
        out = stand_in_output(arrays["gt"])
        expected = 1000 * per_vertex_error(out[0], arrays["seq"][0])
        np.testing.assert_allclose(ex.meshes[HEATMAP]["distance_mm"], expected, rtol=1e-5)
    finally:
        ex.close()


def test_heatmap_scalars_are_per_vertex_errors_and_clim_fixed(explorer, arrays):
    lut = explorer.actors[HEATMAP].mapper.lookup_table
    clim = tuple(explorer.actors[HEATMAP].mapper.scalar_range)
    assert "error vs ground truth (mm)" in explorer.plotter.scalar_bars
    out = stand_in_output(arrays["gt"])
    for frame in (0, 3, 7):
        explorer.apply(lambda s, f=frame: state.seek(s, f))
        expected = 1000 * per_vertex_error(out[frame], arrays["gt"][frame])  # (V,)
        np.testing.assert_allclose(explorer.meshes[HEATMAP]["distance_mm"], expected, rtol=1e-5)
        assert tuple(explorer.actors[HEATMAP].mapper.scalar_range) == clim
        assert f"{expected.mean():.1f}" in explorer.texts[f"stats:{HEATMAP}"].input
    assert clim == (0.0, explorer.clim)
    assert lut.GetUseAboveRangeColor()
    # the rule: 95th percentile of every computed frame's errors, rounded up to 5 mm
    naive = np.percentile(1000 * per_vertex_error(out, arrays["gt"]), 95)
    assert heatmap.readable_top(naive) <= explorer.clim <= heatmap.readable_top(naive + 1.0)


def test_frame_change_updates_geometry_in_place(explorer, data):
    meshes = dict(explorer.meshes)
    n_actors = [len(r.actors) for r in explorer.plotter.renderers]
    explorer.apply(lambda s: state.seek(s, 5))
    assert explorer.meshes.keys() == meshes.keys()
    assert all(explorer.meshes[k] is meshes[k] for k in meshes)  # the same PolyData objects
    assert [len(r.actors) for r in explorer.plotter.renderers] == n_actors
    shift = explorer.shift(5)
    out = data.methods[0].verts.data
    np.testing.assert_allclose(explorer.meshes[OUTPUT].points, out[5] + shift, atol=1e-6)
    np.testing.assert_allclose(explorer.meshes["gt"].points, data.inputs.gt.data[5] + shift,
                               atol=1e-6)
    # what the renderer draws is that same dataset
    assert explorer.actors[OUTPUT].mapper.dataset is explorer.meshes[OUTPUT]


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


def test_slider_scrubs(explorer, arrays):
    controls = Controls(explorer)
    rep = controls.slider.GetRepresentation()
    rep.SetValue(6.4)
    controls.slider.InvokeEvent("InteractionEvent")
    assert explorer.state.frame == 6
    np.testing.assert_allclose(
        explorer.meshes[HEATMAP]["distance_mm"],
        1000 * per_vertex_error(stand_in_output(arrays["gt"])[6], arrays["gt"][6]),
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
    np.testing.assert_allclose(info.position, data.methods[0].verts.data[0][info.vertex],
                               atol=1e-6)
    assert info.values_mm["sst"] == pytest.approx(data.methods[0].dist.data[0, info.vertex])
    assert f"vertex {info.vertex}" in explorer.texts["pick"].input
    assert explorer.pick(2, 2) is None  # empty background


def test_selection_follows_the_frame(explorer, data):
    explorer.select("gt", 10)
    explorer.apply(lambda s: state.seek(s, 4))
    info = explorer.pick_info()
    np.testing.assert_allclose(info.position, data.inputs.gt.data[4][10])
    assert info.values_mm["sst"] == pytest.approx(data.methods[0].dist.data[4, 10])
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


def test_loader_rejects_mismatched_inputs(sample, tmp_path):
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
        load_inputs(other, sample.seq).poses.get(0)  # checked when the frame is read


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
    window = explorer.plotter.render_window
    samples = window.GetMultiSamples()
    assert samples != export.VIDEO_MULTISAMPLES  # a window that multisamples
    drawn = []  # the multisampling each video frame was drawn with
    image = explorer.image
    explorer.image = lambda: drawn.append(window.GetMultiSamples()) or image()
    try:
        written = export.export_video(
            explorer, tmp_path / "turn.gif", turntable=True, n_frames=6, progress=False
        )
    finally:
        del explorer.image
    assert drawn == [export.VIDEO_MULTISAMPLES] * 6
    assert window.GetMultiSamples() == samples  # the window's own, back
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


# -- methods side by side, the timeline, frames not computed yet ---------------------


@pytest.fixture
def two(arrays):
    data = _data(arrays, sst=stand_in_output(arrays["gt"]), copy=arrays["seq"])
    ex = Explorer(data, ViewerConfig(window_size=(600, 420), timeline=True), off_screen=True)
    yield ex
    ex.close()


def test_two_methods_share_one_colour_range_and_have_their_own_stats(two, arrays):
    cells = two.layout.cells
    assert cells["output:sst"][0] == 0 and cells["heatmap:sst"] == (1, cells["output:sst"][1])
    assert cells["heatmap:copy"] == (1, cells["output:copy"][1])
    ranges = {tuple(two.actors[k].mapper.scalar_range) for k in ("heatmap:sst", "heatmap:copy")}
    assert ranges == {(0.0, two.clim)}
    assert len(two.plotter.scalar_bars) == 1
    copy_err = 1000 * per_vertex_error(arrays["seq"][0], arrays["gt"][0])
    np.testing.assert_allclose(two.meshes["heatmap:copy"]["distance_mm"], copy_err, rtol=1e-5)
    assert f"{copy_err.mean():.1f}" in two.texts["stats:heatmap:copy"].input
    assert two.texts["stats:heatmap:sst"].input != two.texts["stats:heatmap:copy"].input
    # the shared range covers both methods' errors
    both = np.concatenate([copy_err, 1000 * per_vertex_error(stand_in_output(arrays["gt"])[0],
                                                             arrays["gt"][0])])
    assert two.clim >= np.percentile(both, 95)


def test_timeline_click_jumps_and_cursor_follows(two):
    controls = Controls(two)
    two.image()
    tl = two.timeline
    renderer = tl.renderer
    width, height = two.plotter.window_size
    vx0, vy0, vx1, vy1 = renderer.GetViewport()
    from sst_viewer.timeline import x_of

    x = (vx0 + (vx1 - vx0) * float(x_of(6, 8))) * width
    y = (vy0 + vy1) / 2 * height
    assert controls.on_click(x, y) == 6
    assert two.state.frame == 6 and tl.frame == 6
    cursor = tl.cursor.mapper.GetInput()
    assert cursor.GetPoint(0)[0] == pytest.approx(float(x_of(6, 8)))
    # frames 0 and 6 were drawn, so computed: two lone points; then all 8, one line
    assert tl.rmse_lines["copy"].mapper.GetInput().GetNumberOfPoints() == 2
    two.data.ensure(range(8))
    two.update()
    line = tl.rmse_lines["copy"].mapper.GetInput()
    assert (line.GetNumberOfPoints(), line.GetNumberOfLines()) == (8, 7)


def test_help_shows_in_the_strip_not_over_a_panel(two):
    two.toggle_help()
    help_renderer = next(r for r in two.plotter.renderers if two.texts["help"] in r.actors.values())
    assert help_renderer is two.timeline.renderer
    assert not two.timeline.cursor.actor.GetVisibility()
    assert two.timeline_frame(10, 10) is None  # no jumping through the help


def test_frames_not_computed_show_as_computing_and_fill_in(arrays):
    calls = []
    gt = arrays["gt"]

    def slow(frames):
        calls.append(list(frames))
        return stand_in_output(gt)[frames]

    data = _data(arrays, copy=arrays["seq"])
    from sst_viewer.frames.compute import MethodTrack

    lazy = LazyFrames(len(gt), slow, "lazy")
    data = ViewerData(data.inputs, (MethodTrack.of("lazy", "test", lazy, data.inputs.reference,
                                                   data.inputs.faces),))
    data.ensure([0])
    data.pose_normals.ensure(range(8))  # as the window does: the inputs read up front
    ex = Explorer(data, ViewerConfig(window_size=SIZE, timeline=True), off_screen=True,
                  wait=False)
    asked = []
    ex.on_missing = asked.append
    try:
        ex.apply(lambda s: state.seek(s, 5))
        assert calls == [[0]]  # nothing computed on the main thread
        assert asked == [5]
        assert not ex.actors["output:lazy"].visibility
        assert "computing frame 5" in ex.texts["wait:output:lazy"].input
        assert ex.actors["input"].visibility  # the inputs are shown meanwhile
        data.ensure([5])  # what the worker does
        assert ex.poll()
        assert ex.actors["output:lazy"].visibility
        np.testing.assert_allclose(ex.meshes["output:lazy"].points,
                                   stand_in_output(gt)[5] + ex.shift(5), atol=1e-6)
        assert not ex.poll()  # nothing new
    finally:
        ex.close()


def test_playback_waits_for_a_frame_not_ready(arrays):
    from sst_viewer.frames.compute import MethodTrack

    base = _data(arrays)
    lazy = LazyFrames(8, lambda f: stand_in_output(arrays["gt"])[f], "lazy")
    data = ViewerData(base.inputs, (MethodTrack.of("m", "t", lazy, base.inputs.reference,
                                                   base.inputs.faces),))
    data.ensure([0])
    ex = Explorer(data, ViewerConfig(window_size=SIZE), off_screen=True, wait=False)

    class Recorder:
        wanted = []

        def request(self, frame):
            self.wanted.append(frame)

    controls = Controls(ex, filler=Recorder())
    try:
        ex.apply(state.toggle_play)
        controls.on_tick()
        assert ex.state.frame == 0 and Recorder.wanted[-1] == 1
        data.ensure([1])
        controls.on_tick()
        assert ex.state.frame == 1
    finally:
        ex.close()
