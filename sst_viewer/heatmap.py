"""What the heatmap panel shows: per-vertex distances in mm, one colour range, per-frame stats.

With ground truth the field is the output's error against it; without, it is the output's
displacement from the input pose (how much the transfer moved each vertex), labelled as
such so the two are never confused.

The colour range is fixed for the whole sequence so that colours compare across frames.
Its default (:func:`default_clim`) is the 99th percentile of the field over every frame and
vertex, rounded up to a round number: robust to a few outlier vertices, which show in
:data:`ABOVE_COLOR`.  Pass ``clim`` (``--clim``) to compare sequences or methods on one scale.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sst_core.metrics import FrameMetrics, frame_metrics, per_vertex_error

CMAP = "viridis"  # perceptually uniform; dark = small distance
ABOVE_COLOR = "#ff2d8a"  # pink, absent from viridis: values above the colour range
ERROR_LABEL = "error vs ground truth (mm)"
DISPLACEMENT_LABEL = "displacement from input (mm)"
CLIM_PERCENTILE = 99.0
CLIM_STEP_MM = 5.0


@dataclasses.dataclass(frozen=True)
class Heatmap:
    """The heatmap of a whole sequence.

    Attributes
    ----------
    values_mm : np.ndarray
        Per-vertex distance in millimetres, ``(T, V)`` float32.
    stats : tuple of FrameMetrics
        One per frame, from :func:`sst_core.metrics.frame_metrics`.
    clim : float
        Top of the colour range in mm (the bottom is 0); larger values get ``ABOVE_COLOR``.
    against_gt : bool
        ``True``: error against ground truth; ``False``: displacement from the input.
    """

    values_mm: np.ndarray  # (T, V)
    stats: tuple
    clim: float
    against_gt: bool

    @property
    def label(self) -> str:
        """Colour-bar title, naming what is shown and its unit."""
        return ERROR_LABEL if self.against_gt else DISPLACEMENT_LABEL

    def stats_text(self, frame: int) -> str:
        """One line of the frame's mean, max and RMSE in mm (the panel title says of what)."""
        m: FrameMetrics = self.stats[frame]
        return f"mean {m.mean_mm:.1f}  max {m.max_mm:.1f}  RMSE {m.rmse_m * 1000.0:.1f} mm"


def default_clim(values_mm: np.ndarray) -> float:
    """The sequence's colour range: the 99th percentile rounded up to a round number.

    The top is a multiple of 5 mm, and of 50 mm above 100 mm (15, 55, 400, ...), so that
    the colour bar's five intervals fall on whole millimetres.

    Parameters
    ----------
    values_mm : np.ndarray
        Distances in mm, any shape.

    Returns
    -------
    float
        At least 5 mm.

    Examples
    --------
    >>> default_clim(np.array([0.0, 1.0, 12.0]))
    15.0
    """
    top = float(np.percentile(values_mm, CLIM_PERCENTILE)) if values_mm.size else 0.0
    if top <= CLIM_STEP_MM:
        return CLIM_STEP_MM
    step = max(CLIM_STEP_MM, 10 ** math.floor(math.log10(top)) / 2)
    return step * math.ceil(top / step)


def build_heatmap(
    output: np.ndarray, reference: np.ndarray, against_gt: bool, clim: float | None = None
) -> Heatmap:
    """Distances of ``output`` from ``reference`` for every frame.

    Parameters
    ----------
    output : np.ndarray
        Model output in metres, ``(T, V, 3)``.
    reference : np.ndarray
        Ground truth (``against_gt``) or the input poses, ``(T, V, 3)``.
    against_gt : bool
        What ``reference`` is; sets the label.
    clim : float, optional
        Fixed top of the colour range in mm; :func:`default_clim` when omitted.

    Returns
    -------
    Heatmap
    """
    if clim is not None and not clim > 0:
        raise ValueError(f"clim must be positive, got {clim}")
    values = (per_vertex_error(output, reference) * 1000.0).astype(np.float32)  # (T, V)
    stats = tuple(frame_metrics(o, r) for o, r in zip(output, reference))
    return Heatmap(
        values_mm=values,
        stats=stats,
        clim=float(clim) if clim is not None else default_clim(values),
        against_gt=against_gt,
    )
