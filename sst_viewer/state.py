"""Playback state as data: key presses, the slider, the timer and video export only change it.

Every function here is pure: it takes a :class:`PlaybackState` and returns a new one, so the
window, the off-screen renderer and the tests drive the same transitions.
"""

from __future__ import annotations

import dataclasses

FPS_STEPS = (1, 2, 5, 10, 15, 24, 30, 60)


@dataclasses.dataclass(frozen=True)
class PlaybackState:
    """Where playback is.

    Attributes
    ----------
    frame : int
        Current frame index in ``[0, n_frames)``.
    playing : bool
        Whether the timer advances the frame.
    fps : int
        Playback rate in frames per second; one of :data:`FPS_STEPS` after a change.
    loop : bool
        Wrap to the first frame after the last one (else stop there).
    n_frames : int
        Length of the sequence.

    Examples
    --------
    >>> s = PlaybackState(n_frames=3)
    >>> step(s, 5).frame
    2
    >>> tick(PlaybackState(frame=2, playing=True, n_frames=3)).frame
    0
    """

    frame: int = 0
    playing: bool = False
    fps: int = 30
    loop: bool = True
    n_frames: int = 1

    def __post_init__(self):
        if self.n_frames < 1:
            raise ValueError(f"n_frames must be at least 1, got {self.n_frames}")
        if not 0 <= self.frame < self.n_frames:
            raise ValueError(f"frame {self.frame} outside [0, {self.n_frames})")
        if self.fps < 1:
            raise ValueError(f"fps must be at least 1, got {self.fps}")


def seek(state: PlaybackState, frame: int) -> PlaybackState:
    """Go to ``frame``, clamped to the sequence."""
    return dataclasses.replace(state, frame=min(max(int(frame), 0), state.n_frames - 1))


def step(state: PlaybackState, delta: int) -> PlaybackState:
    """Move by ``delta`` frames, clamped (stepping by hand does not wrap)."""
    return seek(state, state.frame + delta)


def first(state: PlaybackState) -> PlaybackState:
    """Jump to the first frame."""
    return seek(state, 0)


def last(state: PlaybackState) -> PlaybackState:
    """Jump to the last frame."""
    return seek(state, state.n_frames - 1)


def toggle_play(state: PlaybackState) -> PlaybackState:
    """Play or pause; playing from the last frame without looping restarts at the first."""
    if not state.playing and not state.loop and state.frame == state.n_frames - 1:
        return dataclasses.replace(state, playing=True, frame=0)
    return dataclasses.replace(state, playing=not state.playing)


def toggle_loop(state: PlaybackState) -> PlaybackState:
    """Switch looping on or off."""
    return dataclasses.replace(state, loop=not state.loop)


def faster(state: PlaybackState) -> PlaybackState:
    """Next rate up in :data:`FPS_STEPS` (stays at the top)."""
    higher = [f for f in FPS_STEPS if f > state.fps]
    return dataclasses.replace(state, fps=higher[0] if higher else state.fps)


def slower(state: PlaybackState) -> PlaybackState:
    """Next rate down in :data:`FPS_STEPS` (stays at the bottom)."""
    lower = [f for f in FPS_STEPS if f < state.fps]
    return dataclasses.replace(state, fps=lower[-1] if lower else state.fps)


def tick(state: PlaybackState) -> PlaybackState:
    """One timer step: advance when playing; wrap when looping, else stop on the last frame."""
    if not state.playing:
        return state
    if state.frame + 1 < state.n_frames:
        return dataclasses.replace(state, frame=state.frame + 1)
    if state.loop:
        return dataclasses.replace(state, frame=0)
    return dataclasses.replace(state, playing=False)
