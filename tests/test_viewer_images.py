"""Image regression of the explorer against committed reference PNGs.

The scene data is committed too (``viewer_refs/scene_615.npz``: 615-vertex identity, three
frames of input, ground truth and a stand-in output), so the images do not change when the
body model or the motions do.  A mismatch writes the image and a diff (amplified x4) to
``tests/viewer_refs/failed/``.

Regenerate the references (after a deliberate change of the look) with::

    SST_UPDATE_VIEWER_REFS=1 python -m pytest tests/test_viewer_images.py
"""

import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from sst_viewer import state
from sst_viewer.config import ViewerConfig
from sst_viewer.loader import ViewerData
from sst_viewer.scene import Explorer

REFS = Path(__file__).parent / "viewer_refs"
FAILED = REFS / "failed"
UPDATE = os.environ.get("SST_UPDATE_VIEWER_REFS") == "1"
SIZE = (640, 200)
MEAN_TOLERANCE = 1.5  # mean absolute difference per channel, of 255
PIXEL_TOLERANCE = 0.005  # fraction of pixels allowed to differ by more than 40


def _scene_data() -> ViewerData:
    path = REFS / "scene_615.npz"
    if not path.exists():
        _write_scene_data(path)
    d = np.load(path)
    return ViewerData.from_arrays(d["identity"], d["poses"], {"sst": d["output"]}, d["gt"],
                                  d["faces"])


def _write_scene_data(path: Path) -> None:
    import tempfile

    from sst_core.demo import demo_arrays, export_example

    with tempfile.TemporaryDirectory() as tmp:
        paths = export_example(
            Path(tmp) / "ex", "train_03", "walk", "val_heavy",
            topology="notoes_collapse5pc", frames=21,
        )
        a = demo_arrays(paths)
    frames = [0, 10, 20]
    gt = a["gt"][frames]
    output = gt + 0.02 * np.sin(9.0 * gt)  # a stand-in displacement, not a model
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, identity=a["identity"], poses=a["seq"][frames], gt=gt,
        output=output.astype(np.float32), faces=a["faces"],
    )


def _compare(name: str, image: np.ndarray) -> None:
    ref_path = REFS / f"{name}.png"
    if UPDATE or not ref_path.exists():
        iio.imwrite(ref_path, image)
        if not UPDATE:
            pytest.fail(f"no reference {ref_path} yet: written; check it and commit it")
        return
    ref = iio.imread(ref_path)
    diff = None
    if ref.shape == image.shape:
        diff = np.abs(image.astype(np.int16) - ref.astype(np.int16))
    ok = (
        diff is not None
        and diff.mean() <= MEAN_TOLERANCE
        and (diff.max(axis=-1) > 40).mean() <= PIXEL_TOLERANCE
    )
    if not ok:
        FAILED.mkdir(exist_ok=True)
        iio.imwrite(FAILED / f"{name}.png", image)
        detail = f"shape {image.shape} vs {ref.shape}"
        if diff is not None:
            iio.imwrite(FAILED / f"{name}.diff.png", np.clip(diff * 4, 0, 255).astype(np.uint8))
            detail = f"mean diff {diff.mean():.2f}, {(diff.max(-1) > 40).mean():.2%} pixels off"
        pytest.fail(f"{name}: {detail}; see {FAILED}")


@pytest.fixture
def data():
    return _scene_data()


def _render(data, setup=lambda ex: None, size=SIZE, timeline=False):
    config = ViewerConfig(window_size=size, clim=30.0, timeline=timeline)
    ex = Explorer(data, config, off_screen=True)
    try:
        setup(ex)
        return ex.image()
    finally:
        ex.close()


def test_first_frame(data):
    _compare("explorer_frame0", _render(data))


def test_later_frame_with_pick_and_help(data):
    def setup(ex):
        ex.apply(lambda s: state.seek(s, 2))
        ex.select("heatmap:sst", int(np.argmin(data.methods[0].verts.data[2][:, 1])))
        ex.toggle_help()

    _compare("explorer_frame2_pick_help", _render(data, setup, (640, 260), timeline=True))


def test_two_methods_with_timeline(data):
    d = np.load(REFS / "scene_615.npz")
    two = ViewerData.from_arrays(d["identity"], d["poses"], {"sst": d["output"],
                                 "copy": d["poses"]}, d["gt"], d["faces"])

    def setup(ex):
        ex.data.ensure(range(3))
        ex.apply(lambda s: state.seek(s, 1))

    _compare("explorer_two_methods_timeline", _render(two, setup, (640, 460), timeline=True))


def test_without_ground_truth():
    d = np.load(REFS / "scene_615.npz")
    no_gt = ViewerData.from_arrays(d["identity"], d["poses"], {"sst": d["output"]}, None,
                                   d["faces"])
    _compare("explorer_no_gt", _render(no_gt))


def test_orbited_camera(data):
    _compare("explorer_orbit90", _render(data, lambda ex: ex.orbit(90.0)))
