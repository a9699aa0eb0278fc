"""Regenerate every screenshot in this folder with the tools themselves.

Run from the repository root (the demo example and the shipped model; a few minutes on
2 cores, the demo is built once and cached)::

    python screenshots/make_screenshots.py [--checkpoint PATH] [--out screenshots]

Writes

- ``viewer_figure.png``: the comparison figure of ``sst-view --out`` on a *detailed*
  identity (``detail_skirt``: skirt and long hair, unseen garments) in the demo's
  held-out motion (rows are frames 0, 30 and 59, columns the panels, with the colour bar);
- ``viewer_methods.png``: two methods side by side with the error timeline
  (``sst-view ... --output copy=SEQ_DIR --timeline --out``: the shipped model against
  copying the input, the floor any method must beat);
- ``viewer_heatmap.png``: a close-up of the error heatmap of that detailed identity, with
  the garment vertex of largest error clicked;
- ``viewer_turntable.gif``: a small turntable of frame 30;
- ``viewer_desktop.png``: the desktop window (two methods, the timeline) as it appears on
  a virtual X server (Xvfb, driven with xdotool key presses and a click on the timeline;
  skipped with a message when either is missing);
- ``explore_sweep.png`` (and its ``explore_sweep.csv``): ``sst-view --sweep
  weight=0,0.25,0.5,0.75,1 --frames 30 --out``, the real command line: one row per weight
  of the demo's target, one shared colour range;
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

from sst_viewer import app, export, state
from sst_viewer.config import ViewerConfig
from sst_viewer.layout import PANEL_SIZE, STRIP_HEIGHT
from sst_viewer.methods import DEFAULT_NAME, MethodSpec
from sst_viewer.scene import Explorer
from sst_viewer.timeline import x_of

DETAIL_TARGET = "detail_skirt"  # its garments face the camera


def detail_example():
    """The demo's source and motion onto :data:`DETAIL_TARGET`, exported once and cached."""
    from sst_core.demo import DEMO, DemoPaths, demo_cache_dir, export_example

    root = demo_cache_dir().parent / "screenshots" / f"{DETAIL_TARGET}-{DEMO['frames']}"
    paths = DemoPaths.of(root)
    if paths.identity.exists() and paths.gt.is_dir():
        return paths
    return export_example(root, DEMO["source"], DEMO["motion"], DETAIL_TARGET,
                          frames=DEMO["frames"], force=True)  # fmt: skip


def demo_data(checkpoint, copy: bool = False, detail: bool = False) -> tuple:
    """The demo's lazy data (shipped model, or ``checkpoint``; ``copy``: and copy-the-input).

    ``detail``: the detailed identity's example instead of the demo's.
    """
    from sst_core.demo import ensure_demo

    paths = detail_example() if detail else ensure_demo()
    methods = [MethodSpec(DEFAULT_NAME, checkpoint=checkpoint)]
    if copy:
        methods.append(MethodSpec("copy", folder=paths.seq))
    return app.load_data(paths.identity, paths.seq, paths.gt, methods=methods), paths


def figure_and_turntable(checkpoint, out: Path) -> None:
    """The comparison figure, the two-method figure and a small turntable GIF."""
    detail, _ = demo_data(checkpoint, detail=True)
    n = detail.n_frames
    frames = sorted({0, n // 2, n - 1})
    detail.ensure(frames)
    ex = Explorer(detail, ViewerConfig(window_size=(1600, 400)), off_screen=True)
    export.save_figure(ex, frames, out / "viewer_figure.png", force=True)
    ex.close()
    data, _ = demo_data(checkpoint)
    data.ensure([n // 2])
    small = Explorer(data, ViewerConfig(window_size=(800, 200)), off_screen=True)
    small.apply(lambda s: state.seek(s, n // 2))
    export.export_video(
        small, out / "viewer_turntable.gif", turntable=True, n_frames=36, fps=12, force=True
    )
    small.close()
    two, _ = demo_data(checkpoint, copy=True)
    two.ensure(range(n))  # the timeline of every frame
    ex = Explorer(two, ViewerConfig(window_size=(1600, 860), timeline=True), off_screen=True)
    export.save_figure(ex, [0, n // 2], out / "viewer_methods.png", force=True)
    ex.close()


def heatmap_closeup(checkpoint, out: Path) -> None:
    """The detailed identity's heatmap at twice the size, its worst garment vertex picked."""
    from sst_core.body import get_body
    from sst_core.identities import DETAIL_IDENTITIES

    data, _ = demo_data(checkpoint, detail=True)
    frame = data.n_frames // 2
    data.ensure([frame])
    body = get_body("notoes")
    (ident,) = [i for i in DETAIL_IDENTITIES if i.name == DETAIL_TARGET]
    bare = type(ident)(ident.name, ident.phenotype, ident.local_changes)
    garment = (body.rest_shape([ident]).vertices - body.rest_shape([bare]).vertices)[0]
    on_garment = garment.norm(dim=-1).numpy() > 0.005  # (V,), the detail metric's rule
    error = np.where(on_garment, data.methods[0].dist.get(frame), -1.0)
    ex = Explorer(data, ViewerConfig(window_size=(2000, 800)), off_screen=True)
    ex.apply(lambda s: state.seek(s, frame))
    ex.select(f"heatmap:{DEFAULT_NAME}", int(np.argmax(error)))
    image = ex.image()
    ex.close()
    width = image.shape[1] // 5
    iio.imwrite(out / "viewer_heatmap.png", image[:, -width:])


def desktop(paths, checkpoint, out: Path) -> None:
    """Open ``sst-view`` on its own Xvfb, press keys, grab the X screen with ffmpeg."""
    missing = [b for b in ("Xvfb", "xdotool") if shutil.which(b) is None]
    if missing:
        print(f"skipping viewer_desktop.png: {', '.join(missing)} not installed", file=sys.stderr)
        return
    import imageio_ffmpeg

    width, height = 1600, 940
    read, write = os.pipe()
    server = subprocess.Popen(
        [
            "Xvfb",
            "-displayfd",
            str(write),
            "-screen",
            "0",
            f"{width}x{height}x24",
            "-nolisten",
            "tcp",
        ],
        pass_fds=(write,),
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        display = f":{f.readline().strip()}"
    env = dict(os.environ, DISPLAY=display)
    env.pop("VTK_DEFAULT_OPENGL_WINDOW", None)
    args = [
        str(paths.identity),
        str(paths.seq),
        "--gt",
        str(paths.gt),
        "--size",
        f"{width}x{height}",
        "--output",
        f"copy={paths.seq}",
    ] + (["--checkpoint", str(checkpoint)] if checkpoint else [])
    viewer = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from sst_viewer.cli import main; sys.exit(main())",
            *args,
        ],
        env=env,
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
        time.sleep(20)  # the worker fills in the timeline meanwhile
        # a click on the timeline at frame 30 jumps there
        strip = height * STRIP_HEIGHT / (2 * PANEL_SIZE[1] + STRIP_HEIGHT)
        xdotool(
            "mousemove",
            "--window",
            wid,
            str(round(float(x_of(30, 60)) * width)),
            str(round(height - strip / 2)),
        )
        xdotool("click", "1")
        xdotool("mousemove", str(width - 1), "0")  # the cursor out of the way
        time.sleep(2.5)
        with tempfile.TemporaryDirectory() as tmp:
            grab = Path(tmp) / "screen.png"
            subprocess.run(
                [
                    imageio_ffmpeg.get_ffmpeg_exe(),
                    "-loglevel",
                    "error",
                    "-y",
                    "-f",
                    "x11grab",
                    "-video_size",
                    f"{width}x{height}",
                    "-i",
                    display,
                    "-frames:v",
                    "1",
                    str(grab),
                ],
                env=env,
                check=True,
            )
            shutil.copy(grab, out / "viewer_desktop.png")
        xdotool("key", "q")
        viewer.wait(timeout=60)
    finally:
        if viewer.poll() is None:
            viewer.kill()
        server.terminate()


def explore_sweep(checkpoint, out: Path) -> None:
    """The phenotype sweep figure, through the command line itself."""
    from sst_viewer.cli import main as sst_view

    argv = [
        "--sweep",
        "weight=0,0.25,0.5,0.75,1",
        "--frames",
        "30",
        "--out",
        str(out / "explore_sweep.png"),
        "--size",
        "1280x320",
        "--force",
    ]
    if checkpoint is not None:
        argv += ["--checkpoint", str(checkpoint)]
    if sst_view(argv) != 0:
        raise SystemExit("sst-view --sweep failed")


def main() -> None:
    """Parse the options and write every screenshot."""
    parser = argparse.ArgumentParser(description="Regenerate the screenshots.")
    parser.add_argument("--checkpoint", type=Path, help="model (default: the shipped one)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    from sst_core.demo import ensure_demo

    figure_and_turntable(args.checkpoint, args.out)
    heatmap_closeup(args.checkpoint, args.out)
    desktop(ensure_demo(), args.checkpoint, args.out)
    explore_sweep(args.checkpoint, args.out)
    if importlib.util.find_spec("sst_viewer.contact_sheet") is not None:
        from sst_viewer.contact_sheet import render_contact_sheet

        render_contact_sheet(args.out / "motions_contact_sheet.png")
    external_figure(args.checkpoint, args.out)
    write_provenance(args.checkpoint, args.out / "MODEL.txt")
    for name in ("motions_contact_sheet", "random_motions_contact_sheet", "explore_sweep"):
        if (args.out / f"{name}.png").exists():
            palette_png(args.out / f"{name}.png")
    for p in sorted(args.out.glob("*.png")) + sorted(args.out.glob("*.gif")):
        print(p)


def external_figure(checkpoint, out: Path) -> None:
    """The SMPL demo figure (``bench/external_figure.py``), where the external meshes are."""
    script = Path(__file__).resolve().parent.parent / "bench" / "external_figure.py"
    command = [sys.executable, str(script), str(out / "external_smpl.png")]
    command += ["--checkpoint", str(checkpoint)] if checkpoint else []
    if subprocess.run(command, check=False).returncode != 0:
        print("skipping external_smpl.png: bench/external_figure.py failed", file=sys.stderr)


def palette_png(path: Path) -> None:
    """Rewrite a large flat-shaded picture as a 256-colour PNG: half the bytes, same look.

    The repository holds these pictures; the contact sheets' shading has few colours.
    """
    from PIL import Image

    image = Image.open(path).convert("RGB")
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        path, optimize=True
    )


def write_provenance(checkpoint, path: Path) -> None:
    """Record which model made the screenshots (its file's SHA-256 and its step)."""
    import hashlib

    from sst_core.checkpoint import read_checkpoint
    from sst_core.transfer import pretrained_path

    source = Path(checkpoint) if checkpoint else pretrained_path()
    digest = hashlib.sha256(source.read_bytes()).hexdigest()
    step = read_checkpoint(source).get("step")
    path.write_text(f"made with {source.name}, sha256 {digest}, step {step}\n")


if __name__ == "__main__":
    main()
