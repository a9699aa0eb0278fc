"""The viewer's one configuration dataclass; the command line overrides its fields."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ViewerConfig:
    """How the explorer looks and plays.

    Attributes
    ----------
    window_size : tuple of int or None
        Window (or off-screen image) size in pixels, ``(width, height)`` for the whole
        grid; ``None``: 320 x 400 per panel plus the timeline strip
        (:meth:`sst_viewer.layout.Layout.default_size`).
    clim : float or None
        Top of the shared colour range in mm; ``None``: the default rule over the frames
        computed so far (see :func:`sst_viewer.heatmap.default_clim`).
    timeline : bool
        Show the error timeline across the bottom (the window always does).
    fps : int
        Playback rate.
    loop : bool
        Wrap around at the end of the sequence.
    follow : bool
        Keep every body centred in its panel: each frame is shifted horizontally by the
        input's centroid (the same shift for input, output and ground truth), so a walk
        does not leave the view.  Only the display moves; errors and picked coordinates
        are those of the files.
    screenshot_dir : str
        Where the screenshot key (g) writes ``sst-view_frame_NNNN.png``.
    """

    window_size: tuple | None = None
    clim: float | None = None
    timeline: bool = False
    fps: int = 30
    loop: bool = True
    follow: bool = True
    screenshot_dir: str = "."
