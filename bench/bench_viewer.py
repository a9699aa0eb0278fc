"""Off-screen explorer speed at full resolution: in-place updates vs re-adding meshes.

The 5-panel view (identity | input | output | ground truth | heatmap) of 12,272-vertex
meshes at 1600x400 is stepped through ``--frames`` frames, each rendered and read back as
an image, two ways, one after the other in this process:

- ``in place``: what the explorer does, new coordinates written into the existing meshes
  (``mesh.points[:] = ...``) and new scalars into the heatmap;
- ``re-add``: every moving panel's actor removed and a new mesh added for each frame.

Then the time to export a 120-frame turntable MP4 of one frame, and the off-screen
frame-0 figure (``sst-view ... --out f.png --frames 0`` through :func:`sst_viewer.app.open_viewer`,
shipped model, empty cache) of a 240-frame sequence against an 8-frame one, measured
round-robin in this process: frames are transferred only when drawn, so the two should
take about as long.  The data is the demo's
(``sst_core.demo.ensure_demo``) or, with ``--sample``, a 12,272-vertex walk exported
here; the "output" is the ground truth plus a smooth 20 mm field (rendering speed does
not depend on the values)::

    python bench/bench_viewer.py --frames 20 --repeats 3
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pyvista as pv
from harness import Row, machine, measure, table

from sst_viewer import app, export, state
from sst_viewer.config import ViewerConfig
from sst_viewer.heatmap import ABOVE_COLOR, CMAP
from sst_viewer.loader import ViewerData, load_inputs
from sst_viewer.panels import COLORS
from sst_viewer.scene import Explorer


def load(sample: bool) -> ViewerData:
    """The demo (or an exported walk) with a stand-in output."""
    from sst_core.demo import ensure_demo, export_example

    if sample:
        root = Path(tempfile.mkdtemp()) / "walk"
        paths = export_example(root, "train_03", "walk", "val_heavy", frames=30)
    else:
        paths = ensure_demo()
    inputs = load_inputs(paths.identity, paths.seq, paths.gt)
    everything = list(range(inputs.n_frames))
    gt = inputs.gt.take(everything)
    return ViewerData.from_arrays(inputs.identity, inputs.poses.take(everything),
                                  {"sst": gt + 0.02 * np.sin(9.0 * gt)}, gt, inputs.faces)


def in_place(explorer: Explorer, frames: int):
    def run():
        for t in range(frames):
            explorer.apply(lambda s, t=t: state.seek(s, t % s.n_frames))
            explorer.image()

    return run


def re_add(explorer: Explorer, frames: int):
    """The naive loop: remove and re-add each moving panel's mesh every frame."""
    faces = explorer.meshes["output:sst"].faces
    plotter = explorer.plotter

    def run():
        for t in range(frames):
            t %= explorer.state.n_frames
            for panel in explorer.panels:
                if panel.static:
                    continue
                plotter.subplot(*explorer.layout.cells[panel.key])
                plotter.remove_actor(explorer.actors[panel.key], render=False)
                mesh = pv.PolyData(panel.verts.get(t) + explorer.shift(t), faces)
                if panel.dist is not None:
                    mesh["distance_mm"] = panel.dist.get(t)
                    actor = plotter.add_mesh(
                        mesh, scalars="distance_mm", cmap=CMAP, clim=(0, explorer.clim),
                        above_color=ABOVE_COLOR, show_scalar_bar=False, smooth_shading=True,
                        reset_camera=False, render=False,
                    )
                else:
                    actor = plotter.add_mesh(
                        mesh, color=COLORS[panel.kind], smooth_shading=True, reset_camera=False,
                        render=False,
                    )
                explorer.actors[panel.key] = actor
            explorer.image()

    return run


def frame0_figures(root: Path, lengths: tuple, repeats: int) -> dict:
    """Seconds for the off-screen frame-0 figure of each sequence length, round-robin."""
    import shutil

    from harness import measure_interleaved

    from sst_core.demo import DemoPaths, export_example

    clip = export_example(root / "walk", "train_03", "walk", "val_heavy")
    names = sorted(p.name for p in clip.seq.iterdir())
    runs = {}
    for n in lengths:
        # the walk cycled to n frames: no clip is 240 frames long
        paths = DemoPaths.of(root / f"walk{n}")
        for part in ("seq", "gt"):
            (paths.root / part).mkdir(parents=True)
            for t in range(n):
                shutil.copy(getattr(clip, part) / names[t % len(names)],
                            paths.root / part / f"frame_{t:04d}.ply")
        shutil.copy(clip.identity, paths.identity)
        count = len(list(paths.seq.iterdir()))

        def run(paths=paths, n=n):
            with tempfile.TemporaryDirectory() as tmp:  # an empty cache every time
                app.open_viewer(paths.identity, paths.seq, paths.gt, cache_dir=tmp,
                                outputs=app.Outputs(figure=Path(tmp) / "f.png", frames="0"),
                                config=ViewerConfig(window_size=(1600, 400)))

        runs[f"{count} frames"] = run
    return measure_interleaved(runs, warmup=1, repeats=repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--turntable-frames", type=int, default=120)
    parser.add_argument("--sample", action="store_true", help="an exported walk, not the demo")
    parser.add_argument("--long", type=int, default=240, help="frames of the long sequence")
    args = parser.parse_args()

    data = load(args.sample)
    print(machine())
    print(f"{data.n_vertices:,} vertices, {data.n_frames} frames, 1600x400, 5 panels, "
          f"{args.frames} frames per run, median of {args.repeats}")
    rows = []
    for name, make in (("in place", in_place), ("re-add", re_add)):
        explorer = Explorer(data, ViewerConfig(window_size=(1600, 400)), off_screen=True)
        rows.append(Row(name, measure(make(explorer, args.frames), 1, args.repeats), args.frames))
        explorer.close()
    print(table(rows, baseline="re-add"))
    print(f"in place / re-add: {rows[0].rate / rows[1].rate:.2f}x frames/s")

    explorer = Explorer(data, ViewerConfig(window_size=(1600, 400)), off_screen=True)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        written = export.export_video(
            explorer, Path(tmp) / "turntable.mp4", turntable=True,
            n_frames=args.turntable_frames, progress=False,
        )
        seconds = time.perf_counter() - start
    explorer.close()
    print(f"turntable export: {written.n_frames} frames {written.size[0]}x{written.size[1]} "
          f"MP4 in {seconds:.1f} s ({written.n_frames / seconds:.1f} frames/s, decode check "
          "included)")

    with tempfile.TemporaryDirectory() as tmp:
        seconds = frame0_figures(Path(tmp), (8, args.long), args.repeats)
    (short, s_short), (long, s_long) = seconds.items()
    print(f"off-screen frame-0 figure, shipped model, empty cache: {short} {s_short:.2f} s, "
          f"{long} {s_long:.2f} s; {long} / {short}: {s_long / s_short:.2f}x (target <= 1.5x)")


if __name__ == "__main__":
    main()
