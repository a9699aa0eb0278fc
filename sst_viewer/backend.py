"""Which VTK render window to use: the X window on a display, EGL without one.

VTK's default probes X first and warns when there is no display before falling back; with
no ``DISPLAY``, asking for ``vtkEGLRenderWindow`` up front skips the probe (tested here:
it renders through Mesa's llvmpipe).  Under Xvfb ``DISPLAY`` is set and nothing is
changed, so the desktop window is a real X window.  This must run before the first
render window is made.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os


class NoDisplayError(RuntimeError):
    """A desktop window was asked for where there is no display."""


def has_display() -> bool:
    """Whether an X (or Wayland) display is set for this process."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@functools.lru_cache(maxsize=8)
def _x_answers(display: str) -> bool:
    # The connection is left open for the life of the process, never closed: an X server
    # with no other client (a bare Xvfb) resets when its last client leaves, and VTK
    # connecting during that reset gets "bad X server connection" (seen in CI).
    library = ctypes.util.find_library("X11")
    if library is None:
        return True  # nothing to ask with; let VTK try
    x11 = ctypes.CDLL(library)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    return bool(x11.XOpenDisplay(display.encode()))


def display_answers() -> bool:
    """Whether the X server named by ``DISPLAY`` takes a client (true under Wayland alone).

    VTK given a ``DISPLAY`` whose server is gone only warns "bad X server connection",
    opens no window and returns as if the user had closed it.
    """
    display = os.environ.get("DISPLAY")
    if not display:
        return bool(os.environ.get("WAYLAND_DISPLAY"))
    return _x_answers(display)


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
        If a window is asked for and there is no display, or its X server does not answer.
    """
    if off_screen and force:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
        return
    if has_display() and display_answers():
        return
    if not off_screen:
        if has_display():
            raise NoDisplayError(
                f"cannot open display {os.environ.get('DISPLAY')!r} (is its X server "
                "running?); use --offscreen")
        raise NoDisplayError("no display (DISPLAY is not set); use --offscreen")
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
