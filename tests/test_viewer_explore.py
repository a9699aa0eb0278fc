"""``sst-view --explore``: sweep figure and CSV, bad values, rebuilding panels, the window.

The model is a real, untrained, tiny 615-vertex checkpoint (``tiny_checkpoint`` of
``conftest.py``); the body is anny's ``notoes_collapse5pc`` topology it names.
"""

import csv
import subprocess
import sys
import time

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from test_viewer_desktop import _launch, _wait_for, _xdotool, xvfb  # noqa: F401 (xvfb: a fixture)

from sst_core.body import get_body
from sst_core.checkpoint import load_checkpoint
from sst_core.metrics import rmse
from sst_core.motions import get_motion
from sst_core.transfer import transfer
from sst_viewer.cli import main
from sst_viewer.config import ViewerConfig
from sst_viewer.explore import ExploreSession, ExploreSpec, Shape, source_identities

WIDTH, HEIGHT = 384, 128


@pytest.fixture(scope="module")
def session(tiny_checkpoint):
    return ExploreSession(load_checkpoint(tiny_checkpoint))


def _reference_rmse_mm(model, spec: ExploreSpec, frame: int) -> float:
    """The same RMSE the long way: pose both bodies, transfer the whole clip, then rmse."""
    body = get_body("notoes_collapse5pc")
    clip = get_motion(spec.motion)
    rot = torch.tensor(clip.rotvecs[: frame + 1])
    trans = torch.tensor(clip.translation[: frame + 1])
    rest = body.rest_shape([source_identities()[spec.source], spec.shape.identity()])
    poses = body.pose(rest.take([0]), rot, trans).numpy()
    gt = body.pose(rest.take([1]), rot, trans).numpy()
    identity = body.neutral_vertices([spec.shape.identity()]).numpy()[0]
    out = transfer(model, identity, poses, faces=body.faces)
    return rmse(np.asarray(out)[frame], gt[frame]) * 1000.0


def test_sweep_rows_and_csv(tiny_checkpoint, tmp_path, capsys):
    figure = tmp_path / "sweep.png"
    argv = ["--sweep", "weight=0,0.5,1", "--frames", "3", "--out", str(figure),
            "--phenotype", "gender=0.2", "--checkpoint", str(tiny_checkpoint),
            "--size", f"{WIDTH}x{HEIGHT}"]
    assert main(argv) == 0
    assert iio.imread(figure).shape == (3 * HEIGHT, WIDTH, 3)  # one row per value
    with open(tmp_path / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["value"] for r in rows] == ["0", "0.5", "1"]
    printed = capsys.readouterr().out
    model = load_checkpoint(tiny_checkpoint)
    for row in rows:
        value = float(row["value"])
        spec = ExploreSpec(shape=Shape.start({"gender": 0.2, "weight": value}))
        expected = _reference_rmse_mm(model, spec, 3)
        assert float(row["rmse_mm"]) == pytest.approx(expected, rel=1e-4)
        assert f"weight={row['value']}  rmse {expected:.2f} mm" in printed
    # the rows differ: each is its own body
    image = iio.imread(figure).astype(int)
    assert np.abs(image[:HEIGHT] - image[2 * HEIGHT :]).mean() > 0.2


@pytest.mark.parametrize("args, needle", [
    (["--phenotype", "weight=1.5"], "weight=1.5 outside [0, 1]"),
    (["--phenotype", "girth=0.5"], "valid: gender, age, muscle, weight, height, proportions"),
    (["--garment", "cape"], "valid: none, shirt, puffer, skirt, backpack, hood, hair"),
    (["--motion", "jog"], "valid: walk, run,"),
    (["--source", "bob"], "valid: train_00,"),
    (["--sweep", "weight=0,-1"], "weight=-1 outside [0, 1]"),
    (["--sweep", "size=0,1"], "unknown parameter 'size'"),
    (["--frames", "0,1"], "--sweep draws one frame"),
    (["--frames", "99"], "outside the sequence's 0..59"),
])
def test_bad_values_one_line_exit_2_nothing_written(tiny_checkpoint, tmp_path, capsys, args,
                                                     needle):
    out = tmp_path / "out"
    argv = ["--sweep", "weight=0,1", "--out", str(out / "s.png"), "--checkpoint",
            str(tiny_checkpoint), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sst-view: error: "), err
    assert needle in err[0]
    assert not out.exists()


def test_bad_value_as_subprocess(tmp_path):
    code = "import sys; from sst_viewer.cli import main; sys.exit(main())"
    result = subprocess.run([sys.executable, "-c", code, "--explore", "--garment", "cape"],
                            capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("sst-view")]
    assert lines == ["sst-view: error: --garment: unknown garment 'cape'; valid: none, shirt, "
                     "puffer, skirt, backpack, hood, hair"]
    assert list(tmp_path.iterdir()) == []


def test_set_data_updates_every_panel(session):
    from sst_viewer.scene import Explorer

    heavy = ExploreSpec(shape=Shape.start({"weight": 1.0}))
    thin = ExploreSpec(shape=Shape.start({"weight": 0.0}, "backpack"))
    explorer = Explorer(session.data(heavy), ViewerConfig(window_size=(WIDTH, HEIGHT),
                                                         timeline=True))
    try:
        before = {k: np.array(m.points) for k, m in explorer.meshes.items()}
        error_before = np.array(explorer.meshes["heatmap:sst"]["distance_mm"])
        rmse_before = explorer.timeline.methods[0].stats.data[0, 2]
        explorer.set_data(session.data(thin))
        after = {k: np.array(m.points) for k, m in explorer.meshes.items()}
        for key in ("identity", "gt", "output:sst", "heatmap:sst"):
            assert np.abs(after[key] - before[key]).max() > 1e-3, key
        np.testing.assert_array_equal(after["input"], before["input"])  # same source
        assert not np.allclose(explorer.meshes["heatmap:sst"]["distance_mm"], error_before)
        assert explorer.timeline.methods[0].stats.data[0, 2] != rmse_before
        stats = explorer.texts["stats:heatmap:sst"].input
        assert f"{explorer.data.methods[0].stats.data[0, 2]:.1f}" in stats
    finally:
        explorer.close()


def test_controls_key_rebuilds_in_background(session):
    """The explore key steps weight; the rebuilder builds it; the poll swaps it in."""
    from sst_viewer.explore_window import ExploreControls, with_controls
    from sst_viewer.frames.worker import Filler
    from sst_viewer.layout import grid
    from sst_viewer.scene import Explorer

    spec = ExploreSpec(shape=Shape.start({"weight": 0.5}))
    data = session.data(spec)
    layout = with_controls(grid(["sst"], True, True))
    explorer = Explorer(data, ViewerConfig(window_size=(2 * WIDTH, 2 * HEIGHT), timeline=True),
                        layout=layout)
    controls = ExploreControls(explorer, session, spec, Filler(data.arrays, 2))
    try:
        identity = np.array(explorer.meshes["identity"].points)
        assert controls.on_key("period")  # weight 0.5 -> 0.6
        assert controls.spec.shape.phenotype["weight"] == pytest.approx(0.6)
        end = time.monotonic() + 60
        while controls.shown != controls.spec and time.monotonic() < end:
            controls.on_poll()
            time.sleep(0.05)
        assert controls.shown == controls.spec
        assert np.abs(explorer.meshes["identity"].points - identity).max() > 1e-3
        assert "weight=0.6" in explorer.texts["caption"].input
        assert controls.sliders["weight"].GetRepresentation().GetValue() == pytest.approx(0.6)
    finally:
        controls.stop()
        explorer.close()


@pytest.mark.desktop
@pytest.mark.slow
def test_window_phenotype_key_changes_panels(xvfb, tmp_path, tiny_checkpoint):  # noqa: F811
    display = xvfb
    shots = tmp_path / "shots"
    viewer, wid = _launch(display, "--explore", "--phenotype", "weight=0.5", "--checkpoint",
                          tiny_checkpoint, "--size", "768x300", "--screenshot-dir", shots)
    try:
        def grab():
            before = set(shots.iterdir()) if shots.exists() else set()
            _xdotool(display, "key", "g")
            new = _wait_for(lambda: set(shots.iterdir()) - before if shots.exists() else None,
                            30, "a screenshot")
            time.sleep(0.3)
            return iio.imread(new.pop()).astype(int)

        first = grab()
        _xdotool(display, "key", "--delay", "60", "comma", "comma", "comma")  # weight 0.2
        # the identity, ground-truth, output and error panels (columns 0, 2, 3, 4 of 6)
        body = slice(round(300 * 0.1), round(300 * 0.6))

        def column(image, c):
            return image[body, c * 128 : (c + 1) * 128]

        def changed():
            image = grab()
            moved = all(np.abs(column(image, c) - column(first, c)).mean() > 0.2
                        for c in (0, 2, 3, 4))
            return (image,) if moved else None  # a tuple: _wait_for tests truth

        (image,) = _wait_for(changed, 90, "the panels to show the new body")
        assert image.shape == (300, 768, 3)
        # the input (source body, column 1) did not change at frame 0
        assert np.abs(column(image, 1) - column(first, 1)).mean() < 0.2
        _xdotool(display, "key", "q")
        assert viewer.wait(timeout=60) == 0
        assert "weight=0.2" in viewer.stdout.read()
    finally:
        if viewer.poll() is None:
            viewer.kill()
            viewer.wait()
