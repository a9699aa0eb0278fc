"""Per-frame arrays that are computed on first use, once, from any thread.

A :class:`LazyFrames` is a ``(T, ...)`` buffer, a ready mask and a function that computes
the rows of some frames.  The off-screen figure asks for the frames it draws and nothing
else runs; the window's worker thread asks for the rest while the main thread only reads
frames that are ready.  Lazy arrays that depend on others (normals of an output, errors of
an output against ground truth) just ask their inputs for the same frames, so the locks
are always taken in dependency order and never deadlock.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable

import numpy as np

# compute(frames) -> array of shape (len(frames), ...): the rows of those frames, in order
Compute = Callable[[list], np.ndarray]


class LazyFrames:
    """A ``(T, ...)`` array whose frames are computed when first asked for.

    Parameters
    ----------
    n_frames : int
        ``T``.
    compute : callable
        ``compute(frames: list of int) -> (len(frames), ...)`` array.
    name : str
        For messages.

    Examples
    --------
    >>> squares = LazyFrames(4, lambda f: np.array(f)[:, None] ** 2)
    >>> squares.get(3), squares.n_ready
    (array([9]), 1)
    """

    def __init__(self, n_frames: int, compute: Compute, name: str = ""):
        if n_frames < 1:
            raise ValueError(f"n_frames must be at least 1, got {n_frames}")
        self.n_frames = n_frames
        self.name = name
        self._compute = compute
        self._lock = threading.Lock()
        self.data: np.ndarray | None = None  # (T, ...), allocated on the first compute
        self.ready = np.zeros(n_frames, dtype=bool)  # (T,)
        self.version = 0  # bumped whenever frames become ready

    @staticmethod
    def from_array(array: np.ndarray, name: str = "") -> "LazyFrames":
        """A lazy array that is ready everywhere, for data already in memory."""
        lazy = LazyFrames(len(array), _nothing_to_compute, name)
        lazy.data = np.asarray(array)
        lazy.ready[:] = True
        lazy.version = 1
        return lazy

    @property
    def n_ready(self) -> int:
        """How many frames are ready."""
        return int(self.ready.sum())

    @property
    def complete(self) -> bool:
        """Whether every frame is ready."""
        return bool(self.ready.all())

    def is_ready(self, frame: int) -> bool:
        """Whether ``frame`` can be read without computing (never blocks)."""
        return bool(self.ready[frame])

    def ensure(self, frames: Iterable[int]) -> None:
        """Compute the frames of ``frames`` that are not ready yet, in one call."""
        frames = [int(f) for f in frames]
        bad = [f for f in frames if not 0 <= f < self.n_frames]
        if bad:
            raise IndexError(f"{self.name or 'frames'}: {bad} outside [0, {self.n_frames})")
        with self._lock:
            missing = sorted({f for f in frames if not self.ready[f]})
            if not missing:
                return
            values = np.asarray(self._compute(missing))  # (k, ...)
            if values.shape[0] != len(missing):
                raise ValueError(
                    f"{self.name}: computed {values.shape[0]} frames, expected {len(missing)}"
                )
            if self.data is None:
                self.data = np.empty((self.n_frames, *values.shape[1:]), values.dtype)
            self.data[missing] = values
            # set last: another thread may read a frame as soon as it is marked ready
            self.ready[missing] = True
            self.version += 1

    def get(self, frame: int) -> np.ndarray:
        """Frame ``frame``, computed first if needed."""
        self.ensure([frame])
        return self.data[frame]

    def take(self, frames: list) -> np.ndarray:
        """Frames ``frames`` stacked, ``(len(frames), ...)``, computed first if needed."""
        self.ensure(frames)
        return self.data[list(frames)]


def _nothing_to_compute(frames: list) -> np.ndarray:
    raise AssertionError(f"frames {frames} of an in-memory array are always ready")
