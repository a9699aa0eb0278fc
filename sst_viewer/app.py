"""What ``sst-view`` does, as functions: load, then a window or files, frames as needed.

:func:`open_viewer` is the one entry point for given inputs; :func:`run_demo` builds the
embedded example and shows it the same way, or, where there is no display, writes the
figure and a turntable instead.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import textwrap
from pathlib import Path

from sst_core.errors import InputError
from sst_viewer import backend, export, window
from sst_viewer import state as playback
from sst_viewer.config import ViewerConfig
from sst_viewer.frames.worker import Filler
from sst_viewer.loader import ViewerData, load_inputs
from sst_viewer.methods import DEFAULT_NAME, MethodSpec, method_track
from sst_viewer.scene import Explorer

DEMO_OUT = Path("sst-view-demo")


@dataclasses.dataclass(frozen=True)
class Outputs:
    """Files to write instead of (or, with none, rather than) opening a window.

    Attributes
    ----------
    figure : Path or None
        Comparison figure (``.png``) of ``frames``.
    frames : str or None
        Comma-separated frame indices for the figure; first, middle and last by default.
    turntable : Path or None
        Orbit of ``frame`` (``.mp4`` or ``.gif``).
    turntable_frames : int
        Frames in the orbit.
    video : Path or None
        The whole playback (``.mp4`` or ``.gif``).
    frame : int or None
        The current frame for the turntable; the middle one when ``None``.
    force : bool
        Overwrite existing files.
    """

    figure: Path | None = None
    frames: str | None = None
    turntable: Path | None = None
    turntable_frames: int = export.TURNTABLE_FRAMES
    video: Path | None = None
    frame: int | None = None
    force: bool = False

    def check(self, n_frames: int | None = None) -> None:
        """Refuse bad suffixes, existing files (without ``force``) and frames out of range.

        Called before any work, and again with ``n_frames`` once the inputs are read but
        before the model runs.
        """
        if self.figure is not None:
            export.check_target(self.figure, self.force, (".png",))
        for path in (self.turntable, self.video):
            if path is not None:
                export.check_target(path, self.force)
        if n_frames is None:
            return
        figure_frames(self.frames, n_frames)
        if self.frame is not None and not 0 <= self.frame < n_frames:
            raise InputError(None, f"--frame {self.frame} outside the sequence's 0..{n_frames - 1}")

    @property
    def any(self) -> bool:
        """Whether there is anything to write."""
        return any(p is not None for p in (self.figure, self.turntable, self.video))

    def needed_frames(self, n_frames: int) -> list:
        """The frames these files draw: only those are read and transferred."""
        frames = set()
        if self.figure is not None:
            frames.update(figure_frames(self.frames, n_frames))
        if self.turntable is not None:
            frames.add(current_frame(self.frame, n_frames))
        if self.video is not None:
            frames.update(range(n_frames))
        return sorted(frames)


def figure_frames(text: str | None, n_frames: int) -> list:
    """The figure's frames: ``text`` (``"0,30,60"``), else first, middle and last."""
    text = text or ",".join(str(f) for f in sorted({0, n_frames // 2, n_frames - 1}))
    return export.parse_frames(text, n_frames)


def current_frame(frame: int | None, n_frames: int) -> int:
    """The turntable's frame: ``frame``, else the middle one."""
    return n_frames // 2 if frame is None else frame


def write_outputs(explorer: Explorer, outputs: Outputs) -> list:
    """Write every file of ``outputs`` from one off-screen explorer; returns what was written."""
    n = explorer.state.n_frames
    outputs.check(n)
    written = []
    if outputs.figure is not None:  # its own frames alone are computed and drawn
        written.append(export.save_figure(
            explorer, figure_frames(outputs.frames, n), outputs.figure, force=outputs.force
        ))
    if outputs.turntable is not None or outputs.video is not None:
        explorer.apply(lambda s: playback.seek(s, current_frame(outputs.frame, n)))
    if outputs.turntable is not None:
        written.append(
            export.export_video(
                explorer,
                outputs.turntable,
                turntable=True,
                n_frames=outputs.turntable_frames,
                force=outputs.force,
            )
        )
    if outputs.video is not None:
        written.append(export.export_video(explorer, outputs.video, force=outputs.force))
    for w in written:
        frames = f"{w.n_frames} frames, " if w.n_frames > 1 else ""
        print(f"sst-view: wrote {w.path} ({frames}{w.size[0]}x{w.size[1]})", file=sys.stderr)
    return written


def load_data(identity, seq_dir, gt_dir=None, *, methods=(), cache_dir=None,
              batch_size: int = 8, up: str | None = None) -> ViewerData:
    """Inputs and one lazy track per method; nothing is read or transferred yet.

    ``methods`` are :class:`~sst_viewer.methods.MethodSpec`; none: the shipped model.
    ``up``: the files' up axis (:func:`~sst_viewer.loader.load_inputs`).
    """
    inputs = load_inputs(identity, seq_dir, gt_dir, up=up)
    specs = list(methods) or [MethodSpec(DEFAULT_NAME)]
    tracks = tuple(
        method_track(spec, inputs, cache_dir=cache_dir, batch_size=batch_size) for spec in specs
    )
    return ViewerData(inputs, tracks)


def open_viewer(
    identity,
    seq_dir,
    gt_dir=None,
    *,
    methods=(),
    config: ViewerConfig = ViewerConfig(),
    outputs: Outputs = Outputs(),
    cache_dir=None,
    batch_size: int = 8,
    force_offscreen: bool = False,
    up: str | None = None,
) -> list:
    """Write ``outputs`` off-screen (only their frames computed) or open the window.

    The window opens as soon as frame 0 is computed and fills in the rest in the
    background.  ``force_offscreen`` renders without the display even where one is set.
    ``up``: the files' up axis, ``"y"`` or ``"z"``, ``None`` to decide it from them.

    Returns
    -------
    list of Written
        The files written; empty when the window was shown.

    Raises
    ------
    sst_core.errors.InputError
        Bad inputs or an existing output without ``force``.
    backend.NoDisplayError
        A window was wanted where there is no display.
    """
    # fail before the model runs, not after
    outputs.check()
    backend.prepare(off_screen=outputs.any, force=force_offscreen)
    data = load_data(identity, seq_dir, gt_dir, methods=methods, cache_dir=cache_dir,
                     batch_size=batch_size, up=up)
    outputs.check(data.n_frames)
    if outputs.any:
        data.ensure(outputs.needed_frames(data.n_frames))
        explorer = Explorer(data, config, off_screen=True)
        try:
            return write_outputs(explorer, outputs)
        finally:
            explorer.close()
    open_window(data, config, batch_size)
    return []


def open_window(data: ViewerData, config: ViewerConfig, batch_size: int = 8, *,
                layout=None, controls=None) -> None:
    """The window on frame 0; the worker computes the other frames while it is open.

    Every input frame is read first, so the camera fits the whole sequence.  ``layout``
    and ``controls(explorer, filler)`` replace the default grid and
    :class:`~sst_viewer.window.Controls` (``--explore`` adds its sliders so).
    """
    everything = range(data.n_frames)
    for array in (data.inputs.poses, data.pose_normals, data.inputs.gt, data.gt_normals):
        if array is not None:
            array.ensure(everything)
    data.ensure([0])
    config = dataclasses.replace(config, timeline=True)
    explorer = Explorer(data, config, off_screen=False, wait=False, layout=layout)
    filler = Filler(data.arrays, batch_size)
    window.show(explorer, filler, controls and controls(explorer, filler))


def open_explorer(
    spec,
    *,
    checkpoint=None,
    sweep=None,
    config: ViewerConfig = ViewerConfig(),
    outputs: Outputs = Outputs(),
    batch_size: int = 8,
    force_offscreen: bool = False,
) -> list:
    """``--explore``: the target is an anny body built from ``spec`` (an ``ExploreSpec``).

    With ``sweep`` (a :class:`~sst_viewer.sweep.Sweep`) writes the sweep figure
    ``outputs.figure`` and its CSV at the one frame of ``outputs.frames`` (default: the
    middle); else ``outputs`` as :func:`open_viewer` does, or the window with sliders.
    Every file and frame is checked before the model is loaded.

    Returns
    -------
    list
        :class:`~sst_viewer.sweep.SweepResult` or :class:`~sst_viewer.export.Written`;
        empty when the window was shown.
    """
    from sst_viewer import explore
    from sst_viewer import sweep as sweeps

    n_frames = explore.clip_frames(spec.motion)
    if sweep is not None:
        sweeps.check_outputs(outputs.figure, outputs.force)
        frames = export.parse_frames(outputs.frames, n_frames) if outputs.frames else [
            n_frames // 2]
        if len(frames) != 1:
            raise InputError(None, f"--sweep draws one frame, got --frames {outputs.frames}")
    else:
        outputs.check(n_frames)
    backend.prepare(off_screen=outputs.any or sweep is not None, force=force_offscreen)
    from sst_viewer.methods import load_model

    session = explore.ExploreSession(load_model(checkpoint), batch_size)
    if sweep is not None:
        return [sweeps.run_sweep(session, spec, sweep, frames[0], outputs.figure,
                                 config=config, force=outputs.force)]
    data = session.data(spec)
    if outputs.any:
        data.ensure(outputs.needed_frames(data.n_frames))
        explorer = Explorer(data, config, off_screen=True)
        explorer.set_caption(textwrap.fill(spec.readout(), 44))
        try:
            return write_outputs(explorer, outputs)
        finally:
            explorer.close()
    from sst_viewer.explore_window import ExploreControls, with_controls
    from sst_viewer.layout import grid

    open_window(data, config, batch_size,
                layout=with_controls(grid([m.name for m in data.methods], True, True)),
                controls=lambda ex, filler: ExploreControls(ex, session, spec, filler))
    return []


def run_demo(
    *,
    config: ViewerConfig = ViewerConfig(),
    out_dir=DEMO_OUT,
    force: bool = False,
    cache_dir=None,
) -> list:
    """The embedded example: unseen identity, held-out motion, shipped model.

    Builds the example once (cached), then opens the window; where there is no display it
    says so and writes ``out_dir/figure.png`` and ``out_dir/turntable.mp4`` instead.
    Existing files there are kept unless ``force``.
    """
    from sst_core.demo import ensure_demo

    paths = ensure_demo()
    outputs = Outputs()
    if not (backend.has_display() and backend.display_answers()):
        out_dir = Path(out_dir)
        figure, turntable = out_dir / "figure.png", out_dir / "turntable.mp4"
        why = ("no display (DISPLAY is not set)" if not backend.has_display() else
               f"display {os.environ.get('DISPLAY')!r} does not answer")
        print(f"sst-view: {why}; writing {figure} and {turntable}", file=sys.stderr)
        keep = [p for p in (figure, turntable) if p.exists() and not force]
        for p in keep:
            print(f"sst-view: kept existing {p} (pass --force to rewrite it)", file=sys.stderr)
        outputs = Outputs(
            figure=None if figure in keep else figure,
            turntable=None if turntable in keep else turntable,
            force=force,
        )
        if not outputs.any:
            return []
    return open_viewer(
        paths.identity, paths.seq, paths.gt, config=config, outputs=outputs, cache_dir=cache_dir
    )
