"""The desktop window under a virtual X server, driven by real key presses and clicks.

The test starts its own ``Xvfb`` (on a free display, found with ``-displayfd``), opens
``sst-view`` on it, sends keys with ``xdotool`` and reads the screenshots the window saves
with its ``g`` key.  Skipped, saying why, only where ``Xvfb`` or ``xdotool`` is missing
(Debian: ``apt-get install xvfb xdotool``).
"""

import os
import shutil
import subprocess
import sys
import time

import imageio.v3 as iio
import numpy as np
import pytest

from sst_core.checkpoint import save_checkpoint
from sst_core.demo import export_example
from sst_core.model import Generator, ModelConfig

pytestmark = [pytest.mark.desktop, pytest.mark.slow]
WIDTH, HEIGHT = 640, 192
TWO_WIDTH, TWO_HEIGHT = 640, 400  # two methods: two rows of panels and the timeline


def _need(binary):
    if shutil.which(binary) is None:
        pytest.skip(f"{binary} is not installed (apt-get install xvfb xdotool)")


SCREEN = "800x500"


def _start_server():
    """Start one ``Xvfb`` on a free display; returns ``(server, display)``."""
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", f"{SCREEN}x24", "-nolisten", "tcp",
         "-noreset"],
        pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        return server, f":{f.readline().strip()}"


def _answers(display):
    """Whether the X server on ``display`` is ours (its screen size) and takes clients."""
    try:
        done = _xdotool(display, "getdisplaygeometry")
    except subprocess.TimeoutExpired:
        return False
    return done.returncode == 0 and done.stdout.split() == SCREEN.split("x")


@pytest.fixture
def xvfb():
    # A server that has written its display number may not take clients yet, and a display
    # may be taken by another server the lock files do not show: wait until ours answers,
    # else start another.  "-noreset": by default Xvfb resets each time its last client
    # leaves (here: each xdotool call), and a client connecting during the reset gets
    # "bad X server connection" (two CI runs failed so).
    _need("Xvfb")
    _need("xdotool")
    for _ in range(3):
        server, display = _start_server()
        end = time.monotonic() + 20
        while server.poll() is None and time.monotonic() < end and not _answers(display):
            time.sleep(0.2)
        if server.poll() is None and _answers(display):
            break
        server.kill()
        server.wait(timeout=10)
    else:
        pytest.fail("Xvfb started three times without taking clients")
    yield display
    server.terminate()
    server.wait(timeout=10)


def _xdotool(display, *args):
    return subprocess.run(
        ["xdotool", *args], env=dict(os.environ, DISPLAY=display), capture_output=True,
        text=True, timeout=30,
    )


def _wait_for(predicate, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        result = predicate()
        if result:
            return result
        time.sleep(0.2)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def _example(tmp_path):
    sample = export_example(tmp_path / "walk", "train_03", "walk", "val_heavy",
                            topology="notoes_collapse5pc", frames=6)
    config = ModelConfig(encoder=(8, 16, 32), decoder=(32, 16, 8), output_scale=0.05)
    checkpoint = save_checkpoint(tmp_path / "tiny.pt", dict(
        method="sst", model_config=config.to_dict(), train_config={},
        topology="notoes_collapse5pc", n_vertices=615, step=0, corpus={}, metrics={},
        generator=Generator(config).state_dict(),
    ))
    return sample, checkpoint


def _launch(display, *argv):
    """Start ``sst-view ARGV`` on ``display``; returns ``(process, window id)`` once it shows."""
    env = dict(os.environ, DISPLAY=display)
    env.pop("VTK_DEFAULT_OPENGL_WINDOW", None)  # the real X window, not EGL
    code = "import sys; from sst_viewer.cli import main; sys.exit(main())"
    viewer = subprocess.Popen(
        [sys.executable, "-c", code, *map(str, argv)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )

    def window():
        assert viewer.poll() is None, viewer.stdout.read()
        found = _xdotool(display, "search", "--name", "sst-view").stdout.split()
        return found[0] if found else None

    wid = _wait_for(window, 120, "the sst-view window")
    _xdotool(display, "windowfocus", "--sync", wid)
    return viewer, wid


def _open(display, tmp_path, sample, checkpoint, size, *extra):
    return _launch(
        display, sample.identity, sample.seq, "--gt", sample.gt, "--checkpoint", checkpoint,
        "--cache-dir", tmp_path / "c", "--size", f"{size[0]}x{size[1]}",
        "--screenshot-dir", tmp_path / "shots", *extra,
    )


def test_window_keys_and_screenshots(xvfb, tmp_path):
    sample, checkpoint = _example(tmp_path)
    shots = tmp_path / "shots"
    viewer, wid = _open(xvfb, tmp_path, sample, checkpoint, (WIDTH, HEIGHT))
    try:

        def press_and_grab(*keys, expect):
            _xdotool(xvfb, "key", "--delay", "60", *keys, "g")
            path = shots / expect
            _wait_for(path.exists, 30, path.name)
            time.sleep(0.3)  # let the PNG be complete
            return iio.imread(path)

        frame2 = press_and_grab("Right", "Right", expect="sst-view_frame_0002.png")
        frame5 = press_and_grab("End", expect="sst-view_frame_0005.png")
        helped = press_and_grab("h", expect="sst-view_frame_0005_1.png")
        assert frame2.shape == (HEIGHT, WIDTH, 3)
        assert np.abs(frame2.astype(int) - frame5).mean() > 0.2  # the bodies moved
        assert np.abs(helped.astype(int) - frame5).mean() > 0.2  # the help overlay shows
        back = press_and_grab("h", "Home", expect="sst-view_frame_0000.png")
        assert back.shape == frame2.shape

        # playback: space starts the timer, which moves the frame on by itself
        before = set(shots.iterdir())
        _xdotool(xvfb, "key", "space")
        time.sleep(1.0)
        _xdotool(xvfb, "key", "space", "g")
        _wait_for(lambda: set(shots.iterdir()) - before, 30, "a screenshot after playing")

        _xdotool(xvfb, "key", "q")
        assert viewer.wait(timeout=60) == 0
    finally:
        if viewer.poll() is None:
            viewer.kill()
            viewer.wait()


def test_window_two_methods_and_timeline_click(xvfb, tmp_path):
    from sst_viewer.layout import PANEL_SIZE, STRIP_HEIGHT
    from sst_viewer.timeline import x_of

    sample, checkpoint = _example(tmp_path)
    shots = tmp_path / "shots"
    viewer, wid = _open(xvfb, tmp_path, sample, checkpoint, (TWO_WIDTH, TWO_HEIGHT),
                        "--output", f"copy={sample.seq}")
    try:
        strip = TWO_HEIGHT * STRIP_HEIGHT / (2 * PANEL_SIZE[1] + STRIP_HEIGHT)
        x, y = round(float(x_of(4, 6)) * TWO_WIDTH), round(TWO_HEIGHT - strip / 2)
        time.sleep(2.0)  # the worker fills the other frames meanwhile
        _xdotool(xvfb, "mousemove", "--window", wid, str(x), str(y))
        _xdotool(xvfb, "click", "1")
        _xdotool(xvfb, "key", "g")
        path = shots / "sst-view_frame_0004.png"  # the click jumped to frame 4
        _wait_for(path.exists, 30, path.name)
        time.sleep(0.3)
        image = iio.imread(path)
        assert image.shape == (TWO_HEIGHT, TWO_WIDTH, 3)
        # both methods' error panels (bottom row, last two columns) show a coloured body
        row = slice(round(TWO_HEIGHT * 0.45), round(TWO_HEIGHT * 0.8))
        for col in (3, 4):
            cell = image[row, col * TWO_WIDTH // 5 : (col + 1) * TWO_WIDTH // 5].astype(int)
            saturation = cell.max(-1) - cell.min(-1)
            assert (saturation > 60).mean() > 0.01, f"no heatmap in column {col}"
        _xdotool(xvfb, "key", "q")
        assert viewer.wait(timeout=60) == 0
    finally:
        if viewer.poll() is None:
            viewer.kill()
            viewer.wait()
