"""What ``sst-view`` does, as functions: load, run the model, then a window or files.

:func:`open_viewer` is the one entry point for given inputs; :func:`run_demo` builds the
embedded example and shows it the same way, or, where there is no display, writes the
figure and a turntable instead.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from sst_core.errors import InputError
from sst_viewer import backend, export, window
from sst_viewer import state as playback
from sst_viewer.config import ViewerConfig
from sst_viewer.loader import ViewerData, load_inputs, model_transfer_fn, run_transfer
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
        if self.frames is not None:
            export.parse_frames(self.frames, n_frames)
        if self.frame is not None and not 0 <= self.frame < n_frames:
            raise InputError(None, f"--frame {self.frame} outside the sequence's 0..{n_frames - 1}")

    @property
    def any(self) -> bool:
        """Whether there is anything to write."""
        return any(p is not None for p in (self.figure, self.turntable, self.video))


def load_model(checkpoint=None):
    """The model of ``checkpoint``, else the shipped one."""
    from sst_core.checkpoint import load_checkpoint
    from sst_core.transfer import load_pretrained

    return load_checkpoint(checkpoint) if checkpoint else load_pretrained()


def write_outputs(explorer: Explorer, outputs: Outputs) -> list:
    """Write every file of ``outputs`` from one off-screen explorer; returns what was written."""
    n = explorer.state.n_frames
    outputs.check(n)
    frame = n // 2 if outputs.frame is None else outputs.frame
    explorer.apply(lambda s: playback.seek(s, frame))
    written = []
    if outputs.figure is not None:
        frames = outputs.frames or ",".join(str(f) for f in sorted({0, n // 2, n - 1}))
        written.append(
            export.save_figure(
                explorer, export.parse_frames(frames, n), outputs.figure, force=outputs.force
            )
        )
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


def open_viewer(
    identity,
    seq_dir,
    gt_dir=None,
    *,
    checkpoint=None,
    config: ViewerConfig = ViewerConfig(),
    outputs: Outputs = Outputs(),
    cache_dir=None,
    batch_size: int = 8,
) -> list:
    """Load, transfer (cached), then write ``outputs`` off-screen or open the window.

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
    if not outputs.any:
        backend.prepare(off_screen=False)
    inputs = load_inputs(identity, seq_dir, gt_dir)
    outputs.check(len(inputs.poses))
    model = load_model(checkpoint)
    transfer_fn = model_transfer_fn(model, inputs.faces, batch_size)
    output = run_transfer(inputs, transfer_fn, model.fingerprint, cache_dir)
    return show_or_write(ViewerData.from_inputs(inputs, output), config, outputs)


def show_or_write(data, config: ViewerConfig, outputs: Outputs) -> list:
    """The window for ``data`` or, when ``outputs`` names files, those files."""
    explorer = Explorer(data, config, off_screen=outputs.any)
    try:
        if outputs.any:
            return write_outputs(explorer, outputs)
        window.show(explorer)
        return []
    finally:
        explorer.close()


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
    if not backend.has_display():
        out_dir = Path(out_dir)
        figure, turntable = out_dir / "figure.png", out_dir / "turntable.mp4"
        print(
            f"sst-view: no display (DISPLAY is not set); writing {figure} and {turntable}",
            file=sys.stderr,
        )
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
