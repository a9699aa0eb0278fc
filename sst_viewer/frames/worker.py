"""The background worker: fills lazy frame arrays in a thread while the window is open.

Only this thread computes once the window is up; VTK stays on the main thread, which polls
:attr:`Filler.progress` from a timer.  The frame the viewer waits for (:meth:`request`) is
computed next, alone; otherwise frames go in order, ``batch_size`` at a time.  Stopping is
checked between batches, so a closed window waits for at most one batch, whose cache
entries are complete files.
"""

from __future__ import annotations

import threading
import traceback

from sst_viewer.frames.lazy import LazyFrames


class Filler:
    """Compute every frame of ``arrays`` in a daemon thread.

    Parameters
    ----------
    arrays : sequence of LazyFrames
        Same length; each listed after the arrays it reads.
    batch_size : int
        Frames per call in sequence order.
    """

    def __init__(self, arrays, batch_size: int = 8):
        self.arrays: tuple[LazyFrames, ...] = tuple(arrays)
        self.n_frames = self.arrays[0].n_frames
        self.batch_size = batch_size
        self.error: str | None = None
        self._wanted: int | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sst-view frames", daemon=True)

    def start(self) -> "Filler":
        """Start the thread; returns ``self``."""
        self._thread.start()
        return self

    def request(self, frame: int) -> None:
        """Compute ``frame`` next (the viewer is waiting for it)."""
        self._wanted = int(frame)
        self._wake.set()

    def stop(self, timeout: float = 30.0) -> None:
        """Stop after the current batch and wait for it (its cache entries are whole)."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    def ready(self, frame: int) -> bool:
        """Whether every array has ``frame``."""
        return all(a.is_ready(frame) for a in self.arrays)

    @property
    def progress(self) -> tuple:
        """``(frames ready in every array, n_frames)``."""
        return int(sum(self.ready(t) for t in range(self.n_frames))), self.n_frames

    @property
    def done(self) -> bool:
        """Every frame of every array is ready (or the worker failed)."""
        return self.error is not None or all(a.complete for a in self.arrays)

    def _next_batch(self) -> list:
        wanted, self._wanted = self._wanted, None
        if wanted is not None and not self.ready(wanted):
            return [wanted]
        todo = [t for t in range(self.n_frames) if not self.ready(t)]
        return todo[: self.batch_size]

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                batch = self._next_batch()
                if not batch:
                    return
                for array in self.arrays:
                    array.ensure(batch)
                    if self._stop.is_set():
                        return
        except Exception as e:  # shown in the window; the main thread keeps going
            self.error = f"{type(e).__name__}: {e}"
            traceback.print_exc()
