"""Regenerate every screenshot in this folder with the tools themselves.

Run from the repository root (the demo example and the shipped model; a few minutes on
2 cores, the demo is built once and cached)::

    python screenshots/make_screenshots.py [--checkpoint PATH] [--out screenshots]

Writes

- ``viewer_figure.png``: the comparison figure of ``sst-view --offscreen --out`` (rows are
  frames 0, 30 and 59 of the demo, columns the panels, with the colour bar);
- ``viewer_heatmap.png``: a close-up of the error heatmap with a clicked vertex;
- ``viewer_turntable.gif``: a small turntable of frame 30;
- ``viewer_desktop.png``: the desktop window as it appears on a virtual X server (Xvfb,
  driven with xdotool key presses; skipped with a message when either is missing);
- ``motions_contact_sheet.png``: :func:`sst_viewer.contact_sheet.render_contact_sheet`,
  where that module exists.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from sst_viewer import export, state
from sst_viewer.app import load_model
from sst_viewer.config import ViewerConfig
from sst_viewer.loader import ViewerData, load_inputs, model_transfer_fn, run_transfer
from sst_viewer.scene import HEATMAP, Explorer


def demo_data(checkpoint) -> tuple:
    """The demo's inputs, the model's output (cached) and the demo paths."""
    from sst_core.demo import ensure_demo

    paths = ensure_demo()
    inputs = load_inputs(paths.identity, paths.seq, paths.gt)
    model = load_model(checkpoint)
    output = run_transfer(inputs, model_transfer_fn(model, inputs.faces), model.fingerprint)
    return ViewerData.from_inputs(inputs, output), paths


def figure_and_turntable(data: ViewerData, out: Path) -> None:
    """The comparison figure and a small turntable GIF."""
    ex = Explorer(data, ViewerConfig(window_size=(1600, 400)), off_screen=True)
    last = data.n_frames - 1
    export.save_figure(ex, sorted({0, data.n_frames // 2, last}), out / "viewer_figure.png",
                       force=True)
    ex.close()
    small = Explorer(data, ViewerConfig(window_size=(800, 200)), off_screen=True)
    small.apply(lambda s: state.seek(s, data.n_frames // 2))
    export.export_video(small, out / "viewer_turntable.gif", turntable=True, n_frames=36,
                        fps=12, force=True)
    small.close()


def heatmap_closeup(data: ViewerData, out: Path) -> None:
    """The heatmap panel at twice the size, with the vertex of largest error picked."""
    ex = Explorer(data, ViewerConfig(window_size=(2000, 800)), off_screen=True)
    frame = data.n_frames // 2
    ex.apply(lambda s: state.seek(s, frame))
    ex.select(HEATMAP, int(np.argmax(ex.heatmap.values_mm[frame])))
    image = ex.image()
    ex.close()
    width = image.shape[1] // len(ex.panels)
    iio.imwrite(out / "viewer_heatmap.png", image[:, -width:])


def desktop(paths, checkpoint, out: Path) -> None:
    """Open ``sst-view`` on its own Xvfb, press keys, grab the X screen with ffmpeg."""
    missing = [b for b in ("Xvfb", "xdotool") if shutil.which(b) is None]
    if missing:
        print(f"skipping viewer_desktop.png: {', '.join(missing)} not installed", file=sys.stderr)
        return
    import imageio_ffmpeg

    width, height = 1600, 400
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", f"{width}x{height}x24",
         "-nolisten", "tcp"], pass_fds=(write,), stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        display = f":{f.readline().strip()}"
    env = dict(os.environ, DISPLAY=display)
    env.pop("VTK_DEFAULT_OPENGL_WINDOW", None)
    args = [str(paths.identity), str(paths.seq), "--gt", str(paths.gt), "--size",
            f"{width}x{height}"] + (["--checkpoint", str(checkpoint)] if checkpoint else [])
    viewer = subprocess.Popen(
        [sys.executable, "-c", "import sys; from sst_viewer.cli import main; sys.exit(main())",
         *args], env=env,
    )

    def xdotool(*a):
        return subprocess.run(["xdotool", *a], env=env, capture_output=True, text=True).stdout

    try:
        for _ in range(600):
            if xdotool("search", "--name", "sst-view").split() or viewer.poll() is not None:
                break
            time.sleep(0.2)
        wid = xdotool("search", "--name", "sst-view").split()[0]
        xdotool("windowfocus", "--sync", wid)
        xdotool("mousemove", str(width - 1), str(height - 1))  # the cursor out of the way
        xdotool("key", "--delay", "80", *["Right"] * 30, "h")
        time.sleep(1.5)
        with tempfile.TemporaryDirectory() as tmp:
            grab = Path(tmp) / "screen.png"
            subprocess.run(
                [imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-f", "x11grab",
                 "-video_size", f"{width}x{height}", "-i", display, "-frames:v", "1",
                 str(grab)], env=env, check=True,
            )
            shutil.copy(grab, out / "viewer_desktop.png")
        xdotool("key", "q")
        viewer.wait(timeout=60)
    finally:
        if viewer.poll() is None:
            viewer.kill()
        server.terminate()


def main() -> None:
    """Parse the options and write every screenshot."""
    parser = argparse.ArgumentParser(description="Regenerate the screenshots.")
    parser.add_argument("--checkpoint", type=Path, help="model (default: the shipped one)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    data, paths = demo_data(args.checkpoint)
    figure_and_turntable(data, args.out)
    heatmap_closeup(data, args.out)
    desktop(paths, args.checkpoint, args.out)
    if importlib.util.find_spec("sst_viewer.contact_sheet") is not None:
        from sst_viewer.contact_sheet import render_contact_sheet

        render_contact_sheet(args.out / "motions_contact_sheet.png")
    for p in sorted(args.out.glob("*.png")) + sorted(args.out.glob("*.gif")):
        print(p)


if __name__ == "__main__":
    main()
