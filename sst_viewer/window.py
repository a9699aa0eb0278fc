"""The interactive controls: keys, frame slider, playback timer, clicks and the poll timer.

Each control only changes the explorer's :class:`~sst_viewer.state.PlaybackState` (or asks
for a view action) and the scene redraws; the timer is re-armed when the rate changes.  The
handlers are plain methods, so the tests call them on an off-screen explorer, and
:meth:`Controls.attach` wires the very same methods to VTK's events.

Frames are computed by a :class:`~sst_viewer.frames.worker.Filler` thread; a second timer
polls it (:data:`POLL_MS`) and redraws what arrived.  Playback onto a frame that is not
computed yet stays where it is and asks the worker for that frame first; nothing on the
main thread waits for the model.
"""

from __future__ import annotations

import os

from sst_viewer import keys, state
from sst_viewer.backend import NoDisplayError
from sst_viewer.state import PlaybackState

CLICK_SLOP_PX = 4  # a press and release farther apart than this is a camera drag
POLL_MS = 150  # how often the window takes in frames the worker computed


class Controls:
    """Keys, slider, timer and clicking for one :class:`~sst_viewer.scene.Explorer`.

    Parameters
    ----------
    explorer : Explorer
        The scene to drive.
    slider : bool
        Add the frame slider (under the identity panel).
    filler : Filler, optional
        The worker computing frames; without one every frame is taken as it is.
    """

    def __init__(self, explorer, slider: bool = True, filler=None):
        self.explorer = explorer
        self.plotter = explorer.plotter
        self.filler = filler
        self.timer_id = None
        self.poll_id = None
        self.slider = None
        self._press = None
        if filler is not None:
            explorer.on_missing = filler.request
        if slider and explorer.state.n_frames > 1:
            self.plotter.subplot(*explorer.layout.cells["identity"])
            self.slider = self.plotter.add_slider_widget(
                self.on_slider,
                rng=(0, explorer.state.n_frames - 1),
                value=explorer.state.frame,
                title="frame",
                pointa=(0.08, 0.1),
                pointb=(0.92, 0.1),
                fmt="%.0f",
                interaction_event="always",
                style="modern",
                title_height=0.025,
                color="#404040",
            )
            self.slider.KeyPressActivationOff()  # VTK's "i" would switch it off
        explorer.add_listener(self.on_state_change)

    # -- handlers (called by VTK events, or directly by tests) -----------------------

    def on_key(self, keysym: str) -> bool:
        """A key press; ``False`` when it is not one of ours."""
        handled = keys.handle_key(self.explorer, keysym)
        if handled:
            self.explorer.render()
        return handled

    def on_slider(self, value: float) -> None:
        """The slider moved to ``value``: scrub there (playback keeps its play flag)."""
        frame = int(round(value))
        if frame != self.explorer.state.frame:
            self.explorer.apply(lambda s: state.seek(s, frame))
            self.explorer.render()

    def on_timer(self, *_, timer_id: int | None = None) -> None:
        """A timer event: the poll timer's, or a playback tick.

        ``timer_id`` is the event's call data; without it the interactor is asked (which
        an X interactor answers with 0 outside its own timer handling).
        """
        if timer_id is None:
            timer_id = self.plotter.iren.interactor.GetTimerEventId()
        if self.poll_id is not None and timer_id == self.poll_id:
            self.on_poll()
            return
        self.on_tick()

    def on_tick(self) -> None:
        """One playback step: advance when playing, once the next frame is computed."""
        ex = self.explorer
        if not ex.state.playing:
            return
        nxt = state.tick(ex.state)
        if nxt.frame != ex.state.frame and not ex.frame_ready(nxt.frame):
            if self.filler is not None:
                self.filler.request(nxt.frame)  # wait for that frame alone
            return
        ex.apply(lambda _: nxt)
        ex.render()

    def on_poll(self) -> None:
        """Take in what the worker computed since the last poll and redraw if anything."""
        progress = self.filler.progress if self.filler is not None else None
        if self.explorer.poll(progress):
            self.explorer.render()

    def on_click(self, x: float, y: float):
        """A click (not a drag) at ``(x, y)``: jump there on the timeline, else pick a vertex.

        Returns
        -------
        int or PickInfo or None
            The frame jumped to, the vertex picked, or ``None``.
        """
        frame = self.explorer.timeline_frame(x, y)
        if frame is not None:
            self.explorer.apply(lambda s: state.seek(s, frame))
            self.explorer.render()
            return frame
        info = self.explorer.pick(x, y)
        self.explorer.render()
        return info

    def on_state_change(self, old: PlaybackState, new: PlaybackState) -> None:
        """Keep the slider on the frame and the timer at the rate."""
        if self.slider is not None and old.frame != new.frame:
            self.slider.GetRepresentation().SetValue(new.frame)
        if self.timer_id is not None and old.fps != new.fps:
            self._arm_timer()

    # -- wiring ---------------------------------------------------------------------

    def _arm_timer(self) -> None:
        iren = self.plotter.iren
        if self.timer_id is not None:
            iren.destroy_timer(self.timer_id)
        fps = self.explorer.state.fps
        self.timer_id = iren.create_timer(max(1, round(1000 / fps)), repeating=True)

    def attach(self) -> None:
        """Connect the handlers to the plotter's interactor events and start the timer."""
        iren = self.plotter.iren
        for sym, *_ in keys.BINDINGS:
            iren.add_key_event(sym, lambda sym=sym: self.on_key(sym))
        iren.interactor.AddObserver("TimerEvent", _with_timer_id(self.on_timer))
        iren.add_observer("LeftButtonPressEvent", self._on_press)
        iren.add_observer("LeftButtonReleaseEvent", self._on_release)
        self._arm_timer()
        if self.filler is not None:
            self.poll_id = iren.create_timer(POLL_MS, repeating=True)

    def stop(self) -> None:
        """Stop the background work (the worker, after its current batch)."""
        if self.filler is not None:
            self.filler.stop()

    def _on_press(self, *_) -> None:
        self._press = self.plotter.iren.get_event_position()

    def _on_release(self, *_) -> None:
        if self._press is None:
            return
        x, y = self.plotter.iren.get_event_position()
        px, py = self._press
        self._press = None
        if abs(x - px) <= CLICK_SLOP_PX and abs(y - py) <= CLICK_SLOP_PX:
            self.on_click(x, y)


def _with_timer_id(handler):
    """A VTK observer passing a TimerEvent's timer id (its call data) to ``handler``."""
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.util.vtkConstants import VTK_INT

    @calldata_type(VTK_INT)
    def observer(_obj, _event, timer_id=None):  # None: an event invoked without data
        handler(timer_id=timer_id)

    return observer


def show(explorer, filler=None, controls=None) -> None:
    """Open the window with every control and block until it is closed (``q``).

    ``filler`` (started here) computes the remaining frames meanwhile; it is stopped
    after its current batch when the window closes, or on Ctrl-C.  ``controls`` (made
    with that filler) replaces the default :class:`Controls`, e.g. ``--explore``'s.
    """
    controls = controls or Controls(explorer, filler=filler)
    controls.attach()
    if controls.filler is not None:
        controls.filler.start()
    try:
        explorer.plotter.show(auto_close=False)
        _check_shown(explorer.plotter.ren_win)
    finally:
        controls.stop()
        explorer.close()


def _check_shown(render_window) -> None:
    """Raise where VTK fell back to an off-screen window, so none was ever shown.

    An X server that refuses VTK's connection (gone, or resetting as its last client
    left) makes VTK warn "bad X server connection", render into EGL and return at once.
    """
    if any(render_window.IsA(kind) for kind in ("vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow")):
        display = os.environ.get("DISPLAY")
        raise NoDisplayError(f"display {display!r} refused the window (VTK: bad X server "
                             "connection); use --offscreen")
