"""The interactive controls: keys, frame slider, playback timer and vertex clicking.

Each control only changes the explorer's :class:`~sst_viewer.state.PlaybackState` (or asks
for a view action) and the scene redraws; the timer is re-armed when the rate changes.  The
handlers are plain methods, so the tests call them on an off-screen explorer, and
:meth:`Controls.attach` wires the very same methods to VTK's events.
"""

from __future__ import annotations

from sst_viewer import keys, state
from sst_viewer.state import PlaybackState

CLICK_SLOP_PX = 4  # a press and release farther apart than this is a camera drag


class Controls:
    """Keys, slider, timer and clicking for one :class:`~sst_viewer.scene.Explorer`.

    Parameters
    ----------
    explorer : Explorer
        The scene to drive.
    slider : bool
        Add the frame slider (under the identity panel).
    """

    def __init__(self, explorer, slider: bool = True):
        self.explorer = explorer
        self.plotter = explorer.plotter
        self.timer_id = None
        self.slider = None
        self._press = None
        if slider and explorer.state.n_frames > 1:
            self.plotter.subplot(0, 0)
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

    def on_timer(self, *_) -> None:
        """One timer tick: advance when playing."""
        if self.explorer.state.playing:
            self.explorer.apply(state.tick)
            self.explorer.render()

    def on_click(self, x: float, y: float):
        """A click (not a drag) at display position ``(x, y)``: pick the vertex there."""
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
        iren.add_observer("TimerEvent", self.on_timer)
        iren.add_observer("LeftButtonPressEvent", self._on_press)
        iren.add_observer("LeftButtonReleaseEvent", self._on_release)
        self._arm_timer()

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


def show(explorer) -> None:
    """Open the window with every control and block until it is closed (``q``)."""
    controls = Controls(explorer)
    controls.attach()
    explorer.plotter.show(auto_close=False)
    explorer.close()
