"""The viewer's one configuration dataclass; the command line overrides its fields."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ViewerConfig:
    """How the explorer looks and plays.

    Attributes
    ----------
    window_size : tuple of int
        Window (or off-screen image) size in pixels, ``(width, height)`` for the whole row
        of panels.
    clim : float or None
        Top of the heatmap's colour range in mm; ``None``: the sequence's default (see
        :func:`sst_viewer.heatmap.default_clim`).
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

    window_size: tuple = (1600, 400)
    clim: float | None = None
    fps: int = 30
    loop: bool = True
    follow: bool = True
    screenshot_dir: str = "."
