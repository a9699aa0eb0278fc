"""Pure parts of the viewer: playback transitions, colour range, key table, frame lists."""

import dataclasses

import numpy as np
import pytest

from sst_core import metrics
from sst_core.errors import InputError
from sst_viewer import keys, state
from sst_viewer.export import parse_frames
from sst_viewer.frames.compute import distances_mm, frame_stats
from sst_viewer.frames.lazy import LazyFrames
from sst_viewer.heatmap import readable_top
from sst_viewer.state import PlaybackState

# keys pyvista and VTK bind already, and VTK's widget switch "i"
RESERVED = {"q", "b", "v", "C", "Up", "Down", "plus", "minus", "e", "w", "s", "r", "f", "p",
            "3", "j", "t", "c", "a", "m", "u", "i"}


def test_state_validates():
    with pytest.raises(ValueError):
        PlaybackState(frame=3, n_frames=3)
    with pytest.raises(ValueError):
        PlaybackState(n_frames=0)
    with pytest.raises(ValueError):
        PlaybackState(fps=0)


def test_step_seek_first_last_clamp():
    s = PlaybackState(frame=1, n_frames=5)
    assert state.step(s, 1).frame == 2
    assert state.step(s, -5).frame == 0
    assert state.step(s, 10).frame == 4
    assert state.seek(s, 3.6).frame == 3
    assert state.first(s).frame == 0
    assert state.last(s).frame == 4
    assert s.frame == 1  # frozen: transitions return new states


def test_tick_loops_or_stops():
    playing = PlaybackState(frame=4, playing=True, n_frames=5)
    assert state.tick(playing).frame == 0
    stopped = state.tick(dataclasses.replace(playing, loop=False))
    assert (stopped.frame, stopped.playing) == (4, False)
    paused = PlaybackState(frame=2, n_frames=5)
    assert state.tick(paused) == paused
    assert state.tick(dataclasses.replace(paused, playing=True)).frame == 3


def test_play_from_the_end_without_loop_restarts():
    s = PlaybackState(frame=4, loop=False, n_frames=5)
    assert state.toggle_play(s) == dataclasses.replace(s, frame=0, playing=True)
    assert state.toggle_play(state.toggle_play(PlaybackState(n_frames=5))).playing is False
    assert state.toggle_loop(s).loop is True


def test_fps_steps_and_bounds():
    s = PlaybackState(fps=24, n_frames=2)
    assert state.faster(s).fps == 30
    assert state.slower(s).fps == 15
    assert state.faster(PlaybackState(fps=60, n_frames=2)).fps == 60
    assert state.slower(PlaybackState(fps=1, n_frames=2)).fps == 1
    assert state.faster(PlaybackState(fps=7, n_frames=2)).fps == 10


def test_readable_top_ticks():
    assert readable_top(99.0) == 100.0
    assert readable_top(0.1) == 5.0  # at least one step
    assert readable_top(12.0) == 15.0
    assert readable_top(391.0) == 400.0  # ticks 0, 80, 160, ... not 0, 79, ...


def test_distances_and_stats_match_naive_loop():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(3, 20, 3)).astype(np.float32)
    out = ref + rng.normal(scale=0.01, size=ref.shape).astype(np.float32)
    dist = distances_mm(LazyFrames.from_array(out), LazyFrames.from_array(ref))
    stats = frame_stats(dist)
    for t in range(3):
        for v in range(20):
            naive = 1000.0 * np.sqrt(sum((out[t, v, k] - ref[t, v, k]) ** 2 for k in range(3)))
            assert dist.get(t)[v] == pytest.approx(naive, rel=1e-5)
        e = dist.get(t)
        mean, top, rmse = stats.get(t)
        assert mean == pytest.approx(e.mean(), rel=1e-5)
        assert top == pytest.approx(e.max(), rel=1e-5)
        assert rmse == pytest.approx(1000 * metrics.rmse(out[t], ref[t]), rel=1e-4)


def test_keys_avoid_reserved_and_are_listed_in_help():
    syms = [sym for sym, *_ in keys.BINDINGS]
    assert len(set(syms)) == len(syms)
    assert not RESERVED & set(syms)
    text = keys.help_text()
    for _, label, what, _ in keys.BINDINGS:
        assert label in text and what in text


def test_parse_frames():
    assert parse_frames("0, 5,9", 10) == [0, 5, 9]
    for bad in ("0,10", "a", "", "-1"):
        with pytest.raises(InputError):
            parse_frames(bad, 10)
