"""``--explore`` responsiveness: slider release to the updated frame, at 12,272 vertices.

What the window does when a phenotype slider is released, timed stage by stage on the
shipped model and the demo's source, motion and target (frame 30 of 60), the released
parameter alternating between two values so every repeat builds a new body:

- ``body build``: the anny rest shape and neutral pose of the new identity, and its
  ground truth at the current frame (:meth:`sst_viewer.explore.ExploreSession.data`);
- ``transfer``: the identity's modulations and the model on the current frame;
- ``redraw``: the error, stats and normals of that frame, written into the existing panels
  (:meth:`sst_viewer.scene.Explorer.set_data`) and rendered off-screen at 1920x540, the
  window's default size (the render read back as an image, as a screenshot would).

In the window the first two run in the rebuild thread, so the interface never waits for
them; the sum is how long the old body stays on screen::

    python bench/bench_explore.py --repeats 5
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from harness import machine

from sst_viewer import backend
from sst_viewer import state as playback
from sst_viewer.config import ViewerConfig
from sst_viewer.explore import ExploreSession, ExploreSpec
from sst_viewer.explore_window import with_controls
from sst_viewer.layout import grid
from sst_viewer.methods import load_model
from sst_viewer.scene import Explorer

FRAME = 30
TARGET_S = 0.5


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--key", default="weight")
    args = p.parse_args()
    backend.prepare(off_screen=True)
    session = ExploreSession(load_model())
    spec = ExploreSpec()
    data = session.data(spec)
    data.ensure([FRAME])
    layout = with_controls(grid(["sst"], True, True))
    explorer = Explorer(data, ViewerConfig(timeline=True), off_screen=True, layout=layout)
    explorer.apply(lambda s: playback.seek(s, FRAME))
    times = {"body build": [], "transfer": [], "redraw": []}
    values = (0.3, 0.7)
    for i in range(args.repeats + 1):  # the first is a warm-up
        shape = spec.shape.with_value(args.key, values[i % 2])
        t0 = time.perf_counter()
        new = session.data(dataclasses.replace(spec, shape=shape))
        new.inputs.gt.ensure([FRAME])
        t1 = time.perf_counter()
        new.methods[0].verts.ensure([FRAME])
        t2 = time.perf_counter()
        explorer.set_data(new)
        explorer.image()
        t3 = time.perf_counter()
        if i:
            for name, s in zip(times, (t1 - t0, t2 - t1, t3 - t2)):
                times[name].append(s)
    explorer.close()
    medians = {k: statistics.median(v) for k, v in times.items()}
    total = sum(medians.values())
    lines = [
        f"slider release to updated frame, {data.n_vertices:,} vertices, shipped model, "
        f"{spec.source} {spec.motion} frame {FRAME}, {args.key} alternating "
        f"{values[0]}/{values[1]}, median of {args.repeats}",
        *(f"  {k:<11} {v:6.3f} s" for k, v in medians.items()),
        f"  {'total':<11} {total:6.3f} s  (target <= {TARGET_S} s: "
        f"{'met' if total <= TARGET_S else 'NOT met'})",
        machine(),
    ]
    print("\n".join(lines))


if __name__ == "__main__":
    main()
