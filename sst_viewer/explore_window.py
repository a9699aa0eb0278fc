"""``--explore`` in the window: phenotype sliders and keys, rebuilt in the background.

Releasing a slider (or a key of :data:`sst_viewer.keys.EXPLORE_BINDINGS`) only makes a
new :class:`~sst_viewer.explore.ExploreSpec` and hands it to the :class:`Rebuilder`
thread, which builds the body, transfers the current frame and poses its ground truth;
meanwhile the window keeps showing the previous body.  The poll timer then swaps the new
data into the same panels (:meth:`~sst_viewer.scene.Explorer.set_data`) and a fresh
:class:`~sst_viewer.frames.worker.Filler` computes the other frames.  Only the latest
request is built; nothing on the main thread waits for the model.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import traceback

from sst_core.body import PHENOTYPE_KEYS
from sst_viewer import keys
from sst_viewer.explore import GARMENT_CHOICES, ExploreSession, ExploreSpec, source_identities
from sst_viewer.frames.worker import Filler
from sst_viewer.layout import PANEL_SIZE, Layout
from sst_viewer.scene import HELP_COLUMNS, TEXT_COLOR
from sst_viewer.window import Controls

STEP = 0.1  # what one key press moves a parameter
FILL_BATCH = 2  # frames per worker batch: a superseded body is dropped within one batch


def with_controls(layout: Layout) -> Layout:
    """``layout`` with a ``controls`` column on the right of the panels (the sliders).

    The timeline strip, a group across every column, spans it too.
    """
    rows, cols = layout.shape
    cells = dict(layout.cells, controls=(0, cols))
    return dataclasses.replace(layout, shape=(rows, cols + 1), cells=cells)


@dataclasses.dataclass(frozen=True)
class Built:
    """A finished rebuild: the spec, its data (current frame computed) and the seconds."""

    spec: ExploreSpec
    data: object
    seconds: float


class Rebuilder:
    """Build the data of the latest requested spec in a daemon thread.

    Parameters
    ----------
    session : ExploreSession
        Body and model (used by this thread only once it is started).
    """

    def __init__(self, session: ExploreSession):
        self.session = session
        self.error: str | None = None
        self._lock = threading.Lock()
        self._wanted = None  # (spec, frame)
        self._built: Built | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sst-view rebuild", daemon=True)
        self._thread.start()

    def request(self, spec: ExploreSpec, frame: int) -> None:
        """Build ``spec`` with ``frame`` computed, after (instead of) any earlier request."""
        with self._lock:
            self._wanted = (spec, int(frame))
        self._wake.set()

    def take(self) -> Built | None:
        """The last finished build not taken yet, or ``None``."""
        with self._lock:
            built, self._built = self._built, None
        return built

    def stop(self) -> None:
        """Stop after the current build (not waited for: it is a daemon)."""
        self._stop.set()
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            with self._lock:
                job, self._wanted = self._wanted, None
            if job is None:
                continue
            spec, frame = job
            start = time.perf_counter()
            try:
                data = self.session.data(spec)
                data.ensure([frame])
            except Exception as e:  # shown in the window; the main thread keeps going
                self.error = f"{type(e).__name__}: {e}"
                traceback.print_exc()
                continue
            with self._lock:
                if self._wanted is None:  # else superseded: build the newer one next
                    self._built = Built(spec, data, time.perf_counter() - start)


class ExploreControls(Controls):
    """The window's controls plus a slider per phenotype parameter and the explore keys.

    Parameters
    ----------
    explorer : Explorer
        Made with :func:`with_controls` layout on ``session.data(spec)``.
    session : ExploreSession
    spec : ExploreSpec
        What is shown now.
    filler : Filler
        Computing the frames of what is shown now.
    """

    def __init__(self, explorer, session: ExploreSession, spec: ExploreSpec, filler: Filler):
        super().__init__(explorer, filler=filler)
        self.spec = spec
        self.shown = spec  # what the panels show; ``spec`` while nothing is being built
        self.selected = PHENOTYPE_KEYS.index("weight")
        self.rebuilder = Rebuilder(session)
        self.last_build: float | None = None
        self.sliders = {}
        cell = explorer.layout.cells["controls"]
        self.plotter.subplot(*cell)
        n = len(PHENOTYPE_KEYS)
        for i, key in enumerate(PHENOTYPE_KEYS):
            y = 0.93 - 0.62 * i / (n - 1)
            slider = self.plotter.add_slider_widget(
                lambda value, key=key: self.set_value(key, value),
                rng=(0.0, 1.0), value=spec.shape.phenotype[key], title=key,
                pointa=(0.08, y), pointb=(0.92, y), fmt="%.2f", interaction_event="end",
                style="modern", title_height=0.02, color="#404040",
            )
            slider.KeyPressActivationOff()
            self.sliders[key] = slider
        panel_w = explorer.layout.panel_pixels(explorer.window_size)[0]
        self.status = self.plotter.add_text(
            "", position=(0.04, 0.02), viewport=True, color=TEXT_COLOR, render=False,
            font_size=max(3, round(6 * panel_w / PANEL_SIZE[0])),
        )
        explorer.texts["help"].input = keys.help_text(HELP_COLUMNS, keys.EXPLORE_BINDINGS)
        explorer.set_caption(spec.readout())
        self._show_status()

    # -- changes (keys, sliders) ---------------------------------------------------------

    def request(self, spec: ExploreSpec) -> None:
        """Show ``spec``: built in the background, swapped in by :meth:`on_poll`."""
        self.spec = spec
        for key, slider in self.sliders.items():
            slider.GetRepresentation().SetValue(spec.shape.phenotype[key])
        if self.filler is not None:
            self.filler.stop(timeout=0)  # its frames are of the old body: free the CPU
        self.rebuilder.request(spec, self.explorer.state.frame)
        print(f"sst-view: {spec.readout()}", flush=True)
        self._show_status()
        self.explorer.render()

    def set_value(self, key: str, value: float) -> None:
        """A slider was released at ``value``."""
        if round(value, 4) != self.spec.shape.phenotype[key]:
            self.request(dataclasses.replace(self.spec,
                                             shape=self.spec.shape.with_value(key, value)))

    def select_next(self) -> None:
        """Make the next phenotype parameter the one the keys step."""
        self.selected = (self.selected + 1) % len(PHENOTYPE_KEYS)
        self._show_status()

    def step_value(self, direction: int) -> None:
        """Move the selected parameter by ``direction`` steps of :data:`STEP`."""
        key = PHENOTYPE_KEYS[self.selected]
        self.set_value(key, self.spec.shape.phenotype[key] + direction * STEP)

    def next_choice(self, what: str) -> None:
        """The next garment, source body or motion (wrapping around)."""
        from sst_core.motions import motion_names

        if what == "garment":
            garment = _after(GARMENT_CHOICES, self.spec.shape.garment)
            spec = dataclasses.replace(self.spec, shape=self.spec.shape.with_garment(garment))
        elif what == "source":
            spec = dataclasses.replace(self.spec,
                                       source=_after(tuple(source_identities()), self.spec.source))
        else:
            spec = dataclasses.replace(self.spec, motion=_after(motion_names(), self.spec.motion))
        self.request(spec)

    # -- handlers ------------------------------------------------------------------------

    def on_key(self, keysym: str) -> bool:
        """The explore keys, then the ordinary ones."""
        if keys.handle_key(self, keysym, keys.EXPLORE_BINDINGS):
            self.explorer.render()
            return True
        return super().on_key(keysym)

    def on_poll(self) -> None:
        """Swap in a finished build of the current spec, then take in the worker's frames."""
        built = self.rebuilder.take()
        if built is not None and built.spec == self.spec:
            self.explorer.set_data(built.data)
            self.filler = Filler(built.data.arrays, FILL_BATCH).start()
            self.explorer.on_missing = self.filler.request
            self.explorer.set_caption(self.spec.readout())
            self.shown = built.spec
            self.last_build = built.seconds
            self._show_status()
            self.explorer.render()
        super().on_poll()

    def attach(self) -> None:
        """The ordinary wiring plus the explore keys."""
        super().attach()
        for sym, *_ in keys.EXPLORE_BINDINGS:
            self.plotter.iren.add_key_event(sym, lambda sym=sym: self.on_key(sym))

    def stop(self) -> None:
        """Stop the rebuilder and the worker."""
        self.rebuilder.stop()
        super().stop()

    def _show_status(self) -> None:
        shape, key = self.spec.shape, PHENOTYPE_KEYS[self.selected]
        if self.rebuilder.error:
            state = f"failed: {self.rebuilder.error}"
        elif self.shown == self.spec:
            state = "" if self.last_build is None else f"built in {self.last_build:.2f} s"
        else:
            state = "building\u2026"
        self.status.input = (f"keys , . step: {key}\ngarment {shape.garment} (x)\n"
                             f"source {self.spec.source} (k)\nmotion {self.spec.motion} (d)\n"
                             f"{state}")


def _after(choices, current):
    choices = tuple(choices)
    return choices[(choices.index(current) + 1) % len(choices)]
