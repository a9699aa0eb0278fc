"""Which VTK render window to use: the X window on a display, EGL without one.

VTK's default probes X first and warns when there is no display before falling back; with
no ``DISPLAY``, asking for ``vtkEGLRenderWindow`` up front skips the probe (tested here:
it renders through Mesa's llvmpipe).  Under Xvfb ``DISPLAY`` is set and nothing is
changed, so the desktop window is a real X window.  This must run before the first
render window is made.
"""

from __future__ import annotations

import os


class NoDisplayError(RuntimeError):
    """A desktop window was asked for where there is no display."""


def has_display() -> bool:
    """Whether an X (or Wayland) display is set for this process."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def prepare(off_screen: bool, force: bool = False) -> None:
    """Choose the render window for the plotters made after this call.

    Parameters
    ----------
    off_screen : bool
        Render into an image rather than a window.
    force : bool
        Render through EGL even where a display is set (``--offscreen``): nothing talks
        to the X server, e.g. over a slow forwarded display.

    Raises
    ------
    NoDisplayError
        If a window is asked for and there is no display.
    """
    if off_screen and force:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
        return
    if has_display():
        return
    if not off_screen:
        raise NoDisplayError("no display (DISPLAY is not set); use --offscreen")
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
